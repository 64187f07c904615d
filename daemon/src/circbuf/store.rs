//! The image thread and the per-port frame stores it fills.
//!
//! The image thread (not the frame thread: it must never be delayed by image work) blocks on
//! the compressor-done interrupts. For each, it walks back from the port's write pointer to the
//! frames it has not seen yet (several, if interrupts were missed), copies each new frame out of
//! the ring with the before/after checks of [`CircbufReader::copy_data`], reads its histograms
//! while the FPGA still holds them, and publishes an immutable [`FrameSnapshot`]: the entropy
//! data (+EOI), the shared header tables for its format, its Exif block and settings. Servers
//! clone snapshots (reference-counted, no copy) for any number of clients; a snapshot can never
//! be overwritten, so what they send is always a complete, valid frame.
//!
//! Older frames, whose snapshots were evicted (bounded by bytes), stay in the index and are
//! read from the ring on demand, checked again (see `http::images`).
//!
//! Between the interrupt and the clients only the frame's own work is done: its copy goes
//! into a file made ahead ([`SpareFile`]), and the evicted snapshots (whose unmapping costs
//! TLB shoot-downs) are released after delivery, in [`PortStore::after_delivery`].

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::thread::JoinHandle;
use std::time::Duration;

use bytes::Bytes;
use serde::Serialize;

use super::histogram::Histogram;
use super::jpeg::{self, EOI, ExifFields, HeaderKey};
use super::meta::{FrameFormat, FrameMetaProvider, FrameSettings};
use super::sendable::SpareFile;
use super::{CircbufReader, FrameError, FrameInfo, Pointers};
use crate::frameno::FrameNo;
use crate::hw::regmap::cmprs;
use crate::hw::{Hardware, IrqError, IrqEvent, IrqKind};

/// Frames kept in the index per port (pointers only).
pub const INDEX_FRAMES: usize = 4096;
/// Bytes of snapshots kept per port (at least [`MIN_SNAPSHOTS`] frames whatever their size).
pub const SNAPSHOT_BYTES: usize = 16 << 20;
pub const MIN_SNAPSHOTS: usize = 4;
/// At most this many snapshots per port (each holds a file descriptor, see `sendable`); older
/// frames are served from the ring.
pub const MAX_SNAPSHOTS: usize = 64;
/// Frames looked at per walk back from the write pointer.
const WALK_FRAMES: usize = 64;

/// A complete, validated frame, ready to send.
#[derive(Debug)]
pub struct FrameSnapshot {
    pub info: FrameInfo,
    pub key: HeaderKey,
    /// DQT..SOS for the frame's format (shared between frames of the same format).
    pub tables: Bytes,
    /// Entropy-coded data followed by EOI.
    pub data: Bytes,
    /// APP1 Exif segment.
    pub exif: Bytes,
    pub histogram: Option<Arc<Histogram>>,
    pub settings: Option<FrameSettings>,
}

impl FrameSnapshot {
    pub fn frame(&self) -> u32 {
        self.info.frame()
    }

    /// The file's pieces in order: SOI, Exif (or nothing), tables, data + EOI.
    pub fn parts(&self, exif: bool) -> [Bytes; 4] {
        let [soi, exif, tables] = file_head(&self.exif, &self.tables, exif);
        [soi, exif, tables, self.data.clone()]
    }

    pub fn file_len(&self, exif: bool) -> usize {
        self.parts(exif).iter().map(Bytes::len).sum()
    }

    /// The whole file in one buffer (a copy).
    pub fn to_vec(&self, exif: bool) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.file_len(exif));
        for part in self.parts(exif) {
            out.extend_from_slice(&part);
        }
        out
    }
}

/// What a ring record needs before its data (+ EOI) to be a JPEG file, from its header and the
/// settings the frame was taken with.
#[derive(Debug, Clone)]
pub struct RecordHeader {
    pub key: HeaderKey,
    /// DQT..SOS for the record's format (shared between frames of the same format).
    pub tables: Bytes,
    /// APP1 Exif segment.
    pub exif: Bytes,
    pub settings: Option<FrameSettings>,
}

impl RecordHeader {
    /// SOI, Exif (or nothing), tables.
    pub fn parts(&self, exif: bool) -> [Bytes; 3] {
        file_head(&self.exif, &self.tables, exif)
    }
}

