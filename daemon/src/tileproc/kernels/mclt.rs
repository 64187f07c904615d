//! The 16×16 → 4 × 8×8 modulated complex lapped transform (MCLT, "CLT" in Elphel's terms), its
//! phase rotator, the Bayer variant that needs four 2-D DCT-IVs for three colours, and the
//! inverse with overlap-add.
//!
//! 1-D, N = 8, n₀ = 4.5, ωₖ = (k+½)π/N, sine window w(n) = sin(π(n+½)/2N) (Princen-Bradley):
//! `C(k) = √(2/N) Σₙ x(n)w(n) cos(ωₖ(n+n₀))`, `S(k) = √(2/N) Σₙ x(n)w(n) sin(ωₖ(n+n₀))`.
//! With the 16 samples split in quarters (a, b, c, d): `C = DCT-IV(−c̃−d, a−b̃)` and
//! `S = DST-IV(c̃−d, a+b̃)` (tilde = reversal). 2-D components are named
//! `{horizontal}{vertical}`: CC, SC (horizontal sine), CS, SS; blocks are `[k_y][k_x]`.
//!
//! **Fractional shifts.** A tile whose true centre is `frac` (|frac| ≤ ½, per axis) right of /
//! below the centre of the integer window is transformed with the analysis window moved by
//! `frac` (samples weighted by `w(n − frac)`), then the phase rotator moves the windowed
//! content by `−frac`: for a shift δ (x′(n) = x(n − δ)) and φ = ωₖδ,
//! `C′ = C cos φ − S sin φ`, `S′ = C sin φ + S cos φ` per axis.
//!
//! **Bayer.** A colour lattice of window parity (p_y, p_x) has one sample per fold position, so
//! its sine folds are its cosine fold with alternating signs, and with `DST-IV(y)_k =
//! DCT-IV(y·(−1)ⁿ)_{N−1−k}`: `SC = (−1)^{p_x} flipH(CC)`, `CS = (−1)^{p_y} flipV(CC)`,
//! `SS = (−1)^{p_x+p_y} flipHV(CC)`. Red and blue need one 2-D DCT-IV each. Green (two
//! lattices G₁, G₂ of opposite parities) needs `X₊ = DCT(F₁+F₂)` and `X₋ = DCT(F₁−F₂)`:
//! `CC = X₊`, `SC = (−1)^{p_x} flipH(X₋)`, `CS = (−1)^{p_y} flipV(X₋)`, `SS = (−1)^{p_x+p_y} flipHV(X₊)`
//! with G₁'s parities — four 2-D DCT-IVs per tile for three colours.
//!
//! **Inverse.** Each component reconstructs the tile on its own after overlap-add (TDAC), so the
//! inverse averages the four: `x̂ = ¼ w⊗w · Σ unfold(DTT(component))`, windowed for overlap-add.

use super::dtt::{Block8, Simd, dtt_2d, dtt_2d_in, simd};
use super::lanes::F8;

/// A 16×16 pixel tile, `[row][column]`.
pub type Tile16 = [[f32; 16]; 16];

/// The four real 8×8 components of a 2-D MCLT.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Clt {
    pub cc: Block8,
    pub sc: Block8,
    pub cs: Block8,
    pub ss: Block8,
}

/// sin(π(n+½)/16), n = 0..15.
const SIN_TABLE: [f32; 16] = {
    let mut t = [0.0f32; 16];
    // Filled from the exact values (const fn has no sin): see `sine_window` test.
    t[0] = 0.098_017_14;
    t[1] = 0.290_284_7;
    t[2] = 0.471_396_74;
    t[3] = 0.634_393_3;
    t[4] = 0.773_010_43;
    t[5] = 0.881_921_3;
    t[6] = 0.956_940_35;
    t[7] = 0.995_184_7;
    t[8] = 0.995_184_7;
    t[9] = 0.956_940_35;
    t[10] = 0.881_921_3;
    t[11] = 0.773_010_43;
    t[12] = 0.634_393_3;
    t[13] = 0.471_396_74;
    t[14] = 0.290_284_7;
    t[15] = 0.098_017_14;
    t
};

/// cos(π(n+½)/16), n = 0..15.
const COS_TABLE: [f32; 16] = {
    let mut t = [0.0f32; 16];
    let mut i = 0;
    while i < 16 {
        // cos(π(n+½)/16) = sin(π(n+½)/16 + π/2) = sin(π(n+8+½)/16) → mirror of the sine table.
        t[i] = if i < 8 {
            SIN_TABLE[7 - i]
        } else {
            -SIN_TABLE[23 - i]
        };
        i += 1;
    }
    t
};

