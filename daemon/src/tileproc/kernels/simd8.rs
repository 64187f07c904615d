//! The f32 eight-lane operations the fast kernels are written against, for every lane type.
//!
//! [`Simd8`] extends [`Lane`] (what the 8-point transforms need) with loads, stores, fused
//! multiply-adds, square root, division, lane permutations, reductions and the 2-D transform.
//! The kernels in [`super::mclt`] and [`super::corr`] are generic over it; the kernel table
//! ([`super::table`]) instantiates them once per lane type:
//! - [`M256`] inside `#[target_feature(enable = "avx2,fma")]` functions, reachable only through
//!   the AVX2+FMA table (x86_64, after run-time detection): every method is one or a few
//!   AVX2/FMA instructions;
//! - [`F8`]: plain lane loops that LLVM vectorises to SSE on x86_64 (scalar where the target
//!   has no f32 SIMD);
//! - [`super::fixed::F8Fixed`]: `F8` with the 2-D transforms in fixed point (the armv7 NEON
//!   path).
//!
//! Generic code over `Simd8` must not call its methods inside closures: a closure does not
//! inherit the AVX2 target features of the function it is inlined into, so the intrinsics in it
//! would not inline (each becomes a call). Plain loops instead of `array::from_fn` / `map`.

use super::dtt::dtt4_8;
#[cfg(target_arch = "x86_64")]
use super::lanes::M256;
use super::lanes::{F8, Lane};
use super::types::Block8;

/// Eight f32 lanes with the operations of the fast kernels.
pub trait Simd8: Lane {
    fn splat(v: f32) -> Self;
    fn load(p: &[f32; 8]) -> Self;
    fn store(self, p: &mut [f32; 8]);
    /// Lane-wise `a·b`.
    fn prod(a: Self, b: Self) -> Self;
    /// `a·b + c` (fused with FMA).
    fn fma(a: Self, b: Self, c: Self) -> Self;
    /// `a·b − c`.
    fn fms(a: Self, b: Self, c: Self) -> Self;
    /// `c − a·b`.
    fn fnma(a: Self, b: Self, c: Self) -> Self;
    fn quot(a: Self, b: Self) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    /// Lanes in reverse order.
    fn rev(self) -> Self;
    /// `out[i] = self[idx[i]]` (indices 0..8).
    fn permute(self, idx: &[i32; 8]) -> Self;
    /// Sum of the lanes.
    fn hsum(self) -> f32;
    /// Lane-wise maximum; a NaN in `self` yields `other`'s lane.
    fn max(self, other: Self) -> Self;
    /// Largest lane.
    fn hmax(self) -> f32;
    /// 8×8 transpose (rows ↔ lanes).
    fn transpose8(r: [Self; 8]) -> [Self; 8];

    /// 2-D orthonormal 8×8 DCT-IV/DST-IV of eight rows (`h_sine`/`v_sine` choose DST-IV
    /// horizontally/vertically): vertical pass, transpose, horizontal pass, transpose back.
    #[inline(always)]
    fn dtt_2d(r: [Self; 8], h_sine: bool, v_sine: bool) -> [Self; 8] {
        Self::transpose8(dtt4_8(Self::transpose8(dtt4_8(r, v_sine)), h_sine))
    }

    /// 2-D DCT-IV of eight rows.
    #[inline(always)]
    fn dct_2d(r: [Self; 8]) -> [Self; 8] {
        Self::dtt_2d(r, false, false)
    }

    #[inline(always)]
    fn load_block(b: &Block8) -> [Self; 8] {
        let mut r = [Self::splat(0.0); 8];
        for (v, row) in r.iter_mut().zip(&b.0) {
            *v = Self::load(row);
        }
        r
    }

    #[inline(always)]
    fn store_block(r: &[Self; 8], b: &mut Block8) {
        for (row, v) in b.0.iter_mut().zip(r) {
            v.store(row);
        }
    }

    /// In-place [`Simd8::dtt_2d`] of a block.
    #[inline(always)]
    fn dtt_2d_block(b: &mut Block8, h_sine: bool, v_sine: bool) {
        Self::store_block(&Self::dtt_2d(Self::load_block(b), h_sine, v_sine), b);
    }
}

