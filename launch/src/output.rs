//! A command's standard output, for commands whose output is followed through a pipe (the
//! inspectors): a reader that closed the pipe (`| head`, `| grep -q`) is told apart from every
//! other failure, so that the command can end quietly then and only then.

use std::io::{self, StdoutLock, Write};

/// The reader of standard output has closed it: nothing more of the output is wanted.
#[derive(Debug, thiserror::Error)]
#[error("the reader of standard output left")]
pub struct ReaderLeft;

/// Standard output, locked, whose closed pipe is [`ReaderLeft`].
pub struct Stdout(StdoutLock<'static>);

/// This process's standard output.
pub fn stdout() -> Stdout {
    Stdout(io::stdout().lock())
}

/// A broken pipe as [`ReaderLeft`]; any other error as it is.
fn mark(e: io::Error) -> io::Error {
    if e.kind() == io::ErrorKind::BrokenPipe {
        io::Error::new(io::ErrorKind::BrokenPipe, ReaderLeft)
    } else {
        e
    }
}

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write(buf).map_err(mark)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.0.flush().map_err(mark)
    }
}

/// Whether `e` is standard output's reader having left (and not some other broken pipe).
pub fn reader_left(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<io::Error>()
            .and_then(|io| io.get_ref())
            .is_some_and(|inner| inner.is::<ReaderLeft>())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_standard_outputs_closed_pipe_is_the_reader_leaving() {
        let ours = anyhow::Error::from(mark(io::Error::from(io::ErrorKind::BrokenPipe)));
        assert!(reader_left(&ours));
        let elsewhere = anyhow::Error::from(io::Error::from(io::ErrorKind::BrokenPipe))
            .context("writing to a child");
        assert!(!reader_left(&elsewhere), "another pipe's failure stays one");
        let other = anyhow::Error::from(mark(io::Error::from(io::ErrorKind::StorageFull)));
        assert!(!reader_left(&other));
    }
}
