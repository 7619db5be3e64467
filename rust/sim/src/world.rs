//! The simulated world: rapier3d physics (z-up, single-threaded, enhanced
//! determinism) with the terrain heightfield, the car on rapier's ray-cast vehicle
//! controller, terrain-dependent wheel properties set every step, the IMU at its own
//! rate (a whole divisor of the physics rate), and episode events (rollover, stuck,
//! off course, goal, blow-up).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;

use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
use rapier3d::glamx::EulerRot;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::collider::TerrainShape;
use crate::error::{ensure_finite, ensure_non_negative, ensure_positive, Error, Result};
use crate::imu::{ImuConfig, ImuNoise, ImuSample};
use crate::terrain::Terrain;
use crate::vehicle::{SpeedController, VehicleParams};

/// A reference path with a corridor and a goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Course {
    /// Polyline of the centreline, world xy, at least two points.
    pub centreline_xy_m: Vec<[f32; 2]>,
    /// Leaving the corridor (distance to the centreline beyond this) ends the episode.
    pub half_width_m: f32,
    pub goal_xy_m: [f32; 2],
    pub goal_radius_m: f32,
    /// The goal counts only after the car has driven this far (odometry): a loop
    /// course whose goal is its start line, driven over laps.
    pub goal_min_travel_m: f32,
}

impl Course {
    pub fn validate(&self) -> Result<()> {
        crate::terrain::validate_polyline("course.centreline_xy_m", &self.centreline_xy_m)?;
        ensure_positive("course.half_width_m", self.half_width_m)?;
        ensure_finite("course.goal_xy_m", &self.goal_xy_m)?;
        ensure_positive("course.goal_radius_m", self.goal_radius_m)?;
        ensure_non_negative("course.goal_min_travel_m", self.goal_min_travel_m)
    }

    /// Distance from a point to the centreline polyline.
    pub fn distance_to_centreline_m(&self, x_m: f32, y_m: f32) -> f32 {
        crate::terrain::distance_to_polyline_m(&self.centreline_xy_m, x_m, y_m)
    }
}

/// Thresholds of the episode events. Missing fields deserialize to the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeLimits {
    /// Rollover when |roll| or |pitch| exceeds this.
    pub max_tilt_rad: f32,
    /// Stuck when the speed stays below `stuck_speed_mps` for `stuck_time_secs` while
    /// the command asks for more than twice that.
    pub stuck_speed_mps: f32,
    pub stuck_time_secs: f32,
}

impl EpisodeLimits {
    pub fn validate(&self) -> Result<()> {
        ensure_positive("limits.max_tilt_rad", self.max_tilt_rad)?;
        ensure_non_negative("limits.stuck_speed_mps", self.stuck_speed_mps)?;
        ensure_positive("limits.stuck_time_secs", self.stuck_time_secs)
    }
}

impl Default for EpisodeLimits {
    fn default() -> Self {
        Self {
            max_tilt_rad: 1.2,
            stuck_speed_mps: 0.2,
            stuck_time_secs: 5.0,
        }
    }
}

/// The physics world's rates and its car, IMU and episode limits. Missing fields
/// deserialize to the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Physics rate; at least 100 Hz.
    pub physics_rate_hz: f32,
    /// IMU output rate: at least 100 Hz and a whole divisor of `physics_rate_hz`. Each
    /// output sample is the mean of the physics steps' samples since the previous one
    /// (integrate-and-dump, the box-car anti-aliasing of a real IMU's decimation),
    /// stamped at the last of them; noise and bias are added per output sample.
    pub imu_rate_hz: f32,
    pub vehicle: VehicleParams,
    pub imu: ImuConfig,
    pub limits: EpisodeLimits,
    pub solver_iterations: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            physics_rate_hz: 200.0,
            imu_rate_hz: 200.0,
            vehicle: VehicleParams::default(),
            imu: ImuConfig::default(),
            limits: EpisodeLimits::default(),
            solver_iterations: 4,
        }
    }
}

impl SimConfig {
    pub fn validate(&self) -> Result<()> {
        if !(self.physics_rate_hz.is_finite() && (100.0..=2000.0).contains(&self.physics_rate_hz)) {
            return Err(Error::value(
                "physics_rate_hz",
                format!("must be in [100, 2000], got {}", self.physics_rate_hz),
            ));
        }
        self.physics_steps_per_imu_sample()?;
        if self.solver_iterations == 0 || self.solver_iterations > 64 {
            return Err(Error::value(
                "solver_iterations",
                format!("must be in [1, 64], got {}", self.solver_iterations),
            ));
        }
        self.vehicle.validate()?;
        self.imu.validate()?;
        self.limits.validate()
    }

    pub fn dt_secs(&self) -> f32 {
        1.0 / self.physics_rate_hz
    }

    /// Physics steps per IMU sample: `physics_rate_hz / imu_rate_hz`, which must be a
    /// whole number with `imu_rate_hz` in `[100, physics_rate_hz]`.
    pub fn physics_steps_per_imu_sample(&self) -> Result<u64> {
        let (imu, physics) = (self.imu_rate_hz, self.physics_rate_hz);
        if !(imu.is_finite() && imu >= 100.0 && imu <= physics) {
            return Err(Error::value(
                "imu_rate_hz",
                format!("must be in [100, physics_rate_hz = {physics}] Hz, got {imu}"),
            ));
        }
        let ratio = physics / imu;
        let rounded = ratio.round();
        if (ratio - rounded).abs() > 1e-3 {
            return Err(Error::config(
                "imu_rate_hz",
                format!(
                    "must divide physics_rate_hz = {physics} Hz a whole number of times, \
                     got {imu} Hz ({ratio:.3} physics steps per sample)"
                ),
            ));
        }
        Ok(rounded as u64)
    }
}

/// Where the car starts: position on the ground and heading (default: at rest at the
/// origin, facing +x).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartPose {
    pub xy_m: [f32; 2],
    pub yaw_rad: f32,
    /// Initial forward speed.
    pub speed_mps: f32,
}

/// Why an episode ended, the first terminal event latched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    Rollover,
    Stuck,
    OffCourse,
    GoalReached,
    /// The physics produced a non-finite state or panicked; the world refuses to step on.
    PhysicsBlowUp,
}

