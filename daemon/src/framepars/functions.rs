//! The onchange functions (generic parts): for a frame, compute derived parameters and the
//! sequencer writes that make its parameters take effect on that frame. Sensor registers go
//! through their shadows (`SENSOR_REG_xx`): only registers whose value changes are sent.
//!
//! Each function writes into the pages its latency names: FPGA registers into the command
//! page of the frame itself (executed at its sync), sensor registers into the I²C page of the
//! frame before (the sensor latches at frame start), the shutter width one or two frames
//! before depending on the trigger mode of the exposed frame.

use super::params::{self, Function, ParamId, p};
use super::sensor::Geometry;
use super::{PendingTxn, PortParams, SeqOp, Sequencers};
use crate::hw::regmap::{cmprs, ext, global, sensor};

fn value<S: Sequencers>(pp: &PortParams<S>, frame: u32, id: ParamId) -> u32 {
    pp.ring.value(frame, id.index())
}

/// Writes a derived parameter into `frame` (propagating) if it changed.
fn set_derived<S: Sequencers>(pp: &mut PortParams<S>, frame: u32, id: ParamId, new: u32) {
    if pp.ring.value(frame, id.index()) != new {
        pp.ring.write(frame, id.index(), new, 0, true);
    }
}

/// A change the function itself schedules for the next frame (e.g. "single" back to "stop"),
/// unless the user already wrote that parameter there.
fn follow_up<S: Sequencers>(
    pp: &mut PortParams<S>,
    frame: u32,
    id: ParamId,
    new: u32,
    functions: u32,
) {
    let next = frame.wrapping_add(1);
    if pp.ring.in_ring(next) {
        if !pp.ring.page(next).modified.contains(id.index()) {
            pp.ring.write(next, id.index(), new, functions, true);
        }
    } else {
        let key = pp.pending_key(next);
        pp.pending.entry(key).or_default().push(PendingTxn {
            writes: vec![super::ParamWrite::new(id, new)],
        });
        pp.pending_count += 1;
    }
}

/// Sends the sensor registers in `pp.scratch` for `frame`, `lead` frames ahead, through the
/// shadows.
fn sensor_writes<S: Sequencers>(pp: &mut PortParams<S>, frame: u32, lead: u32, force: bool) {
    let writes = std::mem::take(&mut pp.scratch);
    for &(register, new) in &writes {
        let shadow = p::sensor_reg(register).index();
        if force || pp.force_sensor_writes || pp.ring.value(frame, shadow) != new as u32 {
            pp.emit(
                frame.wrapping_sub(lead),
                SeqOp::I2c {
                    register,
                    value: new,
                },
            );
            pp.ring.write(frame, shadow, new as u32, 0, true);
        }
    }
    pp.scratch = writes;
    pp.scratch.clear();
}

fn command<S: Sequencers>(pp: &mut PortParams<S>, frame: u32, register: u32, data: u32) {
    pp.emit(frame, SeqOp::Command { register, data });
}

