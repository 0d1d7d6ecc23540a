//! The build id of the agent, and of the world (whose manifest names this script): a hash of
//! every source the crate's behaviour depends on (the crate, the protocol crate, the manifests
//! and the lock file). `launch` compares the id of an `agent` or `world` executable with the one
//! compiled into itself before it runs robots or the world with it, so a stale executable is
//! never used.

use std::hash::{DefaultHasher, Hasher};
use std::path::{Path, PathBuf};

fn main() {
    let here = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let root = here
        .parent()
        .expect("the crate sits in the workspace")
        .to_path_buf();
    let inputs = [
        here.join("src"),
        here.join("Cargo.toml"),
        root.join("protocol/src"),
        root.join("protocol/Cargo.toml"),
        root.join("Cargo.toml"),
        root.join("Cargo.lock"),
    ];
    let mut files = Vec::new();
    for input in &inputs {
        println!("cargo::rerun-if-changed={}", input.display());
        collect(input, &mut files);
    }
    files.sort();
    let mut hash = DefaultHasher::new();
    for file in &files {
        let name = file.strip_prefix(&root).unwrap_or(file);
        hash.write(name.to_string_lossy().as_bytes());
        hash.write(&std::fs::read(file).unwrap_or_default());
    }
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("set by cargo"));
    std::fs::write(
        out.join("build_id.rs"),
        format!(
            "/// The hash of the sources this executable was built from.\npub const BUILD_ID: u64 = 0x{:016x};\n",
            hash.finish()
        ),
    )
    .expect("OUT_DIR is writable");
}

/// Every file at or under `path`.
fn collect(path: &Path, files: &mut Vec<PathBuf>) {
    match std::fs::read_dir(path) {
        Ok(entries) => {
            for entry in entries.flatten() {
                collect(&entry.path(), files);
            }
        }
        Err(_) if path.is_file() => files.push(path.to_path_buf()),
        Err(_) => {}
    }
}
