//! The simulated x393 FPGA: register decoding, the per-port frame-sync generators, both
//! sequencers, the sensors on their I²C buses, and a discrete-event loop that advances it all
//! in simulated time. It sees only register accesses — never camd's drivers.

use std::collections::VecDeque;
use std::sync::Arc;

use serde::Serialize;

use super::cmdseq::{CmdSeq, Command};
use super::compressor::{CompressorRegs, ImagePath};
use super::i2cseq::I2cSeq;
use super::irq::SimIrqLines;
use super::sensor::Mt9p006;
use super::{InspectionLimits, push_bounded, trim_to};
use crate::frameno::FrameNo;
use crate::hw::irq::IrqKind;
use crate::hw::regmap::{
    self, CmdSeqMuxStatus, PORTS, SEQ_PAGES, cmdseq, cmprs, ext, global, sensor, status,
};

/// Register writes (and I²C transactions) remembered for inspection by default.
pub const HISTORY_LEN: usize = 1 << 20;

/// How a register write reached its target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum WriteVia {
    /// Directly from the CPU.
    Cpu,
    /// From a command-sequencer page at the frame sync of `frame` of `port`.
    Page { port: usize, frame: FrameNo },
    /// From the command sequencer, at once (ASAP or just-missed page).
    Asap { port: usize },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RegWrite {
    pub time_ns: u64,
    pub target: u32,
    pub data: u32,
    pub via: WriteVia,
}

/// An I²C transaction as it completed: when, during which frame, and what was sent.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct I2cDelivery {
    pub time_ns: u64,
    pub port: usize,
    /// The port's frame when the stop condition went out (the sensor latches it at the next
    /// frame start).
    pub port_frame: FrameNo,
    /// The I²C sequencer's own frame (the page being sent, or the ASAP queue).
    pub i2c_frame: FrameNo,
    pub slave: u8,
    pub payload: Vec<u8>,
}

pub struct PortState {
    pub connected: bool,
    /// Full frame counter (the hardware shows 4 bits of it).
    pub frame: FrameNo,
    /// Frame-sync period in 10 ns units (0 stopped).
    pub period: u32,
    pub delay: u32,
    pub next_sync_ns: Option<u64>,
    pub last_sync_ns: u64,
    pub cmdseq: CmdSeq,
    pub i2c: I2cSeq,
    pub sensor: Mt9p006,
}

impl PortState {
    fn new(connected: bool) -> Self {
        PortState {
            connected,
            frame: FrameNo(0),
            period: 0,
            delay: 0,
            next_sync_ns: None,
            last_sync_ns: 0,
            cmdseq: CmdSeq::new(),
            i2c: I2cSeq::new(),
            sensor: Mt9p006::new(),
        }
    }
}

pub struct Fpga {
    /// Simulated time processed up to (ns since start).
    pub now_ns: u64,
    pub ports: Vec<PortState>,
    regfile: Vec<u32>,
    /// The buffer a frame sync's command page is taken into (swapped with the page's).
    page_buffer: Vec<Command>,
    /// Commands a sequencer write sends at once (ASAP, the reader's page), reused.
    asap_buffer: Vec<Command>,
    pub history: VecDeque<RegWrite>,
    /// I²C transactions as they completed on the buses.
    pub i2c_log: VecDeque<I2cDelivery>,
    /// How long `history`, `i2c_log` and the sensors' captured settings are.
    inspection: InspectionLimits,
    /// Wall-clock (or fixed, when stepped) microseconds at simulated time zero.
    epoch_us: u64,
    mux_seq: u32,
    irq: Arc<SimIrqLines>,
    /// Set when a write changed the sync timing (the free-running clock must re-plan).
    pub timing_changed: bool,
    /// Compressor channels, circular buffers and histograms (`sim::compressor`).
    pub image: ImagePath,
    /// The tile-processor device (`sim::tileproc`), once its memory is attached.
    pub tileproc: Option<super::tileproc::TileProcessor>,
}

const PERIOD_UNIT_NS: u64 = 10;

