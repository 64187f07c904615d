//! The control protocol's wire format: one JSON object per line in, typed [`Request`]s out.
//!
//! [`parse_request`] is a pure function of the line's bytes (no I/O, no camera state): it is
//! what the fuzz target drives. It checks syntax and shape only — parameter names are
//! resolved, ports and frames checked against the camera by [`super::ops`].
//!
//! The requests are declared: [`Op`] is a serde enum tagged by `op`, each op's fields a struct
//! whose attributes say which check reads a field and what it defaults to, so that a new field
//! is one edit. A line is read in three steps:
//! 1. JSON text to a [`Value`] whose objects have distinct keys at every depth
//!    (`serde_json` alone would keep the last of a repeated key);
//! 2. the fields every request has, `id` first (it is echoed even in errors) and `token`;
//! 3. the rest to an [`Op`], through [`Input`]: serde over the checked value, with errors
//!    that keep apart which field was unknown or missing, for messages that name the object
//!    and its known fields.
//!
//! Strictness is deliberate, because a script's typo must not silently do something else:
//! unknown fields are rejected, every JSON object (at any depth) must have distinct keys,
//! numbers must be integers of the right range, and lists are bounded.

use std::collections::BTreeSet;
use std::fmt;

use serde::de::value::{BorrowedStrDeserializer, MapDeserializer, SeqDeserializer};
use serde::de::{
    self, DeserializeOwned, Deserializer, IntoDeserializer, MapAccess, SeqAccess, Visitor,
};
use serde::{Deserialize, Serialize};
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
    // The closed loops (autoexp): a script's write of a parameter a loop owns for that frame.
    pub const AE_ACTIVE: &str = "ae_active";
    pub const WB_ACTIVE: &str = "wb_active";
    // Recording.
    pub const RECORDING_OFF: &str = "recording_off";
    pub const NO_SUCH_ROOT: &str = "no_such_root";
    pub const PATH_NOT_ALLOWED: &str = "path_not_allowed";
    pub const EXISTS: &str = "exists";
    pub const DISK_FULL: &str = "disk_full";
    pub const READ_ONLY_FILESYSTEM: &str = "read_only_filesystem";
    pub const NO_SUCH_RECORDING: &str = "no_such_recording";
    pub const TOO_MANY_RECORDINGS: &str = "too_many_recordings";
    pub const IO_ERROR: &str = "io_error";
    pub const DIRECTORY_REMOVED: &str = "directory_removed";
}

/// Most frames one recording may ask for per port (half the frame counter's range, so that
/// frame order stays unambiguous).
pub const MAX_RECORD_FRAMES: u64 = 1 << 30;
/// Longest recording duration asked for (30 days).
pub const MAX_RECORD_DURATION_MS: u64 = 30 * 86_400_000;
/// How far back a recording may start by time (a day; the ring decides what it holds).
pub const MAX_RECORD_AGO_MS: u64 = 86_400_000;
/// File size limits a recording may ask for.
pub const MIN_FILE_BYTES: u64 = 1 << 20;
pub const MAX_FILE_BYTES: u64 = 1 << 40;
/// Longest `dir` of a recording (bytes).
pub const MAX_DIR_BYTES: usize = 1024;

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

/// The ops, as the `op` field names them; each variant's fields are the op's own fields.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase", deny_unknown_fields)]
pub enum Op {
    Set(SetRequest),
    Get(GetRequest),
    Wait(WaitRequest),
    Subscribe(SubscribeRequest),
    // Braces rather than unit variants: serde refuses unknown fields only where it expects a
    // struct, and an op without fields must refuse them too.
    Unsubscribe {},
    Status {},
    /// The parameter table; `all` includes the 255 further sensor-register shadows.
    Params {
        #[serde(default, deserialize_with = "all_flag")]
        all: bool,
    },
    #[serde(rename = "record_start")]
    RecordStart(RecordStartRequest),
    #[serde(rename = "record_stop")]
    RecordStop(RecordStopRequest),
    #[serde(rename = "record_status")]
    RecordStatus {
        #[serde(default, deserialize_with = "some_recording")]
        recording: Option<String>,
    },
}

/// The names of the ops, in [`Op`]'s order (a unit test checks them against serde's).
pub const OPS: [&str; 10] = [
    "set",
    "get",
    "wait",
    "subscribe",
    "unsubscribe",
    "status",
    "params",
    "record_start",
    "record_stop",
    "record_status",
];

impl Op {
    pub fn name(&self) -> &'static str {
        match self {
            Op::Set(_) => "set",
            Op::Get(_) => "get",
            Op::Wait(_) => "wait",
            Op::Subscribe(_) => "subscribe",
            Op::Unsubscribe {} => "unsubscribe",
            Op::Status {} => "status",
            Op::Params { .. } => "params",
            Op::RecordStart(_) => "record_start",
            Op::RecordStop(_) => "record_stop",
            Op::RecordStatus { .. } => "record_status",
        }
    }

    /// Whether the op changes something (a write: needs the token where writes do).
    pub fn is_write(&self) -> bool {
        matches!(self, Op::Set(_) | Op::RecordStart(_) | Op::RecordStop(_))
    }
}

