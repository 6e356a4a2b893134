//! Off-screen frame times for a large synthetic cloud at several level-of-detail
//! fractions (what the app draws while moving). Prints a table; no assertions.
//!
//! `cargo run -p gucr-view --example lod -- [points=10000000] [width=1280] [height=720]`

use std::time::Instant;

use gucr_view::render::{COLOUR_FORMAT, OffscreenTarget, RenderSettings, SceneRenderer, read_back};
use gucr_view::scene::{Bounds, MapPoints};
use gucr_view::{HeadlessGpu, Scene, ViewCamera};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(10_000_000);
    let (w, h) = (
        args.get(1).copied().unwrap_or(1280) as u32,
        args.get(2).copied().unwrap_or(720) as u32,
    );
    // A 500 m square city block pattern of points, deterministic.
    let mut positions = Vec::with_capacity(n);
    let mut state = 1u64;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut bounds = Bounds::empty();
    for _ in 0..n {
        let p = [next() * 500.0, next() * 500.0, next() * next() * 40.0];
        bounds.extend(p);
        positions.push(p);
    }
    let scene = Scene {
        map_points: MapPoints {
            rgb: vec![[200, 200, 200]; n],
            labels: vec![0; n],
            positions,
        },
        bounds,
        ..Scene::default()
    };
    let gpu = HeadlessGpu::new()?;
    let mut renderer = SceneRenderer::new(&gpu.device, COLOUR_FORMAT);
    let t = Instant::now();
    let settings = RenderSettings::default();
    renderer.upload(&gpu.device, &scene, &settings);
    println!(
        "adapter {}; {n} points; upload {:.0} ms",
        gpu.adapter,
        t.elapsed().as_secs_f64() * 1e3
    );
    let target = OffscreenTarget::new(&gpu.device, [w, h]);
    let camera = ViewCamera::overview(&scene.bounds);
    println!("| fraction | points drawn | frame ms ({w}x{h}, incl. read-back) |");
    println!("|---|---|---|");
    for fraction in [1.0f32, 0.5, 0.2, 0.1, 0.02] {
        let s = RenderSettings {
            map_fraction: fraction,
            ..settings.clone()
        };
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = Instant::now();
            renderer.prepare(&gpu.queue, &camera, &s, target.size);
            let mut encoder = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            target.record(&mut encoder, &renderer, &s);
            let _ = read_back(
                &gpu.device,
                &gpu.queue,
                encoder,
                &target.colour,
                target.size,
            )?;
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        println!(
            "| {fraction} | {} | {best:.0} |",
            (n as f64 * f64::from(fraction)).ceil()
        );
    }
    Ok(())
}
