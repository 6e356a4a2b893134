//! Rendering of the synthetic city: geometry of every pixel, labels,
//! determinism and the `missing` query set.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use gucr_core::Camera;
use gucr_core::dataset::Dataset;
use gucr_core::labels::LabelId;
use gucr_core::nalgebra::{Vector2, Vector3};
use gucr_core::synth::city::{
    BoxPart, CAR, City, FIRST_BUILDING, GROUND, POLE, ROAD, SIDEWALK, SKY, TREE,
};
use gucr_core::synth::{self, Preset, RenderOptions, Scene, SynthConfig};

fn tiny() -> (SynthConfig, City) {
    let config = Preset::Tiny.config();
    let city = City::generate(&config.city, 7).expect("test setup");
    (config, city)
}

/// Whether `p` lies on the surface of `part` (within `eps` metres).
fn on_box_surface(part: &BoxPart, p: &Vector3<f64>, eps: f64) -> bool {
    let xy = Vector2::new(p.x, p.y);
    let inside_grown =
        part.contains_xy(&xy, eps) && p.z >= part.z_min - eps && p.z <= part.z_max + eps;
    let inside_shrunk =
        part.contains_xy(&xy, -eps) && p.z > part.z_min + eps && p.z < part.z_max - eps;
    inside_grown && !inside_shrunk
}

#[test]
fn every_pixel_lies_on_the_surface_it_hit_and_depth_is_distance() {
    let (config, city) = tiny();
    let (_, poses) = synth::plan_poses(&city, &config, 7);
    let scene = Scene::new(&city, &city.cars, &[]).unwrap();
    let camera = Camera::equirectangular(96, 48);
    let mut seen_classes = BTreeSet::new();
    let mut checked_buildings = 0usize;
    for pose in poses.database.iter().step_by(7) {
        let frame = scene.render(&camera, pose, &RenderOptions::default());
        let centre = pose.centre_in_world();
        for row in 0..camera.height() {
            for col in 0..camera.width() {
                let label = *frame.labels.get(col, row);
                let depth = *frame.depth.get(col, row);
                let sc = frame.scene_coordinates.get(col, row);
                seen_classes.insert(label.min(FIRST_BUILDING));
                if label == SKY {
                    assert_eq!(depth, 0.0);
                    assert!(sc.iter().all(|v| v.is_nan()));
                    continue;
                }
                let p = Vector3::new(f64::from(sc[0]), f64::from(sc[1]), f64::from(sc[2]));
                let offset = p - centre;
                // Depth is the distance from the camera centre (f32 storage).
                assert!(
                    (offset.norm() - f64::from(depth)).abs() < 1e-3 + 1e-6 * f64::from(depth),
                    "pixel ({col}, {row}): |X - C| = {} but depth {depth}",
                    offset.norm()
                );
                // The point is on the ray through this pixel centre.
                let in_camera = pose.rotation * offset;
                let expected = camera.bearing_from_pixel_index(col, row);
                assert!(
                    (in_camera.normalize() - expected).norm() < 1e-5,
                    "pixel ({col}, {row}) bearing mismatch"
                );
                let back = camera.pixel_from_bearing(in_camera).unwrap();
                assert!(
                    (back - Vector2::new(f64::from(col) + 0.5, f64::from(row) + 0.5)).norm() < 1e-3
                );
                // ... and on a surface of the labelled object.
                match label {
                    ROAD | SIDEWALK | GROUND => assert!(p.z.abs() < 1e-4, "ground at z={}", p.z),
                    TREE | POLE | CAR => assert!(p.z > -1e-4),
                    _ => {
                        let building = city.building(label).expect("label of a building");
                        assert!(
                            building
                                .parts
                                .iter()
                                .any(|part| on_box_surface(part, &p, 2e-3)),
                            "pixel ({col}, {row}) labelled {label} at {p:?} is not on that building"
                        );
                        checked_buildings += 1;
                    }
                }
            }
        }
    }
    assert!(
        checked_buildings > 500,
        "only {checked_buildings} building pixels"
    );
    for class in [SKY, ROAD, SIDEWALK, GROUND, FIRST_BUILDING] {
        assert!(
            seen_classes.contains(&class),
            "class {class} never seen: {seen_classes:?}"
        );
    }
}

