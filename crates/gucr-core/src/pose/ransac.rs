//! RANSAC, written once, generic over an [`Estimator`].
//!
//! The loop is MSAC (truncated quadratic cost) with three accelerations that
//! do not change the answer in distribution:
//!
//! * **Exact bail-out**: a model's cost is a sum of non-negative terms, so
//!   scoring stops as soon as the partial sum exceeds the best cost so far.
//! * **Preemptive prefix test**: the estimator's data are in random order, so
//!   the inliers among the first [`PREFIX_LEN`] data of a model at least as
//!   good as the best follow a binomial law with the best inlier ratio. A
//!   model far below that (4.5 standard deviations, a false rejection
//!   probability of about 3e-6) is dropped after those few data.
//! * **Parallel, deterministic blocks**: iteration `i` always draws its
//!   sample from a generator seeded by `(seed, i)`. Iterations run in waves
//!   of 16, 32, 64 and then [`WAVE_LEN`] iterations (the first wave, one block
//!   of [`FIRST_WAVE_LEN`], finds a good model cheaply so that the later
//!   waves' prefix tests can prune), split into blocks of [`BLOCK_LEN`] that
//!   run in parallel, each bounded by the best model of the earlier waves.
//!   After each wave the best model is merged (ties go to the earlier
//!   iteration), improved by local optimisation, and the adaptive iteration
//!   count is updated. The result for a seed is therefore the same on any
//!   number of threads.
//! * **Local optimisation beside the next wave**: at a fixed iteration count
//!   (not adaptive) the next wave's extent does not depend on what local
//!   optimisation finds, so the two run together (`rayon::join`), the wave
//!   bounded by the best model before its optimisation; the optimised model
//!   then takes part in that wave's merge as an earlier iteration. Local
//!   optimisation is a chain of short passes with serial steps between them
//!   (EPnP and LM on 1,024 inliers), and run alone it left one of two
//!   threads idle for a tenth of a millisecond at a time. Adaptive runs keep
//!   it between the waves: there its result sets how many iterations remain.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::rng::Rng;

/// Data scored before the preemptive test decides.
pub const PREFIX_LEN: usize = 64;
/// Iterations of the first wave, run as one block: with no bound yet, each
/// model tightens the next one's within the block.
pub const FIRST_WAVE_LEN: usize = 16;
/// Iterations per parallel block of the later waves, each block its own
/// rayon job. A wave ends when its slowest thread does, and blocks cost
/// unequal times (a model that passes the prefix test scores all the data):
/// with blocks of 16, which rayon's default split ran two at a time, one of
/// two threads often waited for most of a block at a wave's end. Blocks of
/// 4 rather than 8 took 0-3% off 20,000-point estimates on two threads and
/// 1% on one (alternating per estimate in one process).
pub const BLOCK_LEN: usize = 4;
/// Iterations per wave (between merges, local optimisation and adaptive updates).
pub const WAVE_LEN: usize = 128;
/// Standard deviations below the expected prefix inlier count at which a model is dropped.
pub(crate) const PREFIX_SIGMAS: f64 = 4.5;

/// The cost and support of a model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Number of inliers.
    pub inliers: usize,
    /// MSAC cost: sum over data of `min(error², threshold²)`.
    pub cost: f64,
}

/// Limits under which scoring may stop early.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreBound {
    /// Stop (return `None`) once the partial cost exceeds this.
    pub max_cost: f64,
    /// Stop if fewer than this many of the first [`PREFIX_LEN`] data are inliers.
    pub prefix_min_inliers: usize,
}

impl ScoreBound {
    /// No early stopping.
    pub const NONE: Self = Self {
        max_cost: f64::INFINITY,
        prefix_min_inliers: 0,
    };
}

/// A problem RANSAC can solve: PoseLib's estimator interface.
pub trait Estimator: Sync {
    /// The model type (a pose, say).
    type Model: Clone + Send + Sync;

    /// Size of a minimal sample.
    fn sample_size(&self) -> usize;

    /// Number of data.
    fn num_data(&self) -> usize;

