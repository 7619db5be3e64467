//! Seeded heightfield terrain: gentle undulation, shaped bumps, rough patches, slopes
//! and steep banks, plus a map of terrain classes whose hidden properties (grip,
//! micro-roughness, compliance) the vehicle feels but 0.2 m geometry does not show.
//!
//! Frames: world z-up (ENU), SI units. The grid is row-major `(ny, nx)`: node
//! `(iy, ix)` sits at `origin_xy_m + (ix, iy) * resolution_m`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{ensure_finite, ensure_non_negative, ensure_positive, Error, Result};
use crate::rng::{self, Stream};

/// Largest grid the generator accepts (nodes), so a typo cannot exhaust memory.
pub const MAX_NODES: usize = 32_000_000;
/// The most bumps, or rough patches, a terrain may have.
pub const MAX_FEATURES: usize = 10_000;
/// The most (bump or patch) x node pairs: generation may visit each pair, so this
/// bounds its time, where a 200-byte TOML with `count = 1000000` ran for minutes,
/// deaf to Ctrl-C (the generator runs without the GIL and never checks signals).
pub const MAX_FEATURE_NODE_PAIRS: u128 = 1 << 30;

/// Environment families: each draws class properties from its own distributions.
/// Serde names them as [`EnvironmentFamily::name`] does (`"profiled_road"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvironmentFamily {
    Unpaved,
    Rough,
    Grassland,
    ProfiledRoad,
    Synthetic,
}

impl EnvironmentFamily {
    pub const ALL: [EnvironmentFamily; 5] = [
        EnvironmentFamily::Unpaved,
        EnvironmentFamily::Rough,
        EnvironmentFamily::Grassland,
        EnvironmentFamily::ProfiledRoad,
        EnvironmentFamily::Synthetic,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EnvironmentFamily::Unpaved => "unpaved",
            EnvironmentFamily::Rough => "rough",
            EnvironmentFamily::Grassland => "grassland",
            EnvironmentFamily::ProfiledRoad => "profiled_road",
            EnvironmentFamily::Synthetic => "synthetic",
        }
    }

    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| {
                Error::value(
                    "family",
                    format!(
                        "unknown environment family {name:?}; expected one of unpaved, rough, \
                         grassland, profiled_road, synthetic"
                    ),
                )
            })
    }

    /// Draws one class's hidden properties. Ranges are uniform; they overlap across
    /// families on purpose so that geometry alone cannot tell them apart.
    pub fn sample_class(self, stream: &mut Stream) -> ClassProperties {
        // (grip, side stiffness, micro amplitude m, micro wavelength m, compliance, reflectivity)
        let ranges: [(f32, f32); 6] = match self {
            EnvironmentFamily::ProfiledRoad => [
                (0.8, 1.0),
                (0.9, 1.0),
                (0.001, 0.004),
                (0.3, 0.8),
                (0.0, 0.05),
                (0.15, 0.3),
            ],
            EnvironmentFamily::Unpaved => [
                (0.5, 0.75),
                (0.7, 0.9),
                (0.004, 0.012),
                (0.2, 0.5),
                (0.1, 0.3),
                (0.25, 0.45),
            ],
            EnvironmentFamily::Rough => [
                (0.55, 0.8),
                (0.7, 0.9),
                (0.012, 0.035),
                (0.1, 0.3),
                (0.05, 0.2),
                (0.3, 0.5),
            ],
            EnvironmentFamily::Grassland => [
                (0.35, 0.6),
                (0.5, 0.8),
                (0.004, 0.015),
                (0.2, 0.6),
                (0.3, 0.6),
                (0.4, 0.7),
            ],
            EnvironmentFamily::Synthetic => [
                (0.3, 1.0),
                (0.5, 1.0),
                (0.0, 0.035),
                (0.1, 0.8),
                (0.0, 0.6),
                (0.1, 0.7),
            ],
        };
        let mut draw = |k: usize| stream.uniform(ranges[k].0, ranges[k].1);
        ClassProperties {
            grip: draw(0),
            side_friction_stiffness: draw(1),
            micro_roughness_m: draw(2),
            micro_wavelength_m: draw(3),
            compliance: draw(4),
            reflectivity: draw(5),
        }
    }
}

/// Hidden per-class properties, applied per wheel per physics step. Missing fields
/// deserialize to [`ClassProperties::ideal`]'s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default = "ClassProperties::ideal", deny_unknown_fields)]
pub struct ClassProperties {
    /// Tyre-ground friction coefficient (rapier's `friction_slip`).
    pub grip: f32,
    /// Multiplier on the lateral tyre impulse (rapier's `side_friction_stiffness`).
    pub side_friction_stiffness: f32,
    /// Amplitude of sub-grid road roughness injected under each wheel, metres.
    pub micro_roughness_m: f32,
    /// Spatial wavelength of that roughness, metres.
    pub micro_wavelength_m: f32,
    /// 0 = rigid ground; towards 1 = soft ground: softer and more damped contact.
    pub compliance: f32,
    /// LiDAR reflectivity in [0, 1].
    pub reflectivity: f32,
}

impl ClassProperties {
    /// A rigid, grippy, perfectly smooth surface (tests, flat plane).
    pub fn ideal() -> Self {
        Self {
            grip: 1.0,
            side_friction_stiffness: 1.0,
            micro_roughness_m: 0.0,
            micro_wavelength_m: 0.5,
            compliance: 0.0,
            reflectivity: 0.3,
        }
    }

    pub fn validate(&self) -> Result<()> {
        ensure_positive("grip", self.grip)?;
        ensure_positive("side_friction_stiffness", self.side_friction_stiffness)?;
        ensure_non_negative("micro_roughness_m", self.micro_roughness_m)?;
        ensure_positive("micro_wavelength_m", self.micro_wavelength_m)?;
        if !(self.compliance.is_finite() && (0.0..1.0).contains(&self.compliance)) {
            return Err(Error::value(
                "compliance",
                format!("must be in [0, 1), got {}", self.compliance),
            ));
        }
        if !(self.reflectivity.is_finite() && (0.0..=1.0).contains(&self.reflectivity)) {
            return Err(Error::value(
                "reflectivity",
                format!("must be in [0, 1], got {}", self.reflectivity),
            ));
        }
        Ok(())
    }
}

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
const MAX_STEPS: u32 = 50;

/// Height of a stair with risers at `|u| = edge_k` (each beveled outwards over
/// [`STEP_BEVEL_M`]) in units of one step: the number of risers still ahead of `|u|`,
/// each counting linearly from 1 at its edge to 0 one bevel further out.
fn risers(u: f32, edges: impl Iterator<Item = f32>) -> f32 {
    edges
        .map(|edge| ((edge + STEP_BEVEL_M - u.abs()) / STEP_BEVEL_M).clamp(0.0, 1.0))
        .sum()
}

/// Named parameters of one bump, consumed key by key so leftovers can be reported.
struct Params<'a> {
    shape: &'a str,
    params: &'a [(String, f32)],
    used: Vec<bool>,
}

impl Params<'_> {
    fn get(&mut self, key: &str) -> Result<f32> {
        match self.params.iter().position(|(k, _)| k == key) {
            Some(i) => {
                self.used[i] = true;
                Ok(self.params[i].1)
            }
            None => Err(Error::config(
                "bump",
                format!("shape {:?} needs the parameter {key:?}", self.shape),
            )),
        }
    }

    fn finish(self, shape: BumpShape) -> Result<BumpShape> {
        if let Some(i) = self.used.iter().position(|u| !u) {
            return Err(Error::config(
                "bump",
                format!(
                    "unknown parameter {:?} for shape {:?}",
                    self.params[i].0, self.shape
                ),
            ));
        }
        Ok(shape)
    }
}

