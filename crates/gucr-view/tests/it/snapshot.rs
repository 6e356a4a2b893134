//! egui_kittest snapshots of the app on the tiny scene (point cloud, trails,
//! cuboids, predictions), rendered through wgpu (lavapipe on CI). Regenerate
//! with `UPDATE_SNAPSHOTS=1 cargo test -p gucr-view --test it snapshot`.

use egui::accesskit::{Role, Toggled};
use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::{Harness, SnapshotOptions};
use gucr_view::app::SortKey;
use gucr_view::{LoadOptions, ViewerApp};

use crate::fixture;

fn options() -> SnapshotOptions {
    // Software rasterisers differ by a few levels at edges; text antialiasing too.
    SnapshotOptions::new().threshold(2.0).max_failed_pixels(400)
}

fn harness(select: Option<usize>, top_down: bool) -> Harness<'static, ViewerApp> {
    let dir = fixture::temp_dir("snapshot");
    let mut scene = fixture::scene(&dir);
    // The path is part of the picture: make it the same on every run.
    scene.map_path = "tiny.gmap".into();
    let mut harness = Harness::builder()
        .with_size([1100.0, 700.0])
        .wgpu()
        .build_eframe(move |cc| {
            let mut app = ViewerApp::with_scene(cc, LoadOptions::default(), Some(scene), None);
            if top_down {
                app.set_top_down(true, 720.0 / 700.0);
            }
            if let Some(i) = select {
                app.select(i);
            }
            app
        });
    harness.run();
    harness
}

#[test]
fn snapshot_overview() {
    let mut h = harness(None, false);
    h.snapshot_options("overview", &options());
}

#[test]
fn snapshot_top_down_with_selected_query() {
    let mut h = harness(Some(0), true);
    // Selecting flies to the query; go back to the top-down view of the map.
    h.state_mut().set_top_down(true, 720.0 / 440.0);
    h.run();
    h.snapshot_options("top_down_selected", &options());
}

#[test]
fn snapshot_load_error_is_shown_in_the_window() {
    // A fixed path: the message is part of the picture.
    let missing = std::path::PathBuf::from("/nonexistent/gucr-view/missing.gmap");
    let mut h = Harness::builder()
        .with_size([700.0, 300.0])
        .wgpu()
        .build_eframe(move |cc| {
            ViewerApp::new(
                cc,
                LoadOptions {
                    map: missing,
                    ..LoadOptions::default()
                },
            )
        });
    h.run();
    assert!(
        h.state()
            .load_error()
            .is_some_and(|e| e.contains("missing.gmap"))
    );
    h.snapshot_options("load_error", &options());
}

#[test]
fn snapshot_two_methods_side_by_side() {
    let dir = fixture::temp_dir("snapshot-methods");
    let mut scene = fixture::two_method_scene(&dir);
    scene.map_path = "tiny.gmap".into();
    let mut h = Harness::builder()
        .with_size([1300.0, 760.0])
        .wgpu()
        .build_eframe(move |cc| {
            let mut app = ViewerApp::with_scene(cc, LoadOptions::default(), Some(scene), None);
            // The second method's worst query first; the selection
            // highlights every method's camera of the row.
            app.sort_by(SortKey::PositionError(1), true);
            app.select(1);
            app
        });
    h.run();
    assert_eq!(h.state().shown_rows(), vec![2, 1, 0]);
    // Each method has its toggle (a checkbox named after it) and its legend entry.
    for name in ["ours", "other"] {
        let toggle = h.get_by_role_and_label(Role::CheckBox, name);
        assert_eq!(
            toggle.accesskit_node().toggled(),
            Some(Toggled::True),
            "{name} is shown"
        );
    }
    h.snapshot_options("two_methods", &options());
}

#[test]
fn snapshot_the_papers_curves_of_two_methods() {
    let dir = fixture::temp_dir("snapshot-plots");
    let mut scene = fixture::two_method_scene(&dir);
    scene.map_path = "tiny.gmap".into();
    let mut h = Harness::builder()
        .with_size([1100.0, 1100.0])
        .wgpu()
        .build_eframe(move |cc| {
            let mut app = ViewerApp::with_scene(cc, LoadOptions::default(), Some(scene), None);
            app.show_plots(true);
            app
        });
    h.run();
    // A legend entry per method and plot; the error plots count the failure.
    assert!(h.query_all_by_label("ours (1 of 3 failed)").count() >= 2);
    h.snapshot_options("plots", &options());
}
