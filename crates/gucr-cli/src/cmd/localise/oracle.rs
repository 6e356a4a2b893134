//! `gucr localise --oracle`: the per-pixel predictions are the queries'
//! ground truth (labels and the map's training targets, whitened with the
//! map's statistics) with optional coordinate noise and label errors: the
//! whole pipeline after the network, checked on data where the answer is
//! known.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use gucr_core::Camera;
use gucr_core::dataset::Dataset;
use gucr_core::label_align::LabelAlignOptions;
use gucr_core::localise::{LocaliseOptions, localise};
use gucr_core::map::{GMap, cuboid_targets};
use gucr_core::metrics::SceneCoordAccumulator;
use gucr_core::oracle::{OracleNoise, at_output_resolution, score_scene_points, simulate};
use gucr_core::results::{QueryInfo, QueryPoints, QueryRecord, Timing};
use rayon::prelude::*;

use super::batch::{
    Batch, conclude, localise_options, manifest, ms, out_dir, refine_options, refine_query,
};
use crate::cli::LocaliseArgs;
use crate::cmd::Outcome;

/// Runs `gucr localise --oracle`.
#[allow(
    clippy::too_many_lines,
    reason = "the oracle batch's stages (open, resume, per-query simulation and pose, outputs) in the order of a run"
)]
pub(super) fn run(args: &LocaliseArgs) -> Result<Outcome> {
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
    let batch = Batch::start(&out, &manifest, args)?;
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
        &out,
        records,
        rate,
        &infos,
        Some(args.queries.display().to_string()),
        Some(serde_json::to_value(noise)?),
        ransac,
        None,
    )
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
