//! The parameter table: every acquisition parameter's stable index, name, unit, valid range,
//! default, and the onchange functions its change triggers; plus the functions' order and
//! latency table. Indices follow Elphel's `framepars` where the public facts give them.

use std::collections::HashMap;
use std::fmt;
use std::sync::OnceLock;

use crate::hw::mt9p006::TriggerMode;

/// Frame parameters per page (indices `0..FRAME_PARAMS`).
pub const FRAME_PARAMS: usize = 1024;
/// Words of a page's modified-bitfields.
pub const MOD_WORDS: usize = FRAME_PARAMS / 32;
/// Global (non-frame) parameters start here (Elphel: 0x1000).
pub const GLOBAL_BASE: u16 = 0x1000;
pub const GLOBAL_PARAMS: usize = 16;

/// Index of a parameter: `< FRAME_PARAMS` for frame parameters, `>= GLOBAL_BASE` for globals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamId(pub u16);

impl ParamId {
    pub fn is_global(self) -> bool {
        self.0 >= GLOBAL_BASE
    }
    pub fn index(self) -> usize {
        if self.is_global() {
            (self.0 - GLOBAL_BASE) as usize
        } else {
            self.0 as usize
        }
    }
}

/// Frame parameter indices (Elphel's where known; "camd" marks camd's own choices).
pub mod p {
    use super::ParamId;
    pub const SENSOR: ParamId = ParamId(1);
    pub const SENSOR_RUN: ParamId = ParamId(4);
    pub const COMPRESSOR_RUN: ParamId = ParamId(5);
    pub const BAYER: ParamId = ParamId(6);
    pub const PERIOD: ParamId = ParamId(8);
    pub const FP1000SLIM: ParamId = ParamId(9);
    pub const TRIG: ParamId = ParamId(15);
    pub const WOI_LEFT: ParamId = ParamId(24);
    pub const WOI_TOP: ParamId = ParamId(25);
    pub const WOI_WIDTH: ParamId = ParamId(26);
    pub const WOI_HEIGHT: ParamId = ParamId(27);
    pub const FLIPH: ParamId = ParamId(28);
    pub const FLIPV: ParamId = ParamId(29);
    pub const DCM_HOR: ParamId = ParamId(30);
    pub const DCM_VERT: ParamId = ParamId(31);
    pub const BIN_HOR: ParamId = ParamId(32);
    pub const BIN_VERT: ParamId = ParamId(33);
    pub const TRIG_DELAY: ParamId = ParamId(103);
    pub const TRIG_PERIOD: ParamId = ParamId(105);
    pub const QUALITY: ParamId = ParamId(132);
    pub const ACTUAL_WIDTH: ParamId = ParamId(133);
    pub const ACTUAL_HEIGHT: ParamId = ParamId(134);
    pub const COLOR: ParamId = ParamId(135);
    pub const FRAME: ParamId = ParamId(136);
    pub const GAINR: ParamId = ParamId(137);
    pub const GAING: ParamId = ParamId(138);
    pub const GAINB: ParamId = ParamId(139);
    pub const GAINGB: ParamId = ParamId(140);
    pub const EXPOS: ParamId = ParamId(141);
    pub const VEXPOS: ParamId = ParamId(142);
    /// camd: exposure actually programmed (µs, after rounding to whole rows).
    pub const ACTUAL_EXPOS: ParamId = ParamId(143);
    /// camd: histogram window in output pixels.
    pub const HISTWND_LEFT: ParamId = ParamId(144);
    pub const HISTWND_TOP: ParamId = ParamId(145);
    pub const HISTWND_WIDTH: ParamId = ParamId(146);
    pub const HISTWND_HEIGHT: ParamId = ParamId(147);
    /// camd: the sensor's own minimum frame time for the window (µs).
    pub const SENSOR_FRAME_US: ParamId = ParamId(148);
    pub const DAEMON_EN: ParamId = ParamId(165);
    /// camd: the auto-exposure and white-balance loops (`autoexp`); no onchange functions,
    /// the loops read them per measured frame from the past ring.
    pub const AE_ON: ParamId = ParamId(0x180);
    pub const AE_TARGET: ParamId = ParamId(0x181);
    pub const AE_PERCENTILE: ParamId = ParamId(0x182);
    pub const AE_MAX_EXPOS: ParamId = ParamId(0x183);
    pub const AE_MAX_GAIN: ParamId = ParamId(0x184);
    pub const AE_FLICKER: ParamId = ParamId(0x185);
    pub const AE_SPEED: ParamId = ParamId(0x186);
    pub const WB_ON: ParamId = ParamId(0x188);
    pub const WB_SPEED: ParamId = ParamId(0x189);
    /// Shadows of the sensor's 256 registers (Elphel keeps 256 of them too).
    pub const SENSOR_REGS: u16 = 512;
    pub const fn sensor_reg(register: u8) -> ParamId {
        ParamId(SENSOR_REGS + register as u16)
    }
}

