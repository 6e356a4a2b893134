//! Pose refinement from labels and the map's geometry: the predicted instance
//! boundaries aligned with the map's building silhouettes.
//!
//! RANSAC on the network's coordinates inherits their per-building shifts
//! (the whole building predicted a little off), which no robust average
//! removes. The labels carry independent evidence: where a building's
//! corners and roof line meet the sky, the road or another building. This
//! stage takes the RANSAC pose and minimises over the 6 DoF
//!
//! ```text
//! Σ_pairs ρ_b( n_e · p̂(T X) )  +  w_prior Σ_inliers ρ_p( |tangent(p̂(T X_i)) at y_i|² )
//! ```
//!
//! * **Predicted edges** `e`: every pair of neighbouring output pixels (the
//!   azimuth wraps for a panorama) whose labels differ and at least one of
//!   which is a building of the map. An edge sits at the midpoint of the two
//!   pixel centres' bearings `y_e`, with the unit tangent normal `n_e`
//!   across it; it is a boundary of each building it touches.
//! * **Map silhouette points** `X`: points sampled along the silhouette edges
//!   of the map's cuboids as seen from the current camera centre (an edge
//!   whose two faces are one front-, one back-facing), every
//!   `sample_spacing_px`, kept when no other cuboid hides them.
//! * **Pairs** (ICP, re-associated every outer iteration): each visible
//!   silhouette point of building `l` with the nearest predicted edge of `l`,
//!   and each predicted edge of `l` with the nearest silhouette point of `l`
//!   (the symmetric term), within `gate_px`. The residual `n_e · p̂` is the
//!   signed angle across the edge, so a point may slide along it freely.
//! * **The prior**: RANSAC's inlier correspondences with the tangent-plane
//!   angular residual of [`crate::pose::refine`], down-weighted by
//!   `prior_weight`: it holds the degrees of freedom the silhouettes leave
//!   open, while the silhouettes correct the per-building shifts.
//!
//! Both losses are Cauchy (IRLS), the steps Levenberg-Marquardt with the
//! update `R ← exp([ω]×) R`, `t ← t + δt` as in [`crate::pose::refine`].
//! The result is kept only if the label agreement (the share of output pixels
//! whose label the cuboids, ray cast at the pose, reproduce) does not drop
//! and the pose moved less than the `max_*_change` bounds.

use std::time::Instant;

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::error::{GeometryError, check_same_len};
use crate::labels::LabelId;
use crate::map::Cuboid;
use crate::rigid::Pose;

/// Which pose refinement runs after RANSAC (`gucr localise --refine`,
/// `gucr.Localiser(refine=...)`); absent, the map's default
/// (`ransac.label_align`) decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Refine {
    /// Align the predicted building boundaries with the map's cuboids
    /// ([`refine_localised`]).
    Labels,
    /// RANSAC's pose as it is.
    None,
}

/// Options of [`align_labels`]. Angles in pixels of the label image (its
/// angle per pixel at the centre: `360° / width` for a panorama, `1 / fx`
/// radians for a pinhole camera), distances in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelAlignOptions {
    /// Re-associations (and silhouette re-sampling) at most (default 8).
    pub outer_iterations: usize,
    /// Levenberg-Marquardt steps per association (default 4).
    pub inner_iterations: usize,
    /// Spacing of the silhouette samples seen from the camera (default 0.25 px).
    pub sample_spacing_px: f64,
    /// A silhouette point and a predicted edge pair up only closer than
    /// this (default 1.5 px).
    pub gate_px: f64,
    /// Scale of the Cauchy loss on the boundary residuals (default 0.4 px).
    pub boundary_loss_px: f64,
    /// Weight of each prior correspondence relative to a boundary pair
    /// (default 0.1; 0 turns the prior off).
    pub prior_weight: f64,
    /// Scale of the Cauchy loss on the prior's angles (default 1 px).
    pub prior_loss_px: f64,
    /// Prior correspondences used at most, evenly spread (default 2,000).
    pub max_prior: usize,
    /// Cuboids whose nearest point is farther than this from the camera
    /// are left out (default 250 m).
    pub max_range_m: f64,
    /// A refined pose that moved farther than this is refused (default 3 m).
    pub max_position_change_m: f64,
    /// ... or turned more than this (default 5°).
    pub max_rotation_change_deg: f64,
    /// Fewer boundary pairs than this: the pose is left as it is (default 30).
    pub min_pairs: usize,
}

