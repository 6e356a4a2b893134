//! A tiny synthetic scene: a ground grid, two buildings (points + cuboids), a
//! database trail, three queries (one failed) and their predicted points,
//! written to disk as a map and a results folder, as `gucr localise` would.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use gucr_core::map::{Cuboid, GMap};
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::ply::{ExtraValues, PointExtra, write_ply_with_extras};
use gucr_core::{Camera, Label, LabelTable, PointCloud, Pose};

/// A fresh, empty temporary folder.
pub fn temp_dir(tag: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("gucr-view-{tag}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

pub fn labels() -> LabelTable {
    let l = |id: u16, name: &str, class: &str, is_instance| Label {
        id,
        name: name.into(),
        class: class.into(),
        is_instance,
        ignore: false,
    };
    LabelTable {
        labels: vec![
            l(0, "sky", "sky", false),
            l(1, "road", "road", false),
            l(2, "building_0000", "building", true),
            l(3, "building_0001", "building", true),
        ],
    }
}

pub fn cuboids() -> Vec<Cuboid> {
    vec![
        Cuboid {
            label: 2,
            centre: Vector3::new(-10.0, 10.0, 5.0),
            half_extents: Vector3::new(5.0, 4.0, 5.0),
            yaw: 0.0,
        },
        Cuboid {
            label: 3,
            centre: Vector3::new(12.0, -10.0, 4.0),
            half_extents: Vector3::new(4.0, 6.0, 4.0),
            yaw: 0.3,
        },
    ]
}

/// Ground every 1 m on [-30, 30]², and points on the buildings' roofs.
pub fn map_cloud() -> PointCloud {
    let mut cloud = PointCloud::default();
    for i in -30..=30 {
        for j in -30..=30 {
            cloud.positions.push(Vector3::new(i as f32, j as f32, 0.0));
            cloud.colours.push([100, 100, 100]);
            cloud.labels.push(1);
        }
    }
    for c in cuboids() {
        let h = c.half_extents;
        for a in 0..20 {
            for b in 0..20 {
                let local = Vector3::new(
                    -h.x + 2.0 * h.x * f64::from(a) / 19.0,
                    -h.y + 2.0 * h.y * f64::from(b) / 19.0,
                    h.z,
                );
                let p = c.world_from_local(&local);
                cloud.positions.push(p.cast::<f32>());
                cloud.colours.push([200, 180, 160]);
                cloud.labels.push(c.label);
            }
        }
    }
    cloud
}

/// Database camera centres: along the x axis at 2 m height.
pub fn database_centres() -> Vec<[f32; 3]> {
    (0..25)
        .map(|i| [-24.0 + 2.0 * i as f32, 0.0, 2.0])
        .collect()
}

/// A camera looking along +x (z forward) at a centre.
pub fn pose_at(centre: [f64; 3]) -> Pose {
    // Camera z (forward) = world x, camera x (right) = world -y, camera y (down) = world -z.
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ));
    Pose::from_centre(r, Vector3::from(centre))
}

/// (estimate, truth) centres of the three queries; query 2 failed.
pub const ESTIMATES: [[f64; 3]; 2] = [[5.0, 12.0, 2.0], [-5.0, -14.0, 2.0]];
pub const TRUTHS: [[f64; 3]; 3] = [[9.0, 12.0, 2.0], [-9.0, -14.0, 2.0], [20.0, 20.0, 2.0]];

/// Writes the map; returns its path.
pub fn write_map(dir: &Path) -> PathBuf {
    let labels = labels();
    let cloud = map_cloud();
    let boxes = cuboids();
    let map = GMap::builder(
        &labels,
        Camera::Equirectangular {
            width: 64,
            height: 32,
        },
        &[],
    )
    .point_cloud(&cloud)
    .cuboids(&boxes)
    .build()
    .expect("map builds");
    let path = dir.join("tiny.gmap");
    map.write(&path).expect("map writes");
    path
}

fn pose_json(p: &Pose) -> serde_json::Value {
    serde_json::to_value(p).expect("pose json")
}

