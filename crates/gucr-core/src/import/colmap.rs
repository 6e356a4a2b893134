//! COLMAP sparse models, text and binary.
//!
//! A model is a folder holding `cameras`, `images` and `points3D`, either
//! as `.txt` or as `.bin` files (COLMAP's `sparse/0`). The formats are those
//! of COLMAP's `reconstruction_io_text.cc` and `reconstruction_io_binary.cc`:
//!
//! * `cameras`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`;
//! * `images`: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then a line of
//!   `POINTS2D[]` as `(X, Y, POINT3D_ID)` with `-1` (text) or `2^64 - 1`
//!   (binary) for keypoints without a 3D point. The pose is
//!   `camera_from_world`, as gucr's [`Pose`];
//! * `points3D`: `POINT3D_ID X Y Z R G B ERROR TRACK[]` as
//!   `(IMAGE_ID, POINT2D_IDX)`.
//!
//! Newer COLMAP versions also write `rigs` and `frames`; the image poses in
//! `images` are still the composed `camera_from_world`, so those files are
//! not needed and are ignored.
//!
//! # Cameras
//! `SIMPLE_PINHOLE` and `PINHOLE` become [`Camera::Pinhole`] (COLMAP's pixel
//! convention, pixel centres at `+0.5`, is gucr's, so `cx`, `cy` are copied);
//! `EQUIRECTANGULAR` (parameters `w, h`, which must equal the camera size)
//! becomes [`Camera::Equirectangular`]. Models with distortion parameters
//! (`SIMPLE_RADIAL`, `RADIAL`, `OPENCV`, `FULL_OPENCV`, `FOV`,
//! `SIMPLE_DIVISION`, `DIVISION`, `EUCM`) are accepted when the distortion is
//! exactly zero, which makes them pinholes; otherwise, and for every fisheye
//! model (an equidistant projection is no pinhole even without distortion),
//! reading fails with [`ImportError::UnsupportedCamera`]: undistort first
//! (`colmap image_undistorter`).
//!
//! # Ids
//! Shots are ordered by image id and points by point id. Writers number
//! images and points `1..=n` in the order of [`Reconstruction::shots`] and
//! [`Reconstruction::points`]; camera ids are kept when every id is a
//! canonical decimal `u32`, otherwise cameras are numbered `1..=n` in key order.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};

use super::{ImportError, Observation, Point, Reconstruction, Shot, image_size, unit_quaternion};
use crate::camera::Camera;
use crate::rigid::Pose;

/// COLMAP's camera models: id, name and number of parameters
/// (`colmap/sensor/models/base.h`).
const MODELS: [(i32, &str, usize); 18] = [
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
    (11, "RAD_TAN_THIN_PRISM_FISHEYE", 16),
    (12, "SIMPLE_DIVISION", 4),
    (13, "DIVISION", 5),
    (14, "SIMPLE_FISHEYE", 3),
    (15, "FISHEYE", 4),
    (16, "EUCM", 6),
    (17, "EQUIRECTANGULAR", 2),
];

const PINHOLE_ID: i32 = 1;
const EQUIRECTANGULAR_ID: i32 = 17;
/// The binary "no 3D point" marker of a keypoint.
const INVALID_POINT3D_ID: u64 = u64::MAX;

fn model_by_name(name: &str) -> Option<(i32, &'static str, usize)> {
    MODELS.iter().copied().find(|m| m.1 == name)
}

fn model_by_id(id: i32) -> Option<(i32, &'static str, usize)> {
    MODELS.iter().copied().find(|m| m.0 == id)
}

fn known_models() -> String {
    MODELS.iter().map(|m| m.1).collect::<Vec<_>>().join(", ")
}

/// Why a COLMAP camera cannot be represented: (model, hint).
type CameraRefusal = (String, String);

/// Converts a COLMAP camera (a known model with the right parameter count).
fn camera_from_colmap(
    model: &'static str,
    width: u32,
    height: u32,
    params: &[f64],
) -> Result<Camera, CameraRefusal> {
    let refuse = |hint: String| (model.to_string(), hint);
    if let Some(i) = params.iter().position(|v| !v.is_finite()) {
        return Err(refuse(format!("parameter {i} is {}", params[i])));
    }
    // (fx, fy, cx, cy, distortion parameters that must be zero)
    let (fx, fy, cx, cy, distortion): (f64, f64, f64, f64, &[f64]) = match model {
        "EQUIRECTANGULAR" => {
            if params[0] != f64::from(width) || params[1] != f64::from(height) {
                return Err(refuse(format!(
                    "its parameters w, h = {}, {} differ from the camera size {width}x{height}; \
                     gucr needs them equal (rescale the camera so that they match)",
                    params[0], params[1]
                )));
            }
            return Ok(Camera::equirectangular(width, height));
        }
        "SIMPLE_PINHOLE" | "SIMPLE_RADIAL" | "RADIAL" | "SIMPLE_DIVISION" => {
            (params[0], params[0], params[1], params[2], &params[3..])
        }
        "PINHOLE" | "OPENCV" | "FULL_OPENCV" | "FOV" | "DIVISION" => {
            (params[0], params[1], params[2], params[3], &params[4..])
        }
        // EUCM with alpha = 0 is a pinhole whatever beta is.
        "EUCM" => (params[0], params[1], params[2], params[3], &params[4..5]),
        fisheye => {
            return Err(refuse(format!(
                "{fisheye} is a fisheye projection, which is no pinhole even without \
                 distortion; undistort the images to PINHOLE (colmap image_undistorter) \
                 and import the undistorted model"
            )));
        }
    };
    if distortion.iter().any(|&k| k != 0.0) {
        return Err(refuse(format!(
            "it has non-zero distortion {distortion:?}; gucr models undistorted pinholes \
             only: undistort the images (colmap image_undistorter) and import the \
             undistorted model"
        )));
    }
    let camera = Camera::pinhole(width, height, fx, fy, cx, cy);
    camera.validate().map_err(|e| refuse(e.to_string()))?;
    Ok(camera)
}

