//! `--refine labels`: the pose refinement from the labels after RANSAC,
//! through the binary. On a tiny city, oracle predictions at a stride-4
//! output grid with a network-like error pattern (per-building shifts plus
//! scatter): the refinement runs and is recorded per query and in run.json,
//! the map can carry it as its default and a run can switch it off, and the
//! per-pixel metrics (which score the predictions) do not change with it.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::localise_net::{gucr, lines, stderr};

fn p(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("localise_refine-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a test folder");
    dir
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("the file")).expect("JSON")
}

fn oracle(map: &Path, queries: &Path, out: &Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "localise",
        "--oracle",
        "--map",
        p(map),
        p(queries),
        "--out",
        p(out),
        "--output-stride",
        "4",
        "--noise-m",
        "1.5",
        "--shift-m",
        "0.6",
        // At stride 4 the tiny city's queries give 25-50 correspondences,
        // too few for the default threshold under 1.5 m scatter; the README's
        // oracle figures run at 6 degrees too.
        "--threshold-deg",
        "6",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let run = gucr(&args);
    assert!(run.status.success(), "{}", stderr(&run));
    json(&out.join("metrics.json"))
}

#[test]
fn label_refinement_runs_is_recorded_and_leaves_the_pixel_metrics() {
    let dir = temp_dir("oracle");
    let d = dir.join("D");
    let synth = gucr(&[
        "synth",
        "--preset",
        "tiny",
        "--seed",
        "7",
        "--out",
        p(&d),
        "--quiet",
    ]);
    assert!(synth.status.success(), "{}", stderr(&synth));
    let map = d.join("city.gmap");
    let build = gucr(&["map", "build", p(&d.join("database")), "--out", p(&map)]);
    assert!(build.status.success(), "{}", stderr(&build));
    let queries = d.join("queries/track");

    let plain = oracle(&map, &queries, &dir.join("none"), &["--refine", "none"]);
    let refined = oracle(&map, &queries, &dir.join("labels"), &["--refine", "labels"]);
    let run = json(&dir.join("labels/run.json"));
    assert_eq!(run["options"]["output_stride"], 4, "{run}");
    assert_eq!(run["options"]["shift_m"], 0.6);
    assert!(run["options"]["refine"]["gate_px"].is_number(), "{run}");
    assert!(json(&dir.join("none/run.json"))["options"]["refine"].is_null());

    // Every query has its report; most refinements are kept, each in
    // milliseconds, and a kept one never lowers the label agreement.
    let records = lines(&dir.join("labels/poses.jsonl"));
    let mut accepted = 0;
    for r in &records {
        assert_eq!(r["status"], "ok", "{r}");
        let report = &r["label_align"];
        assert!(report.is_object(), "{r}");
        assert!(r["timing_ms"]["refine"].as_f64().expect("a time") > 0.0);
        if report["accepted"] == true {
            accepted += 1;
            assert!(
                report["agreement_after"].as_f64() >= report["agreement_before"].as_f64(),
                "{report}"
            );
        }
    }
    assert!(
        2 * accepted >= records.len(),
        "{accepted} of {}",
        records.len()
    );
    for r in lines(&dir.join("none/poses.jsonl")) {
        assert!(r.get("label_align").is_none(), "{r}");
    }
    // The pixel metrics score the predictions, the same with or without.
    for k in [
        "pct_within_0_5m",
        "pct_within_1m",
        "pct_within_3m",
        "mean_dist_within_3m",
    ] {
        assert_eq!(plain[k], refined[k], "{k}");
    }
    assert!(plain["pct_within_3m"].as_f64().expect("a share") > 0.0);
    // Whether the refinement makes poses more accurate is measured, not asserted: with the
    // oracle's error pattern it roughly halves the median, with the current networks it does
    // not (README.md), and on the tiny preset's 32x16 grid it moves kept poses by metres. This
    // test holds its contract: reports recorded, a pose kept only when the label agreement
    // does not drop, pixel metrics untouched, the map's default honoured.

    // The map's default: set it, read it back, use it, switch it off.
    let with = dir.join("refine.gmap");
    let set = gucr(&[
        "map",
        "ransac",
        p(&map),
        "--refine",
        "labels",
        "--out",
        p(&with),
    ]);
    assert!(set.status.success(), "{}", stderr(&set));
    let shown = gucr(&["map", "ransac", p(&with)]);
    let shown: Value = serde_json::from_slice(&shown.stdout).expect("JSON");
    assert!(shown["label_align"]["gate_px"].is_number(), "{shown}");
    let old: Value =
        serde_json::from_slice(&gucr(&["map", "ransac", p(&map)]).stdout).expect("JSON");
    assert!(old["label_align"].is_null(), "{old}");
    // Changing RANSAC keeps the refinement setting.
    let changed = dir.join("refine2.gmap");
    let set = gucr(&[
        "map",
        "ransac",
        p(&with),
        "--threshold-deg",
        "2",
        "--out",
        p(&changed),
    ]);
    assert!(set.status.success(), "{}", stderr(&set));
    let shown: Value =
        serde_json::from_slice(&gucr(&["map", "ransac", p(&changed)]).stdout).expect("JSON");
    assert_eq!(shown["threshold_deg"], 2.0);
    assert!(shown["label_align"].is_object(), "{shown}");

    let by_default = oracle(&with, &queries, &dir.join("default"), &[]);
    assert_eq!(
        by_default["median_position_error_m"],
        refined["median_position_error_m"]
    );
    let off = oracle(&with, &queries, &dir.join("off"), &["--refine", "none"]);
    assert_eq!(
        off["median_position_error_m"],
        plain["median_position_error_m"]
    );

    // Bad input is refused with what to do.
    let bad = gucr(&[
        "localise",
        "--oracle",
        "--map",
        p(&map),
        p(&queries),
        "--out",
        p(&dir.join("bad")),
        "--output-stride",
        "3",
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(stderr(&bad).contains("--output-stride"), "{}", stderr(&bad));
}
