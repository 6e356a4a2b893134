//! Building-aligned cuboids: the paper's approximate maps.
//!
//! A [`Cuboid`] stands upright in the world (z up) and is turned by `yaw`
//! about the vertical: a point with local coordinates `q` (in
//! `[-h, h]` per axis, `h` = `half_extents`) is at
//! `centre + Rz(yaw) q` in the world, so the local x axis points along
//! `(cos yaw, sin yaw, 0)`. Fitted cuboids are canonical:
//! `half_extents.x >= half_extents.y` and `yaw` in `(-π/2, π/2]`.
//!
//! [`fit_cuboid`] takes the minimum-area rectangle around the points'
//! horizontal positions (their convex hull, then rotating calipers; one of
//! the optimal rectangle's sides lies on a hull edge) and the vertical
//! extent of their heights.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::error::{MapError, check_same_len};
use crate::labels::{LabelId, LabelTable};
use crate::pointcloud::PointCloud;

/// An upright box approximating one building instance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cuboid {
    /// The instance it approximates.
    pub label: LabelId,
    /// Its centre in the world, metres.
    pub centre: Vector3<f64>,
    /// Half its size along its local x, y and z axes, metres (z is vertical).
    pub half_extents: Vector3<f64>,
    /// Rotation about world z from world x to the local x axis, radians.
    pub yaw: f64,
}

impl Cuboid {
    /// Checks that every value is finite and the half extents are not negative.
    pub fn validate(&self) -> Result<(), MapError> {
        let finite = self
            .centre
            .iter()
            .chain(self.half_extents.iter())
            .all(|v| v.is_finite())
            && self.yaw.is_finite();
        if !finite {
            return Err(MapError::content(
                format!("cuboid of label {}", self.label),
                "centre, half extents and yaw must be finite",
            ));
        }
        if self.half_extents.iter().any(|&h| h < 0.0) {
            return Err(MapError::content(
                format!("cuboid of label {}", self.label),
                format!(
                    "half extents must not be negative, got {:?}",
                    self.half_extents.as_slice()
                ),
            ));
        }
        Ok(())
    }

    /// `Rz(yaw)`: the rotation from local to world axes.
    pub fn world_from_local_rotation(&self) -> Matrix3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    /// The local coordinates of a world point.
    pub fn local_from_world(&self, point_in_world: &Vector3<f64>) -> Vector3<f64> {
        self.world_from_local_rotation().transpose() * (point_in_world - self.centre)
    }

    /// The world position of local coordinates.
    pub fn world_from_local(&self, point_in_local: &Vector3<f64>) -> Vector3<f64> {
        self.world_from_local_rotation() * point_in_local + self.centre
    }

    /// The eight corners in the world: bit 0 of the index selects +x, bit 1
    /// +y, bit 2 +z (local axes).
    pub fn corners(&self) -> [Vector3<f64>; 8] {
        std::array::from_fn(|i| {
            let sign = |bit: usize| if (i >> bit) & 1 == 1 { 1.0 } else { -1.0 };
            let h = self.half_extents;
            self.world_from_local(&Vector3::new(sign(0) * h.x, sign(1) * h.y, sign(2) * h.z))
        })
    }

    /// Whether a world point lies inside or on the cuboid (with a tolerance, metres).
    pub fn contains(&self, point_in_world: &Vector3<f64>, tolerance_m: f64) -> bool {
        let q = self.local_from_world(point_in_world);
        (0..3).all(|k| q[k].abs() <= self.half_extents[k] + tolerance_m)
    }

    /// The parameters `(t_enter, t_exit)` where the line `origin + t direction`
    /// is inside the cuboid (exact slab test), or `None` when it misses.
    /// `t_enter` may be negative (the origin is inside or the box is behind).
    pub fn ray_interval(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
    ) -> Option<(f64, f64)> {
        let r_t = self.world_from_local_rotation().transpose();
        slab(
            &(r_t * (origin - self.centre)),
            &(r_t * direction),
            &self.half_extents,
        )
    }

