//! The raw frame memory inside the tile-processor region: per port a few slots of 16-bit Bayer
//! samples as the sensor channel wrote them (layout in [`super::regmap::tileproc::mem`]).
//!
//! Writer and readers never wait for each other; a slot works like a sequence lock. The writer
//! marks the slot [`FRAME_WRITING`] before touching the samples and writes the frame number
//! last; a reader copies the samples and then checks that the frame number is still the one it
//! found before the copy — a slot rewritten meanwhile is reported, never returned.

use std::sync::atomic::{Ordering, fence};

use thiserror::Error;

use super::SharedBuffer;
use super::regmap::tileproc::mem::{
    FRAME_HEADER_BYTES, FRAME_MAGIC, FRAME_SLOT_BYTES, FRAME_WRITING, frame_slot,
};

/// What the header of a raw frame slot says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrameHeader {
    pub frame: u32,
    pub width: u16,
    pub height: u16,
    /// Readout window origin, active-area pixels.
    pub left: u16,
    pub top: u16,
    /// Output pixel = `decimation × decimation` sensor pixels.
    pub decimation: u8,
    /// Bit 0: Bayer columns swapped, bit 1: rows swapped (`hw::cmprs::bayer_color`).
    pub bayer_shift: u8,
    /// Bit 0 mirrored in x, bit 1 in y.
    pub flags: u8,
    pub bits: u8,
}

impl RawFrameHeader {
    pub fn samples(&self) -> usize {
        self.width as usize * self.height as usize
    }

    fn encode(&self) -> [u8; FRAME_HEADER_BYTES] {
        let mut b = [0u8; FRAME_HEADER_BYTES];
        b[0..4].copy_from_slice(&self.frame.to_le_bytes());
        b[4..8].copy_from_slice(&FRAME_MAGIC.to_le_bytes());
        b[8..10].copy_from_slice(&self.width.to_le_bytes());
        b[10..12].copy_from_slice(&self.height.to_le_bytes());
        b[12..14].copy_from_slice(&self.left.to_le_bytes());
        b[14..16].copy_from_slice(&self.top.to_le_bytes());
        b[16] = self.decimation;
        b[17] = self.bayer_shift;
        b[18] = self.flags;
        b[19] = self.bits;
        b
    }

    fn decode(b: &[u8; FRAME_HEADER_BYTES]) -> Option<Self> {
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let magic = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        (magic == FRAME_MAGIC).then(|| RawFrameHeader {
            frame: u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            width: u16_at(8),
            height: u16_at(10),
            left: u16_at(12),
            top: u16_at(14),
            decimation: b[16],
            bayer_shift: b[17],
            flags: b[18],
            bits: b[19],
        })
    }
}

/// Why a raw frame could not be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RawFrameError {
    #[error("port {port}: frame {frame} is not in the frame memory")]
    Missing { port: usize, frame: u32 },
    #[error("port {port}: frame {frame} was overwritten while it was read")]
    Overwritten { port: usize, frame: u32 },
    #[error("port {port}: frame {frame} has a bad header ({width}×{height})")]
    BadHeader {
        port: usize,
        frame: u32,
        width: u16,
        height: u16,
    },
    #[error("the frame memory is too small for port {port}")]
    NoMemory { port: usize },
}

/// Largest sample count a slot holds.
pub const MAX_SAMPLES: usize = (FRAME_SLOT_BYTES - FRAME_HEADER_BYTES) / 2;

/// Header of the slot that would hold `frame` of `port` (whatever frame it holds now).
pub fn slot_header(mem: &SharedBuffer, port: usize, frame: u32) -> Option<RawFrameHeader> {
    let mut b = [0u8; FRAME_HEADER_BYTES];
    mem.read_into(frame_slot(port, frame), &mut b).ok()?;
    RawFrameHeader::decode(&b)
}

/// Newest complete frame number among the slots of `port`.
pub fn newest_frame(mem: &SharedBuffer, port: usize) -> Option<u32> {
    (0..super::regmap::tileproc::mem::FRAME_SLOTS as u32)
        .filter_map(|slot| slot_header(mem, port, slot))
        .map(|h| h.frame)
        .filter(|&f| f != FRAME_WRITING)
        .max()
}

