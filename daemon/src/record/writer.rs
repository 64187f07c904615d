//! One recorded port's writer thread: follows the port's frames from the start frame and
//! writes each into the current file, rolling over on the size limit or a change of format.
//!
//! Frames come from the image domain's [`lookup`]: the snapshot while the store holds one,
//! else the ring record, copied with the before-and-after checks. A frame the compressor
//! skipped is counted as skipped; a frame the ring overwrote before the writer got to it (the
//! disk fell behind) is counted as dropped; neither stops the recording. The thread waits
//! only on the port's newest-frame `watch`, and only when it has caught up.

use std::fs::File;
use std::io;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::json;

use super::mkv::{Codec, MkvFile, TrackSpec, UNIT_US, is_disk_full};
use super::paths::RecordDir;
use super::{EndAt, Events, PortJob, RecordSettings, Recording};
use crate::api::protocol::code;
use crate::circbuf::store::{FrameSnapshot, PortStore};
use crate::frameno::FrameNo;
use crate::hw::cmprs::ColorMode;
use crate::images::{ImageService, LocateError, Located, Lookup, lookup};

/// How often a writer that has caught up looks at its stop flags while no frame comes.
const IDLE_LOOK: Duration = Duration::from_millis(250);
/// Further names tried when a roll-over's file name is taken.
const NAME_TRIES: u32 = 100;

/// The file name of part `part` (from 1) of a port's recording.
pub fn file_name(port: usize, part: u32) -> String {
    match part {
        1 => format!("port{port}.mkv"),
        n => format!("port{port}-{n}.mkv"),
    }
}

/// The Bayer pattern of a frame's top-left 2×2 cell, e.g. "GRBG".
pub fn bayer_pattern(shift: u8) -> String {
    [(0, 0), (1, 0), (0, 1), (1, 1)]
        .into_iter()
        .map(|(x, y)| match crate::hw::cmprs::bayer_color(x, y, shift) {
            0 => 'R',
            3 => 'B',
            _ => 'G',
        })
        .collect()
}

/// The calling thread's CPU time (user + system), milliseconds.
fn thread_cpu_ms() -> f64 {
    use nix::time::{ClockId, clock_gettime};
    clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map_or(0.0, |t| t.tv_sec() as f64 * 1e3 + t.tv_nsec() as f64 / 1e6)
}

/// Why a recording of a port ended early.
#[derive(Debug)]
struct Fault {
    code: &'static str,
    message: String,
}

impl Fault {
    fn io(e: &io::Error, what: &str) -> Fault {
        let code = if is_disk_full(e) {
            code::DISK_FULL
        } else if e.raw_os_error() == Some(libc::EROFS) {
            code::READ_ONLY_FILESYSTEM
        } else {
            code::IO_ERROR
        };
        Fault {
            code,
            message: format!("{what}: {e}"),
        }
    }
}

/// The file being written.
struct Output {
    mkv: MkvFile,
    name: String,
    format: (ColorMode, u16, u16),
    clusters_since_sync: u32,
    last_sync: Instant,
}

/// Everything one writer thread needs.
pub struct Writer {
    pub job: Arc<PortJob>,
    pub recording: Arc<Recording>,
    pub dir: Arc<RecordDir>,
    /// The first file, created when the recording started.
    pub first_file: Option<File>,
    pub store: Arc<PortStore>,
    pub images: Arc<ImageService>,
    pub runtime: tokio::runtime::Handle,
    pub settings: RecordSettings,
    pub events: Events,
}

impl Writer {
    /// The thread's body: records until the end, a stop, a shutdown or a fault; closes the file.
    pub fn run(mut self) {
        let mut output = None;
        let mut part = 1;
        let outcome = self.follow(&mut output, &mut part);
        let port = self.job.port;
        let closed = match output.take() {
            Some(out) => self.close(out),
            None => Ok(()),
        };
        if self.first_file.take().is_some() {
            // Not one frame came: no empty file is left behind.
            self.dir.remove(&file_name(port, 1));
        }
        let outcome = outcome.and(closed);
        self.job.update(|p| p.writer_cpu_ms = thread_cpu_ms());
        let id = self.recording.id.clone();
        let progress = self.job.update(|p| {
            match &outcome {
                Ok(()) => p.state = "finished",
                Err(fault) => {
                    p.state = "failed";
                    p.error = Some(json!({"code": fault.code, "message": fault.message}));
                }
            }
            p.clone()
        });
        let details = json!({
            "frames_written": progress.frames_written,
            "last_written": progress.last_written,
            "skipped": progress.skipped.count,
            "dropped": progress.dropped.count,
            "files": progress.files,
        });
        // The recording's state changes before its last port's event goes out.
        self.recording.writer_done();
        match outcome {
            Ok(()) => self.events.send(&id, port, "finished", details),
            Err(fault) => {
                let mut details = details;
                details["code"] = fault.code.into();
                details["message"] = fault.message.clone().into();
                tracing::warn!(recording = %id, port, code = fault.code, "recording failed: {}", fault.message);
                self.events.send(&id, port, "failed", details);
            }
        }
    }

