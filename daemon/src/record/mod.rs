//! Recording: the compressed frames of any ports into Matroska files under configured roots,
//! frame-exact, from a start frame that may be in the past (pre-trigger from the ring).
//!
//! - [`Recorder`]: the `record_start` / `record_stop` / `record_status` operations
//!   ([`crate::api::RecordControl`]), the recordings and their events;
//! - [`paths`]: a recording's directory under its root, opened component by component without
//!   following symlinks, so no request reaches outside the root;
//! - [`writer`]: one thread per recorded port that follows the port's frames through the image
//!   domain's look-up and writes each into the file;
//! - [`mkv`]: the Matroska writer; [`check`]: the reader behind `camd record check`,
//!   `--repair` and `camd record export`.
//!
//! The writers pull frames; nothing pushes to them. A writer reads the next frame's snapshot,
//! or its record straight from the ring (checked before and after the copy), and when the disk
//! falls so far behind that the ring has overwritten a frame it counts the frame as dropped and
//! goes on: the frame thread, the image thread and the servers never wait for a recording, and
//! a recording holds one frame in memory at a time.

pub mod check;
pub mod mkv;
pub mod paths;
pub mod writer;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde_json::{Value, json};
use tokio::sync::{broadcast, watch};

use crate::api::RecordControl;
use crate::api::ops::OpError;
use crate::api::protocol::{FrameSpec, RecordEnd, RecordFrom, RecordStartRequest, code};
use crate::circbuf::store::PortStore;
use crate::frameno::FrameNo;
use crate::images::{ImageService, LocateError, Lookup, lookup};

/// Segment tag names camd writes.
pub const TAG_PORT: &str = "CAMD_PORT";
pub const TAG_FIRST_FRAME: &str = "CAMD_FIRST_FRAME";
pub const TAG_EPOCH: &str = "CAMD_EPOCH_US";
pub const TAG_BAYER: &str = "CAMD_BAYER";
pub const TAG_RECORDING: &str = "CAMD_RECORDING";

/// Most ports being recorded at once (over all recordings).
pub const MAX_WRITERS: usize = 16;
/// Finished recordings kept for `record_status`.
const KEEP_FINISHED: usize = 32;
/// How far after the newest frame a recording may be set to start.
pub const MAX_START_AHEAD: u32 = 100_000;
/// Events queued per subscriber before the oldest are dropped.
const EVENT_QUEUE: usize = 256;

/// `[record]`, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSettings {
    /// Named roots; a request picks one by name (the first by default).
    pub roots: Vec<(String, PathBuf)>,
    /// Roll over to a new file before one grows past this.
    pub max_file_bytes: u64,
    /// fsync after this many clusters (0: not by count).
    pub fsync_clusters: u32,
    /// fsync at the first cluster end this long after the last (`None`: not by time).
    pub fsync_interval: Option<Duration>,
}

impl Default for RecordSettings {
    fn default() -> Self {
        RecordSettings {
            roots: Vec::new(),
            max_file_bytes: 4 << 30,
            fsync_clusters: 1,
            fsync_interval: None,
        }
    }
}

/// Where a port's recording ends, in frames or time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndAt {
    Open,
    /// After this frame.
    Frame(FrameNo),
    /// Before the first frame this long after the first recorded one.
    Duration(Duration),
}

/// The state of one recorded port, as `record_status` reports it.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PortProgress {
    pub state: &'static str,
    pub frames_written: u64,
    pub bytes: u64,
    pub first_frame: Option<u32>,
    pub last_written: Option<u32>,
    /// The frame after which the port stops, once known.
    pub stop_after: Option<u32>,
    /// Frame numbers the compressor skipped (never compressed).
    pub skipped: Counted,
    /// Frames overwritten in the ring before the writer copied them (the disk fell behind).
    pub dropped: Counted,
    pub files: Vec<String>,
    pub error: Option<Value>,
    /// CPU time of the port's writer thread so far (user + system), milliseconds.
    pub writer_cpu_ms: f64,
}