/// The auto-exposure and white-balance loops' parameters (kept for past frames: the loops
/// read them for the frame they measure).
pub const LOOP_PARAMS: [ParamId; 9] = [
    p::AE_ON,
    p::AE_TARGET,
    p::AE_PERCENTILE,
    p::AE_MAX_EXPOS,
    p::AE_MAX_GAIN,
    p::AE_FLICKER,
    p::AE_SPEED,
    p::WB_ON,
    p::WB_SPEED,
];

/// `first` followed by `then`, as one array of `N = first.len() + then.len()` (checked when
/// the constant is built).
pub const fn joined<const N: usize>(first: &[ParamId], then: &[ParamId]) -> [ParamId; N] {
    assert!(
        first.len() + then.len() == N,
        "joined: N must be the sum of the lengths"
    );
    let mut out = [ParamId(0); N];
    let mut i = 0;
    while i < first.len() {
        out[i] = first[i];
        i += 1;
    }
    let mut j = 0;
    while j < then.len() {
        out[i + j] = then[j];
        j += 1;
    }
    out
}

/// Global parameter indices.
pub mod g {
    use super::{GLOBAL_BASE, ParamId};
    pub const THIS_FRAME: ParamId = ParamId(GLOBAL_BASE);
    /// Frames beyond the last possible moment that onchange functions are programmed early.
    pub const MAXAHEAD: ParamId = ParamId(GLOBAL_BASE + 1);
    pub const MISSED_SYNCS: ParamId = ParamId(GLOBAL_BASE + 2);
    pub const LATE_COMMANDS: ParamId = ParamId(GLOBAL_BASE + 3);
    pub const PENDING: ParamId = ParamId(GLOBAL_BASE + 4);
    pub const CONFLICTS: ParamId = ParamId(GLOBAL_BASE + 5);
}

/// Onchange functions, run in bit order (lowest first) for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Function {
    SensorRegs = 0,
    Window = 1,
    Gains = 2,
    TriggerMode = 3,
    SensorRun = 4,
    Hist = 5,
    /// Compressor frame format: quality, colour mode, Bayer phase.
    CompFormat = 6,
    LimitFps = 7,
    Exposure = 8,
    TrigSeq = 9,
    CompCtl = 10,
}

pub const FUNCTIONS: [Function; 11] = [
    Function::SensorRegs,
    Function::Window,
    Function::Gains,
    Function::TriggerMode,
    Function::SensorRun,
    Function::Hist,
    Function::CompFormat,
    Function::LimitFps,
    Function::Exposure,
    Function::TrigSeq,
    Function::CompCtl,
];

impl Function {
    pub const fn bit(self) -> u32 {
        1 << self as u8
    }

