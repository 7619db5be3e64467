//! The built-in scenarios, defined here once for Rust (tests, benches) and Python
//! (`safenav.sim.get_scenario` converts them through the binding): a terrain spec, a
//! course (one lap of its centreline, corridor, goal), a start pose and episode
//! settings; and the scenario file ([`ScenarioSpec`], read from TOML by
//! [`ScenarioSpec::from_toml`] and from Python's dicts by the binding), whose layout,
//! defaults and checks are defined here once.
//!
//! - `flat`: a 200 m x 40 m flat plane with ideal grip (tests).
//! - `open_ground`: 200 m x 200 m of undulating unpaved ground, a fresh terrain per
//!   episode seed (dynamics data collection).
//! - `q2`: the paper's Q2 course in spirit: an S-shaped off-road track between steep
//!   banks with a large bump every 18 m and random rough patches, start to goal.
//! - `q3`: the paper's Q3 course in spirit: a stadium loop driven over three laps
//!   with several bump types met on every lap, four of them (log, kerb, ruts,
//!   ledges) shapes no training course has.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::terrain::{
    BankSpec, Bump, BumpShape, CorridorSpec, EnvironmentFamily, RoughPatchSpec, TerrainSpec,
};
use crate::vehicle::VehicleParams;
use crate::world::{Course, StartPose};

#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: &'static str,
    pub description: &'static str,
    /// The terrain, the course's banks ([`TerrainSpec::corridor`]) included.
    pub terrain: TerrainSpec,
    /// One lap of a loop (first point == last) or a start-to-goal course.
    pub course: Course,
    pub start: StartPose,
    /// The terrain's seed, or `None` for a fresh terrain every episode seed.
    pub terrain_seed: Option<u64>,
    pub max_episode_secs: f32,
    /// Laps of a loop course; the goal counts after `course.goal_min_travel_m`.
    pub laps: u32,
}

impl Scenario {
    /// `(bank_width_m, bank_height_m)` of the banks along the course, when the
    /// terrain's corridor follows the course's centreline and half width.
    pub fn course_banks(&self) -> Option<(f32, f32)> {
        self.terrain.corridor.as_ref().and_then(|c| {
            (c.centreline_xy_m == self.course.centreline_xy_m
                && c.half_width_m == self.course.half_width_m)
                .then_some((c.bank_width_m, c.bank_height_m))
        })
    }
}

/// Names of the built-in scenarios, as [`builtin`] takes them.
pub const NAMES: [&str; 4] = ["flat", "open_ground", "q2", "q3"];

/// A built-in scenario by name; an unknown name is `Error::Config` listing them.
pub fn builtin(name: &str) -> Result<Scenario> {
    match name {
        "flat" => Ok(flat()),
        "open_ground" => Ok(open_ground()),
        "q2" => Ok(q2()),
        "q3" => Ok(q3()),
        other => Err(Error::config(
            "scenario",
            format!(
                "unknown scenario {other:?}; built-in scenarios: {}",
                NAMES.join(", ")
            ),
        )),
    }
}

fn points(xy: impl IntoIterator<Item = (f64, f64)>) -> Vec<[f32; 2]> {
    xy.into_iter().map(|(x, y)| [x as f32, y as f32]).collect()
}

/// Banks of `width_m` x `height_m` along `course`'s corridor edges.
fn corridor(course: &Course, bank_width_m: f32, bank_height_m: f32) -> Option<CorridorSpec> {
    Some(CorridorSpec {
        centreline_xy_m: course.centreline_xy_m.clone(),
        half_width_m: course.half_width_m,
        bank_width_m,
        bank_height_m,
    })
}

/// A 200 m x 40 m flat plane of one ideal class; the course runs along +x.
pub fn flat() -> Scenario {
    Scenario {
        name: "flat",
        description: "flat plane with ideal grip (tests)",
        terrain: TerrainSpec {
            origin_xy_m: Some([-10.0, -20.0]),
            ..TerrainSpec::flat([200.0, 40.0], 0.2)
        },
        course: Course {
            centreline_xy_m: vec![[-5.0, 0.0], [185.0, 0.0]],
            half_width_m: 15.0,
            goal_xy_m: [180.0, 0.0],
            goal_radius_m: 3.0,
            goal_min_travel_m: 0.0,
        },
        start: StartPose {
            xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        },
        terrain_seed: Some(0),
        max_episode_secs: 60.0,
        laps: 1,
    }
}

