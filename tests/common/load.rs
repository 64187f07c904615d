//! A camera under client load, in one process, for the frame thread's deadline test and its
//! benchmark (`daemon/benches/frame_thread.rs` includes this file).
//!
//! The simulated FPGA runs on its stepped clock, stepped at a fixed rate by a "hardware clock"
//! thread that never waits for camd (as the FPGA's sync generator does not): a frame thread
//! that falls behind sees it as missed syncs and late sequencer writes. The daemon's parts
//! that reach the frame thread run on top — frame thread, control server, HTTP server with its
//! parameter routes — and real clients load them over their sockets:
//!
//! - scripting clients, each owning one (port, gain) pair: `set` the gain a few frames ahead
//!   (as fast as they can, or once per frame), a `get` and a `wait` now and then;
//! - HTTP clients: parameter reads of past, current and future frames, exposure writes, the
//!   status.
//!
//! The compressors are off: the image path never reaches the frame thread (it reads the
//! rings and the past ring), and a stepped simulator compresses inside its step, which would
//! hold the simulated bus for the frame's coding.
//!
//! Afterwards every frame the sensor captured is checked against what the scripts set for it
//! (the latest write at or before the frame), and the frame thread's counters are read: late
//! commands, missed syncs, per-sync work time, sync-to-work delay.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde_json::json;

use camd::camera::{CameraSetup, FrameThread};
use camd::control::client::Client;
use camd::control::{ControlServer, ControlSettings};
use camd::framepars::params::{GAIN_ONE, p};
use camd::hw::mt9p006;
use camd::service::{FrameThreadSetup, ThreadPolicy};
use camd::sim::{ClockMode, SimConfig, Simulator};

/// How the scripting clients pace their transactions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// One transaction per frame (wait for the next frame, then set).
    PerFrame,
    /// Back to back, as fast as the answers come.
    FlatOut,
}

#[derive(Debug, Clone)]
pub struct LoadSetup {
    pub fps: f64,
    pub ports: usize,
    /// Frames the hardware clock runs.
    pub frames: u32,
    pub scripts: usize,
    pub pace: Pace,
    pub http_clients: usize,
}

#[derive(Debug, Default)]
pub struct LoadReport {
    pub frames: u32,
    pub seconds: f64,
    /// Frames whose captured gains were checked, and those that were wrong.
    pub checked: u64,
    pub wrong: Vec<String>,
    pub late_commands: u64,
    pub sequencer_errors: u64,
    pub missed_syncs: u64,
    pub transactions: u64,
    pub refused: u64,
    pub http_replies: u64,
    /// The frame thread's work per frame sync while the load ran, µs.
    pub work_p99_us: f64,
    pub work_max_us: f64,
    /// The hardware clock's longest step (the simulated bus is held for it) and longest
    /// interval between two syncs, µs.
    pub step_max_us: f64,
    pub sync_interval_max_us: f64,
    /// Syncs the simulated hardware itself delivered more than two periods late: its clock
    /// thread (SCHED_FIFO above everything camd runs) was held off its CPU, which only the
    /// machine under the test can do. Frames just after such a stall can be late through no
    /// fault of camd; they are counted in `excused`, not checked.
    pub clock_stalls: u64,
    /// Syncs the frame thread (SCHED_FIFO above everything but the hardware clock) had not
    /// begun a whole period later, though the hardware delivered them on time: it was not
    /// given a CPU. Its own work per sync is `work_max_us`, far below the period; frames
    /// just after are excused like those after a clock stall.
    pub frame_thread_held_off: u64,
    pub excused: u64,
}

/// Frames after a stall of the simulated hardware's clock whose settings are not checked: the
/// stall plus the look-ahead the frame thread programs with, with margin.
const EXCUSED_AFTER_STALL: u32 = 16;

/// Real-time priorities: the hardware clock above the frame thread, both above everything
/// else (the clients, the servers, whatever else the machine runs).
const CLOCK_PRIORITY: u8 = 60;
const FRAME_THREAD_PRIORITY: u8 = 50;

/// The gains the scripts cycle through.
const GAINS: [f64; 4] = [1.0, 1.5, 2.0, 3.0];

