//! Conversion between a dataset folder ([`crate::dataset`]) and a
//! reconstruction ([`Reconstruction`]) with label images.
//!
//! * [`export_dataset`] writes a dataset's camera, poses and point cloud as
//!   an OpenSfM or COLMAP model, with the label PNGs in `labels/`, the
//!   images in `images/` and the label table in `labels.json`: the
//!   synthetic city can then be fed through the real-data path. Neither
//!   format stores point labels; they come back by voting on import.
//! * [`import_dataset`] reads a reconstruction with its label images and
//!   images, labels its points by voting ([`label_points`]), projects the
//!   labelled cloud into every image with the paper's rule
//!   ([`TargetCloud::project`]) and writes a dataset folder from which a map
//!   can be built.
//!
//! # Targets as depth
//! Real data has no rendered depth, so the dataset's depth images hold the
//! training targets: at every pixel with a target, the distance from the
//! camera centre to the target point; elsewhere none (0). Scene coordinates
//! derived from it ([`crate::dataset::scene_coordinates`]) put the point on
//! the *pixel centre's* ray, whereas the projected point lies somewhere in
//! the pixel. The error is `2 d sin(θ / 2) ≤ d θ`, with `θ` the angle
//! between the two rays: for an equirectangular image of width `W` (pixels
//! of `Δ = 2π / W` radians) `θ ≤ Δ / 2 · sqrt(1 + cos² φ) ≤ Δ / √2`, so the
//! bound is [`target_depth_error_bound`] `= d · √2 · π / W` (plus the
//! log16 rounding, `≤ 0.9e-4 · d`); for a pinhole with focal length `f`,
//! `θ ≤ 1 / (√2 f)`. The exact targets are those of [`TargetCloud::project`]
//! on the dataset's own `points.ply`, labels and poses: recompute them where
//! the exact point matters.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use image::ImageReader;
use nalgebra::Vector3;
use rayon::prelude::*;
use thiserror::Error;

use super::labels::{LabelVoteOptions, label_path, label_points, read_label_png};
use super::scale::{ScaleFrom, ScaleReport, similarity_for};
use super::{ImportError, Point, Reconstruction, Shot, colmap, opensfm};
use crate::camera::Camera;
pub use crate::dataset::frame_name;
use crate::dataset::{
    Dataset, DatasetError, DatasetSpec, DatasetWriter, DepthEncoding, DepthImage, Frame,
    ImageFormat, LabelImage, MaskImage, NO_DEPTH, RgbImage, rgb_from_dynamic,
};
use crate::error::GeometryError;
use crate::labels::{Label, LabelId, LabelTable};
use crate::pointcloud::PointCloud;
use crate::targets::{TargetCloud, TargetOptions, Targets};

/// The camera id of an exported reconstruction (a dataset has one camera).
pub const EXPORT_CAMERA_ID: &str = "1";
/// The label table file written next to an exported reconstruction.
pub const EXPORT_LABEL_TABLE: &str = "labels.json";

