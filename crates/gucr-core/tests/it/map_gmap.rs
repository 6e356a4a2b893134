//! The `.gmap` container: round trip of every section, determinism, and
//! clear errors for corruption, truncation, wrong magic and future versions.

use crate::map_common;

use std::path::PathBuf;

use gucr_core::map::gmap::{FORMAT_VERSION, HEADER_LEN, MAGIC, section};
use gucr_core::map::{
    CuboidFitOptions, GMap, MapError, NetworkInput, WhiteningOptions, fit_cuboids, instance_stats,
};
use gucr_core::model::{ChannelOrder, NetworkContract, OutputLayout, ResizeFilter};
use gucr_core::nalgebra::Vector3;
use gucr_core::{Camera, InstanceStats, LabelTable, PointCloud};
use serde_json::json;

struct Parts {
    labels: LabelTable,
    cloud: PointCloud,
    stats: Vec<InstanceStats>,
    cuboids: Vec<gucr_core::map::Cuboid>,
    network: Vec<u8>,
}

fn parts() -> Parts {
    let labels = map_common::labels();
    let cloud = map_common::city_cloud(21, 400);
    let stats = instance_stats(&cloud, &labels, &WhiteningOptions::default()).expect("stats");
    let cuboids = fit_cuboids(&cloud, &labels, &CuboidFitOptions::default()).expect("cuboids");
    // Opaque bytes standing in for an exported network: the container does
    // not interpret them.
    let network: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
    Parts {
        labels,
        cloud,
        stats,
        cuboids,
        network,
    }
}

/// A contract for the full map's network: 256x128 `ImageNet` input, one
/// logit per label of `labels`.
fn contract(labels: &LabelTable) -> NetworkContract {
    NetworkContract {
        input_width: 256,
        input_height: 128,
        channel_order: ChannelOrder::Rgb,
        mean: NetworkInput::IMAGENET_MEAN,
        std: NetworkInput::IMAGENET_STD,
        resize: ResizeFilter::Area,
        num_labels: u32::try_from(labels.len()).expect("a small table"),
        output_layout: OutputLayout::LabelsThenXyzNchw,
        output_stride: 4,
        input_name: "image".into(),
        output_name: "head".into(),
    }
}

fn camera() -> Camera {
    Camera::equirectangular(512, 256)
}

fn full_map(p: &Parts) -> GMap {
    GMap::builder(&p.labels, camera(), &p.stats)
        .input(NetworkInput::imagenet(256, 128))
        .ransac(json!({"max_iterations": 1000, "threshold_deg": 0.22}))
        .provenance(json!({"seed": 21, "dataset": "/data/city", "config": {"epochs": 3}}))
        .network(&p.network, contract(&p.labels))
        .point_cloud(&p.cloud)
        .cuboids(&p.cuboids)
        .build()
        .expect("a consistent map")
}

fn temp_path(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("map_gmap");
    std::fs::create_dir_all(&dir).expect("the test folder");
    dir.join(name)
}

/// Writes `bytes` to a file and opens it.
fn open_bytes(name: &str, bytes: &[u8]) -> Result<GMap, MapError> {
    let path = temp_path(name);
    std::fs::write(&path, bytes).expect("a test file");
    GMap::open(&path)
}

