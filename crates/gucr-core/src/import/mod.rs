//! Import of structure-from-motion reconstructions (OpenSfM, COLMAP) and of
//! per-image label images, the raw material of training targets.
//!
//! One neutral type, [`Reconstruction`], holds what gucr needs from either
//! format: the cameras, the registered images (*shots*) with their
//! `camera_from_world` poses and 2D keypoints, and the 3D points with their
//! colour, reprojection error and track (which keypoints observe them).
//!
//! * [`opensfm`]: `reconstruction.json` (and optionally `tracks.csv`).
//! * [`colmap`]: text (`cameras.txt`, `images.txt`, `points3D.txt`) and
//!   binary (`cameras.bin`, `images.bin`, `points3D.bin`) models.
//! * [`labels`]: 8/16-bit label PNGs and labelling 3D points by voting.
//!
//! [`read`] picks the format from what the path holds. Every reader checks what it reads; errors ([`ImportError`]) name the
//! file, the line or record, the problem and what to do about it.
//!
//! # Conventions
//! Poses are `camera_from_world` ([`Pose`]), as in both formats. Keypoints
//! are in gucr's continuous pixel coordinates (pixel `(col, row)` has its
//! centre at `(col + 0.5, row + 0.5)`), which is COLMAP's convention; OpenSfM's
//! normalised coordinates are converted on reading and writing.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use thiserror::Error;

use crate::camera::Camera;
use crate::labels::LabelId;
use crate::pointcloud::PointCloud;
use crate::rigid::Pose;

pub mod colmap;
pub mod dataset;
pub mod instances;
pub mod labels;
pub mod opensfm;
pub mod scale;

/// A camera id: the key of [`Reconstruction::cameras`].
///
/// OpenSfM names cameras with strings; COLMAP numbers them (the number is
/// stored in decimal).
pub type CameraId = String;

/// A structure-from-motion reconstruction in gucr's neutral form.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reconstruction {
    /// Camera models by id.
    pub cameras: BTreeMap<CameraId, Camera>,
    /// Registered images, each with a pose.
    pub shots: Vec<Shot>,
    /// Triangulated 3D points.
    pub points: Vec<Point>,
}

/// A registered image.
#[derive(Debug, Clone, PartialEq)]
pub struct Shot {
    /// The image file name, relative to the image folder (unique).
    pub name: String,
    /// Key of its camera in [`Reconstruction::cameras`].
    pub camera_id: CameraId,
    /// `camera_from_world`.
    pub pose: Pose,
    /// 2D feature positions in gucr pixel coordinates (COLMAP `POINTS2D`,
    /// OpenSfM `tracks.csv` features). May be empty.
    pub keypoints: Vec<Vector2<f64>>,
}

/// A triangulated 3D point.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Position in world coordinates.
    pub position: Vector3<f64>,
    /// RGB colour.
    pub colour: [u8; 3],
    /// Mean reprojection error in pixels, where the format stores one (COLMAP).
    pub error: Option<f64>,
    /// The keypoints that observe this point. Empty where unknown.
    pub track: Vec<Observation>,
}

/// One observation of a 3D point: keypoint `keypoint` of shot `shot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Observation {
    /// Index into [`Reconstruction::shots`].
    pub shot: u32,
    /// Index into that shot's [`Shot::keypoints`].
    pub keypoint: u32,
}

