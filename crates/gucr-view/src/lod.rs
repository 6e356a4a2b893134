//! Interaction independent of the point count: the map cloud is drawn
//! progressively within a frame budget.
//!
//! The cloud is uploaded in a shuffled order, so any prefix of it is a
//! uniform subsample ([`crate::render`]). Each frame draws the next
//! [`LodBudget::points`] of it into an accumulation target that is kept
//! while the view stays the same ([`Progressive`]), then composes that
//! target (colour and depth) under everything else (predicted points,
//! cuboids, trails, cameras), which is cheap and drawn whole every frame.
//! While the camera moves every frame starts over, so a frame costs about
//! the budget whatever the map holds; once it stops, the following frames
//! add points until the cloud is at full density, and the image is then
//! exactly the one-pass render. The budget adapts to the measured frame
//! time, so the same code suits a software rasteriser (llvmpipe draws about
//! a million points per second at 1280x720) and a GPU.

use std::ops::Range;

use crate::render::{BACKGROUND, DEPTH_FORMAT, RenderSettings, SceneRenderer};
use crate::view_camera::ViewCamera;

/// The default frame budget, milliseconds (30 frames/s).
pub const FRAME_BUDGET_MS: f32 = 33.0;

/// The fewest points a frame draws (the first frame after a move shows at
/// least this much of the map).
pub const MIN_POINTS_PER_FRAME: u32 = 2_000;

/// Once the view is still, frames may take this many budgets: the cloud
/// fills in sooner, and the first frame of the next move waits at most that
/// long.
pub const STILL_BUDGET_FACTOR: u32 = 4;

/// How many map points fit in a frame: the rate measured from recent frames
/// times the budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LodBudget {
    /// Target frame time, milliseconds.
    pub budget_ms: f32,
    /// Estimated points drawn per millisecond (frame overheads included,
    /// so the estimate errs on the cheap side).
    points_per_ms: f32,
}

impl Default for LodBudget {
    fn default() -> Self {
        Self::new(FRAME_BUDGET_MS)
    }
}

impl LodBudget {
    /// A budget of `budget_ms` per frame, starting from a guess of 2,000
    /// points per millisecond (a slow software rasteriser).
    pub fn new(budget_ms: f32) -> Self {
        Self {
            budget_ms: if budget_ms.is_finite() && budget_ms > 0.0 {
                budget_ms
            } else {
                FRAME_BUDGET_MS
            },
            points_per_ms: 2_000.0,
        }
    }

    /// The points the next frame may draw.
    pub fn points(&self) -> u32 {
        let n = f64::from(self.points_per_ms) * f64::from(self.budget_ms);
        (n.min(f64::from(u32::MAX)) as u32).max(MIN_POINTS_PER_FRAME)
    }

    /// Feeds a frame that drew `points` map points in `frame_ms`. Frames
    /// that drew few points say little about the rate and are ignored.
    pub fn observe(&mut self, points: u32, frame_ms: f32) {
        if points < MIN_POINTS_PER_FRAME / 2 || !(frame_ms.is_finite() && frame_ms > 0.0) {
            return;
        }
        let rate = points as f32 / frame_ms.max(0.5);
        // Down quickly (a frame too slow is felt), up gently.
        let w = if rate < self.points_per_ms { 0.6 } else { 0.3 };
        self.points_per_ms = (1.0 - w) * self.points_per_ms + w * rate;
    }

    /// The current estimate, points per millisecond.
    pub fn points_per_ms(&self) -> f32 {
        self.points_per_ms
    }
}

/// What changes the accumulated image: a new one starts when any differs.
#[derive(Debug, Clone, PartialEq)]
struct ViewKey {
    view_proj: [f32; 16],
    size: [u32; 2],
    point_size: f32,
    show: bool,
    total: u32,
    generation: u64,
}

/// This frame's share of the map.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FramePlan {
    /// Whether the accumulation starts over (the view changed).
    pub restart: bool,
    /// The map points (of the shuffled order) this frame adds.
    pub range: Range<u32>,
    /// The map points at full density.
    pub total: u32,
}

impl FramePlan {
    /// Whether the cloud is at full density after this frame.
    pub fn complete(&self) -> bool {
        self.range.end >= self.total
    }
}

/// The accumulation target of the map cloud and the pass that composes it
/// under the rest of the scene.
pub struct Progressive {
    colour_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    bind: wgpu::BindGroup,
    pipeline: wgpu::RenderPipeline,
    /// Width and height, pixels.
    pub size: [u32; 2],
    key: Option<ViewKey>,
    drawn: u32,
}

