//! Closed-form Jensen-Renyi divergence (quadratic Renyi entropy) of an ensemble of
//! diagonal Gaussians (Wang et al. 2009; REFERENCE §4).
//!
//! For `E` members `N(mu_i, diag(var_i))` in `d` dims, with `s_ijk = var_ik + var_jk` and
//! `delta_ijk = mu_ik - mu_jk`:
//!
//! ```text
//! JRD = -log[(1/E^2) sum_ij exp(-0.5 (sum_k delta_ijk^2 / s_ijk + sum_k log s_ijk))]
//!       - [(1/E) sum_i 0.5 sum_k log var_ik + (d/2) log 2]
//! ```
//!
//! Both implementations evaluate the algebraically identical, cancellation-free form
//!
//! ```text
//! JRD = -log[(1/E^2) sum_ij exp(e_ij)]   (log-sum-exp: the largest e_ij is factored out)
//! e_ii = 2 l_i
//! e_ij = l_i + l_j - 0.5 (sum_k delta_ijk^2 / s_ijk + sum_k log(s_ijk / (2 sd_ik sd_jk)))
//! l_i  = -0.25 (L_i - mean_m L_m),   L_i = sum_k log var_ik
//! ```
//!
//! (the `(d/2) log 2` and `mean_i L_i` terms cancel exactly, so identical members give
//! exactly 0 instead of the difference of two large numbers).
//!
//! - [`jensen_renyi_divergence`] is the validated, accuracy-first version: `f64`
//!   internally, libm `exp`/`ln`.
//! - `jrd_soa_from_log_std` (crate-internal) is the per-rollout-step kernel the
//!   ensemble uses: `f32`, structure-of-arrays over samples, takes log-stds straight
//!   from the network, vectorised (AVX-512 / AVX2 runtime dispatch) with polynomial
//!   `exp`/`ln` (~1 ulp). Tested to within `2e-5 * max(1, JRD)` of the `f64` version
//!   for log-stds in [-20, 1].
//!
//! Both clamp the result at 0: the divergence is non-negative, and a rounding-level
//! negative value would only confuse thresholds.

use crate::error::{ensure_finite, Error, Result};

/// The most ensemble members `jensen_renyi_divergence` takes: its pairwise terms
/// need `E^2` f64 of scratch (128 MiB at 4096), and ensembles have 5 to 10 members.
pub const MAX_MEMBERS: usize = 4096;

/// Checks the dimensions before anything is allocated for them (a caller sizes its
/// `(N,)` output by `num_points`, which a zero-width `(E, N, 0)` array leaves
/// unbounded by the data: `(1, 2^40, 0)` asked for 4 TB).
pub fn check_dims(num_members: usize, dim: usize) -> Result<()> {
    if num_members == 0 {
        return Err(Error::value("num_members", "must be >= 1, got 0"));
    }
    if num_members > MAX_MEMBERS {
        let bytes = (num_members as u128).pow(2) * 8;
        return Err(Error::value(
            "num_members",
            format!(
                "at most {MAX_MEMBERS}, got {num_members} (its E^2 pairwise terms would need {})",
                crate::mppi::config::human_bytes(bytes)
            ),
        ));
    }
    if dim == 0 {
        return Err(Error::value("dim", "must be >= 1, got 0"));
    }
    Ok(())
}

