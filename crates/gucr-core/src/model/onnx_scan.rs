//! A scan of an ONNX model's bytes for tensors whose data lives in other
//! files, before ONNX Runtime sees them.
//!
//! An ONNX `TensorProto` may say `data_location: EXTERNAL` and name a file
//! (`external_data { key: "location" value: "../../etc/passwd" }`); ONNX
//! Runtime then reads that file, relative to the model's folder or, for a
//! model given as bytes (a map's network), to the working directory. A
//! network inside a `.gmap` is self-contained by definition, so any such
//! reference is refused here. The scan walks the protobuf wire format over
//! the messages that can hold tensors: `ModelProto.graph` and `.functions`,
//! `GraphProto.initializer`, `.sparse_initializer` and `.node`,
//! `NodeProto.attribute`, and `AttributeProto.t`, `.tensors`, `.g`, `.graphs`,
//! `.sparse_tensor` and `.sparse_tensors` (subgraphs of `If` and `Loop`
//! included), to a bounded depth. Everything else is skipped by its wire
//! type, so it is a few microseconds per megabyte and needs no ONNX schema
//! crate.

/// A tensor whose data is in another file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExternalTensor {
    /// The tensor's name (may be empty).
    pub name: String,
    /// The file it names (`external_data`'s `location`), if any.
    pub location: Option<String>,
}

/// Why the scan could not finish: the bytes are not a well-formed protobuf.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanError(pub String);

/// Nested graphs deeper than this are refused (a crafted model could
/// otherwise recurse without end).
const MAX_DEPTH: usize = 64;

/// The tensors of `model` (ONNX `ModelProto` bytes) that reference external
/// data, in file order.
///
/// # Errors
/// [`ScanError`] when the bytes are not a well-formed protobuf (truncated
/// fields, lengths past the end, nesting deeper than 64).
pub fn external_tensors(model: &[u8]) -> Result<Vec<ExternalTensor>, ScanError> {
    let mut out = Vec::new();
    scan(model, Message::Model, 0, &mut out)?;
    Ok(out)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Message {
    Model,
    Function,
    Graph,
    Node,
    Attribute,
    Tensor,
    SparseTensor,
}

impl Message {
    /// The message a length-delimited field of `self` holds, if it is one
    /// that can contain tensors.
    fn child(self, field: u64) -> Option<Self> {
        match (self, field) {
            (Self::Model, 7) | (Self::Attribute, 6 | 11) => Some(Self::Graph),
            (Self::Model, 25) => Some(Self::Function),
            (Self::Graph, 1) | (Self::Function, 7) => Some(Self::Node),
            (Self::Graph, 5) | (Self::Attribute, 5 | 10) | (Self::SparseTensor, 1 | 2) => {
                Some(Self::Tensor)
            }
            (Self::Graph, 15) | (Self::Attribute, 22 | 23) => Some(Self::SparseTensor),
            (Self::Node, 5) => Some(Self::Attribute),
            _ => None,
        }
    }
}

struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn varint(&mut self) -> Result<u64, ScanError> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let Some(&b) = self.bytes.get(self.at) else {
                return Err(ScanError(format!("truncated varint at byte {}", self.at)));
            };
            self.at += 1;
            value |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(ScanError(format!(
            "varint longer than 10 bytes at byte {}",
            self.at
        )))
    }

    fn take(&mut self, n: u64) -> Result<&'a [u8], ScanError> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| self.at.checked_add(n))
            .filter(|&end| end <= self.bytes.len())
            .ok_or_else(|| {
                ScanError(format!(
                    "a field of {n} bytes at byte {} runs past the end ({} bytes)",
                    self.at,
                    self.bytes.len()
                ))
            })?;
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }
}

