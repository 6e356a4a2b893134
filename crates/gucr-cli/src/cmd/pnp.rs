//! `gucr pnp`: absolute pose from correspondences stored in `.npy` files.
//!
//! Reads bearings (or pixels and a camera) and world points, runs
//! [`estimate_absolute_pose`] `--repeat` times in-process and prints one JSON
//! object: the pose (`camera_from_world`), the camera centre, the support,
//! the quality figures, the options used and the timing (median over the
//! repeats of unprojection + estimation; reading the files is excluded).

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use gucr_core::Camera;
use gucr_core::pose::{
    AbsolutePoseOptions, AbsolutePoseResult, MinimalSolver, RansacOptions, RefineOptions, Residual,
    estimate_absolute_pose,
};
use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use gucr_core::npy;

/// Arguments of `gucr pnp`.
#[derive(Debug, Args)]
#[expect(
    clippy::struct_excessive_bools,
    reason = "each bool is one on/off command-line flag, as clap derives them"
)]
#[command(group(
    clap::ArgGroup::new("observations").required(true).args(["bearings", "pixels"])
))]
pub struct PnpArgs {
    /// Bearing vectors in the camera frame, `.npy` of shape (N, 3), float32 or
    /// float64 (x right, y down, z forward; normalised here).
    #[arg(long, value_name = "B.npy")]
    pub bearings: Option<PathBuf>,
    /// Pixel positions, `.npy` of shape (N, 2) (continuous coordinates: the
    /// centre of pixel (col, row) is (col + 0.5, row + 0.5)); needs --camera.
    #[arg(long, value_name = "P.npy", requires = "camera")]
    pub pixels: Option<PathBuf>,
    /// Camera model as JSON, e.g. {"model": "pinhole", "width": 640,
    /// "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240} or
    /// {"model": "equirectangular", "width": 4096, "height": 2048}.
    #[arg(long, value_name = "camera.json", requires = "pixels")]
    pub camera: Option<PathBuf>,
    /// World points, `.npy` of shape (N, 3), one per observation.
    #[arg(long, value_name = "X.npy")]
    pub points: PathBuf,
    /// RANSAC iterations at most (exactly this many with --no-adaptive).
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    /// RANSAC iterations at least, in adaptive mode.
    #[arg(long, default_value_t = 0)]
    pub min_iterations: usize,
    /// Inlier threshold on the angle between bearing and point, degrees.
    #[arg(long, default_value_t = 0.22)]
    pub threshold_deg: f64,
    /// Minimal solver run on each sample.
    #[arg(long, value_enum, default_value_t = SolverArg::P3p)]
    pub solver: SolverArg,
    /// Stop once --confidence is reached (the default).
    #[arg(long, overrides_with = "no_adaptive")]
    pub adaptive: bool,
    /// Run exactly --iterations iterations (the paper's setting).
    #[arg(long, overrides_with = "adaptive")]
    pub no_adaptive: bool,
    /// Confidence of having drawn an all-inlier sample, for adaptive stopping.
    #[arg(long, default_value_t = 0.9999)]
    pub confidence: f64,
    /// Turn off local optimisation of new best models.
    #[arg(long)]
    pub no_lo: bool,
    /// Turn off the final Levenberg-Marquardt refinement.
    #[arg(long)]
    pub no_refine: bool,
    /// Scale of the refinement's Cauchy loss, degrees [default: the engine's].
    #[arg(long)]
    pub loss_scale_deg: Option<f64>,
    /// What the final refinement minimises: `auto` is the pixel reprojection
    /// error for --pixels on a pinhole camera (the maximum-likelihood cost for
    /// pixel noise) and the angle otherwise; `pixel` needs a pinhole --camera.
    #[arg(long, value_enum, default_value_t = ResidualArg::Auto)]
    pub residual: ResidualArg,
    /// Fewest inliers accepted [default: the engine's].
    #[arg(long)]
    pub min_inliers: Option<usize>,
    /// Seed of the sampling (equal seeds give equal poses).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads [default: all cores]; 1 is the same as --no-parallel.
    #[arg(long, conflicts_with = "no_parallel")]
    pub threads: Option<usize>,
    /// Run RANSAC on the calling thread only.
    #[arg(long)]
    pub no_parallel: bool,
    /// Time the estimation this many times in-process and report the median.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Also write the inlier mask as a `.npy` of N booleans.
    #[arg(long, value_name = "MASK.npy")]
    pub inliers_out: Option<PathBuf>,
    /// Also write each correspondence's angular error under the final pose,
    /// degrees, as a `.npy` of N float64 (180 for points at the camera centre).
    #[arg(long, value_name = "ERR.npy")]
    pub errors_out: Option<PathBuf>,
}

