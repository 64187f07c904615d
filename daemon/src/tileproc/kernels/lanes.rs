//! Eight-lane vectors that the transforms are written in.
//!
//! Every 1-D transform of the tile processor is straight-line code over eight *variables*; each
//! variable is a vector of eight *lanes*, so one call transforms eight rows (or columns) at once
//! and every operation is a SIMD operation across the lanes. The same algorithm is instantiated
//! for:
//! - [`F8`] (f32): LLVM turns the lane loops into AVX/FMA `ymm` instructions inside functions
//!   compiled with `#[target_feature(enable = "avx2,fma")]`, and into SSE elsewhere on x86_64;
//! - [`Q8`] (i32 fixed point, constants in Q[`Q_BITS`]): the portable fixed-point reference;
//! - [`Q1`]: one lane of [`Q8`] (the same arithmetic). On armv7 LLVM does not vectorise f32
//!   (NEON f32 is not IEEE-exact), but it does vectorise i32 `vmul`/`vmla`/`vadd`/`vshr` on `q`
//!   registers — when the transform is a loop over lanes whose body is the whole scalar 1-D
//!   transform (the loop vectoriser), not a chain of small lane-wise maps (which SROA breaks into
//!   scalars before the SLP vectoriser sees them). The armv7 hot kernel ([`super::fixed`]) is
//!   written that way.

use std::ops::{Add, Mul, Neg, Sub};

/// Operations the transforms need from a lane vector.
pub trait Lane: Copy + Add<Output = Self> + Sub<Output = Self> + Neg<Output = Self> {
    /// `a·ca + b·cb` with compile-time constants (one rounding for fixed point).
    fn lin2(a: Self, ca: f64, b: Self, cb: f64) -> Self;
    /// `a·c`.
    fn mulc(self, c: f64) -> Self;
}

