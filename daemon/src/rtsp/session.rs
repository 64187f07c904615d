//! One RTSP client connection: requests parsed with `rtsp-types` and answered in order, the
//! media of its interleaved sessions written between the answers, its interleaved sessions
//! ended with it.
//!
//! Presentations are `/ports/N` (one video stream, control `stream=0`). A session plays one
//! presentation; its media go interleaved on the connection that set it up, or by UDP to the
//! connection's peer (never to another host: `destination` is ignored). Bad input gets its
//! status and the connection stays open, except for what cannot be resynchronised (a message
//! that does not parse, one larger than [`wire::MAX_REQUEST_BYTES`]): 400, then close.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::{Buf, BytesMut};
use rtsp_types::headers::{self, HeaderName};
use rtsp_types::{Method, Request, Response, StatusCode, Version};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::{mpsc, oneshot};

use super::rtp::{RtpSender, rtp_time};
use super::stream::{self, Sink, Stream, UdpPair};
use super::wire::{self, Input, Wanted, session_of, target_of};
use super::{Delivery, SessionEntry, Shared};
use crate::api::tally::Outcome;
use crate::hw::cmprs::ColorMode;
use crate::images::Located;

/// Messages (whole frames, the parts of a frame sent while it lands, reports) waiting for a
/// connection's socket, all its sessions together.
pub const MEDIA_QUEUE: usize = 2;
/// A client that takes longer than this to accept a write is gone.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
const SERVER: &str = concat!("camd/", env!("CARGO_PKG_VERSION"));
pub const PUBLIC: &str =
    "OPTIONS, DESCRIBE, SETUP, PLAY, PAUSE, TEARDOWN, GET_PARAMETER, SET_PARAMETER";

/// Answers a connection past [`super::MAX_CONNECTIONS`] and closes it.
pub async fn refuse(mut socket: TcpStream) {
    let reply = b"RTSP/1.0 503 Service Unavailable\r\nServer: camd\r\nContent-Length: 0\r\n\r\n";
    let _ = tokio::time::timeout(Duration::from_secs(1), socket.write_all(reply)).await;
}

/// An answer to one request.
struct Answer {
    status: StatusCode,
    reason: Option<String>,
    headers: Vec<(HeaderName, String)>,
    body: Vec<u8>,
    /// Close the connection after this answer.
    close: bool,
    /// A stream to start once the answer is on its way (PLAY's packets follow its answer).
    then: Option<Box<Stream>>,
}

impl Answer {
    fn new(status: StatusCode) -> Self {
        Answer {
            status,
            reason: None,
            headers: Vec::new(),
            body: Vec::new(),
            close: false,
            then: None,
        }
    }
    fn ok() -> Self {
        Answer::new(StatusCode::Ok)
    }
    /// An error status with a reason phrase that says what was wrong.
    fn error(status: StatusCode, reason: impl Into<String>) -> Self {
        let mut answer = Answer::new(status);
        // Reason phrases are one line of text.
        let reason: String = reason
            .into()
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        answer.reason = Some(reason);
        answer
    }
    fn header(mut self, name: HeaderName, value: impl Into<String>) -> Self {
        self.headers.push((name, value.into()));
        self
    }

    fn encode(&self, cseq: Option<&str>) -> Vec<u8> {
        let mut builder =
            Response::builder(Version::V1_0, self.status).header(headers::SERVER, SERVER);
        if let Some(reason) = &self.reason {
            builder = builder.reason_phrase(reason.clone());
        }
        if let Some(cseq) = cseq {
            builder = builder.header(headers::CSEQ, cseq);
        }
        for (name, value) in &self.headers {
            builder = builder.header(name.clone(), value.clone());
        }
        let response = builder.build(self.body.clone());
        let mut out = Vec::with_capacity(256 + self.body.len());
        // Writing to a Vec cannot fail.
        let _ = response.write(&mut out);
        out
    }
}

fn random_session_id() -> String {
    format!("{:016x}", rand::random::<u64>())
}