    /// Fits the data at `sample`; appends every model to `models`.
    fn generate(&self, sample: &[usize], models: &mut Vec<Self::Model>);

    /// Scores a model over all data; `None` when `bound` stops it early.
    /// Data must be in random order for the prefix test to be sound.
    fn score(&self, model: &Self::Model, bound: &ScoreBound) -> Option<Score>;

    /// Local optimisation: a better model from this model's inliers, or `None`.
    /// `score` is the model's full score (its inlier count exact). `step`
    /// counts the refinements of one new best model: 0 for the first, then
    /// 1, 2, ... while each improves on the last (an estimator may run its
    /// costlier non-minimal fit on the first step only).
    fn refine(&self, model: &Self::Model, score: &Score, step: usize) -> Option<Self::Model>;
}

/// RANSAC settings. Defaults are the paper's (1000 iterations, 0.22°) with
/// adaptive stopping on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RansacOptions {
    /// Upper bound on iterations (default 1000, the paper's count).
    pub max_iterations: usize,
    /// Lower bound on iterations in adaptive mode (default 0).
    pub min_iterations: usize,
    /// A correspondence is an inlier when its angular error is below this (default 0.22°).
    pub threshold_deg: f64,
    /// The minimal solver (default P3P).
    pub solver: MinimalSolver,
    /// Stop once `confidence` is reached (default on; off reproduces the paper).
    pub adaptive: bool,
    /// Probability of having drawn an all-inlier sample, for adaptive stopping (default 0.9999).
    pub confidence: f64,
    /// Local optimisation of each new best model on its inliers (default on).
    pub local_optimisation: bool,
    /// Seed of the sampling; equal seeds give equal results (default 0).
    pub seed: u64,
    /// Run blocks of iterations in parallel with rayon (default on). Results do not depend on it.
    pub parallel: bool,
    /// A pose with fewer inliers is rejected as no consensus (default 6).
    pub min_inliers: usize,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            max_iterations: 1000,
            min_iterations: 0,
            threshold_deg: 0.22,
            solver: MinimalSolver::P3p,
            adaptive: true,
            confidence: 0.9999,
            local_optimisation: true,
            seed: 0,
            parallel: true,
            min_inliers: 6,
        }
    }
}

impl RansacOptions {
    /// The paper's RANSAC: EPnP on 6-point samples, exactly 1000 iterations,
    /// inliers under 0.22°, no adaptive stopping and no local optimisation.
    /// See [`AbsolutePoseOptions::paper`](super::AbsolutePoseOptions::paper)
    /// for the whole pipeline (no LM refinement either); gucr's defaults add
    /// P3P sampling, adaptive stopping, local optimisation and LM.
    pub fn paper() -> Self {
        Self {
            max_iterations: 1000,
            threshold_deg: 0.22,
            solver: MinimalSolver::Epnp { sample_size: 6 },
            adaptive: false,
            local_optimisation: false,
            ..Self::default()
        }
    }

    /// Checks ranges.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let bad = |name, reason: String| Err(GeometryError::InvalidOption { name, reason });
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1".into());
        }
        if let Err(e) = crate::limits::RANSAC_ITERATIONS.check(
            u64::try_from(self.max_iterations).unwrap_or(u64::MAX),
            "max_iterations",
        ) {
            return bad("max_iterations", e.to_string());
        }
        if self.min_iterations > self.max_iterations {
            return bad(
                "min_iterations",
                format!(
                    "must not exceed max_iterations: min_iterations {} > max_iterations {}; \
                     lower min_iterations or raise max_iterations",
                    self.min_iterations, self.max_iterations
                ),
            );
        }
        if !(self.threshold_deg.is_finite()
            && self.threshold_deg > 0.0
            && self.threshold_deg < 90.0)
        {
            return bad(
                "threshold_deg",
                format!("must be in (0, 90) degrees, got {}", self.threshold_deg),
            );
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return bad(
                "confidence",
                format!("must be in (0, 1), got {}", self.confidence),
            );
        }
        if let MinimalSolver::Epnp { sample_size } = self.solver
            && !(4..=6).contains(&sample_size)
        {
            return bad(
                "solver",
                format!("EPnP sample size must be 4, 5 or 6, got {sample_size}"),
            );
        }
        Ok(())
    }
}

