//! Non-linear refinement of an absolute pose.
//!
//! Levenberg-Marquardt over `(ω, δt)` with the update `R ← exp([ω]×) R`,
//! `t ← t + δt`. Two residuals are offered ([`Residual`]):
//!
//! * **Angular** (the default, any camera and the full sphere): the normalised
//!   camera-frame point `p̂ = (R X + t)/|R X + t|` expressed in an orthonormal
//!   basis `(e1, e2)` of the tangent plane at its bearing `y`:
//!   `r = (e1·p̂, e2·p̂)`, whose norm is `sin θ` for the angle `θ` between `p̂`
//!   and `y` (≈ θ for inliers).
//! * **Pinhole**: the reprojection error in pixels,
//!   `r = (fx (p_x/p_z − y_x/y_z), fy (p_y/p_z − y_y/y_z))`. For an ordinary
//!   camera whose noise is in pixels this is the maximum-likelihood cost
//!   (PoseLib's and COLMAP's); the angular cost weighs an off-axis pixel by
//!   `cos² α` less than it should.
//!
//! A Cauchy loss with scale `loss_scale_deg` (converted to pixels at the
//! principal point, `f tan c`, for the pinhole residual) down-weights outliers
//! by iteratively reweighted least squares.

use nalgebra::{Matrix2x3, Matrix3, Matrix6, Rotation3, SMatrix, Vector2, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::rigid::Pose;

/// A 2x6 Jacobian block.
pub type Matrix2x6 = SMatrix<f64, 2, 6>;

/// Refinement settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RefineOptions {
    /// Run the final refinement (default on).
    pub enabled: bool,
    /// Levenberg-Marquardt iterations at most (default 25).
    pub max_iterations: usize,
    /// Scale of the Cauchy loss, degrees (default 0.22, the inlier threshold).
    pub loss_scale_deg: f64,
    /// What is minimised (default angular; see the module docs).
    pub residual: Residual,
}

/// The residual the refinement minimises.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Residual {
    /// Tangent-plane angle at each bearing: any camera, points all around.
    #[default]
    Angular,
    /// Reprojection error in the pixels of a pinhole camera with these focal
    /// lengths: the maximum-likelihood cost for pixel noise. Every bearing
    /// must point forward (`z > 0`), as a pinhole camera's do.
    Pinhole {
        /// Focal length along x, pixels.
        fx: f64,
        /// Focal length along y, pixels.
        fy: f64,
    },
}

impl Residual {
    /// The maximum-likelihood residual for pixel observations of `camera`:
    /// the pixel reprojection error of a pinhole camera, the angle for an
    /// equirectangular one (whose pixels are not a uniform noise model
    /// towards the poles, and which sees behind itself).
    #[must_use]
    pub fn for_pixels_of(camera: &crate::camera::Camera) -> Self {
        match *camera {
            crate::camera::Camera::Pinhole { fx, fy, .. } => Self::Pinhole { fx, fy },
            crate::camera::Camera::Equirectangular { .. } => Self::Angular,
        }
    }

    /// Checks the focal lengths, and that every bearing can be a pinhole
    /// observation.
    ///
    /// # Errors
    /// [`GeometryError::InvalidOption`] naming `refine.residual`.
    pub fn validate(&self, bearings: &[Vector3<f64>]) -> Result<(), GeometryError> {
        let Self::Pinhole { fx, fy } = *self else {
            return Ok(());
        };
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return Err(GeometryError::InvalidOption {
                name: "refine.residual",
                reason: format!("pinhole focal lengths must be positive, got fx {fx}, fy {fy}"),
            });
        }
        if let Some(i) = bearings.iter().position(|y| !(y.z > 1e-12 * y.norm())) {
            return Err(GeometryError::InvalidOption {
                name: "refine.residual",
                reason: format!(
                    "bearing {i} does not point forward (z = {}), so it cannot be a pinhole \
                     observation; use the angular residual for wide-angle or 360° cameras",
                    bearings[i].z
                ),
            });
        }
        Ok(())
    }
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            max_iterations: 25,
            loss_scale_deg: 0.22,
            residual: Residual::Angular,
        }
    }
}

