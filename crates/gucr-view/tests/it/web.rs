//! The web build's native parts: scenes from bytes (what the page fetches)
//! and `gucr view --serve`'s HTTP server.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;

use gucr_view::serve::{Routed, ServeOptions, Server, Site, find_web_build, route};
use gucr_view::{LoadOptions, ResultFiles, Scene, ViewError};

use crate::fixture;

fn files(results: &Path, with_points: bool) -> ResultFiles {
    ResultFiles {
        source: "http://127.0.0.1/data/results".into(),
        poses_jsonl: std::fs::read_to_string(results.join("poses.jsonl")).expect("poses"),
        points_ply: with_points.then(|| std::fs::read(results.join("points.ply")).expect("ply")),
    }
}

#[test]
fn scene_from_bytes_matches_scene_from_files() {
    let dir = fixture::temp_dir("web-bytes");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    let from_disk = Scene::load(&LoadOptions {
        map: map.clone(),
        results: Some(results.clone()),
        ..LoadOptions::default()
    })
    .expect("loads from disk");
    let bytes = std::fs::read(&map).expect("map bytes");
    let from_bytes = Scene::from_bytes("tiny.gmap", &bytes, Some(&files(&results, true)), None)
        .expect("from bytes");
    assert_eq!(
        from_bytes.map_points.positions,
        from_disk.map_points.positions
    );
    assert_eq!(from_bytes.map_points.labels, from_disk.map_points.labels);
    assert_eq!(from_bytes.cuboids.len(), from_disk.cuboids.len());
    assert_eq!(from_bytes.bounds, from_disk.bounds);
    assert_eq!(from_bytes.queries.len(), 3);
    for (a, b) in from_bytes.queries.iter().zip(&from_disk.queries) {
        assert_eq!(
            (a.name.as_str(), a.ok, a.num_inliers),
            (b.name.as_str(), b.ok, b.num_inliers)
        );
    }
    let (p, q) = (
        from_bytes.predicted.as_ref().expect("predicted"),
        from_disk.predicted.as_ref().expect("predicted"),
    );
    assert_eq!(p.offsets, q.offsets);
    assert_eq!(p.positions, q.positions);
    assert_eq!(p.error_m, q.error_m);
    // The map alone, and results without points.ply (a warning).
    let alone = Scene::from_bytes("tiny.gmap", &bytes, None, None).expect("map alone");
    assert!(alone.queries.is_empty() && alone.predicted.is_none());
    let no_ply = Scene::from_bytes("tiny.gmap", &bytes, Some(&files(&results, false)), None)
        .expect("no ply");
    assert!(no_ply.predicted.is_none());
    assert!(no_ply.warnings.iter().any(|w| w.contains("points.ply")));
}

#[test]
fn bad_bytes_are_typed_errors_naming_the_source() {
    let dir = fixture::temp_dir("web-bad");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    let bytes = std::fs::read(&map).expect("map bytes");
    let truncated = Scene::from_bytes("tiny.gmap", &bytes[..bytes.len() / 2], None, None)
        .expect_err("truncated map");
    assert!(matches!(truncated, ViewError::Map(_)), "{truncated}");
    let mut bad = files(&results, true);
    bad.poses_jsonl.insert_str(0, "{not json\n");
    let err = Scene::from_bytes("tiny.gmap", &bytes, Some(&bad), None).expect_err("bad poses");
    let text = err.to_string();
    assert!(
        text.contains("data/results/poses.jsonl") && text.contains("line 1"),
        "{text}"
    );
    let mut bad = files(&results, true);
    bad.points_ply = bad.points_ply.map(|p| p[..p.len() - 7].to_vec());
    let err = Scene::from_bytes("tiny.gmap", &bytes, Some(&bad), None).expect_err("truncated ply");
    assert!(err.to_string().contains("points.ply"), "{err}");
}

/// A web build folder with the two files the server requires.
pub fn web_dir(dir: &Path) -> std::path::PathBuf {
    let web = dir.join("web");
    std::fs::create_dir_all(&web).expect("web dir");
    std::fs::write(
        web.join("index.html"),
        "<!doctype html><title>gucr view</title>",
    )
    .expect("page");
    std::fs::write(web.join("gucr_view_bg.wasm"), b"\0asm\x01\0\0\0").expect("wasm");
    std::fs::write(web.join("gucr_view.js"), "export default 1;").expect("js");
    web
}

