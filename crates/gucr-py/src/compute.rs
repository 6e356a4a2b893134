//! Free functions: `unwhiten`, `pnp_ransac`, `instance_stats`,
//! `fit_cuboids`, `project_targets`, `cuboid_targets` and the metrics.

use gucr_core::map::{
    Cuboid, CuboidFitOptions, WhiteningOptions, cuboid_targets as core_cuboid_targets,
    fit_cuboids as core_fit_cuboids, whiten_instances,
};
use gucr_core::metrics::{SceneCoordAccumulator, pose_metrics as core_pose_metrics};
use gucr_core::pose::{
    AbsolutePoseOptions, AbsolutePoseResult, MinimalSolver, RansacOptions, RefineOptions, Residual,
    estimate_absolute_pose,
};
use gucr_core::targets::{NO_POINT, TargetOptions, project_targets as core_project_targets};
use gucr_core::unwhiten::unwhiten_image;
use gucr_core::{InstanceStats, InstanceTable, LabelTable as CoreTable, PointCloud as CoreCloud};
use nalgebra::{Matrix3, Vector2, Vector3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{self, Dim};
use crate::errors;
use crate::geometry::{Camera, Pose};
use crate::labels::LabelTable;
use crate::map::Map;

/// Instance statistics from a `Map` or from a tuple
/// `(labels (K,), mean (K, 3), unwhitening (K, 3, 3))`.
fn instance_table(stats: &Bound<'_, PyAny>) -> PyResult<InstanceTable> {
    if let Ok(map) = stats.cast::<Map>() {
        return Ok(map.get().inner.instance_table());
    }
    let Ok((labels, mean, unwhitening)) =
        stats.extract::<(Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>)>()
    else {
        return Err(errors::value(
            "stats must be a gucr.Map or a tuple (instance_labels (K,) uint16, \
             instance_mean (K, 3), instance_unwhitening (K, 3, 3))",
        ));
    };
    let labels = arrays::exact::<u16>(&labels, "instance_labels", "uint16", &[Dim::Any("K")])?;
    let k = labels.shape[0];
    let mean = arrays::float64(&mean, "instance_mean", &[Dim::Fixed(k), Dim::Fixed(3)])?;
    let w = arrays::float64(
        &unwhitening,
        "instance_unwhitening",
        &[Dim::Fixed(k), Dim::Fixed(3), Dim::Fixed(3)],
    )?;
    let stats: Vec<InstanceStats> = (0..k)
        .map(|i| {
            let m = &mean.slice()[3 * i..3 * i + 3];
            let unwhitening = Matrix3::from_row_slice(&w.slice()[9 * i..9 * i + 9]);
            InstanceStats {
                label: labels.slice()[i],
                mean: Vector3::new(m[0], m[1], m[2]),
                unwhitening,
                whitening: unwhitening
                    .try_inverse()
                    .unwrap_or(Matrix3::from_element(f64::NAN)),
            }
        })
        .collect();
    Ok(InstanceTable::new(&stats))
}

/// Scene coordinates `S = W_l C + M_l` of every pixel of an instance:
/// `labels (H, W)` uint16, whitened `coords (H, W, 3)` float32, and `stats`
/// (a `Map`, or `(instance_labels, instance_mean, instance_unwhitening)`).
/// Returns `(H, W, 3)` float32, NaN where the label is not an instance with
/// statistics or the coordinates are not finite.
#[pyfunction]
#[pyo3(signature = (labels, coords, stats))]
pub fn unwhiten<'py>(
    py: Python<'py>,
    labels: &Bound<'py, PyAny>,
    coords: &Bound<'py, PyAny>,
    stats: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let labels = arrays::exact::<u16>(labels, "labels", "uint16", &[Dim::Any("H"), Dim::Any("W")])?;
    let (h, w) = (labels.shape[0], labels.shape[1]);
    let coords = arrays::exact::<f32>(
        coords,
        "coords",
        "float32",
        &[Dim::Fixed(h), Dim::Fixed(w), Dim::Fixed(3)],
    )?;
    let table = instance_table(stats)?;
    let (l, c) = (labels.slice(), coords.slice());
    let out = py.detach(|| -> Result<Vec<f32>, gucr_core::GeometryError> {
        let points = unwhiten_image(l, c, None, &table)?;
        let mut out = vec![f32::NAN; h * w * 3];
        for p in points {
            let o = &mut out[3 * p.pixel_index..3 * p.pixel_index + 3];
            o[0] = p.point_in_world.x as f32;
            o[1] = p.point_in_world.y as f32;
            o[2] = p.point_in_world.z as f32;
        }
        Ok(out)
    });
    arrays::to_numpy(py, out.map_err(|e| errors::geometry(&e))?, &[h, w, 3])
}

