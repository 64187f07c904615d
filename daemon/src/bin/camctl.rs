//! `camctl`: the command-line client of camd's control socket.
//!
//! ```text
//! camctl set -p 0 -f +3 EXPOS=2000 WOI_WIDTH=1296
//! camctl get -p 0 EXPOS
//! camctl wait -p 0 +10
//! camctl watch
//! camctl params
//! camctl --zenoh tcp/camera:7447 --token … set -f +3 EXPOS=2000
//! ```
//!
//! Each error class has its own exit code (`camd::control::client::exit`), and `--json` prints
//! the daemon's answers (and errors) as JSON for scripts.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use serde_json::{Map, Value, json};

use camd::control::client::{self, Client, ClientError, exit};

#[derive(Debug, Parser)]
#[command(
    name = "camctl",
    version,
    about = "Frame-accurate control of camd over its control socket",
    after_help = "Exit codes: 0 ok, 2 usage, 3 connection, 4 bad request, 5 unknown parameter, \
        6 invalid value (out of range, read-only), 7 too late, 8 too early, 9 not available, \
        10 busy, 11 timeout, 12 unauthorized, 13 camera error, 1 other."
)]
struct Cli {
    /// Control socket [default: $CAMD_CONTROL_SOCKET, else /run/camd/control.sock if it
    /// exists, else the simulator's default in $XDG_RUNTIME_DIR or the temporary directory].
    #[arg(long, value_name = "PATH", global = true)]
    socket: Option<PathBuf>,
    /// Connect over TCP instead (needs --token).
    #[arg(long, value_name = "ADDR", global = true, conflicts_with = "socket")]
    tcp: Option<SocketAddr>,
    /// Connect over Zenoh instead, to this endpoint (a router, or camd as a peer), and send
    /// the requests to camd's control queryable.
    #[arg(long, value_name = "ENDPOINT", global = true, conflicts_with_all = ["socket", "tcp"])]
    zenoh: Option<String>,
    /// The control queryable's key over Zenoh: <domain>/<namespace>/control.
    #[arg(
        long,
        value_name = "KEY",
        global = true,
        default_value = "0/camd/control"
    )]
    zenoh_key: String,
    /// Token sent with every request (required over TCP, and for writes over Zenoh).
    #[arg(long, value_name = "TOKEN", global = true)]
    token: Option<String>,
    /// Print the daemon's answers as JSON (one object per line).
    #[arg(long, global = true)]
    json: bool,
    /// Longest wait for an answer, seconds (wait and watch wait as long as they need).
    #[arg(long, value_name = "SECS", default_value_t = 30.0, global = true)]
    timeout: f64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Set parameters on a frame, all or none: NAME=VALUE (decimal or 0x hex).
    Set {
        /// Port(s); several -p apply the same transaction to each.
        #[arg(short, long = "port", value_name = "PORT", default_values_t = [0])]
        ports: Vec<u8>,
        /// Frame: N, +N (frames from now) or asap.
        #[arg(
            short,
            long,
            value_name = "FRAME",
            default_value = "asap",
            allow_hyphen_values = true
        )]
        frame: String,
        /// Count as a change even if a value is unchanged (re-runs its functions).
        #[arg(long)]
        force_new: bool,
        /// Only this frame: later frames keep their values.
        #[arg(long)]
        just_this_frame: bool,
        #[arg(value_name = "NAME=VALUE", required = true)]
        assignments: Vec<String>,
    },
    /// Read parameters at a frame (N, +N, -N or now; past frames keep a subset).
    Get {
        #[arg(short, long, default_value_t = 0)]
        port: u8,
        #[arg(
            short,
            long,
            value_name = "FRAME",
            default_value = "now",
            allow_hyphen_values = true
        )]
        frame: String,
        /// Parameter names [default: the ones kept for past frames].
        names: Vec<String>,
    },
    /// Wait until a frame (N or +N) has started.
    Wait {
        #[arg(short, long, default_value_t = 0)]
        port: u8,
        #[arg(value_name = "FRAME")]
        frame: String,
        /// Give up after this many milliseconds (exit code 11).
        #[arg(long, value_name = "MS")]
        timeout_ms: Option<u64>,
    },
    /// Print frame events (and image-ready events with --images) as they happen.
    Watch {
        /// Ports [default: all].
        #[arg(short, long = "port", value_name = "PORT")]
        ports: Vec<u8>,
        /// Also image-ready events.
        #[arg(long)]
        images: bool,
        /// Stop after this many frame events.
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        /// Parameters to show with each frame [default: those kept for past frames].
        names: Vec<String>,
    },
    /// The parameter table: names, units, ranges, defaults.
    Params {
        /// Include the 255 further sensor-register shadows.
        #[arg(long)]
        all: bool,
    },
    /// The daemon's status.
    Status,
    /// Recording to files under the daemon's [record] roots.
    Record {
        #[command(subcommand)]
        action: RecordAction,
    },
}

