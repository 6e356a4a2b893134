//! `gucr localise`: batch localisation of a query set against a map.
//!
//! With `--oracle`, the per-pixel predictions are the queries' ground truth
//! (labels and the map's training targets, whitened with the map's
//! statistics) with optional coordinate noise and label errors: the whole
//! pipeline after the network, checked on data where the answer is known.

use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use gucr_core::Pose;
use gucr_core::dataset::Dataset;
use gucr_core::localise::{LocaliseOptions, Localised, localise};
use gucr_core::map::{GMap, cuboid_targets};
use gucr_core::metrics::{PoseMetrics, SceneCoordAccumulator, SceneCoordMetrics, pose_metrics};
use gucr_core::oracle::{OracleNoise, score_scene_points, simulate};
use gucr_core::pose::{AbsolutePoseOptions, Quality, RansacOptions};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

use super::Outcome;
use crate::cli::LocaliseArgs;

/// One line of `poses.jsonl`.
#[derive(Debug, Serialize)]
pub(super) struct QueryRecord {
    index: usize,
    name: String,
    status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    camera_from_world: Option<Pose>,
    #[serde(skip_serializing_if = "Option::is_none")]
    world_from_camera: Option<Pose>,
    #[serde(skip_serializing_if = "Option::is_none")]
    camera_centre: Option<[f64; 3]>,
    num_correspondences: usize,
    num_inliers: usize,
    inlier_ratio: f64,
    iterations: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    quality: Option<Quality>,
    #[serde(skip_serializing_if = "Option::is_none")]
    position_error_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rotation_error_deg: Option<f64>,
    pub(super) timing_ms: Timing,
}

impl QueryRecord {
    /// A failed record (until [`localised`](Self::localised) says otherwise).
    pub(super) fn new(index: usize, name: String, timing_ms: Timing) -> Self {
        Self {
            index,
            name,
            status: "failed",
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
            timing_ms,
        }
    }

    /// Records a pose, and its errors when the truth is known.
    pub(super) fn localised(&mut self, loc: &Localised, truth: Option<&Pose>) {
        let pose = loc.result.pose;
        let c = pose.centre_in_world();
        self.status = "ok";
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
    pub(super) fn ok(&self) -> bool {
        self.status == "ok"
    }

    /// Why the query failed.
    pub(super) fn fail(&mut self, reason: String) {
        self.status = "failed";
        self.reason = Some(reason);
    }
}

/// Milliseconds per stage of one query: `load`, `predict`, `localise` with
/// `--oracle`; `decode`, `resize`, `inference`, `postprocess`, `localise`
/// with the map's network.
#[derive(Debug, Default, Serialize)]
pub(super) struct Timing {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) load: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) predict: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) decode: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) resize: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) inference: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) postprocess: Option<f64>,
    pub(super) localise: f64,
}

/// `metrics.json`.
#[derive(Debug, Serialize)]
pub(super) struct MetricsFile {
    mode: &'static str,
    map: String,
    queries: String,
    /// Where the ground truth came from (`None`: no ground truth, the pose
    /// errors are null).
    ground_truth: Option<String>,
    #[serde(flatten)]
    poses: PoseMetrics,
    /// Scene-coordinate accuracy (non-finite figures are written as null).
    #[serde(flatten)]
    scene: SceneCoordMetrics,
    queries_per_s: f64,
    oracle_noise: Option<OracleNoise>,
    ransac: RansacOptions,
}

impl MetricsFile {
    /// `metrics.json` of a batch.
    #[allow(clippy::too_many_arguments)] // the file's parts, each named
    pub(super) fn new(
        mode: &'static str,
        args: &LocaliseArgs,
        ground_truth: Option<String>,
        poses: PoseMetrics,
        scene: &SceneCoordAccumulator,
        elapsed_secs: f64,
        oracle_noise: Option<OracleNoise>,
        ransac: RansacOptions,
    ) -> Self {
        Self {
            mode,
            map: args.map.display().to_string(),
            queries: args.queries.display().to_string(),
            ground_truth,
            scene: scene.summary(),
            queries_per_s: poses.n_queries as f64 / elapsed_secs.max(1e-9),
            poses,
            oracle_noise,
            ransac,
        }
    }
}

