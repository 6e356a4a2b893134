//! `metrics.json`: the paper's figures of a batch, pooled from its records.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use super::{METRICS_JSON, QueryRecord, ResultsError, io_error};
use crate::Pose;
use crate::label_align::LabelAlignReport;
use crate::metrics::{
    DistanceHistogram, PoseMetrics, SceneCoordAccumulator, SceneCoordCounts, SceneCoordMetrics,
    percentile, pose_metrics,
};
use crate::pose::RansacOptions;

/// What is known of one query besides its record.
#[derive(Debug, Clone)]
pub struct QueryInfo {
    /// The query image (for the MCAP log).
    pub image: Option<PathBuf>,
    /// The true camera_from_world, when the ground truth has the query.
    pub truth: Option<Pose>,
}

/// `metrics.json`.
#[derive(Debug, Serialize)]
pub struct MetricsFile {
    /// `oracle`, `network` or `eval`.
    pub mode: String,
    /// The map.
    pub map: String,
    /// The queries.
    pub queries: String,
    /// Where the ground truth came from (`None`: no ground truth, the pose
    /// errors are null).
    pub ground_truth: Option<String>,
    /// Pose accuracy.
    #[serde(flatten)]
    pub poses: PoseMetrics,
    /// Scene-coordinate accuracy (non-finite figures are written as null).
    #[serde(flatten)]
    pub scene: SceneCoordMetrics,
    /// Queries localised per second of wall time (this session's queries
    /// over this session's time when resumed; null from `gucr eval`).
    pub queries_per_s: Option<f64>,
    /// Median milliseconds per stage over the queries.
    pub median_stage_ms: BTreeMap<String, f64>,
    /// Network mode: wall time per query (times the sessions) over the
    /// median inference time, minus one, in percent: what everything but
    /// inference adds to it (0 when decode and RANSAC hide entirely behind
    /// inference).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub non_inference_pct_of_inference: Option<f64>,
    /// The oracle's noise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub oracle_noise: Option<Value>,
    /// RANSAC settings.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ransac: Option<RansacOptions>,
    /// The label refinement over the batch (absent when it did not run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align: Option<LabelAlignSummary>,
    /// The pixels' distances pooled over the queries in 5 cm bins up to
    /// 5 m ([`DistanceHistogram`]; absent when no query was scored, or
    /// some query's record has no histogram). Last in the file: it is
    /// 100 lines long when pretty-printed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dist_hist_5cm: Option<DistanceHistogram>,
}

/// A `metrics.json` read back: the fields that say which run it describes,
/// typed, and the whole file (the figures) as written. Files of older
/// versions read too: a field they lack is `None`.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMetrics {
    /// `oracle`, `network` or `eval`.
    pub mode: Option<String>,
    /// The map the run used, as written (relative to where it ran).
    pub map: Option<String>,
    /// The query folder, as written.
    pub queries: Option<String>,
    /// The ground truth the errors are against, as written.
    pub ground_truth: Option<String>,
    /// The whole file.
    pub json: Value,
}

impl RecordedMetrics {
    /// The metrics of a JSON object (`None` when `json` is not an object).
    pub fn from_json(json: Value) -> Option<Self> {
        if !json.is_object() {
            return None;
        }
        let field = |k: &str| json.get(k).and_then(Value::as_str).map(str::to_owned);
        Some(Self {
            mode: field("mode"),
            map: field("map"),
            queries: field("queries"),
            ground_truth: field("ground_truth"),
            json,
        })
    }

    /// The `metrics.json` of the results folder `dir`: `None` when it has
    /// none; an error naming the file when it cannot be read or is not a
    /// JSON object.
    pub fn read(dir: &Path) -> Result<Option<Self>, ResultsError> {
        let path = dir.join(METRICS_JSON);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_error(format!("cannot read {}", path.display()))(e)),
        };
        let bad = |reason: String| ResultsError::BadMetrics {
            path: path.clone(),
            reason,
        };
        let json: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        Self::from_json(json)
            .map(Some)
            .ok_or_else(|| bad("not a JSON object".into()))
    }

    /// A number of the file (`n_queries`, `median_position_m`, ...); `None`
    /// when absent or null.
    pub fn figure(&self, key: &str) -> Option<f64> {
        self.json.get(key).and_then(Value::as_f64)
    }
}

