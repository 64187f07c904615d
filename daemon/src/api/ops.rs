//! What the control operations do, transport-independent: the socket server and the HTTP
//! routes both call these with a parsed request and send back the JSON they return.
//!
//! They translate between the protocol's names and the camera's typed API — parameter names
//! to ids, frame specs to frames, [`TxnError`]/[`GetError`] to stable error codes. Transactions
//! and reads go to the frame thread as requests ([`post_set`], [`post_get`]: posted now,
//! answered later, so a server may have several in hand); waits and frame events
//! read the frame clocks and the past ring, which never hold the frame thread up.

use serde_json::{Map, Value, json};

use super::protocol::{FrameSpec, GetRequest, RequestId, SetRequest, WaitRequest, code};
use crate::api::link::{self, CameraLink, LinkError};
use crate::camera::{
    Camera, FrameAt, GetFailure, GetQuery, PortView, PortWrites, Request, SetError, SetTxn, Ticket,
};
use crate::frameno::FrameNo;
use crate::framepars::params::{FUNCTIONS, ParamDef, ParamTable, Valid, p};
use crate::framepars::past::{PAST_PARAMS, PastError};
use crate::framepars::waiters::FrameClock;
use crate::framepars::{
    Applied, BitField, GetError, LoopKind, MAX_FUTURE_FRAMES, ParamWrite, TargetFrame, TxnError,
};

/// A failed operation: a stable code, a message for people, and details for programs
/// (`earliest` of `too_late`, the parameter `name`, ...).
#[derive(Debug, Clone, PartialEq)]
pub struct OpError {
    pub code: &'static str,
    pub message: String,
    pub details: Map<String, Value>,
}

impl OpError {
    pub fn new(code: &'static str, message: impl Into<String>) -> Self {
        OpError {
            code,
            message: message.into(),
            details: Map::new(),
        }
    }

    pub fn with(mut self, key: &str, value: impl Into<Value>) -> Self {
        self.details.insert(key.to_string(), value.into());
        self
    }

    /// The error's JSON object: `error`, `message` and the details.
    pub fn body(&self) -> Map<String, Value> {
        let mut body = Map::new();
        body.insert("error".into(), Value::from(self.code));
        body.insert("message".into(), Value::from(self.message.clone()));
        for (k, v) in &self.details {
            body.insert(k.clone(), v.clone());
        }
        body
    }
}

impl std::fmt::Display for OpError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code, self.message)
    }
}

impl From<super::protocol::ProtocolError> for OpError {
    fn from(e: super::protocol::ProtocolError) -> Self {
        OpError::new(e.code, e.message)
    }
}

fn txn_error(port: usize, e: TxnError) -> OpError {
    let message = format!("port {port}: {e}");
    let error = match e {
        TxnError::TooLate { frame, earliest } => OpError::new(code::TOO_LATE, message)
            .with("frame", frame.get())
            .with("earliest", earliest.get()),
        TxnError::TooEarly {
            frame,
            current,
            max_ahead,
        } => OpError::new(code::TOO_EARLY, message)
            .with("frame", frame.get())
            .with("current", current.get())
            .with("max_ahead", max_ahead),
        TxnError::UnknownParameter(id) => {
            OpError::new(code::UNKNOWN_PARAMETER, message).with("name", format!("{:#x}", id.0))
        }
        TxnError::ReadOnly { name } => OpError::new(code::READ_ONLY, message).with("name", name),
        TxnError::OutOfRange { name, value, valid } => OpError::new(code::OUT_OF_RANGE, message)
            .with("name", name)
            .with("value", value)
            .with("valid", valid.to_string()),
        TxnError::BadBitField { start, width } => OpError::new(code::BAD_REQUEST, message)
            .with("start", start)
            .with("width", width),
        TxnError::TooManyWrites { .. } => OpError::new(code::BAD_REQUEST, message),
        TxnError::QueueFull { max, .. } => OpError::new(code::QUEUE_FULL, message).with("max", max),
        TxnError::LoopActive { name, frame, owner } => OpError::new(
            match owner {
                LoopKind::AutoExposure => code::AE_ACTIVE,
                LoopKind::WhiteBalance => code::WB_ACTIVE,
            },
            message,
        )
        .with("name", name)
        .with("frame", frame.get()),
        // Only the loop's own writes can meet this; it drops them.
        TxnError::LoopOff { .. } => OpError::new(code::INTERNAL, message),
        TxnError::Hardware(_) => OpError::new(code::HARDWARE, message),
    };
    error.with("port", port)
}

