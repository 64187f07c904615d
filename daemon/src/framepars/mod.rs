//! Frame parameters: per port, the parameters of this frame and the 15 ahead, changed by
//! atomic transactions aimed at a chosen frame, and turned into command- and I²C-sequencer
//! writes by onchange functions so that each change takes effect on exactly that frame.
//!
//! - [`params`]: the parameter table, onchange functions and their latencies;
//! - [`ring`]: the 16 pages with `mod`/`modsince` bitfields;
//! - [`functions`]: what each onchange function programs (generic part) and
//!   [`sensor`]: the sensor-specific part (MT9P006);
//! - [`past`]: what was in effect for the last 2048 frames;
//! - [`waiters`]: waiting for a frame from async or blocking code.
//!
//! Semantics follow Elphel's `framepars` driver, with its known weaknesses fixed: every error
//! has its own type (too late — with the earliest frame still possible —, too early, unknown,
//! read-only, out of range); a late write is refused, never silently moved to "now"; and
//! frames beyond the ring's reach wait in a pending queue instead of being refused.
//!
//! Locking: a port's [`PortParams`] lives behind one mutex shared by the frame thread (which
//! advances it at each frame sync) and the servers (which apply transactions). Everything done
//! under the lock is bounded CPU work — at most 16 pages and the functions due — and no I/O
//! other than register writes.

pub mod functions;
pub mod params;
pub mod past;
pub mod recorder;
pub mod ring;
pub mod sensor;
pub mod waiters;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use thiserror::Error;

use crate::hw::mt9p006::TriggerMode;
use crate::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use params::{FRAME_PARAMS, GLOBAL_PARAMS, ParamDef, ParamId, ParamTable, g, p};
use past::{PastError, PastFrame, PastRing};
use ring::{PAGES, Ring};
use sensor::Sensor;
use waiters::{FrameClock, FrameTick};

/// Most writes one transaction may carry.
pub const MAX_WRITES: usize = 256;
/// Transactions that may wait in the pending queue, per port.
pub const MAX_PENDING: usize = 4096;
/// How far ahead a transaction may be aimed (about 9 hours at 30 fps).
pub const MAX_FUTURE_FRAMES: u32 = 1_000_000;

/// What the functions need from the sequencers (the real drivers, or a recorder in benches).
pub trait Sequencers: Send {
    fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError>;
    fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError>;
    /// The hardware's current frame (reads it).
    fn hardware_frame(&mut self) -> Result<u32, SeqError>;
    /// The hardware frame as last read (no register access).
    fn known_frame(&self) -> u32;
    /// The farthest frame whose I²C page can be written without aliasing (the I²C sequencer
    /// may lag the port's frame).
    fn i2c_reach(&mut self) -> Result<u32, SeqError>;
    fn port(&self) -> usize;
}

impl Sequencers for PortSequencers {
    fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        PortSequencers::command(self, target, register, data)
    }
    fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError> {
        PortSequencers::i2c(self, target, index, payload)
    }
    fn hardware_frame(&mut self) -> Result<u32, SeqError> {
        self.read_frame()
    }
    fn known_frame(&self) -> u32 {
        self.frame()
    }
    fn i2c_reach(&mut self) -> Result<u32, SeqError> {
        PortSequencers::i2c_reach(self)
    }
    fn port(&self) -> usize {
        PortSequencers::port(self)
    }
}

/// A bit-field inside a parameter: `width` bits starting at bit `start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitField {
    pub start: u8,
    pub width: u8,
}

/// One parameter write of a transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamWrite {
    pub id: ParamId,
    pub value: u32,
    /// Update only these bits (the value is shifted into place).
    pub field: Option<BitField>,
    /// Treat as a change even if the value is unchanged (re-runs the functions).
    pub force_new: bool,
    /// Only this frame: later frames keep what they had.
    pub just_this: bool,
}

impl ParamWrite {
    pub fn new(id: ParamId, value: u32) -> Self {
        ParamWrite {
            id,
            value,
            field: None,
            force_new: false,
            just_this: false,
        }
    }
}

