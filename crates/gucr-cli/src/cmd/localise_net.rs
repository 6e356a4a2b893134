//! `gucr localise` with the map's network: every query image through
//! [`localise_image`] (decode, resize, ONNX Runtime, post-processing,
//! unwhitening and the pose engine), in parallel across queries, one
//! [`Network`] session per worker thread.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use gucr_core::dataset::{Dataset, SceneCoordinateImage};
use gucr_core::localise::LocaliseOptions;
use gucr_core::map::GMap;
use gucr_core::metrics::{PoseMetrics, SceneCoordAccumulator, pose_metrics};
use gucr_core::model::pipeline::{ImageInput, ImageLocaliseOptions, localise_image};
use gucr_core::model::{Network, NetworkOptions, read_image};
use gucr_core::oracle::score_scene_points;
use gucr_core::{Camera, InstanceTable, Pose};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::Outcome;
use super::localise::{MetricsFile, QueryRecord, Timing, localise_options, ms, write_outputs};
use crate::cli::LocaliseArgs;

/// One query image.
struct Query {
    name: String,
    path: PathBuf,
    /// The query's camera at its image size (`None`: the map's camera,
    /// resized to the image).
    camera: Option<Camera>,
    /// The ground truth: its dataset and frame index there.
    truth: Option<usize>,
}

/// The queries and where their ground truth is.
struct Queries {
    queries: Vec<Query>,
    truth: Option<(String, Dataset)>,
}

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

fn open_queries(dir: &Path, gt: Option<&Path>) -> Result<Queries> {
    let dataset = if dir.join("dataset.json").exists() {
        Some(Dataset::open(dir)?)
    } else {
        None
    };
    let mut queries = Vec::new();
    if let Some(d) = &dataset {
        for i in 0..d.len() {
            queries.push(Query {
                name: d.frames()[i].name.clone(),
                path: d.rgb_path(i),
                camera: Some(*d.camera()),
                truth: None,
            });
        }
    } else {
        let entries = std::fs::read_dir(dir).with_context(|| {
            format!(
                "cannot read the query folder {}; pass a folder of PNG/JPEG images or a dataset folder",
                dir.display()
            )
        })?;
        for entry in entries {
            let path = entry
                .with_context(|| format!("cannot list {}", dir.display()))?
                .path();
            let ext = path
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if path.is_file() && ext.is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str())) {
                let name = path
                    .file_stem()
                    .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                queries.push(Query {
                    name,
                    path,
                    camera: None,
                    truth: None,
                });
            }
        }
        queries.sort_by(|a, b| a.path.cmp(&b.path));
        if queries.is_empty() {
            bail!(
                "{} holds no .png, .jpg or .jpeg image and is not a dataset folder (no dataset.json)",
                dir.display()
            );
        }
    }
    let truth = match (gt, dataset) {
        (Some(gt), _) => Some((gt.display().to_string(), Dataset::open(gt)?)),
        (None, Some(d)) => Some((dir.display().to_string(), d)),
        (None, None) => None,
    };
    if let Some((_, d)) = &truth {
        for q in &mut queries {
            q.truth = d.index_of(&q.name);
        }
    }
    Ok(Queries { queries, truth })
}

/// The truth at the output grid: the truth pixel under each output pixel's
/// centre (the output sees the image's field of view at `input / stride`).
fn truth_at_output(truth: &SceneCoordinateImage, width: u32, height: u32) -> Vec<[f32; 3]> {
    let (tw, th) = (u64::from(truth.width), u64::from(truth.height));
    let (w, h) = (u64::from(width), u64::from(height));
    let mut out = Vec::with_capacity((w * h) as usize);
    for row in 0..h {
        let r = ((2 * row + 1) * th / (2 * h)).min(th - 1);
        for col in 0..w {
            let c = ((2 * col + 1) * tw / (2 * w)).min(tw - 1);
            out.push(truth.data[(r * tw + c) as usize]);
        }
    }
    out
}

/// What one query needs besides itself.
struct Shared<'a> {
    map_camera: &'a Camera,
    table: &'a InstanceTable,
    truth: Option<&'a Dataset>,
    options: &'a ImageLocaliseOptions,
}

fn one_query(
    network: &mut Network,
    index: usize,
    query: &Query,
    cx: &Shared<'_>,
) -> (QueryRecord, SceneCoordAccumulator, Option<Pose>) {
    let mut record = QueryRecord::new(
        index,
        query.name.clone(),
        Timing {
            decode: Some(0.0),
            resize: Some(0.0),
            inference: Some(0.0),
            postprocess: Some(0.0),
            ..Timing::default()
        },
    );
    let mut acc = SceneCoordAccumulator::default();
    let started = Instant::now();
    let image = match read_image(&query.path) {
        Ok(image) => image,
        Err(e) => {
            record.fail(e.to_string());
            return (record, acc, None);
        }
    };
    let decode = ms(started);
    let camera = query
        .camera
        .unwrap_or_else(|| cx.map_camera.resized(image.width(), image.height()));
    let out = localise_image(
        network,
        ImageInput::Decoded(&image),
        Some(&camera),
        cx.table,
        cx.options,
    );
    let out = match out {
        Ok(out) => out,
        Err(e) => {
            record.timing_ms.decode = Some(decode);
            record.fail(format!("{}: {e}", query.path.display()));
            return (record, acc, None);
        }
    };
    let t = out.timings;
    record.timing_ms = Timing {
        decode: Some(decode),
        resize: Some(t.resize_secs * 1e3),
        inference: Some(t.inference_secs * 1e3),
        postprocess: Some(t.postprocess_secs * 1e3),
        localise: t.localise_secs * 1e3,
        ..Timing::default()
    };
    let truth = cx.truth.zip(query.truth);
    match &out.localised {
        Ok(loc) => {
            let gt = truth.map(|(d, i)| d.frames()[i].camera_from_world);
            record.localised(loc, gt.as_ref());
            if let Some((d, i)) = truth
                && d.depth_path(i).exists()
            {
                match d.load_scene_coordinates(i) {
                    Ok(xyz) => {
                        let (w, h) = (out.output_camera.width(), out.output_camera.height());
                        score_scene_points(
                            &loc.scene_points,
                            &truth_at_output(&xyz, w, h),
                            &mut acc,
                        );
                    }
                    Err(e) => record.fail(format!("ground-truth depth: {e}")),
                }
            }
            let pose = record.ok().then_some(loc.result.pose);
            (record, acc, pose)
        }
        Err(e) => {
            record.fail(e.to_string());
            (record, acc, None)
        }
    }
}

