//! The scene renderer: textured planar surfaces at known depths, seen through a [`Rig`].
//!
//! Used by the simulated sensors (radiance of each port) and by the tile-processor accuracy
//! tests (ground-truth depth and disparity), so both see exactly the same world.
//!
//! API:
//! - [`Scene::default_scene`]: a background at ~400 m and fronto-parallel planes at disparities
//!   from ~0.75 to ~29.3 px (fractional values) in [`Rig::default_quad`], a plane slanted by 50°
//!   (disparity ~13…21 px across it) and an untextured grey patch (for "low strength" checks).
//! - [`Scene::world`]`(`[`World`]`)`: that scene or one of three rich in depth edges — thin
//!   poles and fence rails in front of a far wall, overlapping slanted boards, and an untextured
//!   wall with a few textured features — chosen by `[sim] world` (`--world`).
//! - [`Scene::render`]`(rig, camera, window)`: linear RGB radiance (~0..1) of one camera over a
//!   sensor window, optionally decimated (`width/decimation × height/decimation` output pixels,
//!   each the average footprint of `decimation²` sensor pixels). Pinhole + the camera's radial
//!   distortion, residual table and misalignment, exactly as [`CameraModel`] models them.
//! - [`Scene::depth_center`] / [`Scene::disparity_center`]: ground truth on the ray of the rig's
//!   reference view (the virtual centre camera for the quad) through a sensor pixel — the depth
//!   is z along that view's optical axis (the ray parameter when the ray has unit z), and
//!   disparity is `baseline · focal_px / z`.
//! - [`RgbImage::to_bayer`] / [`RgbImage::to_gray`]: sensor-like single-channel images.
//!
//! Band limitation: textures are smooth procedural images (blurred multi-octave noise with a
//! palette) sampled through a mip-map whose level follows each output pixel's footprint on the
//! surface (trilinear), so neither full-resolution nor decimated renders alias. Edges between
//! surfaces are hard (one sample per pixel), as occlusion edges are in real images.
//!
//! Speed: one ray per output pixel (a few hundred ns); a 648×484 decimated render of four
//! cameras takes a small fraction of a second on one core in release.

use std::sync::Arc;

use crate::tileproc::BayerPattern;
use crate::tileproc::geometry::{CameraModel, Rig};

/// Linear radiance image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<[f32; 3]>,
}

impl RgbImage {
    /// Bayer mosaic (one colour per pixel) of this image; `pattern` names the colour of the
    /// top-left 2×2 cell.
    pub fn to_bayer(&self, pattern: BayerPattern) -> Vec<f32> {
        let w = self.width as usize;
        self.data
            .iter()
            .enumerate()
            .map(|(i, rgb)| rgb[pattern.colour_at(i % w, i / w)])
            .collect()
    }

    /// Luminance (Rec. 601 weights).
    pub fn to_gray(&self) -> Vec<f32> {
        self.data
            .iter()
            .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
            .collect()
    }
}

/// A sensor window to render: sensor pixels `left..left+width`, `top..top+height`; the output
/// has `width/decimation × height/decimation` pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    pub decimation: u32,
}

impl Window {
    /// The whole sensor of a camera at full resolution.
    pub fn full(camera: &CameraModel) -> Window {
        Window {
            left: 0,
            top: 0,
            width: camera.width,
            height: camera.height,
            decimation: 1,
        }
    }
}

/// Deterministic generator for the procedural textures (SplitMix64).
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// One mip level: `size × size` RGB texels, wrapping.
#[derive(Debug, Clone)]
struct MipLevel {
    size: usize,
    texels: Vec<[f32; 3]>,
}

impl MipLevel {
    #[inline]
    fn bilinear(&self, s: f64, t: f64) -> [f32; 3] {
        let mask = self.size - 1;
        let (fs, ft) = (s.floor(), t.floor());
        let (ax, ay) = ((s - fs) as f32, (t - ft) as f32);
        let (x0, y0) = ((fs as i64 as usize) & mask, (ft as i64 as usize) & mask);
        let (x1, y1) = ((x0 + 1) & mask, (y0 + 1) & mask);
        let at = |x: usize, y: usize| self.texels[y * self.size + x];
        let (p, q, r, u) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        let mut out = [0.0; 3];
        for c in 0..3 {
            let top = p[c] + (q[c] - p[c]) * ax;
            let bottom = r[c] + (u[c] - r[c]) * ax;
            out[c] = top + (bottom - top) * ay;
        }
        out
    }

