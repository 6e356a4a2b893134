//! Synthetic absolute-pose problems with a known answer, for tests and benchmarks.
//!
//! As PoseLib's benchmark does: a random ground-truth pose, random points in
//! a shell around the camera (the whole sphere, or a pinhole's field of view),
//! angular noise on the bearings and a fraction of outliers whose world
//! points are replaced by random ones.

use nalgebra::{Rotation3, Vector3};

use crate::camera::Camera;
use crate::rigid::Pose;
use crate::rng::Rng;

/// Where the points lie relative to the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coverage {
    /// All around the camera (360° panoramas): half the points are behind it.
    Sphere,
    /// Inside a pinhole camera's image.
    Pinhole(Camera),
}

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProblemSpec {
    /// Number of correspondences.
    pub n: usize,
    /// Fraction of outliers in `[0, 1)`.
    pub outlier_ratio: f64,
    /// Standard deviation of the angular noise on each bearing, degrees.
    pub noise_deg: f64,
    /// Point depths are uniform in this range (world units).
    pub depth_range: (f64, f64),
    /// Sphere or pinhole field of view.
    pub coverage: Coverage,
    /// Distance of the camera centre from the world origin.
    pub centre_distance: f64,
}

impl Default for ProblemSpec {
    fn default() -> Self {
        Self {
            n: 100,
            outlier_ratio: 0.0,
            noise_deg: 0.0,
            depth_range: (2.0, 50.0),
            coverage: Coverage::Sphere,
            centre_distance: 10.0,
        }
    }
}

/// A generated problem.
#[derive(Debug, Clone)]
pub struct Problem {
    /// The ground truth `camera_from_world`.
    pub pose: Pose,
    /// Unit bearings, camera frame.
    pub bearings: Vec<Vector3<f64>>,
    /// World points.
    pub points: Vec<Vector3<f64>>,
    /// Whether each correspondence is an inlier by construction.
    pub is_inlier: Vec<bool>,
}

/// A standard normal sample (Box-Muller).
pub fn gaussian(rng: &mut Rng) -> f64 {
    let u1 = rng.unit_f64().max(f64::MIN_POSITIVE);
    let u2 = rng.unit_f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A uniformly distributed unit vector.
pub fn random_unit_vector(rng: &mut Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
        let n = v.norm();
        if n > 1e-9 {
            return v / n;
        }
    }
}

/// A uniformly distributed rotation.
pub fn random_rotation(rng: &mut Rng) -> Rotation3<f64> {
    let axis = random_unit_vector(rng);
    // Uniform on SO(3) needs the angle density (1 - cos θ)/π; rejection sample it.
    loop {
        let angle = rng.unit_f64() * std::f64::consts::PI;
        if rng.unit_f64() * 2.0 <= 1.0 - angle.cos() {
            return Rotation3::from_scaled_axis(axis * angle);
        }
    }
}

/// Rotates `v` by a random angle with normal magnitude `sigma_rad` about a random perpendicular axis.
fn perturb(v: &Vector3<f64>, sigma_rad: f64, rng: &mut Rng) -> Vector3<f64> {
    if sigma_rad == 0.0 {
        return *v;
    }
    let axis = v.cross(&random_unit_vector(rng)).normalize();
    Rotation3::from_scaled_axis(axis * (gaussian(rng) * sigma_rad)) * v
}

/// Generates one problem; deterministic for `(spec, seed)`.
pub fn generate(spec: &ProblemSpec, seed: u64) -> Problem {
    let mut rng = Rng::new(seed);
    let rotation = random_rotation(&mut rng);
    let centre = random_unit_vector(&mut rng) * spec.centre_distance;
    let pose = Pose::from_centre(rotation, centre);
    let world_from_camera = pose.inverse();
    let (d0, d1) = spec.depth_range;
    let n_outliers = (spec.n as f64 * spec.outlier_ratio).round() as usize;

    let mut bearings = Vec::with_capacity(spec.n);
    let mut points = Vec::with_capacity(spec.n);
    let mut is_inlier = Vec::with_capacity(spec.n);
    for i in 0..spec.n {
        let direction = match spec.coverage {
            Coverage::Sphere => random_unit_vector(&mut rng),
            Coverage::Pinhole(camera) => {
                let pixel = nalgebra::Vector2::new(
                    rng.unit_f64() * f64::from(camera.width()),
                    rng.unit_f64() * f64::from(camera.height()),
                );
                camera.bearing_from_pixel(pixel)
            }
        };
        let depth = d0 + (d1 - d0) * rng.unit_f64();
        let point_in_camera = direction * depth;
        let bearing = perturb(&direction, spec.noise_deg.to_radians(), &mut rng);
        let outlier = i < n_outliers;
        let point = if outlier {
            // A random point in the same shell: a wrong correspondence.
            let other = random_unit_vector(&mut rng) * (d0 + (d1 - d0) * rng.unit_f64());
            world_from_camera.transform_point(&other)
        } else {
            world_from_camera.transform_point(&point_in_camera)
        };
        bearings.push(bearing);
        points.push(point);
        is_inlier.push(!outlier);
    }
    // Shuffle so that outliers are not grouped.
    for i in (1..spec.n).rev() {
        let j = rng.below(i + 1);
        bearings.swap(i, j);
        points.swap(i, j);
        is_inlier.swap(i, j);
    }
    Problem {
        pose,
        bearings,
        points,
        is_inlier,
    }
}
