//! Label PNGs, point labels by voting, and the whole import pipeline:
//! reconstruction and label images on disk -> labelled cloud -> targets.

use crate::import_common::{
    BACK, BEHIND, FRONT, Patch, TempDir, looking_along_x, render_labels, sample_points,
    scene_instance_mask, street_closed,
};
use gucr_core::import::labels::{
    LabelImage, LabelVoteOptions, LabelVoter, VoteSource, label_path, label_points, read_label_png,
    read_label_png_for, write_label_png,
};
use gucr_core::import::{ImportError, Observation, Point, Reconstruction, Shot, colmap};
use gucr_core::nalgebra::{Vector2, Vector3};
use gucr_core::targets::{NO_POINT, TargetOptions, project_targets};
use gucr_core::{Camera, Pose};

#[test]
fn sixteen_bit_png_round_trip() {
    let dir = TempDir::new("png16");
    let labels: Vec<u16> = (0..24u16).map(|i| i * 2731).collect();
    let image = LabelImage::from_vec(6, 4, labels).unwrap();
    let path = dir.join("l.png");
    write_label_png(&image, &path).unwrap();
    assert_eq!(read_label_png(&path).unwrap(), image);
    let camera = Camera::equirectangular(6, 4);
    assert_eq!(read_label_png_for(&path, &camera).unwrap(), image);
    assert_eq!(*image.get(5, 3), 23 * 2731);
}

#[test]
fn eight_bit_png_is_accepted() {
    let dir = TempDir::new("png8");
    let path = dir.join("l8.png");
    let buffer = image::GrayImage::from_fn(5, 3, |x, y| image::Luma([(x * 10 + y) as u8]));
    buffer.save(&path).unwrap();
    let read = read_label_png(&path).unwrap();
    assert_eq!((read.width, read.height), (5, 3));
    assert_eq!(*read.get(4, 2), 42);
}

#[test]
fn bad_label_images_are_named() {
    let dir = TempDir::new("png-bad");
    let rgb = dir.join("colour.png");
    image::RgbImage::new(4, 4).save(&rgb).unwrap();
    let err = read_label_png(&rgb).unwrap_err();
    assert!(matches!(err, ImportError::LabelImage { .. }), "{err:?}");
    assert!(
        err.to_string().contains("colour.png") && err.to_string().contains("single-channel"),
        "{err}"
    );

    let png = dir.join("small.png");
    write_label_png(&LabelImage::from_vec(4, 2, vec![1; 8]).unwrap(), &png).unwrap();
    let err = read_label_png_for(&png, &Camera::equirectangular(8, 4)).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("small.png") && text.contains("4x2") && text.contains("8x4"),
        "{text}"
    );

    let cut = dir.join("cut.png");
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_label_png(&cut).unwrap_err();
    assert!(err.to_string().contains("cut.png"), "{err}");

    let jpeg = dir.join("lossy.jpg");
    image::GrayImage::new(8, 8).save(&jpeg).unwrap();
    let err = read_label_png(&jpeg).unwrap_err();
    assert!(err.to_string().contains("lossless"), "{err}");

    let err = read_label_png(&dir.join("absent.png")).unwrap_err();
    assert!(matches!(err, ImportError::Missing { .. }) && err.to_string().contains("absent.png"));
    assert!(LabelImage::from_vec(3, 3, vec![0; 8]).is_err());
}

/// Two 8x4 panoramas and points with hand-made tracks.
fn tracked() -> (Reconstruction, Vec<LabelImage>) {
    let mut r = Reconstruction::default();
    r.cameras.insert("c".into(), Camera::equirectangular(8, 4));
    for name in ["a.jpg", "b.jpg"] {
        r.shots.push(Shot {
            name: name.into(),
            camera_id: "c".into(),
            pose: Pose::identity(),
            keypoints: vec![
                Vector2::new(0.5, 0.5),
                Vector2::new(1.5, 0.5),
                Vector2::new(2.9, 3.99),
                Vector2::new(7.0, 1.0),
            ],
        });
    }
    let obs = |shot, keypoint| Observation { shot, keypoint };
    let point = |track| Point {
        position: Vector3::new(1.0, 0.0, 0.0),
        colour: [0; 3],
        error: None,
        track,
    };
    r.points = vec![
        point(vec![obs(0, 0), obs(1, 0)]), // 3 and 3
        point(vec![obs(0, 1), obs(1, 1)]), // 3 and 4: a tie
        point(vec![obs(0, 2), obs(1, 2)]), // void and 5
        point(vec![obs(0, 3), obs(1, 3)]), // void and void
    ];
    r.validate().expect("fixture is valid");
    let mut a = vec![9u16; 32];
    let mut b = vec![9u16; 32];
    a[0] = 3;
    b[0] = 3;
    a[1] = 3;
    b[1] = 4;
    a[3 * 8 + 2] = 0;
    b[3 * 8 + 2] = 5;
    a[8 + 7] = 0;
    b[8 + 7] = 0;
    let images = vec![
        LabelImage::from_vec(8, 4, a).expect("fixture is valid"),
        LabelImage::from_vec(8, 4, b).expect("fixture is valid"),
    ];
    (r, images)
}

