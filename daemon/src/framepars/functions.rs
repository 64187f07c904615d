//! The onchange functions (generic parts): for a frame, compute derived parameters and the
//! sequencer writes that make its parameters take effect on that frame. Sensor registers go
//! through their shadows (`SENSOR_REG_xx`): only registers whose value changes are sent.
//!
//! Each function writes into the pages its latency names: FPGA registers into the command
//! page of the frame itself (executed at its sync), sensor registers into the I²C page of the
//! frame before (the sensor latches at frame start), the shutter width one or two frames
//! before depending on the trigger mode of the exposed frame.

use super::params::{self, Function, ParamId, p};
use super::pending::PendingWrites;
use super::programmer::Ctx;
use super::ring::{self, Ring};
use super::sensor::Geometry;
use super::{ParamWrite, SeqOp, Sequencers};
use crate::frameno::FrameNo;
use crate::hw::mt9p006::TriggerMode;
use crate::hw::regmap::{cmprs, ext, global, sensor};

impl<S: Sequencers> Ctx<'_, S> {
    fn value(&self, frame: FrameNo, id: ParamId) -> u32 {
        self.ring.value(frame, id.index())
    }

    fn trigger_mode(&self, frame: FrameNo) -> TriggerMode {
        params::trigger_mode(self.value(frame, p::TRIG))
    }

    /// Writes a derived parameter into `frame` (propagating) if it changed.
    fn set_derived(&mut self, frame: FrameNo, id: ParamId, new: u32) {
        if self.ring.value(frame, id.index()) != new {
            self.ring.write(frame, id.index(), new, 0, true);
        }
    }

    /// A change the function itself schedules for the next frame (e.g. "single" back to
    /// "stop"), unless the user already wrote that parameter there.
    fn follow_up(&mut self, frame: FrameNo, id: ParamId, new: u32, functions: u32) {
        let next = frame + 1;
        if self.ring.in_ring(next) {
            if !self.ring.page(next).modified.contains(id.index()) {
                self.ring.write(next, id.index(), new, functions, true);
            }
        } else {
            let at = self.now.extend(next);
            self.pending
                .insert(at, PendingWrites::One(ParamWrite::new(id, new)));
        }
    }

    fn emit(&mut self, page: FrameNo, op: SeqOp) {
        let current = self.ring.this();
        self.prog.emit(page, current, op);
    }

    /// Sends the sensor registers in the scratch list for `frame`, `lead` frames ahead,
    /// through the shadows.
    fn sensor_writes(&mut self, frame: FrameNo, lead: u32, force: bool) {
        let writes = std::mem::take(&mut self.prog.scratch);
        for &(register, new) in &writes {
            let shadow = p::sensor_reg(register).index();
            if force
                || self.prog.force_sensor_writes
                || self.ring.value(frame, shadow) != new as u32
            {
                self.emit(
                    frame - lead,
                    SeqOp::I2c {
                        register,
                        value: new,
                    },
                );
                self.ring.write(frame, shadow, new as u32, 0, true);
            }
        }
        self.prog.scratch = writes;
        self.prog.scratch.clear();
    }

    fn command(&mut self, frame: FrameNo, register: u32, data: u32) {
        self.emit(frame, SeqOp::Command { register, data });
    }

    /// Fills the scratch list through `fill` (a sensor's register computation).
    fn registers(
        &mut self,
        fill: impl FnOnce(&dyn super::sensor::Sensor, &mut Vec<super::sensor::RegisterWrite>),
    ) {
        let mut writes = std::mem::take(&mut self.prog.scratch);
        fill(&*self.prog.sensor, &mut writes);
        self.prog.scratch = writes;
    }
}

