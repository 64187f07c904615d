//! Live processing: the DSI of the running camera.
//!
//! A worker thread (at a lower scheduling priority than everything else, so it never delays
//! the frame thread or the image path) waits on the compressor-done interrupts, finds the
//! newest frame number that all ports hold in the **raw frame memory** (`hw::framemem`: the
//! sensor channel's 12-bit Bayer readout — the source on the camera as in the simulation; the
//! JPEG/JP4 rings are not decoded), and processes it if it is due (frame mod `every` = 0).
//! Due frames that pass while a frame is being processed are skipped and counted — the worker
//! always goes on with the newest one.
//!
//! Per frame: the rig of the readout window ([`super::rawframe::rig_for_window`]), the pass
//! planner — following the previous DSI (strong tiles refined from their old disparity, weak
//! ones swept) or a full sweep each time — and optionally one texture pass at the measured
//! disparities. The backend is the FPGA tile processor when the bitstream has one (and
//! `backend` is not `software`), the software backend otherwise; the choice and its reason are
//! published. A failed FPGA run (timeout, device error) is logged and counted, the device is
//! reset, the frame is redone in software and the software backend is used from then on.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::backend::{ProcessorConfig, RunResults, SoftwareBackend};
use super::correlation::CorrelationConfig;
use super::dsi::Dsi;
use super::fpga::{self, FpgaBackend, FpgaError, Texture16};
use super::geometry::Rig;
use super::image::Frame;
use super::planner::{self, PassBackend, PlanConfig, PlanReport, SoftwarePasses};
use super::rawframe::{ReadoutWindow, frame_from_raw, rig_for_window};
use super::tasks::{Task, TaskList, ops};
use crate::hw::framemem::{self, RawFrameHeader};
use crate::hw::regmap::tileproc as tp;
use crate::hw::{Hardware, IrqKind, SharedBuffer};

/// Which backend to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// The FPGA when the bitstream has a tile processor, software otherwise.
    Auto,
    Fpga,
    Software,
}

/// How each frame is planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerMode {
    /// Start from the previous DSI.
    Follow,
    /// Sweep the whole range every frame.
    Sweep,
}

/// Live-processing settings (`[tileproc]` in the config).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveConfig {
    pub enabled: bool,
    pub backend: BackendChoice,
    /// Process frames whose number is a multiple of this.
    pub every: u32,
    /// Disparity range to sweep, in full-sensor pixels (scaled by the readout's decimation).
    pub disparity_range: [f32; 2],
    /// Tiles weaker than this are not refined, and are swept again when following.
    pub min_strength: f32,
    pub refine_passes: usize,
    pub planner: PlannerMode,
    /// Compute the combined texture after each DSI.
    pub textures: bool,
    /// FPGA run timeout on top of twice the device's own time for the list.
    pub timeout_ms: u64,
    /// DSIs kept for `?frame=N`.
    pub keep: usize,
    /// Software worker threads (0 = all cores).
    pub threads: usize,
}

impl Default for LiveConfig {
    fn default() -> Self {
        LiveConfig {
            enabled: true,
            backend: BackendChoice::Auto,
            every: 1,
            disparity_range: [0.0, 32.0],
            min_strength: 0.2,
            refine_passes: 3,
            planner: PlannerMode::Follow,
            textures: true,
            timeout_ms: 5000,
            keep: 8,
            threads: 0,
        }
    }
}

/// Timings of one DSI.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Timings {
    /// From starting the frame to publishing it, s.
    pub total_s: f64,
    pub read_s: f64,
    pub plan_s: f64,
    pub texture_s: f64,
    pub passes: usize,
    pub tasks: usize,
    /// Device time summed over the runs (FPGA), µs.
    pub device_us: u64,
}

/// One processed frame.
#[derive(Debug, Clone)]
pub struct DsiFrame {
    pub frame: u32,
    pub window: ReadoutWindow,
    /// The rig of the window (disparity ↔ depth, ray directions).
    pub rig: Arc<Rig>,
    pub dsi: Dsi,
    pub texture: Option<Texture16>,
    pub backend: &'static str,
    /// "sweep" or "follow".
    pub plan: &'static str,
    pub min_strength: f32,
    pub disparity_range: [f32; 2],
    pub timings: Timings,
}

