//! A ray-cast LiDAR modelled on the Ouster OS1-128: 128 channels spread evenly over
//! a 45 degree vertical field (+22.5 to -22.5 degrees, channel 0 on top), 512, 1024
//! or 2048 columns, range limits, Gaussian range noise, random dropouts, and an
//! intensity from the terrain class's reflectivity and the incidence angle.
//!
//! Rays are cast in parallel (rayon, one task per column) straight against the
//! terrain, not through rapier's query pipeline (not `Sync`, and walking its BVH to
//! reach the one terrain collider only adds cost; the car is not in the scene, so no
//! self-hits need masking). The fast path casts each column's 128 beams as one fan
//! ([`TerrainRayCaster::cast_fan`]: every beam starts where the beam below it hit,
//! exact for any sensor pose); [`Lidar::sweep_per_ray`] casts every ray on its own
//! and [`Lidar::sweep_parry`] with parry's heightfield, for checks and benches. Every
//! sample's noise is a pure function of `(seed, sweep, ray)`, so sweeps are identical
//! for any thread count. A sweep is instantaneous (no motion distortion within a
//! rotation): all columns share the pose at the sweep time.

use rayon::prelude::*;

use rapier3d::math::{Pose, Vector};

use serde::{Deserialize, Serialize};

use crate::collider::TerrainShape;
use crate::error::{ensure_in_range, ensure_non_negative, ensure_positive, Error, Result};
use crate::raycast::TerrainRayCaster;
use crate::rng;
use crate::terrain::Terrain;

/// An Ouster OS1-like LiDAR. Missing fields deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    pub channels: usize,
    /// 512, 1024 or 2048.
    pub columns: usize,
    pub vertical_fov_rad: f32,
    pub min_range_m: f32,
    pub max_range_m: f32,
    pub range_noise_std_m: f32,
    /// Probability that a ray which hits returns nothing.
    pub dropout_probability: f32,
    /// Sweep rate, Hz (10 or 20 on the OS1).
    pub rate_hz: f32,
    /// Sensor pose in the body frame (the body's CoM frame).
    pub position_in_body_m: [f32; 3],
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            channels: 128,
            columns: 1024,
            vertical_fov_rad: 45f32.to_radians(),
            min_range_m: 0.3,
            max_range_m: 100.0,
            range_noise_std_m: 0.02,
            dropout_probability: 0.01,
            rate_hz: 10.0,
            position_in_body_m: [0.3, 0.0, 1.1],
        }
    }
}

impl LidarConfig {
    pub fn validate(&self) -> Result<()> {
        if !(1..=256).contains(&self.channels) {
            return Err(Error::value(
                "lidar.channels",
                format!("must be in [1, 256], got {}", self.channels),
            ));
        }
        if ![512, 1024, 2048].contains(&self.columns) {
            return Err(Error::value(
                "lidar.columns",
                format!("must be 512, 1024 or 2048, got {}", self.columns),
            ));
        }
        ensure_in_range("lidar.vertical_fov_rad", self.vertical_fov_rad, 0.0, 3.1)?;
        ensure_non_negative("lidar.min_range_m", self.min_range_m)?;
        ensure_positive("lidar.max_range_m", self.max_range_m)?;
        if self.min_range_m >= self.max_range_m {
            return Err(Error::config(
                "lidar.min_range_m",
                format!(
                    "min range {} must be below max range {}",
                    self.min_range_m, self.max_range_m
                ),
            ));
        }
        ensure_non_negative("lidar.range_noise_std_m", self.range_noise_std_m)?;
        ensure_in_range(
            "lidar.dropout_probability",
            self.dropout_probability,
            0.0,
            1.0,
        )?;
        ensure_positive("lidar.rate_hz", self.rate_hz)?;
        crate::error::ensure_finite("lidar.position_in_body_m", &self.position_in_body_m)
    }

    /// Elevation of channel `c`, radians (channel 0 highest).
    pub fn elevation_rad(&self, channel: usize) -> f32 {
        if self.channels == 1 {
            return 0.0;
        }
        let half = self.vertical_fov_rad / 2.0;
        half - self.vertical_fov_rad * channel as f32 / (self.channels - 1) as f32
    }

    /// Azimuth of column `k`, radians, counter-clockwise from the sensor's +x axis.
    pub fn azimuth_rad(&self, column: usize) -> f32 {
        std::f32::consts::TAU * column as f32 / self.columns as f32
    }
}

