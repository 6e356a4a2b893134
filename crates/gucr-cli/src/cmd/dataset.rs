//! `gucr dataset split`: a database and a query set from one dataset.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use gucr_core::dataset::Dataset;
use gucr_core::dataset::split::{QuerySelection, split_dataset};
use indicatif::{ProgressBar, ProgressStyle};

/// `gucr dataset`: dataset folders.
#[derive(Debug, Args)]
pub struct DatasetArgs {
    /// What to do with datasets.
    #[command(subcommand)]
    pub command: DatasetCommand,
}

/// The `gucr dataset` subcommands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Split a dataset into OUT/database (with the point cloud) and
    /// OUT/queries (ground-truth poses): files are hard-linked, not copied.
    Split {
        /// The dataset folder.
        dataset: PathBuf,
        /// Which frames are queries: `every=N` (every N-th in name order,
        /// from the N-th), `names=A,B,...` or a file with one name a line.
        #[arg(long)]
        queries: String,
        /// The folder to write database/ and queries/ in.
        #[arg(long)]
        out: PathBuf,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

/// Runs `gucr dataset`.
pub fn run(args: &DatasetArgs) -> Result<()> {
    match &args.command {
        DatasetCommand::Split {
            dataset,
            queries,
            out,
            quiet,
        } => {
            let selection =
                QuerySelection::parse(queries).map_err(|e| anyhow::anyhow!("--queries {e}"))?;
            let source = Dataset::open(dataset).with_context(|| {
                format!(
                    "{} is not a dataset folder (as `gucr synth` or `gucr import` write)",
                    dataset.display()
                )
            })?;
            let progress = if *quiet {
                ProgressBar::hidden()
            } else {
                ProgressBar::new(source.len() as u64)
            };
            progress.set_style(
                ProgressStyle::with_template("{bar:40} {pos}/{len} frames  (eta {eta})")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            let s = split_dataset(&source, &selection, out, &|| progress.inc(1))?;
            progress.finish_and_clear();
            println!(
                "{} database frames in {}, {} queries with ground truth in {}",
                s.database_frames,
                s.database.display(),
                s.query_frames,
                s.queries.display()
            );
            Ok(())
        }
    }
}
