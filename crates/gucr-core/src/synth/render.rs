//! Ray casting of a city into panoramas: RGB, labels, depth and scene
//! coordinates per pixel.
//!
//! Every building, tree, pole and car is triangulated into one parry3d
//! [`TriMesh`] (a BVH over all triangles); the ground is the analytic plane
//! `z = 0`, classified into road, sidewalk and grass by the nearest road
//! segment. One ray per pixel centre (no anti-aliasing, so the four outputs
//! of a pixel describe the same point), rows in parallel with rayon; a
//! surface facing the sun casts a second ray towards it for shadows.
//!
//! parry works in `f32`; the hit distance is refined in `f64` against the
//! plane of the triangle parry found, so scene coordinates lie on the surface
//! to well under a millimetre even a kilometre from the origin.

use nalgebra::{Vector2, Vector3};
use parry3d::math::Vector as PVec;
use parry3d::query::Ray;
use parry3d::shape::{CompositeShapeRef, TriMesh};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::SynthError;
use super::city::{
    BoxPart, CAR, City, GroundKind, POLE, RoadNetwork, SKY, SegmentGrid, TREE, classify_ground,
};
use super::look::{self, BuildingLook, Colour, Lighting, WallPoint};
use crate::camera::Camera;
use crate::dataset::{DepthImage, LabelImage, NO_DEPTH, Plane, RgbImage, SceneCoordinateImage};
use crate::labels::LabelId;
use crate::rigid::Pose;

/// Rays longer than this (metres) that hit nothing are sky.
pub const FAR_M: f64 = 5000.0;

/// How far shadow rays look for an occluder, metres.
const SHADOW_REACH_M: f32 = 1000.0;

/// Colour rendition of a camera: exposure, white balance and gamma applied
/// to the rendered radiance. The default is neutral.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderOptions {
    /// Multiplies all channels.
    pub exposure: f32,
    /// Multiplies each channel.
    pub white_balance: [f32; 3],
    /// Applied after exposure: `out = in^gamma`.
    pub gamma: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            exposure: 1.0,
            white_balance: [1.0; 3],
            gamma: 1.0,
        }
    }
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// 8-bit RGB.
    pub rgb: RgbImage,
    /// Label id per pixel.
    pub labels: LabelImage,
    /// Distance from the camera centre along the ray, metres ([`NO_DEPTH`] for sky).
    pub depth: DepthImage,
    /// World point per pixel, metres (NaN for sky).
    pub scene_coordinates: SceneCoordinateImage,
}

#[derive(Debug, Clone, Copy)]
enum Surface {
    Wall {
        building: u32,
        origin: [f32; 2],
        dir: [f32; 2],
        width: f32,
        top: f32,
        face: u32,
    },
    Roof {
        building: u32,
    },
    Crown {
        tree: u32,
    },
    Trunk,
    Pole,
    CarBody {
        car: u32,
    },
    CarGlass,
}

#[derive(Debug, Clone, Copy)]
struct TriInfo {
    label: LabelId,
    normal: Vector3<f32>,
    surface: Surface,
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Distance along the (unit) ray, metres; infinite for sky.
    pub distance: f64,
    /// The world point hit (NaN for sky).
    pub point: Vector3<f64>,
    /// Its label.
    pub label: LabelId,
    /// Its lit colour, before the camera's colour rendition.
    pub colour: Colour,
}

/// A city prepared for ray casting (a BVH over its triangles).
#[derive(Debug)]
pub struct Scene {
    mesh: Option<TriMesh>,
    tris: Vec<TriInfo>,
    roads: RoadNetwork,
    grid: SegmentGrid,
    looks: Vec<BuildingLook>,
    tree_colours: Vec<Colour>,
    car_colours: Vec<Colour>,
    lighting: Lighting,
}

#[derive(Default)]
struct MeshBuilder {
    vertices: Vec<PVec>,
    indices: Vec<[u32; 3]>,
    tris: Vec<TriInfo>,
}

