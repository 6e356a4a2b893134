//! Argument definitions. Each subcommand's flags are defined once, here; help
//! text comes from the doc comments.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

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
    /// Inspect map files (`.gmap`).
    Map(MapArgs),
    /// Estimate a camera pose (camera_from_world) from bearings or pixels and
    /// world points stored in .npy files; prints JSON.
    Pnp(Box<crate::cmd::pnp::PnpArgs>),
    /// Generate a SceneCity-like synthetic city: a database and three query
    /// sets (track, missing, othercam) as dataset folders.
    Synth(crate::cmd::synth::SynthArgs),
}

/// `gucr map`: map files.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// What to do with maps.
    #[command(subcommand)]
    pub command: MapCommand,
}

/// The `gucr map` subcommands.
#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Check a .gmap file and print what it holds.
    ///
    /// Prints the camera, network input, labels, instances, points, cuboids,
    /// network, RANSAC defaults, provenance and every section with its
    /// offset, size and checksum. Every checksum is verified first.
    Info {
        /// The map file.
        file: PathBuf,
        /// Print JSON (one object) instead of text.
        #[arg(long)]
        json: bool,
    },
}
