//! Oracle predictions: what a perfect network would output, with controlled
//! errors, from a query's ground-truth labels and scene coordinates.
//!
//! This proves that the map, the unwhitening and the pose engine fit together
//! before any network exists, and measures how the pipeline degrades with
//! coordinate noise and wrong labels.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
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
    /// RMS of a 3D shift drawn once per building and query and added to
    /// all of that building's coordinates (isotropic Gaussian,
    /// `building_shift_m / √3` per axis; the median shift is about 0.89 of
    /// it): the correlated part of a network's error, which RANSAC cannot
    /// average away. Default 0.
    pub building_shift_m: f64,
}

impl Default for OracleNoise {
    fn default() -> Self {
        Self {
            coord_noise_m: 0.0,
            label_error_rate: 0.0,
            building_shift_m: 0.0,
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
    // The shifts come from their own generator, one draw per building in
    // label order, so that the per-pixel noise stays what it was without them.
    let shift_sigma = noise.building_shift_m / 3f64.sqrt();
    let shifts: std::collections::HashMap<LabelId, Vector3<f64>> = if shift_sigma > 0.0 {
        let mut shift_rng = Rng::new(seed ^ 0x5348_4946_5453_0000);
        instance_ids
            .iter()
            .map(|&l| {
                let v = Vector3::new(
                    gaussian(&mut shift_rng),
                    gaussian(&mut shift_rng),
                    gaussian(&mut shift_rng),
                );
                (l, v * shift_sigma)
            })
            .collect()
    } else {
        std::collections::HashMap::new()
    };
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
        } + shifts.get(&label).copied().unwrap_or_else(Vector3::zeros);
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

/// Ground truth at a network's output resolution: each `stride x stride`
/// block of the `width x height` image becomes one pixel whose label is the
/// block's most frequent label (ties to the smallest id) and whose scene
/// coordinate is the mean of that label's finite coordinates in the block
/// (NaN when it has none). The mode is symmetric about the block's centre,
/// the output pixel's centre, so it adds no bias to the bearings.
///
/// # Errors
/// [`GeometryError::WrongShape`] when the arrays do not hold `width x height`
/// entries or the size is not a multiple of `stride`.
pub fn at_output_resolution(
    labels: &[LabelId],
    scene_xyz: &[[f32; 3]],
    width: u32,
    height: u32,
    stride: u32,
) -> Result<(Vec<LabelId>, Vec<[f32; 3]>), GeometryError> {
    let (w, h, s) = (width as usize, height as usize, stride as usize);
    if s == 0 || w % s != 0 || h % s != 0 {
        return Err(GeometryError::WrongShape {
            what: "oracle output stride",
            expected: format!("a stride of 1 or more that divides the image size {width}x{height}"),
            actual: stride.to_string(),
        });
    }
    for (what, len) in [
        ("labels", labels.len()),
        ("scene coordinates", scene_xyz.len()),
    ] {
        if len != w * h {
            return Err(GeometryError::WrongShape {
                what,
                expected: format!("{width}x{height} = {} pixels", w * h),
                actual: format!("{len} values"),
            });
        }
    }
    let (ow, oh) = (w / s, h / s);
    let mut out_labels = Vec::with_capacity(ow * oh);
    let mut out_xyz = Vec::with_capacity(ow * oh);
    let mut counts: Vec<(LabelId, usize)> = Vec::with_capacity(s * s);
    for orow in 0..oh {
        for ocol in 0..ow {
            counts.clear();
            for r in orow * s..(orow + 1) * s {
                for c in ocol * s..(ocol + 1) * s {
                    let l = labels[r * w + c];
                    match counts.iter_mut().find(|(id, _)| *id == l) {
                        Some(entry) => entry.1 += 1,
                        None => counts.push((l, 1)),
                    }
                }
            }
            let Some(&(mode, _)) = counts
                .iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
            else {
                continue;
            };
            let (mut sum, mut n) = ([0f64; 3], 0usize);
            for r in orow * s..(orow + 1) * s {
                for c in ocol * s..(ocol + 1) * s {
                    let i = r * w + c;
                    if labels[i] == mode && scene_xyz[i].iter().all(|v| v.is_finite()) {
                        for k in 0..3 {
                            sum[k] += f64::from(scene_xyz[i][k]);
                        }
                        n += 1;
                    }
                }
            }
            out_labels.push(mode);
            out_xyz.push(if n == 0 {
                [f32::NAN; 3]
            } else {
                sum.map(|v| (v / n as f64) as f32)
            });
        }
    }
    Ok((out_labels, out_xyz))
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
    fn output_resolution_takes_the_mode_and_its_mean() {
        // 4x2 image, stride 2: blocks [0 3 / 3 3] and [4 4 / 0 0].
        let labels = vec![0u16, 3, 4, 4, 3, 3, 0, 0];
        let xyz: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.0, 1.0]).collect();
        let (l, x) = at_output_resolution(&labels, &xyz, 4, 2, 2).unwrap();
        // Block 1: 4 and 0 tie at two each: the smaller id (0) wins.
        assert_eq!(l, vec![3, 0]);
        assert_eq!(x[0], [(1.0 + 4.0 + 5.0) / 3.0, 0.0, 1.0]);
        assert_eq!(x[1], [6.5, 0.0, 1.0]);
        assert!(at_output_resolution(&labels, &xyz, 4, 2, 3).is_err());
        assert!(at_output_resolution(&labels[1..], &xyz, 4, 2, 2).is_err());
    }

