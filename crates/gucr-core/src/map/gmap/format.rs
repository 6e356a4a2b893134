//! The format's constants, section names and manifest types (version 1;
//! `docs/gmap.md` is the specification).

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::camera::Camera;
use crate::model::{ChannelOrder, NetworkContract};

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

    pub(super) fn check(&self) -> Result<(), String> {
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
fn utc_timestamp(unix_s: u64) -> String {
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

/// A 3x3 matrix as the 9 values of its rows, the layout of the
/// `instances.unwhitening` and `instances.whitening` sections.
pub fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    // nalgebra stores columns: the transpose's storage is the rows.
    out.copy_from_slice(m.transpose().as_slice());
    out
}

/// Whether `length` bytes hold an array of this dtype and shape.
pub(super) fn shape_matches(dtype: Dtype, shape: &[u64], length: u64) -> bool {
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

pub(super) fn align_up(x: u64) -> u64 {
    x.div_ceil(ALIGNMENT) * ALIGNMENT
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
    fn row_major_lists_the_rows() {
        let m = Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0);
        assert_eq!(row_major(&m), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(Matrix3::from_row_slice(&row_major(&m)), m);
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
