//! Colour-coded label images to gucr's label ids.
//!
//! Public segmentation datasets store labels as colours (CamVid, Cityscapes'
//! `*_color.png`). A [`Palette`] maps each colour to a class; [`Palette::convert`]
//! turns an RGB label image into a [`LabelImage`] of ids and
//! [`Palette::label_table`] gives the matching [`LabelTable`]:
//!
//! * ids `0..K` are the palette's classes in order (`is_instance: false`);
//! * if the palette has void colours, id `K` is one label `void` with
//!   `ignore: true` (see [`crate::labels`]): every void colour maps to it.
//!
//! Instances are not in a colour image; `gucr instances` (or a table of your
//! own) adds them afterwards.
//!
//! Built-in palettes ([`Palette::builtin`]): `camvid11` (the 11 classes of
//! SegNet's CamVid, void `0,0,0`), `camvid32` (the 32 colours of the
//! original CamVid `label_colors.txt`, `Void` is void) and `cityscapes`
//! (the 19 training classes of Cityscapes' `labels.py`; every other
//! Cityscapes colour is void). A palette of your own is a JSON file:
//!
//! ```json
//! {"name": "mine",
//!  "labels": [{"name": "road", "colour": [128, 64, 128]},
//!             {"name": "building", "colour": [70, 70, 70], "class": "building"}],
//!  "void": [[0, 0, 0], [255, 255, 255]]}
//! ```
//!
//! `class` defaults to `name`. A colour may appear once only.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::dataset::{LabelImage, RgbImage, encode_u16_png, rgb_from_dynamic};
use crate::labels::{Label, LabelId, LabelTable};

/// The name of the void label a palette with void colours adds.
pub const VOID_LABEL: &str = "void";

/// Names of the built-in palettes.
pub const BUILTIN_PALETTES: [&str; 3] = ["camvid11", "camvid32", "cityscapes"];

/// One class of a palette.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PaletteLabel {
    /// The label's name, e.g. `road`.
    pub name: String,
    /// Its class (default: the name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    /// The colour, RGB.
    pub colour: [u8; 3],
}

/// A colour palette: classes by colour, and void colours.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Palette {
    /// A short name, recorded in the label table's provenance.
    pub name: String,
    /// The classes; label id = position.
    pub labels: Vec<PaletteLabel>,
    /// Colours of void (ignore) pixels.
    #[serde(default)]
    pub void: Vec<[u8; 3]>,
}

/// What [`Palette::convert`] does with a colour the palette does not list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UnknownColour {
    /// Refuse the image, naming the colour (the default: a wrong palette
    /// shows up at once).
    #[default]
    Error,
    /// Map it to the void label (the palette needs void colours, or gets a
    /// void label just for this).
    Void,
}

/// Errors of palettes and conversion.
#[derive(Debug, Error)]
pub enum PaletteError {
    /// The palette name is not a built-in one.
    #[error(
        "unknown palette {name:?}: use one of camvid11, camvid32, cityscapes, or the path of a \
         palette JSON file"
    )]
    UnknownPalette {
        /// The name given.
        name: String,
    },
    /// A palette JSON file does not parse.
    #[error(
        "not a palette ({{\"name\", \"labels\": [{{\"name\", \"colour\": [r, g, b]}}], \"void\": [[r, g, b]]}}): {0}"
    )]
    Json(#[from] serde_json::Error),
    /// A palette is invalid (no labels, a colour twice, too many labels).
    #[error("invalid palette {name:?}: {reason}")]
    Invalid {
        /// The palette.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read, decoded or written; the message names it.
    #[error("{}: {reason}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong and what to do.
        reason: String,
    },
    /// A colour image could not be converted; names the file.
    #[error("{}: {source}", path.display())]
    InFile {
        /// The colour label image.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<PaletteError>,
    },
    /// A pixel has a colour the palette does not list.
    #[error(
        "colour ({}, {}, {}) at pixel ({col}, {row}) ({count} pixels) is not in palette \
         {palette:?}; pick the palette the labels were made with, add the colour to a palette \
         JSON, or map unknown colours to void (--unknown void)",
        colour[0], colour[1], colour[2]
    )]
    UnknownColour {
        /// The palette.
        palette: String,
        /// The colour.
        colour: [u8; 3],
        /// The first pixel with it.
        col: u32,
        /// The first pixel with it.
        row: u32,
        /// Pixels with it.
        count: usize,
    },
}

const fn entry(name: &'static str, colour: [u8; 3]) -> (&'static str, [u8; 3]) {
    (name, colour)
}

