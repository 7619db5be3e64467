"""The vehicle's geometry and the one conversion between its two reference points.

The simulator reports the state of the centre of mass (CoM); the controller, its
dynamics models and footprints use the rear axle. Both states are
`[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]` with body-frame velocities, so
only the position and the lateral velocity differ (a rigid body: `v_rear = v_com +
omega x r`, with `r` the CoM-to-rear-axle vector)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "CG_BEHIND_FRONT_AXLE_M",
    "HALF_LENGTH_M",
    "HALF_WIDTH_M",
    "REAR_AXLE_TO_CG_M",
    "WHEELBASE_M",
    "WHEEL_FOOTPRINT_M",
    "rear_axle_position",
    "rear_axle_states",
    "wheels_about_centre_of_mass",
]

WHEELBASE_M = 2.7
CG_BEHIND_FRONT_AXLE_M = 1.3
REAR_AXLE_TO_CG_M = WHEELBASE_M - CG_BEHIND_FRONT_AXLE_M
HALF_LENGTH_M = 2.3
"""Half the body's length, about the CoM."""
HALF_WIDTH_M = 0.8
"""Half the body's width (the track: 1.6 m)."""

WHEEL_FOOTPRINT_M: tuple[tuple[float, float], ...] = (
    (0.0, 0.8),
    (0.0, -0.8),
    (2.7, 0.8),
    (2.7, -0.8),
)
"""The four wheels of a 2.7 m wheelbase, 1.6 m track car about its rear axle
(`safenav.control` samples the costmap there with this footprint)."""


def wheels_about_centre_of_mass() -> npt.NDArray[np.float32]:
    """`(4, 2)` wheel contact points in the body frame about the centre of mass (the
    simulator's pose reference)."""
    wheels = np.asarray(WHEEL_FOOTPRINT_M, dtype=np.float32).copy()
    wheels[:, 0] -= REAR_AXLE_TO_CG_M
    return wheels


def rear_axle_position(state_com: Any) -> npt.NDArray[np.float64]:
    """The rear axle's world `[x_m, y_m]` `(2,)` from one CoM state `(6,)` (the scalar
    form of `rear_axle_states`, for a driver's loop)."""
    yaw = float(state_com[2])
    position: npt.NDArray[np.float64] = state_com[:2] - REAR_AXLE_TO_CG_M * np.array(
        [math.cos(yaw), math.sin(yaw)]
    )
    return position


def rear_axle_states(states_com: Any) -> npt.NDArray[np.float64]:
    """CoM states `(N, 6)` or `(6,)` (the simulator's) -> rear-axle states `(N, 6)`,
    float64 (the controller's)."""
    out = np.array(states_com, dtype=np.float64, copy=True).reshape(-1, 6)
    yaw = out[:, 2]
    out[:, 0] -= REAR_AXLE_TO_CG_M * np.cos(yaw)
    out[:, 1] -= REAR_AXLE_TO_CG_M * np.sin(yaw)
    out[:, 4] -= REAR_AXLE_TO_CG_M * out[:, 5]
    return out
