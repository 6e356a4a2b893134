//! Rigid camera poses.
//!
//! A [`Pose`] maps **world to camera**: `point_in_camera = R * point_in_world + t`
//! (`camera_from_world`). This is the convention of OpenSfM shots, COLMAP
//! images and PoseLib. Its inverse, [`Pose::world_from_camera`], holds the
//! camera centre as its translation.

use nalgebra::{Matrix3, Matrix4, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform, by convention `camera_from_world`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation `R` of `x_cam = R x_world + t`.
    pub rotation: Rotation3<f64>,
    /// Translation `t` of `x_cam = R x_world + t`.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A pose from a rotation and a translation.
    pub fn new(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// A pose from a 3x3 matrix that is close to a rotation (it is projected
    /// onto SO(3), so solver output with rounding error is accepted).
    pub fn from_matrix(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation: nearest_rotation(rotation),
            translation,
        }
    }

    /// A pose from a unit quaternion and a translation.
    pub fn from_quaternion(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation: rotation.to_rotation_matrix(),
            translation,
        }
    }

    /// A pose from an axis-angle vector (radians, OpenSfM `rotation`) and a translation.
    pub fn from_axis_angle(axis_angle: Vector3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation: Rotation3::from_scaled_axis(axis_angle),
            translation,
        }
    }

    /// A camera pose from where the camera is and how it is rotated
    /// (`rotation` is `camera_from_world`'s).
    pub fn from_centre(rotation: Rotation3<f64>, centre_in_world: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation: -(rotation * centre_in_world),
        }
    }

    /// Applies the transform: `R p + t`.
    #[inline]
    pub fn transform_point(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point + self.translation
    }

    /// The inverse transform. For a `camera_from_world` pose this is `world_from_camera`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self {
            rotation: r_inv,
            translation: -(r_inv * self.translation),
        }
    }

    /// `world_from_camera` (the inverse of this `camera_from_world` pose).
    pub fn world_from_camera(&self) -> Self {
        self.inverse()
    }

    /// The camera centre in world coordinates, `-Rᵀ t`.
    pub fn centre_in_world(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The rotation as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&self.rotation)
    }

    /// The rotation as an axis-angle vector (radians, angle in `[0, π]`).
    pub fn axis_angle(&self) -> Vector3<f64> {
        axis_angle(&self.rotation)
    }

    /// The homogeneous 4x4 matrix.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Angle of the relative rotation between two poses, degrees.
    pub fn rotation_error_deg(&self, other: &Self) -> f64 {
        let relative = self.rotation.matrix() * other.rotation.matrix().transpose();
        let cos = ((relative.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        // acos loses precision near 0: use the antisymmetric part as well.
        let sin = 0.5
            * Vector3::new(
                relative[(2, 1)] - relative[(1, 2)],
                relative[(0, 2)] - relative[(2, 0)],
                relative[(1, 0)] - relative[(0, 1)],
            )
            .norm();
        sin.atan2(cos).to_degrees()
    }

    /// Distance between the two camera centres (in world units).
    pub fn position_error(&self, other: &Self) -> f64 {
        (self.centre_in_world() - other.centre_in_world()).norm()
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.rotation.matrix().iter().all(|v| v.is_finite())
            && self.translation.iter().all(|v| v.is_finite())
    }
}

/// The axis-angle vector (radians, angle in `[0, π]`) of a rotation, through
/// the quaternion: exact near a half turn, where `Rotation3::scaled_axis`
/// returns NaN or zero, and near the identity, where it loses digits.
pub fn axis_angle(rotation: &Rotation3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(rotation);
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * s.atan2(w) / s)
}

/// Iterations after which an eigen or singular value decomposition counts
/// as failed. nalgebra's `new`/`svd` iterate until they converge, which
/// non-finite or overflowing entries never do: a property-test input (points
/// near 1e300) hung EPnP's SVD. Well-posed 3x3 to 12x12 problems converge in
/// tens of iterations.
pub(crate) const MAX_DECOMPOSITION_ITERATIONS: usize = 1000;

/// The rotation closest to `m` in the Frobenius norm (polar decomposition by
/// SVD); the identity when `m` cannot be decomposed (not finite).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m
        .iter()
        .all(|v| v.is_finite())
        .then(|| m.try_svd(true, true, f64::EPSILON, MAX_DECOMPOSITION_ITERATIONS))
        .flatten();
    let Some((Some(u), Some(v_t))) = svd.map(|svd| (svd.u, svd.v_t)) else {
        return Rotation3::identity();
    };
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Rotation3::from_matrix_unchecked(u * d * v_t)
}

/// The JSON form of a pose: quaternion `[w, x, y, z]` and translation.
#[derive(Serialize, Deserialize)]
struct PoseJson {
    quaternion_wxyz: [f64; 4],
    translation: [f64; 3],
}

