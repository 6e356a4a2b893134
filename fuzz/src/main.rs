//! `gucr-fuzz`: mutation fuzzing of gucr's readers (see the crate docs).
//!
//! ```sh
//! cargo run --release -p gucr-fuzz -- --seconds 3600          # every target, an hour each
//! cargo run --release -p gucr-fuzz -- --target gmap --seconds 60
//! ```

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use clap::Parser;
use gucr_fuzz::{Budget, Seeds, all_targets, fuzz};

/// Mutation fuzzing of gucr's file and request readers.
#[derive(Parser, Debug)]
#[command(name = "gucr-fuzz")]
struct Args {
    /// Seconds per target.
    #[arg(long, default_value_t = 10.0, conflicts_with = "executions")]
    seconds: f64,
    /// A fixed number of executions per target instead (reproducible).
    #[arg(long)]
    executions: Option<u64>,
    /// Only these targets (repeatable); default: all.
    #[arg(long)]
    target: Vec<String>,
    /// Seed of the mutations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scratch folder for the seed city and the targets' files.
    #[arg(long, default_value = "target/fuzz/work")]
    work: PathBuf,
    /// Where panicking inputs are saved.
    #[arg(long, default_value = "target/fuzz/artefacts")]
    artefacts: PathBuf,
    /// List the targets and exit.
    #[arg(long)]
    list: bool,
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("gucr-fuzz: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: &Args) -> Result<bool> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds {}: must be positive", args.seconds);
    }
    let seeds = Seeds::make(&args.work).map_err(|e| anyhow!("making the seeds: {e}"))?;
    let mut targets = all_targets(&seeds).map_err(|e| anyhow!("preparing the targets: {e}"))?;
    if args.list {
        for t in &targets {
            println!("{} ({} seeds)", t.name(), t.seeds().len());
        }
        return Ok(true);
    }
    if let Some(unknown) = args
        .target
        .iter()
        .find(|n| !targets.iter().any(|t| t.name() == n.as_str()))
    {
        bail!("no target {unknown:?}; --list shows them");
    }
    let budget = args.executions.map_or_else(
        || Budget::Time(Duration::from_secs_f64(args.seconds)),
        Budget::Executions,
    );
    // Panics are findings, reported in the table; their default message
    // would drown it.
    std::panic::set_hook(Box::new(|_| {}));
    println!(
        "{:<14} {:>11} {:>9} {:>10} {:>8} {:>11} {:>7}",
        "target", "executions", "per s", "accepted", "errors", "slowest ms", "panics"
    );
    let mut clean = true;
    for target in &mut targets {
        if !args.target.is_empty() && !args.target.iter().any(|n| n == target.name()) {
            continue;
        }
        let report = fuzz(target.as_mut(), budget, args.seed, &args.artefacts);
        println!(
            "{:<14} {:>11} {:>9.0} {:>10} {:>8} {:>11.1} {:>7}",
            report.target,
            report.executions,
            report.executions as f64 / report.elapsed.as_secs_f64().max(1e-9),
            report.accepted,
            report.distinct_errors,
            report.slowest.as_secs_f64() * 1e3,
            report.panics.len()
        );
        for (file, why) in &report.seeds_rejected {
            println!("  seed {file} refused (the corpus is wrong): {why}");
            clean = false;
        }
        for path in &report.panics {
            println!("  panic: input saved to {}", path.display());
            clean = false;
        }
    }
    Ok(clean)
}
