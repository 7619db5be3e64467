//! `safenav._core`: thin PyO3 bindings of safenav-core. Each method converts and
//! checks its arrays, releases the GIL, calls the core and converts back.

mod conv;
mod errors;
mod perception;
mod sim;

use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArrayMethods, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use safenav_core::costmap::{self, Costmap};
use safenav_core::dynamics::{
    Activation, Dynamics, EnsembleLayer, EnsembleModel, EnsembleSpec, KinematicBicycle,
    Propagation, RolloutChunk, RolloutStart, ACTION_DIM, STATE_DIM,
};
use safenav_core::mppi::{self, Controller, ControllerConfig, CostWeights, Mode, ReferencePath};

use conv::{f32_array, f32_shaped};
use errors::{config_error, shape_error, IntoPyResult};

fn array2<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, cols])?
        .into_any())
}

fn array3<'py>(py: Python<'py>, data: Vec<f32>, shape: [usize; 3]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data).reshape(shape)?.into_any())
}

#[pyclass(name = "KinematicBicycle", module = "safenav._core", frozen)]
struct PyKinematicBicycle {
    model: Arc<KinematicBicycle>,
}

#[pymethods]
impl PyKinematicBicycle {
    #[new]
    #[pyo3(signature = (*, wheelbase_m, max_steer_rad, speed_time_constant_secs))]
    fn new(wheelbase_m: f32, max_steer_rad: f32, speed_time_constant_secs: f32) -> PyResult<Self> {
        let model = KinematicBicycle::new(wheelbase_m, max_steer_rad, speed_time_constant_secs)
            .into_py_result()?;
        Ok(Self {
            model: Arc::new(model),
        })
    }

    #[getter]
    fn wheelbase_m(&self) -> f32 {
        self.model.wheelbase_m
    }
    #[getter]
    fn max_steer_rad(&self) -> f32 {
        self.model.max_steer_rad
    }
    #[getter]
    fn speed_time_constant_secs(&self) -> f32 {
        self.model.speed_time_constant_secs
    }

    /// See `EnsembleDynamics.rollout`.
    #[pyo3(signature = (start_state, controls, *, dt_secs))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        start_state: &Bound<'py, PyAny>,
        controls: &Bound<'py, PyAny>,
        dt_secs: f32,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let empty = PyArray1::<f32>::zeros(py, [0], false).reshape([0, 0])?;
        rollout_py(
            py,
            self.model.as_ref(),
            start_state,
            empty.as_any(),
            empty.as_any(),
            controls,
            dt_secs,
        )
    }
}

fn parse_activation(name: &str) -> PyResult<Activation> {
    match name {
        "relu" => Ok(Activation::Relu),
        "silu" => Ok(Activation::Silu),
        "tanh" => Ok(Activation::Tanh),
        other => Err(config_error(format!(
            "activation: expected 'relu', 'silu' or 'tanh', got {other:?}"
        ))),
    }
}

fn parse_propagation(name: &str) -> PyResult<Propagation> {
    match name {
        "mean" => Ok(Propagation::Mean),
        "random_member_per_step" => Ok(Propagation::RandomMemberPerStep),
        "fixed_member_per_sample" => Ok(Propagation::FixedMemberPerSample),
        other => Err(config_error(format!(
            "propagation: expected 'mean', 'random_member_per_step' or 'fixed_member_per_sample', got {other:?}"
        ))),
    }
}

#[pyclass(name = "EnsembleDynamics", module = "safenav._core", frozen)]
struct PyEnsembleDynamics {
    model: Arc<EnsembleModel>,
}