/// The outcome of `pnp_ransac` (`gucr.PoseResult`).
#[pyclass(name = "PoseResult", module = "gucr._gucr", frozen, get_all)]
pub struct PoseResult {
    /// `camera_from_world`.
    pub pose: Pose,
    /// `(N,)` bool: which correspondences are inliers.
    pub inliers: Py<PyAny>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// RANSAC iterations run.
    pub iterations: usize,
    /// Refinement iterations run.
    pub refine_iterations: usize,
    /// `inlier_ratio`, `mean_inlier_error_deg`, `position_sigma_m`,
    /// `rotation_sigma_deg`.
    pub quality: Py<PyAny>,
}

#[pymethods]
impl PoseResult {
    /// `PoseResult(num_inliers=..., iterations=..., pose=...)`.
    pub fn __repr__(&self) -> String {
        format!(
            "PoseResult(num_inliers={}, iterations={}, pose={})",
            self.num_inliers,
            self.iterations,
            self.pose.__repr__()
        )
    }
}

impl PoseResult {
    /// The Python form of a core result.
    pub fn from_core(py: Python<'_>, r: AbsolutePoseResult) -> PyResult<Self> {
        let n = r.inliers.len();
        Ok(Self {
            pose: Pose { inner: r.pose },
            inliers: arrays::to_numpy(py, r.inliers, &[n])?.unbind(),
            num_inliers: r.num_inliers,
            iterations: r.iterations,
            refine_iterations: r.refine_iterations,
            quality: crate::json::to_python(py, &r.quality)?.unbind(),
        })
    }
}

fn rows3(a: &arrays::Checked<'_, f64>) -> Vec<Vector3<f64>> {
    a.slice()
        .chunks_exact(3)
        .map(|p| Vector3::new(p[0], p[1], p[2]))
        .collect()
}

/// The pose from 2D-3D correspondences with RANSAC (P3P or EPnP samples,
/// angular MSAC scoring, local optimisation) and Levenberg-Marquardt
/// refinement on the inliers, all on bearing vectors so that points behind
/// the camera (panoramas) work.
///
/// Give either `bearings (N, 3)` (camera frame, any length) or `pixels (N, 2)`
/// with their `camera`, and `points (N, 3)` in the world. Pixels of a pinhole
/// camera are refined on their reprojection error in pixels (the
/// maximum-likelihood cost for pixel noise); everything else on the angle.
#[pyfunction]
#[pyo3(signature = (
    bearings = None, pixels = None, camera = None, points = None, *,
    threshold_deg = 0.22, max_iterations = 1000, min_iterations = 0, adaptive = true,
    confidence = 0.9999, local_optimisation = true, refine = true, min_inliers = 6,
    solver = "p3p", seed = 0, parallel = true
))]
#[allow(clippy::too_many_arguments, clippy::fn_params_excessive_bools)] // Python keyword arguments
pub fn pnp_ransac(
    py: Python<'_>,
    bearings: Option<&Bound<'_, PyAny>>,
    pixels: Option<&Bound<'_, PyAny>>,
    camera: Option<Camera>,
    points: Option<&Bound<'_, PyAny>>,
    threshold_deg: f64,
    max_iterations: usize,
    min_iterations: usize,
    adaptive: bool,
    confidence: f64,
    local_optimisation: bool,
    refine: bool,
    min_inliers: usize,
    solver: &str,
    seed: u64,
    parallel: bool,
) -> PyResult<PoseResult> {
    let Some(points) = points else {
        return Err(errors::value("points (N, 3) is required"));
    };
    let points = arrays::float64(points, "points", &[Dim::Any("N"), Dim::Fixed(3)])?;
    let n = points.shape[0];
    // Pixels of a pinhole camera are refined on their reprojection error,
    // the maximum-likelihood cost for pixel noise; bearings on the angle.
    let (bearings, residual): (Vec<Vector3<f64>>, Residual) = match (bearings, pixels, camera) {
        (Some(b), None, None) => (
            rows3(&arrays::float64(
                b,
                "bearings",
                &[Dim::Fixed(n), Dim::Fixed(3)],
            )?),
            Residual::Angular,
        ),
        (None, Some(p), Some(camera)) => {
            let p = arrays::float64(p, "pixels", &[Dim::Fixed(n), Dim::Fixed(2)])?;
            (
                p.slice()
                    .chunks_exact(2)
                    .map(|q| camera.inner.bearing_from_pixel(Vector2::new(q[0], q[1])))
                    .collect(),
                Residual::for_pixels_of(&camera.inner),
            )
        }
        _ => {
            return Err(errors::value(
                "give either bearings (N, 3), or pixels (N, 2) and their camera",
            ));
        }
    };
    let solver = match solver {
        "p3p" => MinimalSolver::P3p,
        "epnp" => MinimalSolver::Epnp { sample_size: 6 },
        other => {
            return Err(errors::value(format!(
                "solver must be \"p3p\" or \"epnp\", got {other:?}"
            )));
        }
    };
    let options = AbsolutePoseOptions {
        ransac: RansacOptions {
            max_iterations,
            min_iterations,
            threshold_deg,
            solver,
            adaptive,
            confidence,
            local_optimisation,
            seed,
            parallel,
            min_inliers,
        },
        refine: RefineOptions {
            enabled: refine,
            residual,
            ..RefineOptions::default()
        },
    };
    let points = rows3(&points);
    let result = py
        .detach(|| estimate_absolute_pose(&bearings, &points, &options))
        .map_err(|e| errors::geometry(&e))?;
    PoseResult::from_core(py, result)
}

