//! Rig geometry: camera models, the virtual reference camera whose pixel grid the tile tasks use,
//! disparity ↔ distance, projection with radial distortion, and per-camera tile centres.
//!
//! Frames and conventions (shared with the scene renderer in `crate::sim::scene`):
//! - The rig frame is right-handed with **x right, y down, z forward** (image-like), metres.
//! - A camera has a position (m) and a small rotation (radians about x, y, z, applied as
//!   `Rz·Ry·Rx`) that maps camera-frame directions into the rig frame.
//! - Pixel coordinates have pixel *centres* at integers; `(0, 0)` is the centre of the top-left
//!   pixel. The principal point is in the same coordinates.
//! - Distortion is radial in normalised coordinates (units of focal length):
//!   `r_d = r_u · (1 + k1·r_u² + k2·r_u⁴ + k3·r_u⁶)`, common to all cameras (the seed's "common
//!   distortion"). A camera may add a smooth residual table: `pixel = distorted + residual(distorted)`.
//! - Disparity (px) = `baseline_m · focal_px / z` with z the depth along the reference camera's
//!   axis. For a left/right pair the left camera sees a point at `x_c + d/2`, the right one at
//!   `x_c − d/2`: disparity is positive for the usual left/right order.
//!
//! The **reference camera** is the view that owns the tile grid: the virtual centre camera (at the
//! cameras' centroid, no rotation, common distortion only; the quad default) or the first
//! camera itself (binocular default, as stereo benchmarks index ground truth by the left view).

use serde::{Deserialize, Serialize};

/// Radial distortion polynomial, common to all cameras of a rig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct RadialDistortion {
    /// k1, k2, k3 of `r_d = r_u (1 + k1 r² + k2 r⁴ + k3 r⁶)`, r in units of focal length.
    pub k: [f64; 3],
}

impl RadialDistortion {
    pub const NONE: RadialDistortion = RadialDistortion { k: [0.0; 3] };

    /// Distorted radius factor `r_d / r_u` for an undistorted squared radius.
    #[inline]
    pub fn factor(&self, r2: f64) -> f64 {
        1.0 + r2 * (self.k[0] + r2 * (self.k[1] + r2 * self.k[2]))
    }

    /// `d factor / d r²`.
    #[inline]
    pub fn factor_slope(&self, r2: f64) -> f64 {
        self.k[0] + r2 * (2.0 * self.k[1] + r2 * 3.0 * self.k[2])
    }

    /// Undistorted normalised point → distorted normalised point.
    #[inline]
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let f = self.factor(x * x + y * y);
        (x * f, y * f)
    }

    /// Distorted normalised point → undistorted (Newton on the radius; exact for the small
    /// distortions of low-distortion lenses, a handful of iterations).
    #[inline]
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        if self.k == [0.0; 3] {
            return (xd, yd);
        }
        let rd = (xd * xd + yd * yd).sqrt();
        if rd < 1e-12 {
            return (xd, yd);
        }
        let [k1, k2, k3] = self.k;
        let mut r = rd;
        for _ in 0..6 {
            let r2 = r * r;
            let f = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) - rd;
            let df = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3));
            let step = f / df;
            r -= step;
            if step.abs() < 1e-14 {
                break;
            }
        }
        let s = r / rd;
        (xd * s, yd * s)
    }
}

/// Per-camera residual correction: a smooth field of pixel offsets sampled on a regular grid
/// (node `(i, j)` at pixel `(i·step, j·step)`), bilinearly interpolated and clamped at the edges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualTable {
    pub step_px: f64,
    pub cols: usize,
    pub rows: usize,
    /// Row-major `(dx, dy)` in pixels, `cols·rows` entries.
    pub offsets: Vec<[f32; 2]>,
}

impl ResidualTable {
    /// Residual offset at a (distorted) pixel position.
    pub fn at(&self, x: f64, y: f64) -> (f64, f64) {
        self.at_with_gradient(x, y).0
    }