/// The minimal solvers offered on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// Lambda Twist P3P on 3 points.
    P3p,
    /// EPnP on 4 points.
    Epnp4,
    /// EPnP on 5 points.
    Epnp5,
    /// EPnP on 6 points (the paper's).
    Epnp6,
}

impl From<SolverArg> for MinimalSolver {
    fn from(s: SolverArg) -> Self {
        match s {
            SolverArg::P3p => Self::P3p,
            SolverArg::Epnp4 => Self::Epnp { sample_size: 4 },
            SolverArg::Epnp5 => Self::Epnp { sample_size: 5 },
            SolverArg::Epnp6 => Self::Epnp { sample_size: 6 },
        }
    }
}

/// The refinement residuals offered on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ResidualArg {
    /// Pixel error for pinhole pixel input, angle otherwise.
    Auto,
    /// Tangent-plane angle at each bearing.
    Angular,
    /// Pixel reprojection error of the pinhole --camera.
    Pixel,
}

/// Where the observations come from.
enum Observations {
    Bearings(Vec<Vector3<f64>>),
    Pixels(Camera, Vec<Vector2<f64>>),
}

impl Observations {
    fn len(&self) -> usize {
        match self {
            Self::Bearings(b) => b.len(),
            Self::Pixels(_, p) => p.len(),
        }
    }

    /// The refinement residual `choice` gives for these observations.
    fn residual(&self, choice: ResidualArg) -> Result<Residual> {
        let pinhole = match self {
            Self::Pixels(camera @ Camera::Pinhole { .. }, _) => {
                Some(Residual::for_pixels_of(camera))
            }
            _ => None,
        };
        Ok(match (choice, pinhole) {
            (ResidualArg::Angular, _) | (ResidualArg::Auto, None) => Residual::Angular,
            (ResidualArg::Auto | ResidualArg::Pixel, Some(r)) => r,
            (ResidualArg::Pixel, None) => bail!(
                "--residual pixel needs --pixels with a pinhole --camera; bearings and \
                 equirectangular pixels are refined on the angle (--residual angular)"
            ),
        })
    }

    /// Unit bearings (unprojecting pixels through the camera).
    fn bearings(&self) -> Vec<Vector3<f64>> {
        match self {
            Self::Bearings(b) => b.iter().map(Vector3::normalize).collect(),
            Self::Pixels(camera, p) => camera.bearings_from_pixels(p),
        }
    }
}

/// Timing of the in-process repeats.
#[derive(Debug, Serialize)]
struct Timing {
    /// What the clock covers.
    measured: &'static str,
    repeats: usize,
    median_secs: f64,
    min_secs: f64,
    max_secs: f64,
    all_secs: Vec<f64>,
}

/// The printed report.
#[derive(Debug, Serialize)]
struct Report<'a> {
    /// `camera_from_world`: `{quaternion_wxyz, translation}`.
    pose: &'a gucr_core::Pose,
    camera_centre_in_world: [f64; 3],
    num_correspondences: usize,
    num_inliers: usize,
    iterations: usize,
    refine_iterations: usize,
    quality: &'a gucr_core::pose::Quality,
    options: &'a AbsolutePoseOptions,
    threads: usize,
    input: Input,
    timing: Timing,
}

