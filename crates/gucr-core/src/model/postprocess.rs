//! Post-processing: the network's output planes to labels, probabilities and
//! interleaved coordinates (whitened or world, by the contract's
//! [`OutputLayout`]), or to the raw pose of a
//! [`PoseNc`](OutputLayout::PoseNc) network.

use rayon::prelude::*;

use super::contract::{OutputLayout, POSE_OUTPUTS};
use crate::labels::LabelId;

/// `e^x` for `x <= 0`, branch-free so that the softmax loop vectorises
/// (`f32::exp` is a library call per value).
///
/// `e^x = 2^n e^r` with `n = round(x / ln 2)`, `|r| <= ln 2 / 2`, and a
/// degree-6 Taylor polynomial for `e^r` (truncation error below `1.3e-7`
/// relative). `x` is clamped to `-87` (where `e^x` is `1.6e-38`, still a
/// normal `f32`), which also maps NaN there; callers flag non-finite logits
/// separately.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that `n * LN2_HI` is exact (Cody and Waite).
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5 * 2^23 rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // Not `clamp`, which keeps NaN: `max` maps NaN to -87.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-87.0).min(0.0);
    let t = x * LOG2_E + ROUND;
    let n = t - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (1.0 / 2.0
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^n from the integer n held in t's low mantissa bits (no float-to-int
    // conversion, which does not vectorise).
    let scale = f32::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127) << 23);
    p * scale
}

/// The network's answer for one image, at output resolution.
///
/// Which fields are filled depends on the [`layout`](Self::layout): the
/// others are empty (no allocation).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// The contract's output layout this came from.
    pub layout: OutputLayout,
    /// Output width (`input_width / stride`); 0 for
    /// [`PoseNc`](OutputLayout::PoseNc) (no per-pixel output).
    pub width: u32,
    /// Output height; 0 for [`PoseNc`](OutputLayout::PoseNc).
    pub height: u32,
    /// Per pixel (row-major), the label with the largest logit; empty when
    /// the layout has no label head.
    pub labels: Vec<LabelId>,
    /// Per pixel, the softmax probability of that label; NaN where the
    /// logits are not all finite. Empty when the layout has no label head.
    pub probability: Vec<f32>,
    /// Per pixel, the whitened instance coordinates `x, y, z`, interleaved
    /// (what [`unwhiten_image`](crate::unwhiten::unwhiten_image) takes):
    /// [`LabelsThenXyzNchw`](OutputLayout::LabelsThenXyzNchw) only.
    pub whitened_xyz: Vec<f32>,
    /// Per pixel, world scene coordinates `x, y, z` in metres, interleaved:
    /// [`LabelsThenXyzWorldNchw`](OutputLayout::LabelsThenXyzWorldNchw) and
    /// [`XyzWorldNchw`](OutputLayout::XyzWorldNchw) only.
    pub world_xyz: Vec<f32>,
    /// The raw output of a [`PoseNc`](OutputLayout::PoseNc) network: camera
    /// centre `x, y, z` (world, metres), then the `camera_from_world`
    /// quaternion `w, x, y, z` as predicted (not yet normalised).
    pub pose: Option<[f32; POSE_OUTPUTS]>,
}

impl Prediction {
    /// Number of output pixels (0 for a direct pose).
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// A mask of pixels whose label probability is at least `min_probability`
    /// (NaN probabilities are never kept).
    pub fn confident(&self, min_probability: f32) -> Vec<bool> {
        self.probability
            .iter()
            .map(|&p| p >= min_probability)
            .collect()
    }
}

