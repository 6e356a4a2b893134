//! Python exceptions of gucr and the conversions from the core's errors.
//!
//! Every core error becomes a [`GucrError`] subclass carrying the core's
//! message (which names the file and the fix); wrong argument types, shapes
//! and values found by the bindings themselves are `ValueError`/`TypeError`.
// The exception types are made by `create_exception!`, which writes no docs
// of its own for the generated helper items.
#![allow(missing_docs)]

use pyo3::PyErr;
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};

create_exception!(
    gucr,
    GucrError,
    PyException,
    "Base class of every error the gucr core reports; the message names the file and the fix."
);
create_exception!(
    gucr,
    MapError,
    GucrError,
    "A `.gmap` file is missing, truncated, corrupt or inconsistent, or map contents are invalid."
);
create_exception!(
    gucr,
    DatasetError,
    GucrError,
    "A dataset folder or one of its files is missing or invalid."
);
create_exception!(
    gucr,
    ModelError,
    GucrError,
    "The ONNX network or ONNX Runtime could not be loaded or run, or its contract is invalid."
);
create_exception!(
    gucr,
    GeometryError,
    GucrError,
    "Degenerate or inconsistent geometric input (too few correspondences, NaN, no consensus)."
);

/// A `DatasetError` from the core's error.
pub fn dataset(e: &gucr_core::dataset::DatasetError) -> PyErr {
    DatasetError::new_err(e.to_string())
}

/// A `MapError` from the core's error.
pub fn map(e: &gucr_core::map::MapError) -> PyErr {
    MapError::new_err(e.to_string())
}

/// A `ModelError` from the core's error.
pub fn model(e: &gucr_core::model::ModelError) -> PyErr {
    ModelError::new_err(e.to_string())
}

/// A `GeometryError` from the core's error.
pub fn geometry(e: &gucr_core::GeometryError) -> PyErr {
    GeometryError::new_err(e.to_string())
}

/// A `ValueError` for a bad argument.
pub fn value(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
