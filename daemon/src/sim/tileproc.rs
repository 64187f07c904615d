//! The simulated tile-processor device: the register block at word 0xe80 and the memory
//! region (`Hardware::tile_mem`) of `hw::regmap::tileproc`, behind the same bus as the rest of
//! the FPGA. It knows registers and memory only.
//!
//! A run: the CPU leaves a task list (the `tileproc::tasks` binary format) at `mem::TASKS`,
//! sets `TASK_BYTES`, `FRAME` and the correlation settings, and writes `CTRL_START`. The device
//! reads the four ports' raw frames of `FRAME` from the frame memory, runs the core kernels
//! (the `tileproc` pipeline) with every camera's tile centre rounded to 1/128 px — the
//! resolution of the x393 MCLT module's fractional shifts — writes one result record per
//! task, the overlap-added texture image if any task asked for textures, sets the status to
//! done and raises the tile-processor interrupt. `CTRL_LATCH_FRAMES` first copies a frame
//! number's raw frames into the device, so a multi-pass plan keeps reading the same frame
//! while the sensor channels go on overwriting their slots. The rig comes from the geometry block
//! (`CTRL_LOAD_GEOMETRY`): on the camera that is calibration data the driver uploads.
//!
//! Time: a run takes `tasks × ns_per_task` of simulated time (configurable throughput; the
//! default models 1024 clocks per task at 250 MHz: the Bayer MCLT's 256 clocks for each of the
//! four cameras). The pixel work runs on a worker thread, never under the FPGA lock; with the
//! stepped clock completion waits for it, free-running a late worker delays completion.
//! For fault tests the device can be told to hang (never complete) or fail
//! (`ERR_INTERNAL`), optionally after some good runs.

use std::sync::Arc;

use crossbeam::channel::{Receiver, Sender, TryRecvError};

use super::irq::SimIrqLines;
use super::worker::DeviceWorker;
use crate::hw::SharedBuffer;
use crate::hw::framemem::read_raw_frame;
use crate::hw::irq::IrqKind;
use crate::hw::regmap::PORTS;
use crate::hw::regmap::tileproc::{self as tp, Status, mem};
use crate::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use crate::tileproc::correlation::CorrelationConfig;
use crate::tileproc::geometry::Rig;
use crate::tileproc::image::Frame;
use crate::tileproc::rawframe::frame_from_raw;
use crate::tileproc::tasks::{TaskList, ops};

/// What the simulated device does wrong, for fault tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TileFault {
    #[default]
    None,
    /// Runs never complete: status stays busy, no interrupt.
    Hang,
    /// Runs complete with `ERR_INTERNAL`.
    Error,
}

/// The simulated device's configuration ("which bitstream").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileProcessorConfig {
    /// The bitstream has a tile processor (capability bit).
    pub present: bool,
    /// Device time per task, ns.
    pub ns_per_task: u32,
    pub fault: TileFault,
    /// Runs that complete normally before the fault sets in.
    pub fault_after_runs: u32,
}

impl Default for TileProcessorConfig {
    fn default() -> Self {
        TileProcessorConfig {
            present: true,
            // 1024 clocks at 250 MHz.
            ns_per_task: 4096,
            fault: TileFault::None,
            fault_after_runs: 0,
        }
    }
}

struct Job {
    /// Latch the frames only (no tasks).
    latch: bool,
    generation: u64,
    tasks: Vec<u8>,
    frame: u32,
    rig: Arc<Rig>,
    correlation: CorrelationConfig,
}

struct Output {
    /// A latch completed.
    latched: bool,
    records: Vec<u8>,
    results: u32,
    texture: Option<(u16, u16, Vec<u8>)>,
}

struct JobResult {
    generation: u64,
    output: Result<Output, u32>,
}

struct Active {
    generation: u64,
    /// Completion time; `None` = hung.
    next_ns: Option<u64>,
    started_ns: u64,
    fail: bool,
}

