//! Building instances derived from class labels and the point cloud.
//!
//! Real label images usually say *building*, not *which* building. The
//! paper's method needs globally unique instances, so this module derives
//! them (docs/import.md, "Deriving instances"):
//!
//! 1. **Point classes.** Every point of the dataset's cloud already carries a
//!    class (`gucr import` votes over its track, [`super::labels`]).
//! 2. **Clustering in 3D** ([`cluster_points`]). The points of the building
//!    class are linked when they are within `link_m` of each other (a voxel
//!    grid of that size makes the search `O(n)`); the connected components
//!    with at least `min_points` points are the instances, smaller ones are
//!    noise. `link_m` defaults to [`LINK_NN_FACTOR`] times the median
//!    nearest-neighbour distance of the building points.
//! 3. **Terraces** (the *facade discontinuity* rule). Houses of a terrace
//!    touch, so step 2 joins them. Each point falls into a vertical column
//!    (an `link_m` square in x/y; z is up); a column's `bottom` and `top`
//!    are the lowest and highest building point in it. A link between points
//!    of two different columns is kept only when the columns can belong to
//!    one building: their tops agree within `terrace_step_m` (one facade or
//!    roof), or one column's bottom is within `terrace_step_m` of the other's
//!    top (a set-back storey standing on a roof). Two facades side by side
//!    whose eaves differ by more than a step are cut apart; a tower on its
//!    base stays joined. Terraces of equal height with a flush facade stay
//!    one instance: nothing in the geometry separates them.
//! 4. **Image labels** ([`derive_image_instances`]). Under the paper's
//!    projection rule each clustered point is projected into the image and a
//!    pixel keeps the closest point landing on it whose pixel is a building
//!    pixel. Points hidden behind a nearer surface are dropped by the
//!    visibility test of the label voting (cells of `cell_px` pixels; a
//!    point is visible when its distance is within `visibility_tolerance`
//!    of the nearest clustered point in its cell). The surviving pixels are
//!    seeds, and every other building pixel takes the instance of the
//!    nearest seed reached through building pixels (a breadth-first flood,
//!    4-connected, wrapping around an equirectangular panorama). Building
//!    pixels no seed reaches keep the class label (no target).

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rayon::prelude::*;

use super::dataset::{
    AUTO_SPLAT_FRAMES, ConvertError, SplatChoice, choose_splat_radius, targets_to_depth,
};
use crate::camera::Camera;
use crate::dataset::{Dataset, DatasetError, DatasetSpec, DatasetWriter, ImageFormat, Plane};
use crate::error::GeometryError;
use crate::labels::{Label, LabelId, LabelTable};
use crate::rigid::Pose;
use crate::targets::{TargetCloud, TargetOptions};

/// `link_m` defaults to this many median nearest-neighbour distances.
pub const LINK_NN_FACTOR: f64 = 3.0;

/// Options of [`cluster_points`] and [`derive_image_instances`].
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceOptions {
    /// Points closer than this are linked, metres (`None`: [`LINK_NN_FACTOR`]
    /// × the median nearest-neighbour distance).
    pub link_m: Option<f64>,
    /// The terrace rule's height step, metres (0 turns the rule off).
    pub terrace_step_m: f64,
    /// Components with fewer points are noise, not instances.
    pub min_points: usize,
    /// Side of the visibility cells, pixels (`None`: `max(2, width / 64)`).
    pub cell_px: Option<u32>,
    /// Relative distance tolerance of the visibility test.
    pub visibility_tolerance: f64,
}

impl Default for InstanceOptions {
    fn default() -> Self {
        Self {
            link_m: None,
            terrace_step_m: 3.0,
            min_points: 20,
            cell_px: None,
            visibility_tolerance: 0.1,
        }
    }
}

/// Errors of instance derivation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InstanceError {
    /// An option is out of range.
    #[error("{name} = {value}: {reason}")]
    InvalidOption {
        /// The option.
        name: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: &'static str,
    },
    /// Inputs of different lengths or sizes.
    #[error("{what}: {reason}")]
    Mismatch {
        /// What.
        what: &'static str,
        /// What differs.
        reason: String,
    },
}

/// The result of [`cluster_points`].
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Per input point: its instance `0..instances`, or `None` (not a
    /// building point, or noise).
    pub instance_of: Vec<Option<u32>>,
    /// Number of instances, ordered by decreasing size.
    pub instances: usize,
    /// The link distance used, metres.
    pub link_m: f64,
    /// Building points in components smaller than `min_points`.
    pub noise_points: usize,
    /// Links dropped by the terrace rule.
    pub terrace_cuts: usize,
}

fn check_options(options: &InstanceOptions) -> Result<(), InstanceError> {
    let bad = |name, value: String, reason| {
        Err(InstanceError::InvalidOption {
            name,
            value,
            reason,
        })
    };
    if let Some(l) = options.link_m
        && !(l.is_finite() && l > 0.0)
    {
        return bad(
            "link_m",
            l.to_string(),
            "must be a positive number of metres",
        );
    }
    if !(options.terrace_step_m.is_finite() && options.terrace_step_m >= 0.0) {
        return bad(
            "terrace_step_m",
            options.terrace_step_m.to_string(),
            "must be a non-negative number of metres (0 turns the terrace rule off)",
        );
    }
    if options.min_points == 0 {
        return bad("min_points", "0".into(), "must be at least 1");
    }
    if options.cell_px == Some(0) {
        return bad("cell_px", "0".into(), "must be at least 1 pixel");
    }
    if !(options.visibility_tolerance.is_finite() && options.visibility_tolerance >= 0.0) {
        return bad(
            "visibility_tolerance",
            options.visibility_tolerance.to_string(),
            "must be a non-negative fraction",
        );
    }
    Ok(())
}

type Cell = (i64, i64, i64);

