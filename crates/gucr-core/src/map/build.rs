//! A `.gmap` from a dataset's labelled point cloud: whitening statistics
//! (from the points or from fitted cuboids), cuboids, optionally the points.
//!
//! This is what `gucr map build` does; the Python bindings' `Map.build`
//! calls it too.

use serde_json::json;

use super::cuboid::{CuboidFitOptions, fit_cuboids};
use super::error::MapError;
use super::gmap::{GMap, provenance_now};
use super::whitening::{WhiteningOptions, cuboid_stats, whiten_instances};
use crate::dataset::Dataset;
use crate::labels::LabelId;
use crate::pointcloud::PointCloud;
use crate::pose::RansacOptions;

/// Options of [`build_map`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapBuildOptions {
    /// Statistics from the fitted cuboids' surfaces instead of the points
    /// (the paper's approximate map); default off.
    pub cuboids: bool,
    /// Leave the point cloud out of the file; default off (points stored).
    pub no_points: bool,
    /// Whitening options (the minimum standard deviation, ...).
    pub whitening: WhiteningOptions,
}

/// A built map and what it left out.
#[derive(Debug, Clone)]
pub struct BuiltMap {
    /// The map, in memory (write it with [`GMap::write`]).
    pub map: GMap,
    /// Instances of the label table without any point (no statistics).
    pub without_points: Vec<LabelId>,
}

/// Builds the map of `dataset` from its point cloud `cloud` (the dataset's
/// own, [`Dataset::load_point_cloud`]). `dataset_name` goes into the
/// provenance (the folder as the user named it).
pub fn build_map(
    dataset: &Dataset,
    dataset_name: &str,
    cloud: &PointCloud,
    options: &MapBuildOptions,
) -> Result<BuiltMap, MapError> {
    let labels = dataset.labels();
    let fit_options = CuboidFitOptions::default();
    let cuboids = fit_cuboids(cloud, labels, &fit_options)?;
    let (stats, without_points) = if options.cuboids {
        (cuboid_stats(&cuboids, &options.whitening)?, Vec::new())
    } else {
        let w = whiten_instances(cloud, labels, &options.whitening)?;
        (w.stats, w.without_points)
    };
    let ransac = serde_json::to_value(RansacOptions::default())
        .map_err(|e| MapError::content("ransac", e.to_string()))?;
    let mut provenance = provenance_now();
    provenance["dataset"] = json!(dataset_name);
    provenance["dataset_generator"] = dataset.info().generator.clone();
    provenance["map_kind"] = json!(if options.cuboids {
        "cuboids"
    } else {
        "point_cloud"
    });
    provenance["min_std_m"] = json!(options.whitening.min_std_m);
    // Every setting the map was built with, so a map can be rebuilt alike.
    provenance["build_settings"] = json!({
        "cuboids": options.cuboids,
        "no_points": options.no_points,
        "whitening": {
            "min_std_m": options.whitening.min_std_m,
            "max_condition": options.whitening.max_condition,
        },
        "cuboid_fit": fit_options,
    });
    let mut builder = GMap::builder(labels, *dataset.camera(), &stats)
        .ransac(ransac)
        .provenance(provenance)
        .cuboids(&cuboids);
    if !options.no_points {
        builder = builder.point_cloud(cloud);
    }
    Ok(BuiltMap {
        map: builder.build()?,
        without_points,
    })
}