    pub fn from_bit(bit: u32) -> Option<Function> {
        FUNCTIONS.get(bit as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Function::SensorRegs => "sensorregs",
            Function::Window => "window",
            Function::Gains => "gains",
            Function::TriggerMode => "triggermode",
            Function::SensorRun => "sensorrun",
            Function::Hist => "hist",
            Function::CompFormat => "compformat",
            Function::LimitFps => "limitfps",
            Function::Exposure => "exposure",
            Function::TrigSeq => "trigseq",
            Function::CompCtl => "compctl",
        }
    }

    /// Whether the function writes sensor registers (through the I²C sequencer).
    pub fn uses_i2c(self) -> bool {
        matches!(
            self,
            Function::SensorRegs
                | Function::Window
                | Function::Gains
                | Function::TriggerMode
                | Function::Exposure
        )
    }

    /// Frames before its target frame that the function's sequencer writes go in (Elphel's
    /// `ahead_tab`): 0 = the target frame's own command page (FPGA registers act at the sync),
    /// 1 = the I²C page of the frame before (the sensor latches at frame start), exposure by
    /// the trigger mode of the exposed frame (`mt9p006::exposure_latency`).
    pub fn latency(self, mode: TriggerMode) -> u32 {
        match self {
            Function::SensorRegs | Function::Window | Function::Gains | Function::TriggerMode => 1,
            Function::Exposure => crate::hw::mt9p006::exposure_latency(mode),
            Function::SensorRun
            | Function::Hist
            | Function::CompFormat
            | Function::LimitFps
            | Function::TrigSeq
            | Function::CompCtl => 0,
        }
    }
}

/// Iterates the functions of a mask in execution order.
pub fn functions_in(mask: u32) -> impl Iterator<Item = Function> {
    FUNCTIONS.into_iter().filter(move |f| mask & f.bit() != 0)
}

/// Which values a parameter accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Valid {
    Range(u32, u32),
    /// One of the listed values.
    OneOf(&'static [u32]),
}

impl Valid {
    pub fn accepts(self, value: u32) -> bool {
        match self {
            Valid::Range(min, max) => (min..=max).contains(&value),
            Valid::OneOf(values) => values.contains(&value),
        }
    }
}

impl fmt::Display for Valid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Valid::Range(min, max) => write!(f, "{min}..{max}"),
            Valid::OneOf(values) => {
                let list: Vec<String> = values.iter().map(u32::to_string).collect();
                write!(f, "{{{}}}", list.join(","))
            }
        }
    }
}

#[derive(Debug, Clone)]
pub struct ParamDef {
    pub id: ParamId,
    pub name: String,
    pub unit: &'static str,
    pub valid: Valid,
    pub default: u32,
    /// Computed by onchange functions, not writable.
    pub read_only: bool,
    pub functions: u32,
    pub doc: &'static str,
}

/// Elphel's TRIG bits: 4 = snapshot (external/asynchronous), 8 = no overlap, 16 = GRR.
pub const TRIG_SNAPSHOT: u32 = 4;
pub const TRIG_NO_OVERLAP: u32 = 8;
pub const TRIG_GRR: u32 = 16;

pub fn trigger_mode(trig: u32) -> TriggerMode {
    match (trig & TRIG_SNAPSHOT != 0, trig & TRIG_GRR != 0) {
        (true, true) => TriggerMode::Grr,
        (true, false) => TriggerMode::Snapshot,
        _ => TriggerMode::Continuous,
    }
}

/// Gains are 16.16 fixed point: 0x10000 = 1.0.
pub const GAIN_ONE: u32 = 0x1_0000;
/// COLOR values (Elphel colour modes): 0 monochrome, 1 colour JPEG, 5 JP4 (raw Bayer).
pub const COLOR_MONO: u32 = 0;
pub const COLOR_JPEG: u32 = 1;
pub const COLOR_JP4: u32 = 5;

pub struct ParamTable {
    defs: Vec<ParamDef>,
    /// Position in `defs` by frame-parameter index, then by global index (`u16::MAX`: none);
    /// a plain array because the transaction path looks parameters up for every write.
    by_index: Vec<u16>,
    by_name: HashMap<String, usize>,
}

