//! The short fuzzing run of `make test`: every target, a fixed number of
//! executions from a fixed seed (the same inputs on every run), no panic,
//! and every unmutated seed accepted (so the run reaches past the first
//! check of each reader).

use std::path::PathBuf;

use gucr_fuzz::{Budget, Seeds, all_targets, fuzz};

#[test]
fn every_reader_survives_a_short_mutation_run() {
    let work = std::env::temp_dir().join(format!("gucr-fuzz-test-{}", std::process::id()));
    let seeds = Seeds::make(&work).expect("the seed world");
    let artefacts: PathBuf = work.join("artefacts");
    let mut targets = all_targets(&seeds).expect("targets");
    assert!(targets.len() >= 10);
    std::panic::set_hook(Box::new(|_| {}));
    let mut problems = Vec::new();
    for target in &mut targets {
        let report = fuzz(target.as_mut(), Budget::Executions(400), 7, &artefacts);
        if !report.seeds_rejected.is_empty() {
            problems.push(format!(
                "{}: seeds refused: {:?}",
                report.target, report.seeds_rejected
            ));
        }
        if !report.panics.is_empty() {
            problems.push(format!(
                "{}: panics, inputs in {:?}",
                report.target, report.panics
            ));
        }
        // The mutations must reach errors beyond one.
        if report.distinct_errors < 2 {
            problems.push(format!(
                "{}: only {} distinct errors",
                report.target, report.distinct_errors
            ));
        }
    }
    let _ = std::panic::take_hook();
    assert!(problems.is_empty(), "{problems:#?}");
    std::fs::remove_dir_all(&work).unwrap();
}
