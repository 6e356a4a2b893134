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
use crate::scratch::{self, Pooled, Scratch};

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

/// Cauchy loss value and IRLS weight for a squared residual `s` (the
/// reference the lane loops of [`linearise`] are tested against).
#[cfg(test)]
fn cauchy(s: f64, c2: f64) -> (f64, f64) {
    (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
}

/// Correspondences per block: one AVX2 vector of `f64`. The normal
/// equations are summed lane by lane (lane `k` of every block in one
/// running sum), and the lanes added in a fixed order at the end, so that
/// the loop vectorises and the sums are the same on every path.
const LANES: usize = 4;
/// Blocks between two logarithms of the Cauchy cost. The cost of a datum is
/// `c² ln(1 + s/c²)`; each lane multiplies the `1 + s/c²` of its data and
/// takes one logarithm per `GROUPS` of them, instead of one `ln_1p` per
/// datum (a libm call that does not vectorise: a third of LM's time).
const GROUPS: usize = 8;
/// Bound on one datum's loss factor `1 + s/c²`, so that a product of
/// [`GROUPS`] of them stays finite (`1e38⁸ < f64::MAX`). The angular
/// residual never reaches it (`s <= 1` and `c >= 1e-9` rad give at most
/// `1e18`); a pinhole residual can, only for a point on the camera plane,
/// whose loss then stops growing at `c² ln 1e38`.
const FACTOR_MAX: f64 = 1e38;

/// From this many correspondences on, the normal equations are summed in
/// [`parts`] partial sums that run on rayon and are added in a fixed order,
/// so results do not depend on the thread count. Local optimisation's LM
/// (on 1,024 inliers) is the serial part of a RANSAC run otherwise.
const PARALLEL_MIN: usize = 1024;
/// Partial sums come in multiples of this many, of equal size, so that
/// two, four or eight threads share them evenly (five parts of 2,048 kept
/// one of two threads busy for three while the other waited after two).
const PART_GROUP: usize = 8;
/// The largest partial sum (correspondences), beyond which parts come in
/// more groups.
const MAX_PART: usize = 2048;

/// The number of partial sums for `n` correspondences (`n >= PARALLEL_MIN`).
fn parts(n: usize) -> usize {
    PART_GROUP * n.div_ceil(PART_GROUP * MAX_PART)
}

/// The range of part `k` of `parts` over `n` blocks.
fn part_range(k: usize, parts: usize, n: usize) -> std::ops::Range<usize> {
    k * n / parts..(k + 1) * n / parts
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

/// A residual in one lane of a block, branch-free: whether it can be
/// linearised (`ok`), `(r1, r2)` and their derivatives with respect to the
/// camera-frame point. Where `ok` is false the other values are
/// meaningless (they may be NaN) and are never summed.
type LaneResidual = (bool, f64, f64, [f64; 3], [f64; 3]);

/// [`LANES`] correspondences of a residual model in structure-of-arrays
/// layout: the world points and what the residual needs per datum.
/// Blocks come from a per-thread pool ([`Pooled`]): the refinement of
/// 10,000 correspondences builds 1.9 MB of them each time.
trait Block: Copy + Send + Sync + Pooled {
    /// What the residual needs besides the block (focal lengths, say).
    type Params: Sync;
    /// The world points, lane by lane.
    fn points(&self) -> &[[f64; LANES]; 3];
    /// The world point of lane `k`.
    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[inline(always)]
    fn point(&self, k: usize) -> [f64; 3] {
        let p = self.points();
        [p[0][k], p[1][k], p[2][k]]
    }
    /// The residual of lane `k` at the camera-frame point `p`.
    fn eval(&self, params: &Self::Params, k: usize, p: [f64; 3]) -> LaneResidual;
}

/// Angular residuals in the tangent plane of each bearing: the point, the
/// bearing `y` and its tangent basis `(e1, e2)`.
#[derive(Debug, Clone, Copy, Default)]
struct Tangent {
    p: [[f64; LANES]; 3],
    y: [[f64; LANES]; 3],
    e1: [[f64; LANES]; 3],
    e2: [[f64; LANES]; 3],
}

crate::scratch::pooled!(Tangent => TANGENT_POOL, Plane => PLANE_POOL);

impl Block for Tangent {
    type Params = ();

    fn points(&self) -> &[[f64; LANES]; 3] {
        &self.p
    }

    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[inline(always)]
    fn eval(&self, (): &(), k: usize, p: [f64; 3]) -> LaneResidual {
        let y = [self.y[0][k], self.y[1][k], self.y[2][k]];
        let e1 = [self.e1[0][k], self.e1[1][k], self.e1[2][k]];
        let e2 = [self.e2[0][k], self.e2[1][k], self.e2[2][k]];
        let norm = dot(p, p).sqrt();
        #[allow(
            clippy::needless_bitwise_bool,
            reason = "`&` evaluates both sides: no branch in the vectorised loop"
        )]
        let ok = (norm > 0.0) & (dot(p, y) > 0.0);
        let inv = 1.0 / norm;
        let h = [p[0] * inv, p[1] * inv, p[2] * inv];
        let r1 = dot(e1, h);
        let r2 = dot(e2, h);
        // d r_k / d p = (e_k - r_k p̂) / |p|.
        let j1 = [
            (e1[0] - h[0] * r1) * inv,
            (e1[1] - h[1] * r1) * inv,
            (e1[2] - h[2] * r1) * inv,
        ];
        let j2 = [
            (e2[0] - h[0] * r2) * inv,
            (e2[1] - h[1] * r2) * inv,
            (e2[2] - h[2] * r2) * inv,
        ];
        (ok, r1, r2, j1, j2)
    }
}

