//! The whole per-image chain: image → pre-processing → network → labels,
//! probabilities and coordinates → confidence filter → [`localise`]; for a
//! [`PoseNc`](OutputLayout::PoseNc) network, image → network → its pose
//! ([`direct_pose`]).
//!
//! Per [`OutputLayout`], the correspondences handed to RANSAC
//! ([`scene_points`]):
//! * `labels_then_xyz_nchw`: pixels whose argmax label is an instance with
//!   statistics in the map, unwhitened (`S = W_l C + M_l`);
//! * `labels_then_xyz_world_nchw`: the same pixels, their world coordinates
//!   as predicted;
//! * `xyz_world_nchw`: every pixel, labelled [`UNLABELLED`].
//!
//! In all three, non-finite coordinates are skipped and the confidence
//! filter (when the layout has labels) drops pixels first.

use std::path::Path;
use std::time::Instant;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::contract::OutputLayout;
use super::preprocess::{Edges, InputBatch, decode_image, read_image};
use super::{ModelError, Network, NetworkContract, POSE_OUTPUTS, Prediction, RgbImage};
use crate::camera::Camera;
use crate::error::GeometryError;
use crate::labels::LabelId;
use crate::localise::{LocaliseOptions, Localised, localise, localise_scene_points};
use crate::pose::{AbsolutePoseResult, Quality};
use crate::rigid::Pose;
use crate::unwhiten::{InstanceTable, ScenePoint, unwhiten_image};

/// The label given to the scene points of a network without a label head
/// ([`XyzWorldNchw`](OutputLayout::XyzWorldNchw)): label id 0, the first
/// class of the map's table, standing for "not predicted".
pub const UNLABELLED: LabelId = 0;

/// The scene points (world, metres) of a dense prediction, as the layout's
/// rule picks them (see the [module docs](self)); `keep` (one flag per
/// pixel) drops pixels first. Empty for a [`PoseNc`](OutputLayout::PoseNc)
/// prediction.
pub fn scene_points(
    prediction: &Prediction,
    keep: Option<&[bool]>,
    table: &InstanceTable,
) -> Result<Vec<ScenePoint>, GeometryError> {
    let pixels = prediction.pixels();
    if let Some(keep) = keep {
        crate::error::check_same_len("prediction pixels", pixels, "keep mask", keep.len())?;
    }
    let finite = |c: &[f32]| c[0].is_finite() && c[1].is_finite() && c[2].is_finite();
    let point = |i: usize, label: LabelId, c: &[f32]| ScenePoint {
        pixel_index: i,
        label,
        point_in_world: Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])),
    };
    let kept = |i: usize| keep.is_none_or(|k| k[i]);
    match prediction.layout {
        OutputLayout::LabelsThenXyzNchw => {
            unwhiten_image(&prediction.labels, &prediction.whitened_xyz, keep, table)
        }
        OutputLayout::LabelsThenXyzWorldNchw => {
            check_world_len(prediction, pixels)?;
            crate::error::check_same_len(
                "labels",
                prediction.labels.len(),
                "prediction pixels",
                pixels,
            )?;
            Ok(prediction
                .labels
                .iter()
                .zip(prediction.world_xyz.chunks_exact(3))
                .enumerate()
                .filter(|&(i, (&label, c))| kept(i) && table.get(label).is_some() && finite(c))
                .map(|(i, (&label, c))| point(i, label, c))
                .collect())
        }
        OutputLayout::XyzWorldNchw => {
            check_world_len(prediction, pixels)?;
            Ok(prediction
                .world_xyz
                .chunks_exact(3)
                .enumerate()
                .filter(|&(i, c)| kept(i) && finite(c))
                .map(|(i, c)| point(i, UNLABELLED, c))
                .collect())
        }
        OutputLayout::PoseNc => Ok(Vec::new()),
    }
}

fn check_world_len(prediction: &Prediction, pixels: usize) -> Result<(), GeometryError> {
    if prediction.world_xyz.len() == 3 * pixels {
        Ok(())
    } else {
        Err(GeometryError::WrongShape {
            what: "world coordinates",
            expected: format!("{} floats (3 per pixel)", 3 * pixels),
            actual: format!("{} floats", prediction.world_xyz.len()),
        })
    }
}

