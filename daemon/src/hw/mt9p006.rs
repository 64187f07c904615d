//! The MT9P001/MT9P006 sensor as its datasheet describes it: I²C address, register map,
//! row/frame timing and the analog-gain code. Pure facts about the part, shared by the
//! simulated sensor (which behaves like this) and camd's sensor driver (which programs it).

/// 7-bit I²C slave address (the 8-bit write address is 0x90).
pub const I2C_ADDRESS: u8 = 0x48;
/// Pixel clock on the NC393 sensor boards.
pub const PIXEL_CLOCK_HZ: u64 = 96_000_000;
/// Active pixel array.
pub const ACTIVE_WIDTH: u32 = 2592;
pub const ACTIVE_HEIGHT: u32 = 1944;
pub const CHIP_VERSION: u16 = 0x1801;

pub mod reg {
    pub const CHIP_VERSION: u8 = 0x00;
    pub const ROW_START: u8 = 0x01;
    pub const COLUMN_START: u8 = 0x02;
    /// Window height − 1.
    pub const ROW_SIZE: u8 = 0x03;
    /// Window width − 1.
    pub const COLUMN_SIZE: u8 = 0x04;
    pub const HORIZONTAL_BLANK: u8 = 0x05;
    pub const VERTICAL_BLANK: u8 = 0x06;
    pub const OUTPUT_CONTROL: u8 = 0x07;
    pub const SHUTTER_WIDTH_UPPER: u8 = 0x08;
    pub const SHUTTER_WIDTH_LOWER: u8 = 0x09;
    pub const PIXEL_CLOCK_CONTROL: u8 = 0x0a;
    pub const RESTART: u8 = 0x0b;
    pub const SHUTTER_DELAY: u8 = 0x0c;
    pub const RESET: u8 = 0x0d;
    pub const READ_MODE_1: u8 = 0x1e;
    pub const READ_MODE_2: u8 = 0x20;
    pub const ROW_ADDRESS_MODE: u8 = 0x22;
    pub const COLUMN_ADDRESS_MODE: u8 = 0x23;
    pub const GREEN1_GAIN: u8 = 0x2b;
    pub const BLUE_GAIN: u8 = 0x2c;
    pub const RED_GAIN: u8 = 0x2d;
    pub const GREEN2_GAIN: u8 = 0x2e;
    pub const GLOBAL_GAIN: u8 = 0x35;
}

/// READ_MODE_1 bits.
pub const READ_MODE_1_SNAPSHOT: u16 = 1 << 8;
pub const READ_MODE_1_GRR: u16 = 1 << 9;
/// READ_MODE_2 bits.
pub const READ_MODE_2_ROW_MIRROR: u16 = 1 << 15;
pub const READ_MODE_2_COLUMN_MIRROR: u16 = 1 << 14;

/// Power-on values of the registers the model knows (others reset to 0).
pub const RESET_VALUES: &[(u8, u16)] = &[
    (reg::CHIP_VERSION, CHIP_VERSION),
    (reg::ROW_START, 54),
    (reg::COLUMN_START, 16),
    (reg::ROW_SIZE, 1943),
    (reg::COLUMN_SIZE, 2591),
    (reg::HORIZONTAL_BLANK, 0),
    (reg::VERTICAL_BLANK, 25),
    (reg::OUTPUT_CONTROL, 0x1f82),
    (reg::SHUTTER_WIDTH_UPPER, 0),
    (reg::SHUTTER_WIDTH_LOWER, 0x0797),
    (reg::READ_MODE_1, 0x4006),
    (reg::READ_MODE_2, 0x0040),
    (reg::GREEN1_GAIN, 8),
    (reg::BLUE_GAIN, 8),
    (reg::RED_GAIN, 8),
    (reg::GREEN2_GAIN, 8),
    (reg::GLOBAL_GAIN, 8),
];