    /// [`Self::at`] and its Jacobian `[[∂dx/∂x, ∂dx/∂y], [∂dy/∂x, ∂dy/∂y]]` (zero along an
    /// axis where the position is clamped to the table).
    #[inline]
    pub fn at_with_gradient(&self, x: f64, y: f64) -> ((f64, f64), [[f64; 2]; 2]) {
        if self.cols == 0 || self.rows == 0 || self.offsets.len() < self.cols * self.rows {
            return ((0.0, 0.0), [[0.0; 2]; 2]);
        }
        let (ux, uy) = (x / self.step_px, y / self.step_px);
        let gx = ux.clamp(0.0, (self.cols - 1) as f64);
        let gy = uy.clamp(0.0, (self.rows - 1) as f64);
        // Truncation is the floor here (clamped to ≥ 0) and, unlike `floor`, needs no libm call
        // on targets without SSE4.1.
        let ix = (gx as usize).min(self.cols.saturating_sub(2));
        let iy = (gy as usize).min(self.rows.saturating_sub(2));
        let fx = gx - ix as f64;
        let fy = gy - iy as f64;
        let node = |i: usize, j: usize| {
            let o = self.offsets[j.min(self.rows - 1) * self.cols + i.min(self.cols - 1)];
            (o[0] as f64, o[1] as f64)
        };
        let (a, b, c, d) = (
            node(ix, iy),
            node(ix + 1, iy),
            node(ix, iy + 1),
            node(ix + 1, iy + 1),
        );
        let lerp = |p: f64, q: f64, t: f64| p + (q - p) * t;
        let per_x = if gx == ux { 1.0 / self.step_px } else { 0.0 };
        let per_y = if gy == uy { 1.0 / self.step_px } else { 0.0 };
        (
            (
                lerp(lerp(a.0, b.0, fx), lerp(c.0, d.0, fx), fy),
                lerp(lerp(a.1, b.1, fx), lerp(c.1, d.1, fx), fy),
            ),
            [
                [
                    lerp(b.0 - a.0, d.0 - c.0, fy) * per_x,
                    lerp(c.0 - a.0, d.0 - b.0, fx) * per_y,
                ],
                [
                    lerp(b.1 - a.1, d.1 - c.1, fy) * per_x,
                    lerp(c.1 - a.1, d.1 - b.1, fx) * per_y,
                ],
            ],
        )
    }

    /// A smooth synthetic residual (sum of two low-frequency waves), amplitude in pixels.
    pub fn synthetic(width: u32, height: u32, amplitude_px: f64, seed: u64) -> ResidualTable {
        let step_px = 64.0;
        let cols = (width as f64 / step_px).ceil() as usize + 1;
        let rows = (height as f64 / step_px).ceil() as usize + 1;
        let phase = (seed % 1000) as f64 * 0.37;
        let mut offsets = Vec::with_capacity(cols * rows);
        for j in 0..rows {
            for i in 0..cols {
                let u = i as f64 * step_px / width as f64;
                let v = j as f64 * step_px / height as f64;
                let dx = amplitude_px * (2.1 * u + 1.3 * v + phase).sin();
                let dy = amplitude_px * (1.7 * v - 0.9 * u + 2.0 * phase).cos();
                offsets.push([dx as f32, dy as f32]);
            }
        }
        ResidualTable {
            step_px,
            cols,
            rows,
            offsets,
        }
    }
}

/// One camera of the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Entrance pupil position in the rig frame, metres.
    pub position_m: [f64; 3],
    /// Small rotation (radians about x = tilt, y = heading, z = roll), camera → rig.
    pub rotation_rad: [f64; 3],
    pub focal_mm: f64,
    pub pixel_um: f64,
    pub width: u32,
    pub height: u32,
    /// Principal point, pixels (pixel centres at integers).
    pub principal_point: [f64; 2],
    pub distortion: RadialDistortion,
    pub residual: Option<ResidualTable>,
}

