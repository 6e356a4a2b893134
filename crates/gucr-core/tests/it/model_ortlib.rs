//! Finding ONNX Runtime: the search order, the install message, and loading
//! the real library the way a user's process does.

use std::ffi::OsString;
use std::process::Command;

use crate::model_support::{TempDir, contract, fixtures, venv_python};
use gucr_core::model::ortlib::{INSTALL_HINT, LibrarySearch, runtime};
use gucr_core::model::{LibraryError, LibrarySource, ModelError, Network, NetworkOptions};

const VENV_LIB: &str =
    ".venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.32.0";

fn assert_install_message(text: &str) {
    assert!(text.contains("make setup"), "{text}");
    assert!(text.contains("pip install onnxruntime==1.32.0"), "{text}");
    assert!(text.contains("ORT_DYLIB_PATH"), "{text}");
    assert!(text.contains(INSTALL_HINT), "{text}");
}

#[test]
fn env_var_wins_over_venv_and_python() {
    let tmp = TempDir::new("ortlib-env");
    tmp.touch(&format!("project/{VENV_LIB}"));
    let chosen = tmp.touch("elsewhere/libonnxruntime.so.1.31.0");
    let search = LibrarySearch {
        env_value: Some(chosen.clone().into()),
        start_dirs: vec![tmp.path().join("project/src")],
        pythons: venv_python().into_iter().map(OsString::from).collect(),
    };
    let found = search.find().unwrap();
    assert_eq!(found.source, LibrarySource::EnvVar);
    assert_eq!(found.path, chosen.canonicalize().unwrap());
}

#[test]
fn env_var_may_name_a_folder_and_the_newest_library_wins() {
    let tmp = TempDir::new("ortlib-dir");
    tmp.touch("lib/libonnxruntime.so.1.9.0");
    let newest = tmp.touch("lib/libonnxruntime.so.1.32.0");
    tmp.touch("lib/libonnxruntime_providers_shared.so");
    let search = LibrarySearch {
        env_value: Some(tmp.path().join("lib").into()),
        ..LibrarySearch::default()
    };
    assert_eq!(search.find().unwrap().path, newest.canonicalize().unwrap());
}

#[test]
fn bogus_env_var_is_an_error_with_the_install_message() {
    let tmp = TempDir::new("ortlib-bogus");
    tmp.touch(&format!("project/{VENV_LIB}"));
    let bogus = tmp.path().join("nowhere/libonnxruntime.so");
    let search = LibrarySearch {
        env_value: Some(bogus.clone().into()),
        start_dirs: vec![tmp.path().join("project")],
        pythons: vec![],
    };
    let err = search.find().unwrap_err();
    assert_eq!(
        err,
        LibraryError::EnvVarInvalid {
            path: bogus.clone()
        }
    );
    let text = err.to_string();
    assert!(text.contains(&bogus.display().to_string()), "{text}");
    assert_install_message(&text);
    // An empty folder is no better.
    let search = LibrarySearch {
        env_value: Some(tmp.path().join("project").into()),
        ..LibrarySearch::default()
    };
    assert!(matches!(
        search.find(),
        Err(LibraryError::EnvVarInvalid { .. })
    ));
}

#[test]
fn the_nearest_venv_above_the_start_folders_wins() {
    let tmp = TempDir::new("ortlib-venv");
    tmp.touch(VENV_LIB);
    let inner = tmp.touch(&format!("a/{VENV_LIB}"));
    std::fs::create_dir_all(tmp.path().join("a/b/c")).unwrap();
    let search = LibrarySearch {
        env_value: Some(OsString::new()), // set but empty: unset
        start_dirs: vec![tmp.path().join("a/b/c"), tmp.path().to_path_buf()],
        pythons: vec![],
    };
    let found = search.find().unwrap();
    assert_eq!(found.source, LibrarySource::ProjectVenv);
    assert_eq!(found.path, inner.canonicalize().unwrap());
    // A .venv without onnxruntime is passed over for the next start folder.
    let tmp2 = TempDir::new("ortlib-venv2");
    std::fs::create_dir_all(tmp2.path().join(".venv/lib/python3.11/site-packages")).unwrap();
    let search = LibrarySearch {
        env_value: None,
        start_dirs: vec![tmp2.path().to_path_buf(), tmp.path().to_path_buf()],
        pythons: vec![],
    };
    assert_eq!(
        search.find().unwrap().path,
        tmp.path().join(VENV_LIB).canonicalize().unwrap()
    );
}

