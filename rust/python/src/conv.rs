//! Checked conversions of numpy arrays at the boundary: dtype, shape, contiguity and
//! finiteness, with errors naming the argument and what was expected.

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{shape_error, IntoPyResult};

/// A float32 C-contiguous array's data and shape (copied: arrays here are small or
/// consumed immediately; the big per-cycle costmap copy goes straight into place).
pub fn f32_array(
    value: &Bound<'_, PyAny>,
    name: &str,
    expected: &str,
) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let array = value.cast::<PyArrayDyn<f32>>().map_err(|_| {
        let got = describe(value);
        shape_error(format!(
            "{name}: expected a float32 numpy array {expected}, got {got}"
        ))
    })?;
    let readonly = array
        .try_readonly()
        .map_err(|e| shape_error(format!("{name}: {e}")))?;
    let shape = readonly.shape().to_vec();
    let data = readonly
        .as_slice()
        .map_err(|_| shape_error(format!("{name}: expected a C-contiguous array {expected}")))?
        .to_vec();
    Ok((data, shape))
}

/// Like `f32_array` with an exact shape; `None` entries accept any length.
pub fn f32_shaped(
    value: &Bound<'_, PyAny>,
    name: &str,
    shape: &[Option<usize>],
    expected: &str,
) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let (data, got) = f32_array(value, name, expected)?;
    let matches = got.len() == shape.len()
        && got
            .iter()
            .zip(shape)
            .all(|(g, s)| s.is_none_or(|s| s == *g));
    if !matches {
        return Err(shape_error(format!(
            "{name}: expected shape {expected}, got {got:?}"
        )));
    }
    Ok((data, got))
}

/// The core's check (`safenav_core::error::ensure_finite`) as a `PyResult`.
pub fn ensure_finite(data: &[f32], name: &str) -> PyResult<()> {
    safenav_core::error::ensure_finite(name, data).into_py_result()
}

fn describe(value: &Bound<'_, PyAny>) -> String {
    let dtype = value
        .getattr("dtype")
        .and_then(|d| d.str().map(|s| s.to_string()))
        .ok();
    let type_name = value
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    match dtype {
        Some(d) => format!("{type_name} of dtype {d}"),
        None => type_name,
    }
}
