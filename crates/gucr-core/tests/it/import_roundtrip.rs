//! Round trips through every writer and reader, and hand-written fixtures
//! that pin the formats' conventions.

use crate::import_common::{
    Keypoints, TempDir, assert_pose_close, assert_same, random_reconstruction,
};
use gucr_core::Camera;
use gucr_core::import::{Choice, Reconstruction, colmap, opensfm};
use gucr_core::nalgebra::{Rotation3, Vector2, Vector3};

#[test]
fn colmap_text_round_trip() {
    for seed in [1, 2, 3] {
        let original = random_reconstruction(seed, Keypoints::WithUnmatched);
        let dir = TempDir::new("colmap-text");
        colmap::write_text(dir.path(), &original).unwrap();
        let back = colmap::read_text(dir.path()).unwrap();
        assert_same(&original, &back, true, true);
        // Shots and points keep their order (ids are 1..=n in order).
        assert_eq!(
            original.shots.iter().map(|s| &s.name).collect::<Vec<_>>(),
            back.shots.iter().map(|s| &s.name).collect::<Vec<_>>()
        );
        // The auto-detecting reader picks the text files.
        assert_eq!(colmap::read(dir.path()).unwrap(), back);
    }
}

#[test]
fn colmap_binary_round_trip_is_exact() {
    for seed in [4, 5, 6] {
        let original = random_reconstruction(seed, Keypoints::WithUnmatched);
        let dir = TempDir::new("colmap-bin");
        colmap::write_binary(dir.path(), &original).unwrap();
        let back = colmap::read_binary(dir.path()).unwrap();
        assert_same(&original, &back, true, true);
        // Binary stores the same f64s: keypoints, points and cameras are exact.
        for (a, b) in original.shots.iter().zip(&back.shots) {
            assert_eq!(a.keypoints, b.keypoints);
        }
        assert_eq!(original.cameras, back.cameras);
        // Text and binary of the same model read identically.
        colmap::write_text(dir.path(), &original).unwrap();
        let text = colmap::read_text(dir.path()).unwrap();
        assert_same(&back, &text, true, true);
        assert_eq!(
            colmap::read(dir.path()).unwrap(),
            back,
            "binary wins when both exist"
        );
    }
}

#[test]
fn opensfm_round_trip() {
    for seed in [7, 8] {
        let original = random_reconstruction(seed, Keypoints::None);
        let dir = TempDir::new("opensfm");
        let path = dir.join("reconstruction.json");
        opensfm::write(&path, std::slice::from_ref(&original)).unwrap();
        let back = opensfm::read(&path, Choice::Largest).unwrap();
        assert_same(&original, &back, false, false);
        // OpenSfM stores no reprojection error.
        assert!(back.points.iter().all(|p| p.error.is_none()));
    }
}

#[test]
fn opensfm_round_trip_with_tracks() {
    let original = random_reconstruction(9, Keypoints::TrackedOnly);
    let dir = TempDir::new("opensfm-tracks");
    let json = dir.join("reconstruction.json");
    let tracks = dir.join("tracks.csv");
    opensfm::write(&json, std::slice::from_ref(&original)).unwrap();
    opensfm::write_tracks(&tracks, &original).unwrap();
    let back = opensfm::read_with_tracks(&json, &tracks, Choice::Largest).unwrap();
    // tracks.csv rows are written by shot then keypoint, so keypoints keep
    // their order within each shot.
    assert_same(&original, &back, true, false);
}

#[test]
fn cross_format_colmap_to_opensfm_and_back() {
    let original = random_reconstruction(10, Keypoints::TrackedOnly);
    let dir = TempDir::new("cross");
    colmap::write_binary(&dir.join("sparse"), &original).unwrap();
    let from_colmap = colmap::read(&dir.join("sparse")).unwrap();
    opensfm::write(&dir.join("r.json"), std::slice::from_ref(&from_colmap)).unwrap();
    opensfm::write_tracks(&dir.join("tracks.csv"), &from_colmap).unwrap();
    let from_opensfm = opensfm::read_with_tracks(
        &dir.join("r.json"),
        &dir.join("tracks.csv"),
        Choice::Largest,
    )
    .unwrap();
    assert_same(&original, &from_opensfm, true, false);
}

