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
//! ground-truth dataset, and `/data/query/<name>.<ext>?size=W` the same
//! scaled to at most `W` pixels wide (a PNG, made once and kept in memory
//! within [`THUMBNAIL_CACHE_BYTES`]; `scene.json`'s panorama URLs ask for
//! [`THUMBNAIL_WIDTH`], so the page of a 1,000-query run never fetches a
//! full-size panorama). Nothing else is readable (no `..`, no sub-folders:
//! query panoramas are looked up in a table of the dataset's frames, never
//! joined from the request).
//!
//! The server treats every request as untrusted (ARCHITECTURE.md, "Trust
//! boundaries"): the request line and headers are read within
//! [`MAX_REQUEST_LINE`], [`MAX_HEADER_BYTES`] and [`MAX_HEADERS`]; the
//! `Host` header must name this machine's loopback address (a page on
//! another site that rebinds its DNS name to 127.0.0.1 is refused); at most
//! [`MAX_CONNECTIONS`] connections are served at once; and a file is served
//! only if it is a regular file whose canonical path (links resolved) lies
//! inside one of the served roots: the web build, the results folder, the
//! ground-truth dataset, or the map file itself.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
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

/// The width of the panoramas `scene.json` points the page at.
pub const THUMBNAIL_WIDTH: u32 = 1024;
/// The `?size=` a thumbnail request may ask for.
pub const THUMBNAIL_SIZES: std::ops::RangeInclusive<u32> = 16..=8192;
/// The encoded thumbnails kept in memory (bytes); beyond it the cache starts over.
pub const THUMBNAIL_CACHE_BYTES: usize = 256 << 20;

/// The longest request line read (bytes); longer is answered 414.
pub const MAX_REQUEST_LINE: usize = 8 * 1024;
/// The most header bytes read; more is answered 431.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;
/// The most header lines read; more is answered 431.
pub const MAX_HEADERS: usize = 100;
/// Connections served at once; more are answered 503 and closed.
pub const MAX_CONNECTIONS: usize = 32;

/// What to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The web build folder (see [`find_web_build`]).
    pub web_dir: PathBuf,
    /// The map file.
    pub map: PathBuf,
    /// Results folders of `gucr localise --out`, one method each, served as
    /// `/data/results/<k>/<file>` (k from 0, in this order).
    pub results: Vec<PathBuf>,
    /// The methods' names in the legend (default: the folders' names).
    pub labels: Vec<String>,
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
    /// Canonical folders a served file must lie in, and the canonical map.
    roots: Vec<PathBuf>,
    map_file: Option<PathBuf>,
    /// Encoded thumbnails by (file, width).
    thumbnails: Arc<Mutex<ThumbnailCache>>,
}

/// Thumbnails made so far, and their bytes.
#[derive(Debug, Default)]
struct ThumbnailCache {
    made: HashMap<(PathBuf, u32), Arc<Vec<u8>>>,
    bytes: usize,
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
                labels: options.labels.clone(),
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
                    url: format!("{url}?size={THUMBNAIL_WIDTH}"),
                });
            }
        }
        let scene_json = Arc::new(scene.to_json().into_bytes());
        let roots = [Some(options.web_dir.clone())]
            .into_iter()
            .chain(options.results.iter().cloned().map(Some))
            .chain([datasets.query.as_ref().map(|d| d.root().to_path_buf())])
            .flatten()
            .filter_map(|p| std::fs::canonicalize(p).ok())
            .collect();
        let map_file = std::fs::canonicalize(&options.map).ok();
        Ok(Self {
            options,
            scene,
            scene_json,
            panoramas,
            roots,
            map_file,
            thumbnails: Arc::default(),
        })
    }

    /// The PNG of `file` (a routed panorama) scaled to at most `width`
    /// pixels wide, keeping its aspect ratio; `None` when the file is not
    /// servable (see [`Site::open_servable`]); an error message when it does
    /// not decode. A panorama no wider than `width` is encoded as it is.
    pub fn thumbnail(&self, file: &Path, width: u32) -> Option<Result<Arc<Vec<u8>>, String>> {
        let key = (file.to_path_buf(), width);
        if let Some(done) = self.thumbnails.lock().ok()?.made.get(&key) {
            return Some(Ok(Arc::clone(done)));
        }
        let (opened, _) = self.open_servable(file)?;
        let made = make_thumbnail(opened, file, width).map(Arc::new);
        if let (Ok(bytes), Ok(mut cache)) = (&made, self.thumbnails.lock()) {
            if cache.bytes + bytes.len() > THUMBNAIL_CACHE_BYTES {
                cache.made.clear();
                cache.bytes = 0;
            }
            cache.bytes += bytes.len();
            cache.made.insert(key, Arc::clone(bytes));
        }
        Some(made)
    }

    /// `path` (a routed file) opened for serving, with its length, if it is
    /// a regular file whose canonical path lies inside a served root or is
    /// the map: a link out of the served folders is not followed.
    pub fn open_servable(&self, path: &Path) -> Option<(std::fs::File, u64)> {
        let canonical = std::fs::canonicalize(path).ok()?;
        let inside = self.map_file.as_ref() == Some(&canonical)
            || self.roots.iter().any(|root| canonical.starts_with(root));
        if !inside {
            return None;
        }
        let file = std::fs::File::open(&canonical).ok()?;
        let meta = file.metadata().ok()?;
        meta.is_file().then_some((file, meta.len()))
    }
}