#[test]
fn track_votes_take_the_majority_and_skip_ignored_labels() {
    let (r, images) = tracked();
    let options = LabelVoteOptions {
        ignore: vec![0],
        ..LabelVoteOptions::default()
    };
    let labels = label_points(&r, options.clone(), |i, _| Ok(Some(images[i].clone()))).unwrap();
    assert_eq!(labels.labels, [Some(3), None, Some(5), None]);
    assert_eq!(labels.total_votes, [2, 2, 1, 0]);
    assert_eq!(
        (
            labels.labelled,
            labels.ambiguous,
            labels.unseen,
            labels.images
        ),
        (2, 1, 1, 2)
    );
    // A looser agreement lets the tie go to the lower label.
    let loose = LabelVoteOptions {
        min_agreement: 0.4,
        ..options.clone()
    };
    let labels = label_points(&r, loose, |i, _| Ok(Some(images[i].clone()))).unwrap();
    assert_eq!(labels.labels[1], Some(3));
    // Two votes required; skipping image b leaves single votes.
    let strict = LabelVoteOptions {
        min_votes: 2,
        ..options
    };
    let labels = label_points(&r, strict, |i, _| Ok((i == 0).then(|| images[0].clone()))).unwrap();
    assert_eq!(labels.labels, [None; 4]);
    assert_eq!(labels.images, 1);
}

#[test]
fn voter_checks_its_input() {
    let (r, images) = tracked();
    let mut voter = LabelVoter::new(&r, LabelVoteOptions::default()).unwrap();
    assert!(voter.add_image(5, &images[0]).is_err());
    let wrong = LabelImage::from_vec(4, 4, vec![0; 16]).unwrap();
    assert!(voter.add_image(0, &wrong).is_err());
    let bad = LabelVoteOptions {
        visibility_cell: Some(0),
        ..LabelVoteOptions::default()
    };
    assert!(LabelVoter::new(&r, bad).is_err());
    let err = label_points(&r, LabelVoteOptions::default(), |_, _| {
        Ok(Some(wrong.clone()))
    })
    .unwrap_err();
    assert!(err.to_string().contains("a.jpg"), "{err}");
}

/// Equirectangular shots in the street with their label images; points
/// sampled on the patches (without tracks) and their true labels.
struct Street {
    reconstruction: Reconstruction,
    images: Vec<LabelImage>,
    truth: Vec<u16>,
    patches: Vec<Patch>,
}

fn street_model(centres: &[(f64, f64)], per_patch: usize, seed: u64) -> Street {
    let patches = street_closed();
    let camera = Camera::equirectangular(256, 128);
    let mut r = Reconstruction::default();
    r.cameras.insert("1".into(), camera);
    let mut images = Vec::new();
    for (i, &(x, y)) in centres.iter().enumerate() {
        let pose = looking_along_x(Vector3::new(x, y, 0.0), 0.3 * i as f64);
        images.push(
            LabelImage::from_vec(256, 128, render_labels(&patches, &camera, &pose))
                .expect("fixture is valid"),
        );
        r.shots.push(Shot {
            name: format!("street/{i:03}.jpg"),
            camera_id: "1".into(),
            pose,
            keypoints: Vec::new(),
        });
    }
    let (points, truth) = sample_points(&patches, per_patch, seed);
    r.points = points
        .into_iter()
        .map(|position| Point {
            position,
            colour: [10, 20, 30],
            error: None,
            track: Vec::new(),
        })
        .collect();
    Street {
        reconstruction: r,
        images,
        truth,
        patches,
    }
}

