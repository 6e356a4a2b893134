//! The results folder reader of `gucr_core::results`: what the journal
//! writes reads back unchanged (in one go, after a resume, from text), a
//! torn tail is refused or repaired, and a folder written by gucr 0.1.0
//! (`tests/fixtures/results-v0.1.0`, made by `gucr localise --oracle` of
//! that version) still reads.

use std::path::{Path, PathBuf};

use gucr_core::Pose;
use gucr_core::metrics::SceneCoordCounts;
use gucr_core::nalgebra::{Rotation3, Vector3};
use gucr_core::pose::Quality;
use gucr_core::results::{
    Journal, METRICS_JSON, MetricsFile, POINTS_PLY, POSES_JSONL, POSES_TUM, QueryPoints,
    QueryRecord, RecordedMetrics, Results, ResultsError, RunManifest, Timing, compute_metrics,
    curves, parse_records, read_points, read_records, write_atomic,
};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-results-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    dir
}

fn manifest() -> RunManifest {
    RunManifest {
        mode: "oracle".into(),
        map: "city.gmap".into(),
        map_crc32: 0x1234_5678,
        map_city_seed: Some(7.into()),
        queries: "queries".into(),
        query_names: vec!["a".into(), "b".into(), "c".into()],
        options: serde_json::json!({ "seed": 1 }),
    }
}

/// Query 0 localised (with an unconstrained rotation: its sigma is
/// infinite, which JSON writes as null), query 1 failed.
fn records() -> (Vec<QueryRecord>, Vec<QueryPoints>) {
    let pose = Pose::from_centre(
        Rotation3::from_euler_angles(0.1, -0.2, 0.3),
        Vector3::new(1.5, -2.25, 3.0),
    );
    let mut ok = QueryRecord::new(
        0,
        "a".into(),
        Timing {
            load: Some(1.5),
            localise: 2.5,
            ..Timing::default()
        },
    );
    ok.status = "ok".into();
    ok.camera_from_world = Some(pose);
    ok.world_from_camera = Some(pose.inverse());
    let c = pose.centre_in_world();
    ok.camera_centre = Some([c.x, c.y, c.z]);
    ok.num_correspondences = 200;
    ok.num_inliers = 150;
    ok.inlier_ratio = 0.75;
    ok.iterations = 12;
    ok.quality = Some(Quality {
        inlier_ratio: 0.75,
        mean_inlier_error_deg: 0.1,
        position_sigma_m: 0.02,
        rotation_sigma_deg: f64::INFINITY,
    });
    ok.position_error_m = Some(0.125);
    ok.rotation_error_deg = Some(0.5);
    ok.scene_coordinates = Some(SceneCoordCounts {
        n_pixels: 10,
        n_within_0_5m: 4,
        n_within_1m: 6,
        n_within_3m: 9,
        sum_dist_within_3m: 5.5,
        distances: None,
    });
    ok.n_points = 2;
    let mut failed = QueryRecord::new(1, "b".into(), Timing::default());
    failed.fail("too few correspondences: 6 needed, 2 given".into());
    let points = QueryPoints {
        positions: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
        labels: vec![3, 4],
        error_m: vec![0.5, f32::NAN],
    };
    (vec![ok, failed], vec![points, QueryPoints::default()])
}

/// Two records read from JSON are the same, to the bit.
fn same(a: &QueryRecord, b: &QueryRecord) {
    assert_eq!(
        serde_json::to_string(a).expect("json"),
        serde_json::to_string(b).expect("json")
    );
    assert_eq!(a.quality, b.quality);
}

/// A record read back equals the one written: poses to rounding (JSON holds
/// the quaternion), everything else exactly.
fn read_back_equals(written: &QueryRecord, read: &QueryRecord) {
    let strip = |r: &QueryRecord| {
        let mut v = serde_json::to_value(r).expect("json");
        if let Some(o) = v.as_object_mut() {
            o.remove("camera_from_world");
            o.remove("world_from_camera");
        }
        v
    };
    assert_eq!(strip(written), strip(read));
    assert_eq!(written.quality, read.quality);
    for (a, b) in [
        (written.camera_from_world, read.camera_from_world),
        (written.world_from_camera, read.world_from_camera),
    ] {
        match (a, b) {
            (Some(a), Some(b)) => {
                assert!(a.rotation_error_deg(&b) < 1e-9 && a.position_error(&b) < 1e-9);
            }
            (a, b) => assert_eq!(a.is_none(), b.is_none()),
        }
    }
}

