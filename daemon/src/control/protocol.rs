//! The control protocol's wire format: one JSON object per line in, typed [`Request`]s out.
//!
//! [`parse_request`] is a pure function of the line's bytes (no I/O, no camera state): it is
//! what the fuzz target drives. It checks syntax and shape only — parameter names are
//! resolved, ports and frames checked against the camera by [`super::ops`].
//!
//! Strictness is deliberate, because a script's typo must not silently do something else:
//! unknown fields are rejected, every JSON object (at any depth) must have distinct keys
//! (`serde_json` would keep the last of a repeated key), numbers must be integers of the right
//! range, and lists are bounded.

use std::collections::BTreeSet;
use std::fmt;

use serde::Serialize;
use serde::de::{self, Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};

use crate::framepars::MAX_WRITES;

/// Longest request line, newline excluded.
pub const MAX_LINE_BYTES: usize = 64 * 1024;
/// Longest string id.
pub const MAX_ID_CHARS: usize = 128;
/// Most parameter names one `get` or `subscribe` may list.
pub const MAX_NAMES: usize = 256;
/// Highest port number accepted by the parser (the camera decides which exist).
pub const MAX_PORT: u64 = 255;
/// Longest `wait` timeout (a day).
pub const MAX_TIMEOUT_MS: u64 = 86_400_000;
/// Longest parameter name (characters).
const MAX_NAME_CHARS: usize = 64;
/// Longest token (bytes; configured tokens are at most 256).
const MAX_TOKEN_CHARS: usize = 512;

/// Stable error codes of the protocol (the `error` field of an error response).
pub mod code {
    pub const INVALID_JSON: &str = "invalid_json";
    pub const LINE_TOO_LONG: &str = "line_too_long";
    pub const BAD_REQUEST: &str = "bad_request";
    pub const UNKNOWN_OP: &str = "unknown_op";
    pub const UNAUTHORIZED: &str = "unauthorized";
    pub const UNKNOWN_PARAMETER: &str = "unknown_parameter";
    pub const READ_ONLY: &str = "read_only";
    pub const OUT_OF_RANGE: &str = "out_of_range";
    pub const TOO_LATE: &str = "too_late";
    pub const TOO_EARLY: &str = "too_early";
    pub const NO_SUCH_PORT: &str = "no_such_port";
    pub const NOT_KEPT: &str = "not_kept";
    pub const NO_LONGER_AVAILABLE: &str = "no_longer_available";
    pub const QUEUE_FULL: &str = "queue_full";
    pub const PARTIAL: &str = "partial";
    pub const TOO_MANY_WAITS: &str = "too_many_waits";
    pub const TOO_MANY_CLIENTS: &str = "too_many_clients";
    pub const TIMEOUT: &str = "timeout";
    pub const SHUTTING_DOWN: &str = "shutting_down";
    pub const HARDWARE: &str = "hardware";
    pub const INTERNAL: &str = "internal";
}

/// A request's `id`, echoed in its response: an integer or a short string.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct RequestId(pub Value);

impl RequestId {
    /// The id of responses to lines that had none (or an unusable one).
    pub fn none() -> Self {
        RequestId(Value::Null)
    }
}

/// Which frame a request is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSpec {
    /// An absolute frame number.
    Absolute(u32),
    /// `"+N"`: N frames after the current one.
    Ahead(u32),
    /// `"-N"`: N frames before the current one (`get` only).
    Behind(u32),
    /// `"now"`: the current frame.
    Now,
    /// `"asap"`: the earliest frame the transaction can still reach (`set` only).
    Asap,
}

/// One parameter value of a `set`: the value, optionally into a bit field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamValue {
    pub value: u32,
    /// `(start, width)`: only these bits change.
    pub bits: Option<(u8, u8)>,
}

