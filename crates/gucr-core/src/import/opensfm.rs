//! OpenSfM reconstructions: `reconstruction.json` and `tracks.csv`.
//!
//! `reconstruction.json` is a list of reconstructions, each with
//! `cameras` (by id), `shots` (by image name: `rotation`, an axis-angle
//! vector, and `translation` of `camera_from_world`, and a `camera` id) and
//! `points` (by track id: `coordinates` and `color`). Other fields (GPS,
//! rigs, biases, `reference_lla`) are ignored.
//!
//! # Cameras
//! * `spherical` / `equirectangular` become [`Camera::Equirectangular`].
//! * `perspective` (`focal` normalised by `max(width, height)`) becomes a
//!   pinhole with `fx = fy = focal * max(w, h)` and the principal point at
//!   the image centre, `(w / 2, h / 2)` in gucr's pixel convention (OpenSfM
//!   normalises pixel `(col, row)` to `((col + 0.5 - w/2) / size, ...)`).
//! * `brown`, `radial` and `simple_radial` with all distortion terms zero
//!   become a pinhole with `fx = focal_x * size`, `fy = focal_y * size`,
//!   `cx = w/2 + c_x * size`, `cy = h/2 + c_y * size`. (The writer uses a
//!   zero-distortion `brown` for pinholes that `perspective` cannot express.)
//! * Non-zero `k1`/`k2`/... and every fisheye model (`fisheye`,
//!   `fisheye_opencv`, `fisheye62`, `fisheye624`, `dual`) are refused with
//!   [`ImportError::UnsupportedCamera`]: undistort first (`opensfm undistort`)
//!   and import `undistorted/reconstruction.json`.
//!
//! # Tracks
//! `reconstruction.json` holds no 2D observations; OpenSfM keeps them in
//! `tracks.csv` (`image`, `track_id`, `feature_id`, `x`, `y`, ... with
//! normalised `x`, `y`, tab-separated). [`read_with_tracks`] attaches them as
//! keypoints and point tracks, so that [`super::labels`] can vote point
//! labels from the observations. [`write_tracks`] writes them back (version
//! `v2`, with only keypoints that belong to a track).

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::{Choice, ImportError, Observation, Point, Reconstruction, Shot, image_size};
use crate::camera::Camera;
use crate::rigid::Pose;

#[derive(Deserialize)]
struct JsonReconstruction {
    #[serde(default)]
    cameras: BTreeMap<String, JsonCamera>,
    #[serde(default)]
    shots: BTreeMap<String, JsonShot>,
    #[serde(default)]
    points: BTreeMap<String, JsonPoint>,
}

#[derive(Deserialize, Serialize, Default)]
struct JsonCamera {
    #[serde(skip_serializing_if = "Option::is_none")]
    projection_type: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    width: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    height: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    focal: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    focal_x: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    focal_y: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    c_x: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    c_y: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    k1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    k2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    k3: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    p1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    p2: Option<f64>,
}

#[derive(Deserialize, Serialize)]
struct JsonShot {
    rotation: [f64; 3],
    #[serde(default)]
    translation: [f64; 3],
    camera: String,
}

#[derive(Deserialize, Serialize)]
struct JsonPoint {
    coordinates: [f64; 3],
    color: [f64; 3],
}

#[derive(Serialize)]
struct JsonReconstructionOut<'a> {
    cameras: BTreeMap<&'a str, JsonCamera>,
    shots: BTreeMap<&'a str, JsonShot>,
    points: BTreeMap<String, JsonPoint>,
}

