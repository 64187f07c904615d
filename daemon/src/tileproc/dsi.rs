//! The disparity space image (DSI): per tile of the reference grid, the measured disparity
//! (target + residual) and its strength, plus the horizontal- and vertical-pair results; its
//! layers, and its files (encoded by [`crate::formats`]) — PFM (Middlebury conventions) and a
//! colour PNG preview.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::formats::png::{self, Pixels};
use crate::formats::{FloatImage, colour, pfm};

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

/// Names of the DSI's layers ([`Dsi::layers`]), in the order of the binary format (docs/dsi.md).
pub const LAYER_NAMES: [&str; 7] = [
    "disparity",
    "strength",
    "disparity_h",
    "strength_h",
    "disparity_v",
    "strength_v",
    "target",
];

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

    /// Each field of the entries as a tiles_x × tiles_y layer, in [`LAYER_NAMES`] order.
    pub fn layers(&self) -> Vec<Vec<f32>> {
        let fields: [fn(&DsiEntry) -> f32; 7] = [
            |e| e.disparity,
            |e| e.strength,
            |e| e.disparity_h,
            |e| e.strength_h,
            |e| e.disparity_v,
            |e| e.strength_v,
            |e| e.target,
        ];
        fields
            .iter()
            .map(|field| self.entries.iter().map(field).collect())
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
            let bright = (0.35 + 0.65 * e.strength.clamp(0.0, 1.0)).min(1.0);
            let [r, g, b] = colour::ramp((e.disparity - range[0]) / span);
            rgb.extend_from_slice(&[
                (r * bright * 255.0) as u8,
                (g * bright * 255.0) as u8,
                (b * bright * 255.0) as u8,
            ]);
        }
        let name = || path.display().to_string();
        let io = |source| DsiError::Io {
            path: name(),
            source,
        };
        let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        png::write(&mut out, w as u32, h as u32, Pixels::Rgb8, &rgb).map_err(|e| {
            DsiError::Encode {
                path: name(),
                message: e.to_string(),
            }
        })?;
        out.flush().map_err(io)
    }
}

/// Writes a one-channel PFM ([`pfm`]: Middlebury conventions, +∞ = unknown).
pub fn write_pfm(path: &Path, width: usize, height: usize, values: &[f32]) -> Result<(), DsiError> {
    let name = || path.display().to_string();
    let image = FloatImage::new(width, height, values).map_err(|e| DsiError::Encode {
        path: name(),
        message: e.to_string(),
    })?;
    std::fs::write(path, pfm::encode(&image)).map_err(|source| DsiError::Io {
        path: name(),
        source,
    })
}

/// Reads a one-channel PFM written by [`write_pfm`] (or any little/big-endian `Pf`): returns
/// width, height and rows top to bottom.
pub fn read_pfm(path: &Path) -> Result<(usize, usize, Vec<f32>), DsiError> {
    let name = || path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| DsiError::Io {
        path: name(),
        source,
    })?;
    pfm::decode(&bytes).map_err(|e| DsiError::BadPfm {
        path: name(),
        message: e.to_string(),
    })
}
