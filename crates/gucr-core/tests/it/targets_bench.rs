//! Throughput figures for target projection, label voting and model I/O.
//!
//! Not run by default (they print timings and assert nothing about them):
//!
//! ```text
//! cargo test -p gucr-core --test it targets_bench -- --ignored --nocapture --test-threads 1
//! ```

use std::time::Instant;

use crate::import_common::{TempDir, looking_along_x, uniform};
use gucr_core::Camera;
use gucr_core::import::labels::{LabelImage, LabelVoteOptions, LabelVoter};
use gucr_core::import::{Choice, Observation, Point, Reconstruction, Shot, colmap, opensfm};
use gucr_core::nalgebra::{Vector2, Vector3};
use gucr_core::rng::Rng;
use gucr_core::targets::{TargetCloud, TargetOptions, project_targets};

/// Instance label of a direction: 64 azimuth sectors (a ring of buildings).
fn sector(x: f64, y: f64) -> u16 {
    let azimuth = y.atan2(x) + std::f64::consts::PI;
    1 + ((azimuth / std::f64::consts::TAU * 64.0) as u16).min(63)
}

/// Radius and height of the ring of facades around the origin.
const RING_RADIUS: f64 = 20.0;
const RING_HEIGHT: f64 = 15.0;

/// `n` points on a ring of facades (a cylinder of radius 20 m, 15 m high),
/// labelled by sector.
fn ring(n: usize, seed: u64) -> (Vec<Vector3<f32>>, Vec<u16>) {
    let mut rng = Rng::new(seed);
    let mut points = Vec::with_capacity(n);
    let mut labels = Vec::with_capacity(n);
    for _ in 0..n {
        let azimuth = uniform(&mut rng, -std::f64::consts::PI, std::f64::consts::PI);
        let (x, y) = (RING_RADIUS * azimuth.cos(), RING_RADIUS * azimuth.sin());
        let z = uniform(&mut rng, 0.0, RING_HEIGHT);
        points.push(Vector3::new(x as f32, y as f32, z as f32));
        labels.push(sector(x, y));
    }
    (points, labels)
}

