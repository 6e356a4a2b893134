//! Training targets: the paper's z-buffer rule on configurations whose
//! answer is known, checked against a direct (sequential) implementation.

use crate::import_common::{
    BACK, BEHIND, FRONT, ROAD, looking_along_x, render_labels, sample_points, scene_instance_mask,
    street,
};
use gucr_core::nalgebra::Vector3;
use gucr_core::targets::{NO_POINT, TargetCloud, TargetOptions, Targets, project_targets};
use gucr_core::{Camera, GeometryError, Pose};

/// The rule as stated, one pixel at a time: among the instance points that
/// land on (or, with a splat radius, near) the pixel and carry the pixel's
/// label, the closest (distance rounded to f32, then the lower index).
fn reference(
    camera: &Camera,
    pose: &Pose,
    labels: &[u16],
    points: &[Vector3<f32>],
    point_labels: &[u16],
    mask: &[bool],
    radius: i64,
) -> Vec<u32> {
    let (w, h) = (i64::from(camera.width()), i64::from(camera.height()));
    let mut best: Vec<(f32, u32)> = vec![(f32::INFINITY, NO_POINT); labels.len()];
    for (i, (p, &l)) in points.iter().zip(point_labels).enumerate() {
        if !mask.get(usize::from(l)).copied().unwrap_or(false) {
            continue;
        }
        let pc = pose.transform_point(&p.cast::<f64>());
        let Some(pixel) = camera.pixel_from_bearing(pc) else {
            continue;
        };
        let equirect = matches!(camera, Camera::Equirectangular { .. });
        if !equirect && !camera.contains(pixel) {
            continue;
        }
        let col = (pixel.x.floor() as i64).rem_euclid(w);
        let row = (pixel.y.floor() as i64).min(h - 1);
        let d = pc.norm() as f32;
        for dr in -radius..=radius {
            for dc in -radius..=radius {
                let r = row + dr;
                let mut c = col + dc;
                if equirect {
                    c = c.rem_euclid(w);
                }
                if r < 0 || r >= h || c < 0 || c >= w {
                    continue;
                }
                let k = (r * w + c) as usize;
                if labels[k] == l && (d, i as u32) < best[k] {
                    best[k] = (d, i as u32);
                }
            }
        }
    }
    best.into_iter().map(|(_, i)| i).collect()
}

struct Scene {
    camera: Camera,
    pose: Pose,
    labels: Vec<u16>,
    points: Vec<Vector3<f32>>,
    point_labels: Vec<u16>,
    truth: Vec<Vector3<f64>>,
}

fn scene(camera: Camera, per_patch: usize, seed: u64) -> Scene {
    let patches = street();
    let pose = looking_along_x(Vector3::new(0.0, 0.2, 0.1), 0.05);
    let labels = render_labels(&patches, &camera, &pose);
    let (truth, point_labels) = sample_points(&patches, per_patch, seed);
    Scene {
        camera,
        pose,
        labels,
        points: truth.iter().map(|p| p.cast::<f32>()).collect(),
        point_labels,
        truth,
    }
}

fn run(s: &Scene, radius: u32) -> Targets {
    project_targets(
        &s.camera,
        &s.pose,
        &s.labels,
        &s.points,
        &s.point_labels,
        &scene_instance_mask(),
        &TargetOptions {
            splat_radius: radius,
        },
    )
    .expect("scene inputs are valid")
}

#[test]
fn known_pixels_for_a_camera_looking_along_world_x() {
    // Camera at the origin looking along +x, top towards +z (the project's
    // reference orientation): ahead is the image centre, world +y (left) is a
    // quarter turn left, behind is the seam, up is the top row.
    let camera = Camera::equirectangular(360, 180);
    let pose = looking_along_x(Vector3::zeros(), 0.0);
    let points = [
        Vector3::new(10.0, 0.001, 0.001),
        Vector3::new(-0.001, 10.0, 0.001),
        Vector3::new(-10.0, 0.001, 0.001),
        Vector3::new(0.001, 0.001, 10.0),
    ]
    .map(|p: Vector3<f64>| p.cast::<f32>());
    let labels = vec![5u16; 360 * 180];
    let mut mask = vec![false; 6];
    mask[5] = true;
    let t = project_targets(
        &camera,
        &pose,
        &labels,
        &points,
        &[5; 4],
        &mask,
        &TargetOptions::default(),
    )
    .unwrap();
    let at = |col: usize, row: usize| t.point_index[row * 360 + col];
    assert_eq!(at(179, 89), 0, "ahead: just left of and above the centre");
    assert_eq!(at(89, 89), 1, "left: a quarter turn from the centre");
    assert_eq!(at(0, 89), 2, "behind: the seam");
    assert_eq!(at(135, 0), 3, "up: the top row");
    assert_eq!(t.counts.target_pixels, 4);
    assert_eq!(t.counts.projected, 4);
    let k = 89 * 360 + 179;
    assert_eq!(t.coords[k], [10.0, 0.001, 0.001]);
    assert!(t.coords[0].iter().all(|v| v.is_nan()));
}

