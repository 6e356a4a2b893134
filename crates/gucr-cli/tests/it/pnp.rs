//! `gucr pnp` end to end: the real binary on `.npy` files written here.
//!
//! Each test writes a small seeded problem with a known pose, runs the binary
//! and checks the printed pose, or checks that bad input ends with exit
//! status 1 and a message naming the offending file.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::pose::problems::{Coverage, Problem, ProblemSpec, generate};
use gucr_core::{Camera, Pose};
use nalgebra::Vector3;
use serde_json::Value;

/// A fresh directory for one test.
fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("pnp-cli")
        .join(test);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

/// Writes a C-order `.npy` (version 1.0) of the given type string and raw
/// little-endian bytes: written independently of the binary's own writer so
/// that the reader is checked against the format, not against itself.
fn write_npy_raw(path: &Path, descr: &str, shape: &[usize], data: &[u8]) {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    fs::write(path, bytes).expect("writable scratch file");
}

fn write_f64<const C: usize>(path: &Path, rows: &[[f64; C]]) {
    let data: Vec<u8> = rows
        .iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    write_npy_raw(path, "<f8", &[rows.len(), C], &data);
}

fn write_f32<const C: usize>(path: &Path, rows: &[[f64; C]]) {
    let data: Vec<u8> = rows
        .iter()
        .flatten()
        .flat_map(|&x| (x as f32).to_le_bytes())
        .collect();
    write_npy_raw(path, "<f4", &[rows.len(), C], &data);
}

fn rows3(v: &[Vector3<f64>]) -> Vec<[f64; 3]> {
    v.iter().map(|p| [p.x, p.y, p.z]).collect()
}

fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 scratch path")
}