/// The solver run on each RANSAC sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MinimalSolver {
    /// Lambda Twist P3P on 3 points (up to 4 models per sample).
    P3p,
    /// EPnP on 4 to 6 points (one model per sample), as in the paper.
    Epnp {
        /// Points per sample, 4..=6.
        sample_size: usize,
    },
}

/// The outcome of a RANSAC run.
#[derive(Debug, Clone)]
pub struct RansacOutput<M> {
    /// The best model.
    pub model: M,
    /// Its score.
    pub score: Score,
    /// Iterations run.
    pub iterations: usize,
}

/// Runs RANSAC. `None` when no sample produced a model.
pub fn ransac<E: Estimator>(
    estimator: &E,
    options: &RansacOptions,
) -> Option<RansacOutput<E::Model>> {
    let n = estimator.num_data();
    let s = estimator.sample_size();
    if n < s || s == 0 {
        return None;
    }
    let mut best: Option<(Score, usize, E::Model)> = None;
    let mut done = 0usize;
    let mut required = options.max_iterations;
    // At a fixed iteration count the next wave does not depend on local
    // optimisation's result: the two run together (see the module docs).
    let overlap = options.local_optimisation && !options.adaptive;
    // A new best whose local optimisation is still to run (with `overlap`).
    let mut pending = false;

    let mut wave = 0u32;
    while done < required {
        // Waves grow 16, 32, 64, 128, 128, ...: the first, single block finds a
        // good model cheaply, after which the prefix test prunes bad ones.
        let wave_len = (FIRST_WAVE_LEN << wave.min(8)).min(WAVE_LEN);
        let block_len = if wave == 0 { FIRST_WAVE_LEN } else { BLOCK_LEN };
        wave += 1;
        let wave_end = (done + wave_len).min(required);
        let bound_cost = best.as_ref().map_or(f64::INFINITY, |(sc, _, _)| sc.cost);
        let best_ratio = best
            .as_ref()
            .map_or(0.0, |(sc, _, _)| sc.inliers as f64 / n as f64);
        let blocks: Vec<(usize, usize)> = (done..wave_end)
            .step_by(block_len)
            .map(|start| (start, (start + block_len).min(wave_end)))
            .collect();
        let run = |&(start, end): &(usize, usize)| {
            run_block(estimator, options, start, end, bound_cost, best_ratio)
        };
        let run_wave = || -> Vec<Option<(Score, usize, E::Model)>> {
            if options.parallel {
                blocks.par_iter().with_max_len(1).map(run).collect()
            } else {
                blocks.iter().map(run).collect()
            }
        };
        let results = match best.take() {
            Some((score, iteration, model)) if pending => {
                pending = false;
                let optimise = || local_optimisation(estimator, score, iteration, model);
                let (optimised, results) = if options.parallel {
                    rayon::join(optimise, run_wave)
                } else {
                    (optimise(), run_wave())
                };
                best = Some(optimised);
                results
            }
            taken => {
                best = taken;
                run_wave()
            }
        };
        let mut improved = false;
        for candidate in results.into_iter().flatten() {
            if is_better(&candidate, best.as_ref()) {
                best = Some(candidate);
                improved = true;
            }
        }
        done = wave_end;

        if improved && overlap {
            pending = true;
        } else if improved
            && options.local_optimisation
            && let Some((score, iteration, model)) = best.take()
        {
            best = Some(local_optimisation(estimator, score, iteration, model));
        }
        if options.adaptive
            && let Some((score, _, _)) = &best
        {
            let needed = adaptive_iterations(score.inliers, n, s, options.confidence);
            // max(min).min(max) rather than clamp: never panics, and the
            // upper bound wins should the options not have been validated.
            required = needed
                .max(options.min_iterations.max(1))
                .min(options.max_iterations.max(1));
        }
    }
    // The last wave's new best, if any, is optimised on its own.
    if pending && let Some((score, iteration, model)) = best.take() {
        best = Some(local_optimisation(estimator, score, iteration, model));
    }
    best.map(|(score, _, model)| RansacOutput {
        model,
        score,
        iterations: done,
    })
}

