//! The real backend: memory mappings of device files (`/dev/uioN`, `/dev/mem`) on memmap2's
//! [`MmapRaw`].
//!
//! Mapped device memory is never turned into `&[u8]` / `&mut [u8]`: the FPGA changes it behind
//! the compiler's back, so every access is a volatile load or store through a raw pointer, and
//! only this module does pointer arithmetic on it.

use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use memmap2::{MmapOptions, MmapRaw};
use thiserror::Error;

use super::bus::RegisterBackend;

#[derive(Debug, Error)]
pub enum MapError {
    #[error("cannot open {path}: {source}")]
    Open { path: PathBuf, source: io::Error },
    #[error("cannot map {len:#x} bytes at offset {offset:#x} of {path}: {source}")]
    Map {
        path: PathBuf,
        offset: u64,
        len: usize,
        source: io::Error,
    },
    #[error("mapping of {path} is empty")]
    Empty { path: PathBuf },
}

/// One mapped window of device memory: `len` bytes starting `start` bytes into `map`
/// (the kernel maps whole pages; a device region need not start on a page boundary).
pub struct Mapping {
    map: MmapRaw,
    start: usize,
    len: usize,
}

// SAFETY: the mapping is plain memory shared with a device; all accesses go through volatile
// raw-pointer operations with explicit bounds, so sharing between threads is the device's
// own concurrency model (as with any MMIO), not a Rust aliasing question.
unsafe impl Send for Mapping {}
unsafe impl Sync for Mapping {}

pub fn page_size() -> usize {
    // SAFETY: sysconf has no preconditions.
    let size = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    if size > 0 { size as usize } else { 4096 }
}

