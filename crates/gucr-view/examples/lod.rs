//! The level-of-detail benchmark: frame times of a large synthetic cloud
//! drawn progressively within a frame budget (what the app does, see
//! `gucr_view::lod`), off-screen. For each size it prints the upload, the
//! one-pass frame at full density, the frames while orbiting along a
//! scripted path (median and 95th percentile, each frame read back so that
//! it is finished), the time to full density after the camera stops, and
//! the process's memory. Prints a table; no assertions.
//!
//! `cargo run --release -p gucr-view --example lod -- [sizes=1000000,10000000] [width=1280] [height=720] [budget_ms=33]`
//! (a size of 0 skips nothing; `--no-one-pass` skips the full-density
//! one-pass frame, which takes seconds per 10 million points on llvmpipe).

use std::time::Instant;

use gucr_view::lod::{LodBudget, Progressive};
use gucr_view::render::{COLOUR_FORMAT, OffscreenTarget, RenderSettings, SceneRenderer, read_back};
use gucr_view::scene::{Bounds, MapPoints};
use gucr_view::{HeadlessGpu, Scene, ViewCamera};

/// Frames while orbiting; the first `WARM_UP` (the budget adapting from its
/// guess) are left out of the figures.
const ORBIT_FRAMES: usize = 80;
const WARM_UP: usize = 10;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    let one_pass = !raw.iter().any(|a| a == "--no-one-pass");
    let args: Vec<&String> = raw.iter().filter(|a| !a.starts_with("--")).collect();
    let sizes: Vec<usize> = args.first().map_or_else(
        || vec![1_000_000, 10_000_000],
        |s| s.split(',').filter_map(|v| v.parse().ok()).collect(),
    );
    let number =
        |k: usize, default: f64| args.get(k).and_then(|v| v.parse().ok()).unwrap_or(default);
    let (w, h) = (number(1, 1280.0) as u32, number(2, 720.0) as u32);
    let budget_ms = number(3, 33.0) as f32;
    let gpu = HeadlessGpu::new()?;
    println!(
        "adapter {}; {w}x{h}; frame budget {budget_ms} ms",
        gpu.adapter
    );
    println!(
        "| points | upload s | one pass, full density, ms | orbiting: median / p95 frame ms, points per frame | to full density after stop: s, frames | peak memory MiB |"
    );
    println!("|---|---|---|---|---|---|");
    for &n in &sizes {
        println!("{}", bench(&gpu, n, [w, h], budget_ms, one_pass)?);
    }
    Ok(())
}

/// One row of the table: `n` points at `size` within `budget_ms`.
fn bench(
    gpu: &HeadlessGpu,
    n: usize,
    size: [u32; 2],
    budget_ms: f32,
    one_pass: bool,
) -> Result<String, Box<dyn std::error::Error>> {
    let [w, h] = size;
    let scene = city(n);
    let settings = RenderSettings::default();
    let mut renderer = SceneRenderer::new(&gpu.device, COLOUR_FORMAT);
    let t = Instant::now();
    renderer.upload(&gpu.device, &scene, &settings);
    gpu.device.poll(wgpu::PollType::wait_indefinitely())?;
    let upload_s = t.elapsed().as_secs_f64();
    let target = OffscreenTarget::new(&gpu.device, [w, h]);
    let mut camera = ViewCamera::overview(&scene.bounds);
    // One frame recorded by `record`, read back (so it is finished); its ms.
    let timed = |record: &mut dyn FnMut(&mut wgpu::CommandEncoder)| -> Result<f64, Box<dyn std::error::Error>> {
        let t = Instant::now();
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        record(&mut encoder);
        let _ = read_back(&gpu.device, &gpu.queue, encoder, &target.colour, target.size)?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    let full_ms = if one_pass {
        renderer.prepare(&gpu.queue, &camera, &settings, target.size);
        let ms = timed(&mut |encoder| target.record(encoder, &renderer, &settings))?;
        format!("{ms:.0}")
    } else {
        "-".into()
    };
    let mut progressive = Progressive::new(&gpu.device, COLOUR_FORMAT, target.size);
    let mut lod = LodBudget::new(budget_ms);
    let mut frame = |camera: &ViewCamera,
                     lod: &mut LodBudget|
     -> Result<(f64, u32, bool), Box<dyn std::error::Error>> {
        let t = Instant::now();
        let plan = progressive.plan(&renderer, camera, &settings, lod.points());
        renderer.prepare(&gpu.queue, camera, &settings, target.size);
        let (colour, depth) = (&target.colour_view, &target.depth_view);
        timed(&mut |encoder| {
            progressive.record(encoder, &renderer, &settings, &plan, colour, depth);
        })?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let drawn = plan.range.end - plan.range.start;
        lod.observe(drawn, ms as f32);
        Ok((ms, drawn, plan.complete()))
    };
    // Orbit: a full turn over the path, with a slow climb.
    let mut times = Vec::new();
    let mut points = Vec::new();
    for k in 0..ORBIT_FRAMES {
        camera.orbit(
            std::f32::consts::TAU / ORBIT_FRAMES as f32,
            if k % 20 < 10 { 0.004 } else { -0.004 },
        );
        let (ms, drawn, _) = frame(&camera, &mut lod)?;
        if k >= WARM_UP {
            times.push(ms);
            points.push(f64::from(drawn));
        }
    }
    // Stop: frames until the cloud is complete.
    let t = Instant::now();
    let mut frames = 0;
    loop {
        let (_, _, complete) = frame(&camera, &mut lod)?;
        frames += 1;
        if complete {
            break;
        }
    }
    let fill_s = t.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    points.sort_by(f64::total_cmp);
    let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Ok(format!(
        "| {n} | {upload_s:.1} | {full_ms} | {:.0} / {:.0}, {:.0} | {fill_s:.1}, {frames} | {} |",
        q(&times, 0.5),
        q(&times, 0.95),
        q(&points, 0.5),
        peak_memory_mib().map_or("-".into(), |m| format!("{m:.0}")),
    ))
}

/// `n` points over a 500 m square with heights skewed to the ground, as a
/// city's cloud, deterministic.
fn city(n: usize) -> Scene {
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
    Scene {
        map_points: MapPoints {
            rgb: vec![[200, 200, 200]; n],
            labels: vec![0; n],
            positions,
        },
        bounds,
        ..Scene::default()
    }
}

/// The process's peak resident memory (VmHWM), MiB; Linux only.
fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
