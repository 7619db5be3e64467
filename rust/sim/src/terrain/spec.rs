//! The terrain spec, the `[terrain]` table of a scenario file: environment families
//! and their class properties, rough patches, banks, corridors, and the range checks
//! of `validate`.

use serde::{Deserialize, Serialize};

use super::Bump;
use crate::error::{ensure_finite, ensure_non_negative, ensure_positive, Error, Result};
use crate::rng::Stream;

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
    pub(super) fn node_counts(&self) -> [f64; 2] {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
