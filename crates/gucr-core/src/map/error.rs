//! The error type of the map module.

use std::path::PathBuf;

use thiserror::Error;

use crate::error::GeometryError;
use crate::labels::LabelId;

/// What `gucr` tells users to do with a damaged map file.
const REBUILD: &str = "copy the file again or rebuild it with `gucr map build`";

/// Errors of whitening, cuboid fitting, cuboid ray casting and `.gmap` files.
///
/// Each variant documents when it happens and what a caller can do about it.
/// File errors name the file and, where one is to blame, the section.
#[derive(Debug, Error)]
pub enum MapError {
    /// An option is outside its valid range (a negative minimum standard
    /// deviation, an outlier fraction of one half or more, ...). Fix the option.
    #[error("invalid option {name}: {reason}")]
    InvalidOption {
        /// The option.
        name: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// Two inputs that must have one entry per point (or pixel) do not, e.g. a
    /// point cloud with fewer labels than positions. Fix the producer.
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
    /// An input holds NaN or infinity where a finite number is needed.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The first offending index.
        index: usize,
    },
    /// An image-sized array does not match the camera's size.
    #[error("wrong shape for {what}: expected {expected}, got {actual}")]
    WrongShape {
        /// Which array.
        what: &'static str,
        /// What was expected.
        expected: String,
        /// What was given.
        actual: String,
    },
    /// A camera or another geometric input is invalid (see [`GeometryError`]).
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// A dataset file could not be read or written (see
    /// [`DatasetError`](crate::dataset::DatasetError); the message names the file).
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// A cuboid was asked for from no points (an instance of the label table
    /// that no point of the cloud carries). Leave the instance out.
    #[error("instance {label} has no points to fit a cuboid to")]
    NoPoints {
        /// The instance.
        label: LabelId,
    },
    /// Map contents given to the builder are inconsistent: label ids not dense,
    /// statistics for a label that is not an instance, two cuboids for one
    /// label, a zero-sized network input, ... The message says which.
    #[error("invalid map content ({what}): {reason}")]
    InvalidContent {
        /// Which part of the map.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// Reading, writing or renaming a file failed (missing file, permissions,
    /// disk full). The message names the file and the operating system's reason.
    #[error("cannot {action} {}: {source}", path.display())]
    Io {
        /// What was being done: `open`, `read`, `write`, `rename to`...
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the `.gmap` magic bytes: it is some other
    /// kind of file. Pass a map written by `gucr map build`.
    #[error(
        "{} is not a .gmap map file (it starts with {found}); pass a map written by `gucr map build`",
        path.display()
    )]
    NotAGmap {
        /// The file.
        path: PathBuf,
        /// Its first bytes, hex.
        found: String,
    },
    /// The file was written by a newer gucr with a format version this one
    /// cannot read. Update gucr, or rebuild the map with this version.
    #[error(
        "{} has .gmap format version {version} but this gucr reads versions up to {supported}; \
         update gucr or rebuild the map with this version's `gucr map build`",
        path.display()
    )]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version found in the file.
        version: u32,
        /// The newest version this build reads.
        supported: u32,
    },
    /// The file is shorter than its header says: an interrupted copy or
    /// download. `section` is the first part that is cut off.
    #[error(
        "{} is truncated: section `{section}` needs bytes up to {needed} but the file has {actual}; {REBUILD}",
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// The first section (or `header`, `manifest`) that is cut off.
        section: String,
        /// The byte count the section needs the file to have.
        needed: u64,
        /// The file's actual length.
        actual: u64,
    },
    /// A checksum does not match or the structure is broken: the bytes of
    /// `section` were damaged after writing.
    #[error("{} is corrupt in section `{section}`: {reason}; {REBUILD}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The damaged section (`header`, `manifest`, a data section, or
        /// `padding after <section>`).
        section: String,
        /// What does not match.
        reason: String,
    },
    /// A section that every map must have is absent.
    #[error("{} lacks the required section `{section}`; {REBUILD}", path.display())]
    MissingSection {
        /// The file.
        path: PathBuf,
        /// The missing section.
        section: String,
    },
    /// A section's checksum is right but its content is not what the format
    /// requires (wrong dtype or shape, invalid JSON, inconsistent labels):
    /// the file was written by a buggy or foreign writer.
    #[error("{} has an invalid section `{section}`: {reason}; {REBUILD}", path.display())]
    InvalidSection {
        /// The file.
        path: PathBuf,
        /// The section.
        section: String,
        /// What is wrong.
        reason: String,
    },
    /// The map embeds an ONNX network but not the `network.contract` section
    /// that says how to feed it and read its output (a map written before
    /// contracts were stored, or by a foreign writer).
    #[error(
        "{} holds a network (`network.onnx`) without its contract (`network.contract`); \
         rebuild the map (`gucr map build`) and put the network in with its contract \
         (`gucr map add-network MAP --onnx model.onnx --contract contract.json --out NEW.gmap`)",
        path.display()
    )]
    NetworkWithoutContract {
        /// The file.
        path: PathBuf,
    },
    /// `.gmap` arrays are little-endian and read in place; this host is
    /// big-endian. Read the file with the Python reader instead.
    #[error("reading .gmap files in place needs a little-endian host")]
    BigEndianHost,
}

impl MapError {
    pub(crate) fn content(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidContent {
            what: what.into(),
            reason: reason.into(),
        }
    }
}

/// Checks that `a` and `b` have the same length.
pub(crate) fn check_same_len(
    what_a: &'static str,
    len_a: usize,
    what_b: &'static str,
    len_b: usize,
) -> Result<(), MapError> {
    if len_a == len_b {
        Ok(())
    } else {
        Err(MapError::MismatchedLengths {
            what_a,
            len_a,
            what_b,
            len_b,
        })
    }
}