/// Which files were read.
#[derive(Debug, Serialize)]
struct Input {
    observations: String,
    kind: &'static str,
    points: String,
    camera: Option<Camera>,
}

/// Runs `gucr pnp`.
pub fn run(args: &PnpArgs) -> Result<()> {
    let mut options = options_from(args)?;
    let observations = read_observations(args)?;
    options.refine.residual = observations.residual(args.residual)?;
    let points = read_points(&args.points)?;
    let obs_path = args
        .bearings
        .as_deref()
        .or(args.pixels.as_deref())
        .unwrap_or(Path::new("?"));
    if observations.len() != points.len() {
        bail!(
            "{} has {} rows but {} has {}: both must hold one row per correspondence",
            obs_path.display(),
            observations.len(),
            args.points.display(),
            points.len()
        );
    }
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }

    let threads = match (args.no_parallel, args.threads) {
        (true, _) | (false, Some(1)) => 1,
        (false, Some(0)) => bail!("--threads must be at least 1"),
        (false, Some(n)) => n,
        (false, None) => rayon::current_num_threads(),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;

    let mut times = Vec::with_capacity(args.repeat);
    let mut first: Option<AbsolutePoseResult> = None;
    for _ in 0..args.repeat {
        let (result, secs) = pool.install(|| {
            let start = Instant::now();
            let bearings = observations.bearings();
            let result = estimate_absolute_pose(&bearings, &points, &options);
            (result, start.elapsed().as_secs_f64())
        });
        let result = result.with_context(|| {
            format!(
                "pose estimation failed on {} and {}",
                obs_path.display(),
                args.points.display()
            )
        })?;
        times.push(secs);
        first.get_or_insert(result);
    }
    let Some(result) = first else {
        bail!("--repeat must be at least 1");
    };

    if let Some(out) = &args.inliers_out {
        npy::write(
            out,
            &[result.inliers.len()],
            npy::Data::Bool(&result.inliers),
        )?;
    }
    if let Some(out) = &args.errors_out {
        let errors = angular_errors_deg(&result.pose, &observations.bearings(), &points);
        npy::write(out, &[errors.len()], npy::Data::F64(&errors))?;
    }

    let centre = result.pose.centre_in_world();
    let report = Report {
        pose: &result.pose,
        camera_centre_in_world: [centre.x, centre.y, centre.z],
        num_correspondences: points.len(),
        num_inliers: result.num_inliers,
        iterations: result.iterations,
        refine_iterations: result.refine_iterations,
        quality: &result.quality,
        options: &options,
        threads,
        input: Input {
            observations: obs_path.display().to_string(),
            kind: match observations {
                Observations::Bearings(_) => "bearings",
                Observations::Pixels(..) => "pixels",
            },
            points: args.points.display().to_string(),
            camera: match observations {
                Observations::Bearings(_) => None,
                Observations::Pixels(camera, _) => Some(camera),
            },
        },
        timing: timing(times),
    };
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// Builds the engine's options from the flags, starting from its defaults.
fn options_from(args: &PnpArgs) -> Result<AbsolutePoseOptions> {
    let defaults = AbsolutePoseOptions::default();
    let ransac = RansacOptions {
        max_iterations: args.iterations,
        min_iterations: args.min_iterations,
        threshold_deg: args.threshold_deg,
        solver: args.solver.into(),
        adaptive: !args.no_adaptive,
        confidence: args.confidence,
        local_optimisation: !args.no_lo,
        seed: args.seed,
        parallel: !(args.no_parallel || args.threads == Some(1)),
        min_inliers: args.min_inliers.unwrap_or(defaults.ransac.min_inliers),
    };
    let refine = RefineOptions {
        enabled: !args.no_refine,
        loss_scale_deg: args
            .loss_scale_deg
            .unwrap_or(defaults.refine.loss_scale_deg),
        ..defaults.refine
    };
    let options = AbsolutePoseOptions { ransac, refine };
    options
        .ransac
        .validate()
        .context("invalid RANSAC flags (see gucr pnp --help)")?;
    if !(options.refine.loss_scale_deg.is_finite() && options.refine.loss_scale_deg > 0.0) {
        bail!(
            "--loss-scale-deg must be a positive number of degrees, got {}",
            options.refine.loss_scale_deg
        );
    }
    Ok(options)
}

fn read_observations(args: &PnpArgs) -> Result<Observations> {
    if let Some(path) = &args.bearings {
        let rows = npy::read_rows::<3>(path)?;
        check_finite(path, &rows)?;
        if let Some(i) = rows
            .iter()
            .position(|r| r.iter().map(|x| x * x).sum::<f64>() <= f64::MIN_POSITIVE)
        {
            bail!(
                "{}: row {i} is a zero-length bearing; every bearing needs a direction",
                path.display()
            );
        }
        return Ok(Observations::Bearings(
            rows.iter().map(|r| Vector3::from(*r)).collect(),
        ));
    }
    let (Some(path), Some(camera_path)) = (&args.pixels, &args.camera) else {
        bail!("give --bearings B.npy, or --pixels P.npy with --camera camera.json");
    };
    let camera = read_camera(camera_path)?;
    let rows = npy::read_rows::<2>(path)?;
    check_finite(path, &rows)?;
    Ok(Observations::Pixels(
        camera,
        rows.iter().map(|r| Vector2::from(*r)).collect(),
    ))
}

fn read_points(path: &Path) -> Result<Vec<Vector3<f64>>> {
    let rows = npy::read_rows::<3>(path)?;
    check_finite(path, &rows)?;
    Ok(rows.iter().map(|r| Vector3::from(*r)).collect())
}

fn read_camera(path: &Path) -> Result<Camera> {
    let text = fs::read_to_string(path).with_context(|| {
        format!(
            "{}: cannot read the camera file; check the path",
            path.display()
        )
    })?;
    let camera: Camera = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a camera description; write e.g. {{\"model\": \"pinhole\", \"width\": 640, \"height\": 480, \
             \"fx\": 500, \"fy\": 500, \"cx\": 320, \"cy\": 240}} or {{\"model\": \"equirectangular\", \
             \"width\": 4096, \"height\": 2048}}",
            path.display()
        )
    })?;
    camera
        .validate()
        .with_context(|| format!("{}: unusable camera", path.display()))?;
    Ok(camera)
}