#[pymethods]
impl PyEnsembleDynamics {
    #[new]
    #[pyo3(signature = (weights, biases, *, activation, history_steps, input_mean, input_std,
                        output_mean, output_std, log_std_min, log_std_max, propagation = "mean"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        weights: &Bound<'_, PyList>,
        biases: &Bound<'_, PyList>,
        activation: &str,
        history_steps: usize,
        input_mean: &Bound<'_, PyAny>,
        input_std: &Bound<'_, PyAny>,
        output_mean: &Bound<'_, PyAny>,
        output_std: &Bound<'_, PyAny>,
        log_std_min: f32,
        log_std_max: f32,
        propagation: &str,
    ) -> PyResult<Self> {
        if weights.len() != biases.len() || weights.is_empty() {
            return Err(shape_error(format!(
                "weights/biases: expected the same non-zero number of layers, got {} weights and {} biases",
                weights.len(),
                biases.len()
            )));
        }
        let mut layers = Vec::with_capacity(weights.len());
        let mut num_members = 0;
        for (i, (w, b)) in weights.iter().zip(biases.iter()).enumerate() {
            let (weight, shape) = f32_shaped(
                &w,
                &format!("weights[{i}]"),
                &[None, None, None],
                "(num_members, in_dim, out_dim)",
            )?;
            let (bias, bias_shape) = f32_shaped(
                &b,
                &format!("biases[{i}]"),
                &[None, None],
                "(num_members, out_dim)",
            )?;
            if bias_shape != [shape[0], shape[2]] {
                return Err(shape_error(format!(
                    "biases[{i}]: expected shape ({}, {}) to match weights[{i}] {shape:?}, got {bias_shape:?}",
                    shape[0], shape[2]
                )));
            }
            if i > 0 && shape[0] != num_members {
                return Err(shape_error(format!(
                    "weights[{i}]: expected {num_members} members like weights[0], got {}",
                    shape[0]
                )));
            }
            num_members = shape[0];
            layers.push(EnsembleLayer {
                in_dim: shape[1],
                out_dim: shape[2],
                weight,
                bias,
            });
        }
        let vector =
            |v: &Bound<'_, PyAny>, name: &str| f32_shaped(v, name, &[None], "(n,)").map(|(d, _)| d);
        let spec = EnsembleSpec {
            num_members,
            history_steps,
            activation: parse_activation(activation)?,
            input_mean: vector(input_mean, "input_mean")?,
            input_std: vector(input_std, "input_std")?,
            output_mean: vector(output_mean, "output_mean")?,
            output_std: vector(output_std, "output_std")?,
            log_std_min,
            log_std_max,
            propagation: parse_propagation(propagation)?,
        };
        let model = EnsembleModel::new(spec, layers).into_py_result()?;
        Ok(Self {
            model: Arc::new(model),
        })
    }

    #[getter]
    fn num_members(&self) -> usize {
        self.model.spec().num_members
    }
    #[getter]
    fn history_steps(&self) -> usize {
        self.model.spec().history_steps
    }
    #[getter]
    fn input_dim(&self) -> usize {
        self.model.layers()[0].in_dim
    }

    /// Every member on raw inputs `(batch, history_steps * 5)` -> next-velocity mean
    /// and std, each `(num_members, batch, 3)`.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        inputs: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let in_dim = self.input_dim();
        let expected = format!("(batch, {in_dim})");
        let (data, shape) = f32_shaped(inputs, "inputs", &[None, Some(in_dim)], &expected)?;
        let batch = shape[0];
        let members = self.num_members();
        let mut mean = vec![0.0; members * batch * 3];
        let mut std = vec![0.0; members * batch * 3];
        let model = &self.model;
        py.detach(|| model.forward(&data, batch, &mut mean, &mut std))
            .into_py_result()?;
        Ok((
            array3(py, mean, [members, batch, 3])?,
            array3(py, std, [members, batch, 3])?,
        ))
    }

    /// Rolls out `controls` `(num_samples, horizon, 2)` from `start_state` `(6,)` with
    /// history `past_states` `(P, 6)` and `past_actions` `(P, 2)`, oldest first.
    /// Returns states `(num_samples, horizon + 1, 6)` and disagreement
    /// `(num_samples, horizon)`.
    #[pyo3(signature = (start_state, past_states, past_actions, controls, *, dt_secs))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        start_state: &Bound<'py, PyAny>,
        past_states: &Bound<'py, PyAny>,
        past_actions: &Bound<'py, PyAny>,
        controls: &Bound<'py, PyAny>,
        dt_secs: f32,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        rollout_py(
            py,
            self.model.as_ref(),
            start_state,
            past_states,
            past_actions,
            controls,
            dt_secs,
        )
    }
}