/// Converts an OpenSfM camera, or explains why not: `(model, hint)` for
/// unsupported models, `Err(Ok(reason))` for invalid values.
fn camera_from_json(camera: &JsonCamera) -> Result<Camera, Result<String, (String, String)>> {
    let projection = camera.projection_type.as_deref().unwrap_or("perspective");
    let width = image_size(camera.width.unwrap_or(0.0), "width").map_err(Ok)?;
    let height = image_size(camera.height.unwrap_or(0.0), "height").map_err(Ok)?;
    let size = f64::from(width.max(height));
    let (w, h) = (f64::from(width), f64::from(height));
    let require = |v: Option<f64>, what: &str| {
        v.ok_or_else(|| Ok(format!("{projection} camera without {what}")))
    };
    let undistort =
        |terms: &[(&str, Option<f64>)]| -> Result<(), Result<String, (String, String)>> {
            let nonzero: Vec<String> = terms
                .iter()
                .filter(|(_, v)| v.is_some_and(|v| v != 0.0))
                .map(|(name, v)| format!("{name} = {}", v.unwrap_or(0.0)))
                .collect();
            if nonzero.is_empty() {
                Ok(())
            } else {
                Err(Err((
                    projection.to_string(),
                    format!(
                        "it has non-zero distortion ({}); gucr models undistorted pinholes only: \
                     run `opensfm undistort` and import undistorted/reconstruction.json",
                        nonzero.join(", ")
                    ),
                )))
            }
        };
    let camera_out = match projection {
        // OpenSfM scales both normalised axes by max(width, height): a
        // spherical image spans 2π across its width and `2π h / w` down its
        // height, a full sphere only when width = 2 height (gucr's and
        // COLMAP's EQUIRECTANGULAR give the height π whatever the aspect).
        "spherical" | "equirectangular" if width != 2 * height => {
            return Err(Err((
                projection.to_string(),
                format!(
                    "the image is {width}x{height}, but OpenSfM's {projection} model is a full \
                     360x180 degree panorama only at width = 2 x height (it scales both axes by \
                     the larger side, so this image would cover {:.1} degrees of latitude); gucr \
                     reads full-sphere panoramas only: pad or resample the images to {width}x{} \
                     and set the camera's height to {} (or width to {})",
                    360.0 * h / w,
                    width / 2,
                    width / 2,
                    2 * height
                ),
            )));
        }
        "spherical" | "equirectangular" => Camera::equirectangular(width, height),
        "perspective" => {
            undistort(&[("k1", camera.k1), ("k2", camera.k2)])?;
            let f = require(camera.focal, "focal")? * size;
            Camera::pinhole(width, height, f, f, w / 2.0, h / 2.0)
        }
        "brown" | "radial" | "simple_radial" => {
            undistort(&[
                ("k1", camera.k1),
                ("k2", camera.k2),
                ("k3", camera.k3),
                ("p1", camera.p1),
                ("p2", camera.p2),
            ])?;
            Camera::pinhole(
                width,
                height,
                require(camera.focal_x, "focal_x")? * size,
                require(camera.focal_y, "focal_y")? * size,
                w / 2.0 + camera.c_x.unwrap_or(0.0) * size,
                h / 2.0 + camera.c_y.unwrap_or(0.0) * size,
            )
        }
        "fisheye" | "fisheye_opencv" | "fisheye62" | "fisheye624" | "dual" => {
            return Err(Err((
                projection.to_string(),
                "a fisheye projection is no pinhole even without distortion: run \
                 `opensfm undistort` and import undistorted/reconstruction.json"
                    .into(),
            )));
        }
        other => {
            return Err(Err((
                other.to_string(),
                "unknown OpenSfM projection_type (gucr reads spherical, equirectangular, \
                 perspective, and brown/radial/simple_radial without distortion)"
                    .into(),
            )));
        }
    };
    camera_out.validate().map_err(|e| Ok(e.to_string()))?;
    Ok(camera_out)
}

fn camera_to_json(camera: &Camera) -> JsonCamera {
    match *camera {
        Camera::Equirectangular { width, height } => JsonCamera {
            projection_type: Some("spherical".into()),
            width: Some(f64::from(width)),
            height: Some(f64::from(height)),
            ..JsonCamera::default()
        },
        Camera::Pinhole {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        } => {
            let (w, h) = (f64::from(width), f64::from(height));
            let size = w.max(h);
            if fx == fy && cx == w / 2.0 && cy == h / 2.0 {
                JsonCamera {
                    projection_type: Some("perspective".into()),
                    width: Some(w),
                    height: Some(h),
                    focal: Some(fx / size),
                    k1: Some(0.0),
                    k2: Some(0.0),
                    ..JsonCamera::default()
                }
            } else {
                JsonCamera {
                    projection_type: Some("brown".into()),
                    width: Some(w),
                    height: Some(h),
                    focal_x: Some(fx / size),
                    focal_y: Some(fy / size),
                    c_x: Some((cx - w / 2.0) / size),
                    c_y: Some((cy - h / 2.0) / size),
                    k1: Some(0.0),
                    k2: Some(0.0),
                    k3: Some(0.0),
                    p1: Some(0.0),
                    p2: Some(0.0),
                    ..JsonCamera::default()
                }
            }
        }
    }
}

