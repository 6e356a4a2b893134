//! Prints how fast the map functions run on a synthetic city.
//!
//! ```text
//! cargo run --release -p gucr-core --example map_speed [-- POINTS INSTANCES]
//! ```
//! Defaults: 5,000,000 points on 500 box-shaped buildings. Reports
//! whitening and cuboid fitting (points/s), cuboid ray casting at 512x256 and
//! 1920x960 with every pixel on a building (rays/s), and `.gmap` build,
//! write and open (MB/s). Uses all cores rayon finds.

#![allow(
    clippy::too_many_lines,
    reason = "an example reads as one script, top to bottom"
)]

use std::error::Error;
use std::time::Instant;

use gucr_core::map::{
    Cuboid, CuboidFitOptions, GMap, WhiteningOptions, cuboid_targets, fit_cuboids, whiten_instances,
};
use gucr_core::nalgebra::{Matrix3, Rotation3, Vector3};
use gucr_core::rng::Rng;
use gucr_core::{Camera, Label, LabelTable, PointCloud, Pose};

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let points: usize = args.next().map_or(Ok(5_000_000), |a| a.parse())?;
    let instances: u16 = args.next().map_or(Ok(500), |a| a.parse())?;
    let classes = 10u16;
    let labels = LabelTable {
        labels: (0..classes + instances)
            .map(|id| Label {
                id,
                name: format!("label_{id}"),
                class: if id < classes {
                    format!("class_{id}")
                } else {
                    "building".into()
                },
                is_instance: id >= classes,
                ignore: false,
            })
            .collect(),
    };
    // Buildings on a grid, 40 m apart, points uniform in each box.
    let mut rng = Rng::new(1);
    let side = (f64::from(instances)).sqrt().ceil() as u16;
    let boxes: Vec<Cuboid> = (0..instances)
        .map(|k| Cuboid {
            label: classes + k,
            centre: Vector3::new(f64::from(k % side) * 40.0, f64::from(k / side) * 40.0, 10.0),
            half_extents: Vector3::new(12.0, 6.0, 10.0),
            yaw: rng.unit_f64() * 3.0 - 1.5,
        })
        .collect();
    let mut cloud = PointCloud::default();
    for i in 0..points {
        let b = &boxes[i % boxes.len()];
        let q = Vector3::new(
            (2.0 * rng.unit_f64() - 1.0) * b.half_extents.x,
            (2.0 * rng.unit_f64() - 1.0) * b.half_extents.y,
            (2.0 * rng.unit_f64() - 1.0) * b.half_extents.z,
        );
        cloud.positions.push(b.world_from_local(&q).cast::<f32>());
        cloud.colours.push([128, 128, 128]);
        cloud.labels.push(b.label);
    }
    println!(
        "{points} points, {instances} instances, {} rayon threads",
        rayon::current_num_threads()
    );

    let t = Instant::now();
    let whitening = whiten_instances(&cloud, &labels, &WhiteningOptions::default())?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "whiten_instances   {:8.1} ms  {:7.1} M points/s",
        secs * 1e3,
        points as f64 / secs / 1e6
    );

    let t = Instant::now();
    let cuboids = fit_cuboids(&cloud, &labels, &CuboidFitOptions::default())?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "fit_cuboids        {:8.1} ms  {:7.1} M points/s",
        secs * 1e3,
        points as f64 / secs / 1e6
    );
    let t = Instant::now();
    fit_cuboids(
        &cloud,
        &labels,
        &CuboidFitOptions {
            outlier_fraction: 0.01,
        },
    )?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "  with outliers 1% {:8.1} ms  {:7.1} M points/s",
        secs * 1e3,
        points as f64 / secs / 1e6
    );

    // A camera in the middle of the city, looking along +x.
    let look_x = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0,
    ));
    let mid = f64::from(side) * 20.0;
    let pose = Pose::from_centre(look_x, Vector3::new(mid + 20.0, mid + 20.0, 2.5));
    for (w, h) in [(512u32, 256u32), (1920, 960)] {
        let camera = Camera::equirectangular(w, h);
        let pixels = (w * h) as usize;
        // Every pixel on some building: the worst case.
        let label_image: Vec<u16> = (0..pixels)
            .map(|i| classes + (i % usize::from(instances)) as u16)
            .collect();
        let repeats = 5;
        let t = Instant::now();
        let mut hits = 0;
        for _ in 0..repeats {
            hits = cuboid_targets(&camera, &pose, &label_image, &cuboids)?.hits;
        }
        let secs = t.elapsed().as_secs_f64() / f64::from(repeats);
        println!(
            "cuboid_targets {w}x{h} {:8.2} ms  {:7.1} M rays/s ({hits} hits)",
            secs * 1e3,
            pixels as f64 / secs / 1e6
        );
    }

    let network = vec![7u8; 50 << 20];
    // The contract of an ImageNet-normalised 512x256 network for this label table.
    let contract: gucr_core::model::NetworkContract = serde_json::from_value(serde_json::json!({
        "input_width": 512, "input_height": 256,
        "mean": gucr_core::map::NetworkInput::IMAGENET_MEAN,
        "std": gucr_core::map::NetworkInput::IMAGENET_STD,
        "num_labels": labels.len(), "output_stride": 4,
        "input_name": "image", "output_name": "head",
    }))?;
    let t = Instant::now();
    let map = GMap::builder(&labels, Camera::equirectangular(512, 256), &whitening.stats)
        .point_cloud(&cloud)
        .cuboids(&cuboids)
        .network(&network, contract)
        .build()?;
    let build = t.elapsed().as_secs_f64();
    let mb = map.as_bytes().len() as f64 / 1e6;
    let path = std::env::temp_dir().join(format!("gucr-map-speed-{}.gmap", std::process::id()));
    let t = Instant::now();
    map.write(&path)?;
    let write = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let back = GMap::open(&path)?;
    let open = t.elapsed().as_secs_f64();
    std::fs::remove_file(&path)?;
    assert_eq!(back.point_count(), Some(points));
    println!(
        ".gmap {mb:.0} MB     build {:.0} ms ({:.0} MB/s), write {:.0} ms, open+verify {:.0} ms ({:.0} MB/s)",
        build * 1e3,
        mb / build,
        write * 1e3,
        open * 1e3,
        mb / open
    );
    Ok(())
}