/// COLMAP model id and parameters of a gucr camera.
fn camera_to_colmap(camera: &Camera) -> (i32, Vec<f64>) {
    match *camera {
        Camera::Equirectangular { width, height } => (
            EQUIRECTANGULAR_ID,
            vec![f64::from(width), f64::from(height)],
        ),
        Camera::Pinhole { fx, fy, cx, cy, .. } => (PINHOLE_ID, vec![fx, fy, cx, cy]),
    }
}

fn model_name(id: i32) -> &'static str {
    model_by_id(id).map_or("?", |m| m.1)
}

// ---------------------------------------------------------------------------
// Reading: shared assembly
// ---------------------------------------------------------------------------

/// An image as read, before ids are resolved.
struct RawImage {
    id: u32,
    pose: Pose,
    camera_id: u32,
    name: String,
    keypoints: Vec<Vector2<f64>>,
    point3d_ids: Vec<Option<u64>>,
    /// Where the record is, for errors.
    record: String,
}

/// A point as read, before ids are resolved.
struct RawPoint {
    id: u64,
    position: Vector3<f64>,
    colour: [u8; 3],
    error: f64,
    track: Vec<(u32, u32)>,
    record: String,
}

/// The three files of a model.
struct Files {
    cameras: PathBuf,
    images: PathBuf,
    points: PathBuf,
}

impl Files {
    fn new(dir: &Path, ext: &str) -> Self {
        Self {
            cameras: dir.join(format!("cameras.{ext}")),
            images: dir.join(format!("images.{ext}")),
            points: dir.join(format!("points3D.{ext}")),
        }
    }
}

#[allow(
    clippy::too_many_lines,
    reason = "a reader that checks the COLMAP model field by field (cameras, images, points, tracks), each with its own error"
)]
fn assemble(
    files: &Files,
    cameras: BTreeMap<u32, Camera>,
    mut images: Vec<RawImage>,
    mut points: Vec<RawPoint>,
) -> Result<Reconstruction, ImportError> {
    images.sort_by_key(|i| i.id);
    points.sort_by_key(|p| p.id);
    for pair in images.windows(2) {
        if pair[0].id == pair[1].id {
            return Err(ImportError::invalid(
                &files.images,
                &pair[1].record,
                format!("image id {} appears twice", pair[1].id),
            ));
        }
    }
    for pair in points.windows(2) {
        if pair[0].id == pair[1].id {
            return Err(ImportError::invalid(
                &files.points,
                &pair[1].record,
                format!("point id {} appears twice", pair[1].id),
            ));
        }
    }
    let image_index: HashMap<u32, u32> = images
        .iter()
        .enumerate()
        .map(|(i, im)| (im.id, i as u32))
        .collect();
    let point_index: HashMap<u64, u32> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (p.id, i as u32))
        .collect();

    let mut referenced = 0usize;
    for image in &images {
        if !cameras.contains_key(&image.camera_id) {
            return Err(ImportError::invalid(
                &files.images,
                &image.record,
                format!(
                    "image {} ({:?}) references camera {}, which is not in {}",
                    image.id,
                    image.name,
                    image.camera_id,
                    files.cameras.display()
                ),
            ));
        }
        if image.name.is_empty() {
            return Err(ImportError::invalid(
                &files.images,
                &image.record,
                format!("image {} has an empty name", image.id),
            ));
        }
        for (k, id) in image.point3d_ids.iter().enumerate() {
            if let Some(id) = id {
                if !point_index.contains_key(id) {
                    return Err(ImportError::invalid(
                        &files.images,
                        &image.record,
                        format!(
                            "keypoint {k} of image {} references 3D point {id}, which is not in \
                             {}; the model is inconsistent: re-export it with COLMAP",
                            image.id,
                            files.points.display()
                        ),
                    ));
                }
                referenced += 1;
            }
        }
    }

    let mut out_points = Vec::with_capacity(points.len());
    let mut track_total = 0usize;
    for point in points {
        let mut track = Vec::with_capacity(point.track.len());
        for &(image_id, k) in &point.track {
            let Some(&shot) = image_index.get(&image_id) else {
                return Err(ImportError::invalid(
                    &files.points,
                    &point.record,
                    format!(
                        "the track of point {} references image {image_id}, which is not in {}",
                        point.id,
                        files.images.display()
                    ),
                ));
            };
            let image = &images[shot as usize];
            if image.point3d_ids.get(k as usize).copied().flatten() != Some(point.id) {
                let what = match image.point3d_ids.get(k as usize) {
                    None => format!("it has only {} keypoints", image.keypoints.len()),
                    Some(None) => "that keypoint has no 3D point".to_string(),
                    Some(Some(other)) => format!("that keypoint observes point {other}"),
                };
                return Err(ImportError::invalid(
                    &files.points,
                    &point.record,
                    format!(
                        "the track of point {} lists keypoint {k} of image {image_id}, but {what} \
                         in {}; the model is inconsistent: re-export it with COLMAP",
                        point.id,
                        files.images.display()
                    ),
                ));
            }
            track.push(Observation { shot, keypoint: k });
        }
        track_total += track.len();
        out_points.push(Point {
            position: point.position,
            colour: point.colour,
            error: Some(point.error),
            track,
        });
    }
    if track_total != referenced {
        return Err(ImportError::invalid(
            &files.images,
            "keypoints",
            format!(
                "{referenced} keypoints reference 3D points but the tracks in {} list \
                 {track_total} observations; the model is inconsistent: re-export it with COLMAP",
                files.points.display()
            ),
        ));
    }

    let reconstruction = Reconstruction {
        cameras: cameras
            .into_iter()
            .map(|(id, c)| (id.to_string(), c))
            .collect(),
        shots: images
            .into_iter()
            .map(|im| Shot {
                name: im.name,
                camera_id: im.camera_id.to_string(),
                pose: im.pose,
                keypoints: im.keypoints,
            })
            .collect(),
        points: out_points,
    };
    // The checks above cover the invariants except duplicate names; report
    // anything left with the folder's name.
    reconstruction
        .validate()
        .map_err(|e| ImportError::invalid(&files.images, "model", e.to_string()))?;
    Ok(reconstruction)
}

