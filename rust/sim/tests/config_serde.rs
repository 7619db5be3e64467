//! The serde form of the simulator's configs: missing fields keep the defaults,
//! unknown fields and wrong types are errors naming the field, and any map of
//! numbers deserializes or errs (never panics), then validates or errs.

use proptest::prelude::*;
use safenav_sim::imu::ImuConfig;
use safenav_sim::lidar::LidarConfig;
use safenav_sim::scenario::{self, CourseSpec, ScenarioSpec};
use safenav_sim::sim::SimulatorConfig;
use safenav_sim::terrain::{
    BankSpec, ClassProperties, CorridorSpec, RoughPatchSpec, Terrain, TerrainSpec,
};
use safenav_sim::vehicle::VehicleParams;
use safenav_sim::world::{EpisodeLimits, SimConfig, StartPose};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{json, Value};

fn from_json<T: DeserializeOwned>(value: Value) -> Result<T, serde_json::Error> {
    serde_json::from_value(value)
}

/// The field names of `T`, read from its serialized default.
fn names<T: Serialize>(value: &T) -> Vec<String> {
    match serde_json::to_value(value).unwrap() {
        Value::Object(map) => map.keys().cloned().collect(),
        other => panic!("not a struct: {other}"),
    }
}

#[test]
fn missing_fields_keep_the_defaults_and_defaults_round_trip() {
    assert_eq!(
        from_json::<SimulatorConfig>(json!({})).unwrap(),
        SimulatorConfig::default()
    );
    assert_eq!(
        from_json::<ClassProperties>(json!({})).unwrap(),
        ClassProperties::ideal()
    );
    let rough: RoughPatchSpec = from_json(json!({"count": 3})).unwrap();
    assert_eq!(
        rough,
        RoughPatchSpec {
            count: 3,
            ..RoughPatchSpec::default()
        }
    );
    assert_eq!(
        from_json::<BankSpec>(json!({})).unwrap(),
        BankSpec::default()
    );
    let corridor: CorridorSpec = from_json(json!({"centreline_xy_m": [[0, 0], [1, 0]]})).unwrap();
    assert_eq!(corridor.centreline_xy_m, vec![[0.0, 0.0], [1.0, 0.0]]);
    assert_eq!(corridor.half_width_m, CorridorSpec::default().half_width_m);
    assert_eq!(
        from_json::<StartPose>(json!({"yaw_rad": 1.5})).unwrap(),
        StartPose {
            yaw_rad: 1.5,
            ..StartPose::default()
        }
    );
    let config = SimulatorConfig::default();
    let back: SimulatorConfig = from_json(serde_json::to_value(&config).unwrap()).unwrap();
    assert_eq!(back, config);
    let p: VehicleParams = from_json(json!({"mass_kg": 1500, "inertia_kgm2": [1, 2, 3]})).unwrap();
    assert_eq!(p.mass_kg, 1500.0);
    assert_eq!(p.inertia_kgm2, [1.0, 2.0, 3.0]);
    assert_eq!(p.wheelbase_m, VehicleParams::default().wheelbase_m);
    let c: SimulatorConfig =
        from_json(json!({"lidar": null, "world": {"limits": {"max_tilt_rad": 0.5}}})).unwrap();
    assert_eq!(c.lidar, None);
    assert_eq!(c.world.limits.max_tilt_rad, 0.5);
    assert_eq!(c.world.limits.stuck_time_secs, 5.0);
}

#[test]
fn unknown_fields_wrong_types_and_arities_are_errors_naming_the_field() {
    let err = from_json::<VehicleParams>(json!({"mass": 1.0})).unwrap_err();
    assert!(err.to_string().contains("`mass`"), "{err}");
    assert!(err.to_string().contains("mass_kg"), "{err}");
    let err = from_json::<SimulatorConfig>(json!({"gravity": 1.0})).unwrap_err();
    assert!(err.to_string().contains("gravity"), "{err}");
    assert!(from_json::<VehicleParams>(json!({"mass_kg": "heavy"})).is_err());
    assert!(from_json::<VehicleParams>(json!({"inertia_kgm2": [1.0, 2.0]})).is_err());
    assert!(from_json::<LidarConfig>(json!({"columns": 512.5})).is_err());
    assert!(from_json::<LidarConfig>(json!({"columns": -1})).is_err());
    let l: LidarConfig = from_json(json!({"columns": 512})).unwrap();
    assert_eq!(l.columns, 512);
}

