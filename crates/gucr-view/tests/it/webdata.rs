//! What the dataset folders add to the web view: `/data/scene.json` (one
//! builder shared with the desktop loader), the query panorama routes (no
//! way out of the served folders) and the fetched panorama in the app.

use std::path::{Path, PathBuf};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use gucr_core::dataset::Dataset;
use gucr_core::nalgebra::Vector3;
use gucr_view::scene::SceneData;
use gucr_view::serve::{QUERY_ROUTE, Routed, ServeOptions, Server, Site, route, url_component};
use gucr_view::{LoadOptions, ResultFiles, Scene, ViewerApp};

use crate::fixture;
use crate::web::{get, web_dir};

struct Data {
    dir: PathBuf,
    map: PathBuf,
    results: PathBuf,
    gt: PathBuf,
    database: PathBuf,
}

fn data(tag: &str) -> Data {
    let dir = fixture::temp_dir(tag);
    Data {
        map: fixture::write_map(&dir),
        results: fixture::write_results(&dir, true),
        gt: fixture::write_query_dataset(&dir),
        database: fixture::write_database_dataset(&dir),
        dir,
    }
}

/// The panorama file of query frame `i` of the ground truth.
fn rgb_file(d: &Data, i: usize) -> PathBuf {
    Dataset::open(&d.gt).expect("gt").rgb_path(i)
}

fn serve_options(d: &Data) -> ServeOptions {
    ServeOptions {
        web_dir: web_dir(&d.dir),
        map: d.map.clone(),
        results: vec![d.results.clone()],
        labels: Vec::new(),
        gt: Some(d.gt.clone()),
        database: Some(d.database.clone()),
        port: 0,
    }
}

fn result_files(results: &Path) -> ResultFiles {
    ResultFiles {
        source: "data/results".into(),
        label: None,
        poses_jsonl: std::fs::read_to_string(results.join("poses.jsonl")).expect("poses"),
        points_ply: Some(std::fs::read(results.join("points.ply")).expect("ply")),
    }
}

#[test]
fn scene_json_holds_the_trail_the_ground_truth_and_panorama_urls() {
    let d = data("webdata-json");
    let site = Site::new(serve_options(&d)).expect("site");
    let scene = &site.scene;
    assert_eq!(scene.database.len(), fixture::database_centres().len());
    for (cam, c) in scene.database.iter().zip(fixture::database_centres()) {
        let centre = cam.camera_from_world.centre_in_world();
        assert!(
            (centre - Vector3::from(c.map(f64::from))).norm() < 1e-5,
            "{centre:?} vs {c:?}"
        );
    }
    let names: Vec<&str> = scene.ground_truth.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["q000", "q001", "q002"]);
    assert_eq!(
        scene.camera,
        Some(gucr_core::Camera::Equirectangular {
            width: 64,
            height: 32
        })
    );
    let urls: Vec<&str> = scene.panoramas.iter().map(|p| p.url.as_str()).collect();
    assert_eq!(
        urls,
        [
            "data/query/q000.png?size=1024",
            "data/query/q001.png?size=1024",
            "data/query/q002.png?size=1024"
        ]
    );
    assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
    // The JSON round-trips, and garbage is a typed error.
    let back = SceneData::from_json(&scene.to_json()).expect("parses");
    assert_eq!(&back, scene);
    let err = SceneData::from_json("{\"database\": 3}").expect_err("bad json");
    assert!(err.to_string().contains("scene.json"), "{err}");
}

#[test]
fn the_web_scene_from_scene_json_matches_the_desktop_scene() {
    let d = data("webdata-same");
    let desktop = Scene::load(&LoadOptions {
        map: d.map.clone(),
        results: vec![d.results.clone()],
        labels: Vec::new(),
        gt: Some(d.gt.clone()),
        database: Some(d.database.clone()),
    })
    .expect("desktop scene");
    let site = Site::new(serve_options(&d)).expect("site");
    let json = site.scene.to_json();
    let bytes = std::fs::read(&d.map).expect("map");
    let web = Scene::from_bytes(
        "data/map.gmap",
        &bytes,
        std::slice::from_ref(&result_files(&d.results)),
        Some(&SceneData::from_json(&json).expect("parses")),
    )
    .expect("web scene");
    assert_eq!(web.database.len(), 25);
    assert_eq!(web.database, desktop.database);
    assert_eq!(web.bounds, desktop.bounds);
    assert_eq!(
        web.methods[0].queries.len(),
        desktop.methods[0].queries.len()
    );
    for (w, k) in web.methods[0]
        .queries
        .iter()
        .zip(&desktop.methods[0].queries)
    {
        assert_eq!(w.truth, k.truth, "{}", w.name);
        assert!(w.truth.is_some(), "{} has no ground truth", w.name);
        assert_eq!(w.position_error_m, k.position_error_m);
    }
    // Without scene.json: no trail, no ground truth (the map alone).
    let bare = Scene::from_bytes(
        "data/map.gmap",
        &bytes,
        std::slice::from_ref(&result_files(&d.results)),
        None,
    )
    .expect("bare");
    assert!(bare.database.is_empty() && bare.methods[0].queries.iter().all(|q| q.truth.is_none()));
    // Ground truth of other frames: a warning, as on the desktop.
    let mut other = SceneData::from_json(&json).expect("parses");
    for g in &mut other.ground_truth {
        g.name.insert(0, 'x');
    }
    let unmatched = Scene::from_bytes(
        "data/map.gmap",
        &bytes,
        std::slice::from_ref(&result_files(&d.results)),
        Some(&other),
    )
    .expect("unmatched");
    assert!(
        unmatched.warnings.iter().any(|w| w.contains("--gt")),
        "{:?}",
        unmatched.warnings
    );
}