/// `set`: one transaction, applied to every listed port on its frame, or to none.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetRequest {
    /// Distinct, ascending.
    pub ports: Vec<usize>,
    pub frame: FrameSpec,
    /// In request order; names as given (resolved later).
    pub params: Vec<(String, ParamValue)>,
    pub force_new: bool,
    pub just_this_frame: bool,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GetRequest {
    pub port: usize,
    pub frame: FrameSpec,
    /// Empty: every parameter kept for past frames.
    pub names: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WaitRequest {
    pub port: usize,
    pub frame: FrameSpec,
    pub timeout_ms: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubscribeRequest {
    /// Empty: every port.
    pub ports: Vec<usize>,
    pub frames: bool,
    pub images: bool,
    /// Parameters reported in frame events; empty: every parameter kept for past frames.
    pub names: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Op {
    Set(SetRequest),
    Get(GetRequest),
    Wait(WaitRequest),
    Subscribe(SubscribeRequest),
    Unsubscribe,
    Status,
    /// The parameter table; `all` includes the 255 further sensor-register shadows.
    Params {
        all: bool,
    },
}

impl Op {
    pub fn name(&self) -> &'static str {
        match self {
            Op::Set(_) => "set",
            Op::Get(_) => "get",
            Op::Wait(_) => "wait",
            Op::Subscribe(_) => "subscribe",
            Op::Unsubscribe => "unsubscribe",
            Op::Status => "status",
            Op::Params { .. } => "params",
        }
    }
}

pub const OPS: [&str; 7] = [
    "set",
    "get",
    "wait",
    "subscribe",
    "unsubscribe",
    "status",
    "params",
];

#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub id: RequestId,
    /// The shared secret, if the client sent one (required over TCP).
    pub token: Option<String>,
    pub op: Op,
}

/// Why a line is not a valid request; carries the request's id when it could be read.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolError {
    pub id: RequestId,
    pub code: &'static str,
    pub message: String,
}

impl fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.code, self.message)
    }
}

impl std::error::Error for ProtocolError {}

fn bad(message: impl Into<String>) -> ProtocolError {
    ProtocolError {
        id: RequestId::none(),
        code: code::BAD_REQUEST,
        message: message.into(),
    }
}

/// A JSON value whose objects have distinct keys at every depth.
struct StrictValue(Value);

impl<'de> Deserialize<'de> for StrictValue {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(StrictVisitor).map(StrictValue)
    }
}

struct StrictVisitor;

impl<'de> Visitor<'de> for StrictVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        // JSON text cannot spell NaN or infinity; refuse them should a number overflow to one.
        serde_json::Number::from_f64(v)
            .map(Value::Number)
            .ok_or_else(|| E::custom("numbers must be finite"))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut items = Vec::new();
        while let Some(StrictValue(item)) = seq.next_element()? {
            items.push(item);
        }
        Ok(Value::Array(items))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut object = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            let StrictValue(value) = map.next_value()?;
            if object.contains_key(&key) {
                return Err(de::Error::custom(format_args!(
                    "duplicate key \"{}\"",
                    key.escape_debug()
                )));
            }
            object.insert(key, value);
        }
        Ok(Value::Object(object))
    }
}

/// The fields of one JSON object, taken one by one; whatever is left is unknown.
struct Fields {
    what: &'static str,
    map: Map<String, Value>,
}

impl Fields {
    fn new(what: &'static str, value: Value) -> Result<Self, ProtocolError> {
        match value {
            Value::Object(map) => Ok(Fields { what, map }),
            other => Err(bad(format!(
                "{what} must be a JSON object, got {}",
                kind(&other)
            ))),
        }
    }

    fn take(&mut self, key: &str) -> Option<Value> {
        self.map.remove(key)
    }

    /// Errors on any field not taken.
    fn finish(self, known: &[&str]) -> Result<(), ProtocolError> {
        match self.map.keys().next() {
            None => Ok(()),
            Some(key) => Err(bad(format!(
                "unknown field \"{}\" in {} (known: {})",
                truncate(key, MAX_NAME_CHARS).escape_debug(),
                self.what,
                known.join(", ")
            ))),
        }
    }
}

fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn truncate(text: &str, max_chars: usize) -> &str {
    match text.char_indices().nth(max_chars) {
        Some((end, _)) => &text[..end],
        None => text,
    }
}

