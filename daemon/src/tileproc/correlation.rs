//! Tile-level correlation: the rig's pairs correlated in the transform domain, normalised, the
//! vertical pairs transposed into the horizontal frame, summed, brought back to 15×15 pixel
//! tiles (horizontal, vertical, combined), and the maxima converted to residual disparities.
//!
//! The residual of a pair is its peak position divided by how far one pixel of disparity moves
//! the pair's tiles apart along its baseline (∂(centre_a − centre_b)/∂d from the geometry, ≈ 1
//! for the quad's pairs; it absorbs distortion and misalignment).

use serde::{Deserialize, Serialize};

use super::geometry::{CameraPair, PairDirection, TileCentre};
use super::kernels::corr::{self, Corr15, Peak, PeakFit};
use super::kernels::mclt::quadrants_of;
use super::kernels::simd8::Simd8;
use super::kernels::table::{Kernels, LaneProgram};
use super::kernels::types::{Block8, Clt, Spectrum};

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
    /// The low-pass as a block, `lowpass[k_x]·lowpass[k_y]`.
    pub lowpass_2d: Block8,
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
            lowpass_2d: corr::lowpass_2d(&lowpass),
            debias,
        }
    }

    /// Per-colour gains the cameras' quadrant-form spectra carry for [`correlate_spectra`]:
    /// `√weight`, so each pair product carries the colour weight; 1 for single-colour tiles.
    /// Weights below 10⁻¹² (zero or negative) count as 10⁻¹²: the gain must stay invertible
    /// for the textures.
    pub fn gains(&self, colours: usize) -> [f32; 3] {
        if colours == 1 {
            [1.0; 3]
        } else {
            self.config.colour_weights.map(|w| w.max(1e-12).sqrt())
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

/// Correlates the pairs of one tile on `kernels`. `clts[camera]` holds the camera's colour
/// components; `scales[pair]` the pairs' disparity scales ([`pair_scale`]).
pub fn correlate(
    kernels: &Kernels,
    p: &Prepared,
    pairs: &[CameraPair],
    clts: &[&[Clt]],
    scales: &[f32],
    per_pair: bool,
    keep_tile: bool,
) -> TileCorrelation {
    kernels.run(ComponentCorrelation {
        p,
        pairs,
        clts,
        scales,
        per_pair,
        keep_tile,
    })
}

/// The arguments of [`correlate`], run on the kernel table's lanes.
struct ComponentCorrelation<'a> {
    p: &'a Prepared,
    pairs: &'a [CameraPair],
    clts: &'a [&'a [Clt]],
    scales: &'a [f32],
    per_pair: bool,
    keep_tile: bool,
}

impl LaneProgram for ComponentCorrelation<'_> {
    type Output = TileCorrelation;

    #[inline(always)]
    fn run<V: Simd8>(self) -> TileCorrelation {
        let p = self.p;
        let mut spectra: Vec<Vec<Spectrum>> = Vec::with_capacity(self.clts.len());
        for c in self.clts {
            let gains = p.gains(c.len());
            let mut q = Vec::with_capacity(c.len());
            for (t, g) in c.iter().zip(gains) {
                q.push(quadrants_of::<V>(t, g));
            }
            spectra.push(q);
        }
        let views: Vec<&[Spectrum]> = spectra.iter().map(Vec::as_slice).collect();
        correlate_spectra::<V>(
            p,
            self.pairs,
            &views,
            self.scales,
            self.per_pair,
            self.keep_tile,
        )
    }
}

/// Adds the computed rows of `tile` into `acc`.
#[inline(always)]
fn add_tile(acc: &mut Corr15, tile: &Corr15) {
    for (a, t) in acc.iter_mut().zip(tile.iter()) {
        for (x, y) in a.iter_mut().zip(t.iter()) {
            *x += y;
        }
    }
}

