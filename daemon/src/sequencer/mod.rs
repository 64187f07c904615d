//! Drivers for the FPGA's frame-synchronous sequencers of one sensor port: the command
//! sequencer (register writes executed at a chosen frame's sync) and the I²C sequencer
//! (sensor register writes sent during a chosen frame).
//!
//! Both are addressed by *absolute* page (frame mod 16): a relative address would be resolved
//! against whatever frame the FPGA is in when the write lands, so a frame sync between reading
//! the frame number and writing would silently shift the command. After each write the frame
//! number is read again; if the target frame has meanwhile started, the FPGA executed the
//! command late (ASAP), and the driver reports and counts it rather than hiding it.
//!
//! The driver also keeps the slot accounting the hardware does not expose (64 per page), so a
//! full page is a typed error before anything is written.

use thiserror::Error;

use crate::frameno::FrameNo;

use crate::hw::bus::{BusError, Region};
use crate::hw::regmap::{
    self, CmdSeqMuxStatus, SEQ_MAX_AHEAD, SEQ_PAGES, SEQ_SLOTS, SeqErrors, WORD_ADDR_MASK, cmdseq,
    ext, i2c, sensor, status,
};

/// Times the driver repeats the command sequencer's run word when the interrupt mask shows it
/// was not taken (it arrived while the reset was still clearing the pages).
const RUN_RETRIES: usize = 3;

