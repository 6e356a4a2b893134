//! The synthetic city through the real-data path: a dataset exported to
//! OpenSfM, COLMAP text and COLMAP binary, imported back, compared with
//! what is known (cameras, poses, point labels, targets, the surface).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use gucr_core::dataset::Dataset;
use gucr_core::import::dataset::{
    ConvertError, ExportFormat, ImportOptions, export_dataset, import_dataset,
    target_depth_error_bound,
};
use gucr_core::import::{self};
use gucr_core::labels::LabelTable;
use gucr_core::nalgebra::Vector3;
use gucr_core::synth::{self, City, Preset, Scene};
use gucr_core::targets::{TargetOptions, project_targets};

const SEED: u64 = 7;

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-import-synth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn config() -> synth::SynthConfig {
    let mut config = Preset::Tiny.config();
    config.query_frames = 0;
    config.database_frames = 40;
    config.with_resolution(512, 256)
}

/// Generates the tiny city's database in `dir`.
fn city(dir: &Path) -> Dataset {
    synth::generate(&config(), SEED, dir, &|_, _| {}).expect("test data");
    Dataset::open(dir.join("database")).expect("test data")
}

fn import_back(db: &Dataset, format: ExportFormat, dir: &Path) -> Dataset {
    let r = dir.join("r");
    let summary = export_dataset(db, format, &r).expect("test data");
    assert_eq!(summary.shots, db.len());
    let reconstruction = import::read(&r).expect("test data");
    let table: LabelTable =
        serde_json::from_slice(&std::fs::read(r.join("labels.json")).expect("test data"))
            .expect("test data");
    let options = ImportOptions {
        label_table: Some(table),
        ..ImportOptions::default()
    };
    let out = dir.join("imported");
    let s = import_dataset(
        &reconstruction,
        &r,
        &r.join("labels"),
        &r.join("images"),
        &out,
        &options,
    )
    .expect("test data");
    assert_eq!(s.frames, db.len());
    assert!(!s.label_table_built);
    Dataset::open(out).expect("test data")
}

fn check(db: &Dataset, imported: &Dataset, scene: &Scene, format: ExportFormat) {
    // Cameras and poses.
    assert_eq!(imported.camera(), db.camera(), "{format:?}");
    assert_eq!(imported.labels(), db.labels());
    assert_eq!(imported.len(), db.len());
    for (a, b) in db.frames().iter().zip(imported.frames()) {
        assert_eq!(a.name, b.name);
        let (p, q) = (&a.camera_from_world, &b.camera_from_world);
        assert!(
            p.rotation_error_deg(q).to_radians() < 1e-9,
            "{format:?} {}",
            a.name
        );
        assert!((p.translation - q.translation).norm() < 1e-9, "{format:?}");
    }
    for i in [0, db.len() / 2] {
        assert_eq!(
            imported.load_rgb(i).expect("test data"),
            db.load_rgb(i).expect("test data")
        );
        assert_eq!(
            imported.load_labels(i).expect("test data"),
            db.load_labels(i).expect("test data")
        );
    }

    // Points and their voted labels.
    let truth = db
        .load_point_cloud()
        .expect("test data")
        .expect("test data");
    let cloud = imported
        .load_point_cloud()
        .expect("test data")
        .expect("test data");
    let voted: HashMap<[u32; 3], u16> = cloud
        .positions
        .iter()
        .zip(&cloud.labels)
        .map(|(p, &l)| ([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()], l))
        .collect();
    assert_eq!(
        voted.len(),
        cloud.len(),
        "every imported point is an original one"
    );
    let truth_label: HashMap<[u32; 3], u16> = truth
        .positions
        .iter()
        .zip(&truth.labels)
        .map(|(p, &l)| ([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()], l))
        .collect();
    let (mut right, mut wrong) = (0usize, 0usize);
    for (p, &l) in truth.positions.iter().zip(&truth.labels) {
        match voted.get(&[p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]) {
            Some(&v) if v == l => right += 1,
            Some(_) => wrong += 1,
            None => {}
        }
    }
    let n = truth.len() as f64;
    eprintln!(
        "{format:?}: {} points, {right} voted right, {wrong} wrong, {} unlabelled",
        truth.len(),
        truth.len() - right - wrong
    );
    assert!(right as f64 >= 0.95 * n, "{format:?}: {right} of {n} right");
    assert!(wrong as f64 <= 0.01 * n, "{format:?}: {wrong} of {n} wrong");

    // Targets of a few frames: from the imported data and directly from the
    // synthetic cloud, with the same rule.
    let table = db.labels();
    let mask = table.instance_mask();
    let camera = db.camera();
    let (mut same, mut pixels) = (0usize, 0usize);
    let (mut on_surface, mut in_front, mut checked) = (0usize, 0usize, 0usize);
    for i in [1, 13, 25, 37] {
        let pose = &db.frames()[i].camera_from_world;
        let labels = db.load_labels(i).expect("test data");
        let direct = project_targets(
            camera,
            pose,
            &labels.data,
            &truth.positions,
            &truth.labels,
            &mask,
            &TargetOptions::default(),
        )
        .expect("test data");
        let from_import = project_targets(
            imported.camera(),
            &imported.frames()[i].camera_from_world,
            &imported.load_labels(i).expect("test data").data,
            &cloud.positions,
            &cloud.labels,
            &mask,
            &TargetOptions::default(),
        )
        .expect("test data");
        let bits = |c: &[f32; 3]| c.map(f32::to_bits);
        for (a, b) in direct.coords.iter().zip(&from_import.coords) {
            if a[0].is_nan() && b[0].is_nan() {
                continue;
            }
            pixels += 1;
            if bits(a) == bits(b) {
                same += 1;
                continue;
            }
            // A different target is explained by a point whose vote differs
            // from its true label: the direct winner lost or changed its
            // label, or the imported winner has a wrong one.
            let mislabelled =
                |c: &[f32; 3]| !c[0].is_nan() && voted.get(&bits(c)) != truth_label.get(&bits(c));
            assert!(
                mislabelled(a) || mislabelled(b),
                "{format:?}: unexplained target"
            );
        }
        // The stored depth reproduces the targets within the documented bound.
        let stored = imported.load_scene_coordinates(i).expect("test data");
        let centre = pose.centre_in_world();
        let rendered = db.load_scene_coordinates(i).expect("test data");
        for ((t, s), _r) in from_import
            .coords
            .iter()
            .zip(&stored.data)
            .zip(&rendered.data)
        {
            assert_eq!(t[0].is_nan(), s[0].is_nan(), "{format:?} frame {i}");
            if t[0].is_nan() {
                continue;
            }
            let t = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
            let s = Vector3::new(f64::from(s[0]), f64::from(s[1]), f64::from(s[2]));
            let d = (t - centre).norm();
            let bound = target_depth_error_bound(camera, &db.info().depth_encoding, d);
            assert!(
                (t - s).norm() <= bound,
                "{format:?}: {} > {bound}",
                (t - s).norm()
            );
            // The target lies on a rendered surface: a ray towards it hits it
            // (visible) or something nearer (the rule does not test
            // visibility: with a sparse cloud a hidden wall of the same
            // building often wins), never nothing before it.
            let hit = scene.cast(&centre, &((t - centre) / d));
            checked += 1;
            on_surface += usize::from((hit.distance - d).abs() < 0.03);
            in_front += usize::from(hit.distance > d + 0.03);
        }
    }
    eprintln!(
        "{format:?}: {same} of {pixels} target pixels equal; {on_surface} of {checked} on the \
         rendered surface, {in_front} in front of it"
    );
    assert!(pixels > 100, "{format:?}: only {pixels} target pixels");
    assert!(
        same as f64 >= 0.97 * pixels as f64,
        "{format:?}: {same} of {pixels}"
    );
    assert!(on_surface as f64 >= 0.4 * checked as f64, "{format:?}");
    assert!(
        in_front as f64 <= 0.001 * checked as f64,
        "{format:?}: {in_front} in front"
    );
}

