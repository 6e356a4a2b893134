//! The web build (wasm32 + WebGL2): the desktop [`ViewerApp`] run by
//! eframe's web runner on a canvas of `web/index.html`.
//!
//! The page fetches the files (`?map=URL`, `&results=URL` of a results
//! folder, repeated for each method with its `&label=NAME`, `&scene=URL` of
//! a [`SceneData`] JSON) or reads them from file pickers, and hands their
//! bytes to [`WebHandle::add_results`] (once per results folder) and
//! [`WebHandle::load`], which parses them into a
//! [`Scene`] with [`Scene::from_bytes`]. A browser cannot read dataset
//! folders, so the database trail, ground truth and panorama URLs come from
//! the scene JSON that `gucr view --serve` derives from them
//! (`/data/scene.json`); the page fetches the selected query's panorama
//! when [`WebHandle::wanted_panorama`] names one and hands it back with
//! [`WebHandle::provide_panorama`].

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::prelude::*;

use crate::app::ViewerApp;
use crate::scene::{LoadOptions, ResultFiles, Scene, SceneData};

/// A scene waiting for the next frame, and the context to wake it.
#[derive(Default)]
struct Inbox {
    scene: Option<Result<Scene, String>>,
    /// Fetched panoramas: URL and bytes (or the fetch error).
    panoramas: Vec<(String, Result<Vec<u8>, String>)>,
    /// The panorama the app waits for (copied out after each frame).
    wanted: Option<String>,
    /// A query to select once the scene is shown (`?select=N`).
    select: Option<usize>,
    /// The top-down view once the scene is shown (`?view=top`).
    top_down: bool,
    /// Whether the app shows a panorama (copied out after each frame).
    shown: bool,
    /// Results folders handed over for the next [`WebHandle::load`].
    results: Vec<ResultFiles>,
    ctx: Option<egui::Context>,
}

/// The app with its inbox.
struct WebApp {
    inner: ViewerApp,
    inbox: Rc<RefCell<Inbox>>,
}

impl eframe::App for WebApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let (incoming, panoramas, select, top_down) = {
            let mut inbox = self.inbox.borrow_mut();
            (
                inbox.scene.take(),
                std::mem::take(&mut inbox.panoramas),
                inbox.select,
                inbox.top_down,
            )
        };
        if let Some(scene) = incoming {
            self.inner.set_scene(scene);
            if let Some(i) = select
                && self.inner.scene().is_some_and(|s| i < s.rows.len())
            {
                self.inner.select(i);
            }
            if top_down {
                let rect = ui.ctx().content_rect();
                self.inner
                    .set_top_down(true, rect.width() / rect.height().max(1.0));
            }
        }
        for (url, bytes) in panoramas {
            self.inner
                .provide_panorama(&url, bytes.as_deref().map_err(Clone::clone));
        }
        self.inner.ui(ui, frame);
        let mut inbox = self.inbox.borrow_mut();
        inbox.wanted = self.inner.wanted_panorama().map(str::to_owned);
        inbox.shown = self.inner.panorama_shown();
    }
}

/// The viewer in a page: `new WebHandle()`, `await handle.start(canvas)`,
/// then `handle.load(...)` whenever files arrive.
#[wasm_bindgen]
pub struct WebHandle {
    runner: eframe::WebRunner,
    inbox: Rc<RefCell<Inbox>>,
}

#[wasm_bindgen]
impl WebHandle {
    /// A handle; nothing runs until [`WebHandle::start`].
    #[wasm_bindgen(constructor)]
    #[allow(clippy::new_without_default)] // a JS constructor
    pub fn new() -> Self {
        Self {
            runner: eframe::WebRunner::new(),
            inbox: Rc::new(RefCell::new(Inbox::default())),
        }
    }

    /// Starts the app on `canvas`, rendering through WebGL2.
    pub async fn start(&self, canvas: web_sys::HtmlCanvasElement) -> Result<(), JsValue> {
        let mut options = eframe::WebOptions::default();
        // WebGL2 only: WebGPU is missing or unstable in many browsers
        // (headless Chromium among them), and the renderer keeps to the
        // WebGL2 limits anyway.
        if let egui_wgpu::WgpuSetup::CreateNew(setup) = &mut options.wgpu_options.wgpu_setup {
            setup.instance_descriptor.backends = wgpu::Backends::GL;
        }
        let inbox = Rc::clone(&self.inbox);
        self.runner
            .start(
                canvas,
                options,
                Box::new(move |cc| {
                    inbox.borrow_mut().ctx = Some(cc.egui_ctx.clone());
                    let waiting = "no map loaded yet: open this page with \
                                   ?map=URL&results=URL, or pick the files above"
                        .to_owned();
                    let mut inner =
                        ViewerApp::with_scene(cc, LoadOptions::default(), None, Some(waiting));
                    let pending = inbox.borrow_mut().scene.take();
                    inner.set_scene(pending.unwrap_or_else(|| {
                        Err("loading the map ... (or pick the files above)".to_owned())
                    }));
                    Ok(Box::new(WebApp { inner, inbox }))
                }),
            )
            .await
    }