/// SegNet's 11 CamVid classes (void `0, 0, 0`).
const CAMVID11: [(&str, [u8; 3]); 11] = [
    entry("sky", [128, 128, 128]),
    entry("building", [128, 0, 0]),
    entry("pole", [192, 192, 128]),
    entry("road", [128, 64, 128]),
    entry("sidewalk", [60, 40, 222]),
    entry("tree", [128, 128, 0]),
    entry("sign_symbol", [192, 128, 128]),
    entry("fence", [64, 64, 128]),
    entry("car", [64, 0, 128]),
    entry("pedestrian", [64, 64, 0]),
    entry("bicyclist", [0, 128, 192]),
];

/// The 31 classes of CamVid's `label_colors.txt` (its 32nd colour, `Void`
/// `0, 0, 0`, is void).
const CAMVID32: [(&str, [u8; 3]); 31] = [
    entry("animal", [64, 128, 64]),
    entry("archway", [192, 0, 128]),
    entry("bicyclist", [0, 128, 192]),
    entry("bridge", [0, 128, 64]),
    entry("building", [128, 0, 0]),
    entry("car", [64, 0, 128]),
    entry("cart_luggage_pram", [64, 0, 192]),
    entry("child", [192, 128, 64]),
    entry("column_pole", [192, 192, 128]),
    entry("fence", [64, 64, 128]),
    entry("lane_markings_driveable", [128, 0, 192]),
    entry("lane_markings_non_driveable", [192, 0, 64]),
    entry("misc_text", [128, 128, 64]),
    entry("motorcycle_scooter", [192, 0, 192]),
    entry("other_moving", [128, 64, 64]),
    entry("parking_block", [64, 192, 128]),
    entry("pedestrian", [64, 64, 0]),
    entry("road", [128, 64, 128]),
    entry("road_shoulder", [128, 128, 192]),
    entry("sidewalk", [0, 0, 192]),
    entry("sign_symbol", [192, 128, 128]),
    entry("sky", [128, 128, 128]),
    entry("suv_pickup_truck", [64, 128, 192]),
    entry("traffic_cone", [0, 0, 64]),
    entry("traffic_light", [0, 64, 64]),
    entry("train", [192, 64, 128]),
    entry("tree", [128, 128, 0]),
    entry("truck_bus", [192, 128, 192]),
    entry("tunnel", [64, 0, 64]),
    entry("vegetation_misc", [192, 192, 0]),
    entry("wall", [64, 192, 0]),
];

/// Cityscapes' 19 training classes (`labels.py`, `trainId` order).
const CITYSCAPES: [(&str, [u8; 3]); 19] = [
    entry("road", [128, 64, 128]),
    entry("sidewalk", [244, 35, 232]),
    entry("building", [70, 70, 70]),
    entry("wall", [102, 102, 156]),
    entry("fence", [190, 153, 153]),
    entry("pole", [153, 153, 153]),
    entry("traffic_light", [250, 170, 30]),
    entry("traffic_sign", [220, 220, 0]),
    entry("vegetation", [107, 142, 35]),
    entry("terrain", [152, 251, 152]),
    entry("sky", [70, 130, 180]),
    entry("person", [220, 20, 60]),
    entry("rider", [255, 0, 0]),
    entry("car", [0, 0, 142]),
    entry("truck", [0, 0, 70]),
    entry("bus", [0, 60, 100]),
    entry("train", [0, 80, 100]),
    entry("motorcycle", [0, 0, 230]),
    entry("bicycle", [119, 11, 32]),
];

/// Cityscapes colours outside the training classes (unlabelled, ego
/// vehicle, dynamic, ground, parking, rail track, guard rail, bridge,
/// tunnel, caravan, trailer): void.
const CITYSCAPES_VOID: [[u8; 3]; 10] = [
    [0, 0, 0],
    [111, 74, 0],
    [81, 0, 81],
    [250, 170, 160],
    [230, 150, 140],
    [180, 165, 180],
    [150, 100, 100],
    [150, 120, 90],
    [0, 0, 90],
    [0, 0, 110],
];

