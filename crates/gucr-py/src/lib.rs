//! gucr-py: the Python bindings of gucr (pyo3 + maturin), the native module
//! `gucr._gucr` re-exported by the `gucr` package (`python/gucr/`).
//!
//! Conversion only: every computation is a call into `gucr-core`. Arrays
//! come in as numpy arrays (borrowed without a copy when they are
//! C-contiguous with the right dtype), go out as owned numpy arrays, and the
//! GIL is released while the core works. Core errors become `gucr.GucrError`
//! subclasses with the core's message.
#![warn(missing_docs)]

pub mod arrays;
pub mod compute;
pub mod dataset;
pub mod errors;
pub mod geometry;
pub mod json;
pub mod labels;
pub mod localiser;
pub mod map;
pub mod results;
pub mod synth;

use pyo3::prelude::*;

/// The version of the gucr crates, as the Python package reports it
/// (`gucr.__version__`).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The native module `gucr._gucr`.
#[pymodule]
#[pyo3(name = "_gucr")]
fn gucr_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", VERSION)?;
    m.add("GucrError", py.get_type::<errors::GucrError>())?;
    m.add("MapError", py.get_type::<errors::MapError>())?;
    m.add("DatasetError", py.get_type::<errors::DatasetError>())?;
    m.add("ModelError", py.get_type::<errors::ModelError>())?;
    m.add("GeometryError", py.get_type::<errors::GeometryError>())?;
    m.add_class::<geometry::Camera>()?;
    m.add_class::<geometry::Pose>()?;
    m.add_class::<labels::Label>()?;
    m.add_class::<labels::LabelTable>()?;
    m.add_class::<labels::PointCloud>()?;
    m.add_class::<dataset::Dataset>()?;
    m.add_class::<map::Map>()?;
    m.add_class::<compute::PoseResult>()?;
    m.add_class::<localiser::Localiser>()?;
    m.add_class::<localiser::LocaliseResult>()?;
    m.add_class::<results::Results>()?;
    m.add_function(wrap_pyfunction!(compute::unwhiten, m)?)?;
    m.add_function(wrap_pyfunction!(compute::pnp_ransac, m)?)?;
    m.add_function(wrap_pyfunction!(compute::instance_stats, m)?)?;
    m.add_function(wrap_pyfunction!(compute::fit_cuboids, m)?)?;
    m.add_function(wrap_pyfunction!(compute::project_targets, m)?)?;
    m.add_function(wrap_pyfunction!(compute::cuboid_targets, m)?)?;
    m.add_function(wrap_pyfunction!(compute::scene_coordinate_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(compute::pose_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(synth::synth, m)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn version_is_semver() {
        assert_eq!(super::VERSION.split('.').count(), 3);
    }
}
