//! EPnP generalised to bearing vectors (Lepetit, Moreno-Noguer & Fua 2009).
//!
//! Each world point is written in barycentric coordinates of four control
//! points, `X_i = Σ_j α_ij C_j`. In the camera frame the same weights hold, and
//! the constraint "`Σ_j α_ij C_j^c` is parallel to the bearing `y_i`" is the
//! cross product `[y_i]_× Σ_j α_ij C_j^c = 0`: three (rank-two) linear
//! equations per point that hold for points anywhere on the sphere, behind
//! the camera too. With unit bearings, `[y]_×ᵀ[y]_× = I - y yᵀ`, so the
//! 12x12 normal matrix is accumulated directly as
//! `Σ_i (α_i α_iᵀ) ⊗ (I - y_i y_iᵀ)`, in `O(N)` with no `3N x 12` matrix.
//!
//! The solution lies in the span of the eigenvectors of the smallest
//! eigenvalues; the scale and the combination come from the preserved
//! distances between control points (the paper's N = 1, 2, 3 cases, each
//! polished by Gauss-Newton on four betas). The case with the smallest
//! angular error wins, and the pose comes from aligning the camera-frame
//! points with the world points. Depths must be positive: the sign of the
//! null vector is chosen so that most points lie along their bearings.
//!
//! Coplanar points (a cuboid's face, a wall, the ground) take the paper's
//! planar case (sec. 3.4): three control points in the plane and a 9-column
//! system of the same form. Thin, nearly planar scenes run both cases and
//! keep the better fit. Only collinear or coincident points are degenerate.

use nalgebra::{
    DMatrix, DVector, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3, Vector4, Vector6,
};

use crate::error::GeometryError;
use crate::rigid::{MAX_DECOMPOSITION_ITERATIONS, Pose, nearest_rotation};

type Vector12 = SVector<f64, 12>;
type Matrix6x10 = SMatrix<f64, 6, 10>;
type Vector9 = SVector<f64, 9>;

/// Minimum number of correspondences.
pub const EPNP_MIN_POINTS: usize = 4;

/// Gauss-Newton iterations on the betas.
const BETA_ITERATIONS: usize = 25;

/// Ratio of the smallest to the largest principal spread (variance) below
/// which the points are taken as exactly coplanar (rounding only): EPnP's four
/// control points then do not span space, and only the planar case runs.
const PLANAR_RATIO: f64 = 1e-12;

/// Below this ratio (a thin scene) both the general and the planar case run
/// and the better fit (mean angular error) wins: the general case loses
/// precision as the scene flattens, the planar one is exact on the plane.
const THIN_RATIO: f64 = 1e-4;

/// Ratio of the second to the largest principal spread below which the
/// points are collinear (no pose is defined).
const COLLINEAR_RATIO: f64 = 1e-12;

/// The eigen-decomposition of a symmetric matrix, `None` when its entries
/// are not finite or it does not converge (a macro: nalgebra's bounds on the
/// dimension do not name a const generic).
macro_rules! eigen {
    ($m:expr) => {{
        let m = $m;
        if m.iter().all(|v| v.is_finite()) {
            SymmetricEigen::try_new(m, f64::EPSILON, MAX_DECOMPOSITION_ITERATIONS)
        } else {
            None
        }
    }};
}

