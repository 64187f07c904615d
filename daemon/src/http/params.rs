//! HTTP equivalents of the control socket's `get`, `set` and `params`:
//!
//! - `GET  /api/v1/ports/{p}/params?names=EXPOS,GAINR&frame=N|+N|-N|now`
//! - `POST /api/v1/ports/{p}/params` with `{"frame": …, "params": {…}, "options": {…}}`
//!   (`Authorization: Bearer <token>` when a token is configured)
//! - `GET  /api/v1/params` (the parameter table)
//! - `GET  /api/v1/record` (`record_status`), `POST /api/v1/record` with a `record_start`,
//!   `record_stop` or `record_status` body (`{"op": "record_start", "ports": [0], ...}`; writes
//!   need the bearer token as parameter writes do)
//! - `GET  /api/v1/sim/captured?port=P&frame=N`: simulation only — what the simulated sensor
//!   actually had in effect for a frame (404 `not_simulated` on the camera).
//! - `GET  /api/v1/sim/light`, `POST /api/v1/sim/light` with `{"frame": N | "+N", "level": …,
//!   "kelvin": …, "flicker_hz": …, "flicker_depth": …}` (token as for writes): simulation only —
//!   the scene's light now, or a change of it from an exact frame on (fields left out keep the
//!   light in effect at that frame; no `frame`: from the next frame).
//!
//! Requests are parsed and executed by `control` (same checks, same error codes); this module
//! only maps them onto HTTP.

use std::sync::Arc;
use std::time::Duration;

use http_body_util::{BodyExt, Limited};
use hyper::body::Incoming;
use hyper::header::{AUTHORIZATION, HeaderValue, WWW_AUTHENTICATE};
use hyper::{Method, Request, StatusCode};
use serde_json::{Map, Value};

use super::{HttpResponse, HttpState, json_response, method_not_allowed};
use crate::api::ops::{self, OpError};
use crate::api::protocol::{
    self, FrameSpec, GetRequest, MAX_LINE_BYTES, MAX_NAMES, code, parse_frame_text,
};
use crate::sim::Simulator;

/// How long a POST body may take to arrive.
const BODY_TIMEOUT: Duration = Duration::from_secs(10);

/// What the parameter routes need beyond the camera status.
#[derive(Default)]
pub struct ParamsApi {
    /// Required as `Authorization: Bearer <token>` on writes, if set.
    pub token: Option<String>,
    /// The simulator, when running on it (for `/api/v1/sim/...`).
    pub sim: Option<Arc<Simulator>>,
    /// The recorder, if recording is on (for `/api/v1/record`).
    pub record: Option<Arc<dyn crate::api::RecordControl>>,
}

/// Whether `path` is one of this module's routes.
pub fn handles(path: &str) -> bool {
    path == "/api/v1/params"
        || path == "/api/v1/record"
        || path.starts_with("/api/v1/sim/")
        || (path.starts_with("/api/v1/ports/") && path.ends_with("/params"))
}

/// The HTTP status of a protocol error code.
pub fn status_for(error: &str) -> StatusCode {
    match error {
        code::UNAUTHORIZED => StatusCode::UNAUTHORIZED,
        code::NO_SUCH_PORT
        | code::NOT_KEPT
        | code::NO_LONGER_AVAILABLE
        | code::NO_SUCH_ROOT
        | code::NO_SUCH_RECORDING => StatusCode::NOT_FOUND,
        code::PATH_NOT_ALLOWED => StatusCode::FORBIDDEN,
        code::EXISTS => StatusCode::CONFLICT,
        code::DISK_FULL => StatusCode::INSUFFICIENT_STORAGE,
        code::RECORDING_OFF | code::TOO_MANY_RECORDINGS | code::READ_ONLY_FILESYSTEM => {
            StatusCode::SERVICE_UNAVAILABLE
        }
        code::IO_ERROR => StatusCode::INTERNAL_SERVER_ERROR,
        code::TOO_LATE | code::TOO_EARLY | code::AE_ACTIVE | code::WB_ACTIVE => {
            StatusCode::CONFLICT
        }
        code::LINE_TOO_LONG => StatusCode::PAYLOAD_TOO_LARGE,
        code::QUEUE_FULL => StatusCode::SERVICE_UNAVAILABLE,
        code::TIMEOUT => StatusCode::REQUEST_TIMEOUT,
        code::HARDWARE | code::PARTIAL | code::SHUTTING_DOWN | code::INTERNAL => {
            StatusCode::INTERNAL_SERVER_ERROR
        }
        _ => StatusCode::BAD_REQUEST,
    }
}

