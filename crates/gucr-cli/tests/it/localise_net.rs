//! `gucr map add-network` and `gucr localise` with a network, through the
//! binary: the box-room fixture network `scene.onnx` (its output is the
//! whitened truth of a known pose, whatever the image) in a map with the
//! matching label table and statistics; a folder of images and a dataset
//! folder with ground truth; the refusals (no network, a contract for
//! another label table, a model that is not the contract's).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::dataset::{
    DatasetSpec, DatasetWriter, DepthEncoding, Frame, ImageFormat, Plane, encode_rgb,
};
use gucr_core::map::GMap;
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::unwhiten::InstanceStats;
use gucr_core::{Camera, Label, LabelTable, Pose};
use serde_json::Value;

pub(crate) fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

/// `gucr ARGS` run in the folder `cwd`.
fn gucr_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

pub(crate) fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../gucr-core/tests/fixtures")
}

pub(crate) fn sidecar() -> Value {
    let text = std::fs::read_to_string(fixtures().join("models.json"))
        .expect("models.json (crates/gucr-core/tests/fixtures/make_test_models.py writes it)");
    serde_json::from_str(&text).expect("models.json")
}

fn matrix(v: &Value) -> Matrix3<f64> {
    let r: Vec<Vec<f64>> = serde_json::from_value(v.clone()).expect("rows");
    Matrix3::from_fn(|i, j| r[i][j])
}

fn vector(v: &Value) -> Vector3<f64> {
    let v: Vec<f64> = serde_json::from_value(v.clone()).expect("a vector");
    Vector3::new(v[0], v[1], v[2])
}

/// The pose the scene model's output encodes.
pub(crate) fn truth(sc: &Value) -> Pose {
    let r = matrix(&sc["scene"]["camera_from_world_rows"]);
    Pose {
        rotation: Rotation3::from_matrix_unchecked(r),
        translation: vector(&sc["scene"]["translation"]),
    }
}

/// Sky (a class) and the two box-room instances of the scene model.
pub(crate) fn labels() -> LabelTable {
    LabelTable {
        labels: ["sky", "wall_000", "wall_001"]
            .iter()
            .enumerate()
            .map(|(i, n)| Label {
                id: u16::try_from(i).expect("3 labels"),
                name: (*n).into(),
                class: n.split('_').next().unwrap_or(n).into(),
                is_instance: i > 0,
                ignore: false,
            })
            .collect(),
    }
}

fn stats(sc: &Value) -> Vec<InstanceStats> {
    sc["scene"]["instances"]
        .as_array()
        .expect("instances")
        .iter()
        .map(|s| InstanceStats {
            label: u16::try_from(s["label"].as_u64().expect("a label")).expect("a label"),
            mean: vector(&s["mean"]),
            unwhitening: matrix(&s["unwhitening_rows"]),
            whitening: matrix(&s["whitening_rows"]),
        })
        .collect()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("localise_net-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a test folder");
    dir
}

pub(crate) fn rgb(width: u32, height: u32, seed: u32) -> Plane<[u8; 3]> {
    let mut p = Plane::filled(width, height, [0u8; 3]);
    for (k, v) in p.data.iter_mut().enumerate() {
        let k = u32::try_from(k).expect("small") ^ seed;
        *v = [(k * 7) as u8, (k * 13) as u8, (k * 29) as u8];
    }
    p
}

/// A map without a network (`map.gmap`), the scene contract
/// (`contract.json`) and the map with the network (`net.gmap`).
pub(crate) struct Maps {
    pub(crate) dir: PathBuf,
    plain: PathBuf,
    contract: PathBuf,
    pub(crate) net: PathBuf,
}

fn maps(tag: &str) -> Maps {
    maps_with(tag, "scene")
}

