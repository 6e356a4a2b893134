//! The desktop app (eframe, wgpu backend): the 3D view is drawn by
//! [`SceneRenderer`] into an off-screen target inside an egui_wgpu paint
//! callback, then copied into egui's pass; a side panel holds the layers, the
//! legend, the sequence slider and the sortable query list; the selected
//! query shows its panorama with its predicted labels overlaid.

use egui::{Color32, RichText, Sense, Vec2};
use egui_wgpu::CallbackTrait;
use gucr_core::Camera;
use gucr_core::dataset::RgbImage;
use gucr_core::nalgebra::Vector3;

use crate::error::ViewError;
use crate::lod::{FRAME_BUDGET_MS, LodBudget, Progressive};
use crate::render::{
    self, MapColouring, OffscreenTarget, PredictedColouring, RenderSettings, SceneRenderer,
};
use crate::scene::{LoadOptions, QueryView, Scene, label_colour};
use crate::view_camera::ViewCamera;

/// Columns the query list sorts by; a method's columns carry its index in
/// [`Scene::methods`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SortKey {
    /// Order of the rows (the first results' `poses.jsonl`).
    Index,
    /// Frame name.
    Name,
    /// A method's position error.
    PositionError(usize),
    /// A method's rotation error.
    RotationError(usize),
    /// A method's inlier count.
    Inliers(usize),
}

impl SortKey {
    /// The value row `row` sorts by (a method without a query of the row
    /// sorts last).
    pub fn value(self, scene: &Scene, row: usize) -> f64 {
        let of =
            |m: usize, f: &dyn Fn(&QueryView) -> f64| scene.entry(row, m).map_or(f64::INFINITY, f);
        match self {
            Self::Index | Self::Name => row as f64,
            Self::PositionError(m) => of(m, &|q| {
                q.position_error_m.filter(|_| q.ok).unwrap_or(f64::INFINITY)
            }),
            Self::RotationError(m) => of(m, &|q| {
                q.rotation_error_deg
                    .filter(|_| q.ok)
                    .unwrap_or(f64::INFINITY)
            }),
            Self::Inliers(m) => of(m, &|q| q.num_inliers.map_or(-1.0, |n| n as f64)),
        }
    }
}

/// The rows of `scene` in the order of `key` (descending if asked).
pub fn sorted_rows(scene: &Scene, key: SortKey, descending: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scene.rows.len()).collect();
    if key == SortKey::Name {
        order.sort_by(|&a, &b| scene.rows[a].name.cmp(&scene.rows[b].name));
    } else {
        order.sort_by(|&a, &b| key.value(scene, a).total_cmp(&key.value(scene, b)));
    }
    if descending {
        order.reverse();
    }
    order
}

/// The GPU side, kept in egui_wgpu's callback resources.
struct ViewGpu {
    renderer: SceneRenderer,
    target: Option<OffscreenTarget>,
    /// The map cloud accumulated within the frame budget (crate::lod).
    progressive: Option<Progressive>,
    /// Whether the backend can compose the accumulated depth: not on GL
    /// (WebGL2), whose shaders cannot load depth textures. There, a moving
    /// view draws the budget's prefix of the cloud and a still one all of it.
    progressive_ok: bool,
    lod: LodBudget,
    /// Map points the last frame drew, and whether the cloud is complete.
    last_points: u32,
    complete: bool,
    blit_pipeline: wgpu::RenderPipeline,
    blit_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    blit_bind: Option<wgpu::BindGroup>,
}

impl ViewGpu {
    fn new(
        device: &wgpu::Device,
        target_format: wgpu::TextureFormat,
        progressive_ok: bool,
    ) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("gucr-view blit"),
            source: wgpu::ShaderSource::Wgsl(include_str!("blit.wgsl").into()),
        });
        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("gucr-view blit"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("gucr-view blit"),
            bind_group_layouts: &[Some(&blit_layout)],
            immediate_size: 0,
        });
        let blit_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("gucr-view blit"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_blit"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_blit"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: target_format,
                    blend: Some(wgpu::BlendState::REPLACE),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("gucr-view blit"),
            ..Default::default()
        });
        Self {
            renderer: SceneRenderer::new(device, render::COLOUR_FORMAT),
            target: None,
            progressive: None,
            progressive_ok,
            lod: LodBudget::default(),
            last_points: 0,
            complete: true,
            blit_pipeline,
            blit_layout,
            sampler,
            blit_bind: None,
        }
    }
}

/// One frame of the 3D view.
struct SceneCallback {
    camera: ViewCamera,
    settings: RenderSettings,
    size_px: [u32; 2],
    /// How long the previous frame took, milliseconds (feeds the budget).
    last_frame_ms: f32,
    budget_ms: f32,
    /// Whether the view moved this frame (the fallback without composition).
    moving: bool,
}

