//! Bump shapes and their height profiles in local coordinates (their scenario-file
//! form by name is in `bump`).

use crate::error::{ensure_non_negative, ensure_positive, Error, Result};

/// Bump profiles. Heights are exact at the stated point (tested).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BumpShape {
    /// Cosine-squared hump `h * cos^2(pi x / length)` along the local x axis, peak at
    /// the centre, constant across `width_m`.
    SpeedBump {
        height_m: f32,
        length_m: f32,
        width_m: f32,
    },
    /// `h * exp(-r^2 / (2 sigma^2))`, peak at the centre.
    GaussianMound { height_m: f32, sigma_m: f32 },
    /// Trapezoid along local x: linear rise over `ramp_length_m`, plateau of
    /// `plateau_length_m` at `height_m`, linear fall; centred on the plateau.
    Ramp {
        height_m: f32,
        ramp_length_m: f32,
        plateau_length_m: f32,
        width_m: f32,
    },
    /// Cosine bowl `-depth * (1 + cos(pi r / radius)) / 2`, deepest at the centre.
    Pothole { depth_m: f32, radius_m: f32 },
    /// A steep dome `h * sqrt(1 - (r / radius)^2)`, peak at the centre.
    Rock { height_m: f32, radius_m: f32 },
    /// Corrugation `a * (1 - cos(2 pi x / wavelength)) / 2` over `length_m` along local
    /// x (starting at the centre minus half the length): `amplitude_m` is peak to trough.
    Washboard {
        amplitude_m: f32,
        wavelength_m: f32,
        length_m: f32,
        width_m: f32,
    },
    /// A log lying across the local x axis (its own axis along local y): the upper half
    /// of a cylinder, `sqrt(radius^2 - x^2)`, peak `radius_m` at the centre line,
    /// `length_m` long across and tapering to zero past its ends. Evaluation only (Q3).
    Log { radius_m: f32, length_m: f32 },
    /// A kerb along local x: a step up of `height_m`, a plateau of `plateau_length_m`
    /// centred on the bump, a step down; constant across `width_m`. Each step is a
    /// linear bevel [`STEP_BEVEL_M`] long outside the plateau, steep but continuous so
    /// a 0.1 m heightfield is well defined. Evaluation only (Q3).
    Kerb {
        height_m: f32,
        plateau_length_m: f32,
        width_m: f32,
    },
    /// Two parallel grooves along local x at local y = +/- `spacing_m / 2` (centre to
    /// centre), each a cosine trough `-depth (1 + cos(2 pi d / rut_width)) / 2` at a
    /// distance `d` from its centre line, `length_m` long and tapering past its ends.
    /// Evaluation only (Q3).
    Ruts {
        depth_m: f32,
        rut_width_m: f32,
        spacing_m: f32,
        length_m: f32,
    },
    /// A stair along local x: `num_steps` ledges, each `step_height_m` above the last,
    /// the top one `step_length_m` long and centred, the others `step_length_m` long on
    /// either side (up, then back down); constant across `width_m`. Each riser is a
    /// linear bevel [`STEP_BEVEL_M`] long on its outer side. Evaluation only (Q3).
    Ledges {
        num_steps: u32,
        step_height_m: f32,
        step_length_m: f32,
        width_m: f32,
    },
}

/// Width over which the straight-edged bumps taper to zero at their sides, metres.
const SIDE_TAPER_M: f32 = 0.3;
/// Run of the bevel on each step of a kerb or a ledge stair, metres: at least one node
/// of a 0.1 m grid falls on it, so the step is resolved rather than aliased.
pub const STEP_BEVEL_M: f32 = 0.15;
/// The most ledges a stair may have.
pub(super) const MAX_STEPS: u32 = 50;

/// Height of a stair with risers at `|u| = edge_k` (each beveled outwards over
/// [`STEP_BEVEL_M`]) in units of one step: the number of risers still ahead of `|u|`,
/// each counting linearly from 1 at its edge to 0 one bevel further out.
fn risers(u: f32, edges: impl Iterator<Item = f32>) -> f32 {
    edges
        .map(|edge| ((edge + STEP_BEVEL_M - u.abs()) / STEP_BEVEL_M).clamp(0.0, 1.0))
        .sum()
}

