//! `gucr localise --mcap FILE`: the batch as an MCAP log of Foxglove
//! schemas in protobuf encoding (opens in Foxglove and in Rerun).
//!
//! Per query, at log time `index` seconds:
//! * `/pose/estimate` and `/pose/ground_truth`: `foxglove.PoseInFrame`
//!   (world_from_camera in frame `world`; the estimate only when the query
//!   localised, the truth only when known);
//! * `/tf`: `foxglove.FrameTransform` from `world` to `camera_estimate`;
//! * `/points`: `foxglove.PointCloud` of the query's predicted scene
//!   coordinates in `world`, fields `x y z` (float32), `red green blue
//!   alpha` (uint8, the label colour of [`gucr_core::ply::label_colour`]),
//!   `label` (uint16) and `error_m` (float32, NaN without truth);
//! * `/camera/image`: `foxglove.CompressedImage`, the query file's bytes
//!   as stored (`png` or `jpeg`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context as _, Result, anyhow};
use foxglove::messages::packed_element_field::NumericType;
use foxglove::messages::{
    CompressedImage, FrameTransform, PackedElementField, PointCloud, Pose as FgPose, PoseInFrame,
    Quaternion, Timestamp, Vector3,
};
use foxglove::{Context, McapWriteOptions, PartialMetadata};
use gucr_core::Pose;

use gucr_core::results::{QueryInfo, QueryPoints, QueryRecord, partial_path};

/// The world frame's name.
pub const WORLD_FRAME: &str = "world";
/// The estimated camera's frame.
pub const CAMERA_FRAME: &str = "camera_estimate";

fn fg_pose(world_from_camera: &Pose) -> FgPose {
    let q = world_from_camera.quaternion();
    let t = world_from_camera.translation;
    FgPose {
        position: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        orientation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

const POINT_STRIDE: u32 = 24;

fn point_fields() -> Vec<PackedElementField> {
    let field = |name: &str, offset: u32, t: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: t as i32,
    };
    vec![
        field("x", 0, NumericType::Float32),
        field("y", 4, NumericType::Float32),
        field("z", 8, NumericType::Float32),
        field("red", 12, NumericType::Uint8),
        field("green", 13, NumericType::Uint8),
        field("blue", 14, NumericType::Uint8),
        field("alpha", 15, NumericType::Uint8),
        field("label", 16, NumericType::Uint16),
        field("error_m", 20, NumericType::Float32),
    ]
}

fn point_data(points: &QueryPoints) -> Vec<u8> {
    let mut data = Vec::with_capacity(points.len() * POINT_STRIDE as usize);
    for ((p, &l), e) in points
        .positions
        .iter()
        .zip(&points.labels)
        .zip(&points.error_m)
    {
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let [r, g, b] = gucr_core::ply::label_colour(l);
        data.extend_from_slice(&[r, g, b, 255]);
        data.extend_from_slice(&l.to_le_bytes());
        data.extend_from_slice(&[0, 0]);
        data.extend_from_slice(&e.to_le_bytes());
    }
    data
}

/// Writes the log of `records` (sorted by index) to `path`, atomically.
#[allow(
    clippy::too_many_lines,
    reason = "one channel per topic, registered and written in sequence, mirroring the MCAP layout Foxglove and Rerun read"
)]
pub fn write(
    path: &Path,
    records: &[QueryRecord],
    infos: &[QueryInfo],
    points: &BTreeMap<usize, QueryPoints>,
) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = partial_path(path);
    // A leftover from a crash would make `create` refuse.
    let _ = std::fs::remove_file(&tmp);
    let file = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let ctx = Context::new();
    let options = McapWriteOptions::default()
        .compression(None)
        .profile("")
        .library(format!("gucr {}", env!("CARGO_PKG_VERSION")));
    let handle = ctx
        .mcap_writer_with_options(options)
        .create(BufWriter::new(file))
        .map_err(|e| anyhow!("cannot start the MCAP log {}: {e}", tmp.display()))?;
    let estimate = ctx.channel_builder("/pose/estimate").build::<PoseInFrame>();
    let truth = ctx
        .channel_builder("/pose/ground_truth")
        .build::<PoseInFrame>();
    let tf = ctx.channel_builder("/tf").build::<FrameTransform>();
    let cloud = ctx.channel_builder("/points").build::<PointCloud>();
    let image = ctx
        .channel_builder("/camera/image")
        .build::<CompressedImage>();
    for r in records {
        let stamp = Timestamp::new(r.index as u32, 0);
        let meta = || PartialMetadata::with_log_time(r.index as u64 * 1_000_000_000);
        let info = infos.get(r.index);
        if let Some(image_path) = info.and_then(|i| i.image.as_ref()) {
            // An unreadable image was reported in the query's line already.
            if let Ok(bytes) = std::fs::read(image_path) {
                let ext = image_path
                    .extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase);
                let format = if matches!(ext.as_deref(), Some("jpg" | "jpeg")) {
                    "jpeg"
                } else {
                    "png"
                };
                image.log_with_meta(
                    &CompressedImage {
                        timestamp: Some(stamp),
                        frame_id: CAMERA_FRAME.into(),
                        data: bytes.into(),
                        format: format.into(),
                    },
                    meta(),
                );
            }
        }
        if let Some(t) = info.and_then(|i| i.truth) {
            truth.log_with_meta(
                &PoseInFrame {
                    timestamp: Some(stamp),
                    frame_id: WORLD_FRAME.into(),
                    pose: Some(fg_pose(&t.inverse())),
                },
                meta(),
            );
        }
        let Some(world_from_camera) = r.world_from_camera.filter(|_| r.ok()) else {
            continue;
        };
        let pose = fg_pose(&world_from_camera);
        estimate.log_with_meta(
            &PoseInFrame {
                timestamp: Some(stamp),
                frame_id: WORLD_FRAME.into(),
                pose: Some(pose),
            },
            meta(),
        );
        tf.log_with_meta(
            &FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: WORLD_FRAME.into(),
                child_frame_id: CAMERA_FRAME.into(),
                translation: pose.position,
                rotation: pose.orientation,
            },
            meta(),
        );
        if let Some(p) = points.get(&r.index) {
            cloud.log_with_meta(
                &PointCloud {
                    timestamp: Some(stamp),
                    frame_id: WORLD_FRAME.into(),
                    pose: Some(FgPose {
                        position: Some(Vector3::default()),
                        orientation: Some(Quaternion {
                            w: 1.0,
                            ..Quaternion::default()
                        }),
                    }),
                    point_stride: POINT_STRIDE,
                    fields: point_fields(),
                    data: point_data(p).into(),
                },
                meta(),
            );
        }
    }
    let writer = handle
        .close()
        .map_err(|e| anyhow!("cannot finish the MCAP log {}: {e}", tmp.display()))?;
    let file = writer
        .into_inner()
        .map_err(|e| anyhow!("cannot flush {}: {}", tmp.display(), e.error()))?;
    file.sync_all()
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}