impl CallbackTrait for SceneCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(gpu) = resources.get_mut::<ViewGpu>() else {
            return Vec::new();
        };
        if gpu.target.as_ref().is_none_or(|t| t.size != self.size_px) {
            let target = OffscreenTarget::new(device, self.size_px);
            gpu.blit_bind = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("gucr-view blit"),
                layout: &gpu.blit_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&target.colour_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::Sampler(&gpu.sampler),
                    },
                ],
            }));
            if gpu.progressive_ok {
                gpu.progressive =
                    Some(Progressive::new(device, render::COLOUR_FORMAT, target.size));
            }
            gpu.target = Some(target);
        }
        gpu.lod.budget_ms = self.budget_ms;
        gpu.lod.observe(gpu.last_points, self.last_frame_ms);
        if !gpu.progressive_ok
            && let Some(target) = &gpu.target
        {
            // One pass: the budget's prefix while moving, all when still.
            let mut settings = self.settings.clone();
            let total = gpu.renderer.map_total(&settings);
            let drawn = if self.moving {
                total.min(gpu.lod.points())
            } else {
                total
            };
            if total > 0 {
                settings.map_fraction *= drawn as f32 / total as f32;
            }
            gpu.renderer
                .prepare(queue, &self.camera, &settings, target.size);
            target.record(encoder, &gpu.renderer, &settings);
            // A still frame is followed by idle time until the next input,
            // which the next frame's duration would include: no sample.
            gpu.last_points = if self.moving { drawn } else { 0 };
            gpu.complete = true;
            return Vec::new();
        }
        if let (Some(target), Some(progressive)) = (&gpu.target, &mut gpu.progressive) {
            let plan = progressive.plan(
                &gpu.renderer,
                &self.camera,
                &self.settings,
                gpu.lod.points(),
            );
            gpu.renderer
                .prepare(queue, &self.camera, &self.settings, target.size);
            progressive.record(
                encoder,
                &gpu.renderer,
                &self.settings,
                &plan,
                &target.colour_view,
                &target.depth_view,
            );
            // The frame that completes the cloud is the last one repainted
            // at once; the next follows idle time, so it gives no sample.
            gpu.last_points = if plan.complete() {
                0
            } else {
                plan.range.end - plan.range.start
            };
            gpu.complete = plan.complete();
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        if let Some(gpu) = resources.get::<ViewGpu>()
            && let Some(bind) = &gpu.blit_bind
        {
            pass.set_pipeline(&gpu.blit_pipeline);
            pass.set_bind_group(0, bind, &[]);
            pass.draw(0..3, 0..1);
        }
    }
}

/// The viewer app state.
// Independent UI switches (play, top-down, overlay, GPU ready): an enum would not fit.
#[allow(clippy::struct_excessive_bools)]
pub struct ViewerApp {
    options: LoadOptions,
    scene: Option<Scene>,
    load_error: Option<String>,
    /// What is drawn.
    pub settings: RenderSettings,
    /// The 3D view's camera.
    pub camera: ViewCamera,
    needs_upload: bool,
    gpu_ready: bool,
    sort: SortKey,
    sort_descending: bool,
    play: bool,
    play_clock: f64,
    panorama: Option<(usize, bool, egui::TextureHandle)>,
    panorama_error: Option<String>,
    /// A fetched panorama (web): its URL and image, or why it failed.
    fetched: Option<(String, Result<RgbImage, String>)>,
    /// The URL of the selected query's panorama while it is not fetched.
    wanted: Option<String>,
    overlay_labels: bool,
    /// The method whose predicted labels overlay the panorama.
    overlay_method: usize,
    /// Opens or closes the Plots section at the next frame.
    plots_open: Option<bool>,
    /// The frame budget of the map cloud, milliseconds (crate::lod).
    frame_budget_ms: f32,
    /// Map points drawn and at full density in the last frame.
    lod_progress: Option<(u32, u32)>,
    top_down: bool,
    /// Whether the scene came from files on disk (the Reload button).
    reloadable: bool,
}

impl ViewerApp {
    /// Loads the scene (an error is shown in the window) and sets up the GPU side.
    pub fn new(cc: &eframe::CreationContext<'_>, options: LoadOptions) -> Self {
        let (scene, load_error) = match Scene::load(&options) {
            Ok(s) => (Some(s), None),
            Err(e) => (None, Some(e.to_string())),
        };
        Self::with_scene(cc, options, scene, load_error)
    }

    /// An app for an already loaded scene (or a load error to show).
    pub fn with_scene(
        cc: &eframe::CreationContext<'_>,
        options: LoadOptions,
        scene: Option<Scene>,
        load_error: Option<String>,
    ) -> Self {
        let gpu_ready = if let Some(rs) = &cc.wgpu_render_state {
            rs.renderer.write().callback_resources.insert(ViewGpu::new(
                &rs.device,
                rs.target_format,
                rs.adapter.get_info().backend != wgpu::Backend::Gl,
            ));
            true
        } else {
            false
        };
        let camera = scene
            .as_ref()
            .map_or(ViewCamera::overview(&crate::scene::Bounds::empty()), |s| {
                ViewCamera::overview(&s.bounds)
            });
        Self {
            options,
            scene,
            load_error,
            settings: RenderSettings::default(),
            camera,
            needs_upload: true,
            gpu_ready,
            sort: SortKey::Index,
            sort_descending: false,
            play: false,
            play_clock: 0.0,
            panorama: None,
            panorama_error: None,
            fetched: None,
            wanted: None,
            overlay_labels: true,
            overlay_method: 0,
            plots_open: None,
            frame_budget_ms: FRAME_BUDGET_MS,
            lod_progress: None,
            top_down: false,
            reloadable: true,
        }
    }

