//! The loops in the daemon: one thread per port (`camd-ae-P`) that follows the port's newest
//! frames as the image path publishes them (each with its histograms), reads what that frame
//! was taken with from the past ring, runs the [`Controller`] step and posts the correction to
//! the frame thread as an ordinary transaction — the same request a script's `set` makes,
//! marked as the loop's. Nothing waits for these threads: a frame they are too slow for is
//! simply not measured.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

use super::controller::{Controller, Correction, FrameSettings};
use crate::camera::Camera;
use crate::camera::requests::SetError;
use crate::frameno::FrameNo;
use crate::framepars::{Applied, TxnError};
use crate::images::ImageService;

/// How long a loop thread waits for a new frame before it looks at the stop flag again.
const IDLE_LOOK: Duration = Duration::from_millis(250);

/// One port's loop, as status pages and metrics read it (atomics: readers never hold the loop
/// up).
#[derive(Debug, Default)]
pub struct LoopStatus {
    /// Frames measured with AE or WB on.
    pub measured: AtomicU64,
    /// Corrections that went into the ring (or the pending queue).
    pub corrections: AtomicU64,
    /// Corrections the frame thread refused (the loop turned off for their frame, a script's
    /// write, a full queue); they are not retried — the next frame is measured afresh.
    pub refused: AtomicU64,
    /// Corrections moved to a later frame because the port advanced while they were posted.
    pub retargeted: AtomicU64,
    /// The last measured frame, its metered level (×1000) and error (×10⁶).
    pub frame: AtomicU32,
    pub level_milli: AtomicI64,
    pub error_micro: AtomicI64,
    /// The last correction's frame, exposure (µs) and green gain (16.16).
    pub aimed_frame: AtomicU32,
    pub exposure_us: AtomicU32,
    pub gain: AtomicU32,
}

/// A JSON view of [`LoopStatus`].
#[derive(Debug, Clone, Serialize)]
pub struct LoopReport {
    pub port: usize,
    pub measured: u64,
    pub corrections: u64,
    pub refused: u64,
    pub retargeted: u64,
    pub frame: u32,
    pub level: f64,
    pub error: f64,
    pub aimed_frame: u32,
    pub exposure_us: u32,
    pub gain: f64,
}

impl LoopStatus {
    pub fn report(&self, port: usize) -> LoopReport {
        LoopReport {
            port,
            measured: self.measured.load(Relaxed),
            corrections: self.corrections.load(Relaxed),
            refused: self.refused.load(Relaxed),
            retargeted: self.retargeted.load(Relaxed),
            frame: self.frame.load(Relaxed),
            level: self.level_milli.load(Relaxed) as f64 / 1000.0,
            error: self.error_micro.load(Relaxed) as f64 / 1e6,
            aimed_frame: self.aimed_frame.load(Relaxed),
            exposure_us: self.exposure_us.load(Relaxed),
            gain: self.gain.load(Relaxed) as f64 / crate::framepars::params::GAIN_ONE as f64,
        }
    }
}

/// The running loops of every port.
pub struct Loops {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    pub status: Arc<Vec<LoopStatus>>,
}

impl Loops {
    pub fn start(camera: Camera, images: Arc<ImageService>) -> std::io::Result<Loops> {
        let stop = Arc::new(AtomicBool::new(false));
        let status: Arc<Vec<LoopStatus>> =
            Arc::new((0..camera.ports()).map(|_| LoopStatus::default()).collect());
        let mut threads = Vec::new();
        for port in 0..camera.ports() {
            let (camera, images, stop, status) =
                (camera.clone(), images.clone(), stop.clone(), status.clone());
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_time()
                .build()?;
            let thread = std::thread::Builder::new()
                .name(format!("camd-ae-{port}"))
                .spawn(move || {
                    let mut port_loop = PortLoop {
                        port,
                        camera,
                        images,
                        status,
                        controller: Controller::default(),
                    };
                    port_loop.run(&runtime, &stop);
                })?;
            threads.push(thread);
        }
        Ok(Loops {
            stop,
            threads,
            status,
        })
    }

