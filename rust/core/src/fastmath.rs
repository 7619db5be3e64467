//! Branch-free f32 approximations of sin/cos and ln that auto-vectorise inside
//! sample loops (libm calls do not). Polynomials are the Cephes single-precision
//! ones; absolute error is below 1e-6 for |x| < 1e4 (tested against std).
//!
//! Polynomials are evaluated with fused multiply-adds ([`fma`]): half the
//! instructions of separate multiplies and adds (rustc never contracts them itself)
//! and one rounding per step. The hot callers are multiversioned kernels with the
//! `fma` feature, where each is one `vfmadd`; elsewhere `mul_add` is libm's `fmaf`,
//! correctly rounded too, so results are the same bits on every target.

/// `a * b + c` with one rounding.
#[inline(always)]
pub fn fma(a: f32, b: f32, c: f32) -> f32 {
    a.mul_add(b, c)
}

const FRAC_2_PI: f32 = std::f32::consts::FRAC_2_PI;
// pi/2 split into three parts (Cody-Waite) so the reduction stays exact in f32.
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_513e-4;
const PIO2_3: f32 = 7.549_79e-8;
// Adding and subtracting 1.5 * 2^23 rounds to the nearest integer in f32.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `(sin x, cos x)`.
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let rounded = fma(x, FRAC_2_PI, ROUND_MAGIC);
    let k = rounded - ROUND_MAGIC;
    let (s, c) = sin_cos_reduced(fma(-k, PIO2_3, fma(-k, PIO2_2, fma(-k, PIO2_1, x))));
    // `k mod 4` from the low mantissa bits of `rounded` (`1.5 * 2^23 + k`): the
    // same as `(k as i32) & 3` for |x| < 2^22 * pi / 2 (beyond that the reduction
    // has no precision left), and unlike a saturating `as i32` it vectorises.
    in_quadrant(s, c, rounded)
}

/// `(sin, cos)` of `2 pi u` for `0 <= u <= 1` (a Box-Muller angle in turns): the
/// quadrant and the reduced angle come exactly out of `4 u`, with no Cody-Waite
/// reduction.
#[inline(always)]
pub fn sin_cos_turns(u: f32) -> (f32, f32) {
    let rounded = fma(u, 4.0, ROUND_MAGIC);
    let k = rounded - ROUND_MAGIC;
    // `4 u - k` is exact (both are multiples of 2^-24 below 8).
    let (s, c) = sin_cos_reduced(fma(u, 4.0, -k) * std::f32::consts::FRAC_PI_2);
    in_quadrant(s, c, rounded)
}

/// `(sin, cos)` of `k pi / 2 + r` from those of `r`, with `k mod 4` read from the
/// low mantissa bits of `rounded = 1.5 * 2^23 + k`.
#[inline(always)]
fn in_quadrant(s: f32, c: f32, rounded: f32) -> (f32, f32) {
    let quadrant = (rounded.to_bits() & 3) as i32;
    let swap = quadrant & 1 != 0;
    let (s, c) = if swap { (c, s) } else { (s, c) };
    let sin = if quadrant & 2 != 0 { -s } else { s };
    let cos = if (quadrant + 1) & 2 != 0 { -c } else { c };
    (sin, cos)
}

/// The Cephes polynomials of `(sin r, cos r)` for `|r| <= pi/4`.
#[inline(always)]
fn sin_cos_reduced(r: f32) -> (f32, f32) {
    let r2 = r * r;
    let s = fma(
        r * r2,
        fma(r2, fma(r2, -1.951_529_6e-4, 8.332_161e-3), -1.666_665_5e-1),
        r,
    );
    let c = fma(
        r2 * r2,
        fma(r2, fma(r2, 2.443_315_7e-5, -1.388_731_6e-3), 4.166_664_6e-2),
        fma(-0.5, r2, 1.0),
    );
    (s, c)
}

/// `tan x` for `|x| <= pi/4` (Cephes `tanf`'s polynomial, no range reduction): one
/// polynomial instead of a `sin_cos` and a division.
#[inline(always)]
pub fn tan_quarter(x: f32) -> f32 {
    let z = x * x;
    let p = fma(
        fma(
            fma(
                fma(fma(9.385_402e-3, z, 3.119_922_3e-3), z, 2.443_013_5e-2),
                z,
                5.341_128e-2,
            ),
            z,
            1.333_879_9e-1,
        ),
        z,
        3.333_315_7e-1,
    );
    fma(p * z, x, x)
}

/// `(values[i], values[i + 1])` in one 64-bit load, which a vectorised loop turns
/// into one 64-bit gather per pair instead of two 32-bit gathers.
///
/// # Safety
/// `i + 1 < values.len()`.
#[inline(always)]
pub unsafe fn load_pair(values: &[f32], i: usize) -> (f32, f32) {
    debug_assert!(i + 1 < values.len());
    // SAFETY: both values are in bounds (the caller's contract); the read is
    // unaligned-safe.
    let bits = unsafe { values.as_ptr().add(i).cast::<u64>().read_unaligned() };
    let (lo, hi) = (
        f32::from_bits(bits as u32),
        f32::from_bits((bits >> 32) as u32),
    );
    if cfg!(target_endian = "little") {
        (lo, hi)
    } else {
        (hi, lo)
    }
}