/// 200 m x 200 m of gently undulating unpaved ground with rough patches, banks at the
/// map edges and a fresh terrain every episode seed: room to drive random commands.
pub fn open_ground() -> Scenario {
    Scenario {
        name: "open_ground",
        description: "open undulating ground for dynamics data collection",
        terrain: TerrainSpec {
            size_xy_m: [200.0, 200.0],
            resolution_m: 0.2,
            origin_xy_m: Some([-100.0, -100.0]),
            undulation_amplitude_m: 0.2,
            undulation_wavelength_m: 30.0,
            slope_xy: [0.0, 0.0],
            bumps: Vec::new(),
            rough_patches: Some(RoughPatchSpec {
                count: 60,
                amplitude_range_m: [0.02, 0.06],
                wavelength_range_m: [0.5, 2.5],
                radius_range_m: [3.0, 8.0],
            }),
            bank: Some(BankSpec {
                width_m: 4.0,
                height_m: 4.0,
            }),
            corridor: None,
            family: EnvironmentFamily::Unpaved,
            num_classes: 5,
            class_override: None,
            class_region_size_m: 15.0,
        },
        course: Course {
            centreline_xy_m: vec![[-90.0, 0.0], [90.0, 0.0]],
            half_width_m: 90.0,
            // Unreachable: the episode ends on the map's banks or the time limit.
            goal_xy_m: [1.0e4, 0.0],
            goal_radius_m: 1.0,
            goal_min_travel_m: 0.0,
        },
        start: StartPose {
            xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        },
        terrain_seed: None,
        max_episode_secs: 120.0,
        laps: 1,
    }
}

/// Q2's six bump shapes, met in turn.
fn q2_shapes() -> [BumpShape; 6] {
    [
        BumpShape::SpeedBump {
            height_m: 0.15,
            length_m: 0.9,
            width_m: 7.0,
        },
        BumpShape::GaussianMound {
            height_m: 0.45,
            sigma_m: 1.3,
        },
        BumpShape::Ramp {
            height_m: 0.3,
            ramp_length_m: 2.0,
            plateau_length_m: 1.5,
            width_m: 6.0,
        },
        BumpShape::Pothole {
            depth_m: 0.18,
            radius_m: 0.9,
        },
        BumpShape::Rock {
            height_m: 0.22,
            radius_m: 0.45,
        },
        BumpShape::Washboard {
            amplitude_m: 0.06,
            wavelength_m: 0.7,
            length_m: 8.0,
            width_m: 7.0,
        },
    ]
}

/// The paper's Q2 course, in spirit: a 220 m S-shaped off-road track 14 m wide between
/// steep banks (centreline `y = 6 sin(2 pi x / 120)`), a large bump every 18 m (six
/// shapes in turn, 1.2 m off-centre on alternating sides so a controller can steer
/// around some) and 40 random rough patches, rough-family terrain classes; start at
/// x = 5 m, goal at x = 210 m.
pub fn q2() -> Scenario {
    let centre_y = |x: f64| 6.0 * (2.0 * PI * x / 120.0).sin();
    let line: Vec<(f64, f64)> = (0..56)
        .map(|k| 4.0 * k as f64)
        .map(|x| (x, centre_y(x)))
        .collect();
    let shapes = q2_shapes();
    let bumps = (0..10)
        .map(|k| {
            let x = 20.0 + 18.0 * k as f64;
            let slope = 6.0 * 2.0 * PI / 120.0 * (2.0 * PI * x / 120.0).cos();
            let yaw = slope.atan();
            let offset = if k % 2 == 0 { 1.2 } else { -1.2 };
            Bump {
                shape: shapes[k % shapes.len()],
                center_xy_m: [
                    (x - offset * yaw.sin()) as f32,
                    (centre_y(x) + offset * yaw.cos()) as f32,
                ],
                yaw_rad: yaw as f32,
            }
        })
        .collect();
    let course = Course {
        centreline_xy_m: points(line.iter().copied()),
        half_width_m: 7.0,
        goal_xy_m: [210.0, centre_y(210.0) as f32],
        goal_radius_m: 3.0,
        goal_min_travel_m: 0.0,
    };
    let (_, y1) = line[1];
    let (x2, y2) = line[2];
    Scenario {
        name: "q2",
        description: "Q2: off-road track with large bumps and random rough patterns",
        terrain: TerrainSpec {
            size_xy_m: [240.0, 50.0],
            resolution_m: 0.1,
            origin_xy_m: Some([-15.0, -25.0]),
            undulation_amplitude_m: 0.15,
            undulation_wavelength_m: 25.0,
            slope_xy: [0.0, 0.0],
            bumps,
            rough_patches: Some(RoughPatchSpec {
                count: 40,
                amplitude_range_m: [0.02, 0.07],
                wavelength_range_m: [0.4, 2.0],
                radius_range_m: [2.0, 6.0],
            }),
            bank: None,
            corridor: corridor(&course, 2.0, 2.5),
            family: EnvironmentFamily::Rough,
            num_classes: 4,
            class_override: None,
            class_region_size_m: 12.0,
        },
        course,
        start: StartPose {
            // On the centreline at x = 5 m, heading along its second segment.
            xy_m: [5.0, (y1 * 5.0 / 4.0) as f32],
            yaw_rad: (y2 - y1).atan2(x2 - 4.0) as f32,
            speed_mps: 0.0,
        },
        terrain_seed: Some(2),
        max_episode_secs: 90.0,
        laps: 1,
    }
}