    /// Half-size level, filtered with [1 3 3 1]/8 in both directions.
    fn reduce(&self) -> MipLevel {
        let n = self.size / 2;
        let mask = self.size - 1;
        const W: [f32; 4] = [0.125, 0.375, 0.375, 0.125];
        let mut texels = vec![[0.0f32; 3]; n * n];
        for y in 0..n {
            for x in 0..n {
                let mut acc = [0.0f32; 3];
                for (j, wy) in W.iter().enumerate() {
                    let sy = (2 * y + j + self.size - 1) & mask;
                    for (i, wx) in W.iter().enumerate() {
                        let sx = (2 * x + i + self.size - 1) & mask;
                        let t = self.texels[sy * self.size + sx];
                        for c in 0..3 {
                            acc[c] += wx * wy * t[c];
                        }
                    }
                }
                texels[y * n + x] = acc;
            }
        }
        MipLevel { size: n, texels }
    }
}

/// A tileable, band-limited procedural texture with its mip-map.
#[derive(Debug, Clone)]
pub struct Texture {
    levels: Vec<MipLevel>,
}

impl Texture {
    /// A uniform colour (no texture at all).
    pub fn uniform(colour: [f32; 3]) -> Texture {
        Texture {
            levels: vec![MipLevel {
                size: 1,
                texels: vec![colour],
            }],
        }
    }

    /// Multi-octave smooth noise mapped through a two-colour palette plus a luminance detail
    /// layer; `size` is a power of two; `roughness` (0..1) weights the fine octaves.
    pub fn noise(size: usize, seed: u64, low: [f32; 3], high: [f32; 3], roughness: f32) -> Texture {
        let size = size.next_power_of_two().max(8);
        let mut rng = SplitMix(seed);
        let mut colour_field = vec![0.0f32; size * size];
        let mut detail_field = vec![0.0f32; size * size];
        let mut amplitude_sum = [0.0f32; 2];
        let mut period = size / 4;
        while period >= 2 {
            let weight = (period as f32 / size as f32).powf(0.5 - 0.5 * roughness);
            let field = octave(size, period, &mut rng);
            // Coarse octaves drive the colour, fine ones the luminance detail.
            let coarse = period >= size / 16;
            let (target, sum) = if coarse {
                (&mut colour_field, &mut amplitude_sum[0])
            } else {
                (&mut detail_field, &mut amplitude_sum[1])
            };
            for (t, f) in target.iter_mut().zip(&field) {
                *t += weight * f;
            }
            *sum += weight;
            period /= 2;
        }
        for (field, sum) in [
            (&mut colour_field, amplitude_sum[0]),
            (&mut detail_field, amplitude_sum[1]),
        ] {
            let s = if sum > 0.0 { 1.0 / sum } else { 0.0 };
            field.iter_mut().for_each(|v| *v *= s);
        }
        let mut texels: Vec<[f32; 3]> = colour_field
            .iter()
            .zip(&detail_field)
            .map(|(&c, &d)| {
                let t = (0.5 + 1.6 * (c - 0.5)).clamp(0.0, 1.0);
                let shade = 0.55 + 0.9 * (d - 0.5) + 0.45 * t;
                let mut rgb = [0.0f32; 3];
                for k in 0..3 {
                    rgb[k] = ((low[k] + (high[k] - low[k]) * t) * shade).clamp(0.02, 1.0);
                }
                rgb
            })
            .collect();
        blur_wrapped(&mut texels, size, 0.8);
        let mut levels = vec![MipLevel { size, texels }];
        while let Some(last) = levels.last() {
            if last.size <= 1 {
                break;
            }
            let next = last.reduce();
            levels.push(next);
        }
        Texture { levels }
    }

