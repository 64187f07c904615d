//! The image domain: what every consumer of compressed frames shares — the image thread
//! (through `circbuf::store`), the fan-out of the newest frame per port, and the look-up of a
//! frame by number with its policy (wait a little for a frame just ahead, tell a skipped frame
//! from an overwritten one). HTTP, the control socket's image events and the coming RTSP and
//! recording subsystems all read frames through it; each maps [`LocateError`] to its own wire.

pub mod early;

use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::sync::watch;

use crate::circbuf::FrameInfo;
use crate::circbuf::store::{FrameListener, FrameSnapshot, ImageThread, MetaSlot, PortStore};
use crate::frameno::FrameNo;
use crate::hw::Hardware;

/// How far ahead of the newest frame a look-up waits, and for how long at most.
pub const MAX_FRAMES_AHEAD: u32 = 16;
pub const MAX_WAIT: Duration = Duration::from_secs(5);

/// The newest frame of a port, as the image thread published it.
pub type NewestFrame = watch::Receiver<Option<Arc<FrameSnapshot>>>;

/// The fan-out of new frames to the async side: one `watch` per port holding the newest.
pub struct ImageHub {
    ports: Vec<watch::Sender<Option<Arc<FrameSnapshot>>>>,
}

impl ImageHub {
    pub fn new(ports: usize) -> Self {
        ImageHub {
            ports: (0..ports).map(|_| watch::Sender::new(None)).collect(),
        }
    }

    pub fn subscribe(&self, port: usize) -> Option<NewestFrame> {
        self.ports.get(port).map(watch::Sender::subscribe)
    }
}

impl FrameListener for ImageHub {
    fn frame_ready(&self, port: usize, snapshot: &Arc<FrameSnapshot>) {
        if let Some(tx) = self.ports.get(port) {
            // Never blocks: receivers see the newest value when they look.
            tx.send_replace(Some(snapshot.clone()));
        }
    }
}

/// The image path as its consumers see it.
pub struct ImageService {
    pub hub: Arc<ImageHub>,
    pub stores: Arc<Vec<Arc<PortStore>>>,
    pub meta: Arc<MetaSlot>,
    /// Frames while they are compressed, for consumers that send them early.
    pub early: Arc<early::EarlyHub>,
    /// Nominal frame period, for wait timeouts.
    pub frame_period: Duration,
}

/// The running image path: the image thread and the service its consumers use.
pub struct ImagePathHandle {
    pub service: Arc<ImageService>,
    thread: ImageThread,
}

impl ImagePathHandle {
    pub fn stop(self) {
        self.service.early.stop();
        self.thread.stop();
    }
}

impl ImageService {
    /// Starts the image thread for `ports` ports and the fan-out to its consumers.
    pub fn start(
        hardware: &Hardware,
        ports: usize,
        meta: Arc<MetaSlot>,
        frame_period: Duration,
    ) -> Result<ImagePathHandle, crate::hw::IrqError> {
        let hub = Arc::new(ImageHub::new(ports));
        let thread = ImageThread::start(hardware, ports, meta.clone(), hub.clone())?;
        let early = early::EarlyHub::start(hardware, ports, meta.clone());
        let service = Arc::new(ImageService {
            hub,
            stores: thread.stores.clone(),
            meta,
            early,
            frame_period,
        });
        Ok(ImagePathHandle { service, thread })
    }

    pub fn store(&self, port: usize) -> Option<&Arc<PortStore>> {
        self.stores.iter().find(|s| s.port() == port)
    }
}

/// Why a frame cannot be had.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LocateError {
    #[error("port {port} has no image buffer")]
    NoSuchPort { port: usize },
    #[error("port {port} has not compressed a frame yet")]
    NoFrameYet { port: usize },
    #[error("frame {frame} is more than {max} frames after the newest ({newest:?})")]
    TooFarAhead {
        frame: FrameNo,
        newest: Option<u32>,
        max: u32,
    },
    #[error("frame {frame} did not arrive within {waited_ms} ms")]
    Timeout { frame: FrameNo, waited_ms: u128 },
    /// The frame came and went by without being compressed.
    #[error("frame {frame} of port {port} was not compressed (compressor skipped it)")]
    Skipped { frame: FrameNo, port: usize },
    /// The frame is not in the index and never was (before the first, or a gap).
    #[error("frame {frame} of port {port} was not compressed")]
    NotCompressed { frame: FrameNo, port: usize },
    #[error("frame {frame} of port {port} is no longer in the circular buffer")]
    Overwritten { frame: FrameNo, port: usize },
    #[error("no frame on port {port}")]
    NoFrame { port: usize },
}

