//! Bindings of safenav-sim: `Terrain`, `Simulator`, `Lidar` and scenario files. Configs
//! and specs cross as dicts through their serde derives (pythonize; the Python
//! dataclasses' `to_dict()`), scenario TOML is read by the core, arrays come back as
//! numpy; every method that simulates or casts rays releases the GIL.

use std::sync::{Arc, OnceLock};

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyList, PyTuple};
use safenav_sim::imu::ImuSample;
use safenav_sim::lidar::{Lidar, LidarConfig, LidarSweep};
use safenav_sim::math::{Pose, Rotation, Vector};
use safenav_sim::raycast::TerrainRayCaster;
use safenav_sim::scenario::{self, CourseSpec, ScenarioSpec};
use safenav_sim::sim::{Simulator, SimulatorConfig};
use safenav_sim::terrain::{Bump, BumpShape, ClassProperties, Terrain, TerrainSpec};
use safenav_sim::world::{Course, StartPose, Termination, VehicleState};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::conv::f32_shaped;
use crate::errors::{config_error, IntoPyResult};

fn array2<'py>(py: Python<'py>, data: Vec<f32>, cols: usize) -> PyResult<Bound<'py, PyAny>> {
    let rows = data.len().checked_div(cols).unwrap_or(0);
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, cols])?
        .into_any())
}

// ---- dicts in and out ---------------------------------------------------------------

/// A config or spec from its dict form through its serde derive: missing fields keep
/// the defaults; an unknown field, a wrong type or a wrong length is a `ConfigError`
/// that names the field's path under `what` (`config.world.vehicle.mass_kg`; the bare
/// path when `what` is empty).
fn from_py<T: DeserializeOwned>(value: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let mut de = pythonize::Depythonizer::from_object(value);
    serde_path_to_error::deserialize(&mut de).map_err(|error| {
        let path = error.path().to_string();
        let name = match path.as_str() {
            "." if what.is_empty() => "scenario".to_owned(),
            "." => what.to_owned(),
            p if p.starts_with('[') || what.is_empty() => format!("{what}{p}"),
            p => format!("{what}.{p}"),
        };
        let message = error.into_inner().to_string();
        crate::errors::sim_to_py(safenav_sim::Error::config(&name, message))
    })
}

/// A config as Python data through its serde derive: arrays as lists (as TOML and JSON
/// read them), each float as the f64 of its f32's shortest decimal form (the
/// simulator's configs hold f32 only), so `0.1f32` reads `0.1` in Python, not
/// `0.10000000149011612`.
fn to_py_data<'py, T: Serialize + ?Sized>(
    py: Python<'py>,
    value: &T,
) -> PyResult<Bound<'py, PyAny>> {
    shortest_floats(&pythonize::pythonize(py, value)?)
}

/// An f32 as the f64 of its shortest decimal form, so `0.15f32` reads `0.15` in Python
/// (and in the TOML a scenario is saved as), not `0.15000000596046448`.
fn clean(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

fn shortest_floats<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    if let Ok(f) = obj.cast::<PyFloat>() {
        return Ok(PyFloat::new(py, clean(f.value() as f32)).into_any());
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let out = PyDict::new(py);
        for (k, v) in d.iter() {
            out.set_item(k, shortest_floats(&v)?)?;
        }
        return Ok(out.into_any());
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let items = obj
            .try_iter()?
            .map(|v| shortest_floats(&v?))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(PyList::new(py, items)?.into_any());
    }
    Ok(obj.clone())
}

fn parse_lidar(d: &Bound<'_, PyDict>) -> PyResult<LidarConfig> {
    let l: LidarConfig = from_py(d, "lidar")?;
    l.validate().into_py_result()?;
    Ok(l)
}

