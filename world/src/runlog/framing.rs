//! The frames both recording formats are made of: an 8-byte magic, then
//! `[u32 length][u32 crc32][payload]` (little endian), each payload one bincode 2 value.

use super::RunLogError;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

/// Frames larger than this are taken as corruption rather than allocated.
const MAX_FRAME: u32 = 1 << 30;

pub(super) fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// Writes frames to a new file.
pub(super) struct FrameWriter {
    out: BufWriter<File>,
    buf: Vec<u8>,
}

impl FrameWriter {
    pub(super) fn create(path: &Path, magic: &[u8; 8]) -> std::io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 20, File::create(path)?);
        out.write_all(magic)?;
        Ok(Self {
            out,
            buf: Vec::new(),
        })
    }

    pub(super) fn frame<T: Serialize>(&mut self, value: &T) -> std::io::Result<()> {
        self.buf.clear();
        bincode::serde::encode_into_std_write(value, &mut self.buf, config())
            .map_err(std::io::Error::other)?;
        self.out.write_all(&(self.buf.len() as u32).to_le_bytes())?;
        self.out
            .write_all(&crc32fast::hash(&self.buf).to_le_bytes())?;
        self.out.write_all(&self.buf)
    }

    pub(super) fn finish(mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Reads the frames of a file, checking each one's length and checksum.
pub(super) struct FrameReader {
    pub(super) path: String,
    input: BufReader<File>,
    /// Index of the next frame.
    pub(super) frame: u64,
    offset: u64,
}

impl FrameReader {
    /// Opens `path` and returns its magic.
    pub(super) fn open(path: &Path) -> Result<(Self, [u8; 8]), RunLogError> {
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| RunLogError::Io {
            path: name.clone(),
            source,
        })?;
        let mut input = BufReader::with_capacity(1 << 20, file);
        let mut magic = [0u8; 8];
        // A file too short for the magic is not a recording; one that cannot be read is an error.
        let read = match input.read_exact(&mut magic) {
            Err(e) if e.kind() != std::io::ErrorKind::UnexpectedEof => {
                return Err(RunLogError::Io {
                    path: name,
                    source: e,
                });
            }
            read => read.is_ok(),
        };
        if !read || !magic.starts_with(b"SWPRLOG") {
            return Err(RunLogError::Magic(name));
        }
        let r = Self {
            path: name,
            input,
            frame: 0,
            offset: 8,
        };
        Ok((r, magic))
    }

    /// Reads exactly `buf.len()` bytes; Ok(false) at a clean end of file before the first byte.
    fn read_exact_or_end(&mut self, buf: &mut [u8], at_start: bool) -> Result<bool, RunLogError> {
        let mut got = 0;
        while got < buf.len() {
            match self.input.read(&mut buf[got..]) {
                Ok(0) if got == 0 && at_start => return Ok(false),
                Ok(0) => {
                    return Err(RunLogError::Truncated {
                        path: self.path.clone(),
                        frame: self.frame,
                        offset: self.offset + got as u64,
                    });
                }
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(RunLogError::Io {
                        path: self.path.clone(),
                        source,
                    });
                }
            }
        }
        Ok(true)
    }

    /// A corruption of the frame that starts at `offset`.
    pub(super) fn corrupted(&self, offset: u64, reason: String) -> RunLogError {
        RunLogError::Corrupted {
            path: self.path.clone(),
            frame: self.frame,
            offset,
            reason,
        }
    }

    /// The next frame's value, or None at a clean end of file.
    pub(super) fn next<T: DeserializeOwned>(&mut self) -> Result<Option<T>, RunLogError> {
        let start = self.offset;
        let mut head = [0u8; 8];
        if !self.read_exact_or_end(&mut head, true)? {
            return Ok(None);
        }
        let len = u32::from_le_bytes(head[..4].try_into().expect("4 bytes"));
        let crc = u32::from_le_bytes(head[4..].try_into().expect("4 bytes"));
        if len > MAX_FRAME {
            return Err(self.corrupted(start, format!("length {len} is implausible")));
        }
        self.offset += 8;
        let mut payload = vec![0u8; len as usize];
        self.read_exact_or_end(&mut payload, false)?;
        if crc32fast::hash(&payload) != crc {
            return Err(self.corrupted(start, "checksum mismatch".into()));
        }
        let decoded = bincode::serde::decode_from_slice::<T, _>(&payload, config());
        let (value, _) = decoded.map_err(|e| self.corrupted(start, e.to_string()))?;
        self.offset += len as u64;
        self.frame += 1;
        Ok(Some(value))
    }

    /// Byte offset of the next frame.
    pub(super) fn offset(&self) -> u64 {
        self.offset
    }
}