/// Decodes `file` (within the image limits), scales it down to `width`
/// (triangle filter: every source pixel contributes) and encodes a PNG.
fn make_thumbnail(opened: std::fs::File, file: &Path, width: u32) -> Result<Vec<u8>, String> {
    let what = file.display().to_string();
    let reader = image::ImageReader::new(BufReader::new(opened))
        .with_guessed_format()
        .map_err(|e| format!("{what}: {e}"))?;
    let image = gucr_core::limits::decode_image(reader, &what)
        .map_err(|e| match e {
            gucr_core::limits::DecodeFailure::Limit(limit) => limit.to_string(),
            gucr_core::limits::DecodeFailure::Image(e) => format!("{what}: {e}"),
        })?
        .into_rgb8();
    let image = if image.width() > width {
        let height =
            (u64::from(image.height()) * u64::from(width) / u64::from(image.width())).max(1);
        let height = u32::try_from(height).unwrap_or(u32::MAX);
        image::imageops::resize(&image, width, height, image::imageops::FilterType::Triangle)
    } else {
        image
    };
    let mut png = Vec::new();
    image
        .write_with_encoder(image::codecs::png::PngEncoder::new_with_quality(
            &mut png,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        ))
        .map_err(|e| format!("{what}: {e}"))?;
    Ok(png)
}

/// A request's method, target and `Host` header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// `GET`, `HEAD`, ...
    pub method: String,
    /// The request target (`/data/map.gmap?x`).
    pub target: String,
    /// The `Host` header, if any.
    pub host: Option<String>,
}

/// A request refused before routing: the status line and a reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused {
    /// `400 Bad Request`, `414 URI Too Long`, ...
    pub status: &'static str,
    /// Why, for the body.
    pub reason: String,
}

fn refused(status: &'static str, reason: impl Into<String>) -> Refused {
    Refused {
        status,
        reason: reason.into(),
    }
}

/// One line of at most `max` bytes (its end of line included); `None` at
/// the end of the stream. Never buffers more than `max + 1` bytes.
fn bounded_line(reader: &mut impl BufRead, max: usize) -> std::io::Result<Option<Vec<u8>>> {
    let mut line = Vec::new();
    reader
        .by_ref()
        .take(max as u64 + 1)
        .read_until(b'\n', &mut line)?;
    Ok((!line.is_empty()).then_some(line))
}