impl Fpga {
    pub fn new(connected_ports: usize, epoch_us: u64, irq: Arc<SimIrqLines>) -> Self {
        Fpga {
            now_ns: 0,
            ports: (0..PORTS)
                .map(|p| PortState::new(p < connected_ports))
                .collect(),
            regfile: vec![0; regmap::REGS_BYTES / 4],
            history: VecDeque::new(),
            // Swapped with the page being sent: as large as a page can be (see `CmdSeq`).
            page_buffer: Vec::with_capacity(crate::hw::regmap::SEQ_PAGE_WORDS),
            asap_buffer: Vec::with_capacity(crate::hw::regmap::SEQ_PAGE_WORDS),
            i2c_log: VecDeque::new(),
            inspection: InspectionLimits::default(),
            epoch_us,
            mux_seq: 0,
            irq,
            timing_changed: false,
            image: ImagePath::default(),
            tileproc: None,
        }
    }

    pub fn timestamp_us(&self, time_ns: u64) -> u64 {
        self.epoch_us + time_ns / 1000
    }

    // ---- time ----------------------------------------------------------------------------

    /// Earliest pending event: a frame sync, an I²C transaction completing or a compressor
    /// step (data chunk or frame done).
    pub fn next_event_ns(&self) -> Option<u64> {
        self.ports
            .iter()
            .flat_map(|p| [p.next_sync_ns, p.i2c.next_event()])
            .flatten()
            .chain(self.image.next_event_ns())
            .chain(self.tileproc.as_ref().and_then(|t| t.next_event_ns()))
            .min()
    }

    pub fn next_sync_ns(&self) -> Option<u64> {
        self.ports.iter().filter_map(|p| p.next_sync_ns).min()
    }

    /// Processes every event up to and including `t`, in time order (at equal times frame
    /// syncs first, in port order, then I²C completions), then sets the clock to `t`.
    pub fn advance_to(&mut self, t: u64) {
        while let Some(next) = self.next_event_ns().filter(|&n| n <= t) {
            self.now_ns = self.now_ns.max(next);
            for port in 0..PORTS {
                if self.ports[port].next_sync_ns == Some(next) {
                    self.frame_sync(port, next);
                }
            }
            for port in 0..PORTS {
                if self.ports[port].i2c.next_event() == Some(next) {
                    self.i2c_complete(port, next);
                }
            }
            if self.image.next_event_ns() == Some(next) {
                let epoch_us = self.epoch_us;
                self.image.process(next, t, |t| epoch_us + t / 1000);
            }
            if let Some(tp) = self.tileproc.as_mut() {
                if tp.next_event_ns() == Some(next) {
                    tp.process(next);
                }
            }
        }
        self.now_ns = self.now_ns.max(t);
    }

    fn frame_sync(&mut self, port: usize, t: u64) {
        let p = &mut self.ports[port];
        p.frame += 1;
        p.last_sync_ns = t;
        p.next_sync_ns = if p.period >= 256 {
            Some(t + p.period as u64 * PERIOD_UNIT_NS)
        } else {
            None // single trigger or stopped
        };
        let frame = p.frame;
        p.sensor.start_frame(frame, t);
        let mut page = std::mem::take(&mut self.page_buffer);
        p.cmdseq.take_page(frame, &mut page);
        for command in &page {
            self.write_word(command.target, command.data, WriteVia::Page { port, frame });
        }
        self.page_buffer = page;
        // The compressor acts on its registers as the page for this frame left them.
        if let Some(settings) = self.ports[port].sensor.latest().cloned() {
            let base = cmprs::base(port);
            let sensor_base = sensor::base(port);
            let regs = CompressorRegs {
                control: self.regfile[(base + cmprs::CONTROL) as usize],
                format: self.regfile[(base + cmprs::FORMAT) as usize],
                hist_window: [
                    self.regfile[(sensor_base + sensor::HIST_LT0) as usize],
                    self.regfile[(sensor_base + sensor::HIST_WH0) as usize],
                ],
            };
            let period_ns = self.ports[port].period as u64 * PERIOD_UNIT_NS;
            let timestamp_us = self.timestamp_us(t);
            self.image
                .frame_sync(port, t, period_ns, timestamp_us, &settings, regs);
        }
        let p = &mut self.ports[port];
        p.i2c.on_frame_sync(t, frame);
        if p.cmdseq.irq_enabled {
            self.irq.raise(IrqKind::FrameSync(port));
        }
        self.mux_seq = self.mux_seq.wrapping_add(1);
    }

