//! Readers of the compressor's circular buffers (one 64 MiB ring per sensor port).
//!
//! The compressor (FPGA, or `sim::compressor`) writes frame records in the x393 layout of
//! `hw::cmprs`: header (signature 0xFFFF, frame number, format, length), entropy-coded data,
//! padding, trailer (timestamp, `0xFF000000 | length`) ending on a 32-byte boundary; the status
//! registers give the write pointer (end of the newest complete record) and a frame counter.
//! This module owns everything that reads them:
//!
//! - [`CircbufReader`]: locating frames by walking back from the write pointer, validity checks
//!   (alignment, signature, length sanity, trailer/header agreement, frame number), and copies
//!   that are checked **before and after**: the writer never waits for readers, so a record can
//!   be overwritten while it is copied; a copy whose record no longer validates afterwards is
//!   reported as overwritten, never delivered;
//! - [`jpeg`]: the JPEG/JP4 header (quantisation tables for the frame's quality, Huffman
//!   tables, frame size) and optional Exif that turn entropy data into a file;
//! - [`histogram`]: per-frame histograms with cumulative and percentile views;
//! - [`store`]: the image thread (compressor-done interrupts → frame index → validated
//!   snapshots shared with the servers) and its per-port frame store;
//!
//! No transport here (architecture rule): the servers in `http/` format what this provides.

pub mod histogram;
pub mod jpeg;
pub mod meta;
pub mod sendable;
pub mod store;

use std::sync::atomic::{Ordering, fence};

use thiserror::Error;

use crate::frameno::FrameNo;
use crate::hw::buffer::BufferError;
use crate::hw::bus::{BusError, Region};
use crate::hw::cmprs::{
    ALIGN, FrameHeader, FrameTrailer, HEADER_BYTES, MAX_DATA_BYTES, SIGNATURE, TRAILER_BYTES,
    record_bytes,
};
use crate::hw::regmap::{cmprs, ext, status};
use crate::hw::{Hardware, SharedBuffer};

/// Why a frame pointer does not lead to a deliverable frame.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("offset {0:#x} is not 32-byte aligned")]
    Misaligned(usize),
    #[error("no frame is complete at offset {0:#x} (write pointer)")]
    NotReady(usize),
    #[error("frame at offset {offset:#x} was overwritten ({reason})")]
    Overwritten { offset: usize, reason: &'static str },
    #[error("record at offset {offset:#x} has an impossible length {length}")]
    BadLength { offset: usize, length: u32 },
    #[error("register bus: {0}")]
    Bus(#[from] BusError),
    #[error("buffer: {0}")]
    Buffer(#[from] BufferError),
}

impl FrameError {
    /// The frame existed but is gone (overwritten, or never valid at that place).
    pub fn is_overrun(&self) -> bool {
        matches!(
            self,
            FrameError::Overwritten { .. } | FrameError::BadLength { .. }
        )
    }
}

/// One frame record found in a ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameInfo {
    pub port: usize,
    /// Ring offset of the record's header.
    pub offset: usize,
    pub header: FrameHeader,
    /// Frame-sync timestamp from the trailer (camera clock, µs).
    pub timestamp_us: u64,
}

impl FrameInfo {
    pub fn frame(&self) -> u32 {
        self.header.frame
    }
    /// Bytes of entropy-coded data.
    pub fn length(&self) -> usize {
        self.header.length as usize
    }
    pub fn record_bytes(&self) -> usize {
        record_bytes(self.length())
    }
    /// Ring offset of the first data byte (may be past the end: reduce modulo the ring).
    pub fn data_offset(&self) -> usize {
        self.offset + HEADER_BYTES
    }
}

/// The compressor's pointers as the registers report them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pointers {
    /// Ring offset where the record after the newest complete frame starts.
    pub write_pointer: usize,
    /// Frames completed since the compressor's last reset.
    pub frames: u32,
    pub status: cmprs::Status,
}

/// A frame the compressor is writing, as its registers report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    pub frame: u32,
    /// Ring offset of its record's header (the end of the record before it).
    pub offset: usize,
    /// Bytes of its entropy-coded data in the ring so far.
    pub landed: usize,
}

impl Progress {
    /// Ring offset of the first data byte (may be past the end: reduce modulo the ring).
    pub fn data_offset(&self) -> usize {
        self.offset + HEADER_BYTES
    }
}

