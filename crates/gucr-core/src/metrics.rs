//! The paper's metrics.
//!
//! * Scene coordinates: the percentage of pixels whose predicted scene
//!   coordinate lies within 0.5, 1 and 3 m of the truth, and the mean distance
//!   of those within 3 m (farther ones are outliers that would hide the
//!   accuracy), pooled over all pixels of all queries.
//! * Poses: median and 95th-percentile camera position error (m) and rotation
//!   error (deg) over queries. A query that failed to localise counts as an
//!   infinite error, so the figures never look better by dropping failures;
//!   a percentile that lands on a failure is reported as `null` in JSON.

use serde::{Deserialize, Serialize, Serializer};

use crate::rigid::Pose;

/// Pooled scene-coordinate accuracy over many pixels.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SceneCoordAccumulator {
    n: u64,
    within_0_5: u64,
    within_1: u64,
    within_3: u64,
    sum_within_3: f64,
}

impl SceneCoordAccumulator {
    /// Adds one pixel's distance between predicted and true scene coordinate (m).
    /// Non-finite distances count as misses.
    #[inline]
    pub fn add(&mut self, distance_m: f64) {
        self.n += 1;
        if distance_m.is_finite() {
            self.within_0_5 += u64::from(distance_m <= 0.5);
            self.within_1 += u64::from(distance_m <= 1.0);
            if distance_m <= 3.0 {
                self.within_3 += 1;
                self.sum_within_3 += distance_m;
            }
        }
    }

    /// Merges another accumulator (queries processed in parallel).
    pub fn merge(&mut self, other: &Self) {
        self.n += other.n;
        self.within_0_5 += other.within_0_5;
        self.within_1 += other.within_1;
        self.within_3 += other.within_3;
        self.sum_within_3 += other.sum_within_3;
    }

    /// Number of pixels evaluated.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The figures.
    pub fn summary(&self) -> SceneCoordMetrics {
        let pct = |k: u64| {
            if self.n == 0 {
                f64::NAN
            } else {
                100.0 * k as f64 / self.n as f64
            }
        };
        SceneCoordMetrics {
            n_pixels: self.n,
            pct_within_0_5m: pct(self.within_0_5),
            pct_within_1m: pct(self.within_1),
            pct_within_3m: pct(self.within_3),
            mean_dist_within_3m: if self.within_3 == 0 {
                f64::NAN
            } else {
                self.sum_within_3 / self.within_3 as f64
            },
        }
    }
}

/// The raw counts behind [`SceneCoordMetrics`], as kept per query so that
/// the figures of any set of queries can be recomputed later (`gucr eval`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneCoordCounts {
    /// Pixels evaluated.
    pub n_pixels: u64,
    /// Pixels within 0.5 m of the truth.
    pub n_within_0_5m: u64,
    /// Pixels within 1 m.
    pub n_within_1m: u64,
    /// Pixels within 3 m.
    pub n_within_3m: u64,
    /// Sum of the distances of the pixels within 3 m, metres.
    pub sum_dist_within_3m: f64,
}

impl SceneCoordAccumulator {
    /// The accumulator's counts.
    pub fn counts(&self) -> SceneCoordCounts {
        SceneCoordCounts {
            n_pixels: self.n,
            n_within_0_5m: self.within_0_5,
            n_within_1m: self.within_1,
            n_within_3m: self.within_3,
            sum_dist_within_3m: self.sum_within_3,
        }
    }

    /// An accumulator holding `counts` (merge several to pool queries).
    pub fn from_counts(counts: &SceneCoordCounts) -> Self {
        Self {
            n: counts.n_pixels,
            within_0_5: counts.n_within_0_5m,
            within_1: counts.n_within_1m,
            within_3: counts.n_within_3m,
            sum_within_3: counts.sum_dist_within_3m,
        }
    }
}

/// Scene-coordinate accuracy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SceneCoordMetrics {
    /// Pixels evaluated.
    pub n_pixels: u64,
    /// % of pixels within 0.5 m.
    #[serde(serialize_with = "finite_or_null")]
    pub pct_within_0_5m: f64,
    /// % of pixels within 1 m.
    #[serde(serialize_with = "finite_or_null")]
    pub pct_within_1m: f64,
    /// % of pixels within 3 m.
    #[serde(serialize_with = "finite_or_null")]
    pub pct_within_3m: f64,
    /// Mean distance of the pixels within 3 m, metres.
    #[serde(serialize_with = "finite_or_null")]
    pub mean_dist_within_3m: f64,
}

