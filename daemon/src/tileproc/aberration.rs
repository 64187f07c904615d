//! Per-tile, per-colour aberration-correction kernels in the transform domain (identity when
//! none are loaded), and their file format.
//!
//! Each kernel is a [`Clt`] (the four 8×8 components CC, SC, CS, SS of the kernel's transform);
//! a transformed tile is multiplied by it as complex products per frequency quadrant
//! ([`mclt::apply_kernel`]), which is convolution by the kernel (see
//! [`mclt::symmetric_kernel`] for building one from a pixel-domain symmetric kernel).
//!
//! ## File format (little-endian), version 1
//! Header, 28 bytes: magic `b"CAMDKERN"`, u32 version = 1, u32 cameras, u32 tiles across,
//! u32 tiles down, u32 colours (1 or 3). Then `cameras × tiles_down × tiles_across × colours`
//! kernels in that order (camera slowest, colour fastest), each 256 f32: CC, SC, CS, SS, each
//! `[k_y][k_x]` row-major.

use std::path::Path;

use super::kernels::mclt;
use super::kernels::types::{Block8, Clt};

const MAGIC: &[u8; 8] = b"CAMDKERN";
const HEADER_BYTES: usize = 28;
const KERNEL_BYTES: usize = 256 * 4;

/// Errors reading or writing a kernel file.
#[derive(Debug, thiserror::Error)]
pub enum KernelError {
    #[error("cannot read or write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("not a kernel file (bad magic or header shorter than {HEADER_BYTES} bytes)")]
    BadHeader,
    #[error("unsupported kernel file version {0}")]
    UnsupportedVersion(u32),
    #[error("kernel file must have 1 or 3 colours, has {0}")]
    BadColours(u32),
    #[error("kernel file holds {got} bytes of kernels, {expected} expected for its header")]
    SizeMismatch { got: usize, expected: usize },
    #[error("kernel file has a non-finite coefficient in kernel {0}")]
    NotFinite(usize),
}

/// Kernels for every camera, tile and colour.
#[derive(Debug, Clone, PartialEq)]
pub struct AberrationKernels {
    pub cameras: usize,
    pub tiles_x: usize,
    pub tiles_y: usize,
    pub colours: usize,
    pub kernels: Vec<Clt>,
}

impl AberrationKernels {
    /// The same kernel everywhere.
    pub fn uniform(
        cameras: usize,
        tiles_x: usize,
        tiles_y: usize,
        colours: usize,
        kernel: Clt,
    ) -> Self {
        AberrationKernels {
            cameras,
            tiles_x,
            tiles_y,
            colours,
            kernels: vec![kernel; cameras * tiles_x * tiles_y * colours],
        }
    }

    /// The identity kernel (delta) in transform form.
    pub fn identity_kernel() -> Clt {
        let mut h = [[0.0f32; 8]; 8];
        h[0][0] = 1.0;
        mclt::symmetric_kernel(&h)
    }

    /// Kernel for a camera, tile and colour (the last colour for mono kernel sets); tiles
    /// outside the grid clamp to the edge.
    #[inline]
    pub fn get(&self, camera: usize, tx: usize, ty: usize, colour: usize) -> &Clt {
        let tx = tx.min(self.tiles_x.saturating_sub(1));
        let ty = ty.min(self.tiles_y.saturating_sub(1));
        let c = colour.min(self.colours.saturating_sub(1));
        &self.kernels[((camera * self.tiles_y + ty) * self.tiles_x + tx) * self.colours + c]
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_BYTES + self.kernels.len() * KERNEL_BYTES);
        out.extend_from_slice(MAGIC);
        for v in [
            1u32,
            self.cameras as u32,
            self.tiles_x as u32,
            self.tiles_y as u32,
            self.colours as u32,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for k in &self.kernels {
            for b in [&k.cc, &k.sc, &k.cs, &k.ss] {
                for v in b.0.iter().flatten() {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, KernelError> {
        if bytes.len() < HEADER_BYTES || &bytes[0..8] != MAGIC {
            return Err(KernelError::BadHeader);
        }
        let u = |i: usize| {
            u32::from_le_bytes([
                bytes[8 + 4 * i],
                bytes[9 + 4 * i],
                bytes[10 + 4 * i],
                bytes[11 + 4 * i],
            ])
        };
        if u(0) != 1 {
            return Err(KernelError::UnsupportedVersion(u(0)));
        }
        let (cameras, tiles_x, tiles_y, colours) =
            (u(1) as usize, u(2) as usize, u(3) as usize, u(4) as usize);
        if colours != 1 && colours != 3 {
            return Err(KernelError::BadColours(colours as u32));
        }
        let count = cameras
            .saturating_mul(tiles_x)
            .saturating_mul(tiles_y)
            .saturating_mul(colours);
        let expected = count.saturating_mul(KERNEL_BYTES);
        let body = &bytes[HEADER_BYTES..];
        if body.len() != expected {
            return Err(KernelError::SizeMismatch {
                got: body.len(),
                expected,
            });
        }
        let mut kernels = Vec::with_capacity(count);
        for (i, chunk) in body.chunks_exact(KERNEL_BYTES).enumerate() {
            let mut blocks = [Block8::ZERO; 4];
            for (j, v) in chunk.chunks_exact(4).enumerate() {
                let f = f32::from_le_bytes([v[0], v[1], v[2], v[3]]);
                if !f.is_finite() {
                    return Err(KernelError::NotFinite(i));
                }
                blocks[j / 64].0[(j % 64) / 8][j % 8] = f;
            }
            kernels.push(Clt {
                cc: blocks[0],
                sc: blocks[1],
                cs: blocks[2],
                ss: blocks[3],
            });
        }
        Ok(AberrationKernels {
            cameras,
            tiles_x,
            tiles_y,
            colours,
            kernels,
        })
    }

    pub fn load(path: &Path) -> Result<Self, KernelError> {
        let bytes = std::fs::read(path).map_err(|source| KernelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    pub fn save(&self, path: &Path) -> Result<(), KernelError> {
        std::fs::write(path, self.to_bytes()).map_err(|source| KernelError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}
