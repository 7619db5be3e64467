"""Regressions of the outside probe (issue 13): each bad input it found now raises a
`SafenavError` naming what was wrong, before any large allocation or long work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import safenav
from safenav.cli import main
from safenav.sim import OffroadEnv, SimConfig
from safenav.sim.scenarios import load_scenario

STATE = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)


# --- oversized requests ------------------------------------------------------------


def test_an_oversized_controller_is_refused_naming_its_size() -> None:
    config = safenav.ControllerConfig(num_samples=2**32 - 1, horizon_steps=2**40)
    with pytest.raises(safenav.InvalidValueError, match=r"num_samples x horizon_steps.*[TPE]iB"):
        safenav.Controller(safenav.KinematicBicycle(), config=config)
    # Just under a terabyte of buffers is refused too, and a real-time size is not.
    config = safenav.ControllerConfig(num_samples=2**20, horizon_steps=2**14)
    with pytest.raises(safenav.InvalidValueError, match="GiB"):
        safenav.Controller(safenav.KinematicBicycle(), config=config)
    safenav.Controller(
        safenav.KinematicBicycle(), config=safenav.ControllerConfig(num_samples=4096)
    )


def test_jrd_refuses_a_huge_ensemble_naming_the_scratch() -> None:
    means = np.zeros((100_000, 1, 1), np.float32)
    with pytest.raises(safenav.InvalidValueError, match=r"num_members.*100000.*GiB"):
        safenav.jensen_renyi_divergence(means, np.ones_like(means))


def test_jrd_refuses_a_zero_width_array_before_sizing_its_output() -> None:
    # (1, 2**40, 0) holds no data but asked for a (2**40,) output: 4 TB.
    means = np.lib.stride_tricks.as_strided(np.zeros(1, np.float32), (1, 2**40, 0), (4, 0, 4))
    with pytest.raises(safenav.InvalidValueError, match="dim"):
        safenav.jensen_renyi_divergence(means, means)


def test_demo_refuses_an_oversized_controller_before_driving(capsys) -> None:
    begin = time.perf_counter()
    assert main(["demo", "--scenario", "q2", "--num-samples", "2147483648"]) == 2
    assert "num_samples" in capsys.readouterr().err
    assert time.perf_counter() - begin < 10.0


# --- threads -----------------------------------------------------------------------


def test_calls_from_other_threads_during_a_command_wait_for_it() -> None:
    """Every method on one controller, called from a second thread while the first is
    inside `command`, completes without error; the `RefCell` binding raised
    `RuntimeError: Already mutably borrowed` here."""
    ctrl = safenav.Controller(
        safenav.KinematicBicycle(),
        config=safenav.ControllerConfig(num_samples=4096, horizon_steps=100, num_threads=1),
    )
    costmap = safenav.Costmap({"stable": np.zeros((10, 10), np.float32)}, resolution_m=1.0)
    ctrl.command(STATE)
    errors: list[BaseException] = []
    stop = threading.Event()

    def command_loop() -> None:
        try:
            while not stop.is_set():
                ctrl.command(STATE)
        except BaseException as error:
            errors.append(error)

    thread = threading.Thread(target=command_loop)
    thread.start()
    calls = 0
    try:
        deadline = time.perf_counter() + 1.0
        while time.perf_counter() < deadline:
            info = ctrl.last_info
            assert info is not None and np.all(np.isfinite(info.command))
            ctrl.set_costmap(costmap)
            ctrl.set_reference_path([[0.0, 0.0], [30.0, 0.0]])
            weights, costs = ctrl.weights_and_costs()
            assert weights.shape == costs.shape == (4096,)
            assert ctrl.iteration >= 1 and ctrl.num_threads == 1
            ctrl.sampled_rollouts(4)
            calls += 1
    finally:
        stop.set()
        thread.join(timeout=30)
    assert not thread.is_alive()
    assert not errors, errors
    assert calls > 3


# --- scenario TOML -----------------------------------------------------------------

BASE_TOML = """
name = "probe"
terrain_seed = 1
[terrain]
size_xy_m = [40.0, 20.0]
resolution_m = 0.2
{terrain}
[course]
centreline_xy_m = {centreline}
"""


def _toml(tmp_path: Path, terrain: str = "", centreline: str = "[[0.0, 0.0], [30.0, 0.0]]") -> Path:
    path = tmp_path / "probe.toml"
    path.write_text(BASE_TOML.format(terrain=terrain, centreline=centreline))
    return path


def test_a_toml_with_a_million_rough_patches_is_refused_at_once(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[terrain.rough_patches]\ncount = 1000000")
    begin = time.perf_counter()
    with pytest.raises(safenav.ConfigError, match=r"probe.toml.*rough_patches.count.*1000000"):
        load_scenario(path)
    assert time.perf_counter() - begin < 5.0


@pytest.mark.parametrize(
    ("terrain", "centreline", "key"),
    [
        ("bumps = 5", None, "terrain.bumps"),
        ("bumps = [5]", None, r"terrain.bumps\[0\]"),
        ("classes = 5", None, "terrain.classes"),
        ('bank = "x"', None, "terrain.bank"),
        ("rough_patches = [1, 2]", None, "terrain.rough_patches"),
        ("", "[]", "course.centreline_xy_m"),
        ("", "[[0.0, 0.0]]", "course.centreline_xy_m"),
        ("", "5", "course.centreline_xy_m"),
    ],
)
def test_malformed_toml_values_name_the_file_and_key(
    tmp_path: Path, terrain: str, centreline: str | None, key: str
) -> None:
    path = _toml(tmp_path, terrain, centreline or "[[0.0, 0.0], [30.0, 0.0]]")
    with pytest.raises(safenav.ConfigError, match=rf"probe.toml.*{key}"):
        load_scenario(path)


def test_a_grid_whose_node_count_overflows_names_its_size(tmp_path: Path) -> None:
    path = tmp_path / "huge.toml"
    path.write_text(
        BASE_TOML.format(terrain="", centreline="[[0.0, 0.0], [30.0, 0.0]]")
        .replace("size_xy_m = [40.0, 20.0]", "size_xy_m = [1e30, 1e30]")
        .replace("resolution_m = 0.2", "resolution_m = 1e-10")
    )
    with pytest.raises(safenav.ConfigError, match=r"huge.toml.*1.000e40 x .*nodes, over the limit"):
        load_scenario(path)


# --- perception --------------------------------------------------------------------


def test_huge_intensities_cannot_blow_up_stable_std() -> None:
    import torch

    from safenav.perception import CostmapPredictor
    from safenav.perception.network import CostNetwork

    torch.manual_seed(0)
    predictor = CostmapPredictor(CostNetwork())
    rng = np.random.default_rng(0)
    points = np.concatenate(
        [
            rng.uniform([0, -5, -1.5, 0], [20, 5, -1.0, 1], size=(2000, 4)),
            [[5.0, 0.0, -1.2, 1e30]] * 5,
        ]
    ).astype(np.float32)
    costmap = predictor.predict(points, speed_mps=5.0, world_from_sensor=np.eye(4))
    for name in ("stable", "stable_std"):
        layer = costmap.layer(name)
        assert np.all(np.isfinite(layer)) and layer.min() >= 0.0 and layer.max() <= 1.0, name


def test_costmap_sample_at_nan_points_raises() -> None:
    costmap = safenav.Costmap({"stable": np.zeros((4, 4), np.float32)}, resolution_m=1.0)
    with pytest.raises(safenav.InvalidValueError, match=r"points_xy.*flat index 3"):
        costmap.sample([[0.5, 0.5], [1.0, np.nan]])
    assert costmap.sample([[0.5, 0.5]]).shape == (1, 1)


# --- the simulator env -------------------------------------------------------------


@pytest.mark.parametrize("limit", [float("nan"), -1.0, 0.0, float("inf"), "soon"])
def test_max_episode_secs_must_be_a_positive_number(limit: object) -> None:
    with pytest.raises(safenav.InvalidValueError, match="max_episode_secs"):
        OffroadEnv("flat", config=SimConfig(lidar_columns=None), max_episode_secs=limit)  # type: ignore[arg-type]


def test_a_small_max_episode_secs_truncates_there() -> None:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=None), max_episode_secs=0.3)
    env.reset(seed=0)
    truncated = [env.step([0.0, 1.0])[3] for _ in range(3)]
    assert truncated == [False, False, True]


# --- the command line --------------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["demo", "--max-steps", "0"],
        ["demo", "--num-samples", "0"],
        ["demo", "--horizon-steps", "-3"],
        ["demo", "--snapshot-every", "0"],
        ["dynamics", "deploy", "--checkpoint", "x", "--runs", "0"],
        ["dynamics", "deploy", "--checkpoint", "x", "--max-steps", "0"],
    ],
)
def test_counts_below_one_are_refused_by_name(args: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    flag = next(a for a in args if a.startswith("--") and a not in ("--checkpoint",))
    assert flag in capsys.readouterr().err


def test_demo_out_at_a_folder_fails_before_driving(tmp_path: Path, capsys) -> None:
    begin = time.perf_counter()
    assert main(["demo", "--scenario", "q2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "folder" in err and "Traceback" not in err
    assert time.perf_counter() - begin < 5.0


@pytest.mark.skipif(
    os.geteuid() == 0 if hasattr(os, "geteuid") else True, reason="root writes anywhere"
)
def test_demo_out_in_a_read_only_folder_fails_before_driving(tmp_path: Path, capsys) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert main(["demo", "--scenario", "q2", "--out", str(locked / "a.png")]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def test_output_checks_name_the_option(tmp_path: Path, monkeypatch) -> None:
    from safenav.io import check_output_file, check_output_folder

    (tmp_path / "file").write_text("x")
    with pytest.raises(safenav.ConfigError, match=r"--out: .* is a folder"):
        check_output_file(tmp_path, option="--out")
    with pytest.raises(safenav.ConfigError, match=r"--out: .* is a file"):
        check_output_folder(tmp_path / "file", option="--out")
    with pytest.raises(safenav.ConfigError, match="not a folder"):
        check_output_file(tmp_path / "file" / "below.png", option="--out")
    assert check_output_file(tmp_path / "new" / "deeper" / "a.png", option="--out")
    monkeypatch.setattr(os, "access", lambda *_args, **_kwargs: False)
    with pytest.raises(safenav.ConfigError, match="not writable"):
        check_output_file(tmp_path / "a.png", option="--out")


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigterm_during_an_atomic_write_leaves_no_temporary_file(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import os, sys, time
        from safenav.io import atomic_write

        def write(tmp):
            tmp.write_bytes(b"partial")
            print("writing", flush=True)
            time.sleep(30)

        atomic_write({str(tmp_path / "out.bin")!r}, write)
        """
    )
    with subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=tmp_path
    ) as process:
        try:
            assert process.stdout is not None
            assert process.stdout.readline().strip() == "writing"
            assert list(tmp_path.glob(".out.bin.*.tmp")), "the write had started"
            process.send_signal(signal.SIGTERM)
            assert process.wait(timeout=20) == 128 + signal.SIGTERM
        finally:
            process.kill()
    assert not list(tmp_path.glob(".*.tmp"))
    assert not (tmp_path / "out.bin").exists()