impl Default for LabelAlignOptions {
    fn default() -> Self {
        Self {
            outer_iterations: 8,
            inner_iterations: 4,
            sample_spacing_px: 0.25,
            gate_px: 1.5,
            boundary_loss_px: 0.4,
            prior_weight: 0.1,
            prior_loss_px: 1.0,
            max_prior: 2000,
            max_range_m: 250.0,
            max_position_change_m: 3.0,
            max_rotation_change_deg: 5.0,
            min_pairs: 30,
        }
    }
}

impl LabelAlignOptions {
    /// Checks every value.
    ///
    /// # Errors
    /// [`GeometryError::InvalidOption`] naming the option.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let positive = [
            ("label_align.sample_spacing_px", self.sample_spacing_px),
            ("label_align.gate_px", self.gate_px),
            ("label_align.boundary_loss_px", self.boundary_loss_px),
            ("label_align.prior_loss_px", self.prior_loss_px),
            ("label_align.max_range_m", self.max_range_m),
            (
                "label_align.max_position_change_m",
                self.max_position_change_m,
            ),
            (
                "label_align.max_rotation_change_deg",
                self.max_rotation_change_deg,
            ),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(GeometryError::InvalidOption {
                    name,
                    reason: format!("must be a positive number, got {v}"),
                });
            }
        }
        if !(self.prior_weight.is_finite() && self.prior_weight >= 0.0) {
            return Err(GeometryError::InvalidOption {
                name: "label_align.prior_weight",
                reason: format!("must be 0 or more, got {}", self.prior_weight),
            });
        }
        Ok(())
    }
}

/// What [`align_labels`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelAlignReport {
    /// Whether the refined pose replaced the input pose.
    pub accepted: bool,
    /// Why not, when it was not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected_because: Option<String>,
    /// Share of the output pixels whose label the map reproduces at the
    /// input pose.
    pub agreement_before: f64,
    /// ... at the refined pose (before acceptance).
    pub agreement_after: f64,
    /// Robust boundary cost per pair (squared radians) at the first and
    /// the last association.
    pub boundary_cost_before: f64,
    /// See `boundary_cost_before`.
    pub boundary_cost_after: f64,
    /// Boundary pairs at the last association.
    pub pairs: usize,
    /// Predicted edges (pixel pairs across a building boundary).
    pub predicted_edges: usize,
    /// Outer iterations run.
    pub iterations: usize,
    /// How far the camera centre moved, metres.
    pub position_change_m: f64,
    /// How far the camera turned, degrees.
    pub rotation_change_deg: f64,
    /// Time taken, milliseconds.
    pub ms: f64,
}

/// The refined pose and the report.
#[derive(Debug, Clone)]
pub struct LabelAligned {
    /// The refined pose when accepted, else the input pose.
    pub pose: Pose,
    /// What happened.
    pub report: LabelAlignReport,
}

/// A predicted boundary between two neighbouring output pixels.
#[derive(Debug, Clone, Copy)]
struct Edge {
    bearing: Vector3<f64>,
    normal: Vector3<f64>,
}

/// A visible silhouette point of the map.
#[derive(Debug, Clone, Copy)]
struct Sample {
    point: Vector3<f64>,
    label: LabelId,
}

/// The predicted edges, grouped by the buildings they bound.
struct EdgeIndex {
    edges: Vec<Edge>,
    /// Per label id (dense): indices into `edges`.
    by_label: Vec<Vec<usize>>,
}