    /// Trilinear lookup at texel coordinates with a footprint of `footprint` texels per sample.
    #[inline]
    fn sample(&self, s: f64, t: f64, footprint: f64) -> [f32; 3] {
        if self.levels.len() == 1 && self.levels[0].size == 1 {
            return self.levels[0].texels[0];
        }
        let lod = footprint.max(1e-9).log2().max(0.0);
        let top = (self.levels.len() - 1) as f64;
        let lod = lod.min(top);
        let l0 = lod.floor() as usize;
        let frac = (lod - l0 as f64) as f32;
        // Level l has texels 2^l times larger; centre-aligned coordinates.
        let at = |l: usize| {
            let scale = 0.5f64.powi(l as i32);
            self.levels[l].bilinear(s * scale - 0.5, t * scale - 0.5)
        };
        let a = at(l0);
        if frac <= 1e-6 || l0 + 1 >= self.levels.len() {
            return a;
        }
        let b = at(l0 + 1);
        [
            a[0] + (b[0] - a[0]) * frac,
            a[1] + (b[1] - a[1]) * frac,
            a[2] + (b[2] - a[2]) * frac,
        ]
    }
}

/// One octave of smooth value noise with the given period (smoothstep interpolation, wrapping).
fn octave(size: usize, period: usize, rng: &mut SplitMix) -> Vec<f32> {
    let cells = size / period;
    let grid: Vec<f32> = (0..cells * cells).map(|_| rng.next_f32()).collect();
    let mut out = vec![0.0f32; size * size];
    for y in 0..size {
        let gy = y as f32 / period as f32;
        let (iy, fy) = (gy.floor() as usize, gy.fract());
        let sy = fy * fy * (3.0 - 2.0 * fy);
        for x in 0..size {
            let gx = x as f32 / period as f32;
            let (ix, fx) = (gx.floor() as usize, gx.fract());
            let sx = fx * fx * (3.0 - 2.0 * fx);
            let g = |i: usize, j: usize| grid[(j % cells) * cells + (i % cells)];
            let top = g(ix, iy) + (g(ix + 1, iy) - g(ix, iy)) * sx;
            let bottom = g(ix, iy + 1) + (g(ix + 1, iy + 1) - g(ix, iy + 1)) * sx;
            out[y * size + x] = top + (bottom - top) * sy;
        }
    }
    out
}

/// Separable Gaussian blur with wrap-around.
fn blur_wrapped(texels: &mut [[f32; 3]], size: usize, sigma: f32) {
    let radius = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f32 = kernel.iter().sum();
    let mut tmp = vec![[0.0f32; 3]; size * size];
    for pass in 0..2 {
        for y in 0..size {
            for x in 0..size {
                let mut acc = [0.0f32; 3];
                for (k, w) in kernel.iter().enumerate() {
                    let o = k as i64 - radius;
                    let (sx, sy) = if pass == 0 {
                        ((x as i64 + o).rem_euclid(size as i64) as usize, y)
                    } else {
                        (x, (y as i64 + o).rem_euclid(size as i64) as usize)
                    };
                    let t = texels[sy * size + sx];
                    for c in 0..3 {
                        acc[c] += w * t[c];
                    }
                }
                tmp[y * size + x] = [acc[0] / norm, acc[1] / norm, acc[2] / norm];
            }
        }
        texels.copy_from_slice(&tmp);
    }
}

/// A textured planar rectangle in the rig frame.
#[derive(Debug, Clone)]
pub struct Surface {
    pub name: String,
    /// Centre of the rectangle, metres, rig frame.
    pub origin: [f64; 3],
    /// Unit in-plane axes (orthogonal).
    pub u_axis: [f64; 3],
    pub v_axis: [f64; 3],
    /// Half sizes along u and v, metres.
    pub half_extent: [f64; 2],
    /// Texel size on the surface, metres.
    pub texel_m: f64,
    pub texture: Arc<Texture>,
}

#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

impl Surface {
    /// A fronto-parallel rectangle at depth `z`, spanning normalised image coordinates
    /// `x/z ∈ [x0, x1]`, `y/z ∈ [y0, y1]` as seen from the rig origin; texels of ~`texel_px`
    /// pixels at focal length `focal_px`.
    pub fn fronto_parallel(
        name: &str,
        z: f64,
        x_range: [f64; 2],
        y_range: [f64; 2],
        focal_px: f64,
        texel_px: f64,
        texture: Arc<Texture>,
    ) -> Surface {
        Surface {
            name: name.to_string(),
            origin: [
                0.5 * (x_range[0] + x_range[1]) * z,
                0.5 * (y_range[0] + y_range[1]) * z,
                z,
            ],
            u_axis: [1.0, 0.0, 0.0],
            v_axis: [0.0, 1.0, 0.0],
            half_extent: [
                0.5 * (x_range[1] - x_range[0]).abs() * z,
                0.5 * (y_range[1] - y_range[0]).abs() * z,
            ],
            texel_m: z * texel_px / focal_px,
            texture,
        }
    }

