//! A real user's data through the binary: colour labels (`gucr labels
//! convert`), smaller label images, a mask, a reconstruction in arbitrary
//! units and frame (`gucr import --scale-from`), the database/query split
//! (`--queries`, `gucr dataset split`) and the automatic splat radius.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gucr_core::dataset::Dataset;
use gucr_core::import::colmap;
use gucr_core::import::scale::Similarity;
use gucr_core::nalgebra::{Rotation3, Vector3};

fn gucr(args: &[&str], paths: &[&Path]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_gucr"));
    command.args(args);
    for p in paths {
        command.arg(p);
    }
    command.output().expect("the gucr binary runs")
}

fn ok(output: &Output) -> String {
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

fn fails(output: &Output) -> String {
    assert_eq!(
        output.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&output.stdout)
    );
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gucr-cli-real-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A tiny city exported as a COLMAP binary model in `dir/R`.
fn exported(dir: &Path) -> (PathBuf, PathBuf) {
    let d = dir.join("D");
    ok(&gucr(
        &[
            "synth", "--preset", "tiny", "--seed", "7", "--quiet", "--out",
        ],
        &[&d],
    ));
    let r = dir.join("R");
    ok(&gucr(
        &["export", "--format", "colmap-binary", "--out"],
        &[&r, &d.join("database")],
    ));
    (d, r)
}

#[test]
fn labels_convert_maps_palettes_resizes_and_names_unknown_colours() {
    let dir = tempdir("convert");
    let colour = dir.join("colour");
    std::fs::create_dir_all(colour.join("seq")).expect("dir");
    // CamVid 11: sky, building, road, void; 8x4 pixels, written as frame_L.png.
    let image = image::RgbImage::from_fn(8, 4, |x, y| {
        image::Rgb(match (x / 2, y / 2) {
            (0, _) => [128, 128, 128],
            (1, _) => [128, 0, 0],
            (2, 0) => [128, 64, 128],
            _ => [0, 0, 0],
        })
    });
    image.save(colour.join("seq/a_L.png")).expect("png");
    let out = dir.join("ids");
    let text = ok(&gucr(
        &[
            "labels",
            "convert",
            "--palette",
            "camvid11",
            "--size",
            "16x8",
            "--strip-suffix",
            "_L",
            "--quiet",
            "--out",
        ],
        &[&out, &colour],
    ));
    assert!(
        text.contains("1 label images") && text.contains("1 resized"),
        "{text}"
    );
    let ids = image::open(out.join("seq/a.png"))
        .expect("id png")
        .into_luma16();
    assert_eq!(ids.dimensions(), (16, 8));
    // 2x nearest neighbour: pixel (9, 1) is source (4, 0), road (3).
    assert_eq!(ids.get_pixel(9, 1)[0], 3);
    assert_eq!(ids.get_pixel(0, 7)[0], 0, "sky");
    assert_eq!(ids.get_pixel(15, 7)[0], 11, "void");
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("labels.json")).expect("table"))
            .expect("json");
    let labels = table["labels"].as_array().expect("labels");
    assert_eq!(labels.len(), 12);
    assert_eq!(labels[11]["name"], "void");
    assert_eq!(labels[11]["ignore"], true);
    assert!(labels[3].get("ignore").is_none(), "only void is flagged");

    // An unknown colour is named with its file; --unknown void accepts it.
    image::RgbImage::from_pixel(4, 2, image::Rgb([1, 2, 3]))
        .save(colour.join("odd.png"))
        .expect("png");
    let stderr = fails(&gucr(
        &[
            "labels",
            "convert",
            "--palette",
            "camvid11",
            "--quiet",
            "--out",
        ],
        &[&dir.join("ids2"), &colour],
    ));
    assert!(
        stderr.contains("odd.png")
            && stderr.contains("(1, 2, 3)")
            && stderr.contains("--unknown void"),
        "{stderr}"
    );
    ok(&gucr(
        &[
            "labels",
            "convert",
            "--palette",
            "camvid11",
            "--unknown",
            "void",
            "--quiet",
            "--out",
        ],
        &[&dir.join("ids3"), &colour],
    ));
    let stderr = fails(&gucr(
        &["labels", "convert", "--palette", "pascal", "--out"],
        &[&dir.join("ids4"), &colour],
    ));
    assert!(
        stderr.contains("camvid11, camvid32, cityscapes"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).expect("cleanup");
}

