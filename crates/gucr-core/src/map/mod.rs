//! Maps: whitening statistics, cuboid maps and the `.gmap` file.
//!
//! * [`whitening`]: per-instance means and PCA whitening matrices
//!   (`S = W_l C + M_l`, filling [`crate::InstanceStats`]).
//! * [`mod@cuboid`]: upright minimum-footprint cuboids fitted to instances
//!   (the paper's approximate maps).
//! * [`mod@cuboid_targets`]: training targets by ray casting those cuboids.
//! * [`cuboid_dataset`]: a dataset folder with those targets as its depth.
//! * [`gmap`]: the versioned, checksummed `.gmap` container ([`GMap`]).
//!
//! Everything takes in-memory inputs ([`crate::LabelTable`],
//! [`crate::PointCloud`], [`crate::Camera`], JSON provenance), so that
//! `gucr map build` only glues a dataset reader to these functions.

mod add_network;
pub use add_network::LABEL_ALIGN_KEY;
pub mod build;
pub mod cuboid;
pub mod cuboid_dataset;
pub mod cuboid_targets;
mod error;
pub mod gmap;
pub mod whitening;

pub use build::{BuiltMap, MapBuildOptions, build_map};
pub use cuboid::{Cuboid, CuboidFitOptions, fit_cuboid, fit_cuboids};
pub use cuboid_dataset::{CuboidDatasetSummary, write_cuboid_target_dataset};
pub use cuboid_targets::{CuboidTargets, cuboid_targets};
pub use error::MapError;
pub use gmap::{GMap, GMapBuilder, MapInfo, NetworkInput, SectionInfo, provenance_now};
pub use whitening::{
    InstanceSummary, InstanceWhitening, WhiteningOptions, cuboid_stats, instance_stats,
    stats_from_points, whiten_instances,
};

/// Checks one instance's points: not empty, all finite.
pub(crate) fn check_instance_points(
    label: crate::labels::LabelId,
    points: &[nalgebra::Vector3<f64>],
) -> Result<(), MapError> {
    if points.is_empty() {
        return Err(MapError::NoPoints { label });
    }
    if let Some(index) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(MapError::NonFinite {
            what: "instance points",
            index,
        });
    }
    Ok(())
}
