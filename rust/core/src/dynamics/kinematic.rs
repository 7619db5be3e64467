//! Kinematic bicycle about the rear axle with a first-order speed response.
//!
//! `steer` is clamped to the steering limit; `vx` relaxes to the speed command with
//! time constant `speed_time_constant_secs` (exact discretisation of the first-order
//! lag); `vy = 0`; `yaw_rate = vx tan(steer) / wheelbase`. Pose is integrated with
//! semi-implicit Euler (new yaw rate, then new yaw for the position), as the
//! ensemble model does.

use super::VY;
use super::{Dynamics, RolloutChunk, RolloutStart, ACTION_DIM, SPEED_CMD, STATE_DIM, STEER};
use crate::error::{ensure_positive, Result};
use crate::fastmath::{clamp, fma, sin_cos, tan_quarter};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicBicycle {
    pub wheelbase_m: f32,
    pub max_steer_rad: f32,
    pub speed_time_constant_secs: f32,
}

impl KinematicBicycle {
    pub fn new(
        wheelbase_m: f32,
        max_steer_rad: f32,
        speed_time_constant_secs: f32,
    ) -> Result<Self> {
        ensure_positive("wheelbase_m", wheelbase_m)?;
        ensure_positive("max_steer_rad", max_steer_rad)?;
        if max_steer_rad >= std::f32::consts::FRAC_PI_2 {
            return Err(crate::Error::value(
                "max_steer_rad",
                format!("must be < pi/2, got {max_steer_rad}"),
            ));
        }
        ensure_positive("speed_time_constant_secs", speed_time_constant_secs)?;
        Ok(Self {
            wheelbase_m,
            max_steer_rad,
            speed_time_constant_secs,
        })
    }

    /// Advances `num_samples` SoA states one step (`state`/`next`: `(STATE_DIM, n)`).
    /// `QUARTER`: the steering limit is at most pi/4, so `tan` is one polynomial.
    /// `FULL`: writes the (zero) `vy` row and the yaw rate, which the
    /// controller's own rollouts skip (`rollout_for_controller`).
    #[inline(always)]
    fn step<const QUARTER: bool, const FULL: bool>(
        &self,
        state: &[f32],
        control: &[f32],
        next: &mut [f32],
        n: usize,
        dt_secs: f32,
    ) {
        let blend = 1.0 - (-dt_secs / self.speed_time_constant_secs).exp();
        let inv_wheelbase = 1.0 / self.wheelbase_m;
        let (x, rest) = state.split_at(n);
        let (y, rest) = rest.split_at(n);
        let (yaw, rest) = rest.split_at(n);
        let vx = &rest[..n];
        let steer = &control[STEER * n..][..n];
        let speed_cmd = &control[SPEED_CMD * n..][..n];
        let (nx, rest) = next.split_at_mut(n);
        let (ny, rest) = rest.split_at_mut(n);
        let (nyaw, rest) = rest.split_at_mut(n);
        let (nvx, rest) = rest.split_at_mut(n);
        let (nvy, nrate) = rest.split_at_mut(n);
        for k in 0..n {
            let delta = clamp(steer[k], -self.max_steer_rad, self.max_steer_rad);
            let v = fma(speed_cmd[k] - vx[k], blend, vx[k]);
            let tan_delta = if QUARTER {
                tan_quarter(delta)
            } else {
                let (sd, cd) = sin_cos(delta);
                sd / cd
            };
            let rate = v * tan_delta * inv_wheelbase;
            let heading = fma(rate, dt_secs, yaw[k]);
            let (sh, ch) = sin_cos(heading);
            let distance = v * dt_secs;
            nx[k] = fma(distance, ch, x[k]);
            ny[k] = fma(distance, sh, y[k]);
            nyaw[k] = heading;
            nvx[k] = v;
            if FULL {
                nvy[k] = 0.0;
                nrate[k] = rate;
            }
        }
    }
}

crate::simd::multiversion! {
fn rollout_kernel<'a>(
    model: &KinematicBicycle,
    dt_secs: f32,
    chunk: &mut RolloutChunk<'a>,
    full: bool,
) {
    let n = chunk.num_samples;
    let quarter = model.max_steer_rad <= std::f32::consts::FRAC_PI_4;
    for t in 0..chunk.horizon_steps {
        let (done, todo) = chunk.states.split_at_mut((t + 1) * STATE_DIM * n);
        let state = &done[t * STATE_DIM * n..];
        let control = &chunk.controls[t * ACTION_DIM * n..][..ACTION_DIM * n];
        let next = &mut todo[..STATE_DIM * n];
        match (quarter, full) {
            (true, true) => model.step::<true, true>(state, control, next, n, dt_secs),
            (true, false) => model.step::<true, false>(state, control, next, n, dt_secs),
            (false, true) => model.step::<false, true>(state, control, next, n, dt_secs),
            (false, false) => model.step::<false, false>(state, control, next, n, dt_secs),
        }
    }
}
}

impl KinematicBicycle {
    /// `rollout` for the controller's own chunks: the same `x`, `y`, `yaw` and `vx`
    /// rows, the ones its cost pass reads, but after `t = 0` none of the `vy` and
    /// yaw-rate rows (a third of the stores). `Controller::sampled_rollouts` rolls
    /// the requested samples out again in full.
    pub(crate) fn rollout_for_controller(
        &self,
        start: &RolloutStart,
        dt_secs: f32,
        chunk: &mut RolloutChunk<'_>,
    ) {
        self.start_rows(start, chunk);
        rollout_kernel(self, dt_secs, chunk, false);
    }

