//! Bindings of safenav-sim: `Terrain`, `Simulator` and `Lidar`. Specs cross as dicts of
//! numbers (the Python dataclasses' `to_dict()`; configs through their serde derives),
//! arrays come back as numpy; every method that simulates or casts rays releases the GIL.

use std::sync::{Arc, OnceLock};

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyList, PyTuple};
use safenav_sim::imu::ImuSample;
use safenav_sim::lidar::{Lidar, LidarConfig, LidarSweep};
use safenav_sim::math::{Pose, Rotation, Vector};
use safenav_sim::raycast::TerrainRayCaster;
use safenav_sim::scenario;
use safenav_sim::sim::{Simulator, SimulatorConfig};
use safenav_sim::terrain::{
    Bump, BumpShape, ClassProperties, EnvironmentFamily, Terrain, TerrainSpec,
};
use safenav_sim::world::{Course, StartPose, Termination, VehicleState};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::conv::f32_shaped;
use crate::errors::{config_error, shape_error, IntoPyResult};

fn array2<'py>(py: Python<'py>, data: Vec<f32>, cols: usize) -> PyResult<Bound<'py, PyAny>> {
    let rows = data.len().checked_div(cols).unwrap_or(0);
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, cols])?
        .into_any())
}

// ---- dict reading -------------------------------------------------------------

