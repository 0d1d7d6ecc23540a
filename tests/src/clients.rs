//! Clients we did not write, set up for the tests: a Python virtual environment with packages
//! from PyPI, and the Node.js packages of `tests/js` (Foxglove's WebSocket protocol client and
//! published schemas). A test that needs one and cannot set it up fails, saying why: it never
//! passes without having run.

use crate::bounded::Bounded;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// One set-up at a time within a test binary (two tests must not install into one place).
static SETTING_UP: Mutex<()> = Mutex::new(());

/// `target/tmp`, kept between runs (the test executables run from `target/<profile>/deps`).
fn target_tmp() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let target = exe
        .ancestors()
        .nth(3)
        .expect("target/<profile>/deps/<test>");
    let tmp = target.join("tmp");
    let _ = std::fs::create_dir_all(&tmp);
    tmp
}

/// The Python of a virtual environment `name` (kept under the target directory between runs)
/// with `packages` installed from PyPI.
pub fn python(name: &str, packages: &[&str]) -> PathBuf {
    let _one = SETTING_UP.lock().unwrap_or_else(|e| e.into_inner());
    let venv = target_tmp().join(format!("pyvenv-{name}"));
    let python = venv.join("bin/python");
    if !python.exists() {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .try_output_within(crate::bounded::LIMIT);
        assert!(
            made.is_ok_and(|o| o.status.success()),
            "cannot run here: python3 -m venv is not available"
        );
    }
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .args(packages)
        .bounded_output();
    assert!(
        pip.status.success(),
        "cannot run here: PyPI could not be reached to install {packages:?}: {}",
        String::from_utf8_lossy(&pip.stderr)
            .lines()
            .last()
            .unwrap_or_default()
    );
    python
}

/// `tests/js`, with its packages installed (`npm ci`, from its package-lock.json).
pub fn node_packages() -> PathBuf {
    let _one = SETTING_UP.lock().unwrap_or_else(|e| e.into_inner());
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("js");
    let installed = dir.join("node_modules/.package-lock.json");
    let lock = dir.join("package-lock.json");
    let fresh = |p: &Path| p.metadata().and_then(|m| m.modified()).ok();
    if fresh(&installed).is_none() || fresh(&installed) < fresh(&lock) {
        let npm = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--loglevel", "error"])
            .current_dir(&dir)
            .try_output_within(crate::bounded::LIMIT);
        let npm = npm.unwrap_or_else(|e| panic!("cannot run here: npm is not available: {e}"));
        assert!(
            npm.status.success(),
            "cannot run here: npm ci in {} failed: {}",
            dir.display(),
            String::from_utf8_lossy(&npm.stderr)
        );
    }
    dir
}
