//! The assembled camera: hardware (real or simulated), the per-port drivers, the frame thread
//! that owns them, and the [`Camera`] handle everyone else uses.
//!
//! - [`frame_thread`]: the real-time frame thread (sole owner of the parameter rings and the
//!   sequencer programming) and the event thread beside it;
//! - [`requests`]: posting transactions and reads to the frame thread, and their answers;
//! - [`status`]: what the frame thread publishes through atomics.
//!
//! Servers never touch the rings: they post [`Request`]s through [`Camera::post`], read the
//! past ring and the frame clocks (lock-free for the frame thread), and read [`CameraStatus`].

pub mod frame_thread;
pub mod requests;
pub mod status;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::frameno::FrameNo;
use crate::framepars::params::{ParamId, g, p};
use crate::framepars::past::PastReader;
use crate::framepars::sensor::{Mt9p006, Sensor};
use crate::framepars::waiters::{FrameClock, FrameTick};
use crate::framepars::{Applied, ParamWrite, PortParams, TargetFrame, TxnError};
use crate::hw::{BackendKind, BusError, Hardware, IrqError, IrqKind};
use crate::sequencer::{PortSequencers, SeqError};
use frame_thread::{EventChores, FrameLoop, PortRuntime};
pub use requests::{
    CameraBusy, FrameAt, GetFailure, GetQuery, GotFrame, Inspect, Notify, PortInspection,
    PortWrites, ReplyPump, Request, SetError, SetTxn, Ticket,
};
pub use status::{
    CameraStatus, PortReport, PortStatus, StatusReport, WorkSnapshot, WorkSummary, WorkTimes,
};

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("sequencer of port {port}: {source}")]
    Sequencer { port: usize, source: SeqError },
    #[error("interrupts: {0}")]
    Irq(#[from] IrqError),
    #[error("register bus: {0}")]
    Bus(#[from] BusError),
    #[error("cannot start the frame thread: {0}")]
    Spawn(std::io::Error),
    #[error("start-up parameters of port {port}: {source}")]
    Params { port: usize, source: TxnError },
}

/// What the frame thread does to itself: called on the thread as it starts (real-time
/// policy), and before each wait (an injected stall in the simulator).
pub trait FrameThreadHooks: Send {
    fn enter(&mut self) {}
    /// True while an injected fault holds the thread: it has just slept and must skip its
    /// work, heartbeat included.
    fn stalled(&mut self) -> bool {
        false
    }
}

/// No hooks: normal scheduling, no faults.
pub struct NoHooks;
impl FrameThreadHooks for NoHooks {}

/// What the camera starts with.
#[derive(Debug, Clone)]
pub struct CameraSetup {
    pub ports: usize,
    pub fps: f64,
    /// Parameter values every port starts with (on top of the table's defaults and `fps`).
    pub initial: Vec<(ParamId, u32)>,
}

/// The simulator's start-up window: the full field at 1/4 decimation (640×480 output), so four
/// ports at 30 fps run comfortably on two cores.
pub const SIM_INITIAL: [(ParamId, u32); 6] = [
    (p::WOI_LEFT, 16),
    (p::WOI_TOP, 8),
    (p::WOI_WIDTH, 2560),
    (p::WOI_HEIGHT, 1920),
    (p::DCM_HOR, 4),
    (p::DCM_VERT, 4),
];

impl CameraSetup {
    /// The defaults for a backend: the small window on the simulator, the table's full-sensor
    /// defaults on the camera.
    pub fn for_backend(kind: BackendKind, ports: usize, fps: f64) -> Self {
        CameraSetup {
            ports,
            fps,
            initial: match kind {
                BackendKind::Sim => SIM_INITIAL.to_vec(),
                BackendKind::Hw => Vec::new(),
            },
        }
    }

    /// Every port's start-up writes: the initial values, the frame rate and the look-ahead.
    pub fn writes(&self) -> Vec<ParamWrite> {
        let mut writes: Vec<ParamWrite> = self
            .initial
            .iter()
            .map(|&(id, value)| ParamWrite::new(id, value))
            .collect();
        writes.push(ParamWrite::new(p::FP1000SLIM, fp1000s_for_fps(self.fps)));
        writes.push(ParamWrite::new(g::MAXAHEAD, lookahead_for_fps(self.fps)));
        writes
    }
}

/// Frames of margin before the last possible moment at which onchange functions are
/// programmed: at least 2 frames and at least 2 ms (so a frame thread delayed by the scheduler
/// for a couple of milliseconds does not make fast frame rates late), at most 8.
pub fn lookahead_for_fps(fps: f64) -> u32 {
    ((0.002 * fps).ceil() as u32).clamp(2, 8)
}

/// FP1000SLIM (frames per second × 1000) for a frame rate.
pub fn fp1000s_for_fps(fps: f64) -> u32 {
    (fps * 1000.0).round().clamp(1.0, u32::MAX as f64) as u32
}

/// Sets up one port: sequencers initialised, the sensor's I²C entry, the parameter ring with
/// the start-up values, and everything programmed. The caller owns the result (the frame
/// thread in the daemon; a test driving a stepped simulator otherwise).
pub fn start_port(
    hardware: &Hardware,
    port: usize,
    initial: &[ParamWrite],
) -> Result<PortParams, CameraError> {
    let sequencer = |source| CameraError::Sequencer { port, source };
    let mut seq = PortSequencers::new(hardware.regs.clone(), port);
    let this = seq.init().map_err(sequencer)?;
    seq.set_i2c_entry(0, Mt9p006.i2c_entry())
        .map_err(sequencer)?;
    let mut params = PortParams::new(seq, this);
    params
        .set_initial(initial)
        .map_err(|source| CameraError::Params { port, source })?;
    params.program_all();
    Ok(params)
}

/// What other threads may read of one port while the frame thread owns it.
pub struct PortView {
    /// The current frame, and waits for later ones.
    pub clock: Arc<FrameClock>,
    /// What was in effect for each of the last 2048 frames.
    pub past: PastReader,
}

struct Shared {
    status: Arc<CameraStatus>,
    ports: Vec<PortView>,
    requests: Arc<requests::RequestQueue>,
}

/// The camera as the servers see it: cheap to clone, shareable between threads.
#[derive(Clone)]
pub struct Camera {
    shared: Arc<Shared>,
}

/// A request that did not get its answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CallError {
    #[error(transparent)]
    Busy(#[from] CameraBusy),
    #[error("the frame thread did not answer within {0:?}")]
    Timeout(Duration),
}

impl Camera {
    pub fn status(&self) -> &Arc<CameraStatus> {
        &self.shared.status
    }

    pub fn ports(&self) -> usize {
        self.shared.ports.len()
    }

    pub fn port(&self, port: usize) -> Option<&PortView> {
        self.shared.ports.get(port)
    }

    /// Posts a request to the frame thread; the ticket gives the answer.
    pub fn post(&self, request: Request, notify: Notify) -> Result<Ticket, CameraBusy> {
        self.shared.requests.post(request, notify)
    }

    /// Posts a request and blocks this thread until the answer comes (or `timeout`).
    pub fn call_blocking(&self, request: Request, timeout: Duration) -> Result<Request, CallError> {
        let ticket = self.post(request, Notify::Thread(std::thread::current()))?;
        ticket
            .wait_blocking(timeout)
            .map_err(|_| CallError::Timeout(timeout))
    }

    /// A one-port transaction, blocking (for tools, tests and benchmarks).
    pub fn set_blocking(
        &self,
        port: usize,
        target: TargetFrame,
        writes: &[ParamWrite],
    ) -> Result<Result<Applied, SetError>, CallError> {
        let txn = SetTxn {
            target,
            ports: vec![PortWrites {
                port,
                writes: writes.to_vec(),
                applied: None,
            }],
            result: Ok(()),
        };
        match self.call_blocking(Request::Set(txn), BLOCKING_TIMEOUT)? {
            Request::Set(txn) => Ok(txn.result.map(|()| {
                txn.ports[0]
                    .applied
                    .unwrap_or(Applied::InRing { frame: FrameNo(0) })
            })),
            _ => unreachable!("the frame thread answers a request with the same kind"),
        }
    }

    /// A port's counters, blocking.
    pub fn inspect_blocking(&self, port: usize) -> Result<Option<PortInspection>, CallError> {
        let request = Request::Inspect(Inspect { port, result: None });
        match self.call_blocking(request, BLOCKING_TIMEOUT)? {
            Request::Inspect(inspect) => Ok(inspect.result),
            _ => unreachable!("the frame thread answers a request with the same kind"),
        }
    }
}

/// How long the blocking helpers wait for the frame thread.
const BLOCKING_TIMEOUT: Duration = Duration::from_secs(10);

/// The running frame thread and event thread.
pub struct FrameThread {
    stop: Arc<AtomicBool>,
    frame: Option<JoinHandle<Result<(), CameraError>>>,
    events: Option<JoinHandle<()>>,
    doorbell: Arc<dyn crate::hw::irq::Doorbell>,
}

impl FrameThread {
    /// Initialises the sequencers and frame parameters of `ports` ports (start-up values for
    /// the backend), programs them and starts the frame thread.
    pub fn start(
        hardware: Hardware,
        ports: usize,
        fps: f64,
    ) -> Result<(Self, Camera), CameraError> {
        let setup = CameraSetup::for_backend(hardware.kind, ports, fps);
        Self::start_with(hardware, &setup, Box::new(NoHooks))
    }

    /// [`start`](Self::start) with explicit start-up values and the frame thread's hooks
    /// (its real-time policy; a simulator fault).
    pub fn start_with(
        hardware: Hardware,
        camera: &CameraSetup,
        hooks: Box<dyn FrameThreadHooks>,
    ) -> Result<(Self, Camera), CameraError> {
        let ports = camera.ports;
        let initial = camera.writes();
        let (deferred, retired) = frame_thread::handoff_queues();
        let mut runtimes = Vec::with_capacity(ports);
        for port in 0..ports {
            let mut params = start_port(&hardware, port, &initial)?;
            params.retire_into(retired.clone());
            let clock = Arc::new(FrameClock::new());
            clock.advance(
                FrameTick {
                    frame: params.this_frame(),
                    timestamp_us: 0,
                },
                params.daemon_en(),
            );
            runtimes.push(PortRuntime {
                params,
                fps: status::FpsMeter::new(),
                clock,
            });
        }
        let kinds: Vec<IrqKind> = (0..ports).map(IrqKind::FrameSync).collect();
        let irq = hardware.interrupts.open(&kinds)?;
        let doorbell = irq.doorbell();
        let requests = Arc::new(requests::RequestQueue::new(doorbell.clone()));
        let status = Arc::new(CameraStatus {
            backend: hardware.kind,
            configured_fps: camera.fps,
            started: Instant::now(),
            ports: (0..ports).map(|_| PortStatus::default()).collect(),
            heartbeat: AtomicU64::new(0),
            work: WorkTimes::default(),
            sync_delay: WorkTimes::default(),
        });
        let views = runtimes
            .iter()
            .map(|r| PortView {
                clock: r.clock.clone(),
                past: r.params.past_reader(),
            })
            .collect();
        let stop = Arc::new(AtomicBool::new(false));
        let chores = EventChores {
            clocks: runtimes.iter().map(|r| r.clock.clone()).collect(),
            deferred: deferred.clone(),
            retired,
            stop: stop.clone(),
        };
        let events = frame_thread::spawn("camera-events", move || chores.run())?;
        let mut frame_loop = FrameLoop {
            ports: runtimes,
            status: status.clone(),
            requests: requests.clone(),
            deferred,
            events: events.thread().clone(),
        };
        let stop_flag = stop.clone();
        let frame = frame_thread::spawn("frame", move || frame_loop.run(irq, hooks, &stop_flag));
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                stop.store(true, Ordering::Release);
                events.thread().unpark();
                let _ = events.join();
                return Err(e);
            }
        };
        let camera = Camera {
            shared: Arc::new(Shared {
                status,
                ports: views,
                requests,
            }),
        };
        Ok((
            FrameThread {
                stop,
                frame: Some(frame),
                events: Some(events),
                doorbell,
            },
            camera,
        ))
    }

    /// Whether the frame thread is still running (false after an error ended it).
    pub fn is_running(&self) -> bool {
        self.frame.as_ref().is_some_and(|h| !h.is_finished())
    }

    /// Stops both threads and returns how the frame thread ended. Whoever still waits for a
    /// frame gets the last one rather than waiting forever.
    pub fn stop(mut self) -> Result<(), CameraError> {
        self.shut_down()
    }

    fn shut_down(&mut self) -> Result<(), CameraError> {
        self.stop.store(true, Ordering::Release);
        self.doorbell.ring();
        let result = match self.frame.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(CameraError::Spawn(std::io::Error::other(
                "frame thread panicked",
            ))),
            None => Ok(()),
        };
        if let Some(events) = self.events.take() {
            events.thread().unpark();
            let _ = events.join();
        }
        result
    }
}

