//! The RTSP 1.0 server (RFC 2326): every port as `rtsp://camera:8554/ports/N`, its frames as
//! RTP/JPEG (RFC 2435) over TCP (interleaved) or UDP unicast, with RTCP sender reports that
//! map the camera's capture time to the RTP clock.
//!
//! A sibling of `http/` over the image domain: a stream follows the port's frames as they land
//! (`images::early`) and as they complete (the image path's `watch`, the same fan-out MJPEG
//! reads), so the frame and image threads never wait on an RTSP client. Each connection's
//! queue is bounded and a frame starts only when it has room: a slow client skips whole
//! frames, never single packets.
//!
//! - [`rtp`]: the RTP/JPEG packetizer and the RTCP packets;
//! - [`session`]: one client connection — requests parsed with `rtsp-types`, answered in
//!   order, media interleaved on the same connection;
//! - [`stream`]: one playing stream — frames → packets → the connection or UDP sockets;
//! - [`wire`]: what a client's bytes mean (the next message, URL, session, transport), pure;
//! - this file: settings, the listener, the session table, limits and time-outs.

pub mod rtp;
pub(crate) mod session;
pub(crate) mod stream;
pub mod wire;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use thiserror::Error;
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;

use crate::api::tally::RequestTally;
use crate::images::ImageService;

pub const DEFAULT_PORT: u16 = 8554;
pub const DEFAULT_MAX_SESSIONS: usize = 64;
pub const MAX_SESSIONS_LIMIT: usize = 1024;
pub const DEFAULT_SESSION_TIMEOUT: Duration = Duration::from_secs(60);
/// Connections open at once; one more is answered 503 and closed.
pub const MAX_CONNECTIONS: usize = 256;

/// What the RTSP server runs with (`[rtsp]` in camd.toml, `--rtsp`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtspSettings {
    pub listen: SocketAddr,
    /// Sessions set up at once (all clients together); one more SETUP is answered 503.
    pub max_sessions: usize,
    /// A UDP session without a request or an RTCP report for this long ends.
    pub session_timeout: Duration,
    /// Frames go out while the compressor writes them (`images::early`), finished once
    /// complete; `false`: each frame goes whole once complete.
    pub while_compressing: bool,
}

