//! Soak: the real camd (simulation, four ports at the default rate) for `CAMD_SOAK_SECONDS`
//! (default 180; `scripts/soak.sh` runs it for 30 minutes) under, all at once:
//!
//! - 16 HTTP clients on keep-alive connections: each port's newest metadata, the JPEG of a
//!   frame by number, MJPEG streams read for a while;
//! - 8 scripting clients on the control socket: exposure and gain set for one future frame,
//!   then `get`, `wait`, frame events, the frame's JPEG and metadata;
//! - 4 clients that vanish mid-request: half an HTTP request line, half a head, half a control
//!   request, an MJPEG stream dropped in the middle of a part.
//!
//! It checks what only a long run shows: no wrong frame (a frame shows exactly what was set for
//! it, the frame before does not), no late sequencer command (the frame thread at a real-time
//! priority, where permitted, as on the camera), no corrupt frame (every JPEG decodes and its
//! Exif names the frame asked for), memory that grows by less than 1 MiB after the first
//! minute (VmRSS less RssShmem: the simulated FPGA memory and the frame stores' memfds are
//! shared memory, resident page by page as first written, bounded), and descriptors back to
//! their start count once the clients have gone. It talks to the daemon only through its
//! public interfaces (HTTP routes, the control protocol). Every client stops by itself at the
//! deadline, each loop is bounded in count too, and the figures are printed at the end.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use camd::control::client::{Client, ClientError};
use common::PATIENCE;
use common::control::ControlRig;
use common::exif::FrameExif;

const DEFAULT_SECONDS: u64 = 180;
const PORTS: usize = 4;
const HTTP_CLIENTS: usize = 16;
const SCRIPT_CLIENTS: usize = 8;
const VANISHING_CLIENTS: usize = 4;
/// Upper bound of any client's loop, whatever the duration.
const MAX_ROUNDS: u64 = 1_000_000;
/// Parts an MJPEG client reads before it closes the stream.
const MJPEG_PARTS: usize = 30;
/// Memory growth allowed after the first minute.
const RSS_GROWTH_LIMIT_KIB: i64 = 1024;

/// The run's length: `CAMD_SOAK_SECONDS`, else three minutes; `None` when the soak is not to
/// run. The memory baseline is taken after the first minute (a third of a shorter run, then
/// still within camd's warm-up).
///
/// On armv7 (the tests under qemu's emulation, or on the camera) the soak runs only when asked
/// for by `CAMD_SOAK_SECONDS`: the emulated run would measure the emulator more than camd.
fn soak_duration() -> Option<Duration> {
    let asked = std::env::var("CAMD_SOAK_SECONDS").ok().map(|s| {
        s.trim()
            .parse()
            .unwrap_or_else(|_| panic!("CAMD_SOAK_SECONDS={s:?} is not a number of seconds"))
    });
    if asked.is_none() && cfg!(target_arch = "arm") {
        return None;
    }
    Some(Duration::from_secs(asked.unwrap_or(DEFAULT_SECONDS)))
}

/// What went wrong, by kind; each kind counts every case and keeps the first few.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Problem {
    /// A frame showed another frame's settings (or its neighbour showed its own).
    WrongFrame,
    /// A JPEG that does not decode, has no readable Exif, or names another frame.
    CorruptFrame,
    /// Anything else the daemon should not have done (an error status, a broken connection).
    Failure,
}

/// Counters shared by all clients.
#[derive(Default)]
struct Tally {
    images: AtomicU64,
    mjpeg_parts: AtomicU64,
    metas: AtomicU64,
    sets: AtomicU64,
    gets: AtomicU64,
    waits: AtomicU64,
    events: AtomicU64,
    vanished: AtomicU64,
    /// Frames asked for that the daemon said it has not got, by its error code: the loaded
    /// compressor skipped them, they were gone, or did not come within its wait (not wrong:
    /// the daemon said so).
    not_served: Mutex<std::collections::BTreeMap<String, u64>>,
    /// Sets refused as too late (the scripting client was slower than its margin).
    refused_late: AtomicU64,
    /// A set frame's JPEG (Exif) or metadata without any settings: the image thread published
    /// the frame before the frame thread had recorded what was in effect for it (seen when the
    /// frame thread runs late on a loaded machine).
    without_settings: AtomicU64,
    /// Per kind of problem: how many, and the first few.
    problems: Mutex<[(u64, Vec<String>); 3]>,
}

/// Problems of a kind kept for the report.
const PROBLEMS_KEPT: usize = 10;

