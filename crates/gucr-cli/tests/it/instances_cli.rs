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
    city_with_density(name, "2")
}

fn city_with_density(name: &str, density: &str) -> PathBuf {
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
        density,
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
fn a_sparse_cloud_gets_its_splat_radius_from_its_density() {
    let dir = city_with_density("sparse", "0.3");
    let db = dir.join("database");
    let report = |out: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join("instances.json")).unwrap()).unwrap()
    };
    let (auto_out, zero_out) = (dir.join("auto"), dir.join("zero"));
    let stdout = ok(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&auto_out),
        "--quiet",
    ]));
    assert!(
        stdout.contains("chosen from the cloud's density"),
        "{stdout}"
    );
    ok(&gucr(&[
        "instances",
        p(&db),
        "--out",
        p(&zero_out),
        "--splat-radius",
        "0",
        "--quiet",
    ]));
    let (auto, zero) = (report(&auto_out), report(&zero_out));
    let splat = &auto["splat"];
    assert_eq!(splat["auto"], true, "{auto}");
    assert_eq!(zero["splat"]["auto"], false);
    let radius = splat["radius"].as_u64().unwrap();
    // The rule: the smallest radius tried whose coverage reaches 75%, or 8.
    let measured = splat["measured"].as_array().unwrap();
    let last = measured.last().unwrap().as_array().unwrap();
    assert_eq!(last[0].as_u64(), Some(radius), "{splat}");
    assert!(last[1].as_f64().unwrap() >= 0.75 || radius == 8, "{splat}");
    assert!(
        measured[..measured.len() - 1]
            .iter()
            .all(|m| m[1].as_f64().unwrap() < 0.75),
        "{splat}"
    );
    // 0.3 points per m² leaves most instance pixels without a point of their own.
    assert!(radius > 0, "{splat}");
    let targets = |r: &serde_json::Value| r["target_pixels"].as_u64().unwrap();
    assert!(
        targets(&auto) > 2 * targets(&zero),
        "{} vs {}",
        targets(&auto),
        targets(&zero)
    );
    let info = Dataset::open(&auto_out).unwrap();
    assert_eq!(
        info.info().generator["splat"]["radius"].as_u64(),
        Some(radius)
    );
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
