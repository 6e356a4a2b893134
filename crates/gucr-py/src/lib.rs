//! gucr-py: Python bindings of gucr (pyo3 + maturin).
//!
//! The bindings are built by issue 5. Until then this crate re-exports the
//! version string that the Python package will expose as `gucr.__version__`.
#![warn(missing_docs)]

/// The version of the gucr crates, as the Python package will report it.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

#[cfg(test)]
mod tests {
    #[test]
    fn version_is_semver() {
        assert_eq!(super::VERSION.split('.').count(), 3);
    }
}