impl MeshBuilder {
    fn tri(
        &mut self,
        a: Vector3<f64>,
        b: Vector3<f64>,
        c: Vector3<f64>,
        label: LabelId,
        surface: Surface,
    ) {
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        if norm < 1e-12 {
            return;
        }
        let base = self.vertices.len() as u32;
        for p in [a, b, c] {
            self.vertices
                .push(PVec::new(p.x as f32, p.y as f32, p.z as f32));
        }
        self.indices.push([base, base + 1, base + 2]);
        self.tris.push(TriInfo {
            label,
            normal: (n / norm).cast::<f32>(),
            surface,
        });
    }

    /// A box's four walls and its top; `wall` gives the surface of wall k.
    fn boxed(
        &mut self,
        part: &BoxPart,
        label: LabelId,
        wall: impl Fn(usize, &Vector2<f64>, &Vector2<f64>) -> Surface,
        top: Surface,
    ) {
        let c = part.corners();
        let (z0, z1) = (part.z_min, part.z_max);
        for k in 0..4 {
            let (p, q) = (c[k], c[(k + 1) % 4]);
            let s = wall(k, &p, &q);
            let (p0, q0) = (Vector3::new(p.x, p.y, z0), Vector3::new(q.x, q.y, z0));
            let (p1, q1) = (Vector3::new(p.x, p.y, z1), Vector3::new(q.x, q.y, z1));
            // Counter-clockwise footprint: (q - p) x z points outwards.
            self.tri(p0, q0, q1, label, s);
            self.tri(p0, q1, p1, label, s);
        }
        let t: Vec<Vector3<f64>> = c.iter().map(|p| Vector3::new(p.x, p.y, z1)).collect();
        self.tri(t[0], t[1], t[2], label, top);
        self.tri(t[0], t[2], t[3], label, top);
    }
}

fn wall_surface(
    building: u32,
    top: f64,
    face: u32,
) -> impl Fn(usize, &Vector2<f64>, &Vector2<f64>) -> Surface {
    move |k, p, q| {
        let e = q - p;
        let width = e.norm();
        let dir = e / width.max(1e-12);
        Surface::Wall {
            building,
            origin: [p.x as f32, p.y as f32],
            dir: [dir.x as f32, dir.y as f32],
            width: width as f32,
            top: top as f32,
            face: face * 4 + k as u32,
        }
    }
}

/// An icosphere with one subdivision (80 faces), radially perturbed.
fn crown_triangles(centre: Vector3<f64>, radius: f64, seed: u32) -> Vec<[Vector3<f64>; 3]> {
    const F: [[usize; 3]; 20] = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let t = f64::midpoint(1.0, 5f64.sqrt());
    let v = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .map(|p| Vector3::new(p[0], p[1], p[2]).normalize());
    let bump = |p: Vector3<f64>| {
        let q = p.normalize();
        let h = look::hash3(
            (q.x * 1000.0).round() as i32,
            (q.y * 1000.0).round() as i32 ^ ((q.z * 1000.0).round() as i32).wrapping_mul(7919),
            seed,
        );
        // Squash vertically a little: crowns are wider than tall.
        let r = radius * (0.85 + 0.3 * f64::from(h));
        centre + Vector3::new(q.x * r, q.y * r, q.z * r * 0.85)
    };
    let mut out = Vec::with_capacity(80);
    for f in F {
        let (a, b, c) = (v[f[0]], v[f[1]], v[f[2]]);
        let (ab, bc, ca) = ((a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5);
        for tri in [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]] {
            out.push(tri.map(bump));
        }
    }
    out
}