/// Ground-truth vehicle state after a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    pub time_secs: f32,
    pub position_m: [f32; 3],
    /// world_from_body rotation as a quaternion `[x, y, z, w]`.
    pub orientation_xyzw: [f32; 4],
    pub roll_rad: f32,
    pub pitch_rad: f32,
    pub yaw_rad: f32,
    pub linvel_in_body_mps: [f32; 3],
    pub angvel_in_body_radps: [f32; 3],
    /// World-frame vertical velocity and acceleration of the CoM (Table II).
    pub vertical_velocity_mps: f32,
    pub vertical_accel_mps2: f32,
    /// Body-frame roll and pitch angular accelerations (Table II).
    pub roll_accel_radps2: f32,
    pub pitch_accel_radps2: f32,
    pub wheels_in_contact: u8,
}

impl VehicleState {
    /// Names of the numbers [`VehicleState::write_row`] writes, in order (the Python
    /// binding's `TRUTH_COLUMNS`).
    pub const COLUMNS: [&'static str; 22] = [
        "time_secs",
        "x_m",
        "y_m",
        "z_m",
        "qx",
        "qy",
        "qz",
        "qw",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "vx_mps",
        "vy_mps",
        "vz_mps",
        "roll_rate_radps",
        "pitch_rate_radps",
        "yaw_rate_radps",
        "vertical_velocity_mps",
        "vertical_accel_mps2",
        "roll_accel_radps2",
        "pitch_accel_radps2",
        "wheels_in_contact",
    ];

    /// Appends the state as one row of `COLUMNS.len()` numbers.
    pub fn write_row(&self, out: &mut Vec<f32>) {
        out.push(self.time_secs);
        out.extend(self.position_m);
        out.extend(self.orientation_xyzw);
        out.extend([self.roll_rad, self.pitch_rad, self.yaw_rad]);
        out.extend(self.linvel_in_body_mps);
        out.extend(self.angvel_in_body_radps);
        out.extend([
            self.vertical_velocity_mps,
            self.vertical_accel_mps2,
            self.roll_accel_radps2,
            self.pitch_accel_radps2,
            f32::from(self.wheels_in_contact),
        ]);
    }

    /// The controller's 6-state `[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]`.
    pub fn planar(&self) -> [f32; 6] {
        [
            self.position_m[0],
            self.position_m[1],
            self.yaw_rad,
            self.linvel_in_body_mps[0],
            self.linvel_in_body_mps[1],
            self.angvel_in_body_radps[2],
        ]
    }
}

/// Result of one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub state: VehicleState,
    /// The measured (noisy) IMU sample completed by this step: every step at the
    /// physics rate, every `physics_steps_per_imu_sample`-th otherwise.
    pub imu: Option<ImuSample>,
    /// The first terminal event so far, if any (latched).
    pub termination: Option<Termination>,
}

/// Per-wheel state, for debugging and ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelState {
    pub in_contact: bool,
    pub suspension_length_m: f32,
    pub contact_point_m: [f32; 3],
    pub class_id: u8,
    pub steer_rad: f32,
}

/// Per-wheel scale on rapier's lateral tyre impulse. Rapier sizes that impulse to
/// remove 20 % of the contact's lateral velocity with an effective mass that leaves
/// out the chassis rotation (it uses `|I^-1 (r x n)|^2`, about 0, instead of
/// `(r x n) . I^-1 (r x n)`); applied at the contact point with the physical roll
/// lever, four wheels then overshoot and the roll rate flips sign every step. Scaling
/// by `(1/m) / (1/m + (r x n) . I^-1 (r x n))` restores the intended 20 % per step;
/// the friction limit (grip) is unchanged.
fn side_gain_scales(p: &VehicleParams) -> [f32; 4] {
    let inv_mass = 1.0 / p.mass_kg;
    let depth = p.rest_cg_height_m * p.roll_influence;
    p.hardpoints_in_body_m().map(|hp| {
        let r = Vector::new(hp[0], hp[1], -depth);
        let a = r.cross(Vector::new(0.0, -1.0, 0.0));
        let rot = a.x * a.x / p.inertia_kgm2[0]
            + a.y * a.y / p.inertia_kgm2[1]
            + a.z * a.z / p.inertia_kgm2[2];
        inv_mass / (inv_mass + rot)
    })
}

/// A terrain's parry heightfield (for ray casts) and the same heightfield as a
/// collider shape, built once per terrain; cloning shares both.
#[derive(Clone)]
pub struct TerrainShapes {
    pub shape: Arc<TerrainShape>,
    collider: SharedShape,
}

impl TerrainShapes {
    pub fn new(terrain: &Terrain) -> Self {
        let shape = TerrainShape::from_terrain(terrain);
        let collider = SharedShape::new(shape.heightfield.clone());
        Self {
            shape: Arc::new(shape),
            collider,
        }
    }
}

/// A car on a terrain.
pub struct SimWorld {
    config: SimConfig,
    terrain: Arc<Terrain>,
    terrain_shape: Arc<TerrainShape>,
    course: Option<Course>,
    physics: PhysicsWorld,
    chassis: RigidBodyHandle,
    controller: DynamicRayCastVehicleController,
    speed_controller: SpeedController,
    imu_noise: ImuNoise,
    steps_per_imu: u64,
    /// Sums of the true IMU quantities since the last output sample.
    imu_sum: [Vector; 3],
    steer_rad: f32,
    step_index: u64,
    prev_imu_point_vel: Vector,
    prev_angvel_body: Vector,
    prev_com_vel: Vector,
    stuck_secs: f32,
    travel_m: f32,
    termination: Option<Termination>,
    blown_up: bool,
    last_state: VehicleState,
    wheel_class: [u8; 4],
    side_gain_scale: [f32; 4],
}

fn arr3(v: Vector) -> [f32; 3] {
    [v.x, v.y, v.z]
}

impl SimWorld {
    /// Builds the world and drops the car at `start`, aligned with the ground.
    /// `seed` drives the sensor noise (the terrain has its own seed).
    pub fn new(
        terrain: Arc<Terrain>,
        course: Option<Course>,
        start: StartPose,
        config: SimConfig,
        seed: u64,
    ) -> Result<Self> {
        let shapes = TerrainShapes::new(&terrain);
        Self::with_shapes(terrain, shapes, course, start, config, seed)
    }

