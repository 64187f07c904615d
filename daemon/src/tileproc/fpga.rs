//! The FPGA backend: camd's driver of the tile-processor device (`hw::regmap::tileproc`).
//!
//! A run writes the task list into the device's memory, sets the frame to read and the
//! correlation settings, starts the device and waits for its interrupt (re-reading the status
//! after every wake-up, so an interrupt that came early or twice does no harm) up to a timeout;
//! then it reads the result records — and the texture image if tasks asked for one — back.
//! On a timeout the device is reset and the run fails with [`FpgaError::Timeout`]; an error
//! status becomes [`FpgaError::Device`]. The caller (`tileproc::live`) falls back to the
//! software backend. The rig is uploaded as the device's geometry block whenever it changes.

use std::time::{Duration, Instant};

use super::backend::{RunResults, TileResult};
use super::correlation::CorrelationConfig;
use super::dsi::DsiEntry;
use super::geometry::{Rig, tile_grid};
use super::planner::PassBackend;
use super::tasks::{TaskError, TaskList, ops};
use crate::hw::buffer::BufferError;
use crate::hw::regmap::ext;
use crate::hw::regmap::tileproc::{self as tp, Status, mem};
use crate::hw::{BusError, Hardware, InterruptSource, IrqError, IrqKind, Region, SharedBuffer};