/// `label_image` checked as the `(H, W)` uint16 label image of `camera`,
/// with `H` and `W`.
fn label_image_of<'py>(
    camera: &Camera,
    label_image: &Bound<'py, PyAny>,
) -> PyResult<(arrays::Checked<'py, u16>, usize, usize)> {
    let (h, w) = (
        camera.inner.height() as usize,
        camera.inner.width() as usize,
    );
    let checked = arrays::exact::<u16>(
        label_image,
        "label_image",
        "uint16",
        &[Dim::Fixed(h), Dim::Fixed(w)],
    )?;
    Ok((checked, h, w))
}

/// A core point cloud from arrays (no colours).
fn cloud(positions: &Bound<'_, PyAny>, labels: &Bound<'_, PyAny>) -> PyResult<CoreCloud> {
    let p = arrays::float64(positions, "positions", &[Dim::Any("P"), Dim::Fixed(3)])?;
    let n = p.shape[0];
    let l = arrays::exact::<u16>(labels, "labels", "uint16", &[Dim::Fixed(n)])?;
    Ok(CoreCloud {
        positions: p
            .slice()
            .chunks_exact(3)
            .map(|v| Vector3::new(v[0] as f32, v[1] as f32, v[2] as f32))
            .collect(),
        colours: vec![[0; 3]; n],
        labels: l.slice().to_vec(),
    })
}

fn flat_matrices(stats: &[InstanceStats], pick: fn(&InstanceStats) -> Matrix3<f64>) -> Vec<f64> {
    stats
        .iter()
        .flat_map(|s| {
            let m = pick(s);
            (0..3).flat_map(move |r| (0..3).map(move |c| m[(r, c)]))
        })
        .collect()
}

