//! `gucr import`: a reconstruction with label images as a dataset folder.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use gucr_core::dataset::split::{QuerySelection, split_dataset};
use gucr_core::dataset::{Dataset, read_mask};
use gucr_core::import::dataset::{
    ImportOptions, ImportStage, ImportSummary, import_dataset_with_progress,
};
use gucr_core::import::scale::{ScaleFrom, parse_similarity};
use gucr_core::import::{self};
use gucr_core::labels::{LabelId, LabelTable};
use gucr_core::targets::TargetOptions;
use indicatif::{ProgressBar, ProgressStyle};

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
    /// Each point also competes for the pixels within this many pixels (0:
    /// the paper's one-pixel rule). Without it the radius is chosen from the
    /// cloud's density: the smallest of 0, 1, 2, 3, 4, 6, 8 whose targets
    /// cover 75% of the instance pixels of 8 sample frames (8 if none does);
    /// the added error bound is printed.
    #[arg(long)]
    pub splat_radius: Option<u32>,
    /// A mask of the frame size (grey PNG, 0 = masked: the ego vehicle,
    /// always-wrong pixels). Masked pixels do not vote and get no target;
    /// the mask is stored in the dataset (`mask.png`).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Accept label images of another size with the frames' aspect ratio,
    /// upsampled by nearest neighbour (e.g. 480x240 labels of 1920x960
    /// frames).
    #[arg(long)]
    pub resize_labels: bool,
    /// Put the dataset in metres with z up: `camera-height=METRES` (a plane
    /// fitted to the ground-labelled points), `distance=FRAME_A,FRAME_B,METRES`
    /// (two camera centres) or `similarity=FILE.json` (a known similarity,
    /// see docs/import.md). Recorded in the dataset's provenance.
    #[arg(long)]
    pub scale_from: Option<String>,
    /// The label (name or class) of the ground points for
    /// `--scale-from camera-height` (and for z up with `distance`).
    #[arg(long, default_value = "road")]
    pub ground_label: String,
    /// Also split: write OUT/database and OUT/queries (with ground-truth
    /// poses) instead of one dataset. `every=N` (every N-th frame in name
    /// order), `names=A,B,...` or a file with one name a line.
    #[arg(long)]
    pub queries: Option<String>,
    /// Output dataset folder (with --queries: the folder of database/ and
    /// queries/).
    #[arg(long)]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Imports with a progress bar per pass (voting, then frames).
fn import_with_progress(
    reconstruction: &import::Reconstruction,
    args: &ImportArgs,
    images: &std::path::Path,
    out: &std::path::Path,
    options: &ImportOptions,
) -> Result<ImportSummary> {
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} {bar:40} {pos}/{len} frames  {per_sec}  (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let stage = std::sync::Mutex::new(None::<ImportStage>);
    let progress = |now: ImportStage, done: usize, total: usize| {
        if let Ok(mut seen) = stage.lock()
            && *seen != Some(now)
        {
            *seen = Some(now);
            bar.reset();
            bar.set_prefix(now.describe());
            bar.set_length(total as u64);
        }
        if done as u64 > bar.position() {
            bar.set_position(done as u64);
        }
    };
    let summary = import_dataset_with_progress(
        reconstruction,
        &args.reconstruction,
        &args.labels,
        images,
        out,
        options,
        &progress,
    );
    bar.finish_and_clear();
    Ok(summary?)
}

/// Parses `--scale-from` (reading a similarity file).
fn scale_from(text: &str) -> Result<ScaleFrom> {
    if let Some(path) = text.strip_prefix("similarity=") {
        let body = std::fs::read_to_string(path)
            .with_context(|| format!("{path}: cannot read the similarity (--scale-from)"))?;
        let similarity = parse_similarity(&body)
            .map_err(|e| anyhow::anyhow!("{path}: not a similarity: {e}"))?;
        return Ok(ScaleFrom::Similarity(similarity));
    }
    ScaleFrom::parse(text).map_err(|e| anyhow::anyhow!("--scale-from {e}"))
}

