"""The off-road simulator (Rust: rapier3d physics, IMU, ray-cast LiDAR) from Python:
scenarios, the `OffroadEnv` Gymnasium environment, and an episode recorder."""

from safenav.errors import RecordingError
from safenav.sim.env import IMU_COLUMNS, TRUTH_COLUMNS, OffroadEnv, RewardConfig, SimConfig
from safenav.sim.recorder import EpisodeRecorder, RecordedEpisode, read_episode
from safenav.sim.scenarios import (
    SCENARIO_NAMES,
    Bump,
    Course,
    SimScenario,
    StartPose,
    TerrainSpec,
    get_scenario,
    load_scenario,
)

__all__ = [
    "ENV_ID",
    "IMU_COLUMNS",
    "SCENARIO_NAMES",
    "TRUTH_COLUMNS",
    "Bump",
    "Course",
    "EpisodeRecorder",
    "OffroadEnv",
    "RecordedEpisode",
    "RecordingError",
    "RewardConfig",
    "SimConfig",
    "SimScenario",
    "StartPose",
    "TerrainSpec",
    "get_scenario",
    "load_scenario",
    "read_episode",
]

ENV_ID = "safenav/Offroad-v0"
"""`gymnasium.make(ENV_ID, scenario=..., config=..., render_mode=...)`."""


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="safenav.sim.env:OffroadEnv")


_register()