/// Solves the absolute pose from 4 or more bearing/point pairs.
///
/// Bearings must be unit vectors. Returns the pose with the smallest mean
/// angular error among EPnP's candidate solutions.
pub fn epnp(bearings: &[Vector3<f64>], points: &[Vector3<f64>]) -> Result<Pose, GeometryError> {
    crate::error::check_same_len("bearings", bearings.len(), "points", points.len())?;
    let n = points.len();
    if n < EPNP_MIN_POINTS {
        return Err(GeometryError::InsufficientCorrespondences {
            required: EPNP_MIN_POINTS,
            actual: n,
        });
    }

    // Control points: the centroid and the principal axes.
    let centroid = points.iter().sum::<Vector3<f64>>() / n as f64;
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = p - centroid;
        scatter += d * d.transpose();
    }
    let Some(eig) = eigen!(scatter / n as f64) else {
        return Err(GeometryError::Degenerate {
            reason: "the points' spread cannot be decomposed: coordinates not finite or too large \
                     (shift them towards the origin)",
        });
    };
    // Principal axes, largest spread first.
    let mut axes = [0usize, 1, 2];
    axes.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let spreads = axes.map(|k| eig.eigenvalues[k].max(0.0));
    let directions = axes.map(|k| eig.eigenvectors.column(k).into_owned());
    let largest = spreads[0];
    if !(largest > 0.0) || !largest.is_finite() {
        return Err(GeometryError::Degenerate {
            reason: "all points coincide",
        });
    }
    if spreads[1] <= COLLINEAR_RATIO * largest {
        return Err(GeometryError::Degenerate {
            reason: "all points are collinear; EPnP needs points spanning a plane",
        });
    }

    let mut best: Option<(f64, Pose)> = None;
    let mut keep = |pose: Pose| {
        let error = mean_angular_error(&pose, bearings, points);
        if error.is_finite() && best.as_ref().is_none_or(|(e, _)| error < *e) {
            best = Some((error, pose));
        }
    };
    if spreads[2] > PLANAR_RATIO * largest {
        general(&centroid, &spreads, &directions, bearings, points)
            .into_iter()
            .for_each(&mut keep);
    }
    if spreads[2] <= THIN_RATIO * largest {
        planar(&centroid, &spreads, &directions, bearings, points)
            .into_iter()
            .for_each(&mut keep);
    }
    // With exactly four points the 4-dimensional null space leaves the beta
    // equations with local minima that Gauss-Newton does not always escape
    // (about one random configuration in ten). P3P on three of the points,
    // disambiguated by the fourth, has no such failure: keep whichever fits best.
    if n == EPNP_MIN_POINTS {
        let mut solutions = Vec::with_capacity(4);
        super::p3p::p3p(
            &[bearings[0], bearings[1], bearings[2]],
            &[points[0], points[1], points[2]],
            &mut solutions,
        );
        solutions.into_iter().for_each(&mut keep);
    }
    best.map(|(_, pose)| pose).ok_or(GeometryError::Degenerate {
        reason: "EPnP found no finite solution",
    })
}

/// EPnP's general case: four control points (the centroid and the three
/// principal axes); candidates of the N = 1..4 null-space cases.
fn general(
    centroid: &Vector3<f64>,
    spreads: &[f64; 3],
    directions: &[Vector3<f64>; 3],
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
) -> Vec<Pose> {
    let mut controls = [*centroid; 4];
    for k in 0..3 {
        controls[k + 1] = centroid + directions[k] * spreads[k].sqrt();
    }

    // Barycentric coordinates: X - C0 = [C1-C0 C2-C0 C3-C0] (α1 α2 α3).
    let basis = Matrix3::from_columns(&[
        controls[1] - centroid,
        controls[2] - centroid,
        controls[3] - centroid,
    ]);
    let Some(basis_inv) = basis.try_inverse() else {
        return Vec::new();
    };
    let alphas: Vec<Vector4<f64>> = points
        .iter()
        .map(|p| {
            let a = basis_inv * (p - centroid);
            Vector4::new(1.0 - a.x - a.y - a.z, a.x, a.y, a.z)
        })
        .collect();

    let mtm = normal_matrix::<4, 12>(&alphas, bearings);
    let Some(eig12) = eigen!(mtm) else {
        return Vec::new();
    };
    let mut order: Vec<usize> = (0..12).collect();
    order.sort_by(|&a, &b| eig12.eigenvalues[a].total_cmp(&eig12.eigenvalues[b]));
    // v[0] belongs to the smallest eigenvalue.
    let v: [Vector12; 4] =
        std::array::from_fn(|k| eig12.eigenvectors.column(order[k]).into_owned());

    let l = distance_matrix(&v);
    let rho = control_distances(&controls);
    let weights = Weights::new(&alphas);

    let candidates = [
        betas_one(&l, &rho),
        betas_two(&l, &rho),
        betas_three(&l, &rho),
        betas_four(&l, &rho),
    ];
    candidates
        .into_iter()
        .flatten()
        .filter_map(|betas| {
            let betas = gauss_newton_betas(&l, &rho, betas);
            let x = v[0] * betas[0] + v[1] * betas[1] + v[2] * betas[2] + v[3] * betas[3];
            let controls_cam: [Vector3<f64>; 4] =
                std::array::from_fn(|j| x.fixed_rows::<3>(3 * j).into_owned());
            weights.signed_alignment(&controls, &controls_cam, bearings, points)
        })
        .collect()
}