/// Errors of [`export_dataset`] and [`import_dataset`].
#[derive(Debug, Error)]
pub enum ConvertError {
    /// Reading or writing the reconstruction or a label image failed; the
    /// message names the file.
    #[error(transparent)]
    Import(#[from] ImportError),
    /// Reading or writing a dataset folder failed; the message names the file.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A file could not be copied or written (permissions, full disk).
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// An image of a shot is missing. Pass the folder the reconstruction's
    /// image names are relative to (`--images`).
    #[error("{}: image of shot {shot:?} not found; pass the folder holding the reconstruction's images (--images)", path.display())]
    MissingImage {
        /// The path looked for.
        path: PathBuf,
        /// The shot.
        shot: String,
    },
    /// The label PNG of a shot is missing. Every registered image needs
    /// one, named as the image with `.png` (see [`label_path`]).
    #[error("{}: label image of shot {shot:?} not found; every registered image needs a label PNG named after it (image name with .png) in the labels folder", path.display())]
    MissingLabels {
        /// The path looked for.
        path: PathBuf,
        /// The shot.
        shot: String,
    },
    /// An image cannot be decoded, or has another size than its camera.
    #[error("{}: {reason}", path.display())]
    BadImage {
        /// The file.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
    /// The reconstruction cannot become one dataset: no shots, several
    /// different cameras (a dataset has one: import each camera's images
    /// separately), or two image names that map to one frame name.
    #[error("{}: {reason}", path.display())]
    Unsupported {
        /// The reconstruction.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
    /// A label image holds an id that the label table does not list.
    #[error("{}: label id {id} is not in the label table ({table_len} labels, ids 0..{table_len}); pass a --label-table that lists every id", path.display())]
    LabelNotInTable {
        /// The label PNG.
        path: PathBuf,
        /// The id found.
        id: LabelId,
        /// Size of the table.
        table_len: usize,
    },
    /// The metric scale could not be set (too few ground points, an
    /// unknown frame name); the message says what to do.
    #[error(transparent)]
    Scale(#[from] super::scale::ScaleError),
    /// Projecting the targets failed (a degenerate camera or pose).
    #[error("shot {shot:?}: {source}")]
    Geometry {
        /// The shot.
        shot: String,
        /// The geometric error.
        #[source]
        source: GeometryError,
    },
}

fn io<'a>(
    path: &'a Path,
    action: &'static str,
) -> impl FnOnce(std::io::Error) -> ConvertError + 'a {
    move |source| ConvertError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

/// Which reconstruction format [`export_dataset`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// `reconstruction.json`.
    OpenSfm,
    /// `sparse/0/{cameras,images,points3D}.txt`.
    ColmapText,
    /// `sparse/0/{cameras,images,points3D}.bin`.
    ColmapBinary,
}

/// What [`export_dataset`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportSummary {
    /// The reconstruction file or model folder (what [`super::read`] takes).
    pub reconstruction: PathBuf,
    /// Shots written.
    pub shots: usize,
    /// Points written.
    pub points: usize,
}

/// The relative distance tolerance of the visibility test of
/// [`reconstruction_from_dataset`]'s tracks, in pixel footprints.
pub const TRACK_FOOTPRINTS: f64 = 2.0;

/// The reconstruction of a dataset: one camera ([`EXPORT_CAMERA_ID`]), one
/// shot per frame named as its image file (`<frame>.png`), and the points
/// of its cloud (no labels). Also returns the cloud's labels.
///
/// With `tracks`, every point is observed in every frame where it is
/// visible, as an SfM track would: it projects into the image and its
/// distance is within `max(3 cm, TRACK_FOOTPRINTS` pixel footprints`)` of
/// the frame's depth at that pixel. The keypoint is its exact projection.
/// (Needs the depth images, so only for datasets with rendered depth.)
///
/// # Errors
/// A [`DatasetError`] reading the point cloud or a depth image.
pub fn reconstruction_from_dataset(
    dataset: &Dataset,
    tracks: bool,
) -> Result<(Reconstruction, Vec<LabelId>), ConvertError> {
    let ext = dataset.info().image_format.extension();
    let cloud = dataset.load_point_cloud()?.unwrap_or_default();
    let camera = *dataset.camera();
    let mut reconstruction = Reconstruction {
        cameras: BTreeMap::from([(EXPORT_CAMERA_ID.to_string(), camera)]),
        shots: dataset
            .frames()
            .iter()
            .map(|f| Shot {
                name: format!("{}.{ext}", f.name),
                camera_id: EXPORT_CAMERA_ID.to_string(),
                pose: f.camera_from_world,
                keypoints: Vec::new(),
            })
            .collect(),
        points: cloud
            .positions
            .iter()
            .zip(&cloud.colours)
            .map(|(p, c)| Point {
                position: p.cast::<f64>(),
                colour: *c,
                error: None,
                track: Vec::new(),
            })
            .collect(),
    };
    if tracks {
        let footprint = match camera {
            Camera::Equirectangular { width, .. } => std::f64::consts::TAU / f64::from(width),
            Camera::Pinhole { fx, fy, .. } => 1.0 / fx.min(fy),
        };
        let observed: Vec<Vec<(u32, nalgebra::Vector2<f64>)>> = (0..dataset.len())
            .into_par_iter()
            .map(|i| -> Result<_, ConvertError> {
                let depth = dataset.load_depth(i)?;
                let pose = &dataset.frames()[i].camera_from_world;
                let mut seen = Vec::new();
                for (k, p) in reconstruction.points.iter().enumerate() {
                    let x = pose.rotation * p.position + pose.translation;
                    let d = x.norm();
                    let Some(pixel) = camera.pixel_from_bearing(x) else {
                        continue;
                    };
                    if !camera.contains(pixel) || d <= 0.0 {
                        continue;
                    }
                    let (col, row) = (pixel.x as u32, pixel.y as u32);
                    if col >= camera.width() || row >= camera.height() {
                        continue;
                    }
                    let surface = f64::from(*depth.get(col, row));
                    if surface > 0.0
                        && (surface - d).abs() <= (TRACK_FOOTPRINTS * footprint * d).max(0.03)
                    {
                        seen.push((k as u32, pixel));
                    }
                }
                Ok(seen)
            })
            .collect::<Result<_, _>>()?;
        for (i, seen) in observed.into_iter().enumerate() {
            let shot = &mut reconstruction.shots[i];
            for (k, pixel) in seen {
                reconstruction.points[k as usize]
                    .track
                    .push(super::Observation {
                        shot: i as u32,
                        keypoint: shot.keypoints.len() as u32,
                    });
                shot.keypoints.push(pixel);
            }
        }
    }
    Ok((reconstruction, cloud.labels))
}

/// Writes a dataset as a reconstruction in `out`: the model
/// (`reconstruction.json` with `tracks.csv`, or `sparse/0/`) with tracks
/// (see [`reconstruction_from_dataset`]), `images/<frame>.<ext>` and
/// `labels/<frame>.png` (copies of the dataset's files) and `labels.json`.
///
/// # Errors
/// [`ConvertError`] naming the file that could not be read or written.
pub fn export_dataset(
    dataset: &Dataset,
    format: ExportFormat,
    out: &Path,
) -> Result<ExportSummary, ConvertError> {
    let (reconstruction, _) = reconstruction_from_dataset(dataset, true)?;
    std::fs::create_dir_all(out).map_err(io(out, "create"))?;
    let model = match format {
        ExportFormat::OpenSfm => {
            let file = out.join("reconstruction.json");
            opensfm::write(&file, std::slice::from_ref(&reconstruction))?;
            opensfm::write_tracks(&out.join("tracks.csv"), &reconstruction)?;
            file
        }
        ExportFormat::ColmapText | ExportFormat::ColmapBinary => {
            let dir = out.join("sparse").join("0");
            std::fs::create_dir_all(&dir).map_err(io(&dir, "create"))?;
            if format == ExportFormat::ColmapText {
                colmap::write_text(&dir, &reconstruction)?;
            } else {
                colmap::write_binary(&dir, &reconstruction)?;
            }
            dir
        }
    };
    let (images, labels) = (out.join("images"), out.join("labels"));
    for dir in [&images, &labels] {
        std::fs::create_dir_all(dir).map_err(io(dir, "create"))?;
    }
    for (i, shot) in reconstruction.shots.iter().enumerate() {
        let to = images.join(&shot.name);
        std::fs::copy(dataset.rgb_path(i), &to).map_err(io(&to, "copy an image to"))?;
        let to = label_path(&labels, shot);
        std::fs::copy(dataset.labels_path(i), &to).map_err(io(&to, "copy a label image to"))?;
    }
    let table = out.join(EXPORT_LABEL_TABLE);
    let text = serde_json::to_string_pretty(dataset.labels()).map_err(|e| ConvertError::Io {
        path: table.clone(),
        action: "serialise",
        source: e.into(),
    })?;
    std::fs::write(&table, text).map_err(io(&table, "write"))?;
    Ok(ExportSummary {
        reconstruction: model,
        shots: reconstruction.shots.len(),
        points: reconstruction.points.len(),
    })
}

/// Options of [`import_dataset`].
#[derive(Debug, Clone, Default)]
pub struct ImportOptions {
    /// The label table. Without one, a table is built from the ids found in
    /// the label images: `0..=max`, each a class `class_<id>`, except ids at
    /// or above [`ImportOptions::first_instance`], which become instances
    /// `instance_<id>` of class `building`.
    pub label_table: Option<LabelTable>,
    /// Without a label table: the first id that is a building instance
    /// (`None`: every id is a class, so the dataset has no targets).
    pub first_instance: Option<LabelId>,
    /// How points vote for their labels.
    pub votes: LabelVoteOptions,
    /// How targets are projected (splat radius).
    pub targets: TargetOptions,
    /// How the targets' distances are stored.
    pub depth_encoding: DepthEncoding,
    /// The dataset's name (`dataset.json`); default `imported`.
    pub name: Option<String>,
    /// Provenance stored in `dataset.json` (`generator`); the importer adds
    /// `scale` (a [`ScaleReport`], or `null`) and `splat`.
    pub generator: serde_json::Value,
    /// Choose the splat radius from the cloud's density
    /// ([`choose_splat_radius`]) instead of `targets.splat_radius`.
    pub auto_splat: bool,
    /// A mask of the frame size (0 = masked): masked pixels do not vote and
    /// get no target; stored as the dataset's `mask.png`.
    pub mask: Option<MaskImage>,
    /// Accept label images of another size than the frames, with the same
    /// aspect ratio (within 1%), resampled by nearest neighbour
    /// ([`crate::dataset::Plane::resized_nearest`]).
    pub resize_labels: bool,
    /// Put the dataset in metres with z up ([`super::scale`]); the string is
    /// the request as the user wrote it (for the provenance).
    pub scale: Option<(ScaleFrom, String)>,
    /// The label (name or class) of the ground points for the scale's
    /// plane; default `road`.
    pub ground_label: Option<String>,
}

/// The coverage [`choose_splat_radius`] aims for: the share of instance
/// pixels with a target.
pub const AUTO_SPLAT_COVERAGE: f64 = 0.75;
/// The radii [`choose_splat_radius`] tries, in order.
pub const AUTO_SPLAT_RADII: [u32; 7] = [0, 1, 2, 3, 4, 6, 8];
/// The frames [`choose_splat_radius`] measures on (evenly spaced).
pub const AUTO_SPLAT_FRAMES: usize = 8;

/// How the splat radius was chosen, and its cost.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SplatChoice {
    /// The radius used, pixels.
    pub radius: u32,
    /// Whether it was chosen from the density (else given).
    pub auto: bool,
    /// `(radius, coverage)` measured on the sample frames (auto only).
    pub measured: Vec<(u32, f64)>,
    /// The largest target error splatting adds, as a fraction of the
    /// target's distance: `√2 · r · Δ`, with `Δ` the angle of one pixel
    /// (`2π / width` equirectangular, `1 / min(fx, fy)` pinhole).
    pub error_bound_rel: f64,
}