/// Errors of the readers and writers.
///
/// Every variant names the file it is about (except
/// [`ImportError::InvalidReconstruction`], which is about data in memory).
#[derive(Debug, Error)]
pub enum ImportError {
    /// The file or folder does not exist. Check the path; for COLMAP, point
    /// at the folder holding `cameras.*`, `images.*` and `points3D.*`
    /// (usually `sparse/0`).
    #[error("{}: not found (expected {expected})", path.display())]
    Missing {
        /// The path looked for.
        path: PathBuf,
        /// What was expected there.
        expected: &'static str,
    },
    /// The file exists but could not be read or written (permissions, a
    /// full disk, a folder where a file was expected).
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done (`read`, `create`, `write`).
        action: &'static str,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// An OpenSfM file is not valid JSON or lacks a required field; the
    /// message has the line and column. Re-export the file from OpenSfM.
    #[error("{}: invalid OpenSfM JSON: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error, with line and column.
        #[source]
        source: serde_json::Error,
    },
    /// A text file has a malformed line (missing or non-numeric field).
    #[error("{}:{line}: {reason}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A binary file ends in the middle of a record: it was cut short
    /// (interrupted copy or write). Re-export or re-copy the model.
    #[error(
        "{}: truncated: the file ends at byte {offset} while reading {what}; \
         re-export or re-copy the model",
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Where the data ran out (the file size).
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// A record is well-formed but its content is invalid: NaN, a
    /// non-unit quaternion, an image referencing a missing camera, a
    /// duplicate id, an implausible count.
    #[error("{}: {record}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Which record (`line 12`, `camera 3`, `shot "a.jpg"`, ...).
        record: String,
        /// What is wrong and, where possible, what to do.
        reason: String,
    },
    /// A camera model gucr cannot represent exactly (a lens with
    /// distortion, a fisheye). Undistort the images (COLMAP
    /// `image_undistorter`, OpenSfM `undistort`) and import the undistorted
    /// reconstruction.
    #[error("{}: {record}: camera model {model} is not supported: {hint}", path.display())]
    UnsupportedCamera {
        /// The file.
        path: PathBuf,
        /// Which camera.
        record: String,
        /// The model name as written in the file.
        model: String,
        /// Why, and what to do.
        hint: String,
    },
    /// An OpenSfM file holds no reconstruction, or not the one asked for.
    #[error("{}: {reason}", path.display())]
    NoReconstruction {
        /// The file.
        path: PathBuf,
        /// What was asked for and what the file holds.
        reason: String,
    },
    /// A reconstruction in memory breaks an invariant (see
    /// [`Reconstruction::validate`]); writers refuse it.
    #[error("invalid reconstruction: {reason}")]
    InvalidReconstruction {
        /// The broken invariant.
        reason: String,
    },
    /// A label image could not be decoded or encoded.
    #[error("{}: cannot {action} image: {source}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// `decode` or `encode`.
        action: &'static str,
        /// The codec's error.
        #[source]
        source: image::ImageError,
    },
    /// A label image has the wrong format or size for its camera.
    #[error("{}: {reason}", path.display())]
    LabelImage {
        /// The file.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
}

impl ImportError {
    /// Wraps an error opening a file: `NotFound` becomes [`ImportError::Missing`].
    pub(crate) fn open(path: &Path, expected: &'static str, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            Self::Missing {
                path: path.to_path_buf(),
                expected,
            }
        } else {
            Self::Io {
                path: path.to_path_buf(),
                action: "read",
                source,
            }
        }
    }

    pub(crate) fn io(path: &Path, action: &'static str, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            action,
            source,
        }
    }

    pub(crate) fn invalid(
        path: &Path,
        record: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            record: record.into(),
            reason: reason.into(),
        }
    }
}

/// Reads a reconstruction in whichever format `path` holds:
///
/// * a `.json` file: OpenSfM, the largest reconstruction, with the
///   observations of a `tracks.csv` next to it if there is one;
/// * a folder with `cameras.bin` or `cameras.txt`: a COLMAP model;
/// * a folder with `reconstruction.json`: as the file above;
/// * a COLMAP project folder with `sparse/0` or `sparse`: that model.
pub fn read(path: &Path) -> Result<Reconstruction, ImportError> {
    let opensfm_file = |file: &Path| {
        let tracks = file.with_file_name("tracks.csv");
        if tracks.is_file() {
            opensfm::read_with_tracks(file, &tracks, Choice::Largest)
        } else {
            opensfm::read(file, Choice::Largest)
        }
    };
    if path.is_file() {
        return opensfm_file(path);
    }
    let is_colmap =
        |dir: &Path| dir.join("cameras.bin").is_file() || dir.join("cameras.txt").is_file();
    if is_colmap(path) {
        return colmap::read(path);
    }
    if path.join("reconstruction.json").is_file() {
        return opensfm_file(&path.join("reconstruction.json"));
    }
    for sub in ["sparse/0", "sparse"] {
        if is_colmap(&path.join(sub)) {
            return colmap::read(&path.join(sub));
        }
    }
    Err(ImportError::Missing {
        path: path.to_path_buf(),
        expected: "an OpenSfM reconstruction.json, or a COLMAP model folder (cameras, images, \
                   points3D as .bin or .txt, possibly under sparse/0)",
    })
}

