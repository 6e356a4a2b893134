//! City generation: a road network, buildings, trees, poles and parked cars.
//!
//! The road network is a grid with jittered spacing, some missing segments
//! (never leaving a dead end or a disconnected part) and a few diagonals.
//! Buildings are boxes (some with a set-back tower) placed along both sides
//! of every segment, clear of every road and sidewalk and of each other.
//! Everything is drawn from one seeded [`Rng`], so a seed fixes the city.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::SynthError;
use super::look::{BuildingLook, Colour, Lighting, STYLE_COUNT};
use crate::labels::{Label, LabelId, LabelTable};
use crate::rng::Rng;

/// Label id of the sky.
pub const SKY: LabelId = 0;
/// Label id of road surface.
pub const ROAD: LabelId = 1;
/// Label id of sidewalks.
pub const SIDEWALK: LabelId = 2;
/// Label id of the remaining ground (grass, dirt, where removed buildings stood).
pub const GROUND: LabelId = 3;
/// Label id of trees.
pub const TREE: LabelId = 4;
/// Label id of poles (street lights).
pub const POLE: LabelId = 5;
/// Label id of parked cars (not static: they differ between database and queries).
pub const CAR: LabelId = 6;
/// The first building instance id; building `i` has id `FIRST_BUILDING + i`.
pub const FIRST_BUILDING: LabelId = 7;

const CLASS_NAMES: [&str; 7] = ["sky", "road", "sidewalk", "ground", "tree", "pole", "car"];

/// Parameters of the city generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CityParams {
    /// Blocks along x (the grid has `blocks_x + 1` node columns).
    pub blocks_x: usize,
    /// Blocks along y.
    pub blocks_y: usize,
    /// Mean distance between parallel roads, metres.
    pub block_size_m: f64,
    /// Relative jitter of each spacing (0.2 means ±20%).
    pub spacing_jitter: f64,
    /// Extra random offset of every intersection, metres.
    pub node_jitter_m: f64,
    /// Fraction of grid segments removed (never making a dead end).
    pub missing_fraction: f64,
    /// Number of diagonal roads across blocks.
    pub diagonals: usize,
    /// Road width, kerb to kerb, metres.
    pub road_width_m: f64,
    /// Sidewalk width, metres.
    pub sidewalk_width_m: f64,
    /// How many buildings to place (fewer if the streets are full).
    pub target_buildings: usize,
    /// Mean spacing of street trees along a sidewalk, metres.
    pub tree_spacing_m: f64,
    /// Mean spacing of street lights, metres.
    pub pole_spacing_m: f64,
    /// Probability that a parking slot holds a car.
    pub car_occupancy: f64,
    /// Storey counts are drawn from `min_floors..=max_floors`.
    pub min_floors: u32,
    /// Largest storey count (before towers).
    pub max_floors: u32,
}

