//! Running the network: ONNX inference with ONNX Runtime (`ort`).
//!
//! The network predicts, per output pixel, `L` panoptic label logits and the
//! 3 whitened instance coordinates (the paper's `3 + L` channels), or one of
//! the other [`OutputLayout`]s (world coordinates with or without labels, a
//! direct pose) that the trainer's other losses export. This module
//! * finds and loads ONNX Runtime ([`ortlib`]),
//! * describes and checks what a network takes and gives ([`contract`]),
//! * turns images into network input ([`preprocess`]) and network output into
//!   labels, probabilities and coordinates ([`postprocess`](mod@postprocess)),
//! * runs a [`Network`] on a batch, and chains it all into one localisation
//!   per image ([`pipeline`]);
//! * opens a map with its network ([`MapLocaliser`](map_localiser::MapLocaliser)).
//!
//! ```no_run
//! use gucr_core::model::{Network, NetworkContract, NetworkOptions, pipeline};
//! # fn demo(onnx: &[u8], contract: NetworkContract, table: &gucr_core::InstanceTable)
//! #     -> Result<(), Box<dyn std::error::Error>> {
//! let mut network = Network::from_bytes(onnx, "city.gmap", contract, &NetworkOptions::default())?;
//! let out = pipeline::localise_image(
//!     &mut network,
//!     pipeline::ImageInput::Path("query.jpg".as_ref()),
//!     None, // an equirectangular panorama
//!     table,
//!     &pipeline::ImageLocaliseOptions::default(),
//! )?;
//! println!("{:?} in {:.3} s", out.localised.map(|l| l.result.pose), out.timings.total_secs());
//! # Ok(()) }
//! ```

pub mod contract;
#[cfg(feature = "onnx")]
pub mod map_localiser;
pub mod onnx_scan;
pub mod ortlib;
#[cfg(feature = "onnx")]
pub mod pipeline;
pub mod postprocess;
pub mod preprocess;

#[cfg(feature = "onnx")]
use std::path::Path;
use std::path::PathBuf;
#[cfg(feature = "onnx")]
use std::time::Instant;

#[cfg(feature = "onnx")]
use ort::session::Session;
#[cfg(feature = "onnx")]
use ort::value::TensorRef;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use contract::{
    ChannelOrder, ModelShape, NetworkContract, OutputLayout, POSE_OUTPUTS, ResizeFilter,
    TensorInfo, check_model,
};
#[cfg(feature = "onnx")]
pub use map_localiser::{MapLocaliser, MapLocaliserError, MapLocaliserOptions};
#[cfg(feature = "onnx")]
pub use ortlib::runtime;
pub use ortlib::{FoundLibrary, LibraryError, LibrarySource};
pub use postprocess::{Prediction, postprocess, postprocess_layout};
pub use preprocess::{Edges, InputBatch, decode_image, preprocess_into, read_image};

/// The image type that pre-processing takes: the dataset's 8-bit RGB
/// [`Plane`](crate::dataset::Plane), one type for every RGB image in gucr.
pub use crate::dataset::RgbImage;

