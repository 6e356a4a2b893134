//! `gucr.Map`: a `.gmap` file read (and networks added) through the Rust
//! reader.

use std::path::{Path, PathBuf};

use gucr_core::dataset::Dataset;
use gucr_core::map::{Cuboid, GMap, MapBuildOptions, WhiteningOptions, build_map, provenance_now};
use gucr_core::model::{Network, NetworkContract, NetworkOptions};
use gucr_core::pose::RansacOptions;
use pyo3::exceptions::PyFileExistsError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays;
use crate::errors;
use crate::geometry::Camera;
use crate::labels::{LabelTable, PointCloud};

/// A `.gmap` map (`gucr.Map`); open one with `Map.open(path)`.
#[pyclass(name = "Map", module = "gucr._gucr", frozen)]
pub struct Map {
    /// The core map.
    pub inner: GMap,
}

/// Reads and checks the network with ONNX Runtime, then writes `out`: the
/// map with the network (shared by `Map.add_network`).
fn add_network(
    map_path: &Path,
    onnx_path: &Path,
    contract: NetworkContract,
    out: &Path,
) -> Result<(), PyErr> {
    let map = GMap::open(map_path).map_err(|e| errors::map(&e))?;
    let onnx = std::fs::read(onnx_path).map_err(|e| {
        errors::ModelError::new_err(format!(
            "cannot read the ONNX model {}: {e}; check the path",
            onnx_path.display()
        ))
    })?;
    let new = map
        .with_network(
            &onnx,
            contract.clone(),
            serde_json::json!({
                "onnx": onnx_path.display().to_string(),
                "contract": "given as a dict to gucr.Map.add_network",
                "onnx_bytes": onnx.len(),
                "added": provenance_now(),
            }),
        )
        .map_err(|e| errors::map(&e))?;
    // Loading it is the check: ONNX Runtime accepts the bytes and the
    // declared tensors match the contract.
    Network::from_bytes(
        &onnx,
        &onnx_path.display().to_string(),
        contract,
        &NetworkOptions::default(),
    )
    .map_err(|e| {
        errors::ModelError::new_err(format!(
            "checking {} against the contract: {e}",
            onnx_path.display()
        ))
    })?;
    new.write(out).map_err(|e| errors::map(&e))
}

/// Cuboids as a dict of arrays: `label (C,)` uint16, `centre (C, 3)`,
/// `half_extents (C, 3)`, `yaw (C,)` float64.
pub fn cuboids_dict<'py>(py: Python<'py>, cuboids: &[Cuboid]) -> PyResult<Bound<'py, PyDict>> {
    let n = cuboids.len();
    let d = PyDict::new(py);
    d.set_item(
        "label",
        arrays::to_numpy(py, cuboids.iter().map(|c| c.label).collect(), &[n])?,
    )?;
    let centre: Vec<[f64; 3]> = cuboids.iter().map(|c| c.centre.into()).collect();
    d.set_item("centre", arrays::rows_to_numpy(py, &centre)?)?;
    let half: Vec<[f64; 3]> = cuboids.iter().map(|c| c.half_extents.into()).collect();
    d.set_item("half_extents", arrays::rows_to_numpy(py, &half)?)?;
    d.set_item(
        "yaw",
        arrays::to_numpy(py, cuboids.iter().map(|c| c.yaw).collect(), &[n])?,
    )?;
    Ok(d)
}

fn refuse_to_overwrite(out: &Path, overwrite: bool) -> PyResult<()> {
    if !overwrite && out.exists() {
        return Err(PyFileExistsError::new_err(format!(
            "{} exists; pass overwrite=True to replace it",
            out.display()
        )));
    }
    Ok(())
}

#[pymethods]
impl Map {
    /// Reads and checks a `.gmap` file (str or os.PathLike).
    #[staticmethod]
    fn open(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(move || GMap::open(path))
            .map_err(|e| errors::map(&e))?;
        Ok(Self { inner })
    }