    /// [`SimWorld::new`] with `terrain`'s shapes built beforehand: the episodes of
    /// one terrain share them (building Q2's 1.2 M-node heightfield is most of a reset).
    pub fn with_shapes(
        terrain: Arc<Terrain>,
        shapes: TerrainShapes,
        course: Option<Course>,
        start: StartPose,
        config: SimConfig,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        if let Some(c) = &course {
            c.validate()?;
        }
        ensure_finite("start.xy_m", &start.xy_m)?;
        ensure_finite("start.yaw_rad", &[start.yaw_rad])?;
        ensure_finite("start.speed_mps", &[start.speed_mps])?;
        if !terrain.contains(start.xy_m[0], start.xy_m[1]) {
            return Err(Error::value(
                "start.xy_m",
                format!(
                    "{:?} lies outside the terrain [{:?}, {:?}]",
                    start.xy_m,
                    terrain.origin_xy_m(),
                    terrain.max_xy_m()
                ),
            ));
        }
        let TerrainShapes {
            shape: terrain_shape,
            collider,
        } = shapes;
        let p = config.vehicle;
        let dt = config.dt_secs();

        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        physics.integration_parameters.dt = dt;
        physics.integration_parameters.num_solver_iterations = config.solver_iterations;
        physics.insert_collider(
            ColliderBuilder::new(collider)
                .position(terrain_shape.world_from_heightfield)
                .friction(0.8),
            None,
        );

        // Spawn aligned with the ground normal, the CoM at its rest height above it.
        let [x, y] = start.xy_m;
        let n = terrain.normal_at(x, y);
        let normal = Vector::new(n[0], n[1], n[2]);
        let rotation = Rotation::from_rotation_arc(Vector::Z, normal)
            * Rotation::from_rotation_z(start.yaw_rad);
        let ground = Vector::new(x, y, terrain.height_at(x, y));
        let position = ground + normal * (p.rest_cg_height_m + 0.01);
        let linvel = rotation * Vector::new(start.speed_mps, 0.0, 0.0);
        let body = RigidBodyBuilder::dynamic()
            .pose(Pose::from_parts(position, rotation))
            .linvel(linvel)
            .additional_mass_properties(MassProperties::new(
                Vector::ZERO,
                p.mass_kg,
                Vector::from_array(p.inertia_kgm2),
            ))
            .can_sleep(false);
        let [hx, hy, hz] = p.chassis_half_extents_m;
        let chassis_collider = ColliderBuilder::cuboid(hx, hy, hz)
            .translation(Vector::from_array(p.chassis_center_in_body_m))
            .density(0.0)
            .friction(0.6);
        let (chassis, _) = physics.insert(body, chassis_collider);

        let mut controller = DynamicRayCastVehicleController::new(chassis);
        controller.index_up_axis = 2;
        controller.index_forward_axis = 0;
        let stiffness = p.rapier_suspension_stiffness();
        let tuning = WheelTuning {
            suspension_stiffness: stiffness,
            suspension_compression: p
                .rapier_suspension_damping(p.suspension_damping_ratio_compression),
            suspension_damping: p.rapier_suspension_damping(p.suspension_damping_ratio_rebound),
            max_suspension_travel: p.suspension_travel_m,
            side_friction_stiffness: 1.0,
            friction_slip: 1.0,
            max_suspension_force: p.max_suspension_force_n,
        };
        for hp in p.hardpoints_in_body_m() {
            controller.add_wheel(
                Vector::from_array(hp),
                Vector::new(0.0, 0.0, -1.0),
                // forward = contact normal x axle, so the axle points to the right.
                Vector::new(0.0, -1.0, 0.0),
                p.suspension_rest_length_m,
                p.wheel_radius_m,
                &tuning,
            );
        }

        let imu_noise = ImuNoise::new(config.imu, seed);
        let steps_per_imu = config.physics_steps_per_imu_sample()?;
        let mut world = Self {
            config,
            terrain,
            terrain_shape,
            course,
            physics,
            chassis,
            controller,
            speed_controller: SpeedController::default(),
            imu_noise,
            steps_per_imu,
            imu_sum: [Vector::ZERO; 3],
            steer_rad: 0.0,
            step_index: 0,
            prev_imu_point_vel: Vector::ZERO,
            prev_angvel_body: Vector::ZERO,
            prev_com_vel: Vector::ZERO,
            stuck_secs: 0.0,
            travel_m: 0.0,
            termination: None,
            blown_up: false,
            last_state: VehicleState::default(),
            wheel_class: [0; 4],
            side_gain_scale: side_gain_scales(&p),
        };
        let body = &world.physics.bodies[chassis];
        world.prev_imu_point_vel = body.velocity_at_point(world.imu_point_world(body));
        world.prev_angvel_body = body.rotation().inverse() * body.angvel();
        world.prev_com_vel = body.linvel();
        world.last_state = world.measure_state(0.0, Vector::ZERO, Vector::ZERO);
        Ok(world)
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn terrain(&self) -> &Arc<Terrain> {
        &self.terrain
    }

    /// The heightfield shape the physics uses, shareable with the LiDAR.
    pub fn terrain_shape(&self) -> &Arc<TerrainShape> {
        &self.terrain_shape
    }

    pub fn course(&self) -> Option<&Course> {
        self.course.as_ref()
    }

    pub fn time_secs(&self) -> f32 {
        self.step_index as f32 * self.config.dt_secs()
    }

    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    /// Distance driven so far (planar odometry of the CoM), metres.
    pub fn travel_m(&self) -> f32 {
        self.travel_m
    }

    pub fn termination(&self) -> Option<Termination> {
        self.termination
    }

    pub fn state(&self) -> &VehicleState {
        &self.last_state
    }

    /// world_from_body pose of the chassis.
    pub fn chassis_pose(&self) -> Pose {
        *self.physics.bodies[self.chassis].position()
    }

    pub fn wheels(&self) -> [WheelState; 4] {
        let ws = self.controller.wheels();
        std::array::from_fn(|i| {
            let info = ws[i].raycast_info();
            WheelState {
                in_contact: info.is_in_contact,
                suspension_length_m: info.suspension_length,
                contact_point_m: arr3(info.contact_point_ws),
                class_id: self.wheel_class[i],
                steer_rad: ws[i].steering,
            }
        })
    }

    fn imu_point_world(&self, body: &RigidBody) -> Vector {
        body.position()
            .transform_point(Vector::from_array(self.config.imu.position_in_body_m))
    }

    /// Advances one physics step under `action = [steer_rad, speed_cmd_mps]`.
    ///
    /// Out-of-range actions are clamped to `±max_steer_rad` and
    /// `[-max_reverse_speed_mps, max_forward_speed_mps]`; non-finite ones are rejected
    /// with `Error::Value`. After a physics blow-up every call returns
    /// `Error::Simulation`. Other terminal events are latched in `termination` and the
    /// world keeps stepping (the caller decides when to stop).
    pub fn step(&mut self, action: [f32; 2]) -> Result<StepOutcome> {
        ensure_finite("action", &action)?;
        if self.blown_up {
            return Err(Error::simulation(
                "the physics blew up earlier in this episode; build a new world",
            ));
        }
        let p = self.config.vehicle;
        let dt = self.config.dt_secs();
        let steer_target = action[0].clamp(-p.max_steer_rad, p.max_steer_rad);
        let speed_cmd = action[1].clamp(-p.max_reverse_speed_mps, p.max_forward_speed_mps);

        let result = catch_unwind(AssertUnwindSafe(|| {
            self.advance(steer_target, speed_cmd, dt)
        }));
        match result {
            Ok(true) => {}
            Ok(false) | Err(_) => {
                self.blown_up = true;
                self.termination = Some(Termination::PhysicsBlowUp);
                return Ok(StepOutcome {
                    state: self.last_state,
                    imu: None,
                    termination: self.termination,
                });
            }
        }
        self.step_index += 1;

        let body = &self.physics.bodies[self.chassis];
        let rot_inv = body.rotation().inverse();
        let point_vel = body.velocity_at_point(self.imu_point_world(body));
        let accel_world = (point_vel - self.prev_imu_point_vel) / dt;
        let angvel_body = rot_inv * body.angvel();
        let angaccel_body = (angvel_body - self.prev_angvel_body) / dt;
        let com_vel = body.linvel();
        let com_accel = (com_vel - self.prev_com_vel) / dt;
        let specific_force = rot_inv * (accel_world - self.physics.gravity);
        self.prev_imu_point_vel = point_vel;
        self.prev_angvel_body = angvel_body;
        self.prev_com_vel = com_vel;

        let time = self.time_secs();
        let state = self.measure_state(time, com_accel, angaccel_body);
        if !(state.planar().iter().all(|v| v.is_finite())
            && state.position_m[2].is_finite()
            && specific_force.is_finite())
        {
            self.blown_up = true;
            self.termination = Some(Termination::PhysicsBlowUp);
            return Ok(StepOutcome {
                state: self.last_state,
                imu: None,
                termination: self.termination,
            });
        }
        let imu = self.accumulate_imu(time, [specific_force, angvel_body, angaccel_body]);
        self.last_state = state;
        self.update_termination(speed_cmd, dt);
        Ok(StepOutcome {
            state,
            imu,
            termination: self.termination,
        })
    }

    /// Adds this step's true `[specific force, angular velocity, angular acceleration]`
    /// (body frame) to the running sums; at the end of an IMU period returns their mean
    /// with noise, keyed by the IMU sample's index so episodes replay bit for bit (at
    /// the physics rate the mean of one step is that step's value, unchanged).
    fn accumulate_imu(&mut self, time: f32, truth: [Vector; 3]) -> Option<ImuSample> {
        for (sum, v) in self.imu_sum.iter_mut().zip(truth) {
            *sum += v;
        }
        if !self.step_index.is_multiple_of(self.steps_per_imu) {
            return None;
        }
        let [f, w, a] = if self.steps_per_imu == 1 {
            self.imu_sum
        } else {
            self.imu_sum.map(|v| v / self.steps_per_imu as f32)
        };
        self.imu_sum = [Vector::ZERO; 3];
        let mean = ImuSample {
            time_secs: time,
            specific_force_in_body_mps2: arr3(f),
            angular_velocity_in_body_radps: arr3(w),
            angular_accel_in_body_radps2: arr3(a),
        };
        Some(
            self.imu_noise
                .measure(&mean, self.step_index / self.steps_per_imu),
        )
    }

    /// Controllers, wheel properties, vehicle update and one rapier step. False when
    /// the state is (or became) non-finite.
    fn advance(&mut self, steer_target: f32, speed_cmd: f32, dt: f32) -> bool {
        let p = self.config.vehicle;
        let body = &self.physics.bodies[self.chassis];
        if !(body.translation().is_finite()
            && body.linvel().is_finite()
            && body.angvel().is_finite()
            && body.rotation().is_finite())
        {
            return false;
        }
        let speed = (body.rotation().inverse() * body.linvel()).x;
        let pose = *body.position();

        let max_delta = p.steer_rate_radps * dt;
        self.steer_rad += (steer_target - self.steer_rad).clamp(-max_delta, max_delta);
        let (steer_left, steer_right) = p.ackermann_rad(self.steer_rad);

        let holding = speed_cmd.abs() < 0.05 && speed.abs() < 0.2;
        let accel = if holding {
            self.speed_controller.reset();
            0.0
        } else {
            self.speed_controller
                .accel_command(&p, speed_cmd, speed, dt)
        };
        let drive_force_per_wheel = accel * p.mass_kg / 4.0;
        let hold_brake_impulse = 0.25 * p.mass_kg * 9.81 * dt;

        let stiffness = p.rapier_suspension_stiffness();
        let damp_c = p.rapier_suspension_damping(p.suspension_damping_ratio_compression);
        let damp_r = p.rapier_suspension_damping(p.suspension_damping_ratio_rebound);
        let hardpoints = p.hardpoints_in_body_m();
        let corner = p.corner_rate_scales();
        for (i, wheel) in self.controller.wheels_mut().iter_mut().enumerate() {
            let hp = pose.transform_point(Vector::from_array(hardpoints[i]));
            let (wx, wy) = (hp.x, hp.y);
            let class_id = self.terrain.class_at(wx, wy);
            let class = &self.terrain.classes()[class_id as usize];
            self.wheel_class[i] = class_id;
            wheel.friction_slip = class.grip;
            wheel.side_friction_stiffness = class.side_friction_stiffness * self.side_gain_scale[i];
            // Compliant ground in series with the spring: softer and more damped.
            wheel.suspension_stiffness = corner[i] * stiffness * (1.0 - 0.5 * class.compliance);
            wheel.damping_compression = corner[i] * damp_c * (1.0 + 1.5 * class.compliance);
            wheel.damping_relaxation = corner[i] * damp_r * (1.0 + 1.5 * class.compliance);
            // Sub-grid roughness raises the effective ground under the tyre.
            wheel.suspension_rest_length =
                p.suspension_rest_length_m + self.terrain.micro_height_at(wx, wy);
            wheel.steering = match i {
                0 => steer_left,
                1 => steer_right,
                _ => 0.0,
            };
            if holding {
                wheel.engine_force = 0.0;
                wheel.brake = hold_brake_impulse;
            } else {
                wheel.engine_force = drive_force_per_wheel;
                wheel.brake = 0.0;
            }
        }

        let filter = QueryFilter::default().exclude_rigid_body(self.chassis);
        let queries = self.physics.broad_phase.as_query_pipeline_mut(
            self.physics.narrow_phase.query_dispatcher(),
            &mut self.physics.bodies,
            &mut self.physics.colliders,
            filter,
        );
        self.controller.update_vehicle(dt, queries);
        self.correct_roll_moment();
        self.physics.step();

        let body = &self.physics.bodies[self.chassis];
        self.physics.quarantine().is_empty()
            && body.translation().is_finite()
            && body.linvel().is_finite()
            && body.angvel().is_finite()
    }

    /// Rapier applies each lateral tyre impulse at `roll_influence = 0.1` of the way
    /// from the CoM height down to the contact, which removes most of the roll moment
    /// (Bullet's anti-rollover hack). Add the missing moment up to the configured
    /// `roll_influence` (1 = applied at the contact point, physical).
    fn correct_roll_moment(&mut self) {
        const RAPIER_ROLL_INFLUENCE: f32 = 0.1;
        let extra = self.config.vehicle.roll_influence - RAPIER_ROLL_INFLUENCE;
        if extra == 0.0 {
            return;
        }
        let body = &self.physics.bodies[self.chassis];
        let up = body.rotation() * Vector::Z;
        let com = body.center_of_mass();
        let mut torque = Vector::ZERO;
        for wheel in self.controller.wheels() {
            let info = wheel.raycast_info();
            if !info.is_in_contact || wheel.side_impulse == 0.0 {
                continue;
            }
            let n = info.contact_normal_ws;
            let axle = (wheel.axle() - n * wheel.axle().dot(n)).normalize_or_zero();
            let impulse = axle * wheel.side_impulse;
            let lever = up * (up.dot(info.contact_point_ws - com) * extra);
            torque += lever.cross(impulse);
        }
        if torque.is_finite() {
            self.physics.bodies[self.chassis].apply_torque_impulse(torque, true);
        }
    }

    fn measure_state(&self, time: f32, com_accel: Vector, angaccel_body: Vector) -> VehicleState {
        let body = &self.physics.bodies[self.chassis];
        let rot = *body.rotation();
        let (yaw, pitch, roll) = rot.to_euler(EulerRot::ZYX);
        let rot_inv = rot.inverse();
        VehicleState {
            time_secs: time,
            position_m: arr3(body.translation()),
            orientation_xyzw: rot.to_array(),
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            linvel_in_body_mps: arr3(rot_inv * body.linvel()),
            angvel_in_body_radps: arr3(rot_inv * body.angvel()),
            vertical_velocity_mps: body.linvel().z,
            vertical_accel_mps2: com_accel.z,
            roll_accel_radps2: angaccel_body.x,
            pitch_accel_radps2: angaccel_body.y,
            wheels_in_contact: self
                .controller
                .wheels()
                .iter()
                .filter(|w| w.raycast_info().is_in_contact)
                .count() as u8,
        }
    }

    fn update_termination(&mut self, speed_cmd: f32, dt: f32) {
        if self.termination.is_some() {
            return;
        }
        let s = &self.last_state;
        let limits = &self.config.limits;
        // Tilt from the body z axis: robust near gimbal lock, unlike Euler angles alone.
        let q = rapier3d::glamx::Quat::from_array(s.orientation_xyzw);
        let up = q * Vector::Z;
        let tilted = s.roll_rad.abs() > limits.max_tilt_rad
            || s.pitch_rad.abs() > limits.max_tilt_rad
            || up.z < limits.max_tilt_rad.cos();
        let speed = s.linvel_in_body_mps[0].abs();
        self.travel_m += s.linvel_in_body_mps[0].hypot(s.linvel_in_body_mps[1]) * dt;
        if speed_cmd.abs() > 2.0 * limits.stuck_speed_mps && speed < limits.stuck_speed_mps {
            self.stuck_secs += dt;
        } else {
            self.stuck_secs = 0.0;
        }
        let [x, y, _] = s.position_m;
        let off_map = !self.terrain.contains(x, y);
        let off_course = self
            .course
            .as_ref()
            .is_some_and(|c| c.distance_to_centreline_m(x, y) > c.half_width_m);
        let travel_m = self.travel_m;
        let at_goal = self.course.as_ref().is_some_and(|c| {
            travel_m >= c.goal_min_travel_m
                && ((x - c.goal_xy_m[0]).powi(2) + (y - c.goal_xy_m[1]).powi(2)).sqrt()
                    < c.goal_radius_m
        });
        self.termination = if tilted {
            Some(Termination::Rollover)
        } else if off_map || off_course {
            Some(Termination::OffCourse)
        } else if at_goal {
            Some(Termination::GoalReached)
        } else if self.stuck_secs >= limits.stuck_time_secs {
            Some(Termination::Stuck)
        } else {
            None
        };
    }

    /// Test hook: corrupts the chassis velocity to exercise the blow-up path.
    #[doc(hidden)]
    pub fn inject_non_finite_velocity_for_tests(&mut self) {
        self.physics.bodies[self.chassis].set_linvel(Vector::new(f32::NAN, 0.0, 0.0), true);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::CoreError;
    use crate::terrain::{
        Bump, BumpShape, ClassProperties, EnvironmentFamily, RoughPatchSpec, TerrainSpec,
    };

    #[test]
    fn a_truth_row_has_one_number_per_column_in_order() {
        let s = VehicleState {
            time_secs: 1.0,
            position_m: [2.0, 3.0, 4.0],
            orientation_xyzw: [0.0, 0.0, 0.6, 0.8],
            yaw_rad: 5.0,
            linvel_in_body_mps: [6.0, 7.0, 8.0],
            angvel_in_body_radps: [9.0, 10.0, 11.0],
            pitch_accel_radps2: 12.0,
            wheels_in_contact: 3,
            ..VehicleState::default()
        };
        let mut row = Vec::new();
        s.write_row(&mut row);
        assert_eq!(row.len(), VehicleState::COLUMNS.len());
        let at = |name: &str| {
            row[VehicleState::COLUMNS
                .iter()
                .position(|c| *c == name)
                .unwrap()]
        };
        assert_eq!(at("z_m"), 4.0);
        assert_eq!(at("qw"), 0.8);
        assert_eq!(at("yaw_rad"), 5.0);
        assert_eq!(at("vz_mps"), 8.0);
        assert_eq!(at("yaw_rate_radps"), 11.0);
        assert_eq!(at("pitch_accel_radps2"), 12.0);
        assert_eq!(at("wheels_in_contact"), 3.0);
    }

    fn flat_terrain(size_x: f32, size_y: f32) -> Arc<Terrain> {
        let spec = TerrainSpec {
            origin_xy_m: Some([-20.0, -size_y / 2.0]),
            ..TerrainSpec::flat([size_x, size_y], 0.2)
        };
        Arc::new(Terrain::generate(&spec, 0).unwrap())
    }

    fn ideal_config() -> SimConfig {
        SimConfig {
            imu: ImuConfig::ideal(),
            ..SimConfig::default()
        }
    }

    fn start(x: f32, speed_mps: f32) -> StartPose {
        StartPose {
            xy_m: [x, 0.0],
            yaw_rad: 0.0,
            speed_mps,
        }
    }

    fn run(world: &mut SimWorld, action: [f32; 2], secs: f32) -> Vec<StepOutcome> {
        let n = (secs * world.config().physics_rate_hz).round() as usize;
        (0..n).map(|_| world.step(action).unwrap()).collect()
    }

    #[test]
    fn at_rest_the_car_settles_at_its_rest_height_and_the_imu_reads_g() {
        let mut w = SimWorld::new(
            flat_terrain(60.0, 40.0),
            None,
            start(0.0, 0.0),
            ideal_config(),
            0,
        )
        .unwrap();
        let out = run(&mut w, [0.0, 0.0], 4.0);
        let last = out.last().unwrap();
        let p = w.config().vehicle;
        let z = last.state.position_m[2];
        assert!(
            (z - p.rest_cg_height_m).abs() < 0.01,
            "CoM height {z}, expected {}",
            p.rest_cg_height_m
        );
        let f = last.imu.unwrap().specific_force_in_body_mps2;
        assert!((f[2] - 9.81).abs() < 0.02, "IMU z {}", f[2]);
        assert!(f[0].abs() < 0.02 && f[1].abs() < 0.02, "IMU xy {f:?}");
        assert_eq!(last.state.wheels_in_contact, 4);
        assert!(last.state.linvel_in_body_mps[0].abs() < 0.01);
        for wheel in w.wheels() {
            let expected = p.suspension_rest_length_m - p.static_deflection_m();
            assert!((wheel.suspension_length_m - expected).abs() < 0.01);
        }
        assert_eq!(last.termination, None);
    }

    #[test]
    fn straight_driving_reaches_the_commanded_speed() {
        let mut w = SimWorld::new(
            flat_terrain(200.0, 40.0),
            None,
            start(-10.0, 0.0),
            ideal_config(),
            0,
        )
        .unwrap();
        let out = run(&mut w, [0.0, 8.33], 12.0);
        let tail = &out[out.len() - 200..];
        let mean_vx = tail
            .iter()
            .map(|o| o.state.linvel_in_body_mps[0])
            .sum::<f32>()
            / tail.len() as f32;
        assert!((mean_vx - 8.33).abs() < 0.1, "speed {mean_vx}");
        let last = out.last().unwrap().state;
        assert!(
            last.position_m[1].abs() < 0.1 && last.yaw_rad.abs() < 0.01,
            "{last:?}"
        );
        // The controller accelerates within its limit: about 2.1 s at 4 m/s^2 minimum.
        let t_reach = out
            .iter()
            .find(|o| o.state.linvel_in_body_mps[0] > 8.0)
            .unwrap()
            .state
            .time_secs;
        assert!(
            t_reach > 2.0 && t_reach < 8.0,
            "reached 8 m/s at {t_reach} s"
        );
    }

    #[test]
    fn steady_turning_radius_matches_the_kinematic_radius_at_low_speed() {
        // Tolerance: 5 % of the CoM-path radius sqrt(R^2 + b^2), R = L / tan(delta),
        // b = CoM ahead of the rear axle; tyre slip at 2 m/s is small.
        let mut w = SimWorld::new(
            flat_terrain(80.0, 80.0),
            None,
            start(0.0, 2.0),
            ideal_config(),
            0,
        )
        .unwrap();
        let steer = 0.2f32;
        let out = run(&mut w, [steer, 2.0], 15.0);
        let p = w.config().vehicle;
        let b = p.wheelbase_m - p.cg_to_front_axle_m;
        let r_kin = p.kinematic_radius_m(steer);
        let expected = (r_kin * r_kin + b * b).sqrt();
        let tail = &out[out.len() - 400..];
        let radius = tail
            .iter()
            .map(|o| {
                let v = o.state.linvel_in_body_mps;
                (v[0] * v[0] + v[1] * v[1]).sqrt() / o.state.angvel_in_body_radps[2]
            })
            .sum::<f32>()
            / tail.len() as f32;
        assert!(
            (radius - expected).abs() < 0.05 * expected,
            "radius {radius} m, kinematic {expected} m"
        );
    }

    fn bump_peak(speed: f32) -> f32 {
        let spec = TerrainSpec {
            origin_xy_m: Some([-20.0, -10.0]),
            bumps: vec![Bump {
                shape: BumpShape::SpeedBump {
                    height_m: 0.1,
                    length_m: 0.6,
                    width_m: 6.0,
                },
                center_xy_m: [10.0, 0.0],
                yaw_rad: 0.0,
            }],
            ..TerrainSpec::flat([60.0, 20.0], 0.05)
        };
        let terrain = Arc::new(Terrain::generate(&spec, 0).unwrap());
        let mut w = SimWorld::new(terrain, None, start(-5.0, speed), ideal_config(), 0).unwrap();
        let secs = 22.0 / speed;
        let out = run(&mut w, [0.0, speed], secs);
        out.iter()
            .filter(|o| o.state.position_m[0] > 5.0)
            .map(|o| (o.imu.unwrap().specific_force_in_body_mps2[2] - 9.81).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn a_bump_gives_a_z_acceleration_peak_that_grows_with_speed() {
        let slow = bump_peak(2.0);
        let mid = bump_peak(5.0);
        let fast = bump_peak(8.0);
        assert!(slow > 0.2, "the bump must be felt at 2 m/s: {slow}");
        assert!(
            mid > 1.2 * slow && fast > 1.2 * mid,
            "peaks {slow} {mid} {fast}"
        );
    }

    fn side_slope_world(slope_deg: f32, grip: f32) -> SimWorld {
        let (nx, ny) = (201, 101);
        let res = 0.2;
        let grade = slope_deg.to_radians().tan();
        let heights: Vec<f32> = (0..nx * ny)
            .map(|k| grade * ((k / nx) as f32 * res - 10.0))
            .collect();
        let class = ClassProperties {
            grip,
            ..ClassProperties::ideal()
        };
        let terrain = Terrain::from_grid(
            heights,
            vec![0; nx * ny],
            vec![class],
            (nx, ny),
            res,
            [-20.0, -10.0],
            0,
        )
        .unwrap();
        SimWorld::new(Arc::new(terrain), None, start(0.0, 0.0), ideal_config(), 0).unwrap()
    }

    #[test]
    fn a_decimated_imu_outputs_the_mean_of_its_physics_steps() {
        // The same drive with the IMU at 200 Hz and at 100 Hz (ideal sensor): each
        // 100 Hz sample is the mean of the two 200 Hz samples it spans, stamped at the
        // second; the physics is unchanged.
        let drive = |imu_rate_hz: f32| {
            let config = SimConfig {
                imu_rate_hz,
                ..ideal_config()
            };
            let mut w = SimWorld::new(
                flat_terrain(100.0, 40.0),
                None,
                start(-10.0, 2.0),
                config,
                0,
            )
            .unwrap();
            (0..400)
                .map(|k| w.step([0.3 * (k as f32 * 0.02).sin(), 6.0]).unwrap())
                .collect::<Vec<_>>()
        };
        let fast = drive(200.0);
        let slow = drive(100.0);
        assert!(fast.iter().all(|o| o.imu.is_some()));
        assert_eq!(slow.iter().filter(|o| o.imu.is_some()).count(), 200);
        for k in 0..400 {
            assert_eq!(fast[k].state, slow[k].state);
            assert_eq!(slow[k].imu.is_some(), k % 2 == 1);
            if let Some(s) = slow[k].imu {
                let (a, b) = (fast[k - 1].imu.unwrap(), fast[k].imu.unwrap());
                assert_eq!(s.time_secs, b.time_secs);
                for i in 0..3 {
                    let mean =
                        (a.specific_force_in_body_mps2[i] + b.specific_force_in_body_mps2[i]) / 2.0;
                    assert!((s.specific_force_in_body_mps2[i] - mean).abs() < 1e-4);
                    let mean = (a.angular_velocity_in_body_radps[i]
                        + b.angular_velocity_in_body_radps[i])
                        / 2.0;
                    assert!((s.angular_velocity_in_body_radps[i] - mean).abs() < 1e-6);
                }
            }
        }
        // Rates below 100 Hz, above the physics rate or not dividing it are errors
        // naming the field.
        for (rate, physics) in [
            (50.0, 200.0),
            (400.0, 200.0),
            (150.0, 200.0),
            (f32::NAN, 200.0),
        ] {
            let config = SimConfig {
                imu_rate_hz: rate,
                physics_rate_hz: physics,
                ..SimConfig::default()
            };
            match config.validate() {
                Err(Error::Core(CoreError::Value { name, .. }))
                | Err(Error::Core(CoreError::Config { name, .. })) => {
                    assert_eq!(name, "imu_rate_hz")
                }
                other => panic!("{rate} Hz: {other:?}"),
            }
        }
        let ok = SimConfig {
            imu_rate_hz: 100.0,
            physics_rate_hz: 500.0,
            ..SimConfig::default()
        };
        assert_eq!(ok.physics_steps_per_imu_sample().unwrap(), 5);
    }

    #[test]
    fn a_steep_side_slope_rolls_the_car_over_and_it_is_detected() {
        // Static tipping angle atan((track / 2) / h_cg) = 45 degrees for the default car.
        let mut w = side_slope_world(52.0, 1.6);
        let out = run(&mut w, [0.0, 0.0], 5.0);
        let rolled = out
            .iter()
            .position(|o| o.termination == Some(Termination::Rollover));
        assert!(
            rolled.is_some(),
            "no rollover; final roll {}",
            out.last().unwrap().state.roll_rad
        );
        // It really went over, not just across the threshold by the slope itself.
        let max_roll = out
            .iter()
            .map(|o| o.state.roll_rad.abs())
            .fold(0.0, f32::max);
        assert!(max_roll > 1.5, "max roll {max_roll}");

        // Without the roll-moment correction rapier's controller keeps the car upright
        // on the same slope: the correction is what makes rollover possible.
        let mut w = side_slope_world(52.0, 1.6);
        w.config.vehicle.roll_influence = 0.1;
        w.side_gain_scale = side_gain_scales(&w.config.vehicle);
        let out = run(&mut w, [0.0, 0.0], 5.0);
        assert!(out
            .iter()
            .all(|o| o.termination != Some(Termination::Rollover)));

        let mut w = side_slope_world(15.0, 1.6);
        let out = run(&mut w, [0.0, 0.0], 3.0);
        assert!(out.iter().all(|o| o.termination.is_none()));
        let roll = out.last().unwrap().state.roll_rad.abs();
        assert!(
            (roll - 15f32.to_radians()).abs() < 0.05,
            "roll on 15 deg slope {roll}"
        );
    }

    #[test]
    fn the_same_seed_gives_a_bit_identical_trajectory() {
        let spec = TerrainSpec {
            origin_xy_m: Some([-20.0, -15.0]),
            undulation_amplitude_m: 0.15,
            rough_patches: Some(RoughPatchSpec {
                count: 10,
                amplitude_range_m: [0.02, 0.06],
                wavelength_range_m: [0.4, 1.5],
                radius_range_m: [3.0, 6.0],
            }),
            family: EnvironmentFamily::Rough,
            num_classes: 3,
            class_override: None,
            class_region_size_m: 6.0,
            ..TerrainSpec::flat([80.0, 30.0], 0.1)
        };
        let episode = |seed: u64| {
            let terrain = Arc::new(Terrain::generate(&spec, seed).unwrap());
            let mut w = SimWorld::new(terrain, None, start(-10.0, 3.0), SimConfig::default(), seed)
                .unwrap();
            let mut trace = Vec::new();
            for k in 0..800 {
                let steer = 0.2 * (k as f32 * 0.01).sin();
                let o = w.step([steer, 6.0]).unwrap();
                trace.extend(o.state.position_m.map(f32::to_bits));
                trace.extend(o.state.orientation_xyzw.map(f32::to_bits));
                trace.extend(o.imu.unwrap().specific_force_in_body_mps2.map(f32::to_bits));
            }
            trace
        };
        let a = episode(11);
        assert_eq!(a, episode(11));
        assert_ne!(a, episode(12));
    }

    #[test]
    fn micro_roughness_shows_in_the_imu_z_acceleration() {
        let z_std = |micro: f32, compliance: f32| {
            let (nx, ny) = (401, 101);
            let class = ClassProperties {
                micro_roughness_m: micro,
                micro_wavelength_m: 0.3,
                compliance,
                ..ClassProperties::ideal()
            };
            let terrain = Terrain::from_grid(
                vec![0.0; nx * ny],
                vec![0; nx * ny],
                vec![class],
                (nx, ny),
                0.2,
                [-20.0, -10.0],
                4,
            )
            .unwrap();
            let mut w = SimWorld::new(
                Arc::new(terrain),
                None,
                start(-10.0, 6.0),
                ideal_config(),
                0,
            )
            .unwrap();
            let out = run(&mut w, [0.0, 6.0], 6.0);
            let zs: Vec<f32> = out[200..]
                .iter()
                .map(|o| o.imu.unwrap().specific_force_in_body_mps2[2])
                .collect();
            let mean = zs.iter().sum::<f32>() / zs.len() as f32;
            (zs.iter().map(|z| (z - mean).powi(2)).sum::<f32>() / zs.len() as f32).sqrt()
        };
        let smooth = z_std(0.0, 0.0);
        let rough = z_std(0.02, 0.0);
        let rough_soft = z_std(0.02, 0.5);
        assert!(
            rough > 5.0 * smooth.max(0.01),
            "smooth {smooth} rough {rough}"
        );
        assert!(
            rough_soft < rough,
            "compliance must soften: {rough_soft} vs {rough}"
        );
    }

    #[test]
    fn goal_and_off_course_are_detected() {
        let course = Course {
            centreline_xy_m: vec![[-15.0, 0.0], [60.0, 0.0]],
            half_width_m: 3.0,
            goal_xy_m: [30.0, 0.0],
            goal_radius_m: 2.0,
            goal_min_travel_m: 0.0,
        };
        let terrain = flat_terrain(100.0, 40.0);
        let mut w = SimWorld::new(
            terrain.clone(),
            Some(course.clone()),
            start(-10.0, 5.0),
            ideal_config(),
            0,
        )
        .unwrap();
        let out = run(&mut w, [0.0, 8.0], 8.0);
        assert!(out
            .iter()
            .any(|o| o.termination == Some(Termination::GoalReached)));
        let mut w =
            SimWorld::new(terrain, Some(course), start(-10.0, 3.0), ideal_config(), 0).unwrap();
        let out = run(&mut w, [0.5, 4.0], 8.0);
        assert_eq!(
            out.last().unwrap().termination,
            Some(Termination::OffCourse)
        );
    }

    #[test]
    fn a_car_that_cannot_move_is_stuck() {
        // A wall of a bank in front: the car pushes against it and stops.
        let spec = TerrainSpec {
            origin_xy_m: Some([-20.0, -10.0]),
            bumps: vec![Bump {
                shape: BumpShape::Ramp {
                    height_m: 3.0,
                    ramp_length_m: 0.4,
                    plateau_length_m: 4.0,
                    width_m: 20.0,
                },
                center_xy_m: [5.0, 0.0],
                yaw_rad: 0.0,
            }],
            ..TerrainSpec::flat([40.0, 20.0], 0.1)
        };
        let terrain = Arc::new(Terrain::generate(&spec, 0).unwrap());
        let mut w = SimWorld::new(terrain, None, start(-5.0, 0.0), ideal_config(), 0).unwrap();
        let out = run(&mut w, [0.0, 2.0], 12.0);
        assert_eq!(out.last().unwrap().termination, Some(Termination::Stuck));
    }

    #[test]
    fn bad_input_gives_errors_and_a_blow_up_is_flagged_not_panicked() {
        let terrain = flat_terrain(60.0, 40.0);
        let bad_rate = SimConfig {
            physics_rate_hz: 50.0,
            ..SimConfig::default()
        };
        assert!(matches!(
            SimWorld::new(terrain.clone(), None, start(0.0, 0.0), bad_rate, 0),
            Err(Error::Core(CoreError::Value { .. }))
        ));
        assert!(SimWorld::new(
            terrain.clone(),
            None,
            start(500.0, 0.0),
            SimConfig::default(),
            0
        )
        .is_err());
        let empty = Course {
            centreline_xy_m: vec![[0.0, 0.0]],
            half_width_m: 3.0,
            goal_xy_m: [1.0, 0.0],
            goal_radius_m: 1.0,
            goal_min_travel_m: 0.0,
        };
        assert!(SimWorld::new(
            terrain.clone(),
            Some(empty),
            start(0.0, 0.0),
            SimConfig::default(),
            0
        )
        .is_err());

        let mut w = SimWorld::new(terrain, None, start(0.0, 0.0), SimConfig::default(), 0).unwrap();
        assert!(matches!(
            w.step([f32::NAN, 1.0]),
            Err(Error::Core(CoreError::Value { .. }))
        ));
        // Out-of-range actions are clamped, not rejected.
        w.step([10.0, 1000.0]).unwrap();
        w.inject_non_finite_velocity_for_tests();
        let out = w.step([0.0, 1.0]).unwrap();
        assert_eq!(out.termination, Some(Termination::PhysicsBlowUp));
        assert!(matches!(w.step([0.0, 1.0]), Err(Error::Simulation { .. })));
    }
}
