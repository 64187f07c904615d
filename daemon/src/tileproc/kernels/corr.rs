//! Phase correlation in the transform domain and its 15×15 pixel-domain tile.
//!
//! The four real components are two complex numbers per frequency, one per quadrant:
//! `Q₁ = (CC−SS) − j(SC+CS)` (ω_x > 0, ω_y > 0) and `Q₂ = (CC+SS) − j(SC−CS)` (ω_x > 0, ω_y < 0).
//! A pair correlates as `R_q = A_q·conj(B_q)` (summed over colours with weights), is normalised
//! to phase correlation with a fat zero, `R/(|R| + fz)`, low-pass filtered, and brought back to
//! pixels by the direct form (x, y = −7..7):
//! `c(y, x) = 2 Σ [CC cos(ω_x x)cos(ω_y y) + SC sin(ω_x x)cos(ω_y y) + CS cos(ω_x x)sin(ω_y y)
//! + SS sin(ω_x x)sin(ω_y y)]` with the components of R, evaluated separably ([`tile_rows`]:
//! a horizontal then a vertical 8×8 matrix product, lanes over x, only the rows the peak search
//! needs). With `B(x) = A(x − d)` the correlation of
//! A against B (`R = A·conj(B)`) peaks at `x = −d`; the tile processor correlates left against
//! right, which peaks at `+residual disparity`.
//!
//! Transposing the pixel domain (vertical pairs into the horizontal frame) is
//! `Q₁′ = Q₁ᵀ`, `Q₂′ = conj(Q₂ᵀ)` in the transform domain.

use super::lanes::F8;
use super::mclt::quadrants_of;
use super::simd8::Simd8;
use super::types::{Block8, Clt, Spectrum};

/// A 15×15 pixel-domain correlation tile, `[y + 7][x + 7]`.
pub type Corr15 = [[f32; 15]; 15];

/// `acc += weight · A·conj(B)` per quadrant.
#[inline(always)]
pub fn accumulate_pair(acc: &mut Spectrum, a: &Clt, b: &Clt, weight: f32) {
    for ky in 0..8 {
        let (acc_, acs, asc, ass) = (
            F8(a.cc.0[ky]),
            F8(a.cs.0[ky]),
            F8(a.sc.0[ky]),
            F8(a.ss.0[ky]),
        );
        let (bcc, bcs, bsc, bss) = (
            F8(b.cc.0[ky]),
            F8(b.cs.0[ky]),
            F8(b.sc.0[ky]),
            F8(b.ss.0[ky]),
        );
        let a1r = acc_ - ass;
        let a1i = -(asc + acs);
        let a2r = acc_ + ass;
        let a2i = acs - asc;
        let b1r = bcc - bss;
        let b1i = -(bsc + bcs);
        let b2r = bcc + bss;
        let b2i = bcs - bsc;
        let w = F8::splat(weight);
        // (ar + j ai)(br − j bi) = (ar br + ai bi) + j(ai br − ar bi)
        let r1 = a1r.mul_add(b1r, a1i * b1i);
        let i1 = (a1i * b1r) - (a1r * b1i);
        let r2 = a2r.mul_add(b2r, a2i * b2i);
        let i2 = (a2i * b2r) - (a2r * b2i);
        acc.q1re.0[ky] = r1.mul_add(w, F8(acc.q1re.0[ky])).0;
        acc.q1im.0[ky] = i1.mul_add(w, F8(acc.q1im.0[ky])).0;
        acc.q2re.0[ky] = r2.mul_add(w, F8(acc.q2re.0[ky])).0;
        acc.q2im.0[ky] = i2.mul_add(w, F8(acc.q2im.0[ky])).0;
    }
}