    /// The loaded scene.
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }

    /// The load error shown in the window, if any.
    pub fn load_error(&self) -> Option<&str> {
        self.load_error.as_deref()
    }

    /// Selects a query (a row of the list: every method's camera of it is
    /// highlighted) and flies the camera behind its ground truth, else the
    /// first method's estimate.
    pub fn select(&mut self, row: usize) {
        self.settings.selected = Some(row);
        if let Some(pose) = self.scene.as_ref().and_then(|s| s.row_pose(row)) {
            self.camera = ViewCamera::behind(&pose, 40.0);
            self.top_down = false;
        }
    }

    /// Sorts the query list by `key` (as a click on its column does twice
    /// for descending).
    pub fn sort_by(&mut self, key: SortKey, descending: bool) {
        self.sort = key;
        self.sort_descending = descending;
    }

    /// Opens (or closes) the Plots section of the side panel: the paper's
    /// curves of every method.
    pub fn show_plots(&mut self, open: bool) {
        self.plots_open = Some(open);
    }

    /// The query list's rows in their shown order.
    pub fn shown_rows(&self) -> Vec<usize> {
        self.scene.as_ref().map_or_else(Vec::new, |s| {
            sorted_rows(s, self.sort, self.sort_descending)
        })
    }

    /// Switches between the orbit and the top-down view.
    pub fn set_top_down(&mut self, top_down: bool, aspect: f32) {
        self.top_down = top_down;
        if let Some(s) = &self.scene {
            self.camera = if top_down {
                ViewCamera::top_down(&s.bounds, aspect)
            } else {
                ViewCamera::overview(&s.bounds)
            };
        }
    }

    /// Replaces the scene with one loaded elsewhere (the web build fetches
    /// its files after the app starts), or shows `Err`'s message. Such a
    /// scene has no files to reload, so the Reload button goes.
    pub fn set_scene(&mut self, scene: Result<Scene, String>) {
        self.reloadable = false;
        self.replace_scene(scene);
    }

    /// The URL of the selected query's panorama when the scene has panorama
    /// URLs (the web build) and it is not fetched yet: the page fetches it
    /// and hands it to [`ViewerApp::provide_panorama`].
    pub fn wanted_panorama(&self) -> Option<&str> {
        self.wanted.as_deref()
    }

    /// Whether the details panel shows a panorama.
    pub fn panorama_shown(&self) -> bool {
        self.panorama.is_some()
    }

    /// A fetched panorama: the bytes of `url` (PNG or JPEG), or why the
    /// fetch failed (shown in the details panel).
    pub fn provide_panorama(&mut self, url: &str, bytes: Result<&[u8], String>) {
        let image = bytes.and_then(|b| decode_panorama(url, b));
        self.fetched = Some((url.to_owned(), image));
        if self.wanted.as_deref() == Some(url) {
            self.wanted = None;
        }
        self.panorama = None;
    }

    fn reload(&mut self) {
        let loaded = Scene::load(&self.options).map_err(|e| e.to_string());
        self.replace_scene(loaded);
    }

    fn replace_scene(&mut self, scene: Result<Scene, String>) {
        match scene {
            Ok(s) => {
                self.camera = ViewCamera::overview(&s.bounds);
                self.scene = Some(s);
                self.load_error = None;
            }
            Err(e) => {
                self.scene = None;
                self.load_error = Some(e);
            }
        }
        self.panorama = None;
        self.fetched = None;
        self.wanted = None;
        self.settings.selected = None;
        self.settings.last_query = None;
        self.settings.methods_shown.clear();
        self.overlay_method = 0;
        self.needs_upload = true;
    }

    /// Map points accumulated and at full density in the last frame
    /// (`None` before the first frame or without wgpu).
    fn lod_progress(frame: &eframe::Frame) -> Option<(u32, u32)> {
        let rs = frame.wgpu_render_state()?;
        let renderer = rs.renderer.read();
        let gpu = renderer.callback_resources.get::<ViewGpu>()?;
        gpu.progressive.as_ref().map(Progressive::progress)
    }

    fn upload_if_needed(&mut self, frame: &eframe::Frame) {
        if !self.needs_upload {
            return;
        }
        if let (Some(rs), Some(scene)) = (frame.wgpu_render_state(), &self.scene) {
            let mut renderer = rs.renderer.write();
            if let Some(gpu) = renderer.callback_resources.get_mut::<ViewGpu>() {
                gpu.renderer.upload(&rs.device, scene, &self.settings);
                self.needs_upload = false;
            }
        }
    }

    #[allow(
        clippy::too_many_lines,
        reason = "immediate-mode UI: the panel's widgets top to bottom, as the user sees them"
    )]
    fn side_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("gucr view");
        if self.reloadable && ui.button("Reload").clicked() {
            self.reload();
        }
        let Some(scene) = &self.scene else {
            return;
        };
        ui.label(format!("map {}", scene.map_path.display()));
        ui.label(format!(
            "{} map points, {} cuboids, {} database frames, {} queries, {} predicted points",
            scene.map_points.positions.len(),
            scene.cuboids.len(),
            scene.database.len(),
            scene.rows.len(),
            scene.predicted_len()
        ));
        for w in &scene.warnings {
            ui.colored_label(Color32::from_rgb(230, 180, 60), w);
        }
        let n_queries = scene.rows.len();
        ui.separator();
        egui::CollapsingHeader::new("Layers")
            .default_open(true)
            .show(ui, |ui| {
                let s = &mut self.settings;
                ui.checkbox(&mut s.show_map_points, "map points");
                ui.checkbox(&mut s.show_cuboids, "cuboids");
                ui.checkbox(&mut s.show_database, "database trail (yellow)");
                ui.checkbox(&mut s.show_truth, "ground truth (green)");
                ui.checkbox(&mut s.show_estimates, "estimates (a colour per method)");
                ui.checkbox(&mut s.show_links, "estimate to truth lines");
                ui.checkbox(&mut s.show_predicted, "predicted points");
                ui.add(egui::Slider::new(&mut s.point_size_px, 1.0..=8.0).text("point size"));
                ui.add(egui::Slider::new(&mut s.marker_size_px, 3.0..=20.0).text("camera size"));
                let before = (s.map_colouring, s.predicted_colouring);
                egui::ComboBox::from_label("map colours")
                    .selected_text(match s.map_colouring {
                        MapColouring::Label => "by label",
                        MapColouring::Rgb => "RGB",
                    })
                    .show_ui(ui, |ui| {
                        ui.selectable_value(&mut s.map_colouring, MapColouring::Label, "by label");
                        ui.selectable_value(&mut s.map_colouring, MapColouring::Rgb, "RGB");
                    });
                egui::ComboBox::from_label("predicted colours")
                    .selected_text(match s.predicted_colouring {
                        PredictedColouring::Label => "by label",
                        PredictedColouring::LabelAndError => "label, red > 0.5 m",
                    })
                    .show_ui(ui, |ui| {
                        ui.selectable_value(
                            &mut s.predicted_colouring,
                            PredictedColouring::Label,
                            "by label",
                        );
                        ui.selectable_value(
                            &mut s.predicted_colouring,
                            PredictedColouring::LabelAndError,
                            "label, red > 0.5 m",
                        );
                    });
                if before != (s.map_colouring, s.predicted_colouring) {
                    self.needs_upload = true;
                }
                ui.add(egui::Slider::new(&mut s.map_fraction, 0.01..=1.0).text("map subsampling"));
                ui.add(
                    egui::Slider::new(&mut s.predicted_fraction, 0.01..=1.0)
                        .text("predicted subsampling"),
                );
                ui.add(
                    egui::Slider::new(&mut self.frame_budget_ms, 8.0..=250.0)
                        .text("frame budget ms")
                        .logarithmic(true),
                )
                .on_hover_text(
                    "while the view moves, each frame draws the part of the map cloud that fits \
                     in this time; once it stops, the cloud fills in to full density",
                );
            });
        if !scene.methods.is_empty() {
            egui::CollapsingHeader::new("Methods")
                .default_open(true)
                .show(ui, |ui| {
                    let n = scene.methods.len();
                    let shown = &mut self.settings.methods_shown;
                    shown.resize(n, true);
                    for (m, method) in scene.methods.iter().enumerate() {
                        ui.horizontal(|ui| {
                            swatch(ui, method.colour);
                            ui.checkbox(&mut shown[m], &method.label)
                                .on_hover_text(method.source.display().to_string());
                            let medians = method.median_errors().map_or(String::new(), |(p, r)| {
                                format!(", median {} m / {} °", fmt_error(p), fmt_error(r))
                            });
                            ui.label(format!(
                                "{} of {} localised{medians}",
                                method.localised(),
                                method.queries.len()
                            ));
                        });
                    }
                });
        }
        if !scene.methods.is_empty() {
            let mut header = egui::CollapsingHeader::new("Plots").default_open(false);
            if let Some(open) = self.plots_open.take() {
                header = header.open(Some(open));
            }
            header.show(ui, |ui| plots(ui, scene));
        }
        if n_queries > 0 {
            egui::CollapsingHeader::new("Sequence")
                .default_open(true)
                .show(ui, |ui| {
                    let mut all = self.settings.last_query.is_none();
                    ui.horizontal(|ui| {
                        if ui.checkbox(&mut all, "all queries").changed() {
                            self.settings.last_query = if all { None } else { Some(0) };
                        }
                        let label = if self.play { "pause" } else { "play" };
                        if ui.button(label).clicked() {
                            self.play = !self.play;
                            if self.play && self.settings.last_query.is_none() {
                                self.settings.last_query = Some(0);
                            }
                        }
                    });
                    if let Some(k) = &mut self.settings.last_query {
                        ui.add(egui::Slider::new(k, 0..=n_queries - 1).text("up to query"));
                    }
                });
        }
        egui::CollapsingHeader::new("Legend")
            .default_open(true)
            .show(ui, |ui| {
                let swatch = |ui: &mut egui::Ui, c: [u8; 3], text: &str| {
                    ui.horizontal(|ui| {
                        swatch(ui, c);
                        ui.label(text);
                    });
                };
                let rgb = |c: [u8; 4]| [c[0], c[1], c[2]];
                swatch(ui, rgb(render::DATABASE_COLOUR), "database trajectory");
                swatch(ui, rgb(render::TRUTH_COLOUR), "ground-truth camera");
                let n_methods = scene.methods.len();
                for method in &scene.methods {
                    swatch(
                        ui,
                        method.colour,
                        &format!(
                            "{}: estimated camera; predicted point > 0.5 m off",
                            method.label
                        ),
                    );
                    if n_methods > 1 {
                        let c = render::link_colour(method.colour, n_methods);
                        swatch(ui, rgb(c), &format!("{}: estimate to truth", method.label));
                    }
                }
                if n_methods <= 1 {
                    swatch(ui, rgb(render::LINK_COLOUR), "estimate to truth");
                }
                swatch(ui, rgb(render::CUBOID_COLOUR), "cuboid");
                let mut instances = 0;
                for l in &scene.labels.labels {
                    if l.is_instance {
                        instances += 1;
                    } else {
                        swatch(ui, label_colour(&scene.labels, l.id), &l.name);
                    }
                }
                if instances > 0 {
                    let first = scene
                        .labels
                        .labels
                        .iter()
                        .find(|l| l.is_instance)
                        .map_or(0, |l| l.id);
                    swatch(
                        ui,
                        label_colour(&scene.labels, first),
                        &format!("{instances} instances: one blue-to-magenta hue each"),
                    );
                }
            });
        if n_queries > 0 {
            ui.separator();
            self.query_list(ui);
        }
    }

    fn query_list(&mut self, ui: &mut egui::Ui) {
        let Some(scene) = &self.scene else { return };
        let order = sorted_rows(scene, self.sort, self.sort_descending);
        let n_methods = scene.methods.len();
        let mut clicked_sort = None;
        let mut clicked_row = None;
        let header = |ui: &mut egui::Ui, title: &str, k: SortKey, clicked: &mut Option<SortKey>| {
            let arrow = match (self.sort == k, self.sort_descending) {
                (true, false) => " ^",
                (true, true) => " v",
                _ => "",
            };
            if ui.button(format!("{title}{arrow}")).clicked() {
                *clicked = Some(k);
            }
        };
        egui::ScrollArea::both()
            .id_salt("queries")
            .max_height(280.0)
            .show(ui, |ui| {
                egui::Grid::new("query grid")
                    .striped(true)
                    .num_columns(2 + 3 * n_methods.max(1))
                    .show(ui, |ui| {
                        if n_methods > 1 {
                            // A row naming each method above its columns.
                            ui.label("");
                            ui.label("");
                            for method in &scene.methods {
                                let c = method.colour;
                                ui.colored_label(
                                    Color32::from_rgb(c[0].max(90), c[1].max(90), c[2].max(90)),
                                    &method.label,
                                );
                                ui.label("");
                                ui.label("");
                            }
                            ui.end_row();
                        }
                        header(ui, "#", SortKey::Index, &mut clicked_sort);
                        header(ui, "name", SortKey::Name, &mut clicked_sort);
                        for m in 0..n_methods {
                            header(ui, "pos m", SortKey::PositionError(m), &mut clicked_sort);
                            header(ui, "rot °", SortKey::RotationError(m), &mut clicked_sort);
                            header(ui, "inliers", SortKey::Inliers(m), &mut clicked_sort);
                        }
                        ui.end_row();
                        for &r in &order {
                            let row = &scene.rows[r];
                            let selected = self.settings.selected == Some(r);
                            if ui.selectable_label(selected, r.to_string()).clicked() {
                                clicked_row = Some(r);
                            }
                            ui.label(&row.name);
                            for m in 0..n_methods {
                                match scene.entry(r, m) {
                                    None => {
                                        ui.label("·").on_hover_text("no query of this frame");
                                        ui.label("");
                                        ui.label("");
                                    }
                                    Some(q) if !q.ok => {
                                        ui.colored_label(Color32::from_rgb(235, 80, 80), "failed")
                                            .on_hover_text(q.reason.as_deref().unwrap_or("?"));
                                        ui.label("");
                                        ui.label("-");
                                    }
                                    Some(q) => {
                                        ui.label(
                                            q.position_error_m
                                                .map_or("-".into(), |e| format!("{e:.3}")),
                                        );
                                        ui.label(
                                            q.rotation_error_deg
                                                .map_or("-".into(), |e| format!("{e:.3}")),
                                        );
                                        ui.label(
                                            q.num_inliers.map_or("-".into(), |n| n.to_string()),
                                        );
                                    }
                                }
                            }
                            ui.end_row();
                        }
                    });
            });
        if let Some(k) = clicked_sort {
            if self.sort == k {
                self.sort_descending = !self.sort_descending;
            } else {
                self.sort = k;
                self.sort_descending = false;
            }
        }
        if let Some(r) = clicked_row {
            self.select(r);
        }
    }

    #[allow(
        clippy::too_many_lines,
        reason = "immediate-mode UI: the panel's widgets top to bottom, as the user sees them"
    )]
    fn details_panel(&mut self, ui: &mut egui::Ui) {
        let Some(i) = self.settings.selected else {
            return;
        };
        let Some(scene) = &self.scene else { return };
        let Some(row) = scene.rows.get(i) else {
            return;
        };
        ui.strong(format!("query {i} ({})", row.name));
        for (m, method) in scene.methods.iter().enumerate() {
            ui.horizontal(|ui| {
                swatch(ui, method.colour);
                ui.label(&method.label);
                let Some(q) = scene.entry(i, m) else {
                    ui.label("no query of this frame");
                    return;
                };
                ui.label(if q.ok {
                    "ok".to_owned()
                } else {
                    format!("failed: {}", q.reason.as_deref().unwrap_or("?"))
                });
                ui.label(format!(
                    "inliers {}  ratio {}",
                    q.num_inliers.map_or("-".into(), |n| n.to_string()),
                    q.inlier_ratio.map_or("-".into(), |r| format!("{r:.3}"))
                ));
                ui.label(format!(
                    "error {} m, {} °",
                    q.position_error_m.map_or("-".into(), |e| format!("{e:.3}")),
                    q.rotation_error_deg
                        .map_or("-".into(), |e| format!("{e:.3}"))
                ));
                if let Some(quality) = &q.quality {
                    let text: Vec<String> = [
                        ("inlier_ratio", quality.inlier_ratio),
                        ("mean_inlier_error_deg", quality.mean_inlier_error_deg),
                        ("position_sigma_m", quality.position_sigma_m),
                        ("rotation_sigma_deg", quality.rotation_sigma_deg),
                    ]
                    .iter()
                    .filter(|(_, x)| !x.is_nan())
                    .map(|(k, x)| format!("{k} {x:.4}"))
                    .collect();
                    ui.label(format!("quality: {}", text.join(", ")));
                }
            });
        }
        let n_methods = scene.methods.len();
        self.overlay_method = self.overlay_method.min(n_methods.saturating_sub(1));
        let before = self.overlay_method;
        let fly = ui
            .horizontal(|ui| {
                ui.checkbox(&mut self.overlay_labels, "overlay predicted labels");
                if n_methods > 1 {
                    egui::ComboBox::from_label("method")
                        .selected_text(scene.methods[self.overlay_method].label.as_str())
                        .show_ui(ui, |ui| {
                            for (m, method) in scene.methods.iter().enumerate() {
                                ui.selectable_value(&mut self.overlay_method, m, &method.label);
                            }
                        });
                }
                ui.button("fly to").clicked()
            })
            .inner;
        let overlay = self.overlay_labels.then_some(self.overlay_method);
        if before != self.overlay_method
            || self
                .panorama
                .as_ref()
                .is_none_or(|(j, o, _)| *j != i || *o != self.overlay_labels)
        {
            self.panorama = None;
            self.panorama_error = None;
            self.wanted = None;
            let image = if scene.query_dataset.is_some() {
                panorama_image(scene, i, overlay).map_err(|e| e.to_string())
            } else if let (Some(url), Some(camera)) =
                (scene.panorama_urls.get(&row.name), &scene.query_camera)
            {
                match &self.fetched {
                    Some((u, Ok(rgb))) if u == url => {
                        Ok(Some(overlay_panorama(scene, i, camera, rgb, overlay)))
                    }
                    Some((u, Err(e))) if u == url => Err(e.clone()),
                    _ => {
                        self.wanted = Some(url.clone());
                        Ok(None)
                    }
                }
            } else {
                Ok(None)
            };
            match image {
                Ok(Some(image)) => {
                    let tex = ui.ctx().load_texture(
                        format!("panorama {i}"),
                        image,
                        egui::TextureOptions::LINEAR,
                    );
                    self.panorama = Some((i, self.overlay_labels, tex));
                }
                Ok(None) => {}
                Err(e) => self.panorama_error = Some(e),
            }
        }
        if let Some((_, _, tex)) = &self.panorama {
            let size = tex.size_vec2();
            let w = ui.available_width().min(size.x * 2.0);
            ui.add(egui::Image::new((
                tex.id(),
                Vec2::new(w, w * size.y / size.x),
            )));
        } else if let Some(e) = &self.panorama_error {
            ui.colored_label(Color32::from_rgb(235, 80, 80), e);
        } else if let Some(url) = &self.wanted {
            ui.label(format!("fetching the panorama {url} ..."));
        } else {
            ui.label("no panorama: pass the query dataset with --gt D");
        }
        if fly {
            self.select(i);
        }
    }

    fn view_3d(&mut self, ui: &mut egui::Ui) {
        let rect = ui.available_rect_before_wrap();
        let response = ui.allocate_rect(rect, Sense::click_and_drag());
        let mut moving = false;
        let delta = response.drag_delta();
        if response.dragged() && delta != Vec2::ZERO {
            moving = true;
            let pan = response.dragged_by(egui::PointerButton::Secondary)
                || response.dragged_by(egui::PointerButton::Middle)
                || ui.input(|i| i.modifiers.shift)
                || matches!(self.camera, ViewCamera::TopDown { .. });
            if pan {
                self.camera.pan(delta.x, delta.y, rect.height());
            } else {
                self.camera.orbit(-delta.x * 0.008, delta.y * 0.008);
            }
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                moving = true;
                self.camera.zoom((-scroll * 0.002).exp());
            }
        }
        let ppp = ui.ctx().pixels_per_point();
        let size_px = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let settings = self.settings.clone();
        let last_frame_ms = ui.input(|i| i.unstable_dt) * 1000.0;
        if self.gpu_ready {
            ui.painter().add(egui_wgpu::Callback::new_paint_callback(
                rect,
                SceneCallback {
                    camera: self.camera,
                    settings,
                    size_px,
                    last_frame_ms,
                    budget_ms: self.frame_budget_ms,
                    moving,
                },
            ));
        } else {
            ui.painter().text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "no wgpu render state: run with the wgpu renderer",
                egui::FontId::proportional(16.0),
                Color32::LIGHT_RED,
            );
        }
        let mut top = self.top_down;
        let progress = self.lod_progress;
        let toggled = egui::Area::new(egui::Id::unique("gucr-view buttons"))
            .fixed_pos(rect.left_top() + Vec2::splat(8.0))
            .show(ui.ctx(), |ui| {
                ui.horizontal(|ui| {
                    let t = ui.checkbox(&mut top, "top-down").changed();
                    let reset = ui.button("reset view").clicked();
                    if let Some((drawn, total)) = progress.filter(|(d, t)| d < t) {
                        ui.label(format!("map points {drawn} of {total} ..."));
                    }
                    t || reset
                })
                .inner
            })
            .inner;
        if toggled {
            self.set_top_down(top, rect.width() / rect.height().max(1.0));
        }
    }
}

impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        self.upload_if_needed(frame);
        // Until the map cloud is at full density, keep drawing frames.
        self.lod_progress = Self::lod_progress(frame);
        if self
            .lod_progress
            .is_some_and(|(drawn, total)| drawn < total)
        {
            ui.ctx().request_repaint();
        }
        if self.play
            && let (Some(k), Some(scene)) = (self.settings.last_query, &self.scene)
        {
            let now = ui.input(|i| i.time);
            if now - self.play_clock > 0.05 {
                self.play_clock = now;
                if k + 1 < scene.rows.len() {
                    self.settings.last_query = Some(k + 1);
                } else {
                    self.play = false;
                }
            }
            ui.ctx().request_repaint();
        }
        egui::Panel::left("side")
            .default_size(380.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical()
                    .id_salt("side scroll")
                    .show(ui, |ui| self.side_panel(ui));
            });
        if self.settings.selected.is_some() {
            egui::Panel::bottom("details")
                .default_size(260.0)
                .show(ui, |ui| self.details_panel(ui));
        }
        egui::CentralPanel::no_frame().show(ui, |ui| {
            if let Some(e) = &self.load_error {
                ui.add_space(20.0);
                ui.colored_label(Color32::from_rgb(235, 80, 80), RichText::new(e).size(16.0));
                ui.label(if self.reloadable {
                    "fix the file and press Reload, or restart with other arguments"
                } else {
                    "open other files (the file pickers above), or another ?map=...&results=... URL"
                });
            } else {
                self.view_3d(ui);
            }
        });
    }
}

