//! The image path at library level, on the stepped (deterministic) simulation: the sim's
//! compressor writes frames into the ring, the circbuf reader finds, validates and copies them,
//! the generated JPEG headers make files that a real decoder (jpeg-decoder) decodes to the
//! image the sim encoded.

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use camd::camera::start_port;
use camd::circbuf::meta::NoMeta;
use camd::circbuf::store::{FrameListener, FrameSnapshot, ImageThread, MetaSlot, PortStore};
use camd::circbuf::{CircbufReader, jpeg};
use camd::framepars::params::{COLOR_JP4, ParamId, p};
use camd::framepars::{ParamWrite, PortParams, TargetFrame};
use camd::hw::Hardware;
use camd::hw::cmprs::{ColorMode, jp4_unshuffle};
use camd::sim::{ClockMode, SimConfig, Simulator};

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

const EXPOSURE_US: u32 = 5000;

/// A 1280×960 window at 1/4 decimation: 320×240 frames.
fn small_defaults() -> Vec<(ParamId, u32)> {
    let mut defaults = common::SMALL_WINDOW.to_vec();
    defaults.extend([(p::EXPOS, EXPOSURE_US), (p::QUALITY, 90)]);
    defaults
}

struct Rig {
    sim: Simulator,
    hw: Hardware,
    /// The port's parameters, owned by the test as the frame thread owns them in the daemon.
    port: std::sync::Mutex<PortParams>,
}

impl Rig {
    /// The frame thread's work, after the test stepped the simulation.
    fn sync(&self) -> u32 {
        let mut port = self.port.lock().unwrap();
        port.sync_to_hardware(None).expect("frame sync");
        port.this_frame().get()
    }

    /// A transaction `lead` frames ahead of the current frame.
    fn set(&self, lead: u32, writes: &[(ParamId, u32)]) -> u32 {
        self.sync();
        let writes: Vec<ParamWrite> = writes
            .iter()
            .map(|&(id, v)| ParamWrite::new(id, v))
            .collect();
        self.port
            .lock()
            .unwrap()
            .apply(TargetFrame::Relative(lead), &writes)
            .expect("transaction")
            .frame()
            .get()
    }
}

fn start(ring_bytes: usize, clock: ClockMode, fps: f64, initial: &[(ParamId, u32)]) -> Rig {
    let sim = Simulator::new(SimConfig {
        ports: 1,
        clock,
        circbuf_bytes: ring_bytes,
        initial_period_ns: (1e9 / fps) as u64,
    })
    .expect("simulator");
    sim.keep_source_frames(64);
    let hw = sim.hardware();
    let mut writes: Vec<ParamWrite> = initial
        .iter()
        .map(|&(id, v)| ParamWrite::new(id, v))
        .collect();
    writes.push(ParamWrite::new(p::FP1000SLIM, (fps * 1000.0) as u32));
    let port = start_port(&hw, 0, &writes).expect("frame parameters");
    Rig {
        sim,
        hw,
        port: std::sync::Mutex::new(port),
    }
}

/// Decodes a served file; returns (width, height, pixels).
fn decode(file: &[u8]) -> (usize, usize, Vec<u8>) {
    let mut decoder = jpeg_decoder::Decoder::new(file);
    let pixels = decoder.decode().expect("served JPEG decodes");
    let info = decoder.info().expect("info");
    (info.width as usize, info.height as usize, pixels)
}

/// Checks a file against what the sim encoded for `frame`; returns the PSNR.
fn check_against_source(sim: &Simulator, frame: u32, file: &[u8]) -> f64 {
    let source = sim
        .source_frame(0, frame)
        .unwrap_or_else(|| panic!("source of frame {frame} kept"));
    let (w, h, pixels) = decode(file);
    assert_eq!((w, h), (source.encoded_width, source.encoded_height));
    match source.color {
        ColorMode::Jp4 => {
            // JP4 round-trips to the (8-bit, gamma-converted) Bayer data.
            let mut bayer = Vec::new();
            jp4_unshuffle(&pixels, w, h, &mut bayer);
            let cropped: Vec<u8> = (0..source.height)
                .flat_map(|y| bayer[y * w..y * w + source.width].to_vec())
                .collect();
            psnr(&cropped, &source.bayer8)
        }
        _ => psnr(&pixels, &source.encoder_input),
    }
}

