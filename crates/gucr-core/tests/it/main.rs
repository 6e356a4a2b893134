//! gucr-core integration tests, linked into one binary: one link instead of
//! one per file keeps debug builds small and CI fast.

#![allow(
    clippy::too_many_lines,
    reason = "integration tests read as one scenario, top to bottom"
)]

mod import_common;
mod map_common;
mod model_support;

mod dataset_ply;
mod dataset_roundtrip;
mod import_errors;
mod import_labels;
mod import_peer;
mod import_roundtrip;
mod import_synth_roundtrip;
mod map_build_api;
mod map_cuboid;
mod map_gmap;
mod map_whitening;
mod model_layouts;
mod model_network;
mod model_ortlib;
mod model_pipeline;
mod model_preprocess;
mod pose_engine;
mod pose_properties;
mod results_folder;
mod synth_render;
mod targets_bench;
mod targets_projection;