impl BumpShape {
    /// Shape names as [`BumpShape::from_named`] takes them.
    pub const NAMES: [&'static str; 10] = [
        "speed_bump",
        "gaussian_mound",
        "ramp",
        "pothole",
        "rock",
        "washboard",
        "log",
        "kerb",
        "ruts",
        "ledges",
    ];

    /// A shape from its snake-case name and named parameters (the field names of the
    /// variant), as scenario files give them; unknown or missing keys are errors, and
    /// so are values [`BumpShape::validate`] refuses.
    pub fn from_named(shape: &str, params: &[(String, f32)]) -> Result<Self> {
        let built = Self::from_named_unchecked(shape, params)?;
        built.validate()?;
        Ok(built)
    }

    /// [`BumpShape::from_named`] without the range checks (a spec's `validate` makes
    /// them): only the name, the keys and `num_steps`'s wholeness are checked.
    fn from_named_unchecked(shape: &str, params: &[(String, f32)]) -> Result<Self> {
        let mut p = Params {
            shape,
            params,
            used: vec![false; params.len()],
        };
        let built = match shape {
            "speed_bump" => BumpShape::SpeedBump {
                height_m: p.get("height_m")?,
                length_m: p.get("length_m")?,
                width_m: p.get("width_m")?,
            },
            "gaussian_mound" => BumpShape::GaussianMound {
                height_m: p.get("height_m")?,
                sigma_m: p.get("sigma_m")?,
            },
            "ramp" => BumpShape::Ramp {
                height_m: p.get("height_m")?,
                ramp_length_m: p.get("ramp_length_m")?,
                plateau_length_m: p.get("plateau_length_m")?,
                width_m: p.get("width_m")?,
            },
            "pothole" => BumpShape::Pothole {
                depth_m: p.get("depth_m")?,
                radius_m: p.get("radius_m")?,
            },
            "rock" => BumpShape::Rock {
                height_m: p.get("height_m")?,
                radius_m: p.get("radius_m")?,
            },
            "washboard" => BumpShape::Washboard {
                amplitude_m: p.get("amplitude_m")?,
                wavelength_m: p.get("wavelength_m")?,
                length_m: p.get("length_m")?,
                width_m: p.get("width_m")?,
            },
            "log" => BumpShape::Log {
                radius_m: p.get("radius_m")?,
                length_m: p.get("length_m")?,
            },
            "kerb" => BumpShape::Kerb {
                height_m: p.get("height_m")?,
                plateau_length_m: p.get("plateau_length_m")?,
                width_m: p.get("width_m")?,
            },
            "ruts" => BumpShape::Ruts {
                depth_m: p.get("depth_m")?,
                rut_width_m: p.get("rut_width_m")?,
                spacing_m: p.get("spacing_m")?,
                length_m: p.get("length_m")?,
            },
            "ledges" => BumpShape::Ledges {
                num_steps: whole_number("bump.num_steps", p.get("num_steps")?)?,
                step_height_m: p.get("step_height_m")?,
                step_length_m: p.get("step_length_m")?,
                width_m: p.get("width_m")?,
            },
            other => {
                return Err(Error::config(
                    "bump.shape",
                    format!("unknown shape {other:?}; expected one of {:?}", Self::NAMES),
                ))
            }
        };
        p.finish(built)
    }

    /// The shape's name and its parameters by name, as [`BumpShape::from_named`]
    /// takes them (scenario files, the binding's dict form).
    pub fn named(&self) -> (&'static str, Vec<(&'static str, f32)>) {
        match *self {
            BumpShape::SpeedBump {
                height_m,
                length_m,
                width_m,
            } => (
                "speed_bump",
                vec![
                    ("height_m", height_m),
                    ("length_m", length_m),
                    ("width_m", width_m),
                ],
            ),
            BumpShape::GaussianMound { height_m, sigma_m } => (
                "gaussian_mound",
                vec![("height_m", height_m), ("sigma_m", sigma_m)],
            ),
            BumpShape::Ramp {
                height_m,
                ramp_length_m,
                plateau_length_m,
                width_m,
            } => (
                "ramp",
                vec![
                    ("height_m", height_m),
                    ("ramp_length_m", ramp_length_m),
                    ("plateau_length_m", plateau_length_m),
                    ("width_m", width_m),
                ],
            ),
            BumpShape::Pothole { depth_m, radius_m } => (
                "pothole",
                vec![("depth_m", depth_m), ("radius_m", radius_m)],
            ),
            BumpShape::Rock { height_m, radius_m } => {
                ("rock", vec![("height_m", height_m), ("radius_m", radius_m)])
            }
            BumpShape::Washboard {
                amplitude_m,
                wavelength_m,
                length_m,
                width_m,
            } => (
                "washboard",
                vec![
                    ("amplitude_m", amplitude_m),
                    ("wavelength_m", wavelength_m),
                    ("length_m", length_m),
                    ("width_m", width_m),
                ],
            ),
            BumpShape::Log { radius_m, length_m } => {
                ("log", vec![("radius_m", radius_m), ("length_m", length_m)])
            }
            BumpShape::Kerb {
                height_m,
                plateau_length_m,
                width_m,
            } => (
                "kerb",
                vec![
                    ("height_m", height_m),
                    ("plateau_length_m", plateau_length_m),
                    ("width_m", width_m),
                ],
            ),
            BumpShape::Ruts {
                depth_m,
                rut_width_m,
                spacing_m,
                length_m,
            } => (
                "ruts",
                vec![
                    ("depth_m", depth_m),
                    ("rut_width_m", rut_width_m),
                    ("spacing_m", spacing_m),
                    ("length_m", length_m),
                ],
            ),
            BumpShape::Ledges {
                num_steps,
                step_height_m,
                step_length_m,
                width_m,
            } => (
                "ledges",
                vec![
                    ("num_steps", num_steps as f32),
                    ("step_height_m", step_height_m),
                    ("step_length_m", step_length_m),
                    ("width_m", width_m),
                ],
            ),
        }
    }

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
    fn extent_m(&self) -> f32 {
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

/// A count given as a number (scenario files carry only numbers): a whole number
/// that fits a `u32` (its range is [`BumpShape::validate`]'s), or `Error::Config`
/// naming `name`: a fraction is the wrong type, not a value out of range.
fn whole_number(name: &str, value: f32) -> Result<u32> {
    if value.is_finite() && value.fract() == 0.0 && value >= 0.0 && value <= u32::MAX as f32 {
        Ok(value as u32)
    } else {
        Err(Error::config(
            name,
            format!("must be a whole number, got {value}"),
        ))
    }
}

/// One placed bump: `yaw_rad` turns its local x axis from the world x axis.
///
/// Its serde form is one flat table, as scenario files give it: `shape` (one of
/// [`BumpShape::NAMES`]), `center_xy_m`, `yaw_rad` (default 0) and the shape's
/// parameters by name ([`BumpShape::named`]). Ranges are checked by
/// [`TerrainSpec::validate`] (or [`BumpShape::validate`]), not when deserializing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bump {
    pub shape: BumpShape,
    pub center_xy_m: [f32; 2],
    pub yaw_rad: f32,
}

