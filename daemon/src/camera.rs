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

use crate::framepars::params::{ParamId, p};
use crate::framepars::sensor::{Mt9p006, Sensor};
use crate::framepars::{FrameParams, ParamWrite, PortHandle, PortParams, TxnError};
use crate::hw::regmap::ext;
use crate::hw::{BackendKind, BusError, Hardware, IrqError, IrqEvent, IrqKind};
use crate::sequencer::{PortSequencers, SeqError};
use crate::service::FrameThreadSetup;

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
    #[error("start-up parameters of port {port}: {source}")]
    Params { port: usize, source: TxnError },
}

/// What the camera starts with.
#[derive(Debug, Clone)]
pub struct CameraSetup {
    pub ports: usize,
    pub fps: f64,
    /// Parameter values every port starts with (on top of the table's defaults and `fps`).
    pub initial: Vec<(ParamId, u32)>,
}

/// The simulator's start-up window: the full field at 1/4 decimation (640×480 output), so four
/// ports at 30 fps run comfortably on two cores.
pub const SIM_INITIAL: [(ParamId, u32); 6] = [
    (p::WOI_LEFT, 16),
    (p::WOI_TOP, 8),
    (p::WOI_WIDTH, 2560),
    (p::WOI_HEIGHT, 1920),
    (p::DCM_HOR, 4),
    (p::DCM_VERT, 4),
];

impl CameraSetup {
    /// The defaults for a backend: the small window on the simulator, the table's full-sensor
    /// defaults on the camera.
    pub fn for_backend(kind: BackendKind, ports: usize, fps: f64) -> Self {
        CameraSetup {
            ports,
            fps,
            initial: match kind {
                BackendKind::Sim => SIM_INITIAL.to_vec(),
                BackendKind::Hw => Vec::new(),
            },
        }
    }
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

/// How long the frame thread's per-sync work takes: maximum and a histogram in 1 µs buckets
/// (up to 4 ms; longer ones land in the last bucket), lock-free for the readers.
pub struct WorkTimes {
    max_ns: AtomicU64,
    count: AtomicU64,
    buckets: Box<[AtomicU32]>,
}

impl Default for WorkTimes {
    fn default() -> Self {
        WorkTimes {
            max_ns: AtomicU64::new(0),
            count: AtomicU64::new(0),
            buckets: (0..Self::BUCKETS).map(|_| AtomicU32::new(0)).collect(),
        }
    }
}

impl WorkTimes {
    const BUCKETS: usize = 4001;

    pub fn record(&self, ns: u64) {
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        let bucket = ((ns / 1000) as usize).min(Self::BUCKETS - 1);
        self.buckets[bucket].fetch_add(1, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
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
    /// The frame parameters of all ports (the servers apply transactions to them).
    pub params: Arc<FrameParams>,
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
            port_status,
        }
    }
}

/// Frames of margin before the last possible moment at which onchange functions are
/// programmed: at least 2 frames and at least 2 ms (so a frame thread delayed by the scheduler
/// for a couple of milliseconds does not make fast frame rates late), at most 8.
pub fn lookahead_for_fps(fps: f64) -> u32 {
    ((0.002 * fps).ceil() as u32).clamp(2, 8)
}

/// FP1000SLIM (frames per second × 1000) for a frame rate.
pub fn fp1000s_for_fps(fps: f64) -> u32 {
    (fps * 1000.0).round().clamp(1.0, u32::MAX as f64) as u32
}

struct PortRuntime {
    fps: FpsMeter,
}

/// The frame thread's own state.
struct FrameLoop {
    hardware: Hardware,
    ports: Vec<PortRuntime>,
    status: Arc<CameraStatus>,
}

/// Timestamp the FPGA latched at the last frame sync of `port`.
fn sync_timestamp_us(regs: &crate::hw::Region, port: usize) -> Result<u64, BusError> {
    let base = ext::port_base(port);
    let sec = regs.read_word(base + ext::SYNC_SEC)? as u64;
    let usec = regs.read_word(base + ext::SYNC_USEC)? as u64;
    Ok(sec * 1_000_000 + usec)
}

/// The frame thread's work for one port after a frame sync (about `1 + missed` frames since
/// the last): read the frame number and timestamp, advance the parameters (catching up over
/// missed syncs), program what is due, wake the waiters. Also what a test driving a stepped
/// simulator calls after stepping it.
pub fn frame_sync_work(
    regs: &crate::hw::Region,
    handle: &PortHandle,
    port: usize,
    missed: u32,
) -> Result<crate::framepars::waiters::FrameTick, CameraError> {
    // The interrupt count says how many syncs came since the last one processed; anyone may
    // have read the frame number since (a transaction does), so aim at the ring's frame.
    let frame = {
        let mut params = handle.lock();
        let expected = params.this_frame().wrapping_add(1 + missed);
        params
            .sequencers()
            .read_frame_near(expected)
            .map_err(|source| CameraError::Sequencer { port, source })?
    };
    let timestamp = sync_timestamp_us(regs, port)?;
    Ok(handle.on_frame_sync(frame, timestamp))
}

impl FrameLoop {
    fn on_frame_sync(&mut self, port: usize, event: &IrqEvent) -> Result<(), CameraError> {
        let handle: &PortHandle = &self.status.params.ports[port];
        let tick = frame_sync_work(&self.hardware.regs, handle, port, event.missed)?;
        let (frame, timestamp) = (tick.frame, tick.timestamp_us);
        let (stats, seq_late) = {
            let mut params = handle.lock();
            (params.stats(), params.sequencers().stats().late)
        };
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
            .store(stats.late.max(seq_late), Ordering::Relaxed);
        Ok(())
    }
}

/// Sets up one port: sequencers initialised, the sensor's I²C entry, the parameter ring with
/// the start-up values, and everything programmed.
pub fn start_port(
    hardware: &Hardware,
    port: usize,
    initial: &[ParamWrite],
) -> Result<PortHandle, CameraError> {
    let sequencer = |source| CameraError::Sequencer { port, source };
    let mut seq = PortSequencers::new(hardware.regs.clone(), port);
    let this = seq.init().map_err(sequencer)?;
    seq.set_i2c_entry(0, Mt9p006.i2c_entry())
        .map_err(sequencer)?;
    let mut params = PortParams::new(seq, this);
    params
        .set_initial(initial)
        .map_err(|source| CameraError::Params { port, source })?;
    params.program_all();
    Ok(PortHandle::new(params))
}

pub struct FrameThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<(), CameraError>>>,
}