#[test]
fn synthetic_city_round_trips_through_every_format() {
    let dir = tempdir("roundtrip");
    let db = city(&dir);
    let city = City::generate(&config().city, SEED).expect("test data");
    let scene = Scene::new(&city, &city.cars, &[]).expect("test data");
    for (k, format) in [
        ExportFormat::OpenSfm,
        ExportFormat::ColmapText,
        ExportFormat::ColmapBinary,
    ]
    .into_iter()
    .enumerate()
    {
        let sub = dir.join(format!("f{k}"));
        let imported = import_back(&db, format, &sub);
        check(&db, &imported, &scene, format);
    }
    std::fs::remove_dir_all(&dir).expect("test data");
}

#[test]
fn bad_label_images_name_the_file() {
    let dir = tempdir("bad");
    let db = city(&dir);
    let r = dir.join("r");
    export_dataset(&db, ExportFormat::ColmapBinary, &r).expect("test data");
    let reconstruction = import::read(&r).expect("test data");
    let shot = &reconstruction.shots[3];
    let png = r
        .join("labels")
        .join(Path::new(&shot.name).with_extension("png"));
    let run = |out: &str| {
        import_dataset(
            &reconstruction,
            &r,
            &r.join("labels"),
            &r.join("images"),
            &dir.join(out),
            &ImportOptions::default(),
        )
        .unwrap_err()
    };

    // A label PNG of the wrong size.
    let small = gucr_core::dataset::Plane::filled(16, 8, 1u16);
    let original = std::fs::read(&png).expect("test data");
    std::fs::write(&png, gucr_core::dataset::encode_u16_png(&small)).expect("test data");
    let err = run("o1");
    assert!(
        err.to_string().contains(&png.display().to_string()),
        "{err}"
    );
    assert!(err.to_string().contains("16x8"), "{err}");

    // A missing one.
    std::fs::remove_file(&png).expect("test data");
    let err = run("o2");
    assert!(matches!(err, ConvertError::MissingLabels { .. }), "{err}");
    assert!(
        err.to_string().contains(&png.display().to_string()),
        "{err}"
    );

    // A label id beyond the given table.
    std::fs::write(&png, &original).expect("test data");
    let mut table = db.labels().clone();
    table.labels.truncate(3);
    let err = import_dataset(
        &reconstruction,
        &r,
        &r.join("labels"),
        &r.join("images"),
        &dir.join("o3"),
        &ImportOptions {
            label_table: Some(table),
            ..ImportOptions::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, ConvertError::LabelNotInTable { .. }), "{err}");

    // No table: one is built from the ids found, all classes below
    // first_instance.
    let s = import_dataset(
        &reconstruction,
        &r,
        &r.join("labels"),
        &r.join("images"),
        &dir.join("o4"),
        &ImportOptions {
            first_instance: Some(synth::city::FIRST_BUILDING),
            ..ImportOptions::default()
        },
    )
    .expect("test data");
    assert!(s.label_table_built);
    assert!(s.target_pixels > 0);
    let t = &s.label_table;
    assert_eq!(t.labels[0].name, "class_0");
    assert!(!t.labels[6].is_instance);
    assert!(t.labels[7].is_instance && t.labels[7].class == "building");
    std::fs::remove_dir_all(&dir).expect("test data");
}
