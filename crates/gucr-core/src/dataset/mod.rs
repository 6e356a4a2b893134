//! The dataset folder: panoramas with poses, label images and depth.
//!
//! Layout (documented for users in `docs/dataset.md`):
//!
//! ```text
//! <root>/
//!   dataset.json     DatasetInfo: format version, image format, depth encoding, frame count
//!   camera.json      the Camera (serde form of gucr_core::Camera)
//!   labels.json      the LabelTable (dense ids 0..L-1: classes, then instances)
//!   poses.json       per frame: name, camera_from_world and world_from_camera
//!   images/<name>.png|jpg   8-bit RGB
//!   labels/<name>.png       16-bit grey PNG of label ids
//!   depth/<name>.png        16-bit grey PNG, log-encoded distance along the ray
//!   points.ply       optional labelled point cloud (binary PLY, see crate::ply)
//!   mask.png         optional 8-bit grey mask of the frame size: 0 = masked
//!                    (ego vehicle, always-wrong pixels), anything else = kept
//! ```
//!
//! Masked pixels (see [`Dataset::load_mask`]) get no training target, no
//! loss and are not scored; void labels ([`crate::labels`]) likewise.
//!
//! Scene coordinates are not stored: [`scene_coordinates`] derives them from
//! depth, camera and pose. [`Dataset::open`] checks every metadata file (a
//! frame's own images are checked when loaded, so one missing or corrupt
//! image fails that frame only; [`Dataset::check_frame_files`] checks them
//! all up front); the `load_*` methods check each image's existence, format,
//! size and (labels) that every id is in the table. Every error names the
//! file and says what is wrong.

mod planes;
pub mod split;

use std::fs;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, ExtendedColorType, ImageEncoder};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::Camera;
use crate::error::GeometryError;
use crate::labels::{LabelId, LabelTable};
use crate::ply::{self, PlyError};
use crate::pointcloud::PointCloud;
use crate::rigid::Pose;

pub use planes::{
    DepthImage, LabelImage, NO_DEPTH, Plane, RgbImage, SceneCoordinateImage, rgb_from_dynamic,
};
pub(crate) use planes::{LabelPngFailure, decode_label_png};

/// The `format` string of `dataset.json`.
pub const DATASET_FORMAT: &str = "gucr-dataset";
/// The dataset layout version this code reads and writes.
pub const DATASET_VERSION: u32 = 1;

const INFO_FILE: &str = "dataset.json";
const CAMERA_FILE: &str = "camera.json";
const LABELS_FILE: &str = "labels.json";
const POSES_FILE: &str = "poses.json";
const POINTS_FILE: &str = "points.ply";
/// The mask file of a dataset (see the module docs).
pub const MASK_FILE: &str = "mask.png";
const IMAGES_DIR: &str = "images";
const LABELS_DIR: &str = "labels";
const DEPTH_DIR: &str = "depth";

/// The sentence stored in `poses.json` that says which pose is which.
pub const POSE_CONVENTION: &str = "camera_from_world maps a world point into the camera frame: \
x_cam = R x_world + t (camera x right, y down, z forward; world metres, z up). \
world_from_camera is its inverse: its translation is the camera centre in the world.";

/// Errors of dataset reading and writing. Every variant names the file.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or folder could not be read or written (permissions, full disk).
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file the dataset needs does not exist: the folder is not a dataset,
    /// was copied incompletely, or a frame listed in `poses.json` lacks an
    /// image. Re-create or re-copy the dataset.
    #[error("{}: missing {what}", path.display())]
    Missing {
        /// The file that should exist.
        path: PathBuf,
        /// What it should hold.
        what: String,
    },
    /// A JSON file does not parse or does not have the expected fields
    /// (including NaN or null numbers, which JSON cannot hold).
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        source: serde_json::Error,
    },
    /// A file parses but its content is invalid (unsupported version, a
    /// non-finite pose, poses that are not each other's inverse, duplicate
    /// frame names, label ids that are not dense, ...).
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An image file cannot be decoded: it is truncated, corrupt or not an
    /// image. Re-create the dataset or re-copy the file.
    #[error("{}: cannot decode image (truncated or corrupt?): {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// An image has another size than `camera.json` says.
    #[error(
        "{}: image is {actual_width}x{actual_height} but camera.json says {expected_width}x{expected_height}",
        path.display()
    )]
    WrongSize {
        /// The file.
        path: PathBuf,
        /// Width from the camera.
        expected_width: u32,
        /// Height from the camera.
        expected_height: u32,
        /// Width of the file.
        actual_width: u32,
        /// Height of the file.
        actual_height: u32,
    },
    /// An image has the wrong pixel format (e.g. an 8-bit label image).
    #[error("{}: pixel format is {actual}, expected {expected}", path.display())]
    WrongPixelFormat {
        /// The file.
        path: PathBuf,
        /// What the dataset needs.
        expected: &'static str,
        /// What the file holds.
        actual: String,
    },
    /// A label image holds an id that `labels.json` does not list.
    #[error(
        "{}: pixel ({col}, {row}) has label id {id}, but labels.json has ids 0..{table_len}",
        path.display()
    )]
    LabelNotInTable {
        /// The file.
        path: PathBuf,
        /// The id found.
        id: LabelId,
        /// Column of the first such pixel.
        col: u32,
        /// Row of the first such pixel.
        row: u32,
        /// Number of labels in the table.
        table_len: usize,
    },
    /// The writer was given a frame whose images do not match the camera or
    /// each other.
    #[error("frame {frame}: {reason}")]
    BadFrame {
        /// The frame name.
        frame: String,
        /// What is wrong.
        reason: String,
    },
    /// The writer's target folder already holds a dataset. Choose another
    /// folder or delete it first.
    #[error("{}: a dataset already exists here; delete it or choose another folder", path.display())]
    AlreadyExists {
        /// The existing `dataset.json`.
        path: PathBuf,
    },
    /// The point cloud file is unreadable (see [`PlyError`]).
    #[error(transparent)]
    Ply(#[from] PlyError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// How RGB images are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ImageFormat {
    /// Lossless 8-bit RGB PNG (`.png`).
    Png,
    /// Baseline JPEG (`.jpg`) at a quality of 1-100.
    Jpeg {
        /// Encoder quality, 1-100.
        quality: u8,
    },
}