/// The label image of a camera inside the ring: the sector of the facade
/// each pixel's ray hits, 0 (sky, ground) where it misses.
fn ring_labels(camera: &Camera, pose: &gucr_core::Pose) -> Vec<u16> {
    let world_from_camera = pose.inverse();
    let o = pose.centre_in_world();
    let mut labels = Vec::with_capacity((camera.width() * camera.height()) as usize);
    for row in 0..camera.height() {
        for col in 0..camera.width() {
            let d = world_from_camera.rotation * camera.bearing_from_pixel_index(col, row);
            let a = d.x * d.x + d.y * d.y;
            let b = 2.0 * (o.x * d.x + o.y * d.y);
            let c = o.x * o.x + o.y * o.y - RING_RADIUS * RING_RADIUS;
            let t = (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a);
            let hit = o + d * t;
            labels.push(if a > 1e-12 && (0.0..=RING_HEIGHT).contains(&hit.z) {
                sector(hit.x, hit.y)
            } else {
                0
            });
        }
    }
    labels
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
#[ignore = "benchmark: prints figures"]
fn bench_project_targets() {
    let camera = Camera::equirectangular(1920, 960);
    let pose = looking_along_x(Vector3::new(0.0, 0.0, 1.5), 0.3);
    let labels = ring_labels(&camera, &pose);
    let mut mask = vec![false; 65];
    mask[1..].iter_mut().for_each(|m| *m = true);
    println!(
        "project_targets, 1920x960 equirectangular, {} rayon threads",
        rayon::current_num_threads()
    );
    let instance_pixels = labels.iter().filter(|&&l| l > 0).count() as f64;
    for n in [100_000usize, 1_000_000, 5_000_000] {
        let (points, point_labels) = ring(n, 7);
        let start = Instant::now();
        let cloud = TargetCloud::new(&points, &point_labels, &mask).expect("valid cloud");
        println!(
            "  {n:>9} points: TargetCloud::new (filter + Morton sort) {:.0} ms",
            start.elapsed().as_secs_f64() * 1e3
        );
        for radius in [0u32, 1, 2] {
            let options = TargetOptions {
                splat_radius: radius,
            };
            let (mut direct, mut prepared) = (Vec::new(), Vec::new());
            let mut filled = 0;
            for _ in 0..5 {
                let start = Instant::now();
                let t = project_targets(
                    &camera,
                    &pose,
                    &labels,
                    &points,
                    &point_labels,
                    &mask,
                    &options,
                )
                .expect("valid inputs");
                direct.push(start.elapsed().as_secs_f64());
                let start = Instant::now();
                let u = cloud
                    .project(&camera, &pose, &labels, &options)
                    .expect("valid inputs");
                prepared.push(start.elapsed().as_secs_f64());
                assert_eq!(t.point_index, u.point_index);
                filled = t.counts.target_pixels;
            }
            let (d, p) = (median(direct), median(prepared));
            println!(
                "  {n:>9} points, splat radius {radius}: project_targets {:7.1} ms ({:5.1} M points/s), \
                 TargetCloud::project {:7.1} ms ({:5.1} M points/s); {:5.1}% of instance pixels filled",
                d * 1e3,
                n as f64 / d / 1e6,
                p * 1e3,
                n as f64 / p / 1e6,
                100.0 * filled as f64 / instance_pixels
            );
        }
    }
}

#[test]
#[ignore = "benchmark: prints figures"]
fn bench_label_voting() {
    let camera = Camera::equirectangular(960, 480);
    let (points, truth) = ring(500_000, 8);
    let mut r = Reconstruction::default();
    r.cameras.insert("1".into(), camera);
    let mut images = Vec::new();
    for i in 0..20 {
        let pose = looking_along_x(Vector3::new(i as f64 * 0.5, 0.0, 1.5), 0.1 * i as f64);
        images.push(LabelImage::from_vec(960, 480, ring_labels(&camera, &pose)).expect("sized"));
        r.shots.push(Shot {
            name: format!("{i}.jpg"),
            camera_id: "1".into(),
            pose,
            keypoints: Vec::new(),
        });
    }
    r.points = points
        .iter()
        .map(|p| Point {
            position: p.cast::<f64>(),
            colour: [0; 3],
            error: None,
            track: Vec::new(),
        })
        .collect();
    let start = Instant::now();
    let mut voter = LabelVoter::new(&r, LabelVoteOptions::default()).expect("valid options");
    for (i, image) in images.iter().enumerate() {
        voter.add_image(i, image).expect("sized");
    }
    let labels = voter.finish();
    let s = start.elapsed().as_secs_f64();
    let correct = labels
        .labels
        .iter()
        .zip(&truth)
        .filter(|(l, t)| **l == Some(**t))
        .count();
    println!(
        "label voting by projection: 500k points x 20 images of 960x480: {:.0} ms ({:.1} ms per image); {:.1}% labelled, {:.1}% correct",
        s * 1e3,
        s * 1e3 / 20.0,
        100.0 * labels.labelled as f64 / truth.len() as f64,
        100.0 * correct as f64 / truth.len() as f64
    );
}

/// A large reconstruction: `shots` images with `keypoints` each, `points`
/// points with tracks of 4.
fn large(shots: usize, keypoints: usize, points: usize) -> Reconstruction {
    let mut rng = Rng::new(9);
    let mut r = Reconstruction::default();
    r.cameras
        .insert("1".into(), Camera::equirectangular(1920, 960));
    for i in 0..shots {
        r.shots.push(Shot {
            name: format!("seq/{i:06}.jpg"),
            camera_id: "1".into(),
            pose: looking_along_x(Vector3::new(i as f64, 0.0, 1.5), 0.01 * i as f64),
            keypoints: (0..keypoints)
                .map(|_| {
                    Vector2::new(
                        uniform(&mut rng, 0.0, 1920.0),
                        uniform(&mut rng, 0.0, 960.0),
                    )
                })
                .collect(),
        });
    }
    let mut next = vec![0u32; shots];
    for _ in 0..points {
        let first = rng.below(shots.saturating_sub(4).max(1));
        let mut track = Vec::new();
        let last = (first + 4).min(shots);
        for (s, used) in next.iter_mut().enumerate().take(last).skip(first) {
            if (*used as usize) < keypoints {
                track.push(Observation {
                    shot: s as u32,
                    keypoint: *used,
                });
                *used += 1;
            }
        }
        r.points.push(Point {
            position: Vector3::new(
                uniform(&mut rng, -50.0, 50.0),
                uniform(&mut rng, -50.0, 50.0),
                uniform(&mut rng, 0.0, 20.0),
            ),
            colour: [1, 2, 3],
            error: Some(0.5),
            track,
        });
    }
    r
}

fn size_mb(dir: &std::path::Path) -> f64 {
    std::fs::read_dir(dir)
        .expect("folder")
        .map(|e| e.expect("entry").metadata().expect("metadata").len() as f64)
        .sum::<f64>()
        / 1e6
}

#[test]
#[ignore = "benchmark: prints figures"]
fn bench_model_io() {
    let r = large(1000, 4000, 800_000);
    let dir = TempDir::new("bench-io");
    println!("model I/O: 1000 images x 4000 keypoints, 800k points with tracks of up to 4");
    for (name, write, read) in [
        (
            "COLMAP binary",
            (|d: &std::path::Path, r: &Reconstruction| colmap::write_binary(d, r))
                as fn(
                    &std::path::Path,
                    &Reconstruction,
                ) -> Result<(), gucr_core::import::ImportError>,
            (|d: &std::path::Path| colmap::read_binary(d))
                as fn(&std::path::Path) -> Result<Reconstruction, gucr_core::import::ImportError>,
        ),
        (
            "COLMAP text",
            |d, r| colmap::write_text(d, r),
            |d| colmap::read_text(d),
        ),
        (
            "OpenSfM json",
            |d, r| opensfm::write(&d.join("reconstruction.json"), std::slice::from_ref(r)),
            |d| opensfm::read(&d.join("reconstruction.json"), Choice::Largest),
        ),
    ] {
        let sub = dir.join(name.replace(' ', "_").as_str());
        std::fs::create_dir_all(&sub).expect("folder");
        let start = Instant::now();
        write(&sub, &r).expect("write");
        let w = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let back = read(&sub).expect("read");
        let t = start.elapsed().as_secs_f64();
        let mb = size_mb(&sub);
        println!(
            "  {name:13}: {mb:7.1} MB, write {w:6.2} s ({:5.0} MB/s), read {t:6.2} s ({:5.0} MB/s)",
            mb / w,
            mb / t
        );
        assert_eq!(back.points.len(), r.points.len());
    }
}
