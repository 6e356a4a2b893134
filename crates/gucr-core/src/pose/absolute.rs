//! The absolute-pose estimator for RANSAC, and the facade that composes
//! validation, RANSAC, refinement and the quality figures.

use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{Matrix3, Matrix3x6, SymmetricEigen, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::epnp::{EPNP_MIN_POINTS, epnp};
use super::p3p::p3p;
use super::ransac::{
    Estimator, MinimalSolver, PREFIX_LEN, PREFIX_SIGMAS, RansacOptions, Score, ScoreBound, ransac,
};
use super::refine::{RefineOptions, refine_pose};
use crate::error::GeometryError;
use crate::rigid::Pose;
use crate::rng::Rng;
use crate::scratch::{self, Scratch};

/// Options of [`estimate_absolute_pose`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AbsolutePoseOptions {
    /// Robust estimation.
    pub ransac: RansacOptions,
    /// Final refinement on the inliers.
    pub refine: RefineOptions,
}

impl AbsolutePoseOptions {
    /// What the paper describes: RANSAC with EPnP on 6-point samples, exactly
    /// 1000 iterations, inliers under 0.22°, no local optimisation
    /// ([`RansacOptions::paper`]), and no Levenberg-Marquardt refinement: the
    /// final pose is the EPnP refit on all inliers of the best model.
    /// gucr's defaults add P3P sampling, local optimisation and LM, and are
    /// more accurate.
    pub fn paper() -> Self {
        Self {
            ransac: RansacOptions::paper(),
            refine: RefineOptions {
                enabled: false,
                ..RefineOptions::default()
            },
        }
    }
}

/// Figures that let a caller decide whether to trust a pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    /// Inliers over correspondences.
    pub inlier_ratio: f64,
    /// Mean angular error of the inliers, degrees.
    pub mean_inlier_error_deg: f64,
    /// Standard deviation of the camera centre (root of the covariance trace),
    /// from the refinement's Hessian and residuals, in world units. Infinite
    /// when the inliers do not constrain the pose.
    pub position_sigma_m: f64,
    /// Standard deviation of the rotation, degrees (same model).
    pub rotation_sigma_deg: f64,
}

/// The estimated pose and its support.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AbsolutePoseResult {
    /// `camera_from_world`.
    pub pose: Pose,
    /// One flag per input correspondence.
    #[serde(skip)]
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// RANSAC iterations run.
    pub iterations: usize,
    /// Refinement iterations run (0 when refinement is off).
    pub refine_iterations: usize,
    /// Trust figures.
    pub quality: Quality,
}

/// Inliers used by each local optimisation at most.
const LO_MAX_DATA: usize = 1024;

/// Structure-of-arrays data in random order, for fast scoring.
#[derive(Debug, Clone)]
struct Soa {
    x: Scratch<f64>,
    y: Scratch<f64>,
    z: Scratch<f64>,
}

impl Soa {
    /// `v` in `order`, in one pass (one random read per datum, not three).
    fn gather(v: &[Vector3<f64>], order: &[usize]) -> Self {
        let mut soa = Self {
            x: scratch::take(order.len()),
            y: scratch::take(order.len()),
            z: scratch::take(order.len()),
        };
        for &i in order {
            let p = v[i];
            soa.x.push(p.x);
            soa.y.push(p.y);
            soa.z.push(p.z);
        }
        soa
    }

    fn get(&self, i: usize) -> Vector3<f64> {
        Vector3::new(self.x[i], self.y[i], self.z[i])
    }
}

/// Data per lane group of the scoring loop: lane `k` of a chunk sums data
/// `k`, `k + LANES`, ...; the lanes are summed in a fixed order at the end
/// of each chunk. Independent lanes let the compiler keep the loop in
/// vector registers (a single running sum would serialise the additions),
/// and the fixed order keeps the cost deterministic.
const LANES: usize = 8;
/// Data scored between two checks of the bounds (a multiple of [`LANES`];
/// [`PREFIX_LEN`] is a multiple of it).
const CHUNK: usize = 16;
const _: () = assert!(CHUNK.is_multiple_of(LANES) && PREFIX_LEN.is_multiple_of(CHUNK));

/// Data per block of the passes over all data without early exits (a full
/// score, the inliers of a model). Above [`PARALLEL_SCAN_MIN`] data the
/// blocks run on rayon; a full score is always summed block by block in
/// order, so it is the same on any number of threads. These passes run
/// between RANSAC's parallel waves (local optimisation, the final fit), and
/// serial they were a quarter of a 20,000-datum run's time on one thread.
const SCAN_BLOCK: usize = 2048;
const PARALLEL_SCAN_MIN: usize = 2 * SCAN_BLOCK;
const _: () = assert!(SCAN_BLOCK.is_multiple_of(CHUNK));

/// `block(k)` for every [`SCAN_BLOCK`] `k` of `blocks`, in order; on rayon
/// when `parallel`, there are two blocks or more and rayon has more than one
/// thread (the blocks and their order are the same either way).
fn per_block<T: Send>(
    parallel: bool,
    blocks: std::ops::Range<usize>,
    block: impl Fn(usize) -> T + Sync + Send,
) -> Vec<T> {
    if parallel && blocks.len() > 1 && rayon::current_num_threads() > 1 {
        blocks.into_par_iter().map(block).collect()
    } else {
        blocks.map(block).collect()
    }
}

/// A model's rotation and translation as plain arrays, for the scoring loop.
fn model_arrays(model: &Pose) -> ([[f64; 3]; 3], [f64; 3]) {
    let r = model.rotation.matrix();
    (
        [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
        ],
        [
            model.translation.x,
            model.translation.y,
            model.translation.z,
        ],
    )
}

/// MSAC score of `model` with the early exits of [`ScoreBound`]; without
/// any (a full score) on many data, in blocks (see [`SCAN_BLOCK`]).
#[inline]
fn score_lanes(e: &AbsolutePoseEstimator, model: &Pose, bound: &ScoreBound) -> Option<Score> {
    let (rot, t) = model_arrays(model);
    let n = e.order.len();
    let unbounded = bound.max_cost == f64::INFINITY && bound.prefix_min_inliers == 0;
    if !unbounded || n < PARALLEL_SCAN_MIN {
        return score_range(e, &rot, &t, 0..n, bound);
    }
    let block = |k: usize| {
        let range = k * SCAN_BLOCK..((k + 1) * SCAN_BLOCK).min(n);
        score_range(e, &rot, &t, range, &ScoreBound::NONE)
    };
    let blocks = per_block(e.parallel, 0..n.div_ceil(SCAN_BLOCK), block);
    let mut total = Score {
        inliers: 0,
        cost: 0.0,
    };
    for part in blocks {
        let part = part?;
        total.inliers += part.inliers;
        total.cost += part.cost;
    }
    Some(total)
}