/// Where a recording starts on each port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordFrom {
    /// A frame number, `"now"`, `"+N"` or `"-N"` (N frames before the newest).
    Frame(FrameSpec),
    /// `"-2.5s"`: the first frame taken at most this long before the newest.
    Ago { ms: u64 },
}

/// Where a recording ends on each port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordEnd {
    /// At `record_stop`.
    Open,
    /// After this many frame numbers (frames the compressor skipped are reported, not
    /// replaced).
    Frames(u32),
    /// After this frame (inclusive).
    LastFrame(u32),
    /// Before the first frame taken this long after the first recorded one.
    DurationMs(u64),
}

/// `record_start`: record the listed ports (every port if none) into a directory under a
/// configured root, from a frame that may be in the past.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(try_from = "RecordStartFields")]
pub struct RecordStartRequest {
    /// Distinct; empty: every port.
    pub ports: Vec<usize>,
    /// A configured root's name; `None`: the first configured.
    pub root: Option<String>,
    /// Relative to the root (checked by the recorder); `None`: a name from the time.
    pub dir: Option<String>,
    pub from: RecordFrom,
    pub end: RecordEnd,
    pub max_file_bytes: Option<u64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordStartFields {
    #[serde(default, deserialize_with = "some_port")]
    port: Option<usize>,
    #[serde(default, deserialize_with = "some_port_list")]
    ports: Option<Vec<usize>>,
    #[serde(default, deserialize_with = "some_root")]
    root: Option<String>,
    #[serde(default, deserialize_with = "some_dir")]
    dir: Option<String>,
    #[serde(default = "record_now", deserialize_with = "record_from")]
    from: RecordFrom,
    #[serde(default, deserialize_with = "some_frame_count")]
    frames: Option<u32>,
    #[serde(default, deserialize_with = "some_last_frame")]
    last_frame: Option<u32>,
    #[serde(default, deserialize_with = "some_duration")]
    duration_ms: Option<u64>,
    #[serde(default, deserialize_with = "some_file_bytes")]
    max_file_bytes: Option<u64>,
}

impl TryFrom<RecordStartFields> for RecordStartRequest {
    type Error = String;

    fn try_from(f: RecordStartFields) -> Result<Self, String> {
        let end = match (f.frames, f.last_frame, f.duration_ms) {
            (None, None, None) => RecordEnd::Open,
            (Some(n), None, None) => RecordEnd::Frames(n),
            (None, Some(last), None) => RecordEnd::LastFrame(last),
            (None, None, Some(ms)) => RecordEnd::DurationMs(ms),
            _ => {
                return Err(
                    "give at most one of \"frames\", \"last_frame\" and \"duration_ms\"".into(),
                );
            }
        };
        Ok(RecordStartRequest {
            ports: either_port(f.port, f.ports, false)?,
            root: f.root,
            dir: f.dir,
            from: f.from,
            end,
            max_file_bytes: f.max_file_bytes,
        })
    }
}

/// `record_stop`: end a recording (every running one if none is named) after the newest frame
/// compressed by now; with `wait`, answer once its files are closed.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordStopRequest {
    #[serde(default, deserialize_with = "some_recording")]
    pub recording: Option<String>,
    #[serde(default, deserialize_with = "wait_flag")]
    pub wait: bool,
}

/// `set`: one transaction, applied to every listed port on its frame, or to none.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(try_from = "SetFields")]
pub struct SetRequest {
    /// Distinct, ascending.
    pub ports: Vec<usize>,
    pub frame: FrameSpec,
    /// In name order (a JSON object's order is not kept); names as given (resolved later).
    pub params: Vec<(String, ParamValue)>,
    pub force_new: bool,
    pub just_this_frame: bool,
}

/// A `set` as written: on the socket, and as the body of `POST /api/v1/ports/{p}/params`
/// (whose URL gives the port, see [`URL_FIELDS`]).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SetFields {
    #[serde(default, deserialize_with = "some_port")]
    port: Option<usize>,
    #[serde(default, deserialize_with = "some_port_list")]
    ports: Option<Vec<usize>>,
    #[serde(default = "asap", deserialize_with = "set_frame")]
    frame: FrameSpec,
    #[serde(default, deserialize_with = "some_params")]
    params: Option<Vec<(String, ParamValue)>>,
    #[serde(default, deserialize_with = "set_options")]
    options: SetOptions,
}

/// A `set`'s `options` object.
#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetOptions {
    #[serde(default, deserialize_with = "force_new_flag")]
    force_new: bool,
    #[serde(default, deserialize_with = "just_this_frame_flag")]
    just_this_frame: bool,
}

/// The fields of a [`SetFields`] that the URL gives an HTTP body.
const URL_FIELDS: [&str; 2] = ["port", "ports"];

impl TryFrom<SetFields> for SetRequest {
    type Error = String;

