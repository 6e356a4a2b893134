//! The results folder of `gucr localise --oracle` on a tiny synthetic city,
//! through the binary: the cumulative cloud (`points.ply`), the per-query
//! scene-coordinate counts, `--resume` after a crash (torn files, kill -9)
//! and `gucr eval`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;

fn gucr<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A tiny city (seed 7) with its map, made once per test run.
fn city() -> &'static Path {
    static CITY: OnceLock<PathBuf> = OnceLock::new();
    CITY.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("localise_outputs-city");
        let _ = std::fs::remove_dir_all(&dir);
        let d = dir.join("D");
        let out = gucr(&[
            "synth".as_ref(),
            "--preset".as_ref(),
            "tiny".as_ref(),
            "--seed".as_ref(),
            "7".as_ref(),
            "--out".as_ref(),
            d.as_os_str(),
            "--quiet".as_ref(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        for (name, extra) in [("city.gmap", None), ("cuboids.gmap", Some("--cuboids"))] {
            let mut args = vec![
                "map".into(),
                "build".into(),
                d.join("database").into_os_string(),
                "--out".into(),
                d.join(name).into_os_string(),
            ];
            args.extend(extra.map(Into::into));
            let out = gucr(&args);
            assert!(out.status.success(), "{}", stderr(&out));
        }
        d
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("a folder");
    for entry in std::fs::read_dir(from).expect("a folder") {
        let entry = entry.expect("an entry");
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).expect("copied");
        }
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("localise_outputs-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a test folder");
    dir
}

/// `gucr localise --oracle` of the track queries with some noise, into `out`.
fn localise(out: &Path, extra: &[&str]) -> Output {
    let d = city();
    let mut args: Vec<std::ffi::OsString> = vec![
        "localise".into(),
        "--oracle".into(),
        "--map".into(),
        d.join("city.gmap").into(),
        d.join("queries/track").into(),
        "--out".into(),
        out.into(),
        "--noise-m".into(),
        "0.3".into(),
        "--label-error".into(),
        "0.05".into(),
        "--quiet".into(),
        "--points-per-query".into(),
        "200".into(),
    ];
    args.extend(extra.iter().map(Into::into));
    gucr(&args)
}

fn records(out: &Path) -> Vec<Value> {
    std::fs::read_to_string(out.join("poses.jsonl"))
        .expect("poses.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

fn metrics(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).expect("metrics"))
        .expect("JSON")
}

const KEYS: [&str; 10] = [
    "n_queries",
    "n_failed",
    "median_position_error_m",
    "median_rotation_error_deg",
    "p95_position_error_m",
    "p95_rotation_error_deg",
    "pct_within_0_5m",
    "pct_within_1m",
    "pct_within_3m",
    "mean_dist_within_3m",
];

#[test]
fn the_batch_writes_a_cloud_of_predicted_scene_coordinates() {
    let out = temp_dir("cloud");
    let o = localise(&out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let recs = records(&out);
    assert_eq!(recs.len(), 12);
    let (cloud, extras) =
        gucr_core::ply::read_ply_with_extras(&out.join("points.ply"), &["query", "error_m"])
            .expect("points.ply");
    let query = extras[0].as_ref().expect("a query column");
    let error = extras[1].as_ref().expect("an error_m column");
    let total: u64 = recs
        .iter()
        .map(|r| r["n_points"].as_u64().expect("n_points"))
        .sum();
    assert_eq!(cloud.len() as u64, total);
    // At most 200 points per query, every query present, in index order.
    for (k, r) in recs.iter().enumerate() {
        assert_eq!(r["index"], k);
        let n = r["n_points"].as_u64().expect("n_points");
        assert!(n > 0 && n <= 200, "{r}");
        let here = query.iter().filter(|&&q| q == k as f64).count() as u64;
        assert_eq!(here, n);
    }
    // Label colours are the fixed palette; labels are instances.
    for (l, c) in cloud.labels.iter().zip(&cloud.colours) {
        assert_eq!(*c, gucr_core::ply::label_colour(*l));
    }
    assert_ne!(
        gucr_core::ply::label_colour(7),
        gucr_core::ply::label_colour(8)
    );
    // 0.3 m RMS noise (and 5% wrong labels): most errors are small, all known.
    assert!(error.iter().all(|e| e.is_finite() && *e >= 0.0));
    let small = error.iter().filter(|&&e| e < 1.0).count();
    assert!(small * 10 > error.len() * 8, "{small} of {}", error.len());
    // The per-query counts pool into the file's pixel metrics.
    let m = metrics(&out);
    let n_pixels: u64 = recs
        .iter()
        .map(|r| r["scene_coordinates"]["n_pixels"].as_u64().expect("counts"))
        .sum();
    assert_eq!(m["n_pixels"].as_u64(), Some(n_pixels));
    let within: u64 = recs
        .iter()
        .map(|r| {
            r["scene_coordinates"]["n_within_1m"]
                .as_u64()
                .expect("counts")
        })
        .sum();
    let pct = m["pct_within_1m"].as_f64().expect("a figure");
    assert!((pct - 100.0 * within as f64 / n_pixels as f64).abs() < 1e-9);

    // `--points FILE` moves the cloud, `--no-points` drops it.
    let elsewhere = out.join("elsewhere/cloud.ply");
    let o = localise(
        &out.join("b"),
        &["--points", elsewhere.to_str().expect("UTF-8")],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(elsewhere.is_file() && !out.join("b/points.ply").exists());
    let o = localise(&out.join("c"), &["--no-points"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out.join("c/points.ply").exists());
}

fn poses(out: &Path) -> Vec<(String, Value)> {
    records(out)
        .into_iter()
        .map(|r| {
            (
                r["name"].as_str().expect("a name").to_owned(),
                r["camera_from_world"].clone(),
            )
        })
        .collect()
}

/// The same queries with the same poses. Equal seeds give equal RANSAC
/// samples; sums in the pose engine may run in another order on another
/// run, so the last bits may differ.
fn assert_same_poses(a: &Path, b: &Path) {
    let (a, b) = (poses(a), poses(b));
    assert_eq!(a.len(), b.len());
    for ((na, pa), (nb, pb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        let flat = |p: &Value| -> Vec<f64> {
            ["quaternion_wxyz", "translation"]
                .iter()
                .flat_map(|k| {
                    p[k].as_array()
                        .expect("numbers")
                        .iter()
                        .map(|v| v.as_f64().expect("a number"))
                })
                .collect()
        };
        for (x, y) in flat(pa).iter().zip(flat(pb)) {
            assert!((x - y).abs() < 1e-9, "{na}: {pa} against {pb}");
        }
    }
}

/// Figures that agree to 1e-9 (relative), nulls alike.
fn assert_same_figures(a: &Value, b: &Value) {
    for key in KEYS {
        match (a[key].as_f64(), b[key].as_f64()) {
            (Some(x), Some(y)) => assert!(
                (x - y).abs() <= 1e-9 * x.abs().max(1.0),
                "{key}: {x} against {y}"
            ),
            _ => assert_eq!(a[key], b[key], "{key}"),
        }
    }
}

#[test]
fn a_torn_batch_resumes_to_the_same_results() {
    let dir = temp_dir("resume");
    let whole = dir.join("whole");
    let o = localise(&whole, &["--seed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));

    // A crash after 5 queries: 5 whole lines and a torn sixth, a torn point
    // chunk, no summary files (a crash leaves only the journal).
    let torn = dir.join("torn");
    let o = localise(&torn, &["--seed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(torn.join("poses.jsonl")).expect("jsonl");
    let lines: Vec<&str> = text.lines().collect();
    let mut cut = lines[..5].join("\n");
    cut.push('\n');
    cut.push_str(&lines[5][..lines[5].len() / 2]);
    std::fs::write(torn.join("poses.jsonl"), cut).expect("written");
    let mut chunks = std::fs::read(torn.join("points.partial")).expect("chunks");
    chunks.truncate(chunks.len() / 2);
    std::fs::write(torn.join("points.partial"), chunks).expect("written");
    for f in ["metrics.json", "poses.tum", "points.ply"] {
        std::fs::remove_file(torn.join(f)).expect("removed");
    }
    // Resuming with other options is refused, naming the manifest.
    let o = localise(&torn, &["--seed", "6", "--resume"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("run.json") && stderr(&o).contains("another run"),
        "{}",
        stderr(&o)
    );

    let o = localise(&torn, &["--seed", "5", "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Queries whose point chunk was torn off are done again.
    let e = stderr(&o);
    let done: usize = e
        .split("resuming: ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{e}"));
    assert!(
        (1..=5).contains(&done) && e.contains("of 12 queries already done"),
        "{e}"
    );
    assert_same_poses(&torn, &whole);
    assert_same_figures(&metrics(&whole), &metrics(&torn));
    assert_eq!(
        std::fs::read(torn.join("points.ply")).expect("points"),
        std::fs::read(whole.join("points.ply")).expect("points")
    );
    // Nothing left to do: resuming a finished batch changes nothing.
    let o = localise(&torn, &["--seed", "5", "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("12 of 12 queries already done"),
        "{}",
        stderr(&o)
    );
    assert_same_poses(&torn, &whole);
}

/// The pose options a batch ran with, as `run.json` records them.
fn pose_options(out: &Path) -> Value {
    let run: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).expect("run.json"))
            .expect("JSON");
    run["options"]["pose"].clone()
}

#[test]
fn paper_and_solver_flags_reach_the_pose_engine() {
    let dir = temp_dir("paper-solver");
    // --paper: the paper's pipeline, EPnP(6) x 1000, 0.22 deg, no LO, no LM.
    let paper = dir.join("paper");
    let o = localise(&paper, &["--paper"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pose = pose_options(&paper);
    assert_eq!(
        pose["ransac"]["solver"],
        serde_json::json!({"epnp": {"sample_size": 6}}),
        "{pose}"
    );
    assert_eq!(pose["ransac"]["max_iterations"], 1000);
    assert_eq!(pose["ransac"]["threshold_deg"], 0.22);
    assert_eq!(pose["ransac"]["adaptive"], false);
    assert_eq!(pose["ransac"]["local_optimisation"], false);
    assert_eq!(pose["refine"]["enabled"], false);
    assert_eq!(
        metrics(&paper)["ransac"]["solver"],
        pose["ransac"]["solver"]
    );
    // Every query localised, each run exactly 1000 iterations.
    for r in records(&paper) {
        assert_eq!(r["status"], "ok", "{r}");
        assert_eq!(r["iterations"], 1000, "{r}");
    }

    // --solver alone keeps gucr's pipeline (LO, LM) with that sampler.
    let epnp5 = dir.join("epnp5");
    let o = localise(&epnp5, &["--solver", "epnp5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pose = pose_options(&epnp5);
    assert_eq!(
        pose["ransac"]["solver"],
        serde_json::json!({"epnp": {"sample_size": 5}}),
        "{pose}"
    );
    assert_eq!(pose["ransac"]["local_optimisation"], true);
    assert_eq!(pose["refine"]["enabled"], true);
    let p3p = pose_options(&{
        let out = dir.join("p3p");
        let o = localise(&out, &["--solver", "p3p"]);
        assert!(o.status.success(), "{}", stderr(&o));
        out
    });
    assert_eq!(p3p["ransac"]["solver"], "p3p");

    // --paper fixes the solver: both together are refused.
    let o = localise(&dir.join("both"), &["--paper", "--solver", "p3p"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--solver"), "{}", stderr(&o));
}

#[test]
fn a_killed_batch_resumes_without_loss_or_duplicates() {
    let dir = temp_dir("kill");
    let whole = dir.join("whole");
    let o = localise(&whole, &["--paper"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let killed = dir.join("killed");
    let d = city();
    let mut child = Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(["localise", "--oracle", "--map"])
        .arg(d.join("city.gmap"))
        .arg(d.join("queries/track"))
        .arg("--out")
        .arg(&killed)
        .args(["--noise-m", "0.3", "--label-error", "0.05", "--quiet"])
        .args(["--points-per-query", "200", "--paper"])
        .spawn()
        .expect("gucr starts");
    // Kill it as soon as the journal has a line (or it ended first).
    for _ in 0..2000 {
        let lines =
            std::fs::read_to_string(killed.join("poses.jsonl")).map_or(0, |t| t.lines().count());
        if lines > 0 || child.try_wait().ok().flatten().is_some() {
            break;
        }
        #[allow(clippy::disallowed_methods)] // polls another process's file: no event to wait on
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    let o = localise(&killed, &["--paper", "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_poses(&killed, &whole);
    assert_same_figures(&metrics(&whole), &metrics(&killed));
}

#[test]
fn eval_recomputes_the_metrics_and_refuses_foreign_results() {
    let out = temp_dir("eval");
    let o = localise(&out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = metrics(&out);
    std::fs::remove_file(out.join("metrics.json")).expect("removed");
    let d = city();
    let o = gucr(&[
        "eval".as_ref(),
        out.as_os_str(),
        "--gt".as_ref(),
        d.join("queries/track").as_os_str(),
        "--map".as_ref(),
        d.join("city.gmap").as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("position error: median"));
    let after = metrics(&out);
    // Both come from the poses as written in poses.jsonl: equal, not close.
    for key in KEYS {
        assert_eq!(before[key], after[key], "{key}");
    }
    assert!(after.get("queries_per_s").is_some());
    // Another map.
    let o = gucr(&[
        "eval".as_ref(),
        out.as_os_str(),
        "--map".as_ref(),
        d.join("cuboids.gmap").as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("another map"), "{}", stderr(&o));
    // A ground truth without one of these queries.
    let gt = out.join("gt");
    copy_dir(&d.join("queries/track"), &gt);
    let mut poses: Value =
        serde_json::from_str(&std::fs::read_to_string(gt.join("poses.json")).expect("poses"))
            .expect("JSON");
    let last = poses["frames"]
        .as_array_mut()
        .expect("frames")
        .pop()
        .expect("a frame");
    std::fs::write(gt.join("poses.json"), poses.to_string()).expect("written");
    let mut info: Value =
        serde_json::from_str(&std::fs::read_to_string(gt.join("dataset.json")).expect("info"))
            .expect("JSON");
    info["frame_count"] = 11.into();
    std::fs::write(gt.join("dataset.json"), info.to_string()).expect("written");
    let o = gucr(&[
        "eval".as_ref(),
        out.as_os_str(),
        "--gt".as_ref(),
        gt.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("has no frame") && e.contains(last["name"].as_str().expect("a name")),
        "{e}"
    );
    // A query missing from poses.jsonl.
    let text = std::fs::read_to_string(out.join("poses.jsonl")).expect("jsonl");
    let kept: Vec<&str> = text.lines().skip(1).collect();
    std::fs::write(out.join("poses.jsonl"), kept.join("\n") + "\n").expect("written");
    let o = gucr(&["eval".as_ref(), out.as_os_str()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("poses.jsonl") && e.contains("misses 1"), "{e}");
    // Not a results folder.
    let o = gucr(&["eval".as_ref(), d.as_os_str()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("run.json"), "{}", stderr(&o));
}
