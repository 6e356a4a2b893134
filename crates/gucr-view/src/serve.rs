//! `gucr view --serve`: serves the web build (`target/web/`, made by
//! `scripts/build-web.sh`) and one map with its results on 127.0.0.1, with
//! `std::net` and a thread per connection: GET and HEAD only, no keep-alive.
//!
//! Routes: `/` is the page; `/<file>` a file of the web build; `/data/map.gmap`
//! the map; `/data/results/<file>` a file of the results folder;
//! `/data/scene.json` the [`SceneData`] derived from the dataset folders
//! (database trail, ground truth, panorama URLs; built once, at bind, by
//! [`gather_datasets`], the desktop viewer's dataset reader);
//! `/data/query/<name>.<ext>` the panorama of the query frame `<name>` of the
//! ground-truth dataset. Nothing else is readable (no `..`, no sub-folders:
//! query panoramas are looked up in a table of the dataset's frames, never
//! joined from the request).

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use gucr_core::map::GMap;

use crate::error::ViewError;
use crate::scene::{LoadOptions, PanoramaRef, SceneData, gather_datasets};

/// The page of the web build.
pub const INDEX: &str = "index.html";
/// The wasm module that `wasm-bindgen --target web` writes.
pub const WASM: &str = "gucr_view_bg.wasm";
/// Where the page fetches the map from.
pub const MAP_ROUTE: &str = "data/map.gmap";
/// Where the page fetches the results folder from.
pub const RESULTS_ROUTE: &str = "data/results";
/// Where the page fetches the [`SceneData`] from.
pub const SCENE_ROUTE: &str = "data/scene.json";
/// The folder of query panoramas.
pub const QUERY_ROUTE: &str = "data/query";

/// What to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The web build folder (see [`find_web_build`]).
    pub web_dir: PathBuf,
    /// The map file.
    pub map: PathBuf,
    /// A results folder of `gucr localise --out`.
    pub results: Option<PathBuf>,
    /// The query dataset with ground truth and panoramas (default: the
    /// results' `metrics.json` `ground_truth`).
    pub gt: Option<PathBuf>,
    /// The database dataset (default: the map's provenance).
    pub database: Option<PathBuf>,
    /// The port; 0 picks a free one.
    pub port: u16,
}

/// What is served: the options and what was derived from the datasets.
#[derive(Debug, Clone)]
pub struct Site {
    /// The options it was made from.
    pub options: ServeOptions,
    /// `/data/scene.json`.
    pub scene: SceneData,
    scene_json: Arc<Vec<u8>>,
    /// Query panorama routes (`data/query/<name>.<ext>`) to their files.
    panoramas: HashMap<String, PathBuf>,
}

impl Site {
    /// Reads the map and the dataset folders (as the desktop viewer does)
    /// into the [`SceneData`], with a panorama URL per ground-truth frame.
    pub fn new(options: ServeOptions) -> Result<Self, ViewError> {
        let map = GMap::open(&options.map)?;
        let datasets = gather_datasets(
            &map,
            &LoadOptions {
                map: options.map.clone(),
                results: options.results.clone(),
                gt: options.gt.clone(),
                database: options.database.clone(),
            },
        )?;
        let mut scene = datasets.data;
        let mut panoramas = HashMap::new();
        if let Some(dataset) = &datasets.query {
            for (i, frame) in dataset.frames().iter().enumerate() {
                let file = dataset.rgb_path(i);
                let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("png");
                let url = format!(
                    "{QUERY_ROUTE}/{}.{}",
                    url_component(&frame.name),
                    url_component(ext)
                );
                panoramas.insert(url.clone(), file);
                scene.panoramas.push(PanoramaRef {
                    name: frame.name.clone(),
                    url,
                });
            }
        }
        let scene_json = Arc::new(scene.to_json().into_bytes());
        Ok(Self {
            options,
            scene,
            scene_json,
            panoramas,
        })
    }
}

/// `s` with every byte but ASCII letters, digits, `-`, `_` and `.`
/// percent-encoded (a URL path component).
pub fn url_component(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.') {
            out.push(char::from(b));
        } else {
            const HEX: &[u8; 16] = b"0123456789ABCDEF";
            out.push('%');
            out.push(char::from(HEX[usize::from(b >> 4)]));
            out.push(char::from(HEX[usize::from(b & 15)]));
        }
    }
    out
}

/// What a request path is answered with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Routed {
    /// A file.
    File(PathBuf),
    /// `/data/scene.json`.
    SceneJson,
}

/// The web build folder: `explicit` if given, else `$GUCR_WEB_DIR`, else
/// `target/web` next to the running executable (`target/debug/gucr` →
/// `target/web`), else `target/web` under the working directory. Errors say
/// how to build it when none holds the page and the wasm module.
pub fn find_web_build(explicit: Option<&Path>) -> Result<PathBuf, ViewError> {
    let mut candidates = Vec::new();
    if let Some(dir) = explicit {
        candidates.push(dir.to_path_buf());
    } else {
        if let Some(dir) = std::env::var_os("GUCR_WEB_DIR") {
            candidates.push(PathBuf::from(dir));
        }
        if let Some(target) = std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().and_then(Path::parent).map(Path::to_path_buf))
        {
            candidates.push(target.join("web"));
        }
        candidates.push(PathBuf::from("target").join("web"));
    }
    if let Some(found) = candidates
        .iter()
        .find(|d| d.join(INDEX).is_file() && d.join(WASM).is_file())
    {
        return Ok(found.clone());
    }
    Err(missing_build(&candidates))
}