impl ImageFormat {
    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Jpeg { .. } => "jpg",
        }
    }
}

/// How depth is stored in the 16-bit depth PNGs.
///
/// `Log16`: value 0 means no surface (sky); a value `v` in `1..=65535` means
/// `depth = min_m * (max_m / min_m)^((v - 1) / 65534)` metres. The relative
/// step is `ln(max_m / min_m) / 65534` (1.76e-4 for the defaults 0.05-5000 m),
/// so the rounding error is under 0.9 mm at 10 m and 9 mm at 100 m; depths
/// outside the range are clamped to it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum DepthEncoding {
    /// Logarithmic 16-bit depth (see the type docs).
    Log16 {
        /// Depth of code 1, metres.
        min_m: f64,
        /// Depth of code 65535, metres.
        max_m: f64,
    },
}

impl Default for DepthEncoding {
    fn default() -> Self {
        Self::Log16 {
            min_m: 0.05,
            max_m: 5000.0,
        }
    }
}

impl DepthEncoding {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), String> {
        let Self::Log16 { min_m, max_m } = *self;
        if min_m.is_finite() && max_m.is_finite() && min_m > 0.0 && max_m > min_m {
            Ok(())
        } else {
            Err(format!(
                "depth encoding needs 0 < min_m < max_m, got min_m={min_m}, max_m={max_m}"
            ))
        }
    }

    /// The 16-bit code of a depth in metres (0 for no surface: non-positive or
    /// non-finite depth).
    #[inline]
    pub fn encode(&self, depth_m: f32) -> u16 {
        let Self::Log16 { min_m, max_m } = *self;
        if !(depth_m.is_finite() && depth_m > 0.0) {
            return 0;
        }
        let d = f64::from(depth_m).clamp(min_m, max_m);
        let x = (d / min_m).ln() / (max_m / min_m).ln();
        1 + (x * 65534.0).round() as u16
    }

    /// The depth in metres of a 16-bit code ([`NO_DEPTH`] for 0).
    #[inline]
    pub fn decode(&self, code: u16) -> f32 {
        let Self::Log16 { min_m, max_m } = *self;
        if code == 0 {
            return NO_DEPTH;
        }
        let x = f64::from(code - 1) / 65534.0;
        (min_m * (max_m / min_m).powf(x)) as f32
    }
}

/// `dataset.json`: what the folder holds and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Always [`DATASET_FORMAT`].
    pub format: String,
    /// Layout version, [`DATASET_VERSION`].
    pub version: u32,
    /// A short name, e.g. `database` or `queries/track`.
    pub name: String,
    /// Free text: what the set is.
    pub description: String,
    /// How RGB images are stored.
    pub image_format: ImageFormat,
    /// How depth is stored.
    pub depth_encoding: DepthEncoding,
    /// Number of frames in `poses.json`.
    pub frame_count: usize,
    /// The point cloud file, relative to the root, if any.
    pub point_cloud: Option<String>,
    /// Free-form provenance (generator, preset, seed, ...).
    #[serde(default)]
    pub generator: serde_json::Value,
    /// The mask file, relative to the root ([`MASK_FILE`]), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<String>,
}

/// A mask: one byte per pixel, 0 = masked (no target, no loss, not scored),
/// anything else = kept.
pub type MaskImage = Plane<u8>;

/// Decodes an image within the resource policy ([`crate::limits`]): a shape
/// over the limits is [`DatasetError::Invalid`], undecodable data
/// [`DatasetError::Decode`].
fn decode_within_limits<R: std::io::BufRead + std::io::Seek>(
    reader: image::ImageReader<R>,
    path: &Path,
    what: &str,
) -> Result<DynamicImage, DatasetError> {
    crate::limits::decode_image(reader, what).map_err(|e| match e {
        crate::limits::DecodeFailure::Limit(limit) => invalid_file(path, limit.to_string()),
        crate::limits::DecodeFailure::Image(source) => DatasetError::Decode {
            path: path.to_path_buf(),
            source,
        },
    })
}

fn invalid_file(path: &Path, reason: String) -> DatasetError {
    DatasetError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

/// What a file that is not a regular file is, for messages.
fn describe_file_type(file_type: fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt as _;
        if file_type.is_fifo() {
            return "a FIFO";
        }
        if file_type.is_char_device() || file_type.is_block_device() {
            return "a device";
        }
        if file_type.is_socket() {
            return "a socket";
        }
    }
    if file_type.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

/// Reads a mask PNG (any single-channel or colour PNG: a pixel is masked
/// where its grey value is 0) and checks it is `width x height`.
///
/// # Errors
/// [`DatasetError::Missing`], [`DatasetError::Decode`] or
/// [`DatasetError::WrongSize`], naming the file.
pub fn read_mask(path: &Path, width: u32, height: u32) -> Result<MaskImage, DatasetError> {
    let mask = read_mask_any_size(path)?;
    if (mask.width, mask.height) != (width, height) {
        return Err(DatasetError::WrongSize {
            path: path.to_path_buf(),
            expected_width: width,
            expected_height: height,
            actual_width: mask.width,
            actual_height: mask.height,
        });
    }
    Ok(mask)
}

/// Reads a mask PNG of any size (as [`read_mask`], without the size check):
/// for a mask given beside query images, which is sampled at each grid
/// over the frame ([`Plane::sample_nearest`]).
pub fn read_mask_any_size(path: &Path) -> Result<MaskImage, DatasetError> {
    let img = image::ImageReader::open(path)
        .map_err(|source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                DatasetError::Missing {
                    path: path.to_path_buf(),
                    what: "mask image (8-bit grey PNG, 0 = masked)".into(),
                }
            } else {
                DatasetError::Io {
                    path: path.to_path_buf(),
                    source,
                }
            }
        })?
        .with_guessed_format()
        .map_err(io_err(path))?;
    let img = decode_within_limits(img, path, "mask image")?;
    let grey = img.to_luma8();
    Ok(MaskImage {
        width: grey.width(),
        height: grey.height(),
        data: grey.into_raw(),
    })
}

