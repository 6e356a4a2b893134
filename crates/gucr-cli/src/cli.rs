//! Argument definitions. Each subcommand's flags are defined once, here; help
//! text comes from the doc comments.

use clap::{Parser, Subcommand};

/// gucr: semantic re-localisation of 360° panoramas by globally unique
/// instance coordinate regression.
#[derive(Debug, Parser)]
#[command(name = "gucr", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print version and build information.
    Version,
    /// Generate a SceneCity-like synthetic city: a database and three query
    /// sets (track, missing, othercam) as dataset folders.
    Synth(crate::cmd::synth::SynthArgs),
}
