//! Parameters of the four-wheel car and its low-level controllers: Ackermann
//! steering with a rate-limited actuator, and a PI speed controller that turns the
//! action's speed command into a drive force.
//!
//! Rapier's ray-cast suspension multiplies stiffness and damping by the chassis mass;
//! the conversions from natural frequency and damping ratio live here.

use serde::{Deserialize, Serialize};

use crate::error::{ensure_finite, ensure_non_negative, ensure_positive, Error, Result};

/// A mid-size off-road car (defaults: ~1800 kg, wheelbase 2.7 m, track 1.6 m).
/// Missing fields deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    pub mass_kg: f32,
    /// Principal inertia about body x (roll), y (pitch), z (yaw), kg m^2.
    pub inertia_kgm2: [f32; 3],
    pub wheelbase_m: f32,
    pub track_m: f32,
    /// Distance from the centre of mass forward to the front axle.
    pub cg_to_front_axle_m: f32,
    pub wheel_radius_m: f32,
    /// Unloaded spring length; the wheel hangs at most this far below its hard point.
    pub suspension_rest_length_m: f32,
    /// Compression allowed below the rest length before the bump stop.
    pub suspension_travel_m: f32,
    /// Heave natural frequency of the sprung mass on four springs.
    pub suspension_frequency_hz: f32,
    pub suspension_damping_ratio_compression: f32,
    pub suspension_damping_ratio_rebound: f32,
    pub max_suspension_force_n: f32,
    /// Height of the centre of mass above flat ground at static equilibrium.
    pub rest_cg_height_m: f32,
    /// Chassis collision box half extents (body frame) and centre offset from the CoM.
    pub chassis_half_extents_m: [f32; 3],
    pub chassis_center_in_body_m: [f32; 3],
    pub max_steer_rad: f32,
    pub steer_rate_radps: f32,
    pub max_forward_speed_mps: f32,
    pub max_reverse_speed_mps: f32,
    /// Drive force limit over mass (all four wheels driven), m/s^2.
    pub max_drive_accel_mps2: f32,
    pub max_brake_accel_mps2: f32,
    /// Speed PI gains: acceleration command per m/s of error, and per m of integrated error.
    pub speed_kp_per_s: f32,
    pub speed_ki_per_s2: f32,
    /// Height of the lateral tyre force's line of action, as a fraction of the contact
    /// point's depth below the CoM: 1 is physical; rapier's built-in 0.1 makes cars
    /// nearly impossible to roll, so the world corrects the roll moment to this value.
    pub roll_influence: f32,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 1800.0,
            inertia_kgm2: [700.0, 2800.0, 3100.0],
            wheelbase_m: 2.7,
            track_m: 1.6,
            cg_to_front_axle_m: 1.3,
            wheel_radius_m: 0.38,
            suspension_rest_length_m: 0.5,
            suspension_travel_m: 0.25,
            suspension_frequency_hz: 1.5,
            suspension_damping_ratio_compression: 0.3,
            suspension_damping_ratio_rebound: 0.5,
            max_suspension_force_n: 40_000.0,
            rest_cg_height_m: 0.8,
            chassis_half_extents_m: [2.3, 0.9, 0.5],
            chassis_center_in_body_m: [0.0, 0.0, 0.15],
            max_steer_rad: 0.6,
            steer_rate_radps: 1.2,
            max_forward_speed_mps: 25.0,
            max_reverse_speed_mps: 5.0,
            max_drive_accel_mps2: 4.0,
            max_brake_accel_mps2: 7.0,
            speed_kp_per_s: 1.5,
            speed_ki_per_s2: 0.5,
            roll_influence: 1.0,
        }
    }
}