#[derive(Debug, Subcommand)]
enum RecordAction {
    /// Record ports into DIR (under the root) from a frame that may be in the past.
    Start {
        /// Port(s) [default: all].
        #[arg(short, long = "port", value_name = "PORT")]
        ports: Vec<u8>,
        /// The configured root to record under [default: the first].
        #[arg(long, value_name = "NAME")]
        root: Option<String>,
        /// Directory under the root [default: one named after the time].
        #[arg(long, value_name = "DIR")]
        dir: Option<String>,
        /// First frame: N, now, +N, -N (frames before the newest) or -Ss (seconds before).
        #[arg(
            long,
            value_name = "FRAME",
            default_value = "now",
            allow_hyphen_values = true
        )]
        from: String,
        /// Record this many frame numbers.
        #[arg(long, value_name = "N", conflicts_with_all = ["last_frame", "duration"])]
        frames: Option<u64>,
        /// Record up to and including this frame.
        #[arg(long, value_name = "FRAME", conflicts_with = "duration")]
        last_frame: Option<u32>,
        /// Record this many seconds (by frame timestamps).
        #[arg(long, value_name = "SECS")]
        duration: Option<f64>,
        /// Roll over to a new file before one grows past this many MiB.
        #[arg(long, value_name = "MIB")]
        max_file_mib: Option<u64>,
    },
    /// End recordings (every running one without a name) after the newest frame.
    Stop {
        recording: Option<String>,
        /// Return once the files are closed.
        #[arg(long)]
        wait: bool,
    },
    /// Recordings and their ports: frames written, skipped, dropped; files.
    Status { recording: Option<String> },
}

fn default_socket() -> PathBuf {
    if let Some(path) = std::env::var_os("CAMD_CONTROL_SOCKET") {
        return PathBuf::from(path);
    }
    let camera = camd::config::default_control_socket(camd::hw::BackendKind::Hw);
    if camera.exists() {
        return camera;
    }
    camd::config::default_control_socket(camd::hw::BackendKind::Sim)
}

/// `NAME=VALUE` with a decimal or 0x-hex 32-bit value.
fn assignment(text: &str) -> Result<(String, u32), String> {
    let (name, value) = text
        .split_once('=')
        .ok_or_else(|| format!("'{text}' is not NAME=VALUE"))?;
    let value = value.trim();
    let parsed = match value
        .strip_prefix("0x")
        .or_else(|| value.strip_prefix("0X"))
    {
        Some(hex) => u32::from_str_radix(hex, 16),
        None => value.parse::<u32>(),
    };
    let value = parsed.map_err(|_| {
        format!(
            "value of {name} must be a 32-bit unsigned integer (decimal or 0x hex), got '{value}'"
        )
    })?;
    Ok((name.trim().to_string(), value))
}

/// The protocol's frame value: a number stays a number, the rest is sent as text.
fn frame_value(text: &str) -> Value {
    match text.parse::<u32>() {
        Ok(n) if !text.starts_with('+') => Value::from(n),
        _ => Value::from(text),
    }
}

struct Output {
    json: bool,
}

