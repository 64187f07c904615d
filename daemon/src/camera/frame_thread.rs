//! The frame thread and the camera's event thread.
//!
//! The **frame thread** is the sole owner of every port's [`PortParams`] — the ring, the
//! pending queue, the sequencer programming. It blocks only on the interrupt source (whose
//! doorbell other threads ring when they post a request) and loops:
//!
//! 1. the frame syncs that fired: per port, reconcile the ring with the hardware frame,
//!    advance it, program what is due, publish the new frame (status atomics, frame clock);
//! 2. then up to [`BATCH`] posted requests, each after reconciling its ports the same way.
//!
//! It takes no lock any other thread holds (on the camera: the interrupt wait is `poll` on
//! UIO descriptors and an eventfd, register access is MMIO), allocates nothing and frees
//! nothing on its common path, and never waits for a requester.
//!
//! The **event thread** does the frame thread's chores that involve locks or freeing: waking
//! the waiters of the frame clocks after each publish, and dropping what the frame thread
//! handed off (answered replies, write lists that left the pending queue).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use crate::rtqueue::RtQueue;

use super::requests::{
    DEFERRED_CAPACITY, Deferred, FrameAt, GetFailure, GetQuery, GotFrame, PortInspection, Posted,
    Request, RequestQueue, SetError, SetTxn,
};
use super::status::{CameraStatus, FpsMeter};
use super::{CameraError, FrameThreadHooks};
use crate::frameno::FrameNo;
use crate::framepars::port::Retired;
use crate::framepars::waiters::{FrameClock, FrameTick};
use crate::framepars::{MAX_FUTURE_FRAMES, PortParams, TargetFrame, TxnError};
use crate::hw::{InterruptSource, IrqEvent, IrqKind};

/// Requests served between two looks at the interrupts: bounds how long a frame sync that
/// arrives meanwhile waits for its turn (a request takes a few microseconds).
pub const BATCH: usize = 4;
/// Longest sleep of the frame thread without any interrupt: its heartbeat moves at least this
/// often, and it notices a stop request.
pub const IDLE_WAIT: Duration = Duration::from_millis(50);

/// One port as the frame thread holds it.
pub(super) struct PortRuntime {
    pub params: PortParams,
    pub fps: FpsMeter,
    pub clock: Arc<FrameClock>,
}

/// The frame thread's own state.
pub(super) struct FrameLoop {
    pub ports: Vec<PortRuntime>,
    pub status: Arc<CameraStatus>,
    pub requests: Arc<RequestQueue>,
    pub deferred: Arc<Deferred>,
    pub events: Thread,
}

impl FrameLoop {
    /// The loop itself, until `stop` is set.
    pub fn run(
        &mut self,
        mut irq: Box<dyn InterruptSource>,
        mut hooks: Box<dyn FrameThreadHooks>,
        stop: &AtomicBool,
    ) -> Result<(), CameraError> {
        hooks.enter();
        let mut events: Vec<IrqEvent> = Vec::with_capacity(2 * self.ports.len() + 2);
        while !stop.load(Ordering::Acquire) {
            if hooks.stalled() {
                continue;
            }
            events.clear();
            let timeout = if self.requests.going_to_sleep() {
                IDLE_WAIT
            } else {
                Duration::ZERO
            };
            let waited = irq.wait(timeout, &mut events);
            self.requests.woke_up();
            waited?;
            self.status.heartbeat.fetch_add(1, Ordering::Relaxed);
            for event in &events {
                if let IrqKind::FrameSync(port) = event.kind {
                    let started = Instant::now();
                    let woke_us = unix_time_us();
                    self.on_interrupt(port, event.missed, woke_us)?;
                    self.status.work.record(started.elapsed().as_nanos() as u64);
                }
            }
            for _ in 0..BATCH {
                let Some(posted) = self.requests.take() else {
                    break;
                };
                self.serve(posted);
            }
        }
        Ok(())
    }

    /// A frame-sync interrupt of `port`, `missed` more having been lost before it; the
    /// thread woke for it at `woke_us` (µs since the epoch).
    fn on_interrupt(&mut self, port: usize, missed: u32, woke_us: u64) -> Result<(), CameraError> {
        if missed > 0 {
            self.status.ports[port]
                .missed_irqs
                .fetch_add(missed as u64, Ordering::Relaxed);
        }
        let expected = self.ports[port].params.this_frame() + (1 + missed);
        if let Some(tick) = self.sync_port(port, Some(expected))? {
            if let Some(delay_us) = woke_us.checked_sub(tick.timestamp_us) {
                self.status.sync_delay.record(delay_us * 1000);
            }
        }
        Ok(())
    }

    /// Brings `port`'s ring up to the hardware frame (see `PortParams::sync_to_hardware`) and
    /// publishes the new frame if it moved.
    fn sync_port(
        &mut self,
        port: usize,
        expected: Option<FrameNo>,
    ) -> Result<Option<FrameTick>, CameraError> {
        let runtime = &mut self.ports[port];
        let tick = runtime
            .params
            .sync_to_hardware(expected)
            .map_err(|source| CameraError::Sequencer { port, source })?;
        if let Some(tick) = tick {
            self.publish(port, tick);
        }
        Ok(tick)
    }

    /// Tells everyone that `tick.frame` started on `port`: status atomics, the frame clock,
    /// and the event thread (which wakes the clock's waiters).
    fn publish(&mut self, port: usize, tick: FrameTick) {
        let runtime = &mut self.ports[port];
        let fps = runtime.fps.add(tick.frame, tick.timestamp_us);
        let late = runtime
            .params
            .stats()
            .late
            .max(runtime.params.sequencers().stats().late);
        runtime.clock.publish(tick, runtime.params.daemon_en());
        let shared = &self.status.ports[port];
        shared.frame.store(tick.frame.get(), Ordering::Relaxed);
        shared
            .last_sync_us
            .store(tick.timestamp_us, Ordering::Relaxed);
        shared
            .fps_milli
            .store((fps * 1000.0) as u64, Ordering::Relaxed);
        shared.late_commands.store(late, Ordering::Relaxed);
        self.events.unpark();
    }

