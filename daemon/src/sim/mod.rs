//! The built-in simulation of the camera: a model of the x393 FPGA and its MT9P006 sensors
//! *behind the register bus*. camd's drivers run against it unchanged; it knows registers and
//! memory, nothing of the drivers.
//!
//! Time is simulated. With [`ClockMode::Stepped`] it moves only when a test says so
//! ([`Simulator::step`], [`Simulator::advance_ns`]), which makes every test deterministic.
//! With [`ClockMode::FreeRunning`] a clock thread follows the wall clock, as the real FPGA does;
//! syncs that the machine was too busy to deliver on time are delivered late, in a burst, and
//! show up as missed interrupts — again as on the camera.
//!
//! Inspection methods (`captured`, `register_history`, ...) are the test bench's logic
//! analyser: they read the model's state directly and are never used by camd itself.

pub mod cmdseq;
pub mod compressor;
pub mod fpga;
pub mod histogram;
pub mod i2cseq;
pub mod imaging;
pub mod irq;
pub mod light;
pub mod scene;
pub mod sensor;
pub mod tileproc;
pub mod worker;

use crate::frameno::FrameNo;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::hw::bus::{Region, RegisterBackend};
use crate::hw::regmap::{self, PORTS};
use crate::hw::{BackendKind, Hardware, SharedBuffer};

pub use fpga::{I2cDelivery, RegWrite, WriteVia};
pub use sensor::{CapturedSettings, SensorWindow};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMode {
    FreeRunning,
    Stepped,
}

#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Sensors connected (1..=4).
    pub ports: usize,
    pub clock: ClockMode,
    /// Frame-sync period the generators start with after "bitstream load" (camd reprograms it).
    pub initial_period_ns: u64,
    /// Bytes of each port's circular buffer.
    pub circbuf_bytes: usize,
}

/// How much the simulation remembers for inspection (the bench's logic analyser): rings of the
/// last register writes, I²C transactions and per-frame sensor settings, each bounded. What a
/// test reads back must still be there; a daemon running for days should hold no more than it
/// serves, and no log it never reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InspectionLimits {
    /// Register writes ([`Simulator::register_history`]); 0 keeps none.
    pub register_writes: usize,
    /// I²C transactions ([`Simulator::drain_i2c_log`]); 0 keeps none.
    pub i2c_transactions: usize,
    /// Frames per port whose sensor settings are kept ([`Simulator::captured`]).
    pub captured_frames: usize,
}

impl Default for InspectionLimits {
    /// Enough for any test bench's run.
    fn default() -> Self {
        InspectionLimits {
            register_writes: fpga::HISTORY_LEN,
            i2c_transactions: fpga::HISTORY_LEN,
            captured_frames: sensor::CAPTURED_HISTORY,
        }
    }
}

/// Appends `item` to a ring of at most `limit` entries (none if 0), dropping the oldest.
fn push_bounded<T>(ring: &mut std::collections::VecDeque<T>, limit: usize, item: T) {
    if limit == 0 {
        return;
    }
    while ring.len() >= limit {
        ring.pop_front();
    }
    ring.push_back(item);
}

/// Shrinks a ring to its `limit` newest entries and gives back the memory it no longer needs.
fn trim_to<T>(ring: &mut std::collections::VecDeque<T>, limit: usize) {
    let excess = ring.len().saturating_sub(limit);
    ring.drain(..excess);
    ring.shrink_to_fit();
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            ports: PORTS,
            clock: ClockMode::Stepped,
            initial_period_ns: 1_000_000_000 / 30,
            circbuf_bytes: 1 << 20,
        }
    }
}

/// Fixed epoch for stepped runs, so timestamps are reproducible (2026-01-01T00:00:00Z).
const STEPPED_EPOCH_US: u64 = 1_767_225_600_000_000;

