//! 8-point DCT-IV / DST-IV by a fast factorisation, written once over any lane type ([`Lane`]).
//!
//! Definitions (orthonormal, so each transform is its own inverse):
//! `DCT-IV(x)_k = √(2/N) Σₙ xₙ cos(π/N (n+½)(k+½))`, `DST-IV(x)_k = √(2/N) Σₙ xₙ sin(π/N (n+½)(k+½))`.
//!
//! Factorisation: the N-point DCT-IV is an N/2-point complex DFT between two twiddle stages:
//! `uₙ = (x₂ₙ + i·x_{N−1−2n})·e^{−iπ(4n+1)/4N}`, `U = DFT₄(u)`, `Y_k = U_k·e^{−iπk/N}`, then
//! `X_{2k} = Re Y_k`, `X_{N−1−2k} = −Im Y_k` (the phase of term n in Y_k is π(4n+1)(4k+1)/4N,
//! which is exactly the DCT-IV argument for the even and reversed-odd indices). For N = 8: 7
//! non-trivial complex rotations and a 4-point DFT with no multiplications.
//!
//! DST-IV is DCT-IV of the reversed input with the odd outputs negated:
//! `DST-IV(x)_k = (−1)^k DCT-IV(x̃)_k`.
//!
//! 2-D: the vertical pass treats the 8 rows of a block as the 8 variables (each row a lane
//! vector), then the block is transposed and the pass repeated, then transposed back. The f32
//! 2-D transforms are [`super::simd8::Simd8::dtt_2d`] (per lane type); [`dtt_2d_q`] is the
//! eight-lane fixed-point form, the reference of [`super::fixed`].

use super::lanes::{Lane, Q8};

/// Pre-twiddles `½·e^{−iπ(4n+1)/32}` (the orthonormal scale √(2/8) = ½ is folded in).
const PRE: [(f64, f64); 4] = [
    (0.497_592_363_336_098_46, -0.049_008_570_164_780_3),
    (0.440_960_632_174_177_5, -0.235_698_368_412_998_82),
    (0.317_196_642_081_822_74, -0.386_505_226_681_368_5),
    (0.145_142_338_627_231_17, -0.478_470_167_866_104_47),
];
/// Post-twiddles `e^{−iπk/8}`, k = 1..3.
const POST: [(f64, f64); 3] = [
    (0.923_879_532_511_286_7, -0.382_683_432_365_089_8),
    (
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ),
    (0.382_683_432_365_089_84, -0.923_879_532_511_286_7),
];

/// Complex product `(re, im)·(cr + i·ci)`.
#[inline(always)]
fn cmul<V: Lane>(re: V, im: V, (cr, ci): (f64, f64)) -> (V, V) {
    (V::lin2(re, cr, im, -ci), V::lin2(re, ci, im, cr))
}

/// Orthonormal 8-point DCT-IV of eight lane vectors (one transform per lane).
#[inline(always)]
pub fn dct4_8<V: Lane>(x: [V; 8]) -> [V; 8] {
    let u0 = cmul(x[0], x[7], PRE[0]);
    let u1 = cmul(x[2], x[5], PRE[1]);
    let u2 = cmul(x[4], x[3], PRE[2]);
    let u3 = cmul(x[6], x[1], PRE[3]);
    let a = (u0.0 + u2.0, u0.1 + u2.1);
    let b = (u0.0 - u2.0, u0.1 - u2.1);
    let c = (u1.0 + u3.0, u1.1 + u3.1);
    let d = (u1.0 - u3.0, u1.1 - u3.1);
    let y0 = (a.0 + c.0, a.1 + c.1);
    let u2f = (a.0 - c.0, a.1 - c.1);
    // U1 = b − i·d, U3 = b + i·d.
    let u1f = (b.0 + d.1, b.1 - d.0);
    let u3f = (b.0 - d.1, b.1 + d.0);
    let y1 = cmul(u1f.0, u1f.1, POST[0]);
    let y2 = cmul(u2f.0, u2f.1, POST[1]);
    let y3 = cmul(u3f.0, u3f.1, POST[2]);
    [y0.0, -y3.1, y1.0, -y2.1, y2.0, -y1.1, y3.0, -y0.1]
}

/// Orthonormal 8-point DST-IV of eight lane vectors.
#[inline(always)]
pub fn dst4_8<V: Lane>(x: [V; 8]) -> [V; 8] {
    let y = dct4_8([x[7], x[6], x[5], x[4], x[3], x[2], x[1], x[0]]);
    [y[0], -y[1], y[2], -y[3], y[4], -y[5], y[6], -y[7]]
}

/// DCT-IV (`sine == false`) or DST-IV of eight lane vectors.
#[inline(always)]
pub fn dtt4_8<V: Lane>(x: [V; 8], sine: bool) -> [V; 8] {
    if sine { dst4_8(x) } else { dct4_8(x) }
}

/// Scalar 1-D DCT-IV of eight samples.
pub fn dct4(x: &[f32; 8]) -> [f32; 8] {
    dct4_8(*x)
}

/// Scalar 1-D DST-IV of eight samples.
pub fn dst4(x: &[f32; 8]) -> [f32; 8] {
    dst4_8(*x)
}

/// Fixed-point 2-D transform of i32 lanes (values at any scale; see [`super::fixed`]).
#[inline(always)]
pub fn dtt_2d_q(rows: [Q8; 8], h_sine: bool, v_sine: bool) -> [Q8; 8] {
    let v = dtt4_8(rows, v_sine);
    let mut t = [Q8::default(); 8];
    for (i, ti) in t.iter_mut().enumerate() {
        for (j, vj) in v.iter().enumerate() {
            ti.0[j] = vj.0[i];
        }
    }
    let h = dtt4_8(t, h_sine);
    let mut o = [Q8::default(); 8];
    for (i, oi) in o.iter_mut().enumerate() {
        for (j, hj) in h.iter().enumerate() {
            oi.0[j] = hj.0[i];
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dct4_ref(x: &[f64; 8]) -> [f64; 8] {
        let mut y = [0.0; 8];
        for (k, yk) in y.iter_mut().enumerate() {
            *yk = 0.5
                * (0..8)
                    .map(|n| {
                        x[n] * (std::f64::consts::PI / 8.0 * (n as f64 + 0.5) * (k as f64 + 0.5))
                            .cos()
                    })
                    .sum::<f64>();
        }
        y
    }

    #[test]
    fn fast_dct4_matches_definition_in_f64() {
        let x = [0.3, -1.2, 2.5, 0.7, -0.1, 1.9, -2.2, 0.05];
        let fast = dct4_8::<f64>(x);
        let slow = dct4_ref(&x);
        for k in 0..8 {
            assert!(
                (fast[k] - slow[k]).abs() < 1e-13,
                "{k}: {} vs {}",
                fast[k],
                slow[k]
            );
        }
    }
}
