//! The register bus: 32-bit reads and writes at byte offsets of named regions.
//!
//! A [`Region`] is what drivers hold. It checks every access (bounds, 4-byte alignment) and
//! then hands it to a [`RegisterBackend`] — the real MMIO mapping ([`super::mmio`]) on the
//! camera, or the simulated FPGA everywhere else. Backends therefore never see a bad offset,
//! and drivers never see anything but typed errors.

use std::fmt;
use std::sync::Arc;

use thiserror::Error;

/// What can go wrong with a single register access.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum BusError {
    #[error("register access at offset {offset:#x} of region '{region}' is not 4-byte aligned")]
    Misaligned { region: String, offset: usize },
    #[error("register access at offset {offset:#x} is outside region '{region}' ({len:#x} bytes)")]
    OutOfBounds {
        region: String,
        offset: usize,
        len: usize,
    },
}

/// A device (or mapping) that answers 32-bit register accesses.
///
/// Offsets given to a backend are already checked by [`Region`]: aligned to 4 and
/// `offset + 4 <= len()`.
pub trait RegisterBackend: Send + Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn read32(&self, offset: usize) -> u32;
    fn write32(&self, offset: usize, value: u32);
}

/// A named, bounds-checked window of 32-bit registers.
#[derive(Clone)]
pub struct Region {
    name: Arc<str>,
    backend: Arc<dyn RegisterBackend>,
}

impl fmt::Debug for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Region")
            .field("name", &self.name)
            .field("len", &self.backend.len())
            .finish()
    }
}

impl Region {
    pub fn new(name: &str, backend: Arc<dyn RegisterBackend>) -> Self {
        Region {
            name: name.into(),
            backend,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The backend behind this region (e.g. to put a [`super::tap::BusTap`] in front of it).
    pub fn backend(&self) -> Arc<dyn RegisterBackend> {
        self.backend.clone()
    }

    pub fn len(&self) -> usize {
        self.backend.len()
    }

    pub fn is_empty(&self) -> bool {
        self.backend.len() == 0
    }

    fn check(&self, offset: usize) -> Result<(), BusError> {
        if offset % 4 != 0 {
            return Err(BusError::Misaligned {
                region: self.name.to_string(),
                offset,
            });
        }
        let len = self.backend.len();
        if offset.checked_add(4).is_none_or(|end| end > len) {
            return Err(BusError::OutOfBounds {
                region: self.name.to_string(),
                offset,
                len,
            });
        }
        Ok(())
    }

    pub fn read32(&self, offset: usize) -> Result<u32, BusError> {
        self.check(offset)?;
        Ok(self.backend.read32(offset))
    }

    pub fn write32(&self, offset: usize, value: u32) -> Result<(), BusError> {
        self.check(offset)?;
        self.backend.write32(offset, value);
        Ok(())
    }

    /// Register access by 32-bit word address (the unit x393 register maps are written in).
    pub fn read_word(&self, word: u32) -> Result<u32, BusError> {
        self.read32(word as usize * 4)
    }

    pub fn write_word(&self, word: u32, value: u32) -> Result<(), BusError> {
        self.write32(word as usize * 4, value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    struct Ram(Mutex<Vec<u32>>);
    impl RegisterBackend for Ram {
        fn len(&self) -> usize {
            self.0.lock().unwrap().len() * 4
        }
        fn read32(&self, offset: usize) -> u32 {
            self.0.lock().unwrap()[offset / 4]
        }
        fn write32(&self, offset: usize, value: u32) {
            self.0.lock().unwrap()[offset / 4] = value;
        }
    }

    #[test]
    fn checks_alignment_and_bounds() {
        let region = Region::new("ram", Arc::new(Ram(Mutex::new(vec![0; 4]))));
        region.write32(12, 0xdead_beef).unwrap();
        assert_eq!(region.read32(12).unwrap(), 0xdead_beef);
        assert_eq!(region.read_word(3).unwrap(), 0xdead_beef);
        assert!(matches!(
            region.read32(2),
            Err(BusError::Misaligned { offset: 2, .. })
        ));
        assert!(matches!(
            region.write32(16, 1),
            Err(BusError::OutOfBounds {
                offset: 16,
                len: 16,
                ..
            })
        ));
        assert!(matches!(
            region.read32(usize::MAX - 3),
            Err(BusError::OutOfBounds { .. })
        ));
    }
}
