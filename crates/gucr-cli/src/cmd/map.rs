//! `gucr map`: inspect `.gmap` map files.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use gucr_core::Camera;
use gucr_core::map::{GMap, MapInfo};

use super::Outcome;
use crate::cli::{MapArgs, MapCommand};

/// Runs a `gucr map` subcommand.
pub fn run(args: MapArgs) -> Result<Outcome> {
    match args.command {
        MapCommand::Info { file, json } => info(&file, json),
    }
}

/// `gucr map info FILE [--json]`.
fn info(file: &Path, json: bool) -> Result<Outcome> {
    // The error already names the file, the section and what to do.
    let map = GMap::open(file)?;
    let info = map.info();
    if json {
        let text = serde_json::to_string_pretty(&info).context("cannot format the map as JSON")?;
        println!("{text}");
    } else {
        print!("{}", render(&info));
    }
    Ok(Outcome::Success)
}

/// A byte count for people: `1.23 MiB (1290321 bytes)`.
fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if bytes < 1024 {
        return format!("{bytes} bytes");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.2} {} ({bytes} bytes)", UNITS[unit])
}

fn describe_camera(camera: &Camera) -> String {
    match *camera {
        Camera::Equirectangular { width, height } => format!("equirectangular {width}x{height}"),
        Camera::Pinhole {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        } => format!("pinhole {width}x{height}, fx {fx} fy {fy}, cx {cx} cy {cy}"),
    }
}

/// The text form of `gucr map info`.
fn render(info: &MapInfo) -> String {
    let mut out = String::new();
    let optional =
        |count: Option<usize>| count.map_or_else(|| "absent".to_owned(), |n| n.to_string());
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "file        {}, {}",
        info.file,
        human_bytes(info.file_bytes)
    );
    let _ = writeln!(
        out,
        "format      .gmap version {}, written by {}",
        info.format_version, info.writer
    );
    let _ = writeln!(out, "camera      {}", describe_camera(&info.camera));
    let _ = writeln!(
        out,
        "input       {}x{}, mean {:?}, std {:?}",
        info.input.width, info.input.height, info.input.mean, info.input.std
    );
    let _ = writeln!(
        out,
        "labels      {}: {} classes, {} instances ({} with statistics)",
        info.labels, info.classes, info.instances, info.instances_with_stats
    );
    let _ = writeln!(out, "points      {}", optional(info.points));
    let _ = writeln!(out, "cuboids     {}", optional(info.cuboids));
    let network = info.network_bytes.map_or_else(
        || "absent".to_owned(),
        |n| format!("ONNX, {}", human_bytes(n as u64)),
    );
    let _ = writeln!(out, "network     {network}");
    let _ = writeln!(out, "ransac      {}", info.ransac);
    let _ = writeln!(out, "provenance  {}", info.provenance);
    let _ = writeln!(out, "sections    {}", info.sections.len());
    let name_width = info
        .sections
        .iter()
        .map(|s| s.name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    let shapes: Vec<String> = info
        .sections
        .iter()
        .map(|s| format!("{:?}", s.shape))
        .collect();
    let shape_width = shapes.iter().map(String::len).max().unwrap_or(5).max(5);
    let _ = writeln!(
        out,
        "  {:<name_width$}  {:<5} {:<shape_width$} {:>12} {:>12}  crc32",
        "name", "dtype", "shape", "offset", "bytes"
    );
    for (s, shape) in info.sections.iter().zip(&shapes) {
        let _ = writeln!(
            out,
            "  {:<name_width$}  {:<5} {:<shape_width$} {:>12} {:>12}  {:08x}",
            s.name,
            s.dtype.name(),
            shape,
            s.offset,
            s.length,
            s.crc32
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::human_bytes;

    #[test]
    fn byte_counts_read_well() {
        assert_eq!(human_bytes(10), "10 bytes");
        assert_eq!(human_bytes(1536), "1.50 KiB (1536 bytes)");
        assert_eq!(human_bytes(3 * 1024 * 1024), "3.00 MiB (3145728 bytes)");
    }
}
