//! Which programs run a robot and the world. The workspace's `agent` and `world` executables,
//! when they were built from the same sources, are preferred to `launch agent` and `launch
//! world`: each is a fraction of `launch`'s size, so a tick touches fewer code pages (with a
//! thousand processes taking turns on two cores, nothing of one is still cached when its next
//! tick comes). Of each, the `robot` profile's build (`cargo build --profile robot -p agent -p
//! world`: one program of fat LTO and one codegen unit) comes first, then the one beside
//! `launch`. Any doubt (no such file, it does not answer, another build id) falls back to the
//! next, and last to `launch`'s own subcommand, which is always the code this `launch` was built
//! with; an executable of another build is named in a warning.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};

/// What a program runs: one robot, or the world of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Agent,
    World,
}

impl Role {
    /// The executable's file name, which is also `launch`'s subcommand that runs the same code.
    pub fn name(self) -> &'static str {
        match self {
            Role::Agent => "agent",
            Role::World => "world",
        }
    }

    /// The build id compiled into this `launch` for the role's crate.
    fn build_id(self) -> u64 {
        match self {
            Role::Agent => agent::BUILD_ID,
            Role::World => world::BUILD_ID,
        }
    }

    /// Whether a warning of an executable of another build was given for this role.
    fn told(self) -> &'static AtomicBool {
        static AGENT: AtomicBool = AtomicBool::new(false);
        static WORLD: AtomicBool = AtomicBool::new(false);
        match self {
            Role::Agent => &AGENT,
            Role::World => &WORLD,
        }
    }
}

/// The program and leading argument that run a robot or the world.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Program {
    role: Role,
    exe: PathBuf,
    /// Whether the program is `launch` itself, which needs the role's subcommand.
    subcommand: bool,
    /// Whether the program is the `robot` profile's build.
    robot_build: bool,
}

impl Program {
    /// The first of the `robot` profile's executable for `role` and the one beside
    /// `launch_exe` whose build id is this build's, else `launch_exe <role>`.
    pub fn find(role: Role, launch_exe: &Path) -> Self {
        let candidates = [
            robot_build(role, launch_exe).map(|exe| (exe, true)),
            Some((launch_exe.with_file_name(role.name()), false)),
        ];
        let mut stale: Option<(PathBuf, u64)> = None;
        for (exe, robot_build) in candidates.into_iter().flatten() {
            match build_id_of(&exe) {
                Some(id) if id == role.build_id() => {
                    tracing::debug!(exe = %exe.display(), role = role.name(), "runs as its executable");
                    if let Some((stale, id)) = stale {
                        another_build(role, &stale, id, &exe);
                    }
                    return Self {
                        role,
                        exe,
                        subcommand: false,
                        robot_build,
                    };
                }
                Some(id) => stale = stale.or(Some((exe, id))),
                None => {}
            }
        }
        let program = Self::launch(role, launch_exe);
        if let Some((stale, id)) = stale {
            another_build(role, &stale, id, launch_exe);
        }
        program
    }

    /// Whether this is the `robot` profile's build.
    pub fn is_robot_build(&self) -> bool {
        self.robot_build
    }

    /// `launch_exe <role>`.
    pub fn launch(role: Role, launch_exe: &Path) -> Self {
        Self {
            role,
            exe: launch_exe.to_path_buf(),
            subcommand: true,
            robot_build: false,
        }
    }

    /// The program that runs the role.
    pub fn exe(&self) -> &Path {
        &self.exe
    }