/// The SDP of a port's presentation.
fn sdp(port: usize, local: SocketAddr, width: u16, height: u16, fps: f64, version: u64) -> String {
    let family = if local.is_ipv4() { "IP4" } else { "IP6" };
    let ip = local.ip();
    format!(
        "v=0\r\n\
         o=- {version} {version} IN {family} {ip}\r\n\
         s=camd port {port}\r\n\
         c=IN {family} {ip}\r\n\
         t=0 0\r\n\
         a=control:*\r\n\
         a=range:npt=now-\r\n\
         m=video 0 RTP/AVP 26\r\n\
         a=rtpmap:26 JPEG/90000\r\n\
         a=framerate:{fps}\r\n\
         a=x-dimensions:{width},{height}\r\n\
         a=control:stream=0\r\n"
    )
}

struct Connection {
    shared: Arc<Shared>,
    id: u64,
    local: SocketAddr,
    peer: SocketAddr,
    media: mpsc::Sender<Vec<u8>>,
    /// Sessions set up on this connection.
    own: Vec<String>,
    next_channel: u8,
}

/// Serves one connection until the client closes it, an unrecoverable error, or the server
/// stops.
pub async fn serve(shared: Arc<Shared>, socket: TcpStream, peer: SocketAddr, id: u64) {
    let Ok(local) = socket.local_addr() else {
        return;
    };
    let (mut reader, mut writer) = socket.into_split();
    let (media, mut media_out) = mpsc::channel::<Vec<u8>>(MEDIA_QUEUE);
    let mut connection = Connection {
        shared: shared.clone(),
        id,
        local,
        peer,
        media,
        own: Vec::new(),
        next_channel: 0,
    };
    let stop = super::stopped(shared.stopping.clone());
    tokio::pin!(stop);
    let mut input = BytesMut::with_capacity(4096);
    'connection: loop {
        tokio::select! {
            () = &mut stop => break,
            Some(media) = media_out.recv() => {
                if send(&mut writer, &media).await.is_err() {
                    break;
                }
            }
            read = reader.read_buf(&mut input) => {
                if !matches!(read, Ok(n) if n > 0) {
                    break;
                }
                loop {
                    match wire::next_input(&input[..]) {
                        Input::Request { request, cseq, used } => {
                            input.advance(used);
                            let mut answer = match &cseq {
                                Some(_) => connection.handle(&request).await,
                                None => Answer::error(StatusCode::BadRequest, "Bad Request: no valid CSeq"),
                            };
                            shared.requests.count(method_label(request.method()), Outcome::Status(answer.status.into()));
                            if send(&mut writer, &answer.encode(cseq.as_deref())).await.is_err() {
                                break 'connection;
                            }
                            if let Some(stream) = answer.then.take() {
                                tokio::spawn(stream::run(*stream));
                            }
                            if answer.close {
                                break 'connection;
                            }
                        }
                        Input::Interleaved { used } => input.advance(used),
                        Input::Incomplete => break,
                        Input::Invalid(error) => {
                            let answer = Answer::error(StatusCode::BadRequest, error.to_string());
                            shared.requests.count("invalid", Outcome::Status(answer.status.into()));
                            let _ = send(&mut writer, &answer.encode(None)).await;
                            break 'connection;
                        }
                    }
                }
            }
        }
    }
    connection.end();
}

/// A request's method as the `/metrics` label: the methods RTSP 1.0 and 2.0 define, and
/// `other` for any extension, so a client cannot grow the label set.
fn method_label(method: &Method) -> &'static str {
    match method {
        Method::Options => "OPTIONS",
        Method::Describe => "DESCRIBE",
        Method::Setup => "SETUP",
        Method::Play => "PLAY",
        Method::Pause => "PAUSE",
        Method::Teardown => "TEARDOWN",
        Method::GetParameter => "GET_PARAMETER",
        Method::SetParameter => "SET_PARAMETER",
        Method::Announce => "ANNOUNCE",
        Method::Record => "RECORD",
        Method::Redirect => "REDIRECT",
        Method::PlayNotify => "PLAY_NOTIFY",
        Method::Extension(_) => "other",
    }
}

async fn send(writer: &mut OwnedWriteHalf, bytes: &[u8]) -> std::io::Result<()> {
    match tokio::time::timeout(WRITE_TIMEOUT, writer.write_all(bytes)).await {
        Ok(done) => done,
        Err(_) => Err(std::io::ErrorKind::TimedOut.into()),
    }
}