/// A non-negative integer no larger than `max`.
fn unsigned(value: &Value, what: &str, max: u64) -> Result<u64, ProtocolError> {
    let range = || format!("{what} must be an integer 0..={max}");
    match value {
        Value::Number(n) => match n.as_u64() {
            Some(v) if v <= max => Ok(v),
            Some(v) => Err(bad(format!("{}, got {v}", range()))),
            None => Err(bad(format!("{}, got {n}", range()))),
        },
        other => Err(bad(format!("{}, got {}", range(), kind(other)))),
    }
}

fn boolean(value: &Value, what: &str) -> Result<bool, ProtocolError> {
    value
        .as_bool()
        .ok_or_else(|| bad(format!("{what} must be true or false, got {}", kind(value))))
}

fn port(value: &Value) -> Result<usize, ProtocolError> {
    unsigned(value, "port", MAX_PORT).map(|p| p as usize)
}

/// `ports`: a non-empty list of distinct port numbers, returned ascending.
fn port_list(value: &Value) -> Result<Vec<usize>, ProtocolError> {
    let Value::Array(items) = value else {
        return Err(bad(format!(
            "ports must be an array of port numbers, got {}",
            kind(value)
        )));
    };
    if items.is_empty() || items.len() > MAX_PORT as usize + 1 {
        return Err(bad("ports must list at least one port"));
    }
    let mut ports = BTreeSet::new();
    for item in items {
        let p = port(item)?;
        if !ports.insert(p) {
            return Err(bad(format!("port {p} is listed twice")));
        }
    }
    Ok(ports.into_iter().collect())
}

/// A frame: an absolute number, `"+N"`, `"-N"`, `"now"` or `"asap"`.
pub fn frame_spec(value: &Value) -> Result<FrameSpec, ProtocolError> {
    match value {
        Value::Number(_) => {
            unsigned(value, "frame", u32::MAX as u64).map(|f| FrameSpec::Absolute(f as u32))
        }
        Value::String(text) => parse_frame_text(text),
        other => Err(bad(format!(
            "frame must be a frame number, \"+N\", \"-N\", \"now\" or \"asap\", got {}",
            kind(other)
        ))),
    }
}

/// The text forms of a frame (also used for HTTP query strings and the command line):
/// `"1234"`, `"+3"`, `"-2"`, `"now"`, `"asap"`.
pub fn parse_frame_text(text: &str) -> Result<FrameSpec, ProtocolError> {
    let digits = |s: &str, what: &str| -> Result<u32, ProtocolError> {
        if s.is_empty() || s.len() > 10 || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad(format!(
                "frame \"{}\": {what} must be followed by decimal digits",
                truncate(text, 24).escape_debug()
            )));
        }
        s.parse::<u32>().map_err(|_| {
            bad(format!(
                "frame \"{}\" does not fit in 32 bits",
                truncate(text, 24).escape_debug()
            ))
        })
    };
    match text {
        "now" => Ok(FrameSpec::Now),
        "asap" => Ok(FrameSpec::Asap),
        _ => {
            if let Some(rest) = text.strip_prefix('+') {
                digits(rest, "'+'").map(FrameSpec::Ahead)
            } else if let Some(rest) = text.strip_prefix('-') {
                digits(rest, "'-'").map(FrameSpec::Behind)
            } else if !text.is_empty() && text.bytes().all(|b| b.is_ascii_digit()) {
                digits(text, "a frame").map(FrameSpec::Absolute)
            } else {
                Err(bad(format!(
                    "frame \"{}\" is not a frame number, \"+N\", \"-N\", \"now\" or \"asap\"",
                    truncate(text, 24).escape_debug()
                )))
            }
        }
    }
}

fn name(value: &Value, what: &str) -> Result<String, ProtocolError> {
    match value {
        Value::String(s) if !s.is_empty() && s.chars().count() <= MAX_NAME_CHARS => Ok(s.clone()),
        Value::String(_) => Err(bad(format!(
            "{what} must be 1..={MAX_NAME_CHARS} characters"
        ))),
        other => Err(bad(format!("{what} must be a string, got {}", kind(other)))),
    }
}

fn name_list(value: &Value) -> Result<Vec<String>, ProtocolError> {
    let Value::Array(items) = value else {
        return Err(bad(format!(
            "names must be an array of parameter names, got {}",
            kind(value)
        )));
    };
    if items.len() > MAX_NAMES {
        return Err(bad(format!(
            "names lists at most {MAX_NAMES} parameters, got {}",
            items.len()
        )));
    }
    items
        .iter()
        .map(|item| name(item, "a parameter name"))
        .collect()
}