impl Tally {
    fn count(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn not_served(&self, code: &str) {
        let mut counts = self.not_served.lock().unwrap_or_else(|e| e.into_inner());
        *counts.entry(code.to_string()).or_default() += 1;
    }

    fn problem(&self, kind: Problem, what: String) {
        let mut problems = self.problems.lock().unwrap_or_else(|e| e.into_inner());
        let (count, kept) = &mut problems[kind as usize];
        *count += 1;
        if kept.len() < PROBLEMS_KEPT {
            kept.push(what);
        }
    }

    /// How many problems of `kind`, and the first few.
    fn problems_of(&self, kind: Problem) -> (u64, Vec<String>) {
        let problems = self.problems.lock().unwrap_or_else(|e| e.into_inner());
        problems[kind as usize].clone()
    }
}

/// A keep-alive HTTP/1.1 connection (the daemon may close it between requests: then one new
/// connection is made for the request).
struct HttpConnection {
    addr: SocketAddr,
    reader: Option<BufReader<TcpStream>>,
}

struct Reply {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Reply {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    fn json(&self) -> Result<Value, String> {
        serde_json::from_slice(&self.body).map_err(|e| format!("status {}: {e}", self.status))
    }

    /// The error code of a JSON error reply.
    fn error(&self) -> Option<String> {
        self.json().ok()?["error"].as_str().map(str::to_string)
    }
}

impl HttpConnection {
    fn new(addr: SocketAddr) -> Self {
        HttpConnection { addr, reader: None }
    }

    fn get(&mut self, path: &str) -> Result<Reply, String> {
        let reused = self.reader.is_some();
        match self.try_get(path) {
            Ok(reply) => Ok(reply),
            // A kept-alive connection the daemon closed meanwhile: once more on a new one.
            Err(_) if reused => {
                self.reader = None;
                self.try_get(path)
                    .map_err(|e| format!("GET {path} (new connection): {e}"))
            }
            Err(e) => Err(format!("GET {path}: {e}")),
        }
    }

