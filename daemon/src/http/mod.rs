//! The HTTP server (hyper on tokio): the live page ([`page`]), the JSON API, images
//! ([`images`]), the Elphel-compatible imgsrv listeners ([`imgsrv`]) and the DSI of the tile
//! processor ([`dsi`]).
//!
//! It holds no camera logic: handlers read what the frame and image threads publish and format
//! it.
//! Connections are bounded in number, header size and header read time, so a slow or hostile
//! client costs a socket, not the daemon.

pub mod connections;
pub mod dsi;
pub mod images;
pub mod imgsrv;
pub mod metrics;
pub mod page;
pub mod params;
pub mod zerocopy;

use std::convert::Infallible;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper::body::Incoming;
use hyper::header::{CACHE_CONTROL, CONTENT_TYPE, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use serde::Serialize;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;

use crate::api::CameraLink;

/// Simultaneous connections; further clients wait in the listen backlog.
pub const MAX_CONNECTIONS: usize = 512;
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
pub const MAX_HEADER_BYTES: usize = 16 * 1024;

/// Frame headers of image and DSI responses (constants: no parsing per response).
pub const X_FRAME_NUMBER: hyper::header::HeaderName =
    hyper::header::HeaderName::from_static("x-frame-number");
pub const X_TIMESTAMP: hyper::header::HeaderName =
    hyper::header::HeaderName::from_static("x-timestamp");
pub const X_COMPRESSED_US: hyper::header::HeaderName =
    hyper::header::HeaderName::from_static("x-compressed-us");

/// What the handlers can see.
pub struct HttpState {
    /// The camera: its status, and the frame thread for the parameter routes.
    pub camera: Arc<CameraLink>,
    /// The image routes (`/ports/{p}/...`); `None` without an image path.
    pub images: Option<Arc<crate::images::ImageService>>,
    /// Token and simulator of the parameter routes (`/api/v1/ports/{p}/params`, ...);
    /// `None`: no token, no simulator routes.
    pub params_api: Option<Arc<params::ParamsApi>>,
    /// The DSI routes (`/api/v1/dsi/...`); `None` without live tile processing.
    pub dsi: Option<Arc<dsi::DsiService>>,
    /// The RTSP server's TCP port, for the status (`rtsp_port`) and the live page's URLs;
    /// `None` when RTSP is off.
    pub rtsp_port: Option<u16>,
    /// Further sections of `/api/v1/status` (e.g. `zenoh`), by name.
    pub status_sections: Vec<(&'static str, Arc<dyn crate::api::StatusSource>)>,
    /// `GET /metrics` and the request counters behind it; `None`: off.
    pub metrics: Option<Arc<metrics::Metrics>>,
}

pub type BoxError = Box<dyn std::error::Error + Send + Sync>;
/// Response bodies: whole buffers, or streams (MJPEG, frames read from the ring).
pub type HttpBody = http_body_util::combinators::UnsyncBoxBody<Bytes, BoxError>;
pub type HttpResponse = Response<HttpBody>;

/// A body of one buffer.
pub fn full_body(bytes: impl Into<Bytes>) -> HttpBody {
    Full::new(bytes.into())
        .map_err(|never| match never {})
        .boxed_unsync()
}

pub fn json_response<T: Serialize>(status: StatusCode, value: &T) -> HttpResponse {
    let body = serde_json::to_vec_pretty(value).unwrap_or_else(|_| b"{}".to_vec());
    let mut response = Response::new(full_body(body));
    *response.status_mut() = status;
    let headers = response.headers_mut();
    headers.insert(CONTENT_TYPE, HeaderValue::from_static("application/json"));
    headers.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

#[derive(Serialize)]
struct ApiError<'a> {
    error: &'a str,
    message: String,
}

/// 405 for a route that exists but not with this method.
pub(crate) fn method_not_allowed(method: &Method, path: &str) -> HttpResponse {
    error_response(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{method} is not supported on {path}"),
    )
}

pub fn error_response(status: StatusCode, code: &str, message: impl Into<String>) -> HttpResponse {
    json_response(
        status,
        &ApiError {
            error: code,
            message: message.into(),
        },
    )
}

/// [`route`], counted by route and status for `/metrics`.
async fn route_counted(request: Request<Incoming>, state: Arc<HttpState>) -> HttpResponse {
    let Some(metrics) = state.metrics.clone() else {
        return route(request, state).await;
    };
    let label = metrics::route_label(request.uri().path());
    let response = route(request, state).await;
    metrics.count(label, response.status());
    response
}

async fn route(request: Request<Incoming>, state: Arc<HttpState>) -> HttpResponse {
    let path = request.uri().path();
    if path == "/metrics" {
        if let Some(metrics) = &state.metrics {
            return match *request.method() {
                Method::GET | Method::HEAD => metrics.response(),
                _ => method_not_allowed(request.method(), path),
            };
        }
    }
    if let Some(service) = &state.dsi {
        if dsi::handles(path) {
            if request.method() != Method::GET && request.method() != Method::HEAD {
                return method_not_allowed(request.method(), path);
            }
            return dsi::route(service, path, request.uri().query()).await;
        }
    }
    if params::handles(path) {
        return params::route(request, &state).await;
    }
    if let Some(images) = &state.images {
        if path.starts_with("/ports/") {
            if request.method() != Method::GET && request.method() != Method::HEAD {
                return method_not_allowed(request.method(), path);
            }
            if let Some(response) = images::route(images, path, request.uri().query()).await {
                return response;
            }
        }
    }
    match (request.method(), path) {
        (&Method::GET, "/api/v1/status") => {
            let report = state.camera.camera().status().report();
            match serde_json::to_value(&report) {
                Ok(serde_json::Value::Object(mut map)) => {
                    if let Some(service) = &state.dsi {
                        map.insert(
                            "tileproc".into(),
                            serde_json::to_value(service.live.report()).unwrap_or_default(),
                        );
                    }
                    if let Some(port) = state.rtsp_port {
                        map.insert("rtsp_port".into(), port.into());
                    }
                    for (name, source) in &state.status_sections {
                        map.insert((*name).into(), source.status());
                    }
                    if let Some(images) = &state.images {
                        map.insert(
                            "early_frames".into(),
                            serde_json::to_value(images.early.stats.counts()).unwrap_or_default(),
                        );
                    }
                    json_response(StatusCode::OK, &map)
                }
                _ => json_response(StatusCode::OK, &report),
            }
        }
        (&Method::GET | &Method::HEAD, path) if page::handles(path) => page::live_page(),
        (_, "/api/v1/status") => method_not_allowed(request.method(), path),
        (_, path) if page::handles(path) => method_not_allowed(request.method(), path),
        _ => error_response(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no resource at {path}"),
        ),
    }
}

/// Binds the listener (separately from serving, so "address in use" is reported at start-up).
pub async fn bind(addr: SocketAddr) -> std::io::Result<TcpListener> {
    TcpListener::bind(addr).await
}

/// What a connection accepted on an [`Endpoint`] runs, on its connection thread.
pub type Connect =
    Arc<dyn Fn(tokio::net::TcpStream, SocketAddr) -> connections::LocalTask + Send + Sync>;

/// A listening socket, its connection limit, and what its connections run.
pub struct Endpoint<L = TcpListener> {
    listener: L,
    /// One per open connection; further clients wait in the listen backlog.
    permits: Arc<Semaphore>,
    connect: Connect,
}

impl Endpoint {
    pub fn new(listener: TcpListener, max_connections: usize, connect: Connect) -> Endpoint {
        Endpoint {
            listener,
            permits: Arc::new(Semaphore::new(max_connections)),
            connect,
        }
    }

    /// The main listener: the JSON API, images and the DSI.
    pub fn api(listener: TcpListener, state: Arc<HttpState>) -> Endpoint {
        let connect: Connect = Arc::new(move |stream, peer| {
            let state = state.clone();
            let open = state.metrics.as_ref().map(|m| m.connection());
            Box::pin(async move {
                let _open = open;
                serve_http1(stream, peer, "HTTP", move |request| {
                    route_counted(request, state.clone())
                })
                .await
            })
        });
        Endpoint::new(listener, MAX_CONNECTIONS, connect)
    }
}

/// One HTTP/1.1 connection until it ends, each request answered by `respond`; bounded header
/// size and header read time.
pub async fn serve_http1<F, R>(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    what: &'static str,
    respond: F,
) where
    F: Fn(Request<Incoming>) -> R + 'static,
    R: Future<Output = HttpResponse> + 'static,
{
    let service = service_fn(move |request: Request<Incoming>| {
        let response = respond(request);
        async move { Ok::<_, Infallible>(response.await) }
    });
    let connection = http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT)
        .max_buf_size(MAX_HEADER_BYTES.max(8192))
        .serve_connection(TokioIo::new(zerocopy::ZeroCopyStream::new(stream)), service);
    if let Err(e) = connection.await {
        tracing::debug!(%peer, error = %e, "{what} connection ended with an error");
    }
}

/// Serves `endpoints` until `shutdown` completes: the [`connections`] threads (one per core, at
/// most four) each accept from every endpoint and run the connections. `Err` if the threads
/// cannot be started.
pub async fn serve(
    endpoints: Vec<Endpoint>,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().min(4));
    // std sockets: shared by the threads, each of which registers its own descriptor.
    let endpoints = endpoints
        .into_iter()
        .map(|endpoint| {
            Ok(Endpoint {
                listener: endpoint.listener.into_std()?,
                permits: endpoint.permits,
                connect: endpoint.connect,
            })
        })
        .collect::<std::io::Result<Vec<Endpoint<std::net::TcpListener>>>>()?;
    let endpoints = Arc::new(endpoints);
    let accept: connections::AcceptLoop = Arc::new(move |placement| {
        let endpoints = endpoints.clone();
        Box::pin(async move {
            for endpoint in endpoints.iter() {
                match endpoint
                    .listener
                    .try_clone()
                    .and_then(TcpListener::from_std)
                {
                    Ok(listener) => {
                        tokio::task::spawn_local(accept_loop(
                            listener,
                            placement.clone(),
                            endpoint.permits.clone(),
                            endpoint.connect.clone(),
                        ));
                    }
                    Err(e) => tracing::error!(error = %e, "connection thread cannot accept"),
                }
            }
        })
    });
    let threads = connections::ConnectionThreads::start("camd-http", threads, accept)?;
    shutdown.await;
    drop(threads);
    Ok(())
}

