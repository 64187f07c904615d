//! Frame buffers the kernel can send without copying them.
//!
//! A snapshot's entropy-coded data is copied out of the ring once, into a memfd of its own that
//! is sealed against resizing and mapped; it is handed out as [`Bytes`] that own the
//! mapping. A registry of the live mappings lets the HTTP connections' writer
//! (`http::zerocopy`) recognise such bytes in a write and send them with `sendfile(2)` instead:
//! the socket then holds references to the file's pages, and the only copy left is the
//! receiver's (as with nginx serving a file from the page cache). Each file also comes with a
//! pipe that holds references to all of its published bytes, its *tee source*: a connection
//! `tee`s from it into a pipe of its own and splices that to the socket, which skips the
//! per-page look-up in the file that `sendfile` makes for every response.
//!
//! Why one file per buffer: pages given to the socket are read when the data is transmitted,
//! possibly after the write returned. A buffer's file is never written after it is published,
//! and it is never reused: when its last `Bytes` is dropped the file is closed, and pages still
//! referenced by the network stack live on until sent. So in-flight data can never change.
//!
//! When a memfd cannot be had (file-descriptor limit, [`MAX_FILES`], an old kernel), the
//! buffer is an ordinary heap allocation and is sent by copy; nothing else changes.
//!
//! Making a file (memfd_create, ftruncate, seal, mmap, its pipe) costs ≈ 150–200 µs on the
//! 2-core VM, ten times the copy itself. A [`SpareFile`] makes the next one ahead of need, after
//! a frame has been delivered, so after a compressor-done interrupt there is only the copy and
//! one `splice` of the pages into the pipe. A spare is a fresh file like any other: it is used
//! once, never reused.

use std::collections::BTreeMap;
use std::os::fd::{AsRawFd, BorrowedFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

use bytes::Bytes;
use memmap2::{MmapMut, MmapOptions};
use nix::fcntl::{FcntlArg, OFlag, SealFlag, SpliceFFlags, fcntl, splice};
use nix::sys::memfd::{MFdFlags, memfd_create};
use nix::unistd::pipe2;

/// File-backed buffers alive at once (each holds two descriptors: its file and its pipe);
/// beyond, buffers are heap.
pub const MAX_FILES: usize = 1024;

static LIVE_FILES: Quota = Quota::new(MAX_FILES);

/// A count of live things of one kind, at most `max` (descriptors they hold, for example).
pub struct Quota {
    live: AtomicUsize,
    max: usize,
}

impl Quota {
    pub const fn new(max: usize) -> Quota {
        Quota {
            live: AtomicUsize::new(0),
            max,
        }
    }

    /// Counts one more unless `max` are alive; the caller gives it back with [`Quota::release`].
    pub fn take(&self) -> bool {
        if self.live.fetch_add(1, Ordering::Relaxed) < self.max {
            return true;
        }
        self.release();
        false
    }

    pub fn release(&self) {
        self.live.fetch_sub(1, Ordering::Relaxed);
    }

    pub fn live(&self) -> usize {
        self.live.load(Ordering::Relaxed)
    }
}

/// Live mappings: start address → what sends them.
static REGISTRY: RwLock<BTreeMap<usize, Registered>> = RwLock::new(BTreeMap::new());

/// A live mapping's length, its file and its tee source (-1: none).
#[derive(Clone, Copy)]
struct Registered {
    len: usize,
    file: RawFd,
    tee_source: RawFd,
}

/// A sealed memfd and its mapping; registered while alive. The mapping stays writable (the
/// buffer is only ever reachable as `&[u8]` once published), which saves an `mprotect` per frame.
/// `len` bytes of it are the buffer (a spare file may be larger than the frame it receives).
struct MappedFile {
    map: MmapMut,
    len: usize,
    // Declared after `map`: the mapping goes first, then the descriptors are closed.
    fd: OwnedFd,
    /// Before publishing, an empty pipe large enough for the file (made with it, ahead of
    /// need); once published, its read end holding the buffer: see [`FileSlice::tee_source`].
    pipe: Option<(OwnedFd, Option<OwnedFd>)>,
}

impl AsRef<[u8]> for MappedFile {
    fn as_ref(&self) -> &[u8] {
        &self.map[..self.len]
    }
}

impl MappedFile {
    /// Fills the first `len` bytes (at most the file's size) and publishes them.
    fn publish<E>(
        mut self,
        len: usize,
        fill: impl FnOnce(&mut [u8]) -> Result<(), E>,
    ) -> Result<Bytes, E> {
        self.len = len;
        fill(&mut self.map[..len])?;
        // The write end goes: nothing is added to the pipe again, and it saves a descriptor.
        self.pipe = match self.pipe.take() {
            Some((read_end, Some(write_end))) if fill_pipe(&self.fd, &write_end, len) => {
                Some((read_end, None))
            }
            _ => None,
        };
        let registered = Registered {
            len,
            file: self.fd.as_raw_fd(),
            tee_source: self
                .pipe
                .as_ref()
                .map_or(-1, |(read_end, _)| read_end.as_raw_fd()),
        };
        REGISTRY
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(self.map.as_ptr() as usize, registered);
        Ok(Bytes::from_owner(self))
    }
}

impl Drop for MappedFile {
    fn drop(&mut self) {
        // Unregister before the mapping and the descriptor go (fields drop after this).
        REGISTRY
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&(self.map.as_ptr() as usize));
        LIVE_FILES.release();
    }
}