/// `Σ_c A_c·conj(B_c)` per quadrant over the colours of two tiles in quadrant form (colour
/// weights already folded into the tiles' gains).
#[inline(always)]
pub fn cross_spectrum<V: Simd8>(a: &[Spectrum], b: &[Spectrum]) -> Spectrum {
    let mut s = Spectrum::default();
    let colours = a.len().min(b.len());
    for ky in 0..8 {
        let z = V::splat(0.0);
        let (mut r1, mut i1, mut r2, mut i2) = (z, z, z, z);
        for (a, b) in a.iter().zip(b).take(colours) {
            let (a1r, a1i) = (V::load(&a.q1re.0[ky]), V::load(&a.q1im.0[ky]));
            let (a2r, a2i) = (V::load(&a.q2re.0[ky]), V::load(&a.q2im.0[ky]));
            let (b1r, b1i) = (V::load(&b.q1re.0[ky]), V::load(&b.q1im.0[ky]));
            let (b2r, b2i) = (V::load(&b.q2re.0[ky]), V::load(&b.q2im.0[ky]));
            // (ar + j ai)(br − j bi) = (ar br + ai bi) + j(ai br − ar bi)
            r1 = V::fma(a1i, b1i, V::fma(a1r, b1r, r1));
            i1 = V::fnma(a1r, b1i, V::fma(a1i, b1r, i1));
            r2 = V::fma(a2i, b2i, V::fma(a2r, b2r, r2));
            i2 = V::fnma(a2r, b2i, V::fma(a2i, b2r, i2));
        }
        r1.store(&mut s.q1re.0[ky]);
        i1.store(&mut s.q1im.0[ky]);
        r2.store(&mut s.q2re.0[ky]);
        i2.store(&mut s.q2im.0[ky]);
    }
    s
}

/// Moduli of both quadrants (`[quadrant][k_y][k_x]`) and their sum.
#[inline(always)]
fn moduli<V: Simd8>(s: &Spectrum) -> ([Block8; 2], f32) {
    let mut m = [Block8::ZERO; 2];
    let mut sum = V::splat(0.0);
    for ky in 0..8 {
        let (r1, i1) = (V::load(&s.q1re.0[ky]), V::load(&s.q1im.0[ky]));
        let (r2, i2) = (V::load(&s.q2re.0[ky]), V::load(&s.q2im.0[ky]));
        let m1 = V::fma(r1, r1, V::prod(i1, i1)).sqrt();
        let m2 = V::fma(r2, r2, V::prod(i2, i2)).sqrt();
        m1.store(&mut m[0].0[ky]);
        m2.store(&mut m[1].0[ky]);
        sum = sum + m1 + m2;
    }
    (m, sum.hsum())
}

/// `R ← R·lpf / (|R| + fat_zero)` with the moduli from [`moduli`]; returns `Σ|R|·lpf/(|R|+fz)`.
#[inline(always)]
fn apply_normalisation<V: Simd8>(
    s: &mut Spectrum,
    m: &[Block8; 2],
    fat_zero: f32,
    lpf2: &Block8,
) -> f32 {
    let fz = V::splat(fat_zero);
    let mut coherent = V::splat(0.0);
    for ky in 0..8 {
        let l = V::load(&lpf2.0[ky]);
        let (m1, m2) = (V::load(&m[0].0[ky]), V::load(&m[1].0[ky]));
        let n1 = V::quot(l, m1 + fz);
        let n2 = V::quot(l, m2 + fz);
        coherent = V::fma(m2, n2, V::fma(m1, n1, coherent));
        V::prod(V::load(&s.q1re.0[ky]), n1).store(&mut s.q1re.0[ky]);
        V::prod(V::load(&s.q1im.0[ky]), n1).store(&mut s.q1im.0[ky]);
        V::prod(V::load(&s.q2re.0[ky]), n2).store(&mut s.q2re.0[ky]);
        V::prod(V::load(&s.q2im.0[ky]), n2).store(&mut s.q2im.0[ky]);
    }
    coherent.hsum()
}

/// Phase-correlation normalisation with the fat zero relative to the spectrum's mean modulus
/// (`fz = fat_zero_rel · mean|R| + 10⁻²⁰`) and the 2-D low-pass `lpf2` ([`lowpass_2d`]).
/// Returns the mean modulus and the value a perfect match would peak at (see [`normalise`]).
#[inline(always)]
pub fn phase_normalise<V: Simd8>(s: &mut Spectrum, fat_zero_rel: f32, lpf2: &Block8) -> (f32, f32) {
    let (m, sum) = moduli::<V>(s);
    let mean = sum / 128.0;
    let coherent = apply_normalisation::<V>(s, &m, fat_zero_rel * mean + 1e-20, lpf2);
    (mean, coherent)
}