impl FrameThread {
    /// Initialises the sequencers and frame parameters of `ports` ports (start-up values for
    /// the backend), programs them and starts the frame thread.
    pub fn start(
        hardware: Hardware,
        ports: usize,
        fps: f64,
    ) -> Result<(Self, Arc<CameraStatus>), CameraError> {
        let setup = CameraSetup::for_backend(hardware.kind, ports, fps);
        Self::start_with(hardware, &setup, FrameThreadSetup::default())
    }

    /// [`start`](Self::start) with explicit start-up values, the frame thread's real-time
    /// policy (applied by the thread to itself) and, on the simulator only, an injected fault.
    pub fn start_with(
        hardware: Hardware,
        camera: &CameraSetup,
        setup: FrameThreadSetup,
    ) -> Result<(Self, Arc<CameraStatus>), CameraError> {
        let (ports, fps) = (camera.ports, camera.fps);
        // Fault injection is for tests of the simulator; real hardware never gets it.
        let setup = match hardware.kind {
            BackendKind::Sim => setup,
            BackendKind::Hw => setup.without_faults(),
        };
        let mut initial: Vec<ParamWrite> = camera
            .initial
            .iter()
            .map(|&(id, value)| ParamWrite::new(id, value))
            .collect();
        initial.push(ParamWrite::new(p::FP1000SLIM, fp1000s_for_fps(fps)));
        initial.push(ParamWrite::new(
            crate::framepars::params::g::MAXAHEAD,
            lookahead_for_fps(fps),
        ));
        let handles = (0..ports)
            .map(|port| start_port(&hardware, port, &initial))
            .collect::<Result<Vec<_>, _>>()?;
        let params = Arc::new(FrameParams { ports: handles });
        let runtimes: Vec<PortRuntime> = (0..ports)
            .map(|_| PortRuntime {
                fps: FpsMeter::new(),
            })
            .collect();
        let kinds: Vec<IrqKind> = (0..ports).map(IrqKind::FrameSync).collect();
        let mut irq = hardware.interrupts.open(&kinds)?;
        let status = Arc::new(CameraStatus {
            backend: hardware.kind,
            configured_fps: fps,
            started: Instant::now(),
            ports: (0..ports).map(|_| PortStatus::default()).collect(),
            heartbeat: AtomicU64::new(0),
            work: WorkTimes::default(),
            params,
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
                let fault = setup.enter_frame_thread();
                let mut events = Vec::with_capacity(2 * ports);
                while !stop_flag.load(Ordering::Acquire) {
                    if fault.hold_if_stalled() {
                        continue;
                    }
                    events.clear();
                    irq.wait(Duration::from_millis(50), &mut events)?;
                    frame_loop.status.heartbeat.fetch_add(1, Ordering::Relaxed);
                    for event in &events {
                        if let IrqKind::FrameSync(port) = event.kind {
                            let started = Instant::now();
                            frame_loop.on_frame_sync(port, event)?;
                            let took = started.elapsed().as_nanos() as u64;
                            frame_loop.status.work.record(took);
                        }
                    }
                }
                // Whoever still waits for a frame gets the last one rather than waiting forever.
                for port in &frame_loop.status.params.ports {
                    port.clock.close();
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

/// The image path's metadata from the frame parameters: what was in effect for a frame, from
/// the past ring.
pub struct FrameParamsMeta(pub Arc<FrameParams>);

impl crate::circbuf::meta::FrameMetaProvider for FrameParamsMeta {
    fn frame_settings(
        &self,
        port: usize,
        frame: u32,
    ) -> Option<crate::circbuf::meta::FrameSettings> {
        let past = self.0.port(port)?.lock().past(frame).ok()?;
        let v = |id| past.get(id).unwrap_or(0);
        let gain = |id| v(id) as f64 / crate::framepars::params::GAIN_ONE as f64;
        Some(crate::circbuf::meta::FrameSettings {
            exposure_us: v(p::ACTUAL_EXPOS) as f64,
            gains: [
                gain(p::GAINR),
                gain(p::GAING),
                gain(p::GAINGB),
                gain(p::GAINB),
            ],
            window: crate::circbuf::meta::WindowSettings {
                left: v(p::WOI_LEFT),
                top: v(p::WOI_TOP),
                width: v(p::WOI_WIDTH),
                height: v(p::WOI_HEIGHT),
                decimation_x: v(p::DCM_HOR),
                decimation_y: v(p::DCM_VERT),
            },
        })
    }
}
