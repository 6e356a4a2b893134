//! A `SceneCity`-like synthetic city and its datasets.
//!
//! * [`city`]: roads, buildings (each a globally unique instance), trees,
//!   poles, parked cars; the label table.
//! * [`look`]: per-building styles and procedural textures, sun + ambient.
//! * [`render`]: ray casting (parry3d BVH, rayon over rows) into RGB, label,
//!   depth and scene coordinates.
//! * [`trajectory`]: a drive over every road; database and query poses.
//! * [`points`]: the map's labelled point cloud.
//! * [`presets`]: `tiny`, `small`, `large`, `xlarge`.
//!
//! [`generate`] writes a database and three query sets as in the paper:
//! `track` (poses between database frames), `missing` (the same poses with
//! 20% of the buildings removed) and `othercam` (another camera: lateral and
//! height offsets, another resolution, a colour/exposure shift), and a fourth,
//! `yaw`: the track poses turned about the vertical by a uniformly random
//! angle, so that a network that leans on the driving direction (the column
//! of the panorama the road runs along) shows it. Query sets see other parked
//! cars than the database. Everything follows from the seed:
//! the same seed gives the same bytes.

pub mod city;
pub mod look;
pub mod points;
pub mod presets;
pub mod render;
pub mod trajectory;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::Camera;
use crate::dataset::{DatasetError, DatasetSpec, DatasetWriter, DepthEncoding, Frame, ImageFormat};
use crate::labels::LabelId;
use crate::rigid::Pose;
use crate::rng::Rng;

pub use city::{City, CityParams};
pub use presets::Preset;
pub use render::{RenderOptions, RenderedFrame, Scene};
pub use trajectory::{CameraRig, Route};

/// Errors of the synthetic-city generator.
#[derive(Debug, Error)]
pub enum SynthError {
    /// A configuration value is out of range (the message says which and why).
    #[error("invalid synthetic-city configuration: {reason}")]
    InvalidConfig {
        /// What is wrong.
        reason: String,
    },
    /// parry3d refused the triangle mesh (should not happen for generated
    /// cities; report it with the seed).
    #[error("cannot build the ray-casting mesh: {reason}")]
    Mesh {
        /// parry3d's message.
        reason: String,
    },
    /// Writing a dataset failed (see [`DatasetError`]).
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// The "another camera" query set: offsets from the track and a colour shift.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OtherCamera {
    /// Extra lateral offset range, metres; each frame draws a magnitude in it
    /// and a random side.
    pub lateral_m: [f64; 2],
    /// Extra height range, metres.
    pub height_m: [f64; 2],
    /// Extra yaw, uniform in `±yaw_deg`.
    pub yaw_deg: f64,
    /// Its colour rendition.
    pub render: RenderOptions,
}

/// Everything [`generate`] needs besides the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// A name stored with the data (the preset's name).
    pub name: String,
    /// The city.
    pub city: CityParams,
    /// Number of database frames.
    pub database_frames: usize,
    /// Number of frames in each query set (0: no query sets).
    pub query_frames: usize,
    /// Panorama width of the database and the `track`/`missing` sets.
    pub width: u32,
    /// Panorama height.
    pub height: u32,
    /// Panorama width of the `othercam` set.
    pub othercam_width: u32,
    /// Panorama height of the `othercam` set.
    pub othercam_height: u32,
    /// How the camera rides.
    pub rig: CameraRig,
    /// The other camera.
    pub othercam: OtherCamera,
    /// Fraction of buildings removed in the `missing` set.
    pub missing_fraction: f64,
    /// Points per square metre on building, tree and pole surfaces.
    pub point_density_per_m2: f64,
    /// Points per square metre on roads and sidewalks (0: none).
    pub ground_point_density_per_m2: f64,
    /// How RGB images are stored.
    pub image_format: ImageFormat,
}

impl SynthConfig {
    /// Sets the panorama size of the database and `track`/`missing` sets,
    /// and scales the `othercam` size by the same factor (at least 8x4).
    pub fn with_resolution(mut self, width: u32, height: u32) -> Self {
        let sx = f64::from(width) / f64::from(self.width.max(1));
        let sy = f64::from(height) / f64::from(self.height.max(1));
        self.othercam_width = ((f64::from(self.othercam_width) * sx).round() as u32).max(8);
        self.othercam_height = ((f64::from(self.othercam_height) * sy).round() as u32).max(4);
        self.width = width;
        self.height = height;
        self
    }