/// The backend in use and why.
#[derive(Debug, Clone, Serialize)]
pub struct BackendState {
    pub backend: &'static str,
    pub reason: String,
    pub last_fault: Option<String>,
}

/// Counters and state for `/api/v1/status`.
#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    pub enabled: bool,
    pub backend: &'static str,
    pub reason: String,
    pub last_fault: Option<String>,
    pub processed: u64,
    pub skipped: u64,
    pub faults: u64,
    pub errors: u64,
    pub last_frame: Option<u32>,
    pub last_seconds: Option<f64>,
    pub every: u32,
}

type Listener = Box<dyn Fn(&Arc<DsiFrame>) + Send + Sync>;

/// The live processor: its thread, published results and counters.
pub struct LiveProcessor {
    pub config: LiveConfig,
    state: Mutex<BackendState>,
    history: Mutex<VecDeque<Arc<DsiFrame>>>,
    listeners: Mutex<Vec<Listener>>,
    processed: AtomicU64,
    skipped: AtomicU64,
    faults: AtomicU64,
    errors: AtomicU64,
    stop: AtomicBool,
    thread: Mutex<Option<JoinHandle<()>>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Why live processing cannot start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("the hardware has no frame memory ([hw] tile_mem)")]
    NoFrameMemory,
    #[error("--tileproc fpga: {0}")]
    FpgaRequired(String),
    #[error("cannot start the tile-processor thread: {0}")]
    Spawn(std::io::Error),
    #[error("interrupts: {0}")]
    Irq(#[from] crate::hw::IrqError),
}

enum Active {
    Fpga(Box<FpgaBackend>),
    Software,
}

impl LiveProcessor {
    /// Chooses the backend (logged), starts the worker. `calibration`: the rig on the full
    /// sensor.
    pub fn start(
        hw: &Hardware,
        ports: usize,
        calibration: Rig,
        config: LiveConfig,
    ) -> Result<Arc<LiveProcessor>, LiveError> {
        let mem = hw.tile_mem.clone().ok_or(LiveError::NoFrameMemory)?;
        let correlation = CorrelationConfig::default();
        let timeout = Duration::from_millis(config.timeout_ms);
        let (active, reason) = match config.backend {
            BackendChoice::Software => (Active::Software, "--tileproc software".to_string()),
            choice => match fpga::probe(hw)
                .map_err(FpgaError::NotPresent)
                .and_then(|()| FpgaBackend::open(hw, timeout, correlation))
            {
                Ok(b) => (
                    Active::Fpga(Box::new(b)),
                    "the bitstream has a tile processor".to_string(),
                ),
                Err(e) if choice == BackendChoice::Fpga => {
                    return Err(LiveError::FpgaRequired(e.to_string()));
                }
                Err(e) => (Active::Software, e.to_string()),
            },
        };
        let backend = match active {
            Active::Fpga(_) => "fpga",
            Active::Software => "software",
        };
        tracing::info!(backend, reason = %reason, "tile processor backend");
        let kinds: Vec<IrqKind> = (0..ports).map(IrqKind::CompressorDone).collect();
        let irq = hw.interrupts.open(&kinds)?;
        let live = Arc::new(LiveProcessor {
            state: Mutex::new(BackendState {
                backend,
                reason,
                last_fault: None,
            }),
            history: Mutex::new(VecDeque::new()),
            listeners: Mutex::new(Vec::new()),
            processed: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
            faults: AtomicU64::new(0),
            errors: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            thread: Mutex::new(None),
            config,
        });
        let cameras = calibration.cameras.len();
        if live.config.enabled && ports < cameras {
            let mut state = lock(&live.state);
            state.reason = format!("live processing needs {cameras} ports, {ports} run");
            tracing::warn!(ports, cameras, "live tile processing off: too few ports");
        } else if live.config.enabled {
            let worker = Worker {
                live: live.clone(),
                mem,
                ports,
                calibration,
                active,
                rigs: None,
                previous: None,
            };
            let handle = std::thread::Builder::new()
                .name("tileproc".into())
                .spawn(move || worker.run(irq))
                .map_err(LiveError::Spawn)?;
            *lock(&live.thread) = Some(handle);
        }
        Ok(live)
    }