/// `SimulatorConfig` from its serde form, `{control_period_secs, lidar: {...} | None,
/// world: {physics_rate_hz, imu_rate_hz, solver_iterations, vehicle: {...}, imu: {...},
/// limits: {...}}}`; missing keys keep the defaults (the LiDAR is on unless `lidar`
/// is None).
fn parse_sim_config(d: &Bound<'_, PyDict>) -> PyResult<SimulatorConfig> {
    let c: SimulatorConfig = from_py(d, "config")?;
    c.validate().into_py_result()?;
    Ok(c)
}

/// A course's dict form (`CourseSpec`, the `[course]` table), checked.
fn parse_course(d: &Bound<'_, PyDict>) -> PyResult<Course> {
    let c: CourseSpec = from_py(d, "course")?;
    c.validate().into_py_result()?;
    Ok(c.course())
}

/// `SimulatorConfig::default()` in the form `Simulator(config=...)` takes: the one
/// definition of the simulator's defaults, which `safenav.sim.SimConfig` reads.
#[pyfunction]
pub fn default_sim_config(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    to_py_data(py, &SimulatorConfig::default())
}

/// `ClassProperties::ideal()` as a dict: the flat plane's rigid, grippy, smooth class.
#[pyfunction]
pub fn ideal_class(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    to_py_data(py, &ClassProperties::ideal())
}

/// The defaults of every key of a scenario file (`ScenarioSpec::new("", default
/// course)`), which `safenav.sim.scenarios`' dataclasses read.
#[pyfunction]
pub fn default_scenario(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    to_py_data(py, &ScenarioSpec::new("", CourseSpec::default()))
}

/// A scenario TOML's text, read and checked in the core (`ScenarioSpec::from_toml`),
/// as the dict that `spec_from_dict("scenario", ...)` returns; errors name
/// `source_name`, the key path and the line.
#[pyfunction]
#[pyo3(signature = (text, source_name))]
pub fn load_scenario<'py>(
    py: Python<'py>,
    text: &str,
    source_name: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let spec = py
        .detach(|| ScenarioSpec::from_toml(text, source_name))
        .into_py_result()?;
    to_py_data(py, &spec)
}

/// A spec from its dict form, checked, with every key filled in (the defaults) and
/// each value in its canonical type: `kind` is `"scenario"` (the scenario TOML
/// layout), `"terrain"`, `"course"`, `"start"` or `"bump"`. Errors name the key path.
#[pyfunction]
pub fn spec_from_dict<'py>(
    py: Python<'py>,
    kind: &str,
    data: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    match kind {
        "scenario" => {
            let spec: ScenarioSpec = from_py(data, "")?;
            spec.validate().into_py_result()?;
            to_py_data(py, &spec)
        }
        "terrain" => {
            let spec: TerrainSpec = from_py(data, "terrain")?;
            spec.validate()
                .map_err(|e| e.prefixed("terrain."))
                .into_py_result()?;
            to_py_data(py, &spec)
        }
        "course" => {
            let spec: CourseSpec = from_py(data, "course")?;
            spec.validate().into_py_result()?;
            to_py_data(py, &spec)
        }
        "start" => to_py_data(py, &from_py::<StartPose>(data, "start")?),
        "bump" => {
            let bump: Bump = from_py(data, "bump")?;
            bump.shape.validate().into_py_result()?;
            to_py_data(py, &bump)
        }
        other => Err(config_error(format!(
            "kind: expected one of scenario, terrain, course, start, bump, got {other:?}"
        ))),
    }
}

/// The terrain spec a scenario (dict form) generates: its terrain with the course's
/// banks as the corridor, as `Terrain` takes it.
#[pyfunction]
pub fn scenario_terrain<'py>(
    py: Python<'py>,
    data: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let spec: ScenarioSpec = from_py(data, "")?;
    to_py_data(py, &spec.terrain_spec())
}

// ---- conversions back -------------------------------------------------------------

fn pose7(p: &Pose) -> [f32; 7] {
    let t = p.translation;
    let q = p.rotation;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

fn termination_name(t: Option<Termination>) -> Option<&'static str> {
    t.map(|t| match t {
        Termination::Rollover => "rollover",
        Termination::Stuck => "stuck",
        Termination::OffCourse => "off_course",
        Termination::GoalReached => "goal_reached",
        Termination::PhysicsBlowUp => "physics_blow_up",
    })
}

