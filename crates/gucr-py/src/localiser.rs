//! `gucr.Localiser`: a map's network run on query images, then unwhitening,
//! RANSAC and refinement (`gucr localise --map` for one image at a time),
//! for every output layout of the network contract (a `pose_nc` network's
//! pose is taken as it is).

use std::path::PathBuf;
use std::sync::Arc;

use gucr_core::dataset::{MaskImage, read_mask_any_size};

use gucr_core::label_align::Refine;
use gucr_core::localise::LocaliseOptions;
use gucr_core::map::GMap;
use gucr_core::model::pipeline::{ImageInput, ImageLocaliseOptions, scene_points};
use gucr_core::model::{MapLocaliser, MapLocaliserError, MapLocaliserOptions, RgbImage};
use gucr_core::pose::AbsolutePoseOptions;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::arrays::{self, Dim};
use crate::compute::PoseResult;
use crate::errors;
use crate::geometry::Camera;

/// `Localiser.localise`'s image, copied out of Python so that the GIL can
/// be released while it is localised.
enum OwnedImage {
    Path(PathBuf),
    Bytes(Vec<u8>),
    Decoded(RgbImage),
}

impl OwnedImage {
    /// A path (str or os.PathLike), encoded `bytes`, or an `(H, W, 3)` uint8 array.
    fn from_python(image: &Bound<'_, PyAny>) -> PyResult<Self> {
        if let Ok(b) = image.cast::<PyBytes>() {
            return Ok(Self::Bytes(b.as_bytes().to_vec()));
        }
        if let Ok(path) = image.extract::<PathBuf>() {
            return Ok(Self::Path(path));
        }
        let a = arrays::exact::<u8>(
            image,
            "image",
            "uint8",
            &[Dim::Any("H"), Dim::Any("W"), Dim::Fixed(3)],
        )?;
        let (h, w) = (a.shape[0] as u32, a.shape[1] as u32);
        let img = RgbImage::from_rgb_bytes(w, h, a.slice().to_vec())
            .map_err(|e| errors::value(format!("image: {e}")))?;
        Ok(Self::Decoded(img))
    }
}

/// `Localiser.localise`'s `mask`: a grey PNG's path, or a bool / uint8
/// `(H, W)` array (0 or `False` = masked).
fn mask_image(obj: &Bound<'_, PyAny>) -> PyResult<MaskImage> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        return read_mask_any_size(&path).map_err(|e| errors::dataset(&e));
    }
    let dims = [Dim::Any("H"), Dim::Any("W")];
    let (shape, keep): (Vec<usize>, Vec<u8>) =
        if let Ok(a) = arrays::exact::<bool>(obj, "mask", "bool", &dims) {
            (
                a.shape.clone(),
                a.slice().iter().map(|&k| u8::from(k) * 255).collect(),
            )
        } else {
            let a = arrays::exact::<u8>(obj, "mask", "bool or uint8", &dims)?;
            (a.shape.clone(), a.slice().to_vec())
        };
    if shape[0] == 0 || shape[1] == 0 {
        return Err(errors::value(format!(
            "mask has shape ({}, {}): give at least one pixel",
            shape[0], shape[1]
        )));
    }
    let too_large = |_| errors::value("mask: too large".to_string());
    let (h, w) = (
        u32::try_from(shape[0]).map_err(too_large)?,
        u32::try_from(shape[1]).map_err(too_large)?,
    );
    MaskImage::from_vec(w, h, keep).map_err(|e| errors::geometry(&e))
}

/// A loaded map with its network, ready to localise images.
#[pyclass(name = "Localiser", module = "gucr._gucr", frozen)]
pub struct Localiser {
    inner: MapLocaliser,
    options: ImageLocaliseOptions,
    path: PathBuf,
}

/// The outcome of `Localiser.localise` (`gucr.LocaliseResult`).
#[pyclass(name = "LocaliseResult", module = "gucr._gucr", frozen, get_all)]
pub struct LocaliseResult {
    /// `"ok"` or `"failed"`.
    pub status: &'static str,
    /// Why it failed (`None` when it did not).
    pub reason: Option<String>,
    /// The pose and its support, `None` when it failed. For a `pose_nc`
    /// network: the network's own pose, no inliers, 0 iterations, quality
    /// figures that do not apply (inlier ratio 0, the others NaN).
    pub result: Option<Py<PoseResult>>,
    /// The network contract's output layout (`"labels_then_xyz_nchw"`,
    /// `"labels_then_xyz_world_nchw"`, `"xyz_world_nchw"`, `"pose_nc"`).
    pub layout: &'static str,
    /// Predicted label per output pixel, `(h, w)` uint16; `None` when the
    /// layout has no label head.
    pub labels: Option<Py<PyAny>>,
    /// Softmax probability of that label, `(h, w)` float32; `None` when the
    /// layout has no label head.
    pub probability: Option<Py<PyAny>>,
    /// Predicted scene coordinates, `(h, w, 3)` float32: `S = W_l C + M_l`
    /// of each pixel's label and whitened output, or the world coordinates
    /// of a world layout; NaN where the layout's rule gives no point (off
    /// instances). `(0, 0, 3)` for a `pose_nc` network.
    pub scene_coordinates: Py<PyAny>,
    /// Output pixels that passed the confidence filter.
    pub kept_pixels: usize,
    /// The camera of the output grid.
    pub output_camera: Camera,
    /// Seconds per stage (`decode_secs`, `resize_secs`, `inference_secs`,
    /// `postprocess_secs`, `localise_secs`, `refine_secs`).
    pub timings: Py<PyAny>,
    /// Whether the label refinement replaced RANSAC's pose (`None`: it did
    /// not run).
    pub refined: Option<bool>,
}

