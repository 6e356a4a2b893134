//! Training targets: per-pixel scene coordinates from a labelled point cloud.
//!
//! The rule is the paper's (Method, *Data collection*): the point cloud is
//! projected into each training image with its pose, and where several 3D
//! points land on one pixel, **the closest one whose instance label equals
//! the pixel's label** is the pixel's target. Points are *not* filtered by
//! visibility first: the label image decides which surface a pixel sees, and
//! among the points of that instance the closest wins. A pixel gets no
//! target (NaN) when it is not an instance pixel or when no point of its
//! instance lands on it.
//!
//! "Closest" is the Euclidean distance from the camera centre (for a pinhole
//! this orders the points on one pixel's ray exactly as depth `z` does).
//! Equirectangular cameras see the whole sphere, so points behind the camera
//! project too; pinhole cameras drop points on or behind the image plane.
//!
//! # Splatting
//! SfM point clouds are far sparser than pixels, so with the paper's
//! one-pixel rule most instance pixels get no target.
//! [`TargetOptions::splat_radius`] `r > 0` lets every point compete for the
//! `(2r + 1)²` pixels around the one it lands on (columns wrap around an
//! equirectangular image, rows are clipped), still only on pixels of its own
//! label and still closest-wins. The target of a splatted pixel is the
//! point's position, so it is off by up to `r` pixels' worth of surface: at
//! distance `d` about `r · d · 2π / width` metres for an equirectangular
//! image. The default, `0`, is exactly the paper's rule.
//!
//! # Cost
//! `O(points · (2r + 1)² + pixels)`, parallel over points (an atomic
//! closest-wins per pixel: distance and point index packed in one `u64`, so
//! the result does not depend on thread scheduling; exact ties go to the
//! lower point index) and over pixels.

use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::error::{GeometryError, check_same_len};
use crate::labels::LabelId;
use crate::rigid::Pose;

/// Marks a pixel without a target in [`Targets::point_index`].
pub const NO_POINT: u32 = u32::MAX;

/// Options of [`project_targets`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TargetOptions {
    /// Each point competes for the pixels within this many pixels (a square)
    /// of the one it lands on. `0` (the default) is the paper's one-pixel rule.
    pub splat_radius: u32,
}

/// What happened to the points and pixels of one image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TargetCounts {
    /// All points given.
    pub points: usize,
    /// Points whose label is an instance (the only ones that can be targets).
    pub instance_points: usize,
    /// Instance points that project inside the image.
    pub projected: usize,
    /// Instance points on or behind a pinhole's image plane (always 0 for
    /// equirectangular images).
    pub behind: usize,
    /// Projected instance points whose own pixel has their label.
    pub label_matches: usize,
    /// Pixels whose label is an instance.
    pub instance_pixels: usize,
    /// Pixels that got a target.
    pub target_pixels: usize,
}

impl TargetCounts {
    fn merge(mut self, other: Self) -> Self {
        self.points += other.points;
        self.instance_points += other.instance_points;
        self.projected += other.projected;
        self.behind += other.behind;
        self.label_matches += other.label_matches;
        self.instance_pixels += other.instance_pixels;
        self.target_pixels += other.target_pixels;
        self
    }
}

/// Per-pixel training targets of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Target scene coordinate (world frame) per pixel, row-major; NaN where
    /// the pixel has no target.
    pub coords: Vec<[f32; 3]>,
    /// Index of the chosen point per pixel, row-major; [`NO_POINT`] where none.
    pub point_index: Vec<u32>,
    /// Statistics.
    pub counts: TargetCounts,
}

/// Where a world point lands in an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Landing {
    /// On pixel `(col, row)` at this distance from the camera centre.
    Pixel { col: u32, row: u32, distance: f64 },
    /// On or behind a pinhole's image plane.
    Behind,
    /// Outside the image, or at the camera centre.
    Outside,
}

/// Projects world points into one image (camera and `camera_from_world`).
#[derive(Debug, Clone)]
pub(crate) struct Projector {
    camera: Camera,
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
}