fn scan(
    bytes: &[u8],
    kind: Message,
    depth: usize,
    out: &mut Vec<ExternalTensor>,
) -> Result<(), ScanError> {
    if depth > MAX_DEPTH {
        return Err(ScanError(format!("graphs nested deeper than {MAX_DEPTH}")));
    }
    let mut c = Cursor { bytes, at: 0 };
    let (mut name, mut location, mut external) = (String::new(), None, false);
    while c.at < bytes.len() {
        let key = c.varint()?;
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => {
                let value = c.varint()?;
                // TensorProto.data_location = 14; EXTERNAL = 1.
                if kind == Message::Tensor && field == 14 && value == 1 {
                    external = true;
                }
            }
            1 => {
                c.take(8)?;
            }
            5 => {
                c.take(4)?;
            }
            2 => {
                let len = c.varint()?;
                let body = c.take(len)?;
                if kind == Message::Tensor {
                    match field {
                        8 => name = String::from_utf8_lossy(body).into_owned(),
                        13 => {
                            external = true;
                            if let Some(loc) = location_of(body)? {
                                location = Some(loc);
                            }
                        }
                        _ => {}
                    }
                } else if let Some(child) = kind.child(field) {
                    scan(body, child, depth + 1, out)?;
                }
            }
            other => {
                return Err(ScanError(format!(
                    "wire type {other} (field {field}) at byte {} is not used by ONNX",
                    c.at
                )));
            }
        }
    }
    if external {
        out.push(ExternalTensor { name, location });
    }
    Ok(())
}

/// The value of a `StringStringEntryProto` whose key is `location`.
fn location_of(entry: &[u8]) -> Result<Option<String>, ScanError> {
    let mut c = Cursor {
        bytes: entry,
        at: 0,
    };
    let (mut key, mut value) = (None, None);
    while c.at < entry.len() {
        let tag = c.varint()?;
        if tag & 7 != 2 {
            return Err(ScanError(
                "external_data entry with a non-string field".into(),
            ));
        }
        let len = c.varint()?;
        let body = String::from_utf8_lossy(c.take(len)?).into_owned();
        match tag >> 3 {
            1 => key = Some(body),
            2 => value = Some(body),
            _ => {}
        }
    }
    Ok(value.filter(|_| key.as_deref() == Some("location")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn varint(mut v: u64, out: &mut Vec<u8>) {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(b);
                return;
            }
            out.push(b | 0x80);
        }
    }

    fn field(number: u64, body: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        varint(number << 3 | 2, &mut out);
        varint(body.len() as u64, &mut out);
        out.extend_from_slice(body);
        out
    }

    fn tensor(name: &str, external: Option<&str>) -> Vec<u8> {
        let mut t = field(8, name.as_bytes());
        t.extend(field(9, &[0u8; 16])); // raw_data
        if let Some(loc) = external {
            let mut entry = field(1, b"location");
            entry.extend(field(2, loc.as_bytes()));
            t.extend(field(13, &entry));
            t.extend([14 << 3, 1]); // data_location: EXTERNAL
        }
        t
    }

    fn model(graph: &[u8]) -> Vec<u8> {
        let mut m = vec![1 << 3, 9]; // ir_version 9
        m.extend(field(7, graph));
        m
    }

    #[test]
    fn an_initializer_naming_a_file_is_found() {
        let mut graph = field(5, &tensor("w", None));
        graph.extend(field(5, &tensor("secret", Some("../../etc/passwd"))));
        let found = external_tensors(&model(&graph)).unwrap();
        assert_eq!(
            found,
            vec![ExternalTensor {
                name: "secret".into(),
                location: Some("../../etc/passwd".into()),
            }]
        );
        assert!(
            external_tensors(&model(&field(5, &tensor("w", None))))
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn a_tensor_in_a_subgraph_attribute_is_found() {
        // Node -> attribute g (an If branch) -> initializer.
        let inner = field(5, &tensor("deep", Some("x.bin")));
        let attribute = field(6, &inner);
        let node = field(5, &attribute);
        let graph = field(1, &node);
        let found = external_tensors(&model(&graph)).unwrap();
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].name, "deep");
    }

    #[test]
    fn malformed_bytes_are_an_error_not_a_panic() {
        let good = model(&field(5, &tensor("w", None)));
        for cut in 1..good.len() {
            // Every truncation either scans (a prefix can be a valid message)
            // or is an error; none panics.
            let _ = external_tensors(&good[..cut]);
        }
        assert!(external_tensors(&[0x0b]).is_err()); // wire type 3 (groups)
        assert!(external_tensors(&[0x3a, 0xff, 0xff, 0xff, 0xff, 0x0f]).is_err());
        // Nesting past the bound.
        let mut deep = field(5, &tensor("w", None));
        for _ in 0..80 {
            deep = field(1, &field(5, &field(6, &deep)));
        }
        assert!(external_tensors(&model(&deep)).is_err());
    }
}
