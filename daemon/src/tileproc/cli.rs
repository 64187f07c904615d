//! `camd process`: the offline tile processor on images a user captured.
//!
//! Reads 2 (binocular) or 4 (quad: top-left, top-right, bottom-left, bottom-right) PNG images
//! (8/16-bit grey, RGB or RGBA; or a raw Bayer mosaic in a grey PNG with `--bayer`), sweeps the
//! disparity range and refines, and writes into `--out`:
//! - `disparity.pfm`: disparity per tile (width = tiles across), Middlebury PFM (little-endian,
//!   bottom-to-top rows, +∞ = unknown/weak);
//! - `strength.pfm`: the matching strength per tile;
//! - `preview.png`: disparity colour map (blue near `MIN`, red near `MAX`, black unknown);
//! - `summary.json`: parameters, grid, statistics and timings.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use serde::Serialize;

use super::BayerPattern;
use super::backend::{ProcessorConfig, SoftwareBackend};
use super::dsi::{self, Dsi};
use super::geometry::{RadialDistortion, ReferenceView, Rig};
use super::image::Frame;
use super::planner::{self, PlanConfig, PlanReport};

/// Rig layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
pub enum RigKind {
    Quad,
    Binocular,
}

/// Which view owns the tile grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
pub enum ReferenceArg {
    /// The first image (default for binocular).
    First,
    /// The virtual centre camera (default for the quad).
    Center,
}

/// How to read the images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
pub enum InputKind {
    /// Grey PNGs stay grey, colour PNGs are used as RGB.
    Auto,
    /// Convert everything to grey.
    Gray,
    /// Use colour images as RGB.
    Rgb,
}

/// `camd process` arguments.
#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// Camera layout.
    #[arg(long, value_enum, default_value = "quad")]
    pub rig: RigKind,
    /// Baseline in millimetres (quad: the side of the square).
    #[arg(long, value_name = "MM")]
    pub baseline_mm: f64,
    /// Focal length in pixels.
    #[arg(long, value_name = "PX")]
    pub focal_px: f64,
    /// Images: 2 for binocular (left, right), 4 for quad (TL, TR, BL, BR).
    #[arg(long, num_args = 2..=4, value_name = "PNG", required = true)]
    pub images: Vec<PathBuf>,
    /// Disparity range to sweep, pixels: MIN:MAX.
    #[arg(long, value_name = "MIN:MAX", value_parser = parse_range)]
    pub disparity_range: (f32, f32),
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Tile-grid anchor [default: first for binocular, center for quad].
    #[arg(long, value_enum)]
    pub reference: Option<ReferenceArg>,
    /// The images are raw Bayer mosaics with this pattern (rggb, grbg, gbrg, bggr).
    #[arg(long, value_name = "PATTERN", value_parser = parse_bayer)]
    pub bayer: Option<BayerPattern>,
    /// Non-Bayer input handling.
    #[arg(long, value_enum, default_value = "auto")]
    pub input: InputKind,
    /// Radial distortion k1, k2, k3 (normalised radius, common to all cameras): K1,K2,K3.
    #[arg(long, value_name = "K1,K2,K3", value_parser = parse_distortion)]
    pub distortion: Option<[f64; 3]>,
    /// Refine passes after the sweep.
    #[arg(long, default_value_t = 3)]
    pub refine: usize,
    /// Sweep step, pixels.
    #[arg(long, default_value_t = 4.0)]
    pub step: f32,
    /// Tiles weaker than this are written as unknown.
    #[arg(long, default_value_t = 0.2)]
    pub min_strength: f32,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

fn parse_range(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("expected MIN:MAX, got '{s}'"))?;
    let lo: f32 = a.trim().parse().map_err(|_| format!("bad minimum '{a}'"))?;
    let hi: f32 = b.trim().parse().map_err(|_| format!("bad maximum '{b}'"))?;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err(format!("need finite MIN ≤ MAX, got {lo}:{hi}"));
    }
    Ok((lo, hi))
}

fn parse_bayer(s: &str) -> Result<BayerPattern, String> {
    BayerPattern::parse(s)
        .ok_or_else(|| format!("unknown Bayer pattern '{s}' (rggb, grbg, gbrg, bggr)"))
}

fn parse_distortion(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("bad coefficient '{t}'"))
        })
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [a] => Ok([*a, 0.0, 0.0]),
        [a, b] => Ok([*a, *b, 0.0]),
        [a, b, c] => Ok([*a, *b, *c]),
        _ => Err("expected 1 to 3 comma-separated coefficients".into()),
    }
}

