//! Fixed-point (i32) 2-D DCT-IV/DST-IV — the armv7 NEON hot kernel.
//!
//! On armv7 LLVM does not vectorise f32 arithmetic (NEON's f32 is not IEEE-exact), but i32
//! multiply, add and shift vectorise to `vmul.i32`/`vmla.i32`/`vadd.i32`/`vshr.s32` on `q`
//! registers. The same factorisation as [`super::dtt`] runs on fixed-point lanes with Q12
//! constants ([`Q1`], lane for lane the arithmetic of [`super::lanes::Q8`]), so the result is
//! bit-exact with the portable [`super::dtt::dtt_2d_q`].
//!
//! How it vectorises: each 1-D pass is a loop over the eight columns whose body is the whole
//! scalar 8-point transform of one column. Every row is read and written at unit stride across
//! iterations, so LLVM's loop vectoriser runs four columns per `q` register (two vector
//! iterations per pass). The eight-lane formulation of [`super::dtt::dtt_2d_q`] (a chain of
//! small lane-wise maps) does not vectorise on armv7: SROA splits the lane arrays into scalars
//! before the SLP vectoriser sees them. The horizontal pass runs on the transposed block.
//!
//! Block floating point keeps precision and range: each block is scaled by a power of two so
//! that its largest input is below 2¹³. The orthonormal transform grows values by at most 4× per
//! pass, so pass-2 values stay below 2¹⁷ and a two-term Q12 product sum below 2³⁰ — no overflow.
//! Precision ≈ 2⁻¹³ of the block's peak (≈ 80 dB), far below sensor noise.
//!
//! [`F8Fixed`] is the lane type of the fixed-point kernel table: [`F8`] in every operation
//! except the 2-D transforms, which go through [`dtt_2d_via_fixed`]. It is the default table on
//! armv7 and can be forced anywhere (tests run the armv7 arithmetic natively).

use std::ops::{Add, Neg, Sub};

use super::dtt::dtt4_8;
use super::lanes::{F8, Lane, Q1};
use super::simd8::Simd8;
use super::types::Block8;

/// Peak input magnitude after block scaling (2¹³).
const PEAK: f32 = 8192.0;

/// An 8×8 fixed-point block, `[row][column]`.
type QBlock = [[i32; 8]; 8];

/// The 1-D transform (DST-IV if `SINE`) down every column, in place: rows are the eight
/// variables, columns the lanes. The column loop is the one LLVM vectorises.
#[inline(always)]
fn column_pass<const SINE: bool>(b: &mut QBlock) {
    for col in 0..8 {
        let x: [Q1; 8] = std::array::from_fn(|n| Q1(b[n][col]));
        let y = dtt4_8(x, SINE);
        for (row, v) in b.iter_mut().zip(y) {
            row[col] = v.0;
        }
    }
}

/// In-place transpose.
#[inline(always)]
fn transpose(b: &mut QBlock) {
    let t = *b;
    for (i, row) in b.iter_mut().enumerate() {
        *row = std::array::from_fn(|j| t[j][i]);
    }
}

/// The 2-D transform for one choice of kernels (`H`/`V`: DST-IV horizontally/vertically).
#[inline(always)]
fn dtt_2d_fixed_in<const H: bool, const V: bool>(b: &mut QBlock) {
    column_pass::<V>(b);
    transpose(b);
    column_pass::<H>(b);
    transpose(b);
}

/// In-place fixed-point 2-D transform of an i32 block (`h_sine`/`v_sine` select DST-IV).
/// Inputs below 2¹³ in magnitude cannot overflow (see the module docs).
#[inline(never)]
pub fn dtt_2d_fixed(block: &mut QBlock, h_sine: bool, v_sine: bool) {
    match (h_sine, v_sine) {
        (false, false) => dtt_2d_fixed_in::<false, false>(block),
        (true, false) => dtt_2d_fixed_in::<true, false>(block),
        (false, true) => dtt_2d_fixed_in::<false, true>(block),
        (true, true) => dtt_2d_fixed_in::<true, true>(block),
    }
}