/// A count and the first frames it counted.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Counted {
    pub count: u64,
    /// The first [`Counted::KEEP`] of them.
    pub frames: Vec<u32>,
}

impl Counted {
    pub const KEEP: usize = 1000;

    pub fn add(&mut self, frame: u32) {
        self.count += 1;
        if self.frames.len() < Self::KEEP {
            self.frames.push(frame);
        }
    }
}

/// One port of a recording: what its writer was asked, and how far it got.
pub struct PortJob {
    pub port: usize,
    pub start: FrameNo,
    pub end: EndAt,
    /// Set by `record_stop`: the last frame to write (`u64::MAX`: not set).
    stop_after: AtomicU64,
    /// Set when camd shuts down: finish after the frame being written.
    shutdown: AtomicBool,
    progress: Mutex<PortProgress>,
}

impl PortJob {
    fn progress(&self) -> std::sync::MutexGuard<'_, PortProgress> {
        self.progress.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The last frame to write, if `record_stop` set one.
    pub fn stop_after(&self) -> Option<FrameNo> {
        match self.stop_after.load(Ordering::Acquire) {
            u64::MAX => None,
            f => Some(FrameNo(f as u32)),
        }
    }

    pub fn shutting_down(&self) -> bool {
        self.shutdown.load(Ordering::Acquire)
    }

    /// Updates the progress (the writer's side).
    pub fn update<R>(&self, change: impl FnOnce(&mut PortProgress) -> R) -> R {
        change(&mut self.progress())
    }
}

/// A recording: its ports' jobs, its directory, its closed flag.
pub struct Recording {
    pub id: String,
    pub root: String,
    pub dir: PathBuf,
    pub epoch_us: u64,
    pub started_unix_ms: u64,
    pub ports: Vec<Arc<PortJob>>,
    running: AtomicUsize,
    closed: watch::Sender<bool>,
}

impl Recording {
    fn status(&self) -> Value {
        let ports: Vec<Value> = self
            .ports
            .iter()
            .map(|job| {
                let progress = job.progress().clone();
                let mut value = serde_json::to_value(progress).unwrap_or_default();
                value["port"] = job.port.into();
                value["start_frame"] = job.start.get().into();
                match job.end {
                    EndAt::Frame(f) => value["last_frame"] = f.get().into(),
                    EndAt::Duration(d) => value["duration_ms"] = (d.as_millis() as u64).into(),
                    EndAt::Open => {}
                }
                value
            })
            .collect();
        let failed = ports.iter().any(|p| p["state"] == "failed");
        let state = if self.running.load(Ordering::Acquire) > 0 {
            "recording"
        } else if failed {
            "failed"
        } else {
            "finished"
        };
        json!({
            "recording": self.id,
            "root": self.root,
            "dir": self.dir.display().to_string(),
            "state": state,
            "epoch_us": self.epoch_us,
            "started_unix_ms": self.started_unix_ms,
            "ports": ports,
        })
    }

    fn is_running(&self) -> bool {
        self.running.load(Ordering::Acquire) > 0
    }
}

/// Where a recording's events go.
#[derive(Clone)]
pub struct Events(broadcast::Sender<Value>);

impl Events {
    /// Sends an event; never waits (a slow subscriber loses the oldest).
    pub fn send(&self, recording: &str, port: usize, kind: &str, mut details: Value) {
        if !details.is_object() {
            details = json!({});
        }
        details["event"] = "record".into();
        details["kind"] = kind.into();
        details["recording"] = recording.into();
        details["port"] = port.into();
        let _ = self.0.send(details);
    }
}

/// The recorder: every recording of this camd.
pub struct Recorder {
    settings: RecordSettings,
    images: Arc<ImageService>,
    runtime: tokio::runtime::Handle,
    state: Mutex<State>,
    events: Events,
}

