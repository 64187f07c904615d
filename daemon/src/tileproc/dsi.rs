//! The disparity space image (DSI): per tile of the reference grid, the measured disparity
//! (target + residual) and its strength, plus the horizontal- and vertical-pair results; and its
//! files — PFM (Middlebury conventions) and a colour PNG preview.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

/// One tile's measurement. Disparities in pixels (rig baseline convention); strengths are
/// normalised phase-correlation maxima (≈1 for identical tiles, ≈0 for no match).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DsiEntry {
    pub disparity: f32,
    pub strength: f32,
    /// From the horizontal pairs only (NaN if the rig has none).
    pub disparity_h: f32,
    pub strength_h: f32,
    /// From the vertical pairs only, transposed into the horizontal frame (NaN if none).
    pub disparity_v: f32,
    pub strength_v: f32,
    /// The target disparity this entry was measured at.
    pub target: f32,
}

impl DsiEntry {
    pub const EMPTY: DsiEntry = DsiEntry {
        disparity: f32::NAN,
        strength: 0.0,
        disparity_h: f32::NAN,
        strength_h: 0.0,
        disparity_v: f32::NAN,
        strength_v: 0.0,
        target: f32::NAN,
    };
}

/// A DSI over a grid of tiles, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Dsi {
    pub tiles_x: usize,
    pub tiles_y: usize,
    pub entries: Vec<DsiEntry>,
}

/// DSI file errors.
#[derive(Debug, thiserror::Error)]
pub enum DsiError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {message}")]
    Encode { path: String, message: String },
    #[error("{path} is not a PFM file: {message}")]
    BadPfm { path: String, message: String },
}

impl Dsi {
    pub fn new(tiles_x: usize, tiles_y: usize) -> Dsi {
        Dsi {
            tiles_x,
            tiles_y,
            entries: vec![DsiEntry::EMPTY; tiles_x * tiles_y],
        }
    }

    pub fn at(&self, tx: usize, ty: usize) -> &DsiEntry {
        &self.entries[ty * self.tiles_x + tx]
    }

    pub fn at_mut(&mut self, tx: usize, ty: usize) -> &mut DsiEntry {
        &mut self.entries[ty * self.tiles_x + tx]
    }

    /// Disparities with tiles weaker than `min_strength` (or unmeasured) as +∞ (Middlebury's
    /// "unknown").
    pub fn disparity_map(&self, min_strength: f32) -> Vec<f32> {
        self.entries
            .iter()
            .map(|e| {
                if e.disparity.is_finite() && e.strength >= min_strength {
                    e.disparity
                } else {
                    f32::INFINITY
                }
            })
            .collect()
    }

    pub fn strength_map(&self) -> Vec<f32> {
        self.entries.iter().map(|e| e.strength).collect()
    }

    /// Writes a colour preview: disparity through a blue→red ramp over `[min, max]`, brightness
    /// by strength, black where unknown.
    pub fn write_preview(
        &self,
        path: &Path,
        min_strength: f32,
        range: [f32; 2],
    ) -> Result<(), DsiError> {
        let (w, h) = (self.tiles_x, self.tiles_y);
        let mut rgb = Vec::with_capacity(w * h * 3);
        let span = (range[1] - range[0]).max(1e-6);
        for e in &self.entries {
            if !(e.disparity.is_finite() && e.strength >= min_strength) {
                rgb.extend_from_slice(&[0, 0, 0]);
                continue;
            }
            let t = ((e.disparity - range[0]) / span).clamp(0.0, 1.0);
            let bright = (0.35 + 0.65 * e.strength.clamp(0.0, 1.0)).min(1.0);
            let (r, g, b) = ramp(t);
            rgb.extend_from_slice(&[
                (r * bright * 255.0) as u8,
                (g * bright * 255.0) as u8,
                (b * bright * 255.0) as u8,
            ]);
        }
        write_png_rgb8(path, w as u32, h as u32, &rgb)
    }
}

/// Blue → cyan → green → yellow → red.
fn ramp(t: f32) -> (f32, f32, f32) {
    let s = 4.0 * t;
    match s as u32 {
        0 => (0.0, s, 1.0),
        1 => (0.0, 1.0, 2.0 - s),
        2 => (s - 2.0, 1.0, 0.0),
        _ => (1.0, (4.0 - s).max(0.0), 0.0),
    }
}

/// Writes an 8-bit RGB PNG.
pub fn write_png_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), DsiError> {
    let io = |source| DsiError::Io {
        path: path.display().to_string(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let enc = |e: png::EncodingError| DsiError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut writer = encoder.write_header().map_err(enc)?;
    writer.write_image_data(rgb).map_err(enc)?;
    writer.finish().map_err(enc)
}

/// Writes a one-channel PFM (Middlebury conventions: `Pf`, scale −1 = little-endian, rows from
/// bottom to top, +∞ = unknown).
pub fn write_pfm(path: &Path, width: usize, height: usize, values: &[f32]) -> Result<(), DsiError> {
    let io = |source| DsiError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut out = Vec::with_capacity(32 + 4 * values.len());
    write!(out, "Pf\n{width} {height}\n-1\n").map_err(io)?;
    for y in (0..height).rev() {
        for v in &values[y * width..(y + 1) * width] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, out).map_err(io)
}

/// Reads a one-channel PFM written by [`write_pfm`] (or any little/big-endian `Pf`): returns
/// width, height and rows top to bottom.
pub fn read_pfm(path: &Path) -> Result<(usize, usize, Vec<f32>), DsiError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| DsiError::Io {
        path: name.clone(),
        source,
    })?;
    let bad = |message: &str| DsiError::BadPfm {
        path: name.clone(),
        message: message.to_string(),
    };
    // Three whitespace-terminated header tokens.
    let mut tokens = Vec::new();
    let mut pos = 0;
    while tokens.len() < 4 && pos < bytes.len() {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).to_string());
    }
    pos += 1;
    if tokens.len() < 4 || tokens[0] != "Pf" {
        return Err(bad("expected a 'Pf' header"));
    }
    let w: usize = tokens[1].parse().map_err(|_| bad("bad width"))?;
    let h: usize = tokens[2].parse().map_err(|_| bad("bad height"))?;
    let scale: f32 = tokens[3].parse().map_err(|_| bad("bad scale"))?;
    let data = bytes.get(pos..).ok_or_else(|| bad("no data"))?;
    if data.len() < 4 * w * h {
        return Err(bad("truncated data"));
    }
    let mut values = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let o = 4 * ((h - 1 - y) * w + x);
            let b = [data[o], data[o + 1], data[o + 2], data[o + 3]];
            values[y * w + x] = if scale < 0.0 {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok((w, h, values))
}
