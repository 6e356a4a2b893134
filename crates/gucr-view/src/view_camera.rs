//! The viewer's camera: orbit/pan/zoom in perspective, or top-down orthographic.
//!
//! World frame: metres, z up (as the maps). Matrices follow wgpu: clip depth
//! in [0, 1], column-major.

use gucr_core::Pose;
use gucr_core::nalgebra::{Matrix4, Point3, Vector3, Vector4};

use crate::scene::Bounds;

/// How the scene is looked at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViewCamera {
    /// Perspective, orbiting `target` at `distance_m`.
    Orbit {
        /// The point looked at.
        target: [f32; 3],
        /// Azimuth of the eye about world z, radians.
        yaw: f32,
        /// Elevation of the eye above the target's horizontal plane, radians.
        pitch: f32,
        /// Eye to target, metres.
        distance_m: f32,
        /// Vertical field of view, radians.
        fov_y: f32,
    },
    /// Orthographic, looking down world -z, north (+y) up.
    TopDown {
        /// The point at the image centre (x, y) and the scene's top (z).
        centre: [f32; 3],
        /// Half the visible height, metres.
        half_height_m: f32,
        /// Vertical extent of the scene below the eye (for the depth range), metres.
        depth_m: f32,
    },
}

const MAX_PITCH: f32 = 1.55;

impl ViewCamera {
    /// A top-down view of the whole box.
    pub fn top_down(bounds: &Bounds, aspect: f32) -> Self {
        let (c, hw, hh) = if bounds.is_empty() {
            ([0.0; 3], 10.0, 10.0)
        } else {
            let c = bounds.centre();
            (
                [c[0], c[1], bounds.max[2]],
                0.5 * (bounds.max[0] - bounds.min[0]),
                0.5 * (bounds.max[1] - bounds.min[1]),
            )
        };
        let half_height_m = (hh.max(hw / aspect.max(1e-3)) * 1.05).max(1.0);
        let depth_m = if bounds.is_empty() {
            100.0
        } else {
            bounds.max[2] - bounds.min[2]
        };
        Self::TopDown {
            centre: c,
            half_height_m,
            depth_m: depth_m.max(1.0),
        }
    }

    /// A perspective view of the whole box from the south-west, 40° up.
    pub fn overview(bounds: &Bounds) -> Self {
        let (target, size) = if bounds.is_empty() {
            ([0.0; 3], 20.0)
        } else {
            (bounds.centre(), bounds.size().max(1.0))
        };
        Self::Orbit {
            target,
            yaw: -2.2,
            pitch: 0.7,
            distance_m: size * 1.1,
            fov_y: 50f32.to_radians(),
        }
    }

    /// A perspective view from behind and above a camera (`camera_from_world`),
    /// looking the way it looks: the fly-to target of a selected query.
    pub fn behind(pose: &Pose, distance_m: f32) -> Self {
        let c = pose.centre_in_world();
        let forward = pose.rotation.inverse() * Vector3::z();
        let heading = forward.y.atan2(forward.x) as f32;
        Self::Orbit {
            target: [c.x as f32, c.y as f32, c.z as f32],
            yaw: heading + std::f32::consts::PI,
            pitch: 0.6,
            distance_m,
            fov_y: 60f32.to_radians(),
        }
    }

