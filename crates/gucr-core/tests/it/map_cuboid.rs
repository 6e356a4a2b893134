//! Cuboid fitting (yaw and extents of rotated boxes, outliers, degenerate
//! instances) and training targets by ray casting cuboids.

use crate::map_common;

use std::f64::consts::{FRAC_PI_2, PI};

use approx::assert_relative_eq;
use gucr_core::map::{Cuboid, CuboidFitOptions, MapError, cuboid_targets, fit_cuboid, fit_cuboids};
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::rng::Rng;
use gucr_core::{Camera, LabelId, Pose};

/// The difference of two yaws of an upright rectangle (symmetric under a half turn).
fn yaw_difference(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

fn assert_same_box(fit: &Cuboid, truth: &Cuboid, tol: f64) {
    assert_eq!(fit.label, truth.label);
    assert!(
        fit.half_extents.x >= fit.half_extents.y,
        "canonical: x is the long side"
    );
    assert!(
        fit.yaw > -FRAC_PI_2 && fit.yaw <= FRAC_PI_2,
        "canonical yaw {}",
        fit.yaw
    );
    assert_relative_eq!(fit.centre, truth.centre, epsilon = tol);
    assert_relative_eq!(fit.half_extents, truth.half_extents, epsilon = tol);
    assert!(
        yaw_difference(fit.yaw, truth.yaw) < tol / 10.0,
        "yaw {} vs {}",
        fit.yaw,
        truth.yaw
    );
}

#[test]
fn fit_recovers_rotated_boxes_exactly() {
    let mut rng = Rng::new(10);
    for truth in map_common::true_boxes() {
        let pts = map_common::box_surface_points(&mut rng, &truth, 2000);
        let fit = fit_cuboid(truth.label, &pts, &CuboidFitOptions::default()).unwrap();
        assert_same_box(&fit, &truth, 1e-6);
    }
    // Every yaw, including the axis-aligned and diagonal ones.
    for k in 0..24 {
        let truth = Cuboid {
            label: 9,
            centre: Vector3::new(-500.0, 800.0, 3.0),
            half_extents: Vector3::new(6.0, 2.5, 3.0),
            yaw: -FRAC_PI_2 + PI * f64::from(k) / 24.0 + 1e-3,
        };
        let pts = map_common::box_surface_points(&mut rng, &truth, 300);
        let fit = fit_cuboid(9, &pts, &CuboidFitOptions::default()).unwrap();
        assert_same_box(&fit, &truth, 1e-6);
    }
}

#[test]
fn fit_cuboids_handles_a_whole_cloud() {
    let labels = map_common::labels();
    let cloud = map_common::city_cloud(11, 1500);
    let fits = fit_cuboids(&cloud, &labels, &CuboidFitOptions::default()).unwrap();
    let truth = map_common::true_boxes();
    assert_eq!(
        fits.len(),
        truth.len(),
        "label 7 has no points and no cuboid"
    );
    for (f, t) in fits.iter().zip(&truth) {
        // The cloud is f32 about 3.4 km from the origin: ~0.5 mm resolution.
        assert_same_box(f, t, 2e-3);
    }
    assert_eq!(
        fits,
        fit_cuboids(&cloud, &labels, &CuboidFitOptions::default()).unwrap()
    );
}

#[test]
fn outlier_fraction_ignores_stray_points() {
    let mut rng = Rng::new(12);
    let truth = map_common::true_boxes()[0];
    let mut pts = map_common::box_surface_points(&mut rng, &truth, 5000);
    // 0.5% of points mislabelled from across the street, some high up.
    for i in 0..25 {
        pts.push(truth.centre + Vector3::new(60.0 + f64::from(i), -30.0, 40.0 * rng.unit_f64()));
    }
    let plain = fit_cuboid(3, &pts, &CuboidFitOptions::default()).unwrap();
    assert!(
        plain.half_extents.x > 30.0,
        "without trimming the strays stretch the box"
    );
    let robust = fit_cuboid(
        3,
        &pts,
        &CuboidFitOptions {
            outlier_fraction: 0.01,
        },
    )
    .unwrap();
    assert!(
        yaw_difference(robust.yaw, truth.yaw) < 0.01,
        "yaw {}",
        robust.yaw
    );
    assert_relative_eq!(robust.half_extents, truth.half_extents, max_relative = 0.02);
    assert_relative_eq!(robust.centre, truth.centre, epsilon = 0.2);
}

#[test]
fn degenerate_instances_give_flat_cuboids() {
    let opts = CuboidFitOptions::default();
    let one = fit_cuboid(3, &[Vector3::new(1.0, 2.0, 3.0)], &opts).unwrap();
    assert_eq!(one.half_extents, Vector3::zeros());
    assert_eq!(one.centre, Vector3::new(1.0, 2.0, 3.0));
    // A wall seen from one side: points on a vertical plane along (1, 1).
    let wall: Vec<Vector3<f64>> = (0..50)
        .map(|i| Vector3::new(f64::from(i % 10), f64::from(i % 10), f64::from(i / 10)))
        .collect();
    let flat = fit_cuboid(3, &wall, &opts).unwrap();
    assert_relative_eq!(flat.yaw, PI / 4.0, epsilon = 1e-12);
    assert_relative_eq!(
        flat.half_extents,
        Vector3::new(4.5 * 2f64.sqrt(), 0.0, 2.0),
        epsilon = 1e-9
    );
    // Ray casting a flat cuboid still finds its face.
    let t = flat
        .ray_hit(&Vector3::new(10.0, 5.0, 2.0), &Vector3::new(-1.0, 0.0, 0.0))
        .unwrap();
    assert_relative_eq!(t, 5.0, epsilon = 1e-9);

    assert!(matches!(
        fit_cuboid(3, &[], &opts),
        Err(MapError::NoPoints { label: 3 })
    ));
    assert!(matches!(
        fit_cuboid(3, &[Vector3::new(f64::NAN, 0.0, 0.0)], &opts),
        Err(MapError::NonFinite { index: 0, .. })
    ));
    assert!(matches!(
        fit_cuboid(
            3,
            &[Vector3::zeros()],
            &CuboidFitOptions {
                outlier_fraction: 0.5
            }
        ),
        Err(MapError::InvalidOption { .. })
    ));
}

#[test]
fn cuboid_serde_round_trip() {
    let c = map_common::true_boxes()[1];
    let json = serde_json::to_string(&c).unwrap();
    assert!(json.contains("\"half_extents\""), "{json}");
    let back: Cuboid = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
}

/// A camera in the street between the buildings, looking along world +x,
/// top towards +z (rotation rows (0,-1,0), (0,0,-1), (1,0,0)), turned by `turn`.
fn street_pose(turn: f64) -> Pose {
    let look_x = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0,
    ));
    let rotation = look_x * Rotation3::from_axis_angle(&Vector3::z_axis(), turn);
    let centre = Vector3::from(map_common::CITY_ORIGIN) + Vector3::new(15.0, -20.0, 2.5);
    Pose::from_centre(rotation, centre)
}

