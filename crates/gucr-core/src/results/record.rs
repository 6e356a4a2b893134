//! One line of `poses.jsonl`: [`QueryRecord`] and its [`Timing`].

use serde::{Deserialize, Deserializer, Serialize};

use crate::Pose;
use crate::label_align::LabelAlignReport;
use crate::localise::Localised;
use crate::metrics::SceneCoordCounts;
use crate::pose::Quality;

/// One line of `poses.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct QueryRecord {
    /// Position of the query in the batch (0-based, sorted by name/file).
    pub index: usize,
    /// The query's name (file stem).
    pub name: String,
    /// `ok` or `failed`.
    pub status: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The pose estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_from_world: Option<Pose>,
    /// Its inverse.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_from_camera: Option<Pose>,
    /// The camera centre in the world, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_centre: Option<[f64; 3]>,
    /// Correspondences given to RANSAC.
    #[serde(default)]
    pub num_correspondences: usize,
    /// RANSAC inliers of the final pose.
    #[serde(default)]
    pub num_inliers: usize,
    /// Inliers over correspondences.
    #[serde(default)]
    pub inlier_ratio: f64,
    /// RANSAC iterations.
    #[serde(default)]
    pub iterations: usize,
    /// The pose's quality figures. JSON has no infinity: a figure written as
    /// `null` (an unconstrained pose's infinite sigma) reads back as
    /// infinity, a figure left out (hand-written files) as NaN.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "lenient_quality"
    )]
    pub quality: Option<Quality>,
    /// Distance between the estimated and true camera centres, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_error_m: Option<f64>,
    /// Angle between the estimated and true rotations, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_error_deg: Option<f64>,
    /// Scene-coordinate counts against the ground truth (absent without
    /// depth), with the distances in 5 cm bins (`dist_hist_5cm`): what
    /// `gucr eval` pools into the pixel metrics and `gucr plot` into the
    /// curve of pixels within a distance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_coordinates: Option<SceneCoordCounts>,
    /// The pose refinement after RANSAC (absent when it did not run): whether
    /// its pose was kept, the label agreement before and after, its time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align: Option<LabelAlignReport>,
    /// Why the refinement could not run (RANSAC's pose was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_align_error: Option<String>,
    /// Points of this query in the cumulative cloud (after subsampling).
    #[serde(default)]
    pub n_points: usize,
    /// Milliseconds per stage.
    #[serde(default)]
    pub timing_ms: Timing,
    /// The line this record was read from (empty: not written yet). The
    /// summary files copy it: a pose read back from JSON and written again
    /// could differ in the last bits.
    #[serde(skip)]
    pub line: String,
}

fn lenient_quality<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Quality>, D::Error> {
    #[derive(Deserialize)]
    struct Loose {
        #[serde(default = "missing")]
        inlier_ratio: Option<f64>,
        #[serde(default = "missing")]
        mean_inlier_error_deg: Option<f64>,
        #[serde(default = "missing")]
        position_sigma_m: Option<f64>,
        #[serde(default = "missing")]
        rotation_sigma_deg: Option<f64>,
    }
    // Absent: NaN; present but null: infinity (what serde_json writes for it).
    #[allow(clippy::unnecessary_wraps)] // serde's `default` must give the field's type
    fn missing() -> Option<f64> {
        Some(f64::NAN)
    }
    let f = |v: Option<f64>| v.unwrap_or(f64::INFINITY);
    Ok(Option::<Loose>::deserialize(d)?.map(|q| Quality {
        inlier_ratio: f(q.inlier_ratio),
        mean_inlier_error_deg: f(q.mean_inlier_error_deg),
        position_sigma_m: f(q.position_sigma_m),
        rotation_sigma_deg: f(q.rotation_sigma_deg),
    }))
}