impl Serialize for Bump {
    fn serialize<S: serde::Serializer>(
        &self,
        serializer: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let (shape, params) = self.shape.named();
        let mut map = serializer.serialize_map(Some(3 + params.len()))?;
        map.serialize_entry("shape", shape)?;
        map.serialize_entry("center_xy_m", &self.center_xy_m)?;
        map.serialize_entry("yaw_rad", &self.yaw_rad)?;
        for (name, value) in params {
            map.serialize_entry(name, &value)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Bump {
    fn deserialize<D: serde::Deserializer<'de>>(
        deserializer: D,
    ) -> std::result::Result<Self, D::Error> {
        struct BumpVisitor;
        impl<'de> serde::de::Visitor<'de> for BumpVisitor {
            type Value = Bump;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a bump table (shape, center_xy_m, yaw_rad and the shape's parameters)")
            }

            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Bump, A::Error> {
                use serde::de::Error as _;
                let mut shape: Option<String> = None;
                let mut center_xy_m: Option<[f32; 2]> = None;
                let mut yaw_rad = 0.0;
                let mut params: Vec<(String, f32)> = Vec::new();
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "shape" => shape = Some(map.next_value()?),
                        "center_xy_m" => center_xy_m = Some(map.next_value()?),
                        "yaw_rad" => yaw_rad = map.next_value()?,
                        _ => {
                            let value: f32 = map.next_value()?;
                            params.push((key, value));
                        }
                    }
                }
                let shape = shape.ok_or_else(|| A::Error::missing_field("shape"))?;
                let center_xy_m =
                    center_xy_m.ok_or_else(|| A::Error::missing_field("center_xy_m"))?;
                let shape =
                    BumpShape::from_named_unchecked(&shape, &params).map_err(A::Error::custom)?;
                Ok(Bump {
                    shape,
                    center_xy_m,
                    yaw_rad,
                })
            }
        }
        deserializer.deserialize_map(BumpVisitor)
    }
}

impl Bump {
    fn height_at(&self, x: f32, y: f32) -> f32 {
        let (s, c) = self.yaw_rad.sin_cos();
        let dx = x - self.center_xy_m[0];
        let dy = y - self.center_xy_m[1];
        self.shape.height_local(c * dx + s * dy, -s * dx + c * dy)
    }
}

/// Random rough patches: each is a disc of random radius filled with a sum of random
/// sinusoids whose standard deviation is the patch amplitude. Missing fields
/// deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoughPatchSpec {
    pub count: u32,
    pub amplitude_range_m: [f32; 2],
    pub wavelength_range_m: [f32; 2],
    pub radius_range_m: [f32; 2],
}

impl Default for RoughPatchSpec {
    fn default() -> Self {
        Self {
            count: 0,
            amplitude_range_m: [0.02, 0.05],
            wavelength_range_m: [0.5, 2.0],
            radius_range_m: [2.0, 5.0],
        }
    }
}

/// Steep banks along the map's four edges: the height rises by `height_m` over
/// `width_m` (a non-traversable boundary when `height_m / width_m` is large). Missing
/// fields deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BankSpec {
    pub width_m: f32,
    pub height_m: f32,
}

impl Default for BankSpec {
    fn default() -> Self {
        Self {
            width_m: 3.0,
            height_m: 3.0,
        }
    }
}

/// Banks along a course: outside `half_width_m` of the centreline polyline the ground
/// rises by `bank_height_m` over `bank_width_m` and stays there (a non-traversable
/// boundary that follows a curved or looped track, unlike [`BankSpec`]'s map edges).
/// Missing fields deserialize to the defaults (no centreline: `validate` refuses it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorridorSpec {
    pub centreline_xy_m: Vec<[f32; 2]>,
    pub half_width_m: f32,
    pub bank_width_m: f32,
    pub bank_height_m: f32,
}

impl Default for CorridorSpec {
    fn default() -> Self {
        Self {
            centreline_xy_m: Vec::new(),
            half_width_m: 10.0,
            bank_width_m: 3.0,
            bank_height_m: 3.0,
        }
    }
}

/// A centreline: at least 2 points, all finite; errors name `name[i]`.
pub(crate) fn validate_polyline(name: &str, points: &[[f32; 2]]) -> Result<()> {
    if points.len() < 2 {
        return Err(Error::config(
            name,
            format!("needs at least 2 points, got {}", points.len()),
        ));
    }
    for (i, p) in points.iter().enumerate() {
        ensure_finite(&format!("{name}[{i}]"), p)?;
    }
    Ok(())
}

impl CorridorSpec {
    pub fn validate(&self) -> Result<()> {
        validate_polyline("corridor.centreline_xy_m", &self.centreline_xy_m)?;
        ensure_positive("corridor.half_width_m", self.half_width_m)?;
        ensure_positive("corridor.bank_width_m", self.bank_width_m)?;
        ensure_finite("corridor.bank_height_m", &[self.bank_height_m])
    }
}

