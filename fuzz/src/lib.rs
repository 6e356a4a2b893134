//! Mutation fuzzing of gucr's readers on the stable toolchain.
//!
//! `cargo-fuzz` needs a nightly compiler, which this project does not
//! install; this harness needs nothing but the crates it tests. Each
//! [`Target`] is one reader of untrusted input (a `.gmap`, a dataset folder,
//! COLMAP and OpenSfM models, label PNGs, `.npy`, PLY, an ONNX model's
//! external-data scan, `poses.jsonl`, a palette JSON, the viewer's HTTP
//! request parser). Its seeds are real files the project makes (a tiny
//! synthetic city, its map and its exports); each execution takes a seed,
//! applies one to four random mutations (bit flips, interesting integers,
//! truncation, insertion, deletion, duplication, splicing with another seed)
//! and runs the reader on the result. A typed error is the reader doing its
//! job; a panic is a finding: the input is saved and the run fails. An
//! abort (an allocation sized by the input) ends the process, which the run
//! reports by not finishing.
//!
//! `gucr-fuzz --seconds N` (`make fuzz FUZZ_SECONDS=N`) runs every target for
//! N seconds; the tests of this crate run each for a fixed number of
//! executions with a fixed seed, so `make test` repeats the same inputs.

use std::collections::HashSet;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use gucr_core::rng::Rng;

mod targets;

pub use targets::{Seeds, all_targets};

