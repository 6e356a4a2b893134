//! The point/line renderer: a custom wgpu pipeline, used off-screen (render to
//! a texture, read back RGBA) and inside egui (see [`crate::app`]).
//!
//! Points are instanced screen-space round quads (a fixed size in pixels);
//! lines are line lists. Every vertex carries a key (the query index, or -1)
//! so the sequence slider hides later queries on the GPU without re-upload.
//! Level of detail: the map cloud is uploaded in a shuffled order (seeded), so
//! drawing a prefix of it is a uniform subsample, in buffers of at most
//! [`MAP_CHUNK_POINTS`] points (bounded uploads, within WebGL2's limits);
//! the app draws it progressively within a frame budget ([`crate::lod`]).

use bytemuck::{Pod, Zeroable};
use gucr_core::nalgebra::Vector3;
use wgpu::util::DeviceExt;

use crate::error::ViewError;
use crate::scene::{Scene, label_colour};
use crate::view_camera::ViewCamera;

/// The colour format of the off-screen frame (bytes as written to PNG).
pub const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// The depth format.
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Ground truth poses.
pub const TRUTH_COLOUR: [u8; 4] = [40, 220, 60, 255];
/// Estimated poses (of the first method; see [`crate::scene::METHOD_COLOURS`]).
pub const ESTIMATE_COLOUR: [u8; 4] = [235, 30, 30, 255];
/// The database trajectory.
pub const DATABASE_COLOUR: [u8; 4] = [250, 220, 30, 255];
/// Predicted points further than the error threshold from the truth.
pub const BAD_POINT_COLOUR: [u8; 4] = [235, 30, 30, 255];
/// Lines from each estimate to its ground truth (of a single method; with
/// several, each method's lines are a light shade of its colour, see
/// [`link_colour`]).
pub const LINK_COLOUR: [u8; 4] = [255, 255, 255, 255];

/// The estimate-to-truth lines of method `m` of `n`: white for one method,
/// else its colour halfway to white.
pub fn link_colour(colour: [u8; 3], n_methods: usize) -> [u8; 4] {
    if n_methods <= 1 {
        return LINK_COLOUR;
    }
    let c = colour.map(|v| u16::midpoint(u16::from(v), 255) as u8);
    [c[0], c[1], c[2], 255]
}
/// Cuboid wireframes.
pub const CUBOID_COLOUR: [u8; 4] = [120, 200, 255, 255];
/// The background.
pub const BACKGROUND: [u8; 4] = [18, 20, 26, 255];

/// How map points are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapColouring {
    /// By label (see [`label_colour`]).
    Label,
    /// By the map's RGB.
    Rgb,
}

/// How predicted points are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PredictedColouring {
    /// By predicted label.
    Label,
    /// By predicted label, red where the error exceeds the threshold.
    LabelAndError,
}

/// What to draw and how; changing a field marked *(upload)* needs
/// [`SceneRenderer::upload`] again, the rest apply at the next frame.
// One independent switch per layer, as the UI's checkboxes.
#[allow(clippy::struct_excessive_bools)]
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSettings {
    /// Point diameter, pixels.
    pub point_size_px: f32,
    /// Camera marker diameter, pixels.
    pub marker_size_px: f32,
    /// Draw the map's point cloud.
    pub show_map_points: bool,
    /// Draw the map's cuboids.
    pub show_cuboids: bool,
    /// Draw the database trail.
    pub show_database: bool,
    /// Draw the ground-truth cameras.
    pub show_truth: bool,
    /// Draw the estimated cameras.
    pub show_estimates: bool,
    /// Draw estimate-to-truth lines.
    pub show_links: bool,
    /// Draw the cumulative predicted cloud.
    pub show_predicted: bool,
    /// *(upload)* Colouring of the map cloud.
    pub map_colouring: MapColouring,
    /// *(upload)* Colouring of the predicted cloud.
    pub predicted_colouring: PredictedColouring,
    /// *(upload)* The error threshold of [`PredictedColouring::LabelAndError`], metres.
    pub error_threshold_m: f32,
    /// Fraction of the map cloud drawn (level of detail), in (0, 1].
    pub map_fraction: f32,
    /// Fraction of the predicted cloud drawn, in (0, 1].
    pub predicted_fraction: f32,
    /// Show queries `0..=last_query` only (the sequence slider); `None`: all.
    pub last_query: Option<usize>,
    /// The highlighted query (a row of [`Scene::rows`]).
    pub selected: Option<usize>,
    /// Per method (in [`Scene::methods`] order), whether it is drawn; a
    /// method past the end is drawn.
    pub methods_shown: Vec<bool>,
}

