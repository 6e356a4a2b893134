//! The localisation facade: per-pixel predictions to a camera pose.
//!
//! Given a query's per-pixel labels and whitened instance coordinates (from
//! the network, or from ground truth for the oracle), unwhitens the instance
//! pixels (`S = W_l C + M_l`), pairs each with its pixel's bearing vector,
//! optionally subsamples, and estimates the pose with RANSAC and refinement.
//!
//! A pose is then judged against chance: RANSAC runs again on the same
//! correspondences with their points shuffled (a seeded permutation of at
//! most [`CHANCE_SAMPLE`] of them), which keeps every statistic of the
//! predictions but their pairing with the bearings, for as many iterations
//! as the search that found the pose (see [`chance_inliers`]). A pose whose inliers are
//! not [`LocaliseOptions::min_consensus_over_chance`] times what the
//! shuffled set gives is [`GeometryError::NotLocalised`]. Only the verdict
//! is needed, so the shuffled search asks whether some model reaches the
//! inliers that would refuse the pose, and drops each chance model as soon
//! as its first data show it will not ([`first_model_reaching`]). Measured with the
//! default map (16.5 degree threshold): blank grey and noise images come to
//! 1.1-1.4x, track queries 6.6-8.8x, queries from another camera 2.4-4x; the
//! oracle's, whose threshold is tight, far more. It tests the pairing, not
//! the place: a network shown another city's street still predicts
//! structured coordinates, and most such poses pass.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::camera::BearingTable;
use crate::error::GeometryError;
use crate::labels::LabelId;
use crate::pose::absolute::first_model_reaching;
use crate::pose::{AbsolutePoseOptions, AbsolutePoseResult, estimate_absolute_pose};
use crate::rng::Rng;
use crate::unwhiten::{InstanceTable, ScenePoint, unwhiten_image};

/// Options of [`localise`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LocaliseOptions {
    /// Pose estimation.
    pub pose: AbsolutePoseOptions,
    /// Use at most this many correspondences, evenly spread over the
    /// instance pixels (default 20,000; `None` uses all).
    pub max_correspondences: Option<usize>,
    /// A pose is kept only if its inliers are at least this many times the
    /// inliers of the same correspondences with their points shuffled
    /// (default 2; 0 turns the check off). See the module docs.
    pub min_consensus_over_chance: f64,
}

/// Correspondences shuffled for the chance test (at most).
pub const CHANCE_SAMPLE: usize = 2_000;

impl Default for LocaliseOptions {
    fn default() -> Self {
        Self {
            pose: AbsolutePoseOptions::default(),
            max_correspondences: Some(20_000),
            min_consensus_over_chance: 2.0,
        }
    }
}

/// A localised query.
#[derive(Debug, Clone)]
pub struct Localised {
    /// The pose estimate and its support.
    pub result: AbsolutePoseResult,
    /// Every unwhitened instance pixel (before subsampling): the query's
    /// predicted 3D scene points.
    pub scene_points: Vec<ScenePoint>,
    /// For each correspondence used by RANSAC, its index in `scene_points`.
    pub used: Vec<usize>,
}

/// Localises one query from per-pixel predictions.
///
/// `labels` and `keep` have one entry per pixel of `bearings`' image,
/// `whitened_xyz` three. Fails with [`GeometryError::InsufficientCorrespondences`]
/// when too few instance pixels remain (an image of sky and road, say).
pub fn localise(
    bearings: &BearingTable,
    labels: &[LabelId],
    whitened_xyz: &[f32],
    keep: Option<&[bool]>,
    table: &InstanceTable,
    options: &LocaliseOptions,
) -> Result<Localised, GeometryError> {
    let pixels = bearings.width() as usize * bearings.height() as usize;
    if labels.len() != pixels {
        return Err(GeometryError::WrongShape {
            what: "labels",
            expected: format!(
                "{}x{} = {pixels} pixels",
                bearings.width(),
                bearings.height()
            ),
            actual: format!("{} values", labels.len()),
        });
    }
    let scene_points = unwhiten_image(labels, whitened_xyz, keep, table)?;
    // `unwhiten_image` indexes `labels`, whose length was checked.
    localise_checked(bearings, scene_points, options)
}

