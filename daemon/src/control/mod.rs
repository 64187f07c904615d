//! The control socket: frame-accurate scripting of the camera over newline-delimited JSON.
//!
//! - [`server`]: connections — line framing, pipelining, waits, subscriptions, back-pressure;
//! - [`client`]: a small blocking client (used by `camctl`, the tests and the benchmark).
//!
//! The server listens on a Unix-domain socket (created with mode 0660; on the camera in the
//! service's runtime directory `/run/camd`) and, if configured, on TCP, where every request
//! must carry the configured token. It holds no camera logic: requests are parsed by
//! [`crate::api::protocol`] and executed by [`crate::api::ops`], which the HTTP parameter
//! routes share. docs/control-protocol.md specifies the protocol.

pub mod client;
pub mod server;

use std::net::SocketAddr;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Duration;

use thiserror::Error;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, UnixListener};
use tokio::sync::{Semaphore, watch};
use tokio::task::JoinSet;

use crate::api::CameraLink;
use crate::api::RecordControl;
use crate::api::tally::RequestTally;
use crate::images::ImageService;
use server::Transport;

/// Mode of the socket file: the daemon's user and group may connect, nobody else.
pub const SOCKET_MODE: u32 = 0o660;
/// Connections refused for being over the limit that may still be saying so at once.
const MAX_REFUSING: usize = 64;
const REFUSAL_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Debug, Error)]
pub enum ControlError {
    #[error("control socket {path}: {message}")]
    Socket { path: PathBuf, message: String },
    #[error("control TCP address {addr}: {source}")]
    Tcp {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// Resolved control-server settings (the socket path is the configuration's `control`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlSettings {
    pub tcp: Option<SocketAddr>,
    pub token: Option<String>,
    pub max_clients: usize,
    pub event_queue: usize,
}

/// What every connection shares.
pub struct Shared {
    pub link: Arc<CameraLink>,
    pub images: Option<Arc<ImageService>>,
    /// The recorder, if recording is on.
    pub record: Option<Arc<dyn RecordControl>>,
    pub settings: ControlSettings,
    clients: Arc<Semaphore>,
    refusing: Arc<Semaphore>,
    /// Requests answered, by op and code.
    pub requests: RequestTally,
    pub events_skipped: AtomicU64,
}

impl Shared {
    pub fn clients_connected(&self) -> usize {
        self.settings.max_clients - self.clients.available_permits()
    }
}

impl crate::api::ServerCounts for Shared {
    fn connections(&self) -> usize {
        self.clients_connected()
    }
    fn requests(&self) -> Option<&RequestTally> {
        Some(&self.requests)
    }
}

/// The socket file this server created, removed on stop only if it is still the same file.
struct SocketFile {
    path: PathBuf,
    dev: u64,
    ino: u64,
}

impl SocketFile {
    fn remove(&self) {
        if let Ok(meta) = std::fs::symlink_metadata(&self.path) {
            if meta.dev() == self.dev && meta.ino() == self.ino {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }
}

fn socket_error(path: &Path, message: impl Into<String>) -> ControlError {
    ControlError::Socket {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Creates the listening socket at `path` with mode 0660 — bound under a temporary name,
/// given its mode, then renamed into place, so no client ever sees it with other permissions.
/// A stale socket left by a crashed daemon is replaced; a live one (another daemon answers) or
/// a file that is not a socket is an error.
fn bind_unix(path: &Path) -> Result<(UnixListener, SocketFile), ControlError> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => {
            if std::os::unix::net::UnixStream::connect(path).is_ok() {
                return Err(socket_error(
                    path,
                    "another process is listening on it (is camd already running?)",
                ));
            }
            std::fs::remove_file(path)
                .map_err(|e| socket_error(path, format!("cannot remove the stale socket: {e}")))?;
        }
        Ok(_) => {
            return Err(socket_error(path, "exists and is not a socket"));
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(socket_error(path, e.to_string())),
    }
    let name = path
        .file_name()
        .ok_or_else(|| socket_error(path, "is not a file path"))?;
    let mut temporary_name = std::ffi::OsString::from(".");
    temporary_name.push(name);
    temporary_name.push(format!(".{}.tmp", std::process::id()));
    let temporary = path.with_file_name(temporary_name);
    let _ = std::fs::remove_file(&temporary);
    let listener = std::os::unix::net::UnixListener::bind(&temporary)
        .map_err(|e| socket_error(path, format!("cannot bind: {e}")))?;
    let placed = std::fs::set_permissions(&temporary, std::fs::Permissions::from_mode(SOCKET_MODE))
        .and_then(|()| std::fs::rename(&temporary, path));
    if let Err(e) = placed {
        let _ = std::fs::remove_file(&temporary);
        return Err(socket_error(path, format!("cannot create: {e}")));
    }
    let meta = std::fs::symlink_metadata(path).map_err(|e| socket_error(path, e.to_string()))?;
    let file = SocketFile {
        path: path.to_path_buf(),
        dev: meta.dev(),
        ino: meta.ino(),
    };
    let listener = listener
        .set_nonblocking(true)
        .and_then(|()| UnixListener::from_std(listener))
        .map_err(|e| {
            file.remove();
            socket_error(path, e.to_string())
        })?;
    Ok((listener, file))
}

enum Listener {
    Unix(UnixListener),
    Tcp(TcpListener),
}

/// The running control server.
pub struct ControlServer {
    shared: Arc<Shared>,
    socket: SocketFile,
    tcp_addr: Option<SocketAddr>,
    stop: watch::Sender<bool>,
    accept_tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl ControlServer {
    /// Its connection and request counts, for `/metrics`.
    pub fn counts(&self) -> Arc<dyn crate::api::ServerCounts> {
        self.shared.clone()
    }

    /// Binds the Unix socket (and the TCP address, if configured) and starts accepting.
    pub async fn start(
        path: &Path,
        settings: &ControlSettings,
        link: Arc<CameraLink>,
        images: Option<Arc<ImageService>>,
        record: Option<Arc<dyn RecordControl>>,
    ) -> Result<Self, ControlError> {
        let (unix, socket) = bind_unix(path)?;
        let tcp = match settings.tcp {
            None => None,
            Some(addr) => match TcpListener::bind(addr).await {
                Ok(listener) => Some(listener),
                Err(source) => {
                    socket.remove();
                    return Err(ControlError::Tcp { addr, source });
                }
            },
        };
        let tcp_addr = tcp.as_ref().and_then(|l| l.local_addr().ok());
        // `status` reports the address actually bound (port 0 in the config picks one).
        let mut settings = settings.clone();
        if tcp_addr.is_some() {
            settings.tcp = tcp_addr;
        }
        let clients = Arc::new(Semaphore::new(settings.max_clients));
        let shared = Arc::new(Shared {
            link,
            images,
            record,
            settings,
            clients,
            refusing: Arc::new(Semaphore::new(MAX_REFUSING)),
            requests: RequestTally::new(["op", "code"]),
            events_skipped: AtomicU64::new(0),
        });
        let (stop, stopped) = watch::channel(false);
        let mut accept_tasks = vec![tokio::spawn(accept_loop(
            Listener::Unix(unix),
            shared.clone(),
            stopped.clone(),
        ))];
        if let Some(tcp) = tcp {
            accept_tasks.push(tokio::spawn(accept_loop(
                Listener::Tcp(tcp),
                shared.clone(),
                stopped,
            )));
        }
        Ok(ControlServer {
            shared,
            socket,
            tcp_addr,
            stop,
            accept_tasks,
        })
    }

    pub fn socket_path(&self) -> &Path {
        &self.socket.path
    }

    /// The TCP address actually bound (port 0 in the config picks a free one).
    pub fn tcp_addr(&self) -> Option<SocketAddr> {
        self.tcp_addr
    }

    pub fn clients(&self) -> usize {
        self.shared.clients_connected()
    }

    /// Stops accepting, closes every connection and removes the socket file.
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        for task in self.accept_tasks {
            let _ = task.await;
        }
        self.socket.remove();
    }
}

async fn accept_loop(listener: Listener, shared: Arc<Shared>, mut stop: watch::Receiver<bool>) {
    let mut connections = JoinSet::new();
    loop {
        let accepted = tokio::select! {
            _ = stop.changed() => break,
            accepted = accept(&listener) => accepted,
        };
        while connections.try_join_next().is_some() {}
        match accepted {
            Ok(connection) => match shared.clients.clone().try_acquire_owned() {
                Ok(permit) => {
                    let shared = shared.clone();
                    connections.spawn(async move {
                        let _permit = permit;
                        match connection {
                            Connection::Unix(s) => {
                                server::serve_connection(s, shared, Transport::Unix).await
                            }
                            Connection::Tcp(s) => {
                                server::serve_connection(s, shared, Transport::Tcp).await
                            }
                        }
                    });
                }
                Err(_) => {
                    // Say why, briefly, then close; past MAX_REFUSING just close.
                    if let Ok(permit) = shared.refusing.clone().try_acquire_owned() {
                        let max = shared.settings.max_clients;
                        connections.spawn(async move {
                            let _permit = permit;
                            refuse(connection, max).await;
                        });
                    }
                }
            },
            Err(e) => {
                // Out of file descriptors and the like: log, back off briefly, go on.
                tracing::warn!(error = %e, "control accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
    connections.abort_all();
    while connections.join_next().await.is_some() {}
}

enum Connection {
    Unix(tokio::net::UnixStream),
    Tcp(tokio::net::TcpStream),
}

async fn accept(listener: &Listener) -> std::io::Result<Connection> {
    match listener {
        Listener::Unix(l) => l.accept().await.map(|(s, _)| Connection::Unix(s)),
        Listener::Tcp(l) => l.accept().await.map(|(s, _)| {
            let _ = s.set_nodelay(true);
            Connection::Tcp(s)
        }),
    }
}

async fn refuse(connection: Connection, max: usize) {
    let error = crate::api::ops::OpError::new(
        crate::api::protocol::code::TOO_MANY_CLIENTS,
        format!("the control server serves at most {max} clients at once; try again later"),
    );
    let line = server::error_message(&crate::api::protocol::RequestId::none(), &error);
    let write = async {
        match connection {
            Connection::Unix(mut s) => {
                let _ = s.write_all(&line).await;
                let _ = s.shutdown().await;
            }
            Connection::Tcp(mut s) => {
                let _ = s.write_all(&line).await;
                let _ = s.shutdown().await;
            }
        }
    };
    let _ = tokio::time::timeout(REFUSAL_TIMEOUT, write).await;
}