/// A closed counter-clockwise stadium loop (two straights of `straight_m` along x at
/// `y = -/+ radius_m`, semicircular bends centred at `x = +/- straight_m / 2`),
/// starting mid bottom straight, points about `spacing_m` apart; last == first.
pub fn stadium(straight_m: f64, radius_m: f64, spacing_m: f64) -> Vec<[f32; 2]> {
    let half = straight_m / 2.0;
    let n_straight = ((straight_m / spacing_m).round() as usize).max(2);
    let n_arc = ((PI * radius_m / spacing_m).round() as usize).max(4);
    let lerp = |a: f64, b: f64, n: usize, k: usize| a + (b - a) * k as f64 / n as f64;
    let arc = |k: usize| PI * k as f64 / n_arc as f64;
    let mut xy: Vec<(f64, f64)> = Vec::new();
    let n_half = n_straight / 2;
    xy.extend((0..n_half).map(|k| (lerp(0.0, half, n_half, k), -radius_m)));
    xy.extend((0..n_arc).map(|k| (half + radius_m * arc(k).sin(), -radius_m * arc(k).cos())));
    xy.extend((0..n_straight).map(|k| (lerp(half, -half, n_straight, k), radius_m)));
    xy.extend((0..n_arc).map(|k| (-half - radius_m * arc(k).sin(), radius_m * arc(k).cos())));
    xy.extend((0..n_half).map(|k| (lerp(-half, 0.0, n_half, k), -radius_m)));
    xy.push(xy[0]);
    points(xy)
}

fn polyline_length_m(points: &[[f32; 2]]) -> f64 {
    points
        .windows(2)
        .map(|w| f64::from(w[1][0] - w[0][0]).hypot(f64::from(w[1][1] - w[0][1])))
        .sum()
}