struct Shared {
    fpga: Mutex<fpga::Fpga>,
    clock: ClockMode,
    started: Instant,
    /// Wakes the free-running clock when timing changed or on shutdown.
    replan: Condvar,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, fpga::Fpga> {
        // A panic in another thread while holding the lock leaves a consistent-enough model.
        self.fpga.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wall_ns(&self) -> u64 {
        self.started.elapsed().as_nanos() as u64
    }

    /// The model, brought up to the present (free-running) before an access.
    fn current(&self) -> MutexGuard<'_, fpga::Fpga> {
        let mut fpga = self.lock();
        if self.clock == ClockMode::FreeRunning {
            let now = self.wall_ns();
            fpga.advance_to(now);
        }
        fpga
    }
}

/// The FPGA register window as the simulated device answers it.
struct SimRegisters(Arc<Shared>);

impl RegisterBackend for SimRegisters {
    fn len(&self) -> usize {
        regmap::REGS_BYTES
    }
    fn read32(&self, offset: usize) -> u32 {
        self.0.current().read_word((offset / 4) as u32)
    }
    fn write32(&self, offset: usize, value: u32) {
        let mut fpga = self.0.current();
        fpga.write_word((offset / 4) as u32, value, WriteVia::Cpu);
        if std::mem::take(&mut fpga.timing_changed) {
            self.0.replan.notify_all();
        }
    }
}

pub struct Simulator {
    shared: Arc<Shared>,
    irq: Arc<irq::SimIrqLines>,
    circbuf: Vec<SharedBuffer>,
    histograms: Vec<SharedBuffer>,
    /// Tile-processor memory with the raw frame memory (`hw::regmap::tileproc::mem`).
    tile_mem: SharedBuffer,
    clock_thread: Option<JoinHandle<()>>,
}

