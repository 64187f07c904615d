//! The tile processor: software plans at the level of tiles, the kernels work at the
//! level of pixels.
//!
//! A task list ([`tasks`]) names, per tile of the reference view (16×16 pixels, stride 8), the
//! disparity to probe and the operations to run. For each camera the tile centre follows from
//! rig geometry, disparity and distortion ([`geometry`]); the integer part selects the source
//! pixels, the fractional remainder (±½ px) is applied in the transform domain by a shifted
//! window and a phase rotator ([`kernels::mclt`]) — images are never resampled. Camera pairs are
//! phase-correlated in the transform domain ([`kernels::corr`], [`correlation`]) into a DSI
//! ([`dsi`]); textures combine all cameras ([`texture`]). [`backend`] runs a task list on all
//! cores, [`planner`] sweeps and refines disparities, [`cli`] is `camd process`. In the daemon,
//! [`live`] computes the DSI of the running camera from the raw frame memory ([`rawframe`]) on
//! the FPGA tile processor ([`fpga`], the driver of the device in docs/registers.md) or the
//! software backend (docs/dsi.md); [`export`] turns it into pictures and a point cloud.
//! docs/tileproc.md has the formats and the current accuracy and speed; docs/benchmarks.md the
//! measurements.

// Tile kernels index several same-shaped arrays (pixels, windows, coefficients) with the same
// 2-D loop indices; iterator chains there would hide the math the docs check against.
#![allow(clippy::needless_range_loop)]

pub mod aberration;
pub mod backend;
pub mod cli;
pub mod correlation;
pub mod dsi;
pub mod export;
pub mod fpga;
pub mod geometry;
pub mod image;
pub mod kernels;
pub mod live;
pub mod planner;
pub mod rawframe;
pub mod tasks;
pub mod texture;

pub use kernels::mclt::BayerPattern;
