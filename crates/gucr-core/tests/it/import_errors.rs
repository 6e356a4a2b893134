//! Bad input gives typed errors that name the file, the record and the
//! problem; no input panics.

use std::path::Path;

use crate::import_common::{Keypoints, TempDir, random_reconstruction};
use gucr_core::import::{Choice, ImportError, colmap, opensfm};
use gucr_core::rng::Rng;

fn message(e: &ImportError) -> String {
    e.to_string()
}

/// A valid binary model and its bytes.
fn binary_model(dir: &TempDir) -> [(String, Vec<u8>); 3] {
    let r = random_reconstruction(21, Keypoints::WithUnmatched);
    colmap::write_binary(dir.path(), &r).expect("test fixture I/O");
    ["cameras.bin", "images.bin", "points3D.bin"].map(|f| {
        (
            f.to_string(),
            std::fs::read(dir.join(f)).expect("test fixture I/O"),
        )
    })
}

fn write_text_model(dir: &Path, cameras: &str, images: &str, points: &str) {
    std::fs::write(dir.join("cameras.txt"), cameras).expect("test fixture I/O");
    std::fs::write(dir.join("images.txt"), images).expect("test fixture I/O");
    std::fs::write(dir.join("points3D.txt"), points).expect("test fixture I/O");
}

const CAMERAS: &str = "1 PINHOLE 640 480 500 500 320 240\n";
const IMAGES: &str = "1 1 0 0 0 0 0 0 1 a.jpg\n10 10 -1\n";
const POINTS: &str = "";

#[test]
fn every_truncation_of_a_binary_file_is_reported() {
    let dir = TempDir::new("truncate");
    let files = binary_model(&dir);
    for (name, bytes) in &files {
        let path = dir.join(name);
        // Every cut in the headers and first records, then a stride through
        // the rest, and every cut in the last record.
        let n = bytes.len();
        let lengths = (0..n.min(256))
            .chain((256..n).step_by(29))
            .chain(n.saturating_sub(64)..n);
        for len in lengths {
            std::fs::write(&path, &bytes[..len]).unwrap();
            let err = colmap::read_binary(dir.path()).expect_err("truncated file accepted");
            let text = message(&err);
            assert!(text.contains(name.as_str()), "{len}: {text}");
            assert!(
                matches!(err, ImportError::Truncated { .. }),
                "{name} cut at {len}: {err:?}"
            );
        }
        std::fs::write(&path, bytes).unwrap();
    }
    colmap::read_binary(dir.path()).unwrap();
}

