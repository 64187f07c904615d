//! Configuration: the TOML file (every key checked, unknown keys rejected), the command-line
//! flags that override it, and the resolved [`Settings`] the daemon runs with.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

use crate::hw::regmap::PORTS;
use crate::hw::{BackendKind, HwDescription, IrqKind, MapSource};

pub const DEFAULT_HTTP: &str = "127.0.0.1:8393";
/// The RTSP listener unless configured (`--rtsp off` or `[rtsp] enabled = false`: none).
pub const DEFAULT_RTSP: &str = "127.0.0.1:8554";
pub const DEFAULT_FPS: f64 = 30.0;
/// Highest frame rate the sync generator can be programmed for (period ≥ 256 × 10 ns) is far
/// above this; the limit keeps a typo from turning the frame thread into a busy loop.
pub const MAX_FPS: f64 = 20_000.0;
pub const MIN_FPS: f64 = 0.1;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    Auto,
    Sim,
    Hw,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    #[serde(default)]
    pub daemon: DaemonSection,
    #[serde(default)]
    pub http: HttpSection,
    #[serde(default)]
    pub control: ControlSection,
    #[serde(default)]
    pub rtsp: RtspSection,
    #[serde(default)]
    pub zenoh: ZenohSection,
    #[serde(default)]
    pub record: RecordSection,
    #[serde(default)]
    pub log: LogSection,
    #[serde(default)]
    pub sim: SimSection,
    pub hw: Option<HwSection>,
    #[serde(default)]
    pub realtime: RealtimeSection,
    #[serde(default)]
    pub tileproc: TileprocSection,
    /// `[params]`: start-up values of frame parameters for every port (`NAME = value`).
    #[serde(default)]
    pub params: std::collections::BTreeMap<String, u32>,
}

/// `[tileproc]`: live processing (see `tileproc::live`).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TileprocSection {
    pub enabled: Option<bool>,
    pub backend: Option<crate::tileproc::live::BackendChoice>,
    /// Process every N-th frame.
    pub every: Option<u32>,
    /// [min, max] in full-sensor pixels.
    pub disparity_range: Option<[f32; 2]>,
    pub min_strength: Option<f32>,
    pub refine_passes: Option<usize>,
    pub planner: Option<crate::tileproc::live::PlannerMode>,
    pub textures: Option<bool>,
    pub timeout_ms: Option<u64>,
    /// DSIs kept for `?frame=N`.
    pub keep: Option<usize>,
    pub threads: Option<usize>,
}

