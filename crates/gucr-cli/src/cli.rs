//! Argument definitions. Each subcommand's flags are defined once, here; help
//! text comes from the doc comments.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// gucr: semantic re-localisation of 360° panoramas by globally unique
/// instance coordinate regression.
#[derive(Debug, Parser)]
#[command(
    name = "gucr",
    version,
    about,
    long_about = None,
    after_help = "Exit status: 0 done, 1 error (the message names the file and the fix), 2 usage error \
                  (an unknown flag, a missing argument), 3 some queries or items of a batch failed \
                  (each one's reason is in the results; the others are done)."
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print version and build information.
    Version,
    /// Inspect map files (`.gmap`).
    Map(MapArgs),
    /// Estimate a camera pose (camera_from_world) from bearings or pixels and
    /// world points stored in .npy files; prints JSON.
    Pnp(Box<crate::cmd::pnp::PnpArgs>),
    /// Localise every query of a folder against a map (writes poses.jsonl,
    /// poses.tum, metrics.json, points.ply), or one image (prints its pose).
    Localise(LocaliseArgs),
    /// Recompute metrics.json and the summary table of a results folder
    /// from its poses.jsonl and a ground truth.
    Eval(crate::cmd::eval::EvalArgs),
    /// Draw the paper's plots (PNG) from results folders, one curve per
    /// method: pixels within a distance, sorted position and rotation
    /// errors, and with --log the training curve.
    Plot(crate::cmd::plot::PlotArgs),
    /// Generate a SceneCity-like synthetic city: a database and four query
    /// sets (track, missing, othercam, yaw) as dataset folders.
    Synth(crate::cmd::synth::SynthArgs),
    /// Write a dataset folder as an OpenSfM or COLMAP reconstruction with
    /// its images, label PNGs and label table.
    Export(crate::cmd::export::ExportArgs),
    /// Import an OpenSfM or COLMAP reconstruction with label PNGs as a
    /// dataset folder: points labelled by voting, targets by projection.
    Import(crate::cmd::import::ImportArgs),
    /// Label images: convert colour-coded labels (CamVid, Cityscapes, a
    /// palette JSON) to gucr's 16-bit id PNGs and label table.
    Labels(crate::cmd::labels::LabelsArgs),
    /// Dataset folders: split one into a database and a query set.
    Dataset(crate::cmd::dataset::DatasetArgs),
    /// Derive building instances from class labels: cluster the class's
    /// points in 3D (with a terrace rule), label each image's pixels with
    /// the nearest projected instance, and write a new dataset with the new
    /// targets.
    Instances(crate::cmd::instances::InstancesArgs),
    /// Structure from motion on a folder of frames (equirectangular or
    /// pinhole) with COLMAP: runs `python -m gucr.sfm` (pycolmap) and writes
    /// a model that `gucr import` reads.
    Sfm(crate::cmd::sfm::SfmArgs),
    /// Write a copy of a dataset whose training targets (its depth) are ray
    /// cast from a cuboid map's cuboids instead of the point cloud: the
    /// paper's approximate maps.
    Targets(crate::cmd::targets::TargetsArgs),
    /// Show a map and localisation results: a desktop window, or with
    /// `--screenshot out.png` an off-screen render (no display needed).
    View(crate::cmd::view::ViewArgs),
}

/// `gucr map`: map files.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// What to do with maps.
    #[command(subcommand)]
    pub command: MapCommand,
}

