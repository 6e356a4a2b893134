//! `gucr plot O [O2 ...] --out DIR`: the paper's plots (its Figure 4) from
//! results folders of `gucr localise`, one curve per method: the percentage
//! of pixels within a distance (`pixels_within.png`), the sorted position
//! and rotation errors (`position_errors.png`, `rotation_errors.png`) and,
//! with `--log`, the training curve (`training.png`); the plotted data in
//! `curves.json`. The curves come from `gucr_core::results::curves`.
//!
//! A plot that cannot be drawn for some method (an older folder without the
//! distance histogram, no ground truth) leaves that method out with a
//! warning; a plot with no method left is not written (an older file of
//! that name is removed) and the exit status is 3.

mod render;
mod text;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use gucr_core::dataset::Dataset;
use gucr_core::results::curves::{
    self, HOLDOUT_PCT_WITHIN_0_5M, PoseErrors, SortedErrors, TRAIN_LOSS, TrainingAxis, TrainingLog,
};
use gucr_core::results::{Results, write_atomic};
use plotters::style::RGBColor;
use serde_json::{Value, json};

use self::render::{Chart, Series, YScale, log_range, write_chart, write_panels, zero_to_max};
use super::Outcome;

/// `gucr plot`: PNG plots from results folders.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Results folders of `gucr localise`, one per method, drawn in this
    /// order in red, black, blue, then other colours.
    #[arg(required_unless_present = "logs")]
    pub results: Vec<PathBuf>,
    /// Where to write the PNGs and curves.json (created when absent).
    #[arg(long)]
    pub out: PathBuf,
    /// The ground truth: a dataset folder or its poses.json; the pose errors
    /// are recomputed against it (default: the errors the records hold,
    /// written when the batch had ground truth).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// A method's name in the legends, once per folder in order (default:
    /// the folder's name).
    #[arg(long = "label", value_name = "NAME")]
    pub labels: Vec<String>,
    /// A trainer's log.csv for training.png, once per folder in order (or
    /// on their own, without folders).
    #[arg(long = "log", value_name = "FILE")]
    pub logs: Vec<PathBuf>,
    /// What the x axis of training.png counts.
    #[arg(long, value_enum, default_value_t = LogX::Minutes)]
    pub log_x: LogX,
    /// Size of each PNG in pixels.
    #[arg(long, value_name = "WxH", default_value = "800x600", value_parser = parse_size)]
    pub size: (u32, u32),
}

/// The PNGs' size when none is given (the `--size` default).
pub(crate) const DEFAULT_SIZE: (u32, u32) = (800, 600);

/// The x axis of the training curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogX {
    /// Minutes of training.
    Minutes,
    /// Optimiser steps.
    Steps,
    /// Epochs (the paper's Figure 4b).
    Epochs,
}

impl From<LogX> for TrainingAxis {
    fn from(x: LogX) -> Self {
        match x {
            LogX::Minutes => Self::Minutes,
            LogX::Steps => Self::Steps,
            LogX::Epochs => Self::Epochs,
        }
    }
}

/// `WxH`, each side 64 to 8192 pixels.
pub(crate) fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("{s:?} is not WIDTHxHEIGHT in pixels (e.g. 800x600)");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if !(64..=8192).contains(&w) || !(64..=8192).contains(&h) {
        return Err(format!("{s}: each side must be 64 to 8192 pixels"));
    }
    Ok((w, h))
}

/// One method of the plots: its name, a results folder and a training log.
pub(crate) struct Method {
    /// The legend text.
    pub label: String,
    /// Its results folder.
    pub results: Option<Results>,
    /// Its training log.
    pub log: Option<TrainingLog>,
}

/// A ground truth given with `--gt`.
pub(crate) struct GroundTruth {
    /// The dataset folder.
    pub path: PathBuf,
    /// The dataset.
    pub dataset: Dataset,
}

impl GroundTruth {
    /// Opens `--gt`: a dataset folder, or its `poses.json`.
    pub fn open(arg: &Path) -> Result<Self> {
        let path = if arg.is_file() {
            arg.parent().map(PathBuf::from).unwrap_or_default()
        } else {
            arg.to_path_buf()
        };
        let dataset = Dataset::open(&path).with_context(|| {
            format!(
                "the ground truth {} is not a dataset folder; pass --gt DATASET",
                path.display()
            )
        })?;
        Ok(Self { path, dataset })
    }
}

