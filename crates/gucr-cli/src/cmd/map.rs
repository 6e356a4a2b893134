//! `gucr map`: inspect `.gmap` map files.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use gucr_core::Camera;
use gucr_core::dataset::Dataset;
use gucr_core::map::{
    BuiltMap, GMap, MapBuildOptions, MapInfo, WhiteningOptions, build_map, provenance_now,
};
use gucr_core::pose::{MinimalSolver, RansacOptions};

use super::Outcome;
use crate::cli::{MapArgs, MapCommand};

/// Runs a `gucr map` subcommand.
pub fn run(args: MapArgs) -> Result<Outcome> {
    match args.command {
        MapCommand::Info { file, json } => info(&file, json),
        MapCommand::Ransac {
            map,
            threshold_deg,
            max_iterations,
            min_inliers,
            solver,
            refine,
            out,
            overwrite,
        } => ransac(
            &map,
            RansacChange {
                threshold_deg,
                max_iterations,
                min_inliers,
                solver: solver.map(Into::into),
            },
            refine,
            out.as_deref(),
            overwrite,
        ),
        MapCommand::AddNetwork {
            map,
            onnx,
            contract,
            out,
            overwrite,
        } => super::network::add_network(&map, &onnx, &contract, &out, overwrite),
        MapCommand::Build {
            dataset,
            out,
            cuboids,
            no_points,
            min_std_m,
            overwrite,
        } => build(&dataset, &out, cuboids, no_points, min_std_m, overwrite),
    }
}

/// RANSAC options given on the command line (`gucr map ransac`, and
/// `gucr localise` over the map's defaults).
#[derive(Clone, Copy)]
pub(super) struct RansacChange {
    pub(super) threshold_deg: Option<f64>,
    pub(super) max_iterations: Option<usize>,
    pub(super) min_inliers: Option<usize>,
    pub(super) solver: Option<MinimalSolver>,
}

impl RansacChange {
    /// Whether any option is given.
    fn is_empty(self) -> bool {
        self.threshold_deg.is_none()
            && self.max_iterations.is_none()
            && self.min_inliers.is_none()
            && self.solver.is_none()
    }

    /// Sets the given options in `options`.
    pub(super) fn apply(self, options: &mut RansacOptions) {
        if let Some(t) = self.threshold_deg {
            options.threshold_deg = t;
        }
        if let Some(n) = self.max_iterations {
            options.max_iterations = n;
        }
        if let Some(n) = self.min_inliers {
            options.min_inliers = n;
        }
        if let Some(solver) = self.solver {
            options.solver = solver;
        }
    }
}

/// `gucr map ransac MAP [--threshold-deg T] [--max-iterations N] [--min-inliers K]
/// [--solver S] [--out NEW]`.
fn ransac(
    map_path: &Path,
    change: RansacChange,
    refine: Option<super::localise::RefineArg>,
    out: Option<&Path>,
    overwrite: bool,
) -> Result<Outcome> {
    let map = GMap::open(map_path)?;
    let mut options = map.ransac_options()?;
    let label_align = map.label_align_options()?;
    let changed = !change.is_empty() || refine.is_some();
    let Some(out) = out else {
        if changed {
            bail!(
                "gucr map ransac changes nothing in place: pass --out NEW.gmap for the copy with the \
                 new options"
            );
        }
        let mut shown = serde_json::to_value(&options)?;
        shown[gucr_core::map::LABEL_ALIGN_KEY] = serde_json::to_value(&label_align)?;
        println!("{}", serde_json::to_string_pretty(&shown)?);
        return Ok(Outcome::Success);
    };
    if !changed {
        bail!(
            "nothing to change: pass --threshold-deg, --max-iterations, --min-inliers, --solver \
             or --refine"
        );
    }
    super::refuse_to_overwrite(out, overwrite)?;
    change.apply(&mut options);
    let note = serde_json::json!({ "set_by": "gucr map ransac", "at": provenance_now() });
    let mut new = map
        .with_ransac(&options, note.clone())
        .with_context(|| format!("changing the RANSAC options of {}", map_path.display()))?;
    if let Some(refine) = refine {
        let align = match refine {
            super::localise::RefineArg::Labels => Some(label_align.clone().unwrap_or_default()),
            super::localise::RefineArg::None => None,
        };
        new = new
            .with_label_align(align.as_ref(), note)
            .with_context(|| format!("changing the pose refinement of {}", map_path.display()))?;
    }
    new.write(out)?;
    println!(
        "wrote {}: {} with RANSAC threshold {} deg, at most {} iterations, at least {} inliers, \
         solver {}, refinement {}",
        out.display(),
        map_path.display(),
        options.threshold_deg,
        options.max_iterations,
        options.min_inliers,
        serde_json::to_string(&options.solver)?,
        if new.label_align_options()?.is_some() {
            "labels"
        } else {
            "none"
        }
    );
    Ok(Outcome::Success)
}

