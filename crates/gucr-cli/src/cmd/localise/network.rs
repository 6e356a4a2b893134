//! `gucr localise` with the map's network, as a pipeline: decode and
//! pre-processing of queries on a pool of threads, [`Network`] inference on
//! one thread per session, unwhitening, RANSAC and scoring on another pool,
//! with bounded queues between the stages (see [`run_pipeline`]). A single
//! image goes through [`MapLocaliser::localise`] and its pose is printed.
//!
//! Every output layout of the network contract runs: the coordinate layouts
//! give correspondences to RANSAC as L5 does (world coordinates without
//! unwhitening); a `pose_nc` network's pose is written as it is, with no
//! correspondences, no inliers, no iterations and no `quality` (there is
//! no RANSAC to judge it), and no scene-coordinate counts.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use gucr_core::dataset::{
    Dataset, DatasetError, MaskImage, read_mask_any_size, scene_coordinates_at,
};
use gucr_core::map::GMap;
use gucr_core::metrics::SceneCoordAccumulator;
use gucr_core::model::pipeline::{
    ImageInput, ImageLocalisation, ImageLocaliseOptions, InferredImage, PreparedImage, infer_image,
    localise_inferred, prepare_image,
};
use gucr_core::model::{
    MapLocaliser, MapLocaliserError, MapLocaliserOptions, Network, NetworkContract, OutputLayout,
    read_image,
};
use gucr_core::oracle::score_scene_points;
use gucr_core::{Camera, InstanceTable};
use rayon::prelude::*;

use super::batch::{Batch, conclude, localise_options, manifest, ms, out_dir, record_refinement};
use crate::cli::LocaliseArgs;
use crate::cmd::Outcome;
use gucr_core::results::{QueryInfo, QueryPoints, QueryRecord, Timing};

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

/// The mask of the query frames and where it came from: `--mask FILE`,
/// else the ground-truth dataset's (the query dataset, or --gt), else none.
fn query_mask(args: &LocaliseArgs, truth: Option<&Dataset>) -> Result<Option<(String, MaskImage)>> {
    if args.no_mask {
        return Ok(None);
    }
    if let Some(path) = &args.mask {
        let mask = read_mask_any_size(path).with_context(|| {
            format!(
                "--mask {}: a grey PNG of the query frame, 0 = masked",
                path.display()
            )
        })?;
        return Ok(Some((path.display().to_string(), mask)));
    }
    let Some(d) = truth else { return Ok(None) };
    Ok(d.load_mask()?.map(|m| {
        let rel = d.info().mask.clone().unwrap_or_default();
        (d.root().join(rel).display().to_string(), m)
    }))
}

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
            // Every entry named as an image is a query, even one that is not
            // a regular file (a FIFO, a link to a device, a folder): it gets
            // its own error line instead of vanishing from the batch.
            if ext.is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str())) {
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

/// What one query needs besides itself.
struct Shared<'a> {
    map_camera: &'a Camera,
    table: &'a InstanceTable,
    truth: Option<&'a Dataset>,
    options: &'a ImageLocaliseOptions,
    points_per_query: usize,
    /// The map opened with its network: the refinement after RANSAC.
    localiser: &'a MapLocaliser,
}

/// Scores a localised query against its truth and picks its points.
fn finish_query(
    mut record: QueryRecord,
    out: &ImageLocalisation,
    query: &Query,
    cx: &Shared<'_>,
) -> (QueryRecord, QueryPoints) {
    let started = Instant::now();
    let truth = cx.truth.zip(query.truth);
    let loc = match &out.localised {
        Ok(loc) => loc,
        Err(e) => {
            record.fail(e.to_string());
            return (record, QueryPoints::default());
        }
    };
    let gt = truth.map(|(d, i)| d.frames()[i].camera_from_world);
    record.localised(loc, gt.as_ref());
    if out.layout == OutputLayout::PoseNc {
        record.direct_pose();
        record.timing_ms.output = Some(ms(started));
        return (record, QueryPoints::default());
    }
    let mut truth_xyz = None;
    // A missing or corrupt ground-truth depth fails this query only, with
    // the dataset's message (which names the file and what to do).
    if let Some((d, i)) = truth {
        let at_output = d.load_depth(i).and_then(|depth| {
            scene_coordinates_at(&depth, &out.output_camera, &d.frames()[i].camera_from_world)
                .map_err(|e| DatasetError::Invalid {
                    path: d.depth_path(i),
                    reason: e.to_string(),
                })
        });
        match at_output {
            Ok(at_output) => {
                let at_output = at_output.data;
                let mut acc = SceneCoordAccumulator::default();
                score_scene_points(&loc.scene_points, &at_output, &mut acc);
                record.scene_coordinates = Some(acc.counts());
                truth_xyz = Some(at_output);
            }
            Err(e) => {
                record.fail(format!("ground-truth depth: {e}"));
                return (record, QueryPoints::default());
            }
        }
    }
    let points = QueryPoints::select(loc, truth_xyz.as_deref(), cx.points_per_query);
    record.n_points = points.len();
    record.timing_ms.output = Some(ms(started));
    (record, points)
}