/// When a sequencer command should take effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameTarget {
    /// Immediately, not synchronised to a frame.
    Asap,
    /// At the sync of this absolute frame.
    Absolute(FrameNo),
    /// At the sync `n` frames from the current one (1..=14).
    Relative(u32),
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SeqError {
    #[error("frame {frame} has already started (current frame {current})")]
    TooLate { frame: FrameNo, current: FrameNo },
    #[error("frame {frame} is more than {max_ahead} frames after the current frame {current}")]
    TooFar {
        frame: FrameNo,
        current: FrameNo,
        max_ahead: u32,
    },
    #[error("relative frame +{0} is outside +1..+{max}", max = SEQ_MAX_AHEAD)]
    RelativeOutOfRange(u32),
    #[error("sequencer page for frame {frame} is full ({slots} slots)")]
    PageFull { frame: FrameNo, slots: usize },
    #[error("register word address {0:#x} does not fit in {bits} bits", bits = regmap::WORD_ADDR_BITS)]
    RegisterOutOfRange(u32),
    #[error(
        "register {0:#x} is in camd's extension block, which this bitstream does not have (on a stock x393 it is the memory controller's command memory)"
    )]
    NoExtensions(u32),
    #[error("I2C table entry {0} is not configured")]
    NoTableEntry(u8),
    #[error("I2C payload of {len} bytes does not match table entry {index} ({expected} bytes)")]
    PayloadLength { index: u8, len: usize, expected: u8 },
    #[error(
        "I2C payloads of 4 bytes or more start with table entry {index}'s byte {table:#04x}, not {byte:#04x}"
    )]
    TableByte { index: u8, byte: u8, table: u8 },
    #[error("invalid I2C table entry: {0}")]
    BadTableEntry(String),
    #[error(
        "the I2C sequencer is {lag} frames behind (at frame {i2c_frame}): the page of frame {frame} would be sent 16 frames early"
    )]
    I2cBehind {
        frame: FrameNo,
        i2c_frame: FrameNo,
        lag: i32,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Where a command ended up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheduled {
    /// Queued for the sync of this frame.
    OnFrame(FrameNo),
    /// Executed at once (requested ASAP).
    Asap,
    /// Meant for `frame`, but that frame started while the command was being written: the
    /// FPGA executed it at once, a fraction of a frame late.
    Late { frame: FrameNo },
}

/// Extends the hardware's 4-bit frame numbers to a full counter.
#[derive(Debug, Clone, Copy, Default)]
pub struct FrameCounter {
    full: FrameNo,
}

impl FrameCounter {
    pub fn new(full: FrameNo) -> Self {
        FrameCounter { full }
    }

    pub fn get(self) -> FrameNo {
        self.full
    }

    /// Updates from a 4-bit hardware frame number, assuming fewer than 16 frames passed.
    pub fn update(&mut self, hw4: u32) -> FrameNo {
        self.full = self.full.next_with_low_bits(hw4, SEQ_PAGES);
        self.full
    }

    /// Updates from a 4-bit frame number when the full frame is known to be about `expected`
    /// (e.g. from interrupt counts): picks the candidate ≡ hw4 (mod 16) nearest to it, whoever
    /// updated the counter last.
    pub fn update_near(&mut self, hw4: u32, expected: FrameNo) -> FrameNo {
        self.full = FrameNo::nearest_with_low_bits(hw4, SEQ_PAGES, expected);
        self.full
    }
}

/// Slots used per page, for the frame each page currently holds.
#[derive(Debug, Clone)]
struct PageSlots {
    used: [usize; SEQ_PAGES as usize],
    frame: [Option<FrameNo>; SEQ_PAGES as usize],
    /// Estimated bus time per page (I²C only).
    bus_ns: [u64; SEQ_PAGES as usize],
}

impl PageSlots {
    fn new() -> Self {
        PageSlots {
            used: [0; SEQ_PAGES as usize],
            frame: [None; SEQ_PAGES as usize],
            bus_ns: [0; SEQ_PAGES as usize],
        }
    }

    fn page(frame: FrameNo) -> usize {
        frame.slot(SEQ_PAGES)
    }

    /// Slots in use for `frame` (a page still counted for an older frame has been executed).
    fn used(&self, frame: FrameNo) -> usize {
        let page = Self::page(frame);
        if self.frame[page] == Some(frame) {
            self.used[page]
        } else {
            0
        }
    }

    fn bus_ns(&self, frame: FrameNo) -> u64 {
        let page = Self::page(frame);
        if self.frame[page] == Some(frame) {
            self.bus_ns[page]
        } else {
            0
        }
    }

    fn reserve(&mut self, frame: FrameNo, slots: usize, bus_ns: u64) -> Result<(), SeqError> {
        let used = self.used(frame);
        if used + slots > SEQ_SLOTS {
            return Err(SeqError::PageFull {
                frame,
                slots: SEQ_SLOTS,
            });
        }
        let page = Self::page(frame);
        let bus = self.bus_ns(frame);
        self.frame[page] = Some(frame);
        self.used[page] = used + slots;
        self.bus_ns[page] = bus + bus_ns;
        Ok(())
    }
}

/// Counters a port's sequencer drivers keep.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqStats {
    pub commands: u64,
    pub i2c_transactions: u64,
    /// Commands that reached the FPGA after their frame had started.
    pub late: u64,
}

/// Both sequencers of one sensor port.
pub struct PortSequencers {
    regs: Region,
    port: usize,
    frame: FrameCounter,
    /// The bitstream has camd's extensions: `ext FRAME_COUNT` gives the full frame count, so
    /// no 4-bit number ever needs extending (which aliases after 16 unseen frames).
    full_count: bool,
    cmd_slots: PageSlots,
    i2c_slots: PageSlots,
    table: [Option<i2c::TableEntry>; i2c::TABLE_ENTRIES],
    words: Vec<u32>,
    stats: SeqStats,
}

impl PortSequencers {
    pub fn new(regs: Region, port: usize) -> Self {
        PortSequencers {
            regs,
            port,
            frame: FrameCounter::default(),
            full_count: false,
            cmd_slots: PageSlots::new(),
            i2c_slots: PageSlots::new(),
            table: [None; i2c::TABLE_ENTRIES],
            words: Vec::with_capacity(4),
            stats: SeqStats::default(),
        }
    }

    pub fn port(&self) -> usize {
        self.port
    }

