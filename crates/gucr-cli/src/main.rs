//! The `gucr` command line: a thin layer over `gucr-core`.
//!
//! `main` parses the arguments, runs the subcommand, prints the error chain
//! and turns the outcome into an exit status (0 ok, 1 error, 2 some items of a
//! batch failed).

use std::process::ExitCode;

use clap::Parser;

mod cli;
mod cmd;
mod mcap_log;
mod npy;
mod results;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cmd::run(args) {
        Ok(cmd::Outcome::Success) => ExitCode::SUCCESS,
        Ok(cmd::Outcome::PartialFailure) => ExitCode::from(2),
        Err(err) => {
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