/// SOI, then the Exif segment if asked for (else an empty piece), then the tables.
fn file_head(exif_segment: &Bytes, tables: &Bytes, exif: bool) -> [Bytes; 3] {
    [
        Bytes::from_static(&jpeg::SOI),
        if exif {
            exif_segment.clone()
        } else {
            Bytes::new()
        },
        tables.clone(),
    ]
}

/// Counters of one port's store.
#[derive(Debug, Default, Clone, Copy, Serialize)]
pub struct StoreStats {
    /// Frames indexed and snapshotted, and their compressed bytes.
    pub frames: u64,
    pub bytes: u64,
    /// Frames whose copy was found overwritten afterwards (never delivered).
    pub overrun: u64,
    /// Frame numbers the compressor skipped or that were overwritten before being seen.
    pub missed: u64,
}

struct Inner {
    index: VecDeque<FrameInfo>,
    /// The settings each indexed frame's Exif was made with (beside `index`, entry for
    /// entry), so that a frame read from the ring later gets the same Exif as its snapshot:
    /// the same frame is the same bytes for as long as camd serves it.
    index_settings: VecDeque<Option<FrameSettings>>,
    /// The first frame indexed since the store started: older frames were never seen.
    first_frame: Option<u32>,
    snapshots: VecDeque<Arc<FrameSnapshot>>,
    snapshot_bytes: usize,
    /// Evicted by the last update, released by `after_delivery` (or the next update).
    retired: Vec<Arc<FrameSnapshot>>,
    stats: StoreStats,
}

/// The index's settings column, its memory allocated and touched now: bounded at start-up,
/// not growing while the index fills (≈ 290 KiB per port).
fn touched_settings() -> VecDeque<Option<FrameSettings>> {
    let mut column = VecDeque::with_capacity(INDEX_FRAMES);
    column.resize(INDEX_FRAMES, None);
    column.clear();
    column
}

/// What the servers see of one port's ring.
pub struct PortStore {
    reader: CircbufReader,
    inner: Mutex<Inner>,
    headers: Mutex<HashMap<HeaderKey, Bytes>>,
    spare: SpareFile,
}

impl PortStore {
    pub fn new(reader: CircbufReader) -> Self {
        PortStore {
            reader,
            inner: Mutex::new(Inner {
                index: VecDeque::with_capacity(INDEX_FRAMES),
                index_settings: touched_settings(),
                first_frame: None,
                snapshots: VecDeque::new(),
                snapshot_bytes: 0,
                retired: Vec::new(),
                stats: StoreStats::default(),
            }),
            headers: Mutex::new(HashMap::new()),
            spare: SpareFile::default(),
        }
    }