/// Which reconstruction of a multi-reconstruction file to take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Choice {
    /// The one with the most shots (then the most points; the first on ties).
    #[default]
    Largest,
    /// The one at this 0-based index.
    Index(usize),
}

impl Choice {
    /// The index of the chosen reconstruction among ones with these
    /// `(shots, points)` sizes, or why there is none.
    pub(crate) fn index(self, path: &Path, sizes: &[(usize, usize)]) -> Result<usize, ImportError> {
        let count = sizes.len();
        match self {
            Self::Largest => (0..count)
                // max_by_key keeps the last maximum: reverse the index for the first.
                .max_by_key(|&i| (sizes[i], std::cmp::Reverse(i)))
                .ok_or_else(|| ImportError::NoReconstruction {
                    path: path.to_path_buf(),
                    reason: "the file holds no reconstruction (an empty list); \
                             did the SfM run register any image?"
                        .into(),
                }),
            Self::Index(i) if i < count => Ok(i),
            Self::Index(i) => Err(ImportError::NoReconstruction {
                path: path.to_path_buf(),
                reason: format!(
                    "reconstruction {i} was asked for but the file holds {count} \
                     (valid indices 0..{count})"
                ),
            }),
        }
    }
}

/// `name` is a relative path of plain components (`a.jpg`, `cam0/a.jpg`):
/// joined to a folder, it stays inside it.
pub(crate) fn is_contained_relative_path(name: &str) -> bool {
    use std::path::Component;
    Path::new(name)
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

impl Reconstruction {
    /// `(number of shots, number of points)`.
    pub fn sizes(&self) -> (usize, usize) {
        (self.shots.len(), self.points.len())
    }

    /// The camera of a shot, if its id is known.
    pub fn camera_of(&self, shot: &Shot) -> Option<&Camera> {
        self.cameras.get(&shot.camera_id)
    }

    /// The index of the shot with this image name.
    pub fn shot_index(&self, name: &str) -> Option<usize> {
        self.shots.iter().position(|s| s.name == name)
    }

    /// Point positions as `f32`, the precision of [`PointCloud`].
    pub fn positions_f32(&self) -> Vec<Vector3<f32>> {
        self.points
            .iter()
            .map(|p| p.position.cast::<f32>())
            .collect()
    }

    /// The labelled point cloud: the points with a label, in order, with
    /// their colours. `labels` has one entry per point (as
    /// [`labels::PointLabels::labels`]); points labelled `None`, or beyond
    /// the end of `labels`, are left out.
    pub fn labelled_point_cloud(&self, labels: &[Option<LabelId>]) -> PointCloud {
        let mut cloud = PointCloud::default();
        for (point, label) in self.points.iter().zip(labels) {
            if let Some(label) = *label {
                cloud.positions.push(point.position.cast::<f32>());
                cloud.colours.push(point.colour);
                cloud.labels.push(label);
            }
        }
        cloud
    }

    /// Checks the invariants every reader guarantees and every writer needs:
    /// valid cameras, unique non-empty shot names, shots referencing known
    /// cameras, finite poses, keypoints and points, tracks referencing
    /// existing keypoints, and no keypoint observing two points.
    pub fn validate(&self) -> Result<(), ImportError> {
        let bad = |reason: String| ImportError::InvalidReconstruction { reason };
        for (id, camera) in &self.cameras {
            camera
                .validate()
                .map_err(|e| bad(format!("camera {id:?}: {e}")))?;
        }
        let mut names = HashSet::with_capacity(self.shots.len());
        if self.shots.len() > u32::MAX as usize {
            return Err(bad(format!("{} shots is more than 2^32", self.shots.len())));
        }
        for (i, shot) in self.shots.iter().enumerate() {
            if shot.name.is_empty() {
                return Err(bad(format!("shot {i} has an empty name")));
            }
            // Image names are joined to the images and labels folders: a
            // name that climbs out (`../x.png`) or is absolute would read or
            // write files outside the folders the user gave.
            if !is_contained_relative_path(&shot.name) {
                return Err(bad(format!(
                    "shot {:?}: an image name must be a relative path inside the images folder \
                     (no `..`, no leading `/` or drive); rename the image in the reconstruction",
                    shot.name
                )));
            }
            if !names.insert(shot.name.as_str()) {
                return Err(bad(format!("two shots are named {:?}", shot.name)));
            }
            if !self.cameras.contains_key(&shot.camera_id) {
                return Err(bad(format!(
                    "shot {:?} references camera {:?}, which is not in the camera list",
                    shot.name, shot.camera_id
                )));
            }
            if !shot.pose.is_finite() {
                return Err(bad(format!("shot {:?} has a non-finite pose", shot.name)));
            }
            if let Some(k) = shot
                .keypoints
                .iter()
                .position(|k| !k.iter().all(|v| v.is_finite()))
            {
                return Err(bad(format!(
                    "shot {:?}: keypoint {k} is not finite",
                    shot.name
                )));
            }
            if shot.keypoints.len() > u32::MAX as usize {
                return Err(bad(format!(
                    "shot {:?} has more than 2^32 keypoints",
                    shot.name
                )));
            }
        }
        let mut used = HashSet::new();
        for (i, point) in self.points.iter().enumerate() {
            if !point.position.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("point {i} has a non-finite position")));
            }
            if point.error.is_some_and(|e| !e.is_finite()) {
                return Err(bad(format!("point {i} has a non-finite error")));
            }
            for obs in &point.track {
                let Some(shot) = self.shots.get(obs.shot as usize) else {
                    return Err(bad(format!(
                        "point {i}: track references shot {}, but there are {} shots",
                        obs.shot,
                        self.shots.len()
                    )));
                };
                if obs.keypoint as usize >= shot.keypoints.len() {
                    return Err(bad(format!(
                        "point {i}: track references keypoint {} of shot {:?}, which has {}",
                        obs.keypoint,
                        shot.name,
                        shot.keypoints.len()
                    )));
                }
                if !used.insert(*obs) {
                    return Err(bad(format!(
                        "point {i}: keypoint {} of shot {:?} already observes another point \
                         (or appears twice in this track)",
                        obs.keypoint, shot.name
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Checks that a quaternion read from a file is a rotation and returns it
/// normalised. Norms within [`QUATERNION_NORM_TOLERANCE`] of 1 are accepted
/// (files written with few digits); anything else is an error.
pub(crate) fn unit_quaternion(q_wxyz: [f64; 4]) -> Result<nalgebra::UnitQuaternion<f64>, String> {
    if !q_wxyz.iter().all(|v| v.is_finite()) {
        return Err(format!("quaternion {q_wxyz:?} is not finite"));
    }
    let q = nalgebra::Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(format!(
            "quaternion (QW, QX, QY, QZ) = {q_wxyz:?} has norm {norm}, not 1: \
             it is not a rotation (check the column order and that no digit was lost)"
        ));
    }
    Ok(nalgebra::UnitQuaternion::new_normalize(q))
}

/// How far from 1 the norm of a quaternion read from a file may be.
///
/// COLMAP writes 17 significant digits (norm error ~1e-16); scripts that
/// print 6 decimals give ~1e-6. A larger deviation means a corrupt file.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-4;

/// Converts a pixel size read as a number into `u32`, or says why not.
pub(crate) fn image_size(value: f64, what: &str) -> Result<u32, String> {
    if value.is_finite() && value >= 1.0 && value <= f64::from(u32::MAX) && value.fract() == 0.0 {
        Ok(value as u32)
    } else {
        Err(format!(
            "{what} {value} is not a positive whole number of pixels"
        ))
    }
}