    /// Calls `f` with every new DSI (from the worker thread; `f` must not block).
    pub fn subscribe(&self, f: impl Fn(&Arc<DsiFrame>) + Send + Sync + 'static) {
        lock(&self.listeners).push(Box::new(f));
    }

    pub fn latest(&self) -> Option<Arc<DsiFrame>> {
        lock(&self.history).back().cloned()
    }

    /// A recent DSI by frame number.
    pub fn frame(&self, frame: u32) -> Option<Arc<DsiFrame>> {
        lock(&self.history)
            .iter()
            .rev()
            .find(|d| d.frame == frame)
            .cloned()
    }

    /// Frame numbers kept.
    pub fn frames(&self) -> Vec<u32> {
        lock(&self.history).iter().map(|d| d.frame).collect()
    }

    pub fn report(&self) -> LiveReport {
        let state = lock(&self.state).clone();
        let latest = self.latest();
        LiveReport {
            enabled: self.config.enabled,
            backend: state.backend,
            reason: state.reason,
            last_fault: state.last_fault,
            processed: self.processed.load(Ordering::Relaxed),
            skipped: self.skipped.load(Ordering::Relaxed),
            faults: self.faults.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
            last_frame: latest.as_ref().map(|d| d.frame),
            last_seconds: latest.as_ref().map(|d| d.timings.total_s),
            every: self.config.every,
        }
    }

    /// Stops the worker (the run in progress finishes first).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = lock(&self.thread).take() {
            let _ = h.join();
        }
    }

    fn publish(&self, d: DsiFrame) {
        let d = Arc::new(d);
        {
            let mut h = lock(&self.history);
            h.push_back(d.clone());
            while h.len() > self.config.keep.max(1) {
                h.pop_front();
            }
        }
        self.processed.fetch_add(1, Ordering::Relaxed);
        for l in lock(&self.listeners).iter() {
            l(&d);
        }
    }
}

