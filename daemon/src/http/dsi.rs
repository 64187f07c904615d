//! DSI routes: `/api/v1/dsi/latest` (binary layers, PFM, TIFF), `/api/v1/dsi/latest.png`,
//! `/api/v1/dsi/stream`, `/api/v1/textures/latest.png`, `/api/v1/dsi/latest/points.ply` and,
//! on the simulator, `/api/v1/sim/truth`. Every DSI, texture and truth reply carries
//! `X-Frame-Number`. docs/dsi.md documents the formats.
//!
//! The handlers only format what `tileproc::live` published; the stream uses a `watch` that
//! holds the newest DSI only, so a slow client skips to the newest (bounded memory), as MJPEG.

use std::sync::Arc;

use bytes::Bytes;
use hyper::header::{
    ACCESS_CONTROL_ALLOW_ORIGIN, CACHE_CONTROL, CONTENT_DISPOSITION, CONTENT_TYPE, HeaderValue,
};
use hyper::{Response, StatusCode};
use serde::Serialize;
use tokio::sync::{mpsc, watch};

use super::images::ChannelBody;
use super::{HttpBody, HttpResponse, error_response, full_body};
use crate::sim::Simulator;
use crate::tileproc::dsi::{Dsi, DsiEntry};
use crate::tileproc::geometry::tile_centre;
use crate::tileproc::live::{DsiFrame, LiveProcessor};

/// Magic of the binary DSI format.
pub const DSI_MAGIC: &[u8; 8] = b"CAMDDSI1";
/// Names of the DSI layers, in the order of the binary format.
pub const DSI_LAYERS: [&str; 7] = [
    "disparity",
    "strength",
    "disparity_h",
    "strength_h",
    "disparity_v",
    "strength_v",
    "target",
];
/// Names of the truth layers.
pub const TRUTH_LAYERS: [&str; 3] = ["disparity", "depth", "textured"];

/// What the DSI routes serve from.
pub struct DsiService {
    pub live: Arc<LiveProcessor>,
    latest: watch::Sender<Option<Arc<DsiFrame>>>,
    /// The simulator (ground truth), if running on it.
    pub sim: Option<Arc<Simulator>>,
}

impl DsiService {
    pub fn new(live: Arc<LiveProcessor>, sim: Option<Arc<Simulator>>) -> Arc<DsiService> {
        let latest = watch::Sender::new(live.latest());
        let service = Arc::new(DsiService { live, latest, sim });
        let tx = service.latest.clone();
        service.live.subscribe(move |d| {
            tx.send_replace(Some(d.clone()));
        });
        service
    }
}

pub fn handles(path: &str) -> bool {
    path.starts_with("/api/v1/dsi/")
        || path.starts_with("/api/v1/textures/")
        || path == "/api/v1/sim/truth"
}

fn query_pairs(query: Option<&str>) -> Vec<(String, String)> {
    query
        .unwrap_or("")
        .split('&')
        .filter(|s| !s.is_empty())
        .map(|kv| match kv.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => (kv.to_string(), String::new()),
        })
        .collect()
}

struct Query {
    frame: Option<u32>,
    format: Option<String>,
    layer: Option<String>,
    min_strength: Option<f32>,
}

fn parse_query(query: Option<&str>, allowed: &[&str]) -> Result<Query, HttpResponse> {
    let mut q = Query {
        frame: None,
        format: None,
        layer: None,
        min_strength: None,
    };
    let bad = |m: String| error_response(StatusCode::BAD_REQUEST, "bad_parameter", m);
    for (k, v) in query_pairs(query) {
        if !allowed.contains(&k.as_str()) {
            return Err(bad(format!(
                "unknown parameter '{k}' (allowed: {})",
                allowed.join(", ")
            )));
        }
        match k.as_str() {
            "frame" => {
                q.frame = Some(
                    v.parse()
                        .map_err(|_| bad(format!("frame '{v}' is not a frame number")))?,
                )
            }
            "format" => q.format = Some(v),
            "layer" => q.layer = Some(v),
            "min_strength" => {
                let s: f32 = v
                    .parse()
                    .ok()
                    .filter(|s: &f32| s.is_finite() && (0.0..=1.0).contains(s))
                    .ok_or_else(|| bad(format!("min_strength '{v}' is not a number in 0..1")))?;
                q.min_strength = Some(s);
            }
            _ => {}
        }
    }
    Ok(q)
}