/// Refines `initial` by aligning the predicted labels with the map's cuboids.
///
/// `labels` holds one label per pixel of `camera`'s image (the network's
/// output grid); `prior_bearings` and `prior_points` are the inlier
/// correspondences of RANSAC (bearings in the camera frame, points in the
/// world). Never worsens the label agreement: when the refined pose does not
/// agree at least as well, or too little is seen, `initial` comes back with
/// `accepted: false`.
///
/// # Errors
/// [`GeometryError::WrongShape`] when `labels` does not fit the camera,
/// [`GeometryError::MismatchedLengths`] for the prior, and
/// [`GeometryError::InvalidOption`] for bad options.
#[allow(
    clippy::too_many_lines,
    reason = "the Gauss-Newton loop with its damping, prior and stopping rules in one place, as the method describes it"
)]
pub fn align_labels(
    initial: &Pose,
    camera: &Camera,
    labels: &[LabelId],
    prior_bearings: &[Vector3<f64>],
    prior_points: &[Vector3<f64>],
    cuboids: &[Cuboid],
    options: &LabelAlignOptions,
) -> Result<LabelAligned, GeometryError> {
    let started = Instant::now();
    options.validate()?;
    let pixels = camera.width() as usize * camera.height() as usize;
    if labels.len() != pixels {
        return Err(GeometryError::WrongShape {
            what: "label image",
            expected: format!("{}x{} = {pixels} labels", camera.width(), camera.height()),
            actual: format!("{} labels", labels.len()),
        });
    }
    check_same_len(
        "prior bearings",
        prior_bearings.len(),
        "prior points",
        prior_points.len(),
    )?;
    let max_label = cuboids.iter().map(|c| usize::from(c.label) + 1).max();
    let mut has_cuboid = vec![false; max_label.unwrap_or(0)];
    for c in cuboids {
        has_cuboid[usize::from(c.label)] = true;
    }
    let edges = predicted_edges(camera, labels, &has_cuboid);
    let near: Vec<&Cuboid> = {
        let centre = initial.centre_in_world();
        cuboids
            .iter()
            .filter(|c| (c.centre - centre).norm() - c.half_extents.norm() <= options.max_range_m)
            .collect()
    };
    let agreement_before = label_agreement(initial, camera, labels, &near, &has_cuboid);
    let mut report = LabelAlignReport {
        accepted: false,
        rejected_because: None,
        agreement_before,
        agreement_after: agreement_before,
        boundary_cost_before: 0.0,
        boundary_cost_after: 0.0,
        pairs: 0,
        predicted_edges: edges.edges.len(),
        iterations: 0,
        position_change_m: 0.0,
        rotation_change_deg: 0.0,
        ms: 0.0,
    };
    let prior = spread_prior(prior_bearings, prior_points, options.max_prior);
    let mut pose = *initial;
    let pixel = pixel_angle(camera);
    let gate_cos = (options.gate_px * pixel)
        .min(std::f64::consts::FRAC_PI_2)
        .cos();
    for outer in 0..options.outer_iterations {
        let samples = silhouette_samples(&pose, &near, options.sample_spacing_px * pixel);
        let pairs = associate(&pose, &samples, &edges, gate_cos, has_cuboid.len());
        report.pairs = pairs.len();
        if pairs.len() < options.min_pairs {
            if outer == 0 {
                report.rejected_because = Some(format!(
                    "{} boundary pairs, {} needed (too little of the map's buildings in view)",
                    pairs.len(),
                    options.min_pairs
                ));
                report.ms = started.elapsed().as_secs_f64() * 1e3;
                return Ok(LabelAligned {
                    pose: *initial,
                    report,
                });
            }
            break;
        }
        let problem = Problem {
            pairs: &pairs,
            prior: &prior,
            options,
            pixel,
        };
        if outer == 0 {
            report.boundary_cost_before = problem.boundary_cost(&pose) / pairs.len() as f64;
        }
        let before = pose;
        pose = problem.minimise(&pose, options.inner_iterations);
        report.boundary_cost_after = problem.boundary_cost(&pose) / pairs.len() as f64;
        report.iterations = outer + 1;
        let moved = pose.position_error(&before);
        let turned = pose.rotation_error_deg(&before);
        if moved < 1e-4 && turned < 1e-3 {
            break;
        }
    }
    report.position_change_m = pose.position_error(initial);
    report.rotation_change_deg = pose.rotation_error_deg(initial);
    report.agreement_after = label_agreement(&pose, camera, labels, &near, &has_cuboid);
    report.rejected_because = if !pose.is_finite() {
        Some("the refined pose is not finite".into())
    } else if report.position_change_m > options.max_position_change_m {
        Some(format!(
            "moved {:.2} m, more than max_position_change_m {}",
            report.position_change_m, options.max_position_change_m
        ))
    } else if report.rotation_change_deg > options.max_rotation_change_deg {
        Some(format!(
            "turned {:.2}°, more than max_rotation_change_deg {}",
            report.rotation_change_deg, options.max_rotation_change_deg
        ))
    } else if report.agreement_after < report.agreement_before {
        Some(format!(
            "label agreement fell from {:.4} to {:.4}",
            report.agreement_before, report.agreement_after
        ))
    } else {
        None
    };
    report.accepted = report.rejected_because.is_none();
    report.ms = started.elapsed().as_secs_f64() * 1e3;
    Ok(LabelAligned {
        pose: if report.accepted { pose } else { *initial },
        report,
    })
}

