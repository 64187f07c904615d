//! The daemon assembled: [`App::new`] starts the subsystems in order, [`App::run`] serves
//! until a stop signal (or the frame thread ends), [`App::shutdown`] stops them in the reverse
//! order, logging each step.
//!
//! Start-up order: the backend (simulator or hardware), the async runtime, the frame thread
//! (and its camera handle), the image thread, live tile processing, the listeners (HTTP,
//! imgsrv, control, RTSP, Zenoh), the service manager's READY and watchdog. Shutdown: stop
//! accepting and close connections (HTTP, RTSP, Zenoh, then control), stop the image thread and tile processing, tell the
//! service manager, stop the frame thread last (the servers may wait on it until then).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use thiserror::Error;
use tokio::runtime::Runtime;
use tokio::signal::unix::{Signal, SignalKind, signal};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use crate::api::CameraLink;
use crate::camera::{Camera, CameraError, CameraSetup, FrameParamsMeta, FrameThread};
use crate::circbuf::store::MetaSlot;
use crate::config::Settings;
use crate::control::{ControlError, ControlServer};
use crate::hw::{self, BackendKind, Hardware, HwError};
use crate::service::{FrameThreadSetup, ServiceManager};
use crate::sim::{ClockMode, InspectionLimits, SimConfig, Simulator};
use crate::tileproc::live::{LiveError, LiveProcessor};

/// Why the daemon could not start or did not stop cleanly; each is one line for the user.
#[derive(Debug, Error)]
pub enum AppError {
    #[error("cannot start the simulation: {0}")]
    Simulation(std::io::Error),
    #[error("{0}")]
    Scene(crate::sim::imaging::SceneFileError),
    #[error("{0}")]
    Hardware(HwError),
    #[error("{0}")]
    Fault(crate::service::fault::UnknownFault),
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
    #[error("socket activation: {0}")]
    Activation(String),
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("{0}")]
    Camera(CameraError),
    #[error("cannot start the camera link: {0}")]
    Link(std::io::Error),
    #[error("image thread: {0}")]
    Images(crate::hw::IrqError),
    #[error("auto-exposure threads: {0}")]
    Loops(std::io::Error),
    #[error("metrics: {0}")]
    Metrics(prometheus::Error),
    #[error("{0}")]
    TileProcessor(LiveError),
    #[error("cannot open imgsrv listeners from port {base}: {source}")]
    Imgsrv { base: u16, source: std::io::Error },
    #[error("{0}")]
    Control(ControlError),
    #[error("{0}")]
    Rtsp(crate::rtsp::RtspError),
    #[error("{0}")]
    Zenoh(crate::zenoh_bus::ZenohError),
    #[error("HTTP server: {0}")]
    Http(std::io::Error),
    #[error("frame thread: {0}")]
    FrameThread(CameraError),
    #[error("frame thread stopped responding")]
    FrameThreadStalled,
}

/// Why the daemon is stopping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitCause {
    Sigterm,
    Sigint,
    /// The signal handlers could not be installed: nothing can stop the daemon in order.
    NoSignalHandlers,
    /// The frame thread's heartbeat stopped (it ended on an error, or hangs).
    FrameThreadEnded,
    /// The HTTP server ended by itself (it could not start its connection threads).
    HttpEnded,
}

impl ExitCause {
    pub fn as_str(self) -> &'static str {
        match self {
            ExitCause::Sigterm => "SIGTERM",
            ExitCause::Sigint => "SIGINT",
            ExitCause::NoSignalHandlers => "signal handlers unavailable",
            ExitCause::FrameThreadEnded => "frame thread ended",
            ExitCause::HttpEnded => "HTTP server ended",
        }
    }
}

/// Frames of captured sensor settings the daemon's simulator keeps per port (for
/// `/api/v1/sim/captured`): about a minute at the default rate.
const SIM_CAPTURED_FRAMES: usize = 2048;