    /// Checks the configuration.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |reason: String| Err(SynthError::InvalidConfig { reason });
        self.city.validate()?;
        if self.database_frames == 0 {
            return bad("database_frames must be at least 1".into());
        }
        for (what, w, h) in [
            ("resolution", self.width, self.height),
            (
                "othercam resolution",
                self.othercam_width,
                self.othercam_height,
            ),
        ] {
            if w == 0 || h == 0 || w > 16_384 || h > 8192 {
                return bad(format!("{what} {w}x{h} must be between 1x1 and 16384x8192"));
            }
        }
        if !(0.0..=1.0).contains(&self.missing_fraction) {
            return bad(format!(
                "missing_fraction must be in [0, 1], got {}",
                self.missing_fraction
            ));
        }
        for (what, v) in [
            ("point_density_per_m2", self.point_density_per_m2),
            (
                "ground_point_density_per_m2",
                self.ground_point_density_per_m2,
            ),
        ] {
            if !(v.is_finite() && (0.0..=1000.0).contains(&v)) {
                return bad(format!("{what} must be in [0, 1000], got {v}"));
            }
        }
        if let ImageFormat::Jpeg { quality } = self.image_format
            && !(1..=100).contains(&quality)
        {
            return bad(format!("JPEG quality must be 1-100, got {quality}"));
        }
        Ok(())
    }
}

/// What one written set holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetSummary {
    /// `database`, `track`, `missing` or `othercam`.
    pub name: String,
    /// Where it was written.
    pub path: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Panorama size.
    pub width: u32,
    /// Panorama size.
    pub height: u32,
    /// Bytes written (images and metadata).
    pub bytes: u64,
    /// Bytes of the frames' images alone (RGB, labels, depth).
    pub image_bytes: u64,
    /// Wall time to render, encode and write the set, seconds.
    pub seconds: f64,
}

/// What [`generate`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSummary {
    /// Buildings in the city.
    pub buildings: usize,
    /// Road segments.
    pub road_segments: usize,
    /// Length of the drive, metres.
    pub route_length_m: f64,
    /// Triangles in the database scene's BVH.
    pub triangles: usize,
    /// Labels of the buildings removed in the `missing` set.
    pub removed_buildings: Vec<LabelId>,
    /// Points in the map's point cloud.
    pub points: usize,
    /// The sets written, database first.
    pub sets: Vec<SetSummary>,
    /// Rays cast (one per pixel).
    pub rays: u64,
    /// Wall time of rendering, encoding and writing all frames, seconds.
    pub render_seconds: f64,
    /// Wall time of sampling the point cloud, seconds.
    pub point_cloud_seconds: f64,
    /// `rays / render_seconds`: rays per second including PNG encoding and writing.
    pub rays_per_second: f64,
    /// Total bytes written.
    pub bytes: u64,
}

/// The frame name of index `i`.
pub fn frame_name(i: usize) -> String {
    format!("{i:06}")
}

/// Picks `round(fraction * n)` distinct buildings to remove (at least one
/// when the fraction and the city are non-zero), sorted.
pub fn removed_buildings(city: &City, fraction: f64, seed: u64) -> Vec<LabelId> {
    let n = city.buildings.len();
    let mut k = (fraction * n as f64).round() as usize;
    if fraction > 0.0 && n > 0 {
        k = k.max(1);
    }
    let mut rng = Rng::fork(seed, 6);
    let mut ids: Vec<LabelId> = city.buildings.iter().map(|b| b.label).collect();
    for i in 0..k.min(n) {
        let j = i + rng.below(n - i);
        ids.swap(i, j);
    }
    let mut out = ids[..k.min(n)].to_vec();
    out.sort_unstable();
    out
}

/// The poses of every set: database, track, othercam, yaw (missing = track).
#[derive(Debug, Clone)]
pub struct Poses {
    /// Database frames.
    pub database: Vec<Pose>,
    /// `track` and `missing` queries.
    pub track: Vec<Pose>,
    /// `othercam` queries.
    pub othercam: Vec<Pose>,
    /// `yaw` queries: the track stations with a uniformly random heading.
    pub yaw: Vec<Pose>,
}

