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
use clap::ValueEnum;
use gucr_core::label_align::Refine;

use super::Outcome;
use crate::cli::LocaliseArgs;

mod batch;
mod network;
mod oracle;

/// The pose refinement after RANSAC offered on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RefineArg {
    /// Align the predicted building boundaries with the map's cuboids
    /// (`gucr_core::label_align`).
    Labels,
    /// RANSAC's pose as it is.
    None,
}

impl From<RefineArg> for Refine {
    fn from(arg: RefineArg) -> Self {
        match arg {
            RefineArg::Labels => Refine::Labels,
            RefineArg::None => Refine::None,
        }
    }
}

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
