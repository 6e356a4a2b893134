//! Training targets from a cuboid map: ray casting instead of projecting points.
//!
//! For every pixel whose label has a cuboid, the pixel's bearing ray (from
//! the camera centre) is intersected with *that* instance's cuboid only (an
//! exact slab test in the cuboid's frame); the first surface point in front
//! of the camera is the pixel's target. Other instances never occlude: the
//! label image already says which building the pixel sees. A camera inside a
//! cuboid gets the point where the ray leaves it.
//!
//! The output layout is the one of the point-cloud projection in
//! `targets.rs`: one `[x, y, z]` (world, metres, `f32`) per pixel, row-major,
//! NaN where there is no target (a class pixel, an instance without cuboid,
//! or a ray that misses its approximate cuboid at a silhouette).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::cuboid::{Cuboid, first_positive, slab};
use super::error::MapError;
use crate::camera::Camera;
use crate::labels::LabelId;
use crate::rigid::Pose;

/// Per-pixel targets of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct CuboidTargets {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Target scene coordinate of each pixel, row-major, NaN where none.
    pub coords: Vec<[f32; 3]>,
    /// Distance from the camera centre to the target along the pixel's
    /// ray, metres, row-major, NaN where none (what a dataset's depth
    /// image stores).
    pub depth_m: Vec<f32>,
    /// Pixels whose label has a cuboid.
    pub pixels_with_cuboid: usize,
    /// Of those, the pixels whose ray hit the cuboid (finite targets).
    pub hits: usize,
}

impl CuboidTargets {
    /// The target of pixel `(col, row)`, `None` where there is none.
    pub fn get(&self, col: u32, row: u32) -> Option<[f32; 3]> {
        let c = *self
            .coords
            .get(row as usize * self.width as usize + col as usize)?;
        c[0].is_finite().then_some(c)
    }

    /// Pixels of a cuboid's instance whose ray missed it.
    pub fn misses(&self) -> usize {
        self.pixels_with_cuboid - self.hits
    }
}

/// A cuboid with the camera centre in its frame, ready for many rays.
struct Prepared {
    cos: f64,
    sin: f64,
    origin_in_local: Vector3<f64>,
    half: Vector3<f64>,
}

/// Ray casts the cuboids of the pixels' instances (rayon over rows).
///
/// `label_image` holds `width * height` labels, row-major. Errors when the
/// camera is invalid, the label image has the wrong size, the pose is not
/// finite, a cuboid is invalid, or two cuboids share a label.
pub fn cuboid_targets(
    camera: &Camera,
    pose: &Pose,
    label_image: &[LabelId],
    cuboids: &[Cuboid],
) -> Result<CuboidTargets, MapError> {
    camera.validate()?;
    let (width, height) = (camera.width(), camera.height());
    let pixels = width as usize * height as usize;
    if label_image.len() != pixels {
        return Err(MapError::WrongShape {
            what: "label image",
            expected: format!("{width}x{height} = {pixels} labels (the camera's size)"),
            actual: format!("{} labels", label_image.len()),
        });
    }
    if !pose.is_finite() {
        return Err(MapError::NonFinite {
            what: "pose",
            index: 0,
        });
    }
    let centre = pose.centre_in_world();
    let mut by_label: Vec<Option<Prepared>> = Vec::new();
    for c in cuboids {
        c.validate()?;
        let i = usize::from(c.label);
        if by_label.len() <= i {
            by_label.resize_with(i + 1, || None);
        }
        if by_label[i].is_some() {
            return Err(MapError::content(
                "cuboids",
                format!("label {} has two cuboids", c.label),
            ));
        }
        let (sin, cos) = c.yaw.sin_cos();
        let d = centre - c.centre;
        by_label[i] = Some(Prepared {
            cos,
            sin,
            origin_in_local: Vector3::new(cos * d.x + sin * d.y, -sin * d.x + cos * d.y, d.z),
            half: c.half_extents,
        });
    }

    let bearings = camera.bearing_table();
    let world_from_camera = pose.rotation.inverse();
    let mut coords = vec![[f32::NAN; 3]; pixels];
    let mut depth_m = vec![f32::NAN; pixels];
    let (with_cuboid, hits) = coords
        .par_chunks_mut(width as usize)
        .zip(depth_m.par_chunks_mut(width as usize))
        .zip(label_image.par_chunks(width as usize))
        .enumerate()
        .map(|(row, ((out_row, depth_row), label_row))| {
            let (mut with_cuboid, mut hits) = (0usize, 0usize);
            for (col, ((out, depth), &label)) in
                out_row.iter_mut().zip(depth_row).zip(label_row).enumerate()
            {
                let Some(Some(c)) = by_label.get(usize::from(label)) else {
                    continue;
                };
                with_cuboid += 1;
                let dir = world_from_camera * bearings.get(col as u32, row as u32);
                let dir_local = Vector3::new(
                    c.cos * dir.x + c.sin * dir.y,
                    -c.sin * dir.x + c.cos * dir.y,
                    dir.z,
                );
                let Some((enter, exit)) = slab(&c.origin_in_local, &dir_local, &c.half) else {
                    continue;
                };
                if let Some(t) = first_positive(enter, exit) {
                    let p = centre + dir * t;
                    *out = [p.x as f32, p.y as f32, p.z as f32];
                    *depth = t as f32;
                    hits += 1;
                }
            }
            (with_cuboid, hits)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    Ok(CuboidTargets {
        width,
        height,
        coords,
        depth_m,
        pixels_with_cuboid: with_cuboid,
        hits,
    })
}