/// The window after rounding and clamping: output sizes multiples of 16 (the compressor's
/// macroblocks), binning no larger than decimation, even start (keeps the Bayer phase).
pub fn geometry(ring: &Ring, sensor: &dyn super::sensor::Sensor, frame: FrameNo) -> Geometry {
    let v = |id: ParamId| ring.value(frame, id.index());
    let dcm_hor = v(p::DCM_HOR).max(1);
    let dcm_vert = v(p::DCM_VERT).max(1);
    let fit = |requested: u32, dcm: u32, active: u32| {
        let step = 16 * dcm;
        let max = active / step * step;
        (requested / step * step).clamp(step, max.max(step))
    };
    let width = fit(v(p::WOI_WIDTH), dcm_hor, sensor.active_width());
    let height = fit(v(p::WOI_HEIGHT), dcm_vert, sensor.active_height());
    let left = v(p::WOI_LEFT).min(sensor.active_width().saturating_sub(width)) & !1;
    let top = v(p::WOI_TOP).min(sensor.active_height().saturating_sub(height)) & !1;
    Geometry {
        left,
        top,
        width,
        height,
        dcm_hor,
        dcm_vert,
        bin_hor: v(p::BIN_HOR).clamp(1, dcm_hor),
        bin_vert: v(p::BIN_VERT).clamp(1, dcm_vert),
        flip_h: v(p::FLIPH) != 0,
        flip_v: v(p::FLIPV) != 0,
    }
}