/// Whitening statistics of every instance of `label_table` from labelled
/// points (`positions (P, 3)`, `labels (P,)` uint16): a dict with `label
/// (K,)`, `mean (K, 3)`, `unwhitening (K, 3, 3)` (`W_l`), `whitening (K, 3,
/// 3)`, `point_count (K,)`, `std_devs_m (K, 3)` and `without_points` (the
/// instances with no point).
#[pyfunction]
#[pyo3(signature = (positions, labels, label_table, *, min_std_m = 0.05, max_condition = 100.0))]
pub fn instance_stats<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    label_table: &LabelTable,
    min_std_m: f64,
    max_condition: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let cloud = cloud(positions, labels)?;
    let options = WhiteningOptions {
        min_std_m,
        max_condition,
    };
    let table: &CoreTable = &label_table.inner;
    let w = py
        .detach(|| whiten_instances(&cloud, table, &options))
        .map_err(|e| errors::map(&e))?;
    let k = w.stats.len();
    let d = PyDict::new(py);
    let labels: Vec<u16> = w.stats.iter().map(|s| s.label).collect();
    d.set_item("label", arrays::to_numpy(py, labels, &[k])?)?;
    let mean: Vec<[f64; 3]> = w.stats.iter().map(|s| s.mean.into()).collect();
    d.set_item("mean", arrays::rows_to_numpy(py, &mean)?)?;
    d.set_item(
        "unwhitening",
        arrays::to_numpy(py, flat_matrices(&w.stats, |s| s.unwhitening), &[k, 3, 3])?,
    )?;
    d.set_item(
        "whitening",
        arrays::to_numpy(py, flat_matrices(&w.stats, |s| s.whitening), &[k, 3, 3])?,
    )?;
    let counts: Vec<u64> = w.summaries.iter().map(|s| s.point_count as u64).collect();
    d.set_item(
        "point_count",
        arrays::to_numpy(py, counts, &[w.summaries.len()])?,
    )?;
    let stds: Vec<[f64; 3]> = w.summaries.iter().map(|s| s.std_devs_m).collect();
    d.set_item("std_devs_m", arrays::rows_to_numpy(py, &stds)?)?;
    let n = w.without_points.len();
    d.set_item(
        "without_points",
        arrays::to_numpy(py, w.without_points, &[n])?,
    )?;
    Ok(d)
}

/// Upright minimum-footprint cuboids fitted to every instance of
/// `label_table` that has points: a dict of arrays `label (C,)`, `centre (C,
/// 3)`, `half_extents (C, 3)`, `yaw (C,)` as `Map.cuboids()`.
#[pyfunction]
#[pyo3(signature = (positions, labels, label_table, *, outlier_fraction = 0.0))]
pub fn fit_cuboids<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    label_table: &LabelTable,
    outlier_fraction: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let cloud = cloud(positions, labels)?;
    let table: &CoreTable = &label_table.inner;
    let cuboids = py
        .detach(|| core_fit_cuboids(&cloud, table, &CuboidFitOptions { outlier_fraction }))
        .map_err(|e| errors::map(&e))?;
    crate::map::cuboids_dict(py, &cuboids)
}

/// Per-pixel training targets by projecting the labelled cloud into a view
/// (the paper's rule: each instance point claims the pixel it lands on when
/// the pixel has its label; the nearest point wins).
///
/// `label_image (H, W)` uint16 is the view's label image, `points (P, 3)` and
/// `point_labels (P,)` uint16 the cloud, `is_instance` the label table's mask
/// (a `LabelTable` or `(L,)` bool). Returns a dict: `coords (H, W, 3)`
/// float32 (NaN without a target), `point_index (H, W)` int64 (-1 without
/// one) and `counts` (a dict of the projection's statistics).
#[pyfunction]
#[pyo3(signature = (camera, pose, label_image, points, point_labels, is_instance, *, splat_radius = 0))]
#[allow(clippy::too_many_arguments)] // Python keyword arguments
pub fn project_targets<'py>(
    py: Python<'py>,
    camera: Camera,
    pose: Pose,
    label_image: &Bound<'py, PyAny>,
    points: &Bound<'py, PyAny>,
    point_labels: &Bound<'py, PyAny>,
    is_instance: &Bound<'py, PyAny>,
    splat_radius: u32,
) -> PyResult<Bound<'py, PyDict>> {
    let (label_image, h, w) = label_image_of(&camera, label_image)?;
    let cloud = cloud(points, point_labels)?;
    let mask: Vec<bool> = if let Ok(table) = is_instance.cast::<LabelTable>() {
        table.get().inner.instance_mask()
    } else {
        arrays::exact::<bool>(is_instance, "is_instance", "bool", &[Dim::Any("L")])?
            .slice()
            .to_vec()
    };
    let li = label_image.slice();
    let targets = py
        .detach(|| {
            core_project_targets(
                &camera.inner,
                &pose.inner,
                li,
                &cloud.positions,
                &cloud.labels,
                &mask,
                &TargetOptions { splat_radius },
            )
        })
        .map_err(|e| errors::geometry(&e))?;
    let d = PyDict::new(py);
    let coords: Vec<f32> = targets.coords.iter().flatten().copied().collect();
    d.set_item("coords", arrays::to_numpy(py, coords, &[h, w, 3])?)?;
    let index: Vec<i64> = targets
        .point_index
        .iter()
        .map(|&i| if i == NO_POINT { -1 } else { i64::from(i) })
        .collect();
    d.set_item("point_index", arrays::to_numpy(py, index, &[h, w])?)?;
    let c = targets.counts;
    let counts = PyDict::new(py);
    counts.set_item("points", c.points)?;
    counts.set_item("instance_points", c.instance_points)?;
    counts.set_item("projected", c.projected)?;
    counts.set_item("behind", c.behind)?;
    counts.set_item("label_matches", c.label_matches)?;
    counts.set_item("instance_pixels", c.instance_pixels)?;
    counts.set_item("target_pixels", c.target_pixels)?;
    d.set_item("counts", counts)?;
    Ok(d)
}

