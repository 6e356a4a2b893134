//! Property tests of the pose engine over random poses and points all around
//! the sphere (seeded, so failures reproduce): P3P, EPnP, RANSAC + refinement.

use gucr_core::Pose;
use gucr_core::camera::Camera;
use gucr_core::error::GeometryError;
use gucr_core::nalgebra::Vector3;
use gucr_core::pose::problems::{
    Coverage, Problem, ProblemSpec, generate, random_rotation, random_unit_vector,
};
use gucr_core::pose::{
    AbsolutePoseOptions, MinimalSolver, RansacOptions, RefineOptions, epnp, estimate_absolute_pose,
    p3p, refine_pose,
};
use gucr_core::rng::Rng;

fn best_error(solutions: &[Pose], truth: &Pose) -> (f64, f64) {
    solutions
        .iter()
        .map(|s| (s.rotation_error_deg(truth), s.position_error(truth)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((f64::INFINITY, f64::INFINITY))
}

#[test]
fn p3p_recovers_the_pose_exactly_anywhere_on_the_sphere() {
    let mut failures = 0;
    let trials = 2000;
    let mut behind = 0;
    for seed in 0..trials {
        let problem = generate(
            &ProblemSpec {
                n: 3,
                ..ProblemSpec::default()
            },
            seed,
        );
        behind += problem.bearings.iter().filter(|b| b.z < 0.0).count();
        let b = [
            problem.bearings[0],
            problem.bearings[1],
            problem.bearings[2],
        ];
        let x = [problem.points[0], problem.points[1], problem.points[2]];
        let mut out = Vec::new();
        let count = p3p(&b, &x, &mut out);
        assert_eq!(count, out.len());
        assert!(count <= 4);
        let (rot, pos) = best_error(&out, &problem.pose);
        if !(rot < 1e-6 && pos < 1e-6) {
            failures += 1;
        }
    }
    // Random triangles include a few near-degenerate ones (nearly collinear
    // points, a near double root): allow 0.25% of them to lose precision.
    assert!(
        failures * 400 <= trials,
        "{failures} of {trials} P3P problems not recovered"
    );
    assert!(
        behind > 2000,
        "the test must exercise points behind the camera"
    );
}

#[test]
fn p3p_handles_degenerate_triangles_without_panicking() {
    let b = [Vector3::x(), Vector3::y(), Vector3::z()];
    let collinear = [
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(0.0, 0.0, 2.0),
        Vector3::new(0.0, 0.0, 3.0),
    ];
    let mut out = Vec::new();
    assert_eq!(p3p(&b, &collinear, &mut out), 0);
    let coincident = [Vector3::new(1.0, 1.0, 1.0); 3];
    assert_eq!(p3p(&b, &coincident, &mut out), 0);
    let nan = [Vector3::new(f64::NAN, 0.0, 1.0), Vector3::y(), Vector3::z()];
    p3p(&b, &nan, &mut out);
    assert!(out.iter().all(Pose::is_finite));
}

#[test]
fn epnp_recovers_the_pose_exactly_for_4_to_many_points() {
    for n in [4usize, 5, 6, 10, 100, 1000] {
        let mut worst: f64 = 0.0;
        let trials = if n >= 100 { 20 } else { 200 };
        let mut failures = 0;
        for seed in 0..trials {
            let problem = generate(
                &ProblemSpec {
                    n,
                    ..ProblemSpec::default()
                },
                1000 + seed,
            );
            let pose = epnp(&problem.bearings, &problem.points).unwrap();
            let rot = pose.rotation_error_deg(&problem.pose);
            let pos = pose.position_error(&problem.pose);
            if rot < 1e-6 && pos < 1e-6 {
                worst = worst.max(rot);
            } else {
                failures += 1;
            }
        }
        // A very few random 4-point configurations are ill-conditioned.
        let allowed = if n == 4 { trials / 100 } else { 0 };
        assert!(
            failures <= allowed,
            "n={n}: {failures} of {trials} not recovered"
        );
        assert!(worst < 1e-6, "n={n}: worst rotation error {worst}");
    }
}

#[test]
fn epnp_errors_are_typed() {
    let problem = generate(
        &ProblemSpec {
            n: 3,
            ..ProblemSpec::default()
        },
        5,
    );
    assert_eq!(
        epnp(&problem.bearings, &problem.points),
        Err(GeometryError::InsufficientCorrespondences {
            required: 4,
            actual: 3
        })
    );
    let problem = generate(
        &ProblemSpec {
            n: 10,
            ..ProblemSpec::default()
        },
        5,
    );
    // Coplanar points are EPnP's planar case (tested below); only a line or
    // a point is degenerate.
    let collinear: Vec<_> = problem
        .points
        .iter()
        .map(|p| Vector3::new(p.x, 2.0 * p.x + 1.0, -p.x))
        .collect();
    assert!(matches!(
        epnp(&problem.bearings, &collinear),
        Err(GeometryError::Degenerate { reason }) if reason.contains("collinear")
    ));
    let coincident = vec![Vector3::new(1.0, 2.0, 3.0); 10];
    assert!(matches!(
        epnp(&problem.bearings, &coincident),
        Err(GeometryError::Degenerate { reason }) if reason.contains("coincide")
    ));
    assert!(matches!(
        epnp(&problem.bearings[..9], &problem.points),
        Err(GeometryError::MismatchedLengths { .. })
    ));
}

/// A scene on one plane: `normal` (camera frame) at distance `offset` from
/// the camera, points up to `extent` along the plane, seen on the whole
/// sphere or through a pinhole. `thickness` scatters points off the plane
/// (uniform in ±thickness). Outliers get a random bearing, so that the world
/// points stay on the plane. Deterministic for the seed.
struct PlaneScene {
    normal: Vector3<f64>,
    offset: f64,
    extent: f64,
    thickness: f64,
    pinhole: Option<Camera>,
    outlier_ratio: f64,
}

fn plane_problem(scene: &PlaneScene, n: usize, seed: u64) -> Problem {
    let mut rng = Rng::new(seed);
    let rotation = random_rotation(&mut rng);
    let truth = Pose::from_centre(rotation, random_unit_vector(&mut rng) * 10.0);
    let world_from_camera = truth.inverse();
    let normal = scene.normal.normalize();
    let a = normal.cross(&random_unit_vector(&mut rng)).normalize();
    let b = normal.cross(&a);
    let n_outliers = (n as f64 * scene.outlier_ratio).round() as usize;
    let (mut bearings, mut points, mut is_inlier) = (Vec::new(), Vec::new(), Vec::new());
    while points.len() < n {
        let off = scene.thickness * (2.0 * rng.unit_f64() - 1.0);
        let camera_point = match scene.pinhole {
            None => {
                let u = scene.extent * (2.0 * rng.unit_f64() - 1.0);
                let v = scene.extent * (2.0 * rng.unit_f64() - 1.0);
                normal * (scene.offset + off) + a * u + b * v
            }
            Some(camera) => {
                let pixel = nalgebra::Vector2::new(
                    rng.unit_f64() * f64::from(camera.width()),
                    rng.unit_f64() * f64::from(camera.height()),
                );
                let ray = camera.bearing_from_pixel(pixel);
                let cos = ray.dot(&normal);
                if cos < 0.05 {
                    continue; // The ray misses the plane.
                }
                ray * ((scene.offset + off) / cos)
            }
        };
        let outlier = points.len() < n_outliers;
        bearings.push(if outlier {
            random_unit_vector(&mut rng)
        } else {
            camera_point.normalize()
        });
        points.push(world_from_camera.transform_point(&camera_point));
        is_inlier.push(!outlier);
    }
    Problem {
        pose: truth,
        bearings,
        points,
        is_inlier,
    }
}

/// Plane orientations (camera frame): ahead, the ground below, a wall at the
/// camera's side (half its points behind the camera), and oblique.
fn plane_normals() -> [Vector3<f64>; 4] {
    [
        Vector3::z(),
        Vector3::y(),
        Vector3::x(),
        Vector3::new(0.3, -0.5, 0.8),
    ]
}

#[test]
fn epnp_recovers_planar_scenes_exactly() {
    let pinhole = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    let mut behind = 0;
    for (k, normal) in plane_normals().into_iter().enumerate() {
        for camera in [None, Some(pinhole)] {
            if camera.is_some() && normal.z < 0.5 {
                continue; // The pinhole does not see that plane.
            }
            for n in [4usize, 5, 6, 10, 100, 1000] {
                let trials = if n >= 100 { 5 } else { 40 };
                let mut failures = 0;
                for seed in 0..trials {
                    let scene = PlaneScene {
                        normal,
                        offset: 4.0,
                        extent: 20.0,
                        thickness: 0.0,
                        pinhole: camera,
                        outlier_ratio: 0.0,
                    };
                    let problem = plane_problem(&scene, n, 5000 + 100 * k as u64 + seed);
                    behind += problem.bearings.iter().filter(|b| b.z < 0.0).count();
                    let pose = epnp(&problem.bearings, &problem.points).unwrap();
                    let rot = pose.rotation_error_deg(&problem.pose);
                    let pos = pose.position_error(&problem.pose);
                    if !(rot < 1e-6 && pos < 1e-6) {
                        failures += 1;
                    }
                }
                // As in the general case, a few random 4-point configurations are ill-conditioned.
                let allowed = if n == 4 { trials / 20 } else { 0 };
                assert!(
                    failures <= allowed,
                    "normal {normal:?} pinhole={} n={n}: {failures} of {trials} not recovered",
                    camera.is_some()
                );
            }
        }
    }
    assert!(
        behind > 1000,
        "the side wall must put points behind the camera"
    );
}

#[test]
fn epnp_is_accurate_on_thin_nearly_planar_scenes() {
    // Thickness against a 20 m extent: from clearly 3D (general case only)
    // through thin (both cases, the better kept) to 1e-6 m, where only the
    // planar case runs and projects the points onto their plane.
    for (thickness, bound_deg) in [
        (1.0, 1e-6),
        (1e-2, 1e-6),
        (1e-3, 1e-6),
        (1e-4, 1e-6),
        (1e-5, 1e-6),
        (1e-6, 1e-6),
    ] {
        for (k, normal) in plane_normals().into_iter().enumerate() {
            for seed in 0..5u64 {
                let scene = PlaneScene {
                    normal,
                    offset: 4.0,
                    extent: 20.0,
                    thickness,
                    pinhole: None,
                    outlier_ratio: 0.0,
                };
                let problem = plane_problem(&scene, 200, 6000 + 10 * k as u64 + seed);
                let pose = epnp(&problem.bearings, &problem.points).unwrap();
                let rot = pose.rotation_error_deg(&problem.pose);
                let pos = pose.position_error(&problem.pose);
                assert!(
                    rot < bound_deg && pos < bound_deg,
                    "thickness {thickness} normal {normal:?}: rot {rot}° pos {pos}"
                );
            }
        }
    }
}

#[test]
fn ransac_with_epnp_samples_solves_a_planar_scene_with_outliers() {
    for sample_size in 4..=6 {
        for (k, normal) in plane_normals().into_iter().enumerate() {
            let scene = PlaneScene {
                normal,
                offset: 3.0,
                extent: 15.0,
                thickness: 0.0,
                pinhole: None,
                outlier_ratio: 0.4,
            };
            let problem = plane_problem(&scene, 400, 6500 + 10 * k as u64 + sample_size as u64);
            let result = estimate_absolute_pose(
                &problem.bearings,
                &problem.points,
                &options(MinimalSolver::Epnp { sample_size }, 5000),
            )
            .unwrap();
            let rot = result.pose.rotation_error_deg(&problem.pose);
            let pos = result.pose.position_error(&problem.pose);
            assert!(
                rot < 1e-6 && pos < 1e-6,
                "EPnP({sample_size}) normal {normal:?}: rot {rot} pos {pos}"
            );
            for (found, truth) in result.inliers.iter().zip(&problem.is_inlier) {
                assert!(!truth || *found, "a true inlier was rejected");
            }
        }
    }
}

fn options(solver: MinimalSolver, max_iterations: usize) -> AbsolutePoseOptions {
    AbsolutePoseOptions {
        ransac: RansacOptions {
            solver,
            max_iterations,
            ..RansacOptions::default()
        },
        ..AbsolutePoseOptions::default()
    }
}

#[test]
fn ransac_is_exact_without_noise_for_0_to_90_percent_outliers() {
    for solver in [MinimalSolver::P3p, MinimalSolver::Epnp { sample_size: 5 }] {
        for (k, outliers) in [0.0, 0.3, 0.5, 0.7, 0.9].into_iter().enumerate() {
            // 90% outliers need ~10^4 samples for 99.99% confidence with P3P.
            let max_iterations = if outliers > 0.8 { 200_000 } else { 20_000 };
            if matches!(solver, MinimalSolver::Epnp { .. }) && outliers > 0.8 {
                continue; // 0.1^5: 10^5 samples per problem, too slow for a unit test.
            }
            for seed in 0..3u64 {
                let spec = ProblemSpec {
                    n: 1000,
                    outlier_ratio: outliers,
                    ..ProblemSpec::default()
                };
                let problem = generate(&spec, 100 * k as u64 + seed);
                let result = estimate_absolute_pose(
                    &problem.bearings,
                    &problem.points,
                    &options(solver, max_iterations),
                )
                .unwrap();
                let rot = result.pose.rotation_error_deg(&problem.pose);
                let pos = result.pose.position_error(&problem.pose);
                assert!(
                    rot < 1e-6 && pos < 1e-6,
                    "{solver:?} {outliers}: rot {rot} pos {pos}"
                );
                let truth_inliers = problem.is_inlier.iter().filter(|&&b| b).count();
                // Outliers can fall inside the threshold by chance, never fewer inliers.
                assert!(
                    result.num_inliers >= truth_inliers,
                    "{} < {truth_inliers}",
                    result.num_inliers
                );
                for (found, truth) in result.inliers.iter().zip(&problem.is_inlier) {
                    assert!(!truth || *found, "a true inlier was rejected");
                }
            }
        }
    }
}

#[test]
fn ransac_error_is_bounded_with_noise_and_outliers() {
    for (k, coverage) in [
        Coverage::Sphere,
        Coverage::Pinhole(Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)),
    ]
    .into_iter()
    .enumerate()
    {
        for seed in 0..5u64 {
            let spec = ProblemSpec {
                n: 2000,
                outlier_ratio: 0.5,
                noise_deg: 0.05,
                coverage,
                ..ProblemSpec::default()
            };
            let problem = generate(&spec, 7000 + 10 * k as u64 + seed);
            for paper in [false, true] {
                let opts = AbsolutePoseOptions {
                    ransac: if paper {
                        RansacOptions::paper()
                    } else {
                        RansacOptions::default()
                    },
                    ..AbsolutePoseOptions::default()
                };
                let result =
                    estimate_absolute_pose(&problem.bearings, &problem.points, &opts).unwrap();
                let rot = result.pose.rotation_error_deg(&problem.pose);
                let pos = result.pose.position_error(&problem.pose);
                // 1000 inliers with 0.05° noise at 2-50 m: the pose is known to
                // a few thousandths of a degree and millimetres; bound it loosely.
                assert!(
                    rot < 0.02,
                    "{coverage:?} paper={paper}: rotation error {rot}°"
                );
                assert!(
                    pos < 0.02,
                    "{coverage:?} paper={paper}: position error {pos}"
                );
                assert!(result.quality.inlier_ratio > 0.45 && result.quality.inlier_ratio < 0.56);
                assert!(result.quality.mean_inlier_error_deg < 0.1);
                assert!(
                    result.quality.position_sigma_m < 0.05,
                    "{:?}",
                    result.quality
                );
                assert!(
                    result.quality.rotation_sigma_deg < 0.05,
                    "{:?}",
                    result.quality
                );
                if paper {
                    assert_eq!(result.iterations, 1000);
                } else {
                    assert!(result.iterations < 1000);
                }
            }
        }
    }
}

#[test]
fn paper_options_are_the_papers_ransac() {
    let ransac = RansacOptions::paper();
    assert_eq!(ransac.solver, MinimalSolver::Epnp { sample_size: 6 });
    assert_eq!(ransac.max_iterations, 1000);
    assert!((ransac.threshold_deg - 0.22).abs() < 1e-15);
    assert!(!ransac.adaptive);
    assert!(!ransac.local_optimisation);
    assert!(ransac.validate().is_ok());
    let whole = AbsolutePoseOptions::paper();
    assert_eq!(whole.ransac, ransac);
    assert!(!whole.refine.enabled, "the paper has no LM refinement");
}

#[test]
fn paper_mode_recovers_the_pose_with_an_epnp_refit_on_all_inliers() {
    for (k, coverage) in [
        Coverage::Sphere,
        Coverage::Pinhole(Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)),
    ]
    .into_iter()
    .enumerate()
    {
        let spec = ProblemSpec {
            n: 1000,
            outlier_ratio: 0.3,
            noise_deg: 0.05,
            coverage,
            ..ProblemSpec::default()
        };
        let problem = generate(&spec, 8100 + k as u64);
        let result = estimate_absolute_pose(
            &problem.bearings,
            &problem.points,
            &AbsolutePoseOptions::paper(),
        )
        .unwrap();
        assert_eq!(result.iterations, 1000);
        assert_eq!(result.refine_iterations, 0);
        let rot = result.pose.rotation_error_deg(&problem.pose);
        let pos = result.pose.position_error(&problem.pose);
        assert!(
            rot < 0.02 && pos < 0.02,
            "{coverage:?}: rot {rot} pos {pos}"
        );
        // The final pose is EPnP on all inliers of the best model: refitting
        // on the reported inliers (the refit's own, a few borderline ones
        // apart) gives it back, far closer than the 6-point models differ.
        let (b, x): (Vec<_>, Vec<_>) = result
            .inliers
            .iter()
            .zip(problem.bearings.iter().zip(&problem.points))
            .filter(|(inlier, _)| **inlier)
            .map(|(_, (b, x))| (*b, *x))
            .unzip();
        let refit = epnp(&b, &x).unwrap();
        let (d_rot, d_pos) = (
            refit.rotation_error_deg(&result.pose),
            refit.position_error(&result.pose),
        );
        assert!(
            d_rot < 1e-4 && d_pos < 1e-3,
            "{coverage:?}: not the EPnP refit on its inliers: {d_rot}° {d_pos}"
        );
    }
}