fn is_better<M>(candidate: &(Score, usize, M), best: Option<&(Score, usize, M)>) -> bool {
    match best {
        None => true,
        Some((score, iteration, _)) => {
            candidate.0.cost < score.cost
                || (candidate.0.cost == score.cost && candidate.1 < *iteration)
        }
    }
}

/// Iterations `i` in `start..end`, bounded by the earlier waves' best.
fn run_block<E: Estimator>(
    estimator: &E,
    options: &RansacOptions,
    start: usize,
    end: usize,
    bound_cost: f64,
    best_ratio: f64,
) -> Option<(Score, usize, E::Model)> {
    let n = estimator.num_data();
    let mut sample = vec![0usize; estimator.sample_size()];
    let mut models = Vec::with_capacity(4);
    let mut local_best: Option<(Score, usize, E::Model)> = None;
    let mut local_cost = bound_cost;
    let mut ratio = best_ratio;
    for iteration in start..end {
        let mut rng = Rng::fork(options.seed, iteration as u64);
        rng.distinct_indices(n, &mut sample);
        models.clear();
        estimator.generate(&sample, &mut models);
        for model in models.drain(..) {
            let bound = ScoreBound {
                max_cost: local_cost,
                prefix_min_inliers: prefix_min_inliers(ratio, n),
            };
            let Some(score) = estimator.score(&model, &bound) else {
                continue;
            };
            if score.cost < local_cost || local_best.is_none() && score.cost <= local_cost {
                local_cost = score.cost;
                ratio = ratio.max(score.inliers as f64 / n as f64);
                local_best = Some((score, iteration, model));
            }
        }
    }
    local_best
}

/// Refines the best model until it stops improving.
fn local_optimisation<E: Estimator>(
    estimator: &E,
    mut score: Score,
    iteration: usize,
    mut model: E::Model,
) -> (Score, usize, E::Model) {
    for step in 0..3 {
        let Some(candidate) = estimator.refine(&model, &score, step) else {
            break;
        };
        let Some(new_score) = estimator.score(&candidate, &ScoreBound::NONE) else {
            break;
        };
        if new_score.cost < score.cost {
            let gain = score.cost - new_score.cost;
            score = new_score;
            model = candidate;
            if gain < 1e-3 * score.cost {
                break;
            }
        } else {
            break;
        }
    }
    (score, iteration, model)
}

/// The least prefix inlier count a model at least as good as `ratio` shows.
pub fn prefix_min_inliers(ratio: f64, n: usize) -> usize {
    if n < 2 * PREFIX_LEN || ratio <= 0.0 {
        return 0;
    }
    let k = PREFIX_LEN as f64;
    let mean = k * ratio;
    let sd = (k * ratio * (1.0 - ratio)).sqrt();
    (mean - PREFIX_SIGMAS * sd).floor().max(0.0) as usize
}

