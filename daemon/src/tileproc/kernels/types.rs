//! The blocks the kernels exchange: an 8×8 block, the four real components of a 2-D MCLT, and
//! the quadrant form a correlation multiplies. Plain data, shared by [`super::mclt`],
//! [`super::corr`] and the kernel table, so that none of them imports another for a type.

use super::lanes::F8;

/// An 8×8 block, `[row][column]` (`[y][x]` in pixels, `[k_y][k_x]` in frequency), aligned for
/// 256-bit loads.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct Block8(pub [[f32; 8]; 8]);

impl Block8 {
    pub const ZERO: Block8 = Block8([[0.0; 8]; 8]);

    #[inline(always)]
    pub fn rows(&self) -> [F8; 8] {
        let b = &self.0;
        [
            F8(b[0]),
            F8(b[1]),
            F8(b[2]),
            F8(b[3]),
            F8(b[4]),
            F8(b[5]),
            F8(b[6]),
            F8(b[7]),
        ]
    }

    #[inline(always)]
    pub fn from_rows(r: [F8; 8]) -> Block8 {
        Block8([
            r[0].0, r[1].0, r[2].0, r[3].0, r[4].0, r[5].0, r[6].0, r[7].0,
        ])
    }

    /// Transposed copy.
    pub fn transposed(&self) -> Block8 {
        Block8::from_rows(F8::transpose(self.rows()))
    }
}

/// The four real 8×8 components of a 2-D MCLT, named `{horizontal}{vertical}` (C = cosine,
/// S = sine), each `[k_y][k_x]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Clt {
    pub cc: Block8,
    pub sc: Block8,
    pub cs: Block8,
    pub ss: Block8,
}

/// A spectrum in quadrant form: `Q₁ = (CC−SS) − j(SC+CS)`, `Q₂ = (CC+SS) − j(SC−CS)` as
/// (re, im) blocks, `[k_y][k_x]` — what the correlation multiplies and the phase rotator turns.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Spectrum {
    pub q1re: Block8,
    pub q1im: Block8,
    pub q2re: Block8,
    pub q2im: Block8,
}