#[pymethods]
impl LocaliseResult {
    /// The pose (`camera_from_world`), `None` when it failed.
    #[getter]
    fn pose(&self) -> Option<crate::geometry::Pose> {
        self.result.as_ref().map(|r| r.get().pose)
    }

    fn __repr__(&self) -> String {
        match &self.result {
            Some(r) => format!("LocaliseResult(ok, {})", r.get().__repr__()),
            None => format!(
                "LocaliseResult(failed: {})",
                self.reason.as_deref().unwrap_or("")
            ),
        }
    }
}

#[pymethods]
impl Localiser {
    /// Loads the map `map_path` and its network (ONNX Runtime, found as
    /// `gucr localise` finds it). `intra_threads`: ONNX Runtime threads
    /// (`None`: its default). `min_probability`: keep only pixels whose
    /// label probability is at least this. `max_correspondences`: RANSAC on
    /// at most this many pixels (`None`: all). `seed`, `adaptive`: RANSAC
    /// sampling and early stopping (default: the map's RANSAC options).
    /// `refine`: `"labels"` aligns the predicted building boundaries with
    /// the map's cuboids after RANSAC, `"none"` keeps RANSAC's pose (default:
    /// the map's setting, `gucr map ransac --refine`).
    /// Every output layout runs; `min_probability` needs one with labels.
    #[new]
    #[pyo3(signature = (map_path, *, intra_threads = None, min_probability = None, max_correspondences = Some(20_000), seed = None, adaptive = None, refine = None))]
    #[allow(clippy::too_many_arguments)] // keyword arguments of one constructor
    fn new(
        py: Python<'_>,
        map_path: PathBuf,
        intra_threads: Option<usize>,
        min_probability: Option<f32>,
        max_correspondences: Option<usize>,
        seed: Option<u64>,
        adaptive: Option<bool>,
        refine: Option<String>,
    ) -> PyResult<Self> {
        py.detach(move || {
            let refine = match refine.as_deref() {
                None => None,
                Some("labels") => Some(Refine::Labels),
                Some("none") => Some(Refine::None),
                Some(other) => {
                    return Err(errors::value(format!(
                        "refine={other:?}: use \"labels\", \"none\" or None (the map's setting)"
                    )));
                }
            };
            let map = GMap::open(&map_path).map_err(|e| errors::map(&e))?;
            let localiser = MapLocaliser::open(
                &map,
                &MapLocaliserOptions {
                    min_probability,
                    intra_threads: intra_threads.unwrap_or(0),
                    sessions: 1,
                    refine,
                    ..MapLocaliserOptions::default()
                },
            )
            .map_err(|e| match &e {
                MapLocaliserError::NoNetwork { .. } => {
                    errors::ModelError::new_err(format!("{e} (from Python: gucr.Map.add_network)"))
                }
                MapLocaliserError::NoLabelProbabilities {
                    min_probability: p, ..
                } => errors::value(format!("min_probability={p}: {e}")),
                MapLocaliserError::NoCuboids { .. } => errors::value(format!("refine: {e}")),
                MapLocaliserError::Map(m) => errors::map(m),
                MapLocaliserError::Network { .. } => errors::ModelError::new_err(e.to_string()),
            })?;
            let mut ransac = localiser.ransac().clone();
            if let Some(seed) = seed {
                ransac.seed = seed;
            }
            if let Some(adaptive) = adaptive {
                ransac.adaptive = adaptive;
            }
            ransac.validate().map_err(|e| errors::geometry(&e))?;
            let options = localiser.image_options(LocaliseOptions {
                pose: AbsolutePoseOptions {
                    ransac,
                    ..AbsolutePoseOptions::default()
                },
                max_correspondences,
                ..LocaliseOptions::default()
            });
            Ok(Self {
                inner: localiser,
                options,
                path: map_path,
            })
        })
    }

