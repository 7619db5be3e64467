//! Counter-based randomness: Philox4x32-10 (Salmon et al. 2011, as in cuRAND,
//! numpy and JAX). Each draw is a pure function of `(key, counter)`, so MPPI noise
//! keyed by `(seed, iteration, sample, step)` is bit-identical for any thread count
//! or chunking, and stable across crate versions (unlike `StdRng`).

use crate::fastmath;

const PHILOX_M0: u32 = 0xD251_1F53;
const PHILOX_M1: u32 = 0xCD9E_8D57;
const PHILOX_W0: u32 = 0x9E37_79B9;
const PHILOX_W1: u32 = 0xBB67_AE85;

#[inline(always)]
fn mul_hi_lo(a: u32, b: u32) -> (u32, u32) {
    let p = a as u64 * b as u64;
    ((p >> 32) as u32, p as u32)
}

/// Philox4x32 with 10 rounds.
#[inline(always)]
pub fn philox4x32_10(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let [mut c0, mut c1, mut c2, mut c3] = counter;
    let [mut k0, mut k1] = key;
    for round in 0..10 {
        if round > 0 {
            k0 = k0.wrapping_add(PHILOX_W0);
            k1 = k1.wrapping_add(PHILOX_W1);
        }
        let (hi0, lo0) = mul_hi_lo(PHILOX_M0, c0);
        let (hi1, lo1) = mul_hi_lo(PHILOX_M1, c2);
        c0 = hi1 ^ c1 ^ k0;
        c1 = lo1;
        c2 = hi0 ^ c3 ^ k1;
        c3 = lo0;
    }
    [c0, c1, c2, c3]
}

/// `philox4x32_10` written for vector lanes, bit for bit the same: each 32-bit word
/// lives in a `u64` so that a 32 x 32 -> 64 multiply is one `vpmuludq` per 8 lanes
/// (the compiler knows the high halves are masked off), and the product's low half
/// is kept unmasked because only its low 32 bits are ever used (xor, next multiply,
/// final truncation).
#[inline(always)]
pub fn philox4x32_10_lanes(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    const LOW: u64 = 0xFFFF_FFFF;
    let [mut c0, mut c1, mut c2, mut c3] = counter.map(u64::from);
    let [mut k0, mut k1] = key;
    for round in 0..10 {
        if round > 0 {
            k0 = k0.wrapping_add(PHILOX_W0);
            k1 = k1.wrapping_add(PHILOX_W1);
        }
        let p0 = (c0 & LOW) * PHILOX_M0 as u64;
        let p1 = (c2 & LOW) * PHILOX_M1 as u64;
        c0 = (p1 >> 32) ^ c1 ^ k0 as u64;
        c1 = p1;
        c2 = (p0 >> 32) ^ c3 ^ k1 as u64;
        c3 = p0;
    }
    [c0 as u32, c1 as u32, c2 as u32, c3 as u32]
}

/// The two standard normals of `(step, sample)` in draw `iteration`: one Philox
/// block, counter `[step, sample, iteration_lo, iteration_hi]`, Box-Muller on its
/// first two words. Inline so that loops over samples vectorise.
#[inline(always)]
pub fn normal_pair_at(key: [u32; 2], iteration: u64, step: u32, sample: u32) -> (f32, f32) {
    let words = philox4x32_10_lanes(
        [step, sample, iteration as u32, (iteration >> 32) as u32],
        key,
    );
    normal_pair(words[0], words[1])
}

/// The four standard normals of `(step_pair, sample)` in draw `iteration`: one
/// Philox block, counter `[step_pair, sample, iteration_lo, iteration_hi]`,
/// Box-Muller on words (0, 1) and on words (2, 3). MPPI takes the first pair for
/// step `2 * step_pair` and the second for step `2 * step_pair + 1`, so that every
/// word of a block is used (half the Philox work of one block per step).
#[inline(always)]
pub fn normal_quad_at(key: [u32; 2], iteration: u64, step_pair: u32, sample: u32) -> [f32; 4] {
    let words = philox4x32_10_lanes(
        [
            step_pair,
            sample,
            iteration as u32,
            (iteration >> 32) as u32,
        ],
        key,
    );
    let (a, b) = normal_pair(words[0], words[1]);
    let (c, d) = normal_pair(words[2], words[3]);
    [a, b, c, d]
}

