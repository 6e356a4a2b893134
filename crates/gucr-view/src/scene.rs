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
    /// Results folders of `gucr localise --out`, one method each (the
    /// first is red, then black, blue and [`METHOD_COLOURS`]).
    pub results: Vec<PathBuf>,
    /// The methods' names in the legend, in the order of `results` (default:
    /// the folder's name).
    pub labels: Vec<String>,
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
    /// The method's name in the legend (default: the last part of `source`).
    pub label: Option<String>,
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

/// The cumulative predicted point cloud of a results folder, sorted by the
/// row (in [`Scene::rows`]) of the query each point came from.
#[derive(Debug, Clone, Default)]
pub struct PredictedPoints {
    /// World positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Predicted labels.
    pub labels: Vec<LabelId>,
    /// The row (in [`Scene::rows`]) of the query each point came from.
    pub query: Vec<u32>,
    /// Distance to the true scene coordinate, metres (NaN without ground truth).
    pub error_m: Vec<f32>,
    /// Points of row `r` are `offsets[r]..offsets[r + 1]`.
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

/// The colours of the methods, in order: the paper's (its own estimates
/// red, the competing loss black, PoseNet blue), then a palette that keeps
/// clear of the ground truth's green and the database's yellow. Black
/// markers get a light ring on the dark background.
pub const METHOD_COLOURS: [[u8; 3]; 8] = [
    [235, 30, 30],
    [16, 16, 16],
    [40, 110, 250],
    [255, 140, 0],
    [230, 60, 220],
    [0, 205, 215],
    [150, 90, 40],
    [170, 130, 255],
];

/// The colour of method `k` (the palette repeats past its end).
pub fn method_colour(k: usize) -> [u8; 3] {
    METHOD_COLOURS[k % METHOD_COLOURS.len()]
}

/// One results folder in the view: a method of the comparison.
#[derive(Debug, Clone)]
pub struct Method {
    /// Its name in the legend and the query list.
    pub label: String,
    /// The results folder (or URL) it came from.
    pub source: PathBuf,
    /// Its colour (estimates, lines, predicted points off by more than the
    /// error threshold).
    pub colour: [u8; 3],
    /// Its queries, in `poses.jsonl` order.
    pub queries: Vec<QueryView>,
    /// The row (in [`Scene::rows`]) of each of its queries.
    pub rows: Vec<usize>,
    /// Its cumulative predicted cloud, when the results have one.
    pub predicted: Option<PredictedPoints>,
    /// The percentage of its pixels within each distance, 5 cm to 5 m (the
    /// paper's Figure 4a, as `gucr plot` draws it), when its records hold
    /// the distance histogram.
    pub pixel_curve: Option<Vec<(f64, f64)>>,
}

impl Method {
    /// Its position (m) or rotation (deg) errors sorted from the smallest
    /// (Figures 4c, 4d): `(rank, error)` of the localised queries with an
    /// error, and how many failed.
    pub fn sorted_errors(&self, rotation: bool) -> gucr_core::results::curves::SortedErrors {
        let errors: Vec<f64> = self
            .queries
            .iter()
            .filter(|q| q.truth.is_some() || q.position_error_m.is_some())
            .map(|q| {
                let e = if rotation {
                    q.rotation_error_deg
                } else {
                    q.position_error_m
                };
                e.filter(|_| q.ok).unwrap_or(f64::INFINITY)
            })
            .collect();
        gucr_core::results::curves::sorted_errors(&errors)
    }

    /// Queries localised.
    pub fn localised(&self) -> usize {
        self.queries.iter().filter(|q| q.ok).count()
    }

