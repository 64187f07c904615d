//! Sensor-specific parts of the onchange functions: which sensor registers a window, exposure,
//! gain or trigger-mode setting becomes. The generic functions (`functions.rs`) compute what
//! is sensor-independent (geometry, derived parameters, FPGA registers) and apply what this
//! part returns through the register shadows, so that only changed registers go over I²C.

use crate::hw::mt9p006::{self, TriggerMode, reg};
use crate::hw::regmap::i2c::TableEntry;

/// Window geometry after the generic part's rounding and clamping (sensor pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    pub dcm_hor: u32,
    pub dcm_vert: u32,
    pub bin_hor: u32,
    pub bin_vert: u32,
    pub flip_h: bool,
    pub flip_v: bool,
}

impl Geometry {
    pub fn out_width(&self) -> u32 {
        self.width / self.dcm_hor
    }
    pub fn out_height(&self) -> u32 {
        self.height / self.dcm_vert
    }
}

/// A sensor register write: (register, value).
pub type RegisterWrite = (u8, u16);

pub trait Sensor: Send {
    fn name(&self) -> &'static str;
    /// Code reported in the SENSOR parameter.
    fn code(&self) -> u32;
    /// The I²C transaction-table entry for register writes.
    fn i2c_entry(&self) -> TableEntry;
    /// Encodes a register write as the I²C payload of [`Self::i2c_entry`].
    fn payload(&self, register: u8, value: u16) -> [u8; 3];
    fn active_width(&self) -> u32;
    fn active_height(&self) -> u32;
    fn window_registers(&self, geometry: &Geometry, out: &mut Vec<RegisterWrite>);
    fn row_time_ns(&self, geometry: &Geometry) -> u64;
    fn frame_time_ns(&self, geometry: &Geometry) -> u64;
    /// Shutter rows for an exposure, and the registers that set them.
    fn exposure_registers(&self, rows: u32, out: &mut Vec<RegisterWrite>);
    fn max_exposure_rows(&self) -> u32;
    /// Colour gains (R, G, B, GB) as factors.
    fn gain_registers(&self, gains: [f64; 4], out: &mut Vec<RegisterWrite>);
    fn trigger_registers(&self, mode: TriggerMode, out: &mut Vec<RegisterWrite>);
}

pub struct Mt9p006;

/// READ_MODE_1 bits the driver keeps as the part resets them (apart from the trigger bits).
const READ_MODE_1_BASE: u16 = 0x4006;
/// READ_MODE_2 reset value apart from the mirror bits.
const READ_MODE_2_BASE: u16 = 0x0040;
/// First active column and row of the array.
const FIRST_COLUMN: u32 = 16;
const FIRST_ROW: u32 = 54;

impl Sensor for Mt9p006 {
    fn name(&self) -> &'static str {
        "MT9P006"
    }

    fn code(&self) -> u32 {
        0x31
    }

    fn i2c_entry(&self) -> TableEntry {
        TableEntry::for_speed(mt9p006::I2C_ADDRESS, 3, 400_000)
    }

    fn payload(&self, register: u8, value: u16) -> [u8; 3] {
        crate::hw::regmap::i2c::reg8_data16(register, value)
    }

    fn active_width(&self) -> u32 {
        mt9p006::ACTIVE_WIDTH
    }

    fn active_height(&self) -> u32 {
        mt9p006::ACTIVE_HEIGHT
    }

    fn window_registers(&self, g: &Geometry, out: &mut Vec<RegisterWrite>) {
        let mode = |dcm: u32, bin: u32| (((bin - 1) << 4) | (dcm - 1)) as u16;
        out.extend_from_slice(&[
            (reg::COLUMN_START, (FIRST_COLUMN + g.left) as u16),
            (reg::ROW_START, (FIRST_ROW + g.top) as u16),
            (reg::COLUMN_SIZE, (g.width - 1) as u16),
            (reg::ROW_SIZE, (g.height - 1) as u16),
            (reg::COLUMN_ADDRESS_MODE, mode(g.dcm_hor, g.bin_hor)),
            (reg::ROW_ADDRESS_MODE, mode(g.dcm_vert, g.bin_vert)),
            (
                reg::READ_MODE_2,
                READ_MODE_2_BASE
                    | if g.flip_h {
                        mt9p006::READ_MODE_2_COLUMN_MIRROR
                    } else {
                        0
                    }
                    | if g.flip_v {
                        mt9p006::READ_MODE_2_ROW_MIRROR
                    } else {
                        0
                    },
            ),
        ]);
    }

    fn row_time_ns(&self, g: &Geometry) -> u64 {
        mt9p006::row_time_ns(g.width, g.dcm_hor - 1, g.bin_vert - 1, 0)
    }

    fn frame_time_ns(&self, g: &Geometry) -> u64 {
        mt9p006::frame_time_ns(g.height, g.dcm_vert - 1, 26, self.row_time_ns(g))
    }

    fn exposure_registers(&self, rows: u32, out: &mut Vec<RegisterWrite>) {
        out.push((reg::SHUTTER_WIDTH_UPPER, (rows >> 16) as u16));
        out.push((reg::SHUTTER_WIDTH_LOWER, rows as u16));
    }

    fn max_exposure_rows(&self) -> u32 {
        0xf_ffff
    }

    fn gain_registers(&self, gains: [f64; 4], out: &mut Vec<RegisterWrite>) {
        let [r, g, b, gb] = gains.map(mt9p006::gain_to_code);
        out.extend_from_slice(&[
            (reg::RED_GAIN, r),
            (reg::GREEN1_GAIN, g),
            (reg::BLUE_GAIN, b),
            (reg::GREEN2_GAIN, gb),
        ]);
    }

    fn trigger_registers(&self, mode: TriggerMode, out: &mut Vec<RegisterWrite>) {
        out.push((reg::READ_MODE_1, READ_MODE_1_BASE | mode.read_mode_1_bits()));
    }
}
