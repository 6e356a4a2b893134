//! One module per subcommand.

use anyhow::Result;

use crate::cli::{Cli, Command};

pub mod dataset;
pub mod eval;
pub mod export;
pub mod import;
pub mod instances;
pub mod labels;
mod localise;
pub use localise::RefineArg;
mod map;
mod network;
pub mod plot;
pub mod pnp;
pub mod sfm;
pub mod synth;
pub mod targets;
pub mod view;

/// How a subcommand ended when it did not fail outright.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything succeeded.
    Success,
    /// A batch ran to the end but some of its items failed (exit status 2).
    PartialFailure,
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Version => {
            println!("gucr {}", env!("CARGO_PKG_VERSION"));
            // Which ONNX Runtime `gucr localise` would load, and why: the
            // search never looks in the current directory.
            match gucr_core::model::ortlib::LibrarySearch::from_process().find() {
                Ok(found) => println!(
                    "onnxruntime: {} (found through {})",
                    found.path.display(),
                    found.source
                ),
                Err(e) => println!("onnxruntime: not found ({e})"),
            }
            Ok(Outcome::Success)
        }
        Command::Localise(args) => localise::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Map(args) => map::run(args),
        Command::Pnp(args) => {
            pnp::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Export(args) => {
            export::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Import(args) => {
            import::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Labels(args) => {
            labels::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Dataset(args) => {
            dataset::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Synth(args) => {
            synth::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Instances(args) => {
            instances::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Sfm(args) => {
            sfm::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::Targets(args) => {
            targets::run(&args)?;
            Ok(Outcome::Success)
        }
        Command::View(args) => view::run(&args),
    }
}

/// Refuses to replace an existing output file unless `--overwrite` was given.
pub(crate) fn refuse_to_overwrite(out: &std::path::Path, overwrite: bool) -> Result<()> {
    if out.exists() && !overwrite {
        anyhow::bail!(
            "{} exists; pass --overwrite to replace it, or choose another --out",
            out.display()
        );
    }
    Ok(())
}