/// Which frame a transaction is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetFrame {
    Absolute(u32),
    /// Frames after the current one.
    Relative(u32),
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TxnError {
    #[error(
        "frame {frame} is too late: the earliest frame these parameters can still reach is {earliest}"
    )]
    TooLate { frame: u32, earliest: u32 },
    #[error(
        "frame {frame} is too far ahead (at most {max_ahead} frames after the current frame {current})"
    )]
    TooEarly {
        frame: u32,
        current: u32,
        max_ahead: u32,
    },
    #[error("unknown parameter {0}")]
    UnknownParameter(String),
    #[error("parameter {name} is read-only")]
    ReadOnly { name: String },
    #[error("value {value} is out of range for {name} (valid: {valid})")]
    OutOfRange {
        name: String,
        value: u32,
        valid: String,
    },
    #[error("bit field {start}+{width} does not fit in 32 bits")]
    BadBitField { start: u8, width: u8 },
    #[error("a transaction carries at most {max} writes, got {got}")]
    TooManyWrites { got: usize, max: usize },
    #[error("the pending queue of port {port} is full ({max} transactions)")]
    QueueFull { port: usize, max: usize },
    #[error("hardware: {0}")]
    Hardware(String),
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GetError {
    #[error("unknown parameter {0}")]
    UnknownParameter(String),
    #[error(transparent)]
    Past(#[from] PastError),
    #[error("parameter {name} is not kept for past frames")]
    NotKept { name: String },
}

/// Where a transaction went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// Into the ring, for this frame.
    InRing { frame: u32 },
    /// Into the pending queue; it enters the ring when its frame comes within reach.
    Queued { frame: u32 },
}

impl Applied {
    pub fn frame(self) -> u32 {
        match self {
            Applied::InRing { frame } | Applied::Queued { frame } => frame,
        }
    }
}

/// Counters of one port.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub transactions: u64,
    pub missed_syncs: u64,
    /// Sequencer writes that reached the FPGA after their frame had started.
    pub late: u64,
    /// Sequencer writes refused by the driver (page full and the like).
    pub sequencer_errors: u64,
    /// Frames whose exposure had to share a latched shutter width with a neighbour.
    pub exposure_conflicts: u64,
    pub functions_run: u64,
}

struct PendingTxn {
    writes: Vec<ParamWrite>,
}

/// Parameters of one port.
pub struct PortParams<S: Sequencers = PortSequencers> {
    port: usize,
    ring: Ring,
    past: PastRing,
    /// Transactions for frames beyond the ring, by extended (64-bit) frame number.
    pending: BTreeMap<u64, Vec<PendingTxn>>,
    pending_count: usize,
    /// `ring.this()` extended to 64 bits (frame numbers wrap; the queue's order must not).
    this_ext: u64,
    /// Set while programming everything at start-up: the shadows do not know the sensor yet.
    force_sensor_writes: bool,
    globals: [u32; GLOBAL_PARAMS],
    seq: S,
    sensor: Box<dyn Sensor>,
    stats: Stats,
    /// Per page: sensor registers the user wrote raw (SENSOR_REG_xx) into that frame.
    raw_sensor_writes: [[u64; 4]; PAGES as usize],
    /// Per page: the exposure target whose shutter width went into that I²C page.
    exposure_pages: [Option<(u32, u32)>; PAGES as usize],
    scratch: Vec<sensor::RegisterWrite>,
}

fn defaults() -> [u32; FRAME_PARAMS] {
    let mut values = [0u32; FRAME_PARAMS];
    for def in ParamTable::get()
        .defs()
        .iter()
        .filter(|d| !d.id.is_global())
    {
        values[def.id.index()] = def.default;
    }
    values
}

fn merge(old: u32, write: &ParamWrite) -> u32 {
    match write.field {
        None => write.value,
        Some(BitField { start, width }) => {
            let mask = if width >= 32 {
                u32::MAX
            } else {
                ((1u32 << width) - 1) << start
            };
            (old & !mask) | ((write.value << start) & mask)
        }
    }
}