/// Scalar lanes: the 1-D transforms on plain numbers (f32 for the scalar entry points, f64 for
/// tests against the definitions).
impl Lane for f32 {
    #[inline(always)]
    fn lin2(a: f32, ca: f64, b: f32, cb: f64) -> f32 {
        a * ca as f32 + b * cb as f32
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> f32 {
        self * c as f32
    }
}

impl Lane for f64 {
    #[inline(always)]
    fn lin2(a: f64, ca: f64, b: f64, cb: f64) -> f64 {
        a * ca + b * cb
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> f64 {
        self * c
    }
}

/// Lane-wise map of two vectors (the loop LLVM vectorises).
#[inline(always)]
fn zip8<T: Copy>(a: [T; 8], b: [T; 8], f: impl Fn(T, T) -> T) -> [T; 8] {
    std::array::from_fn(|i| f(a[i], b[i]))
}

/// Eight f32 lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct F8(pub [f32; 8]);

impl Add for F8 {
    type Output = F8;
    #[inline(always)]
    fn add(self, o: F8) -> F8 {
        F8(zip8(self.0, o.0, |a, b| a + b))
    }
}

impl Sub for F8 {
    type Output = F8;
    #[inline(always)]
    fn sub(self, o: F8) -> F8 {
        F8(zip8(self.0, o.0, |a, b| a - b))
    }
}

impl Neg for F8 {
    type Output = F8;
    #[inline(always)]
    fn neg(self) -> F8 {
        F8(self.0.map(|a| -a))
    }
}

/// Lane-wise product.
impl Mul for F8 {
    type Output = F8;
    #[inline(always)]
    fn mul(self, o: F8) -> F8 {
        F8(zip8(self.0, o.0, |a, b| a * b))
    }
}

impl F8 {
    #[inline(always)]
    pub fn splat(v: f32) -> F8 {
        F8([v; 8])
    }
    /// Lane-wise `self·a + b` (fused where the target has FMA).
    #[inline(always)]
    pub fn mul_add(self, a: F8, b: F8) -> F8 {
        F8(std::array::from_fn(|i| self.0[i] * a.0[i] + b.0[i]))
    }
    /// Lane-wise product by a scalar.
    #[inline(always)]
    pub fn scale(self, s: f32) -> F8 {
        F8(self.0.map(|a| a * s))
    }
    /// Lanes in reverse order.
    #[inline(always)]
    pub fn reversed(self) -> F8 {
        let a = self.0;
        F8([a[7], a[6], a[5], a[4], a[3], a[2], a[1], a[0]])
    }
    /// Transpose of eight vectors (an 8×8 block: rows ↔ lanes).
    #[inline(always)]
    pub fn transpose(r: [F8; 8]) -> [F8; 8] {
        let mut t = [F8::default(); 8];
        for (i, ti) in t.iter_mut().enumerate() {
            for (j, rj) in r.iter().enumerate() {
                ti.0[j] = rj.0[i];
            }
        }
        t
    }
}

impl Lane for F8 {
    #[inline(always)]
    fn lin2(a: F8, ca: f64, b: F8, cb: f64) -> F8 {
        let (ca, cb) = (ca as f32, cb as f32);
        F8(zip8(a.0, b.0, |x, y| x * ca + y * cb))
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> F8 {
        self.scale(c as f32)
    }
}

/// Fraction bits of the fixed-point constants.
pub const Q_BITS: u32 = 12;

/// Eight i32 fixed-point lanes (values carry whatever scale the caller chose; constants are
/// Q[`Q_BITS`], products are rounded back to the value scale).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(C, align(32))]
pub struct Q8(pub [i32; 8]);

impl Add for Q8 {
    type Output = Q8;
    #[inline(always)]
    fn add(self, o: Q8) -> Q8 {
        Q8(zip8(self.0, o.0, i32::wrapping_add))
    }
}

impl Sub for Q8 {
    type Output = Q8;
    #[inline(always)]
    fn sub(self, o: Q8) -> Q8 {
        Q8(zip8(self.0, o.0, i32::wrapping_sub))
    }
}

impl Neg for Q8 {
    type Output = Q8;
    #[inline(always)]
    fn neg(self) -> Q8 {
        Q8(self.0.map(i32::wrapping_neg))
    }
}

#[inline(always)]
const fn q(c: f64) -> i32 {
    let scaled = c * (1u32 << Q_BITS) as f64;
    (if scaled >= 0.0 {
        scaled + 0.5
    } else {
        scaled - 0.5
    }) as i32
}

/// Rounding of a Q[`Q_BITS`] product back to the value scale.
const Q_ROUND: i32 = 1 << (Q_BITS - 1);

impl Lane for Q8 {
    #[inline(always)]
    fn lin2(a: Q8, ca: f64, b: Q8, cb: f64) -> Q8 {
        Q8(zip8(a.0, b.0, |x, y| Q1::lin2(Q1(x), ca, Q1(y), cb).0))
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> Q8 {
        Q8(self.0.map(|x| Q1(x).mulc(c).0))
    }
}

/// One i32 fixed-point lane: the scalar arithmetic of [`Q8`] (which is this, lane for lane).
/// For transforms written as a loop over lanes, each iteration a whole 1-D transform, which
/// LLVM's loop vectoriser turns into `q`-register code on armv7 (see [`super::fixed`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Q1(pub i32);

impl Add for Q1 {
    type Output = Q1;
    #[inline(always)]
    fn add(self, o: Q1) -> Q1 {
        Q1(self.0.wrapping_add(o.0))
    }
}

impl Sub for Q1 {
    type Output = Q1;
    #[inline(always)]
    fn sub(self, o: Q1) -> Q1 {
        Q1(self.0.wrapping_sub(o.0))
    }
}

impl Neg for Q1 {
    type Output = Q1;
    #[inline(always)]
    fn neg(self) -> Q1 {
        Q1(self.0.wrapping_neg())
    }
}

impl Lane for Q1 {
    #[inline(always)]
    fn lin2(a: Q1, ca: f64, b: Q1, cb: f64) -> Q1 {
        let (ca, cb) = (q(ca), q(cb));
        Q1((a
            .0
            .wrapping_mul(ca)
            .wrapping_add(b.0.wrapping_mul(cb))
            .wrapping_add(Q_ROUND))
            >> Q_BITS)
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> Q1 {
        Q1((self.0.wrapping_mul(q(c)).wrapping_add(Q_ROUND)) >> Q_BITS)
    }
}

/// Eight f32 lanes in one AVX register (x86_64). Only for code running inside
/// `#[target_feature(enable = "avx2,fma")]` functions after run-time detection (the entries of
/// the AVX2+FMA kernel table, `kernels::table`): the methods are inlined there, so the
/// intrinsics are too.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub struct M256(pub std::arch::x86_64::__m256);

#[cfg(target_arch = "x86_64")]
mod m256_impl {
    use super::{Lane, M256};
    use std::arch::x86_64::*;
    use std::ops::{Add, Neg, Sub};

