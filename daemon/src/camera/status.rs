//! What the camera publishes for everyone to read: per port the current frame, the measured
//! frame rate, missed interrupts and late commands, and the frame thread's work times — all
//! atomics written by the frame thread only, so readers never hold it up.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Instant;

use serde::Serialize;

use crate::frameno::FrameNo;
use crate::hw::BackendKind;

/// Frames per second from hardware sync timestamps over a sliding window.
#[derive(Debug)]
pub struct FpsMeter {
    samples: std::collections::VecDeque<(FrameNo, u64)>,
}

impl Default for FpsMeter {
    fn default() -> Self {
        Self::new()
    }
}

impl FpsMeter {
    const SAMPLES: usize = 128;

    pub fn new() -> Self {
        FpsMeter {
            samples: std::collections::VecDeque::with_capacity(Self::SAMPLES),
        }
    }

    pub fn add(&mut self, frame: FrameNo, timestamp_us: u64) -> f64 {
        if self.samples.len() == Self::SAMPLES {
            self.samples.pop_front();
        }
        self.samples.push_back((frame, timestamp_us));
        let (&(f0, t0), &(f1, t1)) = match (self.samples.front(), self.samples.back()) {
            (Some(a), Some(b)) => (a, b),
            _ => return 0.0,
        };
        if t1 <= t0 {
            return 0.0;
        }
        (f1 - f0) as f64 * 1e6 / (t1 - t0) as f64
    }
}

/// How long the frame thread's per-sync work takes: maximum and a histogram in 1 µs buckets
/// (up to 4 ms; longer ones land in the last bucket), lock-free for the readers.
pub struct WorkTimes {
    max_ns: AtomicU64,
    count: AtomicU64,
    sum_ns: AtomicU64,
    buckets: Box<[AtomicU32]>,
}

impl Default for WorkTimes {
    fn default() -> Self {
        WorkTimes {
            max_ns: AtomicU64::new(0),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            buckets: (0..Self::BUCKETS).map(|_| AtomicU32::new(0)).collect(),
        }
    }
}

impl WorkTimes {
    const BUCKETS: usize = 4001;

