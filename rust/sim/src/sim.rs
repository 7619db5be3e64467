//! The control-rate loop: one [`Simulator::step`] advances the physics for one control
//! period (e.g. 0.1 s = 20 steps at 200 Hz), collecting the IMU sample and the ground
//! truth of every physics step and a LiDAR sweep whenever one is due, so a caller
//! (Python) crosses into the simulator once per control step.

use std::sync::Arc;

use rapier3d::math::Pose;
use serde::{Deserialize, Serialize};

use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::imu::ImuSample;
use crate::lidar::{Lidar, LidarConfig, LidarSweep};
use crate::raycast::TerrainRayCaster;
use crate::terrain::Terrain;
use crate::world::{
    Course, SimConfig, SimWorld, StartPose, Termination, TerrainShapes, VehicleState,
};

/// Rates of the loop around the world. Missing fields deserialize to the defaults
/// (the LiDAR is on unless `lidar` is `None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulatorConfig {
    pub world: SimConfig,
    /// `None` runs without a LiDAR (physics and IMU only).
    pub lidar: Option<LidarConfig>,
    /// One control step; a whole number of physics steps.
    pub control_period_secs: f32,
}

impl Default for SimulatorConfig {
    fn default() -> Self {
        Self {
            world: SimConfig::default(),
            lidar: Some(LidarConfig::default()),
            control_period_secs: 0.1,
        }
    }
}

/// `value` as a whole number of `unit`s (to 1e-3 of a unit), or a config error.
fn whole_multiple(name: &str, value: f32, unit: f32, what: &str) -> Result<u64> {
    let ratio = value / unit;
    let rounded = ratio.round();
    if rounded < 1.0 || (ratio - rounded).abs() > 1e-3 || rounded > 1.0e6 {
        return Err(Error::config(
            name,
            format!("must be a whole number (>= 1) of {what}, got {ratio:.4} of them"),
        ));
    }
    Ok(rounded as u64)
}

impl SimulatorConfig {
    pub fn validate(&self) -> Result<()> {
        self.world.validate()?;
        ensure_positive("control_period_secs", self.control_period_secs)?;
        self.physics_steps_per_control()?;
        self.imu_samples_per_control()?;
        if let Some(l) = &self.lidar {
            l.validate()?;
            self.physics_steps_per_sweep()?;
        }
        Ok(())
    }

    /// Physics steps in one control period.
    pub fn physics_steps_per_control(&self) -> Result<u64> {
        whole_multiple(
            "control_period_secs",
            self.control_period_secs,
            self.world.dt_secs(),
            "physics steps",
        )
    }

    /// IMU samples in one control period: the period must be a whole number of IMU
    /// periods, so every control step carries the same number of samples.
    pub fn imu_samples_per_control(&self) -> Result<u64> {
        let per_sample = self.world.physics_steps_per_imu_sample()?;
        let steps = self.physics_steps_per_control()?;
        if !steps.is_multiple_of(per_sample) {
            return Err(Error::config(
                "control_period_secs",
                format!(
                    "must be a whole number of IMU periods ({per_sample} physics steps at \
                     imu_rate_hz = {}), got {steps} physics steps",
                    self.world.imu_rate_hz
                ),
            ));
        }
        Ok(steps / per_sample)
    }

    /// Physics steps between two LiDAR sweeps (`None` without a LiDAR).
    pub fn physics_steps_per_sweep(&self) -> Result<Option<u64>> {
        match &self.lidar {
            None => Ok(None),
            Some(l) => whole_multiple(
                "lidar.rate_hz",
                1.0 / l.rate_hz,
                self.world.dt_secs(),
                "physics steps per sweep",
            )
            .map(Some),
        }
    }
}

