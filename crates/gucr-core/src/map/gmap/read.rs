//! Reading: the structure first (header, manifest, every checksum and the
//! zero padding), then each section decoded and checked; damage gives an
//! error naming the file and the section.

use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use serde_json::Value;

use super::GMap;
use super::check::{check_contract, check_cuboids, check_instances, check_labels, check_object};
use super::format::{
    ALIGNMENT, Dtype, FORMAT_NAME, FORMAT_VERSION, HEADER_LEN, MAGIC, Manifest, NetworkInput,
    SectionInfo, section, shape_matches,
};
use crate::camera::Camera;
use crate::labels::LabelTable;
use crate::map::cuboid::Cuboid;
use crate::map::error::MapError;
use crate::model::NetworkContract;
use crate::unwhiten::InstanceStats;

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

impl GMap {
    /// Checks everything and decodes the small sections.
    pub(super) fn parse(buffer: Vec<u64>, len: usize, source: PathBuf) -> Result<Self, MapError> {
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
                reader.check_shape(info, Dtype::U8, &[None])?;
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
#[allow(
    clippy::too_many_lines,
    reason = "a reader that checks the header and manifest field by field, each check with its own error naming the section"
)]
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
    fn check_shape(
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
        self.check_shape(info, Dtype::Json, &[None])?;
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
        let n = self.check_shape(label, Dtype::U16, &[None])?;
        let mean = self.require(section::INSTANCE_MEAN)?;
        self.check_shape(mean, Dtype::F64, &[Some(n), Some(3)])?;
        let unwhitening = self.require(section::INSTANCE_UNWHITENING)?;
        self.check_shape(unwhitening, Dtype::F64, &[Some(n), Some(3), Some(3)])?;
        let whitening = self.require(section::INSTANCE_WHITENING)?;
        self.check_shape(whitening, Dtype::F64, &[Some(n), Some(3), Some(3)])?;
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
        let k = self.check_shape(label, Dtype::U16, &[None])?;
        self.check_shape(centre, Dtype::F64, &[Some(k), Some(3)])?;
        self.check_shape(half, Dtype::F64, &[Some(k), Some(3)])?;
        self.check_shape(yaw, Dtype::F64, &[Some(k)])?;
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
        let p = self.check_shape(position, Dtype::F32, &[None, Some(3)])?;
        self.check_shape(colour, Dtype::U8, &[Some(p), Some(3)])?;
        self.check_shape(label, Dtype::U16, &[Some(p)])?;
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
