//! The kernel table: one implementation of the pixel kernels, chosen once.
//!
//! A [`Kernels`] value holds the kernels' entry points as plain function pointers, all built on
//! one lane type ([`KernelSet`]):
//! - [`KernelSet::Avx2Fma`] (x86_64): the generic kernels on `M256`, each entry a
//!   `#[target_feature(enable = "avx2,fma")]` function; the table exists only after run-time
//!   detection found both features;
//! - [`KernelSet::Portable`]: on `F8` (SSE on x86_64, scalar where there is no f32 SIMD);
//! - [`KernelSet::FixedPoint`]: on `F8Fixed`, `F8` with the 2-D transforms in fixed-point i32
//!   ([`super::fixed`]) — the armv7 path, where LLVM vectorises integer loops to NEON but not
//!   f32 ones.
//!
//! [`Kernels::detect`] picks the table for this machine once (AVX2+FMA when detected on x86_64,
//! fixed point on armv7, portable otherwise) and caches it; callers keep the `&'static Kernels`
//! and call through it. Tests and benchmarks force a table with [`Kernels::portable`],
//! [`Kernels::fixed_point`] or [`Kernels::avx2_fma`], or take them all from
//! [`Kernels::available`].
//!
//! Code outside the kernels that is itself written over the lane type (the backend's per-task
//! body) implements [`LaneProgram`] and is run by [`Kernels::run`] on the table's lanes: the
//! one place besides the entries where `M256` code is entered.

use std::sync::OnceLock;

use super::corr::{self, Corr15, PairSettings, Peak};
use super::fixed::F8Fixed;
use super::lanes::F8;
use super::mclt::{self, BayerPattern, Lattices, Tile16};
use super::simd8::Simd8;
use super::types::{Block8, Clt, Spectrum};

/// Which implementation a kernel table runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelSet {
    /// AVX2 + FMA on x86_64 (detected at run time).
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    /// Portable f32 lanes (SSE2 on x86_64, scalar elsewhere).
    Portable,
    /// f32 lanes with fixed-point (i32, NEON on armv7) 2-D transforms.
    FixedPoint,
}

/// A computation written over the lane type, which [`Kernels::run`] runs on a table's lanes.
///
/// `run` must be `#[inline(always)]`, and so must everything it calls with `V`: it is
/// compiled into the AVX2+FMA entry, and code that is not inlined there loses the target
/// features (each intrinsic becomes a call).
pub trait LaneProgram {
    type Output;
    fn run<V: Simd8>(self) -> Self::Output;
}

/// One implementation of the pixel kernels (see the module docs).
pub struct Kernels {
    set: KernelSet,
    dtt_2d: fn(&mut Block8, bool, bool),
    mclt_mono: fn(&Tile16, [f32; 2]) -> Clt,
    mclt_bayer: fn(&Lattices, BayerPattern, i64, i64, [f32; 2]) -> [Clt; 3],
    imclt: fn(&Clt) -> Tile16,
    correlation_tile: fn(&Spectrum) -> Corr15,
    pair_peak: fn(&[Clt], &[Clt], &PairSettings) -> Peak,
}

impl std::fmt::Debug for Kernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Kernels").field(&self.set).finish()
    }
}

impl Kernels {
    /// The table of the generic kernels on lanes `V`.
    const fn on<V: Simd8>(set: KernelSet) -> Kernels {
        Kernels {
            set,
            dtt_2d: V::dtt_2d_block,
            mclt_mono: mclt::mclt_mono_lanes::<V>,
            mclt_bayer: mclt::mclt_bayer_lanes::<V>,
            imclt: mclt::imclt_lanes::<V>,
            correlation_tile: corr::correlation_tile_lanes::<V>,
            pair_peak: corr::pair_peak_lanes::<V>,
        }
    }