/// A second method's estimates of the same queries (query 2 fails too).
pub const ESTIMATES_B: [[f64; 3]; 2] = [[7.0, 17.0, 2.0], [-7.0, -19.0, 2.0]];

/// Writes `poses.jsonl` and `points.ply` (20 points per localised query,
/// every other one 1 m off: error_m 1.0, else 0.1); returns the folder.
pub fn write_results(dir: &Path, with_points: bool) -> PathBuf {
    write_results_named(dir, "results", &ESTIMATES, with_points)
}

/// [`write_results`] into `dir/name` with other estimates (queries past
/// the end of `estimates` fail).
pub fn write_results_named(
    dir: &Path,
    name: &str,
    estimates: &[[f64; 3]],
    with_points: bool,
) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).expect("results dir");
    let mut lines = String::new();
    for (i, truth) in TRUTHS.iter().enumerate() {
        let t = pose_at(*truth);
        let v = if let Some(e) = estimates.get(i) {
            let e = pose_at(*e);
            serde_json::json!({
                "index": i, "name": format!("q{i:03}"), "status": "ok",
                "camera_from_world": pose_json(&e), "world_from_camera": pose_json(&e.inverse()),
                "camera_centre": e.centre_in_world().as_slice(),
                "num_inliers": 100 + i, "inlier_ratio": 0.5, "iterations": 10,
                "quality": {"inlier_ratio": 0.5, "position_sigma_m": 0.01},
                "position_error_m": e.position_error(&t), "rotation_error_deg": 0.1 * (i + 1) as f64,
                "scene_coordinates": pixel_counts(if estimates == ESTIMATES { 10 } else { 4 }),
            })
        } else {
            serde_json::json!({"index": i, "name": format!("q{i:03}"), "status": "failed", "reason": "too few inliers (3 < 6)"})
        };
        lines.push_str(&v.to_string());
        lines.push('\n');
    }
    std::fs::write(out.join("poses.jsonl"), lines).expect("poses.jsonl");
    if with_points {
        let (cloud, query, error) = predicted_cloud_of(estimates);
        write_ply_with_extras(
            &out.join("points.ply"),
            &cloud,
            &[
                PointExtra {
                    name: "query",
                    values: ExtraValues::U32(&query),
                },
                PointExtra {
                    name: "error_m",
                    values: ExtraValues::F32(&error),
                },
            ],
        )
        .expect("points.ply");
    }
    out
}

/// The pixel counts of a query with 20 scored pixels, `good` of them 0.1 m
/// off and the rest 1 m (the distance histogram's bins 1 and 19).
fn pixel_counts(good: u64) -> serde_json::Value {
    let mut bins = vec![0u64; 20];
    bins[1] = good;
    bins[19] = 20 - good;
    serde_json::json!({
        "n_pixels": 20, "n_within_0_5m": good, "n_within_1m": 20, "n_within_3m": 20,
        "sum_dist_within_3m": 0.1 * good as f64 + (20 - good) as f64,
        "dist_hist_5cm": bins,
    })
}

/// Predicted points in a line in front of each estimate (written in reverse
/// query order, to check that the viewer sorts them).
pub fn predicted_cloud() -> (PointCloud, Vec<u32>, Vec<f32>) {
    predicted_cloud_of(&ESTIMATES)
}

/// [`predicted_cloud`] in front of other estimates.
pub fn predicted_cloud_of(estimates: &[[f64; 3]]) -> (PointCloud, Vec<u32>, Vec<f32>) {
    let mut cloud = PointCloud::default();
    let (mut query, mut error) = (Vec::new(), Vec::new());
    for (qi, e) in estimates.iter().enumerate().rev() {
        for k in 0..20 {
            cloud.positions.push(Vector3::new(
                e[0] as f32 + 3.0 + k as f32 * 0.5,
                e[1] as f32,
                0.5,
            ));
            cloud.colours.push([0, 0, 0]);
            cloud.labels.push(2 + qi as u16);
            query.push(qi as u32);
            error.push(if k % 2 == 0 { 1.0 } else { 0.1 });
        }
    }
    (cloud, query, error)
}

