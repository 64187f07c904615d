//! The simulated compressor channels and their circular buffers: per frame a colour JPEG (from a
//! demosaic of the Bayer data) or JP4, written into the port's ring in the x393 layout
//! (`hw::cmprs`), progressively while the frame reads out; the write pointer and the
//! compressed-frame counter in the status registers; a compressor-done interrupt; the frame's
//! histograms into the histogram DMA area.
//!
//! Timing (discrete events of the FPGA model, Elphel's figures): the compressor starts once a
//! 20-row stripe is in memory and runs 3× faster than readout, so data lands in the ring from
//! `sync + 20·t_row` on, in chunks, and the frame completes at
//! `sync + rows·t_row + 20/3·t_row` (capped inside the frame period).
//!
//! The pixel work (exposure, noise, mosaic, gamma, demosaic, JPEG encoding) is done by one
//! worker thread per port, never under the FPGA lock: the job is handed over at the frame sync
//! and its result is needed only at the first data chunk. With the stepped clock the model
//! waits for the worker there (deterministic); free-running, a chunk whose data is not ready
//! yet is postponed (the frame completes late, as on an overloaded machine), and a frame sync
//! that finds the compressor still busy skips that frame. A frame whose data came late still
//! lands in chunks, from then on over the compressor's own time (a third of the readout) as
//! far as 0.9 of the frame period allows.

use std::collections::VecDeque;
use std::sync::atomic::{Ordering, fence};
use std::sync::{Arc, Mutex, OnceLock};

use crossbeam::channel::{Receiver, Sender, TryRecvError};

use super::histogram::{self, HistWindow, Histograms};
use super::imaging::{
    Gamma, Noise, RadianceCache, RadianceSource, Readout, SensorModel, SyntheticScene, demosaic,
    expose, readout_for,
};
use super::irq::SimIrqLines;
use super::light::{Light, LightSchedule};
use super::sensor::CapturedSettings;
use super::worker::DeviceWorker;
use crate::frameno::FrameNo;
use crate::hw::SharedBuffer;
use crate::hw::cmprs::{
    ALIGN, ColorMode, FrameHeader, FrameTrailer, HEADER_BYTES, JP4_MACROBLOCK, MAX_DATA_BYTES,
    META_PAGES, SIGNATURE, TRAILER_BYTES, jp4_shuffle, quant_table, record_bytes,
};
use crate::hw::irq::IrqKind;
use crate::hw::regmap::cmprs::{self, Format, RunMode, Status};
use crate::hw::regmap::{PORTS, ext, status};

/// Data chunks per frame (the DMA pointer advances this many times during readout). x393's
/// pointer moves in 32-byte steps as its DMA writes; 32 steps keep the model cheap while the
/// data still lands about as continuously as a reader following it can see.
const CHUNKS: u32 = 32;
/// Free-running: how long a chunk waits before looking again for late worker output.
const RETRY_NS: u64 = 1_000_000;

/// What the pixel pipeline made of one frame, kept for tests (the "source frame" of the JPEG).
#[derive(Debug, Clone)]
pub struct SourceFrame {
    pub port: usize,
    pub frame: u32,
    pub settings: CapturedSettings,
    /// The light it was exposed under.
    pub light: Light,
    pub color: ColorMode,
    pub quality: u8,
    pub bayer_shift: u8,
    /// Size of the Bayer readout.
    pub width: usize,
    pub height: usize,
    /// 12-bit Bayer counts as read out.
    pub raw: Vec<u16>,
    /// 8-bit Bayer after the gamma table (what JP4 carries and histograms count).
    pub bayer8: Vec<u8>,
    /// The image handed to the JPEG encoder: interleaved RGB (colour), grey (mono) or the
    /// JP4-ordered grey image; `encoded_width × encoded_height`.
    pub encoder_input: Vec<u8>,
    pub encoded_width: usize,
    pub encoded_height: usize,
    /// Ground truth of the scene the frame shows (the scene is static; this is its source).
    pub scene: Arc<dyn RadianceSource>,
}

impl std::fmt::Debug for dyn RadianceSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