/// Errors of loading and running a network and of pre-processing images.
#[derive(Debug, Error)]
pub enum ModelError {
    /// ONNX Runtime could not be found or loaded; the message says how to
    /// install it.
    #[error(transparent)]
    Library(#[from] LibraryError),
    /// The ONNX model file could not be read.
    #[error("cannot read the ONNX model {}: {reason}; check the path", .path.display())]
    ModelRead {
        /// The file.
        path: PathBuf,
        /// What the system said.
        reason: String,
    },
    /// ONNX Runtime refused the model (corrupt or truncated bytes, an
    /// operator it lacks, an opset too new): re-export it.
    #[error(
        "ONNX Runtime cannot load the model {source_name}: {reason}; re-export the network (opset 17 or newer, ONNX IR 9 or older) or rebuild the map"
    )]
    InvalidModel {
        /// The file, or what held the bytes.
        source_name: String,
        /// What ONNX Runtime said.
        reason: String,
    },
    /// A contract field is out of range.
    #[error("invalid network contract field {field}: {reason}; fix the exporter's contract")]
    InvalidContract {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The model does not have a tensor the contract names.
    #[error("the model has no {kind} named `{name}` (it has: {}); the contract and the model disagree: re-export one of them", .available.join(", "))]
    MissingTensor {
        /// `input` or `output`.
        kind: &'static str,
        /// The name the contract gives.
        name: String,
        /// The names the model has.
        available: Vec<String>,
    },
    /// The model's declared or actual tensors differ from the contract.
    #[error(
        "{what}: the contract says {contract}, the model has {model}; the contract and the model disagree: re-export one of them"
    )]
    ContractMismatch {
        /// What differs.
        what: String,
        /// What the contract says.
        contract: String,
        /// What the model has.
        model: String,
    },
    /// ONNX Runtime failed while creating a session or running it.
    #[error("ONNX Runtime failed to {context}: {reason}")]
    Runtime {
        /// What was being done.
        context: String,
        /// What ONNX Runtime said.
        reason: String,
    },
    /// An image file could not be read.
    #[error("cannot read image {}: {reason}; check the path", .path.display())]
    ImageRead {
        /// The file.
        path: PathBuf,
        /// What the system said.
        reason: String,
    },
    /// Image bytes could not be decoded: corrupt, truncated or not PNG/JPEG.
    #[error(
        "cannot decode image {name}: {reason}; the file is corrupt, truncated or not a PNG/JPEG: re-encode or replace it"
    )]
    ImageDecode {
        /// The file name, or what held the bytes.
        name: String,
        /// What the decoder said.
        reason: String,
    },
    /// An array passed in does not have the expected shape.
    #[error("wrong shape for {what}: expected {expected}, got {actual}")]
    WrongShape {
        /// Which array.
        what: &'static str,
        /// What was expected.
        expected: String,
        /// What was given.
        actual: String,
    },
}

#[cfg(feature = "onnx")]
fn runtime_error(context: impl Into<String>) -> impl FnOnce(ort::Error) -> ModelError {
    let context = context.into();
    move |e| ModelError::Runtime {
        context,
        reason: e.to_string(),
    }
}

/// Options of [`Network`] sessions.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct NetworkOptions {
    /// Threads ONNX Runtime uses inside one operator; 0 (the default) lets
    /// it choose (one per physical core).
    pub intra_threads: usize,
    /// Let ONNX Runtime's intra-op threads spin between operators instead
    /// of sleeping (its own default). Off here: spinning threads take the
    /// cores that decoding and RANSAC of other queries run on: on two busy
    /// cores `gucr localise` ran 1.3-1.6x faster without it, on idle ones
    /// about the same (bench/README.md). Worth trying only where inference
    /// runs alone on its cores.
    pub spin: bool,
}

/// Seconds spent in a [`Network::run_timed`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RunTimings {
    /// In ONNX Runtime.
    pub inference_secs: f64,
    /// Turning its output into [`Prediction`]s.
    pub postprocess_secs: f64,
}

#[cfg(feature = "onnx")]
/// A loaded network, checked against its contract.
pub struct Network {
    session: Session,
    contract: NetworkContract,
    shape: ModelShape,
    source_name: String,
}

#[cfg(feature = "onnx")]
impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Network")
            .field("source", &self.source_name)
            .field("contract", &self.contract)
            .field("shape", &self.shape)
            .finish_non_exhaustive()
    }
}

#[cfg(feature = "onnx")]
fn tensor_info(outlet: &ort::value::Outlet) -> TensorInfo {
    let dtype = outlet.dtype();
    TensorInfo {
        name: outlet.name().to_owned(),
        element_type: dtype.tensor_type().map(|t| t.to_string()),
        dims: dtype
            .tensor_shape()
            .map(|s| {
                s.iter()
                    .map(|&d| usize::try_from(d).ok().filter(|_| d >= 0))
                    .collect()
            })
            .unwrap_or_default(),
    }
}