#[test]
fn every_section_round_trips_through_a_file() {
    let p = parts();
    let map = full_map(&p);
    let path = temp_path("full.gmap");
    map.write(&path).unwrap();
    let back = GMap::open(&path).unwrap();
    assert_eq!(back.as_bytes(), std::fs::read(&path).unwrap().as_slice());
    assert_eq!(back.as_bytes(), map.as_bytes());
    assert_eq!(back.source(), path.as_path());
    assert_eq!(back.format_version(), FORMAT_VERSION);
    assert_eq!(back.labels(), &p.labels);
    assert_eq!(back.camera(), &camera());
    assert_eq!(back.input(), &NetworkInput::imagenet(256, 128));
    assert_eq!(back.ransac()["threshold_deg"], json!(0.22));
    assert_eq!(back.provenance()["config"]["epochs"], json!(3));
    assert_eq!(back.instances(), p.stats.as_slice());
    assert_eq!(back.cuboids(), Some(p.cuboids.as_slice()));
    assert_eq!(back.network_onnx(), Some(p.network.as_slice()));
    assert_eq!(back.network_contract(), Some(&contract(&p.labels)));
    assert_eq!(back.point_cloud().as_ref(), Some(&p.cloud));
    assert_eq!(back.point_count(), Some(p.cloud.len()));
    let table = back.instance_table();
    let s = table.get(4).unwrap();
    let c = Vector3::new(0.3, -1.0, 0.5);
    assert_eq!(s.unwhiten(&c), p.stats[1].unwhiten(&c));

    // Large arrays are views into the file buffer, not copies.
    let range = back.as_bytes().as_ptr_range();
    let positions = back.point_positions().unwrap();
    assert!(range.contains(&positions.as_ptr().cast()));
    assert_eq!(positions[3], <[f32; 3]>::from(p.cloud.positions[3]));
    assert!(range.contains(&back.network_onnx().unwrap().as_ptr()));
    for s in back.sections() {
        assert_eq!(s.offset % 64, 0, "{} is not aligned", s.name);
        let (info, bytes) = back.section(&s.name).unwrap();
        assert_eq!(info, s);
        assert_eq!(bytes.len() as u64, s.length);
        assert_eq!(crc32fast::hash(bytes), s.crc32);
    }

    let info = back.info();
    assert_eq!((info.labels, info.classes, info.instances), (8, 3, 5));
    assert_eq!(info.instances_with_stats, 4);
    assert_eq!(info.points, Some(p.cloud.len()));
    assert_eq!(info.cuboids, Some(4));
    assert_eq!(info.network_bytes, Some(1000));
    assert_eq!(info.file_bytes, std::fs::metadata(&path).unwrap().len());
    assert!(info.writer.starts_with("gucr-core "));
}

#[test]
fn same_inputs_give_the_same_bytes() {
    let p = parts();
    assert_eq!(full_map(&p).as_bytes(), full_map(&p).as_bytes());
    let from_bytes = GMap::from_bytes(full_map(&p).as_bytes()).unwrap();
    assert_eq!(from_bytes.as_bytes(), full_map(&p).as_bytes());
}

#[test]
fn minimal_map_has_no_optional_sections() {
    let p = parts();
    let map = GMap::builder(
        &p.labels,
        Camera::pinhole(64, 48, 40.0, 40.0, 32.0, 24.0),
        &[],
    )
    .build()
    .unwrap();
    let back = GMap::from_bytes(map.as_bytes()).unwrap();
    assert!(back.instances().is_empty());
    assert_eq!(back.cuboids(), None);
    assert_eq!(back.network_onnx(), None);
    assert_eq!(back.network_contract(), None);
    assert_eq!(back.point_positions(), None);
    assert_eq!(back.point_cloud(), None);
    assert_eq!(back.input(), &NetworkInput::imagenet(64, 48));
    assert_eq!(back.ransac(), &json!({}));
    let names: Vec<&str> = back.sections().iter().map(|s| s.name.as_str()).collect();
    assert!(
        !names
            .iter()
            .any(|n| n.starts_with("points.") || n.starts_with("cuboids."))
    );
    assert!(names.contains(&section::INSTANCE_WHITENING));
    // An empty point cloud is present, not absent.
    let empty = PointCloud::default();
    let map = GMap::builder(&p.labels, camera(), &p.stats)
        .point_cloud(&empty)
        .build()
        .unwrap();
    assert_eq!(map.point_count(), Some(0));
}

fn expect_corrupt(result: Result<GMap, MapError>, want: &str) {
    match result {
        Err(MapError::Corrupt { section, .. }) if section == want => {}
        other => panic!("expected corruption in `{want}`, got {other:?}"),
    }
}

