//! Helpers shared by the `model_*` tests: fixtures, their sidecar, temp dirs.
#![allow(dead_code)] // each test binary uses a different subset

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use gucr_core::model::{Network, NetworkContract, NetworkOptions};
use gucr_core::nalgebra::{Matrix3, Vector3};
use gucr_core::unwhiten::InstanceStats;
use serde_json::Value;

const MODELS: [&str; 9] = [
    "conv1x1",
    "conv1x1_wrong_channels",
    "stride2",
    "dynamic",
    "dynamic_wrong_channels",
    "scene",
    "labels_world",
    "world",
    "pose",
];

/// The Python of the nearest `.venv` above this crate, if any.
pub fn venv_python() -> Option<PathBuf> {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|d| d.join(".venv/bin/python"))
        .find(|p| p.exists())
}

/// The fixtures folder, regenerating the models with the project's Python
/// (make_test_models.py) when one is missing.
pub fn fixtures() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        let missing = MODELS
            .iter()
            .map(|m| format!("{m}.onnx"))
            .chain(["models.json".to_owned()])
            .any(|f| !dir.join(f).exists());
        if missing {
            let python = venv_python().unwrap_or_else(|| "python3".into());
            let status = Command::new(&python)
                .arg(dir.join("make_test_models.py"))
                .status()
                .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
            assert!(
                status.success(),
                "make_test_models.py failed; install numpy and onnx (make setup)"
            );
        }
        dir
    })
}

/// The sidecar `models.json`.
pub fn sidecar() -> &'static Value {
    static JSON: OnceLock<Value> = OnceLock::new();
    JSON.get_or_init(|| {
        let text =
            std::fs::read_to_string(fixtures().join("models.json")).expect("read models.json");
        serde_json::from_str(&text).expect("parse models.json")
    })
}

/// The contract the generator wrote for a model.
pub fn contract(model: &str) -> NetworkContract {
    serde_json::from_value(sidecar()["contracts"][model].clone())
        .expect("models.json as make_test_models.py writes it")
}

/// Loads a fixture model with its contract; a missing ONNX Runtime fails
/// the test with the install message.
pub fn load(model: &str) -> Network {
    load_with(model, contract(model))
}

/// Loads a fixture model with a given contract.
pub fn load_with(model: &str, contract: NetworkContract) -> Network {
    let path = fixtures().join(format!("{model}.onnx"));
    Network::from_file(&path, contract, &NetworkOptions::default())
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The 1x1 convolution's weights: rows (4 logits, x, y, z) by RGB, and bias.
pub fn conv_weights() -> (Vec<[f32; 3]>, Vec<f32>) {
    let conv = &sidecar()["conv"];
    let rows = conv["weight_rows"]
        .as_array()
        .expect("models.json as make_test_models.py writes it")
        .iter()
        .map(|r| {
            let r: Vec<f32> = serde_json::from_value(r.clone())
                .expect("models.json as make_test_models.py writes it");
            [r[0], r[1], r[2]]
        })
        .collect();
    let bias = serde_json::from_value(conv["bias"].clone())
        .expect("models.json as make_test_models.py writes it");
    (rows, bias)
}

/// A 3x3 matrix from JSON rows.
pub fn matrix(rows: &Value) -> Matrix3<f64> {
    let r: Vec<Vec<f64>> =
        serde_json::from_value(rows.clone()).expect("models.json as make_test_models.py writes it");
    Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
}

/// A 3-vector from JSON.
pub fn vector(v: &Value) -> Vector3<f64> {
    let v: Vec<f64> =
        serde_json::from_value(v.clone()).expect("models.json as make_test_models.py writes it");
    Vector3::new(v[0], v[1], v[2])
}

/// The scene model's instance statistics.
pub fn scene_stats() -> Vec<InstanceStats> {
    sidecar()["scene"]["instances"]
        .as_array()
        .expect("models.json as make_test_models.py writes it")
        .iter()
        .map(|s| InstanceStats {
            label: u16::try_from(
                s["label"]
                    .as_u64()
                    .expect("models.json as make_test_models.py writes it"),
            )
            .expect("models.json as make_test_models.py writes it"),
            mean: vector(&s["mean"]),
            unwhitening: matrix(&s["unwhitening_rows"]),
            whitening: matrix(&s["whitening_rows"]),
        })
        .collect()
}

/// A fresh, empty temporary folder for one test (removed on drop).
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let k = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("gucr-{tag}-{}-{k}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create a temp dir");
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Creates an (empty) file, with its folders.
    pub fn touch(&self, relative: &str) -> PathBuf {
        let p = self.0.join(relative);
        std::fs::create_dir_all(p.parent().expect("a file in a folder"))
            .expect("create a temp folder");
        std::fs::write(&p, b"").expect("create a temp file");
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