fn get_error(port: usize, e: GetError) -> OpError {
    let message = format!("port {port}: {e}");
    let error = match e {
        GetError::UnknownParameter(id) => {
            OpError::new(code::UNKNOWN_PARAMETER, message).with("name", format!("{:#x}", id.0))
        }
        GetError::Past(PastError::NoLongerAvailable { frame, oldest }) => {
            OpError::new(code::NO_LONGER_AVAILABLE, message)
                .with("frame", frame.get())
                .with("oldest", oldest.get())
        }
        GetError::Past(PastError::NotYet { frame, current }) => {
            OpError::new(code::TOO_EARLY, message)
                .with("frame", frame.get())
                .with("current", current.get())
        }
        GetError::NotKept { name } => OpError::new(code::NOT_KEPT, message)
            .with("name", name)
            .with("kept", past_names()),
    };
    error.with("port", port)
}

fn past_names() -> Vec<String> {
    let table = ParamTable::get();
    PAST_PARAMS
        .iter()
        .filter_map(|&id| table.def(id).map(|d| d.name.clone()))
        .collect()
}

/// `no_such_port` unless `port` runs.
pub fn check_port(camera: &Camera, port: usize) -> Result<(), OpError> {
    if port < camera.ports() {
        return Ok(());
    }
    Err(no_such_port(port, camera.ports()))
}

fn no_such_port(port: usize, ports: usize) -> OpError {
    OpError::new(
        code::NO_SUCH_PORT,
        format!("port {port} does not exist (ports 0..{ports} run)"),
    )
    .with("port", port)
}

/// A running port's view (clock, past ring), or `no_such_port`.
pub fn port_view(camera: &Camera, port: usize) -> Result<&PortView, OpError> {
    camera
        .port(port)
        .ok_or_else(|| no_such_port(port, camera.ports()))
}

/// The frame thread could not take or answer the request.
fn link_error(e: LinkError) -> OpError {
    match e {
        LinkError::Busy(busy) => {
            OpError::new(code::QUEUE_FULL, busy.to_string()).with("max", busy.max)
        }
        LinkError::NoAnswer => OpError::new(code::TIMEOUT, e.to_string()),
    }
}

/// A parameter by name (case-insensitive) or index, or `unknown_parameter`.
pub fn resolve_name(name: &str) -> Result<&'static ParamDef, OpError> {
    ParamTable::get().lookup(name).ok_or_else(|| {
        OpError::new(
            code::UNKNOWN_PARAMETER,
            format!(
                "unknown parameter \"{}\" (the params op lists them)",
                name.escape_debug()
            ),
        )
        .with("name", name)
    })
}

/// Names to parameters, each at most once; empty: the parameters kept for past frames.
pub fn resolve_names(names: &[String]) -> Result<Vec<&'static ParamDef>, OpError> {
    let table = ParamTable::get();
    if names.is_empty() {
        return Ok(PAST_PARAMS.iter().filter_map(|&id| table.def(id)).collect());
    }
    let mut defs: Vec<&'static ParamDef> = Vec::with_capacity(names.len());
    for name in names {
        let def = resolve_name(name)?;
        if defs.iter().any(|d| d.id == def.id) {
            return Err(OpError::new(
                code::BAD_REQUEST,
                format!("parameter {} is named twice", def.name),
            )
            .with("name", def.name.clone()));
        }
        defs.push(def);
    }
    Ok(defs)
}

/// The writes of a `set`, names resolved; a parameter named twice (under any spelling) is
/// refused — which value was meant is not for the daemon to guess.
pub fn writes_of(set: &SetRequest) -> Result<Vec<ParamWrite>, OpError> {
    let mut writes: Vec<ParamWrite> = Vec::with_capacity(set.params.len());
    for (name, value) in &set.params {
        let def = resolve_name(name)?;
        if writes.iter().any(|w| w.id == def.id) {
            return Err(OpError::new(
                code::BAD_REQUEST,
                format!("parameter {} is given twice", def.name),
            )
            .with("name", def.name.clone()));
        }
        writes.push(ParamWrite {
            id: def.id,
            value: value.value,
            field: value.bits.map(|(start, width)| BitField { start, width }),
            force_new: set.force_new,
            just_this: set.just_this_frame,
            from_loop: false,
        });
    }
    Ok(writes)
}

