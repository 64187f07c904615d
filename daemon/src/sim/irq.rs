//! The simulated interrupt controller: per-line counters (like UIO's) raised by the device
//! model, and interrupt sources that block on them with a condition variable. A source's
//! doorbell is a flag beside the counters (the simulation's eventfd).

use std::sync::{Arc, Condvar, Mutex};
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

#[derive(Default)]
struct Lines {
    counts: [u32; LINES],
    /// Doorbells rung and not yet seen, by source.
    rung: Vec<bool>,
}

#[derive(Default)]
pub struct SimIrqLines {
    lines: Mutex<Lines>,
    raised: Condvar,
}

impl SimIrqLines {
    fn lock(&self) -> std::sync::MutexGuard<'_, Lines> {
        self.lines.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn raise(&self, kind: IrqKind) {
        let mut lines = self.lock();
        let line = &mut lines.counts[line_index(kind)];
        *line = line.wrapping_add(1);
        self.raised.notify_all();
    }

    pub fn count(&self, kind: IrqKind) -> u32 {
        self.lock().counts[line_index(kind)]
    }
}

struct SimDoorbell {
    lines: Arc<SimIrqLines>,
    source: usize,
}

impl Doorbell for SimDoorbell {
    fn ring(&self) {
        let mut lines = self.lines.lock();
        lines.rung[self.source] = true;
        self.lines.raised.notify_all();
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
        let source = {
            let mut lines = self.lines.lock();
            lines.rung.push(false);
            lines.rung.len() - 1
        };
        Ok(Box::new(SimInterruptSource {
            kinds: kinds.to_vec(),
            tracker,
            doorbell: Arc::new(SimDoorbell {
                lines: self.lines.clone(),
                source,
            }),
            lines: self.lines.clone(),
            source,
        }))
    }
}

pub struct SimInterruptSource {
    kinds: Vec<IrqKind>,
    lines: Arc<SimIrqLines>,
    tracker: CountTracker,
    source: usize,
    doorbell: Arc<SimDoorbell>,
}

impl InterruptSource for SimInterruptSource {
    fn lines(&self) -> &[IrqKind] {
        &self.kinds
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<IrqEvent>) -> Result<usize, IrqError> {
        let deadline = Instant::now() + timeout;
        let mut lines = self.lines.lock();
        loop {
            let before = out.len();
            for (line, kind) in self.kinds.iter().enumerate() {
                let count = lines.counts[line_index(*kind)];
                if let Some(missed) = self.tracker.observe(line, count) {
                    out.push(IrqEvent {
                        line,
                        kind: *kind,
                        count,
                        missed,
                    });
                }
            }
            let rung = std::mem::take(&mut lines.rung[self.source]);
            if out.len() > before || rung {
                return Ok(out.len() - before);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(0);
            }
            lines = self
                .lines
                .raised
                .wait_timeout(lines, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    fn doorbell(&self) -> Arc<dyn Doorbell> {
        self.doorbell.clone()
    }
}