fn dense_slot(id: ParamId) -> Option<usize> {
    if id.is_global() {
        let i = id.index();
        (i < GLOBAL_PARAMS).then_some(FRAME_PARAMS + i)
    } else {
        (id.index() < FRAME_PARAMS).then_some(id.index())
    }
}

fn f(functions: &[Function]) -> u32 {
    functions.iter().fold(0, |mask, f| mask | f.bit())
}

fn build() -> ParamTable {
    use Function as F;
    let mut defs = Vec::new();
    let mut add = |id: ParamId,
                   name: &str,
                   unit: &'static str,
                   valid: Valid,
                   default: u32,
                   read_only: bool,
                   functions: u32,
                   doc: &'static str| {
        defs.push(ParamDef {
            id,
            name: name.to_string(),
            unit,
            valid,
            default,
            read_only,
            functions,
            doc,
        })
    };
    // The window sets the row time (exposure), the histogram clip and the Bayer phase.
    let window = f(&[F::Window, F::Exposure, F::Hist, F::CompFormat]);
    let ro = |id, name, unit, doc| (id, name, unit, doc);
    for (id, name, unit, doc) in [
        ro(
            p::SENSOR,
            "SENSOR",
            "code",
            "detected sensor (0x31 = MT9P006)",
        ),
        ro(
            p::BAYER,
            "BAYER",
            "code",
            "Bayer phase of the output after flips (0 = GR/BG)",
        ),
        ro(p::PERIOD, "PERIOD", "µs", "actual frame period"),
        ro(p::ACTUAL_WIDTH, "ACTUAL_WIDTH", "px", "output image width"),
        ro(
            p::ACTUAL_HEIGHT,
            "ACTUAL_HEIGHT",
            "px",
            "output image height",
        ),
        ro(
            p::FRAME,
            "FRAME",
            "frame",
            "absolute frame number of the page",
        ),
        ro(
            p::VEXPOS,
            "VEXPOS",
            "rows",
            "exposure as programmed, in sensor rows",
        ),
        ro(
            p::ACTUAL_EXPOS,
            "ACTUAL_EXPOS",
            "µs",
            "exposure as programmed (whole rows)",
        ),
        ro(
            p::SENSOR_FRAME_US,
            "SENSOR_FRAME_US",
            "µs",
            "sensor's minimum frame time for the window",
        ),
    ] {
        add(id, name, unit, Valid::Range(0, u32::MAX), 0, true, 0, doc);
    }
    add(
        p::SENSOR_RUN,
        "SENSOR_RUN",
        "mode",
        Valid::Range(0, 2),
        2,
        false,
        f(&[F::SensorRun]),
        "sensor channel: 0 stop, 1 single frame, 2 run",
    );
    add(
        p::COMPRESSOR_RUN,
        "COMPRESSOR_RUN",
        "mode",
        Valid::Range(0, 3),
        2,
        false,
        f(&[F::CompCtl]),
        "compressor: 0 stop, 1 single frame, 2 run, 3 reset",
    );
    add(
        p::FP1000SLIM,
        "FP1000SLIM",
        "fps/1000",
        Valid::Range(100, 20_000_000),
        30_000,
        false,
        f(&[F::LimitFps]),
        "frame rate (×1000) when TRIG_PERIOD is 0",
    );
    add(
        p::TRIG,
        "TRIG",
        "bits",
        Valid::OneOf(&[
            0,
            TRIG_SNAPSHOT,
            TRIG_SNAPSHOT | TRIG_NO_OVERLAP,
            TRIG_SNAPSHOT | TRIG_GRR,
            TRIG_SNAPSHOT | TRIG_NO_OVERLAP | TRIG_GRR,
        ]),
        0,
        false,
        f(&[F::TriggerMode, F::Exposure]),
        "trigger mode: 0 ERS continuous, 4 snapshot, 20 GRR snapshot (+8 no overlap)",
    );
    add(
        p::WOI_LEFT,
        "WOI_LEFT",
        "px",
        Valid::Range(0, 2591),
        0,
        false,
        window,
        "window left (sensor pixels)",
    );
    add(
        p::WOI_TOP,
        "WOI_TOP",
        "px",
        Valid::Range(0, 1943),
        0,
        false,
        window,
        "window top (sensor pixels)",
    );
    add(
        p::WOI_WIDTH,
        "WOI_WIDTH",
        "px",
        Valid::Range(64, 2592),
        2592,
        false,
        window,
        "window width (sensor pixels)",
    );
    add(
        p::WOI_HEIGHT,
        "WOI_HEIGHT",
        "px",
        Valid::Range(64, 1944),
        1936,
        false,
        window,
        "window height (sensor pixels)",
    );
    add(
        p::FLIPH,
        "FLIPH",
        "bool",
        Valid::Range(0, 1),
        0,
        false,
        window,
        "mirror horizontally",
    );
    add(
        p::FLIPV,
        "FLIPV",
        "bool",
        Valid::Range(0, 1),
        0,
        false,
        window,
        "mirror vertically",
    );
    add(
        p::DCM_HOR,
        "DCM_HOR",
        "×",
        Valid::Range(1, 7),
        1,
        false,
        window,
        "horizontal decimation (column skip + 1)",
    );
    add(
        p::DCM_VERT,
        "DCM_VERT",
        "×",
        Valid::Range(1, 8),
        1,
        false,
        window,
        "vertical decimation (row skip + 1)",
    );
    add(
        p::BIN_HOR,
        "BIN_HOR",
        "×",
        Valid::Range(1, 4),
        1,
        false,
        window,
        "horizontal binning (<= DCM_HOR)",
    );
    add(
        p::BIN_VERT,
        "BIN_VERT",
        "×",
        Valid::Range(1, 4),
        1,
        false,
        window,
        "vertical binning (<= DCM_VERT)",
    );
    add(
        p::TRIG_DELAY,
        "TRIG_DELAY",
        "10 ns",
        Valid::Range(0, 100_000_000),
        0,
        false,
        f(&[F::TrigSeq]),
        "frame-sync delay of this port",
    );
    add(
        p::TRIG_PERIOD,
        "TRIG_PERIOD",
        "10 ns",
        Valid::Range(0, u32::MAX),
        0,
        false,
        f(&[F::LimitFps]),
        "frame period; 0 = from FP1000SLIM",
    );
    add(
        p::QUALITY,
        "QUALITY",
        "%",
        Valid::Range(1, 100),
        90,
        false,
        f(&[F::CompFormat]),
        "JPEG quality",
    );
    add(
        p::COLOR,
        "COLOR",
        "mode",
        Valid::OneOf(&[COLOR_MONO, COLOR_JPEG, COLOR_JP4]),
        COLOR_JPEG,
        false,
        f(&[F::CompFormat]),
        "compressor colour mode: 0 monochrome JPEG, 1 colour JPEG, 5 JP4 raw Bayer",
    );
    for (id, name, doc) in [
        (p::GAINR, "GAINR", "red gain"),
        (p::GAING, "GAING", "green (red row) gain"),
        (p::GAINB, "GAINB", "blue gain"),
        (p::GAINGB, "GAINGB", "green (blue row) gain"),
    ] {
        add(
            id,
            name,
            "1/65536",
            Valid::Range(GAIN_ONE / 8, GAIN_ONE * 15),
            GAIN_ONE,
            false,
            f(&[F::Gains]),
            doc,
        );
    }
    add(
        p::EXPOS,
        "EXPOS",
        "µs",
        Valid::Range(1, 10_000_000),
        10_000,
        false,
        f(&[F::Exposure]),
        "exposure time",
    );
    add(
        p::HISTWND_LEFT,
        "HISTWND_LEFT",
        "px",
        Valid::Range(0, 2591),
        0,
        false,
        f(&[F::Hist]),
        "histogram window left (output pixels)",
    );
    add(
        p::HISTWND_TOP,
        "HISTWND_TOP",
        "px",
        Valid::Range(0, 1943),
        0,
        false,
        f(&[F::Hist]),
        "histogram window top (output pixels)",
    );
    add(
        p::HISTWND_WIDTH,
        "HISTWND_WIDTH",
        "px",
        Valid::Range(0, 2592),
        0,
        false,
        f(&[F::Hist]),
        "histogram window width; 0 = whole image",
    );
    add(
        p::HISTWND_HEIGHT,
        "HISTWND_HEIGHT",
        "px",
        Valid::Range(0, 1944),
        0,
        false,
        f(&[F::Hist]),
        "histogram window height; 0 = whole image",
    );
    add(
        p::DAEMON_EN,
        "DAEMON_EN",
        "bits",
        Valid::Range(0, u32::MAX),
        0,
        false,
        0,
        "per-frame enable bits for user-space daemons (waitable)",
    );
    for (id, name, unit, valid, default, doc) in [
        (
            p::AE_ON,
            "AE_ON",
            "bool",
            Valid::Range(0, 1),
            0,
            "auto-exposure of this frame on; while on, scripts' EXPOS and GAIN* writes are refused (ae_active)",
        ),
        (
            p::AE_TARGET,
            "AE_TARGET",
            "level",
            Valid::Range(8, 247),
            100,
            "metered level the loop aims for (histogram level, 0..255)",
        ),
        (
            p::AE_PERCENTILE,
            "AE_PERCENTILE",
            "1/1000",
            Valid::Range(0, 999),
            500,
            "metered statistic: this fraction of green pixels lies below the level; 0 = mean",
        ),
        (
            p::AE_MAX_EXPOS,
            "AE_MAX_EXPOS",
            "µs",
            Valid::Range(0, 10_000_000),
            0,
            "longest exposure the loop sets; 0 = 95 % of the frame period",
        ),
        (
            p::AE_MAX_GAIN,
            "AE_MAX_GAIN",
            "1/65536",
            Valid::Range(GAIN_ONE, GAIN_ONE * 15),
            GAIN_ONE * 8,
            "highest analog gain the loop sets (after the exposure is at its maximum)",
        ),
        (
            p::AE_FLICKER,
            "AE_FLICKER",
            "Hz",
            Valid::OneOf(&[0, 50, 60]),
            0,
            "mains frequency: exposures become multiples of its half period (10 / 8.33 ms); 0 off",
        ),
        (
            p::AE_SPEED,
            "AE_SPEED",
            "%",
            Valid::Range(1, 100),
            100,
            "share of the measured error the loop corrects per step",
        ),
        (
            p::WB_ON,
            "WB_ON",
            "bool",
            Valid::Range(0, 1),
            0,
            "white balance of this frame on; while on, scripts' GAIN* writes are refused (wb_active)",
        ),
        (
            p::WB_SPEED,
            "WB_SPEED",
            "%",
            Valid::Range(1, 100),
            100,
            "share of the measured colour error the loop corrects per step",
        ),
    ] {
        add(id, name, unit, valid, default, false, 0, doc);
    }
    for register in 0..=255u8 {
        add(
            p::sensor_reg(register),
            &format!("SENSOR_REG_{register:02X}"),
            "raw",
            Valid::Range(0, 0xffff),
            0,
            false,
            f(&[F::SensorRegs]),
            "shadow of a sensor register; writing it programs the register",
        );
    }
    for (id, name, valid, default, read_only, doc) in [
        (
            g::THIS_FRAME,
            "G_THIS_FRAME",
            Valid::Range(0, u32::MAX),
            0,
            true,
            "the current frame",
        ),
        (
            g::MAXAHEAD,
            "G_MAXAHEAD",
            Valid::Range(0, 8),
            2,
            false,
            "frames before the last possible moment that functions are programmed",
        ),
        (
            g::MISSED_SYNCS,
            "G_MISSED_SYNCS",
            Valid::Range(0, u32::MAX),
            0,
            true,
            "frame syncs caught up after being missed",
        ),
        (
            g::LATE_COMMANDS,
            "G_LATE_COMMANDS",
            Valid::Range(0, u32::MAX),
            0,
            true,
            "sequencer writes that reached the FPGA after their frame started",
        ),
        (
            g::PENDING,
            "G_PENDING",
            Valid::Range(0, u32::MAX),
            0,
            true,
            "transactions waiting for their frame to come within reach of the ring",
        ),
        (
            g::CONFLICTS,
            "G_CONFLICTS",
            Valid::Range(0, u32::MAX),
            0,
            true,
            "exposures two frames had to share (snapshot → continuous switch)",
        ),
    ] {
        add(
            id,
            name,
            if id == g::MAXAHEAD { "frames" } else { "count" },
            valid,
            default,
            read_only,
            0,
            doc,
        );
    }
    defs.sort_by_key(|d| d.id);
    let mut by_index = vec![u16::MAX; FRAME_PARAMS + GLOBAL_PARAMS];
    for (i, def) in defs.iter().enumerate() {
        if let Some(slot) = dense_slot(def.id) {
            by_index[slot] = i as u16;
        }
    }
    let by_name = defs
        .iter()
        .enumerate()
        .map(|(i, d)| (d.name.clone(), i))
        .collect();
    ParamTable {
        defs,
        by_index,
        by_name,
    }
}