#[test]
fn results_are_deterministic_for_a_seed() {
    // 20,000 data take the blocked passes (full scores, inlier scans) that
    // run on rayon between the waves; at a fixed count local optimisation
    // runs beside the next wave.
    for (n, adaptive) in [(500, true), (20_000, true), (20_000, false)] {
        let spec = ProblemSpec {
            n,
            outlier_ratio: 0.6,
            noise_deg: 0.05,
            ..ProblemSpec::default()
        };
        let problem = generate(&spec, 42);
        let run = |parallel| {
            let opts = AbsolutePoseOptions {
                ransac: RansacOptions {
                    seed: 9,
                    parallel,
                    adaptive,
                    ..RansacOptions::default()
                },
                ..AbsolutePoseOptions::default()
            };
            estimate_absolute_pose(&problem.bearings, &problem.points, &opts).unwrap()
        };
        let a = run(true);
        let b = run(true);
        let c = run(false);
        let case = format!("n = {n}, adaptive {adaptive}");
        assert_eq!(a, b, "{case}");
        assert_eq!(a, c, "{case}: the thread count must not change the result");
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            assert_eq!(a, pool.install(|| run(true)), "{case}, {threads} threads");
        }
    }
}

#[test]
fn bad_input_gives_typed_errors() {
    let problem = generate(
        &ProblemSpec {
            n: 50,
            ..ProblemSpec::default()
        },
        3,
    );
    let opts = AbsolutePoseOptions::default();
    let (b, x) = (&problem.bearings, &problem.points);

    assert!(matches!(
        estimate_absolute_pose(&b[..49], x, &opts),
        Err(GeometryError::MismatchedLengths {
            len_a: 49,
            len_b: 50,
            ..
        })
    ));
    assert!(matches!(
        estimate_absolute_pose(&b[..4], &x[..4], &opts),
        Err(GeometryError::InsufficientCorrespondences { actual: 4, .. })
    ));
    let mut nan = x.clone();
    nan[7].y = f64::NAN;
    assert_eq!(
        estimate_absolute_pose(b, &nan, &opts),
        Err(GeometryError::NonFinite {
            what: "points",
            index: 7
        })
    );
    let mut zero = b.clone();
    zero[3] = Vector3::zeros();
    assert_eq!(
        estimate_absolute_pose(&zero, x, &opts),
        Err(GeometryError::NonFinite {
            what: "bearings",
            index: 3
        })
    );
    let coincident = vec![Vector3::new(5.0, 5.0, 5.0); 50];
    assert!(matches!(
        estimate_absolute_pose(b, &coincident, &opts),
        Err(GeometryError::Degenerate { .. })
    ));
    let collinear: Vec<_> = (0..50)
        .map(|i| Vector3::new(f64::from(i), 2.0 * f64::from(i), 1.0))
        .collect();
    assert!(matches!(
        estimate_absolute_pose(b, &collinear, &opts),
        Err(GeometryError::Degenerate { .. })
    ));
    // Every bearing the same (or within the threshold of one direction):
    // any pose that puts the points along it fits, so none is returned.
    let same = vec![Vector3::new(0.0, 0.0, 1.0); x.len()];
    assert!(matches!(
        estimate_absolute_pose(&same, x, &opts),
        Err(GeometryError::Degenerate { reason }) if reason.contains("one direction")
    ));
    // Pure noise: no model reaches the minimum support.
    let spec = ProblemSpec {
        n: 200,
        outlier_ratio: 1.0,
        ..ProblemSpec::default()
    };
    let garbage = generate(&spec, 8);
    let strict = AbsolutePoseOptions {
        ransac: RansacOptions {
            min_inliers: 20,
            ..RansacOptions::default()
        },
        ..AbsolutePoseOptions::default()
    };
    assert!(matches!(
        estimate_absolute_pose(&garbage.bearings, &garbage.points, &strict),
        Err(GeometryError::NoConsensus { .. })
    ));
    let invalid = AbsolutePoseOptions {
        ransac: RansacOptions {
            threshold_deg: -1.0,
            ..RansacOptions::default()
        },
        ..AbsolutePoseOptions::default()
    };
    assert!(matches!(
        estimate_absolute_pose(b, x, &invalid),
        Err(GeometryError::InvalidOption {
            name: "threshold_deg",
            ..
        })
    ));
    // min_iterations above max_iterations once panicked in the adaptive clamp.
    let invalid = AbsolutePoseOptions {
        ransac: RansacOptions {
            max_iterations: 10,
            min_iterations: 100,
            ..RansacOptions::default()
        },
        ..AbsolutePoseOptions::default()
    };
    assert!(matches!(
        estimate_absolute_pose(b, x, &invalid),
        Err(GeometryError::InvalidOption {
            name: "min_iterations",
            reason,
        }) if reason.contains("100") && reason.contains("10")
    ));
}

