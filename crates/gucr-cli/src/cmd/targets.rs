//! `gucr targets`: a copy of a dataset whose training targets come from a
//! cuboid map (the paper's approximate maps) instead of the point cloud.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use gucr_core::dataset::Dataset;
use gucr_core::map::{GMap, write_cuboid_target_dataset};
use indicatif::{ProgressBar, ProgressStyle};

/// Flags of `gucr targets`.
#[derive(Debug, Args)]
pub struct TargetsArgs {
    /// The dataset folder to take images, labels and poses from (e.g.
    /// `D/database`).
    pub dataset: PathBuf,
    /// The map whose cuboids give the targets (from `gucr map build
    /// --cuboids`).
    #[arg(long)]
    pub map: PathBuf,
    /// The new dataset folder: the same images (hard-linked), labels and
    /// poses, with depth ray cast from the cuboids.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset folder at OUT.
    #[arg(long)]
    pub overwrite: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `gucr targets`.
pub fn run(args: &TargetsArgs) -> Result<()> {
    let map = GMap::open(&args.map)?;
    let cuboids = map.cuboids().unwrap_or(&[]);
    if cuboids.is_empty() {
        bail!(
            "{} holds no cuboids; build a cuboid map with `gucr map build {} --cuboids --out \
             CUBOIDS.gmap` and pass that with --map",
            args.map.display(),
            args.dataset.display()
        );
    }
    let source = Dataset::open(&args.dataset).with_context(|| {
        format!(
            "{} is not a dataset folder (as `gucr synth` or `gucr import` write)",
            args.dataset.display()
        )
    })?;
    if source.labels() != map.labels() {
        bail!(
            "{} uses another label table than the map {} ({} labels against {}): build the map \
             from this city's database",
            args.dataset.display(),
            args.map.display(),
            source.labels().len(),
            map.labels().len()
        );
    }
    if map.provenance()["map_kind"] != "cuboids" {
        eprintln!(
            "note: {} is a point-cloud map; for training on these targets use the map built \
             with --cuboids, whose whitening statistics come from the same cuboids",
            args.map.display()
        );
    }
    prepare_out(&args.out, &args.dataset, args.overwrite)?;
    let progress = frame_progress(source.len(), args.quiet);
    let tick = || progress.inc(1);
    let summary = write_cuboid_target_dataset(
        &source,
        cuboids,
        &args.map.display().to_string(),
        &args.out,
        &tick,
    )
    .with_context(|| format!("writing the cuboid-target dataset {}", args.out.display()))?;
    progress.finish_and_clear();
    let share = if summary.pixels_with_cuboid == 0 {
        0.0
    } else {
        100.0 * summary.hits as f64 / summary.pixels_with_cuboid as f64
    };
    println!(
        "wrote {}: {} frames, targets on {} of {} pixels of instances with a cuboid ({share:.1}%), \
         {} cuboids from {}",
        args.out.display(),
        summary.frames,
        summary.hits,
        summary.pixels_with_cuboid,
        cuboids.len(),
        args.map.display()
    );
    Ok(())
}

/// Refuses an existing OUT unless `--overwrite`, and then only a dataset
/// folder other than the source (which is removed first).
pub(crate) fn prepare_out(out: &Path, source: &Path, overwrite: bool) -> Result<()> {
    if !out.exists() {
        return Ok(());
    }
    let same = match (out.canonicalize(), source.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        bail!(
            "--out {} is the source dataset; choose another folder",
            out.display()
        );
    }
    if !overwrite {
        bail!(
            "{} exists; pass --overwrite to replace it, or choose another --out",
            out.display()
        );
    }
    if !out.join("dataset.json").is_file() {
        bail!(
            "{} exists and is not a dataset folder (no dataset.json); --overwrite only replaces \
             a dataset, so remove it yourself or choose another --out",
            out.display()
        );
    }
    std::fs::remove_dir_all(out).with_context(|| format!("cannot remove {}", out.display()))
}

/// A progress bar over `frames` frames (hidden with `--quiet`).
pub(crate) fn frame_progress(frames: usize, quiet: bool) -> ProgressBar {
    let progress = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(frames as u64)
    };
    progress.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    progress
}