/// The `gucr map` subcommands.
#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Build a map from a dataset folder: per-instance whitening statistics
    /// from its labelled point cloud, building-aligned cuboids, the camera and
    /// the label table, written as one checksummed `.gmap` file.
    Build {
        /// The dataset folder (e.g. `D/database` from `gucr synth`).
        dataset: PathBuf,
        /// Where to write the map.
        #[arg(long)]
        out: PathBuf,
        /// An approximate map (the paper's cuboid maps): the statistics and,
        /// later, the training targets come from the fitted cuboids instead
        /// of the point cloud.
        #[arg(long)]
        cuboids: bool,
        /// Leave the point cloud out of the file (smaller; the viewer then
        /// shows the cuboids only).
        #[arg(long)]
        no_points: bool,
        /// Floor on each instance's standard deviation along any axis, metres
        /// (keeps the whitening of flat facades well conditioned).
        #[arg(long, default_value_t = 0.05)]
        min_std_m: f64,
        /// Replace an existing output file.
        #[arg(long)]
        overwrite: bool,
    },
    /// Put a trained network into a map: writes a copy of MAP with the ONNX
    /// model and its contract (after loading the model with ONNX Runtime and
    /// checking it against the contract and the map's label table).
    AddNetwork {
        /// The map file.
        map: PathBuf,
        /// The exported network (`.onnx`).
        #[arg(long)]
        onnx: PathBuf,
        /// Its contract (JSON, see docs/network.md).
        #[arg(long)]
        contract: PathBuf,
        /// Where to write the map with the network.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing output file.
        #[arg(long)]
        overwrite: bool,
    },
    /// Print a map's RANSAC defaults (which `gucr localise` starts from), or
    /// write a copy of the map with some of them changed.
    Ransac {
        /// The map file.
        map: PathBuf,
        /// Inlier threshold on the angular error, degrees.
        #[arg(long)]
        threshold_deg: Option<f64>,
        /// Iterations at most.
        #[arg(long)]
        max_iterations: Option<usize>,
        /// Fewest inliers for a pose to count as localised.
        #[arg(long)]
        min_inliers: Option<usize>,
        /// Minimal solver of each RANSAC sample: Lambda Twist P3P (gucr's
        /// default) or EPnP on 4, 5 or 6 points (epnp6 is the paper's).
        #[arg(long, value_enum)]
        solver: Option<crate::cmd::pnp::SolverArg>,
        /// Default pose refinement after RANSAC: `labels` (align the predicted
        /// building boundaries with the map's cuboids, default options) or
        /// `none`.
        #[arg(long, value_enum)]
        refine: Option<crate::cmd::RefineArg>,
        /// Where to write the changed map (needed with any change).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing output file.
        #[arg(long)]
        overwrite: bool,
    },
    /// Check a .gmap file and print what it holds.
    ///
    /// Prints the camera, network input, labels, instances, points, cuboids,
    /// network, RANSAC defaults, provenance and every section with its
    /// offset, size and checksum. Every checksum is verified first.
    Info {
        /// The map file.
        file: PathBuf,
        /// Print JSON (one object) instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// `gucr localise`: batch localisation.
#[derive(Debug, Args)]
#[allow(clippy::struct_excessive_bools)] // command-line switches, each independent
pub struct LocaliseArgs {
    /// The map (`.gmap`, from `gucr map build`).
    #[arg(long)]
    pub map: PathBuf,
    /// The queries: one PNG/JPEG image (its pose is printed), a dataset folder (its images; its poses are the ground
    /// truth, its depth gives scene-coordinate metrics), or a folder of PNG
    /// or JPEG images of the map's camera. With `--oracle`: a dataset folder
    /// with labels and depth.
    pub queries: PathBuf,
    /// Ground truth for the metrics: a dataset folder whose frames are
    /// matched to the queries by name (default: the queries' own dataset).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Network sessions, each on its own thread (0 or 1: one). Decoding
    /// and pose estimation run on other threads, overlapping inference.
    #[arg(long, default_value_t = 0)]
    pub networks: usize,
    /// ONNX Runtime threads inside each session (0: the cores divided among
    /// the sessions).
    #[arg(long, default_value_t = 0)]
    pub intra_threads: usize,
    /// Let ONNX Runtime's threads spin between operators instead of
    /// sleeping: can shave inference latency where nothing else needs the
    /// cores, but takes them from decoding and RANSAC (off by default).
    #[arg(long)]
    pub ort_spin: bool,
    /// Niceness of the decoding and pose threads (Linux; 0: the process's
    /// own priority). The network is the pipeline's slowest stage and its
    /// threads meet at every operator, so a helper that preempts one stalls
    /// both; at a lower priority the helpers run in the network's gaps.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub helper_nice: i32,
    /// Keep only pixels whose label probability is at least this (default:
    /// all pixels).
    #[arg(long)]
    pub min_probability: Option<f32>,
    /// A mask of the query frames (grey PNG of any size over the whole
    /// frame, 0 = masked: the ego vehicle, a mount): masked pixels give no
    /// correspondence and are not scored. Default: the mask of the query
    /// dataset (or of --gt), when its dataset.json lists one.
    #[arg(long, conflicts_with_all = ["no_mask", "oracle"])]
    pub mask: Option<PathBuf>,
    /// Use no mask, not even the dataset's.
    #[arg(long)]
    pub no_mask: bool,
    /// Output folder for poses.jsonl, poses.tum, metrics.json, points.ply
    /// and run.json (default for a folder of queries: gucr-<queries>-<map>
    /// in the current directory, beside the queries when it lies inside
    /// them; a single image prints its pose instead). A fresh run replaces
    /// an older one in an explicit --out.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an older run in the default output folder (without it, and
    /// without --resume, the default folder is never overwritten).
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
    /// The cumulative cloud of predicted scene coordinates (PLY with
    /// colour, label, query and error_m per point); default OUT/points.ply,
    /// `none` for no cloud.
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Write no point cloud.
    #[arg(long, conflicts_with = "points")]
    pub no_points: bool,
    /// At most this many points per query in the cloud and the MCAP log
    /// (evenly spaced over its instance pixels).
    #[arg(long, default_value_t = 5000)]
    pub points_per_query: usize,
    /// Also write an MCAP log (Foxglove schemas, protobuf): poses, camera
    /// transform, point cloud and image per query.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Continue an interrupted batch in OUT: skip the queries already done
    /// (refused when the map, queries or options differ).
    #[arg(long)]
    pub resume: bool,
    /// Single image: print the pose as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Use the queries' ground truth instead of a network (with the noise
    /// below): checks the map, unwhitening and pose engine end to end.
    #[arg(long)]
    pub oracle: bool,
    /// Oracle: RMS 3D error added to each scene coordinate, metres.
    #[arg(long, default_value_t = 0.0)]
    pub noise_m: f64,
    /// Oracle: fraction of instance pixels given another instance's label.
    #[arg(long, default_value_t = 0.0)]
    pub label_error: f64,
    /// Oracle: RMS of a 3D shift drawn per building and query and added to
    /// all its coordinates, metres (the correlated part of a network's
    /// error, e.g. 0.6 beside --noise-m 1.5).
    #[arg(long, default_value_t = 0.0)]
    pub shift_m: f64,
    /// Oracle: predictions at 1/S of the queries' resolution, as a network
    /// of output stride S gives them (4 for the default map): each output
    /// pixel takes its S x S block's most frequent label and that label's
    /// mean coordinate.
    #[arg(long, default_value_t = 1)]
    pub output_stride: u32,
    /// Pose refinement after RANSAC (default: the map's, see `gucr map
    /// ransac --refine`): `labels` aligns the predicted building boundaries
    /// with the map's cuboids seen from the pose; `none` keeps RANSAC's pose.
    #[arg(long, value_enum)]
    pub refine: Option<crate::cmd::RefineArg>,
    /// Seed of RANSAC and of the oracle's noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// What the paper describes (whatever the map says): RANSAC with EPnP on
    /// 6-point samples, exactly 1000 iterations, inliers under 0.22 degrees,
    /// no local optimisation, and no Levenberg-Marquardt refinement (the pose
    /// is the EPnP refit on all inliers of the best model). gucr's defaults
    /// add P3P sampling, adaptive stopping, local optimisation and LM, and are
    /// more accurate.
    #[arg(long, conflicts_with_all = ["threshold_deg", "max_iterations", "solver"])]
    pub paper: bool,
    /// Minimal solver of each RANSAC sample (default: the map's, P3P):
    /// Lambda Twist P3P, or EPnP on 4, 5 or 6 points (epnp6 is the paper's).
    #[arg(long, value_enum)]
    pub solver: Option<crate::cmd::pnp::SolverArg>,
    /// RANSAC inlier threshold on the angular error, degrees (default: the
    /// map's, which the trainer calibrates to its network; 0.22 in maps
    /// without a network).
    #[arg(long)]
    pub threshold_deg: Option<f64>,
    /// RANSAC iterations at most (default: the map's, 1000).
    #[arg(long)]
    pub max_iterations: Option<usize>,
    /// Fewest inliers a pose needs to count as localised (default: the
    /// map's, 6).
    #[arg(long)]
    pub min_inliers: Option<usize>,
    /// Use at most this many correspondences per query (0: all instance pixels).
    #[arg(long, default_value_t = 20_000)]
    pub max_correspondences: usize,
    /// A pose counts as localised only if its inliers are this many times
    /// what the same correspondences give with their points shuffled
    /// (blank and noise images: about 1.2x; 0 turns the check off).
    #[arg(long, default_value_t = 2.0)]
    pub min_consensus_over_chance: f64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}
