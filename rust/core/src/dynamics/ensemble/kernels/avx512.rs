//! Explicit AVX-512 kernel: LLVM's auto-vectoriser picks gathers for some tile shapes
//! of the portable version, so the hot path does not depend on its heuristics.
//!
//! AVX-512 intrinsics (and `target_feature(enable = "avx512f")`, which `multiversion`
//! emits too) are stable since Rust 1.89, the workspace's declared `rust-version`.

use std::arch::x86_64::{
    __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_max_ps, _mm512_set1_ps, _mm512_setzero_ps,
    _mm512_storeu_ps,
};

use super::{activate, Act, Layer, LANES, ROWS};

/// # Safety
/// The CPU supports AVX-512F and the bounds asserted in `super::dense_block` hold.
#[target_feature(enable = "avx512f")]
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
    };
    match width / LANES {
        1 => rows::<1>(&p),
        2 => rows::<2>(&p),
        3 => rows::<3>(&p),
        4 => rows::<4>(&p),
        _ => unreachable!("width <= BLOCK"),
    }
}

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
}

#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn rows<const C: usize>(p: &Ptrs) {
    let mut o0 = 0;
    while o0 + ROWS <= p.out_dim {
        tile::<ROWS, C>(p, o0);
        o0 += ROWS;
    }
    match p.out_dim - o0 {
        0 => {}
        1 => tile::<1, C>(p, o0),
        2 => tile::<2, C>(p, o0),
        3 => tile::<3, C>(p, o0),
        4 => tile::<4, C>(p, o0),
        _ => unreachable!("ROWS = 5"),
    }
}

/// Output rows `o0..o0 + R` (`<= out_dim`) for all `C * LANES` samples.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const R: usize, const C: usize>(p: &Ptrs, o0: usize) {
    let mut acc: [[__m512; C]; R] = [[_mm512_setzero_ps(); C]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        let b = _mm512_set1_ps(*p.b.add(o0 + r));
        for a in acc_r.iter_mut() {
            *a = b;
        }
    }
    let mut xp = p.x;
    let mut wp = p.w.add(o0);
    for _ in 0..p.in_dim {
        let mut xv: [__m512; C] = [_mm512_setzero_ps(); C];
        for (c, v) in xv.iter_mut().enumerate() {
            *v = _mm512_loadu_ps(xp.add(c * LANES));
        }
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let w = _mm512_set1_ps(*wp.add(r));
            for (a, &xc) in acc_r.iter_mut().zip(&xv) {
                *a = _mm512_fmadd_ps(w, xc, *a);
            }
        }
        xp = xp.add(p.x_row);
        wp = wp.add(p.out_dim);
    }
    let zero = _mm512_setzero_ps();
    for (r, acc_r) in acc.iter().enumerate() {
        let yr = p.y.add((o0 + r) * p.y_row);
        for (c, &a) in acc_r.iter().enumerate() {
            let v = if p.act == Act::Relu {
                _mm512_max_ps(a, zero)
            } else {
                a
            };
            _mm512_storeu_ps(yr.add(c * LANES), v);
        }
        if matches!(p.act, Act::Silu | Act::Tanh) {
            for l in 0..C * LANES {
                *yr.add(l) = activate(p.act, *yr.add(l));
            }
        }
    }
}