/// Distance from a point to a polyline (at least two points).
pub fn distance_to_polyline_m(polyline: &[[f32; 2]], x_m: f32, y_m: f32) -> f32 {
    polyline
        .windows(2)
        .map(|w| {
            let ([ax, ay], [bx, by]) = (w[0], w[1]);
            let (dx, dy) = (bx - ax, by - ay);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((x_m - ax) * dx + (y_m - ay) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            ((x_m - ax - t * dx).powi(2) + (y_m - ay - t * dy).powi(2)).sqrt()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Everything the generator needs besides the seed; the `[terrain]` table of a
/// scenario file. Missing fields deserialize to [`TerrainSpec::default`]'s (a
/// 100 m x 100 m flat synthetic plane at 0.2 m, its class drawn from the family); the
/// class override is named `classes`, and `corridor` is serialized only when set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerrainSpec {
    pub size_xy_m: [f32; 2],
    pub resolution_m: f32,
    /// World position of grid node (0, 0), the map's min corner; `None` centres the
    /// map on the world origin ([`TerrainSpec::origin_or_centred`]).
    pub origin_xy_m: Option<[f32; 2]>,
    /// Standard deviation of the base undulation, metres.
    pub undulation_amplitude_m: f32,
    pub undulation_wavelength_m: f32,
    /// Planar slope `dz/dx`, `dz/dy` (dimensionless grades).
    pub slope_xy: [f32; 2],
    pub bumps: Vec<Bump>,
    pub rough_patches: Option<RoughPatchSpec>,
    pub bank: Option<BankSpec>,
    /// Banks that follow a course's centreline.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corridor: Option<CorridorSpec>,
    pub family: EnvironmentFamily,
    /// Number of distinct classes drawn from the family.
    pub num_classes: u32,
    /// Explicit class properties (exactly `num_classes` of them) instead of draws
    /// from the family: test grounds and hand-made scenarios.
    #[serde(rename = "classes")]
    pub class_override: Option<Vec<ClassProperties>>,
    /// Typical size of one class region (jittered Voronoi cells), metres.
    pub class_region_size_m: f32,
}

impl Default for TerrainSpec {
    /// The defaults of every missing key of a scenario file's `[terrain]` table.
    fn default() -> Self {
        Self {
            size_xy_m: [100.0, 100.0],
            resolution_m: 0.2,
            origin_xy_m: None,
            undulation_amplitude_m: 0.0,
            undulation_wavelength_m: 20.0,
            slope_xy: [0.0, 0.0],
            bumps: Vec::new(),
            rough_patches: None,
            bank: None,
            corridor: None,
            family: EnvironmentFamily::Synthetic,
            num_classes: 1,
            class_override: None,
            class_region_size_m: 10.0,
        }
    }
}

impl TerrainSpec {
    /// A flat, class-uniform plane with ideal grip, centred on the origin: the test
    /// ground.
    pub fn flat(size_xy_m: [f32; 2], resolution_m: f32) -> Self {
        Self {
            size_xy_m,
            resolution_m,
            class_override: Some(vec![ClassProperties::ideal()]),
            ..Self::default()
        }
    }

    /// World position of grid node (0, 0): `origin_xy_m`, or the map centred on the
    /// world origin when it is `None`.
    pub fn origin_or_centred(&self) -> [f32; 2] {
        self.origin_xy_m
            .unwrap_or([-self.size_xy_m[0] / 2.0, -self.size_xy_m[1] / 2.0])
    }

    /// Number of grid nodes along x and y (of a validated spec).
    pub fn grid_shape(&self) -> (usize, usize) {
        let n = |size: f32| (size / self.resolution_m).round() as usize + 1;
        (n(self.size_xy_m[0]), n(self.size_xy_m[1]))
    }

    /// Nodes along x and y in f64, before any integer conversion: `1e30 m / 1e-10 m`
    /// is infinite in f32, saturates to `usize::MAX` and wraps to 0 nodes on `+ 1`.
    fn node_counts(&self) -> [f64; 2] {
        let n = |size: f32| (f64::from(size) / f64::from(self.resolution_m)).round() + 1.0;
        [n(self.size_xy_m[0]), n(self.size_xy_m[1])]
    }

    pub fn validate(&self) -> Result<()> {
        ensure_positive("resolution_m", self.resolution_m)?;
        ensure_positive("size_xy_m[0]", self.size_xy_m[0])?;
        ensure_positive("size_xy_m[1]", self.size_xy_m[1])?;
        ensure_finite("origin_xy_m", &self.origin_or_centred())?;
        ensure_finite("slope_xy", &self.slope_xy)?;
        ensure_non_negative("undulation_amplitude_m", self.undulation_amplitude_m)?;
        ensure_positive("undulation_wavelength_m", self.undulation_wavelength_m)?;
        ensure_positive("class_region_size_m", self.class_region_size_m)?;
        let [fx, fy] = self.node_counts();
        if fx * fy > MAX_NODES as f64 {
            return Err(Error::config(
                "resolution_m",
                format!(
                    "a {:?} m map at {:?} m is a grid of {fx:.3e} x {fy:.3e} nodes, over the \
                     limit of {MAX_NODES} ({} MB of heights)",
                    self.size_xy_m,
                    self.resolution_m,
                    MAX_NODES * 4 / 1_000_000
                ),
            ));
        }
        let (nx, ny) = self.grid_shape();
        if nx < 2 || ny < 2 {
            return Err(Error::config(
                "size_xy_m",
                format!(
                    "the map must span at least one cell of {} m, got {:?}",
                    self.resolution_m, self.size_xy_m
                ),
            ));
        }
        if nx.saturating_mul(ny) > MAX_NODES {
            return Err(Error::config(
                "resolution_m",
                format!("grid of {nx} x {ny} nodes exceeds the limit of {MAX_NODES}"),
            ));
        }
        if self.num_classes == 0 || self.num_classes > 255 {
            return Err(Error::value(
                "num_classes",
                format!("must be in [1, 255], got {}", self.num_classes),
            ));
        }
        if let Some(classes) = &self.class_override {
            if classes.len() != self.num_classes as usize {
                return Err(Error::shape(
                    "class_override",
                    format!("{} classes (num_classes)", self.num_classes),
                    classes.len().to_string(),
                ));
            }
            for c in classes {
                c.validate()?;
            }
        }
        for (i, bump) in self.bumps.iter().enumerate() {
            ensure_finite(&format!("bumps[{i}].center_xy_m"), &bump.center_xy_m)?;
            ensure_finite(&format!("bumps[{i}].yaw_rad"), &[bump.yaw_rad])?;
            bump.shape
                .validate()
                .map_err(|e| e.prefixed(&format!("bumps[{i}]: ")))?;
        }
        let nodes = nx * ny;
        let work = |count: usize| count as u128 * nodes as u128;
        if self.bumps.len() > MAX_FEATURES || work(self.bumps.len()) > MAX_FEATURE_NODE_PAIRS {
            return Err(Error::config(
                "bumps",
                format!(
                    "{} bumps on {nodes} nodes is too many (at most {MAX_FEATURES}, and \
                     bumps x nodes at most {MAX_FEATURE_NODE_PAIRS})",
                    self.bumps.len()
                ),
            ));
        }
        if let Some(p) = &self.rough_patches {
            let count = p.count as usize;
            if count > MAX_FEATURES || work(count) > MAX_FEATURE_NODE_PAIRS {
                return Err(Error::config(
                    "rough_patches.count",
                    format!(
                        "{count} patches on {nodes} nodes is too many (at most {MAX_FEATURES}, \
                         and count x nodes at most {MAX_FEATURE_NODE_PAIRS}): generation \
                         time grows with their product"
                    ),
                ));
            }
            for (name, [lo, hi]) in [
                ("rough_patches.amplitude_range_m", p.amplitude_range_m),
                ("rough_patches.wavelength_range_m", p.wavelength_range_m),
                ("rough_patches.radius_range_m", p.radius_range_m),
            ] {
                ensure_positive(name, lo)?;
                ensure_positive(name, hi)?;
                if lo > hi {
                    return Err(Error::config(name, format!("low {lo} > high {hi}")));
                }
            }
        }
        if let Some(b) = &self.bank {
            ensure_positive("bank.width_m", b.width_m)?;
            ensure_finite("bank.height_m", &[b.height_m])?;
        }
        if let Some(c) = &self.corridor {
            c.validate()?;
        }
        Ok(())
    }
}

/// Streams used by the generator, fixed so that adding one feature does not reshuffle
/// the others.
mod streams {
    pub const UNDULATION: u64 = 1;
    pub const ROUGH: u64 = 2;
    pub const CLASSES: u64 = 3;
    pub const REGIONS: u64 = 4;
    pub const MICRO: u64 = 5;
}

#[derive(Debug, Clone, Copy)]
struct Wave {
    kx: f32,
    ky: f32,
    phase: f32,
    amplitude: f32,
}

fn random_waves(stream: &mut Stream, n: usize, std_m: f32, wavelength: [f32; 2]) -> Vec<Wave> {
    // A sum of n unit-amplitude sinusoids has variance n/2.
    let amplitude = std_m * (2.0 / n as f32).sqrt();
    (0..n)
        .map(|_| {
            let dir = stream.uniform(0.0, std::f32::consts::TAU);
            let lambda = stream.uniform(wavelength[0], wavelength[1].max(wavelength[0]));
            let k = std::f32::consts::TAU / lambda;
            Wave {
                kx: k * dir.cos(),
                ky: k * dir.sin(),
                phase: stream.uniform(0.0, std::f32::consts::TAU),
                amplitude,
            }
        })
        .collect()
}

fn waves_at(waves: &[Wave], x: f32, y: f32) -> f32 {
    waves
        .iter()
        .map(|w| w.amplitude * (w.kx * x + w.ky * y + w.phase).sin())
        .sum()
}

#[derive(Debug, Clone)]
struct RoughPatch {
    center: [f32; 2],
    radius: f32,
    waves: Vec<Wave>,
}

/// A generated terrain: heights, class ids and class properties on one grid.
#[derive(Debug, Clone)]
pub struct Terrain {
    nx: usize,
    ny: usize,
    resolution_m: f32,
    origin_xy_m: [f32; 2],
    heights_m: Vec<f32>,
    class_ids: Vec<u8>,
    classes: Vec<ClassProperties>,
    seed: u64,
}

impl Terrain {
    /// Generates the terrain of `spec` from `seed`; the same pair gives bit-identical
    /// output on any machine and thread count.
    pub fn generate(spec: &TerrainSpec, seed: u64) -> Result<Self> {
        spec.validate()?;
        let (nx, ny) = spec.grid_shape();
        let res = spec.resolution_m;
        let [ox, oy] = spec.origin_or_centred();
        let size_x = (nx - 1) as f32 * res;
        let size_y = (ny - 1) as f32 * res;

        let undulation = random_waves(
            &mut Stream::new(seed, streams::UNDULATION),
            4,
            spec.undulation_amplitude_m,
            [
                spec.undulation_wavelength_m * 0.7,
                spec.undulation_wavelength_m * 1.3,
            ],
        );
        let patches: Vec<RoughPatch> = match &spec.rough_patches {
            None => Vec::new(),
            Some(p) => {
                let mut s = Stream::new(seed, streams::ROUGH);
                (0..p.count)
                    .map(|_| {
                        let center = [ox + s.uniform(0.0, size_x), oy + s.uniform(0.0, size_y)];
                        let radius = s.uniform(p.radius_range_m[0], p.radius_range_m[1]);
                        let amplitude = s.uniform(p.amplitude_range_m[0], p.amplitude_range_m[1]);
                        let waves = random_waves(&mut s, 8, amplitude, p.wavelength_range_m);
                        RoughPatch {
                            center,
                            radius,
                            waves,
                        }
                    })
                    .collect()
            }
        };

        let mut heights_m = vec![0.0f32; nx * ny];
        // On the fork-safe pool (rayon's global one hangs a forked child).
        safenav_core::pool::run(|| {
            heights_m
                .par_chunks_mut(nx)
                .enumerate()
                .for_each(|(iy, row)| {
                    let y = oy + iy as f32 * res;
                    let y_local = iy as f32 * res;
                    let bumps: Vec<&Bump> = spec
                        .bumps
                        .iter()
                        .filter(|b| (b.center_xy_m[1] - y).abs() <= b.shape.extent_m())
                        .collect();
                    let row_patches: Vec<&RoughPatch> = patches
                        .iter()
                        .filter(|p| (p.center[1] - y).abs() <= p.radius)
                        .collect();
                    for (ix, h) in row.iter_mut().enumerate() {
                        let x = ox + ix as f32 * res;
                        let mut z = spec.slope_xy[0] * x + spec.slope_xy[1] * y;
                        if spec.undulation_amplitude_m > 0.0 {
                            z += waves_at(&undulation, x, y);
                        }
                        for b in &bumps {
                            if (b.center_xy_m[0] - x).abs() <= b.shape.extent_m() {
                                z += b.height_at(x, y);
                            }
                        }
                        for p in &row_patches {
                            let dx = x - p.center[0];
                            let dy = y - p.center[1];
                            let r2 = dx * dx + dy * dy;
                            if r2 < p.radius * p.radius {
                                // Smooth window so a patch has no step at its rim.
                                let w = 0.5
                                    * (1.0 + (std::f32::consts::PI * r2.sqrt() / p.radius).cos());
                                z += w * waves_at(&p.waves, x, y);
                            }
                        }
                        if let Some(c) = &spec.corridor {
                            let d =
                                distance_to_polyline_m(&c.centreline_xy_m, x, y) - c.half_width_m;
                            if d > 0.0 {
                                z += c.bank_height_m * (d / c.bank_width_m).min(1.0);
                            }
                        }
                        if let Some(bank) = &spec.bank {
                            let x_local = ix as f32 * res;
                            let d = x_local
                                .min(size_x - x_local)
                                .min(y_local)
                                .min(size_y - y_local);
                            if d < bank.width_m {
                                z += bank.height_m * (1.0 - d / bank.width_m);
                            }
                        }
                        *h = z;
                    }
                });
        });

        // Each value is finite, but their combination need not be (a grade of
        // 1e38 times x, a 1e-40 m wavelength): refuse rather than hand NaN heights to
        // the collider and the ray caster.
        if let Some(i) = heights_m.iter().position(|h| !h.is_finite()) {
            let (ix, iy) = (i % nx, i / nx);
            return Err(Error::config(
                "terrain",
                format!(
                    "the spec gives a height of {} at node (iy={iy}, ix={ix}), world ({}, {}) \
                     m: some sizes, grades or amplitudes are too extreme",
                    heights_m[i],
                    ox + ix as f32 * res,
                    oy + iy as f32 * res
                ),
            ));
        }

        let classes: Vec<ClassProperties> = match &spec.class_override {
            Some(classes) => classes.clone(),
            None => {
                let mut class_stream = Stream::new(seed, streams::CLASSES);
                (0..spec.num_classes)
                    .map(|_| spec.family.sample_class(&mut class_stream))
                    .collect()
            }
        };
        let class_ids = class_regions(
            nx,
            ny,
            res,
            spec.class_region_size_m,
            spec.num_classes,
            seed,
        );
        Ok(Self {
            nx,
            ny,
            resolution_m: res,
            origin_xy_m: spec.origin_or_centred(),
            heights_m,
            class_ids,
            classes,
            seed,
        })
    }

    /// A terrain from explicit arrays (tests, imported maps). `heights_m` and
    /// `class_ids` are row-major `(ny, nx)`; every id must index `classes`.
    pub fn from_grid(
        heights_m: Vec<f32>,
        class_ids: Vec<u8>,
        classes: Vec<ClassProperties>,
        grid_shape_xy: (usize, usize),
        resolution_m: f32,
        origin_xy_m: [f32; 2],
        seed: u64,
    ) -> Result<Self> {
        let (nx, ny) = grid_shape_xy;
        ensure_positive("resolution_m", resolution_m)?;
        ensure_finite("origin_xy_m", &origin_xy_m)?;
        if nx < 2 || ny < 2 || nx.saturating_mul(ny) > MAX_NODES {
            return Err(Error::config(
                "grid_shape_xy",
                format!("need 2 <= nx, ny and nx * ny <= {MAX_NODES}, got ({nx}, {ny})"),
            ));
        }
        if heights_m.len() != nx * ny {
            return Err(Error::shape(
                "heights_m",
                format!("{} values (ny={ny} x nx={nx})", nx * ny),
                heights_m.len().to_string(),
            ));
        }
        if class_ids.len() != nx * ny {
            return Err(Error::shape(
                "class_ids",
                format!("{} values (ny={ny} x nx={nx})", nx * ny),
                class_ids.len().to_string(),
            ));
        }
        ensure_finite("heights_m", &heights_m)?;
        if classes.is_empty() {
            return Err(Error::value("classes", "must hold at least one class"));
        }
        for c in &classes {
            c.validate()?;
        }
        if let Some(bad) = class_ids.iter().find(|&&id| id as usize >= classes.len()) {
            return Err(Error::value(
                "class_ids",
                format!("id {bad} but only {} classes", classes.len()),
            ));
        }
        Ok(Self {
            nx,
            ny,
            resolution_m,
            origin_xy_m,
            heights_m,
            class_ids,
            classes,
            seed,
        })
    }

    /// Grid nodes along x and y.
    pub fn grid_shape_xy(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }

    pub fn origin_xy_m(&self) -> [f32; 2] {
        self.origin_xy_m
    }

    /// The map's max corner (x, y).
    pub fn max_xy_m(&self) -> [f32; 2] {
        [
            self.origin_xy_m[0] + (self.nx - 1) as f32 * self.resolution_m,
            self.origin_xy_m[1] + (self.ny - 1) as f32 * self.resolution_m,
        ]
    }

    /// Row-major `(ny, nx)` heights, metres: the export of the height grid.
    pub fn heights_m(&self) -> &[f32] {
        &self.heights_m
    }

    /// Row-major `(ny, nx)` class ids, indices into [`Terrain::classes`].
    pub fn class_ids(&self) -> &[u8] {
        &self.class_ids
    }

    pub fn classes(&self) -> &[ClassProperties] {
        &self.classes
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn contains(&self, x_m: f32, y_m: f32) -> bool {
        let [x1, y1] = self.max_xy_m();
        x_m >= self.origin_xy_m[0] && x_m <= x1 && y_m >= self.origin_xy_m[1] && y_m <= y1
    }

    /// Continuous grid coordinates, clamped onto the map.
    fn grid_coords(&self, x_m: f32, y_m: f32) -> (usize, usize, f32, f32) {
        let gx = ((x_m - self.origin_xy_m[0]) / self.resolution_m).clamp(0.0, (self.nx - 1) as f32);
        let gy = ((y_m - self.origin_xy_m[1]) / self.resolution_m).clamp(0.0, (self.ny - 1) as f32);
        let ix = (gx as usize).min(self.nx - 2);
        let iy = (gy as usize).min(self.ny - 2);
        (ix, iy, gx - ix as f32, gy - iy as f32)
    }

    #[inline]
    fn h(&self, ix: usize, iy: usize) -> f32 {
        self.heights_m[iy * self.nx + ix]
    }

    /// Bilinear height, metres; outside the map the edge value is held.
    pub fn height_at(&self, x_m: f32, y_m: f32) -> f32 {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let h00 = self.h(ix, iy);
        let h10 = self.h(ix + 1, iy);
        let h01 = self.h(ix, iy + 1);
        let h11 = self.h(ix + 1, iy + 1);
        let a = h00 + (h10 - h00) * fx;
        let b = h01 + (h11 - h01) * fx;
        a + (b - a) * fy
    }

    /// Unit upward normal of the bilinear surface.
    pub fn normal_at(&self, x_m: f32, y_m: f32) -> [f32; 3] {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let h00 = self.h(ix, iy);
        let h10 = self.h(ix + 1, iy);
        let h01 = self.h(ix, iy + 1);
        let h11 = self.h(ix + 1, iy + 1);
        let dhdx = ((h10 - h00) * (1.0 - fy) + (h11 - h01) * fy) / self.resolution_m;
        let dhdy = ((h01 - h00) * (1.0 - fx) + (h11 - h10) * fx) / self.resolution_m;
        let inv = 1.0 / (1.0 + dhdx * dhdx + dhdy * dhdy).sqrt();
        [-dhdx * inv, -dhdy * inv, inv]
    }

    /// Class id of the nearest grid node.
    pub fn class_at(&self, x_m: f32, y_m: f32) -> u8 {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let ix = if fx >= 0.5 { ix + 1 } else { ix };
        let iy = if fy >= 0.5 { iy + 1 } else { iy };
        self.class_ids[iy * self.nx + ix]
    }

    pub fn class_properties_at(&self, x_m: f32, y_m: f32) -> &ClassProperties {
        &self.classes[self.class_at(x_m, y_m) as usize]
    }

    /// Sub-grid road roughness at a point, metres: smooth value noise on a lattice of
    /// the class's wavelength, amplitude `micro_roughness_m`. Not part of the collider;
    /// the vehicle feels it through its suspension.
    pub fn micro_height_at(&self, x_m: f32, y_m: f32) -> f32 {
        let id = self.class_at(x_m, y_m);
        let class = &self.classes[id as usize];
        if class.micro_roughness_m == 0.0 {
            return 0.0;
        }
        class.micro_roughness_m
            * value_noise(
                self.seed,
                streams::MICRO + ((id as u64) << 8),
                x_m / class.micro_wavelength_m,
                y_m / class.micro_wavelength_m,
            )
    }
}

/// Smooth 2-D value noise in [-1, 1] on the unit lattice.
fn value_noise(seed: u64, stream: u64, x: f32, y: f32) -> f32 {
    let fx = x.floor();
    let fy = y.floor();
    let (tx, ty) = (x - fx, y - fy);
    let (ix, iy) = (fx as i64, fy as i64);
    let corner = |dx: i64, dy: i64| {
        let key = ((ix + dx) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((iy + dy) as u64);
        2.0 * rng::unit_f32(rng::bits(seed, stream, key)) - 1.0
    };
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let a = corner(0, 0) + (corner(1, 0) - corner(0, 0)) * sx;
    let b = corner(0, 1) + (corner(1, 1) - corner(0, 1)) * sx;
    a + (b - a) * sy
}

/// Jittered-grid Voronoi regions, each with a random class id: an O(9) search per node.
fn class_regions(
    nx: usize,
    ny: usize,
    res: f32,
    region_m: f32,
    num_classes: u32,
    seed: u64,
) -> Vec<u8> {
    if num_classes == 1 {
        return vec![0; nx * ny];
    }
    let site = |cx: i64, cy: i64| -> ([f32; 2], u8) {
        let key = (cx as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (cy as u64);
        let b0 = rng::bits(seed, streams::REGIONS, key);
        let b1 = rng::mix64(b0);
        let b2 = rng::mix64(b1);
        let pos = [
            (cx as f32 + rng::unit_f32(b0)) * region_m,
            (cy as f32 + rng::unit_f32(b1)) * region_m,
        ];
        (pos, ((b2 >> 32) % num_classes as u64) as u8)
    };
    let mut ids = vec![0u8; nx * ny];
    // On the fork-safe pool (rayon's global one hangs a forked child).
    safenav_core::pool::run(|| {
        ids.par_chunks_mut(nx).enumerate().for_each(|(iy, row)| {
            let y = iy as f32 * res;
            let cy = (y / region_m).floor() as i64;
            for (ix, id) in row.iter_mut().enumerate() {
                let x = ix as f32 * res;
                let cx = (x / region_m).floor() as i64;
                let mut best = (f32::INFINITY, 0u8);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (p, class) = site(cx + dx, cy + dy);
                        let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2);
                        if d2 < best.0 {
                            best = (d2, class);
                        }
                    }
                }
                *id = best.1;
            }
        });
    });
    ids
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec_with(bumps: Vec<Bump>) -> TerrainSpec {
        TerrainSpec {
            bumps,
            ..TerrainSpec::flat([40.0, 20.0], 0.05)
        }
    }

    fn peak_at(t: &Terrain, x: f32, y: f32) -> f32 {
        t.height_at(x, y)
    }

    /// Regression (found by `props::generate_gives_finite_terrain_or_an_error`): a
    /// finite but huge grade validated and generated infinite heights.
    #[test]
    fn a_spec_whose_heights_overflow_is_an_error() {
        let mut spec = TerrainSpec::flat([1.0, 1.0], 0.3);
        spec.origin_xy_m = Some([-3.0, 2.0]);
        spec.slope_xy = [f32::MAX, 0.0];
        assert!(spec.validate().is_ok());
        let err = Terrain::generate(&spec, 0).unwrap_err();
        assert!(
            matches!(err, Error::Config { ref name, .. } if name == "terrain"),
            "{err:?}"
        );
        spec.slope_xy = [0.05, -0.1];
        assert!(Terrain::generate(&spec, 0).is_ok());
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
                Err(Error::Value { name, .. }) => assert_eq!(name, format!("bump.{field}")),
                other => panic!("{shape} {field}: {other:?}"),
            }
        }
        // A missing parameter is a config error, and so is a count that is not a
        // whole number (the wrong type); a whole count out of range is a value error.
        assert!(matches!(
            BumpShape::from_named("log", &named(&[("radius_m", 0.1)])),
            Err(Error::Config { .. })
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
            Err(Error::Config { ref name, .. }) if name == "bump.num_steps"
        ));
        let literal = BumpShape::Ledges {
            num_steps: 0,
            step_height_m: 0.05,
            step_length_m: 1.0,
            width_m: 8.0,
        };
        assert!(matches!(literal.validate(), Err(Error::Value { .. })));
    }

    #[test]
    fn generation_is_deterministic_and_seed_dependent() {
        let spec = TerrainSpec {
            undulation_amplitude_m: 0.2,
            rough_patches: Some(RoughPatchSpec {
                count: 6,
                amplitude_range_m: [0.02, 0.08],
                wavelength_range_m: [0.5, 2.0],
                radius_range_m: [2.0, 5.0],
            }),
            bank: Some(BankSpec {
                width_m: 2.0,
                height_m: 3.0,
            }),
            family: EnvironmentFamily::Rough,
            num_classes: 4,
            class_override: None,
            class_region_size_m: 5.0,
            ..TerrainSpec::flat([30.0, 20.0], 0.1)
        };
        let a = Terrain::generate(&spec, 42).unwrap();
        let b = Terrain::generate(&spec, 42).unwrap();
        let c = Terrain::generate(&spec, 43).unwrap();
        let bits = |t: &Terrain| {
            t.heights_m()
                .iter()
                .map(|h| h.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.class_ids(), b.class_ids());
        assert_eq!(a.classes(), b.classes());
        assert_ne!(bits(&a), bits(&c));
        // Several classes actually appear.
        let mut seen = [false; 4];
        for &id in a.class_ids() {
            seen[id as usize] = true;
        }
        assert!(seen.iter().filter(|&&s| s).count() >= 2);
        // The bank rises to its full height at the edge.
        let h_edge = a.height_at(-15.0, 0.0);
        let h_in = a.height_at(-12.0, 0.0);
        assert!(h_edge - h_in > 2.0, "edge {h_edge} inner {h_in}");
    }

    #[test]
    fn bilinear_height_and_normal_on_a_plane() {
        let spec = TerrainSpec {
            slope_xy: [0.1, -0.2],
            ..TerrainSpec::flat([10.0, 10.0], 0.25)
        };
        let t = Terrain::generate(&spec, 0).unwrap();
        for &(x, y) in &[(0.0, 0.0), (1.13, -2.71), (3.3, 4.4)] {
            assert!((t.height_at(x, y) - (0.1 * x - 0.2 * y)).abs() < 1e-5);
            let n = t.normal_at(x, y);
            let norm = (1.0f32 + 0.01 + 0.04).sqrt();
            assert!((n[0] + 0.1 / norm).abs() < 1e-5);
            assert!((n[1] - 0.2 / norm).abs() < 1e-5);
            assert!((n[2] - 1.0 / norm).abs() < 1e-5);
        }
    }

    #[test]
    fn families_draw_different_properties() {
        let mean_grip = |f: EnvironmentFamily| {
            let mut s = Stream::new(9, 0);
            (0..500).map(|_| f.sample_class(&mut s).grip).sum::<f32>() / 500.0
        };
        assert!(
            mean_grip(EnvironmentFamily::ProfiledRoad)
                > mean_grip(EnvironmentFamily::Grassland) + 0.2
        );
        let mut s = Stream::new(1, 0);
        for f in EnvironmentFamily::ALL {
            assert_eq!(EnvironmentFamily::from_name(f.name()).unwrap(), f);
            f.sample_class(&mut s).validate().unwrap();
        }
        assert!(EnvironmentFamily::from_name("moon").is_err());
    }

    #[test]
    fn micro_roughness_is_bounded_and_class_dependent() {
        let mut classes = vec![ClassProperties::ideal(); 2];
        classes[1].micro_roughness_m = 0.02;
        classes[1].micro_wavelength_m = 0.2;
        let (nx, ny) = (11, 11);
        let ids: Vec<u8> = (0..nx * ny).map(|i| u8::from(i % nx >= 5)).collect();
        let t = Terrain::from_grid(
            vec![0.0; nx * ny],
            ids,
            classes,
            (nx, ny),
            1.0,
            [0.0, 0.0],
            3,
        )
        .unwrap();
        assert_eq!(t.micro_height_at(1.0, 5.0), 0.0);
        let samples: Vec<f32> = (0..200)
            .map(|i| t.micro_height_at(8.0 + i as f32 * 0.01, 5.0))
            .collect();
        assert!(samples.iter().all(|h| h.abs() <= 0.02));
        let spread = samples.iter().cloned().fold(f32::MIN, f32::max)
            - samples.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread > 0.005, "spread {spread}");
    }

    #[test]
    fn invalid_specs_are_rejected() {
        let mut s = TerrainSpec::flat([10.0, 10.0], 0.0);
        assert!(matches!(s.validate(), Err(Error::Value { .. })));
        s.resolution_m = 0.1;
        s.size_xy_m = [f32::NAN, 10.0];
        assert!(s.validate().is_err());
        s.size_xy_m = [10.0, 10.0];
        s.num_classes = 0;
        assert!(s.validate().is_err());
        s.num_classes = 1;
        s.bumps.push(Bump {
            shape: BumpShape::Rock {
                height_m: -1.0,
                radius_m: 1.0,
            },
            center_xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
        });
        assert!(Terrain::generate(&s, 0).is_err());
        let huge = TerrainSpec::flat([1.0e5, 1.0e5], 0.01);
        assert!(matches!(huge.validate(), Err(Error::Config { .. })));
        let bad = Terrain::from_grid(
            vec![0.0; 3],
            vec![0; 4],
            vec![ClassProperties::ideal()],
            (2, 2),
            1.0,
            [0.0; 2],
            0,
        );
        assert!(matches!(bad, Err(Error::Shape { .. })));
    }
}

/// Property tests: bump shapes from named parameters (the scenario-file form) and
/// whole terrain specs, on random and adversarial values: `Ok` with finite results
/// or a typed error, never a panic.
#[cfg(test)]
mod props {
    use super::*;
    use proptest::prelude::*;

    /// A size as a file may give it: ordinary, or zero, negative, tiny, huge, NaN, inf.
    fn size() -> impl Strategy<Value = f32> {
        prop_oneof![
            6 => 0.05f32..5.0,
            1 => (1u32..60).prop_map(|v| v as f32),
            1 => prop_oneof![
                Just(0.0f32), Just(-0.0), Just(-1.0), Just(1.0e-30), Just(1.0e-45),
                Just(1.0e30), Just(f32::MAX), Just(f32::NAN), Just(f32::INFINITY),
                Just(f32::NEG_INFINITY), Just(2.5),
            ],
        ]
    }

    /// Whether `value` is what `BumpShape::validate` documents for parameter `key`
    /// of `shape`.
    fn valid_param(shape: &str, key: &str, value: f32) -> bool {
        match (shape, key) {
            ("ledges", "num_steps") => {
                value.is_finite()
                    && value.fract() == 0.0
                    && (1.0..=MAX_STEPS as f32).contains(&value)
            }
            ("ramp", "plateau_length_m") => value.is_finite() && value >= 0.0,
            _ => value.is_finite() && value > 0.0,
        }
    }

    /// The parameter names of each shape, from a template of it.
    fn keys(shape: &str) -> Vec<&'static str> {
        let params: Vec<(String, f32)> = [
            "height_m",
            "length_m",
            "width_m",
            "sigma_m",
            "ramp_length_m",
            "plateau_length_m",
            "depth_m",
            "radius_m",
            "amplitude_m",
            "wavelength_m",
            "rut_width_m",
            "spacing_m",
            "num_steps",
            "step_height_m",
            "step_length_m",
        ]
        .iter()
        .map(|k| (k.to_string(), 1.0))
        .collect();
        // Every key present: the only error is "unknown parameter", which names
        // the first unused key; drop the unused ones until the shape builds.
        let mut params = params;
        loop {
            match BumpShape::from_named(shape, &params) {
                Ok(built) => return built.named().1.into_iter().map(|(k, _)| k).collect(),
                Err(Error::Config { message, .. }) => {
                    let i = params
                        .iter()
                        .position(|(k, _)| message.contains(&format!("{k:?}")))
                        .expect("an unknown-parameter error names a key");
                    params.remove(i);
                }
                Err(other) => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn tiny_mounds_and_rocks_are_flat_not_nan() {
        for shape in [
            BumpShape::GaussianMound {
                height_m: 0.2,
                sigma_m: 1.0e-30,
            },
            BumpShape::Rock {
                height_m: 0.2,
                radius_m: 1.0e-30,
            },
        ] {
            for (u, v) in [(0.0, 0.0), (1.0e-31, 0.0), (0.5, 0.5)] {
                assert_eq!(shape.height_local(u, v), 0.0, "{shape:?} at {u} {v}");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// `from_named` is `Ok` exactly for a known shape with exactly its keys and
        /// valid values; an `Ok` shape round-trips through `named` and has finite
        /// extents, and at sizes above 1 mm finite heights everywhere.
        #[test]
        fn bump_from_named_accepts_exactly_valid_shapes(
            shape in prop_oneof![
                9 => proptest::sample::select(&BumpShape::NAMES[..]), 1 => Just("blob")
            ],
            values in proptest::collection::vec(size(), 4),
            drop_key in prop_oneof![4 => Just(None), 1 => (0usize..4).prop_map(Some)],
            extra_key in prop_oneof![4 => Just(None), 1 => Just(Some("colour"))],
            points in proptest::collection::vec((-1.0e3f32..1.0e3, -20.0f32..20.0), 16),
        ) {
            let names = if BumpShape::NAMES.contains(&shape) { keys(shape) } else { vec!["height_m"] };
            let mut params: Vec<(String, f32)> = names
                .iter()
                .zip(&values)
                .map(|(k, v)| (k.to_string(), *v))
                .collect();
            if let Some(i) = drop_key.filter(|&i| i < params.len()) {
                params.remove(i);
            }
            if let Some(k) = extra_key {
                params.push((k.to_owned(), 1.0));
            }
            let valid = BumpShape::NAMES.contains(&shape)
                && drop_key.is_none_or(|i| i >= names.len())
                && extra_key.is_none()
                && params.iter().all(|(k, v)| valid_param(shape, k, *v));
            let built = BumpShape::from_named(shape, &params);
            prop_assert_eq!(built.is_ok(), valid, "{} {:?}: {:?}", shape, params, built);
            let Ok(built) = built else { return Ok(()) };
            let (name, named) = built.named();
            prop_assert_eq!(name, shape);
            let again: Vec<(String, f32)> = named.iter().map(|(k, v)| (k.to_string(), *v)).collect();
            prop_assert_eq!(BumpShape::from_named(name, &again), Ok(built));
            let [hx, hy] = built.half_extents_m();
            prop_assert!(hx >= 0.0 && hy >= 0.0 && !hx.is_nan() && !hy.is_nan());
            let sane = named.iter().all(|(k, v)| *k == "num_steps" || *v == 0.0 || (1.0e-3..=1.0e3).contains(v));
            for (u, v) in points {
                for (u, v) in [(u, v), (u * 1.0e-3, v * 1.0e-2), (0.0, 0.0)] {
                    let h = built.height_local(u, v);
                    // Never NaN, whatever the valid sizes (a square that underflows
                    // to 0 once gave 0 / 0 at the centre); finite at sane sizes.
                    prop_assert!(!h.is_nan(), "{:?} at ({}, {}): {}", built, u, v, h);
                    prop_assert!(!sane || h.is_finite(), "{:?} at ({}, {}): {}", built, u, v, h);
                }
            }
        }

        /// A small terrain spec with random (adversarial) values either fails to
        /// validate or generates finite heights and in-range class ids.
        #[test]
        fn generate_gives_finite_terrain_or_an_error(
            size_xy in (1.0f32..12.0, 1.0f32..12.0),
            resolution in prop_oneof![4 => 0.3f32..2.0, 1 => size()],
            origin in prop_oneof![4 => Just([-3.0f32, 2.0]), 1 => Just([1.0e30f32, -1.0e30]),
                                  1 => Just([f32::NAN, 0.0])],
            undulation in (prop_oneof![3 => 0.0f32..0.5, 1 => size()], size()),
            slope in prop_oneof![4 => Just([0.05f32, -0.1]), 1 => Just([1.0e30f32, 1.0e30]),
                                 1 => Just([f32::MAX, 0.0])],
            bump_shape in proptest::sample::select(&BumpShape::NAMES[..]),
            bump_values in proptest::collection::vec(size(), 4),
            bump_at in prop_oneof![4 => Just([0.0f32, 3.0, 0.3]), 1 => Just([1.0e30f32, 0.0, 1.0e30])],
            rough in prop_oneof![2 => Just(None), 1 => (0u32..3, size(), size(), size())
                .prop_map(|(count, a, w, r)| Some(RoughPatchSpec {
                    count,
                    amplitude_range_m: [a, a * 2.0],
                    wavelength_range_m: [w, w * 1.5],
                    radius_range_m: [r, r + 1.0],
                }))],
            bank in prop_oneof![2 => Just(None), 1 => (size(), size())
                .prop_map(|(width_m, height_m)| Some(BankSpec { width_m, height_m }))],
            corridor in prop_oneof![2 => Just(None), 1 => (size(), size(), size(), -1.0e3f32..1.0e3)
                .prop_map(|(half_width_m, bank_width_m, bank_height_m, far)| Some(CorridorSpec {
                    centreline_xy_m: vec![[-2.0, 1.0], [far, 5.0], [far, 5.0], [3.0, f32::MAX / 2.0]],
                    half_width_m,
                    bank_width_m,
                    bank_height_m,
                }))],
            num_classes in prop_oneof![4 => 1u32..5, 1 => Just(0u32), 1 => Just(256u32)],
            region in size(),
            seed in any::<u64>(),
        ) {
            let names = keys(bump_shape);
            let params: Vec<(String, f32)> =
                names.iter().zip(&bump_values).map(|(k, v)| (k.to_string(), *v)).collect();
            let bumps = match BumpShape::from_named(bump_shape, &params) {
                Ok(shape) => vec![Bump {
                    shape,
                    center_xy_m: [bump_at[0], bump_at[1]],
                    yaw_rad: bump_at[2],
                }],
                Err(_) => Vec::new(),
            };
            let spec = TerrainSpec {
                size_xy_m: [size_xy.0, size_xy.1],
                resolution_m: resolution,
                origin_xy_m: Some(origin),
                undulation_amplitude_m: undulation.0,
                undulation_wavelength_m: undulation.1,
                slope_xy: slope,
                bumps,
                rough_patches: rough,
                bank,
                corridor,
                family: EnvironmentFamily::Rough,
                num_classes,
                class_override: None,
                class_region_size_m: region,
            };
            // Keep each case small: a grid over 20k nodes is a resolution test, not this.
            let [fx, fy] = spec.node_counts();
            prop_assume!(fx * fy <= 2.0e4 || fx.is_nan() || fy.is_nan());
            match Terrain::generate(&spec, seed) {
                // Any `Error` variant is a typed answer.
                Err(_) => {}
                Ok(terrain) => {
                    prop_assert!(spec.validate().is_ok());
                    if let Some(i) = terrain.heights_m.iter().position(|h| !h.is_finite()) {
                        prop_assert!(false, "height {} at node {} of {:?}", terrain.heights_m[i], i, spec);
                    }
                    prop_assert!(terrain.class_ids.iter().all(|&c| (c as usize) < terrain.classes.len()));
                }
            }
        }
    }
}
