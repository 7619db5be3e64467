"""Closed-form Jensen-Renyi divergence of an ensemble of diagonal Gaussians."""

from __future__ import annotations

from typing import Any

from safenav import _core
from safenav._conv import FloatArray, as_f32
from safenav.errors import InvalidValueError, ShapeError


def jensen_renyi_divergence(means: Any, variances: Any) -> FloatArray:
    """JRD (quadratic Renyi entropy, Wang et al. 2009) of `E` diagonal Gaussians at
    each of `N` points: `means`, `variances` `(E, N, d)` -> `(N,)`, >= 0 and 0 when
    all members agree."""
    m = as_f32(
        "means", means, (None, None, None), finite=True, describe="(num_members, num_points, dim)"
    )
    v = as_f32(
        "variances",
        variances,
        (None, None, None),
        finite=True,
        describe="(num_members, num_points, dim)",
    )
    if m.shape != v.shape:
        raise ShapeError(f"variances: expected the shape of means {m.shape}, got {v.shape}")
    if (v <= 0).any():
        raise InvalidValueError("variances: must be > 0 everywhere")
    return _core.jensen_renyi_divergence(m, v)