/// A 3×3 rotation matrix (row-major).
pub type Mat3 = [[f64; 3]; 3];

fn rotation_matrix(r: [f64; 3]) -> Mat3 {
    if r == [0.0; 3] {
        // The reference view of a rig (and an aligned camera): no trigonometry per ray.
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (sx, cx) = r[0].sin_cos();
    let (sy, cy) = r[1].sin_cos();
    let (sz, cz) = r[2].sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    mat_mul(&rz, &mat_mul(&ry, &rx))
}

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

#[inline]
fn mat_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

#[inline]
fn mat_t_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

impl CameraModel {
    /// A camera with centred principal point, no rotation, no residual.
    pub fn ideal(focal_mm: f64, pixel_um: f64, width: u32, height: u32) -> CameraModel {
        CameraModel {
            position_m: [0.0; 3],
            rotation_rad: [0.0; 3],
            focal_mm,
            pixel_um,
            width,
            height,
            principal_point: [(width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0],
            distortion: RadialDistortion::NONE,
            residual: None,
        }
    }

    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        self.focal_mm * 1000.0 / self.pixel_um
    }

    /// Camera → rig rotation matrix.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        rotation_matrix(self.rotation_rad)
    }

    /// Camera-frame direction (any length, z > 0 in front) → pixel, or `None` behind the camera.
    pub fn project_camera_dir(&self, v: [f64; 3]) -> Option<[f64; 2]> {
        self.project_camera_dir_with_rate(v, [0.0; 3])
            .map(|(px, _)| px)
    }

    /// [`Self::project_camera_dir`] of `v` and the pixel's rate of change as `v` moves along
    /// `dv` (chain rule through the perspective division, the radial distortion and the residual
    /// table).
    #[inline]
    pub fn project_camera_dir_with_rate(
        &self,
        v: [f64; 3],
        dv: [f64; 3],
    ) -> Option<([f64; 2], [f64; 2])> {
        if v[2] <= 1e-12 {
            return None;
        }
        let inv_z = 1.0 / v[2];
        let (xn, yn) = (v[0] * inv_z, v[1] * inv_z);
        let (dxn, dyn_) = ((dv[0] - xn * dv[2]) * inv_z, (dv[1] - yn * dv[2]) * inv_z);
        let r2 = xn * xn + yn * yn;
        let (k, dk) = (
            self.distortion.factor(r2),
            self.distortion.factor_slope(r2) * 2.0 * (xn * dxn + yn * dyn_),
        );
        let f = self.focal_px();
        let mut px = [
            self.principal_point[0] + f * xn * k,
            self.principal_point[1] + f * yn * k,
        ];
        let mut rate = [f * (dxn * k + xn * dk), f * (dyn_ * k + yn * dk)];
        if let Some(table) = &self.residual {
            let ((dx, dy), j) = table.at_with_gradient(px[0], px[1]);
            px[0] += dx;
            px[1] += dy;
            rate = [
                rate[0] + j[0][0] * rate[0] + j[0][1] * rate[1],
                rate[1] + j[1][0] * rate[0] + j[1][1] * rate[1],
            ];
        }
        Some((px, rate))
    }

    /// Pixel → camera-frame ray direction with z = 1 (inverse of [`Self::project_camera_dir`]).
    pub fn pixel_to_camera_dir(&self, x: f64, y: f64) -> [f64; 3] {
        let (mut qx, mut qy) = (x, y);
        if let Some(table) = &self.residual {
            // pixel = q + residual(q): fixed-point iteration; the field is smooth (gradient
            // ~1e-3), so each iteration gains three digits — two leave < 1e-8 px.
            for _ in 0..2 {
                let (dx, dy) = table.at(qx, qy);
                qx = x - dx;
                qy = y - dy;
            }
        }
        let f = self.focal_px();
        let (xn, yn) = self.distortion.undistort(
            (qx - self.principal_point[0]) / f,
            (qy - self.principal_point[1]) / f,
        );
        [xn, yn, 1.0]
    }

    /// Rig-frame point → pixel.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let rel = [
            p[0] - self.position_m[0],
            p[1] - self.position_m[1],
            p[2] - self.position_m[2],
        ];
        self.project_camera_dir(mat_t_vec(&self.rotation(), rel))
    }

    /// Pixel → rig-frame ray (origin, direction; direction has unit z in the camera frame).
    pub fn pixel_ray(&self, x: f64, y: f64) -> ([f64; 3], [f64; 3]) {
        (
            self.position_m,
            mat_vec(&self.rotation(), self.pixel_to_camera_dir(x, y)),
        )
    }
}

