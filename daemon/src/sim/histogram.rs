//! The FPGA's per-frame histograms: 4 colours (r, g, gb, b) × 256 bins of the gamma-converted
//! 8-bit pixels, computed on the sensor-to-memory path and written by DMA into the port's
//! histogram area (slot = frame mod 16, layout in `hw::cmprs`).

use crate::hw::SharedBuffer;
use crate::hw::cmprs::{HIST_BINS, HIST_COLORS, HIST_FRAME_BYTES, bayer_color, hist_offset};

pub type Histograms = [[u32; HIST_BINS]; HIST_COLORS];

/// The histogram window as the sensor channel's registers hold it: `HIST_LT0` = left | top << 16,
/// `HIST_WH0` = (width − 1) | (height − 1) << 16, in output pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HistWindow {
    pub left: usize,
    pub top: usize,
    pub width: usize,
    pub height: usize,
}

impl HistWindow {
    pub fn decode([lt, wh]: [u32; 2]) -> Self {
        HistWindow {
            left: (lt & 0xffff) as usize,
            top: (lt >> 16) as usize,
            width: (wh & 0xffff) as usize + 1,
            height: (wh >> 16) as usize + 1,
        }
    }

    /// The whole of a `width × height` frame.
    pub fn whole(width: usize, height: usize) -> Self {
        HistWindow {
            left: 0,
            top: 0,
            width,
            height,
        }
    }
}

/// Histograms of an 8-bit Bayer frame over `window` (clipped to the frame, as the FPGA counts
/// only the pixels that pass through it).
pub fn compute(
    bayer: &[u8],
    width: usize,
    height: usize,
    shift: u8,
    window: HistWindow,
) -> Box<Histograms> {
    let mut hist = Box::new([[0u32; HIST_BINS]; HIST_COLORS]);
    let (x0, y0) = (window.left.min(width), window.top.min(height));
    let (x1, y1) = (
        (x0 + window.width).min(width),
        (y0 + window.height).min(height),
    );
    for y in y0..y1 {
        let row = &bayer[y * width + x0..y * width + x1];
        let colours = [bayer_color(x0, y, shift), bayer_color(x0 + 1, y, shift)];
        for (x, &v) in row.iter().enumerate() {
            hist[colours[x & 1]][v as usize] += 1;
        }
    }
    hist
}

/// The DMA write of one frame's histograms.
pub fn write(buffer: &SharedBuffer, frame: u32, hist: &Histograms) {
    let mut bytes = [0u8; HIST_FRAME_BYTES];
    for (c, colour) in hist.iter().enumerate() {
        for (b, &count) in colour.iter().enumerate() {
            let o = (c * HIST_BINS + b) * 4;
            bytes[o..o + 4].copy_from_slice(&count.to_le_bytes());
        }
    }
    // The area is sized for 16 slots; a short buffer (misconfiguration) just gets nothing.
    let _ = buffer.write_from(hist_offset(frame), &bytes);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_colour_quarter() {
        let bayer: Vec<u8> = (0..16 * 8).map(|i| (i % 256) as u8).collect();
        let hist = compute(&bayer, 16, 8, 0, HistWindow::whole(16, 8));
        for colour in hist.iter() {
            assert_eq!(colour.iter().sum::<u32>(), 32);
        }
        // Pixel (1, 0) is red with value 1.
        assert_eq!(hist[0][1], 1);
        // A 4×2 window at (3, 1): pixel (3, 1) is green on a blue row, value 19.
        let window = HistWindow::decode([3 | 1 << 16, 3 | 1 << 16]);
        let hist = compute(&bayer, 16, 8, 0, window);
        let total: u32 = hist.iter().map(|c| c.iter().sum::<u32>()).sum();
        assert_eq!(total, 8);
        assert_eq!(hist[2][19], 1);
    }
}