impl Output {
    fn json_line(&self, value: &Value) {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{value}");
        let _ = out.flush();
    }

    /// A result as one JSON line (`--json`) or indented JSON.
    fn pretty(&self, value: &Value) {
        if self.json {
            self.json_line(value);
        } else {
            println!(
                "{}",
                serde_json::to_string_pretty(value).unwrap_or_default()
            );
        }
    }

    fn error(&self, e: &ClientError) -> ExitCode {
        if let (true, ClientError::Daemon { body, .. }) = (self.json, e) {
            self.json_line(body);
        }
        let detail = match e {
            ClientError::Daemon { body, .. } => match body.get("earliest") {
                Some(earliest) => format!(" (earliest possible frame: {earliest})"),
                None => String::new(),
            },
            _ => String::new(),
        };
        eprintln!("camctl: error: {e}{detail}");
        ExitCode::from(e.exit_code())
    }
}

fn print_values(values: &Value) {
    if let Some(map) = values.as_object() {
        for (name, value) in map {
            println!("{name}={value}");
        }
    }
}

/// camd's control queryable over a Zenoh session: one query per request, one camera's answer.
struct ZenohControl {
    session: zenoh::Session,
    key: String,
    token: Option<String>,
    next_id: u64,
    timeout: Duration,
}

fn zenoh_error(e: zenoh::Error) -> ClientError {
    ClientError::Io(std::io::Error::other(e.to_string()))
}

impl ZenohControl {
    fn connect(cli: &Cli, endpoint: &str, timeout: Duration) -> Result<Self, ClientError> {
        let mut config = zenoh::Config::default();
        let endpoints = serde_json::to_string(&[endpoint]).unwrap_or_default();
        for (key, value) in [
            ("mode", "\"client\""),
            ("connect/endpoints", endpoints.as_str()),
            ("scouting/multicast/enabled", "false"),
        ] {
            config
                .insert_json5(key, value)
                .map_err(|e| ClientError::Daemon {
                    code: "bad_request".into(),
                    message: format!("--zenoh {endpoint}: {e}"),
                    body: json!({"error": "bad_request", "message": e.to_string()}),
                })?;
        }
        let session = zenoh::Wait::wait(zenoh::open(config)).map_err(zenoh_error)?;
        Ok(ZenohControl {
            session,
            key: cli.zenoh_key.clone(),
            token: cli.token.clone(),
            next_id: 1,
            timeout,
        })
    }

    fn call(&mut self, op: &str, fields: Value) -> Result<Value, ClientError> {
        let id = self.next_id;
        self.next_id += 1;
        let request = client::request(id, op, fields, self.token.as_deref())?;
        let replies = zenoh::Wait::wait(
            self.session
                .get(self.key.as_str())
                .payload(request)
                .timeout(self.timeout),
        )
        .map_err(zenoh_error)?;
        let mut answers = Vec::new();
        while let Ok(reply) = replies.recv() {
            let sample = reply.result().map_err(|e| {
                ClientError::BadReply(e.payload().try_to_string().unwrap_or_default().into_owned())
            })?;
            let bytes = sample.payload().to_bytes();
            answers.push(
                serde_json::from_slice::<Value>(&bytes)
                    .map_err(|e| ClientError::BadReply(e.to_string()))?,
            );
        }
        match answers.len() {
            0 => Err(ClientError::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!(
                    "no camera answered on {} within {:?}",
                    self.key, self.timeout
                ),
            ))),
            1 => client::into_result(answers.remove(0)),
            n => Err(ClientError::BadReply(format!(
                "{n} cameras answered on {}; camctl drives one (a key without wildcards)",
                self.key
            ))),
        }
    }
}

/// Where camctl's requests go.
enum Link {
    Socket(Client),
    Zenoh(ZenohControl),
}

impl Link {
    fn call(&mut self, op: &str, fields: Value) -> Result<Value, ClientError> {
        match self {
            Link::Socket(client) => client.call(op, fields),
            Link::Zenoh(zenoh) => zenoh.call(op, fields),
        }
    }
}

