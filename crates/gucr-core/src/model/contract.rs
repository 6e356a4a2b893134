//! The network contract: what an exported network takes and gives.
//!
//! The trainer writes a [`NetworkContract`] next to the ONNX bytes in the
//! `.gmap` map; gucr checks the ONNX model against it when loading and
//! follows it when pre- and post-processing. `docs/network.md` is the
//! human-readable version of this file.

use serde::{Deserialize, Serialize};

use super::ModelError;
use crate::camera::Camera;

/// The order of the three colour planes of the input tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelOrder {
    /// Plane 0 red, 1 green, 2 blue (PyTorch/torchvision).
    #[default]
    Rgb,
    /// Plane 0 blue, 1 green, 2 red (Caffe/OpenCV-trained networks).
    Bgr,
}

/// How an image is resized to the network input.
///
/// It must match how the training images were resized, or the network sees
/// slightly different pixels at test time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResizeFilter {
    /// Area averaging when shrinking (each output pixel is the mean of the
    /// input pixels it covers, fractions included), bilinear when enlarging:
    /// OpenCV's `cv2.resize(..., interpolation=cv2.INTER_AREA)` (tested
    /// against it).
    #[default]
    Area,
    /// A triangle (bilinear) filter, widened when shrinking so that every
    /// input pixel contributes: PIL's `Image.resize(..., BILINEAR)` and
    /// torchvision's antialiased bilinear (tested against PIL); when
    /// enlarging, the same as OpenCV's `INTER_LINEAR`.
    Bilinear,
}

/// The layout of the single output tensor, and so how gucr turns it into a
/// pose. `L` is the contract's [`num_labels`](NetworkContract::num_labels),
/// `h, w` the output grid (`input / stride`).
///
/// | layout | output | correspondences | pose |
/// |---|---|---|---|
/// | `labels_then_xyz_nchw` (L5) | `[N, L + 3, h, w]` | argmax label is an instance with statistics; `S = W_l C + M_l` | RANSAC |
/// | `labels_then_xyz_world_nchw` (L4) | `[N, L + 3, h, w]` | argmax label is an instance with statistics; `S` as predicted | RANSAC |
/// | `xyz_world_nchw` (L1-L3) | `[N, 3, h, w]` | every pixel | RANSAC |
/// | `pose_nc` (PoseNet) | `[N, 7]` | none | the output itself |
///
/// Non-finite coordinates are skipped in every coordinate layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputLayout {
    /// NCHW with `C = L + 3`: channels `0..L` are the panoptic label logits
    /// (label id = channel index), channels `L, L+1, L+2` the whitened
    /// instance coordinates `x, y, z` (the paper's `C_p`, L5-LRec-Lab).
    #[default]
    LabelsThenXyzNchw,
    /// NCHW with `C = L + 3`: the label logits, then world scene coordinates
    /// `x, y, z` in metres (L4-Rec-Lab). Pixels whose argmax label is an
    /// instance of the map (the rule of `labels_then_xyz_nchw`) are
    /// correspondences, without unwhitening.
    LabelsThenXyzWorldNchw,
    /// NCHW with `C = 3`: world scene coordinates `x, y, z` in metres, no
    /// label head (L1-Repr, L2-Rec, L3-Rec-Repr). Every output pixel with
    /// finite coordinates is a correspondence.
    XyzWorldNchw,
    /// `[N, 7]`: the camera centre in the world (`x, y, z`, metres), then the
    /// `camera_from_world` rotation as a quaternion `w, x, y, z` (normalised
    /// by gucr): a direct pose (PoseNet). No RANSAC; no per-pixel output.
    PoseNc,
}

impl OutputLayout {
    /// Every layout, in declaration order.
    pub const ALL: [Self; 4] = [
        Self::LabelsThenXyzNchw,
        Self::LabelsThenXyzWorldNchw,
        Self::XyzWorldNchw,
        Self::PoseNc,
    ];