/// Settings shared by all ports' pipelines.
pub struct ImagingSetup {
    source: OnceLock<Arc<dyn RadianceSource>>,
    pub model: SensorModel,
    /// Source frames kept per port for inspection (0: none).
    keep_sources: Mutex<usize>,
    /// The raw frame memory (`hw::framemem`) the sensor channels write every frame into.
    pub frame_memory: OnceLock<SharedBuffer>,
    /// The scene's light, frame by frame (all ports see the same light).
    light: Mutex<LightSchedule>,
}

impl Default for ImagingSetup {
    fn default() -> Self {
        ImagingSetup {
            source: OnceLock::new(),
            model: SensorModel::default(),
            keep_sources: Mutex::new(0),
            frame_memory: OnceLock::new(),
            light: Mutex::new(LightSchedule::default()),
        }
    }
}

impl ImagingSetup {
    /// The radiance source; the synthetic scene unless another was set before first use.
    pub fn source(&self) -> Arc<dyn RadianceSource> {
        self.source
            .get_or_init(|| Arc::new(SyntheticScene::default_quad()))
            .clone()
    }

    /// Sets the radiance source; `false` if one is already in use.
    pub fn set_source(&self, source: Arc<dyn RadianceSource>) -> bool {
        self.source.set(source).is_ok()
    }

    pub fn keep_sources(&self) -> usize {
        *self.keep_sources.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn set_keep_sources(&self, n: usize) {
        *self.keep_sources.lock().unwrap_or_else(|e| e.into_inner()) = n;
    }

    /// Light from frame `from` on (`None`: every frame from now on).
    pub fn set_light(&self, from: Option<FrameNo>, light: Light) {
        self.light
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .set(from, light);
    }

    pub fn light_at(&self, frame: FrameNo) -> Light {
        self.light
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .at(frame)
    }
}

struct Job {
    frame: u32,
    settings: CapturedSettings,
    format: Format,
    /// The scene's light for this frame.
    light: Light,
    /// The sensor channel's histogram window as this frame's page left it.
    hist_window: HistWindow,
}

struct JobResult {
    frame: u32,
    /// Entropy-coded data only (no JPEG markers before it, no EOI).
    data: Vec<u8>,
    width: u16,
    height: u16,
    bayer_shift: u8,
    hist: Box<Histograms>,
    source: Option<SourceFrame>,
}

/// The frame being compressed.
struct Active {
    frame: u32,
    format: Format,
    timestamp_us: u64,
    /// Ring offset of the record's header.
    start: usize,
    result: Option<Result<JobResult, String>>,
    /// Data bytes already in the ring.
    written: usize,
    chunk: u32,
    first_chunk_ns: u64,
    done_ns: u64,
    next_ns: u64,
    /// The compressor's own time for the whole frame once all rows are in memory (it runs
    /// 3× faster than readout), and the latest it completes (0.9 of the frame period).
    compress_ns: u64,
    limit_ns: u64,
    mirror_h: bool,
    mirror_v: bool,
}

/// One compressor channel.
pub struct Channel {
    port: usize,
    ring: SharedBuffer,
    hist: Option<SharedBuffer>,
    worker: DeviceWorker<Job, Result<JobResult, String>>,
    sources: Arc<Mutex<VecDeque<SourceFrame>>>,
    single_armed: bool,
    irq_enabled: bool,
    irq_pending: bool,
    /// Byte offset where the record after the last complete frame starts.
    write_pointer: usize,
    frames: u32,
    last_frame: u32,
    /// The frame started last (x393 latches it at the sync that starts the frame).
    started_frame: u32,
    skipped: u32,
    active: Option<Active>,
}

impl Channel {
    fn new(
        port: usize,
        ring: SharedBuffer,
        hist: Option<SharedBuffer>,
        setup: Arc<ImagingSetup>,
    ) -> Self {
        let sources = Arc::new(Mutex::new(VecDeque::new()));
        let worker = DeviceWorker::spawn(format!("sim-cmprs{port}"), 2, move |jobs, results| {
            run_worker(port, setup, jobs, results)
        });
        Channel {
            port,
            ring,
            hist,
            worker,
            sources,
            single_armed: false,
            irq_enabled: false,
            irq_pending: false,
            write_pointer: 0,
            frames: 0,
            last_frame: 0,
            started_frame: 0,
            skipped: 0,
            active: None,
        }
    }

