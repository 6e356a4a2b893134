//! The web build (wasm32 + WebGL2): the desktop [`ViewerApp`] run by
//! eframe's web runner on a canvas of `web/index.html`.
//!
//! The page fetches the files (`?map=URL&results=URL` of a results folder) or
//! reads them from file pickers, and hands their bytes to
//! [`WebHandle::load`], which parses them into a [`Scene`] with
//! [`Scene::from_bytes`]. A browser cannot read dataset folders, so the web
//! view has no database trail, ground truth or panoramas.

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::prelude::*;

use crate::app::ViewerApp;
use crate::scene::{LoadOptions, ResultFiles, Scene};

/// A scene waiting for the next frame, and the context to wake it.
#[derive(Default)]
struct Inbox {
    scene: Option<Result<Scene, String>>,
    ctx: Option<egui::Context>,
}

/// The app with its inbox.
struct WebApp {
    inner: ViewerApp,
    inbox: Rc<RefCell<Inbox>>,
}

impl eframe::App for WebApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let incoming = self.inbox.borrow_mut().scene.take();
        if let Some(scene) = incoming {
            self.inner.set_scene(scene);
        }
        self.inner.ui(ui, frame);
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

    /// Parses a map (`map_name`: its URL or file name, for messages) and,
    /// optionally, the files of a results folder (`results_name`: its URL or
    /// folder name; `poses_jsonl`: `poses.jsonl`; `points_ply`: `points.ply`,
    /// if any), and shows them. Returns a one-line summary, or throws the
    /// error message (which the app shows too).
    pub fn load(
        &self,
        map_name: &str,
        map_bytes: &[u8],
        results_name: Option<String>,
        poses_jsonl: Option<String>,
        points_ply: Option<Vec<u8>>,
    ) -> Result<String, JsValue> {
        let results = poses_jsonl.map(|poses_jsonl| ResultFiles {
            source: results_name.unwrap_or_else(|| "results".to_owned()),
            poses_jsonl,
            points_ply,
        });
        let loaded =
            Scene::from_bytes(map_name, map_bytes, results.as_ref()).map_err(|e| e.to_string());
        let answer = match &loaded {
            Ok(scene) => Ok(summary(scene)),
            Err(e) => Err(JsValue::from_str(e)),
        };
        self.deliver(loaded);
        answer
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
        "{}: {} map points, {} cuboids, {} queries ({} localised), {} predicted points",
        scene.map_path.display(),
        scene.map_points.positions.len(),
        scene.cuboids.len(),
        scene.queries.len(),
        scene.queries.iter().filter(|q| q.ok).count(),
        scene
            .predicted
            .as_ref()
            .map_or(0, crate::scene::PredictedPoints::len),
    );
    for w in &scene.warnings {
        s.push_str("; warning: ");
        s.push_str(w);
    }
    s
}