impl SplatChoice {
    /// A radius given by the caller (not chosen from the density).
    pub fn given(camera: &Camera, radius: u32) -> Self {
        Self {
            radius,
            auto: false,
            measured: Vec::new(),
            error_bound_rel: splat_error_bound_rel(camera, radius),
        }
    }
}

/// The largest added error of splat radius `radius` as a fraction of the
/// distance (see [`SplatChoice::error_bound_rel`]).
pub fn splat_error_bound_rel(camera: &Camera, radius: u32) -> f64 {
    let pixel = match *camera {
        Camera::Equirectangular { width, .. } => std::f64::consts::TAU / f64::from(width),
        Camera::Pinhole { fx, fy, .. } => 1.0 / fx.min(fy),
    };
    std::f64::consts::SQRT_2 * f64::from(radius) * pixel
}

/// The splat radius from the cloud's density: the smallest radius of
/// [`AUTO_SPLAT_RADII`] whose targets cover at least
/// [`AUTO_SPLAT_COVERAGE`] of the instance pixels of up to
/// [`AUTO_SPLAT_FRAMES`] evenly spaced frames (`load(i)` gives frame `i`'s
/// pose and label image); the largest radius when none does. A dense cloud
/// gets 0, the paper's rule.
///
/// # Errors
/// Whatever `load` returns, and projection errors.
pub fn choose_splat_radius<F>(
    cloud: &TargetCloud,
    camera: &Camera,
    frames: usize,
    mut load: F,
) -> Result<SplatChoice, ConvertError>
where
    F: FnMut(usize) -> Result<(String, crate::rigid::Pose, Vec<LabelId>), ConvertError>,
{
    let picks: Vec<usize> = if frames <= AUTO_SPLAT_FRAMES {
        (0..frames).collect()
    } else {
        (0..AUTO_SPLAT_FRAMES)
            .map(|k| k * (frames - 1) / (AUTO_SPLAT_FRAMES - 1))
            .collect()
    };
    let samples = picks
        .into_iter()
        .map(&mut load)
        .collect::<Result<Vec<_>, _>>()?;
    let mut measured = Vec::new();
    let mut radius = *AUTO_SPLAT_RADII.last().unwrap_or(&0);
    for r in AUTO_SPLAT_RADII {
        let (mut instance, mut target) = (0usize, 0usize);
        for (name, pose, labels) in &samples {
            let t = cloud
                .project(camera, pose, labels, &TargetOptions { splat_radius: r })
                .map_err(|source| ConvertError::Geometry {
                    shot: name.clone(),
                    source,
                })?;
            instance += t.counts.instance_pixels;
            target += t.counts.target_pixels;
        }
        let coverage = if instance == 0 {
            1.0
        } else {
            target as f64 / instance as f64
        };
        measured.push((r, coverage));
        if coverage >= AUTO_SPLAT_COVERAGE {
            radius = r;
            break;
        }
    }
    Ok(SplatChoice {
        radius,
        auto: true,
        measured,
        error_bound_rel: splat_error_bound_rel(camera, radius),
    })
}