    /// The name used in the contract's JSON (`labels_then_xyz_nchw`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::LabelsThenXyzNchw => "labels_then_xyz_nchw",
            Self::LabelsThenXyzWorldNchw => "labels_then_xyz_world_nchw",
            Self::XyzWorldNchw => "xyz_world_nchw",
            Self::PoseNc => "pose_nc",
        }
    }

    /// Whether the output starts with `L` label logit channels.
    pub fn has_labels(self) -> bool {
        matches!(self, Self::LabelsThenXyzNchw | Self::LabelsThenXyzWorldNchw)
    }

    /// Whether the output is a per-pixel NCHW grid (every layout but
    /// [`PoseNc`](Self::PoseNc)).
    pub fn is_dense(self) -> bool {
        !matches!(self, Self::PoseNc)
    }

    /// Whether the coordinates are world metres (no unwhitening).
    pub fn is_world(self) -> bool {
        matches!(self, Self::LabelsThenXyzWorldNchw | Self::XyzWorldNchw)
    }

    /// What the output holds, in words (for messages and `gucr map info`).
    pub fn describe(self, num_labels: u32) -> String {
        match self {
            Self::LabelsThenXyzNchw => {
                format!("{num_labels} labels + 3 whitened coordinates")
            }
            Self::LabelsThenXyzWorldNchw => {
                format!("{num_labels} labels + 3 world coordinates")
            }
            Self::XyzWorldNchw => "3 world coordinates".to_owned(),
            Self::PoseNc => "a pose: centre x y z + quaternion w x y z".to_owned(),
        }
    }
}

impl std::fmt::Display for OutputLayout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Values per image of a [`PoseNc`](OutputLayout::PoseNc) output.
pub const POSE_OUTPUTS: usize = 7;

/// What an exported network takes and gives (stored in the `.gmap` map).
///
/// Input: one `f32` tensor `[N, 3, input_height, input_width]` of
/// `(v / 255 - mean[c]) / std[c]` for 8-bit colour values `v`, planes in
/// [`channel_order`](Self::channel_order). Output: one `f32` tensor as
/// [`output_layout`](Self::output_layout) says; for the per-pixel layouts
/// `[N, C, input_height / s, input_width / s]` for stride `s`, whose pixel
/// `(col, row)` covers input pixels `s*col .. s*(col+1)` by `s*row ..
/// s*(row+1)` (so its centre is input position `s*(col + 0.5)`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkContract {
    /// Input width in pixels (for a panorama: 360° of longitude).
    pub input_width: u32,
    /// Input height in pixels.
    pub input_height: u32,
    /// Order of the colour planes.
    #[serde(default)]
    pub channel_order: ChannelOrder,
    /// Per-plane mean subtracted from colour values scaled to `0..1`, in
    /// [`channel_order`](Self::channel_order).
    pub mean: [f32; 3],
    /// Per-plane standard deviation dividing them, same order.
    pub std: [f32; 3],
    /// How images are resized to the input size.
    #[serde(default)]
    pub resize: ResizeFilter,
    /// `L`: number of panoptic labels (classes first, then building
    /// instances); label ids are `0..L`. Always the length of the map's
    /// label table (the map checks it); only the layouts with a label head
    /// ([`OutputLayout::has_labels`]) output `L` logit channels.
    pub num_labels: u32,
    /// Layout of the output tensor.
    #[serde(default)]
    pub output_layout: OutputLayout,
    /// Output stride `s` (1, 2, 4 or 8): the output is `input / s` in each
    /// dimension.
    pub output_stride: u32,
    /// Name of the input tensor in the ONNX graph.
    pub input_name: String,
    /// Name of the output tensor in the ONNX graph.
    pub output_name: String,
}

/// Output strides the contract accepts.
pub const OUTPUT_STRIDES: [u32; 4] = [1, 2, 4, 8];