/// The result of a refinement.
#[derive(Debug, Clone)]
pub struct Refined {
    /// The refined pose.
    pub pose: Pose,
    /// Iterations run.
    pub iterations: usize,
    /// Final robust cost.
    pub cost: f64,
    /// Gauss-Newton Hessian `Jᵀ W J` at the solution, over `(ω, δt)`.
    pub hessian: Matrix6<f64>,
    /// Sum of weighted squared residuals at the solution.
    pub weighted_sq_sum: f64,
}

/// An orthonormal basis of the plane orthogonal to the unit vector `y`.
#[inline]
pub fn tangent_basis(y: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    // Pick the axis least aligned with y for a stable cross product.
    let helper = if y.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = y.cross(&helper).normalize();
    let e2 = y.cross(&e1);
    (e1, e2)
}

/// Residual and Jacobian (over `(ω, δt)`) of one correspondence.
///
/// `None` when the point maps onto the camera centre or behind its bearing.
#[inline]
pub fn residual_and_jacobian(
    pose: &Pose,
    bearing: &Vector3<f64>,
    basis: &(Vector3<f64>, Vector3<f64>),
    point: &Vector3<f64>,
) -> Option<(Vector2<f64>, Matrix2x6)> {
    let rotated = pose.rotation * point;
    let p = rotated + pose.translation;
    let norm = p.norm();
    if !(norm > 0.0) || p.dot(bearing) <= 0.0 {
        return None;
    }
    let p_hat = p / norm;
    let e = Matrix2x3::from_rows(&[basis.0.transpose(), basis.1.transpose()]);
    let r = e * p_hat;
    // d p̂ / d p = (I - p̂ p̂ᵀ) / |p|;  d p / d ω = -[R X]×;  d p / d δt = I.
    let d_normalise = (Matrix3::identity() - p_hat * p_hat.transpose()) / norm;
    let e_d = e * d_normalise;
    let mut jac = Matrix2x6::zeros();
    jac.fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(-e_d * rotated.cross_matrix()));
    jac.fixed_view_mut::<2, 3>(0, 3).copy_from(&e_d);
    Some((r, jac))
}

/// Applies an update `(ω, δt)` to a pose.
#[inline]
pub fn apply_update(pose: &Pose, delta: &Vector6<f64>) -> Pose {
    let omega = Vector3::new(delta[0], delta[1], delta[2]);
    let dt = Vector3::new(delta[3], delta[4], delta[5]);
    Pose::new(
        Rotation3::from_scaled_axis(omega) * pose.rotation,
        pose.translation + dt,
    )
}

/// Cauchy loss value and IRLS weight for a squared residual `s`.
#[inline]
fn cauchy(s: f64, c2: f64) -> (f64, f64) {
    (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
}

/// From this many correspondences on, the normal equations are summed in
/// [`parts`] partial sums that run on rayon and are added in a fixed order,
/// so results do not depend on the thread count. Local optimisation's LM
/// (on 1,024 inliers) is the serial part of a RANSAC run otherwise.
const PARALLEL_MIN: usize = 1024;
/// Partial sums come in multiples of this many, of equal size, so that
/// two, four or eight threads share them evenly (five parts of 2,048 kept
/// one of two threads busy for three while the other waited after two).
const PART_GROUP: usize = 8;
/// The largest partial sum, beyond which parts come in more groups.
const MAX_PART: usize = 2048;

/// The number of partial sums for `n` correspondences (`n >= PARALLEL_MIN`).
fn parts(n: usize) -> usize {
    PART_GROUP * n.div_ceil(PART_GROUP * MAX_PART)
}

/// The range of part `k` of `parts` over `n` correspondences.
fn part_range(k: usize, parts: usize, n: usize) -> std::ops::Range<usize> {
    k * n / parts..(k + 1) * n / parts
}

/// `f(i)` for every `i` in `0..n`, in order; on rayon from [`PARALLEL_MIN`] on.
fn prepare<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    if n >= PARALLEL_MIN {
        use rayon::prelude::*;
        (0..n).into_par_iter().map(f).collect()
    } else {
        (0..n).map(f).collect()
    }
}