pub(super) fn run<S: Sequencers>(ctx: &mut Ctx<S>, function: Function, frame: FrameNo) {
    let port = ctx.prog.port;
    match function {
        Function::SensorRegs => {
            let page = ring::page_index(frame);
            let raw = std::mem::take(&mut ctx.prog.raw_sensor_writes[page]);
            for (word, mut bits) in raw.into_iter().enumerate() {
                while bits != 0 {
                    let register = (word * 64 + bits.trailing_zeros() as usize) as u8;
                    bits &= bits - 1;
                    let new = ctx.value(frame, p::sensor_reg(register)) as u16;
                    ctx.prog.scratch.push((register, new));
                }
            }
            // Raw writes always go out: the shadow already holds the user's value.
            ctx.sensor_writes(frame, 1, true);
        }
        Function::Window => {
            let g = geometry(ctx.ring, &*ctx.prog.sensor, frame);
            ctx.set_derived(frame, p::ACTUAL_WIDTH, g.out_width());
            ctx.set_derived(frame, p::ACTUAL_HEIGHT, g.out_height());
            ctx.set_derived(frame, p::BAYER, g.flip_h as u32 | (g.flip_v as u32) << 1);
            let frame_us = ctx.prog.sensor.frame_time_ns(&g) / 1000;
            ctx.set_derived(frame, p::SENSOR_FRAME_US, frame_us as u32);
            ctx.registers(|sensor, writes| sensor.window_registers(&g, writes));
            let lead = function.latency(ctx.trigger_mode(frame));
            ctx.sensor_writes(frame, lead, false);
        }
        Function::Gains => {
            let gains = [p::GAINR, p::GAING, p::GAINB, p::GAINGB]
                .map(|id| ctx.value(frame, id) as f64 / params::GAIN_ONE as f64);
            ctx.registers(|sensor, writes| sensor.gain_registers(gains, writes));
            ctx.sensor_writes(frame, 1, false);
        }
        Function::TriggerMode => {
            let mode = ctx.trigger_mode(frame);
            ctx.registers(|sensor, writes| sensor.trigger_registers(mode, writes));
            ctx.sensor_writes(frame, 1, false);
        }
        Function::Exposure => {
            let g = geometry(ctx.ring, &*ctx.prog.sensor, frame);
            let row_ns = ctx.prog.sensor.row_time_ns(&g).max(1);
            let exposure_us = ctx.value(frame, p::EXPOS) as u64;
            let rows = ((exposure_us * 1000 + row_ns / 2) / row_ns)
                .clamp(1, ctx.prog.sensor.max_exposure_rows() as u64) as u32;
            ctx.set_derived(frame, p::VEXPOS, rows);
            ctx.set_derived(
                frame,
                p::ACTUAL_EXPOS,
                ((rows as u64 * row_ns + 500) / 1000) as u32,
            );
            let lead = function.latency(ctx.trigger_mode(frame));
            // Two exposed frames sharing one latched width (snapshot → continuous switch):
            // the later write wins; count it so nobody is surprised.
            let page = ring::page_index(frame - lead);
            if let Some((other, other_rows)) = ctx.prog.exposure_pages[page] {
                if other != frame && other_rows != rows {
                    ctx.prog.stats.exposure_conflicts += 1;
                }
            }
            ctx.prog.exposure_pages[page] = Some((frame, rows));
            ctx.registers(|sensor, writes| sensor.exposure_registers(rows, writes));
            // Always sent: the page a width lands in depends on the trigger mode, so after a
            // mode change an earlier write for another frame may sit in this frame's latch —
            // the shadow cannot vouch for the latch, only a later write in the page can.
            ctx.sensor_writes(frame, lead, true);
        }
        Function::SensorRun => {
            let run = ctx.value(frame, p::SENSOR_RUN);
            let mode = if run != 0 {
                sensor::MODE_ENABLE | sensor::MODE_HIST
            } else {
                0
            };
            ctx.command(frame, sensor::base(port) + sensor::MODE, mode);
            if run == 1 {
                ctx.follow_up(frame, p::SENSOR_RUN, 0, Function::SensorRun.bit());
            }
        }
        Function::Hist => {
            let width = ctx.value(frame, p::ACTUAL_WIDTH).max(1);
            let height = ctx.value(frame, p::ACTUAL_HEIGHT).max(1);
            let left = ctx.value(frame, p::HISTWND_LEFT).min(width - 1);
            let top = ctx.value(frame, p::HISTWND_TOP).min(height - 1);
            let w = match ctx.value(frame, p::HISTWND_WIDTH) {
                0 => width - left,
                w => w.min(width - left),
            };
            let h = match ctx.value(frame, p::HISTWND_HEIGHT) {
                0 => height - top,
                h => h.min(height - top),
            };
            ctx.command(
                frame,
                sensor::base(port) + sensor::HIST_LT0,
                left | top << 16,
            );
            ctx.command(
                frame,
                sensor::base(port) + sensor::HIST_WH0,
                (w - 1) | (h - 1) << 16,
            );
        }
        Function::CompFormat => {
            let color = match ctx.value(frame, p::COLOR) {
                params::COLOR_MONO => cmprs::ColorMode::Mono,
                params::COLOR_JP4 => cmprs::ColorMode::Jp4,
                _ => cmprs::ColorMode::Jpeg,
            };
            let format = cmprs::Format {
                color,
                bayer_shift: ctx.value(frame, p::BAYER) as u8,
                quality: ctx.value(frame, p::QUALITY) as u8,
            };
            ctx.command(frame, cmprs::base(port) + cmprs::FORMAT, format.encode());
        }
        Function::LimitFps => {
            let period = match ctx.value(frame, p::TRIG_PERIOD) {
                0 => (100_000_000_000u64 / ctx.value(frame, p::FP1000SLIM).max(1) as u64) as u32,
                period => period,
            }
            .max(256);
            ctx.set_derived(frame, p::PERIOD, period / 100);
            ctx.command(frame, ext::port_base(port) + ext::FRAME_PERIOD, period);
        }
        Function::TrigSeq => {
            let delay = ctx.value(frame, p::TRIG_DELAY);
            ctx.command(frame, global::trig_delay(port), delay);
        }
        Function::CompCtl => {
            let run = ctx.value(frame, p::COMPRESSOR_RUN);
            let mode = match run {
                0 => cmprs::RunMode::Stop,
                1 => cmprs::RunMode::Single,
                2 => cmprs::RunMode::Run,
                _ => cmprs::RunMode::Reset,
            };
            ctx.command(frame, cmprs::base(port) + cmprs::CONTROL, mode.encode());
            if run == 1 || run == 3 {
                // The compressor stops by itself after a single frame or a reset.
                ctx.follow_up(frame, p::COMPRESSOR_RUN, 0, 0);
            }
        }
    }
}