    fn running(&self, control: u32) -> bool {
        match RunMode::decode(control) {
            RunMode::Run => true,
            RunMode::Single => self.single_armed,
            RunMode::Stop | RunMode::Reset => false,
        }
    }
}

/// A DMA write at a ring offset, wrapping at the end of the ring.
fn ring_write(ring: &SharedBuffer, offset: usize, bytes: &[u8]) {
    let len = ring.len();
    if len == 0 {
        return;
    }
    let mut offset = offset % len;
    let mut rest = bytes;
    while !rest.is_empty() {
        let n = rest.len().min(len - offset);
        // Offsets are reduced modulo the ring, so these writes are in bounds.
        let _ = ring.write_from(offset, &rest[..n]);
        rest = &rest[n..];
        offset = (offset + n) % len;
    }
}

/// All compressor channels of the FPGA.
#[derive(Default)]
pub struct ImagePath {
    channels: Vec<Option<Channel>>,
    irq: Option<Arc<SimIrqLines>>,
    blocking: bool,
    pub setup: Arc<ImagingSetup>,
}

/// Register values of a port's compressor block at a frame sync.
#[derive(Debug, Clone, Copy)]
pub struct CompressorRegs {
    pub control: u32,
    pub format: u32,
    /// The sensor channel's histogram window 0 (`HIST_LT0`, `HIST_WH0`).
    pub hist_window: [u32; 2],
}

impl ImagePath {
    /// Connects the channels to their buffers. `blocking`: wait for the workers (stepped clock).
    pub fn attach(
        &mut self,
        rings: &[SharedBuffer],
        hists: &[SharedBuffer],
        irq: Arc<SimIrqLines>,
        blocking: bool,
    ) {
        self.channels = (0..PORTS)
            .map(|port| {
                rings.get(port).map(|ring| {
                    Channel::new(
                        port,
                        ring.clone(),
                        hists.get(port).cloned(),
                        self.setup.clone(),
                    )
                })
            })
            .collect();
        self.irq = Some(irq);
        self.blocking = blocking;
    }

    fn channel(&mut self, port: usize) -> Option<&mut Channel> {
        self.channels.get_mut(port).and_then(Option::as_mut)
    }

    /// A write to the compressor block (the value is also kept in the register file).
    pub fn on_write(&mut self, port: usize, reg: u32, value: u32) {
        let Some(ch) = self.channel(port) else {
            return;
        };
        match reg {
            cmprs::CONTROL => match RunMode::decode(value) {
                RunMode::Single => ch.single_armed = true,
                RunMode::Reset => {
                    ch.single_armed = false;
                    ch.write_pointer = 0;
                    ch.frames = 0;
                    ch.skipped = 0;
                }
                RunMode::Run | RunMode::Stop => ch.single_armed = false,
            },
            cmprs::INTERRUPTS => match value & 3 {
                cmprs::IRQ_CLEAR => ch.irq_pending = false,
                cmprs::IRQ_DISABLE => ch.irq_enabled = false,
                cmprs::IRQ_ENABLE => ch.irq_enabled = true,
                _ => {}
            },
            _ => {}
        }
    }

    /// Status-block reads this model answers.
    pub fn read_status(&self, word: u32) -> Option<u32> {
        for (port, ch) in self.channels.iter().enumerate() {
            let Some(ch) = ch else { continue };
            if word == status::cmprs(port) {
                return Some(
                    Status::encode(
                        ch.single_armed || ch.active.is_some(),
                        ch.active.is_some(),
                        ch.irq_pending,
                        ch.irq_enabled,
                        ch.last_frame,
                        ch.skipped,
                    )
                    .0,
                );
            }
            if word == status::cmprs_pointer(port) {
                return Some((ch.write_pointer / ALIGN) as u32);
            }
            if word == status::cmprs_frames(port) {
                return Some(ch.frames);
            }
        }
        None
    }

    /// The camd extension words of a port's compressor progress: the chunk pointer and the
    /// frame started last (`regmap::ext::{CHUNK_POINTER, CMPRS_FRAME}`).
    pub fn read_progress(&self, port: usize, reg: u32) -> Option<u32> {
        let ch = self.channels.get(port)?.as_ref()?;
        match reg {
            ext::CHUNK_POINTER => {
                let landed = ch.active.as_ref().map_or(ch.write_pointer, |a| {
                    (a.start + HEADER_BYTES + a.written) % ch.ring.len().max(1)
                });
                Some((landed / ALIGN) as u32)
            }
            ext::CMPRS_FRAME => Some(ch.started_frame),
            _ => None,
        }
    }