    fn follow(&mut self, output: &mut Option<Output>, part: &mut u32) -> Result<(), Fault> {
        let job = self.job.clone();
        let Some(mut newest) = self.images.hub.subscribe(job.port) else {
            return Ok(());
        };
        let mut next = job.start;
        let mut first_ts: Option<u64> = None;
        let mut dropping = false;
        loop {
            if job.shutting_down() {
                return Ok(());
            }
            let past = |last: FrameNo| last.is_before(next);
            if matches!(job.end, EndAt::Frame(last) if past(last))
                || job.stop_after().is_some_and(past)
            {
                return Ok(());
            }
            // Marked seen before looking, so a frame published meanwhile wakes the wait.
            newest.borrow_and_update();
            let snapshot = match lookup(&self.store, next.get()) {
                Ok(Lookup::Found(Located::Snapshot(snap))) => snap,
                Ok(Lookup::Found(Located::Ring(info))) => {
                    match self
                        .store
                        .snapshot_from_ring(&info, &*self.images.meta.get())
                    {
                        Ok(snap) => Arc::new(snap),
                        Err(e) if e.is_overrun() => {
                            self.dropped(next, &mut dropping);
                            next += 1;
                            continue;
                        }
                        Err(e) => {
                            return Err(Fault {
                                code: code::HARDWARE,
                                message: format!("frame {next}: {e}"),
                            });
                        }
                    }
                }
                Ok(Lookup::Ahead { .. }) => {
                    let changed = self.runtime.block_on(async {
                        tokio::time::timeout(IDLE_LOOK, newest.changed()).await
                    });
                    if matches!(changed, Ok(Err(_))) {
                        // The image path is gone: camd is stopping.
                        return Ok(());
                    }
                    continue;
                }
                Err(LocateError::Overwritten { .. }) | Err(LocateError::NoFrame { .. }) => {
                    self.dropped(next, &mut dropping);
                    next += 1;
                    continue;
                }
                Err(_) => {
                    job.update(|p| p.skipped.add(next.get()));
                    next += 1;
                    continue;
                }
            };
            if let (EndAt::Duration(d), Some(t0)) = (job.end, first_ts) {
                if snapshot.info.timestamp_us >= t0 + d.as_micros() as u64 {
                    return Ok(());
                }
            }
            dropping = false;
            self.write(output, part, &snapshot)?;
            first_ts.get_or_insert(snapshot.info.timestamp_us);
            next += 1;
        }
    }

    fn dropped(&self, frame: FrameNo, dropping: &mut bool) {
        self.job.update(|p| p.dropped.add(frame.get()));
        if !*dropping {
            // One event per run of dropped frames.
            self.events.send(
                &self.recording.id,
                self.job.port,
                "dropped",
                json!({"frame": frame.get(), "why": "overwritten in the ring before it was written (the disk fell behind)"}),
            );
        }
        *dropping = true;
    }

