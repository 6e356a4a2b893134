//! The dataset folder: write -> read round trip, scene coordinates from
//! depth, and errors that name the broken file.

use std::path::{Path, PathBuf};

use gucr_core::Camera;
use gucr_core::dataset::{
    Dataset, DatasetError, DatasetSpec, DatasetWriter, DepthEncoding, Frame, ImageFormat, Plane,
    scene_coordinates, scene_coordinates_at,
};
use gucr_core::labels::{Label, LabelTable};
use gucr_core::nalgebra::Vector3;
use gucr_core::ply::PlyError;
use gucr_core::synth::city::City;
use gucr_core::synth::{self, Preset, RenderOptions, RenderedFrame, Scene};
use gucr_core::{PointCloud, Pose};

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-dataset-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

struct Rendered {
    camera: Camera,
    labels: LabelTable,
    frames: Vec<(Frame, RenderedFrame)>,
    cloud: PointCloud,
}

fn render_some(width: u32, height: u32, count: usize) -> Rendered {
    let config = Preset::Tiny.config();
    let city = City::generate(&config.city, 5).expect("test setup");
    let (_, poses) = synth::plan_poses(&city, &config, 5);
    let scene = Scene::new(&city, &city.cars, &[]).expect("test setup");
    let camera = Camera::equirectangular(width, height);
    let frames = poses
        .database
        .iter()
        .step_by(poses.database.len() / count)
        .take(count)
        .enumerate()
        .map(|(i, pose)| {
            (
                Frame {
                    name: synth::frame_name(i),
                    camera_from_world: *pose,
                },
                scene.render(&camera, pose, &RenderOptions::default()),
            )
        })
        .collect();
    let static_scene = Scene::new(&city, &[], &[]).expect("test setup");
    let cloud = synth::points::sample_point_cloud(&city, &static_scene, 0.2, 0.05, 5);
    Rendered {
        camera,
        labels: city.label_table(),
        frames,
        cloud,
    }
}

fn write(dir: &Path, r: &Rendered, format: ImageFormat) {
    let writer = DatasetWriter::create(
        dir,
        DatasetSpec {
            name: "test".into(),
            description: "round trip".into(),
            camera: r.camera,
            labels: r.labels.clone(),
            image_format: format,
            depth_encoding: DepthEncoding::default(),
            generator: serde_json::json!({"test": true}),
        },
    )
    .expect("test setup");
    for (f, img) in &r.frames {
        writer
            .write_frame(&f.name, &img.rgb, &img.labels, &img.depth)
            .expect("test setup");
    }
    let frames: Vec<Frame> = r.frames.iter().map(|(f, _)| f.clone()).collect();
    writer.finish(&frames, Some(&r.cloud)).expect("test setup");
}