/// EPnP's planar case (Lepetit et al. 2009, sec. 3.4): three control points,
/// the centroid and the two in-plane principal axes, barycentric weights from
/// the in-plane coordinates, and the 9-column system in the same
/// cross-product form. Candidates of the N = 1, 2, 3 null-space cases, each
/// polished by Gauss-Newton on three betas. Points off the plane (a thin
/// scene) are projected onto it, so their pose is approximate.
fn planar(
    centroid: &Vector3<f64>,
    spreads: &[f64; 3],
    directions: &[Vector3<f64>; 3],
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
) -> Vec<Pose> {
    let s1 = spreads[0].sqrt();
    let s2 = spreads[1].sqrt();
    let controls = [
        *centroid,
        centroid + directions[0] * s1,
        centroid + directions[1] * s2,
    ];
    let alphas: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| {
            let d = p - centroid;
            let (a1, a2) = (d.dot(&directions[0]) / s1, d.dot(&directions[1]) / s2);
            Vector3::new(1.0 - a1 - a2, a1, a2)
        })
        .collect();
    // The alignment is of the points the weights describe: the world points
    // projected onto their plane.
    let weights = Weights::new(&alphas);

    let mtm = normal_matrix::<3, 9>(&alphas, bearings);
    let Some(eig9) = eigen!(mtm) else {
        return Vec::new();
    };
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig9.eigenvalues[a].total_cmp(&eig9.eigenvalues[b]));
    let v: [Vector9; 3] = std::array::from_fn(|k| eig9.eigenvectors.column(order[k]).into_owned());

    // Differences of the null vectors over the three control-point pairs.
    let dv: [[Vector3<f64>; 3]; 3] = std::array::from_fn(|pair| {
        let (a, b) = PLANAR_PAIRS[pair];
        std::array::from_fn(|k| {
            v[k].fixed_rows::<3>(3 * a).into_owned() - v[k].fixed_rows::<3>(3 * b).into_owned()
        })
    });
    let rho: [f64; 3] = PLANAR_PAIRS.map(|(a, b)| (controls[a] - controls[b]).norm_squared());
    // dots[p][j][k] = Δv_j · Δv_k over pair p.
    let dots: [[[f64; 3]; 3]; 3] = std::array::from_fn(|p| {
        std::array::from_fn(|j| std::array::from_fn(|k| dv[p][j].dot(&dv[p][k])))
    });

    let mut candidates: Vec<Vector3<f64>> = Vec::with_capacity(3);
    // N = 1: β1² dots[p][0][0] = ρ_p in least squares.
    let (num, den) = (0..3).fold((0.0, 0.0), |(num, den), p| {
        (
            num + dots[p][0][0] * rho[p],
            den + dots[p][0][0] * dots[p][0][0],
        )
    });
    if den > 0.0 && num > 0.0 {
        candidates.push(Vector3::new((num / den).sqrt(), 0.0, 0.0));
    }
    // N = 2: (b11, b12, b22), three equations in three unknowns.
    let a2 = Matrix3::from_fn(|p, c| match c {
        0 => dots[p][0][0],
        1 => 2.0 * dots[p][0][1],
        _ => dots[p][1][1],
    });
    let rho_v = Vector3::from(rho);
    if let Some(b) = a2.try_inverse().map(|inv| inv * rho_v)
        && b.iter().all(|x| x.is_finite())
        && (b[0] > 0.0 || b[2] > 0.0)
    {
        candidates.push(Vector3::new(
            b[0].abs().sqrt(),
            b[2].abs().sqrt() * b[1].signum(),
            0.0,
        ));
    }
    // N = 3, linearised as EPnP's first approximation: (b11, b12, b13), β1 dominant.
    let a3 = Matrix3::from_fn(|p, c| match c {
        0 => dots[p][0][0],
        1 => 2.0 * dots[p][0][1],
        _ => 2.0 * dots[p][0][2],
    });
    if let Some(b) = a3.try_inverse().map(|inv| inv * rho_v)
        && b.iter().all(|x| x.is_finite())
        && b[0] != 0.0
    {
        let (b1, sign) = if b[0] < 0.0 {
            ((-b[0]).sqrt(), -1.0)
        } else {
            (b[0].sqrt(), 1.0)
        };
        candidates.push(Vector3::new(b1, sign * b[1] / b1, sign * b[2] / b1));
    }

    candidates
        .into_iter()
        .filter_map(|betas| {
            let betas = gauss_newton_planar(&dv, &rho, betas);
            let x = v[0] * betas[0] + v[1] * betas[1] + v[2] * betas[2];
            let controls_cam: [Vector3<f64>; 3] =
                std::array::from_fn(|j| x.fixed_rows::<3>(3 * j).into_owned());
            weights.signed_alignment(&controls, &controls_cam, bearings, points)
        })
        .collect()
}