/// The panorama of row `index` from the query dataset (`None` without one),
/// with the predicted points of method `overlay` (if any) projected through
/// its estimate, coloured by label.
pub fn panorama_image(
    scene: &Scene,
    index: usize,
    overlay: Option<usize>,
) -> Result<Option<egui::ColorImage>, ViewError> {
    let (Some(dataset), Some(row)) = (&scene.query_dataset, scene.rows.get(index)) else {
        return Ok(None);
    };
    let Some(frame) = dataset.index_of(&row.name) else {
        return Ok(None);
    };
    let rgb = dataset
        .load_rgb(frame)
        .map_err(|source| ViewError::Dataset {
            path: dataset.rgb_path(frame),
            source,
        })?;
    Ok(Some(overlay_panorama(
        scene,
        index,
        dataset.camera(),
        &rgb,
        overlay,
    )))
}

/// The paper's curves of every method, as `gucr plot` draws them: the
/// percentage of pixels within a distance (Figure 4a) and the sorted
/// position and rotation errors (4c, 4d; log scale, failures left off the
/// end and counted in the legend).
fn plots(ui: &mut egui::Ui, scene: &Scene) {
    let colour = |c: [u8; 3]| {
        // Black lines on the dark panel: a light grey instead.
        if c.iter().all(|&v| v < 40) {
            Color32::from_gray(215)
        } else {
            Color32::from_rgb(c[0], c[1], c[2])
        }
    };
    let small = |id: &str, x: &str, y: &str| {
        egui_plot::Plot::new(id.to_owned())
            .height(170.0)
            .legend(egui_plot::Legend::default())
            .x_axis_label(x.to_owned())
            .y_axis_label(y.to_owned())
            .allow_scroll(false)
    };
    let mut missing = Vec::new();
    small("pixels within", "distance, m", "% of pixels within")
        .include_x(0.0)
        .include_x(5.0)
        .include_y(0.0)
        .include_y(100.0)
        .show(ui, |plot| {
            for m in &scene.methods {
                match &m.pixel_curve {
                    Some(curve) => {
                        let points: Vec<[f64; 2]> = std::iter::once([0.0, 0.0])
                            .chain(curve.iter().map(|&(d, p)| [d, p]))
                            .collect();
                        plot.line(
                            egui_plot::Line::new(m.label.clone(), points).color(colour(m.colour)),
                        );
                    }
                    None => missing.push(m.label.clone()),
                }
            }
        });
    if !missing.is_empty() {
        ui.label(format!(
            "no per-pixel distances in {}: run gucr localise with --gt again",
            missing.join(", ")
        ));
    }
    for (rotation, id, y) in [
        (false, "sorted position errors", "position error, m"),
        (true, "sorted rotation errors", "rotation error, °"),
    ] {
        let log_label = |mark: egui_plot::GridMark, _: &std::ops::RangeInclusive<f64>| {
            let v = 10f64.powf(mark.value);
            if v >= 1.0 {
                format!("{v:.0}")
            } else {
                format!("{v:.2}")
            }
        };
        small(id, "query, sorted by error", y)
            .y_axis_formatter(log_label)
            .show(ui, |plot| {
                for m in &scene.methods {
                    let sorted = m.sorted_errors(rotation);
                    if sorted.n == 0 {
                        continue;
                    }
                    let points: Vec<[f64; 2]> = sorted
                        .points
                        .iter()
                        .map(|&(rank, e)| [rank, e.max(1e-3).log10()])
                        .collect();
                    let name = if sorted.n_failed > 0 {
                        format!("{} ({} of {} failed)", m.label, sorted.n_failed, sorted.n)
                    } else {
                        m.label.clone()
                    };
                    plot.line(egui_plot::Line::new(name, points).color(colour(m.colour)));
                }
            });
    }
}

