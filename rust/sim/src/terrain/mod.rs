//! Seeded heightfield terrain: gentle undulation, shaped bumps, rough patches, slopes
//! and steep banks, plus a map of terrain classes whose hidden properties (grip,
//! micro-roughness, compliance) the vehicle feels but 0.2 m geometry does not show.
//!
//! Frames: world z-up (ENU), SI units. The grid is row-major `(ny, nx)`: node
//! `(iy, ix)` sits at `origin_xy_m + (ix, iy) * resolution_m`.
//!
//! Layout: [`TerrainSpec`] and its parts in `spec`, the bump shapes in `shapes`,
//! [`Terrain::generate`] and [`Terrain::from_grid`] in `generate`, and the queries of
//! a terrain (heights, normals, classes) in `query`.

mod bump;
mod generate;
mod query;
mod shapes;
mod spec;

pub use bump::Bump;
pub use shapes::{BumpShape, STEP_BEVEL_M};
pub(crate) use spec::validate_polyline;
pub use spec::{
    distance_to_polyline_m, BankSpec, ClassProperties, CorridorSpec, EnvironmentFamily,
    RoughPatchSpec, TerrainSpec, MAX_FEATURES, MAX_FEATURE_NODE_PAIRS, MAX_NODES,
};

/// Streams used by the generator, fixed so that adding one feature does not reshuffle
/// the others.
mod streams {
    pub const UNDULATION: u64 = 1;
    pub const ROUGH: u64 = 2;
    pub const CLASSES: u64 = 3;
    pub const REGIONS: u64 = 4;
    pub const MICRO: u64 = 5;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::error::Error;

    #[test]
    fn invalid_specs_are_rejected() {
        let mut s = TerrainSpec::flat([10.0, 10.0], 0.0);
        assert!(matches!(
            s.validate(),
            Err(Error::Core(CoreError::Value { .. }))
        ));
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
        assert!(matches!(
            huge.validate(),
            Err(Error::Core(CoreError::Config { .. }))
        ));
        let bad = Terrain::from_grid(
            vec![0.0; 3],
            vec![0; 4],
            vec![ClassProperties::ideal()],
            (2, 2),
            1.0,
            [0.0; 2],
            0,
        );
        assert!(matches!(bad, Err(Error::Core(CoreError::Shape { .. }))));
    }
}

/// Property tests: bump shapes from named parameters (the scenario-file form) and
/// whole terrain specs, on random and adversarial values: `Ok` with finite results
/// or a typed error, never a panic.
#[cfg(test)]
mod props {
    use super::shapes::MAX_STEPS;
    use super::*;
    use crate::error::CoreError;
    use crate::error::Error;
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
                Err(Error::Core(CoreError::Config { message, .. })) => {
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
        // proptest's default: 256 cases, or `PROPTEST_CASES` for the long run.
        #![proptest_config(ProptestConfig::default())]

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