#[test]
fn far_from_origin_coordinates_keep_precision() {
    // SfM maps in UTM-like coordinates: a million metres from the origin.
    let problem = generate(
        &ProblemSpec {
            n: 300,
            outlier_ratio: 0.3,
            ..ProblemSpec::default()
        },
        12,
    );
    let offset = Vector3::new(6.0e5, 5.2e6, 30.0);
    let points: Vec<_> = problem.points.iter().map(|p| p + offset).collect();
    let truth = Pose::new(
        problem.pose.rotation,
        problem.pose.translation - problem.pose.rotation * offset,
    );
    let result =
        estimate_absolute_pose(&problem.bearings, &points, &AbsolutePoseOptions::default())
            .unwrap();
    assert!(result.pose.rotation_error_deg(&truth) < 1e-6);
    assert!(result.pose.position_error(&truth) < 1e-5);
}

/// Pixel noise on a wide-angle pinhole camera: refining on the pixel
/// reprojection error (the maximum-likelihood cost for this noise) beats
/// refining on the angle, which under-weights off-axis pixels by `cos² α`.
#[test]
fn pixel_residual_is_more_accurate_for_pixel_noise_on_a_pinhole() {
    use gucr_core::nalgebra::Vector2;
    use gucr_core::pose::problems::gaussian;
    use gucr_core::pose::{RefineOptions, Residual};
    use gucr_core::rng::Rng;
    // 640x480 at f = 250: corners 58° off axis, where cos² α = 0.28.
    let camera = Camera::pinhole(640, 480, 250.0, 250.0, 320.0, 240.0);
    let (mut err_angular, mut err_pixel) = ([0.0; 2], [0.0; 2]);
    let mut rng = Rng::new(4242);
    let problems = 30;
    for seed in 0..problems {
        let spec = ProblemSpec {
            n: 400,
            outlier_ratio: 0.3,
            coverage: Coverage::Pinhole(camera),
            ..ProblemSpec::default()
        };
        let problem = generate(&spec, 9100 + seed);
        // Replace the exact bearings of the inliers by noisy pixels (1 px).
        let bearings: Vec<Vector3<f64>> = problem
            .bearings
            .iter()
            .zip(&problem.is_inlier)
            .map(|(b, &inlier)| {
                if !inlier {
                    return *b;
                }
                let px = camera.pixel_from_bearing(*b).unwrap()
                    + Vector2::new(gaussian(&mut rng), gaussian(&mut rng));
                camera.bearing_from_pixel(px)
            })
            .collect();
        for (residual, acc) in [
            (Residual::Angular, &mut err_angular),
            (Residual::for_pixels_of(&camera), &mut err_pixel),
        ] {
            let options = AbsolutePoseOptions {
                ransac: RansacOptions {
                    threshold_deg: 1.5,
                    seed,
                    ..RansacOptions::default()
                },
                refine: RefineOptions {
                    residual,
                    loss_scale_deg: 1.5,
                    ..RefineOptions::default()
                },
            };
            let r = estimate_absolute_pose(&bearings, &problem.points, &options).unwrap();
            acc[0] += r.pose.rotation_error_deg(&problem.pose) / problems as f64;
            acc[1] += r.pose.position_error(&problem.pose) / problems as f64;
        }
    }
    eprintln!("mean rotation / position error: angular {err_angular:?}, pixel {err_pixel:?}");
    assert!(
        err_pixel[0] < err_angular[0] && err_pixel[1] < err_angular[1],
        "angular {err_angular:?}, pixel {err_pixel:?}"
    );
}

