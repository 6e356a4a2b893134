//! Per-instance PCA whitening statistics (the paper's `M_l` and `W_l`).
//!
//! For the points `x` of instance `l`: `M_l` is their mean and `Σ` their
//! covariance (population form, `1/n`). With the eigen-decomposition
//! `Σ = V Λ Vᵀ` (eigenvalues descending, `V` a rotation) and standard
//! deviations `σ_k = √λ_k`:
//!
//! * `unwhitening = W_l = V diag(σ')` so that `S = W_l C + M_l`,
//! * `whitening = W_l⁻¹ = diag(1/σ') Vᵀ` so that `C = W_l⁻¹ (S - M_l)`,
//!
//! where `σ'_k = max(σ_k, floor)` and
//! `floor = max(min_std_m, σ_0 / max_condition)` ([`WhiteningOptions`]).
//! Axes that were not floored give whitened coordinates with unit variance,
//! and the whitened points have zero mean and identity covariance when no
//! axis was floored. A floored axis (a planar facade's normal, or every axis
//! of an instance with a single point) keeps a variance below one. The floor
//! keeps `W_l` invertible and its condition number at most `max_condition`.
//!
//! # Deterministic axes
//! Eigenvalues are sorted descending; the first two axes are signed so that
//! their largest-magnitude component is positive (the lower index wins exact
//! ties); the third is their cross product, so `V` is a proper rotation and
//! `det W_l > 0`. Equal eigenvalues (a sphere, a single point) leave the
//! axes within their eigenspace to the eigen-solver, which is deterministic
//! for a given input.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use super::cuboid::Cuboid;
use super::error::{MapError, check_same_len};
use crate::labels::{LabelId, LabelTable};
use crate::pointcloud::PointCloud;
use crate::unwhiten::InstanceStats;

/// Regularisation of the whitening of small or flat instances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WhiteningOptions {
    /// The smallest standard deviation of any whitened axis, metres.
    /// Default 0.05 m (the noise of structure from motion).
    pub min_std_m: f64,
    /// The largest ratio between the largest and smallest standard deviation
    /// used, i.e. the largest condition number of `W_l`. Default 100.
    pub max_condition: f64,
}

impl Default for WhiteningOptions {
    fn default() -> Self {
        Self {
            min_std_m: 0.05,
            max_condition: 100.0,
        }
    }
}

impl WhiteningOptions {
    /// Checks that both options are positive and finite (and `max_condition >= 1`).
    pub fn validate(&self) -> Result<(), MapError> {
        if !(self.min_std_m.is_finite() && self.min_std_m > 0.0) {
            return Err(MapError::InvalidOption {
                name: "min_std_m",
                reason: format!("must be positive and finite, got {}", self.min_std_m),
            });
        }
        if !(self.max_condition.is_finite() && self.max_condition >= 1.0) {
            return Err(MapError::InvalidOption {
                name: "max_condition",
                reason: format!("must be finite and at least 1, got {}", self.max_condition),
            });
        }
        Ok(())
    }
}

/// How one instance was whitened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceSummary {
    /// The instance.
    pub label: LabelId,
    /// Number of its points.
    pub point_count: usize,
    /// The standard deviations along the principal axes before the floor,
    /// metres, descending.
    pub std_devs_m: [f64; 3],
    /// Which axes were raised to the floor.
    pub floored: [bool; 3],
}

/// The result of [`whiten_instances`].
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceWhitening {
    /// Statistics of every instance with at least one point, by ascending label.
    pub stats: Vec<InstanceStats>,
    /// One summary per entry of `stats`, same order.
    pub summaries: Vec<InstanceSummary>,
    /// Instances of the label table that no point carries (they get no
    /// statistics, so their pixels cannot be unwhitened).
    pub without_points: Vec<LabelId>,
}

/// Whitening statistics of every instance of `labels` from the cloud's points.
///
/// Points whose label is not an instance of the table are ignored. Errors when
/// the cloud's arrays differ in length, an instance point is not finite, or
/// an option is invalid.
pub fn whiten_instances(
    cloud: &PointCloud,
    labels: &LabelTable,
    options: &WhiteningOptions,
) -> Result<InstanceWhitening, MapError> {
    options.validate()?;
    check_same_len(
        "point positions",
        cloud.positions.len(),
        "point labels",
        cloud.labels.len(),
    )?;
    let mask = labels.instance_mask();
    let is_instance = |l: LabelId| mask.get(usize::from(l)).copied().unwrap_or(false);

    // Pass 1: counts and means (f64 sums, sequential so results are
    // bit-identical run to run).
    let mut count = vec![0usize; mask.len()];
    let mut sum = vec![Vector3::<f64>::zeros(); mask.len()];
    for (i, (p, &l)) in cloud.positions.iter().zip(&cloud.labels).enumerate() {
        if !is_instance(l) {
            continue;
        }
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return Err(MapError::NonFinite {
                what: "point positions",
                index: i,
            });
        }
        count[usize::from(l)] += 1;
        sum[usize::from(l)] += p.cast::<f64>();
    }
    let mean: Vec<Vector3<f64>> = sum
        .iter()
        .zip(&count)
        .map(|(s, &n)| if n > 0 { s / n as f64 } else { *s })
        .collect();

    // Pass 2: centred second moments (two-pass for precision far from the origin).
    let mut second = vec![Matrix3::<f64>::zeros(); mask.len()];
    for (p, &l) in cloud.positions.iter().zip(&cloud.labels) {
        if is_instance(l) {
            let d = p.cast::<f64>() - mean[usize::from(l)];
            second[usize::from(l)] += d * d.transpose();
        }
    }

    let mut out = InstanceWhitening {
        stats: Vec::new(),
        summaries: Vec::new(),
        without_points: Vec::new(),
    };
    for label in labels.instance_ids() {
        let i = usize::from(label);
        if count[i] == 0 {
            out.without_points.push(label);
            continue;
        }
        let covariance = second[i] / count[i] as f64;
        let (stats, std_devs_m, floored) =
            stats_from_moments(label, mean[i], &covariance, options)?;
        out.stats.push(stats);
        out.summaries.push(InstanceSummary {
            label,
            point_count: count[i],
            std_devs_m,
            floored,
        });
    }
    Ok(out)
}