/// Robust cost, Gauss-Newton Hessian (upper triangle filled) and gradient
/// at a pose, and the weighted squared residual sum.
#[derive(Debug, Clone, Copy)]
struct Linearisation {
    cost: f64,
    h: Matrix6<f64>,
    g: Vector6<f64>,
    wsq: f64,
}

impl Linearisation {
    fn zero() -> Self {
        Self {
            cost: 0.0,
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            wsq: 0.0,
        }
    }

    fn add(&mut self, other: &Self) {
        self.cost += other.cost;
        self.h += other.h;
        self.g += other.g;
        self.wsq += other.wsq;
    }
}

/// A residual and its derivative with respect to the camera-frame point:
/// `(r1, r2, ∂r1/∂p, ∂r2/∂p)`, or `None` where it cannot be linearised.
type PointResidual = Option<(f64, f64, Vector3<f64>, Vector3<f64>)>;

/// Per-correspondence data of a residual, prepared once per refinement.
trait ResidualModel: Sync {
    fn eval(&self, i: usize, p: &Vector3<f64>) -> PointResidual;
}

/// Angular residuals in the tangent plane of each bearing.
struct Tangent<'a> {
    bearings: &'a [Vector3<f64>],
    bases: Vec<(Vector3<f64>, Vector3<f64>)>,
}

impl ResidualModel for Tangent<'_> {
    #[inline]
    fn eval(&self, i: usize, p: &Vector3<f64>) -> PointResidual {
        let y = &self.bearings[i];
        let (e1, e2) = &self.bases[i];
        let norm = p.norm();
        if !(norm > 0.0) || p.dot(y) <= 0.0 {
            return None;
        }
        let inv = 1.0 / norm;
        let p_hat = p * inv;
        let r1 = e1.dot(&p_hat);
        let r2 = e2.dot(&p_hat);
        // d r_k / d p = (e_k - r_k p̂) / |p|.
        Some((r1, r2, (e1 - p_hat * r1) * inv, (e2 - p_hat * r2) * inv))
    }
}

/// Pixel reprojection residuals of a pinhole camera.
struct Plane {
    /// Observed normalised image coordinates `(y_x/y_z, y_y/y_z)`.
    observed: Vec<Vector2<f64>>,
    fx: f64,
    fy: f64,
}

impl ResidualModel for Plane {
    #[inline]
    fn eval(&self, i: usize, p: &Vector3<f64>) -> PointResidual {
        if !(p.z > 1e-12 * p.norm()) {
            return None;
        }
        let inv_z = 1.0 / p.z;
        let (u, v) = (p.x * inv_z, p.y * inv_z);
        let o = &self.observed[i];
        let r1 = self.fx * (u - o.x);
        let r2 = self.fy * (v - o.y);
        Some((
            r1,
            r2,
            Vector3::new(self.fx * inv_z, 0.0, -self.fx * u * inv_z),
            Vector3::new(0.0, self.fy * inv_z, -self.fy * v * inv_z),
        ))
    }
}

/// Cost and normal equations of the correspondences in `range`, in one pass.
///
/// A correspondence that cannot be linearised (behind its bearing, or at the
/// camera centre) is charged the squared residual `penalty` (one radian², or
/// one focal length² of pixels) with zero weight.
fn linearise_chunk<M: ResidualModel>(
    pose: &Pose,
    model: &M,
    points: &[Vector3<f64>],
    range: std::ops::Range<usize>,
    c2: f64,
    penalty: f64,
) -> Linearisation {
    let mut acc = Linearisation::zero();
    let r = pose.rotation.matrix();
    for i in range {
        let q = r * points[i];
        let p = q + pose.translation;
        let Some((r1, r2, j1, j2)) = model.eval(i, &p) else {
            acc.cost += cauchy(penalty, c2).0;
            continue;
        };
        let s = r1 * r1 + r2 * r2;
        let (loss, w) = cauchy(s, c2);
        acc.cost += loss;
        acc.wsq += w * s;
        // d p / d ω = -[q]×, so the ω row of a residual is q × (d r / d p).
        let a1 = q.cross(&j1);
        let a2 = q.cross(&j2);
        let row1 = [a1.x, a1.y, a1.z, j1.x, j1.y, j1.z];
        let row2 = [a2.x, a2.y, a2.z, j2.x, j2.y, j2.z];
        for i in 0..6 {
            let (u1, u2) = (w * row1[i], w * row2[i]);
            acc.g[i] += u1 * r1 + u2 * r2;
            for k in i..6 {
                acc.h[(i, k)] += u1 * row1[k] + u2 * row2[k];
            }
        }
    }
    acc
}