#[test]
fn ransac_error_is_bounded_with_noise_for_every_solver_and_0_to_90_percent_outliers() {
    let solvers = [
        MinimalSolver::P3p,
        MinimalSolver::Epnp { sample_size: 4 },
        MinimalSolver::Epnp { sample_size: 5 },
        MinimalSolver::Epnp { sample_size: 6 },
    ];
    for (s, solver) in solvers.into_iter().enumerate() {
        for (k, outliers) in [0.0, 0.3, 0.5, 0.7, 0.9].into_iter().enumerate() {
            // At 90% outliers an all-inlier sample of s points has probability
            // 0.1^s: 10^5 samples for 99.99% confidence with EPnP(5), 10^6-10^7
            // with EPnP(6), too slow for a unit test; EPnP(4) (10^4.96) and P3P
            // run it with adaptive stopping under a large cap.
            if outliers > 0.8
                && matches!(solver, MinimalSolver::Epnp { sample_size } if sample_size > 4)
            {
                continue;
            }
            let n = if outliers > 0.8 { 1000 } else { 400 };
            let spec = ProblemSpec {
                n,
                outlier_ratio: outliers,
                noise_deg: 0.05,
                ..ProblemSpec::default()
            };
            let problem = generate(&spec, 9000 + 10 * s as u64 + k as u64);
            let result = estimate_absolute_pose(
                &problem.bearings,
                &problem.points,
                &options(solver, 300_000),
            )
            .unwrap();
            let rot = result.pose.rotation_error_deg(&problem.pose);
            let pos = result.pose.position_error(&problem.pose);
            // 100-400 inliers with 0.05° noise at 2-50 m: hundredths of a
            // degree and centimetres at worst.
            assert!(
                rot < 0.03 && pos < 0.03,
                "{solver:?} {outliers}: rot {rot}° pos {pos}"
            );
            let truth = problem.is_inlier.iter().filter(|&&b| b).count();
            assert!(
                result.num_inliers >= truth * 97 / 100,
                "{solver:?} {outliers}: {} inliers of {truth}",
                result.num_inliers
            );
        }
    }
}