/// Pixel reprojection residuals of a pinhole camera: the point and the
/// observed normalised image coordinates `(y_x/y_z, y_y/y_z)`.
#[derive(Debug, Clone, Copy, Default)]
struct Plane {
    p: [[f64; LANES]; 3],
    o: [[f64; LANES]; 2],
}

impl Block for Plane {
    /// Focal lengths `(fx, fy)`, pixels.
    type Params = (f64, f64);

    fn points(&self) -> &[[f64; LANES]; 3] {
        &self.p
    }

    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[inline(always)]
    fn eval(&self, &(fx, fy): &(f64, f64), k: usize, p: [f64; 3]) -> LaneResidual {
        // An observation that cannot be a pinhole one (NaN) fails `ok` too.
        #[allow(
            clippy::needless_bitwise_bool,
            reason = "`&` evaluates both sides: no branch in the vectorised loop"
        )]
        let ok = (p[2] > 1e-12 * dot(p, p).sqrt()) & !self.o[0][k].is_nan();
        let inv_z = 1.0 / p[2];
        let (u, v) = (p[0] * inv_z, p[1] * inv_z);
        let r1 = fx * (u - self.o[0][k]);
        let r2 = fy * (v - self.o[1][k]);
        (
            ok,
            r1,
            r2,
            [fx * inv_z, 0.0, -fx * u * inv_z],
            [0.0, fy * inv_z, -fy * v * inv_z],
        )
    }
}

#[allow(
    clippy::inline_always,
    reason = "the lane loop's body: must inline to vectorise"
)]
#[inline(always)]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[allow(
    clippy::inline_always,
    reason = "the lane loop's body: must inline to vectorise"
)]
#[inline(always)]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The blocks of `n` correspondences, `make(i, block, k)` filling lane `k`
/// with datum `i`; the last block's unused lanes stay at their default
/// (the loops skip them). On rayon from [`PARALLEL_MIN`] on.
fn blocks<B: Block + Default>(n: usize, make: impl Fn(usize, &mut B, usize) + Sync) -> Scratch<B> {
    let block = |b: usize| {
        let mut block = B::default();
        for (k, i) in (b * LANES..((b + 1) * LANES).min(n)).enumerate() {
            make(i, &mut block, k);
        }
        block
    };
    let count = n.div_ceil(LANES);
    let mut blocks = scratch::take(count);
    if n >= PARALLEL_MIN {
        use rayon::prelude::*;
        blocks.par_extend((0..count).into_par_iter().map(block));
    } else {
        blocks.extend((0..count).map(block));
    }
    blocks
}

