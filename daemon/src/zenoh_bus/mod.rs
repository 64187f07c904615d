//! camd on Zenoh: every port's JPEGs and calibration, the DSI's disparities and points as
//! ROS 2 topics that rmw_zenoh nodes receive natively (keys, attachments and liveliness tokens
//! from [`crate::ros2`]), and the control protocol as a queryable. A sibling of `http/` and
//! `control/` over the image domain, the tile processor and the camera API.
//!
//! - [`publish`]: one ROS 2 publisher (key, token, GID, attachment, counters, rate limit);
//! - [`frames`]: the tasks that turn frames and DSIs into messages;
//! - [`control`]: the control queryable;
//! - this file: settings, the session, the node, start and stop, the status.
//!
//! The tasks run on a runtime of their own and read the image path's and the tile processor's
//! newest-value `watch`es, so nothing here can hold up the frame, image or tile-processor
//! threads; puts are best-effort with congestion control `Drop`, so a slow subscriber or link
//! loses samples rather than slowing camd.

pub mod control;
pub mod frames;
pub mod publish;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::Serialize;
use serde_json::Value;
use thiserror::Error;
use tokio::runtime::Handle;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;

use crate::api::CameraLink;
use crate::images::ImageService;
use crate::ros2::camera_info::Calibration;
use crate::ros2::msgs::{CameraInfo, CompressedImage, DisparityImage, PointCloud2};
use crate::ros2::rmw::Node;
use crate::tileproc::geometry::Rig;
use crate::tileproc::live::{DsiFrame, LiveProcessor};
use publish::{RateLimit, RosPublisher, TopicReport};

/// How camd joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Connects to a router (e.g. the robot's `rmw_zenohd`) and reaches everyone through it.
    Client,
    /// Talks to other peers directly: those it connects to and those that connect to it.
    Peer,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Client => "client",
            Mode::Peer => "peer",
        }
    }
}

/// Which topics are published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicChoice {
    pub image: bool,
    pub camera_info: bool,
    pub disparity: bool,
    pub points: bool,
}

impl TopicChoice {
    pub const ALL: TopicChoice = TopicChoice {
        image: true,
        camera_info: true,
        disparity: true,
        points: true,
    };
    /// The names `[zenoh] topics` takes.
    pub const NAMES: [&'static str; 4] = ["image", "camera_info", "disparity", "points"];
}

/// What the Zenoh subsystem runs with (`[zenoh]` in camd.toml, `--zenoh`).
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/192.168.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on (peer mode).
    pub listen: Vec<String>,
    /// Multicast scouting (off by default on the camera: the network is configured).
    pub multicast_scouting: bool,
    /// The ROS domain id.
    pub domain: u32,
    /// The ROS namespace of the node and its topics, e.g. `/camd`.
    pub namespace: String,
    /// The ROS node name; also the prefix of the frame ids.
    pub node: String,
    pub topics: TopicChoice,
    /// Images (and camera_info) per second and port at most; `None`: every frame.
    pub image_rate_hz: Option<f64>,
    /// DSIs (disparity and points) per second at most; `None`: every DSI.
    pub dsi_rate_hz: Option<f64>,
    /// Points weaker than this are left out of the cloud; `None`: the DSI's own threshold.
    pub min_strength: Option<f32>,
    /// The control queryable.
    pub control: bool,
}

impl ZenohSettings {
    /// `namespace` + `rest`, e.g. `/camd` + `port0/camera_info`.
    pub fn topic(&self, rest: &str) -> String {
        format!("{}/{rest}", self.namespace.trim_end_matches('/'))
    }

    /// The control queryable's key: `<domain>/<namespace>/control`.
    pub fn control_key(&self) -> String {
        match self.namespace.trim_matches('/') {
            "" => format!("{}/control", self.domain),
            namespace => format!("{}/{namespace}/control", self.domain),
        }
    }

    /// The Zenoh configuration of the session.
    fn config(&self) -> Result<zenoh::Config, String> {
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| format!("{key}: {e}"))
        };
        set(&mut config, "mode", json(self.mode.as_str()))?;
        set(&mut config, "connect/endpoints", json(&self.connect))?;
        if self.mode == Mode::Peer {
            set(&mut config, "listen/endpoints", json(&self.listen))?;
        }
        // A peer starts while the peers it connects to are not up yet and keeps trying; a
        // client's open (in the background) waits for its router as long as it takes.
        set(&mut config, "connect/exit_on_failure", "false".into())?;
        let timeout = if self.mode == Mode::Client { "-1" } else { "0" };
        set(&mut config, "connect/timeout_ms", timeout.into())?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            json(&self.multicast_scouting),
        )?;
        // Room for a few frames' fragments in the images' priority queue (16 batches of up to
        // 64 KiB, Zenoh's most; its default 2 holds less than one JPEG): a subscriber that is
        // slow for a moment loses nothing, one that stays slow loses samples, never slows camd.
        set(
            &mut config,
            "transport/link/tx/queue/size/data_low",
            "16".into(),
        )?;
        Ok(config)
    }
}