/// f32 block → block-scaled i32, fixed-point transform, back to f32.
#[inline(never)]
pub fn dtt_2d_via_fixed(b: &mut Block8, h_sine: bool, v_sine: bool) {
    let peak = b.0.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    if peak == 0.0 || !peak.is_finite() {
        return;
    }
    // Power-of-two scale: exact in both directions.
    let exponent = (PEAK / peak).log2().floor() as i32;
    let scale = 2f32.powi(exponent);
    let mut q = [[0i32; 8]; 8];
    for (qr, br) in q.iter_mut().zip(b.0.iter()) {
        for (qv, bv) in qr.iter_mut().zip(br.iter()) {
            *qv = (bv * scale).round() as i32;
        }
    }
    dtt_2d_fixed(&mut q, h_sine, v_sine);
    let inv = 1.0 / scale;
    for (br, qr) in b.0.iter_mut().zip(q.iter()) {
        for (bv, qv) in br.iter_mut().zip(qr.iter()) {
            *bv = *qv as f32 * inv;
        }
    }
}

/// Eight f32 lanes whose 2-D transforms run in fixed point ([`dtt_2d_via_fixed`]); every other
/// operation is [`F8`]'s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(transparent)]
pub struct F8Fixed(pub F8);

impl Add for F8Fixed {
    type Output = F8Fixed;
    #[inline(always)]
    fn add(self, o: F8Fixed) -> F8Fixed {
        F8Fixed(self.0 + o.0)
    }
}

impl Sub for F8Fixed {
    type Output = F8Fixed;
    #[inline(always)]
    fn sub(self, o: F8Fixed) -> F8Fixed {
        F8Fixed(self.0 - o.0)
    }
}

impl Neg for F8Fixed {
    type Output = F8Fixed;
    #[inline(always)]
    fn neg(self) -> F8Fixed {
        F8Fixed(-self.0)
    }
}