    fn try_from(fields: SetFields) -> Result<Self, String> {
        let ports = either_port(fields.port, fields.ports, true)?;
        let params = fields.params.ok_or("set needs \"params\"")?;
        Ok(SetRequest {
            ports,
            frame: fields.frame,
            params,
            force_new: fields.options.force_new,
            just_this_frame: fields.options.just_this_frame,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GetRequest {
    #[serde(deserialize_with = "port_field")]
    pub port: usize,
    #[serde(default = "now", deserialize_with = "get_frame")]
    pub frame: FrameSpec,
    /// Empty: every parameter kept for past frames.
    #[serde(default, deserialize_with = "names")]
    pub names: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaitRequest {
    #[serde(deserialize_with = "port_field")]
    pub port: usize,
    #[serde(deserialize_with = "wait_frame")]
    pub frame: FrameSpec,
    #[serde(default, deserialize_with = "some_timeout")]
    pub timeout_ms: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(try_from = "SubscribeFields")]
pub struct SubscribeRequest {
    /// Empty: every port.
    pub ports: Vec<usize>,
    pub frames: bool,
    pub images: bool,
    pub record: bool,
    /// Parameters reported in frame events; empty: every parameter kept for past frames.
    pub names: Vec<String>,
}

/// A `subscribe` as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SubscribeFields {
    #[serde(default, deserialize_with = "some_port")]
    port: Option<usize>,
    #[serde(default, deserialize_with = "some_port_list")]
    ports: Option<Vec<usize>>,
    #[serde(default = "every_event", deserialize_with = "event_kinds")]
    events: EventKinds,
    #[serde(default, deserialize_with = "names")]
    names: Vec<String>,
}

impl TryFrom<SubscribeFields> for SubscribeRequest {
    type Error = String;

    fn try_from(fields: SubscribeFields) -> Result<Self, String> {
        Ok(SubscribeRequest {
            ports: either_port(fields.port, fields.ports, false)?,
            frames: fields.events.frames,
            images: fields.events.images,
            record: fields.events.record,
            names: fields.names,
        })
    }
}

/// A parameter value written as an object: the value, into a bit field if `start` and
/// `width` are given. `value` stays a [`Value`] here: its message names the parameter.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BitFieldForm {
    #[serde(default, deserialize_with = "some_value")]
    value: Option<Value>,
    #[serde(default, deserialize_with = "bit_start")]
    start: Option<u8>,
    #[serde(default, deserialize_with = "bit_width")]
    width: Option<u8>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub id: RequestId,
    /// The shared secret, if the client sent one (required over TCP).
    pub token: Option<String>,
    pub op: Op,
}

/// Why a line is not a valid request; carries the request's id when it could be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ProtocolError {
    pub id: RequestId,
    pub code: &'static str,
    pub message: String,
}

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

/// A checked [`Value`] as serde input. Its errors keep serde's unknown and missing fields
/// apart from the checks' own messages, for [`Place::explain`] to word.
#[derive(Clone, Copy)]
struct Input<'a>(&'a Value);

#[derive(Debug, thiserror::Error)]
enum WireError {
    #[error("unknown field {field:?}")]
    UnknownField {
        field: String,
        declared: &'static [&'static str],
    },
    /// Only [`Op`] has variants: an unknown one is an unknown op.
    #[error("unknown variant {variant:?}")]
    UnknownVariant {
        variant: String,
        declared: &'static [&'static str],
    },
    #[error("missing field {0:?}")]
    MissingField(&'static str),
    /// A check's message, as it is to be sent.
    #[error("{0}")]
    Invalid(String),
}

impl de::Error for WireError {
    fn custom<T: fmt::Display>(message: T) -> Self {
        WireError::Invalid(message.to_string())
    }
    fn unknown_field(field: &str, declared: &'static [&'static str]) -> Self {
        WireError::UnknownField {
            field: field.to_owned(),
            declared,
        }
    }
    fn unknown_variant(variant: &str, declared: &'static [&'static str]) -> Self {
        WireError::UnknownVariant {
            variant: variant.to_owned(),
            declared,
        }
    }
    fn missing_field(field: &'static str) -> Self {
        WireError::MissingField(field)
    }
}

impl<'de> Deserializer<'de> for Input<'de> {
    type Error = WireError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WireError> {
        match self.0 {
            Value::Null => visitor.visit_unit(),
            Value::Bool(b) => visitor.visit_bool(*b),
            Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
                (Some(u), _, _) => visitor.visit_u64(u),
                (None, Some(i), _) => visitor.visit_i64(i),
                (None, None, Some(f)) => visitor.visit_f64(f),
                (None, None, None) => Err(de::Error::custom("numbers must be finite")),
            },
            Value::String(s) => visitor.visit_borrowed_str(s),
            Value::Array(items) => {
                SeqDeserializer::new(items.iter().map(Input)).deserialize_any(visitor)
            }
            Value::Object(map) => MapDeserializer::new(
                map.iter()
                    .map(|(key, value)| (BorrowedStrDeserializer::new(key), Input(value))),
            )
            .deserialize_any(visitor),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WireError> {
        match self.0 {
            Value::Null => visitor.visit_none(),
            _ => visitor.visit_some(self),
        }
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        unit unit_struct newtype_struct seq tuple tuple_struct map struct enum identifier
        ignored_any
    }
}