/// Baseline direction of a camera pair, for combining pairs in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PairDirection {
    /// `a` left of `b`: correlated as is.
    Horizontal,
    /// `a` above `b`: transposed into the horizontal frame before combining.
    Vertical,
    /// Diagonal pairs (optional; their baseline is √2 longer).
    Diagonal,
}

/// A pair of cameras to correlate (`a` plays the "left" role).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraPair {
    pub a: usize,
    pub b: usize,
    pub direction: PairDirection,
}

/// Which view owns the tile grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ReferenceView {
    /// The virtual centre camera (centroid of the cameras, no rotation, common distortion only).
    Center,
    /// The first camera (binocular: the left view).
    First,
}

/// A multi-camera rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rig {
    pub cameras: Vec<CameraModel>,
    /// The baseline that defines disparity (`d = baseline · focal_px / z`), metres. For the quad it
    /// is the side of the square (each horizontal or vertical pair).
    pub baseline_m: f64,
    /// Pairs to correlate.
    pub pairs: Vec<CameraPair>,
    /// The camera whose pixel grid the tile tasks use (see [`ReferenceView`]).
    pub reference: CameraModel,
    pub reference_view: ReferenceView,
}

impl Rig {
    /// Elphel-like quad: 2×2 square, 150 mm baseline, 4.5 mm lens, 2.2 µm pixels, 2592×1936,
    /// low radial distortion and small per-camera misalignments (a few tenths of a pixel).
    /// Camera order: 0 top-left, 1 top-right, 2 bottom-left, 3 bottom-right.
    pub fn default_quad() -> Rig {
        let distortion = RadialDistortion {
            k: [-0.012, 0.003, 0.0],
        };
        // Misalignments: sub-milliradian rotations (1 mrad ≈ 2 px at f = 2045 px) and sub-mm
        // position errors; the tile processor knows them (they are "calibrated").
        let rotations = [
            [0.00021, -0.00013, 0.00035],
            [-0.00017, 0.00024, -0.00028],
            [0.00012, 0.00019, 0.00041],
            [-0.00025, -0.00021, -0.00019],
        ];
        let offsets = [
            [0.0003, -0.0002, 0.0001],
            [-0.0002, 0.0001, -0.0003],
            [0.0001, 0.0003, 0.0002],
            [-0.0003, -0.0001, -0.0001],
        ];
        let b = 0.150;
        let corners = [
            [-b / 2.0, -b / 2.0],
            [b / 2.0, -b / 2.0],
            [-b / 2.0, b / 2.0],
            [b / 2.0, b / 2.0],
        ];
        let cameras = (0..4)
            .map(|i| {
                let mut cam = CameraModel::ideal(4.5, 2.2, 2592, 1936);
                cam.position_m = [
                    corners[i][0] + offsets[i][0],
                    corners[i][1] + offsets[i][1],
                    offsets[i][2],
                ];
                cam.rotation_rad = rotations[i];
                cam.distortion = distortion;
                cam.residual = Some(ResidualTable::synthetic(2592, 1936, 0.15, i as u64 + 1));
                cam
            })
            .collect();
        Rig::quad_from(cameras, b)
    }

