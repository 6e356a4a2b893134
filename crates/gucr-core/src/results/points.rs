//! A query's share of the cumulative cloud, and its chunk in
//! `points.partial`.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::labels::LabelId;
use crate::localise::Localised;

/// A query's share of the cumulative cloud: predicted scene coordinates of
/// its instance pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct QueryPoints {
    /// World positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Predicted label per point.
    pub labels: Vec<LabelId>,
    /// Distance to the true scene coordinate (NaN: no truth).
    pub error_m: Vec<f32>,
}

impl QueryPoints {
    /// At most `max` of `loc`'s scene points (evenly spaced over the image,
    /// so the choice is deterministic), with their errors against
    /// `truth_xyz` (one per output pixel; `None`: errors are NaN).
    pub fn select(loc: &Localised, truth_xyz: Option<&[[f32; 3]]>, max: usize) -> Self {
        let all = &loc.scene_points;
        let n = all.len().min(max);
        let mut out = Self {
            positions: Vec::with_capacity(n),
            labels: Vec::with_capacity(n),
            error_m: Vec::with_capacity(n),
        };
        for k in 0..n {
            let p = &all[k * all.len() / n];
            let w = p.point_in_world;
            out.positions.push([w.x as f32, w.y as f32, w.z as f32]);
            out.labels.push(p.label);
            let err = truth_xyz
                .and_then(|t| t.get(p.pixel_index))
                .filter(|t| t.iter().all(|v| v.is_finite()))
                .map_or(f32::NAN, |t| {
                    let t = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
                    (w - t).norm() as f32
                });
            out.error_m.push(err);
        }
        out
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    const CHUNK_MAGIC: [u8; 4] = *b"GQPC";
    const POINT_BYTES: usize = 12 + 2 + 4;

    /// One journal chunk: magic, query index (u32), count (u32), the points
    /// (xyz f32, label u16, error f32), CRC-32 of everything before it.
    pub(crate) fn chunk(&self, index: usize) -> Vec<u8> {
        let mut b = Vec::with_capacity(16 + self.len() * Self::POINT_BYTES);
        b.extend_from_slice(&Self::CHUNK_MAGIC);
        b.extend_from_slice(&(index as u32).to_le_bytes());
        b.extend_from_slice(&(self.len() as u32).to_le_bytes());
        for ((p, l), e) in self.positions.iter().zip(&self.labels).zip(&self.error_m) {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&l.to_le_bytes());
            b.extend_from_slice(&e.to_le_bytes());
        }
        let crc = crc32fast::hash(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    /// Reads the chunks of `bytes` until the end or the first torn or
    /// damaged one; returns them (a later chunk of the same query replaces
    /// an earlier one) and the length of the valid prefix.
    pub(crate) fn read_chunks(bytes: &[u8]) -> (BTreeMap<usize, Self>, usize) {
        let mut out = BTreeMap::new();
        let mut at = 0;
        let u32_at = |b: &[u8], i: usize| -> Option<u32> {
            Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
        };
        while let Some(rest) = bytes.get(at..) {
            if rest.len() < 12 || rest[..4] != Self::CHUNK_MAGIC {
                break;
            }
            let (Some(index), Some(n)) = (u32_at(rest, 4), u32_at(rest, 8)) else {
                break;
            };
            let body = 12 + n as usize * Self::POINT_BYTES;
            let Some(crc) = u32_at(rest, body) else { break };
            if crc32fast::hash(&rest[..body]) != crc {
                break;
            }
            let mut pts = Self::default();
            for k in 0..n as usize {
                let o = 12 + k * Self::POINT_BYTES;
                let f =
                    |i: usize| f32::from_le_bytes([rest[i], rest[i + 1], rest[i + 2], rest[i + 3]]);
                pts.positions.push([f(o), f(o + 4), f(o + 8)]);
                pts.labels
                    .push(u16::from_le_bytes([rest[o + 12], rest[o + 13]]));
                pts.error_m.push(f(o + 14));
            }
            out.insert(index as usize, pts);
            at += body + 4;
        }
        (out, at)
    }
}
