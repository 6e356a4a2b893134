//! `gucr.Camera` and `gucr.Pose`.

use gucr_core::Camera as CoreCamera;
use gucr_core::Pose as CorePose;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector2, Vector3};
use pyo3::prelude::*;

use crate::arrays::{self, Dim};
use crate::errors;

/// A camera model with its image size (`gucr.Camera`).
#[pyclass(name = "Camera", module = "gucr._gucr", frozen, eq, from_py_object)]
#[derive(Clone, Copy, PartialEq)]
pub struct Camera {
    /// The core camera.
    pub inner: CoreCamera,
}

impl Camera {
    /// A validated camera.
    pub fn checked(inner: CoreCamera) -> PyResult<Self> {
        inner.validate().map_err(|e| errors::geometry(&e))?;
        Ok(Self { inner })
    }
}

#[pymethods]
impl Camera {
    /// A full-sphere equirectangular panorama of `width x height` pixels.
    #[staticmethod]
    fn equirectangular(width: u32, height: u32) -> PyResult<Self> {
        Self::checked(CoreCamera::equirectangular(width, height))
    }

    /// A pinhole camera (pixel centres at `+0.5`, see the module docs).
    #[staticmethod]
    #[pyo3(signature = (width, height, fx, fy, cx, cy))]
    fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> PyResult<Self> {
        Self::checked(CoreCamera::pinhole(width, height, fx, fy, cx, cy))
    }

    /// Image width in pixels.
    #[getter]
    fn width(&self) -> u32 {
        self.inner.width()
    }

    /// Image height in pixels.
    #[getter]
    fn height(&self) -> u32 {
        self.inner.height()
    }

    /// `"equirectangular"` or `"pinhole"`.
    #[getter]
    fn kind(&self) -> &'static str {
        match self.inner {
            CoreCamera::Equirectangular { .. } => "equirectangular",
            CoreCamera::Pinhole { .. } => "pinhole",
        }
    }

    /// Pinhole intrinsics `(fx, fy, cx, cy)`; `None` for a panorama.
    #[getter]
    fn intrinsics(&self) -> Option<(f64, f64, f64, f64)> {
        match self.inner {
            CoreCamera::Equirectangular { .. } => None,
            CoreCamera::Pinhole { fx, fy, cx, cy, .. } => Some((fx, fy, cx, cy)),
        }
    }

    /// The same model scaled to another image size.
    fn resized(&self, width: u32, height: u32) -> PyResult<Self> {
        Self::checked(self.inner.resized(width, height))
    }

    /// Unit bearing vectors (camera frame) of continuous pixel coordinates
    /// `pixels (N, 2)` (x, y; pixel centres at `+0.5`): `(N, 3)` float64.
    fn bearings<'py>(
        &self,
        py: Python<'py>,
        pixels: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let pixels = arrays::float64(pixels, "pixels", &[Dim::Any("N"), Dim::Fixed(2)])?;
        let camera = self.inner;
        let flat = pixels.slice();
        let out: Vec<[f64; 3]> = py.detach(|| {
            flat.chunks_exact(2)
                .map(|p| camera.bearing_from_pixel(Vector2::new(p[0], p[1])).into())
                .collect()
        });
        arrays::rows_to_numpy(py, &out)
    }

    /// The bearing of every pixel centre: `(H, W, 3)` float64.
    fn bearing_image<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let camera = self.inner;
        let (w, h) = (camera.width(), camera.height());
        let out: Vec<f64> = py.detach(|| {
            let table = camera.bearing_table();
            let mut out = Vec::with_capacity(w as usize * h as usize * 3);
            for row in 0..h {
                for col in 0..w {
                    out.extend_from_slice(table.get(col, row).as_slice());
                }
            }
            out
        });
        arrays::to_numpy(py, out, &[h as usize, w as usize, 3])
    }

    /// Pixel coordinates of direction vectors `bearings (N, 3)` (any length):
    /// `(N, 2)` float64, NaN for directions that do not project (behind a
    /// pinhole camera, zero or non-finite vectors).
    fn project<'py>(
        &self,
        py: Python<'py>,
        bearings: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let bearings = arrays::float64(bearings, "bearings", &[Dim::Any("N"), Dim::Fixed(3)])?;
        let camera = self.inner;
        let flat = bearings.slice();
        let out: Vec<[f64; 2]> = py.detach(|| {
            flat.chunks_exact(3)
                .map(|b| {
                    camera
                        .pixel_from_bearing(Vector3::new(b[0], b[1], b[2]))
                        .map_or([f64::NAN; 2], Into::into)
                })
                .collect()
        });
        arrays::rows_to_numpy(py, &out)
    }

    /// The camera as the JSON object of `camera.json` (a dict).
    #[pyo3(name = "to_dict")]
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, &self.inner)
    }

    fn __repr__(&self) -> String {
        match self.inner {
            CoreCamera::Equirectangular { width, height } => {
                format!("Camera.equirectangular(width={width}, height={height})")
            }
            CoreCamera::Pinhole {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            } => format!(
                "Camera.pinhole(width={width}, height={height}, fx={fx}, fy={fy}, cx={cx}, cy={cy})"
            ),
        }
    }
}