/// What `write_plots` writes and how.
pub(crate) struct PlotOptions {
    /// The output folder.
    pub out: PathBuf,
    /// Pixels of each PNG.
    pub size: (u32, u32),
    /// The training curve's x axis.
    pub log_x: TrainingAxis,
}

/// Runs `gucr plot`.
pub fn run(args: &PlotArgs) -> Result<Outcome> {
    let methods = methods(args)?;
    let truth = args.gt.as_deref().map(GroundTruth::open).transpose()?;
    note_mismatched_queries(&methods);
    write_plots(
        &methods,
        truth.as_ref(),
        &PlotOptions {
            out: args.out.clone(),
            size: args.size,
            log_x: args.log_x.into(),
        },
    )
}

/// The methods of the arguments: folders opened, labels and logs paired
/// with them in order.
fn methods(args: &PlotArgs) -> Result<Vec<Method>> {
    let n = args.results.len().max(args.logs.len());
    if !args.results.is_empty() && args.logs.len() > args.results.len() {
        bail!(
            "--log is given {} times for {} results folders: give one log per method, in the order of \
             the folders",
            args.logs.len(),
            args.results.len()
        );
    }
    if args.labels.len() > n {
        bail!(
            "--label is given {} times for {n} methods: give one label per results folder, in order",
            args.labels.len()
        );
    }
    let mut methods = Vec::with_capacity(n);
    for k in 0..n {
        let results = args
            .results
            .get(k)
            .map(|dir| open_results(dir))
            .transpose()?;
        let log = args
            .logs
            .get(k)
            .map(|path| TrainingLog::read(path))
            .transpose()?;
        let named = args
            .results
            .get(k)
            .or(args.logs.get(k))
            .map(PathBuf::as_path);
        let label = args
            .labels
            .get(k)
            .cloned()
            .unwrap_or_else(|| default_label(named, k));
        methods.push(Method {
            label,
            results,
            log,
        });
    }
    Ok(methods)
}

/// A results folder, with a message that says what to pass when it is not one.
fn open_results(dir: &Path) -> Result<Results> {
    if !dir.is_dir() {
        bail!(
            "the results folder {} does not exist: pass the --out folder of a `gucr localise` run",
            dir.display()
        );
    }
    Results::open(dir).with_context(|| format!("cannot read the results folder {}", dir.display()))
}

/// The default legend text: the folder's name (a log's: its folder's).
pub(crate) fn default_label(path: Option<&Path>, k: usize) -> String {
    let name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .filter(|n| !n.is_empty() && n != "." && n != "..")
    };
    path.and_then(|p| {
        if p.is_file() {
            p.parent()
                .and_then(|d| name(&d.canonicalize().unwrap_or_else(|_| d.to_path_buf())))
        } else {
            name(&p.canonicalize().unwrap_or_else(|_| p.to_path_buf()))
        }
    })
    .unwrap_or_else(|| format!("method {}", k + 1))
}

/// Says when folders hold different queries (they are plotted anyway).
fn note_mismatched_queries(methods: &[Method]) {
    let folders: Vec<&Results> = methods.iter().filter_map(|m| m.results.as_ref()).collect();
    let Some((first, rest)) = folders.split_first() else {
        return;
    };
    let names = |r: &Results| -> std::collections::BTreeSet<String> {
        r.records.iter().map(|q| q.name.clone()).collect()
    };
    let reference = names(first);
    for other in rest {
        let theirs = names(other);
        if theirs == reference {
            continue;
        }
        let only_first = reference.difference(&theirs).count();
        let only_other: Vec<&String> = theirs.difference(&reference).collect();
        eprintln!(
            "warning: {} and {} hold different queries ({} only in the first, {} only in the second{}): \
             plotted anyway, each over its own queries",
            first.dir.display(),
            other.dir.display(),
            only_first,
            only_other.len(),
            only_other
                .first()
                .map_or_else(String::new, |n| format!(", e.g. {n:?}"))
        );
    }
}

/// A method's colour: the paper's red, black and blue, then a palette that
/// avoids the green and yellow of ground truth and database.
pub(crate) fn colour(k: usize) -> RGBColor {
    const PALETTE: [RGBColor; 9] = [
        RGBColor(220, 20, 20),
        RGBColor(0, 0, 0),
        RGBColor(20, 60, 220),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
        RGBColor(127, 127, 127),
    ];
    PALETTE[k % PALETTE.len()]
}