#[test]
fn corrupt_binary_bytes_never_panic() {
    let dir = TempDir::new("fuzz");
    let files = binary_model(&dir);
    let mut rng = Rng::new(22);
    for round in 0..300 {
        let (name, bytes) = &files[round % 3];
        let mut bad = bytes.clone();
        for _ in 0..=rng.below(4) {
            let i = rng.below(bad.len());
            bad[i] = rng.below(256) as u8;
        }
        std::fs::write(dir.join(name), &bad).unwrap();
        // Either a valid model (a harmless byte) or an error; never a panic.
        if let Err(e) = colmap::read_binary(dir.path()) {
            assert!(!message(&e).is_empty());
        }
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}

#[test]
fn bad_binary_header_and_trailing_bytes() {
    let dir = TempDir::new("header");
    let files = binary_model(&dir);
    // A count far beyond the file size fails cleanly, before allocating.
    let mut bad = files[0].1.clone();
    bad[..8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    std::fs::write(dir.join("cameras.bin"), &bad).unwrap();
    let err = colmap::read_binary(dir.path()).unwrap_err();
    assert!(matches!(err, ImportError::Truncated { .. }), "{err:?}");
    assert!(
        message(&err).contains("cameras.bin") && message(&err).contains("count"),
        "{err}"
    );
    // Extra bytes after the last record.
    let mut long = files[0].1.clone();
    long.extend_from_slice(&[0; 5]);
    std::fs::write(dir.join("cameras.bin"), &long).unwrap();
    let err = colmap::read_binary(dir.path()).unwrap_err();
    assert!(message(&err).contains("5 unexpected bytes"), "{err}");
    // An unknown model id.
    let mut unknown = files[0].1.clone();
    unknown[12..16].copy_from_slice(&99i32.to_le_bytes());
    std::fs::write(dir.join("cameras.bin"), &unknown).unwrap();
    let err = colmap::read_binary(dir.path()).unwrap_err();
    assert!(
        matches!(err, ImportError::UnsupportedCamera { .. }),
        "{err:?}"
    );
    assert!(message(&err).contains("id 99"), "{err}");
}

#[test]
fn missing_files_and_folders_are_named() {
    let dir = TempDir::new("missing");
    let err = colmap::read(&dir.join("nope")).unwrap_err();
    assert!(matches!(err, ImportError::Missing { .. }), "{err:?}");
    assert!(message(&err).contains("nope"));
    write_text_model(dir.path(), CAMERAS, IMAGES, POINTS);
    std::fs::remove_file(dir.join("points3D.txt")).unwrap();
    let err = colmap::read(dir.path()).unwrap_err();
    assert!(matches!(err, ImportError::Missing { .. }), "{err:?}");
    assert!(message(&err).contains("points3D.txt"), "{err}");
    let err = opensfm::read(&dir.join("reconstruction.json"), Choice::Largest).unwrap_err();
    assert!(matches!(err, ImportError::Missing { .. }));
    assert!(message(&err).contains("reconstruction.json"));
}

#[test]
fn the_minimal_text_model_reads() {
    let dir = TempDir::new("minimal");
    write_text_model(dir.path(), CAMERAS, IMAGES, POINTS);
    let r = colmap::read(dir.path()).unwrap();
    assert_eq!(r.shots.len(), 1);
    assert_eq!(r.shots[0].keypoints.len(), 1);
}

/// Reads a text model with one file replaced and returns the error text.
fn text_error(cameras: &str, images: &str, points: &str) -> (ImportError, String) {
    let dir = TempDir::new("text-error");
    write_text_model(dir.path(), cameras, images, points);
    let err = colmap::read(dir.path()).expect_err("bad model accepted");
    let text = message(&err);
    (err, text)
}

#[test]
fn camera_models_gucr_cannot_represent() {
    let (err, text) = text_error("1 FOO 640 480 1 2 3\n", IMAGES, POINTS);
    assert!(
        matches!(err, ImportError::UnsupportedCamera { .. }),
        "{err:?}"
    );
    assert!(
        text.contains("cameras.txt") && text.contains("FOO") && text.contains("line 1"),
        "{text}"
    );
    let (err, text) = text_error(
        "1 OPENCV 640 480 500 500 320 240 0.1 0 0 0\n",
        IMAGES,
        POINTS,
    );
    assert!(matches!(err, ImportError::UnsupportedCamera { .. }));
    assert!(
        text.contains("distortion") && text.contains("image_undistorter"),
        "{text}"
    );
    let (_, text) = text_error(
        "1 OPENCV_FISHEYE 640 480 500 500 320 240 0 0 0 0\n",
        IMAGES,
        POINTS,
    );
    assert!(text.contains("fisheye"), "{text}");
    let (_, text) = text_error("1 PINHOLE 640 480 500 500 320\n", IMAGES, POINTS);
    assert!(text.contains("takes 4 parameters, 3 given"), "{text}");
    let (_, text) = text_error("1 EQUIRECTANGULAR 640 320 320 160\n", IMAGES, POINTS);
    assert!(text.contains("differ from the camera size"), "{text}");
    let (_, text) = text_error("1 PINHOLE 640 0 500 500 320 240\n", IMAGES, POINTS);
    assert!(text.contains("HEIGHT"), "{text}");
    let (_, text) = text_error("1 PINHOLE 640 480 -500 500 320 240\n", IMAGES, POINTS);
    assert!(text.contains("focal"), "{text}");
}

#[test]
fn zero_distortion_models_are_pinholes() {
    for line in [
        "1 SIMPLE_RADIAL 640 480 500 320 240 0\n",
        "1 RADIAL 640 480 500 320 240 0 0\n",
        "1 FULL_OPENCV 640 480 500 500 320 240 0 0 0 0 0 0 0 0\n",
        "1 FOV 640 480 500 500 320 240 0\n",
        "1 SIMPLE_DIVISION 640 480 500 320 240 0\n",
        "1 EUCM 640 480 500 500 320 240 0 1\n",
    ] {
        let dir = TempDir::new("zero-distortion");
        write_text_model(dir.path(), line, IMAGES, POINTS);
        let r = colmap::read(dir.path()).unwrap_or_else(|e| panic!("{line}: {e}"));
        assert_eq!(
            r.cameras["1"],
            gucr_core::Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0),
            "{line}"
        );
    }
}

#[test]
fn bad_images_are_named_by_line() {
    let (err, text) = text_error(CAMERAS, "1 1 0 0 0 0 0 0 9 a.jpg\n\n", POINTS);
    assert!(matches!(err, ImportError::Invalid { .. }), "{err:?}");
    assert!(
        text.contains("images.txt") && text.contains("camera 9"),
        "{text}"
    );
    let (err, text) = text_error(CAMERAS, "1 1 0 0 0 nan 0 0 1 a.jpg\n\n", POINTS);
    assert!(matches!(err, ImportError::Parse { line: 1, .. }), "{err:?}");
    assert!(text.contains("TX is NaN"), "{text}");
    let (_, text) = text_error(CAMERAS, "# c\n1 0.9 0 0 0 0 0 0 1 a.jpg\n\n", POINTS);
    assert!(text.contains(":2:") && text.contains("norm"), "{text}");
    let (_, text) = text_error(CAMERAS, "1 1 0 0 0 0 0 0 1\n\n", POINTS);
    assert!(text.contains("NAME"), "{text}");
    let (_, text) = text_error(CAMERAS, "1 1 0 0 0 0 0 0 1 a.jpg\n10 10\n", POINTS);
    assert!(
        text.contains(":2:") && text.contains("multiple of 3"),
        "{text}"
    );
    let (_, text) = text_error(CAMERAS, "1 1 0 0 0 0 0 0 1 a.jpg\n10 10 5\n", POINTS);
    assert!(text.contains("3D point 5"), "{text}");
    let (_, text) = text_error(
        CAMERAS,
        "1 1 0 0 0 0 0 0 1 a.jpg\n\n1 1 0 0 0 0 0 0 1 b.jpg\n\n",
        POINTS,
    );
    assert!(text.contains("appears twice"), "{text}");
    let (_, text) = text_error(
        CAMERAS,
        "1 1 0 0 0 0 0 0 1 a.jpg\n\n2 1 0 0 0 0 0 0 1 a.jpg\n\n",
        POINTS,
    );
    assert!(text.contains("two shots are named"), "{text}");
}

#[test]
fn bad_points_are_named_by_line() {
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 0 300 0 0 0\n");
    assert!(
        text.contains("points3D.txt:1:") && text.contains("0..=255"),
        "{text}"
    );
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 inf 1 1 1 0\n");
    assert!(text.contains("Z is inf"), "{text}");
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 0 1 1 1 0 1\n");
    assert!(text.contains("pairs"), "{text}");
    // The track names an image that does not exist, or a keypoint that does
    // not point back at the point.
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 0 1 1 1 0 4 0\n");
    assert!(text.contains("image 4"), "{text}");
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 0 1 1 1 0 1 0\n");
    assert!(text.contains("inconsistent"), "{text}");
    let (_, text) = text_error(CAMERAS, IMAGES, "7 0 0 0 1 1 1 0 1 5\n");
    assert!(text.contains("only 1 keypoints"), "{text}");
    let (_, text) = text_error(CAMERAS, IMAGES, "7 x 0 0 1 1 1 0\n");
    assert!(text.contains("\"x\"") && text.contains("field 2"), "{text}");
    // Binary data given to the text reader.
    let (_, text) = text_error(CAMERAS, IMAGES, "\u{0}\u{1}\u{2}\u{ff}");
    assert!(text.contains("points3D.txt"), "{text}");
}

#[test]
fn binary_content_errors_name_the_record() {
    let dir = TempDir::new("bin-content");
    let mut r = random_reconstruction(23, Keypoints::WithUnmatched);
    colmap::write_binary(dir.path(), &r).unwrap();
    // A camera that exists in memory but not in the file.
    r.cameras.remove("7");
    for shot in &mut r.shots {
        shot.camera_id = "1".into();
    }
    let bytes = std::fs::read(dir.join("images.bin")).unwrap();
    // Rewrite the cameras with only camera 1 and 2: images using 7 now dangle.
    colmap::write_binary(&dir.join("other"), &r).unwrap();
    std::fs::copy(dir.join("other/cameras.bin"), dir.join("cameras.bin")).unwrap();
    std::fs::write(dir.join("images.bin"), &bytes).unwrap();
    let err = colmap::read_binary(dir.path()).unwrap_err();
    assert!(
        message(&err).contains("images.bin") && message(&err).contains("camera 7"),
        "{err}"
    );
    // A NaN coordinate in points3D.bin: id (8 bytes) then x.
    colmap::write_binary(
        dir.path(),
        &random_reconstruction(23, Keypoints::WithUnmatched),
    )
    .unwrap();
    let mut points = std::fs::read(dir.join("points3D.bin")).unwrap();
    points[16..24].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(dir.join("points3D.bin"), &points).unwrap();
    let err = colmap::read_binary(dir.path()).unwrap_err();
    let text = message(&err);
    assert!(
        text.contains("points3D.bin") && text.contains("point 1 (record 0"),
        "{text}"
    );
    assert!(text.contains("not finite"), "{text}");
    // A zero quaternion in images.bin: count (8), id (4), then qw.
    colmap::write_binary(
        dir.path(),
        &random_reconstruction(23, Keypoints::WithUnmatched),
    )
    .unwrap();
    let mut images = std::fs::read(dir.join("images.bin")).unwrap();
    images[12..20].copy_from_slice(&0f64.to_le_bytes());
    std::fs::write(dir.join("images.bin"), &images).unwrap();
    let text = message(&colmap::read_binary(dir.path()).unwrap_err());
    assert!(
        text.contains("images.bin") && text.contains("image 1") && text.contains("norm"),
        "{text}"
    );
}

fn opensfm_error(json: &str) -> (ImportError, String) {
    let dir = TempDir::new("opensfm-error");
    let path = dir.join("reconstruction.json");
    std::fs::write(&path, json).expect("test fixture I/O");
    let err = opensfm::read(&path, Choice::Largest).expect_err("bad file accepted");
    let text = message(&err);
    assert!(text.contains("reconstruction.json"), "{text}");
    (err, text)
}

fn with_camera(camera: &str) -> String {
    format!(
        r#"[{{"cameras": {{"c": {camera}}},
             "shots": {{"a.jpg": {{"rotation": [0, 0, 0], "translation": [0, 0, 0], "camera": "c"}}}},
             "points": {{}}}}]"#
    )
}

