//! Kernel tests of the tile processor against f64 definitions by formula: DCT-IV/DST-IV and their
//! relation, the MCLT fold, the Bayer symmetry identities, perfect reconstruction, fractional
//! shifts by the phase rotator, transform-domain convolution and the correlation tile — each on
//! every kernel table this machine can run (`Kernels::available`: AVX2+FMA where detected,
//! portable f32, and the fixed-point armv7 path), and the tables against each other.

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

use std::f64::consts::PI;

use camd::tileproc::BayerPattern;
use camd::tileproc::kernels::corr;
use camd::tileproc::kernels::dtt;
use camd::tileproc::kernels::mclt::{self, Tile16};
use camd::tileproc::kernels::table::{KernelSet, Kernels};
use camd::tileproc::kernels::types::{Block8, Clt, Spectrum};

/// Deterministic pseudo-random numbers in [-1, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

fn dct4_def(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|k| {
            (2.0 / n as f64).sqrt()
                * (0..n)
                    .map(|i| x[i] * (PI / n as f64 * (i as f64 + 0.5) * (k as f64 + 0.5)).cos())
                    .sum::<f64>()
        })
        .collect()
}

fn dst4_def(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|k| {
            (2.0 / n as f64).sqrt()
                * (0..n)
                    .map(|i| x[i] * (PI / n as f64 * (i as f64 + 0.5) * (k as f64 + 0.5)).sin())
                    .sum::<f64>()
        })
        .collect()
}

/// 2-D transform by definition on `[row][col]`: horizontal along columns, vertical along rows.
fn dtt2_def(b: &[[f64; 8]; 8], h_sine: bool, v_sine: bool) -> [[f64; 8]; 8] {
    let f = |x: &[f64], sine: bool| if sine { dst4_def(x) } else { dct4_def(x) };
    let mut tmp = [[0.0; 8]; 8];
    for y in 0..8 {
        let r = f(&b[y], h_sine);
        tmp[y].copy_from_slice(&r);
    }
    let mut out = [[0.0; 8]; 8];
    for x in 0..8 {
        let col: Vec<f64> = (0..8).map(|y| tmp[y][x]).collect();
        let r = f(&col, v_sine);
        for y in 0..8 {
            out[y][x] = r[y];
        }
    }
    out
}

#[test]
fn dct4_and_dst4_match_their_definitions() {
    let mut rng = Rng(1);
    for _ in 0..20 {
        let x: [f32; 8] = std::array::from_fn(|_| rng.next() as f32);
        let xd: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let (c, s) = (dtt::dct4(&x), dtt::dst4(&x));
        let (cd, sd) = (dct4_def(&xd), dst4_def(&xd));
        for k in 0..8 {
            assert!((c[k] as f64 - cd[k]).abs() < 2e-6, "DCT-IV k={k}");
            assert!((s[k] as f64 - sd[k]).abs() < 2e-6, "DST-IV k={k}");
        }
        // The relation: DST-IV(x)_k = (-1)^k DCT-IV(reversed x)_k (and the seed's form:
        // DST-IV(x) = reversed DCT-IV of x with odd samples negated).
        let rev: Vec<f64> = xd.iter().rev().copied().collect();
        let alt: Vec<f64> = xd
            .iter()
            .enumerate()
            .map(|(i, v)| if i % 2 == 1 { -v } else { *v })
            .collect();
        let (cr, ca) = (dct4_def(&rev), dct4_def(&alt));
        for k in 0..8 {
            let sign = if k % 2 == 1 { -1.0 } else { 1.0 };
            assert!((sd[k] - sign * cr[k]).abs() < 1e-12);
            assert!((sd[k] - ca[7 - k]).abs() < 1e-12);
        }
        // Self-inverse.
        let back = dtt::dct4(&c);
        for k in 0..8 {
            assert!((back[k] - x[k]).abs() < 2e-6);
        }
    }
}

/// Tolerance of a kernel table: `f32_tolerance` for the f32 tables; the fixed-point table (the
/// armv7 NEON path, docs/tileproc.md) is accurate to about 1e-3 of full scale by design.
fn tolerance(kernels: &Kernels, f32_tolerance: f64, fixed_tolerance: f64) -> f64 {
    if kernels.set() == KernelSet::FixedPoint {
        fixed_tolerance
    } else {
        f32_tolerance
    }
}

