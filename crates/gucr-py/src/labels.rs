//! `gucr.LabelTable`, `gucr.Label` and `gucr.PointCloud`.

use gucr_core::labels::{Label as CoreLabel, LabelTable as CoreTable};
use gucr_core::{LabelId, PointCloud as CoreCloud};
use nalgebra::Vector3;
use pyo3::exceptions::{PyIndexError, PyKeyError};
use pyo3::prelude::*;

use crate::arrays::{self, Dim};
use crate::errors;

/// One label: a class (`sky`, `road`) or a unique instance (`building_0042`).
#[pyclass(name = "Label", module = "gucr._gucr", frozen, get_all)]
#[derive(Clone)]
pub struct Label {
    /// The id stored in label images.
    pub id: LabelId,
    /// A human-readable name.
    pub name: String,
    /// The semantic class (`building` for every building instance).
    pub class_name: String,
    /// Whether this label is a unique instance with scene coordinates.
    pub is_instance: bool,
    /// Whether pixels of this label are void (unlabelled, "don't care"):
    /// they get no training target, no loss and are not scored.
    pub ignore: bool,
}

impl From<&CoreLabel> for Label {
    fn from(l: &CoreLabel) -> Self {
        Self {
            id: l.id,
            name: l.name.clone(),
            class_name: l.class.clone(),
            is_instance: l.is_instance,
            ignore: l.ignore,
        }
    }
}

#[pymethods]
impl Label {
    /// `{"id", "name", "class", "is_instance"}` (and `"ignore": true` for a
    /// void label) as in `labels.json`.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(
            py,
            &CoreLabel {
                id: self.id,
                name: self.name.clone(),
                class: self.class_name.clone(),
                is_instance: self.is_instance,
                ignore: self.ignore,
            },
        )
    }

    fn __repr__(&self) -> String {
        format!(
            "Label(id={}, name={:?}, class_name={:?}, is_instance={}{})",
            self.id,
            self.name,
            self.class_name,
            if self.is_instance { "True" } else { "False" },
            if self.ignore { ", ignore=True" } else { "" }
        )
    }
}

/// The label table of a dataset or map: dense ids, classes first, then
/// instances (`gucr.LabelTable`).
#[pyclass(name = "LabelTable", module = "gucr._gucr", frozen)]
#[derive(Clone)]
pub struct LabelTable {
    /// The core table.
    pub inner: CoreTable,
}

impl LabelTable {
    fn sorted(&self) -> Vec<&CoreLabel> {
        let mut labels: Vec<&CoreLabel> = self.inner.labels.iter().collect();
        labels.sort_by_key(|l| l.id);
        labels
    }
}

#[pymethods]
impl LabelTable {
    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// The label with this id (`KeyError` when there is none).
    fn __getitem__(&self, id: i64) -> PyResult<Label> {
        u16::try_from(id)
            .ok()
            .and_then(|id| self.inner.get(id))
            .map(Label::from)
            .ok_or_else(|| PyKeyError::new_err(format!("no label with id {id} in the table")))
    }

    fn __iter__(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let labels: Vec<Label> = self.sorted().into_iter().map(Label::from).collect();
        let list = pyo3::types::PyList::new(py, labels)?;
        Ok(list.try_iter()?.into_any().unbind())
    }

    /// The labels in id order.
    #[getter]
    fn labels(&self) -> Vec<Label> {
        self.sorted().into_iter().map(Label::from).collect()
    }