/// Camera centres and the world "up" seen from each camera.
fn centres_and_up(dataset: &Dataset) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    dataset
        .frames()
        .iter()
        .map(|f| {
            (
                f.camera_from_world.centre_in_world(),
                f.camera_from_world.rotation * Vector3::z(),
            )
        })
        .unzip()
}

#[test]
fn scale_from_recovers_metres_and_gravity_of_a_transformed_model() {
    let dir = tempdir("scale");
    let (d, r) = exported(&dir);
    // The model in arbitrary units and frame.
    let model = colmap::read(&r.join("sparse/0")).expect("model");
    let unknown = Similarity {
        scale: 0.137,
        rotation: Rotation3::from_euler_angles(0.7, -0.4, 2.1),
        translation: Vector3::new(3.0, -1.5, 12.0),
    };
    let moved = dir.join("M");
    std::fs::create_dir_all(&moved).expect("dir");
    colmap::write_binary(&moved, &model.transformed(&unknown)).expect("write");
    let truth = Dataset::open(d.join("database")).expect("truth");
    let (true_centres, true_up) = centres_and_up(&truth);
    let table = r.join("labels.json");

    let imported = dir.join("I");
    let text = ok(&gucr(
        &["import", "--scale-from", "camera-height=2.5", "--labels"],
        &[
            &r.join("labels"),
            Path::new("--images"),
            &r.join("images"),
            Path::new("--label-table"),
            &table,
            Path::new("--out"),
            &imported,
            &moved,
        ],
    ));
    assert!(
        text.contains("scale: camera-height=2.5") && text.contains("z up"),
        "{text}"
    );
    let got = Dataset::open(&imported).expect("imported");
    let (centres, up) = centres_and_up(&got);
    // Metric: every distance between cameras as in the city.
    for i in 0..centres.len() {
        let j = (i + 7) % centres.len();
        let (want, have) = (
            (true_centres[i] - true_centres[j]).norm(),
            (centres[i] - centres[j]).norm(),
        );
        assert!(
            (have - want).abs() < 0.005 * want + 0.01,
            "{i}-{j}: {have} vs {want}"
        );
        // z up: the world's up seen from each camera is the city's.
        let angle = up[i].dot(&true_up[i]).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle < 0.2, "frame {i}: up off by {angle} deg");
        assert!(
            (centres[i].z - true_centres[i].z).abs() < 0.03,
            "height {}",
            centres[i].z
        );
    }

    // distance=A,B,M sets the same scale.
    let (a, b) = (&truth.frames()[0].name, &truth.frames()[20].name);
    let metres = (true_centres[0] - true_centres[20]).norm();
    let by_distance = dir.join("I2");
    let request = format!("distance={a},{b},{metres}");
    ok(&gucr(
        &[
            "import",
            "--scale-from",
            &request,
            "--splat-radius",
            "0",
            "--labels",
        ],
        &[
            &r.join("labels"),
            Path::new("--images"),
            &r.join("images"),
            Path::new("--label-table"),
            &table,
            Path::new("--out"),
            &by_distance,
            &moved,
        ],
    ));
    let (centres, _) = centres_and_up(&Dataset::open(&by_distance).expect("imported"));
    let (want, have) = (
        (true_centres[3] - true_centres[30]).norm(),
        (centres[3] - centres[30]).norm(),
    );
    assert!((have - want).abs() < 1e-3 * want, "{have} vs {want}");

    // The map says how the scale was set.
    let map = dir.join("m.gmap");
    ok(&gucr(&["map", "build", "--out"], &[&map, &imported]));
    let info = ok(&gucr(&["map", "info"], &[&map]));
    assert!(
        info.contains("scale       metres, set by --scale-from camera-height=2.5"),
        "{info}"
    );

    // Errors name what to do.
    let stderr = fails(&gucr(
        &[
            "import",
            "--scale-from",
            "distance=nope,000001,3",
            "--labels",
        ],
        &[&r.join("labels"), Path::new("--out"), &dir.join("I3"), &r],
    ));
    assert!(stderr.contains("\"nope\""), "{stderr}");
    let stderr = fails(&gucr(
        &[
            "import",
            "--scale-from",
            "camera-height=2.5",
            "--ground-label",
            "lava",
            "--labels",
        ],
        &[
            &r.join("labels"),
            Path::new("--label-table"),
            &table,
            Path::new("--out"),
            &dir.join("I4"),
            &r,
        ],
    ));
    assert!(
        stderr.contains("\"lava\"") && stderr.contains("--ground-label"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).expect("cleanup");
}