avx2_or_portable! {
    /// The scoring loop over the stored data `range` (the prefix test
    /// applies to a range that starts at 0).
    fn score_range / score_range_avx2 = score_range_body(
        e: &AbsolutePoseEstimator,
        rot: &[[f64; 3]; 3],
        t: &[f64; 3],
        range: std::ops::Range<usize>,
        bound: &ScoreBound,
    ) -> Option<Score>
}

avx2_or_portable! {
    /// The inliers among the stored data `range` (stored indices, in order)
    /// and, `with_error`, the sum of their angular errors (radians).
    fn scan_range / scan_range_avx2 = scan_range_body(
        e: &AbsolutePoseEstimator,
        rot: &[[f64; 3]; 3],
        t: &[f64; 3],
        range: std::ops::Range<usize>,
        with_error: bool,
    ) -> (Vec<usize>, f64)
}

/// The loop of [`score_range`]; always inlined, so that each caller
/// compiles it for its own target features.
#[allow(
    clippy::inline_always,
    reason = "must inline into score_range_avx2 to be compiled for AVX2"
)]
#[inline(always)]
fn score_range_body(
    e: &AbsolutePoseEstimator,
    rot: &[[f64; 3]; 3],
    t: &[f64; 3],
    range: std::ops::Range<usize>,
    bound: &ScoreBound,
) -> Option<Score> {
    let thr = e.threshold_sin2;
    let (first, n) = (range.start, range.end);
    let data = [
        &e.points.x[..n],
        &e.points.y[..n],
        &e.points.z[..n],
        &e.bearings.x[..n],
        &e.bearings.y[..n],
        &e.bearings.z[..n],
    ];
    let mut inliers = 0usize;
    let mut cost = 0.0f64;
    let mut start = first;
    while start + CHUNK <= n {
        let mut lane_cost = [0.0f64; LANES];
        let mut lane_inliers = [0u64; LANES];
        for group in 0..CHUNK / LANES {
            let at = start + group * LANES;
            // Six slices, not `data.map(..)`: a closure would not inherit
            // score_range_avx2's target features, and the loop would stay
            // scalar there.
            let lanes = at..at + LANES;
            let (px, py, pz) = (
                &data[0][lanes.clone()],
                &data[1][lanes.clone()],
                &data[2][lanes.clone()],
            );
            let (bx, by, bz) = (
                &data[3][lanes.clone()],
                &data[4][lanes.clone()],
                &data[5][lanes],
            );
            for k in 0..LANES {
                let (c, inlier) =
                    residual(rot, t, thr, [px[k], py[k], pz[k]], [bx[k], by[k], bz[k]]);
                lane_cost[k] += c;
                lane_inliers[k] += u64::from(inlier);
            }
        }
        cost += lane_cost.iter().sum::<f64>();
        inliers += lane_inliers.iter().sum::<u64>() as usize;
        start += CHUNK;
        if cost > bound.max_cost {
            return None;
        }
        if first == 0 && start == PREFIX_LEN && inliers < bound.prefix_min_inliers {
            return None;
        }
    }
    // The tail (fewer than CHUNK data), lane by lane as above.
    let mut lane_cost = [0.0f64; LANES];
    for i in start..n {
        let (c, inlier) = residual(
            rot,
            t,
            thr,
            [data[0][i], data[1][i], data[2][i]],
            [data[3][i], data[4][i], data[5][i]],
        );
        lane_cost[(i - start) % LANES] += c;
        inliers += usize::from(inlier);
    }
    cost += lane_cost.iter().sum::<f64>();
    // (The prefix test has run: with PREFIX_LEN data or more, the full
    // chunks above reach it.)
    if cost > bound.max_cost {
        return None;
    }
    Some(Score { inliers, cost })
}

/// The loop of [`scan_range`]: residuals a chunk at a time (branch-free, as
/// in [`score_range_body`], so the inliers are exactly those it counts),
/// then the chunk's inliers collected.
#[allow(
    clippy::inline_always,
    reason = "must inline into scan_range_avx2 to be compiled for AVX2"
)]
#[inline(always)]
fn scan_range_body(
    e: &AbsolutePoseEstimator,
    rot: &[[f64; 3]; 3],
    t: &[f64; 3],
    range: std::ops::Range<usize>,
    with_error: bool,
) -> (Vec<usize>, f64) {
    let thr = e.threshold_sin2;
    let n = range.end;
    let (px, py, pz) = (&e.points.x[..n], &e.points.y[..n], &e.points.z[..n]);
    let (bx, by, bz) = (&e.bearings.x[..n], &e.bearings.y[..n], &e.bearings.z[..n]);
    let mut idx = Vec::new();
    let mut error = 0.0;
    let mut start = range.start;
    while start < n {
        let len = CHUNK.min(n - start);
        let mut sin2 = [0.0f64; CHUNK];
        let mut inlier = [false; CHUNK];
        if len == CHUNK {
            for k in 0..CHUNK {
                let i = start + k;
                (sin2[k], inlier[k]) =
                    residual(rot, t, thr, [px[i], py[i], pz[i]], [bx[i], by[i], bz[i]]);
            }
        } else {
            for k in 0..len {
                let i = start + k;
                (sin2[k], inlier[k]) =
                    residual(rot, t, thr, [px[i], py[i], pz[i]], [bx[i], by[i], bz[i]]);
            }
        }
        for k in 0..len {
            if inlier[k] {
                idx.push(start + k);
                if with_error {
                    error += sin2[k].sqrt().asin();
                }
            }
        }
        start += len;
    }
    (idx, error)
}