impl Scene {
    /// Prepares a city for rendering with the given parked cars, leaving out
    /// the buildings whose labels are in `removed_buildings` (their ground
    /// shows through).
    pub fn new(
        city: &City,
        cars: &[super::city::Car],
        removed_buildings: &[LabelId],
    ) -> Result<Self, SynthError> {
        let mut m = MeshBuilder::default();
        for (bi, b) in city.buildings.iter().enumerate() {
            if removed_buildings.contains(&b.label) {
                continue;
            }
            for (pi, part) in b.parts.iter().enumerate() {
                let wall = wall_surface(bi as u32, part.z_max, pi as u32);
                m.boxed(
                    part,
                    b.label,
                    wall,
                    Surface::Roof {
                        building: bi as u32,
                    },
                );
            }
        }
        for (ti, t) in city.trees.iter().enumerate() {
            let trunk = BoxPart {
                centre: t.position,
                half_extents: Vector2::repeat(t.trunk_radius_m),
                yaw: 0.3 * ti as f64,
                z_min: 0.0,
                z_max: t.trunk_height_m + 0.5 * t.crown_radius_m,
            };
            m.boxed(&trunk, TREE, |_, _, _| Surface::Trunk, Surface::Trunk);
            let centre = Vector3::new(
                t.position.x,
                t.position.y,
                t.trunk_height_m + 0.85 * t.crown_radius_m,
            );
            for [a, b, c] in crown_triangles(centre, t.crown_radius_m, ti as u32) {
                let tree = ti as u32;
                m.tri(a, b, c, TREE, Surface::Crown { tree });
            }
        }
        for p in &city.poles {
            let pole = BoxPart {
                centre: p.position,
                half_extents: Vector2::repeat(0.09),
                yaw: p.arm_direction.y.atan2(p.arm_direction.x),
                z_min: 0.0,
                z_max: p.height_m,
            };
            m.boxed(&pole, POLE, |_, _, _| Surface::Pole, Surface::Pole);
            let arm = BoxPart {
                centre: p.position + p.arm_direction * 0.9,
                half_extents: Vector2::new(0.9, 0.06),
                yaw: pole.yaw,
                z_min: p.height_m - 0.25,
                z_max: p.height_m - 0.1,
            };
            m.boxed(&arm, POLE, |_, _, _| Surface::Pole, Surface::Pole);
        }
        for (ci, car) in cars.iter().enumerate() {
            let body = Surface::CarBody { car: ci as u32 };
            m.boxed(&car.body, CAR, |_, _, _| body, body);
            m.boxed(&car.cabin, CAR, |_, _, _| Surface::CarGlass, body);
        }
        let mesh = if m.indices.is_empty() {
            None
        } else {
            Some(
                TriMesh::new(m.vertices, m.indices).map_err(|e| SynthError::Mesh {
                    reason: e.to_string(),
                })?,
            )
        };
        Ok(Self {
            mesh,
            tris: m.tris,
            roads: city.roads.clone(),
            grid: SegmentGrid::new(&city.roads, city.roads.outer_half_width() + 1.0),
            looks: city.buildings.iter().map(|b| b.look).collect(),
            tree_colours: city.trees.iter().map(|t| t.colour).collect(),
            car_colours: cars.iter().map(|c| c.colour).collect(),
            lighting: city.lighting,
        })
    }

