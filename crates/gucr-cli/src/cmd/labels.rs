//! `gucr labels convert`: colour-coded label images to gucr's id PNGs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use gucr_core::palette::{Palette, UnknownColour, convert_file};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

/// `gucr labels`: label images.
#[derive(Debug, Args)]
pub struct LabelsArgs {
    /// What to do with label images.
    #[command(subcommand)]
    pub command: LabelsCommand,
}

/// The `gucr labels` subcommands.
#[derive(Debug, Subcommand)]
pub enum LabelsCommand {
    /// Convert colour-coded label images (CamVid, Cityscapes, a palette of
    /// your own) to 16-bit id PNGs and write the matching label table
    /// (`OUT/labels.json`, void colours as one ignore label).
    Convert(ConvertArgs),
}

/// What to do with colours not in the palette.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum UnknownArg {
    /// Refuse the image, naming the colour.
    Error,
    /// Map them to the void (ignore) label.
    Void,
}

/// Flags of `gucr labels convert`.
#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// A colour label image, or a folder of them (searched recursively;
    /// sub-folders are kept).
    pub input: PathBuf,
    /// `camvid11`, `camvid32`, `cityscapes`, or a palette JSON file (see
    /// docs/import.md).
    #[arg(long)]
    pub palette: String,
    /// Output folder: `<name>.png` per input (16-bit ids) and `labels.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Upsample (or downsample) every label image to WIDTHxHEIGHT by
    /// nearest neighbour: the size of the frames, e.g. 1920x960.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Colours the palette does not list: refuse the image, or void.
    #[arg(long, value_enum, default_value_t = UnknownArg::Error)]
    pub unknown: UnknownArg,
    /// Remove this suffix from the file stems, so that label files are
    /// named as their images (CamVid `_L`, Cityscapes `_gtFine_color`).
    #[arg(long)]
    pub strip_suffix: Option<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let bad = || format!("{text:?}: expected WIDTHxHEIGHT, e.g. 1920x960");
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    match (w.trim().parse::<u32>(), h.trim().parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(bad()),
    }
}

/// Image files under `dir`, sorted, as paths relative to it.
fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let here = dir.join(&rel);
        let entries =
            std::fs::read_dir(&here).with_context(|| format!("{}: cannot list", here.display()))?;
        for entry in entries {
            let entry = entry.with_context(|| format!("{}: cannot list", here.display()))?;
            let name = rel.join(entry.file_name());
            let path = entry.path();
            if path.is_dir() {
                stack.push(name);
            } else if path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(
                    e.to_ascii_lowercase().as_str(),
                    "png" | "bmp" | "tif" | "tiff" | "jpg" | "jpeg"
                )
            }) {
                found.push(name);
            }
        }
    }
    found.sort();
    Ok(found)
}

/// Runs `gucr labels`.
pub fn run(args: &LabelsArgs) -> Result<()> {
    match &args.command {
        LabelsCommand::Convert(a) => convert(a),
    }
}

#[allow(
    clippy::too_many_lines,
    reason = "the command's steps in the order the user sees them (palette, per-image conversion with progress, summary)"
)]
fn convert(args: &ConvertArgs) -> Result<()> {
    let palette = if Path::new(&args.palette).is_file() {
        let text = std::fs::read_to_string(&args.palette)
            .with_context(|| format!("{}: cannot read the palette", args.palette))?;
        Palette::from_json(&text).with_context(|| format!("{}: invalid palette", args.palette))?
    } else {
        Palette::builtin(&args.palette)?
    };
    let (root, files) = if args.input.is_file() {
        let name = args
            .input
            .file_name()
            .map(PathBuf::from)
            .context("the input has no file name")?;
        (
            args.input
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default(),
            vec![name],
        )
    } else if args.input.is_dir() {
        (args.input.clone(), image_files(&args.input)?)
    } else {
        bail!(
            "{}: not found (expected a colour label image or a folder of them)",
            args.input.display()
        );
    };
    if files.is_empty() {
        bail!(
            "{}: holds no image files (.png, .bmp, .tif); point at the folder of colour label images",
            args.input.display()
        );
    }
    let output_of = |rel: &Path| -> PathBuf {
        let stem = rel
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let stem = match &args.strip_suffix {
            Some(suffix) => stem
                .strip_suffix(suffix.as_str())
                .unwrap_or(&stem)
                .to_string(),
            None => stem,
        };
        args.out.join(rel.with_file_name(format!("{stem}.png")))
    };
    // Two inputs must not become one output.
    let mut outputs = std::collections::HashMap::new();
    for rel in &files {
        if let Some(other) = outputs.insert(output_of(rel), rel) {
            bail!(
                "{} and {} both become {}; convert them separately or change --strip-suffix",
                root.join(other).display(),
                root.join(rel).display(),
                output_of(rel).display()
            );
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the folder", args.out.display()))?;
    let unknown = match args.unknown {
        UnknownArg::Error => UnknownColour::Error,
        UnknownArg::Void => UnknownColour::Void,
    };
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(files.len() as u64)
    };
    progress.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} label images  {per_sec}  (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let results = files
        .par_iter()
        .map(|rel| {
            let r = convert_file(
                &palette,
                &root.join(rel),
                &output_of(rel),
                unknown,
                args.size,
            );
            progress.inc(1);
            r
        })
        .collect::<Result<Vec<_>, _>>()?;
    progress.finish_and_clear();
    let table = palette.label_table(unknown == UnknownColour::Void);
    let table_path = args.out.join("labels.json");
    let text = serde_json::to_string_pretty(&table).context("cannot format the label table")?;
    std::fs::write(&table_path, text + "\n")
        .with_context(|| format!("{}: cannot write the label table", table_path.display()))?;
    let void: usize = results.iter().map(|r| r.void_pixels).sum();
    let pixels: u64 = results
        .iter()
        .map(|r| u64::from(r.output_size.0) * u64::from(r.output_size.1))
        .sum();
    let resized = results
        .iter()
        .filter(|r| r.input_size != r.output_size)
        .count();
    println!(
        "{} label images converted with palette {} ({} labels, void id {}): {:.2}% void pixels, \
         {} resized by nearest neighbour; table {}",
        results.len(),
        palette.name,
        table.len(),
        if table.ignore_ids().is_empty() {
            "none".to_string()
        } else {
            palette.void_id().to_string()
        },
        100.0 * void as f64 / pixels.max(1) as f64,
        resized,
        table_path.display()
    );
    Ok(())
}