/// The label image a renderer of the boxes would make: the closest box, else sky (0).
fn render_labels(camera: &Camera, pose: &Pose, boxes: &[Cuboid]) -> Vec<LabelId> {
    let centre = pose.centre_in_world();
    let mut labels = Vec::new();
    for row in 0..camera.height() {
        for col in 0..camera.width() {
            let dir = pose.rotation.inverse() * camera.bearing_from_pixel_index(col, row);
            let hit = boxes
                .iter()
                .filter_map(|b| b.ray_hit(&centre, &dir).map(|t| (t, b.label)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            labels.push(hit.map_or(0, |(_, l)| l));
        }
    }
    labels
}

/// Whether a world point is on the surface of `c` (within `tol` metres).
fn on_surface(c: &Cuboid, p: &Vector3<f64>, tol: f64) -> bool {
    let q = c.local_from_world(p);
    let inside = (0..3).all(|k| q[k].abs() <= c.half_extents[k] + tol);
    let on_face = (0..3).any(|k| (q[k].abs() - c.half_extents[k]).abs() <= tol);
    inside && on_face
}

#[test]
fn targets_lie_on_the_pixels_own_cuboid() {
    let boxes = map_common::true_boxes();
    let mut occlusions_checked = 0;
    for (camera, turn) in [
        (Camera::equirectangular(128, 64), 0.3),
        (Camera::pinhole(80, 60, 50.0, 50.0, 40.0, 30.0), 1.9),
    ] {
        let pose = street_pose(turn);
        let mut labels = render_labels(&camera, &pose, &boxes);
        let seen = labels.iter().filter(|&&l| l != 0).count();
        assert!(seen > 200, "the view must see buildings ({seen})");
        // A sky pixel mislabelled as building 3 (its ray misses box 3), and a
        // pixel that sees one building labelled as another (occlusion in the
        // real image): targets follow the label, not the nearest box.
        let sky = labels.iter().position(|&l| l == 0).unwrap();
        labels[sky] = 3;
        // A pixel whose ray passes through two boxes: label it with the far one.
        let centre = pose.centre_in_world();
        let occluded = (0..labels.len()).find_map(|i| {
            let (col, row) = (i as u32 % camera.width(), i as u32 / camera.width());
            let dir = pose.rotation.inverse() * camera.bearing_from_pixel_index(col, row);
            let mut hits: Vec<(f64, &Cuboid)> = boxes
                .iter()
                .filter_map(|b| b.ray_hit(&centre, &dir).map(|t| (t, b)))
                .collect();
            hits.sort_by(|a, b| a.0.total_cmp(&b.0));
            (hits.len() >= 2).then(|| (i, *hits[1].1, hits[1].0))
        });
        if let Some((i, far, _)) = occluded {
            labels[i] = far.label;
            occlusions_checked += 1;
        }

        let t = cuboid_targets(&camera, &pose, &labels, &boxes).unwrap();
        let instance_pixels = labels.iter().filter(|&&l| l != 0).count();
        assert_eq!(t.coords.len(), labels.len());
        assert_eq!(t.pixels_with_cuboid, instance_pixels);
        let mut finite = 0;
        for (i, (&label, c)) in labels.iter().zip(&t.coords).enumerate() {
            let (col, row) = (
                (i % camera.width() as usize) as u32,
                (i / camera.width() as usize) as u32,
            );
            if !c[0].is_finite() {
                assert!(c.iter().all(|v| v.is_nan()));
                continue;
            }
            finite += 1;
            assert_eq!(t.get(col, row), Some(*c));
            let b = boxes
                .iter()
                .find(|b| b.label == label)
                .expect("finite targets only on cuboid labels");
            let p = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
            assert!(
                on_surface(b, &p, 2e-3),
                "pixel {i}: {p:?} is not on cuboid {label}"
            );
            // The target is seen through this pixel.
            let bearing = camera.bearing_from_pixel_index(col, row);
            let dir = (pose.transform_point(&p)).normalize();
            assert!((dir - bearing).norm() < 1e-5, "pixel {i}");
            assert!((p - centre).norm() > 0.1);
        }
        assert_eq!(finite, t.hits);
        assert_eq!(
            t.get(sky as u32 % camera.width(), sky as u32 / camera.width()),
            None
        );
        assert!(t.misses() >= 1, "the mislabelled sky pixel misses box 3");
        // The occluded pixel targets the far box, at the far distance.
        if let Some((i, far, distance)) = occluded {
            let c = t.coords[i];
            let p = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
            assert!(on_surface(&far, &p, 2e-3));
            assert_relative_eq!((p - centre).norm(), distance, epsilon = 2e-3);
        }
        // Class pixels have no target.
        for (l, c) in labels.iter().zip(&t.coords) {
            if *l == 0 {
                assert!(c[0].is_nan());
            }
        }
    }
    assert!(
        occlusions_checked > 0,
        "no view had a pixel seeing two boxes"
    );
}

#[test]
fn camera_inside_a_cuboid_sees_its_inner_walls() {
    let b = map_common::true_boxes()[0];
    let camera = Camera::equirectangular(32, 16);
    let pose = Pose::from_centre(street_pose(0.0).rotation, b.centre);
    let labels = vec![b.label; 32 * 16];
    let t = cuboid_targets(&camera, &pose, &labels, &[b]).unwrap();
    assert_eq!(t.hits, 32 * 16);
    for c in &t.coords {
        let p = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
        assert!(on_surface(&b, &p, 2e-3));
    }
}

#[test]
fn ray_casting_rejects_bad_input() {
    let boxes = map_common::true_boxes();
    let camera = Camera::equirectangular(16, 8);
    let pose = street_pose(0.0);
    let labels = vec![3u16; 16 * 8];
    assert!(matches!(
        cuboid_targets(&camera, &pose, &labels[..10], &boxes),
        Err(MapError::WrongShape { .. })
    ));
    let twice = [boxes[0], boxes[0]];
    assert!(matches!(
        cuboid_targets(&camera, &pose, &labels, &twice),
        Err(MapError::InvalidContent { .. })
    ));
    let mut nan_pose = pose;
    nan_pose.translation.x = f64::NAN;
    assert!(matches!(
        cuboid_targets(&camera, &nan_pose, &labels, &boxes),
        Err(MapError::NonFinite { .. })
    ));
    assert!(matches!(
        cuboid_targets(&Camera::equirectangular(0, 8), &pose, &[], &boxes),
        Err(MapError::Geometry(_))
    ));
    let mut negative = boxes[0];
    negative.half_extents.y = -1.0;
    assert!(cuboid_targets(&camera, &pose, &labels, &[negative]).is_err());
}
