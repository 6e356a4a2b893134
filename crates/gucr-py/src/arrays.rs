//! numpy in and out: shape and dtype checks with messages that name the
//! argument, zero-copy borrowing of contiguous inputs, and owned outputs.

use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors;

/// One expected dimension: a fixed size or any size (named, for messages).
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    /// Exactly this size.
    Fixed(usize),
    /// Any size; the name is used in messages (`N`, `H`, `W`).
    Any(&'static str),
}

fn describe(dims: &[Dim]) -> String {
    let parts: Vec<String> = dims
        .iter()
        .map(|d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::Any(name) => (*name).to_owned(),
        })
        .collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn describe_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn check_shape(name: &str, shape: &[usize], dims: &[Dim]) -> PyResult<()> {
    let ok = shape.len() == dims.len()
        && shape.iter().zip(dims).all(|(&s, d)| match d {
            Dim::Fixed(n) => s == *n,
            Dim::Any(_) => true,
        });
    if ok {
        Ok(())
    } else {
        Err(errors::value(format!(
            "{name} must have shape {}, got shape {}",
            describe(dims),
            describe_shape(shape)
        )))
    }
}

/// A checked, C-contiguous, read-only view of a numpy array.
pub struct Checked<'py, T: Element> {
    array: PyReadonlyArrayDyn<'py, T>,
    /// The array's shape.
    pub shape: Vec<usize>,
}

impl<T: Element> Checked<'_, T> {
    /// The elements in C order.
    pub fn slice(&self) -> &[T] {
        // `ascontiguousarray` made it C-contiguous, so this cannot fail.
        self.array.as_slice().unwrap_or(&[])
    }
}

fn contiguous<'py>(
    obj: &Bound<'py, PyAny>,
    dtype: Option<&'static str>,
) -> PyResult<Bound<'py, PyAny>> {
    let np = obj.py().import("numpy")?;
    match dtype {
        Some(dtype) => np.call_method1("ascontiguousarray", (obj, dtype)),
        None => np.call_method1("ascontiguousarray", (obj,)),
    }
}

/// Any real array-like (numpy array of any real dtype, nested lists) as
/// `float64` of the given shape: zero-copy when it already is a
/// C-contiguous `float64` array.
pub fn float64<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dims: &[Dim],
) -> PyResult<Checked<'py, f64>> {
    if let Ok(untyped) = obj.cast::<PyUntypedArray>() {
        let kind = untyped.dtype().kind();
        if !matches!(kind, b'f' | b'i' | b'u') {
            return Err(errors::value(format!(
                "{name} must be a real-valued array of shape {}, got dtype {}",
                describe(dims),
                untyped.dtype()
            )));
        }
    }
    let converted = contiguous(obj, Some("float64")).map_err(|e| {
        errors::value(format!(
            "{name} must be a real-valued array of shape {}: {e}",
            describe(dims)
        ))
    })?;
    let array = converted
        .cast::<PyArrayDyn<f64>>()
        .map_err(|e| errors::value(format!("{name}: {e}")))?;
    let shape = array.shape().to_vec();
    check_shape(name, &shape, dims)?;
    Ok(Checked {
        array: array.readonly(),
        shape,
    })
}

/// A numpy array that must already have dtype `T` (`dtype_name` for the
/// message) and the given shape; copied only when not C-contiguous.
pub fn exact<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dtype_name: &str,
    dims: &[Dim],
) -> PyResult<Checked<'py, T>> {
    let Ok(untyped) = obj.cast::<PyUntypedArray>() else {
        return Err(errors::value(format!(
            "{name} must be a numpy array of dtype {dtype_name} and shape {}, got {}",
            describe(dims),
            obj.get_type().name()?
        )));
    };
    let shape = untyped.shape().to_vec();
    if !untyped.dtype().is_equiv_to(&numpy::dtype::<T>(obj.py())) {
        return Err(errors::value(format!(
            "{name} must have dtype {dtype_name} (shape {}), got dtype {} (shape {})",
            describe(dims),
            untyped.dtype(),
            describe_shape(&shape)
        )));
    }
    check_shape(name, &shape, dims)?;
    let array = if untyped.is_c_contiguous() {
        obj.clone()
    } else {
        contiguous(obj, None)?
    };
    let array = array
        .cast::<PyArrayDyn<T>>()
        .map_err(|e| errors::value(format!("{name}: {e}")))?;
    Ok(Checked {
        array: array.readonly(),
        shape,
    })
}

/// An owned vector as a numpy array of the given shape (no copy).
pub fn to_numpy<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let flat = data.into_pyarray(py);
    Ok(flat.reshape(shape.to_vec())?.into_any())
}

/// Rows of `N` values (`[[f64; N]]`, nalgebra vectors, ...) flattened into a
/// `(rows, N)` array.
pub fn rows_to_numpy<'py, T: Element + Copy, const N: usize>(
    py: Python<'py>,
    rows: &[[T; N]],
) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<T> = rows.iter().flatten().copied().collect();
    to_numpy(py, flat, &[rows.len(), N])
}