def test_atomic_write_leaves_a_callers_sigterm_handler_alone(tmp_path: Path) -> None:
    from safenav.io import atomic_write

    def handler(signum: int, frame: object) -> None:
        pass

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        atomic_write(tmp_path / "a", lambda p: p.write_bytes(b"x"))
        assert signal.getsignal(signal.SIGTERM) is handler
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert signal.getsignal(signal.SIGTERM) is previous
    atomic_write(tmp_path / "b", lambda p: p.write_bytes(b"x"))
    assert signal.getsignal(signal.SIGTERM) is previous


# --- checkpoints -------------------------------------------------------------------


def test_an_unreadable_checkpoint_is_a_checkpoint_error(tmp_path: Path, monkeypatch) -> None:
    import safenav.io
    from safenav.dynamics.checkpoint import load_checkpoint, save_checkpoint
    from safenav.dynamics.penn import PENN

    path = save_checkpoint(PENN(), tmp_path / "m.safetensors")

    def denied(*_args: object, **_kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(path))

    # Root reads a 0o000 file anyway, so the denial is simulated where the file is opened.
    monkeypatch.setattr(safenav.io, "open", denied, raising=False)
    with pytest.raises(safenav.CheckpointError, match=r"m.safetensors: cannot be read.*denied"):
        load_checkpoint(path)
    monkeypatch.undo()
    assert load_checkpoint(path)[0] is not None
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.safetensors")
