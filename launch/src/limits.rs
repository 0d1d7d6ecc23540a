//! What a run needs of the machine, checked before anything is spawned: file descriptors,
//! processes, /dev/shm, memory, and room for the results. Each shortfall names its limit.

use std::path::{Path, PathBuf};

/// The world's file descriptors: about two per robot (its ports' connections) plus a base.
/// Measured: 127 at N = 16 and 215 at N = 64.
pub fn world_fds(robots: usize) -> u64 {
    2 * robots as u64 + 128
}

/// /dev/shm of one mode: measured 448 kB at N = 16 and 1656 kB at N = 64; twice that, for margin.
pub fn shm_bytes(robots: usize) -> u64 {
    2 * (25 * 1024 * robots as u64 + 64 * 1024)
}

/// Resident memory of one agent process: measured 9.2 MB (2.5 MB proportional).
pub const AGENT_BYTES: u64 = 10 << 20;

/// What the outputs of one mode take: run.log holds about 96 bytes per robot and tick.
pub fn output_bytes(robots: usize, ticks: u64) -> u64 {
    96 * robots as u64 * ticks + (16 << 20)
}

/// A limit a run would exceed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LimitError {
    #[error(
        "robots = {robots} needs about {need} open files in the world process, but the limit is {limit} (raise it with `ulimit -n {need}`)"
    )]
    Files {
        robots: usize,
        need: u64,
        limit: u64,
    },
    #[error(
        "robots = {robots} in {modes} mode(s) needs {need} processes, but the limit on processes is {limit} (`ulimit -u`)"
    )]
    Processes {
        robots: usize,
        modes: usize,
        need: u64,
        limit: u64,
    },
    #[error(
        "robots = {robots} in {modes} mode(s) needs about {need_mib} MiB of /dev/shm, but {free_mib} MiB are free"
    )]
    SharedMemory {
        robots: usize,
        modes: usize,
        need_mib: u64,
        free_mib: u64,
    },
    #[error(
        "robots = {robots} in {modes} mode(s) needs about {need_mib} MiB of memory for its agent processes, but {free_mib} MiB are available"
    )]
    Memory {
        robots: usize,
        modes: usize,
        need_mib: u64,
        free_mib: u64,
    },
    #[error("output directory {dir}: {reason}")]
    Output { dir: String, reason: String },
    #[error(
        "output directory {dir} has {free_mib} MiB free, but the results need about {need_mib} MiB (shorten duration, or choose another --out)"
    )]
    OutputSpace {
        dir: String,
        need_mib: u64,
        free_mib: u64,
    },
}

/// What the machine offers; read with [`Machine::read`], or given in tests.
#[derive(Debug, Clone, Copy)]
pub struct Machine {
    pub files: u64,
    pub processes: u64,
    pub shm_free: u64,
    pub memory_available: u64,
}

impl Machine {
    /// This machine's soft limits, free /dev/shm and available memory (unknown ones unlimited).
    pub fn read() -> Self {
        use nix::sys::resource::{Resource, getrlimit};
        let soft = |r| getrlimit(r).map_or(u64::MAX, |(s, _)| s);
        let shm_free = nix::sys::statvfs::statvfs("/dev/shm")
            .map_or(u64::MAX, |s| s.blocks_available() * s.fragment_size());
        let memory_available = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|m| {
                let line = m.lines().find(|l| l.starts_with("MemAvailable:"))?;
                let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
                Some(kb * 1024)
            })
            .unwrap_or(u64::MAX);
        Self {
            files: soft(Resource::RLIMIT_NOFILE),
            processes: soft(Resource::RLIMIT_NPROC),
            shm_free,
            memory_available,
        }
    }

    /// Whether `modes` concurrent modes of `robots` robots fit this machine.
    pub fn check(&self, robots: usize, modes: usize) -> Result<(), LimitError> {
        let mib = |b: u64| b >> 20;
        let need = world_fds(robots);
        if need > self.files {
            return Err(LimitError::Files {
                robots,
                need,
                limit: self.files,
            });
        }
        let need = (modes * (robots + 1)) as u64;
        if need > self.processes {
            return Err(LimitError::Processes {
                robots,
                modes,
                need,
                limit: self.processes,
            });
        }
        let need = modes as u64 * shm_bytes(robots);
        if need > self.shm_free {
            return Err(LimitError::SharedMemory {
                robots,
                modes,
                need_mib: mib(need),
                free_mib: mib(self.shm_free),
            });
        }
        let need = (modes * robots) as u64 * AGENT_BYTES;
        if need > self.memory_available {
            return Err(LimitError::Memory {
                robots,
                modes,
                need_mib: mib(need),
                free_mib: mib(self.memory_available),
            });
        }
        Ok(())
    }
}

