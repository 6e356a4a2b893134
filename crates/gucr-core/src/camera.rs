//! Camera models: pixels to unit bearing vectors and back.
//!
//! # Conventions
//! * **Camera frame**: x right, y down, z forward (OpenCV, OpenSfM, COLMAP).
//! * **Pixel coordinates** are continuous, with the top-left *corner* of the
//!   image at `(0, 0)`: the centre of pixel `(col, row)` is
//!   `(col + 0.5, row + 0.5)`. This is COLMAP's convention. OpenCV puts pixel
//!   centres on integers: `cx_opencv = cx_gucr - 0.5`.
//! * **Equirectangular** (full sphere, OpenSfM `spherical`/`equirectangular`
//!   and COLMAP `EQUIRECTANGULAR`): the image centre looks along +z,
//!   longitude `lon = (x / width - 0.5) * 2π` grows to the right (towards +x),
//!   latitude `lat = (0.5 - y / height) * π` grows upwards (towards -y), and
//!   the bearing is `(cos lat sin lon, -sin lat, cos lat cos lon)`.
//!   This is COLMAP's `EQUIRECTANGULAR` at any aspect ratio (width spans 2π,
//!   height π). OpenSfM scales both normalised axes by the larger side
//!   (`x_n = (col + 0.5 - w/2) / max(w, h)`, likewise `y_n`) and uses
//!   `lon = 2π x_n`, `lat = -2π y_n`: the same mapping exactly when
//!   `width = 2 * height`, and otherwise a panorama that does not cover the
//!   sphere vertically (`2π h / w` of latitude), which gucr cannot
//!   represent; the OpenSfM importer refuses such cameras with the fix.
//! * **Pinhole**: `x = fx * X/Z + cx`, `y = fy * Y/Z + cy`; only points with
//!   `Z > 0` project.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

use crate::error::GeometryError;

/// A camera model with its image size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Camera {
    /// A full-sphere 360° panorama in equirectangular projection.
    Equirectangular {
        /// Image width in pixels (360° of longitude).
        width: u32,
        /// Image height in pixels (180° of latitude).
        height: u32,
    },
    /// A pinhole camera without distortion.
    Pinhole {
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
        /// Focal length along x, pixels.
        fx: f64,
        /// Focal length along y, pixels.
        fy: f64,
        /// Principal point x, pixels (continuous coordinates, see module docs).
        cx: f64,
        /// Principal point y, pixels.
        cy: f64,
    },
}

impl Camera {
    /// An equirectangular camera of the given size.
    pub fn equirectangular(width: u32, height: u32) -> Self {
        Self::Equirectangular { width, height }
    }

