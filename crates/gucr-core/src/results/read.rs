//! Reading a results folder: the records of `poses.jsonl`, the point
//! chunks, and the whole folder as [`Results`].

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use super::journal::truncate;
use super::{
    POINTS_PARTIAL, POSES_JSONL, QueryPoints, QueryRecord, RUN_JSON, RecordedMetrics, ResultsError,
    RunManifest, io_error,
};

/// Adds `r` to `records`: a query run again (its points were lost on a
/// resume) appends a new line, and the last one counts.
fn push_last_wins(
    records: &mut Vec<QueryRecord>,
    seen: &mut HashMap<usize, usize>,
    r: QueryRecord,
) {
    if let Some(&k) = seen.get(&r.index) {
        records[k] = r;
    } else {
        seen.insert(r.index, records.len());
        records.push(r);
    }
}

/// Reads the records of a `poses.jsonl`. With `repair` (the journal on
/// `--resume`), a missing file is an empty batch and a torn last line (no
/// newline, or not a record) is cut off the file; otherwise any bad line is
/// an error naming the file and line.
pub fn read_records(path: &Path, repair: bool) -> Result<Vec<QueryRecord>, ResultsError> {
    if !path.exists() {
        if repair {
            return Ok(Vec::new());
        }
        return Err(ResultsError::Missing {
            path: path.to_path_buf(),
        });
    }
    let f = File::open(path).map_err(io_error(format!("cannot open {}", path.display())))?;
    let mut reader = BufReader::new(f);
    let mut records: Vec<QueryRecord> = Vec::new();
    let mut seen = HashMap::new();
    let mut valid = 0u64;
    let mut line = String::new();
    let mut number = 0;
    loop {
        line.clear();
        let n = reader
            .read_line(&mut line)
            .map_err(io_error(format!("cannot read {}", path.display())))?;
        if n == 0 {
            break;
        }
        number += 1;
        let parsed = line.strip_suffix('\n').map(QueryRecord::from_line);
        match parsed {
            Some(Ok(r)) => {
                push_last_wins(&mut records, &mut seen, r);
                valid += n as u64;
            }
            _ if repair => {
                // A crash mid-line: everything after it is the torn tail.
                truncate(path, valid)?;
                break;
            }
            Some(Err(reason)) => {
                return Err(ResultsError::BadRecord {
                    path: path.to_path_buf(),
                    line: number,
                    reason,
                });
            }
            None => {
                return Err(ResultsError::TornLine {
                    path: path.to_path_buf(),
                    line: number,
                });
            }
        }
    }
    Ok(records)
}

/// Parses the text of a finished `poses.jsonl` (named `path` in messages;
/// the web viewer fetches it): blank lines are skipped and the last line
/// may lack its newline; any other bad line is an error naming the line.
pub fn parse_records(text: &str, path: &Path) -> Result<Vec<QueryRecord>, ResultsError> {
    let mut records = Vec::new();
    let mut seen = HashMap::new();
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let r = QueryRecord::from_line(line).map_err(|reason| ResultsError::BadRecord {
            path: path.to_path_buf(),
            line: k + 1,
            reason,
        })?;
        push_last_wins(&mut records, &mut seen, r);
    }
    Ok(records)
}

/// Reads the point chunks of a batch in `out` (the valid prefix of
/// `points.partial`; none when it is absent).
pub fn read_points(out: &Path) -> Result<BTreeMap<usize, QueryPoints>, ResultsError> {
    let path = out.join(POINTS_PARTIAL);
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let bytes = fs::read(&path).map_err(io_error(format!("cannot read {}", path.display())))?;
    Ok(QueryPoints::read_chunks(&bytes).0)
}

/// A results folder of `gucr localise --out`, read.
#[derive(Debug, Clone)]
pub struct Results {
    /// The folder.
    pub dir: PathBuf,
    /// Its `run.json` (`None`: a folder written before run manifests).
    pub manifest: Option<RunManifest>,
    /// The records of `poses.jsonl`, sorted by index.
    pub records: Vec<QueryRecord>,
    /// Its `metrics.json`, when present and a JSON object (a damaged one
    /// is left out: `gucr eval` recomputes it from the records).
    pub metrics: Option<RecordedMetrics>,
}

impl Results {
    /// Reads the folder `dir`: `poses.jsonl` (strictly: a torn or bad line
    /// is an error), `run.json` and `metrics.json` when present.
    pub fn open(dir: &Path) -> Result<Self, ResultsError> {
        let mut records = read_records(&dir.join(POSES_JSONL), false)?;
        records.sort_by_key(|r| r.index);
        let manifest = if dir.join(RUN_JSON).exists() {
            Some(RunManifest::read(dir)?)
        } else {
            None
        };
        let metrics = RecordedMetrics::read(dir).ok().flatten();
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            records,
            metrics,
        })
    }

    /// Number of queries.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }
}
