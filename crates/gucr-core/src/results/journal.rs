//! The journal of a batch in progress (`--resume` continues it), and files
//! written so that a crash never leaves them half-written.

use std::collections::{BTreeMap, HashSet};
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::read::read_records;
use super::{
    METRICS_JSON, POINTS_PARTIAL, POINTS_PLY, POSES_JSONL, POSES_TUM, QueryPoints, QueryRecord,
    RUN_JSON, ResultsError, RunManifest, io_error,
};

/// The journal of a batch in progress: `poses.jsonl` and `points.partial`
/// opened for appending.
///
/// Durability is by group commit: each query's chunk and line are written
/// at once (a killed process loses nothing written: the page cache holds
/// it), and both files are synced to the disk every
/// [`SYNC_EVERY_QUERIES`] queries or [`SYNC_EVERY`], whichever comes first,
/// and when the journal is [`sync`](Self::sync)ed or dropped. A machine that
/// loses power can lose the queries since the last sync, never more, and
/// `--resume` redoes exactly those: a line whose point chunk is missing is
/// dropped with its chunk, a torn line or chunk is cut off. Two `fdatasync`
/// calls per query were the largest cost of the output stage.
pub struct Journal {
    jsonl: File,
    points: File,
    jsonl_path: PathBuf,
    points_path: PathBuf,
    unsynced: usize,
    last_sync: Instant,
}

/// Queries between syncs of the journal (at most).
pub const SYNC_EVERY_QUERIES: usize = 64;
/// Time between syncs of the journal (at most, while queries arrive).
pub const SYNC_EVERY: Duration = Duration::from_millis(500);