fn cell_of(p: &Vector3<f32>, size: f64) -> Cell {
    (
        (f64::from(p.x) / size).floor() as i64,
        (f64::from(p.y) / size).floor() as i64,
        (f64::from(p.z) / size).floor() as i64,
    )
}

fn grid(points: &[Vector3<f32>], members: &[u32], size: f64) -> HashMap<Cell, Vec<u32>> {
    let mut grid: HashMap<Cell, Vec<u32>> = HashMap::new();
    for &i in members {
        grid.entry(cell_of(&points[i as usize], size))
            .or_default()
            .push(i);
    }
    grid
}

/// The median nearest-neighbour distance of `members` (up to 20,000 of them,
/// evenly spaced), or `None` with fewer than two points.
pub fn median_nn_distance(points: &[Vector3<f32>], members: &[u32]) -> Option<f64> {
    if members.len() < 2 {
        return None;
    }
    let step = members.len().div_ceil(20_000).max(1);
    let sample: Vec<u32> = members.iter().step_by(step).copied().collect();
    let mut size = 0.25;
    for _ in 0..12 {
        let g = grid(points, members, size);
        let found: Vec<f64> = sample
            .par_iter()
            .filter_map(|&i| {
                let p = points[i as usize];
                let (cx, cy, cz) = cell_of(&p, size);
                let mut best = f64::INFINITY;
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        for dz in -1..=1 {
                            for &j in g.get(&(cx + dx, cy + dy, cz + dz)).into_iter().flatten() {
                                if j != i {
                                    best = best.min(f64::from((points[j as usize] - p).norm()));
                                }
                            }
                        }
                    }
                }
                // Only distances within one cell are exact nearest neighbours.
                (best <= size).then_some(best)
            })
            .collect();
        if found.len() * 2 >= sample.len() {
            let mut all = found;
            // At least half the sample found its neighbour within `size`: the
            // median of the sample lies among them.
            let k = sample.len() / 2;
            all.sort_by(f64::total_cmp);
            return Some(all[k.min(all.len() - 1)]);
        }
        size *= 2.0;
    }
    None
}

struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    fn find(&mut self, mut i: u32) -> u32 {
        while self.parent[i as usize] != i {
            let p = self.parent[i as usize];
            self.parent[i as usize] = self.parent[p as usize];
            i = p;
        }
        i
    }
    fn union(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        if a != b {
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            self.parent[hi as usize] = lo;
        }
    }
}

/// Clusters the points whose `is_building` is true into instances (module
/// docs, steps 2 and 3). Instances are numbered by decreasing size (ties:
/// by their lowest point index), so the result does not depend on threads.
///
/// # Errors
/// [`InstanceError::Mismatch`] when the slices differ in length,
/// [`InstanceError::InvalidOption`] for a bad option.
#[allow(
    clippy::too_many_lines,
    reason = "the clustering algorithm as one loop (seed, grow, merge), documented step by step"
)]
pub fn cluster_points(
    points: &[Vector3<f32>],
    is_building: &[bool],
    options: &InstanceOptions,
) -> Result<Clustering, InstanceError> {
    check_options(options)?;
    if points.len() != is_building.len() {
        return Err(InstanceError::Mismatch {
            what: "point cloud",
            reason: format!(
                "{} points but {} building flags",
                points.len(),
                is_building.len()
            ),
        });
    }
    let members: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| is_building[i as usize] && points[i as usize].iter().all(|v| v.is_finite()))
        .collect();
    let link_m = match options.link_m {
        Some(l) => l,
        None => median_nn_distance(points, &members).map_or(1.0, |d| LINK_NN_FACTOR * d),
    };
    let mut instance_of = vec![None; points.len()];
    if members.is_empty() {
        return Ok(Clustering {
            instance_of,
            instances: 0,
            link_m,
            noise_points: 0,
            terrace_cuts: 0,
        });
    }
    // Columns: bottom and top of the building points in each x/y square.
    let mut columns: HashMap<(i64, i64), (f32, f32)> = HashMap::new();
    for &i in &members {
        let p = points[i as usize];
        let (cx, cy, _) = cell_of(&p, link_m);
        let e = columns.entry((cx, cy)).or_insert((p.z, p.z));
        e.0 = e.0.min(p.z);
        e.1 = e.1.max(p.z);
    }
    let step = options.terrace_step_m as f32;
    let joinable = |a: (i64, i64), b: (i64, i64)| -> bool {
        if step == 0.0 || a == b {
            return true;
        }
        let ((ab, at), (bb, bt)) = (columns[&a], columns[&b]);
        (at - bt).abs() <= step || (ab - bt).abs() <= step || (bb - at).abs() <= step
    };
    let g = grid(points, &members, link_m);
    let link2 = (link_m * link_m) as f32;
    // Links found in parallel, merged in one thread.
    let links: Vec<(u32, u32, bool)> = members
        .par_iter()
        .flat_map_iter(|&i| {
            let p = points[i as usize];
            let (cx, cy, cz) = cell_of(&p, link_m);
            let mut out = Vec::new();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        for &j in g.get(&(cx + dx, cy + dy, cz + dz)).into_iter().flatten() {
                            if j > i && (points[j as usize] - p).norm_squared() <= link2 {
                                let q = cell_of(&points[j as usize], link_m);
                                let keep = joinable((cx, cy), (q.0, q.1));
                                out.push((i, j, keep));
                            }
                        }
                    }
                }
            }
            out.into_iter()
        })
        .collect();
    let mut uf = UnionFind {
        parent: (0..points.len() as u32).collect(),
    };
    let mut terrace_cuts = 0;
    for (i, j, keep) in links {
        if keep {
            uf.union(i, j);
        } else {
            terrace_cuts += 1;
        }
    }
    let mut sizes: HashMap<u32, (usize, u32)> = HashMap::new();
    for &i in &members {
        let r = uf.find(i);
        let e = sizes.entry(r).or_insert((0, i));
        e.0 += 1;
        e.1 = e.1.min(i);
    }
    let mut roots: Vec<(u32, usize, u32)> = sizes
        .into_iter()
        .filter(|(_, (n, _))| *n >= options.min_points)
        .map(|(r, (n, first))| (r, n, first))
        .collect();
    roots.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.cmp(&b.2)));
    let number: HashMap<u32, u32> = roots
        .iter()
        .enumerate()
        .map(|(k, (r, _, _))| (*r, k as u32))
        .collect();
    let mut noise_points = 0;
    for &i in &members {
        match number.get(&uf.find(i)) {
            Some(&k) => instance_of[i as usize] = Some(k),
            None => noise_points += 1,
        }
    }
    Ok(Clustering {
        instance_of,
        instances: roots.len(),
        link_m,
        noise_points,
        terrace_cuts,
    })
}