/// Refuses a model that keeps tensor data in other files ([`onnx_scan`]):
/// ONNX Runtime would read whatever file the model names.
#[cfg(feature = "onnx")]
fn refuse_external_data(onnx: &[u8], source_name: &str) -> Result<(), ModelError> {
    let invalid = |reason: String| ModelError::InvalidModel {
        source_name: source_name.to_owned(),
        reason,
    };
    let external = onnx_scan::external_tensors(onnx)
        .map_err(|e| invalid(format!("not a well-formed ONNX protobuf: {}", e.0)))?;
    if let Some(t) = external.first() {
        return Err(invalid(format!(
            "{} tensor(s) keep their data in other files (the first, `{}`, in {}); gucr never \
             lets a model read files it names, a map's network must hold its weights: export \
             it without external data (onnx.save(..., save_as_external_data=False))",
            external.len(),
            t.name,
            t.location
                .as_deref()
                .map_or_else(|| "an unnamed file".to_owned(), |l| format!("{l:?}"))
        )));
    }
    Ok(())
}

#[cfg(feature = "onnx")]
impl Network {
    /// Loads a network from ONNX bytes (as the map embeds them) and checks it
    /// against `contract`. `source_name` names the bytes in errors (the map
    /// file, say).
    pub fn from_bytes(
        onnx: &[u8],
        source_name: &str,
        contract: NetworkContract,
        options: &NetworkOptions,
    ) -> Result<Self, ModelError> {
        Self::load(onnx, contract, options, source_name.to_owned())
    }

    /// Loads a network from an ONNX file and checks it against `contract`.
    pub fn from_file(
        path: &Path,
        contract: NetworkContract,
        options: &NetworkOptions,
    ) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::ModelRead {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::load(&bytes, contract, options, path.display().to_string())
    }

    fn load(
        onnx: &[u8],
        contract: NetworkContract,
        options: &NetworkOptions,
        source_name: String,
    ) -> Result<Self, ModelError> {
        contract.validate()?;
        refuse_external_data(onnx, &source_name)?;
        let runtime = runtime()?;
        let mut builder = Session::builder(&runtime.environment)
            .map_err(runtime_error("create a session builder"))?;
        if options.intra_threads > 0 {
            builder = builder
                .with_intra_threads(options.intra_threads)
                .map_err(|e| ModelError::Runtime {
                    context: format!("set {} intra-op threads", options.intra_threads),
                    reason: e.to_string(),
                })?;
        }
        builder =
            builder
                .with_intra_op_spinning(options.spin)
                .map_err(|e| ModelError::Runtime {
                    context: format!("set intra-op spinning to {}", options.spin),
                    reason: e.to_string(),
                })?;
        let session = builder
            .commit_from_memory(onnx)
            .map_err(|e| ModelError::InvalidModel {
                source_name: source_name.clone(),
                reason: e.to_string(),
            })?;
        let inputs: Vec<TensorInfo> = session.inputs().iter().map(tensor_info).collect();
        let outputs: Vec<TensorInfo> = session.outputs().iter().map(tensor_info).collect();
        let shape = check_model(&contract, &inputs, &outputs)?;
        Ok(Self {
            session,
            contract,
            shape,
            source_name,
        })
    }

    /// The contract the network was checked against.
    pub fn contract(&self) -> &NetworkContract {
        &self.contract
    }

    /// The contract's output layout.
    pub fn layout(&self) -> OutputLayout {
        self.contract.output_layout
    }

    /// The batch size the model fixes, `None` when it takes any.
    pub fn static_batch(&self) -> Option<usize> {
        self.shape.static_batch
    }

    /// A new, empty batch for this network.
    pub fn batch(&self) -> InputBatch {
        InputBatch::new(&self.contract)
    }

