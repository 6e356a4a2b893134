//! Unwhitening: local whitened coordinates to scene coordinates.
//!
//! The network predicts, for each pixel of an instance `l`, coordinates `C`
//! in the instance's local PCA-whitened frame. Scene coordinates are
//! `S = W_l C + M_l` (the paper's notation): `M_l` is the mean of the
//! instance's points and `W_l` maps whitened to scene coordinates (the inverse
//! of the whitening matrix). Training targets are made with the inverse,
//! `C = W_l⁻¹ (S - M_l)`.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::labels::LabelId;

/// The statistics of one instance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceStats {
    /// The instance's label id.
    pub label: LabelId,
    /// `M_l`: the mean of the instance's points, metres.
    pub mean: Vector3<f64>,
    /// `W_l`: whitened → scene (`S = W_l C + M_l`).
    pub unwhitening: Matrix3<f64>,
    /// `W_l⁻¹`: scene → whitened (`C = W_l⁻¹ (S - M_l)`).
    pub whitening: Matrix3<f64>,
}

impl InstanceStats {
    /// Scene coordinates from whitened ones.
    #[inline]
    pub fn unwhiten(&self, whitened: &Vector3<f64>) -> Vector3<f64> {
        self.unwhitening * whitened + self.mean
    }

    /// Whitened coordinates from scene ones.
    #[inline]
    pub fn whiten(&self, scene: &Vector3<f64>) -> Vector3<f64> {
        self.whitening * (scene - self.mean)
    }
}

/// Per-instance statistics indexed by label id, for O(1) lookup per pixel.
#[derive(Debug, Clone, Default)]
pub struct InstanceTable {
    by_label: Vec<Option<InstanceStats>>,
}

impl InstanceTable {
    /// A table from a list of statistics (later duplicates win).
    pub fn new(stats: &[InstanceStats]) -> Self {
        let size = stats
            .iter()
            .map(|s| usize::from(s.label) + 1)
            .max()
            .unwrap_or(0);
        let mut by_label = vec![None; size];
        for s in stats {
            by_label[usize::from(s.label)] = Some(*s);
        }
        Self { by_label }
    }

    /// The statistics of a label, `None` for non-instance labels.
    #[inline]
    pub fn get(&self, label: LabelId) -> Option<&InstanceStats> {
        self.by_label.get(usize::from(label))?.as_ref()
    }

    /// All statistics, by ascending label.
    pub fn iter(&self) -> impl Iterator<Item = &InstanceStats> {
        self.by_label.iter().flatten()
    }
}

/// One scene coordinate recovered from a pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScenePoint {
    /// Index of the pixel, `row * width + col`.
    pub pixel_index: usize,
    /// The pixel's label.
    pub label: LabelId,
    /// The scene coordinate, metres.
    pub point_in_world: Vector3<f64>,
}

/// Unwhitens a whole image.
///
/// `labels` holds one label per pixel, `whitened_xyz` three floats per pixel
/// (row-major, interleaved `x, y, z`). Pixels whose label is not an instance
/// of `table`, or whose coordinates are not finite, are skipped. When `keep`
/// is given, pixels where it is `false` (a confidence filter, say) are
/// skipped too.
pub fn unwhiten_image(
    labels: &[LabelId],
    whitened_xyz: &[f32],
    keep: Option<&[bool]>,
    table: &InstanceTable,
) -> Result<Vec<ScenePoint>, GeometryError> {
    if whitened_xyz.len() != labels.len() * 3 {
        return Err(GeometryError::WrongShape {
            what: "whitened coordinates",
            expected: format!("{} floats (3 per label)", labels.len() * 3),
            actual: format!("{} floats", whitened_xyz.len()),
        });
    }
    if let Some(keep) = keep {
        crate::error::check_same_len("labels", labels.len(), "keep mask", keep.len())?;
    }
    let mut out = Vec::new();
    for (i, (&label, c)) in labels.iter().zip(whitened_xyz.chunks_exact(3)).enumerate() {
        if keep.is_some_and(|k| !k[i]) {
            continue;
        }
        let Some(stats) = table.get(label) else {
            continue;
        };
        if !(c[0].is_finite() && c[1].is_finite() && c[2].is_finite()) {
            continue;
        }
        let whitened = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
        out.push(ScenePoint {
            pixel_index: i,
            label,
            point_in_world: stats.unwhiten(&whitened),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn stats(label: LabelId) -> InstanceStats {
        let w = Matrix3::new(2.0, 0.1, 0.0, 0.0, 3.0, 0.2, 0.0, 0.0, 0.5);
        InstanceStats {
            label,
            mean: Vector3::new(10.0, -5.0, 2.0),
            unwhitening: w,
            whitening: w.try_inverse().unwrap(),
        }
    }

    #[test]
    fn unwhiten_inverts_whiten() {
        let s = stats(3);
        let p = Vector3::new(1.0, 2.0, 3.0);
        assert_relative_eq!(s.unwhiten(&s.whiten(&p)), p, epsilon = 1e-12);
    }

    #[test]
    fn image_skips_classes_nan_and_filtered() {
        let table = InstanceTable::new(&[stats(3), stats(5)]);
        let labels = [0u16, 3, 5, 3, 9];
        let coords = [
            0.0,
            0.0,
            0.0, // class pixel
            1.0,
            0.0,
            0.0, // instance 3
            0.0,
            1.0,
            0.0, // instance 5
            f32::NAN,
            0.0,
            0.0, // instance 3 but NaN
            1.0,
            1.0,
            1.0, // label 9 is unknown
        ];
        let pts = unwhiten_image(&labels, &coords, None, &table).unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[0].pixel_index, 1);
        assert_relative_eq!(
            pts[0].point_in_world,
            stats(3).unwhiten(&Vector3::new(1.0, 0.0, 0.0)),
            epsilon = 1e-12
        );
        assert_eq!(pts[1].label, 5);
        let keep = [true, false, true, true, true];
        let pts = unwhiten_image(&labels, &coords, Some(&keep), &table).unwrap();
        assert_eq!(pts.len(), 1);
        assert!(matches!(
            unwhiten_image(&labels, &coords[..6], None, &table),
            Err(GeometryError::WrongShape { .. })
        ));
    }
}
