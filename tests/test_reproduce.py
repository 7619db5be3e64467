"""`safenav reproduce`: the quick run end to end (report and CSVs well formed), stage
reuse and resumption after an interruption, the config file, and the same CSV bytes
from every executor (in process, local processes, a Ray instance on 127.0.0.1)."""

from __future__ import annotations

import csv
import dataclasses
import math
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenav.errors import ConfigError
from safenav.executor import LocalExecutor, RayExecutor, make_executor
from safenav.reproduce import STAGES, ReproduceConfig, load_config, reproduce
from safenav.reproduce.config import dump_toml
from safenav.workflows import navigation_runs as runs_module
from safenav.workflows.navigation_runs import RunSettings, drive_runs
from safenav.workflows.table2 import summarise, write_table2

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

FILES = ("report.md", "table1.csv", "table2.csv", "q3.csv", "config.toml")


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _assert_well_formed(rows: list[dict[str, str]], *, numeric: tuple[str, ...]) -> None:
    assert rows, "no row"
    for row in rows:
        for column in numeric:
            value = float(row[column])
            assert math.isfinite(value), (column, row)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ReproduceConfig]:
    out = tmp_path_factory.mktemp("reproduce")
    config = ReproduceConfig.quick()
    reproduce(config, out, executor=LocalExecutor(1), quiet=True, log=lambda _: None)
    return out, config


@pytest.mark.slow
def test_quick_run_writes_every_table_row_and_column_with_finite_numbers(
    quick_run: tuple[Path, ReproduceConfig],
) -> None:
    out, config = quick_run
    for name in FILES:
        assert (out / name).is_file(), name
    for figure in ("table2_trajectories.png", "q3_trajectories.png", "q3_vertical_accel.png"):
        assert (out / figure).stat().st_size > 1000, figure

    table1 = _rows(out / "table1.csv")
    families = config.pretrain.families
    assert {(r["row"], r["family"]) for r in table1} >= {
        (row, family)
        for row in ("baseline", "without_adaptation", "with_adaptation")
        for family in families
    }
    _assert_well_formed(table1, numeric=("mse_mean", "mse_std"))

    table2 = _rows(out / "table2.csv")
    assert [r["method"] for r in table2] == list(config.table2.methods)
    motion = [c for c in table2[0] if c.endswith(("_mean", "_max"))]
    assert len(motion) == 8
    _assert_well_formed(table2, numeric=("runs", "successes", "success_rate", *motion))
    assert all(int(r["runs"]) == config.table2.runs for r in table2)

    q3 = _rows(out / "q3.csv")
    assert set(r["method"] for r in q3) == set(config.q3.methods)
    _assert_well_formed(q3, numeric=("runs", "successes"))
    for row in q3:
        if row["lap"]:
            _assert_well_formed([row], numeric=("peak_vertical_accel_mps2",))

    report = (out / "report.md").read_text()
    for heading in ("## Table I", "## Table II", "## Q3", "Where the settings differ"):
        assert heading in report
    assert "paper: Elevation Based" in report  # the paper's rows beside ours
    saved = tomllib.loads((out / "config.toml").read_text())
    assert saved["provenance"]["machine"]["cores"] >= 1
    assert list(saved["provenance"]["stage_wall_secs"]) == list(STAGES)
    # The saved settings are the settings: loading them back gives the same config.
    settings = {k: v for k, v in saved.items() if k != "provenance"}
    assert ReproduceConfig.from_dict(settings) == config