    /// Runs the network and gives its raw output for all images, in the
    /// contract's layout (`[N, num_labels + 3, H / s, W / s]` for
    /// `labels_then_xyz_nchw`, `[N, 7]` for `pose_nc`, ...).
    pub fn infer(&mut self, batch: &InputBatch) -> Result<Vec<f32>, ModelError> {
        let mut out = Vec::new();
        self.run_with(batch, |_, planes| out.extend_from_slice(planes))?;
        Ok(out)
    }

    /// Runs the network on one or several images: per image, what the
    /// contract's layout gives (the label map and its probabilities at output
    /// resolution and the coordinates, or the raw pose); see
    /// [`postprocess_layout`].
    pub fn run(&mut self, batch: &InputBatch) -> Result<Vec<Prediction>, ModelError> {
        self.run_timed(batch).map(|(p, _)| p)
    }

    /// [`run`](Self::run), with the seconds spent in inference and in
    /// post-processing.
    pub fn run_timed(
        &mut self,
        batch: &InputBatch,
    ) -> Result<(Vec<Prediction>, RunTimings), ModelError> {
        let (layout, l, w, h) = (
            self.contract.output_layout,
            self.contract.num_labels as usize,
            self.contract.output_width(),
            self.contract.output_height(),
        );
        let mut predictions = Vec::with_capacity(batch.len());
        let timings = self.run_with(batch, |_, planes| {
            predictions.push(postprocess_layout(layout, planes, l, w, h));
        })?;
        Ok((predictions, timings))
    }

    /// Runs the batch in chunks the model accepts and calls `each` with every
    /// image's output planes; the time inside `each` is post-processing.
    fn run_with(
        &mut self,
        batch: &InputBatch,
        mut each: impl FnMut(usize, &[f32]),
    ) -> Result<RunTimings, ModelError> {
        let contract = &self.contract;
        if (batch.width(), batch.height()) != (contract.input_width, contract.input_height) {
            return Err(ModelError::WrongShape {
                what: "input batch",
                expected: format!(
                    "images of {}x{} (the contract's input)",
                    contract.input_width, contract.input_height
                ),
                actual: format!("{}x{}", batch.width(), batch.height()),
            });
        }
        let n = batch.len();
        let per_image = batch.image_len();
        let chunk = self.shape.static_batch.unwrap_or(n.max(1));
        let out_per_image = contract.output_len();
        let dims = |k: usize| {
            [
                k,
                3,
                contract.input_height as usize,
                contract.input_width as usize,
            ]
        };
        let mut timings = RunTimings::default();
        let mut padded = Vec::new();
        let mut first = 0;
        while first < n {
            let take = chunk.min(n - first);
            let data = &batch.as_slice()[first * per_image..(first + take) * per_image];
            // A model with a fixed batch gets a zero-padded last chunk.
            let data = if take < chunk {
                padded.clear();
                padded.extend_from_slice(data);
                padded.resize(chunk * per_image, 0.0);
                &padded[..]
            } else {
                data
            };
            let started = Instant::now();
            let tensor = TensorRef::from_array_view((dims(chunk), data))
                .map_err(runtime_error("wrap the input batch"))?;
            let outputs = self
                .session
                .run(ort::inputs![contract.input_name.as_str() => tensor])
                .map_err(runtime_error(format!("run {}", self.source_name)))?;
            let value =
                outputs
                    .get(&contract.output_name)
                    .ok_or_else(|| ModelError::MissingTensor {
                        kind: "output",
                        name: contract.output_name.clone(),
                        available: outputs.keys().map(str::to_owned).collect(),
                    })?;
            let (shape, values) = value
                .try_extract_tensor::<f32>()
                .map_err(runtime_error("read the output tensor"))?;
            contract::check_output_shape(contract, chunk, shape)?;
            let post = Instant::now();
            timings.inference_secs += (post - started).as_secs_f64();
            for k in 0..take {
                each(
                    first + k,
                    &values[k * out_per_image..(k + 1) * out_per_image],
                );
            }
            timings.postprocess_secs += post.elapsed().as_secs_f64();
            first += take;
        }
        Ok(timings)
    }
}