fn param_value(key: &str, value: &Value) -> Result<ParamValue, ProtocolError> {
    let what = format!("value of {}", truncate(key, MAX_NAME_CHARS).escape_debug());
    match value {
        Value::Object(_) => {
            let mut fields = Fields::new("a parameter value", value.clone())?;
            let v = fields
                .take("value")
                .ok_or_else(|| bad(format!("{what}: missing \"value\"")))?;
            let v = unsigned(&v, &what, u32::MAX as u64)? as u32;
            let start = fields.take("start");
            let width = fields.take("width");
            fields.finish(&["value", "start", "width"])?;
            let bits = match (start, width) {
                (None, None) => None,
                (Some(start), Some(width)) => Some((
                    unsigned(&start, "start", 31)? as u8,
                    unsigned(&width, "width", 32)? as u8,
                )),
                _ => {
                    return Err(bad(format!(
                        "{what}: a bit field needs both \"start\" and \"width\""
                    )));
                }
            };
            Ok(ParamValue { value: v, bits })
        }
        _ => Ok(ParamValue {
            value: unsigned(value, &what, u32::MAX as u64)? as u32,
            bits: None,
        }),
    }
}

fn params_object(value: &Value) -> Result<Vec<(String, ParamValue)>, ProtocolError> {
    let Value::Object(map) = value else {
        return Err(bad(format!(
            "params must be an object of parameter names and values, got {}",
            kind(value)
        )));
    };
    if map.is_empty() {
        return Err(bad("params must name at least one parameter"));
    }
    if map.len() > MAX_WRITES {
        return Err(bad(format!(
            "a transaction carries at most {MAX_WRITES} parameters, got {}",
            map.len()
        )));
    }
    map.iter()
        .map(|(key, v)| {
            let key = name(&Value::String(key.clone()), "a parameter name")?;
            let value = param_value(&key, v)?;
            Ok((key, value))
        })
        .collect()
}

fn options(value: &Value) -> Result<(bool, bool), ProtocolError> {
    let mut fields = Fields::new("options", value.clone())?;
    let force_new = fields
        .take("force_new")
        .map(|v| boolean(&v, "force_new"))
        .transpose()?
        .unwrap_or(false);
    let just_this = fields
        .take("just_this_frame")
        .map(|v| boolean(&v, "just_this_frame"))
        .transpose()?
        .unwrap_or(false);
    fields.finish(&["force_new", "just_this_frame"])?;
    Ok((force_new, just_this))
}

/// The body of a `set` (shared with `POST /api/v1/ports/{p}/params`): `frame`, `params`,
/// `options`; the ports come from `port`/`ports` (socket) or the URL (HTTP).
fn set_fields(fields: &mut Fields, ports: Vec<usize>) -> Result<SetRequest, ProtocolError> {
    let frame = match fields.take("frame") {
        Some(v) => frame_spec(&v)?,
        None => FrameSpec::Asap,
    };
    if matches!(frame, FrameSpec::Behind(_) | FrameSpec::Now) {
        return Err(bad(
            "set: frame must be a frame number, \"+N\" or \"asap\" (past and current frames cannot change)",
        ));
    }
    let params = fields
        .take("params")
        .ok_or_else(|| bad("set needs \"params\""))
        .and_then(|v| params_object(&v))?;
    let (force_new, just_this_frame) = match fields.take("options") {
        Some(v) => options(&v)?,
        None => (false, false),
    };
    Ok(SetRequest {
        ports,
        frame,
        params,
        force_new,
        just_this_frame,
    })
}

/// Either `port` or `ports` (exactly one).
fn ports_field(fields: &mut Fields, required: bool) -> Result<Vec<usize>, ProtocolError> {
    match (fields.take("port"), fields.take("ports")) {
        (Some(p), None) => Ok(vec![port(&p)?]),
        (None, Some(list)) => port_list(&list),
        (Some(_), Some(_)) => Err(bad("give either \"port\" or \"ports\", not both")),
        (None, None) if required => Err(bad("missing \"port\"")),
        (None, None) => Ok(Vec::new()),
    }
}