    /// Frame sync of `port`: start compressing `frame` if the compressor runs.
    pub fn frame_sync(
        &mut self,
        port: usize,
        t: u64,
        period_ns: u64,
        timestamp_us: u64,
        settings: &CapturedSettings,
        regs: CompressorRegs,
    ) {
        let light = self.setup.light_at(settings.frame);
        let Some(ch) = self.channel(port) else {
            return;
        };
        if !ch.running(regs.control) {
            return;
        }
        if RunMode::decode(regs.control) == RunMode::Single {
            ch.single_armed = false;
        }
        if ch.active.is_some() {
            ch.skipped = ch.skipped.saturating_add(1);
            return;
        }
        let Some(format) = Format::decode(regs.format) else {
            ch.skipped = ch.skipped.saturating_add(1);
            return;
        };
        let row_ns = settings.row_time_ns.max(1);
        let rows = readout_for(settings).height as u64;
        let limit_ns = if period_ns > 0 {
            t + period_ns * 9 / 10
        } else {
            u64::MAX
        };
        let done_ns = (t + rows * row_ns + 20 * row_ns / 3).min(limit_ns);
        let first_chunk_ns = (t + 20 * row_ns).min(done_ns);
        let job = Job {
            frame: settings.frame.get(),
            settings: settings.clone(),
            format,
            light,
            hist_window: HistWindow::decode(regs.hist_window),
        };
        if ch.worker.send(job).is_err() {
            ch.skipped = ch.skipped.saturating_add(1);
            return;
        }
        // The DMA starts here: the record's header area no longer holds the old frame.
        let start = ch.write_pointer;
        ring_write(&ch.ring, start, &[0u8; HEADER_BYTES]);
        ch.started_frame = settings.frame.get();
        ch.active = Some(Active {
            frame: settings.frame.get(),
            format,
            timestamp_us,
            start,
            result: None,
            written: 0,
            chunk: 0,
            first_chunk_ns,
            done_ns,
            next_ns: first_chunk_ns,
            compress_ns: rows * row_ns / 3,
            limit_ns,
            mirror_h: settings.mirror_h,
            mirror_v: settings.mirror_v,
        });
    }

    pub fn next_event_ns(&self) -> Option<u64> {
        self.channels
            .iter()
            .flatten()
            .filter_map(|ch| ch.active.as_ref().map(|a| a.next_ns))
            .min()
    }

