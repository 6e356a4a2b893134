//! A small reader and writer of NumPy `.npy` files (format versions 1 to 3).
//!
//! Reading accepts little- and big-endian `float32`/`float64` arrays in C or
//! Fortran order and returns rows of `f64`; writing produces version 1.0
//! files of `float64` or `bool`. Every error names the file and says how to
//! produce an acceptable one from NumPy.

use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use thiserror::Error;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Why a `.npy` file could not be read or written.
#[derive(Debug, Error)]
pub enum NpyError {
    /// The file could not be opened, read or written (missing, no permission).
    #[error("{}: cannot {action} the file; check the path", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// "read" or "write".
        action: &'static str,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file is not a `.npy` file, or its header is cut short or garbled.
    #[error("{}: not a valid .npy file ({reason}); write it with numpy.save", path.display())]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The element type is not one this reader converts (only float32/float64).
    #[error(
        "{}: dtype '{descr}' is not supported; save float32 or float64, e.g. numpy.save(path, a.astype(numpy.float64))",
        path.display()
    )]
    UnsupportedDtype {
        /// The file.
        path: PathBuf,
        /// NumPy's type string, e.g. `<i8`.
        descr: String,
    },
    /// The array does not have the shape the caller needs.
    #[error("{}: shape {actual} where {expected} is needed; reshape the array before saving", path.display())]
    WrongShape {
        /// The file.
        path: PathBuf,
        /// What was expected, e.g. `(N, 3)`.
        expected: String,
        /// What the file holds, e.g. `(10, 2)`.
        actual: String,
    },
    /// The data section is shorter or longer than the header's shape says.
    #[error(
        "{}: holds {actual} bytes of data where shape {shape} needs {expected}; the file is truncated or corrupt, save it again",
        path.display()
    )]
    SizeMismatch {
        /// The file.
        path: PathBuf,
        /// The header's shape.
        shape: String,
        /// Bytes needed.
        expected: usize,
        /// Bytes present.
        actual: usize,
    },
}

/// Element types this module reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Float {
    F32,
    F64,
}

/// A parsed header.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Header {
    float: Float,
    big_endian: bool,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// Shape as Python prints it: `(3,)`, `(10, 2)`.
fn shape_string(shape: &[usize]) -> String {
    if let [n] = shape {
        format!("({n},)")
    } else {
        let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
        format!("({})", parts.join(", "))
    }
}

/// Reads a two-dimensional float array of shape `(N, cols)` as rows of `f64`.
///
/// float32 values are widened exactly. Values are not checked for NaN here:
/// callers decide (and name the row).
pub fn read_rows<const COLS: usize>(path: &Path) -> Result<Vec<[f64; COLS]>, NpyError> {
    let bytes = fs::read(path).map_err(|source| NpyError::Io {
        path: path.to_path_buf(),
        action: "read",
        source,
    })?;
    let (header, data) = parse(path, &bytes)?;
    let expected = format!("(N, {COLS})");
    let rows = match header.shape.as_slice() {
        &[rows, cols] if cols == COLS => rows,
        _ => {
            return Err(NpyError::WrongShape {
                path: path.to_path_buf(),
                expected,
                actual: shape_string(&header.shape),
            });
        }
    };
    let width = match header.float {
        Float::F32 => 4,
        Float::F64 => 8,
    };
    let needed = rows
        .checked_mul(COLS)
        .and_then(|n| n.checked_mul(width))
        .ok_or_else(|| NpyError::BadHeader {
            path: path.to_path_buf(),
            reason: format!("shape {} overflows", shape_string(&header.shape)),
        })?;
    if data.len() != needed {
        return Err(NpyError::SizeMismatch {
            path: path.to_path_buf(),
            shape: shape_string(&header.shape),
            expected: needed,
            actual: data.len(),
        });
    }
    let value = |k: usize| -> f64 {
        let at = k * width;
        match (header.float, header.big_endian) {
            (Float::F64, false) => f64::from_le_bytes(take8(data, at)),
            (Float::F64, true) => f64::from_be_bytes(take8(data, at)),
            (Float::F32, false) => f64::from(f32::from_le_bytes(take4(data, at))),
            (Float::F32, true) => f64::from(f32::from_be_bytes(take4(data, at))),
        }
    };
    let out = (0..rows)
        .map(|r| {
            std::array::from_fn(|c| {
                // C order: element (r, c) at r * COLS + c; Fortran: c * rows + r.
                value(if header.fortran_order {
                    c * rows + r
                } else {
                    r * COLS + c
                })
            })
        })
        .collect();
    Ok(out)
}