/// [`maps`] with another fixture model of the same box room (`world`,
/// `labels_world`, `pose`: the other output layouts).
pub(crate) fn maps_with(tag: &str, model: &str) -> Maps {
    let sc = sidecar();
    let dir = temp_dir(tag);
    let labels = labels();
    let stats = stats(&sc);
    let plain = dir.join("map.gmap");
    GMap::builder(&labels, Camera::equirectangular(128, 64), &stats)
        .build()
        .expect("a map")
        .write(&plain)
        .expect("written");
    let contract = dir.join("contract.json");
    std::fs::write(
        &contract,
        serde_json::to_vec_pretty(&sc["contracts"][model]).expect("JSON"),
    )
    .expect("written");
    let net = dir.join("net.gmap");
    let onnx = fixtures().join(format!("{model}.onnx"));
    let out = gucr(&[
        "map",
        "add-network",
        plain.to_str().expect("a UTF-8 path"),
        "--onnx",
        onnx.to_str().expect("a UTF-8 path"),
        "--contract",
        contract.to_str().expect("a UTF-8 path"),
        "--out",
        net.to_str().expect("a UTF-8 path"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    Maps {
        dir,
        plain,
        contract,
        net,
    }
}

pub(crate) fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .expect("poses.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

pub(crate) fn pose_of(record: &Value) -> Pose {
    serde_json::from_value(record["camera_from_world"].clone()).expect("a pose")
}

#[test]
fn a_folder_of_images_localises_with_the_maps_network() {
    let sc = sidecar();
    let m = maps("folder");
    let map = GMap::open(&m.net).expect("the map with a network");
    let contract = map.network_contract().expect("a contract");
    assert_eq!(contract.num_labels, 3);
    assert_eq!((map.input().width, map.input().height), (64, 32));
    assert_eq!(
        map.network_onnx().map(<[u8]>::len),
        Some(
            std::fs::metadata(fixtures().join("scene.onnx"))
                .expect("as the test set up")
                .len() as usize
        )
    );
    assert!(map.provenance()["network"]["onnx"].is_string());
    let info = gucr(&["map", "info", m.net.to_str().expect("a UTF-8 path")]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("input `image` 64x32")
            && text.contains(
                "layout labels_then_xyz_nchw: 3 labels + 3 whitened coordinates at stride 2"
            ),
        "{text}"
    );
    assert!(text.contains("network.contract"), "{text}");
    let info = gucr(&[
        "map",
        "info",
        "--json",
        m.net.to_str().expect("a UTF-8 path"),
    ]);
    let info: Value = serde_json::from_slice(&info.stdout).expect("JSON");
    assert_eq!(info["network_contract"], sc["contracts"]["scene"]);

    let queries = m.dir.join("queries");
    std::fs::create_dir_all(&queries).expect("as the test set up");
    for (k, (w, h)) in [(128, 64), (256, 128), (64, 32)].into_iter().enumerate() {
        let png = encode_rgb(&rgb(w, h, k as u32), ImageFormat::Png);
        std::fs::write(queries.join(format!("q{k}.png")), png).expect("as the test set up");
    }
    std::fs::write(queries.join("q3.png"), b"not a png").expect("as the test set up");
    std::fs::write(queries.join("notes.txt"), b"ignored").expect("as the test set up");
    let out_dir = m.dir.join("out");
    let out = gucr(&[
        "localise",
        "--map",
        m.net.to_str().expect("a UTF-8 path"),
        queries.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
        "--quiet",
        "--seed",
        "3",
    ]);
    // One query is unreadable: the batch goes on, exit status 2.
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let records = lines(&out_dir.join("poses.jsonl"));
    assert_eq!(records.len(), 4);
    let want = truth(&sc);
    for r in &records[..3] {
        assert_eq!(r["status"], "ok", "{r}");
        let pose = pose_of(r);
        assert!(pose.rotation_error_deg(&want) < 1e-3, "{r}");
        assert!(pose.position_error(&want) < 1e-3, "{r}");
        // No ground truth for a folder of images.
        assert!(r.get("position_error_m").is_none());
        let t = &r["timing_ms"];
        for stage in ["decode", "resize", "inference", "postprocess", "localise"] {
            assert!(t[stage].as_f64().is_some_and(|v| v >= 0.0), "{stage}: {r}");
        }
    }
    assert_eq!(records[3]["name"], "q3");
    assert_eq!(records[3]["status"], "failed");
    assert!(
        records[3]["reason"]
            .as_str()
            .expect("as the test set up")
            .contains("q3.png"),
        "{}",
        records[3]
    );
    let tum = std::fs::read_to_string(out_dir.join("poses.tum")).expect("as the test set up");
    assert_eq!(tum.lines().filter(|l| !l.starts_with('#')).count(), 3);
    let metrics: Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("metrics.json")).expect("as the test set up"),
    )
    .expect("as the test set up");
    assert_eq!(metrics["mode"], "network");
    assert_eq!(metrics["n_queries"], 4);
    assert_eq!(metrics["n_failed"], 1);
    assert!(metrics["ground_truth"].is_null());
    assert!(metrics["median_position_error_m"].is_null());
    assert_eq!(metrics["n_pixels"], 0);
    assert!(metrics["oracle_noise"].is_null());
}

#[test]
fn a_dataset_folder_gives_pose_and_scene_coordinate_metrics() {
    let sc = sidecar();
    let m = maps("dataset");
    let root = m.dir.join("track");
    let camera = Camera::equirectangular(128, 64);
    let writer = DatasetWriter::create(
        &root,
        DatasetSpec {
            name: "queries/track".into(),
            description: "two queries of the box room".into(),
            camera,
            labels: labels(),
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::default(),
            generator: Value::Null,
        },
    )
    .expect("a dataset");
    let want = truth(&sc);
    let moved = Pose {
        rotation: want.rotation,
        translation: want.translation + Vector3::new(2.0, 0.0, 0.0),
    };
    let mut frames = Vec::new();
    for (k, pose) in [want, moved, want].into_iter().enumerate() {
        let name = format!("{k:06}");
        writer
            .write_frame(
                &name,
                &rgb(128, 64, k as u32),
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
    // The third query's image is not of the dataset's camera.
    std::fs::write(
        root.join("images/000002.png"),
        encode_rgb(&rgb(64, 32, 9), ImageFormat::Png),
    )
    .expect("as the test set up");

    let out_dir = m.dir.join("out");
    let out = gucr(&[
        "localise",
        "--map",
        m.net.to_str().expect("a UTF-8 path"),
        root.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
        "--quiet",
        "--networks",
        "2",
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let records = lines(&out_dir.join("poses.jsonl"));
    assert_eq!(records.len(), 3);
    assert_eq!(records[2]["status"], "failed");
    let reason = records[2]["reason"].as_str().expect("a reason");
    assert!(
        reason.contains("000002.png") && reason.contains("64x32"),
        "{reason}"
    );
    assert!(
        records[0]["position_error_m"]
            .as_f64()
            .expect("as the test set up")
            < 1e-3
    );
    let moved_err = records[1]["position_error_m"]
        .as_f64()
        .expect("as the test set up");
    assert!((moved_err - 2.0).abs() < 1e-3, "{moved_err}");
    let metrics: Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("metrics.json")).expect("as the test set up"),
    )
    .expect("as the test set up");
    assert_eq!(metrics["n_queries"], 3);
    assert_eq!(metrics["n_failed"], 1);
    assert_eq!(metrics["ground_truth"], root.display().to_string());
    let median = metrics["median_position_error_m"]
        .as_f64()
        .expect("as the test set up");
    // Errors 0, 2 m and infinity (the failure).
    assert!((median - 2.0).abs() < 1e-3, "{median}");
    // Depth exists: every predicted instance pixel is scored.
    assert!(metrics["n_pixels"].as_u64().expect("as the test set up") > 0);
    // The cloud holds the localised queries' points with their errors
    // against the depth (the moved query's points are where the network
    // put them: the truth of the other pose, far from its own).
    let (cloud, extras) =
        gucr_core::ply::read_ply_with_extras(&out_dir.join("points.ply"), &["query", "error_m"])
            .expect("points.ply");
    let (query, error) = (
        extras[0].as_ref().expect("query"),
        extras[1].as_ref().expect("error_m"),
    );
    let n0 = records[0]["n_points"].as_u64().expect("n_points") as usize;
    assert!(n0 > 0);
    assert_eq!(
        cloud.len(),
        n0 + records[1]["n_points"].as_u64().expect("n_points") as usize
    );
    assert!(query.iter().all(|&q| q == 0.0 || q == 1.0));
    assert!(error.iter().all(|e| e.is_finite()));

    // Masks: `--mask` (any size over the frame) drops its pixels from the
    // correspondences and the scores, and run.json says which mask ran.
    let all_pixels = metrics["n_pixels"].as_u64().expect("n_pixels");
    let quarter = m.dir.join("quarter.png");
    image::GrayImage::from_fn(16, 8, |col, _| image::Luma([if col < 4 { 0 } else { 255 }]))
        .save(&quarter)
        .expect("a mask");
    let masked_dir = m.dir.join("out-masked");
    let localise = |extra: &[&str], out: &Path| {
        let mut a = vec![
            "localise",
            "--map",
            m.net.to_str().expect("a UTF-8 path"),
            root.to_str().expect("a UTF-8 path"),
            "--out",
            out.to_str().expect("a UTF-8 path"),
            "--quiet",
        ];
        a.extend_from_slice(extra);
        gucr(&a)
    };
    let out = localise(&["--mask", quarter.to_str().expect("UTF-8")], &masked_dir);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let read_json = |path: PathBuf| -> Value {
        serde_json::from_str(&std::fs::read_to_string(path).expect("a JSON file")).expect("JSON")
    };
    let masked = read_json(masked_dir.join("metrics.json"));
    let scored = masked["n_pixels"].as_u64().expect("n_pixels");
    assert!(
        scored > 0 && scored < all_pixels,
        "{scored} of {all_pixels}"
    );
    let run = read_json(masked_dir.join("run.json"));
    assert_eq!(run["options"]["mask"], quarter.display().to_string());

    // The dataset's own mask applies by default; --no-mask turns it off.
    image::GrayImage::new(128, 64)
        .save(root.join("mask.png"))
        .expect("a mask");
    let mut info = read_json(root.join("dataset.json"));
    info["mask"] = "mask.png".into();
    std::fs::write(root.join("dataset.json"), info.to_string()).expect("dataset.json");
    let out = localise(&[], &m.dir.join("out-dataset-mask"));
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let records = lines(&m.dir.join("out-dataset-mask").join("poses.jsonl"));
    assert!(
        records.iter().all(|r| r["status"] == "failed"),
        "{records:?}"
    );
    let out = localise(&["--no-mask"], &m.dir.join("out-no-mask"));
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let again = read_json(m.dir.join("out-no-mask").join("metrics.json"));
    assert_eq!(again["n_pixels"].as_u64(), Some(all_pixels));
}

#[test]
fn maps_without_a_fitting_network_are_refused() {
    let sc = sidecar();
    let m = maps("refusals");
    let queries = m.dir.join("queries");
    std::fs::create_dir_all(&queries).expect("as the test set up");
    std::fs::write(
        queries.join("q.png"),
        encode_rgb(&rgb(128, 64, 1), ImageFormat::Png),
    )
    .expect("as the test set up");
    let out_dir = m.dir.join("out");
    let out = gucr(&[
        "localise",
        "--map",
        m.plain.to_str().expect("a UTF-8 path"),
        queries.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("holds no network"),
        "{}",
        stderr(&out)
    );
    assert!(
        stderr(&out).contains("gucr map add-network"),
        "{}",
        stderr(&out)
    );

    let add = |onnx: &Path, contract: &Path, out: &Path| {
        gucr(&[
            "map",
            "add-network",
            m.plain.to_str().expect("a UTF-8 path"),
            "--onnx",
            onnx.to_str().expect("a UTF-8 path"),
            "--contract",
            contract.to_str().expect("a UTF-8 path"),
            "--out",
            out.to_str().expect("a UTF-8 path"),
        ])
    };
    // A contract for another label table.
    let mut other = sc["contracts"]["scene"].clone();
    other["num_labels"] = 4.into();
    let other_path = m.dir.join("other.json");
    std::fs::write(
        &other_path,
        serde_json::to_vec(&other).expect("as the test set up"),
    )
    .expect("as the test set up");
    let bad = m.dir.join("bad.gmap");
    let out = add(&fixtures().join("scene.onnx"), &other_path, &bad);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("4 labels"), "{}", stderr(&out));
    assert!(!bad.exists());
    // A model that does not match the contract (ONNX Runtime checks it).
    let out = add(&fixtures().join("conv1x1.onnx"), &m.contract, &bad);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("conv1x1.onnx"), "{}", stderr(&out));
    assert!(!bad.exists());
    // Not a contract at all.
    let out = add(
        &fixtures().join("scene.onnx"),
        &fixtures().join("scene.onnx"),
        &bad,
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("not a network contract"),
        "{}",
        stderr(&out)
    );
    // Ground truth of another city (another label table).
    let other_city = m.dir.join("other_city");
    let mut table = labels();
    table.labels.pop();
    let writer = DatasetWriter::create(
        &other_city,
        DatasetSpec {
            name: "queries/other".into(),
            description: "another city".into(),
            camera: Camera::equirectangular(128, 64),
            labels: table,
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::default(),
            generator: Value::Null,
        },
    )
    .expect("a dataset");
    writer.finish(&[], None).expect("finished");
    let out = gucr(&[
        "localise",
        "--map",
        m.net.to_str().expect("a UTF-8 path"),
        queries.to_str().expect("a UTF-8 path"),
        "--gt",
        other_city.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("another label table"),
        "{}",
        stderr(&out)
    );
    // An existing output is kept unless --overwrite.
    let out = add(&fixtures().join("scene.onnx"), &m.contract, &m.net);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--overwrite"), "{}", stderr(&out));
}

#[test]
fn a_single_image_prints_its_pose() {
    let sc = sidecar();
    let m = maps("single");
    let image = m.dir.join("q.png");
    std::fs::write(&image, encode_rgb(&rgb(128, 64, 4), ImageFormat::Png))
        .expect("as the test set up");
    let net = m.net.to_str().expect("a UTF-8 path");
    let path = image.to_str().expect("a UTF-8 path");
    // No --out: the pose is printed.
    let out = gucr(&["localise", "--map", net, path]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("localised") && text.contains("camera centre (world, m)"),
        "{text}"
    );
    let out = gucr(&["localise", "--map", net, path, "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let record: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(record["status"], "ok");
    assert_eq!(record["name"], "q");
    let want = truth(&sc);
    let pose = pose_of(&record);
    assert!(pose.rotation_error_deg(&want) < 1e-3, "{record}");
    assert!(pose.position_error(&want) < 1e-3, "{record}");
    // --oracle needs a dataset; a broken image is an error.
    let out = gucr(&["localise", "--oracle", "--map", net, path]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("dataset folder"), "{}", stderr(&out));
    std::fs::write(&image, b"not a png").expect("as the test set up");
    let out = gucr(&["localise", "--map", net, path]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("q.png"), "{}", stderr(&out));
}

/// The 1x1-convolution fixture network in a map of sky (label 0) and three
/// instances: its label logits are the normalised red, green, blue and
/// their mean, so a pure red image is sky at every pixel.
fn conv_map(dir: &Path) -> PathBuf {
    let sc = sidecar();
    let labels = LabelTable {
        labels: ["sky", "wall_000", "wall_001", "wall_002"]
            .iter()
            .enumerate()
            .map(|(i, n)| Label {
                id: u16::try_from(i).expect("4 labels"),
                name: (*n).into(),
                class: n.split('_').next().unwrap_or(n).into(),
                is_instance: i > 0,
                ignore: false,
            })
            .collect(),
    };
    let stats: Vec<InstanceStats> = (1..4u16)
        .map(|label| InstanceStats {
            label,
            mean: Vector3::new(f64::from(label) * 10.0, 0.0, 0.0),
            unwhitening: Matrix3::identity(),
            whitening: Matrix3::identity(),
        })
        .collect();
    let plain = dir.join("conv.gmap");
    GMap::builder(&labels, Camera::equirectangular(128, 64), &stats)
        .build()
        .expect("a map")
        .write(&plain)
        .expect("written");
    let contract = dir.join("conv.json");
    std::fs::write(
        &contract,
        serde_json::to_vec_pretty(&sc["contracts"]["conv1x1"]).expect("JSON"),
    )
    .expect("written");
    let net = dir.join("conv_net.gmap");
    let out = gucr(&[
        "map",
        "add-network",
        plain.to_str().expect("a UTF-8 path"),
        "--onnx",
        fixtures()
            .join("conv1x1.onnx")
            .to_str()
            .expect("a UTF-8 path"),
        "--contract",
        contract.to_str().expect("a UTF-8 path"),
        "--out",
        net.to_str().expect("a UTF-8 path"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    net
}

#[test]
fn an_all_sky_query_is_reported_and_the_batch_goes_on() {
    let dir = temp_dir("sky");
    let net = conv_map(&dir);
    let queries = dir.join("queries");
    std::fs::create_dir_all(&queries).expect("as the test set up");
    let red = Plane::filled(128, 64, [255u8, 0, 0]);
    std::fs::write(
        queries.join("a_sky.png"),
        encode_rgb(&red, ImageFormat::Png),
    )
    .expect("as the test set up");
    std::fs::write(
        queries.join("b_texture.png"),
        encode_rgb(&rgb(128, 64, 5), ImageFormat::Png),
    )
    .expect("as the test set up");
    std::fs::write(queries.join("c_broken.png"), b"\x89PNG broken").expect("as the test set up");
    let out_dir = dir.join("out");
    let mcap = dir.join("log.mcap");
    let out = gucr(&[
        "localise",
        "--map",
        net.to_str().expect("a UTF-8 path"),
        queries.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
        "--mcap",
        mcap.to_str().expect("a UTF-8 path"),
        "--quiet",
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let records = lines(&out_dir.join("poses.jsonl"));
    assert_eq!(records.len(), 3, "every query has its line");
    assert_eq!(records[0]["name"], "a_sky");
    assert_eq!(records[0]["status"], "failed");
    let reason = records[0]["reason"].as_str().expect("a reason");
    assert!(
        reason.contains("too few correspondences") && reason.contains("0 given"),
        "{reason}"
    );
    assert_eq!(records[0]["n_points"], 0);
    // The queries after it ran: the textured one through the whole chain
    // (its stages timed), the broken one reported with its file.
    assert!(
        records[1]["timing_ms"]["inference"].as_f64().is_some(),
        "{}",
        records[1]
    );
    assert!(
        records[1]["timing_ms"]["wait"].as_f64().is_some(),
        "{}",
        records[1]
    );
    assert_eq!(records[2]["status"], "failed");
    assert!(
        records[2]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("c_broken.png")),
        "{}",
        records[2]
    );
    let stderr = stderr(&out);
    assert!(stderr.contains("failed: a_sky"), "{stderr}");
    // The summary files exist even so.
    let metrics: Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("metrics.json")).expect("as the test set up"),
    )
    .expect("as the test set up");
    assert_eq!(metrics["n_queries"], 3);
    assert!(metrics["n_failed"].as_u64().is_some_and(|n| n >= 2));
    assert!(out_dir.join("points.ply").is_file() && mcap.is_file());
}

/// `dir/queries/` holding one 128x64 PNG named `name`.
fn one_image_folder(dir: &Path, name: &str) -> PathBuf {
    let queries = dir.join("queries");
    std::fs::create_dir_all(&queries).expect("a folder");
    std::fs::write(
        queries.join(name),
        encode_rgb(&rgb(128, 64, 4), ImageFormat::Png),
    )
    .expect("as the test set up");
    queries
}

#[test]
fn a_folder_without_out_goes_to_a_default_folder_that_is_never_overwritten_silently() {
    let m = maps("default-out");
    let queries = one_image_folder(&m.dir, "q.png");
    let work = m.dir.join("work");
    std::fs::create_dir_all(&work).expect("a folder");
    let net = m.net.to_str().expect("a UTF-8 path");
    let q = queries.to_str().expect("a UTF-8 path");
    // The command as the project describes it: no --out.
    let out = gucr_in(&work, &["localise", "--map", net, q]);
    assert!(out.status.success(), "{}", stderr(&out));
    let name = format!(
        "gucr-queries-{}",
        m.net.file_stem().expect("a map name").to_string_lossy()
    );
    let results = work.join(&name);
    assert!(stderr(&out).contains(&name), "{}", stderr(&out));
    assert!(results.join("poses.jsonl").is_file() && results.join("metrics.json").is_file());
    // Again: refused, naming both ways on.
    let out = gucr_in(&work, &["localise", "--map", net, q]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("--resume") && err.contains("--overwrite"),
        "{err}"
    );
    let out = gucr_in(&work, &["localise", "--map", net, q, "--overwrite"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = gucr_in(&work, &["localise", "--map", net, q, "--resume"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Run from inside the query folder, the results go beside it, not into it.
    let out = gucr_in(&queries, &["localise", "--map", net, "."]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(m.dir.join(&name).join("poses.jsonl").is_file());
    assert!(!queries.join(&name).exists());
}

#[test]
fn usage_errors_exit_2_and_partial_batches_3_as_the_help_says() {
    let out = gucr(&["localise", "--no-such-flag"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = gucr(&["localise"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = gucr(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("Exit status") && help.contains("2 usage error") && help.contains("3 some"),
        "{help}"
    );
}

#[test]
fn a_venv_in_the_working_directory_is_never_searched_for_onnx_runtime() {
    // A downloaded folder holding `.venv/.../onnxruntime/capi/libonnxruntime.so`
    // must not get its library loaded by running gucr inside it.
    let dir = std::env::temp_dir().join(format!("gucr-ortlib-cwd-{}", std::process::id()));
    let capi = dir.join(".venv/lib/python3.11/site-packages/onnxruntime/capi");
    std::fs::create_dir_all(&capi).unwrap();
    let planted = capi.join("libonnxruntime.so.1.99.0");
    std::fs::write(&planted, b"not a library").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gucr"))
        .current_dir(&dir)
        .env_remove("ORT_DYLIB_PATH")
        .arg("version")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("onnxruntime: "), "{text}");
    assert!(!text.contains(&dir.display().to_string()), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn hostile_files_in_a_query_folder_each_get_their_own_error_and_the_batch_goes_on() {
    let m = maps("hostile-queries");
    let queries = one_image_folder(&m.dir, "good.png");
    // A FIFO would block a read forever; /dev/zero would never end; a
    // 1 x 40,000 PNG would size the resize buffer from its height.
    let status = Command::new("mkfifo")
        .arg(queries.join("fifo.png"))
        .status()
        .expect("mkfifo runs");
    assert!(status.success());
    std::os::unix::fs::symlink("/dev/zero", queries.join("zero.png")).expect("a link");
    image::GrayImage::new(1, 40_000)
        .save(queries.join("long.png"))
        .expect("a PNG");
    // 1 GiB + 1 byte, sparse: refused before it is read into memory.
    std::fs::File::create(queries.join("huge.png"))
        .and_then(|f| f.set_len((1 << 30) + 1))
        .expect("a sparse file");
    let out_dir = m.dir.join("out");
    let out = gucr(&[
        "localise",
        "--map",
        m.net.to_str().expect("a UTF-8 path"),
        queries.to_str().expect("a UTF-8 path"),
        "--out",
        out_dir.to_str().expect("a UTF-8 path"),
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let text = std::fs::read_to_string(out_dir.join("poses.jsonl")).expect("poses.jsonl");
    let records: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    let reason = |name: &str| -> String {
        let r = records
            .iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no record for {name}: {text}"));
        assert_ne!(r["status"], "ok", "{name}: {r}");
        r["reason"].as_str().unwrap_or_default().to_owned()
    };
    assert_eq!(records.len(), 5, "{text}");
    for name in ["fifo", "zero"] {
        let why = reason(name);
        assert!(why.contains("not a regular file"), "{name}: {why}");
    }
    let why = reason("long");
    assert!(why.contains("GUCR_MAX_IMAGE_SIDE"), "{why}");
    let why = reason("huge");
    assert!(why.contains("GUCR_MAX_IMAGE_FILE_BYTES"), "{why}");
}
