//! The paper's plots as data (its Figure 4): x/y series of one method, for
//! `gucr plot` (PNG) and any other front end (the viewer).
//!
//! * [`pixel_curve`]: the percentage of pixels whose predicted scene
//!   coordinate is within `d` of the truth, for `d` from 5 cm to 5 m in
//!   5 cm steps (Figure 4a). Its values at 0.5, 1 and 3 m are the
//!   `pct_within_*` of `metrics.json`, to the bit.
//! * [`PoseErrors`] and [`sorted_errors`]: the position and rotation error
//!   of each query, sorted (Figures 4c, 4d); a query that failed counts as
//!   an infinite error, at the end, off the top of any plot.
//! * [`TrainingLog`] and [`training_curve`]: a column of the trainer's
//!   `log.csv` against minutes, steps or epochs (Figure 4b).

use std::path::{Path, PathBuf};

use thiserror::Error;

use super::{POSES_JSONL, Results, pooled_scene_counts};
use crate::Pose;
use crate::metrics::{DistanceHistogram, SceneCoordCounts};

/// Why a curve cannot be drawn. Each names the file and what to do.
#[derive(Debug, Error)]
pub enum CurveError {
    /// No query of the folder was scored against ground-truth depth.
    #[error(
        "{} holds no scene-coordinate counts (its queries had no ground-truth depth): localise a \
         dataset folder with depth, or pass --gt DATASET to `gucr localise`",
        .path.display()
    )]
    NoPixelCounts {
        /// The folder's `poses.jsonl`.
        path: PathBuf,
    },
    /// The folder was written before records kept their distance histogram.
    #[error(
        "{} has no per-pixel distance histogram (dist_hist_5cm) in {lacking} of its {scored} scored \
         queries (first: {first:?}): it was written by an older gucr; run `gucr localise` again with \
         --out {} to get it",
        .path.display(),
        .dir.display()
    )]
    NoHistogram {
        /// The folder's `poses.jsonl`.
        path: PathBuf,
        /// The folder.
        dir: PathBuf,
        /// The first query without one.
        first: String,
        /// Queries without one.
        lacking: usize,
        /// Queries with scene-coordinate counts.
        scored: usize,
    },
    /// A localised query has no pose error: the batch had no ground truth.
    #[error(
        "{} holds no pose error for query {name:?} (the batch had no ground truth): pass --gt DATASET",
        .path.display()
    )]
    NoPoseErrors {
        /// The folder's `poses.jsonl`.
        path: PathBuf,
        /// The query.
        name: String,
    },
    /// The ground truth lacks a query of the folder.
    #[error("the ground truth has no frame {name:?} of {}", .dir.display())]
    NotInTruth {
        /// The results folder.
        dir: PathBuf,
        /// The query.
        name: String,
    },
    /// A training log could not be read.
    #[error("cannot read the training log {}: {source}", .path.display())]
    LogIo {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A training log is not the trainer's CSV.
    #[error("{} line {line} is not a training log line ({reason}): pass the log.csv that `python -m gucr_train` writes", .path.display())]
    BadLog {
        /// The file.
        path: PathBuf,
        /// The line (1-based).
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A training log lacks a column.
    #[error("{} has no column {column:?} (it has: {})", .path.display(), .columns.join(", "))]
    NoColumn {
        /// The file.
        path: PathBuf,
        /// The column asked for.
        column: String,
        /// The columns it has.
        columns: Vec<String>,
    },
}

/// The percentage of pixels within each distance of [`pixel_curve_of`],
/// pooled over the folder's queries.
pub fn pixel_curve(results: &Results) -> Result<Vec<(f64, f64)>, CurveError> {
    let path = results.dir.join(POSES_JSONL);
    let pooled = pooled_scene_counts(&results.records)
        .filter(|c| c.n_pixels > 0)
        .ok_or_else(|| CurveError::NoPixelCounts { path: path.clone() })?;
    pixel_curve_of(&pooled).ok_or_else(|| {
        let scored: Vec<_> = results
            .records
            .iter()
            .filter(|r| r.scene_coordinates.is_some())
            .collect();
        let lacking: Vec<_> = scored
            .iter()
            .filter(|r| r.scene_coordinates.is_some_and(|c| c.distances.is_none()))
            .collect();
        CurveError::NoHistogram {
            path,
            dir: results.dir.clone(),
            first: lacking.first().map(|r| r.name.clone()).unwrap_or_default(),
            lacking: lacking.len(),
            scored: scored.len(),
        }
    })
}

/// `(d, 100 * pixels within d / pixels)` for `d` at the histogram's edges,
/// 5 cm to 5 m (`d <= edge`, the rule of the counts: the values at 0.5, 1
/// and 3 m are exactly the `pct_within_*` of these counts). `None` without
/// a histogram or without pixels.
pub fn pixel_curve_of(counts: &SceneCoordCounts) -> Option<Vec<(f64, f64)>> {
    let h = counts.distances.as_ref()?;
    if counts.n_pixels == 0 {
        return None;
    }
    let n = counts.n_pixels as f64;
    Some(
        (1..=DistanceHistogram::BINS)
            .map(|j| (DistanceHistogram::edge_m(j), 100.0 * h.within(j) as f64 / n))
            .collect(),
    )
}

/// The pose errors of a folder's queries, in index order; a query that
/// failed has infinite errors.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseErrors {
    /// The query names.
    pub names: Vec<String>,
    /// Distance between the estimated and true camera centres, metres.
    pub position_m: Vec<f64>,
    /// Angle between the estimated and true rotations, degrees.
    pub rotation_deg: Vec<f64>,
}