/// Resolves once the subsystem stops.
async fn stopped(mut stop: watch::Receiver<bool>) {
    let _ = stop.wait_for(|&s| s).await;
}

/// A value as JSON text (what `insert_json5` takes).
fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

#[derive(Debug, Error)]
pub enum ZenohError {
    #[error("[zenoh] configuration: {0}")]
    Config(String),
    #[error("cannot open the Zenoh session: {0}")]
    Open(String),
    #[error("cannot declare {what} on Zenoh: {message}")]
    Declare { what: String, message: String },
}

fn declare_error(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> ZenohError {
    let what = what.into();
    move |e| ZenohError::Declare {
        what,
        message: e.to_string(),
    }
}

/// The session's state for the status.
#[derive(Debug, Default, Clone, Serialize)]
struct Links {
    routers: Vec<String>,
    peers: Vec<String>,
}

/// What an open session has declared and runs.
struct Running {
    session: Session,
    zid: String,
    node_token_key: String,
    _node_token: LivelinessToken,
    topics: Vec<Arc<publish::TopicStats>>,
    control: Option<Arc<control::ControlStats>>,
    links: Arc<Mutex<Links>>,
    tasks: Vec<JoinHandle<()>>,
}

/// Where the subsystem is.
enum State {
    /// A client waits for its router (camd runs meanwhile; Zenoh retries).
    Connecting,
    Open(Running),
    /// The session opened but a declaration failed (logged).
    Failed(String),
    Stopped,
}

/// The Zenoh subsystem.
pub struct ZenohBus {
    settings: ZenohSettings,
    state: Arc<Mutex<State>>,
    stop: watch::Sender<bool>,
    /// A client's background open, until it ends.
    opener: Mutex<Option<JoinHandle<()>>>,
    /// The subsystem's own runtime, until it stops.
    runtime: Mutex<Option<tokio::runtime::Runtime>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// How often the status's list of connected routers and peers is refreshed.
const LINKS_REFRESH: Duration = Duration::from_millis(500);

/// What the subsystem publishes from and answers with.
pub struct Sources {
    pub images: Arc<ImageService>,
    pub live: Option<Arc<LiveProcessor>>,
    /// The rig on the full sensor: the ports' calibrations.
    pub rig: Rig,
    pub link: Arc<CameraLink>,
    /// `[control] token`.
    pub token: Option<String>,
    /// The recorder, if recording is on (for `record_*` over the control queryable).
    pub record: Option<Arc<dyn crate::api::RecordControl>>,
}

impl ZenohBus {
    /// Starts the subsystem. A peer opens its session now (an endpoint it cannot listen on
    /// is the error); a client opens it in the background, so that the camera runs while the
    /// robot's router is not up yet, and Zenoh retries until it is.
    ///
    /// Everything runs on a runtime of its own (one worker, `camd-zenoh`): a put that Zenoh
    /// makes wait for room for a large sample's fragments (up to 50 ms under congestion)
    /// holds up only other puts, never camd's servers. Not to be called from async code.
    pub fn start(settings: ZenohSettings, sources: Sources) -> Result<ZenohBus, ZenohError> {
        let config = settings.config().map_err(ZenohError::Config)?;
        let own = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("camd-zenoh")
            .enable_all()
            .build()
            .map_err(|e| ZenohError::Open(format!("cannot start its runtime: {e}")))?;
        let runtime = own.handle().clone();
        let (stop, stopping) = watch::channel(false);
        let bus = ZenohBus {
            settings: settings.clone(),
            state: Arc::new(Mutex::new(State::Connecting)),
            stop,
            opener: Mutex::new(None),
            runtime: Mutex::new(Some(own)),
        };
        match settings.mode {
            Mode::Peer => {
                let (opened, open_result) = std::sync::mpsc::channel();
                runtime.clone().spawn(async move {
                    let _ = opened.send(open(config, &settings, sources, &runtime, stopping).await);
                });
                let running = open_result
                    .recv()
                    .map_err(|_| ZenohError::Open("its runtime stopped".into()))??;
                tracing::info!(zid = running.zid, mode = "peer", "Zenoh session open");
                *lock(&bus.state) = State::Open(running);
            }
            Mode::Client => {
                let state = bus.state.clone();
                let opener = runtime.clone().spawn(async move {
                    let opened = open(config, &settings, sources, &runtime, stopping).await;
                    let mut state = lock(&state);
                    if matches!(*state, State::Stopped) {
                        return;
                    }
                    *state = match opened {
                        Ok(running) => {
                            tracing::info!(
                                zid = running.zid,
                                mode = "client",
                                "Zenoh session open"
                            );
                            State::Open(running)
                        }
                        Err(e) => {
                            tracing::error!(error = %e, "Zenoh");
                            State::Failed(e.to_string())
                        }
                    };
                });
                *lock(&bus.opener) = Some(opener);
            }
        }
        Ok(bus)
    }
}

/// Declares the node's publishers, each with the next entity id, and keeps their counters.
struct Declarer<'a> {
    session: &'a Session,
    node: &'a Node,
    last_entity: u32,
    topics: Vec<Arc<publish::TopicStats>>,
}

impl Declarer<'_> {
    async fn publisher<M: crate::ros2::msgs::Message>(
        &mut self,
        topic: String,
    ) -> Result<RosPublisher, ZenohError> {
        self.last_entity += 1;
        let publisher =
            RosPublisher::declare::<M>(self.session, self.node, self.last_entity, &topic)
                .await
                .map_err(declare_error(topic))?;
        self.topics.push(publisher.stats.clone());
        Ok(publisher)
    }
}