fn error(e: &OpError) -> HttpResponse {
    let mut response = json_response(status_for(e.code), &Value::Object(e.body()));
    if e.code == code::UNAUTHORIZED {
        response
            .headers_mut()
            .insert(WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    response
}

fn reply(result: Result<Value, OpError>) -> HttpResponse {
    match result {
        Ok(value) => json_response(StatusCode::OK, &value),
        Err(e) => error(&e),
    }
}

fn bad(message: impl Into<String>) -> OpError {
    OpError::new(code::BAD_REQUEST, message)
}

/// Percent-decodes a query component (`+` stays `+`: frames are written `+3`).
fn decode(text: &str) -> Result<String, OpError> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = bytes
                .get(i + 1..i + 3)
                .and_then(|h| std::str::from_utf8(h).ok())
                .and_then(|h| u8::from_str_radix(h, 16).ok())
                .ok_or_else(|| bad("bad percent-encoding in the query"))?;
            out.push(hex);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).map_err(|_| bad("the query is not UTF-8"))
}

/// `key=value` pairs of a query, each key at most once and among `known`.
fn query_pairs(query: Option<&str>, known: &[&str]) -> Result<Map<String, Value>, OpError> {
    let mut pairs = Map::new();
    for part in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (key, value) = part.split_once('=').unwrap_or((part, ""));
        let key = decode(key)?;
        if !known.contains(&key.as_str()) {
            return Err(bad(format!(
                "unknown query parameter \"{}\" (known: {})",
                key.escape_debug(),
                known.join(", ")
            )));
        }
        if pairs.contains_key(&key) {
            return Err(bad(format!("query parameter \"{key}\" is given twice")));
        }
        pairs.insert(key, Value::String(decode(value)?));
    }
    Ok(pairs)
}

fn text<'a>(pairs: &'a Map<String, Value>, key: &str) -> Option<&'a str> {
    pairs.get(key).and_then(Value::as_str)
}

fn authorize(api: Option<&ParamsApi>, request: &Request<Incoming>) -> Result<(), OpError> {
    let Some(expected) = api.and_then(|a| a.token.as_deref()) else {
        return Ok(());
    };
    let given = request
        .headers()
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, token) = v.trim().split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
        });
    match given {
        Some(token) if protocol::token_matches(expected, token) => Ok(()),
        Some(_) => Err(OpError::new(code::UNAUTHORIZED, "wrong bearer token")),
        None => Err(OpError::new(
            code::UNAUTHORIZED,
            "parameter writes need \"Authorization: Bearer <token>\"",
        )),
    }
}

fn port_in(path: &str) -> Result<usize, OpError> {
    let text = path
        .strip_prefix("/api/v1/ports/")
        .and_then(|rest| rest.strip_suffix("/params"))
        .unwrap_or("");
    text.parse::<usize>().map_err(|_| {
        bad(format!(
            "port must be a number, got '{}'",
            text.escape_debug()
        ))
    })
}

