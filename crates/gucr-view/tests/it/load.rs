//! Loading: a map and results as `gucr localise` writes them, and bad input
//! (missing or corrupt map, results of another map) as typed errors.

use gucr_core::nalgebra::Vector3;
use gucr_view::{LoadOptions, Scene, ViewError};

use crate::fixture;

#[test]
fn loads_map_results_and_sorts_points_by_query() {
    let dir = fixture::temp_dir("load");
    let scene = fixture::scene(&dir);
    assert_eq!(scene.map_points.positions.len(), 61 * 61 + 800);
    assert_eq!(scene.cuboids.len(), 2);
    assert_eq!(scene.methods[0].queries.len(), 3);
    assert!(scene.methods[0].queries[0].ok && !scene.methods[0].queries[2].ok);
    assert_eq!(
        scene.methods[0].queries[2].reason.as_deref(),
        Some("too few inliers (3 < 6)")
    );
    assert_eq!(scene.methods[0].queries[1].num_inliers, Some(101));
    let p = scene.methods[0]
        .predicted
        .as_ref()
        .expect("points.ply loaded");
    assert_eq!(p.offsets, vec![0, 20, 40, 40]);
    assert!(p.query[..20].iter().all(|&q| q == 0));
    assert!(
        (p.positions[0][0] - 8.0).abs() < 1e-6,
        "query 0's points come first"
    );
    assert!((p.error_m[0] - 1.0).abs() < 1e-6);
}

#[test]
fn missing_points_ply_is_a_warning() {
    let dir = fixture::temp_dir("load-noply");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, false);
    let scene = Scene::load(&LoadOptions {
        map,
        results: vec![results],
        labels: Vec::new(),
        ..LoadOptions::default()
    })
    .expect("loads");
    assert!(scene.methods[0].predicted.is_none());
    assert!(
        scene.warnings.iter().any(|w| w.contains("points.ply")),
        "{:?}",
        scene.warnings
    );
}

#[test]
fn missing_and_corrupt_maps_name_the_file() {
    let dir = fixture::temp_dir("load-bad");
    let missing = dir.join("nope.gmap");
    let err = Scene::load(&LoadOptions {
        map: missing,
        ..LoadOptions::default()
    })
    .expect_err("missing");
    assert!(matches!(err, ViewError::Map(_)));
    assert!(err.to_string().contains("nope.gmap"), "{err}");

    let map = fixture::write_map(&dir);
    let mut bytes = std::fs::read(&map).expect("map");
    bytes.truncate(bytes.len() / 2);
    let corrupt = dir.join("half.gmap");
    std::fs::write(&corrupt, bytes).expect("write");
    let err = Scene::load(&LoadOptions {
        map: corrupt,
        ..LoadOptions::default()
    })
    .expect_err("corrupt");
    assert!(err.to_string().contains("half.gmap"), "{err}");
}

#[test]
fn results_of_another_map_are_refused() {
    let dir = fixture::temp_dir("load-other");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    // Move every estimate 10 km away: not this map's results.
    let text = std::fs::read_to_string(results.join("poses.jsonl")).expect("poses");
    let far: Vec<String> = text
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("json");
            if let Some(p) = v.get("camera_from_world").cloned() {
                let mut pose: gucr_core::Pose = serde_json::from_value(p).expect("pose");
                let c = pose.centre_in_world() + Vector3::new(1e4, 0.0, 0.0);
                pose = gucr_core::Pose::from_centre(pose.rotation, c);
                v["camera_from_world"] = serde_json::to_value(pose).expect("pose json");
            }
            v.to_string()
        })
        .collect();
    std::fs::write(results.join("poses.jsonl"), far.join("\n")).expect("write");
    let err = Scene::load(&LoadOptions {
        map: map.clone(),
        results: vec![results.clone()],
        labels: Vec::new(),
        ..LoadOptions::default()
    })
    .expect_err("another map");
    assert!(matches!(err, ViewError::WrongMap { .. }), "{err}");
    assert!(err.to_string().contains("poses.jsonl"), "{err}");

    // Points from a query index that poses.jsonl does not have.
    let results = fixture::write_results(&fixture::temp_dir("load-other2"), false);
    let (cloud, mut query, error) = fixture::predicted_cloud();
    query[0] = 9;
    gucr_core::ply::write_ply_with_extras(
        &results.join("points.ply"),
        &cloud,
        &[
            gucr_core::ply::PointExtra {
                name: "query",
                values: gucr_core::ply::ExtraValues::U32(&query),
            },
            gucr_core::ply::PointExtra {
                name: "error_m",
                values: gucr_core::ply::ExtraValues::F32(&error),
            },
        ],
    )
    .expect("ply");
    let err = Scene::load(&LoadOptions {
        map,
        results: vec![results],
        labels: Vec::new(),
        ..LoadOptions::default()
    })
    .expect_err("bad query index");
    assert!(
        err.to_string().contains("points.ply") && err.to_string().contains("query 9"),
        "{err}"
    );
}

#[test]
fn bad_poses_jsonl_names_the_line() {
    let dir = fixture::temp_dir("load-json");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, false);
    std::fs::write(
        results.join("poses.jsonl"),
        "{\"index\":0,\"name\":\"a\",\"status\":\"ok\"}\nnot json\n",
    )
    .expect("write");
    let err = Scene::load(&LoadOptions {
        map,
        results: vec![results],
        labels: Vec::new(),
        ..LoadOptions::default()
    })
    .expect_err("bad json");
    let text = err.to_string();
    assert!(
        text.contains("poses.jsonl") && text.contains("line 1"),
        "{text}"
    );
}

#[test]
fn ground_truth_and_panorama_come_from_the_query_dataset() {
    let dir = fixture::temp_dir("load-gt");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    let gt = fixture::write_query_dataset(&dir);
    let scene = Scene::load(&LoadOptions {
        map,
        results: vec![results],
        labels: Vec::new(),
        gt: Some(gt),
        database: None,
    })
    .expect("loads");
    let truth = scene.methods[0].queries[2]
        .truth
        .as_ref()
        .expect("the failed query has a ground truth");
    assert!((truth.centre_in_world() - Vector3::from(fixture::TRUTHS[2])).norm() < 1e-9);
    // The panorama of query 0 with its predicted points projected through the estimate.
    let plain = gucr_view::app::panorama_image(&scene, 0, None)
        .expect("loads")
        .expect("has one");
    assert_eq!(plain.size, [64, 32]);
    assert!(plain.pixels.iter().all(|p| p.r() == 128));
    let overlaid = gucr_view::app::panorama_image(&scene, 0, Some(0))
        .expect("loads")
        .expect("has one");
    let changed = overlaid
        .pixels
        .iter()
        .filter(|p| p.r() != 128 || p.b() != 128)
        .count();
    assert!(changed > 0, "no predicted label drawn");
    // Points lie ahead (+x, camera forward) and below the horizon: lower half.
    let rows: Vec<usize> = (0..64 * 32)
        .filter(|&i| overlaid.pixels[i] != plain.pixels[i])
        .map(|i| i / 64)
        .collect();
    assert!(rows.iter().all(|&r| r >= 16), "rows {rows:?}");
}
