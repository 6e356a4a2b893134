//! Several results folders at once: one method each, with its colour,
//! toggle, query-list columns and cloud; rows matched by frame name; results
//! of another city refused naming the section that differs.

use gucr_core::map::GMap;
use gucr_view::app::{SortKey, sorted_rows};
use gucr_view::render::RenderSettings;
use gucr_view::scene::METHOD_COLOURS;
use gucr_view::{CameraSpec, LoadOptions, Scene, camera_for};

use crate::fixture;
use crate::render::{H, W, gpu, pixel};

#[test]
fn two_results_folders_are_two_methods_matched_by_frame_name() {
    let dir = fixture::temp_dir("methods-load");
    let scene = fixture::two_method_scene(&dir);
    assert_eq!(scene.methods.len(), 2);
    assert_eq!(scene.methods[0].label, "ours");
    assert_eq!(scene.methods[1].label, "other");
    // The paper's colours: its own estimates red, the next method black.
    assert_eq!(scene.methods[0].colour, [235, 30, 30]);
    assert_eq!(scene.methods[1].colour, METHOD_COLOURS[1]);
    assert_eq!(scene.rows.len(), 3);
    for (r, row) in scene.rows.iter().enumerate() {
        assert_eq!(row.name, format!("q{r:03}"));
        assert_eq!(row.entries, vec![Some(r), Some(r)]);
    }
    for m in 0..2 {
        assert_eq!(scene.methods[m].localised(), 2);
        let p = scene.methods[m]
            .predicted
            .as_ref()
            .expect("each method's cloud");
        assert_eq!(p.len(), 40);
        assert_eq!(p.offsets, vec![0, 20, 40, 40]);
    }
    assert_eq!(scene.predicted_len(), 80);
    // Each method's errors side by side; sorting by the second method's
    // position error puts its failure last and its best query first.
    let e = |r: usize, m: usize| scene.entry(r, m).and_then(|q| q.position_error_m);
    assert!((e(0, 0).expect("error") - 4.0).abs() < 1e-9);
    let b0 = e(0, 1).expect("error");
    let b1 = e(1, 1).expect("error");
    assert!((b0 - 29f64.sqrt()).abs() < 1e-9 && (b1 - 29f64.sqrt()).abs() < 1e-9);
    let order = sorted_rows(&scene, SortKey::PositionError(1), false);
    assert_eq!(order.last(), Some(&2), "the failure sorts last: {order:?}");
    let descending = sorted_rows(&scene, SortKey::PositionError(1), true);
    assert_eq!(descending.first(), Some(&2));
    // The paper's curves: pixels within a distance from the records'
    // histograms, sorted errors with the failure counted.
    let at = |m: usize, d: f64| {
        scene.methods[m]
            .pixel_curve
            .as_ref()
            .expect("curve")
            .iter()
            .find(|(x, _)| (x - d).abs() < 1e-9)
            .map(|&(_, p)| p)
    };
    assert_eq!(at(0, 0.5), Some(50.0));
    assert_eq!(at(1, 0.5), Some(20.0));
    assert_eq!(at(1, 1.0), Some(100.0));
    let sorted = scene.methods[0].sorted_errors(true);
    assert_eq!((sorted.n, sorted.n_failed), (3, 1));
    assert_eq!(sorted.points.len(), 2);
    assert!(
        (sorted.points[1].1 - 0.2).abs() < 1e-9,
        "{:?}",
        sorted.points
    );
    let medians = scene.methods[0].median_errors().expect("medians");
    assert!((medians.0 - 4.0).abs() < 1e-9, "{medians:?}");
}

#[test]
fn labels_default_to_folder_names_and_stay_apart() {
    let dir = fixture::temp_dir("methods-names");
    let map = fixture::write_map(&dir);
    let a = fixture::write_results_named(&dir.join("a"), "out", &fixture::ESTIMATES, false);
    let b = fixture::write_results_named(&dir.join("b"), "out", &fixture::ESTIMATES_B, false);
    let scene = Scene::load(&LoadOptions {
        map: map.clone(),
        results: vec![a.clone(), b.clone()],
        ..LoadOptions::default()
    })
    .expect("loads");
    let names: Vec<&str> = scene.methods.iter().map(|m| m.label.as_str()).collect();
    assert_eq!(names, ["out", "out (2)"]);
    let err = Scene::load(&LoadOptions {
        map,
        results: vec![a],
        labels: vec!["x".into(), "y".into()],
        ..LoadOptions::default()
    })
    .expect_err("two labels for one folder");
    assert!(err.to_string().contains("--label"), "{err}");
}

