//! The scenario-file form of bumps: a shape by name with its parameters by name, and
//! a placed [`Bump`] as one flat table.

use serde::{Deserialize, Serialize};

use super::shapes::BumpShape;
use crate::error::{Error, Result};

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
/// [`TerrainSpec::validate`](super::TerrainSpec::validate) (or [`BumpShape::validate`]), not
/// when deserializing.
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
    pub(super) fn height_at(&self, x: f32, y: f32) -> f32 {
        let (s, c) = self.yaw_rad.sin_cos();
        let dx = x - self.center_xy_m[0];
        let dy = y - self.center_xy_m[1];
        self.shape.height_local(c * dx + s * dy, -s * dx + c * dy)
    }
}