/// Mean modulus over both quadrants.
pub fn mean_amplitude(s: &Spectrum) -> f32 {
    moduli::<F8>(s).1 / 128.0
}

/// Phase-correlation normalisation with a fat zero and a low-pass filter:
/// `R ← R · lpf / (|R| + fat_zero)`; `lpf` is separable, one weight per frequency index.
/// Returns the centre value the pixel-domain tile would have if all phases agreed (the sum of
/// the normalised moduli) — the scale that makes a perfect match's strength 1.
pub fn normalise(s: &mut Spectrum, fat_zero: f32, lpf: &[f32; 8]) -> f32 {
    let (m, _) = moduli::<F8>(s);
    apply_normalisation::<F8>(s, &m, fat_zero, &lowpass_2d(lpf))
}

/// Gaussian low-pass weights `exp(−(σ ωₖ)²/2)`; σ in pixels (0 = no filter).
pub fn lowpass(sigma: f32) -> [f32; 8] {
    std::array::from_fn(|k| {
        let w = (k as f32 + 0.5) * std::f32::consts::PI / 8.0;
        (-(sigma * w).powi(2) / 2.0).exp()
    })
}

/// The separable low-pass as a block: `lpf[k_x]·lpf[k_y]`.
pub fn lowpass_2d(lpf: &[f32; 8]) -> Block8 {
    Block8(std::array::from_fn(|ky| {
        std::array::from_fn(|kx| lpf[kx] * lpf[ky])
    }))
}

/// Transposition of the pixel domain: `Q₁′ = Q₁ᵀ`, `Q₂′ = conj(Q₂ᵀ)`.
pub fn transposed(s: &Spectrum) -> Spectrum {
    let mut q2im = s.q2im.transposed();
    for row in q2im.0.iter_mut() {
        for v in row.iter_mut() {
            *v = -*v;
        }
    }
    Spectrum {
        q1re: s.q1re.transposed(),
        q1im: s.q1im.transposed(),
        q2re: s.q2re.transposed(),
        q2im,
    }
}

/// `a += b`.
pub fn add_spectrum(a: &mut Spectrum, b: &Spectrum) {
    add_spectrum_lanes::<F8>(a, b)
}

/// [`add_spectrum`] on lanes `V`.
#[inline(always)]
pub fn add_spectrum_lanes<V: Simd8>(a: &mut Spectrum, b: &Spectrum) {
    for (x, y) in [
        (&mut a.q1re, &b.q1re),
        (&mut a.q1im, &b.q1im),
        (&mut a.q2re, &b.q2re),
        (&mut a.q2im, &b.q2im),
    ] {
        for ky in 0..8 {
            (V::load(&x.0[ky]) + V::load(&y.0[ky])).store(&mut x.0[ky]);
        }
    }
}

/// `cos(ωₖ n)` and `sin(ωₖ n)`, `[k][n]`, k, n = 0..7.
struct InverseTables {
    cos: [[f32; 8]; 8],
    sin: [[f32; 8]; 8],
}

fn inverse_tables() -> &'static InverseTables {
    use std::sync::OnceLock;
    static T: OnceLock<InverseTables> = OnceLock::new();
    T.get_or_init(|| {
        let arg = |k: usize, n: usize| (k as f64 + 0.5) * std::f64::consts::PI / 8.0 * n as f64;
        InverseTables {
            cos: std::array::from_fn(|k| std::array::from_fn(|n| arg(k, n).cos() as f32)),
            sin: std::array::from_fn(|k| std::array::from_fn(|n| arg(k, n).sin() as f32)),
        }
    })
}

