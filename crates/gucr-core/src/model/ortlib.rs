//! Finding and loading the ONNX Runtime shared library.
//!
//! gucr loads ONNX Runtime at run time (`ort`'s `load-dynamic`), from the
//! first of:
//! 1. `ORT_DYLIB_PATH`: the library file, or a folder holding it. When set,
//!    it wins: a wrong value is an error, not a reason to look elsewhere.
//! 2. The project's virtual environment: from the executable's own folder
//!    upwards, then from the source tree the binary was built in (an
//!    absolute path fixed at build time), the first
//!    `.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*`.
//!    Never the current directory: running gucr inside a downloaded folder
//!    must not load a library that folder holds.
//! 3. The Python `onnxruntime` package: `python3` (then `python`) is asked
//!    where the package lives with `importlib.util.find_spec`, which does not
//!    import it, and its `capi/` folder is searched.
//!
//! The library must be ONNX Runtime 1.31 or newer (`ort`'s `api-31`). The
//! environment is created once per process ([`runtime`]), thread-safely; a
//! failure is remembered and returned to every later caller.

use std::ffi::OsString;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
#[cfg(feature = "onnx")]
use std::sync::OnceLock;

use thiserror::Error;

/// The environment variable that names the library (file or folder).
pub const ENV_VAR: &str = "ORT_DYLIB_PATH";

/// How to install the library, appended to every error of this module.
pub const INSTALL_HINT: &str = "install ONNX Runtime with `make setup` (it creates .venv with \
     onnxruntime 1.32.0), or run `pip install onnxruntime==1.32.0` and set \
     ORT_DYLIB_PATH to the full path of its onnxruntime/capi/libonnxruntime.so.1.32.0";

/// Errors finding or loading ONNX Runtime.
///
/// All carry the install instructions ([`INSTALL_HINT`]); nothing can be
/// retried in the same process without fixing the installation.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LibraryError {
    /// `ORT_DYLIB_PATH` is set but names neither a file nor a folder holding
    /// an ONNX Runtime library.
    #[error("{}={} is neither an ONNX Runtime library file nor a folder holding one ({}); {}", ENV_VAR, .path.display(), library_pattern(), INSTALL_HINT)]
    EnvVarInvalid {
        /// The value of the variable.
        path: PathBuf,
    },
    /// No library was found in any of the places searched.
    #[error("ONNX Runtime ({}) not found; searched: {}; {}", library_pattern(), .searched.join("; "), INSTALL_HINT)]
    NotFound {
        /// What was searched, in order.
        searched: Vec<String>,
    },
    /// A library was found but could not be loaded (not a library, wrong
    /// architecture, or older than 1.31).
    #[error("cannot load ONNX Runtime from {} (found through {found_through}): {reason}; gucr needs onnxruntime 1.31 or newer: {}", .path.display(), INSTALL_HINT)]
    Load {
        /// The library file.
        path: PathBuf,
        /// Where it was found.
        found_through: LibrarySource,
        /// What the loader said.
        reason: String,
    },
    /// The library loaded but its environment could not be created.
    #[error("ONNX Runtime at {} loaded but its environment failed: {reason}; {}", .path.display(), INSTALL_HINT)]
    Environment {
        /// The library file.
        path: PathBuf,
        /// What ONNX Runtime said.
        reason: String,
    },
}

/// Where a library was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LibrarySource {
    /// The `ORT_DYLIB_PATH` environment variable.
    EnvVar,
    /// A `.venv` folder above the executable or in the tree gucr was built in.
    ProjectVenv,
    /// The Python `onnxruntime` package on `python3`'s path.
    PythonPackage,
}

impl fmt::Display for LibrarySource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::EnvVar => ENV_VAR,
            Self::ProjectVenv => "the project's .venv",
            Self::PythonPackage => "the Python onnxruntime package",
        })
    }
}

/// A library file and where it was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundLibrary {
    /// The library file (absolute).
    pub path: PathBuf,
    /// Where it was found.
    pub source: LibrarySource,
}

/// The inputs of a search, explicit so that the order can be tested.
#[derive(Debug, Clone, Default)]
pub struct LibrarySearch {
    /// The value of `ORT_DYLIB_PATH` (`None` or empty: unset).
    pub env_value: Option<OsString>,
    /// Folders whose ancestors are searched for `.venv`, in order.
    pub start_dirs: Vec<PathBuf>,
    /// Python interpreters asked for the `onnxruntime` package, in order.
    pub pythons: Vec<OsString>,
}