#[test]
fn a_missing_dataset_is_an_error_naming_it() {
    let d = data("webdata-missing");
    let err = Site::new(ServeOptions {
        gt: Some(d.dir.join("no-such-queries")),
        ..serve_options(&d)
    })
    .expect_err("missing gt");
    assert!(err.to_string().contains("no-such-queries"), "{err}");
    let err = Server::bind(ServeOptions {
        database: Some(d.dir.join("no-such-db")),
        ..serve_options(&d)
    })
    .expect_err("missing database");
    assert!(err.to_string().contains("no-such-db"), "{err}");
}

#[test]
fn query_routes_serve_only_the_datasets_panoramas() {
    let d = data("webdata-routes");
    let site = Site::new(serve_options(&d)).expect("site");
    let rgb = rgb_file(&d, 1);
    assert!(rgb.is_file(), "{}", rgb.display());
    assert_eq!(
        route(&site, "/data/query/q001.png"),
        Some(Routed::File(rgb.clone()))
    );
    for outside in [
        "/data/query/../tiny.gmap",
        "/data/query/..%2Ftiny.gmap",
        "/data/query/%2e%2e/tiny.gmap",
        "/data/query/q001.png/../../tiny.gmap",
        "/data/query/../queries/images/q001.png",
        "/data/query/q001",
        "/data/query/q999.png",
        "/data/query/",
        "/data/query",
        "/data/queries/images/q001.png",
        "/data/scene.json/../tiny.gmap",
        "/data/results/../queries/images/q001.png",
    ] {
        assert_eq!(route(&site, outside), None, "{outside}");
    }
    // URL components keep letters, digits, - _ . and encode the rest.
    assert_eq!(url_component("a b/../c%"), "a%20b%2F..%2Fc%25");
    assert_eq!(
        format!("{QUERY_ROUTE}/{}", url_component("q 1")),
        "data/query/q%201"
    );

    // Over HTTP: scene.json and a panorama, and 404s outside.
    let server = Server::bind(serve_options(&d)).expect("binds");
    let port = server.port();
    assert!(
        server.url().ends_with("&scene=data/scene.json"),
        "{}",
        server.url()
    );
    std::thread::spawn(move || server.run());
    let (head, body) = get(port, "/data/scene.json");
    assert!(head.contains("application/json"), "{head}");
    let served = SceneData::from_json(std::str::from_utf8(&body).expect("utf-8")).expect("json");
    assert_eq!(served, site.scene);
    let (head, body) = get(port, "/data/query/q001.png");
    assert!(
        head.starts_with("HTTP/1.1 200") && head.contains("image/png"),
        "{head}"
    );
    assert_eq!(body, std::fs::read(&rgb).expect("png"));
    for outside in ["/data/query/../tiny.gmap", "/data/query/%2e%2e/tiny.gmap"] {
        let (head, _) = get(port, outside);
        assert!(head.starts_with("HTTP/1.1 404"), "{outside}: {head}");
    }

    // Thumbnails: scaled to the width asked for, aspect kept; a width at or
    // above the panorama's gives it at full size; a bad size is a 400 that
    // says what to give; the route table still decides what is served.
    let full = image::load_from_memory(&std::fs::read(&rgb).expect("png")).expect("decodes");
    for (size, want) in [(16, (16, 8)), (48, (48, 24)), (1024, (64, 32))] {
        let (head, body) = get(port, &format!("/data/query/q001.png?size={size}"));
        assert!(
            head.starts_with("HTTP/1.1 200") && head.contains("image/png"),
            "{head}"
        );
        let thumb = image::load_from_memory(&body).expect("a PNG");
        assert_eq!((thumb.width(), thumb.height()), want, "size={size}");
        if size == 1024 {
            assert_eq!(thumb.to_rgb8(), full.to_rgb8());
        }
    }
    for bad in ["0", "8", "99999", "wide", ""] {
        let (head, body) = get(port, &format!("/data/query/q001.png?size={bad}"));
        assert!(head.starts_with("HTTP/1.1 400"), "size={bad}: {head}");
        assert!(
            String::from_utf8_lossy(&body).contains("16 to 8192"),
            "size={bad}"
        );
    }
    assert_eq!(route(&site, "/data/query/q999.png?size=64"), None);
    assert_eq!(
        route(&site, "/data/query/q001.png?size=64"),
        Some(Routed::Thumbnail {
            file: rgb.clone(),
            width: 64
        })
    );
}