/// Whitening statistics of every instance with points: [`whiten_instances`]
/// without the summaries.
pub fn instance_stats(
    cloud: &PointCloud,
    labels: &LabelTable,
    options: &WhiteningOptions,
) -> Result<Vec<InstanceStats>, MapError> {
    Ok(whiten_instances(cloud, labels, options)?.stats)
}

/// Whitening statistics of one instance from its points.
///
/// Errors when `points` is empty or holds a non-finite value.
pub fn stats_from_points(
    label: LabelId,
    points: &[Vector3<f64>],
    options: &WhiteningOptions,
) -> Result<InstanceStats, MapError> {
    options.validate()?;
    super::check_instance_points(label, points)?;
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let covariance = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    Ok(stats_from_moments(label, mean, &covariance, options)?.0)
}

/// Whitening statistics of the surfaces of cuboids (for maps made of cuboids:
/// training targets then lie on these surfaces).
///
/// Uses the exact mean and covariance of a uniform distribution over the
/// cuboid's six faces: the mean is the centre and, along local axis `i` with
/// half extents `h`, the variance is
/// `h_i² (A_i + (A - A_i)/3) / A` where `A_i` is the area of the two faces
/// normal to axis `i` and `A` the total area (all-zero extents give zero).
pub fn cuboid_stats(
    cuboids: &[Cuboid],
    options: &WhiteningOptions,
) -> Result<Vec<InstanceStats>, MapError> {
    options.validate()?;
    cuboids
        .iter()
        .map(|c| {
            c.validate()?;
            let h = c.half_extents;
            // Areas of the face pairs normal to x, y and z.
            let faces = [8.0 * h.y * h.z, 8.0 * h.x * h.z, 8.0 * h.x * h.y];
            let total: f64 = faces.iter().sum();
            let mut local = Matrix3::zeros();
            if total > 0.0 {
                for k in 0..3 {
                    local[(k, k)] = h[k] * h[k] * (faces[k] + (total - faces[k]) / 3.0) / total;
                }
            } else {
                // A point or a segment: the distribution along the segment.
                for k in 0..3 {
                    local[(k, k)] = h[k] * h[k] / 3.0;
                }
            }
            let r = c.world_from_local_rotation();
            let covariance = r * local * r.transpose();
            Ok(stats_from_moments(c.label, c.centre, &covariance, options)?.0)
        })
        .collect()
}

