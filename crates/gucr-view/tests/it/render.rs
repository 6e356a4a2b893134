//! Off-screen rendering: size, not blank, and the expected colours where the
//! camera projects known things (estimates red, truth green, database yellow,
//! bad predicted points red), plus the sequence slider and subsampling.

use gucr_view::render::{self, RenderSettings};
use gucr_view::{CameraSpec, HeadlessGpu, ViewCamera, camera_for, coverage};

use crate::fixture;

/// The off-screen frame's size in these tests.
pub(crate) const W: u32 = 480;
pub(crate) const H: u32 = 320;

pub(crate) fn gpu() -> HeadlessGpu {
    HeadlessGpu::new().expect("an adapter: install mesa-vulkan-drivers (scripts/setup.sh)")
}

/// The colour where `p` projects in a `W` x `H` frame of `camera`.
pub(crate) fn pixel(image: &image::RgbaImage, camera: &ViewCamera, p: [f64; 3]) -> [u8; 3] {
    let [x, y] = camera
        .project([p[0] as f32, p[1] as f32, p[2] as f32], W, H)
        .expect("point is on screen");
    let px = image.get_pixel(x as u32, y as u32).0;
    [px[0], px[1], px[2]]
}

fn close(a: [u8; 3], b: [u8; 4]) -> bool {
    (0..3).all(|k| a[k].abs_diff(b[k]) <= 2)
}

#[test]
fn top_down_shows_cameras_in_their_colours() {
    let dir = fixture::temp_dir("render");
    let scene = fixture::scene(&dir);
    let camera = camera_for(&scene, CameraSpec::Top, W as f32 / H as f32).expect("camera");
    let settings = RenderSettings {
        marker_size_px: 12.0,
        ..RenderSettings::default()
    };
    let image = gpu()
        .render(&scene, &camera, &settings, W, H)
        .expect("renders");
    assert_eq!(image.dimensions(), (W, H));
    assert!(coverage(&image) > 0.05, "coverage {}", coverage(&image));
    for e in fixture::ESTIMATES {
        let c = pixel(&image, &camera, e);
        assert!(
            close(c, render::ESTIMATE_COLOUR),
            "estimate at {e:?} is {c:?}"
        );
    }
    for t in fixture::TRUTHS {
        let c = pixel(&image, &camera, t);
        assert!(close(c, render::TRUTH_COLOUR), "truth at {t:?} is {c:?}");
    }
    // A database camera far from every query.
    let c = pixel(&image, &camera, [-24.0, 0.0, 2.0]);
    assert!(
        close(c, render::DATABASE_COLOUR),
        "database camera is {c:?}"
    );
    // Predicted points of query 0 at x = e + 3 + k / 2: even k are 1 m off
    // (red), odd k 0.1 m off (their label's colour, not red).
    let at = |k: f64| {
        [
            fixture::ESTIMATES[0][0] + 3.0 + 0.5 * k,
            fixture::ESTIMATES[0][1],
            0.5,
        ]
    };
    let c = pixel(&image, &camera, at(10.0));
    assert!(
        close(c, render::BAD_POINT_COLOUR),
        "bad predicted point is {c:?}"
    );
    let c = pixel(&image, &camera, at(11.0));
    let label = gucr_view::scene::label_colour(&scene.labels, 2);
    assert!(
        close(c, [label[0], label[1], label[2], 255]),
        "good predicted point is {c:?}"
    );
}

#[test]
fn layers_slider_and_subsampling_change_the_frame() {
    let dir = fixture::temp_dir("render-layers");
    let scene = fixture::scene(&dir);
    let gpu = gpu();
    let camera = camera_for(&scene, CameraSpec::Top, W as f32 / H as f32).expect("camera");
    let base = RenderSettings {
        marker_size_px: 12.0,
        ..RenderSettings::default()
    };
    // Hiding the estimates shows what is under query 1's estimate (not red).
    let hidden = RenderSettings {
        show_estimates: false,
        ..base.clone()
    };
    let image = gpu.render(&scene, &camera, &hidden, W, H).expect("renders");
    let c = pixel(&image, &camera, fixture::ESTIMATES[1]);
    assert!(
        !close(c, render::ESTIMATE_COLOUR),
        "hidden estimate still red: {c:?}"
    );
    // The slider at query 0 hides query 1's camera and points.
    let first_only = RenderSettings {
        last_query: Some(0),
        ..base.clone()
    };
    let image = gpu
        .render(&scene, &camera, &first_only, W, H)
        .expect("renders");
    assert!(close(
        pixel(&image, &camera, fixture::ESTIMATES[0]),
        render::ESTIMATE_COLOUR
    ));
    let c = pixel(&image, &camera, fixture::ESTIMATES[1]);
    assert!(
        !close(c, render::ESTIMATE_COLOUR),
        "query 1 shown past the slider: {c:?}"
    );
    let p1 = [
        fixture::ESTIMATES[1][0] + 3.0,
        fixture::ESTIMATES[1][1],
        0.5,
    ];
    assert!(!close(pixel(&image, &camera, p1), render::BAD_POINT_COLOUR));
    // Drawing a tenth of the map cloud covers fewer pixels.
    let points_only = |fraction: f32| RenderSettings {
        map_fraction: fraction,
        show_cuboids: false,
        show_database: false,
        show_truth: false,
        show_estimates: false,
        show_links: false,
        show_predicted: false,
        ..base.clone()
    };
    let full = coverage(
        &gpu.render(&scene, &camera, &points_only(1.0), W, H)
            .expect("renders"),
    );
    let tenth = coverage(
        &gpu.render(&scene, &camera, &points_only(0.1), W, H)
            .expect("renders"),
    );
    assert!(
        tenth < 0.5 * full && tenth > 0.0,
        "full {full}, tenth {tenth}"
    );
}

#[test]
fn query_camera_looks_at_the_query() {
    let dir = fixture::temp_dir("render-query");
    let scene = fixture::scene(&dir);
    let camera = camera_for(&scene, CameraSpec::Query(0), W as f32 / H as f32).expect("camera");
    let [x, y] = camera
        .project([5.0, 12.0, 2.0], W, H)
        .expect("the query's centre is on screen");
    assert!((x - W as f32 / 2.0).abs() < 1.0 && (y - H as f32 / 2.0).abs() < 1.0);
    assert!(camera_for(&scene, CameraSpec::Query(7), 1.5).is_err());
    assert!("query:x".parse::<CameraSpec>().is_err());
    assert_eq!(
        "query:2".parse::<CameraSpec>().ok(),
        Some(CameraSpec::Query(2))
    );
}

#[test]
fn screenshot_writes_a_png_of_the_size() {
    let dir = fixture::temp_dir("render-png");
    let scene = fixture::scene(&dir);
    let out = dir.join("shot").join("s.png");
    let report = gucr_view::screenshot(
        &scene,
        CameraSpec::Overview,
        &RenderSettings::default(),
        200,
        120,
        &out,
    )
    .expect("screenshot");
    let image = image::open(&out).expect("png reads").to_rgba8();
    assert_eq!(image.dimensions(), (200, 120));
    assert!(report.coverage > 0.05, "coverage {}", report.coverage);
    assert!(
        gpu()
            .render(
                &scene,
                &ViewCamera::overview(&scene.bounds),
                &RenderSettings::default(),
                0,
                10
            )
            .is_err()
    );
}
