//! `gucr localise --map` and `gucr map info` with the output layouts other
//! than `labels_then_xyz_nchw` (the fixture networks `world.onnx`,
//! `labels_world.onnx` and `pose.onnx` of the box room): world coordinates
//! localise like L5, a direct pose is written as the network gives it.

use std::path::Path;

use gucr_core::dataset::{ImageFormat, Plane, encode_rgb};
use serde_json::Value;

use crate::localise_net::{Maps, gucr, lines, maps_with, pose_of, sidecar, stderr, truth};

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// Two query images in `m.dir/queries`.
fn queries(m: &Maps) -> std::path::PathBuf {
    let dir = m.dir.join("queries");
    std::fs::create_dir_all(&dir).expect("a query folder");
    for (k, (w, h)) in [(128, 64), (64, 32)].into_iter().enumerate() {
        let plane = Plane::filled(w, h, [40 * k as u8, 90, 200]);
        std::fs::write(
            dir.join(format!("q{k}.png")),
            encode_rgb(&plane, ImageFormat::Png),
        )
        .expect("a query image");
    }
    dir
}

fn localise(m: &Maps, extra: &[&str]) -> (std::process::Output, std::path::PathBuf) {
    let q = queries(m);
    let out_dir = m.dir.join("out");
    let mut args = vec![
        "localise",
        "--map",
        path(&m.net),
        path(&q),
        "--out",
        path(&out_dir),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    (gucr(&args), out_dir)
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("a JSON file")).expect("JSON")
}

fn info(m: &Maps) -> String {
    let out = gucr(&["map", "info", path(&m.net)]);
    assert!(out.status.success(), "{}", stderr(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn world_coordinate_layouts_localise_every_query() {
    let sc = sidecar();
    let want = truth(&sc);
    for (model, layout, described) in [
        ("world", "xyz_world_nchw", "3 world coordinates at stride 2"),
        (
            "labels_world",
            "labels_then_xyz_world_nchw",
            "3 labels + 3 world coordinates at stride 2",
        ),
    ] {
        let m = maps_with(&format!("layout-{model}"), model);
        let text = info(&m);
        assert!(
            text.contains(&format!("layout {layout}: {described}")),
            "{text}"
        );
        let (out, out_dir) = localise(&m, &["--seed", "5"]);
        assert!(out.status.success(), "{model}: {}", stderr(&out));
        let records = lines(&out_dir.join("poses.jsonl"));
        assert_eq!(records.len(), 2);
        for r in &records {
            assert_eq!(r["status"], "ok", "{r}");
            let pose = pose_of(r);
            assert!(pose.rotation_error_deg(&want) < 1e-3, "{model}: {r}");
            assert!(pose.position_error(&want) < 1e-3, "{model}: {r}");
            assert!(r["num_inliers"].as_u64().is_some_and(|n| n > 100), "{r}");
            assert!(r["quality"].is_object(), "{r}");
        }
        assert_eq!(
            json(&out_dir.join("run.json"))["options"]["output_layout"],
            layout
        );
        assert!(out_dir.join("points.ply").is_file());
    }
    // Without labels there is no probability to filter by.
    let m = maps_with("layout-world-minprob", "world");
    let (out, _) = localise(&m, &["--min-probability", "0.5"]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("xyz_world_nchw") && err.contains("--min-probability"),
        "{err}"
    );
}

#[test]
fn a_direct_pose_network_writes_its_pose() {
    let sc = sidecar();
    let centre: Vec<f64> = serde_json::from_value(sc["pose"]["centre"].clone()).expect("a centre");
    let m = maps_with("layout-pose", "pose");
    let text = info(&m);
    assert!(
        text.contains("layout pose_nc: a pose") && !text.contains("stride"),
        "{text}"
    );
    let (out, out_dir) = localise(&m, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let records = lines(&out_dir.join("poses.jsonl"));
    assert_eq!(records.len(), 2);
    for r in &records {
        assert_eq!(r["status"], "ok", "{r}");
        let c: Vec<f64> = serde_json::from_value(r["camera_centre"].clone()).expect("a centre");
        for k in 0..3 {
            assert!((c[k] - f64::from(centre[k] as f32)).abs() < 1e-9, "{r}");
        }
        assert_eq!(r["num_inliers"], 0);
        assert_eq!(r["iterations"], 0);
        assert!(r["quality"].is_null(), "{r}");
        assert!(r.get("scene_coordinates").is_none_or(Value::is_null), "{r}");
    }
    assert_eq!(
        json(&out_dir.join("run.json"))["options"]["output_layout"],
        "pose_nc"
    );
    let metrics = json(&out_dir.join("metrics.json"));
    assert_eq!(metrics["n_queries"], 2);
    assert_eq!(metrics["n_failed"], 0);
    assert_eq!(metrics["n_pixels"], 0);

    // One image, --json: the same record.
    let q = m.dir.join("queries/q1.png");
    let out = gucr(&["localise", "--map", path(&m.net), path(&q), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let single: Value = serde_json::from_slice(&out.stdout).expect("a JSON record");
    assert_eq!(single["camera_centre"], records[1]["camera_centre"]);
    assert!(single["quality"].is_null());
    let out = gucr(&["localise", "--map", path(&m.net), path(&q)]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("pose_nc: no RANSAC"), "{text}");
}
