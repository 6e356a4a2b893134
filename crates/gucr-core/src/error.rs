//! Typed errors of the pose engine and the core.
//!
//! Each variant documents when it happens and what a caller can do about it.

use thiserror::Error;

/// Errors of the geometric core (cameras, solvers, RANSAC, unwhitening).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    /// Fewer correspondences than the estimator needs.
    ///
    /// Happens when an image has too few instance pixels (all sky, say) or a
    /// confidence filter removed nearly everything. Nothing to retry: report
    /// the query as failed.
    #[error("too few correspondences: {required} needed, {actual} given")]
    InsufficientCorrespondences {
        /// How many the estimator needs.
        required: usize,
        /// How many were given.
        actual: usize,
    },
    /// Two inputs that must have one entry per correspondence do not.
    #[error("mismatched lengths: {what_a} has {len_a} entries, {what_b} has {len_b}")]
    MismatchedLengths {
        /// Name of the first input.
        what_a: &'static str,
        /// Its length.
        len_a: usize,
        /// Name of the second input.
        what_b: &'static str,
        /// Its length.
        len_b: usize,
    },
    /// An input holds NaN or infinity (or a zero-length bearing vector).
    #[error("non-finite input: {what} at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The first offending index.
        index: usize,
    },
    /// The points do not determine a pose: all coincident or collinear.
    #[error("degenerate configuration: {reason}")]
    Degenerate {
        /// What is degenerate.
        reason: &'static str,
    },
    /// RANSAC found no model with enough support.
    #[error("no consensus: best model has {best_inliers} inliers of {total}, {min_inliers} needed")]
    NoConsensus {
        /// Inliers of the best model found (0 when no model was found at all).
        best_inliers: usize,
        /// Number of correspondences.
        total: usize,
        /// The minimum accepted.
        min_inliers: usize,
    },
    /// RANSAC found a pose, but its consensus is no stronger than what the
    /// same correspondences give with their points shuffled: the predictions
    /// fit the pixels no better than chance (a blank or noise image). See
    /// [`crate::localise::LocaliseOptions::min_consensus_over_chance`].
    #[error(
        "not localised: {inliers} inliers, against {chance} when the same correspondences are shuffled \
         ({ratio:.2}x; a pose needs {min_ratio}x): the predictions fit the pixels no better than \
         chance (a blank or noise image, or a network that does not know this place)"
    )]
    NotLocalised {
        /// Inliers of the pose found.
        inliers: usize,
        /// Inliers of a model RANSAC finds on the shuffled correspondences
        /// (scaled to all): the first above `inliers / min_ratio`, or, for a
        /// pose under `min_ratio` times the minimum support, the best one.
        chance: usize,
        /// `inliers / max(chance, min_inliers)`.
        ratio: f64,
        /// The ratio required.
        min_ratio: f64,
    },
    /// An option is outside its valid range.
    #[error("invalid option {name}: {reason}")]
    InvalidOption {
        /// The option.
        name: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// Arrays of a whole image do not have the expected shape.
    #[error("wrong shape for {what}: expected {expected}, got {actual}")]
    WrongShape {
        /// Which array.
        what: &'static str,
        /// What was expected.
        expected: String,
        /// What was given.
        actual: String,
    },
}

/// Checks that `a` and `b` have the same length.
pub(crate) fn check_same_len(
    what_a: &'static str,
    len_a: usize,
    what_b: &'static str,
    len_b: usize,
) -> Result<(), GeometryError> {
    if len_a == len_b {
        Ok(())
    } else {
        Err(GeometryError::MismatchedLengths {
            what_a,
            len_a,
            what_b,
            len_b,
        })
    }
}
