//! The sequencer programmer: turns a port's pending onchange functions into command- and
//! I²C-sequencer writes at the right moment.
//!
//! A function for frame F is due once its earliest sequencer page (F minus its latency) is
//! within the programming window — the next frame plus `MAXAHEAD` frames of margin — and, for
//! I²C functions, within the I²C sequencer's reach. Frames run in order, functions in bit
//! order. A write whose page has already started goes out at once and is counted late: a late
//! write is never silently moved to another frame.

use super::params::{self, Function, p};
use super::pending::PendingQueue;
use super::ring::{self, PAGES, Ring};
use super::sensor::{self, Sensor};
use super::{SeqOp, Sequencers};
use crate::frameno::{FrameCount, FrameNo};
use crate::sequencer::{FrameTarget, Scheduled, SeqError};

/// What a function works on: the ring, the pending queue (for follow-ups beyond the ring) and
/// the programmer (sequencers, sensor, per-page facts); `now` is the ring's current frame as a
/// count.
pub struct Ctx<'a, S: Sequencers> {
    pub ring: &'a mut Ring,
    pub pending: &'a mut PendingQueue,
    pub prog: &'a mut Programmer<S>,
    pub now: FrameCount,
}

/// What runs one onchange function (the `functions` module's dispatcher).
pub type FunctionRunner<S> = fn(&mut Ctx<S>, Function, FrameNo);

/// Counters of what the programmer did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProgrammerStats {
    /// Sequencer writes that reached the FPGA after their frame had started.
    pub late: u64,
    /// Sequencer writes refused by the driver (page full and the like).
    pub sequencer_errors: u64,
    /// Frames whose exposure had to share a latched shutter width with a neighbour.
    pub exposure_conflicts: u64,
    pub functions_run: u64,
}

pub struct Programmer<S: Sequencers> {
    pub(super) port: usize,
    pub(super) seq: S,
    pub(super) sensor: Box<dyn Sensor>,
    /// Set while programming everything at start-up: the shadows do not know the sensor yet.
    pub(super) force_sensor_writes: bool,
    /// Per page: sensor registers the user wrote raw (SENSOR_REG_xx) into that frame.
    pub(super) raw_sensor_writes: [[u64; 4]; PAGES as usize],
    /// Per page: the exposure target whose shutter width went into that I²C page.
    pub(super) exposure_pages: [Option<(FrameNo, u32)>; PAGES as usize],
    pub(super) scratch: Vec<sensor::RegisterWrite>,
    pub(super) stats: ProgrammerStats,
    run: FunctionRunner<S>,
}

impl<S: Sequencers> Programmer<S> {
    pub fn new(seq: S, sensor: Box<dyn Sensor>, run: FunctionRunner<S>) -> Self {
        Programmer {
            run,
            port: seq.port(),
            seq,
            sensor,
            force_sensor_writes: false,
            raw_sensor_writes: [[0; 4]; PAGES as usize],
            exposure_pages: [None; PAGES as usize],
            scratch: Vec::with_capacity(16),
            stats: ProgrammerStats::default(),
        }
    }

    pub fn stats(&self) -> ProgrammerStats {
        self.stats
    }

    /// The page of a finished frame is reused for a new frame: forget its per-page facts.
    pub fn recycle(&mut self, finished: FrameNo) {
        let page = ring::page_index(finished);
        self.raw_sensor_writes[page] = [0; 4];
        self.exposure_pages[page] = None;
    }

    /// Notes a raw sensor-register write into `frame`'s page (sent by the SensorRegs function).
    pub fn note_raw_sensor_write(&mut self, frame: FrameNo, register: usize) {
        self.raw_sensor_writes[ring::page_index(frame)][register / 64] |= 1 << (register % 64);
    }

    /// Runs the pending functions that are due (see the module documentation).
    pub fn run_due(
        &mut self,
        ring: &mut Ring,
        pending: &mut PendingQueue,
        now: FrameCount,
        maxahead: u32,
    ) {
        if !ring.has_pending_functions() {
            return;
        }
        let this = ring.this();
        let horizon = this + (1 + maxahead);
        // I²C pages beyond the I²C sequencer's reach wait (a lagging I²C sequencer would send
        // them a lap early); on a read error, assume it keeps up with the port.
        let i2c_reach = self.seq.i2c_reach().unwrap_or(this + (PAGES - 2));
        let mut frames = [FrameNo(0); PAGES as usize];
        let mut count = 0;
        for frame in ring.frames_with_functions() {
            frames[count] = frame;
            count += 1;
        }
        for &frame in &frames[..count] {
            let mode = params::trigger_mode(ring.value(frame, p::TRIG.index()));
            let due = params::functions_in(ring.functions(frame))
                .filter(|f| {
                    let page = frame - f.latency(mode);
                    !page.is_after(horizon)
                        && (!f.uses_i2c() || !page.is_after(i2c_reach) || !page.is_after(this))
                })
                .fold(0, |mask, f| mask | f.bit());
            if due != 0 {
                let taken = ring.take_functions(frame, due);
                self.run_functions(ring, pending, now, frame, taken);
            }
        }
    }

    /// Runs the functions of `mask` for `frame`, in order.
    pub fn run_functions(
        &mut self,
        ring: &mut Ring,
        pending: &mut PendingQueue,
        now: FrameCount,
        frame: FrameNo,
        mask: u32,
    ) {
        let mut ctx = Ctx {
            ring,
            pending,
            prog: self,
            now,
        };
        let run = ctx.prog.run;
        for function in params::functions_in(mask) {
            ctx.prog.stats.functions_run += 1;
            run(&mut ctx, function, frame);
        }
    }

    /// Emits a sequencer write meant to execute at the sync of frame `page` (or during it, for
    /// I²C), given the port's current frame: ASAP if that frame has already started (late),
    /// counted.
    pub(super) fn emit(&mut self, page: FrameNo, current: FrameNo, op: SeqOp) {
        // The hardware may have moved on while this frame's work runs (the driver read the
        // frame after its last write): a page that has started is late whatever the ring says.
        let current = current.latest(self.seq.known_frame());
        let target = if page.is_after(current) {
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
                tracing::warn!(port = self.port, page = %page, error = %e, "sequencer write refused");
            }
        }
    }
}