fn hex(c: RGBColor) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

/// `(x, y)` points.
type Curve = Vec<(f64, f64)>;

/// A training log's curves: held-out % within 0.5 m, and the loss.
struct TrainingCurves {
    holdout: Curve,
    loss: Curve,
}

/// The curves of one method (`None`: it has no data for them), or why
/// they cannot be drawn.
struct MethodCurves {
    label: String,
    colour: RGBColor,
    pixels: Option<Result<Curve, String>>,
    /// Position, rotation.
    errors: Option<Result<(SortedErrors, SortedErrors), String>>,
    training: Option<Result<TrainingCurves, String>>,
}

/// The curves of `m` (`k`-th method).
fn gather(m: &Method, k: usize, truth: Option<&GroundTruth>, log_x: TrainingAxis) -> MethodCurves {
    let pixels = m
        .results
        .as_ref()
        .map(|r| curves::pixel_curve(r).map_err(|e| e.to_string()));
    let errors = m.results.as_ref().map(|r| {
        let errors = match truth {
            Some(t) => PoseErrors::against(r, |name| {
                t.dataset
                    .index_of(name)
                    .map(|i| t.dataset.frames()[i].camera_from_world)
            })
            .map_err(|e| {
                format!(
                    "{e} ({}): pass the dataset the queries came from",
                    t.path.display()
                )
            }),
            None => PoseErrors::recorded(r).map_err(|e| e.to_string()),
        };
        errors.map(|e| {
            (
                curves::sorted_errors(&e.position_m),
                curves::sorted_errors(&e.rotation_deg),
            )
        })
    });
    let training = m.log.as_ref().map(|log| {
        let holdout = curves::training_curve(log, log_x, HOLDOUT_PCT_WITHIN_0_5M)
            .map_err(|e| e.to_string())?;
        let loss = curves::training_curve(log, log_x, TRAIN_LOSS).map_err(|e| e.to_string())?;
        Ok(TrainingCurves { holdout, loss })
    });
    MethodCurves {
        label: m.label.clone(),
        colour: colour(k),
        pixels,
        errors,
        training,
    }
}

/// The plot files.
const PIXELS_PNG: &str = "pixels_within.png";
const POSITION_PNG: &str = "position_errors.png";
const ROTATION_PNG: &str = "rotation_errors.png";
const TRAINING_PNG: &str = "training.png";
const CURVES_JSON: &str = "curves.json";

/// Writes the plots of `methods` into `opts.out`; prints what was written
/// and what was left out. `PartialFailure` when a plot could not be drawn.
pub(crate) fn write_plots(
    methods: &[Method],
    truth: Option<&GroundTruth>,
    opts: &PlotOptions,
) -> Result<Outcome> {
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create the plot folder {}", opts.out.display()))?;
    let all: Vec<MethodCurves> = methods
        .iter()
        .enumerate()
        .map(|(k, m)| gather(m, k, truth, opts.log_x))
        .collect();
    let mut missing = 0;
    let mut done = |name: &str, drawn: Result<bool>| -> Result<()> {
        let path = opts.out.join(name);
        if drawn? {
            println!("wrote {}", path.display());
        } else {
            missing += 1;
            if path.exists() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove the older {}", path.display()))?;
            }
        }
        Ok(())
    };
    if methods.iter().any(|m| m.results.is_some()) {
        done(
            PIXELS_PNG,
            pixels_plot(&all, &opts.out.join(PIXELS_PNG), opts.size),
        )?;
        for (name, rotation) in [(POSITION_PNG, false), (ROTATION_PNG, true)] {
            done(
                name,
                errors_plot(&all, &opts.out.join(name), opts.size, rotation),
            )?;
        }
    }
    if methods.iter().any(|m| m.log.is_some()) {
        done(
            TRAINING_PNG,
            training_plot(&all, &opts.out.join(TRAINING_PNG), opts),
        )?;
    }
    let json_path = opts.out.join(CURVES_JSON);
    let text = serde_json::to_string_pretty(&curves_json(methods, &all, truth, opts))?;
    write_atomic(&json_path, text.as_bytes())?;
    println!("wrote {}", json_path.display());
    Ok(if missing > 0 {
        Outcome::PartialFailure
    } else {
        Outcome::Success
    })
}