#[test]
fn equirectangular_targets_follow_the_rule() {
    let s = scene(Camera::equirectangular(256, 128), 6000, 31);
    let t = run(&s, 0);
    let expected = reference(
        &s.camera,
        &s.pose,
        &s.labels,
        &s.points,
        &s.point_labels,
        &scene_instance_mask(),
        0,
    );
    assert_eq!(t.point_index, expected);

    let mut seen = [0usize; 8];
    for (k, &i) in t.point_index.iter().enumerate() {
        if i == NO_POINT {
            assert!(t.coords[k].iter().all(|v| v.is_nan()));
            continue;
        }
        let label = s.labels[k];
        // A target carries the pixel's label...
        assert_eq!(s.point_labels[i as usize], label);
        assert_eq!(
            t.coords[k],
            [
                s.points[i as usize].x,
                s.points[i as usize].y,
                s.points[i as usize].z
            ]
        );
        seen[usize::from(label)] += 1;
        let x = s.truth[i as usize].x;
        match label {
            // ...the front facade, never the hidden back facade of the same
            // building (closest same-label point)...
            FRONT => assert_eq!(x, 4.0, "pixel {k} took the back facade"),
            // ...the building behind, never the nearer front building that
            // also lands on its pixels (label rule)...
            BACK => assert_eq!(x, 8.0),
            // ...and points behind the camera project onto the back half.
            BEHIND => assert_eq!(x, -5.0),
            other => panic!("class label {other} got a target"),
        }
    }
    assert!(
        seen[usize::from(FRONT)] > 100
            && seen[usize::from(BACK)] > 100
            && seen[usize::from(BEHIND)] > 50,
        "{seen:?}"
    );
    assert_eq!(seen[usize::from(ROAD)], 0);
    let c = t.counts;
    assert_eq!(c.points, s.points.len());
    assert_eq!(c.instance_points, 4 * 6000);
    assert_eq!(c.projected, c.instance_points, "a sphere sees every point");
    assert_eq!(c.behind, 0);
    assert_eq!(c.target_pixels, seen.iter().sum::<usize>());
    assert_eq!(
        c.instance_pixels,
        s.labels
            .iter()
            .filter(|&&l| scene_instance_mask()[usize::from(l)])
            .count()
    );
    assert!(c.target_pixels <= c.instance_pixels);
}

#[test]
fn pinhole_targets_drop_points_behind() {
    let camera = Camera::pinhole(80, 60, 46.0, 45.0, 40.3, 29.6);
    let s = scene(camera, 6000, 32);
    let t = run(&s, 0);
    let expected = reference(
        &s.camera,
        &s.pose,
        &s.labels,
        &s.points,
        &s.point_labels,
        &scene_instance_mask(),
        0,
    );
    assert_eq!(t.point_index, expected);
    // Every BEHIND point is behind the image plane; none becomes a target.
    assert_eq!(t.counts.behind, 6000);
    assert!(
        t.point_index
            .iter()
            .all(|&i| i == NO_POINT || s.point_labels[i as usize] != BEHIND)
    );
    assert!(t.point_index.iter().filter(|&&i| i != NO_POINT).count() > 500);
    for (k, &i) in t.point_index.iter().enumerate() {
        if i != NO_POINT && s.labels[k] == FRONT {
            assert_eq!(s.truth[i as usize].x, 4.0);
        }
    }
}

