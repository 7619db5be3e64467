//! Fixtures shared by the criterion benches: deterministic filler values and Kim et
//! al.'s PENN (5 members, 20-40-80-120-40-6 ReLU, history 4) with random weights.

use safenav_core::dynamics::{Activation, EnsembleLayer, EnsembleModel, EnsembleSpec, Propagation};

/// Kim et al.'s layer widths, input (4 steps x 5 features) to output (mu, log-std).
pub const KIM_WIDTHS: [usize; 6] = [20, 40, 80, 120, 40, 6];
pub const KIM_MEMBERS: usize = 5;

/// Deterministic values in `[-scale, scale)` (xorshift; benches need no quality).
pub fn fill(state: &mut u64, len: usize, scale: f32) -> Vec<f32> {
    (0..len)
        .map(|_| {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            ((*state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

/// Prints the CPU path the core's kernels take (`SAFENAV_SIMD`, `safenav_core::simd`).
pub fn print_simd_path() {
    let selection = safenav_core::simd::selection();
    println!(
        "simd path: {} (SAFENAV_SIMD={})",
        selection.path,
        selection.requested.as_deref().unwrap_or("unset")
    );
}

/// Kim et al.'s PENN with random weights drawn from `seed`.
pub fn kim_penn(seed: u64, propagation: Propagation) -> EnsembleModel {
    let mut rng = seed;
    let layers = KIM_WIDTHS
        .windows(2)
        .map(|w| EnsembleLayer {
            in_dim: w[0],
            out_dim: w[1],
            weight: fill(
                &mut rng,
                KIM_MEMBERS * w[0] * w[1],
                (1.0 / w[0] as f32).sqrt(),
            ),
            bias: fill(&mut rng, KIM_MEMBERS * w[1], 0.1),
        })
        .collect();
    let spec = EnsembleSpec {
        num_members: KIM_MEMBERS,
        history_steps: 4,
        activation: Activation::Relu,
        input_mean: vec![0.0; 20],
        input_std: [10.0, 5.0, 1.0, 1.0, 10.0].repeat(4),
        output_mean: vec![0.0; 3],
        output_std: vec![1.0, 0.5, 0.2],
        log_std_min: -20.0,
        log_std_max: 1.0,
        propagation,
    };
    EnsembleModel::new(spec, layers).expect("valid bench model")
}