impl<S: Sequencers> PortParams<S> {
    /// A port whose current frame is `this`, with the table's defaults everywhere.
    pub fn new(seq: S, this: u32) -> Self {
        let mut globals = [0; GLOBAL_PARAMS];
        for def in ParamTable::get().defs().iter().filter(|d| d.id.is_global()) {
            globals[def.id.index()] = def.default;
        }
        let mut ring = Ring::new(this, defaults());
        let sensor: Box<dyn Sensor> = Box::new(sensor::Mt9p006);
        for ahead in 0..PAGES {
            ring.set_page_value(this.wrapping_add(ahead), p::SENSOR.index(), sensor.code());
        }
        // The frame running now is the first past frame (its timestamp is unknown).
        let mut past = PastRing::new();
        past.save(this, ring.page(this), 0);
        PortParams {
            port: seq.port(),
            ring,
            past,
            pending: BTreeMap::new(),
            pending_count: 0,
            this_ext: this as u64,
            force_sensor_writes: false,
            globals,
            seq,
            sensor,
            stats: Stats::default(),
            raw_sensor_writes: [[0; 4]; PAGES as usize],
            exposure_pages: [None; PAGES as usize],
            scratch: Vec::with_capacity(16),
        }
    }

    pub fn port(&self) -> usize {
        self.port
    }

    pub fn this_frame(&self) -> u32 {
        self.ring.this()
    }

    pub fn stats(&self) -> Stats {
        self.stats
    }

    pub fn sequencers(&mut self) -> &mut S {
        &mut self.seq
    }

    pub fn pending_transactions(&self) -> usize {
        self.pending_count
    }

    /// Replaces the defaults with start-up values, in every page (validated like a
    /// transaction; nothing is programmed yet — [`Self::program_all`] does that).
    pub fn set_initial(&mut self, writes: &[ParamWrite]) -> Result<(), TxnError> {
        for write in writes {
            self.check_write(write)?;
        }
        let this = self.ring.this();
        for write in writes {
            if write.id.is_global() {
                let index = write.id.index();
                self.globals[index] = merge(self.globals[index], write);
            } else {
                let index = write.id.index();
                let value = merge(self.ring.value(this, index), write);
                self.ring.write(this, index, value, 0, true);
            }
        }
        let page = self.ring.page(this);
        self.past.save(this, page, 0);
        Ok(())
    }

    /// Programs the hardware for the whole current state: every function for the current
    /// frame, with every sensor register written (the shadows start unknown). Called once
    /// after the sequencers are initialised.
    pub fn program_all(&mut self) {
        let frame = self.ring.this();
        let all = params::FUNCTIONS.iter().fold(0, |m, f| m | f.bit());
        // Settings programmed now reach the sensor up to two frames later (the exposure
        // pipeline): the compressor starts when the first frame has all of them, so the first
        // image served already is what was asked for.
        let run = self.ring.value(frame, p::COMPRESSOR_RUN.index());
        if run != 0 {
            let start = frame.wrapping_add(3);
            let compctl = params::Function::CompCtl.bit();
            self.ring
                .write(frame, p::COMPRESSOR_RUN.index(), 0, 0, true);
            self.ring
                .write(start, p::COMPRESSOR_RUN.index(), run, compctl, true);
        }
        self.force_sensor_writes = true;
        self.run_functions(frame, all);
        self.force_sensor_writes = false;
        // The current frame's record now has its derived values too.
        let page = self.ring.page(frame);
        self.past.save(frame, page, 0);
        self.process();
    }

    /// Key of `frame` (at or after the current frame) in the pending queue.
    fn pending_key(&self, frame: u32) -> u64 {
        let ahead = frame.wrapping_sub(self.ring.this()) as i32 as i64;
        (self.this_ext as i64 + ahead).max(0) as u64
    }

    /// Trigger mode of a frame in the ring.
    fn trigger_mode_in(&self, frame: u32) -> TriggerMode {
        params::trigger_mode(self.ring.value(frame, p::TRIG.index()))
    }