    /// Ray hit: `(t, u, v)` with the point `origin + t·dir`, or `None`.
    #[inline]
    fn intersect(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<(f64, f64, f64)> {
        let n = cross(self.u_axis, self.v_axis);
        let denom = dot(n, dir);
        if denom.abs() < 1e-12 {
            return None;
        }
        let rel = [
            self.origin[0] - origin[0],
            self.origin[1] - origin[1],
            self.origin[2] - origin[2],
        ];
        let t = dot(n, rel) / denom;
        if t <= 1e-9 {
            return None;
        }
        let q = [
            origin[0] + t * dir[0] - self.origin[0],
            origin[1] + t * dir[1] - self.origin[1],
            origin[2] + t * dir[2] - self.origin[2],
        ];
        let (u, v) = (dot(q, self.u_axis), dot(q, self.v_axis));
        (u.abs() <= self.half_extent[0] && v.abs() <= self.half_extent[1]).then_some((t, u, v))
    }

    /// |cos| of the incidence angle (for the texture footprint).
    fn incidence_cos(&self, dir: [f64; 3]) -> f64 {
        let n = cross(self.u_axis, self.v_axis);
        (dot(n, dir).abs() / dot(dir, dir).sqrt()).max(0.05)
    }
}

/// A set of textured surfaces; the nearest hit along a ray wins.
#[derive(Debug, Clone)]
pub struct Scene {
    pub surfaces: Vec<Surface>,
}

/// Focal length of the default quad in pixels (4.5 mm / 2.2 µm), and its disparity × depth
/// product (150 mm baseline).
const DEFAULT_FOCAL_PX: f64 = 4.5 / 0.0022;
const DEFAULT_BF: f64 = 0.150 * DEFAULT_FOCAL_PX;

/// Depth (m) of a surface at `disparity` px in the default quad.
fn depth_at(disparity: f64) -> f64 {
    DEFAULT_BF / disparity
}

/// A 256² procedural texture (see [`Texture::noise`]).
fn noise_texture(seed: u64, low: [f32; 3], high: [f32; 3], roughness: f32) -> Arc<Texture> {
    Arc::new(Texture::noise(256, seed, low, high, roughness))
}

/// The synthetic worlds the simulation can show (`[sim] world`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(try_from = "String")]
pub enum World {
    /// [`Scene::default_scene`].
    #[default]
    Default,
    /// Thin vertical poles (10–28 px wide, disparity 24 px) and two fence rails (16 px) in
    /// front of a textured wall (2 px): a depth edge every few tiles.
    Poles,
    /// Four textured boards turned 25–45° about the vertical or horizontal axis, overlapping
    /// one another in the view (disparities ≈ 7–32 px), in front of a background (1.5 px).
    Boards,
    /// An untextured wall (disparity 10 px) filling the view with six small textured features
    /// on it (24–48 px squares) and one textured board in front (20 px).
    LowTexture,
}

impl World {
    pub const ALL: [World; 4] = [
        World::Default,
        World::Poles,
        World::Boards,
        World::LowTexture,
    ];

    pub fn name(self) -> &'static str {
        match self {
            World::Default => "default",
            World::Poles => "poles",
            World::Boards => "boards",
            World::LowTexture => "low-texture",
        }
    }
}

impl TryFrom<String> for World {
    type Error = String;
    fn try_from(name: String) -> Result<World, String> {
        name.parse()
    }
}

impl std::str::FromStr for World {
    type Err = String;
    fn from_str(s: &str) -> Result<World, String> {
        World::ALL
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = World::ALL.iter().map(|w| w.name()).collect();
                format!("unknown world '{s}' (one of: {})", names.join(", "))
            })
    }
}