impl RenderSettings {
    /// Whether method `m` is drawn.
    pub fn method_shown(&self, m: usize) -> bool {
        self.methods_shown.get(m).copied().unwrap_or(true)
    }
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            point_size_px: 2.0,
            marker_size_px: 9.0,
            show_map_points: true,
            show_cuboids: true,
            show_database: true,
            show_truth: true,
            show_estimates: true,
            show_links: true,
            show_predicted: true,
            map_colouring: MapColouring::Label,
            predicted_colouring: PredictedColouring::LabelAndError,
            error_threshold_m: 0.5,
            map_fraction: 1.0,
            predicted_fraction: 1.0,
            last_query: None,
            selected: None,
            methods_shown: Vec::new(),
        }
    }
}

/// The most map points in one vertex buffer (40 MiB): uploads stay bounded
/// and within every backend's buffer limit however large the map.
pub const MAP_CHUNK_POINTS: usize = 1 << 21;

/// One vertex (or point instance): 20 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    colour: [u8; 4],
    key: f32,
}

const VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 3] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Unorm8x4, 2 => Float32];

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    view_proj: [f32; 16],
    viewport: [f32; 2],
    point_size: f32,
    max_key: f32,
    selected_key: f32,
    selected_scale: f32,
    pad: [f32; 2],
}

/// One drawable buffer with its own uniforms.
struct Layer {
    buffer: Option<wgpu::Buffer>,
    count: u32,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

impl Layer {
    fn new(device: &wgpu::Device, layout: &wgpu::BindGroupLayout, label: &str) -> Self {
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniforms.as_entire_binding(),
            }],
        });
        Self {
            buffer: None,
            count: 0,
            uniforms,
            bind_group,
        }
    }

    fn set(&mut self, device: &wgpu::Device, vertices: &[Vertex]) {
        self.count = vertices.len() as u32;
        self.buffer = (!vertices.is_empty()).then(|| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("gucr-view vertices"),
                contents: bytemuck::cast_slice(vertices),
                usage: wgpu::BufferUsages::VERTEX,
            })
        });
    }
}

/// Counts of what was uploaded (for the UI and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UploadStats {
    /// Map points.
    pub map_points: usize,
    /// Predicted points.
    pub predicted_points: usize,
    /// Line vertices (trails, links, cuboid edges).
    pub line_vertices: usize,
    /// Camera markers.
    pub markers: usize,
}

/// GPU state for drawing one scene: pipelines and buffers.
pub struct SceneRenderer {
    points_depth: wgpu::RenderPipeline,
    points_overlay: wgpu::RenderPipeline,
    lines_depth: wgpu::RenderPipeline,
    lines_overlay: wgpu::RenderPipeline,
    map_points: Layer,
    predicted: Layer,
    cuboid_lines: Layer,
    overlay_lines: Layer,
    markers: Layer,
    database_markers_layer: Layer,
    /// The map cloud's vertex buffers, [`MAP_CHUNK_POINTS`] each (the last
    /// fewer); `map_points` holds their uniforms and total count.
    map_chunks: Vec<wgpu::Buffer>,
    /// Bumped by every upload (a progressive frame restarts on it).
    generation: u64,
    database_line_vertices: u32,
    database_markers: u32,
    truth_markers: u32,
    /// Per method, its ranges in the shared buffers.
    methods: Vec<MethodRanges>,
    stats: UploadStats,
}