/// The whitening of a distribution with this mean and covariance: returns
/// the statistics, the raw standard deviations (descending) and which were floored.
///
/// # Errors
/// [`MapError::InvalidOption`] for invalid `options`;
/// [`MapError::InvalidContent`], naming the instance, when the mean or the
/// covariance is not finite or cannot be decomposed: finite points far
/// enough from the origin (beyond ~1e150 m) overflow their squared spread,
/// and the statistics came out NaN without a word before.
pub fn stats_from_moments(
    label: LabelId,
    mean: Vector3<f64>,
    covariance: &Matrix3<f64>,
    options: &WhiteningOptions,
) -> Result<(InstanceStats, [f64; 3], [bool; 3]), MapError> {
    // Public: checked here too, so that a zero floor is named as the
    // option, not reported as an overflow of the whitening.
    options.validate()?;
    let too_large = |what: &str| MapError::InvalidContent {
        what: format!("instance {label}"),
        reason: format!(
            "its points' {what} is not finite in double precision (mean {:?} m): the \
             coordinates are too large; shift the point cloud towards the origin \
             (subtract a reference point, as OpenSfM's reference_lla does)",
            mean.as_slice()
        ),
    };
    // Symmetrise against rounding before the eigen-solver.
    let sym = (covariance + covariance.transpose()) * 0.5;
    if !mean.iter().all(|v| v.is_finite()) {
        return Err(too_large("mean"));
    }
    let eigen = sym
        .iter()
        .all(|v| v.is_finite())
        .then(|| {
            SymmetricEigen::try_new(
                sym,
                f64::EPSILON,
                crate::rigid::MAX_DECOMPOSITION_ITERATIONS,
            )
        })
        .flatten()
        .ok_or_else(|| too_large("spread (covariance)"))?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| {
        eigen.eigenvalues[b]
            .total_cmp(&eigen.eigenvalues[a])
            .then(a.cmp(&b))
    });
    let first = signed_axis(eigen.eigenvectors.column(order[0]).into_owned());
    let second = signed_axis(eigen.eigenvectors.column(order[1]).into_owned());
    // Re-orthogonalise the second axis against the first (the solver's
    // vectors are orthogonal to rounding) and complete a right-handed frame.
    let second = (second - first * first.dot(&second)).normalize();
    let third = first.cross(&second);
    let axes = Matrix3::from_columns(&[first, second, third]);

    let raw = order.map(|k| eigen.eigenvalues[k].max(0.0).sqrt());
    let floor = options.min_std_m.max(raw[0] / options.max_condition);
    let floored = raw.map(|s| s < floor);
    let std = raw.map(|s| s.max(floor));

    let unwhitening = axes * Matrix3::from_diagonal(&Vector3::from(std));
    let whitening = Matrix3::from_diagonal(&Vector3::from(std.map(|s| 1.0 / s))) * axes.transpose();
    if !(unwhitening.iter().chain(whitening.iter())).all(|v| v.is_finite()) {
        return Err(too_large("whitening"));
    }
    Ok((
        InstanceStats {
            label,
            mean,
            unwhitening,
            whitening,
        },
        raw,
        floored,
    ))
}

/// `v` normalised and signed so that its largest-magnitude component is positive.
fn signed_axis(v: Vector3<f64>) -> Vector3<f64> {
    let v = v.normalize();
    let mut largest = 0;
    for k in 1..3 {
        if v[k].abs() > v[largest].abs() {
            largest = k;
        }
    }
    if v[largest] < 0.0 { -v } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn signs_are_canonical() {
        assert_eq!(signed_axis(Vector3::new(0.1, -0.9, 0.2)).y.signum(), 1.0);
        assert_eq!(signed_axis(Vector3::new(-0.7, 0.7, 0.0)).x.signum(), 1.0);
    }

    #[test]
    fn coordinates_too_large_for_their_spread_are_an_error_naming_the_instance() {
        // Finite points whose squared spread overflows: the statistics were
        // NaN before, silently.
        let far = [
            Vector3::new(1e200, 0.0, 0.0),
            Vector3::new(-1e200, 0.0, 0.0),
            Vector3::new(0.0, 1e200, 1.0),
        ];
        let err = stats_from_points(3, &far, &WhiteningOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(&err, MapError::InvalidContent { what, .. } if what == "instance 3")
                && text.contains("covariance")
                && text.contains("towards the origin"),
            "{text}"
        );
        // A mean that overflows.
        let huge = [
            Vector3::new(f64::MAX, 0.0, 0.0),
            Vector3::new(f64::MAX, 0.0, 0.0),
        ];
        let text = stats_from_points(4, &huge, &WhiteningOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("instance 4") && text.contains("mean"),
            "{text}"
        );
        // Far from the origin but within range: fine.
        let shifted: Vec<_> = far
            .iter()
            .map(|p| p * 1e-100 + Vector3::repeat(5e5))
            .collect();
        let ok = stats_from_points(3, &shifted, &WhiteningOptions::default()).unwrap();
        assert!(ok.whitening.iter().all(|v| v.is_finite()));
        // A zero floor on a single point is the option's fault, and says so.
        let zero_floor = WhiteningOptions {
            min_std_m: 0.0,
            ..WhiteningOptions::default()
        };
        assert!(matches!(
            stats_from_moments(5, Vector3::zeros(), &Matrix3::zeros(), &zero_floor),
            Err(MapError::InvalidOption {
                name: "min_std_m",
                ..
            })
        ));
    }

    #[test]
    fn diagonal_covariance_gives_axis_aligned_frame() {
        let cov = Matrix3::from_diagonal(&Vector3::new(1.0, 16.0, 4.0));
        let (s, raw, floored) =
            stats_from_moments(3, Vector3::zeros(), &cov, &WhiteningOptions::default()).unwrap();
        assert_relative_eq!(raw[0], 4.0, epsilon = 1e-12);
        assert_relative_eq!(raw[1], 2.0, epsilon = 1e-12);
        assert_relative_eq!(raw[2], 1.0, epsilon = 1e-12);
        assert_eq!(floored, [false; 3]);
        // First axis is +y with sigma 4, second +z with sigma 2, third = y × z = +x.
        assert_relative_eq!(
            s.unwhitening,
            Matrix3::new(0.0, 0.0, 1.0, 4.0, 0.0, 0.0, 0.0, 2.0, 0.0),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            s.whitening * s.unwhitening,
            Matrix3::identity(),
            epsilon = 1e-12
        );
    }
}
