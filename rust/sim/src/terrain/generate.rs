//! Building a terrain: the height grid (slope, undulation, bumps, rough patches,
//! banks) and the class map generated from a spec and a seed, or taken from
//! explicit arrays.

use rayon::prelude::*;

use super::{
    distance_to_polyline_m, streams, Bump, ClassProperties, Terrain, TerrainSpec, MAX_NODES,
};
use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::rng::{self, Stream};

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
    use crate::error::CoreError;
    use crate::terrain::{BankSpec, EnvironmentFamily, RoughPatchSpec};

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
            matches!(err, Error::Core(CoreError::Config { ref name, .. }) if name == "terrain"),
            "{err:?}"
        );
        spec.slope_xy = [0.05, -0.1];
        assert!(Terrain::generate(&spec, 0).is_ok());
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
}
