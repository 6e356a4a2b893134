//! Pre-processing numbers: normalisation, NCHW order, resizing of known
//! patterns, and decode errors that name the file. No ONNX Runtime needed.

use crate::model_support::{TempDir, contract, fixtures};
use gucr_core::camera::Camera;
use gucr_core::model::{
    ChannelOrder, Edges, InputBatch, ModelError, NetworkContract, ResizeFilter, RgbImage,
    decode_image, preprocess_into, read_image,
};
use image::ImageEncoder;

/// A contract whose normalisation leaves raw 0..255 values.
fn raw_contract(width: u32, height: u32, resize: ResizeFilter) -> NetworkContract {
    NetworkContract {
        input_width: width,
        input_height: height,
        mean: [0.0; 3],
        std: [1.0 / 255.0; 3],
        resize,
        output_stride: 1,
        ..contract("conv1x1")
    }
}

fn pattern(width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        [
            (10 * x) as u8,
            (20 * y + 3) as u8,
            (255 - (7 * x + y) % 256) as u8,
        ]
    })
}

fn run(image: &RgbImage, contract: &NetworkContract, edges: Edges) -> Vec<f32> {
    let mut out = vec![0f32; 3 * (contract.input_width * contract.input_height) as usize];
    preprocess_into(image, contract, edges, &mut out).expect("preprocess");
    out
}

fn png_bytes(image: &RgbImage) -> Vec<u8> {
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(
            image.as_rgb_bytes(),
            image.width,
            image.height,
            image::ExtendedColorType::Rgb8,
        )
        .expect("encode a PNG");
    bytes
}

#[test]
fn normalisation_and_nchw_order() {
    let c = contract("conv1x1"); // 8x4, ImageNet mean and std
    let image = pattern(8, 4);
    let out = run(&image, &c, Edges::Clamp);
    let hw = 32;
    for y in 0..4u32 {
        for x in 0..8u32 {
            let px = image.get(x, y);
            for plane in 0..3 {
                let want = (f32::from(px[plane]) / 255.0 - c.mean[plane]) / c.std[plane];
                let got = out[plane * hw + (y * 8 + x) as usize];
                assert!(
                    (got - want).abs() < 1e-6,
                    "({x},{y}) plane {plane}: {got} vs {want}"
                );
            }
        }
    }
    // BGR puts blue in plane 0, with plane 0's mean and std.
    let bgr = NetworkContract {
        channel_order: ChannelOrder::Bgr,
        ..c.clone()
    };
    let out = run(&image, &bgr, Edges::Clamp);
    let px = image.get(5, 2);
    let want = (f32::from(px[2]) / 255.0 - c.mean[0]) / c.std[0];
    assert!((out[2 * 8 + 5] - want).abs() < 1e-6);
}

#[test]
fn area_resize_of_an_integer_factor_averages_blocks() {
    let image = pattern(16, 8);
    let c = raw_contract(8, 4, ResizeFilter::Area);
    let out = run(&image, &c, Edges::WrapHorizontally);
    for y in 0..4u32 {
        for x in 0..8u32 {
            for plane in 0..3 {
                let mut sum = 0.0;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    sum += f32::from(image.get(2 * x + dx, 2 * y + dy)[plane]);
                }
                let got = out[plane * 32 + (y * 8 + x) as usize];
                assert!((got - sum / 4.0).abs() < 1e-4, "{got} vs {}", sum / 4.0);
            }
        }
    }
}

#[test]
fn area_resize_of_any_factor_keeps_constants_and_the_mean() {
    let grey = RgbImage::filled(37, 19, [200, 100, 50]);
    let c = raw_contract(8, 4, ResizeFilter::Area);
    let out = run(&grey, &c, Edges::Clamp);
    for (i, v) in out.iter().enumerate() {
        let want = [200.0, 100.0, 50.0][i / 32];
        assert!((v - want).abs() < 1e-3, "{v}");
    }
    // 40x20 -> 16x8 (factor 2.5): area resampling preserves the image mean.
    let image = pattern(40, 20);
    let out = run(
        &image,
        &raw_contract(16, 8, ResizeFilter::Area),
        Edges::Clamp,
    );
    for plane in 0..3 {
        let src: f64 = image.data.iter().map(|p| f64::from(p[plane])).sum::<f64>() / 800.0;
        let dst: f64 = out[plane * 128..(plane + 1) * 128]
            .iter()
            .map(|&v| f64::from(v))
            .sum::<f64>()
            / 128.0;
        assert!((src - dst).abs() < 1e-3, "plane {plane}: {src} vs {dst}");
    }
}

#[test]
fn enlarging_a_panorama_wraps_around_its_seam() {
    // Four columns 0, 40, 80, 120 (red), rows alike; enlarge to 8x4.
    let image = RgbImage::from_fn(4, 2, |x, _| [(40 * x) as u8, 0, 0]);
    let c = raw_contract(8, 4, ResizeFilter::Bilinear);
    let wrapped = run(&image, &c, Edges::WrapHorizontally);
    let clamped = run(&image, &c, Edges::Clamp);
    // Output column 0 sits at source x = 0.25: between column 3 (across the
    // seam) and column 0.
    assert!(
        (wrapped[0] - (0.25 * 120.0 + 0.75 * 0.0)).abs() < 1e-4,
        "{}",
        wrapped[0]
    );
    assert!((clamped[0] - 0.0).abs() < 1e-4, "{}", clamped[0]);
    // Away from the edges both agree: column 3 at source 1.75, a quarter of
    // the way from column 1's centre (1.5) to column 2's (2.5).
    assert!((wrapped[3] - (0.75 * 40.0 + 0.25 * 80.0)).abs() < 1e-4);
    assert!((clamped[3] - wrapped[3]).abs() < 1e-6);
    assert_eq!(
        Edges::for_camera(&Camera::equirectangular(4, 2)),
        Edges::WrapHorizontally
    );
    assert_eq!(
        Edges::for_camera(&Camera::pinhole(4, 2, 2.0, 2.0, 2.0, 1.0)),
        Edges::Clamp
    );
}