/// Pose accuracy over a set of queries.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseMetrics {
    /// Queries evaluated.
    pub n_queries: usize,
    /// Queries that did not localise.
    pub n_failed: usize,
    /// Median camera position error, metres.
    #[serde(serialize_with = "finite_or_null")]
    pub median_position_error_m: f64,
    /// Median rotation error, degrees.
    #[serde(serialize_with = "finite_or_null")]
    pub median_rotation_error_deg: f64,
    /// 95th-percentile position error, metres.
    #[serde(serialize_with = "finite_or_null")]
    pub p95_position_error_m: f64,
    /// 95th-percentile rotation error, degrees.
    #[serde(serialize_with = "finite_or_null")]
    pub p95_rotation_error_deg: f64,
}

/// Writes non-finite floats as JSON `null` (JSON has no infinity).
#[allow(clippy::trivially_copy_pass_by_ref)] // serde's `serialize_with` passes a reference
fn finite_or_null<S: Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
    if value.is_finite() {
        serializer.serialize_f64(*value)
    } else {
        serializer.serialize_none()
    }
}

/// The `q`-th percentile (0..=100) with linear interpolation between order
/// statistics (NumPy's default). Infinite values sort last. `NaN` for no data.
pub fn percentile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = (q / 100.0).clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = rank.floor() as usize;
    let hi = rank.ceil() as usize;
    if lo == hi || sorted[lo] == sorted[hi] {
        return sorted[lo];
    }
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

/// Pose metrics from estimated poses (`None` = failed) and ground truth.
pub fn pose_metrics(estimates: &[Option<Pose>], truth: &[Pose]) -> PoseMetrics {
    let (mut position, mut rotation) = (Vec::new(), Vec::new());
    let mut n_failed = 0;
    for (estimate, gt) in estimates.iter().zip(truth) {
        if let Some(pose) = estimate {
            position.push(pose.position_error(gt));
            rotation.push(pose.rotation_error_deg(gt));
        } else {
            n_failed += 1;
            position.push(f64::INFINITY);
            rotation.push(f64::INFINITY);
        }
    }
    PoseMetrics {
        n_queries: position.len(),
        n_failed,
        median_position_error_m: percentile(&position, 50.0),
        median_rotation_error_deg: percentile(&rotation, 50.0),
        p95_position_error_m: percentile(&position, 95.0),
        p95_rotation_error_deg: percentile(&rotation, 95.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn percentile_matches_numpy() {
        // numpy.percentile([1, 2, 3, 4], [50, 95]) = [2.5, 3.85]
        let v = [4.0, 1.0, 3.0, 2.0];
        assert!((percentile(&v, 50.0) - 2.5).abs() < 1e-12);
        assert!((percentile(&v, 95.0) - 3.85).abs() < 1e-12);
        assert_eq!(percentile(&[7.0], 95.0), 7.0);
        assert!(percentile(&[], 50.0).is_nan());
        assert_eq!(percentile(&[1.0, f64::INFINITY], 100.0), f64::INFINITY);
    }

    #[test]
    fn scene_coordinate_figures() {
        let mut acc = SceneCoordAccumulator::default();
        for d in [0.1, 0.4, 0.8, 2.0, 5.0] {
            acc.add(d);
        }
        let mut other = SceneCoordAccumulator::default();
        other.add(f64::NAN);
        acc.merge(&other);
        let m = acc.summary();
        assert_eq!(m.n_pixels, 6);
        assert!((m.pct_within_0_5m - 100.0 * 2.0 / 6.0).abs() < 1e-9);
        assert!((m.pct_within_1m - 50.0).abs() < 1e-9);
        assert!((m.pct_within_3m - 100.0 * 4.0 / 6.0).abs() < 1e-9);
        assert!((m.mean_dist_within_3m - 3.3 / 4.0).abs() < 1e-9);
        // The counts round-trip through JSON and give the same figures.
        let json = serde_json::to_string(&acc.counts()).unwrap();
        let back: SceneCoordCounts = serde_json::from_str(&json).unwrap();
        assert_eq!(SceneCoordAccumulator::from_counts(&back), acc);
    }

    #[test]
    fn failures_count_as_infinite_errors() {
        let truth: Vec<Pose> = (0..4)
            .map(|i| Pose::from_centre(Rotation3::identity(), Vector3::new(f64::from(i), 0.0, 0.0)))
            .collect();
        let moved = |p: &Pose, dx: f64| {
            Pose::from_centre(p.rotation, p.centre_in_world() + Vector3::new(dx, 0.0, 0.0))
        };
        let estimates = vec![
            Some(moved(&truth[0], 0.1)),
            Some(moved(&truth[1], 0.3)),
            Some(truth[2]),
            None,
        ];
        let m = pose_metrics(&estimates, &truth);
        assert_eq!((m.n_queries, m.n_failed), (4, 1));
        assert!((m.median_position_error_m - 0.2).abs() < 1e-9);
        assert!(m.p95_position_error_m.is_infinite());
        let json = serde_json::to_value(m).unwrap();
        assert!(json["p95_position_error_m"].is_null());
        assert!(json["median_position_error_m"].is_number());
    }
}
