//! Oracle predictions: what a perfect network would output, with controlled
//! errors, from a query's ground-truth labels and scene coordinates.
//!
//! This proves that the map, the unwhitening and the pose engine fit together
//! before any network exists, and measures how the pipeline degrades with
//! coordinate noise and wrong labels.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::labels::LabelId;
use crate::metrics::SceneCoordAccumulator;
use crate::pose::problems::gaussian;
use crate::rng::Rng;
use crate::unwhiten::{InstanceTable, ScenePoint};

/// Errors injected into the oracle's predictions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OracleNoise {
    /// RMS of the 3D error added to each scene coordinate, metres
    /// (isotropic Gaussian with `coord_noise_m / √3` per axis). Default 0.
    pub coord_noise_m: f64,
    /// Fraction of instance pixels whose label is replaced by another,
    /// random instance, as a network confusing buildings would (their
    /// coordinates are then unwhitened in the wrong building). Default 0.
    pub label_error_rate: f64,
}

impl Default for OracleNoise {
    fn default() -> Self {
        Self {
            coord_noise_m: 0.0,
            label_error_rate: 0.0,
        }
    }
}

/// Per-pixel predictions in the network's output format.
#[derive(Debug, Clone, PartialEq)]
pub struct Predictions {
    /// One label per pixel.
    pub labels: Vec<LabelId>,
    /// Three whitened coordinates per pixel (zeros where not an instance).
    pub whitened_xyz: Vec<f32>,
}

/// Simulates predictions from ground truth.
///
/// `scene_xyz` holds the true scene coordinate of each pixel (NaN where
/// unknown, e.g. sky). Instance pixels without a finite coordinate keep
/// their label and get NaN coordinates, which unwhitening skips.
/// Deterministic for `seed`.
pub fn simulate(
    labels: &[LabelId],
    scene_xyz: &[[f32; 3]],
    table: &InstanceTable,
    noise: &OracleNoise,
    seed: u64,
) -> Predictions {
    let instance_ids: Vec<LabelId> = table.iter().map(|s| s.label).collect();
    let sigma = noise.coord_noise_m / 3f64.sqrt();
    let mut rng = Rng::new(seed);
    let mut out_labels = labels.to_vec();
    let mut whitened = vec![0f32; labels.len() * 3];
    for (i, (&label, xyz)) in labels.iter().zip(scene_xyz).enumerate() {
        let Some(stats) = table.get(label) else {
            continue;
        };
        let s = Vector3::new(f64::from(xyz[0]), f64::from(xyz[1]), f64::from(xyz[2]));
        if !s.iter().all(|v| v.is_finite()) {
            whitened[3 * i..3 * i + 3].fill(f32::NAN);
            continue;
        }
        let noisy = if sigma > 0.0 {
            s + Vector3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)) * sigma
        } else {
            s
        };
        let c = stats.whiten(&noisy);
        whitened[3 * i..3 * i + 3].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
        if noise.label_error_rate > 0.0
            && instance_ids.len() > 1
            && rng.unit_f64() < noise.label_error_rate
        {
            // Another instance, uniformly among the others.
            let k = rng.below(instance_ids.len() - 1);
            let own = instance_ids.iter().position(|&id| id == label).unwrap_or(0);
            out_labels[i] = instance_ids[if k >= own { k + 1 } else { k }];
        }
    }
    Predictions {
        labels: out_labels,
        whitened_xyz: whitened,
    }
}

/// Adds the distances between predicted scene points and the truth to `acc`.
///
/// Pixels that are instances in the truth but have no prediction are not
/// counted (the paper evaluates predicted pixels).
pub fn score_scene_points(
    points: &[ScenePoint],
    truth_xyz: &[[f32; 3]],
    acc: &mut SceneCoordAccumulator,
) {
    for p in points {
        let t = truth_xyz[p.pixel_index];
        let truth = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
        if truth.iter().all(|v| v.is_finite()) {
            acc.add((p.point_in_world - truth).norm());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::unwhiten::{InstanceStats, unwhiten_image};
    use nalgebra::Matrix3;

    fn table() -> InstanceTable {
        let stats = |label, mean: Vector3<f64>| {
            let w = Matrix3::from_diagonal(&Vector3::new(4.0, 2.0, 1.0));
            InstanceStats {
                label,
                mean,
                unwhitening: w,
                whitening: w.try_inverse().unwrap(),
            }
        };
        InstanceTable::new(&[
            stats(3, Vector3::new(10.0, 0.0, 0.0)),
            stats(4, Vector3::new(-10.0, 5.0, 0.0)),
        ])
    }

    fn scene(n: usize) -> (Vec<LabelId>, Vec<[f32; 3]>) {
        let labels = (0..n).map(|i| [0u16, 3, 4][i % 3]).collect();
        let xyz = (0..n).map(|i| [i as f32 * 0.01, 1.0, 2.0]).collect();
        (labels, xyz)
    }

    #[test]
    fn noiseless_oracle_reproduces_the_truth() {
        let t = table();
        let (labels, xyz) = scene(300);
        let p = simulate(&labels, &xyz, &t, &OracleNoise::default(), 1);
        assert_eq!(p.labels, labels);
        let pts = unwhiten_image(&p.labels, &p.whitened_xyz, None, &t).unwrap();
        assert_eq!(pts.len(), 200);
        let mut acc = SceneCoordAccumulator::default();
        score_scene_points(&pts, &xyz, &mut acc);
        let m = acc.summary();
        assert_eq!(m.pct_within_0_5m, 100.0);
        assert!(m.mean_dist_within_3m < 1e-5);
    }

    #[test]
    fn noise_has_the_requested_rms_and_label_rate() {
        let t = table();
        let (labels, xyz) = scene(30_000);
        let noise = OracleNoise {
            coord_noise_m: 0.3,
            label_error_rate: 0.1,
        };
        let p = simulate(&labels, &xyz, &t, &noise, 2);
        let instance = labels.iter().filter(|&&l| l != 0).count() as f64;
        let wrong = labels.iter().zip(&p.labels).filter(|(a, b)| a != b).count() as f64;
        assert!(
            (wrong / instance - 0.1).abs() < 0.01,
            "{}",
            wrong / instance
        );
        // RMS error of the correctly labelled pixels.
        let pts = unwhiten_image(&p.labels, &p.whitened_xyz, None, &t).unwrap();
        let (mut sum, mut n) = (0.0, 0.0);
        for sp in &pts {
            if sp.label == labels[sp.pixel_index] {
                let x = xyz[sp.pixel_index];
                sum += (sp.point_in_world
                    - Vector3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2])))
                .norm_squared();
                n += 1.0;
            }
        }
        let rms = (sum / n).sqrt();
        assert!((rms - 0.3).abs() < 0.01, "rms {rms}");
        // Deterministic for a seed.
        assert_eq!(simulate(&labels, &xyz, &t, &noise, 2), p);
    }
}