/// The library's file name on this platform: the prefix and, when the name
/// must end with it, the suffix.
#[cfg(target_os = "macos")]
const LIB_NAME: (&str, &str) = ("libonnxruntime", ".dylib");
#[cfg(target_os = "windows")]
const LIB_NAME: (&str, &str) = ("onnxruntime", ".dll");
#[cfg(not(any(target_os = "macos", target_os = "windows")))]
const LIB_NAME: (&str, &str) = ("libonnxruntime.so", "");

fn library_pattern() -> String {
    format!("{}*{}", LIB_NAME.0, LIB_NAME.1)
}

/// Whether a file name is an ONNX Runtime core library name
/// (`libonnxruntime.so`, `libonnxruntime.so.1.32.0`; not the providers).
fn is_library_name(name: &str) -> bool {
    let (prefix, suffix) = LIB_NAME;
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    let Some(middle) = rest.strip_suffix(suffix) else {
        return false;
    };
    // What follows the prefix is a version: empty, or `.1.32.0`.
    middle.is_empty()
        || (middle.starts_with('.')
            && middle[1..]
                .split('.')
                .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit())))
}

/// The numbers of a library file name's version, for picking the newest.
fn version_of(name: &str) -> Vec<u64> {
    name.split('.').filter_map(|p| p.parse().ok()).collect()
}

/// The newest ONNX Runtime library file in a folder.
pub fn library_in_dir(dir: &Path) -> Option<PathBuf> {
    let entries = std::fs::read_dir(dir).ok()?;
    entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let path = e.path();
            (is_library_name(&name) && path.is_file()).then(|| (version_of(&name), path))
        })
        .max()
        .map(|(_, p)| p)
}

/// `site-packages` folders of a virtual environment.
fn site_packages(venv: &Path) -> Vec<PathBuf> {
    let mut out = vec![venv.join("Lib").join("site-packages")];
    if let Ok(entries) = std::fs::read_dir(venv.join("lib")) {
        let mut pythons: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with("python3"))
            .map(|e| e.path().join("site-packages"))
            .collect();
        pythons.sort();
        out.extend(pythons.into_iter().rev());
    }
    out
}

const FIND_SPEC: &str = "import importlib.util as u\n\
s = u.find_spec('onnxruntime')\n\
print(s.submodule_search_locations[0] if s and s.submodule_search_locations else '')";

/// The workspace gucr-core was compiled in (absolute, fixed at build time):
/// `make setup` puts ONNX Runtime into its `.venv`.
fn build_tree() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest
        .parent()
        .and_then(Path::parent)
        .unwrap_or(manifest)
        .to_path_buf()
}