impl TileprocSection {
    fn resolve(
        &self,
        flag: Option<crate::tileproc::live::BackendChoice>,
    ) -> Result<crate::tileproc::live::LiveConfig, ConfigError> {
        let d = crate::tileproc::live::LiveConfig::default();
        let bad = |m: String| Err(ConfigError::Invalid(format!("[tileproc] {m}")));
        let every = self.every.unwrap_or(d.every);
        if !(1..=10_000).contains(&every) {
            return bad(format!("every must be 1..=10000, got {every}"));
        }
        let range = self.disparity_range.unwrap_or(d.disparity_range);
        if !(range[0].is_finite()
            && range[1].is_finite()
            && 0.0 <= range[0]
            && range[0] <= range[1]
            && range[1] <= 256.0)
        {
            return bad(format!(
                "disparity_range must be [min, max] with 0 <= min <= max <= 256, got {range:?}"
            ));
        }
        let min_strength = self.min_strength.unwrap_or(d.min_strength);
        if !(0.0..=1.0).contains(&min_strength) {
            return bad(format!("min_strength must be 0..=1, got {min_strength}"));
        }
        let refine_passes = self.refine_passes.unwrap_or(d.refine_passes);
        if refine_passes > 10 {
            return bad(format!("refine_passes must be 0..=10, got {refine_passes}"));
        }
        let timeout_ms = self.timeout_ms.unwrap_or(d.timeout_ms);
        if !(10..=600_000).contains(&timeout_ms) {
            return bad(format!("timeout_ms must be 10..=600000, got {timeout_ms}"));
        }
        let keep = self.keep.unwrap_or(d.keep);
        if !(1..=64).contains(&keep) {
            return bad(format!("keep must be 1..=64, got {keep}"));
        }
        let threads = self.threads.unwrap_or(d.threads);
        if threads > 64 {
            return bad(format!("threads must be 0..=64, got {threads}"));
        }
        Ok(crate::tileproc::live::LiveConfig {
            enabled: self.enabled.unwrap_or(d.enabled),
            backend: flag.or(self.backend).unwrap_or(d.backend),
            every,
            disparity_range: range,
            min_strength,
            refine_passes,
            planner: self.planner.unwrap_or(d.planner),
            textures: self.textures.unwrap_or(d.textures),
            timeout_ms,
            keep,
            threads,
        })
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonSection {
    pub backend: Option<BackendChoice>,
    pub ports: Option<usize>,
    pub fps: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpSection {
    pub listen: Option<String>,
    /// First TCP port of the Elphel-compatible imgsrv listeners (one per sensor port, on the
    /// HTTP listen address); none if unset.
    pub imgsrv_base: Option<u16>,
    /// `GET /metrics` (Prometheus text format, no token); on unless set to false.
    pub metrics: Option<bool>,
}

/// `[record]`: recording to files (see `record`); off unless a root is configured.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordSection {
    /// Named directories recordings may go under (`main = "/media/ssd/camd"`).
    #[serde(default)]
    pub roots: std::collections::BTreeMap<String, PathBuf>,
    /// The root requests use when they name none (default: the only one, or `default`).
    pub default_root: Option<String>,
    /// Roll over to a new file before one grows past this many MiB.
    pub max_file_mib: Option<u64>,
    /// fsync after every N clusters (a cluster is at most 1 s); 0: not by count.
    pub fsync_clusters: Option<u32>,
    /// fsync at least every T seconds (at a cluster's end); 0 or absent: not by time.
    pub fsync_seconds: Option<f64>,
}

pub use crate::record::RecordSettings;

impl RecordSection {
    /// The recorder's settings, or `None` when no root is configured. `flag`: `--record-root`
    /// (a root named `default`, put first).
    fn resolve(&self, flag: Option<PathBuf>) -> Result<Option<RecordSettings>, ConfigError> {
        let bad = |m: String| ConfigError::Invalid(format!("[record] {m}"));
        let mut roots: Vec<(String, PathBuf)> = Vec::new();
        for (name, path) in &self.roots {
            let valid = !name.is_empty()
                && name.len() <= 64
                && name
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
                && !name.starts_with('.');
            if !valid {
                return Err(bad(format!(
                    "root name '{name}' must be letters, digits, '_', '-' or '.'"
                )));
            }
            if !path.is_absolute() {
                return Err(bad(format!(
                    "root '{name}' = '{}' must be an absolute path",
                    path.display()
                )));
            }
            roots.push((name.clone(), path.clone()));
        }
        if let Some(path) = flag {
            if !path.is_absolute() && path.as_os_str().is_empty() {
                return Err(ConfigError::Invalid("--record-root is empty".into()));
            }
            let path = std::path::absolute(&path).map_err(|e| {
                ConfigError::Invalid(format!("--record-root '{}': {e}", path.display()))
            })?;
            roots.retain(|(n, _)| n != "default");
            roots.insert(0, ("default".into(), path));
        }
        if let Some(name) = &self.default_root {
            let Some(at) = roots.iter().position(|(n, _)| n == name) else {
                return Err(bad(format!(
                    "default_root '{name}' is not one of the roots"
                )));
            };
            let root = roots.remove(at);
            roots.insert(0, root);
        }
        if roots.is_empty() {
            return Ok(None);
        }
        let mut settings = RecordSettings {
            roots,
            ..RecordSettings::default()
        };
        if let Some(mib) = self.max_file_mib {
            if !(1..=1 << 20).contains(&mib) {
                return Err(bad(format!("max_file_mib must be 1..=1048576, got {mib}")));
            }
            settings.max_file_bytes = mib << 20;
        }
        if let Some(n) = self.fsync_clusters {
            if n > 3600 {
                return Err(bad(format!("fsync_clusters must be 0..=3600, got {n}")));
            }
            settings.fsync_clusters = n;
        }
        if let Some(t) = self.fsync_seconds {
            if !(0.0..=3600.0).contains(&t) {
                return Err(bad(format!("fsync_seconds must be 0..=3600, got {t}")));
            }
            settings.fsync_interval = (t > 0.0).then(|| std::time::Duration::from_secs_f64(t));
        }
        Ok(Some(settings))
    }
}

/// `[rtsp]`: the RTSP server (see `rtsp`).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtspSection {
    pub enabled: Option<bool>,
    pub listen: Option<String>,
    /// Sessions set up at once, all clients together.
    pub max_sessions: Option<usize>,
    /// Seconds a UDP session lives without a request or RTCP report.
    pub session_timeout: Option<u64>,
    /// Send each frame while the compressor writes it (default), or only once complete.
    pub while_compressing: Option<bool>,
}

impl RtspSection {
    /// The server's settings, or `None` when it is off (`--rtsp off`, `enabled = false`).
    fn resolve(&self, flag: Option<String>) -> Result<Option<RtspSettings>, ConfigError> {
        let text = match flag {
            Some(flag) if flag == "off" => return Ok(None),
            Some(flag) => flag,
            None if self.enabled == Some(false) => return Ok(None),
            None => self
                .listen
                .clone()
                .unwrap_or_else(|| DEFAULT_RTSP.to_string()),
        };
        let listen = text.parse().map_err(|_| {
            ConfigError::Invalid(format!(
                "RTSP address '{text}' is not an IP:port (e.g. {DEFAULT_RTSP}) or 'off'"
            ))
        })?;
        let max_sessions = self
            .max_sessions
            .unwrap_or(crate::rtsp::DEFAULT_MAX_SESSIONS);
        if !(1..=crate::rtsp::MAX_SESSIONS_LIMIT).contains(&max_sessions) {
            return Err(ConfigError::Invalid(format!(
                "[rtsp] max_sessions must be 1..={}, got {max_sessions}",
                crate::rtsp::MAX_SESSIONS_LIMIT
            )));
        }
        let timeout = self
            .session_timeout
            .unwrap_or(crate::rtsp::DEFAULT_SESSION_TIMEOUT.as_secs());
        if !(1..=3600).contains(&timeout) {
            return Err(ConfigError::Invalid(format!(
                "[rtsp] session_timeout must be 1..=3600 seconds, got {timeout}"
            )));
        }
        Ok(Some(RtspSettings {
            listen,
            max_sessions,
            session_timeout: std::time::Duration::from_secs(timeout),
            while_compressing: self.while_compressing.unwrap_or(true),
        }))
    }
}

pub use crate::rtsp::RtspSettings;

/// `[zenoh]`: ROS 2 topics and the control queryable on Zenoh (see `zenoh_bus`); off unless
/// `enabled = true` or `--zenoh`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSection {
    pub enabled: Option<bool>,
    /// `client` (of a router, e.g. the robot's `rmw_zenohd`; the default) or `peer`.
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `["tcp/192.168.0.1:7447"]`.
    pub connect: Option<Vec<String>>,
    /// Endpoints to listen on (peer mode), e.g. `["tcp/0.0.0.0:7447"]`.
    pub listen: Option<Vec<String>>,
    pub multicast_scouting: Option<bool>,
    /// ROS domain id (0..=232).
    pub domain: Option<u32>,
    /// ROS namespace of the node and its topics (default `/camd`).
    pub namespace: Option<String>,
    /// ROS node name (default `camd`).
    pub node: Option<String>,
    /// Topics to publish: any of `image`, `camera_info`, `disparity`, `points` (default all).
    pub topics: Option<Vec<String>>,
    /// Images per second and port at most (default: every frame).
    pub image_rate: Option<f64>,
    /// DSIs per second at most (default: every DSI).
    pub dsi_rate: Option<f64>,
    /// Points weaker than this are left out of `points` (default: the DSI's threshold).
    pub min_strength: Option<f32>,
    /// The control queryable (default on; writes need `[control] token`).
    pub control: Option<bool>,
}

pub use crate::zenoh_bus::ZenohSettings;

