//! The `gucr` command line: a thin layer over `gucr-core`.
//!
//! `main` parses the arguments, runs the subcommand, prints the error chain
//! and turns the outcome into an exit status: 0 ok, 1 error, 2 a usage error
//! (clap's: an unknown flag, a missing argument), 3 some items of a batch
//! failed (each is reported in the results; the others are done).

use std::process::ExitCode;

use clap::Parser;

mod cli;
mod cmd;
mod mcap_log;
mod outputs;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cmd::run(args) {
        Ok(cmd::Outcome::Success) => ExitCode::SUCCESS,
        Ok(cmd::Outcome::PartialFailure) => ExitCode::from(3),
        Err(err) => {
            eprintln!("{}", error_report(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its chain of causes, one a line. Errors that say what went
/// wrong often end with their source's message (`cannot open F: No such
/// file`); a cause already shown in a line above is left out, so each
/// reason is printed once.
fn error_report(err: &anyhow::Error) -> String {
    let mut lines = vec![format!("error: {err}")];
    let mut shown = vec![err.to_string()];
    for cause in err.chain().skip(1) {
        let text = cause.to_string();
        if shown.iter().any(|s| s.contains(&text)) {
            continue;
        }
        lines.push(format!("  caused by: {text}"));
        shown.push(text);
    }
    lines.join("\n")
}

#[cfg(test)]
mod tests {
    use super::error_report;

    #[test]
    fn causes_already_in_the_message_are_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let err = anyhow::Error::new(io).context("cannot open m.gmap: No such file");
        assert_eq!(
            error_report(&err),
            "error: cannot open m.gmap: No such file"
        );
        let err = anyhow::anyhow!("inner reason").context("outer step");
        assert_eq!(
            error_report(&err),
            "error: outer step\n  caused by: inner reason"
        );
    }
}
