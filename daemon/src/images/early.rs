//! Frames while the compressor still writes them: the follower that reads each port's chunk
//! pointer and publishes the data landed so far, so a stream can send a frame during readout
//! instead of after the compressor-done interrupt.
//!
//! The follower is one thread (`camd-early`) that runs only while some stream subscribes. Every
//! [`POLL`] (250 µs) it reads, for each followed port, the compressor's progress (busy bit, frame
//! number, end-of-frame and chunk pointers: [`CircbufReader::progress`]) and copies the newly
//! landed bytes out of the ring into a [`Piece`]; each port's [`EarlyFrame`] (the pieces so
//! far, with the format the frame parameters give for that frame) goes out on a `watch`.
//!
//! Nothing early is final. The frame is complete only when the image thread publishes its
//! validated snapshot (the record's header and trailer written, the copy checked before and
//! after); a consumer finishes the frame from that snapshot, and only if
//! [`EarlyFrame::completed_by`] says the bytes it sent early are the snapshot's and the format
//! it announced is the record's. Otherwise it ends the frame unfinished (RTP: no marker bit;
//! the receiver drops it), never with wrong bytes.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::Duration;

use bytes::Bytes;
use serde::Serialize;
use tokio::sync::watch;

use crate::circbuf::CircbufReader;
use crate::circbuf::meta::{FrameFormat, FrameMetaProvider};
use crate::circbuf::store::{FrameSnapshot, MetaSlot};
use crate::hw::Hardware;
use crate::hw::cmprs::ColorMode;

/// How often the follower reads the chunk pointers. The compressor lands a frame in chunks
/// during readout (32 in the simulation, a few hundred µs apart at 1080p), so when the frame
/// completes only its last chunk and at most this much of what landed before are unsent.
pub const POLL: Duration = Duration::from_micros(250);
/// How long the follower sleeps between looks for subscribers while nobody follows.
const IDLE: Duration = Duration::from_millis(200);

/// Bytes of a frame's entropy-coded data, copied from the ring as they landed.
#[derive(Debug)]
pub struct Piece {
    /// Offset in the frame's data.
    pub offset: usize,
    pub bytes: Bytes,
    /// Whether the bytes are the snapshot's at the same offset (compared once).
    matches: OnceLock<bool>,
}

/// A frame as far as it has landed.
#[derive(Debug, Clone)]
pub struct EarlyFrame {
    pub port: usize,
    pub frame: u32,
    pub format: FrameFormat,
    pub pieces: Vec<Arc<Piece>>,
    verdict: Arc<OnceLock<bool>>,
    stats: Arc<EarlyStats>,
}

impl EarlyFrame {
    /// Bytes of data landed (and copied) so far.
    pub fn landed(&self) -> usize {
        self.pieces.last().map_or(0, |p| p.offset + p.bytes.len())
    }

    /// The data landed, from `from` on, appended to `out`.
    pub fn copy_from(&self, from: usize, out: &mut Vec<u8>) {
        for piece in &self.pieces {
            let end = piece.offset + piece.bytes.len();
            if end > from {
                out.extend_from_slice(&piece.bytes[from.saturating_sub(piece.offset)..]);
            }
        }
    }

    /// Whether `snap` completes this frame: the same frame, format and timestamp, and every
    /// byte landed early equal to the snapshot's (so whatever a consumer sent early is the
    /// validated frame's).
    pub fn completed_by(&self, snap: &FrameSnapshot) -> bool {
        let key = &snap.key;
        let same_frame = snap.frame() == self.frame
            && key.color == self.format.color
            && key.quality == self.format.quality
            && key.width == self.format.width
            && key.height == self.format.height
            && snap.info.timestamp_us == self.format.timestamp_us;
        let ok = same_frame
            && self.pieces.iter().all(|piece| {
                *piece.matches.get_or_init(|| {
                    let range = piece.offset..piece.offset + piece.bytes.len();
                    snap.data.get(range) == Some(&piece.bytes[..])
                })
            });
        self.verdict.get_or_init(|| {
            let counter = if ok {
                &self.stats.completed
            } else {
                &self.stats.mismatched
            };
            counter.fetch_add(1, Ordering::Relaxed);
            ok
        });
        ok
    }
}

