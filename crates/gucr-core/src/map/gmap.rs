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

use std::fs::File;
use std::io::{Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::cuboid::Cuboid;
use super::error::MapError;
use crate::camera::Camera;
use crate::labels::LabelTable;
use crate::model::{ChannelOrder, NetworkContract};
use crate::pointcloud::PointCloud;
use crate::unwhiten::{InstanceStats, InstanceTable};

/// The newest format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The first eight bytes of every `.gmap` file (PNG-style: a non-ASCII byte,
/// the name, CR LF and Ctrl-Z catch text-mode transfers).
pub const MAGIC: [u8; 8] = *b"\x89GMAP\r\n\x1a";
/// Every section's offset is a multiple of this, bytes.
pub const ALIGNMENT: u64 = 64;
/// The header's length, bytes.
pub const HEADER_LEN: u64 = 64;
/// The `format` field of every manifest.
pub const FORMAT_NAME: &str = "gucr.gmap";

/// Names of the sections of format version 1.
pub mod section {
    /// The label table (JSON, [`crate::LabelTable`]). Required.
    pub const LABELS: &str = "labels";
    /// The camera model (JSON, [`crate::Camera`]). Required.
    pub const CAMERA: &str = "camera";
    /// Network input size and normalisation (JSON, [`super::NetworkInput`]). Required.
    pub const INPUT: &str = "input";
    /// RANSAC defaults (JSON object). Required.
    pub const RANSAC: &str = "ransac";
    /// Provenance (JSON object). Required.
    pub const PROVENANCE: &str = "provenance";
    /// Label of each instance with statistics (`u16 [N]`). Required.
    pub const INSTANCE_LABEL: &str = "instances.label";
    /// `M_l` (`f64 [N, 3]`). Required.
    pub const INSTANCE_MEAN: &str = "instances.mean";
    /// `W_l`, row-major (`f64 [N, 3, 3]`). Required.
    pub const INSTANCE_UNWHITENING: &str = "instances.unwhitening";
    /// `W_l⁻¹`, row-major (`f64 [N, 3, 3]`). Required.
    pub const INSTANCE_WHITENING: &str = "instances.whitening";
    /// The ONNX network (`u8 [bytes]`). Optional, with [`NETWORK_CONTRACT`].
    pub const NETWORK_ONNX: &str = "network.onnx";
    /// What the network takes and gives (JSON,
    /// [`crate::model::NetworkContract`]). Present exactly when
    /// [`NETWORK_ONNX`] is.
    pub const NETWORK_CONTRACT: &str = "network.contract";
    /// Point positions (`f32 [P, 3]`). Optional, with the other `points.*`.
    pub const POINT_POSITION: &str = "points.position";
    /// Point colours RGB (`u8 [P, 3]`).
    pub const POINT_COLOUR: &str = "points.colour";
    /// Point labels (`u16 [P]`).
    pub const POINT_LABEL: &str = "points.label";
    /// Cuboid labels (`u16 [K]`). Optional, with the other `cuboids.*`.
    pub const CUBOID_LABEL: &str = "cuboids.label";
    /// Cuboid centres (`f64 [K, 3]`).
    pub const CUBOID_CENTRE: &str = "cuboids.centre";
    /// Cuboid half extents (`f64 [K, 3]`).
    pub const CUBOID_HALF_EXTENTS: &str = "cuboids.half_extents";
    /// Cuboid yaws, radians (`f64 [K]`).
    pub const CUBOID_YAW: &str = "cuboids.yaw";

    /// Every section name of version 1.
    pub const ALL: [&str; 18] = [
        LABELS,
        CAMERA,
        INPUT,
        RANSAC,
        PROVENANCE,
        INSTANCE_LABEL,
        INSTANCE_MEAN,
        INSTANCE_UNWHITENING,
        INSTANCE_WHITENING,
        NETWORK_ONNX,
        NETWORK_CONTRACT,
        POINT_POSITION,
        POINT_COLOUR,
        POINT_LABEL,
        CUBOID_LABEL,
        CUBOID_CENTRE,
        CUBOID_HALF_EXTENTS,
        CUBOID_YAW,
    ];
}

/// The element type of a section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    /// Unsigned bytes.
    U8,
    /// Little-endian `u16`.
    U16,
    /// Little-endian `u32`.
    U32,
    /// Little-endian IEEE `f32`.
    F32,
    /// Little-endian IEEE `f64`.
    F64,
    /// UTF-8 JSON text (shape `[length]`).
    Json,
}

impl Dtype {
    /// Bytes per element.
    pub fn size(self) -> u64 {
        match self {
            Self::U8 | Self::Json => 1,
            Self::U16 => 2,
            Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// The name used in manifests (`u8`, `f32`, `json`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::U8 => "u8",
            Self::U16 => "u16",
            Self::U32 => "u32",
            Self::F32 => "f32",
            Self::F64 => "f64",
            Self::Json => "json",
        }
    }
}

/// One section as described by the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SectionInfo {
    /// Its name, e.g. `points.position`.
    pub name: String,
    /// Element type.
    pub dtype: Dtype,
    /// Array shape, C order (`[length]` for JSON).
    pub shape: Vec<u64>,
    /// Byte offset from the start of the file, a multiple of [`ALIGNMENT`].
    pub offset: u64,
    /// Byte length (`product(shape) * dtype size`).
    pub length: u64,
    /// CRC-32 (IEEE) of the section's bytes.
    pub crc32: u32,
}

/// The manifest: what the file holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// The format version (equal to the header's).
    pub format_version: u32,
    /// The program that wrote the file, e.g. `gucr-core 0.1.0`.
    pub writer: String,
    /// Section alignment, bytes.
    pub alignment: u64,
    /// The sections, by ascending offset.
    pub sections: Vec<SectionInfo>,
}