    // SAFETY (all methods): M256 values only exist inside AVX2+FMA functions entered after
    // run-time detection (the AVX2+FMA table of `kernels::table`), so the instructions are
    // available.
    impl Add for M256 {
        type Output = M256;
        #[inline(always)]
        fn add(self, o: M256) -> M256 {
            M256(unsafe { _mm256_add_ps(self.0, o.0) })
        }
    }
    impl Sub for M256 {
        type Output = M256;
        #[inline(always)]
        fn sub(self, o: M256) -> M256 {
            M256(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
    }
    impl Neg for M256 {
        type Output = M256;
        #[inline(always)]
        fn neg(self) -> M256 {
            M256(unsafe { _mm256_xor_ps(self.0, _mm256_set1_ps(-0.0)) })
        }
    }
    impl Lane for M256 {
        #[inline(always)]
        fn lin2(a: M256, ca: f64, b: M256, cb: f64) -> M256 {
            unsafe {
                M256(_mm256_fmadd_ps(
                    a.0,
                    _mm256_set1_ps(ca as f32),
                    _mm256_mul_ps(b.0, _mm256_set1_ps(cb as f32)),
                ))
            }
        }
        #[inline(always)]
        fn mulc(self, c: f64) -> M256 {
            M256(unsafe { _mm256_mul_ps(self.0, _mm256_set1_ps(c as f32)) })
        }
    }

    impl M256 {
        /// Loads eight rows of a block.
        #[inline(always)]
        pub fn load_rows(b: &[[f32; 8]; 8]) -> [M256; 8] {
            // SAFETY: each row is 8 contiguous f32 (unaligned loads).
            unsafe { std::array::from_fn(|i| M256(_mm256_loadu_ps(b[i].as_ptr()))) }
        }
        /// Stores eight rows.
        #[inline(always)]
        pub fn store_rows(r: &[M256; 8], b: &mut [[f32; 8]; 8]) {
            for (row, v) in b.iter_mut().zip(r.iter()) {
                // SAFETY: 8 contiguous f32.
                unsafe { _mm256_storeu_ps(row.as_mut_ptr(), v.0) };
            }
        }
        /// 8×8 transpose in registers.
        #[inline(always)]
        pub fn transpose(r: [M256; 8]) -> [M256; 8] {
            unsafe {
                let t0 = _mm256_unpacklo_ps(r[0].0, r[1].0);
                let t1 = _mm256_unpackhi_ps(r[0].0, r[1].0);
                let t2 = _mm256_unpacklo_ps(r[2].0, r[3].0);
                let t3 = _mm256_unpackhi_ps(r[2].0, r[3].0);
                let t4 = _mm256_unpacklo_ps(r[4].0, r[5].0);
                let t5 = _mm256_unpackhi_ps(r[4].0, r[5].0);
                let t6 = _mm256_unpacklo_ps(r[6].0, r[7].0);
                let t7 = _mm256_unpackhi_ps(r[6].0, r[7].0);
                let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                [
                    M256(_mm256_permute2f128_ps::<0x20>(u0, u4)),
                    M256(_mm256_permute2f128_ps::<0x20>(u1, u5)),
                    M256(_mm256_permute2f128_ps::<0x20>(u2, u6)),
                    M256(_mm256_permute2f128_ps::<0x20>(u3, u7)),
                    M256(_mm256_permute2f128_ps::<0x31>(u0, u4)),
                    M256(_mm256_permute2f128_ps::<0x31>(u1, u5)),
                    M256(_mm256_permute2f128_ps::<0x31>(u2, u6)),
                    M256(_mm256_permute2f128_ps::<0x31>(u3, u7)),
                ]
            }
        }
    }
}
