//! Writes a small, deterministic `.gmap` file and, beside it, the JSON of
//! what it must contain, for readers in other languages to check against.
//!
//! ```text
//! cargo run -q -p gucr-core --example write_gmap_fixture -- PATH
//! ```
//! writes `PATH` and `PATH.expected.json` (the label table, camera, input,
//! RANSAC, provenance, instance statistics with row-major matrices,
//! cuboids, points, the network bytes and the manifest's sections).
//! The Python reader's test (`crates/gucr-py/tests/test_gmap_reader.py`)
//! runs it.

#[path = "../tests/it/map_common/mod.rs"]
mod map_common;

use std::error::Error;
use std::path::PathBuf;

use gucr_core::Camera;
use gucr_core::map::{
    CuboidFitOptions, GMap, NetworkInput, WhiteningOptions, fit_cuboids, instance_stats,
};
use gucr_core::nalgebra::Matrix3;
use serde_json::{Value, json};

fn rows(m: &Matrix3<f64>) -> Value {
    json!([
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ])
}

fn main() -> Result<(), Box<dyn Error>> {
    let path: PathBuf = std::env::args_os()
        .nth(1)
        .ok_or("usage: write_gmap_fixture PATH (writes PATH and PATH.expected.json)")?
        .into();
    let labels = map_common::labels();
    let cloud = map_common::city_cloud(5, 60);
    let stats = instance_stats(&cloud, &labels, &WhiteningOptions::default())?;
    let cuboids = fit_cuboids(&cloud, &labels, &CuboidFitOptions::default())?;
    // Opaque bytes where an exported network would go: the container does
    // not interpret them.
    let network: Vec<u8> = (0..300u32).map(|i| (i * 31 % 256) as u8).collect();
    let camera = Camera::equirectangular(64, 32);
    let input = NetworkInput::imagenet(32, 16);
    // The contract of an ImageNet-normalised 32x16 network for this label table.
    let contract: gucr_core::model::NetworkContract = serde_json::from_value(json!({
        "input_width": 32, "input_height": 16,
        "mean": NetworkInput::IMAGENET_MEAN,
        "std": NetworkInput::IMAGENET_STD,
        "num_labels": labels.len(), "output_stride": 4,
        "input_name": "image", "output_name": "head",
    }))?;
    let ransac = json!({"max_iterations": 1000, "threshold_deg": 0.22});
    let provenance = json!({"fixture": "write_gmap_fixture", "seed": 5});
    let map = GMap::builder(&labels, camera, &stats)
        .input(input)
        .ransac(ransac.clone())
        .provenance(provenance.clone())
        .network(&network, contract)
        .point_cloud(&cloud)
        .cuboids(&cuboids)
        .build()?;
    map.write(&path)?;

    let expected = json!({
        "format_version": map.format_version(),
        "labels": labels,
        "camera": camera,
        "input": input,
        "ransac": ransac,
        "provenance": provenance,
        "instances": {
            "label": stats.iter().map(|s| s.label).collect::<Vec<_>>(),
            "mean": stats.iter().map(|s| [s.mean.x, s.mean.y, s.mean.z]).collect::<Vec<_>>(),
            "unwhitening": stats.iter().map(|s| rows(&s.unwhitening)).collect::<Vec<_>>(),
            "whitening": stats.iter().map(|s| rows(&s.whitening)).collect::<Vec<_>>(),
        },
        "cuboids": {
            "label": cuboids.iter().map(|c| c.label).collect::<Vec<_>>(),
            "centre": cuboids.iter().map(|c| [c.centre.x, c.centre.y, c.centre.z]).collect::<Vec<_>>(),
            "half_extents": cuboids
                .iter()
                .map(|c| [c.half_extents.x, c.half_extents.y, c.half_extents.z])
                .collect::<Vec<_>>(),
            "yaw": cuboids.iter().map(|c| c.yaw).collect::<Vec<_>>(),
        },
        "points": {
            "position": cloud.positions.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
            "colour": cloud.colours,
            "label": cloud.labels,
        },
        "network_onnx": network,
        "sections": map.sections(),
    });
    let mut expected_path = path.into_os_string();
    expected_path.push(".expected.json");
    std::fs::write(&expected_path, serde_json::to_vec_pretty(&expected)?)?;
    Ok(())
}
