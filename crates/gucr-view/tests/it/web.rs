//! The web build's native parts: scenes from bytes (what the page fetches)
//! and `gucr view --serve`'s HTTP server.

use std::fmt::Write as _;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;

use gucr_view::serve::{Routed, ServeOptions, Server, Site, find_web_build, route};
use gucr_view::{LoadOptions, ResultFiles, Scene, ViewError};

use crate::fixture;

fn files(results: &Path, with_points: bool) -> ResultFiles {
    ResultFiles {
        source: "http://127.0.0.1/data/results".into(),
        label: None,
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
        results: vec![results.clone()],
        labels: Vec::new(),
        ..LoadOptions::default()
    })
    .expect("loads from disk");
    let bytes = std::fs::read(&map).expect("map bytes");
    let from_bytes = Scene::from_bytes(
        "tiny.gmap",
        &bytes,
        std::slice::from_ref(&files(&results, true)),
        None,
    )
    .expect("from bytes");
    assert_eq!(
        from_bytes.map_points.positions,
        from_disk.map_points.positions
    );
    assert_eq!(from_bytes.map_points.labels, from_disk.map_points.labels);
    assert_eq!(from_bytes.cuboids.len(), from_disk.cuboids.len());
    assert_eq!(from_bytes.bounds, from_disk.bounds);
    assert_eq!(from_bytes.methods[0].queries.len(), 3);
    for (a, b) in from_bytes.methods[0]
        .queries
        .iter()
        .zip(&from_disk.methods[0].queries)
    {
        assert_eq!(
            (a.name.as_str(), a.ok, a.num_inliers),
            (b.name.as_str(), b.ok, b.num_inliers)
        );
    }
    let (p, q) = (
        from_bytes.methods[0].predicted.as_ref().expect("predicted"),
        from_disk.methods[0].predicted.as_ref().expect("predicted"),
    );
    assert_eq!(p.offsets, q.offsets);
    assert_eq!(p.positions, q.positions);
    assert_eq!(p.error_m, q.error_m);
    // The map alone, and results without points.ply (a warning).
    let alone = Scene::from_bytes("tiny.gmap", &bytes, &[], None).expect("map alone");
    assert!(alone.methods.is_empty() && alone.rows.is_empty() && alone.predicted_len() == 0);
    let no_ply = Scene::from_bytes(
        "tiny.gmap",
        &bytes,
        std::slice::from_ref(&files(&results, false)),
        None,
    )
    .expect("no ply");
    assert!(no_ply.methods[0].predicted.is_none());
    assert!(no_ply.warnings.iter().any(|w| w.contains("points.ply")));
}