/// [`align_labels`] after [`crate::localise::localise`]: the prior is the
/// RANSAC inliers among `localised`'s correspondences, whose bearings come
/// from `camera` (the grid `labels` is on). Replaces
/// `localised.result.pose` when the refinement is accepted.
///
/// # Errors
/// As [`align_labels`]; a correspondence outside the image is
/// [`GeometryError::WrongShape`].
pub fn refine_localised(
    localised: &mut crate::localise::Localised,
    camera: &Camera,
    labels: &[LabelId],
    cuboids: &[Cuboid],
    options: &LabelAlignOptions,
) -> Result<LabelAlignReport, GeometryError> {
    let width = camera.width() as usize;
    let pixels = width * camera.height() as usize;
    let table = camera.bearing_table();
    let mut bearings = Vec::new();
    let mut points = Vec::new();
    for (k, &i) in localised.used.iter().enumerate() {
        if !localised.result.inliers.get(k).copied().unwrap_or(false) {
            continue;
        }
        let Some(sp) = localised.scene_points.get(i) else {
            continue;
        };
        if sp.pixel_index >= pixels {
            return Err(GeometryError::WrongShape {
                what: "scene point pixel index",
                expected: format!("below {pixels} (the label image's pixels)"),
                actual: sp.pixel_index.to_string(),
            });
        }
        let (col, row) = (sp.pixel_index % width, sp.pixel_index / width);
        bearings.push(table.get(col as u32, row as u32));
        points.push(sp.point_in_world);
    }
    let out = align_labels(
        &localised.result.pose,
        camera,
        labels,
        &bearings,
        &points,
        cuboids,
        options,
    )?;
    localised.result.pose = out.pose;
    Ok(out.report)
}

/// Edges between neighbouring pixels of different labels, one of them a
/// building with a cuboid. The azimuth wraps for a panorama.
fn predicted_edges(camera: &Camera, labels: &[LabelId], has_cuboid: &[bool]) -> EdgeIndex {
    let (w, h) = (camera.width() as usize, camera.height() as usize);
    let bearings = camera.bearing_table();
    let wraps = matches!(camera, Camera::Equirectangular { .. });
    let known = |l: LabelId| has_cuboid.get(usize::from(l)).copied().unwrap_or(false);
    let mut index = EdgeIndex {
        edges: Vec::new(),
        by_label: vec![Vec::new(); has_cuboid.len()],
    };
    let mut push = |a: (usize, usize), b: (usize, usize)| {
        let (la, lb) = (labels[a.1 * w + a.0], labels[b.1 * w + b.0]);
        if la == lb || !(known(la) || known(lb)) {
            return;
        }
        let ya = bearings.get(a.0 as u32, a.1 as u32);
        let yb = bearings.get(b.0 as u32, b.1 as u32);
        let bearing = (ya + yb).normalize();
        let across = yb - ya;
        let normal = across - bearing * bearing.dot(&across);
        let Some(normal) = normal.try_normalize(1e-12) else {
            return;
        };
        let k = index.edges.len();
        index.edges.push(Edge { bearing, normal });
        for l in [la, lb] {
            if known(l) {
                index.by_label[usize::from(l)].push(k);
            }
        }
    };
    for row in 0..h {
        for col in 0..w {
            if col + 1 < w {
                push((col, row), (col + 1, row));
            } else if wraps && w > 1 {
                push((col, row), (0, row));
            }
            if row + 1 < h {
                push((col, row), (col, row + 1));
            }
        }
    }
    index
}

/// Points along the silhouette edges of the cuboids seen from `pose`'s
/// centre, every `spacing` radians, that no other cuboid hides.
fn silhouette_samples(pose: &Pose, cuboids: &[&Cuboid], spacing: f64) -> Vec<Sample> {
    let centre = pose.centre_in_world();
    let mut samples = Vec::new();
    for (ci, c) in cuboids.iter().enumerate() {
        let q = c.local_from_world(&centre);
        let h = c.half_extents;
        // front[axis][0] for the −face, [1] for the +face.
        let front = |axis: usize, positive: bool| {
            if positive {
                q[axis] > h[axis]
            } else {
                q[axis] < -h[axis]
            }
        };
        for k in 0..3 {
            let (i, j) = ((k + 1) % 3, (k + 2) % 3);
            for (si, sj) in [(false, false), (false, true), (true, false), (true, true)] {
                if front(i, si) == front(j, sj) {
                    continue;
                }
                let sign = |s: bool| if s { 1.0 } else { -1.0 };
                let mut a = Vector3::zeros();
                a[i] = sign(si) * h[i];
                a[j] = sign(sj) * h[j];
                let mut b = a;
                a[k] = -h[k];
                b[k] = h[k];
                let (wa, wb) = (c.world_from_local(&a), c.world_from_local(&b));
                let (da, db) = (wa - centre, wb - centre);
                let angle = da.angle(&db);
                if !angle.is_finite() {
                    continue;
                }
                let n = ((angle / spacing).ceil() as usize).clamp(1, 400);
                for m in 0..n {
                    let s = (m as f64 + 0.5) / n as f64;
                    let point = wa + (wb - wa) * s;
                    let ray = point - centre;
                    let hidden = cuboids.iter().enumerate().any(|(di, d)| {
                        di != ci
                            && d.ray_interval(&centre, &ray)
                                .is_some_and(|(enter, exit)| enter.max(0.0) < exit.min(1.0) - 1e-6)
                    });
                    if !hidden {
                        samples.push(Sample {
                            point,
                            label: c.label,
                        });
                    }
                }
            }
        }
    }
    samples
}

