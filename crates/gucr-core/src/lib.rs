//! # gucr-core
//!
//! The engine of gucr: globally unique instance coordinate regression for
//! joint semantic re-localisation of 360° panoramas.
//!
//! * [`camera`]: pixels ↔ unit bearing vectors (equirectangular, pinhole).
//! * [`rigid`]: the [`Pose`] type (`camera_from_world`).
//! * [`pose`]: P3P, EPnP, generic RANSAC and Levenberg-Marquardt refinement,
//!   all on bearing vectors so that points behind the camera work.
//! * [`unwhiten`]: `S = W_l C + M_l` for whole images.
//! * [`limits`]: the resource policy, every bound on what an input may
//!   make gucr allocate or compute.
//! * [`label_align`]: pose refinement after RANSAC that aligns the predicted
//!   building boundaries with the map's cuboid silhouettes.
//! * [`map`]: whitening statistics, cuboid maps and the `.gmap` file.
//! * [`import`]: OpenSfM and COLMAP reconstructions, label PNGs, point
//!   labels by voting.
//! * [`targets`]: per-pixel training targets by projecting the labelled cloud.
//! * [`model`]: the network, run with ONNX Runtime: pre-processing, inference,
//!   post-processing and the per-image localisation chain. Inference
//!   (`Network`, `pipeline`, `runtime`) needs the default `onnx` feature;
//!   without it (the wasm32 viewer) the module keeps contracts and
//!   pre/post-processing.
//! * [`npy`]: NumPy `.npy` arrays (read as rows of `f64`, written as `float64`/`bool`).
//! * [`synth`]: a `SceneCity`-like synthetic city, its ray-casting renderer
//!   and trajectories; [`dataset`]: the dataset folder; [`ply`]: labelled
//!   point clouds as binary PLY.
//! * [`results`]: the results folder of `gucr localise` (`poses.jsonl`,
//!   `run.json`, `metrics.json`): its record types, the journal that
//!   `--resume` continues, and the reader every front end uses.
//!
//! No UI, no Python, no argument parsing lives here.
#![warn(missing_docs)]

mod awake;
pub mod camera;
pub mod dataset;
pub mod error;
pub mod import;
pub mod label_align;
pub mod labels;
pub mod limits;
pub mod localise;
pub mod map;
pub mod metrics;
pub mod model;
pub mod npy;
pub mod oracle;
pub mod palette;
pub mod ply;
pub mod pointcloud;
pub mod pose;
pub mod results;
pub mod rigid;
pub mod rng;
mod scratch;
pub mod synth;
pub mod targets;
pub mod unwhiten;

pub use camera::Camera;
pub use error::GeometryError;
pub use labels::{Label, LabelId, LabelTable};
pub use pointcloud::PointCloud;
pub use rigid::Pose;
pub use unwhiten::{InstanceStats, InstanceTable};

/// Re-export of nalgebra so that dependants use the same version.
pub use nalgebra;