/// The device.
pub struct TileProcessor {
    pub config: TileProcessorConfig,
    mem: SharedBuffer,
    irq: Arc<SimIrqLines>,
    blocking: bool,
    task_bytes: u32,
    frame: u32,
    fat_zero: u32,
    lpf_sigma: u32,
    geometry_bytes: u32,
    geometry: Option<Arc<Rig>>,
    state: u32,
    error: u32,
    irq_enabled: bool,
    irq_pending: bool,
    runs: u32,
    started: u32,
    results: u32,
    texture_size: u32,
    run_us: u32,
    generation: u64,
    active: Option<Active>,
    worker: DeviceWorker<Job, JobResult>,
}

/// Simulated time a late worker waits before completion is looked at again.
const RETRY_NS: u64 = 1_000_000;

impl TileProcessor {
    pub fn new(mem: SharedBuffer, irq: Arc<SimIrqLines>, blocking: bool) -> Self {
        let worker_mem = mem.clone();
        let worker = DeviceWorker::spawn("sim-tileproc".into(), 2, move |jobs, outputs| {
            run_worker(worker_mem, jobs, outputs)
        });
        let defaults = CorrelationConfig::default();
        TileProcessor {
            config: TileProcessorConfig::default(),
            mem,
            irq,
            blocking,
            task_bytes: 0,
            frame: 0,
            fat_zero: defaults.fat_zero.to_bits(),
            lpf_sigma: defaults.lowpass_sigma.to_bits(),
            geometry_bytes: 0,
            geometry: None,
            state: tp::STATE_IDLE,
            error: 0,
            irq_enabled: false,
            irq_pending: false,
            runs: 0,
            started: 0,
            results: 0,
            texture_size: 0,
            run_us: 0,
            generation: 0,
            active: None,
            worker,
        }
    }

    /// Whether `word` belongs to the device's register block.
    pub fn decodes(word: u32) -> bool {
        (tp::CTRL..tp::CTRL + 0x10).contains(&word)
    }

    pub fn read(&self, word: u32) -> u32 {
        if !self.config.present {
            return 0;
        }
        match word {
            tp::STATUS => {
                Status::encode(
                    self.state,
                    self.irq_pending,
                    self.irq_enabled,
                    self.error,
                    self.runs,
                )
                .0
            }
            tp::TASK_BYTES => self.task_bytes,
            tp::FRAME => self.frame,
            tp::FAT_ZERO => self.fat_zero,
            tp::LPF_SIGMA => self.lpf_sigma,
            tp::GEOMETRY_BYTES => self.geometry_bytes,
            tp::RESULTS => self.results,
            tp::TEXTURE_SIZE => self.texture_size,
            tp::NS_PER_TASK => self.config.ns_per_task,
            tp::RUN_US => self.run_us,
            _ => 0,
        }
    }

    pub fn write(&mut self, word: u32, value: u32, now_ns: u64) {
        if !self.config.present {
            return;
        }
        match word {
            tp::CTRL => self.control(value, now_ns),
            tp::TASK_BYTES => self.task_bytes = value,
            tp::FRAME => self.frame = value,
            tp::FAT_ZERO => self.fat_zero = value,
            tp::LPF_SIGMA => self.lpf_sigma = value,
            tp::GEOMETRY_BYTES => self.geometry_bytes = value,
            _ => {}
        }
    }

    fn fail(&mut self, code: u32) {
        self.state = tp::STATE_ERROR;
        self.error = code;
        self.raise();
    }

    fn raise(&mut self) {
        if self.irq_enabled {
            self.irq_pending = true;
            self.irq.raise(IrqKind::TileProcessor);
        }
    }