/// Localises one query from scene points already in the world (a network
/// that predicts world coordinates, or [`unwhiten_image`]'s output): pairs
/// each point with the bearing of its pixel in `bearings`' image,
/// subsamples, and estimates the pose. Points whose
/// [`pixel_index`](ScenePoint::pixel_index) is outside the image are refused
/// with [`GeometryError::WrongShape`].
pub fn localise_scene_points(
    bearings: &BearingTable,
    scene_points: Vec<ScenePoint>,
    options: &LocaliseOptions,
) -> Result<Localised, GeometryError> {
    let pixels = bearings.width() as usize * bearings.height() as usize;
    if let Some(p) = scene_points.iter().find(|p| p.pixel_index >= pixels) {
        return Err(GeometryError::WrongShape {
            what: "scene point pixel index",
            expected: format!("below {pixels} (the image's pixels)"),
            actual: p.pixel_index.to_string(),
        });
    }
    localise_checked(bearings, scene_points, options)
}

/// [`localise_scene_points`] for points known to lie in the image.
fn localise_checked(
    bearings: &BearingTable,
    scene_points: Vec<ScenePoint>,
    options: &LocaliseOptions,
) -> Result<Localised, GeometryError> {
    let used = spread_subset(scene_points.len(), options.max_correspondences);
    let width = bearings.width() as usize;
    let (rays, points): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = used
        .iter()
        .map(|&k| {
            let sp = &scene_points[k];
            let (col, row) = (sp.pixel_index % width, sp.pixel_index / width);
            (bearings.get(col as u32, row as u32), sp.point_in_world)
        })
        .unzip();
    let result = estimate_absolute_pose(&rays, &points, &options.pose)?;
    let min_ratio = options.min_consensus_over_chance;
    if min_ratio > 0.0 {
        judge_against_chance(&rays, &points, &options.pose, &result, min_ratio)?;
    }
    Ok(Localised {
        result,
        scene_points,
        used,
    })
}

/// `rays` with a seeded shuffle of `points`, both at most [`CHANCE_SAMPLE`]
/// evenly spread ones, and the number of correspondences they stand for.
fn chance_pairs(
    rays: &[Vector3<f64>],
    points: &[Vector3<f64>],
    seed: u64,
) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>, usize) {
    let n = rays.len().min(points.len());
    let subset = spread_subset(n, Some(CHANCE_SAMPLE));
    let mut shuffled = subset.clone();
    let mut rng = Rng::new(seed ^ 0x9e37_79b9_7f4a_7c15);
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, rng.below(i + 1));
    }
    let rays = subset.iter().map(|&k| rays[k]).collect();
    let points = shuffled.iter().map(|&k| points[k]).collect();
    (rays, points, n)
}

/// The options of a chance search as long as the search it judges:
/// exactly `iterations` (within the options' bounds), no refinement.
fn chance_options(
    options: &AbsolutePoseOptions,
    iterations: usize,
) -> (AbsolutePoseOptions, usize) {
    let mut quick = options.clone();
    quick.refine.enabled = false;
    let length = iterations.clamp(1, options.ransac.max_iterations.max(1));
    quick.ransac.adaptive = false;
    quick.ransac.max_iterations = length;
    quick.ransac.min_iterations = length;
    (quick, length)
}

/// The inliers RANSAC finds on `rays` paired with a seeded shuffle of
/// `points` (at most [`CHANCE_SAMPLE`] of them, scaled to all): the
/// consensus the same predictions reach without their pairing, in the
/// `iterations` of the search that found the pose being judged (chance's
/// best grows with the number of tries, so each pose is weighed against a
/// search of its own length). A blank image's search runs to the maximum
/// and so does its chance one; a real query's adaptive search stops after
/// a few hundred, and its verdict no longer costs a full-length search.
///
/// [`localise`] needs only the verdict, which [`first_model_reaching`]
/// reaches far sooner; this is the figure itself.
pub fn chance_inliers(
    rays: &[Vector3<f64>],
    points: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
    iterations: usize,
) -> usize {
    let (rays, points, n) = chance_pairs(rays, points, options.ransac.seed);
    let (quick, _) = chance_options(options, iterations);
    estimate_absolute_pose(&rays, &points, &quick)
        .map_or(0, |r| r.num_inliers * n / rays.len().max(1))
}

