//! One port's frame parameters: the ring of this frame and the 15 ahead, the pending queue
//! beyond it, the past ring behind it, the globals — and the three things that change them:
//! transactions ([`PortParams::apply`]), frame syncs ([`PortParams::on_frame_sync`]) and the
//! programmer running the onchange functions that are due.
//!
//! **The current frame** of a port is the frame whose sync was last processed: `this` of the
//! ring, saved as the newest past frame and published on the frame clock. The hardware may
//! already be in a later frame (a sync has come and not been processed yet);
//! [`PortParams::sync_to_hardware`] is the one place where the two are reconciled — it reads
//! the hardware frame and processes the syncs the ring has not seen. Transactions are checked
//! against the current frame only after that.

use std::sync::Arc;

use crate::rtqueue::RtQueue;

use super::params::{self, FRAME_PARAMS, GLOBAL_PARAMS, ParamDef, ParamId, ParamTable, g, p};
use super::past::{PastError, PastFrame, PastReader, PastRing};
use super::pending::{PendingQueue, PendingWrites};
use super::programmer::Programmer;
use super::ring::{PAGES, Ring};
use super::sensor::{self, Sensor};
use super::waiters::FrameTick;
use super::{
    Applied, BitField, GetError, LoopKind, MAX_FUTURE_FRAMES, MAX_PENDING, MAX_WRITES,
    PENDING_SLACK, ParamWrite, Sequencers, Stats, TargetFrame, TxnError, Validity, merge,
};
use crate::frameno::{FrameCount, FrameNo};
use crate::sequencer::{PortSequencers, SeqError};

/// Write lists the owner no longer needs, handed to another thread to free (the frame thread
/// does not free memory other threads allocated: the allocator may take their arena's lock).
pub type Retired = Arc<RtQueue<Vec<ParamWrite>>>;

/// Attempts of an "asap" transaction: each failed attempt says the earliest frame to try.
const ASAP_ATTEMPTS: usize = 4;

/// Parameters of one port.
pub struct PortParams<S: Sequencers = PortSequencers> {
    port: usize,
    ring: Ring,
    past: PastRing,
    pending: PendingQueue,
    prog: Programmer<S>,
    /// `ring.this()` as a 64-bit count (the pending queue's order must survive the wrap).
    now: FrameCount,
    globals: [u32; GLOBAL_PARAMS],
    transactions: u64,
    missed_syncs: u64,
    retired: Option<Retired>,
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

/// A transaction's writes: borrowed (copied if they must be queued) or the sender's own list
/// (moved into the queue).
enum WriteList<'a> {
    Borrowed(&'a [ParamWrite]),
    Owned(&'a mut Vec<ParamWrite>),
}

impl WriteList<'_> {
    fn as_slice(&self) -> &[ParamWrite] {
        match self {
            WriteList::Borrowed(writes) => writes,
            WriteList::Owned(writes) => writes,
        }
    }

    fn into_vec(self) -> Vec<ParamWrite> {
        match self {
            WriteList::Borrowed(writes) => writes.to_vec(),
            WriteList::Owned(writes) => std::mem::take(writes),
        }
    }
}

/// A transaction that passed its checks: where it goes.
#[derive(Debug, Clone, Copy)]
struct Checked {
    frame: FrameNo,
    /// It writes frame parameters (not only globals).
    frame_writes: bool,
}

impl<S: Sequencers> PortParams<S> {
    /// A port whose current frame is `this`, with the table's defaults everywhere.
    pub fn new(seq: S, this: FrameNo) -> Self {
        let mut globals = [0; GLOBAL_PARAMS];
        for def in ParamTable::get().defs().iter().filter(|d| d.id.is_global()) {
            globals[def.id.index()] = def.default;
        }
        let mut ring = Ring::new(this, defaults());
        let sensor: Box<dyn Sensor> = Box::new(sensor::Mt9p006);
        for ahead in 0..PAGES {
            ring.set_page_value(this + ahead, p::SENSOR.index(), sensor.code());
        }
        // The frame running now is the first past frame (its timestamp is unknown).
        let mut past = PastRing::new();
        past.save(this, ring.page(this), 0);
        PortParams {
            port: seq.port(),
            ring,
            past,
            pending: PendingQueue::with_capacity(MAX_PENDING + PENDING_SLACK),
            prog: Programmer::new(seq, sensor, super::functions::run),
            now: FrameCount(this.get() as u64),
            globals,
            transactions: 0,
            missed_syncs: 0,
            retired: None,
        }
    }

