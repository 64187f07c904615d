//! The past ring: what was in effect for each of the last 2048 frames (exposure, gains,
//! window, quality, period, timestamp, ...), for metadata and "what was in effect at frame N".
//!
//! Most frames repeat the previous frame's settings, so the ring stores, per frame, only its
//! timestamp and a reference to a *version* of the saved parameter subset; a new version is
//! made only when the frame's page has writes into one of those parameters. Saving an
//! unchanged frame is three stores.

use super::params::{FRAME_PARAMS, ParamId, p};
use super::ring::{BitSet, Page};

pub const PAST_FRAMES: usize = 2048;

/// The parameters kept for past frames, in the order of [`PastFrame::values`].
pub const PAST_PARAMS: [ParamId; 28] = [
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
];

type Snapshot = [u32; PAST_PARAMS.len()];

#[derive(Debug, Clone, Copy)]
struct Entry {
    frame: u32,
    timestamp_us: u64,
    version: u32,
}

/// One past frame's settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PastFrame {
    pub frame: u32,
    /// Frame-sync timestamp (µs since the epoch); 0 when the sync was missed.
    pub timestamp_us: u64,
    pub values: [u32; PAST_PARAMS.len()],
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
    NoLongerAvailable { frame: u32, oldest: u32 },
    #[error("frame {frame} has not started yet (current frame {current})")]
    NotYet { frame: u32, current: u32 },
}

pub struct PastRing {
    entries: Box<[Entry]>,
    snapshots: Box<[Snapshot]>,
    mask: BitSet,
    version: u32,
    newest: Option<u32>,
    saved: u32,
}

impl Default for PastRing {
    fn default() -> Self {
        Self::new()
    }
}

impl PastRing {
    pub fn new() -> Self {
        let mut mask = BitSet::default();
        for id in PAST_PARAMS {
            debug_assert!(id.index() < FRAME_PARAMS);
            mask.set(id.index());
        }
        PastRing {
            entries: vec![
                Entry {
                    frame: 0,
                    timestamp_us: 0,
                    version: 0,
                };
                PAST_FRAMES
            ]
            .into_boxed_slice(),
            snapshots: vec![[0; PAST_PARAMS.len()]; PAST_FRAMES].into_boxed_slice(),
            mask,
            version: 0,
            newest: None,
            saved: 0,
        }
    }

    /// Records frame `frame` (which has just started) with its page and sync timestamp.
    pub fn save(&mut self, frame: u32, page: &Page, timestamp_us: u64) {
        if self.newest.is_none() || page.modified.intersects(&self.mask) {
            self.version = self.version.wrapping_add(1);
            let snapshot = &mut self.snapshots[self.version as usize % PAST_FRAMES];
            for (slot, id) in snapshot.iter_mut().zip(PAST_PARAMS) {
                *slot = page.values[id.index()];
            }
        }
        // Saving the same frame again (start-up does) replaces its record: it is still one
        // frame, and counting it twice would make frames before the first look kept.
        if self.newest != Some(frame) {
            self.saved = self.saved.saturating_add(1);
        }
        self.entries[frame as usize % PAST_FRAMES] = Entry {
            frame,
            timestamp_us,
            version: self.version,
        };
        self.newest = Some(frame);
    }

    pub fn newest(&self) -> Option<u32> {
        self.newest
    }

    pub fn get(&self, frame: u32) -> Result<PastFrame, PastError> {
        let Some(newest) = self.newest else {
            return Err(PastError::NotYet { frame, current: 0 });
        };
        let back = newest.wrapping_sub(frame) as i32;
        let kept = (self.saved as usize).min(PAST_FRAMES) as i32;
        if back < 0 {
            return Err(PastError::NotYet {
                frame,
                current: newest,
            });
        }
        if back >= kept {
            return Err(PastError::NoLongerAvailable {
                frame,
                oldest: newest.wrapping_sub(kept as u32 - 1),
            });
        }
        let entry = self.entries[frame as usize % PAST_FRAMES];
        debug_assert_eq!(entry.frame, frame);
        Ok(PastFrame {
            frame,
            timestamp_us: entry.timestamp_us,
            values: self.snapshots[entry.version as usize % PAST_FRAMES],
        })
    }
}
