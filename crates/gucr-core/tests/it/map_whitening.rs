//! Whitening statistics: zero mean and identity covariance after whitening,
//! robustness for few or planar points, determinism, errors.

use crate::map_common;

use approx::assert_relative_eq;
use gucr_core::map::{
    MapError, WhiteningOptions, cuboid_stats, instance_stats, stats_from_points, whiten_instances,
};
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::rng::Rng;
use gucr_core::{InstanceStats, PointCloud};

/// Mean and population covariance of whitened points.
fn whitened_moments(s: &InstanceStats, points: &[Vector3<f64>]) -> (Vector3<f64>, Matrix3<f64>) {
    let c: Vec<Vector3<f64>> = points.iter().map(|p| s.whiten(p)).collect();
    let n = c.len() as f64;
    let mean = c.iter().sum::<Vector3<f64>>() / n;
    let cov = c
        .iter()
        .map(|x| (x - mean) * (x - mean).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    (mean, cov)
}

fn condition(m: &Matrix3<f64>) -> f64 {
    let sv = m.singular_values();
    sv.max() / sv.min()
}

/// Anisotropic Gaussian blobs, rotated arbitrarily, far from the origin.
fn blob(
    rng: &mut Rng,
    n: usize,
    centre: Vector3<f64>,
    sigma: Vector3<f64>,
    axis_angle: Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let r = Rotation3::from_scaled_axis(axis_angle);
    (0..n)
        .map(|_| {
            // Box-Muller normals.
            let mut g = Vector3::zeros();
            for k in 0..3 {
                let (u, v) = (rng.unit_f64().max(1e-300), rng.unit_f64());
                g[k] = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos() * sigma[k];
            }
            centre + r * g
        })
        .collect()
}

#[test]
fn whitened_points_have_zero_mean_and_identity_covariance() {
    let mut rng = Rng::new(1);
    let pts = blob(
        &mut rng,
        5000,
        Vector3::new(1500.0, -2500.0, 12.0),
        Vector3::new(9.0, 3.0, 1.5),
        Vector3::new(0.3, -0.8, 1.9),
    );
    let s = stats_from_points(3, &pts, &WhiteningOptions::default()).unwrap();
    let (mean, cov) = whitened_moments(&s, &pts);
    assert_relative_eq!(mean, Vector3::zeros(), epsilon = 1e-9);
    assert_relative_eq!(cov, Matrix3::identity(), epsilon = 1e-9);
    assert_relative_eq!(
        s.whitening * s.unwhitening,
        Matrix3::identity(),
        epsilon = 1e-12
    );
    assert!(
        s.unwhitening.determinant() > 0.0,
        "axes must form a right-handed frame"
    );
    for p in &pts[..20] {
        assert_relative_eq!(s.unwhiten(&s.whiten(p)), *p, epsilon = 1e-9);
    }
}

#[test]
fn cloud_statistics_per_instance_ignore_classes_and_report_missing() {
    let labels = map_common::labels();
    let cloud = map_common::city_cloud(2, 3000);
    let out = whiten_instances(&cloud, &labels, &WhiteningOptions::default()).unwrap();
    assert_eq!(
        out.stats.iter().map(|s| s.label).collect::<Vec<_>>(),
        vec![3, 4, 5, 6]
    );
    assert_eq!(out.without_points, vec![7]);
    for (s, summary) in out.stats.iter().zip(&out.summaries) {
        assert_eq!(s.label, summary.label);
        let pts: Vec<Vector3<f64>> = cloud
            .positions
            .iter()
            .zip(&cloud.labels)
            .filter(|(_, l)| **l == s.label)
            .map(|(p, _)| p.cast::<f64>())
            .collect();
        assert_eq!(summary.point_count, pts.len());
        assert!(summary.std_devs_m[0] >= summary.std_devs_m[1]);
        assert!(summary.std_devs_m[1] >= summary.std_devs_m[2]);
        assert_eq!(summary.floored, [false; 3], "boxes are not flat");
        let (mean, cov) = whitened_moments(s, &pts);
        assert_relative_eq!(mean, Vector3::zeros(), epsilon = 1e-6);
        assert_relative_eq!(cov, Matrix3::identity(), epsilon = 1e-6);
    }
    // Identical input, identical output (bit for bit).
    let again = instance_stats(&cloud, &labels, &WhiteningOptions::default()).unwrap();
    assert_eq!(again, out.stats);
}

#[test]
fn axes_do_not_depend_on_point_order() {
    let mut rng = Rng::new(3);
    let mut pts = blob(
        &mut rng,
        400,
        Vector3::new(10.0, 20.0, 5.0),
        Vector3::new(4.0, 2.0, 1.0),
        Vector3::new(1.0, 0.5, -0.2),
    );
    let a = stats_from_points(3, &pts, &WhiteningOptions::default()).unwrap();
    pts.reverse();
    let b = stats_from_points(3, &pts, &WhiteningOptions::default()).unwrap();
    assert_relative_eq!(a.unwhitening, b.unwhitening, epsilon = 1e-9);
    // Each principal axis has its largest component positive.
    for k in 0..2 {
        let axis = a.unwhitening.column(k).normalize();
        let largest = axis.iamax();
        assert!(axis[largest] > 0.0, "axis {k} = {axis:?}");
    }
}

#[test]
fn few_and_degenerate_instances_stay_finite_and_invertible() {
    let opts = WhiteningOptions::default();
    let one = vec![Vector3::new(100.0, 200.0, 3.0)];
    let two = vec![Vector3::new(0.0, 0.0, 0.0), Vector3::new(4.0, 0.0, 3.0)];
    let collinear: Vec<Vector3<f64>> = (0..10)
        .map(|i| Vector3::new(1.0, 2.0, 3.0) * f64::from(i))
        .collect();
    let mut rng = Rng::new(4);
    // A facade: a vertical plane x = 7, 30 m wide and 12 m high.
    let facade: Vec<Vector3<f64>> = (0..500)
        .map(|_| Vector3::new(7.0, 30.0 * rng.unit_f64(), 12.0 * rng.unit_f64()))
        .collect();
    for (name, pts, floored_axes) in [
        ("one point", &one, 3usize),
        ("two points", &two, 2),
        ("collinear", &collinear, 2),
        ("facade", &facade, 1),
    ] {
        let s = stats_from_points(5, pts, &opts).unwrap();
        assert!(
            s.unwhitening
                .iter()
                .chain(s.whitening.iter())
                .all(|v| v.is_finite()),
            "{name}"
        );
        assert_relative_eq!(
            s.whitening * s.unwhitening,
            Matrix3::identity(),
            epsilon = 1e-9
        );
        assert!(
            condition(&s.unwhitening) <= opts.max_condition * (1.0 + 1e-9),
            "{name}"
        );
        let sv = s.unwhitening.singular_values();
        assert!(sv.min() >= opts.min_std_m * (1.0 - 1e-9), "{name}: {sv:?}");
        let (mean, cov) = whitened_moments(&s, pts);
        assert_relative_eq!(mean, Vector3::zeros(), epsilon = 1e-9);
        // Unfloored axes have unit variance, floored ones less.
        let unit_axes = (0..3).filter(|&k| (cov[(k, k)] - 1.0).abs() < 1e-9).count();
        assert_eq!(unit_axes, 3 - floored_axes, "{name}: {cov}");
    }
    // The facade's normal is the floored (last) axis: whitened x is constant.
    let s = stats_from_points(5, &facade, &opts).unwrap();
    assert_relative_eq!(
        s.unwhitening.column(2).normalize().x.abs(),
        1.0,
        epsilon = 1e-9
    );

    // Through the cloud API: labels table, a single-point instance.
    let labels = map_common::labels();
    let cloud = PointCloud {
        positions: vec![Vector3::new(1.0, 2.0, 3.0)],
        colours: vec![[0; 3]],
        labels: vec![4],
    };
    let out = whiten_instances(&cloud, &labels, &opts).unwrap();
    assert_eq!(out.stats.len(), 1);
    assert_eq!(out.summaries[0].floored, [true; 3]);
    assert_relative_eq!(
        out.stats[0].unwhitening,
        Matrix3::identity() * opts.min_std_m,
        epsilon = 1e-12
    );
}

#[test]
fn relative_floor_bounds_the_condition_number() {
    // A 200 m long, 1 m wide, 0.5 m high wall: the floor follows the largest axis.
    let mut rng = Rng::new(5);
    let pts: Vec<Vector3<f64>> = (0..2000)
        .map(|_| Vector3::new(200.0 * rng.unit_f64(), rng.unit_f64(), 0.5 * rng.unit_f64()))
        .collect();
    let opts = WhiteningOptions {
        min_std_m: 0.01,
        max_condition: 50.0,
    };
    let s = stats_from_points(3, &pts, &opts).unwrap();
    assert_relative_eq!(condition(&s.unwhitening), 50.0, max_relative = 1e-9);
}

#[test]
fn cuboid_surface_statistics_match_sampled_surfaces() {
    let mut rng = Rng::new(6);
    let boxes = map_common::true_boxes();
    let stats = cuboid_stats(&boxes, &WhiteningOptions::default()).unwrap();
    for (b, s) in boxes.iter().zip(&stats) {
        let pts = map_common::box_surface_points(&mut rng, b, 200_000);
        let sampled = stats_from_points(b.label, &pts, &WhiteningOptions::default()).unwrap();
        assert_relative_eq!(s.mean, b.centre, epsilon = 1e-9);
        // Same covariance W Wᵀ within sampling error.
        let a = s.unwhitening * s.unwhitening.transpose();
        let e = sampled.unwhitening * sampled.unwhitening.transpose();
        assert_relative_eq!(a, e, epsilon = 0.02 * a.amax());
    }
}

#[test]
fn bad_input_gives_typed_errors() {
    let labels = map_common::labels();
    let opts = WhiteningOptions::default();
    let mut cloud = map_common::city_cloud(7, 10);
    cloud.labels.pop();
    assert!(matches!(
        whiten_instances(&cloud, &labels, &opts),
        Err(MapError::MismatchedLengths { .. })
    ));
    let mut cloud = map_common::city_cloud(7, 10);
    cloud.positions[5].y = f32::NAN;
    assert!(matches!(
        whiten_instances(&cloud, &labels, &opts),
        Err(MapError::NonFinite { index: 5, .. })
    ));
    assert!(matches!(
        stats_from_points(3, &[], &opts),
        Err(MapError::NoPoints { label: 3 })
    ));
    for bad in [
        WhiteningOptions {
            min_std_m: 0.0,
            ..opts
        },
        WhiteningOptions {
            min_std_m: f64::NAN,
            ..opts
        },
        WhiteningOptions {
            max_condition: 0.5,
            ..opts
        },
    ] {
        let err = stats_from_points(3, &[Vector3::zeros()], &bad).unwrap_err();
        assert!(matches!(err, MapError::InvalidOption { .. }), "{err}");
    }
}