/// One sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarSweep {
    /// Returned points `[x, y, z, intensity]` in the sensor frame, column-major order
    /// (for each column, channels top to bottom); `(num_points, 4)`.
    pub points_in_sensor: Vec<[f32; 4]>,
    /// Measured range per ray, `(channels, columns)` row-major; 0 where no return.
    pub range_image_m: Vec<f32>,
    /// world_from_sensor at the sweep time.
    pub world_from_sensor: Pose,
    pub sweep_index: u64,
}

const STREAM_LIDAR: u64 = 0x2_0001;

/// The sensor: ray directions precomputed once.
#[derive(Debug, Clone)]
pub struct Lidar {
    config: LidarConfig,
    seed: u64,
    /// Unit directions in the sensor frame, `columns * channels`, column-major.
    directions: Vec<Vector>,
}

impl Lidar {
    pub fn new(config: LidarConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut directions = Vec::with_capacity(config.columns * config.channels);
        for col in 0..config.columns {
            let (sa, ca) = config.azimuth_rad(col).sin_cos();
            for ch in 0..config.channels {
                let (se, ce) = config.elevation_rad(ch).sin_cos();
                directions.push(Vector::new(ce * ca, ce * sa, se));
            }
        }
        Ok(Self {
            config,
            seed,
            directions,
        })
    }

    pub fn config(&self) -> &LidarConfig {
        &self.config
    }

    pub fn num_rays(&self) -> usize {
        self.directions.len()
    }

    /// world_from_sensor for a chassis pose.
    pub fn world_from_sensor(&self, world_from_body: &Pose) -> Pose {
        *world_from_body
            * Pose::from_translation(Vector::from_array(self.config.position_in_body_m))
    }

    /// Casts one sweep from `world_from_sensor` against the terrain: the fast path,
    /// one [`TerrainRayCaster::cast_fan`] per column (column-coherent, exact: the same
    /// ranges as [`Self::sweep_per_ray`]).
    pub fn sweep(
        &self,
        caster: &TerrainRayCaster,
        world_from_sensor: Pose,
        sweep_index: u64,
    ) -> LidarSweep {
        self.sweep_with(
            caster.terrain(),
            world_from_sensor,
            sweep_index,
            |o, dirs, max, out| {
                caster.cast_fan(o, dirs, max, out);
            },
        )
    }

    /// The same sweep with one independent [`TerrainRayCaster::cast_ray`] per ray (the
    /// reference the column-coherent path is checked and benchmarked against).
    pub fn sweep_per_ray(
        &self,
        caster: &TerrainRayCaster,
        world_from_sensor: Pose,
        sweep_index: u64,
    ) -> LidarSweep {
        self.sweep_with(
            caster.terrain(),
            world_from_sensor,
            sweep_index,
            |o, dirs, max, out| {
                for (d, slot) in dirs.iter().zip(out.iter_mut()) {
                    *slot = caster.cast_ray(o, *d, max);
                }
            },
        )
    }

    /// The same sweep cast with parry's heightfield ray cast (the reference the
    /// benches compare against).
    pub fn sweep_parry(
        &self,
        terrain: &Terrain,
        shape: &TerrainShape,
        world_from_sensor: Pose,
        sweep_index: u64,
    ) -> LidarSweep {
        self.sweep_with(
            terrain,
            world_from_sensor,
            sweep_index,
            |o, dirs, max, out| {
                for (d, slot) in dirs.iter().zip(out.iter_mut()) {
                    *slot = shape.cast_ray(o, *d, max);
                }
            },
        )
    }