impl Simulator {
    pub fn new(config: SimConfig) -> std::io::Result<Self> {
        let ports = config.ports.clamp(1, PORTS);
        let irq = Arc::new(irq::SimIrqLines::default());
        // The model's time zero: the camera clock (epoch) and the wall clock the free-running
        // model follows are read together, so timestamps match this machine's clock.
        let started = Instant::now();
        let epoch_us = match config.clock {
            ClockMode::Stepped => STEPPED_EPOCH_US,
            ClockMode::FreeRunning => SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_micros() as u64)
                .unwrap_or(STEPPED_EPOCH_US),
        };
        let mut fpga = fpga::Fpga::new(ports, epoch_us, irq.clone());
        // Power-on state of the sync generators: the bitstream's default period.
        let period = (config.initial_period_ns / 10).clamp(256, u32::MAX as u64) as u32;
        for port in 0..ports {
            fpga.write_word(
                regmap::ext::port_base(port) + regmap::ext::FRAME_PERIOD,
                period,
                WriteVia::Cpu,
            );
        }
        fpga.history.clear();
        let circbuf = (0..ports)
            .map(|p| SharedBuffer::anonymous(&format!("circbuf{p}"), config.circbuf_bytes))
            .collect::<Result<Vec<_>, _>>()?;
        let histograms = (0..ports)
            .map(|p| {
                SharedBuffer::anonymous(
                    &format!("histograms{p}"),
                    crate::hw::cmprs::HIST_BUFFER_BYTES,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let tile_mem = SharedBuffer::anonymous("tile_mem", regmap::tileproc::mem::BYTES)?;
        let _ = fpga.image.setup.frame_memory.set(tile_mem.clone());
        fpga.tileproc = Some(tileproc::TileProcessor::new(
            tile_mem.clone(),
            irq.clone(),
            config.clock == ClockMode::Stepped,
        ));
        fpga.image.attach(
            &circbuf,
            &histograms,
            irq.clone(),
            config.clock == ClockMode::Stepped,
        );
        let shared = Arc::new(Shared {
            fpga: Mutex::new(fpga),
            clock: config.clock,
            started,
            replan: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let clock_thread = match config.clock {
            ClockMode::Stepped => None,
            ClockMode::FreeRunning => {
                let shared = shared.clone();
                Some(
                    std::thread::Builder::new()
                        .name("sim-clock".into())
                        .spawn(move || run_clock(&shared))?,
                )
            }
        };
        Ok(Simulator {
            shared,
            irq,
            circbuf,
            histograms,
            tile_mem,
            clock_thread,
        })
    }

    /// The hardware as camd's drivers see it.
    pub fn hardware(&self) -> Hardware {
        Hardware {
            kind: BackendKind::Sim,
            regs: Region::new("regs", Arc::new(SimRegisters(self.shared.clone()))),
            circbuf: self.circbuf.clone(),
            histograms: self.histograms.clone(),
            tile_mem: Some(self.tile_mem.clone()),
            interrupts: Arc::new(irq::SimInterruptController {
                lines: self.irq.clone(),
            }),
        }
    }

    pub fn clock_mode(&self) -> ClockMode {
        self.shared.clock
    }

    /// Stepped clock: advances to the next frame sync of any port and returns the ports that
    /// synced with their new frame numbers (empty if every generator is stopped).
    pub fn step(&self) -> Vec<(usize, FrameNo)> {
        let mut fpga = self.shared.lock();
        let Some(t) = fpga.next_sync_ns() else {
            return Vec::new();
        };
        let before: Vec<FrameNo> = fpga.ports.iter().map(|p| p.frame).collect();
        fpga.advance_to(t);
        (0..PORTS)
            .filter(|&p| fpga.ports[p].frame != before[p])
            .map(|p| (p, fpga.ports[p].frame))
            .collect()
    }

    /// Stepped clock: `n` frame syncs of `port`.
    pub fn step_frames(&self, port: usize, n: u32) {
        let target = self.frame(port) + n;
        while self.frame(port) != target {
            if self.step().is_empty() {
                break;
            }
        }
    }

    /// Stepped clock: moves simulated time forward by `ns`, processing what happens on the way.
    pub fn advance_ns(&self, ns: u64) {
        let mut fpga = self.shared.lock();
        let t = fpga.now_ns + ns;
        fpga.advance_to(t);
    }

    pub fn now_ns(&self) -> u64 {
        self.shared.lock().now_ns
    }

    /// Full-width frame counter of a port (the hardware register shows 4 bits).
    pub fn frame(&self, port: usize) -> FrameNo {
        self.shared.lock().ports[port].frame
    }

    /// Settings the sensor of `port` had in effect for `frame`, if still remembered.
    pub fn captured(&self, port: usize, frame: FrameNo) -> Option<CapturedSettings> {
        self.shared.lock().ports[port]
            .sensor
            .captured(frame)
            .cloned()
    }

    /// Removes and returns all remembered captured settings of `port`.
    pub fn drain_captured(&self, port: usize) -> Vec<CapturedSettings> {
        self.shared.lock().ports[port].sensor.drain_captured()
    }

    /// Value of a sensor register as written over I²C.
    pub fn sensor_register(&self, port: usize, register: u8) -> u16 {
        self.shared.lock().ports[port]
            .sensor
            .read_register(register)
    }

    /// Register writes executed so far (CPU writes to plain registers and sequencer commands).
    pub fn register_history(&self) -> Vec<RegWrite> {
        self.shared.lock().history.iter().copied().collect()
    }

    /// I²C transactions completed on the buses, oldest first (the bench's bus analyser).
    pub fn drain_i2c_log(&self) -> Vec<fpga::I2cDelivery> {
        self.shared.lock().i2c_log.drain(..).collect()
    }

    pub fn drain_register_history(&self) -> Vec<RegWrite> {
        self.shared.lock().history.drain(..).collect()
    }

    /// Commands waiting in a command-sequencer page.
    pub fn cmdseq_page_len(&self, port: usize, page: u32) -> usize {
        self.shared.lock().ports[port].cmdseq.page_len(page)
    }

    // ---- image path (sim::compressor, sim::imaging) ------------------------------------

    /// Replaces the scene every camera sees (before the first frame is compressed); `false`
    /// if the compressor already used the default scene.
    pub fn set_radiance_source(&self, source: Arc<dyn imaging::RadianceSource>) -> bool {
        self.shared.lock().image.setup.set_source(source)
    }

    /// The scene the cameras see (the synthetic one unless replaced): ground truth of the
    /// virtual centre camera via `depth_center` / `disparity_center`.
    pub fn radiance_source(&self) -> Arc<dyn imaging::RadianceSource> {
        let setup = self.shared.lock().image.setup.clone();
        setup.source()
    }

    /// Bounds what the simulation remembers for inspection (default: [`InspectionLimits`]'s,
    /// enough for a test bench); trims what is already kept.
    pub fn set_inspection_limits(&self, limits: InspectionLimits) {
        self.shared.lock().set_inspection_limits(limits);
    }

    /// Keeps the pixel pipeline's intermediate images of the last `n` compressed frames of
    /// each port, for [`Self::source_frame`] (0, the default, keeps none).
    pub fn keep_source_frames(&self, n: usize) {
        self.shared.lock().image.setup.set_keep_sources(n);
    }

    /// What the compressor of `port` encoded for `frame`, if kept.
    pub fn source_frame(&self, port: usize, frame: u32) -> Option<compressor::SourceFrame> {
        self.shared.lock().image.source_frame(port, frame)
    }

    /// The scene's light from frame `from` on (`None`: every frame from now on), for every
    /// port. Frames already being exposed keep theirs.
    pub fn set_light(
        &self,
        from: Option<FrameNo>,
        light: light::Light,
    ) -> Result<(), light::LightError> {
        light.check()?;
        self.shared.lock().image.setup.set_light(from, light);
        Ok(())
    }

    /// The light frame `frame` is (or will be) exposed under.
    pub fn light_at(&self, frame: FrameNo) -> light::Light {
        self.shared.lock().image.setup.light_at(frame)
    }

    /// Frames compressed and frames skipped by the compressor of `port`.
    pub fn compressor_counts(&self, port: usize) -> (u32, u32) {
        self.shared.lock().image.counts(port).unwrap_or((0, 0))
    }

    /// Stepped clock: processes events until the compressor of `port` has completed `n` more
    /// frames (or `max_syncs` frame syncs passed); returns the frames completed.
    pub fn run_until_compressed(&self, port: usize, n: u32, max_syncs: u32) -> u32 {
        let start = self.compressor_counts(port).0;
        let mut syncs = 0;
        loop {
            // Counts of compressed frames (not frame numbers): the difference wraps with them.
            let done = self.compressor_counts(port).0.wrapping_sub(start);
            if done >= n || syncs > max_syncs {
                return done;
            }
            let mut fpga = self.shared.lock();
            let Some(t) = fpga.next_event_ns() else {
                return done;
            };
            if fpga.next_sync_ns() == Some(t) {
                syncs += 1;
            }
            fpga.advance_to(t);
        }
    }

    /// Which tile processor the bitstream has (presence, throughput, injected faults); takes
    /// effect from the next run.
    pub fn configure_tile_processor(&self, config: tileproc::TileProcessorConfig) {
        if let Some(tp) = self.shared.lock().tileproc.as_mut() {
            tp.config = config;
        }
    }

    /// The I²C sequencer's own frame counter (lags the port's when a page overran).
    pub fn i2c_frame(&self, port: usize) -> FrameNo {
        self.shared.lock().ports[port].i2c.frame
    }
}

impl Drop for Simulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.replan.notify_all();
        if let Some(thread) = self.clock_thread.take() {
            let _ = thread.join();
        }
    }
}

/// The free-running clock: sleeps until the next event is due in wall time, then advances the
/// model to the present (delivering, late, whatever the machine's load delayed).
fn run_clock(shared: &Shared) {
    // The device model raises its interrupts when they are due, as the FPGA does: without
    // this the kernel may defer each wake-up by the default 50 µs timer slack. Best effort.
    let _ = nix::sys::prctl::set_timerslack(1);
    let mut fpga = shared.lock();
    while !shared.stop.load(Ordering::SeqCst) {
        let now = shared.wall_ns();
        fpga.advance_to(now);
        fpga.timing_changed = false;
        // Wake at the next event, and at least every 100 ms so shutdown is prompt.
        let wait = fpga
            .next_event_ns()
            .map(|t| Duration::from_nanos(t.saturating_sub(now)))
            .unwrap_or(Duration::from_millis(100))
            .min(Duration::from_millis(100));
        if wait.is_zero() {
            continue;
        }
        fpga = shared
            .replan
            .wait_timeout(fpga, wait)
            .unwrap_or_else(|e| e.into_inner())
            .0;
    }
}