/// One datum's MSAC cost (`sin²` of the angle between the bearing and the
/// transformed point, capped at the threshold; the threshold when behind)
/// and whether it is an inlier. Branch-free so that it vectorises.
#[allow(
    clippy::inline_always,
    reason = "the loop body of score_lanes: must inline to vectorise"
)]
#[inline(always)]
fn residual(rot: &[[f64; 3]; 3], t: &[f64; 3], thr: f64, p: [f64; 3], b: [f64; 3]) -> (f64, bool) {
    let qx = rot[0][0] * p[0] + rot[0][1] * p[1] + rot[0][2] * p[2] + t[0];
    let qy = rot[1][0] * p[0] + rot[1][1] * p[1] + rot[1][2] * p[2] + t[1];
    let qz = rot[2][0] * p[0] + rot[2][1] * p[1] + rot[2][2] * p[2] + t[2];
    let dot = b[0] * qx + b[1] * qy + b[2] * qz;
    let cx = b[1] * qz - b[2] * qy;
    let cy = b[2] * qx - b[0] * qz;
    let cz = b[0] * qy - b[1] * qx;
    let cross2 = cx * cx + cy * cy + cz * cz;
    let norm2 = qx * qx + qy * qy + qz * qz;
    // sin² θ < thr  ⇔  |b × q|² < thr |q|², and in front: b·q > 0 (an
    // inlier has norm2 > 0, so the division is only used where defined).
    #[allow(
        clippy::needless_bitwise_bool,
        reason = "`&` evaluates both sides: no branch in the vectorised loop"
    )]
    let inlier = (dot > 0.0) & (cross2 < thr * norm2);
    let sin2 = cross2 / norm2;
    (if inlier { sin2 } else { thr }, inlier)
}

/// Absolute pose from bearings and world points, for [`ransac`].
///
/// World points are stored relative to their centroid so that scoring in
/// far-from-origin coordinates (UTM, say) keeps its precision; models are
/// poses of the centred frame and are shifted back at the end.
#[derive(Debug)]
pub struct AbsolutePoseEstimator {
    bearings: Soa,
    points: Soa,
    /// `order[k]` is the input index of the `k`-th stored datum.
    order: Scratch<usize>,
    centroid: Vector3<f64>,
    /// `sin²` of the inlier threshold.
    threshold_sin2: f64,
    solver: MinimalSolver,
    refine: RefineOptions,
    /// Full passes over the data on rayon ([`RansacOptions::parallel`]).
    parallel: bool,
    /// The most inliers local optimisation has fitted EPnP on so far: EPnP
    /// runs again only when a new best model's support has grown past it (RANSAC
    /// calls local optimisation in a fixed order, so this stays
    /// deterministic and independent of the thread count).
    epnp_support: AtomicUsize,
}

impl AbsolutePoseEstimator {
    /// Builds the estimator. Inputs must already be validated (finite, unit bearings).
    fn new(checked: &Checked, points: &[Vector3<f64>], options: &AbsolutePoseOptions) -> Self {
        let (bearings, centroid) = (&checked.unit, checked.centroid);
        let n = points.len();
        let order = shuffled(n, options.ransac.seed);
        let gather_points = || {
            let mut soa = Soa::gather(points, &order);
            for (v, c) in [
                (&mut soa.x, centroid.x),
                (&mut soa.y, centroid.y),
                (&mut soa.z, centroid.z),
            ] {
                for x in v.iter_mut() {
                    *x -= c;
                }
            }
            soa
        };
        let gather_bearings = || Soa::gather(bearings, &order);
        let (bearings, points) = if options.ransac.parallel && n >= PARALLEL_SCAN_MIN {
            rayon::join(gather_bearings, gather_points)
        } else {
            (gather_bearings(), gather_points())
        };
        let sin = options.ransac.threshold_deg.to_radians().sin();
        Self {
            bearings,
            points,
            order,
            centroid,
            threshold_sin2: sin * sin,
            solver: options.ransac.solver,
            refine: RefineOptions {
                max_iterations: 5,
                ..options.refine.clone()
            },
            parallel: options.ransac.parallel,
            epnp_support: AtomicUsize::new(0),
        }
    }

    /// The inliers of `model` if it has `target` or more, counted in
    /// doubling prefixes of the (randomly ordered) data; `None` once a
    /// prefix shows [`PREFIX_SIGMAS`] standard deviations fewer than a model
    /// with `target` inliers would (see [`first_model_reaching`]).
    fn reaches(&self, model: &Pose, target: usize) -> Option<usize> {
        let n = self.order.len();
        let (rot, t) = model_arrays(model);
        let count = |range: std::ops::Range<usize>| {
            score_range(self, &rot, &t, range, &ScoreBound::NONE).map_or(0, |s| s.inliers)
        };
        let ratio = (target as f64 / n.max(1) as f64).min(1.0);
        let (mut inliers, mut end) = (0, 0);
        while end < n {
            // max-then-min, not clamp: n may be below PREFIX_LEN.
            let next = (2 * end).max(PREFIX_LEN).min(n);
            inliers += count(end..next);
            end = next;
            if inliers >= target {
                return Some(inliers + count(end..n));
            }
            let m = end as f64;
            let least = m * ratio - PREFIX_SIGMAS * (m * ratio * (1.0 - ratio)).sqrt();
            if (inliers as f64) < least {
                return None;
            }
        }
        None
    }

    /// Indices (in stored order) of the inliers of a model.
    fn inlier_indices(&self, model: &Pose) -> Scratch<usize> {
        let blocks = self.inlier_scan(model, 0..self.num_blocks(), false);
        let mut all = scratch::take(blocks.iter().map(|(idx, _)| idx.len()).sum());
        for (idx, _) in blocks {
            all.extend(idx);
        }
        all
    }

    /// The first `limit` inliers of `model` in stored (random) order, of its
    /// `support` inliers in all: [`Self::inlier_indices`] cut to `limit`,
    /// from a scan of the blocks expected to hold them (a quarter more, and
    /// the rest only if they fall short) instead of all data. Local
    /// optimisation fits on 1,024 inliers: at 50% inliers that is a fifth
    /// of 20,000 data.
    fn first_inliers(&self, model: &Pose, limit: usize, support: usize) -> Scratch<usize> {
        let n = self.order.len();
        let blocks = self.num_blocks();
        let wanted = limit.min(support) as f64;
        let expected =
            (1.25 * wanted / support.max(1) as f64 * n as f64 / SCAN_BLOCK as f64).ceil();
        // max-then-min: never panics, and the scan covers at least one block.
        let first = (expected as usize).max(1).min(blocks);
        let mut idx = scratch::take(limit);
        for (part, _) in self.inlier_scan(model, 0..first, false) {
            idx.extend(part);
        }
        if idx.len() < limit && first < blocks {
            for (part, _) in self.inlier_scan(model, first..blocks, false) {
                idx.extend(part);
            }
        }
        idx.truncate(limit);
        idx
    }

