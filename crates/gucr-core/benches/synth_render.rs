//! Ray-casting speed of the synthetic city: prints figures, asserts nothing.
//!
//! `cargo bench -p gucr-core --bench synth_render [-- small|large [frames]]`
//! builds the preset's city, renders database frames at 512x256 (rows in
//! parallel on all cores) and reports rays per second for rendering alone
//! and for the PNG encoding of the three images of a frame.

use std::time::Instant;

use gucr_core::Camera;
use gucr_core::dataset::{DepthEncoding, ImageFormat, Plane, encode_rgb, encode_u16_png};
use gucr_core::synth::{self, City, Preset, RenderOptions, Scene};

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let preset: Preset = args
        .first()
        .map_or(Ok(Preset::Small), |s| s.parse())
        .unwrap_or(Preset::Small);
    let frames: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(24);
    let config = preset.config();
    let seed = 7;

    let t = Instant::now();
    let Ok(city) = City::generate(&config.city, seed) else {
        eprintln!("cannot generate the city");
        return;
    };
    let city_s = t.elapsed().as_secs_f64();
    let (route, poses) = synth::plan_poses(&city, &config, seed);
    let t = Instant::now();
    let Ok(scene) = Scene::new(&city, &city.cars, &[]) else {
        eprintln!("cannot build the scene");
        return;
    };
    let bvh_s = t.elapsed().as_secs_f64();
    let camera = Camera::equirectangular(config.width, config.height);
    let step = (poses.database.len() / frames).max(1);
    let chosen: Vec<_> = poses.database.iter().step_by(step).take(frames).collect();

    let t = Instant::now();
    let mut rendered = Vec::new();
    for pose in &chosen {
        rendered.push(scene.render(&camera, pose, &RenderOptions::default()));
    }
    let render_s = t.elapsed().as_secs_f64();
    let rays = chosen.len() as f64 * f64::from(camera.width()) * f64::from(camera.height());

    let t = Instant::now();
    let mut bytes = 0usize;
    let enc = DepthEncoding::default();
    for f in &rendered {
        bytes += encode_rgb(&f.rgb, ImageFormat::Png).len();
        bytes += encode_u16_png(&f.labels).len();
        let codes = Plane {
            width: f.depth.width,
            height: f.depth.height,
            data: f.depth.data.iter().map(|&d| enc.encode(d)).collect(),
        };
        bytes += encode_u16_png(&codes).len();
    }
    let encode_s = t.elapsed().as_secs_f64();

    println!(
        "{preset}: {} buildings, {} triangles, drive {:.0} m; city {:.2} s, BVH {:.2} s",
        city.buildings.len(),
        scene.triangle_count(),
        route.length(),
        city_s,
        bvh_s
    );
    println!(
        "render {} frames {}x{} on {} threads: {:.3} s/frame, {:.2} M rays/s",
        chosen.len(),
        camera.width(),
        camera.height(),
        rayon::current_num_threads(),
        render_s / chosen.len() as f64,
        rays / render_s / 1e6
    );
    println!(
        "PNG encoding (one thread): {:.3} s/frame, {:.0} bytes/frame (RGB + labels + depth)",
        encode_s / chosen.len() as f64,
        bytes as f64 / chosen.len() as f64
    );
}