    /// Number of triangles in the BVH.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    fn albedo(&self, surface: Surface, p: &Vector3<f64>) -> Colour {
        let (x, y, z) = (p.x as f32, p.y as f32, p.z as f32);
        match surface {
            Surface::Wall {
                building,
                origin,
                dir,
                width,
                top,
                face,
            } => {
                let u = (x - origin[0]) * dir[0] + (y - origin[1]) * dir[1];
                look::wall_albedo(
                    &self.looks[building as usize],
                    WallPoint {
                        u,
                        z,
                        width,
                        top,
                        face,
                    },
                )
            }
            Surface::Roof { building } => look::roof_albedo(&self.looks[building as usize], x, y),
            Surface::Crown { tree } => {
                look::crown_albedo(self.tree_colours[tree as usize], x, y, z, tree)
            }
            Surface::Trunk => {
                let n = look::value_noise(x * 3.0 + y * 2.0, z * 6.0, 41);
                [0.30 * (0.8 + 0.4 * n), 0.22 * (0.8 + 0.4 * n), 0.15]
            }
            Surface::Pole => [0.42, 0.43, 0.45],
            Surface::CarBody { car } => self.car_colours[car as usize],
            Surface::CarGlass => [0.10, 0.12, 0.15],
        }
    }

    fn ground(&self, p: &Vector3<f64>) -> (LabelId, Colour) {
        let (x, y) = (p.x as f32, p.y as f32);
        match classify_ground(&self.roads, &self.grid, &Vector2::new(p.x, p.y)) {
            GroundKind::Road {
                lateral,
                along,
                length,
            } => (
                super::city::ROAD,
                look::road_albedo(
                    x,
                    y,
                    lateral as f32,
                    along as f32,
                    length as f32,
                    self.roads.outer_half_width() as f32,
                ),
            ),
            GroundKind::Sidewalk { from_kerb } => (
                super::city::SIDEWALK,
                look::sidewalk_albedo(x, y, from_kerb as f32),
            ),
            GroundKind::Ground => (super::city::GROUND, look::ground_albedo(x, y)),
        }
    }

    /// The lit colour and label of triangle `tri` at point `p` (for the
    /// point-cloud sampler).
    pub(crate) fn surface_colour(&self, tri: usize, p: &Vector3<f64>) -> (LabelId, Colour) {
        let info = &self.tris[tri];
        let albedo = self.albedo(info.surface, p);
        let visible = self.sun_visibility(p, &info.normal);
        (
            info.label,
            self.lighting.shade(albedo, &info.normal, visible),
        )
    }

    /// Triangle `tri`'s vertices, label, and whether it is static (not a car).
    pub(crate) fn triangle(&self, tri: usize) -> Option<([Vector3<f64>; 3], LabelId)> {
        let mesh = self.mesh.as_ref()?;
        let t = mesh.triangle(tri as u32);
        let v = |p: PVec| Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
        Some(([v(t.a), v(t.b), v(t.c)], self.tris[tri].label))
    }

    /// The lit colour and label of the ground at `p` (z = 0).
    pub(crate) fn ground_colour(&self, p: &Vector3<f64>) -> (LabelId, Colour) {
        let (label, albedo) = self.ground(p);
        let up = Vector3::z();
        (
            label,
            self.lighting
                .shade(albedo, &up, self.sun_visibility(p, &up)),
        )
    }

    /// The roads of the scene.
    pub(crate) fn roads(&self) -> &RoadNetwork {
        &self.roads
    }

    /// Casts one ray (`direction` must be unit length).
    pub fn cast(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> RayHit {
        let ground_t = if direction.z < -1e-12 && origin.z > 0.0 {
            -origin.z / direction.z
        } else {
            f64::INFINITY
        };
        let max_t = ground_t.min(FAR_M);
        if let Some(mesh) = &self.mesh {
            let ray = Ray::new(
                PVec::new(origin.x as f32, origin.y as f32, origin.z as f32),
                PVec::new(direction.x as f32, direction.y as f32, direction.z as f32),
            );
            let limit = (max_t * (1.0 + 1e-5) + 1e-3) as f32;
            if let Some((tri, toi)) = CompositeShapeRef(mesh).cast_local_ray(&ray, limit, true) {
                let info = &self.tris[tri as usize];
                let t = mesh.triangle(tri);
                let a = Vector3::new(f64::from(t.a.x), f64::from(t.a.y), f64::from(t.a.z));
                let b = Vector3::new(f64::from(t.b.x), f64::from(t.b.y), f64::from(t.b.z));
                let c = Vector3::new(f64::from(t.c.x), f64::from(t.c.y), f64::from(t.c.z));
                let n = (b - a).cross(&(c - a));
                let denom = n.dot(direction);
                let refined = if denom.abs() > 1e-12 {
                    n.dot(&(a - origin)) / denom
                } else {
                    f64::from(toi)
                };
                let distance = if refined.is_finite() && refined > 0.0 {
                    refined
                } else {
                    f64::from(toi)
                };
                if distance <= max_t {
                    let point = origin + direction * distance;
                    let albedo = self.albedo(info.surface, &point);
                    let mut normal = info.normal;
                    if normal.cast::<f64>().dot(direction) > 0.0 {
                        normal = -normal;
                    }
                    return RayHit {
                        distance,
                        point,
                        label: info.label,
                        colour: Self::haze(
                            self.lighting.shade(
                                albedo,
                                &normal,
                                self.sun_visibility(&point, &normal),
                            ),
                            distance,
                        ),
                    };
                }
            }
        }
        if ground_t.is_finite() && ground_t <= FAR_M {
            let mut point = origin + direction * ground_t;
            point.z = 0.0;
            let (label, colour) = self.ground_colour(&point);
            return RayHit {
                distance: ground_t,
                point,
                label,
                colour: Self::haze(colour, ground_t),
            };
        }
        RayHit {
            distance: f64::INFINITY,
            point: Vector3::repeat(f64::NAN),
            label: SKY,
            colour: look::sky_colour(direction, &self.lighting.sun),
        }
    }

    /// 1 where the sun reaches `point` (a surface point with outward
    /// `normal`), 0 in the shadow of any object.
    fn sun_visibility(&self, point: &Vector3<f64>, normal: &Vector3<f32>) -> f32 {
        let sun = self.lighting.sun;
        let n = normal.cast::<f64>();
        if !self.lighting.shadows || n.dot(&sun) <= 0.0 {
            return 1.0;
        }
        let Some(mesh) = &self.mesh else {
            return 1.0;
        };
        // Start a few millimetres off the surface so that it does not shadow itself.
        let o = point + n * 3e-3;
        let ray = Ray::new(
            PVec::new(o.x as f32, o.y as f32, o.z as f32),
            PVec::new(sun.x as f32, sun.y as f32, sun.z as f32),
        );
        if CompositeShapeRef(mesh)
            .cast_local_ray(&ray, SHADOW_REACH_M, true)
            .is_some()
        {
            0.0
        } else {
            1.0
        }
    }

    fn haze(c: Colour, distance: f64) -> Colour {
        let k = (1.0 - (-distance / 2500.0).exp()) as f32;
        let horizon = [0.80, 0.86, 0.93];
        [
            c[0] + (horizon[0] - c[0]) * k,
            c[1] + (horizon[1] - c[1]) * k,
            c[2] + (horizon[2] - c[2]) * k,
        ]
    }

    /// Renders one frame.
    pub fn render(
        &self,
        camera: &Camera,
        camera_from_world: &Pose,
        options: &RenderOptions,
    ) -> RenderedFrame {
        let table = camera.bearing_table();
        let (w, h) = (camera.width(), camera.height());
        let n = w as usize * h as usize;
        let world_from_camera = camera_from_world.inverse();
        let origin = world_from_camera.translation;
        let rotation = world_from_camera.rotation;
        let mut rgb = vec![[0u8; 3]; n];
        let mut labels = vec![SKY; n];
        let mut depth = vec![NO_DEPTH; n];
        let mut coords = vec![[f32::NAN; 3]; n];
        let row_len = (w as usize).max(1);
        rgb.par_chunks_mut(row_len)
            .zip(labels.par_chunks_mut(row_len))
            .zip(depth.par_chunks_mut(row_len))
            .zip(coords.par_chunks_mut(row_len))
            .enumerate()
            .for_each(|(row, (((rgb_row, label_row), depth_row), coord_row))| {
                for col in 0..w as usize {
                    let dir = rotation * table.get(col as u32, row as u32);
                    let hit = self.cast(&origin, &dir);
                    rgb_row[col] = look::to_u8(
                        hit.colour,
                        options.exposure,
                        options.white_balance,
                        options.gamma,
                    );
                    label_row[col] = hit.label;
                    if hit.distance.is_finite() {
                        depth_row[col] = hit.distance as f32;
                        coord_row[col] =
                            [hit.point.x as f32, hit.point.y as f32, hit.point.z as f32];
                    }
                }
            });
        RenderedFrame {
            rgb: Plane {
                width: w,
                height: h,
                data: rgb,
            },
            labels: Plane {
                width: w,
                height: h,
                data: labels,
            },
            depth: Plane {
                width: w,
                height: h,
                data: depth,
            },
            scene_coordinates: Plane {
                width: w,
                height: h,
                data: coords,
            },
        }
    }
}
