//! `gucr view`: the viewer. With `--screenshot` it renders off-screen (no
//! display needed) and writes a PNG; with `--serve` it serves the web build
//! and the data on 127.0.0.1; otherwise it opens the desktop window.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use gucr_view::{CameraSpec, LoadOptions, RenderSettings, Scene};

use super::Outcome;

/// `gucr view` arguments.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// The map (`.gmap`).
    #[arg(long)]
    pub map: PathBuf,
    /// A results folder of `gucr localise --out` (poses.jsonl, points.ply);
    /// repeat it to compare methods side by side (the first red, then
    /// black, blue, and a palette), e.g. a point-cloud map's results and a
    /// cuboid map's of the same city.
    #[arg(long)]
    pub results: Vec<PathBuf>,
    /// The name of the method of the matching --results in the legend and
    /// the query list (default: the folder's name); repeat it in order.
    #[arg(long)]
    pub label: Vec<String>,
    /// The query dataset with ground-truth poses and panoramas (default: the
    /// `ground_truth` recorded in the results' metrics.json).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// The database dataset for the yellow trail (default: the dataset the
    /// map was built from, as recorded in its provenance).
    #[arg(long)]
    pub database: Option<PathBuf>,
    /// Render off-screen to this PNG and exit (no display needed).
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
    /// Screenshot width, pixels.
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    /// Screenshot height, pixels.
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// Screenshot camera: `top` (orthographic, whole map), `overview`, or
    /// `query:N` (behind query N of the first results' poses.jsonl; every
    /// method's camera of it is highlighted).
    #[arg(long, default_value = "top")]
    pub camera: String,
    /// Point diameter, pixels.
    #[arg(long, default_value_t = 2.0)]
    pub point_size: f32,
    /// Colour the map cloud by its RGB instead of by label.
    #[arg(long)]
    pub rgb: bool,
    /// Hide the map's point cloud (show cuboids, trails and predictions only).
    #[arg(long)]
    pub no_map_points: bool,
    /// Serve the web build with the map and results on 127.0.0.1 and print
    /// its URL (build it first with scripts/build-web.sh or make test-web).
    #[arg(long, conflicts_with = "screenshot")]
    pub serve: bool,
    /// The port for --serve (0: any free one).
    #[arg(long, default_value_t = 8765, requires = "serve")]
    pub port: u16,
    /// The web build folder for --serve (default: $GUCR_WEB_DIR, else
    /// target/web next to this executable, else ./target/web).
    #[arg(long, requires = "serve")]
    pub web_dir: Option<PathBuf>,
}

/// Runs `gucr view`.
pub fn run(args: &ViewArgs) -> Result<Outcome> {
    let camera: CameraSpec = args.camera.parse()?;
    if !(args.point_size.is_finite() && args.point_size > 0.0) {
        bail!(
            "--point-size {} must be a positive number of pixels",
            args.point_size
        );
    }
    let options = LoadOptions {
        map: args.map.clone(),
        results: args.results.clone(),
        labels: args.label.clone(),
        gt: args.gt.clone(),
        database: args.database.clone(),
    };
    if args.serve {
        return serve(args);
    }
    let Some(out) = &args.screenshot else {
        gucr_view::run_native(options)?;
        return Ok(Outcome::Success);
    };
    if args.width == 0 || args.height == 0 {
        bail!(
            "--width and --height must be at least 1 (got {}x{})",
            args.width,
            args.height
        );
    }
    let scene = Scene::load(&options)?;
    let settings = RenderSettings {
        point_size_px: args.point_size,
        map_colouring: if args.rgb {
            gucr_view::render::MapColouring::Rgb
        } else {
            gucr_view::render::MapColouring::Label
        },
        show_map_points: !args.no_map_points,
        ..RenderSettings::default()
    };
    let report = gucr_view::screenshot(&scene, camera, &settings, args.width, args.height, out)
        .with_context(|| format!("cannot render the screenshot {}", out.display()))?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "wrote {} ({}x{}, {} points, {:.1}% of pixels drawn, {})",
        out.display(),
        args.width,
        args.height,
        report.points,
        report.coverage * 100.0,
        report.adapter
    );
    Ok(Outcome::Success)
}

/// `gucr view --serve`: runs until interrupted.
fn serve(args: &ViewArgs) -> Result<Outcome> {
    let web_dir = gucr_view::serve::find_web_build(args.web_dir.as_deref())?;
    let server = gucr_view::serve::Server::bind(gucr_view::serve::ServeOptions {
        web_dir: web_dir.clone(),
        map: args.map.clone(),
        results: args.results.clone(),
        labels: args.label.clone(),
        gt: args.gt.clone(),
        database: args.database.clone(),
        port: args.port,
    })?;
    let scene = &server.site().scene;
    eprintln!(
        "scene.json: {} database cameras, {} ground-truth poses, {} panoramas",
        scene.database.len(),
        scene.ground_truth.len(),
        scene.panoramas.len()
    );
    for w in &scene.warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "serving {} with {}{} (Ctrl-C stops)",
        web_dir.display(),
        args.map.display(),
        args.results.iter().fold(String::new(), |mut s, r| {
            s.push_str(" and ");
            s.push_str(&r.display().to_string());
            s
        })
    );
    // The URL alone on stdout, so that scripts can read it.
    println!("{}", server.url());
    std::io::Write::flush(&mut std::io::stdout()).context("cannot write the URL to stdout")?;
    server.run();
    Ok(Outcome::Success)
}