impl ParamTable {
    pub fn get() -> &'static ParamTable {
        static TABLE: OnceLock<ParamTable> = OnceLock::new();
        TABLE.get_or_init(build)
    }

    pub fn defs(&self) -> &[ParamDef] {
        &self.defs
    }

    pub fn def(&self, id: ParamId) -> Option<&ParamDef> {
        let slot = dense_slot(id)?;
        match self.by_index[slot] {
            u16::MAX => None,
            i => Some(&self.defs[i as usize]),
        }
    }

    /// By name, case-insensitively; also accepts a numeric index ("141", "0x1001").
    /// The table as `camd params` prints it: aligned text (with the 256 sensor-register
    /// shadows if `all`) or Markdown.
    pub fn render(&self, markdown: bool, all: bool) -> String {
        match (markdown, all) {
            (true, _) => self.to_markdown(),
            (false, true) => self.to_text_all(),
            (false, false) => self.to_text(),
        }
    }

    pub fn lookup(&self, name: &str) -> Option<&ParamDef> {
        let upper = name.trim().to_ascii_uppercase();
        if let Some(&i) = self.by_name.get(&upper) {
            return Some(&self.defs[i]);
        }
        let number = match upper.strip_prefix("0X") {
            Some(hex) => u16::from_str_radix(hex, 16).ok(),
            None => upper.parse().ok(),
        }?;
        self.def(ParamId(number))
    }

    /// Functions a set of parameters triggers.
    pub fn functions(&self, id: ParamId) -> u32 {
        self.def(id).map_or(0, |d| d.functions)
    }

    /// The largest latency among the functions in `mask` for a frame in `mode`.
    pub fn max_latency(mask: u32, mode: TriggerMode) -> u32 {
        functions_in(mask)
            .map(|f| f.latency(mode))
            .max()
            .unwrap_or(0)
    }

    /// The table as aligned text.
    pub fn to_text(&self) -> String {
        let mut out = format!(
            "{:<16} {:>6}  {:<8} {:<22} {:>9}  {:<30} {}\n",
            "name", "index", "unit", "range", "default", "functions (latency c/s)", "description"
        );
        for def in self.listed() {
            out.push_str(&format!(
                "{:<16} {:>6}  {:<8} {:<22} {:>9}  {:<30} {}\n",
                def.name,
                format!("{:#x}", def.id.0),
                def.unit,
                if def.read_only {
                    "read-only".to_string()
                } else {
                    def.valid.to_string()
                },
                def.default,
                describe_functions(def.functions),
                def.doc
            ));
        }
        out
    }

    /// The table as Markdown (docs/framepars.md includes it).
    pub fn to_markdown(&self) -> String {
        let mut out = String::from(
            "| name | index | unit | range | default | functions (latency continuous/snapshot) | description |\n|---|---|---|---|---|---|---|\n",
        );
        for def in self.listed() {
            out.push_str(&format!(
                "| `{}` | `{:#x}` | {} | {} | {} | {} | {} |\n",
                def.name,
                def.id.0,
                def.unit,
                if def.read_only {
                    "read-only".to_string()
                } else {
                    format!("`{}`", def.valid)
                },
                def.default,
                describe_functions(def.functions),
                def.doc
            ));
        }
        out.push_str(
            "\nThe 256 sensor register shadows `SENSOR_REG_00` … `SENSOR_REG_FF` (indices `0x200` … `0x2ff`, \
             range `0..65535`, function sensorregs with latency 1/1) are listed by `camd params --all`.\n",
        );
        out
    }

    /// All parameters except the 255 sensor shadows after the first (kept out of listings).
    fn listed(&self) -> impl Iterator<Item = &ParamDef> {
        self.defs
            .iter()
            .filter(|d| !(d.id.0 > p::SENSOR_REGS && d.id.0 < p::SENSOR_REGS + 256))
    }

    pub fn to_text_all(&self) -> String {
        let mut out = self.to_text();
        for def in self
            .defs
            .iter()
            .filter(|d| d.id.0 > p::SENSOR_REGS && d.id.0 < p::SENSOR_REGS + 256)
        {
            out.push_str(&format!(
                "{:<16} {:>6}  raw      0..65535\n",
                def.name,
                format!("{:#x}", def.id.0)
            ));
        }
        out
    }
}