/// Reads a model folder, binary if `cameras.bin` exists, else text.
pub fn read(dir: &Path) -> Result<Reconstruction, ImportError> {
    if !dir.is_dir() {
        return Err(ImportError::Missing {
            path: dir.to_path_buf(),
            expected: "a COLMAP model folder with cameras, images and points3D (.bin or .txt)",
        });
    }
    if dir.join("cameras.bin").exists() {
        read_binary(dir)
    } else {
        read_text(dir)
    }
}

// ---------------------------------------------------------------------------
// Text
// ---------------------------------------------------------------------------

fn open_lines(
    path: &Path,
    expected: &'static str,
) -> Result<std::io::Lines<BufReader<fs::File>>, ImportError> {
    let file = fs::File::open(path).map_err(|e| ImportError::open(path, expected, e))?;
    Ok(BufReader::new(file).lines())
}

/// A tokenised text line with its file and number, for errors.
struct Line<'a> {
    path: &'a Path,
    number: usize,
    tokens: Vec<&'a str>,
}

impl Line<'_> {
    fn err(&self, reason: impl Into<String>) -> ImportError {
        ImportError::Parse {
            path: self.path.to_path_buf(),
            line: self.number,
            reason: reason.into(),
        }
    }

    fn token(&self, i: usize, what: &str) -> Result<&str, ImportError> {
        self.tokens
            .get(i)
            .copied()
            .ok_or_else(|| self.err(format!("missing {what} (field {})", i + 1)))
    }

    fn parse<T: std::str::FromStr>(&self, i: usize, what: &str) -> Result<T, ImportError> {
        let token = self.token(i, what)?;
        token.parse().map_err(|_| {
            self.err(format!(
                "{what} {token:?} (field {}) is not a valid number",
                i + 1
            ))
        })
    }

    fn finite(&self, i: usize, what: &str) -> Result<f64, ImportError> {
        let v: f64 = self.parse(i, what)?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(format!("{what} is {v} (field {})", i + 1)))
        }
    }
}

fn read_line(
    path: &Path,
    lines: &mut std::io::Lines<BufReader<fs::File>>,
    number: &mut usize,
) -> Result<Option<String>, ImportError> {
    match lines.next() {
        None => Ok(None),
        Some(Ok(line)) => {
            *number += 1;
            Ok(Some(line))
        }
        Some(Err(e)) if e.kind() == std::io::ErrorKind::InvalidData => Err(ImportError::Parse {
            path: path.to_path_buf(),
            line: *number + 1,
            reason: "not valid UTF-8 text: is this a binary file? (binary models end in .bin)"
                .into(),
        }),
        Some(Err(e)) => Err(ImportError::io(path, "read", e)),
    }
}