/// Pixel-domain rows of a spectrum, in the horizontal frame when `transposed`.
#[inline(always)]
fn tile_of<V: Simd8>(s: &Spectrum, transposed: bool, half_rows: usize) -> Corr15 {
    let mut tile = [[0.0f32; 15]; 15];
    if transposed {
        corr::tile_rows::<V, true>(s, half_rows, &mut tile);
    } else {
        corr::tile_rows::<V, false>(s, half_rows, &mut tile);
    }
    tile
}

/// Residual (peak x over the mean disparity scale) and strength (peak over `unit`) of a
/// direction's tile, after the window-overlap debias.
#[inline(always)]
fn direction_peak<V: Simd8>(p: &Prepared, tile: &Corr15, scale: f32, unit: f32) -> (f32, f32) {
    let cfg = &p.config;
    let peak = corr::find_peak_weighted_lanes::<V>(
        tile,
        &p.debias,
        cfg.search_x,
        cfg.search_y,
        cfg.peak_fit,
    );
    (peak.x / scale, peak.strength / unit)
}

/// [`correlate`] from the cameras' quadrant-form spectra (`spectra[camera][colour]`, each colour
/// scaled by [`Prepared::gains`]): per pair the weighted cross spectrum, phase normalisation,
/// horizontal and vertical sums; only the tile rows the peak search reads are evaluated unless
/// `keep_tile`.
#[inline(always)]
pub fn correlate_spectra<V: Simd8>(
    p: &Prepared,
    pairs: &[CameraPair],
    spectra: &[&[Spectrum]],
    scales: &[f32],
    per_pair: bool,
    keep_tile: bool,
) -> TileCorrelation {
    let cfg = &p.config;
    let half_rows = if keep_tile {
        8
    } else {
        cfg.search_y.min(6) + 2
    };
    let mut horizontal = Spectrum::default();
    let mut vertical = Spectrum::default();
    let (mut nh, mut nv) = (0usize, 0usize);
    let (mut scale_h, mut scale_v) = (0.0f32, 0.0f32);
    let (mut unit_h, mut unit_v) = (0.0f32, 0.0f32);
    let mut out = TileCorrelation::default();
    for (i, pair) in pairs.iter().enumerate() {
        let mut s = corr::cross_spectrum::<V>(spectra[pair.a], spectra[pair.b]);
        let (mean, coherent) = corr::phase_normalise::<V>(&mut s, cfg.fat_zero, &p.lowpass_2d);
        // Strength = coherence × contrast: the unit grows for tiles well above the noise floor.
        let contrast = mean / (mean + cfg.noise_floor);
        let unit = coherent.max(1e-20) / contrast.max(1e-6);
        if per_pair {
            let tile = tile_of::<V>(&s, pair.direction == PairDirection::Vertical, half_rows);
            let mut peak = corr::find_peak_weighted_lanes::<V>(
                &tile,
                &p.debias,
                cfg.search_x,
                cfg.search_y,
                cfg.peak_fit,
            );
            peak.x /= scales[i];
            peak.strength /= unit;
            out.pairs.push(peak);
        }
        match pair.direction {
            PairDirection::Horizontal => {
                corr::add_spectrum_lanes::<V>(&mut horizontal, &s);
                nh += 1;
                scale_h += scales[i];
                unit_h += unit;
            }
            PairDirection::Vertical => {
                corr::add_spectrum_lanes::<V>(&mut vertical, &s);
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
    (out.residual_h, out.strength_h) = if nh > 0 {
        let tile = tile_of::<V>(&horizontal, false, half_rows);
        add_tile(&mut combined, &tile);
        direction_peak::<V>(p, &tile, scale_h / nh as f32, unit_h)
    } else {
        (f32::NAN, 0.0)
    };
    (out.residual_v, out.strength_v) = if nv > 0 {
        let tile = tile_of::<V>(&vertical, true, half_rows);
        add_tile(&mut combined, &tile);
        direction_peak::<V>(p, &tile, scale_v / nv as f32, unit_v)
    } else {
        (f32::NAN, 0.0)
    };
    let n = nh + nv;
    if n > 0 {
        let peak = corr::find_peak_weighted_lanes::<V>(
            &combined,
            &p.debias,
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