/// Open-loop rollouts of any model from Python (tests, tools): one chunk, one call.
fn rollout_py<'py>(
    py: Python<'py>,
    model: &dyn Dynamics,
    start_state: &Bound<'py, PyAny>,
    past_states: &Bound<'py, PyAny>,
    past_actions: &Bound<'py, PyAny>,
    controls: &Bound<'py, PyAny>,
    dt_secs: f32,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (state, _) = f32_shaped(start_state, "start_state", &[Some(STATE_DIM)], "(6,)")?;
    conv::ensure_finite(&state, "start_state")?;
    let (past_s, ps_shape) = f32_shaped(past_states, "past_states", &[None, None], "(P, 6)")?;
    let (past_a, pa_shape) = f32_shaped(past_actions, "past_actions", &[None, None], "(P, 2)")?;
    let p = ps_shape[0];
    if (p > 0 && ps_shape[1] != STATE_DIM)
        || pa_shape[0] != p
        || (p > 0 && pa_shape[1] != ACTION_DIM)
    {
        return Err(shape_error(format!(
            "past_states/past_actions: expected (P, 6) and (P, 2), got {ps_shape:?} and {pa_shape:?}"
        )));
    }
    conv::ensure_finite(&past_s, "past_states")?;
    conv::ensure_finite(&past_a, "past_actions")?;
    let (u, shape) = f32_shaped(
        controls,
        "controls",
        &[None, None, Some(ACTION_DIM)],
        "(num_samples, horizon, 2)",
    )?;
    conv::ensure_finite(&u, "controls")?;
    safenav_core::error::ensure_positive("dt_secs", dt_secs).into_py_result()?;
    let (n, horizon) = (shape[0], shape[1]);
    if n == 0 || horizon == 0 {
        return Err(shape_error(format!(
            "controls: expected num_samples >= 1 and horizon >= 1, got {shape:?}"
        )));
    }
    let start = RolloutStart {
        state: state.try_into().expect("length checked"),
        past_states: past_s
            .chunks_exact(STATE_DIM)
            .map(|c| c.try_into().expect("exact"))
            .collect(),
        past_actions: past_a
            .chunks_exact(ACTION_DIM)
            .map(|c| c.try_into().expect("exact"))
            .collect(),
    };
    let (states, disagreement) = py.detach(|| {
        // Sample-major in, SoA for the core, sample-major out.
        let mut soa = vec![0.0; horizon * ACTION_DIM * n];
        for k in 0..n {
            for t in 0..horizon {
                for a in 0..ACTION_DIM {
                    soa[(t * ACTION_DIM + a) * n + k] = u[(k * horizon + t) * ACTION_DIM + a];
                }
            }
        }
        let mut states_soa = vec![0.0; (horizon + 1) * STATE_DIM * n];
        let mut d_soa = vec![0.0; horizon * n];
        let mut chunk = RolloutChunk {
            num_samples: n,
            horizon_steps: horizon,
            first_sample: 0,
            iteration: 0,
            seed: 0,
            controls: &soa,
            states: &mut states_soa,
            disagreement: &mut d_soa,
        };
        model.rollout(&start, dt_secs, &mut chunk);
        let mut states = vec![0.0; n * (horizon + 1) * STATE_DIM];
        for k in 0..n {
            for t in 0..=horizon {
                for s in 0..STATE_DIM {
                    states[(k * (horizon + 1) + t) * STATE_DIM + s] =
                        states_soa[(t * STATE_DIM + s) * n + k];
                }
            }
        }
        let mut disagreement = vec![0.0; n * horizon];
        for k in 0..n {
            for t in 0..horizon {
                disagreement[k * horizon + t] = d_soa[t * n + k];
            }
        }
        (states, disagreement)
    });
    Ok((
        array3(py, states, [n, horizon + 1, STATE_DIM])?,
        array2(py, disagreement, n, horizon)?,
    ))
}