/// Runs the load; `Err` with the reason when this machine cannot run it (no permission for
/// real-time scheduling: without it the deadline says nothing about camd).
pub fn run(setup: &LoadSetup) -> Result<LoadReport, String> {
    let period = Duration::from_secs_f64(1.0 / setup.fps);
    let sim = Arc::new(
        Simulator::new(SimConfig {
            ports: setup.ports,
            clock: ClockMode::Stepped,
            initial_period_ns: period.as_nanos() as u64,
            circbuf_bytes: 1 << 20,
        })
        .map_err(|e| format!("simulator: {e}"))?,
    );
    sim.set_inspection_limits(camd::sim::InspectionLimits {
        register_writes: 0,
        i2c_transactions: 0,
        captured_frames: 1 << 16,
    });
    let hw = sim.hardware();
    let camera_setup = CameraSetup {
        ports: setup.ports,
        fps: setup.fps,
        initial: vec![
            (p::COMPRESSOR_RUN, 0),
            (p::WOI_WIDTH, 512),
            (p::WOI_HEIGHT, 384),
            (p::EXPOS, 200),
        ],
    };
    // Probe the permission on a thread of our own first.
    let probe = std::thread::spawn(|| {
        camd::service::realtime::apply_to_current_thread(&ThreadPolicy {
            fifo_priority: Some(1),
            cpu: None,
        })
        .1
    })
    .join()
    .map_err(|_| "the probe thread panicked".to_string())?;
    if let Err(e) = probe {
        return Err(format!(
            "real-time scheduling is not permitted here ({e}); this needs root or CAP_SYS_NICE"
        ));
    }
    let hooks = FrameThreadSetup {
        policy: ThreadPolicy {
            fifo_priority: Some(FRAME_THREAD_PRIORITY),
            cpu: None,
        },
        fault: None,
    }
    .into_hooks();
    let (frame_thread, camera) =
        FrameThread::start_with(hw.clone(), &camera_setup, hooks).map_err(|e| e.to_string())?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let socket: PathBuf = dir.path().join("control.sock");
    let link = {
        let _entered = runtime.enter();
        camd::api::CameraLink::start(camera.clone()).map_err(|e| e.to_string())?
    };
    let control = runtime
        .block_on(ControlServer::start(
            &socket,
            &ControlSettings {
                tcp: None,
                token: None,
                max_clients: 64,
                event_queue: 1024,
            },
            link.clone(),
            None,
            None,
        ))
        .map_err(|e| e.to_string())?;
    let listener = runtime
        .block_on(camd::http::bind("127.0.0.1:0".parse().unwrap()))
        .map_err(|e| e.to_string())?;
    let addr = listener.local_addr().map_err(|e| e.to_string())?;
    let state = Arc::new(camd::http::HttpState {
        camera: link,
        images: None,
        params_api: Some(Arc::new(camd::http::params::ParamsApi::default())),
        dsi: None,
        rtsp_port: None,
        status_sections: Vec::new(),
        metrics: None,
    });
    let (stop_http, http_stopped) = tokio::sync::oneshot::channel::<()>();
    let http = runtime.spawn(camd::http::serve(
        vec![camd::http::Endpoint::api(listener, state)],
        async {
            let _ = http_stopped.await;
        },
    ));

    // Set by the clock after its last measured frame; `clients_done` once every client has
    // stopped (the clock keeps the frames coming until then, so no client's wait hangs).
    let stop = Arc::new(AtomicBool::new(false));
    let clients_done = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Counters::default());
    // The hardware clock: one sync of every port per period, never waiting for camd; it
    // collects the sensors' captured settings as it goes (the record is bounded).
    let clock = {
        let sim = sim.clone();
        let watched = camera.clone();
        let (stop, clients_done) = (stop.clone(), clients_done.clone());
        let frames = setup.frames;
        let ports = setup.ports;
        std::thread::Builder::new()
            .name("hw-clock".into())
            .spawn(move || {
                let _ = camd::service::realtime::apply_to_current_thread(&ThreadPolicy {
                    fifo_priority: Some(CLOCK_PRIORITY),
                    cpu: None,
                });
                let mut captured: Vec<BTreeMap<u32, [u16; 4]>> = vec![BTreeMap::new(); ports];
                let start = Instant::now();
                let mut due = start + period;
                let (mut step_max, mut interval_max) = (Duration::ZERO, Duration::ZERO);
                let mut stalls: Vec<u32> = Vec::new();
                let mut held_off: Vec<u32> = Vec::new();
                let mut previous: Option<camd::frameno::FrameNo> = None;
                let mut last = start;
                for n in 1..=frames {
                    if let Some(wait) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                    // The frame thread publishes a frame when it begins it: one not begun by
                    // the next sync was held off (ports sync together; port 0 stands for all).
                    if let (Some(previous), Some(port)) = (previous, watched.port(0)) {
                        if !port.clock.now().frame.reached(previous) {
                            held_off.push(previous.get());
                        }
                    }
                    // Syncs are at least a period apart, as a sync generator's are: a clock
                    // thread woken late by the machine does not catch up in a burst.
                    let stepped = Instant::now();
                    let synced = sim.step();
                    step_max = step_max.max(stepped.elapsed());
                    interval_max = interval_max.max(stepped - last);
                    if n > 1 && stepped - last > period * 2 {
                        if let Some(&(_, frame)) = synced.first() {
                            stalls.push(frame.get());
                        }
                    }
                    previous = synced.first().map(|&(_, frame)| frame);
                    last = stepped;
                    due = due.max(stepped) + period;
                    if n % 1024 == 0 || n == frames {
                        for (port, record) in captured.iter_mut().enumerate() {
                            record.extend(
                                sim.drain_captured(port)
                                    .into_iter()
                                    .map(|c| (c.frame.get(), c.gain_codes)),
                            );
                        }
                    }
                }
                let elapsed = start.elapsed();
                stop.store(true, Ordering::Release);
                let grace = Instant::now() + Duration::from_secs(30);
                while !clients_done.load(Ordering::Acquire) && Instant::now() < grace {
                    std::thread::sleep(period);
                    sim.step();
                }
                (captured, elapsed, step_max, interval_max, stalls, held_off)
            })
            .map_err(|e| e.to_string())?
    };

    // Wait for the first frames to pass (start-up programming) before the load starts.
    let first = camera.port(0).expect("port 0").clock.now().frame;
    camera
        .port(0)
        .unwrap()
        .clock
        .wait_blocking(first + 10, Duration::from_secs(30))
        .ok_or("the frame clock did not move")?;

    // The window measured: from here to the end of the load.
    let work_before = camera.status().work.snapshot();
    let mut missed_before = 0;
    for port in 0..setup.ports {
        let inspection = camera
            .inspect_blocking(port)
            .map_err(|e| e.to_string())?
            .ok_or("no such port")?;
        missed_before += inspection.stats.missed_syncs;
    }
    let mut scripts = Vec::new();
    for index in 0..setup.scripts {
        let socket = socket.clone();
        let stop = stop.clone();
        let counters = counters.clone();
        let (port, param) = (
            index % setup.ports,
            ["GAINR", "GAINB"][(index / setup.ports) % 2],
        );
        let pace = setup.pace;
        scripts.push(std::thread::spawn(move || {
            script(&socket, port, param, pace, &stop, &counters)
        }));
    }
    let mut clients = Vec::new();
    for index in 0..setup.http_clients {
        let stop = stop.clone();
        let counters = counters.clone();
        let port = index % setup.ports;
        clients.push(std::thread::spawn(move || {
            http_client(addr, index % 4, port, &stop, &counters)
        }));
    }

    let writes: Vec<ScriptWrites> = scripts
        .into_iter()
        .map(|s| s.join().expect("script"))
        .collect();
    for client in clients {
        client.join().expect("HTTP client");
    }
    clients_done.store(true, Ordering::Release);
    let (captured, elapsed, step_max, interval_max, mut stalls, held_off) =
        clock.join().map_err(|_| "the clock thread panicked")?;
    let mut report = LoadReport {
        frames: setup.frames,
        seconds: elapsed.as_secs_f64(),
        transactions: counters.transactions.load(Ordering::Relaxed),
        refused: counters.refused.load(Ordering::Relaxed),
        http_replies: counters.http.load(Ordering::Relaxed),
        step_max_us: step_max.as_secs_f64() * 1e6,
        sync_interval_max_us: interval_max.as_secs_f64() * 1e6,
        clock_stalls: stalls.len() as u64,
        frame_thread_held_off: held_off.len() as u64,
        ..LoadReport::default()
    };
    stalls.extend(held_off);
    // The ports sync together, so one frame number per stall serves them all.
    let excused = |frame: u32| {
        stalls
            .iter()
            .any(|&s| frame.wrapping_sub(s).wrapping_add(2) < EXCUSED_AFTER_STALL + 2)
    };
    // Every captured frame from the script's first write on against its writes.
    for ScriptWrites {
        port,
        gain_index,
        writes,
    } in &writes
    {
        let mut by_frame: BTreeMap<u32, u16> = BTreeMap::new();
        for &(frame, code) in writes {
            by_frame.insert(frame, code);
        }
        let Some((&first_write, _)) = by_frame.iter().next() else {
            continue;
        };
        for (&frame, codes) in captured[*port].range(first_write..) {
            let want = by_frame.range(..=frame).next_back().map(|(_, &c)| c);
            if let Some(want) = want {
                if excused(frame) {
                    report.excused += 1;
                    continue;
                }
                report.checked += 1;
                if codes[*gain_index] != want {
                    report.wrong.push(format!(
                        "port {port} frame {frame}: gain code {} want {want}",
                        codes[*gain_index]
                    ));
                }
            }
        }
    }
    for port in 0..setup.ports {
        let inspection = camera
            .inspect_blocking(port)
            .map_err(|e| e.to_string())?
            .ok_or("no such port")?;
        report.late_commands += inspection.stats.late.max(inspection.sequencers.late);
        report.sequencer_errors += inspection.stats.sequencer_errors;
        report.missed_syncs += inspection.stats.missed_syncs;
    }
    report.missed_syncs -= missed_before;
    let work = camera.status().work.since(&work_before);
    report.work_p99_us = work.p99_us;
    report.work_max_us = work.max_us;

    let _ = stop_http.send(());
    runtime.block_on(async {
        let _ = http.await;
        control.stop().await;
    });
    frame_thread.stop().map_err(|e| e.to_string())?;
    runtime.shutdown_timeout(Duration::from_secs(1));
    Ok(report)
}