/// `gucr map build DATASET --out FILE [--cuboids] [--no-points]`.
fn build(
    dataset_dir: &Path,
    out: &Path,
    use_cuboids: bool,
    no_points: bool,
    min_std_m: f64,
    overwrite: bool,
) -> Result<Outcome> {
    super::refuse_to_overwrite(out, overwrite)?;
    let dataset = Dataset::open(dataset_dir)?;
    let Some(cloud) = dataset.load_point_cloud()? else {
        bail!(
            "dataset {} has no point cloud (dataset.json names none); a map is built from the \
             labelled point cloud of the database (gucr synth writes it for database/)",
            dataset_dir.display()
        );
    };
    let options = MapBuildOptions {
        cuboids: use_cuboids,
        no_points,
        whitening: WhiteningOptions {
            min_std_m,
            ..WhiteningOptions::default()
        },
    };
    let BuiltMap {
        map,
        without_points,
    } = build_map(
        &dataset,
        &dataset_dir.display().to_string(),
        &cloud,
        &options,
    )
    .with_context(|| format!("building a map from {}", dataset_dir.display()))?;
    let labels = map.labels();
    let n_instances = map.instances().len();
    map.write(out)?;
    println!(
        "wrote {}: {} labels, {} instances ({} map from {} points){}, {}",
        out.display(),
        labels.len(),
        n_instances,
        if use_cuboids { "cuboid" } else { "point-cloud" },
        cloud.len(),
        if without_points.is_empty() {
            String::new()
        } else {
            format!(
                ", {} instances without points skipped",
                without_points.len()
            )
        },
        human_bytes(map.as_bytes().len() as u64)
    );
    Ok(Outcome::Success)
}

/// `gucr map info FILE [--json]`.
fn info(file: &Path, json: bool) -> Result<Outcome> {
    // The error already names the file, the section and what to do.
    let map = GMap::open(file)?;
    let info = map.info();
    if json {
        let text = serde_json::to_string_pretty(&info).context("cannot format the map as JSON")?;
        println!("{text}");
    } else {
        print!("{}", render(&info));
    }
    // The sections are printed as stored; a `ransac` section that
    // `gucr localise` would refuse (out of range, over the resource policy)
    // makes `info` fail too, after showing it.
    map.ransac_options()?;
    Ok(Outcome::Success)
}

/// A byte count for people: `1.23 MiB (1290321 bytes)`.
fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if bytes < 1024 {
        return format!("{bytes} bytes");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.2} {} ({bytes} bytes)", UNITS[unit])
}

fn describe_camera(camera: &Camera) -> String {
    match *camera {
        Camera::Equirectangular { width, height } => format!("equirectangular {width}x{height}"),
        Camera::Pinhole {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        } => format!("pinhole {width}x{height}, fx {fx} fy {fy}, cx {cx} cy {cy}"),
    }
}