#[pyclass(name = "Costmap", module = "safenav._core", frozen)]
struct PyCostmap {
    map: Costmap,
}

#[pymethods]
impl PyCostmap {
    #[new]
    #[pyo3(signature = (layers, *, resolution_m, origin_m, outside_value))]
    fn new(
        layers: &Bound<'_, PyDict>,
        resolution_m: f32,
        origin_m: (f32, f32),
        outside_value: f32,
    ) -> PyResult<Self> {
        if layers.is_empty() {
            return Err(config_error(format!(
                "layers: at least one layer of {:?} is required",
                costmap::LAYER_NAMES
            )));
        }
        let mut owned: Vec<(String, Vec<f32>)> = Vec::new();
        let mut dims: Option<Vec<usize>> = None;
        for (key, value) in layers.iter() {
            let name: String = key
                .extract()
                .map_err(|_| config_error("layers: keys must be layer names (str)".into()))?;
            costmap::layer_index(&name).into_py_result()?;
            let label = format!("layers[{name:?}]");
            let (data, shape) = f32_array(&value, &label, "(rows, cols)")?;
            if shape.len() != 2 {
                return Err(shape_error(format!(
                    "{label}: expected a 2-D (rows, cols) array, got shape {shape:?}"
                )));
            }
            if let Some(d) = &dims {
                if *d != shape {
                    return Err(shape_error(format!(
                        "{label}: expected shape {d:?} like the other layers, got {shape:?}"
                    )));
                }
            }
            dims = Some(shape);
            owned.push((name, data));
        }
        let dims = dims.unwrap_or_else(|| vec![0, 0]);
        let refs: Vec<(&str, &[f32])> = owned
            .iter()
            .map(|(n, d)| (n.as_str(), d.as_slice()))
            .collect();
        let map = Costmap::new(
            &refs,
            dims[0],
            dims[1],
            resolution_m,
            [origin_m.0, origin_m.1],
            outside_value,
        )
        .into_py_result()?;
        Ok(Self { map })
    }

    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.map.rows(), self.map.cols())
    }
    #[getter]
    fn resolution_m(&self) -> f32 {
        self.map.resolution_m()
    }
    #[getter]
    fn origin_m(&self) -> (f32, f32) {
        let o = self.map.origin_m();
        (o[0], o[1])
    }
    #[getter]
    fn outside_value(&self) -> f32 {
        self.map.outside_value()
    }
    #[getter]
    fn layer_names(&self) -> Vec<&'static str> {
        (0..costmap::NUM_LAYERS)
            .filter(|i| self.map.has_layer(*i))
            .map(|i| costmap::LAYER_NAMES[i])
            .collect()
    }

    /// One layer as a `(rows, cols)` copy.
    fn layer<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let index = costmap::layer_index(name).into_py_result()?;
        if !self.map.has_layer(index) {
            return Err(config_error(format!(
                "layer {name:?} is not in this map (it has {:?})",
                self.layer_names()
            )));
        }
        array2(py, self.map.layer(index), self.map.rows(), self.map.cols())
    }

    /// Bilinear samples at world points `(N, 2)` -> `(N, num_layers)` in `layer_names` order.
    fn sample<'py>(
        &self,
        py: Python<'py>,
        points_xy: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (points, shape) = f32_shaped(points_xy, "points_xy", &[None, Some(2)], "(N, 2)")?;
        // A NaN point has no cell; the core reads it as outside the map, which is
        // right for a rollout but hides a caller's bug.
        conv::ensure_finite(&points, "points_xy")?;
        let present: Vec<usize> = (0..costmap::NUM_LAYERS)
            .filter(|i| self.map.has_layer(*i))
            .collect();
        let map = &self.map;
        let out = py.detach(|| {
            let mut out = Vec::with_capacity(shape[0] * present.len());
            for p in points.chunks_exact(2) {
                let s = map.sample(p[0], p[1]);
                out.extend(present.iter().map(|i| s[*i]));
            }
            out
        });
        array2(py, out, shape[0], present.len())
    }
}