fn is_skipped(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

/// Reads `cameras.txt`, `images.txt` and `points3D.txt` from `dir`.
pub fn read_text(dir: &Path) -> Result<Reconstruction, ImportError> {
    let files = Files::new(dir, "txt");
    let cameras = read_cameras_text(&files.cameras)?;
    let images = read_images_text(&files.images)?;
    let points = read_points_text(&files.points)?;
    assemble(&files, cameras, images, points)
}

fn read_cameras_text(path: &Path) -> Result<BTreeMap<u32, Camera>, ImportError> {
    let mut lines = open_lines(path, "COLMAP cameras.txt")?;
    let mut number = 0;
    let mut cameras = BTreeMap::new();
    while let Some(text) = read_line(path, &mut lines, &mut number)? {
        if is_skipped(&text) {
            continue;
        }
        let line = Line {
            path,
            number,
            tokens: text.split_whitespace().collect(),
        };
        let id: u32 = line.parse(0, "CAMERA_ID")?;
        let model = line.token(1, "MODEL")?;
        let width: u64 = line.parse(2, "WIDTH")?;
        let height: u64 = line.parse(3, "HEIGHT")?;
        let params = (4..line.tokens.len())
            .map(|i| line.parse::<f64>(i, "parameter"))
            .collect::<Result<Vec<_>, _>>()?;
        let record = format!("line {number}, camera {id}");
        let camera = convert_camera(path, &record, Model::Name(model), width, height, &params)?;
        if cameras.insert(id, camera).is_some() {
            return Err(line.err(format!("camera id {id} appears twice")));
        }
    }
    Ok(cameras)
}

#[derive(Clone, Copy)]
enum Model<'a> {
    Name(&'a str),
    Id(i32),
}

fn convert_camera(
    path: &Path,
    record: &str,
    model: Model<'_>,
    width: u64,
    height: u64,
    params: &[f64],
) -> Result<Camera, ImportError> {
    let unsupported = |model: String, hint: String| ImportError::UnsupportedCamera {
        path: path.to_path_buf(),
        record: record.to_string(),
        model,
        hint,
    };
    let info = match model {
        Model::Name(name) => model_by_name(name).ok_or_else(|| {
            unsupported(
                name.to_string(),
                format!(
                    "it is not a COLMAP camera model (known: {})",
                    known_models()
                ),
            )
        })?,
        Model::Id(id) => model_by_id(id).ok_or_else(|| unknown_model_id(path, record, id))?,
    };
    if params.len() != info.2 {
        return Err(ImportError::invalid(
            path,
            record,
            format!(
                "{} takes {} parameters, {} given",
                info.1,
                info.2,
                params.len()
            ),
        ));
    }
    let size = |v: u64, what: &str| {
        image_size(v as f64, what).map_err(|reason| ImportError::invalid(path, record, reason))
    };
    let (width, height) = (size(width, "WIDTH")?, size(height, "HEIGHT")?);
    camera_from_colmap(info.1, width, height, params).map_err(|(m, h)| unsupported(m, h))
}

fn unknown_model_id(path: &Path, record: &str, id: i32) -> ImportError {
    ImportError::UnsupportedCamera {
        path: path.to_path_buf(),
        record: record.to_string(),
        model: format!("id {id}"),
        hint: format!(
            "it is not a COLMAP camera model id (known: 0..={}); is the file corrupt?",
            MODELS.len() - 1
        ),
    }
}

/// Splits off the first `n` whitespace-separated tokens; returns them and
/// the trimmed remainder of the line.
fn split_head(line: &str, n: usize) -> (Vec<&str>, &str) {
    let mut tokens = Vec::with_capacity(n);
    let mut rest = line.trim_start();
    while tokens.len() < n && !rest.is_empty() {
        let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
        tokens.push(&rest[..end]);
        rest = rest[end..].trim_start();
    }
    (tokens, rest.trim_end())
}

fn read_images_text(path: &Path) -> Result<Vec<RawImage>, ImportError> {
    let mut lines = open_lines(path, "COLMAP images.txt")?;
    let mut number = 0;
    let mut images = Vec::new();
    while let Some(text) = read_line(path, &mut lines, &mut number)? {
        if is_skipped(&text) {
            continue;
        }
        let (tokens, name) = split_head(&text, 9);
        let line = Line {
            path,
            number,
            tokens,
        };
        let id: u32 = line.parse(0, "IMAGE_ID")?;
        let mut q = [0.0; 4];
        for (i, (v, what)) in q.iter_mut().zip(["QW", "QX", "QY", "QZ"]).enumerate() {
            *v = line.finite(1 + i, what)?;
        }
        let t = Vector3::new(
            line.finite(5, "TX")?,
            line.finite(6, "TY")?,
            line.finite(7, "TZ")?,
        );
        let camera_id: u32 = line.parse(8, "CAMERA_ID")?;
        if name.is_empty() {
            return Err(line.err("missing NAME (field 10)"));
        }
        let rotation = unit_quaternion(q).map_err(|reason| line.err(reason))?;
        let record = format!("line {number}, image {id}");

        // The next line, whatever it holds, lists the keypoints (as COLMAP reads it).
        let points_text = read_line(path, &mut lines, &mut number)?.unwrap_or_default();
        let line = Line {
            path,
            number,
            tokens: points_text.split_whitespace().collect(),
        };
        if !line.tokens.len().is_multiple_of(3) {
            return Err(line.err(format!(
                "the POINTS2D line of image {id} has {} fields, not a multiple of 3 (X, Y, POINT3D_ID)",
                line.tokens.len()
            )));
        }
        let n = line.tokens.len() / 3;
        let mut keypoints = Vec::with_capacity(n);
        let mut point3d_ids = Vec::with_capacity(n);
        for k in 0..n {
            let x = line.finite(3 * k, "X")?;
            let y = line.finite(3 * k + 1, "Y")?;
            keypoints.push(Vector2::new(x, y));
            let id_token = line.token(3 * k + 2, "POINT3D_ID")?;
            point3d_ids.push(if id_token == "-1" {
                None
            } else {
                Some(line.parse::<u64>(3 * k + 2, "POINT3D_ID")?)
            });
        }
        images.push(RawImage {
            id,
            pose: Pose::from_quaternion(rotation, t),
            camera_id,
            name: name.to_string(),
            keypoints,
            point3d_ids,
            record,
        });
    }
    Ok(images)
}

fn read_points_text(path: &Path) -> Result<Vec<RawPoint>, ImportError> {
    let mut lines = open_lines(path, "COLMAP points3D.txt")?;
    let mut number = 0;
    let mut points = Vec::new();
    while let Some(text) = read_line(path, &mut lines, &mut number)? {
        if is_skipped(&text) {
            continue;
        }
        let line = Line {
            path,
            number,
            tokens: text.split_whitespace().collect(),
        };
        let id: u64 = line.parse(0, "POINT3D_ID")?;
        let position = Vector3::new(
            line.finite(1, "X")?,
            line.finite(2, "Y")?,
            line.finite(3, "Z")?,
        );
        let mut colour = [0u8; 3];
        for (i, (c, what)) in colour.iter_mut().zip(["R", "G", "B"]).enumerate() {
            *c = line.parse(4 + i, what).map_err(|_| {
                line.err(format!(
                    "{what} {:?} (field {}) is not a colour value 0..=255",
                    line.tokens.get(4 + i).unwrap_or(&""),
                    5 + i
                ))
            })?;
        }
        let error = line.finite(7, "ERROR")?;
        let rest = line.tokens.len() - 8;
        if !rest.is_multiple_of(2) {
            return Err(line.err(format!(
                "the TRACK of point {id} has {rest} fields, not pairs of (IMAGE_ID, POINT2D_IDX)"
            )));
        }
        let track = (0..rest / 2)
            .map(|j| {
                Ok((
                    line.parse::<u32>(8 + 2 * j, "IMAGE_ID")?,
                    line.parse::<u32>(9 + 2 * j, "POINT2D_IDX")?,
                ))
            })
            .collect::<Result<Vec<_>, ImportError>>()?;
        points.push(RawPoint {
            id,
            position,
            colour,
            error,
            track,
            record: format!("line {number}, point {id}"),
        });
    }
    Ok(points)
}

// ---------------------------------------------------------------------------
// Binary
// ---------------------------------------------------------------------------

/// A little-endian cursor over a whole file that reports truncation.
struct Bin<'a> {
    path: &'a Path,
    data: Vec<u8>,
    pos: usize,
}