    pub fn record(&self, ns: u64) {
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        let bucket = ((ns / 1000) as usize).min(Self::BUCKETS - 1);
        self.buckets[bucket].fetch_add(1, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// Total recorded time, seconds.
    pub fn sum_seconds(&self) -> f64 {
        self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// How many recorded times were at most `us` µs, for each bound (ascending): cumulative
    /// counts to 1 µs resolution (a time counts in the bucket of its whole microseconds).
    pub fn cumulative_at(&self, bounds_us: &[usize]) -> Vec<u64> {
        let mut out = Vec::with_capacity(bounds_us.len());
        let mut seen = 0u64;
        let mut bucket = 0;
        for &bound in bounds_us {
            while bucket < bound.min(Self::BUCKETS) {
                seen += self.buckets[bucket].load(Ordering::Relaxed) as u64;
                bucket += 1;
            }
            out.push(seen);
        }
        out
    }

    pub fn max_us(&self) -> f64 {
        self.max_ns.load(Ordering::Relaxed) as f64 / 1000.0
    }

    /// The `q` quantile (0..1) in µs, to 1 µs resolution (upper bucket edge).
    pub fn quantile_us(&self, q: f64) -> f64 {
        let total = self.count();
        if total == 0 {
            return 0.0;
        }
        let rank = ((q * total as f64).ceil() as u64).clamp(1, total);
        let mut seen = 0;
        for (bucket, n) in self.buckets.iter().enumerate() {
            seen += n.load(Ordering::Relaxed) as u64;
            if seen >= rank {
                return (bucket + 1) as f64;
            }
        }
        Self::BUCKETS as f64
    }
}

/// The counts of a [`WorkTimes`] at one moment, to measure a window of time against.
#[derive(Debug, Clone)]
pub struct WorkSnapshot {
    buckets: Vec<u32>,
}

/// Work times over a window: how many, the 99th percentile and the longest (µs, to 1 µs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WorkSummary {
    pub count: u64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl WorkTimes {
    pub fn snapshot(&self) -> WorkSnapshot {
        WorkSnapshot {
            buckets: self
                .buckets
                .iter()
                .map(|b| b.load(Ordering::Relaxed))
                .collect(),
        }
    }

    /// What was recorded since `snapshot` (the longest to its bucket's upper edge).
    pub fn since(&self, snapshot: &WorkSnapshot) -> WorkSummary {
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .zip(&snapshot.buckets)
            .map(|(now, then)| now.load(Ordering::Relaxed).wrapping_sub(*then) as u64)
            .collect();
        let count: u64 = counts.iter().sum();
        if count == 0 {
            return WorkSummary::default();
        }
        let rank = ((0.99 * count as f64).ceil() as u64).clamp(1, count);
        let mut seen = 0;
        let mut p99_us = 0.0;
        for (bucket, n) in counts.iter().enumerate() {
            seen += n;
            if seen >= rank {
                p99_us = (bucket + 1) as f64;
                break;
            }
        }
        let max_us = counts
            .iter()
            .rposition(|&n| n > 0)
            .map_or(0.0, |bucket| (bucket + 1) as f64);
        WorkSummary {
            count,
            p99_us,
            max_us,
        }
    }
}

/// Per-port figures the servers read.
#[derive(Debug, Default)]
pub struct PortStatus {
    pub frame: AtomicU32,
    pub missed_irqs: AtomicU64,
    pub late_commands: AtomicU64,
    /// Measured frames per second × 1000.
    pub fps_milli: AtomicU64,
    pub last_sync_us: AtomicU64,
}

/// What the camera publishes for the servers; written by the frame thread only.
pub struct CameraStatus {
    pub backend: BackendKind,
    pub configured_fps: f64,
    pub started: Instant,
    pub ports: Vec<PortStatus>,
    /// Frame-thread loop iterations: a watchdog sees it move while the thread is healthy.
    pub heartbeat: AtomicU64,
    /// Time the frame thread spends per frame sync.
    pub work: WorkTimes,
    /// How long after its sync (the FPGA's timestamp) the frame thread began a frame's work.
    pub sync_delay: WorkTimes,
}

#[derive(Debug, Serialize)]
pub struct PortReport {
    pub port: usize,
    pub frame: u32,
    pub fps: f64,
    pub missed_irqs: u64,
    pub late_commands: u64,
    pub last_sync_us: u64,
}

#[derive(Debug, Serialize)]
pub struct StatusReport {
    pub backend: &'static str,
    pub ports: usize,
    pub configured_fps: f64,
    pub uptime_s: f64,
    pub missed_irqs: u64,
    /// Frame-thread time per frame sync: maximum and 99th percentile, µs.
    pub frame_work_max_us: f64,
    pub frame_work_p99_us: f64,
    /// From a frame's sync (the FPGA's timestamp) to the start of its work: maximum and 99th
    /// percentile, µs.
    pub frame_sync_delay_max_us: f64,
    pub frame_sync_delay_p99_us: f64,
    pub port_status: Vec<PortReport>,
}

impl CameraStatus {
    pub fn report(&self) -> StatusReport {
        let port_status: Vec<PortReport> = self
            .ports
            .iter()
            .enumerate()
            .map(|(port, p)| PortReport {
                port,
                frame: p.frame.load(Ordering::Relaxed),
                fps: p.fps_milli.load(Ordering::Relaxed) as f64 / 1000.0,
                missed_irqs: p.missed_irqs.load(Ordering::Relaxed),
                late_commands: p.late_commands.load(Ordering::Relaxed),
                last_sync_us: p.last_sync_us.load(Ordering::Relaxed),
            })
            .collect();
        StatusReport {
            backend: self.backend.as_str(),
            ports: self.ports.len(),
            configured_fps: self.configured_fps,
            uptime_s: self.started.elapsed().as_secs_f64(),
            missed_irqs: port_status.iter().map(|p| p.missed_irqs).sum(),
            frame_work_max_us: self.work.max_us(),
            frame_work_p99_us: self.work.quantile_us(0.99),
            frame_sync_delay_max_us: self.sync_delay.max_us(),
            frame_sync_delay_p99_us: self.sync_delay.quantile_us(0.99),
            port_status,
        }
    }
}