#[test]
fn ransac_with_epnp4_is_exact_at_90_percent_outliers() {
    // One problem: ~10^5 EPnP samples take seconds.
    let spec = ProblemSpec {
        n: 1000,
        outlier_ratio: 0.9,
        ..ProblemSpec::default()
    };
    let problem = generate(&spec, 9500);
    // 0.1^4: ~10^5 samples for 99.99% confidence; adaptive stopping ends it.
    let result = estimate_absolute_pose(
        &problem.bearings,
        &problem.points,
        &options(MinimalSolver::Epnp { sample_size: 4 }, 300_000),
    )
    .unwrap();
    let rot = result.pose.rotation_error_deg(&problem.pose);
    let pos = result.pose.position_error(&problem.pose);
    assert!(rot < 1e-6 && pos < 1e-6, "rot {rot} pos {pos}");
    assert!(result.iterations < 300_000, "adaptive stopping must end it");
    for (found, truth) in result.inliers.iter().zip(&problem.is_inlier) {
        assert!(!truth || *found, "a true inlier was rejected");
    }
}

/// Every solution of Grunert's distance equations for a P3P problem, found
/// independently of Lambda Twist: `|d_i y_i - d_j y_j|² = |X_i - X_j|²`.
/// `d2` and `d3` follow from `d1` through the (1,2) and (1,3) equations (two
/// branches each); a dense scan of `d1` over each of the four branch pairs
/// finds the sign changes of the (2,3) equation, refined by bisection.
/// `None` when a root is too close to another or to a branch end (or a near
/// double root) for the scan to count it with certainty.
fn grunert_depths(y: &[Vector3<f64>; 3], x: &[Vector3<f64>; 3]) -> Option<Vec<[f64; 3]>> {
    let (c12, c13) = (y[0].dot(&y[1]), y[0].dot(&y[2]));
    let (d12, d13, d23) = (
        (x[0] - x[1]).norm_squared(),
        (x[0] - x[2]).norm_squared(),
        (x[1] - x[2]).norm_squared(),
    );
    // Real d2 needs d1² (1 - c12²) <= d12, likewise for d3.
    let d1_max = (d12 / (1.0 - c12 * c12))
        .min(d13 / (1.0 - c13 * c13))
        .sqrt();
    let depths = |d1: f64, s2: f64, s3: f64| -> [f64; 3] {
        let r2 = (d12 - d1 * d1 * (1.0 - c12 * c12)).max(0.0).sqrt();
        let r3 = (d13 - d1 * d1 * (1.0 - c13 * c13)).max(0.0).sqrt();
        [d1, d1 * c12 + s2 * r2, d1 * c13 + s3 * r3]
    };
    let f = |d: [f64; 3]| (y[1] * d[1] - y[2] * d[2]).norm_squared() - d23;
    let steps = 20_000;
    let mut roots = Vec::new();
    for s2 in [1.0, -1.0] {
        for s3 in [1.0, -1.0] {
            let at = |i: usize| d1_max * i as f64 / steps as f64;
            let mut prev = f(depths(at(0), s2, s3));
            for i in 1..=steps {
                let value = f(depths(at(i), s2, s3));
                if prev.signum() != value.signum() {
                    let (mut lo, mut hi) = (at(i - 1), at(i));
                    for _ in 0..200 {
                        let mid = 0.5 * (lo + hi);
                        if f(depths(mid, s2, s3)).signum() == prev.signum() {
                            lo = mid;
                        } else {
                            hi = mid;
                        }
                    }
                    let d = depths(0.5 * (lo + hi), s2, s3);
                    if i <= 2 || i + 2 >= steps {
                        return None; // At a branch end: ambiguous.
                    }
                    if d.iter().all(|&v| v > 1e-9) {
                        roots.push(d);
                    }
                } else if i >= 2 {
                    // A near-tangency the scan could miss: refuse the configuration.
                    let scale = d23.max(1e-12);
                    if value.abs() < 1e-6 * scale && prev.abs() < 1e-6 * scale {
                        return None;
                    }
                }
                prev = value;
            }
        }
    }
    Some(roots)
}

