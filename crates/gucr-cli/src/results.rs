//! The results folder of `gucr localise`, written so that a crash never
//! leaves a corrupt file and an interrupted batch can be resumed.
//!
//! While a batch runs, each finished query appends (and fsyncs) first its
//! point chunk to `points.partial`, then its line to `poses.jsonl`: a query
//! is done exactly when its line is complete. `run.json` (written first)
//! names the map, the queries and the options. At the end, `poses.jsonl`
//! (sorted by index), `poses.tum`, `metrics.json`, `points.ply` and the
//! MCAP log are written from the journal, each to a temporary file renamed
//! into place. On `--resume`, a torn last line or chunk is dropped and the
//! queries already present are skipped.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write as _;
use std::fs::{self, File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use gucr_core::Pose;
use gucr_core::label_align::LabelAlignReport;
use gucr_core::labels::LabelId;
use gucr_core::localise::Localised;
use gucr_core::metrics::{
    PoseMetrics, SceneCoordAccumulator, SceneCoordCounts, SceneCoordMetrics, pose_metrics,
};
use gucr_core::pointcloud::PointCloud;
use gucr_core::pose::{Quality, RansacOptions};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// File names inside the results folder.
pub const POSES_JSONL: &str = "poses.jsonl";
/// The run manifest.
pub const RUN_JSON: &str = "run.json";
/// The per-query point chunks of a batch in progress.
pub const POINTS_PARTIAL: &str = "points.partial";
/// The default cumulative cloud (what `gucr view` reads).
pub const POINTS_PLY: &str = "points.ply";

/// One line of `poses.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct QueryRecord {
    /// Position of the query in the batch (0-based, sorted by name/file).
    pub index: usize,
    /// The query's name (file stem).
    pub name: String,
    /// `ok` or `failed`.
    pub status: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The pose estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_world: Option<Pose>,
    /// Its inverse.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_from_camera: Option<Pose>,
    /// The camera centre in the world, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_centre: Option<[f64; 3]>,
    /// Correspondences given to RANSAC.
    #[serde(default)]
    pub num_correspondences: usize,
    /// RANSAC inliers of the final pose.
    #[serde(default)]
    pub num_inliers: usize,
    /// Inliers over correspondences.
    #[serde(default)]
    pub inlier_ratio: f64,
    /// RANSAC iterations.
    #[serde(default)]
    pub iterations: usize,
    /// The pose's quality figures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<Quality>,
    /// Distance between the estimated and true camera centres, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_error_m: Option<f64>,
    /// Angle between the estimated and true rotations, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_error_deg: Option<f64>,
    /// Scene-coordinate counts against the ground truth (absent without
    /// depth): what `gucr eval` pools into the pixel metrics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_coordinates: Option<SceneCoordCounts>,
    /// The pose refinement after RANSAC (absent when it did not run): whether
    /// its pose was kept, the label agreement before and after, its time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align: Option<LabelAlignReport>,
    /// Why the refinement could not run (RANSAC's pose was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align_error: Option<String>,
    /// Points of this query in the cumulative cloud (after subsampling).
    #[serde(default)]
    pub n_points: usize,
    /// Milliseconds per stage.
    #[serde(default)]
    pub timing_ms: Timing,
    /// The line this record was read from (empty: not written yet). The
    /// summary files copy it: a pose read back from JSON and written again
    /// could differ in the last bits.
    #[serde(skip)]
    pub line: String,
}

impl QueryRecord {
    /// A failed record (until [`localised`](Self::localised) says otherwise).
    pub fn new(index: usize, name: String, timing_ms: Timing) -> Self {
        Self {
            index,
            name,
            status: "failed".into(),
            reason: None,
            camera_from_world: None,
            world_from_camera: None,
            camera_centre: None,
            num_correspondences: 0,
            num_inliers: 0,
            inlier_ratio: 0.0,
            iterations: 0,
            quality: None,
            position_error_m: None,
            rotation_error_deg: None,
            scene_coordinates: None,
            label_align: None,
            label_align_error: None,
            n_points: 0,
            timing_ms,
            line: String::new(),
        }
    }

