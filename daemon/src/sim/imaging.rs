//! Sensor imaging: what a simulated MT9P006 outputs for one frame, from the scene's radiance
//! and the register settings in effect for that frame.
//!
//! The scene is static, so its band-limited radiance is rendered once per (camera, window,
//! decimation) and cached ([`RadianceCache`]); per frame only the cheap, setting-dependent part
//! runs: exposure × colour gain, shot noise and read noise, 12-bit clipping and the Bayer mosaic
//! as the sensor reads it out (window, skip/bin decimation, mirror). Radiance comes from a
//! [`RadianceSource`]: the synthetic 3-D scene seen by the default quad rig ([`SyntheticScene`]),
//! or PNG files replayed per camera ([`ImageFiles`], `--scene FILE`).
//!
//! Also the pixel pipeline's fixed steps the FPGA applies before compression: the gamma table
//! (12 → 8 bits) and the demosaic for colour JPEG.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use super::light::Light;
use super::scene::{RgbImage, Scene, Window, World};
use super::sensor::CapturedSettings;
use crate::hw::cmprs::bayer_color;
use crate::tileproc::geometry::{Rig, tile_centre};
use crate::tileproc::rawframe::ReadoutWindow;

/// Sensor pixel coordinates of the first active pixel (MT9P006 default column/row start):
/// register window (16, 54) is scene pixel (0, 0).
pub const ACTIVE_LEFT: u32 = 16;
pub const ACTIVE_TOP: u32 = 54;
/// Full scale of the sensor's ADC.
pub const MAX_DN: u16 = 4095;

/// Where the radiance of each camera comes from.
pub trait RadianceSource: Send + Sync {
    /// Linear RGB radiance (~0..1) of `camera` over a window of scene pixels, band-limited:
    /// `width/decimation × height/decimation` output pixels.
    fn render(&self, camera: usize, window: Window) -> RgbImage;
    /// Ground truth of the virtual centre camera at its pixel `(x, y)`, if known.
    fn depth_center(&self, _x: f64, _y: f64) -> Option<f64> {
        None
    }
    fn disparity_center(&self, _x: f64, _y: f64) -> Option<f64> {
        None
    }
    /// Which surface the virtual centre camera sees at `(x, y)` and whether it is textured.
    fn surface_center(&self, _x: f64, _y: f64) -> Option<(usize, bool)> {
        None
    }
    fn describe(&self) -> String;
}

/// Names of the layers of [`tile_truth`].
pub const TRUTH_LAYERS: [&str; 3] = ["disparity", "depth", "textured"];

/// Ground truth on a DSI's tile grid over a readout `window`: disparity at the tile centre
/// (readout pixels), depth (m), and 1 where the tile's window sees one textured surface.
pub fn tile_truth(
    source: &dyn RadianceSource,
    window: &ReadoutWindow,
    tiles_x: usize,
    tiles_y: usize,
) -> Vec<Vec<f32>> {
    let dec = window.decimation as f64;
    let mut out: Vec<Vec<f32>> = (0..TRUTH_LAYERS.len())
        .map(|_| Vec::with_capacity(tiles_x * tiles_y))
        .collect();
    for y in 0..tiles_y {
        for x in 0..tiles_x {
            let [cx, cy] = tile_centre(x, y);
            let [sx, sy] = window.to_sensor(cx, cy);
            out[0].push(
                source
                    .disparity_center(sx, sy)
                    .map_or(f32::NAN, |v| (v / dec) as f32),
            );
            out[1].push(source.depth_center(sx, sy).map_or(f32::NAN, |v| v as f32));
            let surface = source.surface_center(sx, sy);
            let one = surface.is_some_and(|(_, textured)| textured)
                && [-7.5, 0.0, 7.5].iter().all(|dy| {
                    [-7.5, 0.0, 7.5].iter().all(|dx| {
                        let [px, py] = window.to_sensor(cx + dx, cy + dy);
                        source.surface_center(px, py) == surface
                    })
                });
            out[2].push(one as u8 as f32);
        }
    }
    out
}

/// The synthetic 3-D scene (textured surfaces at known depths) seen by a rig.
pub struct SyntheticScene {
    pub scene: Scene,
    pub rig: Rig,
}

