//! A training dataset whose targets come from a cuboid map (the paper's
//! approximate maps), behind `gucr targets` (per image: `gucr.cuboid_targets`).
//!
//! The new dataset has the layout of its source (see [`crate::dataset`]):
//! the same `camera.json`, `labels.json`, `poses.json`, RGB and label images
//! (hard-linked, or copied where the file system cannot link) and
//! `points.ply`; only `depth/` differs. Each depth pixel holds the distance
//! along the pixel's ray to the cuboid of the pixel's own instance
//! ([`cuboid_targets`]), so the scene coordinates a reader derives from it
//! (`X = C + d R^T b`, [`crate::dataset::scene_coordinates`]) lie on that
//! cuboid's surface. Pixels without a target (classes, instances without a
//! cuboid, rays that miss their cuboid at a silhouette) store "no depth".
//! `dataset.json` keeps the source's provenance and adds a `targets` entry
//! saying where the targets came from.

use std::path::Path;

use rayon::prelude::*;
use serde_json::json;

use super::cuboid::Cuboid;
use super::cuboid_targets::cuboid_targets;
use super::error::MapError;
use crate::dataset::{Dataset, DatasetSpec, DatasetWriter, DepthImage};

/// What [`write_cuboid_target_dataset`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CuboidDatasetSummary {
    /// Frames written.
    pub frames: usize,
    /// Pixels whose label has a cuboid, over all frames.
    pub pixels_with_cuboid: u64,
    /// Of those, the pixels with a target (their ray hit the cuboid).
    pub hits: u64,
    /// Bytes written (depth images and metadata; linked files not counted).
    pub bytes: u64,
}

/// Writes a copy of `source` to `out` whose depth (and so its scene
/// coordinates, the training targets) comes from ray casting `cuboids`.
///
/// `map_name` (e.g. the map's path) goes into the provenance. `progress` is
/// called once per frame written, from any thread. Errors when `cuboids` is
/// empty (build the map with `gucr map build --cuboids`), a cuboid is
/// invalid, `out` already holds a dataset, or a frame's label image cannot
/// be read (the error names the file).
pub fn write_cuboid_target_dataset(
    source: &Dataset,
    cuboids: &[Cuboid],
    map_name: &str,
    out: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<CuboidDatasetSummary, MapError> {
    if cuboids.is_empty() {
        return Err(MapError::content(
            "cuboids",
            format!(
                "the map {map_name} holds no cuboids; build one with `gucr map build DATABASE \
                 --cuboids --out CUBOIDS.gmap`"
            ),
        ));
    }
    for c in cuboids {
        c.validate()?;
    }
    let info = source.info();
    let mut generator = match &info.generator {
        serde_json::Value::Object(_) => info.generator.clone(),
        serde_json::Value::Null => json!({}),
        other => json!({ "source_generator": other }),
    };
    generator["targets"] = json!({
        "from": "cuboids",
        "method": "ray cast of the cuboid of each pixel's instance",
        "map": map_name,
        "source_dataset": source.root().display().to_string(),
        "cuboids": cuboids.len(),
        "gucr_version": env!("CARGO_PKG_VERSION"),
    });
    let spec = DatasetSpec {
        name: info.name.clone(),
        description: format!(
            "{} (targets ray cast from the cuboids of {map_name})",
            info.description
        ),
        camera: *source.camera(),
        labels: source.labels().clone(),
        image_format: info.image_format,
        depth_encoding: info.depth_encoding,
        generator,
    };
    let writer = DatasetWriter::create(out, spec)?;
    let camera = source.camera();
    // Masked pixels get no target (the mask itself travels with finish_like).
    let mask = source.load_mask()?;
    let per_frame: Vec<(u64, u64, u64)> = (0..source.len())
        .into_par_iter()
        .map(|i| {
            let labels = source.load_labels(i)?;
            let targets = cuboid_targets(
                camera,
                &source.frames()[i].camera_from_world,
                &labels.data,
                cuboids,
            )?;
            let mut depth = DepthImage {
                width: targets.width,
                height: targets.height,
                data: targets.depth_m,
            };
            if let Some(mask) = &mask {
                for (d, &m) in depth.data.iter_mut().zip(&mask.data) {
                    if m == 0 {
                        *d = crate::dataset::NO_DEPTH;
                    }
                }
            }
            let bytes = writer.write_frame_with_depth(source, i, &depth)?;
            progress();
            Ok((
                targets.pixels_with_cuboid as u64,
                targets.hits as u64,
                bytes,
            ))
        })
        .collect::<Result<_, MapError>>()?;
    let mut summary = CuboidDatasetSummary {
        frames: source.len(),
        ..CuboidDatasetSummary::default()
    };
    for (with, hits, bytes) in per_frame {
        summary.pixels_with_cuboid += with;
        summary.hits += hits;
        summary.bytes += bytes;
    }
    summary.bytes += writer.finish_like(source.frames(), source)?;
    Ok(summary)
}