/// Numbers a dict or a scenario file may carry, adversarial ones included (JSON has
/// no NaN or infinities; the binding's path, pythonize, carries them and `validate`
/// refuses them, tested from Python).
fn number() -> impl Strategy<Value = Value> {
    prop_oneof![
        4 => (-10.0f64..1.0e3).prop_map(Value::from),
        1 => (0u32..200).prop_map(Value::from),
        1 => prop_oneof![
            Just(json!(0.0)), Just(json!(-0.0)), Just(json!(-1.0)), Just(json!(0.5)),
            Just(json!(1.0e6)), Just(json!(1.0e7)), Just(json!(f32::MAX)), Just(json!(1.0e39)),
            Just(json!(f32::MIN_POSITIVE)), Just(json!(1.0e-45)), Just(json!([1.0, 2.0, 3.0])),
            Just(json!("x")), Just(json!(null)),
        ],
    ]
}

/// Deserializes `{name: value}` and validates it: `Ok` only for a known name, and
/// neither step panics.
fn check<T: DeserializeOwned + Serialize + Default>(
    name: &str,
    value: Value,
    validate: impl Fn(&T) -> safenav_sim::Result<()>,
) -> Result<(), TestCaseError> {
    let known = names(&T::default()).contains(&name.to_owned());
    match from_json::<T>(json!({ name: value })) {
        Ok(target) => {
            prop_assert!(known, "{name} accepted");
            let _ = validate(&target);
        }
        Err(err) => {
            if !known {
                prop_assert!(err.to_string().contains("unknown field"), "{}", err);
            }
        }
    }
    Ok(())
}

fn any_name<T: Serialize + Default>() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => proptest::sample::select(names(&T::default())),
        1 => "[a-z_]{0,12}",
    ]
}

/// `ClassProperties` defaults to `ideal()`, which `Default` does not name.
#[derive(Serialize, serde::Deserialize)]
#[serde(transparent)]
struct Class(ClassProperties);

impl Default for Class {
    fn default() -> Self {
        Class(ClassProperties::ideal())
    }
}

proptest! {
    // proptest's default: 256 cases, or `PROPTEST_CASES` for the long run.
    #![proptest_config(ProptestConfig::default())]

    #[test]
    fn deserializing_any_field_never_panics(
        which in 0usize..8,
        vehicle in any_name::<VehicleParams>(),
        imu in any_name::<ImuConfig>(),
        lidar in any_name::<LidarConfig>(),
        limits in any_name::<EpisodeLimits>(),
        sim in any_name::<SimConfig>(),
        class in any_name::<Class>(),
        terrain in any_name::<TerrainSpec>(),
        course in any_name::<CourseSpec>(),
        value in number(),
    ) {
        match which {
            0 => check(&vehicle, value, VehicleParams::validate)?,
            1 => check(&imu, value, ImuConfig::validate)?,
            2 => check(&lidar, value, LidarConfig::validate)?,
            3 => check(&limits, value, EpisodeLimits::validate)?,
            4 => check(&sim, value, SimConfig::validate)?,
            5 => check(&terrain, value, TerrainSpec::validate)?,
            6 => check(&course, value, CourseSpec::validate)?,
            _ => check(&class, value, |c: &Class| c.0.validate())?,
        }
    }
}

// ---- scenario files -----------------------------------------------------------------

