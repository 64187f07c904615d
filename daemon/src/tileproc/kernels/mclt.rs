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
//! **Quadrant form.** The backend keeps each colour as the two complex quadrants
//! `Q₁ = (CC−SS) − j(SC+CS)`, `Q₂ = (CC+SS) − j(SC−CS)` ([`Spectrum`], what the correlation
//! multiplies): there the phase rotator is one complex product per quadrant,
//! `Q₁·e^{−j(φx+φy)}`, `Q₂·e^{−j(φx−φy)}`, and [`bayer_spectra`] goes from the folded lattices
//! straight to rotated quadrants (flips as row indexing and lane reversals). [`mclt_bayer_lanes`] is the
//! same computation converted back to the four components.
//!
//! **Inverse.** Each component reconstructs the tile on its own after overlap-add (TDAC), so the
//! inverse averages the four: `x̂ = ¼ w⊗w · Σ unfold(DTT(component))`, windowed for overlap-add.

use super::lanes::F8;
use super::simd8::Simd8;
use super::types::{Block8, Clt, Spectrum};

/// A 16×16 pixel tile, `[row][column]`.
pub type Tile16 = [[f32; 16]; 16];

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
    // Products by reciprocals: a division by a constant is not rewritten (it is not exact), and
    // these chains of dependent divisions showed in the per-tile profile.
    let t2 = theta * theta;
    let s =
        theta * (1.0 - t2 * (1.0 / 6.0) * (1.0 - t2 * (1.0 / 20.0) * (1.0 - t2 * (1.0 / 42.0))));
    let c = 1.0 - t2 * 0.5 * (1.0 - t2 * (1.0 / 12.0) * (1.0 - t2 * (1.0 / 30.0)));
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

/// `(cos φₖ, sin φₖ)` with φₖ = ωₖ·δ, k = 0..7 (φₖ = (2k+1)·πδ/16, |δ| ≤ 1).
#[inline(always)]
pub fn rotator(delta: f32) -> (F8, F8) {
    rotator_lanes::<F8>(delta)
}

/// [`rotator`] on lanes `V`: all eight angles at once (an angle recurrence is a serial chain of
/// 16 dependent multiplies per axis). Taylor series of the half angle (|φ/2| ≤ 15π/32: terms to
/// the 13th power leave < 3·10⁻⁸), then the double-angle formulas.
#[inline(always)]
pub fn rotator_lanes<V: Simd8>(delta: f32) -> (V, V) {
    const ODD: [f32; 8] = [1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0];
    let half = V::prod(
        V::load(&ODD),
        V::splat(std::f32::consts::PI * delta.clamp(-1.0, 1.0) / 32.0),
    );
    let h2 = V::prod(half, half);
    // sin x = x·(1 − x²/3! + x⁴/5! − …), cos x = 1 − x²/2! + x⁴/4! − …
    let s = V::prod(
        half,
        horner(
            &[
                1.0 / 6_227_020_800.0,
                -1.0 / 39_916_800.0,
                1.0 / 362_880.0,
                -1.0 / 5_040.0,
                1.0 / 120.0,
                -1.0 / 6.0,
                1.0,
            ],
            h2,
        ),
    );
    let c = horner(
        &[
            1.0 / 479_001_600.0,
            -1.0 / 3_628_800.0,
            1.0 / 40_320.0,
            -1.0 / 720.0,
            1.0 / 24.0,
            -0.5,
            1.0,
        ],
        h2,
    );
    // cos 2x = c² − s², sin 2x = 2sc.
    let cos = V::fnma(s, s, V::prod(c, c));
    let sin = V::prod(V::prod(s, c), V::splat(2.0));
    (cos, sin)
}