/// The pose of a [`PoseNc`](OutputLayout::PoseNc) network's output: camera
/// centre `c` (world, metres) then the `camera_from_world` quaternion
/// `w, x, y, z`, normalised here; the pose is `x_cam = R (x_world - c)`.
///
/// There is no RANSAC: the result has no inliers, 0 iterations, and
/// [`Quality`] figures that do not apply (inlier ratio 0, the others NaN).
/// Fails with [`GeometryError::NonFinite`] when a value is NaN or infinite
/// and [`GeometryError::Degenerate`] when the quaternion is (nearly) zero.
pub fn direct_pose(raw: &[f32; POSE_OUTPUTS]) -> Result<AbsolutePoseResult, GeometryError> {
    if let Some(index) = raw.iter().position(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "the network's pose output (centre x, y, z, quaternion w, x, y, z)",
            index,
        });
    }
    let v = raw.map(f64::from);
    let q = Quaternion::new(v[3], v[4], v[5], v[6]);
    if q.norm() < 1e-6 {
        return Err(GeometryError::Degenerate {
            reason: "the network's pose quaternion has (nearly) zero length",
        });
    }
    let rotation = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    let pose = Pose::from_centre(rotation, Vector3::new(v[0], v[1], v[2]));
    Ok(AbsolutePoseResult {
        pose,
        inliers: Vec::new(),
        num_inliers: 0,
        iterations: 0,
        refine_iterations: 0,
        quality: Quality {
            inlier_ratio: 0.0,
            mean_inlier_error_deg: f64::NAN,
            position_sigma_m: f64::NAN,
            rotation_sigma_deg: f64::NAN,
        },
    })
}

/// Where the query image comes from.
#[derive(Debug, Clone, Copy)]
pub enum ImageInput<'a> {
    /// A PNG or JPEG file.
    Path(&'a Path),
    /// Encoded PNG or JPEG bytes; `name` names them in errors.
    Bytes {
        /// The encoded image.
        bytes: &'a [u8],
        /// A name for errors (the file it came from, say).
        name: &'a str,
    },
    /// An image already decoded (no decode time).
    Decoded(&'a RgbImage),
}

/// Options of [`localise_image`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ImageLocaliseOptions {
    /// Pose estimation and subsampling.
    pub localise: LocaliseOptions,
    /// Keep only pixels whose label probability is at least this (`None`:
    /// keep all). Layouts without a label head have no probabilities: the
    /// filter does not apply to them (callers that take it from a user
    /// should refuse it there).
    pub min_probability: Option<f32>,
    /// Pixels that never give a correspondence (0 = masked), e.g. the ego
    /// vehicle and its mount: a mask of the query frame at any size, sampled
    /// at the network's output grid ([`crate::dataset::Plane::sample_nearest`]).
    /// Not serialised: callers record where it came from.
    #[serde(skip)]
    pub mask: Option<std::sync::Arc<crate::dataset::MaskImage>>,
}

/// Seconds spent in each stage of [`localise_image`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimings {
    /// Reading and decoding the image (0 for a decoded one).
    pub decode_secs: f64,
    /// Resizing and normalising it into the network input.
    pub resize_secs: f64,
    /// ONNX Runtime.
    pub inference_secs: f64,
    /// Argmax, softmax, coordinate interleaving, the confidence filter and
    /// the output camera's bearings.
    pub postprocess_secs: f64,
    /// Unwhitening (or picking the world points), RANSAC and refinement;
    /// turning the output into a pose for a direct-pose network.
    pub localise_secs: f64,
}

impl StageTimings {
    /// The sum of the stages.
    pub fn total_secs(&self) -> f64 {
        self.decode_secs
            + self.resize_secs
            + self.inference_secs
            + self.postprocess_secs
            + self.localise_secs
    }
}

/// What [`localise_image`] found.
#[derive(Debug, Clone)]
pub struct ImageLocalisation {
    /// The contract's output layout: with
    /// [`PoseNc`](OutputLayout::PoseNc) the pose is the network's own
    /// ([`direct_pose`]: no correspondences, no RANSAC, quality figures not
    /// applicable).
    pub layout: OutputLayout,
    /// The network's answer at output resolution.
    pub prediction: Prediction,
    /// The camera of the output grid, whose bearings were used.
    pub output_camera: Camera,
    /// The query image's size, pixels.
    pub image_size: (u32, u32),
    /// Output pixels that passed the confidence filter (all when there is
    /// none; 0 for a direct pose).
    pub kept_pixels: usize,
    /// The pose, or why the query could not be localised (too few instance
    /// pixels, no consensus, a non-finite direct pose): a result to report,
    /// not a failure of the run. For a direct pose, `scene_points` and
    /// `used` are empty.
    pub localised: Result<Localised, GeometryError>,
    /// Seconds per stage.
    pub timings: StageTimings,
}

/// A query image decoded and pre-processed, ready for the network: the
/// first stage of [`localise_image`], which needs only the contract (so it
/// can run on other threads while the network works on another image).
#[derive(Debug, Clone)]
pub struct PreparedImage {
    /// The network input (one image).
    pub input: InputBatch,
    /// The query's camera at the image's size.
    pub query_camera: Camera,
    /// The query image's size, pixels.
    pub image_size: (u32, u32),
    /// Decode and resize seconds (the other stages are still zero).
    pub timings: StageTimings,
}

