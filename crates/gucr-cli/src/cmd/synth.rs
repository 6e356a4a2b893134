//! `gucr synth`: generate a synthetic city and write its datasets.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use gucr_core::dataset::ImageFormat;
use gucr_core::synth::{self, Preset};
use indicatif::{ProgressBar, ProgressStyle};

/// Flags of `gucr synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// City and dataset size: tiny (tests), small (~100 buildings, 1,146
    /// database frames), large (~800 buildings, 6,774 frames) or xlarge
    /// (~10,000 buildings, for scale tests: 85,000 frames unless
    /// --database-frames says fewer).
    #[arg(long, default_value = "small")]
    pub preset: Preset,
    /// Random seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder: gets `database/` and `queries/{track,missing,othercam,yaw}/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Panorama width (default from the preset; the other camera scales with it).
    #[arg(long)]
    pub width: Option<u32>,
    /// Panorama height (default: width / 2 when only --width is given).
    #[arg(long)]
    pub height: Option<u32>,
    /// Number of database frames (default from the preset).
    #[arg(long)]
    pub database_frames: Option<usize>,
    /// Number of frames per query set (default from the preset; 0: none).
    #[arg(long)]
    pub query_frames: Option<usize>,
    /// Map points per square metre of building surface (default from the preset).
    #[arg(long)]
    pub point_density: Option<f64>,
    /// Store RGB as JPEG of this quality (1-100) instead of PNG.
    #[arg(long)]
    pub jpeg: Option<u8>,
    /// Replace datasets already in the output folder.
    #[arg(long)]
    pub overwrite: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

const SETS: [&str; 5] = [
    "database",
    "queries/track",
    "queries/missing",
    "queries/othercam",
    "queries/yaw",
];

/// Removes earlier datasets (folders with a `dataset.json` or an `images/`).
fn remove_old(out: &Path) -> Result<()> {
    for set in SETS {
        let dir = out.join(set);
        if dir.join("dataset.json").is_file() || dir.join("images").is_dir() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot remove the old dataset {}", dir.display()))?;
        }
    }
    Ok(())
}

fn human_bytes(b: u64) -> String {
    let b = b as f64;
    if b >= 1e9 {
        format!("{:.2} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}

/// Runs `gucr synth`.
pub fn run(args: &SynthArgs) -> Result<()> {
    let mut config = args.preset.config();
    match (args.width, args.height) {
        (None, None) => {}
        (Some(w), h) => config = config.with_resolution(w, h.unwrap_or(w / 2)),
        (None, Some(_)) => bail!("--height needs --width"),
    }
    if let Some(n) = args.database_frames {
        config.database_frames = n;
    }
    if let Some(n) = args.query_frames {
        config.query_frames = n;
    }
    if let Some(d) = args.point_density {
        config.point_density_per_m2 = d;
    }
    if let Some(q) = args.jpeg {
        config.image_format = ImageFormat::Jpeg { quality: q };
    }
    config.validate()?;
    if args.overwrite {
        remove_old(&args.out)?;
    }
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {elapsed_precise} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        if done as u64 > bar.position() {
            bar.set_position(done as u64);
        }
    };
    let summary = synth::generate(&config, args.seed, &args.out, &progress)
        .with_context(|| format!("cannot write the synthetic city to {}", args.out.display()))?;
    bar.finish_and_clear();

    println!(
        "city ({} preset, seed {}): {} buildings, {} road segments, {} triangles, drive {:.0} m",
        args.preset,
        args.seed,
        summary.buildings,
        summary.road_segments,
        summary.triangles,
        summary.route_length_m
    );
    if summary.sets.iter().any(|s| s.name == "missing") {
        println!(
            "missing set: {} buildings removed",
            summary.removed_buildings.len()
        );
    }
    println!(
        "map point cloud: {} points ({:.1} s); city.json: the generated city",
        summary.points, summary.point_cloud_seconds
    );
    for set in &summary.sets {
        println!(
            "  {:<9} {:>5} frames {}x{}  {:>10}  ({:.0} image bytes/frame)  {:.1} s  -> {}",
            set.name,
            set.frames,
            set.width,
            set.height,
            human_bytes(set.bytes),
            set.image_bytes as f64 / set.frames.max(1) as f64,
            set.seconds,
            set.path.display()
        );
    }
    println!(
        "rendered {} rays in {:.1} s: {:.2} M rays/s on {} threads (including PNG encoding and writing); {} written",
        summary.rays,
        summary.render_seconds,
        summary.rays_per_second / 1e6,
        rayon_threads(),
        human_bytes(summary.bytes)
    );
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}