/// JRD of `num_members` diagonal Gaussians at each of `num_points` points.
/// `means`, `variances`: `(num_members, num_points, dim)` row-major; `out`: `(num_points,)`.
///
/// Computed in `f64` (see the module docs for the exact form); the result is rounded
/// to `f32` once at the end.
pub fn jensen_renyi_divergence(
    means: &[f32],
    variances: &[f32],
    num_members: usize,
    num_points: usize,
    dim: usize,
    out: &mut [f32],
) -> Result<()> {
    check_dims(num_members, dim)?;
    let expected = num_members
        .checked_mul(num_points)
        .and_then(|v| v.checked_mul(dim))
        .ok_or_else(|| Error::shape("means", "a length that fits in memory", "overflow"))?;
    let shape = format!("({num_members}, {num_points}, {dim}) = {expected} values");
    if means.len() != expected {
        return Err(Error::shape(
            "means",
            shape,
            format!("{} values", means.len()),
        ));
    }
    if variances.len() != expected {
        return Err(Error::shape(
            "variances",
            shape,
            format!("{} values", variances.len()),
        ));
    }
    if out.len() != num_points {
        return Err(Error::shape(
            "out",
            format!("({num_points},)"),
            format!("({},)", out.len()),
        ));
    }
    ensure_finite("means", means)?;
    ensure_finite("variances", variances)?;
    if let Some(i) = variances.iter().position(|&v| v <= 0.0) {
        return Err(Error::value(
            "variances",
            format!("must be > 0, found {} at flat index {i}", variances[i]),
        ));
    }

    let e = num_members;
    let mut log_var_sum = vec![0.0f64; e];
    let mut l = vec![0.0f64; e];
    let mut exponents = Vec::with_capacity(e * e);
    for (p, out_p) in out.iter_mut().enumerate() {
        let at = |m: usize, k: usize| (m * num_points + p) * dim + k;
        for (i, sum) in log_var_sum.iter_mut().enumerate() {
            *sum = (0..dim).map(|k| f64::from(variances[at(i, k)]).ln()).sum();
        }
        // Relative to member 0 so that identical members centre to exactly 0.
        let first = log_var_sum[0];
        let mean_log_var = first + log_var_sum.iter().map(|&v| v - first).sum::<f64>() / e as f64;
        for (li, &sum) in l.iter_mut().zip(&log_var_sum) {
            *li = -0.25 * (sum - mean_log_var);
        }
        // (exponent, multiplicity): off-diagonal pairs appear twice in the double sum.
        exponents.clear();
        for i in 0..e {
            exponents.push((2.0 * l[i], 1.0));
            for j in (i + 1)..e {
                let mut quad = 0.0f64;
                let mut log_ratio = 0.0f64;
                for k in 0..dim {
                    let (vi, vj) = (
                        f64::from(variances[at(i, k)]),
                        f64::from(variances[at(j, k)]),
                    );
                    let delta = f64::from(means[at(i, k)]) - f64::from(means[at(j, k)]);
                    let s = vi + vj;
                    quad += delta * delta / s;
                    // log(s / (2 sd_i sd_j)) >= 0, written to keep full relative accuracy.
                    log_ratio += (0.5 * s).ln() - 0.5 * (vi.ln() + vj.ln());
                }
                exponents.push((l[i] + l[j] - 0.5 * (quad + log_ratio), 2.0));
            }
        }
        let max = exponents
            .iter()
            .map(|x| x.0)
            .fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = exponents.iter().map(|&(x, w)| w * (x - max).exp()).sum();
        // Dividing by E^2 before the log keeps identical members at exactly 0.
        let jrd = -(max + (sum / (e * e) as f64).ln());
        *out_p = jrd.max(0.0) as f32;
    }
    Ok(())
}

/// Scratch length (in `f32`s) that [`jrd_soa_from_log_std`] needs for `num_samples`.
pub(crate) fn jrd_soa_scratch_len(num_members: usize, num_samples: usize) -> usize {
    let pairs = num_members * num_members.saturating_sub(1) / 2;
    (num_members + pairs + 3) * num_samples
}

/// Strided structure-of-arrays view of one ensemble prediction per sample.
pub(crate) struct SoaGaussians<'a> {
    /// Means, element `(member m, dim k, sample s)` at `m * member_stride + k * dim_stride + s`.
    pub mean: &'a [f32],
    /// Log standard deviations, same indexing as `mean`.
    pub log_std: &'a [f32],
    pub member_stride: usize,
    pub dim_stride: usize,
    pub num_members: usize,
    pub dim: usize,
}