fn absolute(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

impl LibrarySearch {
    /// The search a user's process does: `ORT_DYLIB_PATH`, the
    /// executable's own folder (links resolved) and the source tree gucr was
    /// built in, `python3` then `python`. The current directory is not
    /// searched: it may be a folder the user downloaded.
    pub fn from_process() -> Self {
        let mut start_dirs = Vec::new();
        if let Some(dir) = std::env::current_exe()
            .ok()
            .map(|e| absolute(&e))
            .and_then(|e| e.parent().map(Path::to_path_buf))
        {
            start_dirs.push(dir);
        }
        start_dirs.push(build_tree());
        Self {
            env_value: std::env::var_os(ENV_VAR),
            start_dirs,
            pythons: vec!["python3".into(), "python".into()],
        }
    }

    /// Finds the library, in the documented order.
    pub fn find(&self) -> Result<FoundLibrary, LibraryError> {
        if let Some(value) = self.env_value.as_ref().filter(|v| !v.is_empty()) {
            let path = PathBuf::from(value);
            let found = if path.is_file() {
                Some(path.clone())
            } else if path.is_dir() {
                library_in_dir(&path).or_else(|| library_in_dir(&path.join("capi")))
            } else {
                None
            };
            return found
                .map(|p| FoundLibrary {
                    path: absolute(&p),
                    source: LibrarySource::EnvVar,
                })
                .ok_or(LibraryError::EnvVarInvalid { path });
        }
        let mut searched = vec![format!("{ENV_VAR} (unset)")];
        let mut seen: Vec<PathBuf> = Vec::new();
        for start in &self.start_dirs {
            for dir in start.ancestors() {
                if seen.iter().any(|s| s == dir) {
                    break; // the rest of this chain was searched already
                }
                seen.push(dir.to_path_buf());
                let venv = dir.join(".venv");
                if !venv.is_dir() {
                    continue;
                }
                for sp in site_packages(&venv) {
                    let capi = sp.join("onnxruntime").join("capi");
                    if let Some(p) = library_in_dir(&capi) {
                        return Ok(FoundLibrary {
                            path: absolute(&p),
                            source: LibrarySource::ProjectVenv,
                        });
                    }
                }
                searched.push(format!(
                    "{} (no onnxruntime in it)",
                    venv.join("lib/python3*/site-packages/onnxruntime/capi")
                        .display()
                ));
            }
        }
        if self.start_dirs.is_empty() {
            searched.push("no .venv (no start folder)".into());
        } else {
            searched.push(format!(
                "every .venv above {}",
                self.start_dirs
                    .iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" and ")
            ));
        }
        for python in &self.pythons {
            let label = python.to_string_lossy().into_owned();
            match python_package_dir(python) {
                Ok(Some(dir)) => {
                    let capi = dir.join("capi");
                    if let Some(p) = library_in_dir(&capi) {
                        return Ok(FoundLibrary {
                            path: absolute(&p),
                            source: LibrarySource::PythonPackage,
                        });
                    }
                    searched.push(format!("{label}: {} has no library", capi.display()));
                }
                Ok(None) => searched.push(format!("{label}: no onnxruntime package")),
                Err(why) => searched.push(format!("{label}: {why}")),
            }
        }
        Err(LibraryError::NotFound { searched })
    }
}

/// Asks a Python interpreter where its `onnxruntime` package is, without
/// importing it.
fn python_package_dir(python: &OsString) -> Result<Option<PathBuf>, String> {
    let out = Command::new(python)
        .args(["-c", FIND_SPEC])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| format!("cannot run ({e})"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "failed ({})",
            err.lines().last().unwrap_or("no message")
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.trim();
    Ok((!line.is_empty()).then(|| PathBuf::from(line)))
}

#[cfg(feature = "onnx")]
/// The process's ONNX Runtime: the loaded library and its environment.
#[derive(Debug)]
pub struct Runtime {
    /// The library that was loaded.
    pub library: FoundLibrary,
    /// The ONNX Runtime environment every session of the process shares.
    pub environment: ort::environment::Environment,
}

#[cfg(feature = "onnx")]
static RUNTIME: OnceLock<Result<Runtime, LibraryError>> = OnceLock::new();

#[cfg(feature = "onnx")]
/// The process's ONNX Runtime, found ([`LibrarySearch::from_process`]) and
/// loaded on the first call. Thread-safe; later calls return the same
/// runtime, or the same error.
pub fn runtime() -> Result<&'static Runtime, LibraryError> {
    RUNTIME
        .get_or_init(|| load(LibrarySearch::from_process().find()?))
        .as_ref()
        .map_err(Clone::clone)
}

#[cfg(feature = "onnx")]
fn load(library: FoundLibrary) -> Result<Runtime, LibraryError> {
    let builder = ort::init_from(&library.path).map_err(|e| LibraryError::Load {
        path: library.path.clone(),
        found_through: library.source,
        reason: e.to_string(),
    })?;
    let environment = builder
        .with_name("gucr")
        .with_telemetry(false)
        .build()
        .map_err(|e| LibraryError::Environment {
            path: library.path.clone(),
            reason: e.to_string(),
        })?;
    Ok(Runtime {
        library,
        environment,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(not(any(target_os = "macos", target_os = "windows")))]
    fn library_names() {
        assert!(is_library_name("libonnxruntime.so"));
        assert!(is_library_name("libonnxruntime.so.1"));
        assert!(is_library_name("libonnxruntime.so.1.32.0"));
        assert!(!is_library_name("libonnxruntime_providers_shared.so"));
        assert!(!is_library_name("libonnxruntime.so.1.32.0.bak"));
        assert!(!is_library_name("libonnxruntime.so.x"));
        assert!(version_of("libonnxruntime.so.1.32.0") > version_of("libonnxruntime.so.1.9.0"));
        assert!(version_of("libonnxruntime.so.1.32.0") > version_of("libonnxruntime.so.1"));
    }
}