#[test]
fn opensfm_errors() {
    let (err, text) = opensfm_error(
        "[{\"cameras\": {}, \"shots\": {},\n \"points\": {\"1\": {\"color\": [1, 2, 3], \"coordinates\": [NaN, 0, 0]}}}]",
    );
    assert!(matches!(err, ImportError::Json { .. }), "{err:?}");
    assert!(text.contains("line 2"), "{text}");
    let (err, _) = opensfm_error("[]");
    assert!(matches!(err, ImportError::NoReconstruction { .. }));
    let (err, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "brown", "width": 640, "height": 480, "focal_x": 0.8, "focal_y": 0.8, "k1": -0.1}"#,
    ));
    assert!(
        matches!(err, ImportError::UnsupportedCamera { .. }),
        "{err:?}"
    );
    assert!(
        text.contains("k1 = -0.1") && text.contains("opensfm undistort"),
        "{text}"
    );
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "perspective", "width": 640, "height": 480, "focal": 0.8, "k1": 0.01, "k2": 0}"#,
    ));
    assert!(
        text.contains("camera \"c\"") && text.contains("undistort"),
        "{text}"
    );
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "fisheye", "width": 640, "height": 480, "focal": 0.8, "k1": 0, "k2": 0}"#,
    ));
    assert!(text.contains("fisheye"), "{text}");
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "simple_radial", "width": 640, "height": 480, "focal_x": 0.8, "focal_y": 0.8, "k1": 0.2}"#,
    ));
    assert!(
        text.contains("simple_radial") && text.contains("k1 = 0.2"),
        "{text}"
    );
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "orthographic", "width": 1, "height": 1}"#,
    ));
    assert!(text.contains("orthographic"), "{text}");
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "spherical", "width": 640}"#,
    ));
    assert!(text.contains("height"), "{text}");
    // OpenSfM's spherical model is a full sphere only at width = 2 height
    // (both normalised axes are scaled by the larger side).
    for projection in ["spherical", "equirectangular"] {
        let (err, text) = opensfm_error(&with_camera(&format!(
            r#"{{"projection_type": "{projection}", "width": 640, "height": 480}}"#
        )));
        assert!(
            matches!(err, ImportError::UnsupportedCamera { .. }),
            "{err:?}"
        );
        assert!(
            text.contains("camera \"c\"")
                && text.contains("640x480")
                && text.contains("width = 2 x height")
                && text.contains("640x320"),
            "{text}"
        );
    }
    let (_, text) = opensfm_error(&with_camera(
        r#"{"projection_type": "perspective", "width": 640, "height": 480}"#,
    ));
    assert!(text.contains("without focal"), "{text}");
    let (_, text) = opensfm_error(
        r#"[{"cameras": {}, "shots": {"a.jpg": {"rotation": [0, 0, 0], "camera": "x"}}}]"#,
    );
    assert!(
        text.contains("shot \"a.jpg\"") && text.contains("camera \"x\""),
        "{text}"
    );
    let (_, text) = opensfm_error(
        r#"[{"cameras": {}, "shots": {}, "points": {"3": {"color": [0, 300, 0], "coordinates": [0, 0, 0]}}}]"#,
    );
    assert!(
        text.contains("point \"3\"") && text.contains("0..=255"),
        "{text}"
    );
    let (_, text) = opensfm_error(r#"[{"shots": {"a.jpg": {"camera": "c"}}}]"#);
    assert!(text.contains("rotation"), "{text}");

    // An index beyond the list.
    let dir = TempDir::new("opensfm-index");
    let path = dir.join("reconstruction.json");
    std::fs::write(&path, "[{}]").unwrap();
    let err = opensfm::read(&path, Choice::Index(3)).unwrap_err();
    assert!(
        message(&err).contains("reconstruction 3") && message(&err).contains("holds 1"),
        "{err}"
    );
}

