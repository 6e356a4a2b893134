//! What the viewer shows, loaded from a map, a results folder and datasets.
//!
//! - The map (`.gmap`): point cloud (positions, RGB, labels), cuboids, label table.
//! - The database trajectory: from `--database D`, else from the dataset the
//!   map was built from (its `provenance.dataset`, resolved against the working
//!   directory and the map's folders). The map itself stores no database poses.
//! - A results folder of `gucr localise --out O`: `O/poses.jsonl` (estimates)
//!   and, when present, `O/points.ply` (the cumulative predicted cloud with the
//!   extra properties `query` and `error_m`).
//! - Ground truth: the query dataset (`--gt D`, else `metrics.json`'s
//!   `ground_truth`), matched to results by frame name; its panoramas are shown
//!   for the selected query.
//!
//! The dataset folders are read by one function, [`gather_datasets`], into a
//! [`SceneData`] that the desktop loader ([`Scene::load`]) applies directly
//! and `gucr view --serve` serves as `/data/scene.json` to the web build
//! ([`Scene::from_bytes`] applies it the same way).

use std::path::{Path, PathBuf};

use gucr_core::dataset::Dataset;
use gucr_core::map::gmap::section;
use gucr_core::map::{Cuboid, GMap};
use gucr_core::nalgebra::Vector3;
use gucr_core::pose::Quality;
use gucr_core::results::{POSES_JSONL, QueryRecord, RecordedMetrics, parse_records};
use gucr_core::{Camera, LabelId, LabelTable, Pose};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::ViewError;

/// Where to load a scene from.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// The map file.
    pub map: PathBuf,
    /// A results folder of `gucr localise --out`.
    pub results: Option<PathBuf>,
    /// The query dataset with ground-truth poses (and panoramas).
    pub gt: Option<PathBuf>,
    /// The database dataset (for the yellow trail); default: the map's provenance.
    pub database: Option<PathBuf>,
}

/// The files of a results folder of `gucr localise --out`, already read
/// (fetched by the web build, or picked by the user).
#[derive(Debug, Clone, Default)]
pub struct ResultFiles {
    /// Where they came from (a URL or a folder name), for messages.
    pub source: String,
    /// `poses.jsonl`.
    pub poses_jsonl: String,
    /// `points.ply`, when the results have one.
    pub points_ply: Option<Vec<u8>>,
}

/// The map's point cloud.
#[derive(Debug, Clone, Default)]
pub struct MapPoints {
    /// World positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// RGB colours.
    pub rgb: Vec<[u8; 3]>,
    /// Labels (ids into the map's label table).
    pub labels: Vec<LabelId>,
}

/// The cumulative predicted point cloud of a results folder, sorted by query.
#[derive(Debug, Clone, Default)]
pub struct PredictedPoints {
    /// World positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Predicted labels.
    pub labels: Vec<LabelId>,
    /// Index (in `Scene::queries`) of the query each point came from.
    pub query: Vec<u32>,
    /// Distance to the true scene coordinate, metres (NaN without ground truth).
    pub error_m: Vec<f32>,
    /// Points of query `q` are `offsets[q]..offsets[q + 1]`.
    pub offsets: Vec<usize>,
}

impl PredictedPoints {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// One query of a results folder.
#[derive(Debug, Clone)]
pub struct QueryView {
    /// Its index in `poses.jsonl`.
    pub index: usize,
    /// Frame name.
    pub name: String,
    /// Whether it was localised.
    pub ok: bool,
    /// The failure reason, when it failed.
    pub reason: Option<String>,
    /// The estimate, `camera_from_world`.
    pub estimate: Option<Pose>,
    /// The ground truth, `camera_from_world`, when a ground-truth dataset has this frame.
    pub truth: Option<Pose>,
    /// RANSAC inliers.
    pub num_inliers: Option<u64>,
    /// Inlier ratio.
    pub inlier_ratio: Option<f64>,
    /// The quality figures, as written by `gucr localise` (a figure the
    /// file leaves out is NaN).
    pub quality: Option<Quality>,
    /// Position error, metres (from the results, else from `truth`).
    pub position_error_m: Option<f64>,
    /// Rotation error, degrees.
    pub rotation_error_deg: Option<f64>,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Smallest corner.
    pub min: [f32; 3],
    /// Largest corner.
    pub max: [f32; 3],
}

impl Default for Bounds {
    fn default() -> Self {
        Self::empty()
    }
}

impl Bounds {
    /// The empty box (grows with [`Bounds::extend`]).
    pub fn empty() -> Self {
        Self {
            min: [f32::INFINITY; 3],
            max: [f32::NEG_INFINITY; 3],
        }
    }