impl Connection {
    async fn handle(&mut self, request: &Request<Vec<u8>>) -> Answer {
        if request.version() != Version::V1_0 {
            return Answer::error(
                StatusCode::RTSPVersionNotSupported,
                "RTSP Version Not Supported: camd speaks RTSP/1.0",
            );
        }
        // Any request naming a session keeps it alive.
        if let Some(id) = session_of(request) {
            if let Some(entry) = self.shared.sessions().get_mut(&id) {
                entry.last_seen = Instant::now();
            }
        }
        match request.method() {
            Method::Options => Answer::ok().header(headers::PUBLIC, PUBLIC),
            Method::Describe => self.describe(request).await,
            Method::Setup => self.setup(request).await,
            Method::Play => self.play(request),
            Method::Pause => self.pause(request),
            Method::Teardown => self.teardown(request),
            Method::GetParameter | Method::SetParameter => self.keep_alive(request),
            Method::Announce | Method::Record | Method::Redirect | Method::PlayNotify => {
                Answer::error(
                    StatusCode::MethodNotAllowed,
                    "Method Not Allowed: camd only plays",
                )
                .header(headers::ALLOW, PUBLIC)
            }
            Method::Extension(_) => Answer::error(StatusCode::NotImplemented, "Not Implemented"),
        }
    }

    /// The port a request's URL names, if it has an image path.
    fn port_of(&self, request: &Request<Vec<u8>>) -> Result<usize, Answer> {
        let not_found = || {
            Answer::error(
                StatusCode::NotFound,
                "Not Found: camd serves rtsp://host:port/ports/N",
            )
        };
        let target = target_of(request.request_uri()).ok_or_else(not_found)?;
        match self.shared.images.store(target.port) {
            Some(_) => Ok(target.port),
            None => Err(not_found()),
        }
    }

    /// The session a request names: 454 if it names none or one that does not exist.
    fn named_session(&self, request: &Request<Vec<u8>>) -> Result<String, Answer> {
        let missing = || Answer::error(StatusCode::SessionNotFound, "Session Not Found");
        let id = session_of(request).ok_or_else(missing)?;
        if self.shared.sessions().contains_key(&id) {
            Ok(id)
        } else {
            Err(missing())
        }
    }

    async fn describe(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let port = match self.port_of(request) {
            Ok(port) => port,
            Err(answer) => return answer,
        };
        let snapshot = match crate::images::locate(&self.shared.images, port, None).await {
            Ok(Located::Snapshot(snapshot)) => snapshot,
            Ok(Located::Ring(_)) | Err(_) => {
                return Answer::error(
                    StatusCode::ServiceUnavailable,
                    format!("Service Unavailable: port {port} has not compressed a frame yet"),
                );
            }
        };
        if snapshot.key.color != ColorMode::Jpeg {
            return Answer::error(
                StatusCode::UnsupportedMediaType,
                format!(
                    "Unsupported Media Type: port {port} compresses {:?}; RTP/JPEG carries colour JPEG only",
                    snapshot.key.color
                ),
            );
        }
        let fps = 1.0 / self.shared.images.frame_period.as_secs_f64();
        let body = sdp(
            port,
            self.local,
            snapshot.key.width,
            snapshot.key.height,
            (fps * 1000.0).round() / 1000.0,
            snapshot.info.timestamp_us,
        );
        let base = request
            .request_uri()
            .map(|u| {
                let u = u.as_str();
                if u.ends_with('/') {
                    u.to_string()
                } else {
                    format!("{u}/")
                }
            })
            .unwrap_or_default();
        let mut answer = Answer::ok()
            .header(headers::CONTENT_TYPE, "application/sdp")
            .header(headers::CONTENT_BASE, base);
        answer.body = body.into_bytes();
        answer
    }