    /// Blocks of [`SCAN_BLOCK`] data.
    fn num_blocks(&self) -> usize {
        self.order.len().div_ceil(SCAN_BLOCK)
    }

    /// The inliers of a model (indices in stored order) and, `with_error`,
    /// the sum of their angular errors (radians), per [`SCAN_BLOCK`] of
    /// `blocks` in order.
    fn inlier_scan(
        &self,
        model: &Pose,
        blocks: std::ops::Range<usize>,
        with_error: bool,
    ) -> Vec<(Vec<usize>, f64)> {
        let n = self.order.len();
        let (rot, t) = model_arrays(model);
        let block = |k: usize| {
            let range = k * SCAN_BLOCK..((k + 1) * SCAN_BLOCK).min(n);
            scan_range(self, &rot, &t, range, with_error)
        };
        per_block(self.parallel, blocks, block)
    }

    /// `sin²` of the angular error of datum `i`, `None` when behind its
    /// bearing: the definition that the tests check the scoring loops by.
    #[cfg(test)]
    fn sin2_error(&self, model: &Pose, i: usize) -> Option<f64> {
        let q = model.transform_point(&self.points.get(i));
        let b = self.bearings.get(i);
        let c = b.dot(&q);
        if c <= 0.0 {
            return None;
        }
        Some(b.cross(&q).norm_squared() / q.norm_squared())
    }

    fn gather(&self, indices: &[usize]) -> (Scratch<Vector3<f64>>, Scratch<Vector3<f64>>) {
        let gather = |soa: &Soa| {
            let mut v = scratch::take(indices.len());
            v.extend(indices.iter().map(|&i| soa.get(i)));
            v
        };
        let bearings = || gather(&self.bearings);
        let points = || gather(&self.points);
        if self.parallel && indices.len() >= PARALLEL_SCAN_MIN {
            rayon::join(bearings, points)
        } else {
            (bearings(), points())
        }
    }

    /// MSAC cost (`Σ min(sin² error, sin² threshold)`, the cost of
    /// [`Estimator::score`]) of a model over the given correspondences.
    fn subset_cost(&self, model: &Pose, bearings: &[Vector3<f64>], points: &[Vector3<f64>]) -> f64 {
        bearings
            .iter()
            .zip(points)
            .map(|(b, p)| {
                let q = model.transform_point(p);
                let norm2 = q.norm_squared();
                if b.dot(&q) > 0.0 && norm2 > 0.0 {
                    (b.cross(&q).norm_squared() / norm2).min(self.threshold_sin2)
                } else {
                    self.threshold_sin2
                }
            })
            .sum()
    }

    /// Converts a pose of the centred frame back to the input frame.
    fn uncentre(&self, model: &Pose) -> Pose {
        Pose::new(
            model.rotation,
            model.translation - model.rotation * self.centroid,
        )
    }

    /// Converts a pose of the input frame to the centred frame.
    fn centre(&self, pose: &Pose) -> Pose {
        Pose::new(
            pose.rotation,
            pose.translation + pose.rotation * self.centroid,
        )
    }
}

impl Estimator for AbsolutePoseEstimator {
    type Model = Pose;

    fn sample_size(&self) -> usize {
        match self.solver {
            MinimalSolver::P3p => 3,
            MinimalSolver::Epnp { sample_size } => sample_size,
        }
    }

    fn num_data(&self) -> usize {
        self.order.len()
    }

    fn generate(&self, sample: &[usize], models: &mut Vec<Pose>) {
        match self.solver {
            MinimalSolver::P3p => {
                let b = [
                    self.bearings.get(sample[0]),
                    self.bearings.get(sample[1]),
                    self.bearings.get(sample[2]),
                ];
                let x = [
                    self.points.get(sample[0]),
                    self.points.get(sample[1]),
                    self.points.get(sample[2]),
                ];
                p3p(&b, &x, models);
            }
            MinimalSolver::Epnp { .. } => {
                let (b, x) = self.gather(sample);
                if let Ok(pose) = epnp(&b, &x) {
                    models.push(pose);
                }
            }
        }
    }

    fn score(&self, model: &Pose, bound: &ScoreBound) -> Option<Score> {
        score_lanes(self, model, bound)
    }

    fn refine(&self, model: &Pose, score: &Score, step: usize) -> Option<Pose> {
        let support = score.inliers;
        if support < 6 {
            return None;
        }
        // Data are in random order, so the first inliers are a random subset:
        // enough to improve the model, at a bounded cost on huge images.
        let idx = self.first_inliers(model, LO_MAX_DATA, support);
        let (b, x) = self.gather(&idx);
        // EPnP on the inliers (the paper's non-minimal fit), on the first
        // step of a local optimisation whose support has grown past every
        // earlier fit (a refit on nearly the same inliers changes little and
        // costs more than the LM steps), kept when its MSAC cost on them
        // beats the model's; then LM from the better one.
        let grown = step == 0 && self.epnp_support.fetch_max(support, Ordering::Relaxed) < support;
        let start = match grown.then(|| epnp(&b, &x)) {
            Some(Ok(fit)) if self.subset_cost(&fit, &b, &x) < self.subset_cost(model, &b, &x) => {
                fit
            }
            _ => *model,
        };
        let refined = refine_pose(&start, &b, &x, &self.refine);
        refined.pose.is_finite().then_some(refined.pose)
    }
}

/// `0..n` in the random order of a run's seed (Fisher-Yates): the prefix
/// test needs data in random order.
fn shuffled(n: usize, seed: u64) -> Scratch<usize> {
    let mut order = scratch::take(n);
    order.extend(0..n);
    let mut rng = Rng::new(seed ^ 0x005E_ED0F_DA7A);
    for i in (1..n).rev() {
        order.swap(i, rng.below(i + 1));
    }
    order
}

/// Inputs that passed [`validate`].
struct Checked {
    /// The bearings scaled to unit length.
    unit: Scratch<Vector3<f64>>,
    /// The points' centroid.
    centroid: Vector3<f64>,
}

/// What one [`SCAN_BLOCK`] of the inputs contributes to [`validate`]'s first pass.
struct InputBlock {
    /// The first point with a non-finite coordinate.
    bad_point: Option<usize>,
    /// The first bearing with a zero or non-finite length.
    bad_bearing: Option<usize>,
    point_sum: Vector3<f64>,
    unit_sum: Vector3<f64>,
}