/// Writes a frame into its slot (the device side: the sensor channel's DMA).
pub fn write_raw_frame(
    mem: &SharedBuffer,
    port: usize,
    header: &RawFrameHeader,
    samples: &[u16],
) -> Result<(), RawFrameError> {
    let n = header.samples();
    if samples.len() < n || n > MAX_SAMPLES {
        return Err(RawFrameError::BadHeader {
            port,
            frame: header.frame,
            width: header.width,
            height: header.height,
        });
    }
    let base = frame_slot(port, header.frame);
    let no_memory = |_| RawFrameError::NoMemory { port };
    mem.write_u32(base, FRAME_WRITING).map_err(no_memory)?;
    fence(Ordering::Release);
    let mut bytes = Vec::with_capacity(2 * n);
    for s in &samples[..n] {
        bytes.extend_from_slice(&s.to_le_bytes());
    }
    mem.write_from(base + FRAME_HEADER_BYTES, &bytes)
        .map_err(no_memory)?;
    let mut h = header.encode();
    h[0..4].copy_from_slice(&FRAME_WRITING.to_le_bytes());
    mem.write_from(base, &h).map_err(no_memory)?;
    fence(Ordering::Release);
    mem.write_u32(base, header.frame).map_err(no_memory)
}

/// Reads `frame` of `port` (the reader side: copy, then check the slot still holds it).
pub fn read_raw_frame(
    mem: &SharedBuffer,
    port: usize,
    frame: u32,
) -> Result<(RawFrameHeader, Vec<u16>), RawFrameError> {
    let header = match slot_header(mem, port, frame) {
        Some(h) if h.frame == frame && frame != FRAME_WRITING => h,
        _ => return Err(RawFrameError::Missing { port, frame }),
    };
    let n = header.samples();
    if n == 0 || n > MAX_SAMPLES || header.decimation == 0 {
        return Err(RawFrameError::BadHeader {
            port,
            frame,
            width: header.width,
            height: header.height,
        });
    }
    let base = frame_slot(port, frame);
    let mut bytes = vec![0u8; 2 * n];
    mem.read_into(base + FRAME_HEADER_BYTES, &mut bytes)
        .map_err(|_| RawFrameError::NoMemory { port })?;
    fence(Ordering::Acquire);
    let after = mem
        .read_u32(base)
        .map_err(|_| RawFrameError::NoMemory { port })?;
    if after != frame {
        return Err(RawFrameError::Overwritten { port, frame });
    }
    let samples = bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    Ok((header, samples))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::regmap::tileproc::mem::BYTES;

    #[test]
    fn frames_round_trip_and_overwrites_are_seen() {
        let mem = SharedBuffer::anonymous("tile_mem", BYTES).unwrap();
        let header = RawFrameHeader {
            frame: 7,
            width: 4,
            height: 2,
            left: 16,
            top: 8,
            decimation: 4,
            bayer_shift: 0,
            flags: 0,
            bits: 12,
        };
        let samples: Vec<u16> = (0..8).collect();
        write_raw_frame(&mem, 1, &header, &samples).unwrap();
        let (h, s) = read_raw_frame(&mem, 1, 7).unwrap();
        assert_eq!((h, s), (header, samples.clone()));
        assert_eq!(newest_frame(&mem, 1), Some(7));
        assert_eq!(
            read_raw_frame(&mem, 0, 7),
            Err(RawFrameError::Missing { port: 0, frame: 7 })
        );
        // Frame 11 takes the same slot: frame 7 is gone.
        write_raw_frame(
            &mem,
            1,
            &RawFrameHeader {
                frame: 11,
                ..header
            },
            &samples,
        )
        .unwrap();
        assert!(matches!(
            read_raw_frame(&mem, 1, 7),
            Err(RawFrameError::Missing { .. })
        ));
        let too_big = RawFrameHeader {
            width: u16::MAX,
            height: u16::MAX,
            ..header
        };
        assert!(write_raw_frame(&mem, 1, &too_big, &samples).is_err());
    }
}