/// Reads a request line and its headers within the limits
/// ([`MAX_REQUEST_LINE`], [`MAX_HEADER_BYTES`], [`MAX_HEADERS`]).
///
/// # Errors
/// [`Refused`] with the status to answer; I/O errors (a timeout, a client
/// gone) as `Err(None)`.
pub fn read_request(reader: &mut impl BufRead) -> Result<Request, Option<Refused>> {
    let io = |_: std::io::Error| None;
    let line = bounded_line(reader, MAX_REQUEST_LINE)
        .map_err(io)?
        .ok_or_else(|| Some(refused("400 Bad Request", "empty request")))?;
    if line.len() > MAX_REQUEST_LINE || !line.ends_with(b"\n") {
        return Err(Some(refused(
            "414 URI Too Long",
            format!("request line longer than {MAX_REQUEST_LINE} bytes"),
        )));
    }
    let line = String::from_utf8_lossy(&line);
    let mut parts = line.split_whitespace();
    let (Some(method), Some(target)) = (parts.next(), parts.next()) else {
        return Err(Some(refused("400 Bad Request", "malformed request line")));
    };
    let mut host = None;
    let (mut count, mut bytes) = (0usize, 0usize);
    // The loop ends at the empty line, or when the client closes.
    while let Some(header) = bounded_line(reader, MAX_HEADER_BYTES - bytes).map_err(io)? {
        bytes += header.len();
        count += 1;
        if bytes >= MAX_HEADER_BYTES || count > MAX_HEADERS || !header.ends_with(b"\n") {
            return Err(Some(refused(
                "431 Request Header Fields Too Large",
                format!("more than {MAX_HEADERS} headers or {MAX_HEADER_BYTES} header bytes"),
            )));
        }
        if header == b"\r\n" || header == b"\n" {
            break;
        }
        let header = String::from_utf8_lossy(&header);
        if let Some((name, value)) = header.split_once(':')
            && name.trim().eq_ignore_ascii_case("host")
        {
            host = Some(value.trim().to_owned());
        }
    }
    Ok(Request {
        method: method.to_owned(),
        target: target.to_owned(),
        host,
    })
}

