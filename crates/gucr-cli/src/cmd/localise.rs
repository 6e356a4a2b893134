//! `gucr localise`: batch localisation of a query set against a map.
//!
//! With `--oracle`, the per-pixel predictions are the queries' ground truth
//! (labels and the map's training targets, whitened with the map's
//! statistics) with optional coordinate noise and label errors: the whole
//! pipeline after the network, checked on data where the answer is known.
//!
//! Both modes share the results folder of [`crate::results`]: a journal
//! appended per finished query (so `--resume` continues an interrupted
//! batch), and summary files written atomically at the end.

use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use gucr_core::Camera;
use gucr_core::dataset::Dataset;
use gucr_core::label_align::{LabelAlignOptions, refine_localised};
use gucr_core::localise::{LocaliseOptions, Localised, localise};
use gucr_core::map::{GMap, cuboid_targets};
use gucr_core::metrics::SceneCoordAccumulator;
use gucr_core::oracle::{OracleNoise, at_output_resolution, score_scene_points, simulate};
use gucr_core::pose::{AbsolutePoseOptions, RansacOptions};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::Outcome;
use crate::cli::LocaliseArgs;
use crate::results::{
    Extras, Journal, LabelAlignSummary, MetricsFile, POINTS_PLY, QueryInfo, QueryPoints,
    QueryRecord, RunManifest, Timing, compute_metrics, finalise, median_stages,
};

/// The pose refinement after RANSAC offered on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RefineArg {
    /// Align the predicted building boundaries with the map's cuboids
    /// (`gucr_core::label_align`).
    Labels,
    /// RANSAC's pose as it is.
    None,
}

/// The pose refinement of a run: `--refine`, else the map's default.
pub(super) fn refine_options(args: &LocaliseArgs, map: &GMap) -> Result<Option<LabelAlignOptions>> {
    let from_map = map.label_align_options()?;
    let options = match args.refine {
        Some(RefineArg::None) => None,
        Some(RefineArg::Labels) => Some(from_map.unwrap_or_default()),
        None => from_map,
    };
    if options.is_some() && map.cuboids().is_none_or(<[_]>::is_empty) {
        bail!(
            "--refine labels aligns the labels with the map's cuboids, and {} holds none: rebuild \
             it with `gucr map build`, or pass --refine none",
            args.map.display()
        );
    }
    Ok(options)
}

/// Refines a localised query with the labels when asked, recording the
/// report and the time in `record`; a refinement error is recorded too and
/// keeps RANSAC's pose.
pub(super) fn refine_query(
    loc: &mut Localised,
    record: &mut QueryRecord,
    camera: &Camera,
    labels: &[gucr_core::LabelId],
    cuboids: &[gucr_core::map::Cuboid],
    options: Option<&LabelAlignOptions>,
) {
    let Some(options) = options else {
        return;
    };
    let started = Instant::now();
    let ransac = loc.result.pose;
    match refine_localised(loc, camera, labels, cuboids, options) {
        Ok(report) => record.label_align = Some(report),
        Err(e) => {
            loc.result.pose = ransac;
            record.label_align_error = Some(e.to_string());
        }
    }
    record.timing_ms.refine = Some(ms(started));
}

/// The output folder (required for a batch).
pub(super) fn out_dir(args: &LocaliseArgs) -> Result<&Path> {
    args.out.as_deref().with_context(|| {
        format!(
            "{} is a folder: localising a batch needs --out DIR for poses.jsonl, poses.tum and metrics.json",
            args.queries.display()
        )
    })
}

/// Where `--points`, `--no-points` and `--mcap` send the optional outputs.
pub(super) fn extras(args: &LocaliseArgs, out: &Path) -> Extras {
    let points = match &args.points {
        _ if args.no_points => None,
        Some(p) if p.as_os_str() == "none" => None,
        Some(p) => Some(p.clone()),
        None => Some(out.join(POINTS_PLY)),
    };
    Extras {
        points,
        mcap: args.mcap.clone(),
    }
}