/// How the sensor is being triggered (READ_MODE_1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerMode {
    /// Electronic rolling shutter, free running: exposure of the next frame overlaps readout.
    Continuous,
    /// ERS snapshot: exposure starts at the trigger.
    Snapshot,
    /// Global reset release snapshot (for flash).
    Grr,
}

impl TriggerMode {
    pub fn from_read_mode_1(value: u16) -> Self {
        if value & READ_MODE_1_GRR != 0 && value & READ_MODE_1_SNAPSHOT != 0 {
            TriggerMode::Grr
        } else if value & READ_MODE_1_SNAPSHOT != 0 {
            TriggerMode::Snapshot
        } else {
            TriggerMode::Continuous
        }
    }

    pub fn read_mode_1_bits(self) -> u16 {
        match self {
            TriggerMode::Continuous => 0,
            TriggerMode::Snapshot => READ_MODE_1_SNAPSHOT,
            TriggerMode::Grr => READ_MODE_1_SNAPSHOT | READ_MODE_1_GRR,
        }
    }
}

/// Frames between the frame during which a register is written and the first frame that
/// shows it. The sensor double-buffers its registers and latches them at the next frame start,
/// so a write during frame N shows from frame N + 1 — except exposure (see
/// [`exposure_latency`]) and restart/reset, which act at once.
pub fn register_latency(register: u8) -> u32 {
    match register {
        reg::RESTART | reg::RESET => 0,
        _ => 1,
    }
}

/// Whether a register sets the exposure (shutter width or delay).
pub fn is_exposure_register(register: u8) -> bool {
    matches!(
        register,
        reg::SHUTTER_WIDTH_UPPER | reg::SHUTTER_WIDTH_LOWER | reg::SHUTTER_DELAY
    )
}

/// Frames between writing the shutter width and the frame whose exposure it sets, by the
/// trigger mode *of that frame*. The width is latched at a frame start and governs the frame
/// whose integration starts during that frame: in snapshot/GRR modes the frame itself (its
/// exposure starts at its trigger), in ERS continuous mode the next one (its rows start
/// integrating while the current frame is read out). Consequence: around a snapshot →
/// continuous switch two consecutive frames share one latched width.
pub fn exposure_latency(mode_of_exposed_frame: TriggerMode) -> u32 {
    match mode_of_exposed_frame {
        TriggerMode::Continuous => 2,
        TriggerMode::Snapshot | TriggerMode::Grr => 1,
    }
}

/// Pixel clocks per row: the datasheet's
/// `2 × max(W/2 + max(HB, HB_min), 41 + 346 × (row_bin + 1) + 99)` with HB_min = 450 at no
/// binning (matches Elphel's measured 36.38 µs at 2592, 29.42 µs at 1920, 22.75 µs at 1280).
pub fn row_pixclks(width: u32, col_skip: u32, row_bin: u32, hblank: u32) -> u64 {
    let w = (width / (col_skip + 1)) as u64;
    let hb_min = 346 * (row_bin as u64 + 1) + 104;
    let a = w / 2 + (hblank as u64).max(hb_min);
    let b = 41 + 346 * (row_bin as u64 + 1) + 99;
    2 * a.max(b)
}

pub fn row_time_ns(width: u32, col_skip: u32, row_bin: u32, hblank: u32) -> u64 {
    row_pixclks(width, col_skip, row_bin, hblank) * 1_000_000_000 / PIXEL_CLOCK_HZ
}

/// Sensor's own frame time: rows of the window (after skipping) plus vertical blank.
pub fn frame_time_ns(height: u32, row_skip: u32, vblank: u32, row_ns: u64) -> u64 {
    let rows = (height / (row_skip + 1)) as u64;
    (rows + (vblank as u64).max(8)) * row_ns
}

