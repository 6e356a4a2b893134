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
fn pack(distance: f64, index: u32) -> u64 {
    (u64::from((distance as f32).to_bits()) << 32) | u64::from(index)
}

#[inline]
fn is_instance(mask: &[bool], label: LabelId) -> bool {
    mask.get(usize::from(label)).copied().unwrap_or(false)
}

/// Checks the camera, pose and label image of one projection.
fn check_image(
    camera: &Camera,
    pose: &Pose,
    label_image: &[LabelId],
) -> Result<Projector, GeometryError> {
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
    Ok(projector)
}

/// Checks a cloud: equal lengths, finite positions, indexable by `u32`.
fn check_cloud(points: &[Vector3<f32>], point_labels: &[LabelId]) -> Result<(), GeometryError> {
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
    match points
        .par_iter()
        .position_first(|p| !p.iter().all(|v| v.is_finite()))
    {
        Some(index) => Err(GeometryError::NonFinite {
            what: "points",
            index,
        }),
        None => Ok(()),
    }
}

/// The projection itself, over points already checked. `index_of(i)` is
/// the index reported for the `i`-th point (its index in the caller's cloud).
#[allow(clippy::too_many_arguments)]
fn project(
    projector: &Projector,
    label_image: &[LabelId],
    points: &[Vector3<f32>],
    point_labels: &[LabelId],
    index_of: &(dyn Fn(usize) -> u32 + Sync),
    position_of: &(dyn Fn(u32) -> Vector3<f32> + Sync),
    instance_mask: &[bool],
    splat_radius: u32,
) -> Targets {
    let camera = projector.camera;
    let (width, height) = (camera.width(), camera.height());
    let pixels = width as usize * height as usize;
    let closest: Vec<AtomicU64> = (0..pixels).map(|_| AtomicU64::new(u64::MAX)).collect();
    let radius = i64::from(splat_radius);
    let wraps = matches!(camera, Camera::Equirectangular { .. });

    let point_counts = points
        .par_iter()
        .zip(point_labels.par_iter())
        .enumerate()
        .with_min_len(4096)
        .fold(TargetCounts::default, |mut counts, (i, (point, &label))| {
            if !is_instance(instance_mask, label) {
                return counts;
            }
            counts.instance_points += 1;
            let (col, row, distance) = match projector.land(&point.cast::<f64>()) {
                Landing::Pixel { col, row, distance } => (col, row, distance),
                Landing::Behind => {
                    counts.behind += 1;
                    return counts;
                }
                Landing::Outside => return counts,
            };
            counts.projected += 1;
            let key = pack(distance, index_of(i));
            let own = row as usize * width as usize + col as usize;
            if label_image[own] == label {
                counts.label_matches += 1;
                if radius == 0 {
                    closest[own].fetch_min(key, Ordering::Relaxed);
                }
            }
            if radius == 0 {
                return counts;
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
            counts
        })
        .reduce(TargetCounts::default, TargetCounts::merge);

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
                    let p = position_of(index);
                    *c = [p.x, p.y, p.z];
                    *i = index;
                    counts.target_pixels += 1;
                }
            }
            counts
        })
        .reduce(TargetCounts::default, TargetCounts::merge);

    Targets {
        width,
        height,
        coords,
        point_index,
        counts: point_counts.merge(pixel_counts),
    }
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
/// For many images of one cloud, [`TargetCloud`] is faster: it drops the
/// class points and orders the rest spatially once, so that each projection
/// touches memory in order. Both give identical targets.
///
/// # Errors
/// [`GeometryError::WrongShape`] when the label image does not match the
/// camera, [`GeometryError::MismatchedLengths`] when points and labels
/// differ in length, [`GeometryError::NonFinite`] for a non-finite pose or
/// point, [`GeometryError::InvalidOption`] for an invalid camera or more
/// than `2^32 - 2` points.
pub fn project_targets(
    camera: &Camera,
    pose: &Pose,
    label_image: &[LabelId],
    points: &[Vector3<f32>],
    point_labels: &[LabelId],
    instance_mask: &[bool],
    options: &TargetOptions,
) -> Result<Targets, GeometryError> {
    let projector = check_image(camera, pose, label_image)?;
    check_cloud(points, point_labels)?;
    let mut targets = project(
        &projector,
        label_image,
        points,
        point_labels,
        &|i| i as u32,
        &|i| points[i as usize],
        instance_mask,
        options.splat_radius,
    );
    targets.counts.points = points.len();
    Ok(targets)
}