/// One frame: its name (the file stem of its images) and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// File stem, e.g. `000042`.
    pub name: String,
    /// The pose, world to camera.
    pub camera_from_world: Pose,
}

impl Frame {
    /// The inverse pose (its translation is the camera centre).
    pub fn world_from_camera(&self) -> Pose {
        self.camera_from_world.inverse()
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct PoseEntry {
    name: String,
    camera_from_world: Pose,
    world_from_camera: Pose,
}

#[derive(Debug, Serialize, Deserialize)]
struct PosesFile {
    convention: String,
    frames: Vec<PoseEntry>,
}

/// An opened dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    info: DatasetInfo,
    camera: Camera,
    labels: LabelTable,
    frames: Vec<Frame>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T, DatasetError> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(DatasetError::Missing {
                path: path.to_path_buf(),
                what: what.to_string(),
            });
        }
        Err(source) => {
            return Err(DatasetError::Io {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    serde_json::from_slice(&bytes).map_err(|source| DatasetError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Checks that a label table has dense, unique ids `0..L-1` in order.
fn check_labels(table: &LabelTable, path: &Path) -> Result<(), DatasetError> {
    if table.is_empty() {
        return Err(DatasetError::Invalid {
            path: path.to_path_buf(),
            reason: "the label table is empty".into(),
        });
    }
    for (i, l) in table.labels.iter().enumerate() {
        if l.ignore && l.is_instance {
            return Err(DatasetError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "label {} ({}) is both an instance and ignore (void); a void label has no \
                     scene coordinates: set one of the two to false",
                    l.id, l.name
                ),
            });
        }
        if usize::from(l.id) != i {
            return Err(DatasetError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "label ids must be dense and in order 0..{}: entry {i} ({}) has id {}",
                    table.len(),
                    l.name,
                    l.id
                ),
            });
        }
    }
    Ok(())
}

/// The frame name of an image name: without its extension, every character
/// outside `[A-Za-z0-9_.-]` (a `/` of a sub-folder, say) replaced by `_`.
pub fn frame_name(image_name: &str) -> String {
    let stem = Path::new(image_name).with_extension("");
    let mut name: String = stem
        .to_string_lossy()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() || name.starts_with('.') {
        name.insert(0, '_');
    }
    name.truncate(200);
    name
}

fn check_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 200
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !name.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "frame name {name:?} must be 1-200 characters of [A-Za-z0-9_.-], not starting with '.'"
        ))
    }
}

