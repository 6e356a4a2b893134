//! Metric scale and gravity for a reconstruction.
//!
//! SfM reconstructions come in an arbitrary frame and scale; gucr's
//! datasets are in metres with z up. A [`Similarity`] `world' = s R world +
//! t` maps one to the other ([`Reconstruction::transformed`]); it comes from
//! one of ([`ScaleFrom`]):
//!
//! * **camera height** (`camera-height=1.6`): a plane is fitted to the
//!   points labelled as ground (`road` by default) by RANSAC (inliers within
//!   2% of the median camera-to-plane distance, 500 seeded iterations) and
//!   least squares on its inliers. Its normal, turned towards the cameras,
//!   becomes +z; the scale makes the median camera height above it the
//!   given metres; the plane becomes `z = 0` with the origin below the mean
//!   camera centre. Yaw stays as the reconstruction had it.
//! * **a distance** (`distance=A,B,METRES`): the scale makes the camera
//!   centres of frames `A` and `B` (image or frame names) that far apart.
//!   Where ground points exist, their plane also sets z up (the scale is
//!   then still the distance's); otherwise the rotation is left alone and
//!   the report says gravity was not set.
//! * **a known similarity** (a JSON file `{"scale": s, "rotation":
//!   [[r00, r01, r02], [r10, ...], [r20, ...]], "translation": [x, y, z]}`).
//!
//! [`ScaleReport`] says what was done; the importer stores it in the
//! dataset's provenance (`dataset.json` `generator.scale`), which `gucr map
//! build` copies into the map, where `gucr map info` shows it.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

use super::{Point, Reconstruction, Shot};
use crate::rigid::{Pose, nearest_rotation};
use crate::rng::Rng;

/// `world' = scale · rotation · world + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Similarity {
    /// Positive scale.
    pub scale: f64,
    /// Rotation (row-major 3x3 in JSON).
    #[serde(with = "rotation_rows")]
    pub rotation: Rotation3<f64>,
    /// Translation, in the new frame.
    #[serde(with = "vector_array")]
    pub translation: Vector3<f64>,
}

mod vector_array {
    use nalgebra::Vector3;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub(super) fn serialize<S: Serializer>(v: &Vector3<f64>, s: S) -> Result<S::Ok, S::Error> {
        [v.x, v.y, v.z].serialize(s)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vector3<f64>, D::Error> {
        let [x, y, z] = <[f64; 3]>::deserialize(d)?;
        Ok(Vector3::new(x, y, z))
    }
}

mod rotation_rows {
    use nalgebra::{Matrix3, Rotation3};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub(super) fn serialize<S: Serializer>(r: &Rotation3<f64>, s: S) -> Result<S::Ok, S::Error> {
        let m = r.matrix();
        let rows: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        rows.serialize(s)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Rotation3<f64>, D::Error> {
        let rows = <[[f64; 3]; 3]>::deserialize(d)?;
        let m = Matrix3::from_fn(|i, j| rows[i][j]);
        if !m.iter().all(|v| v.is_finite()) {
            return Err(serde::de::Error::custom("rotation must be finite"));
        }
        let r = super::nearest_rotation(&m);
        if (r.matrix() - m).norm() > 1e-6 {
            return Err(serde::de::Error::custom(
                "rotation is not a rotation matrix (orthonormal, determinant +1) to 1e-6",
            ));
        }
        Ok(r)
    }
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Applies it to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }

    /// Whether the scale is positive and everything finite.
    pub fn is_valid(&self) -> bool {
        self.scale.is_finite()
            && self.scale > 0.0
            && self.translation.iter().all(|v| v.is_finite())
            && self.rotation.matrix().iter().all(|v| v.is_finite())
    }