fn single_port(fields: &mut Fields) -> Result<usize, ProtocolError> {
    let p = fields.take("port").ok_or_else(|| bad("missing \"port\""))?;
    port(&p)
}

fn parse_id(value: Option<Value>) -> Result<RequestId, ProtocolError> {
    match value {
        None => Err(bad("missing \"id\" (an integer or a string)")),
        Some(Value::Number(n)) if n.is_i64() || n.is_u64() => Ok(RequestId(Value::Number(n))),
        Some(Value::String(s)) if s.chars().count() <= MAX_ID_CHARS => {
            Ok(RequestId(Value::String(s)))
        }
        Some(Value::String(_)) => Err(bad(format!(
            "id strings are at most {MAX_ID_CHARS} characters"
        ))),
        Some(other) => Err(bad(format!(
            "id must be an integer or a string, got {}",
            kind(&other)
        ))),
    }
}

/// Parses one request line (without its newline). Pure: the same bytes give the same result.
pub fn parse_request(line: &[u8]) -> Result<Request, ProtocolError> {
    if line.len() > MAX_LINE_BYTES {
        return Err(ProtocolError {
            id: RequestId::none(),
            code: code::LINE_TOO_LONG,
            message: format!("request lines are at most {MAX_LINE_BYTES} bytes"),
        });
    }
    let value = parse_strict(line).map_err(|mut e| {
        // Valid JSON refused for a repeated key: answer with the id if it is unambiguous.
        if e.code == code::BAD_REQUEST && !e.message.contains("duplicate key \"id\"") {
            if let Ok(Value::Object(mut lenient)) = serde_json::from_slice::<Value>(line) {
                if let Ok(id) = parse_id(lenient.remove("id")) {
                    e.id = id;
                }
            }
        }
        e
    })?;
    let mut fields = Fields::new("a request", value)?;
    let id = parse_id(fields.take("id"))?;
    let with_id = |mut e: ProtocolError| {
        e.id = id.clone();
        e
    };
    parse_body(&mut fields, id.clone()).map_err(with_id)
}

/// JSON text to a value with distinct keys (`invalid_json` otherwise).
fn parse_strict(bytes: &[u8]) -> Result<Value, ProtocolError> {
    serde_json::from_slice::<StrictValue>(bytes)
        .map(|StrictValue(v)| v)
        .map_err(|e| ProtocolError {
            id: RequestId::none(),
            code: if e.is_syntax() || e.is_eof() {
                code::INVALID_JSON
            } else {
                // Duplicate keys and non-finite numbers surface as data errors.
                code::BAD_REQUEST
            },
            message: format!("not a valid request: {e}"),
        })
}