    /// Processes the compressor events due at `t`; `present` is the time the model is being
    /// brought to (≥ `t`). `to_us` converts a model time to the camera clock (µs).
    pub fn process(&mut self, t: u64, present: u64, to_us: impl Fn(u64) -> u64) {
        let blocking = self.blocking;
        let irq = self.irq.clone();
        for ch in self.channels.iter_mut().flatten() {
            let Some(active) = ch.active.as_mut() else {
                continue;
            };
            if active.next_ns > t {
                continue;
            }
            if active.result.is_none() {
                let received = if blocking {
                    ch.worker
                        .recv()
                        .map_err(|_| "compressor worker ended".to_string())
                        .and_then(|r| r)
                        .map(Some)
                } else {
                    match ch.worker.try_recv() {
                        Ok(r) => r.map(Some),
                        Err(TryRecvError::Empty) => Ok(None),
                        Err(TryRecvError::Disconnected) => Err("compressor worker ended".into()),
                    }
                };
                match received {
                    Ok(Some(result)) => {
                        active.result = Some(Ok(result));
                        if t > active.first_chunk_ns {
                            // A late worker: the compressor starts now, with every row in
                            // memory, and lands its chunks over its own time (as far as the
                            // frame period allows) — still progressively, only later.
                            active.first_chunk_ns = t;
                            active.next_ns = t;
                            let own = (t + active.compress_ns).min(active.limit_ns);
                            active.done_ns = active.done_ns.max(own).max(t);
                        }
                    }
                    Ok(None) => {
                        // Late worker: look again shortly; the frame completes late.
                        active.next_ns = t + RETRY_NS;
                        active.done_ns = active.done_ns.max(active.next_ns);
                        continue;
                    }
                    Err(e) => active.result = Some(Err(e)),
                }
            }
            let Some(result) = active.result.as_ref() else {
                continue;
            };
            let data = match result {
                Ok(r) if r.frame == active.frame && r.data.len() <= MAX_DATA_BYTES => &r.data,
                Ok(r) if r.data.len() > MAX_DATA_BYTES => {
                    tracing::warn!(port = ch.port, frame = r.frame, "frame too large; skipped");
                    ch.skipped = ch.skipped.saturating_add(1);
                    ch.active = None;
                    continue;
                }
                Ok(_) | Err(_) => {
                    if let Err(e) = result {
                        tracing::warn!(port = ch.port, error = %e, "compressor frame lost");
                    }
                    ch.skipped = ch.skipped.saturating_add(1);
                    ch.active = None;
                    continue;
                }
            };
            if record_bytes(data.len()) > ch.ring.len() {
                ch.skipped = ch.skipped.saturating_add(1);
                ch.active = None;
                continue;
            }
            active.chunk += 1;
            let last = active.chunk >= CHUNKS || t >= active.done_ns;
            // Data lands in 32-byte units, proportionally to the chunks so far.
            let target = if last {
                data.len()
            } else {
                (data.len() * active.chunk as usize / CHUNKS as usize) / ALIGN * ALIGN
            };
            if target > active.written {
                let from = active.written;
                ring_write(
                    &ch.ring,
                    active.start + HEADER_BYTES + from,
                    &data[from..target],
                );
                active.written = target;
            }
            if !last {
                let span = active.done_ns.saturating_sub(active.first_chunk_ns);
                active.next_ns = (active.first_chunk_ns
                    + span * active.chunk as u64 / CHUNKS as u64)
                    .max(t)
                    .min(active.done_ns);
                // Make data writes visible before any later header/trailer write.
                fence(Ordering::Release);
                continue;
            }
            // Complete: padding, trailer, then the header with its signature (last).
            let len = data.len();
            let record = record_bytes(len);
            let pad_from = active.start + HEADER_BYTES + len;
            let pad_len = record - HEADER_BYTES - len - TRAILER_BYTES;
            ring_write(&ch.ring, pad_from, &vec![0u8; pad_len]);
            let trailer = FrameTrailer {
                sec: (active.timestamp_us / 1_000_000) as u32,
                usec: (active.timestamp_us % 1_000_000) as u32,
                length: len as u32,
            };
            ring_write(
                &ch.ring,
                active.start + record - TRAILER_BYTES,
                &trailer.encode(),
            );
            fence(Ordering::Release);
            let Some(Ok(result)) = active.result.take() else {
                continue;
            };
            // The header says when the frame really became complete in the ring and the
            // interrupt was raised, as the FPGA's does. On a free-running clock that is the
            // present, which can be after the event was due (the clock thread wakes late); on a
            // stepped clock, the event's own time.
            let done_us = to_us(if blocking { t } else { present.max(t) });
            let mut flags = result.bayer_shift & 3;
            if active.mirror_h {
                flags |= crate::hw::cmprs::FLAG_FLIP_H;
            }
            if active.mirror_v {
                flags |= crate::hw::cmprs::FLAG_FLIP_V;
            }
            let header = FrameHeader {
                frame: active.frame,
                done_sec: (done_us / 1_000_000) as u32,
                done_usec: (done_us % 1_000_000) as u32,
                quality: active.format.quality,
                color: active.format.color.code(),
                flags,
                width: result.width,
                height: result.height,
                meta_index: (active.frame % META_PAGES) as u16,
                signature: SIGNATURE,
                length: len as u32,
            };
            ring_write(&ch.ring, active.start, &header.encode());
            fence(Ordering::Release);
            if let Some(hist) = &ch.hist {
                histogram::write(hist, active.frame, &result.hist);
            }
            if let Some(source) = result.source {
                let keep = self.setup.keep_sources();
                let mut kept = ch.sources.lock().unwrap_or_else(|e| e.into_inner());
                kept.push_back(source);
                while kept.len() > keep {
                    kept.pop_front();
                }
            }
            ch.write_pointer = (active.start + record) % ch.ring.len();
            ch.frames = ch.frames.wrapping_add(1);
            ch.last_frame = active.frame;
            ch.active = None;
            if ch.irq_enabled {
                ch.irq_pending = true;
                if let Some(irq) = &irq {
                    irq.raise(IrqKind::CompressorDone(ch.port));
                }
            }
        }
    }