/// Per-lane running sums of [`linearise_body`].
struct LaneSums {
    /// The Hessian's upper triangle, row by row.
    h: [[f64; LANES]; 21],
    g: [[f64; LANES]; 6],
    wsq: [f64; LANES],
    /// Product of the loss factors `1 + s/c²` since the last logarithm.
    factors: [f64; LANES],
    cost: f64,
}

impl LaneSums {
    /// Adds the lanes' products of loss factors to the cost (`c² ln`, lane
    /// by lane in order) and starts them again.
    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[inline(always)]
    fn take_logs(&mut self, c2: f64) {
        for k in 0..LANES {
            self.cost += c2 * self.factors[k].ln();
            self.factors[k] = 1.0;
        }
    }

    /// Lane `k` of `block` at the pose `(rot, t)`.
    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[allow(
        clippy::too_many_arguments,
        reason = "the loop's state, passed to be inlined"
    )]
    #[inline(always)]
    fn datum<B: Block>(
        &mut self,
        block: &B,
        params: &B::Params,
        k: usize,
        rot: &[[f64; 3]; 3],
        t: &[f64; 3],
        inv_c2: f64,
        penalty: f64,
    ) {
        let x = block.point(k);
        let q = [
            rot[0][0] * x[0] + rot[0][1] * x[1] + rot[0][2] * x[2],
            rot[1][0] * x[0] + rot[1][1] * x[1] + rot[1][2] * x[2],
            rot[2][0] * x[0] + rot[2][1] * x[1] + rot[2][2] * x[2],
        ];
        let p = [q[0] + t[0], q[1] + t[1], q[2] + t[2]];
        self.add(k, q, block.eval(params, k, p), inv_c2, penalty);
    }

    /// Lane `k`'s datum with camera-frame offset `q = R X` and residual `d`.
    #[allow(
        clippy::inline_always,
        reason = "the lane loop's body: must inline to vectorise"
    )]
    #[inline(always)]
    fn add(&mut self, k: usize, q: [f64; 3], d: LaneResidual, inv_c2: f64, penalty: f64) {
        let (ok, r1, r2, j1, j2) = d;
        // Selects, not branches (and not products with 0: NaN * 0 is NaN).
        let (r1, r2) = (if ok { r1 } else { 0.0 }, if ok { r2 } else { 0.0 });
        let mut rows = [[0.0; 3]; 2];
        for a in 0..3 {
            rows[0][a] = if ok { j1[a] } else { 0.0 };
            rows[1][a] = if ok { j2[a] } else { 0.0 };
        }
        let [j1, j2] = rows;
        let s = r1 * r1 + r2 * r2;
        let factor = 1.0 + s * inv_c2;
        let w = if ok { 1.0 / factor } else { 0.0 };
        self.factors[k] *= if ok { factor.min(FACTOR_MAX) } else { penalty };
        self.wsq[k] += w * s;
        // d p / d ω = -[q]×, so the ω row of a residual is q × (d r / d p).
        let a1 = cross(q, j1);
        let a2 = cross(q, j2);
        let row1 = [a1[0], a1[1], a1[2], j1[0], j1[1], j1[2]];
        let row2 = [a2[0], a2[1], a2[2], j2[0], j2[1], j2[2]];
        let mut at = 0;
        for i in 0..6 {
            let (u1, u2) = (w * row1[i], w * row2[i]);
            self.g[i][k] += u1 * r1 + u2 * r2;
            for m in i..6 {
                self.h[at][k] += u1 * row1[m] + u2 * row2[m];
                at += 1;
            }
        }
    }
}

