//! The output layouts other than `labels_then_xyz_nchw`, through ONNX
//! Runtime: a world-coordinate field and a labels-then-world network of the
//! box room give the true pose back, a direct-pose network's pose comes back
//! as it is (normalised), and contracts whose layout does not fit the model
//! are refused with both shapes named.

use crate::model_support::{contract, fixtures, load, matrix, scene_stats, sidecar, vector};
use gucr_core::Pose;
use gucr_core::camera::Camera;
use gucr_core::dataset::RgbImage;
use gucr_core::error::GeometryError;
use gucr_core::model::pipeline::{
    ImageInput, ImageLocaliseOptions, UNLABELLED, localise_image, scene_points,
};
use gucr_core::model::{ModelError, Network, NetworkContract, NetworkOptions, OutputLayout};
use gucr_core::nalgebra::{Quaternion, UnitQuaternion, Vector3};
use gucr_core::unwhiten::InstanceTable;

fn truth() -> Pose {
    let scene = &sidecar()["scene"];
    Pose::from_matrix(
        &matrix(&scene["camera_from_world_rows"]),
        vector(&scene["translation"]),
    )
}

fn image() -> RgbImage {
    RgbImage::from_fn(64, 32, |x, y| [(3 * x) as u8, (5 * y) as u8, 40])
}

fn count(key: &str) -> usize {
    let n = sidecar()["scene"][key]
        .as_u64()
        .expect("a count in models.json");
    usize::try_from(n).expect("a small count")
}

#[test]
fn a_world_coordinate_field_gives_every_finite_pixel_and_the_pose() {
    let mut net = load("world");
    assert_eq!(net.layout(), OutputLayout::XyzWorldNchw);
    // The table does not matter without labels: pass an empty one.
    let table = InstanceTable::new(&[]);
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image()),
        None,
        &table,
        // A confidence filter has nothing to act on without labels.
        &ImageLocaliseOptions {
            min_probability: Some(0.99),
            ..ImageLocaliseOptions::default()
        },
    )
    .unwrap();
    assert_eq!(out.layout, OutputLayout::XyzWorldNchw);
    let p = &out.prediction;
    assert_eq!((p.width, p.height), (32, 16));
    assert!(p.labels.is_empty() && p.probability.is_empty() && p.whitened_xyz.is_empty());
    assert_eq!(p.world_xyz.len(), 3 * 32 * 16);
    let first: Vec<f32> = serde_json::from_value(sidecar()["world"]["first_point"].clone())
        .expect("models.json as make_test_models.py writes it");
    assert_eq!(&p.world_xyz[..3], first.as_slice());
    assert_eq!(out.kept_pixels, 32 * 16);

    let loc = out.localised.as_ref().unwrap();
    // Every pixel but the NaN one (col 5, row 3) is a correspondence, unlabelled.
    assert_eq!(loc.scene_points.len(), 32 * 16 - 1);
    assert!(loc.scene_points.iter().all(|s| s.pixel_index != 3 * 32 + 5));
    assert!(loc.scene_points.iter().all(|s| s.label == UNLABELLED));
    let s = &loc.scene_points[0];
    assert_eq!(s.pixel_index, 0);
    assert_eq!(
        s.point_in_world,
        Vector3::new(
            f64::from(first[0]),
            f64::from(first[1]),
            f64::from(first[2])
        )
    );
    let truth = truth();
    let pose = &loc.result.pose;
    assert!(pose.rotation_error_deg(&truth) < 1e-3, "{pose:?}");
    assert!(pose.position_error(&truth) < 1e-3, "{pose:?}");
    assert_eq!(loc.result.num_inliers, 32 * 16 - 1);
}

#[test]
fn labels_then_world_coordinates_use_the_instance_pixels_without_unwhitening() {
    let mut net = load("labels_world");
    let table = InstanceTable::new(&scene_stats());
    let (clean, outliers) = (count("clean_instance_pixels"), count("outlier_pixels"));
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image()),
        Some(&Camera::equirectangular(64, 32)),
        &table,
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    assert_eq!(out.layout, OutputLayout::LabelsThenXyzWorldNchw);
    assert!(out.prediction.whitened_xyz.is_empty());
    let loc = out.localised.as_ref().unwrap();
    assert_eq!(loc.scene_points.len(), clean + outliers);
    let truth = truth();
    // The clean pixels' coordinates are the room's walls as predicted: seen
    // from the true pose, each lies along its pixel's bearing.
    let bearings = out.output_camera.bearing_table();
    let mut along = 0;
    for s in &loc.scene_points {
        let ray = truth.transform_point(&s.point_in_world).normalize();
        let (col, row) = (s.pixel_index % 32, s.pixel_index / 32);
        if (ray - bearings.get(col as u32, row as u32)).norm() < 1e-5 {
            along += 1;
        }
    }
    assert_eq!(along, clean);
    assert!(loc.result.pose.rotation_error_deg(&truth) < 1e-3);
    assert!(loc.result.pose.position_error(&truth) < 1e-3);

    // The confidence filter applies as for the whitened layout.
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image()),
        None,
        &table,
        &ImageLocaliseOptions {
            min_probability: Some(0.5),
            ..ImageLocaliseOptions::default()
        },
    )
    .unwrap();
    let loc = out.localised.unwrap();
    assert_eq!(loc.scene_points.len(), clean);
    assert_eq!(loc.result.num_inliers, clean);
    // A map without these instances: no correspondences.
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image()),
        None,
        &InstanceTable::new(&[]),
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    assert!(matches!(
        out.localised,
        Err(GeometryError::InsufficientCorrespondences { actual: 0, .. })
    ));
    assert!(
        scene_points(&out.prediction, None, &InstanceTable::new(&[]))
            .unwrap()
            .is_empty()
    );
}