/// The label value masked pixels get for voting and projection: not in any
/// table (ids are dense and fewer), so never an instance; it does not vote.
const MASKED: LabelId = LabelId::MAX;

/// What [`import_dataset`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSummary {
    /// Frames written.
    pub frames: usize,
    /// Points in the reconstruction.
    pub points: usize,
    /// Points that got a label (and are in `points.ply`).
    pub labelled_points: usize,
    /// Points no image voted for.
    pub unseen_points: usize,
    /// Points whose votes disagreed too much.
    pub ambiguous_points: usize,
    /// The label table used.
    pub label_table: LabelTable,
    /// Whether it was built from the ids found (no table given).
    pub label_table_built: bool,
    /// Instance pixels over all frames.
    pub instance_pixels: usize,
    /// Pixels with a target over all frames.
    pub target_pixels: usize,
    /// Bytes written.
    pub bytes: u64,
    /// The splat radius used and how it was chosen.
    pub splat: SplatChoice,
    /// Pixels of void (ignore) labels over all frames (no target).
    pub ignore_pixels: usize,
    /// Masked pixels over all frames (no target).
    pub masked_pixels: usize,
    /// Label images resampled to the frame size.
    pub labels_resized: usize,
    /// How the metric frame was set, if it was.
    pub scale: Option<ScaleReport>,
}