/// How the dataset the map was built from got its scale: the importer's
/// `scale` report (`dataset.json` `generator.scale`, copied by `gucr map
/// build` as `dataset_generator`).
fn describe_scale(provenance: &serde_json::Value) -> String {
    let generator = &provenance["dataset_generator"];
    let scale = &generator["scale"];
    if scale.is_object() {
        let request = scale["request"].as_str().unwrap_or("?");
        let factor = scale["similarity"]["scale"].as_f64().unwrap_or(f64::NAN);
        let gravity = if scale["gravity"].as_bool() == Some(true) {
            "z up"
        } else {
            "gravity not set"
        };
        let mut s =
            format!("metres, set by --scale-from {request} (factor {factor:.6}, {gravity})");
        if let Some(h) = scale["camera_height_m"].as_f64() {
            let _ = write!(s, "; cameras {h:.3} m above the ground plane");
        }
        s
    } else if generator.get("scale").is_some() {
        "as the imported reconstruction (no --scale-from: not metric unless the SfM was)".into()
    } else if generator["generator"].as_str() == Some("gucr synth") {
        "metres (synthetic city)".into()
    } else {
        "not recorded".into()
    }
}

/// The text form of `gucr map info`.
fn render(info: &MapInfo) -> String {
    let mut out = String::new();
    let optional =
        |count: Option<usize>| count.map_or_else(|| "absent".to_owned(), |n| n.to_string());
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "file        {}, {}",
        info.file,
        human_bytes(info.file_bytes)
    );
    let _ = writeln!(
        out,
        "format      .gmap version {}, written by {}",
        info.format_version, info.writer
    );
    let _ = writeln!(out, "camera      {}", describe_camera(&info.camera));
    let _ = writeln!(
        out,
        "input       {}x{}, mean {:?}, std {:?}",
        info.input.width, info.input.height, info.input.mean, info.input.std
    );
    let _ = writeln!(
        out,
        "labels      {}: {} classes, {} instances ({} with statistics)",
        info.labels, info.classes, info.instances, info.instances_with_stats
    );
    let _ = writeln!(out, "points      {}", optional(info.points));
    let _ = writeln!(out, "cuboids     {}", optional(info.cuboids));
    let network = match (info.network_bytes, &info.network_contract) {
        (Some(n), Some(c)) => format!(
            "ONNX, {}; input `{}` {}x{} ({:?}, {:?} resize), output `{}` layout {}: {}{}",
            human_bytes(n as u64),
            c.input_name,
            c.input_width,
            c.input_height,
            c.channel_order,
            c.resize,
            c.output_name,
            c.output_layout,
            c.output_layout.describe(c.num_labels),
            if c.output_layout.is_dense() {
                format!(" at stride {}", c.output_stride)
            } else {
                String::new()
            }
        ),
        _ => "absent".to_owned(),
    };
    let _ = writeln!(out, "network     {network}");
    let _ = writeln!(out, "ransac      {}", info.ransac);
    let _ = writeln!(out, "scale       {}", describe_scale(&info.provenance));
    let _ = writeln!(out, "provenance  {}", info.provenance);
    let _ = writeln!(out, "sections    {}", info.sections.len());
    let name_width = info
        .sections
        .iter()
        .map(|s| s.name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    let shapes: Vec<String> = info
        .sections
        .iter()
        .map(|s| format!("{:?}", s.shape))
        .collect();
    let shape_width = shapes.iter().map(String::len).max().unwrap_or(5).max(5);
    let _ = writeln!(
        out,
        "  {:<name_width$}  {:<5} {:<shape_width$} {:>12} {:>12}  crc32",
        "name", "dtype", "shape", "offset", "bytes"
    );
    for (s, shape) in info.sections.iter().zip(&shapes) {
        let _ = writeln!(
            out,
            "  {:<name_width$}  {:<5} {:<shape_width$} {:>12} {:>12}  {:08x}",
            s.name,
            s.dtype.name(),
            shape,
            s.offset,
            s.length,
            s.crc32
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::human_bytes;

    #[test]
    fn byte_counts_read_well() {
        assert_eq!(human_bytes(10), "10 bytes");
        assert_eq!(human_bytes(1536), "1.50 KiB (1536 bytes)");
        assert_eq!(human_bytes(3 * 1024 * 1024), "3.00 MiB (3145728 bytes)");
    }
}