/// Rows `7 − half_rows + 1 ..= 7 + half_rows − 1` (|y| < `half_rows`, at most 8) of the
/// pixel-domain tile of a normalised spectrum, written into `out` (other rows untouched);
/// `TRANSPOSED` gives the tile of the transposed pixel domain (a vertical pair in the
/// horizontal frame) without transposing the spectrum.
///
/// Two separable passes, each an 8×8 matrix product with the operand broadcast from memory:
/// horizontal (lanes over x = 0..7, `Σ_kx comp·cos/sin(ω_kx x)`), then vertical (lanes still
/// over x, `Σ_ky · cos/sin(ω_ky y)`); the four sign combinations of (±x, ±y) come from the
/// parities of cos and sin, the x < 0 half as a lane reversal.
#[inline(always)]
pub fn tile_rows<V: Simd8, const TRANSPOSED: bool>(
    s: &Spectrum,
    half_rows: usize,
    out: &mut Corr15,
) {
    let t = inverse_tables();
    // Components of R (the factor 2 of the direct form cancels the ½ of the conversion):
    // [CC, SC, CS, SS], each [k_y][k_x].
    let mut comp = [Block8::ZERO; 4];
    for ky in 0..8 {
        let (r1, i1) = (V::load(&s.q1re.0[ky]), V::load(&s.q1im.0[ky]));
        let (r2, i2) = (V::load(&s.q2re.0[ky]), V::load(&s.q2im.0[ky]));
        (r1 + r2).store(&mut comp[0].0[ky]);
        (-(i1 + i2)).store(&mut comp[1].0[ky]);
        (i2 - i1).store(&mut comp[2].0[ky]);
        (r2 - r1).store(&mut comp[3].0[ky]);
    }
    // Component `m` at (vertical frequency `r`, horizontal frequency `k`) of the tile's own
    // frame: transposition swaps the frequency indices and the roles of SC and CS.
    let at = |m: usize, r: usize, k: usize| {
        if TRANSPOSED {
            comp[[0, 2, 1, 3][m]].0[k][r]
        } else {
            comp[m].0[r][k]
        }
    };
    // Horizontal pass: for each vertical frequency, (cos + sin) and (cos − sin) sums over k_x
    // for the x ≥ 0 and the mirrored x ≤ 0 halves, of the (CC, SC) and (CS, SS) pairs.
    let z = V::splat(0.0);
    let mut u = [z; 8];
    let mut v = [z; 8];
    let mut w = [z; 8];
    let mut q = [z; 8];
    for g in 0..4 {
        let mut acc = [[z; 4]; 2];
        for k in 0..8 {
            let (c, sn) = (V::load(&t.cos[k]), V::load(&t.sin[k]));
            for (i, a) in acc.iter_mut().enumerate() {
                let r = 2 * g + i;
                a[0] = V::fma(V::splat(at(0, r, k)), c, a[0]);
                a[1] = V::fma(V::splat(at(1, r, k)), sn, a[1]);
                a[2] = V::fma(V::splat(at(2, r, k)), c, a[2]);
                a[3] = V::fma(V::splat(at(3, r, k)), sn, a[3]);
            }
        }
        for (i, a) in acc.iter().enumerate() {
            let r = 2 * g + i;
            u[r] = a[0] + a[1];
            v[r] = a[0] - a[1];
            w[r] = a[2] + a[3];
            q[r] = a[2] - a[3];
        }
    }
    // Vertical pass, rows ±y.
    for y in 0..half_rows.min(8) {
        let (mut pu, mut pv, mut pw, mut pq) = (z, z, z, z);
        for k in 0..8 {
            let (c, sn) = (V::splat(t.cos[k][y]), V::splat(t.sin[k][y]));
            pu = V::fma(u[k], c, pu);
            pv = V::fma(v[k], c, pv);
            pw = V::fma(w[k], sn, pw);
            pq = V::fma(q[k], sn, pq);
        }
        store_row(&mut out[7 + y], pu + pw, pv + pq);
        if y > 0 {
            store_row(&mut out[7 - y], pu - pw, pv - pq);
        }
    }
}