#[test]
fn opensfm_tracks_errors() {
    let dir = TempDir::new("tracks-error");
    let r = random_reconstruction(24, Keypoints::TrackedOnly);
    opensfm::write(&dir.join("r.json"), std::slice::from_ref(&r)).unwrap();
    let name = &r.shots[0].name;
    for (body, expected) in [
        (
            format!("OPENSFM_TRACKS_VERSION_v2\n{name}\t0\t0\n"),
            "tracks.csv:2:",
        ),
        (format!("{name}\t0\t0\tx\t0.1\n"), "\"x\""),
        (
            format!("{name}\t0\t0\t0.1\t0.1\n{name}\t0\t1\t0.2\t0.1\n"),
            "observed twice",
        ),
    ] {
        std::fs::write(dir.join("tracks.csv"), &body).unwrap();
        let err = opensfm::read_with_tracks(
            &dir.join("r.json"),
            &dir.join("tracks.csv"),
            Choice::Largest,
        )
        .unwrap_err();
        assert!(message(&err).contains(expected), "{body:?}: {err}");
    }
    // Rows of unknown images or tracks are skipped.
    std::fs::write(
        dir.join("tracks.csv"),
        "other.jpg\t0\t0\t0\t0\nx\t999\t0\t0\t0\n",
    )
    .unwrap();
    opensfm::read_with_tracks(
        &dir.join("r.json"),
        &dir.join("tracks.csv"),
        Choice::Largest,
    )
    .unwrap();
}