    /// Grows the box to hold `p` (non-finite points are ignored).
    pub fn extend(&mut self, p: [f32; 3]) {
        if p.iter().all(|v| v.is_finite()) {
            for (k, v) in p.into_iter().enumerate() {
                self.min[k] = self.min[k].min(v);
                self.max[k] = self.max[k].max(v);
            }
        }
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.min[0] > self.max[0]
    }

    /// The centre.
    pub fn centre(&self) -> [f32; 3] {
        std::array::from_fn(|k| 0.5 * (self.min[k] + self.max[k]))
    }

    /// The largest side length.
    pub fn size(&self) -> f32 {
        (0..3)
            .map(|k| self.max[k] - self.min[k])
            .fold(0.0, f32::max)
    }

    /// Whether `p` lies inside the box grown by `margin` on every side.
    pub fn contains(&self, p: [f32; 3], margin: f32) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] - margin && p[k] <= self.max[k] + margin)
    }
}

/// Everything the viewer draws.
#[derive(Debug, Default)]
pub struct Scene {
    /// The map file.
    pub map_path: PathBuf,
    /// The map's labels.
    pub labels: LabelTable,
    /// The map's point cloud (empty for a cuboid-only map).
    pub map_points: MapPoints,
    /// The map's cuboids.
    pub cuboids: Vec<Cuboid>,
    /// Database camera centres in order (the yellow trail).
    pub database: Vec<[f32; 3]>,
    /// The results' queries, in `poses.jsonl` order.
    pub queries: Vec<QueryView>,
    /// The cumulative predicted cloud, when the results have one.
    pub predicted: Option<PredictedPoints>,
    /// The query dataset, for panoramas (desktop).
    pub query_dataset: Option<Dataset>,
    /// The query dataset's camera (for the label overlay of panoramas).
    pub query_camera: Option<Camera>,
    /// Panorama URLs by frame name (web: fetched when a query is selected).
    pub panorama_urls: std::collections::HashMap<String, String>,
    /// Non-fatal problems met while loading (shown to the user).
    pub warnings: Vec<String>,
    /// Bounds of the map (points, cuboids, database trail).
    pub bounds: Bounds,
}

impl Scene {
    /// Loads a scene. Errors name the file and the fix; missing optional parts
    /// (no database found, no `points.ply`) become [`Scene::warnings`].
    pub fn load(options: &LoadOptions) -> Result<Self, ViewError> {
        let map = GMap::open(&options.map)?;
        let datasets = gather_datasets(&map, options)?;
        let mut scene = Self::from_map(&map, options.map.clone());
        scene.apply_database(&datasets.data);
        if let Some(results) = &options.results {
            scene.load_results(&map, results, &datasets.data)?;
        } else {
            scene.apply_camera(&datasets.data);
        }
        scene.query_dataset = datasets.query;
        Ok(scene)
    }

    /// A scene from files already in memory (the web build): the map's bytes
    /// (`map_name` is its URL or file name, for messages), optionally a
    /// results folder's files, and optionally what the dataset folders add
    /// (the database trail, ground truth, panoramas: the [`SceneData`] that
    /// `gucr view --serve` serves as `/data/scene.json`, since a browser
    /// cannot read dataset folders).
    pub fn from_bytes(
        map_name: &str,
        map_bytes: &[u8],
        results: Option<&ResultFiles>,
        data: Option<&SceneData>,
    ) -> Result<Self, ViewError> {
        let map = GMap::from_bytes(map_bytes)?;
        let empty = SceneData::default();
        let data = data.unwrap_or(&empty);
        let mut scene = Self::from_map(&map, PathBuf::from(map_name));
        scene.apply_database(data);
        if let Some(r) = results {
            let dir = Path::new(&r.source);
            let poses_path = dir.join(POSES_JSONL);
            scene.parse_poses(&r.poses_jsonl, &poses_path)?;
            scene.apply_ground_truth(data, &poses_path);
            scene.check_poses_in_map(&poses_path, &scene.map_path)?;
            let ply = dir.join("points.ply");
            match &r.points_ply {
                Some(bytes) => scene.predicted = Some(scene.parse_predicted(bytes, &ply)?),
                None => scene.warnings.push(format!(
                    "{} is absent: no cumulative point cloud",
                    ply.display()
                )),
            }
        } else {
            scene.apply_camera(data);
        }
        Ok(scene)
    }

