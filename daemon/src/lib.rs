//! camd — the camera daemon for Zynq-7000 multi-sensor cameras (Elphel NC393 class).
//!
//! Layers, bottom up (docs/architecture.md has the picture and the rules):
//! - [`formats`]: file encoders (PNG, TIFF, PFM, PLY, the DSI container) and a bitmap font,
//!   with no transport and nothing else of camd;
//! - [`hw`]: register bus, MMIO/UIO backends, interrupts, shared buffers, the register map;
//! - [`sim`]: the simulated FPGA and sensors behind the same bus (the default backend);
//! - [`sequencer`]: drivers of the frame-synchronous command and I²C sequencers;
//! - [`circbuf`]: readers of the compressor's circular buffers, JPEG headers, histograms, the
//!   image thread;
//! - [`camera`]: the assembled camera and its frame thread;
//! - [`http`]: the HTTP server;
//! - [`control`]: the control socket (frame-accurate scripting; `camctl` is its client);
//! - [`rtsp`]: the RTSP server;
//! - [`record`]: recording frames to Matroska files (and reading them back);
//! - [`ros2`]: ROS 2 messages and rmw_zenoh's naming (pure encoding);
//! - [`config`]: the TOML file and command-line settings;
//! - [`service`]: systemd integration (sd_notify, watchdog, socket activation) and real-time setup.

pub mod api;
pub mod app;
pub mod autoexp;
pub mod camera;
pub mod circbuf;
pub mod config;
pub mod control;
pub mod formats;
pub mod frameno;
pub mod framepars;
pub mod http;
pub mod hw;
pub mod images;
pub mod record;
pub mod ros2;
pub mod rtqueue;
pub mod rtsp;
pub mod seqlock;
pub mod sequencer;
pub mod service;
pub mod sim;
pub mod tileproc;
pub mod zenoh_bus;