#[test]
fn splatting_fills_sparse_clouds_and_keeps_the_rule() {
    for camera in [
        Camera::equirectangular(256, 128),
        Camera::pinhole(160, 120, 90.0, 90.0, 80.0, 60.0),
    ] {
        let s = scene(camera, 150, 33);
        let exact = run(&s, 0);
        for radius in [1u32, 2] {
            let splat = run(&s, radius);
            let expected = reference(
                &s.camera,
                &s.pose,
                &s.labels,
                &s.points,
                &s.point_labels,
                &scene_instance_mask(),
                i64::from(radius),
            );
            assert_eq!(splat.point_index, expected, "radius {radius}");
            assert!(
                splat.counts.target_pixels > exact.counts.target_pixels,
                "radius {radius}"
            );
            for (k, &i) in splat.point_index.iter().enumerate() {
                if i != NO_POINT {
                    assert_eq!(s.point_labels[i as usize], s.labels[k]);
                }
            }
            assert_eq!(splat.counts.label_matches, exact.counts.label_matches);
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let s = scene(Camera::equirectangular(256, 128), 3000, 34);
    let parallel = run(&s, 1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let serial = pool.install(|| run(&s, 1));
    assert_eq!(parallel.point_index, serial.point_index);
    assert_eq!(parallel.counts, serial.counts);
}

#[test]
fn exact_ties_go_to_the_lower_index() {
    let camera = Camera::equirectangular(36, 18);
    let pose = looking_along_x(Vector3::zeros(), 0.0);
    let p = Vector3::new(3.0f32, 0.01, 0.01);
    let labels = vec![2u16; 36 * 18];
    let t = project_targets(
        &camera,
        &pose,
        &labels,
        &[p, p, p],
        &[2, 2, 2],
        &[false, false, true],
        &TargetOptions::default(),
    )
    .unwrap();
    assert_eq!(t.counts.target_pixels, 1);
    assert!(t.point_index.contains(&0));
}

#[test]
fn bad_input_is_a_typed_error() {
    let camera = Camera::equirectangular(8, 4);
    let pose = Pose::identity();
    let opts = TargetOptions::default();
    let ok_points = [Vector3::new(1.0f32, 0.0, 0.0)];
    let labels = vec![0u16; 32];
    assert!(matches!(
        project_targets(
            &camera,
            &pose,
            &labels[..31],
            &ok_points,
            &[0],
            &[true],
            &opts
        ),
        Err(GeometryError::WrongShape { .. })
    ));
    assert!(matches!(
        project_targets(&camera, &pose, &labels, &ok_points, &[0, 0], &[true], &opts),
        Err(GeometryError::MismatchedLengths { .. })
    ));
    let nan = [ok_points[0], Vector3::new(f32::NAN, 0.0, 0.0)];
    assert_eq!(
        project_targets(&camera, &pose, &labels, &nan, &[0, 0], &[true], &opts),
        Err(GeometryError::NonFinite {
            what: "points",
            index: 1
        })
    );
    let mut bad_pose = pose;
    bad_pose.translation.x = f64::INFINITY;
    assert!(matches!(
        project_targets(
            &camera,
            &bad_pose,
            &labels,
            &ok_points,
            &[0],
            &[true],
            &opts
        ),
        Err(GeometryError::NonFinite { what: "pose", .. })
    ));
    assert!(
        project_targets(
            &Camera::pinhole(8, 4, 0.0, 1.0, 4.0, 2.0),
            &pose,
            &labels,
            &ok_points,
            &[0],
            &[true],
            &opts
        )
        .is_err()
    );
    // Empty inputs are fine.
    let t = project_targets(&camera, &pose, &labels, &[], &[], &[], &opts).unwrap();
    assert_eq!(t.counts.target_pixels, 0);
}

#[test]
fn a_prepared_cloud_gives_the_same_targets() {
    for camera in [
        Camera::equirectangular(256, 128),
        Camera::pinhole(80, 60, 46.0, 45.0, 40.3, 29.6),
    ] {
        let s = scene(camera, 800, 35);
        let cloud = TargetCloud::new(&s.points, &s.point_labels, &scene_instance_mask())
            .expect("valid cloud");
        assert_eq!(cloud.len(), 4 * 800, "class points are dropped");
        for radius in [0, 1] {
            let direct = run(&s, radius);
            let prepared = cloud
                .project(
                    &s.camera,
                    &s.pose,
                    &s.labels,
                    &TargetOptions {
                        splat_radius: radius,
                    },
                )
                .expect("valid image");
            assert_eq!(direct.point_index, prepared.point_index);
            assert_eq!(direct.counts, prepared.counts);
            let bits = |t: &Targets| -> Vec<[u32; 3]> {
                t.coords.iter().map(|c| c.map(f32::to_bits)).collect()
            };
            assert_eq!(bits(&direct), bits(&prepared));
        }
    }
    let nan = [Vector3::new(f32::NAN, 0.0, 0.0)];
    assert!(TargetCloud::new(&nan, &[0], &[true]).is_err());
    assert!(
        TargetCloud::new(&[], &[], &[])
            .expect("empty is fine")
            .is_empty()
    );
}