impl BumpShape {
    /// Every size > 0 (a ramp's plateau >= 0), a whole number of ledges; errors name
    /// `bump.<parameter>`.
    pub fn validate(&self) -> Result<()> {
        if let BumpShape::Ledges { num_steps, .. } = *self {
            // A struct literal can bypass `from_named`'s check.
            whole_count("bump.num_steps", num_steps as f32, MAX_STEPS)?;
        }
        for (name, v) in self.named().1 {
            // A ramp may have no plateau (a triangle); every other size must be > 0.
            if name == "plateau_length_m" && matches!(self, BumpShape::Ramp { .. }) {
                ensure_non_negative(&format!("bump.{name}"), v)?;
            } else {
                ensure_positive(&format!("bump.{name}"), v)?;
            }
        }
        Ok(())
    }

    /// Radius of a circle around the centre outside which the bump is zero.
    pub(super) fn extent_m(&self) -> f32 {
        let half_diag = |a: f32, b: f32| (a * a + b * b).sqrt();
        match *self {
            BumpShape::SpeedBump {
                length_m, width_m, ..
            } => half_diag(length_m / 2.0, width_m / 2.0 + SIDE_TAPER_M),
            BumpShape::GaussianMound { sigma_m, .. } => 4.0 * sigma_m,
            BumpShape::Ramp {
                ramp_length_m,
                plateau_length_m,
                width_m,
                ..
            } => half_diag(
                ramp_length_m + plateau_length_m / 2.0,
                width_m / 2.0 + SIDE_TAPER_M,
            ),
            BumpShape::Pothole { radius_m, .. } | BumpShape::Rock { radius_m, .. } => radius_m,
            BumpShape::Washboard {
                length_m, width_m, ..
            } => half_diag(length_m / 2.0, width_m / 2.0 + SIDE_TAPER_M),
            BumpShape::Log { radius_m, length_m } => {
                half_diag(radius_m, length_m / 2.0 + SIDE_TAPER_M)
            }
            BumpShape::Kerb {
                plateau_length_m,
                width_m,
                ..
            } => half_diag(
                plateau_length_m / 2.0 + STEP_BEVEL_M,
                width_m / 2.0 + SIDE_TAPER_M,
            ),
            BumpShape::Ruts {
                rut_width_m,
                spacing_m,
                length_m,
                ..
            } => half_diag(
                length_m / 2.0 + SIDE_TAPER_M,
                spacing_m / 2.0 + rut_width_m / 2.0,
            ),
            BumpShape::Ledges {
                num_steps,
                step_length_m,
                width_m,
                ..
            } => half_diag(
                step_length_m * (num_steps as f32 - 0.5) + STEP_BEVEL_M,
                width_m / 2.0 + SIDE_TAPER_M,
            ),
        }
    }

    /// Half extents `(along local x, along local y)` of the rectangle outside which the
    /// bump is zero (a circle's bounding square for the round shapes).
    pub fn half_extents_m(&self) -> [f32; 2] {
        let r = self.extent_m();
        match *self {
            BumpShape::SpeedBump {
                length_m, width_m, ..
            }
            | BumpShape::Washboard {
                length_m, width_m, ..
            } => [length_m / 2.0, width_m / 2.0 + SIDE_TAPER_M],
            BumpShape::Ramp {
                ramp_length_m,
                plateau_length_m,
                width_m,
                ..
            } => [
                ramp_length_m + plateau_length_m / 2.0,
                width_m / 2.0 + SIDE_TAPER_M,
            ],
            BumpShape::GaussianMound { .. }
            | BumpShape::Pothole { .. }
            | BumpShape::Rock { .. } => [r, r],
            BumpShape::Log { radius_m, length_m } => [radius_m, length_m / 2.0 + SIDE_TAPER_M],
            BumpShape::Kerb {
                plateau_length_m,
                width_m,
                ..
            } => [
                plateau_length_m / 2.0 + STEP_BEVEL_M,
                width_m / 2.0 + SIDE_TAPER_M,
            ],
            BumpShape::Ruts {
                rut_width_m,
                spacing_m,
                length_m,
                ..
            } => [
                length_m / 2.0 + SIDE_TAPER_M,
                spacing_m / 2.0 + rut_width_m / 2.0,
            ],
            BumpShape::Ledges {
                num_steps,
                step_length_m,
                width_m,
                ..
            } => [
                step_length_m * (num_steps as f32 - 0.5) + STEP_BEVEL_M,
                width_m / 2.0 + SIDE_TAPER_M,
            ],
        }
    }