/// Writes a 15-wide row from its x ≥ 0 half (`right`, lanes x = 0..7) and its x ≤ 0 half
/// (`left`, lane x holding the value at −x).
#[inline(always)]
fn store_row<V: Simd8>(row: &mut [f32; 15], right: V, left: V) {
    let (l, r) = row.split_at_mut(7);
    let mut tmp = [0.0f32; 8];
    left.rev().store(&mut tmp);
    l.copy_from_slice(&tmp[..7]);
    let r: &mut [f32; 8] = r.try_into().expect("8 columns from the centre");
    right.store(r);
}

/// The pixel-domain correlation tile of a (normalised) spectrum on lanes `V` (the kernel
/// table's `correlation_tile`).
#[inline(always)]
pub fn correlation_tile_lanes<V: Simd8>(s: &Spectrum) -> Corr15 {
    let mut out = [[0.0f32; 15]; 15];
    tile_rows::<V, false>(s, 8, &mut out);
    out
}

/// Settings of [`pair_peak_lanes`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairSettings {
    /// Colour weights (one per colour of the tiles).
    pub weights: [f32; 3],
    /// Fat zero relative to the mean modulus.
    pub fat_zero: f32,
    /// [`lowpass_2d`] of the low-pass.
    pub lowpass: Block8,
    pub max_x: usize,
    pub max_y: usize,
    pub fit: PeakFit,
}

/// One tile-pair correlation on lanes `V` (the kernel table's `pair_peak`): the colours'
/// weighted products, phase normalisation with a relative fat zero and the low-pass, the rows
/// of the 15×15 tile the peak search needs, and the sub-pixel peak (unscaled strength).
#[inline(always)]
pub fn pair_peak_lanes<V: Simd8>(a: &[Clt], b: &[Clt], p: &PairSettings) -> Peak {
    let n = a.len().min(b.len()).min(3);
    let (mut qa, mut qb) = ([Spectrum::default(); 3], [Spectrum::default(); 3]);
    for c in 0..n {
        let gain = p.weights[c].max(0.0).sqrt();
        qa[c] = quadrants_of::<V>(&a[c], gain);
        qb[c] = quadrants_of::<V>(&b[c], gain);
    }
    let mut s = cross_spectrum::<V>(&qa[..n], &qb[..n]);
    phase_normalise::<V>(&mut s, p.fat_zero, &p.lowpass);
    let mut tile = [[0.0f32; 15]; 15];
    tile_rows::<V, false>(&s, p.max_y.min(6) + 2, &mut tile);
    find_peak(&tile, p.max_x, p.max_y, p.fit)
}

/// A located correlation maximum.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Peak {
    /// Sub-pixel position of the maximum (x right, y down), pixels.
    pub x: f32,
    pub y: f32,
    /// Correlation value at the maximum (normalised: ~1 for a perfect match).
    pub strength: f32,
}

/// Peak-fit method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PeakFit {
    /// Parabola through the maximum and its two neighbours on each axis.
    Quadratic,
    /// Centre of mass of the positive part within ±1 px of the integer maximum (3×3).
    CentreOfMass,
}

/// Finds the maximum within `|x| ≤ max_x`, `|y| ≤ max_y` and refines it.
pub fn find_peak(c: &Corr15, max_x: usize, max_y: usize, fit: PeakFit) -> Peak {
    find_peak_by(|y, x| c[y][x], max_x, max_y, fit)
}

/// [`find_peak`] of the tile `c` multiplied pointwise by `weights` (without forming it).
#[inline]
pub fn find_peak_weighted(
    c: &Corr15,
    weights: &Corr15,
    max_x: usize,
    max_y: usize,
    fit: PeakFit,
) -> Peak {
    find_peak_weighted_lanes::<F8>(c, weights, max_x, max_y, fit)
}

