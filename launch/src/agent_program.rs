//! Which program runs a robot. The workspace's `agent` executable, when it sits beside `launch`
//! and was built from the same sources, is preferred to `launch agent`: it is a quarter of the
//! size, so an agent's tick touches fewer code pages (with a thousand processes taking turns on
//! two cores, nothing of one agent is still cached when its next tick comes). Any doubt (no
//! such file, it does not answer, another build id) falls back to `launch agent`, which is
//! always the code this `launch` was built with; an `agent` of another build is named in a
//! warning, since its fallback is correct but slower.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The program and leading argument that run one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentProgram {
    exe: PathBuf,
    /// Whether the program is `launch` itself, which needs the `agent` subcommand.
    subcommand: bool,
}

impl AgentProgram {
    /// The `agent` executable beside `launch_exe` if its build id is this build's, else
    /// `launch_exe agent`.
    pub fn find(launch_exe: &Path) -> Self {
        let sibling = launch_exe.with_file_name("agent");
        match build_id_of(&sibling) {
            Some(id) if id == agent::BUILD_ID => {
                tracing::debug!(exe = %sibling.display(), "robots run the agent executable");
                Self {
                    exe: sibling,
                    subcommand: false,
                }
            }
            other => {
                if let Some(id) = other {
                    another_build(&sibling, id);
                }
                Self::launch(launch_exe)
            }
        }
    }

    /// `launch_exe agent`.
    pub fn launch(launch_exe: &Path) -> Self {
        Self {
            exe: launch_exe.to_path_buf(),
            subcommand: true,
        }
    }

    /// The program that runs robots.
    pub fn exe(&self) -> &Path {
        &self.exe
    }

    /// A command that runs one robot once given the agent's arguments.
    pub fn command(&self) -> Command {
        let mut c = Command::new(&self.exe);
        if self.subcommand {
            c.arg("agent");
        }
        lean(&mut c);
        c
    }

    /// The command that runs robot `robot` of run `run` (the run of one mode), its output
    /// discarded and its standard input closed.
    pub fn robot(
        &self,
        run: &protocol::shm::RunId,
        mode: protocol::Mode,
        robot: usize,
        scenario: &Path,
    ) -> Command {
        let mut c = self.command();
        c.args(["--run-id", run.as_str(), "--mode", mode.as_str()])
            .args(["--robot", &robot.to_string()])
            .arg("--scenario")
            .arg(scenario)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null());
        c
    }
}

/// An `agent` of another build sits beside `launch` (one of the two was rebuilt alone, as
/// `cargo build -p launch` does): robots run as `launch agent`, which is correct but slower,
/// so the user is told, once per process.
fn another_build(sibling: &Path, id: u64) {
    static TOLD: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    if TOLD.swap(true, std::sync::atomic::Ordering::Relaxed) {
        return;
    }
    tracing::warn!(
        exe = %sibling.display(),
        theirs = format_args!("{id:016x}"),
        ours = format_args!("{:016x}", agent::BUILD_ID),
        "the agent executable is of another build: robots run as `launch agent`, a larger \
         program whose ticks cost more; `cargo build --release --workspace` rebuilds both"
    );
}

/// The tunable that keeps glibc from registering restartable sequences (rseq).
const NO_RSEQ: &str = "glibc.pthread.rseq=0";

/// Starts `c` without restartable sequences. With rseq, the kernel writes the thread's rseq
/// area on every return to user space after a switch: for a process that sleeps and wakes each
/// tick among a thousand, one more cold page per tick (3 % of the machine at N = 1,024). Nothing
/// here uses rseq; glibc's `sched_getcpu` falls back to the vDSO. Tunables already set are kept.
pub fn lean(c: &mut Command) {
    let tunables = match std::env::var("GLIBC_TUNABLES") {
        Ok(t) if t.contains("glibc.pthread.rseq") => t,
        Ok(t) if !t.is_empty() => format!("{t}:{NO_RSEQ}"),
        _ => NO_RSEQ.to_string(),
    };
    c.env("GLIBC_TUNABLES", tunables);
}

/// What `exe --build-id` prints, if it runs and prints a build id.
fn build_id_of(exe: &Path) -> Option<u64> {
    if !exe.is_file() {
        return None;
    }
    // An executable just written can be busy for a moment (ETXTBSY) while another thread's
    // child still holds the writer's descriptor between its fork and its exec: try again.
    let mut tries = 0;
    let out = loop {
        match Command::new(exe)
            .arg("--build-id")
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output()
        {
            Err(e) if e.raw_os_error() == Some(nix::libc::ETXTBSY) && tries < 20 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            other => break other.ok()?,
        }
    };
    if !out.status.success() {
        return None;
    }
    u64::from_str_radix(std::str::from_utf8(&out.stdout).ok()?.trim(), 16).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_robot_starts_without_restartable_sequences() {
        let c = AgentProgram::launch(Path::new("/bin/true")).command();
        let tunables = c
            .get_envs()
            .find(|(k, _)| *k == "GLIBC_TUNABLES")
            .and_then(|(_, v)| v)
            .map(|v| v.to_string_lossy().into_owned());
        let tunables = tunables.expect("GLIBC_TUNABLES is set");
        assert!(tunables.split(':').any(|t| t == NO_RSEQ), "{tunables}");
    }

    /// A stand-in `agent` beside a stand-in `launch` in a fresh directory.
    fn sibling(script: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let launch = dir.path().join("launch");
        std::fs::write(&launch, "").unwrap();
        let agent = dir.path().join("agent");
        std::fs::write(&agent, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(&agent, std::fs::Permissions::from_mode(0o755)).unwrap();
        (dir, launch)
    }

    #[test]
    fn an_agent_of_this_build_is_chosen() {
        let (_dir, launch) = sibling(&format!("echo {:016x}", agent::BUILD_ID));
        let p = AgentProgram::find(&launch);
        assert_eq!(p.exe(), launch.with_file_name("agent"));
        assert_eq!(p.command().get_args().count(), 0);
    }

    #[test]
    fn an_agent_of_another_build_is_not() {
        let (_dir, launch) = sibling(&format!("echo {:016x}", agent::BUILD_ID ^ 1));
        assert_eq!(AgentProgram::find(&launch), AgentProgram::launch(&launch));
        let p = AgentProgram::find(&launch);
        assert_eq!(p.command().get_args().collect::<Vec<_>>(), ["agent"]);
    }

    #[test]
    fn an_agent_that_fails_or_babbles_is_not() {
        for script in ["exit 3", "echo hello", "echo"] {
            let (_dir, launch) = sibling(script);
            assert_eq!(
                AgentProgram::find(&launch),
                AgentProgram::launch(&launch),
                "{script}"
            );
        }
    }

    #[test]
    fn no_agent_beside_launch_means_launch_agent() {
        let dir = tempfile::tempdir().unwrap();
        let launch = dir.path().join("launch");
        assert_eq!(AgentProgram::find(&launch), AgentProgram::launch(&launch));
    }
}