impl<'a> Bin<'a> {
    fn open(path: &'a Path, expected: &'static str) -> Result<Self, ImportError> {
        let data = fs::read(path).map_err(|e| ImportError::open(path, expected, e))?;
        Ok(Self { path, data, pos: 0 })
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N], ImportError> {
        if self.remaining() < N {
            return Err(ImportError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.data.len() as u64,
                what: what(),
            });
        }
        let mut out = [0u8; N];
        out.copy_from_slice(&self.data[self.pos..self.pos + N]);
        self.pos += N;
        Ok(out)
    }

    fn u8(&mut self, what: &dyn Fn() -> String) -> Result<u8, ImportError> {
        Ok(self.take::<1>(what)?[0])
    }

    fn u32(&mut self, what: &dyn Fn() -> String) -> Result<u32, ImportError> {
        self.take(what).map(u32::from_le_bytes)
    }

    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32, ImportError> {
        self.take(what).map(i32::from_le_bytes)
    }

    fn u64(&mut self, what: &dyn Fn() -> String) -> Result<u64, ImportError> {
        self.take(what).map(u64::from_le_bytes)
    }

    fn f64(&mut self, what: &dyn Fn() -> String) -> Result<f64, ImportError> {
        self.take(what).map(f64::from_le_bytes)
    }

    /// A NUL-terminated string.
    fn c_string(&mut self, what: &dyn Fn() -> String) -> Result<String, ImportError> {
        let Some(len) = self.data[self.pos..].iter().position(|&b| b == 0) else {
            return Err(ImportError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.data.len() as u64,
                what: what(),
            });
        };
        let bytes = &self.data[self.pos..self.pos + len];
        let text = std::str::from_utf8(bytes).map_err(|_| {
            ImportError::invalid(self.path, what(), "the image name is not valid UTF-8")
        })?;
        self.pos += len + 1;
        Ok(text.to_string())
    }

    /// Reads a count of records of at least `min_size` bytes each and checks
    /// that the file can hold them (so a corrupt count fails cleanly instead
    /// of allocating without bound).
    fn count(&mut self, min_size: usize, what: &dyn Fn() -> String) -> Result<usize, ImportError> {
        let offset = self.pos;
        let n = self.u64(what)?;
        let needed = usize::try_from(n)
            .ok()
            .and_then(|n| n.checked_mul(min_size));
        match needed {
            Some(needed) if needed <= self.remaining() => Ok(n as usize),
            _ => Err(ImportError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.data.len() as u64,
                what: format!(
                    "{}: the count {n} at byte {offset} needs at least {} more bytes, {} remain \
                     (a truncated file, or not a COLMAP model file)",
                    what(),
                    u128::from(n) * min_size as u128,
                    self.remaining()
                ),
            }),
        }
    }

    fn finish(&self) -> Result<(), ImportError> {
        if self.remaining() == 0 {
            Ok(())
        } else {
            Err(ImportError::invalid(
                self.path,
                format!("byte {}", self.pos),
                format!(
                    "{} unexpected bytes after the last record: the file is corrupt or not a \
                     COLMAP model file",
                    self.remaining()
                ),
            ))
        }
    }

    fn finite3(&mut self, what: &dyn Fn() -> String) -> Result<Vector3<f64>, ImportError> {
        Ok(Vector3::new(
            self.f64(what)?,
            self.f64(what)?,
            self.f64(what)?,
        ))
    }
}