/// How often the heartbeat watcher looks; the frame thread beats at least every 50 ms.
const HEARTBEAT_CHECK: Duration = Duration::from_millis(500);

/// The running daemon.
pub struct App {
    runtime: Runtime,
    /// Kept alive for everything that uses its hardware (dropped last).
    _simulator: Option<Arc<Simulator>>,
    frame_thread: FrameThread,
    camera: Camera,
    images: crate::images::ImagePathHandle,
    live: Arc<LiveProcessor>,
    control: ControlServer,
    rtsp: Option<crate::rtsp::RtspServer>,
    zenoh: Option<Arc<crate::zenoh_bus::ZenohBus>>,
    recorder: Option<Arc<crate::record::Recorder>>,
    loops: crate::autoexp::Loops,
    http: Option<JoinHandle<std::io::Result<()>>>,
    /// What the HTTP task returned, if it ended before the shutdown.
    served: Option<Result<std::io::Result<()>, tokio::task::JoinError>>,
    stop_http: oneshot::Sender<()>,
    signals: Option<(Signal, Signal)>,
    service: ServiceManager,
    watchdog: Option<JoinHandle<()>>,
    local: SocketAddr,
}

/// The backend's hardware, and the simulator behind it if it is one.
fn open_backend(settings: &Settings) -> Result<(Hardware, Option<Arc<Simulator>>), AppError> {
    match settings.backend {
        BackendKind::Sim => {
            let simulator = Arc::new(
                Simulator::new(SimConfig {
                    ports: settings.ports,
                    clock: ClockMode::FreeRunning,
                    initial_period_ns: (1e9 / settings.fps) as u64,
                    circbuf_bytes: settings.sim_circbuf_bytes,
                })
                .map_err(AppError::Simulation)?,
            );
            if let Some(scene) = &settings.sim_scene {
                let sensor = (hw::mt9p006::ACTIVE_WIDTH, hw::mt9p006::ACTIVE_HEIGHT);
                let files = crate::sim::imaging::ImageFiles::load(scene, settings.ports, sensor)
                    .map_err(AppError::Scene)?;
                simulator.set_radiance_source(Arc::new(files));
            } else if settings.sim_world != crate::sim::scene::World::Default {
                simulator.set_radiance_source(Arc::new(crate::sim::imaging::SyntheticScene::quad(
                    settings.sim_world,
                )));
            }
            simulator.configure_tile_processor(settings.sim_tileproc);
            // The daemon inspects only recent captured settings (`/api/v1/sim/captured`):
            // keep no register log and a minute of frames, so memory stays flat.
            simulator.set_inspection_limits(InspectionLimits {
                register_writes: 0,
                i2c_transactions: 0,
                captured_frames: SIM_CAPTURED_FRAMES,
            });
            Ok((simulator.hardware(), Some(simulator)))
        }
        BackendKind::Hw => Ok((hw::open(&settings.hw).map_err(AppError::Hardware)?, None)),
    }
}

/// Descriptors camd may hold at its limits: every connection's socket (the main listener's and
/// four imgsrv listeners'), every live frame buffer's file, and a margin for listeners,
/// devices and the runtime.
pub const DESCRIPTORS_NEEDED: usize = crate::http::MAX_CONNECTIONS
    + crate::http::imgsrv::MAX_CONNECTIONS * 4
    + crate::circbuf::sendable::MAX_FILES
    + 256;

