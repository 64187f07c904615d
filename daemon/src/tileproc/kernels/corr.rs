//! Phase correlation in the transform domain and its 15×15 pixel-domain tile.
//!
//! The four real components are two complex numbers per frequency, one per quadrant:
//! `Q₁ = (CC−SS) − j(SC+CS)` (ω_x > 0, ω_y > 0) and `Q₂ = (CC+SS) − j(SC−CS)` (ω_x > 0, ω_y < 0).
//! A pair correlates as `R_q = A_q·conj(B_q)` (summed over colours with weights), is normalised
//! to phase correlation with a fat zero, `R/(|R| + fz)`, low-pass filtered, and brought back to
//! pixels by the direct form (x, y = −7..7):
//! `c(y, x) = 2 Σ [CC cos(ω_x x)cos(ω_y y) + SC sin(ω_x x)cos(ω_y y) + CS cos(ω_x x)sin(ω_y y)
//! + SS sin(ω_x x)sin(ω_y y)]` with the components of R, evaluated separably (vertical pass over
//! 8 lanes of k_x, then horizontal over 16 lanes of y). With `B(x) = A(x − d)` the correlation of
//! A against B (`R = A·conj(B)`) peaks at `x = −d`; the tile processor correlates left against
//! right, which peaks at `+residual disparity`.
//!
//! Transposing the pixel domain (vertical pairs into the horizontal frame) is
//! `Q₁′ = Q₁ᵀ`, `Q₂′ = conj(Q₂ᵀ)` in the transform domain.

use super::dtt::Block8;
use super::lanes::F8;
use super::mclt::Clt;

/// A correlation spectrum: the two quadrants as (re, im) blocks, `[k_y][k_x]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Spectrum {
    pub q1re: Block8,
    pub q1im: Block8,
    pub q2re: Block8,
    pub q2im: Block8,
}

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

/// Mean modulus over both quadrants.
#[inline(always)]
pub fn mean_amplitude(s: &Spectrum) -> f32 {
    let mut sum = F8::default();
    for ky in 0..8 {
        let (r1, i1, r2, i2) = (
            F8(s.q1re.0[ky]),
            F8(s.q1im.0[ky]),
            F8(s.q2re.0[ky]),
            F8(s.q2im.0[ky]),
        );
        let m1 = r1.mul_add(r1, i1 * i1);
        let m2 = r2.mul_add(r2, i2 * i2);
        for k in 0..8 {
            sum.0[k] += m1.0[k].sqrt() + m2.0[k].sqrt();
        }
    }
    sum.0.iter().sum::<f32>() / 128.0
}

/// Phase-correlation normalisation with a fat zero and a low-pass filter:
/// `R ← R · lpf / (|R| + fat_zero)`; `lpf` is separable, one weight per frequency index.
/// Returns the centre value the pixel-domain tile would have if all phases agreed (the sum of
/// the normalised moduli) — the scale that makes a perfect match's strength 1.
#[inline(always)]
pub fn normalise(s: &mut Spectrum, fat_zero: f32, lpf: &[f32; 8]) -> f32 {
    let mut coherent = F8::default();
    let lx = F8(*lpf);
    for ky in 0..8 {
        let (r1, i1, r2, i2) = (
            F8(s.q1re.0[ky]),
            F8(s.q1im.0[ky]),
            F8(s.q2re.0[ky]),
            F8(s.q2im.0[ky]),
        );
        let m1 = r1.mul_add(r1, i1 * i1);
        let m2 = r2.mul_add(r2, i2 * i2);
        let mut n1 = [0.0; 8];
        let mut n2 = [0.0; 8];
        for k in 0..8 {
            n1[k] = lx.0[k] * lpf[ky] / (m1.0[k].sqrt() + fat_zero);
            n2[k] = lx.0[k] * lpf[ky] / (m2.0[k].sqrt() + fat_zero);
        }
        let (n1, n2) = (F8(n1), F8(n2));
        for k in 0..8 {
            coherent.0[k] += m1.0[k].sqrt() * n1.0[k] + m2.0[k].sqrt() * n2.0[k];
        }
        s.q1re.0[ky] = (r1 * n1).0;
        s.q1im.0[ky] = (i1 * n1).0;
        s.q2re.0[ky] = (r2 * n2).0;
        s.q2im.0[ky] = (i2 * n2).0;
    }
    coherent.0.iter().sum()
}

/// Gaussian low-pass weights `exp(−(σ ωₖ)²/2)`; σ in pixels (0 = no filter).
pub fn lowpass(sigma: f32) -> [f32; 8] {
    std::array::from_fn(|k| {
        let w = (k as f32 + 0.5) * std::f32::consts::PI / 8.0;
        (-(sigma * w).powi(2) / 2.0).exp()
    })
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
#[inline(always)]
pub fn add_spectrum(a: &mut Spectrum, b: &Spectrum) {
    for (x, y) in [
        (&mut a.q1re, &b.q1re),
        (&mut a.q1im, &b.q1im),
        (&mut a.q2re, &b.q2re),
        (&mut a.q2im, &b.q2im),
    ] {
        for ky in 0..8 {
            x.0[ky] = (F8(x.0[ky]) + F8(y.0[ky])).0;
        }
    }
}

/// `cos(ωₖ x)`, x = 0..7 (rows), k = 0..7 (columns).
fn cos_table() -> &'static [[f32; 8]; 8] {
    use std::sync::OnceLock;
    static T: OnceLock<[[f32; 8]; 8]> = OnceLock::new();
    T.get_or_init(|| {
        std::array::from_fn(|x| {
            std::array::from_fn(|k| {
                ((k as f64 + 0.5) * std::f64::consts::PI / 8.0 * x as f64).cos() as f32
            })
        })
    })
}