    /// Serves one request and answers it.
    fn serve(&mut self, mut posted: Posted) {
        match &mut posted.request {
            Request::Set(txn) => txn.result = self.set(txn),
            Request::Get(query) => query.result = self.get(query),
            Request::Inspect(inspect) => inspect.result = self.inspect(inspect.port),
        }
        if posted.complete(&self.deferred) {
            self.events.unpark();
        }
    }

    /// A transaction on one or more ports: every port checked first, then all applied (no
    /// frame sync is processed in between, so a check that passed still holds).
    fn set(&mut self, txn: &mut SetTxn) -> Result<(), SetError> {
        for writes in &txn.ports {
            if writes.port >= self.ports.len() {
                return Err(SetError::NoSuchPort(writes.port));
            }
        }
        for index in 0..txn.ports.len() {
            let port = txn.ports[index].port;
            if let Err(CameraError::Sequencer { source, .. }) = self.sync_port(port, None) {
                return Err(SetError::Txn {
                    port,
                    error: TxnError::Hardware(source),
                });
            }
        }
        let single = txn.ports.len() == 1;
        let mut frames = [FrameNo(0); crate::hw::regmap::PORTS];
        if !single {
            for (slot, writes) in frames.iter_mut().zip(&txn.ports) {
                *slot = self.ports[writes.port]
                    .params
                    .check(txn.target, &writes.writes)
                    .map_err(|error| SetError::Txn {
                        port: writes.port,
                        error,
                    })?;
            }
        }
        for (index, writes) in txn.ports.iter_mut().enumerate() {
            let target = if single {
                txn.target
            } else {
                TargetFrame::Absolute(frames[index])
            };
            let params = &mut self.ports[writes.port].params;
            let applied = params
                .apply_from(target, &mut writes.writes)
                .map_err(|error| SetError::Txn {
                    port: writes.port,
                    error,
                })?;
            writes.applied = Some(applied);
        }
        Ok(())
    }

    /// Values of parameters at a frame, after reconciling the port with the hardware.
    fn get(&mut self, query: &mut GetQuery) -> Result<GotFrame, GetFailure> {
        let port = query.port;
        if port >= self.ports.len() {
            return Err(GetFailure::NoSuchPort(port));
        }
        // A failed hardware read leaves the ring as it is: it is still the current frame.
        let _ = self.sync_port(port, None);
        let params = &self.ports[port].params;
        let this = params.this_frame();
        let (frame, too_far) = match query.at {
            FrameAt::Absolute(n) => (n, (n - this) as i64 > MAX_FUTURE_FRAMES as i64),
            FrameAt::Ahead(n) => (this + n, n > MAX_FUTURE_FRAMES),
            FrameAt::Behind(n) => (this - n, false),
            FrameAt::Now => (this, false),
        };
        if too_far {
            return Err(GetFailure::TooFar {
                frame,
                current: this,
                max_ahead: MAX_FUTURE_FRAMES,
            });
        }
        params.get_into(frame, &query.ids, &mut query.values)?;
        let timestamp_us = (!frame.is_after(this))
            .then(|| params.past(frame).ok().map(|past| past.timestamp_us))
            .flatten();
        Ok(GotFrame {
            frame,
            current: this,
            timestamp_us,
        })
    }

    fn inspect(&mut self, port: usize) -> Option<PortInspection> {
        let runtime = self.ports.get_mut(port)?;
        let params = &mut runtime.params;
        let hardware_errors = params
            .sequencers()
            .hardware_errors()
            .ok()
            .map(|(cmd, i2c, late)| (cmd.0, i2c.0, late));
        Some(PortInspection {
            this: params.this_frame(),
            stats: params.stats(),
            sequencers: params.sequencers().stats(),
            pending: params.pending_transactions(),
            hardware_errors,
        })
    }
}

/// The wall clock in µs since the epoch (what the FPGA's sync timestamps count).
fn unix_time_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What the event thread drains.
pub(super) struct EventChores {
    pub clocks: Vec<Arc<FrameClock>>,
    pub deferred: Arc<Deferred>,
    pub retired: Retired,
    pub stop: Arc<AtomicBool>,
}

impl EventChores {
    /// The event thread: after every unpark (the frame thread published a frame) wake the
    /// clocks' due waiters and drop what was handed off; at stop, close the clocks so that
    /// every pending wait completes with the last frame.
    pub fn run(self) {
        loop {
            std::thread::park_timeout(IDLE_WAIT);
            let stopping = self.stop.load(Ordering::Acquire);
            for clock in &self.clocks {
                clock.wake_due();
            }
            while let Some(reply) = self.deferred.pop() {
                super::requests::release(reply);
            }
            while self.retired.pop().is_some() {}
            if stopping {
                for clock in &self.clocks {
                    clock.close();
                }
                return;
            }
        }
    }
}

/// Room for what the frame thread hands off between two runs of the event thread.
pub(super) fn handoff_queues() -> (Arc<Deferred>, Retired) {
    (
        Arc::new(RtQueue::new(DEFERRED_CAPACITY)),
        Arc::new(RtQueue::new(crate::framepars::MAX_PENDING)),
    )
}

/// Spawns a named thread.
pub(super) fn spawn<T: Send + 'static>(
    name: &str,
    body: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, CameraError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(body)
        .map_err(CameraError::Spawn)
}
