//! Kernel benchmarks, each beside the same stage built on the `rustdct` crate, in the same run:
//! 2-D 8×8 DCT-IV, the 16×16 Bayer MCLT tile (three colours), and one tile-pair correlation
//! (three colours → normalised spectrum → 15×15 tile → peak). Criterion measures each; an
//! interleaved timing loop (alternating rounds of ours and the peer's, medians) then prints ns
//! per operation and the ratio. The peers live in `tileproc_peer.rs`.
//! `cargo bench --bench tileproc`; ours run on the detected kernel table, or on the one named by
//! `TILEPROC_KERNELS` (`Avx2Fma`, `Portable`, `FixedPoint`).

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

mod tileproc_peer;

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};

use camd::tileproc::BayerPattern;
use camd::tileproc::kernels::corr::{self, PeakFit};
use camd::tileproc::kernels::mclt::{self, Lattices, Tile16};
use camd::tileproc::kernels::table::{KernelSet, Kernels};
use camd::tileproc::kernels::types::{Block8, Clt};
use tileproc_peer::Peer;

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

/// The kernel table ours run on: `TILEPROC_KERNELS` if set (one of the tables this machine
/// can run), else the detected one.
fn kernel_table() -> &'static Kernels {
    let Ok(name) = std::env::var("TILEPROC_KERNELS") else {
        return Kernels::detect();
    };
    Kernels::available()
        .find(|k| format!("{:?}", k.set()).eq_ignore_ascii_case(&name))
        .unwrap_or_else(|| {
            let names: Vec<_> = Kernels::available()
                .map(|k| format!("{:?}", k.set()))
                .collect();
            panic!("TILEPROC_KERNELS={name}: this machine runs {names:?}")
        })
}

/// Ours: one tile-pair correlation over three colours (the same settings as the peer's).
fn ours_correlate(
    k: &Kernels,
    a: &[Clt; 3],
    b: &[Clt; 3],
    settings: &corr::PairSettings,
) -> corr::Peak {
    k.pair_peak(a, b, settings)
}

/// Interleaved timing of ours and the peer: `ROUNDS` alternating rounds of `iterations`
/// calls each; returns the median ns per call of each and the median of the per-round ratios
/// (rounds side by side see the same machine load).
fn side_by_side(
    mut ours: impl FnMut(),
    mut theirs: impl FnMut(),
    iterations: u32,
) -> (f64, f64, f64) {
    const ROUNDS: usize = 15;
    let round = |f: &mut dyn FnMut()| {
        let t = Instant::now();
        for _ in 0..iterations {
            f();
        }
        t.elapsed().as_nanos() as f64 / iterations as f64
    };
    let (mut a, mut b, mut r) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let (x, y) = (round(&mut ours), round(&mut theirs));
        a.push(x);
        b.push(y);
        r.push(y / x);
    }
    (median(a), median(b), median(r))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn benches(c: &mut Criterion) {
    let k = kernel_table();
    let mut peer = Peer::new();
    let block = test_block();
    let tile = test_tile();
    let lattices: Lattices = mclt::lattices_of(&tile);
    let frac = [0.31f32, -0.22f32];
    let a = k.mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, frac);
    let b = k.mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, [0.1, 0.05]);

    // The peers compute the same thing (the fixed-point table to its precision, ≈ 1e-3 of a
    // block's peak).
    let tolerance = if k.set() == KernelSet::FixedPoint {
        1e-2
    } else {
        1e-4
    };
    let (mine, theirs) = (
        k.mclt_bayer(&lattices, BayerPattern::Rggb, 0, 0, frac),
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
                    (u - v).abs() < tolerance,
                    "rustdct peer MCLT differs: {u} vs {v}"
                );
            }
        }
    }
    let lowpass = corr::lowpass(1.15);
    let settings = corr::PairSettings {
        weights: [1.0; 3],
        fat_zero: 5.0,
        lowpass: corr::lowpass_2d(&lowpass),
        max_x: 4,
        max_y: 2,
        fit: PeakFit::Quadratic,
    };
    let (p1, p2) = (
        ours_correlate(k, &a, &b, &settings),
        peer.correlate(&a, &b, &lowpass),
    );
    assert!(
        (p1.x - p2.x).abs() < 1e-3 && (p1.y - p2.y).abs() < 1e-3,
        "rustdct peer correlation differs: {p1:?} vs {p2:?}"
    );

    c.bench_function("dct4_2d/camd", |bn| {
        bn.iter(|| {
            let mut x = black_box(block);
            k.dtt_2d(&mut x, false, false);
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
            k.mclt_bayer(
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
        bn.iter(|| ours_correlate(k, black_box(&a), black_box(&b), &settings))
    });
    c.bench_function("pair_correlation/rustdct", |bn| {
        bn.iter(|| peer.correlate(black_box(&a), black_box(&b), &lowpass))
    });

    // Same-run ratios.
    let n = 20_000;
    let (ours, theirs, ratio) = side_by_side(
        || {
            let mut x = black_box(block);
            k.dtt_2d(&mut x, false, false);
            black_box(x);
        },
        || {
            let mut x = black_box(block);
            peer.dct4_2d(&mut x);
            black_box(x);
        },
        n,
    );
    println!(
        "ratio 2-D 8×8 DCT-IV: camd {ours:.1} ns, rustdct {theirs:.1} ns, {ratio:.1}× ({:?})",
        k.set()
    );
    let (ours, theirs, ratio) = side_by_side(
        || {
            black_box(k.mclt_bayer(black_box(&lattices), BayerPattern::Rggb, 0, 0, frac));
        },
        || {
            black_box(peer.mclt_bayer(black_box(&tile), BayerPattern::Rggb, frac));
        },
        n / 4,
    );
    println!("ratio 16×16 Bayer MCLT tile: camd {ours:.1} ns, rustdct {theirs:.1} ns, {ratio:.1}×");
    let (ours, theirs, ratio) = side_by_side(
        || {
            black_box(ours_correlate(k, black_box(&a), black_box(&b), &settings));
        },
        || {
            black_box(peer.correlate(black_box(&a), black_box(&b), &lowpass));
        },
        n / 4,
    );
    println!("ratio tile-pair correlation: camd {ours:.1} ns, rustdct {theirs:.1} ns, {ratio:.1}×");
}

criterion_group!(tileproc, benches);
criterion_main!(tileproc);