/// The series of the methods that have a curve; a warning for each that
/// has none (with `what` the plot's name), an error line when none has.
fn series_or_report<T>(
    all: &[MethodCurves],
    file: &Path,
    pick: impl Fn(&MethodCurves) -> Option<&Result<T, String>>,
    mut make: impl FnMut(&MethodCurves, &T) -> Series,
) -> Option<Vec<Series>> {
    let mut series = Vec::new();
    let mut reasons = Vec::new();
    for m in all {
        match pick(m) {
            Some(Ok(v)) => series.push(make(m, v)),
            Some(Err(reason)) => reasons.push(format!("{}: {reason}", m.label)),
            None => {}
        }
    }
    if series.is_empty() {
        eprintln!(
            "error: {} not written: {}",
            file.display(),
            reasons.join("; ")
        );
        return None;
    }
    for r in reasons {
        eprintln!("warning: {} leaves out {r}", file.display());
    }
    Some(series)
}

/// `pixels_within.png` (Figure 4a); `false` when no method has the curve.
fn pixels_plot(all: &[MethodCurves], path: &Path, size: (u32, u32)) -> Result<bool> {
    let Some(series) = series_or_report(
        all,
        path,
        |m| m.pixels.as_ref(),
        |m, points| Series {
            label: m.label.clone(),
            colour: m.colour,
            points: points.clone(),
            dots: false,
        },
    ) else {
        return Ok(false);
    };
    let chart = Chart {
        title: "Predicted scene coordinates within a distance of the truth".into(),
        x_desc: "distance (m)".into(),
        y_desc: "% of pixels".into(),
        x: 0.0..5.0,
        y: 0.0..100.0,
        y_scale: YScale::Linear,
        legend: plotters::chart::SeriesLabelPosition::LowerRight,
        empty_note: None,
    };
    write_chart(path, size, &chart, &series)?;
    Ok(true)
}

/// `position_errors.png` or `rotation_errors.png` (Figures 4c, 4d).
fn errors_plot(
    all: &[MethodCurves],
    path: &Path,
    size: (u32, u32),
    rotation: bool,
) -> Result<bool> {
    let pick_sorted = |e: &(SortedErrors, SortedErrors)| -> SortedErrors {
        if rotation { e.1.clone() } else { e.0.clone() }
    };
    let Some(series) = series_or_report(
        all,
        path,
        |m| m.errors.as_ref(),
        |m, e| {
            let s = pick_sorted(e);
            let failed = if s.n_failed > 0 {
                format!(" ({} of {} failed)", s.n_failed, s.n)
            } else {
                String::new()
            };
            Series {
                label: format!("{}{failed}", m.label),
                colour: m.colour,
                points: s.points,
                dots: false,
            }
        },
    ) else {
        return Ok(false);
    };
    let n = all
        .iter()
        .filter_map(|m| m.errors.as_ref()?.as_ref().ok())
        .map(|e| pick_sorted(e).n)
        .max()
        .unwrap_or(1);
    let (title, y_desc, fallback) = if rotation {
        (
            "Sorted rotation errors",
            "rotation error (deg, log scale)",
            0.01..10.0,
        )
    } else {
        (
            "Sorted position errors",
            "position error (m, log scale)",
            0.01..10.0,
        )
    };
    let chart = Chart {
        title: title.into(),
        x_desc: "queries, sorted by error (failures off the right end)".into(),
        y_desc: y_desc.into(),
        x: 0.0..n.max(1) as f64,
        y: log_range(
            series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
            fallback,
        ),
        y_scale: YScale::Log,
        legend: plotters::chart::SeriesLabelPosition::UpperLeft,
        empty_note: None,
    };
    write_chart(path, size, &chart, &series)?;
    Ok(true)
}