    /// The smallest `t > 0` where the ray `origin + t direction` meets the
    /// cuboid's surface: where it enters, or, from inside, where it leaves.
    pub fn ray_hit(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> Option<f64> {
        let (enter, exit) = self.ray_interval(origin, direction)?;
        first_positive(enter, exit)
    }
}

/// The slab test in the box's own frame (axis-aligned box `[-h, h]`).
#[inline]
pub(crate) fn slab(
    origin: &Vector3<f64>,
    direction: &Vector3<f64>,
    half: &Vector3<f64>,
) -> Option<(f64, f64)> {
    let mut enter = f64::NEG_INFINITY;
    let mut exit = f64::INFINITY;
    for k in 0..3 {
        let (o, d, h) = (origin[k], direction[k], half[k]);
        if d == 0.0 {
            // Parallel to this pair of faces: inside the slab or never.
            if o.abs() > h {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d;
        let a = (-h - o) * inv;
        let b = (h - o) * inv;
        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
        enter = enter.max(lo);
        exit = exit.min(hi);
        if enter > exit {
            return None;
        }
    }
    Some((enter, exit))
}

/// The first positive of an entry/exit pair.
#[inline]
pub(crate) fn first_positive(enter: f64, exit: f64) -> Option<f64> {
    if enter > 0.0 {
        Some(enter)
    } else if exit > 0.0 {
        Some(exit)
    } else {
        None
    }
}

/// Options of [`fit_cuboid`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CuboidFitOptions {
    /// Fraction `f` of each instance's points to ignore as outliers, in
    /// `[0, 0.5)`; default 0 (every point counts). With `n` points,
    /// `floor(f n)` points farthest from the horizontal median are left out
    /// of the footprint, and the vertical extent runs between the heights of
    /// rank `floor(f n / 2)` from either end. On clean points this shrinks a
    /// footprint by about `f` of its size (its far corners are left out too).
    pub outlier_fraction: f64,
}

impl CuboidFitOptions {
    /// Checks the outlier fraction.
    pub fn validate(&self) -> Result<(), MapError> {
        if (0.0..0.5).contains(&self.outlier_fraction) {
            Ok(())
        } else {
            Err(MapError::InvalidOption {
                name: "outlier_fraction",
                reason: format!("must be in [0, 0.5), got {}", self.outlier_fraction),
            })
        }
    }
}

/// Fits an upright minimum-footprint cuboid to one instance's points.
///
/// One point gives a zero-sized cuboid, collinear points a flat one (its
/// width is zero); both are valid and ray casting treats them exactly.
/// Errors when `points` is empty or holds a non-finite value.
pub fn fit_cuboid(
    label: LabelId,
    points: &[Vector3<f64>],
    options: &CuboidFitOptions,
) -> Result<Cuboid, MapError> {
    options.validate()?;
    super::check_instance_points(label, points)?;
    let n = points.len();
    let dropped = (options.outlier_fraction * n as f64).floor() as usize;

    // Work relative to the mean so that city-sized coordinates keep precision.
    let origin = points.iter().sum::<Vector3<f64>>() / n as f64;
    let mut xy: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [p.x - origin.x, p.y - origin.y])
        .collect();
    if dropped > 0 {
        xy = without_farthest(xy, dropped);
    }
    let rect = min_area_rectangle(&convex_hull(xy));

    let drop_z = dropped / 2;
    let (z_min, z_max) = if drop_z == 0 {
        points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.z), hi.max(p.z))
            })
    } else {
        let mut z: Vec<f64> = points.iter().map(|p| p.z).collect();
        let lo = *z.select_nth_unstable_by(drop_z, f64::total_cmp).1;
        let hi = *z.select_nth_unstable_by(n - 1 - drop_z, f64::total_cmp).1;
        (lo, hi)
    };

    let (mut half_x, mut half_y, mut yaw) = (rect.half[0], rect.half[1], rect.angle);
    if half_x < half_y {
        std::mem::swap(&mut half_x, &mut half_y);
        yaw += FRAC_PI_2;
    }
    yaw -= PI * (yaw / PI).round();
    if yaw <= -FRAC_PI_2 {
        yaw += PI;
    }
    Ok(Cuboid {
        label,
        centre: Vector3::new(
            origin.x + rect.centre[0],
            origin.y + rect.centre[1],
            0.5 * (z_min + z_max),
        ),
        half_extents: Vector3::new(half_x, half_y, 0.5 * (z_max - z_min)),
        yaw,
    })
}