/// Where one method's vertices are in the shared buffers (for its toggle).
#[derive(Debug, Clone, Default)]
struct MethodRanges {
    /// Its predicted points in `predicted`.
    predicted: std::ops::Range<u32>,
    /// Its points of rows `0..r` are the first `row_offsets[r]` of `predicted`.
    row_offsets: Vec<usize>,
    /// Its estimate-to-truth lines in `overlay_lines`.
    links: std::ops::Range<u32>,
    /// Its estimate markers in `markers`.
    estimates: std::ops::Range<u32>,
}

impl SceneRenderer {
    /// Pipelines for colour targets of `format` (depth: [`DEPTH_FORMAT`]).
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Self {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("gucr-view shaders"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shaders.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("gucr-view uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("gucr-view"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let make = |vs: &str, fs: &str, step: wgpu::VertexStepMode, topology, depth: bool| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(vs),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(vs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    buffers: &[Some(wgpu::VertexBufferLayout {
                        array_stride: size_of::<Vertex>() as u64,
                        step_mode: step,
                        attributes: &VERTEX_ATTRIBUTES,
                    })],
                },
                primitive: wgpu::PrimitiveState {
                    topology,
                    ..wgpu::PrimitiveState::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(depth),
                    depth_compare: Some(if depth {
                        wgpu::CompareFunction::LessEqual
                    } else {
                        wgpu::CompareFunction::Always
                    }),
                    stencil: wgpu::StencilState::default(),
                    bias: wgpu::DepthBiasState::default(),
                }),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: Some(wgpu::BlendState::REPLACE),
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        use wgpu::PrimitiveTopology::{LineList, TriangleList};
        use wgpu::VertexStepMode::{Instance, Vertex as PerVertex};
        Self {
            points_depth: make("vs_point", "fs_point", Instance, TriangleList, true),
            points_overlay: make("vs_point", "fs_point", Instance, TriangleList, false),
            lines_depth: make("vs_line", "fs_line", PerVertex, LineList, true),
            lines_overlay: make("vs_line", "fs_line", PerVertex, LineList, false),
            map_points: Layer::new(device, &layout, "map points"),
            predicted: Layer::new(device, &layout, "predicted points"),
            cuboid_lines: Layer::new(device, &layout, "cuboid lines"),
            overlay_lines: Layer::new(device, &layout, "overlay lines"),
            markers: Layer::new(device, &layout, "markers"),
            database_markers_layer: Layer::new(device, &layout, "database markers"),
            map_chunks: Vec::new(),
            generation: 0,
            database_line_vertices: 0,
            database_markers: 0,
            truth_markers: 0,
            methods: Vec::new(),
            stats: UploadStats::default(),
        }
    }

    /// What the last upload holds.
    pub fn stats(&self) -> UploadStats {
        self.stats
    }

    /// Builds the vertex buffers of a scene (again after an *(upload)* setting changed).
    #[allow(
        clippy::too_many_lines,
        reason = "one buffer per layer of the scene (points, trails, lines, cuboids), built and uploaded in sequence"
    )]
    pub fn upload(&mut self, device: &wgpu::Device, scene: &Scene, settings: &RenderSettings) {
        // Map cloud, shuffled once (seeded) so that a prefix is a uniform
        // subsample, uploaded a bounded chunk at a time.
        let mp = &scene.map_points;
        let order = shuffled(mp.positions.len(), 0x9e37_79b9_7f4a_7c15);
        self.map_chunks.clear();
        let mut chunk = Vec::with_capacity(order.len().min(MAP_CHUNK_POINTS));
        for part in order.chunks(MAP_CHUNK_POINTS) {
            chunk.clear();
            chunk.extend(part.iter().map(|&i| {
                let rgb = match settings.map_colouring {
                    MapColouring::Label => label_colour(&scene.labels, mp.labels[i]),
                    MapColouring::Rgb => mp.rgb[i],
                };
                Vertex {
                    position: mp.positions[i],
                    colour: [rgb[0], rgb[1], rgb[2], 255],
                    key: -1.0,
                }
            }));
            self.map_chunks.push(
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("gucr-view map points"),
                    contents: bytemuck::cast_slice(&chunk),
                    usage: wgpu::BufferUsages::VERTEX,
                }),
            );
        }
        self.map_points.count = order.len() as u32;
        self.generation += 1;

        // Predicted clouds, one method after the other, each in row order (a
        // prefix is the first rows); each row's block is drawn in full,
        // subsampling by a stride.
        let mut predicted = Vec::new();
        self.methods = vec![MethodRanges::default(); scene.methods.len()];
        for (m, method) in scene.methods.iter().enumerate() {
            let start = predicted.len() as u32;
            if let Some(p) = &method.predicted {
                predicted.reserve(p.len());
                for i in 0..p.len() {
                    let rgb = if settings.predicted_colouring == PredictedColouring::LabelAndError
                        && p.error_m[i] > settings.error_threshold_m
                    {
                        method.colour
                    } else {
                        label_colour(&scene.labels, p.labels[i])
                    };
                    predicted.push(Vertex {
                        position: p.positions[i],
                        colour: [rgb[0], rgb[1], rgb[2], 255],
                        key: p.query[i] as f32,
                    });
                }
                self.methods[m].row_offsets.clone_from(&p.offsets);
            }
            self.methods[m].predicted = start..predicted.len() as u32;
        }
        self.predicted.set(device, &predicted);

        // Cuboid wireframes: 12 edges each.
        const EDGES: [(usize, usize); 12] = [
            (0, 1),
            (1, 3),
            (3, 2),
            (2, 0),
            (4, 5),
            (5, 7),
            (7, 6),
            (6, 4),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ];
        let mut cuboid_lines = Vec::with_capacity(scene.cuboids.len() * 24);
        for c in &scene.cuboids {
            let corners = c.corners();
            for (a, b) in EDGES {
                for k in [a, b] {
                    cuboid_lines.push(vertex(&corners[k], CUBOID_COLOUR, -1.0));
                }
            }
        }
        self.cuboid_lines.set(device, &cuboid_lines);

        // Overlay lines: the database trail, then estimate-to-truth links.
        let mut lines = Vec::new();
        for w in scene.database.windows(2) {
            lines.push(Vertex {
                position: w[0],
                colour: DATABASE_COLOUR,
                key: -1.0,
            });
            lines.push(Vertex {
                position: w[1],
                colour: DATABASE_COLOUR,
                key: -1.0,
            });
        }
        self.database_line_vertices = lines.len() as u32;
        let n_methods = scene.methods.len();
        for (m, method) in scene.methods.iter().enumerate() {
            let start = lines.len() as u32;
            let colour = link_colour(method.colour, n_methods);
            for (q, &row) in method.queries.iter().zip(&method.rows) {
                if let (Some(e), Some(t)) = (&q.estimate, &q.truth) {
                    lines.push(vertex(&e.centre_in_world(), colour, row as f32));
                    lines.push(vertex(&t.centre_in_world(), colour, row as f32));
                }
            }
            self.methods[m].links = start..lines.len() as u32;
        }
        self.overlay_lines.set(device, &lines);

        // Markers: database (smaller, their own layer), truth, then each
        // method's estimates on top (the first method last, so on top).
        let database_markers: Vec<Vertex> = scene
            .database
            .iter()
            .map(|&p| Vertex {
                position: p,
                colour: DATABASE_COLOUR,
                key: -1.0,
            })
            .collect();
        self.database_markers = database_markers.len() as u32;
        self.database_markers_layer.set(device, &database_markers);
        let mut markers = Vec::new();
        for (r, row) in scene.rows.iter().enumerate() {
            if let Some(t) = &row.truth {
                markers.push(vertex(&t.centre_in_world(), TRUTH_COLOUR, r as f32));
            }
        }
        self.truth_markers = markers.len() as u32;
        for (m, method) in scene.methods.iter().enumerate().rev() {
            let start = markers.len() as u32;
            let c = method.colour;
            for (q, &row) in method.queries.iter().zip(&method.rows) {
                if let Some(e) = q.estimate.as_ref().filter(|_| q.ok) {
                    markers.push(vertex(
                        &e.centre_in_world(),
                        [c[0], c[1], c[2], 255],
                        row as f32,
                    ));
                }
            }
            self.methods[m].estimates = start..markers.len() as u32;
        }
        self.markers.set(device, &markers);
        self.stats = UploadStats {
            map_points: order.len(),
            predicted_points: predicted.len(),
            line_vertices: cuboid_lines.len() + lines.len(),
            markers: markers.len() + database_markers.len(),
        };
    }

    /// Writes this frame's uniforms; call before [`SceneRenderer::draw`].
    pub fn prepare(
        &self,
        queue: &wgpu::Queue,
        camera: &ViewCamera,
        settings: &RenderSettings,
        size_px: [u32; 2],
    ) {
        let aspect = size_px[0] as f32 / size_px[1].max(1) as f32;
        let vp = camera.view_proj(aspect);
        let max_key = settings.last_query.map_or(f32::MAX, |k| k as f32 + 0.5);
        let selected_key = settings.selected.map_or(-1e9, |k| k as f32);
        let u = |size: f32, scale: f32| Uniforms {
            view_proj: vp.as_slice().try_into().unwrap_or([0.0; 16]),
            viewport: [size_px[0] as f32, size_px[1].max(1) as f32],
            point_size: size,
            max_key,
            selected_key,
            selected_scale: scale,
            pad: [0.0; 2],
        };
        let write = |layer: &Layer, value: Uniforms| {
            queue.write_buffer(&layer.uniforms, 0, bytemuck::bytes_of(&value));
        };
        write(&self.map_points, u(settings.point_size_px, 1.0));
        write(&self.predicted, u(settings.point_size_px, 2.0));
        write(&self.cuboid_lines, u(1.0, 1.0));
        write(&self.overlay_lines, u(1.0, 1.0));
        // Camera markers ring dark colours (a black method) in light grey.
        write(
            &self.markers,
            Uniforms {
                pad: [1.0, 0.0],
                ..u(settings.marker_size_px, 1.8)
            },
        );
        write(
            &self.database_markers_layer,
            u((settings.marker_size_px * 0.45).max(2.0), 1.0),
        );
    }

    /// Records the draws into a render pass (with a [`DEPTH_FORMAT`]
    /// attachment): the map cloud at the density of `settings`, then the rest.
    pub fn draw(&self, pass: &mut wgpu::RenderPass<'_>, settings: &RenderSettings) {
        if settings.show_map_points {
            self.draw_map(pass, 0..self.map_total(settings));
        }
        self.draw_overlays(pass, settings);
    }

    /// The map points `settings` asks for: a prefix of the shuffled cloud.
    pub fn map_total(&self, settings: &RenderSettings) -> u32 {
        fraction_of(self.map_points.count, settings.map_fraction)
    }

    /// How many uploads this renderer has seen.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Draws map points `range` (of the shuffled order), chunk by chunk.
    pub fn draw_map(&self, pass: &mut wgpu::RenderPass<'_>, range: std::ops::Range<u32>) {
        if range.start >= range.end {
            return;
        }
        pass.set_pipeline(&self.points_depth);
        pass.set_bind_group(0, &self.map_points.bind_group, &[]);
        let per = MAP_CHUNK_POINTS as u32;
        for (k, buffer) in self.map_chunks.iter().enumerate() {
            let base = k as u32 * per;
            let (start, end) = (range.start.max(base), range.end.min(base + per));
            if start < end {
                pass.set_vertex_buffer(0, buffer.slice(..));
                pass.draw(0..6, start - base..end - base);
            }
        }
    }

    /// Draws everything but the map cloud: predicted points, cuboids,
    /// trails, lines and cameras.
    pub fn draw_overlays(&self, pass: &mut wgpu::RenderPass<'_>, settings: &RenderSettings) {
        let draw_points =
            |pass: &mut wgpu::RenderPass<'_>, layer: &Layer, range: std::ops::Range<u32>| {
                if let Some(buffer) = &layer.buffer
                    && range.start < range.end
                {
                    pass.set_bind_group(0, &layer.bind_group, &[]);
                    pass.set_vertex_buffer(0, buffer.slice(..));
                    pass.draw(0..6, range);
                }
            };
        let draw_lines =
            |pass: &mut wgpu::RenderPass<'_>, layer: &Layer, range: std::ops::Range<u32>| {
                if let Some(buffer) = &layer.buffer
                    && range.start < range.end
                {
                    pass.set_bind_group(0, &layer.bind_group, &[]);
                    pass.set_vertex_buffer(0, buffer.slice(..));
                    pass.draw(range, 0..1);
                }
            };
        pass.set_pipeline(&self.points_depth);
        if settings.show_predicted {
            for (m, ranges) in self.methods.iter().enumerate() {
                if !settings.method_shown(m) {
                    continue;
                }
                // Only the rows up to the slider: a prefix of the row-sorted block.
                let len = ranges.predicted.end - ranges.predicted.start;
                let end = match settings.last_query {
                    Some(k) if k + 1 < ranges.row_offsets.len() => ranges.row_offsets[k + 1] as u32,
                    _ => len,
                };
                let n = fraction_of(end.min(len), settings.predicted_fraction);
                let start = ranges.predicted.start;
                draw_points(pass, &self.predicted, start..start + n);
            }
        }
        if settings.show_cuboids {
            pass.set_pipeline(&self.lines_depth);
            draw_lines(pass, &self.cuboid_lines, 0..self.cuboid_lines.count);
        }
        pass.set_pipeline(&self.lines_overlay);
        if settings.show_database {
            draw_lines(pass, &self.overlay_lines, 0..self.database_line_vertices);
        }
        if settings.show_links {
            for (m, ranges) in self.methods.iter().enumerate() {
                if settings.method_shown(m) {
                    draw_lines(pass, &self.overlay_lines, ranges.links.clone());
                }
            }
        }
        pass.set_pipeline(&self.points_overlay);
        let truth = self.truth_markers;
        if settings.show_database {
            let n = self.database_markers;
            draw_points(pass, &self.database_markers_layer, 0..n);
        }
        if settings.show_truth {
            draw_points(pass, &self.markers, 0..truth);
        }
        if settings.show_estimates {
            // The markers hold the last method first: draw in that order.
            for (m, ranges) in self.methods.iter().enumerate().rev() {
                if settings.method_shown(m) {
                    draw_points(pass, &self.markers, ranges.estimates.clone());
                }
            }
        }
    }
}

