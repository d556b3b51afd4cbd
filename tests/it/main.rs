//! Whole-system tests of the `dataflow` binary: graphs run as real processes.

mod bad_specs;
mod pipeline;
mod runs;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Graph runs take turns (every test that starts `dataflow run` holds this): each run cleans up
/// the shared memory of dead processes, so a run in parallel would erase the evidence the
/// stale-cleanup test looks for, and the machine has 2 cores anyway.
static RUN_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    RUN_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn graph(name: &str) -> PathBuf {
    repo().join("tests/graphs").join(name)
}

pub fn dataflow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dataflow"))
}

pub fn run(args: &[&str]) -> Output {
    dataflow().args(args).current_dir(repo()).output().expect("run dataflow")
}

pub fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

pub fn venv_python() -> PathBuf {
    let p = repo().join(".venv/bin/python");
    assert!(p.exists(), "{} is missing: run `bash scripts/setup-python.sh` (the test script does)", p.display());
    p
}

pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dataflow-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Reads a recording with the official Python `mcap` package; returns its JSON summary.
pub fn check_mcap(path: &Path, expect: serde_json::Value) -> serde_json::Value {
    let o = Command::new(venv_python())
        .arg(repo().join("tests/python/check_mcap.py"))
        .arg(path)
        .arg(expect.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "python mcap check failed: {}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}