#[test]
fn building_labels_are_unique_instances() {
    let (_, city) = tiny();
    let table = city.label_table();
    // Dense ids, classes first, then one instance per building.
    for (i, l) in table.labels.iter().enumerate() {
        assert_eq!(usize::from(l.id), i);
        assert_eq!(l.is_instance, l.id >= FIRST_BUILDING);
    }
    assert_eq!(
        table.len(),
        usize::from(FIRST_BUILDING) + city.buildings.len()
    );
    assert!(
        (8..=12).contains(&city.buildings.len()),
        "{}",
        city.buildings.len()
    );
    let names: BTreeSet<_> = table.labels.iter().map(|l| l.name.clone()).collect();
    assert_eq!(names.len(), table.len());
    // No two buildings overlap, so a point on one building is on no other.
    for (i, a) in city.buildings.iter().enumerate() {
        assert_eq!(a.label, FIRST_BUILDING + i as LabelId);
        for b in &city.buildings[i + 1..] {
            for pa in &a.parts {
                for corner in pa.corners() {
                    assert!(b.parts.iter().all(|pb| !pb.contains_xy(&corner, 0.5)));
                }
            }
        }
    }
    // Looks differ between buildings.
    let facades: BTreeSet<String> = city
        .buildings
        .iter()
        .map(|b| format!("{:?}", b.look.facade))
        .collect();
    assert_eq!(facades.len(), city.buildings.len());
}

#[test]
fn the_same_seed_gives_the_same_city_and_another_seed_another() {
    let config = Preset::Tiny.config();
    let a = City::generate(&config.city, 3).unwrap();
    let b = City::generate(&config.city, 3).unwrap();
    let c = City::generate(&config.city, 4).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.buildings, c.buildings);
}

fn all_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("test setup") {
            let path = entry.expect("test setup").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path
                    .strip_prefix(root)
                    .expect("test setup")
                    .display()
                    .to_string();
                out.push((rel, std::fs::read(&path).expect("test setup")));
            }
        }
    }
    out.sort();
    out
}

fn small_tiny_config() -> SynthConfig {
    let mut config = Preset::Tiny.config().with_resolution(64, 32);
    config.database_frames = 12;
    config.query_frames = 8;
    config
}