/// Why one frame could not be processed.
#[derive(Debug, thiserror::Error)]
enum FrameError {
    #[error(transparent)]
    Raw(#[from] framemem::RawFrameError),
    #[error("ports' readouts differ (port {0})")]
    Windows(usize),
    #[error("mirrored readouts are not supported")]
    Mirrored,
    #[error(transparent)]
    Image(#[from] super::image::ImageError),
    #[error(transparent)]
    Backend(#[from] super::backend::BackendError),
    #[error(transparent)]
    Fpga(#[from] FpgaError),
}

struct Worker {
    live: Arc<LiveProcessor>,
    mem: SharedBuffer,
    ports: usize,
    calibration: Rig,
    active: Active,
    /// The rig of the last window (and its software backend).
    rigs: Option<(ReadoutWindow, Arc<Rig>, SoftwareBackend)>,
    previous: Option<Arc<DsiFrame>>,
}

/// Lowers the calling thread's priority (its software workers inherit it).
fn lower_priority() {
    // SAFETY: setpriority with who = 0 changes only the calling thread's nice value.
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 10) };
    if r != 0 {
        tracing::debug!("cannot lower the tile-processor thread's priority");
    }
}

impl Worker {
    fn run(mut self, mut irq: Box<dyn crate::hw::InterruptSource>) {
        lower_priority();
        let every = self.live.config.every.max(1);
        let mut last: Option<u32> = None;
        let mut events = Vec::new();
        while !self.live.stop.load(Ordering::Acquire) {
            events.clear();
            if irq.wait(Duration::from_millis(50), &mut events).is_err() {
                std::thread::sleep(Duration::from_millis(50));
            }
            // The newest due frame that every port holds (a port's compressor may have
            // skipped a frame under load).
            let Some(due) = self.newest_common(every) else {
                continue;
            };
            if last.is_some_and(|l| due <= l) {
                continue;
            }
            if let Some(l) = last {
                let missed = ((due - l) / every).saturating_sub(1);
                self.live
                    .skipped
                    .fetch_add(missed as u64, Ordering::Relaxed);
            }
            last = Some(due);
            match self.process(due) {
                Ok(d) => {
                    let d = Arc::new(d);
                    self.previous = Some(d.clone());
                    self.live.publish((*d).clone());
                }
                Err(e) => {
                    self.live.errors.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(frame = due, error = %e, "frame not processed");
                }
            }
        }
    }

    fn newest_common(&self, every: u32) -> Option<u32> {
        let slots = crate::hw::regmap::tileproc::mem::FRAME_SLOTS as u32;
        let mut candidates: Vec<u32> = (0..slots)
            .filter_map(|slot| framemem::slot_header(&self.mem, 0, slot))
            .map(|h| h.frame)
            .filter(|&f| f != u32::MAX && f % every == 0)
            .collect();
        candidates.sort_unstable_by(|a, b| b.cmp(a));
        candidates.into_iter().find(|&f| {
            (1..self.ports)
                .all(|p| framemem::slot_header(&self.mem, p, f).is_some_and(|h| h.frame == f))
        })
    }

    fn headers(&self, frame: u32) -> Result<RawFrameHeader, FrameError> {
        let mut first: Option<RawFrameHeader> = None;
        for port in 0..self.ports {
            let h = framemem::slot_header(&self.mem, port, frame)
                .filter(|h| h.frame == frame)
                .ok_or(framemem::RawFrameError::Missing { port, frame })?;
            if h.flags != 0 {
                return Err(FrameError::Mirrored);
            }
            match first {
                None => first = Some(h),
                Some(f) if ReadoutWindow::of(&f) != ReadoutWindow::of(&h) => {
                    return Err(FrameError::Windows(port));
                }
                _ => {}
            }
        }
        first.ok_or(FrameError::Windows(0))
    }

    fn rig_for(&mut self, window: ReadoutWindow) -> (Arc<Rig>, SoftwareBackend) {
        if let Some((w, rig, sw)) = &self.rigs {
            if *w == window {
                return (rig.clone(), sw.clone());
            }
        }
        let rig = Arc::new(rig_for_window(&self.calibration, &window));
        let sw = SoftwareBackend::new(
            (*rig).clone(),
            ProcessorConfig {
                threads: self.live.config.threads,
                ..ProcessorConfig::default()
            },
        );
        self.rigs = Some((window, rig.clone(), sw.clone()));
        (rig, sw)
    }

    fn process(&mut self, frame: u32) -> Result<DsiFrame, FrameError> {
        let start = Instant::now();
        let header = self.headers(frame)?;
        let window = ReadoutWindow::of(&header);
        let (rig, software) = self.rig_for(window);
        let config = &self.live.config;
        let d = window.decimation as f32;
        let plan = PlanConfig {
            disparity_range: [config.disparity_range[0] / d, config.disparity_range[1] / d],
            refine_passes: config.refine_passes,
            min_strength: config.min_strength,
            ..PlanConfig::default()
        };
        let previous = self
            .previous
            .as_ref()
            .filter(|p| config.planner == PlannerMode::Follow && p.window == window)
            .cloned();
        if let Active::Fpga(fpga) = &mut self.active {
            let outcome = fpga.set_geometry(&rig).and_then(|()| {
                fpga.latch(frame)?;
                run_plan(
                    fpga.as_mut(),
                    &plan,
                    previous.as_ref().map(|p| &p.dsi),
                    config.textures,
                )
            });
            match outcome {
                Ok(mut out) => {
                    out.texture = out.texture.or_else(|| fpga.take_texture());
                    return Ok(out.finish(frame, window, rig, "fpga", &plan, start, 0.0));
                }
                Err(
                    e @ FpgaError::Device {
                        code: tp::ERR_FRAME,
                    },
                ) => {
                    // The frame left the frame memory before the device latched it: this
                    // frame is lost (counted as an error), the device is fine.
                    return Err(FrameError::Fpga(e));
                }
                Err(e) => {
                    let message = format!("frame {frame}: {e}");
                    tracing::warn!(error = %e, frame, "FPGA tile processor failed; falling back to software");
                    let _ = fpga.reset();
                    self.live.faults.fetch_add(1, Ordering::Relaxed);
                    let mut state = lock(&self.live.state);
                    state.backend = "software";
                    state.reason = format!("fallback after an FPGA fault ({message})");
                    state.last_fault = Some(message);
                    drop(state);
                    self.active = Active::Software;
                }
            }
        }
        let read = Instant::now();
        let frames = (0..self.ports)
            .map(|p| {
                let (h, samples) = framemem::read_raw_frame(&self.mem, p, frame)?;
                Ok(frame_from_raw(&h, &samples)?)
            })
            .collect::<Result<Vec<Frame>, FrameError>>()?;
        let read_s = read.elapsed().as_secs_f64();
        let mut passes = SoftwarePasses {
            backend: &software,
            frames: &frames,
        };
        let out = run_plan(
            &mut passes,
            &plan,
            previous.as_ref().map(|p| &p.dsi),
            config.textures,
        )?;
        Ok(out.finish(frame, window, rig, "software", &plan, start, read_s))
    }
}

/// What a plan (and the texture pass) produced.
pub struct PlanOutput {
    pub dsi: Dsi,
    pub report: PlanReport,
    pub texture: Option<Texture16>,
    pub texture_s: f64,
    pub texture_tasks: usize,
    pub plan: &'static str,
}

impl PlanOutput {
    #[allow(clippy::too_many_arguments)]
    fn finish(
        self,
        frame: u32,
        window: ReadoutWindow,
        rig: Arc<Rig>,
        backend: &'static str,
        plan: &PlanConfig,
        start: Instant,
        read_s: f64,
    ) -> DsiFrame {
        let tasks = self.report.passes.iter().map(|p| p.tasks).sum::<usize>() + self.texture_tasks;
        DsiFrame {
            frame,
            window,
            rig,
            dsi: self.dsi,
            texture: self.texture,
            backend,
            plan: self.plan,
            min_strength: plan.min_strength,
            disparity_range: plan.disparity_range,
            timings: Timings {
                total_s: start.elapsed().as_secs_f64(),
                read_s,
                plan_s: self.report.seconds,
                texture_s: self.texture_s,
                passes: self.report.passes.len() + (self.texture_tasks > 0) as usize,
                tasks,
                device_us: 0,
            },
        }
    }
}

/// Software results of a texture pass → the combined image.
fn texture_of(results: &RunResults, tiles_x: usize, tiles_y: usize) -> Texture16 {
    let image = results.texture(tiles_x, tiles_y);
    Texture16 {
        width: image.width,
        height: image.height,
        data: image.quantised(),
    }
}

/// One frame's work as the live processor does it: sweep (no previous DSI) or follow, then
/// the texture pass (every tile at its measured disparity, or its last probe / 0 if it has
/// none). Public for the rate measurements.
pub fn run_plan<B: PassBackend>(
    backend: &mut B,
    plan: &PlanConfig,
    previous: Option<&Dsi>,
    textures: bool,
) -> Result<PlanOutput, B::Error>
where
    B::Error: From<super::tasks::TaskError>,
{
    let (dsi, report, kind) = match previous {
        Some(p) => {
            let (d, r) = planner::follow_on(backend, p, plan)?;
            (d, r, "follow")
        }
        None => {
            let (d, r) = planner::sweep_and_refine_on(backend, plan)?;
            (d, r, "sweep")
        }
    };
    let mut out = PlanOutput {
        texture: None,
        texture_s: 0.0,
        texture_tasks: 0,
        plan: kind,
        dsi,
        report,
    };
    if textures {
        let t0 = Instant::now();
        let (tx, ty) = backend.grid();
        let mut list = TaskList::new(backend.cameras(), tx, ty)?;
        list.tasks.reserve(tx * ty);
        for (i, e) in out.dsi.entries.iter().enumerate() {
            let d = if e.disparity.is_finite() {
                e.disparity
            } else if e.target.is_finite() {
                e.target
            } else {
                0.0
            };
            list.push(Task {
                ops: ops::TEXTURE,
                tile_x: (i % tx) as u16,
                tile_y: (i / tx) as u16,
                disparity: d,
                centres: Vec::new(),
            })?;
        }
        let results = backend.run_pass(&list, None)?;
        if results.tiles.iter().any(|t| t.texture.is_some()) {
            out.texture = Some(texture_of(&results, tx, ty));
        }
        out.texture_tasks = list.tasks.len();
        out.texture_s = t0.elapsed().as_secs_f64();
    }
    Ok(out)
}