/// A rectangle centred on the reference view's ray through normalised image point `(x, y)` at
/// disparity `disparity`, turned by `yaw` about the vertical and `pitch` about the horizontal
/// axis (degrees); half sizes in metres.
#[allow(clippy::too_many_arguments)]
fn board(
    name: &str,
    disparity: f64,
    centre: [f64; 2],
    yaw_deg: f64,
    pitch_deg: f64,
    half_extent: [f64; 2],
    texel_px: f64,
    texture: Arc<Texture>,
) -> Surface {
    let z = depth_at(disparity);
    let (yaw, pitch) = (yaw_deg.to_radians(), pitch_deg.to_radians());
    Surface {
        name: name.to_string(),
        origin: [centre[0] * z, centre[1] * z, z],
        u_axis: [yaw.cos(), 0.0, yaw.sin()],
        v_axis: [
            -yaw.sin() * pitch.sin(),
            pitch.cos(),
            yaw.cos() * pitch.sin(),
        ],
        half_extent,
        texel_m: z * texel_px / DEFAULT_FOCAL_PX,
        texture,
    }
}

impl Scene {
    /// The default scene (see the module doc). Depths are set from disparities of the default
    /// quad rig.
    pub fn default_scene() -> Scene {
        let f = DEFAULT_FOCAL_PX;
        let (z, tex) = (depth_at, noise_texture);
        let mut surfaces = vec![
            // Distant city/hills background filling the view.
            Surface::fronto_parallel(
                "background",
                z(0.75),
                [-2.0, 2.0],
                [-2.0, 2.0],
                f,
                1.6,
                Arc::new(Texture::noise(
                    512,
                    11,
                    [0.30, 0.42, 0.62],
                    [0.80, 0.78, 0.70],
                    0.6,
                )),
            ),
            Surface::fronto_parallel(
                "far wall",
                z(4.37),
                [-0.60, -0.06],
                [-0.44, -0.03],
                f,
                1.3,
                tex(21, [0.55, 0.25, 0.15], [0.95, 0.80, 0.55], 0.7),
            ),
            Surface::fronto_parallel(
                "mid wall",
                z(11.63),
                [0.05, 0.60],
                [-0.44, -0.06],
                f,
                1.4,
                tex(31, [0.15, 0.35, 0.20], [0.70, 0.85, 0.40], 0.8),
            ),
            Surface::fronto_parallel(
                "near box",
                z(29.3),
                [0.20, 0.56],
                [0.10, 0.42],
                f,
                1.2,
                tex(41, [0.35, 0.20, 0.45], [0.95, 0.70, 0.60], 0.8),
            ),
            Surface::fronto_parallel(
                "post",
                z(20.55),
                [-0.02, 0.12],
                [-0.02, 0.40],
                f,
                1.2,
                tex(51, [0.60, 0.55, 0.20], [0.95, 0.95, 0.80], 0.9),
            ),
            Surface::fronto_parallel(
                "untextured patch",
                z(7.4),
                [0.30, 0.50],
                [-0.02, 0.06],
                f,
                1.0,
                Arc::new(Texture::uniform([0.5, 0.5, 0.5])),
            ),
        ];
        // A wall turned 50° about the vertical axis: disparity ~13 px (far end) to ~21 px.
        let theta = 50f64.to_radians();
        let zc = z(16.5);
        surfaces.push(Surface {
            name: "slanted wall".into(),
            origin: [-0.30 * zc, 0.22 * zc, zc],
            u_axis: [theta.cos(), 0.0, theta.sin()],
            v_axis: [0.0, 1.0, 0.0],
            half_extent: [5.5, 0.17 * zc],
            texel_m: zc * 1.3 / f,
            texture: tex(61, [0.20, 0.25, 0.50], [0.85, 0.75, 0.65], 0.8),
        });
        Scene { surfaces }
    }