impl Journal {
    /// Opens the journal in `out`. Without `resume`, starts a new batch
    /// (any earlier results there are replaced). With `resume`, checks
    /// `manifest` against `run.json`, drops a torn last line or chunk and
    /// returns the records already done.
    pub fn open(
        out: &Path,
        manifest: &RunManifest,
        resume: bool,
    ) -> Result<(Self, Vec<QueryRecord>), ResultsError> {
        fs::create_dir_all(out).map_err(io_error(format!(
            "cannot create the output folder {}",
            out.display()
        )))?;
        let jsonl_path = out.join(POSES_JSONL);
        let points_path = out.join(POINTS_PARTIAL);
        let mut done = Vec::new();
        let resuming = resume && out.join(RUN_JSON).exists();
        if resuming {
            let old = RunManifest::read(out)?;
            if &old != manifest {
                return Err(ResultsError::ResumeMismatch {
                    path: out.join(RUN_JSON),
                    difference: old.difference(manifest),
                });
            }
            done = read_records(&jsonl_path, true)?;
            let names: HashSet<&str> = manifest.query_names.iter().map(String::as_str).collect();
            if let Some(r) = done.iter().find(|r| !names.contains(r.name.as_str())) {
                return Err(ResultsError::ForeignQuery {
                    path: jsonl_path,
                    name: r.name.clone(),
                });
            }
            // Keep the valid prefix of the point chunks; a query whose
            // chunk was lost is done again.
            let mut chunks = BTreeMap::new();
            if points_path.exists() {
                let bytes = fs::read(&points_path)
                    .map_err(io_error(format!("cannot read {}", points_path.display())))?;
                let (read, valid) = QueryPoints::read_chunks(&bytes);
                truncate(&points_path, valid as u64)?;
                chunks = read;
            }
            done.retain(|r| chunks.contains_key(&r.index));
        } else {
            let text =
                serde_json::to_string_pretty(manifest).map_err(|source| ResultsError::Encode {
                    what: "the run manifest",
                    source,
                })?;
            // A fresh run: the summaries of an older run in this folder go
            // first, so that a run killed before its end never leaves them
            // beside its shorter journal.
            for stale in [METRICS_JSON, POSES_TUM, POINTS_PLY] {
                let p = out.join(stale);
                match fs::remove_file(&p) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => {
                        return Err(io_error(format!(
                            "cannot remove the older run's {}",
                            p.display()
                        ))(e));
                    }
                }
            }
            write_atomic(&out.join(RUN_JSON), text.as_bytes())?;
            for p in [&jsonl_path, &points_path] {
                truncate(p, 0)?;
            }
        }
        let open = |p: &Path| {
            OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .map_err(io_error(format!(
                    "cannot open {} for appending",
                    p.display()
                )))
        };
        Ok((
            Self {
                jsonl: open(&jsonl_path)?,
                points: open(&points_path)?,
                jsonl_path,
                points_path,
                unsynced: 0,
                last_sync: Instant::now(),
            },
            done,
        ))
    }

    /// Syncs both files to the disk: every query appended so far survives a
    /// power loss.
    pub fn sync(&mut self) -> Result<(), ResultsError> {
        if self.unsynced == 0 {
            return Ok(());
        }
        // The chunks first: a line whose chunk is on the disk is complete.
        self.points.sync_data().map_err(io_error(format!(
            "cannot sync {}",
            self.points_path.display()
        )))?;
        self.jsonl.sync_data().map_err(io_error(format!(
            "cannot sync {}",
            self.jsonl_path.display()
        )))?;
        self.unsynced = 0;
        self.last_sync = Instant::now();
        Ok(())
    }

    /// Appends one finished query: its points, then its line (synced by group
    /// commit, see [`Journal`]).
    /// Returns the record as read back from its line, so that the summary
    /// of a batch is the same whether it ran in one go or was resumed (a
    /// pose read from JSON differs from the computed one in the last bits).
    pub fn append(
        &mut self,
        record: &QueryRecord,
        points: &QueryPoints,
    ) -> Result<QueryRecord, ResultsError> {
        self.points
            .write_all(&points.chunk(record.index))
            .map_err(io_error(format!(
                "cannot append to {}",
                self.points_path.display()
            )))?;
        let mut line = serde_json::to_string(record).map_err(|source| ResultsError::Encode {
            what: "a query record",
            source,
        })?;
        line.push('\n');
        self.jsonl
            .write_all(line.as_bytes())
            .map_err(io_error(format!(
                "cannot append to {}",
                self.jsonl_path.display()
            )))?;
        self.unsynced += 1;
        if self.unsynced >= SYNC_EVERY_QUERIES || self.last_sync.elapsed() >= SYNC_EVERY {
            self.sync()?;
        }
        line.pop();
        QueryRecord::from_line(&line).map_err(|reason| ResultsError::BadRecord {
            path: self.jsonl_path.clone(),
            line: 0,
            reason,
        })
    }
}

/// Cuts `path` to `len` bytes (creating it when absent).
impl Drop for Journal {
    fn drop(&mut self) {
        // Best effort: an error here has no one to go to; `sync` reports it.
        let _ = self.sync();
    }
}

pub(crate) fn truncate(path: &Path, len: u64) -> Result<(), ResultsError> {
    let f = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .map_err(io_error(format!("cannot open {}", path.display())))?;
    f.set_len(len)
        .and_then(|()| f.sync_all())
        .map_err(io_error(format!("cannot truncate {}", path.display())))
}

/// Writes a file so that a crash never leaves it half-written: to
/// [`partial_path`] first, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ResultsError> {
    let tmp = partial_path(path);
    let mut f = File::create(&tmp).map_err(io_error(format!("cannot create {}", tmp.display())))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .map_err(io_error(format!("cannot write {}", tmp.display())))?;
    fs::rename(&tmp, path).map_err(io_error(format!(
        "cannot rename {} to {}",
        tmp.display(),
        path.display()
    )))
}

/// The temporary name a file is written under before it is renamed.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(std::ffi::OsStr::to_os_string)
        .unwrap_or_default();
    name.push(".tmp-partial");
    path.with_file_name(name)
}