/// Opens the session and declares the node, its publishers and the queryable; starts their
/// tasks on `runtime`.
async fn open(
    config: zenoh::Config,
    settings: &ZenohSettings,
    sources: Sources,
    runtime: &Handle,
    stopping: watch::Receiver<bool>,
) -> Result<Running, ZenohError> {
    let session = zenoh::open(config)
        .await
        .map_err(|e| ZenohError::Open(e.to_string()))?;
    let zid = session.zid().to_string();
    let node = Node {
        domain: settings.domain,
        zid: zid.clone(),
        id: 0,
        enclave: "/".into(),
        namespace: settings.namespace.clone(),
        name: settings.node.clone(),
    };
    let node_token_key = node.token();
    let node_token = session
        .liveliness()
        .declare_token(node_token_key.clone())
        .await
        .map_err(declare_error("the node's liveliness token"))?;
    let mut declare = Declarer {
        session: &session,
        node: &node,
        last_entity: 0,
        topics: Vec::new(),
    };
    let mut tasks = Vec::new();
    let choice = settings.topics;
    for port in 0..sources.images.stores.len() {
        let (Some(newest), Some(store)) = (
            sources.images.hub.subscribe(port),
            sources.images.store(port).cloned(),
        ) else {
            continue;
        };
        let image = match choice.image {
            true => Some(
                declare
                    .publisher::<CompressedImage>(
                        settings.topic(&format!("port{port}/image/compressed")),
                    )
                    .await?,
            ),
            false => None,
        };
        let camera_info = match Calibration::of(&sources.rig, port) {
            Some(calibration) if choice.camera_info => {
                let topic = settings.topic(&format!("port{port}/camera_info"));
                Some((declare.publisher::<CameraInfo>(topic).await?, calibration))
            }
            _ => None,
        };
        if image.is_none() && camera_info.is_none() {
            continue;
        }
        let port_topics = frames::PortTopics {
            port,
            image,
            camera_info,
            frame_id: format!("{}_port{port}_optical_frame", settings.node),
            limit: RateLimit::new(settings.image_rate_hz),
        };
        tasks.push(runtime.spawn(frames::publish_port(
            port_topics,
            newest,
            store,
            stopping.clone(),
        )));
    }
    if let Some(live) = sources
        .live
        .as_ref()
        .filter(|_| choice.disparity || choice.points)
    {
        let disparity = match choice.disparity {
            true => Some(
                declare
                    .publisher::<DisparityImage>(settings.topic("disparity"))
                    .await?,
            ),
            false => None,
        };
        let points = match choice.points {
            true => Some(
                declare
                    .publisher::<PointCloud2>(settings.topic("points"))
                    .await?,
            ),
            false => None,
        };
        let dsi_topics = frames::DsiTopics {
            disparity,
            points,
            frame_id: format!("{}_rig", settings.node),
            min_strength: settings.min_strength,
            limit: RateLimit::new(settings.dsi_rate_hz),
        };
        let (dsi_sender, dsis) = watch::channel::<Option<Arc<DsiFrame>>>(None);
        // Called on the tile-processor thread: `send_replace` never waits.
        live.subscribe(move |dsi| {
            dsi_sender.send_replace(Some(dsi.clone()));
        });
        tasks.push(runtime.spawn(frames::publish_dsi(
            dsi_topics,
            dsis,
            sources.images.clone(),
            stopping.clone(),
        )));
    }
    let topics = declare.topics;
    let control = if settings.control {
        let key = settings.control_key();
        let queryable = session
            .declare_queryable(key.clone())
            .await
            .map_err(declare_error(format!("the control queryable {key}")))?;
        let stats = Arc::new(control::ControlStats::default());
        let service = Arc::new(control::ControlService {
            link: sources.link.clone(),
            token: sources.token.clone(),
            stats: stats.clone(),
            record: sources.record.clone(),
        });
        tasks.push(runtime.spawn(control::serve(queryable, service, stopping.clone())));
        Some(stats)
    } else {
        None
    };
    let links = Arc::new(Mutex::new(Links::default()));
    tasks.push(runtime.spawn(refresh_links(
        session.clone(),
        links.clone(),
        stopping.clone(),
    )));
    Ok(Running {
        session,
        zid,
        node_token_key,
        _node_token: node_token,
        topics,
        control,
        links,
        tasks,
    })
}