    /// Records a pose, and its errors when the truth is known.
    pub fn localised(&mut self, loc: &Localised, truth: Option<&Pose>) {
        let pose = loc.result.pose;
        let c = pose.centre_in_world();
        self.status = "ok".into();
        self.reason = None;
        self.camera_from_world = Some(pose);
        self.world_from_camera = Some(pose.inverse());
        self.camera_centre = Some([c.x, c.y, c.z]);
        self.num_correspondences = loc.used.len();
        self.num_inliers = loc.result.num_inliers;
        self.inlier_ratio = loc.result.quality.inlier_ratio;
        self.iterations = loc.result.iterations;
        self.quality = Some(loc.result.quality);
        if let Some(truth) = truth {
            self.position_error_m = Some(pose.position_error(truth));
            self.rotation_error_deg = Some(pose.rotation_error_deg(truth));
        }
    }

    /// Whether the query localised.
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }

    /// Marks the query failed.
    pub fn fail(&mut self, reason: String) {
        self.status = "failed".into();
        self.reason = Some(reason);
        self.camera_from_world = None;
        self.world_from_camera = None;
        self.camera_centre = None;
        self.position_error_m = None;
        self.rotation_error_deg = None;
    }
}

/// Milliseconds per stage of one query: `load`, `predict`, `localise` with
/// `--oracle`; `decode`, `resize`, `inference`, `postprocess`, `localise`
/// with the map's network (`wait` there: time the prepared input waited for
/// the network).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Oracle: reading labels and depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load: Option<f64>,
    /// Oracle: simulated predictions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predict: Option<f64>,
    /// Reading and decoding the image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decode: Option<f64>,
    /// Resizing and normalising.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resize: Option<f64>,
    /// Waiting in the queue for the network.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wait: Option<f64>,
    /// ONNX Runtime.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inference: Option<f64>,
    /// Argmax, softmax, filter, bearings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub postprocess: Option<f64>,
    /// Unwhitening, RANSAC, refinement.
    #[serde(default)]
    pub localise: f64,
    /// The pose refinement from the labels after RANSAC.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<f64>,
    /// Scoring against the truth and point selection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<f64>,
}

/// A query's share of the cumulative cloud: predicted scene coordinates of
/// its instance pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct QueryPoints {
    /// World positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Predicted label per point.
    pub labels: Vec<LabelId>,
    /// Distance to the true scene coordinate (NaN: no truth).
    pub error_m: Vec<f32>,
}

