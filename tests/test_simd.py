"""The runtime CPU path (`SAFENAV_SIMD`): what a process asks for is what its kernels
take (or the best the CPU has below it), and every path the CPU has gives the
controller the same commands, on the kinematic model and on a PENN."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from safenav import _core

CPU_FLAGS = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
X86 = os.uname().machine == "x86_64"
HAS = {
    "portable": True,
    "avx2": X86 and " avx2" in CPU_FLAGS and " fma" in CPU_FLAGS,
    "avx512": X86 and " avx512f" in CPU_FLAGS and " avx512bw" in CPU_FLAGS,
}

# One process per path: the selection is read once per process. The script drives a
# kinematic and a PENN controller for a few commands and prints what they sent.
SCRIPT = r"""
import json, sys
import numpy as np
import safenav
from safenav import _core

rng = np.random.default_rng(0)
sizes = [20, 32, 32, 6]
weights = [rng.normal(0, 0.3, (5, i, o)).astype(np.float32) for i, o in zip(sizes, sizes[1:])]
biases = [rng.normal(0, 0.1, (5, o)).astype(np.float32) for o in sizes[1:]]
penn = safenav.EnsembleDynamics(
    weights, biases,
    input_mean=np.zeros(20, np.float32), input_std=np.ones(20, np.float32),
    output_mean=np.zeros(3, np.float32), output_std=np.full(3, 0.1, np.float32),
)
costmap = safenav.Costmap(
    {"stable": rng.uniform(0, 1, (100, 100)).astype(np.float32)},
    resolution_m=0.2, origin_m=(-5.0, -10.0),
)
out = {"path": _core.simd_path()}
for name, dynamics in (("kinematic", safenav.KinematicBicycle()), ("penn", penn)):
    config = safenav.ControllerConfig(num_samples=256, horizon_steps=20, seed=3, num_threads=2)
    ctrl = safenav.Controller(dynamics, config=config)
    ctrl.set_costmap(costmap)
    ctrl.set_reference_path(np.array([[0.0, 0.0], [30.0, 2.0]], np.float32))
    state = np.array([0.0, 0.0, 0.1, 3.0, 0.0, 0.0], np.float32)
    commands = [ctrl.command(state).tolist() for _ in range(4)]
    out[name] = commands
print(json.dumps(out))
"""


def _run(path: str) -> dict[str, object]:
    env = {**os.environ, "SAFENAV_SIMD": path}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_simd_path_names_one_of_the_paths() -> None:
    assert _core.simd_path() in ("portable", "avx2", "avx512")


@pytest.mark.parametrize("path", ["portable", "avx2", "avx512"])
def test_the_requested_path_is_taken_or_the_best_below_it(path: str) -> None:
    env = {**os.environ, "SAFENAV_SIMD": path}
    done = subprocess.run(
        [sys.executable, "-c", "from safenav import _core; print(_core.simd_path())"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    got = done.stdout.strip()
    order = ["portable", "avx2", "avx512"]
    want = max((p for p in order[: order.index(path) + 1] if HAS[p]), key=order.index)
    assert got == want, done.stderr


def test_every_path_gives_the_same_commands() -> None:
    """The kernels compute the same operations in the same order on every path, so
    the controller's commands agree bit for bit (kinematic and PENN)."""
    paths = [p for p in ("portable", "avx2", "avx512") if HAS[p]]
    if len(paths) < 2:
        pytest.skip("this CPU has one path only")
    results = {p: _run(p) for p in paths}
    for p in paths:
        assert results[p]["path"] == p
    reference = results[paths[0]]
    for p in paths[1:]:
        for model in ("kinematic", "penn"):
            np.testing.assert_array_equal(
                np.asarray(results[p][model]),
                np.asarray(reference[model]),
                err_msg=f"{model}: {p} differs from {paths[0]}",
            )