#[test]
fn opensfm_picks_the_largest_or_the_asked_one() {
    let small = random_reconstruction(11, Keypoints::None);
    let mut large = random_reconstruction(12, Keypoints::None);
    let mut extra = large.shots[0].clone();
    extra.name = "zz_extra.jpg".into();
    large.shots.push(extra);
    let dir = TempDir::new("opensfm-pick");
    let path = dir.join("reconstruction.json");
    opensfm::write(&path, &[small.clone(), large.clone()]).unwrap();
    assert_eq!(opensfm::read_all(&path).unwrap().len(), 2);
    let picked = opensfm::read(&path, Choice::Largest).unwrap();
    assert_eq!(picked.shots.len(), large.shots.len());
    let first = opensfm::read(&path, Choice::Index(0)).unwrap();
    assert_eq!(first.shots.len(), small.shots.len());
}

#[test]
fn colmap_text_fixture_follows_colmap_conventions() {
    let dir = TempDir::new("colmap-fixture");
    std::fs::write(
        dir.join("cameras.txt"),
        "# Camera list with one line of data per camera:\n\
         #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
         # Number of cameras: 3\n\
         1 EQUIRECTANGULAR 1920 960 1920 960\n\
         \n\
         2 SIMPLE_PINHOLE 640 480 500 320 240\n\
         3 OPENCV 640 480 510 505 319.5 239.5 0 0 0 0\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("images.txt"),
        "# Image list with two lines of data per image:\n\
         #   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
         #   POINTS2D[] as (X, Y, POINT3D_ID)\n\
         # Number of images: 3, mean observations per image: 1\n\
         5 1 0 0 0 1 2 3 1 pano 01.jpg\n\
         100.5 50.25 -1 7.0 8.0 12\n\
         2 0.7071067811865476 0 0 0.7071067811865476 0 0 0 2 b.jpg\n\
         \n\
         3   1  0 0 0   0 0 0   3   c.jpg\n\
         10 20 12\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("points3D.txt"),
        "# 3D point list with one line of data per point:\n\
         #   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n\
         12 1.5 -2 3e1 255 0 7 0.5 5 1 3 0\n\
         40 0 0 1 1 2 3 0\n",
    )
    .unwrap();
    let r = colmap::read(dir.path()).unwrap();
    assert_eq!(r.cameras["1"], Camera::equirectangular(1920, 960));
    assert_eq!(
        r.cameras["2"],
        Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)
    );
    // Zero-distortion OPENCV is a pinhole; COLMAP's cx, cy are gucr's.
    assert_eq!(
        r.cameras["3"],
        Camera::pinhole(640, 480, 510.0, 505.0, 319.5, 239.5)
    );
    // Ordered by image id; a name may hold spaces.
    let names: Vec<&str> = r.shots.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["b.jpg", "c.jpg", "pano 01.jpg"]);
    let pano = &r.shots[2];
    assert_eq!(pano.camera_id, "1");
    assert_eq!(pano.pose.translation, Vector3::new(1.0, 2.0, 3.0));
    assert_eq!(
        pano.keypoints,
        [Vector2::new(100.5, 50.25), Vector2::new(7.0, 8.0)]
    );
    // QW QX QY QZ = cos 45°, 0, 0, sin 45°: 90° about the camera z axis.
    let b = &r.shots[0];
    let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    assert!((b.pose.rotation.matrix() - expected.matrix()).abs().max() < 1e-15);
    assert!(b.keypoints.is_empty());
    // Point 12 is seen by keypoint 1 of image 5 and keypoint 0 of image 3.
    let p = &r.points[0];
    assert_eq!(p.position, Vector3::new(1.5, -2.0, 30.0));
    assert_eq!(p.colour, [255, 0, 7]);
    assert_eq!(p.error, Some(0.5));
    let shots: Vec<&str> = p
        .track
        .iter()
        .map(|o| r.shots[o.shot as usize].name.as_str())
        .collect();
    assert_eq!(shots, ["pano 01.jpg", "c.jpg"]);
    assert_eq!(p.track[0].keypoint, 1);
    assert!(r.points[1].track.is_empty());
}

