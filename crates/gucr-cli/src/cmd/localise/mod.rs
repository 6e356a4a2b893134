//! `gucr localise`: localisation of a query set (or one image) against a
//! map, with the map's network or, with `--oracle`, with the queries'
//! ground truth as predictions.
//!
//! Dependencies go one way: this dispatcher → the two modes
//! ([`oracle`], [`network`]) → the batch scaffolding ([`batch`]: output
//! folder, run manifest, journal, progress, pose options) → the summary
//! files ([`crate::outputs`]). The results folder's record types, journal
//! and reader are [`gucr_core::results`].

use anyhow::Result;

use super::Outcome;
use crate::cli::LocaliseArgs;

mod batch;
mod network;
mod oracle;

/// Runs `gucr localise`.
pub fn run(args: &LocaliseArgs) -> Result<Outcome> {
    if args.queries.is_file() {
        return network::run_single(args);
    }
    if !args.oracle {
        return network::run(args);
    }
    oracle::run(args)
}