/// A small filled square of colour `c`.
fn swatch(ui: &mut egui::Ui, c: [u8; 3]) {
    let (r, _) = ui.allocate_exact_size(Vec2::splat(12.0), Sense::hover());
    ui.painter()
        .rect_filled(r, 2.0, Color32::from_rgb(c[0], c[1], c[2]));
    if c.iter().all(|&v| v < 40) {
        ui.painter().rect_stroke(
            r,
            2.0,
            egui::Stroke::new(1.0, Color32::from_gray(200)),
            egui::StrokeKind::Inside,
        );
    }
}

/// An error for the methods' summary (infinite: a failure).
fn fmt_error(e: f64) -> String {
    if e.is_finite() {
        format!("{e:.3}")
    } else {
        "failed".into()
    }
}

/// Decodes a fetched panorama (PNG or JPEG bytes of `url`, for messages).
pub fn decode_panorama(url: &str, bytes: &[u8]) -> Result<RgbImage, String> {
    let img = image::load_from_memory(bytes)
        .map_err(|e| format!("the panorama {url} is not a PNG or JPEG image: {e}"))?
        .to_rgb8();
    let (width, height) = img.dimensions();
    if width == 0 || height == 0 {
        return Err(format!("the panorama {url} is empty"));
    }
    Ok(RgbImage {
        width,
        height,
        data: img
            .as_raw()
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
    })
}

