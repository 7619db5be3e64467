"""The Python/Rust boundary: the error tree, named errors for bad input, and
hypothesis fuzzing that nothing but a SafenavError (never a panic) comes out."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import safenav
from fuzzing import fuzz, watchdog
from safenav import errors

FUZZ = fuzz(150)


def test_error_tree() -> None:
    for name in errors.__all__:
        assert issubclass(getattr(errors, name), safenav.SafenavError)
    for cls in (safenav.ConfigError, safenav.ShapeError, safenav.InvalidValueError):
        assert issubclass(cls, ValueError)
    assert not issubclass(safenav.CheckpointError, ValueError)


def ctrl(**config: object) -> safenav.Controller:
    cfg = safenav.ControllerConfig(**{"num_samples": 64, "horizon_steps": 8, **config})  # type: ignore[arg-type]
    return safenav.Controller(safenav.KinematicBicycle(), config=cfg)


@pytest.mark.parametrize(
    ("state", "error", "match"),
    [
        ([0, 0, 0, np.nan, 0, 0], safenav.InvalidValueError, "state: must be finite"),
        ([0, 0, np.inf, 1, 0, 0], safenav.InvalidValueError, "state: must be finite"),
        ([0, 0, 0], safenav.ShapeError, r"state: expected shape \(6,\)"),
        (np.zeros((2, 6)), safenav.ShapeError, "state"),
        ("fast", safenav.ShapeError, "state"),
    ],
)
def test_bad_states(state, error, match) -> None:
    with pytest.raises(error, match=match):
        ctrl().command(state)


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"num_samples": 0}, "num_samples"),
        ({"horizon_steps": 0}, "horizon_steps"),
        ({"dt_secs": 0.0}, "dt_secs"),
        ({"temperature": -1.0}, "temperature"),
        ({"noise_std": (-0.1, 1.0)}, "noise_std"),
        ({"action_min": (1.0, 0.0), "action_max": (0.5, 10.0)}, "action_min"),
        ({"action_rate_max": (0.0, 1.0)}, "action_rate_max"),
        ({"pure_noise_fraction": 1.0}, "pure_noise_fraction"),
        ({"num_threads": 0}, "num_threads"),
        ({"footprint_m": ()}, "footprint_m"),
        ({"mode": "race"}, "mode"),
        ({"weights": safenav.CostWeights(track=-1.0)}, "weights"),
        ({"weights": safenav.CostWeights(disagreement_reject=0.0)}, "disagreement_reject"),
    ],
)
def test_bad_configs(config, match) -> None:
    with pytest.raises(safenav.SafenavError, match=match) as caught:
        ctrl(**config)
    assert isinstance(caught.value, ValueError)


def test_bad_paths_and_dynamics() -> None:
    c = ctrl()
    with pytest.raises(safenav.ShapeError, match="waypoints_xy"):
        c.set_reference_path(np.zeros((0, 2)))
    with pytest.raises(safenav.ShapeError, match="waypoints_xy"):
        c.set_reference_path(np.zeros((5, 3)))
    with pytest.raises(safenav.InvalidValueError, match="waypoints_xy"):
        c.set_reference_path([[0, 0], [np.nan, 1]])
    with pytest.raises(safenav.ConfigError, match="dynamics"):
        safenav.Controller("bicycle")  # type: ignore[arg-type]
    with pytest.raises(safenav.ConfigError, match="costmap"):
        c.set_costmap(np.zeros((3, 3)))  # type: ignore[arg-type]
    with pytest.raises(safenav.InvalidValueError, match="wheelbase_m"):
        safenav.KinematicBicycle(wheelbase_m=-2.7)


def test_ensemble_weights_that_disagree() -> None:
    w0 = np.zeros((5, 20, 40), np.float32)
    b0 = np.zeros((5, 40), np.float32)
    w1 = np.zeros((5, 41, 6), np.float32)  # does not chain with 40
    b1 = np.zeros((5, 6), np.float32)
    common = {
        "input_mean": np.zeros(20),
        "input_std": np.ones(20),
        "output_mean": np.zeros(3),
        "output_std": np.ones(3),
    }
    with pytest.raises(safenav.ShapeError, match=r"layers\[1\]|weights\[1\]"):
        safenav.EnsembleDynamics([w0, w1], [b0, b1], **common)
    with pytest.raises(safenav.ShapeError, match=r"biases\[0\]"):
        safenav.EnsembleDynamics([w0], [np.zeros((5, 7), np.float32)], **common)
    with pytest.raises(safenav.ShapeError, match="members"):
        safenav.EnsembleDynamics(
            [w0, np.zeros((4, 40, 6), np.float32)], [b0, np.zeros((4, 6), np.float32)], **common
        )
    with pytest.raises(safenav.ConfigError, match="activation"):
        safenav.EnsembleDynamics(
            [w0, np.zeros((5, 40, 6), np.float32)], [b0, b1], activation="gelu", **common
        )
    with pytest.raises(safenav.ConfigError, match="propagation"):
        safenav.EnsembleDynamics(
            [w0, np.zeros((5, 40, 6), np.float32)], [b0, b1], propagation="best", **common
        )


def assert_safenav_error_or_ok(call) -> None:
    """`call()` raises a SafenavError or returns an array of finite numbers (None for
    nothing to check), within the watchdog's time."""
    try:
        with watchdog():
            out = call()
    except BaseException as error:  # PanicException is a BaseException
        assert isinstance(error, safenav.SafenavError), f"{type(error).__name__}: {error}"
        return
    if out is not None:
        assert np.all(np.isfinite(out)), out