    /// Hands write lists that leave the pending queue to `retired` instead of freeing them.
    pub fn retire_into(&mut self, retired: Retired) {
        self.retired = Some(retired);
    }

    pub fn port(&self) -> usize {
        self.port
    }

    /// The current frame (see the module documentation).
    pub fn this_frame(&self) -> FrameNo {
        self.ring.this()
    }

    pub fn stats(&self) -> Stats {
        let prog = self.prog.stats();
        Stats {
            transactions: self.transactions,
            missed_syncs: self.missed_syncs,
            late: prog.late,
            sequencer_errors: prog.sequencer_errors,
            exposure_conflicts: prog.exposure_conflicts,
            functions_run: prog.functions_run,
        }
    }

    pub fn sequencers(&mut self) -> &mut S {
        &mut self.prog.seq
    }

    pub fn pending_transactions(&self) -> usize {
        self.pending.len()
    }

    /// A reader of this port's past ring, for other threads.
    pub fn past_reader(&self) -> PastReader {
        self.past.reader()
    }

    /// Replaces the defaults with start-up values, in every page (validated like a
    /// transaction; nothing is programmed yet — [`Self::program_all`] does that).
    pub fn set_initial(&mut self, writes: &[ParamWrite]) -> Result<(), TxnError> {
        for write in writes {
            check_write(write)?;
        }
        let this = self.ring.this();
        for write in writes {
            let index = write.id.index();
            if write.id.is_global() {
                self.globals[index] = merge(self.globals[index], write);
            } else {
                let value = merge(self.ring.value(this, index), write);
                self.ring.write(this, index, value, 0, true);
            }
        }
        self.past.save(this, self.ring.page(this), 0);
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
            let compctl = params::Function::CompCtl.bit();
            self.ring
                .write(frame, p::COMPRESSOR_RUN.index(), 0, 0, true);
            self.ring
                .write(frame + 3, p::COMPRESSOR_RUN.index(), run, compctl, true);
        }
        self.prog.force_sensor_writes = true;
        self.prog
            .run_functions(&mut self.ring, &mut self.pending, self.now, frame, all);
        self.prog.force_sensor_writes = false;
        // The current frame's record now has its derived values too.
        self.past.save(frame, self.ring.page(frame), 0);
        self.process();
    }

    /// Validates a transaction exactly as [`Self::apply`] does, without applying anything:
    /// the frame it would go to (an "asap" target resolved), or the error. Lets the owner of
    /// several ports check all their transactions before applying any.
    pub fn check(&self, target: TargetFrame, writes: &[ParamWrite]) -> Result<FrameNo, TxnError> {
        let checked = self.resolve(target, writes)?;
        Ok(if checked.frame_writes {
            checked.frame
        } else {
            self.ring.this()
        })
    }

    /// Applies a transaction: all writes, atomically, to one frame — or none of them.
    pub fn apply(
        &mut self,
        target: TargetFrame,
        writes: &[ParamWrite],
    ) -> Result<Applied, TxnError> {
        let checked = self.resolve(target, writes)?;
        Ok(self.commit(checked, WriteList::Borrowed(writes)))
    }

    /// [`Self::apply`] with the sender's buffer: if the transaction goes to the pending queue,
    /// the queue takes the list (leaving `writes` empty) instead of copying it.
    pub fn apply_from(
        &mut self,
        target: TargetFrame,
        writes: &mut Vec<ParamWrite>,
    ) -> Result<Applied, TxnError> {
        let checked = self.resolve(target, writes)?;
        Ok(self.commit(checked, WriteList::Owned(writes)))
    }

    /// Checks a transaction against the current frame, moving an "asap" target to the
    /// earliest frame its writes can reach.
    fn resolve(&self, target: TargetFrame, writes: &[ParamWrite]) -> Result<Checked, TxnError> {
        let TargetFrame::Asap = target else {
            return self.validate(target, writes);
        };
        let mut frame = self.ring.this() + 1;
        let mut attempts = 0;
        loop {
            match self.validate(TargetFrame::Absolute(frame), writes) {
                Err(TxnError::TooLate { earliest, .. }) if attempts < ASAP_ATTEMPTS => {
                    attempts += 1;
                    frame = earliest;
                }
                other => return other,
            }
        }
    }

