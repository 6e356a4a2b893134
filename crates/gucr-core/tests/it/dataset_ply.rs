//! Binary PLY: round trip, other property layouts, and corrupt files.

use std::path::PathBuf;

use gucr_core::PointCloud;
use gucr_core::nalgebra::Vector3;
use gucr_core::ply::{
    ExtraValues, PlyError, PointExtra, parse_ply, ply_bytes, ply_bytes_with_extras, read_ply,
    read_ply_with_extras, write_ply, write_ply_with_extras,
};
use gucr_core::rng::Rng;

fn cloud(n: usize, seed: u64) -> PointCloud {
    let mut rng = Rng::new(seed);
    let mut c = PointCloud::default();
    for _ in 0..n {
        c.positions.push(Vector3::new(
            (rng.unit_f64() * 2000.0 - 1000.0) as f32,
            (rng.unit_f64() * 2000.0 - 1000.0) as f32,
            (rng.unit_f64() * 50.0) as f32,
        ));
        c.colours.push([
            rng.below(256) as u8,
            rng.below(256) as u8,
            rng.below(256) as u8,
        ]);
        c.labels.push(rng.below(65536) as u16);
    }
    c
}

fn path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("gucr-ply-test-{name}-{}.ply", std::process::id()))
}

#[test]
fn round_trip_is_exact() {
    let p = path("roundtrip");
    let c = cloud(1000, 1);
    let bytes = write_ply(&p, &c).unwrap();
    assert_eq!(bytes, std::fs::metadata(&p).unwrap().len());
    assert_eq!(read_ply(&p).unwrap(), c);
    let empty = PointCloud::default();
    write_ply(&p, &empty).unwrap();
    assert_eq!(read_ply(&p).unwrap(), empty);
    std::fs::remove_file(&p).unwrap();
}

#[test]
fn other_layouts_are_read() {
    // Doubles, reordered properties, an extra property, a uint label.
    let mut body = Vec::new();
    let header = "ply\nformat binary_little_endian 1.0\ncomment other tool\nelement vertex 2\n\
                  property uchar red\nproperty double x\nproperty double y\nproperty double z\n\
                  property float nx\nproperty uchar green\nproperty uchar blue\nproperty uint label\n\
                  end_header\n";
    body.extend_from_slice(header.as_bytes());
    for (i, (x, y, z)) in [(1.5f64, -2.0f64, 3.25f64), (100.0, 200.0, 0.5)]
        .into_iter()
        .enumerate()
    {
        body.push(10 + i as u8);
        body.extend_from_slice(&x.to_le_bytes());
        body.extend_from_slice(&y.to_le_bytes());
        body.extend_from_slice(&z.to_le_bytes());
        body.extend_from_slice(&0.5f32.to_le_bytes());
        body.push(20);
        body.push(30);
        body.extend_from_slice(&(7u32 + i as u32).to_le_bytes());
    }
    let c = parse_ply(&body, &path("layout")).unwrap();
    assert_eq!(c.len(), 2);
    assert_eq!(c.positions[0], Vector3::new(1.5, -2.0, 3.25));
    assert_eq!(c.colours[1], [11, 20, 30]);
    assert_eq!(c.labels, vec![7, 8]);
}

#[test]
fn corrupt_files_give_errors_that_name_the_file() {
    let p = path("corrupt");
    let c = cloud(10, 2);
    let good = ply_bytes(&c, &p).unwrap();
    let name = p.display().to_string();
    // Truncated body.
    let err = parse_ply(&good[..good.len() - 1], &p).unwrap_err();
    assert!(matches!(err, PlyError::Length { points: 10, .. }), "{err}");
    assert!(err.to_string().contains(&name));
    // Trailing garbage.
    let mut longer = good.clone();
    longer.push(0);
    assert!(matches!(
        parse_ply(&longer, &p),
        Err(PlyError::Length { .. })
    ));
    // Cut inside the header.
    let err = parse_ply(&good[..20], &p).unwrap_err();
    assert!(matches!(err, PlyError::Header { .. }), "{err}");
    assert!(err.to_string().contains(&name));
    // Not a PLY file at all.
    assert!(matches!(
        parse_ply(b"hello\nend_header\n", &p),
        Err(PlyError::Header { .. })
    ));
    // ASCII PLY is refused with a reason.
    let ascii = "ply\nformat ascii 1.0\nelement vertex 0\nend_header\n";
    let err = parse_ply(ascii.as_bytes(), &p).unwrap_err();
    assert!(err.to_string().contains("binary_little_endian"), "{err}");
    // A missing label property.
    let no_label = "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
                    property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
                    property uchar blue\nend_header\n";
    let err = parse_ply(no_label.as_bytes(), &p).unwrap_err();
    assert!(
        matches!(err, PlyError::Property { name: "label", .. }),
        "{err}"
    );
    // NaN coordinates.
    let mut nan = PointCloud::default();
    nan.positions.push(Vector3::new(f32::NAN, 0.0, 0.0));
    nan.colours.push([0; 3]);
    nan.labels.push(0);
    let err = parse_ply(&ply_bytes(&nan, &p).unwrap(), &p).unwrap_err();
    assert!(matches!(err, PlyError::BadValue { index: 0, .. }), "{err}");
    // Missing file.
    let err = read_ply(&path("does-not-exist")).unwrap_err();
    assert!(matches!(err, PlyError::Io { .. }));
    // Mismatched cloud.
    let mut odd = cloud(3, 3);
    odd.labels.pop();
    assert!(matches!(
        write_ply(&p, &odd),
        Err(PlyError::MismatchedCloud { .. })
    ));
}

#[test]
fn extra_properties_round_trip_and_are_ignored_by_the_plain_reader() {
    let c = cloud(500, 9);
    let query: Vec<u32> = (0..500).map(|i| i / 7).collect();
    let error: Vec<f32> = (0..500)
        .map(|i| {
            if i % 5 == 0 {
                f32::NAN
            } else {
                i as f32 * 0.01
            }
        })
        .collect();
    let extras = [
        PointExtra {
            name: "query",
            values: ExtraValues::U32(&query),
        },
        PointExtra {
            name: "error_m",
            values: ExtraValues::F32(&error),
        },
    ];
    let p = path("extras");
    write_ply_with_extras(&p, &c, &extras).unwrap();
    assert_eq!(read_ply(&p).unwrap(), c);
    let (back, got) = read_ply_with_extras(&p, &["error_m", "absent", "query"]).unwrap();
    assert_eq!(back, c);
    assert!(got[1].is_none());
    let q = got[2].as_ref().unwrap();
    assert!(q.iter().zip(&query).all(|(a, b)| *a == f64::from(*b)));
    let e = got[0].as_ref().unwrap();
    for (a, b) in e.iter().zip(&error) {
        assert!((a.is_nan() && b.is_nan()) || *a == f64::from(*b));
    }
    std::fs::remove_file(&p).ok();

    let short = [PointExtra {
        name: "query",
        values: ExtraValues::U32(&query[..10]),
    }];
    let err = ply_bytes_with_extras(&c, &short, &p).unwrap_err();
    assert!(matches!(err, PlyError::BadExtra { .. }), "{err}");
    let clash = [PointExtra {
        name: "label",
        values: ExtraValues::U32(&query),
    }];
    assert!(matches!(
        ply_bytes_with_extras(&c, &clash, &p),
        Err(PlyError::BadExtra { .. })
    ));
}
