//! Label images and labelling the 3D points of a reconstruction.
//!
//! # Label images
//! A label image ([`LabelImage`], the dataset's `Plane<LabelId>`) holds one
//! [`LabelId`] per pixel. [`read_label_png`] reads single-channel PNGs,
//! 16-bit (any id) or 8-bit (ids up to 255); [`read_label_png_for`] also
//! checks the size against the shot's camera. Colour-coded (RGB) label
//! images must be converted to ids first ([`crate::palette`], `gucr labels
//! convert`); JPEG is refused because lossy compression changes label values.
//!
//! # Point labels by voting
//! SfM points come unlabelled. [`label_points`] gives each point the
//! majority label of the pixels it is seen at:
//!
//! * **Tracks** (COLMAP, or OpenSfM with `tracks.csv`): every observation of
//!   a point votes with the label under its keypoint in that image. This is
//!   exact visibility: the feature was detected there.
//! * **Projection** (points without a track): the point is projected into
//!   every image with its pose and votes where it is *visible*. Visibility
//!   comes from the points themselves: the image is divided into square
//!   cells ([`LabelVoteOptions::visibility_cell`], by default sized so that
//!   a cell holds about four points), and a point is visible in an image
//!   when its distance is within [`LabelVoteOptions::depth_tolerance`]
//!   (relative) of the closest point in its cell, so points hidden behind a
//!   nearer surface do not vote. Surfaces seen at grazing angles (the road
//!   far from the camera) span a wide range of distances within one cell
//!   and mostly fail this test: they get fewer votes, not wrong ones.
//!
//! With [`VoteSource::Auto`] (the default) points with a track use it and
//! the others are projected. Labels in [`LabelVoteOptions::ignore`] (void,
//! unlabelled) do not vote. The winner needs at least
//! [`LabelVoteOptions::min_votes`] votes and more than
//! [`LabelVoteOptions::min_agreement`] of them; otherwise the point stays
//! unlabelled (`None`). Ties go to the lower label id, and then fail the
//! agreement test unless `min_agreement < 0.5`.
//!
//! Images are fed one at a time ([`LabelVoter::add_image`]), so a dataset
//! never has to hold all its label images in memory.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::{ImportError, Reconstruction, Shot};
use crate::camera::Camera;
use crate::dataset::{LabelPngFailure, decode_label_png};
use crate::error::GeometryError;
use crate::labels::LabelId;
use crate::targets::{Landing, Projector};

pub use crate::dataset::LabelImage;

/// Reads a label image: a single-channel 16-bit or 8-bit PNG (the one
/// decoder of [`crate::dataset`]).
///
/// # Errors
/// [`ImportError::Missing`] for a missing file, [`ImportError::Image`] for
/// an undecodable one, [`ImportError::LabelImage`] for a JPEG, a colour
/// image or an empty one.
pub fn read_label_png(path: &Path) -> Result<LabelImage, ImportError> {
    decode_label_png(path).map_err(|failure| match failure {
        LabelPngFailure::Open(e) => ImportError::open(path, "a label PNG", e),
        LabelPngFailure::Decode(source) => ImportError::Image {
            path: path.to_path_buf(),
            action: "decode",
            source,
        },
        other => ImportError::LabelImage {
            path: path.to_path_buf(),
            reason: other.reason(),
        },
    })
}

/// Reads a label PNG and checks that its size is the camera's.
///
/// # Errors
/// As [`read_label_png`], and [`ImportError::LabelImage`] for another size.
pub fn read_label_png_for(path: &Path, camera: &Camera) -> Result<LabelImage, ImportError> {
    let image = read_label_png(path)?;
    if (image.width, image.height) != (camera.width(), camera.height()) {
        return Err(ImportError::LabelImage {
            path: path.to_path_buf(),
            reason: format!(
                "is {}x{} but its camera is {}x{}: label images must have the size of the \
                 images the reconstruction was made from (resize with nearest-neighbour \
                 sampling: `gucr labels convert --size {}x{}`)",
                image.width,
                image.height,
                camera.width(),
                camera.height(),
                camera.width(),
                camera.height()
            ),
        });
    }
    Ok(image)
}

/// Writes a label image as a 16-bit single-channel PNG.
///
/// # Errors
/// [`ImportError::Io`] when the file cannot be written.
pub fn write_label_png(image: &LabelImage, path: &Path) -> Result<(), ImportError> {
    let bytes = crate::dataset::encode_u16_png(image);
    std::fs::write(path, bytes).map_err(|e| ImportError::io(path, "write", e))
}