/// The targets as depth: the distance from the camera centre to each target
/// point, [`NO_DEPTH`] where a pixel has none (see the module docs for the
/// error of scene coordinates derived from it).
pub fn targets_to_depth(targets: &Targets, centre: &Vector3<f64>) -> DepthImage {
    let data = targets
        .coords
        .iter()
        .map(|c| {
            if c[0].is_nan() {
                NO_DEPTH
            } else {
                let p = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                (p - centre).norm() as f32
            }
        })
        .collect();
    DepthImage {
        width: targets.width,
        height: targets.height,
        data,
    }
}

/// The largest distance between a target point at distance `distance_m` and
/// the scene coordinate derived from its stored depth (module docs): the
/// pixel-centre ray offset plus the log16 rounding.
pub fn target_depth_error_bound(camera: &Camera, encoding: &DepthEncoding, distance_m: f64) -> f64 {
    let angle = match *camera {
        Camera::Equirectangular { width, .. } => {
            std::f64::consts::PI * std::f64::consts::SQRT_2 / f64::from(width)
        }
        Camera::Pinhole { fx, fy, .. } => 1.0 / (std::f64::consts::SQRT_2 * fx.min(fy)),
    };
    let DepthEncoding::Log16 { min_m, max_m } = *encoding;
    let rounding = 0.5 * (max_m / min_m).ln() / 65534.0;
    // f32 storage of the point and of the depth: a few ulps.
    distance_m * (angle + rounding * 1.01 + 1e-6)
}

fn read_rgb(path: &Path, shot: &Shot, camera: &Camera) -> Result<RgbImage, ConvertError> {
    let bad = |reason: String| ConvertError::BadImage {
        path: path.to_path_buf(),
        reason,
    };
    // Only regular files: a FIFO or a device (or a link to one) would block
    // or never end.
    if let Ok(meta) = std::fs::metadata(path)
        && !meta.is_file()
    {
        return Err(bad(
            "is not a regular file (a FIFO, a device or a folder): replace it with the image"
                .into(),
        ));
    }
    let reader = match ImageReader::open(path) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ConvertError::MissingImage {
                path: path.to_path_buf(),
                shot: shot.name.clone(),
            });
        }
        Err(e) => return Err(io(path, "read")(e)),
    };
    let reader = reader.with_guessed_format().map_err(io(path, "read"))?;
    let image = crate::limits::decode_image(reader, "image").map_err(|e| match e {
        crate::limits::DecodeFailure::Limit(limit) => bad(limit.to_string()),
        crate::limits::DecodeFailure::Image(e) => {
            bad(format!("cannot decode image (truncated or corrupt?): {e}"))
        }
    })?;
    if (image.width(), image.height()) != (camera.width(), camera.height()) {
        return Err(bad(format!(
            "image is {}x{} but its camera is {}x{}: import the images the reconstruction \
             was made from",
            image.width(),
            image.height(),
            camera.width(),
            camera.height()
        )));
    }
    Ok(rgb_from_dynamic(image))
}