/// How the label refinement went over a batch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelAlignSummary {
    /// Queries it ran on.
    pub ran: usize,
    /// Queries whose refined pose was kept.
    pub accepted: usize,
    /// Median time per query, milliseconds.
    pub median_ms: f64,
}

impl LabelAlignSummary {
    /// The summary of `records` (`None` when the refinement ran on none).
    pub fn of(records: &[QueryRecord]) -> Option<Self> {
        let reports: Vec<&LabelAlignReport> = records
            .iter()
            .filter_map(|r| r.label_align.as_ref())
            .collect();
        if reports.is_empty() {
            return None;
        }
        let times: Vec<f64> = reports.iter().map(|r| r.ms).collect();
        Some(Self {
            ran: reports.len(),
            accepted: reports.iter().filter(|r| r.accepted).count(),
            median_ms: percentile(&times, 50.0),
        })
    }
}

/// The scene-coordinate counts of `records` pooled (in index order: the
/// sums then do not depend on which query finished first); `None` when no
/// record has any. The histogram is `None` when some record lacks one.
pub fn pooled_scene_counts(records: &[QueryRecord]) -> Option<SceneCoordCounts> {
    let mut sorted: Vec<&QueryRecord> = records.iter().collect();
    sorted.sort_by_key(|r| r.index);
    let mut acc: Option<SceneCoordAccumulator> = None;
    for c in sorted.iter().filter_map(|r| r.scene_coordinates.as_ref()) {
        acc.get_or_insert_with(SceneCoordAccumulator::default)
            .merge(&SceneCoordAccumulator::from_counts(c));
    }
    acc.map(|a| a.counts())
}

/// Pose and scene-coordinate metrics of `records` (`infos` is indexed by
/// their `index`).
pub fn compute_metrics(
    records: &[QueryRecord],
    infos: &[QueryInfo],
) -> (PoseMetrics, SceneCoordMetrics) {
    let (mut estimates, mut truth) = (Vec::new(), Vec::new());
    let mut sorted: Vec<&QueryRecord> = records.iter().collect();
    sorted.sort_by_key(|r| r.index);
    for r in sorted {
        if let Some(t) = infos.get(r.index).and_then(|i| i.truth) {
            estimates.push(if r.ok() { r.camera_from_world } else { None });
            truth.push(t);
        }
    }
    let scene = pooled_scene_counts(records)
        .map_or_else(SceneCoordAccumulator::default, |c| {
            SceneCoordAccumulator::from_counts(&c)
        })
        .summary();
    let n_failed = records.iter().filter(|r| !r.ok()).count();
    let poses = if truth.is_empty() {
        PoseMetrics {
            n_queries: records.len(),
            n_failed,
            median_position_error_m: f64::NAN,
            median_rotation_error_deg: f64::NAN,
            p95_position_error_m: f64::NAN,
            p95_rotation_error_deg: f64::NAN,
        }
    } else {
        PoseMetrics {
            n_queries: records.len(),
            n_failed,
            ..pose_metrics(&estimates, &truth)
        }
    };
    (poses, scene)
}

/// The pooled histogram of `records` for `metrics.json`
/// ([`MetricsFile::dist_hist_5cm`]): `None` when no pixel was scored or a
/// record lacks its histogram.
pub fn pooled_histogram(records: &[QueryRecord]) -> Option<DistanceHistogram> {
    pooled_scene_counts(records)
        .filter(|c| c.n_pixels > 0)
        .and_then(|c| c.distances)
}

/// Median milliseconds per stage.
pub fn median_stages(records: &[QueryRecord]) -> BTreeMap<String, f64> {
    let mut stages: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in records {
        let t = &r.timing_ms;
        let mut add = |name: &str, v: Option<f64>| {
            if let Some(v) = v {
                stages.entry(name.into()).or_default().push(v);
            }
        };
        add("load", t.load);
        add("predict", t.predict);
        add("decode", t.decode);
        add("resize", t.resize);
        add("wait", t.wait);
        add("inference", t.inference);
        add("postprocess", t.postprocess);
        add("localise", Some(t.localise));
        add("refine", t.refine);
        add("output", t.output);
    }
    stages
        .into_iter()
        .map(|(k, v)| (k, percentile(&v, 50.0)))
        .collect()
}
