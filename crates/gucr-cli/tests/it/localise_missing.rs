//! A frame file missing from a query dataset fails that query only: its
//! poses.jsonl line says which file and what to do, the batch goes on and
//! exits 2, on the oracle path and the network path alike (a corrupt file
//! already behaved so). Dataset-level files still stop the batch.

use std::path::{Path, PathBuf};

use gucr_core::Camera;
use gucr_core::dataset::{DatasetSpec, DatasetWriter, DepthEncoding, Frame, ImageFormat, Plane};
use serde_json::Value;

use crate::localise_net::{gucr, labels, lines, maps_with, rgb, sidecar, stderr, truth};

fn p(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("localise_missing-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a test folder");
    dir
}

fn failed_reason(record: &Value) -> &str {
    assert_eq!(record["status"], "failed", "{record}");
    record["reason"].as_str().expect("a reason")
}

#[test]
fn oracle_batch_goes_on_past_a_missing_label_or_depth_image() {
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
    let (labels1, depth3) = (
        queries.join("labels/000001.png"),
        queries.join("depth/000003.png"),
    );
    std::fs::remove_file(&labels1).expect("as the test set up");
    std::fs::remove_file(&depth3).expect("as the test set up");
    let out = dir.join("out");
    let run = gucr(&[
        "localise",
        "--oracle",
        "--map",
        p(&map),
        p(&queries),
        "--out",
        p(&out),
        "--quiet",
    ]);
    assert_eq!(run.status.code(), Some(3), "{}", stderr(&run));
    let records = lines(&out.join("poses.jsonl"));
    let n = records.len();
    assert!(n > 4, "every query has a line: {n}");
    for (i, r) in records.iter().enumerate() {
        let index = r["index"].as_u64().expect("an index") as usize;
        match index {
            1 | 3 => {
                let (file, what) = if index == 1 {
                    (&labels1, "label image")
                } else {
                    (&depth3, "depth image")
                };
                let reason = failed_reason(r);
                assert!(reason.contains(p(file)), "line {i}: {reason}");
                assert!(reason.contains(what), "{reason}");
                assert!(reason.contains("restore the file"), "{reason}");
            }
            _ => assert_eq!(r["status"], "ok", "line {i}: {r}"),
        }
    }
    let metrics: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("metrics.json")).expect("metrics.json"),
    )
    .expect("JSON");
    assert_eq!(metrics["n_failed"], 2);
    assert_eq!(metrics["n_queries"], n);

    // A dataset-level file still stops the batch before it starts.
    std::fs::remove_file(queries.join("camera.json")).expect("as the test set up");
    let run = gucr(&[
        "localise",
        "--oracle",
        "--map",
        p(&map),
        p(&queries),
        "--out",
        p(&dir.join("out2")),
        "--quiet",
    ]);
    assert_eq!(run.status.code(), Some(1));
    assert!(stderr(&run).contains("camera.json"), "{}", stderr(&run));
}

#[test]
fn network_batch_goes_on_past_a_missing_image_or_depth() {
    let m = maps_with("missing", "scene");
    let root = m.dir.join("track");
    let writer = DatasetWriter::create(
        &root,
        DatasetSpec {
            name: "queries/track".into(),
            description: "three queries of the box room".into(),
            camera: Camera::equirectangular(128, 64),
            labels: labels(),
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::default(),
            generator: Value::Null,
        },
    )
    .expect("a dataset");
    let pose = truth(&sidecar());
    let mut frames = Vec::new();
    for k in 0..3u32 {
        let name = format!("{k:06}");
        writer
            .write_frame(
                &name,
                &rgb(128, 64, k),
                &Plane::filled(128, 64, 1),
                &Plane::filled(128, 64, 2.0),
            )
            .expect("a frame");
        frames.push(Frame {
            name,
            camera_from_world: pose,
        });
    }
    writer.finish(&frames, None).expect("finished");
    let (image1, depth2) = (
        root.join("images/000001.png"),
        root.join("depth/000002.png"),
    );
    std::fs::remove_file(&image1).expect("as the test set up");
    std::fs::remove_file(&depth2).expect("as the test set up");
    let out = m.dir.join("out");
    let run = gucr(&[
        "localise",
        "--map",
        p(&m.net),
        p(&root),
        "--out",
        p(&out),
        "--quiet",
    ]);
    assert_eq!(run.status.code(), Some(3), "{}", stderr(&run));
    let records = lines(&out.join("poses.jsonl"));
    assert_eq!(records.len(), 3);
    assert_eq!(records[0]["status"], "ok", "{}", records[0]);
    let reason = failed_reason(&records[1]);
    assert!(
        reason.contains(p(&image1)) && reason.contains("missing"),
        "{reason}"
    );
    assert!(reason.contains("restore the file"), "{reason}");
    let reason = failed_reason(&records[2]);
    assert!(
        reason.contains(p(&depth2)) && reason.contains("depth image"),
        "{reason}"
    );
    assert!(reason.contains("restore the file"), "{reason}");
}
