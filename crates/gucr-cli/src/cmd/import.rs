//! `gucr import`: a reconstruction with label images as a dataset folder.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use gucr_core::import::dataset::{ImportOptions, import_dataset};
use gucr_core::import::{self};
use gucr_core::labels::{LabelId, LabelTable};
use gucr_core::targets::TargetOptions;

/// Flags of `gucr import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The reconstruction: an OpenSfM `reconstruction.json` (or its folder),
    /// a COLMAP model folder, or a folder holding `sparse/0`.
    pub reconstruction: PathBuf,
    /// Folder of label PNGs, one per image, named as the image with `.png`.
    #[arg(long)]
    pub labels: PathBuf,
    /// Folder the images' names are relative to (default: `images/` beside
    /// the reconstruction).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// The label table (`labels.json`). Without it one is built from the ids
    /// found: `class_<id>`, or `instance_<id>` from `--first-instance` on.
    #[arg(long)]
    pub label_table: Option<PathBuf>,
    /// Without --label-table: the first label id that is a building instance.
    #[arg(long)]
    pub first_instance: Option<LabelId>,
    /// Each point also competes for the pixels within this many pixels.
    #[arg(long, default_value_t = 0)]
    pub splat_radius: u32,
    /// Output dataset folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `gucr import`.
pub fn run(args: &ImportArgs) -> Result<()> {
    let reconstruction = import::read(&args.reconstruction)?;
    let root = if args.reconstruction.is_file() {
        args.reconstruction
            .parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default()
    } else {
        args.reconstruction.clone()
    };
    let images = args.images.clone().unwrap_or_else(|| root.join("images"));
    let label_table = match &args.label_table {
        Some(path) => {
            let bytes = std::fs::read(path)
                .with_context(|| format!("{}: cannot read the label table", path.display()))?;
            let table: LabelTable = serde_json::from_slice(&bytes).with_context(|| {
                format!(
                    "{}: not a label table ({{\"labels\": [{{id, name, class, is_instance}}]}})",
                    path.display()
                )
            })?;
            Some(table)
        }
        None => None,
    };
    let options = ImportOptions {
        label_table,
        first_instance: args.first_instance,
        targets: TargetOptions {
            splat_radius: args.splat_radius,
        },
        generator: serde_json::json!({
            "generator": "gucr import",
            "gucr_version": env!("CARGO_PKG_VERSION"),
            "reconstruction": args.reconstruction.display().to_string(),
            "splat_radius": args.splat_radius,
        }),
        ..ImportOptions::default()
    };
    let s = import_dataset(
        &reconstruction,
        &args.reconstruction,
        &args.labels,
        &images,
        &args.out,
        &options,
    )?;
    println!(
        "{} frames, {} points: {} labelled, {} unseen, {} ambiguous",
        s.frames, s.points, s.labelled_points, s.unseen_points, s.ambiguous_points
    );
    println!(
        "targets on {} of {} instance pixels; label table {} ({} labels); {} bytes in {}",
        s.target_pixels,
        s.instance_pixels,
        if s.label_table_built {
            "built from the ids found"
        } else {
            "given"
        },
        s.label_table.len(),
        s.bytes,
        args.out.display()
    );
    Ok(())
}