fn app_with_urls(d: &Data) -> Harness<'static, ViewerApp> {
    let site = Site::new(serve_options(d)).expect("site");
    let bytes = std::fs::read(&d.map).expect("map");
    let scene = Scene::from_bytes(
        "data/map.gmap",
        &bytes,
        std::slice::from_ref(&result_files(&d.results)),
        Some(&site.scene),
    )
    .expect("web scene");
    let mut h = Harness::builder()
        .with_size([900.0, 700.0])
        .build_eframe(move |cc| {
            let mut app = ViewerApp::with_scene(cc, LoadOptions::default(), None, None);
            app.set_scene(Ok(scene));
            app.select(0);
            app
        });
    h.run();
    h
}

#[test]
fn the_app_asks_for_the_selected_panorama_and_shows_what_it_gets() {
    let d = data("webdata-app");
    let mut h = app_with_urls(&d);
    assert_eq!(
        h.state().wanted_panorama(),
        Some("data/query/q000.png?size=1024")
    );
    assert!(!h.state().panorama_shown());
    let png = std::fs::read(rgb_file(&d, 0)).expect("png");
    h.state_mut()
        .provide_panorama("data/query/q000.png?size=1024", Ok(&png));
    h.run();
    assert!(h.state().panorama_shown());
    assert_eq!(h.state().wanted_panorama(), None);

    // A failed fetch or a corrupt image shows a message, no panic, no retry loop.
    let mut h = app_with_urls(&d);
    h.state_mut()
        .provide_panorama("data/query/q000.png?size=1024", Ok(b"not an image"));
    h.run();
    assert!(!h.state().panorama_shown());
    assert_eq!(h.state().wanted_panorama(), None);
    h.get_by_label_contains("not a PNG or JPEG");
    let mut h = app_with_urls(&d);
    h.state_mut()
        .provide_panorama("data/query/q000.png?size=1024", Err("HTTP 404".into()));
    h.run();
    h.get_by_label_contains("HTTP 404");
}

#[test]
fn a_thumbnail_panorama_gets_the_label_overlay_scaled() {
    let d = data("webdata-overlay");
    let desktop = Scene::load(&LoadOptions {
        map: d.map.clone(),
        results: vec![d.results.clone()],
        labels: Vec::new(),
        gt: Some(d.gt.clone()),
        database: None,
    })
    .expect("scene");
    let full = gucr_view::app::panorama_image(&desktop, 0, Some(0))
        .expect("loads")
        .expect("one");
    // The same overlay on a fetched full-size image, and on a half-size one.
    let png = std::fs::read(rgb_file(&d, 0)).expect("png");
    let rgb = gucr_view::app::decode_panorama("q000.png", &png).expect("decodes");
    let camera = *desktop.query_dataset.as_ref().expect("dataset").camera();
    let fetched = gucr_view::app::overlay_panorama(&desktop, 0, &camera, &rgb, Some(0));
    assert_eq!(fetched.pixels, full.pixels);
    let half = gucr_core::dataset::RgbImage {
        width: 32,
        height: 16,
        data: vec![[128, 128, 128]; 32 * 16],
    };
    let small = gucr_view::app::overlay_panorama(&desktop, 0, &camera, &half, Some(0));
    assert_eq!(small.size, [32, 16]);
    let rows: Vec<usize> = (0..32 * 16)
        .filter(|&i| small.pixels[i].r() != 128 || small.pixels[i].b() != 128)
        .map(|i| i / 32)
        .collect();
    assert!(!rows.is_empty(), "no label drawn on the thumbnail");
    assert!(rows.iter().all(|&r| r >= 8), "rows {rows:?}");
}