    /// The median position (m) and rotation (deg) errors of the queries
    /// with an error (failures count as infinite, as in the metrics), if any.
    pub fn median_errors(&self) -> Option<(f64, f64)> {
        let with_truth: Vec<&QueryView> = self
            .queries
            .iter()
            .filter(|q| q.truth.is_some() || q.position_error_m.is_some())
            .collect();
        if with_truth.is_empty() {
            return None;
        }
        let median = |f: &dyn Fn(&QueryView) -> Option<f64>| {
            let v: Vec<f64> = with_truth
                .iter()
                .map(|q| f(q).filter(|_| q.ok).unwrap_or(f64::INFINITY))
                .collect();
            gucr_core::metrics::percentile(&v, 50.0)
        };
        Some((
            median(&|q| q.position_error_m),
            median(&|q| q.rotation_error_deg),
        ))
    }
}

/// One line of the query list: a frame name, and each method's query of it.
#[derive(Debug, Clone)]
pub struct QueryRow {
    /// Frame name.
    pub name: String,
    /// The ground truth, `camera_from_world`, when a dataset or a method has it.
    pub truth: Option<Pose>,
    /// Per method (in [`Scene::methods`] order), the index of its query of
    /// this frame in [`Method::queries`], if it has one.
    pub entries: Vec<Option<usize>>,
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
    /// The results shown, one method each.
    pub methods: Vec<Method>,
    /// The query list: one row per frame name over all methods, in the
    /// first method's order, then the names only later methods have. The
    /// sequence slider, the selection and the GPU's per-vertex keys count rows.
    pub rows: Vec<QueryRow>,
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
        check_labels(&options.labels, options.results.len())?;
        let map = GMap::open(&options.map)?;
        let datasets = gather_datasets(&map, options)?;
        let mut scene = Self::from_map(&map, options.map.clone());
        scene.apply_database(&datasets.data);
        scene.apply_camera(&datasets.data);
        for (k, results) in options.results.iter().enumerate() {
            let label = options.labels.get(k).cloned();
            let method = scene.load_results(&map, results, label, &datasets.data)?;
            scene.methods.push(method);
        }
        scene.finish_methods(&datasets.data);
        scene.query_dataset = datasets.query;
        Ok(scene)
    }

    /// A scene from files already in memory (the web build): the map's bytes
    /// (`map_name` is its URL or file name, for messages), the files of any
    /// number of results folders (one method each), and optionally what the
    /// dataset folders add (the database trail, ground truth, panoramas: the
    /// [`SceneData`] that `gucr view --serve` serves as `/data/scene.json`,
    /// since a browser cannot read dataset folders).
    pub fn from_bytes(
        map_name: &str,
        map_bytes: &[u8],
        results: &[ResultFiles],
        data: Option<&SceneData>,
    ) -> Result<Self, ViewError> {
        let map = GMap::from_bytes(map_bytes)?;
        let empty = SceneData::default();
        let data = data.unwrap_or(&empty);
        let mut scene = Self::from_map(&map, PathBuf::from(map_name));
        scene.apply_database(data);
        scene.apply_camera(data);
        for r in results {
            let dir = Path::new(&r.source);
            let poses_path = dir.join(POSES_JSONL);
            let mut method = scene.new_method(dir, r.label.clone());
            parse_poses(&r.poses_jsonl, &poses_path, &mut method)?;
            apply_ground_truth(&mut method, data, &poses_path, &mut scene.warnings);
            scene.check_poses_in_map(&method, &poses_path, &scene.map_path)?;
            let ply = dir.join("points.ply");
            match &r.points_ply {
                Some(bytes) => {
                    method.predicted = Some(scene.parse_predicted(&method, bytes, &ply)?);
                }
                None => scene.warnings.push(format!(
                    "{} is absent: no cumulative point cloud",
                    ply.display()
                )),
            }
            scene.methods.push(method);
        }
        scene.finish_methods(data);
        Ok(scene)
    }

    /// Method `m`'s query of row `row`, if it has one.
    pub fn entry(&self, row: usize, m: usize) -> Option<&QueryView> {
        let k = (*self.rows.get(row)?.entries.get(m)?)?;
        self.methods.get(m)?.queries.get(k)
    }

    /// Where to look at row `row` from: the first method's estimate of it
    /// (the first method that has one), else its ground truth.
    pub fn row_pose(&self, row: usize) -> Option<Pose> {
        let r = self.rows.get(row)?;
        (0..self.methods.len())
            .find_map(|m| self.entry(row, m).and_then(|q| q.estimate))
            .or(r.truth)
    }

    /// The predicted points of all methods.
    pub fn predicted_len(&self) -> usize {
        self.methods
            .iter()
            .filter_map(|m| m.predicted.as_ref())
            .map(PredictedPoints::len)
            .sum()
    }