#[test]
fn p3p_returns_every_real_solution() {
    let mut counts = [0usize; 5];
    let mut checked = 0;
    for seed in 0..600u64 {
        let mut rng = Rng::new(20_000 + seed);
        // A narrow cone of three points (where P3P has several solutions
        // most often), or the whole sphere, at random depths.
        let narrow = seed % 2 == 0;
        let axis = random_unit_vector(&mut rng);
        let y: [Vector3<f64>; 3] = std::array::from_fn(|_| {
            if narrow {
                (axis + random_unit_vector(&mut rng) * 0.3).normalize()
            } else {
                random_unit_vector(&mut rng)
            }
        });
        let truth = Pose::from_centre(
            random_rotation(&mut rng),
            random_unit_vector(&mut rng) * 5.0,
        );
        let world_from_camera = truth.inverse();
        let x: [Vector3<f64>; 3] = std::array::from_fn(|i| {
            world_from_camera.transform_point(&(y[i] * (2.0 + 20.0 * rng.unit_f64())))
        });
        let Some(expected) = grunert_depths(&y, &x) else {
            continue;
        };
        let mut solutions = Vec::new();
        p3p(&y, &x, &mut solutions);
        // Every returned solution maps all three points onto their bearings.
        for pose in &solutions {
            for i in 0..3 {
                let q = pose.transform_point(&x[i]);
                let angle = y[i].cross(&q).norm().atan2(y[i].dot(&q));
                assert!(angle < 1e-9, "seed {seed}: residual {angle} rad");
            }
        }
        // And every solution of the distance equations is among them.
        assert_eq!(
            solutions.len(),
            expected.len(),
            "seed {seed}: P3P returned {} solutions, Grunert's equations have {}",
            solutions.len(),
            expected.len()
        );
        for d in &expected {
            assert!(
                solutions.iter().any(|pose| (0..3).all(|i| {
                    (pose.transform_point(&x[i]).norm() - d[i]).abs() < 1e-6 * d[i].max(1.0)
                })),
                "seed {seed}: the solution with depths {d:?} is missing"
            );
        }
        counts[expected.len()] += 1;
        checked += 1;
    }
    assert!(
        checked >= 500,
        "only {checked} configurations were unambiguous"
    );
    assert!(
        // (578 unambiguous here: 280 with one solution, 288 two, 5 three, 5 four.)
        counts[3] + counts[4] >= 6 && counts[4] >= 2,
        "too few configurations with 3 or 4 solutions: {counts:?}"
    );
}