    /// Who may write a parameter that a closed loop owns (EXPOS and the gains, see `autoexp`):
    /// while the frame's AE_ON (or WB_ON, for the gains) is set — after this transaction's own
    /// writes of them — only the loop; where it is off, only others. So a script takes over
    /// explicitly, by turning the loop off in the same transaction.
    fn check_loop_ownership(
        &self,
        write: &ParamWrite,
        frame: FrameNo,
        writes: &[ParamWrite],
    ) -> Result<(), TxnError> {
        let owners: &[(ParamId, LoopKind)] = match write.id {
            p::EXPOS => &[(p::AE_ON, LoopKind::AutoExposure)],
            p::GAINR | p::GAING | p::GAINB | p::GAINGB => &[
                (p::AE_ON, LoopKind::AutoExposure),
                (p::WB_ON, LoopKind::WhiteBalance),
            ],
            _ => return Ok(()),
        };
        let on = |switch: ParamId| {
            let value = match writes.iter().find(|w| w.id == switch) {
                Some(w) => merge(self.current_value(switch, frame), w),
                None => self.current_value(switch, frame),
            };
            value != 0
        };
        let owner = owners.iter().find(|(switch, _)| on(*switch)).map(|o| o.1);
        let name = ParamTable::get()
            .def(write.id)
            .map_or("?", |def| def.name.as_str());
        match (owner, write.from_loop) {
            (Some(owner), false) => Err(TxnError::LoopActive { name, frame, owner }),
            (None, true) => Err(TxnError::LoopOff {
                name,
                frame,
                owner: owners[0].1,
            }),
            _ => Ok(()),
        }
    }

    /// The checks of a transaction.
    fn validate(&self, target: TargetFrame, writes: &[ParamWrite]) -> Result<Checked, TxnError> {
        if writes.len() > MAX_WRITES {
            return Err(TxnError::TooManyWrites {
                got: writes.len(),
                max: MAX_WRITES,
            });
        }
        let this = self.ring.this();
        let frame = match target {
            TargetFrame::Absolute(frame) => frame,
            TargetFrame::Relative(n) => this + n,
            TargetFrame::Asap => this + 1,
        };
        let mut functions = 0;
        let mut frame_writes = false;
        let mut new_trig = None;
        for write in writes {
            let def = check_write(write)?;
            if !write.id.is_global() {
                frame_writes = true;
                functions |= def.functions;
                if write.id == p::TRIG {
                    new_trig = Some(write.value);
                }
            }
            // Merged bit fields must still be valid values.
            if write.field.is_some() {
                let merged = merge(self.current_value(write.id, frame), write);
                if !def.valid.accepts(merged) {
                    return Err(TxnError::OutOfRange {
                        name: def.name.as_str(),
                        value: merged,
                        valid: Validity::Param(def.valid),
                    });
                }
            }
        }
        if frame_writes {
            let ahead = frame - this;
            let latency_at = |f: FrameNo| {
                let trig = new_trig.unwrap_or_else(|| self.value_at_or_after(f, p::TRIG));
                ParamTable::max_latency(functions, params::trigger_mode(trig)) as i64
            };
            if (ahead as i64) < 1 + latency_at(frame) {
                // The earliest frame is the first whose own latency it can still meet.
                let earliest = (1..)
                    .map(|a| this + a)
                    .find(|&f| (f - this) as i64 > latency_at(f))
                    .unwrap_or(this);
                return Err(TxnError::TooLate { frame, earliest });
            }
            if ahead as i64 > MAX_FUTURE_FRAMES as i64 {
                return Err(TxnError::TooEarly {
                    frame,
                    current: this,
                    max_ahead: MAX_FUTURE_FRAMES,
                });
            }
            if !self.ring.in_ring(frame) && self.pending.len() >= MAX_PENDING {
                return Err(TxnError::QueueFull {
                    port: self.port,
                    max: MAX_PENDING,
                });
            }
            // After the frame checks, so that "asap" first finds a frame it can reach.
            for write in writes {
                self.check_loop_ownership(write, frame, writes)?;
            }
        }
        Ok(Checked {
            frame,
            frame_writes,
        })
    }

    /// Applies a checked transaction: from here on nothing can fail.
    fn commit(&mut self, checked: Checked, writes: WriteList) -> Applied {
        self.transactions += 1;
        for write in writes.as_slice().iter().filter(|w| w.id.is_global()) {
            let index = write.id.index();
            self.globals[index] = merge(self.globals[index], write);
        }
        let frame = checked.frame;
        if !checked.frame_writes {
            return Applied::InRing {
                frame: self.ring.this(),
            };
        }
        if self.ring.in_ring(frame) {
            self.write_in_ring(frame, writes.as_slice());
            self.process();
            Applied::InRing { frame }
        } else {
            let at = self.now.extend(frame);
            self.pending
                .insert(at, PendingWrites::Many(writes.into_vec()));
            Applied::Queued { frame }
        }
    }

