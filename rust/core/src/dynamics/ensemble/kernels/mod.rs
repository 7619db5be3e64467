//! The dense-layer kernels of the network and their dispatch on the CPU path
//! (`crate::simd`): the tile sizes, the fused activations, and one kernel per path,
//! the explicit AVX-512 and AVX2+FMA ones (x86_64 only) and the portable ones.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
#[clippy::msrv = "1.89"]
mod avx512;
mod portable;

use crate::jrd::exp_f32;
use portable::dense_block_portable;
pub(super) use portable::dense_single;

/// Samples per SIMD vector; chunks are padded to a multiple of this.
const LANES: usize = 16;
/// Register tile: `ROWS` output features x `COLS * LANES` samples of accumulators.
const ROWS: usize = 5;
const COLS: usize = 4;
/// Samples per column block: the network runs block by block so that a block's
/// activations stay in L1 and are read with unit stride (a long row stride such as
/// 4 KiB makes every feature row of a block fall in the same L1 sets).
pub(super) const BLOCK: usize = COLS * LANES;

pub(super) fn pad_samples(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Act {
    Identity,
    Relu,
    Silu,
    Tanh,
}

#[inline(always)]
fn activate(act: Act, v: f32) -> f32 {
    match act {
        Act::Identity => v,
        Act::Relu => v.max(0.0),
        Act::Silu => v / (1.0 + exp_f32(-v)),
        Act::Tanh => {
            // 1 - 2 / (e^{2|v|} + 1): no overflow, absolute error ~1e-7.
            let t = 1.0 - 2.0 / (exp_f32(2.0 * v.abs()) + 1.0);
            t.copysign(v)
        }
    }
}

/// One layer on one column block of `width` samples (a multiple of [`LANES`], at most
/// [`BLOCK`]): `y[o * y_row + s] = act(bias[o] + sum_i weight[i, o] x[i * x_row + s])`,
/// `weight` `(in_dim, out_dim)` row-major.
#[derive(Clone, Copy)]
pub(super) struct Layer<'a> {
    pub(super) weight: &'a [f32],
    pub(super) bias: &'a [f32],
    pub(super) in_dim: usize,
    pub(super) out_dim: usize,
    pub(super) act: Act,
}

/// Runs `layer` on one block. Both paths compute each output as the same chain
/// `fma(w_i, x_i, ...)` over `i` in order, seeded with the bias, so they agree bit for
/// bit and no result depends on which tile a sample falls in.
pub(super) fn dense_block(
    layer: Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    width: usize,
) {
    assert!(width.is_multiple_of(LANES) && width <= BLOCK && width <= x_row && width <= y_row);
    assert!(
        layer.weight.len() == layer.in_dim * layer.out_dim && layer.bias.len() == layer.out_dim
    );
    assert!(layer.in_dim >= 1 && layer.out_dim >= 1);
    assert!(x.len() >= (layer.in_dim - 1) * x_row + width);
    assert!(y.len() >= (layer.out_dim - 1) * y_row + width);
    match crate::simd::path() {
        #[cfg(target_arch = "x86_64")]
        crate::simd::Path::Avx512 => {
            // SAFETY: `simd::path()` returns only paths the CPU supports (AVX-512F
            // included), and the asserts above are exactly the bounds the kernel
            // relies on.
            unsafe { avx512::dense_block(layer, x, x_row, y, y_row, width) }
        }
        #[cfg(target_arch = "x86_64")]
        crate::simd::Path::Avx2 => {
            // SAFETY: as above, with AVX2 and FMA.
            unsafe { avx2::dense_block(layer, x, x_row, y, y_row, width) }
        }
        _ => dense_block_portable(layer, x, x_row, y, y_row, width),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::ensemble::fixtures::values;

    /// Every CPU path (`simd`) of the dense kernels against the portable one, bit
    /// for bit: each output is the same FMA chain whatever the tile shape. The
    /// shapes cover 5- and 6-row tiles, every remainder of rows and the widths.
    #[test]
    fn kernels_agree_bit_for_bit() {
        for (act, i, o, width) in [
            (Act::Relu, 20, 40, 64),
            (Act::Identity, 40, 6, 48),
            (Act::Identity, 40, 6, 64),
            (Act::Silu, 7, 13, 16),
            (Act::Tanh, 33, 17, 32),
            (Act::Relu, 40, 120, 16),
            (Act::Relu, 80, 120, 64),
            (Act::Identity, 80, 25, 16),
            (Act::Relu, 20, 127, 16),
            (Act::Relu, 20, 41, 64),
            (Act::Silu, 20, 42, 32),
            (Act::Relu, 9, 44, 64),
            (Act::Tanh, 9, 7, 32),
            (Act::Relu, 3, 3, 48),
            (Act::Relu, 1, 1, 16),
        ] {
            let weight = values(1, i * o, 1.0);
            let bias = values(2, o, 1.0);
            let x = values(3, i * width, 2.0);
            let layer = Layer {
                weight: &weight,
                bias: &bias,
                in_dim: i,
                out_dim: o,
                act,
            };
            let mut portable = vec![0.0; o * width];
            dense_block_portable(layer, &x, width, &mut portable, width, width);
            let mut reference = vec![0.0; o * width];
            crate::simd::with_path(crate::simd::Path::Portable, || {
                dense_block(layer, &x, width, &mut reference, width, width)
            });
            assert_eq!(reference, portable, "{act:?}");
            for path in crate::simd::supported_paths() {
                let mut fast = vec![f32::NAN; o * width];
                crate::simd::with_path(path, || {
                    dense_block(layer, &x, width, &mut fast, width, width)
                });
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&fast),
                    bits(&portable),
                    "{path} {act:?} {i}x{o} w{width}"
                );
                let mut single = vec![f32::NAN; o * width];
                crate::simd::with_path(path, || dense_single(layer, &x, width, &mut single, width));
                for r in 0..o {
                    assert_eq!(
                        single[r * width].to_bits(),
                        portable[r * width].to_bits(),
                        "{path} {act:?} row {r}"
                    );
                }
            }
        }
    }
}
