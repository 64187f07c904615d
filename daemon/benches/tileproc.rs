//! Kernel benchmarks, each beside the same stage built on the `rustdct` crate, in the same run:
//! 2-D 8×8 DCT-IV, the 16×16 Bayer MCLT tile (three colours), and one tile-pair correlation
//! (three colours → normalised spectrum → 15×15 tile → peak). Criterion measures each; a short
//! interleaved timing loop then prints ns per operation and the ratio.
//! `cargo bench --bench tileproc`.

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use rustdct::{Dct2, Dct4, DctPlanner, Dst2};

use camd::tileproc::BayerPattern;
use camd::tileproc::kernels::corr::{self, PeakFit, Spectrum};
use camd::tileproc::kernels::dtt::{self, Block8};
use camd::tileproc::kernels::mclt::{self, Clt, Lattices, Tile16};

fn test_block() -> Block8 {
    let mut b = Block8::ZERO;
    for (i, v) in b.0.iter_mut().flatten().enumerate() {
        *v = ((i * 37 % 23) as f32 - 11.0) * 0.05;
    }
    b
}

fn test_tile() -> Tile16 {
    let mut t = [[0.0f32; 16]; 16];
    for (y, row) in t.iter_mut().enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            *v = 0.5 + 0.3 * ((x * 7 + y * 13) as f32 * 0.37).sin();
        }
    }
    t
}

/// The rustdct peers.
struct Peer {
    dct4: Arc<dyn Dct4<f32>>,
    dct2: Arc<dyn Dct2<f32>>,
    dst2: Arc<dyn Dst2<f32>>,
    scratch: Vec<f32>,
}

impl Peer {
    fn new() -> Peer {
        let mut planner = DctPlanner::new();
        let dct4 = planner.plan_dct4(8);
        let dct2 = planner.plan_dct2(8);
        let dst2 = planner.plan_dst2(8);
        let len = dct4
            .get_scratch_len()
            .max(dct2.get_scratch_len())
            .max(dst2.get_scratch_len());
        Peer {
            dct4,
            dct2,
            dst2,
            scratch: vec![0.0; len],
        }
    }

    /// Orthonormal 2-D DCT-IV with rustdct: rows, transpose, rows, transpose.
    fn dct4_2d(&mut self, b: &mut Block8) {
        for row in b.0.iter_mut() {
            self.dct4.process_dct4_with_scratch(row, &mut self.scratch);
        }
        let mut t = b.transposed();
        for row in t.0.iter_mut() {
            self.dct4.process_dct4_with_scratch(row, &mut self.scratch);
        }
        *b = t.transposed();
        // rustdct's DCT-IV is unnormalised: √(2/8) per pass.
        for v in b.0.iter_mut().flatten() {
            *v *= 0.25;
        }
    }

    /// Bayer MCLT with rustdct transforms: per colour, window + cosine fold of the masked tile,
    /// one 2-D DCT-IV (two for green, as the symmetries allow), flips, phase rotation.
    fn mclt_bayer(&mut self, tile: &Tile16, pattern: BayerPattern, frac: [f32; 2]) -> [Clt; 3] {
        let (wx, wy) = (mclt::sine_window(frac[0]), mclt::sine_window(frac[1]));
        let mut out = [Clt::default(); 3];
        for (colour, clt) in out.iter_mut().enumerate() {
            let mut masked = [[0.0f32; 16]; 16];
            for y in 0..16 {
                for x in 0..16 {
                    if pattern.colour_of_parity(y, x) == colour {
                        masked[y][x] = tile[y][x] * wx[x] * wy[y];
                    }
                }
            }
            let fold = |t: &[[f32; 16]; 16], h_sine: bool| {
                let mut rows = [[0.0f32; 16]; 8];
                for j in 0..4 {
                    for x in 0..16 {
                        rows[j][x] = -t[11 - j][x] - t[12 + j][x];
                        rows[4 + j][x] = t[j][x] - t[7 - j][x];
                    }
                }
                let mut b = Block8::ZERO;
                for (dst, src) in b.0.iter_mut().zip(&rows) {
                    *dst = mclt::fold16(src, h_sine);
                }
                b
            };
            let mut cc = fold(&masked, false);
            self.dct4_2d(&mut cc);
            let flip_h = |b: &Block8| {
                let mut o = *b;
                o.0.iter_mut().for_each(|r| r.reverse());
                o
            };
            let flip_v = |b: &Block8| {
                let mut o = *b;
                o.0.reverse();
                o
            };
            // Parity (py, px) of this colour's (first) lattice sets the signs of the flips.
            let (py, px) = (0..4)
                .map(|l| (l / 2, l % 2))
                .find(|&(y, x)| pattern.colour_of_parity(y, x) == colour)
                .unwrap_or((0, 0));
            let sgn = |p: usize| if p % 2 == 0 { 1.0f32 } else { -1.0 };
            let scale = |b: Block8, k: f32| {
                let mut o = b;
                o.0.iter_mut().flatten().for_each(|v| *v *= k);
                o
            };
            let (sc, cs, ss) = if colour == 1 {
                // Green: the horizontal-sine component needs its own transform (a DST-IV
                // horizontally = DCT-IV of the reversed fold with alternating output signs).
                let mut sc = fold(&masked, true);
                sc.0.iter_mut().for_each(|r| r.reverse());
                self.dct4_2d(&mut sc);
                sc.0.iter_mut()
                    .for_each(|r| r.iter_mut().skip(1).step_by(2).for_each(|v| *v = -*v));
                let k = sgn(px + py);
                let cs = scale(flip_v(&flip_h(&sc)), k);
                (sc, cs, scale(flip_v(&flip_h(&cc)), k))
            } else {
                (
                    scale(flip_h(&cc), sgn(px)),
                    scale(flip_v(&cc), sgn(py)),
                    scale(flip_v(&flip_h(&cc)), sgn(px + py)),
                )
            };
            *clt = Clt { cc, sc, cs, ss };
            mclt::rotate(clt, [-frac[0], -frac[1]]);
        }
        out
    }

