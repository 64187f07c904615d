//! Helpers for integration tests that run the real `camd` binary: start it on a free
//! loopback port, wait for the line that says it listens (no sleeping), talk HTTP to it,
//! and stop it with a signal.
#![allow(dead_code)]

pub mod control;
pub mod exif;
pub mod load;
pub mod mjpeg;
pub mod rtl;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub const CAMD: &str = env!("CARGO_BIN_EXE_camd");

/// How many times longer than on the x86_64 build machine waits may take: armv7 test binaries
/// run under qemu-arm's instruction translation (`cross/test-armv7.sh`), 10–30× slower, and so
/// does the armv7 camd they start; a 667 MHz camera is slow as well. Only safety deadlines scale
/// with it, never what a test asserts.
pub const SLOWDOWN: u32 = if cfg!(target_arch = "arm") { 10 } else { 1 };

/// Safety net for waits that normally end on an event; generous for a loaded 2-core machine
/// ([`SLOWDOWN`] times that on armv7).
pub const PATIENCE: Duration = patience(Duration::from_secs(60));

/// A frame rate for the simulated camera that is `native` on the build machine and
/// [`SLOWDOWN`] times lower under emulation, where the simulated compressor (rendering and JPEG
/// coding in software) would otherwise skip frames the test needs.
pub fn sim_fps(native: f64) -> f64 {
    native / SLOWDOWN as f64
}

/// Config for a camera whose four ports feed the live tile processor: under qemu-arm (an
/// emulated CPU, ~20× slower) a centred 160×120 crop at the default 1/4 decimation (the same
/// pixel scale, 1/16 of the tiles) at 5 fps; natively the defaults (empty).
pub const LIVE_TILEPROC_CONFIG: &str = if cfg!(target_arch = "arm") {
    "[daemon]\nfps = 5.0\n[params]\nWOI_LEFT = 976\nWOI_TOP = 728\nWOI_WIDTH = 640\nWOI_HEIGHT = 480\n"
} else {
    ""
};

/// The stepped-simulation tests' small frames: a centred 1280×960 window at 1/4 decimation,
/// 320×240 pixels per frame.
pub const SMALL_WINDOW: [(camd::framepars::params::ParamId, u32); 6] = {
    use camd::framepars::params::p;
    [
        (p::WOI_LEFT, 640),
        (p::WOI_TOP, 480),
        (p::WOI_WIDTH, 1280),
        (p::WOI_HEIGHT, 960),
        (p::DCM_HOR, 4),
        (p::DCM_VERT, 4),
    ]
};

/// A safety deadline that is `native` on the build machine, scaled by [`SLOWDOWN`].
pub const fn patience(native: Duration) -> Duration {
    Duration::from_millis(native.as_millis() as u64 * SLOWDOWN as u64)
}

/// A loopback port that was free a moment ago, for a program that must be told its port.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

pub struct Camd {
    pub child: Child,
    pub addr: SocketAddr,
    /// The RTSP server's address (`--rtsp 127.0.0.1:0` unless the test passed `--rtsp`).
    pub rtsp: Option<SocketAddr>,
    /// Log lines after the "listening" line, as they arrive.
    pub log: mpsc::Receiver<String>,
    /// The directory of this instance's own control socket (tests run in parallel, so none
    /// may use the shared default path), removed when the test ends.
    _control_dir: Option<tempfile::TempDir>,
}

/// Starts camd with `args` (plus `--http 127.0.0.1:0 --log-format json`) and waits for it to
/// report its HTTP address.
pub fn start(args: &[&str]) -> Camd {
    start_with_env(args, &[])
}

pub fn start_with_env(args: &[&str], env: &[(&str, &str)]) -> Camd {
    try_start_with_env(args, env)
        .unwrap_or_else(|log| panic!("camd did not report its HTTP address; it logged:\n{log}"))
}