/// Runs `gucr localise` without `--oracle`.
pub(super) fn run(args: &LocaliseArgs) -> Result<Outcome> {
    let map = GMap::open(&args.map)?;
    let (Some(onnx), Some(contract)) = (map.network_onnx(), map.network_contract()) else {
        bail!(
            "{} holds no network; add the trained one with `gucr map add-network {} --onnx model.onnx \
             --contract contract.json --out WITH_NETWORK.gmap` and localise against that map, \
             or check the map without a network with `gucr localise --oracle`",
            args.map.display(),
            args.map.display()
        );
    };
    let Queries { queries, truth } = open_queries(&args.queries, args.gt.as_deref())?;
    if let Some((name, d)) = &truth
        && d.labels() != map.labels()
    {
        bail!(
            "the ground truth in {name} uses another label table than the map {} ({} labels against {}): \
             it belongs to another city; localise queries of the map's city",
            args.map.display(),
            d.labels().len(),
            map.labels().len()
        );
    }
    let (ransac, localise) = localise_options(args)?;
    let options = ImageLocaliseOptions {
        localise: LocaliseOptions { ..localise },
        min_probability: args.min_probability,
    };
    let workers = if args.networks == 0 {
        rayon::current_num_threads()
    } else {
        args.networks
    }
    .min(queries.len())
    .max(1);
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let intra_threads = if args.intra_threads == 0 {
        (cores / workers).max(1)
    } else {
        args.intra_threads
    };
    let source = args.map.display().to_string();
    let networks = (0..workers)
        .map(|_| {
            Network::from_bytes(
                onnx,
                &source,
                contract.clone(),
                &NetworkOptions { intra_threads },
            )
            .map(Mutex::new)
        })
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("loading the network of {}", args.map.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .build()
        .context("cannot start the worker threads")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the output folder {}", args.out.display()))?;

    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(queries.len() as u64)
    };
    progress.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} queries  {per_sec}  {elapsed_precise} (eta {eta})  {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let table = map.instance_table();
    let cx = Shared {
        map_camera: map.camera(),
        table: &table,
        truth: truth.as_ref().map(|(_, d)| d),
        options: &options,
    };
    let failures = AtomicUsize::new(0);
    let start = Instant::now();
    let results: Vec<_> = pool.install(|| {
        queries
            .par_iter()
            .enumerate()
            .map(|(i, q)| {
                let slot = rayon::current_thread_index().unwrap_or(0) % networks.len();
                // One network per worker thread: the lock is never contended.
                let mut network = networks[slot]
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                let out = one_query(&mut network, i, q, &cx);
                if !out.0.ok() {
                    let k = failures.fetch_add(1, Ordering::Relaxed) + 1;
                    progress.set_message(format!("{k} failed"));
                }
                progress.inc(1);
                out
            })
            .collect()
    });
    let elapsed = start.elapsed().as_secs_f64();
    progress.finish_and_clear();

    let mut acc = SceneCoordAccumulator::default();
    let (mut estimates, mut gts) = (Vec::new(), Vec::new());
    for ((_, a, est), q) in results.iter().zip(&queries) {
        acc.merge(a);
        if let (Some((_, d)), Some(i)) = (&truth, q.truth) {
            estimates.push(*est);
            gts.push(d.frames()[i].camera_from_world);
        }
    }
    let n_failed = results.iter().filter(|r| !r.0.ok()).count();
    let poses = if gts.is_empty() {
        PoseMetrics {
            n_queries: results.len(),
            n_failed,
            median_position_error_m: f64::NAN,
            median_rotation_error_deg: f64::NAN,
            p95_position_error_m: f64::NAN,
            p95_rotation_error_deg: f64::NAN,
        }
    } else {
        PoseMetrics {
            n_queries: results.len(),
            n_failed,
            ..pose_metrics(&estimates, &gts)
        }
    };
    let metrics = MetricsFile::new(
        "network",
        args,
        truth.as_ref().map(|(name, _)| name.clone()),
        poses,
        &acc,
        elapsed,
        None,
        ransac,
    );
    let records: Vec<&QueryRecord> = results.iter().map(|r| &r.0).collect();
    write_outputs(&args.out, &records, &metrics)
}
