//! Plain row-major images: RGB, label ids, depth and scene coordinates.
//!
//! These are the in-memory forms of a dataset frame; [`super::Dataset`] reads
//! and [`super::DatasetWriter`] writes them. They carry no colour-space or file
//! format information, only pixels. There is one type per concept: the
//! importer ([`crate::import`]) and the label converter use these too, and
//! the one label PNG decoder ([`decode_label_png`]) lives here, below both
//! the dataset reader and the importer.

use std::path::Path;

use image::{DynamicImage, ImageFormat, ImageReader};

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
    /// An image whose pixel `(col, row)` is `f(col, row)`.
    pub fn from_fn(width: u32, height: u32, mut f: impl FnMut(u32, u32) -> T) -> Self {
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for row in 0..height {
            for col in 0..width {
                data.push(f(col, row));
            }
        }
        Self {
            width,
            height,
            data,
        }
    }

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

    /// The image resampled to `width x height` by nearest neighbour: pixel
    /// `(col, row)` takes the source pixel under its centre (the rule
    /// [`super::scene_coordinates_at`] uses for depth), so that a mask or a
    /// label image of the full frame lines up with any grid over the same
    /// frame. An empty source gives an empty image.
    pub fn sample_nearest(&self, width: u32, height: u32) -> Self
    where
        T: Clone,
    {
        let (sw, sh) = (u64::from(self.width), u64::from(self.height));
        if sw == 0 || sh == 0 {
            return Self {
                width: 0,
                height: 0,
                data: Vec::new(),
            };
        }
        let (w, h) = (u64::from(width), u64::from(height));
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for row in 0..h {
            let sr = ((2 * row + 1) * sh / (2 * h)).min(sh - 1);
            for col in 0..w {
                let sc = ((2 * col + 1) * sw / (2 * w)).min(sw - 1);
                data.push(self.data[(sr * sw + sc) as usize].clone());
            }
        }
        Self {
            width,
            height,
            data,
        }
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

impl<T: Clone> Plane<T> {
    /// This image resampled to `width x height` by nearest neighbour: pixel
    /// `(col, row)` of the result is pixel
    /// `(floor(col · self.width / width), floor(row · self.height / height))`
    /// of this one (integer arithmetic, so an exact 4x upsampling repeats
    /// every pixel in a 4x4 block). The right resampling for label ids and
    /// masks, which must not be blended.
    pub fn resized_nearest(&self, width: u32, height: u32) -> Self {
        if (width, height) == (self.width, self.height) {
            return self.clone();
        }
        let source_col: Vec<usize> = (0..u64::from(width))
            .map(|c| (c * u64::from(self.width) / u64::from(width.max(1))) as usize)
            .collect();
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for row in 0..u64::from(height) {
            let r = (row * u64::from(self.height) / u64::from(height.max(1))) as usize;
            let line = &self.data[r * self.width as usize..(r + 1) * self.width as usize];
            data.extend(source_col.iter().map(|&c| line[c].clone()));
        }
        Self {
            width,
            height,
            data,
        }
    }
}

impl Plane<[u8; 3]> {
    /// An RGB image from interleaved bytes (`R G B R G B ...`, row by row,
    /// `3 * width * height` of them), reusing the allocation where it can.
    pub fn from_rgb_bytes(width: u32, height: u32, bytes: Vec<u8>) -> Result<Self, GeometryError> {
        let expected = 3 * width as usize * height as usize;
        if bytes.len() != expected {
            return Err(GeometryError::WrongShape {
                what: "RGB image bytes",
                expected: format!("3 x {width} x {height} = {expected}"),
                actual: bytes.len().to_string(),
            });
        }
        Self::from_vec(width, height, rgb_pixels(bytes))
    }

    /// The pixels as interleaved bytes (`R G B R G B ...`, row by row), in place.
    pub fn as_rgb_bytes(&self) -> &[u8] {
        self.data.as_flattened()
    }
}

/// Interleaved RGB bytes as pixels: the same allocation when its capacity is
/// a whole number of pixels (as a decoder's buffer is), else one copy.
fn rgb_pixels(bytes: Vec<u8>) -> Vec<[u8; 3]> {
    bytemuck::allocation::try_cast_vec::<u8, [u8; 3]>(bytes)
        .unwrap_or_else(|(_, bytes)| bytes.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// An RGB image from any decoded image (converted to 8-bit RGB).
pub fn rgb_from_dynamic(image: DynamicImage) -> RgbImage {
    let rgb = match image {
        DynamicImage::ImageRgb8(b) => b,
        other => other.to_rgb8(),
    };
    let (width, height) = rgb.dimensions();
    // `ImageBuffer` holds exactly `3 * width * height` bytes.
    RgbImage {
        width,
        height,
        data: rgb_pixels(rgb.into_raw()),
    }
}

/// The one label PNG decoder: a single-channel 16-bit (any id) or 8-bit
/// (ids up to 255) PNG. Shared by [`super::Dataset::load_labels`] and the
/// importer's readers, each of which maps the failure to its own error type
/// with the file name.
pub(crate) fn decode_label_png(path: &Path) -> Result<LabelImage, LabelPngFailure> {
    // Only regular files: a FIFO or a device (or a link to one) would block
    // or never end.
    if let Ok(meta) = std::fs::metadata(path)
        && !meta.is_file()
    {
        return Err(LabelPngFailure::Open(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "is not a regular file (a FIFO, a device or a folder): replace it with the label PNG",
        )));
    }
    let reader = ImageReader::open(path)
        .and_then(ImageReader::with_guessed_format)
        .map_err(LabelPngFailure::Open)?;
    match reader.format() {
        Some(ImageFormat::Png) => {}
        other => return Err(LabelPngFailure::NotPng(other)),
    }
    let image = crate::limits::decode_image(reader, "label image").map_err(|e| match e {
        crate::limits::DecodeFailure::Limit(limit) => LabelPngFailure::Shape(limit.to_string()),
        crate::limits::DecodeFailure::Image(e) => LabelPngFailure::Decode(e),
    })?;
    let (width, height) = (image.width(), image.height());
    let labels = match image {
        DynamicImage::ImageLuma16(buffer) => buffer.into_raw(),
        DynamicImage::ImageLuma8(buffer) => {
            buffer.into_raw().into_iter().map(LabelId::from).collect()
        }
        other => return Err(LabelPngFailure::ColourType(other.color())),
    };
    if width == 0 || height == 0 {
        return Err(LabelPngFailure::Shape(format!(
            "label image is {width}x{height}: it must not be empty"
        )));
    }
    LabelImage::from_vec(width, height, labels).map_err(|e| LabelPngFailure::Shape(e.to_string()))
}

/// Why [`decode_label_png`] failed; each reader turns it into its own error
/// type with the file name.
#[derive(Debug)]
pub(crate) enum LabelPngFailure {
    /// The file cannot be opened (`NotFound`: it does not exist).
    Open(std::io::Error),
    /// Not a PNG (the format found, if any).
    NotPng(Option<ImageFormat>),
    /// The PNG decoder failed (truncated, corrupt).
    Decode(image::ImageError),
    /// Not single-channel grey.
    ColourType(image::ColorType),
    /// An empty image.
    Shape(String),
}

impl LabelPngFailure {
    /// The reason, with what to do, for messages.
    pub(crate) fn reason(&self) -> String {
        match self {
            Self::Open(e) => e.to_string(),
            Self::NotPng(Some(other)) => {
                format!("is {other:?}, not PNG: label images must be lossless single-channel PNGs")
            }
            Self::NotPng(None) => "is not an image gucr can read (expected a PNG)".into(),
            Self::Decode(e) => format!("cannot decode image (truncated or corrupt?): {e}"),
            Self::ColourType(c) => format!(
                "has colour type {c:?}; label images must be single-channel (grey) 8- or \
                 16-bit PNGs holding label ids: convert colour-coded labels to ids first \
                 (`gucr labels convert`)"
            ),
            Self::Shape(r) => r.clone(),
        }
    }
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_upsampling_repeats_blocks_and_downsampling_picks() {
        let small = Plane::from_vec(3, 2, vec![1u16, 2, 3, 4, 5, 6]).unwrap();
        let big = small.resized_nearest(12, 8);
        assert_eq!((big.width, big.height), (12, 8));
        for row in 0..8 {
            for col in 0..12 {
                assert_eq!(*big.get(col, row), *small.get(col / 4, row / 4));
            }
        }
        assert_eq!(big.resized_nearest(3, 2), small);
        // A non-integer factor: 3 -> 5 columns take 0, 0, 1, 1, 2.
        let odd = small.resized_nearest(5, 2);
        assert_eq!(&odd.data[..5], &[1, 1, 2, 2, 3]);
    }
}
