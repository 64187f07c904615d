//! Auto-exposure and white balance: camd's closed loops over the frames' histograms.
//!
//! The loops are clients of framepars like the control server: they read what each frame was
//! taken with from the past ring and write their corrections as ordinary transactions, aimed
//! at the earliest frame the latency table allows. Their parameters (`AE_*`, `WB_*`) are
//! frame parameters, so a script turns them on, off or retargets them at an exact frame; while
//! `AE_ON` (or `WB_ON`) is set for a frame, the loop owns that frame's EXPOS and gains and
//! framepars refuses anybody else's writes of them (`ae_active`, `wb_active`) unless the same
//! transaction turns the loop off.
//!
//! - [`meter`]: the metered green level and the colour means of a histogram;
//! - [`controller`]: one port's step — the exposure/gain split (maximum exposure, flicker
//!   quantum, maximum gain), grey-world white balance, what is already scheduled;
//! - [`runner`]: the per-port threads of the daemon and their status.
//!
//! docs/autoexposure.md describes the loop and its figures.

pub mod controller;
pub mod meter;
pub mod runner;

pub use controller::{Controller, Correction, FrameSettings, Observation, SETTINGS, Step};
pub use runner::{LoopReport, LoopStatus, Loops};
