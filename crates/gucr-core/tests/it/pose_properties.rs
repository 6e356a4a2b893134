//! Property tests (proptest: random cases, shrunk to a minimal failing one)
//! of the pose engine: exact recovery by P3P, EPnP and RANSAC for random
//! poses with points all around the camera, and no panic on any input.
//!
//! `pose_engine` holds the seeded statistical tests (noise bounds, outlier
//! sweeps); these state what must hold for *every* well-conditioned case.
//! Reproduce a failure with the seed proptest prints
//! (`PROPTEST_CASES=1000 cargo test -p gucr-core --test it pose_properties`
//! runs more cases).

use gucr_core::Pose;
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::pose::{
    AbsolutePoseOptions, MinimalSolver, RansacOptions, epnp, estimate_absolute_pose, p3p,
};
use proptest::prelude::*;

/// A unit vector from two uniform numbers (uniform on the sphere).
fn unit(u: f64, v: f64) -> Vector3<f64> {
    let z = 2.0 * u - 1.0;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = std::f64::consts::TAU * v;
    Vector3::new(r * phi.cos(), r * phi.sin(), z)
}

prop_compose! {
    /// Any rotation and a camera centre within 100 m of the origin.
    fn any_pose()(axis in (0.0..1.0f64, 0.0..1.0f64), angle in 0.0..std::f64::consts::PI,
                  centre in prop::array::uniform3(-100.0..100.0f64)) -> Pose {
        Pose::from_centre(
            Rotation3::from_scaled_axis(unit(axis.0, axis.1) * angle),
            Vector3::from(centre),
        )
    }
}

prop_compose! {
    /// A direction anywhere on the sphere (in front of or behind the camera)
    /// and a depth of 1 to 60 m.
    fn any_ray()(u in 0.0..1.0f64, v in 0.0..1.0f64, depth in 1.0..60.0f64) -> Vector3<f64> {
        unit(u, v) * depth
    }
}

/// Bearings and world points of camera-frame points under `pose`.
fn observe(pose: &Pose, in_camera: &[Vector3<f64>]) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let world_from_camera = pose.inverse();
    (
        in_camera.iter().map(Vector3::normalize).collect(),
        in_camera
            .iter()
            .map(|p| world_from_camera.transform_point(p))
            .collect(),
    )
}

/// Smallest angle between two of the bearings, degrees.
fn min_separation_deg(bearings: &[Vector3<f64>]) -> f64 {
    let mut best = f64::INFINITY;
    for (i, a) in bearings.iter().enumerate() {
        for b in &bearings[i + 1..] {
            best = best.min(a.angle(b).to_degrees());
        }
    }
    best
}