/// A boundary pair: a silhouette point and a predicted edge.
#[derive(Debug, Clone, Copy)]
struct Pair {
    point: Vector3<f64>,
    /// The unit normal across the edge, in the tangent plane at its bearing:
    /// `n · p̂ = 0` is the great circle along the edge.
    normal: Vector3<f64>,
}

/// Pairs each silhouette point with the nearest predicted edge of its label,
/// and each predicted edge with the nearest silhouette point of each of its
/// labels, within the gate (cosine of the angle).
fn associate(
    pose: &Pose,
    samples: &[Sample],
    edges: &EdgeIndex,
    gate_cos: f64,
    labels: usize,
) -> Vec<Pair> {
    let mut by_label: Vec<Vec<(Vector3<f64>, Vector3<f64>)>> = vec![Vec::new(); labels];
    let mut pairs = Vec::new();
    for s in samples {
        let Some(dir) = pose.transform_point(&s.point).try_normalize(1e-12) else {
            continue;
        };
        let l = usize::from(s.label);
        by_label[l].push((s.point, dir));
        let best = edges.by_label[l]
            .iter()
            .map(|&e| (e, edges.edges[e].bearing.dot(&dir)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((e, cos)) = best
            && cos > gate_cos
        {
            let edge = edges.edges[e];
            pairs.push(Pair {
                point: s.point,
                normal: edge.normal,
            });
        }
    }
    for (l, edge_ids) in edges.by_label.iter().enumerate() {
        let seen = &by_label[l];
        if seen.is_empty() {
            continue;
        }
        for &e in edge_ids {
            let edge = edges.edges[e];
            let best = seen
                .iter()
                .map(|(p, dir)| (p, edge.bearing.dot(dir)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((p, cos)) = best
                && cos > gate_cos
            {
                pairs.push(Pair {
                    point: *p,
                    normal: edge.normal,
                });
            }
        }
    }
    pairs
}

/// A prior correspondence with its tangent basis.
#[derive(Debug, Clone, Copy)]
struct PriorPoint {
    point: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

fn spread_prior(bearings: &[Vector3<f64>], points: &[Vector3<f64>], max: usize) -> Vec<PriorPoint> {
    let n = bearings.len();
    let take = n.min(max);
    (0..take)
        .map(|k| k * n / take.max(1))
        .filter_map(|i| {
            let y = bearings[i].try_normalize(1e-12)?;
            if !points[i].iter().all(|v| v.is_finite()) {
                return None;
            }
            let helper = if y.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let e1 = y.cross(&helper).normalize();
            let e2 = y.cross(&e1);
            Some(PriorPoint {
                point: points[i],
                e1,
                e2,
            })
        })
        .collect()
}

/// The angle of one pixel of the label image at its centre, radians.
fn pixel_angle(camera: &Camera) -> f64 {
    match *camera {
        Camera::Equirectangular { width, .. } => std::f64::consts::TAU / f64::from(width.max(1)),
        Camera::Pinhole { fx, fy, .. } => 1.0 / fx.abs().min(fy.abs()).max(1e-9),
    }
}

/// The cost of one association.
struct Problem<'a> {
    pairs: &'a [Pair],
    prior: &'a [PriorPoint],
    options: &'a LabelAlignOptions,
    /// Radians per pixel.
    pixel: f64,
}

/// `d p̂ / d(ω, δt)` for `p = R X + t` under `R ← exp([ω]×) R`, `t ← t + δt`,
/// with `p̂` the unit vector of `p`: rows of `(I − p̂ p̂ᵀ)/|p| · [−[RX]×, I]`.
fn unit_jacobian(pose: &Pose, point: &Vector3<f64>) -> Option<(Vector3<f64>, [Vector6<f64>; 3])> {
    let rx = pose.rotation * point;
    let p = rx + pose.translation;
    let norm = p.norm();
    if norm < 1e-9 {
        return None;
    }
    let u = p / norm;
    let proj = (Matrix3::identity() - u * u.transpose()) / norm;
    // d p / d ω = −[RX]×, d p / d t = I.
    let skew = rx.cross_matrix();
    let dp_domega = -skew;
    let rows = std::array::from_fn(|r| {
        let pr = proj.row(r);
        let w = pr * dp_domega;
        Vector6::new(w[0], w[1], w[2], pr[0], pr[1], pr[2])
    });
    Some((u, rows))
}

/// `a · J` for the three rows of a unit Jacobian.
fn dot_rows(a: &Vector3<f64>, rows: &[Vector6<f64>; 3]) -> Vector6<f64> {
    rows[0] * a.x + rows[1] * a.y + rows[2] * a.z
}

/// Cauchy loss `c² ln(1 + s/c²)` of a squared residual `s`, and its IRLS weight.
fn cauchy(s: f64, c2: f64) -> (f64, f64) {
    (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
}

impl Problem<'_> {
    fn boundary_c2(&self) -> f64 {
        (self.options.boundary_loss_px * self.pixel).powi(2)
    }

    fn prior_c2(&self) -> f64 {
        (self.options.prior_loss_px * self.pixel).powi(2)
    }

    /// Boundary residuals `n · p̂` (radians, for small angles).
    fn boundary_cost(&self, pose: &Pose) -> f64 {
        let c2 = self.boundary_c2();
        self.pairs
            .iter()
            .map(|pair| {
                let u = pose.transform_point(&pair.point).normalize();
                cauchy(pair.normal.dot(&u).powi(2), c2).0
            })
            .sum()
    }

    fn cost(&self, pose: &Pose) -> f64 {
        let c2 = self.prior_c2();
        let prior: f64 = self
            .prior
            .iter()
            .map(|pp| {
                let u = pose.transform_point(&pp.point).normalize();
                cauchy(pp.e1.dot(&u).powi(2) + pp.e2.dot(&u).powi(2), c2).0
            })
            .sum();
        self.boundary_cost(pose) + self.options.prior_weight * prior
    }

    /// The Gauss-Newton system `(JᵀWJ, JᵀWr)` at `pose` with IRLS weights.
    fn normal_equations(&self, pose: &Pose) -> (Matrix6<f64>, Vector6<f64>) {
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let bc2 = self.boundary_c2();
        for pair in self.pairs {
            let Some((u, rows)) = unit_jacobian(pose, &pair.point) else {
                continue;
            };
            let r = pair.normal.dot(&u);
            let j = dot_rows(&pair.normal, &rows);
            let (_, w) = cauchy(r * r, bc2);
            h += j * j.transpose() * w;
            g += j * (w * r);
        }
        let pc2 = self.prior_c2();
        let pw = self.options.prior_weight;
        if pw > 0.0 {
            for pp in self.prior {
                let Some((u, rows)) = unit_jacobian(pose, &pp.point) else {
                    continue;
                };
                let (r1, r2) = (pp.e1.dot(&u), pp.e2.dot(&u));
                let (j1, j2) = (dot_rows(&pp.e1, &rows), dot_rows(&pp.e2, &rows));
                let (_, w) = cauchy(r1 * r1 + r2 * r2, pc2);
                let w = w * pw;
                h += (j1 * j1.transpose() + j2 * j2.transpose()) * w;
                g += (j1 * r1 + j2 * r2) * w;
            }
        }
        (h, g)
    }

    /// Levenberg-Marquardt steps at most `iterations`.
    fn minimise(&self, start: &Pose, iterations: usize) -> Pose {
        let mut pose = *start;
        let mut cost = self.cost(&pose);
        let mut lambda = 1e-3;
        for _ in 0..iterations {
            let (h, g) = self.normal_equations(&pose);
            let mut improved = false;
            for _ in 0..6 {
                let mut a = h;
                for d in 0..6 {
                    a[(d, d)] += lambda * h[(d, d)].max(1e-9);
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&(-g))) else {
                    lambda *= 10.0;
                    continue;
                };
                let candidate = apply_step(&pose, &step);
                let c = self.cost(&candidate);
                if c.is_finite() && c < cost {
                    pose = candidate;
                    cost = c;
                    lambda = (lambda * 0.1).max(1e-9);
                    improved = true;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        pose
    }
}

/// `R ← exp([ω]×) R`, `t ← t + δt` for `step = (ω, δt)`.
fn apply_step(pose: &Pose, step: &Vector6<f64>) -> Pose {
    let omega = Vector3::new(step[0], step[1], step[2]);
    Pose::new(
        Rotation3::from_scaled_axis(omega) * pose.rotation,
        pose.translation + Vector3::new(step[3], step[4], step[5]),
    )
}

/// The label the cuboids show along a world ray (`None`: no building).
fn cast(origin: &Vector3<f64>, direction: &Vector3<f64>, cuboids: &[&Cuboid]) -> Option<LabelId> {
    let mut best: Option<(f64, LabelId)> = None;
    for c in cuboids {
        if let Some(t) = c.ray_hit(origin, direction)
            && best.is_none_or(|(bt, _)| t < bt)
        {
            best = Some((t, c.label));
        }
    }
    best.map(|(_, l)| l)
}

/// Share of the pixels whose predicted label the cuboids reproduce at
/// `pose`: a building pixel where its own cuboid is hit first, any other
/// pixel where no cuboid is hit. Pixels of buildings without a cuboid are
/// left out.
fn label_agreement(
    pose: &Pose,
    camera: &Camera,
    labels: &[LabelId],
    cuboids: &[&Cuboid],
    has_cuboid: &[bool],
) -> f64 {
    let bearings = camera.bearing_table();
    let world_from_camera = pose.inverse();
    let origin = world_from_camera.translation;
    let w = camera.width();
    let (mut agree, mut total) = (0usize, 0usize);
    for (i, &l) in labels.iter().enumerate() {
        let building = has_cuboid.get(usize::from(l)).copied().unwrap_or(false);
        let dir = world_from_camera.rotation * bearings.get(i as u32 % w, i as u32 / w);
        let seen = cast(&origin, &dir, cuboids);
        total += 1;
        agree += usize::from(if building {
            seen == Some(l)
        } else {
            seen.is_none()
        });
    }
    if total == 0 {
        0.0
    } else {
        agree as f64 / total as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn cuboid(label: LabelId, x: f64, y: f64, hx: f64, hy: f64, hz: f64, yaw: f64) -> Cuboid {
        Cuboid {
            label,
            centre: Vector3::new(x, y, hz),
            half_extents: Vector3::new(hx, hy, hz),
            yaw,
        }
    }

    /// A street of boxes around the origin on both sides.
    fn street() -> Vec<Cuboid> {
        let mut v = Vec::new();
        let mut label = 7;
        for k in -3..=3 {
            let x = f64::from(k) * 16.0;
            let h = 6.0 + f64::from((k + 3) % 4) * 3.0;
            v.push(cuboid(label, x, 14.0, 6.0, 5.0, h, 0.05 * f64::from(k)));
            v.push(cuboid(
                label + 1,
                x + 5.0,
                -15.0,
                5.5,
                4.0,
                h + 2.0,
                -0.04 * f64::from(k),
            ));
            label += 2;
        }
        v
    }

    /// The camera 2.5 m above the street, looking along +x (camera z).
    fn true_pose() -> Pose {
        // Camera axes in the world: z (forward) = +x, x (right) = −y, y (down) = −z.
        let r_wc = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        Pose::from_centre(
            Rotation3::from_matrix_unchecked(r_wc.transpose()),
            Vector3::new(1.0, 0.5, 2.5),
        )
    }

    /// The cuboids' labels ray cast at every output pixel (classes 0 elsewhere).
    fn render(pose: &Pose, camera: &Camera, cuboids: &[Cuboid]) -> Vec<LabelId> {
        let refs: Vec<&Cuboid> = cuboids.iter().collect();
        let table = camera.bearing_table();
        let wc = pose.inverse();
        let (w, h) = (camera.width(), camera.height());
        (0..w * h)
            .map(|i| {
                let dir = wc.rotation * table.get(i % w, i / w);
                cast(&wc.translation, &dir, &refs).unwrap_or(0)
            })
            .collect()
    }

    fn perturbed(pose: &Pose) -> Pose {
        let rot = Rotation3::from_scaled_axis(Vector3::new(0.004, -0.01, 0.012)) * pose.rotation;
        Pose::from_centre(rot, pose.centre_in_world() + Vector3::new(0.4, -0.3, 0.15))
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let pose = perturbed(&true_pose());
        let point = Vector3::new(12.0, 9.0, 7.0);
        let normal = Vector3::new(0.3, -0.5, 0.2).normalize();
        let (_, rows) = unit_jacobian(&pose, &point).unwrap();
        let analytic = dot_rows(&normal, &rows);
        let r = |p: &Pose| normal.dot(&p.transform_point(&point).normalize());
        let eps = 1e-6;
        for d in 0..6 {
            let mut step = Vector6::zeros();
            step[d] = eps;
            let plus = r(&apply_step(&pose, &step));
            step[d] = -eps;
            let minus = r(&apply_step(&pose, &step));
            assert_relative_eq!((plus - minus) / (2.0 * eps), analytic[d], epsilon = 1e-7);
        }
    }

    #[test]
    fn edges_wrap_around_the_panorama() {
        let camera = Camera::equirectangular(8, 4);
        let mut labels = vec![0u16; 32];
        labels[7] = 7; // last column of row 0 beside column 0
        let edges = predicted_edges(
            &camera,
            &labels,
            &[false; 7].into_iter().chain([true]).collect::<Vec<_>>(),
        );
        // Left, right (wrapped) and below.
        assert_eq!(edges.edges.len(), 3);
        assert_eq!(edges.by_label[7].len(), 3);
        for e in &edges.edges {
            assert_relative_eq!(e.normal.dot(&e.bearing), 0.0, epsilon = 1e-12);
            assert_relative_eq!(e.normal.norm(), 1.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn silhouettes_are_the_outline_of_a_box() {
        let c = cuboid(7, 20.0, 0.0, 5.0, 5.0, 5.0, 0.0);
        let pose = Pose::from_centre(Rotation3::identity(), Vector3::new(0.0, 0.0, 2.5));
        let samples = silhouette_samples(&pose, &[&c], 1f64.to_radians());
        assert!(!samples.is_empty());
        // Every sample lies on an edge of the box (two coordinates at ±h).
        for s in &samples {
            let q = c.local_from_world(&s.point);
            let on = (0..3).filter(|&k| (q[k].abs() - 5.0).abs() < 1e-9).count();
            assert!(on >= 2, "{q:?}");
        }
        // Seen from the −x side at mid height: the front face (−x) is the
        // only side face seen, top is not seen (camera below 10 m), so the
        // outline is the front face's four edges: no sample has q.x = +5.
        assert!(samples.iter().all(|s| c.local_from_world(&s.point).x < 0.0));
    }

    #[test]
    fn a_hidden_box_gives_no_samples() {
        let front = cuboid(7, 20.0, 0.0, 5.0, 20.0, 20.0, 0.0);
        let back = cuboid(8, 40.0, 0.0, 3.0, 3.0, 5.0, 0.0);
        let pose = Pose::from_centre(Rotation3::identity(), Vector3::new(0.0, 0.0, 2.5));
        let samples = silhouette_samples(&pose, &[&front, &back], 1f64.to_radians());
        assert!(samples.iter().all(|s| s.label == 7));
    }

    #[test]
    fn converges_back_from_a_perturbed_pose_with_true_labels() {
        let camera = Camera::equirectangular(64, 32);
        let truth = true_pose();
        let cuboids = street();
        let labels = render(&truth, &camera, &cuboids);
        let start = perturbed(&truth);
        assert!(start.position_error(&truth) > 0.5);
        let out = align_labels(
            &start,
            &camera,
            &labels,
            &[],
            &[],
            &cuboids,
            &LabelAlignOptions::default(),
        )
        .unwrap();
        let r = &out.report;
        assert!(r.accepted, "{r:?}");
        assert!(r.agreement_after >= r.agreement_before);
        // Labels alone (no prior) on a 64x32 grid (5.6° pixels): measured
        // 0.52 m / 1.1° -> 0.15 m / 0.54°.
        let (dp, dr) = (
            out.pose.position_error(&truth),
            out.pose.rotation_error_deg(&truth),
        );
        let (dp0, dr0) = (
            start.position_error(&truth),
            start.rotation_error_deg(&truth),
        );
        assert!(dp < 0.5 * dp0 && dr < 0.7 * dr0, "{dp} m {dr} deg, {r:?}");
    }

    #[test]
    fn nothing_in_view_leaves_the_pose_and_bad_input_is_refused() {
        let camera = Camera::equirectangular(64, 32);
        let truth = true_pose();
        let labels = vec![0u16; 64 * 32];
        let out = align_labels(
            &truth,
            &camera,
            &labels,
            &[],
            &[],
            &street(),
            &LabelAlignOptions::default(),
        )
        .unwrap();
        assert!(!out.report.accepted);
        assert_eq!(out.pose, truth);
        let bad = align_labels(
            &truth,
            &camera,
            &labels[1..],
            &[],
            &[],
            &street(),
            &LabelAlignOptions::default(),
        );
        assert!(matches!(bad, Err(GeometryError::WrongShape { .. })));
        let options = LabelAlignOptions {
            gate_px: -1.0,
            ..LabelAlignOptions::default()
        };
        let bad = align_labels(&truth, &camera, &labels, &[], &[], &street(), &options);
        assert!(matches!(bad, Err(GeometryError::InvalidOption { .. })));
    }
}
