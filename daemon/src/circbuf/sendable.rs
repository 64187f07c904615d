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

use std::collections::BTreeMap;
use std::os::fd::{AsRawFd, BorrowedFd, OwnedFd, RawFd};
use std::sync::RwLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use bytes::Bytes;
use memmap2::MmapMut;
use nix::fcntl::{FcntlArg, SealFlag, fcntl};
use nix::sys::memfd::{MFdFlags, memfd_create};

/// File-backed buffers alive at once (each holds a descriptor); beyond, buffers are heap.
pub const MAX_FILES: usize = 1024;

static LIVE_FILES: AtomicUsize = AtomicUsize::new(0);

/// Live mappings: start address → (length, descriptor).
static REGISTRY: RwLock<BTreeMap<usize, (usize, RawFd)>> = RwLock::new(BTreeMap::new());

/// A sealed memfd and its mapping; registered while alive. The mapping stays writable (the
/// buffer is only ever reachable as `&[u8]` once published), which saves an `mprotect` per frame.
struct MappedFile {
    map: MmapMut,
    // Declared after `map`: the mapping goes first, then the descriptor is closed.
    fd: OwnedFd,
}

impl AsRef<[u8]> for MappedFile {
    fn as_ref(&self) -> &[u8] {
        &self.map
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
        Some(mut file) => {
            fill(&mut file.map)?;
            REGISTRY
                .write()
                .unwrap_or_else(|e| e.into_inner())
                .insert(file.map.as_ptr() as usize, (len, file.fd.as_raw_fd()));
            Ok(Bytes::from_owner(file))
        }
        None => {
            let mut heap = vec![0u8; len];
            fill(&mut heap)?;
            Ok(Bytes::from(heap))
        }
    }
}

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
    // SAFETY: the file is ours alone (a fresh memfd) and sealed against resizing.
    let map = unsafe { MmapMut::map_mut(&file) }.ok()?;
    Some(MappedFile {
        map,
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

    #[test]
    fn fill_errors_are_returned() {
        assert_eq!(filled(100, |_| Err("no")), Err::<Bytes, _>("no"));
        assert_eq!(filled(0, |_| Ok::<_, ()>(())).unwrap().len(), 0);
    }
}