    fn try_get(&mut self, path: &str) -> std::io::Result<Reply> {
        if self.reader.is_none() {
            let stream = TcpStream::connect(self.addr)?;
            stream.set_read_timeout(Some(PATIENCE))?;
            self.reader = Some(BufReader::new(stream));
        }
        let reader = self.reader.as_mut().expect("connected");
        write!(
            reader.get_mut(),
            "GET {path} HTTP/1.1\r\nHost: camd\r\n\r\n"
        )?;
        let reply = read_reply(reader);
        let keep = reply
            .as_ref()
            .is_ok_and(|r| r.header("connection") != Some("close"));
        if !keep {
            self.reader = None;
        }
        reply
    }
}

/// One response: status line, headers (names in lower case), and a body of Content-Length
/// bytes or in chunks.
fn read_reply(reader: &mut impl BufRead) -> std::io::Result<Reply> {
    let bad = |what: String| std::io::Error::new(std::io::ErrorKind::InvalidData, what);
    let mut line = String::new();
    // A chunked body before may leave its final CRLF.
    while line.trim().is_empty() {
        line.clear();
        if reader.read_line(&mut line)? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
    }
    let status = line
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(format!("status line {line:?}")))?;
    let mut headers = Vec::new();
    loop {
        line.clear();
        if reader.read_line(&mut line)? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((k, v)) = l.split_once(':') {
            headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
        }
    }
    let find = |name: &str| {
        headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    };
    let mut body = Vec::new();
    if find("transfer-encoding").is_some_and(|v| v.contains("chunked")) {
        common::mjpeg::Dechunk::new(&mut *reader).read_to_end(&mut body)?;
    } else if let Some(length) = find("content-length") {
        let length: usize = length
            .parse()
            .map_err(|_| bad(format!("content-length {length:?}")))?;
        body.resize(length, 0);
        reader.read_exact(&mut body)?;
    }
    Ok(Reply {
        status,
        headers,
        body,
    })
}

/// Decodes `file` and reads its Exif: it must be frame `frame` of `port`.
fn check_jpeg(file: &[u8], port: usize, frame: u32) -> Result<FrameExif, String> {
    let mut decoder = jpeg_decoder::Decoder::new(file);
    decoder
        .decode()
        .map_err(|e| format!("port {port} frame {frame}: does not decode: {e}"))?;
    let exif = common::exif::read(file).map_err(|e| format!("port {port} frame {frame}: {e}"))?;
    if (exif.port, exif.frame) != (port, frame) {
        return Err(format!(
            "asked for port {port} frame {frame}, the Exif says port {} frame {}",
            exif.port, exif.frame
        ));
    }
    Ok(exif)
}

/// What became of a request for one frame's JPEG.
enum Fetched {
    Image(FrameExif),
    /// The daemon said the frame is not there (skipped, overwritten, not yet within its wait).
    NotServed,
}

/// `GET /ports/{port}/img?frame={frame}`, checked.
fn fetch_frame(
    http: &mut HttpConnection,
    port: usize,
    frame: u32,
    tally: &Tally,
) -> Result<Fetched, (Problem, String)> {
    let reply = http
        .get(&format!("/ports/{port}/img?frame={frame}"))
        .map_err(|e| (Problem::Failure, e))?;
    match (reply.status, reply.error().as_deref()) {
        (200, _) => {
            Tally::count(&tally.images);
            let named = reply.header("x-frame-number").and_then(|f| f.parse().ok());
            if named != Some(frame) {
                return Err((
                    Problem::CorruptFrame,
                    format!("asked for frame {frame}, X-Frame-Number {named:?}"),
                ));
            }
            check_jpeg(&reply.body, port, frame)
                .map(Fetched::Image)
                .map_err(|e| (Problem::CorruptFrame, e))
        }
        // The daemon's word that it has not (or no longer) got the frame, or that its newest
        // compressed frame is too far behind for it to wait (a loaded machine).
        (404, Some(code @ ("not_compressed" | "overwritten" | "too_far_ahead")))
        | (504, Some(code @ "timeout")) => {
            tally.not_served(code);
            Ok(Fetched::NotServed)
        }
        (status, _) => Err((
            Problem::Failure,
            format!(
                "frame {frame} of port {port}: {status} {}",
                String::from_utf8_lossy(&reply.body)
            ),
        )),
    }
}

/// `GET /ports/{port}/meta[?frame=N]`: `None` if the daemon says the frame is not there.
fn fetch_meta(
    http: &mut HttpConnection,
    port: usize,
    frame: Option<u32>,
    tally: &Tally,
) -> Result<Option<Value>, String> {
    let path = match frame {
        Some(frame) => format!("/ports/{port}/meta?frame={frame}"),
        None => format!("/ports/{port}/meta"),
    };
    let reply = http.get(&path)?;
    match (reply.status, reply.error().as_deref()) {
        (200, _) => {
            Tally::count(&tally.metas);
            reply.json().map(Some)
        }
        (404, Some(code @ ("not_compressed" | "overwritten" | "too_far_ahead")))
        | (504, Some(code @ "timeout")) => {
            tally.not_served(code);
            Ok(None)
        }
        (status, _) => Err(format!(
            "{path}: {status} {}",
            String::from_utf8_lossy(&reply.body)
        )),
    }
}

/// Reads `parts` parts of port `port`'s MJPEG stream, each checked, then closes it.
fn read_mjpeg(
    addr: SocketAddr,
    port: usize,
    parts: usize,
    tally: &Tally,
) -> Result<(), (Problem, String)> {
    let failure = |e: std::io::Error| (Problem::Failure, format!("MJPEG of port {port}: {e}"));
    let mut stream = TcpStream::connect(addr).map_err(failure)?;
    stream.set_read_timeout(Some(PATIENCE)).map_err(failure)?;
    // Parts carry no Exif unless asked for.
    write!(
        stream,
        "GET /ports/{port}/mjpeg?exif=1 HTTP/1.1\r\nHost: camd\r\n\r\n"
    )
    .map_err(failure)?;
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    reader.read_line(&mut line).map_err(failure)?;
    if !line.starts_with("HTTP/1.1 200") {
        return Err((Problem::Failure, format!("MJPEG of port {port}: {line:?}")));
    }
    loop {
        line.clear();
        if reader.read_line(&mut line).map_err(failure)? == 0 || line.trim().is_empty() {
            break;
        }
    }
    let mut parts_reader = BufReader::new(common::mjpeg::Dechunk::new(reader));
    let mut last: Option<u32> = None;
    for _ in 0..parts {
        let part = common::mjpeg::read_part(&mut parts_reader).ok_or((
            Problem::Failure,
            format!("MJPEG of port {port} ended after frame {last:?}"),
        ))?;
        Tally::count(&tally.mjpeg_parts);
        let frame: u32 = part.header("x-frame-number").ok_or((
            Problem::CorruptFrame,
            format!("MJPEG part of port {port} without X-Frame-Number"),
        ))?;
        if last.is_some_and(|l| frame <= l) {
            return Err((
                Problem::CorruptFrame,
                format!("MJPEG of port {port}: frame {frame} after {last:?}"),
            ));
        }
        last = Some(frame);
        check_jpeg(&part.body, port, frame).map_err(|e| (Problem::CorruptFrame, e))?;
    }
    Ok(())
}

/// An HTTP client: per round, a port's newest metadata, the JPEG of a frame a little ahead
/// (the daemon holds the request until it exists) and, every few rounds, an MJPEG stream.
fn http_client(index: usize, addr: SocketAddr, until: Instant, tally: &Tally) {
    let port = index % PORTS;
    let mut http = HttpConnection::new(addr);
    for round in 0..MAX_ROUNDS {
        if Instant::now() >= until {
            break;
        }
        let result = (|| -> Result<(), (Problem, String)> {
            let meta = fetch_meta(&mut http, port, None, tally)
                .map_err(|e| (Problem::Failure, e))?
                .ok_or((Problem::Failure, format!("port {port}: no newest frame")))?;
            let newest = meta["frame"]
                .as_u64()
                .ok_or((Problem::Failure, format!("meta without frame: {meta}")))?;
            fetch_frame(&mut http, port, newest as u32 + 3, tally).map_err(|(kind, what)| {
                (
                    kind,
                    format!("{what} (the newest frame's metadata said {newest})"),
                )
            })?;
            if (round + index as u64) % 16 == 0 {
                read_mjpeg(addr, port, MJPEG_PARTS, tally)?;
            }
            Ok(())
        })();
        if let Err((kind, what)) = result {
            tally.problem(kind, what);
        }
    }
}

/// Exposure values of the scripting clients: the two clients of a port take turns (even and
/// odd lanes, 400 µs apart), and a client's successive values are 800 µs apart, so no frame's
/// value is that of its neighbour; all far below the default exposure (10 ms). Far enough apart
/// that whole-row rounding (a row is tens of µs) cannot make two of them alike.
fn exposure_for(lane: usize, round: u64) -> u32 {
    1000 + 800 * (round % 6) as u32 + 400 * lane as u32
}

/// Red gains the sensor represents exactly (1/65536 units).
const GAINS: [u32; 4] = [98_304, 131_072, 163_840, 196_608];

/// Whether a reported exposure is the one asked for (whole rows, as the bracket test allows).
fn exposure_matches(reported: f64, asked: u32) -> bool {
    (reported - asked as f64).abs() <= asked as f64 * 0.02 + 1.0
}

fn gain_matches(reported: f64, asked: u32) -> bool {
    (reported - asked as f64 / 65536.0).abs() <= 0.03 * asked as f64 / 65536.0
}

fn control_error(op: &str, e: ClientError) -> (Problem, String) {
    (Problem::Failure, format!("{op}: {e}"))
}

/// A frame-events subscription to one port's EXPOS on a connection of its own.
fn subscribe(socket: &Path, port: usize) -> Result<Client, (Problem, String)> {
    let mut client =
        Client::connect_unix(socket).map_err(|e| (Problem::Failure, format!("subscriber: {e}")))?;
    client
        .set_read_timeout(Some(PATIENCE))
        .map_err(|e| (Problem::Failure, format!("subscriber: {e}")))?;
    client
        .call(
            "subscribe",
            json!({"ports": [port], "events": ["frame"], "names": ["EXPOS"]}),
        )
        .map_err(|e| control_error("subscribe", e))?;
    Ok(client)
}

/// A scripting client: per round, an exposure and a red gain set for one future frame F only,
/// then checked everywhere it shows — `get` of F and F-1, the frame events, F's JPEG (Exif) and
/// metadata, F-1's metadata.
fn script_client(index: usize, socket: &Path, addr: SocketAddr, until: Instant, tally: &Tally) {
    let port = index % PORTS;
    // Two clients per port: one sets even frames, the other odd ones.
    let lane = index / PORTS;
    let mut http = HttpConnection::new(addr);
    let mut client = match Client::connect_unix(socket) {
        Ok(client) => client,
        Err(e) => return tally.problem(Problem::Failure, format!("script client: {e}")),
    };
    if let Err(e) = client.set_read_timeout(Some(PATIENCE)) {
        return tally.problem(Problem::Failure, format!("script client: {e}"));
    }
    for round in 0..MAX_ROUNDS {
        if Instant::now() >= until {
            break;
        }
        let result = script_round(port, lane, round, socket, &mut client, &mut http, tally);
        if let Err((kind, what)) = result {
            tally.problem(kind, what);
        }
    }
}

fn script_round(
    port: usize,
    lane: usize,
    round: u64,
    socket: &Path,
    client: &mut Client,
    http: &mut HttpConnection,
    tally: &Tally,
) -> Result<(), (Problem, String)> {
    let exposure = exposure_for(lane, round);
    let gain = GAINS[round as usize % GAINS.len()];
    let mut subscriber = if round % 4 == 0 {
        Some(subscribe(socket, port)?)
    } else {
        None
    };
    let now = client
        .call("get", json!({"port": port, "names": ["EXPOS"]}))
        .map_err(|e| control_error("get", e))?["frame"]
        .as_u64()
        .ok_or((Problem::Failure, "get without frame".to_string()))? as u32;
    Tally::count(&tally.gets);
    let mut frame = now + 6;
    if frame as usize % 2 != lane {
        frame += 1;
    }
    let set = client.call(
        "set",
        json!({"port": port, "frame": frame, "params": {"EXPOS": exposure, "GAINR": gain},
               "options": {"just_this_frame": true}}),
    );
    match set {
        Ok(result) if result["frame"] == frame => Tally::count(&tally.sets),
        Ok(result) => {
            return Err((
                Problem::WrongFrame,
                format!("set for frame {frame} of port {port} landed on {result}"),
            ));
        }
        Err(ClientError::Daemon { code, .. }) if code == "too_late" => {
            Tally::count(&tally.refused_late);
            return Ok(());
        }
        Err(e) => return Err(control_error("set", e)),
    }
    client
        .call("wait", json!({"port": port, "frame": frame + 1}))
        .map_err(|e| control_error("wait", e))?;
    Tally::count(&tally.waits);
    let wrong = |what: String| {
        (
            Problem::WrongFrame,
            format!("port {port} frame {frame}: {what}"),
        )
    };

    let values = |client: &mut Client, at: u32| {
        client
            .call(
                "get",
                json!({"port": port, "frame": at, "names": ["EXPOS", "GAINR"]}),
            )
            .map_err(|e| control_error("get", e))
            .map(|v| v["values"].clone())
    };
    let at_frame = values(client, frame)?;
    let before = values(client, frame - 1)?;
    tally.gets.fetch_add(2, Ordering::Relaxed);
    if at_frame != json!({"EXPOS": exposure, "GAINR": gain}) {
        return Err(wrong(format!(
            "get shows {at_frame}, set EXPOS {exposure} GAINR {gain}"
        )));
    }
    if before["EXPOS"] == exposure {
        return Err(wrong(format!("the frame before shows its EXPOS: {before}")));
    }

    if let Some(subscriber) = subscriber.as_mut() {
        // Frame events up to F: F-1 without the exposure, F with it (a lagged subscriber
        // skips some; what it does get must be right).
        for _ in 0..200 {
            let event = subscriber
                .next_message()
                .map_err(|e| control_error("frame event", e))?;
            Tally::count(&tally.events);
            let Some(at) = event["frame"].as_u64().map(|f| f as u32) else {
                continue;
            };
            let shown = &event["settings"]["EXPOS"];
            if at == frame - 1 && *shown == exposure {
                return Err(wrong(format!(
                    "the event of the frame before shows it: {event}"
                )));
            }
            if at == frame {
                if *shown != exposure {
                    return Err(wrong(format!("its event shows {event}")));
                }
                break;
            }
            if at > frame {
                break;
            }
        }
    }

    if let Fetched::Image(exif) = fetch_frame(http, port, frame, tally)? {
        match (exif.exposure_us, exif.gains) {
            (Some(exposed), Some(gains)) => {
                if !exposure_matches(exposed, exposure) {
                    return Err(wrong(format!("Exif exposure {exposed} µs, set {exposure}")));
                }
                if !gain_matches(gains[0], gain) {
                    return Err(wrong(format!(
                        "Exif red gain {}, set {gain}/65536",
                        gains[0]
                    )));
                }
            }
            // Nothing shown is not a wrong value; counted and reported.
            _ => Tally::count(&tally.without_settings),
        }
    }
    let exposure_of = |meta: &Value| meta["settings"]["exposure_us"].as_f64().unwrap_or(f64::NAN);
    if let Some(meta) =
        fetch_meta(http, port, Some(frame), tally).map_err(|e| (Problem::Failure, e))?
    {
        if meta["settings"].is_null() {
            Tally::count(&tally.without_settings);
        } else if !exposure_matches(exposure_of(&meta), exposure) {
            return Err(wrong(format!(
                "metadata {}, set {exposure}",
                meta["settings"]
            )));
        }
        let red = meta["settings"]["gains"][0].as_f64().unwrap_or(f64::NAN);
        if !gain_matches(red, gain) {
            return Err(wrong(format!("metadata red gain {red}, set {gain}/65536")));
        }
    }
    if let Some(meta) =
        fetch_meta(http, port, Some(frame - 1), tally).map_err(|e| (Problem::Failure, e))?
    {
        if exposure_matches(exposure_of(&meta), exposure) {
            return Err(wrong(format!(
                "the frame before's metadata shows it: {}",
                meta["settings"]
            )));
        }
    }
    Ok(())
}

/// A client that leaves mid-request, a different way each round, paced by frames.
fn vanishing_client(index: usize, socket: &Path, addr: SocketAddr, until: Instant, tally: &Tally) {
    let port = index % PORTS;
    let mut pacer = match Client::connect_unix(socket) {
        Ok(client) => client,
        Err(e) => return tally.problem(Problem::Failure, format!("vanishing client: {e}")),
    };
    let _ = pacer.set_read_timeout(Some(PATIENCE));
    for round in 0..MAX_ROUNDS {
        if Instant::now() >= until {
            break;
        }
        let left = match (round as usize + index) % 4 {
            0 => TcpStream::connect(addr)
                .and_then(|mut s| s.write_all(format!("GET /ports/{port}/im").as_bytes())),
            1 => TcpStream::connect(addr).and_then(|mut s| {
                s.write_all(format!("GET /ports/{port}/img HTTP/1.1\r\nHost: ca").as_bytes())
            }),
            // Half a set: dropped unanswered at the close, never applied (a wrong frame would
            // show it).
            2 => UnixStream::connect(socket).and_then(|mut s| {
                s.write_all(
                    format!(
                        r#"{{"id":1,"op":"set","port":{port},"frame":"+5","params":{{"EXPOS":12"#
                    )
                    .as_bytes(),
                )
            }),
            _ => leave_mjpeg_midway(addr, port, round),
        };
        match left {
            Ok(()) => Tally::count(&tally.vanished),
            Err(e) => tally.problem(Problem::Failure, format!("vanishing client: {e}")),
        }
        if let Err(e) = pacer.call("wait", json!({"port": port, "frame": "+1"})) {
            tally.problem(Problem::Failure, format!("vanishing client's wait: {e}"));
        }
    }
}

/// Opens an MJPEG stream, reads into it (part-way through a part), and drops it.
fn leave_mjpeg_midway(addr: SocketAddr, port: usize, round: u64) -> std::io::Result<()> {
    let mut stream = TcpStream::connect(addr)?;
    stream.set_read_timeout(Some(PATIENCE))?;
    write!(
        stream,
        "GET /ports/{port}/mjpeg HTTP/1.1\r\nHost: camd\r\n\r\n"
    )?;
    let mut buf = vec![0u8; 1000 + (round as usize * 7919) % 30_000];
    stream.read_exact(&mut buf)
}

/// The daemon's resident memory (KiB): all of it (VmRSS), and the part that is shared memory
/// (RssShmem: the simulated FPGA memory — circular buffers, tile memory — and the frame
/// stores' memfds, whose total follows the sizes of the frames they hold, within a budget).
#[derive(Clone, Copy, Debug)]
struct Memory {
    rss: i64,
    shmem: i64,
}

impl Memory {
    fn of(pid: u32) -> Memory {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
                .unwrap_or_else(|| panic!("{name} in /proc/{pid}/status"))
        };
        Memory {
            rss: field("VmRSS:"),
            shmem: field("RssShmem:"),
        }
    }