impl NetworkContract {
    /// Checks that the fields are usable (sizes, stride, normalisation).
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &'static str, reason: String| {
            Err(ModelError::InvalidContract { field, reason })
        };
        if self.input_width == 0 || self.input_height == 0 {
            return bad(
                "input_width/input_height",
                format!(
                    "input size {}x{} is empty",
                    self.input_width, self.input_height
                ),
            );
        }
        if !OUTPUT_STRIDES.contains(&self.output_stride) {
            return bad(
                "output_stride",
                format!("{} is not one of 1, 2, 4, 8", self.output_stride),
            );
        }
        let s = self.output_stride;
        if !self.input_width.is_multiple_of(s) || !self.input_height.is_multiple_of(s) {
            return bad(
                "output_stride",
                format!(
                    "input size {}x{} is not divisible by the stride {s}",
                    self.input_width, self.input_height
                ),
            );
        }
        if self.num_labels == 0 || self.num_labels > u32::from(u16::MAX) + 1 {
            return bad(
                "num_labels",
                format!(
                    "{} is outside 1..=65536 (label ids are 16-bit)",
                    self.num_labels
                ),
            );
        }
        for c in 0..3 {
            if !self.mean[c].is_finite() {
                return bad(
                    "mean",
                    format!("plane {c} mean {} is not finite", self.mean[c]),
                );
            }
            if !(self.std[c].is_finite() && self.std[c] > 0.0) {
                return bad(
                    "std",
                    format!("plane {c} std {} must be positive and finite", self.std[c]),
                );
            }
        }
        if self.input_name.is_empty() {
            return bad("input_name", "is empty".into());
        }
        if self.output_name.is_empty() {
            return bad("output_name", "is empty".into());
        }
        Ok(())
    }

    /// Output width, `input_width / output_stride`.
    pub fn output_width(&self) -> u32 {
        self.input_width / self.output_stride.max(1)
    }

    /// Output height, `input_height / output_stride`.
    pub fn output_height(&self) -> u32 {
        self.input_height / self.output_stride.max(1)
    }

    /// Output channels: `num_labels + 3` with a label head, 3 for
    /// [`XyzWorldNchw`](OutputLayout::XyzWorldNchw), 7 (the second of two
    /// dimensions) for [`PoseNc`](OutputLayout::PoseNc).
    pub fn output_channels(&self) -> usize {
        match self.output_layout {
            OutputLayout::LabelsThenXyzNchw | OutputLayout::LabelsThenXyzWorldNchw => {
                self.num_labels as usize + 3
            }
            OutputLayout::XyzWorldNchw => 3,
            OutputLayout::PoseNc => POSE_OUTPUTS,
        }
    }

    /// Output values per image: channels × output height × width, or 7 for
    /// [`PoseNc`](OutputLayout::PoseNc).
    pub fn output_len(&self) -> usize {
        if self.output_layout.is_dense() {
            self.output_channels() * self.output_width() as usize * self.output_height() as usize
        } else {
            POSE_OUTPUTS
        }
    }

    /// The camera of the output grid, given the camera of the query image.
    ///
    /// Pre-processing resizes the whole image (no crop), so the output grid
    /// sees the same field of view at `input / stride` pixels: an
    /// equirectangular query gives `Camera::Equirectangular { width:
    /// input_width / s, height: input_height / s }`, a pinhole query its
    /// intrinsics scaled to that size ([`Camera::resized`]). Its
    /// [`bearing_table`](Camera::bearing_table) is what
    /// [`localise`](crate::localise::localise) takes.
    pub fn output_camera(&self, query: &Camera) -> Camera {
        query.resized(self.output_width(), self.output_height())
    }
}

/// What gucr knows about one input or output of an ONNX model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    /// The tensor's name.
    pub name: String,
    /// Element type as ONNX Runtime names it (`f32`, `f16`, ...); `None`
    /// when the value is not a tensor.
    pub element_type: Option<String>,
    /// Dimensions; `None` for dynamic (symbolic) ones.
    pub dims: Vec<Option<usize>>,
}

/// What the model check found that the run needs to know.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelShape {
    /// The batch size when the model fixes it, `None` when dynamic.
    pub static_batch: Option<usize>,
}