/// [`find_peak_weighted`] on lanes `V`. With `max_x ≥ 4` a window row is two overlapping
/// 8-lane loads, so the maximum is found without a data-dependent branch per sample (those
/// mispredict about every other sample on a noisy tile); then one scan finds its first position.
#[inline(always)]
pub fn find_peak_weighted_lanes<V: Simd8>(
    c: &Corr15,
    weights: &Corr15,
    max_x: usize,
    max_y: usize,
    fit: PeakFit,
) -> Peak {
    let (max_x, max_y) = (max_x.min(6), max_y.min(6));
    let v = |y: usize, x: usize| c[y][x] * weights[y][x];
    if max_x < 4 {
        return find_peak_by(v, max_x, max_y, fit);
    }
    let lanes = |row: &[f32; 15], from: usize| -> [f32; 8] {
        let mut l = [0.0; 8];
        l.copy_from_slice(&row[from..from + 8]);
        l
    };
    let mut m = V::splat(f32::NEG_INFINITY);
    for y in 7 - max_y..=7 + max_y {
        // Columns 7 − max_x .. 14 − max_x and max_x .. max_x + 7: together |x| ≤ max_x.
        for from in [7 - max_x, max_x] {
            let p = V::prod(
                V::load(&lanes(&c[y], from)),
                V::load(&lanes(&weights[y], from)),
            );
            m = p.max(m);
        }
    }
    let best = m.hmax();
    let (mut bx, mut by) = (7, 7);
    if best > f32::NEG_INFINITY {
        'scan: for y in 7 - max_y..=7 + max_y {
            for x in 7 - max_x..=7 + max_x {
                if v(y, x) == best {
                    (bx, by) = (x, y);
                    break 'scan;
                }
            }
        }
    }
    refine_peak(v, bx, by, best, fit)
}

/// [`find_peak`] over a tile given by its values `v(y + 7, x + 7)`; reads only
/// `|x| ≤ max_x + 1`, `|y| ≤ max_y + 1` (max 6).
#[inline(always)]
pub fn find_peak_by(
    v: impl Fn(usize, usize) -> f32,
    max_x: usize,
    max_y: usize,
    fit: PeakFit,
) -> Peak {
    let (max_x, max_y) = (max_x.min(6), max_y.min(6));
    let (mut bx, mut by, mut best) = (7usize, 7usize, f32::NEG_INFINITY);
    for y in 7 - max_y..=7 + max_y {
        for x in 7 - max_x..=7 + max_x {
            let c = v(y, x);
            if c > best {
                best = c;
                bx = x;
                by = y;
            }
        }
    }
    refine_peak(v, bx, by, best, fit)
}

/// The sub-pixel peak around the integer maximum `best` at `(bx, by)` (tile indices, 1..=13).
#[inline(always)]
fn refine_peak(
    v: impl Fn(usize, usize) -> f32,
    bx: usize,
    by: usize,
    best: f32,
    fit: PeakFit,
) -> Peak {
    match fit {
        PeakFit::Quadratic => {
            let fit1 = |m: f32, z: f32, p: f32| {
                let denom = m - 2.0 * z + p;
                if denom < -1e-12 {
                    (0.5 * (m - p) / denom).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            // Along x, fit the sum of the three rows around the maximum: the same vertex for a
            // separable peak, with a third of the noise variance.
            let col = |x: usize| v(by - 1, x) + v(by, x) + v(by + 1, x);
            let dx = fit1(col(bx - 1), col(bx), col(bx + 1));
            let dy = fit1(v(by - 1, bx), best, v(by + 1, bx));
            // Value at the vertex of the parabola along x (the disparity axis).
            let (m, p) = (v(by, bx - 1), v(by, bx + 1));
            let strength = best + 0.25 * (p - m) * dx;
            Peak {
                x: bx as f32 - 7.0 + dx,
                y: by as f32 - 7.0 + dy,
                strength,
            }
        }
        PeakFit::CentreOfMass => {
            let (mut sw, mut sx, mut sy) = (0.0f32, 0.0f32, 0.0f32);
            let floor = best * 0.0;
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    let w =
                        (v((by as i32 + dy) as usize, (bx as i32 + dx) as usize) - floor).max(0.0);
                    sw += w;
                    sx += w * dx as f32;
                    sy += w * dy as f32;
                }
            }
            let (ox, oy) = if sw > 0.0 {
                (sx / sw, sy / sw)
            } else {
                (0.0, 0.0)
            };
            Peak {
                x: bx as f32 - 7.0 + ox,
                y: by as f32 - 7.0 + oy,
                strength: best,
            }
        }
    }
}