/// Fast per-step JRD over a chunk of samples: `out[s]` for `s < out.len()` from
/// `N(mean, diag(exp(2 log_std)))` of every member. `scratch` needs
/// [`jrd_soa_scratch_len`] values. Unvalidated (internal): inputs must be finite, the
/// strides in bounds, `num_members >= 1`.
///
/// Per pair and dim it uses `rho = exp(-2|ls_i - ls_j|)` so that
/// `s = exp(2 max(ls_i, ls_j)) (1 + rho)` and `log(s / (2 sd_i sd_j)) = |ls_i - ls_j| +
/// log((1 + rho) / 2)`: no variance is ever formed, so nothing over- or underflows for
/// log-stds down to about -40 (below that `delta^2 / s` saturates at `delta^2 e^80`).
pub(crate) fn jrd_soa_from_log_std(g: &SoaGaussians<'_>, scratch: &mut [f32], out: &mut [f32]) {
    let n = out.len();
    let e = g.num_members;
    assert!(e >= 1 && scratch.len() >= jrd_soa_scratch_len(e, n));
    if e == 1 {
        out.fill(0.0);
        return;
    }
    jrd_soa_kernel(g, scratch, out);
}

crate::simd::multiversion! {
fn jrd_soa_kernel<'a>(g: &SoaGaussians<'a>, scratch: &mut [f32], out: &mut [f32]) {
    let n = out.len();
    let e = g.num_members;
    let row = |m: usize, k: usize| m * g.member_stride + k * g.dim_stride;
    let (l, rest) = scratch.split_at_mut(e * n);
    let pairs = e * (e - 1) / 2;
    let (pair_exp, rest) = rest.split_at_mut(pairs * n);
    let (quad, rest) = rest.split_at_mut(n);
    let (abs_sum, rest) = rest.split_at_mut(n);
    let prod = &mut rest[..n];

    // l_i = -0.5 (S_i - mean S), S_i = sum_k log_std_ik  (L_i = 2 S_i).
    for i in 0..e {
        let li = &mut l[i * n..(i + 1) * n];
        li.fill(0.0);
        for k in 0..g.dim {
            let ls = &g.log_std[row(i, k)..][..n];
            for (a, &v) in li.iter_mut().zip(ls) {
                *a += v;
            }
        }
    }
    // Mean taken relative to member 0 so that identical members centre to exactly 0.
    // Every loop below runs over samples so that it vectorises.
    let inv_e = 1.0 / e as f32;
    let (l0, l_rest) = l.split_at_mut(n);
    quad.fill(0.0);
    for i in 1..e {
        for (acc, (&li, &first)) in quad
            .iter_mut()
            .zip(l_rest[(i - 1) * n..i * n].iter().zip(&*l0))
        {
            *acc += li - first;
        }
    }
    for ((mean, &first), &offset) in prod.iter_mut().zip(&*l0).zip(&*quad) {
        *mean = first + offset * inv_e;
    }
    for li in std::iter::once(&mut *l0).chain(l_rest.chunks_exact_mut(n)) {
        for (v, &mean) in li.iter_mut().zip(&*prod) {
            *v = -0.5 * (*v - mean);
        }
    }

    let mut p = 0;
    for i in 0..e {
        for j in (i + 1)..e {
            quad.fill(0.0);
            abs_sum.fill(0.0);
            prod.fill(1.0);
            for k in 0..g.dim {
                let mi = &g.mean[row(i, k)..][..n];
                let mj = &g.mean[row(j, k)..][..n];
                let si = &g.log_std[row(i, k)..][..n];
                let sj = &g.log_std[row(j, k)..][..n];
                for s in 0..n {
                    let delta = mi[s] - mj[s];
                    let diff = (si[s] - sj[s]).abs();
                    let hi = si[s].max(sj[s]);
                    let rho = exp_f32(-2.0 * diff);
                    let inv_var_hi = exp_f32((-2.0 * hi).min(80.0));
                    let half_one_plus_rho = 0.5 + 0.5 * rho;
                    quad[s] += delta * delta * inv_var_hi / (2.0 * half_one_plus_rho);
                    abs_sum[s] += diff;
                    prod[s] *= half_one_plus_rho;
                }
            }
            let out_p = &mut pair_exp[p * n..(p + 1) * n];
            let (li, lj) = (&l[i * n..(i + 1) * n], &l[j * n..(j + 1) * n]);
            for s in 0..n {
                out_p[s] = li[s] + lj[s] - 0.5 * (quad[s] + abs_sum[s] + ln_f32(prod[s]));
            }
            p += 1;
        }
    }

    // Off-diagonal pairs count twice; dividing by E^2 inside the log keeps identical
    // members at exactly 0 (every term is exp(0) = 1 and the sum is exactly E^2).
    let (max, sum) = (quad, abs_sum);
    max.fill(f32::NEG_INFINITY);
    for li in l.chunks_exact(n) {
        for (m, &v) in max.iter_mut().zip(li) {
            *m = m.max(2.0 * v);
        }
    }
    for pe in pair_exp.chunks_exact(n) {
        for (m, &v) in max.iter_mut().zip(pe) {
            *m = m.max(v);
        }
    }
    sum.fill(0.0);
    for li in l.chunks_exact(n) {
        for ((acc, &m), &v) in sum.iter_mut().zip(&*max).zip(li) {
            *acc += exp_f32(2.0 * v - m);
        }
    }
    for pe in pair_exp.chunks_exact(n) {
        for ((acc, &m), &v) in sum.iter_mut().zip(&*max).zip(pe) {
            *acc += 2.0 * exp_f32(v - m);
        }
    }
    let e2 = (e * e) as f32;
    for ((o, &m), &total) in out.iter_mut().zip(&*max).zip(&*sum) {
        *o = (-(m + ln_f32(total / e2))).max(0.0);
    }
}
}