    fn start_rows(&self, start: &RolloutStart, chunk: &mut RolloutChunk<'_>) {
        let n = chunk.num_samples;
        for s in 0..STATE_DIM {
            chunk.states[s * n..(s + 1) * n].fill(start.state[s]);
        }
        // The kinematic model has no lateral slip: start from its own manifold.
        chunk.states[VY * n..(VY + 1) * n].fill(0.0);
        chunk.disagreement.fill(0.0);
    }
}

impl Dynamics for KinematicBicycle {
    fn as_kinematic(&self) -> Option<&KinematicBicycle> {
        Some(self)
    }

    fn rollout(&self, start: &RolloutStart, dt_secs: f32, chunk: &mut RolloutChunk<'_>) {
        self.start_rows(start, chunk);
        rollout_kernel(self, dt_secs, chunk, true);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{VX, X, Y, YAW};

    fn roll(
        model: &KinematicBicycle,
        start: [f32; 6],
        controls: &[[f32; 2]],
        dt: f32,
    ) -> Vec<[f32; 6]> {
        let horizon = controls.len();
        let flat: Vec<f32> = controls.iter().flat_map(|c| c.iter().copied()).collect();
        let mut states = vec![0.0; (horizon + 1) * STATE_DIM];
        let mut disagreement = vec![1.0; horizon];
        let mut chunk = RolloutChunk {
            num_samples: 1,
            horizon_steps: horizon,
            first_sample: 0,
            iteration: 0,
            seed: 0,
            controls: &flat,
            states: &mut states,
            disagreement: &mut disagreement,
        };
        let begin = RolloutStart {
            state: start,
            ..Default::default()
        };
        model.rollout(&begin, dt, &mut chunk);
        assert!(disagreement.iter().all(|d| *d == 0.0));
        states
            .chunks_exact(STATE_DIM)
            .map(|s| s.try_into().unwrap())
            .collect()
    }

    #[test]
    fn straight_line_at_constant_speed() {
        let model = KinematicBicycle::new(2.7, 0.6, 0.5).unwrap();
        let traj = roll(
            &model,
            [1.0, 2.0, 0.3, 5.0, 0.0, 0.0],
            &[[0.0, 5.0]; 20],
            0.1,
        );
        let last = traj[20];
        assert!((last[X] - (1.0 + 10.0 * 0.3f32.cos())).abs() < 1e-4);
        assert!((last[Y] - (2.0 + 10.0 * 0.3f32.sin())).abs() < 1e-4);
        assert!((last[YAW] - 0.3).abs() < 1e-6);
    }

    #[test]
    fn speed_follows_first_order_lag() {
        let model = KinematicBicycle::new(2.7, 0.6, 0.5).unwrap();
        let traj = roll(&model, [0.0; 6], &[[0.0, 8.0]; 10], 0.1);
        let expected = 8.0 * (1.0 - (-1.0f32 / 0.5).exp());
        assert!((traj[10][VX] - expected).abs() < 1e-4);
    }

    #[test]
    fn steady_turn_has_radius_wheelbase_over_tan_steer() {
        let model = KinematicBicycle::new(2.7, 0.6, 0.01).unwrap();
        let steer = 0.2f32;
        let traj = roll(
            &model,
            [0.0, 0.0, 0.0, 4.0, 0.0, 0.0],
            &[[steer, 4.0]; 2000],
            0.005,
        );
        let radius = 2.7 / steer.tan();
        // The rear axle circles about (0, radius).
        for s in &traj[100..] {
            let r = (s[X].powi(2) + (s[Y] - radius).powi(2)).sqrt();
            assert!((r - radius).abs() / radius < 1e-2, "radius {r} vs {radius}");
        }
    }

    /// Steering limits above pi/4 take the `sin / cos` branch: same turn.
    #[test]
    fn wide_steering_limits_agree_with_narrow_ones_below_both() {
        let narrow = KinematicBicycle::new(2.7, 0.6, 0.5).unwrap();
        let wide = KinematicBicycle::new(2.7, 1.2, 0.5).unwrap();
        let controls: Vec<[f32; 2]> = (0..50)
            .map(|t| [0.5 * (t as f32 * 0.2).sin(), 6.0])
            .collect();
        let start = [0.0, 0.0, 0.2, 5.0, 0.0, 0.0];
        let (a, b) = (
            roll(&narrow, start, &controls, 0.1),
            roll(&wide, start, &controls, 0.1),
        );
        for (sa, sb) in a.iter().zip(&b) {
            for s in 0..STATE_DIM {
                assert!((sa[s] - sb[s]).abs() < 1e-4, "{sa:?} vs {sb:?}");
            }
        }
    }

    #[test]
    fn steering_is_clamped() {
        let model = KinematicBicycle::new(2.7, 0.3, 0.5).unwrap();
        let a = roll(
            &model,
            [0.0, 0.0, 0.0, 5.0, 0.0, 0.0],
            &[[1.2, 5.0]; 5],
            0.1,
        );
        let b = roll(
            &model,
            [0.0, 0.0, 0.0, 5.0, 0.0, 0.0],
            &[[0.3, 5.0]; 5],
            0.1,
        );
        assert_eq!(a, b);
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        assert!(KinematicBicycle::new(0.0, 0.5, 0.5).is_err());
        assert!(KinematicBicycle::new(2.7, 1.6, 0.5).is_err());
        assert!(KinematicBicycle::new(2.7, 0.5, f32::NAN).is_err());
    }
}
