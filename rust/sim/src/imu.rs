//! The IMU at the physics rate: body-frame specific force (gravity included, so a
//! level car at rest reads z = +9.81), angular velocity and angular acceleration, each
//! from finite differences of the chassis state, plus seeded white noise and a
//! constant per-episode bias.

use serde::{Deserialize, Serialize};

use crate::error::{ensure_finite, ensure_non_negative, Result};
use crate::rng;

/// Noise model and mounting of the IMU. Missing fields deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuConfig {
    /// Standard deviation of the white noise on each specific-force axis, m/s^2.
    pub accel_noise_std_mps2: f32,
    /// Standard deviation of the white noise on each gyro axis, rad/s.
    pub gyro_noise_std_radps: f32,
    /// Standard deviation of the per-episode constant accelerometer bias, m/s^2.
    pub accel_bias_std_mps2: f32,
    /// Standard deviation of the per-episode constant gyro bias, rad/s.
    pub gyro_bias_std_radps: f32,
    /// IMU position relative to the chassis centre of mass, body frame, metres.
    pub position_in_body_m: [f32; 3],
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            accel_noise_std_mps2: 0.05,
            gyro_noise_std_radps: 0.003,
            accel_bias_std_mps2: 0.02,
            gyro_bias_std_radps: 0.0005,
            position_in_body_m: [0.0, 0.0, 0.0],
        }
    }
}

impl ImuConfig {
    /// A perfect IMU (no noise, no bias) at the centre of mass.
    pub fn ideal() -> Self {
        Self {
            accel_noise_std_mps2: 0.0,
            gyro_noise_std_radps: 0.0,
            accel_bias_std_mps2: 0.0,
            gyro_bias_std_radps: 0.0,
            position_in_body_m: [0.0; 3],
        }
    }

    pub fn validate(&self) -> Result<()> {
        ensure_non_negative("imu.accel_noise_std_mps2", self.accel_noise_std_mps2)?;
        ensure_non_negative("imu.gyro_noise_std_radps", self.gyro_noise_std_radps)?;
        ensure_non_negative("imu.accel_bias_std_mps2", self.accel_bias_std_mps2)?;
        ensure_non_negative("imu.gyro_bias_std_radps", self.gyro_bias_std_radps)?;
        ensure_finite("imu.position_in_body_m", &self.position_in_body_m)
    }
}

/// One IMU sample, body frame (x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuSample {
    pub time_secs: f32,
    /// Specific force `R^T (a - g)`, m/s^2: +9.81 on z for a level car at rest.
    pub specific_force_in_body_mps2: [f32; 3],
    pub angular_velocity_in_body_radps: [f32; 3],
    /// Finite-difference angular acceleration; x is roll, y is pitch, rad/s^2.
    pub angular_accel_in_body_radps2: [f32; 3],
}

impl ImuSample {
    /// Names of the numbers [`ImuSample::write_row`] writes, in order (the Python
    /// binding's `IMU_COLUMNS`).
    pub const COLUMNS: [&'static str; 10] = [
        "time_secs",
        "specific_force_x_mps2",
        "specific_force_y_mps2",
        "specific_force_z_mps2",
        "angular_velocity_x_radps",
        "angular_velocity_y_radps",
        "angular_velocity_z_radps",
        "angular_accel_x_radps2",
        "angular_accel_y_radps2",
        "angular_accel_z_radps2",
    ];

    /// Appends the sample as one row of `COLUMNS.len()` numbers.
    pub fn write_row(&self, out: &mut Vec<f32>) {
        out.push(self.time_secs);
        out.extend(self.specific_force_in_body_mps2);
        out.extend(self.angular_velocity_in_body_radps);
        out.extend(self.angular_accel_in_body_radps2);
    }
}

/// Adds the configured noise and bias to true samples; a pure function of
/// `(seed, step)` so episodes replay bit for bit.
#[derive(Debug, Clone)]
pub struct ImuNoise {
    config: ImuConfig,
    seed: u64,
    accel_bias: [f32; 3],
    gyro_bias: [f32; 3],
}

const STREAM_BIAS: u64 = 0x1_0001;
const STREAM_NOISE: u64 = 0x1_0002;

impl ImuNoise {
    pub fn new(config: ImuConfig, seed: u64) -> Self {
        let draw = |k: u64| rng::normal(seed, STREAM_BIAS, k);
        let accel_bias = [draw(0), draw(1), draw(2)].map(|z| z * config.accel_bias_std_mps2);
        let gyro_bias = [draw(3), draw(4), draw(5)].map(|z| z * config.gyro_bias_std_radps);
        Self {
            config,
            seed,
            accel_bias,
            gyro_bias,
        }
    }

    pub fn config(&self) -> &ImuConfig {
        &self.config
    }

    /// The measured sample of physics step `step` given the true one.
    pub fn measure(&self, truth: &ImuSample, step: u64) -> ImuSample {
        let noise = |axis: u64| rng::normal(self.seed, STREAM_NOISE, step * 8 + axis);
        let mut out = *truth;
        for k in 0..3 {
            out.specific_force_in_body_mps2[k] +=
                self.accel_bias[k] + self.config.accel_noise_std_mps2 * noise(k as u64);
            out.angular_velocity_in_body_radps[k] +=
                self.gyro_bias[k] + self.config.gyro_noise_std_radps * noise(3 + k as u64);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_has_one_number_per_column_in_order() {
        let s = ImuSample {
            time_secs: 1.0,
            specific_force_in_body_mps2: [2.0, 3.0, 4.0],
            angular_velocity_in_body_radps: [5.0, 6.0, 7.0],
            angular_accel_in_body_radps2: [8.0, 9.0, 10.0],
        };
        let mut row = Vec::new();
        s.write_row(&mut row);
        assert_eq!(row.len(), ImuSample::COLUMNS.len());
        let at = |name: &str| row[ImuSample::COLUMNS.iter().position(|c| *c == name).unwrap()];
        assert_eq!(at("specific_force_z_mps2"), 4.0);
        assert_eq!(at("angular_velocity_x_radps"), 5.0);
        assert_eq!(at("angular_accel_z_radps2"), 10.0);
    }

    #[test]
    fn ideal_noise_is_identity_and_noise_is_seeded() {
        let truth = ImuSample {
            time_secs: 1.0,
            specific_force_in_body_mps2: [0.0, 0.0, 9.81],
            angular_velocity_in_body_radps: [0.1, 0.0, 0.0],
            angular_accel_in_body_radps2: [0.0; 3],
        };
        assert_eq!(
            ImuNoise::new(ImuConfig::ideal(), 3).measure(&truth, 5),
            truth
        );
        let a = ImuNoise::new(ImuConfig::default(), 3);
        let b = ImuNoise::new(ImuConfig::default(), 3);
        assert_eq!(a.measure(&truth, 5), b.measure(&truth, 5));
        assert_ne!(a.measure(&truth, 5), a.measure(&truth, 6));
        // Empirical noise std on z matches the configuration.
        let n = 20_000;
        let zs: Vec<f32> = (0..n)
            .map(|s| a.measure(&truth, s).specific_force_in_body_mps2[2])
            .collect();
        let mean = zs.iter().sum::<f32>() / n as f32;
        let var = zs.iter().map(|z| (z - mean).powi(2)).sum::<f32>() / n as f32;
        assert!((var.sqrt() - 0.05).abs() < 0.003, "std {}", var.sqrt());
        assert!(ImuConfig {
            accel_noise_std_mps2: -1.0,
            ..ImuConfig::default()
        }
        .validate()
        .is_err());
    }
}