/// Errors of `camd process`.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error("{rig:?} rig needs {needed} images, got {got}")]
    ImageCount {
        rig: RigKind,
        needed: usize,
        got: usize,
    },
    #[error("cannot read {path}: {message}")]
    Read { path: String, message: String },
    #[error(
        "{path} is {got_w}×{got_h}, {first} is {want_w}×{want_h}: all images must be the same size"
    )]
    SizeMismatch {
        path: String,
        got_w: u32,
        got_h: u32,
        first: String,
        want_w: u32,
        want_h: u32,
    },
    #[error("{0}")]
    Invalid(String),
    #[error("cannot create {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Dsi(#[from] dsi::DsiError),
    #[error(transparent)]
    Backend(#[from] super::backend::BackendError),
    #[error(transparent)]
    Image(#[from] super::image::ImageError),
}

/// A decoded PNG: samples scaled to 0..1, one or three channels.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedImage {
    pub width: u32,
    pub height: u32,
    /// 1 (grey) or 3 (RGB) channels, interleaved.
    pub channels: usize,
    pub data: Vec<f32>,
}

/// Reads a PNG (grey, grey+alpha, RGB, RGBA; 8 or 16 bits; palettes expanded).
pub fn load_png(path: &Path) -> Result<LoadedImage, ProcessError> {
    let err = |message: String| ProcessError::Read {
        path: path.display().to_string(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| err(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| err("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| err(e.to_string()))?;
    let (w, h) = (info.width, info.height);
    let src_channels = info.color_type.samples();
    let sixteen = info.bit_depth == png::BitDepth::Sixteen;
    let pixels = w as usize * h as usize;
    let sample = |i: usize| -> f32 {
        if sixteen {
            u16::from_be_bytes([buf[2 * i], buf[2 * i + 1]]) as f32 / 65535.0
        } else {
            buf[i] as f32 / 255.0
        }
    };
    let needed = pixels * src_channels * if sixteen { 2 } else { 1 };
    if buf.len() < needed || !(1..=4).contains(&src_channels) {
        return Err(err(format!(
            "unsupported PNG layout ({src_channels} channels)"
        )));
    }
    let channels = if src_channels >= 3 { 3 } else { 1 };
    let mut data = Vec::with_capacity(pixels * channels);
    for p in 0..pixels {
        for c in 0..channels {
            data.push(sample(p * src_channels + c));
        }
    }
    Ok(LoadedImage {
        width: w,
        height: h,
        channels,
        data,
    })
}

/// Builds the rig of the command line.
pub fn build_rig(args: &ProcessArgs, width: u32, height: u32) -> Result<Rig, ProcessError> {
    let baseline = args.baseline_mm / 1000.0;
    if !(baseline.is_finite() && baseline > 0.0 && args.focal_px.is_finite() && args.focal_px > 0.0)
    {
        return Err(ProcessError::Invalid(
            "baseline and focal length must be positive".into(),
        ));
    }
    let mut rig = match args.rig {
        RigKind::Quad => Rig::ideal_quad(baseline, args.focal_px, width, height),
        RigKind::Binocular => Rig::binocular(baseline, args.focal_px, width, height),
    };
    if let Some(k) = args.distortion {
        for cam in rig.cameras.iter_mut() {
            cam.distortion = RadialDistortion { k };
        }
    }
    let view = match (args.reference, args.rig) {
        (Some(ReferenceArg::First), _) | (None, RigKind::Binocular) => ReferenceView::First,
        (Some(ReferenceArg::Center), _) | (None, RigKind::Quad) => ReferenceView::Center,
    };
    rig.set_reference(view);
    Ok(rig)
}

/// Loads the images as frames of one kind.
pub fn load_frames(args: &ProcessArgs) -> Result<Vec<Frame>, ProcessError> {
    let needed = match args.rig {
        RigKind::Quad => 4,
        RigKind::Binocular => 2,
    };
    if args.images.len() != needed {
        return Err(ProcessError::ImageCount {
            rig: args.rig,
            needed,
            got: args.images.len(),
        });
    }
    let images: Vec<LoadedImage> = args
        .images
        .iter()
        .map(|p| load_png(p))
        .collect::<Result<_, _>>()?;
    let (w, h) = (images[0].width, images[0].height);
    for (img, path) in images.iter().zip(&args.images).skip(1) {
        if (img.width, img.height) != (w, h) {
            return Err(ProcessError::SizeMismatch {
                path: path.display().to_string(),
                got_w: img.width,
                got_h: img.height,
                first: args.images[0].display().to_string(),
                want_w: w,
                want_h: h,
            });
        }
    }
    let any_colour = images.iter().any(|i| i.channels == 3);
    images
        .into_iter()
        .map(|img| {
            let gray = |img: &LoadedImage| -> Vec<f32> {
                if img.channels == 1 {
                    img.data.clone()
                } else {
                    img.data
                        .chunks_exact(3)
                        .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
                        .collect()
                }
            };
            let frame = if let Some(pattern) = args.bayer {
                Frame::bayer(img.width, img.height, pattern, &gray(&img))?
            } else if args.input == InputKind::Gray
                || (args.input == InputKind::Auto && !any_colour)
            {
                Frame::mono(img.width, img.height, gray(&img))?
            } else {
                let rgb: Vec<[f32; 3]> = if img.channels == 3 {
                    img.data
                        .chunks_exact(3)
                        .map(|p| [p[0], p[1], p[2]])
                        .collect()
                } else {
                    img.data.iter().map(|&v| [v, v, v]).collect()
                };
                Frame::rgb(img.width, img.height, &rgb)?
            };
            Ok(frame)
        })
        .collect()
}

/// The planner settings of the command line.
pub fn plan_of(args: &ProcessArgs) -> PlanConfig {
    PlanConfig {
        disparity_range: [args.disparity_range.0, args.disparity_range.1],
        sweep_step: args.step,
        refine_passes: args.refine,
        min_strength: args.min_strength,
        ..PlanConfig::default()
    }
}

/// The library computation behind `camd process` (also what its tests compare against).
pub fn compute(
    args: &ProcessArgs,
    frames: &[Frame],
) -> Result<(Dsi, PlanReport, Rig), ProcessError> {
    let (w, h) = (frames[0].width, frames[0].height);
    let rig = build_rig(args, w, h)?;
    let backend = SoftwareBackend::new(
        rig.clone(),
        ProcessorConfig {
            threads: args.threads,
            ..ProcessorConfig::default()
        },
    );
    let (dsi, report) = planner::sweep_and_refine(&backend, frames, &plan_of(args))?;
    Ok((dsi, report, rig))
}

#[derive(Serialize)]
struct Summary<'a> {
    rig: RigKind,
    reference: ReferenceView,
    baseline_mm: f64,
    focal_px: f64,
    image_width: u32,
    image_height: u32,
    tiles_x: usize,
    tiles_y: usize,
    disparity_range: [f32; 2],
    input: String,
    tiles_valid: usize,
    tiles_weak: usize,
    disparity_min: Option<f32>,
    disparity_max: Option<f32>,
    disparity_mean: Option<f32>,
    load_seconds: f64,
    process_seconds: f64,
    write_seconds: f64,
    passes: &'a PlanReport,
    simd: String,
}

/// Runs `camd process`; returns a one-line summary for the terminal.
pub fn run(args: &ProcessArgs) -> Result<String, ProcessError> {
    let t0 = Instant::now();
    let frames = load_frames(args)?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let (dsi, report, rig) = compute(args, &frames)?;
    let process_seconds = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    std::fs::create_dir_all(&args.out).map_err(|source| ProcessError::Io {
        path: args.out.display().to_string(),
        source,
    })?;
    let disparity = dsi.disparity_map(args.min_strength);
    dsi::write_pfm(
        &args.out.join("disparity.pfm"),
        dsi.tiles_x,
        dsi.tiles_y,
        &disparity,
    )?;
    dsi::write_pfm(
        &args.out.join("strength.pfm"),
        dsi.tiles_x,
        dsi.tiles_y,
        &dsi.strength_map(),
    )?;
    dsi.write_preview(
        &args.out.join("preview.png"),
        args.min_strength,
        [args.disparity_range.0, args.disparity_range.1],
    )?;
    let valid: Vec<f32> = disparity
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let write_seconds = t2.elapsed().as_secs_f64();
    let summary = Summary {
        rig: args.rig,
        reference: rig.reference_view,
        baseline_mm: args.baseline_mm,
        focal_px: args.focal_px,
        image_width: frames[0].width,
        image_height: frames[0].height,
        tiles_x: dsi.tiles_x,
        tiles_y: dsi.tiles_y,
        disparity_range: [args.disparity_range.0, args.disparity_range.1],
        input: format!("{:?}", frames[0].kind),
        tiles_valid: valid.len(),
        tiles_weak: disparity.len() - valid.len(),
        disparity_min: valid.iter().copied().reduce(f32::min),
        disparity_max: valid.iter().copied().reduce(f32::max),
        disparity_mean: (!valid.is_empty()).then(|| valid.iter().sum::<f32>() / valid.len() as f32),
        load_seconds,
        process_seconds,
        write_seconds,
        passes: &report,
        simd: format!("{:?}", super::kernels::table::Kernels::detect().set()),
    };
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| ProcessError::Invalid(e.to_string()))?;
    let path = args.out.join("summary.json");
    std::fs::write(&path, json).map_err(|source| ProcessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(format!(
        "{}×{} tiles, {} valid, processed in {:.2} s; wrote {}",
        dsi.tiles_x,
        dsi.tiles_y,
        valid.len(),
        process_seconds,
        args.out.display()
    ))
}