/// A sweep ready to cross into Python: its points flattened and zero-padded to the
/// LiDAR's `channels * columns` rows (built with the GIL released), so the env's
/// fixed-shape observation is this one array and needs no copy on the Python side.
struct FlatSweep {
    points: Vec<f32>,
    count: usize,
    pose: [f32; 7],
    index: u64,
}

fn flatten_sweep(sweep: LidarSweep, rows: usize) -> FlatSweep {
    let count = sweep.points_in_sensor.len();
    let rows = rows.max(count);
    let mut points = Vec::with_capacity(rows * 4);
    points.extend(sweep.points_in_sensor.iter().flatten());
    points.resize(rows * 4, 0.0);
    FlatSweep {
        points,
        count,
        pose: pose7(&sweep.world_from_sensor),
        index: sweep.sweep_index,
    }
}

/// `(points (channels * columns, 4) float32, zero past count, world_from_sensor (7,)
/// [x, y, z, qx, qy, qz, qw], index, count)`.
type SweepTuple<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>, u64, usize);

fn sweep_tuple<'py>(py: Python<'py>, sweep: FlatSweep) -> PyResult<SweepTuple<'py>> {
    Ok((
        array2(py, sweep.points, 4)?,
        PyArray1::from_vec(py, sweep.pose.to_vec()).into_any(),
        sweep.index,
        sweep.count,
    ))
}

// ---- built-ins ---------------------------------------------------------------------

/// A built-in scenario (`safenav_sim::scenario`) as the dict that
/// `spec_from_dict("scenario", ...)` returns (the scenario TOML layout); the one
/// definition of the built-ins.
#[pyfunction]
pub fn builtin_scenario<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let spec = scenario::builtin(name)
        .and_then(|s| s.spec())
        .into_py_result()?;
    to_py_data(py, &spec)
}

// ---- classes ---------------------------------------------------------------------

#[pyclass(name = "Terrain", module = "safenav._core", frozen)]
pub struct PyTerrain {
    terrain: Arc<Terrain>,
    /// The LiDAR's caster over this terrain, built on the first `Lidar.sweep`: its
    /// block maxima and slope bound cost more than a sweep on large grids.
    caster: OnceLock<TerrainRayCaster>,
}

#[pymethods]
impl PyTerrain {
    /// Generates the terrain of `spec` (the `TerrainSpec`'s serde form, see
    /// `safenav.sim.TerrainSpec.to_dict`; missing keys keep the defaults).
    #[new]
    #[pyo3(signature = (spec, *, seed))]
    fn new(py: Python<'_>, spec: &Bound<'_, PyAny>, seed: u64) -> PyResult<Self> {
        let spec: TerrainSpec = from_py(spec, "terrain")?;
        let terrain = py
            .detach(|| Terrain::generate(&spec, seed))
            .into_py_result()?;
        Ok(Self {
            terrain: Arc::new(terrain),
            caster: OnceLock::new(),
        })
    }

    /// `(nx, ny)` grid nodes.
    #[getter]
    fn grid_shape_xy(&self) -> (usize, usize) {
        self.terrain.grid_shape_xy()
    }
    #[getter]
    fn resolution_m(&self) -> f32 {
        self.terrain.resolution_m()
    }
    /// World `(x, y)` of node (0, 0).
    #[getter]
    fn origin_xy_m(&self) -> (f32, f32) {
        let o = self.terrain.origin_xy_m();
        (o[0], o[1])
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.terrain.seed()
    }