/// What one script wrote: its port, the index of its gain in the captured codes, and
/// (frame, gain code) for every transaction answered.
struct ScriptWrites {
    port: usize,
    gain_index: usize,
    writes: Vec<(u32, u16)>,
}

#[derive(Default)]
struct Counters {
    transactions: AtomicU64,
    refused: AtomicU64,
    http: AtomicU64,
}

/// One scripting client, until `stop`.
fn script(
    socket: &std::path::Path,
    port: usize,
    param: &str,
    pace: Pace,
    stop: &AtomicBool,
    counters: &Counters,
) -> ScriptWrites {
    let gain_index = if param == "GAINR" { 0 } else { 2 };
    let mut writes = Vec::new();
    let mut client = Client::connect_unix(socket).expect("control socket");
    client
        .set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let mut n: u64 = 0;
    while !stop.load(Ordering::Acquire) {
        n += 1;
        if pace == Pace::PerFrame {
            let _ = client.call("wait", json!({"port": port, "frame": "+1"}));
        }
        // 3..12 frames ahead: beyond the gains' latency, inside the ring and past it.
        let ahead = 3 + (n * 7 % 10);
        let gain = GAINS[(n % GAINS.len() as u64) as usize];
        let value = (gain * GAIN_ONE as f64) as u32;
        let answer = client.call(
            "set",
            json!({"port": port, "frame": format!("+{ahead}"), "params": {param: value}}),
        );
        match answer {
            Ok(result) => {
                let frame = result["frame"].as_u64().expect("frame") as u32;
                writes.push((frame, mt9p006::gain_to_code(gain)));
                counters.transactions.fetch_add(1, Ordering::Relaxed);
            }
            // A refusal (the frame moved on meanwhile) changes nothing: counted, not checked.
            Err(_) => {
                counters.refused.fetch_add(1, Ordering::Relaxed);
            }
        }
        if n % 8 == 0 {
            let _ = client.call(
                "get",
                json!({"port": port, "frame": "now", "names": [param]}),
            );
        }
        if n % 32 == 0 && pace == Pace::FlatOut {
            let _ = client.call("wait", json!({"port": port, "frame": "+1"}));
        }
    }
    ScriptWrites {
        port,
        gain_index,
        writes,
    }
}

