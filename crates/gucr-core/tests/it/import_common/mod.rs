//! Fixtures shared by the import and target tests: temporary folders,
//! seeded random reconstructions and a small synthetic street scene.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use gucr_core::Camera;
use gucr_core::Pose;
use gucr_core::import::{Observation, Point, Reconstruction, Shot};
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use gucr_core::rng::Rng;

/// A fresh folder under Cargo's per-target temporary directory, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let path = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("gucr-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("cannot create a test folder");
        Self(path)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.unit_f64()
}

pub fn random_rotation(rng: &mut Rng) -> Rotation3<f64> {
    // A uniform axis and an angle in [0, π).
    loop {
        let axis = Vector3::new(
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
        );
        let norm = axis.norm();
        if norm > 0.1 && norm <= 1.0 {
            let angle = uniform(rng, 0.0, std::f64::consts::PI * 0.999);
            return Rotation3::from_scaled_axis(axis / norm * angle);
        }
    }
}

/// Which keypoint data the generated reconstruction carries.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Keypoints {
    /// No keypoints and no tracks (what OpenSfM's reconstruction.json holds).
    None,
    /// Every keypoint in a track (what tracks.csv can express).
    TrackedOnly,
    /// Tracked keypoints plus unmatched ones (COLMAP).
    WithUnmatched,
}

/// A seeded random reconstruction with equirectangular and pinhole cameras.
pub fn random_reconstruction(seed: u64, keypoints: Keypoints) -> Reconstruction {
    let mut rng = Rng::new(seed);
    let mut r = Reconstruction::default();
    r.cameras
        .insert("1".into(), Camera::equirectangular(64, 32));
    // Not expressible as OpenSfM `perspective`: written as zero-distortion brown.
    r.cameras
        .insert("2".into(), Camera::pinhole(40, 30, 35.5, 36.25, 20.3, 14.9));
    // Square focal, centred: written as OpenSfM `perspective`.
    r.cameras
        .insert("7".into(), Camera::pinhole(48, 32, 41.0, 41.0, 24.0, 16.0));
    let camera_ids = ["1", "2", "7"];
    for i in 0..7 {
        let rotation = random_rotation(&mut rng);
        let centre = Vector3::new(
            uniform(&mut rng, -20.0, 20.0),
            uniform(&mut rng, -20.0, 20.0),
            uniform(&mut rng, 0.0, 3.0),
        );
        let camera_id = camera_ids[i % 3].to_string();
        let camera = r.cameras[&camera_id];
        let mut shot = Shot {
            name: format!("seq_a/frame_{i:04}.jpg"),
            camera_id,
            pose: Pose::from_centre(rotation, centre),
            keypoints: Vec::new(),
        };
        if keypoints == Keypoints::WithUnmatched {
            for _ in 0..rng.below(5) {
                shot.keypoints.push(random_pixel(&mut rng, &camera));
            }
        }
        r.shots.push(shot);
    }
    for _ in 0..60 {
        let mut point = Point {
            position: Vector3::new(
                uniform(&mut rng, -50.0, 50.0),
                uniform(&mut rng, -50.0, 50.0),
                uniform(&mut rng, -2.0, 20.0),
            ),
            colour: [
                rng.below(256) as u8,
                rng.below(256) as u8,
                rng.below(256) as u8,
            ],
            error: (keypoints != Keypoints::None).then(|| uniform(&mut rng, 0.0, 2.0)),
            track: Vec::new(),
        };
        if keypoints != Keypoints::None {
            let mut shots: Vec<usize> = (0..r.shots.len()).collect();
            let length = 1 + rng.below(3);
            for _ in 0..length {
                let shot = shots.swap_remove(rng.below(shots.len()));
                let camera = r.cameras[&r.shots[shot].camera_id];
                let pixel = random_pixel(&mut rng, &camera);
                let keypoints = &mut r.shots[shot].keypoints;
                point.track.push(Observation {
                    shot: shot as u32,
                    keypoint: keypoints.len() as u32,
                });
                keypoints.push(pixel);
            }
        }
        r.points.push(point);
    }
    if keypoints == Keypoints::WithUnmatched {
        // Unmatched keypoints after the tracked ones too.
        for shot in &mut r.shots {
            let camera = r.cameras[&shot.camera_id];
            shot.keypoints.push(random_pixel(&mut rng, &camera));
        }
    }
    r.validate().expect("generated reconstruction is valid");
    r
}

fn random_pixel(rng: &mut Rng, camera: &Camera) -> Vector2<f64> {
    Vector2::new(
        uniform(rng, 0.0, f64::from(camera.width())),
        uniform(rng, 0.0, f64::from(camera.height())),
    )
}

