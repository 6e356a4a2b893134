//! Seeded synthetic inputs shared by the `map_*` tests and the
//! `write_gmap_fixture` example: a few box-shaped buildings far from the
//! origin (as in a GPS-aligned city), sampled on their faces.
#![allow(dead_code)]

use gucr_core::map::Cuboid;
use gucr_core::nalgebra::Vector3;
use gucr_core::rng::Rng;
use gucr_core::{Label, LabelTable, PointCloud};

/// Where the synthetic city lies (metres), so that precision far from the
/// origin is exercised.
pub const CITY_ORIGIN: [f64; 3] = [1200.0, -3400.0, 0.0];

/// Labels: classes `sky`, `road`, `car`, then instances `building_000..004`.
/// `building_004` (id 7) gets no points.
pub fn labels() -> LabelTable {
    let class = |id: u16, name: &str| Label {
        id,
        name: name.into(),
        class: name.into(),
        is_instance: false,
        ignore: false,
    };
    let mut labels = vec![class(0, "sky"), class(1, "road"), class(2, "car")];
    for k in 0..5u16 {
        labels.push(Label {
            id: 3 + k,
            name: format!("building_{k:03}"),
            class: "building".into(),
            is_instance: true,
            ignore: false,
        });
    }
    LabelTable { labels }
}

/// The true boxes of the four buildings with points (labels 3..=6).
pub fn true_boxes() -> Vec<Cuboid> {
    let o = Vector3::from(CITY_ORIGIN);
    vec![
        Cuboid {
            label: 3,
            centre: o + Vector3::new(0.0, 0.0, 9.0),
            half_extents: Vector3::new(12.0, 5.0, 9.0),
            yaw: 0.4,
        },
        Cuboid {
            label: 4,
            centre: o + Vector3::new(40.0, 10.0, 15.0),
            half_extents: Vector3::new(8.0, 6.5, 15.0),
            yaw: -1.2,
        },
        Cuboid {
            label: 5,
            centre: o + Vector3::new(-35.0, 25.0, 4.0),
            half_extents: Vector3::new(20.0, 3.0, 4.0),
            yaw: 1.5,
        },
        Cuboid {
            label: 6,
            centre: o + Vector3::new(5.0, -40.0, 6.0),
            half_extents: Vector3::new(7.0, 4.0, 6.0),
            yaw: 0.0,
        },
    ]
}

/// `n` points uniform over the box's six faces (by area), plus its eight corners.
pub fn box_surface_points(rng: &mut Rng, c: &Cuboid, n: usize) -> Vec<Vector3<f64>> {
    let h = c.half_extents;
    let areas = [
        h.y * h.z,
        h.y * h.z,
        h.x * h.z,
        h.x * h.z,
        h.x * h.y,
        h.x * h.y,
    ];
    let total: f64 = areas.iter().sum();
    let mut out: Vec<Vector3<f64>> = c.corners().to_vec();
    for _ in 0..n {
        let mut pick = rng.unit_f64() * total;
        let mut face = 0;
        while face < 5 && pick >= areas[face] {
            pick -= areas[face];
            face += 1;
        }
        let mut q = Vector3::new(
            (2.0 * rng.unit_f64() - 1.0) * h.x,
            (2.0 * rng.unit_f64() - 1.0) * h.y,
            (2.0 * rng.unit_f64() - 1.0) * h.z,
        );
        let axis = face / 2;
        q[axis] = if face % 2 == 0 { -h[axis] } else { h[axis] };
        out.push(c.world_from_local(&q));
    }
    out
}

/// The labelled cloud: each true box's surface (`per_box` points each, plus
/// corners), some road points (a class) in between.
pub fn city_cloud(seed: u64, per_box: usize) -> PointCloud {
    let mut rng = Rng::new(seed);
    let mut cloud = PointCloud::default();
    for b in true_boxes() {
        for p in box_surface_points(&mut rng, &b, per_box) {
            cloud.positions.push(p.cast::<f32>());
            cloud.colours.push([(b.label * 40) as u8, 128, 200]);
            cloud.labels.push(b.label);
        }
    }
    for _ in 0..per_box {
        let p = Vector3::new(
            CITY_ORIGIN[0] + (rng.unit_f64() - 0.5) * 100.0,
            CITY_ORIGIN[1] + (rng.unit_f64() - 0.5) * 100.0,
            0.0,
        );
        cloud.positions.push(p.cast::<f32>());
        cloud.colours.push([90, 90, 90]);
        cloud.labels.push(1);
    }
    cloud
}