    /// `cast_column(origin, world_dirs, max_range, hits)` fills one column's hits
    /// (time of impact, normal), channels top to bottom.
    fn sweep_with(
        &self,
        terrain: &Terrain,
        world_from_sensor: Pose,
        sweep_index: u64,
        cast_column: impl Fn(Vector, &[Vector], f32, &mut [Option<(f32, Vector)>]) + Sync,
    ) -> LidarSweep {
        let cfg = &self.config;
        let channels = cfg.channels;
        let origin = world_from_sensor.translation;
        let rot = world_from_sensor.rotation;
        // One task per column: (range, intensity) for each channel.
        // On the fork-safe pool (rayon's global one hangs a forked child).
        let columns: Vec<Vec<(f32, f32)>> = safenav_core::pool::run(|| {
            (0..cfg.columns)
                .into_par_iter()
                .map(|col| {
                    let dirs_w: Vec<Vector> = self.directions[col * channels..(col + 1) * channels]
                        .iter()
                        .map(|&d| rot * d)
                        .collect();
                    let mut hits = vec![None; channels];
                    cast_column(origin, &dirs_w, cfg.max_range_m, &mut hits);
                    hits.iter()
                        .zip(&dirs_w)
                        .enumerate()
                        .map(|(ch, (hit, &dir_w))| match *hit {
                            Some((toi, normal)) if toi >= cfg.min_range_m => {
                                let ray_id = (col * channels + ch) as u64;
                                let key =
                                    sweep_index.wrapping_mul(0x1_0000_0000).wrapping_add(ray_id);
                                let b = rng::bits(self.seed, STREAM_LIDAR, key);
                                if rng::unit_f32(b) < cfg.dropout_probability {
                                    return (0.0, 0.0);
                                }
                                let noise = if cfg.range_noise_std_m > 0.0 {
                                    cfg.range_noise_std_m
                                        * rng::normal(self.seed, STREAM_LIDAR + 1, key)
                                } else {
                                    0.0
                                };
                                let range = (toi + noise).max(cfg.min_range_m);
                                let hit = origin + dir_w * toi;
                                let reflectivity =
                                    terrain.class_properties_at(hit.x, hit.y).reflectivity;
                                let cos_incidence = normal.dot(dir_w).abs().min(1.0);
                                (range, reflectivity * cos_incidence)
                            }
                            _ => (0.0, 0.0),
                        })
                        .collect()
                })
                .collect()
        });

        let mut range_image_m = vec![0.0f32; channels * cfg.columns];
        let mut points_in_sensor = Vec::with_capacity(channels * cfg.columns / 2);
        for (col, samples) in columns.iter().enumerate() {
            for (ch, &(range, intensity)) in samples.iter().enumerate() {
                if range > 0.0 {
                    range_image_m[ch * cfg.columns + col] = range;
                    let d = self.directions[col * channels + ch] * range;
                    points_in_sensor.push([d.x, d.y, d.z, intensity]);
                }
            }
        }
        LidarSweep {
            points_in_sensor,
            range_image_m,
            world_from_sensor,
            sweep_index,
        }
    }
}