/// Whether the ray from `origin` to `p` first hits the front building.
fn hidden_by_front(patches: &[Patch], origin: &Vector3<f64>, p: &Vector3<f64>) -> bool {
    let d = p - origin;
    patches[0].hit(origin, &d).is_some_and(|t| t < 0.999)
}

#[test]
fn projection_votes_respect_occlusion() {
    let s = street_model(&[(0.0, 0.0)], 3000, 41);
    let r = &s.reconstruction;
    let origin = r.shots[0].pose.centre_in_world();
    let hidden: Vec<usize> = (0..r.points.len())
        .filter(|&i| {
            s.truth[i] == BACK && hidden_by_front(&s.patches, &origin, &r.points[i].position)
        })
        .collect();
    assert!(hidden.len() > 100, "{}", hidden.len());

    let vote = |depth_tolerance: f64| {
        let options = LabelVoteOptions {
            depth_tolerance,
            ..LabelVoteOptions::default()
        };
        label_points(r, options, |i, _| Ok(Some(s.images[i].clone()))).unwrap()
    };
    // Without visibility, the BACK points behind the front building vote
    // with the front building's pixels.
    let blind = vote(1e9);
    let wrong_blind = hidden
        .iter()
        .filter(|&&i| blind.labels[i] == Some(FRONT))
        .count();
    assert!(
        wrong_blind * 10 > hidden.len() * 9,
        "{wrong_blind} of {}",
        hidden.len()
    );
    // With visibility they do not vote at all.
    let seeing = vote(LabelVoteOptions::default().depth_tolerance);
    let wrong = hidden
        .iter()
        .filter(|&&i| seeing.labels[i] == Some(FRONT))
        .count();
    assert!(wrong * 50 <= hidden.len(), "{wrong} of {}", hidden.len());
    // And visible points get their own label.
    let labelled: Vec<usize> = (0..r.points.len())
        .filter(|&i| seeing.labels[i].is_some())
        .collect();
    let correct = labelled
        .iter()
        .filter(|&&i| seeing.labels[i] == Some(s.truth[i]))
        .count();
    assert!(
        correct * 100 >= labelled.len() * 97,
        "{correct} of {}",
        labelled.len()
    );
}

#[test]
fn several_views_label_most_points_correctly() {
    let s = street_model(
        &[(0.0, 0.0), (1.0, -2.5), (1.0, 2.5), (-1.5, 0.5), (2.0, 0.0)],
        2000,
        42,
    );
    let r = &s.reconstruction;
    let labels = label_points(r, LabelVoteOptions::default(), |i, _| {
        Ok(Some(s.images[i].clone()))
    })
    .unwrap();
    let n = r.points.len();
    assert_eq!(labels.labelled + labels.ambiguous + labels.unseen, n);
    // Points are sampled patch by patch, 2000 each, in street_closed() order.
    let patch = |k: usize| k * 2000..(k + 1) * 2000;
    let share = |range: std::ops::Range<usize>, want: Option<u16>| {
        range.clone().filter(|&i| labels.labels[i] == want).count() as f64 / range.len() as f64
    };
    // Surfaces seen face-on get their own label.
    assert!(share(patch(0), Some(FRONT)) > 0.95, "front facade");
    assert!(share(patch(2), Some(BACK)) > 0.9, "building behind");
    assert!(
        share(patch(3), Some(BEHIND)) > 0.95,
        "building behind the cameras"
    );
    // The back facade and the roof of the front building are never seen:
    // they stay unlabelled (or get their own building's label by leaking
    // through within the depth tolerance), never another label.
    for k in [1, 7] {
        let own_or_none = share(patch(k), Some(FRONT)) + share(patch(k), None);
        assert!(own_or_none > 0.99, "hidden patch {k}: {own_or_none}");
    }
    // Few points anywhere get a wrong label (pixel-edge effects).
    let wrong = (0..n)
        .filter(|&i| labels.labels[i].is_some_and(|l| l != s.truth[i]))
        .count();
    assert!(wrong * 100 <= n * 2, "{wrong} of {n} wrong");
}

