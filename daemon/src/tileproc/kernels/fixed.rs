//! Fixed-point (i32) 2-D DCT-IV/DST-IV — the armv7 NEON hot kernel.
//!
//! On armv7 LLVM does not vectorise f32 arithmetic (NEON's f32 is not IEEE-exact), but i32
//! multiply, add and shift vectorise to `vmul.i32`/`vadd.i32`/`vshr.s32` on `q` registers. The
//! same factorisation as [`super::dtt`] runs on [`Q8`] lanes with Q12 constants.
//!
//! Block floating point keeps precision and range: each block is scaled by a power of two so
//! that its largest input is below 2¹³. The orthonormal transform grows values by at most 4× per
//! pass, so pass-2 values stay below 2¹⁷ and a two-term Q12 product sum below 2³⁰ — no overflow.
//! Precision ≈ 2⁻¹³ of the block's peak (≈ 80 dB), far below sensor noise.

use super::dtt::{Block8, dtt_2d_q};
use super::lanes::Q8;

/// Peak input magnitude after block scaling (2¹³).
const PEAK: f32 = 8192.0;

/// In-place fixed-point 2-D transform of an i32 block (`h_sine`/`v_sine` select DST-IV).
#[inline(never)]
pub fn dtt_2d_fixed(block: &mut [[i32; 8]; 8], h_sine: bool, v_sine: bool) {
    let rows = [
        Q8(block[0]),
        Q8(block[1]),
        Q8(block[2]),
        Q8(block[3]),
        Q8(block[4]),
        Q8(block[5]),
        Q8(block[6]),
        Q8(block[7]),
    ];
    let out = dtt_2d_q(rows, h_sine, v_sine);
    for (dst, src) in block.iter_mut().zip(out.iter()) {
        *dst = src.0;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tileproc::kernels::dtt::dtt_2d_portable;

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
            dtt_2d_portable(&mut f, hs, vs);
            let mut q = b;
            dtt_2d_via_fixed(&mut q, hs, vs);
            let peak = f.0.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
            for (a, c) in f.0.iter().flatten().zip(q.0.iter().flatten()) {
                assert!((a - c).abs() < 1e-3 * peak, "{a} vs {c}");
            }
        }
    }
}