/// Post-processes one image's output as `layout` says: `planes` is the
/// image's share of the output tensor (see
/// [`NetworkContract::output_len`](super::NetworkContract::output_len)),
/// whose length the caller checked.
///
/// [`LabelsThenXyzNchw`](OutputLayout::LabelsThenXyzNchw) is exactly
/// [`postprocess`]; [`LabelsThenXyzWorldNchw`](OutputLayout::LabelsThenXyzWorldNchw)
/// the same with the coordinates moved (not copied) into
/// [`world_xyz`](Prediction::world_xyz); [`XyzWorldNchw`](OutputLayout::XyzWorldNchw)
/// interleaves its 3 planes; [`PoseNc`](OutputLayout::PoseNc) keeps the 7
/// values.
pub fn postprocess_layout(
    layout: OutputLayout,
    planes: &[f32],
    num_labels: usize,
    width: u32,
    height: u32,
) -> Prediction {
    match layout {
        OutputLayout::LabelsThenXyzNchw => postprocess(planes, num_labels, width, height),
        OutputLayout::LabelsThenXyzWorldNchw => {
            let mut p = postprocess(planes, num_labels, width, height);
            p.layout = layout;
            p.world_xyz = std::mem::take(&mut p.whitened_xyz);
            p
        }
        OutputLayout::XyzWorldNchw => {
            let (w, h) = (width as usize, height as usize);
            let hw = w * h;
            debug_assert_eq!(planes.len(), 3 * hw);
            let mut world_xyz = vec![0f32; 3 * hw];
            world_xyz
                .par_chunks_mut(3 * w.max(1))
                .enumerate()
                .for_each(|(row, xyz)| {
                    for k in 0..3 {
                        let plane = &planes[k * hw + row * w..k * hw + (row + 1) * w];
                        for (dst, &v) in xyz.chunks_exact_mut(3).zip(plane) {
                            dst[k] = v;
                        }
                    }
                });
            Prediction {
                layout,
                width,
                height,
                labels: Vec::new(),
                probability: Vec::new(),
                whitened_xyz: Vec::new(),
                world_xyz,
                pose: None,
            }
        }
        OutputLayout::PoseNc => {
            debug_assert_eq!(planes.len(), POSE_OUTPUTS);
            let mut pose = [f32::NAN; POSE_OUTPUTS];
            for (dst, &v) in pose.iter_mut().zip(planes) {
                *dst = v;
            }
            Prediction {
                layout,
                width: 0,
                height: 0,
                labels: Vec::new(),
                probability: Vec::new(),
                whitened_xyz: Vec::new(),
                world_xyz: Vec::new(),
                pose: Some(pose),
            }
        }
    }
}

