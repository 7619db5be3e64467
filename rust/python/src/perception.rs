//! Bindings of `safenav_core::pillars`: one sweep in (read in place, no copy), the
//! pillarised arrays out as numpy arrays that own the core's buffers.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use safenav_core::pillars::{self, PillarConfig, NUM_FEATURES, POINT_DIM};

use crate::errors::{shape_error, value_error, IntoPyResult};

/// Pillarises `points` `(N, 4)` float32 `[x_m, y_m, z_m, intensity]` (sensor frame).
/// See `safenav.perception.pillarize` for the returned keys.
#[pyfunction]
#[pyo3(signature = (points, *, x_range_m, y_range_m, z_range_m, resolution_m,
                    max_points_per_pillar = None))]
pub fn pillarize<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    x_range_m: (f32, f32),
    y_range_m: (f32, f32),
    z_range_m: (f32, f32),
    resolution_m: f32,
    max_points_per_pillar: Option<i64>,
) -> PyResult<Bound<'py, PyDict>> {
    let expected = "a float32 C-contiguous numpy array (N, 4) [x_m, y_m, z_m, intensity]";
    let array = points.cast::<PyArray2<f32>>().map_err(|_| {
        let got = match points
            .getattr("dtype")
            .and_then(|d| d.str().map(|s| s.to_string()))
        {
            Ok(dtype) => format!("{}-D array of dtype {dtype}", dim(points)),
            Err(_) => points
                .get_type()
                .name()
                .map_or_else(|_| "?".to_owned(), |n| n.to_string()),
        };
        shape_error(format!("points: expected {expected}, got {got}"))
    })?;
    let readonly = array
        .try_readonly()
        .map_err(|e| shape_error(format!("points: {e}")))?;
    let shape = readonly.shape();
    if shape[1] != POINT_DIM {
        return Err(shape_error(format!(
            "points: expected shape (N, 4), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    let data = readonly
        .as_slice()
        .map_err(|_| shape_error(format!("points: expected {expected}, got a strided view")))?;
    let cap = match max_points_per_pillar {
        None => None,
        Some(n) if (1..=i64::from(u32::MAX)).contains(&n) => Some(n as u32),
        Some(n) => {
            return Err(value_error(format!(
                "max_points_per_pillar: must be >= 1 (or None for no cap), got {n}"
            )))
        }
    };
    let config = PillarConfig {
        x_range_m: [x_range_m.0, x_range_m.1],
        y_range_m: [y_range_m.0, y_range_m.1],
        z_range_m: [z_range_m.0, z_range_m.1],
        resolution_m,
        max_points_per_pillar: cap,
    };
    let result = py
        .detach(|| pillars::pillarize(data, &config))
        .into_py_result()?;
    let grid = result.grid.map_or((0, 0), |g| (g.rows, g.cols));
    let (num_kept, num_pillars) = (result.stats.num_kept, result.num_pillars());
    let d = PyDict::new(py);
    d.set_item(
        "point_features",
        PyArray1::from_vec(py, result.point_features).reshape([num_kept, NUM_FEATURES])?,
    )?;
    d.set_item("point_pillar", PyArray1::from_vec(py, result.point_pillar))?;
    d.set_item("point_index", PyArray1::from_vec(py, result.point_index))?;
    d.set_item(
        "pillar_coords",
        PyArray1::from_vec(py, result.pillar_coords).reshape([num_pillars, 2])?,
    )?;
    d.set_item(
        "pillar_num_points",
        PyArray1::from_vec(py, result.pillar_num_points),
    )?;
    d.set_item("grid_shape", grid)?;
    let s = result.stats;
    d.set_item("num_points", s.num_points)?;
    d.set_item("num_non_finite", s.num_non_finite)?;
    d.set_item("num_outside", s.num_outside)?;
    d.set_item("num_capped", s.num_capped)?;
    Ok(d)
}

fn dim(value: &Bound<'_, PyAny>) -> String {
    value
        .getattr("ndim")
        .map_or_else(|_| "?".to_owned(), |n| n.to_string())
}