pub fn assert_camera_close(a: &Camera, b: &Camera) {
    match (*a, *b) {
        (
            Camera::Equirectangular { width, height },
            Camera::Equirectangular {
                width: w2,
                height: h2,
            },
        ) => assert_eq!((width, height), (w2, h2)),
        (
            Camera::Pinhole {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            },
            Camera::Pinhole {
                width: w2,
                height: h2,
                fx: fx2,
                fy: fy2,
                cx: cx2,
                cy: cy2,
            },
        ) => {
            assert_eq!((width, height), (w2, h2));
            for (x, y) in [(fx, fx2), (fy, fy2), (cx, cx2), (cy, cy2)] {
                assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{a:?} vs {b:?}");
            }
        }
        _ => panic!("camera models differ: {a:?} vs {b:?}"),
    }
}

pub fn assert_pose_close(a: &Pose, b: &Pose, what: &str) {
    let dr = (a.rotation.matrix() - b.rotation.matrix()).abs().max();
    let dt = (a.translation - b.translation).abs().max();
    assert!(dr <= 1e-9, "{what}: rotation differs by {dr}");
    assert!(
        dt <= 1e-9 * a.translation.norm().max(1.0),
        "{what}: translation differs by {dt}"
    );
}

/// Compares two reconstructions: cameras (by id unless `ignore_camera_ids`),
/// shots by name, points in order, keypoints and tracks if `with_tracks`.
pub fn assert_same(a: &Reconstruction, b: &Reconstruction, with_tracks: bool, with_error: bool) {
    assert_eq!(a.cameras.len(), b.cameras.len());
    for (id, camera) in &a.cameras {
        assert_camera_close(camera, &b.cameras[id]);
    }
    assert_eq!(a.shots.len(), b.shots.len());
    // Shots are compared by name; tracks index shots, so map indices too.
    let order_b: Vec<usize> = a
        .shots
        .iter()
        .map(|s| b.shot_index(&s.name).expect("shot missing"))
        .collect();
    for (i, shot) in a.shots.iter().enumerate() {
        let other = &b.shots[order_b[i]];
        assert_eq!(shot.camera_id, other.camera_id, "{}", shot.name);
        assert_pose_close(&shot.pose, &other.pose, &shot.name);
        if with_tracks {
            assert_eq!(shot.keypoints.len(), other.keypoints.len(), "{}", shot.name);
            for (k, (p, q)) in shot.keypoints.iter().zip(&other.keypoints).enumerate() {
                assert!(
                    (p - q).abs().max() <= 1e-9,
                    "{} keypoint {k}: {p:?} vs {q:?}",
                    shot.name
                );
            }
        }
    }
    assert_eq!(a.points.len(), b.points.len());
    for (i, (p, q)) in a.points.iter().zip(&b.points).enumerate() {
        assert_eq!(p.position, q.position, "point {i}");
        assert_eq!(p.colour, q.colour, "point {i}");
        if with_error {
            assert_eq!(p.error, q.error, "point {i}");
        }
        if with_tracks {
            let mapped: Vec<Observation> = p
                .track
                .iter()
                .map(|o| Observation {
                    shot: order_b[o.shot as usize] as u32,
                    keypoint: o.keypoint,
                })
                .collect();
            let mut mapped_sorted = mapped.clone();
            mapped_sorted.sort();
            let mut other = q.track.clone();
            other.sort();
            assert_eq!(mapped_sorted, other, "point {i}");
        }
    }
}

// ---------------------------------------------------------------------------
// A synthetic street: axis-aligned rectangular patches, each one instance or
// class, seen by cameras near the origin (world z up).
// ---------------------------------------------------------------------------

/// Label ids of the scene.
pub const SKY: u16 = 0;
pub const ROAD: u16 = 1;
pub const FRONT: u16 = 3;
pub const BACK: u16 = 4;
pub const BEHIND: u16 = 6;

/// `instance_mask` of the scene's labels.
pub fn scene_instance_mask() -> Vec<bool> {
    let mut mask = vec![false; 8];
    for l in [FRONT, BACK, BEHIND] {
        mask[usize::from(l)] = true;
    }
    mask
}

/// An axis-aligned rectangle: `axis` is the normal axis at `offset`, the
/// other two coordinates span `lo..hi`.
#[derive(Clone, Copy, Debug)]
pub struct Patch {
    pub axis: usize,
    pub offset: f64,
    pub lo: [f64; 2],
    pub hi: [f64; 2],
    pub label: u16,
    /// Whether the patch occludes (a "back facade" is hidden by its own front).
    pub renders: bool,
}

