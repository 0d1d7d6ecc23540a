//! The workspace's one module with `unsafe`: a small file in /dev/shm mapped into every process
//! of a run, holding the words the run's processes wait on. Everything outside this file sees
//! only `&Words`, a struct of atomics.

use rustix::mm::{MapFlags, ProtFlags, mmap, munmap};
use std::fs::File;
use std::ptr::NonNull;
use std::sync::atomic::AtomicU32;

/// One word alone on its cache line: processes writing different words do not share lines.
#[repr(C, align(64))]
#[derive(Debug, Default)]
pub struct Line(pub AtomicU32);

/// The words of a run's bell (see [`super::Bell`]). All zero is the state of a new run.
#[repr(C)]
#[derive(Debug, Default)]
pub struct Words {
    /// [`super::MAGIC`] once any process has opened the file.
    pub magic: Line,
    /// Bumped by the world each time it has published a tick; its readers wait on it.
    pub tick: Line,
    /// Bumped by every uplink published to the world; the world waits on it.
    pub arrivals: Line,
    /// The value of `arrivals` at which the waiting collector is to be woken.
    pub wake_at: Line,
    /// 1 while the collector sleeps on `arrivals`; the arrival that takes it to 0 wakes it.
    pub collecting: Line,
    /// The start of a paused run: 0 not asked, 1 asked, 2 taken by the world.
    pub start: Line,
}

/// Bytes of the file: the words, rounded up to a page.
pub const SIZE: usize = 4096;
const _: () = assert!(size_of::<Words>() <= SIZE);

/// A mapping of a bell file, shared with every other process that maps it.
#[derive(Debug)]
pub struct Mapping {
    words: NonNull<Words>,
    /// Kept open for as long as the mapping lives (not needed by mmap, but it names the file
    /// in `/proc/<pid>/fd` for whoever inspects a stuck process).
    _file: File,
}

// SAFETY: the mapping is only ever reached through `&Words`, whose fields are atomics, which
// may be shared and sent between threads; the pointer stays valid until `drop`.
unsafe impl Send for Mapping {}
// SAFETY: as for Send: shared access goes through atomics only.
unsafe impl Sync for Mapping {}

impl Mapping {
    /// Maps `file`, which must be at least [`SIZE`] bytes long and stay so while mapped (a
    /// shorter file would make the pages past its end raise SIGBUS).
    pub fn new(file: File) -> std::io::Result<Self> {
        let len = file.metadata()?.len();
        if len < SIZE as u64 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("the bell file holds {len} bytes, fewer than {SIZE}"),
            ));
        }
        // SAFETY: a fresh mapping at an address of the kernel's choosing (null hint, no
        // MAP_FIXED), so no existing memory is replaced; the descriptor is open and the file
        // holds at least SIZE bytes, checked above.
        let ptr = unsafe {
            mmap(
                std::ptr::null_mut(),
                SIZE,
                ProtFlags::READ | ProtFlags::WRITE,
                MapFlags::SHARED,
                &file,
                0,
            )
        }?;
        let words = NonNull::new(ptr.cast::<Words>()).ok_or_else(|| {
            std::io::Error::other("mmap returned a null address for the bell file")
        })?;
        Ok(Self { words, _file: file })
    }

    /// The words, shared with every process that maps the same file.
    pub fn words(&self) -> &Words {
        // SAFETY: the mapping is page-aligned (more than Words' 64-byte alignment), SIZE bytes
        // long (at least size_of::<Words>(), asserted above), readable and writable, and lives
        // until `drop`, which cannot run while this borrow of `self` does. Every bit pattern
        // is a valid AtomicU32, so whatever another process wrote is a valid Words, and all
        // access, from this process or any other, is atomic.
        unsafe { self.words.as_ref() }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: the address and length are those of the mapping made in `new`, unmapped
        // only here; no reference into it outlives `self` (`words` borrows `self`).
        let _ = unsafe { munmap(self.words.as_ptr().cast(), SIZE) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering::SeqCst;

    fn file(dir: &tempfile::TempDir, len: u64) -> (std::path::PathBuf, File) {
        let path = dir.path().join("bell");
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .unwrap();
        f.set_len(len).unwrap();
        (path, f)
    }

    fn reopen(path: &std::path::Path) -> File {
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .unwrap()
    }

    #[test]
    fn two_mappings_of_one_file_share_their_words() {
        let dir = tempfile::tempdir().unwrap();
        let (path, f) = file(&dir, SIZE as u64);
        let a = Mapping::new(f).unwrap();
        let b = Mapping::new(reopen(&path)).unwrap();
        assert_eq!(b.words().tick.0.load(SeqCst), 0, "a new file is all zero");
        a.words().tick.0.store(7, SeqCst);
        b.words().arrivals.0.fetch_add(3, SeqCst);
        assert_eq!(b.words().tick.0.load(SeqCst), 7);
        assert_eq!(a.words().arrivals.0.load(SeqCst), 3);
        drop(a);
        // Unmapping one leaves the other's words in place.
        assert_eq!(b.words().tick.0.load(SeqCst), 7);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), SIZE);
        let tick = std::mem::offset_of!(Words, tick);
        assert_eq!(
            &bytes[tick..tick + 4],
            &7u32.to_ne_bytes(),
            "the file holds the words"
        );
    }

    #[test]
    fn a_short_file_is_refused_not_mapped() {
        let dir = tempfile::tempdir().unwrap();
        let (_, f) = file(&dir, 100);
        let e = Mapping::new(f).unwrap_err();
        assert!(e.to_string().contains("100 bytes"), "{e}");
    }

    #[test]
    fn words_sit_on_their_own_cache_lines() {
        assert_eq!(std::mem::offset_of!(Words, tick), 64);
        assert_eq!(std::mem::offset_of!(Words, arrivals), 128);
        assert_eq!(std::mem::offset_of!(Words, start), 320);
    }

    #[test]
    fn a_futex_wake_crosses_mappings() {
        use rustix::thread::futex;
        let dir = tempfile::tempdir().unwrap();
        let (path, f) = file(&dir, SIZE as u64);
        let a = Mapping::new(f).unwrap();
        let b = Mapping::new(reopen(&path)).unwrap();
        std::thread::scope(|s| {
            let waiter = s.spawn(|| {
                let timeout = futex::Timespec {
                    tv_sec: 10,
                    tv_nsec: 0,
                };
                let mut results = Vec::new();
                while b.words().tick.0.load(SeqCst) == 0 {
                    let r =
                        futex::wait(&b.words().tick.0, futex::Flags::empty(), 0, Some(&timeout));
                    results.push(r);
                }
                results
            });
            std::thread::sleep(std::time::Duration::from_millis(50));
            a.words().tick.0.store(1, SeqCst);
            futex::wake(&a.words().tick.0, futex::Flags::empty(), u32::MAX).unwrap();
            let results = waiter.join().unwrap();
            // Woken by the wake through the other mapping (or the word had changed already),
            // never by the 10 s timeout.
            assert!(
                !results.contains(&Err(rustix::io::Errno::TIMEDOUT)),
                "{results:?}"
            );
        });
    }
}