/// The progress bar of a batch of `n` queries.
pub(super) fn progress_bar(n: usize, quiet: bool) -> ProgressBar {
    let progress = if quiet {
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
    progress
}

/// The run manifest of a batch.
pub(super) fn manifest(
    mode: &str,
    args: &LocaliseArgs,
    map: &GMap,
    query_names: Vec<String>,
    options: serde_json::Value,
) -> Result<RunManifest> {
    let mut options = options;
    options["seed"] = args.seed.into();
    options["paper"] = args.paper.into();
    // The pose engine's options as run (map defaults and flags): RANSAC
    // incl. the solver, and whether LM refinement is on.
    let (_, pose) = localise_options(args, map)?;
    options["pose"] = serde_json::to_value(&pose.pose)?;
    // The refinement after RANSAC as run (null: none).
    options["refine"] = serde_json::to_value(refine_options(args, map)?)?;
    options["max_correspondences"] = args.max_correspondences.into();
    options["points_per_query"] = args.points_per_query.into();
    Ok(RunManifest {
        mode: mode.into(),
        map: args.map.display().to_string(),
        map_crc32: RunManifest::file_crc32(&args.map)?,
        map_city_seed: map.provenance()["dataset_generator"].get("seed").cloned(),
        queries: args.queries.display().to_string(),
        query_names,
        options,
    })
}

/// A batch in progress: the journal, the records done and the progress bar.
pub(super) struct Batch {
    journal: Mutex<Journal>,
    records: Mutex<Vec<QueryRecord>>,
    failures: AtomicUsize,
    progress: ProgressBar,
    error: Mutex<Option<anyhow::Error>>,
    /// Queries still to do, in order.
    pub(super) todo: Vec<usize>,
    started: Instant,
}

impl Batch {
    /// Opens the journal (resuming when asked) for `n` queries.
    pub(super) fn start(out: &Path, manifest: &RunManifest, args: &LocaliseArgs) -> Result<Self> {
        let n = manifest.query_names.len();
        let (journal, done) = Journal::open(out, manifest, args.resume)?;
        let have: std::collections::HashSet<usize> = done.iter().map(|r| r.index).collect();
        let todo: Vec<usize> = (0..n).filter(|i| !have.contains(i)).collect();
        if args.resume && !done.is_empty() {
            eprintln!(
                "resuming: {} of {n} queries already done in {}, {} to go",
                done.len(),
                out.display(),
                todo.len()
            );
        }
        let failures = done.iter().filter(|r| !r.ok()).count();
        let progress = progress_bar(n, args.quiet);
        progress.set_position(done.len() as u64);
        Ok(Self {
            journal: Mutex::new(journal),
            records: Mutex::new(done),
            failures: AtomicUsize::new(failures),
            progress,
            error: Mutex::new(None),
            todo,
            started: Instant::now(),
        })
    }

    /// Records one finished query (any thread).
    pub(super) fn finish_query(&self, record: &QueryRecord, points: &QueryPoints) {
        if !record.ok() {
            let k = self.failures.fetch_add(1, Ordering::Relaxed) + 1;
            self.progress.set_message(format!("{k} failed"));
        }
        let appended = self
            .journal
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .append(record, points);
        match appended {
            Ok(read_back) => self
                .records
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push(read_back),
            Err(e) => {
                self.error
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .get_or_insert(e);
            }
        }
        self.progress.inc(1);
    }

    /// Whether writing the journal failed (stop early).
    pub(super) fn failed(&self) -> bool {
        self.error
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .is_some()
    }

    /// Ends the batch: the records (all of them) and this session's query rate.
    pub(super) fn end(self) -> Result<(Vec<QueryRecord>, Option<f64>)> {
        let elapsed = self.started.elapsed().as_secs_f64();
        self.progress.finish_and_clear();
        if let Some(e) = self
            .error
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
        {
            return Err(e);
        }
        let rate = (!self.todo.is_empty()).then(|| self.todo.len() as f64 / elapsed.max(1e-9));
        let records = self
            .records
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Ok((records, rate))
    }
}

/// Writes the summary files of a finished batch; the exit outcome.
#[allow(clippy::too_many_arguments)] // the file's parts, each named
pub(super) fn conclude(
    mode: &str,
    args: &LocaliseArgs,
    out: &Path,
    records: Vec<QueryRecord>,
    rate: Option<f64>,
    infos: &[QueryInfo],
    ground_truth: Option<String>,
    oracle_noise: Option<serde_json::Value>,
    ransac: RansacOptions,
    sessions: Option<usize>,
) -> Result<Outcome> {
    let (poses, scene) = compute_metrics(&records, infos);
    let median_stage_ms = median_stages(&records);
    let non_inference_pct_of_inference = sessions
        .zip(rate)
        .zip(median_stage_ms.get("inference"))
        .filter(|&(_, &inference)| inference > 0.0)
        .map(|((sessions, rate), &inference)| {
            100.0 * (1e3 * sessions as f64 / rate / inference - 1.0)
        });
    let metrics = MetricsFile {
        mode: mode.into(),
        map: args.map.display().to_string(),
        queries: args.queries.display().to_string(),
        ground_truth,
        poses,
        scene,
        queries_per_s: rate,
        median_stage_ms,
        non_inference_pct_of_inference,
        oracle_noise,
        ransac: Some(ransac),
        label_align: LabelAlignSummary::of(&records),
    };
    let failed = finalise(out, records, infos, &metrics, &extras(args, out))?;
    Ok(if failed {
        Outcome::PartialFailure
    } else {
        Outcome::Success
    })
}

/// Runs `gucr localise`.
pub fn run(args: &LocaliseArgs) -> Result<Outcome> {
    if args.queries.is_file() {
        return super::localise_net::run_single(args);
    }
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
    let stride = args.output_stride;
    if stride == 0 || camera.width() % stride != 0 || camera.height() % stride != 0 {
        bail!(
            "--output-stride must be 1 or more and divide the queries' size {}x{}, got {stride}",
            camera.width(),
            camera.height()
        );
    }
    let output_camera = camera.resized(camera.width() / stride, camera.height() / stride);
    let bearings = output_camera.bearing_table();
    for (flag, v) in [("--noise-m", args.noise_m), ("--shift-m", args.shift_m)] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{flag} must be a distance of 0 or more metres, got {v}");
        }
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
        building_shift_m: args.shift_m,
    };
    let (ransac, options) = localise_options(args, &map)?;
    let refine = refine_options(args, &map)?;
    let out = out_dir(args)?;
    let names: Vec<String> = dataset.frames().iter().map(|f| f.name.clone()).collect();
    let manifest = manifest(
        "oracle",
        args,
        &map,
        names,
        serde_json::json!({
            "noise_m": args.noise_m,
            "label_error": args.label_error,
            "shift_m": args.shift_m,
            "output_stride": stride,
        }),
    )?;
    let infos: Vec<QueryInfo> = (0..dataset.len())
        .map(|i| QueryInfo {
            image: Some(dataset.rgb_path(i)),
            truth: Some(dataset.frames()[i].camera_from_world),
        })
        .collect();
    let batch = Batch::start(out, &manifest, args)?;
    let view = MapView {
        table: &table,
        cuboids: &cuboids,
        cuboid_map,
        refine: refine.as_ref(),
        output_camera,
        stride,
    };
    batch.todo.par_iter().for_each(|&i| {
        if batch.failed() {
            return;
        }
        let (record, points) = one_query(
            &dataset,
            i,
            &view,
            &bearings,
            &noise,
            &options,
            args.seed,
            args.points_per_query,
        );
        batch.finish_query(&record, &points);
    });
    let (records, rate) = batch.end()?;
    conclude(
        "oracle",
        args,
        out,
        records,
        rate,
        &infos,
        Some(args.queries.display().to_string()),
        Some(serde_json::to_value(noise)?),
        ransac,
        None,
    )
}