impl Drop for FrameThread {
    fn drop(&mut self) {
        let _ = self.shut_down();
    }
}

/// The image path's metadata from the frame parameters: what was in effect for a frame, from
/// the past ring (lock-free: the image thread never holds up the frame thread).
pub struct FrameParamsMeta(pub Camera);

impl crate::circbuf::meta::FrameMetaProvider for FrameParamsMeta {
    fn frame_settings(
        &self,
        port: usize,
        frame: u32,
    ) -> Option<crate::circbuf::meta::FrameSettings> {
        let past = self.0.port(port)?.past.get(FrameNo(frame)).ok()?;
        let v = |id| past.get(id).unwrap_or(0);
        let gain = |id| v(id) as f64 / crate::framepars::params::GAIN_ONE as f64;
        Some(crate::circbuf::meta::FrameSettings {
            exposure_us: v(p::ACTUAL_EXPOS) as f64,
            gains: [
                gain(p::GAINR),
                gain(p::GAING),
                gain(p::GAINGB),
                gain(p::GAINB),
            ],
            window: crate::circbuf::meta::WindowSettings {
                left: v(p::WOI_LEFT),
                top: v(p::WOI_TOP),
                width: v(p::WOI_WIDTH),
                height: v(p::WOI_HEIGHT),
                decimation_x: v(p::DCM_HOR),
                decimation_y: v(p::DCM_VERT),
            },
        })
    }

    fn frame_format(&self, port: usize, frame: u32) -> Option<crate::circbuf::meta::FrameFormat> {
        let past = self.0.port(port)?.past.get(FrameNo(frame)).ok()?;
        let v = |id| past.get(id).unwrap_or(0);
        let color = match v(p::COLOR) {
            crate::framepars::params::COLOR_JPEG => crate::hw::cmprs::ColorMode::Jpeg,
            crate::framepars::params::COLOR_MONO => crate::hw::cmprs::ColorMode::Mono,
            crate::framepars::params::COLOR_JP4 => crate::hw::cmprs::ColorMode::Jp4,
            _ => return None,
        };
        Some(crate::circbuf::meta::FrameFormat {
            width: u16::try_from(v(p::ACTUAL_WIDTH)).ok()?,
            height: u16::try_from(v(p::ACTUAL_HEIGHT)).ok()?,
            quality: u8::try_from(v(p::QUALITY)).ok()?,
            color,
            timestamp_us: past.timestamp_us,
        })
    }
}
