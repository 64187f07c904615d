//! In-memory source frames of the tile processor, in the layout the kernels read.
//!
//! A Bayer frame is split once into its four parity planes (quarter size), so that every colour
//! lattice of a 16×16 window is eight contiguous runs of eight samples — the lattice gather is
//! plain vector loads. Monochrome and RGB frames keep full-size planes. A frame may be a crop of
//! the sensor: `origin` is the sensor position of its top-left pixel (tile geometry is always in
//! sensor coordinates). Reads outside the frame clamp to the nearest edge pixel (of the same
//! colour for Bayer).

use super::BayerPattern;
use super::kernels::mclt::{Lattices, Tile16};
use super::kernels::types::Block8;

/// Errors building a frame.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ImageError {
    #[error("image of {width}×{height} needs {expected} samples, got {got}")]
    SizeMismatch {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("a Bayer image needs even width and height (got {width}×{height})")]
    OddBayerSize { width: u32, height: u32 },
    #[error("image is empty ({width}×{height})")]
    Empty { width: u32, height: u32 },
}

/// What the samples of a frame are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    /// Raw Bayer mosaic.
    Bayer(BayerPattern),
    /// One channel.
    Mono,
    /// Three channels (R, G, B planes).
    Rgb,
}

/// How far ahead along a row [`Plane::block8`] prefetches (samples). A tile moves 4 samples
/// along a lattice row, so this is the cache line the tiles 2–4 further on start to read.
const PREFETCH_AHEAD: usize = 16;

/// A read-prefetch hint; never faults, so `at` may be past the end of the plane.
#[inline(always)]
fn prefetch(at: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is only a hint: it reads nothing architecturally and cannot fault.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(at.cast())
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}

/// One plane of samples, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
    #[inline(always)]
    fn at_clamped(&self, x: i64, y: i64) -> f32 {
        let xc = x.clamp(0, self.width as i64 - 1) as usize;
        let yc = y.clamp(0, self.height as i64 - 1) as usize;
        self.data[yc * self.width + xc]
    }

    /// 8×8 block starting at `(x, y)` (clamped at the edges).
    #[inline(always)]
    pub fn block8(&self, x: i64, y: i64) -> Block8 {
        let mut b = Block8::ZERO;
        let inside = x >= 0 && y >= 0 && x + 8 <= self.width as i64 && y + 8 <= self.height as i64;
        if inside {
            for (r, row) in b.0.iter_mut().enumerate() {
                let start = (y as usize + r) * self.width + x as usize;
                row.copy_from_slice(&self.data[start..start + 8]);
                // Each of a tile's 128 rows is its own stream, more than the hardware prefetcher
                // follows: fetch what the next tiles of this row will read.
                prefetch(self.data.as_ptr().wrapping_add(start + PREFETCH_AHEAD));
            }
        } else {
            for (r, row) in b.0.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = self.at_clamped(x + c as i64, y + r as i64);
                }
            }
        }
        b
    }

    /// 16×16 tile starting at `(x, y)` (clamped at the edges).
    #[inline(always)]
    pub fn tile16(&self, x: i64, y: i64) -> Tile16 {
        let mut t = [[0.0f32; 16]; 16];
        let inside =
            x >= 0 && y >= 0 && x + 16 <= self.width as i64 && y + 16 <= self.height as i64;
        for (r, row) in t.iter_mut().enumerate() {
            if inside {
                let start = (y as usize + r) * self.width + x as usize;
                row.copy_from_slice(&self.data[start..start + 16]);
            } else {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = self.at_clamped(x + c as i64, y + r as i64);
                }
            }
        }
        t
    }
}

/// A source image of one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub kind: FrameKind,
    /// Sensor position of the frame's top-left pixel (crops); `(0, 0)` for a full sensor.
    pub origin: [i64; 2],
    /// Bayer: four planes indexed by absolute parity `2·(y&1) + (x&1)`; mono: one; RGB: three.
    pub planes: Vec<Plane>,
}