/// Reads `cameras.bin`, `images.bin` and `points3D.bin` from `dir`.
pub fn read_binary(dir: &Path) -> Result<Reconstruction, ImportError> {
    let files = Files::new(dir, "bin");
    let cameras = read_cameras_binary(&files.cameras)?;
    let images = read_images_binary(&files.images)?;
    let points = read_points_binary(&files.points)?;
    assemble(&files, cameras, images, points)
}

fn read_cameras_binary(path: &Path) -> Result<BTreeMap<u32, Camera>, ImportError> {
    let mut bin = Bin::open(path, "COLMAP cameras.bin")?;
    // id, model, width, height, at least one parameter.
    let n = bin.count(4 + 4 + 8 + 8 + 8, &|| "the number of cameras".into())?;
    let mut cameras = BTreeMap::new();
    for i in 0..n {
        let start = bin.pos;
        let what = move || format!("camera record {i} (at byte {start})");
        let id = bin.u32(&what)?;
        let model = bin.i32(&what)?;
        let width = bin.u64(&what)?;
        let height = bin.u64(&what)?;
        let record = format!("camera {id} (record {i}, byte {start})");
        let Some(info) = model_by_id(model) else {
            return Err(unknown_model_id(path, &record, model));
        };
        let params = (0..info.2)
            .map(|_| bin.f64(&what))
            .collect::<Result<Vec<_>, _>>()?;
        let camera = convert_camera(path, &record, Model::Id(model), width, height, &params)?;
        if cameras.insert(id, camera).is_some() {
            return Err(ImportError::invalid(
                path,
                record,
                format!("camera id {id} appears twice"),
            ));
        }
    }
    bin.finish()?;
    Ok(cameras)
}

fn read_images_binary(path: &Path) -> Result<Vec<RawImage>, ImportError> {
    let mut bin = Bin::open(path, "COLMAP images.bin")?;
    // id, q, t, camera id, name NUL, point count.
    let n = bin.count(4 + 7 * 8 + 4 + 1 + 8, &|| "the number of images".into())?;
    let mut images = Vec::with_capacity(n);
    for i in 0..n {
        let start = bin.pos;
        let what = move || format!("image record {i} (at byte {start})");
        let id = bin.u32(&what)?;
        let record = format!("image {id} (record {i}, byte {start})");
        let mut q = [0.0; 4];
        for v in &mut q {
            *v = bin.f64(&what)?;
        }
        let t = bin.finite3(&what)?;
        let camera_id = bin.u32(&what)?;
        let name = bin.c_string(&what)?;
        let count = bin.count(24, &what)?;
        let mut keypoints = Vec::with_capacity(count);
        let mut point3d_ids = Vec::with_capacity(count);
        for _ in 0..count {
            keypoints.push(Vector2::new(bin.f64(&what)?, bin.f64(&what)?));
            let pid = bin.u64(&what)?;
            point3d_ids.push((pid != INVALID_POINT3D_ID).then_some(pid));
        }
        let rotation =
            unit_quaternion(q).map_err(|reason| ImportError::invalid(path, &record, reason))?;
        if !t.iter().all(|v| v.is_finite()) {
            return Err(ImportError::invalid(
                path,
                &record,
                format!("translation {:?} is not finite", t.as_slice()),
            ));
        }
        if let Some(k) = keypoints
            .iter()
            .position(|k| !k.iter().all(|v| v.is_finite()))
        {
            return Err(ImportError::invalid(
                path,
                &record,
                format!("keypoint {k} is not finite"),
            ));
        }
        images.push(RawImage {
            id,
            pose: Pose::from_quaternion(rotation, t),
            camera_id,
            name,
            keypoints,
            point3d_ids,
            record,
        });
    }
    bin.finish()?;
    Ok(images)
}

fn read_points_binary(path: &Path) -> Result<Vec<RawPoint>, ImportError> {
    let mut bin = Bin::open(path, "COLMAP points3D.bin")?;
    // id, xyz, rgb, error, track length.
    let n = bin.count(8 + 24 + 3 + 8 + 8, &|| "the number of points".into())?;
    let mut points = Vec::with_capacity(n);
    for i in 0..n {
        let start = bin.pos;
        let what = move || format!("point record {i} (at byte {start})");
        let id = bin.u64(&what)?;
        let record = format!("point {id} (record {i}, byte {start})");
        let position = bin.finite3(&what)?;
        let colour = [bin.u8(&what)?, bin.u8(&what)?, bin.u8(&what)?];
        let error = bin.f64(&what)?;
        let len = bin.count(8, &what)?;
        let track = (0..len)
            .map(|_| Ok((bin.u32(&what)?, bin.u32(&what)?)))
            .collect::<Result<Vec<_>, ImportError>>()?;
        if !position.iter().all(|v| v.is_finite()) {
            return Err(ImportError::invalid(
                path,
                &record,
                format!("position {:?} is not finite", position.as_slice()),
            ));
        }
        if !error.is_finite() {
            return Err(ImportError::invalid(
                path,
                &record,
                format!("error {error} is not finite"),
            ));
        }
        points.push(RawPoint {
            id,
            position,
            colour,
            error,
            track,
            record,
        });
    }
    bin.finish()?;
    Ok(points)
}