impl VehicleParams {
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("mass_kg", self.mass_kg),
            ("wheelbase_m", self.wheelbase_m),
            ("track_m", self.track_m),
            ("wheel_radius_m", self.wheel_radius_m),
            ("suspension_rest_length_m", self.suspension_rest_length_m),
            ("suspension_travel_m", self.suspension_travel_m),
            ("suspension_frequency_hz", self.suspension_frequency_hz),
            ("max_suspension_force_n", self.max_suspension_force_n),
            ("rest_cg_height_m", self.rest_cg_height_m),
            ("max_steer_rad", self.max_steer_rad),
            ("steer_rate_radps", self.steer_rate_radps),
            ("max_forward_speed_mps", self.max_forward_speed_mps),
            ("max_drive_accel_mps2", self.max_drive_accel_mps2),
            ("max_brake_accel_mps2", self.max_brake_accel_mps2),
        ] {
            ensure_positive(name, v)?;
        }
        for (name, v) in [
            ("max_reverse_speed_mps", self.max_reverse_speed_mps),
            ("speed_kp_per_s", self.speed_kp_per_s),
            ("speed_ki_per_s2", self.speed_ki_per_s2),
            (
                "suspension_damping_ratio_compression",
                self.suspension_damping_ratio_compression,
            ),
            (
                "suspension_damping_ratio_rebound",
                self.suspension_damping_ratio_rebound,
            ),
            ("roll_influence", self.roll_influence),
        ] {
            ensure_non_negative(name, v)?;
        }
        for (i, v) in self.inertia_kgm2.iter().enumerate() {
            ensure_positive(&format!("inertia_kgm2[{i}]"), *v)?;
        }
        for (i, v) in self.chassis_half_extents_m.iter().enumerate() {
            ensure_positive(&format!("chassis_half_extents_m[{i}]"), *v)?;
        }
        ensure_finite("chassis_center_in_body_m", &self.chassis_center_in_body_m)?;
        if !(self.cg_to_front_axle_m > 0.0 && self.cg_to_front_axle_m < self.wheelbase_m) {
            return Err(Error::config(
                "cg_to_front_axle_m",
                format!(
                    "must lie strictly inside the wheelbase (0, {}), got {}",
                    self.wheelbase_m, self.cg_to_front_axle_m
                ),
            ));
        }
        if self.max_steer_rad >= 1.2 {
            return Err(Error::value(
                "max_steer_rad",
                format!("must be < 1.2 rad, got {}", self.max_steer_rad),
            ));
        }
        if self.static_deflection_m() >= self.suspension_travel_m {
            return Err(Error::config(
                "suspension_frequency_hz",
                format!(
                    "static deflection {:.3} m exceeds the travel {} m: the car would sit on \
                     its bump stops",
                    self.static_deflection_m(),
                    self.suspension_travel_m
                ),
            ));
        }
        if self.hardpoint_z_in_body_m() + self.wheel_radius_m > self.rest_cg_height_m {
            return Err(Error::config(
                "rest_cg_height_m",
                "too low for the wheel radius and suspension: the hard points would sit below \
                 the ground",
            ));
        }
        Ok(())
    }

    /// Rapier's mass-scaled spring rate, 1/s^2: `k_wheel = stiffness * mass`, so
    /// `omega^2 = k_wheel / (mass / 4)` gives `stiffness = omega^2 / 4`.
    pub fn rapier_suspension_stiffness(&self) -> f32 {
        let omega = std::f32::consts::TAU * self.suspension_frequency_hz;
        omega * omega / 4.0
    }

    /// Rapier's mass-scaled damping for a damping ratio: `zeta = c / sqrt(stiffness)`.
    pub fn rapier_suspension_damping(&self, ratio: f32) -> f32 {
        ratio * self.rapier_suspension_stiffness().sqrt()
    }

    /// Per-wheel factor on the spring and damper rates, proportional to the static load
    /// of its axle, so all four corners deflect alike and the car sits level
    /// (order: front-left, front-right, rear-left, rear-right).
    pub fn corner_rate_scales(&self) -> [f32; 4] {
        let front = 2.0 * (self.wheelbase_m - self.cg_to_front_axle_m) / self.wheelbase_m;
        let rear = 2.0 * self.cg_to_front_axle_m / self.wheelbase_m;
        [front, front, rear, rear]
    }

    /// Spring compression at static equilibrium on flat ground.
    pub fn static_deflection_m(&self) -> f32 {
        9.81 / (4.0 * self.rapier_suspension_stiffness())
    }

    /// Body-frame z of the suspension hard points (relative to the CoM) that puts the
    /// CoM at `rest_cg_height_m` at static equilibrium.
    pub fn hardpoint_z_in_body_m(&self) -> f32 {
        -self.rest_cg_height_m + self.wheel_radius_m + self.suspension_rest_length_m
            - self.static_deflection_m()
    }

    /// Body-frame wheel hard points: front-left, front-right, rear-left, rear-right.
    pub fn hardpoints_in_body_m(&self) -> [[f32; 3]; 4] {
        let xf = self.cg_to_front_axle_m;
        let xr = xf - self.wheelbase_m;
        let y = self.track_m / 2.0;
        let z = self.hardpoint_z_in_body_m();
        [[xf, y, z], [xf, -y, z], [xr, y, z], [xr, -y, z]]
    }

    /// Ackermann angles `(left, right)` of the front wheels for a bicycle angle
    /// `steer_rad` (positive = left): both wheels share the rear axle's turn centre.
    pub fn ackermann_rad(&self, steer_rad: f32) -> (f32, f32) {
        if steer_rad.abs() < 1e-6 {
            return (steer_rad, steer_rad);
        }
        let l = self.wheelbase_m;
        let half = self.track_m / 2.0;
        let radius = l / steer_rad.tan(); // signed: > 0 turning left
        ((l / (radius - half)).atan(), (l / (radius + half)).atan())
    }

    /// Kinematic turning radius of the rear axle centre, `L / tan(delta)`.
    pub fn kinematic_radius_m(&self, steer_rad: f32) -> f32 {
        self.wheelbase_m / steer_rad.tan()
    }
}

