//! Splitting a dataset into a database and a query set with ground truth.
//!
//! [`split_dataset`] writes `<out>/database` (the frames that are not
//! queries, with the point cloud) and `<out>/queries` (the query frames with
//! their poses as ground truth, no point cloud), the layout `gucr synth`
//! writes. Every file is hard-linked from the source (copied where the file
//! system cannot link), so a split costs no image encoding. The mask, if
//! any, goes to both.
//!
//! Which frames are queries ([`QuerySelection`]):
//!
//! * `every=N`: with the frames in name order, frames `N-1, 2N-1, ...`
//!   (every N-th, starting with the N-th), so that every query has database
//!   frames on both sides;
//! * a list of names (a file with one frame or image name a line, or
//!   `names=a,b,c`): exactly those frames.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::{Dataset, DatasetError, DatasetSpec, DatasetWriter, Frame};

/// Which frames become queries (module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum QuerySelection {
    /// Every N-th frame in name order, starting with the N-th (N >= 2).
    Every(usize),
    /// These frame names (an image name's extension and sub-folders are
    /// matched as the importer names frames).
    Names(BTreeSet<String>),
}

impl QuerySelection {
    /// Parses `every=N`, `names=a,b,c` or `file=PATH` / a path to a file of
    /// names (one a line, `#` comments).
    ///
    /// # Errors
    /// A message with the accepted forms, or naming an unreadable file.
    pub fn parse(text: &str) -> Result<Self, String> {
        let forms = "expected every=N (N >= 2), names=A,B,... or the path of a file with one \
                     frame name a line";
        if let Some(n) = text.strip_prefix("every=") {
            return match n.trim().parse::<usize>() {
                Ok(n) if n >= 2 => Ok(Self::Every(n)),
                _ => Err(format!("{text:?}: N must be an integer >= 2; {forms}")),
            };
        }
        let names: Vec<String> = if let Some(list) = text.strip_prefix("names=") {
            list.split(',').map(str::to_string).collect()
        } else {
            let path = text.strip_prefix("file=").unwrap_or(text);
            let body = std::fs::read_to_string(path).map_err(|e| {
                format!("{path}: cannot read the list of query names: {e}; {forms}")
            })?;
            body.lines()
                .map(|l| l.split('#').next().unwrap_or("").trim().to_string())
                .collect()
        };
        let names: BTreeSet<String> = names
            .into_iter()
            .map(|n| n.trim().to_string())
            .filter(|n| !n.is_empty())
            .map(|n| super::frame_name(&n))
            .collect();
        if names.is_empty() {
            return Err(format!("{text:?} names no frame; {forms}"));
        }
        Ok(Self::Names(names))
    }

    /// Whether each frame (by index) is a query.
    ///
    /// # Errors
    /// Names that match no frame (listed), or a selection with no query or
    /// no database frame.
    pub fn pick(&self, frames: &[Frame]) -> Result<Vec<bool>, String> {
        let mut is_query = vec![false; frames.len()];
        match self {
            Self::Every(n) => {
                let mut order: Vec<usize> = (0..frames.len()).collect();
                order.sort_by(|&a, &b| frames[a].name.cmp(&frames[b].name));
                for (k, &i) in order.iter().enumerate() {
                    is_query[i] = k % n == n - 1;
                }
            }
            Self::Names(names) => {
                let mut unknown: BTreeSet<&String> = names.iter().collect();
                for (i, f) in frames.iter().enumerate() {
                    if names.contains(&f.name) {
                        is_query[i] = true;
                        unknown.remove(&f.name);
                    }
                }
                if !unknown.is_empty() {
                    let list: Vec<&str> = unknown.iter().take(5).map(|s| s.as_str()).collect();
                    return Err(format!(
                        "{} query names match no frame: {}{} (frame names look like {:?})",
                        unknown.len(),
                        list.join(", "),
                        if unknown.len() > 5 { ", ..." } else { "" },
                        frames.first().map_or("", |f| f.name.as_str())
                    ));
                }
            }
        }
        let queries = is_query.iter().filter(|&&q| q).count();
        if queries == 0 || queries == frames.len() {
            return Err(format!(
                "the selection makes {queries} of {} frames queries: both the database and the \
                 query set need frames",
                frames.len()
            ));
        }
        Ok(is_query)
    }
}