#[test]
fn methods_with_other_queries_leave_their_cells_empty() {
    let dir = fixture::temp_dir("methods-rows");
    let map = fixture::write_map(&dir);
    let a = fixture::write_results(&dir, true);
    // The second method ran on q001 and a frame the first did not have.
    let b = dir.join("partial");
    std::fs::create_dir_all(&b).expect("dir");
    let text = std::fs::read_to_string(a.join("poses.jsonl")).expect("poses");
    let records: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    let mut first = records[1].clone();
    first["index"] = 0.into();
    let mut second = records[0].clone();
    second["index"] = 1.into();
    second["name"] = "q900".into();
    let lines = [first.to_string(), second.to_string()];
    std::fs::write(b.join("poses.jsonl"), lines.join("\n") + "\n").expect("write");
    let scene = Scene::load(&LoadOptions {
        map,
        results: vec![a, b],
        ..LoadOptions::default()
    })
    .expect("loads");
    let names: Vec<&str> = scene.rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["q000", "q001", "q002", "q900"]);
    assert_eq!(scene.rows[0].entries, vec![Some(0), None]);
    assert_eq!(scene.rows[1].entries, vec![Some(1), Some(0)]);
    assert_eq!(scene.rows[3].entries, vec![None, Some(1)]);
    assert_eq!(scene.methods[1].rows, vec![1, 3]);
    assert!(
        scene
            .warnings
            .iter()
            .any(|w| w.contains("different queries")),
        "{:?}",
        scene.warnings
    );
}

#[test]
fn results_of_another_city_name_the_section_that_differs() {
    let dir = fixture::temp_dir("methods-city");
    let map = fixture::write_map(&dir);
    // Another city: the same camera, another label table.
    let mut labels = fixture::labels();
    labels.labels.pop();
    let other = GMap::builder(
        &labels,
        gucr_core::Camera::Equirectangular {
            width: 64,
            height: 32,
        },
        &[],
    )
    .build()
    .expect("other map");
    let other_path = dir.join("other.gmap");
    other.write(&other_path).expect("writes");
    let b = fixture::write_results_named(&dir, "b", &fixture::ESTIMATES_B, false);
    let metrics = serde_json::json!({"map": other_path.display().to_string()});
    std::fs::write(b.join("metrics.json"), metrics.to_string()).expect("metrics");
    let a = fixture::write_results(&dir, false);
    let err = Scene::load(&LoadOptions {
        map,
        results: vec![a, b],
        ..LoadOptions::default()
    })
    .expect_err("another city");
    let text = err.to_string();
    assert!(
        text.contains("metrics.json") && text.contains("labels section"),
        "{text}"
    );
}

fn close(a: [u8; 3], b: [u8; 3]) -> bool {
    (0..3).all(|k| a[k].abs_diff(b[k]) <= 2)
}

#[test]
fn off_screen_render_shows_both_methods_in_their_colours() {
    let dir = fixture::temp_dir("methods-render");
    let scene = fixture::two_method_scene(&dir);
    let camera = camera_for(&scene, CameraSpec::Top, W as f32 / H as f32).expect("camera");
    let settings = RenderSettings {
        marker_size_px: 12.0,
        ..RenderSettings::default()
    };
    let gpu = gpu();
    let image = gpu
        .render(&scene, &camera, &settings, W, H)
        .expect("renders");
    let red = scene.methods[0].colour;
    let black = scene.methods[1].colour;
    for e in fixture::ESTIMATES {
        let c = pixel(&image, &camera, e);
        assert!(close(c, red), "first method's estimate at {e:?} is {c:?}");
    }
    for e in fixture::ESTIMATES_B {
        let c = pixel(&image, &camera, e);
        assert!(
            close(c, black),
            "second method's estimate at {e:?} is {c:?}"
        );
        // The light ring that shows a black marker on the dark background.
        let [x, y] = camera
            .project([e[0] as f32, e[1] as f32, e[2] as f32], W, H)
            .expect("on screen");
        let ring = image.get_pixel(x as u32 + 5, y as u32).0;
        assert!(ring[0] > 150 && ring[1] > 150, "ring {ring:?}");
    }
    for t in fixture::TRUTHS {
        let c = pixel(&image, &camera, t);
        assert!(close(c, [40, 220, 60]), "truth at {t:?} is {c:?}");
    }
    // Predicted points more than 0.5 m off take their method's colour.
    // (Points 3 + k / 2 m ahead of each estimate, even k 1 m off: k = 10
    // lies clear of the cameras and the estimate-to-truth lines.)
    let bad_b = [
        fixture::ESTIMATES_B[0][0] + 8.0,
        fixture::ESTIMATES_B[0][1],
        0.5,
    ];
    assert!(close(pixel(&image, &camera, bad_b), black));
    let bad_a = [
        fixture::ESTIMATES[0][0] + 8.0,
        fixture::ESTIMATES[0][1],
        0.5,
    ];
    assert!(close(pixel(&image, &camera, bad_a), red));

    // The second method's toggle hides its cameras and cloud only.
    let hidden = RenderSettings {
        methods_shown: vec![true, false],
        ..settings.clone()
    };
    let image = gpu.render(&scene, &camera, &hidden, W, H).expect("renders");
    for e in fixture::ESTIMATES_B {
        let c = pixel(&image, &camera, e);
        assert!(!close(c, black), "hidden method still drawn at {e:?}");
    }
    assert!(!close(pixel(&image, &camera, bad_b), black));
    for e in fixture::ESTIMATES {
        assert!(close(pixel(&image, &camera, e), red));
    }
}
