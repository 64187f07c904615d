//! Benchmark: control-socket transactions — a one-parameter `set` a few frames ahead
//! — over the Unix socket, beside a bare echo server on the same socket type in the same run.
//!
//! Both servers run on one tokio runtime shaped like the daemon's (multi-threaded, two
//! workers); the control server is the library's own, in front of a simulated camera whose
//! frame thread runs as in `camd --sim`. The same client code drives both: it writes a request
//! line, reads the answer line and parses it as JSON, checking the echoed `id`. Two
//! measurements per server, alternating between the servers so that load from elsewhere on the
//! machine hits both alike:
//!
//! - round trip: one request in flight, p50 and p99 of the time from write to answer;
//! - throughput: requests pipelined (a writer thread sends them all, the reader reads the
//!   answers), requests per second.
//!
//! Each measurement stops after a bounded count of requests or a bounded time, whichever comes
//! first. Prints each server's median over the rounds and the ratios control / echo.
//!
//! Run: `cargo bench -p camd --bench control` (`CAMD_BENCH_QUICK=1` or `-- --quick` for a
//! short smoke run).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt};

use camd::camera::{CameraSetup, FrameThread, FrameThreadHooks};
use camd::config::{ControlSettings, DEFAULT_CONTROL_CLIENTS, DEFAULT_EVENT_QUEUE};
use camd::control::ControlServer;
use camd::framepars::params::p;
use camd::hw::BackendKind;
use camd::sim::{ClockMode, SimConfig, Simulator};

/// Frame rate of the simulated camera (the daemon's default order of magnitude).
const FPS: f64 = 30.0;
/// How far ahead each transaction aims: inside the ring, beyond the exposure's latency.
const AHEAD: &str = "+6";

/// SCHED_FIFO priority of the frame thread in the shipped configuration (systemd/camd.toml).
const SHIPPED_FIFO_PRIORITY: u8 = 40;

/// The frame thread scheduled as on the camera (SCHED_FIFO), where the system permits it.
struct ShippedScheduling;

impl FrameThreadHooks for ShippedScheduling {
    fn enter(&mut self) {
        let policy = camd::service::ThreadPolicy {
            fifo_priority: Some(SHIPPED_FIFO_PRIORITY),
            cpu: None,
        };
        let (_, result) = camd::service::realtime::apply_to_current_thread(&policy);
        match result {
            Ok(()) => println!("frame thread: SCHED_FIFO {SHIPPED_FIFO_PRIORITY}, as shipped"),
            Err(e) => println!("frame thread: normal scheduling ({e})"),
        }
    }
}

struct Limits {
    rounds: usize,
    round_trips: usize,
    pipelined: usize,
    time: Duration,
}

/// The request of the `n`th transaction: the exposure alternates, so every one is a change.
fn request(n: u64) -> Vec<u8> {
    let line = json!({
        "id": n,
        "op": "set",
        "port": 0,
        "frame": AHEAD,
        "params": {"EXPOS": 1000 + (n % 2) * 1000},
    });
    let mut bytes = serde_json::to_vec(&line).expect("serialize");
    bytes.push(b'\n');
    bytes
}

/// Reads one answer line and checks that it is JSON carrying the id `n`: `None` at the end of
/// the stream, else whether it also says `"ok": true` (the control server's success; the echo
/// of a request has no `ok`).
fn answer(reader: &mut impl BufRead, line: &mut Vec<u8>, n: u64) -> Option<bool> {
    line.clear();
    if reader.read_until(b'\n', line).expect("read an answer") == 0 {
        return None;
    }
    let value: Value = serde_json::from_slice(line).expect("a JSON answer");
    assert_eq!(value["id"], n, "answers come in request order");
    Some(value["ok"] == true)
}

fn connect(path: &Path) -> (UnixStream, BufReader<UnixStream>) {
    let stream = UnixStream::connect(path).expect("connect");
    let reader = BufReader::new(stream.try_clone().expect("clone the stream"));
    (stream, reader)
}