/// `exp(x)` in `f32` (Cephes `expf` polynomial, ~1 ulp on the core range), written with
/// plain arithmetic and bit casts so it vectorises; 0 below -87, saturates at `e^88`.
/// Internal: the shared `fastmath` module belongs to another part of the crate.
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer.
    let xc = x.clamp(-87.0, 88.0);
    let t = xc * std::f32::consts::LOG2_E + MAGIC;
    let fx = t - MAGIC;
    let r = xc - fx * 0.693_359_4 - fx * -2.121_944_4e-4;
    let z = r * r;
    let mut y = 1.987_569_1e-4_f32;
    y = y.mul_add(r, 1.398_199_9e-3);
    y = y.mul_add(r, 8.333_452e-3);
    y = y.mul_add(r, 4.166_579_6e-2);
    y = y.mul_add(r, 1.666_666_5e-1);
    y = y.mul_add(r, 0.5);
    let y = y.mul_add(z, r) + 1.0;
    // The low mantissa bits of `t` hold round(x log2 e) in two's complement: build
    // 2^n from them directly (a saturating float->int cast does not vectorise).
    let scale = f32::from_bits(t.to_bits().wrapping_sub(0x4B40_0000 - 127) << 23);
    if x < -87.0 {
        0.0
    } else {
        y * scale
    }
}