    fn control(&mut self, value: u32, now_ns: u64) {
        match (value >> tp::CTRL_IRQ_SHIFT) & 3 {
            tp::IRQ_CLEAR => self.irq_pending = false,
            tp::IRQ_DISABLE => self.irq_enabled = false,
            tp::IRQ_ENABLE => self.irq_enabled = true,
            _ => {}
        }
        if value & tp::CTRL_RESET != 0 {
            // Abort: whatever the worker still delivers for this run is dropped.
            self.active = None;
            self.generation += 1;
            self.state = tp::STATE_IDLE;
            self.error = 0;
        }
        if value & tp::CTRL_LOAD_GEOMETRY != 0 {
            self.load_geometry();
        }
        if value & tp::CTRL_LATCH_FRAMES != 0 {
            self.latch(now_ns);
        } else if value & tp::CTRL_START != 0 {
            self.start(now_ns);
        }
    }

    fn load_geometry(&mut self) {
        let len = self.geometry_bytes as usize;
        let mut bytes = vec![0u8; len.min(mem::GEOMETRY_MAX)];
        let parsed = (len <= mem::GEOMETRY_MAX)
            .then(|| self.mem.read_into(mem::GEOMETRY, &mut bytes).ok())
            .flatten()
            .and_then(|()| serde_json::from_slice::<Rig>(&bytes).ok())
            .filter(|rig| !rig.cameras.is_empty() && rig.cameras.len() <= PORTS);
        match parsed {
            Some(rig) => {
                self.geometry = Some(Arc::new(rig));
                if self.state == tp::STATE_ERROR && self.error == tp::ERR_GEOMETRY {
                    self.state = tp::STATE_IDLE;
                    self.error = 0;
                }
            }
            None => {
                self.geometry = None;
                self.fail(tp::ERR_GEOMETRY);
            }
        }
    }

    /// Copies the frames of `FRAME` into the device (DMA at ~800 MB/s of device time).
    fn latch(&mut self, now_ns: u64) {
        if self.active.is_some() {
            self.error = tp::ERR_BUSY;
            return;
        }
        let Some(rig) = self.geometry.clone() else {
            return self.fail(tp::ERR_GEOMETRY);
        };
        self.generation += 1;
        let bytes: u64 = rig
            .cameras
            .iter()
            .map(|c| 2 * c.width as u64 * c.height as u64)
            .sum();
        let job = Job {
            latch: true,
            generation: self.generation,
            tasks: Vec::new(),
            frame: self.frame,
            rig,
            correlation: CorrelationConfig::default(),
        };
        if self.worker.send(job).is_err() {
            return self.fail(tp::ERR_INTERNAL);
        }
        self.state = tp::STATE_BUSY;
        self.error = 0;
        self.active = Some(Active {
            generation: self.generation,
            next_ns: Some(now_ns + bytes * 10 / 8 + 1000),
            started_ns: now_ns,
            fail: false,
        });
    }

    fn start(&mut self, now_ns: u64) {
        if self.active.is_some() {
            // A start while busy is refused; the run in progress goes on.
            self.error = tp::ERR_BUSY;
            return;
        }
        let Some(rig) = self.geometry.clone() else {
            return self.fail(tp::ERR_GEOMETRY);
        };
        let len = self.task_bytes as usize;
        if len > mem::TASKS_MAX {
            return self.fail(tp::ERR_TASKS);
        }
        let mut tasks = vec![0u8; len];
        if self.mem.read_into(mem::TASKS, &mut tasks).is_err() {
            return self.fail(tp::ERR_TASKS);
        }
        // Records of a 12-byte task (no overrides): enough to know the run's length.
        let count = if len >= 24 {
            u32::from_le_bytes([tasks[20], tasks[21], tasks[22], tasks[23]]) as u64
        } else {
            0
        };
        let correlation = CorrelationConfig {
            fat_zero: f32::from_bits(self.fat_zero),
            lowpass_sigma: f32::from_bits(self.lpf_sigma),
            ..CorrelationConfig::default()
        };
        if !(correlation.fat_zero.is_finite()
            && correlation.fat_zero >= 0.0
            && correlation.lowpass_sigma.is_finite()
            && correlation.lowpass_sigma >= 0.0)
        {
            return self.fail(tp::ERR_TASKS);
        }
        self.generation += 1;
        let faulty =
            self.config.fault != TileFault::None && self.started >= self.config.fault_after_runs;
        self.started = self.started.wrapping_add(1);
        let hang = faulty && self.config.fault == TileFault::Hang;
        let fail = faulty && self.config.fault == TileFault::Error;
        if !hang && !fail {
            let job = Job {
                latch: false,
                generation: self.generation,
                tasks,
                frame: self.frame,
                rig,
                correlation,
            };
            if self.worker.send(job).is_err() {
                return self.fail(tp::ERR_INTERNAL);
            }
        }
        self.state = tp::STATE_BUSY;
        self.error = 0;
        self.results = 0;
        self.texture_size = 0;
        let duration = count.max(1) * self.config.ns_per_task as u64;
        self.active = Some(Active {
            generation: self.generation,
            next_ns: (!hang).then_some(now_ns + duration),
            started_ns: now_ns,
            fail,
        });
    }

