//! Appearance: building styles, procedural textures and shading.
//!
//! Every texture is a pure function of the surface point (world
//! coordinates), so the renderer and the point-cloud sampler give a point the
//! same colour, and a point looks the same from every database and query
//! frame. Shading is view-independent (sun + ambient, Lambertian; the
//! renderer adds sun shadows).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// Linear RGB in `[0, 1]`.
pub type Colour = [f32; 3];

/// The look of one building: a style shared with other buildings plus its
/// own colours, window grid and texture noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BuildingLook {
    /// Index of the shared style it is drawn from.
    pub style: u8,
    /// Wall colour.
    pub facade: Colour,
    /// Colour of the window frames, floor bands and parapet.
    pub trim: Colour,
    /// Glass colour (each window varies around it).
    pub window: Colour,
    /// Roof colour.
    pub roof: Colour,
    /// Storey height, metres (window rows repeat with it).
    pub floor_height_m: f32,
    /// Horizontal window pitch, metres.
    pub window_spacing_m: f32,
    /// Window width as a fraction of the pitch.
    pub window_width_frac: f32,
    /// Window height as a fraction of the storey.
    pub window_height_frac: f32,
    /// Whether the ground floor has large shop windows.
    pub shop_front: bool,
    /// Whether a trim band marks every floor.
    pub floor_bands: bool,
    /// Relative amplitude of the wall texture noise.
    pub noise_amplitude: f32,
    /// Spatial frequency of the wall texture noise, 1/metres.
    pub noise_frequency: f32,
    /// Seed of this building's noise and per-window variation.
    pub seed: u32,
}

struct StyleTemplate {
    facade: Colour,
    trim: Colour,
    window: Colour,
    roof: Colour,
    floor_height_m: f32,
    window_spacing_m: f32,
    window_width_frac: f32,
    window_height_frac: f32,
    floor_bands: bool,
    noise_amplitude: f32,
    noise_frequency: f32,
    hue_spread: f32,
}

/// The shared styles: brick, plaster, glass office, concrete, pastel, stone.
const STYLES: [StyleTemplate; 6] = [
    StyleTemplate {
        facade: [0.55, 0.27, 0.19],
        trim: [0.80, 0.78, 0.72],
        window: [0.20, 0.24, 0.30],
        roof: [0.30, 0.28, 0.28],
        floor_height_m: 3.0,
        window_spacing_m: 2.6,
        window_width_frac: 0.42,
        window_height_frac: 0.55,
        floor_bands: false,
        noise_amplitude: 0.22,
        noise_frequency: 3.0,
        hue_spread: 0.08,
    },
    StyleTemplate {
        facade: [0.86, 0.78, 0.62],
        trim: [0.60, 0.52, 0.42],
        window: [0.22, 0.28, 0.34],
        roof: [0.55, 0.30, 0.22],
        floor_height_m: 3.2,
        window_spacing_m: 3.2,
        window_width_frac: 0.45,
        window_height_frac: 0.5,
        floor_bands: true,
        noise_amplitude: 0.08,
        noise_frequency: 0.8,
        hue_spread: 0.10,
    },
    StyleTemplate {
        facade: [0.42, 0.50, 0.58],
        trim: [0.25, 0.28, 0.32],
        window: [0.30, 0.42, 0.55],
        roof: [0.40, 0.42, 0.44],
        floor_height_m: 3.7,
        window_spacing_m: 1.9,
        window_width_frac: 0.86,
        window_height_frac: 0.72,
        floor_bands: true,
        noise_amplitude: 0.04,
        noise_frequency: 0.5,
        hue_spread: 0.10,
    },
    StyleTemplate {
        facade: [0.63, 0.63, 0.60],
        trim: [0.45, 0.45, 0.44],
        window: [0.18, 0.20, 0.24],
        roof: [0.48, 0.47, 0.45],
        floor_height_m: 2.9,
        window_spacing_m: 3.6,
        window_width_frac: 0.62,
        window_height_frac: 0.45,
        floor_bands: false,
        noise_amplitude: 0.12,
        noise_frequency: 1.5,
        hue_spread: 0.06,
    },
    StyleTemplate {
        facade: [0.80, 0.66, 0.70],
        trim: [0.95, 0.93, 0.90],
        window: [0.22, 0.26, 0.30],
        roof: [0.35, 0.38, 0.45],
        floor_height_m: 3.1,
        window_spacing_m: 2.8,
        window_width_frac: 0.5,
        window_height_frac: 0.55,
        floor_bands: true,
        noise_amplitude: 0.06,
        noise_frequency: 1.0,
        hue_spread: 0.35,
    },
    StyleTemplate {
        facade: [0.36, 0.34, 0.31],
        trim: [0.78, 0.74, 0.64],
        window: [0.16, 0.18, 0.20],
        roof: [0.22, 0.24, 0.22],
        floor_height_m: 3.4,
        window_spacing_m: 2.4,
        window_width_frac: 0.38,
        window_height_frac: 0.62,
        floor_bands: false,
        noise_amplitude: 0.18,
        noise_frequency: 2.2,
        hue_spread: 0.06,
    },
];