    /// Writes a copy of the map `map_path` with the ONNX network `onnx_path`
    /// and its `contract` (the dict of docs/network.md, as the trainer
    /// exports it) to `out_path`, like `gucr map add-network`. The network is
    /// loaded once with ONNX Runtime to check it against the contract.
    /// Refuses to replace an existing `out_path` unless `overwrite=True`.
    #[staticmethod]
    #[pyo3(signature = (map_path, onnx_path, contract, out_path, overwrite = false))]
    fn add_network(
        py: Python<'_>,
        map_path: PathBuf,
        onnx_path: PathBuf,
        contract: &Bound<'_, PyAny>,
        out_path: PathBuf,
        overwrite: bool,
    ) -> PyResult<()> {
        let contract: NetworkContract = crate::json::from_python(contract, "contract")?;
        refuse_to_overwrite(&out_path, overwrite)?;
        py.detach(move || add_network(&map_path, &onnx_path, contract, &out_path))
    }

    /// Writes a copy of the map `map_path` to `out_path` whose RANSAC
    /// defaults (what `gucr localise` and `Localiser` start from) are the
    /// map's with `options` (a dict of `Map.ransac` keys, e.g.
    /// `{"threshold_deg": 6.0}`) changed, like `gucr map ransac`.
    /// Refuses to replace an existing `out_path` unless `overwrite=True`.
    #[staticmethod]
    #[pyo3(signature = (map_path, out_path, options, overwrite = false, note = None))]
    fn set_ransac(
        py: Python<'_>,
        map_path: PathBuf,
        out_path: PathBuf,
        options: &Bound<'_, PyAny>,
        overwrite: bool,
        note: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let change: serde_json::Value = crate::json::from_python(options, "options")?;
        let note: serde_json::Value = match note {
            Some(n) => crate::json::from_python(n, "note")?,
            None => serde_json::json!({ "set_by": "gucr.Map.set_ransac", "at": provenance_now() }),
        };
        refuse_to_overwrite(&out_path, overwrite)?;
        py.detach(move || {
            let map = GMap::open(&map_path).map_err(|e| errors::map(&e))?;
            let mut merged =
                serde_json::to_value(map.ransac_options().map_err(|e| errors::map(&e))?)
                    .map_err(|e| errors::MapError::new_err(e.to_string()))?;
            let Some(fields) = change.as_object() else {
                return Err(errors::MapError::new_err(
                    "options must be a dict of RANSAC options (the keys of Map.ransac)",
                ));
            };
            for (k, v) in fields {
                if merged.get(k).is_none() {
                    return Err(errors::MapError::new_err(format!(
                        "unknown RANSAC option {k:?}; the options are the keys of Map.ransac"
                    )));
                }
                merged[k] = v.clone();
            }
            let options: RansacOptions = serde_json::from_value(merged)
                .map_err(|e| errors::MapError::new_err(format!("invalid RANSAC options: {e}")))?;
            let new = map
                .with_ransac(&options, note)
                .map_err(|e| errors::map(&e))?;
            new.write(&out_path).map_err(|e| errors::map(&e))
        })
    }

    /// Builds the map of the dataset folder `dataset_root` from its labelled
    /// point cloud and writes it to `out_path`, like `gucr map build`:
    /// whitening statistics from the points (or, with `cuboids=True`, from
    /// the fitted cuboids' surfaces), the cuboids, and the points unless
    /// `no_points=True`. Returns the map as read back from the file.
    #[staticmethod]
    #[pyo3(signature = (dataset_root, out_path, *, cuboids = false, no_points = false, min_std_m = 0.05, overwrite = false))]
    #[allow(clippy::fn_params_excessive_bools)] // Python keyword arguments
    fn build(
        py: Python<'_>,
        dataset_root: PathBuf,
        out_path: PathBuf,
        cuboids: bool,
        no_points: bool,
        min_std_m: f64,
        overwrite: bool,
    ) -> PyResult<Self> {
        refuse_to_overwrite(&out_path, overwrite)?;
        py.detach(move || {
            let dataset = Dataset::open(&dataset_root).map_err(|e| errors::dataset(&e))?;
            let Some(cloud) = dataset
                .load_point_cloud()
                .map_err(|e| errors::dataset(&e))?
            else {
                return Err(errors::DatasetError::new_err(format!(
                    "dataset {} has no point cloud (dataset.json names none); a map is built \
                     from the labelled point cloud of the database (gucr synth writes it for \
                     database/)",
                    dataset_root.display()
                )));
            };
            let options = MapBuildOptions {
                cuboids,
                no_points,
                whitening: WhiteningOptions {
                    min_std_m,
                    ..WhiteningOptions::default()
                },
            };
            let built = build_map(
                &dataset,
                &dataset_root.display().to_string(),
                &cloud,
                &options,
            )
            .map_err(|e| errors::map(&e))?;
            built.map.write(&out_path).map_err(|e| errors::map(&e))?;
            let inner = GMap::open(&out_path).map_err(|e| errors::map(&e))?;
            Ok(Self { inner })
        })
    }