/// Row `index`'s panorama `rgb` (of `camera`, or a scaled-down copy of
/// it), with the predicted points of method `overlay` (if any) projected
/// through that method's estimate, coloured by label.
pub fn overlay_panorama(
    scene: &Scene,
    index: usize,
    camera: &Camera,
    rgb: &RgbImage,
    overlay: Option<usize>,
) -> egui::ColorImage {
    let (w, h) = (rgb.width as usize, rgb.height as usize);
    let mut bytes: Vec<u8> = rgb.data.iter().flatten().copied().collect();
    if let Some(m) = overlay
        && let Some(p) = scene
            .methods
            .get(m)
            .and_then(|method| method.predicted.as_ref())
        && let Some(q) = scene.entry(index, m)
        && let Some(pose) = &q.estimate
        && index + 1 < p.offsets.len()
    {
        // The image may be a thumbnail of the camera's size.
        let sx = w as f64 / f64::from(camera.width().max(1));
        let sy = h as f64 / f64::from(camera.height().max(1));
        for k in p.offsets[index]..p.offsets[index + 1] {
            let x = Vector3::from(p.positions[k].map(f64::from));
            let Some(px) = camera.pixel_from_bearing(pose.transform_point(&x)) else {
                continue;
            };
            let (c, r) = ((px.x * sx).floor(), (px.y * sy).floor());
            if !(c >= 0.0 && r >= 0.0) || c as usize >= w || r as usize >= h {
                continue;
            }
            let o = (r as usize * w + c as usize) * 3;
            let l = label_colour(&scene.labels, p.labels[k]);
            for ch in 0..3 {
                bytes[o + ch] = ((u16::from(bytes[o + ch]) + u16::from(l[ch]) * 3) / 4) as u8;
            }
        }
    }
    egui::ColorImage::from_rgb([w, h], &bytes)
}

/// Opens the desktop window (needs a display).
#[cfg(not(target_arch = "wasm32"))]
pub fn run_native(options: LoadOptions) -> Result<(), ViewError> {
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 900.0])
            .with_title("gucr view"),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    let options = std::sync::Arc::new(options);
    eframe::run_native(
        "gucr view",
        native,
        Box::new(move |cc| Ok(Box::new(ViewerApp::new(cc, (*options).clone())))),
    )
    .map_err(|e| ViewError::Render(format!("cannot open the window: {e}")))
}