/// The first `fraction` of `count` (at least one when `count > 0`).
fn fraction_of(count: u32, fraction: f32) -> u32 {
    if count == 0 {
        return 0;
    }
    let f = if fraction.is_finite() {
        fraction.clamp(0.0, 1.0)
    } else {
        1.0
    };
    ((count as f64 * f as f64).ceil() as u32).clamp(1, count)
}

fn vertex(p: &Vector3<f64>, colour: [u8; 4], key: f32) -> Vertex {
    Vertex {
        position: [p.x as f32, p.y as f32, p.z as f32],
        colour,
        key,
    }
}

/// A seeded Fisher-Yates permutation of `0..n` (splitmix64).
fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut state = seed;
    for i in (1..n).rev() {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        let j = (z % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

/// A colour and depth target of one size.
pub struct OffscreenTarget {
    /// The colour texture ([`COLOUR_FORMAT`]).
    pub colour: wgpu::Texture,
    /// Its view.
    pub colour_view: wgpu::TextureView,
    /// The depth view.
    pub depth_view: wgpu::TextureView,
    /// Width and height, pixels.
    pub size: [u32; 2],
}

impl OffscreenTarget {
    /// Textures of `size` (each side at least 1).
    pub fn new(device: &wgpu::Device, size: [u32; 2]) -> Self {
        let size = [size[0].max(1), size[1].max(1)];
        let extent = wgpu::Extent3d {
            width: size[0],
            height: size[1],
            depth_or_array_layers: 1,
        };
        let colour = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("gucr-view colour"),
            size: extent,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: COLOUR_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("gucr-view depth"),
            size: extent,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        Self {
            colour_view: colour.create_view(&wgpu::TextureViewDescriptor::default()),
            depth_view: depth.create_view(&wgpu::TextureViewDescriptor::default()),
            colour,
            size,
        }
    }

    /// Records a pass that clears the target and draws the scene.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        renderer: &SceneRenderer,
        settings: &RenderSettings,
    ) {
        let bg = BACKGROUND.map(|c| f64::from(c) / 255.0);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("gucr-view scene"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.colour_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: bg[0],
                        g: bg[1],
                        b: bg[2],
                        a: 1.0,
                    }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        renderer.draw(&mut pass, settings);
    }
}

/// A device and queue of their own (no window): the off-screen renderer.
pub struct HeadlessGpu {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter's name and backend (for logs).
    pub adapter: String,
}

impl HeadlessGpu {
    /// Any adapter (a software one — lavapipe, llvmpipe — works); `WGPU_BACKEND`
    /// and `WGPU_POWER_PREF` are honoured.
    pub fn new() -> Result<Self, ViewError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::from_env().unwrap_or_default(),
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| ViewError::NoGpu(e.to_string()))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("gucr-view headless"),
            required_limits:
                wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| ViewError::NoGpu(e.to_string()))?;
        Ok(Self {
            device,
            queue,
            adapter: format!("{} ({:?})", info.name, info.backend),
        })
    }

    /// Renders a scene to an RGBA image of `width` x `height`.
    pub fn render(
        &self,
        scene: &Scene,
        camera: &ViewCamera,
        settings: &RenderSettings,
        width: u32,
        height: u32,
    ) -> Result<image::RgbaImage, ViewError> {
        let limit = self.device.limits().max_texture_dimension_2d;
        if width == 0 || height == 0 || width > limit || height > limit {
            return Err(ViewError::Argument(format!(
                "image size {width}x{height} is outside 1..={limit} on this GPU"
            )));
        }
        let mut renderer = SceneRenderer::new(&self.device, COLOUR_FORMAT);
        renderer.upload(&self.device, scene, settings);
        let target = OffscreenTarget::new(&self.device, [width, height]);
        renderer.prepare(&self.queue, camera, settings, target.size);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gucr-view screenshot"),
            });
        target.record(&mut encoder, &renderer, settings);
        read_back(
            &self.device,
            &self.queue,
            encoder,
            &target.colour,
            [width, height],
        )
    }
}