/// Round trips, one request in flight: (sorted latencies in µs, answers that were ok).
fn round_trips(path: &Path, limits: &Limits, first_id: u64) -> (Vec<f64>, usize) {
    let (mut stream, mut reader) = connect(path);
    let mut line = Vec::new();
    let mut latencies = Vec::with_capacity(limits.round_trips);
    let mut ok = 0;
    let deadline = Instant::now() + limits.time;
    for i in 0..limits.round_trips as u64 {
        let n = first_id + i;
        let bytes = request(n);
        let started = Instant::now();
        stream.write_all(&bytes).expect("write a request");
        let success = answer(&mut reader, &mut line, n).expect("an answer before the close");
        ok += usize::from(success);
        latencies.push(started.elapsed().as_secs_f64() * 1e6);
        if Instant::now() >= deadline {
            break;
        }
    }
    latencies.sort_by(f64::total_cmp);
    (latencies, ok)
}

/// Pipelined requests: (requests per second, requests answered, answers that were ok).
///
/// A writer thread sends the requests (until all are sent or the time is up) and then shuts
/// its side of the connection; both servers answer what they have read and then close, so the
/// reader reads answers until the end of the stream.
fn pipelined(path: &Path, limits: &Limits, first_id: u64) -> (f64, usize, usize) {
    let (stream, mut reader) = connect(path);
    // All request lines are built before the clock starts, as in the round-trip loop.
    let lines: Vec<Vec<u8>> = (0..limits.pipelined as u64)
        .map(|i| request(first_id + i))
        .collect();
    let deadline = Instant::now() + limits.time;
    let started = Instant::now();
    let writer = std::thread::spawn(move || {
        let mut stream = stream;
        let mut sent = 0usize;
        for bytes in &lines {
            if Instant::now() >= deadline || stream.write_all(bytes).is_err() {
                break;
            }
            sent += 1;
        }
        let _ = stream.shutdown(std::net::Shutdown::Write);
        sent
    });
    let mut line = Vec::new();
    let (mut answered, mut ok) = (0usize, 0usize);
    while let Some(success) = answer(&mut reader, &mut line, first_id + answered as u64) {
        answered += 1;
        ok += usize::from(success);
    }
    let elapsed = started.elapsed().as_secs_f64();
    let sent = writer.join().expect("the writer thread");
    assert_eq!(answered, sent, "every request sent was answered");
    (answered as f64 / elapsed, answered, ok)
}