/// Fits a cuboid to every instance of `labels` that has points, by ascending
/// label (instances are fitted in parallel).
pub fn fit_cuboids(
    cloud: &PointCloud,
    labels: &LabelTable,
    options: &CuboidFitOptions,
) -> Result<Vec<Cuboid>, MapError> {
    options.validate()?;
    check_same_len(
        "point positions",
        cloud.positions.len(),
        "point labels",
        cloud.labels.len(),
    )?;
    let mask = labels.instance_mask();
    let is_instance = |l: LabelId| mask.get(usize::from(l)).copied().unwrap_or(false);
    // Group the points by label with a counting sort into one exact-size
    // buffer (no per-instance reallocations).
    let mut start = vec![0usize; mask.len() + 1];
    for (i, (p, &l)) in cloud.positions.iter().zip(&cloud.labels).enumerate() {
        if !is_instance(l) {
            continue;
        }
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return Err(MapError::NonFinite {
                what: "point positions",
                index: i,
            });
        }
        start[usize::from(l) + 1] += 1;
    }
    for k in 1..start.len() {
        start[k] += start[k - 1];
    }
    let mut next = start.clone();
    let mut grouped = vec![Vector3::zeros(); start[mask.len()]];
    for (p, &l) in cloud.positions.iter().zip(&cloud.labels) {
        if is_instance(l) {
            let slot = &mut next[usize::from(l)];
            grouped[*slot] = p.cast::<f64>();
            *slot += 1;
        }
    }
    labels
        .instance_ids()
        .into_par_iter()
        .filter(|&l| start[usize::from(l)] < start[usize::from(l) + 1])
        .map(|l| {
            let range = start[usize::from(l)]..start[usize::from(l) + 1];
            fit_cuboid(l, &grouped[range], options)
        })
        .collect()
}

/// `points` without the `count` farthest from their coordinate-wise median.
fn without_farthest(points: Vec<[f64; 2]>, count: usize) -> Vec<[f64; 2]> {
    let median = |k: usize| {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let centre = [median(0), median(1)];
    let dist2 = |p: &[f64; 2]| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2);
    let mut d: Vec<f64> = points.iter().map(dist2).collect();
    let keep = points.len() - count;
    let threshold = *d.select_nth_unstable_by(keep - 1, f64::total_cmp).1;
    points
        .into_iter()
        .filter(|p| dist2(p) <= threshold)
        .collect()
}

/// `(b - o) × (c - o)`.
#[inline]
fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

#[inline]
fn dot(p: [f64; 2], u: [f64; 2]) -> f64 {
    p[0] * u[0] + p[1] * u[1]
}

/// The convex hull, counter-clockwise, without collinear points (Andrew's
/// monotone chain). Fewer than three distinct points, or collinear ones,
/// give the one or two extreme points.
pub(crate) fn convex_hull(points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let mut points = without_interior(points);
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(points.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        // The last point of each chain starts the other one.
        hull.pop();
    }
    hull
}

/// Drops the points strictly inside the polygon of the extreme points in
/// eight directions (Akl-Toussaint): they cannot be hull vertices, and in a
/// dense cloud they are nearly all points, so the hull's sort stays small.
fn without_interior(points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    if points.len() < 16 {
        return points;
    }
    // Directions at 0°, 45°, ..., 315°: their extreme points are hull
    // vertices in counter-clockwise order.
    let directions: [[f64; 2]; 8] = [
        [1.0, 0.0],
        [1.0, 1.0],
        [0.0, 1.0],
        [-1.0, 1.0],
        [-1.0, 0.0],
        [-1.0, -1.0],
        [0.0, -1.0],
        [1.0, -1.0],
    ];
    // One pass over the points, plain comparisons (the points are finite).
    let mut best = [points[0]; 8];
    let mut score = directions.map(|d| dot(points[0], d));
    for &p in &points[1..] {
        for k in 0..8 {
            let v = dot(p, directions[k]);
            if v > score[k] {
                score[k] = v;
                best[k] = p;
            }
        }
    }
    let mut octagon: Vec<[f64; 2]> = Vec::with_capacity(8);
    for b in best {
        if octagon.last() != Some(&b) {
            octagon.push(b);
        }
    }
    while octagon.len() > 1 && octagon.first() == octagon.last() {
        octagon.pop();
    }
    let m = octagon.len();
    // Too few distinct extremes (collinear points), or a polygon that turns
    // the wrong way (rounding): keep everything rather than risk dropping a
    // hull vertex.
    if m < 3 || (0..m).any(|i| cross(octagon[i], octagon[(i + 1) % m], octagon[(i + 2) % m]) < 0.0)
    {
        return points;
    }
    points
        .into_iter()
        .filter(|&p| (0..m).any(|i| cross(octagon[i], octagon[(i + 1) % m], p) <= 0.0))
        .collect()
}