    /// The database trail (and bounds) and the warnings of `data`.
    fn apply_database(&mut self, data: &SceneData) {
        self.database = data
            .database
            .iter()
            .map(|c| to_f32(&c.camera_from_world.centre_in_world()))
            .collect();
        self.warnings.extend(data.warnings.iter().cloned());
        self.compute_bounds();
    }

    /// The query camera and panorama URLs of `data`.
    fn apply_camera(&mut self, data: &SceneData) {
        self.query_camera = data.camera;
        self.panorama_urls = data
            .panoramas
            .iter()
            .map(|p| (p.name.clone(), p.url.clone()))
            .collect();
    }

    /// Matches the ground-truth poses of `data` to the queries by frame
    /// name, filling in errors the results lack.
    fn apply_ground_truth(&mut self, data: &SceneData, poses_path: &Path) {
        self.apply_camera(data);
        let Some(gt_source) = &data.ground_truth_source else {
            return;
        };
        let truths: std::collections::HashMap<&str, &Pose> = data
            .ground_truth
            .iter()
            .map(|c| (c.name.as_str(), &c.camera_from_world))
            .collect();
        let mut matched = 0;
        for q in &mut self.queries {
            if let Some(&&truth) = truths.get(q.name.as_str()) {
                if q.position_error_m.is_none()
                    && let Some(e) = &q.estimate
                {
                    q.position_error_m = Some(e.position_error(&truth));
                    q.rotation_error_deg = Some(e.rotation_error_deg(&truth));
                }
                q.truth = Some(truth);
                matched += 1;
            }
        }
        if matched == 0 {
            self.warnings.push(format!(
                "no query of {} is a frame of the ground truth {gt_source}: pass the query folder as --gt",
                poses_path.display(),
            ));
        }
    }

    /// The map's labels, points and cuboids.
    fn from_map(map: &GMap, map_path: PathBuf) -> Self {
        let mut scene = Self {
            map_path,
            labels: map.labels().clone(),
            ..Self::default()
        };
        if let (Some(p), Some(c), Some(l)) = (
            map.point_positions(),
            map.point_colours(),
            map.point_labels(),
        ) {
            scene.map_points = MapPoints {
                positions: p.to_vec(),
                rgb: c.to_vec(),
                labels: l.to_vec(),
            };
        }
        scene.cuboids = map.cuboids().map(<[Cuboid]>::to_vec).unwrap_or_default();
        scene
    }

    fn compute_bounds(&mut self) {
        let mut b = Bounds::empty();
        for &p in &self.map_points.positions {
            b.extend(p);
        }
        for c in &self.cuboids {
            for corner in c.corners() {
                b.extend(to_f32(&corner));
            }
        }
        for &p in &self.database {
            b.extend(p);
        }
        self.bounds = b;
    }

    fn load_results(
        &mut self,
        map: &GMap,
        results: &Path,
        data: &SceneData,
    ) -> Result<(), ViewError> {
        let poses_path = results.join(POSES_JSONL);
        let text = std::fs::read_to_string(&poses_path).map_err(|source| ViewError::Io {
            path: poses_path.clone(),
            source,
        })?;
        let metrics_path = results.join("metrics.json");
        if let Some(recorded) = read_metrics(results).and_then(|m| m.map) {
            check_same_map(map, &options_map(map), &recorded, &metrics_path)?;
        }
        self.parse_poses(&text, &poses_path)?;
        self.apply_ground_truth(data, &poses_path);
        self.check_poses_in_map(&poses_path, map.source())?;
        let ply = results.join("points.ply");
        if ply.exists() {
            let bytes = std::fs::read(&ply).map_err(|source| ViewError::Io {
                path: ply.clone(),
                source,
            })?;
            self.predicted = Some(self.parse_predicted(&bytes, &ply)?);
        } else {
            self.warnings.push(format!(
                "{} is absent: no cumulative point cloud",
                ply.display()
            ));
        }
        Ok(())
    }

