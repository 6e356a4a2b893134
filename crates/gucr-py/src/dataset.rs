//! `gucr.Dataset`: the dataset folder (panoramas, labels, depth, poses).

use std::path::PathBuf;

use gucr_core::dataset::{Dataset as CoreDataset, NO_DEPTH};
use pyo3::prelude::*;

use crate::arrays;
use crate::errors;
use crate::geometry::{Camera, Pose};
use crate::labels::{LabelTable, PointCloud, index};

/// A dataset folder opened and checked by the core (`gucr.Dataset`).
///
/// Images are decoded on each call, with the GIL released, so a PyTorch
/// `DataLoader` with worker processes or threads reads in parallel.
#[pyclass(name = "Dataset", module = "gucr._gucr", frozen)]
pub struct Dataset {
    inner: CoreDataset,
}

impl Dataset {
    fn frame(&self, i: isize) -> PyResult<usize> {
        index(i, self.inner.len(), "frame")
    }
}

#[pymethods]
impl Dataset {
    /// Opens `root` (str or os.PathLike); checks its metadata files and that
    /// every frame's images exist (the trainer reads every frame, so a
    /// missing one is reported before any work; `gucr localise` instead
    /// fails just that query).
    #[new]
    fn new(py: Python<'_>, root: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(move || {
                let d = CoreDataset::open(root)?;
                d.check_frame_files()?;
                Ok(d)
            })
            .map_err(|e| errors::dataset(&e))?;
        Ok(Self { inner })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// The folder.
    #[getter]
    fn root(&self) -> PathBuf {
        self.inner.root().to_path_buf()
    }

    /// Frame names, in order.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.inner.frames().iter().map(|f| f.name.clone()).collect()
    }

    /// The camera of every frame.
    #[getter]
    fn camera(&self) -> Camera {
        Camera {
            inner: *self.inner.camera(),
        }
    }

    /// The label table.
    #[getter]
    fn labels(&self) -> LabelTable {
        LabelTable {
            inner: self.inner.labels().clone(),
        }
    }

    /// `dataset.json` as a dict (format, version, name, image format, depth
    /// encoding, frame count, point cloud, generator).
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, self.inner.info())
    }

    /// The index of the frame called `name`, or `None`.
    fn index_of(&self, name: &str) -> Option<usize> {
        self.inner.index_of(name)
    }

    /// Frame `i`'s RGB image: `(H, W, 3)` uint8.
    fn load_rgb<'py>(&self, py: Python<'py>, i: isize) -> PyResult<Bound<'py, PyAny>> {
        let i = self.frame(i)?;
        let img = py
            .detach(|| self.inner.load_rgb(i))
            .map_err(|e| errors::dataset(&e))?;
        let (w, h) = (img.width as usize, img.height as usize);
        let flat: Vec<u8> = img.data.into_iter().flatten().collect();
        arrays::to_numpy(py, flat, &[h, w, 3])
    }

    /// Frame `i`'s label ids: `(H, W)` uint16.
    fn load_labels<'py>(&self, py: Python<'py>, i: isize) -> PyResult<Bound<'py, PyAny>> {
        let i = self.frame(i)?;
        let img = py
            .detach(|| self.inner.load_labels(i))
            .map_err(|e| errors::dataset(&e))?;
        let (w, h) = (img.width as usize, img.height as usize);
        arrays::to_numpy(py, img.data, &[h, w])
    }

    /// Frame `i`'s depth along each ray (distance from the camera centre),
    /// metres: `(H, W)` float32, NaN where the ray hits nothing (sky).
    fn load_depth<'py>(&self, py: Python<'py>, i: isize) -> PyResult<Bound<'py, PyAny>> {
        let i = self.frame(i)?;
        let img = py
            .detach(|| {
                self.inner.load_depth(i).map(|mut d| {
                    for v in &mut d.data {
                        if *v == NO_DEPTH {
                            *v = f32::NAN;
                        }
                    }
                    d
                })
            })
            .map_err(|e| errors::dataset(&e))?;
        let (w, h) = (img.width as usize, img.height as usize);
        arrays::to_numpy(py, img.data, &[h, w])
    }

    /// Frame `i`'s scene coordinates (world frame, metres) from its depth and
    /// pose: `(H, W, 3)` float32, NaN where the ray hits nothing.
    fn load_scene_coordinates<'py>(
        &self,
        py: Python<'py>,
        i: isize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let i = self.frame(i)?;
        let img = py
            .detach(|| self.inner.load_scene_coordinates(i))
            .map_err(|e| errors::dataset(&e))?;
        let (w, h) = (img.width as usize, img.height as usize);
        let flat: Vec<f32> = img.data.into_iter().flatten().collect();
        arrays::to_numpy(py, flat, &[h, w, 3])
    }

    /// Frame `i`'s pose, `camera_from_world`.
    fn camera_from_world(&self, i: isize) -> PyResult<Pose> {
        let i = self.frame(i)?;
        Ok(Pose {
            inner: self.inner.frames()[i].camera_from_world,
        })
    }

    /// Frame `i`'s pose, `world_from_camera` (the inverse).
    fn world_from_camera(&self, i: isize) -> PyResult<Pose> {
        let i = self.frame(i)?;
        Ok(Pose {
            inner: self.inner.frames()[i].world_from_camera(),
        })
    }

    /// The dataset's mask (`mask.png`): `(H, W)` bool, True where a pixel
    /// is kept, False where masked (no target, no loss, not scored); `None`
    /// without a mask.
    fn mask<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let mask = py
            .detach(|| self.inner.load_mask())
            .map_err(|e| errors::dataset(&e))?;
        mask.map(|m| {
            let (w, h) = (m.width as usize, m.height as usize);
            let keep: Vec<bool> = m.data.iter().map(|&v| v != 0).collect();
            arrays::to_numpy(py, keep, &[h, w])
        })
        .transpose()
    }

    /// The dataset's labelled point cloud (`points.ply`), or `None`.
    fn point_cloud(&self, py: Python<'_>) -> PyResult<Option<PointCloud>> {
        let cloud = py
            .detach(|| self.inner.load_point_cloud())
            .map_err(|e| errors::dataset(&e))?;
        Ok(cloud.map(|inner| PointCloud { inner }))
    }

    fn __repr__(&self) -> String {
        format!(
            "Dataset({:?}, {} frames, {}x{} {})",
            self.inner.root().display().to_string(),
            self.inner.len(),
            self.inner.camera().width(),
            self.inner.camera().height(),
            match self.inner.camera() {
                gucr_core::Camera::Equirectangular { .. } => "equirectangular",
                gucr_core::Camera::Pinhole { .. } => "pinhole",
            }
        )
    }
}
