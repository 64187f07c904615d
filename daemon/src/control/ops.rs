//! What the control operations do, transport-independent: the socket server and the HTTP
//! routes both call these with a parsed request and send back the JSON they return.
//!
//! They translate between the protocol's names and framepars' typed API — parameter names to
//! ids, frame specs to frames, [`TxnError`]/[`GetError`] to stable error codes — and hold a
//! port's lock only for one framepars call, so a client never holds up the frame thread for
//! longer than framepars itself would.

use std::sync::Arc;

use serde_json::{Map, Value, json};

use super::protocol::{FrameSpec, GetRequest, SetRequest, WaitRequest, code};
use crate::framepars::params::{FUNCTIONS, ParamDef, ParamTable, Valid, p};
use crate::framepars::past::{PAST_PARAMS, PastError};
use crate::framepars::waiters::FrameClock;
use crate::framepars::{
    Applied, BitField, FrameParams, GetError, MAX_FUTURE_FRAMES, ParamWrite, PortHandle,
    PortParams, Sequencers, TargetFrame, TxnError,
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
            .with("frame", frame)
            .with("earliest", earliest),
        TxnError::TooEarly {
            frame,
            current,
            max_ahead,
        } => OpError::new(code::TOO_EARLY, message)
            .with("frame", frame)
            .with("current", current)
            .with("max_ahead", max_ahead),
        TxnError::UnknownParameter(name) => {
            OpError::new(code::UNKNOWN_PARAMETER, message).with("name", name)
        }
        TxnError::ReadOnly { name } => OpError::new(code::READ_ONLY, message).with("name", name),
        TxnError::OutOfRange { name, value, valid } => OpError::new(code::OUT_OF_RANGE, message)
            .with("name", name)
            .with("value", value)
            .with("valid", valid),
        TxnError::BadBitField { start, width } => OpError::new(code::BAD_REQUEST, message)
            .with("start", start)
            .with("width", width),
        TxnError::TooManyWrites { .. } => OpError::new(code::BAD_REQUEST, message),
        TxnError::QueueFull { max, .. } => OpError::new(code::QUEUE_FULL, message).with("max", max),
        TxnError::Hardware(_) => OpError::new(code::HARDWARE, message),
    };
    error.with("port", port)
}

fn get_error(port: usize, e: GetError) -> OpError {
    let message = format!("port {port}: {e}");
    let error = match e {
        GetError::UnknownParameter(name) => {
            OpError::new(code::UNKNOWN_PARAMETER, message).with("name", name)
        }
        GetError::Past(PastError::NoLongerAvailable { frame, oldest }) => {
            OpError::new(code::NO_LONGER_AVAILABLE, message)
                .with("frame", frame)
                .with("oldest", oldest)
        }
        GetError::Past(PastError::NotYet { frame, current }) => {
            OpError::new(code::TOO_EARLY, message)
                .with("frame", frame)
                .with("current", current)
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

/// A port's handle, or `no_such_port`.
pub fn port_handle<S: Sequencers>(
    params: &FrameParams<S>,
    port: usize,
) -> Result<&PortHandle<S>, OpError> {
    params.port(port).ok_or_else(|| {
        OpError::new(
            code::NO_SUCH_PORT,
            format!(
                "port {port} does not exist (ports 0..{} run)",
                params.ports.len()
            ),
        )
        .with("port", port)
    })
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
        });
    }
    Ok(writes)
}

fn target_of(frame: FrameSpec) -> Result<TargetFrame, OpError> {
    match frame {
        FrameSpec::Absolute(n) => Ok(TargetFrame::Absolute(n)),
        FrameSpec::Ahead(n) => Ok(TargetFrame::Relative(n)),
        // "asap" starts at the next frame and moves to the earliest one the writes can reach.
        FrameSpec::Asap => Ok(TargetFrame::Relative(1)),
        FrameSpec::Behind(_) | FrameSpec::Now => Err(OpError::new(
            code::BAD_REQUEST,
            "past and current frames cannot change",
        )),
    }
}

/// Attempts of an "asap" transaction: the earliest frame may move on while it is computed.
const ASAP_ATTEMPTS: usize = 4;

/// Applies (or only checks, with `apply = false`) a transaction on a locked port, moving an
/// "asap" transaction to the earliest frame it can reach.
fn run_on_port<S: Sequencers>(
    port: &mut PortParams<S>,
    frame: FrameSpec,
    writes: &[ParamWrite],
    apply: bool,
) -> Result<Applied, TxnError> {
    let mut target = match target_of(frame) {
        Ok(t) => t,
        // Unreachable: the parser refuses these for set.
        Err(_) => return Err(TxnError::Hardware("invalid target frame".into())),
    };
    let mut attempts = 0;
    loop {
        let result = if apply {
            port.apply(target, writes)
        } else {
            port.check(target, writes)
                .map(|frame| Applied::InRing { frame })
        };
        match result {
            Err(TxnError::TooLate { earliest, .. })
                if frame == FrameSpec::Asap && attempts < ASAP_ATTEMPTS =>
            {
                attempts += 1;
                target = TargetFrame::Absolute(earliest);
            }
            other => return other,
        }
    }
}