#[test]
fn python_package_is_the_last_resort() {
    let python = venv_python().map_or_else(|| "python3".into(), OsString::from);
    let tmp = TempDir::new("ortlib-python");
    let search = LibrarySearch {
        env_value: None,
        start_dirs: vec![tmp.path().to_path_buf()],
        pythons: vec!["/nonexistent/python3".into(), python.clone()],
    };
    let found = search
        .find()
        .unwrap_or_else(|e| panic!("{python:?} has no onnxruntime package: {e}"));
    assert_eq!(found.source, LibrarySource::PythonPackage);
    let name = found
        .path
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    assert!(name.starts_with("libonnxruntime.so"), "{name}");
    assert!(found.path.parent().unwrap().ends_with("onnxruntime/capi"));
}

#[test]
fn nothing_found_lists_the_search_and_says_how_to_install() {
    let tmp = TempDir::new("ortlib-none");
    let search = LibrarySearch {
        env_value: None,
        start_dirs: vec![tmp.path().to_path_buf()],
        pythons: vec!["/nonexistent/python3".into()],
    };
    let err = search.find().unwrap_err();
    let LibraryError::NotFound { searched } = &err else {
        panic!("{err:?}");
    };
    assert!(searched.iter().any(|s| s.contains("ORT_DYLIB_PATH")));
    assert!(
        searched
            .iter()
            .any(|s| s.contains("/nonexistent/python3: cannot run"))
    );
    assert_install_message(&err.to_string());
}

#[test]
fn the_process_finds_and_loads_the_real_library() {
    let found = LibrarySearch::from_process()
        .find()
        .unwrap_or_else(|e| panic!("{e}"));
    let loaded = runtime().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(loaded.library, found);
    // Thread-safe and once: every thread sees the same environment.
    let handles: Vec<_> = (0..4)
        .map(|_| std::thread::spawn(|| std::ptr::from_ref(runtime().unwrap()) as usize))
        .collect();
    let first = std::ptr::from_ref(loaded) as usize;
    for h in handles {
        assert_eq!(h.join().unwrap(), first);
    }
}

/// Run by `a_bogus_env_var_fails_a_real_process` in a child process whose
/// ORT_DYLIB_PATH is bogus; meaningless on its own.
#[test]
#[ignore = "run in a child process by a_bogus_env_var_fails_a_real_process"]
fn child_with_bogus_env_var() {
    let bogus = std::env::var("ORT_DYLIB_PATH").unwrap();
    let err = runtime().unwrap_err();
    assert!(matches!(err, LibraryError::EnvVarInvalid { .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains(&bogus), "{text}");
    assert_install_message(&text);
    // Loading a network reports the same, as a library error.
    let path = fixtures().join("conv1x1.onnx");
    let err =
        Network::from_file(&path, contract("conv1x1"), &NetworkOptions::default()).unwrap_err();
    assert!(matches!(err, ModelError::Library(_)), "{err:?}");
    assert_install_message(&err.to_string());
}

#[test]
fn a_bogus_env_var_fails_a_real_process() {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "model_ortlib::child_with_bogus_env_var",
            "--test-threads=1",
        ])
        .env(
            "ORT_DYLIB_PATH",
            "/nonexistent/gucr/libonnxruntime.so.1.32.0",
        )
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