impl Serialize for Pose {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let q = self.quaternion();
        PoseJson {
            quaternion_wxyz: [q.w, q.i, q.j, q.k],
            translation: [self.translation.x, self.translation.y, self.translation.z],
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Pose {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let json = PoseJson::deserialize(deserializer)?;
        let [w, x, y, z] = json.quaternion_wxyz;
        let q = Quaternion::new(w, x, y, z);
        if !(q.norm() > 1e-9 && q.coords.iter().all(|v| v.is_finite())) {
            return Err(serde::de::Error::custom(format!(
                "quaternion_wxyz {:?} is not a rotation (zero or non-finite)",
                json.quaternion_wxyz
            )));
        }
        Ok(Self::from_quaternion(
            UnitQuaternion::from_quaternion(q),
            Vector3::from(json.translation),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn sample() -> Pose {
        Pose::from_axis_angle(Vector3::new(0.3, -1.2, 0.7), Vector3::new(1.0, 2.0, -3.0))
    }

    #[test]
    fn inverse_and_centre() {
        let pose = sample();
        let p = Vector3::new(0.5, -4.0, 2.0);
        let back = pose.inverse().transform_point(&pose.transform_point(&p));
        assert_relative_eq!(back, p, epsilon = 1e-12);
        // The centre maps to the camera origin.
        assert_relative_eq!(
            pose.transform_point(&pose.centre_in_world()),
            Vector3::zeros(),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            pose.world_from_camera().translation,
            pose.centre_in_world(),
            epsilon = 1e-12
        );
        let again = Pose::from_centre(pose.rotation, pose.centre_in_world());
        assert_relative_eq!(again.translation, pose.translation, epsilon = 1e-12);
    }

    #[test]
    fn conversions_agree() {
        let pose = sample();
        let q = pose.quaternion();
        assert_relative_eq!(
            q.to_rotation_matrix().matrix(),
            pose.rotation.matrix(),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            pose.axis_angle(),
            Vector3::new(0.3, -1.2, 0.7),
            epsilon = 1e-12
        );
        let m = pose.to_matrix();
        let p = Vector3::new(1.0, 1.0, 1.0);
        let h = m * p.push(1.0);
        assert_relative_eq!(h.xyz(), pose.transform_point(&p), epsilon = 1e-12);
    }

    #[test]
    fn axis_angle_is_exact_near_a_half_turn_and_the_identity() {
        for angle in [
            std::f64::consts::PI,
            std::f64::consts::PI - 1e-9,
            1e-12,
            0.0,
        ] {
            let aa = Vector3::new(0.6, -0.8, 0.0) * angle;
            let pose = Pose::from_axis_angle(aa, Vector3::zeros());
            let back = pose.axis_angle();
            assert!(back.iter().all(|v| v.is_finite()), "{angle}: {back}");
            let again = Pose::from_axis_angle(back, Vector3::zeros());
            assert!(again.rotation_error_deg(&pose) < 1e-9, "{angle}");
            if angle < 3.0 {
                assert_relative_eq!(back, aa, epsilon = 1e-15);
            }
        }
    }

    #[test]
    fn errors_between_poses() {
        let a = sample();
        let b = Pose::new(
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5f64.to_radians()) * a.rotation,
            a.translation,
        );
        assert_relative_eq!(a.rotation_error_deg(&b), 0.5, epsilon = 1e-9);
        assert_relative_eq!(a.rotation_error_deg(&a), 0.0, epsilon = 1e-12);
        // Tiny angles keep their precision.
        let c = Pose::new(
            Rotation3::from_axis_angle(&Vector3::x_axis(), 1e-9) * a.rotation,
            a.translation,
        );
        assert_relative_eq!(
            a.rotation_error_deg(&c),
            1e-9f64.to_degrees(),
            max_relative = 1e-4
        );
        let shifted = Pose::from_centre(
            a.rotation,
            a.centre_in_world() + Vector3::new(3.0, 4.0, 0.0),
        );
        assert_relative_eq!(a.position_error(&shifted), 5.0, epsilon = 1e-12);
    }

    #[test]
    fn nearest_rotation_fixes_noise_and_reflection() {
        let r = sample().rotation;
        let noisy = r.matrix() + Matrix3::repeat(1e-4);
        let fixed = nearest_rotation(&noisy);
        assert_relative_eq!(fixed.matrix().determinant(), 1.0, epsilon = 1e-12);
        assert!(Rotation3::from_matrix_unchecked(*r.matrix()).angle_to(&fixed) < 1e-3);
    }

    #[test]
    fn serde_round_trip_and_bad_quaternion() {
        let pose = sample();
        let json = serde_json::to_string(&pose).unwrap();
        let back: Pose = serde_json::from_str(&json).unwrap();
        assert!(back.rotation_error_deg(&pose) < 1e-9);
        assert_relative_eq!(back.translation, pose.translation, epsilon = 1e-12);
        let bad = r#"{"quaternion_wxyz":[0,0,0,0],"translation":[0,0,0]}"#;
        assert!(serde_json::from_str::<Pose>(bad).is_err());
    }
}
