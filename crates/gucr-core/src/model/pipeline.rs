//! The whole per-image chain: image → pre-processing → network → labels,
//! probabilities and whitened coordinates → confidence filter →
//! [`localise`].

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::preprocess::{Edges, InputBatch, decode_image, read_image};
use super::{ModelError, Network, NetworkContract, Prediction, RgbImage};
use crate::camera::Camera;
use crate::error::GeometryError;
use crate::localise::{LocaliseOptions, Localised, localise};
use crate::unwhiten::InstanceTable;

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
    /// keep all).
    pub min_probability: Option<f32>,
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
    /// Unwhitening, RANSAC and refinement.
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
    /// The network's answer at output resolution.
    pub prediction: Prediction,
    /// The camera of the output grid, whose bearings were used.
    pub output_camera: Camera,
    /// The query image's size, pixels.
    pub image_size: (u32, u32),
    /// Output pixels that passed the confidence filter (all when there is
    /// none).
    pub kept_pixels: usize,
    /// The pose, or why the query could not be localised (too few instance
    /// pixels, no consensus): a result to report, not a failure of the run.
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

    let image_size = (image.width(), image.height());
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
    let post_started = Instant::now();
    let keep = options.min_probability.map(|p| prediction.confident(p));
    let kept_pixels = keep
        .as_ref()
        .map_or(prediction.pixels(), |k| k.iter().filter(|&&b| b).count());
    let output_camera = contract.output_camera(&query_camera);
    let bearings = output_camera.bearing_table();
    timings.postprocess_secs += post_started.elapsed().as_secs_f64();

    let localise_started = Instant::now();
    let localised = localise(
        &bearings,
        &prediction.labels,
        &prediction.whitened_xyz,
        keep.as_deref(),
        table,
        &options.localise,
    );
    timings.localise_secs = localise_started.elapsed().as_secs_f64();
    ImageLocalisation {
        prediction,
        output_camera,
        image_size,
        kept_pixels,
        localised,
        timings,
    }
}

/// Localises one query image with a network: [`prepare_image`],
/// [`infer_image`] and [`localise_inferred`] in turn.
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