/// Gauss-Newton on three betas: `Σ_pairs (|Σ_k β_k Δv_k|² - ρ)²`.
fn gauss_newton_planar(
    dv: &[[Vector3<f64>; 3]; 3],
    rho: &[f64; 3],
    mut betas: Vector3<f64>,
) -> Vector3<f64> {
    for _ in 0..BETA_ITERATIONS {
        let mut residual = Vector3::zeros();
        let mut jac = Matrix3::zeros();
        for p in 0..3 {
            let d = dv[p][0] * betas[0] + dv[p][1] * betas[1] + dv[p][2] * betas[2];
            residual[p] = d.norm_squared() - rho[p];
            for k in 0..3 {
                jac[(p, k)] = 2.0 * d.dot(&dv[p][k]);
            }
        }
        if !gauss_newton_step(&jac, &residual, &mut betas) {
            break;
        }
    }
    betas
}

/// Pairs of the planar case's three control points.
const PLANAR_PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

/// Pairs of control points, in the order of the rows of `L` and `rho`.
const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];

/// The 6x10 matrix mapping the beta products
/// `(b11, b12, b22, b13, b23, b33, b14, b24, b34, b44)` to squared control-point distances.
fn distance_matrix(v: &[Vector12; 4]) -> Matrix6x10 {
    let mut l = Matrix6x10::zeros();
    for (row, &(a, b)) in PAIRS.iter().enumerate() {
        let dv: [Vector3<f64>; 4] = std::array::from_fn(|k| {
            v[k].fixed_rows::<3>(3 * a).into_owned() - v[k].fixed_rows::<3>(3 * b).into_owned()
        });
        let entries = [
            dv[0].dot(&dv[0]),
            2.0 * dv[0].dot(&dv[1]),
            dv[1].dot(&dv[1]),
            2.0 * dv[0].dot(&dv[2]),
            2.0 * dv[1].dot(&dv[2]),
            dv[2].dot(&dv[2]),
            2.0 * dv[0].dot(&dv[3]),
            2.0 * dv[1].dot(&dv[3]),
            2.0 * dv[2].dot(&dv[3]),
            dv[3].dot(&dv[3]),
        ];
        for (col, e) in entries.into_iter().enumerate() {
            l[(row, col)] = e;
        }
    }
    l
}

/// Squared distances between the world control points.
fn control_distances(controls: &[Vector3<f64>; 4]) -> Vector6<f64> {
    Vector6::from_iterator(
        PAIRS
            .iter()
            .map(|&(a, b)| (controls[a] - controls[b]).norm_squared()),
    )
}

/// N = 1: only the null vector of the smallest eigenvalue, scaled.
fn betas_one(l: &Matrix6x10, rho: &Vector6<f64>) -> Option<Vector4<f64>> {
    // L[:, b11] β1² = ρ in least squares.
    let col = l.column(0);
    let denom = col.norm_squared();
    if denom <= 0.0 {
        return None;
    }
    let b11 = col.dot(rho) / denom;
    (b11 > 0.0).then(|| Vector4::new(b11.sqrt(), 0.0, 0.0, 0.0))
}

/// N = 2: two null vectors, from (b11, b12, b22).
fn betas_two(l: &Matrix6x10, rho: &Vector6<f64>) -> Option<Vector4<f64>> {
    let a = DMatrix::from_fn(6, 3, |r, c| l[(r, c)]);
    let b = least_squares(&a, rho)?;
    let (b11, b12, b22) = (b[0], b[1], b[2]);
    if b11 <= 0.0 && b22 <= 0.0 {
        return None;
    }
    let (b11, b22) = (b11.abs(), b22.abs());
    let beta1 = b11.sqrt();
    let beta2 = b22.sqrt() * b12.signum();
    Some(Vector4::new(beta1, beta2, 0.0, 0.0))
}

/// N = 3: three null vectors, from (b11, b12, b22, b13, b23, b33).
fn betas_three(l: &Matrix6x10, rho: &Vector6<f64>) -> Option<Vector4<f64>> {
    let a = DMatrix::from_fn(6, 6, |r, c| l[(r, c)]);
    let b = least_squares(&a, rho)?;
    let b11 = b[0].abs();
    let beta1 = b11.sqrt();
    if beta1 == 0.0 {
        return None;
    }
    let beta2 = b[2].abs().sqrt() * b[1].signum();
    let beta3 = b[3] / beta1;
    Some(Vector4::new(beta1, beta2, beta3, 0.0))
}