/// Reads one port's ring. Cheap to clone (views of the same memory).
#[derive(Debug, Clone)]
pub struct CircbufReader {
    port: usize,
    ring: SharedBuffer,
    regs: Region,
    histograms: Option<SharedBuffer>,
}

impl CircbufReader {
    /// The reader of `port`, if the hardware has a ring for it.
    pub fn new(hardware: &Hardware, port: usize) -> Option<Self> {
        Some(CircbufReader {
            port,
            ring: hardware.circbuf.get(port)?.clone(),
            regs: hardware.regs.clone(),
            histograms: hardware.histograms.get(port).cloned(),
        })
    }

    pub fn port(&self) -> usize {
        self.port
    }

    pub fn ring_bytes(&self) -> usize {
        self.ring.len()
    }

    pub fn pointers(&self) -> Result<Pointers, FrameError> {
        let wp = self.regs.read_word(status::cmprs_pointer(self.port))? as usize * ALIGN;
        Ok(Pointers {
            write_pointer: if self.ring.is_empty() {
                0
            } else {
                wp % self.ring.len()
            },
            frames: self.regs.read_word(status::cmprs_frames(self.port))?,
            status: cmprs::Status(self.regs.read_word(status::cmprs(self.port))?),
        })
    }

    /// The frame the compressor is writing and how much of its data has landed; `None` while
    /// it is idle. The busy bit and the frame number are read before and after the two
    /// pointers, and must not have changed: then both pointers belong to that frame (a frame
    /// that completed in between reads as idle; the next one reads as another number).
    pub fn progress(&self) -> Result<Option<Progress>, FrameError> {
        let base = ext::port_base(self.port);
        let compressing = || -> Result<Option<u32>, FrameError> {
            let status = cmprs::Status(self.regs.read_word(status::cmprs(self.port))?);
            if !status.busy() {
                return Ok(None);
            }
            Ok(Some(self.regs.read_word(base + ext::CMPRS_FRAME)?))
        };
        let Some(frame) = compressing()? else {
            return Ok(None);
        };
        let start = self.regs.read_word(status::cmprs_pointer(self.port))? as usize * ALIGN;
        let chunk = self.regs.read_word(base + ext::CHUNK_POINTER)? as usize * ALIGN;
        if compressing()? != Some(frame) || self.ring.is_empty() {
            return Ok(None);
        }
        let len = self.ring.len();
        let offset = start % len;
        let written = (chunk % len + len - offset) % len;
        Ok(Some(Progress {
            frame,
            offset,
            landed: written.saturating_sub(HEADER_BYTES),
        }))
    }

    fn wrap(&self, offset: usize) -> usize {
        offset % self.ring.len().max(1)
    }

    /// Copies ring bytes starting at `offset` (wrapping at the end of the ring).
    pub fn read_wrapping(&self, offset: usize, dst: &mut [u8]) -> Result<(), FrameError> {
        let len = self.ring.len();
        if dst.len() > len {
            return Err(FrameError::Buffer(BufferError {
                buffer: self.ring.name().to_string(),
                offset,
                len: dst.len(),
                size: len,
            }));
        }
        let start = self.wrap(offset);
        let first = dst.len().min(len - start);
        self.ring.read_into(start, &mut dst[..first])?;
        if first < dst.len() {
            self.ring.read_into(0, &mut dst[first..])?;
        }
        Ok(())
    }

    fn read_header(&self, offset: usize) -> Result<FrameHeader, FrameError> {
        let mut bytes = [0u8; HEADER_BYTES];
        self.read_wrapping(offset, &mut bytes)?;
        Ok(FrameHeader::decode(&bytes))
    }

    fn length_ok(&self, offset: usize, length: u32) -> Result<(), FrameError> {
        let fits = (length as usize) <= MAX_DATA_BYTES
            && length > 0
            && record_bytes(length as usize) < self.ring.len();
        if fits {
            Ok(())
        } else {
            Err(FrameError::BadLength { offset, length })
        }
    }