#[test]
fn every_builtin_round_trips_through_its_toml_and_dict_forms() {
    for name in scenario::NAMES {
        let s = scenario::builtin(name).unwrap();
        let spec = s.spec().unwrap();
        spec.validate().unwrap();
        let text = toml::to_string(&spec).unwrap();
        let back = ScenarioSpec::from_toml(&text, "builtin.toml").unwrap();
        assert_eq!(back, spec, "{name}");
        // The file form rebuilds the scenario: banks back in the terrain's corridor.
        assert_eq!(back.terrain_spec(), s.terrain, "{name}");
        assert_eq!(back.course.course(), s.course, "{name}");
        assert_eq!(back.terrain_seed, s.terrain_seed, "{name}");
        let json: ScenarioSpec = from_json(serde_json::to_value(&spec).unwrap()).unwrap();
        assert_eq!(json, spec, "{name}");
    }
}

const BASE: &str = "name = \"x\"\n[course]\ncentreline_xy_m = [[0, 0], [10, 0]]\n[terrain]\n";

fn load(extra: &str) -> String {
    ScenarioSpec::from_toml(&format!("{BASE}{extra}"), "s.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn malformed_files_name_the_file_the_key_path_and_the_line() {
    let bumps = "[[terrain.bumps]]\nshape = \"rock\"\ncenter_xy_m = [1, 2]\nheight_m = 0.2\n\
                 radius_m = 1\n[[terrain.bumps]]\nshape = \"rock\"\ncenter_xy_m = [3, 2]\n\
                 height_m = \"x\"\nradius_m = 1\n";
    for (extra, expected) in [
        (
            bumps,
            "s.toml: terrain.bumps[1].height_m: invalid type: string \"x\", expected f32 (line 13)",
        ),
        (
            "bumps = 5",
            "s.toml: terrain.bumps: invalid type: integer `5`, expected a sequence (line 5)",
        ),
        (
            "bumps = [5]",
            "s.toml: terrain.bumps[0]: invalid type: integer `5`, expected a bump table \
             (shape, center_xy_m, yaw_rad and the shape's parameters) (line 5)",
        ),
        (
            "classes = 5",
            "s.toml: terrain.classes: invalid type: integer `5`, expected a sequence (line 5)",
        ),
        (
            "bank = \"x\"",
            "s.toml: terrain.bank: invalid type: string \"x\", expected struct BankSpec (line 5)",
        ),
        (
            "[terrain.rough_patches]\ncount = 1000000",
            "s.toml: terrain.rough_patches.count: 1000000 patches on 251001 nodes is too many \
             (at most 10000, and count x nodes at most 1073741824): generation time grows \
             with their product",
        ),
        ("x = ", "s.toml: not valid TOML: string values must be quoted, expected literal string (line 5)"),
    ] {
        assert_eq!(load(extra), expected);
    }
    let empty = ScenarioSpec::from_toml("name = \"x\"\n[course]\ncentreline_xy_m = []\n", "s.toml");
    assert_eq!(
        empty.unwrap_err().to_string(),
        "s.toml: course.centreline_xy_m: needs at least 2 points, got 0"
    );
    let missing = ScenarioSpec::from_toml("name = \"x\"\n", "s.toml").unwrap_err();
    assert_eq!(
        missing.to_string(),
        "s.toml: missing field `course` (line 1)"
    );
}

#[test]
fn a_file_keeps_every_default_it_leaves_out_and_centres_its_map() {
    let spec = ScenarioSpec::from_toml(BASE, "s.toml").unwrap();
    let course = CourseSpec {
        centreline_xy_m: vec![[0.0, 0.0], [10.0, 0.0]],
        ..CourseSpec::default()
    };
    assert_eq!(spec, ScenarioSpec::new("x", course));
    assert_eq!(spec.course.course().goal_xy_m, [10.0, 0.0]);
    let terrain = Terrain::generate(&spec.terrain_spec(), 0).unwrap();
    assert_eq!(terrain.origin_xy_m(), [-50.0, -50.0]);
    assert_eq!(terrain.grid_shape_xy(), (501, 501));
}