/// Runs gucr and parses its JSON, failing the test with stderr otherwise.
fn gucr_json(args: &[&str]) -> Value {
    let out = gucr(args);
    assert!(
        out.status.success(),
        "gucr {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn printed_pose(report: &Value) -> Pose {
    serde_json::from_value(report["pose"].clone()).expect("pose is {quaternion_wxyz, translation}")
}

fn sphere_problem(n: usize, seed: u64) -> Problem {
    generate(
        &ProblemSpec {
            n,
            outlier_ratio: 0.4,
            noise_deg: 0.02,
            coverage: Coverage::Sphere,
            ..ProblemSpec::default()
        },
        seed,
    )
}

/// Bearings, points, camera: the files of one problem.
struct Files {
    bearings: PathBuf,
    points: PathBuf,
}

fn write_sphere(dir: &Path, problem: &Problem) -> Files {
    let files = Files {
        bearings: dir.join("bearings.npy"),
        points: dir.join("points.npy"),
    };
    write_f64(&files.bearings, &rows3(&problem.bearings));
    write_f64(&files.points, &rows3(&problem.points));
    files
}

fn expect_failure(args: &[&str], must_name: &Path, must_say: &str) {
    let out = gucr(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "exit status; stderr: {stderr}");
    assert!(
        stderr.contains(path_str(must_name)),
        "stderr names {}: {stderr}",
        must_name.display()
    );
    assert!(
        stderr.contains(must_say),
        "stderr says {must_say:?}: {stderr}"
    );
    assert!(out.stdout.is_empty(), "no JSON on failure");
}

#[test]
fn bearings_on_the_whole_sphere_give_the_true_pose() {
    let dir = scratch("sphere");
    let problem = sphere_problem(300, 11);
    assert!(
        problem.bearings.iter().any(|b| b.z < 0.0),
        "points behind the camera"
    );
    let f = write_sphere(&dir, &problem);
    let mask = dir.join("mask.npy");
    let errors = dir.join("errors.npy");
    let report = gucr_json(&[
        "pnp",
        "--bearings",
        path_str(&f.bearings),
        "--points",
        path_str(&f.points),
        "--no-adaptive",
        "--iterations",
        "200",
        "--seed",
        "3",
        "--repeat",
        "3",
        "--inliers-out",
        path_str(&mask),
        "--errors-out",
        path_str(&errors),
    ]);
    let pose = printed_pose(&report);
    assert!(pose.rotation_error_deg(&problem.pose) < 0.05, "{report}");
    assert!(pose.position_error(&problem.pose) < 0.05, "{report}");
    let centre: Vec<f64> =
        serde_json::from_value(report["camera_centre_in_world"].clone()).unwrap();
    let truth = problem.pose.centre_in_world();
    assert!((Vector3::new(centre[0], centre[1], centre[2]) - truth).norm() < 0.05);
    assert_eq!(
        report["iterations"], 200,
        "--no-adaptive runs exactly --iterations"
    );
    assert_eq!(report["num_correspondences"], 300);
    let true_inliers = problem.is_inlier.iter().filter(|&&b| b).count();
    let found = report["num_inliers"].as_u64().unwrap() as usize;
    assert!(
        found.abs_diff(true_inliers) <= 3,
        "{found} vs {true_inliers}"
    );
    assert_eq!(report["timing"]["all_secs"].as_array().unwrap().len(), 3);
    assert!(report["timing"]["median_secs"].as_f64().unwrap() > 0.0);

    // The mask: 300 one-byte booleans after the header, mostly the true inliers.
    let bytes = fs::read(&mask).unwrap();
    let flags = &bytes[bytes.len() - 300..];
    let agree = flags
        .iter()
        .zip(&problem.is_inlier)
        .filter(|&(&m, &t)| (m == 1) == t)
        .count();
    assert!(agree >= 297, "{agree} of 300 mask entries agree");
    let bytes = fs::read(&errors).unwrap();
    assert!(String::from_utf8_lossy(&bytes[..128]).contains("'shape': (300,)"));
}

#[test]
fn pixels_with_a_pinhole_camera_in_float32_give_the_true_pose() {
    let dir = scratch("pinhole");
    let camera = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    let problem = generate(
        &ProblemSpec {
            n: 300,
            outlier_ratio: 0.3,
            noise_deg: 0.02,
            coverage: Coverage::Pinhole(camera),
            depth_range: (2.0, 20.0),
            ..ProblemSpec::default()
        },
        5,
    );
    let pixels: Vec<[f64; 2]> = problem
        .bearings
        .iter()
        .map(|b| {
            let p = camera
                .pixel_from_bearing(*b)
                .expect("in front of the camera");
            [p.x, p.y]
        })
        .collect();
    let pixels_path = dir.join("pixels.npy");
    let points_path = dir.join("points.npy");
    let camera_path = dir.join("camera.json");
    write_f32(&pixels_path, &pixels);
    write_f64(&points_path, &rows3(&problem.points));
    fs::write(&camera_path, serde_json::to_string(&camera).unwrap()).unwrap();
    let report = gucr_json(&[
        "pnp",
        "--pixels",
        path_str(&pixels_path),
        "--camera",
        path_str(&camera_path),
        "--points",
        path_str(&points_path),
        "--solver",
        "epnp5",
        "--threads",
        "2",
    ]);
    let pose = printed_pose(&report);
    // float32 pixels carry ~1e-5 px of rounding: far below the noise.
    assert!(pose.rotation_error_deg(&problem.pose) < 0.05, "{report}");
    assert!(pose.position_error(&problem.pose) < 0.05, "{report}");
    assert_eq!(report["input"]["kind"], "pixels");
    assert_eq!(
        report["options"]["ransac"]["solver"]["epnp"]["sample_size"],
        5
    );
    assert_eq!(report["threads"], 2);
    // Pinhole pixels are refined on their pixel reprojection error...
    assert_eq!(
        report["options"]["refine"]["residual"],
        serde_json::json!({"kind": "pinhole", "fx": 500.0, "fy": 500.0}),
        "{report}"
    );
    // ... unless the angle is asked for.
    let angular = gucr_json(&[
        "pnp",
        "--pixels",
        path_str(&pixels_path),
        "--camera",
        path_str(&camera_path),
        "--points",
        path_str(&points_path),
        "--residual",
        "angular",
    ]);
    assert_eq!(angular["options"]["refine"]["residual"]["kind"], "angular");
    assert!(printed_pose(&angular).rotation_error_deg(&problem.pose) < 0.05);
}

#[test]
fn equal_seeds_give_equal_poses_with_and_without_threads() {
    let dir = scratch("seeded");
    let f = write_sphere(&dir, &sphere_problem(200, 21));
    let run = |extra: &str| {
        let r = gucr_json(&[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&f.points),
            "--seed",
            "9",
            extra,
        ]);
        (r["pose"].clone(), r["iterations"].clone())
    };
    assert_eq!(run("--no-parallel"), run("--adaptive"));
}

#[test]
fn a_missing_file_is_named() {
    let dir = scratch("missing");
    let f = write_sphere(&dir, &sphere_problem(50, 1));
    let absent = dir.join("absent.npy");
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&absent),
            "--points",
            path_str(&f.points),
        ],
        &absent,
        "check the path",
    );
    let absent_camera = dir.join("absent.json");
    let pixels = dir.join("pixels.npy");
    write_f64(&pixels, &[[1.0, 2.0]; 50]);
    expect_failure(
        &[
            "pnp",
            "--pixels",
            path_str(&pixels),
            "--camera",
            path_str(&absent_camera),
            "--points",
            path_str(&f.points),
        ],
        &absent_camera,
        "camera file",
    );
}