/// Checks the inputs, in two passes over blocks of [`SCAN_BLOCK`] (on rayon
/// when `parallel` and there are enough of them, summed in block order, so
/// the same on any number of threads): finite points and bearings, the
/// bearings scaled to unit length, the points' centroid; then their spread
/// (not concentrated on a point or a line) and, with `threshold_deg`, the
/// bearings' (not all within the threshold of one direction: see
/// [`bearing_spread_error`]). An error names the first bad datum.
fn validate(
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
    required: usize,
    threshold_deg: Option<f64>,
    parallel: bool,
) -> Result<Checked, GeometryError> {
    crate::error::check_same_len("bearings", bearings.len(), "points", points.len())?;
    let len = points.len();
    if len < required {
        return Err(GeometryError::InsufficientCorrespondences {
            required,
            actual: len,
        });
    }
    let parallel = parallel && len >= PARALLEL_SCAN_MIN;
    let mut unit = scratch::take(len);
    unit.resize(len, Vector3::zeros());
    let first_pass = |(k, unit): (usize, &mut [Vector3<f64>])| {
        let offset = k * SCAN_BLOCK;
        let range = offset..offset + unit.len();
        let mut block = InputBlock {
            bad_point: None,
            bad_bearing: None,
            point_sum: Vector3::zeros(),
            unit_sum: Vector3::zeros(),
        };
        for (i, p) in points[range.clone()].iter().enumerate() {
            if block.bad_point.is_none() && !p.iter().all(|v| v.is_finite()) {
                block.bad_point = Some(offset + i);
            }
            block.point_sum += p;
        }
        for ((i, b), u) in bearings[range].iter().enumerate().zip(unit.iter_mut()) {
            let norm = b.norm();
            if !(norm.is_finite() && norm > 0.0) {
                block.bad_bearing.get_or_insert(offset + i);
                continue;
            }
            *u = b / norm;
            block.unit_sum += *u;
        }
        block
    };
    let blocks: Vec<InputBlock> = if parallel {
        unit.par_chunks_mut(SCAN_BLOCK)
            .enumerate()
            .map(first_pass)
            .collect()
    } else {
        unit.chunks_mut(SCAN_BLOCK)
            .enumerate()
            .map(first_pass)
            .collect()
    };
    if let Some(index) = blocks.iter().find_map(|b| b.bad_point) {
        return Err(GeometryError::NonFinite {
            what: "points",
            index,
        });
    }
    if let Some(index) = blocks.iter().find_map(|b| b.bad_bearing) {
        return Err(GeometryError::NonFinite {
            what: "bearings",
            index,
        });
    }
    let (mut point_sum, mut unit_sum) = (Vector3::zeros(), Vector3::zeros());
    for b in &blocks {
        point_sum += b.point_sum;
        unit_sum += b.unit_sum;
    }
    let centroid = point_sum / len as f64;

    // The second pass: the points' scatter about their centroid and whether
    // some bearing lies outside the threshold around the bearings' mean
    // direction (none do only when there is such a direction, see below).
    let spread = threshold_deg.and_then(|deg| {
        unit_sum
            .try_normalize(1e-12)
            .map(|mean| (mean, deg.to_radians().cos()))
    });
    let second_pass = |k: usize| {
        let range = k * SCAN_BLOCK..((k + 1) * SCAN_BLOCK).min(len);
        let mut scatter = Matrix3::zeros();
        for p in &points[range.clone()] {
            let d = p - centroid;
            scatter += d * d.transpose();
        }
        let spread_out = spread.is_none_or(|(mean, cos_threshold)| {
            unit[range].iter().any(|b| b.dot(&mean) < cos_threshold)
        });
        (scatter, spread_out)
    };
    let blocks = per_block(parallel, 0..len.div_ceil(SCAN_BLOCK), second_pass);
    let mut scatter = Matrix3::zeros();
    for (s, _) in &blocks {
        scatter += s;
    }
    check_point_spread(&(scatter / len as f64), &centroid)?;
    if !blocks.iter().any(|&(_, spread_out)| spread_out) {
        return Err(bearing_spread_error());
    }
    Ok(Checked { unit, centroid })
}

/// Degeneracy: the points' spread (`scatter`, their covariance) must not be
/// concentrated on a point or a line.
fn check_point_spread(
    scatter: &Matrix3<f64>,
    centroid: &Vector3<f64>,
) -> Result<(), GeometryError> {
    let Some(eigen) = scatter
        .iter()
        .all(|v| v.is_finite())
        .then(|| {
            SymmetricEigen::try_new(
                *scatter,
                f64::EPSILON,
                crate::rigid::MAX_DECOMPOSITION_ITERATIONS,
            )
        })
        .flatten()
    else {
        return Err(GeometryError::Degenerate {
            reason: "the points' spread cannot be decomposed: coordinates too large \
                     (shift them towards the origin)",
        });
    };
    let mut eigenvalues: Vec<f64> = eigen.eigenvalues.iter().copied().collect();
    eigenvalues.sort_by(|a, b| b.total_cmp(a));
    let scale = centroid.norm().max(1.0);
    if eigenvalues[0] <= (1e-9 * scale).powi(2) {
        return Err(GeometryError::Degenerate {
            reason: "all points coincide",
        });
    }
    if eigenvalues[1] <= 1e-12 * eigenvalues[0] {
        return Err(GeometryError::Degenerate {
            reason: "all points are collinear",
        });
    }
    Ok(())
}

/// Bearings that all lie within the inlier threshold of one direction (their
/// mean) are refused: every pose that puts the points far enough along it
/// "fits" them all, so any answer would be arbitrary (a query whose every
/// bearing is the same came out "ok" before, with a position sigma of 1e8 m).
/// Bearings whose sum vanishes point in opposite directions: spread.
fn bearing_spread_error() -> GeometryError {
    GeometryError::Degenerate {
        reason: "every bearing lies within the inlier threshold of one direction, so the \
                 points fit any pose that puts them along it: a threshold below the \
                 image's field of view is needed",
    }
}

