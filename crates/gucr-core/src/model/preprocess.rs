//! Pre-processing: decode, resize, normalise, write NCHW.
//!
//! Resizing and normalisation are fused: a horizontal pass resamples each
//! source row into a small `f32` buffer, a vertical pass resamples those
//! into the network's rows and writes `(v / 255 - mean) / std` straight into
//! the three planes of the input tensor. Filter weights are computed once per
//! axis per call; both passes run over rows with rayon. The whole image is
//! resized (no crop), so an equirectangular panorama stays equirectangular;
//! with [`Edges::WrapHorizontally`] its left and right edges are neighbours,
//! as they are on the sphere.

use std::io::Cursor;
use std::path::Path;

use image::ImageReader;
use rayon::prelude::*;

use super::ModelError;
use super::contract::{ChannelOrder, NetworkContract, ResizeFilter};
use crate::camera::Camera;
use crate::dataset::{RgbImage, rgb_from_dynamic};

/// Decodes a PNG or JPEG (or any format `image` was built with) to 8-bit RGB.
///
/// `name` names the image in errors (a file name, say). Alpha is dropped,
/// grey is replicated, 16-bit values are rounded to 8 bits.
pub fn decode_image(bytes: &[u8], name: &str) -> Result<RgbImage, ModelError> {
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ModelError::ImageDecode {
            name: name.to_owned(),
            reason: e.to_string(),
        })?;
    if reader.format().is_none() {
        return Err(ModelError::ImageDecode {
            name: name.to_owned(),
            reason: format!(
                "not a PNG or JPEG ({} bytes starting {:02x?})",
                bytes.len(),
                &bytes[..bytes.len().min(8)]
            ),
        });
    }
    let image = crate::limits::decode_image(reader, name).map_err(|e| ModelError::ImageDecode {
        name: name.to_owned(),
        reason: e.to_string(),
    })?;
    Ok(rgb_from_dynamic(image))
}

/// Reads and decodes an image file ([`decode_image`]). Only a regular file
/// is read (a FIFO, a device or a link to one would block or never end),
/// and only up to [`crate::limits::IMAGE_FILE_BYTES`].
pub fn read_image(path: &Path) -> Result<RgbImage, ModelError> {
    let bad = |reason: String| ModelError::ImageRead {
        path: path.to_path_buf(),
        reason,
    };
    let meta = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?;
    if !meta.is_file() {
        return Err(bad(
            "not a regular file (a FIFO, a device or a folder); replace it with the image".into(),
        ));
    }
    crate::limits::IMAGE_FILE_BYTES
        .check(meta.len(), "image file")
        .map_err(|e| bad(e.to_string()))?;
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    decode_image(&bytes, &path.display().to_string())
}

/// What resampling does beyond the image's edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edges {
    /// Nothing beyond the edges: filter taps outside the image are dropped
    /// (pinhole images).
    Clamp,
    /// Columns wrap around (360° panoramas); rows clamp.
    WrapHorizontally,
}

impl Edges {
    /// [`WrapHorizontally`](Self::WrapHorizontally) for equirectangular
    /// cameras, [`Clamp`](Self::Clamp) otherwise.
    pub fn for_camera(camera: &Camera) -> Self {
        match camera {
            Camera::Equirectangular { .. } => Self::WrapHorizontally,
            Camera::Pinhole { .. } => Self::Clamp,
        }
    }
}

/// Resampling weights along one axis: `taps` (index, weight) pairs per
/// output pixel.
#[derive(Debug, Clone)]
struct Axis {
    taps: usize,
    index: Vec<u32>,
    weight: Vec<f32>,
}