/// Decodes (when needed) and pre-processes a query image for `contract`.
///
/// `camera` is the query's camera at the image's own size; `None` means an
/// equirectangular panorama of whatever size the image has.
pub fn prepare_image(
    contract: &NetworkContract,
    image: ImageInput<'_>,
    camera: Option<&Camera>,
) -> Result<PreparedImage, ModelError> {
    let mut timings = StageTimings::default();
    let started = Instant::now();
    let owned;
    let image = match image {
        ImageInput::Path(path) => {
            owned = read_image(path)?;
            &owned
        }
        ImageInput::Bytes { bytes, name } => {
            owned = decode_image(bytes, name)?;
            &owned
        }
        ImageInput::Decoded(image) => image,
    };
    timings.decode_secs = started.elapsed().as_secs_f64();

    let image_size = (image.width, image.height);
    let query = match camera {
        Some(c) => {
            if (c.width(), c.height()) != image_size {
                return Err(ModelError::WrongShape {
                    what: "query camera",
                    expected: format!("the image's size {}x{}", image_size.0, image_size.1),
                    actual: format!("a camera of {}x{}", c.width(), c.height()),
                });
            }
            c.validate().map_err(|e| ModelError::WrongShape {
                what: "query camera",
                expected: "a valid camera".into(),
                actual: e.to_string(),
            })?;
            *c
        }
        None => Camera::equirectangular(image_size.0, image_size.1),
    };

    let resize_started = Instant::now();
    let mut input = InputBatch::new(contract);
    input.push(contract, image, Edges::for_camera(&query))?;
    timings.resize_secs = resize_started.elapsed().as_secs_f64();
    Ok(PreparedImage {
        input,
        query_camera: query,
        image_size,
        timings,
    })
}

/// A prepared image after the network: its prediction and the timings so
/// far.
#[derive(Debug, Clone)]
pub struct InferredImage {
    /// The network's answer at output resolution.
    pub prediction: Prediction,
    /// The query's camera at the image's size.
    pub query_camera: Camera,
    /// The query image's size, pixels.
    pub image_size: (u32, u32),
    /// Decode, resize, inference and the network's post-processing.
    pub timings: StageTimings,
}

/// Runs the network on a prepared image (the second stage).
pub fn infer_image(
    network: &mut Network,
    prepared: &PreparedImage,
) -> Result<InferredImage, ModelError> {
    let (mut predictions, run) = network.run_timed(&prepared.input)?;
    let mut timings = prepared.timings;
    timings.inference_secs = run.inference_secs;
    timings.postprocess_secs = run.postprocess_secs;
    let prediction = predictions.pop().ok_or_else(|| ModelError::WrongShape {
        what: "network output",
        expected: "one prediction".into(),
        actual: "none".into(),
    })?;
    Ok(InferredImage {
        prediction,
        query_camera: prepared.query_camera,
        image_size: prepared.image_size,
        timings,
    })
}

/// The confidence filter, bearings, unwhitening and pose (the last stage).
pub fn localise_inferred(
    inferred: InferredImage,
    contract: &NetworkContract,
    table: &InstanceTable,
    options: &ImageLocaliseOptions,
) -> ImageLocalisation {
    let InferredImage {
        prediction,
        query_camera,
        image_size,
        mut timings,
    } = inferred;
    let layout = prediction.layout;
    let output_camera = contract.output_camera(&query_camera);
    if let Some(raw) = &prediction.pose {
        let localise_started = Instant::now();
        let localised = direct_pose(raw).map(|result| Localised {
            result,
            scene_points: Vec::new(),
            used: Vec::new(),
        });
        timings.localise_secs = localise_started.elapsed().as_secs_f64();
        return ImageLocalisation {
            layout,
            prediction,
            output_camera,
            image_size,
            kept_pixels: 0,
            localised,
            timings,
        };
    }
    let post_started = Instant::now();
    let confident = options
        .min_probability
        .filter(|_| layout.has_labels())
        .map(|p| prediction.confident(p));
    let unmasked = options.mask.as_deref().map(|mask| {
        let grid = mask.sample_nearest(output_camera.width(), output_camera.height());
        grid.data.iter().map(|&v| v != 0).collect::<Vec<bool>>()
    });
    let keep = match (confident, unmasked) {
        (Some(a), Some(b)) => Some(a.iter().zip(&b).map(|(&x, &y)| x && y).collect()),
        (a, b) => a.or(b),
    };
    let kept_pixels = keep
        .as_ref()
        .map_or(prediction.pixels(), |k| k.iter().filter(|&&b| b).count());
    let bearings = output_camera.bearing_table();
    timings.postprocess_secs += post_started.elapsed().as_secs_f64();

    let localise_started = Instant::now();
    let localised = if layout == OutputLayout::LabelsThenXyzNchw {
        localise(
            &bearings,
            &prediction.labels,
            &prediction.whitened_xyz,
            keep.as_deref(),
            table,
            &options.localise,
        )
    } else {
        scene_points(&prediction, keep.as_deref(), table)
            .and_then(|points| localise_scene_points(&bearings, points, &options.localise))
    };
    timings.localise_secs = localise_started.elapsed().as_secs_f64();
    ImageLocalisation {
        layout,
        prediction,
        output_camera,
        image_size,
        kept_pixels,
        localised,
        timings,
    }
}