/// The CLI's words for the core's refusals: the flag `--min-probability`.
fn open_error(err: MapLocaliserError) -> anyhow::Error {
    match &err {
        MapLocaliserError::NoLabelProbabilities {
            min_probability, ..
        } => anyhow::anyhow!("--min-probability {min_probability}: {err}"),
        _ => err.into(),
    }
}

/// A query on its way through the pipeline.
struct InFlight<T> {
    index: usize,
    /// The stage's output, or why the query failed there.
    item: Result<T, String>,
    timing: Timing,
    /// When it entered the queue of the next stage.
    queued: Instant,
}

/// The batch as a three-stage pipeline: decode and pre-processing on
/// `decode_pool`, the network on one thread per session, unwhitening,
/// RANSAC and scoring on `post_pool`. Bounded queues between the stages
/// keep memory flat; decode and RANSAC of some queries overlap inference of
/// others.
fn run_pipeline(
    batch: &Batch,
    queries: &[Query],
    networks: &[Mutex<Network>],
    cx: &Shared<'_>,
    decode_pool: &rayon::ThreadPool,
    post_pool: &rayon::ThreadPool,
    sessions: usize,
) {
    let Some(contract) = networks.first().map(|n| {
        n.lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .contract()
            .clone()
    }) else {
        return;
    };
    let depth = 2 * sessions + 2;
    let (prep_tx, prep_rx) = std::sync::mpsc::sync_channel::<InFlight<PreparedImage>>(depth);
    let (inf_tx, inf_rx) = std::sync::mpsc::sync_channel::<InFlight<InferredImage>>(depth);
    let prep_rx = Mutex::new(prep_rx);
    std::thread::scope(|scope| {
        let contract = &contract;
        scope.spawn(move || {
            decode_pool.install(|| {
                batch.todo.par_iter().for_each_with(prep_tx, |tx, &i| {
                    if batch.failed() {
                        return;
                    }
                    let _ = tx.send(prepare(i, &queries[i], contract, cx));
                });
            });
        });
        for network in networks {
            let inf_tx = inf_tx.clone();
            let prep_rx = &prep_rx;
            scope.spawn(move || {
                loop {
                    let next = prep_rx
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .recv();
                    let Ok(mut q) = next else { break };
                    q.timing.wait = Some(ms(q.queued));
                    let item = q.item.and_then(|p| {
                        let mut net = network
                            .lock()
                            .unwrap_or_else(std::sync::PoisonError::into_inner);
                        infer_image(&mut net, &p)
                            .map_err(|e| format!("{}: {e}", queries[q.index].path.display()))
                    });
                    if let Ok(inferred) = &item {
                        q.timing.inference = Some(inferred.timings.inference_secs * 1e3);
                    }
                    let sent = inf_tx.send(InFlight {
                        index: q.index,
                        item,
                        timing: q.timing,
                        queued: Instant::now(),
                    });
                    if sent.is_err() {
                        break;
                    }
                }
            });
        }
        drop(inf_tx);
        post_pool.install(|| {
            inf_rx.into_iter().par_bridge().for_each(|q| {
                let query = &queries[q.index];
                let mut record = QueryRecord::new(q.index, query.name.clone(), q.timing);
                let (record, points) = match q.item {
                    Err(e) => {
                        record.fail(e);
                        (record, QueryPoints::default())
                    }
                    Ok(inferred) => {
                        let mut out = localise_inferred(inferred, contract, cx.table, cx.options);
                        let started = Instant::now();
                        if let Some(refined) = cx.localiser.refine_localisation(&mut out) {
                            record_refinement(&mut record, refined, started);
                        }
                        let t = out.timings;
                        record.timing_ms.postprocess = Some(t.postprocess_secs * 1e3);
                        record.timing_ms.localise = t.localise_secs * 1e3;
                        finish_query(record, &out, query, cx)
                    }
                };
                batch.finish_query(&record, &points);
            });
        });
    });
}