/// [`GeometryError::NotLocalised`] when `result`'s inliers are not
/// `min_ratio` times chance's (see [`chance_inliers`]; chance counts no
/// less than the minimum support). Where only chance's consensus decides,
/// the question is whether chance's search finds a model with more than
/// `inliers / min_ratio` inliers (scaled), which [`first_model_reaching`]
/// answers without scoring every chance model in full; the figure in the
/// error is that model's.
fn judge_against_chance(
    rays: &[Vector3<f64>],
    points: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
    result: &AbsolutePoseResult,
    min_ratio: f64,
) -> Result<(), GeometryError> {
    let inliers = result.num_inliers;
    let floor = options.ransac.min_inliers.max(1);
    let verdict = |chance: usize| {
        let ratio = inliers as f64 / chance.max(floor) as f64;
        if ratio < min_ratio {
            Err(GeometryError::NotLocalised {
                inliers,
                chance,
                ratio,
                min_ratio,
            })
        } else {
            Ok(())
        }
    };
    // Refused whatever chance finds (even a chance figure at or below the
    // floor gives too small a ratio): the full search only gives the figure
    // the error reports.
    if (inliers as f64) < min_ratio * floor as f64 {
        return verdict(chance_inliers(rays, points, options, result.iterations));
    }
    // Otherwise refused exactly when chance's (scaled) figure exceeds
    // inliers / min_ratio: the least sample count that does so is the target.
    let (rays, points, n) = chance_pairs(rays, points, options.ransac.seed);
    let s = rays.len().max(1);
    let Some(target) = least_count_above(inliers as f64 / min_ratio, n, s) else {
        return Ok(());
    };
    let (quick, length) = chance_options(options, result.iterations);
    match first_model_reaching(&rays, &points, &quick, length, target) {
        Ok(Some(found)) => verdict(found * n / s),
        Ok(None) | Err(_) => Ok(()),
    }
}

/// The least count `k` in `0..=s` of a sample of `s` whose figure scaled to
/// `n` (`k n / s`, as [`chance_inliers`] scales it) exceeds `limit`; `None`
/// when not even all `s` do.
fn least_count_above(limit: f64, n: usize, s: usize) -> Option<usize> {
    let s = s.max(1);
    let scaled = |k: usize| (k * n / s) as f64;
    // The estimate is within one of the answer; the loops settle it.
    let mut k = ((limit * s as f64 / n.max(1) as f64).floor().max(0.0) as usize).min(s);
    while k <= s && scaled(k) <= limit {
        k += 1;
    }
    while k > 0 && scaled(k - 1) > limit {
        k -= 1;
    }
    (k <= s).then_some(k)
}