    /// The best table for this machine, detected on the first call and cached.
    pub fn detect() -> &'static Kernels {
        static CHOSEN: OnceLock<&'static Kernels> = OnceLock::new();
        CHOSEN.get_or_init(|| {
            if let Some(avx2) = Kernels::avx2_fma() {
                avx2
            } else if cfg!(target_arch = "arm") {
                Kernels::fixed_point()
            } else {
                Kernels::portable()
            }
        })
    }

    /// The portable f32 table.
    pub fn portable() -> &'static Kernels {
        static PORTABLE: Kernels = Kernels::on::<F8>(KernelSet::Portable);
        &PORTABLE
    }

    /// The table with fixed-point 2-D transforms (the armv7 NEON path; runs on any target).
    pub fn fixed_point() -> &'static Kernels {
        static FIXED_POINT: Kernels = Kernels::on::<F8Fixed>(KernelSet::FixedPoint);
        &FIXED_POINT
    }

    /// The AVX2+FMA table, if this machine has both features.
    pub fn avx2_fma() -> Option<&'static Kernels> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Some(&avx2::TABLE);
        }
        None
    }

    /// Every table this machine can run: the detected one first, then the others.
    pub fn available() -> impl Iterator<Item = &'static Kernels> {
        let chosen = Kernels::detect();
        let others = [
            Kernels::avx2_fma(),
            Some(Kernels::portable()),
            Some(Kernels::fixed_point()),
        ];
        std::iter::once(chosen).chain(
            others
                .into_iter()
                .flatten()
                .filter(move |k| k.set != chosen.set),
        )
    }

    /// Which implementation this table runs.
    pub fn set(&self) -> KernelSet {
        self.set
    }

    /// In-place orthonormal 2-D 8×8 DCT-IV/DST-IV (`h_sine`/`v_sine` choose DST-IV
    /// horizontally/vertically).
    #[inline]
    pub fn dtt_2d(&self, b: &mut Block8, h_sine: bool, v_sine: bool) {
        (self.dtt_2d)(b, h_sine, v_sine)
    }

    /// MCLT of a full (monochrome) 16×16 tile whose true centre is `frac` from the window
    /// centre ([`mclt::mclt_mono_lanes`]).
    #[inline]
    pub fn mclt_mono(&self, tile: &Tile16, frac: [f32; 2]) -> Clt {
        (self.mclt_mono)(tile, frac)
    }

    /// MCLT of the three colours of a Bayer tile ([`mclt::mclt_bayer_lanes`]).
    #[inline]
    pub fn mclt_bayer(
        &self,
        lat: &Lattices,
        pattern: BayerPattern,
        x0: i64,
        y0: i64,
        frac: [f32; 2],
    ) -> [Clt; 3] {
        (self.mclt_bayer)(lat, pattern, x0, y0, frac)
    }

    /// Inverse MCLT of one tile: the windowed 16×16 contribution to overlap-add.
    #[inline]
    pub fn imclt(&self, clt: &Clt) -> Tile16 {
        (self.imclt)(clt)
    }

    /// The pixel-domain correlation tile of a (normalised) spectrum.
    #[inline]
    pub fn correlation_tile(&self, s: &Spectrum) -> Corr15 {
        (self.correlation_tile)(s)
    }

    /// One tile-pair correlation ([`corr::pair_peak_lanes`]).
    #[inline]
    pub fn pair_peak(&self, a: &[Clt], b: &[Clt], settings: &PairSettings) -> Peak {
        (self.pair_peak)(a, b, settings)
    }

    /// Runs `program` on this table's lanes.
    #[inline]
    pub fn run<P: LaneProgram>(&self, program: P) -> P::Output {
        match self.set {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: only the AVX2+FMA table has this set, and `avx2_fma` hands it out only
            // after detecting both features.
            KernelSet::Avx2Fma => unsafe { avx2::run(program) },
            KernelSet::Portable => program.run::<F8>(),
            KernelSet::FixedPoint => program.run::<F8Fixed>(),
        }
    }
}

/// The AVX2+FMA table: every entry compiles a generic kernel on `M256` inside a
/// `#[target_feature(enable = "avx2,fma")]` function.
///
/// SAFETY (every entry): the entries are reachable only through [`TABLE`], which
/// [`Kernels::avx2_fma`] hands out only after run-time detection found AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{
        BayerPattern, Block8, Clt, Corr15, KernelSet, Kernels, LaneProgram, Lattices, PairSettings,
        Peak, Spectrum, Tile16, corr, mclt,
    };
    use crate::tileproc::kernels::lanes::M256;
    use crate::tileproc::kernels::simd8::Simd8;

    /// A safe entry `$name` that calls `$kernel` inside an AVX2+FMA function.
    macro_rules! entry {
        ($name:ident = $kernel:expr, ($($arg:ident: $ty:ty),*) $(-> $ret:ty)?) => {
            fn $name($($arg: $ty),*) $(-> $ret)? {
                #[target_feature(enable = "avx2,fma")]
                fn with_avx2($($arg: $ty),*) $(-> $ret)? {
                    $kernel($($arg),*)
                }
                // SAFETY: see the module docs.
                unsafe { with_avx2($($arg),*) }
            }
        };
    }

    entry!(dtt_2d = M256::dtt_2d_block, (b: &mut Block8, h_sine: bool, v_sine: bool));
    entry!(mclt_mono = mclt::mclt_mono_lanes::<M256>, (tile: &Tile16, frac: [f32; 2]) -> Clt);
    entry!(
        mclt_bayer = mclt::mclt_bayer_lanes::<M256>,
        (lat: &Lattices, pattern: BayerPattern, x0: i64, y0: i64, frac: [f32; 2]) -> [Clt; 3]
    );
    entry!(imclt = mclt::imclt_lanes::<M256>, (clt: &Clt) -> Tile16);
    entry!(correlation_tile = corr::correlation_tile_lanes::<M256>, (s: &Spectrum) -> Corr15);
    entry!(
        pair_peak = corr::pair_peak_lanes::<M256>,
        (a: &[Clt], b: &[Clt], settings: &PairSettings) -> Peak
    );

    pub(super) static TABLE: Kernels = Kernels {
        set: KernelSet::Avx2Fma,
        dtt_2d,
        mclt_mono,
        mclt_bayer,
        imclt,
        correlation_tile,
        pair_peak,
    };

    /// [`LaneProgram::run`] on `M256`; only call after detecting AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn run<P: LaneProgram>(program: P) -> P::Output {
        program.run::<M256>()
    }
}
