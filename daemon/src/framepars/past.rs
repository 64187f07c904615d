//! The past ring: what was in effect for each of the last 2048 frames (exposure, gains,
//! window, quality, period, timestamp, ...), for metadata and "what was in effect at frame N".
//!
//! Most frames repeat the previous frame's settings, so the ring stores, per frame, only its
//! timestamp and a reference to a *version* of the saved parameter subset; a new version is
//! made only when the frame's page has writes into one of those parameters. Saving an
//! unchanged frame is three stores.
//!
//! The frame thread is the only writer ([`PastRing`]); servers and the image path read through
//! [`PastReader`]s at any time without ever holding the writer up (a sequence lock: a read that
//! overlapped a save is simply repeated).

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

use super::params::{FRAME_PARAMS, LOOP_PARAMS, ParamId, joined, p};
use super::ring::{BitSet, Page};
use crate::frameno::FrameNo;
use crate::seqlock::SeqLock;

pub const PAST_FRAMES: usize = 2048;

/// The parameters kept for past frames, in the order of [`PastFrame::values`].
pub const PAST_PARAMS: [ParamId; 41] = joined(&SETTINGS_KEPT, &LOOP_PARAMS);

/// The acquisition settings kept for past frames.
const SETTINGS_KEPT: [ParamId; 32] = [
    p::EXPOS,
    p::ACTUAL_EXPOS,
    p::VEXPOS,
    p::GAINR,
    p::GAING,
    p::GAINB,
    p::GAINGB,
    p::WOI_LEFT,
    p::WOI_TOP,
    p::WOI_WIDTH,
    p::WOI_HEIGHT,
    p::ACTUAL_WIDTH,
    p::ACTUAL_HEIGHT,
    p::DCM_HOR,
    p::DCM_VERT,
    p::BIN_HOR,
    p::BIN_VERT,
    p::FLIPH,
    p::FLIPV,
    p::QUALITY,
    p::COLOR,
    p::BAYER,
    p::TRIG,
    p::PERIOD,
    p::FP1000SLIM,
    p::SENSOR_RUN,
    p::COMPRESSOR_RUN,
    p::DAEMON_EN,
    // The window each frame's histograms were counted over.
    p::HISTWND_LEFT,
    p::HISTWND_TOP,
    p::HISTWND_WIDTH,
    p::HISTWND_HEIGHT,
];

const KEPT: usize = PAST_PARAMS.len();

/// One past frame's settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PastFrame {
    pub frame: FrameNo,
    /// Frame-sync timestamp (µs since the epoch); 0 when the sync was missed.
    pub timestamp_us: u64,
    pub values: [u32; KEPT],
}