    /// A command that runs the role once given its arguments.
    pub fn command(&self) -> Command {
        let mut c = Command::new(&self.exe);
        if self.subcommand {
            c.arg(self.role.name());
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

/// The profile (Cargo.toml) that builds the agent and the world as programs of fat LTO: about
/// 12 % less CPU per agent-tick and 15-20 % less per world tick at N = 1,024 than the release
/// build's (docs/performance-log.md).
pub const ROBOT: &str = "robot";

/// Where `cargo build --profile robot -p <role>` puts the executable for a `launch_exe` of the
/// same target directory: `<target>/robot/<role>` beside `<target>/<profile>/launch`.
fn robot_build(role: Role, launch_exe: &Path) -> Option<PathBuf> {
    Some(launch_exe.parent()?.parent()?.join(ROBOT).join(role.name()))
}

/// An executable of another build was found (it was not rebuilt with the sources, as `cargo
/// build -p launch` leaves it): the role runs as `chosen`, which is correct but may be slower,
/// so the user is told, once per process and role.
fn another_build(role: Role, stale: &Path, id: u64, chosen: &Path) {
    if role.told().swap(true, Ordering::Relaxed) {
        return;
    }
    tracing::warn!(
        exe = %stale.display(),
        theirs = format_args!("{id:016x}"),
        ours = format_args!("{:016x}", role.build_id()),
        runs_as = %chosen.display(),
        "the {} executable is of another build: it runs as the other program, correct but \
         whose ticks may cost more; `cargo build --profile robot -p agent -p world` rebuilds \
         the fastest",
        role.name()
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

    const ROLES: [Role; 2] = [Role::Agent, Role::World];

    #[test]
    fn a_program_starts_without_restartable_sequences() {
        for role in ROLES {
            let c = Program::launch(role, Path::new("/bin/true")).command();
            let tunables = c
                .get_envs()
                .find(|(k, _)| *k == "GLIBC_TUNABLES")
                .and_then(|(_, v)| v)
                .map(|v| v.to_string_lossy().into_owned());
            let tunables = tunables.expect("GLIBC_TUNABLES is set");
            assert!(tunables.split(':').any(|t| t == NO_RSEQ), "{tunables}");
        }
    }

    /// A stand-in program at `path` that runs `script`.
    fn stand_in(path: &Path, script: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }

    /// A stand-in `launch` in `<fresh target dir>/release`, and a stand-in for the role's
    /// executable beside it.
    fn sibling(role: Role, script: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let launch = dir.path().join("release").join("launch");
        stand_in(&launch, "");
        stand_in(&launch.with_file_name(role.name()), script);
        (dir, launch)
    }

    fn echo(id: u64) -> String {
        format!("echo {id:016x}")
    }

    #[test]
    fn an_executable_of_this_build_is_chosen() {
        for role in ROLES {
            let (_dir, launch) = sibling(role, &echo(role.build_id()));
            let p = Program::find(role, &launch);
            assert_eq!(p.exe(), launch.with_file_name(role.name()));
            assert_eq!(p.command().get_args().count(), 0);
            assert!(!p.is_robot_build());
        }
    }

    #[test]
    fn the_robot_build_comes_first() {
        for role in ROLES {
            let (dir, launch) = sibling(role, &echo(role.build_id()));
            let robot = dir.path().join(ROBOT).join(role.name());
            stand_in(&robot, &echo(role.build_id()));
            let p = Program::find(role, &launch);
            assert_eq!(p.exe(), robot);
            assert!(p.is_robot_build());
            assert_eq!(p.command().get_args().count(), 0);
        }
    }

    #[test]
    fn a_robot_build_of_another_build_is_passed_over() {
        for role in ROLES {
            let (dir, launch) = sibling(role, &echo(role.build_id()));
            let robot = dir.path().join(ROBOT).join(role.name());
            stand_in(&robot, &echo(role.build_id() ^ 1));
            let p = Program::find(role, &launch);
            assert_eq!(p.exe(), launch.with_file_name(role.name()));
            assert!(!p.is_robot_build());
            std::fs::remove_file(launch.with_file_name(role.name())).unwrap();
            assert_eq!(Program::find(role, &launch), Program::launch(role, &launch));
        }
    }

    #[test]
    fn an_executable_of_another_build_or_role_is_not() {
        for role in ROLES {
            let other = ROLES.into_iter().find(|&r| r != role).unwrap();
            for id in [role.build_id() ^ 1, other.build_id()] {
                let (_dir, launch) = sibling(role, &echo(id));
                let p = Program::find(role, &launch);
                assert_eq!(p, Program::launch(role, &launch));
                assert_eq!(p.command().get_args().collect::<Vec<_>>(), [role.name()]);
            }
        }
    }

    #[test]
    fn an_executable_that_fails_or_babbles_is_not() {
        for role in ROLES {
            for script in ["exit 3", "echo hello", "echo"] {
                let (_dir, launch) = sibling(role, script);
                assert_eq!(
                    Program::find(role, &launch),
                    Program::launch(role, &launch),
                    "{script}"
                );
            }
        }
    }

    #[test]
    fn no_executable_beside_launch_means_launch_itself() {
        let dir = tempfile::tempdir().unwrap();
        let launch = dir.path().join("release").join("launch");
        for role in ROLES {
            assert_eq!(Program::find(role, &launch), Program::launch(role, &launch));
        }
    }
}
