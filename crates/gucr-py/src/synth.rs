//! `gucr.synth`: the synthetic city and its datasets (`gucr synth`).

use std::path::{Path, PathBuf};

use gucr_core::dataset::ImageFormat;
use gucr_core::synth::{Preset, generate};
use pyo3::exceptions::PyFileExistsError;
use pyo3::prelude::*;

use crate::errors;

/// The dataset folders `gucr synth` writes under its output folder.
const SETS: [&str; 5] = [
    "database",
    "queries/track",
    "queries/missing",
    "queries/othercam",
    "queries/yaw",
];

fn remove_old(out: &Path) -> PyResult<()> {
    for set in SETS {
        let dir = out.join(set);
        if dir.join("dataset.json").is_file() || dir.join("images").is_dir() {
            std::fs::remove_dir_all(&dir).map_err(|e| {
                errors::GucrError::new_err(format!(
                    "cannot remove the old dataset {}: {e}",
                    dir.display()
                ))
            })?;
        }
    }
    Ok(())
}

/// Generates a SceneCity-like synthetic city and writes its datasets under
/// `out`: `database/` and `queries/{track,missing,othercam,yaw}/`, as
/// `gucr synth` does (same options, same bytes for the same seed).
///
/// `preset`: `"tiny"` (tests), `"small"`, `"large"` or `"xlarge"` (10,000
/// buildings, for scale tests); `width`/`height`,
/// `database_frames`, `query_frames`, `point_density` (map points per m² of
/// building surface) and `jpeg` (quality 1-100 for JPEG instead of PNG)
/// override the preset. Refuses to write over existing datasets unless
/// `overwrite=True`. Returns the summary (a dict: buildings, frames, bytes,
/// timings of each set).
#[pyfunction]
#[pyo3(signature = (out, *, preset = "small", seed = 0, width = None, height = None, database_frames = None, query_frames = None, point_density = None, jpeg = None, overwrite = false))]
#[allow(clippy::too_many_arguments)] // Python keyword arguments
pub fn synth<'py>(
    py: Python<'py>,
    out: PathBuf,
    preset: &str,
    seed: u64,
    width: Option<u32>,
    height: Option<u32>,
    database_frames: Option<usize>,
    query_frames: Option<usize>,
    point_density: Option<f64>,
    jpeg: Option<u8>,
    overwrite: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let preset: Preset = preset.parse().map_err(errors::value)?;
    let mut config = preset.config();
    match (width, height) {
        (None, None) => {}
        (Some(w), h) => config = config.with_resolution(w, h.unwrap_or(w / 2)),
        (None, Some(_)) => return Err(errors::value("height needs width")),
    }
    if let Some(n) = database_frames {
        config.database_frames = n;
    }
    if let Some(n) = query_frames {
        config.query_frames = n;
    }
    if let Some(d) = point_density {
        config.point_density_per_m2 = d;
    }
    if let Some(q) = jpeg {
        config.image_format = ImageFormat::Jpeg { quality: q };
    }
    config
        .validate()
        .map_err(|e| errors::value(e.to_string()))?;
    if overwrite {
        remove_old(&out)?;
    } else if let Some(set) = SETS
        .iter()
        .map(|s| out.join(s))
        .find(|d| d.join("dataset.json").is_file())
    {
        return Err(PyFileExistsError::new_err(format!(
            "{} holds a dataset already; pass overwrite=True to replace it",
            set.display()
        )));
    }
    let summary = py
        .detach(move || {
            generate(&config, seed, &out, &|_, _| {})
                .map_err(|e| format!("cannot write the synthetic city to {}: {e}", out.display()))
        })
        .map_err(errors::GucrError::new_err)?;
    crate::json::to_python(py, &summary)
}