/// Cuboids from a `Map` (its cuboids) or a dict of arrays as `Map.cuboids()`
/// returns (`label`, `centre`, `half_extents`, `yaw`).
fn cuboid_list(cuboids: &Bound<'_, PyAny>) -> PyResult<Vec<Cuboid>> {
    if let Ok(map) = cuboids.cast::<Map>() {
        return match map.get().inner.cuboids() {
            Some(c) if !c.is_empty() => Ok(c.to_vec()),
            _ => Err(errors::value(
                "the map holds no cuboids; build one with `gucr map build DATABASE --cuboids \
                 --out CUBOIDS.gmap` (or gucr.Map.build(dataset, out, cuboids=True))",
            )),
        };
    }
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        cuboids.get_item(key).map_err(|_| {
            errors::value(format!(
                "cuboids must be a gucr.Map or a dict with label (C,), centre (C, 3), \
                 half_extents (C, 3) and yaw (C,) as Map.cuboids() returns; `{key}` is missing"
            ))
        })
    };
    let labels = arrays::exact::<u16>(
        &get("label")?,
        "cuboids['label']",
        "uint16",
        &[Dim::Any("C")],
    )?;
    let n = labels.shape[0];
    let centre = arrays::float64(
        &get("centre")?,
        "cuboids['centre']",
        &[Dim::Fixed(n), Dim::Fixed(3)],
    )?;
    let half = arrays::float64(
        &get("half_extents")?,
        "cuboids['half_extents']",
        &[Dim::Fixed(n), Dim::Fixed(3)],
    )?;
    let yaw = arrays::float64(&get("yaw")?, "cuboids['yaw']", &[Dim::Fixed(n)])?;
    Ok((0..n)
        .map(|i| {
            let c = &centre.slice()[3 * i..3 * i + 3];
            let h = &half.slice()[3 * i..3 * i + 3];
            Cuboid {
                label: labels.slice()[i],
                centre: Vector3::new(c[0], c[1], c[2]),
                half_extents: Vector3::new(h[0], h[1], h[2]),
                yaw: yaw.slice()[i],
            }
        })
        .collect())
}

/// Per-pixel training targets by ray casting cuboids (the paper's
/// approximate maps): each pixel's ray is cut with the cuboid of the pixel's
/// own instance, the first surface point in front of the camera is its
/// target.
///
/// `label_image (H, W)` uint16 is the view's label image, `cuboids` a `Map`
/// or a dict as `Map.cuboids()` returns. Returns a dict: `coords (H, W, 3)`
/// float32 (NaN without a target), `depth (H, W)` float32 (the distance
/// along the ray, NaN without), `pixels_with_cuboid` and `hits`.
#[pyfunction]
#[pyo3(signature = (camera, pose, label_image, cuboids))]
pub fn cuboid_targets<'py>(
    py: Python<'py>,
    camera: Camera,
    pose: Pose,
    label_image: &Bound<'py, PyAny>,
    cuboids: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let (label_image, h, w) = label_image_of(&camera, label_image)?;
    let cuboids = cuboid_list(cuboids)?;
    let li = label_image.slice();
    let targets = py
        .detach(|| core_cuboid_targets(&camera.inner, &pose.inner, li, &cuboids))
        .map_err(|e| errors::map(&e))?;
    let d = PyDict::new(py);
    let coords: Vec<f32> = targets.coords.iter().flatten().copied().collect();
    d.set_item("coords", arrays::to_numpy(py, coords, &[h, w, 3])?)?;
    d.set_item("depth", arrays::to_numpy(py, targets.depth_m, &[h, w])?)?;
    d.set_item("pixels_with_cuboid", targets.pixels_with_cuboid)?;
    d.set_item("hits", targets.hits)?;
    Ok(d)
}

