//! P3P on bearing vectors: Lambda Twist (Persson & Nordberg, ECCV 2018).
//!
//! Given three unit bearings `y_i` and world points `X_i`, finds every
//! `(R, t)` with `λ_i y_i = R X_i + t` and `λ_i > 0`. Because the depths are
//! along unit bearings, points behind a pinhole image plane (anywhere on the
//! sphere) are handled like any other. Up to four solutions.
//!
//! The method: the three law-of-cosines constraints
//! `λ_i² + λ_j² - 2 b_ij λ_i λ_j = a_ij` are two homogeneous conics `D1`, `D2`
//! after eliminating the scale; a root `γ` of the cubic `det(D1 + γ D2) = 0`
//! makes `D0 = D1 + γ D2` degenerate, which factors into two lines through
//! the origin; each line with one constraint is a quadratic in the ratio of
//! two depths. Depths are then polished by Gauss-Newton and the pose follows
//! from the three camera-frame points by a closed-form alignment.

use nalgebra::{Matrix3, Vector3};

use crate::rigid::Pose;

/// Gauss-Newton steps that polish the depths on the three constraints.
const REFINE_ITERATIONS: usize = 5;
/// Discriminants down to this negative value are treated as a double root.
const DOUBLE_ROOT_TOLERANCE: f64 = 1e-12;

/// Solves P3P. Appends each solution to `out` and returns how many it added.
///
/// `bearings` need not be normalised. Degenerate input (coincident or
/// collinear points, parallel bearings) yields no or few solutions; it never
/// panics.
#[allow(
    clippy::too_many_lines,
    reason = "Persson and Nordberg's Lambda Twist as one function, step for step with the paper (as PoseLib writes it)"
)]
pub fn p3p(bearings: &[Vector3<f64>; 3], points: &[Vector3<f64>; 3], out: &mut Vec<Pose>) -> usize {
    let start = out.len();
    let y = [
        bearings[0].normalize(),
        bearings[1].normalize(),
        bearings[2].normalize(),
    ];
    let x = points;

    let d12 = x[0] - x[1];
    let d13 = x[0] - x[2];
    let d23 = x[1] - x[2];
    let a12 = d12.norm_squared();
    let a13 = d13.norm_squared();
    let a23 = d23.norm_squared();
    let b12 = y[0].dot(&y[1]);
    let b13 = y[0].dot(&y[2]);
    let b23 = y[1].dot(&y[2]);

    // The world triangle as a basis; it must span space (non-collinear).
    let world_basis = Matrix3::from_columns(&[d12, d13, d12.cross(&d13)]);
    let Some(world_basis_inv) = world_basis.try_inverse() else {
        return 0;
    };

    // The two conics (symmetric 3x3) of the paper, scaled to avoid divisions.
    let d1 = Matrix3::new(
        a23,
        -a23 * b12,
        0.0,
        -a23 * b12,
        a23 - a12,
        a12 * b23,
        0.0,
        a12 * b23,
        -a12,
    );
    let d2 = Matrix3::new(
        a23,
        0.0,
        -a23 * b13,
        0.0,
        -a13,
        a13 * b23,
        -a23 * b13,
        a13 * b23,
        a23 - a13,
    );

    // det(D1 + γ D2) = c3 γ³ + c2 γ² + c1 γ + c0, via the adjugates.
    let adj1 = adjugate_columns(&d1);
    let adj2 = adjugate_columns(&d2);
    let c3 = d2.column(0).dot(&adj2.column(0));
    let c2 = d1.component_mul(&adj2).sum();
    let c1 = d2.component_mul(&adj1).sum();
    let c0 = d1.column(0).dot(&adj1.column(0));
    if !c3.is_normal() {
        return 0;
    }
    let Some(gamma) = one_real_cubic_root(c2 / c3, c1 / c3, c0 / c3) else {
        return 0;
    };

    let d0 = d1 + d2 * gamma;
    let Some((e, sig1, sig2)) = eigen_with_known_zero(&d0) else {
        return 0;
    };
    let ratio = -sig2 / sig1;
    if !(ratio >= 0.0) {
        return 0;
    }
    let s_abs = ratio.sqrt();

    for s in [s_abs, -s_abs] {
        // The line [u1 u2 u3]·λ = 0.
        let u1 = e[(0, 0)] - s * e[(0, 1)];
        let u2 = e[(1, 0)] - s * e[(1, 1)];
        let u3 = e[(2, 0)] - s * e[(2, 1)];
        // Solve for whichever of λ1, λ2 has the larger coefficient.
        if u1.abs() >= u2.abs() {
            if u1 == 0.0 {
                continue;
            }
            // λ1 = w0 λ2 + w1 λ3, then the (2,3) constraint in τ = λ3/λ2.
            let w0 = -u2 / u1;
            let w1 = -u3 / u1;
            let a = (a13 - a12) * w1 * w1 + 2.0 * a12 * b13 * w1 - a12;
            let b = -2.0 * a13 * b12 * w1 + 2.0 * a12 * b13 * w0 - 2.0 * w0 * w1 * (a12 - a13);
            let c = (a13 - a12) * w0 * w0 - 2.0 * a13 * b12 * w0 + a13;
            for tau in positive_quadratic_roots(a, b, c) {
                let l2 = (a23 / (tau * (tau - 2.0 * b23) + 1.0)).sqrt();
                let l3 = tau * l2;
                let l1 = w0 * l2 + w1 * l3;
                if l1 > 0.0 && l2.is_finite() {
                    push_pose(
                        &y,
                        x,
                        [l1, l2, l3],
                        [a12, a13, a23, b12, b13, b23],
                        &world_basis_inv,
                        out,
                    );
                }
            }
        } else {
            // λ2 = w0 λ1 + w1 λ3, then the (1,3) constraint in τ = λ3/λ1.
            let w0 = -u1 / u2;
            let w1 = -u3 / u2;
            let a = -a13 * w1 * w1 + 2.0 * a13 * b23 * w1 - a13 + a23;
            let b = 2.0 * a13 * b23 * w0 - 2.0 * a23 * b13 - 2.0 * a13 * w0 * w1;
            let c = -a13 * w0 * w0 + a23;
            for tau in positive_quadratic_roots(a, b, c) {
                let l1 = (a13 / (tau * (tau - 2.0 * b13) + 1.0)).sqrt();
                let l3 = tau * l1;
                let l2 = w0 * l1 + w1 * l3;
                if l2 > 0.0 && l1.is_finite() {
                    push_pose(
                        &y,
                        x,
                        [l1, l2, l3],
                        [a12, a13, a23, b12, b13, b23],
                        &world_basis_inv,
                        out,
                    );
                }
            }
        }
    }
    out.len() - start
}