/// What the follower and its consumers saw, for the status.
#[derive(Debug, Default)]
pub struct EarlyStats {
    /// Frames of which data was published before they completed.
    pub followed: AtomicU64,
    /// Of those checked against their snapshot: confirmed, or found different (then not
    /// finished by any consumer).
    pub completed: AtomicU64,
    pub mismatched: AtomicU64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct EarlyCounts {
    pub followed: u64,
    pub completed: u64,
    pub mismatched: u64,
}

impl EarlyStats {
    pub fn counts(&self) -> EarlyCounts {
        EarlyCounts {
            followed: self.followed.load(Ordering::Relaxed),
            completed: self.completed.load(Ordering::Relaxed),
            mismatched: self.mismatched.load(Ordering::Relaxed),
        }
    }
}

/// The frames landing on a port, newest only.
pub type LandingFrames = watch::Receiver<Option<Arc<EarlyFrame>>>;

/// The follower and its fan-out.
pub struct EarlyHub {
    ports: Vec<watch::Sender<Option<Arc<EarlyFrame>>>>,
    pub stats: Arc<EarlyStats>,
    stop: Arc<AtomicBool>,
    thread: std::sync::Mutex<Option<JoinHandle<()>>>,
}

impl EarlyHub {
    /// Starts the follower for the ports that have a ring.
    pub fn start(hardware: &Hardware, ports: usize, meta: Arc<MetaSlot>) -> Arc<EarlyHub> {
        let hub = Arc::new(EarlyHub {
            ports: (0..ports).map(|_| watch::Sender::new(None)).collect(),
            stats: Arc::default(),
            stop: Arc::default(),
            thread: std::sync::Mutex::new(None),
        });
        let readers: Vec<Option<CircbufReader>> = (0..ports)
            .map(|port| CircbufReader::new(hardware, port))
            .collect();
        let follower = Follower {
            hub: Arc::downgrade(&hub),
            stop: hub.stop.clone(),
            readers,
            meta,
            stats: hub.stats.clone(),
            ports: (0..ports).map(|_| PortState::default()).collect(),
        };
        match std::thread::Builder::new()
            .name("camd-early".into())
            .spawn(move || follower.run())
        {
            Ok(handle) => *hub.thread.lock().unwrap_or_else(|e| e.into_inner()) = Some(handle),
            Err(e) => tracing::warn!(error = %e, "no follower thread: frames go out when complete"),
        }
        hub
    }

    /// The frames landing on `port`; the follower starts following it at once.
    pub fn subscribe(&self, port: usize) -> Option<LandingFrames> {
        let rx = self.ports.get(port).map(watch::Sender::subscribe)?;
        if let Some(handle) = self
            .thread
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
        {
            handle.thread().unpark();
        }
        Some(rx)
    }

    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
        let handle = self.thread.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(handle) = handle {
            handle.thread().unpark();
            let _ = handle.join();
        }
    }

    fn followed(&self, port: usize) -> bool {
        self.ports
            .get(port)
            .is_some_and(|tx| tx.receiver_count() > 0)
    }

    fn publish(&self, port: usize, frame: EarlyFrame) {
        if let Some(tx) = self.ports.get(port) {
            tx.send_replace(Some(Arc::new(frame)));
        }
    }
}

#[derive(Default)]
struct PortState {
    /// The frame seen compressing last, followed or not.
    frame: Option<u32>,
    current: Option<EarlyFrame>,
}

struct Follower {
    hub: std::sync::Weak<EarlyHub>,
    stop: Arc<AtomicBool>,
    readers: Vec<Option<CircbufReader>>,
    meta: Arc<MetaSlot>,
    stats: Arc<EarlyStats>,
    ports: Vec<PortState>,
}

impl Follower {
    fn run(mut self) {
        while !self.stop.load(Ordering::Relaxed) {
            let Some(hub) = self.hub.upgrade() else {
                return;
            };
            let mut any = false;
            for port in 0..self.ports.len() {
                if hub.followed(port) {
                    any = true;
                    self.follow(&hub, port);
                } else {
                    self.ports[port] = PortState::default();
                }
            }
            drop(hub);
            if any {
                std::thread::sleep(POLL);
            } else {
                std::thread::park_timeout(IDLE);
            }
        }
    }

    fn follow(&mut self, hub: &EarlyHub, port: usize) {
        let Some(Some(reader)) = self.readers.get(port) else {
            return;
        };
        let progress = match reader.progress() {
            Ok(Some(progress)) => progress,
            Ok(None) | Err(_) => return,
        };
        let state = &mut self.ports[port];
        if state.frame != Some(progress.frame) {
            // The format the frame parameters give for this frame (looked for again at the
            // next poll while the frame thread has not recorded it yet); only colour JPEG has
            // a consumer that sends while compressing (RTP/JPEG).
            let Some(format) = self.meta.frame_format(port, progress.frame) else {
                return;
            };
            state.frame = Some(progress.frame);
            state.current = (format.color == ColorMode::Jpeg).then(|| EarlyFrame {
                port,
                frame: progress.frame,
                format,
                pieces: Vec::new(),
                verdict: Arc::default(),
                stats: self.stats.clone(),
            });
        }
        let Some(current) = state.current.as_mut() else {
            return;
        };
        let have = current.landed();
        if progress.landed <= have || progress.landed - have > reader.ring_bytes() / 2 {
            return;
        }
        let mut bytes = vec![0u8; progress.landed - have];
        if reader
            .read_wrapping(progress.data_offset() + have, &mut bytes)
            .is_err()
        {
            return;
        }
        if have == 0 {
            self.stats.followed.fetch_add(1, Ordering::Relaxed);
        }
        current.pieces.push(Arc::new(Piece {
            offset: have,
            bytes: Bytes::from(bytes),
            matches: OnceLock::new(),
        }));
        hub.publish(port, current.clone());
    }
}