    pub fn next_event_ns(&self) -> Option<u64> {
        self.active.as_ref().and_then(|a| a.next_ns)
    }

    /// Completion due at `t`.
    pub fn process(&mut self, t: u64) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        if active.next_ns.is_none_or(|n| n > t) {
            return;
        }
        if active.fail {
            self.active = None;
            self.run_us = 0;
            return self.fail(tp::ERR_INTERNAL);
        }
        let output = loop {
            let received = if self.blocking {
                self.worker.recv().map_err(|_| ())
            } else {
                match self.worker.try_recv() {
                    Ok(r) => Ok(r),
                    Err(TryRecvError::Empty) => {
                        // Late worker: look again shortly (the run completes late).
                        active.next_ns = Some(t + RETRY_NS);
                        return;
                    }
                    Err(TryRecvError::Disconnected) => Err(()),
                }
            };
            match received {
                Ok(r) if r.generation == active.generation => break Ok(r.output),
                Ok(_) => continue, // an aborted run's output
                Err(()) => break Err(()),
            }
        };
        let started = active.started_ns;
        self.active = None;
        self.run_us = ((t - started) / 1000) as u32;
        match output {
            Err(()) => self.fail(tp::ERR_INTERNAL),
            Ok(Err(code)) => self.fail(code),
            Ok(Ok(out)) if out.latched => {
                self.state = tp::STATE_DONE;
                self.raise();
            }
            Ok(Ok(out)) => {
                let _ = self.mem.write_from(mem::RESULTS, &out.records);
                if let Some((w, h, pixels)) = &out.texture {
                    let _ = self.mem.write_from(mem::TEXTURE, pixels);
                    self.texture_size = *w as u32 | (*h as u32) << 16;
                }
                std::sync::atomic::fence(std::sync::atomic::Ordering::Release);
                self.results = out.results;
                self.runs = self.runs.wrapping_add(1);
                self.state = tp::STATE_DONE;
                self.raise();
            }
        }
    }
}

/// Rounds a centre to the 1/128-px grid of the FPGA's fractional shifts.
fn quantise(v: f64) -> f32 {
    ((v * 128.0).round() / 128.0) as f32
}

/// The device's own copy of one frame number's raw frames.
type Latched = Option<(u32, Vec<Frame>)>;

fn read_frames(mem: &SharedBuffer, rig: &Rig, frame: u32) -> Result<Vec<Frame>, u32> {
    let mut frames = Vec::with_capacity(rig.cameras.len());
    for port in 0..rig.cameras.len() {
        let (header, samples) = read_raw_frame(mem, port, frame).map_err(|_| tp::ERR_FRAME)?;
        if header.flags != 0
            || header.width as u32 != rig.cameras[port].width
            || header.height as u32 != rig.cameras[port].height
        {
            return Err(tp::ERR_GRID);
        }
        frames.push(frame_from_raw(&header, &samples).map_err(|_| tp::ERR_FRAME)?);
    }
    Ok(frames)
}