    /// Pair correlation with rustdct for the inverse (DCT-II/DST-II give cos/sin at integers).
    fn correlate(&mut self, a: &[Clt; 3], b: &[Clt; 3]) -> corr::Peak {
        let mut s = Spectrum::default();
        for c in 0..3 {
            for ky in 0..8 {
                for kx in 0..8 {
                    let (acc, asc, acs, ass) = (
                        a[c].cc.0[ky][kx],
                        a[c].sc.0[ky][kx],
                        a[c].cs.0[ky][kx],
                        a[c].ss.0[ky][kx],
                    );
                    let (bcc, bsc, bcs, bss) = (
                        b[c].cc.0[ky][kx],
                        b[c].sc.0[ky][kx],
                        b[c].cs.0[ky][kx],
                        b[c].ss.0[ky][kx],
                    );
                    let (a1r, a1i, a2r, a2i) = (acc - ass, -(asc + acs), acc + ass, acs - asc);
                    let (b1r, b1i, b2r, b2i) = (bcc - bss, -(bsc + bcs), bcc + bss, bcs - bsc);
                    s.q1re.0[ky][kx] += a1r * b1r + a1i * b1i;
                    s.q1im.0[ky][kx] += a1i * b1r - a1r * b1i;
                    s.q2re.0[ky][kx] += a2r * b2r + a2i * b2i;
                    s.q2im.0[ky][kx] += a2i * b2r - a2r * b2i;
                }
            }
        }
        let fz = 5.0 * corr::mean_amplitude(&s);
        corr::normalise(&mut s, fz, &corr::lowpass(1.15));
        // Components, then vertical then horizontal inverse with rustdct.
        let mut comp = [[[0.0f32; 8]; 8]; 4]; // cc, sc, cs, ss as [ky][kx]
        for ky in 0..8 {
            for kx in 0..8 {
                let (r1, i1, r2, i2) = (
                    s.q1re.0[ky][kx],
                    s.q1im.0[ky][kx],
                    s.q2re.0[ky][kx],
                    s.q2im.0[ky][kx],
                );
                comp[0][ky][kx] = r1 + r2;
                comp[1][ky][kx] = -(i1 + i2);
                comp[2][ky][kx] = i2 - i1;
                comp[3][ky][kx] = r2 - r1;
            }
        }
        let mut hc = [[0.0f32; 8]; 15];
        let mut hs = [[0.0f32; 8]; 15];
        for kx in 0..8 {
            let mut col = |m: usize, sine: bool| {
                let mut v: Vec<f32> = (0..8).map(|ky| comp[m][ky][kx]).collect();
                if sine {
                    self.dst2
                        .process_dst2_with_scratch(&mut v, &mut self.scratch);
                } else {
                    self.dct2
                        .process_dct2_with_scratch(&mut v, &mut self.scratch);
                }
                v
            };
            let (vcc, vcs, vsc, vss) = (col(0, false), col(2, true), col(1, false), col(3, true));
            for y in 0..8 {
                let (scs, sss) = if y == 0 {
                    (0.0, 0.0)
                } else {
                    (vcs[y - 1], vss[y - 1])
                };
                hc[7 + y][kx] = vcc[y] + scs;
                hc[7 - y][kx] = vcc[y] - scs;
                hs[7 + y][kx] = vsc[y] + sss;
                hs[7 - y][kx] = vsc[y] - sss;
            }
        }
        let mut tile = [[0.0f32; 15]; 15];
        for row in 0..15 {
            let mut p = hc[row].to_vec();
            let mut q = hs[row].to_vec();
            self.dct2
                .process_dct2_with_scratch(&mut p, &mut self.scratch);
            self.dst2
                .process_dst2_with_scratch(&mut q, &mut self.scratch);
            for x in 0..8 {
                let qv = if x == 0 { 0.0 } else { q[x - 1] };
                tile[row][7 + x] = p[x] + qv;
                tile[row][7 - x] = p[x] - qv;
            }
        }
        corr::find_peak(&tile, 4, 2, PeakFit::Quadratic)
    }
}