    /// The `camera_from_world` pose in the new frame of a camera whose pose
    /// was `pose` in the old one. The camera frame is scaled too, so that
    /// the new translation is in the new (metric) units:
    /// `R' = R_c Rᵀ`, `t' = s t_c − R' t`.
    pub fn transform_pose(&self, pose: &Pose) -> Pose {
        let rotation = pose.rotation * self.rotation.inverse();
        let translation = self.scale * pose.translation - (rotation * self.translation);
        Pose::new(rotation, translation)
    }
}

impl Reconstruction {
    /// This reconstruction in the frame `world' = similarity(world)`: points
    /// moved, poses as [`Similarity::transform_pose`]; cameras, keypoints,
    /// colours, errors (pixels) and tracks unchanged.
    pub fn transformed(&self, similarity: &Similarity) -> Self {
        Self {
            cameras: self.cameras.clone(),
            shots: self
                .shots
                .iter()
                .map(|s| Shot {
                    pose: similarity.transform_pose(&s.pose),
                    ..s.clone()
                })
                .collect(),
            points: self
                .points
                .iter()
                .map(|p| Point {
                    position: similarity.apply(&p.position),
                    ..p.clone()
                })
                .collect(),
        }
    }
}

/// How the metric frame is set.
#[derive(Debug, Clone, PartialEq)]
pub enum ScaleFrom {
    /// The cameras are this many metres above the ground plane.
    CameraHeight {
        /// Metres.
        height_m: f64,
    },
    /// The camera centres of two frames are this far apart.
    Distance {
        /// Image or frame name.
        a: String,
        /// Image or frame name.
        b: String,
        /// Metres.
        metres: f64,
    },
    /// A known similarity.
    Similarity(Similarity),
}

impl ScaleFrom {
    /// Parses `camera-height=M` or `distance=A,B,M` (a similarity comes
    /// from a file: see [`ScaleFrom::Similarity`]).
    ///
    /// # Errors
    /// A message saying the accepted forms.
    pub fn parse(text: &str) -> Result<Self, String> {
        let forms = "expected camera-height=METRES, distance=FRAME_A,FRAME_B,METRES or \
                     similarity=FILE.json";
        let positive = |v: &str| -> Result<f64, String> {
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(format!("{v:?} is not a positive number of metres; {forms}")),
            }
        };
        match text.split_once('=') {
            Some(("camera-height", v)) => Ok(Self::CameraHeight {
                height_m: positive(v)?,
            }),
            Some(("distance", v)) => {
                let parts: Vec<&str> = v.split(',').collect();
                match parts.as_slice() {
                    [a, b, m] if !a.is_empty() && !b.is_empty() && a != b => Ok(Self::Distance {
                        a: (*a).to_string(),
                        b: (*b).to_string(),
                        metres: positive(m)?,
                    }),
                    _ => Err(format!(
                        "{text:?}: distance needs two different frame names and metres; {forms}"
                    )),
                }
            }
            _ => Err(format!("{text:?}: {forms}")),
        }
    }
}

/// What [`similarity_for`] did (stored in the dataset's provenance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleReport {
    /// `camera-height`, `distance` or `similarity`.
    pub method: String,
    /// The request, as given (`camera-height=1.6`, ...).
    pub request: String,
    /// The similarity applied.
    pub similarity: Similarity,
    /// Whether z is now up (from the ground plane, or a given similarity).
    pub gravity: bool,
    /// Ground points used for the plane (0: no plane).
    pub ground_points: usize,
    /// Of those, inliers of the plane.
    pub ground_inliers: usize,
    /// RMS distance of the inliers to the plane, metres (after scaling).
    pub ground_rms_m: Option<f64>,
    /// Median camera height above the plane, metres (after scaling).
    pub camera_height_m: Option<f64>,
    /// Spread (median absolute deviation) of the camera heights, metres.
    pub camera_height_mad_m: Option<f64>,
}

impl ScaleReport {
    /// One line for people.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "{} (scale {:.6}{})",
            self.request,
            self.similarity.scale,
            if self.gravity {
                ", z up"
            } else {
                ", gravity not set"
            }
        );
        if let (Some(h), Some(mad), Some(rms)) = (
            self.camera_height_m,
            self.camera_height_mad_m,
            self.ground_rms_m,
        ) {
            let _ = write!(
                s,
                "; ground plane from {} of {} points (rms {:.3} m), cameras {:.3} m above it \
                 (MAD {:.3} m)",
                self.ground_inliers, self.ground_points, rms, h, mad
            );
        }
        s
    }
}

/// A plane `normal · x + offset = 0`, `|normal| = 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane3 {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Offset.
    pub offset: f64,
}

