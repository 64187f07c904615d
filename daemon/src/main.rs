//! The `camd` binary: the command line and logging; [`camd::app::App`] does the rest. Every
//! failure ends in one line on stderr and a non-zero exit.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use camd::app::App;
use camd::config::{ConfigFile, LogFormat, Overrides, Settings};
use camd::hw::BackendKind;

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
    #[arg(long, value_name = "ADDR", help = format!("HTTP listen address [default: {}]", camd::config::DEFAULT_HTTP))]
    http: Option<String>,
    #[arg(long, value_name = "ADDR|off", help = format!("RTSP listen address, or off [default: {}]", camd::config::DEFAULT_RTSP))]
    rtsp: Option<String>,
    /// Zenoh: on (as [zenoh] says), off, or a router to connect to as a client
    /// (tcp/HOST:PORT) [default: off].
    #[arg(long, value_name = "on|off|ENDPOINT")]
    zenoh: Option<String>,
    /// Record under this directory (a root named "default"; see [record] for more).
    #[arg(long, value_name = "DIR")]
    record_root: Option<PathBuf>,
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
    /// Simulation: the synthetic world the cameras see (default, poles, boards, low-texture).
    #[arg(long, value_name = "WORLD")]
    world: Option<camd::sim::scene::World>,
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
    /// Recorded files: check (and repair) them, or export their frames.
    Record {
        #[command(subcommand)]
        action: RecordCommand,
    },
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

#[derive(Debug, clap::Subcommand)]
enum RecordCommand {
    /// Verify a file: its structure, every frame decoded, frame numbers in order; exit 1 if it
    /// is not closed or a frame does not decode.
    Check {
        file: PathBuf,
        /// Close a file whose writer stopped (killed, power cut), in place.
        #[arg(long)]
        repair: bool,
        /// The report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a file's frames into a directory: JPEGs as they are, JP4 frames as 16-bit
    /// greyscale PNGs of the Bayer mosaic, and frames.json.
    Export {
        file: PathBuf,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

/// `camd record ...`: the text to print, or the error.
fn record_command(action: &RecordCommand) -> Result<String, String> {
    use camd::record::check;
    match action {
        RecordCommand::Check { file, repair, json } => {
            let mut lines = Vec::new();
            if *repair && check::repair(file).map_err(|e| e.to_string())? {
                lines.push(format!("{}: repaired (closed in place)", file.display()));
            }
            let report = check::check(file).map_err(|e| e.to_string())?;
            lines.push(if *json {
                serde_json::to_string(&report).unwrap_or_default()
            } else {
                report.summary()
            });
            let text = lines.join("\n");
            if report.ok() { Ok(text) } else { Err(text) }
        }
        RecordCommand::Export { file, out } => {
            let frames = check::export(file, out).map_err(|e| e.to_string())?;
            Ok(format!(
                "{}: {} frames written to {}",
                file.display(),
                frames.len(),
                out.display()
            ))
        }
    }
}

impl Cli {
    fn overrides(self) -> Overrides {
        let backend = match (self.sim, self.hw) {
            (true, _) => Some(BackendKind::Sim),
            (_, true) => Some(BackendKind::Hw),
            _ => None,
        };
        Overrides {
            backend,
            http: self.http,
            rtsp: self.rtsp,
            zenoh: self.zenoh,
            record_root: self.record_root,
            control: self.control,
            ports: self.ports.map(usize::from),
            fps: self.fps,
            log_format: self.log_format,
            log_level: self.log_level,
            imgsrv_base: self.imgsrv_base,
            scene: self.scene,
            world: self.world,
            tileproc: self.tileproc,
        }
    }
}

/// The daemon: configuration, logging, then the [`App`] until it stops.
fn serve(mut cli: Cli) -> Result<(), String> {
    let file = match cli.config.take() {
        Some(path) => ConfigFile::load(&path).map_err(|e| e.to_string())?,
        None => ConfigFile::default(),
    };
    let settings = Settings::resolve(file, cli.overrides()).map_err(|e| e.to_string())?;
    camd::app::init_logging(&settings);
    App::new(settings)
        .and_then(App::run)
        .map_err(|e| e.to_string())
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
    let result = match &cli.command {
        Some(Command::Params { markdown, all }) => {
            let table = camd::framepars::params::ParamTable::get();
            print!("{}", table.render(*markdown, *all));
            Ok(())
        }
        Some(Command::Record { action }) => record_command(action).map(|text| println!("{text}")),
        Some(Command::Process(args)) => camd::tileproc::cli::run(args)
            .map(|line| println!("{line}"))
            .map_err(|e| e.to_string()),
        None => serve(cli),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("camd: error: {e}");
            ExitCode::from(1)
        }
    }
}
