//! The simulated interrupt controller: per-line counters (like UIO's) raised by the device
//! model, and interrupt sources that wait on them. A source's doorbell is a flag beside the
//! counters (the simulation's eventfd).
//!
//! Waiting takes no lock, as waiting on UIO descriptors does not: counters and doorbells are
//! atomics, and a waiting source thread is parked and unparked (a futex). So the frame thread
//! never waits for a lock held by whoever rings its doorbell.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::Thread;
use std::time::{Duration, Instant};

use crate::hw::irq::{
    CountTracker, Doorbell, InterruptController, InterruptSource, IrqError, IrqEvent, IrqKind,
};
use crate::hw::regmap::PORTS;

const LINES: usize = 2 * PORTS + 1;

fn line_index(kind: IrqKind) -> usize {
    match kind {
        IrqKind::FrameSync(port) => port.min(PORTS - 1),
        IrqKind::CompressorDone(port) => PORTS + port.min(PORTS - 1),
        IrqKind::TileProcessor => 2 * PORTS,
    }
}

/// What a source and the ones that wake it share.
#[derive(Default)]
struct Waiting {
    /// The thread that waits on the source (set on its first wait).
    thread: OnceLock<Thread>,
    /// The doorbell rang and the waiter has not seen it yet.
    rung: AtomicBool,
}

impl Waiting {
    fn wake(&self) {
        if let Some(thread) = self.thread.get() {
            thread.unpark();
        }
    }
}

#[derive(Default)]
pub struct SimIrqLines {
    counts: [AtomicU32; LINES],
    /// Every source opened; raising a line wakes them all (they look at their own lines).
    sources: Mutex<Vec<Arc<Waiting>>>,
}

impl SimIrqLines {
    pub fn raise(&self, kind: IrqKind) {
        self.counts[line_index(kind)].fetch_add(1, Ordering::SeqCst);
        let sources = self.sources.lock().unwrap_or_else(|e| e.into_inner());
        for source in sources.iter() {
            source.wake();
        }
    }

    pub fn count(&self, kind: IrqKind) -> u32 {
        self.counts[line_index(kind)].load(Ordering::SeqCst)
    }
}

pub struct SimInterruptController {
    pub lines: Arc<SimIrqLines>,
}

impl InterruptController for SimInterruptController {
    fn open(&self, kinds: &[IrqKind]) -> Result<Box<dyn InterruptSource>, IrqError> {
        let mut tracker = CountTracker::new(kinds.len());
        for (line, kind) in kinds.iter().enumerate() {
            // Interrupts raised before the source existed are history, not events.
            tracker.baseline(line, self.lines.count(*kind));
        }
        let waiting = Arc::new(Waiting::default());
        self.lines
            .sources
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(waiting.clone());
        Ok(Box::new(SimInterruptSource {
            kinds: kinds.to_vec(),
            lines: self.lines.clone(),
            tracker,
            doorbell: Arc::new(SimDoorbell(waiting.clone())),
            waiting,
        }))
    }
}

struct SimDoorbell(Arc<Waiting>);

impl Doorbell for SimDoorbell {
    fn ring(&self) {
        self.0.rung.store(true, Ordering::SeqCst);
        self.0.wake();
    }
}

pub struct SimInterruptSource {
    kinds: Vec<IrqKind>,
    lines: Arc<SimIrqLines>,
    tracker: CountTracker,
    waiting: Arc<Waiting>,
    doorbell: Arc<SimDoorbell>,
}

impl InterruptSource for SimInterruptSource {
    fn lines(&self) -> &[IrqKind] {
        &self.kinds
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<IrqEvent>) -> Result<usize, IrqError> {
        let deadline = Instant::now() + timeout;
        // Registered before the first look, so a raise after it unparks this thread.
        let _ = self.waiting.thread.get_or_init(std::thread::current);
        loop {
            let before = out.len();
            for (line, kind) in self.kinds.iter().enumerate() {
                let count = self.lines.count(*kind);
                if let Some(missed) = self.tracker.observe(line, count) {
                    out.push(IrqEvent {
                        line,
                        kind: *kind,
                        count,
                        missed,
                    });
                }
            }
            let rung = self.waiting.rung.swap(false, Ordering::SeqCst);
            if out.len() > before || rung {
                return Ok(out.len() - before);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(0);
            }
            // An unpark between the look above and this park makes it return at once.
            std::thread::park_timeout(deadline - now);
        }
    }

    fn doorbell(&self) -> Arc<dyn Doorbell> {
        self.doorbell.clone()
    }
}