    /// One of the worlds (see [`World`]), for the default quad.
    pub fn world(world: World) -> Scene {
        let f = DEFAULT_FOCAL_PX;
        let (z, tex) = (depth_at, noise_texture);
        let wall = |name: &str, disparity: f64, seed| {
            Surface::fronto_parallel(
                name,
                z(disparity),
                [-2.0, 2.0],
                [-2.0, 2.0],
                f,
                1.4,
                Arc::new(Texture::noise(
                    512,
                    seed,
                    [0.25, 0.30, 0.45],
                    [0.85, 0.80, 0.70],
                    0.7,
                )),
            )
        };
        match world {
            World::Default => Scene::default_scene(),
            World::Poles => {
                let mut surfaces = vec![wall("far wall", 2.0, 71)];
                // Widths in pixels at the reference view: 10, 14, 20 and 28, twice over.
                let widths = [10.0, 20.0, 14.0, 28.0, 10.0, 20.0, 14.0, 28.0];
                for (i, w) in widths.iter().enumerate() {
                    let x = -0.56 + 0.16 * i as f64;
                    let half = 0.5 * w / f;
                    surfaces.push(Surface::fronto_parallel(
                        &format!("pole {}", i + 1),
                        z(24.0),
                        [x - half, x + half],
                        [-0.46, 0.46],
                        f,
                        1.1,
                        tex(80 + i as u64, [0.55, 0.45, 0.20], [0.95, 0.90, 0.75], 0.9),
                    ));
                }
                for (i, y) in [0.18, 0.32].iter().enumerate() {
                    let half = 0.5 * 12.0 / f;
                    surfaces.push(Surface::fronto_parallel(
                        &format!("rail {}", i + 1),
                        z(16.0),
                        [-0.62, 0.62],
                        [y - half, y + half],
                        f,
                        1.1,
                        tex(90 + i as u64, [0.20, 0.45, 0.25], [0.75, 0.95, 0.60], 0.9),
                    ));
                }
                Scene { surfaces }
            }
            World::Boards => {
                let board_tex = |seed| tex(seed, [0.30, 0.20, 0.15], [0.95, 0.85, 0.60], 0.8);
                Scene {
                    surfaces: vec![
                        wall("background", 1.5, 101),
                        board(
                            "board 1",
                            8.0,
                            [-0.30, -0.10],
                            40.0,
                            0.0,
                            [9.6, 7.7],
                            1.2,
                            board_tex(111),
                        ),
                        board(
                            "board 2",
                            14.0,
                            [-0.05, 0.05],
                            -30.0,
                            10.0,
                            [3.9, 3.1],
                            1.2,
                            board_tex(112),
                        ),
                        board(
                            "board 3",
                            22.0,
                            [0.22, -0.12],
                            0.0,
                            35.0,
                            [1.7, 1.7],
                            1.2,
                            board_tex(113),
                        ),
                        board(
                            "board 4",
                            30.0,
                            [0.05, 0.22],
                            25.0,
                            -25.0,
                            [1.0, 0.6],
                            1.2,
                            board_tex(114),
                        ),
                    ],
                }
            }
            World::LowTexture => {
                let mut surfaces = vec![Surface::fronto_parallel(
                    "untextured wall",
                    z(10.0),
                    [-2.0, 2.0],
                    [-2.0, 2.0],
                    f,
                    1.0,
                    Arc::new(Texture::uniform([0.55, 0.53, 0.50])),
                )];
                // Features a hair in front of the wall (same disparity to 0.001 px).
                let features = [
                    (-0.45, -0.30, 24.0),
                    (0.10, -0.35, 32.0),
                    (0.40, -0.05, 48.0),
                    (-0.25, 0.10, 40.0),
                    (0.05, 0.30, 24.0),
                    (0.50, 0.35, 32.0),
                ];
                for (i, (x, y, side)) in features.iter().enumerate() {
                    let half = 0.5 * side / f;
                    surfaces.push(Surface::fronto_parallel(
                        &format!("feature {}", i + 1),
                        z(10.0) * 0.9999,
                        [x - half, x + half],
                        [y - half, y + half],
                        f,
                        1.0,
                        tex(120 + i as u64, [0.10, 0.10, 0.15], [0.95, 0.90, 0.85], 0.9),
                    ));
                }
                surfaces.push(board(
                    "near board",
                    20.0,
                    [-0.10, -0.05],
                    0.0,
                    0.0,
                    [2.3, 1.2],
                    1.2,
                    tex(130, [0.40, 0.25, 0.20], [0.95, 0.80, 0.70], 0.8),
                ));
                Scene { surfaces }
            }
        }
    }