/// A number or a flat sequence of numbers.
fn numbers(value: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f32>> {
    if let Ok(v) = value.extract::<f32>() {
        return Ok(vec![v]);
    }
    value.extract::<Vec<f32>>().map_err(|_| {
        shape_error(format!(
            "{name}: expected a number or a list of numbers, got {}",
            value
                .get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })
}

fn number(value: &Bound<'_, PyAny>, name: &str) -> PyResult<f32> {
    match numbers(value, name)?.as_slice() {
        [v] => Ok(*v),
        other => Err(shape_error(format!(
            "{name}: expected one number, got {} numbers",
            other.len()
        ))),
    }
}

fn pair(value: &Bound<'_, PyAny>, name: &str) -> PyResult<[f32; 2]> {
    let v = numbers(value, name)?;
    <[f32; 2]>::try_from(v.as_slice()).map_err(|_| {
        shape_error(format!(
            "{name}: expected 2 numbers, got {} numbers",
            v.len()
        ))
    })
}

fn points(value: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<[f32; 2]>> {
    let rows: Vec<Bound<'_, PyAny>> = value
        .try_iter()
        .map_err(|_| shape_error(format!("{name}: expected a list of [x, y] points")))?
        .collect::<PyResult<_>>()?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| pair(r, &format!("{name}[{i}]")))
        .collect()
}

fn dict<'py>(value: &Bound<'py, PyAny>, name: &str) -> PyResult<Bound<'py, PyDict>> {
    value
        .cast::<PyDict>()
        .cloned()
        .map_err(|_| config_error(format!("{name}: expected a dict")))
}

fn key_str(key: &Bound<'_, PyAny>, name: &str) -> PyResult<String> {
    key.extract()
        .map_err(|_| config_error(format!("{name}: keys must be str")))
}

/// A config from its dict form through its serde derive: missing fields keep the
/// defaults; an unknown field, a wrong type or a wrong length is a `ConfigError` that
/// names the field's path under `what` (`config.world.vehicle.mass_kg`).
fn from_py<T: DeserializeOwned>(value: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let mut de = pythonize::Depythonizer::from_object(value);
    serde_path_to_error::deserialize(&mut de).map_err(|error| {
        let path = error.path().to_string();
        let name = match path.as_str() {
            "." => what.to_owned(),
            p if p.starts_with('[') => format!("{what}{p}"),
            p => format!("{what}.{p}"),
        };
        let message = error.into_inner().to_string();
        crate::errors::to_py(safenav_sim::Error::config(&name, message))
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

fn unknown_key(what: &str, key: &str, known: &[&str]) -> PyErr {
    config_error(format!(
        "{what}: unknown key {key:?}; expected one of {known:?}"
    ))
}

fn parse_bump(value: &Bound<'_, PyAny>, label: &str) -> PyResult<Bump> {
    let d = dict(value, label)?;
    let mut shape_name: Option<String> = None;
    let mut center = None;
    let mut yaw = 0.0;
    let mut params: Vec<(String, f32)> = Vec::new();
    for (k, v) in d.iter() {
        let key = key_str(&k, label)?;
        match key.as_str() {
            "shape" => {
                shape_name = Some(
                    v.extract()
                        .map_err(|_| config_error(format!("{label}.shape: expected a str")))?,
                )
            }
            "center_xy_m" => center = Some(pair(&v, &format!("{label}.center_xy_m"))?),
            "yaw_rad" => yaw = number(&v, &format!("{label}.yaw_rad"))?,
            _ => params.push((key.clone(), number(&v, &format!("{label}.{key}"))?)),
        }
    }
    let shape_name =
        shape_name.ok_or_else(|| config_error(format!("{label}: missing key \"shape\"")))?;
    let center =
        center.ok_or_else(|| config_error(format!("{label}: missing key \"center_xy_m\"")))?;
    let shape = BumpShape::from_named(&shape_name, &params)
        .map_err(|e| crate::errors::to_py(prefix(e, label)))?;
    Ok(Bump {
        shape,
        center_xy_m: center,
        yaw_rad: yaw,
    })
}

/// Prefixes an error's name with where it came from.
fn prefix(error: safenav_sim::Error, label: &str) -> safenav_sim::Error {
    use safenav_sim::Error as E;
    match error {
        E::Value { name, message } => E::Value {
            name: format!("{label}: {name}"),
            message,
        },
        E::Config { name, message } => E::Config {
            name: format!("{label}: {name}"),
            message,
        },
        other => other,
    }
}

const TERRAIN_KEYS: [&str; 14] = [
    "size_xy_m",
    "resolution_m",
    "origin_xy_m",
    "undulation_amplitude_m",
    "undulation_wavelength_m",
    "slope_xy",
    "bumps",
    "rough_patches",
    "bank",
    "corridor",
    "family",
    "num_classes",
    "classes",
    "class_region_size_m",
];

/// A `TerrainSpec` from its dict form (keys as the Rust fields; `classes` is the
/// class override). Missing keys keep the flat plane's defaults.
pub fn parse_terrain_spec(d: &Bound<'_, PyDict>) -> PyResult<TerrainSpec> {
    let mut spec = TerrainSpec::flat([100.0, 100.0], 0.2);
    let mut origin_given = false;
    let mut classes_given = false;
    for (k, v) in d.iter() {
        let key = key_str(&k, "terrain")?;
        let n = format!("terrain.{key}");
        match key.as_str() {
            "size_xy_m" => spec.size_xy_m = pair(&v, &n)?,
            "resolution_m" => spec.resolution_m = number(&v, &n)?,
            "origin_xy_m" => {
                spec.origin_xy_m = pair(&v, &n)?;
                origin_given = true;
            }
            "undulation_amplitude_m" => spec.undulation_amplitude_m = number(&v, &n)?,
            "undulation_wavelength_m" => spec.undulation_wavelength_m = number(&v, &n)?,
            "slope_xy" => spec.slope_xy = pair(&v, &n)?,
            "bumps" => {
                let items: Vec<Bound<'_, PyAny>> = v
                    .try_iter()
                    .map_err(|_| config_error(format!("{n}: expected a list of dicts")))?
                    .collect::<PyResult<_>>()?;
                spec.bumps = items
                    .iter()
                    .enumerate()
                    .map(|(i, b)| parse_bump(b, &format!("terrain.bumps[{i}]")))
                    .collect::<PyResult<_>>()?;
            }
            "rough_patches" => spec.rough_patches = from_py(&v, &n)?,
            "bank" => spec.bank = from_py(&v, &n)?,
            "corridor" => spec.corridor = from_py(&v, &n)?,
            "family" => {
                let name: String = v
                    .extract()
                    .map_err(|_| config_error(format!("{n}: expected a str")))?;
                spec.family = EnvironmentFamily::from_name(&name).into_py_result()?;
            }
            "num_classes" => {
                spec.num_classes = v
                    .extract()
                    .map_err(|_| config_error(format!("{n}: expected a positive integer")))?
            }
            "classes" if v.is_none() => {
                spec.class_override = None;
                classes_given = true;
            }
            "classes" => {
                let items: Vec<Bound<'_, PyAny>> = v
                    .try_iter()
                    .map_err(|_| config_error(format!("{n}: expected a list of dicts")))?
                    .collect::<PyResult<_>>()?;
                let classes = items
                    .iter()
                    .enumerate()
                    .map(|(i, item)| from_py::<ClassProperties>(item, &format!("{n}[{i}]")))
                    .collect::<PyResult<_>>()?;
                spec.class_override = Some(classes);
                classes_given = true;
            }
            "class_region_size_m" => spec.class_region_size_m = number(&v, &n)?,
            _ => return Err(unknown_key("terrain", &key, &TERRAIN_KEYS)),
        }
    }
    if !origin_given {
        spec.origin_xy_m = [-spec.size_xy_m[0] / 2.0, -spec.size_xy_m[1] / 2.0];
    }
    if !classes_given && spec.num_classes != 1 {
        // The flat default's single ideal class does not fit other counts: draw them.
        spec.class_override = None;
    }
    Ok(spec)
}

fn parse_course(d: &Bound<'_, PyDict>) -> PyResult<Course> {
    let mut c = Course {
        centreline_xy_m: Vec::new(),
        half_width_m: 10.0,
        goal_xy_m: [0.0, 0.0],
        goal_radius_m: 3.0,
        goal_min_travel_m: 0.0,
    };
    let mut goal_given = false;
    for (k, v) in d.iter() {
        let key = key_str(&k, "course")?;
        let n = format!("course.{key}");
        match key.as_str() {
            "centreline_xy_m" => c.centreline_xy_m = points(&v, &n)?,
            "half_width_m" => c.half_width_m = number(&v, &n)?,
            "goal_xy_m" => {
                c.goal_xy_m = pair(&v, &n)?;
                goal_given = true;
            }
            "goal_radius_m" => c.goal_radius_m = number(&v, &n)?,
            "goal_min_travel_m" => c.goal_min_travel_m = number(&v, &n)?,
            _ => {
                return Err(unknown_key(
                    "course",
                    &key,
                    &[
                        "centreline_xy_m",
                        "half_width_m",
                        "goal_xy_m",
                        "goal_radius_m",
                        "goal_min_travel_m",
                    ],
                ))
            }
        }
    }
    if !goal_given {
        if let Some(last) = c.centreline_xy_m.last() {
            c.goal_xy_m = *last;
        }
    }
    c.validate().into_py_result()?;
    Ok(c)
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

// ---- specs back to dicts (the inverse of the parsers above) -------------------------

/// An f32 as the f64 of its shortest decimal form, so `0.15f32` reads `0.15` in Python
/// (and in the TOML a scenario is saved as), not `0.15000000596046448`.
fn clean(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

fn clean2(v: [f32; 2]) -> [f64; 2] {
    v.map(clean)
}

fn points_list(points: &[[f32; 2]]) -> Vec<[f64; 2]> {
    points.iter().map(|p| clean2(*p)).collect()
}

/// A `TerrainSpec` as `parse_terrain_spec` reads it, without its corridor (a
/// scenario's corridor is its course's banks).
fn terrain_spec_dict<'py>(py: Python<'py>, spec: &TerrainSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("size_xy_m", clean2(spec.size_xy_m))?;
    d.set_item("resolution_m", clean(spec.resolution_m))?;
    d.set_item("origin_xy_m", clean2(spec.origin_xy_m))?;
    d.set_item("undulation_amplitude_m", clean(spec.undulation_amplitude_m))?;
    d.set_item(
        "undulation_wavelength_m",
        clean(spec.undulation_wavelength_m),
    )?;
    d.set_item("slope_xy", clean2(spec.slope_xy))?;
    let bumps = PyList::empty(py);
    for b in &spec.bumps {
        let (shape, params) = b.shape.named();
        let bd = PyDict::new(py);
        bd.set_item("shape", shape)?;
        bd.set_item("center_xy_m", clean2(b.center_xy_m))?;
        bd.set_item("yaw_rad", clean(b.yaw_rad))?;
        for (name, v) in params {
            bd.set_item(name, clean(v))?;
        }
        bumps.append(bd)?;
    }
    d.set_item("bumps", bumps)?;
    d.set_item("rough_patches", to_py_data(py, &spec.rough_patches)?)?;
    d.set_item("bank", to_py_data(py, &spec.bank)?)?;
    d.set_item("family", spec.family.name())?;
    d.set_item("num_classes", spec.num_classes)?;
    d.set_item("classes", to_py_data(py, &spec.class_override)?)?;
    d.set_item("class_region_size_m", clean(spec.class_region_size_m))?;
    Ok(d)
}

/// A built-in scenario (`safenav_sim::scenario`) as the dict `SimScenario.from_dict`
/// reads (the scenario TOML layout); the one definition of the built-ins.
#[pyfunction]
pub fn builtin_scenario<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyDict>> {
    let s = scenario::builtin(name).into_py_result()?;
    if s.terrain.corridor.is_some() && s.course_banks().is_none() {
        return Err(config_error(format!(
            "scenario {name:?}: its corridor does not follow its course"
        )));
    }
    let d = PyDict::new(py);
    d.set_item("name", s.name)?;
    d.set_item("description", s.description)?;
    d.set_item("terrain_seed", s.terrain_seed.map_or(-1, |v| v as i64))?;
    d.set_item("max_episode_secs", clean(s.max_episode_secs))?;
    d.set_item("laps", s.laps)?;
    d.set_item("terrain", terrain_spec_dict(py, &s.terrain)?)?;
    let c = PyDict::new(py);
    c.set_item("centreline_xy_m", points_list(&s.course.centreline_xy_m))?;
    c.set_item("half_width_m", clean(s.course.half_width_m))?;
    c.set_item("goal_xy_m", clean2(s.course.goal_xy_m))?;
    c.set_item("goal_radius_m", clean(s.course.goal_radius_m))?;
    c.set_item("goal_min_travel_m", clean(s.course.goal_min_travel_m))?;
    let banks = s.course_banks();
    c.set_item("bank_width_m", banks.map(|b| clean(b.0)))?;
    c.set_item("bank_height_m", clean(banks.map_or(3.0, |b| b.1)))?;
    d.set_item("course", c)?;
    d.set_item("start", to_py_data(py, &s.start)?)?;
    d.set_item("vehicle", PyDict::new(py))?;
    Ok(d)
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
    /// Generates the terrain of `spec` (a dict, see `safenav.sim.TerrainSpec.to_dict`).
    #[new]
    #[pyo3(signature = (spec, *, seed))]
    fn new(py: Python<'_>, spec: &Bound<'_, PyDict>, seed: u64) -> PyResult<Self> {
        let spec = parse_terrain_spec(spec)?;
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

/// Checks a terrain spec, a vehicle override dict and a course without generating
/// anything (scenario loading); raises the matching `SafenavError`.
#[pyfunction]
#[pyo3(signature = (terrain, *, vehicle, course))]
pub fn validate_sim_spec(
    terrain: &Bound<'_, PyDict>,
    vehicle: &Bound<'_, PyDict>,
    course: Option<&Bound<'_, PyDict>>,
) -> PyResult<()> {
    parse_terrain_spec(terrain)?.validate().into_py_result()?;
    let v: safenav_sim::vehicle::VehicleParams = from_py(vehicle, "vehicle")?;
    v.validate().into_py_result()?;
    if let Some(c) = course {
        parse_course(c)?;
    }
    Ok(())
}

/// Half extents `(along the bump's local x, along its local y)` in metres of the
/// rectangle outside which a bump (a dict as in `terrain.bumps`) is zero.
#[pyfunction]
pub fn bump_half_extents_m(bump: &Bound<'_, PyAny>) -> PyResult<(f32, f32)> {
    let b = parse_bump(bump, "bump")?;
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
    m.add_function(wrap_pyfunction!(validate_sim_spec, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(bump_half_extents_m, m)?)?;
    m.add_function(wrap_pyfunction!(default_sim_config, m)?)?;
    m.add_function(wrap_pyfunction!(ideal_class, m)?)?;
    Ok(())
}
