//! `build_map` (the body of `gucr map build`) and `GMap::with_network` (of
//! `gucr map add-network`), shared with the Python bindings.

use std::path::PathBuf;

use gucr_core::dataset::Dataset;
use gucr_core::map::{
    CuboidFitOptions, GMap, MapBuildOptions, MapError, WhiteningOptions, build_map, cuboid_stats,
    fit_cuboids, instance_stats,
};
use gucr_core::synth::{self, Preset};

use crate::model_support::contract;

fn tiny_database(name: &str) -> (PathBuf, Dataset) {
    let dir = std::env::temp_dir().join(format!("gucr-map-build-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut config = Preset::Tiny.config();
    config.database_frames = 3;
    config.query_frames = 0;
    synth::generate(&config, 21, &dir, &|_, _| {}).expect("synthesise a tiny city");
    let dataset = Dataset::open(dir.join("database")).expect("open the database");
    (dir, dataset)
}

#[test]
fn build_map_holds_the_statistics_cuboids_and_points_of_the_cloud() {
    let (dir, dataset) = tiny_database("stats");
    let cloud = dataset
        .load_point_cloud()
        .unwrap()
        .expect("synth writes a cloud");
    let whitening = WhiteningOptions::default();
    let built = build_map(&dataset, "db", &cloud, &MapBuildOptions::default()).unwrap();
    let map = &built.map;
    assert!(built.without_points.is_empty());
    assert_eq!(
        map.instances(),
        instance_stats(&cloud, dataset.labels(), &whitening).unwrap()
    );
    let cuboids = fit_cuboids(&cloud, dataset.labels(), &CuboidFitOptions::default()).unwrap();
    assert_eq!(map.cuboids(), Some(cuboids.as_slice()));
    assert_eq!(map.point_cloud().as_ref(), Some(&cloud));
    assert_eq!(map.labels(), dataset.labels());
    assert_eq!(map.camera(), dataset.camera());
    assert_eq!(map.provenance()["map_kind"], "point_cloud");
    assert_eq!(map.provenance()["dataset"], "db");

    let options = MapBuildOptions {
        cuboids: true,
        no_points: true,
        ..MapBuildOptions::default()
    };
    let approx = build_map(&dataset, "db", &cloud, &options).unwrap().map;
    assert_eq!(
        approx.instances(),
        cuboid_stats(&cuboids, &whitening).unwrap()
    );
    assert!(approx.point_cloud().is_none());
    assert_eq!(approx.provenance()["map_kind"], "cuboids");
    // Every build setting is in the provenance, so the map can be rebuilt alike.
    let settings = &approx.provenance()["build_settings"];
    assert_eq!(settings["cuboids"], true);
    assert_eq!(settings["no_points"], true);
    assert_eq!(settings["whitening"]["min_std_m"], whitening.min_std_m);
    assert_eq!(
        settings["whitening"]["max_condition"],
        whitening.max_condition
    );
    assert_eq!(settings["cuboid_fit"]["outlier_fraction"], 0.0);

    let bad = MapBuildOptions {
        whitening: WhiteningOptions {
            min_std_m: -1.0,
            ..WhiteningOptions::default()
        },
        ..MapBuildOptions::default()
    };
    assert!(matches!(
        build_map(&dataset, "db", &cloud, &bad),
        Err(MapError::InvalidOption { .. })
    ));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn with_network_keeps_everything_else_and_checks_the_label_count() {
    let (dir, dataset) = tiny_database("network");
    let cloud = dataset
        .load_point_cloud()
        .unwrap()
        .expect("synth writes a cloud");
    let map = build_map(&dataset, "db", &cloud, &MapBuildOptions::default())
        .unwrap()
        .map;
    let path = dir.join("plain.gmap");
    map.write(&path).unwrap();
    let map = GMap::open(&path).unwrap();

    let mut c = contract("conv1x1");
    let err = map
        .with_network(b"first", c.clone(), serde_json::json!({}))
        .unwrap_err();
    assert!(
        err.to_string().contains("labels") && err.to_string().contains("plain.gmap"),
        "{err}"
    );

    c.num_labels = map.labels().len() as u32;
    let note = serde_json::json!({"onnx": "first.onnx"});
    let with = map.with_network(b"first", c.clone(), note.clone()).unwrap();
    assert_eq!(with.network_onnx(), Some(&b"first"[..]));
    assert_eq!(with.network_contract(), Some(&c));
    assert_eq!(with.instances(), map.instances());
    assert_eq!(with.cuboids(), map.cuboids());
    assert_eq!(with.point_cloud(), map.point_cloud());
    assert_eq!(with.provenance()["network"], note);
    assert_eq!(with.provenance()["map_kind"], "point_cloud");

    // A second network replaces the first; the file reads back.
    let again = with
        .with_network(b"second", c.clone(), serde_json::json!({}))
        .unwrap();
    let out = dir.join("net.gmap");
    again.write(&out).unwrap();
    let back = GMap::open(&out).unwrap();
    assert_eq!(back.network_onnx(), Some(&b"second"[..]));
    assert_eq!(back.instances(), map.instances());

    c.output_stride = 3;
    assert!(matches!(
        map.with_network(b"x", c, serde_json::json!({})),
        Err(MapError::InvalidContent { .. })
    ));
    let _ = std::fs::remove_dir_all(dir);
}