/// PI speed controller with anti-windup, output an acceleration command in m/s^2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SpeedController {
    integral_m: f32,
}

impl SpeedController {
    pub fn reset(&mut self) {
        self.integral_m = 0.0;
    }

    /// Acceleration command for `speed_cmd_mps` at `speed_mps`, clamped to the drive
    /// and brake limits; the integrator freezes while the output saturates.
    pub fn accel_command(
        &mut self,
        params: &VehicleParams,
        speed_cmd_mps: f32,
        speed_mps: f32,
        dt_secs: f32,
    ) -> f32 {
        let error = speed_cmd_mps - speed_mps;
        let trial = self.integral_m + error * dt_secs;
        let raw = params.speed_kp_per_s * error + params.speed_ki_per_s2 * trial;
        // Braking means accelerating against the direction of motion.
        let (lo, hi) = if speed_mps >= 0.0 {
            (-params.max_brake_accel_mps2, params.max_drive_accel_mps2)
        } else {
            (-params.max_drive_accel_mps2, params.max_brake_accel_mps2)
        };
        let out = raw.clamp(lo, hi);
        if out == raw {
            self.integral_m = trial;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;

    #[test]
    fn default_params_are_valid_and_consistent() {
        let p = VehicleParams::default();
        p.validate().unwrap();
        // Static equilibrium: four springs carry the weight, and the moments about the
        // CoM of the front and rear springs cancel (the car sits level).
        let k_wheel = p.rapier_suspension_stiffness() * p.mass_kg;
        let scales = p.corner_rate_scales();
        let forces = scales.map(|s| s * k_wheel * p.static_deflection_m());
        let f: f32 = forces.iter().sum();
        assert!((f - p.mass_kg * 9.81).abs() < 1e-2 * p.mass_kg);
        let moment = 2.0 * forces[0] * p.cg_to_front_axle_m
            - 2.0 * forces[2] * (p.wheelbase_m - p.cg_to_front_axle_m);
        assert!(moment.abs() < 1e-2);
        // Heave frequency back from the rate.
        let omega = (4.0 * k_wheel / p.mass_kg).sqrt();
        assert!((omega / std::f32::consts::TAU - p.suspension_frequency_hz).abs() < 1e-4);
    }

    #[test]
    fn ackermann_wheels_share_one_turn_centre() {
        let p = VehicleParams::default();
        let steer = 0.3f32;
        let (left, right) = p.ackermann_rad(steer);
        assert!(left > steer && right < steer && right > 0.0);
        let r = p.kinematic_radius_m(steer);
        // Each front wheel's axis passes through (rear axle, r) in the rear-axle frame.
        assert!((p.wheelbase_m / left.tan() - (r - p.track_m / 2.0)).abs() < 1e-4);
        assert!((p.wheelbase_m / right.tan() - (r + p.track_m / 2.0)).abs() < 1e-4);
        let (l2, r2) = p.ackermann_rad(-steer);
        assert!((l2 + right).abs() < 1e-6 && (r2 + left).abs() < 1e-6);
    }

    #[test]
    fn invalid_params_are_rejected() {
        let bad = VehicleParams {
            mass_kg: -1.0,
            ..VehicleParams::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::Core(CoreError::Value { .. }))
        ));
        let bad = VehicleParams {
            cg_to_front_axle_m: 3.0,
            ..VehicleParams::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::Core(CoreError::Config { .. }))
        ));
        let soft = VehicleParams {
            suspension_frequency_hz: 0.5,
            ..VehicleParams::default()
        };
        assert!(matches!(
            soft.validate(),
            Err(Error::Core(CoreError::Config { .. }))
        ));
    }

    #[test]
    fn speed_controller_saturates_and_does_not_wind_up() {
        let p = VehicleParams::default();
        let mut c = SpeedController::default();
        for _ in 0..1000 {
            assert_eq!(c.accel_command(&p, 20.0, 0.0, 0.01), p.max_drive_accel_mps2);
        }
        // No windup: as soon as the error flips, the command goes negative.
        assert!(c.accel_command(&p, 0.0, 1.0, 0.01) < 0.0);
    }
}