fn check_pose(pose: &Pose) -> Result<(), String> {
    if !pose.is_finite() {
        return Err("pose holds NaN or infinity".into());
    }
    let m = pose.rotation.matrix();
    let orthogonality = (m.transpose() * m - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if orthogonality > 1e-6 || (m.determinant() - 1.0).abs() > 1e-6 {
        return Err("rotation is not a proper rotation".into());
    }
    Ok(())
}

impl Dataset {
    /// Opens a dataset folder and checks its dataset-level files
    /// (`dataset.json`, `camera.json`, `labels.json`, `poses.json` and the
    /// point cloud it lists). A frame's own files are checked when they are
    /// loaded, so that one missing image fails that frame only (a batch goes
    /// on); [`check_frame_files`](Self::check_frame_files) checks them all
    /// up front.
    #[allow(
        clippy::too_many_lines,
        reason = "a reader that checks the dataset format field by field, each check with its own error naming the file"
    )]
    pub fn open(root: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let root = root.as_ref().to_path_buf();
        if !root.is_dir() {
            return Err(DatasetError::Missing {
                path: root,
                what: "dataset folder".into(),
            });
        }
        let info_path = root.join(INFO_FILE);
        let info: DatasetInfo = read_json(&info_path, "dataset description (dataset.json)")?;
        let invalid = |path: &Path, reason: String| DatasetError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        if info.format != DATASET_FORMAT {
            return Err(invalid(
                &info_path,
                format!("format is {:?}, expected {DATASET_FORMAT:?}", info.format),
            ));
        }
        if info.version != DATASET_VERSION {
            return Err(invalid(
                &info_path,
                format!(
                    "layout version {} is not supported (this gucr reads {DATASET_VERSION})",
                    info.version
                ),
            ));
        }
        info.depth_encoding
            .validate()
            .map_err(|r| invalid(&info_path, r))?;
        if let ImageFormat::Jpeg { quality } = info.image_format
            && !(1..=100).contains(&quality)
        {
            return Err(invalid(
                &info_path,
                format!("JPEG quality {quality} not in 1-100"),
            ));
        }

        let camera_path = root.join(CAMERA_FILE);
        let camera: Camera = read_json(&camera_path, "camera model (camera.json)")?;
        camera
            .validate()
            .map_err(|e| invalid(&camera_path, e.to_string()))?;

        let labels_path = root.join(LABELS_FILE);
        let labels: LabelTable = read_json(&labels_path, "label table (labels.json)")?;
        check_labels(&labels, &labels_path)?;

        let poses_path = root.join(POSES_FILE);
        let poses: PosesFile = read_json(&poses_path, "frame poses (poses.json)")?;
        if poses.frames.len() != info.frame_count {
            return Err(invalid(
                &poses_path,
                format!(
                    "lists {} frames but dataset.json says frame_count = {}",
                    poses.frames.len(),
                    info.frame_count
                ),
            ));
        }
        let mut seen = std::collections::HashSet::new();
        let mut frames = Vec::with_capacity(poses.frames.len());
        for (i, entry) in poses.frames.into_iter().enumerate() {
            let ctx =
                |r: String| invalid(&poses_path, format!("frame {i} ({:?}): {r}", entry.name));
            check_name(&entry.name).map_err(ctx)?;
            if !seen.insert(entry.name.clone()) {
                return Err(ctx("the name appears twice".into()));
            }
            check_pose(&entry.camera_from_world)
                .map_err(|r| ctx(format!("camera_from_world: {r}")))?;
            check_pose(&entry.world_from_camera)
                .map_err(|r| ctx(format!("world_from_camera: {r}")))?;
            let product = entry.world_from_camera.compose(&entry.camera_from_world);
            let scale = 1.0 + entry.camera_from_world.translation.norm();
            if product.rotation_error_deg(&Pose::identity()) > 1e-4
                || product.translation.norm() > 1e-6 * scale
            {
                return Err(ctx(
                    "world_from_camera is not the inverse of camera_from_world".into(),
                ));
            }
            frames.push(Frame {
                name: entry.name,
                camera_from_world: entry.camera_from_world,
            });
        }
        let dataset = Self {
            root,
            info,
            camera,
            labels,
            frames,
        };
        if let Some(rel) = &dataset.info.point_cloud {
            let path = dataset.root.join(rel);
            if !path.is_file() {
                return Err(DatasetError::Missing {
                    path,
                    what: "point cloud listed in dataset.json".into(),
                });
            }
        }
        if let Some(rel) = &dataset.info.mask {
            let path = dataset.root.join(rel);
            if !path.is_file() {
                return Err(DatasetError::Missing {
                    path,
                    what: "mask listed in dataset.json".into(),
                });
            }
        }
        Ok(dataset)
    }

    /// Checks that every frame's RGB, label and depth files exist; the
    /// error names the first missing one.
    pub fn check_frame_files(&self) -> Result<(), DatasetError> {
        for i in 0..self.frames.len() {
            for (path, what) in [
                (self.rgb_path(i), "RGB image"),
                (self.labels_path(i), "label image"),
                (self.depth_path(i), "depth image"),
            ] {
                if !path.is_file() {
                    return Err(self.missing_frame_file(i, path, what));
                }
            }
        }
        Ok(())
    }

    /// The error for a missing file of frame `index`.
    fn missing_frame_file(&self, index: usize, path: PathBuf, what: &str) -> DatasetError {
        DatasetError::Missing {
            path,
            what: format!(
                "{what} of frame {:?} listed in poses.json (restore the file from the original \
                 dataset, or re-create the dataset)",
                self.frames[index].name
            ),
        }
    }

    /// Reads a frame file's bytes; a missing file is [`DatasetError::Missing`].
    fn read_frame_file(
        &self,
        index: usize,
        path: &Path,
        what: &str,
    ) -> Result<Vec<u8>, DatasetError> {
        // A FIFO, a device or a link to one (`/dev/zero`) would block or
        // never end: only regular files are read (links are followed).
        match fs::metadata(path) {
            Ok(meta) if !meta.is_file() => {
                return Err(invalid_file(
                    path,
                    format!(
                        "the {what} is not a regular file ({}): replace it with the image file",
                        describe_file_type(meta.file_type())
                    ),
                ));
            }
            // Read whole: bounded by the same policy as query images.
            Ok(meta) => crate::limits::IMAGE_FILE_BYTES
                .check(meta.len(), what)
                .map_err(|e| invalid_file(path, e.to_string()))?,
            Err(_) => {}
        }
        match fs::read(path) {
            Ok(bytes) => Ok(bytes),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                Err(self.missing_frame_file(index, path.to_path_buf(), what))
            }
            Err(source) => Err(DatasetError::Io {
                path: path.to_path_buf(),
                source,
            }),
        }
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `dataset.json`.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// The camera of every frame.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The label table.
    pub fn labels(&self) -> &LabelTable {
        &self.labels
    }

    /// All frames, in order.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// The index of the frame called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The path of frame `index`'s RGB image.
    pub fn rgb_path(&self, index: usize) -> PathBuf {
        rgb_path(&self.root, &self.frames[index].name, self.info.image_format)
    }

    /// The path of frame `index`'s label image.
    pub fn labels_path(&self, index: usize) -> PathBuf {
        labels_path(&self.root, &self.frames[index].name)
    }

    /// The path of frame `index`'s depth image.
    pub fn depth_path(&self, index: usize) -> PathBuf {
        depth_path(&self.root, &self.frames[index].name)
    }

    fn decode(&self, index: usize, path: &Path, what: &str) -> Result<DynamicImage, DatasetError> {
        let bytes = self.read_frame_file(index, path, what)?;
        let reader = image::ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(io_err(path))?;
        let img = decode_within_limits(reader, path, what)?;
        let (w, h) = (img.width(), img.height());
        if (w, h) != (self.camera.width(), self.camera.height()) {
            return Err(DatasetError::WrongSize {
                path: path.to_path_buf(),
                expected_width: self.camera.width(),
                expected_height: self.camera.height(),
                actual_width: w,
                actual_height: h,
            });
        }
        Ok(img)
    }

    /// Loads frame `index`'s RGB image (8-bit RGB; checks its size).
    pub fn load_rgb(&self, index: usize) -> Result<RgbImage, DatasetError> {
        let path = self.rgb_path(index);
        let img = self.decode(index, &path, "RGB image")?;
        if !matches!(img, DynamicImage::ImageRgb8(_)) {
            return Err(DatasetError::WrongPixelFormat {
                path,
                expected: "8-bit RGB",
                actual: format!("{:?}", img.color()),
            });
        }
        Ok(rgb_from_dynamic(img))
    }

    fn load_u16(&self, index: usize, path: &Path, what: &str) -> Result<Plane<u16>, DatasetError> {
        let img = self.decode(index, path, what)?;
        let DynamicImage::ImageLuma16(buf) = img else {
            return Err(DatasetError::WrongPixelFormat {
                path: path.to_path_buf(),
                expected: "16-bit greyscale",
                actual: format!("{:?}", img.color()),
            });
        };
        let (w, h) = buf.dimensions();
        Ok(Plane {
            width: w,
            height: h,
            data: buf.into_raw(),
        })
    }

    /// Loads frame `index`'s label image (a single-channel 16- or 8-bit
    /// PNG, decoded by the one label PNG decoder of [`planes`]); checks its
    /// format, size and that every id is in the label table.
    pub fn load_labels(&self, index: usize) -> Result<LabelImage, DatasetError> {
        let path = self.labels_path(index);
        let plane = decode_label_png(&path).map_err(|failure| match failure {
            LabelPngFailure::Open(source) if source.kind() == std::io::ErrorKind::NotFound => {
                self.missing_frame_file(index, path.clone(), "label image")
            }
            LabelPngFailure::Open(source) => DatasetError::Io {
                path: path.clone(),
                source,
            },
            LabelPngFailure::Decode(source) => DatasetError::Decode {
                path: path.clone(),
                source,
            },
            LabelPngFailure::ColourType(_) | LabelPngFailure::NotPng(_) => {
                DatasetError::WrongPixelFormat {
                    path: path.clone(),
                    expected: "single-channel 16-bit (or 8-bit) grey PNG of label ids",
                    actual: failure.reason(),
                }
            }
            LabelPngFailure::Shape(reason) => DatasetError::Invalid {
                path: path.clone(),
                reason,
            },
        })?;
        let (w, h) = (plane.width, plane.height);
        if (w, h) != (self.camera.width(), self.camera.height()) {
            return Err(DatasetError::WrongSize {
                path,
                expected_width: self.camera.width(),
                expected_height: self.camera.height(),
                actual_width: w,
                actual_height: h,
            });
        }
        let n = self.labels.len();
        if let Some(at) = plane.data.iter().position(|&id| usize::from(id) >= n) {
            return Err(DatasetError::LabelNotInTable {
                path,
                id: plane.data[at],
                col: (at % plane.width as usize) as u32,
                row: (at / plane.width as usize) as u32,
                table_len: n,
            });
        }
        Ok(plane)
    }

    /// The dataset's mask ([`MaskImage`], 0 = masked), if `dataset.json`
    /// lists one; checks its size against the camera.
    pub fn load_mask(&self) -> Result<Option<MaskImage>, DatasetError> {
        match &self.info.mask {
            None => Ok(None),
            Some(rel) => read_mask(
                &self.root.join(rel),
                self.camera.width(),
                self.camera.height(),
            )
            .map(Some),
        }
    }

    /// Loads frame `index`'s depth (metres along each ray, [`NO_DEPTH`] for
    /// sky); checks its format and size.
    pub fn load_depth(&self, index: usize) -> Result<DepthImage, DatasetError> {
        let path = self.depth_path(index);
        let plane = self.load_u16(index, &path, "depth image")?;
        let enc = self.info.depth_encoding;
        Ok(DepthImage {
            width: plane.width,
            height: plane.height,
            data: plane.data.iter().map(|&c| enc.decode(c)).collect(),
        })
    }

    /// Scene coordinates of frame `index`, from its depth.
    pub fn load_scene_coordinates(
        &self,
        index: usize,
    ) -> Result<SceneCoordinateImage, DatasetError> {
        let depth = self.load_depth(index)?;
        scene_coordinates(&depth, &self.camera, &self.frames[index].camera_from_world).map_err(
            |e| DatasetError::Invalid {
                path: self.depth_path(index),
                reason: e.to_string(),
            },
        )
    }

    /// The point cloud, if the dataset has one (`None` otherwise).
    pub fn load_point_cloud(&self) -> Result<Option<PointCloud>, DatasetError> {
        let Some(rel) = &self.info.point_cloud else {
            return Ok(None);
        };
        let path = self.root.join(rel);
        let cloud = ply::read_ply(&path)?;
        let n = self.labels.len();
        if let Some(i) = cloud.labels.iter().position(|&l| usize::from(l) >= n) {
            return Err(DatasetError::Invalid {
                path,
                reason: format!(
                    "point {i} has label id {}, but labels.json has ids 0..{n}",
                    cloud.labels[i]
                ),
            });
        }
        Ok(Some(cloud))
    }
}