/// OpenCV's INTER_AREA and INTER_LINEAR and PIL's BILINEAR (in float) on a
/// 35x17 image, written by `make_test_models.py --resize-golden`.
#[test]
fn resizing_matches_opencv_and_pil() {
    let image = read_image(&fixtures().join("resize_in.png")).expect("resize_in.png");
    assert_eq!((image.width, image.height), (35, 17));
    for (name, width, height, filter, tolerance) in [
        ("area_16x8", 16, 8, ResizeFilter::Area, 1e-4),
        ("bilinear_16x8", 16, 8, ResizeFilter::Bilinear, 1e-3),
        ("bilinear_48x24", 48, 24, ResizeFilter::Bilinear, 1e-3),
    ] {
        let bytes = std::fs::read(fixtures().join(format!("resize_{name}.f32"))).unwrap();
        let reference: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let out = run(&image, &raw_contract(width, height, filter), Edges::Clamp);
        let hw = (width * height) as usize;
        let mut worst = 0f32;
        for (i, px) in reference.chunks_exact(3).enumerate() {
            for (plane, &want) in px.iter().enumerate() {
                worst = worst.max((out[plane * hw + i] - want).abs());
            }
        }
        assert!(worst < tolerance, "{name}: worst difference {worst}");
    }
}

#[test]
fn png_and_jpeg_decode() {
    let image = pattern(8, 4);
    let decoded = decode_image(&png_bytes(&image), "pattern.png").unwrap();
    assert_eq!(decoded, image);
    let flat = RgbImage::filled(16, 16, [90, 160, 30]);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .write_image(flat.as_rgb_bytes(), 16, 16, image::ExtendedColorType::Rgb8)
        .unwrap();
    let decoded = decode_image(&jpeg, "flat.jpg").unwrap();
    assert_eq!((decoded.width, decoded.height), (16, 16));
    for p in &decoded.data {
        for (got, want) in p.iter().zip(flat.get(0, 0)) {
            assert!((i32::from(*got) - i32::from(*want)).abs() <= 3);
        }
    }
}

#[test]
fn corrupt_truncated_and_missing_files_are_named() {
    let tmp = TempDir::new("preprocess-corrupt");
    let bytes = png_bytes(&pattern(64, 32));
    let truncated = tmp.path().join("truncated.png");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_image(&truncated).unwrap_err();
    assert!(matches!(err, ModelError::ImageDecode { .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains(&truncated.display().to_string()), "{text}");
    assert!(text.contains("corrupt, truncated"), "{text}");

    let garbage = tmp.path().join("garbage.png");
    std::fs::write(&garbage, b"this is not an image at all").unwrap();
    let err = read_image(&garbage).unwrap_err();
    assert!(err.to_string().contains("garbage.png"), "{err}");
    assert!(err.to_string().contains("not a PNG or JPEG"), "{err}");

    let mut header_only = bytes.clone();
    header_only.truncate(40);
    let err = decode_image(&header_only, "query 7").unwrap_err();
    assert!(err.to_string().contains("query 7"), "{err}");

    let missing = tmp.path().join("missing.jpg");
    let err = read_image(&missing).unwrap_err();
    assert!(matches!(err, ModelError::ImageRead { .. }), "{err:?}");
    assert!(err.to_string().contains("missing.jpg"), "{err}");
}

#[test]
fn batches_check_their_shapes() {
    let c = contract("conv1x1");
    let mut batch = InputBatch::new(&c);
    assert!(batch.is_empty());
    batch.push(&c, &pattern(8, 4), Edges::Clamp).unwrap();
    batch.push(&c, &pattern(20, 10), Edges::Clamp).unwrap();
    assert_eq!(batch.len(), 2);
    assert_eq!(batch.image(0), &run(&pattern(8, 4), &c, Edges::Clamp)[..]);
    let other = contract("scene");
    assert!(matches!(
        batch.push(&other, &pattern(8, 4), Edges::Clamp),
        Err(ModelError::WrongShape { .. })
    ));
    assert_eq!(batch.len(), 2);
    assert!(InputBatch::from_nchw(8, 4, vec![0.0; 95]).is_err());
    assert_eq!(
        InputBatch::from_nchw(8, 4, vec![0.0; 192]).unwrap().len(),
        2
    );
    let mut short = vec![0f32; 10];
    assert!(matches!(
        preprocess_into(&pattern(8, 4), &c, Edges::Clamp, &mut short),
        Err(ModelError::WrongShape { .. })
    ));
    let empty = RgbImage::filled(0, 0, [0; 3]);
    let mut out = vec![0f32; 96];
    assert!(preprocess_into(&empty, &c, Edges::Clamp, &mut out).is_err());
}