fn parse_body(fields: &mut Fields, id: RequestId) -> Result<Request, ProtocolError> {
    let token = match fields.take("token") {
        None => None,
        Some(Value::String(t)) if t.len() <= MAX_TOKEN_CHARS => Some(t),
        Some(Value::String(_)) => {
            return Err(bad(format!(
                "token must be at most {MAX_TOKEN_CHARS} bytes"
            )));
        }
        Some(other) => {
            return Err(bad(format!("token must be a string, got {}", kind(&other))));
        }
    };
    let op_value = fields
        .take("op")
        .ok_or_else(|| bad(format!("missing \"op\" (one of {})", OPS.join(", "))))?;
    let Value::String(op_name) = op_value else {
        return Err(bad(format!("op must be a string, got {}", kind(&op_value))));
    };
    let op = match op_name.as_str() {
        "set" => {
            let ports = ports_field(fields, true)?;
            let set = set_fields(fields, ports)?;
            fields_done(
                fields,
                &[
                    "id", "op", "token", "port", "ports", "frame", "params", "options",
                ],
            )?;
            Op::Set(set)
        }
        "get" => {
            let port = single_port(fields)?;
            let frame = match fields.take("frame") {
                Some(v) => frame_spec(&v)?,
                None => FrameSpec::Now,
            };
            if frame == FrameSpec::Asap {
                return Err(bad("get: frame \"asap\" only applies to set"));
            }
            let names = match fields.take("names") {
                Some(v) => name_list(&v)?,
                None => Vec::new(),
            };
            fields_done(fields, &["id", "op", "token", "port", "frame", "names"])?;
            Op::Get(GetRequest { port, frame, names })
        }
        "wait" => {
            let port = single_port(fields)?;
            let frame = fields
                .take("frame")
                .ok_or_else(|| bad("wait needs \"frame\" (a frame number or \"+N\")"))
                .and_then(|v| frame_spec(&v))?;
            if !matches!(frame, FrameSpec::Absolute(_) | FrameSpec::Ahead(_)) {
                return Err(bad("wait: frame must be a frame number or \"+N\""));
            }
            let timeout_ms = fields
                .take("timeout_ms")
                .map(|v| unsigned(&v, "timeout_ms", MAX_TIMEOUT_MS))
                .transpose()?;
            fields_done(
                fields,
                &["id", "op", "token", "port", "frame", "timeout_ms"],
            )?;
            Op::Wait(WaitRequest {
                port,
                frame,
                timeout_ms,
            })
        }
        "subscribe" => {
            let ports = ports_field(fields, false)?;
            let (frames, images) = match fields.take("events") {
                None => (true, true),
                Some(v) => event_kinds(&v)?,
            };
            let names = match fields.take("names") {
                Some(v) => name_list(&v)?,
                None => Vec::new(),
            };
            fields_done(
                fields,
                &["id", "op", "token", "port", "ports", "events", "names"],
            )?;
            Op::Subscribe(SubscribeRequest {
                ports,
                frames,
                images,
                names,
            })
        }
        "unsubscribe" => {
            fields_done(fields, &["id", "op", "token"])?;
            Op::Unsubscribe
        }
        "status" => {
            fields_done(fields, &["id", "op", "token"])?;
            Op::Status
        }
        "params" => {
            let all = fields
                .take("all")
                .map(|v| boolean(&v, "all"))
                .transpose()?
                .unwrap_or(false);
            fields_done(fields, &["id", "op", "token", "all"])?;
            Op::Params { all }
        }
        other => {
            return Err(ProtocolError {
                id: RequestId::none(),
                code: code::UNKNOWN_OP,
                message: format!(
                    "unknown op \"{}\" (known: {})",
                    truncate(other, MAX_NAME_CHARS).escape_debug(),
                    OPS.join(", ")
                ),
            });
        }
    };
    Ok(Request { id, token, op })
}

fn fields_done(fields: &mut Fields, known: &[&str]) -> Result<(), ProtocolError> {
    let rest = Fields {
        what: fields.what,
        map: std::mem::take(&mut fields.map),
    };
    rest.finish(known)
}

fn event_kinds(value: &Value) -> Result<(bool, bool), ProtocolError> {
    let Value::Array(items) = value else {
        return Err(bad(format!(
            "events must be an array of \"frame\" and/or \"image\", got {}",
            kind(value)
        )));
    };
    let (mut frames, mut images) = (false, false);
    for item in items {
        match item.as_str() {
            Some("frame") if !frames => frames = true,
            Some("image") if !images => images = true,
            Some("frame") | Some("image") => return Err(bad("events lists an event twice")),
            _ => return Err(bad("events may only list \"frame\" and \"image\"")),
        }
    }
    if !(frames || images) {
        return Err(bad("events must list \"frame\" and/or \"image\""));
    }
    Ok((frames, images))
}