impl CityParams {
    /// Checks that the parameters make a city.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |reason: String| Err(SynthError::InvalidConfig { reason });
        if self.blocks_x == 0 || self.blocks_y == 0 {
            return bad("the city needs at least one block in x and y".into());
        }
        if self.blocks_x * self.blocks_y > 10_000 {
            return bad(format!(
                "{}x{} blocks is too large (at most 10,000 blocks)",
                self.blocks_x, self.blocks_y
            ));
        }
        let positive = [
            ("block_size_m", self.block_size_m),
            ("road_width_m", self.road_width_m),
            ("sidewalk_width_m", self.sidewalk_width_m),
            ("tree_spacing_m", self.tree_spacing_m),
            ("pole_spacing_m", self.pole_spacing_m),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be positive, got {v}"));
            }
        }
        let clear = self.road_width_m + 2.0 * self.sidewalk_width_m + 2.0 * self.node_jitter_m;
        if self.block_size_m * (1.0 - self.spacing_jitter) < clear + 10.0 {
            return bad(format!(
                "blocks of {} m (jitter {}) leave no room between roads of {} m and sidewalks of {} m",
                self.block_size_m, self.spacing_jitter, self.road_width_m, self.sidewalk_width_m
            ));
        }
        for (name, v) in [
            ("spacing_jitter", self.spacing_jitter),
            ("missing_fraction", self.missing_fraction),
            ("car_occupancy", self.car_occupancy),
        ] {
            if !(0.0..=0.9).contains(&v) {
                return bad(format!("{name} must be in [0, 0.9], got {v}"));
            }
        }
        if !(self.node_jitter_m.is_finite() && self.node_jitter_m >= 0.0) {
            return bad(format!(
                "node_jitter_m must be >= 0, got {}",
                self.node_jitter_m
            ));
        }
        if self.min_floors == 0 || self.max_floors < self.min_floors {
            return bad(format!(
                "floors must satisfy 1 <= min_floors <= max_floors, got {}..{}",
                self.min_floors, self.max_floors
            ));
        }
        if self.target_buildings + usize::from(FIRST_BUILDING) > usize::from(LabelId::MAX) {
            return bad(format!(
                "{} buildings do not fit 16-bit label ids",
                self.target_buildings
            ));
        }
        Ok(())
    }
}

/// The road graph: intersections and straight segments between them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadNetwork {
    /// Intersections, world x/y metres.
    pub nodes: Vec<Vector2<f64>>,
    /// Segments as pairs of node indices.
    pub segments: Vec<[usize; 2]>,
    /// Road width, metres.
    pub road_width_m: f64,
    /// Sidewalk width, metres.
    pub sidewalk_width_m: f64,
}

impl RoadNetwork {
    /// The end points of segment `s`.
    pub fn segment(&self, s: usize) -> (Vector2<f64>, Vector2<f64>) {
        let [a, b] = self.segments[s];
        (self.nodes[a], self.nodes[b])
    }

    /// Half the road width.
    pub fn half_width(&self) -> f64 {
        0.5 * self.road_width_m
    }

    /// Distance from the centre line to the outer edge of the sidewalk.
    pub fn outer_half_width(&self) -> f64 {
        0.5 * self.road_width_m + self.sidewalk_width_m
    }

    /// Total length of all segments, metres.
    pub fn total_length(&self) -> f64 {
        (0..self.segments.len())
            .map(|s| {
                let (a, b) = self.segment(s);
                (b - a).norm()
            })
            .sum()
    }
}

/// An upright box: an oriented rectangle extruded between two heights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxPart {
    /// Footprint centre, world x/y metres.
    pub centre: Vector2<f64>,
    /// Half the footprint's size along its own axes (length along `yaw`, depth).
    pub half_extents: Vector2<f64>,
    /// Rotation of the footprint about z, radians.
    pub yaw: f64,
    /// Bottom, metres.
    pub z_min: f64,
    /// Top, metres.
    pub z_max: f64,
}

impl BoxPart {
    /// The footprint corners, counter-clockwise.
    pub fn corners(&self) -> [Vector2<f64>; 4] {
        let (s, c) = self.yaw.sin_cos();
        let ax = Vector2::new(c, s) * self.half_extents.x;
        let ay = Vector2::new(-s, c) * self.half_extents.y;
        [
            self.centre - ax - ay,
            self.centre + ax - ay,
            self.centre + ax + ay,
            self.centre - ax + ay,
        ]
    }

    /// Whether a point's x/y lies inside the footprint (with a margin, metres).
    pub fn contains_xy(&self, p: &Vector2<f64>, margin: f64) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let d = p - self.centre;
        let u = d.x * c + d.y * s;
        let v = -d.x * s + d.y * c;
        u.abs() <= self.half_extents.x + margin && v.abs() <= self.half_extents.y + margin
    }

    fn radius(&self) -> f64 {
        self.half_extents.norm()
    }
}

/// A building: one globally unique instance made of one or more boxes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Building {
    /// Its label id (`FIRST_BUILDING + index`).
    pub label: LabelId,
    /// Its boxes: the base first, then an optional set-back tower on top.
    pub parts: Vec<BoxPart>,
    /// How it looks.
    pub look: BuildingLook,
}