fn rgb_path(root: &Path, name: &str, format: ImageFormat) -> PathBuf {
    root.join(IMAGES_DIR)
        .join(format!("{name}.{}", format.extension()))
}

fn labels_path(root: &Path, name: &str) -> PathBuf {
    root.join(LABELS_DIR).join(format!("{name}.png"))
}

fn depth_path(root: &Path, name: &str) -> PathBuf {
    root.join(DEPTH_DIR).join(format!("{name}.png"))
}

/// Scene coordinates (world frame) of every pixel from depth along the rays:
/// `X = C + d * R^T b` with `b` the pixel's bearing, `C` the camera centre.
/// Pixels without depth get NaN.
pub fn scene_coordinates(
    depth: &DepthImage,
    camera: &Camera,
    camera_from_world: &Pose,
) -> Result<SceneCoordinateImage, GeometryError> {
    if (depth.width, depth.height) != (camera.width(), camera.height()) {
        return Err(GeometryError::WrongShape {
            what: "depth image",
            expected: format!("{}x{} (the camera)", camera.width(), camera.height()),
            actual: format!("{}x{}", depth.width, depth.height),
        });
    }
    if !camera_from_world.is_finite() {
        return Err(GeometryError::NonFinite {
            what: "camera_from_world",
            index: 0,
        });
    }
    let table = camera.bearing_table();
    let world_from_camera = camera_from_world.inverse();
    let centre = world_from_camera.translation;
    let r = world_from_camera.rotation;
    let w = depth.width as usize;
    let mut out = Plane::filled(depth.width, depth.height, [f32::NAN; 3]);
    for (i, (&d, o)) in depth.data.iter().zip(out.data.iter_mut()).enumerate() {
        if d > 0.0 && d.is_finite() {
            let b = table.get((i % w) as u32, (i / w) as u32);
            let p: Vector3<f64> = centre + r * (b * f64::from(d));
            *o = [p.x as f32, p.y as f32, p.z as f32];
        }
    }
    Ok(out)
}