    async fn setup(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let port = match self.port_of(request) {
            Ok(port) => port,
            Err(answer) => return answer,
        };
        let Some(wanted) = wire::wanted_transport(request) else {
            return Answer::error(
                StatusCode::UnsupportedTransport,
                "Unsupported Transport: camd offers RTP/AVP/TCP;interleaved and RTP/AVP;unicast;client_port",
            );
        };
        // A SETUP naming a session changes that session's transport (before it plays).
        let existing = match session_of(request) {
            None => None,
            Some(_) => match self.named_session(request) {
                Ok(id) => Some(id),
                Err(answer) => return answer,
            },
        };
        if let Some(id) = &existing {
            let sessions = self.shared.sessions();
            let Some(entry) = sessions.get(id) else {
                return Answer::error(StatusCode::SessionNotFound, "Session Not Found");
            };
            if entry.port != port {
                return Answer::error(
                    StatusCode::AggregateOperationNotAllowed,
                    "Aggregate Operation Not Allowed: a session plays one port",
                );
            }
            if entry.playing.is_some() {
                return Answer::error(
                    StatusCode::MethodNotValidInThisState,
                    "Method Not Valid in This State: the session is playing",
                );
            }
        } else if self.shared.sessions().len() >= self.shared.settings.max_sessions {
            return Answer::error(
                StatusCode::ServiceUnavailable,
                format!(
                    "Service Unavailable: {} sessions are set up (the limit)",
                    self.shared.settings.max_sessions
                ),
            );
        }
        let (delivery, udp, transport_reply) = match wanted {
            Wanted::Interleaved(channel) => {
                let rtp = channel.unwrap_or(self.next_channel);
                self.next_channel = rtp.saturating_add(2).min(254);
                (
                    Delivery::Interleaved {
                        connection: self.id,
                        rtp,
                    },
                    None,
                    format!("RTP/AVP/TCP;unicast;interleaved={}-{}", rtp, rtp + 1),
                )
            }
            Wanted::Udp { rtp, rtcp } => {
                let pair = match UdpPair::bind(self.local.ip()).await {
                    Ok(pair) => pair,
                    Err(e) => {
                        return Answer::error(
                            StatusCode::ServiceUnavailable,
                            format!("Service Unavailable: no UDP ports ({e})"),
                        );
                    }
                };
                let server = pair.ports();
                let client = (
                    SocketAddr::new(self.peer.ip(), rtp),
                    SocketAddr::new(self.peer.ip(), rtcp),
                );
                (
                    Delivery::Udp { client, server },
                    Some(Arc::new(pair)),
                    format!(
                        "RTP/AVP;unicast;client_port={rtp}-{rtcp};server_port={}-{}",
                        server.0, server.1
                    ),
                )
            }
        };
        let timeout = self.shared.settings.session_timeout.as_secs();
        let mut sessions = self.shared.sessions();
        let id = match existing {
            Some(id) => {
                // Checked under an earlier lock: a TEARDOWN elsewhere may have ended it since.
                let Some(entry) = sessions.get_mut(&id) else {
                    return Answer::error(StatusCode::SessionNotFound, "Session Not Found");
                };
                entry.delivery = delivery;
                entry.udp = udp;
                id
            }
            None => {
                // The check above and this insert are under different locks: another
                // connection may have taken the last place meanwhile.
                if sessions.len() >= self.shared.settings.max_sessions {
                    return Answer::error(
                        StatusCode::ServiceUnavailable,
                        "Service Unavailable: the session limit was reached",
                    );
                }
                let id = random_session_id();
                sessions.insert(
                    id.clone(),
                    SessionEntry {
                        port,
                        delivery,
                        ssrc: rand::random(),
                        next_seq: rand::random(),
                        last_seen: Instant::now(),
                        udp,
                        playing: None,
                    },
                );
                self.own.push(id.clone());
                id
            }
        };
        let ssrc = sessions.get(&id).map_or(0, |entry| entry.ssrc);
        drop(sessions);
        Answer::ok()
            .header(
                headers::TRANSPORT,
                format!("{transport_reply};ssrc={ssrc:08X}"),
            )
            .header(headers::SESSION, format!("{id};timeout={timeout}"))
    }