    /// Heights, `(ny, nx)` float32; node `(iy, ix)` at `origin + (ix, iy) * res`.
    fn heights_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (nx, _) = self.terrain.grid_shape_xy();
        array2(py, self.terrain.heights_m().to_vec(), nx)
    }

    /// Class ids, `(ny, nx)` uint8, indices into `classes()`.
    fn class_ids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (nx, ny) = self.terrain.grid_shape_xy();
        Ok(PyArray1::from_vec(py, self.terrain.class_ids().to_vec())
            .reshape([ny, nx])?
            .into_any())
    }

    /// The hidden class properties, one dict per class.
    fn classes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py_data(py, self.terrain.classes())
    }

    /// Bilinear heights at world points `(N, 2)` -> `(N,)`.
    fn height_at<'py>(
        &self,
        py: Python<'py>,
        points_xy: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let (p, _) = f32_shaped(points_xy, "points_xy", &[None, Some(2)], "(N, 2)")?;
        let t = &self.terrain;
        let out = py.detach(|| {
            p.chunks_exact(2)
                .map(|q| t.height_at(q[0], q[1]))
                .collect::<Vec<f32>>()
        });
        Ok(PyArray1::from_vec(py, out))
    }
}

#[pyclass(name = "Simulator", module = "safenav._core")]
pub struct PySimulator {
    inner: Simulator,
}

impl PySimulator {
    /// Rows of a padded sweep: the LiDAR's `channels * columns` (0 without one).
    fn max_lidar_points(&self) -> usize {
        self.inner
            .lidar()
            .map_or(0, |l| l.config().channels * l.config().columns)
    }
}

#[pymethods]
impl PySimulator {
    #[new]
    #[pyo3(signature = (terrain, *, course, start, config, seed))]
    fn new(
        py: Python<'_>,
        terrain: &Bound<'_, PyTerrain>,
        course: Option<&Bound<'_, PyDict>>,
        start: &Bound<'_, PyDict>,
        config: &Bound<'_, PyDict>,
        seed: u64,
    ) -> PyResult<Self> {
        let course = course.map(parse_course).transpose()?;
        let start: StartPose = from_py(start, "start")?;
        let config = parse_sim_config(config)?;
        let terrain = terrain.get().terrain.clone();
        let inner = py
            .detach(|| Simulator::new(terrain, course, start, config, seed))
            .into_py_result()?;
        Ok(Self { inner })
    }