#[derive(Debug, Error)]
pub enum RtspError {
    #[error("cannot listen for RTSP on {addr}: {source}")]
    Listen {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// Everything the connections and streams share.
pub(crate) struct Shared {
    pub images: Arc<ImageService>,
    pub settings: RtspSettings,
    pub sessions: Mutex<HashMap<String, SessionEntry>>,
    pub connections: AtomicUsize,
    /// Requests answered, by method and status.
    pub requests: RequestTally,
    /// True once the server stops: every connection and stream ends.
    pub stopping: watch::Receiver<bool>,
}

/// Resolves once the server stops.
pub(crate) async fn stopped(mut stopping: watch::Receiver<bool>) {
    let _ = stopping.wait_for(|&s| s).await;
}

impl crate::api::ServerCounts for Shared {
    fn connections(&self) -> usize {
        self.connections.load(Ordering::Relaxed)
    }
    fn sessions(&self) -> Option<usize> {
        Some(self.sessions().len())
    }
    fn requests(&self) -> Option<&RequestTally> {
        Some(&self.requests)
    }
}

impl Shared {
    pub fn sessions(&self) -> std::sync::MutexGuard<'_, HashMap<String, SessionEntry>> {
        // A panic elsewhere while holding the table leaves it consistent (entries are whole).
        self.sessions.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Ends session `id` (its stream, if playing, sends BYE); whether it existed.
    pub fn end_session(&self, id: &str) -> bool {
        let entry = self.sessions().remove(id);
        match entry {
            Some(mut entry) => {
                entry.stop_stream();
                true
            }
            None => false,
        }
    }
}

/// How a session's media travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Delivery {
    /// On the RTSP connection `connection`, RTP on channel `rtp`, RTCP on `rtp + 1`.
    Interleaved { connection: u64, rtp: u8 },
    /// UDP from the server's `server` ports to the client's (RTP, RTCP).
    Udp {
        client: (SocketAddr, SocketAddr),
        server: (u16, u16),
    },
}

/// One session of the table.
pub(crate) struct SessionEntry {
    pub port: usize,
    pub delivery: Delivery,
    pub ssrc: u32,
    /// The sequence number the next packet gets.
    pub next_seq: u16,
    pub last_seen: Instant,
    /// A UDP session's sockets (its streams send from them).
    pub udp: Option<Arc<stream::UdpPair>>,
    /// The playing stream: its stop signal.
    pub playing: Option<oneshot::Sender<()>>,
}

impl SessionEntry {
    pub fn stop_stream(&mut self) {
        if let Some(stop) = self.playing.take() {
            let _ = stop.send(());
        }
    }
}

/// The running RTSP server.
pub struct RtspServer {
    local: SocketAddr,
    stop: watch::Sender<bool>,
    accept: JoinHandle<()>,
    reaper: JoinHandle<()>,
    shared: Arc<Shared>,
}

/// The RTSP listener on `addr` (port 0 picks a free one).
pub async fn bind(addr: SocketAddr) -> Result<TcpListener, RtspError> {
    TcpListener::bind(addr)
        .await
        .map_err(|source| RtspError::Listen { addr, source })
}

impl RtspServer {
    /// Serves `listener` until [`RtspServer::stop`]; call inside the tokio runtime.
    pub fn start(
        listener: TcpListener,
        settings: RtspSettings,
        images: Arc<ImageService>,
    ) -> std::io::Result<RtspServer> {
        let local = listener.local_addr()?;
        let (stop, stopping) = watch::channel(false);
        let shared = Arc::new(Shared {
            images,
            settings,
            sessions: Mutex::new(HashMap::new()),
            connections: AtomicUsize::new(0),
            requests: RequestTally::new(["method", "status"]),
            stopping,
        });
        let accept = tokio::spawn(accept_loop(listener, shared.clone()));
        let reaper = tokio::spawn(reap_idle_sessions(shared.clone()));
        Ok(RtspServer {
            local,
            stop,
            accept,
            reaper,
            shared,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Sessions set up now.
    pub fn sessions(&self) -> usize {
        self.shared.sessions().len()
    }

    /// Its connection and session counts, for `/metrics`.
    pub fn counts(&self) -> Arc<dyn crate::api::ServerCounts> {
        self.shared.clone()
    }

    /// Stops accepting, ends every session (BYE to each playing client) and connection.
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        let _ = self.accept.await;
        self.reaper.abort();
        let ids: Vec<String> = self.shared.sessions().keys().cloned().collect();
        for id in ids {
            self.shared.end_session(&id);
        }
        // Connections see `stopping` and close; wait for them a little, never for a client.
        let deadline = Instant::now() + Duration::from_secs(2);
        while self.shared.connections.load(Ordering::Acquire) > 0 && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

async fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    let stop = stopped(shared.stopping.clone());
    tokio::pin!(stop);
    let mut next_id = 0u64;
    loop {
        let accepted = tokio::select! {
            () = &mut stop => return,
            accepted = listener.accept() => accepted,
        };
        let (socket, peer) = match accepted {
            Ok(pair) => pair,
            Err(e) => {
                // Out of descriptors and the like: wait a moment rather than spin.
                tracing::warn!(error = %e, "RTSP accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let _ = socket.set_nodelay(true);
        next_id += 1;
        let open = shared.connections.fetch_add(1, Ordering::AcqRel);
        let shared = shared.clone();
        let id = next_id;
        tokio::spawn(async move {
            // Gives the place back however the connection ends (a panic included).
            let _open = OpenConnection(shared.clone());
            if open >= MAX_CONNECTIONS {
                session::refuse(socket).await;
            } else {
                session::serve(shared, socket, peer, id).await;
            }
        });
    }
}

/// One of the connections counted in [`Shared::connections`], for as long as it lives.
struct OpenConnection(Arc<Shared>);

impl Drop for OpenConnection {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Ends UDP sessions that neither asked anything nor sent RTCP within the time-out (an
/// interleaved session lives as long as its connection).
async fn reap_idle_sessions(shared: Arc<Shared>) {
    let every = (shared.settings.session_timeout / 4).max(Duration::from_millis(100));
    loop {
        tokio::time::sleep(every).await;
        let idle: Vec<String> = shared
            .sessions()
            .iter()
            .filter(|(_, s)| {
                matches!(s.delivery, Delivery::Udp { .. })
                    && s.last_seen.elapsed() > shared.settings.session_timeout
            })
            .map(|(id, _)| id.clone())
            .collect();
        for id in idle {
            tracing::info!(session = %id, "RTSP session timed out");
            shared.end_session(&id);
        }
    }
}
