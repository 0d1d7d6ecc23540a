//! Whether a process on this host still exists, and whether it still runs.

/// Whether process `pid` exists: one `kill(pid, 0)`, so a zombie that is not reaped yet counts.
pub fn exists(pid: u32) -> bool {
    match nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), None) {
        Ok(()) => true,
        Err(e) => e == nix::errno::Errno::EPERM,
    }
}

/// Whether process `pid` runs: it exists and is not a zombie. A process killed under a parent
/// that is gone too stays a zombie until the machine's init reaps it, which some containers'
/// init never does.
pub fn running(pid: u32) -> bool {
    exists(pid) && state(pid).is_none_or(|s| !matches!(s, 'Z' | 'X'))
}

/// The state letter `ps` shows for process `pid` (`R`, `S`, `T`, `Z`, ...), None when it is
/// gone or unreadable.
pub fn state(pid: u32) -> Option<char> {
    // /proc/<pid>/stat: "pid (comm) S ...", the state after the last ')'.
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zombie_exists_but_does_not_run() {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        // Not reaped: once it has exited it is a zombie until `wait`.
        let started = std::time::Instant::now();
        while running(pid) {
            assert!(started.elapsed().as_secs() < 10, "`true` never exited");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(exists(pid), "a zombie still exists");
        assert_eq!(state(pid), Some('Z'));
        child.wait().unwrap();
        assert!(!exists(pid) && !running(pid));
    }

    #[test]
    fn this_process_runs() {
        assert!(running(std::process::id()));
    }
}