/// A street tree: a trunk and a round crown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    /// Trunk position, world x/y metres.
    pub position: Vector2<f64>,
    /// Trunk height (bottom of the crown region), metres.
    pub trunk_height_m: f64,
    /// Trunk radius, metres.
    pub trunk_radius_m: f64,
    /// Crown radius, metres.
    pub crown_radius_m: f64,
    /// Crown colour.
    pub colour: Colour,
}

/// A street light: a vertical pole with an arm over the road.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pole {
    /// Foot, world x/y metres.
    pub position: Vector2<f64>,
    /// Height, metres.
    pub height_m: f64,
    /// Horizontal direction of the arm (unit, towards the road).
    pub arm_direction: Vector2<f64>,
}

/// A parked car: a body box with a cabin box on top.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Car {
    /// Body footprint and height.
    pub body: BoxPart,
    /// Cabin (glass) box.
    pub cabin: BoxPart,
    /// Paint colour.
    pub colour: Colour,
}

/// A whole generated city.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct City {
    /// The parameters it was made from.
    pub params: CityParams,
    /// The seed it was made from.
    pub seed: u64,
    /// Roads.
    pub roads: RoadNetwork,
    /// Buildings; `buildings[i].label == FIRST_BUILDING + i`.
    pub buildings: Vec<Building>,
    /// Street trees.
    pub trees: Vec<Tree>,
    /// Street lights.
    pub poles: Vec<Pole>,
    /// Parked cars of the database drive (queries draw their own with
    /// [`City::parked_cars`]).
    pub cars: Vec<Car>,
    /// Sun and ambient light.
    pub lighting: Lighting,
}

fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.unit_f64()
}

fn shuffle<T>(rng: &mut Rng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let j = rng.below(i + 1);
        v.swap(i, j);
    }
}

/// Distance from point `p` to segment `a`-`b`, the position along it (metres
/// from `a`) and the signed lateral offset (positive to the left of a→b).
pub(crate) fn point_segment(
    p: &Vector2<f64>,
    a: &Vector2<f64>,
    b: &Vector2<f64>,
) -> (f64, f64, f64) {
    let ab = b - a;
    let len = ab.norm();
    if len < 1e-12 {
        return ((p - a).norm(), 0.0, 0.0);
    }
    let dir = ab / len;
    let ap = p - a;
    let along = ap.dot(&dir);
    let lateral = dir.x * ap.y - dir.y * ap.x;
    let clamped = along.clamp(0.0, len);
    let dist = (ap - dir * clamped).norm();
    (dist, along, lateral)
}