    /// A pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self::Pinhole {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        }
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        match *self {
            Self::Equirectangular { width, .. } | Self::Pinhole { width, .. } => width,
        }
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        match *self {
            Self::Equirectangular { height, .. } | Self::Pinhole { height, .. } => height,
        }
    }

    /// Checks that the parameters describe a usable camera.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let bad = |reason: String| GeometryError::InvalidOption {
            name: "camera",
            reason,
        };
        if self.width() == 0 || self.height() == 0 {
            return Err(bad(format!(
                "image size {}x{} is empty",
                self.width(),
                self.height()
            )));
        }
        // Bearing tables and images of this size are allocated from it.
        crate::limits::check_image_shape(self.width(), self.height(), "camera model")
            .map_err(|e| bad(e.to_string()))?;
        if let Self::Pinhole { fx, fy, cx, cy, .. } = *self {
            if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
                return Err(bad(format!(
                    "focal lengths must be positive and finite, got fx={fx}, fy={fy}"
                )));
            }
            if !(cx.is_finite() && cy.is_finite()) {
                return Err(bad(format!(
                    "principal point must be finite, got ({cx}, {cy})"
                )));
            }
        }
        Ok(())
    }

    /// Scales the camera to another image size (intrinsics follow the pixels).
    pub fn resized(&self, new_width: u32, new_height: u32) -> Self {
        match *self {
            Self::Equirectangular { .. } => Self::equirectangular(new_width, new_height),
            Self::Pinhole {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            } => {
                let sx = f64::from(new_width) / f64::from(width);
                let sy = f64::from(new_height) / f64::from(height);
                Self::pinhole(new_width, new_height, fx * sx, fy * sy, cx * sx, cy * sy)
            }
        }
    }

    /// The unit bearing vector (camera frame) through a continuous pixel position.
    #[inline]
    pub fn bearing_from_pixel(&self, pixel: Vector2<f64>) -> Vector3<f64> {
        match *self {
            Self::Equirectangular { width, height } => {
                let lon = (pixel.x / f64::from(width) - 0.5) * TAU;
                let lat = (0.5 - pixel.y / f64::from(height)) * PI;
                let (sin_lat, cos_lat) = lat.sin_cos();
                let (sin_lon, cos_lon) = lon.sin_cos();
                Vector3::new(cos_lat * sin_lon, -sin_lat, cos_lat * cos_lon)
            }
            Self::Pinhole { fx, fy, cx, cy, .. } => {
                Vector3::new((pixel.x - cx) / fx, (pixel.y - cy) / fy, 1.0).normalize()
            }
        }
    }

    /// The bearing through the centre of pixel `(col, row)`.
    #[inline]
    pub fn bearing_from_pixel_index(&self, col: u32, row: u32) -> Vector3<f64> {
        self.bearing_from_pixel(Vector2::new(f64::from(col) + 0.5, f64::from(row) + 0.5))
    }

    /// The pixel position a camera-frame direction projects to.
    ///
    /// `None` for the zero vector, non-finite input, and (pinhole) points
    /// on or behind the image plane.
    #[inline]
    pub fn pixel_from_bearing(&self, direction: Vector3<f64>) -> Option<Vector2<f64>> {
        if !(direction.x.is_finite() && direction.y.is_finite() && direction.z.is_finite()) {
            return None;
        }
        match *self {
            Self::Equirectangular { width, height } => {
                let horizontal = direction.x.hypot(direction.z);
                if horizontal + direction.y.abs() <= f64::MIN_POSITIVE {
                    return None;
                }
                let lon = direction.x.atan2(direction.z);
                let lat = (-direction.y).atan2(horizontal);
                Some(Vector2::new(
                    (lon / TAU + 0.5) * f64::from(width),
                    (0.5 - lat / PI) * f64::from(height),
                ))
            }
            Self::Pinhole { fx, fy, cx, cy, .. } => {
                if direction.z <= 0.0 {
                    return None;
                }
                Some(Vector2::new(
                    fx * direction.x / direction.z + cx,
                    fy * direction.y / direction.z + cy,
                ))
            }
        }
    }

    /// Whether a continuous pixel position lies inside the image.
    #[inline]
    pub fn contains(&self, pixel: Vector2<f64>) -> bool {
        pixel.x >= 0.0
            && pixel.y >= 0.0
            && pixel.x < f64::from(self.width())
            && pixel.y < f64::from(self.height())
    }

    /// Bearings for many pixels at once.
    pub fn bearings_from_pixels(&self, pixels: &[Vector2<f64>]) -> Vec<Vector3<f64>> {
        pixels.iter().map(|&p| self.bearing_from_pixel(p)).collect()
    }

    /// A precomputed table of the bearing of every pixel centre, for whole-image work.
    pub fn bearing_table(&self) -> BearingTable {
        BearingTable::new(self)
    }
}

/// Bearings of all pixel centres of an image, computed once.
///
/// For equirectangular images it stores one sine/cosine pair per row and per
/// column (`O(w + h)` memory); for pinhole images, the normalised ray of each
/// column and row.
#[derive(Debug, Clone)]
pub struct BearingTable {
    width: u32,
    height: u32,
    kind: TableKind,
}

#[derive(Debug, Clone)]
enum TableKind {
    Sphere {
        sin_cos_lon: Vec<(f64, f64)>,
        sin_cos_lat: Vec<(f64, f64)>,
    },
    Plane {
        x_per_col: Vec<f64>,
        y_per_row: Vec<f64>,
    },
}

impl BearingTable {
    fn new(camera: &Camera) -> Self {
        let (width, height) = (camera.width(), camera.height());
        let kind = match *camera {
            Camera::Equirectangular { .. } => TableKind::Sphere {
                sin_cos_lon: (0..width)
                    .map(|c| ((f64::from(c) + 0.5) / f64::from(width) - 0.5) * TAU)
                    .map(f64::sin_cos)
                    .collect(),
                sin_cos_lat: (0..height)
                    .map(|r| (0.5 - (f64::from(r) + 0.5) / f64::from(height)) * PI)
                    .map(f64::sin_cos)
                    .collect(),
            },
            Camera::Pinhole { fx, fy, cx, cy, .. } => TableKind::Plane {
                x_per_col: (0..width).map(|c| (f64::from(c) + 0.5 - cx) / fx).collect(),
                y_per_row: (0..height)
                    .map(|r| (f64::from(r) + 0.5 - cy) / fy)
                    .collect(),
            },
        };
        Self {
            width,
            height,
            kind,
        }
    }