/// A uniform in (0, 1]: never 0, so `ln` is safe.
#[inline(always)]
pub fn uniform_open0(bits: u32) -> f32 {
    ((bits >> 8) + 1) as f32 * (1.0 / 16_777_216.0)
}

/// Two independent standard normals from two uniform words (Box-Muller).
#[inline(always)]
pub fn normal_pair(bits0: u32, bits1: u32) -> (f32, f32) {
    let radius = (-2.0 * fastmath::ln(uniform_open0(bits0))).sqrt();
    let (s, c) = fastmath::sin_cos_turns(uniform_open0(bits1));
    (radius * c, radius * s)
}

/// Splits a 64-bit seed into a Philox key.
pub fn key_from_seed(seed: u64) -> [u32; 2] {
    [seed as u32, (seed >> 32) as u32]
}

/// A stream-independent 64-bit mix (splitmix64 finaliser, bijective), for deriving
/// sub-seeds and counter-based draws; the one mixer of the core and the simulator.
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Known-answer vectors from Random123's kat_vectors (philox4x32_10).
    #[test]
    fn philox_known_answers() {
        assert_eq!(
            philox4x32_10([0, 0, 0, 0], [0, 0]),
            [0x6627_e8d5, 0xe169_c58d, 0xbc57_ac4c, 0x9b00_dbd8]
        );
        assert_eq!(
            philox4x32_10([u32::MAX; 4], [u32::MAX; 2]),
            [0x408f_276d, 0x41c8_3b0e, 0xa20b_c7c6, 0x6d54_51fd]
        );
        assert_eq!(
            philox4x32_10(
                [0x243f_6a88, 0x85a3_08d3, 0x1319_8a2e, 0x0370_7344],
                [0xa409_3822, 0x299f_31d0]
            ),
            [0xd16c_fe09, 0x94fd_cceb, 0x5001_e420, 0x2412_6ea1]
        );
    }

    #[test]
    fn lane_philox_matches_scalar_bit_for_bit() {
        assert_eq!(
            philox4x32_10_lanes([0, 0, 0, 0], [0, 0]),
            [0x6627_e8d5, 0xe169_c58d, 0xbc57_ac4c, 0x9b00_dbd8]
        );
        assert_eq!(
            philox4x32_10_lanes([u32::MAX; 4], [u32::MAX; 2]),
            [0x408f_276d, 0x41c8_3b0e, 0xa20b_c7c6, 0x6d54_51fd]
        );
        let mut state = 0x1234_5678_9abc_def0u64;
        for _ in 0..20_000 {
            let words: Vec<u32> = (0..6)
                .map(|_| {
                    state = mix64(state);
                    state as u32
                })
                .collect();
            let counter = [words[0], words[1], words[2], words[3]];
            let key = [words[4], words[5]];
            assert_eq!(
                philox4x32_10_lanes(counter, key),
                philox4x32_10(counter, key)
            );
        }
    }

    /// The batch filler against a per-sample scalar reference (Philox, then the
    /// Box-Muller formula spelled out), bit for bit, at odd lengths and offsets.
    #[test]
    fn fill_normal_pairs_matches_scalar_reference() {
        let key = key_from_seed(0xDEAD_BEEF_0000_0042);
        for (iteration, step, first, n) in [
            (0u64, 0u32, 0u32, 1usize),
            (3, 7, 64, 100),
            (1 << 40, 99, 1000, 257),
        ] {
            let (mut z0, mut z1) = (vec![0.0f32; n], vec![0.0f32; n]);
            fill_normal_pairs(key, iteration, step, first, &mut z0, &mut z1);
            for k in 0..n {
                let w = philox4x32_10(
                    [
                        step,
                        first + k as u32,
                        iteration as u32,
                        (iteration >> 32) as u32,
                    ],
                    key,
                );
                let u0 = ((w[0] >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
                let u1 = ((w[1] >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
                let radius = (-2.0 * fastmath::ln(u0)).sqrt();
                let (s, c) = fastmath::sin_cos_turns(u1);
                assert_eq!(z0[k].to_bits(), (radius * c).to_bits(), "k {k}");
                assert_eq!(z1[k].to_bits(), (radius * s).to_bits(), "k {k}");
            }
        }
    }

    #[test]
    fn normal_quads_are_two_box_muller_pairs_of_one_block() {
        let key = key_from_seed(0x0123_4567_89AB_CDEF);
        for (iteration, pair, sample) in [(0u64, 0u32, 0u32), (9, 3, 77), (1 << 33, 49, 4095)] {
            let w = philox4x32_10(
                [pair, sample, iteration as u32, (iteration >> 32) as u32],
                key,
            );
            let (a, b) = normal_pair(w[0], w[1]);
            let (c, d) = normal_pair(w[2], w[3]);
            let got = normal_quad_at(key, iteration, pair, sample);
            assert_eq!(got.map(f32::to_bits), [a, b, c, d].map(f32::to_bits));
        }
    }

    /// Words (0, 1) and (2, 3) of a block give independent normals: their
    /// correlation over many blocks is ~0, as are the cross moments with squares.
    #[test]
    fn the_two_pairs_of_a_block_are_uncorrelated() {
        let key = key_from_seed(11);
        let n = 100_000u32;
        let (mut sxy, mut sx2y2, mut sx2, mut sy2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            let [a, _, c, _] = normal_quad_at(key, 3, i % 50, i / 50);
            let (x, y) = (a as f64, c as f64);
            sxy += x * y;
            sx2y2 += x * x * y * y;
            sx2 += x * x;
            sy2 += y * y;
        }
        let m = n as f64;
        assert!((sxy / m).abs() < 0.015, "E[xy] {}", sxy / m);
        // For independent normals E[x^2 y^2] = E[x^2] E[y^2] = 1.
        let excess = sx2y2 / m - (sx2 / m) * (sy2 / m);
        assert!(excess.abs() < 0.05, "E[x2y2] - E[x2]E[y2] = {excess}");
    }

    #[test]
    fn normals_have_unit_moments() {
        let key = key_from_seed(7);
        let n = 200_000u32;
        let (mut sum, mut sum_sq, mut sum_4) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            let w = philox4x32_10([i, 0, 0, 0], key);
            let (a, b) = normal_pair(w[0], w[1]);
            for z in [a as f64, b as f64] {
                sum += z;
                sum_sq += z * z;
                sum_4 += z * z * z * z;
            }
        }
        let count = 2.0 * n as f64;
        let mean = sum / count;
        let var = sum_sq / count - mean * mean;
        let kurt = sum_4 / count / (var * var);
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
    }
}

crate::simd::multiversion! {
/// Standard normals for samples `first_sample..first_sample + z0.len()` at `step`:
/// one Philox block per (step, sample, iteration), two Box-Muller normals from it.
/// A straight loop over lanes so it vectorises (the scalar version costs as much as
/// a whole kinematic rollout).
pub fn fill_normal_pairs(
    key: [u32; 2],
    iteration: u64,
    step: u32,
    first_sample: u32,
    z0: &mut [f32],
    z1: &mut [f32],
) {
    for (k, (a, b)) in z0.iter_mut().zip(z1.iter_mut()).enumerate() {
        (*a, *b) = normal_pair_at(key, iteration, step, first_sample.wrapping_add(k as u32));
    }
}
}