#[test]
fn refinement_with_gross_outliers_in_its_input_stays_accurate() {
    let spec = ProblemSpec {
        n: 300,
        noise_deg: 0.05,
        ..ProblemSpec::default()
    };
    let problem = generate(&spec, 31);
    let mut rng = Rng::new(32);
    let mut bearings = problem.bearings.clone();
    // 20 of the 300 "inliers" are gross outliers: random bearings.
    for b in bearings.iter_mut().take(20) {
        *b = random_unit_vector(&mut rng);
    }
    // Start 0.5° and 20 cm away from the truth.
    let start = Pose::new(
        nalgebra::Rotation3::from_scaled_axis(
            Vector3::new(0.3, -0.2, 0.4).normalize() * 0.5f64.to_radians(),
        ) * problem.pose.rotation,
        problem.pose.translation + Vector3::new(0.1, -0.15, 0.07),
    );
    let cauchy = refine_pose(
        &start,
        &bearings,
        &problem.points,
        &RefineOptions::default(),
    );
    let rot = cauchy.pose.rotation_error_deg(&problem.pose);
    let pos = cauchy.pose.position_error(&problem.pose);
    assert!(
        rot < 0.01 && pos < 0.01,
        "Cauchy loss: rot {rot}° pos {pos}"
    );
    // The same with a loss so wide it is quadratic: the outliers pull it off,
    // which is what the robust loss prevents.
    let quadratic = refine_pose(
        &start,
        &bearings,
        &problem.points,
        &RefineOptions {
            loss_scale_deg: 1e4,
            ..RefineOptions::default()
        },
    );
    let rot_q = quadratic.pose.rotation_error_deg(&problem.pose);
    assert!(
        rot_q > 5.0 * rot.max(1e-3),
        "quadratic loss: rot {rot_q}° vs Cauchy {rot}°"
    );
}