    /// What a leak would raise: resident memory other than shared memory.
    fn private(&self) -> i64 {
        self.rss - self.shmem
    }
}

/// The daemon's open descriptors: (snapshot memfds, all others). The image stores keep recent
/// frames in memfds of their own, as many as fit their byte budget (so their count follows
/// the frames' sizes); the others are sockets, pipes and the like.
fn open_fds(pid: u32) -> (usize, usize) {
    let (mut memfds, mut others) = (0, 0);
    for entry in std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("/proc fd")
        .map_while(Result::ok)
    {
        match std::fs::read_link(entry.path()) {
            Ok(target) if target.to_string_lossy().starts_with("/memfd:") => memfds += 1,
            Ok(_) => others += 1,
            // Closed between the listing and the look: not open any more.
            Err(_) => {}
        }
    }
    (memfds, others)
}

/// Per port: (late_commands, missed_irqs).
fn port_counters(addr: SocketAddr) -> Vec<(u64, u64)> {
    let status = common::get(addr, "/api/v1/status").json();
    status["port_status"]
        .as_array()
        .expect("port_status")
        .iter()
        .map(|p| {
            let field = |name: &str| p[name].as_u64().unwrap_or_else(|| panic!("{name}: {p}"));
            (field("late_commands"), field("missed_irqs"))
        })
        .collect()
}