impl Plane3 {
    /// Signed distance.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) + self.offset
    }
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    })
}

/// The least-squares plane of points (the normal is the smallest
/// eigenvector of their covariance).
fn least_squares_plane(points: &[Vector3<f64>]) -> Option<Plane3> {
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    // Bounded: a covariance that overflowed (coordinates beyond ~1e150)
    // gives no plane rather than an unbounded eigen-solver run.
    if !cov.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = nalgebra::SymmetricEigen::try_new(
        cov,
        f64::EPSILON,
        crate::rigid::MAX_DECOMPOSITION_ITERATIONS,
    )?;
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = eig.eigenvectors.column(k).into_owned().normalize();
    normal.iter().all(|v| v.is_finite()).then(|| Plane3 {
        normal,
        offset: -normal.dot(&mean),
    })
}

/// Fits a plane to `points` by RANSAC (seeded) with inlier threshold
/// `threshold`, refined by least squares on the inliers. Returns the plane
/// and its inlier count.
pub fn fit_plane(points: &[Vector3<f64>], threshold: f64, seed: u64) -> Option<(Plane3, usize)> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = Rng::new(seed);
    let mut best: Option<(Plane3, usize)> = None;
    let mut sample = [0usize; 3];
    for _ in 0..500 {
        rng.distinct_indices(points.len(), &mut sample);
        let [a, b, c] = sample.map(|i| points[i]);
        let n = (b - a).cross(&(c - a));
        if n.norm() <= f64::EPSILON * (b - a).norm() * (c - a).norm() {
            continue;
        }
        let normal = n.normalize();
        let plane = Plane3 {
            normal,
            offset: -normal.dot(&a),
        };
        let inliers = points
            .iter()
            .filter(|p| plane.distance(p).abs() <= threshold)
            .count();
        if best.is_none_or(|(_, n)| inliers > n) {
            best = Some((plane, inliers));
        }
    }
    let (plane, _) = best?;
    let inliers: Vec<Vector3<f64>> = points
        .iter()
        .filter(|p| plane.distance(p).abs() <= threshold)
        .copied()
        .collect();
    let refined = least_squares_plane(&inliers)?;
    let count = points
        .iter()
        .filter(|p| refined.distance(p).abs() <= threshold)
        .count();
    Some((refined, count))
}

/// Why [`similarity_for`] failed: says what to do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--scale-from {request}: {reason}")]
pub struct ScaleError {
    /// The request.
    pub request: String,
    /// What is wrong and what to do.
    pub reason: String,
}

/// The fewest ground points a plane is fitted to.
pub const MIN_GROUND_POINTS: usize = 20;