    /// A quad of four given cameras (order TL, TR, BL, BR) with the given disparity baseline.
    pub fn quad_from(cameras: Vec<CameraModel>, baseline_m: f64) -> Rig {
        let pairs = vec![
            CameraPair {
                a: 0,
                b: 1,
                direction: PairDirection::Horizontal,
            },
            CameraPair {
                a: 2,
                b: 3,
                direction: PairDirection::Horizontal,
            },
            CameraPair {
                a: 0,
                b: 2,
                direction: PairDirection::Vertical,
            },
            CameraPair {
                a: 1,
                b: 3,
                direction: PairDirection::Vertical,
            },
        ];
        let mut rig = Rig {
            reference: cameras[0].clone(),
            cameras,
            baseline_m,
            pairs,
            reference_view: ReferenceView::Center,
        };
        rig.set_reference(ReferenceView::Center);
        rig
    }

    /// An ideal quad (no distortion, no misalignment) from baseline and focal length in pixels.
    pub fn ideal_quad(baseline_m: f64, focal_px: f64, width: u32, height: u32) -> Rig {
        let b = baseline_m;
        let cameras = [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]]
            .iter()
            .map(|s| {
                let mut cam = CameraModel::ideal(focal_px * 0.001, 1.0, width, height);
                cam.position_m = [s[0] * b / 2.0, s[1] * b / 2.0, 0.0];
                cam
            })
            .collect();
        Rig::quad_from(cameras, b)
    }

    /// Ideal binocular rig: two parallel cameras on the x axis (0 left, 1 right), reference = left.
    pub fn binocular(baseline_m: f64, focal_px: f64, width: u32, height: u32) -> Rig {
        let cameras: Vec<CameraModel> = [-0.5, 0.5]
            .iter()
            .map(|s| {
                let mut cam = CameraModel::ideal(focal_px * 0.001, 1.0, width, height);
                cam.position_m = [s * baseline_m, 0.0, 0.0];
                cam
            })
            .collect();
        let mut rig = Rig {
            reference: cameras[0].clone(),
            cameras,
            baseline_m,
            pairs: vec![CameraPair {
                a: 0,
                b: 1,
                direction: PairDirection::Horizontal,
            }],
            reference_view: ReferenceView::First,
        };
        rig.set_reference(ReferenceView::First);
        rig
    }

    /// Chooses the view that owns the tile grid.
    pub fn set_reference(&mut self, view: ReferenceView) {
        self.reference_view = view;
        self.reference = match view {
            ReferenceView::First => self.cameras[0].clone(),
            ReferenceView::Center => {
                let n = self.cameras.len().max(1) as f64;
                let mut centre = self.cameras[0].clone();
                for axis in 0..3 {
                    centre.position_m[axis] =
                        self.cameras.iter().map(|c| c.position_m[axis]).sum::<f64>() / n;
                }
                centre.rotation_rad = [0.0; 3];
                centre.residual = None;
                centre.principal_point = [
                    (centre.width as f64 - 1.0) / 2.0,
                    (centre.height as f64 - 1.0) / 2.0,
                ];
                centre
            }
        };
    }

    /// Focal length of the reference view in pixels.
    pub fn focal_px(&self) -> f64 {
        self.reference.focal_px()
    }

    /// Distance (depth along the reference axis, m) for a disparity (px); infinite at 0.
    pub fn disparity_to_distance(&self, disparity_px: f64) -> f64 {
        self.baseline_m * self.focal_px() / disparity_px
    }

    /// Disparity (px) for a depth (m) along the reference axis.
    pub fn distance_to_disparity(&self, distance_m: f64) -> f64 {
        self.baseline_m * self.focal_px() / distance_m
    }

    /// Pixel of `camera` that sees the scene point on the reference ray through reference pixel
    /// `(x, y)` at `disparity` (0 = infinity).
    pub fn camera_pixel(&self, camera: usize, x: f64, y: f64, disparity: f64) -> Option<[f64; 2]> {
        let cam = self.cameras.get(camera)?;
        let (origin, dir) = self.reference.pixel_ray(x, y);
        self.project_on_ray(cam, &cam.rotation(), origin, dir, disparity)
            .map(|(px, _)| px)
    }

    /// The pixel of `cam` on the reference ray `(origin, dir)` at `disparity`, and its rate per
    /// pixel of disparity.
    #[inline]
    fn project_on_ray(
        &self,
        cam: &CameraModel,
        rot: &Mat3,
        origin: [f64; 3],
        dir: [f64; 3],
        disparity: f64,
    ) -> Option<([f64; 2], [f64; 2])> {
        // The scene point is the homogeneous `dir + (origin − camera)·s`, s = disparity / (B·f)
        // (at d = 0 only the direction is left): linear in the disparity, so its rate is the
        // offset over B·f.
        let per_disparity = 1.0 / (self.baseline_m * self.focal_px());
        let s = disparity * per_disparity;
        let offset = [
            origin[0] - cam.position_m[0],
            origin[1] - cam.position_m[1],
            origin[2] - cam.position_m[2],
        ];
        let v = [
            dir[0] + offset[0] * s,
            dir[1] + offset[1] * s,
            dir[2] + offset[2] * s,
        ];
        let rate = offset.map(|a| a * per_disparity);
        cam.project_camera_dir_with_rate(mat_t_vec(rot, v), mat_t_vec(rot, rate))
    }

    /// Per-camera tile centres for a reference-grid centre and a disparity, plus the derivative
    /// of each centre with respect to disparity (px per px, by the chain rule) — the direction
    /// in which a disparity error moves the tile.
    pub fn tile_centres(&self, x: f64, y: f64, disparity: f64) -> Option<Vec<TileCentre>> {
        self.tile_centres_with(&self.rotations(), x, y, disparity)
    }

    /// The cameras' rotation matrices (camera → rig), for [`Rig::tile_centres_with`].
    pub fn rotations(&self) -> Vec<Mat3> {
        self.cameras.iter().map(CameraModel::rotation).collect()
    }

    /// [`Rig::tile_centres`] with precomputed rotation matrices (the hot path of a backend).
    pub fn tile_centres_with(
        &self,
        rotations: &[Mat3],
        x: f64,
        y: f64,
        disparity: f64,
    ) -> Option<Vec<TileCentre>> {
        let mut out = vec![TileCentre::default(); self.cameras.len()];
        self.tile_centres_into(rotations, x, y, disparity, &mut out)
            .then_some(out)
    }

    /// [`Rig::tile_centres_with`] into a caller's buffer (one entry per camera; no allocation);
    /// false when the point is behind a camera.
    #[inline]
    pub fn tile_centres_into(
        &self,
        rotations: &[Mat3],
        x: f64,
        y: f64,
        disparity: f64,
        out: &mut [TileCentre],
    ) -> bool {
        let (origin, dir) = self.reference.pixel_ray(x, y);
        for ((cam, rot), o) in self.cameras.iter().zip(rotations).zip(out.iter_mut()) {
            let Some((centre, d_centre_d_disparity)) =
                self.project_on_ray(cam, rot, origin, dir, disparity)
            else {
                return false;
            };
            *o = TileCentre {
                centre,
                d_centre_d_disparity,
            };
        }
        true
    }
}