fn missing_build(looked: &[PathBuf]) -> ViewError {
    let looked: Vec<String> = looked.iter().map(|d| d.display().to_string()).collect();
    ViewError::Argument(format!(
        "the web build is missing (no {INDEX} and {WASM} in {}); build it with \
         scripts/build-web.sh (or make test-web), or pass --web-dir",
        looked.join(", ")
    ))
}

/// A bound server.
#[derive(Debug)]
pub struct Server {
    listener: TcpListener,
    site: Arc<Site>,
}

impl Server {
    /// Checks the web build, the map and the results, reads the datasets
    /// ([`Site::new`]) and binds 127.0.0.1.
    pub fn bind(options: ServeOptions) -> Result<Self, ViewError> {
        for name in [INDEX, WASM] {
            if !options.web_dir.join(name).is_file() {
                return Err(missing_build(std::slice::from_ref(&options.web_dir)));
            }
        }
        if !options.map.is_file() {
            return Err(ViewError::Argument(format!(
                "the map {} is not a file; pass the .gmap of `gucr map build`",
                options.map.display()
            )));
        }
        if let Some(r) = &options.results
            && !r.join("poses.jsonl").is_file()
        {
            return Err(ViewError::Argument(format!(
                "{} has no poses.jsonl; pass the --out folder of `gucr localise`",
                r.display()
            )));
        }
        let site = Site::new(options)?;
        let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, site.options.port));
        let listener = TcpListener::bind(addr).map_err(|e| {
            ViewError::Argument(format!(
                "cannot listen on {addr}: {e}; pick another --port (0: any free one)"
            ))
        })?;
        Ok(Self {
            listener,
            site: Arc::new(site),
        })
    }

    /// What it serves.
    pub fn site(&self) -> &Site {
        &self.site
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.listener.local_addr().map_or(0, |a| a.port())
    }

    /// The page's URL, with the map, results and scene JSON in its query.
    pub fn url(&self) -> String {
        let mut url = format!("http://127.0.0.1:{}/?map={MAP_ROUTE}", self.port());
        if self.site.options.results.is_some() {
            url.push_str("&results=");
            url.push_str(RESULTS_ROUTE);
        }
        url.push_str("&scene=");
        url.push_str(SCENE_ROUTE);
        url
    }

    /// Serves until the process ends, one thread per connection.
    pub fn run(&self) {
        for stream in self.listener.incoming() {
            let Ok(stream) = stream else { continue };
            let site = Arc::clone(&self.site);
            std::thread::spawn(move || {
                // A client that goes away mid-answer is no error of ours.
                let _ = handle(stream, &site);
            });
        }
    }
}

/// What a request path maps to, if anything.
pub fn route(site: &Site, path: &str) -> Option<Routed> {
    let options = &site.options;
    let path = path.split(['?', '#']).next().unwrap_or("");
    let path = path.strip_prefix('/')?;
    let plain = |name: &str| {
        !name.is_empty()
            && !name.starts_with('.')
            && !name.contains(['/', '\\', '%'])
            && name != ".."
    };
    if path.is_empty() {
        return Some(Routed::File(options.web_dir.join(INDEX)));
    }
    if path == MAP_ROUTE {
        return Some(Routed::File(options.map.clone()));
    }
    if path == SCENE_ROUTE {
        return Some(Routed::SceneJson);
    }
    if path.starts_with(QUERY_ROUTE) {
        return site.panoramas.get(path).cloned().map(Routed::File);
    }
    if let Some(name) = path
        .strip_prefix(RESULTS_ROUTE)
        .and_then(|p| p.strip_prefix('/'))
    {
        return options
            .results
            .as_ref()
            .filter(|_| plain(name))
            .map(|r| Routed::File(r.join(name)));
    }
    plain(path).then(|| Routed::File(options.web_dir.join(path)))
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript",
        Some("wasm") => "application/wasm",
        Some("json") => "application/json",
        Some("jsonl" | "tum" | "txt") => "text/plain; charset=utf-8",
        Some("png") => "image/png",
        Some("jpg" | "jpeg") => "image/jpeg",
        _ => "application/octet-stream",
    }
}

fn handle(stream: TcpStream, site: &Site) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream);
    let mut request_line = String::new();
    reader.read_line(&mut request_line)?;
    // Skip the headers.
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 || line == "\r\n" || line == "\n" {
            break;
        }
    }
    let mut stream = reader.into_inner();
    let mut parts = request_line.split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    if method != "GET" && method != "HEAD" {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
            true,
        );
    }
    let with_body = method == "GET";
    match route(site, path) {
        Some(Routed::SceneJson) => respond(
            &mut stream,
            "200 OK",
            "application/json",
            &site.scene_json,
            with_body,
        ),
        Some(Routed::File(f)) if f.is_file() => match std::fs::read(&f) {
            Ok(bytes) => respond(&mut stream, "200 OK", content_type(&f), &bytes, with_body),
            Err(e) => respond(
                &mut stream,
                "500 Internal Server Error",
                "text/plain",
                format!("{e}\n").as_bytes(),
                true,
            ),
        },
        _ => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            format!("not found: {path}\n").as_bytes(),
            true,
        ),
    }
}

fn respond(
    stream: &mut TcpStream,
    status: &str,
    content_type: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    if with_body {
        stream.write_all(body)?;
    }
    stream.flush()
}