impl Projector {
    pub(crate) fn new(camera: &Camera, pose: &Pose) -> Result<Self, GeometryError> {
        camera.validate()?;
        if !pose.is_finite() {
            return Err(GeometryError::NonFinite {
                what: "pose",
                index: 0,
            });
        }
        Ok(Self {
            camera: *camera,
            rotation: *pose.rotation.matrix(),
            translation: pose.translation,
        })
    }

    #[inline]
    pub(crate) fn land(&self, point_in_world: &Vector3<f64>) -> Landing {
        let p = self.rotation * point_in_world + self.translation;
        let (width, height) = (self.camera.width(), self.camera.height());
        match self.camera {
            Camera::Equirectangular { .. } => {
                let Some(pixel) = self.camera.pixel_from_bearing(p) else {
                    return Landing::Outside;
                };
                // x is in [0, width]: longitude π wraps to column 0.
                let mut col = pixel.x as u32;
                if col >= width {
                    col -= width;
                }
                let row = (pixel.y as u32).min(height - 1);
                Landing::Pixel {
                    col: col.min(width - 1),
                    row,
                    distance: p.norm(),
                }
            }
            Camera::Pinhole { .. } => {
                if p.z <= 0.0 {
                    return Landing::Behind;
                }
                match self.camera.pixel_from_bearing(p) {
                    Some(pixel) if self.camera.contains(pixel) => Landing::Pixel {
                        col: pixel.x as u32,
                        row: pixel.y as u32,
                        distance: p.norm(),
                    },
                    _ => Landing::Outside,
                }
            }
        }
    }
}

/// Packs a distance and a point index so that `min` picks the closest point
/// and, on exact ties, the lower index. Positive `f32` bit patterns order as
/// the numbers do.
#[inline]
fn pack(distance: f64, index: usize) -> u64 {
    (u64::from((distance as f32).to_bits()) << 32) | index as u64
}

#[inline]
fn is_instance(mask: &[bool], label: LabelId) -> bool {
    mask.get(usize::from(label)).copied().unwrap_or(false)
}