    /// Reads `poses.jsonl` (named `poses_path` in messages) into the
    /// queries, with the core's reader of the results folder.
    fn parse_poses(&mut self, text: &str, poses_path: &Path) -> Result<(), ViewError> {
        let records = parse_records(text, poses_path)?;
        self.queries.extend(records.into_iter().map(query_view));
        if self.queries.is_empty() {
            return Err(ViewError::BadResults {
                path: poses_path.to_path_buf(),
                message: "no queries; run `gucr localise` again".into(),
            });
        }
        Ok(())
    }

    /// Results of another map put every camera far outside this map.
    fn check_poses_in_map(&self, poses_path: &Path, map: &Path) -> Result<(), ViewError> {
        if self.bounds.is_empty() {
            return Ok(());
        }
        let centres: Vec<[f32; 3]> = self
            .queries
            .iter()
            .filter_map(|q| q.estimate.as_ref())
            .map(|p| to_f32(&p.centre_in_world()))
            .collect();
        let margin = 0.25 * self.bounds.size().max(10.0);
        if !centres.is_empty() && centres.iter().all(|&c| !self.bounds.contains(c, margin)) {
            return Err(ViewError::WrongMap {
                path: poses_path.to_path_buf(),
                map: map.to_path_buf(),
                reason: format!(
                    "none of its {} estimated cameras lies within the map's extent",
                    centres.len()
                ),
            });
        }
        Ok(())
    }

    fn parse_predicted(&self, bytes: &[u8], ply: &Path) -> Result<PredictedPoints, ViewError> {
        let (cloud, extras) =
            gucr_core::ply::parse_ply_with_extras(bytes, ply, &["query", "error_m"])?;
        let bad = |message: String| ViewError::BadResults {
            path: ply.to_path_buf(),
            message,
        };
        let Some(query) = extras.first().cloned().flatten() else {
            return Err(bad(
                "no per-point `query` property; write it with `gucr localise --out`".into(),
            ));
        };
        let error_m = extras
            .get(1)
            .cloned()
            .flatten()
            .unwrap_or_else(|| vec![f64::NAN; cloud.len()]);
        let n_queries = self.queries.len();
        let n_labels = self.labels.len();
        let mut order: Vec<usize> = (0..cloud.len()).collect();
        for (i, &q) in query.iter().enumerate() {
            if !(q >= 0.0 && (q as usize) < n_queries) {
                return Err(ViewError::WrongMap {
                    path: ply.to_path_buf(),
                    map: self.map_path.clone(),
                    reason: format!(
                        "point {i} comes from query {q}, but poses.jsonl has {n_queries} queries"
                    ),
                });
            }
            if usize::from(cloud.labels[i]) >= n_labels {
                return Err(ViewError::WrongMap {
                    path: ply.to_path_buf(),
                    map: self.map_path.clone(),
                    reason: format!(
                        "point {i} has label {}, but the map has {n_labels} labels",
                        cloud.labels[i]
                    ),
                });
            }
        }
        order.sort_by_key(|&i| query[i] as u32);
        let mut offsets = vec![0usize; n_queries + 1];
        for &q in &query {
            offsets[q as usize + 1] += 1;
        }
        for q in 0..n_queries {
            offsets[q + 1] += offsets[q];
        }
        Ok(PredictedPoints {
            positions: order
                .iter()
                .map(|&i| {
                    let p = cloud.positions[i];
                    [p.x, p.y, p.z]
                })
                .collect(),
            labels: order.iter().map(|&i| cloud.labels[i]).collect(),
            query: order.iter().map(|&i| query[i] as u32).collect(),
            error_m: order.iter().map(|&i| error_m[i] as f32).collect(),
            offsets,
        })
    }
}

/// A camera of a dataset: its frame name and pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedPose {
    /// Frame name.
    pub name: String,
    /// The pose, world to camera.
    pub camera_from_world: Pose,
}