impl PoseErrors {
    /// The errors the records hold (written when the batch had ground
    /// truth).
    pub fn recorded(results: &Results) -> Result<Self, CurveError> {
        let mut errors = Self::with_capacity(results.len());
        for r in &results.records {
            let (p, q) = if r.ok() {
                r.position_error_m
                    .zip(r.rotation_error_deg)
                    .ok_or_else(|| CurveError::NoPoseErrors {
                        path: results.dir.join(POSES_JSONL),
                        name: r.name.clone(),
                    })?
            } else {
                (f64::INFINITY, f64::INFINITY)
            };
            errors.push(&r.name, p, q);
        }
        Ok(errors)
    }

    /// The errors against a ground truth: `truth(name)` is the true
    /// camera_from_world of a query (`None`: not in the ground truth, an
    /// error for a localised query).
    pub fn against(
        results: &Results,
        truth: impl Fn(&str) -> Option<Pose>,
    ) -> Result<Self, CurveError> {
        let mut errors = Self::with_capacity(results.len());
        for r in &results.records {
            let estimate = r.camera_from_world.filter(|_| r.ok());
            let (p, q) = match (estimate, truth(&r.name)) {
                (Some(e), Some(t)) => (e.position_error(&t), e.rotation_error_deg(&t)),
                (None, _) => (f64::INFINITY, f64::INFINITY),
                (Some(_), None) => {
                    return Err(CurveError::NotInTruth {
                        dir: results.dir.clone(),
                        name: r.name.clone(),
                    });
                }
            };
            errors.push(&r.name, p, q);
        }
        Ok(errors)
    }

    fn with_capacity(n: usize) -> Self {
        Self {
            names: Vec::with_capacity(n),
            position_m: Vec::with_capacity(n),
            rotation_deg: Vec::with_capacity(n),
        }
    }

    fn push(&mut self, name: &str, position_m: f64, rotation_deg: f64) {
        self.names.push(name.to_owned());
        self.position_m.push(position_m);
        self.rotation_deg.push(rotation_deg);
    }

    /// Queries that failed (infinite errors).
    pub fn n_failed(&self) -> usize {
        self.position_m.iter().filter(|e| e.is_infinite()).count()
    }
}