#[test]
fn write_then_read_gives_the_same_frames() {
    let dir = tempdir("roundtrip");
    let r = render_some(64, 32, 4);
    write(&dir, &r, ImageFormat::Png);
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.len(), 4);
    assert_eq!(*ds.camera(), r.camera);
    assert_eq!(ds.labels(), &r.labels);
    assert_eq!(ds.info().point_cloud.as_deref(), Some("points.ply"));
    for (i, (f, img)) in r.frames.iter().enumerate() {
        let frame = &ds.frames()[i];
        assert_eq!(frame.name, f.name);
        assert!(
            frame
                .camera_from_world
                .rotation_error_deg(&f.camera_from_world)
                < 1e-9
        );
        assert!(
            (frame.camera_from_world.translation - f.camera_from_world.translation).norm() < 1e-9
        );
        assert_eq!(ds.load_rgb(i).unwrap(), img.rgb);
        assert_eq!(ds.load_labels(i).unwrap(), img.labels);
        let depth = ds.load_depth(i).unwrap();
        let mut near_pixels = 0;
        let coords = ds.load_scene_coordinates(i).unwrap();
        for ((d_read, d_true), (x_read, x_true)) in depth
            .data
            .iter()
            .zip(&img.depth.data)
            .zip(coords.data.iter().zip(&img.scene_coordinates.data))
        {
            if *d_true == 0.0 {
                assert_eq!(*d_read, 0.0);
                assert!(x_read[0].is_nan());
                continue;
            }
            // Log16 keeps 1.8e-4 relative precision.
            assert!(
                (d_read - d_true).abs() <= 1e-4 * d_true + 1e-5,
                "{d_read} vs {d_true}"
            );
            let err = ((x_read[0] - x_true[0]).powi(2)
                + (x_read[1] - x_true[1]).powi(2)
                + (x_read[2] - x_true[2]).powi(2))
            .sqrt();
            if *d_true < 50.0 {
                near_pixels += 1;
                assert!(
                    err < 0.01,
                    "scene coordinate error {err} m at depth {d_true}"
                );
            }
        }
        assert!(near_pixels > 100);
    }
    let cloud = ds.load_point_cloud().unwrap().unwrap();
    assert_eq!(cloud, r.cloud);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn jpeg_images_round_trip_approximately() {
    let dir = tempdir("jpeg");
    let r = render_some(64, 32, 2);
    write(&dir, &r, ImageFormat::Jpeg { quality: 95 });
    let ds = Dataset::open(&dir).unwrap();
    assert!(ds.rgb_path(0).extension().is_some_and(|e| e == "jpg"));
    let rgb = ds.load_rgb(0).unwrap();
    let mean_error: f64 = rgb
        .data
        .iter()
        .flatten()
        .zip(r.frames[0].1.rgb.data.iter().flatten())
        .map(|(a, b)| f64::from(a.abs_diff(*b)))
        .sum::<f64>()
        / (rgb.len() * 3) as f64;
    assert!(mean_error < 6.0, "{mean_error}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn scene_coordinates_checks_shapes_and_follows_the_pose() {
    let camera = Camera::equirectangular(8, 4);
    let pose = Pose::from_axis_angle(Vector3::new(0.1, 0.2, 0.3), Vector3::new(1.0, 2.0, 3.0));
    let depth = Plane::filled(8, 4, 2.0f32);
    let coords = scene_coordinates(&depth, &camera, &pose).unwrap();
    for row in 0..4 {
        for col in 0..8 {
            let x = coords.get(col, row);
            let x = Vector3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
            let in_camera = pose.transform_point(&x);
            assert!((in_camera.norm() - 2.0).abs() < 1e-5);
            assert!(
                (in_camera.normalize() - camera.bearing_from_pixel_index(col, row)).norm() < 1e-5
            );
        }
    }
    assert!(scene_coordinates(&Plane::filled(4, 4, 1.0), &camera, &pose).is_err());
}

#[test]
fn scene_coordinates_at_a_coarser_grid_lie_on_the_grid_bearings_at_the_source_depth() {
    let camera = Camera::equirectangular(16, 8);
    let grid = camera.resized(4, 2);
    let pose = Pose::from_axis_angle(Vector3::new(0.1, -0.2, 0.3), Vector3::new(1.0, 2.0, 3.0));
    // Each source pixel's depth is its own: the sampled one is recognisable.
    let mut depth = Plane::filled(16, 8, 0.0f32);
    for (i, d) in depth.data.iter_mut().enumerate() {
        *d = 1.0 + i as f32;
    }
    depth.data[2 * 16 + 2] = 0.0; // no depth under grid pixel (0, 0)
    let coords = scene_coordinates_at(&depth, &grid, &pose).unwrap();
    assert_eq!((coords.width, coords.height), (4, 2));
    for row in 0..2 {
        for col in 0..4 {
            let x = coords.get(col, row);
            // Source pixel (4 col + 2, 4 row + 2): under the grid pixel's centre.
            let want = depth.data[((4 * row + 2) * 16 + 4 * col + 2) as usize];
            if want == 0.0 {
                assert!(x.iter().all(|v| v.is_nan()));
                continue;
            }
            let x = Vector3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
            let in_camera = pose.transform_point(&x);
            assert!((in_camera.norm() - f64::from(want)).abs() < 1e-4);
            // On the grid pixel's bearing, not on the source pixel's.
            assert!(
                (in_camera.normalize() - grid.bearing_from_pixel_index(col, row)).norm() < 1e-6
            );
        }
    }
    // The same grid gives scene_coordinates exactly.
    let full = scene_coordinates(&depth, &camera, &pose).unwrap();
    let same = scene_coordinates_at(&depth, &camera, &pose).unwrap();
    for (a, b) in full.data.iter().zip(&same.data) {
        assert!(
            a.iter()
                .zip(b)
                .all(|(p, q)| (p.is_nan() && q.is_nan()) || p == q)
        );
    }
}

fn fresh(name: &str) -> (PathBuf, Rendered) {
    let dir = tempdir(name);
    let r = render_some(32, 16, 2);
    write(&dir, &r, ImageFormat::Png);
    (dir, r)
}

fn names_file(err: &DatasetError, file: &Path) {
    let text = err.to_string();
    assert!(
        text.contains(&file.display().to_string()),
        "error {text:?} does not name {}",
        file.display()
    );
}

#[test]
fn truncated_png_names_the_file() {
    let (dir, _) = fresh("truncated-png");
    let ds = Dataset::open(&dir).unwrap();
    for path in [ds.rgb_path(1), ds.labels_path(1), ds.depth_path(1)] {
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    }
    let err = ds.load_rgb(1).unwrap_err();
    assert!(matches!(err, DatasetError::Decode { .. }), "{err}");
    names_file(&err, &ds.rgb_path(1));
    let err = ds.load_labels(1).unwrap_err();
    names_file(&err, &ds.labels_path(1));
    let err = ds.load_depth(1).unwrap_err();
    names_file(&err, &ds.depth_path(1));
    // Frame 0 is untouched.
    ds.load_rgb(0).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_files_are_named_on_open() {
    // A frame's missing file fails that frame's loads only (a batch goes on
    // past it); check_frame_files finds it up front; dataset-level files
    // are checked by open.
    let (dir, _) = fresh("missing-file");
    let ds = Dataset::open(&dir).unwrap();
    let (depth, rgb, labels) = (ds.depth_path(1), ds.rgb_path(0), ds.labels_path(0));
    for path in [&depth, &rgb, &labels] {
        std::fs::remove_file(path).unwrap();
    }
    let ds = Dataset::open(&dir).expect("frame files are checked when loaded");
    let err = ds.check_frame_files().unwrap_err();
    assert!(matches!(err, DatasetError::Missing { .. }), "{err}");
    names_file(&err, &rgb);
    for (err, path, what) in [
        (ds.load_depth(1).unwrap_err(), &depth, "depth image"),
        (
            ds.load_scene_coordinates(1).unwrap_err(),
            &depth,
            "depth image",
        ),
        (ds.load_rgb(0).unwrap_err(), &rgb, "RGB image"),
        (ds.load_labels(0).unwrap_err(), &labels, "label image"),
    ] {
        assert!(matches!(err, DatasetError::Missing { .. }), "{err}");
        names_file(&err, path);
        let text = err.to_string();
        assert!(
            text.contains(what) && text.contains("restore the file"),
            "{text}"
        );
    }
    ds.load_rgb(1).unwrap();
    ds.load_labels(1).unwrap();
    ds.load_depth(0).unwrap();
    for file in ["poses.json", "camera.json", "labels.json", "dataset.json"] {
        let (dir, _) = fresh(&format!("missing-{file}"));
        std::fs::remove_file(dir.join(file)).unwrap();
        let err = Dataset::open(&dir).unwrap_err();
        names_file(&err, &dir.join(file));
        std::fs::remove_dir_all(&dir).unwrap();
    }
    let err = Dataset::open(dir.join("nope")).unwrap_err();
    assert!(matches!(err, DatasetError::Missing { .. }));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn wrong_size_and_unknown_labels_are_reported() {
    let (dir, r) = fresh("wrong-size");
    let ds = Dataset::open(&dir).unwrap();
    // A label image of another size.
    let small = Plane::filled(16, 8, 1u16);
    std::fs::write(
        ds.labels_path(0),
        gucr_core::dataset::encode_u16_png(&small),
    )
    .unwrap();
    let err = ds.load_labels(0).unwrap_err();
    assert!(
        matches!(
            err,
            DatasetError::WrongSize {
                actual_width: 16,
                ..
            }
        ),
        "{err}"
    );
    names_file(&err, &ds.labels_path(0));
    // A label id beyond the table.
    let mut bad = r.frames[1].1.labels.clone();
    *bad.get_mut(3, 2) = 999;
    std::fs::write(ds.labels_path(1), gucr_core::dataset::encode_u16_png(&bad)).unwrap();
    let err = ds.load_labels(1).unwrap_err();
    assert!(
        matches!(
            err,
            DatasetError::LabelNotInTable {
                id: 999,
                col: 3,
                row: 2,
                ..
            }
        ),
        "{err}"
    );
    names_file(&err, &ds.labels_path(1));
    // An 8-bit RGB image where a 16-bit label image belongs.
    std::fs::copy(ds.rgb_path(1), ds.labels_path(1)).unwrap();
    let err = ds.load_labels(1).unwrap_err();
    assert!(
        matches!(err, DatasetError::WrongPixelFormat { .. }),
        "{err}"
    );
    // The writer refuses mismatched frames too.
    let err = DatasetWriter::create(
        dir.join("other"),
        DatasetSpec {
            name: "x".into(),
            description: String::new(),
            camera: Camera::equirectangular(8, 4),
            labels: r.labels.clone(),
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::default(),
            generator: serde_json::Value::Null,
        },
    )
    .unwrap()
    .write_frame(
        "a",
        &r.frames[0].1.rgb,
        &r.frames[0].1.labels,
        &r.frames[0].1.depth,
    )
    .unwrap_err();
    assert!(matches!(err, DatasetError::BadFrame { .. }), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_poses_and_labels_are_reported_with_the_file() {
    let (dir, _) = fresh("bad-poses");
    let poses = dir.join("poses.json");
    let text = std::fs::read_to_string(&poses).unwrap();
    // NaN is not JSON: the parser reports poses.json with line and column.
    let first_number = text.find("\"translation\":[").unwrap() + "\"translation\":[".len();
    let mut nan = text.clone();
    nan.replace_range(first_number..=first_number, "NaN,");
    std::fs::write(&poses, &nan).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    assert!(matches!(err, DatasetError::Json { .. }), "{err}");
    names_file(&err, &poses);
    // Poses that are not each other's inverse.
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut broken = value.clone();
    broken["frames"][1]["world_from_camera"]["translation"][0] = serde_json::json!(123.0);
    std::fs::write(&poses, serde_json::to_string(&broken).unwrap()).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    assert!(err.to_string().contains("not the inverse"), "{err}");
    names_file(&err, &poses);
    // Duplicate names.
    let mut dup = value.clone();
    dup["frames"][1]["name"] = dup["frames"][0]["name"].clone();
    std::fs::write(&poses, serde_json::to_string(&dup).unwrap()).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    assert!(err.to_string().contains("twice"), "{err}");
    std::fs::write(&poses, &text).unwrap();
    Dataset::open(&dir).unwrap();
    // Label ids that are not dense.
    let labels_path = dir.join("labels.json");
    let table = LabelTable {
        labels: vec![
            Label {
                id: 0,
                name: "sky".into(),
                class: "sky".into(),
                is_instance: false,
                ignore: false,
            },
            Label {
                id: 5,
                name: "b".into(),
                class: "building".into(),
                is_instance: true,
                ignore: false,
            },
        ],
    };
    std::fs::write(&labels_path, serde_json::to_string(&table).unwrap()).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    assert!(err.to_string().contains("dense"), "{err}");
    names_file(&err, &labels_path);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn truncated_point_cloud_names_the_file() {
    let (dir, _) = fresh("truncated-ply");
    let ply = dir.join("points.ply");
    let bytes = std::fs::read(&ply).unwrap();
    std::fs::write(&ply, &bytes[..bytes.len() - 7]).unwrap();
    let ds = Dataset::open(&dir).unwrap();
    let err = ds.load_point_cloud().unwrap_err();
    assert!(
        matches!(err, DatasetError::Ply(PlyError::Length { .. })),
        "{err}"
    );
    names_file(&err, &ply);
    std::fs::remove_file(&ply).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    names_file(&err, &ply);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_existing_dataset_is_not_overwritten() {
    let (dir, r) = fresh("exists");
    let err = DatasetWriter::create(
        &dir,
        DatasetSpec {
            name: "again".into(),
            description: String::new(),
            camera: r.camera,
            labels: r.labels.clone(),
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::default(),
            generator: serde_json::Value::Null,
        },
    )
    .unwrap_err();
    assert!(matches!(err, DatasetError::AlreadyExists { .. }), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn depth_encoding_precision() {
    let enc = DepthEncoding::default();
    assert_eq!(enc.encode(0.0), 0);
    assert_eq!(enc.encode(f32::NAN), 0);
    assert_eq!(enc.decode(0), 0.0);
    for d in [0.05f32, 0.3, 1.0, 2.5, 10.0, 49.0, 100.0, 999.0, 4999.0] {
        let back = enc.decode(enc.encode(d));
        assert!((back - d).abs() <= 0.9e-4 * d + 1e-6, "{d} -> {back}");
    }
    // Out of range depths clamp.
    assert_eq!(enc.encode(1e9), 65535);
    assert_eq!(enc.encode(1e-9), 1);
}

/// Checks every frame of a real dataset folder:
/// `GUCR_CHECK_DATASET=D/database cargo test -p gucr-core --test it dataset_roundtrip::check_a_dataset_folder -- --ignored`.
#[test]
#[ignore = "needs GUCR_CHECK_DATASET=<dataset folder>"]
fn check_a_dataset_folder() {
    let Ok(root) = std::env::var("GUCR_CHECK_DATASET") else {
        return;
    };
    let start = std::time::Instant::now();
    let ds = Dataset::open(&root).unwrap();
    let opened = start.elapsed().as_secs_f64();
    let start = std::time::Instant::now();
    for i in 0..ds.len() {
        ds.load_rgb(i).unwrap();
        ds.load_labels(i).unwrap();
        ds.load_scene_coordinates(i).unwrap();
    }
    let loaded = start.elapsed().as_secs_f64();
    let points = ds.load_point_cloud().unwrap().map_or(0, |c| c.len());
    println!(
        "{root}: {} frames, opened in {opened:.2} s, all frames loaded in {loaded:.1} s ({:.1} ms/frame), {points} points",
        ds.len(),
        1e3 * loaded / ds.len().max(1) as f64
    );
}

#[test]
fn fifos_devices_and_folders_in_place_of_frames_are_refused_without_blocking() {
    let (dir, _) = fresh("not-a-file");
    let ds = Dataset::open(&dir).unwrap();
    let (rgb, labels, depth) = (ds.rgb_path(1), ds.labels_path(1), ds.depth_path(1));
    for path in [&rgb, &labels] {
        std::fs::remove_file(path).unwrap();
    }
    // A FIFO with no writer would block a read forever.
    let status = std::process::Command::new("mkfifo")
        .arg(&rgb)
        .status()
        .unwrap();
    assert!(status.success());
    // A link to /dev/zero would never end.
    std::fs::remove_file(&depth).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &depth).unwrap();
    std::fs::create_dir(&labels).unwrap();
    for (err, path, kind) in [
        (ds.load_rgb(1).unwrap_err(), &rgb, "a FIFO"),
        (ds.load_depth(1).unwrap_err(), &depth, "a device"),
    ] {
        names_file(&err, path);
        let text = err.to_string();
        assert!(
            text.contains("not a regular file") && text.contains(kind),
            "{text}"
        );
    }
    let err = ds.load_labels(1).unwrap_err();
    names_file(&err, &labels);
    assert!(err.to_string().contains("not a regular file"), "{err}");
    // The other frame is untouched.
    ds.load_rgb(0).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_extreme_image_or_camera_is_refused_by_the_resource_policy() {
    let (dir, _) = fresh("extreme");
    let ds = Dataset::open(&dir).unwrap();
    // 1 x 40,000 pixels: a few hundred bytes on disk.
    image::GrayImage::new(1, 40_000)
        .save(ds.rgb_path(1))
        .unwrap();
    let err = ds.load_rgb(1).unwrap_err();
    names_file(&err, &ds.rgb_path(1));
    assert!(err.to_string().contains("GUCR_MAX_IMAGE_SIDE"), "{err}");
    // A 1 GiB + 1 byte file (sparse: no disk used) is not read into memory.
    let depth = ds.depth_path(1);
    std::fs::File::create(&depth)
        .and_then(|f| f.set_len((1 << 30) + 1))
        .unwrap();
    let err = ds.load_depth(1).unwrap_err();
    names_file(&err, &depth);
    assert!(
        err.to_string().contains("GUCR_MAX_IMAGE_FILE_BYTES"),
        "{err}"
    );
    // A camera.json 4e9 pixels wide is refused on open, before any bearing
    // table of its size exists.
    let camera = dir.join("camera.json");
    let text = std::fs::read_to_string(&camera).unwrap();
    let mut value = serde_json::from_str::<serde_json::Value>(&text).unwrap();
    let obj = value.as_object_mut().expect("camera.json is an object");
    obj.insert("width".into(), 4_000_000_000u64.into());
    std::fs::write(&camera, value.to_string()).unwrap();
    let err = Dataset::open(&dir).unwrap_err();
    names_file(&err, &camera);
    assert!(err.to_string().contains("GUCR_MAX_IMAGE_"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
