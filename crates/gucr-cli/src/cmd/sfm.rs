//! `gucr sfm`: structure from motion on a folder of frames, delegated to
//! the Python package (`python -m gucr.sfm`, which drives COLMAP through
//! pycolmap). COLMAP is C++ with Ceres and friends; pycolmap ships it as a
//! wheel, so the engine stays out of the Rust build and the flags are
//! defined once, in Python (`gucr sfm --help` prints them).

use std::ffi::OsString;
use std::process::Command;

use anyhow::{Result, bail};
use clap::Args;

/// Flags of `gucr sfm`: all passed on to `python -m gucr.sfm`.
#[derive(Debug, Args)]
#[command(disable_help_flag = true)]
pub struct SfmArgs {
    /// The arguments of `python -m gucr.sfm` (`gucr sfm --help` lists them):
    /// FRAMES --out OUT [--camera equirectangular|pinhole] [--mask M.png]
    /// [--matching sequential|exhaustive] ... The interpreter is
    /// `$GUCR_PYTHON`, else `python3`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<OsString>,
}

/// The Python that runs `gucr.sfm`.
fn python() -> OsString {
    std::env::var_os("GUCR_PYTHON").unwrap_or_else(|| "python3".into())
}

/// Runs `gucr sfm`.
pub fn run(args: &SfmArgs) -> Result<()> {
    let python = python();
    let shown = python.to_string_lossy().into_owned();
    let check = Command::new(&python)
        .args(["-c", "import gucr.sfm, pycolmap"])
        .output();
    let fix = "install the Python package with its sfm extra (`pip install './crates/gucr-py[sfm]'`, \
               or `pip install gucr[sfm]`), or set GUCR_PYTHON to a Python that has gucr and pycolmap";
    match check {
        Err(e) => {
            bail!("gucr sfm runs `{shown} -m gucr.sfm`, but {shown} cannot be started ({e}); {fix}")
        }
        Ok(out) if !out.status.success() => {
            let why = String::from_utf8_lossy(&out.stderr);
            let last = why.lines().last().unwrap_or("").trim().to_string();
            bail!(
                "gucr sfm runs `{shown} -m gucr.sfm`, but {shown} cannot import gucr.sfm and pycolmap ({last}); {fix}"
            );
        }
        Ok(_) => {}
    }
    let status = Command::new(&python)
        .args(["-m", "gucr.sfm"])
        .args(&args.args)
        .status()
        .map_err(|e| anyhow::anyhow!("cannot run `{shown} -m gucr.sfm`: {e}"))?;
    if !status.success() {
        bail!("`{shown} -m gucr.sfm` failed ({status}); its message is above");
    }
    Ok(())
}