impl QueryPoints {
    /// At most `max` of `loc`'s scene points (evenly spaced over the image,
    /// so the choice is deterministic), with their errors against
    /// `truth_xyz` (one per output pixel; `None`: errors are NaN).
    pub fn select(loc: &Localised, truth_xyz: Option<&[[f32; 3]]>, max: usize) -> Self {
        let all = &loc.scene_points;
        let n = all.len().min(max);
        let mut out = Self {
            positions: Vec::with_capacity(n),
            labels: Vec::with_capacity(n),
            error_m: Vec::with_capacity(n),
        };
        for k in 0..n {
            let p = &all[k * all.len() / n];
            let w = p.point_in_world;
            out.positions.push([w.x as f32, w.y as f32, w.z as f32]);
            out.labels.push(p.label);
            let err = truth_xyz
                .and_then(|t| t.get(p.pixel_index))
                .filter(|t| t.iter().all(|v| v.is_finite()))
                .map_or(f32::NAN, |t| {
                    let t = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
                    (w - t).norm() as f32
                });
            out.error_m.push(err);
        }
        out
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    const CHUNK_MAGIC: [u8; 4] = *b"GQPC";
    const POINT_BYTES: usize = 12 + 2 + 4;

    /// One journal chunk: magic, query index (u32), count (u32), the points
    /// (xyz f32, label u16, error f32), CRC-32 of everything before it.
    fn chunk(&self, index: usize) -> Vec<u8> {
        let mut b = Vec::with_capacity(16 + self.len() * Self::POINT_BYTES);
        b.extend_from_slice(&Self::CHUNK_MAGIC);
        b.extend_from_slice(&(index as u32).to_le_bytes());
        b.extend_from_slice(&(self.len() as u32).to_le_bytes());
        for ((p, l), e) in self.positions.iter().zip(&self.labels).zip(&self.error_m) {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&l.to_le_bytes());
            b.extend_from_slice(&e.to_le_bytes());
        }
        let crc = crc32fast::hash(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    /// Reads the chunks of `bytes` until the end or the first torn or
    /// damaged one; returns them (a later chunk of the same query replaces
    /// an earlier one) and the length of the valid prefix.
    fn read_chunks(bytes: &[u8]) -> (BTreeMap<usize, Self>, usize) {
        let mut out = BTreeMap::new();
        let mut at = 0;
        let u32_at = |b: &[u8], i: usize| -> Option<u32> {
            Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
        };
        while let Some(rest) = bytes.get(at..) {
            if rest.len() < 12 || rest[..4] != Self::CHUNK_MAGIC {
                break;
            }
            let (Some(index), Some(n)) = (u32_at(rest, 4), u32_at(rest, 8)) else {
                break;
            };
            let body = 12 + n as usize * Self::POINT_BYTES;
            let Some(crc) = u32_at(rest, body) else { break };
            if crc32fast::hash(&rest[..body]) != crc {
                break;
            }
            let mut pts = Self::default();
            for k in 0..n as usize {
                let o = 12 + k * Self::POINT_BYTES;
                let f =
                    |i: usize| f32::from_le_bytes([rest[i], rest[i + 1], rest[i + 2], rest[i + 3]]);
                pts.positions.push([f(o), f(o + 4), f(o + 8)]);
                pts.labels
                    .push(u16::from_le_bytes([rest[o + 12], rest[o + 13]]));
                pts.error_m.push(f(o + 14));
            }
            out.insert(index as usize, pts);
            at += body + 4;
        }
        (out, at)
    }
}

/// What `run.json` records: a resumed batch must match it exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// `oracle` or `network`.
    pub mode: String,
    /// The map file as given.
    pub map: String,
    /// CRC-32 of the whole map file (another map with the same name is refused).
    pub map_crc32: u32,
    /// The seed of the city the map was built from, when it records one.
    pub map_city_seed: Option<serde_json::Value>,
    /// The queries as given.
    pub queries: String,
    /// Their names in batch order.
    pub query_names: Vec<String>,
    /// Every option that changes a result.
    pub options: serde_json::Value,
}

impl RunManifest {
    /// The CRC-32 of a file.
    pub fn file_crc32(path: &Path) -> Result<u32> {
        let mut f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let mut h = crc32fast::Hasher::new();
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = f
                .read(&mut buf)
                .with_context(|| format!("cannot read {}", path.display()))?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
        }
        Ok(h.finalize())
    }

    /// Reads `dir/run.json`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(RUN_JSON);
        let text = fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {}: not a results folder of `gucr localise` (or one from before run manifests)",
                path.display()
            )
        })?;
        serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run manifest", path.display()))
    }
}

/// The journal of a batch in progress.
pub struct Journal {
    jsonl: File,
    points: File,
    jsonl_path: PathBuf,
    points_path: PathBuf,
}

impl Journal {
    /// Opens the journal in `out`. Without `resume`, starts a new batch
    /// (any earlier results there are replaced). With `resume`, checks
    /// `manifest` against `run.json`, drops a torn last line or chunk and
    /// returns the records already done.
    pub fn open(
        out: &Path,
        manifest: &RunManifest,
        resume: bool,
    ) -> Result<(Self, Vec<QueryRecord>)> {
        fs::create_dir_all(out)
            .with_context(|| format!("cannot create the output folder {}", out.display()))?;
        let jsonl_path = out.join(POSES_JSONL);
        let points_path = out.join(POINTS_PARTIAL);
        let mut done = Vec::new();
        let resuming = resume && out.join(RUN_JSON).exists();
        if resuming {
            let old = RunManifest::read(out)?;
            if &old != manifest {
                bail!(
                    "--resume: {} was written by another run ({}); resume with the same map, queries and \
                     options, or drop --resume to start again",
                    out.join(RUN_JSON).display(),
                    manifest_difference(&old, manifest)
                );
            }
            done = read_jsonl_prefix(&jsonl_path, true)?;
            let names: HashSet<&str> = manifest.query_names.iter().map(String::as_str).collect();
            if let Some(r) = done.iter().find(|r| !names.contains(r.name.as_str())) {
                bail!(
                    "{} holds query {:?}, not of this batch",
                    jsonl_path.display(),
                    r.name
                );
            }
            // Keep the valid prefix of the point chunks; a query whose
            // chunk was lost is done again.
            let mut chunks = BTreeMap::new();
            if points_path.exists() {
                let bytes = fs::read(&points_path)
                    .with_context(|| format!("cannot read {}", points_path.display()))?;
                let (read, valid) = QueryPoints::read_chunks(&bytes);
                truncate(&points_path, valid as u64)?;
                chunks = read;
            }
            done.retain(|r| chunks.contains_key(&r.index));
        } else {
            write_atomic(
                &out.join(RUN_JSON),
                serde_json::to_string_pretty(manifest)?.as_bytes(),
            )?;
            for p in [&jsonl_path, &points_path] {
                truncate(p, 0)?;
            }
        }
        let open = |p: &Path| {
            OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .with_context(|| format!("cannot open {} for appending", p.display()))
        };
        Ok((
            Self {
                jsonl: open(&jsonl_path)?,
                points: open(&points_path)?,
                jsonl_path,
                points_path,
            },
            done,
        ))
    }