/// The label image of a shot in a folder of label PNGs: the image name with
/// its extension replaced by `.png` (`street/0001.jpg` becomes
/// `<dir>/street/0001.png`).
pub fn label_path(dir: &Path, shot: &Shot) -> PathBuf {
    dir.join(Path::new(&shot.name).with_extension("png"))
}

/// Which observations vote for a point's label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VoteSource {
    /// Tracks for points that have one, projection for the others.
    #[default]
    Auto,
    /// Only track observations (points without a track get no vote).
    Tracks,
    /// Only projection, even for points with a track.
    Projection,
}

/// Options of [`label_points`] and [`LabelVoter`].
#[derive(Debug, Clone, PartialEq)]
pub struct LabelVoteOptions {
    /// Which observations vote.
    pub source: VoteSource,
    /// Label values that do not vote (void, unlabelled). Default: none.
    pub ignore: Vec<LabelId>,
    /// The fewest votes a label needs. Default 1.
    pub min_votes: u32,
    /// The winner needs more than this share of the votes. Default 0.5 (a
    /// strict majority).
    pub min_agreement: f64,
    /// Side of the visibility cells in pixels (projection only). `None`
    /// (the default) picks it per image from the point density:
    /// `sqrt(4 · pixels / points landing in the image)`, clamped to
    /// `1..=32`, so that a cell holds about four points on average.
    pub visibility_cell: Option<u32>,
    /// A projected point is visible when its distance is at most
    /// `(1 + depth_tolerance)` times the closest in its cell. Default 0.1.
    pub depth_tolerance: f64,
    /// Points farther than this from a camera (world units) do not vote in
    /// it (projection only). Default: no limit.
    pub max_distance: f64,
}

impl Default for LabelVoteOptions {
    fn default() -> Self {
        Self {
            source: VoteSource::Auto,
            ignore: Vec::new(),
            min_votes: 1,
            min_agreement: 0.5,
            visibility_cell: None,
            depth_tolerance: 0.1,
            max_distance: f64::INFINITY,
        }
    }
}

impl LabelVoteOptions {
    fn validate(&self) -> Result<(), GeometryError> {
        let bad = |name, reason: String| Err(GeometryError::InvalidOption { name, reason });
        if self.visibility_cell == Some(0) {
            return bad("visibility_cell", "must be at least 1 pixel".into());
        }
        if !(self.depth_tolerance >= 0.0 && self.depth_tolerance.is_finite()) {
            return bad(
                "depth_tolerance",
                format!("must be finite and >= 0, got {}", self.depth_tolerance),
            );
        }
        if !(0.0..1.0).contains(&self.min_agreement) {
            return bad(
                "min_agreement",
                format!("must be in [0, 1), got {}", self.min_agreement),
            );
        }
        if self.max_distance.is_nan() || self.max_distance <= 0.0 {
            return bad(
                "max_distance",
                format!("must be positive, got {}", self.max_distance),
            );
        }
        Ok(())
    }
}

/// Vote counts of one point: two labels inline, more on the heap.
#[derive(Debug, Clone, Default)]
struct Votes {
    inline: [(LabelId, u32); 2],
    more: Vec<(LabelId, u32)>,
}

impl Votes {
    #[inline]
    fn add(&mut self, label: LabelId) {
        for slot in &mut self.inline {
            if slot.1 == 0 {
                *slot = (label, 1);
                return;
            }
            if slot.0 == label {
                slot.1 += 1;
                return;
            }
        }
        match self.more.iter_mut().find(|s| s.0 == label) {
            Some(slot) => slot.1 += 1,
            None => self.more.push((label, 1)),
        }
    }

    /// (winner, its votes, all votes); ties go to the lower label.
    fn tally(&self) -> Option<(LabelId, u32, u32)> {
        let all = self.inline.iter().chain(&self.more).filter(|s| s.1 > 0);
        let total = all.clone().map(|s| s.1).sum();
        all.max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
            .map(|&(label, votes)| (label, votes, total))
    }
}

/// The result of voting.
#[derive(Debug, Clone, PartialEq)]
pub struct PointLabels {
    /// The label of each point, `None` where the vote failed.
    pub labels: Vec<Option<LabelId>>,
    /// Votes for the winning label, per point.
    pub winner_votes: Vec<u32>,
    /// All votes cast, per point.
    pub total_votes: Vec<u32>,
    /// Points labelled.
    pub labelled: usize,
    /// Points without any vote.
    pub unseen: usize,
    /// Points with votes but too few or no clear majority.
    pub ambiguous: usize,
    /// Images that voted.
    pub images: usize,
}