/// The route and all poses for a city (deterministic in `seed`).
pub fn plan_poses(city: &City, config: &SynthConfig, seed: u64) -> (Route, Poses) {
    let route = Route::covering(&city.roads, &mut Rng::fork(seed, 3));
    let jitter = trajectory::Jitter::new(&mut Rng::fork(seed, 4), &config.rig);
    let rig = &config.rig;
    let database = trajectory::database_stations(&route, config.database_frames)
        .into_iter()
        .map(|s| trajectory::pose_at(&route, s, rig, &jitter, 0.0, 0.0, 0.0))
        .collect();
    let stations = trajectory::query_stations(&route, config.database_frames, config.query_frames);
    let track = stations
        .iter()
        .map(|&s| trajectory::pose_at(&route, s, rig, &jitter, 0.0, 0.0, 0.0))
        .collect();
    let mut rng = Rng::fork(seed, 5);
    let oc = &config.othercam;
    let othercam = stations
        .iter()
        .map(|&s| {
            let side = if rng.unit_f64() < 0.5 { -1.0 } else { 1.0 };
            let lateral =
                side * (oc.lateral_m[0] + (oc.lateral_m[1] - oc.lateral_m[0]) * rng.unit_f64());
            let height = oc.height_m[0] + (oc.height_m[1] - oc.height_m[0]) * rng.unit_f64();
            let yaw = oc.yaw_deg.to_radians() * (2.0 * rng.unit_f64() - 1.0);
            trajectory::pose_at(&route, s, rig, &jitter, lateral, height, yaw)
        })
        .collect();
    // Its own generator, so that the other sets stay byte for byte what they were.
    let mut rng = Rng::fork(seed, 6);
    let yaw = stations
        .iter()
        .map(|&s| {
            let turn = std::f64::consts::PI * (2.0 * rng.unit_f64() - 1.0);
            trajectory::pose_at(&route, s, rig, &jitter, 0.0, 0.0, turn)
        })
        .collect();
    (
        route,
        Poses {
            database,
            track,
            othercam,
            yaw,
        },
    )
}

struct SetJob<'a> {
    name: &'static str,
    path: PathBuf,
    scene: &'a Scene,
    camera: Camera,
    poses: &'a [Pose],
    render: RenderOptions,
    description: String,
    removed: &'a [LabelId],
}

