//! The rollout driver of [`EnsembleModel`] as a [`Dynamics`]: per step, the
//! normalised history input, the members' forward pass, the JRD of their Gaussians
//! and the propagated state (semi-implicit Euler), plus the member hash of the
//! sampled propagation modes.

use super::kernels::pad_samples;
use super::model::Workspace;
use super::{EnsembleModel, Propagation, OUTPUT_DIM, PREDICTED_DIM, STEP_FEATURES};
use crate::dynamics::{Dynamics, RolloutChunk, RolloutStart, ACTION_DIM, STATE_DIM, VX, X, Y, YAW};
use crate::jrd::{jrd_soa_from_log_std, jrd_soa_scratch_len, SoaGaussians};
use crate::rng::mix64;

/// Pure hash of `(seed, iteration, sample[, step])` to a member index in `0..num_members`.
fn member_index(
    seed: u64,
    iteration: u64,
    sample: u64,
    step: Option<u64>,
    num_members: usize,
) -> usize {
    // A fixed domain tag keeps these draws distinct from other users of the same seed.
    let mut h = mix64(seed ^ 0x50454E4E_454E5331); // "PENNENS1"
    h = mix64(h ^ iteration);
    h = mix64(h ^ sample);
    if let Some(t) = step {
        h = mix64(h ^ t);
    }
    // Multiply-shift maps the top 32 bits to 0..num_members without a division.
    (((h >> 32) * num_members as u64) >> 32) as usize
}

impl Dynamics for EnsembleModel {
    fn history_steps(&self) -> usize {
        self.spec.history_steps
    }

    fn has_disagreement(&self) -> bool {
        true
    }