fn reply(content_type: &'static str, frame: u32, body: Vec<u8>) -> HttpResponse {
    let mut r = Response::new(full_body(body));
    let h = r.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    h.insert(super::X_FRAME_NUMBER, HeaderValue::from(frame));
    r
}

fn with_frame(mut r: HttpResponse, frame: Option<u32>) -> HttpResponse {
    if let Some(f) = frame {
        r.headers_mut()
            .insert(super::X_FRAME_NUMBER, HeaderValue::from(f));
    }
    r
}

/// Routes a GET below the DSI paths.
pub async fn route(service: &DsiService, path: &str, query: Option<&str>) -> HttpResponse {
    let latest = service.live.latest();
    let not_yet = || {
        error_response(
            StatusCode::SERVICE_UNAVAILABLE,
            "no_dsi",
            if service.live.config.enabled {
                "no DSI has been computed yet"
            } else {
                "live tile processing is disabled ([tileproc] enabled = false)"
            },
        )
    };
    let pick = |q: &Query| -> Result<Arc<DsiFrame>, HttpResponse> {
        match q.frame {
            None => latest.clone().ok_or_else(not_yet),
            Some(f) => service.live.frame(f).ok_or_else(|| {
                with_frame(
                    error_response(
                        StatusCode::NOT_FOUND,
                        "unknown_frame",
                        format!("frame {f} has no DSI (kept: {:?})", service.live.frames()),
                    ),
                    Some(f),
                )
            }),
        }
    };
    match path {
        "/api/v1/dsi/latest" => {
            let q = match parse_query(query, &["frame", "format", "layer"]) {
                Ok(q) => q,
                Err(r) => return r,
            };
            let d = match pick(&q) {
                Ok(d) => d,
                Err(r) => return r,
            };
            let layers = dsi_layers(&d.dsi);
            serve_layers(&d, &layers, &DSI_LAYERS, &q, header_of(&d, &DSI_LAYERS))
        }
        "/api/v1/sim/truth" => {
            let Some(sim) = &service.sim else {
                return error_response(
                    StatusCode::NOT_FOUND,
                    "not_simulated",
                    "ground truth exists only on the simulator",
                );
            };
            let q = match parse_query(query, &["frame", "format", "layer"]) {
                Ok(q) => q,
                Err(r) => return r,
            };
            let d = match pick(&q) {
                Ok(d) => d,
                Err(r) => return r,
            };
            let layers = truth_layers(sim, &d);
            serve_layers(&d, &layers, &TRUTH_LAYERS, &q, header_of(&d, &TRUTH_LAYERS))
        }
        "/api/v1/dsi/latest.png" => {
            if let Err(r) = parse_query(query, &[]) {
                return r;
            }
            match latest {
                Some(d) => reply("image/png", d.frame, dsi_png(&d)),
                None => not_yet(),
            }
        }
        "/api/v1/textures/latest.png" => {
            if let Err(r) = parse_query(query, &[]) {
                return r;
            }
            let Some(d) = service.live.latest() else {
                return not_yet();
            };
            match texture_png(&d) {
                Some(png) => reply("image/png", d.frame, png),
                None => with_frame(
                    error_response(
                        StatusCode::NOT_FOUND,
                        "no_texture",
                        "textures are off ([tileproc] textures = false)",
                    ),
                    Some(d.frame),
                ),
            }
        }
        "/api/v1/dsi/latest/points.ply" => {
            let q = match parse_query(query, &["min_strength", "frame"]) {
                Ok(q) => q,
                Err(r) => return r,
            };
            let d = match pick(&q) {
                Ok(d) => d,
                Err(r) => return r,
            };
            let min = q.min_strength.unwrap_or(d.min_strength);
            let mut r = reply("application/octet-stream", d.frame, points_ply(&d, min));
            if let Ok(v) =
                HeaderValue::from_str(&format!("inline; filename=\"dsi_{}.ply\"", d.frame))
            {
                r.headers_mut().insert(CONTENT_DISPOSITION, v);
            }
            r
        }
        "/api/v1/dsi/stream" => {
            let q = match parse_query(query, &["format"]) {
                Ok(q) => q,
                Err(r) => return r,
            };
            let png = match q.format.as_deref() {
                None | Some("png") => true,
                Some("bin") => false,
                Some(other) => {
                    return error_response(
                        StatusCode::BAD_REQUEST,
                        "bad_parameter",
                        format!("format '{other}' (png or bin)"),
                    );
                }
            };
            stream(service, png)
        }
        _ => error_response(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no resource at {path}"),
        ),
    }
}

