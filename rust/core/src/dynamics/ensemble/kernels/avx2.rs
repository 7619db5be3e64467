//! Explicit AVX2+FMA kernel. Sixteen 256-bit registers leave room for a 5 or 6 x 16
//! accumulator tile (10-12 registers, enough independent FMA chains to cover the FMA
//! latency at two per cycle) plus the two input vectors and one broadcast weight;
//! the auto-vectorised portable tile, compiled for AVX2, reloads and spills. Row
//! tiles are the outer loop so a tile's weights stay in L1 across the block's
//! column tiles.

use std::arch::x86_64::{
    __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_max_ps,
    _mm256_setzero_ps, _mm256_storeu_ps,
};

use super::{activate, Act, Layer, LANES};

/// f32 lanes of one register.
const V: usize = 8;

struct Ptrs {
    w: *const f32,
    b: *const f32,
    x: *const f32,
    y: *mut f32,
    in_dim: usize,
    out_dim: usize,
    x_row: usize,
    y_row: usize,
    act: Act,
    width: usize,
}

/// # Safety
/// The CPU supports AVX2 and FMA and the bounds asserted in `super::dense_block`
/// hold.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn dense_block(
    layer: Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    width: usize,
) {
    let p = Ptrs {
        w: layer.weight.as_ptr(),
        b: layer.bias.as_ptr(),
        x: x.as_ptr(),
        y: y.as_mut_ptr(),
        in_dim: layer.in_dim,
        out_dim: layer.out_dim,
        x_row,
        y_row,
        act: layer.act,
        width,
    };
    let mut o0 = 0;
    // Six rows where they divide the outputs (120, 6 in Kim et al.'s net), else
    // five (40, 80); the rest in narrower tiles.
    if p.out_dim.is_multiple_of(6) {
        while o0 + 6 <= p.out_dim {
            columns::<6, 2>(&p, o0);
            o0 += 6;
        }
    } else {
        while o0 + 5 <= p.out_dim {
            columns::<5, 2>(&p, o0);
            o0 += 5;
        }
    }
    let wide = p.width.is_multiple_of(4 * V);
    match (p.out_dim - o0, wide) {
        (0, _) => {}
        (1, true) => columns::<1, 4>(&p, o0),
        (2, true) => columns::<2, 4>(&p, o0),
        (1, false) => columns::<1, 2>(&p, o0),
        (2, false) => columns::<2, 2>(&p, o0),
        (3, _) => columns::<3, 2>(&p, o0),
        (4, _) => columns::<4, 2>(&p, o0),
        (5, _) => columns::<5, 2>(&p, o0),
        _ => unreachable!("at most 5 rows remain"),
    }
}

/// Rows `o0..o0 + R` for every column tile of `C * V` samples; `width` is a
/// multiple of `C * V` (`LANES` = 2 V, and 4 V when `C = 4` is chosen).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn columns<const R: usize, const C: usize>(p: &Ptrs, o0: usize) {
    debug_assert!(p.width.is_multiple_of(C * V) && LANES.is_multiple_of(V));
    let mut s0 = 0;
    while s0 < p.width {
        tile::<R, C>(p, o0, s0);
        s0 += C * V;
    }
}

/// Output rows `o0..o0 + R` for samples `s0..s0 + C * V`: for each, the FMA chain
/// over the inputs in order from the bias, as every path computes it.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile<const R: usize, const C: usize>(p: &Ptrs, o0: usize, s0: usize) {
    let mut acc: [[__m256; C]; R] = [[_mm256_setzero_ps(); C]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        let b = _mm256_broadcast_ss(&*p.b.add(o0 + r));
        for a in acc_r.iter_mut() {
            *a = b;
        }
    }
    let mut xp = p.x.add(s0);
    let mut wp = p.w.add(o0);
    for _ in 0..p.in_dim {
        let mut xv: [__m256; C] = [_mm256_setzero_ps(); C];
        for (c, v) in xv.iter_mut().enumerate() {
            *v = _mm256_loadu_ps(xp.add(c * V));
        }
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let w = _mm256_broadcast_ss(&*wp.add(r));
            for (a, &xc) in acc_r.iter_mut().zip(&xv) {
                *a = _mm256_fmadd_ps(w, xc, *a);
            }
        }
        xp = xp.add(p.x_row);
        wp = wp.add(p.out_dim);
    }
    let zero = _mm256_setzero_ps();
    for (r, acc_r) in acc.iter().enumerate() {
        let yr = p.y.add((o0 + r) * p.y_row + s0);
        for (c, &a) in acc_r.iter().enumerate() {
            let v = if p.act == Act::Relu {
                _mm256_max_ps(a, zero)
            } else {
                a
            };
            _mm256_storeu_ps(yr.add(c * V), v);
        }
        if matches!(p.act, Act::Silu | Act::Tanh) {
            for l in 0..C * V {
                *yr.add(l) = activate(p.act, *yr.add(l));
            }
        }
    }
}
