//! The `.gmap` file: one versioned, self-describing map.
//!
//! A map holds everything localisation needs besides the query image: the
//! label table, per-instance whitening statistics, the camera model, the
//! network's input size and normalisation, RANSAC defaults, provenance, and
//! optionally the ONNX network, the labelled point cloud and the cuboids.
//!
//! # Layout (version 1; `docs/gmap.md` is the full specification)
//! * bytes `0..64`: the header: magic `\x89GMAP\r\n\x1a`, format version
//!   (`u32`), flags (`u32`, zero), manifest offset and length (`u64`), file
//!   length (`u64`), CRC-32 of the manifest and of header bytes `0..44`
//!   (`u32`), zeros. All integers little-endian.
//! * the manifest: UTF-8 JSON naming every section with its dtype, shape,
//!   byte offset, length and CRC-32 (IEEE, as zlib's `crc32`).
//! * the sections, each starting at a multiple of 64 bytes, zero padding
//!   between them. Arrays are little-endian and C-ordered, so that they can
//!   be viewed in place: [`GMap::point_positions`] is a slice into the file's
//!   bytes, and numpy's `frombuffer` reads the same bytes.
//!
//! Every byte is checked on opening: header and manifest checksums, each
//! section's checksum, zero padding, shapes and contents. Damage gives an
//! error naming the file and the section.
//!
//! # Code
//! * `format`: the constants, section names and manifest types of the format.
//! * `write`: [`GMapBuilder`] and the writer that lays out header, manifest
//!   and aligned sections.
//! * `check`: content checks shared by the builder and the reader.
//! * `read`: the reader: structure (header, manifest, checksums, padding),
//!   then each section decoded and checked.
//! * this file: [`GMap`], the map in memory, and its accessors.

mod check;
mod format;
mod read;
mod write;