/// Number of shared building styles.
pub const STYLE_COUNT: usize = STYLES.len();

fn uniform(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.unit_f64() as f32
}

fn jitter_colour(rng: &mut Rng, c: Colour, spread: f32) -> Colour {
    let brightness = uniform(rng, 0.85, 1.15);
    c.map(|v| (v * brightness * uniform(rng, 1.0 - spread, 1.0 + spread)).clamp(0.02, 0.98))
}

impl BuildingLook {
    /// A building's look drawn from style `style` (`0..STYLE_COUNT`).
    pub fn draw(rng: &mut Rng, style: usize) -> Self {
        let s = &STYLES[style % STYLE_COUNT];
        Self {
            style: (style % STYLE_COUNT) as u8,
            facade: jitter_colour(rng, s.facade, s.hue_spread),
            trim: jitter_colour(rng, s.trim, 0.05),
            window: jitter_colour(rng, s.window, 0.1),
            roof: jitter_colour(rng, s.roof, 0.15),
            floor_height_m: s.floor_height_m * uniform(rng, 0.93, 1.08),
            window_spacing_m: s.window_spacing_m * uniform(rng, 0.82, 1.2),
            window_width_frac: (s.window_width_frac + uniform(rng, -0.08, 0.08)).clamp(0.2, 0.92),
            window_height_frac: (s.window_height_frac + uniform(rng, -0.08, 0.08)).clamp(0.25, 0.8),
            shop_front: rng.unit_f64() < 0.35,
            floor_bands: s.floor_bands != (rng.unit_f64() < 0.2),
            noise_amplitude: s.noise_amplitude * uniform(rng, 0.7, 1.3),
            noise_frequency: s.noise_frequency * uniform(rng, 0.8, 1.25),
            seed: rng.next_u64() as u32,
        }
    }
}

