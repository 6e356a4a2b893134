//! `gucr eval RESULTS`: the metrics of an existing results folder,
//! recomputed from its `poses.jsonl` (poses and per-query scene-coordinate
//! counts) against a ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use gucr_core::dataset::Dataset;

use super::{Outcome, plot};
use gucr_core::results::curves::TrainingAxis;
use gucr_core::results::{
    METRICS_JSON, MetricsFile, POSES_JSONL, QueryInfo, RUN_JSON, Results, RunManifest,
    compute_metrics, median_stages, read_records, write_atomic,
};

use crate::outputs::print_summary;

/// `gucr eval`: metrics from existing outputs.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The results folder of `gucr localise` (poses.jsonl, run.json).
    pub results: PathBuf,
    /// The ground truth: a dataset folder or its poses.json (default: the
    /// one the batch used, when its queries were a dataset folder).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// The map the results should come from (checked against run.json).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Where to write the metrics (default: RESULTS/metrics.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also draw the plots of `gucr plot` (pixels within a distance,
    /// sorted position and rotation errors against this ground truth) into
    /// this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

/// Runs `gucr eval`.
#[allow(
    clippy::too_many_lines,
    reason = "the command's steps in the order of its output (read, match, score, write, print)"
)]
pub fn run(args: &EvalArgs) -> Result<Outcome> {
    let dir = &args.results;
    let manifest = RunManifest::read(dir)?;
    let jsonl = dir.join(POSES_JSONL);
    let records = read_records(&jsonl, false)?;
    let n = manifest.query_names.len();
    let mut present = vec![false; n];
    for r in &records {
        match manifest.query_names.get(r.index) {
            Some(name) if *name == r.name => present[r.index] = true,
            _ => bail!(
                "{} holds query {} ({:?}), which is not query {} of the batch in {}: the file comes \
                 from another run; localise again",
                jsonl.display(),
                r.index,
                r.name,
                r.index,
                dir.join(RUN_JSON).display()
            ),
        }
    }
    let missing: Vec<&str> = present
        .iter()
        .zip(&manifest.query_names)
        .filter(|(p, _)| !**p)
        .map(|(_, name)| name.as_str())
        .collect();
    if !missing.is_empty() {
        bail!(
            "{} misses {} of the batch's {n} queries (first: {}): the batch was interrupted; finish it \
             with `gucr localise --resume` and the same arguments",
            jsonl.display(),
            missing.len(),
            missing[0]
        );
    }
    if let Some(map) = &args.map {
        let crc = RunManifest::file_crc32(map)?;
        if crc != manifest.map_crc32 {
            bail!(
                "{} was localised against another map ({}) than {}: evaluate it with that map, or \
                 localise again",
                dir.display(),
                manifest.map,
                map.display()
            );
        }
    }
    let gt_path = match &args.gt {
        Some(g) if g.is_file() => g.parent().map(PathBuf::from).unwrap_or_default(),
        Some(g) => g.clone(),
        None => match manifest.options.get("gt").and_then(|g| g.as_str()) {
            Some(g) => PathBuf::from(g),
            None => PathBuf::from(&manifest.queries),
        },
    };
    let gt = Dataset::open(&gt_path).with_context(|| {
        format!(
            "the ground truth {} is not a dataset folder; pass --gt DATASET",
            gt_path.display()
        )
    })?;
    if let (Some(a), Some(b)) = (&manifest.map_city_seed, gt.info().generator.get("seed"))
        && !a.is_null()
        && !b.is_null()
        && a != b
    {
        bail!(
            "{} comes from a map of the city with seed {a}, the ground truth {} from the city with seed {b}: \
             results from another map; pass the ground truth of the map's city",
            dir.display(),
            gt_path.display()
        );
    }
    let mut infos = Vec::with_capacity(n);
    for name in &manifest.query_names {
        let Some(i) = gt.index_of(name) else {
            bail!(
                "the ground truth {} has no frame {name:?} of the results in {}: pass the dataset the \
                 queries came from",
                gt_path.display(),
                dir.display()
            );
        };
        infos.push(QueryInfo {
            image: None,
            truth: Some(gt.frames()[i].camera_from_world),
        });
    }
    let mut records = records;
    records.sort_by_key(|r| r.index);
    let (poses, scene) = compute_metrics(&records, &infos);
    let metrics_path = args.out.clone().unwrap_or_else(|| dir.join(METRICS_JSON));
    // The rate is a property of the run, not of the evaluation: keep it.
    let old: Option<serde_json::Value> = std::fs::read_to_string(dir.join(METRICS_JSON))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let queries_per_s = old
        .as_ref()
        .and_then(|m| m.get("queries_per_s"))
        .and_then(serde_json::Value::as_f64);
    let metrics = MetricsFile {
        mode: manifest.mode.clone(),
        map: manifest.map.clone(),
        queries: manifest.queries.clone(),
        ground_truth: Some(gt_path.display().to_string()),
        poses,
        scene,
        dist_hist_5cm: gucr_core::results::pooled_histogram(&records),
        queries_per_s,
        median_stage_ms: median_stages(&records),
        non_inference_pct_of_inference: old
            .as_ref()
            .and_then(|m| m.get("non_inference_pct_of_inference"))
            .and_then(serde_json::Value::as_f64),
        oracle_noise: old.as_ref().and_then(|m| m.get("oracle_noise")).cloned(),
        ransac: old
            .as_ref()
            .and_then(|m| m.get("ransac"))
            .and_then(|r| serde_json::from_value(r.clone()).ok()),
        label_align: gucr_core::results::LabelAlignSummary::of(&records),
    };
    write_atomic(
        &metrics_path,
        serde_json::to_string_pretty(&metrics)?.as_bytes(),
    )?;
    print_summary(&metrics);
    println!("  wrote {}", metrics_path.display());
    match &args.plots {
        None => Ok(Outcome::Success),
        Some(out) => plot::write_plots(
            &[plot::Method {
                label: plot::default_label(Some(dir.as_path()), 0),
                results: Some(Results {
                    dir: dir.clone(),
                    manifest: Some(manifest),
                    records,
                    metrics: None,
                }),
                log: None,
            }],
            Some(&plot::GroundTruth {
                path: gt_path,
                dataset: gt,
            }),
            &plot::PlotOptions {
                out: out.clone(),
                size: plot::DEFAULT_SIZE,
                log_x: TrainingAxis::Minutes,
            },
        ),
    }
}