#[test]
fn a_flipped_byte_in_any_section_names_that_section() {
    let map = full_map(&parts());
    let bytes = map.as_bytes();
    for s in map.sections() {
        if s.length == 0 {
            continue;
        }
        for at in [s.offset, s.offset + s.length / 2, s.offset + s.length - 1] {
            let mut bad = bytes.to_vec();
            bad[at as usize] ^= 0x10;
            let err = open_bytes("flipped.gmap", &bad);
            let text = err
                .as_ref()
                .map_or_else(ToString::to_string, |_| String::new());
            expect_corrupt(err, &s.name);
            assert!(text.contains("flipped.gmap"), "{text}");
            assert!(text.contains("gucr map build"), "{text}");
        }
    }
}

#[test]
fn header_manifest_and_padding_damage_is_found() {
    let map = full_map(&parts());
    let bytes = map.as_bytes();
    for at in 12..HEADER_LEN as usize {
        let mut bad = bytes.to_vec();
        bad[at] ^= 0x01;
        expect_corrupt(GMap::from_bytes(&bad), "header");
    }
    let manifest_len = u64::from_le_bytes(bytes[24..32].try_into().unwrap()) as usize;
    for at in (HEADER_LEN as usize..HEADER_LEN as usize + manifest_len).step_by(13) {
        let mut bad = bytes.to_vec();
        bad[at] ^= 0x01;
        expect_corrupt(GMap::from_bytes(&bad), "manifest");
    }
    // Padding between the sections must stay zero.
    let sections = map.sections();
    for pair in sections.windows(2) {
        let end = pair[0].offset + pair[0].length;
        if end < pair[1].offset {
            let mut bad = bytes.to_vec();
            bad[end as usize] = 1;
            expect_corrupt(
                GMap::from_bytes(&bad),
                &format!("padding after {}", pair[0].name),
            );
        }
    }
    let mut longer = bytes.to_vec();
    longer.extend_from_slice(b"junk");
    expect_corrupt(GMap::from_bytes(&longer), "end of file");
}