    /// The file it was read from.
    #[getter]
    fn path(&self) -> PathBuf {
        self.inner.source().to_path_buf()
    }

    /// The label table.
    #[getter]
    fn labels(&self) -> LabelTable {
        LabelTable {
            inner: self.inner.labels().clone(),
        }
    }

    /// The camera the map was built for.
    #[getter]
    fn camera(&self) -> Camera {
        Camera {
            inner: *self.inner.camera(),
        }
    }

    /// Label of each instance with statistics: `(K,)` uint16.
    #[getter]
    fn instance_labels<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<u16> = self.inner.instances().iter().map(|s| s.label).collect();
        let n = v.len();
        arrays::to_numpy(py, v, &[n])
    }

    /// `M_l`, the mean of each instance's points: `(K, 3)` float64.
    #[getter]
    fn instance_mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let rows: Vec<[f64; 3]> = self
            .inner
            .instances()
            .iter()
            .map(|s| [s.mean.x, s.mean.y, s.mean.z])
            .collect();
        arrays::rows_to_numpy(py, &rows)
    }

    /// `W_l` (whitened to scene, `S = W_l C + M_l`): `(K, 3, 3)` float64.
    #[getter]
    fn instance_unwhitening<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self
            .inner
            .instances()
            .iter()
            .flat_map(|s| gucr_core::map::gmap::row_major(&s.unwhitening))
            .collect();
        arrays::to_numpy(py, flat, &[self.inner.instances().len(), 3, 3])
    }

    /// `W_l⁻¹` (scene to whitened, `C = W_l⁻¹ (S - M_l)`): `(K, 3, 3)` float64.
    #[getter]
    fn instance_whitening<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat: Vec<f64> = self
            .inner
            .instances()
            .iter()
            .flat_map(|s| gucr_core::map::gmap::row_major(&s.whitening))
            .collect();
        arrays::to_numpy(py, flat, &[self.inner.instances().len(), 3, 3])
    }

    /// The map's point cloud, or `None` (a cuboid map).
    fn point_cloud(&self, py: Python<'_>) -> Option<PointCloud> {
        py.detach(|| self.inner.point_cloud())
            .map(|inner| PointCloud { inner })
    }

    /// The cuboids as a dict of arrays — `label (C,)` uint16, `centre (C, 3)`,
    /// `half_extents (C, 3)`, `yaw (C,)` float64 (radians about the world's
    /// vertical) — or `None` when the map has none.
    fn cuboids<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.inner
            .cuboids()
            .map(|c| cuboids_dict(py, c))
            .transpose()
    }

    /// Whether the map embeds an ONNX network.
    #[getter]
    fn has_network(&self) -> bool {
        self.inner.network_onnx().is_some()
    }

    /// The network contract as a dict, or `None` without a network.
    #[getter]
    fn network_contract<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.inner
            .network_contract()
            .map(|c| crate::json::to_python(py, c))
            .transpose()
    }

    /// The embedded ONNX model's bytes, or `None`.
    fn network_onnx<'py>(&self, py: Python<'py>) -> Option<Bound<'py, pyo3::types::PyBytes>> {
        self.inner
            .network_onnx()
            .map(|b| pyo3::types::PyBytes::new(py, b))
    }

    /// RANSAC defaults stored in the map (a dict).
    #[getter]
    fn ransac<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, self.inner.ransac())
    }

    /// How the map was made (a dict).
    #[getter]
    fn provenance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, self.inner.provenance())
    }

    /// What `gucr map info` prints, as a dict.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, &self.inner.info())
    }

    fn __repr__(&self) -> String {
        format!(
            "Map({:?}, {} labels, {} instances with statistics, points: {}, cuboids: {}, network: {})",
            self.inner.source().display().to_string(),
            self.inner.labels().len(),
            self.inner.instances().len(),
            self.inner.point_count().unwrap_or(0),
            self.inner.cuboids().map_or(0, <[_]>::len),
            if self.has_network() { "yes" } else { "no" }
        )
    }
}