#[test]
fn journal_round_trip_in_one_go_after_resume_and_from_text() {
    let dir = temp_dir("roundtrip");
    let m = manifest();
    let (recs, points) = records();
    let (mut journal, done) = Journal::open(&dir, &m, false).expect("a new journal");
    assert!(done.is_empty());
    let mut read_back = Vec::new();
    for (r, p) in recs.iter().zip(&points) {
        read_back.push(journal.append(r, p).expect("appended"));
    }
    drop(journal);
    // The infinite sigma was written as null and reads back as infinity.
    let q = read_back[0].quality.expect("quality");
    assert!(q.rotation_sigma_deg.is_infinite() && q.position_sigma_m == 0.02);
    for (a, b) in recs.iter().zip(&read_back) {
        read_back_equals(a, b);
    }
    let strict = read_records(&dir.join(POSES_JSONL), false).expect("strict read");
    assert_eq!(strict.len(), 2);
    for (a, b) in read_back.iter().zip(&strict) {
        same(a, b);
        assert_eq!(a.line, b.line, "the line is kept for the summary files");
    }
    let text = std::fs::read_to_string(dir.join(POSES_JSONL)).expect("text");
    for (a, b) in read_back
        .iter()
        .zip(&parse_records(&text, Path::new("p")).expect("text"))
    {
        same(a, b);
    }
    let chunks = read_points(&dir).expect("points");
    assert_eq!(chunks[&0].positions, points[0].positions);
    assert_eq!(chunks[&0].labels, points[0].labels);
    assert!(chunks[&0].error_m[1].is_nan());
    // Resume: the same manifest gets the records back.
    let (_, done) = Journal::open(&dir, &m, true).expect("resumed");
    assert_eq!(done.len(), 2);
    for (a, b) in read_back.iter().zip(&done) {
        same(a, b);
    }
    // Another manifest is refused, naming run.json.
    let mut other = m.clone();
    other.map_crc32 += 1;
    let err = Journal::open(&dir, &other, true)
        .err()
        .expect("another run");
    assert!(matches!(err, ResultsError::ResumeMismatch { .. }), "{err}");
    assert!(err.to_string().contains("run.json"), "{err}");
    // The folder as a whole.
    let results = Results::open(&dir).expect("the folder");
    assert_eq!(results.manifest.as_ref(), Some(&m));
    assert_eq!(results.len(), 2);
    assert!(results.records[0].ok() && !results.records[1].ok());
}