/// Scene coordinates on a coarser grid (a network's output): for each pixel
/// of `grid` (the image's camera resized, e.g. `camera.resized(w / s, h / s)`),
/// the depth of the full-resolution pixel under its centre, placed along the
/// grid pixel's own bearing: `X = C + d * R^T b_grid`.
///
/// Taking the full-resolution pixel's scene coordinate instead would put the
/// truth half a source pixel off the grid pixel's centre whenever the scale
/// is even (0.35 degrees at 512x256), which biases anything scored or
/// trained against it. The trainer's targets follow the same rule. Grid
/// pixels over no depth get NaN.
pub fn scene_coordinates_at(
    depth: &DepthImage,
    grid: &Camera,
    camera_from_world: &Pose,
) -> Result<SceneCoordinateImage, GeometryError> {
    if !camera_from_world.is_finite() {
        return Err(GeometryError::NonFinite {
            what: "camera_from_world",
            index: 0,
        });
    }
    let (tw, th) = (u64::from(depth.width), u64::from(depth.height));
    let (w, h) = (u64::from(grid.width()), u64::from(grid.height()));
    if tw == 0 || th == 0 {
        return Err(GeometryError::WrongShape {
            what: "depth image",
            expected: "at least 1x1".into(),
            actual: format!("{tw}x{th}"),
        });
    }
    let table = grid.bearing_table();
    let world_from_camera = camera_from_world.inverse();
    let (centre, r) = (world_from_camera.translation, world_from_camera.rotation);
    let mut out = Plane::filled(grid.width(), grid.height(), [f32::NAN; 3]);
    for row in 0..h {
        let sr = ((2 * row + 1) * th / (2 * h)).min(th - 1);
        for col in 0..w {
            let sc = ((2 * col + 1) * tw / (2 * w)).min(tw - 1);
            let d = depth.data[(sr * tw + sc) as usize];
            if d > 0.0 && d.is_finite() {
                let b = table.get(col as u32, row as u32);
                let p: Vector3<f64> = centre + r * (b * f64::from(d));
                out.data[(row * w + col) as usize] = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
    }
    Ok(out)
}

fn encode_png(bytes: &[u8], w: u32, h: u32, color: ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    // Encoding into memory cannot fail for a buffer of the right size.
    let _ = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(bytes, w, h, color);
    out
}

/// Encodes an RGB image in the given format.
pub fn encode_rgb(image: &RgbImage, format: ImageFormat) -> Vec<u8> {
    let raw: Vec<u8> = image.data.iter().flatten().copied().collect();
    match format {
        ImageFormat::Png => encode_png(&raw, image.width, image.height, ExtendedColorType::Rgb8),
        ImageFormat::Jpeg { quality } => {
            let mut out = Vec::new();
            let _ = JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100)).write_image(
                &raw,
                image.width,
                image.height,
                ExtendedColorType::Rgb8,
            );
            out
        }
    }
}

/// Encodes 16-bit values as a greyscale PNG.
pub fn encode_u16_png(plane: &Plane<u16>) -> Vec<u8> {
    let raw: Vec<u8> = plane.data.iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode_png(&raw, plane.width, plane.height, ExtendedColorType::L16)
}

/// What a [`DatasetWriter`] needs to know up front.
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    /// Short name, see [`DatasetInfo::name`].
    pub name: String,
    /// Free text.
    pub description: String,
    /// The camera of every frame.
    pub camera: Camera,
    /// The label table (dense ids).
    pub labels: LabelTable,
    /// How RGB is stored.
    pub image_format: ImageFormat,
    /// How depth is stored.
    pub depth_encoding: DepthEncoding,
    /// Provenance, stored in `dataset.json`.
    pub generator: serde_json::Value,
}

/// Writes a dataset folder: frames first (from any number of threads), then
/// [`DatasetWriter::finish`] writes the metadata. `dataset.json` is written
/// last, so a folder without it is an incomplete write.
#[derive(Debug)]
pub struct DatasetWriter {
    root: PathBuf,
    spec: DatasetSpec,
    mask: bool,
}

impl DatasetWriter {
    /// Creates the folder and its sub-folders. Fails if it already holds a
    /// `dataset.json`.
    pub fn create(root: impl AsRef<Path>, spec: DatasetSpec) -> Result<Self, DatasetError> {
        let root = root.as_ref().to_path_buf();
        let info = root.join(INFO_FILE);
        if info.exists() {
            return Err(DatasetError::AlreadyExists { path: info });
        }
        spec.camera.validate().map_err(|e| DatasetError::Invalid {
            path: root.join(CAMERA_FILE),
            reason: e.to_string(),
        })?;
        check_labels(&spec.labels, &root.join(LABELS_FILE))?;
        spec.depth_encoding
            .validate()
            .map_err(|reason| DatasetError::Invalid {
                path: info.clone(),
                reason,
            })?;
        for dir in [IMAGES_DIR, LABELS_DIR, DEPTH_DIR] {
            let d = root.join(dir);
            fs::create_dir_all(&d).map_err(io_err(&d))?;
        }
        Ok(Self {
            root,
            spec,
            mask: false,
        })
    }

    /// The folder being written.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Writes the dataset's mask (`mask.png`, 0 = masked) and lists it in
    /// `dataset.json`; returns the bytes written.
    ///
    /// # Errors
    /// [`DatasetError::BadFrame`] for a mask of another size than the
    /// camera, [`DatasetError::Io`] when it cannot be written.
    pub fn write_mask(&mut self, mask: &MaskImage) -> Result<u64, DatasetError> {
        let (w, h) = (self.spec.camera.width(), self.spec.camera.height());
        if (mask.width, mask.height) != (w, h) || mask.data.len() != w as usize * h as usize {
            return Err(DatasetError::BadFrame {
                frame: MASK_FILE.into(),
                reason: format!(
                    "the mask is {}x{}, the camera {w}x{h}: a mask has the frame size",
                    mask.width, mask.height
                ),
            });
        }
        let bytes = encode_png(&mask.data, w, h, ExtendedColorType::L8);
        let path = self.root.join(MASK_FILE);
        fs::write(&path, &bytes).map_err(io_err(&path))?;
        self.mask = true;
        Ok(bytes.len() as u64)
    }

