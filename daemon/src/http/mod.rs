//! The HTTP server (hyper on tokio): the JSON API, images ([`images`]), the Elphel-compatible
//! imgsrv listeners ([`imgsrv`]) and the DSI of the tile processor ([`dsi`]).
//!
//! It holds no camera logic: handlers read what the frame and image threads publish and format
//! it.
//! Connections are bounded in number, header size and header read time, so a slow or hostile
//! client costs a socket, not the daemon.

pub mod connections;
pub mod dsi;
pub mod images;
pub mod imgsrv;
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

use crate::camera::CameraStatus;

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
    pub status: Arc<CameraStatus>,
    /// The image routes (`/ports/{p}/...`); `None` without an image path.
    pub images: Option<Arc<images::ImageService>>,
    /// Token and simulator of the parameter routes (`/api/v1/ports/{p}/params`, ...);
    /// `None`: no token, no simulator routes.
    pub params_api: Option<Arc<params::ParamsApi>>,
    /// The DSI routes (`/api/v1/dsi/...`); `None` without live tile processing.
    pub dsi: Option<Arc<dsi::DsiService>>,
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

pub fn error_response(status: StatusCode, code: &str, message: impl Into<String>) -> HttpResponse {
    json_response(
        status,
        &ApiError {
            error: code,
            message: message.into(),
        },
    )
}

async fn route(request: Request<Incoming>, state: Arc<HttpState>) -> HttpResponse {
    let path = request.uri().path();
    if let Some(service) = &state.dsi {
        if dsi::handles(path) {
            if request.method() != Method::GET && request.method() != Method::HEAD {
                return error_response(
                    StatusCode::METHOD_NOT_ALLOWED,
                    "method_not_allowed",
                    format!("{} is not supported on {path}", request.method()),
                );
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
                return error_response(
                    StatusCode::METHOD_NOT_ALLOWED,
                    "method_not_allowed",
                    format!("{} is not supported on {path}", request.method()),
                );
            }
            if let Some(response) = images::route(images, path, request.uri().query()).await {
                return response;
            }
        }
    }
    match (request.method(), path) {
        (&Method::GET, "/api/v1/status") => {
            let report = state.status.report();
            match (&state.dsi, serde_json::to_value(&report)) {
                (Some(service), Ok(serde_json::Value::Object(mut map))) => {
                    map.insert(
                        "tileproc".into(),
                        serde_json::to_value(service.live.report()).unwrap_or_default(),
                    );
                    json_response(StatusCode::OK, &map)
                }
                _ => json_response(StatusCode::OK, &report),
            }
        }
        (_, "/api/v1/status") => error_response(
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
            format!("{} is not supported on {path}", request.method()),
        ),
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

/// One HTTP/1.1 connection until it ends (its permit counts it against [`MAX_CONNECTIONS`]).
async fn serve_connection(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    state: Arc<HttpState>,
    permit: tokio::sync::OwnedSemaphorePermit,
) {
    let _permit = permit;
    let service = service_fn(move |request: Request<Incoming>| {
        let state = state.clone();
        async move { Ok::<_, Infallible>(route(request, state).await) }
    });
    let connection = http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT)
        .max_buf_size(MAX_HEADER_BYTES.max(8192))
        .serve_connection(TokioIo::new(zerocopy::ZeroCopyStream::new(stream)), service);
    if let Err(e) = connection.await {
        tracing::debug!(%peer, error = %e, "HTTP connection ended with an error");
    }
}

/// Serves until `shutdown` completes: accepts here, runs each connection on one of the
/// [`connections`] threads (one per core, at most four).
pub async fn serve(
    listener: TcpListener,
    state: Arc<HttpState>,
    shutdown: impl Future<Output = ()>,
) {
    let permits = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().min(4));
    let mut threads = match connections::ConnectionThreads::start("camd-http", threads) {
        Ok(threads) => Some(threads),
        Err(e) => {
            tracing::warn!(error = %e, "no connection threads: connections run on the main runtime");
            None
        }
    };
    tokio::pin!(shutdown);
    loop {
        let permit = tokio::select! {
            _ = &mut shutdown => return,
            permit = permits.clone().acquire_owned() => match permit {
                Ok(permit) => permit,
                Err(_) => return,
            },
        };
        let (stream, peer) = tokio::select! {
            _ = &mut shutdown => return,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of file descriptors and the like: log, back off briefly, go on.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        // Responses go out in several writes (headers, JPEG pieces, MJPEG parts): without
        // TCP_NODELAY, Nagle holds the last small segment until the client's delayed ACK.
        if let Err(e) = stream.set_nodelay(true) {
            tracing::debug!(%peer, error = %e, "TCP_NODELAY not set");
        }
        let state = state.clone();
        let Some(threads) = &mut threads else {
            tokio::spawn(serve_connection(stream, peer, state, permit));
            continue;
        };
        match stream.into_std() {
            Ok(socket) => threads.run(Box::new(move || {
                Box::pin(async move {
                    match tokio::net::TcpStream::from_std(socket) {
                        Ok(stream) => serve_connection(stream, peer, state, permit).await,
                        Err(e) => tracing::warn!(%peer, error = %e, "connection not registered"),
                    }
                })
            })),
            Err(e) => tracing::warn!(%peer, error = %e, "connection not handed over"),
        }
    }
}
