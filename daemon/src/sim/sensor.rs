//! Simulated MT9P006 sensor: a 16-bit register file reached over the simulated I²C bus, with
//! the part's own pipeline latencies, and a record of the settings actually in effect for
//! every frame it produced (what a test compares against what camd asked for).

use crate::frameno::FrameNo;
use std::collections::VecDeque;

use serde::Serialize;

use crate::hw::mt9p006::{self, TriggerMode, reg};

/// Frames of captured settings kept per sensor by default.
pub const CAPTURED_HISTORY: usize = 1 << 16;

/// Sensor window in sensor pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SensorWindow {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
}

/// What was in effect for one frame the sensor produced.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CapturedSettings {
    pub frame: FrameNo,
    /// Simulated time of the frame's start (ns since the simulation started).
    pub time_ns: u64,
    pub window: SensorWindow,
    pub mirror_h: bool,
    pub mirror_v: bool,
    /// Column/row skip (decimation − 1) and binning (− 1) from the address-mode registers.
    pub col_skip: u32,
    pub row_skip: u32,
    pub col_bin: u32,
    pub row_bin: u32,
    pub shutter_rows: u32,
    pub row_time_ns: u64,
    pub exposure_us: f64,
    /// Gain codes of red, green1, blue, green2.
    pub gain_codes: [u16; 4],
    pub gains: [f64; 4],
    pub trigger: TriggerMode,
    pub hblank: u32,
    pub vblank: u32,
    /// The sensor's own frame time for these settings (readout + vertical blank).
    pub sensor_frame_ns: u64,
}

#[derive(Debug, Clone, Copy)]
struct PendingWrite {
    effective_frame: FrameNo,
    register: u8,
    value: u16,
}

pub struct Mt9p006 {
    /// Register values as written (what an I²C read returns).
    written: [u16; 256],
    /// Registers latched at the start of the frame being produced.
    active: [u16; 256],
    /// Shutter width latched at the previous frame start (continuous mode exposes with it).
    previous_shutter: u32,
    pending: VecDeque<PendingWrite>,
    captured: VecDeque<CapturedSettings>,
    /// Frames kept in `captured`.
    captured_limit: usize,
    i2c_writes: u64,
}

impl Default for Mt9p006 {
    fn default() -> Self {
        Self::new()
    }
}

impl Mt9p006 {
    pub fn new() -> Self {
        let mut regs = [0u16; 256];
        for &(register, value) in mt9p006::RESET_VALUES {
            regs[register as usize] = value;
        }
        Mt9p006 {
            written: regs,
            active: regs,
            previous_shutter: shutter_width(&regs),
            pending: VecDeque::new(),
            captured: VecDeque::new(),
            captured_limit: CAPTURED_HISTORY,
            i2c_writes: 0,
        }
    }

    pub fn trigger_mode(&self) -> TriggerMode {
        TriggerMode::from_read_mode_1(self.active[reg::READ_MODE_1 as usize])
    }

    /// An I²C write transaction arriving while frame `current_frame` is being produced.
    /// Payload: register address, then 16-bit big-endian values for consecutive registers
    /// (the part auto-increments).
    pub fn i2c_write(&mut self, current_frame: FrameNo, payload: &[u8]) {
        let Some((&first, data)) = payload.split_first() else {
            return;
        };
        for (i, pair) in data.chunks_exact(2).enumerate() {
            let register = first.wrapping_add(i as u8);
            let value = u16::from_be_bytes([pair[0], pair[1]]);
            self.i2c_writes += 1;
            // Global gain writes all four colour gains.
            let targets: &[u8] = if register == reg::GLOBAL_GAIN {
                &[
                    reg::GLOBAL_GAIN,
                    reg::GREEN1_GAIN,
                    reg::BLUE_GAIN,
                    reg::RED_GAIN,
                    reg::GREEN2_GAIN,
                ]
            } else {
                std::slice::from_ref(&register)
            };
            for &target in targets {
                if target == reg::CHIP_VERSION {
                    continue; // read-only
                }
                self.written[target as usize] = value;
                self.pending.push_back(PendingWrite {
                    effective_frame: current_frame + mt9p006::register_latency(target),
                    register: target,
                    value,
                });
            }
        }
        // Zero-latency writes (restart, reset) act on the frame in progress.
        self.apply_due(current_frame);
    }

    pub fn read_register(&self, register: u8) -> u16 {
        self.written[register as usize]
    }

    pub fn i2c_writes(&self) -> u64 {
        self.i2c_writes
    }

    fn apply_due(&mut self, frame: FrameNo) {
        // Pending writes are in arrival order; latencies differ, so scan rather than pop.
        self.pending.retain(|w| {
            if frame.reached(w.effective_frame) {
                self.active[w.register as usize] = w.value;
                false
            } else {
                true
            }
        });
    }

    /// A new frame starts: latch the writes due for it and record what is in effect.
    pub fn start_frame(&mut self, frame: FrameNo, time_ns: u64) {
        let previous = shutter_width(&self.active);
        self.previous_shutter = previous;
        self.apply_due(frame);
        let settings = self.settings(frame, time_ns);
        super::push_bounded(&mut self.captured, self.captured_limit, settings);
    }

    /// Keeps the settings of at most `frames` frames (the newest).
    pub fn set_captured_limit(&mut self, frames: usize) {
        self.captured_limit = frames;
        super::trim_to(&mut self.captured, frames);
    }