    #[test]
    fn building_shifts_move_each_building_as_a_whole() {
        let t = table();
        let (labels, xyz) = scene(3000);
        let noise = OracleNoise {
            building_shift_m: 0.6,
            ..OracleNoise::default()
        };
        let p = simulate(&labels, &xyz, &t, &noise, 5);
        let pts = unwhiten_image(&p.labels, &p.whitened_xyz, None, &t).unwrap();
        let mut offsets: std::collections::HashMap<LabelId, Vec<Vector3<f64>>> =
            std::collections::HashMap::new();
        for sp in &pts {
            let x = xyz[sp.pixel_index];
            let truth = Vector3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
            offsets
                .entry(sp.label)
                .or_default()
                .push(sp.point_in_world - truth);
        }
        assert_eq!(offsets.len(), 2);
        let shifts: Vec<Vector3<f64>> = offsets.values().map(|v| v[0]).collect();
        for v in offsets.values() {
            // One shift per building (up to f32 rounding of the whitened values).
            assert!(v.iter().all(|d| (d - v[0]).norm() < 1e-4));
            assert!(v[0].norm() > 1e-3);
        }
        assert!((shifts[0] - shifts[1]).norm() > 1e-3);
        // Other seeds draw other shifts.
        let q = simulate(&labels, &xyz, &t, &noise, 6);
        assert_ne!(p.whitened_xyz, q.whitened_xyz);
        // The shifts have their own generator: with per-pixel noise, adding
        // them moves each building's noisy points by one common vector.
        let plain = OracleNoise {
            coord_noise_m: 0.3,
            ..OracleNoise::default()
        };
        let both = OracleNoise {
            building_shift_m: 0.6,
            ..plain
        };
        let a = unwhiten_image(
            &labels,
            &simulate(&labels, &xyz, &t, &plain, 2).whitened_xyz,
            None,
            &t,
        )
        .unwrap();
        let b = unwhiten_image(
            &labels,
            &simulate(&labels, &xyz, &t, &both, 2).whitened_xyz,
            None,
            &t,
        )
        .unwrap();
        let mut first: std::collections::HashMap<LabelId, Vector3<f64>> =
            std::collections::HashMap::new();
        for (pa, pb) in a.iter().zip(&b) {
            let d = pb.point_in_world - pa.point_in_world;
            let f = *first.entry(pa.label).or_insert(d);
            assert!((d - f).norm() < 1e-4 && f.norm() > 1e-3);
        }
    }

    #[test]
    fn noise_has_the_requested_rms_and_label_rate() {
        let t = table();
        let (labels, xyz) = scene(30_000);
        let noise = OracleNoise {
            coord_noise_m: 0.3,
            label_error_rate: 0.1,
            building_shift_m: 0.0,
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
