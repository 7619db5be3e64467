//! Built-in scenarios: a terrain spec, a course and a start pose. `q2_like` follows
//! the paper's Q2 course in spirit (an off-road track with large bumps and random
//! rough patterns between a start and a goal); the exact Q2/Q3 layouts are still open.

use crate::terrain::{BankSpec, Bump, BumpShape, EnvironmentFamily, RoughPatchSpec, TerrainSpec};
use crate::world::{Course, StartPose};

#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: &'static str,
    pub terrain: TerrainSpec,
    pub course: Course,
    pub start: StartPose,
}

/// A 200 m x 40 m flat plane with ideal grip, the course along +x.
pub fn flat_plane() -> Scenario {
    Scenario {
        name: "flat",
        terrain: TerrainSpec {
            origin_xy_m: [-10.0, -20.0],
            ..TerrainSpec::flat([200.0, 40.0], 0.2)
        },
        course: straight_course(180.0, 15.0),
        start: StartPose {
            xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        },
    }
}

fn straight_course(goal_x_m: f32, half_width_m: f32) -> Course {
    Course {
        centreline_xy_m: vec![[-5.0, 0.0], [goal_x_m + 5.0, 0.0]],
        half_width_m,
        goal_xy_m: [goal_x_m, 0.0],
        goal_radius_m: 3.0,
        goal_min_travel_m: 0.0,
    }
}

/// A 220 m x 40 m rough off-road track at 0.1 m: gentle undulation, a bump of each
/// shape every 25 m along the centreline, 30 rough patches, steep banks at the
/// edges, rough-family terrain classes.
pub fn q2_like() -> Scenario {
    let shapes = [
        BumpShape::SpeedBump {
            height_m: 0.12,
            length_m: 0.8,
            width_m: 6.0,
        },
        BumpShape::GaussianMound {
            height_m: 0.4,
            sigma_m: 1.2,
        },
        BumpShape::Ramp {
            height_m: 0.3,
            ramp_length_m: 2.0,
            plateau_length_m: 1.5,
            width_m: 5.0,
        },
        BumpShape::Pothole {
            depth_m: 0.15,
            radius_m: 0.8,
        },
        BumpShape::Rock {
            height_m: 0.2,
            radius_m: 0.4,
        },
        BumpShape::Washboard {
            amplitude_m: 0.05,
            wavelength_m: 0.7,
            length_m: 8.0,
            width_m: 6.0,
        },
    ];
    let bumps = (0..7)
        .map(|k| Bump {
            shape: shapes[k % shapes.len()],
            center_xy_m: [20.0 + 25.0 * k as f32, if k % 2 == 0 { 0.8 } else { -0.8 }],
            yaw_rad: 0.0,
        })
        .collect();
    Scenario {
        name: "q2_like",
        terrain: TerrainSpec {
            size_xy_m: [220.0, 40.0],
            resolution_m: 0.1,
            origin_xy_m: [-10.0, -20.0],
            undulation_amplitude_m: 0.15,
            undulation_wavelength_m: 25.0,
            slope_xy: [0.0, 0.0],
            bumps,
            rough_patches: Some(RoughPatchSpec {
                count: 30,
                amplitude_range_m: [0.02, 0.07],
                wavelength_range_m: [0.4, 2.0],
                radius_range_m: [2.0, 6.0],
            }),
            bank: Some(BankSpec {
                width_m: 3.0,
                height_m: 4.0,
            }),
            corridor: None,
            family: EnvironmentFamily::Rough,
            num_classes: 4,
            class_override: None,
            class_region_size_m: 12.0,
        },
        course: straight_course(200.0, 12.0),
        start: StartPose {
            xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::Terrain;
    use crate::world::{SimConfig, SimWorld, Termination};
    use std::sync::Arc;

    #[test]
    fn builtin_scenarios_are_valid_and_q2_is_drivable() {
        flat_plane().terrain.validate().unwrap();
        let s = q2_like();
        let terrain = Arc::new(Terrain::generate(&s.terrain, 1).unwrap());
        let mut w =
            SimWorld::new(terrain, Some(s.course), s.start, SimConfig::default(), 1).unwrap();
        // 8.33 m/s (30 km/h) for 12 s: over several bumps, still upright and on course.
        for _ in 0..2400 {
            let o = w.step([0.0, 8.33]).unwrap();
            assert!(
                o.termination.is_none() || o.termination == Some(Termination::GoalReached),
                "{:?} at {:?}",
                o.termination,
                o.state
            );
        }
        assert!(w.state().position_m[0] > 60.0);
    }
}