/// [`start_with_env`], or what camd logged if it exited (or said nothing of its address within
/// [`PATIENCE`]) instead.
pub fn try_start_with_env(args: &[&str], env: &[(&str, &str)]) -> Result<Camd, String> {
    let mut command = Command::new(CAMD);
    command
        .args(["--http", "127.0.0.1:0", "--log-format", "json"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (key, value) in env {
        command.env(key, value);
    }
    // Tests run in parallel: none may take the default RTSP port.
    if !args.contains(&"--rtsp") {
        command.args(["--rtsp", "127.0.0.1:0"]);
    }
    let control_dir = (!args.contains(&"--control")).then(|| {
        let dir = tempfile::tempdir().expect("temporary directory");
        command
            .arg("--control")
            .arg(dir.path().join("control.sock"));
        dir
    });
    let mut child = command.spawn().expect("spawn camd");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = mpsc::channel();
    forward_lines(stderr, tx);
    let deadline = Instant::now() + PATIENCE;
    let mut seen = Vec::new();
    loop {
        // Disconnected: camd closed its stderr (it exited); timeout: it is stuck.
        let Ok(line) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(seen.join("\n"));
        };
        let json = serde_json::from_str::<serde_json::Value>(&line).ok();
        let field =
            |name: &str| -> Option<SocketAddr> { json.as_ref()?.get(name)?.as_str()?.parse().ok() };
        if let Some(addr) = field("addr") {
            return Ok(Camd {
                child,
                addr,
                rtsp: field("rtsp"),
                log: rx,
                _control_dir: control_dir,
            });
        }
        seen.push(line);
    }
}

/// A base port from which `count` consecutive loopback ports were free a moment ago.
pub fn free_port_range(count: u16) -> u16 {
    for _ in 0..100 {
        let first = free_port();
        let Some(last) = first.checked_add(count.saturating_sub(1)) else {
            continue;
        };
        let rest: std::io::Result<Vec<_>> = (first + 1..=last)
            .map(|port| std::net::TcpListener::bind(("127.0.0.1", port)))
            .collect();
        if rest.is_ok() {
            return first;
        }
    }
    panic!("no {count} consecutive free loopback ports");
}

/// camd with `args`, `--ports ports` and Elphel imgsrv listeners (`--imgsrv-base`, one per
/// port) on ports that were free; returns it and the imgsrv base port. Another process may
/// take a free port before camd binds it, so a start that fails on the imgsrv listeners is
/// tried again on other ports, a few times.
pub fn start_with_imgsrv(args: &[&str], ports: u16) -> (Camd, u16) {
    let ports_arg = ports.to_string();
    let mut failures = Vec::new();
    for _ in 0..5 {
        let base = free_port_range(ports);
        let base_arg = base.to_string();
        let mut all = args.to_vec();
        all.extend(["--ports", &ports_arg, "--imgsrv-base", &base_arg]);
        match try_start_with_env(&all, &[]) {
            Ok(camd) => return (camd, base),
            Err(log) if log.contains("cannot open imgsrv listeners") => failures.push(log),
            Err(log) => panic!("camd did not start; it logged:\n{log}"),
        }
    }
    panic!(
        "the imgsrv ports were taken at each of 5 starts:\n{}",
        failures.join("\n")
    );
}

fn forward_lines(stderr: ChildStderr, tx: mpsc::Sender<String>) {
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
}

pub struct HttpReply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpReply {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).expect("JSON body")
    }
}

/// Whether `error` means the peer has closed the connection: EPIPE on a write after its close,
/// ECONNRESET on a write or read when it closed with our data unread. A server that may end a
/// connection early (a refusal, an error answer before the request was read to its end) shows
/// up either way, or as a plain end of stream; all of them are its close.
pub fn closed_by_peer(error: &std::io::Error) -> bool {
    use std::io::ErrorKind::{BrokenPipe, ConnectionAborted, ConnectionReset};
    matches!(
        error.kind(),
        BrokenPipe | ConnectionReset | ConnectionAborted
    )
}

/// Writes all of `bytes` to a peer that may close early: `Ok(false)` if it had closed (what it
/// sent before closing is still there to read).
pub fn write_unless_closed(writer: &mut impl Write, bytes: &[u8]) -> std::io::Result<bool> {
    match writer.write_all(bytes) {
        Ok(()) => Ok(true),
        Err(e) if closed_by_peer(&e) => Ok(false),
        Err(e) => Err(e),
    }
}

/// Everything the peer sends until it closes; a reset after its last bytes ends the read as a
/// close does (a server that closes with part of our request unread resets the connection).
pub fn read_until_closed(reader: &mut impl Read) -> std::io::Result<Vec<u8>> {
    let mut received = Vec::new();
    match reader.read_to_end(&mut received) {
        Ok(_) => Ok(received),
        Err(e) if closed_by_peer(&e) => Ok(received),
        Err(e) => Err(e),
    }
}

