"""PRIVILEGED drives: the `Navigator` on `GroundTruthCostmap` (the simulator's true
terrain) instead of a perception, through `run_episode` like every other drive. A
reference for the controller and for dynamics models (`safenav demo --method
ground_truth`, `workflows.dynamics_experiments.run_deployment_comparison`), never a
result of the paper's method."""

from __future__ import annotations

from safenav.control import ControllerConfig, CostWeights
from safenav.dynamics import EnsembleDynamics, KinematicBicycle
from safenav.errors import ConfigError
from safenav.navigation.episode import NavigationLog, run_episode
from safenav.navigation.navigator import Navigator, NavigatorConfig
from safenav.perception.ground_truth import GroundTruthCostmap
from safenav.sim.env import OffroadEnv, SimConfig
from safenav.sim.scenarios import SimScenario

__all__ = [
    "DRIVE_CONTROLLER",
    "DRIVE_WEIGHTS",
    "GROUND_TRUTH_SIM_CONFIG",
    "drive_on_ground_truth",
]

# The demo drive's cost weights: the core's defaults with a 2.5x stronger path term.
# At the default 0.2 a 3 m lateral error costs 1.8 per step, less than the stable
# layer's spread (0 to 5), so the model mismatch on Q2's curves went uncorrected
# (2-4.5 m off the centreline) and whether the car passed within the 3 m goal radius
# depended on the noise stream. At 0.5 Q2 reaches the goal for controller seeds 0-7;
# at 1.0 the former costmap-only wall course (seed 0) ran out of steps behind its wall.
DRIVE_WEIGHTS = CostWeights(path=0.5)

DRIVE_CONTROLLER = NavigatorConfig().controller.replace(
    num_samples=1024, horizon_steps=40, weights=DRIVE_WEIGHTS
)
"""The demo drive's MPPI (on the kinematic bicycle): the navigator's (steps of 0.1 s,
smoothed, the costmap sampled under the four wheels) with 1024 samples x 40 steps and
`DRIVE_WEIGHTS`."""

GROUND_TRUTH_SIM_CONFIG = SimConfig(lidar_columns=512, lidar={"channels": 1})
"""The simulator for these drives. The perception reads the terrain, not the points:
a one-channel LiDAR (512 rays a sweep, the fewest the simulator takes) only gives the
navigator its sweep clock and the sensor pose each window is cut around."""


def drive_on_ground_truth(
    scenario: str | SimScenario,
    dynamics: KinematicBicycle | EnsembleDynamics,
    *,
    seed: int,
    controller: ControllerConfig | None = None,
    max_steps: int | None = None,
) -> tuple[NavigationLog, Navigator]:
    """Drives `scenario` (env seed `seed`) with `Navigator(GroundTruthCostmap(terrain),
    dynamics)` under `controller` (default `DRIVE_CONTROLLER` with `seed`) until the
    episode ends or `max_steps`; returns the log (method `"ground_truth"`) and the
    navigator (its `perception.costmap` is the whole privileged map)."""
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1 or None, got {max_steps}")
    env = OffroadEnv(scenario, config=GROUND_TRUTH_SIM_CONFIG)
    navigator = Navigator(
        GroundTruthCostmap(env.terrain),
        dynamics,
        config=NavigatorConfig(
            controller=DRIVE_CONTROLLER.replace(seed=seed) if controller is None else controller
        ),
        method="ground_truth",
    )
    return run_episode(env, navigator, seed=seed, max_steps=max_steps), navigator