    /// Appends one finished query: its points, then its line, each synced.
    /// Returns the record as read back from its line, so that the summary
    /// of a batch is the same whether it ran in one go or was resumed (a
    /// pose read from JSON differs from the computed one in the last bits).
    pub fn append(&mut self, record: &QueryRecord, points: &QueryPoints) -> Result<QueryRecord> {
        self.points
            .write_all(&points.chunk(record.index))
            .and_then(|()| self.points.sync_data())
            .with_context(|| format!("cannot append to {}", self.points_path.display()))?;
        let mut line = serde_json::to_string(record)?;
        line.push('\n');
        self.jsonl
            .write_all(line.as_bytes())
            .and_then(|()| self.jsonl.sync_data())
            .with_context(|| format!("cannot append to {}", self.jsonl_path.display()))?;
        let mut read_back: QueryRecord = serde_json::from_str(&line)?;
        line.pop();
        read_back.line = line;
        Ok(read_back)
    }
}

fn manifest_difference(old: &RunManifest, new: &RunManifest) -> String {
    if old.mode != new.mode {
        format!("mode {} against {}", old.mode, new.mode)
    } else if old.map_crc32 != new.map_crc32 {
        format!("map {} against {}", old.map, new.map)
    } else if old.query_names != new.query_names {
        format!("queries {} against {}", old.queries, new.queries)
    } else {
        format!("options {} against {}", old.options, new.options)
    }
}

fn truncate(path: &Path, len: u64) -> Result<()> {
    let f = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    f.set_len(len)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot truncate {}", path.display()))
}

/// Reads the records of a `poses.jsonl`. With `repair`, a torn last line (no
/// newline, or not JSON) is cut off the file; otherwise any bad line is an
/// error naming the file and line.
pub fn read_jsonl_prefix(path: &Path, repair: bool) -> Result<Vec<QueryRecord>> {
    if !path.exists() {
        if repair {
            return Ok(Vec::new());
        }
        bail!(
            "{} does not exist: run `gucr localise` first",
            path.display()
        );
    }
    let f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut reader = BufReader::new(f);
    let mut records: Vec<QueryRecord> = Vec::new();
    let mut seen: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    let mut valid = 0u64;
    let mut line = String::new();
    let mut number = 0;
    loop {
        line.clear();
        let n = reader
            .read_line(&mut line)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if n == 0 {
            break;
        }
        number += 1;
        let parsed = line
            .ends_with('\n')
            .then(|| serde_json::from_str::<QueryRecord>(&line));
        match parsed {
            Some(Ok(mut r)) => {
                line.trim_end_matches('\n').clone_into(&mut r.line);
                // A query run again (its points were lost) appends a new line:
                // the last one counts.
                if let Some(&k) = seen.get(&r.index) {
                    records[k] = r;
                } else {
                    seen.insert(r.index, records.len());
                    records.push(r);
                }
                valid += n as u64;
            }
            _ if repair => {
                // A crash mid-line: everything after it is the torn tail.
                truncate(path, valid)?;
                break;
            }
            Some(Err(e)) => bail!(
                "{} line {number} is not a query record: {e}",
                path.display()
            ),
            None => bail!(
                "{} line {number} is torn (no newline): resume the batch with --resume",
                path.display()
            ),
        }
    }
    Ok(records)
}