/// Network input size and per-channel normalisation.
///
/// Channel `c` of the network's input is `(rgb[c] / 255 - mean[c]) / std[c]`
/// for an image resized to `width x height`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetworkInput {
    /// Input width, pixels.
    pub width: u32,
    /// Input height, pixels.
    pub height: u32,
    /// Per-channel mean (RGB, on the 0..1 scale).
    pub mean: [f32; 3],
    /// Per-channel standard deviation (RGB, on the 0..1 scale).
    pub std: [f32; 3],
}

impl NetworkInput {
    /// The input a network contract describes (its mean and std put in RGB
    /// order).
    pub fn of_contract(contract: &NetworkContract) -> Self {
        let (mut mean, mut std) = (contract.mean, contract.std);
        if contract.channel_order == ChannelOrder::Bgr {
            mean.reverse();
            std.reverse();
        }
        Self {
            width: contract.input_width,
            height: contract.input_height,
            mean,
            std,
        }
    }

    /// The `ImageNet` mean of torchvision's pretrained backbones.
    pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
    /// The `ImageNet` standard deviation of torchvision's pretrained backbones.
    pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

    /// `ImageNet` normalisation at the given size.
    pub fn imagenet(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            mean: Self::IMAGENET_MEAN,
            std: Self::IMAGENET_STD,
        }
    }

    fn check(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "input size {}x{} is empty",
                self.width, self.height
            ));
        }
        if !self.mean.iter().all(|m| m.is_finite()) {
            return Err(format!("mean {:?} is not finite", self.mean));
        }
        if !self.std.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(format!("std {:?} must be positive and finite", self.std));
        }
        Ok(())
    }
}

/// A summary of a map, as `gucr map info` prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapInfo {
    /// The file (or `<memory>`).
    pub file: String,
    /// Its size, bytes.
    pub file_bytes: u64,
    /// The format version.
    pub format_version: u32,
    /// The program that wrote it.
    pub writer: String,
    /// The camera model.
    pub camera: Camera,
    /// Network input.
    pub input: NetworkInput,
    /// Labels in the table.
    pub labels: usize,
    /// Of which classes.
    pub classes: usize,
    /// Of which instances.
    pub instances: usize,
    /// Instances with whitening statistics.
    pub instances_with_stats: usize,
    /// Points of the point cloud, when present.
    pub points: Option<usize>,
    /// Cuboids, when present.
    pub cuboids: Option<usize>,
    /// Size of the ONNX network, bytes, when present.
    pub network_bytes: Option<usize>,
    /// The network's contract, when the map has a network.
    pub network_contract: Option<NetworkContract>,
    /// RANSAC defaults.
    pub ransac: Value,
    /// Provenance.
    pub provenance: Value,
    /// Every section.
    pub sections: Vec<SectionInfo>,
}

/// Provenance to start from: the tool, its version and the creation time
/// (`created_unix_s`, `created_utc`). Add the config, seed and dataset path.
pub fn provenance_now() -> Value {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    serde_json::json!({
        "tool": "gucr",
        "tool_version": env!("CARGO_PKG_VERSION"),
        "created_unix_s": secs,
        "created_utc": utc_timestamp(secs),
    })
}

/// `YYYY-MM-DDTHH:MM:SSZ` for seconds since 1970 (proleptic Gregorian).
pub(crate) fn utc_timestamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let rem = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

// ---------------------------------------------------------------------------
// Writing

/// What a section's bytes come from (borrowed where possible: one copy into
/// the file buffer).
enum Payload<'a> {
    Owned(Vec<u8>),
    Bytes(&'a [u8]),
    Vec3F32(&'a [Vector3<f32>]),
    U16(&'a [u16]),
}

impl Payload<'_> {
    fn len(&self) -> usize {
        match self {
            Self::Owned(v) => v.len(),
            Self::Bytes(b) => b.len(),
            Self::Vec3F32(v) => v.len() * 12,
            Self::U16(v) => v.len() * 2,
        }
    }

    /// The CRC-32 of the encoded bytes, without encoding them all at once.
    fn crc32(&self) -> u32 {
        match self {
            Self::Owned(v) => crc32fast::hash(v),
            Self::Bytes(b) => crc32fast::hash(b),
            Self::Vec3F32(v) => {
                chunked_crc(v, 12, |chunk, out| Payload::Vec3F32(chunk).write_into(out))
            }
            Self::U16(v) => chunked_crc(v, 2, |chunk, out| Payload::U16(chunk).write_into(out)),
        }
    }

    fn write_into(&self, out: &mut [u8]) {
        match self {
            Self::Owned(v) => out.copy_from_slice(v),
            Self::Bytes(b) => out.copy_from_slice(b),
            Self::Vec3F32(v) => {
                for (dst, p) in out.chunks_exact_mut(12).zip(v.iter()) {
                    dst[0..4].copy_from_slice(&p.x.to_le_bytes());
                    dst[4..8].copy_from_slice(&p.y.to_le_bytes());
                    dst[8..12].copy_from_slice(&p.z.to_le_bytes());
                }
            }
            Self::U16(v) => {
                for (dst, x) in out.chunks_exact_mut(2).zip(v.iter()) {
                    dst.copy_from_slice(&x.to_le_bytes());
                }
            }
        }
    }
}

/// CRC-32 of `items` encoded `size` bytes each by `encode`, 4096 at a time.
fn chunked_crc<T>(items: &[T], size: usize, encode: impl Fn(&[T], &mut [u8])) -> u32 {
    let mut hasher = crc32fast::Hasher::new();
    let mut scratch = vec![0u8; 4096 * size];
    for chunk in items.chunks(4096) {
        let out = &mut scratch[..chunk.len() * size];
        encode(chunk, out);
        hasher.update(out);
    }
    hasher.finalize()
}

struct Pending<'a> {
    name: String,
    dtype: Dtype,
    shape: Vec<u64>,
    payload: Payload<'a>,
}

