//! Tile-level correlation: the rig's pairs correlated in the transform domain, normalised, the
//! vertical pairs transposed into the horizontal frame, summed, brought back to 15×15 pixel
//! tiles (horizontal, vertical, combined), and the maxima converted to residual disparities.
//!
//! The residual of a pair is its peak position divided by how far one pixel of disparity moves
//! the pair's tiles apart along its baseline (∂(centre_a − centre_b)/∂d from the geometry, ≈ 1
//! for the quad's pairs; it absorbs distortion and misalignment).

use serde::{Deserialize, Serialize};

use super::geometry::{CameraPair, PairDirection, TileCentre};
use super::kernels::corr::{self, Corr15, Peak, PeakFit, Spectrum};
use super::kernels::mclt::Clt;

/// Correlation settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelationConfig {
    /// Fat zero relative to the pair spectrum's mean modulus (phase correlation `R/(|R|+fz)`).
    pub fat_zero: f32,
    /// Gaussian low-pass of the correlation, σ in pixels.
    pub lowpass_sigma: f32,
    pub peak_fit: PeakFit,
    /// Search half-width along the disparity axis (px; the ±4 px window of one pass).
    pub search_x: usize,
    /// Search half-width across it (misalignment).
    pub search_y: usize,
    /// Colour weights (R, G, B) of the per-colour products.
    pub colour_weights: [f32; 3],
    /// Divide the window overlap out of the pixel-domain tile before the peak fit.
    pub debias: bool,
    /// Spectrum modulus (mean over frequencies, in squared pixel units of 0..1 images) at which
    /// strength is halved: phase correlation normalises contrast away, so without it a flat,
    /// noise-only tile could look as confident as a textured one.
    pub noise_floor: f32,
}

impl Default for CorrelationConfig {
    fn default() -> Self {
        // Tuned on the default scene with sensor noise (docs/tileproc.md): a large fat zero
        // (whitening only the strongest frequencies) and a σ = 1.15 px low-pass suppress noise
        // and the Bayer lattices' aliases; R and B, with a quarter of the samples each, weigh
        // as much per sample as the two greens.
        CorrelationConfig {
            fat_zero: 5.0,
            lowpass_sigma: 1.15,
            peak_fit: PeakFit::Quadratic,
            search_x: 4,
            search_y: 2,
            colour_weights: [0.4, 0.2, 0.4],
            debias: true,
            noise_floor: 1e-4,
        }
    }
}

impl CorrelationConfig {
    /// Settings for sweeps: nearly full phase correlation (small fat zero, light low-pass),
    /// whose strength tells a true match from a smooth texture that "matches" anywhere; noisier
    /// in position, which the refine passes (default settings) then fix.
    pub fn discriminative() -> CorrelationConfig {
        CorrelationConfig {
            fat_zero: 0.05,
            lowpass_sigma: 0.7,
            ..CorrelationConfig::default()
        }
    }
}

/// Precomputed per-configuration values.
#[derive(Debug, Clone, Copy)]
pub struct Prepared {
    pub config: CorrelationConfig,
    pub lowpass: [f32; 8],
    /// Window-overlap compensation of the pixel-domain tile, `[y + 7][x + 7]` (see [`window_overlap`]).
    pub debias: Corr15,
}

/// Overlap of the sine window with itself shifted by `s` pixels, relative to no shift:
/// `Σₓ w(x)w(x+s) / Σₓ w(x)²` over the samples both tiles hold. The expected correlation of
/// two windowed tiles whose content is offset by r is this overlap times the texture's own
/// correlation peak at `s − r`; the overlap falls off with |s| and pulls the maximum toward
/// zero — dividing it out removes most of the one-pass bias.
pub fn window_overlap(s: usize) -> f32 {
    let w = super::kernels::mclt::sine_window(0.0);
    let full: f32 = w.iter().map(|v| v * v).sum();
    let part: f32 = (0..16usize.saturating_sub(s))
        .map(|x| w[x] * w[x + s])
        .sum();
    part / full
}