impl App {
    /// Starts everything, in order; the first failure stops what was started and is the
    /// error.
    pub fn new(settings: Settings) -> Result<App, AppError> {
        crate::service::bound_heap();
        let (hardware, simulator) = open_backend(&settings)?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(AppError::Runtime)?;
        let service = ServiceManager::from_env();
        let fault =
            crate::service::fault::for_backend(settings.backend).map_err(AppError::Fault)?;
        crate::service::lock_memory_if_requested(&settings.realtime);
        crate::service::raise_descriptor_limit(DESCRIPTORS_NEEDED);
        let _entered = runtime.enter();
        let listener = runtime.block_on(http_listener(settings.http))?;
        let local = listener.local_addr().map_err(AppError::Http)?;

        let mut setup = CameraSetup::for_backend(settings.backend, settings.ports, settings.fps);
        setup.initial.extend_from_slice(&settings.initial_params);
        let hooks =
            FrameThreadSetup::for_backend(settings.backend, settings.realtime.frame_thread, fault)
                .into_hooks();
        let (frame_thread, camera) =
            FrameThread::start_with(hardware.clone(), &setup, hooks).map_err(AppError::Camera)?;
        tracing::info!(ports = settings.ports, "frame thread started");
        let link = CameraLink::start(camera.clone()).map_err(AppError::Link)?;
        // Frame metadata (exposure, gains, window) comes from the frame parameters' past ring.
        let meta = Arc::new(MetaSlot::new(Arc::new(FrameParamsMeta(camera.clone()))));
        let images = crate::images::ImageService::start(
            &hardware,
            settings.ports,
            meta,
            Duration::from_secs_f64(1.0 / settings.fps),
        )
        .map_err(AppError::Images)?;
        // Off until a frame's AE_ON or WB_ON says otherwise; they only read until then.
        let loops = crate::autoexp::Loops::start(camera.clone(), images.service.clone())
            .map_err(AppError::Loops)?;
        let live = LiveProcessor::start(
            &hardware,
            settings.ports,
            crate::tileproc::geometry::Rig::default_quad(),
            settings.tileproc.clone(),
        )
        .map_err(AppError::TileProcessor)?;
        let dsi = crate::http::dsi::DsiService::new(live.clone(), simulator.clone());

        let mut endpoints = Vec::new();
        if let Some(base) = settings.imgsrv_base {
            let listeners = runtime
                .block_on(crate::http::imgsrv::bind(local.ip(), base, settings.ports))
                .map_err(|source| AppError::Imgsrv { base, source })?;
            for (port, listener) in listeners {
                endpoints.push(crate::http::imgsrv::endpoint(
                    listener,
                    port,
                    images.service.clone(),
                ));
            }
            tracing::info!(base, ports = settings.ports, "imgsrv listeners open");
        }
        let recorder = settings.record.clone().map(|record_settings| {
            crate::record::Recorder::new(
                record_settings,
                images.service.clone(),
                runtime.handle().clone(),
            )
        });
        let record_control = recorder
            .clone()
            .map(|r| r as Arc<dyn crate::api::RecordControl>);
        // The control socket (and TCP, if configured) is up before camd reports itself ready.
        let control = runtime
            .block_on(ControlServer::start(
                &settings.control,
                &settings.control_server,
                link.clone(),
                Some(images.service.clone()),
                record_control.clone(),
            ))
            .map_err(AppError::Control)?;
        tracing::info!(socket = %control.socket_path().display(), tcp = ?control.tcp_addr(), "control server listening");
        let rtsp = match &settings.rtsp {
            Some(rtsp_settings) => {
                let listener = runtime
                    .block_on(crate::rtsp::bind(rtsp_settings.listen))
                    .map_err(AppError::Rtsp)?;
                let server = crate::rtsp::RtspServer::start(
                    listener,
                    rtsp_settings.clone(),
                    images.service.clone(),
                )
                .map_err(AppError::Http)?;
                tracing::info!(rtsp = %server.local_addr(), "RTSP server listening");
                Some(server)
            }
            None => None,
        };
        let rtsp_addr = rtsp.as_ref().map(crate::rtsp::RtspServer::local_addr);
        let zenoh = match &settings.zenoh {
            Some(zenoh_settings) => {
                let sources = crate::zenoh_bus::Sources {
                    images: images.service.clone(),
                    live: Some(live.clone()),
                    rig: crate::tileproc::geometry::Rig::default_quad(),
                    link: link.clone(),
                    token: settings.control_server.token.clone(),
                    record: record_control.clone(),
                };
                let bus = crate::zenoh_bus::ZenohBus::start(zenoh_settings.clone(), sources)
                    .map_err(AppError::Zenoh)?;
                Some(Arc::new(bus))
            }
            None => None,
        };
        let mut status_sections: Vec<(&'static str, Arc<dyn crate::api::StatusSource>)> =
            Vec::new();
        if let Some(bus) = &zenoh {
            status_sections.push(("zenoh", bus.clone()));
        }
        if let Some(recorder) = &recorder {
            status_sections.push(("record", recorder.clone()));
        }
        // Installed before camd reports itself ready: a stop request right after READY=1 (or
        // the "listening" log line) must shut down in order, not kill.
        let signals = stop_signals();

        let metrics = if settings.metrics {
            let sources = crate::http::metrics::MetricSources {
                camera: camera.status().clone(),
                images: Some(images.service.clone()),
                loops: Some(loops.status.clone()),
                live: Some(live.clone()),
                servers: std::iter::once(("control", control.counts()))
                    .chain(rtsp.as_ref().map(|r| ("rtsp", r.counts())))
                    .collect(),
            };
            Some(Arc::new(
                crate::http::metrics::Metrics::new(sources).map_err(AppError::Metrics)?,
            ))
        } else {
            None
        };
        let state = Arc::new(crate::http::HttpState {
            camera: link,
            images: Some(images.service.clone()),
            params_api: Some(Arc::new(crate::http::params::ParamsApi {
                token: settings.control_server.token.clone(),
                sim: simulator.clone(),
                record: record_control,
            })),
            dsi: Some(dsi),
            rtsp_port: rtsp_addr.map(|a| a.port()),
            status_sections,
            metrics,
        });
        endpoints.insert(0, crate::http::Endpoint::api(listener, state));
        let (stop_http, http_stopped) = oneshot::channel::<()>();
        let http = runtime.spawn(crate::http::serve(endpoints, async {
            let _ = http_stopped.await;
        }));
        tracing::info!(
            backend = settings.backend.as_str(),
            ports = settings.ports,
            fps = settings.fps,
            addr = %local,
            rtsp = rtsp_addr.map(|a| a.to_string()),
            "camd running; HTTP server listening"
        );
        service.ready(&format!(
            "{} backend, {} ports, HTTP on {local}",
            settings.backend.as_str(),
            settings.ports
        ));
        let watchdog = service.spawn_watchdog({
            let status = camera.status().clone();
            move || status.heartbeat.load(Ordering::Relaxed)
        });
        drop(_entered);
        Ok(App {
            runtime,
            _simulator: simulator,
            frame_thread,
            camera,
            images,
            live,
            control,
            rtsp,
            zenoh,
            recorder,
            loops,
            http: Some(http),
            served: None,
            stop_http,
            signals,
            service,
            watchdog,
            local,
        })
    }

    /// The HTTP address actually bound.
    pub fn http_addr(&self) -> SocketAddr {
        self.local
    }

    /// Serves until a stop signal or the end of the frame thread, then shuts down.
    pub fn run(mut self) -> Result<(), AppError> {
        let signals = self.signals.take();
        let status = self.camera.status().clone();
        let mut http = self.http.take();
        let (cause, served) = self.runtime.block_on(async {
            let frame_thread_ended = async {
                // The frame thread beats at least every 50 ms; a still heartbeat means it ended
                // on an error (or hangs).
                let mut last = status.heartbeat.load(Ordering::Relaxed);
                loop {
                    tokio::time::sleep(HEARTBEAT_CHECK).await;
                    let beat = status.heartbeat.load(Ordering::Relaxed);
                    if beat == last {
                        return;
                    }
                    last = beat;
                }
            };
            let (Some((mut term, mut int)), Some(task)) = (signals, http.as_mut()) else {
                return (ExitCause::NoSignalHandlers, None);
            };
            tokio::select! {
                _ = term.recv() => (ExitCause::Sigterm, None),
                _ = int.recv() => (ExitCause::Sigint, None),
                () = frame_thread_ended => (ExitCause::FrameThreadEnded, None),
                served = task => (ExitCause::HttpEnded, Some(served)),
            }
        });
        if served.is_none() {
            self.http = http;
        }
        self.served = served;
        self.shutdown(cause)
    }

    /// Stops everything in order (see the module documentation); the error, if any, says why
    /// the daemon did not end cleanly.
    pub fn shutdown(self, cause: ExitCause) -> Result<(), AppError> {
        let App {
            runtime,
            frame_thread,
            images,
            live,
            control,
            rtsp,
            zenoh,
            recorder,
            loops,
            http,
            served,
            stop_http,
            service,
            watchdog,
            ..
        } = self;
        tracing::info!(reason = cause.as_str(), "shutting down");
        let served = runtime.block_on(async {
            let _ = stop_http.send(());
            let served = match (served, http) {
                (Some(served), _) => served,
                (None, Some(http)) => http.await,
                (None, None) => Ok(Ok(())),
            };
            tracing::info!("HTTP server stopped");
            if let Some(rtsp) = rtsp {
                rtsp.stop().await;
                tracing::info!("RTSP server stopped");
            }
            if let Some(zenoh) = zenoh {
                zenoh.stop().await;
                tracing::info!("Zenoh session closed");
            }
            control.stop().await;
            tracing::info!("control server stopped");
            served
        });
        if let Some(recorder) = recorder {
            // Each file closed after the frame being written, before the image path stops.
            recorder.shutdown();
            tracing::info!("recordings closed");
        }
        loops.stop();
        images.stop();
        tracing::info!("image thread stopped");
        live.stop();
        tracing::info!("tile processing stopped");
        service.stopping();
        if let Some(watchdog) = watchdog {
            watchdog.abort();
        }
        let stopped = frame_thread.stop().map_err(AppError::FrameThread);
        tracing::info!("frame thread stopped");
        runtime.shutdown_timeout(Duration::from_millis(500));
        // The frame thread is stopped either way; a server that could not start is the error.
        match served {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(AppError::Http(e)),
            Err(e) => return Err(AppError::Http(std::io::Error::other(e))),
        }
        if cause == ExitCause::FrameThreadEnded {
            return Err(match stopped {
                Err(e) => e,
                Ok(()) => AppError::FrameThreadStalled,
            });
        }
        stopped
    }
}

/// Logging to stderr, as text or JSON lines, filtered as the settings say.
pub fn init_logging(settings: &Settings) {
    let filter = tracing_subscriber::EnvFilter::new(&settings.log_level);
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match settings.log_format {
        crate::config::LogFormat::Text => builder.init(),
        crate::config::LogFormat::Json => builder.json().flatten_event(true).init(),
    }
}

/// The HTTP listener: passed in by `camd.socket` (socket activation), or bound here.
async fn http_listener(addr: SocketAddr) -> Result<tokio::net::TcpListener, AppError> {
    let activation = |e: std::io::Error| AppError::Activation(e.to_string());
    match crate::service::activation::take_http_listener()
        .map_err(|e| AppError::Activation(e.to_string()))?
    {
        Some(passed) => {
            passed.set_nonblocking(true).map_err(activation)?;
            tokio::net::TcpListener::from_std(passed).map_err(activation)
        }
        None => crate::http::bind(addr)
            .await
            .map_err(|source| AppError::Listen { addr, source }),
    }
}

/// SIGTERM and SIGINT handlers.
fn stop_signals() -> Option<(Signal, Signal)> {
    let term = signal(SignalKind::terminate()).ok()?;
    let int = signal(SignalKind::interrupt()).ok()?;
    Some((term, int))
}