/// Copies a [`COLOUR_FORMAT`] texture into an image (after `encoder`'s work).
pub fn read_back(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    mut encoder: wgpu::CommandEncoder,
    texture: &wgpu::Texture,
    size: [u32; 2],
) -> Result<image::RgbaImage, ViewError> {
    let [width, height] = size;
    let row = width * 4;
    let padded =
        row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("gucr-view read-back"),
        size: u64::from(padded) * u64::from(height),
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    encoder.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded),
                rows_per_image: Some(height),
            },
        },
        wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
    );
    queue.submit([encoder.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| ViewError::Render(e.to_string()))?;
    rx.recv()
        .map_err(|e| ViewError::Render(e.to_string()))?
        .map_err(|e| ViewError::Render(e.to_string()))?;
    let mut pixels = Vec::with_capacity((row * height) as usize);
    {
        let data = buffer
            .slice(..)
            .get_mapped_range()
            .map_err(|e| ViewError::Render(e.to_string()))?;
        for y in 0..height as usize {
            let start = y * padded as usize;
            pixels.extend_from_slice(&data[start..start + row as usize]);
        }
    }
    buffer.unmap();
    image::RgbaImage::from_raw(width, height, pixels)
        .ok_or_else(|| ViewError::Render("read-back size mismatch".into()))
}
