// Composes the accumulated map cloud (colour and depth, see lod.rs) under
// the rest of the scene: a full-viewport triangle that copies both, so that
// what is drawn after it is hidden behind map points as in a one-pass frame.

@group(0) @binding(0) var accumulated_colour: texture_2d<f32>;
@group(0) @binding(1) var accumulated_depth: texture_depth_2d;

@vertex
fn vs_full(@builtin(vertex_index) vertex_index: u32) -> @builtin(position) vec4<f32> {
    let x = f32((vertex_index << 1u) & 2u);
    let y = f32(vertex_index & 2u);
    return vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
}

struct Composed {
    @location(0) colour: vec4<f32>,
    @builtin(frag_depth) depth: f32,
};

@fragment
fn fs_composite(@builtin(position) position: vec4<f32>) -> Composed {
    let xy = vec2<i32>(position.xy);
    var out: Composed;
    out.colour = textureLoad(accumulated_colour, xy, 0);
    out.depth = textureLoad(accumulated_depth, xy, 0);
    return out;
}