impl Lane for F8Fixed {
    #[inline(always)]
    fn lin2(a: F8Fixed, ca: f64, b: F8Fixed, cb: f64) -> F8Fixed {
        F8Fixed(F8::lin2(a.0, ca, b.0, cb))
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> F8Fixed {
        F8Fixed(self.0.mulc(c))
    }
}

impl Simd8 for F8Fixed {
    #[inline(always)]
    fn splat(v: f32) -> F8Fixed {
        F8Fixed(F8::splat(v))
    }
    #[inline(always)]
    fn load(p: &[f32; 8]) -> F8Fixed {
        F8Fixed(<F8 as Simd8>::load(p))
    }
    #[inline(always)]
    fn store(self, p: &mut [f32; 8]) {
        self.0.store(p)
    }
    #[inline(always)]
    fn prod(a: F8Fixed, b: F8Fixed) -> F8Fixed {
        F8Fixed(F8::prod(a.0, b.0))
    }
    #[inline(always)]
    fn fma(a: F8Fixed, b: F8Fixed, c: F8Fixed) -> F8Fixed {
        F8Fixed(F8::fma(a.0, b.0, c.0))
    }
    #[inline(always)]
    fn fms(a: F8Fixed, b: F8Fixed, c: F8Fixed) -> F8Fixed {
        F8Fixed(F8::fms(a.0, b.0, c.0))
    }
    #[inline(always)]
    fn fnma(a: F8Fixed, b: F8Fixed, c: F8Fixed) -> F8Fixed {
        F8Fixed(F8::fnma(a.0, b.0, c.0))
    }
    #[inline(always)]
    fn quot(a: F8Fixed, b: F8Fixed) -> F8Fixed {
        F8Fixed(F8::quot(a.0, b.0))
    }
    #[inline(always)]
    fn sqrt(self) -> F8Fixed {
        F8Fixed(self.0.sqrt())
    }
    #[inline(always)]
    fn abs(self) -> F8Fixed {
        F8Fixed(self.0.abs())
    }
    #[inline(always)]
    fn rev(self) -> F8Fixed {
        F8Fixed(self.0.rev())
    }
    #[inline(always)]
    fn permute(self, idx: &[i32; 8]) -> F8Fixed {
        F8Fixed(self.0.permute(idx))
    }
    #[inline(always)]
    fn hsum(self) -> f32 {
        self.0.hsum()
    }
    #[inline(always)]
    fn max(self, other: F8Fixed) -> F8Fixed {
        F8Fixed(self.0.max(other.0))
    }
    #[inline(always)]
    fn hmax(self) -> f32 {
        self.0.hmax()
    }
    #[inline(always)]
    fn transpose8(r: [F8Fixed; 8]) -> [F8Fixed; 8] {
        let mut t = [F8Fixed::default(); 8];
        for (ti, v) in t.iter_mut().zip(F8::transpose(rows_of(r))) {
            *ti = F8Fixed(v);
        }
        t
    }
    #[inline(always)]
    fn dtt_2d(r: [F8Fixed; 8], h_sine: bool, v_sine: bool) -> [F8Fixed; 8] {
        let mut b = Block8::from_rows(rows_of(r));
        dtt_2d_via_fixed(&mut b, h_sine, v_sine);
        let mut out = [F8Fixed::default(); 8];
        for (o, v) in out.iter_mut().zip(b.rows()) {
            *o = F8Fixed(v);
        }
        out
    }
    #[inline(always)]
    fn dtt_2d_block(b: &mut Block8, h_sine: bool, v_sine: bool) {
        dtt_2d_via_fixed(b, h_sine, v_sine);
    }
}

/// The [`F8`] rows of eight [`F8Fixed`] rows.
#[inline(always)]
fn rows_of(r: [F8Fixed; 8]) -> [F8; 8] {
    let mut rows = [F8::default(); 8];
    for (row, v) in rows.iter_mut().zip(r) {
        *row = v.0;
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tileproc::kernels::dtt::dtt_2d_q;
    use crate::tileproc::kernels::lanes::Q8;

    /// The eight-lane reference ([`dtt_2d_q`] on [`Q8`]) of a block.
    fn reference(block: &QBlock, h_sine: bool, v_sine: bool) -> QBlock {
        let out = dtt_2d_q(block.map(Q8), h_sine, v_sine);
        out.map(|r| r.0)
    }

    #[test]
    fn vectorised_kernel_is_bit_exact_with_the_lane_reference() {
        // Deterministic pseudo-random blocks over the whole admissible input range (|x| < 2¹³),
        // plus the extremes: all +peak, all −peak, alternating signs.
        let mut state = 0x2545_f491_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 16383) as i32 - 8191
        };
        let mut blocks: Vec<QBlock> = (0..200)
            .map(|_| std::array::from_fn(|_| std::array::from_fn(|_| next())))
            .collect();
        blocks.push([[8191; 8]; 8]);
        blocks.push([[-8191; 8]; 8]);
        blocks.push(std::array::from_fn(|y| {
            std::array::from_fn(|x| if (x + y) % 2 == 0 { 8191 } else { -8191 })
        }));
        for block in &blocks {
            for (hs, vs) in [(false, false), (true, false), (false, true), (true, true)] {
                let mut got = *block;
                dtt_2d_fixed(&mut got, hs, vs);
                assert_eq!(got, reference(block, hs, vs), "h_sine {hs} v_sine {vs}");
            }
        }
    }

    #[test]
    fn fixed_point_matches_float_to_1e_minus_3_of_peak() {
        let mut b = Block8::ZERO;
        for y in 0..8 {
            for x in 0..8 {
                b.0[y][x] = ((x * 7 + y * 13) % 11) as f32 * 0.37 - 1.5;
            }
        }
        for (hs, vs) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut f = b;
            F8::dtt_2d_block(&mut f, hs, vs);
            let mut q = b;
            dtt_2d_via_fixed(&mut q, hs, vs);
            let peak = f.0.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
            for (a, c) in f.0.iter().flatten().zip(q.0.iter().flatten()) {
                assert!((a - c).abs() < 1e-3 * peak, "{a} vs {c}");
            }
        }
    }
}