/// Generates the city for `seed` and writes `out/database/`,
/// `out/queries/{track,missing,othercam}/` (see the module docs) and
/// `out/city.json` (the [`City`] itself: roads, boxes, trees, looks).
/// `progress(done, total)` is called after every frame, from worker threads.
#[allow(
    clippy::too_many_lines,
    reason = "a generator: city, trajectories, renders and query sets in the order they depend on each other"
)]
pub fn generate(
    config: &SynthConfig,
    seed: u64,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthSummary, SynthError> {
    config.validate()?;
    let city = City::generate(&config.city, seed)?;
    if city.buildings.is_empty() {
        return Err(SynthError::InvalidConfig {
            reason: "the city has no buildings: make the blocks larger or the roads narrower"
                .into(),
        });
    }
    let (route, poses) = plan_poses(&city, config, seed);
    let removed = removed_buildings(&city, config.missing_fraction, seed);
    let query_cars = city.parked_cars(seed ^ 0x51e7_c0de_0000_0001);
    let database_scene = Scene::new(&city, &city.cars, &[])?;
    let labels = city.label_table();
    let camera = Camera::equirectangular(config.width, config.height);
    let othercam_camera = Camera::equirectangular(config.othercam_width, config.othercam_height);

    let mut query_scenes = None;
    if config.query_frames > 0 {
        query_scenes = Some((
            Scene::new(&city, &query_cars, &[])?,
            Scene::new(&city, &query_cars, &removed)?,
        ));
    }
    let mut jobs = vec![SetJob {
        name: "database",
        path: out.join("database"),
        scene: &database_scene,
        camera,
        poses: &poses.database,
        render: RenderOptions::default(),
        description: "database drive over every road segment".into(),
        removed: &[],
    }];
    if let Some((track_scene, missing_scene)) = &query_scenes {
        let q = out.join("queries");
        jobs.push(SetJob {
            name: "track",
            path: q.join("track"),
            scene: track_scene,
            camera,
            poses: &poses.track,
            render: RenderOptions::default(),
            description: "queries on the database track, halfway between database frames".into(),
            removed: &[],
        });
        jobs.push(SetJob {
            name: "missing",
            path: q.join("missing"),
            scene: missing_scene,
            camera,
            poses: &poses.track,
            render: RenderOptions::default(),
            description: format!(
                "the track queries with {} of {} buildings removed",
                removed.len(),
                city.buildings.len()
            ),
            removed: &removed,
        });
        jobs.push(SetJob {
            name: "othercam",
            path: q.join("othercam"),
            scene: track_scene,
            camera: othercam_camera,
            poses: &poses.othercam,
            render: config.othercam.render,
            description: "another camera: lateral and height offsets, another resolution, \
                          a colour and exposure shift"
                .into(),
            removed: &[],
        });
        jobs.push(SetJob {
            name: "yaw",
            path: q.join("yaw"),
            scene: track_scene,
            camera,
            poses: &poses.yaw,
            render: RenderOptions::default(),
            description: "the track queries turned about the vertical by a uniformly random angle"
                .into(),
            removed: &[],
        });
    }

    // Create every writer first, so that an existing dataset fails before any work.
    let mut writers = Vec::with_capacity(jobs.len());
    for job in &jobs {
        let generator = serde_json::json!({
            "generator": "gucr synth",
            "gucr_version": env!("CARGO_PKG_VERSION"),
            "seed": seed,
            "set": job.name,
            "removed_buildings": job.removed,
            "render": job.render,
            "config": config,
        });
        writers.push(DatasetWriter::create(
            &job.path,
            DatasetSpec {
                name: if job.name == "database" {
                    job.name.to_string()
                } else {
                    format!("queries/{}", job.name)
                },
                description: job.description.clone(),
                camera: job.camera,
                labels: labels.clone(),
                image_format: config.image_format,
                depth_encoding: DepthEncoding::default(),
                generator,
            },
        )?);
    }

    // The city itself, for viewers and checks (boxes, trees, roads, looks).
    let city_path = out.join("city.json");
    let city_json = serde_json::to_vec(&city).map_err(|source| DatasetError::Json {
        path: city_path.clone(),
        source,
    })?;
    std::fs::write(&city_path, &city_json).map_err(|source| DatasetError::Io {
        path: city_path.clone(),
        source,
    })?;

    let total: usize = jobs.iter().map(|j| j.poses.len()).sum();
    let done = AtomicUsize::new(0);
    progress(0, total);
    let mut render_seconds = 0.0;
    let mut point_cloud_seconds = 0.0;
    let mut sets = Vec::new();
    let mut rays = 0u64;
    let mut bytes = city_json.len() as u64;
    let mut points = 0;
    for (job, writer) in jobs.iter().zip(writers) {
        let set_start = Instant::now();
        let written = AtomicU64::new(0);
        job.poses
            .par_iter()
            .enumerate()
            .try_for_each(|(i, pose)| -> Result<(), DatasetError> {
                let frame = job.scene.render(&job.camera, pose, &job.render);
                let b =
                    writer.write_frame(&frame_name(i), &frame.rgb, &frame.labels, &frame.depth)?;
                written.fetch_add(b, Ordering::Relaxed);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                Ok(())
            })?;
        render_seconds += set_start.elapsed().as_secs_f64();
        let frames: Vec<Frame> = job
            .poses
            .iter()
            .enumerate()
            .map(|(i, p)| Frame {
                name: frame_name(i),
                camera_from_world: *p,
            })
            .collect();
        let cloud = if job.name == "database" {
            let cloud_start = Instant::now();
            let static_scene = Scene::new(&city, &[], &[])?;
            let cloud = points::sample_point_cloud(
                &city,
                &static_scene,
                config.point_density_per_m2,
                config.ground_point_density_per_m2,
                seed,
            );
            points = cloud.len();
            point_cloud_seconds = cloud_start.elapsed().as_secs_f64();
            Some(cloud)
        } else {
            None
        };
        let meta = writer.finish(&frames, cloud.as_ref())?;
        let image_bytes = written.into_inner();
        let set_bytes = image_bytes + meta;
        rays +=
            job.poses.len() as u64 * u64::from(job.camera.width()) * u64::from(job.camera.height());
        bytes += set_bytes;
        sets.push(SetSummary {
            name: job.name.to_string(),
            path: job.path.clone(),
            frames: job.poses.len(),
            width: job.camera.width(),
            height: job.camera.height(),
            bytes: set_bytes,
            image_bytes,
            seconds: set_start.elapsed().as_secs_f64(),
        });
    }
    Ok(SynthSummary {
        buildings: city.buildings.len(),
        road_segments: city.roads.segments.len(),
        route_length_m: route.length(),
        triangles: database_scene.triangle_count(),
        removed_buildings: removed,
        points,
        sets,
        rays,
        render_seconds,
        point_cloud_seconds,
        rays_per_second: rays as f64 / render_seconds.max(1e-9),
        bytes,
    })
}