/// The soak's camd configuration:
/// - each port's simulated circular buffer small enough that the compressor has written all of
///   it within seconds (not that it matters for the memory figure, which leaves the simulated
///   device memory out, but the rings lap and old frames are `overwritten` within the run);
/// - no live tile processor: its per-DSI working buffers (and, on a loaded machine, those of
///   its software fallback) come and go by several MiB, which would swamp a 1 MiB criterion;
///   it has tests of its own (tests/tileproc_live.rs);
/// - the frame thread at a real-time priority, as on the camera, where permitted (root): the
///   sequencer commands' lookahead assumes a frame thread the scheduler does not hold back
///   behind the clients' load (and anything else the machine runs).
const SOAK_CONFIG: &str = "[sim]\ncircbuf_bytes = 8388608\n\n[tileproc]\nenabled = false\n\n\
                           [realtime]\npriority = 10\n";

/// Whether camd's frame thread (the thread named `frame`) runs with SCHED_FIFO.
fn frame_thread_is_realtime(pid: u32) -> bool {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return false;
    };
    tasks.map_while(Result::ok).any(|task| {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        let stat = std::fs::read_to_string(task.path().join("stat")).unwrap_or_default();
        // The policy is field 41; fields after the parenthesised name start at 3.
        let policy = stat
            .rfind(')')
            .and_then(|end| stat[end + 2..].split(' ').nth(41 - 3))
            .and_then(|p| p.parse::<i32>().ok());
        comm.trim() == "frame" && policy == Some(libc::SCHED_FIFO)
    })
}