#[test]
fn truncation_names_the_first_section_cut_off() {
    let map = full_map(&parts());
    let bytes = map.as_bytes();
    for s in map.sections() {
        if s.length < 2 {
            continue;
        }
        let cut = (s.offset + s.length / 2) as usize;
        match open_bytes("truncated.gmap", &bytes[..cut]) {
            Err(err @ MapError::Truncated { .. }) => {
                let MapError::Truncated {
                    section, actual, ..
                } = &err
                else {
                    unreachable!()
                };
                assert_eq!(section, &s.name);
                assert_eq!(*actual, cut as u64);
                let text = err.to_string();
                assert!(
                    text.contains("truncated.gmap") && text.contains("gucr map build"),
                    "{text}"
                );
            }
            other => panic!("cut in {}: {other:?}", s.name),
        }
    }
    for (cut, want) in [(40, "header"), (HEADER_LEN as usize + 10, "manifest")] {
        match GMap::from_bytes(&bytes[..cut]) {
            Err(MapError::Truncated { section, .. }) => assert_eq!(section, want),
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
    assert!(matches!(
        GMap::from_bytes(&[]),
        Err(MapError::NotAGmap { .. })
    ));
}

#[test]
fn wrong_magic_and_future_versions_are_refused_clearly() {
    let map = full_map(&parts());
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend_from_slice(&[0; 100]);
    let err = open_bytes("picture.png", &png).unwrap_err();
    assert!(matches!(err, MapError::NotAGmap { .. }));
    assert!(err.to_string().contains("picture.png"), "{err}");
    assert!(matches!(
        GMap::from_bytes(b"{\"labels\": []}"),
        Err(MapError::NotAGmap { .. })
    ));

    let mut future = map.as_bytes().to_vec();
    future[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    let crc = crc32fast::hash(&future[0..44]);
    future[44..48].copy_from_slice(&crc.to_le_bytes());
    let err = open_bytes("future.gmap", &future).unwrap_err();
    match &err {
        MapError::UnsupportedVersion {
            version, supported, ..
        } => {
            assert_eq!((*version, *supported), (FORMAT_VERSION + 1, FORMAT_VERSION));
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("update gucr"), "{err}");
    assert_eq!(&map.as_bytes()[..8], &MAGIC);
}

#[test]
fn missing_files_and_bad_destinations_name_the_path() {
    let err = GMap::open("/nonexistent/dir/map.gmap").unwrap_err();
    assert!(matches!(err, MapError::Io { .. }));
    assert!(
        err.to_string().contains("/nonexistent/dir/map.gmap"),
        "{err}"
    );
    let map = full_map(&parts());
    let err = map.write("/nonexistent/dir/map.gmap").unwrap_err();
    assert!(err.to_string().contains("/nonexistent/dir"), "{err}");
}

#[test]
fn writing_is_atomic_and_leaves_no_temporary_files() {
    let dir = temp_path("atomic");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("map.gmap");
    std::fs::write(&path, b"an old, different file").unwrap();
    let map = full_map(&parts());
    map.write(&path).unwrap();
    map.write(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), map.as_bytes());
    let entries: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(entries.len(), 1, "temporary files left behind: {entries:?}");
}

#[test]
fn the_builder_rejects_inconsistent_content() {
    let p = parts();
    let content_err = |r: Result<GMap, MapError>| match r {
        Err(MapError::InvalidContent { what, .. }) => what,
        other => panic!("expected invalid content, got {other:?}"),
    };
    // Label ids not dense.
    let mut gappy = p.labels.clone();
    gappy.labels[1].id = 20;
    assert_eq!(
        content_err(GMap::builder(&gappy, camera(), &[]).build()),
        "label table"
    );
    let mut twice = p.labels.clone();
    twice.labels[1].id = 0;
    assert_eq!(
        content_err(GMap::builder(&twice, camera(), &[]).build()),
        "label table"
    );
    // Statistics of a class label, or twice for one instance.
    let mut class_stats = p.stats.clone();
    class_stats[0].label = 1;
    assert_eq!(
        content_err(GMap::builder(&p.labels, camera(), &class_stats).build()),
        "instance statistics"
    );
    let dup = [p.stats[0], p.stats[0]];
    assert_eq!(
        content_err(GMap::builder(&p.labels, camera(), &dup).build()),
        "instance statistics"
    );
    let mut bad_inverse = p.stats.clone();
    bad_inverse[0].whitening[(0, 0)] += 1.0;
    assert_eq!(
        content_err(GMap::builder(&p.labels, camera(), &bad_inverse).build()),
        "instance statistics"
    );
    // Point cloud arrays of different lengths, or NaN.
    let mut short = p.cloud.clone();
    short.colours.pop();
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .point_cloud(&short)
                .build()
        ),
        "point cloud"
    );
    let mut nan = p.cloud.clone();
    nan.positions[2].z = f32::INFINITY;
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .point_cloud(&nan)
                .build()
        ),
        "point cloud"
    );
    let dup_cuboids = [p.cuboids[0], p.cuboids[0]];
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .cuboids(&dup_cuboids)
                .build()
        ),
        "cuboids"
    );
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .ransac(json!([1, 2]))
                .build()
        ),
        "ransac"
    );
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .provenance(json!("x"))
                .build()
        ),
        "provenance"
    );
    let zero = NetworkInput::imagenet(0, 128);
    assert_eq!(
        content_err(
            GMap::builder(&p.labels, camera(), &p.stats)
                .input(zero)
                .build()
        ),
        "network input"
    );
    assert!(matches!(
        GMap::builder(&p.labels, Camera::equirectangular(0, 0), &p.stats).build(),
        Err(MapError::Geometry(_))
    ));
}

#[test]
fn provenance_now_records_tool_and_time() {
    let p = gucr_core::map::provenance_now();
    assert_eq!(p["tool"], json!("gucr"));
    assert!(p["created_unix_s"].as_u64().unwrap() > 1_600_000_000);
    assert!(p["created_utc"].as_str().unwrap().ends_with('Z'));
}

