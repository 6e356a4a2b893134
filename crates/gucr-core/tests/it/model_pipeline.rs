//! The whole chain, image file to pose: a network whose output is exactly
//! the whitened ground truth of a box room seen from a known pose (computed
//! by make_test_models.py with its own implementation of the camera model)
//! must give that pose back.

use crate::model_support::{TempDir, load, matrix, scene_stats, sidecar, vector};
use gucr_core::Pose;
use gucr_core::camera::Camera;
use gucr_core::dataset::RgbImage;
use gucr_core::error::GeometryError;
use gucr_core::model::ModelError;
use gucr_core::model::pipeline::{ImageInput, ImageLocaliseOptions, localise_image};
use gucr_core::unwhiten::InstanceTable;
use image::ImageEncoder;

fn truth() -> Pose {
    let scene = &sidecar()["scene"];
    Pose::from_matrix(
        &matrix(&scene["camera_from_world_rows"]),
        vector(&scene["translation"]),
    )
}

fn count(key: &str) -> usize {
    let n = sidecar()["scene"][key]
        .as_u64()
        .expect("a count in models.json");
    usize::try_from(n).expect("a small count")
}

/// A PNG of a panorama twice the network input (it is resized on the way in).
fn query_png(dir: &TempDir) -> std::path::PathBuf {
    let image = RgbImage::from_fn(128, 64, |x, y| [(2 * x) as u8, (4 * y) as u8, 90]);
    let path = dir.path().join("query.png");
    let file = std::fs::File::create(&path).expect("create query.png");
    image::codecs::png::PngEncoder::new(file)
        .write_image(
            image.as_rgb_bytes(),
            128,
            64,
            image::ExtendedColorType::Rgb8,
        )
        .expect("encode query.png");
    path
}

#[test]
fn the_true_pose_comes_back_from_an_image_file() {
    let tmp = TempDir::new("pipeline-e2e");
    let path = query_png(&tmp);
    let mut net = load("scene");
    let table = InstanceTable::new(&scene_stats());
    let truth = truth();
    let (clean, outliers) = (count("clean_instance_pixels"), count("outlier_pixels"));

    // Without a confidence filter: every instance pixel, the unsure
    // outliers included, is a correspondence; RANSAC rejects the outliers.
    let out = localise_image(
        &mut net,
        ImageInput::Path(&path),
        None,
        &table,
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    assert_eq!(out.image_size, (128, 64));
    assert_eq!(out.output_camera, Camera::equirectangular(32, 16));
    assert_eq!(out.kept_pixels, 32 * 16);
    let localised = out.localised.as_ref().unwrap();
    assert_eq!(localised.scene_points.len(), clean + outliers);
    let pose = &localised.result.pose;
    assert!(
        pose.rotation_error_deg(&truth) < 1e-3,
        "{}",
        pose.rotation_error_deg(&truth)
    );
    assert!(
        pose.position_error(&truth) < 1e-3,
        "{}",
        pose.position_error(&truth)
    );
    assert!(
        localised.result.num_inliers >= clean,
        "{}",
        localised.result.num_inliers
    );
    let t = out.timings;
    for secs in [
        t.decode_secs,
        t.resize_secs,
        t.inference_secs,
        t.postprocess_secs,
        t.localise_secs,
    ] {
        assert!(secs.is_finite() && secs >= 0.0);
    }
    assert!(t.total_secs() >= t.inference_secs);

    // With the filter, the outliers (probability ~0.41) are gone before RANSAC.
    let options = ImageLocaliseOptions {
        min_probability: Some(0.5),
        ..ImageLocaliseOptions::default()
    };
    let bytes = std::fs::read(&path).unwrap();
    let out = localise_image(
        &mut net,
        ImageInput::Bytes {
            bytes: &bytes,
            name: "query.png",
        },
        Some(&Camera::equirectangular(128, 64)),
        &table,
        &options,
    )
    .unwrap();
    assert_eq!(out.kept_pixels, 32 * 16 - outliers);
    let localised = out.localised.unwrap();
    assert_eq!(localised.scene_points.len(), clean);
    assert_eq!(localised.result.num_inliers, clean);
    assert!(localised.result.pose.rotation_error_deg(&truth) < 1e-3);
    assert!(localised.result.pose.position_error(&truth) < 1e-3);
}

#[test]
fn a_mask_of_any_size_drops_its_pixels_before_ransac() {
    let tmp = TempDir::new("pipeline-mask");
    let path = query_png(&tmp);
    let mut net = load("scene");
    let table = InstanceTable::new(&scene_stats());
    // An 8x4 mask of the frame, its left half masked: at the 32x16 output
    // grid, columns 0..16 go.
    let mask = gucr_core::dataset::MaskImage::from_fn(8, 4, |col, _| if col < 4 { 0 } else { 255 });
    let options = ImageLocaliseOptions {
        mask: Some(std::sync::Arc::new(mask)),
        ..ImageLocaliseOptions::default()
    };
    let out = localise_image(&mut net, ImageInput::Path(&path), None, &table, &options).unwrap();
    assert_eq!(out.kept_pixels, 32 * 16 / 2);
    let all = localise_image(
        &mut net,
        ImageInput::Path(&path),
        None,
        &table,
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    let right = |i: usize| i % 32 >= 16;
    let expected = all
        .localised
        .as_ref()
        .unwrap()
        .scene_points
        .iter()
        .filter(|p| right(p.pixel_index))
        .count();
    match &out.localised {
        Ok(l) => {
            assert_eq!(l.scene_points.len(), expected);
            assert!(l.scene_points.iter().all(|p| right(p.pixel_index)));
        }
        // Half the correspondences may not be enough for the verdict; then
        // the failure is a result, and still no masked pixel was used.
        Err(e) => assert!(expected < 64, "{e}"),
    }
    // With the confidence filter too, both apply.
    let both = ImageLocaliseOptions {
        min_probability: Some(0.5),
        ..options
    };
    let out = localise_image(&mut net, ImageInput::Path(&path), None, &table, &both).unwrap();
    let confident = all.prediction.confident(0.5);
    let kept = (0..32 * 16).filter(|&i| right(i) && confident[i]).count();
    assert_eq!(out.kept_pixels, kept);
}

#[test]
fn failures_to_localise_are_results_and_bad_input_is_an_error() {
    let mut net = load("scene");
    let image = RgbImage::filled(64, 32, [0, 0, 0]);
    // A map without these instances: nothing to localise from.
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image),
        None,
        &InstanceTable::new(&[]),
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    assert_eq!(out.prediction.pixels(), 32 * 16);
    assert!(matches!(
        out.localised,
        Err(GeometryError::InsufficientCorrespondences { actual: 0, .. })
    ));
    // A camera of another size than the image.
    let err = localise_image(
        &mut net,
        ImageInput::Decoded(&image),
        Some(&Camera::equirectangular(128, 64)),
        &InstanceTable::new(&scene_stats()),
        &ImageLocaliseOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(err, ModelError::WrongShape { .. }), "{err:?}");
    assert!(err.to_string().contains("64x32"), "{err}");
    // A corrupt file is named.
    let err = localise_image(
        &mut net,
        ImageInput::Bytes {
            bytes: b"\x89PNG\r\n\x1a\n broken",
            name: "seq16E5/000123.png",
        },
        None,
        &InstanceTable::new(&scene_stats()),
        &ImageLocaliseOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("seq16E5/000123.png"), "{err}");
}