@pytest.mark.slow
def test_a_rerun_reuses_every_stage_and_an_interrupted_one_resumes(
    quick_run: tuple[Path, ReproduceConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    first, config = quick_run
    out = tmp_path / "again"
    shutil.copytree(first, out)
    before = {name: (out / name).read_bytes() for name in ("table1.csv", "table2.csv", "q3.csv")}

    import safenav.workflows.pretrain

    def no_training(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a finished stage ran again")

    monkeypatch.setattr(safenav.workflows.pretrain, "pretrain", no_training)
    monkeypatch.setattr(runs_module, "drive_run", no_training)
    reproduce(config, out, executor=LocalExecutor(1), quiet=True, log=lambda _: None)
    for name, data in before.items():
        assert (out / name).read_bytes() == data, name

    # Interrupt Table II after its first run: no marker, one run kept; the rerun
    # drives only the rest and writes the same table.
    monkeypatch.undo()
    table2 = next((out / "stages").glob("table2-*"))
    shutil.rmtree(table2)
    real = runs_module.drive_run
    driven: list[Any] = []

    def interrupted(job: Any) -> Any:
        if driven:
            raise KeyboardInterrupt
        driven.append(job)
        return real(job)

    monkeypatch.setattr(runs_module, "drive_run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        reproduce(config, out, executor=LocalExecutor(1), quiet=True, log=lambda _: None)
    assert not (table2 / "stage.json").exists()
    assert len(list((table2 / "runs").glob("*.npz"))) == 1
    monkeypatch.setattr(runs_module, "drive_run", real)
    reproduce(config, out, executor=LocalExecutor(1), quiet=True, log=lambda _: None)
    assert (table2 / "stage.json").is_file()
    assert (out / "table2.csv").read_bytes() == before["table2.csv"]


def test_the_config_file_changes_named_keys_and_rejects_unknown_ones(tmp_path: Path) -> None:
    file = tmp_path / "config.toml"
    file.write_text("[table2]\nruns = 3\nmethods = ['ours']\n[navigation]\ntrack = 50\n")
    config = load_config(file)
    assert config.table2.runs == 3 and config.table2.methods == ("ours",)
    assert config.navigation.track == 50.0
    assert config.q3 == ReproduceConfig().q3  # untouched sections keep the defaults
    assert config.q3.adapt_after_impacts == 3  # the paper's: after three bumps
    for text, named in (
        ("[table3]\nruns = 1\n", "table3"),
        ("[table2]\nrunz = 1\n", "table2.runz"),
        ("[table2]\nruns = 'many'\n", "table2.runs"),
        ("[table2]\nmethods = ['teleport']\n", "table2.methods"),
        ("[pipeline]\nexecutor = 'slurm'\n", "pipeline.executor"),
        ("[navigation]\nstable = -1\n", "navigation.stable"),
        ("[q3]\nadapt_after_impacts = -1\n", "q3.adapt_after_impacts"),
        ("[table2]\nadapt_after_impacts = 3\n", "table2.adapt_after_impacts"),
    ):
        file.write_text(text)
        with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
            load_config(file)
    file.write_text("[table2\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(file)
    with pytest.raises(ConfigError, match="no file"):
        load_config(tmp_path / "missing.toml")


def test_the_written_toml_reads_back_as_the_same_values() -> None:
    data = {
        "a": {"x": 1, "y": 0.1, "z": [1.5, 2.0], "s": 'quote " and \\', "b": True},
        "b": {"inner": {"nan": math.nan, "e": 1e-300}},
    }
    back = tomllib.loads(dump_toml(data, header="two\nlines"))
    assert back["a"] == data["a"]
    assert math.isnan(back["b"]["inner"]["nan"]) and back["b"]["inner"]["e"] == 1e-300


def test_make_executor_names_what_is_wrong() -> None:
    with pytest.raises(ConfigError, match="executor"):
        make_executor("slurm")
    with pytest.raises(ConfigError, match="workers"):
        LocalExecutor(0)
    with pytest.raises(ConfigError, match="address"):
        make_executor("local", address="1.2.3.4:6379")


class _FakeRay:
    """Ray's task API as `RayExecutor.map` uses it: each task finishes when its result
    is fetched, or at once when listed in `finished`."""

    def __init__(self, finished: frozenset[int] = frozenset()) -> None:
        self.fetched: set[int] = set()
        self.finished = set(finished)
        self.cancelled: list[int] = []

    def is_initialized(self) -> bool:
        return True

    def remote(self, **_: Any) -> Any:
        def wrap(fn: Any) -> Any:
            class Remote:
                @staticmethod
                def remote(job: int) -> int:
                    return job

            return Remote

        return wrap

    def get(self, ref: int) -> int:
        self.fetched.add(ref)
        return ref * 10

    def wait(self, refs: list[int], *, num_returns: int, timeout: float) -> Any:
        ready = [r for r in refs if r in self.fetched or r in self.finished]
        return ready, [r for r in refs if r not in ready]

    def cancel(self, ref: int) -> None:
        self.cancelled.append(ref)


def test_ray_map_cancels_only_the_tasks_still_running() -> None:
    """Cancelling a task that has finished races with its completion inside Ray's core
    worker and can abort the driver (ray-project/ray#54846): a whole map cancels
    nothing, and one stopped early cancels only its unfinished tasks."""
    pytest.importorskip("ray")
    executor = RayExecutor("127.0.0.1:1")
    fake = _FakeRay(finished=frozenset({3}))
    executor._ray = fake
    assert list(executor.map(lambda job: job, [0, 1, 2, 3, 4])) == [0, 10, 20, 30, 40]
    assert fake.cancelled == []
    fake = _FakeRay(finished=frozenset({3}))
    executor._ray = fake
    results = executor.map(lambda job: job, [0, 1, 2, 3, 4])
    assert next(results) == 0
    results.close()
    assert fake.cancelled == [1, 2, 4]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _table2_bytes(logs: list[Any], out: Path) -> bytes:
    methods = list(dict.fromkeys(log.method for log in logs))
    rows = [summarise(m, [log for log in logs if log.method == m]) for m in methods]
    write_table2(rows, logs, out, timings=False)
    return (out / "table2.csv").read_bytes() + (out / "table2_runs.csv").read_bytes()


def _start_local_ray(ray_bin: Path, attempts: int = 3) -> int:
    """Starts a Ray head on 127.0.0.1 and returns its port. On a loaded machine `ray
    start` can give up waiting for its own processes (exit 1): it is stopped and
    tried again on a fresh port, and the last failure's output is reported."""
    output = ""
    for _ in range(attempts):
        port = _free_port()
        start = [str(ray_bin), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}"]
        start += ["--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"]
        done = subprocess.run(start, capture_output=True, text=True, timeout=180, check=False)
        if done.returncode == 0:
            return port
        output = done.stdout[-2000:] + done.stderr[-2000:]
        subprocess.run([str(ray_bin), "stop", "--force"], capture_output=True, timeout=120)
    pytest.fail(f"ray start failed {attempts} times; the last said:\n{output}")


@pytest.mark.slow
def test_every_executor_gives_the_same_csv_bytes(
    short_course: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same seeds in this process, in two local processes and as Ray tasks on a
    Ray instance started here on 127.0.0.1: byte-identical CSVs."""
    pytest.importorskip("ray")
    import secrets

    # `ray start --head` (Ray >= 2.59) requires token authentication; the head it
    # starts and this process's client share the token, as a cluster's nodes would.
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    settings = RunSettings(scenario=str(short_course), max_steps=12, lidar_columns=512)
    kwargs: dict[str, Any] = {"methods": ["slope", "ours"], "runs": 2}
    here = drive_runs(settings, executor=LocalExecutor(1), **kwargs)
    local = drive_runs(settings, executor=LocalExecutor(2), **kwargs)
    ray_bin = Path(sys.executable).with_name("ray")
    port = _start_local_ray(ray_bin)
    try:
        executor = RayExecutor(f"127.0.0.1:{port}")
        try:
            on_ray = drive_runs(settings, executor=executor, **kwargs)
            assert "ray at 127.0.0.1" in executor.describe()
        finally:
            import ray

            ray.shutdown()
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], capture_output=True, timeout=120)
    for one, other in ((here, local), (here, on_ray)):
        for a, b in zip(one, other, strict=True):
            np.testing.assert_array_equal(a.states, b.states)
    expected = _table2_bytes(here, tmp_path / "here")
    assert _table2_bytes(local, tmp_path / "local") == expected
    assert _table2_bytes(on_ray, tmp_path / "ray") == expected


def test_run_settings_reject_unknown_controller_keys() -> None:
    with pytest.raises(ConfigError, match="controller"):
        RunSettings(controller=(("warp_drive", 1.0),))
    settings = RunSettings(controller=(("num_samples", 64), ("track", 7.0)))
    config = runs_module.navigator_config(settings)
    assert config.controller.num_samples == 64 and config.controller.weights.track == 7.0
    assert dataclasses.replace(settings, controller=()) == RunSettings()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_local_workers_end_when_the_process_that_spawned_them_is_killed(tmp_path: Path) -> None:
    import os
    import signal
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, sys, time\n"
        "from safenav.executor import LocalExecutor\n"
        "def job(path):\n"
        "    with open(path + '.tmp', 'w') as f:\n"
        "        f.write(str(os.getpid()))\n"
        "    os.replace(path + '.tmp', path)\n"
        "    time.sleep(120)\n"
        "if __name__ == '__main__':\n"
        "    list(LocalExecutor(2).map(job, [sys.argv[1] + '/a', sys.argv[1] + '/b']))\n"
    )
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    pid_files = [tmp_path / "a", tmp_path / "b"]
    deadline = time.monotonic() + 120
    while not all(p.is_file() for p in pid_files):
        assert time.monotonic() < deadline, "the workers never started"
        time.sleep(0.2)
    workers = [int(p.read_text()) for p in pid_files]
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=30)

    def alive(pid: int) -> bool:
        try:
            state = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return False
        return "\nState:\tZ" not in state  # a zombie has ended

    deadline = time.monotonic() + 30
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [pid for pid in workers if alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, "workers outlived the killed parent"


@pytest.mark.slow
def test_table1_seeds_trained_side_by_side_give_the_sequential_table(
    quick_run: tuple[Path, ReproduceConfig], tmp_path: Path
) -> None:
    # The quick run trains its two Table I seeds in two processes (workers = 2); one
    # process training them in turn writes the same bytes.
    first, config = quick_run
    assert config.pipeline.workers == 2 and len(config.table1.seeds) == 2
    out = tmp_path / "sequential"
    shutil.copytree(first, out)
    shutil.rmtree(next((out / "stages").glob("table1-*")))
    sequential = dataclasses.replace(
        config, pipeline=dataclasses.replace(config.pipeline, workers=1)
    )
    reproduce(sequential, out, executor=LocalExecutor(1), quiet=True, log=lambda _: None)
    assert (out / "table1.csv").read_bytes() == (first / "table1.csv").read_bytes()