/// (sin θ, cos θ) for |θ| ≤ π/32 by Taylor series (error < 1e-10).
#[inline(always)]
fn small_sin_cos(theta: f32) -> (f32, f32) {
    let t2 = theta * theta;
    let s = theta * (1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0)));
    let c = 1.0 - t2 / 2.0 * (1.0 - t2 / 12.0 * (1.0 - t2 / 30.0));
    (s, c)
}

/// The analysis window moved by `frac` samples: `w(n − frac) = sin(π(n + ½ − frac)/16)`.
#[inline(always)]
pub fn sine_window(frac: f32) -> [f32; 16] {
    let (s, c) = small_sin_cos(std::f32::consts::PI * frac.clamp(-0.5, 0.5) / 16.0);
    let mut w = [0.0; 16];
    for n in 0..16 {
        w[n] = SIN_TABLE[n] * c - COS_TABLE[n] * s;
    }
    w
}

/// `(cos φₖ, sin φₖ)` with φₖ = ωₖ·δ, k = 0..7, by angle recurrence (φₖ = (2k+1)·πδ/16).
#[inline(always)]
pub fn rotator(delta: f32) -> (F8, F8) {
    let (s1, c1) = small_sin_cos(std::f32::consts::PI * delta.clamp(-1.0, 1.0) / 16.0);
    let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
    let (mut c, mut s) = (c1, s1);
    let mut cos = [0.0; 8];
    let mut sin = [0.0; 8];
    for k in 0..8 {
        cos[k] = c;
        sin[k] = s;
        let nc = c * c2 - s * s2;
        s = s * c2 + c * s2;
        c = nc;
    }
    (F8(cos), F8(sin))
}

/// Fold of 16 windowed samples to the 8 DCT-IV (`sine == false`) or DST-IV inputs.
#[inline(always)]
pub fn fold16(x: &[f32; 16], sine: bool) -> [f32; 8] {
    let mut f = [0.0; 8];
    let s = if sine { 1.0 } else { -1.0 };
    for j in 0..4 {
        f[j] = s * x[11 - j] - x[12 + j];
        f[4 + j] = x[j] + s * x[7 - j];
    }
    f
}

/// Transpose of [`fold16`]: spreads 8 inverse-transformed samples back over 16.
#[inline(always)]
pub fn unfold16(f: &[f32; 8], sine: bool) -> [f32; 16] {
    let mut x = [0.0; 16];
    let s = if sine { 1.0 } else { -1.0 };
    for j in 0..4 {
        x[11 - j] = s * f[j];
        x[12 + j] = -f[j];
        x[j] = f[4 + j];
        x[7 - j] = s * f[4 + j];
    }
    x
}

/// Fold of a windowed 16×16 tile for one of the four components.
#[inline(always)]
fn fold_tile(t: &Tile16, h_sine: bool, v_sine: bool) -> Block8 {
    // Vertical fold on rows (vectors of 16), then the horizontal fold of each of the 8 rows.
    let s = if v_sine { 1.0 } else { -1.0 };
    let mut rows = [[0.0f32; 16]; 8];
    for j in 0..4 {
        for x in 0..16 {
            rows[j][x] = s * t[11 - j][x] - t[12 + j][x];
            rows[4 + j][x] = t[j][x] + s * t[7 - j][x];
        }
    }
    let mut b = Block8::ZERO;
    for (dst, src) in b.0.iter_mut().zip(&rows) {
        *dst = fold16(src, h_sine);
    }
    b
}

#[inline(always)]
fn flip_h(b: &Block8) -> Block8 {
    let mut o = *b;
    for row in o.0.iter_mut() {
        row.reverse();
    }
    o
}

#[inline(always)]
fn flip_v(b: &Block8) -> Block8 {
    let mut o = *b;
    o.0.reverse();
    o
}

#[inline(always)]
fn scaled(b: &Block8, s: f32) -> Block8 {
    let mut o = *b;
    for row in o.0.iter_mut() {
        for v in row.iter_mut() {
            *v *= s;
        }
    }
    o
}