fn json_section<T: Serialize>(name: &'static str, value: &T) -> Result<Pending<'static>, MapError> {
    let bytes = serde_json::to_vec(value)
        .map_err(|e| MapError::content(name, format!("cannot be written as JSON: {e}")))?;
    Ok(Pending {
        name: name.to_owned(),
        dtype: Dtype::Json,
        shape: vec![bytes.len() as u64],
        payload: Payload::Owned(bytes),
    })
}

fn f64_section(
    name: &'static str,
    shape: Vec<u64>,
    values: impl Iterator<Item = f64>,
) -> Pending<'static> {
    Pending {
        name: name.to_owned(),
        dtype: Dtype::F64,
        shape,
        payload: Payload::Owned(values.flat_map(f64::to_le_bytes).collect()),
    }
}

fn u16_owned(name: &'static str, values: impl Iterator<Item = u16>) -> Pending<'static> {
    let bytes: Vec<u8> = values.flat_map(u16::to_le_bytes).collect();
    Pending {
        name: name.to_owned(),
        dtype: Dtype::U16,
        shape: vec![bytes.len() as u64 / 2],
        payload: Payload::Owned(bytes),
    }
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// Whether `length` bytes hold an array of this dtype and shape.
fn shape_matches(dtype: Dtype, shape: &[u64], length: u64) -> bool {
    match dtype {
        Dtype::Json => shape == [length],
        dtype => {
            shape
                .iter()
                .try_fold(1u64, |acc, &d| acc.checked_mul(d))
                .and_then(|e| e.checked_mul(dtype.size()))
                == Some(length)
        }
    }
}

fn align_up(x: u64) -> u64 {
    x.div_ceil(ALIGNMENT) * ALIGNMENT
}

/// Assembles the file: header, manifest, aligned sections.
fn assemble(pending: &[Pending<'_>]) -> Result<(Vec<u64>, usize), MapError> {
    // Checksums and offsets relative to the first section do not depend on
    // where the manifest ends; compute them once.
    let mut relative = Vec::with_capacity(pending.len());
    let mut crcs = Vec::with_capacity(pending.len());
    let mut cursor = 0u64;
    for p in pending {
        relative.push(cursor);
        crcs.push(p.payload.crc32());
        cursor = align_up(cursor + p.payload.len() as u64);
    }
    let last_end = pending
        .last()
        .zip(relative.last())
        .map_or(0, |(p, &r)| r + p.payload.len() as u64);

    let manifest_for = |data_start: u64| Manifest {
        format: FORMAT_NAME.to_owned(),
        format_version: FORMAT_VERSION,
        writer: format!("gucr-core {}", env!("CARGO_PKG_VERSION")),
        alignment: ALIGNMENT,
        sections: pending
            .iter()
            .zip(&relative)
            .zip(&crcs)
            .map(|((p, &r), &crc32)| SectionInfo {
                name: p.name.clone(),
                dtype: p.dtype,
                shape: p.shape.clone(),
                offset: data_start + r,
                length: p.payload.len() as u64,
                crc32,
            })
            .collect(),
    };
    // The manifest's length depends on the offsets' digits: iterate to the
    // fixed point (offsets only grow, so this ends in a few steps).
    let mut data_start = align_up(HEADER_LEN);
    let manifest_json = loop {
        let json = serde_json::to_vec(&manifest_for(data_start)).map_err(|e| {
            MapError::content("manifest", format!("cannot be written as JSON: {e}"))
        })?;
        let needed = align_up(HEADER_LEN + json.len() as u64);
        if needed <= data_start {
            break json;
        }
        data_start = needed;
    };
    let file_len = if pending.is_empty() {
        HEADER_LEN + manifest_json.len() as u64
    } else {
        data_start + last_end
    };

    let mut buffer = vec![0u64; (file_len as usize).div_ceil(8)];
    let bytes = &mut bytemuck::cast_slice_mut::<u64, u8>(&mut buffer)[..file_len as usize];
    let manifest_end = HEADER_LEN as usize + manifest_json.len();
    bytes[HEADER_LEN as usize..manifest_end].copy_from_slice(&manifest_json);
    for (p, &r) in pending.iter().zip(&relative) {
        let start = (data_start + r) as usize;
        p.payload
            .write_into(&mut bytes[start..start + p.payload.len()]);
    }
    bytes[0..8].copy_from_slice(&MAGIC);
    bytes[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes[12..16].copy_from_slice(&0u32.to_le_bytes());
    bytes[16..24].copy_from_slice(&HEADER_LEN.to_le_bytes());
    bytes[24..32].copy_from_slice(&(manifest_json.len() as u64).to_le_bytes());
    bytes[32..40].copy_from_slice(&file_len.to_le_bytes());
    bytes[40..44].copy_from_slice(&crc32fast::hash(&manifest_json).to_le_bytes());
    let header_crc = crc32fast::hash(&bytes[0..44]);
    bytes[44..48].copy_from_slice(&header_crc.to_le_bytes());
    Ok((buffer, file_len as usize))
}

/// Builds a [`GMap`] from in-memory parts.
///
/// Required: the label table (dense ids `0..L-1`), the camera and the
/// instance statistics. Defaults: `ImageNet` normalisation at the camera's
/// size, an empty RANSAC object (the pose engine's defaults), an empty
/// provenance object (see [`provenance_now`]), no network, no points, no
/// cuboids.
#[derive(Debug, Clone)]
pub struct GMapBuilder<'a> {
    labels: &'a LabelTable,
    camera: Camera,
    instances: &'a [InstanceStats],
    input: Option<NetworkInput>,
    ransac: Value,
    provenance: Value,
    network: Option<(&'a [u8], NetworkContract)>,
    points: Option<&'a PointCloud>,
    cuboids: Option<&'a [Cuboid]>,
    extras: Vec<(String, Dtype, Vec<u64>, &'a [u8])>,
}

impl<'a> GMapBuilder<'a> {
    /// A builder with the required parts.
    pub fn new(labels: &'a LabelTable, camera: Camera, instances: &'a [InstanceStats]) -> Self {
        Self {
            labels,
            camera,
            instances,
            input: None,
            ransac: Value::Object(serde_json::Map::new()),
            provenance: Value::Object(serde_json::Map::new()),
            network: None,
            points: None,
            cuboids: None,
            extras: Vec::new(),
        }
    }

    /// The network's input size and normalisation.
    pub fn input(mut self, input: NetworkInput) -> Self {
        self.input = Some(input);
        self
    }

    /// RANSAC defaults (a JSON object; the pose engine's options, serialised).
    pub fn ransac(mut self, options: Value) -> Self {
        self.ransac = options;
        self
    }

    /// Provenance: config, seed, dataset path, tool version, creation time (a JSON object).
    pub fn provenance(mut self, provenance: Value) -> Self {
        self.provenance = provenance;
        self
    }

    /// The ONNX network's bytes and its contract.
    ///
    /// The container does not interpret the bytes (`gucr map add-network`
    /// loads them with ONNX Runtime first); [`build`](Self::build) checks the
    /// contract itself: valid fields, `num_labels` equal to the label
    /// table's length, and the same input size and normalisation as
    /// [`input`](Self::input) when that is set (when it is not, the input
    /// section is derived from the contract).
    pub fn network(mut self, onnx: &'a [u8], contract: NetworkContract) -> Self {
        self.network = Some((onnx, contract));
        self
    }

    /// The labelled point cloud (for the viewer).
    pub fn point_cloud(mut self, cloud: &'a PointCloud) -> Self {
        self.points = Some(cloud);
        self
    }

    /// The cuboids (for cuboid maps and the viewer).
    pub fn cuboids(mut self, cuboids: &'a [Cuboid]) -> Self {
        self.cuboids = Some(cuboids);
        self
    }

    /// A section this version does not interpret, for tools that extend the
    /// format (readers list unknown sections and otherwise ignore them). The
    /// name must be new and `bytes` must match `dtype` and `shape`.
    pub fn extra_section(
        mut self,
        name: impl Into<String>,
        dtype: Dtype,
        shape: Vec<u64>,
        bytes: &'a [u8],
    ) -> Self {
        self.extras.push((name.into(), dtype, shape, bytes));
        self
    }

    /// Validates the parts and lays out the file in memory.
    pub fn build(self) -> Result<GMap, MapError> {
        self.camera.validate()?;
        check_labels(self.labels).map_err(|r| MapError::content("label table", r))?;
        let input = match (&self.input, &self.network) {
            (Some(input), _) => *input,
            (None, Some((_, contract))) => NetworkInput::of_contract(contract),
            (None, None) => NetworkInput::imagenet(self.camera.width(), self.camera.height()),
        };
        input
            .check()
            .map_err(|r| MapError::content("network input", r))?;
        if let Some((_, contract)) = &self.network {
            check_contract(contract, self.labels, &input)
                .map_err(|r| MapError::content("network contract", r))?;
        }
        check_object(&self.ransac).map_err(|r| MapError::content("ransac", r))?;
        check_object(&self.provenance).map_err(|r| MapError::content("provenance", r))?;
        check_instances(self.labels, self.instances)
            .map_err(|(_, r)| MapError::content("instance statistics", r))?;
        if let Some(cloud) = self.points {
            check_points(cloud).map_err(|r| MapError::content("point cloud", r))?;
        }
        if let Some(cuboids) = self.cuboids {
            check_cuboids(self.labels, cuboids)
                .map_err(|(_, r)| MapError::content("cuboids", r))?;
        }

        let n = self.instances.len() as u64;
        let mut pending = vec![
            json_section(section::LABELS, self.labels)?,
            json_section(section::CAMERA, &self.camera)?,
            json_section(section::INPUT, &input)?,
            json_section(section::RANSAC, &self.ransac)?,
            json_section(section::PROVENANCE, &self.provenance)?,
            u16_owned(
                section::INSTANCE_LABEL,
                self.instances.iter().map(|s| s.label),
            ),
            f64_section(
                section::INSTANCE_MEAN,
                vec![n, 3],
                self.instances
                    .iter()
                    .flat_map(|s| [s.mean.x, s.mean.y, s.mean.z]),
            ),
            f64_section(
                section::INSTANCE_UNWHITENING,
                vec![n, 3, 3],
                self.instances
                    .iter()
                    .flat_map(|s| row_major(&s.unwhitening)),
            ),
            f64_section(
                section::INSTANCE_WHITENING,
                vec![n, 3, 3],
                self.instances.iter().flat_map(|s| row_major(&s.whitening)),
            ),
        ];
        if let Some(cuboids) = self.cuboids {
            let k = cuboids.len() as u64;
            pending.push(u16_owned(
                section::CUBOID_LABEL,
                cuboids.iter().map(|c| c.label),
            ));
            pending.push(f64_section(
                section::CUBOID_CENTRE,
                vec![k, 3],
                cuboids
                    .iter()
                    .flat_map(|c| [c.centre.x, c.centre.y, c.centre.z]),
            ));
            pending.push(f64_section(
                section::CUBOID_HALF_EXTENTS,
                vec![k, 3],
                cuboids
                    .iter()
                    .flat_map(|c| [c.half_extents.x, c.half_extents.y, c.half_extents.z]),
            ));
            pending.push(f64_section(
                section::CUBOID_YAW,
                vec![k],
                cuboids.iter().map(|c| c.yaw),
            ));
        }
        if let Some(cloud) = self.points {
            let p = cloud.len() as u64;
            pending.push(Pending {
                name: section::POINT_POSITION.to_owned(),
                dtype: Dtype::F32,
                shape: vec![p, 3],
                payload: Payload::Vec3F32(&cloud.positions),
            });
            pending.push(Pending {
                name: section::POINT_COLOUR.to_owned(),
                dtype: Dtype::U8,
                shape: vec![p, 3],
                payload: Payload::Bytes(cloud.colours.as_flattened()),
            });
            pending.push(Pending {
                name: section::POINT_LABEL.to_owned(),
                dtype: Dtype::U16,
                shape: vec![p],
                payload: Payload::U16(&cloud.labels),
            });
        }
        if let Some((onnx, contract)) = &self.network {
            pending.push(Pending {
                name: section::NETWORK_ONNX.to_owned(),
                dtype: Dtype::U8,
                shape: vec![onnx.len() as u64],
                payload: Payload::Bytes(onnx),
            });
            pending.push(json_section(section::NETWORK_CONTRACT, contract)?);
        }
        for (name, dtype, shape, bytes) in self.extras {
            let what = || format!("extra section `{name}`");
            if name.is_empty() || section::ALL.contains(&name.as_str()) {
                return Err(MapError::content(
                    what(),
                    "the name is empty or a standard section's",
                ));
            }
            if pending.iter().any(|p| p.name == name) {
                return Err(MapError::content(what(), "the name is used twice"));
            }
            if !shape_matches(dtype, &shape, bytes.len() as u64) {
                return Err(MapError::content(
                    what(),
                    format!(
                        "shape {shape:?} of {} does not make {} bytes",
                        dtype.name(),
                        bytes.len()
                    ),
                ));
            }
            pending.push(Pending {
                name,
                dtype,
                shape,
                payload: Payload::Bytes(bytes),
            });
        }
        let (buffer, len) = assemble(&pending)?;
        GMap::parse(buffer, len, PathBuf::from("<memory>"))
    }
}

// ---------------------------------------------------------------------------
// Validation shared by the builder and the reader

fn check_labels(labels: &LabelTable) -> Result<(), String> {
    let mut ids: Vec<usize> = labels.labels.iter().map(|l| usize::from(l.id)).collect();
    ids.sort_unstable();
    for (i, &id) in ids.iter().enumerate() {
        if id != i {
            return Err(if i > 0 && ids[i - 1] == id {
                format!("label id {id} appears twice")
            } else {
                format!(
                    "label ids must be dense 0..{}, but id {i} is missing",
                    ids.len()
                )
            });
        }
    }
    Ok(())
}

/// Checks a network contract against the map it goes into.
fn check_contract(
    contract: &NetworkContract,
    labels: &LabelTable,
    input: &NetworkInput,
) -> Result<(), String> {
    contract.validate().map_err(|e| e.to_string())?;
    if contract.num_labels as usize != labels.len() {
        return Err(format!(
            "the contract says the network predicts {} labels but the map's label table has {}: \
             the network was trained for another label table; retrain or re-export it for this map",
            contract.num_labels,
            labels.len()
        ));
    }
    let expected = NetworkInput::of_contract(contract);
    if *input != expected {
        return Err(format!(
            "the contract's input ({}x{}, RGB mean {:?}, std {:?}) differs from the map's input \
             section ({}x{}, mean {:?}, std {:?}); leave the input unset so that it follows the contract",
            expected.width,
            expected.height,
            expected.mean,
            expected.std,
            input.width,
            input.height,
            input.mean,
            input.std
        ));
    }
    Ok(())
}

fn check_object(value: &Value) -> Result<(), String> {
    if value.is_object() {
        Ok(())
    } else {
        Err(format!("must be a JSON object, got {value}"))
    }
}

/// A content problem and the section it belongs to.
type Blame = (&'static str, String);

fn check_instances(labels: &LabelTable, instances: &[InstanceStats]) -> Result<(), Blame> {
    let mask = labels.instance_mask();
    let mut seen = vec![false; mask.len()];
    for s in instances {
        let i = usize::from(s.label);
        if !mask.get(i).copied().unwrap_or(false) {
            return Err((
                section::INSTANCE_LABEL,
                format!("label {} is not an instance of the label table", s.label),
            ));
        }
        if std::mem::replace(&mut seen[i], true) {
            return Err((
                section::INSTANCE_LABEL,
                format!("label {} has two entries", s.label),
            ));
        }
        if !s.mean.iter().all(|v| v.is_finite()) {
            return Err((
                section::INSTANCE_MEAN,
                format!("mean of label {} is not finite", s.label),
            ));
        }
        if !(s.unwhitening.iter().all(|v| v.is_finite())
            && s.whitening.iter().all(|v| v.is_finite()))
        {
            return Err((
                section::INSTANCE_WHITENING,
                format!("whitening of label {} is not finite", s.label),
            ));
        }
        let residual = (s.whitening * s.unwhitening - Matrix3::identity()).amax();
        if residual > 1e-6 {
            return Err((
                section::INSTANCE_WHITENING,
                format!(
                    "whitening of label {} is not the inverse of its unwhitening (|W⁻¹W - I| = {residual:e})",
                    s.label
                ),
            ));
        }
    }
    Ok(())
}

fn check_points(cloud: &PointCloud) -> Result<(), String> {
    if cloud.colours.len() != cloud.len() || cloud.labels.len() != cloud.len() {
        return Err(format!(
            "{} positions, {} colours and {} labels: one of each per point",
            cloud.len(),
            cloud.colours.len(),
            cloud.labels.len()
        ));
    }
    check_positions(&cloud.positions)
}

fn check_positions(positions: &[Vector3<f32>]) -> Result<(), String> {
    match positions
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        Some(i) => Err(format!("position {i} is not finite")),
        None => Ok(()),
    }
}

fn check_cuboids(labels: &LabelTable, cuboids: &[Cuboid]) -> Result<(), Blame> {
    let mask = labels.instance_mask();
    let mut seen = vec![false; mask.len()];
    for c in cuboids {
        c.validate()
            .map_err(|e| (section::CUBOID_HALF_EXTENTS, e.to_string()))?;
        let i = usize::from(c.label);
        if !mask.get(i).copied().unwrap_or(false) {
            return Err((
                section::CUBOID_LABEL,
                format!("label {} is not an instance of the label table", c.label),
            ));
        }
        if std::mem::replace(&mut seen[i], true) {
            return Err((
                section::CUBOID_LABEL,
                format!("label {} has two cuboids", c.label),
            ));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// The map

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

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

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

    /// Checks everything and decodes the small sections.
    fn parse(buffer: Vec<u64>, len: usize, source: PathBuf) -> Result<Self, MapError> {
        if cfg!(target_endian = "big") {
            return Err(MapError::BigEndianHost);
        }
        let bytes = &bytemuck::cast_slice::<u64, u8>(&buffer)[..len];
        let manifest = read_structure(bytes, &source)?;
        let reader = Decoder {
            bytes,
            manifest: &manifest,
            source: &source,
        };
        let labels: LabelTable = reader.json(section::LABELS)?;
        check_labels(&labels).map_err(|r| reader.invalid(section::LABELS, r))?;
        let camera: Camera = reader.json(section::CAMERA)?;
        camera
            .validate()
            .map_err(|e| reader.invalid(section::CAMERA, e.to_string()))?;
        let input: NetworkInput = reader.json(section::INPUT)?;
        input
            .check()
            .map_err(|r| reader.invalid(section::INPUT, r))?;
        let ransac: Value = reader.json(section::RANSAC)?;
        check_object(&ransac).map_err(|r| reader.invalid(section::RANSAC, r))?;
        let provenance: Value = reader.json(section::PROVENANCE)?;
        check_object(&provenance).map_err(|r| reader.invalid(section::PROVENANCE, r))?;

        let instances = reader.instances()?;
        check_instances(&labels, &instances).map_err(|(name, r)| reader.invalid(name, r))?;
        let cuboids = reader.cuboids()?;
        if let Some(cuboids) = &cuboids {
            check_cuboids(&labels, cuboids).map_err(|(name, r)| reader.invalid(name, r))?;
        }
        let points = reader.points()?;
        let network = match (
            reader.find(section::NETWORK_ONNX),
            reader.find(section::NETWORK_CONTRACT),
        ) {
            (Some(info), Some(_)) => {
                reader.expect(info, Dtype::U8, &[None])?;
                let contract: NetworkContract = reader.json(section::NETWORK_CONTRACT)?;
                check_contract(&contract, &labels, &input)
                    .map_err(|r| reader.invalid(section::NETWORK_CONTRACT, r))?;
                Some((
                    info.offset as usize..(info.offset + info.length) as usize,
                    contract,
                ))
            }
            (Some(_), None) => {
                return Err(MapError::NetworkWithoutContract {
                    path: source.clone(),
                });
            }
            (None, Some(_)) => {
                return Err(reader.invalid(
                    section::NETWORK_CONTRACT,
                    "a network contract without the `network.onnx` section",
                ));
            }
            (None, None) => None,
        };
        Ok(Self {
            source,
            buffer,
            len,
            manifest,
            labels,
            camera,
            input,
            ransac,
            provenance,
            instances,
            cuboids,
            network,
            points,
        })
    }
}

/// Checks the header, the manifest, every checksum and the padding.
fn read_structure(bytes: &[u8], source: &Path) -> Result<Manifest, MapError> {
    let path = || source.to_owned();
    let actual = bytes.len() as u64;
    let prefix = &bytes[..bytes.len().min(8)];
    if prefix.is_empty() || prefix != &MAGIC[..prefix.len()] {
        return Err(MapError::NotAGmap {
            path: path(),
            found: if prefix.is_empty() {
                "nothing: it is empty".to_owned()
            } else {
                prefix
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            },
        });
    }
    if actual < HEADER_LEN {
        return Err(MapError::Truncated {
            path: path(),
            section: "header".into(),
            needed: HEADER_LEN,
            actual,
        });
    }
    let corrupt = |section: &str, reason: String| MapError::Corrupt {
        path: path(),
        section: section.to_owned(),
        reason,
    };
    let version = le_u32(bytes, 8);
    if version > FORMAT_VERSION {
        return Err(MapError::UnsupportedVersion {
            path: path(),
            version,
            supported: FORMAT_VERSION,
        });
    }
    let stored_header_crc = le_u32(bytes, 44);
    let header_crc = crc32fast::hash(&bytes[0..44]);
    if header_crc != stored_header_crc {
        return Err(corrupt(
            "header",
            format!(
                "checksum mismatch (stored {stored_header_crc:08x}, computed {header_crc:08x})"
            ),
        ));
    }
    if version == 0 {
        return Err(corrupt("header", "format version 0 does not exist".into()));
    }
    let flags = le_u32(bytes, 12);
    if flags != 0 {
        return Err(corrupt("header", format!("unknown flags {flags:#x}")));
    }
    if bytes[48..64].iter().any(|&b| b != 0) {
        return Err(corrupt(
            "header",
            "reserved bytes 48..64 are not zero".into(),
        ));
    }
    let manifest_offset = le_u64(bytes, 16);
    let manifest_len = le_u64(bytes, 24);
    let file_len = le_u64(bytes, 32);
    let manifest_crc = le_u32(bytes, 40);
    if manifest_offset != HEADER_LEN {
        return Err(corrupt(
            "header",
            format!("manifest offset {manifest_offset} is not {HEADER_LEN}"),
        ));
    }
    let manifest_end = HEADER_LEN.saturating_add(manifest_len);
    if manifest_end > file_len {
        return Err(corrupt(
            "header",
            "the manifest ends after the end of the file".into(),
        ));
    }
    if actual < manifest_end {
        return Err(MapError::Truncated {
            path: path(),
            section: "manifest".into(),
            needed: manifest_end,
            actual,
        });
    }
    let manifest_bytes = &bytes[HEADER_LEN as usize..manifest_end as usize];
    let crc = crc32fast::hash(manifest_bytes);
    if crc != manifest_crc {
        return Err(corrupt(
            "manifest",
            format!("checksum mismatch (stored {manifest_crc:08x}, computed {crc:08x})"),
        ));
    }
    let invalid = |section: &str, reason: String| MapError::InvalidSection {
        path: path(),
        section: section.to_owned(),
        reason,
    };
    let manifest: Manifest = serde_json::from_slice(manifest_bytes)
        .map_err(|e| invalid("manifest", format!("not a valid manifest: {e}")))?;
    if manifest.format != FORMAT_NAME {
        return Err(invalid(
            "manifest",
            format!("format is {:?}, not {FORMAT_NAME:?}", manifest.format),
        ));
    }
    if manifest.format_version != version {
        return Err(invalid(
            "manifest",
            format!(
                "format version {} differs from the header's {version}",
                manifest.format_version
            ),
        ));
    }
    if manifest.alignment != ALIGNMENT {
        return Err(invalid(
            "manifest",
            format!("alignment {} is not {ALIGNMENT}", manifest.alignment),
        ));
    }

    // Truncation: name the first section that is cut off.
    if actual < file_len {
        let cut = manifest
            .sections
            .iter()
            .find(|s| s.offset.saturating_add(s.length) > actual);
        return Err(MapError::Truncated {
            path: path(),
            section: cut.map_or_else(|| "end of file".to_owned(), |s| s.name.clone()),
            needed: cut.map_or(file_len, |s| s.offset + s.length),
            actual,
        });
    }
    if actual > file_len {
        return Err(corrupt(
            "end of file",
            format!(
                "{} bytes follow the end recorded in the header ({file_len})",
                actual - file_len
            ),
        ));
    }

    // Sections: alignment, order, shapes, checksums, zero padding between.
    let mut previous_end = manifest_end;
    let mut previous_name = "manifest".to_owned();
    let mut names = std::collections::BTreeSet::new();
    for s in &manifest.sections {
        if !names.insert(s.name.as_str()) {
            return Err(invalid(
                "manifest",
                format!("section `{}` appears twice", s.name),
            ));
        }
        if s.offset % ALIGNMENT != 0 || s.offset < previous_end {
            return Err(invalid(
                "manifest",
                format!(
                    "section `{}` starts at {}, not an aligned offset after `{previous_name}` (ends at {previous_end})",
                    s.name, s.offset
                ),
            ));
        }
        let end = s
            .offset
            .checked_add(s.length)
            .filter(|&e| e <= file_len)
            .ok_or_else(|| {
                invalid(
                    "manifest",
                    format!("section `{}` ends after the end of the file", s.name),
                )
            })?;
        if !shape_matches(s.dtype, &s.shape, s.length) {
            return Err(invalid(
                &s.name,
                format!(
                    "shape {:?} of {} does not make {} bytes",
                    s.shape,
                    s.dtype.name(),
                    s.length
                ),
            ));
        }
        if bytes[previous_end as usize..s.offset as usize]
            .iter()
            .any(|&b| b != 0)
        {
            return Err(corrupt(
                &format!("padding after {previous_name}"),
                "padding bytes are not zero".into(),
            ));
        }
        let crc = crc32fast::hash(&bytes[s.offset as usize..end as usize]);
        if crc != s.crc32 {
            return Err(corrupt(
                &s.name,
                format!(
                    "checksum mismatch (stored {:08x}, computed {crc:08x})",
                    s.crc32
                ),
            ));
        }
        previous_end = end;
        previous_name.clone_from(&s.name);
    }
    if bytes[previous_end as usize..].iter().any(|&b| b != 0) {
        return Err(corrupt(
            &format!("padding after {previous_name}"),
            "padding bytes are not zero".into(),
        ));
    }
    Ok(manifest)
}

/// Decodes sections of a checked file.
struct Decoder<'a> {
    bytes: &'a [u8],
    manifest: &'a Manifest,
    source: &'a Path,
}

impl<'a> Decoder<'a> {
    fn invalid(&self, section: &str, reason: impl Into<String>) -> MapError {
        MapError::InvalidSection {
            path: self.source.to_owned(),
            section: section.to_owned(),
            reason: reason.into(),
        }
    }

    fn find(&self, name: &str) -> Option<&'a SectionInfo> {
        self.manifest.sections.iter().find(|s| s.name == name)
    }

    fn require(&self, name: &str) -> Result<&'a SectionInfo, MapError> {
        self.find(name).ok_or_else(|| MapError::MissingSection {
            path: self.source.to_owned(),
            section: name.to_owned(),
        })
    }

    fn data(&self, info: &SectionInfo) -> &'a [u8] {
        &self.bytes[info.offset as usize..(info.offset + info.length) as usize]
    }

    /// Checks dtype and shape (`None` = any size); returns the first dimension.
    fn expect(
        &self,
        info: &SectionInfo,
        dtype: Dtype,
        shape: &[Option<u64>],
    ) -> Result<u64, MapError> {
        let ok = info.dtype == dtype
            && info.shape.len() == shape.len()
            && info
                .shape
                .iter()
                .zip(shape)
                .all(|(&d, e)| e.is_none_or(|e| e == d));
        if !ok {
            let want: Vec<String> = shape
                .iter()
                .map(|d| d.map_or_else(|| "n".to_owned(), |d| d.to_string()))
                .collect();
            return Err(self.invalid(
                &info.name,
                format!(
                    "expected {} [{}], found {} {:?}",
                    dtype.name(),
                    want.join(", "),
                    info.dtype.name(),
                    info.shape
                ),
            ));
        }
        Ok(info.shape.first().copied().unwrap_or(0))
    }

    fn json<T: serde::de::DeserializeOwned>(&self, name: &str) -> Result<T, MapError> {
        let info = self.require(name)?;
        self.expect(info, Dtype::Json, &[None])?;
        serde_json::from_slice(self.data(info)).map_err(|e| self.invalid(name, e.to_string()))
    }

    fn u16s(&self, info: &SectionInfo) -> Vec<u16> {
        self.data(info)
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect()
    }

    fn f64s(&self, info: &SectionInfo) -> Vec<f64> {
        self.data(info)
            .chunks_exact(8)
            .map(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                f64::from_le_bytes(a)
            })
            .collect()
    }

    fn instances(&self) -> Result<Vec<InstanceStats>, MapError> {
        let label = self.require(section::INSTANCE_LABEL)?;
        let n = self.expect(label, Dtype::U16, &[None])?;
        let mean = self.require(section::INSTANCE_MEAN)?;
        self.expect(mean, Dtype::F64, &[Some(n), Some(3)])?;
        let unwhitening = self.require(section::INSTANCE_UNWHITENING)?;
        self.expect(unwhitening, Dtype::F64, &[Some(n), Some(3), Some(3)])?;
        let whitening = self.require(section::INSTANCE_WHITENING)?;
        self.expect(whitening, Dtype::F64, &[Some(n), Some(3), Some(3)])?;
        let (mean, w, w_inv) = (
            self.f64s(mean),
            self.f64s(unwhitening),
            self.f64s(whitening),
        );
        Ok(self
            .u16s(label)
            .into_iter()
            .enumerate()
            .map(|(i, label)| InstanceStats {
                label,
                mean: Vector3::from_column_slice(&mean[3 * i..3 * i + 3]),
                unwhitening: Matrix3::from_row_slice(&w[9 * i..9 * i + 9]),
                whitening: Matrix3::from_row_slice(&w_inv[9 * i..9 * i + 9]),
            })
            .collect())
    }

    /// All of a group's sections or none: returns them when present.
    fn group<const N: usize>(
        &self,
        names: [&str; N],
    ) -> Result<Option<[&'a SectionInfo; N]>, MapError> {
        let found = names.map(|n| self.find(n));
        if found.iter().all(Option::is_none) {
            return Ok(None);
        }
        let mut out = Vec::with_capacity(N);
        for (name, info) in names.iter().zip(found) {
            out.push(info.ok_or_else(|| MapError::MissingSection {
                path: self.source.to_owned(),
                section: (*name).to_owned(),
            })?);
        }
        Ok(out.try_into().ok())
    }

    fn cuboids(&self) -> Result<Option<Vec<Cuboid>>, MapError> {
        let Some([label, centre, half, yaw]) = self.group([
            section::CUBOID_LABEL,
            section::CUBOID_CENTRE,
            section::CUBOID_HALF_EXTENTS,
            section::CUBOID_YAW,
        ])?
        else {
            return Ok(None);
        };
        let k = self.expect(label, Dtype::U16, &[None])?;
        self.expect(centre, Dtype::F64, &[Some(k), Some(3)])?;
        self.expect(half, Dtype::F64, &[Some(k), Some(3)])?;
        self.expect(yaw, Dtype::F64, &[Some(k)])?;
        let (centre, half, yaw) = (self.f64s(centre), self.f64s(half), self.f64s(yaw));
        Ok(Some(
            self.u16s(label)
                .into_iter()
                .enumerate()
                .map(|(i, label)| Cuboid {
                    label,
                    centre: Vector3::from_column_slice(&centre[3 * i..3 * i + 3]),
                    half_extents: Vector3::from_column_slice(&half[3 * i..3 * i + 3]),
                    yaw: yaw[i],
                })
                .collect(),
        ))
    }

    fn points(&self) -> Result<Option<[Range<usize>; 3]>, MapError> {
        let Some([position, colour, label]) = self.group([
            section::POINT_POSITION,
            section::POINT_COLOUR,
            section::POINT_LABEL,
        ])?
        else {
            return Ok(None);
        };
        let p = self.expect(position, Dtype::F32, &[None, Some(3)])?;
        self.expect(colour, Dtype::U8, &[Some(p), Some(3)])?;
        self.expect(label, Dtype::U16, &[Some(p)])?;
        let positions: &[[f32; 3]] = bytemuck::cast_slice(self.data(position));
        if let Some(i) = positions
            .iter()
            .position(|q| !q.iter().all(|v| v.is_finite()))
        {
            return Err(self.invalid(
                section::POINT_POSITION,
                format!("position {i} is not finite"),
            ));
        }
        let range = |s: &SectionInfo| s.offset as usize..(s.offset + s.length) as usize;
        Ok(Some([range(position), range(colour), range(label)]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_timestamps() {
        assert_eq!(utc_timestamp(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_timestamp(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_timestamp(1_796_083_199), "2026-11-30T23:59:59Z");
    }

    #[test]
    fn dtype_names_match_serde() {
        for d in [
            Dtype::U8,
            Dtype::U16,
            Dtype::U32,
            Dtype::F32,
            Dtype::F64,
            Dtype::Json,
        ] {
            assert_eq!(
                serde_json::to_string(&d).unwrap(),
                format!("\"{}\"", d.name())
            );
        }
    }
}