impl<'de> IntoDeserializer<'de, WireError> for Input<'de> {
    type Deserializer = Self;

    fn into_deserializer(self) -> Self {
        self
    }
}

/// Where a declared object sits, for the messages about its fields.
struct Place<'a> {
    /// What the object is called in messages ("a request", "options").
    what: &'a str,
    /// Its fields read before serde, listed first among the known ones.
    read_first: &'a [&'a str],
    /// Declared fields it may not carry here (not listed among the known ones).
    excluded: &'a [&'a str],
    /// The request's op, for the messages that name it.
    op: Option<&'a str>,
}

impl<'a> Place<'a> {
    /// An object inside a request.
    fn nested(what: &'a str) -> Self {
        Place {
            what,
            read_first: &[],
            excluded: &[],
            op: None,
        }
    }

    fn explain(&self, error: WireError) -> ProtocolError {
        match error {
            WireError::UnknownField { field, declared } => {
                let known: Vec<&str> = (self.read_first.iter().copied())
                    .chain(declared.iter().copied())
                    .filter(|f| !self.excluded.contains(f))
                    .collect();
                bad(format!(
                    "unknown field \"{}\" in {} (known: {})",
                    truncate(&field, MAX_NAME_CHARS).escape_debug(),
                    self.what,
                    known.join(", ")
                ))
            }
            WireError::UnknownVariant { variant, declared } => ProtocolError {
                id: RequestId::none(),
                code: code::UNKNOWN_OP,
                message: format!(
                    "unknown op \"{}\" (known: {})",
                    truncate(&variant, MAX_NAME_CHARS).escape_debug(),
                    declared.join(", ")
                ),
            },
            WireError::MissingField(field) => bad(match (self.op, field) {
                (Some(op @ "wait"), "frame") => {
                    format!("{op} needs \"frame\" (a frame number or \"+N\")")
                }
                _ => format!("missing \"{field}\""),
            }),
            WireError::Invalid(message) => bad(message),
        }
    }
}

/// The declared `T` of a JSON object, with messages naming `place`.
fn decode<'de, T: Deserialize<'de>>(value: &'de Value, place: &Place) -> Result<T, ProtocolError> {
    if !value.is_object() {
        return Err(bad(format!(
            "{} must be a JSON object, got {}",
            place.what,
            kind(value)
        )));
    }
    T::deserialize(Input(value)).map_err(|e| place.explain(e))
}

/// The fields serde declares for `T`, in declaration order: what its unknown-field error lists.
fn declared_fields<T: DeserializeOwned>() -> &'static [&'static str] {
    // No field is named "": the probe's one field is unknown.
    let probe = Value::Object(Map::from_iter([(String::new(), Value::Null)]));
    match T::deserialize(Input(&probe)) {
        Err(WireError::UnknownField { declared, .. }) => declared,
        _ => &[],
    }
}

/// A field's value through one of the checks below.
fn checked<'de, D: Deserializer<'de>, T>(
    deserializer: D,
    check: impl FnOnce(Value) -> Result<T, ProtocolError>,
) -> Result<T, D::Error> {
    let value = Value::deserialize(deserializer)?;
    check(value).map_err(|e| de::Error::custom(e.message))
}

/// Declares `deserialize_with` functions, each a field's type and the check that reads it.
macro_rules! field_checks {
    ($($name:ident -> $type:ty = $check:expr;)*) => {$(
        fn $name<'de, D: Deserializer<'de>>(deserializer: D) -> Result<$type, D::Error> {
            checked(deserializer, $check)
        }
    )*};
}