/// Runs `gucr localise`.
pub fn run(args: &LocaliseArgs) -> Result<Outcome> {
    if !args.oracle {
        return super::localise_net::run(args);
    }
    let map = GMap::open(&args.map)?;
    let dataset = Dataset::open(&args.queries).with_context(|| {
        format!(
            "--oracle needs a dataset folder with labels and depth (as `gucr synth` writes): {}",
            args.queries.display()
        )
    })?;
    if dataset.labels() != map.labels() {
        bail!(
            "the queries in {} use another label table than the map {} ({} labels against {}): \
             they belong to another city; build the map from the same city's database",
            args.queries.display(),
            args.map.display(),
            dataset.labels().len(),
            map.labels().len()
        );
    }
    // Synthetic cities record their generator: queries of another city (same
    // label layout, other geometry) would "localise" in the wrong world.
    let map_generator = &map.provenance()["dataset_generator"];
    let query_generator = &dataset.info().generator;
    {
        let (a, b) = (&map_generator["seed"], &query_generator["seed"]);
        if !a.is_null() && !b.is_null() && a != b {
            bail!(
                "the queries in {} come from a city generated with seed {b}, the map {} from seed {a}: \
                 build the map from the same city's database (gucr map build <city>/database)",
                args.queries.display(),
                args.map.display()
            );
        }
    }
    if !map_generator["config"]["city"].is_null()
        && !query_generator["config"]["city"].is_null()
        && map_generator["config"]["city"] != query_generator["config"]["city"]
    {
        bail!(
            "the queries in {} come from another city layout than the map {}: build the map from \
             the same city's database",
            args.queries.display(),
            args.map.display()
        );
    }
    let cuboid_map = map.provenance()["map_kind"] == "cuboids";
    let cuboids = map.cuboids().unwrap_or(&[]).to_vec();
    if cuboid_map && cuboids.is_empty() {
        bail!(
            "{} says it is a cuboid map but holds no cuboids; rebuild it",
            args.map.display()
        );
    }
    let table = map.instance_table();
    let camera = *dataset.camera();
    let bearings = camera.bearing_table();
    if !(args.noise_m.is_finite() && args.noise_m >= 0.0) {
        bail!(
            "--noise-m must be a distance of 0 or more metres, got {}",
            args.noise_m
        );
    }
    if !(0.0..=1.0).contains(&args.label_error) {
        bail!(
            "--label-error is a fraction of pixels and must lie in [0, 1], got {}",
            args.label_error
        );
    }
    let noise = OracleNoise {
        coord_noise_m: args.noise_m,
        label_error_rate: args.label_error,
    };
    let (ransac, options) = localise_options(args)?;
    fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the output folder {}", args.out.display()))?;

    let n = dataset.len();
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(n as u64)
    };
    progress.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} queries  {per_sec}  {elapsed_precise} (eta {eta})  {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let failures = std::sync::atomic::AtomicUsize::new(0);
    let start = Instant::now();
    let results: Vec<(QueryRecord, SceneCoordAccumulator, Option<Pose>)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let out = one_query(
                &dataset,
                i,
                &map_view(&table, &cuboids, cuboid_map),
                &bearings,
                &noise,
                &options,
                args.seed,
            );
            if !out.0.ok() {
                let k = failures.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress.set_message(format!("{k} failed"));
            }
            progress.inc(1);
            out
        })
        .collect();
    let elapsed = start.elapsed().as_secs_f64();
    progress.finish_and_clear();

    let mut acc = SceneCoordAccumulator::default();
    let mut estimates = Vec::with_capacity(n);
    for (_, a, est) in &results {
        acc.merge(a);
        estimates.push(*est);
    }
    let truth: Vec<Pose> = dataset
        .frames()
        .iter()
        .map(|f| f.camera_from_world)
        .collect();
    let poses = pose_metrics(&estimates, &truth);
    let metrics = MetricsFile::new(
        "oracle",
        args,
        Some(args.queries.display().to_string()),
        poses,
        &acc,
        elapsed,
        Some(noise),
        ransac,
    );
    let records: Vec<&QueryRecord> = results.iter().map(|r| &r.0).collect();
    write_outputs(&args.out, &records, &metrics)
}

/// The pose options of the flags (RANSAC per query, on its thread: queries
/// run in parallel).
pub(super) fn localise_options(args: &LocaliseArgs) -> Result<(RansacOptions, LocaliseOptions)> {
    let ransac = RansacOptions {
        adaptive: !args.paper,
        seed: args.seed,
        // Queries run in parallel; each RANSAC stays on its thread.
        parallel: false,
        ..RansacOptions::default()
    };
    ransac.validate()?;
    let options = LocaliseOptions {
        pose: AbsolutePoseOptions {
            ransac: ransac.clone(),
            ..AbsolutePoseOptions::default()
        },
        max_correspondences: if args.max_correspondences == 0 {
            None
        } else {
            Some(args.max_correspondences)
        },
    };
    Ok((ransac, options))
}