#[derive(Default)]
struct State {
    next_id: u64,
    recordings: Vec<Arc<Recording>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

fn op_error(code: &'static str, message: impl Into<String>) -> OpError {
    OpError::new(code, message)
}

impl Recorder {
    pub fn new(
        settings: RecordSettings,
        images: Arc<ImageService>,
        runtime: tokio::runtime::Handle,
    ) -> Arc<Recorder> {
        Arc::new(Recorder {
            settings,
            images,
            runtime,
            state: Mutex::new(State::default()),
            events: Events(broadcast::channel(EVENT_QUEUE).0),
        })
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Ends every recording after the frame being written and waits for the writers.
    pub fn shutdown(&self) {
        let threads = {
            let mut state = self.state();
            for recording in &state.recordings {
                for job in &recording.ports {
                    job.shutdown.store(true, Ordering::Release);
                }
            }
            std::mem::take(&mut state.threads)
        };
        for thread in threads {
            let _ = thread.join();
        }
    }

    fn find(&self, recording: Option<&str>) -> Result<Vec<Arc<Recording>>, OpError> {
        let state = self.state();
        match recording {
            None => Ok(state.recordings.clone()),
            Some(id) => state
                .recordings
                .iter()
                .find(|r| r.id == id)
                .map(|r| vec![r.clone()])
                .ok_or_else(|| {
                    op_error(
                        code::NO_SUCH_RECORDING,
                        format!("no recording \"{id}\" (record_status lists them)"),
                    )
                }),
        }
    }

    fn store(&self, port: usize) -> Result<&Arc<PortStore>, OpError> {
        self.images.store(port).ok_or_else(|| {
            op_error(
                code::NO_SUCH_PORT,
                format!(
                    "port {port} has no image buffer (ports: 0..{})",
                    self.images.stores.len()
                ),
            )
        })
    }

    /// A port's first frame and, if it is already compressed, its timestamp.
    fn start_frame(&self, port: usize, from: RecordFrom) -> Result<(FrameNo, u64), OpError> {
        let store = self.store(port)?;
        let newest = store.newest_frame().ok_or_else(|| {
            op_error(
                "no_frame",
                format!("port {port} has not compressed a frame yet"),
            )
        })?;
        let newest_ts = store.info(newest).map_or(0, |i| i.timestamp_us);
        let gone = |frame: FrameNo, why: String| {
            op_error(
                code::NO_LONGER_AVAILABLE,
                format!(
                    "frame {frame} of port {port} {why}; the oldest frame still held is {}",
                    oldest_valid(store).map_or("none".into(), |f| f.to_string())
                ),
            )
        };
        let frame = match from {
            RecordFrom::Frame(FrameSpec::Now) => FrameNo(newest),
            RecordFrom::Frame(FrameSpec::Behind(n)) => FrameNo(newest) - n,
            RecordFrom::Frame(FrameSpec::Ahead(n)) => FrameNo(newest) + n,
            RecordFrom::Frame(FrameSpec::Absolute(f)) => FrameNo(f),
            RecordFrom::Frame(FrameSpec::Asap) => FrameNo(newest) + 1,
            RecordFrom::Ago { ms } => {
                let since = newest_ts.saturating_sub(ms * 1000);
                // The ring must reach back to `since`: its oldest valid frame at or before it.
                let index = store.index();
                let oldest = index
                    .iter()
                    .find(|i| store.reader().validate(i).is_ok())
                    .copied();
                match oldest {
                    Some(o) if o.timestamp_us <= since => {}
                    _ => {
                        let held = oldest.map_or(0, |o| newest_ts.saturating_sub(o.timestamp_us));
                        return Err(op_error(
                            code::NO_LONGER_AVAILABLE,
                            format!(
                                "port {port}'s ring holds {:.3} s of frames, not {:.3} s",
                                held as f64 / 1e6,
                                ms as f64 / 1e3
                            ),
                        ));
                    }
                }
                index
                    .iter()
                    .find(|i| i.timestamp_us >= since)
                    .map_or(FrameNo(newest), |i| FrameNo(i.frame()))
            }
        };
        let ahead = frame - FrameNo(newest);
        if ahead > MAX_START_AHEAD as i32 {
            return Err(op_error(
                code::OUT_OF_RANGE,
                format!(
                    "frame {frame} is {ahead} frames after port {port}'s newest ({newest}); a recording starts at most {MAX_START_AHEAD} ahead"
                ),
            ));
        }
        if ahead > 0 {
            return Ok((frame, newest_ts));
        }
        let before_first = store
            .first_frame()
            .is_none_or(|first| frame.is_before(FrameNo(first)));
        match lookup(store, frame.get()) {
            Ok(Lookup::Found(located)) => {
                let ts = match located {
                    crate::images::Located::Snapshot(s) => s.info.timestamp_us,
                    crate::images::Located::Ring(i) => i.timestamp_us,
                };
                Ok((frame, ts))
            }
            Ok(Lookup::Ahead { .. }) => Ok((frame, newest_ts)),
            Err(LocateError::Overwritten { .. }) | Err(LocateError::NoFrame { .. }) => {
                Err(gone(frame, "is no longer in the ring".into()))
            }
            Err(_) if before_first => {
                Err(gone(frame, "precedes the first frame camd indexed".into()))
            }
            // Skipped by the compressor: the recording starts there and reports it.
            Err(_) => Ok((frame, newest_ts)),
        }
    }

    fn end_at(start: FrameNo, end: RecordEnd, port: usize) -> Result<EndAt, OpError> {
        Ok(match end {
            RecordEnd::Open => EndAt::Open,
            RecordEnd::Frames(n) => EndAt::Frame(start + (n - 1)),
            RecordEnd::LastFrame(last) => {
                if FrameNo(last).is_before(start) {
                    return Err(op_error(
                        code::OUT_OF_RANGE,
                        format!("last_frame {last} is before port {port}'s start frame {start}"),
                    ));
                }
                if FrameNo(last) - start >= crate::api::protocol::MAX_RECORD_FRAMES as i32 {
                    return Err(op_error(
                        code::OUT_OF_RANGE,
                        "last_frame is too far after the start frame",
                    ));
                }
                EndAt::Frame(FrameNo(last))
            }
            RecordEnd::DurationMs(ms) => EndAt::Duration(Duration::from_millis(ms)),
        })
    }
}

/// The oldest indexed frame whose record is still in the ring.
fn oldest_valid(store: &PortStore) -> Option<u32> {
    store
        .index()
        .into_iter()
        .find(|i| store.reader().validate(i).is_ok())
        .map(|i| i.frame())
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// A directory name from the time: `2026-12-22T10-45-12Z-rec-3`.
fn default_dir(id: &str) -> String {
    let [y, m, d, hh, mm, ss] = crate::circbuf::jpeg::utc_fields(unix_ms() / 1000);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}-{mm:02}-{ss:02}Z-{id}")
}

impl RecordControl for Recorder {
    fn start(&self, request: &RecordStartRequest) -> Result<Value, OpError> {
        let (root_name, root_path) = match &request.root {
            None => self.settings.roots.first(),
            Some(name) => self.settings.roots.iter().find(|(n, _)| n == name),
        }
        .cloned()
        .ok_or_else(|| {
            let known: Vec<&str> = self
                .settings
                .roots
                .iter()
                .map(|(n, _)| n.as_str())
                .collect();
            op_error(
                code::NO_SUCH_ROOT,
                format!(
                    "no recording root \"{}\" (configured: {})",
                    request.root.as_deref().unwrap_or(""),
                    known.join(", ")
                ),
            )
        })?;
        // The path's text first: a hostile path is refused before anything else is looked at.
        if let Some(dir) = &request.dir {
            paths::components(dir)?;
        }
        let ports: Vec<usize> = if request.ports.is_empty() {
            self.images.stores.iter().map(|s| s.port()).collect()
        } else {
            request.ports.clone()
        };
        let mut seen = std::collections::BTreeSet::new();
        for &port in &ports {
            if !seen.insert(port) {
                return Err(op_error(
                    code::BAD_REQUEST,
                    format!("port {port} is listed twice"),
                ));
            }
            self.store(port)?;
        }
        let max_file_bytes = request
            .max_file_bytes
            .unwrap_or(self.settings.max_file_bytes);
        // Everything is checked before anything is created.
        let mut jobs = Vec::with_capacity(ports.len());
        let mut epoch_us = u64::MAX;
        for &port in &ports {
            let (start, ts) = self.start_frame(port, request.from)?;
            let end = Recorder::end_at(start, request.end, port)?;
            epoch_us = epoch_us.min(ts);
            jobs.push((port, start, end));
        }
        // Block times count from the whole second before the earliest frame.
        let epoch_us = epoch_us / 1_000_000 * 1_000_000;
        let names: Vec<String> = jobs.iter().map(|j| writer::file_name(j.0, 1)).collect();
        let (id, rel_dir) = {
            let state = self.state();
            let writers: usize = state
                .recordings
                .iter()
                .filter(|r| r.is_running())
                .map(|r| r.running.load(Ordering::Acquire))
                .sum();
            if writers + jobs.len() > MAX_WRITERS {
                return Err(op_error(
                    code::TOO_MANY_RECORDINGS,
                    format!("{writers} ports are being recorded; at most {MAX_WRITERS} at once"),
                ));
            }
            let id = format!("rec-{}", state.next_id + 1);
            let dir = request.dir.clone().unwrap_or_else(|| default_dir(&id));
            (id, dir)
        };
        let dir = paths::RecordDir::open(&root_path, &rel_dir, &names)?;
        let files = dir.create_files(&names)?;
        let recording = Arc::new(Recording {
            id: id.clone(),
            root: root_name,
            dir: dir.path().to_owned(),
            epoch_us,
            started_unix_ms: unix_ms(),
            ports: jobs
                .iter()
                .map(|&(port, start, end)| {
                    Arc::new(PortJob {
                        port,
                        start,
                        end,
                        stop_after: AtomicU64::new(u64::MAX),
                        shutdown: AtomicBool::new(false),
                        progress: Mutex::new(PortProgress {
                            state: "waiting",
                            stop_after: match end {
                                EndAt::Frame(f) => Some(f.get()),
                                _ => None,
                            },
                            ..Default::default()
                        }),
                    })
                })
                .collect(),
            running: AtomicUsize::new(jobs.len()),
            closed: watch::Sender::new(false),
        });
        let dir = Arc::new(dir);
        let mut threads = Vec::with_capacity(jobs.len());
        for (job, file) in recording.ports.iter().zip(files) {
            let context = writer::Writer {
                job: job.clone(),
                recording: recording.clone(),
                dir: dir.clone(),
                first_file: Some(file),
                store: self.store(job.port)?.clone(),
                images: self.images.clone(),
                runtime: self.runtime.clone(),
                settings: RecordSettings {
                    max_file_bytes,
                    ..self.settings.clone()
                },
                events: self.events.clone(),
            };
            let spawned = std::thread::Builder::new()
                .name(format!("camd-rec-{}", job.port))
                .spawn(move || context.run());
            match spawned {
                Ok(handle) => threads.push(handle),
                Err(e) => {
                    // Those started stop at once; the others never ran.
                    for other in &recording.ports {
                        other.shutdown.store(true, Ordering::Release);
                    }
                    let never_ran = recording.ports.len() - threads.len();
                    recording.running.fetch_sub(never_ran, Ordering::AcqRel);
                    return Err(op_error(
                        code::INTERNAL,
                        format!("cannot start a writer thread: {e}"),
                    ));
                }
            }
        }
        let answer = recording.status();
        {
            let mut state = self.state();
            state.next_id += 1;
            state.threads.retain(|t| !t.is_finished());
            state.threads.extend(threads);
            state.recordings.push(recording.clone());
            let finished: Vec<usize> = (0..state.recordings.len())
                .filter(|&i| !state.recordings[i].is_running())
                .collect();
            if finished.len() > KEEP_FINISHED {
                let drop_n = finished.len() - KEEP_FINISHED;
                let doomed: Vec<String> = finished[..drop_n]
                    .iter()
                    .map(|&i| state.recordings[i].id.clone())
                    .collect();
                state.recordings.retain(|r| !doomed.contains(&r.id));
            }
        }
        for job in &recording.ports {
            self.events.send(
                &id,
                job.port,
                "started",
                json!({"start_frame": job.start.get(), "dir": recording.dir.display().to_string()}),
            );
        }
        Ok(answer)
    }