    fn rollout(&self, start: &RolloutStart, dt_secs: f32, chunk: &mut RolloutChunk<'_>) {
        let n = chunk.num_samples;
        let horizon = chunk.horizon_steps;
        assert_eq!(
            chunk.controls.len(),
            horizon * ACTION_DIM * n,
            "controls: (horizon, 2, n)"
        );
        assert_eq!(
            chunk.states.len(),
            (horizon + 1) * STATE_DIM * n,
            "states: (horizon + 1, 6, n)"
        );
        assert_eq!(
            chunk.disagreement.len(),
            horizon * n,
            "disagreement: (horizon, n)"
        );
        for (c, &v) in start.state.iter().enumerate() {
            chunk.states[c * n..(c + 1) * n].fill(v);
        }
        if n == 0 || horizon == 0 {
            return;
        }

        let spec = &self.spec;
        let e = spec.num_members;
        let hist = spec.history_steps;
        let stride = pad_samples(n);
        let mut ws = Workspace::new(self, stride);
        let mut jrd_scratch = vec![0.0f32; jrd_soa_scratch_len(e, n)];
        let fixed_member: Vec<usize> = match spec.propagation {
            Propagation::FixedMemberPerSample => (0..n)
                .map(|k| {
                    member_index(
                        chunk.seed,
                        chunk.iteration,
                        (chunk.first_sample + k) as u64,
                        None,
                        e,
                    )
                })
                .collect(),
            _ => Vec::new(),
        };
        // Past (state, action) pairs aligned at their newest ends.
        let past_len = start.past_states.len().min(start.past_actions.len());
        let past_states = &start.past_states[start.past_states.len() - past_len..];
        let past_actions = &start.past_actions[start.past_actions.len() - past_len..];
        let controls = chunk.controls;
        let (om, os) = (&spec.output_mean, &spec.output_std);
        let inv_e = 1.0 / e as f32;

        for t in 0..horizon {
            // Normalised, feature-major network input for step t (pad columns stay 0).
            for h in 0..hist {
                let tau = t as isize - (hist - 1 - h) as isize;
                for f in 0..STEP_FEATURES {
                    let col = h * STEP_FEATURES + f;
                    let (m, s) = (spec.input_mean[col], spec.input_std[col]);
                    let row = &mut ws.plain_input[col * stride..col * stride + n];
                    if tau >= 0 {
                        let tau = tau as usize;
                        let src = if f < PREDICTED_DIM {
                            &chunk.states[(tau * STATE_DIM + VX + f) * n..][..n]
                        } else {
                            &controls[(tau * ACTION_DIM + f - PREDICTED_DIM) * n..][..n]
                        };
                        for (dst, &v) in row.iter_mut().zip(src) {
                            *dst = (v - m) / s;
                        }
                    } else if past_len == 0 {
                        if f < PREDICTED_DIM {
                            row.fill((start.state[VX + f] - m) / s);
                        } else {
                            let src = &controls[(f - PREDICTED_DIM) * n..][..n];
                            for (dst, &v) in row.iter_mut().zip(src) {
                                *dst = (v - m) / s;
                            }
                        }
                    } else {
                        let p = (past_len as isize + tau).max(0) as usize;
                        let v = if f < PREDICTED_DIM {
                            past_states[p][VX + f]
                        } else {
                            past_actions[p][f - PREDICTED_DIM]
                        };
                        row.fill((v - m) / s);
                    }
                }
            }

            ws.block_input(hist * STEP_FEATURES);
            self.forward_members(&mut ws, n);

            let gaussians = SoaGaussians {
                mean: &ws.out,
                log_std: &ws.out[PREDICTED_DIM * stride..],
                member_stride: OUTPUT_DIM * stride,
                dim_stride: stride,
                num_members: e,
                dim: PREDICTED_DIM,
            };
            jrd_soa_from_log_std(
                &gaussians,
                &mut jrd_scratch,
                &mut chunk.disagreement[t * n..(t + 1) * n],
            );

            let (done, next) = chunk.states.split_at_mut((t + 1) * STATE_DIM * n);
            let cur = &done[t * STATE_DIM * n..];
            for k in 0..n {
                let mut new_vel = [0.0f32; PREDICTED_DIM];
                let mu = |m: usize, d: usize| ws.out[(m * OUTPUT_DIM + d) * stride + k];
                match spec.propagation {
                    Propagation::Mean => {
                        for (d, v) in new_vel.iter_mut().enumerate() {
                            let mut sum = 0.0;
                            for m in 0..e {
                                sum += mu(m, d) * os[d] + om[d];
                            }
                            *v = cur[(VX + d) * n + k] + sum * inv_e;
                        }
                    }
                    Propagation::RandomMemberPerStep | Propagation::FixedMemberPerSample => {
                        let m = if spec.propagation == Propagation::FixedMemberPerSample {
                            fixed_member[k]
                        } else {
                            let sample = (chunk.first_sample + k) as u64;
                            member_index(chunk.seed, chunk.iteration, sample, Some(t as u64), e)
                        };
                        for (d, v) in new_vel.iter_mut().enumerate() {
                            *v = cur[(VX + d) * n + k] + (mu(m, d) * os[d] + om[d]);
                        }
                    }
                }
                let [vx, vy, yaw_rate] = new_vel;
                let yaw = cur[YAW * n + k] + yaw_rate * dt_secs;
                let (sin, cos) = yaw.sin_cos();
                next[X * n + k] = cur[X * n + k] + (vx * cos - vy * sin) * dt_secs;
                next[Y * n + k] = cur[Y * n + k] + (vx * sin + vy * cos) * dt_secs;
                next[YAW * n + k] = yaw;
                for (d, &v) in new_vel.iter().enumerate() {
                    next[(VX + d) * n + k] = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::ensemble::fixtures::{random_layers, random_model, spec, values};
    use crate::dynamics::ensemble::{Activation, EnsembleLayer};
    use crate::dynamics::{SPEED_CMD, STEER, VY, YAW_RATE};

    /// A whole rollout (input normalisation, network, JRD, integration) gives the
    /// same bits on every CPU path.
    #[test]
    fn rollouts_agree_across_cpu_paths() {
        for (act, prop) in [
            (Activation::Relu, Propagation::Mean),
            (Activation::Silu, Propagation::RandomMemberPerStep),
            (Activation::Tanh, Propagation::FixedMemberPerSample),
        ] {
            let model = random_model(5, 3, act, prop, &[40, 80, 120, 40], 17);
            let (n, horizon) = (100, 6);
            let controls = controls_for(0, n, horizon);
            let run = |path| {
                crate::simd::with_path(path, || {
                    run_rollout(&model, &start(), &controls, n, horizon, 0)
                })
                .expect("supported path")
            };
            let (want_states, want_d) = run(crate::simd::Path::Portable);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            for path in crate::simd::supported_paths() {
                let (states, d) = run(path);
                assert_eq!(bits(&states), bits(&want_states), "{path} {act:?}");
                assert_eq!(bits(&d), bits(&want_d), "{path} {act:?}");
            }
        }
    }

    fn run_rollout(
        model: &EnsembleModel,
        start: &RolloutStart,
        controls: &[f32],
        n: usize,
        horizon: usize,
        first_sample: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut states = vec![f32::NAN; (horizon + 1) * STATE_DIM * n];
        let mut disagreement = vec![f32::NAN; horizon * n];
        let mut chunk = RolloutChunk {
            num_samples: n,
            horizon_steps: horizon,
            first_sample,
            iteration: 3,
            seed: 1234,
            controls,
            states: &mut states,
            disagreement: &mut disagreement,
        };
        model.rollout(start, 0.1, &mut chunk);
        (states, disagreement)
    }

    /// Controls `(horizon, 2, n)` for samples `first..first + n` of a global set.
    fn controls_for(first: usize, n: usize, horizon: usize) -> Vec<f32> {
        let mut c = vec![0.0; horizon * ACTION_DIM * n];
        for t in 0..horizon {
            for k in 0..n {
                let g = ((first + k) * horizon + t) as u64;
                c[(t * ACTION_DIM + STEER) * n + k] = values(g, 1, 0.4)[0];
                c[(t * ACTION_DIM + SPEED_CMD) * n + k] = 5.0 + values(g + 99_999, 1, 1.0)[0];
            }
        }
        c
    }

    fn start() -> RolloutStart {
        RolloutStart {
            state: [1.0, -2.0, 0.3, 5.0, 0.2, 0.1],
            past_states: vec![
                [0.0, 0.0, 0.2, 4.8, 0.1, 0.05],
                [0.5, -1.0, 0.25, 4.9, 0.15, 0.08],
            ],
            past_actions: vec![[0.05, 5.0], [0.1, 5.2]],
        }
    }

    #[test]
    fn zero_network_drives_straight() {
        // One member, zero weights and biases: mu = 0, so velocity delta = output_mean = 0.
        let mut s = spec(1, 1, Activation::Relu, Propagation::Mean);
        s.output_mean = vec![0.0; 3];
        let layers = vec![
            EnsembleLayer {
                in_dim: 5,
                out_dim: 8,
                weight: vec![0.0; 40],
                bias: vec![0.0; 8],
            },
            EnsembleLayer {
                in_dim: 8,
                out_dim: 6,
                weight: vec![0.0; 48],
                bias: vec![0.0; 6],
            },
        ];
        let model = EnsembleModel::new(s, layers).unwrap();
        let (n, horizon) = (19, 7);
        let mut st = start();
        st.state[YAW_RATE] = 0.0;
        let (states, disagreement) =
            run_rollout(&model, &st, &controls_for(0, n, horizon), n, horizon, 0);
        assert!(disagreement.iter().all(|&d| d == 0.0));
        let [x0, y0, yaw, vx, vy, _] = st.state;
        let dt = 0.1f64;
        for t in 0..=horizon {
            let tf = t as f64;
            let want_x = f64::from(x0)
                + tf * dt
                    * (f64::from(vx) * f64::from(yaw).cos() - f64::from(vy) * f64::from(yaw).sin());
            let want_y = f64::from(y0)
                + tf * dt
                    * (f64::from(vx) * f64::from(yaw).sin() + f64::from(vy) * f64::from(yaw).cos());
            for k in 0..n {
                let at = |c: usize| states[(t * STATE_DIM + c) * n + k];
                assert!((f64::from(at(X)) - want_x).abs() < 1e-5, "x at {t}");
                assert!((f64::from(at(Y)) - want_y).abs() < 1e-5, "y at {t}");
                assert_eq!(at(YAW), yaw);
                assert_eq!([at(VX), at(VY), at(YAW_RATE)], [vx, vy, 0.0]);
            }
        }
    }

    #[test]
    fn constant_delta_integrates_semi_implicitly() {
        // Zero weights, output bias b: delta = b * output_std + output_mean every step.
        let s = spec(1, 2, Activation::Tanh, Propagation::RandomMemberPerStep);
        let bias = vec![0.5, -1.0, 2.0, 0.0, 0.0, 0.0];
        let delta: Vec<f32> = (0..3)
            .map(|k| bias[k] * s.output_std[k] + s.output_mean[k])
            .collect();
        let layers = vec![EnsembleLayer {
            in_dim: 10,
            out_dim: 6,
            weight: vec![0.0; 60],
            bias,
        }];
        let model = EnsembleModel::new(s, layers).unwrap();
        let (n, horizon) = (3, 5);
        let st = start();
        let (states, _) = run_rollout(&model, &st, &controls_for(0, n, horizon), n, horizon, 0);
        let dt = 0.1f32;
        let mut want = st.state;
        for t in 1..=horizon {
            for k in 0..3 {
                want[VX + k] += delta[k];
            }
            want[YAW] += want[YAW_RATE] * dt;
            let (sin, cos) = want[YAW].sin_cos();
            want[X] += (want[VX] * cos - want[VY] * sin) * dt;
            want[Y] += (want[VX] * sin + want[VY] * cos) * dt;
            for k in 0..n {
                for c in 0..STATE_DIM {
                    let got = states[(t * STATE_DIM + c) * n + k];
                    assert!(
                        (got - want[c]).abs() < 1e-5,
                        "t {t} c {c}: {got} vs {}",
                        want[c]
                    );
                }
            }
        }
    }

    /// The documented history rule, built by hand and checked through `forward`.
    #[test]
    fn rollout_history_matches_forward() {
        for past in [0usize, 1, 2] {
            let model = random_model(1, 4, Activation::Silu, Propagation::Mean, &[9], 21);
            let (n, horizon) = (5, 6);
            let mut st = start();
            st.past_states.truncate(past);
            st.past_actions.truncate(past);
            let controls = controls_for(0, n, horizon);
            let (states, _) = run_rollout(&model, &st, &controls, n, horizon, 0);
            for t in 0..horizon {
                for k in 0..n {
                    let mut input = Vec::new();
                    for tau in t as isize - 3..=t as isize {
                        let (vel, act): ([f32; 3], [f32; 2]) = if tau >= 0 {
                            let tau = tau as usize;
                            let s = |c: usize| states[(tau * STATE_DIM + c) * n + k];
                            let a = |c: usize| controls[(tau * ACTION_DIM + c) * n + k];
                            ([s(VX), s(VY), s(YAW_RATE)], [a(STEER), a(SPEED_CMD)])
                        } else if past == 0 {
                            let a = |c: usize| controls[c * n + k];
                            (
                                [st.state[VX], st.state[VY], st.state[YAW_RATE]],
                                [a(STEER), a(SPEED_CMD)],
                            )
                        } else {
                            let p = (past as isize + tau).max(0) as usize;
                            let ps = st.past_states[p];
                            ([ps[VX], ps[VY], ps[YAW_RATE]], st.past_actions[p])
                        };
                        input.extend_from_slice(&vel);
                        input.extend_from_slice(&act);
                    }
                    let (mut mean, mut std) = ([0.0f32; 3], [0.0f32; 3]);
                    model.forward(&input, 1, &mut mean, &mut std).unwrap();
                    for d in 0..3 {
                        let got = states[((t + 1) * STATE_DIM + VX + d) * n + k];
                        assert!(
                            (got - mean[d]).abs() <= 1e-5 * mean[d].abs().max(1.0),
                            "past {past} t {t}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn chunking_does_not_change_results() {
        for prop in [
            Propagation::Mean,
            Propagation::RandomMemberPerStep,
            Propagation::FixedMemberPerSample,
        ] {
            let model = random_model(5, 4, Activation::Relu, prop, &[40, 80, 120, 40], 8);
            let horizon = 9;
            let st = start();
            let (whole_states, whole_d) =
                run_rollout(&model, &st, &controls_for(0, 128, horizon), 128, horizon, 0);
            // n = 1 takes the single-sample kernel.
            for (first, n) in [(0, 64), (64, 64), (0, 1), (77, 1)] {
                let (states, d) = run_rollout(
                    &model,
                    &st,
                    &controls_for(first, n, horizon),
                    n,
                    horizon,
                    first,
                );
                for t in 0..=horizon {
                    for c in 0..STATE_DIM {
                        let part = &states[(t * STATE_DIM + c) * n..][..n];
                        let whole = &whole_states[(t * STATE_DIM + c) * 128 + first..][..n];
                        assert_eq!(part, whole, "{prop:?} t {t} c {c}");
                    }
                }
                for t in 0..horizon {
                    assert_eq!(&d[t * n..(t + 1) * n], &whole_d[t * 128 + first..][..n]);
                }
            }
            assert!(whole_d.iter().all(|&v| v.is_finite() && v >= 0.0));
            assert!(whole_d.iter().any(|&v| v > 0.0));
        }
    }

    #[test]
    fn disagreement_matches_exact_jrd() {
        let model = random_model(4, 2, Activation::Tanh, Propagation::Mean, &[16], 31);
        let (n, horizon) = (21, 1);
        let st = start();
        let controls = controls_for(0, n, horizon);
        let (_, d) = run_rollout(&model, &st, &controls, n, horizon, 0);
        // Rebuild the step-0 inputs (past = 2 entries, history 2) and the network outputs.
        let mut stride_ws = Workspace::new(&model, pad_samples(n));
        let input_dim = model.input_dim();
        for k in 0..n {
            let ps = st.past_states[1];
            let raw = [
                ps[VX],
                ps[VY],
                ps[YAW_RATE],
                st.past_actions[1][0],
                st.past_actions[1][1],
                st.state[VX],
                st.state[VY],
                st.state[YAW_RATE],
                controls[k],
                controls[n + k],
            ];
            for (f, &v) in raw.iter().enumerate() {
                stride_ws.plain_input[f * stride_ws.stride + k] =
                    (v - model.spec.input_mean[f]) / model.spec.input_std[f];
            }
        }
        stride_ws.block_input(input_dim);
        model.forward_members(&mut stride_ws, n);
        let stride = stride_ws.stride;
        let (mut means, mut vars) = (vec![0.0; 4 * n * 3], vec![0.0; 4 * n * 3]);
        for m in 0..4 {
            for k in 0..n {
                for j in 0..3 {
                    means[(m * n + k) * 3 + j] = stride_ws.out[(m * OUTPUT_DIM + j) * stride + k];
                    let ls = stride_ws.out[(m * OUTPUT_DIM + 3 + j) * stride + k];
                    vars[(m * n + k) * 3 + j] = (2.0 * f64::from(ls)).exp() as f32;
                }
            }
        }
        let mut want = vec![0.0; n];
        crate::jrd::jensen_renyi_divergence(&means, &vars, 4, n, 3, &mut want).unwrap();
        for (got, want) in d.iter().zip(&want) {
            assert!(
                (got - want).abs() <= 2e-5 * want.max(1.0),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn shared_weights_give_zero_disagreement() {
        let one = random_layers(1, &[20, 24, 6], 4);
        let layers = one
            .iter()
            .map(|l| EnsembleLayer {
                in_dim: l.in_dim,
                out_dim: l.out_dim,
                weight: l.weight.repeat(5),
                bias: l.bias.repeat(5),
            })
            .collect();
        let model = EnsembleModel::new(
            spec(5, 4, Activation::Relu, Propagation::RandomMemberPerStep),
            layers,
        )
        .unwrap();
        let (n, horizon) = (33, 4);
        let (_, d) = run_rollout(
            &model,
            &start(),
            &controls_for(0, n, horizon),
            n,
            horizon,
            0,
        );
        assert!(d.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn member_hash_is_pure_and_covers_members() {
        let mut counts = [0usize; 5];
        for k in 0..5000u64 {
            let m = member_index(7, 2, k, Some(3), 5);
            assert_eq!(m, member_index(7, 2, k, Some(3), 5));
            counts[m] += 1;
        }
        assert!(
            counts.iter().all(|&c| (800..1200).contains(&c)),
            "{counts:?}"
        );
        assert_ne!(
            (0..64)
                .map(|k| member_index(7, 2, k, None, 5))
                .collect::<Vec<_>>(),
            (0..64)
                .map(|k| member_index(7, 3, k, None, 5))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn empty_chunk_and_zero_horizon() {
        let model = random_model(2, 1, Activation::Relu, Propagation::Mean, &[4], 1);
        let (states, d) = run_rollout(&model, &start(), &[], 0, 5, 0);
        assert!(states.is_empty() && d.is_empty());
        let (states, _) = run_rollout(&model, &start(), &[], 3, 0, 0);
        assert_eq!(&states[..3], &[1.0; 3]);
    }
}