/// A buffer of `len` bytes filled by `fill` (which must fill all of it), file-backed if
/// possible. `fill`'s error is returned as is.
pub fn filled<E>(len: usize, fill: impl FnOnce(&mut [u8]) -> Result<(), E>) -> Result<Bytes, E> {
    match create_file(len) {
        Some(file) => file.publish(len, fill),
        None => {
            let mut heap = vec![0u8; len];
            fill(&mut heap)?;
            Ok(Bytes::from(heap))
        }
    }
}

/// One fresh file made ahead of need (see the module docs). Not yet registered, so nothing
/// can send from it before it is filled and published.
#[derive(Default)]
pub struct SpareFile(Mutex<Option<MappedFile>>);

impl SpareFile {
    /// Makes a spare of at least `len` bytes unless one that large is ready. Its size is
    /// rounded up to 64 KiB so frames of about the same size fit it.
    pub fn prepare(&self, len: usize) {
        let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if spare.as_ref().is_some_and(|f| f.map.len() >= len) {
            return;
        }
        // The smaller spare goes first: it holds one of the MAX_FILES slots.
        *spare = None;
        *spare = create_file(len.div_ceil(SPARE_GRANULE) * SPARE_GRANULE);
    }

    /// Like [`filled`], from the spare if it is large enough (which is then used up).
    pub fn filled<E>(
        &self,
        len: usize,
        fill: impl FnOnce(&mut [u8]) -> Result<(), E>,
    ) -> Result<Bytes, E> {
        let spare = {
            let mut spare = self.0.lock().unwrap_or_else(|e| e.into_inner());
            match spare.take() {
                Some(f) if f.map.len() >= len && len > 0 => Some(f),
                other => {
                    *spare = other;
                    None
                }
            }
        };
        match spare {
            Some(file) => file.publish(len, fill),
            None => filled(len, fill),
        }
    }
}

const SPARE_GRANULE: usize = 64 << 10;

/// A fresh memfd of `len` bytes, sealed against resizing and mapped (not yet registered).
fn create_file(len: usize) -> Option<MappedFile> {
    // The slot is given back by `MappedFile`'s drop.
    if len == 0 || !LIVE_FILES.take() {
        return None;
    }
    let made = map_new_memfd(len);
    if made.is_none() {
        LIVE_FILES.release();
    }
    made
}

fn map_new_memfd(len: usize) -> Option<MappedFile> {
    let fd = memfd_create(
        c"camd-frame",
        MFdFlags::MFD_CLOEXEC | MFdFlags::MFD_ALLOW_SEALING,
    )
    .ok()?;
    let file = std::fs::File::from(fd);
    file.set_len(len as u64).ok()?;
    // Nobody can shrink the file under the mapping (a later read would fault).
    fcntl(
        &file,
        FcntlArg::F_ADD_SEALS(SealFlag::F_SEAL_SHRINK | SealFlag::F_SEAL_GROW),
    )
    .ok()?;
    // Populated at once: a buffer is filled right after it is made (or is a spare made ahead),
    // and one call that allocates every page beats a page fault per 4 KiB.
    // SAFETY: the file is ours alone (a fresh memfd) and sealed against resizing.
    let map = unsafe { MmapOptions::new().populate().map_mut(&file) }.ok()?;
    Some(MappedFile {
        map,
        len,
        fd: OwnedFd::from(file),
        pipe: pipe_for(len).map(|(read_end, write_end)| (read_end, Some(write_end))),
    })
}

/// An empty pipe that can hold `len` bytes, or `None` if it cannot be had (larger than
/// `/proc/sys/fs/pipe-max-size`, the user's pipe quota used up, no descriptors): the buffer is
/// then sent with `sendfile` alone.
pub fn pipe_for(len: usize) -> Option<(OwnedFd, OwnedFd)> {
    let capacity = i32::try_from(len).ok()?;
    let (read_end, write_end) = pipe2(OFlag::O_CLOEXEC | OFlag::O_NONBLOCK).ok()?;
    let granted = fcntl(&write_end, FcntlArg::F_SETPIPE_SZ(capacity)).ok()?;
    (granted >= capacity).then_some((read_end, write_end))
}