/// A plain HTTP/1.1 request with `Connection: close`. The server may answer before it has
/// read the whole request (a 401 before the body) and close: its answer is read all the same.
pub fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&[u8]>) -> HttpReply {
    http_with_headers(addr, method, path, &[], body)
}

/// [`http`] with extra request headers (name, value).
pub fn http_with_headers(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) -> HttpReply {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut request =
        format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n").into_bytes();
    for (name, value) in headers {
        request.extend_from_slice(format!("{name}: {value}\r\n").as_bytes());
    }
    if let Some(body) = body {
        request.extend_from_slice(
            format!(
                "Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
                body.len()
            )
            .as_bytes(),
        );
        request.extend_from_slice(body);
    } else {
        request.extend_from_slice(b"\r\n");
    }
    write_unless_closed(&mut stream, &request).expect("send the request");
    parse_reply(&read_until_closed(&mut stream).expect("read reply"))
}

pub fn get(addr: SocketAddr, path: &str) -> HttpReply {
    http(addr, "GET", path, None)
}

/// The metadata of `port`'s newest frame once the port has compressed one: until then the
/// daemon answers `no_frame` (under emulation the first frame can take seconds after start-up).
pub fn first_frame_meta(addr: SocketAddr, port: usize) -> serde_json::Value {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let meta = get(addr, &format!("/ports/{port}/meta")).json();
        if meta["error"] != "no_frame" || Instant::now() > deadline {
            return meta;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn parse_reply(raw: &[u8]) -> HttpReply {
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("end of headers");
    let head = String::from_utf8_lossy(&raw[..split]);
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|s| s.parse().ok())
        .expect("status line");
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    if chunked {
        body = dechunk(&body);
    }
    HttpReply {
        status,
        headers,
        body,
    }
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(eol) = data.windows(2).position(|w| w == b"\r\n") else {
            return out;
        };
        let size =
            usize::from_str_radix(String::from_utf8_lossy(&data[..eol]).trim(), 16).unwrap_or(0);
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[eol + 2..eol + 2 + size]);
        data = &data[eol + 2 + size + 2..];
    }
}

impl Camd {
    pub fn signal(&self, signal: nix::sys::signal::Signal) {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.child.id() as i32), signal)
            .expect("signal camd");
    }

    /// Waits for exit (safety timeout) and returns the status.
    pub fn wait_exit(&mut self, patience: Duration) -> ExitStatus {
        let deadline = Instant::now() + patience;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("camd did not exit within {patience:?}");
            }
            // Polling the child is the only portable wait with a timeout.
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn terminate(mut self) -> ExitStatus {
        self.signal(nix::sys::signal::Signal::SIGTERM);
        self.wait_exit(PATIENCE)
    }
}

impl Drop for Camd {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Runs camd to completion (for start-up failures) and returns (exit code, stderr).
pub fn run_to_exit(args: &[&str]) -> (Option<i32>, String) {
    let output = Command::new(CAMD)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run camd");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// Runs `program` with `args` under coreutils' `timeout` (a player that hangs fails the test
/// instead of hanging it); its status, stdout and stderr.
pub fn run_bounded(program: &str, args: &[String], stdin: Option<&[u8]>) -> (bool, String, String) {
    run_bounded_for(PATIENCE, program, args, stdin)
}

/// [`run_bounded`] with its own time limit (for long simulations).
pub fn run_bounded_for(
    limit: Duration,
    program: &str,
    args: &[String],
    stdin: Option<&[u8]>,
) -> (bool, String, String) {
    let limit = limit.as_secs().to_string();
    let mut child = Command::new("timeout")
        .arg(&limit)
        .arg(program)
        .args(args)
        .stdin(if stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{program} runs (scripts/install-test-deps.sh): {e}"));
    if let Some(bytes) = stdin {
        let mut pipe = child.stdin.take().unwrap();
        let bytes = bytes.to_vec();
        std::thread::spawn(move || {
            let _ = pipe.write_all(&bytes);
        });
    }
    let out = child.wait_with_output().expect("player output");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