#[test]
fn served_jpeg_matches_the_source_frame_and_exposure_changes_the_image() {
    let rig = start(4 << 20, ClockMode::Stepped, 30.0, &small_defaults());
    assert_eq!(rig.sim.run_until_compressed(0, 3, 30), 3);
    let store = PortStore::new(CircbufReader::new(&rig.hw, 0).unwrap());
    let fresh = store.update(&NoMeta).unwrap();
    assert_eq!(fresh.len(), 3, "three frames indexed");
    let mut means = Vec::new();
    for snap in &fresh {
        let file = snap.to_vec(true);
        let quality = check_against_source(&rig.sim, snap.frame(), &file);
        assert!(
            quality >= 35.0,
            "frame {} PSNR {quality:.1} dB",
            snap.frame()
        );
        let source = rig.sim.source_frame(0, snap.frame()).unwrap();
        assert_eq!((source.width, source.height), (320, 240));
        assert_eq!(snap.info.header.quality, 90);
        // The frame carries the programmed settings (exposure in whole rows).
        let row_us = source.settings.row_time_ns as f64 / 1000.0;
        assert!((source.settings.exposure_us - EXPOSURE_US as f64).abs() <= row_us / 2.0);
        means.push(source.raw.iter().map(|&v| v as f64).sum::<f64>() / source.raw.len() as f64);
    }
    // Double the exposure, frame-exact through framepars: the image gets brighter.
    rig.set(3, &[(p::EXPOS, 2 * EXPOSURE_US)]);
    rig.sim.run_until_compressed(0, 4, 30);
    let later = store.update(&NoMeta).unwrap();
    let last = later.last().unwrap();
    let source = rig.sim.source_frame(0, last.frame()).unwrap();
    let mean = source.raw.iter().map(|&v| v as f64).sum::<f64>() / source.raw.len() as f64;
    assert!(
        mean > 1.7 * means[0],
        "EXPOS doubled: mean {mean:.0} vs {:.0}",
        means[0]
    );
    let quality = check_against_source(&rig.sim, last.frame(), &last.to_vec(false));
    assert!(quality >= 35.0);
    // Histograms count every pixel of the frame, a quarter per colour.
    let hist = last.histogram.as_ref().expect("histogram");
    assert_eq!(hist.frame, last.frame());
    for c in 0..4 {
        assert_eq!(hist.total(c), 320 * 240 / 4);
    }
    let p50 = hist.percentile(1, 0.5);
    let mut sorted: Vec<u8> = source
        .bayer8
        .iter()
        .enumerate()
        .filter(|(i, _)| (i % 320) % 2 == 0 && (i / 320) % 2 == 0)
        .map(|(_, &v)| v)
        .collect();
    sorted.sort_unstable();
    let median = sorted[sorted.len() / 2] as f64;
    assert!((p50 - median).abs() <= 1.0, "p50 {p50} vs median {median}");
    // Ground truth of the centre camera is available for the frame's scene.
    let depth = source.scene.depth_center(1296.0, 968.0);
    assert!(depth.is_some_and(|d| d > 0.0));
}

#[test]
fn jp4_round_trips_to_the_bayer_data() {
    let mut initial = small_defaults();
    initial.push((p::COLOR, COLOR_JP4));
    let rig = start(4 << 20, ClockMode::Stepped, 30.0, &initial);
    rig.sim.run_until_compressed(0, 2, 30);
    let store = PortStore::new(CircbufReader::new(&rig.hw, 0).unwrap());
    let fresh = store.update(&NoMeta).unwrap();
    assert_eq!(fresh.len(), 2);
    for snap in &fresh {
        assert_eq!(snap.key.color, ColorMode::Jp4);
        assert_eq!(snap.key.width % 16, 0);
        let quality = check_against_source(&rig.sim, snap.frame(), &snap.to_vec(true));
        assert!(quality >= 35.0, "JP4 PSNR {quality:.1} dB");
    }
}