#[test]
fn generation_is_byte_for_byte_deterministic() {
    let dir = tempdir("determinism");
    let config = small_tiny_config();
    let a = synth::generate(&config, 11, &dir.join("a"), &|_, _| {}).unwrap();
    let b = synth::generate(&config, 11, &dir.join("b"), &|_, _| {}).unwrap();
    assert_eq!(a.bytes, b.bytes);
    let (fa, fb) = (all_files(&dir.join("a")), all_files(&dir.join("b")));
    assert!(fa.len() > 4 * 3 * 8, "{} files", fa.len());
    assert_eq!(fa.len(), fb.len());
    for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between two runs with the same seed");
    }
    let c = synth::generate(&config, 12, &dir.join("c"), &|_, _| {}).unwrap();
    let fc = all_files(&dir.join("c"));
    let rgb = |f: &[(String, Vec<u8>)]| {
        f.iter()
            .find(|(n, _)| n.ends_with("images/000003.png"))
            .unwrap()
            .1
            .clone()
    };
    assert_ne!(rgb(&fa), rgb(&fc));
    assert_eq!(c.sets.len(), 5, "database, track, missing, othercam, yaw");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_missing_set_lacks_the_removed_buildings() {
    let dir = tempdir("missing");
    let mut config = small_tiny_config().with_resolution(128, 64);
    config.query_frames = 12;
    let summary = synth::generate(&config, 7, &dir, &|_, _| {}).unwrap();
    let removed: BTreeSet<LabelId> = summary.removed_buildings.iter().copied().collect();
    assert_eq!(removed.len(), 2, "20% of 10 buildings");
    let track = Dataset::open(dir.join("queries/track")).unwrap();
    let missing = Dataset::open(dir.join("queries/missing")).unwrap();
    assert_eq!(track.len(), missing.len());
    let mut removed_pixels_in_track = 0usize;
    let mut revealed: HashMap<LabelId, usize> = HashMap::new();
    for i in 0..track.len() {
        assert_eq!(
            track.frames()[i].camera_from_world,
            missing.frames()[i].camera_from_world
        );
        let t = track.load_labels(i).unwrap();
        let m = missing.load_labels(i).unwrap();
        for (lt, lm) in t.data.iter().zip(&m.data) {
            assert!(
                !removed.contains(lm),
                "removed building {lm} rendered in the missing set"
            );
            if removed.contains(lt) {
                removed_pixels_in_track += 1;
                *revealed.entry(*lm).or_default() += 1;
            } else if *lt != CAR {
                // Elsewhere nothing changes (the sets share their parked cars).
                assert_eq!(lt, lm);
            }
        }
    }
    assert!(
        removed_pixels_in_track > 100,
        "removed buildings barely visible in track"
    );
    // Where a removed building stood, the ground or what was behind shows.
    assert!(
        revealed
            .keys()
            .any(|l| [GROUND, SIDEWALK, SKY].contains(l) || *l >= FIRST_BUILDING),
        "{revealed:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn database_drive_covers_every_road_and_stays_on_it() {
    let (config, city) = tiny();
    let (route, poses) = synth::plan_poses(&city, &config, 7);
    assert_eq!(poses.database.len(), config.database_frames);
    assert_eq!(poses.track.len(), config.query_frames);
    assert_eq!(poses.othercam.len(), config.query_frames);
    assert_eq!(poses.yaw.len(), config.query_frames);
    assert!(route.length() >= city.roads.total_length() - 1e-6);
    let hw = city.roads.half_width();
    for pose in &poses.database {
        let c = pose.centre_in_world();
        assert!((c.z - config.rig.height_m).abs() < 1e-9);
        let on_road = (0..city.roads.segments.len()).any(|s| {
            let (a, b) = city.roads.segment(s);
            let ab = b - a;
            let t = ((Vector2::new(c.x, c.y) - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (a + ab * t - Vector2::new(c.x, c.y)).norm() < hw
        });
        assert!(on_road, "camera at {c:?} is off the road");
        // The camera is upright: its down axis is close to world -z.
        let down = pose.rotation.inverse() * Vector3::y();
        assert!(down.z < -0.99);
    }
    for (t, o) in poses.track.iter().zip(&poses.othercam) {
        let d = o.centre_in_world() - t.centre_in_world();
        assert!(
            d.z >= config.othercam.height_m[0] - 1e-9 && d.z <= config.othercam.height_m[1] + 1e-9
        );
        let lateral = Vector2::new(d.x, d.y).norm();
        assert!(
            lateral >= config.othercam.lateral_m[0] - 1e-6
                && lateral <= config.othercam.lateral_m[1] + 1e-6
        );
    }
}

#[test]
fn yaw_queries_are_the_track_stations_turned_about_the_vertical() {
    let (config, city) = tiny();
    let (_, poses) = synth::plan_poses(&city, &config, 7);
    let mut turns = Vec::new();
    for (t, y) in poses.track.iter().zip(&poses.yaw) {
        assert!((y.centre_in_world() - t.centre_in_world()).norm() < 1e-9);
        // Still upright (a turn about the world vertical; the rig's pitch and roll jitter is applied
        // in the camera frame, so each down axis leans by up to sqrt(2) jitter and the two differ by
        // up to 2 sqrt(2) jitter), another forward axis.
        let down_t = t.rotation.inverse() * Vector3::y();
        let down_y = y.rotation.inverse() * Vector3::y();
        assert!(down_y.z < -0.99, "{down_y:?}");
        let bound = 2.0 * std::f64::consts::SQRT_2 * config.rig.tilt_jitter_deg.to_radians() + 1e-9;
        assert!(down_t.angle(&down_y) <= bound, "{down_t:?} {down_y:?}");
        let fwd_t = t.rotation.inverse() * Vector3::z();
        let fwd_y = y.rotation.inverse() * Vector3::z();
        turns.push(fwd_t.dot(&fwd_y).clamp(-1.0, 1.0).acos().to_degrees());
    }
    // Uniform over the circle: the turns are spread, not all near zero.
    assert!(turns.iter().any(|&a| a > 90.0), "{turns:?}");
    assert!(turns.iter().any(|&a| a < 90.0), "{turns:?}");
}

fn tempdir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-synth-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn the_drive_passes_every_segment() {
    let (config, city) = tiny();
    let (route, _) = synth::plan_poses(&city, &config, 7);
    for s in 0..city.roads.segments.len() {
        let (a, b) = city.roads.segment(s);
        let mid = (a + b) * 0.5;
        let on_route = route.points.windows(2).any(|w| {
            let ab = w[1] - w[0];
            let len2 = ab.norm_squared();
            if len2 == 0.0 {
                return false;
            }
            let t = ((mid - w[0]).dot(&ab) / len2).clamp(0.0, 1.0);
            (w[0] + ab * t - mid).norm() < 1e-6
        });
        assert!(on_route, "segment {s} is never driven");
    }
}

#[test]
fn map_points_lie_on_their_static_surfaces() {
    let (_, city) = tiny();
    let scene = Scene::new(&city, &[], &[]).unwrap();
    let cloud = synth::points::sample_point_cloud(&city, &scene, 1.0, 0.2, 7);
    assert_eq!(cloud.positions.len(), cloud.labels.len());
    let mut per_building = vec![0usize; city.buildings.len()];
    let mut ground = 0usize;
    for (p, &label) in cloud.positions.iter().zip(&cloud.labels) {
        let p = p.cast::<f64>();
        assert_ne!(label, CAR, "cars are not static");
        assert_ne!(label, SKY);
        if let Some(b) = city.building(label) {
            assert!(
                b.parts.iter().any(|part| on_box_surface(part, &p, 1e-3)),
                "{p:?}"
            );
            per_building[usize::from(label - FIRST_BUILDING)] += 1;
        } else if label == ROAD || label == SIDEWALK {
            assert!(p.z.abs() < 1e-6);
            ground += 1;
        }
    }
    // About one point per square metre of wall and roof.
    for (i, b) in city.buildings.iter().enumerate() {
        let base = b.parts[0];
        let area = 2.0 * (base.half_extents.x + base.half_extents.y) * 2.0 * base.z_max;
        assert!(
            per_building[i] as f64 > 0.7 * area,
            "building {i}: {} points",
            per_building[i]
        );
    }
    assert!(ground > 1000);
    let distinct: BTreeSet<[u8; 3]> = cloud.colours.iter().copied().collect();
    assert!(distinct.len() > 1000, "colours should be textured");
}

#[test]
fn shadows_only_darken_and_change_no_geometry() {
    let (config, city) = tiny();
    let (_, poses) = synth::plan_poses(&city, &config, 7);
    let mut unlit = city.clone();
    unlit.lighting.shadows = false;
    let camera = Camera::equirectangular(96, 48);
    let with = Scene::new(&city, &city.cars, &[]).unwrap();
    let without = Scene::new(&unlit, &city.cars, &[]).unwrap();
    let mut darker = 0usize;
    let mut total = 0usize;
    for pose in poses.database.iter().step_by(10) {
        let a = with.render(&camera, pose, &RenderOptions::default());
        let b = without.render(&camera, pose, &RenderOptions::default());
        assert_eq!(a.labels, b.labels);
        assert_eq!(a.depth, b.depth);
        for (pa, pb) in a.rgb.data.iter().zip(&b.rgb.data) {
            assert!(
                pa.iter().zip(pb).all(|(x, y)| x <= y),
                "{pa:?} brighter than {pb:?}"
            );
            darker += usize::from(pa != pb);
            total += 1;
        }
    }
    assert!(
        darker * 50 > total,
        "only {darker} of {total} pixels in shadow"
    );
}