#[test]
fn torn_tail_is_refused_when_reading_and_cut_on_resume() {
    let dir = temp_dir("torn");
    let m = manifest();
    let (recs, points) = records();
    let (mut journal, _) = Journal::open(&dir, &m, false).expect("a new journal");
    journal.append(&recs[0], &points[0]).expect("appended");
    drop(journal);
    let path = dir.join(POSES_JSONL);
    let mut bytes = std::fs::read(&path).expect("jsonl");
    let good = bytes.len();
    bytes.extend_from_slice(b"{\"index\":1,\"na");
    std::fs::write(&path, &bytes).expect("torn");
    let err = read_records(&path, false).expect_err("torn");
    assert!(
        matches!(err, ResultsError::TornLine { line: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("--resume"), "{err}");
    let err = Results::open(&dir).expect_err("torn");
    assert!(err.to_string().contains("line 2"), "{err}");
    let (_, done) = Journal::open(&dir, &m, true).expect("resumed");
    assert_eq!(done.len(), 1);
    assert_eq!(std::fs::metadata(&path).expect("jsonl").len(), good as u64);
    // A line that says ok without a pose is not a record.
    let err = parse_records("{\"index\":0,\"name\":\"a\",\"status\":\"ok\"}\n", &path)
        .expect_err("no pose");
    assert!(err.to_string().contains("line 1"), "{err}");
    assert!(err.to_string().contains("camera_from_world"), "{err}");
    let err = read_records(&dir.join("absent.jsonl"), false).expect_err("absent");
    assert!(err.to_string().contains("gucr localise"), "{err}");
}

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/results-v0.1.0")
}

#[test]
fn a_results_folder_of_gucr_0_1_0_still_reads() {
    let results = Results::open(&fixture()).expect("the 0.1.0 folder");
    let manifest = results.manifest.as_ref().expect("run.json");
    assert_eq!(manifest.mode, "oracle");
    assert_eq!(results.len(), manifest.query_names.len());
    assert!(results.len() >= 3);
    let metrics = results.metrics.as_ref().expect("metrics.json");
    let failed = results.records.iter().filter(|r| !r.ok()).count();
    assert_eq!(
        metrics.json["n_queries"].as_u64(),
        Some(results.len() as u64)
    );
    assert_eq!(metrics.json["n_failed"].as_u64(), Some(failed as u64));
    assert_eq!(metrics.mode.as_deref(), Some("oracle"));
    assert!(metrics.map.as_deref().is_some_and(|m| m.contains("gmap")));
    for (k, r) in results.records.iter().enumerate() {
        assert_eq!(r.index, k);
        assert_eq!(r.name, manifest.query_names[k]);
        if r.ok() {
            let pose = r.camera_from_world.expect("a pose");
            let back = r.world_from_camera.expect("its inverse");
            assert!(pose.compose(&back).translation.norm() < 1e-9);
            let c = pose.centre_in_world();
            let written = r.camera_centre.expect("a centre");
            assert!((c - Vector3::from(written)).norm() < 1e-6);
            assert!(r.position_error_m.is_some() && r.rotation_error_deg.is_some());
            assert!(r.quality.is_some() && r.num_inliers > 0);
            assert!(r.scene_coordinates.is_some_and(|s| s.n_pixels > 0));
        }
    }
    // The median position error is the metrics file's (every query has truth).
    let mut errors: Vec<f64> = results
        .records
        .iter()
        .map(|r| r.position_error_m.unwrap_or(f64::INFINITY))
        .collect();
    errors.sort_by(f64::total_cmp);
    let median = gucr_core::metrics::percentile(&errors, 50.0);
    let recorded = metrics.json["median_position_error_m"]
        .as_f64()
        .expect("a median");
    assert!(
        (median - recorded).abs() < 1e-9,
        "{median} against {recorded}"
    );
    // Its records predate the distance histogram: the sorted errors are
    // there, the pixel curve says what to do.
    let sorted = curves::sorted_errors(&curves::PoseErrors::recorded(&results).unwrap().position_m);
    assert_eq!(sorted.n_failed, failed);
    assert_eq!(sorted.points.len() + failed, results.len());
    let err = curves::pixel_curve(&results).unwrap_err().to_string();
    assert!(
        err.contains("dist_hist_5cm") && err.contains("gucr localise"),
        "{err}"
    );
}

#[test]
fn a_fresh_run_clears_an_older_runs_summaries_and_a_resume_keeps_them() {
    let dir = temp_dir("fresh");
    let m = manifest();
    let summaries = [METRICS_JSON, POSES_TUM, POINTS_PLY];
    let (_, _) = Journal::open(&dir, &m, false).expect("a first run");
    for s in summaries {
        std::fs::write(dir.join(s), b"the first run's summary").expect("written");
    }
    // A resumed run keeps them (it rewrites them at its end)...
    let (_, _) = Journal::open(&dir, &m, true).expect("resumed");
    assert!(summaries.iter().all(|s| dir.join(s).exists()));
    // ...a fresh one removes them before it writes its first record, so
    // that a fresh run killed early never leaves them beside its journal.
    let (_, done) = Journal::open(&dir, &m, false).expect("a fresh run");
    assert!(done.is_empty());
    for s in summaries {
        assert!(!dir.join(s).exists(), "{s} of the older run is still there");
    }
}

#[test]
fn metrics_read_back_typed_and_damage_is_named() {
    let dir = temp_dir("metrics");
    assert_eq!(
        RecordedMetrics::read(&dir).unwrap(),
        None,
        "no metrics.json is no metrics"
    );

    // What `gucr localise` writes, read back through the same types.
    let (records, _) = records();
    let (poses, scene) = compute_metrics(&records, &[]);
    let file = MetricsFile {
        mode: "network".into(),
        map: "maps/default.gmap".into(),
        queries: "q/track".into(),
        ground_truth: Some("q/track".into()),
        poses,
        scene,
        dist_hist_5cm: None,
        queries_per_s: Some(12.5),
        median_stage_ms: std::collections::BTreeMap::new(),
        non_inference_pct_of_inference: None,
        oracle_noise: None,
        ransac: None,
        label_align: None,
    };
    write_atomic(
        &dir.join(METRICS_JSON),
        &serde_json::to_vec_pretty(&file).unwrap(),
    )
    .unwrap();
    let read = RecordedMetrics::read(&dir).unwrap().expect("metrics.json");
    assert_eq!(read.mode.as_deref(), Some("network"));
    assert_eq!(read.map.as_deref(), Some("maps/default.gmap"));
    assert_eq!(read.queries.as_deref(), Some("q/track"));
    assert_eq!(read.ground_truth.as_deref(), Some("q/track"));
    assert_eq!(read.figure("queries_per_s"), Some(12.5));
    assert_eq!(read.json, serde_json::to_value(&file).unwrap());

    // An older file without the identity fields still reads.
    std::fs::write(dir.join(METRICS_JSON), r#"{"n_queries": 3}"#).unwrap();
    let old = RecordedMetrics::read(&dir).unwrap().expect("metrics.json");
    assert_eq!(
        (old.figure("n_queries"), old.mode, old.map),
        (Some(3.0), None, None)
    );

    for bad in ["{\"n_queries\": 3", "[1, 2]"] {
        std::fs::write(dir.join(METRICS_JSON), bad).unwrap();
        let e = RecordedMetrics::read(&dir).unwrap_err().to_string();
        assert!(
            e.contains("metrics.json") && e.contains("gucr eval"),
            "{bad}: {e}"
        );
        // The folder reader leaves a damaged summary out instead of failing.
        assert!(std::fs::write(dir.join("poses.jsonl"), "").is_ok());
        assert!(Results::open(&dir).unwrap().metrics.is_none());
    }
}