/// Accumulates label votes for the points of a reconstruction, one image at
/// a time (see the module docs).
#[derive(Debug)]
pub struct LabelVoter<'a> {
    reconstruction: &'a Reconstruction,
    options: LabelVoteOptions,
    votes: Vec<Votes>,
    /// Per shot: (point, keypoint) of the track observations that vote.
    observations: Vec<Vec<(u32, u32)>>,
    /// Per point: whether it votes by projection.
    projected: Vec<bool>,
    positions: Vec<nalgebra::Vector3<f64>>,
    images: usize,
}

impl<'a> LabelVoter<'a> {
    /// A voter for the points of `reconstruction`.
    ///
    /// # Errors
    /// [`GeometryError::InvalidOption`] for invalid options.
    pub fn new(
        reconstruction: &'a Reconstruction,
        options: LabelVoteOptions,
    ) -> Result<Self, GeometryError> {
        options.validate()?;
        let n = reconstruction.points.len();
        let mut observations = vec![Vec::new(); reconstruction.shots.len()];
        let mut projected = vec![false; n];
        for (i, point) in reconstruction.points.iter().enumerate() {
            let by_track = match options.source {
                VoteSource::Tracks => true,
                VoteSource::Projection => false,
                VoteSource::Auto => !point.track.is_empty(),
            };
            if by_track {
                for obs in &point.track {
                    if let Some(list) = observations.get_mut(obs.shot as usize) {
                        list.push((i as u32, obs.keypoint));
                    }
                }
            } else {
                projected[i] = true;
            }
        }
        Ok(Self {
            reconstruction,
            options,
            votes: vec![Votes::default(); n],
            observations,
            projected,
            positions: reconstruction.points.iter().map(|p| p.position).collect(),
            images: 0,
        })
    }

    /// Adds the votes of shot `shot` with its label image.
    ///
    /// # Errors
    /// [`GeometryError::WrongShape`] when the label image does not have its
    /// camera's size, [`GeometryError::InvalidOption`] for an unknown shot
    /// or camera.
    #[allow(
        clippy::too_many_lines,
        reason = "the projection rule as one loop over points and splat pixels, kept together for the hot path"
    )]
    pub fn add_image(&mut self, shot: usize, labels: &LabelImage) -> Result<(), GeometryError> {
        let reconstruction = self.reconstruction;
        let Some(s) = reconstruction.shots.get(shot) else {
            return Err(GeometryError::InvalidOption {
                name: "shot",
                reason: format!(
                    "shot {shot} does not exist ({} shots)",
                    reconstruction.shots.len()
                ),
            });
        };
        let Some(camera) = reconstruction.camera_of(s) else {
            return Err(GeometryError::InvalidOption {
                name: "shot",
                reason: format!("shot {:?} has no camera {:?}", s.name, s.camera_id),
            });
        };
        if (labels.width, labels.height) != (camera.width(), camera.height()) {
            return Err(GeometryError::WrongShape {
                what: "label image",
                expected: format!(
                    "{}x{} (camera of {:?})",
                    camera.width(),
                    camera.height(),
                    s.name
                ),
                actual: format!("{}x{}", labels.width, labels.height),
            });
        }
        let ignore = &self.options.ignore;
        let votes_for = |label: LabelId| !ignore.contains(&label);

        // Track observations: the label under the keypoint.
        for &(point, keypoint) in &self.observations[shot] {
            let Some(kp) = s.keypoints.get(keypoint as usize) else {
                continue;
            };
            if kp.x >= 0.0 && kp.y >= 0.0 {
                let (col, row) = (kp.x as u32, kp.y as u32);
                if col < labels.width && row < labels.height {
                    let label = *labels.get(col, row);
                    if votes_for(label) {
                        self.votes[point as usize].add(label);
                    }
                }
            }
        }

        // Projection with visibility from the points' own depths.
        if self.projected.iter().any(|&p| p) {
            let projector = Projector::new(camera, &s.pose)?;
            let max_distance = self.options.max_distance;
            let landings: Vec<Option<(u32, u32, f32)>> = self
                .positions
                .par_iter()
                .with_min_len(4096)
                .map(|p| match projector.land(p) {
                    Landing::Pixel { col, row, distance } if distance <= max_distance => {
                        Some((col, row, distance as f32))
                    }
                    _ => None,
                })
                .collect();
            let landed = landings.iter().filter(|l| l.is_some()).count();
            let pixels = f64::from(camera.width()) * f64::from(camera.height());
            let cell = self.options.visibility_cell.unwrap_or_else(|| {
                (4.0 * pixels / landed.max(1) as f64)
                    .sqrt()
                    .round()
                    .clamp(1.0, 32.0) as u32
            });
            let cols = camera.width().div_ceil(cell) as usize;
            let rows = camera.height().div_ceil(cell) as usize;
            let cell_of = |col: u32, row: u32| (row / cell) as usize * cols + (col / cell) as usize;
            let nearest: Vec<AtomicU32> =
                (0..cols * rows).map(|_| AtomicU32::new(u32::MAX)).collect();
            landings.par_iter().with_min_len(4096).for_each(|landing| {
                if let Some((col, row, d)) = *landing {
                    nearest[cell_of(col, row)].fetch_min(d.to_bits(), Ordering::Relaxed);
                }
            });
            let tolerance = 1.0 + self.options.depth_tolerance as f32;
            self.votes
                .par_iter_mut()
                .zip(landings.par_iter())
                .zip(self.projected.par_iter())
                .with_min_len(4096)
                .for_each(|((votes, landing), &projected)| {
                    let Some((col, row, d)) = *landing else {
                        return;
                    };
                    if !projected {
                        return;
                    }
                    let closest =
                        f32::from_bits(nearest[cell_of(col, row)].load(Ordering::Relaxed));
                    if d <= closest * tolerance {
                        let label = *labels.get(col, row);
                        if votes_for(label) {
                            votes.add(label);
                        }
                    }
                });
        }
        self.images += 1;
        Ok(())
    }

    /// Decides the labels.
    pub fn finish(self) -> PointLabels {
        let n = self.votes.len();
        let mut out = PointLabels {
            labels: Vec::with_capacity(n),
            winner_votes: Vec::with_capacity(n),
            total_votes: Vec::with_capacity(n),
            labelled: 0,
            unseen: 0,
            ambiguous: 0,
            images: self.images,
        };
        for votes in &self.votes {
            match votes.tally() {
                None => {
                    out.labels.push(None);
                    out.winner_votes.push(0);
                    out.total_votes.push(0);
                    out.unseen += 1;
                }
                Some((label, winner, total)) => {
                    let accepted = winner >= self.options.min_votes
                        && f64::from(winner) > self.options.min_agreement * f64::from(total);
                    out.labels.push(accepted.then_some(label));
                    out.winner_votes.push(winner);
                    out.total_votes.push(total);
                    if accepted {
                        out.labelled += 1;
                    } else {
                        out.ambiguous += 1;
                    }
                }
            }
        }
        out
    }
}