    /// The value a parameter has (or will have, as far as known now) at `frame`.
    fn current_value(&self, id: ParamId, frame: FrameNo) -> u32 {
        if id.is_global() {
            return self.globals[id.index()];
        }
        self.value_at_or_after(frame, id)
    }

    /// Value in the ring page of `frame`, or of the farthest page for frames beyond it
    /// (pending writes not included).
    fn value_at_or_after(&self, frame: FrameNo, id: ParamId) -> u32 {
        let frame = if self.ring.in_ring(frame) {
            frame
        } else if self.ring.ahead(frame) < 0 {
            self.ring.this()
        } else {
            self.ring.farthest()
        };
        self.ring.value(frame, id.index())
    }

    /// Writes a transaction's frame parameters into `frame`'s page (globals were applied when
    /// it was committed).
    fn write_in_ring(&mut self, frame: FrameNo, writes: &[ParamWrite]) {
        let table = ParamTable::get();
        for write in writes.iter().filter(|w| !w.id.is_global()) {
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
                self.prog
                    .note_raw_sensor_write(frame, index - p::SENSOR_REGS as usize);
            }
            if write.just_this {
                self.write_just_this(frame, write, old, new, functions);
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

    /// A write for `frame` only: the frame after it gets back what it would have had.
    fn write_just_this(
        &mut self,
        frame: FrameNo,
        write: &ParamWrite,
        old: u32,
        new: u32,
        functions: u32,
    ) {
        let index = write.id.index();
        let next = frame + 1;
        let restore = if self.ring.in_ring(next) {
            (!self.ring.page(next).modified.contains(index)).then(|| self.ring.value(next, index))
        } else {
            Some(old)
        };
        self.ring.write(frame, index, new, functions, false);
        match restore {
            Some(value) if self.ring.in_ring(next) => {
                self.ring.write(next, index, value, functions, false);
            }
            Some(value) => {
                let mut undo = ParamWrite::new(write.id, value);
                undo.force_new = true;
                self.pending
                    .insert(self.now.extend(next), PendingWrites::One(undo));
            }
            None => {}
        }
    }

    /// Reconciles the ring with the hardware: reads the hardware's frame (about `expected`;
    /// by default the frame after the current one) and, if the hardware is ahead, processes
    /// the syncs the ring has not seen. Returns the new tick when the ring advanced.
    pub fn sync_to_hardware(
        &mut self,
        expected: Option<FrameNo>,
    ) -> Result<Option<FrameTick>, SeqError> {
        let expected = expected.unwrap_or(self.ring.this() + 1);
        let (frame, timestamp_us) = self.prog.seq.read_sync(expected)?;
        Ok(frame
            .is_after(self.ring.this())
            .then(|| self.on_frame_sync(frame, timestamp_us)))
    }

    /// The work at a frame sync: frame `hw_frame` has started at `timestamp_us`. Catches up
    /// over syncs that were missed, saves the past, lets pending transactions into the ring,
    /// and runs the functions that are due.
    pub fn on_frame_sync(&mut self, hw_frame: FrameNo, timestamp_us: u64) -> FrameTick {
        while hw_frame.is_after(self.ring.this()) {
            self.advance_one();
            let this = self.ring.this();
            let caught_up = this == hw_frame;
            if !caught_up {
                self.missed_syncs += 1;
            }
            self.past.save(
                this,
                self.ring.page(this),
                if caught_up { timestamp_us } else { 0 },
            );
        }
        self.globals[g::THIS_FRAME.index()] = self.ring.this().get();
        self.process();
        FrameTick {
            frame: self.ring.this(),
            timestamp_us,
        }
    }

    /// Moves the ring one frame on: the finished frame's leftover functions run (late), its
    /// page is recycled, and queued transactions whose frame came within reach enter.
    fn advance_one(&mut self) {
        let finished = self.ring.this();
        // Functions never programmed for the finished frame: do what they would have done
        // now, late, so later frames are right.
        let leftover = self.ring.functions(finished);
        if leftover != 0 {
            self.ring.take_functions(finished, leftover);
            self.prog.run_functions(
                &mut self.ring,
                &mut self.pending,
                self.now,
                finished,
                leftover,
            );
        }
        self.ring.advance();
        self.now = self.now + 1;
        self.prog.recycle(finished);
        let farthest = self.now + (PAGES as u64 - 1);
        while let Some(due) = self.pending.pop_due(farthest) {
            let frame = due.at.frame();
            self.write_in_ring(frame, due.writes.as_slice());
            if let PendingWrites::Many(list) = due.writes {
                self.retire(list);
            }
        }
    }

    fn retire(&self, list: Vec<ParamWrite>) {
        if let Some(retired) = &self.retired {
            // A full hand-off queue means the freeing thread is behind: free it here then.
            let _ = retired.push(list);
        }
    }

    fn publish_stats(&mut self) {
        let clamp = |v: u64| v.min(u32::MAX as u64) as u32;
        let stats = self.prog.stats();
        self.globals[g::MISSED_SYNCS.index()] = clamp(self.missed_syncs);
        self.globals[g::LATE_COMMANDS.index()] = clamp(stats.late);
        self.globals[g::PENDING.index()] = self.pending.len() as u32;
        self.globals[g::CONFLICTS.index()] = clamp(stats.exposure_conflicts);
    }

    /// Runs the functions that are due and updates the counters the globals show.
    fn process(&mut self) {
        let maxahead = self.globals[g::MAXAHEAD.index()];
        self.prog
            .run_due(&mut self.ring, &mut self.pending, self.now, maxahead);
        self.publish_stats();
    }

    /// Values of `ids` at `frame`: past frames from the past ring, current and future frames
    /// from the ring, frames beyond it including the pending transactions.
    pub fn get(&self, frame: FrameNo, ids: &[ParamId]) -> Result<Vec<u32>, GetError> {
        let mut values = Vec::with_capacity(ids.len());
        self.get_into(frame, ids, &mut values)?;
        Ok(values)
    }

    /// [`Self::get`] into the caller's buffer (cleared first; no allocation if it has room).
    pub fn get_into(
        &self,
        frame: FrameNo,
        ids: &[ParamId],
        values: &mut Vec<u32>,
    ) -> Result<(), GetError> {
        let table = ParamTable::get();
        values.clear();
        for id in ids {
            if table.def(*id).is_none() {
                return Err(GetError::UnknownParameter(*id));
            }
        }
        if self.ring.ahead(frame) < 0 {
            let past = self.past.get(frame)?;
            for &id in ids {
                let value = if id.is_global() {
                    self.globals[id.index()]
                } else {
                    past.get(id).ok_or_else(|| GetError::NotKept {
                        name: table.def(id).map(|d| d.name.as_str()).unwrap_or_default(),
                    })?
                };
                values.push(value);
            }
            return Ok(());
        }
        values.extend(ids.iter().map(|&id| self.current_value(id, frame)));
        if !self.ring.in_ring(frame) {
            self.pending.overlay(self.now.extend(frame), ids, values);
        }
        Ok(())
    }

    /// A whole page (values and pending functions) of a frame in the ring, for checks.
    pub fn page_snapshot(&self, frame: FrameNo) -> Option<(Box<[u32]>, u32)> {
        self.ring.in_ring(frame).then(|| {
            let page = self.ring.page(frame);
            (page.values.to_vec().into_boxed_slice(), page.functions)
        })
    }

    /// Global parameter values.
    pub fn globals(&self) -> &[u32] {
        &self.globals
    }

    pub fn past(&self, frame: FrameNo) -> Result<PastFrame, PastError> {
        self.past.get(frame)
    }

    /// DAEMON_EN of the current frame (what frame-clock waits on daemon bits look at).
    pub fn daemon_en(&self) -> u32 {
        self.ring.value(self.ring.this(), p::DAEMON_EN.index())
    }

    /// The window geometry in effect for `frame` (in the ring), for checks.
    pub fn geometry(&self, frame: FrameNo) -> Option<sensor::Geometry> {
        self.ring
            .in_ring(frame)
            .then(|| super::functions::geometry(&self.ring, &*self.prog.sensor, frame))
    }
}

/// The parameter-level checks of one write (no frame involved): known, writable, in range.
pub fn check_write(write: &ParamWrite) -> Result<&'static ParamDef, TxnError> {
    let def = ParamTable::get()
        .def(write.id)
        .ok_or(TxnError::UnknownParameter(write.id))?;
    if def.read_only {
        return Err(TxnError::ReadOnly {
            name: def.name.as_str(),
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
                name: def.name.as_str(),
                value: write.value,
                valid: Validity::Field { max, width },
            });
        }
    } else if !def.valid.accepts(write.value) {
        return Err(TxnError::OutOfRange {
            name: def.name.as_str(),
            value: write.value,
            valid: Validity::Param(def.valid),
        });
    }
    Ok(def)
}
