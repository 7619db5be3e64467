//! Setting configuration fields by name, for scenario files and the Python binding:
//! `set("mass_kg", &[1500.0])`. Unknown names are `Error::Config` listing the known
//! ones; wrong arities are `Error::Shape`. Values are range-checked later by each
//! struct's `validate`.

use crate::error::{Error, Result};
use crate::imu::ImuConfig;
use crate::lidar::LidarConfig;
use crate::terrain::ClassProperties;
use crate::vehicle::VehicleParams;
use crate::world::{EpisodeLimits, SimConfig};

fn scalar(name: &str, value: &[f32]) -> Result<f32> {
    match value {
        [v] => Ok(*v),
        _ => Err(Error::shape(
            name,
            "one number",
            format!("{} numbers", value.len()),
        )),
    }
}

fn triple(name: &str, value: &[f32]) -> Result<[f32; 3]> {
    <[f32; 3]>::try_from(value)
        .map_err(|_| Error::shape(name, "3 numbers", format!("{} numbers", value.len())))
}

fn count(name: &str, value: &[f32]) -> Result<usize> {
    let v = scalar(name, value)?;
    if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v <= 1.0e6 {
        Ok(v as usize)
    } else {
        Err(Error::value(
            name,
            format!("must be a non-negative integer, got {v}"),
        ))
    }
}

fn unknown(what: &str, name: &str, known: &[&str]) -> Error {
    Error::config(
        what,
        format!("unknown parameter {name:?}; expected one of {known:?}"),
    )
}

/// A struct whose fields can be set by name.
pub trait SetByName {
    /// The settable names, in declaration order.
    const NAMES: &'static [&'static str];
    fn set(&mut self, name: &str, value: &[f32]) -> Result<()>;

    /// Applies `(name, value)` pairs in order.
    fn set_all(&mut self, pairs: &[(String, Vec<f32>)]) -> Result<()> {
        for (name, value) in pairs {
            self.set(name, value)?;
        }
        Ok(())
    }
}

impl SetByName for VehicleParams {
    const NAMES: &'static [&'static str] = &[
        "mass_kg",
        "inertia_kgm2",
        "wheelbase_m",
        "track_m",
        "cg_to_front_axle_m",
        "wheel_radius_m",
        "suspension_rest_length_m",
        "suspension_travel_m",
        "suspension_frequency_hz",
        "suspension_damping_ratio_compression",
        "suspension_damping_ratio_rebound",
        "max_suspension_force_n",
        "rest_cg_height_m",
        "chassis_half_extents_m",
        "chassis_center_in_body_m",
        "max_steer_rad",
        "steer_rate_radps",
        "max_forward_speed_mps",
        "max_reverse_speed_mps",
        "max_drive_accel_mps2",
        "max_brake_accel_mps2",
        "speed_kp_per_s",
        "speed_ki_per_s2",
        "roll_influence",
    ];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        let label = format!("vehicle.{name}");
        let n = label.as_str();
        match name {
            "mass_kg" => self.mass_kg = scalar(n, v)?,
            "inertia_kgm2" => self.inertia_kgm2 = triple(n, v)?,
            "wheelbase_m" => self.wheelbase_m = scalar(n, v)?,
            "track_m" => self.track_m = scalar(n, v)?,
            "cg_to_front_axle_m" => self.cg_to_front_axle_m = scalar(n, v)?,
            "wheel_radius_m" => self.wheel_radius_m = scalar(n, v)?,
            "suspension_rest_length_m" => self.suspension_rest_length_m = scalar(n, v)?,
            "suspension_travel_m" => self.suspension_travel_m = scalar(n, v)?,
            "suspension_frequency_hz" => self.suspension_frequency_hz = scalar(n, v)?,
            "suspension_damping_ratio_compression" => {
                self.suspension_damping_ratio_compression = scalar(n, v)?
            }
            "suspension_damping_ratio_rebound" => {
                self.suspension_damping_ratio_rebound = scalar(n, v)?
            }
            "max_suspension_force_n" => self.max_suspension_force_n = scalar(n, v)?,
            "rest_cg_height_m" => self.rest_cg_height_m = scalar(n, v)?,
            "chassis_half_extents_m" => self.chassis_half_extents_m = triple(n, v)?,
            "chassis_center_in_body_m" => self.chassis_center_in_body_m = triple(n, v)?,
            "max_steer_rad" => self.max_steer_rad = scalar(n, v)?,
            "steer_rate_radps" => self.steer_rate_radps = scalar(n, v)?,
            "max_forward_speed_mps" => self.max_forward_speed_mps = scalar(n, v)?,
            "max_reverse_speed_mps" => self.max_reverse_speed_mps = scalar(n, v)?,
            "max_drive_accel_mps2" => self.max_drive_accel_mps2 = scalar(n, v)?,
            "max_brake_accel_mps2" => self.max_brake_accel_mps2 = scalar(n, v)?,
            "speed_kp_per_s" => self.speed_kp_per_s = scalar(n, v)?,
            "speed_ki_per_s2" => self.speed_ki_per_s2 = scalar(n, v)?,
            "roll_influence" => self.roll_influence = scalar(n, v)?,
            _ => return Err(unknown("vehicle", name, Self::NAMES)),
        }
        Ok(())
    }
}