impl QueryRecord {
    /// A failed record (until [`localised`](Self::localised) says otherwise).
    pub fn new(index: usize, name: String, timing_ms: Timing) -> Self {
        Self {
            index,
            name,
            status: "failed".into(),
            reason: None,
            camera_from_world: None,
            world_from_camera: None,
            camera_centre: None,
            num_correspondences: 0,
            num_inliers: 0,
            inlier_ratio: 0.0,
            iterations: 0,
            quality: None,
            position_error_m: None,
            rotation_error_deg: None,
            scene_coordinates: None,
            label_align: None,
            label_align_error: None,
            n_points: 0,
            timing_ms,
            line: String::new(),
        }
    }

    /// Records a pose, and its errors when the truth is known.
    pub fn localised(&mut self, loc: &Localised, truth: Option<&Pose>) {
        let pose = loc.result.pose;
        let c = pose.centre_in_world();
        self.status = "ok".into();
        self.reason = None;
        self.camera_from_world = Some(pose);
        self.world_from_camera = Some(pose.inverse());
        self.camera_centre = Some([c.x, c.y, c.z]);
        self.num_correspondences = loc.used.len();
        self.num_inliers = loc.result.num_inliers;
        self.inlier_ratio = loc.result.quality.inlier_ratio;
        self.iterations = loc.result.iterations;
        self.quality = Some(loc.result.quality);
        if let Some(truth) = truth {
            self.position_error_m = Some(pose.position_error(truth));
            self.rotation_error_deg = Some(pose.rotation_error_deg(truth));
        }
    }

    /// A direct pose (a `pose_nc` network's) has no RANSAC behind it: no
    /// correspondences, inliers or iterations, and no quality figures.
    pub fn direct_pose(&mut self) {
        self.num_correspondences = 0;
        self.num_inliers = 0;
        self.inlier_ratio = 0.0;
        self.iterations = 0;
        self.quality = None;
    }

    /// Whether the query localised.
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }

    /// Marks the query failed.
    pub fn fail(&mut self, reason: String) {
        self.status = "failed".into();
        self.reason = Some(reason);
        self.camera_from_world = None;
        self.world_from_camera = None;
        self.camera_centre = None;
        self.position_error_m = None;
        self.rotation_error_deg = None;
    }

    /// Parses one line (without its newline) and checks it: a status of
    /// `ok` or `failed`, a pose when it is `ok`, and a distance histogram
    /// that agrees with the scene-coordinate counts.
    pub fn from_line(line: &str) -> Result<Self, String> {
        let mut r: Self = serde_json::from_str(line).map_err(|e| e.to_string())?;
        match r.status.as_str() {
            "ok" if r.camera_from_world.is_none() => {
                return Err("status ok but no camera_from_world".into());
            }
            "ok" | "failed" => {}
            other => return Err(format!("status {other:?} is neither \"ok\" nor \"failed\"")),
        }
        if let Some(c) = &r.scene_coordinates {
            c.check().map_err(|e| format!("scene_coordinates: {e}"))?;
        }
        line.clone_into(&mut r.line);
        Ok(r)
    }
}

/// Milliseconds per stage of one query: `load`, `predict`, `localise` with
/// `--oracle`; `decode`, `resize`, `inference`, `postprocess`, `localise`
/// with the map's network (`wait` there: time the prepared input waited for
/// the network).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timing {
    /// Oracle: reading labels and depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load: Option<f64>,
    /// Oracle: simulated predictions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predict: Option<f64>,
    /// Reading and decoding the image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decode: Option<f64>,
    /// Resizing and normalising.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resize: Option<f64>,
    /// Waiting in the queue for the network.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wait: Option<f64>,
    /// ONNX Runtime.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inference: Option<f64>,
    /// Argmax, softmax, filter, bearings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub postprocess: Option<f64>,
    /// Unwhitening, RANSAC, refinement.
    #[serde(default)]
    pub localise: f64,
    /// The pose refinement from the labels after RANSAC.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<f64>,
    /// Scoring against the truth and point selection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<f64>,
}