#[test]
fn ring_wraps_with_variable_frame_sizes() {
    // A 192 KiB ring and changing quality: records of different sizes wrap several times.
    let rig = start(192 << 10, ClockMode::Stepped, 30.0, &small_defaults());
    rig.sim.run_until_compressed(0, 1, 30);
    let store = PortStore::new(CircbufReader::new(&rig.hw, 0).unwrap());
    store.update(&NoMeta).unwrap();
    let mut sizes = std::collections::BTreeSet::new();
    let (mut wraps, mut last_wp, mut checked) = (0, 0, 0);
    let mut written = 0usize;
    for i in 0..90u32 {
        // Quality for a frame two syncs ahead, frame-exact through framepars.
        let quality = [60u32, 95, 75, 90, 40][i as usize % 5];
        rig.set(2, &[(p::QUALITY, quality)]);
        rig.sim.run_until_compressed(0, 1, 5);
        for snap in store.update(&NoMeta).unwrap() {
            sizes.insert(snap.info.length());
            written += snap.info.record_bytes();
            let q = check_against_source(&rig.sim, snap.frame(), &snap.to_vec(false));
            let floor = if snap.info.header.quality >= 90 {
                35.0
            } else {
                25.0
            };
            assert!(
                q >= floor,
                "frame {} q{} PSNR {q:.1}",
                snap.frame(),
                snap.info.header.quality
            );
            checked += 1;
        }
        let wp = store.pointers().unwrap().write_pointer;
        if wp < last_wp {
            wraps += 1;
        }
        last_wp = wp;
    }
    assert!(wraps >= 2, "ring wrapped {wraps} times ({written} bytes)");
    assert!(sizes.len() >= 5, "variable sizes: {sizes:?}");
    assert!(checked >= 85);
    assert_eq!(store.stats().overrun, 0);
}

#[test]
fn overwritten_frames_are_never_delivered() {
    let rig = start(96 << 10, ClockMode::Stepped, 30.0, &small_defaults());
    rig.sim.run_until_compressed(0, 2, 30);
    let store = PortStore::new(CircbufReader::new(&rig.hw, 0).unwrap());
    let first = store.update(&NoMeta).unwrap();
    let old = first[0].info;
    // Enough frames to lap the ring.
    rig.sim.run_until_compressed(0, 30, 90);
    let reader = store.reader();
    let mut data = Vec::new();
    let err = reader.copy_data(&old, &mut data).unwrap_err();
    assert!(err.is_overrun(), "{err}");
    assert!(store.snapshot_from_ring(&old, &NoMeta).is_err());
    // A copy that the writer overtakes midway fails its after-check.
    let pointers = reader.pointers().unwrap();
    let mut recent = Vec::new();
    reader.walk_back(pointers.write_pointer, 64, &mut recent);
    let oldest = *recent.last().unwrap();
    reader.validate(&oldest).unwrap();
    let mut part = vec![0u8; oldest.length() / 2];
    reader.copy_data_range(&oldest, 0, &mut part).unwrap();
    rig.sim.run_until_compressed(0, 3, 10);
    assert!(reader.validate(&oldest).is_err(), "overtaken while read");
}