#[test]
fn queries_mask_small_labels_and_auto_splat_in_one_import() {
    let dir = tempdir("split");
    let (d, r) = exported(&dir);
    let truth = Dataset::open(d.join("database")).expect("truth");
    let (w, h) = (truth.camera().width(), truth.camera().height());
    // Labels at half size (nearest-neighbour downsampling of the truth).
    let small = dir.join("small");
    std::fs::create_dir_all(&small).expect("dir");
    for i in 0..truth.len() {
        let full = truth.load_labels(i).expect("labels");
        let half = full.resized_nearest(w / 2, h / 2);
        let png = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w / 2, h / 2, half.data)
            .expect("buffer");
        png.save(small.join(format!("{}.png", truth.frames()[i].name)))
            .expect("png");
    }
    // The bottom quarter is the ego vehicle.
    let mask = dir.join("mask.png");
    image::GrayImage::from_fn(w, h, |_, y| {
        image::Luma([if y >= 3 * h / 4 { 0 } else { 255 }])
    })
    .save(&mask)
    .expect("mask");

    let base = |labels: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec!["import"];
        args.extend_from_slice(extra);
        args.push("--labels");
        gucr(
            &args,
            &[
                labels,
                Path::new("--label-table"),
                &r.join("labels.json"),
                Path::new("--out"),
                out,
                &r,
            ],
        )
    };
    // Small labels are refused without --resize-labels, with the fix.
    let stderr = fails(&base(&small, &dir.join("no"), &[]));
    assert!(stderr.contains("--resize-labels"), "{stderr}");

    let out = dir.join("S");
    let text = ok(&base(
        &small,
        &out,
        &[
            "--resize-labels",
            "--queries",
            "every=4",
            "--mask",
            mask.to_str().expect("utf-8"),
        ],
    ));
    assert!(text.contains("chosen from the cloud's density"), "{text}");
    assert!(text.contains("40 label images upsampled"), "{text}");
    assert!(text.contains("split: 30 database frames"), "{text}");
    let db = Dataset::open(out.join("database")).expect("database");
    let q = Dataset::open(out.join("queries")).expect("queries");
    assert_eq!((db.len(), q.len()), (30, 10));
    assert!(db.info().point_cloud.is_some() && q.info().point_cloud.is_none());
    // Queries are every 4th frame in name order, with their true poses.
    let names: Vec<&str> = truth.frames().iter().map(|f| f.name.as_str()).collect();
    for (k, f) in q.frames().iter().enumerate() {
        assert_eq!(f.name, names[4 * k + 3]);
        let t = &truth.frames()[4 * k + 3].camera_from_world;
        assert!(f.camera_from_world.position_error(t) < 1e-4);
    }
    // The mask travels and masked pixels have no target.
    for set in [&db, &q] {
        let m = set.load_mask().expect("mask").expect("a mask");
        // A handful of pixels: clippy's bytecount would be a dependency for nothing.
        #[allow(clippy::naive_bytecount)]
        let masked = m.data.iter().filter(|&&v| v == 0).count();
        assert_eq!(masked, (w * (h / 4)) as usize);
        let depth = set.load_depth(0).expect("depth");
        assert!(
            depth.data[(3 * h / 4 * w) as usize..]
                .iter()
                .all(|&d| d == 0.0),
            "masked pixels have a target"
        );
    }
    // The auto radius gives more targets than the paper's rule.
    let auto: serde_json::Value = db.info().generator["splat"].clone();
    assert_eq!(auto["auto"], true, "{auto}");

    // gucr dataset split does the same for an existing dataset.
    let split = dir.join("T");
    let text = ok(&gucr(
        &[
            "dataset",
            "split",
            "--queries",
            "names=000001,000005",
            "--quiet",
            "--out",
        ],
        &[&split, &d.join("database")],
    ));
    assert!(
        text.contains("38 database frames") && text.contains("2 queries"),
        "{text}"
    );
    let q = Dataset::open(split.join("queries")).expect("queries");
    assert_eq!(
        q.frames()
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>(),
        ["000001", "000005"]
    );
    let stderr = fails(&gucr(
        &[
            "dataset",
            "split",
            "--queries",
            "names=zzz",
            "--quiet",
            "--out",
        ],
        &[&dir.join("U"), &d.join("database")],
    ));
    assert!(
        stderr.contains("zzz") && stderr.contains("match no frame"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).expect("cleanup");
}
