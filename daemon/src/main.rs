//! The `camd` binary: command line, logging, and the wiring of hardware (or simulation),
//! frame thread and servers. Every failure ends in one line on stderr and a non-zero exit.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;

use camd::camera::FrameThread;
use camd::config::{ConfigFile, LogFormat, Overrides, Settings};
use camd::hw::{self, BackendKind};
use camd::sim::{ClockMode, SimConfig, Simulator};

#[derive(Debug, Parser)]
#[command(
    name = "camd",
    version,
    about = "Real-time camera daemon for Zynq-7000 multi-sensor cameras (Elphel NC393 class)",
    long_about = "Real-time camera daemon for Zynq-7000 multi-sensor cameras (Elphel NC393 class).\n\n\
        Without camera hardware (no [hw] section naming UIO devices in the config) it runs its \
        built-in simulation of the x393 FPGA and four MT9P006 sensors."
)]
struct Cli {
    /// Run against the built-in simulation (the default without configured hardware).
    #[arg(long, conflicts_with = "hw")]
    sim: bool,
    /// Run on the camera hardware described in the config's [hw] section.
    #[arg(long)]
    hw: bool,
    /// TOML configuration file.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// HTTP listen address.
    #[arg(long, value_name = "ADDR", help = format!("HTTP listen address [default: {}]", camd::config::DEFAULT_HTTP))]
    http: Option<String>,
    /// Control socket path.
    #[arg(long, value_name = "PATH")]
    control: Option<PathBuf>,
    /// Sensor ports to run (1..4).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=4))]
    ports: Option<u8>,
    /// Frame rate.
    #[arg(long, value_name = "F", help = format!("Frames per second [default: {}]", camd::config::DEFAULT_FPS))]
    fps: Option<f64>,
    /// Log format.
    #[arg(long, value_enum, value_name = "FORMAT")]
    log_format: Option<LogFormat>,
    /// Log filter (tracing syntax: info, debug, camd=trace, ...).
    #[arg(long, value_name = "FILTER")]
    log_level: Option<String>,
    /// Open Elphel-compatible imgsrv listeners on ports BASE..BASE+ports-1 (e.g. 2323).
    #[arg(long, value_name = "BASE")]
    imgsrv_base: Option<u16>,
    /// Simulation: replay this PNG as every camera's scene ("{camera}" in the path: one file
    /// per camera) instead of the synthetic 3-D scene.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Tile-processor backend: the FPGA's if the bitstream has one (auto), or always software.
    #[arg(long, value_enum, value_name = "BACKEND")]
    tileproc: Option<camd::tileproc::live::BackendChoice>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Offline tile processor: images in, DSI (PFM), preview and summary out.
    Process(camd::tileproc::cli::ProcessArgs),
    /// Print the frame-parameter table (name, index, unit, range, functions, latency).
    Params {
        /// Markdown instead of aligned text.
        #[arg(long)]
        markdown: bool,
        /// Include the 256 sensor-register shadows.
        #[arg(long)]
        all: bool,
    },
}

fn fail(message: impl std::fmt::Display) -> ExitCode {
    eprintln!("camd: error: {message}");
    ExitCode::from(1)
}

fn init_logging(settings: &Settings) {
    let filter = tracing_subscriber::EnvFilter::new(&settings.log_level);
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match settings.log_format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().flatten_event(true).init(),
    }
}

/// SIGTERM and SIGINT handlers, installed before camd reports itself ready: a stop request
/// right after READY=1 (or the "listening" log line) must shut down in order, not kill.
fn stop_signals() -> Option<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)> {
    use tokio::signal::unix::{SignalKind, signal};
    let term = signal(SignalKind::terminate()).ok()?;
    let int = signal(SignalKind::interrupt()).ok()?;
    Some((term, int))
}

async fn wait_for_shutdown(
    signals: Option<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)>,
    frame_thread_ended: Arc<tokio::sync::Notify>,
) -> &'static str {
    let Some((mut term, mut int)) = signals else {
        return "signal handlers unavailable";
    };
    tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
        _ = frame_thread_ended.notified() => "frame thread ended",
    }
}

