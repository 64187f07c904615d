//! Pixel-level kernels of the tile processor: pure functions with no I/O, shared by the software
//! backend and reusable by a simulated FPGA.
//!
//! - [`lanes`]: the eight-lane vector types the transforms are written in (f32 and i32 fixed point);
//! - [`dtt`]: fast 8-point DCT-IV/DST-IV and the 2-D 8×8 transforms;
//! - [`mclt`]: 16×16 MCLT (monochrome and Bayer), phase rotator, inverse, transform-domain kernels;
//! - [`corr`]: phase correlation, the 15×15 pixel-domain tile, sub-pixel peak location;
//! - [`simd8`]: the f32 lane operations the fast kernels are generic over (AVX2+FMA or portable);
//! - [`fixed`]: the fixed-point 2-D transform that armv7 builds use (NEON by vectorised i32).

pub mod corr;
pub mod dtt;
pub mod fixed;
pub mod lanes;
pub mod mclt;
pub mod simd8;