impl Axis {
    fn new(src: usize, dst: usize, filter: ResizeFilter, wrap: bool) -> Self {
        let scale = src as f64 / dst as f64;
        let mut rows: Vec<Vec<(usize, f64)>> = Vec::with_capacity(dst);
        // Taps beyond the edge wrap around (panoramas) or are dropped and
        // the rest renormalised (PIL's and torchvision's antialiased
        // bilinear do the same).
        let place = |j: i64| -> Option<usize> {
            if wrap {
                Some(j.rem_euclid(src as i64) as usize)
            } else {
                usize::try_from(j).ok().filter(|&j| j < src)
            }
        };
        for i in 0..dst {
            let mut taps = Vec::new();
            if filter == ResizeFilter::Area && scale >= 1.0 {
                // Output pixel i covers [i s, (i+1) s) of the source.
                let (lo, hi) = (i as f64 * scale, (i + 1) as f64 * scale);
                let first = lo.floor() as i64;
                let last = (hi.ceil() as i64).min(src as i64);
                for j in first..last {
                    let overlap = hi.min((j + 1) as f64) - lo.max(j as f64);
                    if overlap > 1e-12 {
                        taps.push((j as usize, overlap));
                    }
                }
            } else {
                // Triangle of half-width `support` at the output pixel's centre.
                let support = scale.max(1.0);
                let centre = (i as f64 + 0.5) * scale;
                let first = (centre - support - 0.5).floor() as i64;
                let last = (centre + support + 0.5).ceil() as i64;
                for j in first..=last {
                    let x = (j as f64 + 0.5 - centre) / support;
                    let w = 1.0 - x.abs();
                    if let (true, Some(j)) = (w > 1e-12, place(j)) {
                        taps.push((j, w));
                    }
                }
            }
            let sum: f64 = taps.iter().map(|t| t.1).sum();
            for t in &mut taps {
                t.1 /= sum;
            }
            rows.push(taps);
        }
        let taps = rows.iter().map(Vec::len).max().unwrap_or(1).max(1);
        let mut index = Vec::with_capacity(dst * taps);
        let mut weight = Vec::with_capacity(dst * taps);
        for row in &rows {
            for k in 0..taps {
                let (j, w) = row.get(k).copied().unwrap_or((row[0].0, 0.0));
                index.push(j as u32);
                weight.push(w as f32);
            }
        }
        Self {
            taps,
            index,
            weight,
        }
    }

    #[inline]
    fn of(&self, i: usize) -> (&[u32], &[f32]) {
        let r = i * self.taps..(i + 1) * self.taps;
        (&self.index[r.clone()], &self.weight[r])
    }
}

/// `(scale, offset)` per source channel r, g, b: `value * scale + offset` is
/// `(value / 255 - mean) / std` of the plane it goes to; and, per plane, the
/// source channel.
fn normalisation(contract: &NetworkContract) -> ([f32; 3], [f32; 3], [usize; 3]) {
    let source_of_plane = match contract.channel_order {
        ChannelOrder::Rgb => [0, 1, 2],
        ChannelOrder::Bgr => [2, 1, 0],
    };
    let mut scale = [0f32; 3];
    let mut offset = [0f32; 3];
    for (plane, &c) in source_of_plane.iter().enumerate() {
        scale[c] = 1.0 / (255.0 * contract.std[plane]);
        offset[c] = -contract.mean[plane] / contract.std[plane];
    }
    (scale, offset, source_of_plane)
}