#[test]
fn bad_bytes_are_typed_errors_naming_the_source() {
    let dir = fixture::temp_dir("web-bad");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    let bytes = std::fs::read(&map).expect("map bytes");
    let truncated = Scene::from_bytes("tiny.gmap", &bytes[..bytes.len() / 2], &[], None)
        .expect_err("truncated map");
    assert!(matches!(truncated, ViewError::Map(_)), "{truncated}");
    let mut bad = files(&results, true);
    bad.poses_jsonl.insert_str(0, "{not json\n");
    let err = Scene::from_bytes("tiny.gmap", &bytes, std::slice::from_ref(&bad), None)
        .expect_err("bad poses");
    let text = err.to_string();
    assert!(
        text.contains("data/results/poses.jsonl") && text.contains("line 1"),
        "{text}"
    );
    let mut bad = files(&results, true);
    bad.points_ply = bad.points_ply.map(|p| p[..p.len() - 7].to_vec());
    let err = Scene::from_bytes("tiny.gmap", &bytes, std::slice::from_ref(&bad), None)
        .expect_err("truncated ply");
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
    let other = fixture::write_results_named(&dir, "other", &fixture::ESTIMATES_B, false);
    let server = Server::bind(ServeOptions {
        web_dir: web_dir(&dir),
        map: map.clone(),
        results: vec![results.clone(), other.clone()],
        labels: vec!["ours".into(), "other run".into()],
        gt: None,
        database: None,
        port: 0,
    })
    .expect("binds");
    let port = server.port();
    assert_eq!(
        server.url(),
        format!(
            "http://127.0.0.1:{port}/?map=data/map.gmap&results=data/results/0&label=ours\
             &results=data/results/1&label=other%20run&scene=data/scene.json"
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
    // The k-th results folder; a bare file name is the first's.
    for route in ["/data/results/points.ply", "/data/results/0/points.ply"] {
        let (_, body) = get(port, route);
        assert_eq!(
            body,
            std::fs::read(results.join("points.ply")).expect("ply"),
            "{route}"
        );
    }
    let (_, body) = get(port, "/data/results/1/poses.jsonl");
    assert_eq!(
        body,
        std::fs::read(other.join("poses.jsonl")).expect("poses")
    );
    for outside in [
        "/../tiny.gmap",
        "/data/results/../tiny.gmap",
        "/data/results/%2e%2e/tiny.gmap",
        "/web/index.html",
        "/missing.js",
        "/data/results/nothing.json",
        "/data/results/2/poses.jsonl",
        "/data/results/0/../tiny.gmap",
        "/data/results/x/poses.jsonl",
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
        results: Vec::new(),
        labels: Vec::new(),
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
        results: Vec::new(),
        labels: Vec::new(),
        gt: None,
        database: None,
        port: 0,
    };
    let err = Server::bind(options.clone()).expect_err("no map");
    assert!(err.to_string().contains("none.gmap"), "{err}");
    let err = Server::bind(ServeOptions {
        map: fixture::write_map(&dir),
        results: vec![dir.clone()],
        labels: Vec::new(),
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

/// A server of `dir`'s web build, `map` and `results` on a free port, run
/// on its own thread; its port.
fn serve_in_background(
    dir: &Path,
    map: std::path::PathBuf,
    results: Vec<std::path::PathBuf>,
) -> u16 {
    let server = Server::bind(ServeOptions {
        web_dir: web_dir(dir),
        map,
        results,
        labels: Vec::new(),
        gt: None,
        database: None,
        port: 0,
    })
    .expect("binds");
    let port = server.port();
    std::thread::spawn(move || server.run());
    port
}

/// Sends raw bytes and returns the status line (the server closes after it).
fn raw(port: u16, request: &[u8]) -> String {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connects");
    // The server may answer and close before it has read everything.
    let _ = s.write_all(request);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    String::from_utf8_lossy(&answer)
        .lines()
        .next()
        .unwrap_or("")
        .to_owned()
}

#[test]
fn serve_refuses_links_out_of_its_roots_oversized_requests_and_foreign_hosts() {
    let dir = fixture::temp_dir("web-hostile");
    let map = fixture::write_map(&dir);
    let results = fixture::write_results(&dir, true);
    // A results file that links out of the served folders.
    let secret = dir.join("secret.txt");
    std::fs::write(&secret, b"not for the browser").unwrap();
    std::os::unix::fs::symlink(&secret, results.join("leak.json")).unwrap();
    std::os::unix::fs::symlink("/etc/passwd", results.join("passwd.txt")).unwrap();
    let port = serve_in_background(&dir, map, vec![results.clone()]);
    for path in ["/data/results/leak.json", "/data/results/passwd.txt"] {
        let (head, body) = get(port, path);
        assert!(head.starts_with("HTTP/1.1 404"), "{path}: {head}");
        assert!(!String::from_utf8_lossy(&body).contains("root:"), "{path}");
    }
    // A file inside the roots is still served.
    let (head, _) = get(port, "/data/results/poses.jsonl");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    // A request line of 200 KB is cut at the limit, not buffered.
    let long = format!(
        "GET /{} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
        "a".repeat(200_000)
    );
    assert!(raw(port, long.as_bytes()).starts_with("HTTP/1.1 414"));
    // Too many headers.
    let mut many = String::from("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n");
    for i in 0..200 {
        writeln!(many, "X-{i}: y\r").expect("a String takes it");
    }
    many.push_str("\r\n");
    assert!(raw(port, many.as_bytes()).starts_with("HTTP/1.1 431"));
    // DNS rebinding: a page of another site that resolves to 127.0.0.1.
    for host in ["evil.example", "evil.example:80", "127.0.0.1:1"] {
        let status = raw(
            port,
            format!("GET / HTTP/1.1\r\nHost: {host}\r\n\r\n").as_bytes(),
        );
        assert!(status.starts_with("HTTP/1.1 421"), "{host}: {status}");
    }
    assert!(raw(port, b"GET / HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 421"));
    for host in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        "localhost".into(),
    ] {
        let status = raw(
            port,
            format!("GET / HTTP/1.1\r\nHost: {host}\r\n\r\n").as_bytes(),
        );
        assert!(status.starts_with("HTTP/1.1 200"), "{host}: {status}");
    }
}

#[test]
#[allow(clippy::disallowed_methods)] // polls a server thread: no event to wait on
fn serve_caps_concurrent_connections() {
    use gucr_view::serve::MAX_CONNECTIONS;
    let dir = fixture::temp_dir("web-connections");
    let port = serve_in_background(&dir, fixture::write_map(&dir), Vec::new());
    // Idle connections hold their threads until the read timeout; past the
    // cap the next one is answered 503 at once.
    let idle: Vec<TcpStream> = (0..MAX_CONNECTIONS)
        .map(|_| TcpStream::connect(("127.0.0.1", port)).expect("connects"))
        .collect();
    // Once the server has accepted them all (polled: a loaded machine may
    // take a moment), the next connection is refused.
    let mut refused = false;
    for _ in 0..100 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        if raw(port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").starts_with("HTTP/1.1 503") {
            refused = true;
            break;
        }
    }
    assert!(
        refused,
        "connection {} past the cap is answered 503",
        MAX_CONNECTIONS + 1
    );
    drop(idle);
    // Once they are gone, requests are served again.
    let mut served = false;
    for _ in 0..50 {
        std::thread::sleep(std::time::Duration::from_millis(100));
        if raw(port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").starts_with("HTTP/1.1 200") {
            served = true;
            break;
        }
    }
    assert!(served, "connections freed by closed clients are reused");
}