/// `sin(ωₖ x)`, x = 0..7, k = 0..7.
fn sin_table() -> &'static [[f32; 8]; 8] {
    use std::sync::OnceLock;
    static T: OnceLock<[[f32; 8]; 8]> = OnceLock::new();
    T.get_or_init(|| {
        std::array::from_fn(|x| {
            std::array::from_fn(|k| {
                ((k as f64 + 0.5) * std::f64::consts::PI / 8.0 * x as f64).sin() as f32
            })
        })
    })
}

/// 16 lanes (two F8).
#[derive(Clone, Copy, Default)]
struct F16([F8; 2]);

/// The pixel-domain correlation tile of a (normalised) spectrum.
#[inline(always)]
pub fn to_pixels(s: &Spectrum, cos_t: &[[f32; 8]; 8], sin_t: &[[f32; 8]; 8]) -> Corr15 {
    // Components of R (the factor 2 of the direct form cancels the ½ of the conversion).
    let mut cc = [F8::default(); 8];
    let mut ss = [F8::default(); 8];
    let mut sc = [F8::default(); 8];
    let mut cs = [F8::default(); 8];
    for ky in 0..8 {
        let (r1, i1, r2, i2) = (
            F8(s.q1re.0[ky]),
            F8(s.q1im.0[ky]),
            F8(s.q2re.0[ky]),
            F8(s.q2im.0[ky]),
        );
        cc[ky] = r1 + r2;
        ss[ky] = r2 - r1;
        sc[ky] = -(i1 + i2);
        cs[ky] = i2 - i1;
    }
    // Vertical pass: for y = 0..7, lanes over k_x.
    let mut hc = [F8::default(); 15];
    let mut hs = [F8::default(); 15];
    for y in 0..8 {
        let (cy, sy) = (&cos_t[y], &sin_t[y]);
        let mut vcc = F8::default();
        let mut vcs = F8::default();
        let mut vsc = F8::default();
        let mut vss = F8::default();
        for ky in 0..8 {
            let (c, s) = (F8::splat(cy[ky]), F8::splat(sy[ky]));
            vcc = cc[ky].mul_add(c, vcc);
            vcs = cs[ky].mul_add(s, vcs);
            vsc = sc[ky].mul_add(c, vsc);
            vss = ss[ky].mul_add(s, vss);
        }
        hc[7 + y] = vcc + vcs;
        hc[7 - y] = vcc - vcs;
        hs[7 + y] = vsc + vss;
        hs[7 - y] = vsc - vss;
    }
    // Transpose to lanes over y (15 rows padded to 16).
    let mut tc = [F16::default(); 8];
    let mut ts = [F16::default(); 8];
    for row in 0..15 {
        for k in 0..8 {
            tc[k].0[row / 8].0[row % 8] = hc[row].0[k];
            ts[k].0[row / 8].0[row % 8] = hs[row].0[k];
        }
    }
    let mut out = [[0.0f32; 15]; 15];
    for x in 0..8 {
        let (cx, sx) = (&cos_t[x], &sin_t[x]);
        let mut p = [F8::default(); 2];
        let mut q = [F8::default(); 2];
        for k in 0..8 {
            let (c, s) = (F8::splat(cx[k]), F8::splat(sx[k]));
            for h in 0..2 {
                p[h] = tc[k].0[h].mul_add(c, p[h]);
                q[h] = ts[k].0[h].mul_add(s, q[h]);
            }
        }
        for row in 0..15 {
            let (pv, qv) = (p[row / 8].0[row % 8], q[row / 8].0[row % 8]);
            out[row][7 + x] = pv + qv;
            out[row][7 - x] = pv - qv;
        }
    }
    out
}

/// [`to_pixels`] with the shared tables.
pub fn correlation_tile(s: &Spectrum) -> Corr15 {
    to_pixels(s, cos_table(), sin_table())
}

/// The shared tables (for callers that inline [`to_pixels`]).
pub fn tables() -> (&'static [[f32; 8]; 8], &'static [[f32; 8]; 8]) {
    (cos_table(), sin_table())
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
    let (max_x, max_y) = (max_x.min(6), max_y.min(6));
    let (mut bx, mut by, mut best) = (7usize, 7usize, f32::NEG_INFINITY);
    for y in 7 - max_y..=7 + max_y {
        for x in 7 - max_x..=7 + max_x {
            if c[y][x] > best {
                best = c[y][x];
                bx = x;
                by = y;
            }
        }
    }
    let v = |y: usize, x: usize| c[y][x];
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
