//! `run.json`: what a batch was run with.

use std::fs::{self, File};
use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{RUN_JSON, ResultsError, io_error};

/// What `run.json` records: a resumed batch must match it exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// `oracle` or `network`.
    pub mode: String,
    /// The map file as given.
    pub map: String,
    /// CRC-32 of the whole map file (another map with the same name is refused).
    pub map_crc32: u32,
    /// The seed of the city the map was built from, when it records one.
    pub map_city_seed: Option<serde_json::Value>,
    /// The queries as given.
    pub queries: String,
    /// Their names in batch order.
    pub query_names: Vec<String>,
    /// Every option that changes a result.
    pub options: serde_json::Value,
}

impl RunManifest {
    /// The CRC-32 of a file.
    pub fn file_crc32(path: &Path) -> Result<u32, ResultsError> {
        let mut f =
            File::open(path).map_err(io_error(format!("cannot open {}", path.display())))?;
        let mut h = crc32fast::Hasher::new();
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = f
                .read(&mut buf)
                .map_err(io_error(format!("cannot read {}", path.display())))?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
        }
        Ok(h.finalize())
    }

    /// Reads `dir/run.json`.
    pub fn read(dir: &Path) -> Result<Self, ResultsError> {
        let path = dir.join(RUN_JSON);
        let text = fs::read_to_string(&path).map_err(io_error(format!(
            "cannot read {}: not a results folder of `gucr localise` (or one from before run manifests)",
            path.display()
        )))?;
        serde_json::from_str(&text).map_err(|source| ResultsError::BadManifest { path, source })
    }

    /// The first difference between two manifests, in words.
    pub fn difference(&self, other: &Self) -> String {
        if self.mode != other.mode {
            format!("mode {} against {}", self.mode, other.mode)
        } else if self.map_crc32 != other.map_crc32 {
            format!("map {} against {}", self.map, other.map)
        } else if self.query_names != other.query_names {
            format!("queries {} against {}", self.queries, other.queries)
        } else {
            format!("options {} against {}", self.options, other.options)
        }
    }
}