/// The paper's Q3 course, in spirit ("an off-road race track designed for online
/// adaptation", bumps met again after they were learnt): a stadium loop of two 60 m
/// straights and 20 m radius bends, 10 m wide between banks, driven counter-clockwise
/// over three laps; profiled-road classes. The goal is the start line after three laps.
///
/// Every lap meets, in order: on the first straight (heading +x from the start at
/// x = 0) a speed-bump pair (x = 8, 12 m) and a log across the track (x = 22 m, 0.12 m
/// radius); a rock garden at the first bend's apex; on the second straight (heading
/// -x) a kerb (x = 22 m, 0.1 m up, 1.2 m plateau), a washboard (x = 1..11 m), a stair
/// of three 5 cm ledges (x = -8 m) and a ramp (x = -22 m); potholes at the second
/// bend's apex; and back on the first straight, before the start line, a pair of
/// ruts along the track (x = -21..-11 m, 1.6 m apart like the car's wheels, 8 cm deep). The log, ruts, kerb and ledges are shapes no
/// training course has (`safenav.sim.courses.UNSEEN_SHAPES`): Q3 is the one course
/// where they are met, three times each.
///
/// Sized for the 2.7 m wheelbase car at 30 km/h: a 20 m bend needs 8 degrees of
/// steering (of 34) and 3.5 m/s^2 of lateral acceleration; no step is higher than
/// 0.15 m, within the 0.25 m suspension travel.
pub fn q3() -> Scenario {
    const STRAIGHT_M: f64 = 60.0;
    const RADIUS_M: f64 = 20.0;
    const LAPS: u32 = 3;
    let half = STRAIGHT_M / 2.0;
    let lap = stadium(STRAIGHT_M, RADIUS_M, 2.0);
    let bump = |shape: BumpShape, x: f64, y: f64, yaw: f64| Bump {
        shape,
        center_xy_m: [x as f32, y as f32],
        yaw_rad: yaw as f32,
    };
    let speed_bump = BumpShape::SpeedBump {
        height_m: 0.12,
        length_m: 0.6,
        width_m: 8.0,
    };
    let mut bumps = vec![
        bump(speed_bump, 8.0, -RADIUS_M, 0.0),
        bump(speed_bump, 12.0, -RADIUS_M, 0.0),
        bump(
            BumpShape::Log {
                radius_m: 0.12,
                length_m: 8.0,
            },
            22.0,
            -RADIUS_M,
            0.0,
        ),
        bump(
            BumpShape::Kerb {
                height_m: 0.1,
                plateau_length_m: 1.2,
                width_m: 8.0,
            },
            22.0,
            RADIUS_M,
            PI,
        ),
        bump(
            BumpShape::Washboard {
                amplitude_m: 0.05,
                wavelength_m: 0.6,
                length_m: 10.0,
                width_m: 8.0,
            },
            6.0,
            RADIUS_M,
            PI,
        ),
        bump(
            BumpShape::Ledges {
                num_steps: 3,
                step_height_m: 0.05,
                step_length_m: 1.0,
                width_m: 8.0,
            },
            -8.0,
            RADIUS_M,
            PI,
        ),
        bump(
            BumpShape::Ramp {
                height_m: 0.25,
                ramp_length_m: 1.5,
                plateau_length_m: 1.0,
                width_m: 8.0,
            },
            -22.0,
            RADIUS_M,
            PI,
        ),
    ];
    // Ruts along the last stretch to the start line, the car's track apart, so a car
    // on the centreline drops into them with both sides.
    bumps.push(bump(
        BumpShape::Ruts {
            depth_m: 0.08,
            rut_width_m: 0.5,
            spacing_m: 1.6,
            length_m: 10.0,
        },
        -16.0,
        -RADIUS_M,
        0.0,
    ));
    // A rock garden across the first bend's apex (x = 50 m), rocks 4 m apart.
    for (k, dx) in [-2.0f64, 0.5, 2.5, -1.0].into_iter().enumerate() {
        bumps.push(bump(
            BumpShape::Rock {
                height_m: 0.18,
                radius_m: 0.4,
            },
            half + RADIUS_M + 0.3 * dx,
            4.0 * k as f64 - 6.0,
            0.0,
        ));
    }
    // Potholes at the second bend's apex (x = -50 m), 5 m apart.
    for (k, dx) in [-1.5f64, 1.5, 0.0].into_iter().enumerate() {
        bumps.push(bump(
            BumpShape::Pothole {
                depth_m: 0.12,
                radius_m: 0.8,
            },
            -half - RADIUS_M + dx,
            5.0 * k as f64 - 5.0,
            0.0,
        ));
    }
    let course = Course {
        goal_xy_m: lap[0],
        centreline_xy_m: lap.clone(),
        half_width_m: 5.0,
        // The whole start line: a car that passes it off-centre (around the speed
        // bumps beyond it) has finished too.
        goal_radius_m: 5.0,
        // Half a lap short of the laps' centreline length: only the last lap's finish is
        // within it, and a car on the inside line (2 m inside on each of the six bends
        // is 38 m shorter over three laps) has finished too.
        goal_min_travel_m: ((f64::from(LAPS) - 0.5) * polyline_length_m(&lap)) as f32,
    };
    Scenario {
        name: "q3",
        description: "Q3: loop course with several bump types met repeatedly (3 laps), \
                      log, kerb, ruts and ledges unseen in training",
        terrain: TerrainSpec {
            size_xy_m: [140.0, 70.0],
            resolution_m: 0.1,
            origin_xy_m: Some([-70.0, -35.0]),
            undulation_amplitude_m: 0.05,
            undulation_wavelength_m: 30.0,
            slope_xy: [0.0, 0.0],
            bumps,
            rough_patches: None,
            bank: None,
            corridor: corridor(&course, 2.0, 2.0),
            family: EnvironmentFamily::ProfiledRoad,
            num_classes: 3,
            class_override: None,
            class_region_size_m: 15.0,
        },
        start: StartPose {
            xy_m: lap[0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        },
        course,
        terrain_seed: Some(3),
        // 830 m of centreline: three laps at the 5.5 m/s a closed-loop drive averages.
        max_episode_secs: 200.0,
        laps: LAPS,
    }
}

// ---- the scenario file ------------------------------------------------------------

/// The `[course]` table of a scenario file: a [`Course`] whose goal defaults to the
/// centreline's last point, and the banks along its corridor edges
/// (`bank_width_m`, none when omitted). Missing fields deserialize to
/// [`CourseSpec::default`]'s (no centreline: `validate` refuses it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CourseSpec {
    /// At least 2 points; first == last for a loop.
    pub centreline_xy_m: Vec<[f32; 2]>,
    /// Leaving the corridor ends the episode.
    pub half_width_m: f32,
    /// Default: the centreline's last point.
    pub goal_xy_m: Option<[f32; 2]>,
    pub goal_radius_m: f32,
    /// The goal counts only after driving this far.
    pub goal_min_travel_m: f32,
    /// Banks following the corridor's edges, this wide (none when `None`).
    pub bank_width_m: Option<f32>,
    pub bank_height_m: f32,
}

