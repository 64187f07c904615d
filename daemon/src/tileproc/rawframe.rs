//! Raw frames from the frame memory (`hw::framemem`) as tile-processor input, and the rig of
//! a readout window.
//!
//! The sensor channel stores each frame's 12-bit Bayer readout with its window (origin,
//! decimation, Bayer phase). The tile processor works in the pixels of that readout, so the
//! calibrated full-sensor rig is mapped onto the window: output pixel `x` covers sensor pixels
//! `[left + d·x, left + d·x + d)`, centred at `left + d·x + (d − 1)/2`; focal length, principal
//! point and the residual tables scale by `1/d`; distortion (in units of the focal length) is
//! unchanged. Disparities of such a rig are in readout pixels (full-sensor disparity / d).

use super::BayerPattern;
use super::geometry::{CameraModel, ResidualTable, Rig};
use super::image::{Frame, ImageError};
use crate::hw::framemem::RawFrameHeader;

/// The window of a readout in sensor (active-area) pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ReadoutWindow {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    pub decimation: u32,
}

impl ReadoutWindow {
    pub fn of(header: &RawFrameHeader) -> ReadoutWindow {
        ReadoutWindow {
            left: header.left as u32,
            top: header.top as u32,
            width: header.width as u32,
            height: header.height as u32,
            decimation: header.decimation.max(1) as u32,
        }
    }

    /// Sensor pixel of readout pixel `(x, y)` (its footprint's centre).
    pub fn to_sensor(&self, x: f64, y: f64) -> [f64; 2] {
        let d = self.decimation as f64;
        let off = (d - 1.0) / 2.0;
        [
            self.left as f64 + d * x + off,
            self.top as f64 + d * y + off,
        ]
    }
}

/// Bayer pattern of a readout's top-left cell from its Bayer shift (`hw::cmprs::bayer_color`).
pub fn pattern_for_shift(shift: u8) -> BayerPattern {
    let colour = |x, y| match crate::hw::cmprs::bayer_color(x, y, shift) {
        0 => 0,
        3 => 2,
        _ => 1,
    };
    match (colour(0, 0), colour(1, 0)) {
        (0, _) => BayerPattern::Rggb,
        (2, _) => BayerPattern::Bggr,
        (_, 0) => BayerPattern::Grbg,
        _ => BayerPattern::Gbrg,
    }
}

/// A raw readout as a Bayer [`Frame`] with samples scaled to 0..1 of full scale.
pub fn frame_from_raw(header: &RawFrameHeader, samples: &[u16]) -> Result<Frame, ImageError> {
    let full = ((1u32 << header.bits.clamp(1, 16)) - 1) as f32;
    let data: Vec<f32> = samples.iter().map(|&s| s as f32 / full).collect();
    Frame::bayer(
        header.width as u32,
        header.height as u32,
        pattern_for_shift(header.bayer_shift),
        &data,
    )
}

fn scale_camera(c: &CameraModel, w: &ReadoutWindow) -> CameraModel {
    let d = w.decimation.max(1) as f64;
    let off = (d - 1.0) / 2.0;
    let mut n = c.clone();
    n.pixel_um = c.pixel_um * d;
    n.width = w.width;
    n.height = w.height;
    n.principal_point = [
        (c.principal_point[0] - w.left as f64 - off) / d,
        (c.principal_point[1] - w.top as f64 - off) / d,
    ];
    n.residual = c.residual.as_ref().map(|table| {
        let step_px = 16.0;
        let cols = (w.width as f64 / step_px).ceil() as usize + 1;
        let rows = (w.height as f64 / step_px).ceil() as usize + 1;
        let mut offsets = Vec::with_capacity(cols * rows);
        for j in 0..rows {
            for i in 0..cols {
                let [sx, sy] = w.to_sensor(i as f64 * step_px, j as f64 * step_px);
                let (dx, dy) = table.at(sx, sy);
                offsets.push([(dx / d) as f32, (dy / d) as f32]);
            }
        }
        ResidualTable {
            step_px,
            cols,
            rows,
            offsets,
        }
    });
    n
}

/// The rig `full` (calibrated on the full sensor) as seen through a readout window.
pub fn rig_for_window(full: &Rig, window: &ReadoutWindow) -> Rig {
    if window.decimation == 1
        && window.left == 0
        && window.top == 0
        && window.width == full.reference.width
        && window.height == full.reference.height
    {
        return full.clone();
    }
    Rig {
        cameras: full
            .cameras
            .iter()
            .map(|c| scale_camera(c, window))
            .collect(),
        baseline_m: full.baseline_m,
        pairs: full.pairs.clone(),
        reference: scale_camera(&full.reference, window),
        reference_view: full.reference_view,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_rig_projects_like_the_full_rig() {
        let full = Rig::default_quad();
        let w = ReadoutWindow {
            left: 0,
            top: 0,
            width: 640,
            height: 480,
            decimation: 4,
        };
        let rig = rig_for_window(&full, &w);
        assert!((rig.focal_px() - full.focal_px() / 4.0).abs() < 1e-9);
        for &(x, y, d) in &[(100.0, 80.0, 2.0), (320.0, 240.0, 5.0), (600.0, 450.0, 1.0)] {
            let [sx, sy] = w.to_sensor(x, y);
            for cam in 0..4 {
                let a = rig.camera_pixel(cam, x, y, d).unwrap();
                let b = full.camera_pixel(cam, sx, sy, 4.0 * d).unwrap();
                let b = [(b[0] - 1.5) / 4.0, (b[1] - 1.5) / 4.0];
                assert!(
                    (a[0] - b[0]).abs() < 2e-3 && (a[1] - b[1]).abs() < 2e-3,
                    "{a:?} {b:?}"
                );
            }
        }
    }

    #[test]
    fn bayer_shift_patterns() {
        assert_eq!(pattern_for_shift(0), BayerPattern::Grbg);
        assert_eq!(pattern_for_shift(1), BayerPattern::Rggb);
        assert_eq!(pattern_for_shift(2), BayerPattern::Bggr);
        assert_eq!(pattern_for_shift(3), BayerPattern::Gbrg);
    }
}
