//! The assembled camera: hardware (real or simulated), the per-port drivers, and the frame
//! thread that serves the frame-sync interrupts.
//!
//! The frame thread is the daemon's real-time heart. It blocks only on the interrupt source,
//! does the per-frame work for each port that synced, and publishes what the servers need
//! through atomics ([`CameraStatus`]) — it never waits on the async side, and the servers never
//! take a lock the frame thread needs.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use thiserror::Error;

use crate::hw::regmap::{ext, global};
use crate::hw::{BackendKind, BusError, Hardware, IrqError, IrqEvent, IrqKind};
use crate::sequencer::{PortSequencers, SeqError};

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("sequencer of port {port}: {source}")]
    Sequencer { port: usize, source: SeqError },
    #[error("interrupts: {0}")]
    Irq(#[from] IrqError),
    #[error("register bus: {0}")]
    Bus(#[from] BusError),
    #[error("cannot start the frame thread: {0}")]
    Spawn(std::io::Error),
}

/// Frames per second from hardware sync timestamps over a sliding window.
#[derive(Debug)]
struct FpsMeter {
    samples: std::collections::VecDeque<(u32, u64)>,
}

impl FpsMeter {
    const SAMPLES: usize = 128;

    fn new() -> Self {
        FpsMeter {
            samples: std::collections::VecDeque::with_capacity(Self::SAMPLES),
        }
    }

    fn add(&mut self, frame: u32, timestamp_us: u64) -> f64 {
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
        f1.wrapping_sub(f0) as f64 * 1e6 / (t1 - t0) as f64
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
#[derive(Debug)]
pub struct CameraStatus {
    pub backend: BackendKind,
    pub configured_fps: f64,
    pub started: Instant,
    pub ports: Vec<PortStatus>,
    /// Frame-thread loop iterations: a watchdog sees it move while the thread is healthy.
    pub heartbeat: AtomicU64,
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
            port_status,
        }
    }
}

/// Frame-sync period register value (10 ns units) for a frame rate.
pub fn period_for_fps(fps: f64) -> u32 {
    (1e8 / fps).round().clamp(256.0, u32::MAX as f64) as u32
}

struct PortRuntime {
    seq: PortSequencers,
    fps: FpsMeter,
}

/// The frame thread's own state.
struct FrameLoop {
    hardware: Hardware,
    ports: Vec<PortRuntime>,
    status: Arc<CameraStatus>,
}

impl FrameLoop {
    fn sync_timestamp_us(&self, port: usize) -> Result<u64, BusError> {
        let base = ext::port_base(port);
        let sec = self.hardware.regs.read_word(base + ext::SYNC_SEC)? as u64;
        let usec = self.hardware.regs.read_word(base + ext::SYNC_USEC)? as u64;
        Ok(sec * 1_000_000 + usec)
    }

    fn on_frame_sync(&mut self, port: usize, event: &IrqEvent) -> Result<(), CameraError> {
        let frame = self.ports[port]
            .seq
            .read_frame_with_hint(1 + event.missed)
            .map_err(|source| CameraError::Sequencer { port, source })?;
        let timestamp = self.sync_timestamp_us(port)?;
        let fps = self.ports[port].fps.add(frame, timestamp);
        let shared = &self.status.ports[port];
        shared.frame.store(frame, Ordering::Relaxed);
        shared.last_sync_us.store(timestamp, Ordering::Relaxed);
        shared
            .fps_milli
            .store((fps * 1000.0) as u64, Ordering::Relaxed);
        if event.missed > 0 {
            shared
                .missed_irqs
                .fetch_add(event.missed as u64, Ordering::Relaxed);
        }
        shared
            .late_commands
            .store(self.ports[port].seq.stats().late, Ordering::Relaxed);
        Ok(())
    }
}

pub struct FrameThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<(), CameraError>>>,
}

impl FrameThread {
    /// Initialises the sequencers of `ports` ports, programs the frame rate and starts the
    /// frame thread.
    pub fn start(
        hardware: Hardware,
        ports: usize,
        fps: f64,
    ) -> Result<(Self, Arc<CameraStatus>), CameraError> {
        let mut runtimes = Vec::with_capacity(ports);
        for port in 0..ports {
            let mut seq = PortSequencers::new(hardware.regs.clone(), port);
            seq.init()
                .map_err(|source| CameraError::Sequencer { port, source })?;
            runtimes.push(PortRuntime {
                seq,
                fps: FpsMeter::new(),
            });
        }
        hardware
            .regs
            .write_word(global::TRIG_PERIOD, period_for_fps(fps))?;
        let kinds: Vec<IrqKind> = (0..ports).map(IrqKind::FrameSync).collect();
        let mut irq = hardware.interrupts.open(&kinds)?;
        let status = Arc::new(CameraStatus {
            backend: hardware.kind,
            configured_fps: fps,
            started: Instant::now(),
            ports: (0..ports).map(|_| PortStatus::default()).collect(),
            heartbeat: AtomicU64::new(0),
        });
        let mut frame_loop = FrameLoop {
            hardware,
            ports: runtimes,
            status: status.clone(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let stop_flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("frame".into())
            .spawn(move || {
                let mut events = Vec::with_capacity(2 * ports);
                while !stop_flag.load(Ordering::Acquire) {
                    events.clear();
                    irq.wait(Duration::from_millis(50), &mut events)?;
                    frame_loop.status.heartbeat.fetch_add(1, Ordering::Relaxed);
                    for event in &events {
                        if let IrqKind::FrameSync(port) = event.kind {
                            frame_loop.on_frame_sync(port, event)?;
                        }
                    }
                }
                Ok(())
            })
            .map_err(CameraError::Spawn)?;
        Ok((
            FrameThread {
                stop,
                handle: Some(handle),
            },
            status,
        ))
    }

    /// Whether the thread is still running (false after an error ended it).
    pub fn is_running(&self) -> bool {
        self.handle.as_ref().is_some_and(|h| !h.is_finished())
    }

    /// Stops the thread and returns how it ended.
    pub fn stop(mut self) -> Result<(), CameraError> {
        self.stop.store(true, Ordering::Release);
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(CameraError::Spawn(std::io::Error::other(
                "frame thread panicked",
            ))),
            None => Ok(()),
        }
    }
}

impl Drop for FrameThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}
