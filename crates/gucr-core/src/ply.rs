//! Binary PLY files of labelled point clouds.
//!
//! [`write_ply`] writes `binary_little_endian 1.0` with one `vertex` element
//! whose properties are `float x, y, z`, `uchar red, green, blue` and
//! `ushort label` (15 bytes per point): the format that Blender, `MeshLab`,
//! `CloudCompare` and `Open3D` read, with the label as an extra property.
//! [`write_ply_with_extras`] appends further `uint` or `float` properties per
//! point (a results cloud carries `query` and `error_m`), which
//! [`read_ply_with_extras`] reads back by name and [`read_ply`] ignores.
//!
//! [`read_ply`] reads any binary little-endian PLY whose only element is
//! `vertex` with at least those seven properties (in any order; positions may
//! be `float` or `double`, the label any unsigned integer type that fits a
//! [`LabelId`]); it checks the header, that the body holds exactly the
//! announced number of points, and that every position is finite.

use std::fmt::Write as _;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use thiserror::Error;

use crate::labels::LabelId;
use crate::pointcloud::PointCloud;

/// Errors of PLY reading and writing. Each names the file.
#[derive(Debug, Error)]
pub enum PlyError {
    /// The file could not be opened, read or written (missing file, no
    /// permission, full disk). Check the path.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The header is not a PLY header gucr can read (not a PLY file, ASCII
    /// or big-endian format, list properties, missing `end_header`). Re-export
    /// the cloud as binary little-endian PLY.
    #[error("{}: bad PLY header at line {line}: {reason}", path.display())]
    Header {
        /// The file.
        path: PathBuf,
        /// 1-based header line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A required vertex property (`x`, `y`, `z`, `red`, `green`, `blue`,
    /// `label`) is missing or has a type that cannot hold it.
    #[error("{}: vertex property {name}: {reason}", path.display())]
    Property {
        /// The file.
        path: PathBuf,
        /// The property.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The body is shorter or longer than the header announces: the file was
    /// cut off while copying or writing, or its header lies. Re-create it.
    #[error(
        "{}: body has {actual} bytes but the header announces {points} points of {stride} bytes \
         ({expected} bytes): the file is truncated or corrupt",
        path.display()
    )]
    Length {
        /// The file.
        path: PathBuf,
        /// Number of points in the header.
        points: usize,
        /// Bytes per point.
        stride: usize,
        /// Expected body length.
        expected: usize,
        /// Actual body length.
        actual: usize,
    },
    /// A value in the body is unusable: a NaN or infinite coordinate, or a
    /// label too large for a 16-bit label id.
    #[error("{}: point {index}: {reason}", path.display())]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The point.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// An extra property given to the writer has a bad name or the wrong
    /// number of values.
    #[error("{}: extra property {name:?}: {reason}", path.display())]
    BadExtra {
        /// The file that was to be written.
        path: PathBuf,
        /// The property.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// The cloud given to the writer has fields of different lengths.
    #[error(
        "{}: point cloud has {positions} positions, {colours} colours and {labels} labels; \
         they must be equal",
        path.display()
    )]
    MismatchedCloud {
        /// The file that was to be written.
        path: PathBuf,
        /// Number of positions.
        positions: usize,
        /// Number of colours.
        colours: usize,
        /// Number of labels.
        labels: usize,
    },
}

/// Bytes per point written by [`write_ply`].
pub const PLY_BYTES_PER_POINT: usize = 15;

/// Values of one extra per-point property (beyond position, colour and
/// label): the query a predicted point came from, its error, a confidence.
#[derive(Debug, Clone, Copy)]
pub enum ExtraValues<'a> {
    /// Written as PLY `uint`.
    U32(&'a [u32]),
    /// Written as PLY `float`.
    F32(&'a [f32]),
}

impl ExtraValues<'_> {
    fn len(&self) -> usize {
        match self {
            Self::U32(v) => v.len(),
            Self::F32(v) => v.len(),
        }
    }

    fn ply_type(&self) -> &'static str {
        match self {
            Self::U32(_) => "uint",
            Self::F32(_) => "float",
        }
    }

    fn write(&self, i: usize, out: &mut Vec<u8>) {
        match self {
            Self::U32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
            Self::F32(v) => out.extend_from_slice(&v[i].to_le_bytes()),
        }
    }
}

