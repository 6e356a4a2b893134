//! Non-linear refinement of an absolute pose on angular residuals.
//!
//! Levenberg-Marquardt over `(ω, δt)` with the update `R ← exp([ω]×) R`,
//! `t ← t + δt`. The residual of a correspondence is the normalised
//! camera-frame point `p̂ = (R X + t)/|R X + t|` expressed in an orthonormal
//! basis `(e1, e2)` of the tangent plane at its bearing `y`: `r = (e1·p̂, e2·p̂)`,
//! whose norm is `sin θ` for the angle `θ` between `p̂` and `y` (≈ θ for
//! inliers). A Cauchy loss with scale `loss_scale_deg` down-weights
//! outliers by iteratively reweighted least squares.

use nalgebra::{Matrix2x3, Matrix3, Matrix6, Rotation3, SMatrix, Vector2, Vector3, Vector6};
use serde::{Deserialize, Serialize};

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
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            max_iterations: 25,
            loss_scale_deg: 0.22,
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

/// Residual value of a correspondence that cannot be linearised: the loss at
/// a residual of one radian, with zero weight.
const BEHIND_PENALTY: f64 = 1.0;

fn robust_cost(pose: &Pose, bearings: &[Vector3<f64>], points: &[Vector3<f64>], c2: f64) -> f64 {
    bearings
        .iter()
        .zip(points)
        .map(|(y, x)| {
            let p = pose.transform_point(x);
            let n = p.norm();
            if !(n > 0.0) || p.dot(y) <= 0.0 {
                return cauchy(BEHIND_PENALTY, c2).0;
            }
            let s = y.cross(&(p / n)).norm_squared();
            cauchy(s, c2).0
        })
        .sum()
}

/// Refines `initial` on the given correspondences (typically the inliers).
pub fn refine_pose(
    initial: &Pose,
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
    options: &RefineOptions,
) -> Refined {
    let c = options.loss_scale_deg.to_radians().max(1e-9);
    let c2 = c * c;
    let bases: Vec<_> = bearings.iter().map(tangent_basis).collect();
    let mut pose = *initial;
    let mut cost = robust_cost(&pose, bearings, points, c2);
    let mut lambda = 1e-4;
    let mut iterations = 0;

    let normal_equations = |pose: &Pose| {
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let mut wsq = 0.0;
        for ((y, basis), x) in bearings.iter().zip(&bases).zip(points) {
            if let Some((r, j)) = residual_and_jacobian(pose, y, basis, x) {
                let (_, w) = cauchy(r.norm_squared(), c2);
                h += j.transpose() * j * w;
                g += j.transpose() * r * w;
                wsq += w * r.norm_squared();
            }
        }
        (h, g, wsq)
    };

    let (mut h, mut g, mut wsq) = normal_equations(&pose);
    while iterations < options.max_iterations {
        iterations += 1;
        let mut damped = h;
        for k in 0..6 {
            damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
        }
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let delta = -chol.solve(&g);
        if !delta.iter().all(|v| v.is_finite()) {
            break;
        }
        let candidate = apply_update(&pose, &delta);
        let candidate_cost = robust_cost(&candidate, bearings, points, c2);
        if candidate_cost < cost {
            let gain = cost - candidate_cost;
            pose = candidate;
            cost = candidate_cost;
            lambda = (lambda * 0.1).max(1e-12);
            (h, g, wsq) = normal_equations(&pose);
            if gain <= 1e-12 * cost.max(f64::MIN_POSITIVE) || delta.norm() < 1e-12 {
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
        cost,
        hessian: h,
        weighted_sq_sum: wsq,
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