    /// Height contribution at local coordinates (u along the bump's x axis, v across).
    pub fn height_local(&self, u: f32, v: f32) -> f32 {
        use std::f32::consts::PI;
        let side = |width_m: f32| {
            let excess = v.abs() - width_m / 2.0;
            if excess <= 0.0 {
                1.0
            } else if excess >= SIDE_TAPER_M {
                0.0
            } else {
                0.5 * (1.0 + (PI * excess / SIDE_TAPER_M).cos())
            }
        };
        match *self {
            BumpShape::SpeedBump {
                height_m,
                length_m,
                width_m,
            } => {
                if u.abs() >= length_m / 2.0 {
                    0.0
                } else {
                    let c = (PI * u / length_m).cos();
                    height_m * c * c * side(width_m)
                }
            }
            BumpShape::GaussianMound { height_m, sigma_m } => {
                let r2 = u * u + v * v;
                // `>=`: a sigma whose square underflows to 0 is flat, not 0 / 0.
                if r2 >= 16.0 * sigma_m * sigma_m {
                    0.0
                } else {
                    height_m * (-r2 / (2.0 * sigma_m * sigma_m)).exp()
                }
            }
            BumpShape::Ramp {
                height_m,
                ramp_length_m,
                plateau_length_m,
                width_m,
            } => {
                let d = u.abs() - plateau_length_m / 2.0;
                let profile = if d <= 0.0 {
                    1.0
                } else if d >= ramp_length_m {
                    0.0
                } else {
                    1.0 - d / ramp_length_m
                };
                height_m * profile * side(width_m)
            }
            BumpShape::Pothole { depth_m, radius_m } => {
                let r = (u * u + v * v).sqrt();
                if r >= radius_m {
                    0.0
                } else {
                    -depth_m * 0.5 * (1.0 + (PI * r / radius_m).cos())
                }
            }
            BumpShape::Rock { height_m, radius_m } => {
                let (r2, rr) = (u * u + v * v, radius_m * radius_m);
                // As above: an underflowing radius is flat, not 0 / 0.
                if r2 >= rr {
                    0.0
                } else {
                    height_m * (1.0 - r2 / rr).sqrt()
                }
            }
            BumpShape::Washboard {
                amplitude_m,
                wavelength_m,
                length_m,
                width_m,
            } => {
                let s = u + length_m / 2.0;
                if !(0.0..=length_m).contains(&s) {
                    0.0
                } else {
                    let phase = 2.0 * PI * s / wavelength_m;
                    // Beyond f32's range (a washboard kilometres long in wavelengths of
                    // millimetres) the phase is taken within one wavelength instead.
                    let phase = if phase.is_finite() {
                        phase
                    } else {
                        2.0 * PI * ((s % wavelength_m) / wavelength_m)
                    };
                    amplitude_m * 0.5 * (1.0 - phase.cos()) * side(width_m)
                }
            }
            BumpShape::Log { radius_m, length_m } => {
                let q = radius_m * radius_m - u * u;
                if u.abs() >= radius_m || q <= 0.0 {
                    0.0
                } else if q.is_finite() {
                    q.sqrt() * side(length_m)
                } else {
                    // A radius whose square overflows: r sqrt(1 - (u/r)^2) stays
                    // finite (inf x 0 past the log's ends was NaN).
                    let t = u / radius_m;
                    radius_m * (1.0 - t * t).sqrt() * side(length_m)
                }
            }
            BumpShape::Kerb {
                height_m,
                plateau_length_m,
                width_m,
            } => height_m * risers(u, std::iter::once(plateau_length_m / 2.0)) * side(width_m),
            BumpShape::Ruts {
                depth_m,
                rut_width_m,
                spacing_m,
                length_m,
            } => {
                // The deeper of the two troughs, so overlapping ruts stay one groove.
                let trough = |centre: f32| {
                    let d = (v - centre).abs();
                    if d >= rut_width_m / 2.0 {
                        0.0
                    } else {
                        0.5 * (1.0 + (2.0 * PI * d / rut_width_m).cos())
                    }
                };
                let across = trough(spacing_m / 2.0).max(trough(-spacing_m / 2.0));
                // `side` tapers across a width; here it tapers the ends along x.
                let excess = u.abs() - length_m / 2.0;
                let along = if excess <= 0.0 {
                    1.0
                } else if excess >= SIDE_TAPER_M {
                    0.0
                } else {
                    0.5 * (1.0 + (PI * excess / SIDE_TAPER_M).cos())
                };
                -depth_m * across * along
            }
            BumpShape::Ledges {
                num_steps,
                step_height_m,
                step_length_m,
                width_m,
            } => {
                let edges = (0..num_steps).map(|k| step_length_m * (k as f32 + 0.5));
                step_height_m * risers(u, edges) * side(width_m)
            }
        }
    }
}

