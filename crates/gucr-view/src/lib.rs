//! gucr-view: the viewer of maps and localisation results.
//!
//! The egui/wgpu application is built by issue 6; until then this crate only
//! holds the scene description that the viewer will draw, so that the
//! workspace layout is fixed and the crate builds.
#![warn(missing_docs)]

use gucr_core::Pose;

/// A camera trail: poses in sequence, drawn in one colour.
#[derive(Debug, Clone, Default)]
pub struct Trail {
    /// The poses, `camera_from_world`.
    pub poses: Vec<Pose>,
}

impl Trail {
    /// The camera centres of the trail, in world coordinates.
    pub fn centres(&self) -> Vec<[f64; 3]> {
        self.poses
            .iter()
            .map(|p| {
                let c = p.centre_in_world();
                [c.x, c.y, c.z]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gucr_core::nalgebra::{Rotation3, Vector3};

    #[test]
    fn trail_centres_are_camera_centres() {
        let pose = Pose::from_centre(Rotation3::identity(), Vector3::new(1.0, 2.0, 3.0));
        let trail = Trail { poses: vec![pose] };
        assert_eq!(trail.centres(), vec![[1.0, 2.0, 3.0]]);
    }
}