/// Why the FPGA backend failed.
#[derive(Debug, thiserror::Error)]
pub enum FpgaError {
    #[error("no tile processor: {0}")]
    NotPresent(String),
    #[error("register bus: {0}")]
    Bus(#[from] BusError),
    #[error("tile-processor memory: {0}")]
    Memory(#[from] BufferError),
    #[error("tile-processor interrupt: {0}")]
    Irq(#[from] IrqError),
    #[error("tile processor did not complete within {ms} ms (reset)")]
    Timeout { ms: u64 },
    #[error("tile processor reported error {code} ({})", error_name(*code))]
    Device { code: u32 },
    #[error("tile processor results: {0}")]
    Results(String),
    #[error(transparent)]
    Tasks(#[from] TaskError),
    #[error("geometry block: {0}")]
    Geometry(String),
}

/// Name of a device error code.
pub fn error_name(code: u32) -> &'static str {
    match code {
        tp::ERR_TASKS => "bad task list",
        tp::ERR_GEOMETRY => "no or bad geometry",
        tp::ERR_FRAME => "frame not in memory",
        tp::ERR_GRID => "grid does not match the frames",
        tp::ERR_INTERNAL => "internal fault",
        tp::ERR_BUSY => "busy",
        _ => "unknown",
    }
}

/// Whether the hardware has a usable tile processor; `Err` says why not.
pub fn probe(hw: &Hardware) -> Result<(), String> {
    let id = hw.regs.read_word(ext::ID).map_err(|e| e.to_string())?;
    if id >> 16 != ext::ID_MAGIC {
        return Err(format!("unknown bitstream (ID {id:#010x})"));
    }
    let caps = hw.regs.read_word(ext::CAPS).map_err(|e| e.to_string())?;
    if caps & ext::CAP_TILE_PROCESSOR == 0 {
        return Err(format!(
            "the bitstream has no tile processor (capabilities {caps:#010x})"
        ));
    }
    match &hw.tile_mem {
        Some(m) if m.len() >= mem::BYTES => Ok(()),
        Some(m) => Err(format!(
            "tile-processor memory is {} bytes, {} needed",
            m.len(),
            mem::BYTES
        )),
        None => Err("no tile-processor memory is configured ([hw] tile_mem)".into()),
    }
}

/// The combined texture of a run: RGBA, linear, 65535 = 1.0.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture16 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[u16; 4]>,
}

/// The driver.
pub struct FpgaBackend {
    regs: Region,
    mem: SharedBuffer,
    irq: Box<dyn InterruptSource>,
    timeout: Duration,
    geometry: Option<(Rig, (usize, usize))>,
    /// Frame the runs read (set before each plan).
    pub frame: u32,
    correlation: CorrelationConfig,
    texture: Option<Texture16>,
    /// Device time of the last run, µs.
    pub device_us: u32,
}

impl FpgaBackend {
    /// Opens the device (after [`probe`]): interrupt source, interrupt enabled, state reset.
    pub fn open(
        hw: &Hardware,
        timeout: Duration,
        correlation: CorrelationConfig,
    ) -> Result<FpgaBackend, FpgaError> {
        probe(hw).map_err(FpgaError::NotPresent)?;
        let mem = hw
            .tile_mem
            .clone()
            .ok_or_else(|| FpgaError::NotPresent("no memory".into()))?;
        let irq = hw.interrupts.open(&[IrqKind::TileProcessor])?;
        hw.regs.write_word(
            tp::CTRL,
            tp::CTRL_RESET | tp::IRQ_ENABLE << tp::CTRL_IRQ_SHIFT,
        )?;
        Ok(FpgaBackend {
            regs: hw.regs.clone(),
            mem,
            irq,
            timeout,
            geometry: None,
            frame: 0,
            correlation,
            texture: None,
            device_us: 0,
        })
    }

    /// Uploads the rig as the geometry block (only when it changed).
    pub fn set_geometry(&mut self, rig: &Rig) -> Result<(), FpgaError> {
        if self.geometry.as_ref().is_some_and(|(r, _)| r == rig) {
            return Ok(());
        }
        let json = serde_json::to_vec(rig).map_err(|e| FpgaError::Geometry(e.to_string()))?;
        if json.len() > mem::GEOMETRY_MAX {
            return Err(FpgaError::Geometry(format!(
                "{} bytes, at most {}",
                json.len(),
                mem::GEOMETRY_MAX
            )));
        }
        self.mem.write_from(mem::GEOMETRY, &json)?;
        self.regs
            .write_word(tp::GEOMETRY_BYTES, json.len() as u32)?;
        self.regs.write_word(tp::CTRL, tp::CTRL_LOAD_GEOMETRY)?;
        let status = Status(self.regs.read_word(tp::STATUS)?);
        if status.state() == tp::STATE_ERROR && status.error() == tp::ERR_GEOMETRY {
            self.geometry = None;
            return Err(FpgaError::Device {
                code: status.error(),
            });
        }
        let grid = tile_grid(rig.reference.width, rig.reference.height);
        self.geometry = Some((rig.clone(), grid));
        Ok(())
    }

    /// The texture image of the last run that had texture tasks.
    pub fn take_texture(&mut self) -> Option<Texture16> {
        self.texture.take()
    }

    /// Aborts whatever the device does and clears its error.
    pub fn reset(&self) -> Result<(), FpgaError> {
        Ok(self.regs.write_word(tp::CTRL, tp::CTRL_RESET)?)
    }

    /// Writes a command (start or latch) and waits for its completion interrupt; a timeout
    /// resets the device.
    fn command(&mut self, bits: u32, timeout: Duration) -> Result<(), FpgaError> {
        self.regs
            .write_word(tp::CTRL, bits | tp::IRQ_CLEAR << tp::CTRL_IRQ_SHIFT)?;
        let deadline = Instant::now() + timeout;
        let mut events = Vec::new();
        let status = loop {
            let status = Status(self.regs.read_word(tp::STATUS)?);
            if matches!(status.state(), tp::STATE_DONE | tp::STATE_ERROR) {
                break status;
            }
            let now = Instant::now();
            if now >= deadline {
                self.reset()?;
                return Err(FpgaError::Timeout {
                    ms: timeout.as_millis() as u64,
                });
            }
            events.clear();
            self.irq
                .wait((deadline - now).min(Duration::from_millis(50)), &mut events)?;
        };
        if status.state() == tp::STATE_ERROR {
            return Err(FpgaError::Device {
                code: status.error(),
            });
        }
        Ok(())
    }

    /// Has the device copy the raw frames of `frame` (all cameras) into its own buffer; the
    /// runs for `frame` then read that copy however long the plan takes.
    pub fn latch(&mut self, frame: u32) -> Result<(), FpgaError> {
        self.frame = frame;
        self.regs.write_word(tp::FRAME, frame)?;
        let timeout = self.timeout;
        self.command(tp::CTRL_LATCH_FRAMES, timeout)
    }

    /// One run of a task list over the frames of [`Self::frame`].
    pub fn run(
        &mut self,
        tasks: &TaskList,
        correlation: CorrelationConfig,
    ) -> Result<RunResults, FpgaError> {
        let start = Instant::now();
        let bytes = tasks.to_bytes()?;
        if bytes.len() > mem::TASKS_MAX || tasks.tasks.len() * mem::RESULT_BYTES > mem::RESULTS_MAX
        {
            return Err(FpgaError::Tasks(TaskError::TooLarge(format!(
                "{} tasks for the device's memory",
                tasks.tasks.len()
            ))));
        }
        let status = Status(self.regs.read_word(tp::STATUS)?);
        if status.state() == tp::STATE_BUSY {
            self.reset()?;
        }
        self.mem.write_from(mem::TASKS, &bytes)?;
        self.regs.write_word(tp::TASK_BYTES, bytes.len() as u32)?;
        self.regs.write_word(tp::FRAME, self.frame)?;
        self.regs
            .write_word(tp::FAT_ZERO, correlation.fat_zero.to_bits())?;
        self.regs
            .write_word(tp::LPF_SIGMA, correlation.lowpass_sigma.to_bits())?;
        // The device's own time for the list, twice, on top of the configured timeout.
        let ns_per_task = self.regs.read_word(tp::NS_PER_TASK)? as u64;
        let timeout =
            self.timeout + Duration::from_nanos(2 * ns_per_task * tasks.tasks.len() as u64);
        self.command(tp::CTRL_START, timeout)?;
        self.device_us = self.regs.read_word(tp::RUN_US)?;
        let count = self.regs.read_word(tp::RESULTS)? as usize;
        if count != tasks.tasks.len() {
            return Err(FpgaError::Results(format!(
                "{count} records for {} tasks",
                tasks.tasks.len()
            )));
        }
        let mut records = vec![0u8; count * mem::RESULT_BYTES];
        self.mem.read_into(mem::RESULTS, &mut records)?;
        let mut tiles = Vec::with_capacity(count);
        for (task, rec) in tasks
            .tasks
            .iter()
            .zip(records.chunks_exact(mem::RESULT_BYTES))
        {
            let (x, y) = (
                u16::from_le_bytes([rec[0], rec[1]]),
                u16::from_le_bytes([rec[2], rec[3]]),
            );
            if (x, y) != (task.tile_x, task.tile_y) {
                return Err(FpgaError::Results(format!(
                    "record for tile ({x}, {y}) where task ({}, {}) was",
                    task.tile_x, task.tile_y
                )));
            }
            let f = |i: usize| {
                let o = 4 + 4 * i;
                f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]])
            };
            tiles.push(TileResult {
                tile_x: x,
                tile_y: y,
                dsi: DsiEntry {
                    disparity: f(0),
                    strength: f(1),
                    disparity_h: f(2),
                    strength_h: f(3),
                    disparity_v: f(4),
                    strength_v: f(5),
                    target: f(6),
                },
                ..TileResult::default()
            });
        }
        if tasks.tasks.iter().any(|t| t.ops & ops::TEXTURE != 0) {
            let size = self.regs.read_word(tp::TEXTURE_SIZE)?;
            let (w, h) = ((size & 0xffff) as usize, (size >> 16) as usize);
            if w * h * 8 > mem::TEXTURE_MAX {
                return Err(FpgaError::Results(format!("texture of {w}×{h}")));
            }
            let mut bytes = vec![0u8; w * h * 8];
            self.mem.read_into(mem::TEXTURE, &mut bytes)?;
            let data = bytes
                .chunks_exact(8)
                .map(|p| [0, 1, 2, 3].map(|c| u16::from_le_bytes([p[2 * c], p[2 * c + 1]])))
                .collect();
            self.texture = Some(Texture16 {
                width: w,
                height: h,
                data,
            });
        }
        Ok(RunResults {
            tiles,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

impl PassBackend for FpgaBackend {
    type Error = FpgaError;

    fn grid(&self) -> (usize, usize) {
        self.geometry.as_ref().map_or((0, 0), |(_, g)| *g)
    }

    fn cameras(&self) -> usize {
        self.geometry.as_ref().map_or(0, |(r, _)| r.cameras.len())
    }

    fn run_pass(
        &mut self,
        tasks: &TaskList,
        correlation: Option<CorrelationConfig>,
    ) -> Result<RunResults, FpgaError> {
        let c = correlation.unwrap_or(self.correlation);
        self.run(tasks, c)
    }
}