// ---------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------

/// What the writers need, derived once: COLMAP camera ids and the 3D point
/// of every keypoint.
struct Prepared<'a> {
    camera_ids: BTreeMap<&'a str, u32>,
    /// Per shot, per keypoint: the 1-based point id, or `None`.
    point_of_keypoint: Vec<Vec<Option<u64>>>,
}

fn prepare(reconstruction: &Reconstruction) -> Result<Prepared<'_>, ImportError> {
    reconstruction.validate()?;
    let canonical = reconstruction
        .cameras
        .keys()
        .all(|k| k.parse::<u32>().is_ok_and(|n| n.to_string() == *k));
    let camera_ids = reconstruction
        .cameras
        .keys()
        .enumerate()
        .map(|(i, k)| {
            let id = if canonical {
                k.parse::<u32>().unwrap_or(0)
            } else {
                i as u32 + 1
            };
            (k.as_str(), id)
        })
        .collect();
    for shot in &reconstruction.shots {
        if shot.name.contains(['\n', '\r', '\0']) {
            return Err(ImportError::InvalidReconstruction {
                reason: format!(
                    "shot name {:?} contains a line break or NUL, which COLMAP files cannot hold",
                    shot.name
                ),
            });
        }
    }
    let mut point_of_keypoint: Vec<Vec<Option<u64>>> = reconstruction
        .shots
        .iter()
        .map(|s| vec![None; s.keypoints.len()])
        .collect();
    for (i, point) in reconstruction.points.iter().enumerate() {
        for obs in &point.track {
            point_of_keypoint[obs.shot as usize][obs.keypoint as usize] = Some(i as u64 + 1);
        }
    }
    Ok(Prepared {
        camera_ids,
        point_of_keypoint,
    })
}

fn create(path: &Path) -> Result<BufWriter<fs::File>, ImportError> {
    fs::File::create(path)
        .map(BufWriter::new)
        .map_err(|e| ImportError::io(path, "create", e))
}

fn create_dir(dir: &Path) -> Result<(), ImportError> {
    fs::create_dir_all(dir).map_err(|e| ImportError::io(dir, "create folder", e))
}

fn write_error(path: &Path) -> impl Fn(std::io::Error) -> ImportError + '_ {
    move |e| ImportError::io(path, "write", e)
}

fn flush(path: &Path, mut w: BufWriter<fs::File>) -> Result<(), ImportError> {
    w.flush().map_err(|e| ImportError::io(path, "write", e))
}