/// One HTTP client of kind `kind` on `port`: 0 reads a past and the current frame's
/// parameters, 1 a future frame's, 2 the status, 3 writes the exposure a few frames ahead.
fn http_client(addr: SocketAddr, kind: usize, port: usize, stop: &AtomicBool, counters: &Counters) {
    let mut n: u32 = 0;
    while !stop.load(Ordering::Acquire) {
        n += 1;
        let (method, path, body) = match kind {
            0 => (
                "GET",
                format!(
                    "/api/v1/ports/{port}/params?names=EXPOS,GAINR&frame=-{}",
                    n % 8
                ),
                None,
            ),
            1 => (
                "GET",
                format!(
                    "/api/v1/ports/{port}/params?names=GAINB&frame=%2B{}",
                    3 + n % 30
                ),
                None,
            ),
            2 => ("GET", "/api/v1/status".to_string(), None),
            _ => (
                "POST",
                format!("/api/v1/ports/{port}/params"),
                Some(json!({"frame": "+6", "params": {"EXPOS": 200 + n % 2 * 100}}).to_string()),
            ),
        };
        let Ok(mut stream) = TcpStream::connect(addr) else {
            continue;
        };
        let _ = stream.set_read_timeout(Some(Duration::from_secs(10)));
        let mut request =
            format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
        if let Some(body) = &body {
            request.push_str(&format!(
                "Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
                body.len()
            ));
        } else {
            request.push_str("\r\n");
        }
        if stream.write_all(request.as_bytes()).is_err() {
            continue;
        }
        let mut raw = Vec::new();
        if stream.read_to_end(&mut raw).is_err() {
            continue;
        }
        let reply = super::parse_reply(&raw);
        // A write may be too late for a frame that started meanwhile: 409, its own business.
        assert!(
            reply.status == 200 || (kind == 3 && reply.status == 409),
            "{method} {path}: HTTP {} {}",
            reply.status,
            String::from_utf8_lossy(&reply.body)
        );
        counters.http.fetch_add(1, Ordering::Relaxed);
    }
}
