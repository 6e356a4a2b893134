//! The scaffolding both modes of a batch share: the output folder, the run
//! manifest, the journal and progress bar ([`Batch`]), the pose options
//! from the map and the flags, and the summary files at the end
//! ([`conclude`]).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use gucr_core::Camera;
use gucr_core::label_align::{LabelAlignOptions, refine_localised};
use gucr_core::localise::{LocaliseOptions, Localised};
use gucr_core::map::GMap;
use gucr_core::model::MapLocaliser;
use gucr_core::pose::{AbsolutePoseOptions, RansacOptions};
use gucr_core::results::{
    Journal, LabelAlignSummary, MetricsFile, POINTS_PLY, QueryInfo, QueryPoints, QueryRecord,
    RUN_JSON, RunManifest, compute_metrics, median_stages,
};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::LocaliseArgs;
use crate::cmd::Outcome;
use crate::outputs::{Extras, finalise};

/// The output folder of a batch: `--out`, else [`default_out`]. The
/// default folder is refused when it holds an older run, unless `--resume`
/// (continue it) or `--overwrite` (replace it) says what to do; an explicit
/// `--out` is replaced by a fresh run, as scripts expect.
pub(super) fn out_dir(args: &LocaliseArgs) -> Result<PathBuf> {
    if let Some(out) = &args.out {
        return Ok(out.clone());
    }
    let out = default_out(&args.queries, &args.map)?;
    if out.join(RUN_JSON).exists() && !args.resume && !args.overwrite {
        bail!(
            "{} holds an older run of these queries with this map: pass --resume to continue it, \
             --overwrite to replace it, or --out DIR for another folder",
            out.display()
        );
    }
    if !args.quiet {
        eprintln!(
            "results: {} (--out DIR to choose another folder)",
            out.display()
        );
    }
    Ok(out)
}

/// The default output folder of `gucr localise --map MAP QUERIES`:
/// `gucr-<queries>-<map>` in the current directory, or beside the query
/// folder when the current directory lies inside it (results never go
/// inside the queries, where they would be taken for query images).
pub(super) fn default_out(queries: &Path, map: &Path) -> Result<PathBuf> {
    let queries_abs = queries
        .canonicalize()
        .with_context(|| format!("cannot open the query folder {}", queries.display()))?;
    let name_of = |p: &Path| {
        p.file_stem().map_or_else(
            || "queries".to_owned(),
            |s| s.to_string_lossy().into_owned(),
        )
    };
    let map_abs = map.canonicalize().unwrap_or_else(|_| map.to_path_buf());
    let name = format!("gucr-{}-{}", name_of(&queries_abs), name_of(&map_abs));
    let cwd = std::env::current_dir().context("cannot read the current directory")?;
    let cwd_abs = cwd.canonicalize().unwrap_or(cwd);
    if cwd_abs.starts_with(&queries_abs) {
        let parent = queries_abs.parent().unwrap_or(&queries_abs);
        return Ok(parent.join(name));
    }
    Ok(PathBuf::from(name))
}

/// The pose refinement of a run: `--refine`, else the map's default
/// (`ransac.label_align`); `None`: RANSAC's pose as it is.
pub(super) fn refine_options(args: &LocaliseArgs, map: &GMap) -> Result<Option<LabelAlignOptions>> {
    Ok(MapLocaliser::refine_options(
        map,
        args.refine.map(Into::into),
    )?)
}

/// Refines a localised query with the labels when asked (the oracle's
/// path; the network's goes through [`MapLocaliser::refine_localisation`]),
/// recording the report and the time in `record`; a refinement error is
/// recorded too and keeps RANSAC's pose.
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
    let refined = refine_localised(loc, camera, labels, cuboids, options);
    if refined.is_err() {
        loc.result.pose = ransac;
    }
    record_refinement(record, refined, started);
}

/// Records a refinement's outcome (report or error) and its time since
/// `started` in `record`.
pub(super) fn record_refinement(
    record: &mut QueryRecord,
    refined: Result<gucr_core::label_align::LabelAlignReport, gucr_core::error::GeometryError>,
    started: Instant,
) {
    match refined {
        Ok(report) => record.label_align = Some(report),
        Err(e) => record.label_align_error = Some(e.to_string()),
    }
    record.timing_ms.refine = Some(ms(started));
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
                    .get_or_insert(e.into());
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
        let synced = self
            .journal
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .sync();
        if let Some(e) = self
            .error
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
        {
            return Err(e);
        }
        synced?;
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
        dist_hist_5cm: gucr_core::results::pooled_histogram(&records),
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
    crate::cmd::map::RansacChange {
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
        min_consensus_over_chance: args.min_consensus_over_chance,
    };
    if !(args.min_consensus_over_chance.is_finite() && args.min_consensus_over_chance >= 0.0) {
        anyhow::bail!(
            "--min-consensus-over-chance {}: must be 0 (off) or a positive ratio such as 2",
            args.min_consensus_over_chance
        );
    }
    Ok((ransac, options))
}

/// Milliseconds since `since`.
pub(super) fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