impl Palette {
    /// A built-in palette by name (`camvid11`, `camvid32`, `cityscapes`).
    ///
    /// # Errors
    /// [`PaletteError::UnknownPalette`] for another name.
    pub fn builtin(name: &str) -> Result<Self, PaletteError> {
        type Classes = &'static [(&'static str, [u8; 3])];
        let (classes, void): (Classes, Vec<[u8; 3]>) = match name.to_ascii_lowercase().as_str() {
            "camvid11" => (&CAMVID11, vec![[0, 0, 0]]),
            "camvid32" => (&CAMVID32, vec![[0, 0, 0]]),
            "cityscapes" => (&CITYSCAPES, CITYSCAPES_VOID.to_vec()),
            _ => {
                return Err(PaletteError::UnknownPalette {
                    name: name.to_string(),
                });
            }
        };
        let mut void = void;
        void.sort_unstable();
        void.dedup();
        let palette = Self {
            name: name.to_ascii_lowercase(),
            labels: classes
                .iter()
                .map(|&(name, colour)| PaletteLabel {
                    name: name.to_string(),
                    class: None,
                    colour,
                })
                .collect(),
            void,
        };
        palette.validate()?;
        Ok(palette)
    }

    /// A palette from its JSON text (see the module docs).
    ///
    /// # Errors
    /// [`PaletteError::Json`] or [`PaletteError::Invalid`].
    pub fn from_json(text: &str) -> Result<Self, PaletteError> {
        let palette: Self = serde_json::from_str(text)?;
        palette.validate()?;
        Ok(palette)
    }

    /// Checks: at least one label, every colour once, fewer than 65535 labels.
    ///
    /// # Errors
    /// [`PaletteError::Invalid`] saying what is wrong.
    pub fn validate(&self) -> Result<(), PaletteError> {
        let bad = |reason: String| {
            Err(PaletteError::Invalid {
                name: self.name.clone(),
                reason,
            })
        };
        if self.labels.is_empty() {
            return bad("it lists no labels".into());
        }
        if self.labels.len() >= usize::from(LabelId::MAX) {
            return bad(format!("{} labels is too many", self.labels.len()));
        }
        let mut seen: HashMap<[u8; 3], &str> = HashMap::new();
        let colours = self
            .labels
            .iter()
            .map(|l| (l.colour, l.name.as_str()))
            .chain(self.void.iter().map(|&c| (c, VOID_LABEL)));
        for (colour, name) in colours {
            if let Some(other) = seen.insert(colour, name) {
                return bad(format!(
                    "colour {colour:?} is given to both {other:?} and {name:?}"
                ));
            }
        }
        Ok(())
    }

    /// The id of the void label: the number of classes.
    pub fn void_id(&self) -> LabelId {
        self.labels.len() as LabelId
    }

    /// The label table of converted images (module docs); `with_void` adds
    /// the void label even without void colours (for [`UnknownColour::Void`]).
    pub fn label_table(&self, with_void: bool) -> LabelTable {
        let mut labels: Vec<Label> = self
            .labels
            .iter()
            .enumerate()
            .map(|(i, l)| Label {
                id: i as LabelId,
                name: l.name.clone(),
                class: l.class.clone().unwrap_or_else(|| l.name.clone()),
                is_instance: false,
                ignore: false,
            })
            .collect();
        if with_void || !self.void.is_empty() {
            labels.push(Label {
                id: self.void_id(),
                name: VOID_LABEL.into(),
                class: VOID_LABEL.into(),
                is_instance: false,
                ignore: true,
            });
        }
        LabelTable { labels }
    }

    /// Converts a colour-coded label image to ids (module docs).
    ///
    /// # Errors
    /// [`PaletteError::UnknownColour`] for a colour not in the palette, with
    /// [`UnknownColour::Error`].
    pub fn convert(
        &self,
        image: &RgbImage,
        unknown: UnknownColour,
    ) -> Result<LabelImage, PaletteError> {
        let mut lookup: HashMap<[u8; 3], LabelId> = self
            .labels
            .iter()
            .enumerate()
            .map(|(i, l)| (l.colour, i as LabelId))
            .collect();
        for &c in &self.void {
            lookup.insert(c, self.void_id());
        }
        let mut data = Vec::with_capacity(image.data.len());
        // Runs of one colour are common: remember the last lookup.
        let mut last: Option<([u8; 3], LabelId)> = None;
        for (i, &colour) in image.data.iter().enumerate() {
            let id = match last {
                Some((c, id)) if c == colour => id,
                _ => {
                    let id = match (lookup.get(&colour), unknown) {
                        (Some(&id), _) => id,
                        (None, UnknownColour::Void) => self.void_id(),
                        (None, UnknownColour::Error) => {
                            let width = image.width.max(1) as usize;
                            return Err(PaletteError::UnknownColour {
                                palette: self.name.clone(),
                                colour,
                                col: (i % width) as u32,
                                row: (i / width) as u32,
                                count: image.data.iter().filter(|&&c| c == colour).count(),
                            });
                        }
                    };
                    last = Some((colour, id));
                    id
                }
            };
            data.push(id);
        }
        Ok(LabelImage {
            width: image.width,
            height: image.height,
            data,
        })
    }
}

/// What [`convert_file`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvertedFile {
    /// Size of the colour image.
    pub input_size: (u32, u32),
    /// Size written.
    pub output_size: (u32, u32),
    /// Pixels written with the void label.
    pub void_pixels: usize,
}