/// A count given as a number (scenario files carry only numbers): a whole number in
/// `1..=max`, or `Error::Value` naming `name`.
fn whole_count(name: &str, value: f32, max: u32) -> Result<u32> {
    if value.is_finite() && value.fract() == 0.0 && value >= 1.0 && value <= max as f32 {
        Ok(value as u32)
    } else {
        Err(Error::value(
            name,
            format!("must be a whole number in 1..={max}, got {value}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::rng::Stream;
    use crate::terrain::{Bump, Terrain, TerrainSpec};

    fn spec_with(bumps: Vec<Bump>) -> TerrainSpec {
        TerrainSpec {
            bumps,
            ..TerrainSpec::flat([40.0, 20.0], 0.05)
        }
    }

    fn peak_at(t: &Terrain, x: f32, y: f32) -> f32 {
        t.height_at(x, y)
    }

    #[test]
    fn bump_shapes_have_their_specified_heights() {
        let at = |x: f32| [x, 0.0];
        let bumps = vec![
            Bump {
                shape: BumpShape::SpeedBump {
                    height_m: 0.1,
                    length_m: 0.5,
                    width_m: 4.0,
                },
                center_xy_m: at(-15.0),
                yaw_rad: 0.0,
            },
            Bump {
                shape: BumpShape::GaussianMound {
                    height_m: 0.4,
                    sigma_m: 1.0,
                },
                center_xy_m: at(-10.0),
                yaw_rad: 0.3,
            },
            Bump {
                shape: BumpShape::Ramp {
                    height_m: 0.3,
                    ramp_length_m: 1.5,
                    plateau_length_m: 1.0,
                    width_m: 3.0,
                },
                center_xy_m: at(-4.0),
                yaw_rad: 0.0,
            },
            Bump {
                shape: BumpShape::Pothole {
                    depth_m: 0.15,
                    radius_m: 0.6,
                },
                center_xy_m: at(1.0),
                yaw_rad: 0.0,
            },
            Bump {
                shape: BumpShape::Rock {
                    height_m: 0.25,
                    radius_m: 0.4,
                },
                center_xy_m: at(5.0),
                yaw_rad: 0.0,
            },
            Bump {
                shape: BumpShape::Washboard {
                    amplitude_m: 0.04,
                    wavelength_m: 0.5,
                    length_m: 5.0,
                    width_m: 3.0,
                },
                center_xy_m: at(12.0),
                yaw_rad: 0.0,
            },
        ];
        let t = Terrain::generate(&spec_with(bumps), 1).unwrap();
        let tol = 1e-4;
        assert!((peak_at(&t, -15.0, 0.0) - 0.1).abs() < tol);
        // Speed bump: zero at its ends, half height a quarter length from the centre.
        assert!(peak_at(&t, -15.25, 0.0).abs() < tol);
        assert!((peak_at(&t, -15.125, 0.0) - 0.05).abs() < 2e-3);
        assert!((peak_at(&t, -10.0, 0.0) - 0.4).abs() < tol);
        // Gaussian: exp(-1/2) one sigma out (along a grid axis despite the yaw).
        assert!((peak_at(&t, -9.0, 0.0) - 0.4 * (-0.5f32).exp()).abs() < 1e-3);
        assert!((peak_at(&t, -4.0, 0.0) - 0.3).abs() < tol);
        assert!((peak_at(&t, -4.0 + 0.5 + 0.75, 0.0) - 0.15).abs() < 1e-3);
        assert!((peak_at(&t, 1.0, 0.0) + 0.15).abs() < tol);
        assert!((peak_at(&t, 5.0, 0.0) - 0.25).abs() < tol);
        // Washboard: peak-to-trough amplitude between x = 9.5 and its first crest.
        assert!(peak_at(&t, 9.5, 0.0).abs() < tol);
        assert!((peak_at(&t, 9.75, 0.0) - 0.04).abs() < tol);
        // Far from everything: flat.
        assert!(peak_at(&t, 18.0, 8.0).abs() < tol);
        // Straight-edged bumps vanish past their side taper.
        assert!(peak_at(&t, -4.0, 1.5 + SIDE_TAPER_M + 0.05).abs() < tol);
    }

    /// The evaluation-only shapes, with Q3-like sizes.
    fn new_shapes() -> [BumpShape; 4] {
        [
            BumpShape::Log {
                radius_m: 0.12,
                length_m: 8.0,
            },
            BumpShape::Kerb {
                height_m: 0.1,
                plateau_length_m: 1.2,
                width_m: 8.0,
            },
            BumpShape::Ruts {
                depth_m: 0.08,
                rut_width_m: 0.5,
                spacing_m: 1.6,
                length_m: 10.0,
            },
            BumpShape::Ledges {
                num_steps: 3,
                step_height_m: 0.05,
                step_length_m: 1.0,
                width_m: 8.0,
            },
        ]
    }

    /// Trapezoidal integral of `f` over `[a, b]` in `n` steps.
    fn integral(f: impl Fn(f32) -> f32, a: f32, b: f32, n: usize) -> f64 {
        let du = f64::from(b - a) / n as f64;
        (0..=n)
            .map(|k| {
                let w = if k == 0 || k == n { 0.5 } else { 1.0 };
                w * f64::from(f(a + (k as f64 * du) as f32))
            })
            .sum::<f64>()
            * du
    }

    #[test]
    fn a_log_is_a_half_buried_cylinder() {
        let log = new_shapes()[0];
        let r = 0.12f32;
        assert!((log.height_local(0.0, 0.0) - r).abs() < 1e-6);
        for u in [0.01f32, 0.05, 0.1, 0.119] {
            let circle = (r * r - u * u).sqrt();
            for v in [0.0f32, 2.0, -3.9] {
                assert!((log.height_local(u, v) - circle).abs() < 1e-6, "{u} {v}");
                assert_eq!(log.height_local(u, v), log.height_local(-u, -v));
            }
        }
        // Its cross-section is a half disc: area pi r^2 / 2.
        let area = integral(|u| log.height_local(u, 0.0), -r, r, 20_000);
        let half_disc = std::f64::consts::PI * f64::from(r * r) / 2.0;
        assert!((area - half_disc).abs() < 1e-3 * half_disc, "{area}");
        assert_eq!(log.height_local(r, 0.0), 0.0);
        assert_eq!(log.height_local(0.0, 4.0 + SIDE_TAPER_M), 0.0);
        assert!(log.height_local(0.0, 4.0 + 0.5 * SIDE_TAPER_M) < r);
    }

    #[test]
    fn a_kerb_is_a_beveled_step_up_and_down() {
        let kerb = new_shapes()[1];
        let (h, half_plateau) = (0.1f32, 0.6f32);
        for u in [0.0f32, 0.3, -0.59, half_plateau] {
            assert!((kerb.height_local(u, 1.0) - h).abs() < 1e-6, "{u}");
        }
        // Halfway down the bevel: half the height; past it: the ground.
        let mid = half_plateau + 0.5 * STEP_BEVEL_M;
        assert!((kerb.height_local(mid, 0.0) - h / 2.0).abs() < 1e-5);
        assert!((kerb.height_local(-mid, 0.0) - h / 2.0).abs() < 1e-5);
        assert_eq!(kerb.height_local(half_plateau + STEP_BEVEL_M, 0.0), 0.0);
        // Continuous: no jump between samples 1 mm apart exceeds the bevel's slope.
        let du = 1e-3f32;
        for k in -1000..1000 {
            let u = k as f32 * du;
            let jump = (kerb.height_local(u + du, 0.0) - kerb.height_local(u, 0.0)).abs();
            assert!(jump <= h / STEP_BEVEL_M * du * 1.01 + 1e-6, "{u}: {jump}");
        }
        // Profile area: the plateau plus two bevel triangles.
        let area = integral(|u| kerb.height_local(u, 0.0), -1.0, 1.0, 20_000);
        let expected = f64::from(h * (2.0 * half_plateau + STEP_BEVEL_M));
        assert!(
            (area - expected).abs() < 1e-4 * expected,
            "{area} vs {expected}"
        );
    }

    #[test]
    fn ruts_are_two_cosine_grooves_along_x() {
        let ruts = new_shapes()[2];
        let (depth, width, spacing) = (0.08f32, 0.5f32, 1.6f32);
        for u in [0.0f32, 3.0, -4.9] {
            for c in [spacing / 2.0, -spacing / 2.0] {
                assert!((ruts.height_local(u, c) + depth).abs() < 1e-6);
                assert!((ruts.height_local(u, c + width / 4.0) + depth / 2.0).abs() < 1e-5);
                assert_eq!(ruts.height_local(u, c + width / 2.0), 0.0);
            }
            // Between the grooves the ground is untouched.
            assert_eq!(ruts.height_local(u, 0.0), 0.0);
            assert_eq!(ruts.height_local(u, 0.3), ruts.height_local(-u, -0.3));
        }
        // Each groove's cross-section area is depth * width / 2.
        let c = spacing / 2.0;
        let area = integral(|v| ruts.height_local(0.0, v), c - width, c + width, 20_000);
        let expected = -f64::from(depth * width / 2.0);
        assert!((area - expected).abs() < 1e-4 * expected.abs(), "{area}");
        assert_eq!(ruts.height_local(5.0 + SIDE_TAPER_M, c), 0.0);
        assert!(ruts.height_local(-5.0 - 0.5 * SIDE_TAPER_M, c) > -depth);
    }

    #[test]
    fn ledges_climb_and_descend_in_equal_steps() {
        let ledges = new_shapes()[3];
        let (n, h, l) = (3u32, 0.05f32, 1.0f32);
        for k in 0..n {
            // Mid-ledge k ledges from the top: (n - k) steps up, on both sides.
            let level = (n - k) as f32 * h;
            for u in [k as f32 * l, -(k as f32) * l] {
                assert!((ledges.height_local(u, 2.0) - level).abs() < 1e-6, "{k}");
            }
        }
        let foot = l * (n as f32 - 0.5) + STEP_BEVEL_M;
        assert_eq!(ledges.height_local(foot, 0.0), 0.0);
        // Non-increasing away from the centre, and no jump above the bevel's slope.
        let du = 1e-3f32;
        let mut last = ledges.height_local(0.0, 0.0);
        for k in 1..4000 {
            let next = ledges.height_local(k as f32 * du, 0.0);
            assert!(next <= last + 1e-7 && last - next <= h / STEP_BEVEL_M * du * 1.01 + 1e-6);
            assert_eq!(next, ledges.height_local(-(k as f32) * du, 0.0));
            last = next;
        }
        // Area: each riser k (edge at l (k + 1/2)) adds a band of h over 2 (edge + bevel/2).
        let expected: f64 = (0..n)
            .map(|k| 2.0 * f64::from(h * (l * (k as f32 + 0.5) + STEP_BEVEL_M / 2.0)))
            .sum();
        let area = integral(|u| ledges.height_local(u, 0.0), -foot, foot, 40_000);
        assert!(
            (area - expected).abs() < 1e-4 * expected,
            "{area} vs {expected}"
        );
    }

    #[test]
    fn new_shapes_vanish_outside_their_extents_and_round_trip_by_name() {
        let mut s = Stream::new(5, 0);
        for shape in new_shapes() {
            let [ex, ey] = shape.half_extents_m();
            let r = shape.extent_m();
            for _ in 0..20_000 {
                let u = s.uniform(-ex - 1.0, ex + 1.0);
                let v = s.uniform(-ey - 1.0, ey + 1.0);
                if shape.height_local(u, v) != 0.0 {
                    assert!(u.abs() <= ex && v.abs() <= ey, "{shape:?} at {u} {v}");
                    assert!(u.hypot(v) <= r, "{shape:?} at {u} {v}");
                }
            }
            let (name, params) = shape.named();
            let params: Vec<(String, f32)> =
                params.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
            assert_eq!(BumpShape::from_named(name, &params).unwrap(), shape);
            assert!(BumpShape::NAMES.contains(&name));
        }
        // Placed on a 0.1 m grid (the culling by extent included), each is its profile.
        let bumps: Vec<Bump> = new_shapes()
            .into_iter()
            .enumerate()
            .map(|(k, shape)| Bump {
                shape,
                center_xy_m: [-12.0 + 8.0 * k as f32, 0.0],
                yaw_rad: 0.4,
            })
            .collect();
        let t = Terrain::generate(
            &TerrainSpec {
                bumps: bumps.clone(),
                ..TerrainSpec::flat([40.0, 20.0], 0.1)
            },
            0,
        )
        .unwrap();
        for b in &bumps {
            for (ix, iy) in [(0i32, 0i32), (3, 8), (-5, 20), (8, -1), (1, 2)] {
                // Grid nodes only: between them the terrain is bilinear.
                let x = (b.center_xy_m[0] * 10.0).round() / 10.0 + ix as f32 * 0.1;
                let y = iy as f32 * 0.1;
                assert!(
                    (t.height_at(x, y) - b.height_at(x, y)).abs() < 1e-5,
                    "{b:?}"
                );
            }
        }
    }

    #[test]
    fn bad_sizes_of_the_new_shapes_name_their_field() {
        let named = |pairs: &[(&str, f32)]| -> Vec<(String, f32)> {
            pairs.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect()
        };
        type Case<'a> = (&'a str, Vec<(String, f32)>, &'a str);
        let cases: [Case; 6] = [
            (
                "log",
                named(&[("radius_m", 0.0), ("length_m", 8.0)]),
                "radius_m",
            ),
            (
                "kerb",
                named(&[
                    ("height_m", 0.1),
                    ("plateau_length_m", 0.0),
                    ("width_m", 8.0),
                ]),
                "plateau_length_m",
            ),
            (
                "ruts",
                named(&[
                    ("depth_m", 0.1),
                    ("rut_width_m", -0.5),
                    ("spacing_m", 1.6),
                    ("length_m", 8.0),
                ]),
                "rut_width_m",
            ),
            (
                "ruts",
                named(&[
                    ("depth_m", 0.1),
                    ("rut_width_m", 0.5),
                    ("spacing_m", f32::NAN),
                    ("length_m", 8.0),
                ]),
                "spacing_m",
            ),
            (
                "ledges",
                named(&[
                    ("num_steps", 0.0),
                    ("step_height_m", 0.05),
                    ("step_length_m", 1.0),
                    ("width_m", 8.0),
                ]),
                "num_steps",
            ),
            (
                "ledges",
                named(&[
                    ("num_steps", 3.0),
                    ("step_height_m", 0.05),
                    ("step_length_m", 0.0),
                    ("width_m", 8.0),
                ]),
                "step_length_m",
            ),
        ];
        for (shape, params, field) in cases {
            match BumpShape::from_named(shape, &params) {
                Err(Error::Core(CoreError::Value { name, .. })) => {
                    assert_eq!(name, format!("bump.{field}"))
                }
                other => panic!("{shape} {field}: {other:?}"),
            }
        }
        // A missing parameter is a config error, and so is a count that is not a
        // whole number (the wrong type); a whole count out of range is a value error.
        assert!(matches!(
            BumpShape::from_named("log", &named(&[("radius_m", 0.1)])),
            Err(Error::Core(CoreError::Config { .. }))
        ));
        let ledges = |n: f32| {
            named(&[
                ("num_steps", n),
                ("step_height_m", 0.05),
                ("step_length_m", 1.0),
                ("width_m", 8.0),
            ])
        };
        assert!(matches!(
            BumpShape::from_named("ledges", &ledges(2.5)),
            Err(Error::Core(CoreError::Config { ref name, .. })) if name == "bump.num_steps"
        ));
        let literal = BumpShape::Ledges {
            num_steps: 0,
            step_height_m: 0.05,
            step_length_m: 1.0,
            width_m: 8.0,
        };
        assert!(matches!(
            literal.validate(),
            Err(Error::Core(CoreError::Value { .. }))
        ));
    }
}