float_arrays = st.sampled_from([np.float32, np.float64, np.int32]).flatmap(
    lambda dtype: hnp.arrays(
        dtype=dtype,
        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7),
        elements=hnp.from_dtype(np.dtype(dtype)),
    )
)


@FUZZ
@given(state=float_arrays)
def test_fuzz_command(state) -> None:
    c = ctrl()
    assert_safenav_error_or_ok(lambda: c.command(state))


@FUZZ
@given(
    layer=float_arrays,
    other=float_arrays,
    resolution=st.floats(allow_nan=True, allow_infinity=True),
    origin=st.tuples(st.floats(), st.floats()),
    x=st.floats(),
    y=st.floats(),
)
def test_fuzz_costmap(layer, other, resolution, origin, x, y) -> None:
    def build_and_use() -> None:
        costmap = safenav.Costmap(
            {"stable": layer, "track": other}, resolution_m=resolution, origin_m=origin
        )
        costmap.sample([[x, y]])
        c = ctrl()
        c.set_costmap(costmap)
        return c.command([x if np.isfinite(x) else 0.0, 0, 0, 1, 0, 0])

    assert_safenav_error_or_ok(build_and_use)


@FUZZ
@given(path=float_arrays)
def test_fuzz_reference_path(path) -> None:
    c = ctrl()

    def use() -> None:
        c.set_reference_path(path)
        return c.command([0, 0, 0, 1, 0, 0])

    assert_safenav_error_or_ok(use)


@FUZZ
@given(means=float_arrays, variances=float_arrays)
def test_fuzz_jrd(means, variances) -> None:
    def divergence() -> np.ndarray:
        jrd = safenav.jensen_renyi_divergence(means, variances)
        assert np.all(jrd >= -1e-5), jrd  # a divergence: >= 0 up to rounding
        return jrd

    assert_safenav_error_or_ok(divergence)


@FUZZ
@given(
    members=st.integers(0, 3),
    widths=st.lists(st.integers(0, 6), min_size=1, max_size=4),
    history=st.integers(-1, 3),
    log_std=st.tuples(st.floats(-30, 5), st.floats(-30, 5)),
    inputs=float_arrays,
)
def test_fuzz_ensemble(members, widths, history, log_std, inputs) -> None:
    def build_and_use() -> None:
        dims = [max(history, 0) * 5, *widths, 6]
        weights = [np.zeros((members, a, b), np.float32) for a, b in itertools.pairwise(dims)]
        biases = [np.zeros((members, b), np.float32) for b in dims[1:]]
        n = max(history, 0) * 5
        model = safenav.EnsembleDynamics(
            weights,
            biases,
            history_steps=history,
            input_mean=np.zeros(n),
            input_std=np.ones(n),
            output_mean=np.zeros(3),
            output_std=np.ones(3),
            log_std_min=log_std[0],
            log_std_max=log_std[1],
        )
        mean, std = model.forward(inputs)
        assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)
        c = safenav.Controller(
            model, config=safenav.ControllerConfig(num_samples=8, horizon_steps=3)
        )
        return c.command([0, 0, 0, 1, 0, 0])

    assert_safenav_error_or_ok(build_and_use)
