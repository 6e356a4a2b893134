//! `gucr synth` through the real binary.

use std::path::PathBuf;
use std::process::Command;

use gucr_core::dataset::Dataset;

fn gucr() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-cli-synth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn tiny_preset_writes_database_and_three_query_sets() {
    let out = tempdir("tiny");
    let result = gucr()
        .args([
            "synth", "--preset", "tiny", "--seed", "7", "--quiet", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(
        result.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert!(stdout.contains("buildings"), "{stdout}");
    assert!(stdout.contains("rays/s"), "{stdout}");
    let db = Dataset::open(out.join("database")).unwrap();
    assert_eq!(db.len(), 40);
    assert!(
        db.load_point_cloud()
            .unwrap()
            .is_some_and(|c| !c.is_empty())
    );
    for set in ["track", "missing", "othercam", "yaw"] {
        let q = Dataset::open(out.join("queries").join(set)).unwrap();
        assert_eq!(q.len(), 12, "{set}");
        assert!(
            out.join("queries")
                .join(set)
                .join("images/000000.png")
                .is_file()
        );
        q.load_rgb(11).unwrap();
        q.load_labels(11).unwrap();
    }
    let othercam = Dataset::open(out.join("queries/othercam")).unwrap();
    assert_ne!(othercam.camera(), db.camera());

    // A second run into the same folder refuses, naming the dataset ...
    let again = gucr()
        .args([
            "synth", "--preset", "tiny", "--seed", "7", "--quiet", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!again.status.success());
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(stderr.contains("dataset.json"), "{stderr}");
    // ... unless asked to overwrite; --width sets the size (height = width / 2).
    let resized = gucr()
        .args([
            "synth",
            "--preset",
            "tiny",
            "--seed",
            "7",
            "--quiet",
            "--overwrite",
        ])
        .args(["--width", "64", "--query-frames", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        resized.status.success(),
        "{}",
        String::from_utf8_lossy(&resized.stderr)
    );
    let db = Dataset::open(out.join("database")).unwrap();
    assert_eq!((db.camera().width(), db.camera().height()), (64, 32));
    assert_eq!(Dataset::open(out.join("queries/track")).unwrap().len(), 2);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn bad_flags_are_refused() {
    let out = tempdir("bad");
    let result = gucr()
        .args(["synth", "--preset", "huge", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!result.status.success());
    assert!(String::from_utf8_lossy(&result.stderr).contains("tiny, small, large or xlarge"));
    let result = gucr()
        .args(["synth", "--preset", "tiny", "--width", "0", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!result.status.success());
    assert!(String::from_utf8_lossy(&result.stderr).contains("resolution"));
    assert!(!out.exists());
}
