//! What the loops measure in a frame's histograms (the FPGA counts them over the histogram
//! window, `HISTWND_*`): the metered green level for auto-exposure, the colour means for white
//! balance — both turned back into linear signal through the sensor channel's gamma curve.

use crate::circbuf::histogram::Histogram;
use crate::hw::cmprs::{HIST_BINS, level_to_linear};

/// Histogram colours (`hw::cmprs::HIST_COLOR_NAMES`).
pub const R: usize = 0;
pub const G: usize = 1;
pub const GB: usize = 2;
pub const B: usize = 3;

/// Levels at and above this are treated as clipped: their pixels say only "at least this
/// bright".
pub const CLIPPED_LEVEL: usize = 250;

/// The metered green level of a frame (histogram levels, 0..=255): the level below which
/// `per_mille`/1000 of the green pixels (both green colours) lie, or their mean level when
/// `per_mille` is 0. `None` for an empty window.
pub fn green_level(hist: &Histogram, per_mille: u32) -> Option<f64> {
    let mut bins = [0u64; HIST_BINS];
    for (level, bin) in bins.iter_mut().enumerate() {
        *bin = hist.bins[G][level] as u64 + hist.bins[GB][level] as u64;
    }
    let total: u64 = bins.iter().sum();
    if total == 0 {
        return None;
    }
    if per_mille == 0 {
        // The mean of the linear signal, as a level: what an averaging meter sees.
        let linear: f64 = bins
            .iter()
            .enumerate()
            .map(|(level, &n)| n as f64 * level_to_linear(level as f64))
            .sum::<f64>()
            / total as f64;
        return Some(255.0 * linear.powf(crate::hw::cmprs::GAMMA_POWER));
    }
    let target = per_mille as f64 / 1000.0 * total as f64;
    let mut below = 0u64;
    for (level, &n) in bins.iter().enumerate() {
        if n > 0 && (below + n) as f64 >= target {
            // A bin holds the values that rounded to its level: spread them over ±½ level.
            let within = ((target - below as f64) / n as f64).clamp(0.0, 1.0);
            return Some((level as f64 - 0.5 + within).clamp(0.0, 255.0));
        }
        below += n;
    }
    Some(255.0)
}

/// Mean linear signal (fraction of full scale) of each colour over its unclipped pixels, and
/// how many pixels that mean is over. Clipped pixels would pull the colour of a bright
/// surface towards white.
pub fn colour_means(hist: &Histogram) -> [(f64, u64); 4] {
    [R, G, GB, B].map(|colour| {
        let (mut sum, mut count) = (0.0, 0u64);
        for (level, &n) in hist.bins[colour].iter().enumerate().take(CLIPPED_LEVEL) {
            sum += n as f64 * level_to_linear(level as f64);
            count += n as u64;
        }
        (if count > 0 { sum / count as f64 } else { 0.0 }, count)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::cmprs::HIST_COLORS;

    fn histogram(fill: impl Fn(usize, usize) -> u32) -> Histogram {
        let mut bins = [[0u32; HIST_BINS]; HIST_COLORS];
        for (c, colour) in bins.iter_mut().enumerate() {
            for (level, bin) in colour.iter_mut().enumerate() {
                *bin = fill(c, level);
            }
        }
        Histogram { frame: 1, bins }
    }

    #[test]
    fn median_and_mean_of_a_uniform_patch() {
        let hist = histogram(|_, level| if level == 100 { 1000 } else { 0 });
        let median = green_level(&hist, 500).unwrap();
        assert!((median - 100.0).abs() <= 0.5, "{median}");
        let mean = green_level(&hist, 0).unwrap();
        assert!((mean - 100.0).abs() < 1e-9, "{mean}");
        assert_eq!(green_level(&histogram(|_, _| 0), 500), None);
    }

    #[test]
    fn clipped_pixels_do_not_colour_the_means() {
        let hist = histogram(|c, level| match (c, level) {
            (_, 255) => 500,
            (R, 120) | (B, 80) | (G, 100) | (GB, 100) => 1000,
            _ => 0,
        });
        let means = colour_means(&hist);
        assert!((means[R].0 - level_to_linear(120.0)).abs() < 1e-12);
        assert!((means[B].0 - level_to_linear(80.0)).abs() < 1e-12);
        assert_eq!(means[G].1, 1000);
    }
}