/// Phase rotation of all four components: content moved by `shift = [δx, δy]` pixels.
#[inline(always)]
pub fn rotate_body(clt: &mut Clt, shift: [f32; 2]) {
    let (ch, sh) = rotator(shift[0]);
    let (cv, sv) = rotator(shift[1]);
    for ky in 0..8 {
        let (c, s) = (cv.0[ky], sv.0[ky]);
        let cc = F8(clt.cc.0[ky]);
        let sc = F8(clt.sc.0[ky]);
        let cs = F8(clt.cs.0[ky]);
        let ss = F8(clt.ss.0[ky]);
        // Horizontal: (CC, SC) and (CS, SS) as (C, S) pairs.
        let cc1 = cc * ch - sc * sh;
        let sc1 = cc * sh + sc * ch;
        let cs1 = cs * ch - ss * sh;
        let ss1 = cs * sh + ss * ch;
        // Vertical: (CC, CS) and (SC, SS).
        clt.cc.0[ky] = (cc1.scale(c) - cs1.scale(s)).0;
        clt.cs.0[ky] = (cc1.scale(s) + cs1.scale(c)).0;
        clt.sc.0[ky] = (sc1.scale(c) - ss1.scale(s)).0;
        clt.ss.0[ky] = (sc1.scale(s) + ss1.scale(c)).0;
    }
}

/// Phase rotator: moves the content of a transformed tile by `shift` pixels (x, y).
pub fn rotate(clt: &mut Clt, shift: [f32; 2]) {
    rotate_body(clt, shift)
}

#[inline(always)]
fn windowed(tile: &Tile16, wx: &[f32; 16], wy: &[f32; 16]) -> Tile16 {
    let mut t = [[0.0f32; 16]; 16];
    for y in 0..16 {
        for x in 0..16 {
            t[y][x] = tile[y][x] * wx[x] * wy[y];
        }
    }
    t
}

#[inline(always)]
fn mclt_mono_body<const AVX: bool>(tile: &Tile16, frac: [f32; 2]) -> Clt {
    let t = windowed(tile, &sine_window(frac[0]), &sine_window(frac[1]));
    let mut clt = Clt {
        cc: fold_tile(&t, false, false),
        sc: fold_tile(&t, true, false),
        cs: fold_tile(&t, false, true),
        ss: fold_tile(&t, true, true),
    };
    for (b, hs, vs) in [
        (&mut clt.cc, false, false),
        (&mut clt.sc, true, false),
        (&mut clt.cs, false, true),
        (&mut clt.ss, true, true),
    ] {
        dtt_block::<AVX>(b, hs, vs);
    }
    rotate_body(&mut clt, [-frac[0], -frac[1]]);
    clt
}

/// MCLT of a full (monochrome) 16×16 tile whose true centre is `frac` from the window centre.
pub fn mclt_mono(tile: &Tile16, frac: [f32; 2]) -> Clt {
    #[cfg(target_arch = "x86_64")]
    if simd() == Simd::Avx2Fma {
        // SAFETY: AVX2 and FMA were detected at run time.
        return unsafe { mclt_mono_avx2(tile, frac) };
    }
    mclt_mono_body::<false>(tile, frac)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn mclt_mono_avx2(tile: &Tile16, frac: [f32; 2]) -> Clt {
    mclt_mono_body::<true>(tile, frac)
}

/// The colour of a Bayer lattice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum BayerPattern {
    /// Top-left 2×2 cell is R G / G B.
    Rggb,
    Grbg,
    Gbrg,
    Bggr,
}

impl BayerPattern {
    /// Colour index (0 R, 1 G, 2 B) of absolute pixel `(x, y)`.
    #[inline]
    pub fn colour_at(self, x: usize, y: usize) -> usize {
        self.colour_of_parity(y & 1, x & 1)
    }

    /// Colour index of pixels with row parity `py` and column parity `px`.
    #[inline]
    pub fn colour_of_parity(self, py: usize, px: usize) -> usize {
        let cell = match self {
            BayerPattern::Rggb => [[0, 1], [1, 2]],
            BayerPattern::Grbg => [[1, 0], [2, 1]],
            BayerPattern::Gbrg => [[1, 2], [0, 1]],
            BayerPattern::Bggr => [[2, 1], [1, 0]],
        };
        cell[py & 1][px & 1]
    }

    pub fn parse(s: &str) -> Option<BayerPattern> {
        match s.to_ascii_lowercase().as_str() {
            "rggb" => Some(BayerPattern::Rggb),
            "grbg" => Some(BayerPattern::Grbg),
            "gbrg" => Some(BayerPattern::Gbrg),
            "bggr" => Some(BayerPattern::Bggr),
            _ => None,
        }
    }
}

