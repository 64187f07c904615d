//! Frame histograms as the FPGA delivers them (4 colours × 256 bins of gamma-converted pixels)
//! and the derived views Elphel's histogram driver offers: cumulative (how many pixels are at
//! or below a level) and percentiles (the level below which a given fraction of pixels lies).

use serde::Serialize;

use crate::hw::SharedBuffer;
use crate::hw::cmprs::{HIST_BINS, HIST_COLOR_NAMES, HIST_COLORS, HIST_FRAME_BYTES, hist_offset};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Histogram {
    pub frame: u32,
    /// Colours r, g, gb, b.
    pub bins: [[u32; HIST_BINS]; HIST_COLORS],
}

/// Per-colour summary for metadata replies.
#[derive(Debug, Clone, Serialize)]
pub struct ColorSummary {
    pub color: &'static str,
    pub pixels: u64,
    pub mean: f64,
    pub p1: f64,
    pub p50: f64,
    pub p99: f64,
}

impl Histogram {
    /// Reads frame `frame`'s slot of a histogram DMA area.
    pub fn read(area: &SharedBuffer, frame: u32) -> Option<Self> {
        let mut bytes = vec![0u8; HIST_FRAME_BYTES];
        area.read_into(hist_offset(frame), &mut bytes).ok()?;
        let mut bins = [[0u32; HIST_BINS]; HIST_COLORS];
        for (i, chunk) in bytes.chunks_exact(4).enumerate() {
            bins[i / HIST_BINS][i % HIST_BINS] =
                u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        }
        Some(Histogram { frame, bins })
    }

    pub fn total(&self, color: usize) -> u64 {
        self.bins[color].iter().map(|&v| v as u64).sum()
    }

    /// Pixels at or below each level.
    pub fn cumulative(&self, color: usize) -> [u64; HIST_BINS] {
        let mut out = [0u64; HIST_BINS];
        let mut sum = 0u64;
        for (level, &count) in self.bins[color].iter().enumerate() {
            sum += count as u64;
            out[level] = sum;
        }
        out
    }

    /// The (interpolated) level below which `fraction` (0..=1) of the colour's pixels lie.
    pub fn percentile(&self, color: usize, fraction: f64) -> f64 {
        let cumulative = self.cumulative(color);
        let total = cumulative[HIST_BINS - 1];
        if total == 0 {
            return 0.0;
        }
        let target = fraction.clamp(0.0, 1.0) * total as f64;
        let mut below = 0u64;
        for (level, &at_or_below) in cumulative.iter().enumerate() {
            if at_or_below as f64 >= target {
                let count = (at_or_below - below).max(1) as f64;
                // Pixels of a bin are spread evenly over [level, level + 1).
                return level as f64 + ((target - below as f64) / count).clamp(0.0, 1.0);
            }
            below = at_or_below;
        }
        HIST_BINS as f64
    }

    /// Elphel's percentile table: entry i is the level at fraction i/255.
    pub fn percentiles(&self, color: usize) -> Vec<f64> {
        (0..HIST_BINS)
            .map(|i| self.percentile(color, i as f64 / (HIST_BINS - 1) as f64))
            .collect()
    }

    pub fn mean(&self, color: usize) -> f64 {
        let total = self.total(color);
        if total == 0 {
            return 0.0;
        }
        let sum: u64 = self.bins[color]
            .iter()
            .enumerate()
            .map(|(level, &count)| level as u64 * count as u64)
            .sum();
        sum as f64 / total as f64
    }

    pub fn summary(&self) -> Vec<ColorSummary> {
        (0..HIST_COLORS)
            .map(|c| ColorSummary {
                color: HIST_COLOR_NAMES[c],
                pixels: self.total(c),
                mean: self.mean(c),
                p1: self.percentile(c, 0.01),
                p50: self.percentile(c, 0.5),
                p99: self.percentile(c, 0.99),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cumulative_and_percentiles() {
        let mut bins = [[0u32; HIST_BINS]; HIST_COLORS];
        bins[0][10] = 50;
        bins[0][20] = 50;
        let h = Histogram { frame: 1, bins };
        assert_eq!(h.cumulative(0)[10], 50);
        assert_eq!(h.cumulative(0)[255], 100);
        assert!((h.percentile(0, 0.25) - 10.5).abs() < 1e-9);
        assert!((h.percentile(0, 0.75) - 20.5).abs() < 1e-9);
        assert!((h.mean(0) - 15.0).abs() < 1e-9);
        assert_eq!(h.percentile(1, 0.5), 0.0);
        assert_eq!(h.percentiles(0).len(), 256);
    }
}