/// Rewrites a file as a buggy writer would: edits the manifest and section
/// bytes in place, then fixes every checksum so that only content checks
/// can object.
fn rewrite(
    bytes: &[u8],
    edit_manifest: impl FnOnce(&mut gucr_core::map::gmap::Manifest),
    edit_data: impl FnOnce(&gucr_core::map::gmap::Manifest, &mut [u8]),
) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let manifest_len = u64::from_le_bytes(out[24..32].try_into().expect("8 bytes")) as usize;
    let start = HEADER_LEN as usize;
    let mut manifest: gucr_core::map::gmap::Manifest =
        serde_json::from_slice(&out[start..start + manifest_len]).expect("a manifest");
    edit_manifest(&mut manifest);
    edit_data(&manifest, &mut out);
    for s in &mut manifest.sections {
        s.crc32 = crc32fast::hash(&out[s.offset as usize..(s.offset + s.length) as usize]);
    }
    let json = serde_json::to_vec(&manifest).expect("JSON");
    let first = manifest
        .sections
        .iter()
        .map(|s| s.offset as usize)
        .min()
        .expect("sections");
    assert!(
        start + json.len() <= first,
        "the edited manifest no longer fits"
    );
    out[start..first].fill(0);
    out[start..start + json.len()].copy_from_slice(&json);
    out[24..32].copy_from_slice(&(json.len() as u64).to_le_bytes());
    out[40..44].copy_from_slice(&crc32fast::hash(&json).to_le_bytes());
    let header_crc = crc32fast::hash(&out[0..44]);
    out[44..48].copy_from_slice(&header_crc.to_le_bytes());
    out
}

/// Replaces `from` by `to` (same length) inside section `name`.
fn replace_in_section(bytes: &[u8], name: &str, from: &[u8], to: &[u8]) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    rewrite(
        bytes,
        |_| {},
        |m, out| {
            let s = m
                .sections
                .iter()
                .find(|s| s.name == name)
                .expect("the section");
            let data = &mut out[s.offset as usize..(s.offset + s.length) as usize];
            let at = data
                .windows(from.len())
                .position(|w| w == from)
                .expect("the pattern");
            data[at..at + to.len()].copy_from_slice(to);
        },
    )
}

fn expect_invalid(result: Result<GMap, MapError>, want: &str) {
    match result {
        Err(MapError::InvalidSection { section, .. }) if section == want => {}
        other => panic!("expected an invalid `{want}`, got {other:?}"),
    }
}

#[test]
fn content_errors_behind_valid_checksums_name_the_section() {
    let map = full_map(&parts());
    let bytes = map.as_bytes();
    // The helper itself keeps a good file good.
    assert!(GMap::from_bytes(&rewrite(bytes, |_| {}, |_, _| {})).is_ok());

    let bad = replace_in_section(bytes, section::CAMERA, b"\"width\":512", b"\"width\":000");
    expect_invalid(GMap::from_bytes(&bad), section::CAMERA);
    let bad = replace_in_section(bytes, section::LABELS, b"\"id\":1,", b"\"id\":9,");
    expect_invalid(GMap::from_bytes(&bad), section::LABELS);
    let bad = replace_in_section(bytes, section::INPUT, b"\"width\":256", b"\"width\":  0");
    expect_invalid(GMap::from_bytes(&bad), section::INPUT);
    let first_position =
        &bytes[map.section(section::POINT_POSITION).unwrap().0.offset as usize..][..4];
    let bad = replace_in_section(
        bytes,
        section::POINT_POSITION,
        first_position,
        &f32::NAN.to_le_bytes(),
    );
    expect_invalid(GMap::from_bytes(&bad), section::POINT_POSITION);
    let w = &bytes[map.section(section::INSTANCE_WHITENING).unwrap().0.offset as usize..][..8];
    let bad = replace_in_section(
        bytes,
        section::INSTANCE_WHITENING,
        w,
        &123.0f64.to_le_bytes(),
    );
    expect_invalid(GMap::from_bytes(&bad), section::INSTANCE_WHITENING);

    // A section with the wrong dtype or shape for its name.
    let bad = rewrite(
        bytes,
        |m| {
            let s = m
                .sections
                .iter_mut()
                .find(|s| s.name == section::INSTANCE_MEAN)
                .unwrap();
            s.dtype = gucr_core::map::gmap::Dtype::F32;
            s.shape = vec![s.shape[0], 6];
        },
        |_, _| {},
    );
    expect_invalid(GMap::from_bytes(&bad), section::INSTANCE_MEAN);
    // A required section dropped from the manifest (its bytes zeroed).
    let bad = rewrite(
        bytes,
        |m| m.sections.retain(|s| s.name != section::RANSAC),
        |_, out| {
            let s = map.section(section::RANSAC).unwrap().0;
            out[s.offset as usize..(s.offset + s.length) as usize].fill(0);
        },
    );
    match GMap::from_bytes(&bad) {
        Err(MapError::MissingSection { section, .. }) => assert_eq!(section, "ransac"),
        other => panic!("{other:?}"),
    }
    // Half of an optional group.
    let bad = rewrite(
        bytes,
        |m| m.sections.retain(|s| s.name != section::POINT_LABEL),
        |_, out| {
            let s = map.section(section::POINT_LABEL).unwrap().0;
            out[s.offset as usize..(s.offset + s.length) as usize].fill(0);
        },
    );
    match GMap::from_bytes(&bad) {
        Err(MapError::MissingSection { section, .. }) => assert_eq!(section, section::POINT_LABEL),
        other => panic!("{other:?}"),
    }
}