/// The body of `POST /api/v1/ports/{port}/params`: `{"frame": ..., "params": {...},
/// "options": {...}}`, with the same checks as a `set` request.
pub fn parse_set_body(port: usize, body: &[u8]) -> Result<SetRequest, ProtocolError> {
    if body.len() > MAX_LINE_BYTES {
        return Err(ProtocolError {
            id: RequestId::none(),
            code: code::LINE_TOO_LONG,
            message: format!("request bodies are at most {MAX_LINE_BYTES} bytes"),
        });
    }
    let mut fields = Fields::new("the request body", parse_strict(body)?)?;
    let set = set_fields(&mut fields, vec![port])?;
    fields_done(&mut fields, &["frame", "params", "options"])?;
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Request, ProtocolError> {
        parse_request(text.as_bytes())
    }

    #[test]
    fn a_set_parses_with_frames_params_and_options() {
        let r = parse(
            r#"{"id":7,"op":"set","port":0,"frame":"+3","params":{"EXPOS":2000,"TRIG":{"value":1,"start":2,"width":1}},"options":{"just_this_frame":true}}"#,
        )
        .unwrap();
        assert_eq!(r.id, RequestId(Value::from(7)));
        let Op::Set(set) = r.op else { panic!() };
        assert_eq!(set.ports, [0]);
        assert_eq!(set.frame, FrameSpec::Ahead(3));
        assert!(set.just_this_frame && !set.force_new);
        assert_eq!(set.params.len(), 2);
        assert!(set.params.contains(&(
            "TRIG".into(),
            ParamValue {
                value: 1,
                bits: Some((2, 1))
            }
        )));
        let r = parse(r#"{"id":"a","op":"set","ports":[1,0],"params":{"EXPOS":1}}"#).unwrap();
        let Op::Set(set) = r.op else { panic!() };
        assert_eq!((set.ports, set.frame), (vec![0, 1], FrameSpec::Asap));
    }

    #[test]
    fn errors_are_typed_and_keep_the_id() {
        let cases: &[(&str, &str)] = &[
            ("{", code::INVALID_JSON),
            ("", code::INVALID_JSON),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1,"EXPOS":2}}"#,
                code::BAD_REQUEST,
            ),
            (r#"{"id":1,"op":"frob"}"#, code::UNKNOWN_OP),
            (r#"{"id":1,"op":"status","extra":1}"#, code::BAD_REQUEST),
            (
                r#"{"id":1,"op":"get","port":0,"frame":-1}"#,
                code::BAD_REQUEST,
            ),
            (
                r#"{"id":1,"op":"get","port":0,"frame":4294967296}"#,
                code::BAD_REQUEST,
            ),
            (
                r#"{"id":1,"op":"get","port":0,"frame":"+4294967296"}"#,
                code::BAD_REQUEST,
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1.5}}"#,
                code::BAD_REQUEST,
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1e400}}"#,
                code::INVALID_JSON,
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":NaN}}"#,
                code::INVALID_JSON,
            ),
            (
                r#"{"id":1,"op":"set","port":"0","params":{"EXPOS":1}}"#,
                code::BAD_REQUEST,
            ),
            (r#"[1,2]"#, code::BAD_REQUEST),
        ];
        for (text, expected) in cases {
            let e = parse(text).unwrap_err();
            assert_eq!(e.code, *expected, "{text}: {e}");
            if text.starts_with(r#"{"id":1,"#) && e.code != code::INVALID_JSON {
                assert_eq!(e.id, RequestId(Value::from(1)), "{text}");
            }
        }
        let long = vec![b' '; MAX_LINE_BYTES + 1];
        assert_eq!(parse_request(&long).unwrap_err().code, code::LINE_TOO_LONG);
    }

    #[test]
    fn duplicate_keys_are_found_at_any_depth() {
        for text in [
            r#"{"id":1,"id":2,"op":"status"}"#,
            r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":{"value":1,"value":2}}}"#,
            r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1},"options":{"force_new":true,"force_new":false}}"#,
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.message.contains("duplicate"), "{text}: {e}");
        }
    }

    #[test]
    fn frame_texts() {
        assert_eq!(parse_frame_text("12"), Ok(FrameSpec::Absolute(12)));
        assert_eq!(parse_frame_text("+0"), Ok(FrameSpec::Ahead(0)));
        assert_eq!(parse_frame_text("-5"), Ok(FrameSpec::Behind(5)));
        assert_eq!(parse_frame_text("now"), Ok(FrameSpec::Now));
        for bad in ["", "+", "+-1", "1.5", "4294967296", "+ 1", "later", "０"] {
            assert!(parse_frame_text(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn http_bodies_reuse_the_set_checks() {
        let set = parse_set_body(2, br#"{"frame":100,"params":{"EXPOS":5}}"#).unwrap();
        assert_eq!((set.ports, set.frame), (vec![2], FrameSpec::Absolute(100)));
        assert!(parse_set_body(0, br#"{"params":{"EXPOS":5},"id":1}"#).is_err());
    }
}