/// Overflowing or non-finite inputs end in a result, never in a loop:
/// nalgebra's decompositions iterate until they converge, and on such
/// entries they never did (a property-test input hung EPnP's SVD).
#[test]
fn extreme_inputs_end_in_a_result() {
    const VALUES: [f64; 9] = [
        0.0,
        1.0,
        -3.5,
        1e300,
        -1e300,
        1e-300,
        1e154,
        f64::NAN,
        f64::INFINITY,
    ];
    let mut rng = Rng::new(11);
    let draw = |rng: &mut Rng| {
        if rng.below(2) == 0 {
            VALUES[rng.below(VALUES.len())]
        } else {
            100.0 * rng.unit_f64() - 50.0
        }
    };
    for case in 0..3000 {
        let n = 4 + rng.below(6);
        let mut v = || Vector3::new(draw(&mut rng), draw(&mut rng), draw(&mut rng));
        let bearings: Vec<_> = (0..n).map(|_| v()).collect();
        let points: Vec<_> = (0..n).map(|_| v()).collect();
        if let Ok(pose) = epnp(&bearings, &points) {
            assert!(pose.is_finite(), "case {case}");
        }
        let options = AbsolutePoseOptions {
            ransac: RansacOptions {
                max_iterations: 20,
                solver: if case % 2 == 0 {
                    MinimalSolver::P3p
                } else {
                    MinimalSolver::Epnp { sample_size: 4 }
                },
                ..RansacOptions::default()
            },
            ..AbsolutePoseOptions::default()
        };
        if let Ok(result) = estimate_absolute_pose(&bearings, &points, &options) {
            assert!(result.pose.is_finite(), "case {case}");
        }
    }
}