impl SetByName for ImuConfig {
    const NAMES: &'static [&'static str] = &[
        "accel_noise_std_mps2",
        "gyro_noise_std_radps",
        "accel_bias_std_mps2",
        "gyro_bias_std_radps",
        "position_in_body_m",
    ];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        let label = format!("imu.{name}");
        let n = label.as_str();
        match name {
            "accel_noise_std_mps2" => self.accel_noise_std_mps2 = scalar(n, v)?,
            "gyro_noise_std_radps" => self.gyro_noise_std_radps = scalar(n, v)?,
            "accel_bias_std_mps2" => self.accel_bias_std_mps2 = scalar(n, v)?,
            "gyro_bias_std_radps" => self.gyro_bias_std_radps = scalar(n, v)?,
            "position_in_body_m" => self.position_in_body_m = triple(n, v)?,
            _ => return Err(unknown("imu", name, Self::NAMES)),
        }
        Ok(())
    }
}

impl SetByName for LidarConfig {
    const NAMES: &'static [&'static str] = &[
        "channels",
        "columns",
        "vertical_fov_rad",
        "min_range_m",
        "max_range_m",
        "range_noise_std_m",
        "dropout_probability",
        "rate_hz",
        "position_in_body_m",
    ];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        let label = format!("lidar.{name}");
        let n = label.as_str();
        match name {
            "channels" => self.channels = count(n, v)?,
            "columns" => self.columns = count(n, v)?,
            "vertical_fov_rad" => self.vertical_fov_rad = scalar(n, v)?,
            "min_range_m" => self.min_range_m = scalar(n, v)?,
            "max_range_m" => self.max_range_m = scalar(n, v)?,
            "range_noise_std_m" => self.range_noise_std_m = scalar(n, v)?,
            "dropout_probability" => self.dropout_probability = scalar(n, v)?,
            "rate_hz" => self.rate_hz = scalar(n, v)?,
            "position_in_body_m" => self.position_in_body_m = triple(n, v)?,
            _ => return Err(unknown("lidar", name, Self::NAMES)),
        }
        Ok(())
    }
}

impl SetByName for EpisodeLimits {
    const NAMES: &'static [&'static str] = &["max_tilt_rad", "stuck_speed_mps", "stuck_time_secs"];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        let label = format!("limits.{name}");
        let n = label.as_str();
        match name {
            "max_tilt_rad" => self.max_tilt_rad = scalar(n, v)?,
            "stuck_speed_mps" => self.stuck_speed_mps = scalar(n, v)?,
            "stuck_time_secs" => self.stuck_time_secs = scalar(n, v)?,
            _ => return Err(unknown("limits", name, Self::NAMES)),
        }
        Ok(())
    }
}

impl SetByName for SimConfig {
    const NAMES: &'static [&'static str] = &["physics_rate_hz", "imu_rate_hz", "solver_iterations"];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        match name {
            "physics_rate_hz" => self.physics_rate_hz = scalar("physics_rate_hz", v)?,
            "imu_rate_hz" => self.imu_rate_hz = scalar("imu_rate_hz", v)?,
            "solver_iterations" => self.solver_iterations = count("solver_iterations", v)?,
            _ => return Err(unknown("sim", name, Self::NAMES)),
        }
        Ok(())
    }
}