/// Everything one control step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlStep {
    /// Ground truth after each physics step taken (`physics_steps_per_control`, fewer
    /// when the episode ended inside the period).
    pub states: Vec<VehicleState>,
    /// The measured IMU samples completed in those steps (one per physics step at the
    /// physics rate, one per `physics_steps_per_imu_sample` otherwise).
    pub imu: Vec<ImuSample>,
    /// Sweeps completed during the period, oldest first.
    pub sweeps: Vec<LidarSweep>,
    /// The first terminal event so far (latched).
    pub termination: Option<Termination>,
    /// The action after clamping to the vehicle's limits.
    pub applied_action: [f32; 2],
    /// Whether clamping changed the action.
    pub clamped: bool,
}

/// A world, its LiDAR and the loop around them. The terrain is shared and kept across
/// [`Simulator::reset`]s.
pub struct Simulator {
    config: SimulatorConfig,
    terrain: Arc<Terrain>,
    shapes: TerrainShapes,
    caster: Arc<TerrainRayCaster>,
    course: Option<Course>,
    start: StartPose,
    lidar: Option<Lidar>,
    world: SimWorld,
    steps_per_control: u64,
    imu_per_control: u64,
    steps_per_sweep: Option<u64>,
    seed: u64,
}

impl Simulator {
    /// Builds the world; `seed` drives the IMU and LiDAR noise.
    pub fn new(
        terrain: Arc<Terrain>,
        course: Option<Course>,
        start: StartPose,
        config: SimulatorConfig,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let steps_per_control = config.physics_steps_per_control()?;
        let imu_per_control = config.imu_samples_per_control()?;
        let steps_per_sweep = config.physics_steps_per_sweep()?;
        let lidar = config.lidar.map(|l| Lidar::new(l, seed)).transpose()?;
        let shapes = TerrainShapes::new(&terrain);
        let world = SimWorld::with_shapes(
            terrain.clone(),
            shapes.clone(),
            course.clone(),
            start,
            config.world.clone(),
            seed,
        )?;
        let caster = Arc::new(TerrainRayCaster::new(terrain.clone()));
        Ok(Self {
            config,
            terrain,
            shapes,
            caster,
            course,
            start,
            lidar,
            world,
            steps_per_control,
            imu_per_control,
            steps_per_sweep,
            seed,
        })
    }

    /// A fresh episode on the same terrain: the car back at the start, new noise seed.
    pub fn reset(&mut self, seed: u64) -> Result<()> {
        self.world = SimWorld::with_shapes(
            self.terrain.clone(),
            self.shapes.clone(),
            self.course.clone(),
            self.start,
            self.config.world.clone(),
            seed,
        )?;
        self.lidar = self.config.lidar.map(|l| Lidar::new(l, seed)).transpose()?;
        self.seed = seed;
        Ok(())
    }

    pub fn config(&self) -> &SimulatorConfig {
        &self.config
    }

    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    pub fn terrain(&self) -> &Arc<Terrain> {
        &self.terrain
    }

