//! Errors of the viewer: each names the file and says what to do.

use std::path::PathBuf;

use gucr_core::dataset::DatasetError;
use gucr_core::map::MapError;
use gucr_core::ply::PlyError;

/// Why a scene could not be loaded or rendered.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The map could not be opened (missing, truncated, corrupt); the inner
    /// error names the file and the section.
    #[error("cannot open the map: {0}")]
    Map(#[from] MapError),
    /// A dataset folder (ground truth, database) could not be opened.
    #[error("cannot open the dataset {path}: {source}")]
    Dataset {
        /// The dataset folder.
        path: PathBuf,
        /// What went wrong.
        source: DatasetError,
    },
    /// The cumulative point cloud of a results folder could not be read.
    #[error("cannot read the predicted points: {0}")]
    Ply(#[from] PlyError),
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// A results file is not what `gucr localise --out` writes.
    #[error("{path}: {message}")]
    BadResults {
        /// The file.
        path: PathBuf,
        /// What is wrong, and the fix.
        message: String,
    },
    /// A results file could not be read by the core's reader (a line
    /// that is not a query record names its line).
    #[error("{0}; is this a results folder of `gucr localise --out`?")]
    Results(#[from] gucr_core::results::ResultsError),
    /// The results were not made with this map.
    #[error(
        "{path} was not made with the map {map}: {reason}; pass the map that `gucr localise --map` used"
    )]
    WrongMap {
        /// The results file.
        path: PathBuf,
        /// The map given to the viewer.
        map: PathBuf,
        /// Why we think so.
        reason: String,
    },
    /// No GPU adapter or device (not even a software one).
    #[error(
        "no GPU adapter for off-screen rendering ({0}); install a software one: apt-get install mesa-vulkan-drivers libvulkan1"
    )]
    NoGpu(String),
    /// Rendering or reading the frame back failed.
    #[error("rendering failed: {0}")]
    Render(String),
    /// The image could not be written.
    #[error("cannot write the image {path}: {message}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A bad argument (camera spec, size).
    #[error("{0}")]
    Argument(String),
}