/// Reads the point chunks of a batch (the valid prefix).
pub fn read_points(out: &Path) -> Result<BTreeMap<usize, QueryPoints>> {
    let path = out.join(POINTS_PARTIAL);
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let bytes = fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(QueryPoints::read_chunks(&bytes).0)
}

/// Writes a file so that a crash never leaves it half-written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = partial_path(path);
    let mut f = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

/// The temporary name a file is written under before it is renamed.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(std::ffi::OsStr::to_os_string)
        .unwrap_or_default();
    name.push(".tmp-partial");
    path.with_file_name(name)
}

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
    pub oracle_noise: Option<serde_json::Value>,
    /// RANSAC settings.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ransac: Option<RansacOptions>,
    /// The label refinement over the batch (absent when it did not run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align: Option<LabelAlignSummary>,
}

/// How the label refinement went over a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
            median_ms: gucr_core::metrics::percentile(&times, 50.0),
        })
    }
}

/// Pose and scene-coordinate metrics of `records` (`infos` is indexed by
/// their `index`).
pub fn compute_metrics(
    records: &[QueryRecord],
    infos: &[QueryInfo],
) -> (PoseMetrics, SceneCoordMetrics) {
    let mut acc = SceneCoordAccumulator::default();
    let (mut estimates, mut truth) = (Vec::new(), Vec::new());
    // In index order: the pooled sums then do not depend on which query
    // finished first.
    let mut sorted: Vec<&QueryRecord> = records.iter().collect();
    sorted.sort_by_key(|r| r.index);
    for r in sorted {
        if let Some(c) = &r.scene_coordinates {
            acc.merge(&SceneCoordAccumulator::from_counts(c));
        }
        if let Some(t) = infos.get(r.index).and_then(|i| i.truth) {
            estimates.push(if r.ok() { r.camera_from_world } else { None });
            truth.push(t);
        }
    }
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
    (poses, acc.summary())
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
        .map(|(k, v)| (k, gucr_core::metrics::percentile(&v, 50.0)))
        .collect()
}

/// Where the optional outputs go.
#[derive(Debug, Clone, Default)]
pub struct Extras {
    /// The cumulative cloud (`None`: not written).
    pub points: Option<PathBuf>,
    /// The MCAP log.
    pub mcap: Option<PathBuf>,
}

/// Writes the summary files from the complete journal: `poses.jsonl`
/// (sorted), `poses.tum`, `metrics.json`, the cloud and the MCAP log; prints
/// the summary table and the failures.
pub fn finalise(
    out: &Path,
    mut records: Vec<QueryRecord>,
    infos: &[QueryInfo],
    metrics: &MetricsFile,
    extras: &Extras,
) -> Result<bool> {
    records.sort_by_key(|r| r.index);
    let mut jsonl = String::new();
    let mut tum = String::from(
        "# gucr estimates, TUM format: index tx ty tz qx qy qz qw (world_from_camera)\n",
    );
    for record in &records {
        if record.line.is_empty() {
            jsonl.push_str(&serde_json::to_string(record)?);
        } else {
            jsonl.push_str(&record.line);
        }
        jsonl.push('\n');
        if let Some(pose) = &record.world_from_camera {
            let q = pose.quaternion();
            let t = pose.translation;
            let _ = writeln!(
                tum,
                "{} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
                record.index, t.x, t.y, t.z, q.i, q.j, q.k, q.w
            );
        }
    }
    write_atomic(&out.join(POSES_JSONL), jsonl.as_bytes())?;
    write_atomic(&out.join("poses.tum"), tum.as_bytes())?;
    write_atomic(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(metrics)?.as_bytes(),
    )?;
    let points = if extras.points.is_some() || extras.mcap.is_some() {
        read_points(out)?
    } else {
        BTreeMap::new()
    };
    let mut wrote = vec!["poses.jsonl, poses.tum, metrics.json".to_string()];
    if let Some(path) = &extras.points {
        let n = write_cloud(path, &records, &points)?;
        wrote.push(format!("{} ({n} points)", path.display()));
    }
    if let Some(path) = &extras.mcap {
        crate::mcap_log::write(path, &records, infos, &points)?;
        wrote.push(path.display().to_string());
    }
    print_summary(metrics);
    println!("  wrote {} in {}", wrote.join(", "), out.display());
    // The first failures with their reasons; all of them are in poses.jsonl.
    const SHOWN: usize = 10;
    let failures: Vec<&QueryRecord> = records.iter().filter(|r| !r.ok()).collect();
    for record in failures.iter().take(SHOWN) {
        eprintln!(
            "  failed: {} ({})",
            record.name,
            record.reason.as_deref().unwrap_or("?")
        );
    }
    if failures.len() > SHOWN {
        eprintln!(
            "  ... and {} more failed queries: their reasons are in {} (status \"failed\")",
            failures.len() - SHOWN,
            out.join("poses.jsonl").display()
        );
    }
    Ok(!failures.is_empty())
}