/// Extra properties read back, in the order asked for: `None` where the
/// file has no property of that name, else one value per point.
pub type ExtraColumns = Vec<Option<Vec<f64>>>;

/// One extra per-point property: its PLY name and values (one per point).
#[derive(Debug, Clone, Copy)]
pub struct PointExtra<'a> {
    /// The property name in the header (`query`, `error_m`, ...).
    pub name: &'a str,
    /// One value per point.
    pub values: ExtraValues<'a>,
}

/// The fixed colour of a label, for clouds whose points have no colour of
/// their own (predicted scene coordinates).
///
/// Label tables carry no colours, so the colour is a function of the id
/// alone and the same in every file, run and program: hue steps by the
/// golden ratio per id (neighbouring ids get distinct hues), saturation
/// 0.65, value 0.95, converted from HSV to 8-bit RGB.
pub fn label_colour(label: LabelId) -> [u8; 3] {
    const GOLDEN: f64 = 0.618_033_988_749_895;
    let h = (f64::from(label) * GOLDEN).fract() * 6.0;
    let (s, v) = (0.65, 0.95);
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let m = v - c;
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let byte = |f: f64| ((f + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [byte(r), byte(g), byte(b)]
}

/// The header written for `count` points with the given extra properties.
fn header(count: usize, extras: &[PointExtra<'_>]) -> String {
    let mut head = format!(
        "ply\nformat binary_little_endian 1.0\n\
         comment gucr labelled point cloud: world frame, metres, z up\n\
         element vertex {count}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         property ushort label\n"
    );
    for e in extras {
        let _ = writeln!(head, "property {} {}", e.values.ply_type(), e.name);
    }
    head.push_str("end_header\n");
    head
}

/// Serialises a cloud to PLY bytes (see the module docs for the layout).
pub fn ply_bytes(cloud: &PointCloud, path_for_errors: &Path) -> Result<Vec<u8>, PlyError> {
    ply_bytes_with_extras(cloud, &[], path_for_errors)
}

/// Serialises a cloud with extra per-point properties, written after
/// `label` in the order given. Every extra must have one value per point
/// and a name that is not one of the seven standard properties.
pub fn ply_bytes_with_extras(
    cloud: &PointCloud,
    extras: &[PointExtra<'_>],
    path_for_errors: &Path,
) -> Result<Vec<u8>, PlyError> {
    let n = cloud.positions.len();
    if cloud.colours.len() != n || cloud.labels.len() != n {
        return Err(PlyError::MismatchedCloud {
            path: path_for_errors.to_path_buf(),
            positions: n,
            colours: cloud.colours.len(),
            labels: cloud.labels.len(),
        });
    }
    for (k, e) in extras.iter().enumerate() {
        let bad_name = e.name.is_empty()
            || e.name.contains(char::is_whitespace)
            || STANDARD_PROPERTIES.contains(&e.name)
            || extras[..k].iter().any(|o| o.name == e.name);
        if bad_name || e.values.len() != n {
            return Err(PlyError::BadExtra {
                path: path_for_errors.to_path_buf(),
                name: e.name.to_string(),
                reason: if bad_name {
                    "the name is empty, has spaces, repeats or is a standard property".into()
                } else {
                    format!("{} values for {n} points", e.values.len())
                },
            });
        }
    }
    let head = header(n, extras);
    let extra_bytes = 4 * extras.len();
    let mut out = Vec::with_capacity(head.len() + n * (PLY_BYTES_PER_POINT + extra_bytes));
    out.extend_from_slice(head.as_bytes());
    for (i, ((p, c), l)) in cloud
        .positions
        .iter()
        .zip(&cloud.colours)
        .zip(&cloud.labels)
        .enumerate()
    {
        for v in [p.x, p.y, p.z] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(c);
        out.extend_from_slice(&l.to_le_bytes());
        for e in extras {
            e.values.write(i, &mut out);
        }
    }
    Ok(out)
}

const STANDARD_PROPERTIES: [&str; 7] = ["x", "y", "z", "red", "green", "blue", "label"];

/// Writes a cloud as binary little-endian PLY; returns the bytes written.
pub fn write_ply(path: &Path, cloud: &PointCloud) -> Result<u64, PlyError> {
    write_ply_with_extras(path, cloud, &[])
}

/// Writes a cloud with extra per-point properties (see
/// [`ply_bytes_with_extras`]); returns the bytes written.
pub fn write_ply_with_extras(
    path: &Path,
    cloud: &PointCloud,
    extras: &[PointExtra<'_>],
) -> Result<u64, PlyError> {
    let bytes = ply_bytes_with_extras(cloud, extras, path)?;
    let io = |source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = fs::File::create(path).map_err(io)?;
    let mut w = BufWriter::new(file);
    w.write_all(&bytes).map_err(io)?;
    w.flush().map_err(io)?;
    Ok(bytes.len() as u64)
}

/// Reads a PLY file written by [`write_ply`] or any compatible tool.
pub fn read_ply(path: &Path) -> Result<PointCloud, PlyError> {
    Ok(read_ply_with_extras(path, &[])?.0)
}

/// Reads a PLY file and the named extra per-point properties, each as f64
/// (`None` where the file has no such property).
pub fn read_ply_with_extras(
    path: &Path,
    names: &[&str],
) -> Result<(PointCloud, ExtraColumns), PlyError> {
    let bytes = fs::read(path).map_err(|source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_ply_with_extras(&bytes, path, names)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Reads a value at `at` as f64 (exact for every type but large u32/i32
    /// which are still exact in f64).
    #[inline]
    fn read(self, bytes: &[u8], at: usize) -> f64 {
        let b = &bytes[at..at + self.size()];
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

/// Parses PLY bytes; `path` is only used in errors.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<PointCloud, PlyError> {
    Ok(parse_ply_with_extras(bytes, path, &[])?.0)
}

/// Parses PLY bytes and the named extra per-point properties (see
/// [`read_ply_with_extras`]); `path` is only used in errors.
#[allow(
    clippy::too_many_lines,
    reason = "a reader that checks the PLY header property by property, each check with its own error"
)]
pub fn parse_ply_with_extras(
    bytes: &[u8],
    path: &Path,
    names: &[&str],
) -> Result<(PointCloud, ExtraColumns), PlyError> {
    let header_err = |line: usize, reason: String| PlyError::Header {
        path: path.to_path_buf(),
        line,
        reason,
    };
    // The header is ASCII lines up to and including "end_header\n".
    let mut pos = 0usize;
    let mut lines: Vec<String> = Vec::new();
    loop {
        let Some(rel) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(header_err(
                lines.len() + 1,
                "no end_header line (not a PLY file, or truncated inside the header)".into(),
            ));
        };
        let raw = &bytes[pos..pos + rel];
        pos += rel + 1;
        let Ok(text) = std::str::from_utf8(raw) else {
            return Err(header_err(
                lines.len() + 1,
                "header line is not text".into(),
            ));
        };
        let text = text.trim_end_matches('\r').trim().to_string();
        let done = text == "end_header";
        lines.push(text);
        if done {
            break;
        }
        if lines.len() > 10_000 {
            return Err(header_err(lines.len(), "header has no end_header".into()));
        }
    }
    if lines.first().map(String::as_str) != Some("ply") {
        return Err(header_err(1, "the file does not start with `ply`".into()));
    }
    let mut count: Option<usize> = None;
    let mut format_seen = false;
    let mut props: Vec<(String, Scalar)> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        let n = i + 1;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment" | "obj_info", ..] | ["end_header"] => {}
            ["format", fmt, version] => {
                if *fmt != "binary_little_endian" {
                    return Err(header_err(
                        n,
                        format!("format {fmt} is not supported; only binary_little_endian"),
                    ));
                }
                if *version != "1.0" {
                    return Err(header_err(n, format!("PLY version {version} is not 1.0")));
                }
                format_seen = true;
            }
            ["element", name, len] => {
                if *name != "vertex" || count.is_some() {
                    return Err(header_err(
                        n,
                        format!("element {name}: only one `vertex` element is supported"),
                    ));
                }
                count = Some(len.parse().map_err(|_| {
                    header_err(n, format!("element vertex count {len:?} is not a number"))
                })?);
            }
            ["property", "list", ..] => {
                return Err(header_err(n, "list properties are not supported".into()));
            }
            ["property", ty, name] => {
                if count.is_none() {
                    return Err(header_err(n, "property before any element".into()));
                }
                let ty = Scalar::parse(ty)
                    .ok_or_else(|| header_err(n, format!("unknown property type {ty}")))?;
                if props.iter().any(|(p, _)| p == name) {
                    return Err(header_err(n, format!("property {name} appears twice")));
                }
                props.push(((*name).to_string(), ty));
            }
            _ => return Err(header_err(n, format!("unexpected header line {line:?}"))),
        }
    }
    if !format_seen {
        return Err(header_err(2, "no format line".into()));
    }
    let Some(count) = count else {
        return Err(header_err(lines.len(), "no `element vertex` line".into()));
    };

    let stride: usize = props.iter().map(|(_, t)| t.size()).sum();
    let offset_of = |name: &'static str, allowed: &[Scalar]| {
        let mut at = 0usize;
        for (p, t) in &props {
            if p == name {
                if !allowed.contains(t) {
                    return Err(PlyError::Property {
                        path: path.to_path_buf(),
                        name,
                        reason: format!("type {t:?} is not one of {allowed:?}"),
                    });
                }
                return Ok((at, *t));
            }
            at += t.size();
        }
        Err(PlyError::Property {
            path: path.to_path_buf(),
            name,
            reason: "missing".into(),
        })
    };
    let float = [Scalar::F32, Scalar::F64];
    let colour = [Scalar::U8];
    let label_types = [
        Scalar::U8,
        Scalar::U16,
        Scalar::U32,
        Scalar::I32,
        Scalar::I16,
    ];
    let x = offset_of("x", &float)?;
    let y = offset_of("y", &float)?;
    let z = offset_of("z", &float)?;
    let r = offset_of("red", &colour)?;
    let g = offset_of("green", &colour)?;
    let b = offset_of("blue", &colour)?;
    let l = offset_of("label", &label_types)?;

    let body = &bytes[pos..];
    let expected = count.saturating_mul(stride);
    if body.len() != expected {
        return Err(PlyError::Length {
            path: path.to_path_buf(),
            points: count,
            stride,
            expected,
            actual: body.len(),
        });
    }
    let mut cloud = PointCloud {
        positions: Vec::with_capacity(count),
        colours: Vec::with_capacity(count),
        labels: Vec::with_capacity(count),
    };
    for i in 0..count {
        let base = i * stride;
        let p = Vector3::new(
            x.1.read(body, base + x.0),
            y.1.read(body, base + y.0),
            z.1.read(body, base + z.0),
        );
        if !p.iter().all(|v| v.is_finite()) {
            return Err(PlyError::BadValue {
                path: path.to_path_buf(),
                index: i,
                reason: format!("non-finite position ({}, {}, {})", p.x, p.y, p.z),
            });
        }
        let label = l.1.read(body, base + l.0);
        if !(0.0..=f64::from(LabelId::MAX)).contains(&label) {
            return Err(PlyError::BadValue {
                path: path.to_path_buf(),
                index: i,
                reason: format!("label {label} does not fit a 16-bit label id"),
            });
        }
        cloud.positions.push(p.cast::<f32>());
        cloud
            .colours
            .push([body[base + r.0], body[base + g.0], body[base + b.0]]);
        cloud.labels.push(label as LabelId);
    }
    let extras = names
        .iter()
        .map(|name| {
            let mut at = 0usize;
            let (offset, ty) = props.iter().find_map(|(p, t)| {
                let here = at;
                at += t.size();
                (p == name).then_some((here, *t))
            })?;
            Some(
                (0..count)
                    .map(|i| ty.read(body, i * stride + offset))
                    .collect(),
            )
        })
        .collect();
    Ok((cloud, extras))
}