    /// Resets both sequencers, starts them and enables the frame-sync interrupt. Reads the
    /// hardware frame number so the full counter starts consistent with it.
    pub fn init(&mut self) -> Result<FrameNo, SeqError> {
        let i2c_ctrl = sensor::base(self.port) + sensor::I2C_CTRL;
        self.regs.write_word(
            i2c_ctrl,
            (i2c::MODE_CONTROL << i2c::MODE_SHIFT) | i2c::CTRL_RESET,
        )?;
        let cmd_ctrl = cmdseq::base(self.port) + cmdseq::CTRL;
        self.regs.write_word(cmd_ctrl, cmdseq::CTRL_RESET)?;
        // x393 clears its pages for 16 mclk cycles (80 ns) after a reset and ignores control
        // words meanwhile. Writes are posted, reads are not: one read (an AXI round trip of
        // more than 100 ns) lets the reset finish before the run word arrives.
        self.read_hw_frame()?;
        let run = cmdseq::CTRL_RUN | cmdseq::CTRL_IRQ_ENABLE;
        self.regs.write_word(cmd_ctrl, run)?;
        // The interrupt mask shows whether the run word was taken; a slower bus gets it again.
        for _ in 0..RUN_RETRIES {
            let mux = CmdSeqMuxStatus(self.regs.read_word(status::CMDSEQMUX)?);
            if mux.irq_enabled(self.port) {
                break;
            }
            self.regs.write_word(cmd_ctrl, run)?;
        }
        // The I²C sequencer takes its run word and table writes while its reset (≈ 33 mclk
        // cycles, longer with other writes between) clears the pages; page writes would be
        // lost. It was reset first, and is checked below before any page write.
        self.regs.write_word(
            i2c_ctrl,
            (i2c::MODE_CONTROL << i2c::MODE_SHIFT) | i2c::CTRL_RUN,
        )?;
        // x393 updates the I²C status word only once its status mode is set.
        self.regs.write_word(
            sensor::base(self.port) + sensor::I2C_STATUS_CTRL,
            i2c::STATUS_AUTO,
        )?;
        self.cmd_slots = PageSlots::new();
        self.i2c_slots = PageSlots::new();
        // A bitstream with camd's extensions says the full frame count; x393 only 4 bits.
        // Read before anything is written there: on a stock x393 the extension block's
        // addresses belong to the memory controller's (write-only) command memory.
        self.full_count = self.regs.read_word(ext::ID)? >> 16 == ext::ID_MAGIC;
        self.clear_errors()?;
        // No page write before the I²C reset is over (x393 status bit 23).
        for _ in 0..RUN_RETRIES {
            if !self.i2c_status()?.resetting() {
                break;
            }
        }
        let full = match self.read_full_count()? {
            Some(full) => full,
            None => FrameNo(self.read_hw_frame()?),
        };
        self.frame = FrameCounter::new(full);
        Ok(self.frame.get())
    }

    /// The full frame count, where the bitstream has it.
    fn read_full_count(&mut self) -> Result<Option<FrameNo>, SeqError> {
        if !self.full_count {
            return Ok(None);
        }
        let full = FrameNo(
            self.regs
                .read_word(ext::port_base(self.port) + ext::FRAME_COUNT)?,
        );
        self.frame = FrameCounter::new(full);
        Ok(Some(full))
    }

    /// The 4-bit frame number of the stock x393.
    fn read_hw_frame(&self) -> Result<u32, SeqError> {
        Ok(CmdSeqMuxStatus(self.regs.read_word(status::CMDSEQMUX)?).frame(self.port))
    }

    /// The timestamp (µs since the epoch) the FPGA latched at this port's last frame sync.
    pub fn sync_timestamp_us(&self) -> Result<u64, SeqError> {
        let base = ext::port_base(self.port);
        let sec = self.regs.read_word(base + ext::SYNC_SEC)? as u64;
        let usec = self.regs.read_word(base + ext::SYNC_USEC)? as u64;
        Ok(sec * 1_000_000 + usec)
    }