fn item<'py>(dict: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    dict.get_item(key)?
        .ok_or_else(|| config_error(format!("config: missing key {key:?}")))
}

/// `get!(dict, "key", T)`: a typed config value, or a ConfigError naming the key.
macro_rules! get {
    ($dict:expr, $key:literal, $t:ty) => {
        item($dict, $key)?.extract::<$t>().map_err(|e| {
            let e: PyErr = e.into();
            config_error(format!("config.{}: {e}", $key))
        })?
    };
}

fn parse_config(dict: &Bound<'_, PyDict>) -> PyResult<ControllerConfig> {
    let weights: Bound<'_, PyDict> = get!(dict, "weights", Bound<'_, PyDict>);
    let mode: String = get!(dict, "mode", String);
    let mode = match mode.as_str() {
        "deploy" => Mode::Deploy,
        "explore" => Mode::Explore,
        other => {
            return Err(config_error(format!(
                "mode: expected 'deploy' or 'explore', got {other:?}"
            )))
        }
    };
    let footprint: Vec<(f32, f32)> = get!(dict, "footprint_m", Vec<(f32, f32)>);
    Ok(ControllerConfig {
        num_samples: get!(dict, "num_samples", usize),
        horizon_steps: get!(dict, "horizon_steps", usize),
        dt_secs: get!(dict, "dt_secs", f32),
        seed: get!(dict, "seed", u64),
        temperature: get!(dict, "temperature", f32),
        noise_std: <[f32; 2]>::from(get!(dict, "noise_std", (f32, f32))),
        action_min: <[f32; 2]>::from(get!(dict, "action_min", (f32, f32))),
        action_max: <[f32; 2]>::from(get!(dict, "action_max", (f32, f32))),
        action_rate_max: <[f32; 2]>::from(get!(dict, "action_rate_max", (f32, f32))),
        pure_noise_fraction: get!(dict, "pure_noise_fraction", f32),
        smoothing: get!(dict, "smoothing", bool),
        num_threads: get!(dict, "num_threads", Option<usize>),
        mode,
        footprint_m: footprint.into_iter().map(|(x, y)| [x, y]).collect(),
        max_costmap_age_secs: get!(dict, "max_costmap_age_secs", Option<f32>),
        weights: CostWeights {
            track: get!(&weights, "track", f32),
            track_lethal: get!(&weights, "track_lethal", Option<f32>),
            stable: get!(&weights, "stable", f32),
            stable_std: get!(&weights, "stable_std", f32),
            speed: get!(&weights, "speed", f32),
            target_speed_mps: get!(&weights, "target_speed_mps", f32),
            control: <[f32; 2]>::from(get!(&weights, "control", (f32, f32))),
            noise: get!(&weights, "noise", f32),
            disagreement: get!(&weights, "disagreement", f32),
            disagreement_reject: get!(&weights, "disagreement_reject", Option<f32>),
            path: get!(&weights, "path", f32),
            progress: get!(&weights, "progress", f32),
            terminal: get!(&weights, "terminal", f32),
        },
    })
}

/// What a `Controller` guards: the core controller and its last result.
struct ControllerState {
    inner: Controller,
    last: Option<mppi::CommandInfo>,
}

