//! `gucr export` → `gucr import` → `gucr map build` → `gucr localise --oracle`
//! through the real binary, and its errors on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn gucr(args: &[&str], paths: &[&Path]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_gucr"));
    command.args(args);
    for p in paths {
        command.arg(p);
    }
    command.output().expect("the gucr binary runs")
}

fn ok(output: &Output) -> String {
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-cli-import-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn synth(dir: &Path) -> PathBuf {
    let d = dir.join("D");
    ok(&gucr(
        &[
            "synth", "--preset", "tiny", "--seed", "7", "--quiet", "--out",
        ],
        &[&d],
    ));
    d
}

#[test]
fn export_import_map_localise_in_every_format() {
    let dir = tempdir("chain");
    let d = synth(&dir);
    for format in ["opensfm", "colmap-text", "colmap-binary"] {
        let r = dir.join(format!("R-{format}"));
        let out = ok(&gucr(
            &["export", "--format", format, "--out"],
            &[&r, &d.join("database")],
        ));
        assert!(out.contains("40 shots"), "{out}");
        let imported = dir.join(format!("I-{format}"));
        let out = ok(&gucr(
            &["import", "--labels"],
            &[
                &r.join("labels"),
                Path::new("--label-table"),
                &r.join("labels.json"),
                Path::new("--out"),
                &imported,
                &r,
            ],
        ));
        assert!(out.contains("40 frames"), "{out}");
        let map = dir.join(format!("{format}.gmap"));
        ok(&gucr(&["map", "build", "--out"], &[&map, &imported]));
        let o = dir.join(format!("O-{format}"));
        ok(&gucr(
            &["localise", "--oracle", "--quiet", "--map"],
            &[&map, Path::new("--out"), &o, &d.join("queries/track")],
        ));
        let metrics: serde_json::Value =
            serde_json::from_slice(&std::fs::read(o.join("metrics.json")).expect("metrics"))
                .expect("metrics JSON");
        assert_eq!(metrics["n_failed"], 0, "{format}: {metrics}");
        let median = metrics["median_position_error_m"].as_f64().expect("median");
        assert!(median < 0.1, "{format}: median {median} m");
        let median = metrics["median_rotation_error_deg"]
            .as_f64()
            .expect("median");
        assert!(median < 1.0, "{format}: median {median} deg");
    }
    std::fs::remove_dir_all(&dir).expect("cleanup");
}

#[test]
fn bad_input_exits_1_naming_the_file() {
    let dir = tempdir("bad");
    let d = synth(&dir);
    let r = dir.join("R");
    ok(&gucr(
        &["export", "--format", "colmap-binary", "--out"],
        &[&r, &d.join("database")],
    ));
    let import = |labels: &Path, out: &str| {
        gucr(
            &["import", "--labels"],
            &[labels, Path::new("--out"), &dir.join(out), &r],
        )
    };
    // A missing labels folder.
    let missing = dir.join("no-such-labels");
    let output = import(&missing, "o1");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(&missing.display().to_string()), "{stderr}");
    // A label PNG of the wrong size.
    let png = r.join("labels/000003.png");
    std::fs::copy(d.join("queries/othercam/labels/000000.png"), &png).expect("copy");
    let output = import(&r.join("labels"), "o2");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(&png.display().to_string()), "{stderr}");
    assert!(stderr.contains("96x48"), "{stderr}");
    std::fs::remove_dir_all(&dir).expect("cleanup");
}