/// Ours: one tile-pair correlation over three colours.
fn ours_correlate(a: &[Clt; 3], b: &[Clt; 3]) -> corr::Peak {
    let mut s = Spectrum::default();
    for c in 0..3 {
        corr::accumulate_pair(&mut s, &a[c], &b[c], 1.0);
    }
    let fz = 5.0 * corr::mean_amplitude(&s);
    corr::normalise(&mut s, fz, &corr::lowpass(1.15));
    corr::find_peak(&corr::correlation_tile(&s), 4, 2, PeakFit::Quadratic)
}

/// ns per call of `f`, best of a few rounds.
fn time_ns(mut f: impl FnMut(), iterations: u32) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..iterations {
            f();
        }
        best = best.min(t.elapsed().as_nanos() as f64 / iterations as f64);
    }
    best
}

fn benches(c: &mut Criterion) {
    let mut peer = Peer::new();
    let block = test_block();
    let tile = test_tile();
    let lattices: Lattices = mclt::lattices_of(&tile);
    let frac = [0.31f32, -0.22f32];
    let a = mclt::mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, frac);
    let b = mclt::mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, [0.1, 0.05]);

    // The peers compute the same thing.
    let (mine, theirs) = (
        mclt::mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, frac),
        peer.mclt_bayer(&tile, BayerPattern::Rggb, frac),
    );
    for (m, t) in mine.iter().zip(theirs.iter()) {
        for (x, y) in [
            (&m.cc, &t.cc),
            (&m.sc, &t.sc),
            (&m.cs, &t.cs),
            (&m.ss, &t.ss),
        ] {
            for (u, v) in x.0.iter().flatten().zip(y.0.iter().flatten()) {
                assert!(
                    (u - v).abs() < 1e-4,
                    "rustdct peer MCLT differs: {u} vs {v}"
                );
            }
        }
    }
    let (p1, p2) = (ours_correlate(&a, &b), peer.correlate(&a, &b));
    assert!(
        (p1.x - p2.x).abs() < 1e-3 && (p1.y - p2.y).abs() < 1e-3,
        "rustdct peer correlation differs: {p1:?} vs {p2:?}"
    );

    c.bench_function("dct4_2d/camd", |bn| {
        bn.iter(|| {
            let mut x = black_box(block);
            dtt::dct4_2d(&mut x);
            x
        })
    });
    c.bench_function("dct4_2d/rustdct", |bn| {
        bn.iter(|| {
            let mut x = black_box(block);
            peer.dct4_2d(&mut x);
            x
        })
    });
    c.bench_function("bayer_mclt_tile/camd", |bn| {
        bn.iter(|| {
            mclt::mclt_bayer(
                black_box(&lattices),
                BayerPattern::Rggb,
                0,
                0,
                black_box(frac),
            )
        })
    });
    c.bench_function("bayer_mclt_tile/rustdct", |bn| {
        bn.iter(|| peer.mclt_bayer(black_box(&tile), BayerPattern::Rggb, black_box(frac)))
    });
    c.bench_function("pair_correlation/camd", |bn| {
        bn.iter(|| ours_correlate(black_box(&a), black_box(&b)))
    });
    c.bench_function("pair_correlation/rustdct", |bn| {
        bn.iter(|| peer.correlate(black_box(&a), black_box(&b)))
    });

    // Same-run ratios.
    let n = 20_000;
    let ours = time_ns(
        || {
            let mut x = black_box(block);
            dtt::dct4_2d(&mut x);
            black_box(x);
        },
        n,
    );
    let theirs = time_ns(
        || {
            let mut x = black_box(block);
            peer.dct4_2d(&mut x);
            black_box(x);
        },
        n,
    );
    println!(
        "ratio 2-D 8×8 DCT-IV: camd {ours:.1} ns, rustdct {theirs:.1} ns, {:.1}× ({:?})",
        theirs / ours,
        dtt::simd()
    );
    let ours = time_ns(
        || {
            black_box(mclt::mclt_bayer(
                black_box(&lattices),
                BayerPattern::Rggb,
                0,
                0,
                frac,
            ));
        },
        n / 4,
    );
    let theirs = time_ns(
        || {
            black_box(peer.mclt_bayer(black_box(&tile), BayerPattern::Rggb, frac));
        },
        n / 4,
    );
    println!(
        "ratio 16×16 Bayer MCLT tile: camd {ours:.1} ns, rustdct {theirs:.1} ns, {:.1}×",
        theirs / ours
    );
    let ours = time_ns(
        || {
            black_box(ours_correlate(black_box(&a), black_box(&b)));
        },
        n / 4,
    );
    let theirs = time_ns(
        || {
            black_box(peer.correlate(black_box(&a), black_box(&b)));
        },
        n / 4,
    );
    println!(
        "ratio tile-pair correlation: camd {ours:.1} ns, rustdct {theirs:.1} ns, {:.1}×",
        theirs / ours
    );
}

criterion_group!(tileproc, benches);
criterion_main!(tileproc);