fn run(cli: &Cli, out: &Output) -> Result<(), ClientError> {
    let timeout = Duration::from_secs_f64(cli.timeout.clamp(0.001, 86_400.0));
    let waits = matches!(
        cli.command,
        Command::Wait { .. }
            | Command::Watch { .. }
            | Command::Record {
                action: RecordAction::Stop { wait: true, .. }
            }
    );
    let mut client = match (&cli.zenoh, cli.tcp) {
        (Some(endpoint), _) => {
            // A wait's query lasts until its frame.
            let patience = if waits {
                Duration::from_secs(86_400)
            } else {
                timeout
            };
            Link::Zenoh(ZenohControl::connect(cli, endpoint, patience)?)
        }
        (None, Some(addr)) => Link::Socket(Client::connect_tcp(addr, cli.token.clone())?),
        (None, None) => Link::Socket(
            Client::connect_unix(&cli.socket.clone().unwrap_or_else(default_socket))?
                .with_token(cli.token.clone()),
        ),
    };
    if let Link::Socket(socket) = &client {
        socket.set_read_timeout((!waits).then_some(timeout))?;
    }
    match &cli.command {
        Command::Set {
            ports,
            frame,
            force_new,
            just_this_frame,
            assignments,
        } => {
            let mut params = Map::new();
            for text in assignments {
                let (name, value) = assignment(text).map_err(|message| ClientError::Daemon {
                    code: "bad_request".into(),
                    message: message.clone(),
                    body: json!({"error": "bad_request", "message": message}),
                })?;
                params.insert(name, Value::from(value));
            }
            let result = client.call(
                "set",
                json!({
                    "ports": ports,
                    "frame": frame_value(frame),
                    "params": params,
                    "options": {"force_new": force_new, "just_this_frame": just_this_frame},
                }),
            )?;
            if out.json {
                out.json_line(&result);
            } else {
                for applied in result["ports"].as_array().into_iter().flatten() {
                    let queued = if applied["queued"] == true {
                        " (queued)"
                    } else {
                        ""
                    };
                    println!(
                        "port {}: frame {}{queued}",
                        applied["port"], applied["frame"]
                    );
                }
            }
        }
        Command::Get { port, frame, names } => {
            let result = client.call(
                "get",
                json!({"port": port, "frame": frame_value(frame), "names": names}),
            )?;
            if out.json {
                out.json_line(&result);
            } else {
                println!("# port {} frame {}", result["port"], result["frame"]);
                print_values(&result["values"]);
            }
        }
        Command::Wait {
            port,
            frame,
            timeout_ms,
        } => {
            let mut fields = json!({"port": port, "frame": frame_value(frame)});
            if let (Some(ms), Some(obj)) = (timeout_ms, fields.as_object_mut()) {
                obj.insert("timeout_ms".into(), Value::from(*ms));
            }
            let result = client.call("wait", fields)?;
            if out.json {
                out.json_line(&result);
            } else {
                let us = result["timestamp_us"].as_u64().unwrap_or(0);
                println!(
                    "frame {} at {}.{:06}",
                    result["frame"],
                    us / 1_000_000,
                    us % 1_000_000
                );
            }
        }
        Command::Watch {
            ports,
            images,
            count,
            names,
        } => {
            let mut events = vec!["frame"];
            if *images {
                events.push("image");
            }
            let mut fields = json!({"events": events, "names": names});
            if !ports.is_empty() {
                fields["ports"] = json!(ports);
            }
            let Link::Socket(client) = &mut client else {
                return Err(ClientError::Daemon {
                    code: "bad_request".into(),
                    message: "watch needs the control socket; over Zenoh, subscribe to the topics"
                        .into(),
                    body: json!({"error": "bad_request"}),
                });
            };
            client.call("subscribe", fields)?;
            let mut frames = 0u64;
            while count.is_none_or(|n| frames < n) {
                let event = client.next_message()?;
                if out.json {
                    out.json_line(&event);
                } else {
                    print_event(&event);
                }
                if event["event"] == "frame" {
                    frames += 1;
                }
            }
        }
        Command::Params { all } => {
            let result = client.call("params", json!({"all": all}))?;
            if out.json {
                out.json_line(&result);
            } else {
                print_table(&result);
            }
        }
        Command::Record { action } => {
            let (op, fields) = record_request(action);
            out.pretty(&client.call(op, fields)?);
        }
        Command::Status => out.pretty(&client.call("status", Value::Null)?),
    }
    Ok(())
}