    fn play(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let id = match self.named_session(request) {
            Ok(id) => id,
            Err(answer) => return answer,
        };
        let port = match self.port_of(request) {
            Ok(port) => port,
            Err(answer) => return answer,
        };
        let mut sessions = self.shared.sessions();
        // named_session looked under an earlier lock: a TEARDOWN elsewhere may have ended it.
        let Some(entry) = sessions.get_mut(&id) else {
            return Answer::error(StatusCode::SessionNotFound, "Session Not Found");
        };
        if entry.port != port {
            return Answer::error(
                StatusCode::MethodNotValidInThisState,
                format!(
                    "Method Not Valid in This State: the session plays port {}",
                    entry.port
                ),
            );
        }
        let sink = match entry.delivery {
            Delivery::Interleaved { connection, rtp } => {
                if connection != self.id {
                    return Answer::error(
                        StatusCode::MethodNotValidInThisState,
                        "Method Not Valid in This State: the session's media are interleaved on another connection",
                    );
                }
                Sink::Interleaved {
                    queue: self.media.clone(),
                    rtp,
                }
            }
            Delivery::Udp { client, .. } => match &entry.udp {
                Some(sockets) => Sink::Udp {
                    sockets: sockets.clone(),
                    client,
                },
                None => {
                    return Answer::error(
                        StatusCode::InternalServerError,
                        "Internal Server Error: the session has no UDP sockets",
                    );
                }
            },
        };
        let newest = self.shared.images.store(port).and_then(|s| s.newest());
        let url = request
            .request_uri()
            .map(|u| u.as_str().to_string())
            .unwrap_or_default();
        let mut rtp_info = format!("url={url};seq={}", entry.next_seq);
        if let Some(newest) = &newest {
            rtp_info.push_str(&format!(";rtptime={}", rtp_time(newest.info.timestamp_us)));
        }
        let mut answer = Answer::ok()
            .header(headers::SESSION, id.clone())
            .header(headers::RANGE, "npt=now-")
            .header(headers::RTP_INFO, rtp_info);
        if entry.playing.is_some() {
            // Already playing: PLAY again changes nothing.
            return answer;
        }
        let Some(frames) = self.shared.images.hub.subscribe(port) else {
            return Answer::error(StatusCode::NotFound, "Not Found");
        };
        let landing = if self.shared.settings.while_compressing {
            self.shared.images.early.subscribe(port)
        } else {
            None
        };
        let (stop, stopped) = oneshot::channel();
        entry.playing = Some(stop);
        answer.then = Some(Box::new(Stream {
            shared: self.shared.clone(),
            session: id,
            port,
            frames,
            landing,
            sender: RtpSender::new(entry.ssrc, entry.next_seq),
            sink,
            cname: format!("port{port}@camd"),
            stop: stopped,
        }));
        answer
    }

    fn pause(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let id = match self.named_session(request) {
            Ok(id) => id,
            Err(answer) => return answer,
        };
        if let Some(entry) = self.shared.sessions().get_mut(&id) {
            entry.stop_stream();
        }
        Answer::ok().header(headers::SESSION, id)
    }

    fn teardown(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let id = match self.named_session(request) {
            Ok(id) => id,
            Err(answer) => return answer,
        };
        self.shared.end_session(&id);
        self.own.retain(|own| *own != id);
        Answer::ok()
    }

    /// GET_PARAMETER / SET_PARAMETER: keep-alive only; camd has no RTSP parameters.
    fn keep_alive(&mut self, request: &Request<Vec<u8>>) -> Answer {
        let session = match session_of(request) {
            None => None,
            Some(_) => match self.named_session(request) {
                Ok(id) => Some(id),
                Err(answer) => return answer,
            },
        };
        let answer = if request.body().iter().all(u8::is_ascii_whitespace) {
            Answer::ok()
        } else {
            Answer::error(
                StatusCode::ParameterNotUnderstood,
                "Parameter Not Understood: camd's parameters are set over HTTP or the control socket",
            )
        };
        match session {
            Some(id) => answer.header(headers::SESSION, id),
            None => answer,
        }
    }

    /// The connection closed: its interleaved sessions end with it; its UDP sessions play on
    /// until TEARDOWN or their time-out.
    fn end(self) {
        for id in &self.own {
            let interleaved = matches!(
                self.shared.sessions().get(id).map(|s| s.delivery),
                Some(Delivery::Interleaved { connection, .. }) if connection == self.id
            );
            if interleaved {
                self.shared.end_session(id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sdp_describes_one_jpeg_stream() {
        let sdp = sdp(2, "127.0.0.1:8554".parse().unwrap(), 2592, 1936, 30.0, 7);
        for line in [
            "m=video 0 RTP/AVP 26",
            "a=rtpmap:26 JPEG/90000",
            "a=x-dimensions:2592,1936",
            "a=control:stream=0",
            "a=control:*",
            "a=framerate:30",
        ] {
            assert!(sdp.contains(&format!("{line}\r\n")), "{line} in\n{sdp}");
        }
    }
}