/// Polishes the depths, builds the pose and appends it when finite.
fn push_pose(
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
    lambda: [f64; 3],
    coefficients: [f64; 6],
    world_basis_inv: &Matrix3<f64>,
    out: &mut Vec<Pose>,
) {
    let [l1, l2, l3] = refine_depths(lambda, coefficients);
    let v1 = y[0] * l1 - y[1] * l2;
    let v2 = y[0] * l1 - y[2] * l3;
    let camera_basis = Matrix3::from_columns(&[v1, v2, v1.cross(&v2)]);
    let r = camera_basis * world_basis_inv;
    let t = y[0] * l1 - r * x[0];
    let pose = Pose::from_matrix(&r, t);
    if pose.is_finite() {
        out.push(pose);
    }
}

/// Gauss-Newton on the three law-of-cosines residuals.
fn refine_depths(lambda: [f64; 3], [a12, a13, a23, b12, b13, b23]: [f64; 6]) -> [f64; 3] {
    let [mut l1, mut l2, mut l3] = lambda;
    for _ in 0..REFINE_ITERATIONS {
        let r1 = l1 * l1 - 2.0 * l1 * l2 * b12 + l2 * l2 - a12;
        let r2 = l1 * l1 - 2.0 * l1 * l3 * b13 + l3 * l3 - a13;
        let r3 = l2 * l2 - 2.0 * l2 * l3 * b23 + l3 * l3 - a23;
        if r1.abs() + r2.abs() + r3.abs() < 1e-14 * (a12 + a13 + a23) {
            break;
        }
        let j = Matrix3::new(
            2.0 * (l1 - b12 * l2),
            2.0 * (l2 - b12 * l1),
            0.0,
            2.0 * (l1 - b13 * l3),
            0.0,
            2.0 * (l3 - b13 * l1),
            0.0,
            2.0 * (l2 - b23 * l3),
            2.0 * (l3 - b23 * l2),
        );
        let Some(j_inv) = j.try_inverse() else {
            break;
        };
        let step = j_inv * Vector3::new(r1, r2, r3);
        let next = Vector3::new(l1, l2, l3) - step;
        if !next.iter().all(|v| v.is_finite()) {
            break;
        }
        (l1, l2, l3) = (next.x, next.y, next.z);
    }
    [l1, l2, l3]
}