fn print_summary(s: &ImportSummary, out: &std::path::Path) {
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
        out.display()
    );
    let measured: Vec<String> = s
        .splat
        .measured
        .iter()
        .map(|(r, c)| format!("r={r}: {:.1}%", 100.0 * c))
        .collect();
    if s.instance_pixels == 0 {
        println!(
            "no building instances in the labels (class labels only), so no targets yet: derive \
             them with `gucr instances {}`, which also chooses the splat radius",
            out.display()
        );
    } else {
        println!(
            "splat radius {} px ({}); added target error <= {:.3}% of the distance ({:.1} cm at 10 m)",
            s.splat.radius,
            if s.splat.auto {
                format!("chosen from the cloud's density: {}", measured.join(", "))
            } else {
                "given".to_string()
            },
            100.0 * s.splat.error_bound_rel,
            1000.0 * s.splat.error_bound_rel
        );
    }
    if s.ignore_pixels > 0 || s.masked_pixels > 0 || s.labels_resized > 0 {
        println!(
            "{} void (ignore) pixels and {} masked pixels without targets; {} label images \
             upsampled to the frame size",
            s.ignore_pixels, s.masked_pixels, s.labels_resized
        );
    }
    match &s.scale {
        Some(report) => println!("scale: {}", report.describe()),
        None => println!("scale: as the reconstruction (not metric unless the SfM was)"),
    }
}

/// Runs `gucr import`.
#[allow(
    clippy::too_many_lines,
    reason = "the command's steps in the order the user sees them in its output; each is one call into gucr-core"
)]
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
    let mask = match &args.mask {
        Some(path) => {
            let camera = reconstruction
                .shots
                .first()
                .and_then(|shot| reconstruction.camera_of(shot))
                .context("the reconstruction has no registered images")?;
            Some(
                read_mask(path, camera.width(), camera.height()).with_context(|| {
                    format!(
                        "{}: the mask must be a grey PNG of the frame size ({}x{}), 0 = masked",
                        path.display(),
                        camera.width(),
                        camera.height()
                    )
                })?,
            )
        }
        None => None,
    };
    let scale = match &args.scale_from {
        Some(text) => Some((scale_from(text)?, text.clone())),
        None => None,
    };
    let selection = match &args.queries {
        Some(text) => {
            Some(QuerySelection::parse(text).map_err(|e| anyhow::anyhow!("--queries {e}"))?)
        }
        None => None,
    };
    let options = ImportOptions {
        label_table,
        first_instance: args.first_instance,
        targets: TargetOptions {
            splat_radius: args.splat_radius.unwrap_or(0),
        },
        auto_splat: args.splat_radius.is_none(),
        mask,
        resize_labels: args.resize_labels,
        scale,
        ground_label: Some(args.ground_label.clone()),
        generator: serde_json::json!({
            "generator": "gucr import",
            "gucr_version": env!("CARGO_PKG_VERSION"),
            "reconstruction": args.reconstruction.display().to_string(),
            "splat_radius": args.splat_radius,
            "mask": args.mask.as_ref().map(|p| p.display().to_string()),
            "scale_from": args.scale_from,
            "queries": args.queries,
        }),
        ..ImportOptions::default()
    };
    let Some(selection) = selection else {
        let s = import_with_progress(&reconstruction, args, &images, &args.out, &options)?;
        print_summary(&s, &args.out);
        return Ok(());
    };
    // Import everything, then split by hard links.
    for part in ["database", "queries"] {
        if args.out.join(part).join("dataset.json").exists() {
            bail!(
                "{}: a dataset already exists here; delete it or choose another --out",
                args.out.join(part).display()
            );
        }
    }
    let all = args.out.join(".import-all");
    if all.exists() {
        std::fs::remove_dir_all(&all)
            .with_context(|| format!("{}: cannot remove a left-over import", all.display()))?;
    }
    let s = import_with_progress(&reconstruction, args, &images, &all, &options)?;
    print_summary(&s, &args.out);
    let dataset = Dataset::open(&all)?;
    let split = split_dataset(&dataset, &selection, &args.out, &|| {})?;
    std::fs::remove_dir_all(&all)
        .with_context(|| format!("{}: cannot remove the staging folder", all.display()))?;
    println!(
        "split: {} database frames in {}, {} queries with ground truth in {}",
        split.database_frames,
        split.database.display(),
        split.query_frames,
        split.queries.display()
    );
    Ok(())
}