/// `ln(x)` in `f32` for finite `x > 0` normal (Cephes `logf` polynomial, ~1 ulp),
/// vectorisable. Internal, like [`exp_f32`].
#[inline(always)]
pub(crate) fn ln_f32(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // in [1, 2)
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        exponent += 1;
    }
    let e = exponent as f32;
    let f = m - 1.0;
    let z = f * f;
    let mut y = 7.037_683_6e-2_f32;
    y = y.mul_add(f, -1.151_461e-1);
    y = y.mul_add(f, 1.167_699_9e-1);
    y = y.mul_add(f, -1.242_014_1e-1);
    y = y.mul_add(f, 1.424_932_3e-1);
    y = y.mul_add(f, -1.666_805_8e-1);
    y = y.mul_add(f, 2.000_071_5e-1);
    y = y.mul_add(f, -2.499_999_4e-1);
    y = y.mul_add(f, 3.333_333e-1);
    let mut r = f * z * y;
    r = e.mul_add(-2.121_944_4e-4, r);
    r = z.mul_add(-0.5, r);
    f + r + e * 0.693_359_4
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn jrd(means: &[f32], vars: &[f32], e: usize, p: usize, d: usize) -> Vec<f32> {
        let mut out = vec![f32::NAN; p];
        jensen_renyi_divergence(means, vars, e, p, d, &mut out).unwrap();
        out
    }

    /// The REFERENCE §4 formula written literally (f64, log-sum-exp over all `E^2` pairs).
    fn textbook(means: &[f64], vars: &[f64], e: usize, d: usize) -> f64 {
        let mut terms = Vec::new();
        for i in 0..e {
            for j in 0..e {
                let mut a = 0.0;
                for k in 0..d {
                    let s = vars[i * d + k] + vars[j * d + k];
                    let delta = means[i * d + k] - means[j * d + k];
                    a += delta * delta / s + s.ln();
                }
                terms.push(-0.5 * a);
            }
        }
        let m = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = m + terms.iter().map(|t| (t - m).exp()).sum::<f64>().ln();
        let first = -(lse - 2.0 * (e as f64).ln());
        let second: f64 = (0..e)
            .map(|i| (0..d).map(|k| 0.5 * vars[i * d + k].ln()).sum::<f64>())
            .sum::<f64>()
            / e as f64
            + 0.5 * d as f64 * 2f64.ln();
        first - second
    }

    /// `-log int p^2` by trapezoid quadrature of a mixture (equal weights) of 1-D Gaussians.
    fn renyi2_1d(means: &[f64], vars: &[f64], lo: f64, hi: f64, steps: usize) -> f64 {
        let h = (hi - lo) / steps as f64;
        let mut integral = 0.0;
        for q in 0..=steps {
            let x = lo + q as f64 * h;
            let p: f64 = means
                .iter()
                .zip(vars)
                .map(|(&m, &v)| {
                    (-(x - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
                })
                .sum::<f64>()
                / means.len() as f64;
            let w = if q == 0 || q == steps { 0.5 } else { 1.0 };
            integral += w * p * p * h;
        }
        -integral.ln()
    }

    /// Same in 2-D on a tensor grid; members are `(mean_x, mean_y, var_x, var_y)`.
    fn renyi2_2d(members: &[[f64; 4]], lo: f64, hi: f64, steps: usize) -> f64 {
        let h = (hi - lo) / steps as f64;
        let density_1d = |x: f64, m: f64, v: f64| {
            (-(x - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
        };
        let mut integral = 0.0;
        for a in 0..=steps {
            let x = lo + a as f64 * h;
            let wa = if a == 0 || a == steps { 0.5 } else { 1.0 };
            for b in 0..=steps {
                let y = lo + b as f64 * h;
                let wb = if b == 0 || b == steps { 0.5 } else { 1.0 };
                let p: f64 = members
                    .iter()
                    .map(|g| density_1d(x, g[0], g[2]) * density_1d(y, g[1], g[3]))
                    .sum::<f64>()
                    / members.len() as f64;
                integral += wa * wb * p * p * h * h;
            }
        }
        -integral.ln()
    }

    #[test]
    fn zero_for_identical_members() {
        let means = [0.3f32, -1.0, 0.3, -1.0, 0.3, -1.0];
        let vars = [0.5f32, 2.0, 0.5, 2.0, 0.5, 2.0];
        assert_eq!(jrd(&means, &vars, 3, 1, 2), vec![0.0]);
    }

    #[test]
    fn single_member_is_zero() {
        assert_eq!(jrd(&[1.0, 2.0], &[0.1, 3.0], 1, 1, 2), vec![0.0]);
    }

    #[test]
    fn matches_textbook_formula() {
        let means = [0.1, 2.0, -0.4, 0.7, 1.5, -1.2, 0.0, 0.3, -2.5];
        let vars = [0.2, 1.5, 0.05, 3.0, 0.4, 0.9, 1e-3, 2.0, 0.6];
        let got = jrd(&means.map(|v| v as f32), &vars.map(|v| v as f32), 3, 1, 3)[0];
        let want = textbook(
            &means.map(|v| f64::from(v as f32)),
            &vars.map(|v| f64::from(v as f32)),
            3,
            3,
        );
        assert!(
            (f64::from(got) - want).abs() <= 1e-6 * want.abs().max(1.0),
            "{got} vs {want}"
        );
    }

    #[test]
    fn matches_quadrature_1d() {
        let means = [-1.0f64, 0.5, 2.0];
        let vars = [0.3f64, 1.0, 0.6];
        let mix = renyi2_1d(&means, &vars, -15.0, 15.0, 60_000);
        let mean_member: f64 = (0..3)
            .map(|i| renyi2_1d(&means[i..=i], &vars[i..=i], -15.0, 15.0, 60_000))
            .sum::<f64>()
            / 3.0;
        let want = mix - mean_member;
        let got = jrd(&means.map(|v| v as f32), &vars.map(|v| v as f32), 3, 1, 1)[0];
        assert!(want > 0.1);
        assert!(
            ((f64::from(got) - want) / want).abs() < 1e-5,
            "{got} vs {want}"
        );
    }

    #[test]
    fn matches_quadrature_2d() {
        let members = [
            [-0.5, 0.2, 0.4, 1.2],
            [0.8, -0.6, 0.9, 0.3],
            [0.1, 1.0, 0.5, 0.7],
        ];
        let (lo, hi, steps) = (-10.0, 10.0, 1600);
        let mix = renyi2_2d(&members, lo, hi, steps);
        let mean_member: f64 = members
            .iter()
            .map(|g| renyi2_2d(std::slice::from_ref(g), lo, hi, steps))
            .sum::<f64>()
            / 3.0;
        let want = mix - mean_member;
        // (members, points = 1, dim = 2) row-major.
        let means: Vec<f32> = members
            .iter()
            .flat_map(|g| [g[0] as f32, g[1] as f32])
            .collect();
        let vars: Vec<f32> = members
            .iter()
            .flat_map(|g| [g[2] as f32, g[3] as f32])
            .collect();
        let got = jrd(&means, &vars, 3, 1, 2)[0];
        assert!(want > 0.1);
        assert!(
            ((f64::from(got) - want) / want).abs() < 1e-5,
            "{got} vs {want}"
        );
    }

    #[test]
    fn validates_arguments() {
        let mut out = [0.0f32; 1];
        let err = jensen_renyi_divergence(&[0.0; 3], &[1.0; 4], 2, 1, 2, &mut out).unwrap_err();
        assert!(matches!(err, Error::Shape { ref name, .. } if name == "means"));
        let err = jensen_renyi_divergence(&[0.0; 4], &[1.0; 3], 2, 1, 2, &mut out).unwrap_err();
        assert!(matches!(err, Error::Shape { ref name, .. } if name == "variances"));
        let err = jensen_renyi_divergence(&[0.0; 4], &[1.0, 0.0, 1.0, 1.0], 2, 1, 2, &mut out)
            .unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "variances"));
        let err = jensen_renyi_divergence(&[0.0; 4], &[1.0, -1.0, 1.0, 1.0], 2, 1, 2, &mut out)
            .unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "variances"));
        let err = jensen_renyi_divergence(&[0.0, f32::NAN, 0.0, 0.0], &[1.0; 4], 2, 1, 2, &mut out)
            .unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "means"));
        let err = jensen_renyi_divergence(
            &[0.0; 4],
            &[1.0, f32::INFINITY, 1.0, 1.0],
            2,
            1,
            2,
            &mut out,
        )
        .unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "variances"));
        let err = jensen_renyi_divergence(&[], &[], 0, 1, 2, &mut out).unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "num_members"));
        let err = jensen_renyi_divergence(&[], &[], 2, 1, 0, &mut out).unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "dim"));
        let err = jensen_renyi_divergence(&[0.0; 4], &[1.0; 4], 2, 1, 2, &mut []).unwrap_err();
        assert!(matches!(err, Error::Shape { ref name, .. } if name == "out"));
    }

    #[test]
    fn fast_exp_ln_accuracy() {
        let mut x = -87.0f32;
        while x < 88.0 {
            let (got, want) = (exp_f32(x), f64::from(x).exp());
            assert!(
                ((f64::from(got) - want) / want).abs() < 3e-7,
                "exp({x}) = {got} vs {want}"
            );
            x += 0.0137;
        }
        assert_eq!(exp_f32(-200.0), 0.0);
        let mut x = 1e-30f32;
        while x < 1e30 {
            let (got, want) = (ln_f32(x), f64::from(x).ln());
            assert!(
                (f64::from(got) - want).abs() < 3e-7 * want.abs().max(1.0),
                "ln({x})"
            );
            x *= 1.0137;
        }
    }

    /// Runs the SoA kernel on member-major AoS test data (one sample per point).
    fn soa(means: &[f32], log_std: &[f32], e: usize, p: usize, d: usize) -> Vec<f32> {
        // (e, p, d) -> (e, d, p)
        let to_soa = |a: &[f32]| {
            let mut v = vec![0.0; a.len()];
            for m in 0..e {
                for s in 0..p {
                    for k in 0..d {
                        v[(m * d + k) * p + s] = a[(m * p + s) * d + k];
                    }
                }
            }
            v
        };
        let (mean, ls) = (to_soa(means), to_soa(log_std));
        let g = SoaGaussians {
            mean: &mean,
            log_std: &ls,
            member_stride: d * p,
            dim_stride: p,
            num_members: e,
            dim: d,
        };
        let mut scratch = vec![f32::NAN; jrd_soa_scratch_len(e, p)];
        let mut out = vec![f32::NAN; p];
        jrd_soa_from_log_std(&g, &mut scratch, &mut out);
        out
    }

    proptest! {
        // proptest's default: 256 cases, or `PROPTEST_CASES` for the long run.
        #![proptest_config(ProptestConfig::default())]

        #[test]
        fn non_negative_and_permutation_symmetric(
            e in 1usize..6,
            d in 1usize..4,
            seed in proptest::collection::vec((-5.0f32..5.0, -6.0f32..3.0), 5 * 3),
            rot in 0usize..5,
        ) {
            let means: Vec<f32> = seed[..e * d].iter().map(|v| v.0).collect();
            let vars: Vec<f32> = seed[..e * d].iter().map(|v| v.1.exp()).collect();
            let base = jrd(&means, &vars, e, 1, d)[0];
            prop_assert!(base >= 0.0 && base.is_finite());
            // Rotate and reverse the members.
            let order: Vec<usize> = (0..e).map(|i| (e - 1 - i + rot) % e).collect();
            let pick = |a: &[f32]| -> Vec<f32> {
                order.iter().flat_map(|&m| a[m * d..(m + 1) * d].to_vec()).collect()
            };
            let permuted = jrd(&pick(&means), &pick(&vars), e, 1, d)[0];
            prop_assert!(
                (base - permuted).abs() <= 1e-6 * base.max(1.0),
                "{} vs {}",
                base,
                permuted
            );
            let want = textbook(
                &means.iter().map(|&v| f64::from(v)).collect::<Vec<_>>(),
                &vars.iter().map(|&v| f64::from(v)).collect::<Vec<_>>(),
                e,
                d,
            );
            prop_assert!((f64::from(base) - want.max(0.0)).abs() <= 1e-5 * want.abs().max(1.0));
        }

        #[test]
        fn soa_kernel_matches_f64(
            e in 1usize..6,
            members in proptest::collection::vec((-4.0f32..4.0, -20.0f32..1.0), 5 * 3 * 7),
        ) {
            let (p, d) = (7, 3);
            let n = e * p * d;
            let means: Vec<f32> = members[..n].iter().map(|v| v.0).collect();
            let log_std: Vec<f32> = members[..n].iter().map(|v| v.1).collect();
            let vars: Vec<f32> =
                log_std.iter().map(|&l| (2.0 * f64::from(l)).exp() as f32).collect();
            let fast = soa(&means, &log_std, e, p, d);
            let exact = jrd(&means, &vars, e, p, d);
            for (f, x) in fast.iter().zip(&exact) {
                prop_assert!(*f >= 0.0);
                prop_assert!((f - x).abs() <= 2e-5 * x.max(1.0), "{} vs {}", f, x);
            }
        }
    }

    #[test]
    fn soa_kernel_zero_for_identical_members() {
        let e = 5;
        let means: Vec<f32> = (0..e).flat_map(|_| [0.5f32, -0.2, 3.0]).collect();
        let log_std: Vec<f32> = (0..e).flat_map(|_| [-3.0f32, 0.7, -19.0]).collect();
        assert_eq!(soa(&means, &log_std, e, 1, 3), vec![0.0]);
    }
}
