//! Thread scaling of RANSAC on 20,000 correspondences, against the machine's
//! own ceiling, in one process.
//!
//! A one-thread time and an N-thread time measured minutes apart do not make
//! a ratio on a shared machine, whose speed moves by tens of percent between
//! runs (criterion's `pose` bench, run once per thread count). Here the
//! modes take turns in short batches (~`BATCH_MS` each, a pause between them
//! so that the threads of the pool just used fall asleep), round after round,
//! so every mode sees the same machine:
//!
//! * **1 thread**: estimates in a one-thread pool;
//! * **N threads**: estimates in an N-thread pool;
//! * **ceiling**: N OS threads, each running its own estimates in its own
//!   one-thread pool at once: work that shares nothing. Their summed
//!   throughput over the one-thread mode's is the most N threads can give on
//!   this machine, whatever its virtual CPUs are on the host.
//!
//! Printed per problem: the median time per estimate of each mode over
//! batches, the speed-up (median over rounds of the round's 1-thread time
//! over its N-thread time, with the range of rounds' middle half) and the
//! ceiling the same way. The problems and options are `pose`'s (seed 17);
//! the poses printed before timing are the same in every mode (the engine is
//! deterministic on any number of threads), which the bench checks.
//!
//! Run: `cargo bench -p gucr-core --bench threads` (or `make bench-threads`);
//! `-- --rounds R --threads N --batch-ms MS` change the defaults (31 rounds,
//! 2 threads, 120 ms), and `-- --filter NAME` runs only the problems whose
//! name (`sphere/20000/adaptive`, ...) contains `NAME`.

use gucr_core::camera::Camera;
use gucr_core::pose::problems::{Coverage, Problem, ProblemSpec, generate};
use gucr_core::pose::{AbsolutePoseOptions, RansacOptions, estimate_absolute_pose};
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::hint::black_box;
use std::process::ExitCode;
use std::time::{Duration, Instant};

const BATCH_MS: u64 = 120;
/// Between two batches: rayon's idle threads and the engine's helpers
/// (1 ms) are asleep by then, so a pool never competes with the next mode.
const PAUSE: Duration = Duration::from_millis(15);

struct Args {
    rounds: usize,
    /// Only the problems whose name contains this.
    filter: Option<String>,
    threads: usize,
    batch: Duration,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        rounds: 31,
        filter: None,
        threads: 2,
        batch: Duration::from_millis(BATCH_MS),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| -> Result<u64, String> {
            let v = it.next().ok_or_else(|| format!("{name} needs a value"))?;
            v.parse::<u64>()
                .ok()
                .filter(|&x| x > 0)
                .ok_or_else(|| format!("{name} {v}: expected a positive whole number"))
        };
        match flag.as_str() {
            "--rounds" => args.rounds = value("--rounds")? as usize,
            "--threads" => args.threads = value("--threads")? as usize,
            "--batch-ms" => args.batch = Duration::from_millis(value("--batch-ms")?),
            "--filter" => {
                args.filter = Some(it.next().ok_or("--filter needs a value")?);
            }
            // cargo bench passes --bench; criterion-style filters are not used here.
            "--bench" => {}
            other => {
                return Err(format!(
                    "unknown argument {other:?} (expected --rounds R, --threads N, --batch-ms MS, --filter NAME)"
                ));
            }
        }
    }
    if args.threads < 2 {
        return Err("--threads must be at least 2".into());
    }
    Ok(args)
}

fn pool(threads: usize) -> ThreadPool {
    ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a rayon pool")
}

struct Case {
    name: String,
    problem: Problem,
    options: AbsolutePoseOptions,
}

fn cases() -> Vec<Case> {
    let pinhole = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    let mut out = Vec::new();
    for (name, coverage) in [
        ("sphere", Coverage::Sphere),
        ("pinhole", Coverage::Pinhole(pinhole)),
    ] {
        let spec = ProblemSpec {
            n: 20_000,
            outlier_ratio: 0.5,
            noise_deg: 0.05,
            coverage,
            ..ProblemSpec::default()
        };
        for (mode, adaptive) in [("fixed1000", false), ("adaptive", true)] {
            out.push(Case {
                name: format!("{name}/20000/{mode}"),
                problem: generate(&spec, 17),
                options: AbsolutePoseOptions {
                    ransac: RansacOptions {
                        adaptive,
                        ..RansacOptions::default()
                    },
                    ..AbsolutePoseOptions::default()
                },
            });
        }
    }
    out
}

fn estimate(case: &Case) {
    black_box(
        estimate_absolute_pose(&case.problem.bearings, &case.problem.points, &case.options)
            .expect("benchmark problem must solve"),
    );
}

