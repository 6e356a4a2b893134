//! `gucr-view`: the desktop viewer (the same as `gucr view`).
//!
//! Usage: `gucr-view --map M [--results O [--label NAME]]... [--gt D] [--database D]`.

use std::path::PathBuf;
use std::process::ExitCode;

use gucr_view::LoadOptions;

fn main() -> ExitCode {
    let mut options = LoadOptions::default();
    let mut args = std::env::args().skip(1);
    let mut map = None;
    while let Some(arg) = args.next() {
        let mut value = |name: &str| {
            args.next()
                .map(PathBuf::from)
                .ok_or_else(|| format!("{name} needs a value"))
        };
        let parsed = match arg.as_str() {
            "--map" => value("--map").map(|v| map = Some(v)),
            "--results" => value("--results").map(|v| options.results.push(v)),
            "--label" => {
                value("--label").map(|v| options.labels.push(v.to_string_lossy().into_owned()))
            }
            "--gt" => value("--gt").map(|v| options.gt = Some(v)),
            "--database" => value("--database").map(|v| options.database = Some(v)),
            "-h" | "--help" => {
                println!(
                    "usage: gucr-view --map M [--results O [--label NAME]]... [--gt D] [--database D]"
                );
                return ExitCode::SUCCESS;
            }
            other => Err(format!("unknown argument {other:?} (see --help)")),
        };
        if let Err(e) = parsed {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    }
    let Some(map) = map else {
        eprintln!("error: --map M is required (see --help)");
        return ExitCode::from(2);
    };
    options.map = map;
    match gucr_view::run_native(options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