/// Serves one of this module's routes (see [`handles`]).
pub async fn route(request: Request<Incoming>, state: &HttpState) -> HttpResponse {
    let path = request.uri().path().to_string();
    let query = request.uri().query().map(str::to_string);
    let method = request.method().clone();
    if path == "/api/v1/params" {
        return match method {
            Method::GET => reply(query_pairs(query.as_deref(), &["all"]).and_then(|pairs| {
                let all = match text(&pairs, "all") {
                    None | Some("false") | Some("0") => false,
                    Some("true") | Some("1") | Some("") => true,
                    Some(other) => {
                        return Err(bad(format!("all must be true or false, got '{other}'")));
                    }
                };
                Ok(ops::param_table(all))
            })),
            _ => method_not_allowed(&method, &path),
        };
    }
    if path == "/api/v1/record" {
        let recorder = state.params_api.as_ref().and_then(|a| a.record.clone());
        let status = protocol::Op::RecordStatus { recording: None };
        return match method {
            Method::GET => reply(ops::record(recorder.as_deref(), &status).await),
            Method::POST => {
                let authorized = authorize(state.params_api.as_deref(), &request);
                let body = match read_body(request).await {
                    Ok(body) => body,
                    Err(e) => return error(&e),
                };
                let op = match protocol::parse_record_body(&body) {
                    Ok(op) => op,
                    Err(e) => return error(&OpError::from(e)),
                };
                if let (true, Err(e)) = (op.is_write(), authorized) {
                    return error(&e);
                }
                reply(ops::record(recorder.as_deref(), &op).await)
            }
            _ => method_not_allowed(&method, &path),
        };
    }
    if path.starts_with("/api/v1/sim/") {
        return match method {
            Method::GET if path == "/api/v1/sim/captured" => {
                let ports = state.camera.camera().ports();
                reply(captured(
                    state.params_api.as_deref(),
                    ports,
                    query.as_deref(),
                ))
            }
            Method::GET if path == "/api/v1/sim/light" => {
                reply(sim_of(state.params_api.as_deref()).map(|sim| {
                    let frame = sim.frame(0);
                    serde_json::json!({"frame": frame.get(), "light": sim.light_at(frame)})
                }))
            }
            Method::POST if path == "/api/v1/sim/light" => {
                if let Err(e) = authorize(state.params_api.as_deref(), &request) {
                    return error(&e);
                }
                let body = match read_body(request).await {
                    Ok(body) => body,
                    Err(e) => return error(&e),
                };
                reply(set_light(state.params_api.as_deref(), &body))
            }
            Method::GET => super::error_response(
                StatusCode::NOT_FOUND,
                "not_found",
                format!("no resource at {path}"),
            ),
            _ => method_not_allowed(&method, &path),
        };
    }
    let port = match port_in(&path) {
        Ok(port) => port,
        Err(e) => return error(&e),
    };
    let link = &state.camera;
    match method {
        Method::GET => match get_request(port, query.as_deref()) {
            Ok(get) => reply(ops::get(link, &get).await),
            Err(e) => error(&e),
        },
        Method::POST => {
            if let Err(e) = authorize(state.params_api.as_deref(), &request) {
                return error(&e);
            }
            let body = match read_body(request).await {
                Ok(body) => body,
                Err(e) => return error(&e),
            };
            match protocol::parse_set_body(port, &body) {
                Ok(set) => reply(ops::set(link, &set).await),
                Err(e) => error(&OpError::from(e)),
            }
        }
        _ => method_not_allowed(&method, &path),
    }
}

