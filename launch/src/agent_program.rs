//! Which program runs a robot. The workspace's `agent` executable, when it was built from the
//! same sources, is preferred to `launch agent`: it is a quarter of the size, so an agent's tick
//! touches fewer code pages (with a thousand processes taking turns on two cores, nothing of one
//! agent is still cached when its next tick comes). Of the agents, the `robot` profile's build
//! (`cargo build --profile robot -p agent`: one program of fat LTO and one codegen unit) comes
//! first, then the one beside `launch`. Any doubt (no such file, it does not answer, another
//! build id) falls back to the next, and last to `launch agent`, which is always the code this
//! `launch` was built with; an `agent` of another build is named in a warning.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The program and leading argument that run one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentProgram {
    exe: PathBuf,
    /// Whether the program is `launch` itself, which needs the `agent` subcommand.
    subcommand: bool,
    /// Whether the program is the `robot` profile's build of the agent.
    robot_build: bool,
}

impl AgentProgram {
    /// The first of the `robot` profile's `agent` and the `agent` beside `launch_exe` whose
    /// build id is this build's, else `launch_exe agent`.
    pub fn find(launch_exe: &Path) -> Self {
        let candidates = [
            robot_build(launch_exe).map(|exe| (exe, true)),
            Some((launch_exe.with_file_name("agent"), false)),
        ];
        let mut stale: Option<(PathBuf, u64)> = None;
        for (exe, robot_build) in candidates.into_iter().flatten() {
            match build_id_of(&exe) {
                Some(id) if id == agent::BUILD_ID => {
                    tracing::debug!(exe = %exe.display(), "robots run the agent executable");
                    if let Some((stale, id)) = stale {
                        another_build(&stale, id, &exe);
                    }
                    return Self {
                        exe,
                        subcommand: false,
                        robot_build,
                    };
                }
                Some(id) => stale = stale.or(Some((exe, id))),
                None => {}
            }
        }
        let program = Self::launch(launch_exe);
        if let Some((stale, id)) = stale {
            another_build(&stale, id, launch_exe);
        }
        program
    }

    /// Whether this is the `robot` profile's build of the agent.
    pub fn is_robot_build(&self) -> bool {
        self.robot_build
    }

    /// `launch_exe agent`.
    pub fn launch(launch_exe: &Path) -> Self {
        Self {
            exe: launch_exe.to_path_buf(),
            subcommand: true,
            robot_build: false,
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

/// The profile (Cargo.toml) that builds the agent as one program of fat LTO: about 12 % less
/// CPU per agent-tick at N = 1,024 than the release build (docs/performance.md).
pub const ROBOT: &str = "robot";

/// Where `cargo build --profile robot -p agent` puts the agent for a `launch_exe` of the same
/// target directory: `<target>/robot/agent` beside `<target>/<profile>/launch`.
fn robot_build(launch_exe: &Path) -> Option<PathBuf> {
    Some(launch_exe.parent()?.parent()?.join(ROBOT).join("agent"))
}

/// An `agent` of another build was found (it was not rebuilt with the sources, as `cargo build
/// -p launch` leaves it): robots run as `chosen`, which is correct but may be slower, so the user
/// is told, once per process.
fn another_build(stale: &Path, id: u64, chosen: &Path) {
    static TOLD: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    if TOLD.swap(true, std::sync::atomic::Ordering::Relaxed) {
        return;
    }
    tracing::warn!(
        exe = %stale.display(),
        theirs = format_args!("{id:016x}"),
        ours = format_args!("{:016x}", agent::BUILD_ID),
        robots = %chosen.display(),
        "the agent executable is of another build: robots run as the other program, correct \
         but whose ticks may cost more; `cargo build --profile robot -p agent` rebuilds the \
         fastest"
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

    /// A stand-in program at `path` that runs `script`.
    fn stand_in(path: &Path, script: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }

    /// A stand-in `launch` in `<fresh target dir>/release`, and a stand-in `agent` beside it.
    fn sibling(script: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let launch = dir.path().join("release").join("launch");
        stand_in(&launch, "");
        stand_in(&launch.with_file_name("agent"), script);
        (dir, launch)
    }

    fn this_build() -> String {
        format!("echo {:016x}", agent::BUILD_ID)
    }

    #[test]
    fn an_agent_of_this_build_is_chosen() {
        let (_dir, launch) = sibling(&this_build());
        let p = AgentProgram::find(&launch);
        assert_eq!(p.exe(), launch.with_file_name("agent"));
        assert_eq!(p.command().get_args().count(), 0);
        assert!(!p.is_robot_build());
    }

    #[test]
    fn the_robot_build_comes_first() {
        let (dir, launch) = sibling(&this_build());
        let robot = dir.path().join(ROBOT).join("agent");
        stand_in(&robot, &this_build());
        let p = AgentProgram::find(&launch);
        assert_eq!(p.exe(), robot);
        assert!(p.is_robot_build());
        assert_eq!(p.command().get_args().count(), 0);
    }

    #[test]
    fn a_robot_build_of_another_build_is_passed_over() {
        let (dir, launch) = sibling(&this_build());
        let robot = dir.path().join(ROBOT).join("agent");
        stand_in(&robot, &format!("echo {:016x}", agent::BUILD_ID ^ 1));
        let p = AgentProgram::find(&launch);
        assert_eq!(p.exe(), launch.with_file_name("agent"));
        assert!(!p.is_robot_build());
        std::fs::remove_file(launch.with_file_name("agent")).unwrap();
        assert_eq!(AgentProgram::find(&launch), AgentProgram::launch(&launch));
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
        let launch = dir.path().join("release").join("launch");
        assert_eq!(AgentProgram::find(&launch), AgentProgram::launch(&launch));
    }
}