/// The op and fields of a `camctl record ...`.
fn record_request(action: &RecordAction) -> (&'static str, Value) {
    match action {
        RecordAction::Start {
            ports,
            root,
            dir,
            from,
            frames,
            last_frame,
            duration,
            max_file_mib,
        } => {
            let mut fields = Map::new();
            if !ports.is_empty() {
                fields.insert("ports".into(), json!(ports));
            }
            let from = if from.ends_with('s') {
                Value::from(from.as_str())
            } else {
                frame_value(from)
            };
            fields.insert("from".into(), from);
            let optional = [
                ("root", root.clone().map(Value::from)),
                ("dir", dir.clone().map(Value::from)),
                ("frames", frames.map(Value::from)),
                ("last_frame", last_frame.map(Value::from)),
                (
                    "duration_ms",
                    duration.map(|s| Value::from((s * 1000.0).round().max(0.0) as u64)),
                ),
                ("max_file_bytes", max_file_mib.map(|m| Value::from(m << 20))),
            ];
            for (key, value) in optional {
                if let Some(value) = value {
                    fields.insert(key.into(), value);
                }
            }
            ("record_start", Value::Object(fields))
        }
        RecordAction::Stop { recording, wait } => {
            let mut fields = json!({"wait": wait});
            if let Some(id) = recording {
                fields["recording"] = id.as_str().into();
            }
            ("record_stop", fields)
        }
        RecordAction::Status { recording } => (
            "record_status",
            recording
                .as_ref()
                .map_or(json!({}), |id| json!({"recording": id})),
        ),
    }
}

fn print_event(event: &Value) {
    let mut stdout = std::io::stdout().lock();
    let _ = match event["event"].as_str() {
        Some("frame") => {
            let settings: Vec<String> = event["settings"]
                .as_object()
                .into_iter()
                .flatten()
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            writeln!(
                stdout,
                "port {} frame {} t={} {}",
                event["port"],
                event["frame"],
                event["timestamp_us"],
                settings.join(" ")
            )
        }
        Some("image") => writeln!(
            stdout,
            "port {} image {} t={} bytes={}",
            event["port"], event["frame"], event["timestamp_us"], event["bytes"]
        ),
        Some("lagged") => writeln!(stdout, "lagged: {} events skipped", event["skipped"]),
        _ => writeln!(stdout, "{event}"),
    };
    let _ = stdout.flush();
}

fn print_table(result: &Value) {
    println!(
        "{:<16} {:>6}  {:<6} {:<22} {:>10}  description",
        "name", "index", "unit", "range", "default"
    );
    for row in result["params"].as_array().into_iter().flatten() {
        let range = if row["read_only"] == true {
            "read-only".to_string()
        } else if let Some(values) = row["one_of"].as_array() {
            let list: Vec<String> = values.iter().map(Value::to_string).collect();
            format!("{{{}}}", list.join(","))
        } else {
            format!("{}..{}", row["min"], row["max"])
        };
        println!(
            "{:<16} {:>6}  {:<6} {:<22} {:>10}  {}",
            row["name"].as_str().unwrap_or(""),
            format!("{:#x}", row["index"].as_u64().unwrap_or(0)),
            row["unit"].as_str().unwrap_or(""),
            range,
            row["default"],
            row["doc"].as_str().unwrap_or("")
        );
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let _ = e.print();
            return ExitCode::from(exit::USAGE);
        }
    };
    let out = Output { json: cli.json };
    match run(&cli, &out) {
        Ok(()) => ExitCode::from(exit::OK),
        Err(e) => out.error(&e),
    }
}