impl Default for CourseSpec {
    fn default() -> Self {
        Self {
            centreline_xy_m: Vec::new(),
            half_width_m: 10.0,
            goal_xy_m: None,
            goal_radius_m: 3.0,
            goal_min_travel_m: 0.0,
            bank_width_m: None,
            bank_height_m: 3.0,
        }
    }
}

impl CourseSpec {
    /// The goal: `goal_xy_m`, or the centreline's last point.
    pub fn goal_or_end(&self) -> [f32; 2] {
        self.goal_xy_m
            .or_else(|| self.centreline_xy_m.last().copied())
            .unwrap_or([0.0, 0.0])
    }

    /// The course the simulator drives.
    pub fn course(&self) -> Course {
        Course {
            centreline_xy_m: self.centreline_xy_m.clone(),
            half_width_m: self.half_width_m,
            goal_xy_m: self.goal_or_end(),
            goal_radius_m: self.goal_radius_m,
            goal_min_travel_m: self.goal_min_travel_m,
        }
    }

    /// The banks along the corridor's edges, as the terrain builds them.
    pub fn corridor(&self) -> Option<CorridorSpec> {
        self.bank_width_m.map(|bank_width_m| CorridorSpec {
            centreline_xy_m: self.centreline_xy_m.clone(),
            half_width_m: self.half_width_m,
            bank_width_m,
            bank_height_m: self.bank_height_m,
        })
    }

    /// The course's checks ([`Course::validate`]) and its banks'; errors name
    /// `course.<field>`.
    pub fn validate(&self) -> Result<()> {
        self.course().validate()?;
        if let Some(width) = self.bank_width_m {
            ensure_positive("course.bank_width_m", width)?;
            ensure_finite("course.bank_height_m", &[self.bank_height_m])?;
        }
        Ok(())
    }
}

fn default_terrain_seed() -> Option<u64> {
    Some(0)
}

fn default_max_episode_secs() -> f32 {
    60.0
}

fn default_laps() -> u32 {
    1
}

/// `terrain_seed` as files write it: an integer, negative (-1) for a fresh terrain per
/// episode seed; the dict form also takes None.
mod terrain_seed {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(seed: &Option<u64>, s: S) -> Result<S::Ok, S::Error> {
        match seed {
            Some(v) => s.serialize_u64(*v),
            None => s.serialize_i64(-1),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        Ok(Option::<i64>::deserialize(d)?.and_then(|v| u64::try_from(v).ok()))
    }
}

/// `vehicle` as files write it: overrides of [`VehicleParams::default`]'s fields by
/// name; serialized as the fields that differ from the defaults.
mod vehicle_overrides {
    use serde::Serializer;

    use crate::vehicle::VehicleParams;