/// Counts of one image's [`derive_image_instances`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImageInstanceCounts {
    /// Building pixels.
    pub building_pixels: usize,
    /// Seed pixels (a visible clustered point landed there).
    pub seed_pixels: usize,
    /// Building pixels that got an instance.
    pub labelled_pixels: usize,
}

/// Labels one image's building pixels with instances (module docs, step 4).
///
/// `labels` is the image's label ids, `building` the id of the building
/// class, `points` the clustered points with `instance_label[i]` the label id
/// of point `i`'s instance (`None`: not clustered). Returns the new label
/// image: building pixels reached by a seed hold an instance label, every
/// other pixel is unchanged.
///
/// # Errors
/// [`InstanceError::Mismatch`] for a label image of another size than the
/// camera or slices of different lengths.
#[allow(
    clippy::too_many_lines,
    reason = "the per-image derivation as one documented sequence (project, vote, fill, clean)"
)]
pub fn derive_image_instances(
    camera: &Camera,
    pose: &Pose,
    labels: &[LabelId],
    building: LabelId,
    points: &[Vector3<f32>],
    instance_label: &[Option<LabelId>],
    options: &InstanceOptions,
) -> Result<(Vec<LabelId>, ImageInstanceCounts), InstanceError> {
    check_options(options)?;
    let (w, h) = (camera.width() as usize, camera.height() as usize);
    if labels.len() != w * h {
        return Err(InstanceError::Mismatch {
            what: "label image",
            reason: format!("{} pixels, camera is {w}x{h}", labels.len()),
        });
    }
    if points.len() != instance_label.len() {
        return Err(InstanceError::Mismatch {
            what: "point cloud",
            reason: format!(
                "{} points but {} instance labels",
                points.len(),
                instance_label.len()
            ),
        });
    }
    let cell = options
        .cell_px
        .unwrap_or_else(|| (camera.width() / 64).max(2)) as usize;
    let (cw, ch) = (w.div_ceil(cell), h.div_ceil(cell));
    let centre = pose.centre_in_world();
    // Landings of clustered points on building pixels.
    let landings: Vec<(usize, f32, LabelId)> = points
        .iter()
        .zip(instance_label)
        .filter_map(|(p, l)| {
            let label = (*l)?;
            let x = pose.rotation * p.cast::<f64>() + pose.translation;
            let pixel = camera.pixel_from_bearing(x)?;
            if !camera.contains(pixel) {
                return None;
            }
            let (col, row) = (pixel.x.floor() as usize, pixel.y.floor() as usize);
            if col >= w || row >= h {
                return None;
            }
            let k = row * w + col;
            (labels[k] == building).then(|| {
                let d = (p.cast::<f64>() - centre).norm() as f32;
                (k, d, label)
            })
        })
        .collect();
    let mut nearest_in_cell = vec![f32::INFINITY; cw * ch];
    let cell_index = |k: usize| (k / w / cell) * cw + (k % w) / cell;
    for &(k, d, _) in &landings {
        let c = cell_index(k);
        nearest_in_cell[c] = nearest_in_cell[c].min(d);
    }
    let tol = 1.0 + options.visibility_tolerance as f32;
    let mut best = vec![(f32::INFINITY, LabelId::MAX); w * h];
    for &(k, d, label) in &landings {
        if d <= nearest_in_cell[cell_index(k)] * tol && (d, label) < best[k] {
            best[k] = (d, label);
        }
    }
    let mut out = labels.to_vec();
    let mut done = vec![false; w * h];
    let mut queue = VecDeque::new();
    let mut counts = ImageInstanceCounts {
        building_pixels: labels.iter().filter(|&&l| l == building).count(),
        ..ImageInstanceCounts::default()
    };
    for (k, &(d, label)) in best.iter().enumerate() {
        if d.is_finite() {
            out[k] = label;
            done[k] = true;
            queue.push_back(k);
            counts.seed_pixels += 1;
        }
    }
    let wraps = matches!(camera, Camera::Equirectangular { .. });
    while let Some(k) = queue.pop_front() {
        let (row, col) = (k / w, k % w);
        let mut next = [None; 4];
        if col + 1 < w {
            next[0] = Some(k + 1);
        } else if wraps {
            next[0] = Some(row * w);
        }
        if col > 0 {
            next[1] = Some(k - 1);
        } else if wraps {
            next[1] = Some(row * w + w - 1);
        }
        if row + 1 < h {
            next[2] = Some(k + w);
        }
        if row > 0 {
            next[3] = Some(k - w);
        }
        for n in next.into_iter().flatten() {
            if !done[n] && labels[n] == building {
                done[n] = true;
                out[n] = out[k];
                queue.push_back(n);
            }
        }
    }
    counts.labelled_pixels = done.iter().filter(|&&d| d).count();
    Ok((out, counts))
}