    /// The world-to-clip matrix for an image of `aspect` = width / height.
    pub fn view_proj(&self, aspect: f32) -> Matrix4<f32> {
        let aspect = aspect.max(1e-3);
        match *self {
            Self::Orbit {
                target,
                yaw,
                pitch,
                distance_m,
                fov_y,
            } => {
                let t = Point3::from(target);
                let d = distance_m.max(1e-3);
                let eye = t + Vector3::new(
                    pitch.cos() * yaw.cos(),
                    pitch.cos() * yaw.sin(),
                    pitch.sin(),
                ) * d;
                let view = Matrix4::look_at_rh(&eye, &t, &Vector3::z());
                let near = (d * 0.002).max(0.01);
                let far = d * 20.0 + 100.0;
                let f = 1.0 / (0.5 * fov_y).tan();
                #[rustfmt::skip]
                let proj = Matrix4::new(
                    f / aspect, 0.0, 0.0, 0.0,
                    0.0, f, 0.0, 0.0,
                    0.0, 0.0, far / (near - far), near * far / (near - far),
                    0.0, 0.0, -1.0, 0.0,
                );
                proj * view
            }
            Self::TopDown {
                centre,
                half_height_m,
                depth_m,
            } => {
                let lift = 10.0;
                let eye = Point3::new(centre[0], centre[1], centre[2] + lift);
                let target = Point3::new(centre[0], centre[1], centre[2]);
                let view = Matrix4::look_at_rh(&eye, &target, &Vector3::y());
                let hh = half_height_m.max(1e-3);
                let hw = hh * aspect;
                let near = 0.0;
                let far = lift + depth_m * 1.5 + 10.0;
                #[rustfmt::skip]
                let proj = Matrix4::new(
                    1.0 / hw, 0.0, 0.0, 0.0,
                    0.0, 1.0 / hh, 0.0, 0.0,
                    0.0, 0.0, -1.0 / (far - near), -near / (far - near),
                    0.0, 0.0, 0.0, 1.0,
                );
                proj * view
            }
        }
    }

    /// The pixel (x right, y down, centre +0.5 convention) where a world point
    /// lands in a `width` x `height` image, or `None` when it is off-screen or
    /// behind the eye.
    pub fn project(&self, point: [f32; 3], width: u32, height: u32) -> Option<[f32; 2]> {
        let m = self.view_proj(width as f32 / height as f32);
        let clip = m * Vector4::new(point[0], point[1], point[2], 1.0);
        if clip.w <= 0.0 {
            return None;
        }
        let ndc = clip.xyz() / clip.w;
        if ndc.x.abs() > 1.0 || ndc.y.abs() > 1.0 || !(0.0..=1.0).contains(&ndc.z) {
            return None;
        }
        Some([
            (ndc.x + 1.0) * 0.5 * width as f32,
            (1.0 - ndc.y) * 0.5 * height as f32,
        ])
    }

    /// Rotates an orbit view by a mouse drag (radians); no-op for top-down.
    pub fn orbit(&mut self, d_yaw: f32, d_pitch: f32) {
        if let Self::Orbit { yaw, pitch, .. } = self {
            *yaw += d_yaw;
            *pitch = (*pitch + d_pitch).clamp(-MAX_PITCH, MAX_PITCH);
        }
    }

    /// Moves the view by a drag of (`dx`, `dy`) pixels on a view `height_px` tall.
    pub fn pan(&mut self, dx: f32, dy: f32, height_px: f32) {
        match self {
            Self::Orbit {
                target,
                yaw,
                distance_m,
                fov_y,
                pitch,
            } => {
                let metres_per_px = 2.0 * *distance_m * (0.5 * *fov_y).tan() / height_px.max(1.0);
                // Right and forward on the ground plane, as seen by the eye.
                let right = [-yaw.sin(), yaw.cos()];
                let forward = [-yaw.cos(), -yaw.sin()];
                let s = if pitch.abs() > 1.2 {
                    1.0
                } else {
                    1.0 / pitch.sin().abs().max(0.3)
                };
                target[0] += (-dx * right[0] + dy * forward[0] * s) * metres_per_px;
                target[1] += (-dx * right[1] + dy * forward[1] * s) * metres_per_px;
            }
            Self::TopDown {
                centre,
                half_height_m,
                ..
            } => {
                let metres_per_px = 2.0 * *half_height_m / height_px.max(1.0);
                centre[0] -= dx * metres_per_px;
                centre[1] += dy * metres_per_px;
            }
        }
    }

    /// Zooms by `factor` (< 1 closer).
    pub fn zoom(&mut self, factor: f32) {
        let factor = factor.clamp(0.2, 5.0);
        match self {
            Self::Orbit { distance_m, .. } => *distance_m = (*distance_m * factor).max(0.5),
            Self::TopDown { half_height_m, .. } => {
                *half_height_m = (*half_height_m * factor).max(0.5);
            }
        }
    }
}