    fn write(
        &mut self,
        output: &mut Option<Output>,
        part: &mut u32,
        snap: &FrameSnapshot,
    ) -> Result<(), Fault> {
        let format = (snap.key.color, snap.key.width, snap.key.height);
        let pieces = snap.parts(true);
        let len: usize = pieces.iter().map(|p| p.len()).sum();
        let roll = match output.as_ref() {
            Some(out) if out.format != format => Some("format"),
            Some(out)
                if !out.mkv.is_empty()
                    && out.mkv.len() + MkvFile::cost(len) > self.settings.max_file_bytes =>
            {
                Some("size")
            }
            _ => None,
        };
        let rolled = roll.and_then(|reason| output.take().map(|old| (reason, old)));
        if let Some((reason, old)) = rolled {
            let old_name = old.name.clone();
            self.close(old)?;
            *part += 1;
            self.events.send(
                &self.recording.id,
                self.job.port,
                "rolled",
                json!({"reason": reason, "closed": old_name}),
            );
        }
        let out = match output {
            Some(out) => out,
            None => output.insert(self.open(part, snap)?),
        };
        let time = snap
            .info
            .timestamp_us
            .saturating_sub(self.recording.epoch_us)
            / UNIT_US;
        let clusters = out.mkv.clusters();
        let slices: Vec<&[u8]> = pieces.iter().map(|p| &p[..]).collect();
        if let Err(e) = out.mkv.write_frame(time, &slices) {
            let _ = out.mkv.cut_back();
            return Err(Fault::io(&e, &format!("writing frame {}", snap.frame())));
        }
        if out.mkv.clusters() > clusters && clusters > 0 {
            self.cluster_ended(out)?;
        }
        self.job.update(|p| {
            p.state = "recording";
            p.frames_written += 1;
            p.bytes += len as u64;
            p.first_frame.get_or_insert(snap.frame());
            p.last_written = Some(snap.frame());
        });
        Ok(())
    }

    /// After a cluster ended: fsync as the policy says, and notice a removed directory.
    fn cluster_ended(&self, out: &mut Output) -> Result<(), Fault> {
        self.job.update(|p| p.writer_cpu_ms = thread_cpu_ms());
        out.clusters_since_sync += 1;
        let by_count = self.settings.fsync_clusters > 0
            && out.clusters_since_sync >= self.settings.fsync_clusters;
        let by_time = self
            .settings
            .fsync_interval
            .is_some_and(|t| out.last_sync.elapsed() >= t);
        if by_count || by_time {
            out.mkv
                .file()
                .sync_data()
                .map_err(|e| Fault::io(&e, &format!("fsync of {}", out.name)))?;
            out.clusters_since_sync = 0;
            out.last_sync = Instant::now();
        }
        if self.dir.removed() {
            return Err(Fault {
                code: code::DIRECTORY_REMOVED,
                message: format!("{} was removed while recording", self.dir.path().display()),
            });
        }
        Ok(())
    }

    fn open(&mut self, part: &mut u32, snap: &FrameSnapshot) -> Result<Output, Fault> {
        let port = self.job.port;
        let (file, name) = match self.first_file.take() {
            Some(file) => (file, file_name(port, 1)),
            None => {
                let mut tries = 0;
                loop {
                    let name = file_name(port, *part);
                    match self.dir.create(&name) {
                        Ok(file) => break (file, name),
                        Err(e) if e.code == code::EXISTS && tries < NAME_TRIES => {
                            tries += 1;
                            *part += 1;
                        }
                        Err(e) => {
                            return Err(Fault {
                                code: e.code,
                                message: e.message.clone(),
                            });
                        }
                    }
                }
            }
        };
        let codec = match snap.key.color {
            ColorMode::Jp4 => Codec::Jp4,
            _ => Codec::Mjpeg,
        };
        let mut tags = vec![
            (super::TAG_PORT.to_owned(), port.to_string()),
            (super::TAG_RECORDING.to_owned(), self.recording.id.clone()),
            (super::TAG_FIRST_FRAME.to_owned(), snap.frame().to_string()),
            (
                super::TAG_EPOCH.to_owned(),
                self.recording.epoch_us.to_string(),
            ),
        ];
        if codec == Codec::Jp4 {
            tags.push((
                super::TAG_BAYER.to_owned(),
                bayer_pattern(snap.info.header.bayer_shift()),
            ));
        }
        let spec = TrackSpec {
            codec,
            width: snap.key.width as u32,
            height: snap.key.height as u32,
            name: format!("camd port {port}"),
            frame_period_ns: Some(self.images.frame_period.as_nanos() as u64),
            epoch_us: self.recording.epoch_us,
            tags,
        };
        let mkv =
            MkvFile::create(file, &spec).map_err(|e| Fault::io(&e, &format!("writing {name}")))?;
        let path = self.dir.path().join(&name).display().to_string();
        self.job.update(|p| p.files.push(path));
        Ok(Output {
            mkv,
            name,
            format: (snap.key.color, snap.key.width, snap.key.height),
            clusters_since_sync: 0,
            last_sync: Instant::now(),
        })
    }

    fn close(&self, out: Output) -> Result<(), Fault> {
        let name = out.name.clone();
        out.mkv
            .finish(true)
            .map(drop)
            .map_err(|e| Fault::io(&e, &format!("closing {name}")))
    }
}