fn take8(data: &[u8], at: usize) -> [u8; 8] {
    let mut b = [0; 8];
    b.copy_from_slice(&data[at..at + 8]);
    b
}

fn take4(data: &[u8], at: usize) -> [u8; 4] {
    let mut b = [0; 4];
    b.copy_from_slice(&data[at..at + 4]);
    b
}

/// Splits a file into its header and its data section.
fn parse<'a>(path: &Path, bytes: &'a [u8]) -> Result<(Header, &'a [u8]), NpyError> {
    let bad = |reason: String| NpyError::BadHeader {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad("missing the \\x93NUMPY magic".into()));
    }
    let major = bytes[6];
    let (len, start): (usize, usize) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("header cut short".into()));
            }
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (len as usize, 12)
        }
        v => return Err(bad(format!("format version {v} is unknown"))),
    };
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("header cut short".into()))?;
    let text =
        std::str::from_utf8(&bytes[start..end]).map_err(|_| bad("header is not text".into()))?;
    let header = parse_dict(text).map_err(|issue| match issue {
        Issue::Garbled(reason) => bad(reason),
        Issue::Dtype(descr) => NpyError::UnsupportedDtype {
            path: path.to_path_buf(),
            descr,
        },
    })?;
    Ok((header, &bytes[end..]))
}

/// What is wrong with a header dictionary.
#[derive(Debug)]
enum Issue {
    /// Not the dictionary NumPy writes.
    Garbled(String),
    /// A well-formed header with an element type this reader does not convert.
    Dtype(String),
}

impl From<String> for Issue {
    fn from(reason: String) -> Self {
        Self::Garbled(reason)
    }
}

/// Parses the header dictionary, e.g.
/// `{'descr': '<f8', 'fortran_order': False, 'shape': (3, 2), }`.
fn parse_dict(text: &str) -> Result<Header, Issue> {
    let text = text.trim_end_matches(['\n', ' ', '\0']);
    let inner = text
        .trim()
        .strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .ok_or_else(|| format!("header {text:?} is not a dictionary"))?;
    let descr = value_of(inner, "descr")?;
    let descr = descr
        .trim()
        .trim_matches(|c| c == '\'' || c == '"')
        .to_string();
    let fortran = match value_of(inner, "fortran_order")?.trim() {
        "True" => true,
        "False" => false,
        other => return Err(format!("fortran_order {other:?} is not True or False").into()),
    };
    let shape_text = value_of(inner, "shape")?;
    let shape_inner = shape_text
        .trim()
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("shape {shape_text:?} is not a tuple"))?;
    let shape = shape_inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("shape entry {s:?} is not a count"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let (big_endian, float) = match descr.as_str() {
        "<f8" | "=f8" | "f8" => (false, Float::F64),
        ">f8" => (true, Float::F64),
        "<f4" | "=f4" | "f4" => (false, Float::F32),
        ">f4" => (true, Float::F32),
        _ => return Err(Issue::Dtype(descr)),
    };
    Ok(Header {
        float,
        big_endian,
        fortran_order: fortran,
        shape,
    })
}

/// The text of `key`'s value in the dictionary body: up to the next
/// top-level comma (tuples may contain commas).
fn value_of<'a>(inner: &'a str, key: &str) -> Result<&'a str, String> {
    let find = |quote: char| inner.find(&format!("{quote}{key}{quote}"));
    let at = find('\'')
        .or_else(|| find('"'))
        .ok_or_else(|| format!("header has no '{key}'"))?;
    let rest = &inner[at + key.len() + 2..];
    let colon = rest
        .find(':')
        .ok_or_else(|| format!("'{key}' has no value"))?;
    let rest = &rest[colon + 1..];
    let mut depth = 0_i32;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' if depth == 0 => return Ok(&rest[..i]),
            _ => {}
        }
    }
    Ok(rest)
}