/// Resizes and normalises one image into `out`: the three planes (NCHW, one
/// image: `3 * input_height * input_width` floats) of the network input.
pub fn preprocess_into(
    image: &RgbImage,
    contract: &NetworkContract,
    edges: Edges,
    out: &mut [f32],
) -> Result<(), ModelError> {
    contract.validate()?;
    let (w, h) = (
        contract.input_width as usize,
        contract.input_height as usize,
    );
    if out.len() != 3 * w * h {
        return Err(ModelError::WrongShape {
            what: "pre-processing output",
            expected: format!("3x{h}x{w} = {} floats", 3 * w * h),
            actual: format!("{} floats", out.len()),
        });
    }
    let (sw, sh) = (image.width as usize, image.height as usize);
    if sw == 0 || sh == 0 {
        return Err(ModelError::WrongShape {
            what: "image",
            expected: "at least 1x1 pixels".into(),
            actual: format!("{sw}x{sh}"),
        });
    }
    let (scale, offset, source_of_plane) = normalisation(contract);
    let src = image.as_rgb_bytes();
    let (p0, rest) = out.split_at_mut(w * h);
    let (p1, p2) = rest.split_at_mut(w * h);
    let planes = p0
        .par_chunks_mut(w)
        .zip(p1.par_chunks_mut(w))
        .zip(p2.par_chunks_mut(w));

    if (sw, sh) == (w, h) {
        // Same size: normalise through a lookup table per channel.
        let mut lut = [[0f32; 256]; 3];
        for (c, table) in lut.iter_mut().enumerate() {
            for (v, entry) in table.iter_mut().enumerate() {
                *entry = v as f32 * scale[c] + offset[c];
            }
        }
        planes.enumerate().for_each(|(row, ((r0, r1), r2))| {
            let line = &src[row * w * 3..(row + 1) * w * 3];
            for (plane, dst) in [r0, r1, r2].into_iter().enumerate() {
                let c = source_of_plane[plane];
                let table = &lut[c];
                for (x, d) in dst.iter_mut().enumerate() {
                    *d = table[usize::from(line[3 * x + c])];
                }
            }
        });
        return Ok(());
    }

    let wrap = edges == Edges::WrapHorizontally;
    let ax = Axis::new(sw, w, contract.resize, wrap);
    let ay = Axis::new(sh, h, contract.resize, false);
    // Horizontal pass: every source row to `w` pixels (interleaved RGB, f32).
    let mut tmp = vec![0f32; sh * w * 3];
    tmp.par_chunks_mut(w * 3)
        .zip(src.par_chunks(sw * 3))
        .for_each(|(dst, line)| {
            for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                let (idx, wt) = ax.of(x);
                let mut acc = [0f32; 3];
                for (&j, &k) in idx.iter().zip(wt) {
                    let s = &line[3 * j as usize..3 * j as usize + 3];
                    acc[0] += k * f32::from(s[0]);
                    acc[1] += k * f32::from(s[1]);
                    acc[2] += k * f32::from(s[2]);
                }
                px.copy_from_slice(&acc);
            }
        });
    // Vertical pass: accumulate the tapped rows, then normalise into the planes.
    planes.enumerate().for_each_init(
        || vec![0f32; w * 3],
        |acc, (row, ((r0, r1), r2))| {
            acc.fill(0.0);
            let (idx, wt) = ay.of(row);
            for (&j, &k) in idx.iter().zip(wt) {
                if k == 0.0 {
                    continue;
                }
                let line = &tmp[j as usize * w * 3..(j as usize + 1) * w * 3];
                for (a, &v) in acc.iter_mut().zip(line) {
                    *a += k * v;
                }
            }
            for (plane, dst) in [r0, r1, r2].into_iter().enumerate() {
                let c = source_of_plane[plane];
                for (x, d) in dst.iter_mut().enumerate() {
                    *d = acc[3 * x + c] * scale[c] + offset[c];
                }
            }
        },
    );
    Ok(())
}

/// A batch of network inputs, NCHW `f32`, all of one size.
#[derive(Debug, Clone, PartialEq)]
pub struct InputBatch {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

impl InputBatch {
    /// An empty batch for a contract's input size.
    pub fn new(contract: &NetworkContract) -> Self {
        Self {
            width: contract.input_width,
            height: contract.input_height,
            data: Vec::new(),
        }
    }