pub fn get(port: u16, path: &str) -> (String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connects");
    write!(s, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").expect("request");
    let mut answer = Vec::new();
    s.read_to_end(&mut answer).expect("answer");
    let split = answer
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("header end");
    let head = String::from_utf8_lossy(&answer[..split]).into_owned();
    (head, answer[split + 4..].to_vec())
}

#[test]
fn serve_answers_the_page_the_build_and_the_data() {
    let dir = fixture::temp_dir("web-serve");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    let server = Server::bind(ServeOptions {
        web_dir: web_dir(&dir),
        map: map.clone(),
        results: Some(results.clone()),
        gt: None,
        database: None,
        port: 0,
    })
    .expect("binds");
    let port = server.port();
    assert_eq!(
        server.url(),
        format!(
            "http://127.0.0.1:{port}/?map=data/map.gmap&results=data/results&scene=data/scene.json"
        )
    );
    std::thread::spawn(move || server.run());
    let (head, body) = get(port, "/?map=data/map.gmap");
    assert!(
        head.starts_with("HTTP/1.1 200") && head.contains("text/html"),
        "{head}"
    );
    assert!(body.starts_with(b"<!doctype html>"));
    let (head, body) = get(port, "/gucr_view_bg.wasm");
    assert!(head.contains("application/wasm"), "{head}");
    assert_eq!(body, b"\0asm\x01\0\0\0");
    let (head, body) = get(port, "/data/map.gmap");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert_eq!(body, std::fs::read(&map).expect("map"));
    let (_, body) = get(port, "/data/results/points.ply");
    assert_eq!(
        body,
        std::fs::read(results.join("points.ply")).expect("ply")
    );
    for outside in [
        "/../tiny.gmap",
        "/data/results/../tiny.gmap",
        "/data/results/%2e%2e/tiny.gmap",
        "/web/index.html",
        "/missing.js",
        "/data/results/nothing.json",
    ] {
        let (head, _) = get(port, outside);
        assert!(head.starts_with("HTTP/1.1 404"), "{outside}: {head}");
    }
}

#[test]
fn serve_without_a_web_build_says_how_to_build_it() {
    let dir = fixture::temp_dir("web-missing");
    let map = fixture::write_map(&dir);
    let err = find_web_build(Some(&dir.join("nothing"))).expect_err("no build");
    assert!(err.to_string().contains("scripts/build-web.sh"), "{err}");
    let err = Server::bind(ServeOptions {
        web_dir: dir.join("nothing"),
        map,
        results: None,
        gt: None,
        database: None,
        port: 0,
    })
    .expect_err("no build");
    assert!(err.to_string().contains("make test-web"), "{err}");
    // A web build but no map, and results without poses.jsonl.
    let web = web_dir(&dir);
    let options = ServeOptions {
        web_dir: web,
        map: dir.join("none.gmap"),
        results: None,
        gt: None,
        database: None,
        port: 0,
    };
    let err = Server::bind(options.clone()).expect_err("no map");
    assert!(err.to_string().contains("none.gmap"), "{err}");
    let err = Server::bind(ServeOptions {
        map: fixture::write_map(&dir),
        results: Some(dir.clone()),
        ..options.clone()
    })
    .expect_err("no poses");
    assert!(err.to_string().contains("poses.jsonl"), "{err}");
    let site = Site::new(ServeOptions {
        map: fixture::write_map(&dir),
        ..options
    })
    .expect("site");
    assert_eq!(
        route(&site, "/"),
        Some(Routed::File(site.options.web_dir.join("index.html")))
    );
    assert_eq!(
        route(&site, "/data/results/poses.jsonl"),
        None,
        "no results given"
    );
    assert_eq!(
        route(&site, "/data/query/q000.png"),
        None,
        "no ground truth given"
    );
    assert_eq!(route(&site, "/data/scene.json"), Some(Routed::SceneJson));
}