/// The polynomial with `coefficients` (highest power first) at `x`, by Horner's rule.
#[inline(always)]
fn horner<V: Simd8>(coefficients: &[f32; 7], x: V) -> V {
    let mut acc = V::splat(coefficients[0]);
    for &c in &coefficients[1..] {
        acc = V::fma(acc, x, V::splat(c));
    }
    acc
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

/// MCLT of a full (monochrome) 16×16 tile whose true centre is `frac` from the window centre,
/// on lanes `V` (the kernel table's `mclt_mono`; inline, for callers compiled once per lane
/// type).
#[inline(always)]
pub fn mclt_mono_lanes<V: Simd8>(tile: &Tile16, frac: [f32; 2]) -> Clt {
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
        V::store_block(&V::dtt_2d(V::load_block(b), hs, vs), b);
    }
    rotate_body(&mut clt, [-frac[0], -frac[1]]);
    clt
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
/// lattice has parity `p` (cosine fold).
#[inline(always)]
const fn lattice_fold_source(m: usize, p: usize) -> (usize, f32) {
    // Positions m < 4 take samples 11−m (sign −) or 12+m (sign −); positions m ≥ 4 take m−4
    // (sign +) or 11−m (sign −).
    if m < 4 {
        if m % 2 == p {
            ((12 + m - p) / 2, -1.0)
        } else {
            ((11 - m - p) / 2, -1.0)
        }
    } else if m % 2 == p {
        ((m - 4 - p) / 2, 1.0)
    } else {
        ((11 - m - p) / 2, -1.0)
    }
}

/// Per parity: which lattice sample feeds each fold position (a lane permutation).
const LATTICE_INDEX: [[i32; 8]; 2] = {
    let mut t = [[0; 8]; 2];
    let mut p = 0;
    while p < 2 {
        let mut m = 0;
        while m < 8 {
            t[p][m] = lattice_fold_source(m, p).0 as i32;
            m += 1;
        }
        p += 1;
    }
    t
};

/// Signed `sin` and `cos` parts of the cosine-fold weights of a lattice of parity `p`: the
/// fold weight of position m for a window moved by `frac` is `S[p][m]·cos θ − C[p][m]·sin θ`
/// with θ = π·frac/16 (the shifted sine window at the source sample, times the fold sign).
const FOLD_WINDOW: [[[f32; 8]; 2]; 2] = {
    let mut t = [[[0.0; 8]; 2]; 2];
    let mut p = 0;
    while p < 2 {
        let mut m = 0;
        while m < 8 {
            let (src, sign) = lattice_fold_source(m, p);
            t[0][p][m] = sign * SIN_TABLE[2 * src + p];
            t[1][p][m] = sign * COS_TABLE[2 * src + p];
            m += 1;
        }
        p += 1;
    }
    t
};

/// The four lattices of a 16×16 Bayer window: `lattice[2·p_y + p_x][r][c]` is the window pixel
/// at row `p_y + 2r`, column `p_x + 2c` (parities relative to the window's top-left pixel).
pub type Lattices = [Block8; 4];

/// One axis of a Bayer tile: the cosine-fold window weights per lattice parity and the phase
/// rotator that moves the content back by the window's fractional offset.
struct Axis {
    /// Signed fold weights, `[parity][fold position]`.
    fold: [[f32; 8]; 2],
    /// Σ|fold weight| per parity (the window mass a lattice sees).
    mass: [f32; 2],
    /// `cos φₖ`, `sin φₖ` of φₖ = −ωₖ·frac.
    cos: [f32; 8],
    sin: [f32; 8],
}

impl Axis {
    #[inline(always)]
    fn new<V: Simd8>(frac: f32) -> Axis {
        let (s, c) = small_sin_cos(std::f32::consts::PI * frac.clamp(-0.5, 0.5) / 16.0);
        let mut axis = Axis {
            fold: [[0.0; 8]; 2],
            mass: [0.0; 2],
            cos: [0.0; 8],
            sin: [0.0; 8],
        };
        for p in 0..2 {
            let w = V::fnma(
                V::load(&FOLD_WINDOW[1][p]),
                V::splat(s),
                V::prod(V::load(&FOLD_WINDOW[0][p]), V::splat(c)),
            );
            w.store(&mut axis.fold[p]);
            axis.mass[p] = w.abs().hsum();
        }
        let (cos, sin) = rotator_lanes::<V>(-frac);
        cos.store(&mut axis.cos);
        sin.store(&mut axis.sin);
        axis
    }
}

#[inline(always)]
fn sign(p: usize) -> f32 {
    if p & 1 == 0 { 1.0 } else { -1.0 }
}

/// Phase factors of the rotator in quadrant form, per row k_y: `e^{−j(φx+φy)}` for Q₁ and
/// `e^{−j(φx−φy)}` for Q₂ as (cos, sin) rows over k_x.
/// (Vectors: the table stays in registers and the stack, with no zeroed `f32` copy first.)
struct Rotor<V> {
    c1: [V; 8],
    s1: [V; 8],
    c2: [V; 8],
    s2: [V; 8],
}

impl<V: Simd8> Rotor<V> {
    #[inline(always)]
    fn new(h: &Axis, v: &Axis) -> Rotor<V> {
        let zero = [V::splat(0.0); 8];
        let mut r = Rotor {
            c1: zero,
            s1: zero,
            c2: zero,
            s2: zero,
        };
        let (cx, sx) = (V::load(&h.cos), V::load(&h.sin));
        for ky in 0..8 {
            let (cy, sy) = (V::splat(v.cos[ky]), V::splat(v.sin[ky]));
            let (cxcy, sxcy) = (V::prod(cx, cy), V::prod(sx, cy));
            r.c1[ky] = V::fnma(sx, sy, cxcy);
            r.c2[ky] = V::fma(sx, sy, cxcy);
            r.s1[ky] = V::fma(cx, sy, sxcy);
            r.s2[ky] = V::fnma(cx, sy, sxcy);
        }
        r
    }
}

/// Quadrant form of a Bayer colour from its 2-D DCT-IVs, rotated: `xc` gives CC and SS,
/// `xs` gives SC and CS (the same block for R and B; X₊ and X₋ for green), `(py, px)` the
/// lattice parities. With CC = xc, SC = (−1)^{px} flipH(xs), CS = (−1)^{py} flipV(xs),
/// SS = (−1)^{px+py} flipHV(xc): `Q₁ = CC − SS − j(SC + CS)`, `Q₂ = CC + SS − j(SC − CS)`,
/// then `Q₁·e^{−j(φx+φy)}`, `Q₂·e^{−j(φx−φy)}`.
#[inline(always)]
fn rotated_quadrants<V: Simd8>(
    xc: &[V; 8],
    xs: &[V; 8],
    py: usize,
    px: usize,
    rot: &Rotor<V>,
) -> Spectrum {
    let (sx, sy) = (V::splat(sign(px)), V::splat(sign(py)));
    let sxy = V::splat(sign(px + py));
    // Returned by value and filled by an unrolled loop, so the zeroing is optimised away (a
    // zeroed output written under the caller's per-colour branches cost a 3 KB memset).
    let mut out = Spectrum::default();
    for ky in 0..8 {
        let a = xc[ky];
        let hv = xc[7 - ky].rev();
        let t = V::prod(sx, xs[ky].rev());
        let v = xs[7 - ky];
        let q1r = V::fnma(sxy, hv, a);
        let q2r = V::fma(sxy, hv, a);
        let q1i = -V::fma(sy, v, t);
        let q2i = V::fms(sy, v, t);
        let (c1, s1) = (rot.c1[ky], rot.s1[ky]);
        let (c2, s2) = (rot.c2[ky], rot.s2[ky]);
        // (r + j i)(cos θ − j sin θ) = (r cos θ + i sin θ) + j(i cos θ − r sin θ)
        V::fma(q1r, c1, V::prod(q1i, s1)).store(&mut out.q1re.0[ky]);
        V::fms(q1i, c1, V::prod(q1r, s1)).store(&mut out.q1im.0[ky]);
        V::fma(q2r, c2, V::prod(q2i, s2)).store(&mut out.q2re.0[ky]);
        V::fms(q2i, c2, V::prod(q2r, s2)).store(&mut out.q2im.0[ky]);
    }
    out
}

/// A colour with one lattice `l` (R or B).
#[inline(always)]
fn single_colour<V: Simd8>(folded: &[[V; 8]; 4], l: usize, rot: &Rotor<V>) -> Spectrum {
    let x = V::dct_2d(folded[l]);
    rotated_quadrants(&x, &x, l / 2, l % 2, rot)
}

/// Green from its two lattices `l1 < l2`: `X± = DCT(F₁ ± F₂)`.
#[inline(always)]
fn green<V: Simd8>(folded: &[[V; 8]; 4], l1: usize, l2: usize, rot: &Rotor<V>) -> Spectrum {
    let (f1, f2) = (&folded[l1], &folded[l2]);
    let (mut plus, mut minus) = (*f1, *f1);
    for j in 0..8 {
        plus[j] = f1[j] + f2[j];
        minus[j] = f1[j] - f2[j];
    }
    let (plus, minus) = (V::dct_2d(plus), V::dct_2d(minus));
    rotated_quadrants(&plus, &minus, l1 / 2, l1 % 2, rot)
}

/// The Bayer MCLT of one tile in quadrant form ([`Spectrum`]: `Q₁ = (CC−SS) − j(SC+CS)`,
/// `Q₂ = (CC+SS) − j(SC−CS)`), phase-rotated, each colour scaled by `gain[colour]`, into
/// `out` (R, G, B); `[x0, y0]` is the window origin. With `remove_mean` each lattice's window-weighted mean is subtracted
/// before the transform; returns the per-colour mean of those means (0 without).
///
/// Per lattice: the 64 samples are permuted into cosine-fold order (rows by index, columns by a
/// lane permutation) and weighted by the shifted window; R and B take one 2-D DCT-IV each,
/// green `X± = DCT(F₁ ± F₂)`; the four components follow by flips (module docs), and the phase
/// rotator is one complex product per quadrant.
#[inline(always)]
pub fn bayer_spectra<V: Simd8>(
    lat: &Lattices,
    pattern: BayerPattern,
    [x0, y0]: [i64; 2],
    frac: [f32; 2],
    gain: [f32; 3],
    remove_mean: bool,
    out: &mut [Spectrum; 3],
) -> [f32; 3] {
    let fold = BayerFold::<V>::new(lat, pattern, x0, y0, frac, gain, remove_mean);
    // Written straight into the caller's buffers (returned by value, the 3 KB went through a
    // temporary and a copy per camera and tile).
    for (c, spectrum) in out.iter_mut().enumerate() {
        *spectrum = fold.colour(c);
    }
    fold.means
}

/// A Bayer tile's four lattices folded and windowed, ready for the per-colour transforms.
struct BayerFold<V> {
    folded: [[V; 8]; 4],
    colour_of: [usize; 4],
    rot: Rotor<V>,
    means: [f32; 3],
}

impl<V: Simd8> BayerFold<V> {
    #[inline(always)]
    fn new(
        lat: &Lattices,
        pattern: BayerPattern,
        x0: i64,
        y0: i64,
        frac: [f32; 2],
        gain: [f32; 3],
        remove_mean: bool,
    ) -> Self {
        let (h, v) = (Axis::new::<V>(frac[0]), Axis::new::<V>(frac[1]));
        let mut folded = [[V::splat(0.0); 8]; 4];
        let mut colour_of = [0usize; 4];
        let (mut sum, mut count) = ([0.0f32; 3], [0.0f32; 3]);
        for (l, f) in folded.iter_mut().enumerate() {
            let (py, px) = (l / 2, l % 2);
            let c = pattern.colour_of_parity(
                (y0 as usize).wrapping_add(py) & 1,
                (x0 as usize).wrapping_add(px) & 1,
            );
            colour_of[l] = c;
            let rows = &LATTICE_INDEX[py];
            let mut g = [V::splat(0.0); 8];
            for (gj, &r) in g.iter_mut().zip(rows) {
                *gj = V::load(&lat[l].0[r as usize]).permute(&LATTICE_INDEX[px]);
            }
            let wh = V::load(&h.fold[px]);
            let mean = if remove_mean {
                let mut acc = V::splat(0.0);
                for j in 0..8 {
                    acc = V::fma(g[j], V::splat(v.fold[py][j].abs()), acc);
                }
                V::prod(acc, wh.abs()).hsum() / (h.mass[px] * v.mass[py])
            } else {
                0.0
            };
            sum[c] += mean;
            count[c] += 1.0;
            let m = V::splat(mean);
            for j in 0..8 {
                let w = V::prod(wh, V::splat(v.fold[py][j] * gain[c]));
                f[j] = V::prod(g[j] - m, w);
            }
        }
        BayerFold {
            folded,
            colour_of,
            rot: Rotor::new(&h, &v),
            means: std::array::from_fn(|c| sum[c] / count[c].max(1.0)),
        }
    }

    /// The quadrant-form spectrum of colour `c`. Every Bayer pattern has one R, one B and two
    /// G lattices: R and B take one transform each, green `X±` of its pair.
    #[inline(always)]
    fn colour(&self, c: usize) -> Spectrum {
        let lattice = |nth: usize| {
            (0..4)
                .filter(|&l| self.colour_of[l] == c)
                .nth(nth)
                .unwrap_or(0)
        };
        if c == 1 {
            green(&self.folded, lattice(0), lattice(1), &self.rot)
        } else {
            single_colour(&self.folded, lattice(0), &self.rot)
        }
    }
}

/// Components of a quadrant-form spectrum: `CC = s(Q₁ᵣ+Q₂ᵣ)`, `SS = s(Q₂ᵣ−Q₁ᵣ)`,
/// `SC = −s(Q₁ᵢ+Q₂ᵢ)`, `CS = s(Q₂ᵢ−Q₁ᵢ)` (s = ½ inverts the quadrant form exactly).
#[inline(always)]
pub fn components_of<V: Simd8>(q: &Spectrum, s: f32) -> Clt {
    let mut c = Clt::default();
    let s = V::splat(s);
    for ky in 0..8 {
        let (r1, i1) = (V::load(&q.q1re.0[ky]), V::load(&q.q1im.0[ky]));
        let (r2, i2) = (V::load(&q.q2re.0[ky]), V::load(&q.q2im.0[ky]));
        V::prod(r1 + r2, s).store(&mut c.cc.0[ky]);
        V::prod(r2 - r1, s).store(&mut c.ss.0[ky]);
        V::prod(-(i1 + i2), s).store(&mut c.sc.0[ky]);
        V::prod(i2 - i1, s).store(&mut c.cs.0[ky]);
    }
    c
}

/// Quadrant form of a transformed tile, scaled by `gain` (inverse of [`components_of`]).
#[inline(always)]
pub fn quadrants_of<V: Simd8>(c: &Clt, gain: f32) -> Spectrum {
    let mut q = Spectrum::default();
    let g = V::splat(gain);
    for ky in 0..8 {
        let (cc, sc) = (V::load(&c.cc.0[ky]), V::load(&c.sc.0[ky]));
        let (cs, ss) = (V::load(&c.cs.0[ky]), V::load(&c.ss.0[ky]));
        V::prod(cc - ss, g).store(&mut q.q1re.0[ky]);
        V::prod(-(sc + cs), g).store(&mut q.q1im.0[ky]);
        V::prod(cc + ss, g).store(&mut q.q2re.0[ky]);
        V::prod(cs - sc, g).store(&mut q.q2im.0[ky]);
    }
    q
}

/// MCLT of the three colours of a Bayer tile on lanes `V` (the kernel table's `mclt_bayer`):
/// window origin `(x0, y0)` (absolute sensor coordinates, for the colour parities), its four
/// lattices, and the fractional offset of the true centre. Returns R, G, B (unscaled: R and B
/// carry a quarter of the samples, G half).
#[inline(always)]
pub fn mclt_bayer_lanes<V: Simd8>(
    lat: &Lattices,
    pattern: BayerPattern,
    x0: i64,
    y0: i64,
    frac: [f32; 2],
) -> [Clt; 3] {
    // Gain ½ makes the plain sums of `components_of` the exact inverse of the quadrant form.
    let fold = BayerFold::<V>::new(lat, pattern, x0, y0, frac, [0.5; 3], false);
    // Built in place: a zeroed array overwritten element by element cost a 3 KB memset and
    // memcpy per tile (a fifth of the time).
    [
        components_of::<V>(&fold.colour(0), 1.0),
        components_of::<V>(&fold.colour(1), 1.0),
        components_of::<V>(&fold.colour(2), 1.0),
    ]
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

/// Inverse MCLT of one tile on lanes `V` (the kernel table's `imclt`): the windowed 16×16
/// contribution to overlap-add.
#[inline(always)]
pub fn imclt_lanes<V: Simd8>(clt: &Clt) -> Tile16 {
    let w = sine_window(0.0);
    let mut acc = [[0.0f32; 16]; 16];
    for (b, hs, vs) in [
        (&clt.cc, false, false),
        (&clt.sc, true, false),
        (&clt.cs, false, true),
        (&clt.ss, true, true),
    ] {
        let mut t = *b;
        V::dtt_2d_block(&mut t, hs, vs);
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

/// [`apply_kernel`] for a tile in quadrant form: `Q₁·K₁`, `Q₂·K₂` with K the kernel's quadrants.
#[inline(always)]
pub fn apply_kernel_quadrants<V: Simd8>(q: &mut Spectrum, kernel: &Clt) {
    let k = quadrants_of::<V>(kernel, 1.0);
    for ky in 0..8 {
        for (re, im, kre, kim) in [
            (&mut q.q1re, &mut q.q1im, &k.q1re, &k.q1im),
            (&mut q.q2re, &mut q.q2im, &k.q2re, &k.q2im),
        ] {
            let (r, i) = (V::load(&re.0[ky]), V::load(&im.0[ky]));
            let (kr, ki) = (V::load(&kre.0[ky]), V::load(&kim.0[ky]));
            V::fnma(i, ki, V::prod(r, kr)).store(&mut re.0[ky]);
            V::fma(r, ki, V::prod(i, kr)).store(&mut im.0[ky]);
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
