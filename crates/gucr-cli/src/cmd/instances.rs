//! `gucr instances`: a copy of a dataset whose building instances are
//! derived from its class labels and point cloud
//! (`gucr_core::import::instances`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use gucr_core::dataset::Dataset;
use gucr_core::import::instances::{
    DeriveOptions, DeriveSummary, InstanceOptions, derive_instances_dataset,
};
use gucr_core::targets::TargetOptions;

/// Flags of `gucr instances`.
#[derive(Debug, Args)]
pub struct InstancesArgs {
    /// The dataset folder (e.g. what `gucr import` wrote from class labels).
    pub dataset: PathBuf,
    /// The new dataset folder: labels with derived instances, the relabelled
    /// cloud and new targets (depth).
    #[arg(long)]
    pub out: PathBuf,
    /// The class to split into instances (a label's `class` or `name`).
    #[arg(long, default_value = "building")]
    pub class: String,
    /// Points closer than this are one building, metres (default: 3 x the
    /// median nearest-neighbour distance of the class's points).
    #[arg(long)]
    pub link_m: Option<f64>,
    /// Terrace rule: neighbouring columns whose tops differ by more than
    /// this (and that do not stand on each other) are cut apart, metres; 0
    /// turns it off. Needs z up (`gucr import --scale-from` gives that).
    #[arg(long, default_value_t = 3.0)]
    pub terrace_step_m: f64,
    /// Components with fewer points are noise, not buildings.
    #[arg(long, default_value_t = 20)]
    pub min_points: usize,
    /// Side of the visibility cells in pixels (default: width / 64).
    #[arg(long)]
    pub cell_px: Option<u32>,
    /// Each point also competes for the pixels within this many pixels
    /// when the new targets are projected (0: the paper's one-pixel rule).
    /// Without it the radius is chosen from the cloud's density as `gucr
    /// import` chooses it: the smallest of 0, 1, 2, 3, 4, 6, 8 whose targets
    /// cover 75% of the derived instance pixels of 8 sample frames (8 if
    /// none does); the added error bound is printed.
    #[arg(long)]
    pub splat_radius: Option<u32>,
    /// A dataset with the true instances (same frames): prints how the
    /// derived instances compare (one-to-one pixels, over- and
    /// under-segmentation).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Replace an existing dataset folder at OUT.
    #[arg(long)]
    pub overwrite: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `gucr instances`.
pub fn run(args: &InstancesArgs) -> Result<()> {
    let open = |path: &PathBuf| {
        Dataset::open(path).with_context(|| {
            format!(
                "{} is not a dataset folder (as `gucr import` or `gucr synth` write)",
                path.display()
            )
        })
    };
    let source = open(&args.dataset)?;
    let truth = args.truth.as_ref().map(open).transpose()?;
    super::targets::prepare_out(&args.out, &args.dataset, args.overwrite)?;
    let options = DeriveOptions {
        class: args.class.clone(),
        instances: InstanceOptions {
            link_m: args.link_m,
            terrace_step_m: args.terrace_step_m,
            min_points: args.min_points,
            cell_px: args.cell_px,
            ..InstanceOptions::default()
        },
        targets: TargetOptions {
            splat_radius: args.splat_radius.unwrap_or(0),
        },
        auto_splat: args.splat_radius.is_none(),
    };
    let progress = super::targets::frame_progress(source.len(), args.quiet);
    let tick = || progress.inc(1);
    let s = derive_instances_dataset(&source, &args.out, &options, truth.as_ref(), &tick)
        .with_context(|| format!("deriving the instances of {}", args.dataset.display()))?;
    progress.finish_and_clear();
    print_summary(&s, args);
    let report = args.out.join("instances.json");
    let text = serde_json::to_string_pretty(&s)?;
    std::fs::write(&report, text + "\n")
        .with_context(|| format!("cannot write {}", report.display()))?;
    Ok(())
}

/// The summary lines of a derivation.
fn print_summary(s: &DeriveSummary, args: &InstancesArgs) {
    println!(
        "{} instances of {:?} from {} points (link {:.2} m, {} noise points, {} links cut by the \
         terrace rule{})",
        s.instances,
        args.class,
        s.class_points,
        s.link_m,
        s.noise_points,
        s.terrace_cuts,
        if s.dropped_instances > 0 {
            format!("; {} existing instance labels dropped", s.dropped_instances)
        } else {
            String::new()
        }
    );
    let share = |a: usize, b: usize| {
        if b == 0 {
            0.0
        } else {
            100.0 * a as f64 / b as f64
        }
    };
    println!(
        "{} frames: {} of {} {} pixels got an instance ({:.1}%), targets on {} pixels; wrote {}",
        s.frames,
        s.instance_pixels,
        s.class_pixels,
        args.class,
        share(s.instance_pixels, s.class_pixels),
        s.target_pixels,
        args.out.display()
    );
    println!(
        "targets: splat radius {} px ({}), adding at most {:.2}% of a target's distance",
        s.splat.radius,
        if s.splat.auto {
            let measured: Vec<String> = s
                .splat
                .measured
                .iter()
                .map(|(r, c)| format!("{r} px: {:.0}%", 100.0 * c))
                .collect();
            format!(
                "chosen from the cloud's density; coverage {}",
                measured.join(", ")
            )
        } else {
            "given".to_string()
        },
        100.0 * s.splat.error_bound_rel
    );
    if let Some(c) = &s.comparison {
        println!(
            "against the truth: {:.1}% of {} instance pixels one-to-one ({} of {} true instances \
             matched, {} derived), {:.1}% unlabelled; over-segmented {}, under-segmented {} \
             (parts of at least {:.0}%)",
            100.0 * c.one_to_one_fraction,
            c.building_pixels,
            c.matched_instances,
            c.true_instances,
            c.derived_instances,
            100.0 * c.unlabelled_fraction,
            c.over_segmented,
            c.under_segmented,
            100.0 * c.share
        );
    }
}