/// Localises one query image with a network: [`prepare_image`],
/// [`infer_image`] and [`localise_inferred`] in turn, whatever the
/// contract's [`OutputLayout`].
///
/// `camera` is the query's camera at the image's own size; `None` means an
/// equirectangular panorama (of whatever size the image has). The image is
/// resized whole to the network input, so the output grid's camera is
/// [`NetworkContract::output_camera`] of it. Errors are about the image, the
/// camera or the network; a query that does not localise is reported in
/// [`ImageLocalisation::localised`].
pub fn localise_image(
    network: &mut Network,
    image: ImageInput<'_>,
    camera: Option<&Camera>,
    table: &InstanceTable,
    options: &ImageLocaliseOptions,
) -> Result<ImageLocalisation, ModelError> {
    let prepared = prepare_image(network.contract(), image, camera)?;
    let inferred = infer_image(network, &prepared)?;
    Ok(localise_inferred(
        inferred,
        network.contract(),
        table,
        options,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    #[test]
    fn direct_pose_normalises_and_refuses_bad_values() {
        // 90 degrees about z, unnormalised (length 2).
        let h = std::f32::consts::FRAC_1_SQRT_2 * 2.0;
        let result = direct_pose(&[1.0, 2.0, 3.0, h, 0.0, 0.0, h]).unwrap();
        let c = result.pose.centre_in_world();
        assert!((c - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        let r = result.pose.rotation.matrix();
        let want = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        assert!((r - want).norm() < 1e-6, "{r}");
        assert_eq!((result.num_inliers, result.iterations), (0, 0));
        assert!(result.quality.mean_inlier_error_deg.is_nan());
        let nan = direct_pose(&[0.0, f32::NAN, 0.0, 1.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(
            matches!(nan, GeometryError::NonFinite { index: 1, .. }),
            "{nan}"
        );
        assert!(nan.to_string().contains("pose output"), "{nan}");
        let zero = direct_pose(&[0.0; 7]).unwrap_err();
        assert!(matches!(zero, GeometryError::Degenerate { .. }), "{zero}");
    }

    fn table() -> InstanceTable {
        InstanceTable::new(&[crate::unwhiten::InstanceStats {
            label: 1,
            mean: Vector3::zeros(),
            unwhitening: Matrix3::identity(),
            whitening: Matrix3::identity(),
        }])
    }

    fn dense(layout: OutputLayout, labels: Vec<LabelId>, world_xyz: Vec<f32>) -> Prediction {
        let probability = vec![1.0; labels.len()];
        Prediction {
            layout,
            width: 3,
            height: 1,
            labels,
            probability,
            whitened_xyz: Vec::new(),
            world_xyz,
            pose: None,
        }
    }

    #[test]
    fn world_layouts_pick_their_pixels() {
        let xyz = vec![1.0, 2.0, 3.0, f32::NAN, 0.0, 0.0, 7.0, 8.0, 9.0];
        let all = scene_points(
            &dense(OutputLayout::XyzWorldNchw, Vec::new(), xyz.clone()),
            None,
            &table(),
        )
        .unwrap();
        assert_eq!(
            all.iter().map(|p| p.pixel_index).collect::<Vec<_>>(),
            vec![0, 2]
        );
        assert_eq!(all[1].point_in_world, Vector3::new(7.0, 8.0, 9.0));
        assert!(all.iter().all(|p| p.label == UNLABELLED));
        // With labels: only label 1 (an instance with statistics) counts.
        let labelled = dense(OutputLayout::LabelsThenXyzWorldNchw, vec![1, 1, 0], xyz);
        let points = scene_points(&labelled, None, &table()).unwrap();
        assert_eq!(points.len(), 1);
        assert_eq!(points[0].point_in_world, Vector3::new(1.0, 2.0, 3.0));
        let none = scene_points(&labelled, Some(&[false, true, true]), &table()).unwrap();
        assert!(none.is_empty());
        let short = dense(OutputLayout::XyzWorldNchw, Vec::new(), vec![0.0; 6]);
        assert!(matches!(
            scene_points(&short, None, &table()),
            Err(GeometryError::WrongShape { .. })
        ));
    }
}