/// N = 4 (EPnP's first approximation): from (b11, b12, b13, b14), assuming β1 dominates.
fn betas_four(l: &Matrix6x10, rho: &Vector6<f64>) -> Option<Vector4<f64>> {
    let cols = [0usize, 1, 3, 6];
    let a = DMatrix::from_fn(6, 4, |r, c| l[(r, cols[c])]);
    let b = least_squares(&a, rho)?;
    let (b1, sign) = if b[0] < 0.0 {
        ((-b[0]).sqrt(), -1.0)
    } else {
        (b[0].sqrt(), 1.0)
    };
    if b1 == 0.0 {
        return None;
    }
    Some(Vector4::new(
        b1,
        sign * b[1] / b1,
        sign * b[2] / b1,
        sign * b[3] / b1,
    ))
}

/// Least squares `argmin |A x - b|` through the SVD (tiny, so dynamic sizes are fine).
fn least_squares(a: &DMatrix<f64>, b: &Vector6<f64>) -> Option<DVector<f64>> {
    if !(a.iter().all(|v| v.is_finite()) && b.iter().all(|v| v.is_finite())) {
        return None;
    }
    let svd = a
        .clone()
        .try_svd(true, true, f64::EPSILON, MAX_DECOMPOSITION_ITERATIONS)?;
    let rhs = DVector::from_column_slice(b.as_slice());
    let x = svd.solve(&rhs, 1e-12).ok()?;
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Gauss-Newton on the four betas: `Σ_pairs (|Σ_k β_k Δv_k|² - ρ)²`.
fn gauss_newton_betas(l: &Matrix6x10, rho: &Vector6<f64>, mut betas: Vector4<f64>) -> Vector4<f64> {
    for _ in 0..BETA_ITERATIONS {
        let [b1, b2, b3, b4] = [betas[0], betas[1], betas[2], betas[3]];
        let products = SVector::<f64, 10>::from([
            b1 * b1,
            b1 * b2,
            b2 * b2,
            b1 * b3,
            b2 * b3,
            b3 * b3,
            b1 * b4,
            b2 * b4,
            b3 * b4,
            b4 * b4,
        ]);
        let residual = l * products - rho;
        let mut jac = SMatrix::<f64, 6, 4>::zeros();
        for row in 0..6 {
            let r = l.row(row);
            jac[(row, 0)] = 2.0 * r[0] * b1 + r[1] * b2 + r[3] * b3 + r[6] * b4;
            jac[(row, 1)] = r[1] * b1 + 2.0 * r[2] * b2 + r[4] * b3 + r[7] * b4;
            jac[(row, 2)] = r[3] * b1 + r[4] * b2 + 2.0 * r[5] * b3 + r[8] * b4;
            jac[(row, 3)] = r[6] * b1 + r[7] * b2 + r[8] * b3 + 2.0 * r[9] * b4;
        }
        if !gauss_newton_step(&jac, &residual, &mut betas) {
            break;
        }
    }
    betas
}

/// The second moments of the barycentric weights, `G = Σ α αᵀ` and their
/// mean: with them the least-squares alignment of all points, `Σ α_i C_j`
/// in both frames, costs O(1) per candidate instead of O(N).
struct Weights<const K: usize> {
    /// `Σ_i α_i α_iᵀ - N ᾱ ᾱᵀ` (the centred second moments).
    centred: SMatrix<f64, K, K>,
    /// `ᾱ`.
    mean: SVector<f64, K>,
}

impl<const K: usize> Weights<K> {
    fn new(alphas: &[SVector<f64, K>]) -> Self {
        let n = alphas.len() as f64;
        let mut second = SMatrix::<f64, K, K>::zeros();
        let mut sum = SVector::<f64, K>::zeros();
        for a in alphas {
            second += a * a.transpose();
            sum += a;
        }
        let mean = sum / n;
        Self {
            centred: second - mean * mean.transpose() * n,
            mean,
        }
    }

    /// The rigid transform (no scale) taking the points `Σ α_i C^w` to
    /// `Σ α_i C^c` in least squares (Kabsch), from the control points only.
    fn align(&self, world: &[Vector3<f64>; K], camera: &[Vector3<f64>; K]) -> Option<Pose> {
        let mut cov = Matrix3::zeros();
        for (j, c) in camera.iter().enumerate() {
            for (k, w) in world.iter().enumerate() {
                cov += c * w.transpose() * self.centred[(j, k)];
            }
        }
        if !cov.iter().all(|v| v.is_finite()) {
            return None;
        }
        let cc: Vector3<f64> = (0..K).map(|j| camera[j] * self.mean[j]).sum();
        let cw: Vector3<f64> = (0..K).map(|j| world[j] * self.mean[j]).sum();
        let r = nearest_rotation(&cov);
        let pose = Pose::new(r, cc - r * cw);
        pose.is_finite().then_some(pose)
    }

    /// The pose from camera-frame control points or their negation, whichever
    /// puts the points along their bearings (scored on `points`). The
    /// null-space solution is defined up to sign, and with few points both
    /// signs can put some points behind, so both are aligned.
    fn signed_alignment(
        &self,
        world: &[Vector3<f64>; K],
        camera: &[Vector3<f64>; K],
        bearings: &[Vector3<f64>],
        points: &[Vector3<f64>],
    ) -> Option<Pose> {
        let flipped = camera.map(|c| -c);
        [camera, &flipped]
            .into_iter()
            .filter_map(|cam| self.align(world, cam))
            .map(|pose| (mean_angular_error(&pose, bearings, points), pose))
            .filter(|(e, _)| e.is_finite())
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, pose)| pose)
    }
}