/// The similarity that puts `reconstruction` in metres with z up (module
/// docs). `ground` are the positions of the points labelled as ground;
/// `request` is the text recorded in the report.
///
/// # Errors
/// [`ScaleError`]: too few ground points for camera-height, an unknown
/// frame name, coincident cameras, cameras on the plane.
#[allow(
    clippy::too_many_lines,
    reason = "one branch per documented scale source, each with its own checks"
)]
pub fn similarity_for(
    reconstruction: &Reconstruction,
    ground: &[Vector3<f64>],
    scale_from: &ScaleFrom,
    request: &str,
) -> Result<ScaleReport, ScaleError> {
    let fail = |reason: String| ScaleError {
        request: request.to_string(),
        reason,
    };
    let centres: Vec<Vector3<f64>> = reconstruction
        .shots
        .iter()
        .map(|s| s.pose.centre_in_world())
        .collect();
    let mut report = ScaleReport {
        method: match scale_from {
            ScaleFrom::CameraHeight { .. } => "camera-height",
            ScaleFrom::Distance { .. } => "distance",
            ScaleFrom::Similarity(_) => "similarity",
        }
        .into(),
        request: request.to_string(),
        similarity: Similarity::identity(),
        gravity: false,
        ground_points: ground.len(),
        ground_inliers: 0,
        ground_rms_m: None,
        camera_height_m: None,
        camera_height_mad_m: None,
    };
    if let ScaleFrom::Similarity(s) = scale_from {
        if !s.is_valid() {
            return Err(fail(
                "the similarity needs a positive scale and finite values".into(),
            ));
        }
        report.similarity = *s;
        report.gravity = true;
        return Ok(report);
    }

    // The ground plane, in the reconstruction's units.
    let extent = {
        let mean = centres.iter().sum::<Vector3<f64>>() / centres.len().max(1) as f64;
        let mut d: Vec<f64> = ground.iter().map(|p| (p - mean).norm()).collect();
        median(&mut d).unwrap_or(0.0)
    };
    let plane = if ground.len() >= MIN_GROUND_POINTS && extent > 0.0 {
        // A first fit with a loose threshold gives the camera height; the
        // final threshold is 2% of it.
        fit_plane(ground, 0.05 * extent, 11).and_then(|(first, _)| {
            let mut h: Vec<f64> = centres.iter().map(|c| first.distance(c).abs()).collect();
            let height = median(&mut h)?;
            (height > 0.0)
                .then(|| fit_plane(ground, 0.02 * height, 12))
                .flatten()
        })
    } else {
        None
    };
    let plane = plane.map(|(mut plane, inliers)| {
        // The normal towards the cameras.
        let above = centres.iter().filter(|c| plane.distance(c) > 0.0).count();
        if 2 * above < centres.len() {
            plane.normal = -plane.normal;
            plane.offset = -plane.offset;
        }
        (plane, inliers)
    });

    let scale = match scale_from {
        ScaleFrom::CameraHeight { height_m } => {
            let Some((plane, _)) = plane else {
                return Err(fail(format!(
                    "needs at least {MIN_GROUND_POINTS} points labelled as ground (found {}) \
                     to fit the ground plane: check --ground-label names a label of the table \
                     (e.g. road), or use distance=A,B,METRES",
                    ground.len()
                )));
            };
            let mut h: Vec<f64> = centres.iter().map(|c| plane.distance(c)).collect();
            let height = median(&mut h).unwrap_or(0.0);
            if height <= 0.0 {
                return Err(fail(
                    "the cameras are not above the fitted ground plane; check the ground label"
                        .into(),
                ));
            }
            height_m / height
        }
        ScaleFrom::Distance { a, b, metres } => {
            let find = |name: &str| {
                reconstruction
                    .shots
                    .iter()
                    .position(|s| s.name == name || crate::dataset::frame_name(&s.name) == name)
                    .ok_or_else(|| {
                        fail(format!(
                            "no image or frame is named {name:?} (names look like {:?})",
                            reconstruction.shots.first().map_or("", |s| s.name.as_str())
                        ))
                    })
            };
            let (i, j) = (find(a)?, find(b)?);
            let d = (centres[i] - centres[j]).norm();
            if d <= 0.0 || !d.is_finite() {
                return Err(fail(format!(
                    "frames {a:?} and {b:?} have the same camera centre; pick two frames apart"
                )));
            }
            metres / d
        }
        // Returned above, before the plane.
        ScaleFrom::Similarity(_) => return Ok(report),
    };

    let (rotation, translation) = match plane {
        Some((plane, inliers)) => {
            let rotation = Rotation3::rotation_between(&plane.normal, &Vector3::z())
                .unwrap_or_else(|| {
                    // Normal exactly -z: half a turn about x.
                    Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                });
            let mean = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
            let foot = mean - plane.distance(&mean) * plane.normal;
            report.gravity = true;
            report.ground_inliers = inliers;
            let threshold_inliers: Vec<f64> = ground
                .iter()
                .map(|p| plane.distance(p))
                .filter(|d| d.abs() <= 0.02 * extent.max(f64::MIN_POSITIVE))
                .collect();
            let rms = if threshold_inliers.is_empty() {
                0.0
            } else {
                (threshold_inliers.iter().map(|d| d * d).sum::<f64>()
                    / threshold_inliers.len() as f64)
                    .sqrt()
            };
            report.ground_rms_m = Some(rms * scale);
            let mut h: Vec<f64> = centres.iter().map(|c| scale * plane.distance(c)).collect();
            let height = median(&mut h);
            if let Some(height) = height {
                let mut dev: Vec<f64> = h.iter().map(|x| (x - height).abs()).collect();
                report.camera_height_mad_m = median(&mut dev);
            }
            report.camera_height_m = height;
            (rotation, -(scale * (rotation * foot)))
        }
        None => (Rotation3::identity(), Vector3::zeros()),
    };
    report.similarity = Similarity {
        scale,
        rotation,
        translation,
    };
    Ok(report)
}

