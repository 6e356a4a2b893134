//! The paper's metrics.
//!
//! * Scene coordinates: the percentage of pixels whose predicted scene
//!   coordinate lies within 0.5, 1 and 3 m of the truth, and the mean distance
//!   of those within 3 m (farther ones are outliers that would hide the
//!   accuracy), pooled over all pixels of all queries; and the distribution
//!   behind them in 5 cm bins up to 5 m ([`DistanceHistogram`]), from which
//!   the curve of the percentage of pixels within any distance is drawn
//!   (the paper's Figure 4a, `gucr plot`).
//! * Poses: median and 95th-percentile camera position error (m) and rotation
//!   error (deg) over queries. A query that failed to localise counts as an
//!   infinite error, so the figures never look better by dropping failures;
//!   a percentile that lands on a failure is reported as `null` in JSON.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::rigid::Pose;

/// Pixels per distance bin: 100 bins of 5 cm up to 5 m, the distribution
/// behind the paper's curve of the percentage of pixels within a distance
/// (Figure 4a).
///
/// Bin `k` (0-based) holds the distances `d` with `edge_m(k) < d <=
/// edge_m(k + 1)` (bin 0 also takes 0 and below), where `edge_m(j) = j /
/// 20` metres exactly as `f64` division rounds it; `within(j)` is then the
/// number of distances `d <= edge_m(j)`, by the same `<=` rule as the
/// counts at 0.5, 1 and 3 m ([`SceneCoordCounts`]), which are edges 10, 20
/// and 60. Distances beyond 5 m and non-finite ones fall in no bin: their
/// number is the pixel count minus [`total`](Self::total).
///
/// In JSON (`dist_hist_5cm`): the bin counts from bin 0, without the
/// trailing empty bins (`[]`: no pixel within 5 m).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DistanceHistogram {
    bins: [u64; DistanceHistogram::BINS],
}

impl Default for DistanceHistogram {
    fn default() -> Self {
        Self {
            bins: [0; Self::BINS],
        }
    }
}

impl DistanceHistogram {
    /// Number of bins.
    pub const BINS: usize = 100;
    /// Bins per metre (the bin width is 1 / 20 m = 5 cm).
    pub const BINS_PER_M: f64 = 20.0;
    /// The far edge of the last bin, metres.
    pub const MAX_M: f64 = 5.0;

    /// Edge `j` (0..=[`BINS`](Self::BINS)), metres: `j / 20`.
    #[inline]
    pub fn edge_m(j: usize) -> f64 {
        j as f64 / Self::BINS_PER_M
    }

    /// The bin of a distance, `None` beyond 5 m or non-finite.
    #[inline]
    pub fn bin_of(distance_m: f64) -> Option<usize> {
        if !(distance_m <= Self::MAX_M) {
            return None;
        }
        // The smallest edge j >= 1 with d <= edge(j); the product rounds, so
        // step to the exact edge (at most one step either way).
        let mut j = ((distance_m * Self::BINS_PER_M).ceil() as usize).clamp(1, Self::BINS);
        while j > 1 && distance_m <= Self::edge_m(j - 1) {
            j -= 1;
        }
        while distance_m > Self::edge_m(j) {
            j += 1;
        }
        Some(j - 1)
    }

    /// Adds one distance (ignored beyond 5 m or non-finite).
    #[inline]
    pub fn add(&mut self, distance_m: f64) {
        if let Some(k) = Self::bin_of(distance_m) {
            self.bins[k] += 1;
        }
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            *a += b;
        }
    }

    /// The bin counts.
    pub fn bins(&self) -> &[u64; Self::BINS] {
        &self.bins
    }

    /// Distances within 5 m.
    pub fn total(&self) -> u64 {
        self.bins.iter().sum()
    }

    /// Distances `d <= edge_m(j)` (`j` up to [`BINS`](Self::BINS); 0 for
    /// `j = 0`: bin 0 starts at 0 and is not split).
    pub fn within(&self, j: usize) -> u64 {
        self.bins[..j.min(Self::BINS)].iter().sum()
    }

    /// A histogram of these bin counts (at most [`BINS`](Self::BINS); the
    /// rest are empty).
    pub fn from_bins(counts: &[u64]) -> Option<Self> {
        if counts.len() > Self::BINS {
            return None;
        }
        let mut h = Self::default();
        h.bins[..counts.len()].copy_from_slice(counts);
        Some(h)
    }
}