/// Orders OpenSfM point keys: numerically where they are numbers.
fn key_order(a: &str, b: &str) -> std::cmp::Ordering {
    match (a.parse::<u64>(), b.parse::<u64>()) {
        (Ok(x), Ok(y)) => x.cmp(&y).then_with(|| a.cmp(b)),
        (Ok(_), Err(_)) => std::cmp::Ordering::Less,
        (Err(_), Ok(_)) => std::cmp::Ordering::Greater,
        (Err(_), Err(_)) => a.cmp(b),
    }
}

/// Parses one reconstruction; also returns the point keys (track ids).
fn convert(
    path: &Path,
    index: usize,
    json: JsonReconstruction,
) -> Result<(Reconstruction, Vec<String>), ImportError> {
    let record = |what: String| format!("reconstruction {index}, {what}");
    let mut cameras = BTreeMap::new();
    for (id, camera) in &json.cameras {
        let converted = camera_from_json(camera).map_err(|e| match e {
            Ok(reason) => ImportError::invalid(path, record(format!("camera {id:?}")), reason),
            Err((model, hint)) => ImportError::UnsupportedCamera {
                path: path.to_path_buf(),
                record: record(format!("camera {id:?}")),
                model,
                hint,
            },
        })?;
        cameras.insert(id.clone(), converted);
    }
    let mut shots = Vec::with_capacity(json.shots.len());
    for (name, shot) in json.shots {
        if !cameras.contains_key(&shot.camera) {
            return Err(ImportError::invalid(
                path,
                record(format!("shot {name:?}")),
                format!(
                    "references camera {:?}, which is not in this reconstruction's cameras",
                    shot.camera
                ),
            ));
        }
        let pose = Pose::from_axis_angle(
            Vector3::from(shot.rotation),
            Vector3::from(shot.translation),
        );
        if !pose.is_finite() {
            return Err(ImportError::invalid(
                path,
                record(format!("shot {name:?}")),
                "the pose is not finite",
            ));
        }
        shots.push(Shot {
            name,
            camera_id: shot.camera,
            pose,
            keypoints: Vec::new(),
        });
    }
    let mut keyed: Vec<(String, JsonPoint)> = json.points.into_iter().collect();
    keyed.sort_by(|a, b| key_order(&a.0, &b.0));
    let mut keys = Vec::with_capacity(keyed.len());
    let mut points = Vec::with_capacity(keyed.len());
    for (key, point) in keyed {
        let mut colour = [0u8; 3];
        for (c, &v) in colour.iter_mut().zip(&point.color) {
            if !(0.0..=255.0).contains(&v) {
                return Err(ImportError::invalid(
                    path,
                    record(format!("point {key:?}")),
                    format!("color {:?} is outside 0..=255", point.color),
                ));
            }
            *c = v.round() as u8;
        }
        points.push(Point {
            position: Vector3::from(point.coordinates),
            colour,
            error: None,
            track: Vec::new(),
        });
        keys.push(key);
    }
    Ok((
        Reconstruction {
            cameras,
            shots,
            points,
        },
        keys,
    ))
}

fn parse_file(path: &Path) -> Result<Vec<(Reconstruction, Vec<String>)>, ImportError> {
    let bytes =
        fs::read(path).map_err(|e| ImportError::open(path, "OpenSfM reconstruction.json", e))?;
    let json: Vec<JsonReconstruction> =
        serde_json::from_slice(&bytes).map_err(|source| ImportError::Json {
            path: path.to_path_buf(),
            source,
        })?;
    json.into_iter()
        .enumerate()
        .map(|(i, r)| convert(path, i, r))
        .collect()
}