fn check_finite<const C: usize>(path: &Path, rows: &[[f64; C]]) -> Result<()> {
    if let Some(i) = rows.iter().position(|r| r.iter().any(|x| !x.is_finite())) {
        bail!(
            "{}: row {i} holds NaN or infinity ({:?}); drop or fix non-finite rows before saving",
            path.display(),
            rows[i]
        );
    }
    Ok(())
}

/// Angle between each bearing and the direction to its point under `pose`, degrees.
fn angular_errors_deg(
    pose: &gucr_core::Pose,
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
) -> Vec<f64> {
    bearings
        .iter()
        .zip(points)
        .map(|(b, x)| {
            let d = pose.rotation * x + pose.translation;
            let norm = d.norm();
            if norm <= f64::MIN_POSITIVE {
                180.0
            } else {
                // atan2 of |b x d| and b.d is accurate at small angles, unlike acos.
                b.cross(&d).norm().atan2(b.dot(&d)).to_degrees()
            }
        })
        .collect()
}

fn timing(mut times: Vec<f64>) -> Timing {
    let all = times.clone();
    times.sort_by(f64::total_cmp);
    let n = times.len();
    let median = if n % 2 == 1 {
        times[n / 2]
    } else {
        0.5 * (times[n / 2 - 1] + times[n / 2])
    };
    Timing {
        measured: "unprojection + estimate_absolute_pose, file I/O excluded",
        repeats: n,
        median_secs: median,
        min_secs: times[0],
        max_secs: times[n - 1],
        all_secs: all,
    }
}