/// A labelled cloud prepared for projecting into many images: only its
/// instance points, sorted along a Z-order (Morton) curve so that points
/// close in space are close in memory. Targets refer to the indices of the
/// cloud given to [`TargetCloud::new`] and equal those of [`project_targets`].
#[derive(Debug, Clone)]
pub struct TargetCloud {
    positions: Vec<Vector3<f32>>,
    labels: Vec<LabelId>,
    original: Vec<u32>,
    /// Positions by original index, for the target coordinates.
    by_original: Vec<Vector3<f32>>,
    instance_mask: Vec<bool>,
    total: usize,
}

impl TargetCloud {
    /// Prepares a cloud (see [`project_targets`] for the arguments).
    ///
    /// # Errors
    /// [`GeometryError::MismatchedLengths`], [`GeometryError::NonFinite`] or
    /// [`GeometryError::InvalidOption`] as [`project_targets`].
    pub fn new(
        points: &[Vector3<f32>],
        point_labels: &[LabelId],
        instance_mask: &[bool],
    ) -> Result<Self, GeometryError> {
        check_cloud(points, point_labels)?;
        let kept: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| is_instance(instance_mask, point_labels[i as usize]))
            .collect();
        let (lo, hi) = kept.iter().fold(
            (
                Vector3::repeat(f32::INFINITY),
                Vector3::repeat(f32::NEG_INFINITY),
            ),
            |(lo, hi), &i| {
                let p = points[i as usize];
                (lo.inf(&p), hi.sup(&p))
            },
        );
        let scale = (hi - lo).map(|extent| {
            if extent > 0.0 {
                f64::from((1u32 << 21) - 1) / f64::from(extent)
            } else {
                0.0
            }
        });
        let code = |i: u32| {
            let p = points[i as usize];
            let q = |axis: usize| (f64::from(p[axis] - lo[axis]) * scale[axis]) as u64;
            morton3(q(0), q(1), q(2))
        };
        let mut keyed: Vec<(u64, u32)> = kept.par_iter().map(|&i| (code(i), i)).collect();
        keyed.par_sort_unstable();
        let kept: Vec<u32> = keyed.into_iter().map(|(_, i)| i).collect();
        Ok(Self {
            positions: kept.iter().map(|&i| points[i as usize]).collect(),
            labels: kept.iter().map(|&i| point_labels[i as usize]).collect(),
            original: kept,
            by_original: points.to_vec(),
            instance_mask: instance_mask.to_vec(),
            total: points.len(),
        })
    }

    /// Number of instance points kept.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether no instance point was kept.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The targets of one image, as [`project_targets`] computes them.
    ///
    /// # Errors
    /// [`GeometryError::WrongShape`] when the label image does not match the
    /// camera, [`GeometryError::NonFinite`] for a non-finite pose,
    /// [`GeometryError::InvalidOption`] for an invalid camera.
    pub fn project(
        &self,
        camera: &Camera,
        pose: &Pose,
        label_image: &[LabelId],
        options: &TargetOptions,
    ) -> Result<Targets, GeometryError> {
        let projector = check_image(camera, pose, label_image)?;
        let mut targets = project(
            &projector,
            label_image,
            &self.positions,
            &self.labels,
            &|i| self.original[i],
            &|i| self.by_original[i as usize],
            &self.instance_mask,
            options.splat_radius,
        );
        targets.counts.points = self.total;
        Ok(targets)
    }
}

/// Interleaves the low 21 bits of three integers (a Z-order code).
fn morton3(x: u64, y: u64, z: u64) -> u64 {
    fn spread(mut v: u64) -> u64 {
        v &= 0x1f_ffff;
        v = (v | v << 32) & 0x1f_0000_0000_ffff;
        v = (v | v << 16) & 0x1f_0000_ff00_00ff;
        v = (v | v << 8) & 0x100f_00f0_0f00_f00f;
        v = (v | v << 4) & 0x10c3_0c30_c30c_30c3;
        v = (v | v << 2) & 0x1249_2492_4924_9249;
        v
    }
    spread(x) | spread(y) << 1 | spread(z) << 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_interleaves_bits() {
        assert_eq!(morton3(1, 0, 0), 1);
        assert_eq!(morton3(0, 1, 0), 2);
        assert_eq!(morton3(0, 0, 1), 4);
        assert_eq!(morton3(3, 0, 0), 0b1001);
        let max = (1 << 21) - 1;
        assert_eq!(morton3(max, max, max), (1 << 63) - 1);
    }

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