/// Writes the cumulative cloud of the localised queries' points.
fn write_cloud(
    path: &Path,
    records: &[QueryRecord],
    points: &BTreeMap<usize, QueryPoints>,
) -> Result<usize> {
    let mut cloud = PointCloud::default();
    let (mut query, mut error) = (Vec::new(), Vec::new());
    for r in records.iter().filter(|r| r.ok()) {
        let Some(p) = points.get(&r.index) else {
            continue;
        };
        for ((x, &l), &e) in p.positions.iter().zip(&p.labels).zip(&p.error_m) {
            cloud.positions.push(Vector3::new(x[0], x[1], x[2]));
            cloud.colours.push(gucr_core::ply::label_colour(l));
            cloud.labels.push(l);
            query.push(r.index as u32);
            error.push(e);
        }
    }
    let extras = [
        gucr_core::ply::PointExtra {
            name: "query",
            values: gucr_core::ply::ExtraValues::U32(&query),
        },
        gucr_core::ply::PointExtra {
            name: "error_m",
            values: gucr_core::ply::ExtraValues::F32(&error),
        },
    ];
    let bytes = gucr_core::ply::ply_bytes_with_extras(&cloud, &extras, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_atomic(path, &bytes)?;
    Ok(cloud.len())
}

/// Prints the paper's metrics.
pub fn print_summary(m: &MetricsFile) {
    let f = |v: f64, unit: &str| {
        if v.is_finite() {
            format!("{v:.3} {unit}")
        } else {
            "n/a".to_string()
        }
    };
    let rate = m
        .queries_per_s
        .map_or_else(String::new, |q| format!(" ({q:.1} queries/s)"));
    println!(
        "localised {} of {} queries{rate}, {} failed",
        m.poses.n_queries - m.poses.n_failed,
        m.poses.n_queries,
        m.poses.n_failed
    );
    if m.scene.n_pixels == 0 {
        // A direct-pose network, or no ground-truth depth: nothing to score.
        println!("  scene coordinates: none scored (no predicted points with ground-truth depth)");
    } else {
        println!(
            "  scene coordinates ({} pixels): {:.1}% within 0.5 m, {:.1}% within 1 m, {:.1}% within 3 m, mean {} of those within 3 m",
            m.scene.n_pixels,
            m.scene.pct_within_0_5m,
            m.scene.pct_within_1m,
            m.scene.pct_within_3m,
            f(m.scene.mean_dist_within_3m, "m")
        );
    }
    println!(
        "  position error: median {}, 95th percentile {}",
        f(m.poses.median_position_error_m, "m"),
        f(m.poses.p95_position_error_m, "m")
    );
    println!(
        "  rotation error: median {}, 95th percentile {}",
        f(m.poses.median_rotation_error_deg, "deg"),
        f(m.poses.p95_rotation_error_deg, "deg")
    );
    if let Some(pct) = m.non_inference_pct_of_inference {
        println!("  everything but inference adds {pct:.1}% to the inference time");
    }
    if !m.median_stage_ms.is_empty() {
        let stages: Vec<String> = m
            .median_stage_ms
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect();
        println!("  median ms per stage: {}", stages.join(", "));
    }
}