/// `obj` (any real array of shape `(..., 3)`) as float64 rows `(N, 3)` and
/// its original shape.
fn xyz_rows<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<(arrays::Checked<'py, f64>, Vec<usize>)> {
    let np = obj.py().import("numpy")?;
    let a = np.call_method1("asarray", (obj, "float64")).map_err(|e| {
        errors::value(format!(
            "{name} must be a real-valued array of shape (..., 3): {e}"
        ))
    })?;
    let shape: Vec<usize> = a.getattr("shape")?.extract()?;
    if shape.last() != Some(&3) {
        return Err(errors::value(format!(
            "{name} must have shape (..., 3), got shape {shape:?}"
        )));
    }
    let rows = a.call_method1("reshape", ((-1i64, 3i64),))?;
    Ok((
        arrays::float64(&rows, name, &[Dim::Any("N"), Dim::Fixed(3)])?,
        shape,
    ))
}

/// The paper's scene-coordinate accuracy of predictions `pred` against
/// ground truth `truth`, both `(..., 3)` of the same shape. Pixels where
/// `truth` is not finite (no ground truth) or `mask` (same shape without the
/// last axis) is False are left out; a non-finite prediction counts as
/// wrong. Keys: `n_pixels`, `pct_within_0_5m`, `pct_within_1m`,
/// `pct_within_3m`, `mean_dist_within_3m` (None without pixels).
#[pyfunction]
#[pyo3(signature = (pred, truth, mask = None))]
pub fn scene_coordinate_metrics<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    truth: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let (pred, pred_shape) = xyz_rows(pred, "pred")?;
    let (truth, truth_shape) = xyz_rows(truth, "truth")?;
    if pred_shape != truth_shape {
        return Err(errors::value(format!(
            "pred and truth must have the same shape, got {pred_shape:?} and {truth_shape:?}"
        )));
    }
    let n = pred.shape[0];
    let keep: Option<Vec<bool>> = match mask {
        None => None,
        Some(m) => {
            let dims: Vec<Dim> = pred_shape[..pred_shape.len() - 1]
                .iter()
                .map(|&d| Dim::Fixed(d))
                .collect();
            let m = arrays::exact::<bool>(m, "mask", "bool", &dims)?;
            Some(m.slice().to_vec())
        }
    };
    let (p, t) = (pred.slice(), truth.slice());
    let summary = py.detach(|| {
        let mut acc = SceneCoordAccumulator::default();
        for i in 0..n {
            if keep.as_ref().is_some_and(|k| !k[i]) {
                continue;
            }
            let b = Vector3::new(t[3 * i], t[3 * i + 1], t[3 * i + 2]);
            if !b.iter().all(|v| v.is_finite()) {
                continue;
            }
            let a = Vector3::new(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
            let d = (a - b).norm();
            acc.add(if d.is_finite() { d } else { f64::INFINITY });
        }
        acc.summary()
    });
    crate::json::to_python(py, &summary)
}

/// The paper's pose accuracy over queries: `estimates` (a list of `Pose`,
/// `None` for a query that did not localise) against `truths`. Keys:
/// `n_queries`, `n_failed`, `median_position_error_m`,
/// `median_rotation_error_deg`, `p95_position_error_m`,
/// `p95_rotation_error_deg`.
#[pyfunction]
pub fn pose_metrics(
    py: Python<'_>,
    estimates: Vec<Option<Pose>>,
    truths: Vec<Pose>,
) -> PyResult<Bound<'_, PyAny>> {
    if estimates.len() != truths.len() {
        return Err(errors::value(format!(
            "estimates has {} entries but truths has {}",
            estimates.len(),
            truths.len()
        )));
    }
    let e: Vec<_> = estimates.into_iter().map(|p| p.map(|p| p.inner)).collect();
    let t: Vec<_> = truths.into_iter().map(|p| p.inner).collect();
    crate::json::to_python(py, &core_pose_metrics(&e, &t))
}