    fn inner(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn reader(&self) -> &CircbufReader {
        &self.reader
    }

    pub fn port(&self) -> usize {
        self.reader.port()
    }

    pub fn pointers(&self) -> Result<Pointers, FrameError> {
        self.reader.pointers()
    }

    /// Header tables for a format (cached).
    pub fn tables(&self, key: HeaderKey) -> Bytes {
        let mut headers = self.headers.lock().unwrap_or_else(|e| e.into_inner());
        if headers.len() > 64 {
            headers.clear();
        }
        headers
            .entry(key)
            .or_insert_with(|| Bytes::from(jpeg::tables(key)))
            .clone()
    }

    pub fn stats(&self) -> StoreStats {
        self.inner().stats
    }

    pub fn newest(&self) -> Option<Arc<FrameSnapshot>> {
        self.inner().snapshots.back().cloned()
    }

    pub fn snapshot(&self, frame: u32) -> Option<Arc<FrameSnapshot>> {
        let inner = self.inner();
        inner
            .snapshots
            .iter()
            .rev()
            .find(|s| s.frame() == frame)
            .cloned()
    }

    /// The indexed record of `frame` (it may have been overwritten since: validate before use).
    pub fn info(&self, frame: u32) -> Option<FrameInfo> {
        let inner = self.inner();
        inner
            .index
            .iter()
            .rev()
            .find(|i| i.frame() == frame)
            .copied()
    }

    /// Indexed frames, oldest first.
    pub fn index(&self) -> Vec<FrameInfo> {
        self.inner().index.iter().copied().collect()
    }

    /// The oldest frame still indexed.
    pub fn oldest_frame(&self) -> Option<u32> {
        self.inner().index.front().map(FrameInfo::frame)
    }

    /// The first frame indexed since the store started.
    pub fn first_frame(&self) -> Option<u32> {
        self.inner().first_frame
    }

    pub fn newest_frame(&self) -> Option<u32> {
        self.inner().index.back().map(FrameInfo::frame)
    }

    /// Builds a snapshot of an indexed frame straight from the ring (checked before and after).
    pub fn snapshot_from_ring(
        &self,
        info: &FrameInfo,
        meta: &dyn FrameMetaProvider,
    ) -> Result<FrameSnapshot, FrameError> {
        let length = info.length();
        let data = super::sendable::filled(length + EOI.len(), |dst| self.fill_frame(info, dst))?;
        Ok(self.make_snapshot(info, data, None, meta))
    }

    /// Copies the frame's data + EOI into `dst`, checked before and after copying.
    fn fill_frame(&self, info: &FrameInfo, dst: &mut [u8]) -> Result<(), FrameError> {
        let (data, eoi) = dst.split_at_mut(info.length());
        eoi.copy_from_slice(&EOI);
        self.reader.copy_data_into(info, data)
    }

    /// A new frame's data + EOI in a buffer the servers can send without a copy
    /// ([`sendable`](super::sendable)), from the spare file when it is large enough.
    fn copy_new_frame(&self, info: &FrameInfo) -> Result<Bytes, FrameError> {
        self.spare
            .filled(info.length() + EOI.len(), |dst| self.fill_frame(info, dst))
    }

    /// Work kept off the path from the interrupt to the clients: releases the snapshots the
    /// last update evicted and makes the spare file for the next frame.
    pub fn after_delivery(&self) {
        let (retired, next_len) = {
            let mut inner = self.inner();
            let newest = inner.snapshots.back().map_or(0, |s| s.data.len());
            (std::mem::take(&mut inner.retired), newest)
        };
        drop(retired);
        if next_len > 0 {
            // A quarter more than the last frame: the next is about as large.
            self.spare.prepare(next_len + next_len / 4);
        }
    }

    /// The settings an indexed record's Exif was made with, if it is indexed.
    fn indexed_settings(&self, info: &FrameInfo) -> Option<Option<FrameSettings>> {
        let inner = self.inner();
        let at = inner.index.iter().rposition(|i| i == info)?;
        inner.index_settings.get(at).copied()
    }

    /// The header of an indexed record: its format's tables (cached) and its Exif segment
    /// (with the settings it was first made with, for a frame already indexed).
    pub fn record_header(&self, info: &FrameInfo, meta: &dyn FrameMetaProvider) -> RecordHeader {
        let key = HeaderKey::of(&info.header);
        let settings = self
            .indexed_settings(info)
            .unwrap_or_else(|| meta.frame_settings(self.port(), info.frame()));
        let exif = jpeg::exif_segment(&ExifFields {
            port: self.port(),
            frame: info.frame(),
            timestamp_us: info.timestamp_us,
            exposure_us: settings.map(|s| s.exposure_us),
            gains: settings.map(|s| s.gains),
        });
        RecordHeader {
            key,
            tables: self.tables(key),
            exif: Bytes::from(exif),
            settings,
        }
    }

    fn make_snapshot(
        &self,
        info: &FrameInfo,
        data: Bytes,
        histogram: Option<Arc<Histogram>>,
        meta: &dyn FrameMetaProvider,
    ) -> FrameSnapshot {
        let RecordHeader {
            key,
            tables,
            exif,
            settings,
        } = self.record_header(info, meta);
        FrameSnapshot {
            info: *info,
            key,
            tables,
            data,
            exif,
            histogram,
            settings,
        }
    }

    /// Indexes the frames completed since the last call and snapshots them; returns the new
    /// snapshots, oldest first. Called by the image thread only.
    pub fn update(
        &self,
        meta: &dyn FrameMetaProvider,
    ) -> Result<Vec<Arc<FrameSnapshot>>, FrameError> {
        let pointers = self.reader.pointers()?;
        let newest_known = self.newest_frame();
        let mut found = Vec::with_capacity(8);
        self.reader
            .walk_back(pointers.write_pointer, WALK_FRAMES, &mut found);
        found.retain(|f| newest_known.is_none_or(|n| FrameNo(f.frame()).is_after(FrameNo(n))));
        let mut fresh = Vec::with_capacity(found.len());
        let mut overrun = 0;
        let mut missed = 0u64;
        let mut previous = newest_known;
        for info in found.iter().rev() {
            if let Some(p) = previous {
                missed += (FrameNo(info.frame()) - FrameNo(p))
                    .saturating_sub(1)
                    .max(0) as u64;
            }
            previous = Some(info.frame());
            let histogram = self.reader.histograms(info.frame()).map(Arc::new);
            match self.copy_new_frame(info) {
                Ok(data) => {
                    // Histograms are kept for 16 frames: re-check they are this frame's.
                    let still = self
                        .reader
                        .pointers()
                        // Counts of compressed frames (not frame numbers).
                        .map(|p| p.frames.wrapping_sub(pointers.frames) < 8);
                    let histogram = histogram.filter(|_| still.unwrap_or(false));
                    fresh.push(Arc::new(self.make_snapshot(info, data, histogram, meta)));
                }
                Err(e) if e.is_overrun() => overrun += 1,
                Err(e) => return Err(e),
            }
        }
        let mut inner = self.inner();
        // Not released by `after_delivery` (a caller that does not deliver): released now.
        let retired_before = std::mem::take(&mut inner.retired);
        inner.stats.overrun += overrun;
        inner.stats.missed += missed;
        for info in found.iter().rev() {
            if inner.index.len() == INDEX_FRAMES {
                inner.index.pop_front();
                inner.index_settings.pop_front();
            }
            inner.first_frame.get_or_insert(info.frame());
            inner.index.push_back(*info);
            let settings = fresh
                .iter()
                .find(|s| s.info == *info)
                .and_then(|s| s.settings);
            inner.index_settings.push_back(settings);
        }
        for snap in &fresh {
            inner.stats.frames += 1;
            inner.stats.bytes += snap.data.len() as u64;
            inner.snapshot_bytes += snap.data.len();
            inner.snapshots.push_back(snap.clone());
        }
        // Snapshots outlive their ring records only briefly: at most half a ring's worth.
        let budget = SNAPSHOT_BYTES.min(self.reader.ring_bytes() / 2);
        while inner.snapshots.len() > MAX_SNAPSHOTS
            || (inner.snapshots.len() > MIN_SNAPSHOTS && inner.snapshot_bytes > budget)
        {
            if let Some(old) = inner.snapshots.pop_front() {
                inner.snapshot_bytes -= old.data.len();
                inner.retired.push(old);
            }
        }
        drop(inner);
        drop(retired_before);
        Ok(fresh)
    }
}

/// Where the image thread delivers new frames (the servers' fan-out).
pub trait FrameListener: Send + Sync {
    fn frame_ready(&self, port: usize, snapshot: &Arc<FrameSnapshot>);
}

/// A replaceable metadata provider (framepars plugs itself in when it starts).
pub struct MetaSlot(RwLock<Arc<dyn FrameMetaProvider>>);

impl MetaSlot {
    pub fn new(provider: Arc<dyn FrameMetaProvider>) -> Self {
        MetaSlot(RwLock::new(provider))
    }
    pub fn set(&self, provider: Arc<dyn FrameMetaProvider>) {
        *self.0.write().unwrap_or_else(|e| e.into_inner()) = provider;
    }
    pub fn get(&self) -> Arc<dyn FrameMetaProvider> {
        self.0.read().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

impl FrameMetaProvider for MetaSlot {
    fn frame_settings(&self, port: usize, frame: u32) -> Option<FrameSettings> {
        self.get().frame_settings(port, frame)
    }
    fn frame_format(&self, port: usize, frame: u32) -> Option<FrameFormat> {
        self.get().frame_format(port, frame)
    }
}

/// Counters of the image thread.
#[derive(Debug, Default)]
pub struct ImageThreadStats {
    pub interrupts: AtomicU64,
    pub missed_interrupts: AtomicU64,
    pub errors: AtomicU64,
}

pub struct ImageThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    pub stores: Arc<Vec<Arc<PortStore>>>,
    pub stats: Arc<ImageThreadStats>,
}

/// How often the thread looks at the pointers without an interrupt (missed interrupts, or
/// hardware without a compressor interrupt line).
const POLL: Duration = Duration::from_millis(20);

impl ImageThread {
    /// Starts the image thread for `ports` ports.
    pub fn start(
        hardware: &Hardware,
        ports: usize,
        meta: Arc<MetaSlot>,
        listener: Arc<dyn FrameListener>,
    ) -> Result<Self, IrqError> {
        let stores: Arc<Vec<Arc<PortStore>>> = Arc::new(
            (0..ports)
                .filter_map(|p| CircbufReader::new(hardware, p))
                .map(|r| Arc::new(PortStore::new(r)))
                .collect(),
        );
        let kinds: Vec<IrqKind> = stores
            .iter()
            .map(|s| IrqKind::CompressorDone(s.port()))
            .collect();
        let irq = match hardware.interrupts.open(&kinds) {
            Ok(irq) => Some(irq),
            Err(IrqError::NotConfigured(kind)) => {
                tracing::warn!(?kind, "no compressor interrupt; polling the write pointers");
                None
            }
            Err(e) => return Err(e),
        };
        let regs = hardware.regs.clone();
        if irq.is_some() {
            // The compressor-done interrupt is off after reset: without this the thread
            // would only ever wake on its poll timeout.
            for store in stores.iter() {
                regs.write_word(
                    cmprs::base(store.port()) + cmprs::INTERRUPTS,
                    cmprs::IRQ_ENABLE,
                )
                .map_err(|e| IrqError::Io {
                    path: "compressor interrupt enable".into(),
                    source: std::io::Error::other(e.to_string()),
                })?;
            }
        }
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(ImageThreadStats::default());
        let handle = {
            let (stop, stores, stats) = (stop.clone(), stores.clone(), stats.clone());
            std::thread::Builder::new()
                .name("image".into())
                .spawn(move || {
                    let mut irq = irq;
                    let mut events: Vec<IrqEvent> = Vec::with_capacity(8);
                    while !stop.load(Ordering::Acquire) {
                        events.clear();
                        let woke = match irq.as_mut() {
                            Some(irq) => irq.wait(POLL, &mut events),
                            None => {
                                std::thread::sleep(Duration::from_millis(2));
                                Ok(0)
                            }
                        };
                        if let Err(e) = woke {
                            tracing::error!(error = %e, "compressor interrupts failed; polling");
                            irq = None;
                            continue;
                        }
                        let meta = meta.get();
                        let due: Vec<usize> = if events.is_empty() {
                            (0..stores.len()).collect()
                        } else {
                            events
                                .iter()
                                .filter_map(|e| match e.kind {
                                    IrqKind::CompressorDone(p) => {
                                        stats.interrupts.fetch_add(1, Ordering::Relaxed);
                                        stats
                                            .missed_interrupts
                                            .fetch_add(e.missed as u64, Ordering::Relaxed);
                                        stores.iter().position(|s| s.port() == p)
                                    }
                                    _ => None,
                                })
                                .collect()
                        };
                        for &i in &due {
                            let store = &stores[i];
                            if !events.is_empty() {
                                let _ = regs.write_word(
                                    cmprs::base(store.port()) + cmprs::INTERRUPTS,
                                    cmprs::IRQ_CLEAR,
                                );
                            }
                            match store.update(meta.as_ref()) {
                                Ok(fresh) => {
                                    for snap in &fresh {
                                        listener.frame_ready(store.port(), snap);
                                    }
                                }
                                Err(e) => {
                                    stats.errors.fetch_add(1, Ordering::Relaxed);
                                    tracing::debug!(port = store.port(), error = %e, "ring update failed");
                                }
                            }
                        }
                        // Once every due port has delivered: one port's spare file must not
                        // delay another port's frame that came with the same wake-up.
                        for &i in &due {
                            stores[i].after_delivery();
                        }
                    }
                })
                .map_err(|e| IrqError::Io {
                    path: "image thread".into(),
                    source: e,
                })?
        };
        Ok(ImageThread {
            stop,
            handle: Some(handle),
            stores,
            stats,
        })
    }

    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

impl Drop for ImageThread {
    fn drop(&mut self) {
        self.shutdown();
    }
}
