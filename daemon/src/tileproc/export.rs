//! What a live DSI ([`DsiFrame`]) looks like as files (encoded by [`crate::formats`]): the
//! colour-mapped DSI with its legend, the texture for display, and the point cloud in the rig
//! frame. `http::dsi` serves them; docs/dsi.md describes them.

use super::fpga::Texture16;
use super::geometry::tile_centre;
use super::live::DsiFrame;
use crate::formats::png::{self, Pixels, PngError};
use crate::formats::{colour, font, ply};

/// Pixels per tile in the DSI picture.
const TILE_PX: usize = 4;
/// Rows below the tiles: a gap, the colour bar and the range's text.
const LEGEND_ROWS: usize = 24;
/// The narrowest picture (room for the legend's text).
const MIN_WIDTH: usize = 120;

/// Colour-mapped disparity (blue = near the range minimum, red = maximum), strength as
/// opacity (transparent = not measured), with a colour bar and its range below, as RGBA PNG.
pub fn dsi_png(d: &DsiFrame) -> Result<Vec<u8>, PngError> {
    const S: usize = TILE_PX;
    let (tx, ty) = (d.dsi.tiles_x, d.dsi.tiles_y);
    let w = (tx * S).max(MIN_WIDTH);
    let h = ty * S + LEGEND_ROWS;
    let mut img = vec![0u8; w * h * 4];
    let [lo, hi] = d.disparity_range;
    let span = (hi - lo).max(1e-6);
    for y in 0..ty {
        for x in 0..tx {
            let e = d.dsi.at(x, y);
            if !e.disparity.is_finite() {
                continue;
            }
            let [r, g, b] = colour::ramp_rgb8((e.disparity - lo) / span);
            let a = (e.strength.clamp(0.0, 1.0) * 255.0) as u8;
            for dy in 0..S {
                for dx in 0..S {
                    let o = 4 * ((y * S + dy) * w + x * S + dx);
                    img[o..o + 4].copy_from_slice(&[r, g, b, a]);
                }
            }
        }
    }
    let bar_y = ty * S + 2;
    for x in 0..w {
        let [r, g, b] = colour::ramp_rgb8(x as f32 / (w - 1) as f32);
        for y in bar_y..bar_y + 8 {
            let o = 4 * (y * w + x);
            img[o..o + 4].copy_from_slice(&[r, g, b, 255]);
        }
    }
    for y in bar_y + 8..h {
        for x in 0..w {
            img[4 * (y * w + x) + 3] = 255;
        }
    }
    font::draw_text(&mut img, w, 1, bar_y + 9, &format!("{lo:.1}px"), 2);
    let right = format!("{hi:.1}px");
    let right_x = w.saturating_sub(font::text_width(&right, 2) + 1);
    font::draw_text(&mut img, w, right_x, bar_y + 9, &right, 2);
    png::encode(w as u32, h as u32, Pixels::Rgba8, &img)
}

/// Linear texture value → 8-bit display value (gamma 1/2.2).
fn display(v: u16) -> u8 {
    ((v as f32 / 65535.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

/// The combined texture as RGBA PNG (display gamma on RGB, alpha = camera agreement).
pub fn texture_png(t: &Texture16) -> Result<Vec<u8>, PngError> {
    let mut img = Vec::with_capacity(t.data.len() * 4);
    for p in &t.data {
        img.extend_from_slice(&[
            display(p[0]),
            display(p[1]),
            display(p[2]),
            (p[3] >> 8) as u8,
        ]);
    }
    png::encode(t.width as u32, t.height as u32, Pixels::Rgba8, &img)
}

/// The point cloud in metres in the rig frame (x right, y down, z forward): one point per tile
/// with strength ≥ `min_strength` and a positive disparity, coloured from the texture (or grey
/// by strength), with its tile, disparity and strength.
pub fn points(d: &DsiFrame, min_strength: f32) -> Vec<ply::Vertex> {
    let mut points = Vec::new();
    for ty in 0..d.dsi.tiles_y {
        for tx in 0..d.dsi.tiles_x {
            let e = d.dsi.at(tx, ty);
            if !(e.disparity.is_finite() && e.disparity > 0.01 && e.strength >= min_strength) {
                continue;
            }
            let [cx, cy] = tile_centre(tx, ty);
            let (o, dir) = d.rig.reference.pixel_ray(cx, cy);
            let z = d.rig.disparity_to_distance(e.disparity as f64);
            let s = z / dir[2];
            // The texture pixel nearest the tile centre.
            let texel = d.texture.as_ref().and_then(|t| {
                let px = (8 * tx + 3).min(t.width.checked_sub(1)?);
                let py = (8 * ty + 3).min(t.height.checked_sub(1)?);
                t.data.get(py * t.width + px)
            });
            let colour = match texel {
                Some(v) => [display(v[0]), display(v[1]), display(v[2])],
                None => [(e.strength.clamp(0.0, 1.0) * 255.0) as u8; 3],
            };
            points.push(ply::Vertex {
                position: [o[0] + dir[0] * s, o[1] + dir[1] * s, o[2] + dir[2] * s],
                colour,
                tile: [tx, ty],
                disparity: e.disparity,
                strength: e.strength,
            });
        }
    }
    points
}

/// [`points`] as an ASCII PLY file.
pub fn points_ply(d: &DsiFrame, min_strength: f32) -> Vec<u8> {
    ply::encode(
        &format!("camd DSI of frame {}", d.frame),
        &points(d, min_strength),
    )
}