/// The label table of a dataset whose instances of class `class` are
/// derived: every label of the source except those instances, in order, a
/// class label `class` if the source has none, then `instances` new instance
/// labels `<class>_0000`, ... Returns the table, the id of the class label,
/// the id of the first new instance and, per source id, its id in the new
/// table (the dropped instances map to the class label).
///
/// # Errors
/// [`InstanceError::InvalidOption`] when the table would exceed 65,536 labels.
pub fn derived_label_table(
    source: &LabelTable,
    class: &str,
    instances: usize,
) -> Result<(LabelTable, LabelId, LabelId, Vec<LabelId>), InstanceError> {
    let mut labels: Vec<Label> = Vec::new();
    let mut remap = vec![
        0 as LabelId;
        source
            .labels
            .iter()
            .map(|l| usize::from(l.id) + 1)
            .max()
            .unwrap_or(0)
    ];
    let mut dropped = Vec::new();
    let mut class_id = None;
    for l in &source.labels {
        if l.is_instance && l.class == class {
            dropped.push(l.id);
            continue;
        }
        let id = labels.len() as LabelId;
        if !l.is_instance && (l.class == class || l.name == class) && class_id.is_none() {
            class_id = Some(id);
        }
        remap[usize::from(l.id)] = id;
        labels.push(Label { id, ..l.clone() });
    }
    let class_id = if let Some(c) = class_id {
        c
    } else {
        let id = labels.len() as LabelId;
        labels.push(Label {
            id,
            name: class.to_string(),
            class: class.to_string(),
            is_instance: false,
            ignore: false,
        });
        id
    };
    for id in dropped {
        remap[usize::from(id)] = class_id;
    }
    if labels.len() + instances > usize::from(LabelId::MAX) + 1 {
        return Err(InstanceError::InvalidOption {
            name: "instances",
            value: instances.to_string(),
            reason: "too many instances for 16-bit label ids: raise link_m or min_points",
        });
    }
    let first = labels.len() as LabelId;
    for k in 0..instances {
        labels.push(Label {
            id: first + k as LabelId,
            name: format!("{class}_{k:04}"),
            class: class.to_string(),
            is_instance: true,
            ignore: false,
        });
    }
    Ok((LabelTable { labels }, class_id, first, remap))
}

/// Pixel counts of derived instances against true ones, accumulated over
/// images ([`InstanceComparison::add_image`]); the figures of issue 12.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InstanceComparison {
    /// `(derived, true)` → pixels, over the true instance pixels; `derived`
    /// is `None` where the pixel got no instance.
    pub pixels: HashMap<(Option<LabelId>, LabelId), u64>,
}

/// The summary of an [`InstanceComparison`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ComparisonSummary {
    /// Pixels of true instances.
    pub building_pixels: u64,
    /// Of those, pixels whose derived instance and true instance are each
    /// other's majority (one-to-one), as a fraction of `building_pixels`.
    pub one_to_one_fraction: f64,
    /// Pixels that got no derived instance, as a fraction.
    pub unlabelled_fraction: f64,
    /// True instances seen in the images.
    pub true_instances: usize,
    /// Derived instances seen on true instance pixels.
    pub derived_instances: usize,
    /// True instances matched one-to-one.
    pub matched_instances: usize,
    /// Over-segmentation: true instances split among two or more derived
    /// ones that each hold at least `share` of the true instance's pixels.
    pub over_segmented: usize,
    /// Under-segmentation: derived instances that merge two or more true
    /// ones, each at least `share` of the derived instance's pixels.
    pub under_segmented: usize,
    /// The share that counts, a fraction.
    pub share: f64,
}

impl InstanceComparison {
    /// Adds one image: `derived` and `truth` label ids of the same pixels;
    /// pixels whose true label is an instance (`truth_is_instance`) count.
    ///
    /// # Errors
    /// [`InstanceError::Mismatch`] when the images differ in size.
    pub fn add_image(
        &mut self,
        derived: &[LabelId],
        derived_is_instance: &[bool],
        truth: &[LabelId],
        truth_is_instance: &[bool],
    ) -> Result<(), InstanceError> {
        if derived.len() != truth.len() {
            return Err(InstanceError::Mismatch {
                what: "label images",
                reason: format!("{} derived pixels, {} true", derived.len(), truth.len()),
            });
        }
        let is = |mask: &[bool], l: LabelId| mask.get(usize::from(l)).copied().unwrap_or(false);
        for (&d, &t) in derived.iter().zip(truth) {
            if is(truth_is_instance, t) {
                let d = is(derived_is_instance, d).then_some(d);
                *self.pixels.entry((d, t)).or_default() += 1;
            }
        }
        Ok(())
    }