    /// The frame whose record ends at `end` (the write pointer, or the start of a newer frame).
    pub fn frame_before(&self, end: usize) -> Result<FrameInfo, FrameError> {
        if end % ALIGN != 0 || self.ring.is_empty() {
            return Err(FrameError::Misaligned(end));
        }
        let len = self.ring.len();
        let mut trailer = [0u8; TRAILER_BYTES];
        self.read_wrapping(end + len - TRAILER_BYTES, &mut trailer)?;
        let trailer = FrameTrailer::decode(&trailer).ok_or(FrameError::Overwritten {
            offset: end,
            reason: "no trailer before this offset",
        })?;
        self.length_ok(end, trailer.length)?;
        let start = self.wrap(end + len - record_bytes(trailer.length as usize));
        let info = FrameInfo {
            port: self.port,
            offset: start,
            header: self.read_header(start)?,
            timestamp_us: trailer.timestamp_us(),
        };
        self.check_header(&info.header, start, trailer.length)?;
        Ok(info)
    }

    /// The frame whose record starts at `offset`; `write_pointer` tells "not ready" apart.
    pub fn frame_at(&self, offset: usize, write_pointer: usize) -> Result<FrameInfo, FrameError> {
        if offset % ALIGN != 0 || self.ring.is_empty() {
            return Err(FrameError::Misaligned(offset));
        }
        let offset = self.wrap(offset);
        if offset == write_pointer {
            return Err(FrameError::NotReady(offset));
        }
        let header = self.read_header(offset)?;
        if header.signature != SIGNATURE {
            return Err(FrameError::Overwritten {
                offset,
                reason: "signature is not 0xFFFF",
            });
        }
        self.length_ok(offset, header.length)?;
        let end = offset + record_bytes(header.length as usize);
        let mut trailer = [0u8; TRAILER_BYTES];
        self.read_wrapping(end - TRAILER_BYTES, &mut trailer)?;
        let trailer = FrameTrailer::decode(&trailer)
            .filter(|t| t.length == header.length)
            .ok_or(FrameError::Overwritten {
                offset,
                reason: "trailer does not match the header",
            })?;
        Ok(FrameInfo {
            port: self.port,
            offset,
            header,
            timestamp_us: trailer.timestamp_us(),
        })
    }

    fn check_header(
        &self,
        header: &FrameHeader,
        offset: usize,
        length: u32,
    ) -> Result<(), FrameError> {
        if header.signature != SIGNATURE {
            return Err(FrameError::Overwritten {
                offset,
                reason: "signature is not 0xFFFF",
            });
        }
        if header.length != length {
            return Err(FrameError::Overwritten {
                offset,
                reason: "header length differs from the trailer",
            });
        }
        if header.color_mode().is_none() || header.width == 0 || header.height == 0 {
            return Err(FrameError::Overwritten {
                offset,
                reason: "header format is invalid",
            });
        }
        Ok(())
    }

    /// Whether `info` still describes the record at its offset (signature, frame number and
    /// length unchanged). The writer clobbers a record's header before any of its data, so a
    /// record whose header is intact after a copy was intact during it.
    pub fn validate(&self, info: &FrameInfo) -> Result<(), FrameError> {
        let header = self.read_header(info.offset)?;
        if header.signature != SIGNATURE {
            return Err(FrameError::Overwritten {
                offset: info.offset,
                reason: "signature is not 0xFFFF",
            });
        }
        if header != info.header {
            return Err(FrameError::Overwritten {
                offset: info.offset,
                reason: "a newer frame is at this offset",
            });
        }
        Ok(())
    }

    /// Copies `dst.len()` data bytes of the frame starting at data byte `from`, without checks
    /// (for streaming: call [`Self::validate`] after the last piece).
    pub fn copy_data_range(
        &self,
        info: &FrameInfo,
        from: usize,
        dst: &mut [u8],
    ) -> Result<(), FrameError> {
        self.read_wrapping(info.data_offset() + from, dst)?;
        // Order the copy before a later validation read.
        fence(Ordering::Acquire);
        Ok(())
    }

    /// Copies the frame's entropy-coded data into `out`, validated before and after.
    pub fn copy_data(&self, info: &FrameInfo, out: &mut Vec<u8>) -> Result<(), FrameError> {
        out.clear();
        out.resize(info.length(), 0);
        self.copy_data_into(info, out)
    }

    /// Copies the frame's entropy-coded data into `dst` (exactly its length), validated before
    /// and after.
    pub fn copy_data_into(&self, info: &FrameInfo, dst: &mut [u8]) -> Result<(), FrameError> {
        self.validate(info)?;
        self.copy_data_range(info, 0, dst)?;
        self.validate(info)
    }