/// Cost and normal equations of the correspondences in `blocks` (the first
/// `live` lanes in all; later lanes are padding), in one pass.
///
/// A correspondence that cannot be linearised (behind its bearing, or at the
/// camera centre) is charged the squared residual `penalty` (one radian², or
/// one focal length² of pixels) with zero weight.
#[allow(
    clippy::inline_always,
    reason = "must inline into each linearise_*_avx2 to be compiled for AVX2"
)]
#[inline(always)]
fn linearise_body<B: Block>(
    rot: &[[f64; 3]; 3],
    t: &[f64; 3],
    blocks: &[B],
    params: &B::Params,
    live: usize,
    c2: f64,
    penalty: f64,
) -> Linearisation {
    let inv_c2 = 1.0 / c2;
    let penalty = (1.0 + penalty * inv_c2).min(FACTOR_MAX);
    let mut sums = LaneSums {
        h: [[0.0; LANES]; 21],
        g: [[0.0; LANES]; 6],
        wsq: [0.0; LANES],
        factors: [1.0; LANES],
        cost: 0.0,
    };
    let full = live / LANES;
    for chunk in blocks[..full].chunks(GROUPS) {
        for block in chunk {
            for k in 0..LANES {
                sums.datum(block, params, k, rot, t, inv_c2, penalty);
            }
        }
        sums.take_logs(c2);
    }
    // The last, partly filled block, lane by lane.
    if let Some(block) = blocks.get(full) {
        for k in 0..live - full * LANES {
            sums.datum(block, params, k, rot, t, inv_c2, penalty);
        }
        sums.take_logs(c2);
    }
    let mut lin = Linearisation::zero();
    lin.cost = sums.cost;
    let mut at = 0;
    for i in 0..6 {
        lin.g[i] = sums.g[i].iter().sum();
        for m in i..6 {
            lin.h[(i, m)] = sums.h[at].iter().sum();
            at += 1;
        }
    }
    lin.wsq = sums.wsq.iter().sum();
    lin
}

avx2_or_portable! {
    /// [`linearise_body`] on angular residuals.
    fn linearise_tangent / linearise_tangent_avx2 = linearise_body(
        rot: &[[f64; 3]; 3],
        t: &[f64; 3],
        blocks: &[Tangent],
        params: &(),
        live: usize,
        c2: f64,
        penalty: f64,
    ) -> Linearisation
}

avx2_or_portable! {
    /// [`linearise_body`] on pinhole residuals.
    fn linearise_plane / linearise_plane_avx2 = linearise_body(
        rot: &[[f64; 3]; 3],
        t: &[f64; 3],
        blocks: &[Plane],
        params: &(f64, f64),
        live: usize,
        c2: f64,
        penalty: f64,
    ) -> Linearisation
}

/// A linearisation loop: [`linearise_body`] compiled for one block type.
type LineariseFn<B> =
    fn(&[[f64; 3]; 3], &[f64; 3], &[B], &<B as Block>::Params, usize, f64, f64) -> Linearisation;

/// A residual model's blocks and its linearisation loop.
struct Model<B: Block> {
    blocks: Scratch<B>,
    params: B::Params,
    /// Correspondences (the blocks' live lanes).
    n: usize,
    body: LineariseFn<B>,
}