fn lost(port: usize, frame: Option<FrameNo>) -> LocateError {
    match frame {
        Some(frame) => LocateError::Overwritten { frame, port },
        None => LocateError::NoFrame { port },
    }
}

/// Where to find a frame.
pub enum Located {
    Snapshot(Arc<FrameSnapshot>),
    Ring(FrameInfo),
}

/// Finds frame `frame` (or the newest), waiting up to the timeout if it is a few frames ahead.
pub async fn locate(
    service: &ImageService,
    port: usize,
    frame: Option<u32>,
) -> Result<Located, LocateError> {
    let store = service
        .store(port)
        .ok_or(LocateError::NoSuchPort { port })?;
    let Some(frame) = frame else {
        if let Some(snap) = store.newest() {
            return Ok(Located::Snapshot(snap));
        }
        // Nothing compressed yet: wait a little for the first frame.
        let mut rx = service.hub.subscribe(port).ok_or(lost(port, None))?;
        let first = tokio::time::timeout(MAX_WAIT, rx.wait_for(Option::is_some)).await;
        return match first {
            Ok(Ok(snap)) => snap.clone().map(Located::Snapshot).ok_or(lost(port, None)),
            _ => Err(LocateError::NoFrameYet { port }),
        };
    };
    let wanted = FrameNo(frame);
    let (ahead, newest) = match lookup(store, frame)? {
        Lookup::Found(located) => return Ok(located),
        Lookup::Ahead { ahead, newest } => (ahead, newest),
    };
    if ahead > MAX_FRAMES_AHEAD {
        return Err(LocateError::TooFarAhead {
            frame: wanted,
            newest,
            max: MAX_FRAMES_AHEAD,
        });
    }
    let mut rx = service
        .hub
        .subscribe(port)
        .ok_or(lost(port, Some(wanted)))?;
    let limit = (service.frame_period * (ahead + 2))
        .min(MAX_WAIT)
        .max(Duration::from_millis(200));
    let waited = tokio::time::timeout(
        limit,
        rx.wait_for(|s| {
            s.as_ref()
                .is_some_and(|s| FrameNo(s.frame()).reached(wanted))
        }),
    )
    .await;
    if waited.is_err() {
        return Err(LocateError::Timeout {
            frame: wanted,
            waited_ms: limit.as_millis(),
        });
    }
    match store.snapshot(frame) {
        Some(snap) => Ok(Located::Snapshot(snap)),
        None => Err(LocateError::Skipped {
            frame: wanted,
            port,
        }),
    }
}

/// What a store holds of a frame right now.
pub enum Lookup {
    Found(Located),
    /// Not compressed yet: `ahead` frames after the newest (`None`: no frame yet).
    Ahead {
        ahead: u32,
        newest: Option<u32>,
    },
}

/// Finds frame `frame` in a port's store without waiting: its snapshot, its still valid ring
/// record, or how far ahead it is. A frame behind the newest that is not indexed was skipped by
/// the compressor or is gone, and the error says which.
pub fn lookup(store: &PortStore, frame: u32) -> Result<Lookup, LocateError> {
    let port = store.port();
    let wanted = FrameNo(frame);
    if let Some(snap) = store.snapshot(frame) {
        return Ok(Lookup::Found(Located::Snapshot(snap)));
    }
    let newest = store.newest_frame();
    let ahead = newest.map_or(1, |n| wanted - FrameNo(n));
    if ahead > 0 {
        return Ok(Lookup::Ahead {
            ahead: ahead as u32,
            newest,
        });
    }
    match store.info(frame) {
        Some(info) if store.reader().validate(&info).is_ok() => {
            Ok(Lookup::Found(Located::Ring(info)))
        }
        Some(_) => Err(lost(port, Some(wanted))),
        // Not indexed: before the first frame compressed since start-up, or a gap in the
        // index (a frame the compressor skipped) — never compressed, not overwritten.
        None => {
            let is_before =
                |other: Option<u32>| other.is_some_and(|o| wanted.is_before(FrameNo(o)));
            if is_before(store.first_frame()) || !is_before(store.oldest_frame()) {
                Err(LocateError::NotCompressed {
                    frame: wanted,
                    port,
                })
            } else {
                Err(lost(port, Some(wanted)))
            }
        }
    }
}