    /// Source frames kept for `port` (oldest first), see [`ImagingSetup::set_keep_sources`].
    pub fn source_frame(&self, port: usize, frame: u32) -> Option<SourceFrame> {
        let ch = self.channels.get(port)?.as_ref()?;
        let kept = ch.sources.lock().unwrap_or_else(|e| e.into_inner());
        kept.iter().find(|s| s.frame == frame).cloned()
    }

    /// Frames compressed and skipped so far by `port`.
    pub fn counts(&self, port: usize) -> Option<(u32, u32)> {
        let ch = self.channels.get(port)?.as_ref()?;
        Some((ch.frames, ch.skipped))
    }
}

/// Entropy-coded data of a complete JFIF stream: the bytes after the SOS segment up to EOI.
pub fn entropy_data(jpeg: &[u8]) -> Option<&[u8]> {
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xff {
            return None;
        }
        let marker = jpeg[i + 1];
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if marker == 0xda {
            let start = i + 2 + len;
            let end = jpeg.len().checked_sub(2)?;
            return (start <= end && jpeg[end..] == [0xff, 0xd9]).then(|| &jpeg[start..end]);
        }
        i += 2 + len;
    }
    None
}

/// Encodes `image` (RGB or grey, per `color`) with the compressor's tables for `quality`.
pub fn encode(
    image: &[u8],
    width: usize,
    height: usize,
    color: ColorMode,
    quality: u8,
) -> Result<Vec<u8>, String> {
    encode_with(&mut Vec::new(), image, width, height, color, quality)
}

/// [`encode`] with the encoder's whole output (headers and scan) built in `out`, a buffer the
/// caller keeps from frame to frame: only the scan, of its own size, is newly allocated.
fn encode_with(
    out: &mut Vec<u8>,
    image: &[u8],
    width: usize,
    height: usize,
    color: ColorMode,
    quality: u8,
) -> Result<Vec<u8>, String> {
    use jpeg_encoder::{
        ChromaSubsamplingMethod, ColorType, Encoder, QuantizationTableType, SamplingFactor,
    };
    let (w, h) = (
        u16::try_from(width).map_err(|_| "width exceeds 65535")?,
        u16::try_from(height).map_err(|_| "height exceeds 65535")?,
    );
    out.clear();
    out.reserve(width * height / 2);
    let mut encoder = Encoder::new(&mut *out, quality);
    let table = |chroma| {
        QuantizationTableType::Custom(Box::new(quant_table(quality, chroma).map(u16::from)))
    };
    encoder.set_quantization_tables(table(false), table(true));
    let color_type = match color {
        ColorMode::Jpeg => {
            encoder.set_sampling_factor(SamplingFactor::F_2_2);
            encoder.set_chroma_subsampling_method(ChromaSubsamplingMethod::Average);
            ColorType::Rgb
        }
        ColorMode::Mono | ColorMode::Jp4 => ColorType::Luma,
    };
    encoder
        .encode(image, w, h, color_type)
        .map_err(|e| format!("JPEG encoder: {e}"))?;
    let data = entropy_data(out).ok_or("JPEG encoder output has no scan")?;
    Ok(data.to_vec())
}