/// Analog gain code of the global/colour gain registers → gain factor.
/// Codes: bits 5:0 analog value (×1/8), bit 6 analog ×2, bits 14:8 digital gain (×(1 + d/8)).
pub fn gain_from_code(code: u16) -> f64 {
    let analog = (code & 0x3f) as f64 / 8.0;
    let mult = if code & 0x40 != 0 { 2.0 } else { 1.0 };
    let digital = 1.0 + ((code >> 8) & 0x7f) as f64 / 8.0;
    analog * mult * digital
}

/// The gain code for a factor, the driver's side of [`gain_from_code`]. The analog stage
/// alone steps by 1/8 — 12 % at unity gain, too coarse for white balance — so where it
/// misses by more than [`GAIN_TOLERANCE`], the code combines the analog value, the ×2 stage
/// and the digital gain (1 + d/8) into the nearest product (within 0.8 % from 1× to 16×).
/// Preference, for noise: analog alone (up to 4×), then with ×2 (up to 8×), then digital gain
/// over full analog gain, then the nearest combination of all three.
pub fn gain_to_code(gain: f64) -> u16 {
    let gain = gain.clamp(0.125, 127.0);
    let error = |code: u16| (gain_from_code(code) - gain).abs() / gain;
    let simple = if gain <= 4.0 {
        (gain * 8.0).round().clamp(1.0, 32.0) as u16
    } else if gain <= 8.0 {
        0x40 | ((gain * 4.0).round().clamp(16.0, 32.0) as u16)
    } else {
        let digital = ((gain / 8.0 - 1.0) * 8.0).round().clamp(0.0, 120.0) as u16;
        (digital << 8) | 0x40 | 32
    };
    if error(simple) <= GAIN_TOLERANCE {
        return simple;
    }
    let mut best = simple;
    for digital in 0..=120u16 {
        for mult in [0u16, 0x40] {
            let stage = (1.0 + digital as f64 / 8.0) * if mult != 0 { 2.0 } else { 1.0 };
            let analog = (gain / stage * 8.0).round().clamp(1.0, 63.0) as u16;
            let code = digital << 8 | mult | analog;
            if error(code) < error(best) {
                best = code;
            }
        }
    }
    best
}

/// How far [`gain_to_code`] lets the analog-only code miss before it combines stages.
pub const GAIN_TOLERANCE: f64 = 0.005;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_times_match_elphel_measurements() {
        let us = |w| row_time_ns(w, 0, 0, 0) as f64 / 1000.0;
        assert!((us(2592) - 36.38).abs() < 0.1, "{}", us(2592));
        assert!((us(1920) - 29.42).abs() < 0.1, "{}", us(1920));
        assert!((us(1280) - 22.75).abs() < 0.1, "{}", us(1280));
    }

    #[test]
    fn gain_codes_round_trip() {
        for gain in [0.5, 1.0, 1.5, 2.0, 3.875, 5.0, 8.0, 12.0, 16.0] {
            let back = gain_from_code(gain_to_code(gain));
            assert!((back - gain).abs() / gain < 0.07, "{gain} -> {back}");
        }
        assert_eq!(gain_to_code(1.0), 8);
        assert_eq!(gain_to_code(2.0), 16);
        assert_eq!(gain_to_code(5.0), 0x40 | 20);
        // Every factor from 1× to 16× within 0.8 % (white balance needs fine ratios).
        for i in 0..1500 {
            let gain = 1.0 + i as f64 / 100.0;
            let back = gain_from_code(gain_to_code(gain));
            assert!((back - gain).abs() / gain < 0.008, "{gain} -> {back}");
        }
    }

    #[test]
    fn latencies_by_mode() {
        assert_eq!(exposure_latency(TriggerMode::Continuous), 2);
        assert_eq!(exposure_latency(TriggerMode::Snapshot), 1);
        assert_eq!(register_latency(reg::RED_GAIN), 1);
        assert_eq!(register_latency(reg::RESTART), 0);
        assert_eq!(
            TriggerMode::from_read_mode_1(0x4006 | READ_MODE_1_SNAPSHOT),
            TriggerMode::Snapshot
        );
    }
}