/// One connection thread's accept loop on one endpoint (ends with its thread's runtime).
async fn accept_loop(
    listener: TcpListener,
    placement: connections::Placement,
    permits: Arc<Semaphore>,
    connect: Connect,
) {
    loop {
        let Ok(permit) = permits.clone().acquire_owned().await else {
            return;
        };
        let (stream, peer) = match listener.accept().await {
            Ok(accepted) => accepted,
            Err(e) => {
                // Out of file descriptors and the like: log, back off briefly, go on.
                tracing::warn!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        // Responses go out in several writes (headers, JPEG pieces, MJPEG parts): without
        // TCP_NODELAY, Nagle holds the last small segment until the client's delayed ACK.
        if let Err(e) = stream.set_nodelay(true) {
            tracing::debug!(%peer, error = %e, "TCP_NODELAY not set");
        }
        // The connection, holding its permit until it ends, wherever it runs.
        let connect = connect.clone();
        let run = move |stream| async move {
            let _permit = permit;
            connect(stream, peer).await
        };
        match placement.place() {
            connections::Place::Here(load) => load.spawn_local(run(stream)),
            connections::Place::There(handoff) => {
                let socket = match stream.into_std() {
                    Ok(socket) => socket,
                    Err(e) => {
                        tracing::warn!(%peer, error = %e, "connection not handed over");
                        continue;
                    }
                };
                let handed = handoff.send(Box::new(move || {
                    Box::pin(async move {
                        match tokio::net::TcpStream::from_std(socket) {
                            Ok(stream) => run(stream).await,
                            Err(e) => {
                                tracing::warn!(%peer, error = %e, "connection not registered")
                            }
                        }
                    })
                }));
                if handed.is_err() {
                    tracing::error!(%peer, "connection thread ended: connection dropped");
                }
            }
        }
    }
}
