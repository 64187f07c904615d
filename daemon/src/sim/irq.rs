//! The simulated interrupt controller: per-line counters (like UIO's) raised by the device
//! model, and interrupt sources that block on them with a condition variable.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use crate::hw::irq::{
    CountTracker, InterruptController, InterruptSource, IrqError, IrqEvent, IrqKind,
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
pub struct SimIrqLines {
    counts: Mutex<[u32; LINES]>,
    raised: Condvar,
}

impl SimIrqLines {
    pub fn raise(&self, kind: IrqKind) {
        let mut counts = self.counts.lock().unwrap_or_else(|e| e.into_inner());
        let line = &mut counts[line_index(kind)];
        *line = line.wrapping_add(1);
        self.raised.notify_all();
    }

    pub fn count(&self, kind: IrqKind) -> u32 {
        self.counts.lock().unwrap_or_else(|e| e.into_inner())[line_index(kind)]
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
        Ok(Box::new(SimInterruptSource {
            kinds: kinds.to_vec(),
            lines: self.lines.clone(),
            tracker,
        }))
    }
}

pub struct SimInterruptSource {
    kinds: Vec<IrqKind>,
    lines: Arc<SimIrqLines>,
    tracker: CountTracker,
}

impl InterruptSource for SimInterruptSource {
    fn lines(&self) -> &[IrqKind] {
        &self.kinds
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<IrqEvent>) -> Result<usize, IrqError> {
        let deadline = Instant::now() + timeout;
        let mut counts = self.lines.counts.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            let before = out.len();
            for (line, kind) in self.kinds.iter().enumerate() {
                let count = counts[line_index(*kind)];
                if let Some(missed) = self.tracker.observe(line, count) {
                    out.push(IrqEvent {
                        line,
                        kind: *kind,
                        count,
                        missed,
                    });
                }
            }
            if out.len() > before {
                return Ok(out.len() - before);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(0);
            }
            counts = self
                .lines
                .raised
                .wait_timeout(counts, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}