    pub fn lidar(&self) -> Option<&Lidar> {
        self.lidar.as_ref()
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn physics_steps_per_control(&self) -> u64 {
        self.steps_per_control
    }

    /// IMU samples per control step.
    pub fn imu_samples_per_control(&self) -> u64 {
        self.imu_per_control
    }

    /// world_from_sensor of the LiDAR now (`None` without one).
    pub fn world_from_lidar(&self) -> Option<Pose> {
        self.lidar
            .as_ref()
            .map(|l| l.world_from_sensor(&self.world.chassis_pose()))
    }

    /// A sweep from the current pose (reset's first observation). Its index is the
    /// sweep slot of the current physics step, so it replays identically.
    pub fn sweep_now(&self) -> Option<LidarSweep> {
        let lidar = self.lidar.as_ref()?;
        let per = self.steps_per_sweep.unwrap_or(1);
        let pose = lidar.world_from_sensor(&self.world.chassis_pose());
        Some(lidar.sweep(&self.caster, pose, self.world.step_index() / per))
    }

    /// Advances one control period under `action = [steer_rad, speed_cmd_mps]`.
    ///
    /// Non-finite actions are `Error::Value`; out-of-range ones are clamped to the
    /// vehicle's limits (reported in `clamped`). The period stops early at the first
    /// terminal event. After a physics blow-up the world refuses to step
    /// (`Error::Simulation`); the blow-up itself is reported as a termination.
    pub fn step(&mut self, action: [f32; 2]) -> Result<ControlStep> {
        ensure_finite("action", &action)?;
        if self.world.termination() == Some(Termination::PhysicsBlowUp) {
            return Err(Error::simulation(
                "the physics blew up earlier in this episode; reset the simulator",
            ));
        }
        let p = &self.config.world.vehicle;
        let applied = [
            action[0].clamp(-p.max_steer_rad, p.max_steer_rad),
            action[1].clamp(-p.max_reverse_speed_mps, p.max_forward_speed_mps),
        ];
        let n = self.steps_per_control as usize;
        let mut out = ControlStep {
            states: Vec::with_capacity(n),
            imu: Vec::with_capacity(n),
            sweeps: Vec::new(),
            termination: None,
            applied_action: applied,
            clamped: applied != action,
        };
        let already_over = self.world.termination().is_some();
        for _ in 0..n {
            let o = self.world.step(applied)?;
            out.termination = o.termination;
            if o.termination == Some(Termination::PhysicsBlowUp) {
                break;
            }
            out.states.push(o.state);
            out.imu.extend(o.imu);
            if let (Some(lidar), Some(per)) = (&self.lidar, self.steps_per_sweep) {
                let k = self.world.step_index();
                if k.is_multiple_of(per) {
                    let pose = lidar.world_from_sensor(&self.world.chassis_pose());
                    out.sweeps.push(lidar.sweep(&self.caster, pose, k / per));
                }
            }
            if o.termination.is_some() && !already_over {
                break;
            }
        }
        Ok(out)
    }
}

impl Simulator {
    /// Test hook: corrupts the chassis velocity to exercise the blow-up path.
    #[doc(hidden)]
    pub fn inject_non_finite_velocity_for_tests(&mut self) {
        self.world.inject_non_finite_velocity_for_tests();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::imu::ImuConfig;
    use crate::terrain::TerrainSpec;

    fn flat() -> Arc<Terrain> {
        let spec = TerrainSpec {
            origin_xy_m: Some([-20.0, -20.0]),
            ..TerrainSpec::flat([120.0, 40.0], 0.2)
        };
        Arc::new(Terrain::generate(&spec, 0).unwrap())
    }

    fn start() -> StartPose {
        StartPose {
            xy_m: [0.0, 0.0],
            yaw_rad: 0.0,
            speed_mps: 0.0,
        }
    }

    fn config(columns: usize) -> SimulatorConfig {
        SimulatorConfig {
            world: SimConfig {
                imu: ImuConfig::ideal(),
                ..SimConfig::default()
            },
            lidar: Some(LidarConfig {
                columns,
                ..LidarConfig::default()
            }),
            control_period_secs: 0.1,
        }
    }

    #[test]
    fn one_control_step_is_twenty_physics_steps_and_one_sweep() {
        let mut sim = Simulator::new(flat(), None, start(), config(512), 3).unwrap();
        assert_eq!(sim.physics_steps_per_control(), 20);
        let first = sim.sweep_now().unwrap();
        assert_eq!(first.sweep_index, 0);
        let mut sweeps = 0;
        for k in 0..10 {
            let out = sim.step([0.0, 5.0]).unwrap();
            assert_eq!(out.states.len(), 20);
            assert_eq!(out.imu.len(), 20);
            // Sweeps at 10 Hz: exactly one per 0.1 s, at its end.
            assert_eq!(out.sweeps.len(), 1);
            assert_eq!(out.sweeps[0].sweep_index, k + 1);
            sweeps += out.sweeps.len();
            let t = out.imu.last().unwrap().time_secs;
            assert!((t - 0.1 * (k + 1) as f32).abs() < 1e-4);
            assert!(!out.clamped);
        }
        assert_eq!(sweeps, 10);
        assert!(sim.world().state().linvel_in_body_mps[0] > 1.0);
        // Out of range: clamped and reported.
        let out = sim.step([5.0, 100.0]).unwrap();
        assert!(out.clamped);
        assert_eq!(out.applied_action, [0.6, 25.0]);
        assert!(matches!(
            sim.step([f32::NAN, 0.0]),
            Err(Error::Core(CoreError::Value { .. }))
        ));
    }

    #[test]
    fn a_100_hz_imu_gives_ten_samples_per_control_step() {
        let mut cfg = config(512);
        cfg.lidar = None;
        cfg.world.imu_rate_hz = 100.0;
        let mut sim = Simulator::new(flat(), None, start(), cfg.clone(), 1).unwrap();
        assert_eq!(sim.imu_samples_per_control(), 10);
        for k in 0..3 {
            let out = sim.step([0.0, 3.0]).unwrap();
            assert_eq!((out.states.len(), out.imu.len()), (20, 10));
            let t: Vec<f32> = out.imu.iter().map(|s| s.time_secs).collect();
            for (i, ti) in t.iter().enumerate() {
                let expected = 0.1 * k as f32 + 0.01 * (i + 1) as f32;
                assert!((ti - expected).abs() < 1e-5, "{t:?}");
            }
        }
        // A control period that is not a whole number of IMU periods is refused.
        cfg.control_period_secs = 0.015;
        assert!(matches!(
            Simulator::new(flat(), None, start(), cfg, 0),
            Err(Error::Core(CoreError::Config { name, .. })) if name == "control_period_secs"
        ));
    }

    #[test]
    fn twenty_hz_lidar_gives_two_sweeps_per_step_and_reset_replays() {
        let mut cfg = config(512);
        cfg.lidar.as_mut().unwrap().rate_hz = 20.0;
        let mut sim = Simulator::new(flat(), None, start(), cfg.clone(), 5).unwrap();
        let a = sim.step([0.1, 4.0]).unwrap();
        assert_eq!(a.sweeps.len(), 2);
        sim.step([0.1, 4.0]).unwrap();
        sim.reset(5).unwrap();
        let b = sim.step([0.1, 4.0]).unwrap();
        assert_eq!(a, b);
        // Rates that do not divide are configuration errors.
        cfg.lidar.as_mut().unwrap().rate_hz = 7.0;
        assert!(matches!(
            Simulator::new(flat(), None, start(), cfg, 0),
            Err(Error::Core(CoreError::Config { .. }))
        ));
        let bad = SimulatorConfig {
            control_period_secs: 0.0123,
            ..config(512)
        };
        assert!(matches!(
            Simulator::new(flat(), None, start(), bad, 0),
            Err(Error::Core(CoreError::Config { .. }))
        ));
    }

    #[test]
    fn the_period_ends_at_the_goal_and_a_blow_up_refuses_further_steps() {
        let course = Course {
            centreline_xy_m: vec![[-5.0, 0.0], [90.0, 0.0]],
            half_width_m: 10.0,
            goal_xy_m: [8.0, 0.0],
            goal_radius_m: 1.0,
            goal_min_travel_m: 0.0,
        };
        let cfg = SimulatorConfig {
            lidar: None,
            ..config(512)
        };
        let mut sim = Simulator::new(flat(), Some(course), start(), cfg, 0).unwrap();
        let mut ended = None;
        for _ in 0..100 {
            let out = sim.step([0.0, 6.0]).unwrap();
            assert!(out.sweeps.is_empty());
            if out.termination.is_some() {
                assert!(out.states.len() <= 20);
                ended = out.termination;
                break;
            }
        }
        assert_eq!(ended, Some(Termination::GoalReached));
        sim.reset(0).unwrap();
        assert_eq!(sim.world().termination(), None);
        sim.inject_non_finite_velocity_for_tests();
        let out = sim.step([0.0, 1.0]).unwrap();
        assert_eq!(out.termination, Some(Termination::PhysicsBlowUp));
        assert!(out.states.is_empty());
        assert!(matches!(
            sim.step([0.0, 1.0]),
            Err(Error::Simulation { .. })
        ));
    }
}