fn convex_overlap(a: &[Vector2<f64>], b: &[Vector2<f64>]) -> bool {
    for poly in [a, b] {
        for i in 0..poly.len() {
            let e = poly[(i + 1) % poly.len()] - poly[i];
            let axis = Vector2::new(-e.y, e.x);
            if axis.norm_squared() < 1e-18 {
                continue;
            }
            let project = |q: &[Vector2<f64>]| {
                q.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                    let d = p.dot(&axis);
                    (lo.min(d), hi.max(d))
                })
            };
            let (a0, a1) = project(a);
            let (b0, b1) = project(b);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

/// Distance between two convex polygons (0 when they overlap). A segment is
/// a polygon of two points.
pub(crate) fn convex_distance(a: &[Vector2<f64>], b: &[Vector2<f64>]) -> f64 {
    if convex_overlap(a, b) {
        return 0.0;
    }
    let mut best = f64::MAX;
    for (p, q) in [(a, b), (b, a)] {
        for v in p {
            for i in 0..q.len() {
                let (d, _, _) = point_segment(v, &q[i], &q[(i + 1) % q.len()]);
                best = best.min(d);
            }
        }
    }
    best
}

fn generate_roads(p: &CityParams, rng: &mut Rng) -> RoadNetwork {
    let (nx, ny) = (p.blocks_x + 1, p.blocks_y + 1);
    let mut lines = |n: usize| {
        let mut v = vec![0.0];
        for _ in 1..n {
            let last = *v.last().unwrap_or(&0.0);
            v.push(last + p.block_size_m * (1.0 + p.spacing_jitter * uniform(rng, -1.0, 1.0)));
        }
        let mid = 0.5 * v.last().copied().unwrap_or(0.0);
        v.iter().map(|x| x - mid).collect::<Vec<f64>>()
    };
    let xs = lines(nx);
    let ys = lines(ny);
    let mut nodes = Vec::with_capacity(nx * ny);
    for y in &ys {
        for x in &xs {
            let j =
                Vector2::new(uniform(rng, -1.0, 1.0), uniform(rng, -1.0, 1.0)) * p.node_jitter_m;
            nodes.push(Vector2::new(*x, *y) + j);
        }
    }
    let id = |i: usize, j: usize| j * nx + i;
    let mut segments = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            if i + 1 < nx {
                segments.push([id(i, j), id(i + 1, j)]);
            }
            if j + 1 < ny {
                segments.push([id(i, j), id(i, j + 1)]);
            }
        }
    }
    // Remove some segments, keeping every node at degree >= 2 and the graph connected.
    let to_remove = (p.missing_fraction * segments.len() as f64).round() as usize;
    let mut order: Vec<usize> = (0..segments.len()).collect();
    shuffle(rng, &mut order);
    let mut alive = vec![true; segments.len()];
    let mut removed = 0;
    for &s in &order {
        if removed >= to_remove {
            break;
        }
        let [a, b] = segments[s];
        let degree = |n: usize, alive: &[bool]| {
            segments
                .iter()
                .zip(alive)
                .filter(|(seg, on)| **on && (seg[0] == n || seg[1] == n))
                .count()
        };
        if degree(a, &alive) < 3 || degree(b, &alive) < 3 {
            continue;
        }
        alive[s] = false;
        if connected(nodes.len(), &segments, &alive) {
            removed += 1;
        } else {
            alive[s] = true;
        }
    }
    let mut segments: Vec<[usize; 2]> = segments
        .into_iter()
        .zip(&alive)
        .filter_map(|(s, on)| on.then_some(s))
        .collect();
    // Diagonals across distinct blocks.
    let mut used = std::collections::HashSet::new();
    let blocks = p.blocks_x * p.blocks_y;
    let mut tries = 0;
    while used.len() < p.diagonals.min(blocks) && tries < 100 * (p.diagonals + 1) {
        tries += 1;
        let (i, j) = (rng.below(p.blocks_x), rng.below(p.blocks_y));
        // Neighbouring diagonals would leave slivers too small for buildings.
        if used.contains(&(i, j))
            || used.contains(&(i + 1, j))
            || used.contains(&(i, j + 1))
            || (i > 0 && used.contains(&(i - 1, j)))
            || (j > 0 && used.contains(&(i, j - 1)))
        {
            continue;
        }
        used.insert((i, j));
        if rng.unit_f64() < 0.5 {
            segments.push([id(i, j), id(i + 1, j + 1)]);
        } else {
            segments.push([id(i + 1, j), id(i, j + 1)]);
        }
    }
    RoadNetwork {
        nodes,
        segments,
        road_width_m: p.road_width_m,
        sidewalk_width_m: p.sidewalk_width_m,
    }
}

fn connected(n: usize, segments: &[[usize; 2]], alive: &[bool]) -> bool {
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut parent: Vec<usize> = (0..n).collect();
    for (s, on) in segments.iter().zip(alive) {
        if *on {
            let (a, b) = (find(&mut parent, s[0]), find(&mut parent, s[1]));
            parent[a] = b;
        }
    }
    let root = find(&mut parent, 0);
    (0..n).all(|i| find(&mut parent, i) == root)
}