#[test]
fn a_wrong_shape_or_dtype_is_named() {
    let dir = scratch("shape");
    let problem = sphere_problem(50, 2);
    let f = write_sphere(&dir, &problem);
    // Bearings saved as (N, 2).
    let flat = dir.join("flat.npy");
    let two: Vec<[f64; 2]> = problem.bearings.iter().map(|b| [b.x, b.y]).collect();
    write_f64(&flat, &two);
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&flat),
            "--points",
            path_str(&f.points),
        ],
        &flat,
        "shape (50, 2) where (N, 3) is needed",
    );
    // Points as int64.
    let ints = dir.join("ints.npy");
    write_npy_raw(&ints, "<i8", &[50, 3], &[0; 50 * 3 * 8]);
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&ints),
        ],
        &ints,
        "dtype '<i8' is not supported",
    );
    // One-dimensional points.
    let one_d = dir.join("one_d.npy");
    write_npy_raw(&one_d, "<f8", &[150], &[0; 150 * 8]);
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&one_d),
        ],
        &one_d,
        "shape (150,)",
    );
    // Truncated, and not a .npy at all.
    let cut = dir.join("cut.npy");
    let bytes = fs::read(&f.points).unwrap();
    fs::write(&cut, &bytes[..bytes.len() - 7]).unwrap();
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&cut),
        ],
        &cut,
        "truncated or corrupt",
    );
    let text = dir.join("text.npy");
    fs::write(&text, "1,2,3\n").unwrap();
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&text),
            "--points",
            path_str(&f.points),
        ],
        &text,
        "not a valid .npy file",
    );
}

#[test]
fn nan_and_mismatched_lengths_are_named() {
    let dir = scratch("nan");
    let problem = sphere_problem(50, 3);
    let f = write_sphere(&dir, &problem);
    let mut points = rows3(&problem.points);
    points[17][1] = f64::NAN;
    let nan = dir.join("nan.npy");
    write_f64(&nan, &points);
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&nan),
        ],
        &nan,
        "row 17 holds NaN",
    );
    let mut bearings = rows3(&problem.bearings);
    bearings[4] = [0.0, 0.0, 0.0];
    let zero = dir.join("zero.npy");
    write_f64(&zero, &bearings);
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&zero),
            "--points",
            path_str(&f.points),
        ],
        &zero,
        "row 4 is a zero-length bearing",
    );
    let short = dir.join("short.npy");
    write_f64(&short, &rows3(&problem.points[..49]));
    expect_failure(
        &[
            "pnp",
            "--bearings",
            path_str(&f.bearings),
            "--points",
            path_str(&short),
        ],
        &short,
        "has 50 rows",
    );
}

#[test]
fn a_bad_camera_or_option_is_reported() {
    let dir = scratch("camera");
    let problem = sphere_problem(50, 4);
    let f = write_sphere(&dir, &problem);
    let pixels = dir.join("pixels.npy");
    write_f64(&pixels, &[[1.0, 2.0]; 50]);
    let camera = dir.join("camera.json");
    fs::write(&camera, r#"{"model": "fisheye", "width": 10}"#).unwrap();
    let args = [
        "pnp",
        "--pixels",
        path_str(&pixels),
        "--camera",
        path_str(&camera),
        "--points",
        path_str(&f.points),
    ];
    expect_failure(&args, &camera, "not a camera description");
    fs::write(
        &camera,
        r#"{"model": "pinhole", "width": 640, "height": 480, "fx": -1, "fy": 500, "cx": 320, "cy": 240}"#,
    )
    .unwrap();
    expect_failure(&args, &camera, "unusable camera");

    let out = gucr(&[
        "pnp",
        "--bearings",
        path_str(&f.bearings),
        "--points",
        path_str(&f.points),
        "--confidence",
        "1.0",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("confidence"));

    // Once a panic (exit 101) in the adaptive clamp: now a clear option error.
    let out = gucr(&[
        "pnp",
        "--bearings",
        path_str(&f.bearings),
        "--points",
        path_str(&f.points),
        "--iterations",
        "100",
        "--min-iterations",
        "2000",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("min_iterations") && stderr.contains("2000") && stderr.contains("100"),
        "stderr: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "stderr: {stderr}");

    // A pixel residual needs pinhole pixels.
    let out = gucr(&[
        "pnp",
        "--bearings",
        path_str(&f.bearings),
        "--points",
        path_str(&f.points),
        "--residual",
        "pixel",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("--residual pixel") && stderr.contains("pinhole"),
        "stderr: {stderr}"
    );
}