/// Per-part queue of a stream client: a part in flight and one waiting.
const STREAM_QUEUE: usize = 2;

fn stream(service: &DsiService, png: bool) -> HttpResponse {
    let mut rx = service.latest.subscribe();
    let (tx, body_rx) = mpsc::channel::<Bytes>(STREAM_QUEUE);
    tokio::spawn(async move {
        let mut first = true;
        loop {
            if !first && rx.changed().await.is_err() {
                return;
            }
            first = false;
            let Some(d) = rx.borrow_and_update().clone() else {
                continue;
            };
            let (body, ctype) = if png {
                (dsi_png(&d), "image/png")
            } else {
                (
                    binary(&d, &dsi_layers(&d.dsi), &header_of(&d, &DSI_LAYERS)),
                    "application/x-camd-dsi",
                )
            };
            let head = format!(
                "--camddsi\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nX-Frame-Number: {}\r\n\r\n",
                body.len(),
                d.frame
            );
            // A slow client holds only its own task; the watch keeps just the newest DSI.
            for part in [
                Bytes::from(head),
                Bytes::from(body),
                Bytes::from_static(b"\r\n"),
            ] {
                if tx.send(part).await.is_err() {
                    return;
                }
            }
        }
    });
    let mut response = Response::new(HttpBody::new(ChannelBody(body_rx)));
    let h = response.headers_mut();
    h.insert(
        CONTENT_TYPE,
        HeaderValue::from_static("multipart/x-mixed-replace; boundary=camddsi"),
    );
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    response
}

// ---- layers ----------------------------------------------------------------------------------

fn dsi_layers(dsi: &Dsi) -> Vec<Vec<f32>> {
    let get: [fn(&DsiEntry) -> f32; 7] = [
        |e| e.disparity,
        |e| e.strength,
        |e| e.disparity_h,
        |e| e.strength_h,
        |e| e.disparity_v,
        |e| e.strength_v,
        |e| e.target,
    ];
    get.iter()
        .map(|g| dsi.entries.iter().map(g).collect())
        .collect()
}

/// Ground truth on the DSI's tile grid: disparity at the tile centre (readout pixels), depth
/// (m) and 1 where the tile's window sees one textured surface.
fn truth_layers(sim: &Simulator, d: &DsiFrame) -> Vec<Vec<f32>> {
    let scene = sim.radiance_source();
    let (tx, ty) = (d.dsi.tiles_x, d.dsi.tiles_y);
    let dec = d.window.decimation as f64;
    let mut out: Vec<Vec<f32>> = (0..3).map(|_| Vec::with_capacity(tx * ty)).collect();
    for y in 0..ty {
        for x in 0..tx {
            let [cx, cy] = tile_centre(x, y);
            let [sx, sy] = d.window.to_sensor(cx, cy);
            out[0].push(
                scene
                    .disparity_center(sx, sy)
                    .map_or(f32::NAN, |v| (v / dec) as f32),
            );
            out[1].push(scene.depth_center(sx, sy).map_or(f32::NAN, |v| v as f32));
            let surface = scene.surface_center(sx, sy);
            let one = surface.is_some_and(|(_, textured)| textured)
                && [-7.5, 0.0, 7.5].iter().all(|dy| {
                    [-7.5, 0.0, 7.5].iter().all(|dx| {
                        let [px, py] = d.window.to_sensor(cx + dx, cy + dy);
                        scene.surface_center(px, py) == surface
                    })
                });
            out[2].push(one as u8 as f32);
        }
    }
    out
}

