//! The FPGA's per-frame histograms: 4 colours (r, g, gb, b) × 256 bins of the gamma-converted
//! 8-bit pixels, computed on the sensor-to-memory path and written by DMA into the port's
//! histogram area (slot = frame mod 16, layout in `hw::cmprs`).

use crate::hw::SharedBuffer;
use crate::hw::cmprs::{HIST_BINS, HIST_COLORS, HIST_FRAME_BYTES, bayer_color, hist_offset};

pub type Histograms = [[u32; HIST_BINS]; HIST_COLORS];

/// Histograms of an 8-bit Bayer frame.
pub fn compute(bayer: &[u8], width: usize, height: usize, shift: u8) -> Box<Histograms> {
    let mut hist = Box::new([[0u32; HIST_BINS]; HIST_COLORS]);
    for y in 0..height {
        let row = &bayer[y * width..(y + 1) * width];
        let colours = [bayer_color(0, y, shift), bayer_color(1, y, shift)];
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
        let hist = compute(&bayer, 16, 8, 0);
        for colour in hist.iter() {
            assert_eq!(colour.iter().sum::<u32>(), 32);
        }
        // Pixel (1, 0) is red with value 1.
        assert_eq!(hist[0][1], 1);
    }
}