field_checks! {
    port_field -> usize = |v| port(&v);
    some_port -> Option<usize> = |v| port(&v).map(Some);
    some_port_list -> Option<Vec<usize>> = |v| port_list(&v).map(Some);
    set_frame -> FrameSpec = |v| match frame_spec(&v)? {
        FrameSpec::Behind(_) | FrameSpec::Now => Err(bad(
            "set: frame must be a frame number, \"+N\" or \"asap\" (past and current frames cannot change)",
        )),
        frame => Ok(frame),
    };
    get_frame -> FrameSpec = |v| match frame_spec(&v)? {
        FrameSpec::Asap => Err(bad("get: frame \"asap\" only applies to set")),
        frame => Ok(frame),
    };
    wait_frame -> FrameSpec = |v| match frame_spec(&v)? {
        frame @ (FrameSpec::Absolute(_) | FrameSpec::Ahead(_)) => Ok(frame),
        _ => Err(bad("wait: frame must be a frame number or \"+N\"")),
    };
    names -> Vec<String> = name_list;
    some_timeout -> Option<u64> = |v| unsigned(&v, "timeout_ms", MAX_TIMEOUT_MS).map(Some);
    some_params -> Option<Vec<(String, ParamValue)>> = |v| params_object(v).map(Some);
    set_options -> SetOptions = |v| decode(&v, &Place::nested("options"));
    force_new_flag -> bool = |v| boolean(&v, "force_new");
    just_this_frame_flag -> bool = |v| boolean(&v, "just_this_frame");
    all_flag -> bool = |v| boolean(&v, "all");
    event_kinds -> EventKinds = |v| events(&v);
    some_root -> Option<String> = |v| identifier(&v, "root").map(Some);
    some_recording -> Option<String> = |v| identifier(&v, "recording").map(Some);
    some_dir -> Option<String> = |v| match v {
        Value::String(s) if !s.is_empty() && s.len() <= MAX_DIR_BYTES => Ok(Some(s)),
        other => Err(bad(format!(
            "dir must be a relative path of 1..={MAX_DIR_BYTES} bytes, got {}",
            kind(&other)
        ))),
    };
    record_from -> RecordFrom = |v| record_start_frame(&v);
    some_frame_count -> Option<u32> = |v| match unsigned(&v, "frames", MAX_RECORD_FRAMES)? {
        0 => Err(bad("frames must be at least 1")),
        n => Ok(Some(n as u32)),
    };
    some_last_frame -> Option<u32> = |v| unsigned(&v, "last_frame", u32::MAX as u64).map(|f| Some(f as u32));
    some_duration -> Option<u64> = |v| match unsigned(&v, "duration_ms", MAX_RECORD_DURATION_MS)? {
        0 => Err(bad("duration_ms must be at least 1")),
        ms => Ok(Some(ms)),
    };
    some_file_bytes -> Option<u64> = |v| match unsigned(&v, "max_file_bytes", MAX_FILE_BYTES)? {
        n if n < MIN_FILE_BYTES => Err(bad(format!("max_file_bytes must be at least {MIN_FILE_BYTES}"))),
        n => Ok(Some(n)),
    };
    wait_flag -> bool = |v| boolean(&v, "wait");
    // Any value, kept for a later check (`null` included: it is not a missing field).
    some_value -> Option<Value> = |v| Ok(Some(v));
    bit_start -> Option<u8> = |v| unsigned(&v, "start", 31).map(|s| Some(s as u8));
    bit_width -> Option<u8> = |v| unsigned(&v, "width", 32).map(|w| Some(w as u8));
}

fn asap() -> FrameSpec {
    FrameSpec::Asap
}

fn now() -> FrameSpec {
    FrameSpec::Now
}

/// Which events a subscription asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EventKinds {
    pub frames: bool,
    pub images: bool,
    /// Recording events (started, rolled over, frames dropped, finished, failed).
    pub record: bool,
}

/// Frame and image events: a subscription's default.
fn every_event() -> EventKinds {
    EventKinds {
        frames: true,
        images: true,
        record: false,
    }
}

fn record_now() -> RecordFrom {
    RecordFrom::Frame(FrameSpec::Now)
}

/// A recording's start: a frame (`get`'s forms) or `"-Ss"`, seconds before the newest frame.
fn record_start_frame(value: &Value) -> Result<RecordFrom, ProtocolError> {
    if let Some(seconds) = value
        .as_str()
        .and_then(|t| t.strip_prefix('-')?.strip_suffix('s'))
    {
        let ms = parse_seconds_ms(seconds).ok_or_else(|| {
            bad(format!(
                "from \"-{}s\": give seconds as digits with at most 3 decimals, up to {} s",
                truncate(seconds, 24).escape_debug(),
                MAX_RECORD_AGO_MS / 1000
            ))
        })?;
        return Ok(RecordFrom::Ago { ms });
    }
    match frame_spec(value)? {
        FrameSpec::Asap => Err(bad(
            "record_start: from must be a frame number, \"now\", \"+N\", \"-N\" or \"-Ss\" (seconds ago)",
        )),
        frame => Ok(RecordFrom::Frame(frame)),
    }
}

/// `"2"`, `"2.5"`, `"0.125"` as milliseconds (at most [`MAX_RECORD_AGO_MS`]).
fn parse_seconds_ms(text: &str) -> Option<u64> {
    let (whole, fraction) = text.split_once('.').unwrap_or((text, ""));
    let digits = |s: &str| s.bytes().all(|b| b.is_ascii_digit());
    if whole.is_empty()
        || whole.len() > 6
        || fraction.len() > 3
        || !digits(whole)
        || !digits(fraction)
    {
        return None;
    }
    let ms = whole.parse::<u64>().ok()? * 1000 + format!("{fraction:0<3}").parse::<u64>().ok()?;
    (ms <= MAX_RECORD_AGO_MS).then_some(ms)
}