fn get_request(port: usize, query: Option<&str>) -> Result<GetRequest, OpError> {
    let pairs = query_pairs(query, &["names", "frame"])?;
    let frame = match text(&pairs, "frame") {
        None => FrameSpec::Now,
        Some(f) => parse_frame_text(f)?,
    };
    if frame == FrameSpec::Asap {
        return Err(bad("get: \"asap\" only applies to writes"));
    }
    let names: Vec<String> = text(&pairs, "names")
        .map(|n| {
            n.split(',')
                .map(str::trim)
                .filter(|n| !n.is_empty())
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default();
    if names.len() > MAX_NAMES {
        return Err(bad(format!("names lists at most {MAX_NAMES} parameters")));
    }
    Ok(GetRequest { port, frame, names })
}

async fn read_body(request: Request<Incoming>) -> Result<bytes::Bytes, OpError> {
    let limited = Limited::new(request.into_body(), MAX_LINE_BYTES);
    match tokio::time::timeout(BODY_TIMEOUT, limited.collect()).await {
        Err(_) => Err(OpError::new(
            code::TIMEOUT,
            format!(
                "the body did not arrive within {} s",
                BODY_TIMEOUT.as_secs()
            ),
        )),
        Ok(Err(e)) => {
            if e.downcast_ref::<http_body_util::LengthLimitError>()
                .is_some()
            {
                Err(OpError::new(
                    code::LINE_TOO_LONG,
                    format!("request bodies are at most {MAX_LINE_BYTES} bytes"),
                ))
            } else {
                Err(bad(format!("cannot read the body: {e}")))
            }
        }
        Ok(Ok(collected)) => Ok(collected.to_bytes()),
    }
}

fn sim_of(api: Option<&ParamsApi>) -> Result<&Arc<Simulator>, OpError> {
    api.and_then(|a| a.sim.as_ref()).ok_or_else(|| {
        OpError::new(
            "not_simulated",
            "the simulation routes exist only in simulation",
        )
    })
}

/// A change of the simulated light, from the body of `POST /api/v1/sim/light`.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LightChange {
    frame: Option<Value>,
    level: Option<f64>,
    kelvin: Option<f64>,
    flicker_hz: Option<f64>,
    flicker_depth: Option<f64>,
}

/// `POST /api/v1/sim/light`: the light from an exact frame on (port 0's frame numbers; the
/// simulated ports share one clock).
fn set_light(api: Option<&ParamsApi>, body: &[u8]) -> Result<Value, OpError> {
    let sim = sim_of(api)?;
    let change: LightChange =
        serde_json::from_slice(body).map_err(|e| bad(format!("light: {e}")))?;
    let now = sim.frame(0);
    let frame = match &change.frame {
        None => now + 1,
        Some(Value::Number(n)) => match n.as_u64().and_then(|n| u32::try_from(n).ok()) {
            Some(n) => crate::frameno::FrameNo(n),
            None => return Err(bad(format!("frame must be a frame number, got {n}"))),
        },
        Some(Value::String(text)) => match parse_frame_text(text)? {
            FrameSpec::Absolute(n) => crate::frameno::FrameNo(n),
            FrameSpec::Ahead(n) => now + n,
            _ => return Err(bad("frame must be a frame number or \"+N\"")),
        },
        Some(other) => {
            return Err(bad(format!(
                "frame must be a number or a string, got {other}"
            )));
        }
    };
    if !now.is_before(frame) {
        return Err(OpError::new(
            code::TOO_LATE,
            format!(
                "frame {frame} has started; the light can change from {} on",
                now + 1
            ),
        )
        .with("frame", frame.get())
        .with("earliest", (now + 1).get()));
    }
    let mut light = sim.light_at(frame);
    light.level = change.level.unwrap_or(light.level);
    light.kelvin = change.kelvin.unwrap_or(light.kelvin);
    light.flicker_hz = change.flicker_hz.unwrap_or(light.flicker_hz);
    light.flicker_depth = change.flicker_depth.unwrap_or(light.flicker_depth);
    sim.set_light(Some(frame), light)
        .map_err(|e| OpError::new(code::OUT_OF_RANGE, format!("light: {e}")))?;
    Ok(serde_json::json!({"frame": frame.get(), "light": light}))
}

/// `GET /api/v1/sim/captured?port=P&frame=N`: the simulated sensor's record of a frame.
fn captured(api: Option<&ParamsApi>, ports: usize, query: Option<&str>) -> Result<Value, OpError> {
    let sim = sim_of(api)?;
    let pairs = query_pairs(query, &["port", "frame"])?;
    let port: usize = text(&pairs, "port")
        .ok_or_else(|| bad("missing port"))?
        .parse()
        .map_err(|_| bad("port must be a number"))?;
    let frame = match text(&pairs, "frame").map(parse_frame_text).transpose()? {
        Some(FrameSpec::Absolute(f)) => f,
        _ => return Err(bad("frame must be an absolute frame number")),
    };
    if port >= ports {
        return Err(OpError::new(
            code::NO_SUCH_PORT,
            format!("port {port} does not exist"),
        ));
    }
    let settings = sim
        .captured(port, crate::frameno::FrameNo(frame))
        .ok_or_else(|| {
            OpError::new(
                "not_captured",
                format!("the simulated sensor of port {port} has no record of frame {frame}"),
            )
        })?;
    serde_json::to_value(settings).map_err(|e| OpError::new(code::INTERNAL, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queries_decode_strictly() {
        let pairs = query_pairs(Some("names=EXPOS%2CGAINR&frame=+3"), &["names", "frame"]).unwrap();
        assert_eq!(text(&pairs, "names"), Some("EXPOS,GAINR"));
        assert_eq!(text(&pairs, "frame"), Some("+3"));
        assert!(query_pairs(Some("frame=1&frame=2"), &["frame"]).is_err());
        assert!(query_pairs(Some("nope=1"), &["frame"]).is_err());
        assert!(query_pairs(Some("frame=%zz"), &["frame"]).is_err());
        let get = get_request(1, Some("names=EXPOS,%20GAINR&frame=-2")).unwrap();
        assert_eq!(get.names, ["EXPOS", "GAINR"]);
        assert_eq!(get.frame, FrameSpec::Behind(2));
    }

    #[test]
    fn routes_and_statuses() {
        assert!(handles("/api/v1/ports/0/params"));
        assert!(handles("/api/v1/sim/captured"));
        assert!(!handles("/api/v1/status"));
        assert!(!handles("/ports/0/meta"));
        assert_eq!(status_for(code::TOO_LATE), StatusCode::CONFLICT);
        assert_eq!(status_for(code::UNKNOWN_PARAMETER), StatusCode::BAD_REQUEST);
        assert_eq!(port_in("/api/v1/ports/3/params").unwrap(), 3);
        assert!(port_in("/api/v1/ports/x/params").is_err());
    }
}