/// Where a query's panorama can be fetched.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PanoramaRef {
    /// Frame name.
    pub name: String,
    /// URL (relative to the page), e.g. `data/query/000003.png`.
    pub url: String,
}

/// What the dataset folders add to a map and results: the database trail,
/// the ground-truth query poses and the query panoramas. Read from disk by
/// [`gather_datasets`] (the desktop loader), and served as JSON
/// (`/data/scene.json` of `gucr view --serve`) to the web build, which
/// cannot list folders.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneData {
    /// The database cameras in order (the yellow trail).
    #[serde(default)]
    pub database: Vec<NamedPose>,
    /// The ground-truth dataset's name (for messages), when there is one.
    #[serde(default)]
    pub ground_truth_source: Option<String>,
    /// The ground-truth query cameras (matched to results by name).
    #[serde(default)]
    pub ground_truth: Vec<NamedPose>,
    /// The query dataset's camera (the label overlay projects through it).
    #[serde(default)]
    pub camera: Option<Camera>,
    /// Query panoramas (filled in by the server; empty on the desktop, which
    /// reads them from the dataset).
    #[serde(default)]
    pub panoramas: Vec<PanoramaRef>,
    /// Non-fatal problems (a database that is not found).
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl SceneData {
    /// Parses the JSON of [`SceneData::to_json`].
    pub fn from_json(text: &str) -> Result<Self, ViewError> {
        serde_json::from_str(text).map_err(|e| ViewError::BadResults {
            path: PathBuf::from("scene.json"),
            message: format!("not the scene JSON of `gucr view --serve` ({e})"),
        })
    }

    /// The JSON served as `/data/scene.json`.
    pub fn to_json(&self) -> String {
        // Poses, names and numbers always serialise.
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// [`SceneData`] read from the dataset folders, and the datasets themselves.
#[derive(Debug)]
pub struct Datasets {
    /// What the scene takes from them.
    pub data: SceneData,
    /// The query (ground-truth) dataset, when there is one.
    pub query: Option<Dataset>,
}

/// Reads the dataset folders a scene needs: the database (`--database`,
/// else the map's `provenance.dataset`, resolved against the working
/// directory and the map's folders; not found is a warning) and the query
/// dataset with ground truth (`--gt`, else the results' `metrics.json`
/// `ground_truth`). The one dataset reader of the desktop viewer and of
/// `/data/scene.json`.
pub fn gather_datasets(map: &GMap, options: &LoadOptions) -> Result<Datasets, ViewError> {
    let mut data = SceneData::default();
    let database_dir = if let Some(d) = &options.database {
        Some(d.clone())
    } else {
        let recorded = map.provenance().get("dataset").and_then(Value::as_str);
        match recorded {
            Some(p) => {
                let found = resolve_recorded(p, &options.map);
                if found.is_none() {
                    data.warnings.push(format!(
                        "the map was built from the database {p}, which is not found: \
                         pass --database D to show the database trail"
                    ));
                }
                found
            }
            None => None,
        }
    };
    if let Some(dir) = database_dir {
        data.database = named_poses(&open_dataset(&dir)?);
    }
    let gt_dir = options.gt.clone().or_else(|| {
        let results = options.results.as_deref()?;
        read_metrics(results)?
            .ground_truth
            .and_then(|p| resolve_recorded(&p, results))
    });
    let query = gt_dir.as_deref().map(open_dataset).transpose()?;
    if let (Some(dir), Some(q)) = (&gt_dir, &query) {
        data.ground_truth_source = Some(dir.display().to_string());
        data.ground_truth = named_poses(q);
        data.camera = Some(*q.camera());
    }
    Ok(Datasets { data, query })
}

fn named_poses(dataset: &Dataset) -> Vec<NamedPose> {
    dataset
        .frames()
        .iter()
        .map(|f| NamedPose {
            name: f.name.clone(),
            camera_from_world: f.camera_from_world,
        })
        .collect()
}

/// The results' `metrics.json`, when it has a readable one (the view needs
/// only the map and ground truth it names, and works without them).
fn read_metrics(results: &Path) -> Option<RecordedMetrics> {
    RecordedMetrics::read(results).ok().flatten()
}

fn options_map(map: &GMap) -> PathBuf {
    map.source().to_path_buf()
}

/// When `metrics.json` names a map that exists and is of another city (other
/// labels, camera or instances) than ours, the results belong to another map.
fn check_same_map(
    map: &GMap,
    map_path: &Path,
    recorded: &str,
    metrics_path: &Path,
) -> Result<(), ViewError> {
    let Some(other) = resolve_recorded(recorded, metrics_path) else {
        return Ok(());
    };
    if let (Ok(a), Ok(b)) = (
        std::fs::canonicalize(&other),
        std::fs::canonicalize(map_path),
    ) && a == b
    {
        return Ok(());
    }
    // The same city: the same label table, camera and instances. The point
    // cloud, cuboids, statistics, network and provenance may differ, so a
    // network map's results (often built without points) show on the
    // point-cloud map of the same city.
    let crc = |m: &GMap, name: &str| {
        m.sections()
            .iter()
            .find(|s| s.name == name)
            .map(|s| s.crc32)
    };
    let same = match GMap::open(&other) {
        Ok(o) => [section::LABELS, section::CAMERA, section::INSTANCE_LABEL]
            .iter()
            .all(|name| crc(&o, name) == crc(map, name)),
        Err(_) => true,
    };
    if same {
        Ok(())
    } else {
        Err(ViewError::WrongMap {
            path: metrics_path.to_path_buf(),
            map: map_path.to_path_buf(),
            reason: format!("it records the map {recorded}, whose contents differ"),
        })
    }
}

/// A path recorded in a file (relative to where the tool ran): tried as is,
/// then against `anchor`'s folders, nearest first.
fn resolve_recorded(recorded: &str, anchor: &Path) -> Option<PathBuf> {
    let p = PathBuf::from(recorded);
    if p.exists() {
        return Some(p);
    }
    if p.is_absolute() {
        return None;
    }
    let start = if anchor.is_dir() {
        Some(anchor)
    } else {
        anchor.parent()
    };
    start?
        .ancestors()
        .map(|dir| dir.join(&p))
        .find(|candidate| candidate.exists())
}

fn open_dataset(dir: &Path) -> Result<Dataset, ViewError> {
    Dataset::open(dir).map_err(|source| ViewError::Dataset {
        path: dir.to_path_buf(),
        source,
    })
}

fn to_f32(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// What the viewer shows of a record (a failed query has no inliers).
fn query_view(r: QueryRecord) -> QueryView {
    let ok = r.ok();
    QueryView {
        index: r.index,
        ok,
        reason: r.reason,
        estimate: r.camera_from_world,
        truth: None,
        num_inliers: ok.then_some(r.num_inliers as u64),
        inlier_ratio: ok.then_some(r.inlier_ratio),
        quality: r.quality,
        position_error_m: r.position_error_m,
        rotation_error_deg: r.rotation_error_deg,
        name: r.name,
    }
}

/// The display colour of a label: fixed colours for the stuff classes, a
/// distinct blue-to-magenta hue per instance, so that red, green and yellow
/// stay reserved for estimates, ground truth and the database.
pub fn label_colour(labels: &LabelTable, id: LabelId) -> [u8; 3] {
    let Some(label) = labels.get(id) else {
        return [128, 128, 128];
    };
    if label.is_instance {
        // Golden-ratio hues in [180°, 330°), three lightness levels.
        let k = f32::from(id);
        let hue = 180.0 + (k * 0.618_034).fract() * 150.0;
        let value = [0.95, 0.75, 0.6][usize::from(id) % 3];
        return hsv(hue, 0.55, value);
    }
    match label.class.as_str() {
        "sky" => [170, 200, 235],
        "road" => [90, 90, 96],
        "sidewalk" => [150, 150, 150],
        "ground" => [140, 120, 95],
        "tree" => [70, 110, 60],
        "pole" => [160, 110, 200],
        "car" => [230, 140, 40],
        _ => hsv((f32::from(id) * 47.0) % 360.0, 0.3, 0.7),
    }
}

fn hsv(h: f32, s: f32, v: f32) -> [u8; 3] {
    let c = v * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let m = v - c;
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    [
        ((r + m) * 255.0).round() as u8,
        ((g + m) * 255.0).round() as u8,
        ((b + m) * 255.0).round() as u8,
    ]
}