impl SetByName for ClassProperties {
    const NAMES: &'static [&'static str] = &[
        "grip",
        "side_friction_stiffness",
        "micro_roughness_m",
        "micro_wavelength_m",
        "compliance",
        "reflectivity",
    ];

    fn set(&mut self, name: &str, v: &[f32]) -> Result<()> {
        let label = format!("class.{name}");
        let n = label.as_str();
        match name {
            "grip" => self.grip = scalar(n, v)?,
            "side_friction_stiffness" => self.side_friction_stiffness = scalar(n, v)?,
            "micro_roughness_m" => self.micro_roughness_m = scalar(n, v)?,
            "micro_wavelength_m" => self.micro_wavelength_m = scalar(n, v)?,
            "compliance" => self.compliance = scalar(n, v)?,
            "reflectivity" => self.reflectivity = scalar(n, v)?,
            _ => return Err(unknown("class", name, Self::NAMES)),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_by_name_sets_checks_arity_and_rejects_unknown_names() {
        let mut p = VehicleParams::default();
        p.set("mass_kg", &[1500.0]).unwrap();
        p.set("inertia_kgm2", &[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(p.mass_kg, 1500.0);
        assert_eq!(p.inertia_kgm2, [1.0, 2.0, 3.0]);
        assert!(matches!(
            p.set("mass_kg", &[1.0, 2.0]),
            Err(Error::Shape { .. })
        ));
        let err = p.set("mass", &[1.0]).unwrap_err();
        assert!(matches!(err, Error::Config { .. }));
        assert!(err.to_string().contains("mass_kg"));
        // Every advertised name is settable.
        for name in VehicleParams::NAMES {
            let v: &[f32] = if name.ends_with("kgm2") || name.starts_with("chassis") {
                &[1.0, 1.0, 1.0]
            } else {
                &[1.0]
            };
            p.set(name, v).unwrap();
        }
        let mut l = LidarConfig::default();
        l.set("columns", &[512.0]).unwrap();
        assert_eq!(l.columns, 512);
        assert!(matches!(
            l.set("columns", &[512.5]),
            Err(Error::Value { .. })
        ));
        let mut s = SimConfig::default();
        s.set("physics_rate_hz", &[100.0]).unwrap();
        assert!(s.set("gravity", &[1.0]).is_err());
    }
}

/// Property tests: any name and any numbers give `Ok` or a typed error, never a
/// panic; a failed set changes nothing, and whatever was set validates or errs.
#[cfg(test)]
mod props {
    use super::*;
    use proptest::prelude::*;

    /// Numbers a scenario file or a dict may carry, adversarial ones included.
    fn number() -> impl Strategy<Value = f32> {
        prop_oneof![
            4 => -10.0f32..1.0e3,
            1 => (0u32..200).prop_map(|v| v as f32),
            1 => prop_oneof![
                Just(0.0f32), Just(-0.0), Just(-1.0), Just(0.5), Just(1.0e6), Just(1.0e7),
                Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY), Just(f32::MAX),
                Just(f32::MIN_POSITIVE), Just(1.0e-45),
            ],
        ]
    }

    /// Sets `(name, value)` on `target`, then validates it: `Ok` only for a
    /// known name, an unknown one is `Error::Config`, a failed set leaves `T` as it
    /// was.
    fn check<T: SetByName + std::fmt::Debug>(
        mut target: T,
        name: &str,
        value: &[f32],
        validate: impl Fn(&T) -> Result<()>,
    ) -> std::result::Result<(), TestCaseError> {
        let before = format!("{target:?}");
        match target.set(name, value) {
            Ok(()) => {
                prop_assert!(T::NAMES.contains(&name));
                prop_assert!(value.len() == 1 || value.len() == 3);
                // Range checks happen here; either answer is fine, a panic is not.
                let _ = validate(&target);
            }
            Err(err) => {
                prop_assert_eq!(format!("{target:?}"), before);
                if !T::NAMES.contains(&name) {
                    prop_assert!(matches!(err, Error::Config { .. }), "{:?}", err);
                } else {
                    prop_assert!(
                        matches!(err, Error::Shape { .. } | Error::Value { .. }),
                        "{:?}",
                        err
                    );
                }
            }
        }
        Ok(())
    }

    fn any_name(names: &'static [&'static str]) -> impl Strategy<Value = String> {
        prop_oneof![
            4 => proptest::sample::select(names).prop_map(str::to_owned),
            1 => "[a-z_]{0,12}",
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn set_by_name_never_panics(
            which in 0usize..6,
            vehicle in any_name(VehicleParams::NAMES),
            imu in any_name(ImuConfig::NAMES),
            lidar in any_name(LidarConfig::NAMES),
            limits in any_name(EpisodeLimits::NAMES),
            sim in any_name(SimConfig::NAMES),
            class in any_name(ClassProperties::NAMES),
            value in proptest::collection::vec(number(), 0..5),
        ) {
            match which {
                0 => check(VehicleParams::default(), &vehicle, &value, VehicleParams::validate)?,
                1 => check(ImuConfig::default(), &imu, &value, ImuConfig::validate)?,
                2 => check(LidarConfig::default(), &lidar, &value, LidarConfig::validate)?,
                3 => check(EpisodeLimits::default(), &limits, &value, |_| Ok(()))?,
                4 => check(SimConfig::default(), &sim, &value, SimConfig::validate)?,
                _ => check(ClassProperties::ideal(), &class, &value, ClassProperties::validate)?,
            }
        }
    }
}