impl ZenohBus {
    /// Stops the tasks, undeclares everything and closes the session.
    pub async fn stop(&self) {
        let _ = self.stop.send(true);
        let opener = lock(&self.opener).take();
        if let Some(opener) = opener {
            opener.abort();
            let _ = opener.await;
        }
        let state = std::mem::replace(&mut *lock(&self.state), State::Stopped);
        if let State::Open(running) = state {
            for task in running.tasks {
                let _ = task.await;
            }
            if let Err(e) = running.session.close().await {
                tracing::warn!(error = %e, "closing the Zenoh session");
            }
        }
        let runtime = lock(&self.runtime).take();
        if let Some(runtime) = runtime {
            // Called from async code, where a runtime may not be dropped in place.
            runtime.shutdown_background();
        }
    }

    /// The subsystem's state for `/api/v1/status`.
    pub fn status(&self) -> ZenohStatus {
        let state = lock(&self.state);
        let mut status = ZenohStatus {
            state: "connecting",
            error: None,
            mode: self.settings.mode,
            zid: None,
            domain: self.settings.domain,
            node: None,
            connect: self.settings.connect.clone(),
            listen: self.settings.listen.clone(),
            routers: Vec::new(),
            peers: Vec::new(),
            topics: Vec::new(),
            control: None,
        };
        match &*state {
            State::Connecting => {}
            State::Failed(e) => {
                status.state = "failed";
                status.error = Some(e.clone());
            }
            State::Stopped => status.state = "stopped",
            State::Open(running) => {
                let links = lock(&running.links).clone();
                status.state = "open";
                status.zid = Some(running.zid.clone());
                status.node = Some(running.node_token_key.clone());
                status.routers = links.routers;
                status.peers = links.peers;
                status.topics = running.topics.iter().map(|t| t.report()).collect();
                status.control = running.control.as_ref().map(|stats| ControlReport {
                    key: self.settings.control_key(),
                    queries: stats.queries.load(std::sync::atomic::Ordering::Relaxed),
                    refused: stats.refused.load(std::sync::atomic::Ordering::Relaxed),
                });
            }
        }
        status
    }
}

/// `zenoh` in `/api/v1/status`.
#[derive(Debug, Clone, Serialize)]
pub struct ZenohStatus {
    /// `connecting` (a client waiting for its router), `open`, `failed` or `stopped`.
    pub state: &'static str,
    pub error: Option<String>,
    pub mode: Mode,
    pub zid: Option<String>,
    pub domain: u32,
    /// The node's liveliness token.
    pub node: Option<String>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// Routers and peers connected now (their Zenoh ids).
    pub routers: Vec<String>,
    pub peers: Vec<String>,
    pub topics: Vec<TopicReport>,
    pub control: Option<ControlReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ControlReport {
    pub key: String,
    pub queries: u64,
    pub refused: u64,
}

impl crate::api::StatusSource for ZenohBus {
    fn status(&self) -> Value {
        serde_json::to_value(ZenohBus::status(self)).unwrap_or_default()
    }
}

async fn refresh_links(session: Session, links: Arc<Mutex<Links>>, stop: watch::Receiver<bool>) {
    loop {
        let routers = session
            .info()
            .routers_zid()
            .await
            .map(|z| z.to_string())
            .collect();
        let peers = session
            .info()
            .peers_zid()
            .await
            .map(|z| z.to_string())
            .collect();
        *links.lock().unwrap_or_else(|e| e.into_inner()) = Links { routers, peers };
        tokio::select! {
            _ = tokio::time::sleep(LINKS_REFRESH) => {}
            () = stopped(stop.clone()) => return,
        }
    }
}