fn target_of(frame: FrameSpec) -> Result<TargetFrame, OpError> {
    match frame {
        FrameSpec::Absolute(n) => Ok(TargetFrame::Absolute(FrameNo(n))),
        FrameSpec::Ahead(n) => Ok(TargetFrame::Relative(n)),
        FrameSpec::Asap => Ok(TargetFrame::Asap),
        FrameSpec::Behind(_) | FrameSpec::Now => Err(OpError::new(
            code::BAD_REQUEST,
            "past and current frames cannot change",
        )),
    }
}

fn applied_json(port: usize, applied: Applied) -> Value {
    json!({
        "port": port,
        "frame": applied.frame().get(),
        "queued": matches!(applied, Applied::Queued { .. }),
    })
}

/// `set`: the transaction on each listed port — all of them or none. The frame thread checks
/// every port's transaction before it applies any, with no frame sync processed in between.
pub async fn set(link: &CameraLink, set: &SetRequest) -> Result<Value, OpError> {
    post_set(link, set)?.answer().await
}

/// `get`: values of parameters at a frame (past frames from the past ring, the current and
/// future frames from the ring and the pending queue).
pub async fn get(link: &CameraLink, get: &GetRequest) -> Result<Value, OpError> {
    post_get(link, get)?.answer().await
}

/// A `set` or `get` handed to the frame thread, its answer still to come. Requests posted one
/// after another are served in that order.
pub struct PostedOp {
    ticket: Ticket,
    kind: PostedKind,
    /// Ports the camera runs (for the `no_such_port` answer).
    ports: usize,
}

enum PostedKind {
    Set,
    Get {
        port: usize,
        defs: Vec<&'static ParamDef>,
    },
}

/// Checks a `set` and posts its transaction; [`PostedOp::answer`] awaits the outcome.
pub fn post_set(link: &CameraLink, set: &SetRequest) -> Result<PostedOp, OpError> {
    let writes = writes_of(set)?;
    let camera = link.camera();
    for &port in &set.ports {
        check_port(camera, port)?;
    }
    let target = target_of(set.frame)?;
    let txn = SetTxn {
        target,
        ports: set
            .ports
            .iter()
            .map(|&port| PortWrites {
                port,
                writes: writes.clone(),
                applied: None,
            })
            .collect(),
        result: Ok(()),
    };
    let ticket = link.post(Request::Set(txn)).map_err(link_error)?;
    Ok(PostedOp {
        ticket,
        kind: PostedKind::Set,
        ports: camera.ports(),
    })
}

/// Checks a `get` and posts its read; [`PostedOp::answer`] awaits the values.
pub fn post_get(link: &CameraLink, get: &GetRequest) -> Result<PostedOp, OpError> {
    let defs = resolve_names(&get.names)?;
    check_port(link.camera(), get.port)?;
    let at = match get.frame {
        FrameSpec::Absolute(n) => FrameAt::Absolute(FrameNo(n)),
        FrameSpec::Ahead(n) => FrameAt::Ahead(n),
        FrameSpec::Behind(n) => FrameAt::Behind(n),
        FrameSpec::Now => FrameAt::Now,
        FrameSpec::Asap => {
            return Err(OpError::new(
                code::BAD_REQUEST,
                "get: \"asap\" only applies to set",
            ));
        }
    };
    let query = GetQuery {
        port: get.port,
        at,
        ids: defs.iter().map(|d| d.id).collect(),
        values: Vec::with_capacity(defs.len()),
        result: Err(GetFailure::NoSuchPort(get.port)),
    };
    let ticket = link.post(Request::Get(query)).map_err(link_error)?;
    Ok(PostedOp {
        ticket,
        kind: PostedKind::Get {
            port: get.port,
            defs,
        },
        ports: link.camera().ports(),
    })
}