    fn stop(&self, recording: Option<&str>) -> Result<Value, OpError> {
        let recordings = self.find(recording)?;
        let mut stopped = Vec::new();
        for recording in recordings.iter().filter(|r| r.is_running()) {
            let mut ports = Vec::new();
            for job in &recording.ports {
                let Ok(store) = self.store(job.port) else {
                    continue;
                };
                // The newest frame compressed by now is the last one recorded (or the start
                // frame's predecessor, if the start is still ahead: nothing is recorded).
                let newest = store.newest_frame().map_or(job.start - 1, FrameNo);
                let last = if newest.is_before(job.start) {
                    job.start - 1
                } else {
                    newest
                };
                let last = match job.end {
                    EndAt::Frame(end) if end.is_before(last) => end,
                    _ => last,
                };
                let _ = job.stop_after.compare_exchange(
                    u64::MAX,
                    last.get() as u64,
                    Ordering::AcqRel,
                    Ordering::Acquire,
                );
                let last = job.stop_after().unwrap_or(last);
                job.update(|p| p.stop_after = Some(last.get()));
                ports.push(json!({"port": job.port, "last_frame": last.get()}));
            }
            stopped.push(json!({"recording": recording.id, "ports": ports}));
        }
        Ok(json!({"stopped": stopped}))
    }