/// Errors sorted from the smallest: the curve of the finite ones and how
/// many are not (failures, at the end).
#[derive(Debug, Clone, PartialEq)]
pub struct SortedErrors {
    /// `(rank, error)`: rank 0 is the smallest error.
    pub points: Vec<(f64, f64)>,
    /// Errors in all (the curve's x runs to this).
    pub n: usize,
    /// Errors that are infinite or NaN (failed queries), ranked last.
    pub n_failed: usize,
}

/// `errors` sorted (Figures 4c and 4d).
pub fn sorted_errors(errors: &[f64]) -> SortedErrors {
    let mut finite: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite()).collect();
    finite.sort_by(f64::total_cmp);
    SortedErrors {
        n: errors.len(),
        n_failed: errors.len() - finite.len(),
        points: finite
            .into_iter()
            .enumerate()
            .map(|(k, e)| (k as f64, e))
            .collect(),
    }
}

/// A trainer's `log.csv` (one row per epoch; the columns of
/// `train/gucr_train/train.py`'s `LOG_FIELDS`: `epoch`, `step`,
/// `train_loss`, `holdout_pct_within_0_5m`, `elapsed_s`, ...), as numbers
/// (`nan` and empty cells are NaN).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingLog {
    /// The file (for messages).
    pub path: PathBuf,
    /// The header.
    pub columns: Vec<String>,
    /// The rows, each as long as the header.
    pub rows: Vec<Vec<f64>>,
}

/// What the x axis of a training curve counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainingAxis {
    /// Minutes of training (`elapsed_s / 60`).
    Minutes,
    /// Optimiser steps (`step`).
    Steps,
    /// Epochs (`epoch`, from 0; the paper's Figure 4b).
    Epochs,
}

impl TrainingAxis {
    /// The log column it is read from.
    pub fn column(self) -> &'static str {
        match self {
            Self::Minutes => "elapsed_s",
            Self::Steps => "step",
            Self::Epochs => "epoch",
        }
    }

    /// An axis caption.
    pub fn caption(self) -> &'static str {
        match self {
            Self::Minutes => "training time (minutes)",
            Self::Steps => "training steps",
            Self::Epochs => "epochs",
        }
    }
}

/// The held-out percentage of pixels within 0.5 m (the log column of Figure 4b).
pub const HOLDOUT_PCT_WITHIN_0_5M: &str = "holdout_pct_within_0_5m";
/// The mean training loss of an epoch.
pub const TRAIN_LOSS: &str = "train_loss";