impl SyntheticScene {
    /// The default scene seen by the default quad (2×2 cameras, 150 mm baseline, 4.5 mm lens,
    /// 2.2 µm pixels, 2592×1936).
    pub fn default_quad() -> Self {
        Self::quad(World::Default)
    }

    /// One of the worlds seen by the default quad.
    pub fn quad(world: World) -> Self {
        SyntheticScene {
            scene: Scene::world(world),
            rig: Rig::default_quad(),
        }
    }
}

impl RadianceSource for SyntheticScene {
    fn render(&self, camera: usize, window: Window) -> RgbImage {
        self.scene.render(&self.rig, camera, window)
    }
    fn depth_center(&self, x: f64, y: f64) -> Option<f64> {
        self.scene.depth_center(&self.rig, x, y)
    }
    fn disparity_center(&self, x: f64, y: f64) -> Option<f64> {
        self.scene.disparity_center(&self.rig, x, y)
    }
    fn surface_center(&self, x: f64, y: f64) -> Option<(usize, bool)> {
        let name = self.scene.surface_center(&self.rig, x, y)?;
        let index = self.scene.surfaces.iter().position(|s| s.name == name)?;
        Some((index, !name.contains("untextured")))
    }
    fn describe(&self) -> String {
        format!(
            "synthetic scene ({} surfaces), {}-camera rig",
            self.scene.surfaces.len(),
            self.rig.cameras.len()
        )
    }
}

#[derive(Debug, Error)]
pub enum SceneFileError {
    #[error("scene image {path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error("scene image {path}: unsupported PNG format ({format})")]
    Format { path: PathBuf, format: String },
}

/// PNG files replayed as the cameras' radiance: one file for all cameras, or a path with
/// `{camera}` that is replaced by the camera index (0..). Each image is stretched over the
/// sensor's active area and box-filtered over each output pixel's footprint (summed-area table),
/// so decimated windows do not alias.
pub struct ImageFiles {
    images: Vec<AreaTable>,
    sensor: (u32, u32),
    label: String,
}

/// Summed-area table of a linear image, for exact box averages.
struct AreaTable {
    width: usize,
    height: usize,
    /// (width + 1) × (height + 1) prefix sums.
    sums: Vec<[f64; 3]>,
}

impl AreaTable {
    fn new(width: usize, height: usize, pixels: &[[f32; 3]]) -> Self {
        let stride = width + 1;
        let mut sums = vec![[0.0f64; 3]; stride * (height + 1)];
        for y in 0..height {
            let mut row = [0.0f64; 3];
            for x in 0..width {
                let p = pixels[y * width + x];
                for c in 0..3 {
                    row[c] += p[c] as f64;
                    sums[(y + 1) * stride + x + 1][c] = sums[y * stride + x + 1][c] + row[c];
                }
            }
        }
        AreaTable {
            width,
            height,
            sums,
        }
    }