    /// Walks back from `write_pointer` through at most `max` complete frames, newest first,
    /// stopping at the first record that does not validate or whose frame number does not
    /// decrease (the oldest frames have been partly overwritten by newer ones).
    pub fn walk_back(&self, write_pointer: usize, max: usize, out: &mut Vec<FrameInfo>) {
        let mut end = write_pointer;
        let mut newer: Option<u32> = None;
        let mut covered = 0usize;
        while out.len() < max {
            let Ok(info) = self.frame_before(end) else {
                return;
            };
            if newer.is_some_and(|n| !FrameNo(n).is_after(FrameNo(info.frame()))) {
                return;
            }
            covered += info.record_bytes();
            if covered > self.ring.len() {
                return;
            }
            newer = Some(info.frame());
            end = info.offset;
            out.push(info);
        }
    }

    /// The histograms of `frame` from the DMA area, if the area exists. The FPGA keeps 16
    /// frames: call soon after the frame's compressor-done (see [`store`]).
    pub fn histograms(&self, frame: u32) -> Option<histogram::Histogram> {
        let area = self.histograms.as_ref()?;
        histogram::Histogram::read(area, frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::cmprs::{ColorMode, TRAILER_MARK};

    fn reader(ring_bytes: usize) -> (CircbufReader, SharedBuffer) {
        let sim = crate::sim::Simulator::new(crate::sim::SimConfig {
            ports: 1,
            circbuf_bytes: ring_bytes,
            ..Default::default()
        })
        .unwrap();
        let hw = sim.hardware();
        (CircbufReader::new(&hw, 0).unwrap(), hw.circbuf[0].clone())
    }

    fn put_record(ring: &SharedBuffer, offset: usize, frame: u32, data: &[u8]) -> usize {
        let len = ring.len();
        let header = FrameHeader {
            frame,
            quality: 80,
            color: ColorMode::Jpeg.code(),
            width: 16,
            height: 16,
            signature: SIGNATURE,
            length: data.len() as u32,
            ..Default::default()
        };
        let record = record_bytes(data.len());
        let mut bytes = vec![0u8; record];
        bytes[..32].copy_from_slice(&header.encode());
        bytes[32..32 + data.len()].copy_from_slice(data);
        let trailer = FrameTrailer {
            sec: 1,
            usec: frame,
            length: data.len() as u32,
        };
        bytes[record - 12..].copy_from_slice(&trailer.encode());
        for (i, b) in bytes.iter().enumerate() {
            ring.write_from((offset + i) % len, &[*b]).unwrap();
        }
        (offset + record) % len
    }

    #[test]
    fn walks_back_across_the_wrap_and_detects_overwrites() {
        let (reader, ring) = reader(1 << 16);
        let len = ring.len();
        // Three frames, the second straddling the end of the ring.
        let mut at = len - 256;
        let starts: Vec<usize> = (1..=3)
            .map(|f| {
                let start = at;
                at = put_record(&ring, at, f, &vec![f as u8; 100 + 50 * f as usize]);
                start
            })
            .collect();
        let mut found = Vec::new();
        reader.walk_back(at, 10, &mut found);
        assert_eq!(
            found.iter().map(|f| f.frame()).collect::<Vec<_>>(),
            [3, 2, 1]
        );
        assert_eq!(found[2].offset, starts[0]);
        let mut data = Vec::new();
        reader.copy_data(&found[1], &mut data).unwrap();
        assert_eq!(data, vec![2u8; 200]);
        assert_eq!(reader.frame_at(at, at), Err(FrameError::NotReady(at)));
        assert!(matches!(
            reader.frame_at(16, at),
            Err(FrameError::Misaligned(16))
        ));
        // Overwrite frame 2's header with data: it is no longer valid, and the walk stops.
        ring.write_from(starts[1] + 24, &[0x12, 0x34, 0x00, 0xff])
            .unwrap();
        assert!(reader.validate(&found[1]).unwrap_err().is_overrun());
        found.clear();
        reader.walk_back(at, 10, &mut found);
        assert_eq!(found.len(), 1);
        assert_eq!(TRAILER_MARK >> 24, 0xff);
    }
}