impl TrainingLog {
    /// Reads and parses `path`.
    pub fn read(path: &Path) -> Result<Self, CurveError> {
        let text = std::fs::read_to_string(path).map_err(|source| CurveError::LogIo {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses the text of a log (named `path` in messages). A header and at
    /// least one row; every row as long as the header, every cell a number
    /// (`nan`, `inf` and empty cells read as such / NaN).
    pub fn parse(text: &str, path: &Path) -> Result<Self, CurveError> {
        let bad = |line: usize, reason: String| CurveError::BadLog {
            path: path.to_path_buf(),
            line,
            reason,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(bad(1, "the file is empty".into()));
        };
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_owned()).collect();
        if !columns.iter().any(|c| c == "step" || c == "epoch") {
            return Err(bad(
                1,
                format!("the header {header:?} has no step or epoch column"),
            ));
        }
        let mut rows = Vec::new();
        for (k, line) in lines {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != columns.len() {
                return Err(bad(
                    k + 1,
                    format!("{} cells, the header has {}", cells.len(), columns.len()),
                ));
            }
            let row = cells
                .iter()
                .map(|c| {
                    if c.is_empty() {
                        Ok(f64::NAN)
                    } else {
                        c.parse::<f64>()
                            .map_err(|_| bad(k + 1, format!("{c:?} is not a number")))
                    }
                })
                .collect::<Result<Vec<f64>, _>>()?;
            rows.push(row);
        }
        if rows.is_empty() {
            return Err(bad(2, "no rows: train at least one epoch".into()));
        }
        Ok(Self {
            path: path.to_path_buf(),
            columns,
            rows,
        })
    }

    /// The values of a column.
    pub fn column(&self, name: &str) -> Result<Vec<f64>, CurveError> {
        let k =
            self.columns
                .iter()
                .position(|c| c == name)
                .ok_or_else(|| CurveError::NoColumn {
                    path: self.path.clone(),
                    column: name.to_owned(),
                    columns: self.columns.clone(),
                })?;
        Ok(self.rows.iter().map(|r| r[k]).collect())
    }
}

/// `(x, y)` of the rows of `log` where both are finite: column `y` against
/// the axis `x`.
pub fn training_curve(
    log: &TrainingLog,
    x: TrainingAxis,
    y: &str,
) -> Result<Vec<(f64, f64)>, CurveError> {
    let scale = if x == TrainingAxis::Minutes {
        1.0 / 60.0
    } else {
        1.0
    };
    let xs = log.column(x.column())?;
    let ys = log.column(y)?;
    Ok(xs
        .into_iter()
        .zip(ys)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (a * scale, b))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::SceneCoordAccumulator;
    use crate::results::QueryRecord;
    use crate::results::Timing;
    use nalgebra::{Rotation3, Vector3};

    fn record(index: usize, distances: &[f64]) -> QueryRecord {
        let mut r = QueryRecord::new(index, format!("{index:06}"), Timing::default());
        let mut acc = SceneCoordAccumulator::default();
        for &d in distances {
            acc.add(d);
        }
        r.scene_coordinates = Some(acc.counts());
        r
    }

    fn results(records: Vec<QueryRecord>) -> Results {
        Results {
            dir: PathBuf::from("O"),
            manifest: None,
            records,
            metrics: None,
        }
    }

    #[test]
    fn the_pixel_curve_is_pct_within_at_half_one_and_three_metres() {
        let mut rng = crate::rng::Rng::new(11);
        let records: Vec<QueryRecord> = (0..5)
            .map(|i| {
                let d: Vec<f64> = (0..997)
                    .map(|k| match k % 9 {
                        0 => 0.5,
                        1 => 3.0,
                        2 => f64::INFINITY,
                        _ => 6.0 * rng.unit_f64().powi(2),
                    })
                    .collect();
                record(i, &d)
            })
            .collect();
        let (_, scene) = crate::results::compute_metrics(&records, &[]);
        let curve = pixel_curve(&results(records)).unwrap();
        assert_eq!(curve.len(), 100);
        assert_eq!(curve[0].0, 0.05);
        assert_eq!(curve[99].0, 5.0);
        let at = |m: f64| curve.iter().find(|p| p.0 == m).unwrap().1;
        assert_eq!(at(0.5), scene.pct_within_0_5m);
        assert_eq!(at(1.0), scene.pct_within_1m);
        assert_eq!(at(3.0), scene.pct_within_3m);
        assert!(curve.windows(2).all(|w| w[0].1 <= w[1].1));
        assert!(
            curve[99].1 < 100.0,
            "the infinite distances are never within"
        );
    }

    #[test]
    fn pooling_weights_queries_by_their_pixels() {
        // 1 of 1 pixel within 5 cm, and 0 of 3: a quarter pooled, not a half.
        let r = results(vec![record(0, &[0.01]), record(1, &[4.0, 4.0, 9.0])]);
        let curve = pixel_curve(&r).unwrap();
        assert_eq!(curve[0], (0.05, 25.0));
        assert_eq!(curve[78], (3.95, 25.0));
        assert_eq!(curve[79], (4.0, 75.0));
        assert_eq!(curve[99].1, 75.0);
    }

    #[test]
    fn older_results_and_unscored_ones_say_what_to_do() {
        let mut old = record(1, &[0.2]);
        if let Some(c) = &mut old.scene_coordinates {
            c.distances = None;
        }
        let err = pixel_curve(&results(vec![record(0, &[0.1]), old])).unwrap_err();
        let text = err.to_string();
        assert!(matches!(
            err,
            CurveError::NoHistogram {
                lacking: 1,
                scored: 2,
                ..
            }
        ));
        assert!(
            text.contains("\"000001\"") && text.contains("gucr localise"),
            "{text}"
        );
        let unscored = QueryRecord::new(0, "a".into(), Timing::default());
        let err = pixel_curve(&results(vec![unscored])).unwrap_err();
        assert!(matches!(err, CurveError::NoPixelCounts { .. }), "{err}");
    }

    #[test]
    fn failures_sort_last_and_are_counted() {
        let s = sorted_errors(&[0.3, f64::INFINITY, 0.1, f64::NAN, 0.2]);
        assert_eq!(s.points, vec![(0.0, 0.1), (1.0, 0.2), (2.0, 0.3)]);
        assert_eq!((s.n, s.n_failed), (5, 2));
        assert_eq!(sorted_errors(&[]).points, vec![]);
    }

    #[test]
    fn pose_errors_from_the_records_or_a_ground_truth() {
        let truth = Pose::from_centre(Rotation3::identity(), Vector3::new(1.0, 2.0, 3.0));
        let moved = Pose::from_centre(Rotation3::identity(), Vector3::new(1.0, 2.0, 3.5));
        let mut ok = QueryRecord::new(0, "a".into(), Timing::default());
        ok.status = "ok".into();
        ok.camera_from_world = Some(moved);
        let failed = QueryRecord::new(1, "b".into(), Timing::default());
        let r = results(vec![ok.clone(), failed.clone()]);
        // No errors recorded: the batch had no ground truth.
        let err = PoseErrors::recorded(&r).unwrap_err();
        assert!(err.to_string().contains("--gt"), "{err}");
        let e = PoseErrors::against(&r, |_| Some(truth)).unwrap();
        assert!((e.position_m[0] - 0.5).abs() < 1e-12);
        assert!(e.rotation_deg[0].abs() < 1e-9);
        assert!(e.position_m[1].is_infinite());
        assert_eq!(e.n_failed(), 1);
        assert!(matches!(
            PoseErrors::against(&r, |n| (n != "a").then_some(truth)),
            Err(CurveError::NotInTruth { .. })
        ));
        ok.position_error_m = Some(0.25);
        ok.rotation_error_deg = Some(1.5);
        let e = PoseErrors::recorded(&results(vec![ok, failed])).unwrap();
        assert_eq!(e.position_m, vec![0.25, f64::INFINITY]);
        assert_eq!(e.rotation_deg, vec![1.5, f64::INFINITY]);
        assert_eq!(e.names, vec!["a", "b"]);
    }

    #[test]
    fn training_logs_read_as_curves() {
        let text = "epoch,step,train_loss,holdout_pct_within_0_5m,elapsed_s\n\
                    0,10,2.5,nan,60\n1,20,1.5,12.5,120\n\n2,30,1.0,20,180\n";
        let log = TrainingLog::parse(text, Path::new("log.csv")).unwrap();
        let c = training_curve(&log, TrainingAxis::Minutes, HOLDOUT_PCT_WITHIN_0_5M).unwrap();
        assert_eq!(c, vec![(2.0, 12.5), (3.0, 20.0)]);
        let c = training_curve(&log, TrainingAxis::Steps, TRAIN_LOSS).unwrap();
        assert_eq!(c, vec![(10.0, 2.5), (20.0, 1.5), (30.0, 1.0)]);
        let err = training_curve(&log, TrainingAxis::Epochs, "holdout_loss").unwrap_err();
        assert!(err.to_string().contains("holdout_loss"), "{err}");
        for (bad, what) in [
            ("", "empty"),
            ("a,b\n1,2\n", "no step or epoch"),
            ("epoch,step\n", "no rows"),
            ("epoch,step\n1\n", "line 2"),
            ("epoch,step\n1,x\n", "\"x\""),
        ] {
            let err = TrainingLog::parse(bad, Path::new("log.csv")).unwrap_err();
            assert!(err.to_string().contains(what), "{bad:?}: {err}");
        }
    }
}
