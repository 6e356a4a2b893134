//! Progressive drawing of the map cloud within a frame budget: frames of a
//! still view add points until the image is the one-pass render exactly; a
//! move or a new upload starts over; the cameras are there from the first
//! frame.

use gucr_view::lod::{FramePlan, Progressive};
use gucr_view::render::{
    self, COLOUR_FORMAT, OffscreenTarget, RenderSettings, SceneRenderer, read_back,
};
use gucr_view::{CameraSpec, HeadlessGpu, Scene, ViewCamera, camera_for};

use crate::fixture;

const W: u32 = 320;
const H: u32 = 240;

struct Frames {
    gpu: HeadlessGpu,
    renderer: SceneRenderer,
    progressive: Progressive,
    target: OffscreenTarget,
}

impl Frames {
    fn new(scene: &Scene, settings: &RenderSettings) -> Self {
        let gpu =
            HeadlessGpu::new().expect("an adapter: install mesa-vulkan-drivers (scripts/setup.sh)");
        let mut renderer = SceneRenderer::new(&gpu.device, COLOUR_FORMAT);
        renderer.upload(&gpu.device, scene, settings);
        let progressive = Progressive::new(&gpu.device, COLOUR_FORMAT, [W, H]);
        let target = OffscreenTarget::new(&gpu.device, [W, H]);
        Self {
            gpu,
            renderer,
            progressive,
            target,
        }
    }

    fn frame(
        &mut self,
        camera: &ViewCamera,
        settings: &RenderSettings,
        budget: u32,
    ) -> (image::RgbaImage, FramePlan) {
        let plan = self
            .progressive
            .plan(&self.renderer, camera, settings, budget);
        self.renderer
            .prepare(&self.gpu.queue, camera, settings, self.target.size);
        let mut encoder = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        self.progressive.record(
            &mut encoder,
            &self.renderer,
            settings,
            &plan,
            &self.target.colour_view,
            &self.target.depth_view,
        );
        let image = read_back(
            &self.gpu.device,
            &self.gpu.queue,
            encoder,
            &self.target.colour,
            self.target.size,
        )
        .expect("reads back");
        (image, plan)
    }
}

fn differing(a: &image::RgbaImage, b: &image::RgbaImage) -> usize {
    a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
}

#[test]
fn a_still_view_fills_in_to_the_one_pass_render() {
    let dir = fixture::temp_dir("lod-still");
    let scene = fixture::scene(&dir);
    let settings = RenderSettings {
        marker_size_px: 12.0,
        ..RenderSettings::default()
    };
    let camera = camera_for(&scene, CameraSpec::Overview, W as f32 / H as f32).expect("camera");
    let mut frames = Frames::new(&scene, &settings);
    let total = scene.map_points.positions.len() as u32;
    let (first, plan) = frames.frame(&camera, &settings, 250);
    assert!(
        plan.restart && plan.range == (0..250) && plan.total == total,
        "{plan:?}"
    );
    assert!(!plan.complete());
    // The cameras are drawn whole from the first frame.
    let e = fixture::ESTIMATES[0];
    let [x, y] = camera
        .project([e[0] as f32, e[1] as f32, e[2] as f32], W, H)
        .expect("on screen");
    let c = first.get_pixel(x as u32, y as u32).0;
    let red = render::ESTIMATE_COLOUR;
    assert!(
        (0..3).all(|k| c[k].abs_diff(red[k]) <= 2),
        "estimate is {c:?}"
    );
    let mut n = 1;
    let last = loop {
        let (image, plan) = frames.frame(&camera, &settings, 250);
        n += 1;
        assert!(!plan.restart);
        if plan.complete() {
            assert_eq!(plan.range.end, total);
            break image;
        }
        assert!(n < 10, "never complete");
    };
    // Still frames take STILL_BUDGET_FACTOR budgets.
    let still = 250 * gucr_view::lod::STILL_BUDGET_FACTOR;
    assert_eq!(n, 1 + (total - 250).div_ceil(still) as usize);
    assert!(
        differing(&first, &last) > 100,
        "the first frame held a fraction"
    );
    let one_pass = frames
        .gpu
        .render(&scene, &camera, &settings, W, H)
        .expect("renders");
    assert_eq!(
        differing(&last, &one_pass),
        0,
        "full density is the one-pass frame"
    );
    // A complete frame adds nothing and stays the same.
    let (again, plan) = frames.frame(&camera, &settings, 1000);
    assert!(plan.range.is_empty() && plan.complete());
    assert_eq!(differing(&again, &one_pass), 0);
}

#[test]
fn a_move_or_an_upload_starts_over() {
    let dir = fixture::temp_dir("lod-move");
    let scene = fixture::scene(&dir);
    let settings = RenderSettings::default();
    let mut camera = camera_for(&scene, CameraSpec::Overview, W as f32 / H as f32).expect("camera");
    let mut frames = Frames::new(&scene, &settings);
    let (_, plan) = frames.frame(&camera, &settings, 2000);
    assert!(plan.restart);
    let (_, plan) = frames.frame(&camera, &settings, 2000);
    let total = scene.map_points.positions.len() as u32;
    let still = (2000 * gucr_view::lod::STILL_BUDGET_FACTOR).min(total - 2000);
    assert!(
        !plan.restart && plan.range == (2000..2000 + still),
        "{plan:?}"
    );
    camera.orbit(0.05, 0.0);
    let (_, plan) = frames.frame(&camera, &settings, 2000);
    assert!(plan.restart && plan.range == (0..2000), "{plan:?}");
    frames
        .renderer
        .upload(&frames.gpu.device, &scene, &settings);
    let (_, plan) = frames.frame(&camera, &settings, 2000);
    assert!(plan.restart, "a new upload starts over");
    // The map's subsampling bounds full density; hiding the map draws none.
    let half = RenderSettings {
        map_fraction: 0.5,
        ..settings.clone()
    };
    let (_, plan) = frames.frame(&camera, &half, 100_000);
    assert!(plan.restart && plan.complete());
    assert_eq!(
        plan.total,
        (scene.map_points.positions.len() as u32).div_ceil(2)
    );
    let hidden = RenderSettings {
        show_map_points: false,
        ..settings
    };
    let (_, plan) = frames.frame(&camera, &hidden, 100_000);
    assert_eq!(plan.total, 0);
}