fn describe_functions(mask: u32) -> String {
    let names: Vec<String> = functions_in(mask)
        .map(|f| {
            format!(
                "{} ({}/{})",
                f.name(),
                f.latency(TriggerMode::Continuous),
                f.latency(TriggerMode::Snapshot)
            )
        })
        .collect();
    if names.is_empty() {
        "—".into()
    } else {
        names.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_consistent() {
        let table = ParamTable::get();
        let mut seen = std::collections::HashSet::new();
        for def in table.defs() {
            assert!(seen.insert(def.id), "duplicate index {:?}", def.id);
            assert!(def.id.is_global() || def.id.index() < FRAME_PARAMS);
            assert!(def.id.index() < GLOBAL_PARAMS || !def.id.is_global());
            if !def.read_only {
                assert!(def.valid.accepts(def.default), "{} default", def.name);
            }
        }
        assert_eq!(table.lookup("expos").unwrap().id, p::EXPOS);
        assert_eq!(table.lookup("141").unwrap().id, p::EXPOS);
        assert_eq!(table.lookup("0x1001").unwrap().id, g::MAXAHEAD);
        assert_eq!(table.lookup("SENSOR_REG_09").unwrap().id, p::sensor_reg(9));
        assert!(table.lookup("NOPE").is_none());
    }

    #[test]
    fn functions_iterate_in_bit_order() {
        let mask = Function::Exposure.bit() | Function::Window.bit();
        let order: Vec<Function> = functions_in(mask).collect();
        assert_eq!(order, [Function::Window, Function::Exposure]);
        assert_eq!(ParamTable::max_latency(mask, TriggerMode::Continuous), 2);
        assert_eq!(ParamTable::max_latency(mask, TriggerMode::Snapshot), 1);
    }
}