/// An output directory as [`check_output`] found or made it.
#[derive(Debug)]
#[must_use = "a command that fails should remove the directories it made and left empty"]
pub struct Output {
    /// The directories this command made, the output directory first, up to the first
    /// ancestor that existed before.
    made: Vec<PathBuf>,
}

impl Output {
    fn before_making(dir: &Path) -> Self {
        let made = dir
            .ancestors()
            .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
            .map(Path::to_path_buf)
            .collect();
        Self { made }
    }

    /// Removes the directories this command made where nothing was written into them, so that
    /// a command that fails before it writes leaves no empty directory behind.
    pub fn remove_if_unused(&self) {
        for dir in &self.made {
            // Only an empty directory is removed: whatever was written stays, and so do the
            // directories above it.
            if std::fs::remove_dir(dir).is_err() {
                return;
            }
        }
    }
}

/// The output directory exists (created if needed), is writable, and has room for the results.
pub fn check_output(
    dir: &Path,
    robots: usize,
    ticks: u64,
    modes: usize,
) -> Result<Output, LimitError> {
    let fail = |reason: String| LimitError::Output {
        dir: dir.display().to_string(),
        reason,
    };
    let output = Output::before_making(dir);
    std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot be created: {e}")))?;
    let checked = (|| {
        let probe = dir.join(".write-test");
        std::fs::write(&probe, b"").map_err(|e| fail(format!("is not writable: {e}")))?;
        let _ = std::fs::remove_file(&probe);
        let free = nix::sys::statvfs::statvfs(dir)
            .map_or(u64::MAX, |s| s.blocks_available() * s.fragment_size());
        space(dir, modes as u64 * output_bytes(robots, ticks), free)
    })();
    match checked {
        Ok(()) => Ok(output),
        Err(e) => {
            output.remove_if_unused();
            Err(e)
        }
    }
}

fn space(dir: &Path, need: u64, free: u64) -> Result<(), LimitError> {
    if need > free {
        return Err(LimitError::OutputSpace {
            dir: dir.display().to_string(),
            need_mib: need >> 20,
            free_mib: free >> 20,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROOMY: Machine = Machine {
        files: 1 << 20,
        processes: 1 << 20,
        shm_free: 1 << 40,
        memory_available: 1 << 40,
    };

    #[test]
    fn each_shortfall_names_its_limit() {
        assert_eq!(ROOMY.check(1024, 3), Ok(()));
        let m = Machine {
            files: 1024,
            ..ROOMY
        };
        let e = m.check(1024, 1).unwrap_err();
        assert!(e.to_string().contains("ulimit -n 2176"), "{e}");
        let m = Machine {
            processes: 100,
            ..ROOMY
        };
        assert!(matches!(
            m.check(64, 3),
            Err(LimitError::Processes { need: 195, .. })
        ));
        let m = Machine {
            shm_free: 1 << 20,
            ..ROOMY
        };
        assert!(m.check(64, 1).unwrap_err().to_string().contains("/dev/shm"));
        let m = Machine {
            memory_available: 100 << 20,
            ..ROOMY
        };
        assert!(m.check(64, 1).unwrap_err().to_string().contains("memory"));
    }

    #[test]
    fn a_full_disk_is_reported_before_the_run() {
        let e = space(Path::new("/out"), output_bytes(64, 30_000), 50 << 20).unwrap_err();
        assert!(e.to_string().contains("/out has 50 MiB free"), "{e}");
        assert!(space(Path::new("/out"), output_bytes(64, 30_000), 1 << 40).is_ok());
    }

    #[test]
    fn a_failed_command_removes_the_directories_it_made_while_empty() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("runs/a");
        let output = check_output(&out, 2, 10, 1).unwrap();
        assert!(out.is_dir());
        output.remove_if_unused();
        assert!(!root.path().join("runs").exists(), "runs/ was made for it");

        // What was written stays, and with it the directories above.
        let output = check_output(&out, 2, 10, 1).unwrap();
        std::fs::write(out.join("worker.log"), "").unwrap();
        output.remove_if_unused();
        assert!(out.join("worker.log").exists());

        // A directory that was there before is left as it was.
        let empty = root.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        check_output(&empty, 2, 10, 1).unwrap().remove_if_unused();
        assert!(empty.is_dir());
        // Made under one that was there: only the new one goes.
        let under = empty.join("new");
        check_output(&under, 2, 10, 1).unwrap().remove_if_unused();
        assert!(!under.exists() && empty.is_dir());
    }
}