    /// Reads the hardware frame number and returns the full frame counter. With only the
    /// 4-bit number (stock x393) this assumes fewer than 16 frames passed since the last read;
    /// the frame thread, which knows better from interrupt counts, uses [`Self::read_frame_near`].
    pub fn read_frame(&mut self) -> Result<FrameNo, SeqError> {
        if let Some(full) = self.read_full_count()? {
            return Ok(full);
        }
        let hw4 = self.read_hw_frame()?;
        Ok(self.frame.update(hw4))
    }

    /// As [`Self::read_frame`], when the frame is known to be about `expected`.
    pub fn read_frame_near(&mut self, expected: FrameNo) -> Result<FrameNo, SeqError> {
        if let Some(full) = self.read_full_count()? {
            return Ok(full);
        }
        let hw4 = self.read_hw_frame()?;
        Ok(self.frame.update_near(hw4, expected))
    }

    /// The full frame counter as of the last read.
    pub fn frame(&self) -> FrameNo {
        self.frame.get()
    }

    pub fn stats(&self) -> SeqStats {
        self.stats
    }

    /// Free command slots in the page of `frame`.
    pub fn free_command_slots(&self, frame: FrameNo) -> usize {
        SEQ_SLOTS - self.cmd_slots.used(frame)
    }

    pub fn free_i2c_slots(&self, frame: FrameNo) -> usize {
        SEQ_SLOTS - self.i2c_slots.used(frame)
    }

    /// Estimated I²C bus time already scheduled for `frame`.
    pub fn i2c_bus_ns(&self, frame: FrameNo) -> u64 {
        self.i2c_slots.bus_ns(frame)
    }

    /// Resolves a target against the current frame: `None` for ASAP.
    fn resolve(&self, target: FrameTarget) -> Result<Option<FrameNo>, SeqError> {
        let current = self.frame.get();
        let frame = match target {
            FrameTarget::Asap => return Ok(None),
            FrameTarget::Relative(n) if n == 0 || n > SEQ_MAX_AHEAD => {
                return Err(SeqError::RelativeOutOfRange(n));
            }
            FrameTarget::Relative(n) => current + n,
            FrameTarget::Absolute(frame) => frame,
        };
        let ahead = frame - current;
        if ahead <= 0 {
            return Err(SeqError::TooLate { frame, current });
        }
        if ahead as u32 > SEQ_MAX_AHEAD {
            return Err(SeqError::TooFar {
                frame,
                current,
                max_ahead: SEQ_MAX_AHEAD,
            });
        }
        Ok(Some(frame))
    }

    /// After writing for `frame`: did the frame start meanwhile?
    fn confirm(&mut self, frame: FrameNo) -> Result<Scheduled, SeqError> {
        let now = self.read_frame()?;
        if now.reached(frame) {
            self.stats.late += 1;
            Ok(Scheduled::Late { frame })
        } else {
            Ok(Scheduled::OnFrame(frame))
        }
    }