/// The pose options: the map's RANSAC defaults, overridden by the flags
/// (RANSAC per query, on its thread: queries run in parallel).
pub(super) fn localise_options(
    args: &LocaliseArgs,
    map: &GMap,
) -> Result<(RansacOptions, LocaliseOptions)> {
    let mut ransac = map.ransac_options()?;
    // --paper: the paper's whole pipeline; the map keeps only its minimum
    // support (a localisation criterion, not part of the estimator).
    let paper = args.paper.then(AbsolutePoseOptions::paper);
    if let Some(paper) = &paper {
        ransac = RansacOptions {
            min_inliers: ransac.min_inliers,
            ..paper.ransac.clone()
        };
    }
    super::map::RansacChange {
        threshold_deg: args.threshold_deg,
        max_iterations: args.max_iterations,
        min_inliers: args.min_inliers,
        solver: args.solver.map(Into::into),
    }
    .apply(&mut ransac);
    ransac.seed = args.seed;
    // Queries run in parallel; each RANSAC stays on its thread.
    ransac.parallel = false;
    ransac
        .validate()
        .context("in the RANSAC options (--threshold-deg, --max-iterations, --min-inliers)")?;
    let options = LocaliseOptions {
        pose: AbsolutePoseOptions {
            ransac: ransac.clone(),
            ..paper.unwrap_or_default()
        },
        max_correspondences: if args.max_correspondences == 0 {
            None
        } else {
            Some(args.max_correspondences)
        },
    };
    Ok((ransac, options))
}