/// Reads a shot's label PNG; with `resize`, one of another size with the
/// camera's aspect ratio (within 1%) is resampled by nearest neighbour.
/// Returns the image and whether it was resized.
fn read_labels(
    labels_dir: &Path,
    shot: &Shot,
    camera: &Camera,
    resize: bool,
) -> Result<(LabelImage, bool), ConvertError> {
    let path = label_path(labels_dir, shot);
    let image = match read_label_png(&path) {
        Err(ImportError::Missing { .. }) => {
            return Err(ConvertError::MissingLabels {
                path,
                shot: shot.name.clone(),
            });
        }
        other => other?,
    };
    let (w, h) = (camera.width(), camera.height());
    if (image.width, image.height) == (w, h) {
        return Ok((image, false));
    }
    let aspect = |a: u32, b: u32| f64::from(a) / f64::from(b);
    let same_aspect = (aspect(image.width, image.height) / aspect(w, h) - 1.0).abs() <= 0.01;
    if resize && same_aspect {
        return Ok((image.resized_nearest(w, h), true));
    }
    Err(ConvertError::Import(ImportError::LabelImage {
        path,
        reason: format!(
            "is {}x{} but its camera is {w}x{h}: label images must have the size of the images \
             the reconstruction was made from{}",
            image.width,
            image.height,
            if same_aspect {
                " (pass --resize-labels to upsample it by nearest neighbour, or convert it with \
                 `gucr labels convert --size WxH`)"
            } else {
                " and another aspect ratio cannot be resampled: check that the label image \
                 belongs to this image"
            }
        ),
    }))
}

/// Sets masked pixels to [`MASKED`].
fn apply_mask(labels: &mut [LabelId], mask: Option<&MaskImage>) {
    if let Some(mask) = mask {
        for (l, &m) in labels.iter_mut().zip(&mask.data) {
            if m == 0 {
                *l = MASKED;
            }
        }
    }
}

/// The label table built from the ids found (see [`ImportOptions::label_table`]).
pub fn built_label_table(max_id: LabelId, first_instance: Option<LabelId>) -> LabelTable {
    LabelTable {
        labels: (0..=max_id)
            .map(|id| {
                let instance = first_instance.is_some_and(|f| id >= f);
                Label {
                    id,
                    name: if instance {
                        format!("instance_{id}")
                    } else {
                        format!("class_{id}")
                    },
                    class: if instance {
                        "building".into()
                    } else {
                        format!("class_{id}")
                    },
                    is_instance: instance,
                    ignore: false,
                }
            })
            .collect(),
    }
}

/// Imports a reconstruction as a dataset folder `out` (see the module docs):
/// label PNGs from `labels_dir` (named as [`label_path`]), images from
/// `images_dir` (re-encoded as PNG: lossless), points labelled by voting,
/// targets projected with the paper's rule and stored as depth.
///
/// `source` names the reconstruction in errors.
///
/// # Errors
/// [`ConvertError`]: a missing or wrong-size label PNG or image (named),
/// a label id outside the table, several cameras, no shots, an existing
/// dataset in `out`.
pub fn import_dataset(
    reconstruction: &Reconstruction,
    source: &Path,
    labels_dir: &Path,
    images_dir: &Path,
    out: &Path,
    options: &ImportOptions,
) -> Result<ImportSummary, ConvertError> {
    import_dataset_with_progress(
        reconstruction,
        source,
        labels_dir,
        images_dir,
        out,
        options,
        &|_, _, _| {},
    )
}

/// The passes of [`import_dataset_with_progress`], in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImportStage {
    /// Pass 1: each label image votes a class for the points it sees.
    Voting,
    /// Pass 2: each frame's targets are projected and the frame is written.
    Frames,
}

impl ImportStage {
    /// What the stage does, for a progress line.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Voting => "voting point labels",
            Self::Frames => "projecting targets, writing frames",
        }
    }
}

