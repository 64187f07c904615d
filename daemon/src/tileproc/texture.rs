//! Textures: per tile, the colour components of all cameras (already shifted to the target
//! disparity by the phase rotator) are averaged in the transform domain and brought back to a
//! 16×16 RGBA tile; alpha masks the pixels where the cameras disagree (the way to recover
//! single-pixel lateral resolution after matching whole tiles). A full image is their
//! overlap-add on the reference grid.
//!
//! Bayer colours are demosaiced linearly: a Gaussian low-pass in the transform domain removes
//! the lattice aliases, and R, B are scaled by 4 and G by 2 for their share of the samples.
//! Tiles are stored windowed (`w(x)·w(y)` applied twice, as the inverse transform leaves them),
//! so overlap-add is a plain sum.

use super::image::FrameKind;
use super::kernels::mclt::sine_window;
use super::kernels::table::Kernels;
use super::kernels::types::Clt;

/// A 16×16 RGBA tile, `[y][x][channel]`, windowed for overlap-add.
#[derive(Debug, Clone, PartialEq)]
pub struct TextureTile {
    pub rgba: [[[f32; 4]; 16]; 16],
}

/// Texture settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TextureConfig {
    /// Demosaic low-pass σ (px) for Bayer frames.
    pub bayer_lowpass_sigma: f32,
    /// Camera disagreement (RMS, in luminance units) at which alpha falls to e^{-1}.
    pub mismatch_sigma: f32,
}

impl Default for TextureConfig {
    fn default() -> Self {
        TextureConfig {
            bayer_lowpass_sigma: 0.9,
            mismatch_sigma: 0.05,
        }
    }
}

fn lowpassed(c: &Clt, lpf: &[f32; 8]) -> Clt {
    let mut o = *c;
    for b in [&mut o.cc, &mut o.sc, &mut o.cs, &mut o.ss] {
        for ky in 0..8 {
            for kx in 0..8 {
                b.0[ky][kx] *= lpf[kx] * lpf[ky];
            }
        }
    }
    o
}

fn add_scaled(acc: &mut Clt, c: &Clt, s: f32) {
    for (a, b) in [
        (&mut acc.cc, &c.cc),
        (&mut acc.sc, &c.sc),
        (&mut acc.cs, &c.cs),
        (&mut acc.ss, &c.ss),
    ] {
        for (x, y) in a.0.iter_mut().flatten().zip(b.0.iter().flatten()) {
            *x += s * y;
        }
    }
}

/// The combined texture tile of one task. `clts[camera]` are the camera's colour components
/// with `means[camera]` (per colour) removed before the transform; they are added back here.
/// The inverse transforms run on `kernels`.
pub fn texture_tile(
    kernels: &Kernels,
    config: &TextureConfig,
    kind: FrameKind,
    clts: &[&[Clt]],
    means: &[[f32; 3]],
) -> TextureTile {
    let cameras = clts.len().max(1);
    let colours = clts.first().map_or(0, |c| c.len());
    let (lpf, scale): ([f32; 8], [f32; 3]) = match kind {
        FrameKind::Bayer(_) => (
            super::kernels::corr::lowpass(config.bayer_lowpass_sigma),
            [4.0, 2.0, 4.0],
        ),
        _ => ([1.0; 8], [1.0; 3]),
    };
    let luma = [0.299f32, 0.587, 0.114];
    let mut rgba = [[[0.0f32; 4]; 16]; 16];
    // Per-camera luminance components, and the average per colour.
    let mut lum: Vec<Clt> = vec![Clt::default(); cameras];
    for c in 0..colours {
        let mut avg = Clt::default();
        for (cam, comps) in clts.iter().enumerate() {
            let filtered = lowpassed(&comps[c], &lpf);
            add_scaled(&mut avg, &filtered, scale[c.min(2)] / cameras as f32);
            let w = if colours == 1 {
                1.0
            } else {
                luma[c] * scale[c]
            };
            add_scaled(&mut lum[cam], &filtered, w);
        }
        let px = kernels.imclt(&avg);
        // The mean comes back as a constant times the doubled window (what the inverse of a
        // constant tile is); R and B lattices' means are their colour's level already.
        let mean = means.iter().take(cameras).map(|m| m[c]).sum::<f32>() / cameras as f32;
        let w = sine_window(0.0);
        for y in 0..16 {
            for x in 0..16 {
                let v = px[y][x] + mean * (w[x] * w[y]).powi(2);
                if colours == 1 {
                    rgba[y][x][0] = v;
                    rgba[y][x][1] = v;
                    rgba[y][x][2] = v;
                } else {
                    rgba[y][x][c] = v;
                }
            }
        }
    }
    // Alpha from the cameras' disagreement, on un-windowed values.
    let per_camera: Vec<_> = lum.iter().map(|c| kernels.imclt(c)).collect();
    let w = sine_window(0.0);
    for y in 0..16 {
        for x in 0..16 {
            let ww = (w[x] * w[y]).powi(2).max(1e-6);
            let vals: Vec<f32> = per_camera.iter().map(|t| t[y][x] / ww).collect();
            let mean = vals.iter().sum::<f32>() / vals.len() as f32;
            let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / vals.len() as f32;
            let alpha = (-var / config.mismatch_sigma.powi(2)).exp();
            rgba[y][x][3] = alpha * ww;
        }
    }
    TextureTile { rgba }
}

/// An RGBA image (linear, un-premultiplied alpha), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbaImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[f32; 4]>,
}

impl RgbaImage {
    /// The pixels as 16-bit linear values (65535 = 1.0, clamped): what the tile processor's
    /// texture memory holds.
    pub fn quantised(&self) -> Vec<[u16; 4]> {
        self.data
            .iter()
            .map(|p| p.map(|c| (c.clamp(0.0, 1.0) * 65535.0).round() as u16))
            .collect()
    }
}

/// Overlap-add of texture tiles on the reference grid (tile `(tx, ty)` covers pixels
/// `[8tx − 4, 8tx + 12)`). Pixels covered by fewer than the usual two tiles per axis (the
/// image border) come out darker, as with any lapped transform.
pub fn overlap_add(
    width: usize,
    height: usize,
    tiles: &[(usize, usize, &TextureTile)],
) -> RgbaImage {
    let mut data = vec![[0.0f32; 4]; width * height];
    for (tx, ty, tile) in tiles {
        let (x0, y0) = (8 * *tx as i64 - 4, 8 * *ty as i64 - 4);
        for y in 0..16 {
            let py = y0 + y as i64;
            if py < 0 || py >= height as i64 {
                continue;
            }
            for x in 0..16 {
                let px = x0 + x as i64;
                if px < 0 || px >= width as i64 {
                    continue;
                }
                let d = &mut data[py as usize * width + px as usize];
                for c in 0..4 {
                    d[c] += tile.rgba[y][x][c];
                }
            }
        }
    }
    RgbaImage {
        width,
        height,
        data,
    }
}
