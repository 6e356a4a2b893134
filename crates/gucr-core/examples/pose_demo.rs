//! The pose engine on generated problems with a known answer: full-sphere
//! (360° panorama) and pinhole correspondences, 0.05° bearing noise, 0 to 80%
//! outliers, at the paper's fixed 1000 iterations and in adaptive mode.
//! Prints the errors it reaches and the time it takes.
//!
//! `cargo run --release -p gucr-core --example pose_demo`

use std::time::Instant;

use gucr_core::camera::Camera;
use gucr_core::metrics::percentile;
use gucr_core::pose::problems::{Coverage, ProblemSpec, generate};
use gucr_core::pose::{AbsolutePoseOptions, RansacOptions, estimate_absolute_pose};

fn median(v: &[f64]) -> f64 {
    percentile(v, 50.0)
}

fn main() {
    let pinhole = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    println!(
        "gucr pose engine: P3P + RANSAC (0.22° threshold) + LM refinement, 0.05° bearing noise"
    );
    println!(
        "{:<9} {:>6} {:>9} {:>10} {:>9} {:>12} {:>11} {:>9}",
        "coverage", "n", "outliers", "mode", "ms", "rot err deg", "pos err mm", "iters"
    );
    for (name, coverage) in [
        ("sphere", Coverage::Sphere),
        ("pinhole", Coverage::Pinhole(pinhole)),
    ] {
        for (n, outliers) in [(2_000usize, 0.0), (2_000, 0.5), (2_000, 0.8), (20_000, 0.5)] {
            for (mode, ransac) in [
                // gucr's engine at the paper's fixed count (P3P, LO, LM).
                (
                    "fixed1000",
                    RansacOptions {
                        adaptive: false,
                        ..RansacOptions::default()
                    },
                ),
                ("adaptive", RansacOptions::default()),
            ] {
                let options = AbsolutePoseOptions {
                    ransac,
                    ..AbsolutePoseOptions::default()
                };
                let (mut ms, mut rot, mut pos, mut iters) = (vec![], vec![], vec![], vec![]);
                for seed in 0..5 {
                    let spec = ProblemSpec {
                        n,
                        outlier_ratio: outliers,
                        noise_deg: 0.05,
                        coverage,
                        ..ProblemSpec::default()
                    };
                    let problem = generate(&spec, seed);
                    let start = Instant::now();
                    match estimate_absolute_pose(&problem.bearings, &problem.points, &options) {
                        Ok(result) => {
                            ms.push(start.elapsed().as_secs_f64() * 1e3);
                            rot.push(result.pose.rotation_error_deg(&problem.pose));
                            pos.push(result.pose.position_error(&problem.pose) * 1e3);
                            iters.push(result.iterations as f64);
                        }
                        Err(err) => println!("  {name} n={n} seed={seed}: failed: {err}"),
                    }
                }
                if ms.is_empty() {
                    continue;
                }
                println!(
                    "{name:<9} {n:>6} {:>8.0}% {mode:>10} {:>9.2} {:>12.5} {:>11.3} {:>9.0}",
                    outliers * 100.0,
                    median(&ms),
                    median(&rot),
                    median(&pos),
                    median(&iters)
                );
            }
        }
    }
    println!("(medians over 5 problems; points 2-50 m from the camera)");
}