impl<B: Block> Model<B> {
    /// Cost and normal equations at `pose`, in [`parts`] on rayon from
    /// [`PARALLEL_MIN`] correspondences on.
    fn linearise(&self, pose: &Pose, c2: f64, penalty: f64) -> Linearisation {
        let m = pose.rotation.matrix();
        let rot = [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ];
        let t = [pose.translation.x, pose.translation.y, pose.translation.z];
        let run = |range: std::ops::Range<usize>| {
            let live = (self.n - range.start * LANES).min(range.len() * LANES);
            (self.body)(
                &rot,
                &t,
                &self.blocks[range],
                &self.params,
                live,
                c2,
                penalty,
            )
        };
        let nb = self.blocks.len();
        let mut total = if self.n >= PARALLEL_MIN {
            use rayon::prelude::*;
            let count = parts(self.n);
            let sums: Vec<Linearisation> = (0..count)
                .into_par_iter()
                .map(|k| run(part_range(k, count, nb)))
                .collect();
            let mut total = Linearisation::zero();
            for part in &sums {
                total.add(part);
            }
            total
        } else {
            run(0..nb)
        };
        for i in 0..6 {
            for k in 0..i {
                total.h[(i, k)] = total.h[(k, i)];
            }
        }
        total
    }
}

/// The angular model of `bearings` and `points`.
fn tangent_model(bearings: &[Vector3<f64>], points: &[Vector3<f64>]) -> Model<Tangent> {
    let blocks = blocks(points.len(), |i, b: &mut Tangent, k| {
        let (y, x) = (&bearings[i], &points[i]);
        let (e1, e2) = tangent_basis(y);
        for a in 0..3 {
            b.p[a][k] = x[a];
            b.y[a][k] = y[a];
            b.e1[a][k] = e1[a];
            b.e2[a][k] = e2[a];
        }
    });
    Model {
        blocks,
        params: (),
        n: points.len(),
        body: linearise_tangent,
    }
}

/// The pinhole model of `bearings` and `points` with focal lengths `fx, fy`;
/// a bearing that does not point forward gets a NaN observation (charged
/// as a point behind the camera).
fn plane_model(
    bearings: &[Vector3<f64>],
    points: &[Vector3<f64>],
    fx: f64,
    fy: f64,
) -> Model<Plane> {
    let blocks = blocks(points.len(), |i, b: &mut Plane, k| {
        let (y, x) = (&bearings[i], &points[i]);
        for a in 0..3 {
            b.p[a][k] = x[a];
        }
        let (u, v) = if y.z > 0.0 {
            (y.x / y.z, y.y / y.z)
        } else {
            (f64::NAN, f64::NAN)
        };
        b.o[0][k] = u;
        b.o[1][k] = v;
    });
    Model {
        blocks,
        params: (fx, fy),
        n: points.len(),
        body: linearise_plane,
    }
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
            let model = tangent_model(bearings, points);
            levenberg_marquardt(initial, &model, c * c, 1.0, options)
        }
        Residual::Pinhole { fx, fy } => {
            let f = 0.5 * (fx + fy);
            let model = plane_model(bearings, points, fx, fy);
            let c_px = f * c.tan();
            levenberg_marquardt(initial, &model, c_px * c_px, f * f, options)
        }
    }
}