use std::fs::File;
use std::io::{Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::Vector3;
use serde_json::Value;

use super::cuboid::Cuboid;
use super::error::MapError;
use crate::camera::Camera;
use crate::labels::LabelTable;
use crate::model::NetworkContract;
use crate::pointcloud::PointCloud;
use crate::unwhiten::{InstanceStats, InstanceTable};

pub use format::{
    ALIGNMENT, Dtype, FORMAT_NAME, FORMAT_VERSION, HEADER_LEN, MAGIC, Manifest, MapInfo,
    NetworkInput, SectionInfo, provenance_now, row_major, section,
};
pub use write::GMapBuilder;

/// A `.gmap` map, held as one aligned buffer; large arrays are read in place.
#[derive(Debug, Clone)]
pub struct GMap {
    source: PathBuf,
    buffer: Vec<u64>,
    len: usize,
    manifest: Manifest,
    labels: LabelTable,
    camera: Camera,
    input: NetworkInput,
    ransac: Value,
    provenance: Value,
    instances: Vec<InstanceStats>,
    cuboids: Option<Vec<Cuboid>>,
    network: Option<(Range<usize>, NetworkContract)>,
    points: Option<[Range<usize>; 3]>,
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl GMap {
    /// A builder (see [`GMapBuilder`]).
    pub fn builder<'a>(
        labels: &'a LabelTable,
        camera: Camera,
        instances: &'a [InstanceStats],
    ) -> GMapBuilder<'a> {
        GMapBuilder::new(labels, camera, instances)
    }

    /// Reads and checks a map file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, MapError> {
        let path = path.as_ref();
        let io = |action, source| MapError::Io {
            action,
            path: path.to_owned(),
            source,
        };
        let mut file = File::open(path).map_err(|e| io("open", e))?;
        let len = file.metadata().map_err(|e| io("read", e))?.len();
        let len = usize::try_from(len).map_err(|_| {
            io(
                "read",
                std::io::Error::other("the file is larger than this host's memory"),
            )
        })?;
        let mut buffer = vec![0u64; len.div_ceil(8)];
        file.read_exact(&mut bytemuck::cast_slice_mut::<u64, u8>(&mut buffer)[..len])
            .map_err(|e| io("read", e))?;
        Self::parse(buffer, len, path.to_owned())
    }

    /// Reads and checks a map held in memory (copied once into an aligned buffer).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, MapError> {
        let mut buffer = vec![0u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut buffer)[..bytes.len()].copy_from_slice(bytes);
        Self::parse(buffer, bytes.len(), PathBuf::from("<memory>"))
    }

    /// Writes the map atomically: to a temporary file in the same folder,
    /// flushed to disk, then renamed over `path`.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), MapError> {
        let path = path.as_ref();
        let name = path.file_name().ok_or_else(|| MapError::Io {
            action: "write",
            path: path.to_owned(),
            source: std::io::Error::other("the path does not name a file"),
        })?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let tmp = dir.join(format!(
            ".{}.tmp-{}-{}",
            name.to_string_lossy(),
            std::process::id(),
            TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let written = File::create(&tmp).and_then(|mut f| {
            f.write_all(self.as_bytes())?;
            f.sync_all()
        });
        if let Err(source) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(MapError::Io {
                action: "write",
                path: tmp,
                source,
            });
        }
        std::fs::rename(&tmp, path).map_err(|source| {
            let _ = std::fs::remove_file(&tmp);
            MapError::Io {
                action: "rename a temporary file to",
                path: path.to_owned(),
                source,
            }
        })
    }

    /// The whole file's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u64, u8>(&self.buffer)[..self.len]
    }

    /// Where the map was read from (`<memory>` for built or in-memory maps).
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The format version of the file.
    pub fn format_version(&self) -> u32 {
        self.manifest.format_version
    }

    /// Every section, by ascending offset.
    pub fn sections(&self) -> &[SectionInfo] {
        &self.manifest.sections
    }

    /// A section's description and bytes, by name (unknown sections too).
    pub fn section(&self, name: &str) -> Option<(&SectionInfo, &[u8])> {
        let info = self.manifest.sections.iter().find(|s| s.name == name)?;
        let start = info.offset as usize;
        Some((info, &self.as_bytes()[start..start + info.length as usize]))
    }

    /// The label table.
    pub fn labels(&self) -> &LabelTable {
        &self.labels
    }

    /// The camera model.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Network input size and normalisation.
    pub fn input(&self) -> &NetworkInput {
        &self.input
    }

    /// RANSAC defaults (a JSON object).
    pub fn ransac(&self) -> &Value {
        &self.ransac
    }

    /// Provenance (a JSON object).
    pub fn provenance(&self) -> &Value {
        &self.provenance
    }

    /// Per-instance statistics, in file order.
    pub fn instances(&self) -> &[InstanceStats] {
        &self.instances
    }

    /// The statistics indexed by label, for unwhitening.
    pub fn instance_table(&self) -> InstanceTable {
        InstanceTable::new(&self.instances)
    }

    /// The cuboids, when the map has them.
    pub fn cuboids(&self) -> Option<&[Cuboid]> {
        self.cuboids.as_deref()
    }

    /// The ONNX network's bytes, in place, when the map has one.
    pub fn network_onnx(&self) -> Option<&[u8]> {
        self.network
            .as_ref()
            .map(|(r, _)| &self.as_bytes()[r.clone()])
    }

    /// The network's contract, when the map has a network.
    pub fn network_contract(&self) -> Option<&NetworkContract> {
        self.network.as_ref().map(|(_, c)| c)
    }

    /// Number of points, when the map has a point cloud.
    pub fn point_count(&self) -> Option<usize> {
        self.point_labels().map(<[u16]>::len)
    }

    /// Point positions (world, metres), in place.
    pub fn point_positions(&self) -> Option<&[[f32; 3]]> {
        let r = self.points.as_ref()?[0].clone();
        Some(bytemuck::cast_slice(&self.as_bytes()[r]))
    }

    /// Point colours (RGB), in place.
    pub fn point_colours(&self) -> Option<&[[u8; 3]]> {
        let r = self.points.as_ref()?[1].clone();
        Some(bytemuck::cast_slice(&self.as_bytes()[r]))
    }

    /// Point labels, in place.
    pub fn point_labels(&self) -> Option<&[u16]> {
        let r = self.points.as_ref()?[2].clone();
        Some(bytemuck::cast_slice(&self.as_bytes()[r]))
    }

    /// A copy of the point cloud, when the map has one.
    pub fn point_cloud(&self) -> Option<PointCloud> {
        Some(PointCloud {
            positions: self
                .point_positions()?
                .iter()
                .map(|&p| Vector3::from(p))
                .collect(),
            colours: self.point_colours()?.to_vec(),
            labels: self.point_labels()?.to_vec(),
        })
    }

    /// A summary for `gucr map info`.
    pub fn info(&self) -> MapInfo {
        let instances = self.labels.labels.iter().filter(|l| l.is_instance).count();
        MapInfo {
            file: self.source.display().to_string(),
            file_bytes: self.len as u64,
            format_version: self.format_version(),
            writer: self.manifest.writer.clone(),
            camera: self.camera,
            input: self.input,
            labels: self.labels.len(),
            classes: self.labels.len() - instances,
            instances,
            instances_with_stats: self.instances.len(),
            points: self.point_count(),
            cuboids: self.cuboids.as_ref().map(Vec::len),
            network_bytes: self.network.as_ref().map(|(r, _)| r.len()),
            network_contract: self.network_contract().cloned(),
            ransac: self.ransac.clone(),
            provenance: self.provenance.clone(),
            sections: self.manifest.sections.clone(),
        }
    }
}
