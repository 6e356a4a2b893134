//! `gucr view --screenshot`: no display, exit 0, a PNG of the asked size that
//! shows the scene; clear errors for a missing map and for results of another map.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::map::{Cuboid, GMap};
use gucr_core::nalgebra::{Rotation3, Vector3};
use gucr_core::{Camera, Label, LabelTable, PointCloud, Pose};

fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("the gucr binary runs")
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-view-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn write_map(dir: &Path) -> PathBuf {
    let labels = LabelTable {
        labels: ["road", "building_0"]
            .iter()
            .enumerate()
            .map(|(i, n)| Label {
                id: i as u16,
                name: (*n).into(),
                class: n.split('_').next().unwrap_or(n).into(),
                is_instance: i == 1,
                ignore: false,
            })
            .collect(),
    };
    let mut cloud = PointCloud::default();
    for i in -20..=20 {
        for j in -20..=20 {
            cloud.positions.push(Vector3::new(i as f32, j as f32, 0.0));
            cloud.colours.push([90, 90, 90]);
            cloud.labels.push(0);
        }
    }
    let cuboids = [Cuboid {
        label: 1,
        centre: Vector3::new(8.0, 8.0, 4.0),
        half_extents: Vector3::new(3.0, 3.0, 4.0),
        yaw: 0.0,
    }];
    let map = GMap::builder(
        &labels,
        Camera::Equirectangular {
            width: 64,
            height: 32,
        },
        &[],
    )
    .point_cloud(&cloud)
    .cuboids(&cuboids)
    .build()
    .expect("map builds");
    let path = dir.join("m.gmap");
    map.write(&path).expect("map writes");
    path
}

fn write_results(dir: &Path, centre: [f64; 3]) -> PathBuf {
    let out = dir.join("results");
    std::fs::create_dir_all(&out).expect("dir");
    let pose = Pose::from_centre(Rotation3::identity(), Vector3::from(centre));
    let line = serde_json::json!({
        "index": 0, "name": "q0", "status": "ok",
        "camera_from_world": pose, "num_inliers": 50, "inlier_ratio": 0.5,
    });
    std::fs::write(out.join("poses.jsonl"), format!("{line}\n")).expect("poses");
    out
}

#[test]
fn screenshot_writes_a_png_of_the_size_without_a_display() {
    let dir = temp_dir("ok");
    let map = write_map(&dir);
    let results = write_results(&dir, [-5.0, 3.0, 2.0]);
    let png = dir.join("shot.png");
    let out = gucr(&[
        "view",
        "--screenshot",
        png.to_str().expect("utf-8"),
        "--map",
        map.to_str().expect("utf-8"),
        "--results",
        results.to_str().expect("utf-8"),
        "--width",
        "320",
        "--height",
        "180",
    ]);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let image = image::open(&png).expect("a png").to_rgba8();
    assert_eq!(image.dimensions(), (320, 180));
    let first = image.get_pixel(0, 0).0;
    let differing = image.pixels().filter(|p| p.0 != first).count();
    assert!(
        differing > 320 * 180 / 30,
        "mostly blank: {differing} pixels differ"
    );
    // The estimate's red marker is in the picture.
    assert!(
        image
            .pixels()
            .any(|p| p.0[0] > 200 && p.0[1] < 60 && p.0[2] < 60)
    );
}

#[test]
fn screenshot_errors_name_the_file() {
    let dir = temp_dir("bad");
    let png = dir.join("shot.png");
    let missing = dir.join("missing.gmap");
    let out = gucr(&[
        "view",
        "--screenshot",
        png.to_str().expect("utf-8"),
        "--map",
        missing.to_str().expect("utf-8"),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("missing.gmap"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");

    let map = write_map(&dir);
    let results = write_results(&dir, [5000.0, 0.0, 2.0]);
    let out = gucr(&[
        "view",
        "--screenshot",
        png.to_str().expect("utf-8"),
        "--map",
        map.to_str().expect("utf-8"),
        "--results",
        results.to_str().expect("utf-8"),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("poses.jsonl") && stderr.contains("not made with the map"),
        "{stderr}"
    );

    let out = gucr(&[
        "view",
        "--screenshot",
        png.to_str().expect("utf-8"),
        "--map",
        map.to_str().expect("utf-8"),
        "--camera",
        "side",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("query:N"));
}