impl Serialize for DistanceHistogram {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let used = self.bins.iter().rposition(|&c| c > 0).map_or(0, |k| k + 1);
        self.bins[..used].serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for DistanceHistogram {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let counts = Vec::<u64>::deserialize(deserializer)?;
        Self::from_bins(&counts).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "a distance histogram has at most {} bins, this one {}",
                Self::BINS,
                counts.len()
            ))
        })
    }
}

/// Pooled scene-coordinate accuracy over many pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneCoordAccumulator {
    n: u64,
    within_0_5: u64,
    within_1: u64,
    within_3: u64,
    sum_within_3: f64,
    /// `None` once counts without a histogram (older results) were merged.
    distances: Option<DistanceHistogram>,
}

impl Default for SceneCoordAccumulator {
    fn default() -> Self {
        Self {
            n: 0,
            within_0_5: 0,
            within_1: 0,
            within_3: 0,
            sum_within_3: 0.0,
            distances: Some(DistanceHistogram::default()),
        }
    }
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
        if let Some(h) = &mut self.distances {
            h.add(distance_m);
        }
    }

    /// Merges another accumulator (queries processed in parallel). The
    /// histogram survives only when both have one.
    pub fn merge(&mut self, other: &Self) {
        self.n += other.n;
        self.within_0_5 += other.within_0_5;
        self.within_1 += other.within_1;
        self.within_3 += other.within_3;
        self.sum_within_3 += other.sum_within_3;
        self.distances = match (self.distances, &other.distances) {
            (Some(mut a), Some(b)) => {
                a.merge(b);
                Some(a)
            }
            _ => None,
        };
    }

    /// Number of pixels evaluated.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The histogram of the distances (`None` when counts without one were
    /// merged in).
    pub fn distances(&self) -> Option<&DistanceHistogram> {
        self.distances.as_ref()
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
    /// The distances in 5 cm bins up to 5 m (`None`: results written
    /// before gucr kept them).
    #[serde(
        default,
        rename = "dist_hist_5cm",
        skip_serializing_if = "Option::is_none"
    )]
    pub distances: Option<DistanceHistogram>,
}

impl SceneCoordCounts {
    /// Checks that the histogram agrees with the counts: no more pixels in
    /// it than evaluated, and as many within 0.5, 1 and 3 m.
    pub fn check(&self) -> Result<(), String> {
        let Some(h) = &self.distances else {
            return Ok(());
        };
        if h.total() > self.n_pixels {
            return Err(format!(
                "dist_hist_5cm holds {} pixels, more than n_pixels {}",
                h.total(),
                self.n_pixels
            ));
        }
        for (edge, count, key) in [
            (10, self.n_within_0_5m, "n_within_0_5m"),
            (20, self.n_within_1m, "n_within_1m"),
            (60, self.n_within_3m, "n_within_3m"),
        ] {
            if h.within(edge) != count {
                return Err(format!(
                    "dist_hist_5cm has {} pixels within {} m, {key} says {count}",
                    h.within(edge),
                    DistanceHistogram::edge_m(edge)
                ));
            }
        }
        Ok(())
    }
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
            distances: self.distances,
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
            distances: counts.distances,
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