/// Writes `cameras.txt`, `images.txt` and `points3D.txt` into `dir`
/// (created if needed), in COLMAP's text format with full `f64` precision.
///
/// Shot names must not contain whitespace: COLMAP's own text reader stops
/// at the first space (gucr's reader takes the rest of the line).
#[allow(
    clippy::too_many_lines,
    reason = "writes the three COLMAP text files in sequence, each block mirroring COLMAP's own writer"
)]
pub fn write_text(dir: &Path, reconstruction: &Reconstruction) -> Result<(), ImportError> {
    let prepared = prepare(reconstruction)?;
    if let Some(shot) = reconstruction
        .shots
        .iter()
        .find(|s| s.name.contains(char::is_whitespace))
    {
        return Err(ImportError::InvalidReconstruction {
            reason: format!(
                "shot name {:?} contains whitespace, which COLMAP's text reader cannot read back; \
                 use the binary format or rename the image",
                shot.name
            ),
        });
    }
    create_dir(dir)?;
    let files = Files::new(dir, "txt");

    let mut w = create(&files.cameras)?;
    (|| -> std::io::Result<()> {
        writeln!(w, "# Camera list with one line of data per camera:")?;
        writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
        writeln!(w, "# Number of cameras: {}", reconstruction.cameras.len())?;
        let mut sorted: Vec<_> = reconstruction.cameras.iter().collect();
        sorted.sort_by_key(|(k, _)| prepared.camera_ids[k.as_str()]);
        for (key, camera) in sorted {
            let (model, params) = camera_to_colmap(camera);
            write!(
                w,
                "{} {} {} {}",
                prepared.camera_ids[key.as_str()],
                model_name(model),
                camera.width(),
                camera.height()
            )?;
            for p in params {
                write!(w, " {p}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    })()
    .map_err(write_error(&files.cameras))?;
    flush(&files.cameras, w)?;

    let mut w = create(&files.images)?;
    (|| -> std::io::Result<()> {
        let observations: usize = reconstruction.points.iter().map(|p| p.track.len()).sum();
        writeln!(w, "# Image list with two lines of data per image:")?;
        writeln!(
            w,
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"
        )?;
        writeln!(w, "#   POINTS2D[] as (X, Y, POINT3D_ID)")?;
        writeln!(
            w,
            "# Number of images: {}, mean observations per image: {}",
            reconstruction.shots.len(),
            if reconstruction.shots.is_empty() {
                0.0
            } else {
                observations as f64 / reconstruction.shots.len() as f64
            }
        )?;
        for (i, shot) in reconstruction.shots.iter().enumerate() {
            let q = shot.pose.quaternion();
            let t = shot.pose.translation;
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {} {}",
                i + 1,
                q.w,
                q.i,
                q.j,
                q.k,
                t.x,
                t.y,
                t.z,
                prepared.camera_ids[shot.camera_id.as_str()],
                shot.name
            )?;
            for (k, (kp, pid)) in shot
                .keypoints
                .iter()
                .zip(&prepared.point_of_keypoint[i])
                .enumerate()
            {
                if k > 0 {
                    write!(w, " ")?;
                }
                match pid {
                    Some(pid) => write!(w, "{} {} {pid}", kp.x, kp.y)?,
                    None => write!(w, "{} {} -1", kp.x, kp.y)?,
                }
            }
            writeln!(w)?;
        }
        Ok(())
    })()
    .map_err(write_error(&files.images))?;
    flush(&files.images, w)?;

    let mut w = create(&files.points)?;
    (|| -> std::io::Result<()> {
        let track_total: usize = reconstruction.points.iter().map(|p| p.track.len()).sum();
        writeln!(w, "# 3D point list with one line of data per point:")?;
        writeln!(
            w,
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        writeln!(
            w,
            "# Number of points: {}, mean track length: {}",
            reconstruction.points.len(),
            if reconstruction.points.is_empty() {
                0.0
            } else {
                track_total as f64 / reconstruction.points.len() as f64
            }
        )?;
        for (i, p) in reconstruction.points.iter().enumerate() {
            write!(
                w,
                "{} {} {} {} {} {} {} {}",
                i + 1,
                p.position.x,
                p.position.y,
                p.position.z,
                p.colour[0],
                p.colour[1],
                p.colour[2],
                p.error.unwrap_or(0.0)
            )?;
            for obs in &p.track {
                write!(w, " {} {}", obs.shot + 1, obs.keypoint)?;
            }
            writeln!(w)?;
        }
        Ok(())
    })()
    .map_err(write_error(&files.points))?;
    flush(&files.points, w)
}

/// Writes `cameras.bin`, `images.bin` and `points3D.bin` into `dir`
/// (created if needed), in COLMAP's binary format.
pub fn write_binary(dir: &Path, reconstruction: &Reconstruction) -> Result<(), ImportError> {
    let prepared = prepare(reconstruction)?;
    create_dir(dir)?;
    let files = Files::new(dir, "bin");

    let mut w = create(&files.cameras)?;
    (|| -> std::io::Result<()> {
        w.write_all(&(reconstruction.cameras.len() as u64).to_le_bytes())?;
        let mut sorted: Vec<_> = reconstruction.cameras.iter().collect();
        sorted.sort_by_key(|(k, _)| prepared.camera_ids[k.as_str()]);
        for (key, camera) in sorted {
            let (model, params) = camera_to_colmap(camera);
            w.write_all(&prepared.camera_ids[key.as_str()].to_le_bytes())?;
            w.write_all(&model.to_le_bytes())?;
            w.write_all(&u64::from(camera.width()).to_le_bytes())?;
            w.write_all(&u64::from(camera.height()).to_le_bytes())?;
            for p in params {
                w.write_all(&p.to_le_bytes())?;
            }
        }
        Ok(())
    })()
    .map_err(write_error(&files.cameras))?;
    flush(&files.cameras, w)?;

    let mut w = create(&files.images)?;
    (|| -> std::io::Result<()> {
        w.write_all(&(reconstruction.shots.len() as u64).to_le_bytes())?;
        for (i, shot) in reconstruction.shots.iter().enumerate() {
            w.write_all(&(i as u32 + 1).to_le_bytes())?;
            let q = shot.pose.quaternion();
            for v in [q.w, q.i, q.j, q.k] {
                w.write_all(&v.to_le_bytes())?;
            }
            for v in &shot.pose.translation {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&prepared.camera_ids[shot.camera_id.as_str()].to_le_bytes())?;
            w.write_all(shot.name.as_bytes())?;
            w.write_all(&[0])?;
            w.write_all(&(shot.keypoints.len() as u64).to_le_bytes())?;
            for (kp, pid) in shot.keypoints.iter().zip(&prepared.point_of_keypoint[i]) {
                w.write_all(&kp.x.to_le_bytes())?;
                w.write_all(&kp.y.to_le_bytes())?;
                w.write_all(&pid.unwrap_or(INVALID_POINT3D_ID).to_le_bytes())?;
            }
        }
        Ok(())
    })()
    .map_err(write_error(&files.images))?;
    flush(&files.images, w)?;

    let mut w = create(&files.points)?;
    (|| -> std::io::Result<()> {
        w.write_all(&(reconstruction.points.len() as u64).to_le_bytes())?;
        for (i, p) in reconstruction.points.iter().enumerate() {
            w.write_all(&(i as u64 + 1).to_le_bytes())?;
            for v in &p.position {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&p.colour)?;
            w.write_all(&p.error.unwrap_or(0.0).to_le_bytes())?;
            w.write_all(&(p.track.len() as u64).to_le_bytes())?;
            for obs in &p.track {
                w.write_all(&(obs.shot + 1).to_le_bytes())?;
                w.write_all(&obs.keypoint.to_le_bytes())?;
            }
        }
        Ok(())
    })()
    .map_err(write_error(&files.points))?;
    flush(&files.points, w)
}