    /// A new episode on the same terrain with noise seed `seed`.
    fn reset(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.reset(seed)).into_py_result()
    }

    /// One control period under `action` `(2,)` `[steer_rad, speed_cmd_mps]`.
    ///
    /// Returns a dict: `state` (6,), `imu` (n, 10) (`ImuSample::COLUMNS`), `truth` (m, 22)
    /// (`VehicleState::COLUMNS`), `sweeps` (list of `(points (channels * columns, 4) zero past
    /// count, pose (7,), index, count)`),
    /// `termination` (str or None), `applied_action` (2,), `clamped` (bool),
    /// `time_secs`, `travel_m`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (a, _) = f32_shaped(
            action,
            "action",
            &[Some(2)],
            "(2,) [steer_rad, speed_cmd_mps]",
        )?;
        let action = [a[0], a[1]];
        let rows = self.max_lidar_points();
        let inner = &mut self.inner;
        let (out, imu, truth, flat_sweeps) = py
            .detach(|| {
                inner.step(action).map(|mut out| {
                    let mut imu = Vec::with_capacity(out.imu.len() * ImuSample::COLUMNS.len());
                    out.imu.iter().for_each(|s| s.write_row(&mut imu));
                    let mut truth =
                        Vec::with_capacity(out.states.len() * VehicleState::COLUMNS.len());
                    out.states.iter().for_each(|s| s.write_row(&mut truth));
                    let sweeps: Vec<FlatSweep> = std::mem::take(&mut out.sweeps)
                        .into_iter()
                        .map(|s| flatten_sweep(s, rows))
                        .collect();
                    (out, imu, truth, sweeps)
                })
            })
            .into_py_result()?;
        let d = PyDict::new(py);
        d.set_item(
            "state",
            PyArray1::from_vec(py, self.inner.world().state().planar().to_vec()),
        )?;
        d.set_item("imu", array2(py, imu, ImuSample::COLUMNS.len())?)?;
        d.set_item("truth", array2(py, truth, VehicleState::COLUMNS.len())?)?;
        let sweeps = PyList::empty(py);
        for s in flat_sweeps {
            sweeps.append(sweep_tuple(py, s)?)?;
        }
        d.set_item("sweeps", sweeps)?;
        d.set_item("termination", termination_name(out.termination))?;
        d.set_item(
            "applied_action",
            PyArray1::from_vec(py, out.applied_action.to_vec()),
        )?;
        d.set_item("clamped", out.clamped)?;
        d.set_item("time_secs", self.inner.world().time_secs())?;
        d.set_item("travel_m", self.inner.world().travel_m())?;
        Ok(d)
    }

    /// A sweep from the current pose, `(points (channels * columns, 4) zero past count,
    /// pose (7,), index, count)`, or None without a LiDAR.
    fn sweep_now<'py>(&self, py: Python<'py>) -> PyResult<Option<SweepTuple<'py>>> {
        let rows = self.max_lidar_points();
        let inner = &self.inner;
        match py.detach(|| inner.sweep_now().map(|s| flatten_sweep(s, rows))) {
            None => Ok(None),
            Some(s) => sweep_tuple(py, s).map(Some),
        }
    }

    /// The controller state `(6,)` `[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]`.
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_vec(py, self.inner.world().state().planar().to_vec())
    }

    /// Ground truth now, `(22,)` (`VehicleState::COLUMNS`).
    fn truth<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let mut row = Vec::with_capacity(VehicleState::COLUMNS.len());
        self.inner.world().state().write_row(&mut row);
        PyArray1::from_vec(py, row)
    }

    #[getter]
    fn time_secs(&self) -> f32 {
        self.inner.world().time_secs()
    }
    #[getter]
    fn travel_m(&self) -> f32 {
        self.inner.world().travel_m()
    }
    #[getter]
    fn termination(&self) -> Option<&'static str> {
        termination_name(self.inner.world().termination())
    }
    #[getter]
    fn physics_steps_per_control(&self) -> u64 {
        self.inner.physics_steps_per_control()
    }
    #[getter]
    fn physics_dt_secs(&self) -> f32 {
        self.inner.config().world.dt_secs()
    }
    /// IMU samples per control step (`control_period_secs * imu_rate_hz`).
    #[getter]
    fn imu_samples_per_control(&self) -> u64 {
        self.inner.imu_samples_per_control()
    }
    /// Time between IMU samples (`1 / imu_rate_hz`).
    #[getter]
    fn imu_dt_secs(&self) -> f32 {
        1.0 / self.inner.config().world.imu_rate_hz
    }
    #[getter]
    fn control_period_secs(&self) -> f32 {
        self.inner.config().control_period_secs
    }
    /// `(channels, columns)` of the LiDAR, or None.
    #[getter]
    fn lidar_shape(&self) -> Option<(usize, usize)> {
        self.inner
            .lidar()
            .map(|l| (l.config().channels, l.config().columns))
    }
    /// The action bounds `([steer_min, speed_min], [steer_max, speed_max])`.
    #[getter]
    fn action_bounds(&self) -> ([f32; 2], [f32; 2]) {
        let p = &self.inner.config().world.vehicle;
        (
            [-p.max_steer_rad, -p.max_reverse_speed_mps],
            [p.max_steer_rad, p.max_forward_speed_mps],
        )
    }

    /// Test hook: makes the next step blow up.
    fn _inject_blow_up_for_tests(&mut self) {
        self.inner.inject_non_finite_velocity_for_tests();
    }
}

#[pyclass(name = "Lidar", module = "safenav._core", frozen)]
pub struct PyLidar {
    lidar: Lidar,
}