#[test]
fn writers_refuse_invalid_reconstructions() {
    let dir = TempDir::new("writers");
    let mut r = random_reconstruction(25, Keypoints::WithUnmatched);
    r.shots[2].camera_id = "missing".into();
    for err in [
        colmap::write_text(dir.path(), &r).unwrap_err(),
        colmap::write_binary(dir.path(), &r).unwrap_err(),
        opensfm::write(&dir.join("r.json"), std::slice::from_ref(&r)).unwrap_err(),
    ] {
        assert!(
            matches!(err, ImportError::InvalidReconstruction { .. }),
            "{err:?}"
        );
        assert!(message(&err).contains("\"missing\""), "{err}");
    }
    let mut r = random_reconstruction(25, Keypoints::WithUnmatched);
    r.shots[0].name = "has space.jpg".into();
    assert!(message(&colmap::write_text(dir.path(), &r).unwrap_err()).contains("whitespace"));
    colmap::write_binary(dir.path(), &r).unwrap();
    assert_eq!(
        colmap::read_binary(dir.path()).unwrap().shots[0].name,
        "has space.jpg"
    );
    let mut r = random_reconstruction(25, Keypoints::WithUnmatched);
    let observation = r.points[0].track[0];
    r.points[1].track.push(observation);
    assert!(
        message(&colmap::write_binary(dir.path(), &r).unwrap_err()).contains("already observes")
    );
    r.points[1].track.pop();
    r.points[3].position.x = f64::NAN;
    assert!(message(&r.validate().unwrap_err()).contains("point 3"));
}

#[test]
fn image_names_that_climb_out_of_the_images_folder_are_refused() {
    for name in [
        "../../outside/secret.png",
        "/etc/passwd",
        "cam0/../../x.jpg",
        "..",
    ] {
        let mut r = random_reconstruction(5, Keypoints::WithUnmatched);
        r.shots[1].name = name.into();
        let err = r.validate().expect_err(name);
        let text = message(&err);
        assert!(
            text.contains(&format!("{name:?}")) && text.contains("relative path inside"),
            "{name}: {text}"
        );
    }
    // Subfolders and ./ stay inside and are accepted.
    for name in ["cam0/frame.jpg", "./frame.jpg"] {
        let mut r = random_reconstruction(5, Keypoints::WithUnmatched);
        r.shots[1].name = name.into();
        r.validate().unwrap();
    }
}
