//! Interrupt sources: something a thread can block on until one of its interrupt lines fires.
//!
//! Each line carries a running count, as Linux UIO reports it; a jump of more than one between
//! two observations means interrupts were missed, and the source says how many. The frame
//! thread owns one source for the frame-sync lines of all ports.
//!
//! A source also has a [`Doorbell`]: other threads ring it to wake the waiting thread early
//! (the frame thread has requests to serve). Ringing never blocks on the waiter.

use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;

/// Which device event an interrupt line signals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum IrqKind {
    /// Start of frame on a sensor port (x393: command-sequencer interrupt).
    FrameSync(usize),
    /// A compressed frame is complete in the port's circular buffer.
    CompressorDone(usize),
    /// The tile processor finished its task list.
    TileProcessor,
}

/// One observed interrupt: line index within the source, the line's count, and how many
/// interrupts were lost since the previous observation of the same line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IrqEvent {
    pub line: usize,
    pub kind: IrqKind,
    pub count: u32,
    pub missed: u32,
}

#[derive(Debug, Error)]
pub enum IrqError {
    #[error("interrupt device {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("no interrupt line is configured for {0:?}")]
    NotConfigured(IrqKind),
    #[error("interrupt source was shut down")]
    Closed,
}

/// Wakes a thread blocked in [`InterruptSource::wait`] before any interrupt comes.
pub trait Doorbell: Send + Sync {
    fn ring(&self);
}

pub trait InterruptSource: Send {
    /// The kinds of the lines, by line index.
    fn lines(&self) -> &[IrqKind];

    /// Blocks until at least one line has fired, the doorbell rang or `timeout` passes;
    /// appends what fired to `events` (which is not cleared) and returns how many were
    /// appended (0 after a doorbell or a timeout).
    fn wait(&mut self, timeout: Duration, events: &mut Vec<IrqEvent>) -> Result<usize, IrqError>;

    /// The doorbell that interrupts this source's `wait`.
    fn doorbell(&self) -> Arc<dyn Doorbell>;
}

/// Gives out interrupt sources for sets of lines (a UIO device per line on the camera, the
/// simulated interrupt controller otherwise).
pub trait InterruptController: Send + Sync {
    fn open(&self, kinds: &[IrqKind]) -> Result<Box<dyn InterruptSource>, IrqError>;
}

/// Book-keeping shared by sources: turns raw per-line counts into [`IrqEvent`]s with the
/// number of missed interrupts.
#[derive(Debug, Default, Clone)]
pub struct CountTracker {
    last: Vec<Option<u32>>,
}

impl CountTracker {
    pub fn new(lines: usize) -> Self {
        CountTracker {
            last: vec![None; lines],
        }
    }

    /// Records a new count for `line`. Returns the number of missed interrupts, or `None` if
    /// the count did not change (no new interrupt).
    pub fn observe(&mut self, line: usize, count: u32) -> Option<u32> {
        let previous = self.last[line].replace(count);
        match previous {
            None => Some(0),
            Some(prev) if prev == count => None,
            Some(prev) => Some(count.wrapping_sub(prev).saturating_sub(1)),
        }
    }

    /// Sets the baseline without reporting an event (counts that existed before we looked).
    pub fn baseline(&mut self, line: usize, count: u32) {
        self.last[line] = Some(count);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracker_counts_missed_interrupts() {
        let mut tracker = CountTracker::new(2);
        tracker.baseline(0, 10);
        assert_eq!(tracker.observe(0, 10), None);
        assert_eq!(tracker.observe(0, 11), Some(0));
        assert_eq!(tracker.observe(0, 15), Some(3));
        assert_eq!(tracker.observe(1, 7), Some(0));
        tracker.baseline(1, u32::MAX);
        assert_eq!(tracker.observe(1, 1), Some(1), "wraps around");
    }
}