/// Source index (within its lattice, 0..8) and fold sign for fold position m of an axis whose
/// lattice has parity `p`.
#[inline(always)]
const fn lattice_fold_source(m: usize, p: usize, sine: bool) -> (usize, f32) {
    // Positions m < 4 take samples 11−m (sign + for sine, − for cosine) or 12+m (sign −);
    // positions m ≥ 4 take m−4 (sign +) or 11−m (sign + for sine, − for cosine).
    let s = if sine { 1.0 } else { -1.0 };
    if m < 4 {
        if m % 2 == p {
            ((12 + m - p) / 2, -1.0)
        } else {
            ((11 - m - p) / 2, s)
        }
    } else if m % 2 == p {
        ((m - 4 - p) / 2, 1.0)
    } else {
        ((11 - m - p) / 2, s)
    }
}

const fn lattice_index_table(p: usize) -> [usize; 8] {
    let mut t = [0; 8];
    let mut m = 0;
    while m < 8 {
        t[m] = lattice_fold_source(m, p, false).0;
        m += 1;
    }
    t
}

const LATTICE_INDEX: [[usize; 8]; 2] = [lattice_index_table(0), lattice_index_table(1)];

/// Signed window values for the cosine fold of a lattice of parity `p` along one axis.
#[inline(always)]
fn lattice_fold_weights(window: &[f32; 16], p: usize) -> F8 {
    let mut w = [0.0; 8];
    for (m, wm) in w.iter_mut().enumerate() {
        let (src, sign) = lattice_fold_source(m, p, false);
        *wm = sign * window[2 * src + p];
    }
    F8(w)
}

/// The four lattices of a 16×16 Bayer window: `lattice[2·p_y + p_x][r][c]` is the window pixel
/// at row `p_y + 2r`, column `p_x + 2c` (parities relative to the window's top-left pixel).
pub type Lattices = [Block8; 4];

/// Cosine-folded, windowed input of one lattice.
#[inline(always)]
fn fold_lattice(g: &Block8, py: usize, px: usize, wx: &[f32; 16], wy: &[f32; 16]) -> [F8; 8] {
    let wh = lattice_fold_weights(wx, px);
    let wv = lattice_fold_weights(wy, py);
    let ci = &LATTICE_INDEX[px];
    let ri = &LATTICE_INDEX[py];
    let mut out = [F8::default(); 8];
    for j in 0..8 {
        let src = &g.0[ri[j]];
        let row = F8([
            src[ci[0]], src[ci[1]], src[ci[2]], src[ci[3]], src[ci[4]], src[ci[5]], src[ci[6]],
            src[ci[7]],
        ]);
        out[j] = (row * wh).scale(wv.0[j]);
    }
    out
}

/// 2-D DCT-IV of lane rows (AVX registers inside AVX2 bodies; armv7: the fixed-point NEON
/// kernel).
#[inline(always)]
fn dct_2d_rows<const AVX: bool>(r: [F8; 8]) -> Block8 {
    let mut b = Block8::from_rows(r);
    dtt_2d_in::<AVX>(&mut b, false, false);
    b
}

/// In-place 2-D DCT-IV/DST-IV of a block inside an inlined body.
#[inline(always)]
fn dtt_block<const AVX: bool>(b: &mut Block8, h_sine: bool, v_sine: bool) {
    dtt_2d_in::<AVX>(b, h_sine, v_sine);
}

#[inline(always)]
fn sign(p: usize) -> f32 {
    if p & 1 == 0 { 1.0 } else { -1.0 }
}

