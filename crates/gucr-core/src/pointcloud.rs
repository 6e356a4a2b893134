//! Labelled point clouds (the SfM map).

use nalgebra::Vector3;

use crate::labels::LabelId;

/// A point cloud with a colour and a label per point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Positions in world coordinates, metres.
    pub positions: Vec<Vector3<f32>>,
    /// RGB colour per point.
    pub colours: Vec<[u8; 3]>,
    /// Label per point (see [`crate::labels::LabelTable`]).
    pub labels: Vec<LabelId>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}
