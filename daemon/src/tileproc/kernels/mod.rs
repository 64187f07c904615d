//! Pixel-level kernels of the tile processor: pure functions with no I/O, shared by the software
//! backend and reusable by a simulated FPGA.
//!
//! - [`table`]: the kernel table ([`table::Kernels`]) — one implementation of the kernels
//!   (AVX2+FMA, portable f32, or fixed point for armv7 NEON), chosen once by
//!   [`table::Kernels::detect`]; callers go through it;
//! - [`types`]: the blocks the kernels exchange (8×8 block, MCLT components, quadrant spectrum);
//! - [`lanes`]: the eight-lane vector types the transforms are written in (f32 and i32 fixed point);
//! - [`simd8`]: the f32 lane operations the fast kernels are generic over;
//! - [`dtt`]: fast 8-point DCT-IV/DST-IV on any lane type;
//! - [`fixed`]: the fixed-point 2-D transform and the lane type that runs it (armv7 NEON);
//! - [`mclt`]: 16×16 MCLT (monochrome and Bayer), phase rotator, inverse, transform-domain kernels;
//! - [`corr`]: phase correlation, the 15×15 pixel-domain tile, sub-pixel peak location.
//!
//! Layering (each file imports only files listed before it): `lanes` → `types` → `dtt` →
//! `simd8` → `fixed` → `mclt` → `corr` → `table`. The kernels in `mclt` and `corr` are written
//! once over the lane type ([`simd8::Simd8`]); only `table` instantiates them, once per
//! implementation, and only its AVX2+FMA entries enter `M256` code.

pub mod corr;
pub mod dtt;
pub mod fixed;
pub mod lanes;
pub mod mclt;
pub mod simd8;
pub mod table;
pub mod types;
