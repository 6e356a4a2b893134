//! The summary files of a finished `gucr localise` batch: `poses.jsonl`
//! (sorted), `poses.tum`, `metrics.json`, the cumulative cloud and the MCAP
//! log, written from the journal of [`gucr_core::results`] (which holds the
//! record types, the journal and the reader).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use gucr_core::pointcloud::PointCloud;
use gucr_core::results::{
    METRICS_JSON, MetricsFile, POSES_JSONL, POSES_TUM, QueryInfo, QueryPoints, QueryRecord,
    read_points, write_atomic,
};
use nalgebra::Vector3;

/// Where the optional outputs go.
#[derive(Debug, Clone, Default)]
pub struct Extras {
    /// The cumulative cloud (`None`: not written).
    pub points: Option<PathBuf>,
    /// The MCAP log.
    pub mcap: Option<PathBuf>,
}

/// Writes the summary files from the complete journal: `poses.jsonl`
/// (sorted), `poses.tum`, `metrics.json`, the cloud and the MCAP log; prints
/// the summary table and the failures.
pub fn finalise(
    out: &Path,
    mut records: Vec<QueryRecord>,
    infos: &[QueryInfo],
    metrics: &MetricsFile,
    extras: &Extras,
) -> Result<bool> {
    records.sort_by_key(|r| r.index);
    let mut jsonl = String::new();
    let mut tum = String::from(
        "# gucr estimates, TUM format: index tx ty tz qx qy qz qw (world_from_camera)\n",
    );
    for record in &records {
        if record.line.is_empty() {
            jsonl.push_str(&serde_json::to_string(record)?);
        } else {
            jsonl.push_str(&record.line);
        }
        jsonl.push('\n');
        if let Some(pose) = &record.world_from_camera {
            let q = pose.quaternion();
            let t = pose.translation;
            let _ = writeln!(
                tum,
                "{} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
                record.index, t.x, t.y, t.z, q.i, q.j, q.k, q.w
            );
        }
    }
    write_atomic(&out.join(POSES_JSONL), jsonl.as_bytes())?;
    write_atomic(&out.join(POSES_TUM), tum.as_bytes())?;
    write_atomic(
        &out.join(METRICS_JSON),
        serde_json::to_string_pretty(metrics)?.as_bytes(),
    )?;
    let points = if extras.points.is_some() || extras.mcap.is_some() {
        read_points(out)?
    } else {
        BTreeMap::new()
    };
    let mut wrote = vec!["poses.jsonl, poses.tum, metrics.json".to_string()];
    if let Some(path) = &extras.points {
        let n = write_cloud(path, &records, &points)?;
        wrote.push(format!("{} ({n} points)", path.display()));
    }
    if let Some(path) = &extras.mcap {
        crate::mcap_log::write(path, &records, infos, &points)?;
        wrote.push(path.display().to_string());
    }
    print_summary(metrics);
    println!("  wrote {} in {}", wrote.join(", "), out.display());
    // The first failures with their reasons; all of them are in poses.jsonl.
    const SHOWN: usize = 10;
    let failures: Vec<&QueryRecord> = records.iter().filter(|r| !r.ok()).collect();
    for record in failures.iter().take(SHOWN) {
        eprintln!(
            "  failed: {} ({})",
            record.name,
            record.reason.as_deref().unwrap_or("?")
        );
    }
    if failures.len() > SHOWN {
        eprintln!(
            "  ... and {} more failed queries: their reasons are in {} (status \"failed\")",
            failures.len() - SHOWN,
            out.join(POSES_JSONL).display()
        );
    }
    Ok(!failures.is_empty())
}

/// Writes the cumulative cloud of the localised queries' points.
fn write_cloud(
    path: &Path,
    records: &[QueryRecord],
    points: &BTreeMap<usize, QueryPoints>,
) -> Result<usize> {
    let mut cloud = PointCloud::default();
    let (mut query, mut error) = (Vec::new(), Vec::new());
    for r in records.iter().filter(|r| r.ok()) {
        let Some(p) = points.get(&r.index) else {
            continue;
        };
        for ((x, &l), &e) in p.positions.iter().zip(&p.labels).zip(&p.error_m) {
            cloud.positions.push(Vector3::new(x[0], x[1], x[2]));
            cloud.colours.push(gucr_core::ply::label_colour(l));
            cloud.labels.push(l);
            query.push(r.index as u32);
            error.push(e);
        }
    }
    let extras = [
        gucr_core::ply::PointExtra {
            name: "query",
            values: gucr_core::ply::ExtraValues::U32(&query),
        },
        gucr_core::ply::PointExtra {
            name: "error_m",
            values: gucr_core::ply::ExtraValues::F32(&error),
        },
    ];
    let bytes = gucr_core::ply::ply_bytes_with_extras(&cloud, &extras, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_atomic(path, &bytes)?;
    Ok(cloud.len())
}

/// Prints the paper's metrics.
pub fn print_summary(m: &MetricsFile) {
    let f = |v: f64, unit: &str| {
        if v.is_finite() {
            format!("{v:.3} {unit}")
        } else {
            "n/a".to_string()
        }
    };
    let rate = m
        .queries_per_s
        .map_or_else(String::new, |q| format!(" ({q:.1} queries/s)"));
    println!(
        "localised {} of {} queries{rate}, {} failed",
        m.poses.n_queries - m.poses.n_failed,
        m.poses.n_queries,
        m.poses.n_failed
    );
    if m.scene.n_pixels == 0 {
        // A direct-pose network, or no ground-truth depth: nothing to score.
        println!("  scene coordinates: none scored (no predicted points with ground-truth depth)");
    } else {
        println!(
            "  scene coordinates ({} pixels): {:.1}% within 0.5 m, {:.1}% within 1 m, {:.1}% within 3 m, mean {} of those within 3 m",
            m.scene.n_pixels,
            m.scene.pct_within_0_5m,
            m.scene.pct_within_1m,
            m.scene.pct_within_3m,
            f(m.scene.mean_dist_within_3m, "m")
        );
    }
    println!(
        "  position error: median {}, 95th percentile {}",
        f(m.poses.median_position_error_m, "m"),
        f(m.poses.p95_position_error_m, "m")
    );
    println!(
        "  rotation error: median {}, 95th percentile {}",
        f(m.poses.median_rotation_error_deg, "deg"),
        f(m.poses.p95_rotation_error_deg, "deg")
    );
    if let Some(pct) = m.non_inference_pct_of_inference {
        println!("  everything but inference adds {pct:.1}% to the inference time");
    }
    if !m.median_stage_ms.is_empty() {
        let stages: Vec<String> = m
            .median_stage_ms
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect();
        println!("  median ms per stage: {}", stages.join(", "));
    }
}
