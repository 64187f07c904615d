//! Frame buffers the kernel can send without copying them.
//!
//! A snapshot's entropy-coded data is copied out of the ring once, into a memfd of its own that
//! is sealed against resizing and mapped; it is handed out as [`Bytes`] that own the
//! mapping. A registry of the live mappings lets the HTTP connections' writer
//! (`http::zerocopy`) recognise such bytes in a write and send them with `sendfile(2)` instead:
//! the socket then holds references to the file's pages, and the only copy left is the
//! receiver's (as with nginx serving a file from the page cache).
//!
//! Why one file per buffer: pages given to the socket are read when the data is transmitted,
//! possibly after the write returned. A buffer's file is never written after it is published,
//! and it is never reused: when its last `Bytes` is dropped the file is closed, and pages still
//! referenced by the network stack live on until sent. So in-flight data can never change.
//!
//! When a memfd cannot be had (file-descriptor limit, [`MAX_FILES`], an old kernel), the
//! buffer is an ordinary heap allocation and is sent by copy; nothing else changes.
//!
//! Making a file (memfd_create, ftruncate, seal, mmap) costs ≈ 150–200 µs on the 2-core VM,
//! ten times the copy itself. A [`SpareFile`] makes the next one ahead of need, after a frame
//! has been delivered, so the copy after a compressor-done interrupt only copies. A spare is
//! a fresh file like any other: it is used once, never reused.

use std::collections::BTreeMap;
use std::os::fd::{AsRawFd, BorrowedFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

use bytes::Bytes;
use memmap2::{MmapMut, MmapOptions};
use nix::fcntl::{FcntlArg, SealFlag, fcntl};
use nix::sys::memfd::{MFdFlags, memfd_create};

/// File-backed buffers alive at once (each holds a descriptor); beyond, buffers are heap.
pub const MAX_FILES: usize = 1024;

static LIVE_FILES: AtomicUsize = AtomicUsize::new(0);

/// Live mappings: start address → (length, descriptor).
static REGISTRY: RwLock<BTreeMap<usize, (usize, RawFd)>> = RwLock::new(BTreeMap::new());

/// A sealed memfd and its mapping; registered while alive. The mapping stays writable (the
/// buffer is only ever reachable as `&[u8]` once published), which saves an `mprotect` per frame.
/// `len` bytes of it are the buffer (a spare file may be larger than the frame it receives).
struct MappedFile {
    map: MmapMut,
    len: usize,
    // Declared after `map`: the mapping goes first, then the descriptor is closed.
    fd: OwnedFd,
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
        REGISTRY
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(self.map.as_ptr() as usize, (len, self.fd.as_raw_fd()));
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
        LIVE_FILES.fetch_sub(1, Ordering::Relaxed);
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
    if len == 0 || !take_file_slot() {
        return None;
    }
    let made = map_new_memfd(len);
    if made.is_none() {
        LIVE_FILES.fetch_sub(1, Ordering::Relaxed);
    }
    made
}

/// Counts one more live file unless [`MAX_FILES`] are alive (released by `MappedFile`'s drop).
fn take_file_slot() -> bool {
    if LIVE_FILES.fetch_add(1, Ordering::Relaxed) < MAX_FILES {
        return true;
    }
    LIVE_FILES.fetch_sub(1, Ordering::Relaxed);
    false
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
    })
}

/// Where `slice` lies, if it is inside a file-backed buffer: the file and the offset.
///
/// The descriptor is valid as long as the buffer is alive, which the caller guarantees by
/// holding the `Bytes` the slice was taken from.
pub fn file_range(slice: &[u8]) -> Option<(BorrowedFd<'_>, u64)> {
    let at = slice.as_ptr() as usize;
    let registry = REGISTRY.read().unwrap_or_else(|e| e.into_inner());
    let (&start, &(len, fd)) = registry.range(..=at).next_back()?;
    if at + slice.len() > start + len {
        return None;
    }
    // SAFETY: registered descriptors stay open while their mapping is alive (see above); the
    // borrow is tied to `slice`, which lies inside that mapping.
    Some((unsafe { BorrowedFd::borrow_raw(fd) }, (at - start) as u64))
}

/// File-backed buffers alive now.
pub fn live_files() -> usize {
    LIVE_FILES.load(Ordering::Relaxed)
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
        let (_, offset) = file_range(&bytes[100..200]).expect("file-backed");
        assert_eq!(offset, 100);
        assert!(file_range(&bytes[..]).is_some());
        let heap = vec![1u8; 64];
        assert!(file_range(&heap).is_none());
        let clone = bytes.slice(5000..);
        drop(bytes);
        assert_eq!(file_range(&clone).map(|(_, o)| o), Some(5000));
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
        let (_, offset) = file_range(&small[8_000..9_000]).expect("registered when filled");
        assert_eq!(offset, 8_000);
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