/// What [`split_dataset`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitSummary {
    /// `<out>/database`.
    pub database: PathBuf,
    /// `<out>/queries`.
    pub queries: PathBuf,
    /// Frames in the database.
    pub database_frames: usize,
    /// Frames in the query set.
    pub query_frames: usize,
}

/// Splits `source` into `<out>/database` and `<out>/queries` (module docs).
/// `progress` is called after every frame.
///
/// # Errors
/// [`DatasetError::Invalid`] for a selection that matches no frame or
/// leaves one side empty (naming `source`'s `poses.json`),
/// [`DatasetError::AlreadyExists`] where `out` already holds a split, and
/// the errors of linking the files.
pub fn split_dataset(
    source: &Dataset,
    selection: &QuerySelection,
    out: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<SplitSummary, DatasetError> {
    let is_query = selection
        .pick(source.frames())
        .map_err(|reason| DatasetError::Invalid {
            path: source.root().join("poses.json"),
            reason,
        })?;
    let spec = |name: &str, what: &str| DatasetSpec {
        name: format!("{}/{name}", source.info().name),
        description: format!("{what} of {} ({selection:?})", source.root().display()),
        camera: *source.camera(),
        labels: source.labels().clone(),
        image_format: source.info().image_format,
        depth_encoding: source.info().depth_encoding,
        generator: {
            let mut g = match &source.info().generator {
                serde_json::Value::Object(_) => source.info().generator.clone(),
                serde_json::Value::Null => serde_json::json!({}),
                other => serde_json::json!({ "source_generator": other }),
            };
            g["split"] = serde_json::json!({
                "from": source.root().display().to_string(),
                "part": name,
                "selection": format!("{selection:?}"),
            });
            g
        },
    };
    let database = out.join("database");
    let queries = out.join("queries");
    let db_writer = DatasetWriter::create(&database, spec("database", "the database frames"))?;
    let q_writer = DatasetWriter::create(&queries, spec("queries", "the query frames"))?;
    let mut db_frames = Vec::new();
    let mut q_frames = Vec::new();
    for (i, frame) in source.frames().iter().enumerate() {
        if is_query[i] {
            q_writer.link_frame(source, i)?;
            q_frames.push(frame.clone());
        } else {
            db_writer.link_frame(source, i)?;
            db_frames.push(frame.clone());
        }
        progress();
    }
    db_writer.finish_from(&db_frames, source, true)?;
    q_writer.finish_from(&q_frames, source, false)?;
    Ok(SplitSummary {
        database,
        queries,
        database_frames: db_frames.len(),
        query_frames: q_frames.len(),
    })
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;
    use crate::rigid::Pose;

    fn frames(names: &[&str]) -> Vec<Frame> {
        names
            .iter()
            .map(|n| Frame {
                name: (*n).to_string(),
                camera_from_world: Pose::identity(),
            })
            .collect()
    }

    #[test]
    fn every_n_counts_in_name_order() {
        let f = frames(&["d", "a", "c", "b", "e", "f", "g", "h"]);
        let q = QuerySelection::parse("every=4").unwrap().pick(&f).unwrap();
        let picked: Vec<&str> = f
            .iter()
            .zip(&q)
            .filter(|(_, q)| **q)
            .map(|(f, _)| f.name.as_str())
            .collect();
        assert_eq!(picked, ["d", "h"]);
        assert!(QuerySelection::parse("every=1").is_err());
        assert!(QuerySelection::parse("every=x").is_err());
    }

    #[test]
    fn names_match_frames_and_unknown_names_are_listed() {
        let f = frames(&["000000", "000001", "street_0002"]);
        let sel = QuerySelection::parse("names=000001.jpg,street/0002.png").unwrap();
        assert_eq!(sel.pick(&f).unwrap(), vec![false, true, true]);
        let err = QuerySelection::parse("names=nope")
            .unwrap()
            .pick(&f)
            .unwrap_err();
        assert!(err.contains("nope"), "{err}");
        let all = QuerySelection::parse("names=000000,000001,street_0002").unwrap();
        assert!(all.pick(&f).unwrap_err().contains("both"));
    }
}