    fn i2c_complete(&mut self, port: usize, t: u64) {
        let p = &mut self.ports[port];
        if let Some(tx) = p.i2c.complete() {
            if tx.slave == crate::hw::mt9p006::I2C_ADDRESS {
                p.sensor.i2c_write(p.frame, tx.payload.as_slice());
            }
            if self.inspection.i2c_transactions > 0 {
                let delivery = I2cDelivery {
                    time_ns: t,
                    port,
                    port_frame: p.frame,
                    i2c_frame: p.i2c.frame,
                    slave: tx.slave,
                    payload: tx.payload.as_slice().to_vec(),
                };
                push_bounded(
                    &mut self.i2c_log,
                    self.inspection.i2c_transactions,
                    delivery,
                );
            }
        }
        let p = &mut self.ports[port];
        p.i2c.try_start(t, p.frame);
    }

    // ---- registers -----------------------------------------------------------------------

    fn record(&mut self, target: u32, data: u32, via: WriteVia) {
        let write = RegWrite {
            time_ns: self.now_ns,
            target,
            data,
            via,
        };
        push_bounded(&mut self.history, self.inspection.register_writes, write);
    }

    pub fn set_inspection_limits(&mut self, limits: InspectionLimits) {
        self.inspection = limits;
        trim_to(&mut self.history, limits.register_writes);
        trim_to(&mut self.i2c_log, limits.i2c_transactions);
        for port in &mut self.ports {
            port.sensor.set_captured_limit(limits.captured_frames);
        }
    }

    /// A write to word address `word`, from the CPU or from a sequencer.
    pub fn write_word(&mut self, word: u32, value: u32, via: WriteVia) {
        let word = word & regmap::WORD_ADDR_MASK;
        if let Some((port, loc)) = Self::cmdseq_location(word) {
            // Recorded too: the bus writes that built each command (address, then data).
            self.record(word, value, via);
            let frame = self.ports[port].frame;
            // A buffer kept with room, so sending ASAP commands does not allocate (only a
            // command that writes the sequencer itself, nested here, finds it taken).
            let mut now = std::mem::take(&mut self.asap_buffer);
            self.ports[port].cmdseq.write(loc, value, frame, &mut now);
            for command in now.drain(..) {
                self.write_word(command.target, command.data, WriteVia::Asap { port });
            }
            self.asap_buffer = now;
            return;
        }
        if let Some((port, loc)) = Self::sensor_location(word) {
            match loc {
                sensor::I2C_CTRL => {
                    self.ports[port].i2c.control(value);
                    let (now, p) = (self.now_ns, &mut self.ports[port]);
                    p.i2c.try_start(now, p.frame);
                    self.record(word, value, via);
                    return;
                }
                l if (sensor::I2C_ABS..sensor::I2C_ABS + SEQ_PAGES).contains(&l) => {
                    self.i2c_word(port, l - sensor::I2C_ABS, false, value);
                    return;
                }
                l if (sensor::I2C_REL..sensor::I2C_REL + SEQ_PAGES).contains(&l) => {
                    self.i2c_word(port, l - sensor::I2C_REL, true, value);
                    return;
                }
                _ => {}
            }
        }
        if super::tileproc::TileProcessor::decodes(word) {
            let now = self.now_ns;
            if let Some(tp) = self.tileproc.as_mut() {
                tp.write(word, value, now);
            }
            self.record(word, value, via);
            return;
        }
        match word {
            global::TRIG_PERIOD => {
                for port in 0..PORTS {
                    self.set_period(port, value);
                }
            }
            w if (global::trig_delay(0)..global::trig_delay(PORTS)).contains(&w) => {
                self.ports[(w - global::trig_delay(0)) as usize].delay = value;
            }
            w if (0x800..0x840).contains(&w) => return, // read-only status block
            w if (cmprs::base(0)..cmprs::base(PORTS)).contains(&w) => {
                let rel = w - cmprs::base(0);
                self.image
                    .on_write((rel / 0x10) as usize, rel % 0x10, value);
            }
            _ => {}
        }
        if let Some((port, reg)) = Self::ext_location(word) {
            match reg {
                ext::FRAME_PERIOD => self.set_period(port, value),
                ext::CMDSEQ_ERRORS => self.ports[port].cmdseq.errors = Default::default(),
                ext::I2C_ERRORS => self.ports[port].i2c.errors = Default::default(),
                ext::I2C_LATE => self.ports[port].i2c.late_advances = 0,
                _ => {}
            }
        }
        self.regfile[word as usize] = value;
        self.record(word, value, via);
    }

    fn i2c_word(&mut self, port: usize, page: u32, relative: bool, value: u32) {
        let now = self.now_ns;
        let p = &mut self.ports[port];
        p.i2c.write(page, relative, value);
        p.i2c.try_start(now, p.frame);
    }

