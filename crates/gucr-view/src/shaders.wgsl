// Points as screen-space round quads (instanced, 6 vertices each) and lines,
// both with a per-vertex key (the query row) hidden past `max_key`. With
// `ring` set (camera markers), dark points get a light ring so that a black
// method shows on the dark background.

struct Uniforms {
    view_proj: mat4x4<f32>,
    viewport: vec2<f32>,
    point_size: f32,
    max_key: f32,
    selected_key: f32,
    selected_scale: f32,
    ring: f32,
    pad1: f32,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct PointOut {
    @builtin(position) position: vec4<f32>,
    @location(0) colour: vec4<f32>,
    @location(1) corner: vec2<f32>,
    @location(2) ring: f32,
};

@vertex
fn vs_point(
    @builtin(vertex_index) vertex_index: u32,
    @location(0) position: vec3<f32>,
    @location(1) colour: vec4<f32>,
    @location(2) key: f32,
) -> PointOut {
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let corner = corners[vertex_index % 6u];
    var out: PointOut;
    out.colour = colour;
    out.corner = corner;
    let luminance = dot(colour.rgb, vec3<f32>(0.2126, 0.7152, 0.0722));
    out.ring = select(0.0, 1.0, u.ring > 0.5 && luminance < 0.15);
    if (key > u.max_key) {
        out.position = vec4<f32>(2.0, 2.0, 2.0, 1.0);
        return out;
    }
    var size = u.point_size;
    if (abs(key - u.selected_key) < 0.5) {
        size = size * u.selected_scale;
    }
    let clip = u.view_proj * vec4<f32>(position, 1.0);
    out.position = clip + vec4<f32>(corner * size / u.viewport * clip.w, 0.0, 0.0);
    return out;
}

@fragment
fn fs_point(in: PointOut) -> @location(0) vec4<f32> {
    let r2 = dot(in.corner, in.corner);
    if (r2 > 1.0) {
        discard;
    }
    if (in.ring > 0.5 && r2 > 0.45) {
        return vec4<f32>(0.85, 0.85, 0.85, 1.0);
    }
    return in.colour;
}

struct LineOut {
    @builtin(position) position: vec4<f32>,
    @location(0) colour: vec4<f32>,
};

@vertex
fn vs_line(
    @location(0) position: vec3<f32>,
    @location(1) colour: vec4<f32>,
    @location(2) key: f32,
) -> LineOut {
    var out: LineOut;
    out.colour = colour;
    if (key > u.max_key) {
        out.position = vec4<f32>(2.0, 2.0, 2.0, 1.0);
    } else {
        out.position = u.view_proj * vec4<f32>(position, 1.0);
    }
    return out;
}

@fragment
fn fs_line(in: LineOut) -> @location(0) vec4<f32> {
    return in.colour;
}
