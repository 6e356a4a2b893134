//! The resource policy: every bound on what an input may make gucr allocate
//! or compute, in one place.
//!
//! gucr reads files that users download and share (maps with a network
//! inside, query folders, datasets, SfM models). A few bytes of such a file
//! can ask for an allocation or a loop of any size: a 78 KB PNG that decodes
//! to 1 x 20,000,000 pixels, a `camera.json` 4e9 pixels wide, a map whose
//! RANSAC section asks for 1e15 iterations. Each such size is checked here
//! against a [`Limit`] before anything is allocated or started, and refused
//! with a [`LimitExceeded`] error that names the input, the limit and the
//! environment variable that raises it for inputs the user trusts.
//!
//! | limit | default | raised by |
//! |---|---|---|
//! | [`IMAGE_SIDE`]: width or height of an image or camera | 32,768 px | `GUCR_MAX_IMAGE_SIDE` |
//! | [`IMAGE_PIXELS`]: width x height of an image or camera | 134,217,728 px (16,384 x 8,192) | `GUCR_MAX_IMAGE_PIXELS` |
//! | [`IMAGE_FILE_BYTES`]: an image file read whole (a query, a dataset frame) | 1 GiB | `GUCR_MAX_IMAGE_FILE_BYTES` |
//! | [`NETWORK_BATCH`]: a network's fixed batch dimension | 256 images | `GUCR_MAX_NETWORK_BATCH` |
//! | [`RANSAC_ITERATIONS`]: RANSAC's `max_iterations` | 1,000,000 | `GUCR_MAX_RANSAC_ITERATIONS` |
//!
//! The defaults are far above what the method needs (the paper's panoramas
//! are 2,048 x 1,024, its RANSAC runs 1,000 iterations) and far below what
//! aborts a process on an ordinary machine. A variable that is set but is not
//! a positive integer is ignored (the default holds), so a typo cannot turn
//! a limit off.

use std::sync::OnceLock;

/// One bound of the resource policy.
#[derive(Debug)]
pub struct Limit {
    /// What is bounded, in words ("image width or height").
    pub what: &'static str,
    /// The unit of the bound ("pixels").
    pub unit: &'static str,
    /// The environment variable that overrides the default.
    pub env: &'static str,
    /// The bound when `env` is unset.
    pub default: u64,
    value: OnceLock<u64>,
}

impl Limit {
    const fn new(what: &'static str, unit: &'static str, env: &'static str, default: u64) -> Self {
        Self {
            what,
            unit,
            env,
            default,
            value: OnceLock::new(),
        }
    }

    /// The bound in force: `env` if it holds a positive integer, else the
    /// default. Read once per process.
    pub fn get(&self) -> u64 {
        *self.value.get_or_init(|| {
            std::env::var(self.env)
                .ok()
                .and_then(|v| v.trim().replace('_', "").parse::<u64>().ok())
                .filter(|&v| v > 0)
                .unwrap_or(self.default)
        })
    }

    /// `Ok` if `value` is within the bound; otherwise the error names
    /// `subject` (a file, a map section), the value, the bound and `env`.
    ///
    /// # Errors
    /// [`LimitExceeded`] when `value` exceeds [`get`](Self::get).
    pub fn check(&'static self, value: u64, subject: &str) -> Result<(), LimitExceeded> {
        let max = self.get();
        if value > max {
            return Err(LimitExceeded {
                limit: self,
                subject: subject.to_owned(),
                value,
                max,
            });
        }
        Ok(())
    }
}

/// The width or height of an image (decoded shape) or of a camera model.
pub static IMAGE_SIDE: Limit = Limit::new(
    "image width or height",
    "pixels",
    "GUCR_MAX_IMAGE_SIDE",
    32_768,
);

/// Width x height of an image or a camera model.
pub static IMAGE_PIXELS: Limit = Limit::new(
    "image size (width x height)",
    "pixels",
    "GUCR_MAX_IMAGE_PIXELS",
    16_384 * 8_192,
);

/// The size of an image file read whole into memory (a query image, a dataset frame).
pub static IMAGE_FILE_BYTES: Limit = Limit::new(
    "image file size",
    "bytes",
    "GUCR_MAX_IMAGE_FILE_BYTES",
    1 << 30,
);

/// A network's fixed batch dimension (every chunk of images is padded to it).
pub static NETWORK_BATCH: Limit = Limit::new(
    "network batch dimension",
    "images",
    "GUCR_MAX_NETWORK_BATCH",
    256,
);

/// RANSAC's upper bound on iterations (from a map's `ransac` section or a flag).
pub static RANSAC_ITERATIONS: Limit = Limit::new(
    "RANSAC iterations",
    "iterations",
    "GUCR_MAX_RANSAC_ITERATIONS",
    1_000_000,
);