    /// Name of each label, in id order.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.sorted().into_iter().map(|l| l.name.clone()).collect()
    }

    /// Class of each label, in id order (`classes[id]`).
    #[getter]
    fn classes(&self) -> Vec<String> {
        self.sorted().into_iter().map(|l| l.class.clone()).collect()
    }

    /// `is_instance[id]`: `(L,)` numpy bool (L = largest id + 1).
    #[getter]
    fn is_instance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mask = self.inner.instance_mask();
        let n = mask.len();
        arrays::to_numpy(py, mask, &[n])
    }

    /// `is_ignore[id]`: `(L,)` numpy bool, true for void labels (no target,
    /// no loss, not scored; see docs/dataset.md).
    #[getter]
    fn is_ignore<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mask = self.inner.ignore_mask();
        let n = mask.len();
        arrays::to_numpy(py, mask, &[n])
    }

    /// Ids of the instance labels, ascending: `(K,)` uint16.
    #[getter]
    fn instance_ids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let ids = self.inner.instance_ids();
        let n = ids.len();
        arrays::to_numpy(py, ids, &[n])
    }

    /// Number of class (non-instance) labels.
    #[getter]
    fn num_classes(&self) -> usize {
        self.inner.labels.iter().filter(|l| !l.is_instance).count()
    }

    /// Number of instance labels.
    #[getter]
    fn num_instances(&self) -> usize {
        self.inner.labels.iter().filter(|l| l.is_instance).count()
    }

    /// The table as the list of dicts of `labels.json`.
    fn to_list<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, &self.inner.labels)
    }

    fn __repr__(&self) -> String {
        format!(
            "LabelTable({} labels: {} classes, {} instances)",
            self.inner.len(),
            self.num_classes(),
            self.num_instances()
        )
    }
}

/// A labelled point cloud (`gucr.PointCloud`): positions `(P, 3)` float32
/// (world, metres), colours `(P, 3)` uint8, labels `(P,)` uint16.
#[pyclass(name = "PointCloud", module = "gucr._gucr", frozen)]
pub struct PointCloud {
    /// The core cloud.
    pub inner: CoreCloud,
}

#[pymethods]
impl PointCloud {
    /// A cloud from arrays; `colours` defaults to grey (128).
    #[new]
    #[pyo3(signature = (positions, labels, colours = None))]
    fn new(
        positions: &Bound<'_, PyAny>,
        labels: &Bound<'_, PyAny>,
        colours: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let p = arrays::float64(positions, "positions", &[Dim::Any("P"), Dim::Fixed(3)])?;
        let n = p.shape[0];
        let l = arrays::exact::<u16>(labels, "labels", "uint16", &[Dim::Fixed(n)])?;
        if let Some(i) = p.slice().iter().position(|v| !v.is_finite()) {
            return Err(errors::value(format!(
                "positions must be finite; point {} is not",
                i / 3
            )));
        }
        let colours = match colours {
            Some(c) => arrays::exact::<u8>(c, "colours", "uint8", &[Dim::Fixed(n), Dim::Fixed(3)])?
                .slice()
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            None => vec![[128; 3]; n],
        };
        Ok(Self {
            inner: CoreCloud {
                positions: p
                    .slice()
                    .chunks_exact(3)
                    .map(|v| Vector3::new(v[0] as f32, v[1] as f32, v[2] as f32))
                    .collect(),
                colours,
                labels: l.slice().to_vec(),
            },
        })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// `(P, 3)` float32 positions in the world, metres.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let rows: Vec<[f32; 3]> = self
            .inner
            .positions
            .iter()
            .map(|p| [p.x, p.y, p.z])
            .collect();
        arrays::rows_to_numpy(py, &rows)
    }

    /// `(P, 3)` uint8 RGB colours.
    #[getter]
    fn colours<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::rows_to_numpy(py, &self.inner.colours)
    }

    /// `(P,)` uint16 label ids.
    #[getter]
    fn labels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::to_numpy(py, self.inner.labels.clone(), &[self.inner.len()])
    }

    fn __repr__(&self) -> String {
        format!("PointCloud({} points)", self.inner.len())
    }
}

/// Python-style index (negatives from the end) into `0..len`.
pub fn index(i: isize, len: usize, what: &str) -> PyResult<usize> {
    let n = len as isize;
    let j = if i < 0 { i + n } else { i };
    if (0..n).contains(&j) {
        Ok(j as usize)
    } else {
        Err(PyIndexError::new_err(format!(
            "{what} index {i} out of range: there are {len}"
        )))
    }
}