/// A uniform grid over segments for "which roads are near this point".
#[derive(Debug, Clone)]
pub(crate) struct SegmentGrid {
    origin: Vector2<f64>,
    cell: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
}

impl SegmentGrid {
    /// Indexes every segment into the cells within `reach` of it.
    pub(crate) fn new(roads: &RoadNetwork, reach: f64) -> Self {
        let (mut lo, mut hi) = (Vector2::repeat(f64::MAX), Vector2::repeat(f64::MIN));
        for n in &roads.nodes {
            lo = lo.inf(n);
            hi = hi.sup(n);
        }
        if roads.nodes.is_empty() {
            lo = Vector2::zeros();
            hi = Vector2::zeros();
        }
        let origin = lo - Vector2::repeat(reach + 1.0);
        let cell = 16.0;
        let size = hi - origin + Vector2::repeat(reach + 1.0);
        let nx = (size.x / cell).ceil().max(1.0) as usize;
        let ny = (size.y / cell).ceil().max(1.0) as usize;
        let mut cells = vec![Vec::new(); nx * ny];
        for s in 0..roads.segments.len() {
            let (a, b) = roads.segment(s);
            let (slo, shi) = (a.inf(&b), a.sup(&b));
            let (i0, j0) = Self::cell_of(origin, cell, &(slo - Vector2::repeat(reach)));
            let (i1, j1) = Self::cell_of(origin, cell, &(shi + Vector2::repeat(reach)));
            for j in j0..=j1.min(ny - 1) {
                for i in i0..=i1.min(nx - 1) {
                    // Keep only cells the segment's reach actually touches.
                    let c = origin + Vector2::new((i as f64 + 0.5) * cell, (j as f64 + 0.5) * cell);
                    let (d, _, _) = point_segment(&c, &a, &b);
                    if d <= reach + cell * std::f64::consts::FRAC_1_SQRT_2 + 1e-9 {
                        cells[j * nx + i].push(s as u32);
                    }
                }
            }
        }
        Self {
            origin,
            cell,
            nx,
            ny,
            cells,
        }
    }

    fn cell_of(origin: Vector2<f64>, cell: f64, p: &Vector2<f64>) -> (usize, usize) {
        let q = (p - origin) / cell;
        (q.x.max(0.0) as usize, q.y.max(0.0) as usize)
    }

    /// Segments that may be within `reach` of `p` (empty outside the grid).
    #[inline]
    pub(crate) fn near(&self, p: &Vector2<f64>) -> &[u32] {
        let q = (p - self.origin) / self.cell;
        if q.x < 0.0 || q.y < 0.0 {
            return &[];
        }
        let (i, j) = (q.x as usize, q.y as usize);
        if i >= self.nx || j >= self.ny {
            return &[];
        }
        &self.cells[j * self.nx + i]
    }
}

/// What lies on the ground at a point: road, sidewalk or other ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum GroundKind {
    Road {
        lateral: f64,
        along: f64,
        length: f64,
    },
    Sidewalk {
        from_kerb: f64,
    },
    Ground,
}

/// Classifies a ground point by its nearest road segment.
pub(crate) fn classify_ground(
    roads: &RoadNetwork,
    grid: &SegmentGrid,
    p: &Vector2<f64>,
) -> GroundKind {
    let hw = roads.half_width();
    let mut best = (f64::MAX, 0.0, 0.0, 0.0);
    for &s in grid.near(p) {
        let (a, b) = roads.segment(s as usize);
        let (d, along, lateral) = point_segment(p, &a, &b);
        if d < best.0 {
            best = (d, along, lateral, (b - a).norm());
        }
    }
    let (d, along, lateral, length) = best;
    if d <= hw {
        GroundKind::Road {
            lateral,
            along,
            length,
        }
    } else if d <= roads.outer_half_width() {
        GroundKind::Sidewalk { from_kerb: d - hw }
    } else {
        GroundKind::Ground
    }
}

