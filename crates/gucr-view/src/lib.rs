//! gucr-view: the viewer of gucr maps and localisation results.
//!
//! - [`scene`]: what is shown, loaded from a `.gmap`, a `gucr localise --out`
//!   folder and datasets ([`Scene::load`]).
//! - [`render`]: a custom wgpu point/line renderer (points as instanced
//!   screen-space quads, lines, level of detail by drawing a prefix of a
//!   shuffled buffer), used off-screen ([`HeadlessGpu`]) and in egui.
//! - [`view_camera`]: orbit/pan/zoom and top-down orthographic views.
//! - [`app`]: the eframe desktop app (3D view through an egui_wgpu paint
//!   callback, query list, panorama, sequence slider, layers, legend).
//! - [`screenshot`]: `gucr view --screenshot`, no display needed.
//! - `web` (wasm32 only): the same app in a browser through WebGL2, loading
//!   a map, results and the scene JSON (database trail, ground truth,
//!   panorama URLs) by URL, or a map and results by file picker;
//!   `web/index.html` is its page and `scripts/build-web.sh` builds it into
//!   `target/web/`.
//! - [`serve`]: `gucr view --serve`, a small HTTP server of the web build,
//!   the data and the scene JSON derived from the datasets on 127.0.0.1.
#![warn(missing_docs)]

pub mod app;
pub mod error;
pub mod lod;
pub mod render;
pub mod scene;
#[cfg(not(target_arch = "wasm32"))]
pub mod serve;
pub mod view_camera;
#[cfg(target_arch = "wasm32")]
pub mod web;

use std::path::Path;
use std::str::FromStr;

pub use app::ViewerApp;
#[cfg(not(target_arch = "wasm32"))]
pub use app::run_native;
pub use error::ViewError;
pub use render::{HeadlessGpu, RenderSettings, SceneRenderer};
pub use scene::{LoadOptions, Method, QueryRow, ResultFiles, Scene};
pub use view_camera::ViewCamera;

/// Where the screenshot camera looks from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraSpec {
    /// Top-down orthographic over the whole map (as the paper's city maps).
    Top,
    /// Perspective from the south-west, above.
    Overview,
    /// Perspective from behind and above query `N` (a row of the query list:
    /// the index in the first results' `poses.jsonl`), behind the first
    /// method's estimate; every method's camera of it is highlighted.
    Query(usize),
}

impl FromStr for CameraSpec {
    type Err = ViewError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "top" => Ok(Self::Top),
            "overview" => Ok(Self::Overview),
            _ => s
                .strip_prefix("query:")
                .and_then(|n| n.parse().ok())
                .map(Self::Query)
                .ok_or_else(|| {
                    ViewError::Argument(format!(
                        "camera {s:?}: expected top, overview or query:N (N: the index of a query in poses.jsonl)"
                    ))
                }),
        }
    }
}

/// The camera for a spec, for an image of `aspect` = width / height.
pub fn camera_for(scene: &Scene, spec: CameraSpec, aspect: f32) -> Result<ViewCamera, ViewError> {
    match spec {
        CameraSpec::Top => Ok(ViewCamera::top_down(&scene.bounds, aspect)),
        CameraSpec::Overview => Ok(ViewCamera::overview(&scene.bounds)),
        CameraSpec::Query(n) => {
            let row = scene.rows.get(n).ok_or_else(|| {
                ViewError::Argument(format!(
                    "camera query:{n}: the results have {} queries (0..{})",
                    scene.rows.len(),
                    scene.rows.len().saturating_sub(1)
                ))
            })?;
            // Every method's camera of the row is highlighted.
            let pose = scene.row_pose(n).ok_or_else(|| {
                ViewError::Argument(format!(
                    "camera query:{n}: query {} has neither an estimate nor a ground truth",
                    row.name
                ))
            })?;
            Ok(ViewCamera::behind(&pose, 40.0))
        }
    }
}

/// What [`screenshot`] did.
#[derive(Debug, Clone)]
pub struct ScreenshotReport {
    /// The adapter that rendered it.
    pub adapter: String,
    /// Counts uploaded.
    pub points: usize,
    /// Fraction of pixels that are not the background.
    pub coverage: f64,
    /// Non-fatal loading problems.
    pub warnings: Vec<String>,
}

/// Renders `scene` off-screen and writes a PNG of `width` x `height`.
pub fn screenshot(
    scene: &Scene,
    spec: CameraSpec,
    settings: &RenderSettings,
    width: u32,
    height: u32,
    out: &Path,
) -> Result<ScreenshotReport, ViewError> {
    let camera = camera_for(scene, spec, width as f32 / height.max(1) as f32)?;
    let mut settings = settings.clone();
    if let CameraSpec::Query(n) = spec {
        settings.selected = Some(n);
    }
    let gpu = HeadlessGpu::new()?;
    let image = gpu.render(scene, &camera, &settings, width, height)?;
    let coverage = coverage(&image);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| ViewError::Image {
            path: out.to_path_buf(),
            message: e.to_string(),
        })?;
    }
    image
        .save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| ViewError::Image {
            path: out.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(ScreenshotReport {
        adapter: gpu.adapter,
        points: scene.map_points.positions.len() + scene.predicted_len(),
        coverage,
        warnings: scene.warnings.clone(),
    })
}

/// Fraction of pixels that differ from the background.
pub fn coverage(image: &image::RgbaImage) -> f64 {
    let bg = render::BACKGROUND;
    let n = image.pixels().filter(|p| p.0[..3] != bg[..3]).count();
    n as f64 / (image.width() as f64 * image.height() as f64).max(1.0)
}
