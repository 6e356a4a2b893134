//! Pose-engine benchmarks: P3P, EPnP on 6 / 100 / 10,000 points, and RANSAC on
//! 2,000 and 20,000 correspondences with 50% outliers (full sphere and
//! pinhole), at the paper's fixed 1000 iterations and adaptive.
//!
//! Run: `cargo bench -p gucr-core --bench pose` (or `make bench`). Problems
//! have a known pose; each RANSAC bench prints the errors it reaches so that
//! speed is never reported without accuracy.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use gucr_core::camera::Camera;
use gucr_core::pose::problems::{Coverage, ProblemSpec, generate};
use gucr_core::pose::{AbsolutePoseOptions, RansacOptions, epnp, estimate_absolute_pose, p3p};
use std::hint::black_box;

fn bench_p3p(c: &mut Criterion) {
    let problems: Vec<_> = (0..256)
        .map(|s| {
            generate(
                &ProblemSpec {
                    n: 3,
                    ..ProblemSpec::default()
                },
                s,
            )
        })
        .collect();
    let mut out = Vec::with_capacity(4);
    let mut k = 0usize;
    c.bench_function("p3p/lambda_twist", |b| {
        b.iter(|| {
            let p = &problems[k % problems.len()];
            k += 1;
            out.clear();
            black_box(p3p(
                &[p.bearings[0], p.bearings[1], p.bearings[2]],
                &[p.points[0], p.points[1], p.points[2]],
                &mut out,
            ))
        });
    });
}

fn bench_epnp(c: &mut Criterion) {
    let mut group = c.benchmark_group("epnp");
    for n in [6usize, 100, 10_000] {
        let problem = generate(
            &ProblemSpec {
                n,
                noise_deg: 0.05,
                ..ProblemSpec::default()
            },
            3,
        );
        group.bench_with_input(BenchmarkId::from_parameter(n), &problem, |b, p| {
            b.iter(|| black_box(epnp(&p.bearings, &p.points)));
        });
    }
    group.finish();
}

fn bench_ransac(c: &mut Criterion) {
    let mut group = c.benchmark_group("ransac_50pct_outliers");
    group.sample_size(20);
    let pinhole = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    for (name, coverage) in [
        ("sphere", Coverage::Sphere),
        ("pinhole", Coverage::Pinhole(pinhole)),
    ] {
        for n in [2_000usize, 20_000] {
            let spec = ProblemSpec {
                n,
                outlier_ratio: 0.5,
                noise_deg: 0.05,
                coverage,
                ..ProblemSpec::default()
            };
            let problem = generate(&spec, 17);
            let engine = |ransac| AbsolutePoseOptions {
                ransac,
                ..AbsolutePoseOptions::default()
            };
            for (mode, options) in [
                // gucr's engine at the paper's fixed count (P3P, LO, LM).
                (
                    "fixed1000",
                    engine(RansacOptions {
                        adaptive: false,
                        ..RansacOptions::default()
                    }),
                ),
                ("adaptive", engine(RansacOptions::default())),
                // What the paper describes: EPnP(6), 1000 iterations, no LO, no LM.
                ("paper", AbsolutePoseOptions::paper()),
            ] {
                let result = estimate_absolute_pose(&problem.bearings, &problem.points, &options)
                    .expect("benchmark problem must solve");
                eprintln!(
                    "ransac {name} n={n} {mode}: rotation error {:.5} deg, position error {:.3} mm, {} iterations, {} inliers",
                    result.pose.rotation_error_deg(&problem.pose),
                    1e3 * result.pose.position_error(&problem.pose),
                    result.iterations,
                    result.num_inliers
                );
                group.bench_function(format!("{name}/{n}/{mode}"), |b| {
                    b.iter(|| {
                        black_box(estimate_absolute_pose(
                            &problem.bearings,
                            &problem.points,
                            &options,
                        ))
                    });
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench_p3p, bench_epnp, bench_ransac);
criterion_main!(benches);
