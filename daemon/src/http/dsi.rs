//! DSI routes: `/api/v1/dsi/latest` (binary layers, PFM, TIFF), `/api/v1/dsi/latest.png`,
//! `/api/v1/dsi/stream`, `/api/v1/textures/latest.png`, `/api/v1/dsi/latest/points.ply` and,
//! on the simulator, `/api/v1/sim/truth`. Every DSI, texture and truth reply carries
//! `X-Frame-Number`. docs/dsi.md documents the formats.
//!
//! The handlers only pick what `tileproc::live` published and reply with it: the pictures and
//! the point cloud come from `tileproc::export`, the encodings from `formats`. The stream uses
//! a `watch` that holds the newest DSI only, so a slow client skips to the newest (bounded
//! memory), as MJPEG.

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
use crate::formats::{FloatImage, layers, pfm, tiff};
use crate::sim::Simulator;
use crate::sim::imaging::{TRUTH_LAYERS, tile_truth};
use crate::tileproc::dsi::LAYER_NAMES;
use crate::tileproc::export;
use crate::tileproc::live::{DsiFrame, LiveProcessor};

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

/// A 500 for an encoder that refused what it was given (a bug, never the client's input).
fn encode_failed(frame: u32, e: impl std::fmt::Display) -> HttpResponse {
    with_frame(
        error_response(
            StatusCode::INTERNAL_SERVER_ERROR,
            "encode_failed",
            e.to_string(),
        ),
        Some(frame),
    )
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
    // The query (of the allowed parameters) and the DSI it names: `frame`, or the newest.
    let chosen = |allowed: &[&str]| -> Result<(Query, Arc<DsiFrame>), HttpResponse> {
        let q = parse_query(query, allowed)?;
        let d = match q.frame {
            None => latest.clone().ok_or_else(not_yet)?,
            Some(f) => service.live.frame(f).ok_or_else(|| {
                with_frame(
                    error_response(
                        StatusCode::NOT_FOUND,
                        "unknown_frame",
                        format!("frame {f} has no DSI (kept: {:?})", service.live.frames()),
                    ),
                    Some(f),
                )
            })?,
        };
        Ok((q, d))
    };
    let result = match path {
        "/api/v1/dsi/latest" => chosen(&["frame", "format", "layer"])
            .map(|(q, d)| serve_layers(&d, &d.dsi.layers(), &LAYER_NAMES, &q)),
        "/api/v1/sim/truth" => match &service.sim {
            None => Err(error_response(
                StatusCode::NOT_FOUND,
                "not_simulated",
                "ground truth exists only on the simulator",
            )),
            Some(sim) => chosen(&["frame", "format", "layer"]).map(|(q, d)| {
                let source = sim.radiance_source();
                let truth = tile_truth(&*source, &d.window, d.dsi.tiles_x, d.dsi.tiles_y);
                serve_layers(&d, &truth, &TRUTH_LAYERS, &q)
            }),
        },
        "/api/v1/dsi/latest.png" => parse_query(query, &[]).map(|_| match latest {
            Some(d) => match export::dsi_png(&d) {
                Ok(png) => reply("image/png", d.frame, png),
                Err(e) => encode_failed(d.frame, e),
            },
            None => not_yet(),
        }),
        "/api/v1/textures/latest.png" => parse_query(query, &[]).map(|_| {
            let Some(d) = service.live.latest() else {
                return not_yet();
            };
            match d.texture.as_ref().map(export::texture_png) {
                Some(Ok(png)) => reply("image/png", d.frame, png),
                Some(Err(e)) => encode_failed(d.frame, e),
                None => with_frame(
                    error_response(
                        StatusCode::NOT_FOUND,
                        "no_texture",
                        "textures are off ([tileproc] textures = false)",
                    ),
                    Some(d.frame),
                ),
            }
        }),
        "/api/v1/dsi/latest/points.ply" => chosen(&["min_strength", "frame"]).map(|(q, d)| {
            let min = q.min_strength.unwrap_or(d.min_strength);
            let mut r = reply(
                "application/octet-stream",
                d.frame,
                export::points_ply(&d, min),
            );
            if let Ok(v) =
                HeaderValue::from_str(&format!("inline; filename=\"dsi_{}.ply\"", d.frame))
            {
                r.headers_mut().insert(CONTENT_DISPOSITION, v);
            }
            r
        }),
        "/api/v1/dsi/stream" => {
            parse_query(query, &["format"]).map(|q| match q.format.as_deref() {
                None | Some("png") => stream(service, true),
                Some("bin") => stream(service, false),
                Some(other) => error_response(
                    StatusCode::BAD_REQUEST,
                    "bad_parameter",
                    format!("format '{other}' (png or bin)"),
                ),
            })
        }
        _ => Err(error_response(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no resource at {path}"),
        )),
    };
    result.unwrap_or_else(|response| response)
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
                match export::dsi_png(&d) {
                    Ok(png) => (png, "image/png"),
                    Err(e) => {
                        // Not this client's doing: it waits for the next DSI.
                        tracing::warn!(frame = d.frame, error = %e, "DSI picture not encoded");
                        continue;
                    }
                }
            } else {
                (
                    binary(&d, &d.dsi.layers(), &LAYER_NAMES),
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

/// The JSON header of the binary format: what the layers are and where they come from.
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

/// The binary format ([`layers`]) of `layers` named `names`.
fn binary(d: &DsiFrame, layers: &[Vec<f32>], names: &[&str]) -> Vec<u8> {
    layers::encode(&header_of(d, names), layers)
}

/// One reply of named layers: all in the binary format, or one as PFM or TIFF.
fn serve_layers(d: &DsiFrame, layers: &[Vec<f32>], names: &[&str], q: &Query) -> HttpResponse {
    let bad = |m: String| {
        with_frame(
            error_response(StatusCode::BAD_REQUEST, "bad_parameter", m),
            Some(d.frame),
        )
    };
    let layer = |name: Option<&str>| -> Result<FloatImage<'_>, HttpResponse> {
        let name = name.unwrap_or("disparity");
        let values = names
            .iter()
            .position(|n| *n == name)
            .and_then(|i| layers.get(i))
            .ok_or_else(|| {
                bad(format!(
                    "unknown layer '{name}' (one of {})",
                    names.join(", ")
                ))
            })?;
        FloatImage::new(d.dsi.tiles_x, d.dsi.tiles_y, values).map_err(|e| encode_failed(d.frame, e))
    };
    let (content_type, body) = match q.format.as_deref() {
        None | Some("bin") => {
            if q.layer.is_some() {
                return bad("layer applies to format=pfm|tiff".into());
            }
            ("application/x-camd-dsi", binary(d, layers, names))
        }
        Some("pfm") => match layer(q.layer.as_deref()) {
            Ok(image) => ("image/x-portable-floatmap", pfm::encode(&image)),
            Err(r) => return r,
        },
        Some("tiff") => match layer(q.layer.as_deref()) {
            Ok(image) => ("image/tiff", tiff::encode(&image)),
            Err(r) => return r,
        },
        Some(other) => return bad(format!("format '{other}' (bin, pfm or tiff)")),
    };
    reply(content_type, d.frame, body)
}

#[cfg(test)]
mod tests {
    use super::*;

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