/// Reads every reconstruction of a `reconstruction.json`.
pub fn read_all(path: &Path) -> Result<Vec<Reconstruction>, ImportError> {
    Ok(parse_file(path)?.into_iter().map(|(r, _)| r).collect())
}

/// Reads one reconstruction of a `reconstruction.json`.
///
/// Shots are ordered by name, points by track id (numerically).
pub fn read(path: &Path, choice: Choice) -> Result<Reconstruction, ImportError> {
    let mut all = read_all(path)?;
    let sizes: Vec<_> = all.iter().map(Reconstruction::sizes).collect();
    let index = choice.index(path, &sizes)?;
    Ok(all.swap_remove(index))
}

/// Reads one reconstruction and attaches the observations of its points
/// from OpenSfM's `tracks.csv` (rows of other images or of tracks that are
/// not points of this reconstruction are skipped).
pub fn read_with_tracks(
    reconstruction_path: &Path,
    tracks_path: &Path,
    choice: Choice,
) -> Result<Reconstruction, ImportError> {
    let mut parsed = parse_file(reconstruction_path)?;
    let sizes: Vec<_> = parsed.iter().map(|(r, _)| r.sizes()).collect();
    let index = choice.index(reconstruction_path, &sizes)?;
    let (mut reconstruction, keys) = parsed.swap_remove(index);
    attach_tracks(tracks_path, &mut reconstruction, &keys)?;
    Ok(reconstruction)
}

fn attach_tracks(
    path: &Path,
    reconstruction: &mut Reconstruction,
    point_keys: &[String],
) -> Result<(), ImportError> {
    let file =
        fs::File::open(path).map_err(|e| ImportError::open(path, "OpenSfM tracks.csv", e))?;
    let shot_of: HashMap<&str, usize> = reconstruction
        .shots
        .iter()
        .enumerate()
        .map(|(i, s)| (s.name.as_str(), i))
        .collect();
    let point_of: HashMap<&str, usize> = point_keys
        .iter()
        .enumerate()
        .map(|(i, k)| (k.as_str(), i))
        .collect();
    // (shot, keypoint position, point) in file order.
    let mut rows: Vec<(usize, Vector2<f64>, usize, usize)> = Vec::new();
    for (number, line) in BufReader::new(file).lines().enumerate() {
        let number = number + 1;
        let line = line.map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData => ImportError::Parse {
                path: path.to_path_buf(),
                line: number,
                reason: "not valid UTF-8 text".into(),
            },
            _ => ImportError::io(path, "read", e),
        })?;
        if line.trim().is_empty() || line.starts_with("OPENSFM_TRACKS_VERSION") {
            continue;
        }
        let fields: Vec<&str> = line.split('\t').collect();
        let parse_err = |reason: String| ImportError::Parse {
            path: path.to_path_buf(),
            line: number,
            reason,
        };
        if fields.len() < 5 {
            return Err(parse_err(format!(
                "{} tab-separated fields, expected at least 5 (image, track_id, feature_id, x, y)",
                fields.len()
            )));
        }
        let (Some(&shot), Some(&point)) = (shot_of.get(fields[0]), point_of.get(fields[1])) else {
            continue;
        };
        let coordinate = |i: usize, what: &str| -> Result<f64, ImportError> {
            match fields[i].trim().parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(parse_err(format!(
                    "{what} {:?} is not a finite number",
                    fields[i]
                ))),
            }
        };
        let (xn, yn) = (coordinate(3, "x")?, coordinate(4, "y")?);
        let camera = reconstruction.cameras[&reconstruction.shots[shot].camera_id];
        let (w, h) = (f64::from(camera.width()), f64::from(camera.height()));
        let size = w.max(h);
        rows.push((
            shot,
            Vector2::new(xn * size + w / 2.0, yn * size + h / 2.0),
            point,
            number,
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for (shot, pixel, point, number) in rows {
        if !seen.insert((shot, point)) {
            return Err(ImportError::Parse {
                path: path.to_path_buf(),
                line: number,
                reason: format!(
                    "track {:?} is observed twice in image {:?}",
                    point_keys[point], reconstruction.shots[shot].name
                ),
            });
        }
        let keypoints = &mut reconstruction.shots[shot].keypoints;
        let keypoint = keypoints.len() as u32;
        keypoints.push(pixel);
        reconstruction.points[point].track.push(Observation {
            shot: shot as u32,
            keypoint,
        });
    }
    reconstruction
        .validate()
        .map_err(|e| ImportError::invalid(path, "tracks", e.to_string()))
}

pub use crate::rigid::axis_angle;

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), ImportError> {
    let file = fs::File::create(path).map_err(|e| ImportError::io(path, "create", e))?;
    let mut w = BufWriter::new(file);
    serde_json::to_writer(&mut w, value).map_err(|e| ImportError::io(path, "write", e.into()))?;
    w.flush().map_err(|e| ImportError::io(path, "write", e))
}