    fn set_period(&mut self, port: usize, value: u32) {
        let now = self.now_ns;
        let p = &mut self.ports[port];
        if !p.connected {
            return;
        }
        match value {
            0 => p.next_sync_ns = None,
            1 => p.next_sync_ns = Some(now + p.delay as u64 * PERIOD_UNIT_NS),
            2..=255 => return, // pulse width setting, no timing change
            _ => {
                let period = value as u64 * PERIOD_UNIT_NS;
                // A running generator keeps its phase; a stopped one starts one period from now.
                let next = if p.period >= 256 && p.next_sync_ns.is_some() {
                    (p.last_sync_ns + period).max(now)
                } else {
                    now + period + p.delay as u64 * PERIOD_UNIT_NS
                };
                p.next_sync_ns = Some(next);
            }
        }
        p.period = value;
        self.timing_changed = true;
    }

    pub fn read_word(&self, word: u32) -> u32 {
        let word = word & regmap::WORD_ADDR_MASK;
        if word == status::CMDSEQMUX {
            let frames = [0, 1, 2, 3].map(|p| self.ports[p].frame.get());
            let mut pending = 0;
            let mut mask = 0;
            for (port, p) in self.ports.iter().enumerate() {
                pending |= (p.cmdseq.irq_pending as u32) << port;
                mask |= (p.cmdseq.irq_enabled as u32) << port;
            }
            return CmdSeqMuxStatus::encode(frames, pending, mask, self.mux_seq).0;
        }
        if let Some(value) = self.image.read_status(word) {
            return value;
        }
        if let Some(port) = (0..PORTS).find(|&p| status::i2c(p) == word) {
            let i2c = &self.ports[port].i2c;
            return regmap::i2c::Status::encode(i2c.frame.get(), i2c.busy(), false).0;
        }
        if super::tileproc::TileProcessor::decodes(word) {
            return self.tileproc.as_ref().map_or(0, |tp| tp.read(word));
        }
        match word {
            ext::ID => return (ext::ID_MAGIC << 16) | 1,
            ext::CAPS => {
                let tile = self.tileproc.as_ref().is_some_and(|tp| tp.config.present);
                return ext::CAP_SIMULATED | if tile { ext::CAP_TILE_PROCESSOR } else { 0 };
            }
            global::RTC_USEC => return (self.timestamp_us(self.now_ns) % 1_000_000) as u32,
            global::RTC_SEC_SET => return (self.timestamp_us(self.now_ns) / 1_000_000) as u32,
            _ => {}
        }
        if let Some((port, reg)) = Self::ext_location(word) {
            let p = &self.ports[port];
            let sync_us = self.timestamp_us(p.last_sync_ns);
            match reg {
                ext::FRAME_PERIOD => return p.period,
                ext::FRAME_COUNT => return p.frame.get(),
                ext::SYNC_SEC => return (sync_us / 1_000_000) as u32,
                ext::SYNC_USEC => return (sync_us % 1_000_000) as u32,
                ext::CMDSEQ_ERRORS => return p.cmdseq.errors.0,
                ext::I2C_ERRORS => return p.i2c.errors.0,
                ext::I2C_LATE => return p.i2c.late_advances,
                ext::CHUNK_POINTER | ext::CMPRS_FRAME => {
                    if let Some(value) = self.image.read_progress(port, reg) {
                        return value;
                    }
                }
                _ => {}
            }
        }
        self.regfile[word as usize]
    }

    fn cmdseq_location(word: u32) -> Option<(usize, u32)> {
        let first = cmdseq::base(0);
        (first..cmdseq::base(PORTS)).contains(&word).then(|| {
            let rel = word - first;
            ((rel / 0x20) as usize, rel % 0x20)
        })
    }

    fn sensor_location(word: u32) -> Option<(usize, u32)> {
        let first = sensor::base(0);
        (first..sensor::base(PORTS)).contains(&word).then(|| {
            let rel = word - first;
            ((rel / 0x40) as usize, rel % 0x40)
        })
    }

    fn ext_location(word: u32) -> Option<(usize, u32)> {
        let first = ext::port_base(0);
        (first..ext::port_base(PORTS)).contains(&word).then(|| {
            let rel = word - first;
            ((rel / 0x10) as usize, rel % 0x10)
        })
    }
}