/// Reads a colour-coded label image (PNG, or any lossless format the image
/// crate reads; alpha is dropped), converts it with `palette`, resamples it
/// to `size` by nearest neighbour when given, and writes a 16-bit label PNG.
///
/// # Errors
/// [`PaletteError::File`] or [`PaletteError::InFile`], naming the file.
pub fn convert_file(
    palette: &Palette,
    input: &Path,
    output: &Path,
    unknown: UnknownColour,
    size: Option<(u32, u32)>,
) -> Result<ConvertedFile, PaletteError> {
    let file = |path: &Path, reason: String| PaletteError::File {
        path: path.to_path_buf(),
        reason,
    };
    let reader = image::ImageReader::open(input)
        .and_then(image::ImageReader::with_guessed_format)
        .map_err(|e| file(input, format!("cannot open the colour label image: {e}")))?;
    if reader.format() == Some(image::ImageFormat::Jpeg) {
        return Err(file(
            input,
            "is a JPEG: lossy compression changes the colours of a label image; use the \
             dataset's lossless (PNG) labels"
                .into(),
        ));
    }
    let decoded =
        crate::limits::decode_image(reader, "colour label image").map_err(|e| match e {
            crate::limits::DecodeFailure::Limit(limit) => file(input, limit.to_string()),
            crate::limits::DecodeFailure::Image(e) => file(
                input,
                format!("cannot decode the colour label image (truncated or corrupt?): {e}"),
            ),
        })?;
    let rgb = rgb_from_dynamic(decoded);
    let input_size = (rgb.width, rgb.height);
    let ids = palette
        .convert(&rgb, unknown)
        .map_err(|e| PaletteError::InFile {
            path: input.to_path_buf(),
            source: Box::new(e),
        })?;
    let ids = match size {
        Some((w, h)) => ids.resized_nearest(w, h),
        None => ids,
    };
    let void = palette.void_id();
    let void_pixels = ids.data.iter().filter(|&&id| id == void).count();
    if let Some(dir) = output.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| file(dir, format!("cannot create the folder: {e}")))?;
    }
    std::fs::write(output, encode_u16_png(&ids))
        .map_err(|e| file(output, format!("cannot write: {e}")))?;
    Ok(ConvertedFile {
        input_size,
        output_size: (ids.width, ids.height),
        void_pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(pixels: &[[u8; 3]]) -> RgbImage {
        RgbImage::from_vec(pixels.len() as u32, 1, pixels.to_vec()).unwrap()
    }

    #[test]
    fn builtins_are_valid_and_sized() {
        for (name, classes) in [("camvid11", 11), ("camvid32", 31), ("cityscapes", 19)] {
            let p = Palette::builtin(name).unwrap();
            assert_eq!(p.labels.len(), classes, "{name}");
            let table = p.label_table(false);
            assert_eq!(table.len(), classes + 1, "{name}: classes and void");
            assert_eq!(table.ignore_ids(), vec![classes as LabelId], "{name}");
            assert!(table.instance_ids().is_empty());
        }
        assert!(matches!(
            Palette::builtin("pascal"),
            Err(PaletteError::UnknownPalette { .. })
        ));
    }

    #[test]
    fn cityscapes_colours_map_to_train_ids_and_void() {
        let p = Palette::builtin("cityscapes").unwrap();
        let ids = p
            .convert(
                &image(&[
                    [128, 64, 128],
                    [70, 70, 70],
                    [119, 11, 32],
                    [111, 74, 0],
                    [0, 0, 0],
                ]),
                UnknownColour::Error,
            )
            .unwrap();
        assert_eq!(ids.data, vec![0, 2, 18, 19, 19]);
    }

    #[test]
    fn unknown_colours_are_named_or_void() {
        let p = Palette::builtin("camvid11").unwrap();
        let img = image(&[[128, 0, 0], [1, 2, 3], [1, 2, 3]]);
        let err = p.convert(&img, UnknownColour::Error).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("(1, 2, 3)") && text.contains("(1, 0)") && text.contains("2 pixels"),
            "{text}"
        );
        let ids = p.convert(&img, UnknownColour::Void).unwrap();
        assert_eq!(ids.data, vec![1, 11, 11]);
    }

    #[test]
    fn json_palettes_are_checked() {
        let p = Palette::from_json(
            r#"{"name": "m", "labels": [{"name": "road", "colour": [1, 1, 1]},
                {"name": "house", "class": "building", "colour": [2, 2, 2]}]}"#,
        )
        .unwrap();
        let table = p.label_table(false);
        assert_eq!(table.len(), 2, "no void colours, no void label");
        assert_eq!(table.labels[1].class, "building");
        assert_eq!(p.label_table(true).ignore_ids(), vec![2]);
        let dup = Palette::from_json(
            r#"{"name": "d", "labels": [{"name": "a", "colour": [1, 1, 1]}], "void": [[1, 1, 1]]}"#,
        );
        assert!(matches!(dup, Err(PaletteError::Invalid { .. })), "{dup:?}");
        assert!(matches!(
            Palette::from_json("{}"),
            Err(PaletteError::Json(_))
        ));
    }
}