/// The first stage for query `index`: read, decode, camera, pre-process.
fn prepare(
    index: usize,
    query: &Query,
    contract: &NetworkContract,
    cx: &Shared<'_>,
) -> InFlight<PreparedImage> {
    let started = Instant::now();
    let mut timing = Timing::default();
    let item = read_image(&query.path)
        .map_err(|e| {
            if query.path.exists() {
                e.to_string()
            } else {
                format!(
                    "{}: missing query image {:?} (restore the file, or leave it out of the \
                     queries' poses.json)",
                    query.path.display(),
                    query.name
                )
            }
        })
        .and_then(|image| {
            timing.decode = Some(ms(started));
            let camera = query
                .camera
                .unwrap_or_else(|| cx.map_camera.resized(image.width, image.height));
            prepare_image(contract, ImageInput::Decoded(&image), Some(&camera))
                .map_err(|e| format!("{}: {e}", query.path.display()))
        });
    if let Ok(p) = &item {
        timing.resize = Some(p.timings.resize_secs * 1e3);
    }
    InFlight {
        index,
        item,
        timing,
        queued: Instant::now(),
    }
}

/// Raises the calling thread's niceness by `nice` (`--helper-nice`), at
/// most to 19: on Linux `setpriority(PRIO_PROCESS, 0, ..)` applies to the
/// calling thread alone, and lowering one's own priority needs no
/// privilege. Elsewhere, or should it fail, the thread keeps its priority
/// (only speed depends on it).
fn lower_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    if nice > 0 {
        // SAFETY: getpriority and setpriority take plain integers and touch
        // no memory of ours; getpriority's -1 on error is a valid niceness
        // too, and at worst makes the new one 1 lower than meant.
        #[allow(unsafe_code, reason = "two libc calls with integer arguments")]
        unsafe {
            let current = libc::getpriority(libc::PRIO_PROCESS, 0);
            let _ = libc::setpriority(libc::PRIO_PROCESS, 0, (current + nice).min(19));
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

/// Runs `gucr localise` without `--oracle`.
#[allow(
    clippy::too_many_lines,
    reason = "the batch's stages (open, resume, pipeline, journal, outputs) in the order of a run; each is a call into gucr-core or a sibling module"
)]
pub(super) fn run(args: &LocaliseArgs) -> Result<Outcome> {
    let map = GMap::open(&args.map)?;
    MapLocaliser::check(&map, args.min_probability).map_err(open_error)?;
    let out_dir = out_dir(args)?;
    let Queries { queries, truth } = open_queries(&args.queries, args.gt.as_deref())?;
    if let Some((name, d)) = &truth
        && d.labels() != map.labels()
    {
        bail!(
            "the ground truth in {name} uses another label table than the map {} ({} labels against {}): \
             it belongs to another city, or its instances were derived apart from the map's database \
             (run `gucr instances` once on the whole dataset, then `gucr dataset split`: docs/own-data.md)",
            args.map.display(),
            d.labels().len(),
            map.labels().len()
        );
    }
    let (ransac, localise) = localise_options(args, &map)?;
    let mask = query_mask(args, truth.as_ref().map(|(_, d)| d))?;
    let options = ImageLocaliseOptions {
        localise,
        min_probability: args.min_probability,
        mask: mask.as_ref().map(|(_, m)| std::sync::Arc::new(m.clone())),
    };
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let workers = args.networks.max(1).min(queries.len()).max(1);
    let intra_threads = if args.intra_threads == 0 {
        (cores / workers).max(1)
    } else {
        args.intra_threads
    };
    let localiser = MapLocaliser::open(
        &map,
        &MapLocaliserOptions {
            min_probability: args.min_probability,
            intra_threads,
            sessions: workers,
            spin: args.ort_spin,
            refine: args.refine.map(Into::into),
        },
    )
    .map_err(open_error)?;
    let contract = localiser.contract();
    let nice = args.helper_nice;
    let pool = |threads: usize, what: &str| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name({
                let what = what.to_owned();
                move |k| format!("gucr-{what}-{k}")
            })
            .start_handler(move |_| lower_priority(nice))
            .build()
            .with_context(|| format!("cannot start the {what} threads"))
    };
    let decode_pool = pool(cores, "decode")?;
    let post_pool = pool(cores, "pose")?;

    let manifest = manifest(
        "network",
        args,
        &map,
        queries.iter().map(|q| q.name.clone()).collect(),
        serde_json::json!({
            "min_probability": args.min_probability,
            "gt": args.gt.as_ref().map(|g| g.display().to_string()),
            "mask": mask.as_ref().map(|(source, _)| source),
            "output_layout": contract.output_layout,
        }),
    )?;
    let infos: Vec<QueryInfo> = queries
        .iter()
        .map(|q| QueryInfo {
            image: Some(q.path.clone()),
            truth: truth
                .as_ref()
                .zip(q.truth)
                .map(|((_, d), i)| d.frames()[i].camera_from_world),
        })
        .collect();
    let cx = Shared {
        map_camera: localiser.map_camera(),
        table: localiser.table(),
        truth: truth.as_ref().map(|(_, d)| d),
        options: &options,
        points_per_query: args.points_per_query,
        localiser: &localiser,
    };
    let batch = Batch::start(&out_dir, &manifest, args)?;
    run_pipeline(
        &batch,
        &queries,
        localiser.sessions(),
        &cx,
        &decode_pool,
        &post_pool,
        workers,
    );
    let (records, rate) = batch.end()?;
    conclude(
        "network",
        args,
        &out_dir,
        records,
        rate,
        &infos,
        truth.as_ref().map(|(name, _)| name.clone()),
        None,
        ransac,
        Some(workers),
    )
}