/// Writes poses.jsonl, poses.tum and metrics.json, prints the summary and
/// the failures; exit status 2 when a query failed.
pub(super) fn write_outputs(
    out: &Path,
    records: &[&QueryRecord],
    metrics: &MetricsFile,
) -> Result<Outcome> {
    let mut jsonl = String::new();
    let mut tum = String::from(
        "# gucr estimates, TUM format: index tx ty tz qx qy qz qw (world_from_camera)\n",
    );
    for record in records {
        jsonl.push_str(&serde_json::to_string(record)?);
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
    write_atomic(&out.join("poses.jsonl"), jsonl.as_bytes())?;
    write_atomic(&out.join("poses.tum"), tum.as_bytes())?;
    write_atomic(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(metrics)?.as_bytes(),
    )?;

    print_summary(metrics, out);
    let mut failed = 0;
    for record in records.iter().filter(|r| r.status != "ok") {
        failed += 1;
        eprintln!(
            "  failed: {} ({})",
            record.name,
            record.reason.as_deref().unwrap_or("?")
        );
    }
    Ok(if failed > 0 {
        Outcome::PartialFailure
    } else {
        Outcome::Success
    })
}

/// What a query needs of the map.
struct MapView<'a> {
    table: &'a gucr_core::InstanceTable,
    cuboids: &'a [gucr_core::map::Cuboid],
    cuboid_map: bool,
}

fn map_view<'a>(
    table: &'a gucr_core::InstanceTable,
    cuboids: &'a [gucr_core::map::Cuboid],
    cuboid_map: bool,
) -> MapView<'a> {
    MapView {
        table,
        cuboids,
        cuboid_map,
    }
}

/// Localises query `i`; never fails: errors become a failed record.
fn one_query(
    dataset: &Dataset,
    i: usize,
    map: &MapView<'_>,
    bearings: &gucr_core::camera::BearingTable,
    noise: &OracleNoise,
    options: &LocaliseOptions,
    seed: u64,
) -> (QueryRecord, SceneCoordAccumulator, Option<Pose>) {
    let frame = &dataset.frames()[i];
    let mut record = QueryRecord::new(
        i,
        frame.name.clone(),
        Timing {
            load: Some(0.0),
            predict: Some(0.0),
            ..Timing::default()
        },
    );
    let mut acc = SceneCoordAccumulator::default();
    let t0 = Instant::now();
    let loaded = dataset
        .load_labels(i)
        .and_then(|labels| Ok((labels, dataset.load_scene_coordinates(i)?)));
    let (labels, truth) = match loaded {
        Ok(v) => v,
        Err(err) => {
            record.reason = Some(err.to_string());
            return (record, acc, None);
        }
    };
    record.timing_ms.load = Some(ms(t0));
    let t1 = Instant::now();
    // The targets a network would have been trained on for this map.
    let targets = if map.cuboid_map {
        match cuboid_targets(
            dataset.camera(),
            &frame.camera_from_world,
            &labels.data,
            map.cuboids,
        ) {
            Ok(t) => t.coords,
            Err(err) => {
                record.reason = Some(format!("cuboid targets: {err}"));
                return (record, acc, None);
            }
        }
    } else {
        truth.data.clone()
    };
    let predictions = simulate(
        &labels.data,
        &targets,
        map.table,
        noise,
        seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    record.timing_ms.predict = Some(ms(t1));
    let t2 = Instant::now();
    let localised = localise(
        bearings,
        &predictions.labels,
        &predictions.whitened_xyz,
        None,
        map.table,
        options,
    );
    record.timing_ms.localise = ms(t2);
    match localised {
        Ok(loc) => {
            score_scene_points(&loc.scene_points, &truth.data, &mut acc);
            record.localised(&loc, Some(&frame.camera_from_world));
            (record, acc, Some(loc.result.pose))
        }
        Err(err) => {
            record.reason = Some(err.to_string());
            (record, acc, None)
        }
    }
}

pub(super) fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// Writes a file so that a crash never leaves it half-written.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp: PathBuf = path.with_extension("tmp-partial");
    let mut f =
        fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

fn print_summary(m: &MetricsFile, out: &Path) {
    let f = |v: f64, unit: &str| {
        if v.is_finite() {
            format!("{v:.3} {unit}")
        } else {
            "n/a".to_string()
        }
    };
    println!(
        "localised {} of {} queries ({:.1} queries/s), {} failed",
        m.poses.n_queries - m.poses.n_failed,
        m.poses.n_queries,
        m.queries_per_s,
        m.poses.n_failed
    );
    println!(
        "  scene coordinates ({} pixels): {:.1}% within 0.5 m, {:.1}% within 1 m, {:.1}% within 3 m, mean {} of those within 3 m",
        m.scene.n_pixels,
        m.scene.pct_within_0_5m,
        m.scene.pct_within_1m,
        m.scene.pct_within_3m,
        f(m.scene.mean_dist_within_3m, "m")
    );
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
    println!(
        "  wrote {}/poses.jsonl, poses.tum, metrics.json",
        out.display()
    );
}