impl Patch {
    fn other_axes(&self) -> [usize; 2] {
        match self.axis {
            0 => [1, 2],
            1 => [0, 2],
            _ => [0, 1],
        }
    }

    /// Ray parameter of the hit, if any.
    pub fn hit(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> Option<f64> {
        let d = direction[self.axis];
        if d.abs() < 1e-12 {
            return None;
        }
        let t = (self.offset - origin[self.axis]) / d;
        if t <= 0.0 {
            return None;
        }
        let p = origin + direction * t;
        let [a, b] = self.other_axes();
        (p[a] >= self.lo[0] && p[a] <= self.hi[0] && p[b] >= self.lo[1] && p[b] <= self.hi[1])
            .then_some(t)
    }

    pub fn sample(&self, rng: &mut Rng) -> Vector3<f64> {
        let [a, b] = self.other_axes();
        let mut p = Vector3::zeros();
        p[self.axis] = self.offset;
        p[a] = uniform(rng, self.lo[0], self.hi[0]);
        p[b] = uniform(rng, self.lo[1], self.hi[1]);
        p
    }
}

/// The street: a front building (label FRONT) with a hidden back facade, a
/// larger building behind it (BACK), one behind the cameras (BEHIND) and a
/// road (ROAD, a class, not an instance).
pub fn street() -> Vec<Patch> {
    vec![
        Patch {
            axis: 0,
            offset: 4.0,
            lo: [-1.0, -1.0],
            hi: [1.0, 1.0],
            label: FRONT,
            renders: true,
        },
        Patch {
            axis: 0,
            offset: 5.0,
            lo: [-1.0, -1.0],
            hi: [1.0, 1.0],
            label: FRONT,
            renders: false,
        },
        Patch {
            axis: 0,
            offset: 8.0,
            lo: [-3.0, -1.9],
            hi: [3.0, 3.0],
            label: BACK,
            renders: true,
        },
        Patch {
            axis: 0,
            offset: -5.0,
            lo: [-2.0, -1.9],
            hi: [2.0, 2.0],
            label: BEHIND,
            renders: true,
        },
        Patch {
            axis: 2,
            offset: -2.0,
            lo: [-20.0, -20.0],
            hi: [20.0, 20.0],
            label: ROAD,
            renders: true,
        },
    ]
}

/// The street with the front building closed into a box (side walls and
/// roof), so that its back facade is hidden from every camera outside it.
pub fn street_closed() -> Vec<Patch> {
    let mut patches = street();
    patches[1].renders = true;
    for y in [-1.0, 1.0] {
        patches.push(Patch {
            axis: 1,
            offset: y,
            lo: [4.0, -1.0],
            hi: [5.0, 1.0],
            label: FRONT,
            renders: true,
        });
    }
    patches.push(Patch {
        axis: 2,
        offset: 1.0,
        lo: [4.0, -1.0],
        hi: [5.0, 1.0],
        label: FRONT,
        renders: true,
    });
    patches
}

/// The label image of a camera in the street (nearest rendered patch per
/// pixel centre, SKY where none).
pub fn render_labels(patches: &[Patch], camera: &Camera, pose: &Pose) -> Vec<u16> {
    let world_from_camera = pose.inverse();
    let origin = pose.centre_in_world();
    let mut labels = Vec::with_capacity((camera.width() * camera.height()) as usize);
    for row in 0..camera.height() {
        for col in 0..camera.width() {
            let direction = world_from_camera.rotation * camera.bearing_from_pixel_index(col, row);
            let mut best = (f64::INFINITY, SKY);
            for patch in patches.iter().filter(|p| p.renders) {
                if let Some(t) = patch.hit(&origin, &direction)
                    && t < best.0
                {
                    best = (t, patch.label);
                }
            }
            labels.push(best.1);
        }
    }
    labels
}

/// Random points on every patch (`per_patch` each) and their labels.
pub fn sample_points(
    patches: &[Patch],
    per_patch: usize,
    seed: u64,
) -> (Vec<Vector3<f64>>, Vec<u16>) {
    let mut rng = Rng::new(seed);
    let mut points = Vec::new();
    let mut labels = Vec::new();
    for patch in patches {
        for _ in 0..per_patch {
            points.push(patch.sample(&mut rng));
            labels.push(patch.label);
        }
    }
    (points, labels)
}

/// `camera_from_world` of a camera at `centre` looking along world +x with
/// its top towards world +z, turned by `yaw` radians about world z.
pub fn looking_along_x(centre: Vector3<f64>, yaw: f64) -> Pose {
    let base = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ));
    let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    // world_from_camera = turn * base^T, so camera_from_world = base * turn^T.
    Pose::from_centre(base * turn.inverse(), centre)
}