impl Simd8 for F8 {
    #[inline(always)]
    fn splat(v: f32) -> F8 {
        F8([v; 8])
    }
    #[inline(always)]
    fn load(p: &[f32; 8]) -> F8 {
        F8(*p)
    }
    #[inline(always)]
    fn store(self, p: &mut [f32; 8]) {
        *p = self.0;
    }
    #[inline(always)]
    fn prod(a: F8, b: F8) -> F8 {
        a * b
    }
    #[inline(always)]
    fn fma(a: F8, b: F8, c: F8) -> F8 {
        a.mul_add(b, c)
    }
    #[inline(always)]
    fn fms(a: F8, b: F8, c: F8) -> F8 {
        a * b - c
    }
    #[inline(always)]
    fn fnma(a: F8, b: F8, c: F8) -> F8 {
        c - a * b
    }
    #[inline(always)]
    fn quot(a: F8, b: F8) -> F8 {
        F8(std::array::from_fn(|i| a.0[i] / b.0[i]))
    }
    #[inline(always)]
    fn sqrt(self) -> F8 {
        F8(self.0.map(f32::sqrt))
    }
    #[inline(always)]
    fn abs(self) -> F8 {
        F8(self.0.map(f32::abs))
    }
    #[inline(always)]
    fn rev(self) -> F8 {
        self.reversed()
    }
    #[inline(always)]
    fn permute(self, idx: &[i32; 8]) -> F8 {
        F8(std::array::from_fn(|i| self.0[idx[i] as usize & 7]))
    }
    #[inline(always)]
    fn hsum(self) -> f32 {
        let a = self.0;
        ((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))
    }
    #[inline(always)]
    fn max(self, other: F8) -> F8 {
        let mut m = other;
        for (m, &a) in m.0.iter_mut().zip(&self.0) {
            if a > *m {
                *m = a;
            }
        }
        m
    }
    #[inline(always)]
    fn hmax(self) -> f32 {
        let a = self.0;
        a[0].max(a[4])
            .max(a[2].max(a[6]))
            .max(a[1].max(a[5]).max(a[3].max(a[7])))
    }
    #[inline(always)]
    fn transpose8(r: [F8; 8]) -> [F8; 8] {
        F8::transpose(r)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{M256, Simd8};
    use std::arch::x86_64::*;

    // SAFETY (all methods): M256 values only exist inside AVX2+FMA functions entered through
    // the AVX2+FMA kernel table, after run-time detection (see `lanes::M256`), so the
    // instructions are available; loads and stores go through references to eight f32.
    impl Simd8 for M256 {
        #[inline(always)]
        fn splat(v: f32) -> M256 {
            M256(unsafe { _mm256_set1_ps(v) })
        }
        #[inline(always)]
        fn load(p: &[f32; 8]) -> M256 {
            M256(unsafe { _mm256_loadu_ps(p.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, p: &mut [f32; 8]) {
            unsafe { _mm256_storeu_ps(p.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn prod(a: M256, b: M256) -> M256 {
            M256(unsafe { _mm256_mul_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn fma(a: M256, b: M256, c: M256) -> M256 {
            M256(unsafe { _mm256_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        fn fms(a: M256, b: M256, c: M256) -> M256 {
            M256(unsafe { _mm256_fmsub_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        fn fnma(a: M256, b: M256, c: M256) -> M256 {
            M256(unsafe { _mm256_fnmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        fn quot(a: M256, b: M256) -> M256 {
            M256(unsafe { _mm256_div_ps(a.0, b.0) })
        }
        #[inline(always)]
        fn sqrt(self) -> M256 {
            M256(unsafe { _mm256_sqrt_ps(self.0) })
        }
        #[inline(always)]
        fn abs(self) -> M256 {
            M256(unsafe { _mm256_andnot_ps(_mm256_set1_ps(-0.0), self.0) })
        }
        #[inline(always)]
        fn rev(self) -> M256 {
            unsafe {
                M256(_mm256_permutevar8x32_ps(
                    self.0,
                    _mm256_setr_epi32(7, 6, 5, 4, 3, 2, 1, 0),
                ))
            }
        }
        #[inline(always)]
        fn permute(self, idx: &[i32; 8]) -> M256 {
            unsafe {
                let i = _mm256_loadu_si256(idx.as_ptr().cast());
                M256(_mm256_permutevar8x32_ps(self.0, i))
            }
        }
        #[inline(always)]
        fn hsum(self) -> f32 {
            unsafe {
                let s = _mm_add_ps(
                    _mm256_castps256_ps128(self.0),
                    _mm256_extractf128_ps::<1>(self.0),
                );
                let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)))
            }
        }
        #[inline(always)]
        fn max(self, other: M256) -> M256 {
            // maxps returns its second operand when either is NaN.
            M256(unsafe { _mm256_max_ps(self.0, other.0) })
        }
        #[inline(always)]
        fn hmax(self) -> f32 {
            unsafe {
                let m = _mm_max_ps(
                    _mm256_castps256_ps128(self.0),
                    _mm256_extractf128_ps::<1>(self.0),
                );
                let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
                _mm_cvtss_f32(_mm_max_ss(m, _mm_movehdup_ps(m)))
            }
        }
        #[inline(always)]
        fn transpose8(r: [M256; 8]) -> [M256; 8] {
            M256::transpose(r)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn portable_lanes_behave() {
        let a = F8([1.0, -2.0, 3.0, -4.0, 5.0, -6.0, 7.0, -8.0]);
        assert_eq!(a.rev().0[0], -8.0);
        assert_eq!(a.abs().hsum(), 36.0);
        assert_eq!(
            a.permute(&[1, 1, 0, 0, 7, 6, 5, 4]).0,
            [-2.0, -2.0, 1.0, 1.0, -8.0, 7.0, -6.0, 5.0]
        );
        assert_eq!(F8::fnma(a, a, F8::splat(1.0)).0[1], -3.0);
        assert_eq!(a.hmax(), 7.0);
        let with_nan = F8([f32::NAN, 9.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(with_nan.max(a).0[..3], [1.0, 9.0, 3.0]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx_lanes_match_portable() {
        use crate::tileproc::kernels::table::Kernels;
        #[target_feature(enable = "avx2,fma")]
        fn run(x: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
            let r: [M256; 8] = std::array::from_fn(|i| M256::load(&x[i]));
            let d = M256::dct_2d(r);
            let mut out = [[0.0; 8]; 8];
            for i in 0..8 {
                let v = M256::fma(d[i].rev(), M256::splat(2.0), d[i].permute(&[3; 8]).abs());
                v.store(&mut out[i]);
                out[i][0] = M256::quot(d[i], M256::splat(4.0)).sqrt().hsum();
                out[i][1] = d[i].max(d[i].rev().abs()).hmax();
            }
            out
        }
        if Kernels::avx2_fma().is_none() {
            return;
        }
        let x: [[f32; 8]; 8] =
            std::array::from_fn(|i| std::array::from_fn(|j| ((i * 5 + j * 3) % 7) as f32 - 3.0));
        // SAFETY: AVX2 and FMA were detected.
        let fast = unsafe { run(&x) };
        let r: [F8; 8] = std::array::from_fn(|i| F8::load(&x[i]));
        let d = F8::dct_2d(r);
        for i in 0..8 {
            let mut v = [0.0; 8];
            F8::fma(d[i].rev(), F8::splat(2.0), d[i].permute(&[3; 8]).abs()).store(&mut v);
            v[0] = F8::quot(d[i], F8::splat(4.0)).sqrt().hsum();
            v[1] = d[i].max(d[i].rev().abs()).hmax();
            for j in 0..8 {
                let (a, b) = (fast[i][j], v[j]);
                assert!(
                    (a - b).abs() < 1e-5 || (a.is_nan() && b.is_nan()),
                    "{i},{j}: {a} {b}"
                );
            }
        }
    }
}