/// Projects a labelled point cloud into one image and returns the target
/// scene coordinate of every pixel (see the module docs for the rule).
///
/// * `label_image`: the image's labels, row-major, `width x height` of `camera`.
/// * `points`, `point_labels`: the cloud, one label per point.
/// * `instance_mask`: `instance_mask[l]` says whether label `l` is an
///   instance ([`crate::labels::LabelTable::instance_mask`]); labels beyond
///   its end are not instances.
///
/// # Errors
/// [`GeometryError::WrongShape`] when the label image does not match the
/// camera, [`GeometryError::MismatchedLengths`] when points and labels
/// differ in length, [`GeometryError::NonFinite`] for a non-finite pose or
/// point, [`GeometryError::InvalidOption`] for an invalid camera or more
/// than `2^32 - 1` points.
pub fn project_targets(
    camera: &Camera,
    pose: &Pose,
    label_image: &[LabelId],
    points: &[Vector3<f32>],
    point_labels: &[LabelId],
    instance_mask: &[bool],
    options: &TargetOptions,
) -> Result<Targets, GeometryError> {
    let projector = Projector::new(camera, pose)?;
    let (width, height) = (camera.width(), camera.height());
    let pixels = width as usize * height as usize;
    if label_image.len() != pixels {
        return Err(GeometryError::WrongShape {
            what: "label image",
            expected: format!("{width}x{height} = {pixels} labels (the camera's size)"),
            actual: format!("{} labels", label_image.len()),
        });
    }
    check_same_len("points", points.len(), "point labels", point_labels.len())?;
    if points.len() >= NO_POINT as usize {
        return Err(GeometryError::InvalidOption {
            name: "points",
            reason: format!(
                "{} points; at most {} are supported",
                points.len(),
                NO_POINT - 1
            ),
        });
    }
    let closest: Vec<AtomicU64> = (0..pixels).map(|_| AtomicU64::new(u64::MAX)).collect();
    let radius = options.splat_radius as i64;
    let wraps = matches!(camera, Camera::Equirectangular { .. });

    let (point_counts, first_bad) = points
        .par_iter()
        .zip(point_labels.par_iter())
        .enumerate()
        .with_min_len(4096)
        .fold(
            || (TargetCounts::default(), usize::MAX),
            |(mut counts, mut bad), (index, (point, &label))| {
                counts.points += 1;
                if !point.iter().all(|v| v.is_finite()) {
                    bad = bad.min(index);
                    return (counts, bad);
                }
                if !is_instance(instance_mask, label) {
                    return (counts, bad);
                }
                counts.instance_points += 1;
                let (col, row, distance) = match projector.land(&point.cast::<f64>()) {
                    Landing::Pixel { col, row, distance } => (col, row, distance),
                    Landing::Behind => {
                        counts.behind += 1;
                        return (counts, bad);
                    }
                    Landing::Outside => return (counts, bad),
                };
                counts.projected += 1;
                let key = pack(distance, index);
                let own = row as usize * width as usize + col as usize;
                if label_image[own] == label {
                    counts.label_matches += 1;
                }
                if radius == 0 {
                    if label_image[own] == label {
                        closest[own].fetch_min(key, Ordering::Relaxed);
                    }
                    return (counts, bad);
                }
                for dr in -radius..=radius {
                    let r = i64::from(row) + dr;
                    if r < 0 || r >= i64::from(height) {
                        continue;
                    }
                    for dc in -radius..=radius {
                        let mut c = i64::from(col) + dc;
                        if wraps {
                            c = c.rem_euclid(i64::from(width));
                        } else if c < 0 || c >= i64::from(width) {
                            continue;
                        }
                        let pixel = r as usize * width as usize + c as usize;
                        if label_image[pixel] == label {
                            closest[pixel].fetch_min(key, Ordering::Relaxed);
                        }
                    }
                }
                (counts, bad)
            },
        )
        .reduce(
            || (TargetCounts::default(), usize::MAX),
            |a, b| (a.0.merge(b.0), a.1.min(b.1)),
        );
    if first_bad != usize::MAX {
        return Err(GeometryError::NonFinite {
            what: "points",
            index: first_bad,
        });
    }

    let mut coords = vec![[f32::NAN; 3]; pixels];
    let mut point_index = vec![NO_POINT; pixels];
    let pixel_counts = coords
        .par_chunks_mut(width as usize)
        .zip(point_index.par_chunks_mut(width as usize))
        .zip(closest.par_chunks(width as usize))
        .zip(label_image.par_chunks(width as usize))
        .map(|(((coords_row, index_row), closest_row), labels_row)| {
            let mut counts = TargetCounts::default();
            for (((c, i), key), &label) in coords_row
                .iter_mut()
                .zip(index_row.iter_mut())
                .zip(closest_row)
                .zip(labels_row)
            {
                if is_instance(instance_mask, label) {
                    counts.instance_pixels += 1;
                }
                let key = key.load(Ordering::Relaxed);
                if key != u64::MAX {
                    let index = (key & u64::from(u32::MAX)) as u32;
                    let p = points[index as usize];
                    *c = [p.x, p.y, p.z];
                    *i = index;
                    counts.target_pixels += 1;
                }
            }
            counts
        })
        .reduce(TargetCounts::default, TargetCounts::merge);

    Ok(Targets {
        width,
        height,
        coords,
        point_index,
        counts: point_counts.merge(pixel_counts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_orders_by_distance_then_index() {
        assert!(pack(1.0, 5) < pack(2.0, 0));
        assert!(pack(1.0, 0) < pack(1.0, 1));
        assert!(pack(0.0, 9) < pack(1e-30, 0));
        assert!(pack(1e30, 0) < u64::MAX);
    }

    #[test]
    fn equirectangular_landing_wraps_and_clamps() {
        let camera = Camera::equirectangular(8, 4);
        let projector = Projector::new(&camera, &Pose::identity()).unwrap();
        // Straight behind (longitude π) is the seam: column 0.
        match projector.land(&Vector3::new(0.0, 0.0, -2.0)) {
            Landing::Pixel { col, row, distance } => {
                assert_eq!(col, 0);
                assert_eq!(row, 2);
                assert!((distance - 2.0).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
        // Straight down (latitude -π/2) is the last row.
        match projector.land(&Vector3::new(0.0, 1.0, 0.0)) {
            Landing::Pixel { row, .. } => assert_eq!(row, 3),
            other => panic!("{other:?}"),
        }
        assert_eq!(projector.land(&Vector3::zeros()), Landing::Outside);
    }
}