/// Puts references to the first `len` bytes of `file`'s pages into the (empty, large enough)
/// pipe; false if the kernel did not take them all.
fn fill_pipe(file: &OwnedFd, write_end: &OwnedFd, len: usize) -> bool {
    let mut offset: nix::libc::loff_t = 0;
    while (offset as usize) < len {
        let remaining = len - offset as usize;
        let flags = SpliceFFlags::SPLICE_F_NONBLOCK;
        match splice(file, Some(&mut offset), write_end, None, remaining, flags) {
            Ok(moved) if moved > 0 => {}
            _ => return false,
        }
    }
    true
}

/// A slice of a file-backed buffer, as the kernel can send it.
pub struct FileSlice<'a> {
    /// The buffer's file, and where the slice starts in it.
    pub file: BorrowedFd<'a>,
    pub offset: u64,
    /// The whole buffer's length.
    pub buffer_len: usize,
    /// A pipe holding the whole buffer (never read from): `tee(2)` from it puts references to
    /// the buffer's pages into another pipe, without `sendfile`'s look-up and locking of each
    /// page in the file.
    pub tee_source: Option<BorrowedFd<'a>>,
}

/// Where `slice` lies, if it is inside a file-backed buffer.
///
/// The descriptors are valid as long as the buffer is alive, which the caller guarantees by
/// holding the `Bytes` the slice was taken from.
pub fn file_range(slice: &[u8]) -> Option<FileSlice<'_>> {
    let at = slice.as_ptr() as usize;
    let registry = REGISTRY.read().unwrap_or_else(|e| e.into_inner());
    let (&start, &found) = registry.range(..=at).next_back()?;
    if at + slice.len() > start + found.len {
        return None;
    }
    // SAFETY: registered descriptors stay open while their mapping is alive (see above); the
    // borrows are tied to `slice`, which lies inside that mapping.
    let borrow = |fd: RawFd| unsafe { BorrowedFd::borrow_raw(fd) };
    Some(FileSlice {
        file: borrow(found.file),
        offset: (at - start) as u64,
        buffer_len: found.len,
        tee_source: (found.tee_source >= 0).then(|| borrow(found.tee_source)),
    })
}

/// File-backed buffers alive now.
pub fn live_files() -> usize {
    LIVE_FILES.live()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_file_backed_and_found_by_address() {
        let bytes = filled(10_000, |b| {
            b.iter_mut()
                .enumerate()
                .for_each(|(i, x)| *x = (i % 251) as u8);
            Ok::<_, ()>(())
        })
        .unwrap();
        assert!((0..10_000).all(|i| bytes[i] == (i % 251) as u8));
        let slice = file_range(&bytes[100..200]).expect("file-backed");
        assert_eq!((slice.offset, slice.buffer_len), (100, 10_000));
        assert!(slice.tee_source.is_some());
        assert!(file_range(&bytes[..]).is_some());
        let heap = vec![1u8; 64];
        assert!(file_range(&heap).is_none());
        let clone = bytes.slice(5000..);
        drop(bytes);
        assert_eq!(file_range(&clone).map(|s| s.offset), Some(5000));
    }

    /// A spare is used once for a buffer that fits it, is not sendable before it is filled,
    /// and a larger buffer is made on the spot without using up the spare.
    #[test]
    fn spare_files_are_used_once_and_only_when_large_enough() {
        let spare = SpareFile::default();
        spare.prepare(10_000);
        let spare_addr = spare
            .0
            .lock()
            .unwrap()
            .as_ref()
            .map(|f| f.map.as_ptr() as usize);
        assert!(REGISTRY.read().unwrap().get(&spare_addr.unwrap()).is_none());
        let big = spare
            .filled(200_000, |b| {
                b.fill(3);
                Ok::<_, ()>(())
            })
            .unwrap();
        assert!(spare.0.lock().unwrap().is_some(), "too small: kept");
        assert!(big.iter().all(|&x| x == 3) && big.len() == 200_000);
        let small = spare
            .filled(9_000, |b| {
                b.iter_mut().enumerate().for_each(|(i, x)| *x = i as u8);
                Ok::<_, ()>(())
            })
            .unwrap();
        assert!(spare.0.lock().unwrap().is_none(), "used up");
        assert_eq!(small.as_ptr() as usize, spare_addr.unwrap());
        assert_eq!(small.len(), 9_000);
        assert!((0..9_000).all(|i| small[i] == i as u8));
        let slice = file_range(&small[8_000..9_000]).expect("registered when filled");
        assert_eq!(slice.offset, 8_000);
        assert!(file_range(&small).is_some());
        // A failed fill leaves nothing registered and returns the error.
        spare.prepare(100);
        assert_eq!(spare.filled(100, |_| Err("no")), Err::<Bytes, _>("no"));
    }

    #[test]
    fn fill_errors_are_returned() {
        assert_eq!(filled(100, |_| Err("no")), Err::<Bytes, _>("no"));
        assert_eq!(filled(0, |_| Ok::<_, ()>(())).unwrap().len(), 0);
    }
}
