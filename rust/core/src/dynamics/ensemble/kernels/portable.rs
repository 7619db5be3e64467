//! The portable kernels, each compiled once per CPU path by `multiversion`: the
//! block kernel of the portable path, and the single-sample kernel of every path.

use super::{activate, Layer, LANES, ROWS};

crate::simd::multiversion! {
/// Portable version of [`dense_block`](super::dense_block) (an AVX2+FMA clone or the
/// baseline).
pub(super) fn dense_block_portable<'a>(
    layer: Layer<'a>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    width: usize,
) {
    for s0 in (0..width).step_by(LANES) {
        let mut o0 = 0;
        while o0 + ROWS <= layer.out_dim {
            tile_portable::<ROWS>(&layer, x, x_row, y, y_row, o0, s0);
            o0 += ROWS;
        }
        for o in o0..layer.out_dim {
            tile_portable::<1>(&layer, x, x_row, y, y_row, o, s0);
        }
    }
}
}

/// `R` output rows x [`LANES`] samples from sample `s0`, by value so LLVM keeps the
/// accumulators in registers.
#[inline(always)]
fn tile_portable<const R: usize>(
    l: &Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    o0: usize,
    s0: usize,
) {
    let mut acc = [[0.0f32; LANES]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        *acc_r = [l.bias[o0 + r]; LANES];
    }
    for i in 0..l.in_dim {
        let xv: &[f32; LANES] = x[i * x_row + s0..][..LANES]
            .try_into()
            .expect("LANES values");
        let wr = &l.weight[i * l.out_dim + o0..][..R];
        for (acc_r, &w) in acc.iter_mut().zip(wr) {
            *acc_r = std::array::from_fn(|k| w.mul_add(xv[k], acc_r[k]));
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        let yr = &mut y[(o0 + r) * y_row + s0..][..LANES];
        for (dst, &a) in yr.iter_mut().zip(acc_r) {
            *dst = activate(l.act, a);
        }
    }
}

crate::simd::multiversion! {
/// One layer for a single sample, column 0 of `x` / `y` (row strides `x_row`, `y_row`):
/// vectorised over outputs instead of samples, where a [`LANES`]-wide block would
/// waste all but one lane (the controller's serial rollout of its optimal sequence).
/// Each output is the same chain `fma(w_i, x_i, ...)` over `i` in order from the bias
/// as in [`dense_block`](super::dense_block), so it is bit-identical to that sample's
/// column there.
pub(in crate::dynamics::ensemble) fn dense_single<'a>(
    layer: Layer<'a>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
) {
    // Wide tiles first: each tile's accumulators form independent FMA chains.
    let mut o0 = 0;
    while o0 + 64 <= layer.out_dim {
        single_tile::<64>(&layer, x, x_row, y, y_row, o0);
        o0 += 64;
    }
    if o0 + 32 <= layer.out_dim {
        single_tile::<32>(&layer, x, x_row, y, y_row, o0);
        o0 += 32;
    }
    if o0 + 16 <= layer.out_dim {
        single_tile::<16>(&layer, x, x_row, y, y_row, o0);
        o0 += 16;
    }
    if o0 + 8 <= layer.out_dim {
        single_tile::<8>(&layer, x, x_row, y, y_row, o0);
        o0 += 8;
    }
    for o in o0..layer.out_dim {
        single_tile::<1>(&layer, x, x_row, y, y_row, o);
    }
}
}

/// Outputs `o0..o0 + W` of [`dense_single`], accumulators by value (in registers).
#[inline(always)]
fn single_tile<const W: usize>(
    l: &Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    o0: usize,
) {
    let mut acc: [f32; W] = l.bias[o0..][..W].try_into().expect("W values");
    for i in 0..l.in_dim {
        let xi = x[i * x_row];
        let w: &[f32; W] = l.weight[i * l.out_dim + o0..][..W]
            .try_into()
            .expect("W values");
        acc = std::array::from_fn(|k| w[k].mul_add(xi, acc[k]));
    }
    for (k, &a) in acc.iter().enumerate() {
        y[(o0 + k) * y_row] = activate(l.act, a);
    }
}