/// A bare echo server: every line read is written back as it is.
async fn echo_server(listener: tokio::net::UnixListener) {
    loop {
        let Ok((stream, _)) = listener.accept().await else {
            return;
        };
        tokio::spawn(async move {
            let (read, mut write) = stream.into_split();
            let mut reader = tokio::io::BufReader::new(read);
            let mut line = Vec::new();
            loop {
                line.clear();
                match reader.read_until(b'\n', &mut line).await {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {
                        if write.write_all(&line).await.is_err() {
                            return;
                        }
                    }
                }
            }
        });
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let index = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[index]
}

fn median(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

#[derive(Default)]
struct Figures {
    p50: Vec<f64>,
    p99: Vec<f64>,
    rate: Vec<f64>,
}

impl Figures {
    /// One round against the server at `path`; `must_be_ok`: every answer must be a success.
    fn round(&mut self, path: &Path, limits: &Limits, first_id: u64, must_be_ok: bool) -> usize {
        let (latencies, ok) = round_trips(path, limits, first_id);
        assert!(!must_be_ok || ok == latencies.len(), "a transaction failed");
        self.p50.push(percentile(&latencies, 0.50));
        self.p99.push(percentile(&latencies, 0.99));
        let (rate, answered, ok) = pipelined(path, limits, first_id + latencies.len() as u64);
        assert!(
            !must_be_ok || ok == answered,
            "a pipelined transaction failed"
        );
        self.rate.push(rate);
        latencies.len() + answered
    }

    fn medians(&self) -> (f64, f64, f64) {
        (
            median(self.p50.clone()),
            median(self.p99.clone()),
            median(self.rate.clone()),
        )
    }
}

fn main() {
    // `cargo bench` passes --bench; a quick mode for CI smoke runs.
    let quick =
        std::env::args().any(|a| a == "--quick") || std::env::var_os("CAMD_BENCH_QUICK").is_some();
    let limits = if quick {
        Limits {
            rounds: 3,
            round_trips: 2_000,
            pipelined: 5_000,
            time: Duration::from_secs(2),
        }
    } else {
        Limits {
            rounds: 7,
            round_trips: 20_000,
            pipelined: 50_000,
            time: Duration::from_secs(5),
        }
    };

    let simulator = Simulator::new(SimConfig {
        ports: 1,
        clock: ClockMode::FreeRunning,
        initial_period_ns: (1e9 / FPS) as u64,
        circbuf_bytes: 1 << 20,
    })
    .expect("simulator");
    let mut camera = CameraSetup::for_backend(BackendKind::Sim, 1, FPS);
    // No image thread here: the compressor stays off, the frame thread runs as usual.
    camera.initial.push((p::COMPRESSOR_RUN, 0));
    let (frame_thread, camera) =
        FrameThread::start_with(simulator.hardware(), &camera, Box::new(ShippedScheduling))
            .expect("frame thread");

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    let dir = tempfile::tempdir().expect("temporary directory");
    let control_path = dir.path().join("control.sock");
    let echo_path: PathBuf = dir.path().join("echo.sock");
    let settings = ControlSettings {
        tcp: None,
        token: None,
        max_clients: DEFAULT_CONTROL_CLIENTS,
        event_queue: DEFAULT_EVENT_QUEUE,
    };
    let link = {
        let _entered = runtime.enter();
        camd::api::CameraLink::start(camera).expect("camera link")
    };
    let control = runtime
        .block_on(ControlServer::start(
            &control_path,
            &settings,
            link,
            None,
            None,
        ))
        .expect("control server");
    let echo = {
        let _entered = runtime.enter();
        let listener = tokio::net::UnixListener::bind(&echo_path).expect("echo socket");
        runtime.spawn(echo_server(listener))
    };

    println!(
        "control socket: one-parameter set at \"{AHEAD}\", {FPS} fps simulated camera; \
         {} rounds, each at most {} round trips and {} pipelined requests or {} s",
        limits.rounds,
        limits.round_trips,
        limits.pipelined,
        limits.time.as_secs()
    );
    let (mut ours, mut bare) = (Figures::default(), Figures::default());
    let mut id = 1u64;
    let mut transactions = 0;
    for _ in 0..limits.rounds {
        let n = bare.round(&echo_path, &limits, id, false);
        id += n as u64;
        let n = ours.round(&control_path, &limits, id, true);
        id += n as u64;
        transactions += n;
    }

    // The last transaction landed: its frame has the exposure it asked for.
    let mut check = camd::control::client::Client::connect_unix(&control_path).expect("connect");
    let done = check
        .call(
            "set",
            json!({"port": 0, "frame": AHEAD, "params": {"EXPOS": 1234}}),
        )
        .expect("a last set");
    let got = check
        .call(
            "get",
            json!({"port": 0, "frame": done["frame"], "names": ["EXPOS"]}),
        )
        .expect("get");
    assert_eq!(got["values"]["EXPOS"], 1234, "{got}");

    let (c50, c99, crate_) = ours.medians();
    let (e50, e99, erate) = bare.medians();
    println!(
        "{:<22} {:>10} {:>10} {:>14}",
        "", "p50 µs", "p99 µs", "requests/s"
    );
    println!(
        "{:<22} {c50:>10.1} {c99:>10.1} {crate_:>14.0}",
        "control set"
    );
    println!(
        "{:<22} {e50:>10.1} {e99:>10.1} {erate:>14.0}",
        "echo server"
    );
    println!(
        "ratio control/echo: p50 {:.2}x, p99 {:.2}x, throughput {:.2}x (echo/control {:.2}x)",
        c50 / e50,
        c99 / e99,
        crate_ / erate,
        erate / crate_
    );
    println!("({transactions} transactions applied)");

    echo.abort();
    runtime.block_on(control.stop());
    drop(runtime);
    frame_thread.stop().expect("frame thread stops");
}