impl PastFrame {
    pub fn get(&self, id: ParamId) -> Option<u32> {
        PAST_PARAMS
            .iter()
            .position(|&p| p == id)
            .map(|i| self.values[i])
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PastError {
    #[error("frame {frame} is no longer available (oldest kept: {oldest})")]
    NoLongerAvailable { frame: FrameNo, oldest: FrameNo },
    #[error("frame {frame} has not started yet (current frame {current})")]
    NotYet { frame: FrameNo, current: FrameNo },
}

#[derive(Default)]
struct Entry {
    frame: AtomicU32,
    timestamp_us: AtomicU64,
    version: AtomicU32,
}

/// What writer and readers share.
struct Shared {
    lock: SeqLock,
    entries: Box<[Entry]>,
    snapshots: Box<[[AtomicU32; KEPT]]>,
    newest: AtomicU32,
    /// Frames saved so far (saturating): 0 until the first save.
    saved: AtomicU32,
}

/// The writer side, owned by whoever advances the port's frames.
pub struct PastRing {
    shared: Arc<Shared>,
    mask: BitSet,
    version: u32,
    newest: Option<FrameNo>,
    saved: u32,
}

/// A read-only view of a port's past ring, for any thread.
#[derive(Clone)]
pub struct PastReader {
    shared: Arc<Shared>,
}

impl Default for PastRing {
    fn default() -> Self {
        Self::new()
    }
}

const SLOTS: u32 = PAST_FRAMES as u32;

impl PastRing {
    pub fn new() -> Self {
        let mut mask = BitSet::default();
        for id in PAST_PARAMS {
            debug_assert!(id.index() < FRAME_PARAMS);
            mask.set(id.index());
        }
        PastRing {
            shared: Arc::new(Shared {
                lock: SeqLock::new(),
                entries: (0..PAST_FRAMES).map(|_| Entry::default()).collect(),
                snapshots: (0..PAST_FRAMES)
                    .map(|_| std::array::from_fn(|_| AtomicU32::new(0)))
                    .collect(),
                newest: AtomicU32::new(0),
                saved: AtomicU32::new(0),
            }),
            mask,
            version: 0,
            newest: None,
            saved: 0,
        }
    }

    pub fn reader(&self) -> PastReader {
        PastReader {
            shared: self.shared.clone(),
        }
    }

    /// Records frame `frame` (which has just started) with its page and sync timestamp.
    pub fn save(&mut self, frame: FrameNo, page: &Page, timestamp_us: u64) {
        let new_version = self.newest.is_none() || page.modified.intersects(&self.mask);
        if new_version {
            self.version = self.version.wrapping_add(1);
        }
        // Saving the same frame again (start-up does) replaces its record: it is still one
        // frame, and counting it twice would make frames before the first look kept.
        if self.newest != Some(frame) {
            self.saved = self.saved.saturating_add(1);
        }
        self.newest = Some(frame);
        let shared = &*self.shared;
        let version = self.version;
        shared.lock.write(|| {
            if new_version {
                let snapshot = &shared.snapshots[(version % SLOTS) as usize];
                for (slot, id) in snapshot.iter().zip(PAST_PARAMS) {
                    slot.store(page.values[id.index()], Relaxed);
                }
            }
            let entry = &shared.entries[frame.slot(SLOTS)];
            entry.frame.store(frame.get(), Relaxed);
            entry.timestamp_us.store(timestamp_us, Relaxed);
            entry.version.store(version, Relaxed);
            shared.newest.store(frame.get(), Relaxed);
            shared.saved.store(self.saved, Relaxed);
        });
    }

    pub fn newest(&self) -> Option<FrameNo> {
        self.newest
    }

    pub fn get(&self, frame: FrameNo) -> Result<PastFrame, PastError> {
        read(&self.shared, frame)
    }
}

impl PastReader {
    pub fn get(&self, frame: FrameNo) -> Result<PastFrame, PastError> {
        read(&self.shared, frame)
    }

    /// The newest frame saved (the port's current frame), once there is one.
    pub fn newest(&self) -> Option<FrameNo> {
        let shared = &*self.shared;
        let (newest, saved) = shared
            .lock
            .read(|| (shared.newest.load(Relaxed), shared.saved.load(Relaxed)));
        (saved > 0).then_some(FrameNo(newest))
    }
}

fn read(shared: &Shared, frame: FrameNo) -> Result<PastFrame, PastError> {
    shared.lock.read(|| {
        let saved = shared.saved.load(Relaxed);
        let newest = FrameNo(shared.newest.load(Relaxed));
        if saved == 0 {
            return Err(PastError::NotYet {
                frame,
                current: FrameNo(0),
            });
        }
        let back = newest - frame;
        let kept = saved.min(SLOTS) as i32;
        if back < 0 {
            return Err(PastError::NotYet {
                frame,
                current: newest,
            });
        }
        if back >= kept {
            return Err(PastError::NoLongerAvailable {
                frame,
                oldest: newest - (kept as u32 - 1),
            });
        }
        let entry = &shared.entries[frame.slot(SLOTS)];
        let version = entry.version.load(Relaxed);
        let snapshot = &shared.snapshots[(version % SLOTS) as usize];
        Ok(PastFrame {
            frame,
            timestamp_us: entry.timestamp_us.load(Relaxed),
            values: std::array::from_fn(|i| snapshot[i].load(Relaxed)),
        })
    })
}