/// Writes reconstructions as an OpenSfM `reconstruction.json`.
///
/// Point keys are the point indices; keypoints and tracks go to
/// `tracks.csv` ([`write_tracks`]), errors are not stored.
pub fn write(path: &Path, reconstructions: &[Reconstruction]) -> Result<(), ImportError> {
    let mut out = Vec::with_capacity(reconstructions.len());
    for r in reconstructions {
        r.validate()?;
        out.push(JsonReconstructionOut {
            cameras: r
                .cameras
                .iter()
                .map(|(id, c)| (id.as_str(), camera_to_json(c)))
                .collect(),
            shots: r
                .shots
                .iter()
                .map(|s| {
                    (
                        s.name.as_str(),
                        JsonShot {
                            rotation: axis_angle(&s.pose.rotation).into(),
                            translation: s.pose.translation.into(),
                            camera: s.camera_id.clone(),
                        },
                    )
                })
                .collect(),
            points: r
                .points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    (
                        i.to_string(),
                        JsonPoint {
                            coordinates: p.position.into(),
                            color: p.colour.map(f64::from),
                        },
                    )
                })
                .collect(),
        });
    }
    write_json(path, &out)
}

/// Writes the observations of a reconstruction as an OpenSfM `tracks.csv`
/// (version `v2`): one row per track observation, ordered by shot then
/// keypoint, with the point index as track id, the keypoint index as
/// feature id, normalised coordinates, scale 0, the point colour and no
/// segmentation (`-1`). Keypoints outside every track are not written.
pub fn write_tracks(path: &Path, reconstruction: &Reconstruction) -> Result<(), ImportError> {
    reconstruction.validate()?;
    if let Some(shot) = reconstruction
        .shots
        .iter()
        .find(|s| s.name.contains(['\t', '\n', '\r']))
    {
        return Err(ImportError::InvalidReconstruction {
            reason: format!(
                "shot name {:?} contains a tab or line break, which tracks.csv cannot hold",
                shot.name
            ),
        });
    }
    let mut rows: Vec<(Observation, usize)> = reconstruction
        .points
        .iter()
        .enumerate()
        .flat_map(|(i, p)| p.track.iter().map(move |&o| (o, i)))
        .collect();
    rows.sort_unstable();
    let file = fs::File::create(path).map_err(|e| ImportError::io(path, "create", e))?;
    let mut w = BufWriter::new(file);
    (|| -> std::io::Result<()> {
        writeln!(w, "OPENSFM_TRACKS_VERSION_v2")?;
        for (obs, point) in rows {
            let shot = &reconstruction.shots[obs.shot as usize];
            let camera = reconstruction.cameras[&shot.camera_id];
            let (cw, ch) = (f64::from(camera.width()), f64::from(camera.height()));
            let size = cw.max(ch);
            let kp = shot.keypoints[obs.keypoint as usize];
            let [r, g, b] = reconstruction.points[point].colour;
            writeln!(
                w,
                "{}\t{point}\t{}\t{}\t{}\t0\t{r}\t{g}\t{b}\t-1\t-1",
                shot.name,
                obs.keypoint,
                (kp.x - cw / 2.0) / size,
                (kp.y - ch / 2.0) / size
            )?;
        }
        w.flush()
    })()
    .map_err(|e| ImportError::io(path, "write", e))
}