/// Columns of the adjugate (transposed cofactor matrix) of a symmetric matrix.
fn adjugate_columns(m: &Matrix3<f64>) -> Matrix3<f64> {
    let c0 = m.column(0).into_owned();
    let c1 = m.column(1).into_owned();
    let c2 = m.column(2).into_owned();
    Matrix3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)])
}

/// One real root of `γ³ + c2 γ² + c1 γ + c0`, polished by Newton steps.
fn one_real_cubic_root(c2: f64, c1: f64, c0: f64) -> Option<f64> {
    // Depressed cubic t³ + p t + q with γ = t - c2/3.
    let p = c1 - c2 * c2 / 3.0;
    let q = (2.0 * c2 * c2 * c2 - 9.0 * c2 * c1) / 27.0 + c0;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let mut gamma = if disc > 0.0 {
        let sq = disc.sqrt();
        (-q / 2.0 + sq).cbrt() + (-q / 2.0 - sq).cbrt() - c2 / 3.0
    } else if p < 0.0 {
        let arg = (3.0 * q / (2.0 * p) * (-3.0 / p).sqrt()).clamp(-1.0, 1.0);
        2.0 * (-p / 3.0).sqrt() * (arg.acos() / 3.0).cos() - c2 / 3.0
    } else {
        // p == 0 and q == 0: a triple root.
        -c2 / 3.0
    };
    for _ in 0..2 {
        let f = ((gamma + c2) * gamma + c1) * gamma + c0;
        let df = (3.0 * gamma + 2.0 * c2) * gamma + c1;
        if df == 0.0 {
            break;
        }
        let next = gamma - f / df;
        if !next.is_finite() {
            break;
        }
        gamma = next;
    }
    gamma.is_finite().then_some(gamma)
}

/// Eigen-decomposition of a symmetric 3x3 matrix known to have one zero
/// eigenvalue: the two other eigenvalues (largest magnitude first) and their
/// eigenvectors as the first two columns.
fn eigen_with_known_zero(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, f64, f64)> {
    // Characteristic polynomial σ² + p1 σ + p0 after dividing out σ = 0.
    let p1 = -m.trace();
    let p0 = -m[(0, 1)] * m[(0, 1)] - m[(0, 2)] * m[(0, 2)] - m[(1, 2)] * m[(1, 2)]
        + m[(0, 0)] * (m[(1, 1)] + m[(2, 2)])
        + m[(1, 1)] * m[(2, 2)];
    let disc = (p1 * p1 / 4.0 - p0).max(0.0).sqrt();
    let mut sig1 = -p1 / 2.0 + disc;
    let mut sig2 = -p1 / 2.0 - disc;
    if sig1.abs() < sig2.abs() {
        std::mem::swap(&mut sig1, &mut sig2);
    }
    let vector_for = |sig: f64| -> Option<Vector3<f64>> {
        let c = sig * sig + m[(0, 0)] * m[(1, 1)]
            - sig * (m[(0, 0)] + m[(1, 1)])
            - m[(0, 1)] * m[(0, 1)];
        if c == 0.0 {
            return None;
        }
        let a1 = (sig * m[(0, 2)] + m[(0, 1)] * m[(1, 2)] - m[(0, 2)] * m[(1, 1)]) / c;
        let a2 = (sig * m[(1, 2)] + m[(0, 1)] * m[(0, 2)] - m[(0, 0)] * m[(1, 2)]) / c;
        let v = Vector3::new(a1, a2, 1.0);
        let n = v.norm();
        (n.is_finite()).then(|| v / n)
    };
    let e1 = vector_for(sig1)?;
    let e2 = vector_for(sig2)?;
    if sig1 == 0.0 {
        return None;
    }
    Some((
        Matrix3::from_columns(&[e1, e2, Vector3::zeros()]),
        sig1,
        sig2,
    ))
}

/// Positive real roots of `a τ² + b τ + c`, computed stably.
fn positive_quadratic_roots(a: f64, b: f64, c: f64) -> impl Iterator<Item = f64> {
    let mut roots = [f64::NAN; 2];
    let disc = b * b - 4.0 * a * c;
    if disc >= -DOUBLE_ROOT_TOLERANCE && a != 0.0 {
        let sq = disc.max(0.0).sqrt();
        let first = if b > 0.0 {
            2.0 * c / (-b - sq)
        } else {
            2.0 * c / (-b + sq)
        };
        roots[0] = first;
        if disc >= DOUBLE_ROOT_TOLERANCE && first != 0.0 {
            roots[1] = c / (a * first);
        }
    } else if a == 0.0 && b != 0.0 {
        roots[0] = -c / b;
    }
    roots.into_iter().filter(|t| t.is_finite() && *t > 0.0)
}