#[derive(Serialize)]
struct Header<'a> {
    frame: u32,
    tiles_x: usize,
    tiles_y: usize,
    tile_stride_px: usize,
    /// Readout window on the sensor (active-area pixels) and its decimation.
    window: crate::tileproc::rawframe::ReadoutWindow,
    rig: RigInfo,
    layers: &'a [&'a str],
    units: Units,
    backend: &'a str,
    plan: &'a str,
    min_strength: f32,
    disparity_range: [f32; 2],
    timings: &'a crate::tileproc::live::Timings,
}

#[derive(Serialize)]
struct RigInfo {
    cameras: usize,
    baseline_m: f64,
    focal_px: f64,
    principal_point: [f64; 2],
}

#[derive(Serialize)]
struct Units {
    disparity: &'static str,
    strength: &'static str,
    depth: &'static str,
}

fn header_of(d: &DsiFrame, layers: &[&str]) -> Vec<u8> {
    let h = Header {
        frame: d.frame,
        tiles_x: d.dsi.tiles_x,
        tiles_y: d.dsi.tiles_y,
        tile_stride_px: 8,
        window: d.window,
        rig: RigInfo {
            cameras: d.rig.cameras.len(),
            baseline_m: d.rig.baseline_m,
            focal_px: d.rig.focal_px(),
            principal_point: d.rig.reference.principal_point,
        },
        layers,
        units: Units {
            disparity: "readout pixels (full-sensor pixels / decimation); NaN = not measured",
            strength: "normalised correlation maximum, 0..1",
            depth: "metres along the reference axis",
        },
        backend: d.backend,
        plan: d.plan,
        min_strength: d.min_strength,
        disparity_range: d.disparity_range,
        timings: &d.timings,
    };
    serde_json::to_vec(&h).unwrap_or_else(|_| b"{}".to_vec())
}

