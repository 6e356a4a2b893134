//! Writing: [`GMapBuilder`] checks the parts and lays out the file in
//! memory (header, manifest, aligned sections), borrowing large arrays so
//! that each byte is copied once.

use std::path::PathBuf;

use nalgebra::Vector3;
use serde::Serialize;
use serde_json::Value;

use super::GMap;
use super::check::{
    check_contract, check_cuboids, check_instances, check_labels, check_object, check_points,
};
use super::format::{
    ALIGNMENT, Dtype, FORMAT_NAME, FORMAT_VERSION, HEADER_LEN, MAGIC, Manifest, NetworkInput,
    SectionInfo, align_up, row_major, section, shape_matches,
};
use crate::camera::Camera;
use crate::labels::LabelTable;
use crate::map::cuboid::Cuboid;
use crate::map::error::MapError;
use crate::model::NetworkContract;
use crate::pointcloud::PointCloud;
use crate::unwhiten::InstanceStats;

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
    #[allow(
        clippy::too_many_lines,
        reason = "one section after another in file order, after the checks; splitting it would scatter the layout"
    )]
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