/// Estimates `camera_from_world` from bearings and world points: RANSAC with
/// a minimal solver and local optimisation (EPnP on the inliers when their
/// number grew, then a few Levenberg-Marquardt steps), an EPnP refit on the
/// inliers of the best model, then Levenberg-Marquardt refinement on the
/// inliers with a robust loss. Without LM (`refine.enabled = false`) the EPnP
/// refit on all inliers is the result. [`AbsolutePoseOptions::paper`] runs what the paper describes.
///
/// ```
/// use gucr_core::pose::{estimate_absolute_pose, AbsolutePoseOptions};
/// use gucr_core::pose::problems::{ProblemSpec, generate};
/// let problem = generate(&ProblemSpec { n: 500, outlier_ratio: 0.5, ..ProblemSpec::default() }, 1);
/// let result = estimate_absolute_pose(&problem.bearings, &problem.points, &AbsolutePoseOptions::default()).unwrap();
/// assert!(result.pose.rotation_error_deg(&problem.pose) < 0.05);
/// ```
///
/// With [`RansacOptions::parallel`] (the default) a call from outside rayon's
/// pool runs on the global pool (one hand-over per call); from inside a pool
/// it runs on the calling thread and that pool.
pub fn estimate_absolute_pose(
    bearings: &[Vector3<f64>],
    points_in_world: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
) -> Result<AbsolutePoseResult, GeometryError> {
    // On rayon, the whole estimate runs on one of the pool's threads: every
    // parallel pass started from outside the pool hands the caller's work to
    // the pool and waits for it (dozens per estimate, each a wake-up and a
    // sleep), while from inside it a pass runs inline and idle threads steal.
    //
    // With enough data for its passes to run in parallel, the pool's other
    // threads are kept awake for the estimate (see `crate::awake`). Below
    // that, a helper spinning through the estimate would cost the rest of
    // the machine more than it saves.
    let run = || {
        if options.ransac.parallel && points_in_world.len() >= PARALLEL_SCAN_MIN {
            crate::awake::with_pool_awake(|| estimate(bearings, points_in_world, options))
        } else {
            estimate(bearings, points_in_world, options)
        }
    };
    if options.ransac.parallel && rayon::current_thread_index().is_none() {
        return rayon::scope(|_| run());
    }
    run()
}

/// Whether RANSAC's first `iterations` samples (drawn as [`ransac`] draws
/// them, from `options.ransac.seed`) give a model with at least `target`
/// inliers: the inliers of the first such model in sample order, or `None`.
///
/// It answers that question at a fraction of a search's cost where the
/// answer is no, as it is for the chance test of [`crate::localise`] on
/// shuffled correspondences: MSAC scoring without a good model to bound it
/// scores nearly every model in full (that test was 40% of a query's pose
/// time), while here a model is dropped once its inliers so far (the data
/// are in random order) fall [`PREFIX_SIGMAS`] standard deviations below
/// what a model with `target` inliers shows, checked after 64, 128, 256, ...
/// data. A model that has `target` inliers is dropped with a probability
/// of about 1e-5. No local optimisation, refit or refinement.
///
/// # Errors
/// As [`estimate_absolute_pose`]'s input checks.
pub fn first_model_reaching(
    bearings: &[Vector3<f64>],
    points_in_world: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
    iterations: usize,
    target: usize,
) -> Result<Option<usize>, GeometryError> {
    options.ransac.validate()?;
    let sample_size = match options.ransac.solver {
        MinimalSolver::P3p => 3,
        MinimalSolver::Epnp { sample_size } => sample_size,
    };
    let checked = validate(
        bearings,
        points_in_world,
        sample_size,
        None,
        options.ransac.parallel,
    )?;
    let estimator = AbsolutePoseEstimator::new(&checked, points_in_world, options);
    let n = points_in_world.len();
    let mut sample = vec![0usize; sample_size];
    let mut models = Vec::with_capacity(4);
    for iteration in 0..iterations {
        let mut rng = Rng::fork(options.ransac.seed, iteration as u64);
        rng.distinct_indices(n, &mut sample);
        models.clear();
        estimator.generate(&sample, &mut models);
        if let Some(inliers) = models.iter().find_map(|m| estimator.reaches(m, target)) {
            return Ok(Some(inliers));
        }
    }
    Ok(None)
}

#[allow(
    clippy::too_many_lines,
    reason = "the estimator's stages (checks, minimal solver, RANSAC, refinement, verdict) in order, as PoseLib's estimate_absolute_pose"
)]
fn estimate(
    bearings: &[Vector3<f64>],
    points_in_world: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
) -> Result<AbsolutePoseResult, GeometryError> {
    options.ransac.validate()?;
    let estimator_probe = match options.ransac.solver {
        MinimalSolver::P3p => 3,
        MinimalSolver::Epnp { sample_size } => sample_size,
    };
    let required = estimator_probe.max(options.ransac.min_inliers);
    let checked = validate(
        bearings,
        points_in_world,
        required,
        Some(options.ransac.threshold_deg),
        options.ransac.parallel,
    )?;
    options.refine.residual.validate(&checked.unit)?;
    let estimator = AbsolutePoseEstimator::new(&checked, points_in_world, options);
    let n = points_in_world.len();

    let Some(found) = ransac(&estimator, &options.ransac) else {
        return Err(GeometryError::NoConsensus {
            best_inliers: 0,
            total: n,
            min_inliers: options.ransac.min_inliers,
        });
    };
    let mut model = found.model;
    let mut score = found.score;
    let mut refine_iterations = 0;
    let mut hessian_and_residuals = None;

    // The refit: EPnP on the inliers of the best model (one O(N) solve).
    // Before LM it is a starting point, fitted on at most LO_MAX_DATA random
    // inliers and kept when its MSAC cost over all data is lower. Without LM it is the final estimate, as in classic RANSAC
    // (and the paper): the best sample's pose wins MSAC by selection among
    // many, but the refit on hundreds of inliers is the more accurate one.
    let mut idx = estimator.inlier_indices(&model);
    // Local optimisation already started LM from an EPnP fit on this many
    // inliers or more: a refit on the same support adds nothing before LM.
    let fitted =
        options.refine.enabled && estimator.epnp_support.load(Ordering::Relaxed) >= idx.len();
    if !fitted && idx.len() >= EPNP_MIN_POINTS {
        // A starting point for LM needs no more than LO's random subset.
        let subset = if options.refine.enabled {
            &idx[..idx.len().min(LO_MAX_DATA)]
        } else {
            &idx[..]
        };
        let (b, x) = estimator.gather(subset);
        if let Ok(fit) = epnp(&b, &x)
            && let Some(fit_score) = estimator.score(&fit, &ScoreBound::NONE)
            && (fit_score.cost < score.cost
                || !options.refine.enabled && fit_score.inliers >= options.ransac.min_inliers)
        {
            model = fit;
            score = fit_score;
            // LM runs on the refit's inliers.
            idx = estimator.inlier_indices(&model);
        }
    }

    if options.refine.enabled && idx.len() >= 6 {
        let (b, x) = estimator.gather(&idx);
        let refined = refine_pose(&model, &b, &x, &options.refine);
        refine_iterations = refined.iterations;
        if let Some(new_score) = estimator.score(&refined.pose, &ScoreBound::NONE)
            && (new_score.cost <= score.cost || new_score.inliers >= score.inliers)
        {
            model = refined.pose;
            score = new_score;
            hessian_and_residuals = Some((refined.hessian, refined.weighted_sq_sum, idx.len()));
        }
    }
    if score.inliers < options.ransac.min_inliers {
        return Err(GeometryError::NoConsensus {
            best_inliers: score.inliers,
            total: n,
            min_inliers: options.ransac.min_inliers,
        });
    }

    // Inlier mask in input order, and the mean inlier error.
    let mut inliers = vec![false; n];
    let mut error_sum = 0.0;
    let mut num_inliers = 0;
    for (idx, error) in estimator.inlier_scan(&model, 0..estimator.num_blocks(), true) {
        num_inliers += idx.len();
        for k in idx {
            inliers[estimator.order[k]] = true;
        }
        error_sum += error;
    }
    let (hessian, wsq, m) = hessian_and_residuals.unwrap_or_else(|| {
        let idx = estimator.inlier_indices(&model);
        let (b, x) = estimator.gather(&idx);
        let r = refine_pose(
            &model,
            &b,
            &x,
            &RefineOptions {
                max_iterations: 0,
                ..options.refine.clone()
            },
        );
        (r.hessian, r.weighted_sq_sum, idx.len())
    });
    let pose = estimator.uncentre(&model);
    let (position_sigma_m, rotation_sigma_deg) = sigmas(&estimator.centre(&pose), &hessian, wsq, m);
    Ok(AbsolutePoseResult {
        pose,
        inliers,
        num_inliers,
        iterations: found.iterations,
        refine_iterations,
        quality: Quality {
            inlier_ratio: num_inliers as f64 / n as f64,
            mean_inlier_error_deg: if num_inliers > 0 {
                (error_sum / num_inliers as f64).to_degrees()
            } else {
                f64::NAN
            },
            position_sigma_m,
            rotation_sigma_deg,
        },
    })
}