    pub fn stop(self) {
        self.stop.store(true, Relaxed);
        for thread in self.threads {
            let _ = thread.join();
        }
    }
}

struct PortLoop {
    port: usize,
    camera: Camera,
    images: Arc<ImageService>,
    status: Arc<Vec<LoopStatus>>,
    controller: Controller,
}

impl PortLoop {
    fn run(&mut self, runtime: &tokio::runtime::Runtime, stop: &AtomicBool) {
        let Some(mut newest) = self.images.hub.subscribe(self.port) else {
            return;
        };
        let mut last: Option<FrameNo> = None;
        while !stop.load(Relaxed) {
            let changed =
                runtime.block_on(async { tokio::time::timeout(IDLE_LOOK, newest.changed()).await });
            match changed {
                Ok(Ok(())) => {}
                // The image path is gone: camd is stopping.
                Ok(Err(_)) => return,
                Err(_) => continue,
            }
            let Some(snapshot) = newest.borrow_and_update().clone() else {
                continue;
            };
            let frame = FrameNo(snapshot.frame());
            if last.is_some_and(|l| !l.is_before(frame)) {
                continue;
            }
            last = Some(frame);
            if let Some(histogram) = &snapshot.histogram {
                self.measure(frame, histogram);
            }
        }
    }

    fn measure(&mut self, frame: FrameNo, histogram: &crate::circbuf::histogram::Histogram) {
        let Some(view) = self.camera.port(self.port) else {
            return;
        };
        let Some(settings) = view
            .past
            .get(frame)
            .ok()
            .and_then(|past| FrameSettings::from_past(&past))
        else {
            return;
        };
        let this = view.clock.now().frame;
        let step = self.controller.step(frame, histogram, &settings, this);
        let status = &self.status[self.port];
        if settings.ae_on || settings.wb_on {
            status.measured.fetch_add(1, Relaxed);
            status.frame.store(frame.get(), Relaxed);
        }
        if let Some(obs) = step.observation {
            status
                .level_milli
                .store((obs.level * 1000.0) as i64, Relaxed);
            status.error_micro.store((obs.error * 1e6) as i64, Relaxed);
        }
        if let Some(correction) = step.correction {
            self.post(correction);
        }
    }

    /// Posts a correction; if the port moved on meanwhile, once more at the earliest frame
    /// still possible.
    fn post(&mut self, mut correction: Correction) {
        let status = &self.status[self.port];
        for attempt in 0..2 {
            let writes = correction.writes();
            let result = self
                .camera
                .set_blocking(self.port, correction.target(), &writes);
            match result {
                Ok(Ok(Applied::InRing { frame } | Applied::Queued { frame })) => {
                    correction.frame = frame;
                    status.corrections.fetch_add(1, Relaxed);
                    status.aimed_frame.store(frame.get(), Relaxed);
                    if let Some(e) = correction.exposure_us {
                        status.exposure_us.store(e, Relaxed);
                    }
                    status.gain.store(correction.gains[1], Relaxed);
                    self.controller.landed(correction);
                    return;
                }
                Ok(Err(SetError::Txn {
                    error: TxnError::TooLate { earliest, .. },
                    ..
                })) if attempt == 0 => {
                    status.retargeted.fetch_add(1, Relaxed);
                    correction.frame = earliest;
                }
                Ok(Err(error)) => {
                    tracing::debug!(port = self.port, %error, "correction refused");
                    status.refused.fetch_add(1, Relaxed);
                    return;
                }
                Err(error) => {
                    tracing::debug!(port = self.port, %error, "frame thread busy");
                    status.refused.fetch_add(1, Relaxed);
                    return;
                }
            }
        }
        status.refused.fetch_add(1, Relaxed);
    }
}