/// Plain ray marcher against the bilinear terrain (the baseline the benches compare
/// the parry caster with): fixed steps of `step_m`, then bisection on the crossing.
/// Exits early once the ray climbs above the highest point of the map.
pub fn march_ray(
    terrain: &Terrain,
    max_height_m: f32,
    origin: [f32; 3],
    dir: [f32; 3],
    max_range_m: f32,
    step_m: f32,
) -> Option<f32> {
    let at = |t: f32| {
        let x = origin[0] + dir[0] * t;
        let y = origin[1] + dir[1] * t;
        origin[2] + dir[2] * t - terrain.height_at(x, y)
    };
    let mut t0 = 0.0f32;
    if at(0.0) <= 0.0 {
        return Some(0.0);
    }
    let mut t1 = step_m;
    while t0 < max_range_m {
        let t = t1.min(max_range_m);
        let x = origin[0] + dir[0] * t;
        let y = origin[1] + dir[1] * t;
        if !terrain.contains(x, y) || (dir[2] >= 0.0 && origin[2] + dir[2] * t > max_height_m) {
            return None;
        }
        let g = at(t);
        if g <= 0.0 {
            let (mut lo, mut hi) = (t0, t);
            for _ in 0..20 {
                let mid = 0.5 * (lo + hi);
                if at(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return Some(0.5 * (lo + hi));
        }
        t0 = t;
        t1 = t + step_m;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::terrain::TerrainSpec;
    use rapier3d::math::Rotation;

    fn flat_world(size: f32, res: f32) -> TerrainRayCaster {
        let t = Terrain::generate(&TerrainSpec::flat([size, size], res), 0).unwrap();
        TerrainRayCaster::new(std::sync::Arc::new(t))
    }

    #[test]
    fn flat_plane_ranges_match_h_over_sin_elevation() {
        let c = flat_world(220.0, 0.5);
        let cfg = LidarConfig {
            range_noise_std_m: 0.0,
            dropout_probability: 0.0,
            columns: 512,
            ..LidarConfig::default()
        };
        let lidar = Lidar::new(cfg, 1).unwrap();
        let h = 1.9f32;
        let pose = Pose::from_parts(Vector::new(3.0, -2.0, h), Rotation::from_rotation_z(0.4));
        let sweep = lidar.sweep(&c, pose, 0);
        let mut checked = 0;
        for ch in 0..cfg.channels {
            let e = cfg.elevation_rad(ch);
            let expected = if e < 0.0 {
                h / (-e).sin()
            } else {
                f32::INFINITY
            };
            for col in 0..cfg.columns {
                let r = sweep.range_image_m[ch * cfg.columns + col];
                if expected < cfg.max_range_m * 0.999 {
                    assert!(
                        (r - expected).abs() < 1e-3 * expected.max(1.0),
                        "channel {ch} column {col}: {r} vs {expected}"
                    );
                    checked += 1;
                } else if expected > cfg.max_range_m * 1.001 {
                    assert_eq!(r, 0.0, "channel {ch} should return nothing");
                }
            }
        }
        assert!(checked > 60 * 512);
        // Points lie on the plane z = -h in the (level) sensor frame.
        for p in &sweep.points_in_sensor {
            assert!((p[2] + h).abs() < 2e-3, "{p:?}");
            assert!((0.0..=1.0).contains(&p[3]));
        }
        assert_eq!(
            sweep.points_in_sensor.len(),
            sweep.range_image_m.iter().filter(|&&r| r > 0.0).count()
        );
    }

    #[test]
    fn noise_and_dropouts_are_seeded_and_as_configured() {
        let c = flat_world(100.0, 0.5);
        let cfg = LidarConfig {
            range_noise_std_m: 0.05,
            dropout_probability: 0.1,
            columns: 512,
            ..LidarConfig::default()
        };
        let lidar = Lidar::new(cfg, 7).unwrap();
        let pose = Pose::from_translation(Vector::new(0.0, 0.0, 2.0));
        let a = lidar.sweep(&c, pose, 3);
        let b = lidar.sweep(&c, pose, 3);
        let other = lidar.sweep(&c, pose, 4);
        assert_eq!(a, b);
        assert_ne!(a.range_image_m, other.range_image_m);
        // Compare against the noise-free sweep on the rays that returned.
        let clean = Lidar::new(
            LidarConfig {
                range_noise_std_m: 0.0,
                dropout_probability: 0.0,
                ..cfg
            },
            7,
        )
        .unwrap()
        .sweep(&c, pose, 3);
        let (mut hits, mut drops, mut sq) = (0usize, 0usize, 0.0f64);
        for (m, r) in a.range_image_m.iter().zip(&clean.range_image_m) {
            if *r > 1.0 {
                if *m == 0.0 {
                    drops += 1;
                } else {
                    hits += 1;
                    sq += ((m - r) as f64).powi(2);
                }
            }
        }
        let drop_rate = drops as f32 / (hits + drops) as f32;
        assert!((drop_rate - 0.1).abs() < 0.01, "drop rate {drop_rate}");
        let std = (sq / hits as f64).sqrt() as f32;
        assert!((std - 0.05).abs() < 0.004, "noise std {std}");
    }

    #[test]
    fn ray_marcher_agrees_with_parry_on_a_bumpy_terrain() {
        let spec = TerrainSpec {
            undulation_amplitude_m: 0.3,
            undulation_wavelength_m: 8.0,
            ..TerrainSpec::flat([80.0, 80.0], 0.1)
        };
        let t = Terrain::generate(&spec, 5).unwrap();
        let s = TerrainShape::from_terrain(&t);
        let max_h = t.heights_m().iter().cloned().fold(f32::MIN, f32::max);
        let cfg = LidarConfig::default();
        let origin = [0.0f32, 0.0, 2.0];
        let mut compared = 0;
        for (ch, col) in [(70, 0), (90, 100), (127, 300), (100, 777), (80, 512)] {
            let (sa, ca) = cfg.azimuth_rad(col).sin_cos();
            let (se, ce) = cfg.elevation_rad(ch).sin_cos();
            let d = [ce * ca, ce * sa, se];
            let marched = march_ray(&t, max_h, origin, d, 30.0, 0.05);
            let cast = s.cast_ray(Vector::from_array(origin), Vector::from_array(d), 30.0);
            if let (Some(m), Some((c, _))) = (marched, cast) {
                // Bilinear patches vs parry's two triangles per cell.
                assert!(
                    (m - c).abs() < 0.05 + 0.01 * c,
                    "ch {ch} col {col}: {m} vs {c}"
                );
                compared += 1;
            }
        }
        assert!(compared >= 4);
    }

    #[test]
    fn sweeps_are_identical_for_any_thread_count() {
        let spec = TerrainSpec {
            undulation_amplitude_m: 0.3,
            ..TerrainSpec::flat([60.0, 60.0], 0.1)
        };
        let t = Terrain::generate(&spec, 2).unwrap();
        let s = TerrainShape::from_terrain(&t);
        let c = TerrainRayCaster::new(std::sync::Arc::new(t.clone()));
        let lidar = Lidar::new(LidarConfig::default(), 9).unwrap();
        // The fast caster and parry see the same surface.
        let pose0 = Pose::from_translation(Vector::new(1.0, 2.0, 2.0));
        let (fast, reference) = (
            lidar.sweep(&c, pose0, 5),
            lidar.sweep_parry(&t, &s, pose0, 5),
        );
        let close = fast
            .range_image_m
            .iter()
            .zip(&reference.range_image_m)
            .filter(|(a, b)| (*a - *b).abs() < 0.1)
            .count();
        assert!(
            close as f32 > 0.99 * fast.range_image_m.len() as f32,
            "{close}"
        );
        let pose = Pose::from_translation(Vector::new(1.0, 2.0, 2.0));
        let in_pool = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| lidar.sweep(&c, pose, 5))
        };
        assert_eq!(in_pool(1), in_pool(3));
    }

    /// The column-coherent sweep against independent per-ray casts and parry from a
    /// rolled and pitched sensor over bumps: ranges within 1e-3 m of the per-ray
    /// caster (bar grazing rays, see `raycast::fan_tests`), within 0.1 m of parry's
    /// where parry returns.
    #[test]
    fn tilted_sweep_matches_per_ray_and_parry() {
        let spec = TerrainSpec {
            undulation_amplitude_m: 0.5,
            undulation_wavelength_m: 7.0,
            ..TerrainSpec::flat([60.0, 60.0], 0.1)
        };
        let t = Terrain::generate(&spec, 4).unwrap();
        let s = TerrainShape::from_terrain(&t);
        let c = TerrainRayCaster::new(std::sync::Arc::new(t.clone()));
        let lidar = Lidar::new(LidarConfig::default(), 3).unwrap();
        let rot = Rotation::from_rotation_z(0.7)
            * Rotation::from_rotation_y(0.08)
            * Rotation::from_rotation_x(-0.06);
        let pose = Pose::from_parts(Vector::new(2.0, -3.0, t.height_at(2.0, -3.0) + 1.9), rot);
        let fan = lidar.sweep(&c, pose, 1);
        let per_ray = lidar.sweep_per_ray(&c, pose, 1);
        let parry = lidar.sweep_parry(&t, &s, pose, 1);
        let n = fan.range_image_m.len();
        let count = |other: &LidarSweep, tol: f32| {
            fan.range_image_m
                .iter()
                .zip(&other.range_image_m)
                .filter(|(a, b)| (*a - *b).abs() > tol)
                .count()
        };
        assert!(
            count(&per_ray, 1e-3) * 1000 < n,
            "{}",
            count(&per_ray, 1e-3)
        );
        // Parry's heightfield cast misses many of these tilted rays outright (a third
        // here; every hit of ours lies on the surface, see `raycast::fan_tests`), so
        // compare only where parry returns: it must see nothing that we miss, and
        // agree on the range where both return.
        let (mut both, mut parry_only, mut differ) = (0, 0, 0);
        for (a, b) in fan.range_image_m.iter().zip(&parry.range_image_m) {
            match (*a > 0.0, *b > 0.0) {
                (true, true) => {
                    both += 1;
                    differ += usize::from((a - b).abs() > 0.1);
                }
                (false, true) => parry_only += 1,
                _ => {}
            }
        }
        assert!(parry_only * 1000 < n, "{parry_only} parry-only returns");
        assert!(
            both > n / 10 && differ * 100 < both,
            "{differ} of {both} differ"
        );
        assert!(fan.points_in_sensor.len() > n / 3);
    }

    #[test]
    fn invalid_configs_are_rejected() {
        let bad = LidarConfig {
            columns: 1000,
            ..LidarConfig::default()
        };
        assert!(Lidar::new(bad, 0).is_err());
        let bad = LidarConfig {
            min_range_m: 200.0,
            ..LidarConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::Core(CoreError::Config { .. }))
        ));
        let bad = LidarConfig {
            dropout_probability: 1.5,
            ..LidarConfig::default()
        };
        assert!(bad.validate().is_err());
    }
}