/// Labels the points of a reconstruction by voting (see the module docs).
///
/// `load(index, shot)` returns the label image of a shot, or `None` to skip
/// it (an image that was not labelled). Typical use, with a folder of PNGs
/// named after the images:
///
/// ```no_run
/// # use gucr_core::import::{colmap, labels::{label_points, label_path, read_label_png_for, LabelVoteOptions}};
/// # fn main() -> Result<(), gucr_core::import::ImportError> {
/// let model = colmap::read("sparse/0".as_ref())?;
/// let dir = std::path::Path::new("labels");
/// let labels = label_points(&model, LabelVoteOptions::default(), |_, shot| {
///     let path = label_path(dir, shot);
///     let camera = model.camera_of(shot).expect("validated");
///     path.exists().then(|| read_label_png_for(&path, camera)).transpose()
/// })?;
/// let cloud = model.labelled_point_cloud(&labels.labels);
/// # Ok(()) }
/// ```
///
/// # Errors
/// Whatever `load` returns; [`ImportError::LabelImage`] naming the shot when
/// a label image does not fit its camera or the options are invalid.
pub fn label_points<F>(
    reconstruction: &Reconstruction,
    options: LabelVoteOptions,
    mut load: F,
) -> Result<PointLabels, ImportError>
where
    F: FnMut(usize, &Shot) -> Result<Option<LabelImage>, ImportError>,
{
    let mut voter = LabelVoter::new(reconstruction, options).map_err(|e| {
        ImportError::InvalidReconstruction {
            reason: format!("label voting: {e}"),
        }
    })?;
    for (i, shot) in reconstruction.shots.iter().enumerate() {
        if let Some(image) = load(i, shot)? {
            voter
                .add_image(i, &image)
                .map_err(|e| ImportError::LabelImage {
                    path: PathBuf::from(&shot.name),
                    reason: format!("label image of shot {:?}: {e}", shot.name),
                })?;
        }
    }
    Ok(voter.finish())
}