/// A rectangle: centre, half sizes along its first axis (at `angle`) and
/// the perpendicular one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rectangle {
    pub centre: [f64; 2],
    pub half: [f64; 2],
    pub angle: f64,
}

impl Rectangle {
    pub(crate) fn area(&self) -> f64 {
        4.0 * self.half[0] * self.half[1]
    }
}

/// The minimum-area rectangle around a convex polygon given counter-clockwise
/// (rotating calipers, `O(h)`). Ties go to the first hull edge.
pub(crate) fn min_area_rectangle(hull: &[[f64; 2]]) -> Rectangle {
    let h = hull.len();
    match h {
        0 => {
            return Rectangle {
                centre: [0.0; 2],
                half: [0.0; 2],
                angle: 0.0,
            };
        }
        1 => {
            return Rectangle {
                centre: hull[0],
                half: [0.0; 2],
                angle: 0.0,
            };
        }
        2 => {
            let (a, b) = (hull[0], hull[1]);
            let d = [b[0] - a[0], b[1] - a[1]];
            return Rectangle {
                centre: [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])],
                half: [0.5 * d[0].hypot(d[1]), 0.0],
                angle: d[1].atan2(d[0]),
            };
        }
        _ => {}
    }
    let axis = |i: usize| {
        let (a, b) = (hull[i], hull[(i + 1) % h]);
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = d[0].hypot(d[1]);
        let u = [d[0] / len, d[1] / len];
        (u, [-u[1], u[0]])
    };
    let arg_best = |u: [f64; 2], sign: f64| {
        (0..h)
            .max_by(|&a, &b| (sign * dot(hull[a], u)).total_cmp(&(sign * dot(hull[b], u))))
            .unwrap_or(0)
    };
    let (u0, n0) = axis(0);
    let (mut right, mut top, mut left) = (arg_best(u0, 1.0), arg_best(n0, 1.0), arg_best(u0, -1.0));
    let advance = |mut k: usize, dir: [f64; 2], sign: f64| {
        for _ in 0..h {
            let next = (k + 1) % h;
            if sign * dot(hull[next], dir) > sign * dot(hull[k], dir) {
                k = next;
            } else {
                break;
            }
        }
        k
    };
    let mut best: Option<Rectangle> = None;
    for i in 0..h {
        let (u, n) = axis(i);
        right = advance(right, u, 1.0);
        top = advance(top, n, 1.0);
        left = advance(left, u, -1.0);
        let (min_u, max_u) = (dot(hull[left], u), dot(hull[right], u));
        let (min_n, max_n) = (dot(hull[i], n), dot(hull[top], n));
        let (cu, cn) = (0.5 * (min_u + max_u), 0.5 * (min_n + max_n));
        let rect = Rectangle {
            centre: [cu * u[0] + cn * n[0], cu * u[1] + cn * n[1]],
            half: [0.5 * (max_u - min_u), 0.5 * (max_n - min_n)],
            angle: u[1].atan2(u[0]),
        };
        if best.is_none_or(|b| rect.area() < b.area()) {
            best = Some(rect);
        }
    }
    best.unwrap_or(Rectangle {
        centre: hull[0],
        half: [0.0; 2],
        angle: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use approx::assert_relative_eq;

    fn brute_force(hull: &[[f64; 2]]) -> f64 {
        let h = hull.len();
        (0..h)
            .map(|i| {
                let (a, b) = (hull[i], hull[(i + 1) % h]);
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
                let n = [-u[1], u[0]];
                let span = |d: [f64; 2]| {
                    let v: Vec<f64> = hull.iter().map(|&p| dot(p, d)).collect();
                    v.iter().copied().fold(f64::MIN, f64::max)
                        - v.iter().copied().fold(f64::MAX, f64::min)
                };
                span(u) * span(n)
            })
            .fold(f64::MAX, f64::min)
    }

    #[test]
    fn calipers_match_brute_force_on_random_sets() {
        let mut rng = Rng::new(11);
        for trial in 0..200 {
            let n = 3 + trial % 40;
            let pts: Vec<[f64; 2]> = (0..n)
                .map(|_| [rng.unit_f64() * 10.0 - 5.0, rng.unit_f64() * 4.0 - 2.0])
                .collect();
            let hull = convex_hull(pts.clone());
            // Every point is inside the hull (left of or on every edge).
            for &p in &pts {
                for i in 0..hull.len() {
                    assert!(cross(hull[i], hull[(i + 1) % hull.len()], p) >= -1e-12);
                }
            }
            if hull.len() < 3 {
                continue;
            }
            let rect = min_area_rectangle(&hull);
            assert_relative_eq!(rect.area(), brute_force(&hull), max_relative = 1e-9);
        }
    }

    fn area(polygon: &[[f64; 2]]) -> f64 {
        let n = polygon.len();
        0.5 * (0..n)
            .map(|i| cross([0.0; 2], polygon[i], polygon[(i + 1) % n]))
            .sum::<f64>()
    }

    /// The monotone chain without the interior filter, for comparison.
    fn plain_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let mut sorted = points.to_vec();
        sorted.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        sorted.dedup();
        let few: Vec<[f64; 2]> = sorted.iter().copied().take(15).collect();
        // Below 16 points the filter is off: split and merge hulls instead.
        let mut hull = convex_hull(few);
        for chunk in sorted[15.min(sorted.len())..].chunks(10) {
            hull.extend_from_slice(chunk);
            hull = convex_hull(hull.clone());
        }
        hull
    }

    #[test]
    fn interior_filter_keeps_every_hull_vertex() {
        let mut rng = Rng::new(12);
        // Grids (many ties and collinear points), rotated grids and random clouds.
        for trial in 0..60 {
            let angle = f64::from(trial) * 0.13;
            let (s, c) = angle.sin_cos();
            let pts: Vec<[f64; 2]> = (0..400)
                .map(|i| {
                    let (x, y) = if trial % 2 == 0 {
                        (f64::from(i % 20), f64::from(i / 20))
                    } else {
                        (rng.unit_f64() * 30.0, rng.unit_f64() * 5.0)
                    };
                    if trial % 3 == 0 {
                        [x, y]
                    } else {
                        [c * x - s * y, s * x + c * y]
                    }
                })
                .collect();
            // Near-collinear points on rotated grid edges may be kept or
            // dropped by rounding, so compare what matters: the area, and
            // that every point is inside.
            let (hull, plain) = (convex_hull(pts.clone()), plain_hull(&pts));
            assert_relative_eq!(area(&hull), area(&plain), max_relative = 1e-12);
            for &p in &pts {
                for i in 0..hull.len() {
                    assert!(
                        cross(hull[i], hull[(i + 1) % hull.len()], p) >= -1e-9,
                        "trial {trial}"
                    );
                }
            }
        }
    }

    #[test]
    fn hull_of_degenerate_sets() {
        assert_eq!(convex_hull(vec![[1.0, 1.0]; 5]), vec![[1.0, 1.0]]);
        let line = convex_hull(vec![[0.0, 0.0], [2.0, 2.0], [1.0, 1.0], [3.0, 3.0]]);
        assert_eq!(line, vec![[0.0, 0.0], [3.0, 3.0]]);
        let rect = min_area_rectangle(&line);
        assert_relative_eq!(rect.half[0], 18f64.sqrt() / 2.0, epsilon = 1e-12);
        assert_relative_eq!(rect.angle, PI / 4.0, epsilon = 1e-12);
    }

    #[test]
    fn slab_handles_parallel_rays_and_inside_origins() {
        let h = Vector3::new(1.0, 2.0, 3.0);
        // Along +x through the middle.
        let (a, b) = slab(&Vector3::new(-5.0, 0.0, 0.0), &Vector3::x(), &h).unwrap();
        assert_relative_eq!(a, 4.0);
        assert_relative_eq!(b, 6.0);
        // Parallel to the y faces, outside them: miss.
        assert!(slab(&Vector3::new(-5.0, 2.5, 0.0), &Vector3::x(), &h).is_none());
        // Grazing the face exactly: a hit.
        assert!(slab(&Vector3::new(-5.0, 2.0, 0.0), &Vector3::x(), &h).is_some());
        // From inside: first positive is the exit.
        let (a, b) = slab(&Vector3::zeros(), &Vector3::z(), &h).unwrap();
        assert_eq!(first_positive(a, b), Some(3.0));
        // Box behind the ray.
        let (a, b) = slab(&Vector3::new(5.0, 0.0, 0.0), &Vector3::x(), &h).unwrap();
        assert_eq!(first_positive(a, b), None);
    }
}