/// The acceptance overrun test at library level: a free-running simulation overwrites a small
/// ring faster than a deliberately slow reader copies; every frame the reader accepts decodes
/// and matches the sim's source frame. Bounded in time and frames.
#[test]
fn slow_reader_of_a_fast_ring_gets_only_intact_frames() {
    // ~9 KB frames in a 64 KiB ring at 60 fps: the ring laps about every 120 ms.
    let rig = start(64 << 10, ClockMode::FreeRunning, 60.0, &small_defaults());
    let reader = CircbufReader::new(&rig.hw, 0).unwrap();
    let store = Arc::new(PortStore::new(reader.clone()));
    let deadline = Instant::now() + common::patience(Duration::from_secs(20));
    let (mut delivered, mut aborted, mut skipped) = (0u32, 0u32, 0u32);
    let mut last_frame: Option<u32> = None;
    while delivered < 12 && Instant::now() < deadline {
        let Ok(p) = reader.pointers() else { continue };
        let mut recent = Vec::new();
        reader.walk_back(p.write_pointer, 64, &mut recent);
        // Alternately the oldest frame still in the ring (the one most at risk) and the newest.
        let pick = if (delivered + aborted) % 2 == 0 {
            recent.last()
        } else {
            recent.first()
        };
        let Some(info) = pick.copied() else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        if let Some(l) = last_frame {
            skipped += info.frame().saturating_sub(l + 1);
        }
        last_frame = Some(info.frame());
        if reader.validate(&info).is_err() {
            aborted += 1;
            continue;
        }
        // Slow copy, paced by the writer rather than the wall clock (so it is as slow under
        // emulation as natively): one piece per frame the compressor completes, in pieces
        // that spread the copy over about half the frames the ring holds. The reader moves
        // 2 × frame / lap bytes per frame while the writer moves a whole frame, so the oldest
        // frames are overtaken mid-copy and the newest usually are not.
        let ring_frames = recent.len().max(2);
        let piece = info.length().div_ceil(ring_frames / 2).max(1);
        let mut data = vec![0u8; info.length()];
        let mut at = 0;
        while at < data.len() {
            let n = (data.len() - at).min(piece);
            reader
                .copy_data_range(&info, at, &mut data[at..at + n])
                .unwrap();
            at += n;
            wait_for_next_frame(&reader, deadline);
        }
        if reader.validate(&info).is_err() {
            aborted += 1;
            continue;
        }
        data.extend_from_slice(&jpeg::EOI);
        let snap = store
            .snapshot_from_ring(&info, &NoMeta)
            .map(|s| s.tables.clone())
            .unwrap_or_else(|_| {
                store.tables(camd::circbuf::jpeg::HeaderKey {
                    color: ColorMode::Jpeg,
                    quality: info.header.quality,
                    width: info.header.width,
                    height: info.header.height,
                })
            });
        let mut file = jpeg::SOI.to_vec();
        file.extend_from_slice(&snap);
        file.extend_from_slice(&data);
        let q = check_against_source(&rig.sim, info.frame(), &file);
        assert!(
            q >= 35.0,
            "delivered frame {} mismatches: {q:.1} dB",
            info.frame()
        );
        delivered += 1;
    }
    eprintln!("slow reader: delivered {delivered}, aborted {aborted}, skipped {skipped}");
    assert!(delivered >= 3, "delivered {delivered} (aborted {aborted})");
    assert!(aborted >= 1, "the writer never overtook the slow reader");
}

/// Returns once the compressor has completed another frame (or at `deadline`).
fn wait_for_next_frame(reader: &CircbufReader, deadline: Instant) {
    let frames = |r: &CircbufReader| r.pointers().map(|p| p.frames).ok();
    let start = frames(reader);
    while frames(reader) == start && Instant::now() < deadline {
        std::thread::sleep(Duration::from_micros(500));
    }
}

/// Hands each frame the image thread publishes to the test.
struct Published(std::sync::Mutex<std::sync::mpsc::Sender<u32>>);

impl FrameListener for Published {
    fn frame_ready(&self, _port: usize, snapshot: &Arc<FrameSnapshot>) {
        let _ = self
            .0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .send(snapshot.frame());
    }
}

#[test]
fn image_thread_wakes_on_the_compressor_done_interrupt() {
    let rig = start(1 << 20, ClockMode::Stepped, 30.0, &small_defaults());
    let (tx, rx) = std::sync::mpsc::channel();
    let thread = ImageThread::start(
        &rig.hw,
        1,
        Arc::new(MetaSlot::new(Arc::new(NoMeta))),
        Arc::new(Published(std::sync::Mutex::new(tx))),
    )
    .expect("image thread");
    let mut published = Vec::new();
    while published.len() < 5 {
        rig.sync();
        rig.sim.run_until_compressed(0, 1, 5);
        published.push(
            rx.recv_timeout(common::patience(Duration::from_secs(10)))
                .expect("a published frame"),
        );
    }
    // Each frame came with its interrupt (the thread's poll timeout finds frames too, but
    // counts no interrupt): the driver enabled the compressor-done interrupt. A poll timeout
    // that ends just as an interrupt is raised publishes that frame first, and its interrupt
    // is seen on the next wait — or, if the next frame's interrupt comes before that wait, both
    // are seen at once as one interrupt and one missed (the line's counter went up by two; seen
    // under load). So the count of interrupts raised is interrupts + missed, and it may trail
    // by one for a moment.
    let raised = || {
        let stats = &thread.stats;
        stats.interrupts.load(std::sync::atomic::Ordering::Relaxed)
            + stats
                .missed_interrupts
                .load(std::sync::atomic::Ordering::Relaxed)
    };
    let deadline = std::time::Instant::now() + common::patience(Duration::from_secs(10));
    while raised() < 5 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    let raised = raised();
    assert!(raised >= 5, "{raised} interrupts for {published:?}");
    thread.stop();
}