/// Seconds per estimate of `count` estimates in `pool`.
fn batch(pool: &ThreadPool, case: &Case, count: usize) -> f64 {
    pool.install(|| {
        let t = Instant::now();
        for _ in 0..count {
            estimate(case);
        }
        t.elapsed().as_secs_f64() / count as f64
    })
}

/// Seconds per estimate per thread when every pool of `pools` runs `count`
/// estimates at once, each from its own OS thread.
fn concurrent_batch(pools: &[ThreadPool], case: &Case, count: usize) -> f64 {
    let t = Instant::now();
    std::thread::scope(|s| {
        for p in pools {
            s.spawn(|| batch(p, case, count));
        }
    });
    t.elapsed().as_secs_f64() / count as f64
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// The values at the first and third quartile (nearest rank).
fn quartiles(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (at(0.25), at(0.75))
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("threads bench: {e}");
            return ExitCode::from(2);
        }
    };
    let n = args.threads;
    let one = pool(1);
    let many = pool(n);
    let singles: Vec<ThreadPool> = (0..n).map(|_| pool(1)).collect();
    let cases = cases();
    let chosen: Vec<&Case> = cases
        .iter()
        .filter(|c| {
            args.filter
                .as_ref()
                .is_none_or(|f| c.name.contains(f.as_str()))
        })
        .collect();
    if chosen.is_empty() {
        let names: Vec<&str> = cases.iter().map(|c| c.name.as_str()).collect();
        eprintln!(
            "threads bench: no problem matches --filter {:?} (problems: {})",
            args.filter.as_deref().unwrap_or_default(),
            names.join(", ")
        );
        return ExitCode::from(2);
    }

    println!(
        "RANSAC, 20,000 correspondences, 50% outliers: 1 thread / {n} threads / {n} one-thread \
         pools at once, {} rounds of ~{} ms batches, {} CPUs",
        args.rounds,
        args.batch.as_millis(),
        std::thread::available_parallelism().map_or(0, std::num::NonZero::get)
    );
    println!(
        "| problem | 1 thread, ms | {n} threads, ms | speed-up, median (middle half of rounds) \
         | ceiling: {n} one-thread pools at once | speed-up / ceiling |"
    );
    println!("|---|---|---|---|---|---|");
    for case in chosen {
        // Same pose on 1 and N threads: the engine's determinism, checked here
        // so that a speed-up is never reported for different work.
        let run = |p: &ThreadPool| {
            p.install(|| {
                estimate_absolute_pose(&case.problem.bearings, &case.problem.points, &case.options)
                    .expect("benchmark problem must solve")
            })
        };
        let (a, b) = (run(&one), run(&many));
        assert!(
            a.pose == b.pose && a.iterations == b.iterations && a.num_inliers == b.num_inliers,
            "{}: the pose differs between 1 and {n} threads",
            case.name
        );
        // Warm-up, and the batch size that takes ~batch on one thread.
        let per = batch(&one, case, 3).max(1e-6);
        batch(&many, case, 3);
        let count = ((args.batch.as_secs_f64() / per).round() as usize).max(2);

        let (mut t1, mut tn, mut tc) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..args.rounds {
            // Alternate the order so that a drift of the machine's speed
            // favours no mode.
            let mut modes = [0, 1, 2];
            if round % 2 == 1 {
                modes.reverse();
            }
            for m in modes {
                // Idle time on purpose: nothing to wait for but the clock.
                #[allow(
                    clippy::disallowed_methods,
                    reason = "a pause between batches, for the last pool's threads to fall asleep"
                )]
                std::thread::sleep(PAUSE);
                match m {
                    0 => t1.push(batch(&one, case, count)),
                    1 => tn.push(batch(&many, case, count)),
                    _ => tc.push(concurrent_batch(&singles, case, count)),
                }
            }
        }
        let mut speedup: Vec<f64> = t1.iter().zip(&tn).map(|(a, b)| a / b).collect();
        // n one-thread pools each ran `count` estimates in the wall time tc.
        let mut ceiling: Vec<f64> = t1.iter().zip(&tc).map(|(a, c)| n as f64 * a / c).collect();
        let mut share: Vec<f64> = speedup.iter().zip(&ceiling).map(|(s, c)| s / c).collect();
        let (s_lo, s_hi) = quartiles(&mut speedup);
        let (c_lo, c_hi) = quartiles(&mut ceiling);
        println!(
            "| {} | {:.2} | {:.2} | {:.2}x ({:.2}-{:.2}) | {:.2}x ({:.2}-{:.2}) | {:.0}% |",
            case.name,
            1e3 * median(&mut t1),
            1e3 * median(&mut tn),
            median(&mut speedup),
            s_lo,
            s_hi,
            median(&mut ceiling),
            c_lo,
            c_hi,
            100.0 * median(&mut share)
        );
    }
    ExitCode::SUCCESS
}