    /// A method for results folder `dir`, named `label` or after the folder;
    /// coloured by its place.
    fn new_method(&self, dir: &Path, label: Option<String>) -> Method {
        let k = self.methods.len();
        let base = label.unwrap_or_else(|| {
            dir.file_name().map_or_else(
                || dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        });
        // Two folders of one name (runs/a/out, runs/b/out) stay apart.
        let mut name = base.clone();
        let mut n = 2;
        while self.methods.iter().any(|m| m.label == name) {
            name = format!("{base} ({n})");
            n += 1;
        }
        Method {
            label: name,
            source: dir.to_path_buf(),
            colour: method_colour(k),
            queries: Vec::new(),
            rows: Vec::new(),
            predicted: None,
            pixel_curve: None,
        }
    }

    /// The query rows over all methods, and each method's predicted cloud
    /// re-sorted by row.
    fn finish_methods(&mut self, data: &SceneData) {
        let truths: std::collections::HashMap<&str, &Pose> = data
            .ground_truth
            .iter()
            .map(|c| (c.name.as_str(), &c.camera_from_world))
            .collect();
        let n_methods = self.methods.len();
        let mut row_of: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        let mut rows: Vec<QueryRow> = Vec::new();
        for (m, method) in self.methods.iter_mut().enumerate() {
            method.rows.clear();
            for (k, q) in method.queries.iter().enumerate() {
                let r = *row_of.entry(q.name.clone()).or_insert_with(|| {
                    rows.push(QueryRow {
                        name: q.name.clone(),
                        truth: truths.get(q.name.as_str()).map(|&&t| t),
                        entries: vec![None; n_methods],
                    });
                    rows.len() - 1
                });
                // A name twice in one poses.jsonl: the first is the row's.
                if rows[r].entries[m].is_none() {
                    rows[r].entries[m] = Some(k);
                }
                if rows[r].truth.is_none() {
                    rows[r].truth = q.truth;
                }
                method.rows.push(r);
            }
        }
        for method in &mut self.methods {
            if let Some(p) = method.predicted.take() {
                method.predicted = Some(by_row(&p, &method.rows, rows.len()));
            }
        }
        let counts: Vec<usize> = self.methods.iter().map(|m| m.queries.len()).collect();
        if n_methods > 1 && counts.iter().any(|&c| c != rows.len()) {
            let list: Vec<String> = self
                .methods
                .iter()
                .map(|m| format!("{} {}", m.label, m.queries.len()))
                .collect();
            self.warnings.push(format!(
                "the methods have different queries ({}; {} frames in all): a method's cell is empty where it has no query of that frame",
                list.join(", "),
                rows.len()
            ));
        }
        self.rows = rows;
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
        label: Option<String>,
        data: &SceneData,
    ) -> Result<Method, ViewError> {
        let poses_path = results.join(POSES_JSONL);
        let text = std::fs::read_to_string(&poses_path).map_err(|source| ViewError::Io {
            path: poses_path.clone(),
            source,
        })?;
        let metrics_path = results.join("metrics.json");
        if let Some(recorded) = read_metrics(results).and_then(|m| m.map) {
            check_same_map(map, &options_map(map), &recorded, &metrics_path)?;
        }
        let mut method = self.new_method(results, label);
        parse_poses(&text, &poses_path, &mut method)?;
        apply_ground_truth(&mut method, data, &poses_path, &mut self.warnings);
        self.check_poses_in_map(&method, &poses_path, map.source())?;
        let ply = results.join("points.ply");
        if ply.exists() {
            let bytes = std::fs::read(&ply).map_err(|source| ViewError::Io {
                path: ply.clone(),
                source,
            })?;
            method.predicted = Some(self.parse_predicted(&method, &bytes, &ply)?);
        } else {
            self.warnings.push(format!(
                "{} is absent: no cumulative point cloud",
                ply.display()
            ));
        }
        Ok(method)
    }

    /// Results of another map put every camera far outside this map.
    fn check_poses_in_map(
        &self,
        method: &Method,
        poses_path: &Path,
        map: &Path,
    ) -> Result<(), ViewError> {
        if self.bounds.is_empty() {
            return Ok(());
        }
        let centres: Vec<[f32; 3]> = method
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

    /// A method's `points.ply`, sorted by its query index (re-sorted by row
    /// in [`Scene::finish_methods`]).
    fn parse_predicted(
        &self,
        method: &Method,
        bytes: &[u8],
        ply: &Path,
    ) -> Result<PredictedPoints, ViewError> {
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
        let n_queries = method.queries.len();
        let n_labels = self.labels.len();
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
        let identity: Vec<usize> = (0..n_queries).collect();
        Ok(by_row(
            &PredictedPoints {
                positions: cloud.positions.iter().map(|p| [p.x, p.y, p.z]).collect(),
                labels: cloud.labels.clone(),
                query: query.iter().map(|&q| q as u32).collect(),
                error_m: error_m.iter().map(|&e| e as f32).collect(),
                offsets: Vec::new(),
            },
            &identity,
            n_queries,
        ))
    }
}

/// `p` with each point's query index `q` replaced by `rows[q]`, sorted by
/// row (stable: a query's points keep their order), with row offsets.
fn by_row(p: &PredictedPoints, rows: &[usize], n_rows: usize) -> PredictedPoints {
    let row = |i: usize| rows.get(p.query[i] as usize).copied().unwrap_or(n_rows);
    let mut order: Vec<usize> = (0..p.len()).filter(|&i| row(i) < n_rows).collect();
    order.sort_by_key(|&i| row(i));
    let mut offsets = vec![0usize; n_rows + 1];
    for &i in &order {
        offsets[row(i) + 1] += 1;
    }
    for r in 0..n_rows {
        offsets[r + 1] += offsets[r];
    }
    PredictedPoints {
        positions: order.iter().map(|&i| p.positions[i]).collect(),
        labels: order.iter().map(|&i| p.labels[i]).collect(),
        query: order.iter().map(|&i| row(i) as u32).collect(),
        error_m: order.iter().map(|&i| p.error_m[i]).collect(),
        offsets,
    }
}

/// More `--label`s than results folders is a mistake worth naming.
fn check_labels(labels: &[String], n_results: usize) -> Result<(), ViewError> {
    if labels.len() > n_results {
        return Err(ViewError::Argument(format!(
            "{} --label given for {} --results: give one label per results folder, in the same order",
            labels.len(),
            n_results
        )));
    }
    Ok(())
}

/// Reads `poses.jsonl` (named `poses_path` in messages) with the core's
/// reader of the results folder.
fn parse_poses(text: &str, poses_path: &Path, method: &mut Method) -> Result<(), ViewError> {
    let records = parse_records(text, poses_path)?;
    if records.is_empty() {
        return Err(ViewError::BadResults {
            path: poses_path.to_path_buf(),
            message: "no queries; run `gucr localise` again".into(),
        });
    }
    method.pixel_curve = gucr_core::results::pooled_scene_counts(&records)
        .and_then(|c| gucr_core::results::curves::pixel_curve_of(&c));
    method.queries = records.into_iter().map(query_view).collect();
    Ok(())
}

/// Matches the ground-truth poses of `data` to a method's queries by frame
/// name, filling in errors the results lack.
fn apply_ground_truth(
    method: &mut Method,
    data: &SceneData,
    poses_path: &Path,
    warnings: &mut Vec<String>,
) {
    let Some(gt_source) = &data.ground_truth_source else {
        return;
    };
    let truths: std::collections::HashMap<&str, &Pose> = data
        .ground_truth
        .iter()
        .map(|c| (c.name.as_str(), &c.camera_from_world))
        .collect();
    let mut matched = 0;
    for q in &mut method.queries {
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
        warnings.push(format!(
            "no query of {} is a frame of the ground truth {gt_source}: pass the query folder as --gt",
            poses_path.display(),
        ));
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
    // Else the ground truth the first results folder that records one names.
    let gt_dir = options.gt.clone().or_else(|| {
        options.results.iter().find_map(|results| {
            read_metrics(results)?
                .ground_truth
                .and_then(|p| resolve_recorded(&p, results))
        })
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
    let differ: Vec<&str> = match GMap::open(&other) {
        Ok(o) => [section::LABELS, section::CAMERA, section::INSTANCE_LABEL]
            .into_iter()
            .filter(|name| crc(&o, name) != crc(map, name))
            .collect(),
        Err(_) => Vec::new(),
    };
    if differ.is_empty() {
        Ok(())
    } else {
        Err(ViewError::WrongMap {
            path: metrics_path.to_path_buf(),
            map: map_path.to_path_buf(),
            reason: format!(
                "it records the map {recorded}, whose {} section{} differ{} from this map's \
                 (results of several maps show together only when they are of one city: \
                 the same label table, camera and instances)",
                differ.join(", "),
                if differ.len() == 1 { "" } else { "s" },
                if differ.len() == 1 { "s" } else { "" },
            ),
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