fn linearise<M: ResidualModel>(
    pose: &Pose,
    model: &M,
    points: &[Vector3<f64>],
    c2: f64,
    penalty: f64,
) -> Linearisation {
    let n = points.len();
    let mut total = if n >= PARALLEL_MIN {
        use rayon::prelude::*;
        let count = parts(n);
        let sums: Vec<Linearisation> = (0..count)
            .into_par_iter()
            .map(|k| linearise_chunk(pose, model, points, part_range(k, count, n), c2, penalty))
            .collect();
        let mut total = Linearisation::zero();
        for part in &sums {
            total.add(part);
        }
        total
    } else {
        linearise_chunk(pose, model, points, 0..n, c2, penalty)
    };
    for i in 0..6 {
        for k in 0..i {
            total.h[(i, k)] = total.h[(k, i)];
        }
    }
    total
}

/// Refines `initial` on the given correspondences (typically the inliers).
///
/// With [`Residual::Pinhole`] the bearings must point forward (see
/// [`Residual::validate`]); one that does not is charged as a point behind
/// the camera. The returned cost, Hessian and residual sum are in the
/// residual's units (radians or pixels).
pub fn refine_pose(
    initial: &Pose,
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
    options: &RefineOptions,
) -> Refined {
    let c = options.loss_scale_deg.to_radians().max(1e-9);
    match options.residual {
        Residual::Angular => {
            let model = Tangent {
                bearings,
                bases: prepare(bearings.len(), |i| tangent_basis(&bearings[i])),
            };
            levenberg_marquardt(initial, &model, points, c * c, 1.0, options)
        }
        Residual::Pinhole { fx, fy } => {
            let f = 0.5 * (fx + fy);
            let model = Plane {
                observed: prepare(bearings.len(), |i| {
                    let y = &bearings[i];
                    if y.z > 0.0 {
                        Vector2::new(y.x / y.z, y.y / y.z)
                    } else {
                        Vector2::new(f64::NAN, f64::NAN)
                    }
                }),
                fx,
                fy,
            };
            let c_px = f * c.tan();
            levenberg_marquardt(initial, &model, points, c_px * c_px, f * f, options)
        }
    }
}