impl PostedOp {
    /// The operation's answer, once the frame thread has served it.
    pub async fn answer(self) -> Result<Value, OpError> {
        let answered = link::answer(self.ticket).await.map_err(link_error)?;
        match (self.kind, answered) {
            (PostedKind::Set, Request::Set(txn)) => set_answer(txn, self.ports),
            (PostedKind::Get { port, defs }, Request::Get(query)) => {
                get_answer(port, &defs, query, self.ports)
            }
            _ => Err(OpError::new(
                code::INTERNAL,
                "the frame thread answered another request",
            )),
        }
    }
}

fn set_answer(txn: SetTxn, ports: usize) -> Result<Value, OpError> {
    match txn.result {
        Ok(()) => {}
        Err(SetError::NoSuchPort(port)) => return Err(no_such_port(port, ports)),
        Err(SetError::Txn { port, error }) => return Err(txn_error(port, error)),
    }
    let applied: Vec<(usize, Applied)> = txn
        .ports
        .iter()
        .filter_map(|w| w.applied.map(|a| (w.port, a)))
        .collect();
    let first = applied.first().map(|&(_, a)| a.frame().get()).unwrap_or(0);
    Ok(json!({
        "frame": first,
        "ports": applied.iter().map(|&(p, a)| applied_json(p, a)).collect::<Vec<_>>(),
    }))
}