/// The window after rounding and clamping: output sizes multiples of 16 (the compressor's
/// macroblocks), binning no larger than decimation, even start (keeps the Bayer phase).
pub fn geometry<S: Sequencers>(pp: &PortParams<S>, frame: u32) -> Geometry {
    let v = |id| value(pp, frame, id);
    let dcm_hor = v(p::DCM_HOR).max(1);
    let dcm_vert = v(p::DCM_VERT).max(1);
    let fit = |requested: u32, dcm: u32, active: u32| {
        let step = 16 * dcm;
        let max = active / step * step;
        (requested / step * step).clamp(step, max.max(step))
    };
    let width = fit(v(p::WOI_WIDTH), dcm_hor, pp.sensor.active_width());
    let height = fit(v(p::WOI_HEIGHT), dcm_vert, pp.sensor.active_height());
    let left = v(p::WOI_LEFT).min(pp.sensor.active_width().saturating_sub(width)) & !1;
    let top = v(p::WOI_TOP).min(pp.sensor.active_height().saturating_sub(height)) & !1;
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

pub(super) fn run<S: Sequencers>(pp: &mut PortParams<S>, function: Function, frame: u32) {
    let port = pp.port;
    match function {
        Function::SensorRegs => {
            let page = (frame % super::PAGES) as usize;
            let raw = std::mem::take(&mut pp.raw_sensor_writes[page]);
            for (word, mut bits) in raw.into_iter().enumerate() {
                while bits != 0 {
                    let register = (word * 64 + bits.trailing_zeros() as usize) as u8;
                    bits &= bits - 1;
                    let new = value(pp, frame, p::sensor_reg(register)) as u16;
                    pp.scratch.push((register, new));
                }
            }
            // Raw writes always go out: the shadow already holds the user's value.
            sensor_writes(pp, frame, 1, true);
        }
        Function::Window => {
            let g = geometry(pp, frame);
            set_derived(pp, frame, p::ACTUAL_WIDTH, g.out_width());
            set_derived(pp, frame, p::ACTUAL_HEIGHT, g.out_height());
            set_derived(
                pp,
                frame,
                p::BAYER,
                g.flip_h as u32 | (g.flip_v as u32) << 1,
            );
            let frame_us = pp.sensor.frame_time_ns(&g) / 1000;
            set_derived(pp, frame, p::SENSOR_FRAME_US, frame_us as u32);
            let mut writes = std::mem::take(&mut pp.scratch);
            pp.sensor.window_registers(&g, &mut writes);
            pp.scratch = writes;
            sensor_writes(
                pp,
                frame,
                function.latency(pp.trigger_mode_in(frame)),
                false,
            );
        }
        Function::Gains => {
            let gains = [p::GAINR, p::GAING, p::GAINB, p::GAINGB]
                .map(|id| value(pp, frame, id) as f64 / params::GAIN_ONE as f64);
            let mut writes = std::mem::take(&mut pp.scratch);
            pp.sensor.gain_registers(gains, &mut writes);
            pp.scratch = writes;
            sensor_writes(pp, frame, 1, false);
        }
        Function::TriggerMode => {
            let mode = pp.trigger_mode_in(frame);
            let mut writes = std::mem::take(&mut pp.scratch);
            pp.sensor.trigger_registers(mode, &mut writes);
            pp.scratch = writes;
            sensor_writes(pp, frame, 1, false);
        }
        Function::Exposure => {
            let g = geometry(pp, frame);
            let row_ns = pp.sensor.row_time_ns(&g).max(1);
            let exposure_us = value(pp, frame, p::EXPOS) as u64;
            let rows = ((exposure_us * 1000 + row_ns / 2) / row_ns)
                .clamp(1, pp.sensor.max_exposure_rows() as u64) as u32;
            set_derived(pp, frame, p::VEXPOS, rows);
            set_derived(
                pp,
                frame,
                p::ACTUAL_EXPOS,
                ((rows as u64 * row_ns + 500) / 1000) as u32,
            );
            let lead = function.latency(pp.trigger_mode_in(frame));
            // Two exposed frames sharing one latched width (snapshot → continuous switch):
            // the later write wins; count it so nobody is surprised.
            let page = (frame.wrapping_sub(lead) % super::PAGES) as usize;
            if let Some((other, other_rows)) = pp.exposure_pages[page] {
                if other != frame && other_rows != rows {
                    pp.stats.exposure_conflicts += 1;
                }
            }
            pp.exposure_pages[page] = Some((frame, rows));
            let mut writes = std::mem::take(&mut pp.scratch);
            pp.sensor.exposure_registers(rows, &mut writes);
            pp.scratch = writes;
            // Always sent: the page a width lands in depends on the trigger mode, so after a
            // mode change an earlier write for another frame may sit in this frame's latch —
            // the shadow cannot vouch for the latch, only a later write in the page can.
            sensor_writes(pp, frame, lead, true);
        }
        Function::SensorRun => {
            let run = value(pp, frame, p::SENSOR_RUN);
            let mode = if run != 0 {
                sensor::MODE_ENABLE | sensor::MODE_HIST
            } else {
                0
            };
            command(pp, frame, sensor::base(port) + sensor::MODE, mode);
            if run == 1 {
                follow_up(pp, frame, p::SENSOR_RUN, 0, Function::SensorRun.bit());
            }
        }
        Function::Hist => {
            let width = value(pp, frame, p::ACTUAL_WIDTH).max(1);
            let height = value(pp, frame, p::ACTUAL_HEIGHT).max(1);
            let left = value(pp, frame, p::HISTWND_LEFT).min(width - 1);
            let top = value(pp, frame, p::HISTWND_TOP).min(height - 1);
            let w = match value(pp, frame, p::HISTWND_WIDTH) {
                0 => width - left,
                w => w.min(width - left),
            };
            let h = match value(pp, frame, p::HISTWND_HEIGHT) {
                0 => height - top,
                h => h.min(height - top),
            };
            command(
                pp,
                frame,
                sensor::base(port) + sensor::HIST_LT0,
                left | top << 16,
            );
            command(
                pp,
                frame,
                sensor::base(port) + sensor::HIST_WH0,
                (w - 1) | (h - 1) << 16,
            );
        }
        Function::CompFormat => {
            let color = match value(pp, frame, p::COLOR) {
                params::COLOR_MONO => cmprs::ColorMode::Mono,
                params::COLOR_JP4 => cmprs::ColorMode::Jp4,
                _ => cmprs::ColorMode::Jpeg,
            };
            let format = cmprs::Format {
                color,
                bayer_shift: value(pp, frame, p::BAYER) as u8,
                quality: value(pp, frame, p::QUALITY) as u8,
            };
            command(
                pp,
                frame,
                cmprs::base(port) + cmprs::FORMAT,
                format.encode(),
            );
        }
        Function::LimitFps => {
            let period = match value(pp, frame, p::TRIG_PERIOD) {
                0 => (100_000_000_000u64 / value(pp, frame, p::FP1000SLIM).max(1) as u64) as u32,
                period => period,
            }
            .max(256);
            set_derived(pp, frame, p::PERIOD, period / 100);
            command(pp, frame, ext::port_base(port) + ext::FRAME_PERIOD, period);
        }
        Function::TrigSeq => {
            let delay = value(pp, frame, p::TRIG_DELAY);
            command(pp, frame, global::trig_delay(port), delay);
        }
        Function::CompCtl => {
            let run = value(pp, frame, p::COMPRESSOR_RUN);
            let mode = match run {
                0 => cmprs::RunMode::Stop,
                1 => cmprs::RunMode::Single,
                2 => cmprs::RunMode::Run,
                _ => cmprs::RunMode::Reset,
            };
            command(pp, frame, cmprs::base(port) + cmprs::CONTROL, mode.encode());
            if run == 1 || run == 3 {
                // The compressor stops by itself after a single frame or a reset.
                follow_up(pp, frame, p::COMPRESSOR_RUN, 0, 0);
            }
        }
    }
}