/// One seed input: what it is (a file name inside a folder target, or a
/// label) and its bytes.
#[derive(Debug, Clone)]
pub struct Seed {
    /// The file the bytes replace (folder targets) or a label.
    pub file: String,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// A reader under test.
pub trait Target {
    /// Its name (`gmap`, `dataset`, ...).
    fn name(&self) -> &'static str;
    /// The seeds mutations start from.
    fn seeds(&self) -> &[Seed];
    /// Runs the reader on `input`, which replaces seed `seed`'s bytes:
    /// `Ok` if the reader accepted it, else its typed error's text.
    ///
    /// # Errors
    /// The reader's error, as text.
    fn run(&mut self, seed: &Seed, input: &[u8]) -> Result<(), String>;
}

/// What a run of one target found.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// The target.
    pub target: String,
    /// Executions.
    pub executions: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Distinct error messages (a rough measure of the paths reached; capped
    /// at 100,000).
    pub distinct_errors: usize,
    /// Unmutated seeds the reader refused (file, error): a corpus the
    /// reader refuses tests only its first check.
    pub seeds_rejected: Vec<(String, String)>,
    /// Inputs that panicked, saved under the artefact folder.
    pub panics: Vec<PathBuf>,
    /// The slowest execution.
    pub slowest: Duration,
    /// Wall time.
    pub elapsed: Duration,
}

/// How long a run lasts.
#[derive(Debug, Clone, Copy)]
pub enum Budget {
    /// A fixed number of executions (reproducible with the same seed).
    Executions(u64),
    /// A wall-clock time.
    Time(Duration),
}

const INTERESTING: [u64; 12] = [
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
];

/// One mutation of `data`, in place; `other` is another seed to splice from.
fn mutate_once(data: &mut Vec<u8>, other: &[u8], rng: &mut Rng) {
    let len = data.len();
    match rng.below(9) {
        0 if len > 0 => {
            let i = rng.below(len);
            data[i] ^= 1 << rng.below(8);
        }
        1 if len > 0 => {
            let i = rng.below(len);
            data[i] = INTERESTING[rng.below(INTERESTING.len())] as u8;
        }
        2 if len >= 8 => {
            // An interesting integer, 1, 2, 4 or 8 bytes, either byte order.
            let width = 1 << rng.below(4);
            let i = rng.below(len - width + 1);
            let v = INTERESTING[rng.below(INTERESTING.len())];
            let bytes = if rng.below(2) == 0 {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            data[i..i + width].copy_from_slice(&bytes[..width]);
        }
        3 if len > 0 => data.truncate(rng.below(len)),
        4 => {
            let i = rng.below(len + 1);
            let n = 1 + rng.below(16);
            let fill: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
            data.splice(i..i, fill);
        }
        5 if len > 1 => {
            let i = rng.below(len);
            let n = 1 + rng.below((len - i).min(64));
            data.drain(i..i + n);
        }
        6 if len > 1 => {
            let i = rng.below(len);
            let n = 1 + rng.below((len - i).min(256));
            let chunk = data[i..i + n].to_vec();
            let at = rng.below(len + 1);
            data.splice(at..at, chunk);
        }
        7 if !other.is_empty() && len > 0 => {
            let cut = rng.below(len);
            let from = rng.below(other.len());
            data.truncate(cut);
            data.extend_from_slice(&other[from..]);
        }
        _ if len > 0 => {
            // An ASCII digit or sign where text formats keep their numbers.
            let i = rng.below(len);
            data[i] = b"0123456789-+.eE9"[rng.below(16)];
        }
        _ => data.push(rng.next_u64() as u8),
    }
}

/// Runs `target` for `budget`, mutating its seeds with `seed`; panicking
/// inputs are written to `artefacts/<target>/`.
///
/// # Panics
/// Never on a finding (findings are in the report); only if the target has
/// no seeds.
pub fn fuzz(target: &mut dyn Target, budget: Budget, seed: u64, artefacts: &Path) -> Report {
    assert!(!target.seeds().is_empty(), "{} has no seeds", target.name());
    let mut rng = Rng::new(seed);
    let mut report = Report {
        target: target.name().to_owned(),
        ..Report::default()
    };
    let mut errors: HashSet<String> = HashSet::new();
    let start = Instant::now();
    let seeds = target.seeds().to_vec();
    // The unmutated seeds first: each must be accepted, or the corpus is
    // wrong (a fuzzer of a reader that refuses everything tests nothing).
    let mut queue: Vec<(usize, Vec<u8>)> = seeds
        .iter()
        .enumerate()
        .map(|(i, s)| (i, s.bytes.clone()))
        .collect();
    queue.reverse();
    loop {
        let done = match budget {
            Budget::Executions(n) => report.executions >= n,
            Budget::Time(t) => start.elapsed() >= t,
        };
        if done && queue.is_empty() {
            break;
        }
        let unmutated = !queue.is_empty();
        let (k, input) = queue.pop().unwrap_or_else(|| {
            let k = rng.below(seeds.len());
            let mut data = seeds[k].bytes.clone();
            let other = &seeds[rng.below(seeds.len())].bytes;
            for _ in 0..=rng.below(4) {
                mutate_once(&mut data, other, &mut rng);
            }
            (k, data)
        });
        let t0 = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| target.run(&seeds[k], &input)));
        report.slowest = report.slowest.max(t0.elapsed());
        report.executions += 1;
        match outcome {
            Ok(Ok(())) => report.accepted += 1,
            Ok(Err(message)) => {
                if unmutated {
                    report
                        .seeds_rejected
                        .push((seeds[k].file.clone(), message.clone()));
                }
                if errors.len() < 100_000 {
                    errors.insert(message);
                }
            }
            Err(_) => report
                .panics
                .push(save(artefacts, target.name(), &seeds[k], &input)),
        }
    }
    report.distinct_errors = errors.len();
    report.elapsed = start.elapsed();
    report
}

fn save(artefacts: &Path, target: &str, seed: &Seed, input: &[u8]) -> PathBuf {
    let dir = artefacts.join(target);
    let _ = std::fs::create_dir_all(&dir);
    let hash = input.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    let name = seed.file.replace(['/', '\\'], "_");
    let path = dir.join(format!("{name}-{hash:016x}"));
    let _ = std::fs::write(&path, input);
    path
}

/// Writes `bytes` to `dir/file`, creating folders.
pub(crate) fn put(dir: &Path, file: &str, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join(file);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| e.to_string())?;
    }
    std::fs::write(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_stay_in_bounds_on_every_length() {
        let mut rng = Rng::new(3);
        for len in 0..40 {
            for _ in 0..200 {
                let mut data: Vec<u8> = (0..len as u8).collect();
                mutate_once(&mut data, b"other seed", &mut rng);
            }
        }
    }
}