impl Prepared {
    pub fn new(config: CorrelationConfig) -> Prepared {
        let lowpass = corr::lowpass(config.lowpass_sigma);
        let mut s = Spectrum::default();
        for ky in 0..8 {
            for kx in 0..8 {
                s.q1re.0[ky][kx] = lowpass[kx] * lowpass[ky];
                s.q2re.0[ky][kx] = lowpass[kx] * lowpass[ky];
            }
        }
        let _ = s;
        let mut debias = [[1.0f32; 15]; 15];
        if config.debias {
            for (y, row) in debias.iter_mut().enumerate() {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = 1.0 / (window_overlap(x.abs_diff(7)) * window_overlap(y.abs_diff(7)));
                }
            }
        }
        Prepared {
            config,
            lowpass,
            debias,
        }
    }
}

/// Disagreement between the horizontal and vertical residuals (px) that costs e^{-½} of the
/// combined strength.
const CONSISTENCY_PX: f32 = 1.0;

/// Results of one tile's correlation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TileCorrelation {
    /// All pairs: residual disparity (px) and strength.
    pub residual: f32,
    pub strength: f32,
    /// Horizontal pairs only (NaN/0 without any).
    pub residual_h: f32,
    pub strength_h: f32,
    /// Vertical pairs only.
    pub residual_v: f32,
    pub strength_v: f32,
    /// Per pair (only when requested): peak in the pair's own frame (x along its baseline).
    pub pairs: Vec<Peak>,
    /// The combined 15×15 tile (only when requested).
    pub tile: Option<Box<Corr15>>,
}

/// Disparity scale of a pair: how far one pixel of disparity moves its tiles apart along the
/// pair's baseline axis.
#[inline]
pub fn pair_scale(pair: &CameraPair, centres: &[TileCentre]) -> f32 {
    let (da, db) = (
        centres[pair.a].d_centre_d_disparity,
        centres[pair.b].d_centre_d_disparity,
    );
    let s = match pair.direction {
        PairDirection::Horizontal | PairDirection::Diagonal => da[0] - db[0],
        PairDirection::Vertical => da[1] - db[1],
    };
    if s.abs() < 1e-6 { 1.0 } else { s as f32 }
}

/// A pair's normalised spectrum and its perfect-match peak value.
#[inline(always)]
fn pair_spectrum(p: &Prepared, a: &[Clt], b: &[Clt]) -> (Spectrum, f32) {
    let mut s = Spectrum::default();
    if a.len() == 1 {
        corr::accumulate_pair(&mut s, &a[0], &b[0], 1.0);
    } else {
        for c in 0..a.len().min(3) {
            corr::accumulate_pair(&mut s, &a[c], &b[c], p.config.colour_weights[c]);
        }
    }
    let mean = corr::mean_amplitude(&s);
    let fz = p.config.fat_zero * mean + 1e-20;
    let unit = corr::normalise(&mut s, fz, &p.lowpass);
    // Strength = coherence × contrast: the unit grows for tiles well above the noise floor.
    let contrast = mean / (mean + p.config.noise_floor);
    (s, unit.max(1e-20) / contrast.max(1e-6))
}

#[inline(always)]
fn debiased(tile: &Corr15, debias: &Corr15) -> Corr15 {
    let mut out = *tile;
    for (o, d) in out.iter_mut().zip(debias.iter()) {
        for (v, f) in o.iter_mut().zip(d.iter()) {
            *v *= f;
        }
    }
    out
}