fn dims_text(dims: &[Option<usize>]) -> String {
    let parts: Vec<String> = dims
        .iter()
        .map(|d| d.map_or_else(|| "?".to_owned(), |v| v.to_string()))
        .collect();
    format!("[{}]", parts.join(", "))
}

/// The layouts whose output rank and (static) channel count fit `output`,
/// as a hint after a mismatch (`""` when none or only the contract's).
fn layout_hint(contract: &NetworkContract, output: &TensorInfo) -> String {
    let fits: Vec<&str> = OutputLayout::ALL
        .into_iter()
        .filter(|&layout| layout != contract.output_layout)
        .filter(|&layout| {
            let c = NetworkContract {
                output_layout: layout,
                ..contract.clone()
            };
            let rank = if layout.is_dense() { 4 } else { 2 };
            output.dims.len() == rank && output.dims[1].is_none_or(|d| d == c.output_channels())
        })
        .map(OutputLayout::name)
        .collect();
    if fits.is_empty() {
        String::new()
    } else {
        format!(
            " (the model's output fits output_layout {}: is the contract's layout wrong?)",
            fits.join(" or ")
        )
    }
}

fn find<'a>(
    kind: &'static str,
    name: &str,
    tensors: &'a [TensorInfo],
) -> Result<&'a TensorInfo, ModelError> {
    tensors
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| ModelError::MissingTensor {
            kind,
            name: name.to_owned(),
            available: tensors.iter().map(|t| t.name.clone()).collect(),
        })
}

/// Checks a model's declared inputs and outputs against the contract.
///
/// Static dimensions must match; dynamic ones are checked on every run.
/// Refuses a mismatch with [`ModelError::ContractMismatch`], naming what the
/// contract says and what the model declares.
#[allow(
    clippy::too_many_lines,
    reason = "checks the ONNX graph's inputs and outputs against the contract field by field, each with its own error"
)]
pub fn check_model(
    contract: &NetworkContract,
    inputs: &[TensorInfo],
    outputs: &[TensorInfo],
) -> Result<ModelShape, ModelError> {
    contract.validate()?;
    let input = find("input", &contract.input_name, inputs)?;
    let output = find("output", &contract.output_name, outputs)?;
    let extra_inputs: Vec<&str> = inputs
        .iter()
        .filter(|t| t.name != contract.input_name)
        .map(|t| t.name.as_str())
        .collect();
    if !extra_inputs.is_empty() {
        return Err(ModelError::ContractMismatch {
            what: "inputs".into(),
            contract: format!("one input `{}`", contract.input_name),
            model: format!("also needs {}", extra_inputs.join(", ")),
        });
    }
    let output_rank = if contract.output_layout.is_dense() {
        (4, "4 (NCHW)")
    } else {
        (2, "2 ([N, 7])")
    };
    for (kind, t, (rank, rank_text)) in [
        ("input", input, (4, "4 (NCHW)")),
        ("output", output, output_rank),
    ] {
        if t.element_type.as_deref() != Some("f32") {
            return Err(ModelError::ContractMismatch {
                what: format!("element type of {kind} `{}`", t.name),
                contract: "f32".into(),
                model: t
                    .element_type
                    .clone()
                    .unwrap_or_else(|| "not a tensor".into()),
            });
        }
        if t.dims.len() != rank {
            return Err(ModelError::ContractMismatch {
                what: format!("rank of {kind} `{}`", t.name),
                contract: format!("{rank_text} for layout {}", contract.output_layout),
                model: format!(
                    "{} {}{}",
                    t.dims.len(),
                    dims_text(&t.dims),
                    if kind == "output" {
                        layout_hint(contract, t)
                    } else {
                        String::new()
                    }
                ),
            });
        }
    }
    let expect = |kind: &str, t: &TensorInfo, axis: usize, what: &str, want: usize, why: String| {
        match t.dims[axis] {
            Some(have) if have != want => Err(ModelError::ContractMismatch {
                what: format!("{what} of {kind} `{}` {}", t.name, dims_text(&t.dims)),
                contract: format!("{want}{why}"),
                model: if kind == "output" && axis == 1 {
                    format!("{have}{}", layout_hint(contract, t))
                } else {
                    have.to_string()
                },
            }),
            _ => Ok(()),
        }
    };
    expect("input", input, 1, "channels", 3, " (RGB)".into())?;
    expect(
        "input",
        input,
        2,
        "height",
        contract.input_height as usize,
        String::new(),
    )?;
    expect(
        "input",
        input,
        3,
        "width",
        contract.input_width as usize,
        String::new(),
    )?;
    expect(
        "output",
        output,
        1,
        if contract.output_layout.is_dense() {
            "channels"
        } else {
            "values"
        },
        contract.output_channels(),
        format!(
            " ({}, layout {})",
            contract.output_layout.describe(contract.num_labels),
            contract.output_layout
        ),
    )?;
    if contract.output_layout.is_dense() {
        let stride = format!(" (input / stride {})", contract.output_stride);
        expect(
            "output",
            output,
            2,
            "height",
            contract.output_height() as usize,
            stride.clone(),
        )?;
        expect(
            "output",
            output,
            3,
            "width",
            contract.output_width() as usize,
            stride,
        )?;
    }
    let static_batch = match (input.dims[0], output.dims[0]) {
        (Some(a), Some(b)) if a != b => {
            return Err(ModelError::ContractMismatch {
                what: "batch size".into(),
                contract: format!("the same for input and output (input {a})"),
                model: format!("output {b}"),
            });
        }
        (Some(0), _) | (_, Some(0)) => {
            return Err(ModelError::ContractMismatch {
                what: "batch size".into(),
                contract: "at least 1".into(),
                model: "0".into(),
            });
        }
        (a, b) => a.or(b),
    };
    if let Some(batch) = static_batch {
        // Every chunk of images is padded to a fixed batch: bound it before
        // anything of that size is allocated.
        crate::limits::NETWORK_BATCH
            .check(batch as u64, "the network's fixed batch dimension")
            .map_err(|e| ModelError::ContractMismatch {
                what: "batch size".into(),
                contract: format!("at most {} images per run", e.max),
                model: e.to_string(),
            })?;
    }
    Ok(ModelShape { static_batch })
}

