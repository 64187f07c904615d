//! Eight-lane vectors that the transforms are written in.
//!
//! Every 1-D transform of the tile processor is straight-line code over eight *variables*; each
//! variable is a vector of eight *lanes*, so one call transforms eight rows (or columns) at once
//! and every operation is a SIMD operation across the lanes. The same algorithm is instantiated
//! for:
//! - [`F8`] (f32): LLVM turns the lane loops into AVX/FMA `ymm` instructions inside functions
//!   compiled with `#[target_feature(enable = "avx2,fma")]`, and into SSE elsewhere on x86_64;
//! - [`Q8`] (i32 fixed point, constants in Q[`Q_BITS`]): on armv7 LLVM does not vectorise f32
//!   (NEON f32 is not IEEE-exact), but it does vectorise i32 `vmul`/`vadd`/`vshr` on `q`
//!   registers, so the armv7 hot kernels use this instantiation.

use std::ops::{Add, Neg, Sub};

/// Operations the transforms need from a lane vector.
pub trait Lane: Copy + Add<Output = Self> + Sub<Output = Self> + Neg<Output = Self> {
    /// `a·ca + b·cb` with compile-time constants (one rounding for fixed point).
    fn lin2(a: Self, ca: f64, b: Self, cb: f64) -> Self;
    /// `a·c`.
    fn mulc(self, c: f64) -> Self;
}

/// Eight f32 lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct F8(pub [f32; 8]);

impl Add for F8 {
    type Output = F8;
    #[inline(always)]
    fn add(self, o: F8) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = self.0[i] + o.0[i];
        }
        F8(r)
    }
}

impl Sub for F8 {
    type Output = F8;
    #[inline(always)]
    fn sub(self, o: F8) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = self.0[i] - o.0[i];
        }
        F8(r)
    }
}

impl Neg for F8 {
    type Output = F8;
    #[inline(always)]
    fn neg(self) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = -self.0[i];
        }
        F8(r)
    }
}

impl F8 {
    #[inline(always)]
    pub fn splat(v: f32) -> F8 {
        F8([v; 8])
    }
    /// Lane-wise product.
    #[inline(always)]
    pub fn mul(self, o: F8) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = self.0[i] * o.0[i];
        }
        F8(r)
    }
    /// Lane-wise `self·a + b` (fused where the target has FMA).
    #[inline(always)]
    pub fn mul_add(self, a: F8, b: F8) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = self.0[i] * a.0[i] + b.0[i];
        }
        F8(r)
    }
    /// Lane-wise product by a scalar.
    #[inline(always)]
    pub fn scale(self, s: f32) -> F8 {
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = self.0[i] * s;
        }
        F8(r)
    }
    /// Lanes in reverse order.
    #[inline(always)]
    pub fn reversed(self) -> F8 {
        let a = self.0;
        F8([a[7], a[6], a[5], a[4], a[3], a[2], a[1], a[0]])
    }
}

impl Lane for F8 {
    #[inline(always)]
    fn lin2(a: F8, ca: f64, b: F8, cb: f64) -> F8 {
        let (ca, cb) = (ca as f32, cb as f32);
        let mut r = [0.0; 8];
        for i in 0..8 {
            r[i] = a.0[i] * ca + b.0[i] * cb;
        }
        F8(r)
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
        let mut r = [0; 8];
        for i in 0..8 {
            r[i] = self.0[i].wrapping_add(o.0[i]);
        }
        Q8(r)
    }
}

impl Sub for Q8 {
    type Output = Q8;
    #[inline(always)]
    fn sub(self, o: Q8) -> Q8 {
        let mut r = [0; 8];
        for i in 0..8 {
            r[i] = self.0[i].wrapping_sub(o.0[i]);
        }
        Q8(r)
    }
}

impl Neg for Q8 {
    type Output = Q8;
    #[inline(always)]
    fn neg(self) -> Q8 {
        let mut r = [0; 8];
        for i in 0..8 {
            r[i] = self.0[i].wrapping_neg();
        }
        Q8(r)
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

impl Lane for Q8 {
    #[inline(always)]
    fn lin2(a: Q8, ca: f64, b: Q8, cb: f64) -> Q8 {
        let (ca, cb) = (q(ca), q(cb));
        let round = 1i32 << (Q_BITS - 1);
        let mut r = [0; 8];
        for i in 0..8 {
            r[i] = (a.0[i]
                .wrapping_mul(ca)
                .wrapping_add(b.0[i].wrapping_mul(cb))
                .wrapping_add(round))
                >> Q_BITS;
        }
        Q8(r)
    }
    #[inline(always)]
    fn mulc(self, c: f64) -> Q8 {
        let c = q(c);
        let round = 1i32 << (Q_BITS - 1);
        let mut r = [0; 8];
        for i in 0..8 {
            r[i] = (self.0[i].wrapping_mul(c).wrapping_add(round)) >> Q_BITS;
        }
        Q8(r)
    }
}