    /// The figures, with `share` the fraction that counts towards over- and
    /// under-segmentation (0.1 in docs/import.md).
    pub fn summary(&self, share: f64) -> ComparisonSummary {
        let mut by_true: HashMap<LabelId, Vec<(Option<LabelId>, u64)>> = HashMap::new();
        let mut by_derived: HashMap<LabelId, Vec<(LabelId, u64)>> = HashMap::new();
        let mut total = 0;
        let mut unlabelled = 0;
        for (&(d, t), &n) in &self.pixels {
            total += n;
            by_true.entry(t).or_default().push((d, n));
            match d {
                Some(d) => by_derived.entry(d).or_default().push((t, n)),
                None => unlabelled += n,
            }
        }
        let majority_true = |d: LabelId| {
            by_derived[&d]
                .iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
                .map(|x| x.0)
        };
        let mut one_to_one = 0;
        let mut matched = 0;
        let mut over = 0;
        for (&t, parts) in &by_true {
            let size: u64 = parts.iter().map(|p| p.1).sum();
            let labelled: Vec<_> = parts
                .iter()
                .filter_map(|&(d, n)| d.map(|d| (d, n)))
                .collect();
            if labelled
                .iter()
                .filter(|(_, n)| *n as f64 >= share * size as f64)
                .count()
                >= 2
            {
                over += 1;
            }
            if let Some(&(d, n)) = labelled
                .iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
                && majority_true(d) == Some(t)
            {
                one_to_one += n;
                matched += 1;
            }
        }
        let under = by_derived
            .values()
            .filter(|parts| {
                let size: u64 = parts.iter().map(|p| p.1).sum();
                parts
                    .iter()
                    .filter(|(_, n)| *n as f64 >= share * size as f64)
                    .count()
                    >= 2
            })
            .count();
        let frac = |n: u64| {
            if total == 0 {
                0.0
            } else {
                n as f64 / total as f64
            }
        };
        ComparisonSummary {
            building_pixels: total,
            one_to_one_fraction: frac(one_to_one),
            unlabelled_fraction: frac(unlabelled),
            true_instances: by_true.len(),
            derived_instances: by_derived.len(),
            matched_instances: matched,
            over_segmented: over,
            under_segmented: under,
            share,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the walls (and optionally the roof) of an axis-aligned box,
    /// on a regular grid of `spacing` metres.
    fn box_points(min: [f32; 3], max: [f32; 3], spacing: f32, roof: bool) -> Vec<Vector3<f32>> {
        let mut out = Vec::new();
        let steps = |a: f32, b: f32| ((b - a) / spacing).round() as usize;
        for k in 0..=steps(min[2], max[2]) {
            let z = min[2] + k as f32 * spacing;
            for i in 0..=steps(min[0], max[0]) {
                let x = min[0] + i as f32 * spacing;
                out.push(Vector3::new(x, min[1], z));
                out.push(Vector3::new(x, max[1], z));
            }
            for j in 1..steps(min[1], max[1]) {
                let y = min[1] + j as f32 * spacing;
                out.push(Vector3::new(min[0], y, z));
                out.push(Vector3::new(max[0], y, z));
            }
        }
        if roof {
            for i in 1..steps(min[0], max[0]) {
                for j in 1..steps(min[1], max[1]) {
                    out.push(Vector3::new(
                        min[0] + i as f32 * spacing,
                        min[1] + j as f32 * spacing,
                        max[2],
                    ));
                }
            }
        }
        out
    }

    fn cluster(points: &[Vector3<f32>], options: &InstanceOptions) -> Clustering {
        cluster_points(points, &vec![true; points.len()], options).unwrap()
    }

    #[test]
    fn separate_buildings_are_separate_instances() {
        let mut points = box_points([0.0, 0.0, 0.0], [10.0, 8.0, 12.0], 0.5, true);
        let first = points.len();
        points.extend(box_points([12.0, 0.0, 0.0], [20.0, 8.0, 9.0], 0.5, true));
        let c = cluster(&points, &InstanceOptions::default());
        assert_eq!(c.instances, 2);
        assert!((c.link_m - 1.5).abs() < 1e-6, "{}", c.link_m);
        assert!(
            c.instance_of[..first]
                .iter()
                .all(|&i| i == c.instance_of[0])
        );
        assert!(
            c.instance_of[first..]
                .iter()
                .all(|&i| i == c.instance_of[first])
        );
        assert_ne!(c.instance_of[0], c.instance_of[first]);
    }

    #[test]
    fn a_terrace_splits_at_the_eaves_step_and_a_tower_stays_on_its_base() {
        // Two houses sharing a wall at x = 10, eaves 9 m and 15 m, with roofs.
        let mut points = box_points([0.0, 0.0, 0.0], [10.0, 8.0, 9.0], 0.5, true);
        let first = points.len();
        points.extend(
            box_points([10.0, 0.0, 0.0], [18.0, 8.0, 15.0], 0.5, true)
                .into_iter()
                .filter(|p| p.x > 10.0),
        );
        let options = InstanceOptions {
            link_m: Some(1.0),
            ..InstanceOptions::default()
        };
        let c = cluster(&points, &options);
        assert_eq!(c.instances, 2, "{c:?}");
        assert!(c.terrace_cuts > 0);
        // The cut falls at a column boundary: the shared wall (x = 10, in
        // the column [10, 11) with the taller house's points) goes with the
        // taller house; everything left of it is the lower house.
        let left = c.instance_of[0];
        assert!(
            points[..first]
                .iter()
                .zip(&c.instance_of)
                .all(|(p, &i)| p.x >= 10.0 || i == left)
        );
        assert!(
            c.instance_of[first..]
                .iter()
                .all(|&i| i.is_some() && i != left)
        );
        // Without the rule the terrace is one instance.
        let off = InstanceOptions {
            terrace_step_m: 0.0,
            ..options.clone()
        };
        assert_eq!(cluster(&points, &off).instances, 1);

        // A base with a set-back tower standing on its roof: one building.
        let mut tower = box_points([0.0, 0.0, 0.0], [16.0, 12.0, 10.0], 0.5, true);
        tower.retain(|p| !(p.z == 10.0 && p.x > 4.0 && p.x < 12.0 && p.y > 3.0 && p.y < 9.0));
        tower.extend(box_points([4.0, 3.0, 10.0], [12.0, 9.0, 25.0], 0.5, true));
        assert_eq!(cluster(&tower, &options).instances, 1);
    }

    #[test]
    fn small_components_are_noise_and_options_are_checked() {
        let mut points = box_points([0.0, 0.0, 0.0], [10.0, 8.0, 12.0], 0.5, false);
        points.push(Vector3::new(50.0, 50.0, 1.0));
        let c = cluster(&points, &InstanceOptions::default());
        assert_eq!((c.instances, c.noise_points), (1, 1));
        assert_eq!(c.instance_of.last(), Some(&None));
        let bad = InstanceOptions {
            link_m: Some(-1.0),
            ..InstanceOptions::default()
        };
        assert!(matches!(
            cluster_points(&points, &vec![true; points.len()], &bad),
            Err(InstanceError::InvalidOption { name: "link_m", .. })
        ));
        assert!(matches!(
            cluster_points(&points, &[true], &InstanceOptions::default()),
            Err(InstanceError::Mismatch { .. })
        ));
    }

    #[test]
    fn image_pixels_take_the_nearest_visible_seed() {
        // A 16x8 panorama, identity pose: longitude 0 (forward, +z) is the
        // middle column. Building pixels: rows 2..6 of every column.
        let camera = Camera::equirectangular(16, 8);
        let (building, sky) = (3, 0);
        let mut labels = vec![sky; 16 * 8];
        for row in 2..6 {
            for col in 0..16 {
                labels[row * 16 + col] = building;
            }
        }
        // Instance 10 straight ahead at 5 m, instance 11 just right of
        // straight behind (the last column);
        // instance 12 straight ahead but at 20 m: hidden by 10.
        let points = vec![
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::new(0.01, 0.0, -5.0),
            Vector3::new(0.0, 0.0, 20.0),
        ];
        let ids = vec![Some(10), Some(11), Some(12)];
        let options = InstanceOptions {
            cell_px: Some(4),
            ..InstanceOptions::default()
        };
        let (out, counts) = derive_image_instances(
            &camera,
            &Pose::identity(),
            &labels,
            building,
            &points,
            &ids,
            &options,
        )
        .unwrap();
        assert_eq!(counts.building_pixels, 64);
        assert_eq!(counts.seed_pixels, 2);
        assert_eq!(counts.labelled_pixels, 64);
        assert!(out.iter().all(|&l| l != 12));
        // Ahead is column 8, behind is column 15: the flood wraps to 0.
        assert_eq!(out[4 * 16 + 8], 10);
        assert_eq!(out[4 * 16], 11);
        assert_eq!(out[4 * 16 + 15], 11);
        assert_eq!(out[4 * 16 + 5], 10);
        assert_eq!(out[0], sky);
    }

    #[test]
    fn the_label_table_keeps_classes_and_numbers_new_instances() {
        let source = LabelTable {
            labels: vec![
                Label {
                    id: 0,
                    name: "sky".into(),
                    class: "sky".into(),
                    is_instance: false,
                    ignore: false,
                },
                Label {
                    id: 1,
                    name: "building_0000".into(),
                    class: "building".into(),
                    is_instance: true,
                    ignore: false,
                },
                Label {
                    id: 2,
                    name: "road".into(),
                    class: "road".into(),
                    is_instance: false,
                    ignore: false,
                },
                Label {
                    id: 3,
                    name: "building_0001".into(),
                    class: "building".into(),
                    is_instance: true,
                    ignore: false,
                },
            ],
        };
        let (table, class, first, remap) = derived_label_table(&source, "building", 3).unwrap();
        assert_eq!((class, first), (2, 3));
        assert_eq!(remap, vec![0, 2, 1, 2]);
        assert_eq!(table.len(), 6);
        assert_eq!(table.instance_ids(), vec![3, 4, 5]);
        assert_eq!(table.labels[5].name, "building_0002");
    }

    #[test]
    fn comparison_counts_one_to_one_over_and_under_segmentation() {
        let derived_mask = [false, false, false, false, false, true, true, true];
        let truth_mask = [false, true, true, true];
        let mut c = InstanceComparison::default();
        // True 1: all derived 5 (one-to-one). True 2: split 6 / 7 (over).
        // True 3: derived 7 as well (7 merges 2 and 3: under).
        let truth = [1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 0];
        let derived = [5, 5, 5, 5, 6, 6, 7, 7, 7, 7, 7, 5];
        c.add_image(&derived, &derived_mask, &truth, &truth_mask)
            .unwrap();
        let s = c.summary(0.1);
        assert_eq!(s.building_pixels, 11);
        assert_eq!(s.true_instances, 3);
        assert_eq!(s.derived_instances, 3);
        assert_eq!(s.over_segmented, 1);
        assert_eq!(s.under_segmented, 1);
        // 1<->5 (4 px), 3<->7 (3 px; 7's majority is 3), 2's majority is 6
        // (tie 2/2 broken to the lower id) and 6's majority is 2: 2 px.
        assert_eq!(s.matched_instances, 3);
        assert!((s.one_to_one_fraction - 9.0 / 11.0).abs() < 1e-12);
    }
}

/// Options of [`derive_instances_dataset`].
#[derive(Debug, Clone)]
pub struct DeriveOptions {
    /// The class whose instances are derived (default `building`).
    pub class: String,
    /// Clustering and image labelling.
    pub instances: InstanceOptions,
    /// How the new targets are projected.
    pub targets: TargetOptions,
    /// Choose the splat radius from the cloud's density as `gucr import`
    /// does ([`super::dataset::choose_splat_radius`], measured on the
    /// derived instance pixels of sample frames) instead of
    /// `targets.splat_radius`: a sparse SfM cloud then still gives most
    /// instance pixels a target.
    pub auto_splat: bool,
}

impl Default for DeriveOptions {
    fn default() -> Self {
        Self {
            class: "building".into(),
            instances: InstanceOptions::default(),
            targets: TargetOptions::default(),
            auto_splat: false,
        }
    }
}

/// What [`derive_instances_dataset`] did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DeriveSummary {
    /// Frames written.
    pub frames: usize,
    /// Points of the class in the cloud.
    pub class_points: usize,
    /// Instances found.
    pub instances: usize,
    /// The link distance used, metres.
    pub link_m: f64,
    /// Class points left out as noise.
    pub noise_points: usize,
    /// Links the terrace rule cut.
    pub terrace_cuts: usize,
    /// Instance labels of the class in the source that were dropped.
    pub dropped_instances: usize,
    /// Pixels of the class over all frames.
    pub class_pixels: usize,
    /// Of those, pixels that got an instance.
    pub instance_pixels: usize,
    /// Pixels with a target (the new depth).
    pub target_pixels: usize,
    /// The splat radius of the new targets and how it was chosen.
    pub splat: SplatChoice,
    /// The comparison with a true dataset, if one was given.
    pub comparison: Option<ComparisonSummary>,
}

/// Errors of [`derive_instances_dataset`].
#[derive(Debug, thiserror::Error)]
pub enum DeriveError {
    /// Reading or writing a dataset failed; the message names the file.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// An option or the inputs are wrong.
    #[error(transparent)]
    Instances(#[from] InstanceError),
    /// The dataset cannot be used as it is; the message says what to do.
    #[error("{}: {reason}", path.display())]
    Unusable {
        /// The dataset folder.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
    /// Projecting targets failed (a degenerate pose).
    #[error("frame {frame:?}: {source}")]
    Geometry {
        /// The frame.
        frame: String,
        /// The geometric error.
        #[source]
        source: GeometryError,
    },
}

/// Derives the instances of `options.class` for a dataset (module docs) and
/// writes the result as a new dataset `out`: the same frames and poses, RGB
/// as PNG, label images with the derived instances, the cloud with its
/// points relabelled, and depth holding the new targets (as `gucr import`
/// stores them: [`super::dataset::targets_to_depth`]). Instance labels of
/// the class already in the source are dropped first (they become the
/// class), so a dataset with true instances can be used to measure the
/// derivation: pass it as `truth` and the summary holds the comparison
/// ([`InstanceComparison`], share 0.1).
///
/// `progress` is called once per frame written, from any thread.
///
/// # Errors
/// [`DeriveError`]: no point cloud, no pixel or point of the class, a
/// `truth` with other frames or size, an existing dataset at `out`, or a
/// file that cannot be read or written (named).
#[allow(
    clippy::too_many_lines,
    reason = "one pass per step of the documented pipeline (read, cluster, relabel, write), each with its own progress and error context"
)]
pub fn derive_instances_dataset(
    source: &Dataset,
    out: &Path,
    options: &DeriveOptions,
    truth: Option<&Dataset>,
    progress: &(dyn Fn() + Sync),
) -> Result<DeriveSummary, DeriveError> {
    let unusable = |reason: String| DeriveError::Unusable {
        path: source.root().to_path_buf(),
        reason,
    };
    let class = options.class.as_str();
    let known_class = source
        .labels()
        .labels
        .iter()
        .any(|l| l.class == class || l.name == class);
    if !known_class {
        let classes: std::collections::BTreeSet<&str> = source
            .labels()
            .labels
            .iter()
            .map(|l| l.class.as_str())
            .collect();
        return Err(unusable(format!(
            "the label table has no class {class:?} (classes: {}); pass --class with the name of \
             the building class",
            classes.into_iter().collect::<Vec<_>>().join(", ")
        )));
    }
    let Some(cloud) = source.load_point_cloud()? else {
        return Err(unusable(
            "the dataset has no points.ply; instances are clustered from the labelled point \
             cloud that `gucr import` writes"
                .into(),
        ));
    };
    if let Some(t) = truth {
        let same = t.len() == source.len()
            && t.camera() == source.camera()
            && t.frames()
                .iter()
                .zip(source.frames())
                .all(|(a, b)| a.name == b.name);
        if !same {
            return Err(DeriveError::Unusable {
                path: t.root().to_path_buf(),
                reason: format!(
                    "the truth dataset must have the frames and camera of {} ({} frames); pass \
                     the dataset the classes were taken from",
                    source.root().display(),
                    source.len()
                ),
            });
        }
    }
    let source_table = source.labels();
    let dropped = source_table
        .labels
        .iter()
        .filter(|l| l.is_instance && l.class == class)
        .count();
    // The class ids of the source (its class label and dropped instances).
    let mut is_class = vec![false; source_table.len()];
    for l in &source_table.labels {
        if l.class == class || l.name == class {
            is_class[usize::from(l.id)] = true;
        }
    }
    let is_building: Vec<bool> = cloud
        .labels
        .iter()
        .map(|&l| is_class[usize::from(l)])
        .collect();
    let class_points = is_building.iter().filter(|&&b| b).count();
    if class_points == 0 {
        return Err(unusable(format!(
            "no point of the cloud has class {class:?}; check the label table and that the \
             label images mark the buildings"
        )));
    }
    let clustering = cluster_points(&cloud.positions, &is_building, &options.instances)?;
    let (table, class_id, first, remap) =
        derived_label_table(source_table, class, clustering.instances)?;
    let instance_label: Vec<Option<LabelId>> = clustering
        .instance_of
        .iter()
        .map(|k| k.map(|k| first + k as LabelId))
        .collect();
    let point_labels: Vec<LabelId> = cloud
        .labels
        .iter()
        .zip(&instance_label)
        .map(|(&l, k)| k.unwrap_or(remap[usize::from(l)]))
        .collect();
    let new_cloud = crate::pointcloud::PointCloud {
        positions: cloud.positions.clone(),
        colours: cloud.colours.clone(),
        labels: point_labels.clone(),
    };
    let prepared = TargetCloud::new(&new_cloud.positions, &point_labels, &table.instance_mask())
        .map_err(|source| DeriveError::Geometry {
            frame: String::new(),
            source,
        })?;
    // Only the clustered points are candidates in the images.
    let (seed_points, seed_labels): (Vec<Vector3<f32>>, Vec<Option<LabelId>>) = cloud
        .positions
        .iter()
        .zip(&instance_label)
        .filter(|(_, l)| l.is_some())
        .map(|(p, l)| (*p, *l))
        .unzip();

    let info = source.info();
    let mut generator = match &info.generator {
        serde_json::Value::Object(_) => info.generator.clone(),
        serde_json::Value::Null => serde_json::json!({}),
        other => serde_json::json!({ "source_generator": other }),
    };
    generator["instances"] = serde_json::json!({
        "from": "gucr instances: class labels + point-cloud clustering",
        "source_dataset": source.root().display().to_string(),
        "class": class,
        "link_m": clustering.link_m,
        "terrace_step_m": options.instances.terrace_step_m,
        "min_points": options.instances.min_points,
        "instances": clustering.instances,
        "gucr_version": env!("CARGO_PKG_VERSION"),
    });
    let camera = source.camera();
    let derive_frame = |i: usize| -> Result<(Vec<LabelId>, ImageInstanceCounts), DeriveError> {
        let labels = source.load_labels(i)?;
        let classes: Vec<LabelId> = labels.data.iter().map(|&l| remap[usize::from(l)]).collect();
        Ok(derive_image_instances(
            camera,
            &source.frames()[i].camera_from_world,
            &classes,
            class_id,
            &seed_points,
            &seed_labels,
            &options.instances,
        )?)
    };
    let splat = if options.auto_splat {
        let picks: Vec<usize> = if source.len() <= AUTO_SPLAT_FRAMES {
            (0..source.len()).collect()
        } else {
            (0..AUTO_SPLAT_FRAMES)
                .map(|k| k * (source.len() - 1) / (AUTO_SPLAT_FRAMES - 1))
                .collect()
        };
        let samples = picks
            .iter()
            .map(|&i| derive_frame(i).map(|(labels, _)| (i, labels)))
            .collect::<Result<Vec<_>, _>>()?;
        choose_splat_radius(&prepared, camera, samples.len(), |k| {
            let (i, labels) = &samples[k];
            let frame = &source.frames()[*i];
            Ok((frame.name.clone(), frame.camera_from_world, labels.clone()))
        })
        .map_err(|e| match e {
            ConvertError::Geometry { shot, source } => DeriveError::Geometry {
                frame: shot,
                source,
            },
            other => DeriveError::Unusable {
                path: source.root().to_path_buf(),
                reason: other.to_string(),
            },
        })?
    } else {
        SplatChoice::given(camera, options.targets.splat_radius)
    };
    generator["splat"] = serde_json::to_value(&splat).unwrap_or(serde_json::Value::Null);
    let target_options = TargetOptions {
        splat_radius: splat.radius,
    };
    let writer = DatasetWriter::create(
        out,
        DatasetSpec {
            name: info.name.clone(),
            description: format!("{} (instances derived from class labels)", info.description),
            camera: *source.camera(),
            labels: table.clone(),
            image_format: ImageFormat::Png,
            depth_encoding: info.depth_encoding,
            generator,
        },
    )?;
    let derived_mask = table.instance_mask();
    let truth_masks = truth.map(|t| {
        let mut m = t.labels().instance_mask();
        for l in &t.labels().labels {
            if l.class != class {
                m[usize::from(l.id)] = false;
            }
        }
        m
    });
    type PerFrame = (ImageInstanceCounts, usize, Option<InstanceComparison>);
    let per_frame: Vec<PerFrame> = (0..source.len())
        .into_par_iter()
        .map(|i| -> Result<PerFrame, DeriveError> {
            let frame = &source.frames()[i];
            let (width, height) = (camera.width(), camera.height());
            let (derived, counts) = derive_frame(i)?;
            let targets = prepared
                .project(camera, &frame.camera_from_world, &derived, &target_options)
                .map_err(|source| DeriveError::Geometry {
                    frame: frame.name.clone(),
                    source,
                })?;
            let depth = targets_to_depth(&targets, &frame.camera_from_world.centre_in_world());
            let rgb = source.load_rgb(i)?;
            let comparison = match (truth, &truth_masks) {
                (Some(t), Some(mask)) => {
                    let true_labels = t.load_labels(i)?;
                    let mut c = InstanceComparison::default();
                    c.add_image(&derived, &derived_mask, &true_labels.data, mask)?;
                    Some(c)
                }
                _ => None,
            };
            let plane = Plane {
                width,
                height,
                data: derived,
            };
            writer.write_frame(&frame.name, &rgb, &plane, &depth)?;
            progress();
            Ok((counts, targets.counts.target_pixels, comparison))
        })
        .collect::<Result<_, _>>()?;
    writer.finish(source.frames(), Some(&new_cloud))?;
    let mut summary = DeriveSummary {
        frames: source.len(),
        class_points,
        instances: clustering.instances,
        link_m: clustering.link_m,
        noise_points: clustering.noise_points,
        terrace_cuts: clustering.terrace_cuts,
        dropped_instances: dropped,
        class_pixels: 0,
        instance_pixels: 0,
        target_pixels: 0,
        splat,
        comparison: None,
    };
    let mut total = truth.map(|_| InstanceComparison::default());
    for (counts, targets, comparison) in per_frame {
        summary.class_pixels += counts.building_pixels;
        summary.instance_pixels += counts.labelled_pixels;
        summary.target_pixels += targets;
        if let (Some(total), Some(c)) = (total.as_mut(), comparison) {
            for (k, n) in c.pixels {
                *total.pixels.entry(k).or_default() += n;
            }
        }
    }
    summary.comparison = total.map(|c| c.summary(COMPARISON_SHARE));
    Ok(summary)
}

/// The share of an instance's pixels that counts towards over- and
/// under-segmentation in [`derive_instances_dataset`]'s comparison.
pub const COMPARISON_SHARE: f64 = 0.1;