/// The lowest private memory of the samples taken within `window` after `from` (the floor:
/// transient allocations come and go, a leak raises the floor).
fn rss_floor(samples: &[(Instant, Memory)], from: Instant, window: Duration) -> Option<i64> {
    samples
        .iter()
        .filter(|(at, _)| *at >= from && *at <= from + window)
        .map(|(_, memory)| memory.private())
        .min()
}

#[test]
fn soak_under_concurrent_clients() {
    let Some(duration) = soak_duration() else {
        eprintln!("skipped: on armv7 the soak runs only when CAMD_SOAK_SECONDS is set");
        return;
    };
    // The default rate natively; slower where the simulation runs emulated.
    let fps = common::sim_fps(camd::config::DEFAULT_FPS).to_string();
    let rig = ControlRig::start(&["--fps", &fps], Some(SOAK_CONFIG));
    let addr = rig.camd.addr;
    let pid = rig.camd.child.id();
    let mut first_frame = 0;
    for port in 0..PORTS {
        let meta = common::first_frame_meta(addr, port);
        assert!(meta["frame"].is_u64(), "port {port}: {meta}");
        if port == 0 {
            first_frame = meta["frame"].as_u64().unwrap_or(0) as u32;
        }
    }
    let realtime = frame_thread_is_realtime(pid);
    let socket: PathBuf = rig.socket.clone();
    let (memfds_at_start, fds_at_start) = open_fds(pid);
    let memory_at_start = Memory::of(pid);
    let started = Instant::now();
    let until = started + duration;
    // The memory baseline: after the first minute (a third of a shorter run), compared with
    // the end, each the floor of the samples of a window.
    let baseline_at = started + Duration::from_secs(60).min(duration / 3);
    let floor_window = Duration::from_secs(15).min(duration / 6);

    let tally = Arc::new(Tally::default());
    let mut clients = Vec::new();
    for index in 0..HTTP_CLIENTS {
        let tally = tally.clone();
        clients.push(std::thread::spawn(move || {
            http_client(index, addr, until, &tally)
        }));
    }
    for index in 0..SCRIPT_CLIENTS {
        let (tally, socket) = (tally.clone(), socket.clone());
        clients.push(std::thread::spawn(move || {
            script_client(index, &socket, addr, until, &tally)
        }));
    }
    for index in 0..VANISHING_CLIENTS {
        let (tally, socket) = (tally.clone(), socket.clone());
        clients.push(std::thread::spawn(move || {
            vanishing_client(index, &socket, addr, until, &tally)
        }));
    }

    // Meanwhile: memory, once per second of frames; and whether the rings have been written
    // all over by the time of the baseline (the first frame is overwritten then).
    let mut monitor = rig.client();
    let mut samples = Vec::new();
    let mut lapped_by_baseline = None;
    let mut http = HttpConnection::new(addr);
    while Instant::now() < until {
        if let Err(e) = monitor.call("wait", json!({"port": 0, "frame": "+30"})) {
            tally.problem(Problem::Failure, format!("monitor's wait: {e}"));
            break;
        }
        samples.push((Instant::now(), Memory::of(pid)));
        if lapped_by_baseline.is_none() && Instant::now() >= baseline_at {
            let reply = http.get(&format!("/ports/0/img?frame={first_frame}&exif=0"));
            lapped_by_baseline =
                Some(reply.is_ok_and(|r| r.error().as_deref() == Some("overwritten")));
        }
    }
    drop(monitor);
    for client in clients {
        client.join().expect("a client thread panicked");
    }
    let elapsed = started.elapsed();
    let counters = port_counters(addr);
    let late: Vec<u64> = counters.iter().map(|&(late, _)| late).collect();
    let missed: Vec<u64> = counters.iter().map(|&(_, missed)| missed).collect();
    // Descriptors of the connections that just closed go as the daemon notices.
    let deadline = Instant::now() + PATIENCE;
    let (mut memfds_after, mut fds_after) = open_fds(pid);
    while fds_after > fds_at_start && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        (memfds_after, fds_after) = open_fds(pid);
    }
    let memory_after = Memory::of(pid);
    let rss_peak = samples
        .iter()
        .map(|(_, memory)| memory.rss)
        .max()
        .unwrap_or(memory_at_start.rss);
    let baseline =
        rss_floor(&samples, baseline_at, floor_window).unwrap_or(memory_at_start.private());
    let end = rss_floor(&samples, until - floor_window, floor_window).unwrap_or(baseline);
    let growth = end - baseline;

    let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
    let (wrong, wrong_seen) = tally.problems_of(Problem::WrongFrame);
    let (corrupt, corrupt_seen) = tally.problems_of(Problem::CorruptFrame);
    let (failures, failures_seen) = tally.problems_of(Problem::Failure);
    println!(
        "soak: {:.0} s, {PORTS} ports, {HTTP_CLIENTS} HTTP + {SCRIPT_CLIENTS} scripting + \
         {VANISHING_CLIENTS} vanishing clients",
        elapsed.as_secs_f64()
    );
    println!(
        "  requests: {} JPEGs, {} MJPEG parts, {} metadata, {} sets ({} refused too late), {} gets, \
         {} waits, {} frame events, {} vanished mid-request; frames not served: {:?}",
        n(&tally.images),
        n(&tally.mjpeg_parts),
        n(&tally.metas),
        n(&tally.sets),
        n(&tally.refused_late),
        n(&tally.gets),
        n(&tally.waits),
        n(&tally.events),
        n(&tally.vanished),
        tally.not_served.lock().unwrap_or_else(|e| e.into_inner()),
    );
    println!(
        "  set frames whose JPEG or metadata carried no settings: {}",
        n(&tally.without_settings)
    );
    println!(
        "  wrong frames {wrong}, corrupt frames {corrupt}, other failures {failures}, \
         late commands {late:?} (real-time frame thread: {realtime}), missed frame syncs \
         {missed:?}"
    );
    println!(
        "  memory (VmRSS less RssShmem, floor of {:.0} s of samples): start {} KiB, \
         after {:.0} s {baseline} KiB (rings written all over by then: {}), end {end} KiB: \
         growth {growth} KiB",
        floor_window.as_secs_f64(),
        memory_at_start.private(),
        baseline_at.duration_since(started).as_secs_f64(),
        lapped_by_baseline.map_or("not checked", |l| if l { "yes" } else { "no" }),
    );
    let timeline: Vec<String> = samples
        .iter()
        .step_by(20)
        .map(|(at, m)| {
            let t = at.duration_since(started).as_secs();
            format!("{t} s {}/{}", m.rss, m.shmem)
        })
        .collect();
    println!(
        "  VmRSS/RssShmem KiB: start {}/{}, {}, peak VmRSS {rss_peak}, after the clients left {}/{}",
        memory_at_start.rss,
        memory_at_start.shmem,
        timeline.join(", "),
        memory_after.rss,
        memory_after.shmem
    );
    println!(
        "  descriptors (other than the frame stores' memfds): {fds_at_start} at start, \
         {fds_after} after the clients left; memfds {memfds_at_start} and {memfds_after}"
    );
    for (what, seen) in [
        ("wrong", &wrong_seen),
        ("corrupt", &corrupt_seen),
        ("failure", &failures_seen),
    ] {
        for problem in seen {
            println!("  {what}: {problem}");
        }
    }

    assert_eq!(wrong, 0, "wrong frames");
    assert_eq!(corrupt, 0, "corrupt frames");
    assert_eq!(failures, 0, "failures");
    // No command is late when the frame thread hears of each frame sync in time: then a late
    // command would be camd's. A frame thread with normal scheduling may be held back on a
    // loaded machine, and a missed sync is one the (simulated) hardware delivered late — the
    // simulation's own threads starved of CPU — and commands programmed from it can be late.
    // Those ports are reported, not asserted.
    for (port, &(late, missed)) in counters.iter().enumerate() {
        if realtime && missed == 0 {
            assert_eq!(
                late, 0,
                "port {port}: late commands with every frame sync seen"
            );
        } else if late > 0 {
            println!(
                "  port {port}: {late} late commands not asserted ({})",
                if realtime {
                    format!("{missed} frame syncs came late")
                } else {
                    "no real-time frame thread".to_string()
                }
            );
        }
    }
    assert!(
        growth < RSS_GROWTH_LIMIT_KIB,
        "RSS grew {growth} KiB after the first minute"
    );
    assert!(
        fds_after <= fds_at_start,
        "descriptors after the clients left"
    );
    for (what, counter) in [
        ("JPEGs", &tally.images),
        ("MJPEG parts", &tally.mjpeg_parts),
        ("sets", &tally.sets),
        ("frame events", &tally.events),
        ("vanished clients", &tally.vanished),
    ] {
        assert!(n(counter) > 0, "no {what} in the whole run");
    }
}
