"""The Rust kinematic bicycle against a plain numpy implementation."""

from __future__ import annotations

import numpy as np

import safenav


def numpy_bicycle(state, controls, dt, wheelbase, max_steer, tau):
    out = [np.array(state, np.float64)]
    s = out[0].copy()
    s[4] = 0.0
    out[0] = s.copy()
    blend = 1.0 - np.exp(-dt / tau)
    for steer, speed in controls:
        delta = np.clip(steer, -max_steer, max_steer)
        v = s[3] + (speed - s[3]) * blend
        rate = v * np.tan(delta) / wheelbase
        yaw = s[2] + rate * dt
        s = np.array([s[0] + v * np.cos(yaw) * dt, s[1] + v * np.sin(yaw) * dt, yaw, v, 0.0, rate])
        out.append(s.copy())
    return np.asarray(out)


def test_rollouts_match_numpy() -> None:
    rng = np.random.default_rng(0)
    model = safenav.KinematicBicycle(
        wheelbase_m=2.5, max_steer_rad=0.5, speed_time_constant_secs=0.4
    )
    start = np.array([1.0, -2.0, 0.4, 3.0, 0.7, 0.1], np.float32)
    controls = np.stack([rng.uniform(-0.7, 0.7, (33, 50)), rng.uniform(0, 12, (33, 50))], axis=-1)
    states, disagreement = model.rollout(start, controls.astype(np.float32), dt_secs=0.05)
    assert states.shape == (33, 51, 6) and disagreement.shape == (33, 50)
    assert np.all(disagreement == 0)
    for k in range(33):
        ref = numpy_bicycle(start, controls[k], 0.05, 2.5, 0.5, 0.4)
        np.testing.assert_allclose(states[k], ref, rtol=1e-4, atol=2e-4)