fn execute(mem: &SharedBuffer, job: &Job, latched: &mut Latched) -> Result<Output, u32> {
    if job.latch {
        *latched = None;
        let frames = read_frames(mem, &job.rig, job.frame)?;
        *latched = Some((job.frame, frames));
        return Ok(Output {
            latched: true,
            records: Vec::new(),
            results: 0,
            texture: None,
        });
    }
    let mut list = TaskList::from_bytes(&job.tasks).map_err(|_| tp::ERR_TASKS)?;
    let rig = &job.rig;
    let (tx, ty) = crate::tileproc::geometry::tile_grid(rig.reference.width, rig.reference.height);
    if list.check_against(rig.cameras.len(), tx, ty).is_err() {
        return Err(tp::ERR_GRID);
    }
    if list.tasks.len() > mem::RESULTS_MAX / mem::RESULT_BYTES {
        return Err(tp::ERR_TASKS);
    }
    let owned;
    let frames: &[Frame] = match latched {
        Some((f, frames)) if *f == job.frame && frames.len() == rig.cameras.len() => frames,
        _ => {
            owned = read_frames(mem, rig, job.frame)?;
            &owned
        }
    };
    // The datapath's geometry: per camera tile centres on the 1/128-px grid.
    let rotations = rig.rotations();
    for task in list.tasks.iter_mut() {
        let [cx, cy] = task.reference_centre();
        if let Some(centres) = rig.tile_centres_with(&rotations, cx, cy, task.disparity as f64) {
            task.centres = centres
                .iter()
                .map(|c| [quantise(c.centre[0]), quantise(c.centre[1])])
                .collect();
        }
    }
    let backend = SoftwareBackend::new(
        (**rig).clone(),
        ProcessorConfig {
            correlation: job.correlation,
            ..ProcessorConfig::default()
        },
    );
    let run = backend.run(&list, frames).map_err(|_| tp::ERR_TASKS)?;
    let mut records = Vec::with_capacity(run.tiles.len() * mem::RESULT_BYTES);
    for t in &run.tiles {
        records.extend_from_slice(&t.tile_x.to_le_bytes());
        records.extend_from_slice(&t.tile_y.to_le_bytes());
        let e = t.dsi;
        for v in [
            e.disparity,
            e.strength,
            e.disparity_h,
            e.strength_h,
            e.disparity_v,
            e.strength_v,
            e.target,
        ] {
            records.extend_from_slice(&v.to_le_bytes());
        }
    }
    let texture = list
        .tasks
        .iter()
        .any(|t| t.ops & ops::TEXTURE != 0)
        .then(|| {
            let image = run.texture(tx, ty);
            let mut pixels = Vec::with_capacity(image.data.len() * 8);
            for v in image.quantised().iter().flatten() {
                pixels.extend_from_slice(&v.to_le_bytes());
            }
            (image.width as u16, image.height as u16, pixels)
        })
        .filter(|(_, _, p)| p.len() <= mem::TEXTURE_MAX);
    Ok(Output {
        latched: false,
        results: run.tiles.len() as u32,
        records,
        texture,
    })
}

fn run_worker(mem: SharedBuffer, jobs: Receiver<Job>, outputs: Sender<JobResult>) {
    // The device's work stands in for FPGA logic: it must not take CPU from the simulated
    // camera's own threads or camd's frame thread (its kernel pool inherits this).
    // SAFETY: setpriority with who = 0 changes only the calling thread's nice value.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
    let mut latched: Latched = None;
    while let Ok(job) = jobs.recv() {
        let output = execute(&mem, &job, &mut latched);
        if outputs
            .send(JobResult {
                generation: job.generation,
                output,
            })
            .is_err()
        {
            return;
        }
    }
}