/// `training.png` (Figure 4b): held-out % within 0.5 m, and the loss.
fn training_plot(all: &[MethodCurves], path: &Path, opts: &PlotOptions) -> Result<bool> {
    let Some(holdout) = series_or_report(
        all,
        path,
        |m| m.training.as_ref(),
        |m, t| Series {
            label: m.label.clone(),
            colour: m.colour,
            points: t.holdout.clone(),
            dots: true,
        },
    ) else {
        return Ok(false);
    };
    let loss: Vec<Series> = all
        .iter()
        .filter_map(|m| {
            let t = m.training.as_ref()?.as_ref().ok()?;
            Some(Series {
                label: m.label.clone(),
                colour: m.colour,
                points: t.loss.clone(),
                dots: true,
            })
        })
        .collect();
    let x = zero_to_max(
        loss.iter()
            .chain(&holdout)
            .flat_map(|s| s.points.iter().map(|p| p.0)),
    );
    let holdout: Vec<Series> = holdout
        .into_iter()
        .filter(|s| !s.points.is_empty())
        .collect();
    let left = Chart {
        title: "Held-out pixels within 0.5 m".into(),
        x_desc: opts.log_x.caption().into(),
        y_desc: "% of pixels".into(),
        x: x.clone(),
        y: zero_to_max(holdout.iter().flat_map(|s| s.points.iter().map(|p| p.1))),
        y_scale: YScale::Linear,
        legend: plotters::chart::SeriesLabelPosition::LowerRight,
        empty_note: Some("no held-out figures in the logs".into()),
    };
    let right = Chart {
        title: "Training loss".into(),
        x_desc: opts.log_x.caption().into(),
        y_desc: "loss (log scale)".into(),
        x,
        y: log_range(
            loss.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
            0.1..10.0,
        ),
        y_scale: YScale::Log,
        legend: plotters::chart::SeriesLabelPosition::UpperRight,
        empty_note: Some("no loss in the logs".into()),
    };
    write_panels(path, opts.size, &[(&left, &holdout), (&right, &loss)])?;
    Ok(true)
}

/// `curves.json`: every plotted series, per method.
fn curves_json(
    methods: &[Method],
    all: &[MethodCurves],
    truth: Option<&GroundTruth>,
    opts: &PlotOptions,
) -> Value {
    let points = |p: &[(f64, f64)]| -> Value { p.iter().map(|&(x, y)| json!([x, y])).collect() };
    let or_reason = |r: Option<Value>, e: Option<&String>| match (r, e) {
        (Some(v), _) => v,
        (None, Some(e)) => json!({ "missing": e }),
        (None, None) => Value::Null,
    };
    let sorted =
        |s: &SortedErrors| json!({ "n": s.n, "n_failed": s.n_failed, "sorted": points(&s.points) });
    let per_method: Vec<Value> = methods
        .iter()
        .zip(all)
        .map(|(m, c)| {
            let pixels = c.pixels.as_ref();
            let errors = c.errors.as_ref();
            let training = c.training.as_ref();
            json!({
                "label": c.label,
                "colour": hex(c.colour),
                "results": m.results.as_ref().map(|r| r.dir.display().to_string()),
                "log": m.log.as_ref().map(|l| l.path.display().to_string()),
                "pixels_within": or_reason(
                    pixels.and_then(|p| p.as_ref().ok()).map(|p| points(p)),
                    pixels.and_then(|p| p.as_ref().err()),
                ),
                "position_errors": or_reason(
                    errors.and_then(|e| e.as_ref().ok()).map(|e| sorted(&e.0)),
                    errors.and_then(|e| e.as_ref().err()),
                ),
                "rotation_errors": or_reason(
                    errors.and_then(|e| e.as_ref().ok()).map(|e| sorted(&e.1)),
                    errors.and_then(|e| e.as_ref().err()),
                ),
                "training": or_reason(
                    training.and_then(|t| t.as_ref().ok()).map(|t| json!({
                        HOLDOUT_PCT_WITHIN_0_5M: points(&t.holdout),
                        TRAIN_LOSS: points(&t.loss),
                    })),
                    training.and_then(|t| t.as_ref().err()),
                ),
            })
        })
        .collect();
    json!({
        "ground_truth": truth.map(|t| t.path.display().to_string()),
        "training_x": opts.log_x.column(),
        "pixels_within_x": "distance_m",
        "methods": per_method,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_say_the_form() {
        assert_eq!(
            parse_size("800x600"),
            Ok(DEFAULT_SIZE),
            "the --size default"
        );
        assert_eq!(parse_size("1024X768"), Ok((1024, 768)));
        assert!(parse_size("800").unwrap_err().contains("WIDTHxHEIGHT"));
        assert!(parse_size("10x10").unwrap_err().contains("64 to 8192"));
    }

    #[test]
    fn the_first_colours_are_the_papers() {
        assert_eq!(hex(colour(0)), "#dc1414");
        assert_eq!(hex(colour(1)), "#000000");
        assert_eq!(hex(colour(2)), "#143cdc");
        assert_eq!(colour(9), colour(0));
    }
}