    /// Hands over the files of one results folder (`name`: its URL or
    /// folder name; `label`: the method's name in the legend, default the
    /// last part of `name`; `poses_jsonl`: `poses.jsonl`; `points_ply`:
    /// `points.ply`, if any) for the next [`WebHandle::load`]: call it once
    /// per method, in legend order.
    pub fn add_results(
        &self,
        name: String,
        label: Option<String>,
        poses_jsonl: String,
        points_ply: Option<Vec<u8>>,
    ) {
        self.inbox.borrow_mut().results.push(ResultFiles {
            source: name,
            label,
            poses_jsonl,
            points_ply,
        });
    }

    /// Parses a map (`map_name`: its URL or file name, for messages) with
    /// the results handed over by [`WebHandle::add_results`] since the last
    /// load, and shows them. Returns a one-line summary, or throws the
    /// error message (which the app shows too).
    /// `scene_json`: a [`SceneData`] (`/data/scene.json` of `gucr view
    /// --serve`: database trail, ground truth, panorama URLs), if any.
    pub fn load(
        &self,
        map_name: &str,
        map_bytes: &[u8],
        scene_json: Option<String>,
    ) -> Result<String, JsValue> {
        let results = std::mem::take(&mut self.inbox.borrow_mut().results);
        let loaded = scene_json
            .map(|text| SceneData::from_json(&text))
            .transpose()
            .and_then(|data| Scene::from_bytes(map_name, map_bytes, &results, data.as_ref()))
            .map_err(|e| e.to_string());
        let answer = match &loaded {
            Ok(scene) => Ok(summary(scene)),
            Err(e) => Err(JsValue::from_str(e)),
        };
        self.deliver(loaded);
        answer
    }

    /// Selects query `index` (and shows its panorama) once a scene is
    /// loaded, and whether to start in the top-down view (the page's
    /// `?select=N` and `?view=top`). Call before [`WebHandle::load`].
    pub fn set_initial_view(&self, select: Option<usize>, top_down: bool) {
        let mut inbox = self.inbox.borrow_mut();
        inbox.select = select;
        inbox.top_down = top_down;
    }

    /// The URL of the panorama the app waits for (the selected query's),
    /// if any: fetch it and pass it to [`WebHandle::provide_panorama`].
    pub fn wanted_panorama(&self) -> Option<String> {
        self.inbox.borrow().wanted.clone()
    }

    /// The fetched panorama of `url` (PNG or JPEG bytes), or, with `bytes`
    /// absent, the reason the fetch failed (`error`).
    pub fn provide_panorama(&self, url: &str, bytes: Option<Vec<u8>>, error: Option<String>) {
        let mut inbox = self.inbox.borrow_mut();
        let entry = bytes.ok_or_else(|| error.unwrap_or_else(|| format!("cannot fetch {url}")));
        inbox.panoramas.push((url.to_owned(), entry));
        // Asked for once: the app asks again only for another query.
        inbox.wanted = None;
        if let Some(ctx) = &inbox.ctx {
            ctx.request_repaint();
        }
    }

    /// Whether the selected query's panorama is shown (for tests).
    pub fn panorama_shown(&self) -> bool {
        self.inbox.borrow().shown
    }

    /// Shows an error in the app (a failed fetch, say).
    pub fn show_error(&self, message: &str) {
        self.deliver(Err(message.to_owned()));
    }

    /// Whether the app panicked (the page then shows the message).
    pub fn has_panicked(&self) -> bool {
        self.runner.has_panicked()
    }
}

impl WebHandle {
    fn deliver(&self, scene: Result<Scene, String>) {
        let mut inbox = self.inbox.borrow_mut();
        inbox.scene = Some(scene);
        if let Some(ctx) = &inbox.ctx {
            ctx.request_repaint();
        }
    }
}

/// What was loaded, in one line.
fn summary(scene: &Scene) -> String {
    let mut s = format!(
        "{}: {} map points, {} cuboids, {} database cameras, {} queries ({} with ground truth), \
         {} predicted points",
        scene.map_path.display(),
        scene.map_points.positions.len(),
        scene.cuboids.len(),
        scene.database.len(),
        scene.rows.len(),
        scene.rows.iter().filter(|r| r.truth.is_some()).count(),
        scene.predicted_len(),
    );
    for m in &scene.methods {
        s.push_str(&format!(
            "; {}: {} of {} localised",
            m.label,
            m.localised(),
            m.queries.len()
        ));
    }
    for w in &scene.warnings {
        s.push_str("; warning: ");
        s.push_str(w);
    }
    s
}