    /// The map's camera.
    #[getter]
    fn map_camera(&self) -> Camera {
        Camera {
            inner: *self.inner.map_camera(),
        }
    }

    /// The network contract's output layout (`"labels_then_xyz_nchw"`, ...,
    /// `"pose_nc"`).
    #[getter]
    fn layout(&self) -> &'static str {
        self.inner.layout().name()
    }

    /// Localises one image: a path (str or os.PathLike), encoded PNG/JPEG
    /// `bytes`, or a `(H, W, 3)` uint8 RGB array. `camera` is the query's
    /// camera at the image's size (`None`: an equirectangular panorama).
    /// `mask`: pixels that never give a correspondence (the ego vehicle, the
    /// rig), as `gucr localise --mask`: a grey PNG's path (0 = masked) or an
    /// `(H, W)` bool (`False` = masked) or uint8 (0 = masked) array, of any
    /// size (sampled at the network's output grid).
    /// A query that does not localise gives `status == "failed"` with the
    /// reason; unreadable images and network errors raise.
    #[pyo3(signature = (image, camera = None, mask = None))]
    fn localise(
        &self,
        py: Python<'_>,
        image: &Bound<'_, PyAny>,
        camera: Option<Camera>,
        mask: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<LocaliseResult> {
        let owned = OwnedImage::from_python(image)?;
        let camera = camera.map(|c| c.inner);
        let name = self.path.display().to_string();
        let masked;
        let options = match mask {
            None => &self.options,
            Some(m) => {
                masked = ImageLocaliseOptions {
                    mask: Some(Arc::new(mask_image(m)?)),
                    ..self.options.clone()
                };
                &masked
            }
        };
        let mut out = py
            .detach(|| {
                let input = match &owned {
                    OwnedImage::Path(p) => ImageInput::Path(p),
                    OwnedImage::Bytes(b) => ImageInput::Bytes {
                        bytes: b,
                        name: "<bytes>",
                    },
                    OwnedImage::Decoded(img) => ImageInput::Decoded(img),
                };
                self.inner.localise(input, camera.as_ref(), options)
            })
            .map_err(|e| {
                errors::ModelError::new_err(format!("localising with the map {name}: {e}"))
            })?;
        let started = std::time::Instant::now();
        let refined = py
            .detach(|| self.inner.refine_localisation(&mut out))
            .transpose()
            .map_err(|e| errors::geometry(&e))?
            .map(|report| report.accepted);
        let refine_secs = if refined.is_some() {
            started.elapsed().as_secs_f64()
        } else {
            0.0
        };
        let p = &out.prediction;
        let (w, h) = (p.width as usize, p.height as usize);
        // Scene coordinates of every pixel the layout's rule picks, whether
        // or not the pose was found.
        let mut coords = vec![f32::NAN; w * h * 3];
        let points = scene_points(p, None, self.inner.table()).map_err(|e| errors::geometry(&e))?;
        for s in &points {
            let o = &mut coords[3 * s.pixel_index..3 * s.pixel_index + 3];
            o[0] = s.point_in_world.x as f32;
            o[1] = s.point_in_world.y as f32;
            o[2] = s.point_in_world.z as f32;
        }
        let (status, reason, result) = match out.localised {
            Ok(localised) => {
                let r = PoseResult::from_core(py, localised.result)?;
                ("ok", None, Some(Py::new(py, r)?))
            }
            Err(e) => ("failed", Some(e.to_string()), None),
        };
        let timings = PyDict::new(py);
        timings.set_item("decode_secs", out.timings.decode_secs)?;
        timings.set_item("resize_secs", out.timings.resize_secs)?;
        timings.set_item("inference_secs", out.timings.inference_secs)?;
        timings.set_item("postprocess_secs", out.timings.postprocess_secs)?;
        timings.set_item("localise_secs", out.timings.localise_secs)?;
        timings.set_item("refine_secs", refine_secs)?;
        timings.set_item("total_secs", out.timings.total_secs() + refine_secs)?;
        let has_labels = out.layout.has_labels();
        Ok(LocaliseResult {
            status,
            reason,
            result,
            layout: out.layout.name(),
            labels: if has_labels {
                Some(arrays::to_numpy(py, out.prediction.labels, &[h, w])?.unbind())
            } else {
                None
            },
            probability: if has_labels {
                Some(arrays::to_numpy(py, out.prediction.probability, &[h, w])?.unbind())
            } else {
                None
            },
            scene_coordinates: arrays::to_numpy(py, coords, &[h, w, 3])?.unbind(),
            kept_pixels: out.kept_pixels,
            output_camera: Camera {
                inner: out.output_camera,
            },
            timings: timings.into_any().unbind(),
            refined,
        })
    }
}
