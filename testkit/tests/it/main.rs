//! Whole-system tests: graphs run as real processes by `dataflow-testkit` (the `dataflow`
//! command line with the test operators), and the release `dataflow` binary's own listing.

mod bad_specs;
mod check_is_run;
mod machines;
mod oracle;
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

/// The repository root (graphs, test graphs, the Python venv).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("testkit/ is inside the repository").to_path_buf()
}

pub fn graph(name: &str) -> PathBuf {
    repo().join("tests/graphs").join(name)
}

/// The command line with the test operators (`dataflow-testkit`).
pub fn dataflow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dataflow-testkit"))
}

/// The product binary, `dataflow`, beside `dataflow-testkit` in the same target folder (the
/// test command builds it first: `cargo build --release --bin dataflow`).
pub fn product_binary() -> PathBuf {
    let p = Path::new(env!("CARGO_BIN_EXE_dataflow-testkit")).with_file_name("dataflow");
    assert!(p.exists(), "{} is missing: build it first (`cargo build --release --bin dataflow`)", p.display());
    p
}

pub fn run(args: &[&str]) -> Output {
    let mut cmd = dataflow();
    cmd.args(args).current_dir(repo());
    output_within(cmd, RUN_LIMIT)
}

/// No graph run of these tests takes more than a minute here; a run that hangs fails its test
/// with what it printed instead of holding CI until its own limit.
pub const RUN_LIMIT: std::time::Duration = std::time::Duration::from_secs(300);

/// `cmd.output()`, but killed (its whole process group; graph nodes die with their
/// supervisor) if it has not ended after `limit`, and then a panic that shows its output.
pub fn output_within(mut cmd: Command, limit: std::time::Duration) -> Output {
    use std::io::Read;
    use std::os::unix::process::CommandExt;
    let mut child = cmd
        .process_group(0)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start dataflow");
    let mut pipes = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let out = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = pipes.0.read_to_end(&mut b);
        b
    });
    let err = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = pipes.1.read_to_end(&mut b);
        b
    });
    let deadline = std::time::Instant::now() + limit;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            // SAFETY: kill(2) on the process group of our own child.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let o = Output { status: child.wait().unwrap(), stdout: out.join().unwrap(), stderr: err.join().unwrap() };
            panic!("{cmd:?} did not end within {limit:?}; killed. It printed:\n{}", text(&o));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    Output { status, stdout: out.join().unwrap(), stderr: err.join().unwrap() }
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

mod product {
    use crate::{product_binary, text};

    /// A release's `dataflow operators` lists the product's operators and no test operator; the
    /// test kit's binary lists both.
    #[test]
    fn the_release_binary_lists_no_test_operator() {
        let product = std::process::Command::new(product_binary()).arg("operators").output().unwrap();
        assert!(product.status.success(), "{}", text(&product));
        let listed = String::from_utf8_lossy(&product.stdout);
        assert!(listed.contains("coarse-to-fine-sampler") && listed.contains("recorded-sensors"), "{listed}");
        assert!(!listed.lines().any(|l| l.starts_with("test-")), "{listed}");
        let kit = crate::run(&["operators"]);
        assert!(String::from_utf8_lossy(&kit.stdout).lines().any(|l| l == "test-source"), "{}", text(&kit));
    }
}