#[test]
fn track_votes_from_a_colmap_model_on_disk() {
    // Keypoints where each point is really seen (its pixel has its label),
    // as a feature detector would; then COLMAP binary on disk and back.
    let mut s = street_model(&[(0.0, 0.0), (1.0, -2.5), (1.0, 2.5)], 400, 43);
    let r = &mut s.reconstruction;
    let camera = r.cameras["1"];
    for (i, point) in r.points.iter_mut().enumerate() {
        for (k, shot) in r.shots.iter_mut().enumerate() {
            let p = shot.pose.transform_point(&point.position);
            let Some(pixel) = camera.pixel_from_bearing(p) else {
                continue;
            };
            let (col, row) = ((pixel.x as u32).min(255), (pixel.y as u32).min(127));
            if *s.images[k].get(col, row) == s.truth[i] {
                point.track.push(Observation {
                    shot: k as u32,
                    keypoint: shot.keypoints.len() as u32,
                });
                shot.keypoints.push(pixel);
            }
        }
    }
    let dir = TempDir::new("track-votes");
    colmap::write_binary(&dir.join("sparse"), r).unwrap();
    for (shot, image) in r.shots.iter().zip(&s.images) {
        let path = label_path(&dir.join("labels"), shot);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        write_label_png(image, &path).unwrap();
    }
    let model = colmap::read(&dir.join("sparse")).unwrap();
    let labels_dir = dir.join("labels");
    let options = LabelVoteOptions {
        source: VoteSource::Tracks,
        ..LabelVoteOptions::default()
    };
    let labels = label_points(&model, options, |_, shot| {
        let camera = model.camera_of(shot).unwrap();
        read_label_png_for(&label_path(&labels_dir, shot), camera).map(Some)
    })
    .unwrap();
    for (i, point) in model.points.iter().enumerate() {
        if point.track.is_empty() {
            assert_eq!(labels.labels[i], None);
        } else {
            assert_eq!(labels.labels[i], Some(s.truth[i]), "point {i}");
        }
    }
    assert!(labels.labelled > model.points.len() / 2);
}

#[test]
fn targets_from_an_imported_model_match_ground_truth() {
    // The full pipeline: COLMAP model and label PNGs on disk -> read ->
    // vote point labels -> labelled cloud -> targets for a training image;
    // compared with the targets of the true labelled cloud.
    let s = street_model(
        &[(0.0, 0.0), (1.0, -2.5), (1.0, 2.5), (-1.5, 0.5)],
        4000,
        44,
    );
    let dir = TempDir::new("pipeline");
    colmap::write_binary(&dir.join("sparse/0"), &s.reconstruction).unwrap();
    for (shot, image) in s.reconstruction.shots.iter().zip(&s.images) {
        let path = label_path(&dir.join("labels"), shot);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        write_label_png(image, &path).unwrap();
    }

    let model = colmap::read(&dir.join("sparse/0")).unwrap();
    let labels_dir = dir.join("labels");
    let votes = label_points(&model, LabelVoteOptions::default(), |_, shot| {
        let camera = model.camera_of(shot).unwrap();
        read_label_png_for(&label_path(&labels_dir, shot), camera).map(Some)
    })
    .unwrap();
    let cloud = model.labelled_point_cloud(&votes.labels);
    assert_eq!(cloud.len(), votes.labelled);

    let shot = &model.shots[0];
    let camera = model.camera_of(shot).unwrap();
    let label_image = read_label_png_for(&label_path(&labels_dir, shot), camera).unwrap();
    let mask = scene_instance_mask();
    let options = TargetOptions::default();
    let imported = project_targets(
        camera,
        &shot.pose,
        &label_image.data,
        &cloud.positions,
        &cloud.labels,
        &mask,
        &options,
    )
    .unwrap();
    let truth_positions = s.reconstruction.positions_f32();
    let truth = project_targets(
        camera,
        &shot.pose,
        &label_image.data,
        &truth_positions,
        &s.truth,
        &mask,
        &options,
    )
    .unwrap();
    let mut agree = 0;
    for k in 0..truth.point_index.len() {
        if truth.point_index[k] != NO_POINT && imported.coords[k] == truth.coords[k] {
            agree += 1;
        }
    }
    let targets = truth.counts.target_pixels;
    assert!(targets > 500, "{targets}");
    assert!(
        agree * 100 >= targets * 95,
        "{agree} of {targets} target pixels agree"
    );
    // No imported target contradicts its pixel's label.
    for (k, &i) in imported.point_index.iter().enumerate() {
        if i != NO_POINT {
            assert_eq!(cloud.labels[i as usize], label_image.data[k]);
        }
    }
}