    pub fn serialize<S: Serializer>(params: &VehicleParams, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{Error as _, SerializeMap};
        let of = |p: &VehicleParams| match serde_json::to_value(p) {
            Ok(serde_json::Value::Object(map)) => Ok(map),
            _ => Err(S::Error::custom("vehicle parameters are not a table")),
        };
        let (given, defaults) = (of(params)?, of(&VehicleParams::default())?);
        let changed: Vec<_> = given
            .iter()
            .filter(|(k, v)| defaults.get(k.as_str()) != Some(v))
            .collect();
        let mut map = s.serialize_map(Some(changed.len()))?;
        for (k, v) in changed {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// A scenario file (TOML; the same form as dicts from Python): a name, a terrain, a
/// course, a start pose, vehicle overrides and episode settings. Only `name` and
/// `course` are required; every other key keeps its default. Ranges are checked by
/// [`ScenarioSpec::validate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The terrain's seed, `None` (-1 in a file) for a fresh terrain every episode.
    #[serde(default = "default_terrain_seed", with = "terrain_seed")]
    pub terrain_seed: Option<u64>,
    #[serde(default = "default_max_episode_secs")]
    pub max_episode_secs: f32,
    /// Laps of a closed centreline (first point == last).
    #[serde(default = "default_laps")]
    pub laps: u32,
    /// The terrain without the course's banks (those are `course.bank_width_m`).
    #[serde(default)]
    pub terrain: TerrainSpec,
    pub course: CourseSpec,
    #[serde(default)]
    pub start: StartPose,
    #[serde(default, serialize_with = "vehicle_overrides::serialize")]
    pub vehicle: VehicleParams,
}

impl ScenarioSpec {
    /// A scenario of `name` on `course` with every other key at its default.
    pub fn new(name: &str, course: CourseSpec) -> Self {
        Self {
            name: name.to_owned(),
            description: String::new(),
            terrain_seed: default_terrain_seed(),
            max_episode_secs: default_max_episode_secs(),
            laps: default_laps(),
            terrain: TerrainSpec::default(),
            course,
            start: StartPose::default(),
            vehicle: VehicleParams::default(),
        }
    }

    /// Reads a scenario TOML and validates it. Every error is `Error::Config` (bad
    /// TOML, an unknown key, a wrong type, named by its key path and line) or the
    /// validation's own, its name prefixed by `source` (the file's name).
    pub fn from_toml(text: &str, source: &str) -> Result<Self> {
        let line = |span: Option<std::ops::Range<usize>>| {
            span.map(|s| {
                let at = s.start.min(text.len());
                let line = text.as_bytes()[..at]
                    .iter()
                    .filter(|b| **b == b'\n')
                    .count()
                    + 1;
                format!(" (line {line})")
            })
            .unwrap_or_default()
        };
        let de = toml::Deserializer::parse(text).map_err(|e| {
            Error::config(
                source,
                format!("not valid TOML: {}{}", e.message(), line(e.span())),
            )
        })?;
        let spec: Self = serde_path_to_error::deserialize(de).map_err(|e| {
            let name = match e.path().to_string() {
                path if path == "." => source.to_owned(),
                path => format!("{source}: {path}"),
            };
            let inner = e.into_inner();
            Error::config(&name, format!("{}{}", inner.message(), line(inner.span())))
        })?;
        spec.validate()
            .map_err(|e| e.prefixed(&format!("{source}: ")))?;
        Ok(spec)
    }

    /// The terrain the simulator generates: `terrain` with the course's banks.
    pub fn terrain_spec(&self) -> TerrainSpec {
        TerrainSpec {
            corridor: self.course.corridor(),
            ..self.terrain.clone()
        }
    }

    /// Checks every part; errors name the key path (`terrain.resolution_m`,
    /// `course.half_width_m`, `vehicle.mass_kg`).
    pub fn validate(&self) -> Result<()> {
        if !(self.max_episode_secs.is_finite() && self.max_episode_secs > 0.0) {
            return Err(Error::config(
                "max_episode_secs",
                format!("must be > 0, got {}", self.max_episode_secs),
            ));
        }
        if self.laps == 0 {
            return Err(Error::config("laps", "must be >= 1, got 0"));
        }
        if self.terrain.corridor.is_some() {
            return Err(Error::config(
                "terrain.corridor",
                "banks along the course are course.bank_width_m and course.bank_height_m",
            ));
        }
        self.course.validate()?;
        let line = &self.course.centreline_xy_m;
        if self.laps > 1 && line.first() != line.last() {
            return Err(Error::config(
                "laps",
                "laps > 1 needs a closed centreline (first point == last)",
            ));
        }
        self.terrain
            .validate()
            .map_err(|e| e.prefixed("terrain."))?;
        self.vehicle.validate().map_err(|e| e.prefixed("vehicle."))
    }
}

impl Scenario {
    /// The scenario in its file form (the corridor as the course's banks).
    pub fn spec(&self) -> Result<ScenarioSpec> {
        let banks = self.course_banks();
        if self.terrain.corridor.is_some() && banks.is_none() {
            return Err(Error::config(
                self.name,
                "its corridor does not follow its course",
            ));
        }
        Ok(ScenarioSpec {
            name: self.name.to_owned(),
            description: self.description.to_owned(),
            terrain_seed: self.terrain_seed,
            max_episode_secs: self.max_episode_secs,
            laps: self.laps,
            terrain: TerrainSpec {
                corridor: None,
                ..self.terrain.clone()
            },
            course: CourseSpec {
                centreline_xy_m: self.course.centreline_xy_m.clone(),
                half_width_m: self.course.half_width_m,
                goal_xy_m: Some(self.course.goal_xy_m),
                goal_radius_m: self.course.goal_radius_m,
                goal_min_travel_m: self.course.goal_min_travel_m,
                bank_width_m: banks.map(|b| b.0),
                bank_height_m: banks.map_or(CourseSpec::default().bank_height_m, |b| b.1),
            },
            start: self.start,
            vehicle: VehicleParams::default(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::terrain::Terrain;
    use crate::world::{SimConfig, SimWorld, Termination};
    use std::sync::Arc;

    #[test]
    fn builtins_are_valid_and_named() {
        for name in NAMES {
            let s = builtin(name).unwrap();
            assert_eq!(s.name, name);
            s.terrain.validate().unwrap();
            s.course.validate().unwrap();
            assert_eq!(s.course_banks().is_some(), s.terrain.corridor.is_some());
        }
        assert!(matches!(
            builtin("q9"),
            Err(Error::Core(CoreError::Config { .. }))
        ));
    }

    #[test]
    fn the_stadium_is_a_closed_loop_of_the_stated_size() {
        let lap = stadium(60.0, 20.0, 2.0);
        assert_eq!(lap.first(), lap.last());
        let expected = 2.0 * 60.0 + 2.0 * PI * 20.0;
        let length = polyline_length_m(&lap);
        // Chords of a 31-gon under-run the circle by about (pi / 31)^2 / 6.
        assert!((length - expected).abs() < 0.01 * expected, "{length}");
        for p in &lap {
            let on_straight = p[0].abs() <= 30.0 && (p[1].abs() - 20.0).abs() < 1e-4;
            let centre = if p[0] > 0.0 { 30.0 } else { -30.0 };
            let on_bend = ((p[0] - centre).hypot(p[1]) - 20.0).abs() < 1e-3;
            assert!(on_straight || on_bend, "{p:?}");
        }
    }

    #[test]
    fn q3_bends_suit_the_car_and_the_banks_lie_outside_the_corridor() {
        let s = q3();
        let p = crate::vehicle::VehicleParams::default();
        // Steering for the 20 m bend, kinematic: well inside the car's limit.
        let steer = (p.wheelbase_m / 20.0).atan();
        assert!(steer < 0.3 * p.max_steer_rad, "{steer}");
        let terrain = Terrain::generate(&s.terrain, 3).unwrap();
        for (x, y) in [(50.0f32, 0.0f32), (0.0, -20.0), (-50.0, 0.0), (0.0, 20.0)] {
            // On the centreline within the bumps' height, the bank 2 m beyond the edge.
            let (nx, ny) = if x.abs() > 40.0 {
                (x.signum(), 0.0)
            } else {
                (0.0, y.signum())
            };
            let edge = 5.0 + 2.0;
            let h_centre = terrain.height_at(x, y);
            let h_bank = terrain.height_at(x + nx * edge, y + ny * edge);
            assert!(
                h_bank - h_centre > 1.5,
                "bank at {x}, {y}: {h_bank} vs {h_centre}"
            );
        }
    }

    #[test]
    fn q3_goal_counts_on_the_inside_line_of_the_last_lap_only() {
        let s = q3();
        let lap_m = polyline_length_m(&s.course.centreline_xy_m);
        let min_m = f64::from(s.course.goal_min_travel_m);
        // Past the start line after two laps: not yet the goal.
        assert!(min_m > 2.0 * lap_m + 0.25 * lap_m, "{min_m} vs lap {lap_m}");
        // Three laps 2 m inside the centreline on every bend: the goal.
        let inside_m = 3.0 * (60.0 * 2.0 + 2.0 * PI * 18.0);
        assert!(inside_m > min_m, "{inside_m} vs {min_m}");
    }

    #[test]
    fn q3_meets_the_unseen_shapes_on_its_centreline_every_lap() {
        let s = q3();
        let names: Vec<&str> = s.terrain.bumps.iter().map(|b| b.shape.named().0).collect();
        for unseen in ["log", "kerb", "ruts", "ledges"] {
            assert_eq!(
                names.iter().filter(|n| **n == unseen).count(),
                1,
                "{unseen}"
            );
        }
        for seen in ["speed_bump", "washboard", "ramp", "rock", "pothole"] {
            assert!(names.contains(&seen), "{seen}");
        }
        let line = &s.course.centreline_xy_m;
        let distance_to_line = |p: [f32; 2]| {
            line.windows(2)
                .map(|w| {
                    let (a, b) = (w[0], w[1]);
                    let d = [b[0] - a[0], b[1] - a[1]];
                    let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1])
                        / (d[0] * d[0] + d[1] * d[1]))
                        .clamp(0.0, 1.0);
                    (p[0] - a[0] - t * d[0]).hypot(p[1] - a[1] - t * d[1])
                })
                .fold(f32::INFINITY, f32::min)
        };
        for b in s.terrain.bumps.iter().filter(|b| {
            matches!(
                b.shape,
                BumpShape::Log { .. }
                    | BumpShape::Kerb { .. }
                    | BumpShape::Ruts { .. }
                    | BumpShape::Ledges { .. }
            )
        }) {
            // On the centreline and inside the corridor: across its whole width, or
            // (ruts) under the car's wheels.
            assert!(distance_to_line(b.center_xy_m) < 0.05, "{b:?}");
            let [_, half_across] = b.shape.half_extents_m();
            assert!(half_across < s.course.half_width_m, "{b:?}");
            assert!(half_across >= 1.0, "{b:?}");
        }
    }

    /// A world on the scenario's terrain (terrain seed `seed`), course and start pose.
    fn world_on(s: &Scenario, seed: u64) -> SimWorld {
        let terrain = Arc::new(Terrain::generate(&s.terrain, seed).unwrap());
        SimWorld::new(
            terrain,
            Some(s.course.clone()),
            s.start,
            SimConfig::default(),
            1,
        )
        .unwrap()
    }

    #[test]
    fn q3_is_drivable_at_30_kmh_over_a_lap_and_its_new_obstacles_jolt_the_car() {
        let s = q3();
        let mut w = world_on(&s, 3);
        let line = s.course.centreline_xy_m.clone();
        let lap_m = polyline_length_m(&line) as f32;
        let wheelbase = crate::vehicle::VehicleParams::default().wheelbase_m;
        let bumps = s.terrain.bumps.clone();
        let mut peaks = vec![(0.0f32, 0.0f32, false); bumps.len()];
        // Pure pursuit 8 m ahead on the centreline at 8.33 m/s (30 km/h), one lap.
        while w.travel_m() < lap_m + 5.0 {
            let st = *w.state();
            let p = [st.position_m[0], st.position_m[1]];
            let nearest = (0..line.len() - 1)
                .min_by(|&i, &j| {
                    let d = |k: usize| (line[k][0] - p[0]).hypot(line[k][1] - p[1]);
                    d(i).total_cmp(&d(j))
                })
                .unwrap();
            let target = line[(nearest + 4) % (line.len() - 1)];
            let alpha = (target[1] - p[1]).atan2(target[0] - p[0]) - st.yaw_rad;
            let alpha = alpha.sin().atan2(alpha.cos());
            let lookahead = (target[1] - p[1]).hypot(target[0] - p[0]);
            let steer = (2.0 * wheelbase * alpha.sin() / lookahead).atan();
            let o = w.step([steer, 8.33]).unwrap();
            assert!(
                o.termination.is_none(),
                "{:?} at {:?}",
                o.termination,
                o.state
            );
            for (b, peak) in bumps.iter().zip(peaks.iter_mut()) {
                let (sn, cs) = b.yaw_rad.sin_cos();
                let (dx, dy) = (p[0] - b.center_xy_m[0], p[1] - b.center_xy_m[1]);
                let [ex, ey] = b.shape.half_extents_m();
                if (cs * dx + sn * dy).abs() <= ex + 1.5 && (-sn * dx + cs * dy).abs() <= ey {
                    let rot = o.state.roll_accel_radps2.hypot(o.state.pitch_accel_radps2);
                    *peak = (
                        peak.0.max(o.state.vertical_accel_mps2.abs()),
                        peak.1.max(rot),
                        true,
                    );
                }
            }
            assert!(w.state().time_secs < 60.0, "too slow: {:?}", w.state());
        }
        let st = w.state();
        // Back on the first straight, upright, near the target speed.
        assert!(st.position_m[1] < -15.0 && st.position_m[0] > 0.0, "{st:?}");
        assert!(st.roll_rad.abs() < 0.2 && st.pitch_rad.abs() < 0.2);
        assert!(st.linvel_in_body_mps[0] > 7.0, "{st:?}");
        for (b, (accel, rot, met)) in bumps.iter().zip(&peaks) {
            let name = b.shape.named().0;
            eprintln!("{name}: |a_z| {accel:.2} m/s^2, rotational {rot:.2} rad/s^2");
            if ["log", "kerb", "ruts", "ledges"].contains(&name) {
                // Met, and felt: one the car rolled past without a jolt was missed.
                assert!(*met && *accel > 2.0, "{b:?}: {accel}");
            }
        }
    }

    #[test]
    fn q2_is_drivable_at_30_kmh_along_its_first_bumps() {
        let s = q2();
        let mut w = world_on(&s, 1);
        // 8.33 m/s (30 km/h) for 5 s, steering along the S: over the first bump, still
        // upright and on course.
        for _ in 0..1000 {
            let st = *w.state();
            let ahead = st.position_m[0] + 8.0;
            let target = (6.0 * (2.0 * PI * f64::from(ahead) / 120.0).sin()) as f32;
            let heading = (target - st.position_m[1]).atan2(8.0);
            let steer = (2.0 * (heading - st.yaw_rad)).clamp(-0.5, 0.5);
            let o = w.step([steer, 8.33]).unwrap();
            assert!(
                o.termination.is_none() || o.termination == Some(Termination::GoalReached),
                "{:?} at {:?}",
                o.termination,
                o.state
            );
        }
        assert!(w.state().position_m[0] > 30.0);
    }
}