/// Checks an output tensor's actual shape for a batch of `n` images.
#[cfg(feature = "onnx")]
pub(crate) fn check_output_shape(
    contract: &NetworkContract,
    n: usize,
    shape: &[i64],
) -> Result<(), ModelError> {
    let layout = contract.output_layout;
    let channels = contract.output_channels() as i64;
    let want: Vec<i64> = if layout.is_dense() {
        vec![
            n as i64,
            channels,
            i64::from(contract.output_height()),
            i64::from(contract.output_width()),
        ]
    } else {
        vec![n as i64, channels]
    };
    if shape == want.as_slice() {
        return Ok(());
    }
    let what = if shape.len() == want.len() && shape[1] != want[1] {
        "output channels"
    } else {
        "output shape"
    };
    let geometry = if layout.is_dense() {
        format!(", input / stride {}", contract.output_stride)
    } else {
        String::new()
    };
    Err(ModelError::ContractMismatch {
        what: format!("{what} of `{}` after a run", contract.output_name),
        contract: format!(
            "{want:?} ({}{geometry}, layout {layout})",
            layout.describe(contract.num_labels)
        ),
        model: format!("{shape:?}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contract() -> NetworkContract {
        NetworkContract {
            input_width: 64,
            input_height: 32,
            channel_order: ChannelOrder::Rgb,
            mean: [0.5; 3],
            std: [0.25; 3],
            resize: ResizeFilter::Area,
            num_labels: 5,
            output_layout: OutputLayout::LabelsThenXyzNchw,
            output_stride: 4,
            input_name: "image".into(),
            output_name: "head".into(),
        }
    }

    fn info(name: &str, dims: &[Option<usize>]) -> TensorInfo {
        TensorInfo {
            name: name.into(),
            element_type: Some("f32".into()),
            dims: dims.to_vec(),
        }
    }

    #[test]
    fn validate_rejects_bad_fields() {
        assert!(contract().validate().is_ok());
        let mut c = contract();
        c.output_stride = 3;
        assert!(matches!(
            c.validate(),
            Err(ModelError::InvalidContract {
                field: "output_stride",
                ..
            })
        ));
        let mut c = contract();
        c.input_width = 66;
        assert!(c.validate().unwrap_err().to_string().contains("divisible"));
        let mut c = contract();
        c.std[1] = 0.0;
        assert!(c.validate().is_err());
        let mut c = contract();
        c.mean[2] = f32::NAN;
        assert!(c.validate().is_err());
        let mut c = contract();
        c.num_labels = 0;
        assert!(c.validate().is_err());
    }

    #[test]
    fn output_geometry_follows_the_stride() {
        let c = contract();
        assert_eq!((c.output_width(), c.output_height()), (16, 8));
        assert_eq!(c.output_channels(), 8);
        assert_eq!(
            c.output_camera(&Camera::equirectangular(1920, 960)),
            Camera::equirectangular(16, 8)
        );
        let pinhole = Camera::pinhole(640, 320, 500.0, 500.0, 320.0, 160.0);
        assert_eq!(
            c.output_camera(&pinhole),
            Camera::pinhole(16, 8, 12.5, 12.5, 8.0, 4.0)
        );
    }

    #[test]
    fn serde_round_trip_and_defaults() {
        let c = contract();
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains("\"channel_order\":\"rgb\""), "{json}");
        assert!(json.contains("\"output_layout\":\"labels_then_xyz_nchw\""));
        assert_eq!(serde_json::from_str::<NetworkContract>(&json).unwrap(), c);
        let minimal = r#"{"input_width":64,"input_height":32,"mean":[0.5,0.5,0.5],
            "std":[0.25,0.25,0.25],"num_labels":5,"output_stride":4,
            "input_name":"image","output_name":"head"}"#;
        assert_eq!(serde_json::from_str::<NetworkContract>(minimal).unwrap(), c);
        assert!(serde_json::from_str::<NetworkContract>(&json.replace('}', ",\"x\":1}")).is_err());
    }

    #[test]
    fn model_check_accepts_static_and_dynamic_dims() {
        let c = contract();
        let shape = check_model(
            &c,
            &[info("image", &[Some(1), Some(3), Some(32), Some(64)])],
            &[info("head", &[Some(1), Some(8), Some(8), Some(16)])],
        )
        .unwrap();
        assert_eq!(shape.static_batch, Some(1));
        let shape = check_model(
            &c,
            &[info("image", &[None, Some(3), None, None])],
            &[info("head", &[None, None, None, None])],
        )
        .unwrap();
        assert_eq!(shape.static_batch, None);
    }

    #[test]
    fn a_huge_fixed_batch_is_refused_with_the_limit_that_raises_it() {
        let c = contract();
        let err = check_model(
            &c,
            &[info("image", &[Some(100_000), Some(3), Some(32), Some(64)])],
            &[info("head", &[Some(100_000), Some(8), Some(8), Some(16)])],
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("100000") && err.contains("GUCR_MAX_NETWORK_BATCH"),
            "{err}"
        );
    }

    #[test]
    fn model_check_names_both_numbers() {
        let c = contract();
        let err = check_model(
            &c,
            &[info("image", &[None, Some(3), Some(32), Some(64)])],
            &[info("head", &[None, Some(7), Some(8), Some(16)])],
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("channels") && text.contains('8') && text.contains('7'),
            "{text}"
        );
        assert!(text.contains("5 labels + 3"), "{text}");
        let err = check_model(
            &c,
            &[info("image", &[None, Some(3), Some(32), Some(64)])],
            &[info("head", &[None, Some(8), Some(16), Some(32)])],
        )
        .unwrap_err();
        assert!(err.to_string().contains("stride 4"), "{err}");
        let err = check_model(
            &c,
            &[info("input", &[None, Some(3), Some(32), Some(64)])],
            &[info("head", &[None, Some(8), Some(8), Some(16)])],
        )
        .unwrap_err();
        assert!(
            matches!(&err, ModelError::MissingTensor { kind: "input", available, .. } if available == &["input".to_owned()]),
            "{err}"
        );
        let mut half = info("head", &[None, Some(8), Some(8), Some(16)]);
        half.element_type = Some("f16".into());
        let err = check_model(
            &c,
            &[info("image", &[None, Some(3), Some(32), Some(64)])],
            &[half],
        )
        .unwrap_err();
        assert!(err.to_string().contains("f16"), "{err}");
        let err = check_model(
            &c,
            &[info("image", &[None, Some(3), Some(32)])],
            &[info("head", &[None, Some(8), Some(8), Some(16)])],
        )
        .unwrap_err();
        assert!(err.to_string().contains("rank"), "{err}");
    }

    #[test]
    fn layouts_fix_the_output_shape() {
        let with = |layout| NetworkContract {
            output_layout: layout,
            ..contract()
        };
        for layout in OutputLayout::ALL {
            let json = serde_json::to_string(&layout).unwrap();
            assert_eq!(json, format!("\"{}\"", layout.name()));
            assert_eq!(layout.to_string(), layout.name());
            assert!(with(layout).validate().is_ok());
        }
        assert_eq!(
            (
                with(OutputLayout::LabelsThenXyzWorldNchw).output_channels(),
                with(OutputLayout::XyzWorldNchw).output_channels(),
                with(OutputLayout::PoseNc).output_channels(),
            ),
            (8, 3, 7)
        );
        assert_eq!(contract().output_len(), 8 * 8 * 16);
        assert_eq!(with(OutputLayout::XyzWorldNchw).output_len(), 3 * 8 * 16);
        assert_eq!(with(OutputLayout::PoseNc).output_len(), 7);
        let input = [info("image", &[None, Some(3), Some(32), Some(64)])];
        let pose = with(OutputLayout::PoseNc);
        assert!(check_model(&pose, &input, &[info("head", &[None, Some(7)])]).is_ok());
        let err = check_model(&pose, &input, &[info("head", &[None, Some(6)])]).unwrap_err();
        assert!(err.to_string().contains("values"), "{err}");
        let err = check_model(&contract(), &input, &[info("head", &[None, Some(7)])]).unwrap_err();
        assert!(
            err.to_string().contains("fits output_layout pose_nc"),
            "{err}"
        );
        let world = with(OutputLayout::XyzWorldNchw);
        assert!(
            check_model(
                &world,
                &input,
                &[info("head", &[None, Some(3), Some(8), Some(16)])]
            )
            .is_ok()
        );
        let err = check_model(
            &world,
            &input,
            &[info("head", &[None, Some(8), Some(8), Some(16)])],
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("labels_then_xyz_nchw or labels_then_xyz_world_nchw"),
            "{text}"
        );
        assert!(check_output_shape(&pose, 2, &[2, 7]).is_ok());
        let err = check_output_shape(&pose, 2, &[2, 7, 1, 1]).unwrap_err();
        assert!(err.to_string().contains("layout pose_nc"), "{err}");
        assert!(check_output_shape(&world, 1, &[1, 3, 8, 16]).is_ok());
        assert!(check_output_shape(&world, 1, &[1, 8, 8, 16]).is_err());
    }

    #[test]
    fn run_time_shape_check() {
        let c = contract();
        assert!(check_output_shape(&c, 2, &[2, 8, 8, 16]).is_ok());
        let err = check_output_shape(&c, 2, &[2, 9, 8, 16]).unwrap_err();
        assert!(err.to_string().contains("output channels"), "{err}");
        assert!(check_output_shape(&c, 2, &[1, 8, 8, 16]).is_err());
    }
}
