//! `gucr export`: a dataset folder as an OpenSfM or COLMAP reconstruction.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use gucr_core::dataset::Dataset;
use gucr_core::import::dataset::{ExportFormat, export_dataset};

/// The reconstruction format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// `reconstruction.json` and `tracks.csv`.
    Opensfm,
    /// `sparse/0/{cameras,images,points3D}.txt`.
    ColmapText,
    /// `sparse/0/{cameras,images,points3D}.bin`.
    ColmapBinary,
}

/// Flags of `gucr export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The dataset folder (e.g. `D/database` from `gucr synth`; needs depth
    /// for the tracks).
    pub dataset: PathBuf,
    /// The reconstruction format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output folder: gets the model, `images/`, `labels/` and `labels.json`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `gucr export`.
pub fn run(args: &ExportArgs) -> Result<()> {
    if args.out.exists() && std::fs::read_dir(&args.out)?.next().is_some() {
        bail!(
            "{} exists and is not empty; choose another --out or delete it",
            args.out.display()
        );
    }
    let dataset = Dataset::open(&args.dataset)?;
    let format = match args.format {
        Format::Opensfm => ExportFormat::OpenSfm,
        Format::ColmapText => ExportFormat::ColmapText,
        Format::ColmapBinary => ExportFormat::ColmapBinary,
    };
    let summary = export_dataset(&dataset, format, &args.out)?;
    println!(
        "wrote {} shots and {} points to {} (images/, labels/, labels.json beside it)",
        summary.shots,
        summary.points,
        summary.reconstruction.display()
    );
    Ok(())
}