#[test]
fn extra_sections_are_listed_and_ignored() {
    use gucr_core::map::gmap::Dtype;
    let p = parts();
    let table: Vec<u8> = [1.5f32, -2.0, 3.25, 4.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let map = GMap::builder(&p.labels, camera(), &p.stats)
        .extra_section("trainer.loss_curve", Dtype::F32, vec![2, 2], &table)
        .build()
        .unwrap();
    let back = GMap::from_bytes(map.as_bytes()).unwrap();
    let (info, bytes) = back.section("trainer.loss_curve").unwrap();
    assert_eq!(
        (info.dtype, info.shape.as_slice()),
        (Dtype::F32, &[2u64, 2][..])
    );
    assert_eq!(bytes, table.as_slice());
    assert_eq!(back.instances(), p.stats.as_slice());
    let build = |name: &str, shape: Vec<u64>| {
        GMap::builder(&p.labels, camera(), &p.stats)
            .extra_section(name, Dtype::F32, shape, &table)
            .build()
    };
    assert!(matches!(
        build("labels", vec![4]),
        Err(MapError::InvalidContent { .. })
    ));
    assert!(matches!(
        build("x", vec![5]),
        Err(MapError::InvalidContent { .. })
    ));
}

#[test]
fn a_network_needs_a_contract_that_fits_the_map() {
    let p = parts();
    let build = |contract: NetworkContract, input: Option<NetworkInput>| {
        let mut b = GMap::builder(&p.labels, camera(), &p.stats).network(&p.network, contract);
        if let Some(input) = input {
            b = b.input(input);
        }
        b.build()
    };
    let content = |r: Result<GMap, MapError>, want: &str| match r {
        Err(MapError::InvalidContent { what, reason }) => {
            assert_eq!(what, "network contract");
            assert!(reason.contains(want), "{reason}");
        }
        other => panic!("expected a refused contract, got {other:?}"),
    };
    // Without an input section the map takes the contract's; a BGR
    // contract's mean and std are stored in RGB order.
    let mut bgr = contract(&p.labels);
    bgr.channel_order = ChannelOrder::Bgr;
    bgr.mean = [0.1, 0.2, 0.3];
    let map = build(bgr.clone(), None).expect("a consistent map");
    assert_eq!(map.input().mean, [0.3, 0.2, 0.1]);
    assert_eq!((map.input().width, map.input().height), (256, 128));
    assert_eq!(map.network_contract(), Some(&bgr));

    let mut wrong = contract(&p.labels);
    wrong.num_labels += 1;
    content(build(wrong, None), "label table has");
    content(
        build(contract(&p.labels), Some(NetworkInput::imagenet(128, 64))),
        "differs from the map's input",
    );
    let mut invalid = contract(&p.labels);
    invalid.output_stride = 3;
    content(build(invalid, None), "output_stride");
}

#[test]
fn a_network_without_a_fitting_contract_is_refused_at_open() {
    let map = full_map(&parts());
    let bytes = map.as_bytes();
    // A contract for another label table (the num_labels digit edited).
    let n = map.labels().len();
    let from = format!("\"num_labels\":{n}");
    let to = format!("\"num_labels\":{}", n + 1);
    assert_eq!(from.len(), to.len(), "the test edits one digit");
    let bad = replace_in_section(
        bytes,
        section::NETWORK_CONTRACT,
        from.as_bytes(),
        to.as_bytes(),
    );
    expect_invalid(GMap::from_bytes(&bad), section::NETWORK_CONTRACT);
    // The contract dropped: the message says how to put the network back.
    let bad = rewrite(
        bytes,
        |m| m.sections.retain(|s| s.name != section::NETWORK_CONTRACT),
        |_, out| {
            let s = map.section(section::NETWORK_CONTRACT).unwrap().0;
            out[s.offset as usize..(s.offset + s.length) as usize].fill(0);
        },
    );
    match GMap::from_bytes(&bad) {
        Err(e @ MapError::NetworkWithoutContract { .. }) => {
            assert!(e.to_string().contains("gucr map add-network"), "{e}");
        }
        other => panic!("{other:?}"),
    }
    // The network dropped, its contract left.
    let bad = rewrite(
        bytes,
        |m| m.sections.retain(|s| s.name != section::NETWORK_ONNX),
        |_, out| {
            let s = map.section(section::NETWORK_ONNX).unwrap().0;
            out[s.offset as usize..(s.offset + s.length) as usize].fill(0);
        },
    );
    expect_invalid(GMap::from_bytes(&bad), section::NETWORK_CONTRACT);
}

#[test]
fn new_ransac_defaults_replace_only_the_ransac_section() {
    let p = parts();
    let map = full_map(&p);
    let path = temp_path("ransac-src.gmap");
    map.write(&path).unwrap();
    let map = GMap::open(&path).unwrap();
    let mut options = map.ransac_options().unwrap();
    // Fields the section lacks keep their defaults.
    assert_eq!(options, gucr_core::pose::RansacOptions::default());
    options.threshold_deg = 7.5;
    options.min_inliers = 12;
    let new = map
        .with_ransac(&options, json!({"set_by": "test"}))
        .unwrap();
    let back_path = temp_path("ransac-new.gmap");
    new.write(&back_path).unwrap();
    let back = GMap::open(&back_path).unwrap();
    assert_eq!(back.ransac_options().unwrap(), options);
    assert_eq!(back.provenance()["ransac"]["set_by"], json!("test"));
    assert_eq!(back.provenance()["config"]["epochs"], json!(3));
    assert_eq!(back.labels(), map.labels());
    assert_eq!(back.instances(), map.instances());
    assert_eq!(back.cuboids(), map.cuboids());
    assert_eq!(back.point_cloud(), map.point_cloud());
    assert_eq!(back.network_onnx(), map.network_onnx());
    assert_eq!(back.network_contract(), map.network_contract());

    options.threshold_deg = f64::NAN;
    let err = map.with_ransac(&options, json!({})).unwrap_err();
    assert!(err.to_string().contains("threshold_deg"), "{err}");
}

#[test]
fn a_ransac_section_of_the_wrong_type_or_range_is_named() {
    let p = parts();
    for (name, ransac) in [
        ("type", json!({"threshold_deg": "wide"})),
        ("range", json!({"threshold_deg": 0.22, "max_iterations": 0})),
        // A hang: 1e15 iterations and no adaptive stop.
        (
            "hang",
            json!({"threshold_deg": 0.22, "max_iterations": 1_000_000_000_000_000u64, "adaptive": false}),
        ),
    ] {
        let map = GMap::builder(&p.labels, camera(), &p.stats)
            .ransac(ransac)
            .build()
            .unwrap();
        let path = temp_path(&format!("ransac-bad-{name}.gmap"));
        map.write(&path).unwrap();
        let err = GMap::open(&path).unwrap().ransac_options().unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("ransac") && msg.contains("gucr map ransac"),
            "{msg}"
        );
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        if name == "hang" {
            assert!(msg.contains("GUCR_MAX_RANSAC_ITERATIONS"), "{msg}");
        }
    }
}