/// Reads a similarity JSON file's text.
///
/// # Errors
/// The parser's message.
pub fn parse_similarity(text: &str) -> Result<Similarity, String> {
    let s: Similarity = serde_json::from_str(text).map_err(|e| {
        format!(
            "{e}; expected {{\"scale\": s, \"rotation\": [[3 numbers] x 3], \"translation\": \
             [x, y, z]}}"
        )
    })?;
    if !s.is_valid() {
        return Err("the scale must be positive and every number finite".into());
    }
    Ok(s)
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_transform_keeps_projections_and_scales_the_camera_frame() {
        let sim = Similarity {
            scale: 2.5,
            rotation: Rotation3::from_euler_angles(0.3, -0.2, 1.1),
            translation: Vector3::new(1.0, -2.0, 0.5),
        };
        let pose = Pose::new(
            Rotation3::from_euler_angles(-0.1, 0.4, 0.2),
            Vector3::new(0.3, 0.1, -2.0),
        );
        let p = Vector3::new(4.0, -1.0, 3.0);
        let x = pose.transform_point(&p);
        let x2 = sim.transform_pose(&pose).transform_point(&sim.apply(&p));
        assert!((x2 - 2.5 * x).norm() < 1e-12, "{x2} vs {x}");
        let c2 = sim.transform_pose(&pose).centre_in_world();
        assert!((c2 - sim.apply(&pose.centre_in_world())).norm() < 1e-12);
    }

    #[test]
    fn parse_accepts_the_documented_forms() {
        assert_eq!(
            ScaleFrom::parse("camera-height=1.6").unwrap(),
            ScaleFrom::CameraHeight { height_m: 1.6 }
        );
        assert_eq!(
            ScaleFrom::parse("distance=a.jpg,b.jpg,12.5").unwrap(),
            ScaleFrom::Distance {
                a: "a.jpg".into(),
                b: "b.jpg".into(),
                metres: 12.5
            }
        );
        for bad in [
            "camera-height=-1",
            "distance=a,a,3",
            "distance=a,b",
            "height=2",
        ] {
            assert!(ScaleFrom::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn similarity_json_round_trips_and_rejects_non_rotations() {
        let sim = Similarity {
            scale: 0.5,
            rotation: Rotation3::from_euler_angles(0.1, 0.2, 0.3),
            translation: Vector3::new(1.0, 2.0, 3.0),
        };
        let text = serde_json::to_string(&sim).unwrap();
        let back = parse_similarity(&text).unwrap();
        assert!((back.rotation.matrix() - sim.rotation.matrix()).norm() < 1e-12);
        let skew = r#"{"scale": 1, "rotation": [[1,0,0],[0,2,0],[0,0,1]], "translation": [0,0,0]}"#;
        assert!(parse_similarity(skew).is_err());
        let neg = r#"{"scale": -1, "rotation": [[1,0,0],[0,1,0],[0,0,1]], "translation": [0,0,0]}"#;
        assert!(parse_similarity(neg).is_err());
    }

    #[test]
    fn a_tilted_noisy_plane_is_found() {
        let mut rng = Rng::new(5);
        let tilt = Rotation3::from_euler_angles(0.4, -0.3, 0.0);
        let mut points: Vec<Vector3<f64>> = (0..400)
            .map(|_| {
                let p = Vector3::new(
                    20.0 * rng.unit_f64() - 10.0,
                    20.0 * rng.unit_f64() - 10.0,
                    0.01 * (rng.unit_f64() - 0.5),
                );
                tilt * p
            })
            .collect();
        // 25% outliers above the plane.
        points.extend((0..100).map(|_| tilt * Vector3::new(rng.unit_f64(), rng.unit_f64(), 3.0)));
        let (plane, inliers) = fit_plane(&points, 0.05, 1).unwrap();
        assert!((400..420).contains(&inliers), "{inliers}");
        let angle = plane.normal.dot(&(tilt * Vector3::z())).abs().acos();
        assert!(angle < 1e-3, "{angle}");
    }
}