    /// Image width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The bearing through the centre of pixel `(col, row)`.
    #[inline]
    pub fn get(&self, col: u32, row: u32) -> Vector3<f64> {
        match &self.kind {
            TableKind::Sphere {
                sin_cos_lon,
                sin_cos_lat,
            } => {
                let (sin_lon, cos_lon) = sin_cos_lon[col as usize];
                let (sin_lat, cos_lat) = sin_cos_lat[row as usize];
                Vector3::new(cos_lat * sin_lon, -sin_lat, cos_lat * cos_lon)
            }
            TableKind::Plane {
                x_per_col,
                y_per_row,
            } => Vector3::new(x_per_col[col as usize], y_per_row[row as usize], 1.0).normalize(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn equirectangular_centre_looks_forward_and_axes_match_opensfm() {
        let cam = Camera::equirectangular(512, 256);
        let forward = cam.bearing_from_pixel(Vector2::new(256.0, 128.0));
        assert_relative_eq!(forward, Vector3::z(), epsilon = 1e-12);
        // A quarter turn to the right is +x.
        let right = cam.bearing_from_pixel(Vector2::new(384.0, 128.0));
        assert_relative_eq!(right, Vector3::x(), epsilon = 1e-12);
        // The top row looks up, which is -y.
        let up = cam.bearing_from_pixel(Vector2::new(256.0, 0.0));
        assert_relative_eq!(up, -Vector3::y(), epsilon = 1e-12);
        // The left and right edges both look backwards.
        let back = cam.bearing_from_pixel(Vector2::new(0.0, 128.0));
        assert_relative_eq!(back, -Vector3::z(), epsilon = 1e-12);
    }

    #[test]
    fn opensfm_normalised_coordinates_agree() {
        // OpenSfM: x_n = (col + 0.5 - w/2) / max(w, h), lon = 2π x_n, lat = -2π y_n,
        // bearing = (cos lat sin lon, -sin lat, cos lat cos lon).
        let (w, h) = (640u32, 320u32);
        let cam = Camera::equirectangular(w, h);
        for (col, row) in [(0u32, 0u32), (17, 301), (639, 319), (320, 100)] {
            let size = f64::from(w.max(h));
            let xn = (f64::from(col) + 0.5 - f64::from(w) / 2.0) / size;
            let yn = (f64::from(row) + 0.5 - f64::from(h) / 2.0) / size;
            let (lon, lat) = (TAU * xn, -TAU * yn);
            let expected = Vector3::new(lat.cos() * lon.sin(), -lat.sin(), lat.cos() * lon.cos());
            assert_relative_eq!(
                cam.bearing_from_pixel_index(col, row),
                expected,
                epsilon = 1e-12
            );
        }
    }

    #[test]
    fn round_trips_for_both_models() {
        let cams = [
            Camera::equirectangular(400, 200),
            Camera::pinhole(640, 480, 500.0, 510.0, 320.5, 239.5),
        ];
        for cam in cams {
            for (x, y) in [(0.3, 0.7), (100.25, 50.5), (399.0, 199.9), (250.0, 120.0)] {
                let p = Vector2::new(x, y);
                let b = cam.bearing_from_pixel(p);
                assert_relative_eq!(b.norm(), 1.0, epsilon = 1e-12);
                let back = cam.pixel_from_bearing(b * 3.7).unwrap();
                assert_relative_eq!(back, p, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn pinhole_rejects_points_behind() {
        let cam = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        assert!(
            cam.pixel_from_bearing(Vector3::new(0.0, 0.0, -1.0))
                .is_none()
        );
        assert!(
            cam.pixel_from_bearing(Vector3::new(f64::NAN, 0.0, 1.0))
                .is_none()
        );
        let sphere = Camera::equirectangular(8, 4);
        assert!(sphere.pixel_from_bearing(Vector3::zeros()).is_none());
        assert!(sphere.pixel_from_bearing(-Vector3::z()).is_some());
    }

    #[test]
    fn table_matches_direct_computation() {
        for cam in [
            Camera::equirectangular(64, 32),
            Camera::pinhole(40, 30, 35.0, 36.0, 20.0, 15.0),
        ] {
            let table = cam.bearing_table();
            for row in 0..cam.height() {
                for col in 0..cam.width() {
                    assert_relative_eq!(
                        table.get(col, row),
                        cam.bearing_from_pixel_index(col, row),
                        epsilon = 1e-12
                    );
                }
            }
        }
    }

    #[test]
    fn validate_and_serde() {
        assert!(Camera::equirectangular(0, 10).validate().is_err());
        assert!(
            Camera::pinhole(10, 10, -1.0, 1.0, 5.0, 5.0)
                .validate()
                .is_err()
        );
        let cam = Camera::pinhole(10, 10, 8.0, 8.0, 5.0, 5.0);
        let json = serde_json::to_string(&cam).unwrap();
        assert!(json.contains("\"model\":\"pinhole\""), "{json}");
        let back: Camera = serde_json::from_str(&json).unwrap();
        assert_eq!(back, cam);
        assert_eq!(
            cam.resized(20, 20),
            Camera::pinhole(20, 20, 16.0, 16.0, 10.0, 10.0)
        );
    }
}
