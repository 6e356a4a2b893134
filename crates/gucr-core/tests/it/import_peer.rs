//! Interoperability with COLMAP itself, through pycolmap (a peer, not a
//! dependency), on random reconstructions with pinhole and equirectangular
//! cameras and unmatched keypoints. It runs with `$GUCR_PYCOLMAP_PYTHON`,
//! else the repository's `.venv/bin/python` (which `make test` sets up with
//! pycolmap); without either it says so and passes:
//!
//! ```text
//! cargo test -p gucr-core --test it import_peer -- --nocapture
//! ```
//!
//! The same check through the real binary (`gucr export` of a synthetic
//! city, pycolmap, `gucr import`) is `tests/test_colmap_peer.py`.
//!
//! gucr writes a model (binary and text); pycolmap reads each, projects
//! every track point into its images with COLMAP's camera models, and writes
//! the model back in both formats; gucr reads those and compares poses,
//! points and tracks, and its own projections with COLMAP's.

use std::process::Command;

use crate::import_common::{Keypoints, TempDir, assert_same, random_reconstruction};
use gucr_core::import::{Reconstruction, colmap};
use gucr_core::nalgebra::Vector3;

const SCRIPT: &str = r#"
import sys, pycolmap
src, out, projections = sys.argv[1], sys.argv[2], sys.argv[3]
r = pycolmap.Reconstruction(src)
with open(projections, "w") as f:
    for pid, p in r.points3D.items():
        for el in p.track.elements:
            im = r.images[el.image_id]
            cam = r.cameras[im.camera_id]
            pose = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
            xy = cam.img_from_cam(pose * p.xyz)
            if xy is not None:
                values = [float(v) for v in (*p.xyz, *xy)]
                f.write(im.name + " " + " ".join(repr(v) for v in values) + "\n")
r.write_binary(out + "/bin")
r.write_text(out + "/txt")
print(r.summary())
"#;

/// `$GUCR_PYCOLMAP_PYTHON`, else the repository's `.venv/bin/python` when
/// it imports pycolmap.
fn pycolmap_python() -> Option<std::path::PathBuf> {
    if let Some(explicit) = std::env::var_os("GUCR_PYCOLMAP_PYTHON") {
        return Some(explicit.into());
    }
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    let works = Command::new(&venv)
        .args(["-c", "import pycolmap"])
        .output()
        .is_ok_and(|o| o.status.success());
    works.then_some(venv)
}

fn pycolmap_round_trip(original: &Reconstruction, binary: bool) {
    let Some(python) = pycolmap_python() else {
        println!("no Python with pycolmap (GUCR_PYCOLMAP_PYTHON, .venv/bin/python): skipped");
        return;
    };
    let dir = TempDir::new("peer");
    let model = dir.join("model");
    if binary {
        colmap::write_binary(&model, original).expect("write");
    } else {
        colmap::write_text(&model, original).expect("write");
    }
    std::fs::create_dir_all(dir.join("out/bin")).expect("folder");
    std::fs::create_dir_all(dir.join("out/txt")).expect("folder");
    let projections = dir.join("projections.txt");
    let status = Command::new(python)
        .args(["-c", SCRIPT])
        .arg(&model)
        .arg(dir.join("out"))
        .arg(&projections)
        .status()
        .expect("run python");
    assert!(status.success(), "pycolmap failed");

    for format in ["bin", "txt"] {
        let back = colmap::read(&dir.join("out").join(format)).expect("read pycolmap's model");
        assert_same(original, &back, true, true);
    }

    // COLMAP's projections equal gucr's (the cameras' conventions agree).
    let text = std::fs::read_to_string(&projections).expect("projections");
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for line in text.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        let name = f[0];
        let v: Vec<f64> = f[1..].iter().map(|s| s.parse().expect("number")).collect();
        let shot = &original.shots[original.shot_index(name).expect("shot")];
        let camera = original.camera_of(shot).expect("camera");
        let p = shot.pose.transform_point(&Vector3::new(v[0], v[1], v[2]));
        let Some(ours) = camera.pixel_from_bearing(p) else {
            panic!("COLMAP projects a point gucr does not: {line}");
        };
        worst = worst.max((ours.x - v[3]).abs()).max((ours.y - v[4]).abs());
        count += 1;
    }
    println!("{count} projections compared with COLMAP's, worst difference {worst:e} px");
    assert!(count > 50);
    assert!(worst < 1e-9, "{worst}");
}

#[test]
fn pycolmap_reads_and_writes_what_gucr_writes() {
    pycolmap_round_trip(&random_reconstruction(61, Keypoints::WithUnmatched), true);
    pycolmap_round_trip(&random_reconstruction(62, Keypoints::WithUnmatched), false);
}