    /// Hard-links (or copies) all three images of frame `index` of `source`
    /// unchanged; `source` must have this writer's camera, image format,
    /// label table and depth encoding. Returns 0 (no bytes encoded). Safe
    /// to call from several threads at once.
    ///
    /// # Errors
    /// [`DatasetError::BadFrame`] for a source of another kind, and the
    /// errors of linking.
    pub fn link_frame(&self, source: &Dataset, index: usize) -> Result<u64, DatasetError> {
        let name = &source.frames()[index].name;
        if source.camera() != &self.spec.camera
            || source.info().image_format != self.spec.image_format
            || source.labels() != &self.spec.labels
            || source.info().depth_encoding != self.spec.depth_encoding
        {
            return Err(DatasetError::BadFrame {
                frame: name.clone(),
                reason: format!(
                    "{} has another camera, image format, label table or depth encoding than \
                     the dataset being written",
                    source.root().display()
                ),
            });
        }
        for (from, to, what) in [
            (
                source.rgb_path(index),
                rgb_path(&self.root, name, self.spec.image_format),
                "RGB image",
            ),
            (
                source.labels_path(index),
                labels_path(&self.root, name),
                "label image",
            ),
            (
                source.depth_path(index),
                depth_path(&self.root, name),
                "depth image",
            ),
        ] {
            link_or_copy(&from, &to, &format!("{what} of frame {name:?}"))?;
        }
        Ok(0)
    }

    /// Checks, encodes and writes one frame's three images; returns the bytes
    /// written. Safe to call from several threads at once.
    pub fn write_frame(
        &self,
        name: &str,
        rgb: &RgbImage,
        labels: &LabelImage,
        depth: &DepthImage,
    ) -> Result<u64, DatasetError> {
        let bad = |reason: String| DatasetError::BadFrame {
            frame: name.to_string(),
            reason,
        };
        check_name(name).map_err(bad)?;
        let (w, h) = (self.spec.camera.width(), self.spec.camera.height());
        for (what, size, len) in [
            ("RGB", (rgb.width, rgb.height), rgb.data.len()),
            ("labels", (labels.width, labels.height), labels.data.len()),
            ("depth", (depth.width, depth.height), depth.data.len()),
        ] {
            if size != (w, h) || len != w as usize * h as usize {
                return Err(bad(format!(
                    "{what} image is {}x{} ({len} pixels), camera is {w}x{h}",
                    size.0, size.1
                )));
            }
        }
        let n = self.spec.labels.len();
        if let Some(&id) = labels.data.iter().find(|&&id| usize::from(id) >= n) {
            return Err(bad(format!(
                "label id {id} is not in the table of {n} labels"
            )));
        }
        let enc = self.spec.depth_encoding;
        let depth_codes = Plane {
            width: w,
            height: h,
            data: depth.data.iter().map(|&d| enc.encode(d)).collect(),
        };
        let files = [
            (
                rgb_path(&self.root, name, self.spec.image_format),
                encode_rgb(rgb, self.spec.image_format),
            ),
            (labels_path(&self.root, name), encode_u16_png(labels)),
            (depth_path(&self.root, name), encode_u16_png(&depth_codes)),
        ];
        let mut total = 0u64;
        for (path, bytes) in files {
            fs::write(&path, &bytes).map_err(io_err(&path))?;
            total += bytes.len() as u64;
        }
        Ok(total)
    }

    /// Writes frame `index` of `source` with new depth: its RGB and label
    /// files are hard-linked from `source` (copied where the file system
    /// cannot link), `depth` is encoded as [`write_frame`](Self::write_frame)
    /// does. `source` must have this writer's camera, image format and label
    /// table. Returns the bytes of the depth file written. Safe to call from
    /// several threads at once.
    pub fn write_frame_with_depth(
        &self,
        source: &Dataset,
        index: usize,
        depth: &DepthImage,
    ) -> Result<u64, DatasetError> {
        let name = &source.frames()[index].name;
        let bad = |reason: String| DatasetError::BadFrame {
            frame: name.clone(),
            reason,
        };
        if source.camera() != &self.spec.camera
            || source.info().image_format != self.spec.image_format
            || source.labels() != &self.spec.labels
        {
            return Err(bad(format!(
                "{} has another camera, image format or label table than the dataset being written",
                source.root().display()
            )));
        }
        let (w, h) = (self.spec.camera.width(), self.spec.camera.height());
        if (depth.width, depth.height) != (w, h) || depth.data.len() != w as usize * h as usize {
            return Err(bad(format!(
                "depth image is {}x{} ({} pixels), camera is {w}x{h}",
                depth.width,
                depth.height,
                depth.data.len()
            )));
        }
        for (from, to, what) in [
            (
                source.rgb_path(index),
                rgb_path(&self.root, name, self.spec.image_format),
                "RGB image",
            ),
            (
                source.labels_path(index),
                labels_path(&self.root, name),
                "label image",
            ),
        ] {
            link_or_copy(&from, &to, &format!("{what} of frame {name:?}"))?;
        }
        let enc = self.spec.depth_encoding;
        let codes = Plane {
            width: w,
            height: h,
            data: depth.data.iter().map(|&d| enc.encode(d)).collect(),
        };
        let bytes = encode_u16_png(&codes);
        let path = depth_path(&self.root, name);
        fs::write(&path, &bytes).map_err(io_err(&path))?;
        Ok(bytes.len() as u64)
    }

    /// Writes `camera.json`, `labels.json`, `poses.json`, the point cloud
    /// (if given) and finally `dataset.json`; checks that every frame's
    /// images were written. Returns the bytes written.
    pub fn finish(
        self,
        frames: &[Frame],
        point_cloud: Option<&PointCloud>,
    ) -> Result<u64, DatasetError> {
        self.finish_with(
            frames,
            point_cloud.map_or(CloudSource::None, CloudSource::Cloud),
        )
    }

