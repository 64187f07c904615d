//! Per-frame acquisition settings beyond what a ring record carries, and where they come from.
//!
//! A record knows its frame number, timestamp, format and size; exposure, gains and the sensor
//! window live in the frame parameters (framepars' past ring). [`FrameMetaProvider`] is the
//! seam: the servers and the Exif generator ask it; `camera::FrameParamsMeta` answers from
//! framepars' past ring.

use serde::Serialize;

use crate::hw::cmprs::ColorMode;

/// Sensor settings in effect for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameSettings {
    /// Exposure time, µs.
    pub exposure_us: f64,
    /// Analog gains: red, green (red rows), green (blue rows), blue.
    pub gains: [f64; 4],
    /// Sensor window (sensor pixels) and decimation.
    pub window: WindowSettings,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct WindowSettings {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    pub decimation_x: u32,
    pub decimation_y: u32,
}

/// What a frame's compressed image is, known from the frame parameters before the
/// compressor completes its record (the record's header says the same once it is written).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameFormat {
    pub width: u16,
    pub height: u16,
    pub quality: u8,
    pub color: ColorMode,
    /// Frame-sync timestamp (camera clock, µs): the record's trailer carries the same.
    pub timestamp_us: u64,
}

/// Answers "what were the settings of frame N of port P".
pub trait FrameMetaProvider: Send + Sync {
    /// `None` if the frame is unknown (too old, or not yet captured).
    fn frame_settings(&self, port: usize, frame: u32) -> Option<FrameSettings>;

    /// The image format frame N of port P is compressed to, once its sync has passed; `None`
    /// if unknown.
    fn frame_format(&self, _port: usize, _frame: u32) -> Option<FrameFormat> {
        None
    }
}

/// No settings known.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoMeta;

impl FrameMetaProvider for NoMeta {
    fn frame_settings(&self, _port: usize, _frame: u32) -> Option<FrameSettings> {
        None
    }
}