#[inline]
fn hash_u32(mut x: u32) -> u32 {
    // lowbias32 (Chris Wellons).
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// A hash of three integers to `[0, 1)`.
#[inline]
pub(crate) fn hash3(a: i32, b: i32, c: u32) -> f32 {
    let h = hash_u32(a as u32 ^ hash_u32(b as u32 ^ hash_u32(c)));
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Smooth value noise in `[0, 1)` on the plane.
#[inline]
pub(crate) fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (i, j) = (fx as i32, fy as i32);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash3(i, j, seed);
    let b = hash3(i + 1, j, seed);
    let c = hash3(i, j + 1, seed);
    let d = hash3(i + 1, j + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Two octaves of value noise, in `[0, 1)`.
#[inline]
pub(crate) fn fbm(x: f32, y: f32, seed: u32) -> f32 {
    0.65 * value_noise(x, y, seed)
        + 0.35 * value_noise(2.03 * x + 17.0, 2.03 * y - 5.0, seed ^ 0x9e37)
}

#[inline]
fn scale(c: Colour, k: f32) -> Colour {
    c.map(|v| v * k)
}

#[inline]
fn mix(a: Colour, b: Colour, t: f32) -> Colour {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Where a point lies on a wall, for [`wall_albedo`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct WallPoint {
    /// Horizontal distance from the wall's left edge, metres.
    pub u: f32,
    /// Height above ground, metres.
    pub z: f32,
    /// The wall's width, metres.
    pub width: f32,
    /// The top of the box the wall belongs to, metres.
    pub top: f32,
    /// Which wall of which part (varies the window pattern per face).
    pub face: u32,
}

/// The colour of a building wall at a point.
pub(crate) fn wall_albedo(look: &BuildingLook, p: WallPoint) -> Colour {
    let noise = fbm(
        p.u * look.noise_frequency,
        p.z * look.noise_frequency,
        look.seed,
    );
    let grain = value_noise(p.u * 9.0, p.z * 9.0, look.seed ^ 0x51);
    let wall = scale(
        look.facade,
        1.0 + look.noise_amplitude * (noise - 0.5) * 2.0 + 0.05 * (grain - 0.5),
    );
    // Parapet at the top of every box.
    if p.z > p.top - 0.5 {
        return scale(look.trim, 0.9 + 0.1 * grain);
    }
    let floor = (p.z / look.floor_height_m).floor();
    let fv = p.z / look.floor_height_m - floor;
    if look.floor_bands && fv < 0.07 && floor >= 1.0 {
        return scale(look.trim, 0.95 + 0.1 * grain);
    }
    let margin = 0.6f32;
    if p.u < margin || p.u > p.width - margin {
        return wall;
    }
    let usable = p.width - 2.0 * margin;
    let columns = (usable / look.window_spacing_m).floor().max(1.0);
    let pitch = usable / columns;
    let cu = (p.u - margin) / pitch;
    let column = cu.floor();
    let fu = cu - column;
    let window_seed = look.seed ^ p.face.wrapping_mul(0x2545_f491);
    if floor < 1.0 && look.shop_front {
        // Shop front: wide windows low on the ground floor, a sign band above.
        if fv > 0.78 && fv < 0.92 {
            return scale(look.trim, 0.8);
        }
        if (0.08..0.92).contains(&fu) && (0.05..0.72).contains(&fv) {
            let v = hash3(column as i32, -1, window_seed);
            return scale(look.window, 0.8 + 0.6 * v);
        }
        return wall;
    }
    let half = 0.5 * look.window_width_frac;
    let sill = 0.5 * (1.0 - look.window_height_frac) + 0.05;
    let (u0, u1) = (0.5 - half, 0.5 + half);
    let (v0, v1) = (sill, sill + look.window_height_frac);
    if fu >= u0 && fu <= u1 && fv >= v0 && fv <= v1 {
        let frame_u = 0.06 * look.window_spacing_m.recip().min(1.0);
        let frame = 0.05;
        if fu - u0 < frame_u || u1 - fu < frame_u || fv - v0 < frame || v1 - fv < frame {
            return look.trim;
        }
        let v = hash3(column as i32, floor as i32, window_seed);
        // A few windows are lit or have open blinds.
        let tint = if v > 0.93 {
            mix(look.window, [0.95, 0.85, 0.55], 0.7)
        } else if v < 0.12 {
            mix(look.window, [0.85, 0.85, 0.82], 0.6)
        } else {
            scale(look.window, 0.75 + 0.5 * v)
        };
        // Sky reflection brightens the upper part of the glass.
        return scale(tint, 0.9 + 0.25 * (fv - v0) / (v1 - v0));
    }
    wall
}

/// A roof's colour at a world point.
pub(crate) fn roof_albedo(look: &BuildingLook, x: f32, y: f32) -> Colour {
    let n = fbm(x * 0.4, y * 0.4, look.seed ^ 0x77);
    let g = value_noise(x * 4.0, y * 4.0, look.seed ^ 0x78);
    scale(look.roof, 0.8 + 0.35 * n + 0.1 * g)
}

/// Asphalt with a dashed centre line; `lateral` and `along` are metres from
/// the road centre line and along the segment, `len` its length.
pub(crate) fn road_albedo(
    x: f32,
    y: f32,
    lateral: f32,
    along: f32,
    len: f32,
    clear: f32,
) -> Colour {
    let n = fbm(x * 0.3, y * 0.3, 11);
    let g = value_noise(x * 6.0, y * 6.0, 12);
    let asphalt = scale([0.23, 0.23, 0.245], 0.85 + 0.25 * n + 0.12 * g);
    let dashed = (along / 6.0).rem_euclid(1.0) < 0.5;
    if lateral.abs() < 0.1 && dashed && along > clear && along < len - clear {
        return [0.85, 0.84, 0.78];
    }
    asphalt
}

/// Paving tiles with a kerb next to the road; `from_kerb` is the distance
/// from the road edge, metres.
pub(crate) fn sidewalk_albedo(x: f32, y: f32, from_kerb: f32) -> Colour {
    let g = value_noise(x * 5.0, y * 5.0, 21);
    if from_kerb < 0.25 {
        return scale([0.72, 0.72, 0.70], 0.95 + 0.1 * g);
    }
    let tile = 1.2f32;
    let (fx, fy) = ((x / tile).rem_euclid(1.0), (y / tile).rem_euclid(1.0));
    if fx < 0.05 || fy < 0.05 {
        return [0.45, 0.44, 0.42];
    }
    let t = hash3((x / tile).floor() as i32, (y / tile).floor() as i32, 22);
    scale([0.64, 0.63, 0.60], 0.9 + 0.15 * t + 0.05 * g)
}

/// Grass and dirt.
pub(crate) fn ground_albedo(x: f32, y: f32) -> Colour {
    let patches = fbm(x * 0.05, y * 0.05, 31);
    let n = fbm(x * 0.8, y * 0.8, 32);
    let g = value_noise(x * 7.0, y * 7.0, 33);
    let grass = [0.28, 0.42, 0.18];
    let dirt = [0.45, 0.38, 0.28];
    scale(
        mix(grass, dirt, (patches - 0.45).clamp(0.0, 0.3) * 2.0),
        0.8 + 0.3 * n + 0.1 * g,
    )
}

/// A tree crown's colour.
pub(crate) fn crown_albedo(base: Colour, x: f32, y: f32, z: f32, seed: u32) -> Colour {
    let n = value_noise(x * 1.7 + z * 0.9, y * 1.7 - z * 0.6, seed);
    scale(base, 0.7 + 0.6 * n)
}

/// The sky colour in direction `dir` (world, unit).
pub(crate) fn sky_colour(dir: &Vector3<f64>, sun: &Vector3<f64>) -> Colour {
    let up = dir.z.max(0.0) as f32;
    let horizon = [0.80, 0.86, 0.93];
    let zenith = [0.30, 0.50, 0.84];
    let base = mix(horizon, zenith, up.powf(0.6));
    let glow = (dir.dot(sun).max(0.0) as f32).powi(64);
    mix(base, [1.0, 0.97, 0.88], glow * 0.8)
}

/// Lighting: how a surface with normal `n` (world, unit) is lit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    /// Direction towards the sun (world, unit).
    pub sun: Vector3<f64>,
    /// Ambient (sky) light.
    pub ambient: f32,
    /// Direct sun light.
    pub diffuse: f32,
    /// Whether objects cast shadows (a second ray towards the sun per hit).
    pub shadows: bool,
}

impl Lighting {
    /// Shades an albedo for a surface normal; `sun_visible` is 0 in shadow.
    #[inline]
    pub(crate) fn shade(&self, albedo: Colour, normal: &Vector3<f32>, sun_visible: f32) -> Colour {
        let sun = self.sun.cast::<f32>();
        let direct = normal.dot(&sun).max(0.0) * sun_visible;
        // Upward-facing surfaces see more of the sky.
        let sky = self.ambient * (0.85 + 0.15 * normal.z);
        let k = sky + self.diffuse * direct;
        albedo.map(|v| v * k)
    }
}

/// Colour to 8-bit, after exposure, white balance and gamma.
#[inline]
pub(crate) fn to_u8(c: Colour, exposure: f32, white_balance: Colour, gamma: f32) -> [u8; 3] {
    let mut out = [0u8; 3];
    for i in 0..3 {
        let v = (c[i] * exposure * white_balance[i]).clamp(0.0, 1.0);
        let v = if gamma == 1.0 { v } else { v.powf(gamma) };
        out[i] = (v * 255.0 + 0.5) as u8;
    }
    out
}
