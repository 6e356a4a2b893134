//! `gucr instances`: building instances derived from class labels and the
//! point cloud. On the tiny synthetic city with its true instances dropped
//! (the command drops them itself), the derived instances are compared with
//! the truth; the result is a dataset `gucr map build` takes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::dataset::Dataset;

fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "gucr failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(out: &Output) -> String {
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 test path")
}

/// The tiny city at 256x128 with 2 points per m² (its default 0.5 is too
/// sparse to tell buildings 1.5 m apart by distance alone).
fn city(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("instances_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("the test folder");
    ok(&gucr(&[
        "synth",
        "--preset",
        "tiny",
        "--seed",
        "7",
        "--width",
        "256",
        "--point-density",
        "2",
        "--query-frames",
        "2",
        "--out",
        p(&dir),
        "--quiet",
    ]));
    dir
}

#[test]
fn derived_instances_match_the_true_buildings_and_make_a_map() {
    let dir = city("derive");
    let db = dir.join("database");
    let out = dir.join("derived");
    let stdout = ok(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&out),
        "--truth",
        p(&db),
        "--quiet",
    ]));
    assert!(stdout.contains("against the truth"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("instances.json")).unwrap()).unwrap();
    let c = &report["comparison"];
    let truth = Dataset::open(&db).unwrap();
    let derived = Dataset::open(&out).unwrap();
    let true_instances = truth.labels().instance_ids().len();
    assert_eq!(
        report["dropped_instances"].as_u64(),
        Some(true_instances as u64)
    );
    // Measured 0.982 one-to-one (docs/import.md); no two buildings merged.
    assert!(c["one_to_one_fraction"].as_f64().unwrap() > 0.9, "{report}");
    assert_eq!(c["under_segmented"].as_u64(), Some(0), "{report}");
    assert_eq!(
        derived.labels().instance_ids().len(),
        report["instances"].as_u64().unwrap() as usize
    );
    // The classes survive; the building class exists once, as a class.
    let building: Vec<_> = derived
        .labels()
        .labels
        .iter()
        .filter(|l| l.class == "building" && !l.is_instance)
        .collect();
    assert_eq!(building.len(), 1);
    assert_eq!(derived.len(), truth.len());
    // The new targets are consistent with the labels: a map builds and
    // its instances are the derived ones.
    let map = dir.join("derived.gmap");
    ok(&gucr(&["map", "build", p(&out), "--out", p(&map)]));
    let info = ok(&gucr(&["map", "info", p(&map), "--json"]));
    let info: serde_json::Value = serde_json::from_str(&info).unwrap();
    assert_eq!(info["instances"], report["instances"], "{info}");
    assert_eq!(info["instances_with_stats"], report["instances"], "{info}");
    assert!(report["target_pixels"].as_u64().unwrap() > 0);
}

#[test]
fn bad_input_is_refused_with_the_fix() {
    let dir = city("bad");
    let db = dir.join("database");
    let err = fails(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&dir.join("o1")),
        "--class",
        "house",
    ]));
    assert!(
        err.contains("no class \"house\"") && err.contains("--class"),
        "{err}"
    );
    // A query set has no point cloud.
    let err = fails(&gucr(&[
        "instances",
        p(&dir.join("queries/track")),
        "--out",
        p(&dir.join("o2")),
    ]));
    assert!(err.contains("no points.ply"), "{err}");
    let err = fails(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&dir.join("o3")),
        "--link-m=-2",
    ]));
    assert!(err.contains("link_m"), "{err}");
    let err = fails(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&dir.join("o4")),
        "--truth",
        p(&dir.join("queries/track")),
    ]));
    assert!(err.contains("frames and camera"), "{err}");
    let err = fails(&gucr(&["instances", p(&db), "--out", p(&db)]));
    assert!(err.contains("source dataset"), "{err}");
}