/// Frozen, with its state behind a mutex, so calls from several Python threads
/// serialise: `command` holds the lock with the GIL released, and every other
/// method takes the lock with the GIL released too, so a thread waiting for a
/// running command never holds the GIL the command needs to return (a `RefCell`
/// borrow here raised "Already mutably borrowed" instead).
#[pyclass(name = "Controller", module = "safenav._core", frozen)]
struct PyController {
    state: Mutex<ControllerState>,
}

impl PyController {
    /// Runs `f` on the state under the lock, the GIL released while waiting and
    /// working. A panic inside the core is a bug, not a state to refuse forever, so a
    /// poisoned lock is taken as it is.
    fn with<R: Send>(&self, py: Python<'_>, f: impl FnOnce(&mut ControllerState) -> R + Send) -> R {
        py.detach(|| {
            let mut guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
            f(&mut guard)
        })
    }
}

#[pymethods]
impl PyController {
    #[new]
    fn new(dynamics: &Bound<'_, PyAny>, config: &Bound<'_, PyDict>) -> PyResult<Self> {
        let config = parse_config(config)?;
        let model: Arc<dyn Dynamics> = if let Ok(k) = dynamics.cast::<PyKinematicBicycle>() {
            k.get().model.clone()
        } else if let Ok(e) = dynamics.cast::<PyEnsembleDynamics>() {
            e.get().model.clone()
        } else {
            return Err(config_error(format!(
                "dynamics: expected a KinematicBicycle or EnsembleDynamics, got {}",
                dynamics.get_type().name()?
            )));
        };
        let inner = Controller::new(model, config).into_py_result()?;
        Ok(Self {
            state: Mutex::new(ControllerState { inner, last: None }),
        })
    }

    #[getter]
    fn num_threads(&self, py: Python<'_>) -> usize {
        self.with(py, |s| s.inner.num_threads())
    }

    #[getter]
    fn iteration(&self, py: Python<'_>) -> u64 {
        self.with(py, |s| s.inner.iteration())
    }

    /// Seconds of controller time since the costmap was set.
    #[getter]
    fn costmap_age_secs(&self, py: Python<'_>) -> f32 {
        self.with(py, |s| s.inner.costmap_age_secs())
    }

    /// Replaces the costmap, reusing the controller's buffer.
    fn set_costmap(&self, py: Python<'_>, costmap: &Bound<'_, PyCostmap>) {
        let map = &costmap.get().map;
        self.with(py, |s| s.inner.costmap_mut().clone_from(map));
    }

    fn clear_costmap(&self, py: Python<'_>) {
        self.with(py, |s| s.inner.set_costmap(Costmap::default()));
    }

    #[pyo3(signature = (waypoints_xy))]
    fn set_reference_path(
        &self,
        py: Python<'_>,
        waypoints_xy: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let path = match waypoints_xy {
            None => None,
            Some(w) => {
                let (data, _) = f32_shaped(w, "waypoints_xy", &[None, Some(2)], "(N, 2)")?;
                let points: Vec<[f32; 2]> = data.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
                Some(ReferencePath::new(&points).into_py_result()?)
            }
        };
        self.with(py, |s| s.inner.set_reference_path(path));
        Ok(())
    }

    fn reset(&self, py: Python<'_>) {
        self.with(py, |s| {
            s.inner.reset();
            s.last = None;
        });
    }