/// How far a triangle is from degenerate: its smallest height over its
/// longest side (0 for collinear points, 0.87 for an equilateral one).
fn triangle_shape(p: &[Vector3<f64>; 3]) -> f64 {
    let sides = [p[1] - p[0], p[2] - p[1], p[0] - p[2]];
    let longest = sides.iter().map(Vector3::norm).fold(0.0, f64::max);
    let area2 = sides[0].cross(&sides[1]).norm();
    area2 / (longest * longest)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// P3P: one of the returned solutions is the true pose, to 1e-6 degrees,
    /// wherever the three points are around the camera. Cases that are
    /// genuinely ill-conditioned are excluded: bearings within 10 degrees of
    /// each other, near-collinear world points, and a camera close to the
    /// "danger cylinder" (where P3P's solutions merge).
    #[test]
    fn p3p_returns_the_true_pose(pose in any_pose(), rays in prop::array::uniform3(any_ray())) {
        let (bearings, points) = observe(&pose, &rays);
        prop_assume!(min_separation_deg(&bearings) > 10.0);
        let points: [Vector3<f64>; 3] = [points[0], points[1], points[2]];
        prop_assume!(triangle_shape(&points) > 0.1);
        let bearings: [Vector3<f64>; 3] = [bearings[0], bearings[1], bearings[2]];
        let mut solutions = Vec::new();
        p3p(&bearings, &points, &mut solutions);
        // Near the danger cylinder the true solution is a double root and only
        // determined to about the square root of machine precision.
        let best = solutions
            .iter()
            .map(|s| s.rotation_error_deg(&pose))
            .fold(f64::INFINITY, f64::min);
        let near_danger = danger_cylinder_margin(&points, &pose) < 0.05;
        prop_assert!(solutions.len() <= 4, "{} solutions", solutions.len());
        prop_assert!(best < 1e-6 || near_danger,
            "best rotation error {best} deg over {} solutions", solutions.len());
        // Every solution maps the three points onto their bearings.
        for s in &solutions {
            for (b, x) in bearings.iter().zip(&points) {
                let angle = s.transform_point(x).angle(b).to_degrees();
                prop_assert!(angle < 1e-5 || near_danger, "a solution is {angle} deg off a bearing");
            }
        }
    }

    /// EPnP on 6 to 300 points all around the camera recovers the pose.
    #[test]
    fn epnp_recovers_the_pose(pose in any_pose(), rays in prop::collection::vec(any_ray(), 6..300)) {
        let (bearings, points) = observe(&pose, &rays);
        prop_assume!(spread_ratio(&points) > 0.05);
        let estimate = epnp(&bearings, &points).unwrap();
        prop_assert!(estimate.rotation_error_deg(&pose) < 1e-6, "{} deg", estimate.rotation_error_deg(&pose));
        prop_assert!(estimate.position_error(&pose) < 1e-6 * (1.0 + pose.centre_in_world().norm()));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// RANSAC (P3P samples, LO, refinement) recovers the exact pose from
    /// noise-free inliers mixed with 0-80% outliers, for any pose.
    #[test]
    fn ransac_recovers_the_pose_among_outliers(
        pose in any_pose(),
        rays in prop::collection::vec(any_ray(), 150..400),
        outlier_ratio in 0.0..0.8f64,
        wrong in prop::collection::vec(any_ray(), 400),
        seed in any::<u64>(),
    ) {
        let (bearings, mut points) = observe(&pose, &rays);
        let n_out = (outlier_ratio * points.len() as f64) as usize;
        let world_from_camera = pose.inverse();
        for (p, w) in points.iter_mut().zip(&wrong).take(n_out) {
            *p = world_from_camera.transform_point(w);
        }
        let options = AbsolutePoseOptions {
            ransac: RansacOptions { seed, max_iterations: 5000, ..RansacOptions::default() },
            ..AbsolutePoseOptions::default()
        };
        let result = estimate_absolute_pose(&bearings, &points, &options).unwrap();
        prop_assert!(result.pose.rotation_error_deg(&pose) < 1e-6, "{} deg", result.pose.rotation_error_deg(&pose));
        prop_assert!(result.num_inliers >= points.len() - n_out);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Whatever arrives (NaN, infinities, zeros, huge values, mismatched
    /// lengths, any options), the engine returns a pose or a typed error and
    /// never panics.
    #[test]
    fn no_input_makes_the_engine_panic(
        bearings in prop::collection::vec(prop::array::uniform3(weird_f64()), 0..12),
        points in prop::collection::vec(prop::array::uniform3(weird_f64()), 0..12),
        max_iterations in 0usize..50,
        min_iterations in 0usize..100,
        threshold_deg in weird_f64(),
        confidence in weird_f64(),
        epnp_samples in 3usize..8,
        use_epnp in any::<bool>(),
        min_inliers in 0usize..10,
    ) {
        let bearings: Vec<Vector3<f64>> = bearings.into_iter().map(Vector3::from).collect();
        let points: Vec<Vector3<f64>> = points.into_iter().map(Vector3::from).collect();
        let options = AbsolutePoseOptions {
            ransac: RansacOptions {
                max_iterations,
                min_iterations,
                threshold_deg,
                confidence,
                solver: if use_epnp { MinimalSolver::Epnp { sample_size: epnp_samples } } else { MinimalSolver::P3p },
                min_inliers,
                ..RansacOptions::default()
            },
            ..AbsolutePoseOptions::default()
        };
        let outcome = std::panic::catch_unwind(|| estimate_absolute_pose(&bearings, &points, &options));
        prop_assert!(outcome.is_ok(), "panicked on bearings {bearings:?}, points {points:?}, options {options:?}");
        if let Ok(Ok(result)) = outcome {
            prop_assert!(result.pose.is_finite());
        }
        let outcome = std::panic::catch_unwind(|| epnp(&bearings, &points));
        prop_assert!(outcome.is_ok(), "epnp panicked on bearings {bearings:?}, points {points:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any options on a well-posed problem: a pose, or a typed error naming
    /// the option, never a panic.
    #[test]
    fn no_options_make_the_engine_panic(
        pose in any_pose(),
        rays in prop::collection::vec(any_ray(), 20..60),
        max_iterations in 0usize..300,
        min_iterations in 0usize..600,
        threshold_deg in weird_f64(),
        confidence in weird_f64(),
        adaptive in any::<bool>(),
        local_optimisation in any::<bool>(),
        epnp_samples in 3usize..8,
        use_epnp in any::<bool>(),
        min_inliers in 0usize..80,
        refine in any::<bool>(),
        loss_scale_deg in weird_f64(),
    ) {
        let (bearings, points) = observe(&pose, &rays);
        let options = AbsolutePoseOptions {
            ransac: RansacOptions {
                max_iterations,
                min_iterations,
                threshold_deg: threshold_deg.abs(),
                confidence: confidence.abs().fract(),
                adaptive,
                local_optimisation,
                solver: if use_epnp { MinimalSolver::Epnp { sample_size: epnp_samples } } else { MinimalSolver::P3p },
                min_inliers,
                parallel: false,
                ..RansacOptions::default()
            },
            refine: gucr_core::pose::RefineOptions {
                enabled: refine,
                loss_scale_deg,
                ..Default::default()
            },
        };
        let outcome = std::panic::catch_unwind(|| estimate_absolute_pose(&bearings, &points, &options));
        prop_assert!(outcome.is_ok(), "panicked with options {options:?}");
    }
}

/// Ordinary numbers mixed with the values that break careless code.
fn weird_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -50.0..50.0f64,
        1 => Just(0.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => Just(1e-300),
        1 => Just(1.0),
    ]
}

/// Smallest over largest standard deviation of the points (0 when they lie
/// on a line).
fn spread_ratio(points: &[Vector3<f64>]) -> f64 {
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        scatter += d * d.transpose();
    }
    let e = scatter.symmetric_eigenvalues();
    let (lo, hi) = (e.min().max(0.0), e.max());
    if hi > 0.0 { (lo / hi).sqrt() } else { 0.0 }
}

/// Relative distance of the camera centre from the cylinder through the
/// three points' circumcircle, perpendicular to their plane (P3P's danger
/// cylinder): 0 on it.
fn danger_cylinder_margin(points: &[Vector3<f64>; 3], pose: &Pose) -> f64 {
    let (a, b, c) = (points[0], points[1], points[2]);
    let ab = b - a;
    let ac = c - a;
    let normal = ab.cross(&ac);
    let n2 = normal.norm_squared();
    let centre = a
        + (normal.cross(&ab) * ac.norm_squared() + ac.cross(&normal) * ab.norm_squared())
            / (2.0 * n2);
    let radius = (a - centre).norm();
    let axis = normal / n2.sqrt();
    let d = pose.centre_in_world() - centre;
    let radial = (d - axis * d.dot(&axis)).norm();
    ((radial - radius) / radius).abs()
}
