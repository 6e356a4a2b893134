//! `gucr.Results`: a results folder of `gucr localise --out`, read by the
//! core's reader, its poses and errors as numpy arrays (one row per query,
//! in batch order).

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::arrays;
use crate::errors;

/// A results folder of `gucr localise --out` (`poses.jsonl`, `run.json`,
/// `metrics.json`).
#[pyclass(name = "Results", module = "gucr._gucr", frozen)]
pub struct Results {
    inner: gucr_core::results::Results,
}

#[pymethods]
impl Results {
    /// Reads the folder `path` (a torn or bad line of `poses.jsonl` raises
    /// `gucr.GucrError` naming the line).
    #[new]
    fn new(py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let path: PathBuf = path.extract()?;
        let inner = py
            .detach(|| gucr_core::results::Results::open(&path))
            .map_err(|e| errors::GucrError::new_err(e.to_string()))?;
        Ok(Self { inner })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        let ok = self.inner.records.iter().filter(|r| r.ok()).count();
        format!(
            "Results({:?}: {ok} of {} queries localised)",
            self.inner.dir.display().to_string(),
            self.inner.len()
        )
    }

    /// The queries' names, in batch order.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.inner.records.iter().map(|r| r.name.clone()).collect()
    }

    /// Their batch indices, `(N,)` int64.
    #[getter]
    fn index<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<i64> = self.inner.records.iter().map(|r| r.index as i64).collect();
        arrays::to_numpy(py, v, &[self.inner.len()])
    }

    /// Whether each query localised, `(N,)` bool.
    #[getter]
    fn ok<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<bool> = self
            .inner
            .records
            .iter()
            .map(gucr_core::results::QueryRecord::ok)
            .collect();
        arrays::to_numpy(py, v, &[self.inner.len()])
    }

    /// Why each query failed (`None` where it did not).
    #[getter]
    fn reasons(&self) -> Vec<Option<String>> {
        self.inner
            .records
            .iter()
            .map(|r| r.reason.clone())
            .collect()
    }

    /// The estimates `camera_from_world` as `(N, 4, 4)` float64 matrices;
    /// NaN rows for the queries that failed.
    #[getter]
    fn camera_from_world<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut v = Vec::with_capacity(16 * self.inner.len());
        for r in &self.inner.records {
            match &r.camera_from_world {
                Some(p) => {
                    let m = p.to_matrix();
                    for i in 0..4 {
                        for j in 0..4 {
                            v.push(m[(i, j)]);
                        }
                    }
                }
                None => v.extend([f64::NAN; 16]),
            }
        }
        arrays::to_numpy(py, v, &[self.inner.len(), 4, 4])
    }

    /// The estimated camera centres in the world, `(N, 3)` float64 metres;
    /// NaN for the queries that failed.
    #[getter]
    fn camera_centre<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let rows: Vec<[f64; 3]> = self
            .inner
            .records
            .iter()
            .map(|r| r.camera_centre.unwrap_or([f64::NAN; 3]))
            .collect();
        arrays::rows_to_numpy(py, &rows)
    }

    /// Distance to the true camera centre, `(N,)` float64 metres; NaN where
    /// the query failed or the batch had no ground truth.
    #[getter]
    fn position_error_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .inner
            .records
            .iter()
            .map(|r| r.position_error_m.unwrap_or(f64::NAN))
            .collect();
        arrays::to_numpy(py, v, &[self.inner.len()])
    }

    /// Angle to the true rotation, `(N,)` float64 degrees; NaN where the
    /// query failed or the batch had no ground truth.
    #[getter]
    fn rotation_error_deg<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .inner
            .records
            .iter()
            .map(|r| r.rotation_error_deg.unwrap_or(f64::NAN))
            .collect();
        arrays::to_numpy(py, v, &[self.inner.len()])
    }

    /// RANSAC inliers of each pose, `(N,)` int64 (0 where it failed).
    #[getter]
    fn num_inliers<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<i64> = self
            .inner
            .records
            .iter()
            .map(|r| r.num_inliers as i64)
            .collect();
        arrays::to_numpy(py, v, &[self.inner.len()])
    }

    /// `run.json` as a dict (`None`: a folder from before run manifests).
    #[getter]
    fn manifest<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.inner
            .manifest
            .as_ref()
            .map(|m| crate::json::to_python(py, m))
            .transpose()
    }

    /// `metrics.json` as a dict, when the folder has one.
    #[getter]
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.inner
            .metrics
            .as_ref()
            .map(|m| crate::json::to_python(py, &m.json))
            .transpose()
    }

    /// Each query's record as the dict of its `poses.jsonl` line.
    fn records<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyAny>>> {
        self.inner
            .records
            .iter()
            .map(|r| crate::json::to_python(py, r))
            .collect()
    }
}