#[test]
fn the_tables_are_the_detected_one_and_every_other_once() {
    let sets: Vec<KernelSet> = Kernels::available().map(Kernels::set).collect();
    assert_eq!(sets[0], Kernels::detect().set());
    assert!(sets.contains(&KernelSet::Portable) && sets.contains(&KernelSet::FixedPoint));
    for (i, s) in sets.iter().enumerate() {
        assert!(!sets[i + 1..].contains(s), "{s:?} twice in {sets:?}");
    }
    let expected = if cfg!(target_arch = "arm") {
        KernelSet::FixedPoint
    } else if let Some(avx2) = Kernels::avx2_fma() {
        avx2.set()
    } else {
        KernelSet::Portable
    };
    assert_eq!(Kernels::detect().set(), expected);
}

#[test]
fn two_dimensional_transforms_match_definition_on_every_table() {
    let mut rng = Rng(2);
    let mut b = Block8::ZERO;
    let mut bd = [[0.0f64; 8]; 8];
    for y in 0..8 {
        for x in 0..8 {
            let v = rng.next();
            b.0[y][x] = v as f32;
            bd[y][x] = v;
        }
    }
    for kernels in Kernels::available() {
        for (hs, vs) in [(false, false), (true, false), (false, true), (true, true)] {
            let want = dtt2_def(&bd, hs, vs);
            let mut got = b;
            kernels.dtt_2d(&mut got, hs, vs);
            for y in 0..8 {
                for x in 0..8 {
                    assert!(
                        (got.0[y][x] as f64 - want[y][x]).abs() < tolerance(kernels, 5e-6, 3e-3),
                        "{kernels:?} h_sine {hs} v_sine {vs} ({y},{x})"
                    );
                }
            }
        }
    }
}

fn sine_window_f64(n: usize, frac: f64) -> f64 {
    (PI * (n as f64 + 0.5 - frac) / 16.0).sin()
}

/// MCLT by definition: components of the windowed tile (window moved by `frac`).
fn mclt_def(t: &[[f64; 16]; 16], frac: [f64; 2]) -> [[[f64; 8]; 8]; 4] {
    let mut out = [[[0.0; 8]; 8]; 4];
    for ky in 0..8 {
        for kx in 0..8 {
            let wx = (kx as f64 + 0.5) * PI / 8.0;
            let wy = (ky as f64 + 0.5) * PI / 8.0;
            let mut acc = [0.0; 4];
            for y in 0..16 {
                for x in 0..16 {
                    let v = t[y][x] * sine_window(x, frac[0]) * sine_window(y, frac[1]);
                    let (ax, ay) = (wx * (x as f64 + 4.5), wy * (y as f64 + 4.5));
                    acc[0] += v * ax.cos() * ay.cos();
                    acc[1] += v * ax.sin() * ay.cos();
                    acc[2] += v * ax.cos() * ay.sin();
                    acc[3] += v * ax.sin() * ay.sin();
                }
            }
            for c in 0..4 {
                out[c][ky][kx] = acc[c] * 2.0 / 8.0;
            }
        }
    }
    out
}

fn sine_window(n: usize, frac: f64) -> f64 {
    sine_window_f64(n, frac)
}

fn components(c: &Clt) -> [&Block8; 4] {
    [&c.cc, &c.sc, &c.cs, &c.ss]
}

fn random_tile(seed: u64) -> (Tile16, [[f64; 16]; 16]) {
    let mut rng = Rng(seed);
    let mut t = [[0.0f32; 16]; 16];
    let mut td = [[0.0f64; 16]; 16];
    for y in 0..16 {
        for x in 0..16 {
            let v = rng.next();
            t[y][x] = v as f32;
            td[y][x] = v;
        }
    }
    (t, td)
}

#[test]
fn mclt_without_shift_matches_definition() {
    let (t, td) = random_tile(3);
    let want = mclt_def(&td, [0.0, 0.0]);
    for kernels in Kernels::available() {
        let clt = kernels.mclt_mono(&t, [0.0, 0.0]);
        for (c, block) in components(&clt).iter().enumerate() {
            for ky in 0..8 {
                for kx in 0..8 {
                    assert!(
                        (block.0[ky][kx] as f64 - want[c][ky][kx]).abs()
                            < tolerance(kernels, 1e-5, 5e-3),
                        "{kernels:?} component {c} ({ky},{kx})"
                    );
                }
            }
        }
    }
}