    /// Nearest hit along a ray: `(surface index, t, u, v)`.
    #[inline]
    fn trace(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<(usize, f64, f64, f64)> {
        let mut best: Option<(usize, f64, f64, f64)> = None;
        for (i, s) in self.surfaces.iter().enumerate() {
            if let Some((t, u, v)) = s.intersect(origin, dir) {
                if best.is_none_or(|b| t < b.1) {
                    best = Some((i, t, u, v));
                }
            }
        }
        best
    }

    /// Renders one camera of the rig over a sensor window (see the module doc).
    pub fn render(&self, rig: &Rig, camera: usize, window: Window) -> RgbImage {
        let d = window.decimation.max(1);
        let (w, h) = (window.width / d, window.height / d);
        let mut data = vec![[0.0f32; 3]; (w * h) as usize];
        let Some(cam) = rig.cameras.get(camera) else {
            return RgbImage {
                width: w,
                height: h,
                data,
            };
        };
        let rot = cam.rotation();
        let pixel_angle = d as f64 / cam.focal_px();
        let offset = (d as f64 - 1.0) / 2.0;
        for j in 0..h {
            let y = window.top as f64 + (d * j) as f64 + offset;
            for i in 0..w {
                let x = window.left as f64 + (d * i) as f64 + offset;
                let v = cam.pixel_to_camera_dir(x, y);
                let dir = [
                    rot[0][0] * v[0] + rot[0][1] * v[1] + rot[0][2] * v[2],
                    rot[1][0] * v[0] + rot[1][1] * v[1] + rot[1][2] * v[2],
                    rot[2][0] * v[0] + rot[2][1] * v[1] + rot[2][2] * v[2],
                ];
                if let Some((si, t, u, vv)) = self.trace(cam.position_m, dir) {
                    let s = &self.surfaces[si];
                    // Footprint of one output pixel on the surface, in texels.
                    let range = t * dot(dir, dir).sqrt();
                    let footprint = range * pixel_angle / (s.texel_m * s.incidence_cos(dir));
                    data[(j * w + i) as usize] =
                        s.texture.sample(u / s.texel_m, vv / s.texel_m, footprint);
                }
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Depth (m, along the reference view's axis) of the surface seen through reference pixel
    /// `(x, y)` (the virtual centre camera for the quad rig); `None` if nothing is hit.
    pub fn depth_center(&self, rig: &Rig, x: f64, y: f64) -> Option<f64> {
        let (origin, dir) = rig.reference.pixel_ray(x, y);
        self.trace(origin, dir).map(|(_, t, _, _)| t)
    }

    /// Ground-truth disparity (px, rig baseline convention) at reference pixel `(x, y)`.
    pub fn disparity_center(&self, rig: &Rig, x: f64, y: f64) -> Option<f64> {
        self.depth_center(rig, x, y)
            .map(|z| rig.distance_to_disparity(z))
    }

    /// Name of the surface seen through reference pixel `(x, y)`.
    pub fn surface_center(&self, rig: &Rig, x: f64, y: f64) -> Option<&str> {
        let (origin, dir) = rig.reference.pixel_ray(x, y);
        self.trace(origin, dir)
            .map(|(i, _, _, _)| self.surfaces[i].name.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_truth_matches_construction() {
        let rig = Rig::default_quad();
        let scene = Scene::default_scene();
        // Centre of the near box: xn ≈ 0.38, yn ≈ 0.26.
        let f = rig.focal_px();
        let (cx, cy) = (
            rig.reference.principal_point[0],
            rig.reference.principal_point[1],
        );
        let d = scene
            .disparity_center(&rig, cx + 0.38 * f * 0.985, cy + 0.26 * f * 0.985)
            .expect("hit");
        assert!((d - 29.3).abs() < 0.05, "{d}");
    }

    /// Names of the surfaces seen on a grid of reference pixels (every `step` pixels), row by row.
    fn seen(scene: &Scene, rig: &Rig, step: usize) -> Vec<Vec<String>> {
        (0..1936)
            .step_by(step)
            .map(|y| {
                (0..2592)
                    .step_by(step)
                    .map(|x| {
                        let name = scene.surface_center(rig, x as f64 + 0.5, y as f64 + 0.5);
                        name.unwrap_or("nothing").to_string()
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn worlds_have_the_names_they_are_chosen_by() {
        for world in World::ALL {
            assert_eq!(world.name().parse::<World>(), Ok(world));
        }
        let error = "moon".parse::<World>().unwrap_err();
        assert!(
            error.contains("moon") && error.contains("low-texture"),
            "{error}"
        );
    }

    #[test]
    fn poles_world_has_thin_poles_of_the_stated_widths_in_front_of_the_wall() {
        let rig = Rig::default_quad();
        let scene = Scene::world(World::Poles);
        let y = rig.reference.principal_point[1];
        // Along the centre row: runs of the poles' disparity between runs of the wall's.
        let row: Vec<f64> = (0..2592)
            .map(|x| {
                scene
                    .disparity_center(&rig, x as f64 + 0.5, y)
                    .expect("hit")
            })
            .collect();
        let mut runs = Vec::new();
        let mut start = None;
        for (x, d) in row.iter().enumerate() {
            match (start, (d - 24.0).abs() < 0.5) {
                (None, true) => start = Some(x),
                (Some(s), false) => {
                    runs.push(x - s);
                    start = None;
                }
                _ => {}
            }
        }
        assert_eq!(runs.len(), 8, "{runs:?}");
        for (run, width) in runs.iter().zip([10, 20, 14, 28, 10, 20, 14, 28]) {
            // The view's distortion stretches widths a little towards the edges.
            assert!(run.abs_diff(width) <= 2, "{runs:?}");
        }
        assert!(
            row.iter()
                .all(|d| (d - 24.0).abs() < 0.5 || (d - 2.0).abs() < 0.05)
        );
        // The rails cross behind the poles.
        let grid = seen(&scene, &rig, 8);
        assert!(grid.iter().flatten().any(|n| n == "rail 1"));
        assert!(grid.iter().flatten().any(|n| n == "rail 2"));
    }

    #[test]
    fn boards_world_has_four_slanted_boards_that_overlap() {
        let rig = Rig::default_quad();
        let scene = Scene::world(World::Boards);
        let grid = seen(&scene, &rig, 8);
        // Each board is seen, and meets another board (not only the background) somewhere.
        for i in 1..=4 {
            let name = format!("board {i}");
            let cells = grid.iter().flatten().filter(|n| **n == name).count();
            assert!(cells > 100, "{name}: {cells}");
            let meets = grid.windows(2).any(|rows| {
                (0..rows[0].len()).any(|x| {
                    let (a, b) = (&rows[0][x], &rows[1][x]);
                    let right = rows[0].get(x + 1);
                    let other = |n: &String| n != &name && n.starts_with("board");
                    (a == &name && (other(b) || right.is_some_and(other)))
                        || (other(a) && (b == &name || right == Some(&name)))
                })
            });
            assert!(meets, "{name} meets no other board");
        }
        // Slanted: the disparity changes across a board turned about the vertical axis (board
        // 1, left to right) and one turned about the horizontal axis (board 3, top to bottom).
        let f = rig.focal_px();
        let [cx, cy] = rig.reference.principal_point;
        for ([x0, y0], [x1, y1]) in [
            ([-0.50, -0.10], [-0.10, -0.10]),
            ([0.22, -0.20], [0.22, -0.04]),
        ] {
            let d0 = scene
                .disparity_center(&rig, cx + x0 * f, cy + y0 * f)
                .unwrap();
            let d1 = scene
                .disparity_center(&rig, cx + x1 * f, cy + y1 * f)
                .unwrap();
            assert!((d0 - d1).abs() > 1.0, "{d0} {d1}");
        }
    }

    #[test]
    fn low_texture_world_is_mostly_an_untextured_wall_with_features() {
        let rig = Rig::default_quad();
        let scene = Scene::world(World::LowTexture);
        let grid = seen(&scene, &rig, 8);
        let all: Vec<&String> = grid.iter().flatten().collect();
        let wall = all.iter().filter(|n| **n == "untextured wall").count();
        assert!(wall * 10 >= all.len() * 8, "{wall} of {}", all.len());
        for name in (1..=6)
            .map(|i| format!("feature {i}"))
            .chain(["near board".to_string()])
        {
            assert!(all.iter().any(|n| **n == name), "{name} not seen");
        }
    }

    #[test]
    fn decimated_render_has_requested_size_and_texture() {
        let rig = Rig::default_quad();
        let scene = Scene::default_scene();
        let img = scene.render(
            &rig,
            1,
            Window {
                left: 0,
                top: 0,
                width: 2592,
                height: 1936,
                decimation: 16,
            },
        );
        assert_eq!((img.width, img.height), (162, 121));
        let mean = img.data.iter().map(|p| p[1] as f64).sum::<f64>() / img.data.len() as f64;
        let var = img
            .data
            .iter()
            .map(|p| (p[1] as f64 - mean).powi(2))
            .sum::<f64>()
            / img.data.len() as f64;
        assert!(mean > 0.1 && mean < 0.9 && var > 1e-3, "{mean} {var}");
    }
}