#[pymethods]
impl PyLidar {
    /// An Ouster-like LiDAR from a dict of `LidarConfig` fields (missing = default).
    #[new]
    #[pyo3(signature = (config, *, seed))]
    fn new(config: &Bound<'_, PyDict>, seed: u64) -> PyResult<Self> {
        let lidar = Lidar::new(parse_lidar(config)?, seed).into_py_result()?;
        Ok(Self { lidar })
    }

    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.lidar.config().channels, self.lidar.config().columns)
    }
    #[getter]
    fn max_range_m(&self) -> f32 {
        self.lidar.config().max_range_m
    }
    #[getter]
    fn min_range_m(&self) -> f32 {
        self.lidar.config().min_range_m
    }

    /// Channel elevations `(channels,)`, radians, channel 0 on top.
    fn elevations_rad<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let c = self.lidar.config();
        PyArray1::from_vec(py, (0..c.channels).map(|k| c.elevation_rad(k)).collect())
    }

    /// Column azimuths `(columns,)`, radians counter-clockwise from sensor +x.
    fn azimuths_rad<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let c = self.lidar.config();
        PyArray1::from_vec(py, (0..c.columns).map(|k| c.azimuth_rad(k)).collect())
    }

    /// One sweep from `world_from_sensor` `(7,)` `[x, y, z, qx, qy, qz, qw]`:
    /// `(points (N, 4) [x, y, z, intensity] in the sensor frame, range image
    /// (channels, columns), 0 = no return)`.
    #[pyo3(signature = (terrain, world_from_sensor, *, sweep_index = 0))]
    fn sweep<'py>(
        &self,
        py: Python<'py>,
        terrain: &Bound<'py, PyTerrain>,
        world_from_sensor: &Bound<'py, PyAny>,
        sweep_index: u64,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (p, _) = f32_shaped(
            world_from_sensor,
            "world_from_sensor",
            &[Some(7)],
            "(7,) [x, y, z, qx, qy, qz, qw]",
        )?;
        crate::conv::ensure_finite(&p, "world_from_sensor")?;
        let norm = (p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6]).sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(crate::errors::value_error(format!(
                "world_from_sensor: the quaternion must be unit length, got norm {norm}"
            )));
        }
        let pose = Pose::from_parts(
            Vector::new(p[0], p[1], p[2]),
            Rotation::from_xyzw(p[3], p[4], p[5], p[6]).normalize(),
        );
        let terrain = terrain.get();
        let lidar = &self.lidar;
        let sweep = py.detach(|| {
            let caster = terrain
                .caster
                .get_or_init(|| TerrainRayCaster::new(terrain.terrain.clone()));
            lidar.sweep(caster, pose, sweep_index)
        });
        let columns = self.lidar.config().columns;
        let flat: Vec<f32> = sweep.points_in_sensor.into_iter().flatten().collect();
        Ok((
            array2(py, flat, 4)?,
            array2(py, sweep.range_image_m, columns)?,
        ))
    }
}

/// Half extents `(along the bump's local x, along its local y)` in metres of the
/// rectangle outside which a bump (a dict as in `terrain.bumps`) is zero.
#[pyfunction]
pub fn bump_half_extents_m(bump: &Bound<'_, PyAny>) -> PyResult<(f32, f32)> {
    let b: Bump = from_py(bump, "bump")?;
    b.shape.validate().into_py_result()?;
    let [along, across] = b.shape.half_extents_m();
    Ok((along, across))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("IMU_COLUMNS", ImuSample::COLUMNS.to_vec())?;
    m.add("TRUTH_COLUMNS", VehicleState::COLUMNS.to_vec())?;
    m.add("BUMP_SHAPES", BumpShape::NAMES.to_vec())?;
    m.add("SCENARIO_NAMES", scenario::NAMES.to_vec())?;
    m.add_class::<PyTerrain>()?;
    m.add_class::<PySimulator>()?;
    m.add_class::<PyLidar>()?;
    m.add_function(wrap_pyfunction!(builtin_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(default_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(load_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(spec_from_dict, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_terrain, m)?)?;
    m.add_function(wrap_pyfunction!(bump_half_extents_m, m)?)?;
    m.add_function(wrap_pyfunction!(default_sim_config, m)?)?;
    m.add_function(wrap_pyfunction!(ideal_class, m)?)?;
    Ok(())
}