/// What a query needs of the map and the run.
struct MapView<'a> {
    table: &'a gucr_core::InstanceTable,
    cuboids: &'a [gucr_core::map::Cuboid],
    cuboid_map: bool,
    /// The refinement after RANSAC, if any.
    refine: Option<&'a LabelAlignOptions>,
    /// The grid of the predictions (the queries' camera over `stride`).
    output_camera: Camera,
    stride: u32,
}

/// Localises query `i`; never fails: errors become a failed record.
#[allow(clippy::too_many_arguments)] // the query's inputs, each named
fn one_query(
    dataset: &Dataset,
    i: usize,
    map: &MapView<'_>,
    bearings: &gucr_core::camera::BearingTable,
    noise: &OracleNoise,
    options: &LocaliseOptions,
    seed: u64,
    points_per_query: usize,
) -> (QueryRecord, QueryPoints) {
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
    let t0 = Instant::now();
    let loaded = dataset
        .load_labels(i)
        .and_then(|labels| Ok((labels, dataset.load_scene_coordinates(i)?)));
    let (labels, truth) = match loaded {
        Ok(v) => v,
        Err(err) => {
            record.fail(err.to_string());
            return (record, QueryPoints::default());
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
                record.fail(format!("cuboid targets: {err}"));
                return (record, QueryPoints::default());
            }
        }
    } else {
        truth.data.clone()
    };
    // At the network's output resolution when asked: labels, targets and
    // the truth the pixel metrics compare with, all on the output grid.
    let (labels, targets, truth) = if map.stride > 1 {
        let (w, h) = (dataset.camera().width(), dataset.camera().height());
        let down = |xyz: &[[f32; 3]]| at_output_resolution(&labels.data, xyz, w, h, map.stride);
        match down(&targets).and_then(|(l, t)| Ok((l, t, down(&truth.data)?.1))) {
            Ok(v) => v,
            Err(err) => {
                record.fail(format!("output resolution: {err}"));
                return (record, QueryPoints::default());
            }
        }
    } else {
        (labels.data, targets, truth.data)
    };
    let predictions = simulate(
        &labels,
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
        Ok(mut loc) => {
            refine_query(
                &mut loc,
                &mut record,
                &map.output_camera,
                &predictions.labels,
                map.cuboids,
                map.refine,
            );
            let t3 = Instant::now();
            // The pixel metrics score the predictions, never the pose.
            let mut acc = SceneCoordAccumulator::default();
            score_scene_points(&loc.scene_points, &truth, &mut acc);
            record.localised(&loc, Some(&frame.camera_from_world));
            record.scene_coordinates = Some(acc.counts());
            let points = QueryPoints::select(&loc, Some(&truth), points_per_query);
            record.n_points = points.len();
            record.timing_ms.output = Some(ms(t3));
            (record, points)
        }
        Err(err) => {
            record.fail(err.to_string());
            (record, QueryPoints::default())
        }
    }
}

pub(super) fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
