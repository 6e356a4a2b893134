//! Drives through the city: a route over every road segment and camera poses
//! along it.
//!
//! The route is a walk over the road graph that takes an unvisited segment
//! whenever it can and otherwise the shortest way to the nearest one, until
//! every segment has been driven. Poses are sampled by arc length: the camera
//! sits in the right-hand lane at a fixed height, looks along the (smoothed)
//! direction of travel, and wobbles by a small smooth yaw/pitch/roll jitter
//! that is a function of arc length, so a query halfway between two database
//! frames has a pose halfway between theirs.

use nalgebra::{Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::city::RoadNetwork;
use crate::rigid::Pose;
use crate::rng::Rng;

/// How the camera is carried along the route.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraRig {
    /// Height above the road, metres.
    pub height_m: f64,
    /// Offset to the right of the road centre line, metres.
    pub lateral_m: f64,
    /// Amplitude of the yaw jitter, degrees.
    pub yaw_jitter_deg: f64,
    /// Amplitude of the pitch and roll jitter, degrees.
    pub tilt_jitter_deg: f64,
    /// Half-length of the window that smooths the heading through turns, metres.
    pub smoothing_m: f64,
}

impl Default for CameraRig {
    fn default() -> Self {
        Self {
            height_m: 2.5,
            lateral_m: 1.6,
            yaw_jitter_deg: 3.0,
            tilt_jitter_deg: 0.7,
            smoothing_m: 5.0,
        }
    }
}

/// A polyline through road intersections, parametrised by arc length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Route {
    /// Points in driving order (world x/y metres).
    pub points: Vec<Vector2<f64>>,
    cumulative: Vec<f64>,
}

impl Route {
    /// A route from a polyline.
    pub fn from_points(points: Vec<Vector2<f64>>) -> Self {
        let mut cumulative = Vec::with_capacity(points.len());
        let mut s = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                s += (p - points[i - 1]).norm();
            }
            cumulative.push(s);
        }
        Self { points, cumulative }
    }

    /// A walk over every segment of the network (see the module docs).
    pub fn covering(roads: &RoadNetwork, rng: &mut Rng) -> Self {
        let n = roads.nodes.len();
        let mut adjacency: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        for (s, &[a, b]) in roads.segments.iter().enumerate() {
            adjacency[a].push((b, s));
            adjacency[b].push((a, s));
        }
        let mut visited = vec![false; roads.segments.len()];
        let mut remaining = roads.segments.len();
        if n == 0 {
            return Self::from_points(Vec::new());
        }
        let mut current = rng.below(n);
        let mut previous: Option<usize> = None;
        let mut path = vec![current];
        while remaining > 0 {
            let fresh: Vec<(usize, usize)> = adjacency[current]
                .iter()
                .copied()
                .filter(|&(_, s)| !visited[s])
                .collect();
            if !fresh.is_empty() {
                // Prefer going straight on among the fresh segments.
                let heading = previous.map(|p| (roads.nodes[current] - roads.nodes[p]).normalize());
                let pick = if let (Some(h), true) = (heading, rng.unit_f64() < 0.6) {
                    *fresh
                        .iter()
                        .max_by(|x, y| {
                            let dx = (roads.nodes[x.0] - roads.nodes[current])
                                .normalize()
                                .dot(&h);
                            let dy = (roads.nodes[y.0] - roads.nodes[current])
                                .normalize()
                                .dot(&h);
                            dx.total_cmp(&dy)
                        })
                        .unwrap_or(&fresh[0])
                } else {
                    fresh[rng.below(fresh.len())]
                };
                visited[pick.1] = true;
                remaining -= 1;
                previous = Some(current);
                current = pick.0;
                path.push(current);
                continue;
            }
            // Dijkstra to the nearest node with an unvisited segment.
            let Some(way) = shortest_to_unvisited(roads, &adjacency, &visited, current) else {
                break;
            };
            for node in way.into_iter().skip(1) {
                previous = Some(current);
                current = node;
                path.push(node);
            }
        }
        Self::from_points(path.iter().map(|&i| roads.nodes[i]).collect())
    }

    /// Total length, metres.
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    /// The point at arc length `s` (clamped to the route).
    pub fn point_at(&self, s: f64) -> Vector2<f64> {
        match self.points.len() {
            0 => Vector2::zeros(),
            1 => self.points[0],
            _ => {
                let s = s.clamp(0.0, self.length());
                let i = self
                    .cumulative
                    .partition_point(|&c| c <= s)
                    .clamp(1, self.points.len() - 1);
                let (s0, s1) = (self.cumulative[i - 1], self.cumulative[i]);
                let t = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
                self.points[i - 1] + (self.points[i] - self.points[i - 1]) * t
            }
        }
    }

    /// The unit direction of travel at `s`, smoothed over `±half_window`.
    pub fn heading_at(&self, s: f64, half_window: f64) -> Vector2<f64> {
        let d = self.point_at(s + half_window) - self.point_at(s - half_window);
        if d.norm() > 0.5 * half_window {
            return d.normalize();
        }
        // A U-turn (or the very end): use the local segment.
        for eps in [0.5, 2.0, 8.0] {
            let d = self.point_at(s + eps) - self.point_at(s);
            if d.norm() > 1e-6 {
                return d.normalize();
            }
            let d = self.point_at(s) - self.point_at(s - eps);
            if d.norm() > 1e-6 {
                return d.normalize();
            }
        }
        Vector2::x()
    }
}