/// A name: 1..=64 letters, digits, `_`, `-` or `.` (not starting with `.`).
fn identifier(value: &Value, what: &str) -> Result<String, ProtocolError> {
    match value.as_str() {
        Some(s)
            if !s.is_empty()
                && s.len() <= MAX_NAME_CHARS
                && !s.starts_with('.')
                && s.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.')) =>
        {
            Ok(s.to_owned())
        }
        _ => Err(bad(format!(
            "{what} must be a name of 1..={MAX_NAME_CHARS} letters, digits, '_', '-' or '.'"
        ))),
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
fn unsigned(value: &Value, what: impl fmt::Display, max: u64) -> Result<u64, ProtocolError> {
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

/// Either `port` or `ports` (exactly one, or neither if not `required`).
fn either_port(
    port: Option<usize>,
    ports: Option<Vec<usize>>,
    required: bool,
) -> Result<Vec<usize>, String> {
    match (port, ports) {
        (Some(p), None) => Ok(vec![p]),
        (None, Some(list)) => Ok(list),
        (Some(_), Some(_)) => Err("give either \"port\" or \"ports\", not both".into()),
        (None, None) if required => Err("missing \"port\"".into()),
        (None, None) => Ok(Vec::new()),
    }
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

fn name(text: String, what: &str) -> Result<String, ProtocolError> {
    if !text.is_empty() && text.chars().count() <= MAX_NAME_CHARS {
        Ok(text)
    } else {
        Err(bad(format!(
            "{what} must be 1..={MAX_NAME_CHARS} characters"
        )))
    }
}

fn name_list(value: Value) -> Result<Vec<String>, ProtocolError> {
    let Value::Array(items) = value else {
        return Err(bad(format!(
            "names must be an array of parameter names, got {}",
            kind(&value)
        )));
    };
    if items.len() > MAX_NAMES {
        return Err(bad(format!(
            "names lists at most {MAX_NAMES} parameters, got {}",
            items.len()
        )));
    }
    let what = "a parameter name";
    items
        .into_iter()
        .map(|item| match item {
            Value::String(text) => name(text, what),
            other => Err(bad(format!(
                "{what} must be a string, got {}",
                kind(&other)
            ))),
        })
        .collect()
}

/// "value of NAME", for messages about a parameter's value: written only for an error.
#[derive(Clone, Copy)]
struct ValueOf<'a>(&'a str);

impl fmt::Display for ValueOf<'_> {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "value of {}",
            truncate(self.0, MAX_NAME_CHARS).escape_debug()
        )
    }
}

/// One entry of `params`: a number, or a [`BitFieldForm`] object.
fn param_value(key: &str, value: &Value) -> Result<ParamValue, ProtocolError> {
    let what = ValueOf(key);
    if !value.is_object() {
        return Ok(ParamValue {
            value: unsigned(value, what, u32::MAX as u64)? as u32,
            bits: None,
        });
    }
    let form: BitFieldForm = decode(value, &Place::nested("a parameter value"))?;
    let v = form
        .value
        .ok_or_else(|| bad(format!("{what}: missing \"value\"")))?;
    let v = unsigned(&v, what, u32::MAX as u64)? as u32;
    let bits = match (form.start, form.width) {
        (None, None) => None,
        (Some(start), Some(width)) => Some((start, width)),
        _ => {
            return Err(bad(format!(
                "{what}: a bit field needs both \"start\" and \"width\""
            )));
        }
    };
    Ok(ParamValue { value: v, bits })
}