    /// A batch from ready NCHW data (`n * 3 * height * width` floats).
    pub fn from_nchw(width: u32, height: u32, data: Vec<f32>) -> Result<Self, ModelError> {
        let per = 3 * width as usize * height as usize;
        if per == 0 || !data.len().is_multiple_of(per) {
            return Err(ModelError::WrongShape {
                what: "input batch",
                expected: format!("a multiple of 3x{height}x{width} = {per} floats"),
                actual: format!("{} floats", data.len()),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Pre-processes an image ([`preprocess_into`]) and appends it.
    pub fn push(
        &mut self,
        contract: &NetworkContract,
        image: &RgbImage,
        edges: Edges,
    ) -> Result<(), ModelError> {
        if (contract.input_width, contract.input_height) != (self.width, self.height) {
            return Err(ModelError::WrongShape {
                what: "input batch",
                expected: format!("images of {}x{}", self.width, self.height),
                actual: format!(
                    "a contract for {}x{}",
                    contract.input_width, contract.input_height
                ),
            });
        }
        let per = self.image_len();
        let start = self.data.len();
        self.data.resize(start + per, 0.0);
        let result = preprocess_into(image, contract, edges, &mut self.data[start..]);
        if result.is_err() {
            self.data.truncate(start);
        }
        result
    }

    /// Floats per image, `3 * height * width`.
    pub fn image_len(&self) -> usize {
        3 * self.width as usize * self.height as usize
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.data.len() / self.image_len().max(1)
    }

    /// Whether the batch holds no image.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Input width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Input height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// All images, NCHW.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// The three planes of image `i`.
    pub fn image(&self, i: usize) -> &[f32] {
        let per = self.image_len();
        &self.data[i * per..(i + 1) * per]
    }

    /// Removes every image, keeping the allocation.
    pub fn clear(&mut self) {
        self.data.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sums_to_one(a: &Axis, dst: usize) {
        for i in 0..dst {
            let (_, w) = a.of(i);
            let s: f32 = w.iter().sum();
            assert!((s - 1.0).abs() < 1e-6, "{s}");
        }
    }

    #[test]
    fn area_weights_of_an_integer_factor_are_a_box() {
        let a = Axis::new(8, 4, ResizeFilter::Area, false);
        assert_eq!(a.taps, 2);
        assert_eq!(a.of(1), (&[2u32, 3][..], &[0.5f32, 0.5][..]));
        let a = Axis::new(10, 4, ResizeFilter::Area, false);
        sums_to_one(&a, 4);
        // Output pixel 0 covers [0, 2.5): 1, 1, 0.5 of pixels 0, 1, 2.
        let (idx, w) = a.of(0);
        assert_eq!(&idx[..3], &[0, 1, 2]);
        assert!((w[0] - 0.4).abs() < 1e-6 && (w[2] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn bilinear_weights_wrap_or_clamp() {
        // Enlarging 4 -> 8: output 0 sits at source 0.25, between pixel -1 and 0.
        let wrap = Axis::new(4, 8, ResizeFilter::Bilinear, true);
        let (idx, w) = wrap.of(0);
        let pairs: Vec<(u32, f32)> = idx.iter().copied().zip(w.iter().copied()).collect();
        assert!(
            pairs.contains(&(3, 0.25)) && pairs.contains(&(0, 0.75)),
            "{pairs:?}"
        );
        let clamp = Axis::new(4, 8, ResizeFilter::Bilinear, false);
        let (idx, w) = clamp.of(0);
        let on_zero: f32 = idx
            .iter()
            .zip(w)
            .filter(|(j, _)| **j == 0)
            .map(|(_, w)| w)
            .sum();
        assert!((on_zero - 1.0).abs() < 1e-6);
        // Shrinking 12 -> 4 (support 3): output 0 at source 1.5 has triangle
        // weights 1/3, 2/3, 1, 2/3, 1/3 on pixels -1..=3; pixel -1 is dropped.
        let shrink = Axis::new(12, 4, ResizeFilter::Bilinear, false);
        let (idx, w) = shrink.of(0);
        let total = 2.0 / 3.0 + 1.0 + 2.0 / 3.0 + 1.0 / 3.0;
        assert_eq!(&idx[..4], &[0, 1, 2, 3]);
        assert!((w[0] - (2.0 / 3.0) / total).abs() < 1e-6, "{w:?}");
        assert!((w[3] - (1.0 / 3.0) / total).abs() < 1e-6, "{w:?}");
        sums_to_one(&Axis::new(100, 7, ResizeFilter::Bilinear, true), 7);
        // Same size is the identity.
        let same = Axis::new(5, 5, ResizeFilter::Bilinear, false);
        for i in 0..5 {
            let (idx, w) = same.of(i);
            let total: f32 = idx
                .iter()
                .zip(w)
                .filter(|(j, _)| **j as usize == i)
                .map(|(_, w)| w)
                .sum();
            assert!((total - 1.0).abs() < 1e-6);
        }
    }
}