/// Post-processes one image's output planes of a
/// [`LabelsThenXyzNchw`](OutputLayout::LabelsThenXyzNchw) network
/// (`(num_labels + 3) * height * width` floats, NCHW of one image). The
/// caller checked the length.
pub fn postprocess(planes: &[f32], num_labels: usize, width: u32, height: u32) -> Prediction {
    let (w, h) = (width as usize, height as usize);
    let hw = w * h;
    debug_assert_eq!(planes.len(), (num_labels + 3) * hw);
    let mut labels = vec![0 as LabelId; hw];
    let mut probability = vec![0f32; hw];
    let mut whitened_xyz = vec![0f32; 3 * hw];
    labels
        .par_chunks_mut(w)
        .zip(probability.par_chunks_mut(w))
        .zip(whitened_xyz.par_chunks_mut(3 * w))
        .enumerate()
        .for_each_init(
            || vec![0f32; w],
            |sum, (row, ((lab, prob), xyz))| {
                let at = |c: usize| &planes[c * hw + row * w..c * hw + (row + 1) * w];
                // Pass 1: the largest logit and its channel, kept in `prob`.
                prob.fill(f32::NEG_INFINITY);
                lab.fill(0);
                for c in 0..num_labels {
                    let c = c as LabelId;
                    for ((m, l), &x) in prob.iter_mut().zip(lab.iter_mut()).zip(at(c.into())) {
                        // Selects, not a branch: random logits mispredict it.
                        let greater = x > *m;
                        *m = if greater { x } else { *m };
                        *l = if greater { c } else { *l };
                    }
                }
                // Pass 2: the softmax denominator relative to the maximum.
                sum.fill(0.0);
                let mut finite = true;
                for c in 0..num_labels {
                    for ((s, &m), &x) in sum.iter_mut().zip(prob.iter()).zip(at(c)) {
                        *s += exp_nonpositive(x - m);
                        finite &= x.is_finite();
                    }
                }
                for (p, &s) in prob.iter_mut().zip(sum.iter()) {
                    *p = if p.is_finite() && s >= 1.0 {
                        1.0 / s
                    } else {
                        f32::NAN
                    };
                }
                if !finite {
                    // Some pixel of this row had a NaN or infinite logit: find it.
                    for (i, p) in prob.iter_mut().enumerate() {
                        if (0..num_labels).any(|c| !at(c)[i].is_finite()) {
                            *p = f32::NAN;
                        }
                    }
                }
                for k in 0..3 {
                    for (dst, &v) in xyz.chunks_exact_mut(3).zip(at(num_labels + k)) {
                        dst[k] = v;
                    }
                }
            },
        );
    Prediction {
        layout: OutputLayout::LabelsThenXyzNchw,
        width,
        height,
        labels,
        probability,
        whitened_xyz,
        world_xyz: Vec::new(),
        pose: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straightforward per-pixel softmax for comparison.
    fn reference(logits: &[f32]) -> (usize, f32) {
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let arg = logits.iter().position(|&x| x == m).unwrap();
        let s: f64 = logits.iter().map(|&x| f64::from(x - m).exp()).sum();
        (arg, (1.0 / s) as f32)
    }

    #[test]
    fn matches_a_per_pixel_softmax_and_interleaves() {
        let (l, w, h) = (5usize, 3u32, 2u32);
        let hw = 6;
        let mut rng = crate::rng::Rng::new(7);
        let planes: Vec<f32> = (0..(l + 3) * hw)
            .map(|_| (rng.unit_f64() * 20.0 - 10.0) as f32)
            .collect();
        let p = postprocess(&planes, l, w, h);
        for i in 0..hw {
            let logits: Vec<f32> = (0..l).map(|c| planes[c * hw + i]).collect();
            let (arg, prob) = reference(&logits);
            assert_eq!(usize::from(p.labels[i]), arg);
            assert!((p.probability[i] - prob).abs() < 1e-6);
            for k in 0..3 {
                assert_eq!(p.whitened_xyz[3 * i + k], planes[(l + k) * hw + i]);
            }
        }
        let keep = p.confident(0.5);
        for (k, prob) in keep.iter().zip(&p.probability) {
            assert_eq!(*k, *prob >= 0.5);
        }
    }

    #[test]
    fn world_layouts_interleave_and_pose_keeps_its_values() {
        let (l, w, h) = (2usize, 3u32, 2u32);
        let hw = 6;
        let planes: Vec<f32> = (0..(l + 3) * hw).map(|v| v as f32).collect();
        let whitened = postprocess(&planes, l, w, h);
        let world = postprocess_layout(OutputLayout::LabelsThenXyzWorldNchw, &planes, l, w, h);
        assert_eq!(world.layout, OutputLayout::LabelsThenXyzWorldNchw);
        assert_eq!(world.labels, whitened.labels);
        assert_eq!(world.world_xyz, whitened.whitened_xyz);
        assert!(world.whitened_xyz.is_empty());
        assert_eq!(
            postprocess_layout(OutputLayout::LabelsThenXyzNchw, &planes, l, w, h),
            whitened
        );
        let xyz = &planes[l * hw..];
        let only = postprocess_layout(OutputLayout::XyzWorldNchw, xyz, 0, w, h);
        assert_eq!(only.world_xyz, whitened.whitened_xyz);
        assert!(only.labels.is_empty() && only.probability.is_empty());
        assert_eq!(only.pixels(), hw);
        assert!(only.confident(0.5).is_empty());
        let pose = postprocess_layout(OutputLayout::PoseNc, &planes[..7], 0, 0, 0);
        assert_eq!(pose.pose, Some([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        assert_eq!(pose.pixels(), 0);
    }

    #[test]
    fn fast_exp_is_accurate() {
        let mut worst = 0f64;
        for k in 0..=200_000 {
            let x = -87.0 * f64::from(k) / 200_000.0;
            let got = f64::from(exp_nonpositive(x as f32));
            let want = (f64::from(x as f32)).exp();
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst < 5e-7, "{worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert!(exp_nonpositive(f32::NEG_INFINITY) < 1e-37);
        assert!(exp_nonpositive(f32::NAN).is_finite());
    }

    #[test]
    fn ties_take_the_first_label_and_nan_is_flagged() {
        // One row of three pixels, two labels.
        let planes = [
            1.0,
            f32::NAN,
            0.0, // label 0
            1.0,
            2.0,
            f32::INFINITY, // label 1
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ];
        let p = postprocess(&planes, 2, 3, 1);
        assert_eq!(p.labels[0], 0);
        assert!((p.probability[0] - 0.5).abs() < 1e-7);
        assert_eq!(p.labels[1], 1);
        assert!(p.probability[1].is_nan());
        assert!(p.probability[2].is_nan());
        assert_eq!(p.confident(0.0), vec![true, false, false]);
    }
}