/// A ROS name segment: a letter or `_`, then letters, digits and `_`.
fn ros_name_ok(name: &str) -> bool {
    let mut chars = name.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A Zenoh endpoint camd can use: `tcp/HOST:PORT` (camd's Zenoh has the TCP link only).
fn zenoh_endpoint(text: &str, key: &str) -> Result<String, ConfigError> {
    let bad = |why: &str| {
        ConfigError::Invalid(format!(
            "[zenoh] {key}: '{text}' {why} (e.g. tcp/192.168.0.1:7447)"
        ))
    };
    let Some(address) = text.strip_prefix("tcp/") else {
        return Err(bad("is not a tcp/ endpoint (camd's Zenoh speaks TCP only)"));
    };
    let Some((host, port)) = address.rsplit_once(':') else {
        return Err(bad("has no :port"));
    };
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(bad("is not tcp/HOST:PORT"));
    }
    text.parse::<zenoh::config::EndPoint>()
        .map_err(|e| bad(&format!("is not a Zenoh endpoint: {e}")))?;
    Ok(text.to_string())
}

impl ZenohSection {
    /// The settings, or `None` when off. `flag`: `--zenoh on|off|ENDPOINT` (an endpoint turns
    /// it on as a client of that router).
    fn resolve(&self, flag: Option<String>) -> Result<Option<ZenohSettings>, ConfigError> {
        use crate::zenoh_bus::{Mode, TopicChoice};
        let mut connect = self.connect.clone().unwrap_or_default();
        let mut mode = match self.mode.as_deref() {
            None | Some("client") => Mode::Client,
            Some("peer") => Mode::Peer,
            Some(other) => {
                return Err(ConfigError::Invalid(format!(
                    "[zenoh] mode must be \"client\" or \"peer\", got '{other}'"
                )));
            }
        };
        match flag.as_deref() {
            Some("off") => return Ok(None),
            Some("on") => {}
            Some(endpoint) => {
                connect = vec![endpoint.to_string()];
                mode = Mode::Client;
            }
            None if self.enabled != Some(true) => return Ok(None),
            None => {}
        }
        let connect = connect
            .iter()
            .map(|e| zenoh_endpoint(e, "connect"))
            .collect::<Result<Vec<_>, _>>()?;
        let listen = self
            .listen
            .clone()
            .unwrap_or_default()
            .iter()
            .map(|e| zenoh_endpoint(e, "listen"))
            .collect::<Result<Vec<_>, _>>()?;
        match mode {
            Mode::Client if connect.is_empty() => {
                return Err(ConfigError::Invalid(
                    "[zenoh] a client needs connect = [\"tcp/ROUTER:7447\"] (or --zenoh tcp/ROUTER:7447)".into(),
                ));
            }
            Mode::Client if !listen.is_empty() => {
                return Err(ConfigError::Invalid(
                    "[zenoh] listen is for mode = \"peer\"; a client only connects".into(),
                ));
            }
            Mode::Peer if connect.is_empty() && listen.is_empty() => {
                return Err(ConfigError::Invalid(
                    "[zenoh] a peer needs listen or connect endpoints (multicast scouting is off)"
                        .into(),
                ));
            }
            _ => {}
        }
        let domain = self.domain.unwrap_or(0);
        if domain > 232 {
            return Err(ConfigError::Invalid(format!(
                "[zenoh] domain must be 0..=232 (a ROS domain id), got {domain}"
            )));
        }
        let namespace = self.namespace.clone().unwrap_or_else(|| "/camd".into());
        let segments_ok = namespace == "/"
            || (namespace.starts_with('/') && namespace[1..].split('/').all(ros_name_ok));
        if !segments_ok {
            return Err(ConfigError::Invalid(format!(
                "[zenoh] namespace '{namespace}' is not a ROS namespace (e.g. /camd or /rig1/front)"
            )));
        }
        let node = self.node.clone().unwrap_or_else(|| "camd".into());
        if !ros_name_ok(&node) {
            return Err(ConfigError::Invalid(format!(
                "[zenoh] node '{node}' is not a ROS node name (letters, digits, _)"
            )));
        }
        let topics = match &self.topics {
            None => TopicChoice::ALL,
            Some(names) => {
                let mut choice = TopicChoice {
                    image: false,
                    camera_info: false,
                    disparity: false,
                    points: false,
                };
                for name in names {
                    let flag = match name.as_str() {
                        "image" => &mut choice.image,
                        "camera_info" => &mut choice.camera_info,
                        "disparity" => &mut choice.disparity,
                        "points" => &mut choice.points,
                        other => {
                            return Err(ConfigError::Invalid(format!(
                                "[zenoh] topics: unknown topic '{other}' (known: {})",
                                TopicChoice::NAMES.join(", ")
                            )));
                        }
                    };
                    *flag = true;
                }
                choice
            }
        };
        let rate = |value: Option<f64>, key: &str| match value {
            Some(hz) if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) => Err(ConfigError::Invalid(
                format!("[zenoh] {key} must be in (0, 1000] per second, got {hz}"),
            )),
            _ => Ok(value),
        };
        if let Some(s) = self.min_strength {
            if !(0.0..=1.0).contains(&s) {
                return Err(ConfigError::Invalid(format!(
                    "[zenoh] min_strength must be 0..=1, got {s}"
                )));
            }
        }
        Ok(Some(ZenohSettings {
            mode,
            connect,
            listen,
            multicast_scouting: self.multicast_scouting.unwrap_or(false),
            domain,
            namespace,
            node,
            topics,
            image_rate_hz: rate(self.image_rate, "image_rate")?,
            dsi_rate_hz: rate(self.dsi_rate, "dsi_rate")?,
            min_strength: self.min_strength,
            control: self.control.unwrap_or(true),
        }))
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    pub socket: Option<PathBuf>,
    /// TCP address of the control protocol; off unless set, and then `token` is required.
    pub tcp: Option<String>,
    /// Shared secret: every TCP control request carries it, and HTTP parameter writes send it
    /// as `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// Control clients connected at once (Unix socket and TCP together).
    pub max_clients: Option<usize>,
    /// Messages queued for one client before events are skipped (it then gets `lagged`).
    pub event_queue: Option<usize>,
}

pub use crate::control::ControlSettings;

pub const DEFAULT_CONTROL_CLIENTS: usize = 128;
pub const MAX_CONTROL_CLIENTS: usize = 4096;
pub const DEFAULT_EVENT_QUEUE: usize = 1024;
pub const EVENT_QUEUE_RANGE: std::ops::RangeInclusive<usize> = 16..=65536;
/// Token length bounds: long enough to resist guessing, short enough to fit a request line.
pub const TOKEN_LEN: std::ops::RangeInclusive<usize> = 16..=256;

impl ControlSection {
    fn resolve(&self) -> Result<ControlSettings, ConfigError> {
        let token = match &self.token {
            None => None,
            Some(t) if TOKEN_LEN.contains(&t.len()) && t.bytes().all(|b| b.is_ascii_graphic()) => {
                Some(t.clone())
            }
            Some(_) => {
                return Err(ConfigError::Invalid(format!(
                    "[control] token must be {}..={} printable ASCII characters without spaces",
                    TOKEN_LEN.start(),
                    TOKEN_LEN.end()
                )));
            }
        };
        let tcp = match &self.tcp {
            None => None,
            Some(text) => Some(text.parse::<SocketAddr>().map_err(|_| {
                ConfigError::Invalid(format!(
                    "[control] tcp '{text}' is not an IP:port (e.g. 127.0.0.1:8394)"
                ))
            })?),
        };
        if tcp.is_some() && token.is_none() {
            return Err(ConfigError::Invalid(
                "[control] tcp needs a token: every TCP control request must carry it".into(),
            ));
        }
        let max_clients = self.max_clients.unwrap_or(DEFAULT_CONTROL_CLIENTS);
        if !(1..=MAX_CONTROL_CLIENTS).contains(&max_clients) {
            return Err(ConfigError::Invalid(format!(
                "[control] max_clients must be 1..={MAX_CONTROL_CLIENTS}, got {max_clients}"
            )));
        }
        let event_queue = self.event_queue.unwrap_or(DEFAULT_EVENT_QUEUE);
        if !EVENT_QUEUE_RANGE.contains(&event_queue) {
            return Err(ConfigError::Invalid(format!(
                "[control] event_queue must be {}..={}, got {event_queue}",
                EVENT_QUEUE_RANGE.start(),
                EVENT_QUEUE_RANGE.end()
            )));
        }
        Ok(ControlSettings {
            tcp,
            token,
            max_clients,
            event_queue,
        })
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogSection {
    pub format: Option<LogFormat>,
    pub level: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// Bytes of each simulated circular buffer.
    pub circbuf_bytes: Option<usize>,
    /// PNG replayed as every camera's scene (a path containing `{camera}` gives one file per
    /// camera) instead of the synthetic 3-D scene.
    pub scene: Option<PathBuf>,
    /// The synthetic world the cameras see (`default`, `poles`, `boards`, `low-texture`).
    pub world: Option<crate::sim::scene::World>,
    /// The simulated bitstream has a tile processor (default true).
    pub tileproc: Option<bool>,
    /// Simulated tile-processor time per task, ns.
    pub tileproc_ns_per_task: Option<u32>,
    /// Injected tile-processor fault: none, hang, error.
    pub tileproc_fault: Option<crate::sim::tileproc::TileFault>,
    /// Runs that succeed before the fault sets in.
    pub tileproc_fault_after: Option<u32>,
}

/// Real-time settings (see `service::realtime`); absent keys keep normal scheduling.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// Lock all of camd's memory (`mlockall`) at start-up.
    pub mlockall: Option<bool>,
    /// SCHED_FIFO priority of the frame thread (1..=99).
    pub priority: Option<i64>,
    /// CPU the frame thread is pinned to.
    pub cpu: Option<i64>,
}

impl RealtimeSection {
    fn resolve(&self) -> Result<crate::service::RealtimeSettings, ConfigError> {
        let fifo = crate::service::realtime::FIFO_PRIORITIES;
        let fifo_priority = match self.priority {
            None => None,
            Some(p) => match u8::try_from(p) {
                Ok(p) if fifo.contains(&p) => Some(p),
                _ => {
                    return Err(ConfigError::Invalid(format!(
                        "[realtime] priority must be a SCHED_FIFO priority {}..={}, got {p}",
                        fifo.start(),
                        fifo.end()
                    )));
                }
            },
        };
        let cpus = nix::sched::CpuSet::count();
        let cpu = match self.cpu {
            None => None,
            Some(c) => match usize::try_from(c) {
                Ok(c) if c < cpus => Some(c),
                _ => {
                    return Err(ConfigError::Invalid(format!(
                        "[realtime] cpu must be a CPU number 0..{cpus}, got {c}"
                    )));
                }
            },
        };
        Ok(crate::service::RealtimeSettings {
            mlockall: self.mlockall.unwrap_or(false),
            frame_thread: crate::service::ThreadPolicy { fifo_priority, cpu },
        })
    }
}

/// A device memory region on the camera: a UIO map, or a physical range of /dev/mem.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    pub uio: Option<PathBuf>,
    pub map: Option<usize>,
    pub phys: Option<u64>,
    pub size: Option<usize>,
    pub devmem: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HwSection {
    pub regs: Option<MapConfig>,
    #[serde(default)]
    pub circbuf: Vec<MapConfig>,
    /// Per-port histogram DMA areas (16 frames × 4 KiB each).
    #[serde(default)]
    pub histograms: Vec<MapConfig>,
    pub tile_mem: Option<MapConfig>,
    /// UIO device per port signalling its frame sync.
    #[serde(default)]
    pub frame_irq: Vec<PathBuf>,
    /// UIO device per port signalling compressor done.
    #[serde(default)]
    pub compressor_irq: Vec<PathBuf>,
    pub tile_irq: Option<PathBuf>,
}

impl MapConfig {
    fn resolve(&self, what: &str) -> Result<MapSource, ConfigError> {
        match (&self.uio, self.phys) {
            (Some(device), None) => {
                if self.size.is_some() || self.devmem.is_some() {
                    return Err(ConfigError::Invalid(format!(
                        "[hw] {what}: 'size' and 'devmem' apply to phys ranges, not UIO maps (UIO sizes come from sysfs)"
                    )));
                }
                Ok(MapSource::Uio {
                    device: device.clone(),
                    map: self.map.unwrap_or(0),
                })
            }
            (None, Some(phys)) => {
                let len = self.size.ok_or_else(|| {
                    ConfigError::Invalid(format!("[hw] {what}: a phys range needs 'size'"))
                })?;
                if self.map.is_some() {
                    return Err(ConfigError::Invalid(format!(
                        "[hw] {what}: 'map' applies to UIO devices"
                    )));
                }
                Ok(MapSource::DevMem {
                    path: self.devmem.clone().unwrap_or_else(|| "/dev/mem".into()),
                    phys,
                    len,
                })
            }
            (Some(_), Some(_)) => Err(ConfigError::Invalid(format!(
                "[hw] {what}: give either 'uio' or 'phys', not both"
            ))),
            (None, None) => Err(ConfigError::Invalid(format!(
                "[hw] {what}: give 'uio' (with 'map') or 'phys' (with 'size')"
            ))),
        }
    }
}

impl HwSection {
    pub fn describe(&self) -> Result<HwDescription, ConfigError> {
        let mut interrupts = HashMap::new();
        for (port, path) in self.frame_irq.iter().enumerate() {
            interrupts.insert(IrqKind::FrameSync(port), path.clone());
        }
        for (port, path) in self.compressor_irq.iter().enumerate() {
            interrupts.insert(IrqKind::CompressorDone(port), path.clone());
        }
        if let Some(path) = &self.tile_irq {
            interrupts.insert(IrqKind::TileProcessor, path.clone());
        }
        if self.frame_irq.len() > PORTS
            || self.circbuf.len() > PORTS
            || self.histograms.len() > PORTS
            || self.compressor_irq.len() > PORTS
        {
            return Err(ConfigError::Invalid(format!(
                "[hw]: at most {PORTS} ports have frame_irq / compressor_irq / circbuf / histograms entries"
            )));
        }
        Ok(HwDescription {
            regs: self.regs.as_ref().map(|m| m.resolve("regs")).transpose()?,
            circbuf: self
                .circbuf
                .iter()
                .enumerate()
                .map(|(p, m)| m.resolve(&format!("circbuf[{p}]")))
                .collect::<Result<_, _>>()?,
            histograms: self
                .histograms
                .iter()
                .enumerate()
                .map(|(p, m)| m.resolve(&format!("histograms[{p}]")))
                .collect::<Result<_, _>>()?,
            tile_mem: self
                .tile_mem
                .as_ref()
                .map(|m| m.resolve("tile_mem"))
                .transpose()?,
            interrupts,
        })
    }

    /// Whether the section names any camera device at all.
    pub fn names_devices(&self) -> bool {
        self.regs.is_some() || !self.frame_irq.is_empty() || !self.circbuf.is_empty()
    }
}

impl ConfigFile {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text).map_err(|message| ConfigError::Parse {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Parses TOML text; the error is one line (toml's own report spans several) that quotes the
    /// offending line.
    pub fn parse(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| {
            let message = e.message().trim().to_string();
            match e.span() {
                Some(span) => {
                    let start = span.start.min(text.len());
                    let line = text[..start].matches('\n').count() + 1;
                    // Quote the offending line: toml's type errors name the value, not the key.
                    let quoted = text.lines().nth(line - 1).unwrap_or("").trim();
                    format!("line {line}: {message} (in `{quoted}`)")
                }
                None => message,
            }
        })
    }
}

/// Flags from the command line that override the file.
#[derive(Debug, Default, Clone)]
pub struct Overrides {
    pub backend: Option<BackendKind>,
    pub http: Option<String>,
    /// `--rtsp ADDR|off`.
    pub rtsp: Option<String>,
    /// `--zenoh on|off|ENDPOINT`.
    pub zenoh: Option<String>,
    /// `--record-root DIR`.
    pub record_root: Option<PathBuf>,
    pub control: Option<PathBuf>,
    pub ports: Option<usize>,
    pub fps: Option<f64>,
    pub log_format: Option<LogFormat>,
    pub log_level: Option<String>,
    pub imgsrv_base: Option<u16>,
    pub scene: Option<PathBuf>,
    /// `--world NAME`.
    pub world: Option<crate::sim::scene::World>,
    /// `--tileproc auto|fpga|software`.
    pub tileproc: Option<crate::tileproc::live::BackendChoice>,
}

/// What the daemon runs with.
#[derive(Debug, Clone)]
pub struct Settings {
    pub backend: BackendKind,
    pub ports: usize,
    pub fps: f64,
    pub http: SocketAddr,
    /// The RTSP server, unless it is off.
    pub rtsp: Option<RtspSettings>,
    /// Zenoh (ROS 2 topics, control queryable), if on.
    pub zenoh: Option<ZenohSettings>,
    /// Recording, if a root is configured.
    pub record: Option<RecordSettings>,
    pub control: PathBuf,
    pub control_server: ControlSettings,
    pub log_format: LogFormat,
    pub log_level: String,
    pub sim_circbuf_bytes: usize,
    /// First port of the imgsrv listeners (ports base..base+ports), if enabled.
    pub imgsrv_base: Option<u16>,
    /// Whether `GET /metrics` is served.
    pub metrics: bool,
    /// Scene image(s) for the simulation, instead of the synthetic scene.
    pub sim_scene: Option<PathBuf>,
    /// The synthetic world, when no scene image is given.
    pub sim_world: crate::sim::scene::World,
    pub hw: HwDescription,
    pub realtime: crate::service::RealtimeSettings,
    /// Live tile processing.
    pub tileproc: crate::tileproc::live::LiveConfig,
    /// The simulated tile-processor device.
    pub sim_tileproc: crate::sim::tileproc::TileProcessorConfig,
    /// `[params]`: start-up parameter values for every port, on top of the backend's defaults.
    pub initial_params: Vec<(crate::framepars::params::ParamId, u32)>,
}

/// `[params]`: each name must be a settable parameter of the table and each value in its range.
fn resolve_params(
    params: &std::collections::BTreeMap<String, u32>,
) -> Result<Vec<(crate::framepars::params::ParamId, u32)>, ConfigError> {
    let table = crate::framepars::params::ParamTable::get();
    params
        .iter()
        .map(|(name, &value)| {
            let def = table.lookup(name).ok_or_else(|| {
                ConfigError::Invalid(format!("[params] '{name}' is not a frame parameter"))
            })?;
            if def.read_only {
                return Err(ConfigError::Invalid(format!(
                    "[params] {} is computed by the camera, not settable",
                    def.name
                )));
            }
            if !def.valid.accepts(value) {
                return Err(ConfigError::Invalid(format!(
                    "[params] {} = {value} is outside {}",
                    def.name, def.valid
                )));
            }
            Ok((def.id, value))
        })
        .collect()
}

/// Where the control socket is unless configured: `/run/camd` (the service's runtime directory)
/// on the camera, the user's runtime directory (or the temporary directory) in simulation.
pub fn default_control_socket(backend: BackendKind) -> PathBuf {
    match backend {
        BackendKind::Hw => PathBuf::from("/run/camd/control.sock"),
        BackendKind::Sim => {
            let dir = std::env::var_os("XDG_RUNTIME_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(std::env::temp_dir);
            dir.join("camd-control.sock")
        }
    }
}

impl Settings {
    pub fn resolve(file: ConfigFile, flags: Overrides) -> Result<Self, ConfigError> {
        let names_devices = file.hw.as_ref().is_some_and(HwSection::names_devices);
        let backend = match (flags.backend, file.daemon.backend) {
            (Some(kind), _) => kind,
            (None, Some(BackendChoice::Sim)) => BackendKind::Sim,
            (None, Some(BackendChoice::Hw)) => BackendKind::Hw,
            (None, Some(BackendChoice::Auto) | None) if names_devices => BackendKind::Hw,
            (None, _) => BackendKind::Sim,
        };
        let hw = match (&file.hw, backend) {
            (Some(section), _) => section.describe()?,
            (None, BackendKind::Hw) => {
                return Err(ConfigError::Invalid(
                    "no camera hardware is configured: --hw needs a [hw] section naming the UIO devices".into(),
                ));
            }
            (None, BackendKind::Sim) => HwDescription::default(),
        };
        let ports = flags.ports.or(file.daemon.ports).unwrap_or(PORTS);
        if !(1..=PORTS).contains(&ports) {
            return Err(ConfigError::Invalid(format!(
                "ports must be 1..={PORTS}, got {ports}"
            )));
        }
        let fps = flags.fps.or(file.daemon.fps).unwrap_or(DEFAULT_FPS);
        if !(MIN_FPS..=MAX_FPS).contains(&fps) || !fps.is_finite() {
            return Err(ConfigError::Invalid(format!(
                "fps must be between {MIN_FPS} and {MAX_FPS}, got {fps}"
            )));
        }
        let http_text = flags
            .http
            .or(file.http.listen)
            .unwrap_or_else(|| DEFAULT_HTTP.to_string());
        let http: SocketAddr = http_text.parse().map_err(|_| {
            ConfigError::Invalid(format!(
                "HTTP address '{http_text}' is not an IP:port (e.g. {DEFAULT_HTTP})"
            ))
        })?;
        let log_level = flags
            .log_level
            .or(file.log.level)
            .unwrap_or_else(|| "info".into());
        if tracing_subscriber::EnvFilter::try_new(&log_level).is_err() {
            return Err(ConfigError::Invalid(format!(
                "log level '{log_level}' is not a valid filter (e.g. info, debug, camd=trace)"
            )));
        }
        let circbuf = file.sim.circbuf_bytes.unwrap_or(64 << 20);
        if !(1 << 16..=1 << 30).contains(&circbuf) || circbuf % 32 != 0 {
            return Err(ConfigError::Invalid(format!(
                "[sim] circbuf_bytes must be a multiple of 32 between 64 KiB and 1 GiB, got {circbuf}"
            )));
        }
        let realtime = file.realtime.resolve()?;
        let rtsp = file.rtsp.resolve(flags.rtsp)?;
        if rtsp
            .as_ref()
            .is_some_and(|r| r.listen == http && http.port() != 0)
        {
            return Err(ConfigError::Invalid(format!(
                "the RTSP and HTTP servers cannot both listen on {http}"
            )));
        }
        let control_server = file.control.resolve()?;
        let zenoh = file.zenoh.resolve(flags.zenoh)?;
        let record = file.record.resolve(flags.record_root)?;
        let imgsrv_base = flags.imgsrv_base.or(file.http.imgsrv_base);
        if let Some(base) = imgsrv_base {
            if base == 0 || base as usize + ports > u16::MAX as usize + 1 {
                return Err(ConfigError::Invalid(format!(
                    "imgsrv base port must leave room for {ports} ports within 1..=65535, got {base}"
                )));
            }
            if (base as usize..base as usize + ports).contains(&(http.port() as usize)) {
                return Err(ConfigError::Invalid(format!(
                    "imgsrv ports {base}..={} overlap the HTTP port {}",
                    base as usize + ports - 1,
                    http.port()
                )));
            }
        }
        let sim_scene = flags.scene.or(file.sim.scene);
        if sim_scene.as_ref().is_some_and(|s| s.as_os_str().is_empty()) {
            return Err(ConfigError::Invalid("[sim] scene path is empty".into()));
        }
        let sim_world = flags.world.or(file.sim.world).unwrap_or_default();
        if sim_scene.is_some() && sim_world != crate::sim::scene::World::Default {
            return Err(ConfigError::Invalid(format!(
                "[sim] scene (an image) and world = \"{}\" both say what the cameras see: set one",
                sim_world.name()
            )));
        }
        let tileproc = file.tileproc.resolve(flags.tileproc)?;
        let sim_defaults = crate::sim::tileproc::TileProcessorConfig::default();
        let ns_per_task = file
            .sim
            .tileproc_ns_per_task
            .unwrap_or(sim_defaults.ns_per_task);
        if !(1..=100_000_000).contains(&ns_per_task) {
            return Err(ConfigError::Invalid(format!(
                "[sim] tileproc_ns_per_task must be 1..=100000000, got {ns_per_task}"
            )));
        }
        let sim_tileproc = crate::sim::tileproc::TileProcessorConfig {
            present: file.sim.tileproc.unwrap_or(true),
            ns_per_task,
            fault: file.sim.tileproc_fault.unwrap_or_default(),
            fault_after_runs: file.sim.tileproc_fault_after.unwrap_or(0),
        };
        let initial_params = resolve_params(&file.params)?;
        Ok(Settings {
            initial_params,
            tileproc,
            sim_tileproc,
            realtime,
            backend,
            ports,
            fps,
            http,
            rtsp,
            zenoh,
            record,
            control: flags
                .control
                .or(file.control.socket)
                .unwrap_or_else(|| default_control_socket(backend)),
            control_server,
            log_format: flags
                .log_format
                .or(file.log.format)
                .unwrap_or(LogFormat::Text),
            log_level,
            sim_circbuf_bytes: circbuf,
            imgsrv_base,
            metrics: file.http.metrics.unwrap_or(true),
            sim_scene,
            sim_world,
            hw,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_rejected_with_a_line_number() {
        let err = ConfigFile::parse("[daemon]\nports = 2\nfrobnicate = 1\n").unwrap_err();
        assert!(err.starts_with("line 3:"), "{err}");
        assert!(err.contains("frobnicate"), "{err}");
        assert!(!err.contains('\n'));
        assert!(ConfigFile::parse("[nonsense]\n").is_err());
        assert!(ConfigFile::parse("[daemon]\nports = \"four\"\n").is_err());
    }

    #[test]
    fn backend_follows_hardware_section() {
        let sim = Settings::resolve(ConfigFile::default(), Overrides::default()).unwrap();
        assert_eq!(sim.backend, BackendKind::Sim);
        assert_eq!((sim.ports, sim.fps), (4, 30.0));
        let file = ConfigFile::parse("[hw]\nregs = { uio = \"/dev/uio0\", map = 0 }\n").unwrap();
        let hw = Settings::resolve(file, Overrides::default()).unwrap();
        assert_eq!(hw.backend, BackendKind::Hw);
        let forced = Settings::resolve(
            ConfigFile::default(),
            Overrides {
                backend: Some(BackendKind::Hw),
                ..Default::default()
            },
        );
        assert!(forced.unwrap_err().to_string().contains("[hw]"));
    }

    #[test]
    fn ranges_are_checked() {
        for (ports, fps) in [(0, 30.0), (5, 30.0), (4, 0.0), (4, f64::NAN), (4, 1e9)] {
            let r = Settings::resolve(
                ConfigFile::default(),
                Overrides {
                    ports: Some(ports),
                    fps: Some(fps),
                    ..Default::default()
                },
            );
            assert!(r.is_err(), "{ports} {fps}");
        }
        let file = ConfigFile::parse("[hw]\nregs = { phys = 1073741824 }\n").unwrap();
        let err = Settings::resolve(file, Overrides::default()).unwrap_err();
        assert!(err.to_string().contains("size"));
    }

    #[test]
    fn start_up_parameters_are_checked_by_the_table() {
        let file = ConfigFile::parse("[params]\nwoi_width = 1280\nEXPOS = 2000\n").unwrap();
        let settings = Settings::resolve(file, Overrides::default()).unwrap();
        let ids: Vec<_> = settings
            .initial_params
            .iter()
            .map(|&(id, v)| (id, v))
            .collect();
        assert!(
            ids.contains(&(crate::framepars::params::p::WOI_WIDTH, 1280)),
            "{ids:?}"
        );
        assert!(
            ids.contains(&(crate::framepars::params::p::EXPOS, 2000)),
            "{ids:?}"
        );
        for (text, expect) in [
            ("[params]\nTURBO = 1\n", "'TURBO' is not a frame parameter"),
            ("[params]\nACTUAL_WIDTH = 640\n", "ACTUAL_WIDTH is computed"),
            ("[params]\nDCM_HOR = 9\n", "DCM_HOR = 9 is outside"),
        ] {
            let file = ConfigFile::parse(text).unwrap();
            let err = Settings::resolve(file, Overrides::default()).unwrap_err();
            assert!(err.to_string().contains(expect), "{text}: {err}");
        }
        assert!(ConfigFile::parse("[params]\nEXPOS = -1\n").is_err());
        assert!(ConfigFile::parse("[params]\nEXPOS = \"fast\"\n").is_err());
    }

    fn resolve_text(text: &str) -> Result<Settings, String> {
        let file = ConfigFile::parse(text)?;
        Settings::resolve(file, Overrides::default()).map_err(|e| e.to_string())
    }

    #[test]
    fn the_metrics_switch_is_a_boolean() {
        assert!(resolve_text("").unwrap().metrics, "on by default");
        assert!(!resolve_text("[http]\nmetrics = false\n").unwrap().metrics);
        let error = resolve_text("[http]\nmetrics = \"yes\"\n").unwrap_err();
        assert!(error.contains("metrics"), "{error}");
    }

    #[test]
    fn record_settings_are_checked() {
        assert!(
            resolve_text("").unwrap().record.is_none(),
            "off without a root"
        );
        let record = resolve_text(
            "[record]\ndefault_root = \"b\"\nmax_file_mib = 64\nfsync_clusters = 0\nfsync_seconds = 2.5\n[record.roots]\na = \"/tmp/a\"\nb = \"/tmp/b\"\n",
        )
        .unwrap()
        .record
        .expect("on");
        assert_eq!(record.roots[0].0, "b", "the default root first");
        assert_eq!(record.max_file_bytes, 64 << 20);
        assert_eq!(record.fsync_clusters, 0);
        assert_eq!(
            record.fsync_interval,
            Some(std::time::Duration::from_millis(2500))
        );
        for bad in [
            "[record.roots]\nmain = \"relative/dir\"\n",
            "[record.roots]\n\"../x\" = \"/tmp/x\"\n",
            "[record.roots]\n\".hidden\" = \"/tmp/x\"\n",
            "[record]\ndefault_root = \"nope\"\n[record.roots]\na = \"/tmp/a\"\n",
            "[record]\nmax_file_mib = 0\n[record.roots]\na = \"/tmp/a\"\n",
            "[record]\nfsync_clusters = 99999\n[record.roots]\na = \"/tmp/a\"\n",
            "[record]\nfsync_seconds = -1\n[record.roots]\na = \"/tmp/a\"\n",
            "[record]\nfsync = 1\n",
            "[record]\nroots = 5\n",
        ] {
            let e = resolve_text(bad).expect_err(bad);
            assert!(!e.contains('\n') && !e.is_empty(), "{bad}: {e}");
        }
        let flags = Overrides {
            record_root: Some(PathBuf::from("/tmp/flag")),
            ..Overrides::default()
        };
        let settings = Settings::resolve(ConfigFile::default(), flags).unwrap();
        let roots = settings.record.expect("on").roots;
        assert_eq!(roots, [("default".to_string(), PathBuf::from("/tmp/flag"))]);
    }

    #[test]
    fn zenoh_settings_are_checked() {
        assert!(resolve_text("").unwrap().zenoh.is_none(), "off by default");
        let peer = resolve_text(
            "[zenoh]\nenabled = true\nmode = \"peer\"\nlisten = [\"tcp/0.0.0.0:7447\"]\nnamespace = \"/rig1/front\"\ntopics = [\"image\", \"points\"]\nimage_rate = 5\n",
        )
        .unwrap()
        .zenoh
        .expect("on");
        assert_eq!(peer.mode, crate::zenoh_bus::Mode::Peer);
        assert_eq!(
            peer.topic("port0/camera_info"),
            "/rig1/front/port0/camera_info"
        );
        assert_eq!(peer.control_key(), "0/rig1/front/control");
        assert!(peer.topics.image && peer.topics.points && !peer.topics.camera_info);
        assert_eq!(peer.image_rate_hz, Some(5.0));
        assert!(!peer.multicast_scouting);
        let flags = Overrides {
            zenoh: Some("tcp/192.168.0.1:7447".into()),
            ..Overrides::default()
        };
        let client = Settings::resolve(ConfigFile::parse("").unwrap(), flags)
            .unwrap()
            .zenoh
            .expect("--zenoh ENDPOINT turns it on");
        assert_eq!(client.mode, crate::zenoh_bus::Mode::Client);
        assert_eq!(client.connect, ["tcp/192.168.0.1:7447"]);
        for (text, needle) in [
            ("[zenoh]\nenabled = true\n", "connect"),
            ("[zenoh]\nenabled = true\nmode = \"router\"\n", "router"),
            (
                "[zenoh]\nenabled = true\nconnect = [\"udp/1.2.3.4:7447\"]\n",
                "udp/1.2.3.4:7447",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/nowhere\"]\n",
                "tcp/nowhere",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\nlisten = [\"tcp/b:2\"]\n",
                "listen",
            ),
            ("[zenoh]\nenabled = true\nmode = \"peer\"\n", "peer"),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\ndomain = 300\n",
                "domain",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\nnamespace = \"camd\"\n",
                "namespace",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\nnode = \"my-cam\"\n",
                "my-cam",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\ntopics = [\"video\"]\n",
                "video",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\nimage_rate = 0\n",
                "image_rate",
            ),
            (
                "[zenoh]\nenabled = true\nconnect = [\"tcp/a:1\"]\nmin_strength = 2\n",
                "min_strength",
            ),
            ("[zenoh]\nenabeld = true\n", "enabeld"),
        ] {
            let error = resolve_text(text).expect_err(text);
            assert!(error.contains(needle), "{text}: {error}");
            assert!(!error.contains('\n'), "one line: {error}");
        }
    }

    #[test]
    fn rtsp_settings_are_checked() {
        let default = resolve_text("").unwrap().rtsp.expect("on by default");
        assert!(default.while_compressing);
        assert_eq!(default.max_sessions, crate::rtsp::DEFAULT_MAX_SESSIONS);
        let set = resolve_text("[rtsp]\nwhile_compressing = false\nmax_sessions = 8\n")
            .unwrap()
            .rtsp
            .unwrap();
        assert_eq!((set.while_compressing, set.max_sessions), (false, 8));
        assert!(
            resolve_text("[rtsp]\nenabled = false\n")
                .unwrap()
                .rtsp
                .is_none()
        );
        for (text, says) in [
            ("[rtsp]\nwhile_compressing = \"yes\"\n", "while_compressing"),
            ("[rtsp]\nmax_sessions = 0\n", "max_sessions"),
            ("[rtsp]\nsession_timeout = 0\n", "session_timeout"),
            ("[rtsp]\nlisten = \"nowhere\"\n", "nowhere"),
        ] {
            let err = resolve_text(text).unwrap_err();
            assert!(err.contains(says) && !err.contains('\n'), "{text}: {err}");
        }
    }

    #[test]
    fn control_settings_are_checked() {
        let ok = resolve_text("[control]\ntcp = \"127.0.0.1:0\"\ntoken = \"0123456789abcdef\"\n")
            .unwrap();
        assert_eq!(ok.control_server.token.as_deref(), Some("0123456789abcdef"));
        assert!(
            resolve_text("[control]\ntcp = \"127.0.0.1:0\"\n")
                .unwrap_err()
                .contains("token")
        );
        assert!(
            resolve_text("[control]\ntoken = \"short\"\n")
                .unwrap_err()
                .contains("token")
        );
        assert!(
            resolve_text("[control]\ntcp = \"nowhere\"\ntoken = \"0123456789abcdef\"\n").is_err()
        );
        assert!(
            resolve_text("[control]\nmax_clients = 0\n")
                .unwrap_err()
                .contains("max_clients")
        );
        assert!(
            resolve_text("[control]\nevent_queue = 1\n")
                .unwrap_err()
                .contains("event_queue")
        );
        assert!(resolve_text("[control]\nsockets = \"x\"\n").is_err());
        let defaults = resolve_text("").unwrap().control_server;
        assert_eq!(defaults.tcp, None);
        assert_eq!(defaults.max_clients, crate::config::DEFAULT_CONTROL_CLIENTS);
    }
}