    fn check_write(&self, write: &ParamWrite) -> Result<&'static ParamDef, TxnError> {
        let table = ParamTable::get();
        let def = table
            .def(write.id)
            .ok_or_else(|| TxnError::UnknownParameter(format!("{:#x}", write.id.0)))?;
        if def.read_only {
            return Err(TxnError::ReadOnly {
                name: def.name.clone(),
            });
        }
        if let Some(BitField { start, width }) = write.field {
            if width == 0 || start as u32 + width as u32 > 32 {
                return Err(TxnError::BadBitField { start, width });
            }
            let max = if width >= 32 {
                u32::MAX
            } else {
                (1u32 << width) - 1
            };
            if write.value > max {
                return Err(TxnError::OutOfRange {
                    name: def.name.clone(),
                    value: write.value,
                    valid: format!("0..{max} for a {width}-bit field"),
                });
            }
        } else if !def.valid.accepts(write.value) {
            return Err(TxnError::OutOfRange {
                name: def.name.clone(),
                value: write.value,
                valid: def.valid.to_string(),
            });
        }
        Ok(def)
    }

    /// Validates a transaction exactly as [`Self::apply`] does, without applying anything:
    /// the frame it would go to, or the error. Lets a caller check the transactions of several
    /// ports (all locked) before applying any of them.
    pub fn check(&mut self, target: TargetFrame, writes: &[ParamWrite]) -> Result<u32, TxnError> {
        let (frame, this, frame_writes) = self.validate(target, writes)?;
        Ok(if frame_writes { frame } else { this })
    }

    /// Applies a transaction: all writes, atomically, to one frame — or none of them.
    pub fn apply(
        &mut self,
        target: TargetFrame,
        writes: &[ParamWrite],
    ) -> Result<Applied, TxnError> {
        let (frame, this, frame_writes) = self.validate(target, writes)?;
        self.commit(frame, this, frame_writes, writes)
    }

    /// The checks of a transaction: (target frame, current frame, whether it writes frame
    /// parameters).
    fn validate(
        &mut self,
        target: TargetFrame,
        writes: &[ParamWrite],
    ) -> Result<(u32, u32, bool), TxnError> {
        if writes.len() > MAX_WRITES {
            return Err(TxnError::TooManyWrites {
                got: writes.len(),
                max: MAX_WRITES,
            });
        }
        // The hardware may already be a frame further than the ring (the frame thread has not
        // run yet): validate against whichever is later.
        let hw_frame = self
            .seq
            .hardware_frame()
            .map_err(|e| TxnError::Hardware(e.to_string()))?;
        let this = if hw_frame.wrapping_sub(self.ring.this()) as i32 > 0 {
            hw_frame
        } else {
            self.ring.this()
        };
        let frame = match target {
            TargetFrame::Absolute(frame) => frame,
            TargetFrame::Relative(n) => this.wrapping_add(n),
        };
        let mut functions = 0;
        let mut frame_writes = false;
        let mut new_trig = None;
        for write in writes {
            let def = self.check_write(write)?;
            if !write.id.is_global() {
                frame_writes = true;
                functions |= def.functions;
                if write.id == p::TRIG {
                    new_trig = Some(write.value);
                }
            }
            // Merged bit fields must still be valid values.
            if write.field.is_some() {
                let old = self.current_value(write.id, frame);
                let merged = merge(old, write);
                if !def.valid.accepts(merged) {
                    return Err(TxnError::OutOfRange {
                        name: def.name.clone(),
                        value: merged,
                        valid: def.valid.to_string(),
                    });
                }
            }
        }
        if frame_writes {
            let ahead = frame.wrapping_sub(this) as i32 as i64;
            let latency_at = |f: u32| {
                let trig = new_trig.unwrap_or_else(|| self.value_at_or_after(f, p::TRIG));
                ParamTable::max_latency(functions, params::trigger_mode(trig)) as i64
            };
            if ahead < 1 + latency_at(frame) {
                // The earliest frame is the first whose own latency it can still meet.
                let earliest = (1..)
                    .map(|a| this.wrapping_add(a))
                    .find(|&f| f.wrapping_sub(this) as i64 > latency_at(f))
                    .unwrap_or(this);
                return Err(TxnError::TooLate { frame, earliest });
            }
            if ahead > MAX_FUTURE_FRAMES as i64 {
                return Err(TxnError::TooEarly {
                    frame,
                    current: this,
                    max_ahead: MAX_FUTURE_FRAMES,
                });
            }
            if !self.ring.in_ring(frame) && self.pending_count >= MAX_PENDING {
                return Err(TxnError::QueueFull {
                    port: self.port,
                    max: MAX_PENDING,
                });
            }
        }
        Ok((frame, this, frame_writes))
    }

    /// Applies a validated transaction: from here on nothing can fail.
    fn commit(
        &mut self,
        frame: u32,
        this: u32,
        frame_writes: bool,
        writes: &[ParamWrite],
    ) -> Result<Applied, TxnError> {
        self.stats.transactions += 1;
        for write in writes.iter().filter(|w| w.id.is_global()) {
            let index = write.id.index();
            self.globals[index] = merge(self.globals[index], write);
        }
        if !frame_writes {
            return Ok(Applied::InRing { frame: this });
        }
        let frame_writes: Vec<ParamWrite> = writes
            .iter()
            .filter(|w| !w.id.is_global())
            .copied()
            .collect();
        if self.ring.in_ring(frame) {
            self.write_in_ring(frame, &frame_writes);
            self.process();
            Ok(Applied::InRing { frame })
        } else {
            let key = self.pending_key(frame);
            self.pending.entry(key).or_default().push(PendingTxn {
                writes: frame_writes,
            });
            self.pending_count += 1;
            Ok(Applied::Queued { frame })
        }
    }

    /// The value a parameter has (or will have, as far as known now) at `frame`.
    fn current_value(&self, id: ParamId, frame: u32) -> u32 {
        if id.is_global() {
            return self.globals[id.index()];
        }
        self.value_at_or_after(frame, id)
    }

    /// Value in the ring page of `frame`, or of the farthest page for frames beyond it
    /// (pending writes not included).
    fn value_at_or_after(&self, frame: u32, id: ParamId) -> u32 {
        let frame = if self.ring.in_ring(frame) {
            frame
        } else if self.ring.ahead(frame) < 0 {
            self.ring.this()
        } else {
            self.ring.this().wrapping_add(PAGES - 1)
        };
        self.ring.value(frame, id.index())
    }

    fn write_in_ring(&mut self, frame: u32, writes: &[ParamWrite]) {
        let table = ParamTable::get();
        let page = (frame % PAGES) as usize;
        for write in writes {
            let index = write.id.index();
            let old = self.ring.value(frame, index);
            let new = merge(old, write);
            // An unchanged value needs no hardware work, but it is still this frame's own
            // write: a later write to an earlier frame must not propagate over it.
            let functions = if new == old && !write.force_new {
                0
            } else {
                table.functions(write.id)
            };
            if (p::SENSOR_REGS as usize..p::SENSOR_REGS as usize + 256).contains(&index) {
                let register = index - p::SENSOR_REGS as usize;
                self.raw_sensor_writes[page][register / 64] |= 1 << (register % 64);
            }
            if write.just_this {
                let next = frame.wrapping_add(1);
                let restore = if self.ring.in_ring(next) {
                    (!self.ring.page(next).modified.contains(index))
                        .then(|| self.ring.value(next, index))
                } else {
                    Some(old)
                };
                self.ring.write(frame, index, new, functions, false);
                match restore {
                    Some(value) if self.ring.in_ring(next) => {
                        self.ring.write(next, index, value, functions, false);
                    }
                    Some(value) => {
                        let mut restore = ParamWrite::new(write.id, value);
                        restore.force_new = true;
                        let key = self.pending_key(next);
                        self.pending.entry(key).or_default().push(PendingTxn {
                            writes: vec![restore],
                        });
                        self.pending_count += 1;
                    }
                    None => {}
                }
            } else {
                self.ring.write(frame, index, new, functions, true);
            }
            if write.id == p::TRIG && functions != 0 {
                // A new trigger mode moves which latch each later frame's exposure lands in:
                // widths already queued for the old mapping now sit in other frames' latches,
                // so every later frame in that mode sends its exposure again (after them).
                self.ring
                    .add_functions_after(frame, index, params::Function::Exposure.bit());
            }
        }
    }

    /// The frame thread's work at a frame sync: frame `hw_frame` has started at
    /// `timestamp_us`. Catches up over syncs it missed, saves the past, lets pending
    /// transactions into the ring, and runs the functions that are due.
    pub fn on_frame_sync(&mut self, hw_frame: u32, timestamp_us: u64) -> FrameTick {
        while hw_frame.wrapping_sub(self.ring.this()) as i32 > 0 {
            let finished = self.ring.this();
            // Functions never programmed for the finished frame: do what they would have done
            // now, late, so later frames are right.
            let leftover = self.ring.functions(finished);
            if leftover != 0 {
                self.ring.take_functions(finished, leftover);
                self.run_functions(finished, leftover);
            }
            self.ring.advance();
            self.this_ext += 1;
            let recycled = (finished % PAGES) as usize;
            self.raw_sensor_writes[recycled] = [0; 4];
            self.exposure_pages[recycled] = None;
            let this = self.ring.this();
            // Queued transactions whose frame has come within reach enter the ring, in order.
            let farthest_key = self.this_ext + PAGES as u64 - 1;
            while let Some(entry) = self.pending.first_entry() {
                if *entry.key() > farthest_key {
                    break;
                }
                let key = *entry.key();
                let txns = entry.remove();
                self.pending_count -= txns.len();
                let frame = this.wrapping_add((key - self.this_ext) as u32);
                for txn in txns {
                    self.write_in_ring(frame, &txn.writes);
                }
            }
            let caught_up = this == hw_frame;
            if !caught_up {
                self.stats.missed_syncs += 1;
            }
            let page = self.ring.page(this);
            self.past
                .save(this, page, if caught_up { timestamp_us } else { 0 });
        }
        self.globals[g::THIS_FRAME.index()] = self.ring.this();
        self.process();
        self.publish_stats();
        FrameTick {
            frame: self.ring.this(),
            timestamp_us,
        }
    }

    fn publish_stats(&mut self) {
        let clamp = |v: u64| v.min(u32::MAX as u64) as u32;
        self.globals[g::MISSED_SYNCS.index()] = clamp(self.stats.missed_syncs);
        self.globals[g::LATE_COMMANDS.index()] = clamp(self.stats.late);
        self.globals[g::PENDING.index()] = self.pending_count as u32;
        self.globals[g::CONFLICTS.index()] = clamp(self.stats.exposure_conflicts);
    }

    /// Runs every pending function whose earliest sequencer page is within the programming
    /// window (the next frame plus G_MAXAHEAD frames of margin), frames in order, functions in
    /// bit order. A frame where nothing changed costs a check of a 16-bit summary.
    fn process(&mut self) {
        if !self.ring.has_pending_functions() {
            return;
        }
        let this = self.ring.this();
        let horizon = this.wrapping_add(1 + self.globals[g::MAXAHEAD.index()]);
        // I²C pages beyond the I²C sequencer's reach wait (a lagging I²C sequencer would send
        // them a lap early); on a read error, assume it keeps up with the port.
        let i2c_reach = self
            .seq
            .i2c_reach()
            .unwrap_or_else(|_| this.wrapping_add(ring::PAGES - 2));
        let mut frames = [0u32; PAGES as usize];
        let mut count = 0;
        for frame in self.ring.frames_with_functions() {
            frames[count] = frame;
            count += 1;
        }
        for &frame in &frames[..count] {
            let mode = params::trigger_mode(self.ring.value(frame, p::TRIG.index()));
            let pending = self.ring.functions(frame);
            let due = params::functions_in(pending)
                .filter(|f| {
                    let page = frame.wrapping_sub(f.latency(mode));
                    let within = |limit: u32| page.wrapping_sub(limit) as i32 <= 0;
                    within(horizon) && (!f.uses_i2c() || within(i2c_reach) || within(this))
                })
                .fold(0, |mask, f| mask | f.bit());
            if due != 0 {
                let taken = self.ring.take_functions(frame, due);
                self.run_functions(frame, taken);
            }
        }
        self.publish_stats();
    }

    fn run_functions(&mut self, frame: u32, mask: u32) {
        for function in params::functions_in(mask) {
            self.stats.functions_run += 1;
            functions::run(self, function, frame);
        }
    }

    /// Emits a sequencer write meant to execute at the sync of frame `page` (or during it, for
    /// I²C): ASAP if that frame has already started (late), counted.
    fn emit(&mut self, page: u32, op: SeqOp) {
        // The hardware may be ahead of the ring (a transaction between a sync and the frame
        // thread's turn): a page that has started is late whatever the ring says.
        let ring_this = self.ring.this();
        let hw = self.seq.known_frame();
        let this = if hw.wrapping_sub(ring_this) as i32 > 0 {
            hw
        } else {
            ring_this
        };
        let target = if page.wrapping_sub(this) as i32 > 0 {
            FrameTarget::Absolute(page)
        } else {
            // At start-up everything goes out at once on purpose; otherwise this is late.
            if !self.force_sensor_writes {
                self.stats.late += 1;
            }
            FrameTarget::Asap
        };
        let result = match op {
            SeqOp::Command { register, data } => self.seq.command(target, register, data),
            SeqOp::I2c { register, value } => {
                let payload = self.sensor.payload(register, value);
                self.seq.i2c(target, 0, &payload)
            }
        };
        match result {
            Ok(Scheduled::Late { .. }) => self.stats.late += 1,
            Ok(_) => {}
            Err(SeqError::TooFar { .. }) => {
                // Cannot happen for pages inside the ring; keep the count honest if it does.
                self.stats.sequencer_errors += 1;
            }
            Err(e) => {
                self.stats.sequencer_errors += 1;
                tracing::warn!(port = self.port, page, error = %e, "sequencer write refused");
            }
        }
    }

    /// Values of `ids` at `frame`: past frames from the past ring, current and future frames
    /// from the ring, frames beyond it including the pending transactions.
    pub fn get(&self, frame: u32, ids: &[ParamId]) -> Result<Vec<u32>, GetError> {
        let table = ParamTable::get();
        for id in ids {
            if table.def(*id).is_none() {
                return Err(GetError::UnknownParameter(format!("{:#x}", id.0)));
            }
        }
        let ahead = self.ring.ahead(frame);
        if ahead < 0 {
            let past = self.past.get(frame)?;
            return ids
                .iter()
                .map(|&id| {
                    if id.is_global() {
                        Ok(self.globals[id.index()])
                    } else {
                        past.get(id).ok_or_else(|| GetError::NotKept {
                            name: table.def(id).map(|d| d.name.clone()).unwrap_or_default(),
                        })
                    }
                })
                .collect();
        }
        let mut values: Vec<u32> = ids
            .iter()
            .map(|&id| self.current_value(id, frame))
            .collect();
        if !self.ring.in_ring(frame) {
            let key = self.pending_key(frame);
            for (&at, txns) in self.pending.range(..=key) {
                for write in txns.iter().flat_map(|t| &t.writes) {
                    // A just-this-frame write is undone on the frame after its own.
                    if write.just_this && at != key {
                        continue;
                    }
                    for (slot, id) in values.iter_mut().zip(ids) {
                        if *id == write.id {
                            *slot = merge(*slot, write);
                        }
                    }
                }
            }
        }
        Ok(values)
    }

    /// A whole page (values and pending functions) of a frame in the ring, for checks.
    pub fn page_snapshot(&self, frame: u32) -> Option<(Box<[u32]>, u32)> {
        self.ring.in_ring(frame).then(|| {
            let page = self.ring.page(frame);
            (page.values.to_vec().into_boxed_slice(), page.functions)
        })
    }

    /// Global parameter values.
    pub fn globals(&self) -> &[u32] {
        &self.globals
    }

    pub fn past(&self, frame: u32) -> Result<PastFrame, PastError> {
        self.past.get(frame)
    }
}