    /// Schedules a write of `data` to FPGA register `register` (word address).
    pub fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        if register > WORD_ADDR_MASK {
            return Err(SeqError::RegisterOutOfRange(register));
        }
        if !self.full_count && ext::contains(register) {
            return Err(SeqError::NoExtensions(register));
        }
        let base = cmdseq::base(self.port);
        let frame = self.resolve(target)?;
        let location = match frame {
            None => base + cmdseq::REL,
            Some(frame) => {
                self.cmd_slots.reserve(frame, 1, 0)?;
                base + cmdseq::ABS + frame.slot(SEQ_PAGES) as u32
            }
        };
        self.regs.write_word(location, register)?;
        self.regs.write_word(location, data)?;
        self.stats.commands += 1;
        match frame {
            None => Ok(Scheduled::Asap),
            Some(frame) => self.confirm(frame),
        }
    }

    /// Programs entry `index` of the port's I²C transaction table.
    pub fn set_i2c_entry(&mut self, index: u8, entry: i2c::TableEntry) -> Result<(), SeqError> {
        if !entry.valid() {
            return Err(SeqError::BadTableEntry(format!(
                "{} payload bytes (1..={}), SCL delay {} (at least {})",
                entry.payload_bytes,
                i2c::MAX_PAYLOAD,
                entry.scl_div,
                i2c::MIN_SCL_DELAY
            )));
        }
        if entry.slave > 0x7f {
            return Err(SeqError::BadTableEntry(format!(
                "slave address {:#x} is not 7-bit",
                entry.slave
            )));
        }
        let ctrl = sensor::base(self.port) + sensor::I2C_CTRL;
        self.regs.write_word(
            ctrl,
            (i2c::MODE_TABLE_ADDR << i2c::MODE_SHIFT) | index as u32,
        )?;
        self.regs.write_word(ctrl, entry.encode())?;
        self.table[index as usize] = Some(entry);
        Ok(())
    }

    pub fn i2c_entry(&self, index: u8) -> Option<i2c::TableEntry> {
        self.table[index as usize]
    }

    /// Schedules an I²C write transaction through table entry `index`.
    pub fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError> {
        let entry = self.table[index as usize].ok_or(SeqError::NoTableEntry(index))?;
        if payload.len() != entry.payload_bytes as usize {
            return Err(SeqError::PayloadLength {
                index,
                len: payload.len(),
                expected: entry.payload_bytes,
            });
        }
        // With 4 bytes or more x393 sends the first from the table entry, not from the page.
        if payload.len() > i2c::FIRST_WORD_BYTES as usize && payload[0] != entry.rah {
            return Err(SeqError::TableByte {
                index,
                byte: payload[0],
                table: entry.rah,
            });
        }
        let frame = self.resolve(target)?;
        if let Some(frame) = frame {
            let i2c_frame = self.i2c_frame()?;
            let ahead = frame - i2c_frame;
            if !(0..=SEQ_MAX_AHEAD as i32).contains(&ahead) {
                return Err(SeqError::I2cBehind {
                    frame,
                    i2c_frame,
                    lag: self.frame.get() - i2c_frame,
                });
            }
        }
        let base = sensor::base(self.port);
        let location = match frame {
            None => base + sensor::I2C_REL,
            Some(frame) => {
                self.i2c_slots
                    .reserve(frame, entry.words(), entry.transaction_ns())?;
                base + sensor::I2C_ABS + frame.slot(SEQ_PAGES) as u32
            }
        };
        let mut words = std::mem::take(&mut self.words);
        words.clear();
        i2c::pack(index, entry, payload, &mut words);
        let written = words
            .iter()
            .try_for_each(|&w| self.regs.write_word(location, w));
        self.words = words;
        written?;
        self.stats.i2c_transactions += 1;
        match frame {
            None => Ok(Scheduled::Asap),
            Some(frame) => self.confirm(frame),
        }
    }

    /// The FPGA's error registers for this port (page overflows seen by the hardware).
    pub fn hardware_errors(&self) -> Result<(SeqErrors, SeqErrors, u32), SeqError> {
        let base = ext::port_base(self.port);
        Ok((
            SeqErrors(self.regs.read_word(base + ext::CMDSEQ_ERRORS)?),
            SeqErrors(self.regs.read_word(base + ext::I2C_ERRORS)?),
            self.regs.read_word(base + ext::I2C_LATE)?,
        ))
    }

    /// Clears the error registers of camd's extension block (nothing without it).
    pub fn clear_errors(&mut self) -> Result<(), SeqError> {
        if !self.full_count {
            return Ok(());
        }
        let base = ext::port_base(self.port);
        for reg in [ext::CMDSEQ_ERRORS, ext::I2C_ERRORS, ext::I2C_LATE] {
            self.regs.write_word(base + reg, 0)?;
        }
        Ok(())
    }

    /// The I²C sequencer's own frame (full width): it lags the port's frame while a page is
    /// still being sent after its frame ended (too much bus time for a frame).
    pub fn i2c_frame(&mut self) -> Result<FrameNo, SeqError> {
        // I²C first: a sync between the two reads then overstates the lag by one (the reach
        // shrinks, which is safe) instead of making the I²C sequencer look 15 frames behind.
        let i2c4 = self.i2c_status()?.frame();
        let port_frame = self.read_frame()?;
        Ok(port_frame.last_with_low_bits(i2c4, SEQ_PAGES))
    }

    /// The farthest frame whose I²C page can be written now: 14 frames after the frame the
    /// I²C sequencer is in (a page further would alias one it reaches earlier).
    pub fn i2c_reach(&mut self) -> Result<FrameNo, SeqError> {
        Ok(self.i2c_frame()? + SEQ_MAX_AHEAD)
    }

    /// The I²C sequencer's status word.
    pub fn i2c_status(&self) -> Result<i2c::Status, SeqError> {
        Ok(i2c::Status(self.regs.read_word(status::i2c(self.port))?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::RegisterBackend;
    use crate::hw::tap::{Access, BusTap};
    use std::sync::{Arc, Mutex};

    /// Plain registers: a bitstream without camd's extensions (`ext::ID` reads 0).
    struct Ram(Mutex<Vec<u32>>);
    impl RegisterBackend for Ram {
        fn len(&self) -> usize {
            regmap::REGS_BYTES
        }
        fn read32(&self, offset: usize) -> u32 {
            self.0.lock().unwrap()[offset / 4]
        }
        fn write32(&self, offset: usize, value: u32) {
            self.0.lock().unwrap()[offset / 4] = value;
        }
    }

    #[test]
    fn without_extensions_nothing_is_written_to_their_block_and_bad_entries_are_refused() {
        let ram = Arc::new(Ram(Mutex::new(vec![0; regmap::REGS_BYTES / 4])));
        let tap = Arc::new(BusTap::new(ram));
        let mut seq = PortSequencers::new(Region::new("regs", tap.clone()), 0);
        seq.init().unwrap();
        let written_in_ext = |accesses: Vec<Access>| {
            accesses
                .iter()
                .any(|a| matches!(a, Access::Write { word, .. } if ext::contains(*word)))
        };
        assert!(
            !written_in_ext(tap.take()),
            "init wrote the extension block"
        );
        let register = ext::port_base(0) + ext::FRAME_PERIOD;
        let next = seq.frame() + 2;
        assert_eq!(
            seq.command(FrameTarget::Absolute(next), register, 1000),
            Err(SeqError::NoExtensions(register))
        );
        assert!(tap.take().is_empty(), "a refused command writes nothing");
        // An SCL delay below 2 hangs x393's bit engine: refused before anything is written.
        let hanging = i2c::TableEntry {
            scl_div: 1,
            ..i2c::TableEntry::for_speed(0x48, 3, 400_000)
        };
        assert!(matches!(
            seq.set_i2c_entry(0, hanging),
            Err(SeqError::BadTableEntry(_))
        ));
        assert!(seq.i2c_entry(0).is_none());
        assert!(tap.take().is_empty());
    }

    #[test]
    fn frame_counter_extends_nibbles() {
        let f = FrameNo;
        let mut counter = FrameCounter::new(f(14));
        assert_eq!(counter.update(15), f(15));
        assert_eq!(counter.update(2), f(18));
        assert_eq!(counter.update(2), f(18));
        // 37 frames passed (interrupt counts say so): 18 + 37 = 55 ≡ 7 (mod 16).
        assert_eq!(counter.update_near(7, f(18 + 37)), f(55));
        assert_eq!(counter.update_near(8, f(56)), f(56));
        // Near an expected frame, regardless of the last update: 60 ≡ 12, 79 ≡ 15.
        assert_eq!(counter.update_near(12, f(58)), f(60));
        assert_eq!(counter.update_near(15, f(81)), f(79));
    }
}
