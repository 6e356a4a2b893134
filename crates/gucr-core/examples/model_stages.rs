//! Times the stages of the per-image chain on a 1920x960 panorama: decode
//! (JPEG, PNG), resize + normalise to 512x256, post-processing of 63 labels at
//! stride 1 and 4, and, given a model, ONNX Runtime inference. A
//! straightforward implementation of the
//! same work is timed beside ours. Each figure is the fastest of repeated
//! runs: on a shared machine the least disturbed one.
//!
//! ```text
//! .venv/bin/python crates/gucr-core/tests/fixtures/make_test_models.py --bench /tmp/gucr-bench
//! cargo run --release -p gucr-core --example model_stages -- /tmp/gucr-bench/bench_fcn.onnx /tmp/gucr-bench/bench_fcn.json
//! ```
//! `RAYON_NUM_THREADS=1` gives the single-thread figures.

#![allow(
    clippy::too_many_lines,
    reason = "an example reads as one script, top to bottom"
)]

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use gucr_core::dataset::rgb_from_dynamic;
use gucr_core::model::{
    Edges, InputBatch, Network, NetworkContract, NetworkOptions, OutputLayout, ResizeFilter,
    RgbImage, decode_image, postprocess, preprocess_into,
};
use gucr_core::rng::Rng;
use image::{ImageEncoder, Rgb};

fn fastest_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm up
    let t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.into_iter().fold(f64::INFINITY, f64::min)
}

fn contract(resize: ResizeFilter, stride: u32) -> NetworkContract {
    NetworkContract {
        input_width: 512,
        input_height: 256,
        channel_order: gucr_core::model::ChannelOrder::Rgb,
        mean: [0.485, 0.456, 0.406],
        std: [0.229, 0.224, 0.225],
        resize,
        num_labels: 63,
        output_layout: OutputLayout::LabelsThenXyzNchw,
        output_stride: stride,
        input_name: "image".into(),
        output_name: "head".into(),
    }
}

/// The straightforward way: `image`'s resize, then a per-pixel normalise.
fn naive_preprocess(image: &image::RgbImage, c: &NetworkContract, out: &mut [f32]) {
    let small = image::imageops::resize(
        image,
        c.input_width,
        c.input_height,
        image::imageops::FilterType::Triangle,
    );
    let hw = (c.input_width * c.input_height) as usize;
    for (i, p) in small.pixels().enumerate() {
        for k in 0..3 {
            out[k * hw + i] = (f32::from(p.0[k]) / 255.0 - c.mean[k]) / c.std[k];
        }
    }
}