/// A sequencer write a function asks for.
#[derive(Debug, Clone, Copy)]
pub(crate) enum SeqOp {
    Command { register: u32, data: u32 },
    I2c { register: u8, value: u16 },
}

/// One port's parameters and frame clock, shareable between threads.
pub struct PortHandle<S: Sequencers = PortSequencers> {
    params: Mutex<PortParams<S>>,
    pub clock: Arc<FrameClock>,
}

impl<S: Sequencers> PortHandle<S> {
    pub fn new(params: PortParams<S>) -> Self {
        PortHandle {
            params: Mutex::new(params),
            clock: Arc::new(FrameClock::new()),
        }
    }

    pub fn lock(&self) -> MutexGuard<'_, PortParams<S>> {
        // The state is consistent between calls; a panic elsewhere must not stop the camera.
        self.params.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Frame thread: processes the sync, then wakes the waiters of the new frame.
    pub fn on_frame_sync(&self, hw_frame: u32, timestamp_us: u64) -> FrameTick {
        let (tick, daemon_en) = {
            let mut params = self.lock();
            let tick = params.on_frame_sync(hw_frame, timestamp_us);
            let daemon_en = params.ring.value(tick.frame, p::DAEMON_EN.index());
            (tick, daemon_en)
        };
        self.clock.advance(tick, daemon_en);
        tick
    }
}

/// The parameters of all ports.
pub struct FrameParams<S: Sequencers = PortSequencers> {
    pub ports: Vec<PortHandle<S>>,
}

impl<S: Sequencers> FrameParams<S> {
    pub fn port(&self, port: usize) -> Option<&PortHandle<S>> {
        self.ports.get(port)
    }
}