    /// Mean over the image rectangle [x0, x1) × [y0, y1) (integer pixel bounds, clamped).
    fn mean(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> [f32; 3] {
        let (x0, x1) = (x0.min(self.width - 1), x1.clamp(x0 + 1, self.width));
        let (y0, y1) = (y0.min(self.height - 1), y1.clamp(y0 + 1, self.height));
        let s = self.width + 1;
        let area = ((x1 - x0) * (y1 - y0)) as f64;
        let at = |x: usize, y: usize| self.sums[y * s + x];
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        [0, 1, 2].map(|k| ((d[k] - b[k] - c[k] + a[k]) / area) as f32)
    }
}

fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Largest scene image, in multiples of the sensor's area: it is box-filtered down to the sensor
/// anyway, and it costs ≈ 40 bytes per pixel while loading (24 kept, in the area table).
const MAX_SCENE_AREA_PER_SENSOR: u64 = 4;

/// Reads a PNG for a sensor of `sensor` active pixels. The size in the header is checked before
/// anything is allocated for it, so a small file that claims a huge image is refused.
fn read_png(path: &Path, sensor: (u32, u32)) -> Result<AreaTable, SceneFileError> {
    let read_err = |message: String| SceneFileError::Read {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| read_err(e.to_string()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| read_err(e.to_string()))?;
    let (w, h) = (reader.info().width, reader.info().height);
    let max_pixels = MAX_SCENE_AREA_PER_SENSOR * sensor.0 as u64 * sensor.1 as u64;
    if w as u64 * h as u64 > max_pixels || w > 16384 || h > 16384 {
        return Err(read_err(format!(
            "{w}×{h} pixels is more than a replayed scene may have ({:.1} Mpx, sides ≤ 16384); \
             scale it down",
            max_pixels as f64 / 1e6
        )));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| read_err("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| read_err(e.to_string()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if w == 0 || h == 0 {
        return Err(read_err(format!("size {w}×{h} has no pixels")));
    }
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => {
            return Err(SceneFileError::Format {
                path: path.to_path_buf(),
                format: format!("{other:?}"),
            });
        }
    };
    let wide = info.bit_depth == png::BitDepth::Sixteen;
    let sample = |i: usize| -> f32 {
        if wide {
            u16::from_be_bytes([buf[2 * i], buf[2 * i + 1]]) as f32 / 65535.0
        } else {
            buf[i] as f32 / 255.0
        }
    };
    let mut pixels = Vec::with_capacity(w * h);
    for p in 0..w * h {
        let base = p * channels;
        let rgb = if channels < 3 {
            let v = srgb_to_linear(sample(base));
            [v; 3]
        } else {
            [0, 1, 2].map(|c| srgb_to_linear(sample(base + c)))
        };
        pixels.push(rgb);
    }
    Ok(AreaTable::new(w, h, &pixels))
}

impl ImageFiles {
    /// Loads `path` (or, if it contains `{camera}`, one file per camera of `cameras`) for a
    /// sensor of `sensor` = (width, height) active pixels.
    pub fn load(path: &Path, cameras: usize, sensor: (u32, u32)) -> Result<Self, SceneFileError> {
        let text = path.to_string_lossy();
        let images = if text.contains("{camera}") {
            (0..cameras)
                .map(|c| read_png(Path::new(&text.replace("{camera}", &c.to_string())), sensor))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            vec![read_png(path, sensor)?]
        };
        Ok(ImageFiles {
            images,
            sensor,
            label: text.into_owned(),
        })
    }
}

impl RadianceSource for ImageFiles {
    fn render(&self, camera: usize, window: Window) -> RgbImage {
        let image = &self.images[camera.min(self.images.len() - 1)];
        let d = window.decimation.max(1);
        let (w, h) = (window.width / d, window.height / d);
        let sx = image.width as f64 / self.sensor.0 as f64;
        let sy = image.height as f64 / self.sensor.1 as f64;
        let mut data = Vec::with_capacity((w * h) as usize);
        for j in 0..h {
            let y0 = (window.top + j * d) as f64 * sy;
            let y1 = (window.top + (j + 1) * d) as f64 * sy;
            for i in 0..w {
                let x0 = (window.left + i * d) as f64 * sx;
                let x1 = (window.left + (i + 1) * d) as f64 * sx;
                data.push(image.mean(
                    x0.floor() as usize,
                    y0.floor() as usize,
                    x1.ceil() as usize,
                    y1.ceil() as usize,
                ));
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    fn describe(&self) -> String {
        format!("image files {}", self.label)
    }
}

// ---- the sensor's output for one frame ----------------------------------------------------

/// Photometric model of the sensor (MT9P006-like, at unity gain).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// 12-bit counts per unit radiance per millisecond of exposure at unity gain.
    pub dn_per_radiance_ms: f32,
    /// Electrons per count at unity gain (sets shot noise).
    pub electrons_per_dn: f32,
    /// Read noise, counts rms (added after the gain).
    pub read_noise_dn: f32,
}

impl Default for SensorModel {
    fn default() -> Self {
        SensorModel {
            dn_per_radiance_ms: 300.0,
            electrons_per_dn: 2.0,
            read_noise_dn: 2.0,
        }
    }
}

/// What the sensor read out for the window of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Readout {
    /// Scene-pixel window and decimation rendered (see [`readout_for`]).
    pub window: WindowKey,
    pub width: usize,
    pub height: usize,
    /// Bit 0: Bayer columns swapped, bit 1: rows swapped (see `hw::cmprs::bayer_color`).
    pub bayer_shift: u8,
    pub mirror_h: bool,
    pub mirror_v: bool,
}

/// Hashable copy of a [`Window`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct WindowKey {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    pub decimation: u32,
}

impl WindowKey {
    pub fn window(self) -> Window {
        Window {
            left: self.left,
            top: self.top,
            width: self.width,
            height: self.height,
            decimation: self.decimation,
        }
    }
}

/// Output geometry of a frame from the sensor settings. Skip and bin both decimate (the render
/// is band-limited either way); the horizontal factor is used for both axes when they differ.
pub fn readout_for(settings: &CapturedSettings) -> Readout {
    let dec_x = (settings.col_skip.max(settings.col_bin) + 1).max(1);
    let left = settings.window.left.saturating_sub(ACTIVE_LEFT);
    let top = settings.window.top.saturating_sub(ACTIVE_TOP);
    let width = (settings.window.width / dec_x / 2 * 2).max(2);
    let height = (settings.window.height / dec_x / 2 * 2).max(2);
    let mut shift = ((left & 1) | ((top & 1) << 1)) as u8;
    // A mirrored even-sized readout starts on the other colour of each pair.
    if settings.mirror_h {
        shift ^= 1;
    }
    if settings.mirror_v {
        shift ^= 2;
    }
    Readout {
        window: WindowKey {
            left,
            top,
            width: width * dec_x,
            height: height * dec_x,
            decimation: dec_x,
        },
        width: width as usize,
        height: height as usize,
        bayer_shift: shift,
        mirror_h: settings.mirror_h,
        mirror_v: settings.mirror_v,
    }
}

/// Bayer-selected radiance of one readout (the scene part that never changes), in output order
/// (mirrors applied).
pub struct MosaicRadiance {
    pub readout: Readout,
    pub values: Vec<f32>,
}

/// Renders are expensive; keep them per (camera, window).
#[derive(Default)]
pub struct RadianceCache {
    entries: HashMap<(usize, Readout), Arc<MosaicRadiance>>,
}

/// Renders kept per camera (windows change rarely; this bounds memory if they do).
const CACHE_ENTRIES: usize = 4;

impl RadianceCache {
    pub fn get(
        &mut self,
        source: &dyn RadianceSource,
        camera: usize,
        readout: Readout,
    ) -> Arc<MosaicRadiance> {
        if let Some(hit) = self.entries.get(&(camera, readout)) {
            return hit.clone();
        }
        if self.entries.len() >= CACHE_ENTRIES {
            self.entries.clear();
        }
        let rgb = source.render(camera, readout.window.window());
        let (w, h) = (readout.width, readout.height);
        let mut values = vec![0.0f32; w * h];
        let (rw, rh) = (rgb.width as usize, rgb.height as usize);
        for y in 0..h {
            for x in 0..w {
                // Output pixel (x, y) shows scene pixel (sx, sy) of the render.
                let sx = if readout.mirror_h { w - 1 - x } else { x };
                let sy = if readout.mirror_v { h - 1 - y } else { y };
                let colour = match bayer_color(x, y, readout.bayer_shift) {
                    0 => 0,
                    3 => 2,
                    _ => 1,
                };
                values[y * w + x] = if sx < rw && sy < rh {
                    rgb.data[sy * rw + sx][colour]
                } else {
                    0.0
                };
            }
        }
        let entry = Arc::new(MosaicRadiance { readout, values });
        self.entries.insert((camera, readout), entry.clone());
        entry
    }
}

/// Deterministic per-frame noise: xorshift64* indexing a table of standard normal samples.
pub struct Noise {
    table: Vec<f32>,
}

impl Default for Noise {
    fn default() -> Self {
        // Box–Muller from a fixed generator: the table is the same in every run.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = move || {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            ((state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut table = Vec::with_capacity(1 << 16);
        while table.len() < 1 << 16 {
            let (u1, u2) = (uniform(), uniform());
            let r = (-2.0 * u1.ln()).sqrt();
            let a = std::f64::consts::TAU * u2;
            table.push((r * a.cos()) as f32);
            table.push((r * a.sin()) as f32);
        }
        Noise { table }
    }
}

/// Exposes one frame: 12-bit Bayer counts from the cached radiance and the frame's settings
/// (exposure in µs, per-colour gains), with shot and read noise seeded by `seed`.
pub fn expose(
    radiance: &MosaicRadiance,
    settings: &CapturedSettings,
    light: &Light,
    model: &SensorModel,
    noise: &Noise,
    seed: u64,
    out: &mut Vec<u16>,
) {
    let readout = radiance.readout;
    let (w, h) = (readout.width, readout.height);
    out.clear();
    out.reserve(w * h);
    // Gains are [red, green1, blue, green2]; histogram colours are r, g, gb, b.
    let g = settings.gains.map(|v| v as f32);
    // The light's colour per histogram colour (r, g, gb, b), times the sensor's gains.
    let lit = light.channel_gains();
    let colour_gain = [g[0] * lit[0], g[1] * lit[1], g[3] * lit[1], g[2] * lit[2]];
    let scale = model.dn_per_radiance_ms * (settings.exposure_us as f32 / 1000.0);
    let exposure_ns = (settings.exposure_us * 1000.0) as u64;
    let inv_e = 1.0 / model.electrons_per_dn;
    let mut state = seed | 1;
    let mask = noise.table.len() - 1;
    for y in 0..h {
        let row = &radiance.values[y * w..(y + 1) * w];
        // Rolling shutter: row y integrates over the exposure that ends at its readout.
        let read_ns = settings.time_ns + (y as u64 + 1) * settings.row_time_ns;
        let flicker = light.flicker_mean(read_ns.saturating_sub(exposure_ns), exposure_ns);
        let gains = [
            colour_gain[bayer_color(0, y, readout.bayer_shift)] * flicker,
            colour_gain[bayer_color(1, y, readout.bayer_shift)] * flicker,
        ];
        for (x, &value) in row.iter().enumerate() {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let r = state.wrapping_mul(0x2545_f491_4f6c_dd1d);
            let n1 = noise.table[(r as usize) & mask];
            let n2 = noise.table[((r >> 32) as usize) & mask];
            let signal = (value.max(0.0) * scale).min(65535.0);
            let shot = (signal * inv_e).sqrt() * n1;
            let dn = (signal + shot) * gains[x & 1] + model.read_noise_dn * n2;
            out.push(dn.round().clamp(0.0, MAX_DN as f32) as u16);
        }
    }
}

/// The FPGA's gamma table: 12-bit linear counts → 8 bits (`hw::cmprs::GAMMA_POWER`).
pub struct Gamma {
    table: Vec<u8>,
}

impl Default for Gamma {
    fn default() -> Self {
        let table = (0..=MAX_DN as usize)
            .map(|v| {
                (255.0 * (v as f64 / MAX_DN as f64).powf(crate::hw::cmprs::GAMMA_POWER)).round()
                    as u8
            })
            .collect();
        Gamma { table }
    }
}

impl Gamma {
    pub fn apply(&self, raw: &[u16], out: &mut Vec<u8>) {
        out.clear();
        out.extend(
            raw.iter()
                .map(|&v| self.table[(v as usize).min(MAX_DN as usize)]),
        );
    }
}

/// Bilinear demosaic of 8-bit Bayer data to interleaved RGB (edges mirrored, which keeps the
/// colour phase).
pub fn demosaic(bayer: &[u8], width: usize, height: usize, shift: u8, out: &mut Vec<u8>) {
    out.clear();
    out.resize(width * height * 3, 0);
    if width < 2 || height < 2 {
        return;
    }
    // A copy with a one-pixel mirrored border keeps the inner loop free of edge cases.
    let pw = width + 2;
    let mut padded = vec![0u16; pw * (height + 2)];
    let reflect = |i: isize, n: usize| -> usize {
        if i < 0 {
            (-i) as usize
        } else if i as usize >= n {
            2 * n - 2 - i as usize
        } else {
            i as usize
        }
    };
    for py in 0..height + 2 {
        let sy = reflect(py as isize - 1, height);
        for px in 0..pw {
            let sx = reflect(px as isize - 1, width);
            padded[py * pw + px] = bayer[sy * width + sx] as u16;
        }
    }
    for y in 0..height {
        let up = &padded[y * pw..(y + 1) * pw];
        let mid = &padded[(y + 1) * pw..(y + 2) * pw];
        let down = &padded[(y + 2) * pw..(y + 3) * pw];
        let colours = [bayer_color(0, y, shift), bayer_color(1, y, shift)];
        let row = &mut out[y * width * 3..(y + 1) * width * 3];
        for x in 0..width {
            let (l, c, r) = (x, x + 1, x + 2);
            let here = mid[c];
            let horiz = (mid[l] + mid[r]).div_ceil(2);
            let vert = (up[c] + down[c]).div_ceil(2);
            let cross = (mid[l] + mid[r] + up[c] + down[c] + 2) / 4;
            let diag = (up[l] + up[r] + down[l] + down[r] + 2) / 4;
            let rgb = match colours[x & 1] {
                0 => [here, cross, diag],
                3 => [diag, cross, here],
                // Green on a red row: red left/right, blue above/below.
                1 => [horiz, here, vert],
                _ => [vert, here, horiz],
            };
            row[3 * x] = rgb[0] as u8;
            row[3 * x + 1] = rgb[1] as u8;
            row[3 * x + 2] = rgb[2] as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::mt9p006::TriggerMode;
    use crate::sim::sensor::SensorWindow;

    struct Flat(f32);
    impl RadianceSource for Flat {
        fn render(&self, _camera: usize, window: Window) -> RgbImage {
            let d = window.decimation.max(1);
            let (w, h) = (window.width / d, window.height / d);
            RgbImage {
                width: w,
                height: h,
                data: vec![[self.0; 3]; (w * h) as usize],
            }
        }
        fn describe(&self) -> String {
            "flat".into()
        }
    }

    pub(crate) fn settings(exposure_us: f64, gain: f64) -> CapturedSettings {
        CapturedSettings {
            frame: crate::frameno::FrameNo(1),
            time_ns: 0,
            window: SensorWindow {
                left: ACTIVE_LEFT,
                top: ACTIVE_TOP,
                width: 64,
                height: 32,
            },
            mirror_h: false,
            mirror_v: false,
            col_skip: 1,
            row_skip: 1,
            col_bin: 0,
            row_bin: 0,
            shutter_rows: 100,
            row_time_ns: 10_000,
            exposure_us,
            gain_codes: [8; 4],
            gains: [gain; 4],
            trigger: TriggerMode::Continuous,
            hblank: 0,
            vblank: 26,
            sensor_frame_ns: 1_000_000,
        }
    }

    #[test]
    fn exposure_scales_the_image_and_noise_is_seeded() {
        let mut cache = RadianceCache::default();
        let short = settings(2000.0, 1.0);
        let readout = readout_for(&short);
        assert_eq!((readout.width, readout.height), (32, 16));
        let radiance = cache.get(&Flat(0.5), 0, readout);
        let (model, noise) = (SensorModel::default(), Noise::default());
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        let light = Light::default();
        expose(&radiance, &short, &light, &model, &noise, 7, &mut a);
        let long = settings(4000.0, 1.0);
        expose(&radiance, &long, &light, &model, &noise, 7, &mut b);
        expose(&radiance, &short, &light, &model, &noise, 7, &mut c);
        assert_eq!(a, c, "same seed, same frame");
        let mean = |v: &[u16]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        assert!((mean(&a) - 300.0).abs() < 10.0, "{}", mean(&a));
        assert!((mean(&b) / mean(&a) - 2.0).abs() < 0.05);
    }

    #[test]
    fn demosaic_of_flat_grey_is_flat() {
        let bayer = vec![100u8; 16 * 8];
        let mut rgb = Vec::new();
        demosaic(&bayer, 16, 8, 0, &mut rgb);
        assert!(rgb.iter().all(|&v| v == 100));
    }
}