    fn settings(&self, frame: FrameNo, time_ns: u64) -> CapturedSettings {
        let r = |register: u8| self.active[register as usize];
        let row_mode = r(reg::ROW_ADDRESS_MODE);
        let col_mode = r(reg::COLUMN_ADDRESS_MODE);
        let (row_skip, row_bin) = ((row_mode & 7) as u32, ((row_mode >> 4) & 3) as u32);
        let (col_skip, col_bin) = ((col_mode & 7) as u32, ((col_mode >> 4) & 3) as u32);
        let window = SensorWindow {
            left: r(reg::COLUMN_START) as u32,
            top: r(reg::ROW_START) as u32,
            width: r(reg::COLUMN_SIZE) as u32 + 1,
            height: r(reg::ROW_SIZE) as u32 + 1,
        };
        let hblank = r(reg::HORIZONTAL_BLANK) as u32;
        let vblank = r(reg::VERTICAL_BLANK) as u32 + 1;
        let row_time_ns = mt9p006::row_time_ns(window.width, col_skip, row_bin, hblank);
        let trigger = self.trigger_mode();
        // The width latched now exposes this frame in snapshot modes; in ERS continuous mode
        // this frame's rows started integrating during the previous frame, with its width.
        let shutter_rows = match trigger {
            TriggerMode::Continuous => self.previous_shutter,
            TriggerMode::Snapshot | TriggerMode::Grr => shutter_width(&self.active),
        };
        let gain_codes = [
            r(reg::RED_GAIN),
            r(reg::GREEN1_GAIN),
            r(reg::BLUE_GAIN),
            r(reg::GREEN2_GAIN),
        ];
        let read_mode_2 = r(reg::READ_MODE_2);
        CapturedSettings {
            frame,
            time_ns,
            window,
            mirror_h: read_mode_2 & mt9p006::READ_MODE_2_COLUMN_MIRROR != 0,
            mirror_v: read_mode_2 & mt9p006::READ_MODE_2_ROW_MIRROR != 0,
            col_skip,
            row_skip,
            col_bin,
            row_bin,
            shutter_rows,
            row_time_ns,
            exposure_us: shutter_rows as f64 * row_time_ns as f64 / 1000.0,
            gain_codes,
            gains: gain_codes.map(mt9p006::gain_from_code),
            trigger,
            hblank,
            vblank,
            sensor_frame_ns: mt9p006::frame_time_ns(window.height, row_skip, vblank, row_time_ns),
        }
    }

    pub fn captured(&self, frame: FrameNo) -> Option<&CapturedSettings> {
        let newest = self.captured.back()?.frame;
        let back = usize::try_from(newest - frame).ok()?;
        if back >= self.captured.len() {
            return None;
        }
        self.captured.get(self.captured.len() - 1 - back)
    }

    pub fn latest(&self) -> Option<&CapturedSettings> {
        self.captured.back()
    }

    pub fn drain_captured(&mut self) -> Vec<CapturedSettings> {
        self.captured.drain(..).collect()
    }
}

fn shutter_width(regs: &[u16; 256]) -> u32 {
    ((regs[reg::SHUTTER_WIDTH_UPPER as usize] as u32) << 16)
        | regs[reg::SHUTTER_WIDTH_LOWER as usize] as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(sensor: &mut Mt9p006, frame: u32, register: u8, value: u16) {
        let frame = FrameNo(frame);
        let [hi, lo] = value.to_be_bytes();
        sensor.i2c_write(frame, &[register, hi, lo]);
    }

    #[test]
    fn latencies_show_in_captured_record() {
        let mut sensor = Mt9p006::new();
        sensor.start_frame(FrameNo(10), 0);
        write(&mut sensor, 10, reg::SHUTTER_WIDTH_LOWER, 500);
        write(&mut sensor, 10, reg::RED_GAIN, 16);
        for frame in 11..=13 {
            sensor.start_frame(FrameNo(frame), 0);
        }
        assert_eq!(
            sensor.captured(FrameNo(11)).unwrap().gain_codes[0],
            16,
            "gain: next frame"
        );
        assert_ne!(sensor.captured(FrameNo(11)).unwrap().shutter_rows, 500);
        assert_eq!(
            sensor.captured(FrameNo(12)).unwrap().shutter_rows,
            500,
            "exposure: two frames"
        );
        assert_eq!(sensor.captured(FrameNo(10)).unwrap().gain_codes[0], 8);
    }

    #[test]
    fn snapshot_mode_shortens_exposure_latency_and_global_gain_sets_all() {
        let mut sensor = Mt9p006::new();
        write(
            &mut sensor,
            0,
            reg::READ_MODE_1,
            0x4006 | mt9p006::READ_MODE_1_SNAPSHOT,
        );
        sensor.start_frame(FrameNo(1), 0);
        assert_eq!(sensor.latest().unwrap().trigger, TriggerMode::Snapshot);
        write(&mut sensor, 1, reg::SHUTTER_WIDTH_LOWER, 77);
        write(&mut sensor, 1, reg::GLOBAL_GAIN, 24);
        sensor.start_frame(FrameNo(2), 0);
        let settings = sensor.captured(FrameNo(2)).unwrap();
        assert_eq!(settings.shutter_rows, 77);
        assert_eq!(settings.gain_codes, [24; 4]);
    }
}