    /// One MPPI iteration; returns `[steer_rad, speed_cmd_mps]` as a `(2,)` array.
    fn command<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let (state, _) = f32_shaped(
            state,
            "state",
            &[Some(STATE_DIM)],
            "(6,) [x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]",
        )?;
        let command = self
            .with(py, |s| {
                let info = s.inner.command(&state)?;
                let command = info.command;
                s.last = Some(info);
                Ok::<_, safenav_core::Error>(command)
            })
            .into_py_result()?;
        Ok(command.to_pyarray(py))
    }

    /// The last command's result as a dict (None before the first command).
    fn last_info<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(info) = self.with(py, |s| s.last.clone()) else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        let horizon = info.optimal_controls.len();
        d.set_item("iteration", info.iteration)?;
        d.set_item("command", info.command.to_pyarray(py))?;
        d.set_item("feasible", info.feasible)?;
        d.set_item("fallback", info.fallback.map(mppi::Fallback::name))?;
        d.set_item("path_remaining_m", info.path_remaining_m)?;
        d.set_item("num_feasible", info.num_feasible)?;
        d.set_item(
            "optimal_controls",
            array2(py, info.optimal_controls.concat(), horizon, ACTION_DIM)?,
        )?;
        d.set_item(
            "optimal_trajectory",
            array2(py, info.optimal_trajectory.concat(), horizon + 1, STATE_DIM)?,
        )?;
        d.set_item(
            "optimal_disagreement",
            info.optimal_disagreement.to_pyarray(py),
        )?;
        d.set_item("effective_sample_size", info.effective_sample_size)?;
        d.set_item("min_cost", info.min_cost)?;
        d.set_item("mean_cost", info.mean_cost)?;
        d.set_item("free_energy", info.free_energy)?;
        let terms = PyDict::new(py);
        for (name, value) in mppi::TERM_NAMES.iter().zip(info.term_costs) {
            terms.set_item(name, value)?;
        }
        d.set_item("term_costs", terms)?;
        let t = &info.timings;
        let timings = PyDict::new(py);
        timings.set_item("sampling_secs", t.sampling_secs)?;
        timings.set_item("rollout_secs", t.rollout_secs)?;
        timings.set_item("cost_secs", t.cost_secs)?;
        timings.set_item("update_secs", t.update_secs)?;
        timings.set_item("total_secs", t.total_secs)?;
        d.set_item("timings", timings)?;
        Ok(Some(d))
    }

    /// MPPI weights `(num_samples,)` and costs `(num_samples,)` of the last command.
    fn weights_and_costs<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (weights, costs) = self.with(py, |s| {
            (s.inner.weights().to_vec(), s.inner.costs().to_vec())
        });
        (
            PyArray1::from_vec(py, weights),
            PyArray1::from_vec(py, costs),
        )
    }

    /// The first `max_samples` rollouts of the last command: states
    /// `(m, horizon + 1, 6)` and controls `(m, horizon, 2)`.
    fn sampled_rollouts<'py>(
        &self,
        py: Python<'py>,
        max_samples: usize,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (horizon, (m, states, controls)) = self.with(py, |s| {
            (
                s.inner.config().horizon_steps,
                s.inner.sampled_rollouts(max_samples),
            )
        });
        Ok((
            array3(py, states, [m, horizon + 1, STATE_DIM])?,
            array3(py, controls, [m, horizon, ACTION_DIM])?,
        ))
    }
}