    #[test]
    fn histogram_bins_follow_the_same_rule_as_the_counts() {
        // Exactly on an edge: the lower bin (d <= edge), as `d <= 0.5` does.
        assert_eq!(DistanceHistogram::bin_of(0.0), Some(0));
        assert_eq!(DistanceHistogram::bin_of(-1.0), Some(0));
        assert_eq!(DistanceHistogram::bin_of(0.05), Some(0));
        assert_eq!(DistanceHistogram::bin_of(0.5), Some(9));
        assert_eq!(DistanceHistogram::bin_of(f64::EPSILON + 0.5), Some(10));
        assert_eq!(DistanceHistogram::bin_of(1.0), Some(19));
        assert_eq!(DistanceHistogram::bin_of(3.0), Some(59));
        assert_eq!(DistanceHistogram::bin_of(5.0), Some(99));
        assert_eq!(DistanceHistogram::bin_of(5.000_000_001), None);
        assert_eq!(DistanceHistogram::bin_of(f64::NAN), None);
        assert_eq!(DistanceHistogram::bin_of(f64::INFINITY), None);
        // Every value next to every edge lands on the side `<=` says.
        for j in 1..=DistanceHistogram::BINS {
            let e = DistanceHistogram::edge_m(j);
            for d in [e.next_down(), e, e.next_up()] {
                let Some(k) = DistanceHistogram::bin_of(d) else {
                    assert!(d > DistanceHistogram::MAX_M);
                    continue;
                };
                assert!(d <= DistanceHistogram::edge_m(k + 1), "{d} in bin {k}");
                assert!(k == 0 || d > DistanceHistogram::edge_m(k), "{d} in bin {k}");
            }
        }
    }

    #[test]
    fn histogram_agrees_with_the_counts_and_pools() {
        let mut rng = crate::rng::Rng::new(3);
        let (mut a, mut b) = (
            SceneCoordAccumulator::default(),
            SceneCoordAccumulator::default(),
        );
        // Values on the edges 0.5, 1 and 3 m among them, and misses.
        for i in 0..5000 {
            let d = match i % 7 {
                0 => 0.5,
                1 => 1.0,
                2 => 3.0,
                3 => f64::NAN,
                _ => 8.0 * rng.unit_f64(),
            };
            if i % 2 == 0 { a.add(d) } else { b.add(d) }
        }
        let mut pooled = a;
        pooled.merge(&b);
        let c = pooled.counts();
        c.check().unwrap();
        let h = c.distances.unwrap();
        assert_eq!(h.within(10), c.n_within_0_5m);
        assert_eq!(h.within(20), c.n_within_1m);
        assert_eq!(h.within(60), c.n_within_3m);
        assert!(h.total() < c.n_pixels);
        let (ha, hb) = (a.counts().distances.unwrap(), b.counts().distances.unwrap());
        for k in 0..DistanceHistogram::BINS {
            assert_eq!(h.bins()[k], ha.bins()[k] + hb.bins()[k]);
        }
        // JSON: trailing empty bins left out, read back the same.
        let json = serde_json::to_value(c).unwrap();
        assert_eq!(json["dist_hist_5cm"].as_array().unwrap().len(), 100);
        let back: SceneCoordCounts = serde_json::from_value(json).unwrap();
        assert_eq!(back, c);
        let mut near = SceneCoordAccumulator::default();
        near.add(0.01);
        near.add(0.12);
        let json = serde_json::to_string(&near.counts()).unwrap();
        assert!(json.contains("\"dist_hist_5cm\":[1,0,1]"), "{json}");
        // Counts without a histogram (older results) read, and pool to none.
        let old: SceneCoordCounts = serde_json::from_str(
            r#"{"n_pixels":2,"n_within_0_5m":1,"n_within_1m":1,"n_within_3m":1,"sum_dist_within_3m":0.1}"#,
        )
        .unwrap();
        assert_eq!(old.distances, None);
        old.check().unwrap();
        let mut mixed = pooled;
        mixed.merge(&SceneCoordAccumulator::from_counts(&old));
        assert_eq!(mixed.distances(), None);
        assert_eq!(mixed.count(), pooled.count() + 2);
    }

    #[test]
    fn a_histogram_that_disagrees_with_the_counts_is_refused() {
        let mut acc = SceneCoordAccumulator::default();
        acc.add(0.2);
        acc.add(2.0);
        let mut c = acc.counts();
        c.check().unwrap();
        c.n_within_1m += 1;
        assert!(c.check().unwrap_err().contains("n_within_1m"));
        c.n_within_1m -= 1;
        c.n_pixels = 1;
        assert!(c.check().unwrap_err().contains("more than n_pixels"));
        let long = format!("[{}]", vec!["1"; 101].join(","));
        assert!(serde_json::from_str::<DistanceHistogram>(&long).is_err());
    }
}