#[test]
fn phase_rotator_matches_definition_of_shifted_transform() {
    // The rotator applied to the transform of x(n)w(n-f) equals, by definition,
    // Σ x(n) w(n-f) e^{-jω(n + n0 - f)}: rotate the definition's complex quadrants by e^{+jωf}.
    let (t, td) = random_tile(4);
    let frac = [0.31f32, -0.42f32];
    let raw = mclt_def(&td, [frac[0] as f64, frac[1] as f64]);
    let clts: Vec<(&Kernels, Clt)> = Kernels::available()
        .map(|k| (k, k.mclt_mono(&t, frac)))
        .collect();
    for ky in 0..8 {
        for kx in 0..8 {
            let (cc, sc, cs, ss) = (
                raw[0][ky][kx],
                raw[1][ky][kx],
                raw[2][ky][kx],
                raw[3][ky][kx],
            );
            let px = -(kx as f64 + 0.5) * PI / 8.0 * frac[0] as f64;
            let py = -(ky as f64 + 0.5) * PI / 8.0 * frac[1] as f64;
            let (chx, shx, cvy, svy) = (px.cos(), px.sin(), py.cos(), py.sin());
            let cc1 = cc * chx - sc * shx;
            let sc1 = cc * shx + sc * chx;
            let cs1 = cs * chx - ss * shx;
            let ss1 = cs * shx + ss * chx;
            let want = [
                cc1 * cvy - cs1 * svy,
                sc1 * cvy - ss1 * svy,
                cc1 * svy + cs1 * cvy,
                sc1 * svy + ss1 * cvy,
            ];
            for (kernels, clt) in &clts {
                for (c, block) in components(clt).iter().enumerate() {
                    assert!(
                        (block.0[ky][kx] as f64 - want[c]).abs() < tolerance(kernels, 2e-5, 5e-3),
                        "{kernels:?} component {c} ({ky},{kx})"
                    );
                }
            }
        }
    }
}

#[test]
fn bayer_mclt_equals_monochrome_mclt_of_each_colour_plane() {
    // Four 2-D DCT-IVs for three colours must give the same components as twelve.
    let (t, _) = random_tile(5);
    for (kernels, pattern) in Kernels::available().flat_map(|k| {
        [
            BayerPattern::Rggb,
            BayerPattern::Grbg,
            BayerPattern::Gbrg,
            BayerPattern::Bggr,
        ]
        .map(|p| (k, p))
    }) {
        bayer_equals_monochrome(kernels, pattern, &t);
    }
}

