//! `gucr plot` (and `gucr eval --plots`) on results folders of `gucr
//! localise --oracle` over a tiny synthetic city: the PNGs exist at the
//! requested size, show both methods' colours, and the pixel curve's values
//! at 0.5, 1 and 3 m are the folders' metrics.json figures; older folders,
//! missing ones, mismatched queries and missing ground truth are reported.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use gucr_core::results::Results;
use gucr_core::results::curves::pixel_curve;
use serde_json::Value;

fn gucr<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gucr"))
        .args(args)
        .output()
        .expect("the gucr binary runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("plot_cli-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a test folder");
    dir
}

/// A tiny city (seed 7), its map, and two results folders of its track
/// queries: `one` (0.3 m noise) and `two` (1 m noise, 10% wrong labels).
fn folders() -> &'static (PathBuf, PathBuf, PathBuf) {
    static FOLDERS: OnceLock<(PathBuf, PathBuf, PathBuf)> = OnceLock::new();
    FOLDERS.get_or_init(|| {
        let dir = temp_dir("city");
        let d = dir.join("D");
        let o = gucr(&[
            "synth".as_ref(),
            "--preset".as_ref(),
            "tiny".as_ref(),
            "--seed".as_ref(),
            "7".as_ref(),
            "--out".as_ref(),
            d.as_os_str(),
            "--quiet".as_ref(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let map = d.join("city.gmap");
        let o = gucr(&[
            "map".as_ref(),
            "build".as_ref(),
            d.join("database").as_os_str(),
            "--out".as_ref(),
            map.as_os_str(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        for (name, noise) in [
            ("one", ["--noise-m", "0.3", "--label-error", "0.05"]),
            ("two", ["--noise-m", "1.0", "--label-error", "0.1"]),
        ] {
            let mut args: Vec<OsString> = vec![
                "localise".into(),
                "--oracle".into(),
                "--map".into(),
                map.clone().into(),
                d.join("queries/track").into(),
                "--out".into(),
                dir.join(name).into(),
                "--threshold-deg".into(),
                "6".into(),
                "--quiet".into(),
                "--no-points".into(),
            ];
            args.extend(noise.iter().map(Into::into));
            let o = gucr(&args);
            assert!(
                o.status.code() == Some(0) || o.status.code() == Some(3),
                "{}",
                stderr(&o)
            );
        }
        (d, dir.join("one"), dir.join("two"))
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("a JSON file")).expect("JSON")
}

/// Pixels of exactly `rgb` in a PNG.
fn count(png: &Path, rgb: [u8; 3]) -> usize {
    let img = image::open(png).expect("a PNG").to_rgb8();
    img.pixels().filter(|p| p.0 == rgb).count()
}

const RED: [u8; 3] = [220, 20, 20];
const BLACK: [u8; 3] = [0, 0, 0];

#[test]
fn plots_of_two_methods_match_their_metrics() {
    let (_, one, two) = folders();
    let out = temp_dir("two");
    let log = out.join("log.csv");
    std::fs::write(
        &log,
        "epoch,step,lr,train_loss,holdout_loss,holdout_pct_within_0_5m,holdout_pct_within_1m,\
         holdout_label_accuracy,holdout_median_position_m,holdout_median_rotation_deg,elapsed_s,images_per_s\n\
         0,10,0.001,3.0,3.2,1.5,4.0,50,2.0,3.0,60,5\n\
         1,20,0.001,2.0,2.4,6.5,14.0,70,1.0,2.0,120,5\n\
         2,30,0.001,1.5,1.9,11.0,22.0,80,0.6,1.0,180,5\n",
    )
    .expect("a log");
    let p = out.join("plots");
    let o = gucr(
        &[
            one.as_os_str(),
            two.as_os_str(),
            "--out".as_ref(),
            p.as_os_str(),
            "--label".as_ref(),
            "oracle 0.3 m".as_ref(),
            "--log".as_ref(),
            log.as_os_str(),
            "--size".as_ref(),
            "640x480".as_ref(),
        ]
        .iter()
        .fold(vec![OsString::from("plot")], |mut v, a| {
            v.push(a.into());
            v
        }),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for name in [
        "pixels_within.png",
        "position_errors.png",
        "rotation_errors.png",
        "training.png",
    ] {
        let png = p.join(name);
        assert!(stdout.contains(&png.display().to_string()), "{stdout}");
        assert_eq!(
            image::image_dimensions(&png).expect("a PNG"),
            (640, 480),
            "{name}"
        );
    }
    // The curve at 0.5, 1 and 3 m is each folder's metrics.json, exactly:
    // in curves.json and through the library.
    let curves = json(&p.join("curves.json"));
    let methods = curves["methods"].as_array().expect("methods");
    assert_eq!(methods.len(), 2);
    assert_eq!(methods[0]["label"], "oracle 0.3 m");
    assert_eq!(methods[1]["label"], "two", "the folder's name by default");
    assert_eq!(methods[0]["colour"], "#dc1414");
    assert_eq!(methods[1]["colour"], "#000000");
    for (method, dir) in methods.iter().zip([one, two]) {
        let m = json(&dir.join("metrics.json"));
        let points = method["pixels_within"].as_array().expect("a curve");
        assert_eq!(points.len(), 100);
        let library = pixel_curve(&Results::open(dir).expect("a folder")).expect("a curve");
        for (d, key) in [
            (0.5, "pct_within_0_5m"),
            (1.0, "pct_within_1m"),
            (3.0, "pct_within_3m"),
        ] {
            let at = points
                .iter()
                .find(|p| p[0].as_f64() == Some(d))
                .unwrap_or_else(|| panic!("no point at {d} m"));
            assert_eq!(
                at[1].as_f64(),
                m[key].as_f64(),
                "{key} of {}",
                dir.display()
            );
            let lib = library.iter().find(|p| p.0 == d).expect("a point");
            assert_eq!(Some(lib.1), m[key].as_f64(), "{key}");
        }
        // The sorted errors cover every query; failures are counted.
        let pos = &method["position_errors"];
        assert_eq!(pos["n"].as_u64(), m["n_queries"].as_u64());
        assert_eq!(pos["n_failed"].as_u64(), m["n_failed"].as_u64());
        let sorted: Vec<f64> = pos["sorted"]
            .as_array()
            .expect("points")
            .iter()
            .map(|p| p[1].as_f64().expect("an error"))
            .collect();
        assert!(sorted.windows(2).all(|w| w[0] <= w[1]));
        // The file's pooled histogram is the records'.
        assert!(m["dist_hist_5cm"].as_array().is_some_and(|h| !h.is_empty()));
    }
    let training = &methods[0]["training"]["holdout_pct_within_0_5m"];
    assert_eq!(
        training,
        &serde_json::json!([[1.0, 1.5], [2.0, 6.5], [3.0, 11.0]])
    );
    assert!(methods[1]["training"].is_null());

    // Both methods' colours are drawn: red at all, and more black than with
    // the first method alone (black is also the axes' colour).
    let both = p.join("pixels_within.png");
    let alone = out.join("alone");
    let o = gucr(&[
        "plot".as_ref(),
        one.as_os_str(),
        "--out".as_ref(),
        alone.as_os_str(),
        "--size".as_ref(),
        "640x480".as_ref(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let alone = alone.join("pixels_within.png");
    assert!(count(&both, RED) > 200, "{} red pixels", count(&both, RED));
    assert!(
        count(&both, BLACK) > count(&alone, BLACK) + 200,
        "{} black pixels with both, {} with one",
        count(&both, BLACK),
        count(&alone, BLACK)
    );
    assert_eq!(image::image_dimensions(&alone).expect("a PNG"), (640, 480));
}

#[test]
fn older_and_missing_folders_and_missing_ground_truth_are_reported() {
    let (d, one, _) = folders();
    let out = temp_dir("errors");
    let old =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../gucr-core/tests/fixtures/results-v0.1.0");
    // With a folder that has the histogram: plotted, the older one left out.
    let p = out.join("mixed");
    let o = gucr(&[
        "plot".as_ref(),
        one.as_os_str(),
        old.as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("warning:") && e.contains("results-v0.1.0") && e.contains("gucr localise"),
        "{e}"
    );
    assert!(p.join("pixels_within.png").is_file());
    // Alone: no pixel plot (an older one of that name goes), the error
    // curves still drawn, exit status 3.
    let p = out.join("old");
    std::fs::create_dir_all(&p).expect("a folder");
    std::fs::write(p.join("pixels_within.png"), b"an older plot").expect("written");
    let o = gucr(&[
        "plot".as_ref(),
        old.as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("pixels_within.png not written") && e.contains("dist_hist_5cm"),
        "{e}"
    );
    assert!(!p.join("pixels_within.png").exists());
    assert!(p.join("position_errors.png").is_file());

    // A missing folder, and a folder that is not a results folder.
    let nowhere = out.join("nowhere");
    let o = gucr(&[
        "plot".as_ref(),
        nowhere.as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("does not exist") && stderr(&o).contains("nowhere"),
        "{}",
        stderr(&o)
    );
    let empty = out.join("empty");
    std::fs::create_dir_all(&empty).expect("a folder");
    let o = gucr(&[
        "plot".as_ref(),
        empty.as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("poses.jsonl"), "{}", stderr(&o));

    // Records without pose errors (a batch without ground truth): --gt.
    let bare = out.join("bare");
    std::fs::create_dir_all(&bare).expect("a folder");
    let text = std::fs::read_to_string(one.join("poses.jsonl")).expect("poses.jsonl");
    let stripped: Vec<String> = text
        .lines()
        .map(|l| {
            let mut r: Value = serde_json::from_str(l).expect("a record");
            let r_obj = r.as_object_mut().expect("an object");
            r_obj.remove("position_error_m");
            r_obj.remove("rotation_error_deg");
            r.to_string()
        })
        .collect();
    // One query fewer, too: the query sets differ.
    std::fs::write(bare.join("poses.jsonl"), stripped[1..].join("\n") + "\n").expect("written");
    let p = out.join("bare-plots");
    let o = gucr(&[
        "plot".as_ref(),
        bare.as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("position_errors.png not written") && e.contains("--gt"),
        "{e}"
    );
    let o = gucr(&[
        "plot".as_ref(),
        one.as_os_str(),
        bare.as_os_str(),
        "--gt".as_ref(),
        d.join("queries/track").as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("different queries"), "{}", stderr(&o));
    let curves = json(&p.join("curves.json"));
    assert_eq!(curves["methods"][1]["position_errors"]["n"], 11);
    // A ground truth without the queries (renamed here).
    let renamed = out.join("renamed");
    std::fs::create_dir_all(&renamed).expect("a folder");
    let text = stripped
        .iter()
        .map(|l| l.replace("\"name\":\"", "\"name\":\"x"))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(renamed.join("poses.jsonl"), text + "\n").expect("written");
    let o = gucr(&[
        "plot".as_ref(),
        renamed.as_os_str(),
        "--gt".as_ref(),
        d.join("queries/track").as_os_str(),
        "--out".as_ref(),
        p.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("no frame \"x0000") && e.contains("pass the dataset the queries came from"),
        "{e}"
    );
}

#[test]
fn eval_draws_the_same_plots() {
    let (d, one, _) = folders();
    let out = temp_dir("eval");
    let copy = out.join("results");
    std::fs::create_dir_all(&copy).expect("a folder");
    for f in ["poses.jsonl", "run.json", "metrics.json"] {
        std::fs::copy(one.join(f), copy.join(f)).expect("copied");
    }
    let p = out.join("plots");
    let o = gucr(&[
        "eval".as_ref(),
        copy.as_os_str(),
        "--gt".as_ref(),
        d.join("queries/track").as_os_str(),
        "--plots".as_ref(),
        p.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m = json(&copy.join("metrics.json"));
    let curves = json(&p.join("curves.json"));
    let points = curves["methods"][0]["pixels_within"]
        .as_array()
        .expect("a curve");
    assert_eq!(points[9][0].as_f64(), Some(0.5));
    assert_eq!(points[9][1].as_f64(), m["pct_within_0_5m"].as_f64());
    assert_eq!(
        image::image_dimensions(p.join("rotation_errors.png")).expect("a PNG"),
        (800, 600)
    );
}