/// `n` indices evenly spread over `0..len` (all of them when `len <= n`).
fn spread_subset(len: usize, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m > 0 && len > m => (0..m).map(|k| k * len / m).collect(),
        _ => (0..len).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_refusing_count_is_the_least_whose_scaled_figure_exceeds_the_limit() {
        for (n, s) in [
            (1, 1),
            (7, 7),
            (1327, 1327),
            (5000, 2000),
            (20_000, 2000),
            (2001, 2000),
        ] {
            for limit in [
                0.0, 0.5, 1.0, 6.0, 249.5, 250.0, 1000.0, 4999.9, 20_000.0, 1e9,
            ] {
                let brute = (0..=s).find(|&k| (k * n / s) as f64 > limit);
                assert_eq!(
                    least_count_above(limit, n, s),
                    brute,
                    "n {n} s {s} limit {limit}"
                );
            }
        }
    }
    use crate::camera::Camera;
    use crate::rigid::Pose;
    use crate::unwhiten::InstanceStats;
    use nalgebra::Matrix3;

    #[test]
    fn subset_is_spread_and_bounded() {
        assert_eq!(spread_subset(5, Some(10)), vec![0, 1, 2, 3, 4]);
        assert_eq!(spread_subset(10, Some(5)), vec![0, 2, 4, 6, 8]);
        assert_eq!(spread_subset(10, None).len(), 10);
    }

    /// A panorama inside a box room of two "instances" (walls in x, the rest
    /// in y): predictions equal to the whitened truth give back the pose.
    #[test]
    #[allow(
        clippy::too_many_lines,
        reason = "one end-to-end scenario, read top to bottom"
    )]
    fn localises_a_synthetic_panorama() {
        let camera = Camera::equirectangular(128, 64);
        let truth =
            Pose::from_axis_angle(Vector3::new(0.0, 0.0, 0.7), Vector3::new(0.3, -0.2, 0.1));
        let world_from_camera = truth.inverse();
        let stats = |label| {
            let w = Matrix3::from_diagonal(&Vector3::new(3.0, 2.0, 1.5));
            InstanceStats {
                label,
                mean: Vector3::new(0.5, 0.5, 0.0),
                unwhitening: w,
                whitening: w.try_inverse().unwrap(),
            }
        };
        let table = InstanceTable::new(&[stats(1), stats(2)]);
        let bearings = camera.bearing_table();
        let mut labels = vec![0u16; 128 * 64];
        let mut coords = vec![0f32; 128 * 64 * 3];
        for row in 0..64 {
            for col in 0..128 {
                let dir = world_from_camera.rotation * bearings.get(col, row);
                let origin = world_from_camera.translation;
                // Walls of a 10 m box centred at the origin: x = ±5 (label 1), y = ±5 (label 2).
                let tx = if dir.x.abs() > 1e-9 {
                    (5.0f64.copysign(dir.x) - origin.x) / dir.x
                } else {
                    f64::INFINITY
                };
                let ty = if dir.y.abs() > 1e-9 {
                    (5.0f64.copysign(dir.y) - origin.y) / dir.y
                } else {
                    f64::INFINITY
                };
                let (t, label) = if tx < ty { (tx, 1) } else { (ty, 2) };
                let hit = origin + dir * t;
                if hit.z.abs() > 3.0 {
                    continue; // floor and ceiling stay "class" pixels
                }
                let i = row as usize * 128 + col as usize;
                labels[i] = label;
                let c = stats(label).whiten(&hit);
                coords[3 * i..3 * i + 3].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
            }
        }
        let out = localise(
            &bearings,
            &labels,
            &coords,
            None,
            &table,
            &LocaliseOptions::default(),
        )
        .unwrap();
        assert!(
            out.result.pose.rotation_error_deg(&truth) < 1e-3,
            "{}",
            out.result.pose.rotation_error_deg(&truth)
        );
        assert!(out.result.pose.position_error(&truth) < 1e-3);
        assert!(out.scene_points.len() > 4000);
        let wrong = localise(
            &bearings,
            &labels[1..],
            &coords,
            None,
            &table,
            &LocaliseOptions::default(),
        );
        assert!(matches!(wrong, Err(GeometryError::WrongShape { .. })));
        let sky = vec![0u16; 128 * 64];
        assert!(matches!(
            localise(
                &bearings,
                &sky,
                &coords,
                None,
                &table,
                &LocaliseOptions::default()
            ),
            Err(GeometryError::InsufficientCorrespondences { .. })
        ));
        // The same predictions with their coordinates shuffled among the
        // pixels (what a blank or noise image gives: plausible points, no
        // pairing) reach no more consensus than chance, even at a threshold
        // as wide as a calibrated map's.
        let mut options = LocaliseOptions::default();
        options.pose.ransac.threshold_deg = 16.5;
        let good = localise(&bearings, &labels, &coords, None, &table, &options).unwrap();
        assert!(good.result.pose.position_error(&truth) < 1e-3);
        let instance: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] != 0).collect();
        let world: Vec<Vector3<f64>> = instance
            .iter()
            .map(|&i| {
                let c = &coords[3 * i..3 * i + 3];
                stats(labels[i]).unwhiten(&Vector3::new(
                    f64::from(c[0]),
                    f64::from(c[1]),
                    f64::from(c[2]),
                ))
            })
            .collect();
        let mut order: Vec<usize> = (0..world.len()).collect();
        let mut rng = Rng::new(5);
        for k in (1..order.len()).rev() {
            order.swap(k, rng.below(k + 1));
        }
        // Every pixel gets another pixel's world point, all as instance 1.
        let table_one = InstanceTable::new(&[stats(1)]);
        let mut shuffled_labels = labels.clone();
        let mut one = coords.clone();
        for (k, &i) in instance.iter().enumerate() {
            shuffled_labels[i] = 1;
            let c = stats(1).whiten(&world[order[k]]);
            one[3 * i..3 * i + 3].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
        }
        match localise(
            &bearings,
            &shuffled_labels,
            &one,
            None,
            &table_one,
            &options,
        ) {
            Err(GeometryError::NotLocalised { ratio, .. }) => assert!(ratio < 2.0, "{ratio}"),
            other => panic!("shuffled predictions were not refused: {other:?}"),
        }
        // With the check off, RANSAC's pose on them is returned as before.
        options.min_consensus_over_chance = 0.0;
        assert!(
            localise(
                &bearings,
                &shuffled_labels,
                &one,
                None,
                &table_one,
                &options
            )
            .is_ok()
        );
    }
}
