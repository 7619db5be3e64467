//! PENN: a probabilistic ensemble of Gaussian MLPs (Chua et al. 2018; Kim et al. 2023),
//! evaluated from weights exported by `safenav.dynamics.PENN` (torch).
//!
//! # Semantics
//!
//! - **Input.** One history step is `[vx, vy, yaw_rate, steer, speed_cmd]`
//!   ([`STEP_FEATURES`] = 5); the network sees `history_steps` of them, oldest first,
//!   flattened to `history_steps * 5` values and normalised as
//!   `(raw - input_mean) / input_std`.
//! - **History in a rollout.** The step with time index `t` uses the states
//!   `t - H + 1 ..= t` and the actions applied at them (`H = history_steps`). States and
//!   actions with a negative index come from [`RolloutStart`](super::RolloutStart):
//!   `past_states` / `past_actions`, oldest first, aligned at their newest ends (if the
//!   two lengths differ only the newest `min(len)` entries are used). With fewer past
//!   entries than needed, the oldest available `(state, action)` is repeated; with no
//!   past at all, the current state is paired with the sample's first control `u_0`.
//! - **Network.** Per member, hidden ensemble-linear layers with the activation, then a
//!   linear output of 6 = `[mu(3), log_std(3)]`; `log_std` is clamped to
//!   `[log_std_min, log_std_max]`. In raw units the velocity delta is
//!   `mu * output_std + output_mean`, the next velocities are the newest input
//!   velocities plus that delta, and the std is `exp(log_std) * output_std`.
//! - **Disagreement.** `D(x_t, u_t)` is the closed-form Jensen-Renyi divergence of the
//!   members' Gaussians in *normalised* output units, `N(mu_net, exp(2 log_std_net))`,
//!   so thresholds are unit-free (as in MAX); written to `disagreement[t * n + k]`.
//! - **Propagation.** [`Propagation::Mean`]: the mean over members of the next
//!   velocities. [`Propagation::RandomMemberPerStep`]: the member is a pure hash of
//!   `(seed, iteration, first_sample + k, t)`; [`Propagation::FixedMemberPerSample`]:
//!   of `(seed, iteration, first_sample + k)` (splitmix64 finaliser, so results do not
//!   depend on how samples are split into chunks).
//! - **Pose.** Semi-implicit Euler from the *new* body velocities `(vx', vy', r')`:
//!   `yaw' = yaw + r' dt`, then with the *new* yaw
//!   `x' = x + (vx' cos yaw' - vy' sin yaw') dt`, `y' = y + (vx' sin yaw' + vy' cos yaw') dt`.
//!   `states[t = 0]` is the start state.
//!
//! # Performance
//!
//! Activations are feature-major, `(features, samples)`, with the chunk padded to a
//! multiple of 16 samples. The network runs per member over column blocks of 64
//! samples (all layers of a block while its activations sit in L1, read with unit
//! stride); each layer of a block is one register-blocked `Y = W^T X + b` (5 x 64
//! accumulator tile) with bias and activation fused into the store. On x86_64 with
//! AVX-512F the kernel is explicit intrinsics (runtime-detected); elsewhere a portable
//! version (`multiversion` AVX2+FMA clone or baseline) computes the same fused
//! multiply-add chain, so every output is bit-identical whatever the chunk size or
//! path. A one-sample rollout (the controller's optimal sequence) runs the layers
//! vectorised over outputs instead (`dense_single`, the same FMA chains, so the same
//! bits), not on 15 wasted lanes. The per-step JRD is the vectorised SoA kernel in
//! [`crate::jrd`]. Scratch
//! buffers are allocated once per rollout call; the per-step loop does not allocate.
//! Single thread, 1024 samples x 30 steps x 5 members of 20-40-80-120-40-6: ~43 ms
//! (~130 GFLOP/s) on one Sapphire Rapids core (`benches/ensemble.rs`).
//!
//! Layout: the spec, the layers and the forward pass in `model`, the dense-layer
//! kernels per CPU path in `kernels`, the per-step rollout with its JRD in `rollout`.

mod kernels;
mod model;
mod rollout;

pub use model::{
    Activation, EnsembleLayer, EnsembleModel, EnsembleSpec, Propagation, OUTPUT_DIM, PREDICTED_DIM,
    STEP_FEATURES,
};

/// Models and values shared by the tests of the parts.
#[cfg(test)]
mod fixtures {
    use super::*;
    use crate::rng::mix64;

    /// Deterministic values in `[-scale, scale)`.
    pub(super) fn values(seed: u64, len: usize, scale: f32) -> Vec<f32> {
        (0..len as u64)
            .map(|i| {
                ((mix64(seed ^ mix64(i)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    pub(super) fn spec(
        num_members: usize,
        history_steps: usize,
        activation: Activation,
        propagation: Propagation,
    ) -> EnsembleSpec {
        let d = history_steps * STEP_FEATURES;
        EnsembleSpec {
            num_members,
            history_steps,
            activation,
            input_mean: values(1, d, 0.5),
            input_std: values(2, d, 0.5).iter().map(|v| 1.0 + v).collect(),
            output_mean: vec![0.01, -0.02, 0.005],
            output_std: vec![0.2, 0.1, 0.05],
            log_std_min: -20.0,
            log_std_max: 1.0,
            propagation,
        }
    }

    pub(super) fn random_layers(
        num_members: usize,
        widths: &[usize],
        seed: u64,
    ) -> Vec<EnsembleLayer> {
        widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| EnsembleLayer {
                in_dim: w[0],
                out_dim: w[1],
                weight: values(
                    seed + 10 * i as u64,
                    num_members * w[0] * w[1],
                    1.5 / (w[0] as f32).sqrt(),
                ),
                bias: values(seed + 10 * i as u64 + 1, num_members * w[1], 0.3),
            })
            .collect()
    }

    pub(super) fn random_model(
        e: usize,
        h: usize,
        act: Activation,
        prop: Propagation,
        hidden: &[usize],
        seed: u64,
    ) -> EnsembleModel {
        let mut widths = vec![h * STEP_FEATURES];
        widths.extend_from_slice(hidden);
        widths.push(OUTPUT_DIM);
        EnsembleModel::new(spec(e, h, act, prop), random_layers(e, &widths, seed)).unwrap()
    }
}
