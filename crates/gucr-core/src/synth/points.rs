//! The map's point cloud: points sampled on the static surfaces of the city,
//! as `SceneCity` took its points from Blender.
//!
//! Every building wall and roof, tree and pole triangle gets on average
//! `density` points per square metre, uniformly placed; roads and sidewalks
//! get `ground_density` points per square metre. Each point carries its label
//! and its lit colour, computed by the same texture and shading functions as
//! the renderer. Cars are never sampled (they are not static).

use nalgebra::{Vector2, Vector3};

use super::city::{CAR, City, ROAD, SIDEWALK};
use super::render::Scene;
use crate::pointcloud::PointCloud;
use crate::rng::Rng;

fn to_u8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// How many points to draw for an expected count: its integer part plus one
/// with the probability of its fraction.
fn draw_count(rng: &mut Rng, expected: f64) -> usize {
    let whole = expected.floor();
    whole as usize + usize::from(rng.unit_f64() < expected - whole)
}

/// Samples the labelled point cloud. `scene` must be built from `city`
/// (its parked cars, if any, are skipped).
pub fn sample_point_cloud(
    city: &City,
    scene: &Scene,
    density_per_m2: f64,
    ground_density_per_m2: f64,
    seed: u64,
) -> PointCloud {
    let mut rng = Rng::fork(seed, 7);
    let mut cloud = PointCloud::default();
    let mut push = |p: &Vector3<f64>, label, colour| {
        cloud.positions.push(p.cast::<f32>());
        cloud.colours.push(to_u8(colour));
        cloud.labels.push(label);
    };
    for tri in 0..scene.triangle_count() {
        let Some(([a, b, c], label)) = scene.triangle(tri) else {
            break;
        };
        if label == CAR {
            continue;
        }
        let area = 0.5 * (b - a).cross(&(c - a)).norm();
        let count = draw_count(&mut rng, area * density_per_m2);
        // A base roof under a tower is hidden: skip points inside the tower.
        let hidden_by = city
            .building(label)
            .map(|bld| &bld.parts[1.min(bld.parts.len())..]);
        for _ in 0..count {
            let (r1, r2) = (rng.unit_f64().sqrt(), rng.unit_f64());
            let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
            if let Some(upper) = hidden_by {
                let xy = Vector2::new(p.x, p.y);
                if upper
                    .iter()
                    .any(|part| (part.z_min - p.z).abs() < 1e-3 && part.contains_xy(&xy, -1e-6))
                {
                    continue;
                }
            }
            let (label, colour) = scene.surface_colour(tri, &p);
            push(&p, label, colour);
        }
    }
    if ground_density_per_m2 > 0.0 {
        let roads = scene.roads();
        let outer = roads.outer_half_width();
        for s in 0..roads.segments.len() {
            let (a, b) = roads.segment(s);
            let len = (b - a).norm();
            let dir = (b - a) / len;
            let normal = Vector2::new(-dir.y, dir.x);
            let count = draw_count(&mut rng, len * 2.0 * outer * ground_density_per_m2);
            for _ in 0..count {
                let q = a
                    + dir * (rng.unit_f64() * len)
                    + normal * ((2.0 * rng.unit_f64() - 1.0) * outer);
                let p = Vector3::new(q.x, q.y, 0.0);
                let (label, colour) = scene.ground_colour(&p);
                if label == ROAD || label == SIDEWALK {
                    push(&p, label, colour);
                }
            }
        }
    }
    cloud
}
