//! `gucr targets`: a dataset whose training targets are ray cast from a
//! cuboid map. On the tiny synthetic city: every target lies on the surface
//! of the cuboid of its pixel's own instance, nothing else has a target, the
//! images are the source's, and the trainer-facing reader (scene
//! coordinates from depth) gives those points back.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::dataset::Dataset;
use gucr_core::map::{Cuboid, GMap, cuboid_targets};
use gucr_core::nalgebra::Vector3;

fn gucr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "gucr failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 test path")
}

/// The tiny city (seed 7) and its cuboid map, made once per test.
fn city(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("targets_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("the test folder");
    ok(&gucr(&[
        "synth",
        "--preset",
        "tiny",
        "--seed",
        "7",
        "--out",
        p(&dir),
    ]));
    ok(&gucr(&[
        "map",
        "build",
        p(&dir.join("database")),
        "--cuboids",
        "--out",
        p(&dir.join("cuboids.gmap")),
    ]));
    dir
}

/// Distance of `point` from the surface of `c` (negative: how far inside).
fn surface_distance(c: &Cuboid, point: &Vector3<f64>) -> f64 {
    let local = c.local_from_world(point);
    let outside = (0..3)
        .map(|k| (local[k].abs() - c.half_extents[k]).max(0.0).powi(2))
        .sum::<f64>()
        .sqrt();
    if outside > 0.0 {
        outside
    } else {
        -(0..3)
            .map(|k| c.half_extents[k] - local[k].abs())
            .fold(f64::INFINITY, f64::min)
    }
}

#[test]
fn targets_lie_on_the_cuboid_of_the_pixels_own_instance() {
    let dir = city("surface");
    let out = dir.join("database_cuboid_targets");
    let run = gucr(&[
        "targets",
        p(&dir.join("database")),
        "--map",
        p(&dir.join("cuboids.gmap")),
        "--out",
        p(&out),
    ]);
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("40 frames"), "{stdout}");

    let map = GMap::open(dir.join("cuboids.gmap")).expect("the map");
    let cuboids = map.cuboids().expect("cuboids").to_vec();
    let source = Dataset::open(dir.join("database")).expect("the source");
    let made = Dataset::open(&out).expect("the new dataset opens");
    assert_eq!(made.len(), source.len());
    assert_eq!(made.camera(), source.camera());
    assert_eq!(made.labels(), source.labels());
    for (a, b) in made.frames().iter().zip(source.frames()) {
        assert_eq!(a.name, b.name);
        // poses.json is rewritten: equal up to the quaternion round trip.
        assert!(a.camera_from_world.rotation_error_deg(&b.camera_from_world) < 1e-9);
        assert!((a.camera_from_world.translation - b.camera_from_world.translation).norm() < 1e-12);
    }
    assert_eq!(made.info().image_format, source.info().image_format);
    assert!(made.info().point_cloud.is_some(), "points.ply kept");
    assert_eq!(made.info().generator["targets"]["from"], "cuboids");
    assert_eq!(made.info().generator["seed"], 7, "source provenance kept");

    let (mut on_surface, mut differs_from_cloud) = (0usize, 0usize);
    for i in (0..made.len()).step_by(7) {
        assert_eq!(made.load_rgb(i).unwrap(), source.load_rgb(i).unwrap());
        let labels = made.load_labels(i).unwrap();
        assert_eq!(labels, source.load_labels(i).unwrap());
        let coords = made.load_scene_coordinates(i).unwrap();
        let cloud_coords = source.load_scene_coordinates(i).unwrap();
        let pose = made.frames()[i].camera_from_world;
        let direct = cuboid_targets(made.camera(), &pose, &labels.data, &cuboids).unwrap();
        let centre = pose.centre_in_world();
        for (k, (xyz, &label)) in coords.data.iter().zip(&labels.data).enumerate() {
            let own = cuboids.iter().find(|c| c.label == label);
            if !xyz[0].is_finite() {
                assert!(
                    !direct.coords[k][0].is_finite(),
                    "frame {i} pixel {k}: the ray cast has a target, the dataset none"
                );
                continue;
            }
            let c = own.unwrap_or_else(|| {
                panic!("frame {i} pixel {k}: label {label} has no cuboid but a target")
            });
            let point = Vector3::new(f64::from(xyz[0]), f64::from(xyz[1]), f64::from(xyz[2]));
            let range = (point - centre).norm();
            // Log16 depth: a relative step of 1.76e-4, rounding to half of it.
            let tolerance = 1e-4 * range + 1e-3;
            let d = surface_distance(c, &point);
            assert!(
                d.abs() < tolerance,
                "frame {i} pixel {k}: {d} m from the surface of the cuboid of instance {label}"
            );
            let want = direct.coords[k];
            let gap = (0..3)
                .map(|a| (f64::from(want[a]) - point[a]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                gap < tolerance,
                "frame {i} pixel {k}: {gap} m from the ray cast"
            );
            on_surface += 1;
            let cloud = cloud_coords.data[k];
            if cloud[0].is_finite() {
                let g = (0..3)
                    .map(|a| f64::from(cloud[a] - xyz[a]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if g > 0.05 {
                    differs_from_cloud += 1;
                }
            }
        }
    }
    assert!(on_surface > 1000, "only {on_surface} targets checked");
    // The synthetic buildings have roofs and facades beyond their cuboids'
    // faces: some targets must differ from the rendered truth, or the
    // command copied the source depth.
    assert!(
        differs_from_cloud > 0,
        "every cuboid target equals the rendered depth"
    );
}

#[test]
fn targets_refuses_maps_without_cuboids_and_existing_outputs() {
    let dir = city("errors");
    let map = GMap::open(dir.join("cuboids.gmap")).expect("the map");
    let bare = GMap::builder(map.labels(), *map.camera(), map.instances())
        .build()
        .expect("a map without cuboids");
    let bare_path = dir.join("bare.gmap");
    bare.write(&bare_path).expect("write");
    let out = dir.join("t");
    let run = gucr(&[
        "targets",
        p(&dir.join("database")),
        "--map",
        p(&bare_path),
        "--out",
        p(&out),
    ]);
    assert_eq!(run.status.code(), Some(1));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("holds no cuboids"), "{err}");
    assert!(err.contains("gucr map build"), "{err}");
    assert!(err.contains("--cuboids"), "{err}");
    assert!(!out.exists(), "nothing written");

    let (database, cuboid_map) = (dir.join("database"), dir.join("cuboids.gmap"));
    let args = [
        "targets",
        p(&database),
        "--map",
        p(&cuboid_map),
        "--out",
        p(&out),
        "--quiet",
    ];
    ok(&gucr(&args));
    let again = gucr(&args);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
    let mut with = args.to_vec();
    with.push("--overwrite");
    ok(&gucr(&with));
    Dataset::open(&out).expect("the replaced dataset opens");

    let into_source = gucr(&[
        "targets",
        p(&dir.join("database")),
        "--map",
        p(&dir.join("cuboids.gmap")),
        "--out",
        p(&dir.join("database")),
        "--overwrite",
    ]);
    assert_eq!(into_source.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&into_source.stderr).contains("is the source dataset"));
    Dataset::open(dir.join("database")).expect("the source is untouched");
}