/// The per-port worker: pixel pipeline and encoder.
fn run_worker(
    port: usize,
    setup: Arc<ImagingSetup>,
    jobs: Receiver<Job>,
    results: Sender<Result<JobResult, String>>,
) {
    let mut cache = RadianceCache::default();
    let noise = Noise::default();
    let gamma = Gamma::default();
    // Kept from frame to frame: the frame's buffers are large, and allocating them anew for
    // every frame leaves the allocator's heap fragmented (the daemon's memory creeps up).
    let (mut raw, mut bayer8, mut input, mut jpeg_out) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    while let Ok(job) = jobs.recv() {
        let source = setup.source();
        let readout: Readout = readout_for(&job.settings);
        let radiance = cache.get(source.as_ref(), port, readout);
        let seed = (port as u64) << 56 ^ (job.frame as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        expose(
            &radiance,
            &job.settings,
            &job.light,
            &setup.model,
            &noise,
            seed,
            &mut raw,
        );
        let (w, h) = (readout.width, readout.height);
        if let Some(mem) = setup.frame_memory.get() {
            // The sensor channel's DMA of the 12-bit readout (what the tile processor reads).
            let header = crate::hw::framemem::RawFrameHeader {
                frame: job.frame,
                width: w as u16,
                height: h as u16,
                left: readout.window.left as u16,
                top: readout.window.top as u16,
                decimation: readout.window.decimation as u8,
                bayer_shift: readout.bayer_shift,
                flags: readout.mirror_h as u8 | (readout.mirror_v as u8) << 1,
                bits: 12,
            };
            if let Err(e) = crate::hw::framemem::write_raw_frame(mem, port, &header, &raw) {
                tracing::debug!(port, error = %e, "raw frame not stored");
            }
        }
        gamma.apply(&raw, &mut bayer8);
        let shift = readout.bayer_shift ^ job.format.bayer_shift;
        let hist = histogram::compute(&bayer8, w, h, shift, job.hist_window);
        let (ew, eh) = match job.format.color {
            ColorMode::Jpeg => {
                demosaic(&bayer8, w, h, shift, &mut input);
                (w, h)
            }
            ColorMode::Mono => {
                demosaic(&bayer8, w, h, shift, &mut input);
                // In place: pixel i is written after pixel i's three bytes (at 3i) are read.
                let pixels = input.len() / 3;
                for i in 0..pixels {
                    let (r, g, b) = (input[3 * i], input[3 * i + 1], input[3 * i + 2]);
                    input[i] =
                        ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8;
                }
                input.truncate(pixels);
                (w, h)
            }
            ColorMode::Jp4 => {
                // JP4 covers whole macroblocks: pad by repeating the last Bayer pair.
                let (pw, ph) = (
                    w.div_ceil(JP4_MACROBLOCK) * JP4_MACROBLOCK,
                    h.div_ceil(JP4_MACROBLOCK) * JP4_MACROBLOCK,
                );
                let padded = pad_bayer(&bayer8, w, h, pw, ph);
                jp4_shuffle(&padded, pw, ph, &mut input);
                (pw, ph)
            }
        };
        let encoded = encode_with(
            &mut jpeg_out,
            &input,
            ew,
            eh,
            job.format.color,
            job.format.quality,
        );
        let keep = setup.keep_sources() > 0;
        let result = encoded.map(|data| JobResult {
            frame: job.frame,
            data,
            width: ew as u16,
            height: eh as u16,
            bayer_shift: shift,
            hist,
            source: keep.then(|| SourceFrame {
                port,
                frame: job.frame,
                settings: job.settings.clone(),
                light: job.light,
                color: job.format.color,
                quality: job.format.quality,
                bayer_shift: shift,
                width: w,
                height: h,
                raw: raw.clone(),
                bayer8: bayer8.clone(),
                encoder_input: input.clone(),
                encoded_width: ew,
                encoded_height: eh,
                scene: source.clone(),
            }),
        });
        if results.send(result).is_err() {
            return;
        }
    }
}

/// Pads a Bayer image to `pw × ph`, repeating the last column/row pair (keeps colour phase).
fn pad_bayer(bayer: &[u8], w: usize, h: usize, pw: usize, ph: usize) -> Vec<u8> {
    if (pw, ph) == (w, h) {
        return bayer.to_vec();
    }
    let mut out = vec![0u8; pw * ph];
    for y in 0..ph {
        let sy = if y < h { y } else { h - 2 + (y - h) % 2 };
        for x in 0..pw {
            let sx = if x < w { x } else { w - 2 + (x - w) % 2 };
            out[y * pw + x] = bayer[sy * w + sx];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entropy_data_is_found_and_has_no_ff_ff() {
        let image: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 13 % 256) as u8).collect();
        let data = encode(&image, 64, 48, ColorMode::Jpeg, 90).unwrap();
        assert!(!data.is_empty());
        assert!(data.windows(2).all(|w| w != [0xff, 0xff]));
        let grey = vec![128u8; 32 * 16];
        assert!(
            !encode(&grey, 32, 16, ColorMode::Jp4, 75)
                .unwrap()
                .is_empty()
        );
    }
}