fn bayer_equals_monochrome(kernels: &Kernels, pattern: BayerPattern, t: &Tile16) {
    {
        for (x0, y0) in [(10i64, 20i64), (11, 20), (10, 21), (-3, 7)] {
            let frac = [0.27f32, -0.13f32];
            let lat = mclt::lattices_of(t);
            let bayer = kernels.mclt_bayer(&lat, pattern, x0, y0, frac);
            for colour in 0..3 {
                let mut masked = [[0.0f32; 16]; 16];
                for y in 0..16 {
                    for x in 0..16 {
                        let (ax, ay) = (
                            (x0 + x as i64).rem_euclid(2) as usize,
                            (y0 + y as i64).rem_euclid(2) as usize,
                        );
                        if pattern.colour_of_parity(ay, ax) == colour {
                            masked[y][x] = t[y][x];
                        }
                    }
                }
                let mono = kernels.mclt_mono(&masked, frac);
                for (a, b) in components(&bayer[colour]).iter().zip(components(&mono)) {
                    for ky in 0..8 {
                        for kx in 0..8 {
                            assert!(
                                ((a.0[ky][kx] - b.0[ky][kx]).abs() as f64)
                                    < tolerance(kernels, 2e-5, 5e-3),
                                "{kernels:?} {pattern:?} origin ({x0},{y0}) colour {colour}"
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Overlap-add reconstruction of an image through tiles at stride 8.
fn reconstruct(
    kernels: &Kernels,
    img: &[f32],
    w: usize,
    h: usize,
    kernel: Option<&Clt>,
) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    let mut ty = 0;
    while ty + 16 <= h {
        let mut tx = 0;
        while tx + 16 <= w {
            let mut t = [[0.0f32; 16]; 16];
            for y in 0..16 {
                for x in 0..16 {
                    t[y][x] = img[(ty + y) * w + tx + x];
                }
            }
            let mut clt = kernels.mclt_mono(&t, [0.0, 0.0]);
            if let Some(k) = kernel {
                mclt::apply_kernel(&mut clt, k);
            }
            let back = kernels.imclt(&clt);
            for y in 0..16 {
                for x in 0..16 {
                    out[(ty + y) * w + tx + x] += back[y][x];
                }
            }
            tx += 8;
        }
        ty += 8;
    }
    out
}

#[test]
fn imclt_of_mclt_reconstructs_the_interior() {
    let (w, h) = (64, 48);
    let mut rng = Rng(6);
    let img: Vec<f32> = (0..w * h).map(|_| 0.5 + 0.5 * rng.next() as f32).collect();
    // Relative to the image's full scale (peak magnitude): f32 arithmetic gives a few 1e-7.
    let peak = img.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for kernels in Kernels::available() {
        let out = reconstruct(kernels, &img, w, h, None);
        let mut worst = 0.0f32;
        for y in 8..h - 8 {
            for x in 8..w - 8 {
                worst = worst.max((img[y * w + x] - out[y * w + x]).abs() / peak);
            }
        }
        assert!(
            (worst as f64) < tolerance(kernels, 1e-5, 5e-3),
            "{kernels:?}: worst reconstruction error relative to full scale {worst}"
        );
    }
}

/// Band-limited test image: a few sinusoids well below Nyquist.
fn band_limited(x: f64, y: f64) -> f64 {
    0.5 + 0.20 * (0.61 * x + 0.23 * y + 0.3).sin()
        + 0.15 * (0.37 * x - 0.71 * y + 1.1).cos()
        + 0.10 * (1.05 * x + 0.47 * y + 2.0).sin()
        + 0.08 * (-0.29 * x + 1.13 * y + 0.7).cos()
}

#[test]
fn fractional_shift_by_rotator_equals_exact_shift_of_band_limited_image() {
    // Transform at an integer window with the true centre `frac` away, versus the transform of
    // the image sampled exactly around the true centre. Stated tolerance: 1 % of the tile's
    // coefficient RMS for every component (the residual is the windowed product's spectrum
    // beyond Nyquist, ~0.3 % here).
    for kernels in Kernels::available() {
        fractional_shift_by_rotator(kernels);
    }
}

fn fractional_shift_by_rotator(kernels: &Kernels) {
    let mut worst = 0.0f64;
    for &frac in &[[0.5f32, 0.0], [-0.37, 0.21], [0.13, -0.5], [0.45, 0.45]] {
        let (x0, y0) = (20.0, 30.0);
        let mut integer = [[0.0f32; 16]; 16];
        let mut exact = [[0.0f32; 16]; 16];
        for y in 0..16 {
            for x in 0..16 {
                integer[y][x] = band_limited(x0 + x as f64, y0 + y as f64) as f32;
                exact[y][x] = band_limited(
                    x0 + x as f64 + frac[0] as f64,
                    y0 + y as f64 + frac[1] as f64,
                ) as f32;
            }
        }
        let shifted = kernels.mclt_mono(&integer, frac);
        let reference = kernels.mclt_mono(&exact, [0.0, 0.0]);
        let (mut err, mut energy) = (0.0f64, 0.0f64);
        for (a, b) in components(&shifted).iter().zip(components(&reference)) {
            for (u, v) in a.0.iter().flatten().zip(b.0.iter().flatten()) {
                err += ((u - v) as f64).powi(2);
                energy += (*v as f64).powi(2);
            }
        }
        worst = worst.max((err / energy).sqrt());
    }
    assert!(
        worst < 0.01,
        "{kernels:?}: relative RMS error of the shifted transform {worst}"
    );
}

#[test]
fn symmetric_kernel_in_transform_domain_equals_pixel_convolution() {
    // Gaussian blur kernel σ = 1 px (symmetric in x and y), applied by multiplication.
    let sigma = 1.0f64;
    let mut h = [[0.0f32; 8]; 8];
    let mut norm = 0.0;
    for y in -7i32..=7 {
        for x in -7i32..=7 {
            norm += (-((x * x + y * y) as f64) / (2.0 * sigma * sigma)).exp();
        }
    }
    for y in 0..8 {
        for x in 0..8 {
            h[y][x] = ((-((x * x + y * y) as f64) / (2.0 * sigma * sigma)).exp() / norm) as f32;
        }
    }
    let kernel = mclt::symmetric_kernel(&h);
    let (w, hh) = (80, 64);
    let img: Vec<f32> = (0..w * hh)
        .map(|i| band_limited((i % w) as f64 * 1.7, (i / w) as f64 * 1.7) as f32)
        .collect();
    for kernels in Kernels::available() {
        let rel = convolution_error(kernels, &img, w, hh, &h, &kernel);
        // Stated tolerance 1 %: what remains (0.6 % for σ = 1 px) is data wrapped by the
        // anti-periodic extension of each tile where the kernel reaches past the tile's support.
        eprintln!("{kernels:?}: symmetric kernel: relative RMS error {rel:e}");
        assert!(
            rel < 0.01,
            "{kernels:?}: transform-domain convolution vs pixel convolution: relative RMS {rel}"
        );
    }
}

/// Relative RMS difference of the transform-domain filtering of `img` by `kernel` (the
/// transform of the pixel kernel `h`) from the pixel-domain convolution, in the interior.
fn convolution_error(
    kernels: &Kernels,
    img: &[f32],
    w: usize,
    hh: usize,
    h: &[[f32; 8]; 8],
    kernel: &Clt,
) -> f64 {
    let filtered = reconstruct(kernels, img, w, hh, Some(kernel));
    let (mut err, mut energy) = (0.0f64, 0.0f64);
    for y in 16..hh - 16 {
        for x in 16..w - 16 {
            let mut conv = 0.0f64;
            for dy in -7i32..=7 {
                for dx in -7i32..=7 {
                    conv += h[dy.unsigned_abs() as usize][dx.unsigned_abs() as usize] as f64
                        * img[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize] as f64;
                }
            }
            err += (filtered[y * w + x] as f64 - conv).powi(2);
            energy += (conv - 0.5).powi(2);
        }
    }
    (err / energy).sqrt()
}

#[test]
fn correlation_tile_matches_direct_form_and_peaks_at_the_shift() {
    for kernels in Kernels::available() {
        correlation_tile_matches_direct_form(kernels);
        correlation_peaks_at_the_shift(kernels);
    }
}

fn correlation_tile_matches_direct_form(kernels: &Kernels) {
    let mut rng = Rng(7);
    let mut s = Spectrum::default();
    for b in [&mut s.q1re, &mut s.q1im, &mut s.q2re, &mut s.q2im] {
        for v in b.0.iter_mut().flatten() {
            *v = rng.next() as f32;
        }
    }
    let tile = kernels.correlation_tile(&s);
    for y in -7i32..=7 {
        for x in -7i32..=7 {
            let mut want = 0.0f64;
            for ky in 0..8 {
                for kx in 0..8 {
                    let wx = (kx as f64 + 0.5) * PI / 8.0;
                    let wy = (ky as f64 + 0.5) * PI / 8.0;
                    let (a1, a2) = (wx * x as f64 + wy * y as f64, wx * x as f64 - wy * y as f64);
                    want += s.q1re.0[ky][kx] as f64 * a1.cos() - s.q1im.0[ky][kx] as f64 * a1.sin();
                    want += s.q2re.0[ky][kx] as f64 * a2.cos() - s.q2im.0[ky][kx] as f64 * a2.sin();
                }
            }
            let got = tile[(y + 7) as usize][(x + 7) as usize] as f64;
            assert!(
                (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                "{kernels:?} ({y},{x}): {got} vs {want}"
            );
        }
    }
}

fn correlation_peaks_at_the_shift(kernels: &Kernels) {
    // A against B with A(x) = B(x - 2.3): the normalised correlation peaks at x = +2.3.
    let (mut a, mut b) = ([[0.0f32; 16]; 16], [[0.0f32; 16]; 16]);
    for y in 0..16 {
        for x in 0..16 {
            a[y][x] = band_limited(x as f64 - 1.15, y as f64) as f32;
            b[y][x] = band_limited(x as f64 + 1.15, y as f64) as f32;
        }
    }
    let (ca, cb) = (
        kernels.mclt_mono(&a, [0.0, 0.0]),
        kernels.mclt_mono(&b, [0.0, 0.0]),
    );
    let mut spec = Spectrum::default();
    corr::accumulate_pair(&mut spec, &ca, &cb, 1.0);
    let fz = 0.05 * corr::mean_amplitude(&spec);
    corr::normalise(&mut spec, fz, &corr::lowpass(0.7));
    let peak = corr::find_peak(
        &kernels.correlation_tile(&spec),
        4,
        2,
        corr::PeakFit::Quadratic,
    );
    assert!(
        (peak.x - 2.3).abs() < 0.4 && peak.y.abs() < 0.2,
        "{kernels:?} {peak:?}"
    );
    // Transposed spectrum: the peak moves to y (the fit along x uses three-row sums, along y
    // one column, so the two agree to a few hundredths).
    let t = corr::find_peak(
        &kernels.correlation_tile(&corr::transposed(&spec)),
        2,
        4,
        corr::PeakFit::Quadratic,
    );
    assert!(
        (t.y - peak.x).abs() < 0.03 && (t.x - peak.y).abs() < 0.03,
        "{kernels:?} {t:?} vs {peak:?}"
    );
}

/// Largest |a − b| over two component sets, relative to the largest |b|.
fn relative_difference(a: &[Clt], b: &[Clt]) -> f64 {
    let (mut diff, mut peak) = (0.0f64, 0.0f64);
    for (a, b) in a.iter().zip(b) {
        for (x, y) in components(a).iter().zip(components(b)) {
            for (u, v) in x.0.iter().flatten().zip(y.0.iter().flatten()) {
                diff = diff.max((u - v).abs() as f64);
                peak = peak.max(v.abs() as f64);
            }
        }
    }
    diff / peak
}

#[test]
fn every_table_computes_what_the_portable_table_computes() {
    let portable = Kernels::portable();
    let settings = corr::PairSettings {
        weights: [1.0, 2.0, 1.0],
        fat_zero: 0.05,
        lowpass: corr::lowpass_2d(&corr::lowpass(1.15)),
        max_x: 4,
        max_y: 2,
        fit: corr::PeakFit::Quadratic,
    };
    for seed in 10..14 {
        let (t, _) = random_tile(seed);
        // The same texture one and a bit pixels to the right.
        let mut moved = [[0.0f32; 16]; 16];
        for y in 0..16 {
            for x in 0..16 {
                moved[y][x] = t[y][x.saturating_sub(1)];
            }
        }
        let (lat, lat_moved) = (mclt::lattices_of(&t), mclt::lattices_of(&moved));
        let frac = [0.21f32, -0.34f32];
        let want_a = portable.mclt_bayer(&lat, BayerPattern::Gbrg, 4, 6, frac);
        let want_b = portable.mclt_bayer(&lat_moved, BayerPattern::Gbrg, 4, 6, [0.1, -0.34]);
        let want_peak = portable.pair_peak(&want_a, &want_b, &settings);
        let want_inverse = portable.imclt(&want_a[1]);
        for kernels in Kernels::available() {
            let a = kernels.mclt_bayer(&lat, BayerPattern::Gbrg, 4, 6, frac);
            let b = kernels.mclt_bayer(&lat_moved, BayerPattern::Gbrg, 4, 6, [0.1, -0.34]);
            let difference = relative_difference(&a, &want_a);
            assert!(
                difference < tolerance(kernels, 1e-5, 2e-3),
                "{kernels:?} seed {seed}: Bayer MCLT differs by {difference:e} of the peak"
            );
            // The same inputs, so that only the correlation's own arithmetic differs.
            let peak = kernels.pair_peak(&want_a, &want_b, &settings);
            assert!(
                (peak.x - want_peak.x).abs() < 1e-3
                    && (peak.y - want_peak.y).abs() < 1e-3
                    && (peak.strength - want_peak.strength).abs()
                        < 1e-4 * want_peak.strength.abs().max(1.0),
                "{kernels:?} seed {seed}: {peak:?} vs {want_peak:?}"
            );
            let inverse = kernels.imclt(&want_a[1]);
            let scale = want_inverse
                .iter()
                .flatten()
                .fold(0.0f32, |m, v| m.max(v.abs()));
            for (u, v) in inverse.iter().flatten().zip(want_inverse.iter().flatten()) {
                assert!(
                    (((u - v) / scale).abs() as f64) < tolerance(kernels, 1e-5, 2e-3),
                    "{kernels:?} seed {seed}: inverse {u} vs {v}"
                );
            }
            // The Bayer MCLT of the fixed-point table must still find the shift.
            let own = kernels.pair_peak(&a, &b, &settings);
            assert!(
                ((own.x - want_peak.x).abs() as f64) < tolerance(kernels, 1e-3, 0.05),
                "{kernels:?} seed {seed}: {own:?} vs {want_peak:?}"
            );
        }
    }
}