fn levenberg_marquardt<M: ResidualModel>(
    initial: &Pose,
    model: &M,
    points: &[Vector3<f64>],
    c2: f64,
    penalty: f64,
    options: &RefineOptions,
) -> Refined {
    let mut pose = *initial;
    let mut lin = linearise(&pose, model, points, c2, penalty);
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        let mut damped = lin.h;
        for k in 0..6 {
            damped[(k, k)] += lambda * lin.h[(k, k)].max(1e-12);
        }
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
            continue;
        };
        let delta = -chol.solve(&lin.g);
        if !delta.iter().all(|v| v.is_finite()) {
            break;
        }
        let candidate = apply_update(&pose, &delta);
        let next = linearise(&candidate, model, points, c2, penalty);
        if next.cost < lin.cost {
            let gain = lin.cost - next.cost;
            pose = candidate;
            lin = next;
            lambda = (lambda * 0.1).max(1e-12);
            if gain <= 1e-10 * lin.cost || delta.norm() < 1e-10 {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    Refined {
        pose,
        iterations,
        cost: lin.cost,
        hessian: lin.h,
        weighted_sq_sum: lin.wsq,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use approx::assert_relative_eq;

    fn random_unit(rng: &mut Rng) -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                rng.unit_f64() * 2.0 - 1.0,
                rng.unit_f64() * 2.0 - 1.0,
                rng.unit_f64() * 2.0 - 1.0,
            );
            let n = v.norm();
            if n > 0.1 && n < 1.0 {
                return v / n;
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut rng = Rng::new(2024);
        for _ in 0..50 {
            let pose =
                Pose::from_axis_angle(random_unit(&mut rng) * 2.0, random_unit(&mut rng) * 3.0);
            let point_cam = random_unit(&mut rng) * (1.0 + 10.0 * rng.unit_f64());
            let point = pose.inverse().transform_point(&point_cam);
            // A bearing near, not at, the point's direction.
            let bearing = (point_cam.normalize() + random_unit(&mut rng) * 0.01).normalize();
            let basis = tangent_basis(&bearing);
            let (r0, jac) = residual_and_jacobian(&pose, &bearing, &basis, &point).unwrap();
            let h = 1e-6;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let (rp, _) =
                    residual_and_jacobian(&apply_update(&pose, &d), &bearing, &basis, &point)
                        .unwrap();
                d[k] = -h;
                let (rm, _) =
                    residual_and_jacobian(&apply_update(&pose, &d), &bearing, &basis, &point)
                        .unwrap();
                let numeric = (rp - rm) / (2.0 * h);
                assert_relative_eq!(
                    numeric,
                    Vector2::new(jac[(0, k)], jac[(1, k)]),
                    epsilon = 1e-7,
                    max_relative = 1e-5
                );
            }
            assert!(r0.norm() < 0.05);
        }
    }

    /// Residuals of correspondence `i` at `pose`, from the model alone.
    fn residual_at<M: ResidualModel>(
        model: &M,
        pose: &Pose,
        point: &Vector3<f64>,
        i: usize,
    ) -> Vector2<f64> {
        let (r1, r2, _, _) = model.eval(i, &pose.transform_point(point)).unwrap();
        Vector2::new(r1, r2)
    }

    /// The normal equations of `linearise` equal `Jᵀ W J` and `Jᵀ W r` built
    /// from finite-difference Jacobians of the model's residuals.
    fn check_normal_equations<M: ResidualModel>(
        model: &M,
        pose: &Pose,
        points: &[Vector3<f64>],
        c2: f64,
    ) {
        let lin = linearise(pose, model, points, c2, 1.0);
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let step = 1e-6;
        for (i, x) in points.iter().enumerate() {
            let r = residual_at(model, pose, x, i);
            let mut j = Matrix2x6::zeros();
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = step;
                let plus = residual_at(model, &apply_update(pose, &d), x, i);
                d[k] = -step;
                let minus = residual_at(model, &apply_update(pose, &d), x, i);
                j.set_column(k, &((plus - minus) / (2.0 * step)));
            }
            let w = cauchy(r.norm_squared(), c2).1;
            h += j.transpose() * j * w;
            g += j.transpose() * r * w;
        }
        assert_relative_eq!(lin.h, h, max_relative = 1e-5, epsilon = 1e-6 * h.norm());
        assert_relative_eq!(lin.g, g, max_relative = 1e-5, epsilon = 1e-6 * g.norm());
    }

    /// Forward-looking correspondences with a little noise.
    fn forward_problem(
        rng: &mut Rng,
        pose: &Pose,
        n: usize,
    ) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let (mut bearings, mut points) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let pc = Vector3::new(rng.unit_f64() * 2.0 - 1.0, rng.unit_f64() * 2.0 - 1.0, 1.0)
                * (2.0 + 8.0 * rng.unit_f64());
            bearings.push((pc.normalize() + random_unit(rng) * 1e-3).normalize());
            points.push(pose.inverse().transform_point(&pc));
        }
        (bearings, points)
    }

    #[test]
    fn normal_equations_match_finite_differences_angular_and_pinhole() {
        let mut rng = Rng::new(31);
        let pose = Pose::from_axis_angle(Vector3::new(0.2, 0.1, -0.4), Vector3::new(0.5, 0.2, 1.0));
        let (bearings, points) = forward_problem(&mut rng, &pose, 20);
        let tangent = Tangent {
            bearings: &bearings,
            bases: bearings.iter().map(tangent_basis).collect(),
        };
        check_normal_equations(&tangent, &pose, &points, 1e-6);
        let plane = Plane {
            observed: bearings
                .iter()
                .map(|y| Vector2::new(y.x / y.z, y.y / y.z))
                .collect(),
            fx: 500.0,
            fy: 480.0,
        };
        check_normal_equations(&plane, &pose, &points, 4.0);
    }

    #[test]
    fn pinhole_residual_is_the_pixel_reprojection_error() {
        let pose = Pose::from_axis_angle(Vector3::new(0.0, 0.1, 0.0), Vector3::new(0.1, 0.0, 0.0));
        let camera = crate::camera::Camera::pinhole(640, 480, 500.0, 520.0, 320.0, 240.0);
        let point = pose
            .inverse()
            .transform_point(&Vector3::new(1.0, -0.5, 4.0));
        let projected = camera
            .pixel_from_bearing(pose.transform_point(&point))
            .unwrap();
        let observed_px = projected + Vector2::new(1.5, -2.0);
        let bearing = camera.bearing_from_pixel(observed_px);
        let plane = Plane {
            observed: vec![Vector2::new(bearing.x / bearing.z, bearing.y / bearing.z)],
            fx: 500.0,
            fy: 520.0,
        };
        let r = residual_at(&plane, &pose, &point, 0);
        assert_relative_eq!(r, projected - observed_px, epsilon = 1e-9);
    }

    #[test]
    fn pinhole_validation_names_the_backward_bearing_and_bad_focals() {
        let ok = [Vector3::new(0.1, 0.0, 1.0)];
        let back = [Vector3::new(0.1, 0.0, 1.0), Vector3::new(0.0, 0.0, -1.0)];
        let pinhole = Residual::Pinhole {
            fx: 500.0,
            fy: 500.0,
        };
        assert!(pinhole.validate(&ok).is_ok());
        assert!(Residual::Angular.validate(&back).is_ok());
        let err = pinhole.validate(&back).unwrap_err().to_string();
        assert!(
            err.contains("bearing 1") && err.contains("angular"),
            "{err}"
        );
        let err = Residual::Pinhole {
            fx: 0.0,
            fy: f64::NAN,
        }
        .validate(&ok)
        .unwrap_err();
        assert!(err.to_string().contains("focal"), "{err}");
    }

    #[test]
    fn tangent_basis_is_orthonormal() {
        let mut rng = Rng::new(1);
        for _ in 0..100 {
            let y = random_unit(&mut rng);
            let (e1, e2) = tangent_basis(&y);
            assert_relative_eq!(e1.norm(), 1.0, epsilon = 1e-12);
            assert_relative_eq!(e2.norm(), 1.0, epsilon = 1e-12);
            assert!(
                e1.dot(&y).abs() < 1e-12 && e2.dot(&y).abs() < 1e-12 && e1.dot(&e2).abs() < 1e-12
            );
        }
        let (e1, _) = tangent_basis(&Vector3::x());
        assert!(e1.dot(&Vector3::x()).abs() < 1e-12);
    }

    #[test]
    fn refinement_recovers_a_perturbed_pose() {
        let mut rng = Rng::new(77);
        let truth =
            Pose::from_axis_angle(Vector3::new(0.1, 0.5, -0.3), Vector3::new(1.0, -2.0, 0.5));
        let mut bearings = Vec::new();
        let mut points = Vec::new();
        for _ in 0..200 {
            let pc = random_unit(&mut rng) * (2.0 + 20.0 * rng.unit_f64());
            bearings.push(pc.normalize());
            points.push(truth.inverse().transform_point(&pc));
        }
        let start = apply_update(&truth, &Vector6::new(0.01, -0.02, 0.005, 0.1, 0.05, -0.1));
        let refined = refine_pose(&start, &bearings, &points, &RefineOptions::default());
        assert!(
            refined.pose.rotation_error_deg(&truth) < 1e-8,
            "{}",
            refined.pose.rotation_error_deg(&truth)
        );
        assert!(refined.pose.position_error(&truth) < 1e-8);
    }
}
