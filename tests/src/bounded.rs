//! A program run to its end within a time limit. A test that waits on a program that hangs would
//! hold the whole suite (and CI) until something outside kills it; past its limit a program run
//! through [`Bounded`] is stopped (SIGTERM, which `launch` answers by taking its run down, then
//! SIGKILL) and the test fails naming the command.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::Read;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How long any one program of the integration tests may take: far beyond the longest (a
/// bench of a few N, about a minute), far below CI's limit.
pub const LIMIT: Duration = Duration::from_secs(600);

/// How long a program has after SIGTERM before SIGKILL.
const GRACE: Duration = Duration::from_secs(10);

/// [`Command::output`] within a time limit.
pub trait Bounded {
    /// Runs the command to its end as `output` does (standard input closed, standard output
    /// and error captured), Err if it cannot start; panics, naming the command and showing its
    /// standard error, if it ran past `limit`.
    fn try_output_within(&mut self, limit: Duration) -> std::io::Result<Output>;

    /// [`Bounded::try_output_within`], panicking if the command cannot start.
    fn output_within(&mut self, limit: Duration) -> Output;

    /// [`Bounded::output_within`] [`LIMIT`].
    fn bounded_output(&mut self) -> Output {
        self.output_within(LIMIT)
    }
}

impl Bounded for Command {
    fn try_output_within(&mut self, limit: Duration) -> std::io::Result<Output> {
        let what = format!("{self:?}");
        let child = self
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        Ok(wait_within(child, &what, limit))
    }

    fn output_within(&mut self, limit: Duration) -> Output {
        let what = format!("{self:?}");
        self.try_output_within(limit)
            .unwrap_or_else(|e| panic!("{what} does not start: {e}"))
    }
}

/// Waits for `child` (`what` names it) to end within `limit`, as [`Bounded::output_within`]
/// does, for a child whose standard streams its test set itself: what it writes to a pipe
/// taken here is in the output, anything else is empty there.
pub fn wait_within(mut child: Child, what: &str, limit: Duration) -> Output {
    let stdout = child.stdout.take().map(Captured::of);
    let stderr = child.stderr.take().map(Captured::of);
    let pid = Pid::from_raw(child.id() as i32);
    let (ended, watch) = mpsc::channel::<()>();
    // The watchdog sleeps on the channel: it wakes when the program has been waited for, or
    // at the limit.
    let watchdog = std::thread::spawn(move || {
        if watch.recv_timeout(limit) != Err(RecvTimeoutError::Timeout) {
            return false;
        }
        let _ = kill(pid, Signal::SIGTERM);
        if watch.recv_timeout(GRACE) == Err(RecvTimeoutError::Timeout) {
            let _ = kill(pid, Signal::SIGKILL);
        }
        true
    });
    let status = child
        .wait()
        .unwrap_or_else(|e| panic!("waiting for {what}: {e}"));
    let _ = ended.send(());
    // A stopped program's own children may still hold its pipes: what it wrote so far is
    // shown without waiting for them.
    assert!(
        !watchdog.join().expect("the watchdog"),
        "{what} ran past {limit:?} and was stopped; its standard error:\n{}",
        String::from_utf8_lossy(&stderr.as_ref().map(Captured::so_far).unwrap_or_default())
    );
    Output {
        status,
        stdout: stdout.map(Captured::all).unwrap_or_default(),
        stderr: stderr.map(Captured::all).unwrap_or_default(),
    }
}

/// What a program writes to one pipe, read by a thread of its own as it comes.
struct Captured {
    bytes: Arc<Mutex<Vec<u8>>>,
    reader: std::thread::JoinHandle<()>,
}

impl Captured {
    fn of(mut pipe: impl Read + Send + 'static) -> Self {
        let bytes = Arc::new(Mutex::new(Vec::new()));
        let into = Arc::clone(&bytes);
        let reader = std::thread::spawn(move || {
            let mut chunk = [0u8; 8192];
            while let Ok(n @ 1..) = pipe.read(&mut chunk) {
                into.lock()
                    .expect("the capture")
                    .extend_from_slice(&chunk[..n]);
            }
        });
        Self { bytes, reader }
    }

    fn so_far(&self) -> Vec<u8> {
        self.bytes.lock().expect("the capture").clone()
    }

    /// Everything, once the pipe's last writer has closed it.
    fn all(self) -> Vec<u8> {
        self.reader.join().expect("the reader");
        Arc::into_inner(self.bytes)
            .expect("the reader is done")
            .into_inner()
            .expect("the capture")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_program_within_its_limit_gives_its_output() {
        let o = Command::new("sh")
            .args(["-c", "echo out; echo err >&2; exit 3"])
            .output_within(Duration::from_secs(30));
        assert_eq!(o.status.code(), Some(3));
        assert_eq!(o.stdout, b"out\n");
        assert_eq!(o.stderr, b"err\n");
    }

    #[test]
    fn a_program_past_its_limit_is_stopped_and_named() {
        let started = Instant::now();
        let failed = std::panic::catch_unwind(|| {
            Command::new("sh")
                .args(["-c", "echo waiting >&2; exec sleep 300"])
                .output_within(Duration::from_millis(300))
        });
        let message = *failed.unwrap_err().downcast::<String>().unwrap();
        assert!(message.contains("exec sleep 300"), "{message}");
        assert!(message.contains("ran past 300ms"), "{message}");
        assert!(message.ends_with("waiting\n"), "{message}");
        assert!(started.elapsed() < Duration::from_secs(60));
    }
}
