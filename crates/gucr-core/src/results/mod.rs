//! The results folder of `gucr localise`: one schema, one writer, one reader
//! for every front end (the CLI writes it, `gucr eval`, the viewer and the
//! Python bindings read it).
//!
//! While a batch runs, each finished query appends (and fsyncs) first its
//! point chunk to `points.partial`, then its line to `poses.jsonl`: a query
//! is done exactly when its line is complete ([`Journal`]). `run.json`
//! (written first, [`RunManifest`]) names the map, the queries and the
//! options. At the end the CLI writes `poses.jsonl` (sorted by index),
//! `poses.tum`, `metrics.json` ([`MetricsFile`]), `points.ply` and the MCAP
//! log from the journal, each to a temporary file renamed into place
//! ([`write_atomic`]). On `--resume`, a torn last line or chunk is dropped
//! and the queries already present are skipped.
//!
//! Reading: [`Results::open`] (a whole folder), [`read_records`] (one
//! `poses.jsonl`, strict or repairing a torn tail), [`parse_records`] (the
//! text of a finished `poses.jsonl`, as the web viewer fetches it).
//!
//! Plotting: [`curves`] turns a folder into the paper's curves (pixels
//! within a distance, sorted pose errors, the training log), as data.

pub mod curves;
mod journal;
mod manifest;
mod metrics;
mod points;
mod read;
mod record;

use std::path::PathBuf;

use thiserror::Error;

pub use journal::{Journal, SYNC_EVERY, SYNC_EVERY_QUERIES, partial_path, write_atomic};
pub use manifest::RunManifest;
pub use metrics::{
    LabelAlignSummary, MetricsFile, QueryInfo, RecordedMetrics, compute_metrics, median_stages,
    pooled_histogram, pooled_scene_counts,
};
pub use points::QueryPoints;
pub use read::{Results, parse_records, read_points, read_records};
pub use record::{QueryRecord, Timing};

/// The per-query records (JSON lines).
pub const POSES_JSONL: &str = "poses.jsonl";
/// The run manifest.
pub const RUN_JSON: &str = "run.json";
/// The per-query point chunks of a batch in progress.
pub const POINTS_PARTIAL: &str = "points.partial";
/// The default cumulative cloud (what `gucr view` reads).
pub const POINTS_PLY: &str = "points.ply";
/// The metrics of the batch.
pub const METRICS_JSON: &str = "metrics.json";
/// The estimates in TUM format.
pub const POSES_TUM: &str = "poses.tum";

/// Errors of writing and reading a results folder. Each names the file and
/// says what to do.
#[derive(Debug, Error)]
pub enum ResultsError {
    /// A file could not be created, read, written, renamed or truncated
    /// (disk full, permissions, a folder that is not a results folder).
    #[error("{message}")]
    Io {
        /// What was being done, naming the file.
        message: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// `poses.jsonl` is absent where a finished batch must have one.
    #[error("{} does not exist: run `gucr localise` first", .path.display())]
    Missing {
        /// The file.
        path: PathBuf,
    },
    /// `run.json` is not a run manifest.
    #[error("{} is not a run manifest", .path.display())]
    BadManifest {
        /// The file.
        path: PathBuf,
        /// What the JSON parser said.
        source: serde_json::Error,
    },
    /// A line of `poses.jsonl` is not a query record.
    #[error("{} line {line} is not a query record: {reason}", .path.display())]
    BadRecord {
        /// The file.
        path: PathBuf,
        /// The line (1-based).
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The last line of `poses.jsonl` has no newline: the batch was
    /// interrupted while writing it.
    #[error("{} line {line} is torn (no newline): resume the batch with --resume", .path.display())]
    TornLine {
        /// The file.
        path: PathBuf,
        /// The line (1-based).
        line: usize,
    },
    /// `--resume` with a map, queries or options other than the folder's.
    #[error(
        "--resume: {} was written by another run ({difference}); resume with the same map, queries and \
         options, or drop --resume to start again",
        .path.display()
    )]
    ResumeMismatch {
        /// The folder's `run.json`.
        path: PathBuf,
        /// The first difference.
        difference: String,
    },
    /// `metrics.json` is not a JSON object.
    #[error("{} is not a metrics file ({reason}): recompute it with `gucr eval`", .path.display())]
    BadMetrics {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// `poses.jsonl` holds a query that the manifest does not name.
    #[error("{} holds query {name:?}, not of this batch", .path.display())]
    ForeignQuery {
        /// The file.
        path: PathBuf,
        /// The query's name.
        name: String,
    },
    /// A record or manifest could not be encoded as JSON.
    #[error("cannot encode {what} as JSON: {source}")]
    Encode {
        /// What was being encoded.
        what: &'static str,
        /// What serde said.
        source: serde_json::Error,
    },
}

/// An [`ResultsError::Io`] with `message`.
pub(crate) fn io_error(message: String) -> impl FnOnce(std::io::Error) -> ResultsError {
    move |source| ResultsError::Io { message, source }
}