/// `host` (a `Host` header) names this machine's loopback address, with no
/// port or with `port`. A DNS-rebinding page sends its own name and is
/// refused.
pub fn is_local_host(host: &str, port: u16) -> bool {
    let (name, given_port) = match host.rsplit_once(':') {
        Some((name, p)) if !name.ends_with(':') && p.chars().all(|c| c.is_ascii_digit()) => {
            (name, Some(p))
        }
        _ => (host, None),
    };
    let name_ok = matches!(
        name.to_ascii_lowercase().as_str(),
        "127.0.0.1" | "localhost" | "[::1]"
    );
    let port_ok = given_port.is_none_or(|p| p.parse::<u16>() == Ok(port));
    name_ok && port_ok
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
    /// A query panorama scaled to at most `width` pixels wide.
    Thumbnail {
        /// The panorama's file.
        file: PathBuf,
        /// The largest width asked for.
        width: u32,
    },
    /// A request for a served thing with a malformed query: answered 400.
    BadRequest(String),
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
        for r in &options.results {
            if !r.join("poses.jsonl").is_file() {
                return Err(ViewError::Argument(format!(
                    "{} has no poses.jsonl; pass the --out folder of `gucr localise`",
                    r.display()
                )));
            }
        }
        if options.labels.len() > options.results.len() {
            return Err(ViewError::Argument(format!(
                "{} --label given for {} --results: give one label per results folder, in the same order",
                options.labels.len(),
                options.results.len()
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

    /// The page's URL, with the map, each results folder (and its label)
    /// and the scene JSON in its query.
    pub fn url(&self) -> String {
        let options = &self.site.options;
        let mut url = format!("http://127.0.0.1:{}/?map={MAP_ROUTE}", self.port());
        for k in 0..options.results.len() {
            url.push_str("&results=");
            url.push_str(RESULTS_ROUTE);
            url.push('/');
            url.push_str(&k.to_string());
            if let Some(label) = options.labels.get(k) {
                url.push_str("&label=");
                url.push_str(&url_component(label));
            }
        }
        url.push_str("&scene=");
        url.push_str(SCENE_ROUTE);
        url
    }

    /// Serves until the process ends, one thread per connection, at most
    /// [`MAX_CONNECTIONS`] at once.
    pub fn run(&self) {
        let open = Arc::new(AtomicUsize::new(0));
        let port = self.port();
        for stream in self.listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            if open.fetch_add(1, Ordering::AcqRel) >= MAX_CONNECTIONS {
                open.fetch_sub(1, Ordering::AcqRel);
                let _ = stream.set_write_timeout(Some(Duration::from_secs(1)));
                let _ = respond(
                    &mut stream,
                    "503 Service Unavailable",
                    "text/plain",
                    b"too many connections\n",
                    true,
                );
                continue;
            }
            let site = Arc::clone(&self.site);
            let open = Arc::clone(&open);
            std::thread::spawn(move || {
                // A client that goes away mid-answer is no error of ours.
                let _ = handle(stream, &site, port);
                open.fetch_sub(1, Ordering::AcqRel);
            });
        }
    }
}

/// What a request path maps to, if anything.
pub fn route(site: &Site, target: &str) -> Option<Routed> {
    let options = &site.options;
    let target = target.split('#').next().unwrap_or("");
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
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
        let file = site.panoramas.get(path).cloned()?;
        let size = query.split('&').find_map(|kv| kv.strip_prefix("size="));
        return Some(match size {
            None => Routed::File(file),
            Some(text) => match text.parse::<u32>() {
                Ok(width) if THUMBNAIL_SIZES.contains(&width) => Routed::Thumbnail { file, width },
                _ => Routed::BadRequest(format!(
                    "size={text}: give the largest width in pixels, {} to {}",
                    THUMBNAIL_SIZES.start(),
                    THUMBNAIL_SIZES.end()
                )),
            },
        });
    }
    if let Some(rest) = path
        .strip_prefix(RESULTS_ROUTE)
        .and_then(|p| p.strip_prefix('/'))
    {
        // `<k>/<file>`: the k-th results folder; a bare `<file>`: the first.
        let (k, name) = match rest.split_once('/') {
            Some((k, name)) => (k.parse::<usize>().ok()?, name),
            None => (0, rest),
        };
        return options
            .results
            .get(k)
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

fn handle(stream: TcpStream, site: &Site, port: u16) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.set_write_timeout(Some(Duration::from_secs(30)))?;
    let mut reader = BufReader::new(stream);
    let request = read_request(&mut reader);
    let mut stream = reader.into_inner();
    let request = match request {
        Ok(r) => r,
        Err(Some(no)) => {
            let body = format!("{}\n", no.reason);
            return respond(&mut stream, no.status, "text/plain", body.as_bytes(), true);
        }
        Err(None) => return Ok(()),
    };
    if !request
        .host
        .as_deref()
        .is_some_and(|h| is_local_host(h, port))
    {
        return respond(
            &mut stream,
            "421 Misdirected Request",
            "text/plain",
            b"this server answers only requests for 127.0.0.1 or localhost\n",
            true,
        );
    }
    let (method, path) = (request.method.as_str(), request.target.as_str());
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
    let servable = match route(site, path) {
        Some(Routed::SceneJson) => {
            return respond(
                &mut stream,
                "200 OK",
                "application/json",
                &site.scene_json,
                with_body,
            );
        }
        Some(Routed::BadRequest(reason)) => {
            let body = format!("{reason}\n");
            return respond(
                &mut stream,
                "400 Bad Request",
                "text/plain",
                body.as_bytes(),
                true,
            );
        }
        Some(Routed::Thumbnail { file, width }) => match site.thumbnail(&file, width) {
            Some(Ok(png)) => return respond(&mut stream, "200 OK", "image/png", &png, with_body),
            Some(Err(reason)) => {
                let body = format!("{reason}\n");
                return respond(
                    &mut stream,
                    "500 Internal Server Error",
                    "text/plain",
                    body.as_bytes(),
                    true,
                );
            }
            None => None,
        },
        Some(Routed::File(f)) => site.open_servable(&f).map(|open| (f, open)),
        None => None,
    };
    let Some((f, (file, len))) = servable else {
        return respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            format!("not found: {path}\n").as_bytes(),
            true,
        );
    };
    write_head(&mut stream, "200 OK", content_type(&f), len)?;
    if with_body {
        // Streamed: a large map is never held in memory whole.
        std::io::copy(&mut file.take(len), &mut stream)?;
    }
    stream.flush()
}

fn respond(
    stream: &mut TcpStream,
    status: &str,
    content_type: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    write_head(stream, status, content_type, body.len() as u64)?;
    if with_body {
        stream.write_all(body)?;
    }
    stream.flush()
}

fn write_head(
    stream: &mut TcpStream,
    status: &str,
    content_type: &str,
    len: u64,
) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {len}\r\n\
         Cache-Control: no-store\r\nConnection: close\r\n\r\n"
    );
    stream.write_all(head.as_bytes())
}