fn levenberg_marquardt<B: Block>(
    initial: &Pose,
    model: &Model<B>,
    c2: f64,
    penalty: f64,
    options: &RefineOptions,
) -> Refined {
    let mut pose = *initial;
    let mut lin = model.linearise(&pose, c2, penalty);
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        // Converged when even the undamped Gauss-Newton step would gain at
        // most the acceptance tolerance: its predicted gain is `gᵀ H⁻¹ g`
        // (`g` and `H` are half the cost's derivatives). Without this test
        // a converged start spent a linearisation on each of a dozen
        // rejected steps until λ gave up.
        if let Some(chol) = lin.h.cholesky()
            && lin.g.dot(&chol.solve(&lin.g)) <= 1e-10 * lin.cost
        {
            break;
        }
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
        let next = model.linearise(&candidate, c2, penalty);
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
    fn residual_at<B: Block>(
        model: &Model<B>,
        pose: &Pose,
        point: &Vector3<f64>,
        i: usize,
    ) -> Vector2<f64> {
        let p = pose.transform_point(point);
        let (ok, r1, r2, _, _) =
            model.blocks[i / LANES].eval(&model.params, i % LANES, [p.x, p.y, p.z]);
        assert!(ok);
        Vector2::new(r1, r2)
    }

    /// The normal equations and cost of `linearise` equal `Jᵀ W J`, `Jᵀ W r`
    /// and the Cauchy cost built datum by datum from finite-difference
    /// Jacobians of the model's residuals.
    fn check_normal_equations<B: Block>(
        model: &Model<B>,
        pose: &Pose,
        points: &[Vector3<f64>],
        c2: f64,
    ) {
        let lin = model.linearise(pose, c2, 1.0);
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let mut cost = 0.0;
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
            let (loss, w) = cauchy(r.norm_squared(), c2);
            cost += loss;
            h += j.transpose() * j * w;
            g += j.transpose() * r * w;
        }
        assert_relative_eq!(lin.h, h, max_relative = 1e-5, epsilon = 1e-6 * h.norm());
        assert_relative_eq!(lin.g, g, max_relative = 1e-5, epsilon = 1e-6 * g.norm());
        assert_relative_eq!(lin.cost, cost, max_relative = 1e-12);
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
        // Sizes around the lane, chunk and parallel boundaries.
        for n in [1, 3, 20, 37, 1500] {
            let (bearings, points) = forward_problem(&mut rng, &pose, n);
            check_normal_equations(&tangent_model(&bearings, &points), &pose, &points, 1e-6);
            check_normal_equations(
                &plane_model(&bearings, &points, 500.0, 480.0),
                &pose,
                &points,
                4.0,
            );
        }
    }

    #[test]
    fn points_behind_are_charged_the_penalty_with_zero_weight() {
        let mut rng = Rng::new(5);
        let pose = Pose::from_axis_angle(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.3, 0.1, 0.5));
        let (bearings, points) = forward_problem(&mut rng, &pose, 45);
        // Every third point mirrored through the camera centre: behind its bearing.
        let centre = pose.inverse().translation;
        let mixed: Vec<Vector3<f64>> = points
            .iter()
            .enumerate()
            .map(|(i, x)| if i % 3 == 0 { 2.0 * centre - x } else { *x })
            .collect();
        let (front_b, front_x): (Vec<_>, Vec<_>) = bearings
            .iter()
            .zip(&mixed)
            .enumerate()
            .filter(|(i, _)| i % 3 != 0)
            .map(|(_, (b, x))| (*b, *x))
            .unzip();
        let behind = bearings.len().div_ceil(3) as f64;
        let check = |all: Linearisation, front: Linearisation, c2: f64, penalty: f64| {
            assert_relative_eq!(
                all.cost,
                front.cost + behind * cauchy(penalty, c2).0,
                max_relative = 1e-12
            );
            assert_relative_eq!(all.h, front.h, max_relative = 1e-12);
            assert_relative_eq!(all.g, front.g, max_relative = 1e-12);
            assert_relative_eq!(all.wsq, front.wsq, max_relative = 1e-12);
        };
        for penalty in [1.0, 0.25] {
            let c2 = 1e-6;
            check(
                tangent_model(&bearings, &mixed).linearise(&pose, c2, penalty),
                tangent_model(&front_b, &front_x).linearise(&pose, c2, penalty),
                c2,
                penalty,
            );
            // Pinhole: the same points behind the camera, and one more
            // correspondence whose bearing points backwards (no pinhole
            // observation at all).
            let c2 = 4.0;
            let mut back_b = bearings.clone();
            back_b.push(Vector3::new(0.0, 0.0, -1.0));
            let mut back_x = mixed.clone();
            back_x.push(points[1]);
            let all = plane_model(&back_b, &back_x, 500.0, 480.0).linearise(&pose, c2, penalty);
            let mut front =
                plane_model(&front_b, &front_x, 500.0, 480.0).linearise(&pose, c2, penalty);
            front.cost += cauchy(penalty, c2).0;
            check(all, front, c2, penalty);
        }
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
        let plane = plane_model(&[bearing], &[point], 500.0, 520.0);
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