/// Where one camera's tile lands.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TileCentre {
    /// Tile centre in the camera's pixels.
    pub centre: [f64; 2],
    /// ∂centre/∂disparity.
    pub d_centre_d_disparity: [f64; 2],
}

/// Tile grid of a reference view: tile `(tx, ty)` has its 8×8 core at pixels
/// `[8tx, 8tx+8) × [8ty, 8ty+8)` and its 16×16 window centred at `(8tx + 3.5, 8ty + 3.5)`.
pub const TILE_STRIDE: usize = 8;
/// Window size in pixels.
pub const TILE_SIZE: usize = 16;

/// Centre (pixel coordinates) of tile `(tx, ty)` of the reference grid.
pub fn tile_centre(tx: usize, ty: usize) -> [f64; 2] {
    [
        (TILE_STRIDE * tx) as f64 + 3.5,
        (TILE_STRIDE * ty) as f64 + 3.5,
    ]
}

/// Tiles across and down for an image.
pub fn tile_grid(width: u32, height: u32) -> (usize, usize) {
    (width as usize / TILE_STRIDE, height as usize / TILE_STRIDE)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distortion_round_trips() {
        let d = RadialDistortion {
            k: [-0.02, 0.004, -0.0005],
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.6, 0.45), (0.01, 0.7)] {
            let (xd, yd) = d.distort(x, y);
            let (xu, yu) = d.undistort(xd, yd);
            assert!((xu - x).abs() < 1e-12 && (yu - y).abs() < 1e-12, "{x},{y}");
        }
    }

    #[test]
    fn projection_round_trips_with_residual_and_rotation() {
        let rig = Rig::default_quad();
        for cam in &rig.cameras {
            for &(x, y) in &[(100.0, 50.0), (1296.0, 968.0), (2500.0, 1900.0)] {
                let (o, dir) = cam.pixel_ray(x, y);
                let p = [
                    o[0] + dir[0] * 20.0,
                    o[1] + dir[1] * 20.0,
                    o[2] + dir[2] * 20.0,
                ];
                let px = cam.project(p).expect("in front");
                assert!(
                    (px[0] - x).abs() < 1e-6 && (px[1] - y).abs() < 1e-6,
                    "{px:?}"
                );
            }
        }
    }

    #[test]
    fn centre_rate_is_the_derivative_of_the_centre() {
        // Distortion, per-camera rotations and residual tables: the chain rule against a
        // central difference.
        let rig = Rig::default_quad();
        assert!(rig.cameras.iter().all(|c| c.residual.is_some()));
        let h = 1e-3;
        for &(x, y, d) in &[
            (100.0, 50.0, 0.0),
            (1296.0, 968.0, 7.3),
            (2500.0, 1900.0, 29.0),
        ] {
            let c = rig.tile_centres(x, y, d).expect("centres");
            let (lo, hi) = (
                rig.tile_centres(x, y, d - h).expect("centres"),
                rig.tile_centres(x, y, d + h).expect("centres"),
            );
            for cam in 0..4 {
                for axis in 0..2 {
                    let numeric = (hi[cam].centre[axis] - lo[cam].centre[axis]) / (2.0 * h);
                    let analytic = c[cam].d_centre_d_disparity[axis];
                    assert!(
                        (numeric - analytic).abs() < 1e-6,
                        "camera {cam} axis {axis} at ({x}, {y}, {d}): {analytic} vs {numeric}"
                    );
                }
            }
        }
    }

    #[test]
    fn disparity_distance_and_pair_shift() {
        let rig = Rig::ideal_quad(0.15, 2000.0, 1000, 800);
        assert!((rig.disparity_to_distance(30.0) - 10.0).abs() < 1e-12);
        assert!((rig.distance_to_disparity(10.0) - 30.0).abs() < 1e-12);
        let c = rig.tile_centres(400.0, 300.0, 12.0).expect("centres");
        // left/right pair: x_left - x_right = d; top/bottom: y_top - y_bottom = d.
        assert!((c[0].centre[0] - c[1].centre[0] - 12.0).abs() < 1e-9);
        assert!((c[0].centre[1] - c[2].centre[1] - 12.0).abs() < 1e-9);
        assert!((c[0].d_centre_d_disparity[0] - 0.5).abs() < 1e-9);
        let bino = Rig::binocular(0.1, 1000.0, 640, 480);
        let c = bino.tile_centres(200.0, 100.0, 7.5).expect("centres");
        assert!((c[0].centre[0] - 200.0).abs() < 1e-9);
        assert!((c[1].centre[0] - 192.5).abs() < 1e-9);
    }
}