/// `ControllerConfig::default()` as the nested dict `Controller` parses: the single
/// source of the defaults the Python dataclasses show.
#[pyfunction]
fn default_config(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    // f32 values as their shortest decimal, so Python shows 0.1 rather than 0.10000000149.
    let f = |v: f32| -> f64 { v.to_string().parse().unwrap_or(v as f64) };
    let pair = |a: [f32; 2]| (f(a[0]), f(a[1]));
    let c = ControllerConfig::default();
    let w = &c.weights;
    let weights = PyDict::new(py);
    weights.set_item("track", f(w.track))?;
    weights.set_item("track_lethal", w.track_lethal.map(f))?;
    weights.set_item("stable", f(w.stable))?;
    weights.set_item("stable_std", f(w.stable_std))?;
    weights.set_item("speed", f(w.speed))?;
    weights.set_item("target_speed_mps", f(w.target_speed_mps))?;
    weights.set_item("control", (f(w.control[0]), f(w.control[1])))?;
    weights.set_item("noise", f(w.noise))?;
    weights.set_item("disagreement", f(w.disagreement))?;
    weights.set_item("disagreement_reject", w.disagreement_reject.map(f))?;
    weights.set_item("path", f(w.path))?;
    weights.set_item("progress", f(w.progress))?;
    weights.set_item("terminal", f(w.terminal))?;
    let d = PyDict::new(py);
    d.set_item("num_samples", c.num_samples)?;
    d.set_item("horizon_steps", c.horizon_steps)?;
    d.set_item("dt_secs", f(c.dt_secs))?;
    d.set_item("seed", c.seed)?;
    d.set_item("temperature", f(c.temperature))?;
    d.set_item("noise_std", pair(c.noise_std))?;
    d.set_item("action_min", pair(c.action_min))?;
    d.set_item("action_max", pair(c.action_max))?;
    d.set_item("action_rate_max", pair(c.action_rate_max))?;
    d.set_item("pure_noise_fraction", f(c.pure_noise_fraction))?;
    d.set_item("smoothing", c.smoothing)?;
    d.set_item("num_threads", c.num_threads)?;
    let mode = match c.mode {
        Mode::Deploy => "deploy",
        Mode::Explore => "explore",
    };
    d.set_item("mode", mode)?;
    let footprint: Vec<(f64, f64)> = c.footprint_m.iter().map(|p| pair(*p)).collect();
    d.set_item("footprint_m", footprint)?;
    d.set_item("max_costmap_age_secs", c.max_costmap_age_secs.map(f))?;
    d.set_item("weights", weights)?;
    Ok(d)
}

/// Closed-form Jensen-Renyi divergence: `means`, `variances` `(E, N, d)` -> `(N,)`.
#[pyfunction]
fn jensen_renyi_divergence<'py>(
    py: Python<'py>,
    means: &Bound<'py, PyAny>,
    variances: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let (m, m_shape) = f32_shaped(
        means,
        "means",
        &[None, None, None],
        "(num_members, num_points, dim)",
    )?;
    let (v, v_shape) = f32_shaped(
        variances,
        "variances",
        &[None, None, None],
        "(num_members, num_points, dim)",
    )?;
    if m_shape != v_shape {
        return Err(shape_error(format!(
            "variances: expected the shape of means {m_shape:?}, got {v_shape:?}"
        )));
    }
    let (e, n, d) = (m_shape[0], m_shape[1], m_shape[2]);
    safenav_core::jrd::check_dims(e, d).into_py_result()?;
    let mut out = vec![0.0; n];
    py.detach(|| safenav_core::jrd::jensen_renyi_divergence(&m, &v, e, n, d, &mut out))
        .into_py_result()?;
    Ok(PyArray1::from_vec(py, out))
}

/// The CPU path the core's kernels take in this process (`SAFENAV_SIMD`): `"avx512"`,
/// `"avx2"` or `"portable"`.
#[pyfunction]
fn simd_path() -> &'static str {
    safenav_core::simd::selection().path.name()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("TERM_NAMES", mppi::TERM_NAMES.to_vec())?;
    m.add("LAYER_NAMES", costmap::LAYER_NAMES.to_vec())?;
    m.add("CHUNK_SAMPLES", mppi::CHUNK_SAMPLES)?;
    m.add_class::<PyKinematicBicycle>()?;
    m.add_class::<PyEnsembleDynamics>()?;
    m.add_class::<PyCostmap>()?;
    m.add_class::<PyController>()?;
    m.add_function(wrap_pyfunction!(jensen_renyi_divergence, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(simd_path, m)?)?;
    sim::register(m)?;
    m.add_function(wrap_pyfunction!(perception::pillarize, m)?)?;
    m.add(
        "PILLAR_FEATURE_NAMES",
        safenav_core::pillars::FEATURE_NAMES.to_vec(),
    )?;
    Ok(())
}