/// [`import_dataset`], calling `progress(stage, done, total)` after each
/// image of each pass (from several threads in [`ImportStage::Frames`]; the
/// counts only grow).
///
/// # Errors
/// As [`import_dataset`].
#[allow(
    clippy::too_many_lines,
    reason = "the import's documented steps (cameras, poses, labels, targets, write) in sequence, each with its own progress and error context"
)]
pub fn import_dataset_with_progress(
    reconstruction: &Reconstruction,
    source: &Path,
    labels_dir: &Path,
    images_dir: &Path,
    out: &Path,
    options: &ImportOptions,
    progress: &(dyn Fn(ImportStage, usize, usize) + Sync),
) -> Result<ImportSummary, ConvertError> {
    let shots = reconstruction.shots.len();
    let unsupported = |reason: String| ConvertError::Unsupported {
        path: source.to_path_buf(),
        reason,
    };
    reconstruction.validate()?;
    if reconstruction.shots.is_empty() {
        return Err(unsupported(
            "the reconstruction has no registered images".into(),
        ));
    }
    if !labels_dir.is_dir() {
        return Err(ConvertError::Import(ImportError::Missing {
            path: labels_dir.to_path_buf(),
            expected: "the folder of label PNGs (one per image, named after it with .png)",
        }));
    }
    if !images_dir.is_dir() {
        return Err(ConvertError::Import(ImportError::Missing {
            path: images_dir.to_path_buf(),
            expected: "the folder of the reconstruction's images (--images)",
        }));
    }
    // One camera: a dataset has one.
    let first = &reconstruction.shots[0];
    let camera = *reconstruction
        .camera_of(first)
        .ok_or_else(|| unsupported(format!("shot {:?} has no camera", first.name)))?;
    if let Some(shot) = reconstruction
        .shots
        .iter()
        .find(|s| reconstruction.camera_of(s) != Some(&camera))
    {
        return Err(unsupported(format!(
            "shots {:?} and {:?} have different cameras; a dataset has one camera: import the \
             images of each camera separately",
            first.name, shot.name
        )));
    }
    let mut names: HashMap<String, &str> = HashMap::new();
    let mut frames = Vec::with_capacity(reconstruction.shots.len());
    for shot in &reconstruction.shots {
        let name = frame_name(&shot.name);
        if let Some(other) = names.insert(name.clone(), &shot.name) {
            return Err(unsupported(format!(
                "images {other:?} and {:?} both become frame {name:?}; rename one",
                shot.name
            )));
        }
        frames.push(Frame {
            name,
            camera_from_world: shot.pose,
        });
    }

    if let Some(mask) = &options.mask
        && (mask.width, mask.height) != (camera.width(), camera.height())
    {
        return Err(unsupported(format!(
            "the mask is {}x{} but the camera is {}x{}: a mask has the frame size",
            mask.width,
            mask.height,
            camera.width(),
            camera.height()
        )));
    }
    let mask = options.mask.as_ref();

    // Pass 1: vote, and check (or collect) the label ids.
    let table_len = options.label_table.as_ref().map(LabelTable::len);
    let mut votes_options = options.votes.clone();
    votes_options.ignore.push(MASKED);
    if let Some(table) = &options.label_table {
        votes_options.ignore.extend(table.ignore_ids());
    }
    let mut max_id: LabelId = 0;
    let mut load_error = None;
    let mut labels_resized = 0usize;
    let mut voted = 0usize;
    let votes = label_points(reconstruction, votes_options, |_, shot| {
        let (mut labels, resized) =
            match read_labels(labels_dir, shot, &camera, options.resize_labels) {
                Ok(l) => l,
                Err(e) => {
                    // label_points wants an ImportError: keep ours and stop.
                    let path = label_path(labels_dir, shot);
                    load_error = Some(e);
                    return Err(ImportError::Missing {
                        path,
                        expected: "a label PNG",
                    });
                }
            };
        labels_resized += usize::from(resized);
        let image_max = labels.data.iter().copied().max().unwrap_or(0);
        if let Some(n) = table_len
            && usize::from(image_max) >= n
        {
            load_error = Some(ConvertError::LabelNotInTable {
                path: label_path(labels_dir, shot),
                id: image_max,
                table_len: n,
            });
            return Err(ImportError::Missing {
                path: label_path(labels_dir, shot),
                expected: "a label PNG",
            });
        }
        max_id = max_id.max(image_max);
        apply_mask(&mut labels.data, mask);
        voted += 1;
        progress(ImportStage::Voting, voted, shots);
        Ok(Some(labels))
    });
    let votes = match (votes, load_error) {
        (_, Some(e)) => return Err(e),
        (v, None) => v?,
    };
    let (table, built) = match &options.label_table {
        Some(t) => (t.clone(), false),
        None => (built_label_table(max_id, options.first_instance), true),
    };

    // Metric scale and gravity.
    let mut generator = match &options.generator {
        serde_json::Value::Object(_) => options.generator.clone(),
        serde_json::Value::Null => serde_json::json!({}),
        other => serde_json::json!({ "source_generator": other }),
    };
    let scaled;
    let (reconstruction, scale) = match &options.scale {
        None => (reconstruction, None),
        Some((scale_from, request)) => {
            let ground_name = options.ground_label.as_deref().unwrap_or("road");
            let ground_ids: Vec<LabelId> = table
                .labels
                .iter()
                .filter(|l| {
                    l.name.eq_ignore_ascii_case(ground_name)
                        || l.class.eq_ignore_ascii_case(ground_name)
                })
                .map(|l| l.id)
                .collect();
            if ground_ids.is_empty() && matches!(scale_from, ScaleFrom::CameraHeight { .. }) {
                return Err(unsupported(format!(
                    "--scale-from {request}: the label table has no label named {ground_name:?} \
                     for the ground plane; pass --ground-label with a label's name or class"
                )));
            }
            let ground: Vec<Vector3<f64>> = reconstruction
                .points
                .iter()
                .zip(&votes.labels)
                .filter(|(_, l)| l.is_some_and(|l| ground_ids.contains(&l)))
                .map(|(p, _)| p.position)
                .collect();
            let report = similarity_for(reconstruction, &ground, scale_from, request)?;
            scaled = reconstruction.transformed(&report.similarity);
            (&scaled, Some(report))
        }
    };
    generator["scale"] = serde_json::to_value(&scale).unwrap_or(serde_json::Value::Null);
    for (frame, shot) in frames.iter_mut().zip(&reconstruction.shots) {
        frame.camera_from_world = shot.pose;
    }

    let cloud: PointCloud = reconstruction.labelled_point_cloud(&votes.labels);
    let prepared = TargetCloud::new(&cloud.positions, &cloud.labels, &table.instance_mask())
        .map_err(|e| ConvertError::Geometry {
            shot: String::new(),
            source: e,
        })?;
    let splat = if options.auto_splat {
        choose_splat_radius(&prepared, &camera, reconstruction.shots.len(), |i| {
            let shot = &reconstruction.shots[i];
            let (mut labels, _) = read_labels(labels_dir, shot, &camera, options.resize_labels)?;
            apply_mask(&mut labels.data, mask);
            Ok((shot.name.clone(), shot.pose, labels.data))
        })?
    } else {
        SplatChoice::given(&camera, options.targets.splat_radius)
    };
    generator["splat"] = serde_json::to_value(&splat).unwrap_or(serde_json::Value::Null);
    let target_options = TargetOptions {
        splat_radius: splat.radius,
    };
    let ignore = table.ignore_mask();

    // Pass 2: frames.
    let mut writer = DatasetWriter::create(
        out,
        DatasetSpec {
            name: options.name.clone().unwrap_or_else(|| "imported".into()),
            description: format!(
                "imported from {}: targets projected from the voted point cloud, stored as depth",
                source.display()
            ),
            camera,
            labels: table.clone(),
            image_format: ImageFormat::Png,
            depth_encoding: options.depth_encoding,
            generator,
        },
    )?;
    let mut mask_bytes = 0;
    if let Some(mask) = mask {
        mask_bytes = writer.write_mask(mask)?;
    }
    let bytes = AtomicU64::new(0);
    let instance_pixels = AtomicUsize::new(0);
    let target_pixels = AtomicUsize::new(0);
    let ignore_pixels = AtomicUsize::new(0);
    let masked_pixels = AtomicUsize::new(0);
    let written = AtomicUsize::new(0);
    reconstruction.shots.par_iter().zip(&frames).try_for_each(
        |(shot, frame)| -> Result<(), ConvertError> {
            let (labels, _) = read_labels(labels_dir, shot, &camera, options.resize_labels)?;
            let rgb = read_rgb(&images_dir.join(&shot.name), shot, &camera)?;
            let mut masked = labels.data.clone();
            apply_mask(&mut masked, mask);
            let targets = prepared
                .project(&camera, &shot.pose, &masked, &target_options)
                .map_err(|source| ConvertError::Geometry {
                    shot: shot.name.clone(),
                    source,
                })?;
            instance_pixels.fetch_add(targets.counts.instance_pixels, Ordering::Relaxed);
            target_pixels.fetch_add(targets.counts.target_pixels, Ordering::Relaxed);
            masked_pixels.fetch_add(
                masked.iter().filter(|&&l| l == MASKED).count(),
                Ordering::Relaxed,
            );
            ignore_pixels.fetch_add(
                masked
                    .iter()
                    .filter(|&&l| ignore.get(usize::from(l)).copied().unwrap_or(false))
                    .count(),
                Ordering::Relaxed,
            );
            let depth = targets_to_depth(&targets, &shot.pose.centre_in_world());
            let n = writer.write_frame(&frame.name, &rgb, &labels, &depth)?;
            bytes.fetch_add(n, Ordering::Relaxed);
            progress(
                ImportStage::Frames,
                written.fetch_add(1, Ordering::Relaxed) + 1,
                shots,
            );
            Ok(())
        },
    )?;
    let n = writer.finish(&frames, Some(&cloud))?;
    Ok(ImportSummary {
        frames: frames.len(),
        points: reconstruction.points.len(),
        labelled_points: votes.labelled,
        unseen_points: votes.unseen,
        ambiguous_points: votes.ambiguous,
        label_table: table,
        label_table_built: built,
        instance_pixels: instance_pixels.into_inner(),
        target_pixels: target_pixels.into_inner(),
        bytes: bytes.into_inner() + n + mask_bytes,
        splat,
        ignore_pixels: ignore_pixels.into_inner(),
        masked_pixels: masked_pixels.into_inner(),
        labels_resized,
        scale,
    })
}