impl Mapping {
    /// Maps `len` bytes of `path` beginning at byte `offset` (any alignment).
    pub fn open(path: &Path, offset: u64, len: usize, sync: bool) -> Result<Self, MapError> {
        if len == 0 {
            return Err(MapError::Empty {
                path: path.to_path_buf(),
            });
        }
        let mut options = OpenOptions::new();
        options.read(true).write(true);
        if sync {
            // /dev/mem: uncached access to the physical range.
            options.custom_flags(libc::O_SYNC);
        }
        let file = options.open(path).map_err(|source| MapError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_file(&file, path, offset, len)
    }

    pub fn from_file(file: &File, path: &Path, offset: u64, len: usize) -> Result<Self, MapError> {
        let page = page_size() as u64;
        let aligned = offset - offset % page;
        let start = (offset - aligned) as usize;
        let map = MmapOptions::new()
            .offset(aligned)
            .len(start + len)
            .map_raw(file)
            .map_err(|source| MapError::Map {
                path: path.to_path_buf(),
                offset,
                len,
                source,
            })?;
        Ok(Mapping { map, start, len })
    }

    /// Shared memory of its own, a memfd named `name` (`/memfd:name` in /proc/PID/maps): the
    /// simulator's stand-in for DMA buffers. Shared, so the kernel accounts it as shared memory
    /// (RssShmem) apart from the process's heap — as device memory is apart on the camera — and
    /// its pages, resident once first written, do not look like the daemon's own growth.
    pub fn anonymous(name: &str, len: usize) -> io::Result<Self> {
        let fd = nix::sys::memfd::memfd_create(name, nix::sys::memfd::MFdFlags::MFD_CLOEXEC)
            .map_err(io::Error::from)?;
        let file = File::from(fd);
        file.set_len(len.max(1) as u64)?;
        // The mapping keeps the memory; the descriptor is closed when `file` goes.
        let map = MmapOptions::new().len(len.max(1)).map_raw(&file)?;
        Ok(Mapping { map, start: 0, len })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Pointer to byte `offset` of the window. Callers must have checked `offset < len`.
    fn ptr(&self, offset: usize) -> *mut u8 {
        debug_assert!(offset < self.len);
        // SAFETY: start + offset lies inside the mapping (checked by the callers).
        unsafe { self.map.as_mut_ptr().add(self.start + offset) }
    }

    /// Volatile 32-bit load. `offset` must be 4-aligned and `offset + 4 <= len`.
    pub fn load32(&self, offset: usize) -> u32 {
        assert!(
            offset % 4 == 0 && offset + 4 <= self.len,
            "unchecked MMIO load"
        );
        // SAFETY: in bounds and aligned (assert above; mappings are page-aligned + 4-aligned start).
        unsafe { std::ptr::read_volatile(self.ptr(offset).cast::<u32>()) }
    }

    /// Volatile 32-bit store. `offset` must be 4-aligned and `offset + 4 <= len`.
    pub fn store32(&self, offset: usize, value: u32) {
        assert!(
            offset % 4 == 0 && offset + 4 <= self.len,
            "unchecked MMIO store"
        );
        // SAFETY: as for load32.
        unsafe { std::ptr::write_volatile(self.ptr(offset).cast::<u32>(), value) }
    }

    /// Copies `dst.len()` bytes starting at `offset` out of the mapping with volatile loads
    /// (whole aligned words where possible). Bounds must have been checked by the caller.
    pub fn copy_out(&self, offset: usize, dst: &mut [u8]) {
        assert!(offset + dst.len() <= self.len, "unchecked copy_out");
        let mut pos = 0;
        // Leading bytes up to 8-byte alignment of the source.
        while pos < dst.len() && (self.start + offset + pos) % 8 != 0 {
            // SAFETY: in bounds (assert above).
            dst[pos] = unsafe { std::ptr::read_volatile(self.ptr(offset + pos)) };
            pos += 1;
        }
        while pos + 8 <= dst.len() {
            // SAFETY: in bounds, source 8-byte aligned.
            let word = unsafe { std::ptr::read_volatile(self.ptr(offset + pos).cast::<u64>()) };
            dst[pos..pos + 8].copy_from_slice(&word.to_ne_bytes());
            pos += 8;
        }
        while pos < dst.len() {
            // SAFETY: in bounds.
            dst[pos] = unsafe { std::ptr::read_volatile(self.ptr(offset + pos)) };
            pos += 1;
        }
    }

    /// Copies `src` into the mapping at `offset` with volatile stores.
    pub fn copy_in(&self, offset: usize, src: &[u8]) {
        assert!(offset + src.len() <= self.len, "unchecked copy_in");
        let mut pos = 0;
        while pos < src.len() && (self.start + offset + pos) % 8 != 0 {
            // SAFETY: in bounds.
            unsafe { std::ptr::write_volatile(self.ptr(offset + pos), src[pos]) };
            pos += 1;
        }
        while pos + 8 <= src.len() {
            let mut word = [0u8; 8];
            word.copy_from_slice(&src[pos..pos + 8]);
            // SAFETY: in bounds, destination 8-byte aligned.
            unsafe {
                std::ptr::write_volatile(
                    self.ptr(offset + pos).cast::<u64>(),
                    u64::from_ne_bytes(word),
                )
            };
            pos += 8;
        }
        while pos < src.len() {
            // SAFETY: in bounds.
            unsafe { std::ptr::write_volatile(self.ptr(offset + pos), src[pos]) };
            pos += 1;
        }
    }
}

/// A [`Mapping`] used as a register window.
pub struct MmioRegisters {
    mapping: Mapping,
}

impl MmioRegisters {
    pub fn new(mapping: Mapping) -> Self {
        MmioRegisters { mapping }
    }
}

impl RegisterBackend for MmioRegisters {
    fn len(&self) -> usize {
        self.mapping.len()
    }
    fn read32(&self, offset: usize) -> u32 {
        self.mapping.load32(offset)
    }
    fn write32(&self, offset: usize, value: u32) {
        self.mapping.store32(offset, value)
    }
}

/// Maps a physical address range through `/dev/mem` (opened `O_SYNC`).
pub fn map_devmem(devmem: &Path, phys_base: u64, len: usize) -> Result<Mapping, MapError> {
    Mapping::open(devmem, phys_base, len, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn temp_device(len: usize) -> tempfile::NamedTempFile {
        let mut file = tempfile::NamedTempFile::new().unwrap();
        let bytes: Vec<u8> = (0..len).map(|i| (i % 251) as u8).collect();
        file.write_all(&bytes).unwrap();
        file.flush().unwrap();
        file
    }

    #[test]
    fn maps_unaligned_base_like_devmem() {
        let file = temp_device(3 * page_size());
        // A "physical base" that is not page-aligned: the window starts inside the second page.
        let base = page_size() as u64 + 64;
        let mapping = Mapping::open(file.path(), base, 256, true).unwrap();
        let expected = |i: usize| ((base as usize + i) % 251) as u8;
        let word = mapping.load32(0);
        assert_eq!(
            word.to_ne_bytes(),
            [expected(0), expected(1), expected(2), expected(3)]
        );
        mapping.store32(8, 0x1234_5678);
        assert_eq!(mapping.load32(8), 0x1234_5678);
        drop(mapping);
        // The store reached the file (shared mapping).
        let contents = std::fs::read(file.path()).unwrap();
        let at = base as usize + 8;
        assert_eq!(&contents[at..at + 4], &0x1234_5678u32.to_ne_bytes());
    }

    #[test]
    fn copies_at_any_alignment() {
        let mapping = Mapping::anonymous("camd-test", 4096).unwrap();
        let data: Vec<u8> = (0..200u32).map(|i| (i * 7) as u8).collect();
        mapping.copy_in(3, &data);
        let mut back = vec![0u8; 200];
        mapping.copy_out(3, &mut back);
        assert_eq!(back, data);
        let mut odd = vec![0u8; 13];
        mapping.copy_out(10, &mut odd);
        assert_eq!(&odd[..], &data[7..20]);
    }

    #[test]
    fn missing_device_is_a_typed_error() {
        let err = Mapping::open(Path::new("/nonexistent/uio9"), 0, 4096, false)
            .err()
            .unwrap();
        assert!(matches!(err, MapError::Open { .. }));
        assert!(err.to_string().contains("/nonexistent/uio9"));
    }
}