/// Data to write.
#[derive(Debug, Clone, Copy)]
pub enum Data<'a> {
    /// `float64`, C order.
    F64(&'a [f64]),
    /// `bool`, one byte each.
    Bool(&'a [bool]),
}

/// Writes an array as a version 1.0 `.npy` file.
///
/// `shape`'s product must equal the number of values.
pub fn write(path: &Path, shape: &[usize], data: Data<'_>) -> Result<(), NpyError> {
    let (descr, count) = match data {
        Data::F64(v) => ("<f8", v.len()),
        Data::Bool(v) => ("|b1", v.len()),
    };
    if shape.iter().product::<usize>() != count {
        return Err(NpyError::WrongShape {
            path: path.to_path_buf(),
            expected: format!("{count} values"),
            actual: shape_string(shape),
        });
    }
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}",
        shape_string(shape)
    );
    // Pad so that the data starts on a multiple of 64 bytes, ending in '\n'.
    let unpadded = MAGIC.len() + 4 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    for _ in 0..pad {
        dict.push(' ');
    }
    let _ = writeln!(dict);
    let header_len = u16::try_from(dict.len()).map_err(|_| NpyError::WrongShape {
        path: path.to_path_buf(),
        expected: "a shape whose header fits in 64 KiB".into(),
        actual: shape_string(shape),
    })?;
    let mut out = Vec::with_capacity(dict.len() + 10 + count * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    match data {
        Data::F64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        Data::Bool(v) => out.extend(v.iter().map(|&b| u8::from(b))),
    }
    let io = |source| NpyError::Io {
        path: path.to_path_buf(),
        action: "write",
        source,
    };
    let mut file = fs::File::create(path).map_err(io)?;
    file.write_all(&out).map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("gucr-npy-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// Bytes of a .npy file with a hand-written header.
    fn raw(header: &str, data: &[u8]) -> Vec<u8> {
        let mut v = MAGIC.to_vec();
        v.extend_from_slice(&[1, 0]);
        v.extend_from_slice(&(header.len() as u16).to_le_bytes());
        v.extend_from_slice(header.as_bytes());
        v.extend_from_slice(data);
        v
    }

    #[test]
    fn round_trip_f64() {
        let p = tmp("rt.npy");
        let values: Vec<f64> = (0..12).map(|i| f64::from(i) * 0.5 - 1.0).collect();
        write(&p, &[4, 3], Data::F64(&values)).unwrap();
        let bytes = fs::read(&p).unwrap();
        assert_eq!((bytes.len() - 12 * 8) % 64, 0, "data is 64-byte aligned");
        let rows = read_rows::<3>(&p).unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[1], [0.5, 1.0, 1.5]);
    }

    #[test]
    fn reads_f32_big_endian_and_fortran_order() {
        let p = tmp("f4.npy");
        // Fortran order (2, 2) float32 big-endian: columns stored one after another.
        let data: Vec<u8> = [1.0_f32, 2.0, 3.0, 4.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        fs::write(
            &p,
            raw(
                "{'descr': '>f4', 'fortran_order': True, 'shape': (2, 2), }\n",
                &data,
            ),
        )
        .unwrap();
        assert_eq!(read_rows::<2>(&p).unwrap(), vec![[1.0, 3.0], [2.0, 4.0]]);
    }

    #[test]
    fn rejects_wrong_shape_dtype_truncation_and_garbage() {
        let p = tmp("bad.npy");
        write(&p, &[3, 2], Data::F64(&[0.0; 6])).unwrap();
        let e = read_rows::<3>(&p).unwrap_err();
        assert!(matches!(e, NpyError::WrongShape { .. }), "{e}");
        assert!(e.to_string().contains("(3, 2)") && e.to_string().contains("(N, 3)"));

        let mut bytes = fs::read(&p).unwrap();
        bytes.truncate(bytes.len() - 5);
        fs::write(&p, &bytes).unwrap();
        assert!(matches!(
            read_rows::<2>(&p).unwrap_err(),
            NpyError::SizeMismatch { .. }
        ));

        fs::write(
            &p,
            raw(
                "{'descr': '<i8', 'fortran_order': False, 'shape': (1, 2), }\n",
                &[0; 16],
            ),
        )
        .unwrap();
        let e = read_rows::<2>(&p).unwrap_err();
        assert!(
            matches!(e, NpyError::UnsupportedDtype { ref descr, .. } if descr == "<i8"),
            "{e}"
        );

        fs::write(&p, b"hello, world").unwrap();
        assert!(matches!(
            read_rows::<2>(&p).unwrap_err(),
            NpyError::BadHeader { .. }
        ));
        let e = read_rows::<2>(&tmp("does-not-exist.npy")).unwrap_err();
        assert!(matches!(e, NpyError::Io { .. }));
        assert!(e.to_string().contains("does-not-exist.npy"));
    }

    #[test]
    fn one_dimensional_shape_is_printed_like_python() {
        assert_eq!(shape_string(&[5]), "(5,)");
        assert_eq!(shape_string(&[5, 3]), "(5, 3)");
        assert_eq!(shape_string(&[]), "()");
    }
}