/// Points over which candidate poses are compared at most.
const SELECTION_MAX_POINTS: usize = 256;

/// The criterion candidate poses are compared by: the mean of `1 - cos` of
/// the angle between bearings and transformed points (monotone in the angle,
/// `π` for a point behind its bearing counts most), over at most
/// [`SELECTION_MAX_POINTS`] evenly strided points, so that a large fit's
/// candidates cost no more to compare than a small one's.
fn mean_angular_error(pose: &Pose, bearings: &[Vector3<f64>], points: &[Vector3<f64>]) -> f64 {
    let step = bearings.len().div_ceil(SELECTION_MAX_POINTS).max(1);
    let (sum, count) =
        bearings
            .iter()
            .zip(points)
            .step_by(step)
            .fold((0.0, 0usize), |(sum, count), (y, p)| {
                let q = pose.transform_point(p);
                let norm = q.norm();
                let cos = if norm > 0.0 { y.dot(&q) / norm } else { -1.0 };
                (sum + (1.0 - cos), count + 1)
            });
    sum / count as f64
}

/// The normal matrix `Σ (α αᵀ) ⊗ (I - y yᵀ)` of the projection equations
/// `[y]_× Σ α_j C_j = 0` for `C` control points (`D = 3 C` unknowns),
/// accumulated in `O(N)`.
fn normal_matrix<const C: usize, const D: usize>(
    alphas: &[SVector<f64, C>],
    bearings: &[Vector3<f64>],
) -> SMatrix<f64, D, D> {
    debug_assert_eq!(D, 3 * C);
    let mut mtm = SMatrix::<f64, D, D>::zeros();
    for (alpha, y) in alphas.iter().zip(bearings) {
        let projector = Matrix3::identity() - y * y.transpose();
        for j in 0..C {
            for k in j..C {
                let block = projector * (alpha[j] * alpha[k]);
                let mut view = mtm.fixed_view_mut::<3, 3>(3 * j, 3 * k);
                view += block;
            }
        }
    }
    for j in 0..C {
        for k in 0..j {
            let block = mtm.fixed_view::<3, 3>(3 * k, 3 * j).transpose();
            mtm.fixed_view_mut::<3, 3>(3 * j, 3 * k).copy_from(&block);
        }
    }
    mtm
}

/// One Gauss-Newton step on the betas, `β ← β - (JᵀJ)⁻¹ Jᵀ r`. Returns
/// whether to go on: `false` when the normal matrix is singular, the step
/// is not finite (β is then left as it was) or it has converged.
fn gauss_newton_step<const R: usize, const K: usize>(
    jac: &SMatrix<f64, R, K>,
    residual: &SVector<f64, R>,
    betas: &mut SVector<f64, K>,
) -> bool {
    let jtj = jac.transpose() * jac;
    let jtr = jac.transpose() * residual;
    let Some(step) = jtj.cholesky().map(|c| c.solve(&jtr)) else {
        return false;
    };
    let next = *betas - step;
    if !next.iter().all(|v| v.is_finite()) {
        return false;
    }
    *betas = next;
    step.norm() > 1e-13 * betas.norm()
}