/// `gucr localise --map M image.png`: one image, its pose printed.
pub(super) fn run_single(args: &LocaliseArgs) -> Result<Outcome> {
    if args.oracle {
        bail!(
            "--oracle needs a dataset folder (labels and depth), not the single image {}",
            args.queries.display()
        );
    }
    let map = GMap::open(&args.map)?;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let intra_threads = if args.intra_threads == 0 {
        cores
    } else {
        args.intra_threads
    };
    let localiser = MapLocaliser::open(
        &map,
        &MapLocaliserOptions {
            min_probability: args.min_probability,
            intra_threads,
            sessions: 1,
            spin: args.ort_spin,
            refine: args.refine.map(Into::into),
        },
    )
    .map_err(open_error)?;
    let (_, localise) = localise_options(args, &map)?;
    let mut options = localiser.image_options(localise);
    options.mask = query_mask(args, None)?.map(|(_, m)| std::sync::Arc::new(m));
    let path = &args.queries;
    let image = read_image(path)?;
    let camera = localiser.map_camera().resized(image.width, image.height);
    let mut out = localiser
        .localise(ImageInput::Decoded(&image), Some(&camera), &options)
        .with_context(|| format!("localising {}", path.display()))?;
    let name = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let t = out.timings;
    let record_timing = Timing {
        resize: Some(t.resize_secs * 1e3),
        inference: Some(t.inference_secs * 1e3),
        postprocess: Some(t.postprocess_secs * 1e3),
        localise: t.localise_secs * 1e3,
        ..Timing::default()
    };
    let mut record = QueryRecord::new(0, name, record_timing);
    let started = Instant::now();
    if let Some(refined) = localiser.refine_localisation(&mut out) {
        record_refinement(&mut record, refined, started);
    }
    let direct = out.layout == OutputLayout::PoseNc;
    match &out.localised {
        Ok(loc) => {
            record.localised(loc, None);
            if direct {
                record.direct_pose();
            }
        }
        Err(e) => record.fail(e.to_string()),
    }
    if args.json {
        println!("{}", serde_json::to_string(&record)?);
    } else if let (Some([x, y, z]), Some(q)) = (record.camera_centre, &record.world_from_camera) {
        let q = q.quaternion();
        println!("{}: localised", path.display());
        println!("  camera centre (world, m): {x:.3} {y:.3} {z:.3}");
        println!(
            "  world_from_camera quaternion (w x y z): {:.6} {:.6} {:.6} {:.6}",
            q.w, q.i, q.j, q.k
        );
        if direct {
            println!("  the network's own pose (output layout pose_nc: no RANSAC, no inliers)");
        } else {
            println!(
                "  inliers {} of {} ({:.1}%), {} iterations",
                record.num_inliers,
                record.num_correspondences,
                100.0 * record.inlier_ratio,
                record.iterations
            );
        }
    } else {
        println!(
            "{}: failed ({})",
            path.display(),
            record.reason.as_deref().unwrap_or("?")
        );
    }
    Ok(if record.ok() {
        Outcome::Success
    } else {
        Outcome::PartialFailure
    })
}