#[test]
fn opensfm_fixture_follows_opensfm_conventions() {
    let dir = TempDir::new("opensfm-fixture");
    let path = dir.join("reconstruction.json");
    std::fs::write(
        &path,
        r#"[{
          "cameras": {
            "v2 ricoh theta 5376 2688 spherical 0": {"projection_type": "spherical", "width": 5376, "height": 2688},
            "persp": {"projection_type": "perspective", "width": 640, "height": 480, "focal": 0.8, "k1": 0.0, "k2": 0.0},
            "brown": {"projection_type": "brown", "width": 400, "height": 800, "focal_x": 0.5, "focal_y": 0.6,
                      "c_x": 0.01, "c_y": -0.02, "k1": 0, "k2": 0, "k3": 0, "p1": 0, "p2": 0}
          },
          "shots": {
            "a.jpg": {"rotation": [0.0, 0.0, 1.5707963267948966], "translation": [1, 2, 3],
                      "camera": "v2 ricoh theta 5376 2688 spherical 0", "gps_position": [0, 0, 0]},
            "b.jpg": {"rotation": [0, 0, 0], "camera": "persp"}
          },
          "points": {
            "10": {"color": [255.0, 128.4, 0.0], "coordinates": [1, 2, 3]},
            "9": {"color": [1, 2, 3], "coordinates": [4, 5, 6]}
          },
          "reference_lla": {"latitude": 52.0, "longitude": 0.1, "altitude": 10}
        }]"#,
    )
    .unwrap();
    let r = opensfm::read(&path, Choice::Largest).unwrap();
    assert_eq!(
        r.cameras["v2 ricoh theta 5376 2688 spherical 0"],
        Camera::equirectangular(5376, 2688)
    );
    // focal is normalised by max(w, h); the principal point is the centre.
    assert_eq!(
        r.cameras["persp"],
        Camera::pinhole(640, 480, 512.0, 512.0, 320.0, 240.0)
    );
    // brown: principal point offsets are normalised too (size = 800).
    let brown = r.cameras["brown"];
    let Camera::Pinhole { fx, fy, cx, cy, .. } = brown else {
        panic!("{brown:?}")
    };
    assert!((fx - 400.0).abs() < 1e-9 && (fy - 480.0).abs() < 1e-9);
    assert!((cx - 208.0).abs() < 1e-9 && (cy - 384.0).abs() < 1e-9);
    // Axis-angle camera_from_world; a missing translation is zero.
    let a = &r.shots[0];
    assert_eq!(a.name, "a.jpg");
    let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    assert!((a.pose.rotation.matrix() - expected.matrix()).abs().max() < 1e-15);
    assert_eq!(a.pose.translation, Vector3::new(1.0, 2.0, 3.0));
    assert_eq!(r.shots[1].pose.translation, Vector3::zeros());
    // Points are ordered by numeric track id; colours rounded.
    assert_eq!(r.points[0].position, Vector3::new(4.0, 5.0, 6.0));
    assert_eq!(r.points[1].colour, [255, 128, 0]);
}

#[test]
fn poses_survive_every_format_near_half_turns() {
    // Axis-angle near π and quaternions with w near 0 are where conversions lose digits.
    let mut r = random_reconstruction(13, Keypoints::None);
    for (i, shot) in r.shots.iter_mut().enumerate() {
        let angle = std::f64::consts::PI - 1e-7 * i as f64;
        let axis = Vector3::new(1.0, 2.0 - i as f64, 0.5).normalize();
        shot.pose.rotation = Rotation3::from_scaled_axis(axis * angle);
    }
    let dir = TempDir::new("half-turns");
    opensfm::write(&dir.join("r.json"), std::slice::from_ref(&r)).unwrap();
    colmap::write_text(&dir.join("txt"), &r).unwrap();
    colmap::write_binary(&dir.join("bin"), &r).unwrap();
    let readers: [Reconstruction; 3] = [
        opensfm::read(&dir.join("r.json"), Choice::Largest).unwrap(),
        colmap::read(&dir.join("txt")).unwrap(),
        colmap::read(&dir.join("bin")).unwrap(),
    ];
    for back in &readers {
        for shot in &r.shots {
            let other = &back.shots[back.shot_index(&shot.name).unwrap()];
            assert_pose_close(&shot.pose, &other.pose, &shot.name);
        }
    }
}

#[test]
fn the_format_is_detected_from_the_path() {
    let original = random_reconstruction(14, Keypoints::TrackedOnly);
    let dir = TempDir::new("detect");
    colmap::write_binary(&dir.join("project/sparse/0"), &original).unwrap();
    colmap::write_text(&dir.join("text"), &original).unwrap();
    let osfm = dir.join("osfm");
    std::fs::create_dir_all(&osfm).unwrap();
    opensfm::write(
        &osfm.join("reconstruction.json"),
        std::slice::from_ref(&original),
    )
    .unwrap();
    opensfm::write_tracks(&osfm.join("tracks.csv"), &original).unwrap();
    for path in [
        dir.join("project"),
        dir.join("project/sparse/0"),
        dir.join("text"),
        osfm.clone(),
        osfm.join("reconstruction.json"),
    ] {
        let back = gucr_core::import::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_same(&original, &back, true, false);
    }
    let err = gucr_core::import::read(&dir.join("nothing")).unwrap_err();
    assert!(
        err.to_string().contains("nothing") && err.to_string().contains("sparse/0"),
        "{err}"
    );
}