/// The scene loaded from disk, with the database trail set in memory.
pub fn scene(dir: &Path) -> gucr_view::Scene {
    let map = write_map(dir);
    let results = write_results(dir, true);
    let mut scene = gucr_view::Scene::load(&gucr_view::LoadOptions {
        map,
        results: vec![results],
        labels: Vec::new(),
        gt: None,
        database: None,
    })
    .expect("scene loads");
    // Ground truth and the database come from dataset folders in real use;
    // set them here (Scene::load's dataset paths are tested in load.rs).
    set_truths(&mut scene);
    scene.database = database_centres();
    scene
}

/// Sets the ground truth of every method's queries and of the rows (in
/// real use it comes from the query dataset).
pub fn set_truths(scene: &mut gucr_view::Scene) {
    for method in &mut scene.methods {
        for (q, t) in method.queries.iter_mut().zip(TRUTHS) {
            q.truth = Some(pose_at(t));
        }
    }
    for (row, t) in scene.rows.iter_mut().zip(TRUTHS) {
        row.truth = Some(pose_at(t));
    }
}

/// The two-method scene: [`scene`]'s results as "ours" (red) and
/// [`ESTIMATES_B`]'s as "other" (black).
pub fn two_method_scene(dir: &Path) -> gucr_view::Scene {
    let map = write_map(dir);
    let a = write_results(dir, true);
    let b = write_results_named(dir, "other-results", &ESTIMATES_B, true);
    let mut scene = gucr_view::Scene::load(&gucr_view::LoadOptions {
        map,
        results: vec![a, b],
        labels: vec!["ours".into(), "other".into()],
        gt: None,
        database: None,
    })
    .expect("two methods load");
    set_truths(&mut scene);
    scene.database = database_centres();
    scene
}

/// A dataset folder as `gucr synth` writes one: 64x32 grey panoramas (RGB
/// 128), label 1, depth 10 m, at `poses` (frame name, camera_from_world).
pub fn write_dataset(root: &Path, poses: &[(String, Pose)]) -> PathBuf {
    use gucr_core::dataset::{
        DatasetSpec, DatasetWriter, DepthEncoding, Frame, ImageFormat, Plane,
    };
    fn plane<T: Clone>(v: T) -> Plane<T> {
        Plane {
            width: 64,
            height: 32,
            data: vec![v; 64 * 32],
        }
    }
    let writer = DatasetWriter::create(
        root,
        DatasetSpec {
            name: "fixture".into(),
            description: "test dataset".into(),
            camera: Camera::Equirectangular {
                width: 64,
                height: 32,
            },
            labels: labels(),
            image_format: ImageFormat::Png,
            depth_encoding: DepthEncoding::Log16 {
                min_m: 0.05,
                max_m: 5000.0,
            },
            generator: serde_json::json!({}),
        },
    )
    .expect("dataset");
    let mut frames = Vec::new();
    for (name, pose) in poses {
        writer
            .write_frame(
                name,
                &plane([128u8, 128, 128]),
                &plane(1u16),
                &plane(10.0f32),
            )
            .expect("frame");
        frames.push(Frame {
            name: name.clone(),
            camera_from_world: *pose,
        });
    }
    writer.finish(&frames, None).expect("finish");
    root.to_path_buf()
}

/// The query dataset: frames `q000`.. at [`TRUTHS`] (the results' names).
pub fn write_query_dataset(dir: &Path) -> PathBuf {
    let poses: Vec<(String, Pose)> = TRUTHS
        .iter()
        .enumerate()
        .map(|(i, t)| (format!("q{i:03}"), pose_at(*t)))
        .collect();
    write_dataset(&dir.join("queries"), &poses)
}

/// The database dataset: frames `d000`.. at [`database_centres`].
pub fn write_database_dataset(dir: &Path) -> PathBuf {
    let poses: Vec<(String, Pose)> = database_centres()
        .iter()
        .enumerate()
        .map(|(i, c)| (format!("d{i:03}"), pose_at(c.map(f64::from))))
        .collect();
    write_dataset(&dir.join("database"), &poses)
}