/// An input asked for more than the resource policy allows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LimitExceeded {
    /// The limit.
    pub limit: &'static Limit,
    /// What asked for it (a file, a map section).
    pub subject: String,
    /// What it asked for.
    pub value: u64,
    /// The bound in force.
    pub max: u64,
}

impl PartialEq for Limit {
    fn eq(&self, other: &Self) -> bool {
        self.env == other.env
    }
}
impl Eq for Limit {}

impl std::fmt::Display for LimitExceeded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} {} {} exceeds gucr's limit of {} (if the input is trusted, raise it with {}=N)",
            self.subject, self.limit.what, self.value, self.limit.unit, self.max, self.limit.env
        )
    }
}

impl std::error::Error for LimitExceeded {}

/// Checks an image's (or a camera's) shape against [`IMAGE_SIDE`] and
/// [`IMAGE_PIXELS`] before anything of that shape is allocated.
///
/// # Errors
/// [`LimitExceeded`] naming `subject`.
pub fn check_image_shape(width: u32, height: u32, subject: &str) -> Result<(), LimitExceeded> {
    IMAGE_SIDE.check(u64::from(width.max(height)), subject)?;
    IMAGE_PIXELS.check(u64::from(width) * u64::from(height), subject)
}

/// Why an image could not be decoded within the policy.
#[derive(Debug)]
pub enum DecodeFailure {
    /// The header's shape exceeds a limit; nothing was decoded.
    Limit(LimitExceeded),
    /// The decoder failed (corrupt or truncated data, unsupported format).
    Image(image::ImageError),
}

impl std::fmt::Display for DecodeFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Limit(e) => e.fmt(f),
            Self::Image(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for DecodeFailure {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Limit(e) => Some(e),
            Self::Image(e) => Some(e),
        }
    }
}

/// Decodes an image after checking the shape its header declares
/// ([`check_image_shape`]): a file whose header asks for an extreme shape is
/// refused before its pixels are allocated or resized. Every image decoder in
/// gucr goes through here.
///
/// # Errors
/// [`DecodeFailure::Limit`] for a shape over the policy,
/// [`DecodeFailure::Image`] for undecodable data.
pub fn decode_image<R: std::io::BufRead + std::io::Seek>(
    reader: image::ImageReader<R>,
    subject: &str,
) -> Result<image::DynamicImage, DecodeFailure> {
    use image::ImageDecoder as _;
    let decoder = reader.into_decoder().map_err(DecodeFailure::Image)?;
    let (width, height) = decoder.dimensions();
    check_image_shape(width, height, subject).map_err(DecodeFailure::Limit)?;
    image::DynamicImage::from_decoder(decoder).map_err(DecodeFailure::Image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_names_the_input_the_bound_and_the_variable() {
        let e = check_image_shape(1, 20_000_000, "q/long.png").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("q/long.png: image width or height 20000000 pixels"),
            "{msg}"
        );
        assert!(msg.contains("GUCR_MAX_IMAGE_SIDE=N"), "{msg}");
        let e = check_image_shape(30_000, 30_000, "camera.json").unwrap_err();
        assert_eq!(e.limit.env, "GUCR_MAX_IMAGE_PIXELS");
        assert!(check_image_shape(16_384, 8_192, "ok").is_ok());
        assert!(check_image_shape(2_048, 1_024, "ok").is_ok());
    }

    #[test]
    fn an_extreme_png_header_is_refused_before_decoding() {
        // A 1 x 40,000 grey PNG: 40 KB of pixels, a small file.
        let mut bytes = Vec::new();
        image::GrayImage::new(1, 40_000)
            .write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .unwrap();
        assert!(bytes.len() < 100_000, "{} bytes", bytes.len());
        let reader =
            image::ImageReader::with_format(std::io::Cursor::new(&bytes), image::ImageFormat::Png);
        match decode_image(reader, "long.png") {
            Err(DecodeFailure::Limit(e)) => {
                assert_eq!((e.value, e.max), (40_000, IMAGE_SIDE.get()));
            }
            other => panic!("expected a limit error, got {other:?}"),
        }
        // A sane shape decodes through the same door.
        let mut ok = Vec::new();
        image::GrayImage::new(64, 32)
            .write_to(&mut std::io::Cursor::new(&mut ok), image::ImageFormat::Png)
            .unwrap();
        let reader =
            image::ImageReader::with_format(std::io::Cursor::new(&ok), image::ImageFormat::Png);
        let img = decode_image(reader, "ok.png").unwrap();
        assert_eq!((img.width(), img.height()), (64, 32));
    }
}