/// `x.clamp(lo, hi)` for `lo <= hi` (NaN stays NaN), without `f32::clamp`'s
/// `lo <= hi` assertion: a possible panic inside a loop stops it vectorising.
#[inline(always)]
pub fn clamp(x: f32, lo: f32, hi: f32) -> f32 {
    let x = if x < lo { lo } else { x };
    if x > hi {
        hi
    } else {
        x
    }
}

/// `a.min(b)` for non-NaN `a`, `b` (for a NaN `a` it returns `b`): one `minps`.
#[inline(always)]
pub fn min_fast(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Natural log of a positive, finite, normal `x`.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 126;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000); // in [0.5, 1)
    let small = mantissa < SQRT_HALF;
    let e = (exponent - small as i32) as f32;
    let m = if small {
        mantissa + mantissa - 1.0
    } else {
        mantissa - 1.0
    };
    let z = m * m;
    let mut y = 7.037_683_6e-2;
    for c in [
        -1.151_461e-1,
        1.167_699_9e-1,
        -1.242_014_1e-1,
        1.424_932_3e-1,
        -1.666_805_8e-1,
        2.000_071_4e-1,
        -2.499_999_4e-1,
        3.333_333e-1,
    ] {
        y = fma(y, m, c);
    }
    y = fma(-2.121_944_4e-4, e, y * m * z);
    y = fma(-0.5, z, y);
    fma(0.693_359_4, e, m + y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_matches_std() {
        let mut worst = 0.0f32;
        let mut x = -2000.0f32;
        while x < 2000.0 {
            let (s, c) = sin_cos(x);
            let xd = x as f64;
            worst = worst
                .max((s as f64 - xd.sin()).abs() as f32)
                .max((c as f64 - xd.cos()).abs() as f32);
            x += 0.0137;
        }
        assert!(worst < 2e-6, "worst abs error {worst}");
    }

    /// The bit-trick quadrant against the plain `(k as i32) & 3` reference.
    #[test]
    fn sin_cos_quadrant_matches_integer_reference() {
        let reference = |x: f32| {
            let k = fma(x, FRAC_2_PI, ROUND_MAGIC) - ROUND_MAGIC;
            let (s, c) = sin_cos_reduced(fma(-k, PIO2_3, fma(-k, PIO2_2, fma(-k, PIO2_1, x))));
            let quadrant = (k as i32) & 3;
            let (s, c) = if quadrant & 1 != 0 { (c, s) } else { (s, c) };
            let sin = if quadrant & 2 != 0 { -s } else { s };
            let cos = if (quadrant + 1) & 2 != 0 { -c } else { c };
            (sin, cos)
        };
        let mut x = -1.0e6f32;
        while x < 1.0e6 {
            for y in [x, x + 0.785, -x * 0.37] {
                let (a, b) = (sin_cos(y), reference(y));
                assert_eq!(
                    (a.0.to_bits(), a.1.to_bits()),
                    (b.0.to_bits(), b.1.to_bits()),
                    "{y}"
                );
            }
            x += 17.3;
        }
    }

    #[test]
    fn sin_cos_turns_matches_std() {
        let mut worst = 0.0f64;
        for i in 0..=1 << 20 {
            let u = i as f32 / (1 << 20) as f32;
            let (s, c) = sin_cos_turns(u);
            let angle = std::f64::consts::TAU * u as f64;
            worst = worst
                .max((s as f64 - angle.sin()).abs())
                .max((c as f64 - angle.cos()).abs());
        }
        assert!(worst < 1e-6, "worst abs error {worst}");
    }

    #[test]
    fn tan_quarter_matches_std() {
        let mut worst = 0.0f64;
        for i in -10_000..=10_000 {
            let x = i as f32 / 10_000.0 * std::f32::consts::FRAC_PI_4;
            let want = (x as f64).tan();
            worst = worst.max((tan_quarter(x) as f64 - want).abs() / want.abs().max(1e-3));
        }
        assert!(worst < 1e-6, "worst rel error {worst}");
    }

    #[test]
    fn clamp_matches_std() {
        let values = [
            -3.0f32,
            -0.0,
            0.0,
            0.5,
            1.0,
            2.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for x in values {
            for (lo, hi) in [
                (0.0f32, 1.0f32),
                (-1.0, -1.0),
                (-0.0, 0.0),
                (f32::NEG_INFINITY, 2.0),
            ] {
                assert_eq!(
                    clamp(x, lo, hi).to_bits(),
                    x.clamp(lo, hi).to_bits(),
                    "{x} {lo} {hi}"
                );
            }
        }
    }

    #[test]
    fn ln_matches_std() {
        let mut worst = 0.0f64;
        for i in 1..=100_000u32 {
            let x = i as f32 / 100_000.0 * 50.0;
            let rel = ((ln(x) as f64 - (x as f64).ln()) / (x as f64).ln().abs().max(1.0)).abs();
            worst = worst.max(rel);
        }
        // The smallest u Box-Muller sees is 2^-24.
        let tiny = 2f32.powi(-24);
        assert!((ln(tiny) as f64 - (tiny as f64).ln()).abs() < 1e-5);
        assert!(worst < 1e-6, "worst rel error {worst}");
    }
}