/// The straightforward way: per pixel, gather the logits and take a softmax.
fn naive_postprocess(planes: &[f32], l: usize, hw: usize) -> (Vec<u16>, Vec<f32>, Vec<f32>) {
    let mut labels = vec![0u16; hw];
    let mut prob = vec![0f32; hw];
    let mut xyz = vec![0f32; 3 * hw];
    for p in 0..hw {
        let logits: Vec<f32> = (0..l).map(|c| planes[c * hw + p]).collect();
        let (arg, m) = logits
            .iter()
            .enumerate()
            .fold(
                (0, f32::NEG_INFINITY),
                |a, (i, &x)| if x > a.1 { (i, x) } else { a },
            );
        let s: f32 = logits.iter().map(|&x| (x - m).exp()).sum();
        labels[p] = arg as u16;
        prob[p] = 1.0 / s;
        for k in 0..3 {
            xyz[3 * p + k] = planes[(l + k) * hw + p];
        }
    }
    (labels, prob, xyz)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let threads = rayon::current_num_threads();
    println!(
        "gucr model stages, 1920x960 panorama -> 512x256 input, 63 labels ({threads} rayon threads)"
    );
    let pano_image = image::RgbImage::from_fn(1920, 960, |x, y| {
        let v = ((x / 7 + y / 5) % 2) as u8 * 120;
        Rgb([v.wrapping_add((x % 256) as u8), (y % 256) as u8, v])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90).write_image(
        pano_image.as_raw(),
        1920,
        960,
        image::ExtendedColorType::Rgb8,
    )?;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(
        pano_image.as_raw(),
        1920,
        960,
        image::ExtendedColorType::Rgb8,
    )?;
    let pano: RgbImage = rgb_from_dynamic(pano_image.clone().into());
    let row = |what: &str, ours: f64, naive: Option<f64>| match naive {
        Some(n) => println!(
            "{what:<44} {ours:>8.2} ms   (straightforward {n:>8.2} ms, {:.1}x)",
            n / ours
        ),
        None => println!("{what:<44} {ours:>8.2} ms"),
    };
    row(
        &format!("decode JPEG q90 ({} KB)", jpeg.len() / 1024),
        fastest_ms(9, || {
            black_box(decode_image(&jpeg, "jpeg").ok());
        }),
        None,
    );
    row(
        &format!("decode PNG ({} KB)", png.len() / 1024),
        fastest_ms(5, || {
            black_box(decode_image(&png, "png").ok());
        }),
        None,
    );
    let mut out = vec![0f32; 3 * 512 * 256];
    for (name, filter) in [
        ("area", ResizeFilter::Area),
        ("bilinear", ResizeFilter::Bilinear),
    ] {
        let c = contract(filter, 4);
        let ours = fastest_ms(15, || {
            preprocess_into(&pano, &c, Edges::WrapHorizontally, &mut out).ok();
        });
        let naive = (filter == ResizeFilter::Bilinear)
            .then(|| fastest_ms(5, || naive_preprocess(&pano_image, &c, &mut out)));
        row(&format!("resize + normalise ({name})"), ours, naive);
    }
    let same: RgbImage = rgb_from_dynamic(
        image::RgbImage::from_fn(512, 256, |x, y| Rgb([x as u8, y as u8, 7])).into(),
    );
    let c = contract(ResizeFilter::Area, 4);
    row(
        "normalise only (image already 512x256)",
        fastest_ms(25, || {
            preprocess_into(&same, &c, Edges::WrapHorizontally, &mut out).ok();
        }),
        None,
    );
    let mut rng = Rng::new(1);
    for stride in [1u32, 4] {
        let (w, h) = (512 / stride, 256 / stride);
        let hw = (w * h) as usize;
        let planes: Vec<f32> = (0..66 * hw)
            .map(|_| (rng.unit_f64() * 16.0 - 8.0) as f32)
            .collect();
        let ours = fastest_ms(9, || {
            black_box(postprocess(&planes, 63, w, h));
        });
        let naive = fastest_ms(5, || {
            black_box(naive_postprocess(&planes, 63, hw));
        });
        row(
            &format!("post-process {w}x{h}x(63+3) (stride {stride})"),
            ours,
            Some(naive),
        );
    }

    let args: Vec<String> = std::env::args().skip(1).collect();
    if let [model, contract_path] = &args[..] {
        let contract: NetworkContract =
            serde_json::from_str(&std::fs::read_to_string(contract_path)?)?;
        for threads in [1usize, 2] {
            let mut net = Network::from_file(
                Path::new(model),
                contract.clone(),
                &NetworkOptions {
                    intra_threads: threads,
                    ..NetworkOptions::default()
                },
            )?;
            for n in [1usize, 4] {
                let mut batch = InputBatch::new(&contract);
                for _ in 0..n {
                    batch.push(&contract, &pano, Edges::WrapHorizontally)?;
                }
                let mut inference = Vec::new();
                for _ in 0..7 {
                    let (_, t) = net.run_timed(&batch)?;
                    inference.push(t.inference_secs * 1e3 / n as f64);
                }
                let fastest = inference.iter().copied().fold(f64::INFINITY, f64::min);
                row(
                    &format!(
                        "inference {model_name}, {threads} thr, batch {n}, per image",
                        model_name = Path::new(model)
                            .file_name()
                            .map_or_else(String::new, |f| f.to_string_lossy().into_owned())
                    ),
                    fastest,
                    None,
                );
            }
        }
    } else {
        println!("(pass MODEL.onnx CONTRACT.json to time inference too)");
    }
    Ok(())
}
