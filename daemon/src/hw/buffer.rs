//! Raw shared buffers: memory written by a device and read by camd (or the reverse) — the
//! compressor's circular image buffers, histogram DMA, tile-processor memory.
//!
//! A [`SharedBuffer`] is a bounds-checked view over a [`Mapping`]: on the camera a UIO map or a
//! `/dev/mem` range of reserved DMA memory, in the simulation anonymous shared memory that the
//! simulated device writes through the very same type. Contents can change at any moment (the
//! device does not wait for readers), so readers copy out and validate — see `circbuf/`.

use std::fmt;
use std::sync::Arc;

use thiserror::Error;

use super::mmio::Mapping;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "access of {len} bytes at offset {offset:#x} is outside buffer '{buffer}' ({size:#x} bytes)"
)]
pub struct BufferError {
    pub buffer: String,
    pub offset: usize,
    pub len: usize,
    pub size: usize,
}

#[derive(Clone)]
pub struct SharedBuffer {
    name: Arc<str>,
    mapping: Arc<Mapping>,
}

impl fmt::Debug for SharedBuffer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SharedBuffer")
            .field("name", &self.name)
            .field("len", &self.mapping.len())
            .finish()
    }
}

impl SharedBuffer {
    pub fn new(name: &str, mapping: Mapping) -> Self {
        SharedBuffer {
            name: name.into(),
            mapping: Arc::new(mapping),
        }
    }

    /// Memory of its own (a named memfd) for the simulator.
    pub fn anonymous(name: &str, len: usize) -> std::io::Result<Self> {
        Ok(Self::new(
            name,
            Mapping::anonymous(&format!("camd-{name}"), len)?,
        ))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn len(&self) -> usize {
        self.mapping.len()
    }

    pub fn is_empty(&self) -> bool {
        self.mapping.is_empty()
    }

    fn check(&self, offset: usize, len: usize) -> Result<(), BufferError> {
        match offset.checked_add(len) {
            Some(end) if end <= self.mapping.len() => Ok(()),
            _ => Err(BufferError {
                buffer: self.name.to_string(),
                offset,
                len,
                size: self.mapping.len(),
            }),
        }
    }

    pub fn read_into(&self, offset: usize, dst: &mut [u8]) -> Result<(), BufferError> {
        self.check(offset, dst.len())?;
        self.mapping.copy_out(offset, dst);
        Ok(())
    }

    pub fn write_from(&self, offset: usize, src: &[u8]) -> Result<(), BufferError> {
        self.check(offset, src.len())?;
        self.mapping.copy_in(offset, src);
        Ok(())
    }

    /// Aligned 32-bit load (little-endian device words, as on the Zynq).
    pub fn read_u32(&self, offset: usize) -> Result<u32, BufferError> {
        self.check(offset, 4)?;
        if offset % 4 == 0 {
            Ok(u32::from_le(self.mapping.load32(offset)))
        } else {
            let mut bytes = [0u8; 4];
            self.mapping.copy_out(offset, &mut bytes);
            Ok(u32::from_le_bytes(bytes))
        }
    }

    pub fn write_u32(&self, offset: usize, value: u32) -> Result<(), BufferError> {
        self.check(offset, 4)?;
        if offset % 4 == 0 {
            self.mapping.store32(offset, value.to_le());
        } else {
            self.mapping.copy_in(offset, &value.to_le_bytes());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_checked_copies() {
        let buffer = SharedBuffer::anonymous("circbuf0", 1024).unwrap();
        buffer.write_from(1000, &[1, 2, 3, 4]).unwrap();
        let mut out = [0u8; 4];
        buffer.read_into(1000, &mut out).unwrap();
        assert_eq!(out, [1, 2, 3, 4]);
        assert_eq!(buffer.read_u32(1000).unwrap(), 0x0403_0201);
        let err = buffer.read_into(1022, &mut out).unwrap_err();
        assert_eq!(err.offset, 1022);
        assert!(buffer.write_u32(usize::MAX - 1, 0).is_err());
        // A clone is a second view of the same memory.
        let view = buffer.clone();
        view.write_u32(0, 0xffff_0000).unwrap();
        assert_eq!(buffer.read_u32(0).unwrap(), 0xffff_0000);
    }
}
