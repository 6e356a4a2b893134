//! `gucr map info` on real files: text and JSON output, and the exit status
//! and message for damaged or missing maps.

use std::path::PathBuf;
use std::process::{Command, Output};

use gucr_core::map::{Cuboid, GMap, WhiteningOptions, stats_from_points};
use gucr_core::nalgebra::Vector3;
use gucr_core::{Camera, Label, LabelTable, PointCloud};
use serde_json::{Value, json};

fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

/// A small map: two classes, two buildings, points and cuboids.
fn write_map(name: &str) -> PathBuf {
    let labels = LabelTable {
        labels: ["sky", "road", "building_000", "building_001"]
            .iter()
            .enumerate()
            .map(|(i, n)| Label {
                id: i as u16,
                name: (*n).into(),
                class: n.split('_').next().unwrap_or(n).into(),
                is_instance: i >= 2,
                ignore: false,
            })
            .collect(),
    };
    let pts: Vec<Vector3<f64>> = (0..40)
        .map(|i| Vector3::new(f64::from(i % 8), f64::from(i / 8), f64::from(i % 3)))
        .collect();
    let opts = WhiteningOptions::default();
    let stats = vec![
        stats_from_points(2, &pts, &opts).expect("stats"),
        stats_from_points(3, &pts[..5], &opts).expect("stats"),
    ];
    let cloud = PointCloud {
        positions: pts.iter().map(|p| p.cast::<f32>()).collect(),
        colours: vec![[200, 100, 50]; pts.len()],
        labels: vec![2; pts.len()],
    };
    let cuboids = [Cuboid {
        label: 2,
        centre: Vector3::new(3.5, 2.0, 1.0),
        half_extents: Vector3::new(3.5, 2.0, 1.0),
        yaw: 0.0,
    }];
    let map = GMap::builder(&labels, Camera::equirectangular(128, 64), &stats)
        .point_cloud(&cloud)
        .cuboids(&cuboids)
        .provenance(json!({"seed": 3, "dataset": "synthetic"}))
        .build()
        .expect("a consistent map");
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("map_info");
    std::fs::create_dir_all(&dir).expect("the test folder");
    let path = dir.join(name);
    map.write(&path).expect("the map is written");
    path
}

#[test]
fn info_prints_the_contents_as_text() {
    let path = write_map("text.gmap");
    let out = gucr(&["map", "info", path.to_str().expect("UTF-8 path")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("UTF-8 output");
    for expected in [
        "format      .gmap version 1",
        "camera      equirectangular 128x64",
        "labels      4: 2 classes, 2 instances (2 with statistics)",
        "points      40",
        "cuboids     1",
        "network     absent",
        "\"dataset\":\"synthetic\"",
        "points.position",
        "instances.whitening",
    ] {
        assert!(text.contains(expected), "missing {expected:?} in:\n{text}");
    }
}

#[test]
fn info_json_is_machine_readable() {
    let path = write_map("json.gmap");
    let out = gucr(&["map", "info", "--json", path.to_str().expect("UTF-8 path")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(info["format_version"], json!(1));
    assert_eq!(info["labels"], json!(4));
    assert_eq!(info["instances_with_stats"], json!(2));
    assert_eq!(info["points"], json!(40));
    assert_eq!(info["network_bytes"], Value::Null);
    assert_eq!(info["camera"]["model"], json!("equirectangular"));
    assert_eq!(info["provenance"]["seed"], json!(3));
    let sections = info["sections"].as_array().expect("a list of sections");
    assert!(sections.iter().any(|s| s["name"] == json!("cuboids.yaw")));
}

#[test]
fn damaged_or_missing_maps_fail_with_a_clear_message() {
    let path = write_map("damaged.gmap");
    let mut bytes = std::fs::read(&path).expect("the map");
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&path, &bytes).expect("the damaged map");
    let out = gucr(&["map", "info", path.to_str().expect("UTF-8 path")]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("damaged.gmap") && err.contains("corrupt"),
        "{err}"
    );
    assert!(err.contains("gucr map build"), "{err}");

    let out = gucr(&["map", "info", "/no/such/map.gmap"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/no/such/map.gmap"), "{err}");
    // The operating system's reason once: a cause already in the message
    // above it is not printed again.
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(!err.contains("caused by"), "{err}");
}

#[test]
fn map_ransac_prints_and_rewrites_the_defaults_localise_starts_from() {
    let map = write_map("ransac.gmap");
    let shown = gucr(&["map", "ransac", map.to_str().unwrap()]);
    assert!(shown.status.success());
    let options: Value = serde_json::from_slice(&shown.stdout).expect("JSON options");
    assert_eq!(options["threshold_deg"], json!(0.22));

    let out = map.with_file_name("ransac-6deg.gmap");
    let _ = std::fs::remove_file(&out);
    let args = [
        "map",
        "ransac",
        map.to_str().unwrap(),
        "--threshold-deg",
        "6",
        "--min-inliers",
        "20",
        "--out",
        out.to_str().unwrap(),
    ];
    let wrote = gucr(&args);
    assert!(
        wrote.status.success(),
        "{}",
        String::from_utf8_lossy(&wrote.stderr)
    );
    let back = GMap::open(&out).expect("the new map opens");
    let options = back.ransac_options().unwrap();
    assert!((options.threshold_deg - 6.0).abs() < 1e-12);
    assert_eq!(options.min_inliers, 20);
    assert_eq!(options.max_iterations, 1000);
    assert_eq!(back.point_count(), GMap::open(&map).unwrap().point_count());

    // Again without --overwrite: refused, the file stays.
    let again = gucr(&args);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
    // A change with nowhere to go, and an out-of-range value.
    let nowhere = gucr(&[
        "map",
        "ransac",
        map.to_str().unwrap(),
        "--threshold-deg",
        "6",
    ]);
    assert!(String::from_utf8_lossy(&nowhere.stderr).contains("--out"));
    let bad_out = map.with_file_name("ransac-bad.gmap");
    let bad = gucr(&[
        "map",
        "ransac",
        map.to_str().unwrap(),
        "--threshold-deg=120",
        "--out",
        bad_out.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("threshold_deg"));
    assert!(!bad_out.exists());

    // The minimal solver is one of the map's RANSAC defaults too.
    let epnp = map.with_file_name("ransac-epnp6.gmap");
    let _ = std::fs::remove_file(&epnp);
    let wrote = gucr(&[
        "map",
        "ransac",
        map.to_str().unwrap(),
        "--solver",
        "epnp6",
        "--out",
        epnp.to_str().unwrap(),
    ]);
    assert!(
        wrote.status.success(),
        "{}",
        String::from_utf8_lossy(&wrote.stderr)
    );
    let options = GMap::open(&epnp).unwrap().ransac_options().unwrap();
    assert_eq!(
        options.solver,
        gucr_core::pose::MinimalSolver::Epnp { sample_size: 6 }
    );
    assert!(
        (options.threshold_deg - 0.22).abs() < 1e-12,
        "others unchanged"
    );
}