/// Iterations needed to draw an all-inlier sample with probability `confidence`.
pub fn adaptive_iterations(inliers: usize, n: usize, sample_size: usize, confidence: f64) -> usize {
    if n == 0 || inliers == 0 {
        return usize::MAX;
    }
    let ratio = inliers as f64 / n as f64;
    let p_good = ratio.powi(sample_size as i32);
    if p_good >= 1.0 - f64::EPSILON {
        return 1;
    }
    let k = (1.0 - confidence).ln() / (1.0 - p_good).ln();
    if k.is_finite() {
        k.ceil() as usize
    } else {
        usize::MAX
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Line fitting y = a x + b with outliers: a second estimator proves the loop is generic.
    struct LineEstimator {
        x: Vec<f64>,
        y: Vec<f64>,
        threshold: f64,
        /// Local optimisations run (least squares on the inliers).
        refits: std::sync::atomic::AtomicUsize,
    }

    impl LineEstimator {
        fn inliers(&self, &(a, b): &(f64, f64)) -> Vec<usize> {
            let t2 = self.threshold * self.threshold;
            (0..self.x.len())
                .filter(|&k| (self.y[k] - a * self.x[k] - b).powi(2) < t2)
                .collect()
        }
    }

    impl Estimator for LineEstimator {
        type Model = (f64, f64);
        fn sample_size(&self) -> usize {
            2
        }
        fn num_data(&self) -> usize {
            self.x.len()
        }
        fn generate(&self, sample: &[usize], models: &mut Vec<(f64, f64)>) {
            let (i, j) = (sample[0], sample[1]);
            let dx = self.x[j] - self.x[i];
            if dx.abs() > 1e-12 {
                let a = (self.y[j] - self.y[i]) / dx;
                models.push((a, self.y[i] - a * self.x[i]));
            }
        }
        fn score(&self, &(a, b): &(f64, f64), bound: &ScoreBound) -> Option<Score> {
            let t2 = self.threshold * self.threshold;
            let mut score = Score {
                inliers: 0,
                cost: 0.0,
            };
            for (k, (x, y)) in self.x.iter().zip(&self.y).enumerate() {
                let r2 = (y - a * x - b).powi(2);
                if r2 < t2 {
                    score.inliers += 1;
                    score.cost += r2;
                } else {
                    score.cost += t2;
                }
                if score.cost > bound.max_cost
                    || (k + 1 == PREFIX_LEN && score.inliers < bound.prefix_min_inliers)
                {
                    return None;
                }
            }
            Some(score)
        }
        fn refine(&self, model: &(f64, f64), score: &Score, _: usize) -> Option<(f64, f64)> {
            let inliers = self.inliers(model);
            // The contract: the score handed over is the model's full score.
            assert_eq!(inliers.len(), score.inliers, "refine got a partial score");
            self.refits
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let m = inliers.len() as f64;
            let (sx, sy) = inliers
                .iter()
                .fold((0.0, 0.0), |(sx, sy), &k| (sx + self.x[k], sy + self.y[k]));
            let (mx, my) = (sx / m, sy / m);
            let (sxx, sxy) = inliers.iter().fold((0.0, 0.0), |(sxx, sxy), &k| {
                let dx = self.x[k] - mx;
                (sxx + dx * dx, sxy + dx * (self.y[k] - my))
            });
            (inliers.len() >= 2 && sxx > 0.0).then(|| {
                let a = sxy / sxx;
                (a, my - a * mx)
            })
        }
    }

    fn line_problem() -> LineEstimator {
        let mut rng = Rng::new(11);
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for i in 0..400 {
            let xi = rng.unit_f64() * 10.0;
            x.push(xi);
            if i % 2 == 0 {
                y.push(2.0 * xi - 1.0 + (rng.unit_f64() - 0.5) * 0.01);
            } else {
                y.push(rng.unit_f64() * 40.0 - 20.0);
            }
        }
        LineEstimator {
            x,
            y,
            threshold: 0.05,
            refits: std::sync::atomic::AtomicUsize::new(0),
        }
    }

    #[test]
    fn fits_a_line_with_half_outliers() {
        let est = line_problem();
        let out = ransac(&est, &RansacOptions::default()).unwrap();
        assert!((out.model.0 - 2.0).abs() < 0.01, "{:?}", out.model);
        assert!((out.model.1 + 1.0).abs() < 0.05, "{:?}", out.model);
        assert!(out.score.inliers >= 195, "{:?}", out.score);
        assert!(
            out.iterations < 1000,
            "adaptive should stop early: {}",
            out.iterations
        );
    }

    #[test]
    fn fixed_mode_runs_exactly_max_iterations() {
        let est = line_problem();
        let opts = RansacOptions {
            max_iterations: 300,
            ..RansacOptions::paper()
        };
        assert_eq!(ransac(&est, &opts).unwrap().iterations, 300);
    }

    #[test]
    fn local_optimisation_beside_the_next_wave_is_deterministic() {
        // At a fixed count local optimisation runs beside the next wave; in
        // adaptive runs between the waves. Either way the result for a seed
        // is the same serial, on rayon and on any number of threads, and
        // local optimisation improves on the samples alone.
        let est = line_problem();
        for adaptive in [false, true] {
            let options = RansacOptions {
                adaptive,
                ..RansacOptions::default()
            };
            assert!(options.local_optimisation);
            let reference = ransac(&est, &options).unwrap();
            let serial = ransac(
                &est,
                &RansacOptions {
                    parallel: false,
                    ..options.clone()
                },
            )
            .unwrap();
            let same = |out: &RansacOutput<(f64, f64)>, what: &str| {
                assert_eq!(
                    (out.model, out.score, out.iterations),
                    (reference.model, reference.score, reference.iterations),
                    "adaptive {adaptive}: {what}"
                );
            };
            same(&serial, "serial");
            for threads in [1, 2, 4] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                same(&pool.install(|| ransac(&est, &options).unwrap()), "pool");
            }
            let plain = ransac(
                &est,
                &RansacOptions {
                    local_optimisation: false,
                    ..options.clone()
                },
            )
            .unwrap();
            assert!(
                reference.score.cost < plain.score.cost,
                "adaptive {adaptive}: {:?} against {:?} without local optimisation",
                reference.score,
                plain.score
            );
            if !adaptive {
                assert_eq!(reference.iterations, options.max_iterations);
            }
        }
        assert!(est.refits.load(std::sync::atomic::Ordering::Relaxed) > 0);
    }

    #[test]
    fn same_result_parallel_or_not() {
        let est = line_problem();
        let par = ransac(&est, &RansacOptions::paper()).unwrap();
        let seq = ransac(
            &est,
            &RansacOptions {
                parallel: false,
                ..RansacOptions::paper()
            },
        )
        .unwrap();
        assert_eq!(par.model, seq.model);
        assert_eq!(par.score, seq.score);
    }

    #[test]
    fn adaptive_iteration_counts() {
        // 50% inliers, 3-point samples, 99.99%: log(1e-4)/log(0.875) = 68.97.
        assert_eq!(adaptive_iterations(500, 1000, 3, 0.9999), 69);
        assert_eq!(adaptive_iterations(1000, 1000, 3, 0.9999), 1);
        assert_eq!(adaptive_iterations(0, 1000, 3, 0.9999), usize::MAX);
    }

    #[test]
    fn prefix_threshold_is_conservative() {
        assert_eq!(prefix_min_inliers(0.5, 100), 0, "too few data for the test");
        // 64 * 0.5 - 4.5 * 4 = 14.
        assert_eq!(prefix_min_inliers(0.5, 2000), 14);
        assert_eq!(prefix_min_inliers(0.0, 2000), 0);
    }

    #[test]
    fn options_validate() {
        assert!(RansacOptions::default().validate().is_ok());
        let bad = RansacOptions {
            threshold_deg: f64::NAN,
            ..RansacOptions::default()
        };
        assert!(bad.validate().is_err());
        let bad = RansacOptions {
            solver: MinimalSolver::Epnp { sample_size: 3 },
            ..RansacOptions::default()
        };
        assert!(bad.validate().is_err());
        let bad = RansacOptions {
            confidence: 1.0,
            ..RansacOptions::default()
        };
        assert!(bad.validate().is_err());
        let bad = RansacOptions {
            max_iterations: 100,
            min_iterations: 2000,
            ..RansacOptions::default()
        };
        let Err(GeometryError::InvalidOption { name, reason }) = bad.validate() else {
            panic!("min_iterations > max_iterations must be rejected");
        };
        assert_eq!(name, "min_iterations");
        assert!(
            reason.contains("2000") && reason.contains("100"),
            "{reason}"
        );
    }

    #[test]
    fn unvalidated_min_above_max_does_not_panic() {
        let est = line_problem();
        let opts = RansacOptions {
            max_iterations: 50,
            min_iterations: 500,
            ..RansacOptions::default()
        };
        let out = ransac(&est, &opts).unwrap();
        assert!(out.iterations <= 64, "{}", out.iterations);
    }
}