/// `CAMDDSI1`, u32 LE header length, JSON header, zero padding to a multiple of 4, then each
/// layer as tiles_x × tiles_y f32 LE, row-major.
fn binary(_d: &DsiFrame, layers: &[Vec<f32>], header: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 + header.len() + layers.len() * layers[0].len() * 4);
    out.extend_from_slice(DSI_MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    while out.len() % 4 != 0 {
        out.push(0);
    }
    for l in layers {
        for v in l {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

fn serve_layers(
    d: &DsiFrame,
    layers: &[Vec<f32>],
    names: &[&str],
    q: &Query,
    header: Vec<u8>,
) -> HttpResponse {
    let bad = |m: String| {
        with_frame(
            error_response(StatusCode::BAD_REQUEST, "bad_parameter", m),
            Some(d.frame),
        )
    };
    let layer = |name: Option<&str>| -> Result<&Vec<f32>, HttpResponse> {
        let name = name.unwrap_or("disparity");
        names
            .iter()
            .position(|n| *n == name)
            .map(|i| &layers[i])
            .ok_or_else(|| {
                bad(format!(
                    "unknown layer '{name}' (one of {})",
                    names.join(", ")
                ))
            })
    };
    let (w, h) = (d.dsi.tiles_x, d.dsi.tiles_y);
    match q.format.as_deref() {
        None | Some("bin") => {
            if q.layer.is_some() {
                return bad("layer applies to format=pfm|tiff".into());
            }
            reply(
                "application/x-camd-dsi",
                d.frame,
                binary(d, layers, &header),
            )
        }
        Some("pfm") => match layer(q.layer.as_deref()) {
            Ok(l) => reply("image/x-portable-floatmap", d.frame, pfm(w, h, l)),
            Err(r) => r,
        },
        Some("tiff") => match layer(q.layer.as_deref()) {
            Ok(l) => reply("image/tiff", d.frame, tiff(w, h, l)),
            Err(r) => r,
        },
        Some(other) => bad(format!("format '{other}' (bin, pfm or tiff)")),
    }
}

/// Middlebury PFM: `Pf`, scale −1 (little-endian), rows bottom to top.
pub fn pfm(w: usize, h: usize, values: &[f32]) -> Vec<u8> {
    let mut out = format!("Pf\n{w} {h}\n-1\n").into_bytes();
    for y in (0..h).rev() {
        for v in &values[y * w..(y + 1) * w] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// A baseline little-endian TIFF: one strip, one 32-bit IEEE float sample per pixel.
pub fn tiff(w: usize, h: usize, values: &[f32]) -> Vec<u8> {
    let data_len = w * h * 4;
    let entries: [(u16, u16, u32, u32); 10] = [
        (256, 4, 1, w as u32),        // ImageWidth
        (257, 4, 1, h as u32),        // ImageLength
        (258, 3, 1, 32),              // BitsPerSample
        (259, 3, 1, 1),               // Compression: none
        (262, 3, 1, 1),               // Photometric: black is zero
        (273, 4, 1, 8),               // StripOffsets: right after the header
        (277, 3, 1, 1),               // SamplesPerPixel
        (278, 4, 1, h as u32),        // RowsPerStrip
        (279, 4, 1, data_len as u32), // StripByteCounts
        (339, 3, 1, 3),               // SampleFormat: IEEE float
    ];
    let mut out = Vec::with_capacity(8 + data_len + 2 + 12 * entries.len() + 4);
    out.extend_from_slice(b"II*\0");
    let ifd = 8 + data_len as u32;
    out.extend_from_slice(&ifd.to_le_bytes());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, count, value) in entries {
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(&kind.to_le_bytes());
        out.extend_from_slice(&count.to_le_bytes());
        if kind == 3 {
            out.extend_from_slice(&(value as u16).to_le_bytes());
            out.extend_from_slice(&[0, 0]);
        } else {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    out
}

// ---- images ----------------------------------------------------------------------------------

fn encode_png(w: u32, h: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(depth);
        if let Ok(mut writer) = enc.write_header() {
            let _ = writer.write_image_data(data);
        }
    }
    out
}

/// Blue → cyan → green → yellow → red over 0..1.
fn ramp(t: f32) -> [u8; 3] {
    let s = 4.0 * t.clamp(0.0, 1.0);
    let (r, g, b) = match s as u32 {
        0 => (0.0, s, 1.0),
        1 => (0.0, 1.0, 2.0 - s),
        2 => (s - 2.0, 1.0, 0.0),
        _ => (1.0, (4.0 - s).max(0.0), 0.0),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// 3×5 glyphs for the legend: digits, '.', '-', 'p', 'x'.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'p' => [0, 7, 5, 7, 4],
        'x' => [0, 5, 2, 5, 0],
        _ => [0; 5],
    }
}

fn draw_text(img: &mut [u8], w: usize, x0: usize, y0: usize, text: &str, scale: usize) {
    for (i, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if (bits >> (2 - col)) & 1 == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let x = x0 + (i * 4 + col) * scale + dx;
                        let y = y0 + row * scale + dy;
                        let o = 4 * (y * w + x);
                        if x < w && o + 3 < img.len() {
                            img[o..o + 4].copy_from_slice(&[255, 255, 255, 255]);
                        }
                    }
                }
            }
        }
    }
}

/// Colour-mapped disparity (blue = near the range minimum, red = maximum), strength as
/// opacity (transparent = not measured), with a colour bar and its range below.
pub fn dsi_png(d: &DsiFrame) -> Vec<u8> {
    const S: usize = 4;
    let (tx, ty) = (d.dsi.tiles_x, d.dsi.tiles_y);
    let w = (tx * S).max(120);
    let legend = 24;
    let h = ty * S + legend;
    let mut img = vec![0u8; w * h * 4];
    let [lo, hi] = d.disparity_range;
    let span = (hi - lo).max(1e-6);
    for y in 0..ty {
        for x in 0..tx {
            let e = d.dsi.at(x, y);
            if !e.disparity.is_finite() {
                continue;
            }
            let [r, g, b] = ramp((e.disparity - lo) / span);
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
        let [r, g, b] = ramp(x as f32 / (w - 1) as f32);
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
    draw_text(&mut img, w, 1, bar_y + 9, &format!("{lo:.1}px"), 2);
    let right = format!("{hi:.1}px");
    draw_text(
        &mut img,
        w,
        w.saturating_sub(right.len() * 8 + 1),
        bar_y + 9,
        &right,
        2,
    );
    encode_png(
        w as u32,
        h as u32,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &img,
    )
}

/// Linear texture value → 8-bit display value (gamma 1/2.2).
fn display(v: u16) -> u8 {
    ((v as f32 / 65535.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

/// The combined texture as RGBA8 (display gamma on RGB, alpha = camera agreement).
pub fn texture_png(d: &DsiFrame) -> Option<Vec<u8>> {
    let t = d.texture.as_ref()?;
    let mut img = Vec::with_capacity(t.data.len() * 4);
    for p in &t.data {
        img.extend_from_slice(&[
            display(p[0]),
            display(p[1]),
            display(p[2]),
            (p[3] >> 8) as u8,
        ]);
    }
    Some(encode_png(
        t.width as u32,
        t.height as u32,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &img,
    ))
}

/// Point cloud (ASCII PLY) in metres in the rig frame (x right, y down, z forward): one point
/// per tile with strength ≥ `min_strength` and a positive disparity, coloured from the texture
/// (or grey by strength), with its tile, disparity and strength as extra properties.
pub fn points_ply(d: &DsiFrame, min_strength: f32) -> Vec<u8> {
    let mut points = String::new();
    let mut count = 0;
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
            let p = [o[0] + dir[0] * s, o[1] + dir[1] * s, o[2] + dir[2] * s];
            let rgb = match &d.texture {
                Some(t) => {
                    let (px, py) = (
                        (8 * tx + 3).min(t.width - 1),
                        (8 * ty + 3).min(t.height - 1),
                    );
                    let v = t.data[py * t.width + px];
                    [display(v[0]), display(v[1]), display(v[2])]
                }
                None => [(e.strength.clamp(0.0, 1.0) * 255.0) as u8; 3],
            };
            points.push_str(&format!(
                "{:.5} {:.5} {:.5} {} {} {} {tx} {ty} {:.4} {:.4}\n",
                p[0], p[1], p[2], rgb[0], rgb[1], rgb[2], e.disparity, e.strength
            ));
            count += 1;
        }
    }
    let header = format!(
        "ply\nformat ascii 1.0\ncomment camd DSI of frame {}\nelement vertex {count}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         property ushort tile_x\nproperty ushort tile_y\n\
         property float disparity\nproperty float strength\nend_header\n",
        d.frame
    );
    let mut out = header.into_bytes();
    out.extend_from_slice(points.as_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_and_tiff_layouts() {
        let v = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let p = pfm(3, 2, &v);
        assert!(p.starts_with(b"Pf\n3 2\n-1\n"));
        // Bottom row first.
        let body = &p[p.len() - 24..];
        assert_eq!(f32::from_le_bytes(body[0..4].try_into().unwrap()), 4.0);
        let t = tiff(3, 2, &v);
        assert_eq!(&t[..4], b"II*\0");
        let ifd = u32::from_le_bytes(t[4..8].try_into().unwrap()) as usize;
        assert_eq!(ifd, 8 + 24);
        assert_eq!(f32::from_le_bytes(t[8..12].try_into().unwrap()), 1.0);
        let entries = u16::from_le_bytes([t[ifd], t[ifd + 1]]) as usize;
        assert_eq!(t.len(), ifd + 2 + 12 * entries + 4);
    }

    #[test]
    fn queries_are_checked() {
        assert!(parse_query(Some("frame=12&format=pfm"), &["frame", "format"]).is_ok());
        for bad in ["frame=-1", "frame=x", "other=1", "min_strength=nan"] {
            assert!(
                parse_query(Some(bad), &["frame", "min_strength"]).is_err(),
                "{bad}"
            );
        }
    }
}