    fn status(&self, recording: Option<&str>) -> Result<Value, OpError> {
        let recordings = self.find(recording)?;
        let list: Vec<Value> = recordings.iter().map(|r| r.status()).collect();
        if recording.is_some() {
            return Ok(list.into_iter().next().unwrap_or_default());
        }
        let roots: Vec<Value> = self
            .settings
            .roots
            .iter()
            .map(|(n, p)| json!({"name": n, "path": p.display().to_string()}))
            .collect();
        Ok(json!({"roots": roots, "recordings": list}))
    }

    fn closed(&self, recording: Option<&str>) -> watch::Receiver<bool> {
        let recordings = self.find(recording).unwrap_or_default();
        let running: Vec<watch::Receiver<bool>> = recordings
            .iter()
            .filter(|r| r.is_running())
            .map(|r| r.closed.subscribe())
            .collect();
        let (tx, rx) = watch::channel(running.is_empty());
        if !running.is_empty() {
            self.runtime.spawn(async move {
                for mut each in running {
                    let _ = each.wait_for(|c| *c).await;
                }
                tx.send_replace(true);
            });
        }
        rx
    }

    fn events(&self) -> broadcast::Receiver<Value> {
        self.events.0.subscribe()
    }
}

impl crate::api::StatusSource for Recorder {
    fn status(&self) -> Value {
        let state = self.state();
        let active: Vec<Value> = state
            .recordings
            .iter()
            .filter(|r| r.is_running())
            .map(|r| {
                json!({
                    "recording": r.id,
                    "dir": r.dir.display().to_string(),
                    "ports": r.ports.iter().map(|j| {
                        let p = j.progress();
                        json!({"port": j.port, "state": p.state, "frames_written": p.frames_written,
                               "bytes": p.bytes, "dropped": p.dropped.count, "skipped": p.skipped.count})
                    }).collect::<Vec<_>>(),
                })
            })
            .collect();
        let mut ports: Vec<usize> = state
            .recordings
            .iter()
            .filter(|r| r.is_running())
            .flat_map(|r| r.ports.iter().map(|j| j.port))
            .collect();
        ports.sort_unstable();
        ports.dedup();
        json!({
            "roots": self.settings.roots.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
            "recording_ports": ports,
            "active": active,
        })
    }
}

impl Recording {
    /// Called by each writer when it is done; the last one marks the recording closed.
    pub fn writer_done(&self) {
        if self.running.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.closed.send_replace(true);
        }
    }
}