#[test]
fn a_direct_pose_network_gives_its_pose_exactly() {
    let mut net = load("pose");
    assert_eq!(net.layout(), OutputLayout::PoseNc);
    let want = &sidecar()["pose"];
    let centre: Vec<f32> = serde_json::from_value(want["centre"].clone()).expect("a centre");
    let q: Vec<f32> =
        serde_json::from_value(want["quaternion_wxyz"].clone()).expect("a quaternion");
    let out = localise_image(
        &mut net,
        ImageInput::Decoded(&image()),
        None,
        &InstanceTable::new(&scene_stats()),
        &ImageLocaliseOptions::default(),
    )
    .unwrap();
    assert_eq!(out.layout, OutputLayout::PoseNc);
    assert_eq!(out.kept_pixels, 0);
    assert_eq!(out.prediction.pixels(), 0);
    let raw = out.prediction.pose.expect("a raw pose");
    assert_eq!(&raw[..3], centre.as_slice());
    assert_eq!(&raw[3..], q.as_slice());
    let loc = out.localised.unwrap();
    assert!(loc.scene_points.is_empty() && loc.used.is_empty());
    assert_eq!((loc.result.num_inliers, loc.result.iterations), (0, 0));
    let c = loc.result.pose.centre_in_world();
    let want_centre = Vector3::new(
        f64::from(centre[0]),
        f64::from(centre[1]),
        f64::from(centre[2]),
    );
    assert!((c - want_centre).norm() < 1e-12, "{c}");
    let want_q = UnitQuaternion::from_quaternion(Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    ));
    assert!(loc.result.pose.quaternion().angle_to(&want_q) < 1e-12);
    // camera_from_world: the centre maps to the camera's origin.
    assert!(loc.result.pose.transform_point(&want_centre).norm() < 1e-12);
}

fn with_layout(model: &str, layout: OutputLayout) -> NetworkContract {
    NetworkContract {
        output_layout: layout,
        ..contract(model)
    }
}

fn refused(model: &str, contract: NetworkContract) -> String {
    let path = fixtures().join(format!("{model}.onnx"));
    let err = Network::from_file(&path, contract, &NetworkOptions::default())
        .expect_err("a contract whose layout does not fit the model");
    assert!(matches!(err, ModelError::ContractMismatch { .. }), "{err}");
    err.to_string()
}

#[test]
fn a_layout_that_does_not_fit_the_model_is_refused_with_a_hint() {
    // A [1, 7] pose model under a per-pixel layout: rank 2, not 4.
    let text = refused("pose", with_layout("pose", OutputLayout::LabelsThenXyzNchw));
    assert!(
        text.contains("rank") && text.contains("labels_then_xyz_nchw") && text.contains("pose_nc"),
        "{text}"
    );
    // The 3-channel world field as labels + coordinates: 6 channels wanted.
    let text = refused(
        "world",
        with_layout("world", OutputLayout::LabelsThenXyzWorldNchw),
    );
    assert!(
        text.contains("channels") && text.contains('6') && text.contains("xyz_world_nchw"),
        "{text}"
    );
    // The 6-channel scene model as world coordinates only: 3 wanted.
    let text = refused("scene", with_layout("scene", OutputLayout::XyzWorldNchw));
    assert!(
        text.contains("3 world coordinates") && text.contains("labels_then_xyz"),
        "{text}"
    );
    // A per-pixel model as a direct pose.
    let text = refused("scene", with_layout("scene", OutputLayout::PoseNc));
    assert!(text.contains("rank") && text.contains("[N, 7]"), "{text}");
    // The world field under its own layout but a wrong stride.
    let mut c = contract("world");
    c.output_stride = 4;
    let text = refused("world", c);
    assert!(text.contains("stride 4"), "{text}");
}
