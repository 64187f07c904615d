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

async fn wait_for_shutdown(frame_thread_ended: Arc<tokio::sync::Notify>) -> &'static str {
    use tokio::signal::unix::{SignalKind, signal};
    let (Ok(mut term), Ok(mut int)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) else {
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
    let hardware = match settings.backend {
        BackendKind::Sim => {
            simulator = Simulator::new(SimConfig {
                ports: settings.ports,
                clock: ClockMode::FreeRunning,
                initial_period_ns: (1e9 / settings.fps) as u64,
                circbuf_bytes: settings.sim_circbuf_bytes,
            })
            .map_err(|e| format!("cannot start the simulation: {e}"))?;
            simulator.hardware()
        }
        BackendKind::Hw => hw::open(&settings.hw).map_err(|e| e.to_string())?,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let result = runtime.block_on(async {
        let listener = camd::http::bind(settings.http)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", settings.http))?;
        let local = listener.local_addr().map_err(|e| e.to_string())?;
        let (frame_thread, status) = FrameThread::start(hardware, settings.ports, settings.fps)
            .map_err(|e| e.to_string())?;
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
        tracing::info!(
            backend = settings.backend.as_str(),
            ports = settings.ports,
            fps = settings.fps,
            addr = %local,
            "camd running; HTTP server listening"
        );
        let state = Arc::new(camd::http::HttpState { status });
        let reason = std::sync::Mutex::new("");
        camd::http::serve(listener, state, async {
            let why = wait_for_shutdown(frame_thread_ended).await;
            if let Ok(mut r) = reason.lock() {
                *r = why;
            }
        })
        .await;
        watcher.abort();
        let why = reason.lock().map(|r| *r).unwrap_or("");
        tracing::info!(reason = why, "shutting down");
        let stopped = frame_thread
            .stop()
            .map_err(|e| format!("frame thread: {e}"));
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