/// Correlates the pairs of one tile. `clts[camera]` holds the camera's colour components;
/// `scales[pair]` the pairs' disparity scales ([`pair_scale`]).
#[inline(always)]
pub fn correlate(
    p: &Prepared,
    pairs: &[CameraPair],
    clts: &[&[Clt]],
    scales: &[f32],
    per_pair: bool,
    keep_tile: bool,
) -> TileCorrelation {
    let (cos_t, sin_t) = corr::tables();
    let cfg = &p.config;
    let mut horizontal = Spectrum::default();
    let mut vertical = Spectrum::default();
    let (mut nh, mut nv) = (0usize, 0usize);
    let (mut scale_h, mut scale_v) = (0.0f32, 0.0f32);
    let (mut unit_h, mut unit_v) = (0.0f32, 0.0f32);
    let mut out = TileCorrelation::default();
    for (i, pair) in pairs.iter().enumerate() {
        let (s, unit) = pair_spectrum(p, clts[pair.a], clts[pair.b]);
        if per_pair {
            let frame = if pair.direction == PairDirection::Vertical {
                corr::transposed(&s)
            } else {
                s
            };
            let tile = debiased(&corr::to_pixels(&frame, cos_t, sin_t), &p.debias);
            let mut peak = corr::find_peak(&tile, cfg.search_x, cfg.search_y, cfg.peak_fit);
            peak.x /= scales[i];
            peak.strength /= unit;
            out.pairs.push(peak);
        }
        match pair.direction {
            PairDirection::Horizontal => {
                corr::add_spectrum(&mut horizontal, &s);
                nh += 1;
                scale_h += scales[i];
                unit_h += unit;
            }
            PairDirection::Vertical => {
                corr::add_spectrum(&mut vertical, &s);
                nv += 1;
                scale_v += scales[i];
                unit_v += unit;
            }
            // Diagonal pairs are reported per pair only (their baseline is √2 longer and at
            // 45°, so they do not add into the horizontal frame without resampling).
            PairDirection::Diagonal => {}
        }
    }
    let mut combined = [[0.0f32; 15]; 15];
    let measure = |spec: &Spectrum,
                   n: usize,
                   scale: f32,
                   unit: f32,
                   transposed: bool,
                   combined: &mut Corr15| {
        let frame = if transposed {
            corr::transposed(spec)
        } else {
            *spec
        };
        let tile = corr::to_pixels(&frame, cos_t, sin_t);
        for (c, t) in combined.iter_mut().zip(tile.iter()) {
            for (cv, tv) in c.iter_mut().zip(t.iter()) {
                *cv += tv;
            }
        }
        let peak = corr::find_peak(
            &debiased(&tile, &p.debias),
            cfg.search_x,
            cfg.search_y,
            cfg.peak_fit,
        );
        (peak.x / (scale / n as f32), peak.strength / unit)
    };
    (out.residual_h, out.strength_h) = if nh > 0 {
        measure(&horizontal, nh, scale_h, unit_h, false, &mut combined)
    } else {
        (f32::NAN, 0.0)
    };
    (out.residual_v, out.strength_v) = if nv > 0 {
        measure(&vertical, nv, scale_v, unit_v, true, &mut combined)
    } else {
        (f32::NAN, 0.0)
    };
    let n = nh + nv;
    if n > 0 {
        let peak = corr::find_peak(
            &debiased(&combined, &p.debias),
            cfg.search_x,
            cfg.search_y,
            cfg.peak_fit,
        );
        out.residual = peak.x / ((scale_h + scale_v) / n as f32);
        out.strength = peak.strength / (unit_h + unit_v);
        if nh > 0 && nv > 0 {
            // Horizontal and vertical pairs must agree: a false match (periodic texture, a
            // probe far from the surface) rarely lines up in both directions.
            let d = (out.residual_h - out.residual_v) / CONSISTENCY_PX;
            out.strength *= (-0.5 * d * d).exp();
        }
    } else if let Some(first) = out.pairs.first() {
        out.residual = first.x;
        out.strength = first.strength;
    } else {
        out.residual = f32::NAN;
    }
    if keep_tile {
        out.tile = Some(Box::new(combined));
    }
    out
}