impl Frame {
    fn check(width: u32, height: u32, got: usize) -> Result<(), ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty { width, height });
        }
        let expected = width as usize * height as usize;
        if got != expected {
            return Err(ImageError::SizeMismatch {
                width,
                height,
                expected,
                got,
            });
        }
        Ok(())
    }

    /// A Bayer mosaic (`pattern` names the colours of the frame's top-left 2×2 cell).
    pub fn bayer(
        width: u32,
        height: u32,
        pattern: BayerPattern,
        data: &[f32],
    ) -> Result<Frame, ImageError> {
        Self::check(width, height, data.len())?;
        if width % 2 != 0 || height % 2 != 0 {
            return Err(ImageError::OddBayerSize { width, height });
        }
        let (w, h) = (width as usize, height as usize);
        let (pw, ph) = (w / 2, h / 2);
        let mut planes: Vec<Plane> = (0..4)
            .map(|_| Plane {
                width: pw,
                height: ph,
                data: Vec::with_capacity(pw * ph),
            })
            .collect();
        for y in 0..h {
            let row = &data[y * w..(y + 1) * w];
            for x in 0..w {
                planes[2 * (y & 1) + (x & 1)].data.push(row[x]);
            }
        }
        Ok(Frame {
            width,
            height,
            kind: FrameKind::Bayer(pattern),
            origin: [0, 0],
            planes,
        })
    }

    /// One channel.
    pub fn mono(width: u32, height: u32, data: Vec<f32>) -> Result<Frame, ImageError> {
        Self::check(width, height, data.len())?;
        Ok(Frame {
            width,
            height,
            kind: FrameKind::Mono,
            origin: [0, 0],
            planes: vec![Plane {
                width: width as usize,
                height: height as usize,
                data,
            }],
        })
    }

    /// Three channels.
    pub fn rgb(width: u32, height: u32, data: &[[f32; 3]]) -> Result<Frame, ImageError> {
        Self::check(width, height, data.len())?;
        let planes = (0..3)
            .map(|c| Plane {
                width: width as usize,
                height: height as usize,
                data: data.iter().map(|p| p[c]).collect(),
            })
            .collect();
        Ok(Frame {
            width,
            height,
            kind: FrameKind::Rgb,
            origin: [0, 0],
            planes,
        })
    }

    /// The same frame placed at a sensor position (for crops). For Bayer frames the pattern
    /// stays the colour of the frame's own top-left cell.
    pub fn with_origin(mut self, left: i64, top: i64) -> Frame {
        self.origin = [left, top];
        self
    }

    /// Bayer pattern as seen from sensor coordinates (the frame's pattern shifted by the origin).
    pub fn sensor_pattern(&self) -> Option<BayerPattern> {
        match self.kind {
            FrameKind::Bayer(p) => Some(p),
            _ => None,
        }
    }

    /// The four lattices of the 16×16 window whose top-left pixel is at frame position
    /// `(x0, y0)` (Bayer frames; see [`Lattices`]).
    #[inline(always)]
    pub fn lattices(&self, x0: i64, y0: i64) -> Lattices {
        let mut lat = [Block8::ZERO; 4];
        for py in 0..2i64 {
            for px in 0..2i64 {
                let (ay, ax) = ((y0 + py).rem_euclid(2), (x0 + px).rem_euclid(2));
                let plane = &self.planes[(2 * ay + ax) as usize];
                lat[(2 * py + px) as usize] =
                    plane.block8((x0 + px).div_euclid(2), (y0 + py).div_euclid(2));
            }
        }
        lat
    }

    /// The 16×16 window of a full plane whose top-left pixel is at frame position `(x0, y0)`.
    #[inline(always)]
    pub fn tile(&self, plane: usize, x0: i64, y0: i64) -> Tile16 {
        self.planes[plane].tile16(x0, y0)
    }
}