fn shortest_to_unvisited(
    roads: &RoadNetwork,
    adjacency: &[Vec<(usize, usize)>],
    visited: &[bool],
    start: usize,
) -> Option<Vec<usize>> {
    let n = roads.nodes.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    let mut done = vec![false; n];
    dist[start] = 0.0;
    loop {
        let mut u = usize::MAX;
        let mut best = f64::INFINITY;
        for i in 0..n {
            if !done[i] && dist[i] < best {
                best = dist[i];
                u = i;
            }
        }
        if u == usize::MAX {
            return None;
        }
        done[u] = true;
        if adjacency[u].iter().any(|&(_, s)| !visited[s]) {
            let mut way = vec![u];
            while way[way.len() - 1] != start {
                way.push(prev[way[way.len() - 1]]);
            }
            way.reverse();
            return Some(way);
        }
        for &(v, _) in &adjacency[u] {
            let d = best + (roads.nodes[v] - roads.nodes[u]).norm();
            if d < dist[v] {
                dist[v] = d;
                prev[v] = u;
            }
        }
    }
}

/// A smooth function of arc length giving yaw, pitch and roll offsets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Jitter {
    phases: [f64; 9],
    yaw_rad: f64,
    tilt_rad: f64,
}

impl Jitter {
    /// A jitter with random phases and the rig's amplitudes.
    pub fn new(rng: &mut Rng, rig: &CameraRig) -> Self {
        let mut phases = [0.0; 9];
        for p in &mut phases {
            *p = rng.unit_f64() * std::f64::consts::TAU;
        }
        Self {
            phases,
            yaw_rad: rig.yaw_jitter_deg.to_radians(),
            tilt_rad: rig.tilt_jitter_deg.to_radians(),
        }
    }

    /// `(yaw, pitch, roll)` in radians at arc length `s`.
    pub fn at(&self, s: f64) -> (f64, f64, f64) {
        let wave = |k: usize| {
            let p = &self.phases[3 * k..3 * k + 3];
            0.5 * (s * std::f64::consts::TAU / 37.0 + p[0]).sin()
                + 0.3 * (s * std::f64::consts::TAU / 83.0 + p[1]).sin()
                + 0.2 * (s * std::f64::consts::TAU / 11.0 + p[2]).sin()
        };
        (
            self.yaw_rad * wave(0),
            self.tilt_rad * wave(1),
            self.tilt_rad * wave(2),
        )
    }
}

/// The `camera_from_world` rotation of a level camera looking along world
/// heading `yaw` (radians from +x towards +y), then pitched up by `pitch`
/// and rolled by `roll`.
pub fn camera_rotation(yaw: f64, pitch: f64, roll: f64) -> Rotation3<f64> {
    let (s, c) = yaw.sin_cos();
    // Rows: camera x (right), y (down), z (forward) in world coordinates.
    let base = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        s, -c, 0.0, //
        0.0, 0.0, -1.0, //
        c, s, 0.0,
    ));
    // Pitch about camera x (positive looks up: forward tilts towards -y), roll about z.
    let tilt = Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), -pitch);
    tilt * base
}

/// The pose at arc length `s` with extra lateral/height/yaw offsets.
pub fn pose_at(
    route: &Route,
    s: f64,
    rig: &CameraRig,
    jitter: &Jitter,
    extra_lateral_m: f64,
    extra_height_m: f64,
    extra_yaw: f64,
) -> Pose {
    let heading = route.heading_at(s, rig.smoothing_m);
    let right = Vector2::new(heading.y, -heading.x);
    let p = route.point_at(s) + right * (rig.lateral_m + extra_lateral_m);
    let (dyaw, pitch, roll) = jitter.at(s);
    let yaw = heading.y.atan2(heading.x) + dyaw + extra_yaw;
    let centre = Vector3::new(p.x, p.y, rig.height_m + extra_height_m);
    Pose::from_centre(camera_rotation(yaw, pitch, roll), centre)
}

/// Arc lengths of `n` database frames spread uniformly over the route.
pub fn database_stations(route: &Route, n: usize) -> Vec<f64> {
    let step = route.length() / n.max(1) as f64;
    (0..n).map(|i| (i as f64 + 0.5) * step).collect()
}

/// Arc lengths of `m` query frames, each halfway between two consecutive
/// database frames (of `n`), spread uniformly over the route.
pub fn query_stations(route: &Route, n: usize, m: usize) -> Vec<f64> {
    let step = route.length() / n.max(1) as f64;
    let gaps = n.saturating_sub(1).max(1);
    (0..m)
        .map(|j| {
            let k = ((j as f64 + 0.5) * gaps as f64 / m as f64).floor() as usize;
            (k.min(gaps - 1) as f64 + 1.0) * step
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_zero_matches_the_project_convention() {
        let r = camera_rotation(0.0, 0.0, 0.0);
        let m = r.matrix();
        let expected = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        assert!((m - expected).abs().max() < 1e-12);
        // Heading +y: forward (camera z) is world +y.
        let r = camera_rotation(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let forward = r.inverse() * Vector3::z();
        assert!((forward - Vector3::y()).norm() < 1e-12);
        // Positive pitch looks up.
        let r = camera_rotation(0.0, 0.1, 0.0);
        let forward = r.inverse() * Vector3::z();
        assert!(forward.z > 0.09);
    }

    #[test]
    fn stations_interleave() {
        let route = Route::from_points(vec![Vector2::zeros(), Vector2::new(100.0, 0.0)]);
        let db = database_stations(&route, 10);
        let q = query_stations(&route, 10, 5);
        for s in &q {
            let k = db.iter().position(|d| d > s).unwrap();
            assert!(k > 0);
            assert!((s - 0.5 * (db[k] + db[k - 1])).abs() < 1e-9);
        }
    }
}