#[inline(always)]
fn mclt_bayer_body<const AVX: bool>(
    lat: &Lattices,
    pattern: BayerPattern,
    x0: i64,
    y0: i64,
    frac: [f32; 2],
) -> [Clt; 3] {
    let wx = sine_window(frac[0]);
    let wy = sine_window(frac[1]);
    // Window parity (py, px) ↦ colour, from the absolute parity of the window origin.
    let colour = |py: usize, px: usize| {
        pattern.colour_of_parity(
            (y0 as usize).wrapping_add(py) & 1,
            (x0 as usize).wrapping_add(px) & 1,
        )
    };
    let mut out = [Clt::default(); 3];
    let mut green: Option<(usize, usize, [F8; 8])> = None;
    for py in 0..2 {
        for px in 0..2 {
            let c = colour(py, px);
            let f = fold_lattice(&lat[2 * py + px], py, px, &wx, &wy);
            if c == 1 {
                match green.take() {
                    None => green = Some((py, px, f)),
                    Some((gy, gx, f1)) => {
                        let mut plus = [F8::default(); 8];
                        let mut minus = [F8::default(); 8];
                        for j in 0..8 {
                            plus[j] = f1[j] + f[j];
                            minus[j] = f1[j] - f[j];
                        }
                        let xp = dct_2d_rows::<AVX>(plus);
                        let xm = dct_2d_rows::<AVX>(minus);
                        out[1] = Clt {
                            cc: xp,
                            sc: scaled(&flip_h(&xm), sign(gx)),
                            cs: scaled(&flip_v(&xm), sign(gy)),
                            ss: scaled(&flip_v(&flip_h(&xp)), sign(gx + gy)),
                        };
                    }
                }
            } else {
                let x = dct_2d_rows::<AVX>(f);
                out[c] = Clt {
                    cc: x,
                    sc: scaled(&flip_h(&x), sign(px)),
                    cs: scaled(&flip_v(&x), sign(py)),
                    ss: scaled(&flip_v(&flip_h(&x)), sign(px + py)),
                };
            }
        }
    }
    for clt in out.iter_mut() {
        rotate_body(clt, [-frac[0], -frac[1]]);
    }
    out
}

