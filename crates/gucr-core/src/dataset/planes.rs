//! Plain row-major images: RGB, label ids, depth and scene coordinates.
//!
//! These are the in-memory forms of a dataset frame; [`super::Dataset`] reads
//! and [`super::DatasetWriter`] writes them. They carry no colour-space or file
//! format information, only pixels.

use crate::error::GeometryError;
use crate::labels::LabelId;

/// A `width x height` image with one `T` per pixel, stored row by row
/// (pixel `(col, row)` at `row * width + col`).
#[derive(Debug, Clone, PartialEq)]
pub struct Plane<T> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` pixels, row-major.
    pub data: Vec<T>,
}

/// An 8-bit sRGB image.
pub type RgbImage = Plane<[u8; 3]>;
/// A label image: one [`LabelId`] per pixel.
pub type LabelImage = Plane<LabelId>;
/// Depth along each pixel's ray (the distance from the camera centre to the
/// surface), metres; [`NO_DEPTH`] where the ray hits nothing (sky).
pub type DepthImage = Plane<f32>;
/// Scene coordinates (world frame, metres) per pixel; NaN where the ray hits
/// nothing.
pub type SceneCoordinateImage = Plane<[f32; 3]>;

/// The depth value of pixels without a surface (sky).
pub const NO_DEPTH: f32 = 0.0;

impl<T: Clone> Plane<T> {
    /// An image filled with `value`.
    pub fn filled(width: u32, height: u32, value: T) -> Self {
        Self {
            width,
            height,
            data: vec![value; width as usize * height as usize],
        }
    }
}

impl<T> Plane<T> {
    /// An image from its pixels; fails when `data` does not hold exactly
    /// `width * height` pixels.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Result<Self, GeometryError> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(GeometryError::WrongShape {
                what: "image pixels",
                expected: format!("{width}x{height} = {expected}"),
                actual: data.len().to_string(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// The pixel at `(col, row)`; panics outside the image.
    #[inline]
    pub fn get(&self, col: u32, row: u32) -> &T {
        &self.data[row as usize * self.width as usize + col as usize]
    }

    /// The pixel at `(col, row)`, mutably; panics outside the image.
    #[inline]
    pub fn get_mut(&mut self, col: u32, row: u32) -> &mut T {
        &mut self.data[row as usize * self.width as usize + col as usize]
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the image has no pixels.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}
