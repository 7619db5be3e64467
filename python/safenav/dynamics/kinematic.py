"""The kinematic bicycle model, evaluated in Rust."""

from __future__ import annotations

from typing import Any

from safenav import _core
from safenav._conv import FloatArray, as_f32


class KinematicBicycle:
    """Kinematic bicycle about the rear axle with a first-order speed response.

    `steer` is clamped to `max_steer_rad`; `vx` relaxes to the speed command with
    time constant `speed_time_constant_secs`; `vy = 0`;
    `yaw_rate = vx * tan(steer) / wheelbase_m`.
    """

    __slots__ = ("_inner",)

    def __init__(
        self,
        *,
        wheelbase_m: float = 2.7,
        max_steer_rad: float = 0.6,
        speed_time_constant_secs: float = 0.5,
    ) -> None:
        self._inner = _core.KinematicBicycle(
            wheelbase_m=float(wheelbase_m),
            max_steer_rad=float(max_steer_rad),
            speed_time_constant_secs=float(speed_time_constant_secs),
        )

    @property
    def wheelbase_m(self) -> float:
        return self._inner.wheelbase_m

    @property
    def max_steer_rad(self) -> float:
        return self._inner.max_steer_rad

    @property
    def speed_time_constant_secs(self) -> float:
        return self._inner.speed_time_constant_secs

    @property
    def history_steps(self) -> int:
        return 1

    def rollout(
        self, start_state: Any, controls: Any, *, dt_secs: float
    ) -> tuple[FloatArray, FloatArray]:
        """Open-loop rollouts: `start_state` `(6,)`, `controls` `(num_samples, horizon, 2)`
        -> states `(num_samples, horizon + 1, 6)` and zero disagreement
        `(num_samples, horizon)`."""
        state = as_f32("start_state", start_state, (6,), finite=True)
        u = as_f32(
            "controls", controls, (None, None, 2), finite=True, describe="(num_samples, horizon, 2)"
        )
        return self._inner.rollout(state, u, dt_secs=float(dt_secs))

    def __repr__(self) -> str:
        return (
            f"KinematicBicycle(wheelbase_m={self.wheelbase_m:g}, "
            f"max_steer_rad={self.max_steer_rad:g}, "
            f"speed_time_constant_secs={self.speed_time_constant_secs:g})"
        )


__all__ = ["KinematicBicycle"]