/// MCLT of the three colours of a Bayer tile: window origin `(x0, y0)` (absolute sensor
/// coordinates, for the colour parities), its four lattices, and the fractional offset of the
/// true centre. Returns R, G, B (unscaled: R and B carry a quarter of the samples, G half).
pub fn mclt_bayer(
    lat: &Lattices,
    pattern: BayerPattern,
    x0: i64,
    y0: i64,
    frac: [f32; 2],
) -> [Clt; 3] {
    #[cfg(target_arch = "x86_64")]
    if simd() == Simd::Avx2Fma {
        // SAFETY: AVX2 and FMA were detected at run time.
        return unsafe { mclt_bayer_avx2(lat, pattern, x0, y0, frac) };
    }
    mclt_bayer_body::<false>(lat, pattern, x0, y0, frac)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn mclt_bayer_avx2(
    lat: &Lattices,
    pattern: BayerPattern,
    x0: i64,
    y0: i64,
    frac: [f32; 2],
) -> [Clt; 3] {
    mclt_bayer_body::<true>(lat, pattern, x0, y0, frac)
}

/// Inline form for callers that are compiled twice (`AVX` = inside an AVX2+FMA function,
/// after detection) — the backend's tile loop.
#[inline(always)]
pub fn mclt_bayer_inline<const AVX: bool>(
    lat: &Lattices,
    pattern: BayerPattern,
    x0: i64,
    y0: i64,
    frac: [f32; 2],
) -> [Clt; 3] {
    mclt_bayer_body::<AVX>(lat, pattern, x0, y0, frac)
}

/// Inline form of [`mclt_mono`] (see [`mclt_bayer_inline`]).
#[inline(always)]
pub fn mclt_mono_inline<const AVX: bool>(tile: &Tile16, frac: [f32; 2]) -> Clt {
    mclt_mono_body::<AVX>(tile, frac)
}

/// Splits a 16×16 tile into its four parity lattices (see [`Lattices`]).
pub fn lattices_of(tile: &Tile16) -> Lattices {
    let mut l = [Block8::ZERO; 4];
    for py in 0..2 {
        for px in 0..2 {
            for r in 0..8 {
                for c in 0..8 {
                    l[2 * py + px].0[r][c] = tile[py + 2 * r][px + 2 * c];
                }
            }
        }
    }
    l
}

/// Inverse MCLT of one tile: the windowed 16×16 contribution to overlap-add.
pub fn imclt(clt: &Clt) -> Tile16 {
    let w = sine_window(0.0);
    let mut acc = [[0.0f32; 16]; 16];
    for (b, hs, vs) in [
        (&clt.cc, false, false),
        (&clt.sc, true, false),
        (&clt.cs, false, true),
        (&clt.ss, true, true),
    ] {
        let mut t = *b;
        dtt_2d(&mut t, hs, vs);
        // Unfold rows of the 8×8 into 16 columns, then the 8 rows into 16.
        let mut half = [[0.0f32; 16]; 8];
        for (dst, src) in half.iter_mut().zip(&t.0) {
            *dst = unfold16(src, hs);
        }
        for x in 0..16 {
            let col: [f32; 8] = std::array::from_fn(|j| half[j][x]);
            let u = unfold16(&col, vs);
            for y in 0..16 {
                acc[y][x] += u[y];
            }
        }
    }
    for y in 0..16 {
        for x in 0..16 {
            acc[y][x] *= 0.25 * w[x] * w[y];
        }
    }
    acc
}

/// Multiplies a transformed tile by a kernel given in the same four-component form, as complex
/// products per frequency quadrant (`Q₁ = (CC−SS) − j(SC+CS)`, `Q₂ = (CC+SS) − j(SC−CS)`):
/// pointwise multiplication = convolution with the kernel. A symmetric kernel has only CC.
pub fn apply_kernel(clt: &mut Clt, kernel: &Clt) {
    for ky in 0..8 {
        for kx in 0..8 {
            let (cc, sc, cs, ss) = (
                clt.cc.0[ky][kx],
                clt.sc.0[ky][kx],
                clt.cs.0[ky][kx],
                clt.ss.0[ky][kx],
            );
            let (kcc, ksc, kcs, kss) = (
                kernel.cc.0[ky][kx],
                kernel.sc.0[ky][kx],
                kernel.cs.0[ky][kx],
                kernel.ss.0[ky][kx],
            );
            let q1 = (cc - ss, -(sc + cs));
            let q2 = (cc + ss, cs - sc);
            let k1 = (kcc - kss, -(ksc + kcs));
            let k2 = (kcc + kss, kcs - ksc);
            let p1 = (q1.0 * k1.0 - q1.1 * k1.1, q1.0 * k1.1 + q1.1 * k1.0);
            let p2 = (q2.0 * k2.0 - q2.1 * k2.1, q2.0 * k2.1 + q2.1 * k2.0);
            clt.cc.0[ky][kx] = 0.5 * (p1.0 + p2.0);
            clt.ss.0[ky][kx] = 0.5 * (p2.0 - p1.0);
            clt.sc.0[ky][kx] = -0.5 * (p1.1 + p2.1);
            clt.cs.0[ky][kx] = 0.5 * (p2.1 - p1.1);
        }
    }
}

/// Transform-domain form of a symmetric pixel kernel `h(|x|, |y|)` (x, y = 0..7), such that
/// multiplication followed by IMCLT and overlap-add is the pixel-domain convolution:
/// `H(k_x, k_y) = Σ_{x,y=−7..7} h(x,y)/(cos(πx/16) cos(πy/16)) · cos(ω_{kx} x) cos(ω_{ky} y)` in CC.
///
/// Why the division: the product of a tile's sine window at n and at n − m, summed over the two
/// tiles that overlap there, is `sin a sin b + cos a cos b = cos(πm/16)`, and the anti-periodic
/// wrap of the odd-frequency transform continues the sine window exactly; so multiplying by the
/// plain transform of h convolves with `h(m)·cos(πm/16)`, and pre-dividing makes it exact.
pub fn symmetric_kernel(h: &[[f32; 8]; 8]) -> Clt {
    const PI16: f64 = std::f64::consts::PI / 16.0;
    let mut k = Clt::default();
    for ky in 0..8 {
        for kx in 0..8 {
            let wx = (kx as f64 + 0.5) * std::f64::consts::PI / 8.0;
            let wy = (ky as f64 + 0.5) * std::f64::consts::PI / 8.0;
            let mut s = 0.0f64;
            for y in -7i32..=7 {
                for x in -7i32..=7 {
                    let overlap = (PI16 * x as f64).cos() * (PI16 * y as f64).cos();
                    s += h[y.unsigned_abs() as usize][x.unsigned_abs() as usize] as f64 / overlap
                        * (wx * x as f64).cos()
                        * (wy * y as f64).cos();
                }
            }
            k.cc.0[ky][kx] = s as f32;
        }
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_tables_are_exact() {
        for n in 0..16 {
            let a = std::f64::consts::PI * (n as f64 + 0.5) / 16.0;
            assert!((SIN_TABLE[n] as f64 - a.sin()).abs() < 1e-7);
            assert!((COS_TABLE[n] as f64 - a.cos()).abs() < 1e-7);
        }
        let w = sine_window(0.3);
        for n in 0..16 {
            let a = std::f64::consts::PI * (n as f64 + 0.5 - 0.3) / 16.0;
            assert!((w[n] as f64 - a.sin()).abs() < 1e-6);
        }
        let (c, s) = rotator(0.37);
        for k in 0..8 {
            let phi = (k as f64 + 0.5) * std::f64::consts::PI / 8.0 * 0.37;
            assert!(
                (c.0[k] as f64 - phi.cos()).abs() < 1e-6
                    && (s.0[k] as f64 - phi.sin()).abs() < 1e-6
            );
        }
    }
}