fn run(settings: Settings) -> Result<(), String> {
    // The simulator must outlive everything that uses its hardware.
    let simulator;
    // Shared with the HTTP simulation routes (captured sensor settings).
    let mut sim_probe = None;
    let hardware = match settings.backend {
        BackendKind::Sim => {
            simulator = Arc::new(
                Simulator::new(SimConfig {
                    ports: settings.ports,
                    clock: ClockMode::FreeRunning,
                    initial_period_ns: (1e9 / settings.fps) as u64,
                    circbuf_bytes: settings.sim_circbuf_bytes,
                })
                .map_err(|e| format!("cannot start the simulation: {e}"))?,
            );
            // No logic-analyser logs in a service: only the sensor settings its HTTP route
            // answers for, as many frames as the past ring keeps.
            simulator.set_inspection_limits(camd::sim::InspectionLimits {
                register_writes: 0,
                i2c_transactions: 0,
                captured_frames: camd::framepars::past::PAST_FRAMES,
            });
            if let Some(scene) = &settings.sim_scene {
                let files = camd::sim::imaging::ImageFiles::load(
                    scene,
                    settings.ports,
                    (
                        camd::hw::mt9p006::ACTIVE_WIDTH,
                        camd::hw::mt9p006::ACTIVE_HEIGHT,
                    ),
                )
                .map_err(|e| e.to_string())?;
                simulator.set_radiance_source(Arc::new(files));
            }
            simulator.configure_tile_processor(settings.sim_tileproc);
            sim_probe = Some(simulator.clone());
            simulator.hardware()
        }
        BackendKind::Hw => hw::open(&settings.hw).map_err(|e| e.to_string())?,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let service = camd::service::ServiceManager::from_env();
    let fault = camd::service::fault::for_backend(settings.backend).map_err(|e| e.to_string())?;
    camd::service::lock_memory_if_requested(&settings.realtime);
    camd::service::raise_descriptor_limit();
    let result = runtime.block_on(async {
        // camd.socket may have passed the HTTP socket in (socket activation).
        let listener = match camd::service::activation::take_http_listener()
            .map_err(|e| format!("socket activation: {e}"))?
        {
            Some(passed) => passed
                .set_nonblocking(true)
                .and_then(|()| tokio::net::TcpListener::from_std(passed))
                .map_err(|e| format!("socket activation: {e}"))?,
            None => camd::http::bind(settings.http)
                .await
                .map_err(|e| format!("cannot listen on {}: {e}", settings.http))?,
        };
        let local = listener.local_addr().map_err(|e| e.to_string())?;
        let setup = camd::service::FrameThreadSetup {
            policy: settings.realtime.frame_thread,
            fault,
        };
        let image_hardware = hardware.clone();
        let tile_hardware = hardware.clone();
        let mut camera =
            camd::camera::CameraSetup::for_backend(settings.backend, settings.ports, settings.fps);
        camera.initial.extend_from_slice(&settings.initial_params);
        let (frame_thread, status) =
            FrameThread::start_with(hardware, &camera, setup).map_err(|e| e.to_string())?;
        // Frame metadata (exposure, gains, window) comes from the frame parameters' past ring.
        let meta = Arc::new(camd::circbuf::store::MetaSlot::new(Arc::new(
            camd::camera::FrameParamsMeta(status.params.clone()),
        )));
        let images = camd::http::images::ImageService::start(
            &image_hardware,
            settings.ports,
            meta,
            Duration::from_secs_f64(1.0 / settings.fps),
        )
        .map_err(|e| format!("image thread: {e}"))?;
        // Live tile processing on its own (low-priority) thread.
        let live = camd::tileproc::live::LiveProcessor::start(
            &tile_hardware,
            settings.ports,
            camd::tileproc::geometry::Rig::default_quad(),
            settings.tileproc.clone(),
        )
        .map_err(|e| e.to_string())?;
        let dsi = camd::http::dsi::DsiService::new(live.clone(), sim_probe.clone());
        let mut imgsrv_endpoints = Vec::new();
        if let Some(base) = settings.imgsrv_base {
            let listeners = camd::http::imgsrv::bind(local.ip(), base, settings.ports)
                .await
                .map_err(|e| format!("cannot open imgsrv listeners from port {base}: {e}"))?;
            for (port, listener) in listeners {
                imgsrv_endpoints.push(camd::http::imgsrv::endpoint(
                    listener,
                    port,
                    images.service.clone(),
                ));
            }
            tracing::info!(base, ports = settings.ports, "imgsrv listeners open");
        }
        let frame_thread_ended = Arc::new(tokio::sync::Notify::new());
        let watcher = {
            let ended = frame_thread_ended.clone();
            let status = status.clone();
            // The frame thread publishes a heartbeat at least every 50 ms; a stalled
            // heartbeat plus a finished thread means it ended on an error.
            tokio::spawn(async move {
                let mut last = 0;
                loop {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    let beat = status.heartbeat.load(std::sync::atomic::Ordering::Relaxed);
                    if beat == last {
                        ended.notify_one();
                    }
                    last = beat;
                }
            })
        };
        // The control socket (and TCP, if configured) is up before camd reports itself ready.
        let control = camd::control::ControlServer::start(
            &settings.control,
            &settings.control_server,
            status.clone(),
            Some(images.service.clone()),
        )
        .await
        .map_err(|e| e.to_string())?;
        tracing::info!(socket = %control.socket_path().display(), tcp = ?control.tcp_addr(), "control server listening");
        let signals = stop_signals();
        tracing::info!(
            backend = settings.backend.as_str(),
            ports = settings.ports,
            fps = settings.fps,
            addr = %local,
            "camd running; HTTP server listening"
        );
        service.ready(&format!(
            "{} backend, {} ports, HTTP on {local}",
            settings.backend.as_str(),
            settings.ports
        ));
        let watchdog = service.spawn_watchdog({
            let status = status.clone();
            move || status.heartbeat.load(std::sync::atomic::Ordering::Relaxed)
        });
        let state = Arc::new(camd::http::HttpState {
            status,
            images: Some(images.service.clone()),
            params_api: Some(Arc::new(camd::http::params::ParamsApi {
                token: settings.control_server.token.clone(),
                sim: sim_probe,
            })),
            dsi: Some(dsi),
        });
        let reason = std::sync::Mutex::new("");
        let mut endpoints = vec![camd::http::Endpoint::api(listener, state)];
        endpoints.extend(imgsrv_endpoints);
        let served = camd::http::serve(endpoints, async {
            let why = wait_for_shutdown(signals, frame_thread_ended).await;
            if let Ok(mut r) = reason.lock() {
                *r = why;
            }
        })
        .await;
        control.stop().await;
        watcher.abort();
        images.stop();
        live.stop();
        service.stopping();
        if let Some(watchdog) = watchdog {
            watchdog.abort();
        }
        let why = reason.lock().map(|r| *r).unwrap_or("");
        tracing::info!(reason = why, "shutting down");
        let stopped = frame_thread
            .stop()
            .map_err(|e| format!("frame thread: {e}"));
        // The frame thread is stopped either way; a server that could not start is the error.
        served.map_err(|e| format!("HTTP server: {e}"))?;
        if why == "frame thread ended" {
            return Err(match stopped {
                Err(e) => e,
                Ok(()) => "frame thread stopped responding".into(),
            });
        }
        stopped
    });
    runtime.shutdown_timeout(Duration::from_millis(500));
    result
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let text = e.to_string();
            let first = text.lines().next().unwrap_or("invalid command line");
            eprintln!("camd: {first} (see camd --help)");
            return ExitCode::from(2);
        }
    };
    if let Some(Command::Params { markdown, all }) = &cli.command {
        let table = camd::framepars::params::ParamTable::get();
        print!(
            "{}",
            match (markdown, all) {
                (true, _) => table.to_markdown(),
                (false, true) => table.to_text_all(),
                (false, false) => table.to_text(),
            }
        );
        return ExitCode::SUCCESS;
    }
    if let Some(Command::Process(args)) = &cli.command {
        return match camd::tileproc::cli::run(args) {
            Ok(line) => {
                println!("{line}");
                ExitCode::SUCCESS
            }
            Err(e) => fail(e),
        };
    }
    let file = match &cli.config {
        Some(path) => match ConfigFile::load(path) {
            Ok(file) => file,
            Err(e) => return fail(e),
        },
        None => ConfigFile::default(),
    };
    let overrides = Overrides {
        backend: if cli.sim {
            Some(BackendKind::Sim)
        } else if cli.hw {
            Some(BackendKind::Hw)
        } else {
            None
        },
        http: cli.http,
        control: cli.control,
        ports: cli.ports.map(usize::from),
        fps: cli.fps,
        log_format: cli.log_format,
        log_level: cli.log_level,
        imgsrv_base: cli.imgsrv_base,
        scene: cli.scene,
        tileproc: cli.tileproc,
    };
    let settings = match Settings::resolve(file, overrides) {
        Ok(settings) => settings,
        Err(e) => return fail(e),
    };
    init_logging(&settings);
    match run(settings) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(e),
    }
}