impl Progressive {
    /// An accumulation target of `size` composing into targets of `format`
    /// (with a [`DEPTH_FORMAT`] depth attachment).
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat, size: [u32; 2]) -> Self {
        let size = [size[0].max(1), size[1].max(1)];
        let extent = wgpu::Extent3d {
            width: size[0],
            height: size[1],
            depth_or_array_layers: 1,
        };
        let texture = |label: &str, format: wgpu::TextureFormat| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: extent,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING,
                view_formats: &[],
            })
        };
        let colour = texture("gucr-view accumulated colour", crate::render::COLOUR_FORMAT);
        let depth = texture("gucr-view accumulated depth", DEPTH_FORMAT);
        let colour_view = colour.create_view(&wgpu::TextureViewDescriptor::default());
        let depth_view = depth.create_view(&wgpu::TextureViewDescriptor::default());
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("gucr-view composite"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Depth,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("gucr-view composite"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&colour_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&depth_view),
                },
            ],
        });
        let pipeline = composite_pipeline(device, format, &layout);
        Self {
            colour_view,
            depth_view,
            bind,
            pipeline,
            size,
            key: None,
            drawn: 0,
        }
    }

    /// Plans this frame: start over if the view changed, then add up to
    /// `budget_points` map points (times [`STILL_BUDGET_FACTOR`] when the
    /// view is the last frame's). Call once per frame, then
    /// [`Progressive::record`] with the plan.
    pub fn plan(
        &mut self,
        renderer: &SceneRenderer,
        camera: &ViewCamera,
        settings: &RenderSettings,
        budget_points: u32,
    ) -> FramePlan {
        let aspect = self.size[0] as f32 / self.size[1].max(1) as f32;
        let vp = camera.view_proj(aspect);
        let total = if settings.show_map_points {
            renderer.map_total(settings)
        } else {
            0
        };
        let key = ViewKey {
            view_proj: vp.as_slice().try_into().unwrap_or([0.0; 16]),
            size: self.size,
            point_size: settings.point_size_px,
            show: settings.show_map_points,
            total,
            generation: renderer.generation(),
        };
        let restart = self.key.as_ref() != Some(&key);
        if restart {
            self.key = Some(key);
            self.drawn = 0;
        }
        let start = self.drawn;
        let budget = if restart {
            budget_points
        } else {
            budget_points.saturating_mul(STILL_BUDGET_FACTOR)
        };
        let end = start.saturating_add(budget.max(1)).min(total);
        self.drawn = end;
        FramePlan {
            restart,
            range: start..end,
            total,
        }
    }

    /// Map points accumulated so far, and at full density.
    pub fn progress(&self) -> (u32, u32) {
        (self.drawn, self.key.as_ref().map_or(0, |k| k.total))
    }

    /// Records the frame: the planned map points into the accumulation
    /// target, then a pass into `colour`/`depth` (cleared) that composes it
    /// and draws everything else. The renderer's uniforms must be prepared
    /// for this camera and size.
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        renderer: &SceneRenderer,
        settings: &RenderSettings,
        plan: &FramePlan,
        colour: &wgpu::TextureView,
        depth: &wgpu::TextureView,
    ) {
        let bg = BACKGROUND.map(|c| f64::from(c) / 255.0);
        let clear = wgpu::Color {
            r: bg[0],
            g: bg[1],
            b: bg[2],
            a: 1.0,
        };
        {
            let (colour_load, depth_load) = if plan.restart {
                (wgpu::LoadOp::Clear(clear), wgpu::LoadOp::Clear(1.0))
            } else {
                (wgpu::LoadOp::Load, wgpu::LoadOp::Load)
            };
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("gucr-view accumulate"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.colour_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: colour_load,
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: depth_load,
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            renderer.draw_map(&mut pass, plan.range.clone());
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("gucr-view compose"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: colour,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(clear),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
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
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind, &[]);
        pass.draw(0..3, 0..1);
        renderer.draw_overlays(&mut pass, settings);
    }
}

/// The pass that copies the accumulated colour and depth into the frame.
fn composite_pipeline(
    device: &wgpu::Device,
    format: wgpu::TextureFormat,
    layout: &wgpu::BindGroupLayout,
) -> wgpu::RenderPipeline {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("gucr-view composite"),
        source: wgpu::ShaderSource::Wgsl(include_str!("composite.wgsl").into()),
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("gucr-view composite"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("gucr-view composite"),
        layout: Some(&pipeline_layout),
        vertex: wgpu::VertexState {
            module: &shader,
            entry_point: Some("vs_full"),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            buffers: &[],
        },
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Always),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        }),
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module: &shader,
            entry_point: Some("fs_composite"),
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_follows_the_measured_rate() {
        let mut b = LodBudget::new(33.0);
        let first = b.points();
        assert_eq!(first, 66_000);
        assert!(MIN_POINTS_PER_FRAME < first);
        // A renderer twice as fast as guessed (4,000 points per ms): the
        // budget grows to what fits in 33 ms.
        for _ in 0..30 {
            let p = b.points();
            b.observe(p, p as f32 / 4_000.0);
        }
        assert!(
            b.points() > 125_000 && b.points() <= 132_000,
            "{}",
            b.points()
        );
        // A slow frame: it shrinks at once.
        b.observe(b.points(), 330.0);
        assert!(b.points() < 70_000, "{}", b.points());
        // Nonsense is ignored.
        let before = b.points();
        b.observe(1_000_000, f32::NAN);
        b.observe(1_000_000, 0.0);
        b.observe(10, 100.0);
        assert_eq!(b.points(), before);
        assert_eq!(LodBudget::new(-1.0).budget_ms, FRAME_BUDGET_MS);
    }
}