/// Standard deviations of the camera centre and rotation from the Gauss-Newton
/// Hessian (in the centred frame, whose centre differs by a shift only).
fn sigmas(
    model: &Pose,
    hessian: &nalgebra::Matrix6<f64>,
    weighted_sq_sum: f64,
    m: usize,
) -> (f64, f64) {
    let dof = (2 * m).saturating_sub(6);
    if dof == 0 {
        return (f64::INFINITY, f64::INFINITY);
    }
    let sigma2 = weighted_sq_sum / dof as f64;
    let Some(inv) = hessian.try_inverse() else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let cov = inv * sigma2;
    // c = -Rᵀ t; under R ← exp(ω) R, t ← t + δt to first order
    // dc = -Rᵀ [t]× ω - Rᵀ δt.
    let rt = model.rotation.matrix().transpose();
    let t = model.translation;
    let mut jc = Matrix3x6::zeros();
    jc.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-rt * t.cross_matrix()));
    jc.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt));
    let cov_c = jc * cov * jc.transpose();
    let position = cov_c.trace().max(0.0).sqrt();
    let rotation = cov
        .fixed_view::<3, 3>(0, 0)
        .trace()
        .max(0.0)
        .sqrt()
        .to_degrees();
    if position.is_finite() && rotation.is_finite() {
        (position, rotation)
    } else {
        (f64::INFINITY, f64::INFINITY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::problems::{ProblemSpec, generate};

    /// The input checks over several blocks, on rayon or not: the first bad
    /// datum of all blocks is named (points before bearings), the centroid
    /// is the mean, and the bearings' spread is judged over all of them.
    #[test]
    fn input_checks_name_the_first_bad_datum_of_any_block() {
        let n = 2 * SCAN_BLOCK + 905; // three blocks, the last one short
        let p = generate(
            &ProblemSpec {
                n,
                outlier_ratio: 0.3,
                ..ProblemSpec::default()
            },
            5,
        );
        let scaled: Vec<_> = p
            .bearings
            .iter()
            .enumerate()
            .map(|(i, b)| b * (1.0 + (i % 7) as f64))
            .collect();
        let check = |b: &[Vector3<f64>], x: &[Vector3<f64>], parallel: bool| {
            validate(b, x, 6, Some(0.22), parallel)
        };
        let mut results = Vec::new();
        for parallel in [true, false] {
            let ok = check(&scaled, &p.points, parallel).unwrap();
            let mean = p.points.iter().sum::<Vector3<f64>>() / n as f64;
            assert!((ok.centroid - mean).norm() <= 1e-12 * mean.norm().max(1.0));
            for (u, b) in ok.unit.iter().zip(&p.bearings) {
                assert!((u - b).norm() < 1e-15);
            }
            results.push(ok);

            let (mut x, mut b) = (p.points.clone(), scaled.clone());
            x[n - 3].z = f64::INFINITY;
            x[SCAN_BLOCK + 1].x = f64::NAN;
            b[7] = Vector3::zeros();
            assert_eq!(
                check(&b, &x, parallel).err(),
                Some(GeometryError::NonFinite {
                    what: "points",
                    index: SCAN_BLOCK + 1
                })
            );
            b[SCAN_BLOCK] = Vector3::new(f64::NAN, 0.0, 1.0);
            assert_eq!(
                check(&b, &p.points, parallel).err(),
                Some(GeometryError::NonFinite {
                    what: "bearings",
                    index: 7
                })
            );
            b[7] = scaled[7];
            assert_eq!(
                check(&b, &p.points, parallel).err(),
                Some(GeometryError::NonFinite {
                    what: "bearings",
                    index: SCAN_BLOCK
                })
            );

            // All bearings within the threshold of one direction but the
            // very last: spread. Without it: refused. Without a threshold
            // (the chance verdict's checks): not judged.
            let mut same = vec![Vector3::new(0.0, 0.0, 2.0); n];
            same[n - 1] = Vector3::new(1.0, 0.0, 0.0);
            assert!(check(&same, &p.points, parallel).is_ok());
            same[n - 1] = Vector3::new(0.0, 1e-4, 1.0);
            assert!(matches!(
                check(&same, &p.points, parallel),
                Err(GeometryError::Degenerate { reason }) if reason.contains("one direction")
            ));
            assert!(validate(&same, &p.points, 6, None, parallel).is_ok());

            let line: Vec<_> = (0..n).map(|i| Vector3::new(i as f64, 1.0, 2.0)).collect();
            assert!(matches!(
                check(&scaled, &line, parallel),
                Err(GeometryError::Degenerate { reason }) if reason.contains("collinear")
            ));
        }
        // The same sums on rayon or not.
        assert_eq!(results[0].centroid, results[1].centroid);
        assert_eq!(results[0].unit[..], results[1].unit[..]);
    }

    #[test]
    fn the_first_model_reaching_a_target_is_found_and_an_unreachable_one_is_not() {
        let options = AbsolutePoseOptions::default();
        for seed in 0..4 {
            let p = generate(
                &ProblemSpec {
                    n: 1500,
                    outlier_ratio: 0.5,
                    noise_deg: 0.05,
                    ..ProblemSpec::default()
                },
                seed,
            );
            // Half are inliers: 40% is reached (by the first all-inlier
            // sample), 60% never is, and the search says so.
            let found = first_model_reaching(&p.bearings, &p.points, &options, 300, 600)
                .unwrap()
                .expect("a model with 600 of the 750 inliers");
            assert!((600..=800).contains(&found), "{found}");
            assert_eq!(
                first_model_reaching(&p.bearings, &p.points, &options, 300, 900).unwrap(),
                None
            );
            // Shuffled pairs (chance): no model gets near 10%, while a target
            // of one inlier is met at once.
            let mut shuffled = p.points.clone();
            shuffled.reverse();
            assert_eq!(
                first_model_reaching(&p.bearings, &shuffled, &options, 300, 150).unwrap(),
                None
            );
            assert!(
                first_model_reaching(&p.bearings, &shuffled, &options, 300, 1)
                    .unwrap()
                    .is_some()
            );
        }
    }

    /// The scoring loop's lanes give the sequential sum of the per-datum
    /// costs up to rounding, and its inlier count exactly.
    #[test]
    fn scoring_matches_the_definition() {
        // Up to 2003 data the loop runs once; from 4096 (PARALLEL_SCAN_MIN)
        // a full score is summed per SCAN_BLOCK, on rayon or not.
        for n in [0usize, 5, 16, 63, 64, 65, 1000, 2003, 4096, 4111, 20_000] {
            let problem = generate(
                &ProblemSpec {
                    n,
                    outlier_ratio: 0.4,
                    ..ProblemSpec::default()
                },
                n as u64,
            );
            let options = AbsolutePoseOptions::default();
            // Unit bearings already; the centroid as `validate` would have it.
            let checked = Checked {
                unit: {
                    let mut unit = scratch::take(n);
                    unit.extend_from_slice(&problem.bearings);
                    unit
                },
                centroid: problem.points.iter().sum::<Vector3<f64>>() / n as f64,
            };
            let e = AbsolutePoseEstimator::new(&checked, &problem.points, &options);
            let mut serial_options = options.clone();
            serial_options.ransac.parallel = false;
            let serial = AbsolutePoseEstimator::new(&checked, &problem.points, &serial_options);
            let mut rng = Rng::new(3);
            for k in 0..20 {
                // The truth (shifted into the centred frame), then perturbed poses.
                let mut model = problem.pose.compose(&Pose::from_centre(
                    nalgebra::Rotation3::identity(),
                    -e.centroid,
                ));
                if k > 0 {
                    let d = Vector3::new(rng.unit_f64(), rng.unit_f64(), rng.unit_f64())
                        - Vector3::repeat(0.5);
                    model = Pose::from_axis_angle(d * 1e-3 * f64::from(k), d * 0.01 * f64::from(k))
                        .compose(&model);
                }
                let portable = score_lanes(&e, &model, &ScoreBound::NONE).expect("no bound");
                // The dispatched loops (AVX2 where the CPU has it) against
                // the portable build, bit for bit.
                let (rot, t) = model_arrays(&model);
                for range in [0..n, n / 3..n] {
                    let none = &ScoreBound::NONE;
                    assert_eq!(
                        score_range(&e, &rot, &t, range.clone(), none),
                        score_range_body(&e, &rot, &t, range.clone(), none),
                        "n = {n}, pose {k}"
                    );
                    let (a, b) = (
                        scan_range(&e, &rot, &t, range.clone(), true),
                        scan_range_body(&e, &rot, &t, range, true),
                    );
                    assert_eq!(
                        (a.0, a.1.to_bits()),
                        (b.0, b.1.to_bits()),
                        "n = {n}, pose {k}"
                    );
                }
                let (mut cost, mut inliers) = (0.0, 0);
                for i in 0..n {
                    match e.sin2_error(&model, i) {
                        Some(s) if s < e.threshold_sin2 => {
                            cost += s;
                            inliers += 1;
                        }
                        _ => cost += e.threshold_sin2,
                    }
                }
                assert_eq!(portable.inliers, inliers, "n = {n}, pose {k}");
                // Bit for bit the same without rayon, and the inlier scan agrees.
                assert_eq!(
                    score_lanes(&serial, &model, &ScoreBound::NONE),
                    Some(portable),
                    "n = {n}, pose {k}"
                );
                let idx = e.inlier_indices(&model);
                assert_eq!(idx.len(), inliers, "n = {n}, pose {k}");
                assert!(idx.windows(2).all(|w| w[0] < w[1]), "stored order");
                assert_eq!(idx, serial.inlier_indices(&model));
                // Local optimisation's first inliers: the full list cut, for
                // any limit, and whatever support it is told (a wrong
                // support only changes how much is scanned first).
                for limit in [0, 1, 6, 100, LO_MAX_DATA, n + 1] {
                    let cut = &idx[..limit.min(idx.len())];
                    for support in [inliers, 0, 1, inliers / 3, 3 * inliers + 7, n] {
                        for est in [&e, &serial] {
                            assert_eq!(
                                &est.first_inliers(&model, limit, support)[..],
                                cut,
                                "n = {n}, pose {k}, limit {limit}, support {support}"
                            );
                        }
                    }
                }
                assert!(
                    (portable.cost - cost).abs() <= 1e-12 * (1.0 + cost),
                    "n = {n}, pose {k}"
                );
            }
        }
    }
}