/// A rigid transform `camera_from_world`: `x_cam = R x_world + t` (`gucr.Pose`).
#[pyclass(name = "Pose", module = "gucr._gucr", frozen, from_py_object)]
#[derive(Clone, Copy)]
pub struct Pose {
    /// The core pose.
    pub inner: CorePose,
}

fn vector3(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vector3<f64>> {
    let a = arrays::float64(obj, name, &[Dim::Fixed(3)])?;
    let s = a.slice();
    let v = Vector3::new(s[0], s[1], s[2]);
    if !v.iter().all(|x| x.is_finite()) {
        return Err(errors::value(format!("{name} must be finite, got {v:?}")));
    }
    Ok(v)
}

/// Tolerance of the orthonormality check of a rotation matrix given to `Pose`.
const ROTATION_TOLERANCE: f64 = 1e-6;

#[pymethods]
impl Pose {
    /// A pose from a rotation matrix `(3, 3)` and a translation `(3,)`.
    /// The matrix must be a rotation (orthonormal, determinant +1) within 1e-6.
    #[new]
    #[pyo3(signature = (rotation, translation))]
    fn new(rotation: &Bound<'_, PyAny>, translation: &Bound<'_, PyAny>) -> PyResult<Self> {
        let r = arrays::float64(rotation, "rotation", &[Dim::Fixed(3), Dim::Fixed(3)])?;
        let m = Matrix3::from_row_slice(r.slice());
        if !m.iter().all(|x| x.is_finite()) {
            return Err(errors::value("rotation must be finite"));
        }
        let err = (m * m.transpose() - Matrix3::identity()).abs().max();
        if err > ROTATION_TOLERANCE || m.determinant() < 0.0 {
            return Err(errors::value(format!(
                "rotation must be a rotation matrix (R R^T = I within {ROTATION_TOLERANCE}, det = +1); \
                 got |R R^T - I| = {err:.3e}, det = {:.6}",
                m.determinant()
            )));
        }
        let t = vector3(translation, "translation")?;
        Ok(Self {
            inner: CorePose::from_matrix(&m, t),
        })
    }

    /// The identity pose.
    #[staticmethod]
    fn identity() -> Self {
        Self {
            inner: CorePose::identity(),
        }
    }

    /// A pose from a quaternion `(w, x, y, z)` (normalised here) and a
    /// translation `(3,)`.
    #[staticmethod]
    #[pyo3(signature = (quaternion_wxyz, translation))]
    fn from_quaternion(
        quaternion_wxyz: &Bound<'_, PyAny>,
        translation: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let q = arrays::float64(quaternion_wxyz, "quaternion_wxyz", &[Dim::Fixed(4)])?;
        let q = q.slice();
        let quaternion = Quaternion::new(q[0], q[1], q[2], q[3]);
        let norm = quaternion.norm();
        if !(norm.is_finite() && norm > 1e-12) {
            return Err(errors::value(format!(
                "quaternion_wxyz must be finite and non-zero, got {q:?}"
            )));
        }
        let t = vector3(translation, "translation")?;
        Ok(Self {
            inner: CorePose::from_quaternion(UnitQuaternion::from_quaternion(quaternion), t),
        })
    }

    /// The pose with rotation `R` and camera centre `centre` in the world
    /// (`t = -R c`).
    #[staticmethod]
    #[pyo3(signature = (rotation, centre))]
    fn from_centre(rotation: &Bound<'_, PyAny>, centre: &Bound<'_, PyAny>) -> PyResult<Self> {
        let zero = Self::new(
            rotation,
            &numpy::PyArray1::<f64>::zeros(rotation.py(), 3, false).into_any(),
        )?;
        let c = vector3(centre, "centre")?;
        Ok(Self {
            inner: CorePose::from_centre(zero.inner.rotation, c),
        })
    }

    /// `R`, `(3, 3)` float64.
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let m = self.inner.rotation.matrix();
        let rows: Vec<[f64; 3]> = (0..3).map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]).collect();
        arrays::rows_to_numpy(py, &rows)
    }

    /// `t`, `(3,)` float64.
    #[getter]
    fn translation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::to_numpy(py, self.inner.translation.as_slice().to_vec(), &[3])
    }

    /// The camera centre in the world, `-R^T t`, `(3,)` float64.
    #[getter]
    fn centre<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::to_numpy(py, self.inner.centre_in_world().as_slice().to_vec(), &[3])
    }

    /// The rotation as a unit quaternion `(w, x, y, z)`, `(4,)` float64.
    #[getter]
    fn quaternion_wxyz<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let q = self.inner.quaternion();
        arrays::to_numpy(py, vec![q.w, q.i, q.j, q.k], &[4])
    }

    /// The homogeneous 4x4 matrix, float64.
    #[getter]
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let m = self.inner.to_matrix();
        let rows: Vec<[f64; 4]> = (0..4)
            .map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)], m[(i, 3)]])
            .collect();
        arrays::rows_to_numpy(py, &rows)
    }

    /// The inverse transform (`world_from_camera` of a `camera_from_world`).
    fn inverse(&self) -> Self {
        Self {
            inner: self.inner.inverse(),
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    fn compose(&self, other: &Self) -> Self {
        Self {
            inner: self.inner.compose(&other.inner),
        }
    }

    fn __matmul__(&self, other: &Self) -> Self {
        self.compose(other)
    }

    /// Applies the transform to points `(N, 3)` (or one point `(3,)`).
    fn transform<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let single = arrays::float64(points, "points", &[Dim::Fixed(3)]);
        if let Ok(p) = single {
            let s = p.slice();
            let out = self.inner.transform_point(&Vector3::new(s[0], s[1], s[2]));
            return arrays::to_numpy(py, out.as_slice().to_vec(), &[3]);
        }
        let p = arrays::float64(points, "points", &[Dim::Any("N"), Dim::Fixed(3)])?;
        let pose = self.inner;
        let flat = p.slice();
        let out: Vec<[f64; 3]> = py.detach(|| {
            flat.chunks_exact(3)
                .map(|s| pose.transform_point(&Vector3::new(s[0], s[1], s[2])).into())
                .collect()
        });
        arrays::rows_to_numpy(py, &out)
    }

    /// Distance between the two camera centres (world units).
    fn position_error(&self, other: &Self) -> f64 {
        self.inner.position_error(&other.inner)
    }

    /// Angle of the relative rotation, degrees.
    fn rotation_error_deg(&self, other: &Self) -> f64 {
        self.inner.rotation_error_deg(&other.inner)
    }

    /// The serde form `{"quaternion_wxyz": [...], "translation": [...]}`.
    #[pyo3(name = "to_dict")]
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json::to_python(py, &self.inner)
    }

    /// `Pose(quaternion_wxyz=[...], translation=[...])`.
    pub fn __repr__(&self) -> String {
        let q = self.inner.quaternion();
        let t = self.inner.translation;
        format!(
            "Pose(quaternion_wxyz=[{:.6}, {:.6}, {:.6}, {:.6}], translation=[{:.6}, {:.6}, {:.6}])",
            q.w, q.i, q.j, q.k, t.x, t.y, t.z
        )
    }
}