fn clear_of_roads(
    roads: &RoadNetwork,
    grid: &SegmentGrid,
    poly: &[Vector2<f64>],
    clearance: f64,
) -> bool {
    let mut near: Vec<u32> = poly
        .iter()
        .flat_map(|p| grid.near(p).iter().copied())
        .collect();
    let centre = poly.iter().sum::<Vector2<f64>>() / poly.len() as f64;
    near.extend_from_slice(grid.near(&centre));
    near.sort_unstable();
    near.dedup();
    near.iter().all(|&s| {
        let (a, b) = roads.segment(s as usize);
        convex_distance(poly, &[a, b]) >= clearance
    })
}

impl City {
    /// Generates a city from parameters and a seed.
    #[allow(
        clippy::too_many_lines,
        reason = "a generator: one step per element of the city (roads, blocks, buildings, facades) in the order they depend on each other"
    )]
    pub fn generate(params: &CityParams, seed: u64) -> Result<Self, SynthError> {
        params.validate()?;
        let mut rng = Rng::fork(seed, 1);
        let roads = generate_roads(params, &mut rng);
        let hw = roads.half_width();
        let outer = roads.outer_half_width();
        let grid = SegmentGrid::new(&roads, outer + 30.0);

        // Building candidates along both sides of every segment.
        let mut candidates: Vec<BoxPart> = Vec::new();
        for s in 0..roads.segments.len() {
            let (a, b) = roads.segment(s);
            let len = (b - a).norm();
            let dir = (b - a) / len;
            let normal = Vector2::new(-dir.y, dir.x);
            let yaw = dir.y.atan2(dir.x);
            for side in [1.0, -1.0] {
                let mut t = outer + uniform(&mut rng, 1.0, 6.0);
                loop {
                    let w = uniform(&mut rng, 10.0, 26.0);
                    if t + w > len - outer - 1.0 {
                        break;
                    }
                    let depth = uniform(&mut rng, 9.0, 20.0);
                    let setback = uniform(&mut rng, 0.5, 3.5);
                    let front = outer + setback;
                    let centre = a + dir * (t + 0.5 * w) + normal * side * (front + 0.5 * depth);
                    candidates.push(BoxPart {
                        centre,
                        half_extents: Vector2::new(0.5 * w, 0.5 * depth),
                        yaw,
                        z_min: 0.0,
                        z_max: 0.0,
                    });
                    t += w + uniform(&mut rng, 1.5, 9.0);
                }
            }
        }
        shuffle(&mut rng, &mut candidates);
        let mut footprints: Vec<BoxPart> = Vec::new();
        for c in candidates {
            if footprints.len() >= params.target_buildings {
                break;
            }
            let poly = c.corners();
            if !clear_of_roads(&roads, &grid, &poly, outer + 0.4) {
                continue;
            }
            let clear = footprints.iter().all(|f| {
                (f.centre - c.centre).norm() > f.radius() + c.radius() + 1.5
                    || convex_distance(&f.corners(), &poly) >= 1.5
            });
            if clear {
                footprints.push(c);
            }
        }

        // Heights, towers and looks. Styles cluster in neighbourhoods: a
        // building takes the style of a coarse spatial cell most of the time.
        let style_seed = rng.next_u64() as u32;
        let mut buildings = Vec::with_capacity(footprints.len());
        for (i, mut base) in footprints.into_iter().enumerate() {
            let cell = (base.centre / (2.5 * params.block_size_m)).map(f64::floor);
            let local = super::look::hash3(cell.x as i32, cell.y as i32, style_seed);
            let style = if rng.unit_f64() < 0.6 {
                (local * STYLE_COUNT as f32) as usize
            } else {
                rng.below(STYLE_COUNT)
            };
            let look = BuildingLook::draw(&mut rng, style);
            let span = params.max_floors - params.min_floors + 1;
            let mut floors = params.min_floors + rng.below(span as usize) as u32;
            if rng.unit_f64() < 0.08 {
                floors += params.max_floors / 2 + rng.below(6) as u32;
            }
            base.z_max = f64::from(floors) * f64::from(look.floor_height_m) + 0.6;
            let mut parts = vec![base];
            if rng.unit_f64() < 0.25 && base.half_extents.min() > 5.0 {
                let shrink = uniform(&mut rng, 0.5, 0.8);
                let half = base.half_extents * shrink;
                let (s, c) = base.yaw.sin_cos();
                // Set back towards the rear (away from the street side is +y or -y).
                let back =
                    (base.half_extents.y - half.y) * if rng.unit_f64() < 0.5 { 1.0 } else { -1.0 };
                let centre = base.centre + Vector2::new(-s, c) * back * 0.8;
                let extra = 2 + rng.below(6) as u32;
                parts.push(BoxPart {
                    centre,
                    half_extents: half,
                    yaw: base.yaw,
                    z_min: base.z_max,
                    z_max: base.z_max + f64::from(extra) * f64::from(look.floor_height_m) + 0.6,
                });
            }
            buildings.push(Building {
                label: FIRST_BUILDING + i as LabelId,
                parts,
                look,
            });
        }

        // Trees and poles along the sidewalks.
        let mut trees = Vec::new();
        let mut poles = Vec::new();
        for s in 0..roads.segments.len() {
            let (a, b) = roads.segment(s);
            let len = (b - a).norm();
            let dir = (b - a) / len;
            let normal = Vector2::new(-dir.y, dir.x);
            for side in [1.0, -1.0] {
                let mut t = outer + uniform(&mut rng, 0.0, params.tree_spacing_m);
                while t < len - outer {
                    let lateral = hw + roads.sidewalk_width_m * uniform(&mut rng, 0.55, 0.75);
                    let p = a + dir * t + normal * side * lateral;
                    let crown = uniform(&mut rng, 1.4, 2.6);
                    let trunk = uniform(&mut rng, 2.6, 3.6);
                    t += params.tree_spacing_m * uniform(&mut rng, 0.6, 1.4);
                    if free_spot(&roads, &grid, &buildings, &p, hw + 0.8, crown + 0.3) {
                        let green = uniform(&mut rng, 0.8, 1.2) as f32;
                        trees.push(Tree {
                            position: p,
                            trunk_height_m: trunk,
                            trunk_radius_m: uniform(&mut rng, 0.12, 0.22),
                            crown_radius_m: crown,
                            colour: [0.16 * green, 0.34 * green, 0.11],
                        });
                    }
                }
                let mut t = outer + uniform(&mut rng, 0.0, params.pole_spacing_m);
                while t < len - outer {
                    let p = a + dir * t + normal * side * (hw + 0.35);
                    t += params.pole_spacing_m * uniform(&mut rng, 0.8, 1.2);
                    let clear_of_trees = trees
                        .iter()
                        .all(|tr| (tr.position - p).norm() > tr.crown_radius_m + 0.5);
                    if clear_of_trees && free_spot(&roads, &grid, &buildings, &p, hw + 0.3, 1.0) {
                        poles.push(Pole {
                            position: p,
                            height_m: uniform(&mut rng, 6.5, 8.5),
                            arm_direction: -normal * side,
                        });
                    }
                }
            }
        }

        let elevation = uniform(&mut rng, 38.0, 55.0).to_radians();
        let azimuth = uniform(&mut rng, 0.0, 360.0).to_radians();
        let lighting = Lighting {
            sun: Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            ),
            ambient: 0.5,
            diffuse: 0.6,
            shadows: true,
        };
        let mut city = Self {
            params: params.clone(),
            seed,
            roads,
            buildings,
            trees,
            poles,
            cars: Vec::new(),
            lighting,
        };
        city.cars = city.parked_cars(seed);
        Ok(city)
    }

    /// Parked cars drawn with their own seed: the database and the query
    /// sets see different cars in the same kind of places.
    pub fn parked_cars(&self, seed: u64) -> Vec<Car> {
        const PALETTE: [Colour; 8] = [
            [0.85, 0.85, 0.85],
            [0.08, 0.08, 0.09],
            [0.55, 0.56, 0.58],
            [0.60, 0.08, 0.07],
            [0.10, 0.18, 0.45],
            [0.12, 0.30, 0.18],
            [0.30, 0.30, 0.32],
            [0.80, 0.65, 0.10],
        ];
        let mut rng = Rng::fork(seed, 2);
        let roads = &self.roads;
        let hw = roads.half_width();
        let outer = roads.outer_half_width();
        let grid = SegmentGrid::new(roads, outer + 30.0);
        let mut cars = Vec::new();
        for s in 0..roads.segments.len() {
            let (a, b) = roads.segment(s);
            let len = (b - a).norm();
            let dir = (b - a) / len;
            let normal = Vector2::new(-dir.y, dir.x);
            let yaw = dir.y.atan2(dir.x);
            for side in [1.0, -1.0] {
                let mut t = outer + 4.0 + uniform(&mut rng, 0.0, 4.0);
                while t < len - outer - 4.0 {
                    let length = uniform(&mut rng, 3.9, 4.9);
                    let width = uniform(&mut rng, 1.7, 1.9);
                    let centre = a + dir * (t + 0.5 * length) + normal * side * (hw - 1.15);
                    t += length + uniform(&mut rng, 1.0, 7.0);
                    if rng.unit_f64() >= self.params.car_occupancy {
                        continue;
                    }
                    // Not in another road's carriageway (intersections, diagonals).
                    let in_other = grid.near(&centre).iter().any(|&o| {
                        let (oa, ob) = roads.segment(o as usize);
                        o as usize != s && point_segment(&centre, &oa, &ob).0 < hw + 2.5
                    });
                    if in_other {
                        continue;
                    }
                    let colour = PALETTE[rng.below(PALETTE.len())];
                    let height = uniform(&mut rng, 1.4, 1.6);
                    let body = BoxPart {
                        centre,
                        half_extents: Vector2::new(0.5 * length, 0.5 * width),
                        yaw,
                        z_min: 0.15,
                        z_max: 0.55 * height + 0.15,
                    };
                    let cabin = BoxPart {
                        centre: centre - dir * 0.05 * length,
                        half_extents: Vector2::new(0.28 * length, 0.44 * width),
                        yaw,
                        z_min: body.z_max,
                        z_max: height,
                    };
                    cars.push(Car {
                        body,
                        cabin,
                        colour,
                    });
                }
            }
        }
        cars
    }

    /// The label table: the seven classes, then one instance per building.
    pub fn label_table(&self) -> LabelTable {
        let mut labels: Vec<Label> = CLASS_NAMES
            .iter()
            .enumerate()
            .map(|(i, name)| Label {
                id: i as LabelId,
                name: (*name).to_string(),
                class: (*name).to_string(),
                is_instance: false,
                ignore: false,
            })
            .collect();
        for b in &self.buildings {
            labels.push(Label {
                id: b.label,
                name: format!("building_{:04}", b.label - FIRST_BUILDING),
                class: "building".to_string(),
                is_instance: true,
                ignore: false,
            });
        }
        LabelTable { labels }
    }

    /// The building with label `label`, if any.
    pub fn building(&self, label: LabelId) -> Option<&Building> {
        let i = usize::from(label.checked_sub(FIRST_BUILDING)?);
        self.buildings.get(i)
    }
}

fn free_spot(
    roads: &RoadNetwork,
    grid: &SegmentGrid,
    buildings: &[Building],
    p: &Vector2<f64>,
    road_clearance: f64,
    building_clearance: f64,
) -> bool {
    let off_road = grid.near(p).iter().all(|&o| {
        let (a, b) = roads.segment(o as usize);
        // Also keeps trees and poles out of intersections and diagonals.
        point_segment(p, &a, &b).0 >= road_clearance - 1e-9
    });
    off_road
        && buildings.iter().all(|b| {
            b.parts
                .iter()
                .all(|part| !part.contains_xy(p, building_clearance))
        })
}