    /// As [`finish`](Self::finish), with the point cloud and the mask
    /// hard-linked (or copied) from `source` when it has them, unchanged.
    pub fn finish_like(self, frames: &[Frame], source: &Dataset) -> Result<u64, DatasetError> {
        self.finish_from(frames, source, true)
    }

    /// As [`finish_like`](Self::finish_like); `with_cloud: false` leaves the
    /// point cloud out (a query set), the mask still travels.
    pub fn finish_from(
        mut self,
        frames: &[Frame],
        source: &Dataset,
        with_cloud: bool,
    ) -> Result<u64, DatasetError> {
        if let Some(rel) = &source.info().mask
            && !self.mask
        {
            let to = self.root.join(MASK_FILE);
            link_or_copy(&source.root().join(rel), &to, "mask listed in dataset.json")?;
            self.mask = true;
        }
        if !with_cloud {
            return self.finish_with(frames, CloudSource::None);
        }
        let cloud = source
            .info()
            .point_cloud
            .as_ref()
            .map(|rel| source.root().join(rel));
        self.finish_with(
            frames,
            cloud
                .as_deref()
                .map_or(CloudSource::None, CloudSource::File),
        )
    }

    fn finish_with(self, frames: &[Frame], cloud: CloudSource<'_>) -> Result<u64, DatasetError> {
        let mut total = 0u64;
        let mut seen = std::collections::HashSet::new();
        for f in frames {
            if !seen.insert(f.name.as_str()) {
                return Err(DatasetError::BadFrame {
                    frame: f.name.clone(),
                    reason: "the name appears twice".into(),
                });
            }
            check_pose(&f.camera_from_world).map_err(|reason| DatasetError::BadFrame {
                frame: f.name.clone(),
                reason,
            })?;
            for path in [
                rgb_path(&self.root, &f.name, self.spec.image_format),
                labels_path(&self.root, &f.name),
                depth_path(&self.root, &f.name),
            ] {
                if !path.is_file() {
                    return Err(DatasetError::Missing {
                        path,
                        what: format!("image of frame {:?}: write_frame was not called", f.name),
                    });
                }
            }
        }
        let write_json = |file: &str, value: &dyn erased::Json| -> Result<u64, DatasetError> {
            let path = self.root.join(file);
            let text = value.to_json().map_err(|source| DatasetError::Json {
                path: path.clone(),
                source,
            })?;
            fs::write(&path, &text).map_err(io_err(&path))?;
            Ok(text.len() as u64)
        };
        total += write_json(CAMERA_FILE, &self.spec.camera)?;
        total += write_json(LABELS_FILE, &self.spec.labels)?;
        total += write_poses(&self.root.join(POSES_FILE), frames)?;
        let point_cloud_name = match cloud {
            CloudSource::None => None,
            CloudSource::Cloud(cloud) => {
                total += ply::write_ply(&self.root.join(POINTS_FILE), cloud)?;
                Some(POINTS_FILE.to_string())
            }
            CloudSource::File(from) => {
                let to = self.root.join(POINTS_FILE);
                link_or_copy(from, &to, "point cloud listed in dataset.json")?;
                total += fs::metadata(&to).map_err(io_err(&to))?.len();
                Some(POINTS_FILE.to_string())
            }
        };
        let info = DatasetInfo {
            format: DATASET_FORMAT.to_string(),
            version: DATASET_VERSION,
            name: self.spec.name.clone(),
            description: self.spec.description.clone(),
            image_format: self.spec.image_format,
            depth_encoding: self.spec.depth_encoding,
            frame_count: frames.len(),
            point_cloud: point_cloud_name,
            generator: self.spec.generator.clone(),
            mask: self.mask.then(|| MASK_FILE.to_string()),
        };
        total += write_json(INFO_FILE, &info)?;
        Ok(total)
    }
}

/// Where [`DatasetWriter::finish_with`] takes the point cloud from.
#[derive(Clone, Copy)]
enum CloudSource<'a> {
    None,
    Cloud(&'a PointCloud),
    File(&'a Path),
}

/// Hard-links `from` to `to` (replacing `to`), or copies it where the file
/// system cannot link (another device, no hard links).
fn link_or_copy(from: &Path, to: &Path, what: &str) -> Result<(), DatasetError> {
    if !from.is_file() {
        return Err(DatasetError::Missing {
            path: from.to_path_buf(),
            what: format!("{what} (restore the file, or re-create the dataset)"),
        });
    }
    if to.exists() {
        fs::remove_file(to).map_err(io_err(to))?;
    }
    if fs::hard_link(from, to).is_err() {
        fs::copy(from, to).map_err(io_err(to))?;
    }
    Ok(())
}

/// Writes `poses.json`: one JSON document, one frame per line.
fn write_poses(path: &Path, frames: &[Frame]) -> Result<u64, DatasetError> {
    let json = |e| DatasetError::Json {
        path: path.to_path_buf(),
        source: e,
    };
    let mut text = format!(
        "{{\"convention\": {},\n\"frames\": [\n",
        serde_json::to_string(POSE_CONVENTION).map_err(json)?
    );
    for (i, f) in frames.iter().enumerate() {
        let entry = PoseEntry {
            name: f.name.clone(),
            camera_from_world: f.camera_from_world,
            world_from_camera: f.world_from_camera(),
        };
        text.push_str(&serde_json::to_string(&entry).map_err(json)?);
        text.push_str(if i + 1 < frames.len() { ",\n" } else { "\n" });
    }
    text.push_str("]}\n");
    fs::write(path, &text).map_err(io_err(path))?;
    Ok(text.len() as u64)
}

/// Object-safe JSON serialisation for the writer's small metadata files.
mod erased {
    pub(super) trait Json {
        fn to_json(&self) -> Result<String, serde_json::Error>;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> Result<String, serde_json::Error> {
            serde_json::to_string_pretty(self).map(|mut s| {
                s.push('\n');
                s
            })
        }
    }
}