fn get_answer(
    port: usize,
    defs: &[&'static ParamDef],
    query: GetQuery,
    ports: usize,
) -> Result<Value, OpError> {
    let got = match query.result {
        Ok(got) => got,
        Err(GetFailure::NoSuchPort(port)) => {
            return Err(no_such_port(port, ports));
        }
        Err(GetFailure::TooFar {
            frame,
            current,
            max_ahead,
        }) => {
            return Err(OpError::new(
                code::TOO_EARLY,
                format!(
                    "port {port}: frame {frame} is more than {max_ahead} frames after the current frame {current}"
                ),
            )
            .with("frame", frame.get())
            .with("current", current.get())
            .with("max_ahead", max_ahead)
            .with("port", port));
        }
        Err(GetFailure::Get(e)) => return Err(get_error(port, e)),
    };
    let mut named = Map::new();
    for (def, value) in defs.iter().zip(query.values) {
        named.insert(def.name.clone(), Value::from(value));
    }
    let mut reply = json!({
        "port": port,
        "frame": got.frame.get(),
        "current": got.current.get(),
        "values": named,
    });
    if let (Some(ts), Some(obj)) = (got.timestamp_us, reply.as_object_mut()) {
        obj.insert("timestamp_us".into(), Value::from(ts));
    }
    Ok(reply)
}

/// `wait`: the clock to wait on and the frame to wait for.
pub fn wait_target(
    camera: &Camera,
    wait: &WaitRequest,
) -> Result<(std::sync::Arc<FrameClock>, FrameNo), OpError> {
    let view = port_view(camera, wait.port)?;
    let now = view.clock.now().frame;
    let too_early = |target: FrameNo| {
        OpError::new(
            code::TOO_EARLY,
            format!(
                "port {}: frame {target} is more than {MAX_FUTURE_FRAMES} frames after the current frame {now}",
                wait.port
            ),
        )
        .with("frame", target.get())
        .with("current", now.get())
        .with("max_ahead", MAX_FUTURE_FRAMES)
        .with("port", wait.port)
    };
    let target = match wait.frame {
        FrameSpec::Absolute(n) => FrameNo(n),
        FrameSpec::Ahead(n) if n <= MAX_FUTURE_FRAMES => now + n,
        FrameSpec::Ahead(n) => return Err(too_early(now + n)),
        _ => {
            return Err(OpError::new(
                code::BAD_REQUEST,
                "wait: frame must be a frame number or \"+N\"",
            ));
        }
    };
    if (target - now) as i64 > MAX_FUTURE_FRAMES as i64 {
        return Err(too_early(target));
    }
    Ok((view.clock.clone(), target))
}

/// `wait`: answers when the frame starts — `{frame, timestamp_us, target}` —, or with
/// `timeout` if it has not started within `wait.timeout_ms`, or `shutting_down` if the camera
/// stops first.
pub async fn wait(camera: &Camera, wait: &WaitRequest) -> Result<Value, OpError> {
    let (clock, target) = wait_target(camera, wait)?;
    wait_on(clock, target, wait.timeout_ms).await
}

/// The waiting half of [`wait`], for a server that checked the request with [`wait_target`]
/// at once and waits in a task of its own.
pub async fn wait_on(
    clock: std::sync::Arc<FrameClock>,
    target: FrameNo,
    timeout_ms: Option<u64>,
) -> Result<Value, OpError> {
    let frame_wait = clock.wait_for(target);
    let tick = match timeout_ms.map(std::time::Duration::from_millis) {
        Some(limit) => tokio::time::timeout(limit, frame_wait).await.ok(),
        None => Some(frame_wait.await),
    };
    match tick {
        Some(tick) if tick.frame.reached(target) => Ok(json!({
            "frame": tick.frame.get(),
            "timestamp_us": tick.timestamp_us,
            "target": target.get(),
        })),
        Some(tick) => Err(OpError::new(
            code::SHUTTING_DOWN,
            "the camera is stopping; the frame will not come",
        )
        .with("current", tick.frame.get())),
        None => Err(OpError::new(
            code::TIMEOUT,
            format!("frame {target} did not start within the timeout"),
        )
        .with("target", target.get())
        .with("current", clock.now().frame.get())),
    }
}

/// Every port's current frame, its timestamp and the waits on its clock (for `status`).
pub fn port_clocks(camera: &Camera) -> Value {
    let ports: Vec<Value> = (0..camera.ports())
        .filter_map(|port| Some((port, camera.port(port)?)))
        .map(|(port, view)| {
            let tick = view.clock.now();
            json!({
                "port": port,
                "frame": tick.frame.get(),
                "timestamp_us": tick.timestamp_us,
                "waiters": view.clock.waiting(),
            })
        })
        .collect();
    Value::Array(ports)
}

/// A response as every control transport writes it: `{"id":…,"ok":true,"result":…}`, or
/// `{"id":…,"ok":false,"error":…,"message":…, details…}`.
pub fn response(id: &RequestId, result: Result<Value, OpError>) -> Value {
    match result {
        Ok(result) => json!({ "id": id, "ok": true, "result": result }),
        Err(error) => {
            let mut body = Map::new();
            body.insert("id".into(), id.0.clone());
            body.insert("ok".into(), Value::Bool(false));
            body.extend(error.body());
            Value::Object(body)
        }
    }
}

/// The settings in effect for a past frame (for frame events): its timestamp and the values
/// of `defs` (which must be parameters kept for past frames), or `None` if no longer kept.
pub fn frame_settings(
    view: &PortView,
    frame: FrameNo,
    defs: &[&'static ParamDef],
) -> Option<(u64, Map<String, Value>)> {
    let past = view.past.get(frame).ok()?;
    let mut values = Map::new();
    for def in defs {
        if let Some(v) = past.get(def.id) {
            values.insert(def.name.clone(), Value::from(v));
        }
    }
    Some((past.timestamp_us, values))
}

/// Checks that frame events can report these parameters (only those kept for past frames).
pub fn event_names(names: &[String]) -> Result<Vec<&'static ParamDef>, OpError> {
    let defs = resolve_names(names)?;
    if let Some(def) = defs.iter().find(|d| !PAST_PARAMS.contains(&d.id)) {
        return Err(OpError::new(
            code::NOT_KEPT,
            format!(
                "frame events report parameters kept for past frames; {} is not one",
                def.name
            ),
        )
        .with("name", def.name.clone())
        .with("kept", past_names()));
    }
    Ok(defs)
}

/// `params`: the parameter table.
pub fn param_table(all: bool) -> Value {
    let table = ParamTable::get();
    let shadows = p::SENSOR_REGS + 1..p::SENSOR_REGS + 256;
    let rows: Vec<Value> = table
        .defs()
        .iter()
        .filter(|d| all || !shadows.contains(&d.id.0))
        .map(|def| {
            let mut row = json!({
                "name": def.name,
                "index": def.id.0,
                "unit": def.unit,
                "default": def.default,
                "read_only": def.read_only,
                "global": def.id.is_global(),
                "past": PAST_PARAMS.contains(&def.id),
                "functions": FUNCTIONS
                    .iter()
                    .filter(|f| def.functions & f.bit() != 0)
                    .map(|f| f.name())
                    .collect::<Vec<_>>(),
                "doc": def.doc,
            });
            if let Some(obj) = row.as_object_mut() {
                match def.valid {
                    Valid::Range(min, max) => {
                        obj.insert("min".into(), Value::from(min));
                        obj.insert("max".into(), Value::from(max));
                    }
                    Valid::OneOf(values) => {
                        obj.insert("one_of".into(), Value::from(values.to_vec()));
                    }
                }
            }
            row
        })
        .collect();
    json!({ "count": rows.len(), "params": rows })
}

/// Longest a `record_stop` with `wait` waits for the files to close.
pub const RECORD_STOP_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// `record_start`, `record_stop` and `record_status` on a server's recorder (`None`: this camd
/// records nothing).
pub async fn record(
    recorder: Option<&dyn super::RecordControl>,
    op: &super::protocol::Op,
) -> Result<Value, OpError> {
    use super::protocol::Op;
    let recorder = recorder.ok_or_else(|| {
        OpError::new(
            code::RECORDING_OFF,
            "recording is off: no [record] roots are configured",
        )
    })?;
    match op {
        Op::RecordStart(start) => recorder.start(start),
        Op::RecordStatus { recording } => recorder.status(recording.as_deref()),
        Op::RecordStop(stop) => {
            let mut closed = recorder.closed(stop.recording.as_deref());
            let answer = recorder.stop(stop.recording.as_deref())?;
            if stop.wait {
                let waited = tokio::time::timeout(RECORD_STOP_WAIT, closed.wait_for(|c| *c)).await;
                if waited.is_err() {
                    return Err(OpError::new(
                        code::TIMEOUT,
                        format!(
                            "the files were not closed within {} s",
                            RECORD_STOP_WAIT.as_secs()
                        ),
                    ));
                }
                return recorder.status(stop.recording.as_deref());
            }
            Ok(answer)
        }
        other => Err(OpError::new(
            code::INTERNAL,
            format!("{} is not a recording op", other.name()),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::protocol::ParamValue;

    #[test]
    fn names_resolve_once_each() {
        assert_eq!(resolve_names(&["expos".into()]).unwrap()[0].id, p::EXPOS);
        let e = resolve_names(&["EXPOS".into(), "141".into()]).unwrap_err();
        assert_eq!(e.code, code::BAD_REQUEST);
        assert_eq!(
            resolve_names(&["NOPE".into()]).unwrap_err().code,
            code::UNKNOWN_PARAMETER
        );
        assert_eq!(resolve_names(&[]).unwrap().len(), PAST_PARAMS.len());
        let set = SetRequest {
            ports: vec![0],
            frame: FrameSpec::Asap,
            params: vec![
                (
                    "EXPOS".into(),
                    ParamValue {
                        value: 1,
                        bits: None,
                    },
                ),
                (
                    "expos".into(),
                    ParamValue {
                        value: 2,
                        bits: None,
                    },
                ),
            ],
            force_new: false,
            just_this_frame: false,
        };
        assert_eq!(writes_of(&set).unwrap_err().code, code::BAD_REQUEST);
    }

    #[test]
    fn the_table_lists_ranges_and_units() {
        let table = param_table(false);
        let rows = table["params"].as_array().unwrap();
        let expos = rows.iter().find(|r| r["name"] == "EXPOS").unwrap();
        assert_eq!(expos["unit"], "µs");
        assert!(expos["max"].as_u64().unwrap() > 0);
        assert!(rows.len() < param_table(true)["params"].as_array().unwrap().len());
    }

    use crate::camera::{CameraSetup, FrameThread, NoHooks};
    use crate::sim::{ClockMode, SimConfig, Simulator};

    /// Two ports of a stepped simulator at frame 100, their frame thread, and the link to it.
    struct Bench {
        _sim: Simulator,
        _frame_thread: FrameThread,
        link: std::sync::Arc<CameraLink>,
    }

    fn ports() -> Bench {
        let sim = Simulator::new(SimConfig {
            ports: 2,
            clock: ClockMode::Stepped,
            initial_period_ns: 10_000_000,
            circbuf_bytes: 1 << 16,
        })
        .unwrap();
        for _ in 0..100 {
            sim.step();
        }
        let setup = CameraSetup {
            ports: 2,
            fps: 100.0,
            initial: vec![(p::COMPRESSOR_RUN, 0)],
        };
        let (frame_thread, camera) =
            FrameThread::start_with(sim.hardware(), &setup, Box::new(NoHooks)).unwrap();
        Bench {
            _sim: sim,
            _frame_thread: frame_thread,
            link: CameraLink::start(camera).unwrap(),
        }
    }

    fn expos(value: u32, frame: FrameSpec, ports: &[usize]) -> SetRequest {
        SetRequest {
            ports: ports.to_vec(),
            frame,
            params: vec![("EXPOS".into(), ParamValue { value, bits: None })],
            force_new: false,
            just_this_frame: false,
        }
    }

    async fn value_at(link: &CameraLink, port: usize, frame: FrameSpec) -> Value {
        let get = GetRequest {
            port,
            frame,
            names: vec!["EXPOS".into()],
        };
        super::get(link, &get).await.unwrap()["values"]["EXPOS"].clone()
    }

    #[tokio::test]
    async fn sets_land_on_their_frame_or_fail_whole() {
        let bench = ports();
        let link = &*bench.link;
        let done = set(link, &expos(2500, FrameSpec::Ahead(5), &[0]))
            .await
            .unwrap();
        assert_eq!(done["frame"], json!(105));
        assert_eq!(
            value_at(link, 0, FrameSpec::Absolute(105)).await,
            json!(2500)
        );
        assert_ne!(
            value_at(link, 0, FrameSpec::Absolute(104)).await,
            json!(2500)
        );
        // "asap" moves to the earliest frame the exposure's latency allows.
        let asap = set(link, &expos(2600, FrameSpec::Asap, &[1]))
            .await
            .unwrap();
        let frame = asap["frame"].as_u64().unwrap() as u32;
        assert!(frame > 101, "{asap}");
        let late = set(link, &expos(1, FrameSpec::Absolute(frame - 1), &[1]))
            .await
            .unwrap_err();
        assert_eq!(
            (late.code, &late.details["earliest"]),
            (code::TOO_LATE, &json!(frame))
        );
        // Several ports: one refusal (port 1 too late) leaves both untouched.
        let both = set(link, &expos(2700, FrameSpec::Absolute(frame - 1), &[0, 1])).await;
        assert_eq!(both.unwrap_err().code, code::TOO_LATE);
        assert_ne!(
            value_at(link, 0, FrameSpec::Absolute(frame - 1)).await,
            json!(2700)
        );
        let both = set(link, &expos(2700, FrameSpec::Ahead(8), &[0, 1]))
            .await
            .unwrap();
        assert_eq!(both["ports"].as_array().unwrap().len(), 2);
        assert_eq!(value_at(link, 1, FrameSpec::Ahead(8)).await, json!(2700));
        assert_eq!(
            set(link, &expos(1, FrameSpec::Ahead(5), &[2]))
                .await
                .unwrap_err()
                .code,
            code::NO_SUCH_PORT
        );
    }

    #[tokio::test]
    async fn frames_before_the_first_are_not_in_the_past() {
        let bench = ports();
        // Start-up saves the first frame several times; the frame before it was never kept.
        let get = GetRequest {
            port: 0,
            frame: FrameSpec::Behind(1),
            names: vec!["EXPOS".into()],
        };
        assert_eq!(
            super::get(&bench.link, &get).await.unwrap_err().code,
            code::NO_LONGER_AVAILABLE
        );
        let now = super::get(
            &bench.link,
            &GetRequest {
                frame: FrameSpec::Now,
                ..get
            },
        )
        .await
        .unwrap();
        assert_eq!(now["frame"], json!(100));
    }

    #[test]
    fn txn_errors_keep_their_details() {
        let e = txn_error(
            1,
            TxnError::TooLate {
                frame: FrameNo(10),
                earliest: FrameNo(12),
            },
        );
        assert_eq!(
            (e.code, &e.details["earliest"]),
            (code::TOO_LATE, &json!(12))
        );
        assert_eq!(e.body()["port"], json!(1));
    }
}