fn applied_json(port: usize, applied: Applied) -> Value {
    json!({
        "port": port,
        "frame": applied.frame(),
        "queued": matches!(applied, Applied::Queued { .. }),
    })
}

/// `set`: the transaction on each listed port — all of them or none.
///
/// With several ports, all their locks are taken (in port order, so two transactions cannot
/// deadlock), each port's transaction is checked, and only then applied. Only a frame sync
/// arriving between a port's check and its apply can make the apply fail (`partial`, listing
/// the ports already applied); a single port's transaction is always all-or-nothing.
pub fn set<S: Sequencers>(params: &FrameParams<S>, set: &SetRequest) -> Result<Value, OpError> {
    let writes = writes_of(set)?;
    let handles = set
        .ports
        .iter()
        .map(|&p| port_handle(params, p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut locked: Vec<_> = handles.iter().map(|h| h.lock()).collect();
    let ports = &set.ports;
    let mut applied = Vec::with_capacity(ports.len());
    if let ([port], [only]) = (ports.as_slice(), locked.as_mut_slice()) {
        let result =
            run_on_port(&mut **only, set.frame, &writes, true).map_err(|e| txn_error(*port, e))?;
        applied.push((*port, result));
    } else {
        let mut frames = Vec::with_capacity(ports.len());
        for (&port, guard) in ports.iter().zip(locked.iter_mut()) {
            let checked = run_on_port(&mut **guard, set.frame, &writes, false)
                .map_err(|e| txn_error(port, e))?;
            frames.push(checked.frame());
        }
        for ((&port, guard), frame) in ports.iter().zip(locked.iter_mut()).zip(frames) {
            match guard.apply(TargetFrame::Absolute(frame), &writes) {
                Ok(result) => applied.push((port, result)),
                Err(e) => {
                    let cause = txn_error(port, e);
                    let done: Vec<Value> =
                        applied.iter().map(|&(p, a)| applied_json(p, a)).collect();
                    return Err(OpError::new(
                        code::PARTIAL,
                        format!(
                            "applied to {} of {} ports; then {}",
                            done.len(),
                            ports.len(),
                            cause.message
                        ),
                    )
                    .with("applied", done)
                    .with("cause", Value::Object(cause.body())));
                }
            }
        }
    }
    drop(locked);
    let first = applied.first().map(|&(_, a)| a.frame()).unwrap_or(0);
    Ok(json!({
        "frame": first,
        "ports": applied.iter().map(|&(p, a)| applied_json(p, a)).collect::<Vec<_>>(),
    }))
}

/// `get`: values of parameters at a frame (past frames from the past ring, the current and
/// future frames from the ring and the pending queue).
pub fn get<S: Sequencers>(params: &FrameParams<S>, get: &GetRequest) -> Result<Value, OpError> {
    let defs = resolve_names(&get.names)?;
    let ids: Vec<_> = defs.iter().map(|d| d.id).collect();
    let handle = port_handle(params, get.port)?;
    let port = handle.lock();
    let this = port.this_frame();
    let frame = match get.frame {
        FrameSpec::Absolute(n) => n,
        FrameSpec::Ahead(n) => this.wrapping_add(n),
        FrameSpec::Behind(n) => this.wrapping_sub(n),
        FrameSpec::Now => this,
        FrameSpec::Asap => {
            return Err(OpError::new(
                code::BAD_REQUEST,
                "get: \"asap\" only applies to set",
            ));
        }
    };
    let ahead = frame.wrapping_sub(this) as i32 as i64;
    let too_far = match get.frame {
        FrameSpec::Ahead(n) => n > MAX_FUTURE_FRAMES,
        _ => ahead > MAX_FUTURE_FRAMES as i64,
    };
    if too_far {
        return Err(OpError::new(
            code::TOO_EARLY,
            format!(
                "port {}: frame {frame} is more than {MAX_FUTURE_FRAMES} frames after the current frame {this}",
                get.port
            ),
        )
        .with("frame", frame)
        .with("current", this)
        .with("max_ahead", MAX_FUTURE_FRAMES)
        .with("port", get.port));
    }
    let values = port.get(frame, &ids).map_err(|e| get_error(get.port, e))?;
    let timestamp = (ahead <= 0)
        .then(|| port.past(frame).ok().map(|past| past.timestamp_us))
        .flatten();
    drop(port);
    let mut named = Map::new();
    for (def, value) in defs.iter().zip(values) {
        named.insert(def.name.clone(), Value::from(value));
    }
    let mut reply = json!({
        "port": get.port,
        "frame": frame,
        "current": this,
        "values": named,
    });
    if let (Some(ts), Some(obj)) = (timestamp, reply.as_object_mut()) {
        obj.insert("timestamp_us".into(), Value::from(ts));
    }
    Ok(reply)
}

/// `wait`: the clock to wait on and the frame to wait for.
pub fn wait_target(
    params: &FrameParams<impl Sequencers>,
    wait: &WaitRequest,
) -> Result<(Arc<FrameClock>, u32), OpError> {
    let handle = port_handle(params, wait.port)?;
    let now = handle.clock.now().frame;
    let too_early = |target: u32| {
        OpError::new(
            code::TOO_EARLY,
            format!(
                "port {}: frame {target} is more than {MAX_FUTURE_FRAMES} frames after the current frame {now}",
                wait.port
            ),
        )
        .with("frame", target)
        .with("current", now)
        .with("max_ahead", MAX_FUTURE_FRAMES)
        .with("port", wait.port)
    };
    let target = match wait.frame {
        FrameSpec::Absolute(n) => n,
        FrameSpec::Ahead(n) if n <= MAX_FUTURE_FRAMES => now.wrapping_add(n),
        FrameSpec::Ahead(n) => return Err(too_early(now.wrapping_add(n))),
        _ => {
            return Err(OpError::new(
                code::BAD_REQUEST,
                "wait: frame must be a frame number or \"+N\"",
            ));
        }
    };
    if target.wrapping_sub(now) as i32 as i64 > MAX_FUTURE_FRAMES as i64 {
        return Err(too_early(target));
    }
    Ok((handle.clock.clone(), target))
}

/// The settings in effect for a past frame (for frame events): its timestamp and the values
/// of `defs` (which must be parameters kept for past frames), or `None` if no longer kept.
pub fn frame_settings(
    handle: &PortHandle<impl Sequencers>,
    frame: u32,
    defs: &[&'static ParamDef],
) -> Option<(u64, Map<String, Value>)> {
    let past = handle.lock().past(frame).ok()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::protocol::ParamValue;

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

    use crate::framepars::recorder::Recorder;

    /// Two ports on recorders (no hardware), at frame 100.
    fn ports() -> FrameParams<Recorder> {
        FrameParams {
            ports: (0..2)
                .map(|port| {
                    let mut params = PortParams::new(Recorder::new(port, 100, false), 100);
                    params.program_all();
                    PortHandle::new(params)
                })
                .collect(),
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

    fn value_at(params: &FrameParams<Recorder>, port: usize, frame: FrameSpec) -> Value {
        let get = GetRequest {
            port,
            frame,
            names: vec!["EXPOS".into()],
        };
        get_values(params, &get)
    }

    fn get_values(params: &FrameParams<Recorder>, get: &GetRequest) -> Value {
        super::get(params, get).unwrap()["values"]["EXPOS"].clone()
    }

    #[test]
    fn sets_land_on_their_frame_or_fail_whole() {
        let params = ports();
        let done = set(&params, &expos(2500, FrameSpec::Ahead(5), &[0])).unwrap();
        assert_eq!(done["frame"], json!(105));
        assert_eq!(value_at(&params, 0, FrameSpec::Absolute(105)), json!(2500));
        assert_ne!(value_at(&params, 0, FrameSpec::Absolute(104)), json!(2500));
        // "asap" moves to the earliest frame the exposure's latency allows.
        let asap = set(&params, &expos(2600, FrameSpec::Asap, &[1])).unwrap();
        let frame = asap["frame"].as_u64().unwrap() as u32;
        assert!(frame > 101, "{asap}");
        let late = set(&params, &expos(1, FrameSpec::Absolute(frame - 1), &[1])).unwrap_err();
        assert_eq!(
            (late.code, &late.details["earliest"]),
            (code::TOO_LATE, &json!(frame))
        );
        // Several ports: one refusal (port 1 too late) leaves both untouched.
        let both = set(
            &params,
            &expos(2700, FrameSpec::Absolute(frame - 1), &[0, 1]),
        );
        assert_eq!(both.unwrap_err().code, code::TOO_LATE);
        assert_ne!(
            value_at(&params, 0, FrameSpec::Absolute(frame - 1)),
            json!(2700)
        );
        let both = set(&params, &expos(2700, FrameSpec::Ahead(8), &[0, 1])).unwrap();
        assert_eq!(both["ports"].as_array().unwrap().len(), 2);
        assert_eq!(value_at(&params, 1, FrameSpec::Ahead(8)), json!(2700));
        assert_eq!(
            set(&params, &expos(1, FrameSpec::Ahead(5), &[2]))
                .unwrap_err()
                .code,
            code::NO_SUCH_PORT
        );
    }

    #[test]
    fn frames_before_the_first_are_not_in_the_past() {
        let params = ports();
        // Start-up saves the first frame several times; the frame before it was never kept.
        let get = GetRequest {
            port: 0,
            frame: FrameSpec::Behind(1),
            names: vec!["EXPOS".into()],
        };
        assert_eq!(
            super::get(&params, &get).unwrap_err().code,
            code::NO_LONGER_AVAILABLE
        );
        let now = super::get(
            &params,
            &GetRequest {
                frame: FrameSpec::Now,
                ..get
            },
        )
        .unwrap();
        assert_eq!(now["frame"], json!(100));
    }

    #[test]
    fn txn_errors_keep_their_details() {
        let e = txn_error(
            1,
            TxnError::TooLate {
                frame: 10,
                earliest: 12,
            },
        );
        assert_eq!(
            (e.code, &e.details["earliest"]),
            (code::TOO_LATE, &json!(12))
        );
        assert_eq!(e.body()["port"], json!(1));
    }
}