fn params_object(value: Value) -> Result<Vec<(String, ParamValue)>, ProtocolError> {
    let Value::Object(map) = value else {
        return Err(bad(format!(
            "params must be an object of parameter names and values, got {}",
            kind(&value)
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
    map.into_iter()
        .map(|(key, v)| {
            let key = name(key, "a parameter name")?;
            let value = param_value(&key, &v)?;
            Ok((key, value))
        })
        .collect()
}

/// `events`: (frame events, image events), at least one of them.
fn events(value: &Value) -> Result<EventKinds, ProtocolError> {
    let Value::Array(items) = value else {
        return Err(bad(format!(
            "events must be an array of \"frame\", \"image\" and/or \"record\", got {}",
            kind(value)
        )));
    };
    let mut kinds = EventKinds::default();
    for item in items {
        let slot = match item.as_str() {
            Some("frame") => &mut kinds.frames,
            Some("image") => &mut kinds.images,
            Some("record") => &mut kinds.record,
            _ => {
                return Err(bad(
                    "events may only list \"frame\", \"image\" and \"record\"",
                ));
            }
        };
        if *slot {
            return Err(bad("events lists an event twice"));
        }
        *slot = true;
    }
    if kinds == EventKinds::default() {
        return Err(bad(
            "events must list \"frame\", \"image\" and/or \"record\"",
        ));
    }
    Ok(kinds)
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

/// Whether a request's token is the configured one. Compares without an early exit, so the
/// time taken does not tell how much of a guess was right.
pub fn token_matches(expected: &str, given: &str) -> bool {
    expected.len() == given.len()
        && expected
            .bytes()
            .zip(given.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

fn parse_token(value: Option<Value>) -> Result<Option<String>, ProtocolError> {
    match value {
        None => Ok(None),
        Some(Value::String(t)) if t.len() <= MAX_TOKEN_CHARS => Ok(Some(t)),
        Some(Value::String(_)) => Err(bad(format!(
            "token must be at most {MAX_TOKEN_CHARS} bytes"
        ))),
        Some(other) => Err(bad(format!("token must be a string, got {}", kind(&other)))),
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
    let Value::Object(mut fields) = value else {
        return Err(bad(format!(
            "a request must be a JSON object, got {}",
            kind(&value)
        )));
    };
    let id = parse_id(fields.remove("id"))?;
    match token_and_op(fields) {
        Ok((token, op)) => Ok(Request { id, token, op }),
        Err(mut e) => {
            e.id = id;
            Err(e)
        }
    }
}

/// A request's fields but its `id`: the `token`, then the op with its own fields.
fn token_and_op(mut fields: Map<String, Value>) -> Result<(Option<String>, Op), ProtocolError> {
    let token = parse_token(fields.remove("token"))?;
    match fields.get("op") {
        None => return Err(bad(format!("missing \"op\" (one of {})", OPS.join(", ")))),
        // Checked here: serde would also take a variant's index for its name.
        Some(Value::String(_)) => {}
        Some(other) => return Err(bad(format!("op must be a string, got {}", kind(other)))),
    }
    let request = Value::Object(fields);
    let place = Place {
        what: "a request",
        read_first: &["id", "op", "token"],
        excluded: &[],
        op: request["op"].as_str(),
    };
    let op = decode(&request, &place)?;
    Ok((token, op))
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
    let body = parse_strict(body)?;
    let place = Place {
        what: "the request body",
        read_first: &[],
        excluded: &URL_FIELDS,
        op: None,
    };
    // The URL names the port: a body naming one as well is refused as an unknown field.
    let from_url = body
        .as_object()
        .and_then(|map| URL_FIELDS.into_iter().find(|f| map.contains_key(*f)));
    if let Some(field) = from_url {
        return Err(place.explain(WireError::UnknownField {
            field: field.to_owned(),
            declared: declared_fields::<SetFields>(),
        }));
    }
    let fields: SetFields = decode(&body, &place)?;
    SetRequest::try_from(SetFields {
        port: Some(port),
        ..fields
    })
    .map_err(bad)
}

/// The body of `POST /api/v1/record`: a `record_start`, `record_stop` or `record_status`
/// request without `id` and `token` (the token travels in the Authorization header).
pub fn parse_record_body(body: &[u8]) -> Result<Op, ProtocolError> {
    if body.len() > MAX_LINE_BYTES {
        return Err(ProtocolError {
            id: RequestId::none(),
            code: code::LINE_TOO_LONG,
            message: format!("request bodies are at most {MAX_LINE_BYTES} bytes"),
        });
    }
    let value = parse_strict(body)?;
    match value.get("op").and_then(Value::as_str) {
        Some("record_start" | "record_stop" | "record_status") => {}
        _ => {
            return Err(bad(
                "the body's \"op\" must be \"record_start\", \"record_stop\" or \"record_status\"",
            ));
        }
    }
    let place = Place {
        what: "the request body",
        read_first: &["op"],
        excluded: &[],
        op: value["op"].as_str(),
    };
    decode(&value, &place)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_requests_are_checked() {
        let start = |body: &str| parse_record_body(body.as_bytes());
        let ok =
            start(r#"{"op":"record_start","ports":[0,1],"from":"-2.5s","frames":100,"dir":"a/b"}"#)
                .unwrap();
        let Op::RecordStart(r) = ok else { panic!() };
        assert_eq!(r.from, RecordFrom::Ago { ms: 2500 });
        assert_eq!(r.end, RecordEnd::Frames(100));
        assert_eq!(r.ports, [0, 1]);
        for bad_body in [
            r#"{"op":"record_start","frames":0}"#,
            r#"{"op":"record_start","frames":100,"last_frame":5}"#,
            r#"{"op":"record_start","from":"asap"}"#,
            r#"{"op":"record_start","from":"-1.2345s"}"#,
            r#"{"op":"record_start","from":"-99999999s"}"#,
            r#"{"op":"record_start","root":"../x"}"#,
            r#"{"op":"record_start","dir":""}"#,
            r#"{"op":"record_start","max_file_bytes":5}"#,
            r#"{"op":"record_start","frames":99999999999}"#,
            r#"{"op":"record_start","bogus":1}"#,
            r#"{"op":"set"}"#,
        ] {
            assert!(start(bad_body).is_err(), "{bad_body}");
        }
    }

    #[test]
    fn tokens_compare_exactly() {
        assert!(token_matches("secret-token-123", "secret-token-123"));
        assert!(!token_matches("secret-token-123", "secret-token-124"));
        assert!(!token_matches("secret-token-123", "secret"));
    }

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

    /// The smallest valid request of each op.
    fn minimal(op: &str) -> Value {
        let mut request = match op {
            "set" => serde_json::json!({"port": 0, "params": {"EXPOS": 1}}),
            "get" => serde_json::json!({"port": 0}),
            "wait" => serde_json::json!({"port": 0, "frame": "+1"}),
            "record_start" => serde_json::json!({"port": 0, "frames": 10}),
            _ => serde_json::json!({}),
        };
        request["id"] = Value::from(1);
        request["op"] = Value::from(op);
        request
    }

    #[test]
    fn ops_are_the_enum_s_variants() {
        let probe = serde_json::json!({"op": ""});
        match Op::deserialize(Input(&probe)) {
            Err(WireError::UnknownVariant { declared, .. }) => assert_eq!(declared, OPS),
            other => panic!("{other:?}"),
        }
        for op in OPS {
            let request = parse(&minimal(op).to_string()).unwrap();
            assert_eq!(request.op.name(), op);
        }
    }

    #[test]
    fn every_op_refuses_unknown_fields() {
        for op in OPS {
            let mut request = minimal(op);
            request["extra"] = Value::Bool(true);
            let e = parse(&request.to_string()).unwrap_err();
            assert_eq!(
                (e.code, &e.id),
                (code::BAD_REQUEST, &RequestId(Value::from(1)))
            );
            assert!(
                e.message
                    .starts_with("unknown field \"extra\" in a request (known: id, op, token"),
                "{op}: {e}"
            );
        }
    }

    #[test]
    fn messages_name_the_field_and_what_it_takes() {
        let cases = [
            (
                r#"{"id":1,"op":"frob"}"#,
                "unknown op \"frob\" (known: set, get, wait, subscribe, unsubscribe, status, params, record_start, record_stop, record_status)",
            ),
            (
                r#"{"id":1}"#,
                "missing \"op\" (one of set, get, wait, subscribe, unsubscribe, status, params, record_start, record_stop, record_status)",
            ),
            (r#"{"id":1,"op":0}"#, "op must be a string, got a number"),
            (
                r#"{"id":1,"op":"status","extra":true}"#,
                "unknown field \"extra\" in a request (known: id, op, token)",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1.5}}"#,
                "value of EXPOS must be an integer 0..=4294967295, got 1.5",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"TRIG":{"value":1,"mask":3}}}"#,
                "unknown field \"mask\" in a parameter value (known: value, start, width)",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"TRIG":{"start":1,"width":1}}}"#,
                "value of TRIG: missing \"value\"",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"TRIG":{"value":1,"width":1}}}"#,
                "value of TRIG: a bit field needs both \"start\" and \"width\"",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1},"options":{"later":1}}"#,
                "unknown field \"later\" in options (known: force_new, just_this_frame)",
            ),
            (
                r#"{"id":1,"op":"set","port":0,"params":{"EXPOS":1},"options":[]}"#,
                "options must be a JSON object, got an array",
            ),
            (
                r#"{"id":1,"op":"set","params":{"EXPOS":1}}"#,
                "missing \"port\"",
            ),
            (r#"{"id":1,"op":"set","port":0}"#, "set needs \"params\""),
            (
                r#"{"id":1,"op":"set","port":0,"ports":[1],"params":{"EXPOS":1}}"#,
                "give either \"port\" or \"ports\", not both",
            ),
            (r#"{"id":1,"op":"get"}"#, "missing \"port\""),
            (
                r#"{"id":1,"op":"wait","port":0}"#,
                "wait needs \"frame\" (a frame number or \"+N\")",
            ),
            (
                r#"{"id":1,"op":"wait","port":0,"frame":"now"}"#,
                "wait: frame must be a frame number or \"+N\"",
            ),
            (
                r#"{"id":1,"op":"params","all":null}"#,
                "all must be true or false, got null",
            ),
            (
                r#"{"id":1,"op":"subscribe","events":[]}"#,
                "events must list \"frame\", \"image\" and/or \"record\"",
            ),
        ];
        for (text, message) in cases {
            assert_eq!(parse(text).unwrap_err().message, message, "{text}");
        }
    }

    #[test]
    fn http_bodies_reuse_the_set_checks() {
        let set = parse_set_body(2, br#"{"frame":100,"params":{"EXPOS":5}}"#).unwrap();
        assert_eq!((set.ports, set.frame), (vec![2], FrameSpec::Absolute(100)));
        for (body, message) in [
            (
                &br#"{"params":{"EXPOS":5},"id":1}"#[..],
                "unknown field \"id\" in the request body (known: frame, params, options)",
            ),
            (
                br#"{"params":{"EXPOS":5},"port":1}"#,
                "unknown field \"port\" in the request body (known: frame, params, options)",
            ),
            (br#"{"frame":"+1"}"#, "set needs \"params\""),
            (
                br#"[]"#,
                "the request body must be a JSON object, got an array",
            ),
        ] {
            assert_eq!(parse_set_body(0, body).unwrap_err().message, message);
        }
    }
}
