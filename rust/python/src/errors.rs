//! The one mapping from the core's and the simulator's errors to the Python exception
//! tree in `safenav.errors`.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;
use safenav_core::Error;

fn exception_class<'py>(
    py: Python<'py>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
) -> Bound<'py, PyType> {
    cell.get_or_try_init(py, || -> PyResult<Py<PyType>> {
        let class = py.import("safenav.errors")?.getattr(name)?;
        Ok(class.cast_into::<PyType>()?.unbind())
    })
    .map(|c| c.bind(py).clone())
    .unwrap_or_else(|_| py.get_type::<PyValueError>())
}

static SHAPE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static VALUE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static CONFIG_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static SIMULATION_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

pub fn shape_error(message: String) -> PyErr {
    Python::attach(|py| PyErr::from_type(exception_class(py, &SHAPE_ERROR, "ShapeError"), message))
}

pub fn value_error(message: String) -> PyErr {
    Python::attach(|py| {
        PyErr::from_type(
            exception_class(py, &VALUE_ERROR, "InvalidValueError"),
            message,
        )
    })
}

pub fn config_error(message: String) -> PyErr {
    Python::attach(|py| {
        PyErr::from_type(exception_class(py, &CONFIG_ERROR, "ConfigError"), message)
    })
}

pub fn simulation_error(message: String) -> PyErr {
    Python::attach(|py| {
        PyErr::from_type(
            exception_class(py, &SIMULATION_ERROR, "SimulationError"),
            message,
        )
    })
}

/// Converts a core error into its `safenav.errors` class.
pub fn to_py(error: Error) -> PyErr {
    let message = error.to_string();
    match error {
        Error::Shape { .. } => shape_error(message),
        Error::Value { .. } => value_error(message),
        Error::Config { .. } => config_error(message),
    }
}

/// Converts a simulator error: the core's kinds as `to_py`, a blow-up as
/// `SimulationError`.
pub fn sim_to_py(error: safenav_sim::Error) -> PyErr {
    match error {
        safenav_sim::Error::Core(error) => to_py(error),
        safenav_sim::Error::Simulation { .. } => simulation_error(error.to_string()),
    }
}

pub trait IntoPyResult<T> {
    fn into_py_result(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for safenav_core::Result<T> {
    fn into_py_result(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

impl<T> IntoPyResult<T> for safenav_sim::Result<T> {
    fn into_py_result(self) -> PyResult<T> {
        self.map_err(sim_to_py)
    }
}
