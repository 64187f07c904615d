//! Image routes: `/ports/{p}/img`, `/ports/{p}/mjpeg`, `/ports/{p}/meta`, `/ports/{p}/histogram`.
//!
//! Frames come from the image thread's snapshots (`circbuf::store`): immutable, validated
//! copies shared by reference, so any number of clients get the newest frame without another
//! copy and without touching the ring. A frame that is no longer snapshotted but still indexed
//! is streamed from the ring in pieces and validated again before its last byte: if the writer
//! overtook it meanwhile, the connection is aborted (the client sees a short body, never a
//! complete corrupt image). An MJPEG body reads a `watch` channel that holds only the newest
//! frame, itself, on its connection's thread, and holds at most the one part it is sending: a
//! slow client skips frames and never holds up others or the image thread.

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use bytes::{Bytes, BytesMut};
use hyper::body::{Body, Frame, SizeHint};
use hyper::header::{
    ACCESS_CONTROL_ALLOW_ORIGIN, CACHE_CONTROL, CONTENT_LENGTH, CONTENT_TYPE, HeaderValue,
};
use hyper::{Response, StatusCode};
use serde::Serialize;
use tokio::sync::mpsc;

use super::{BoxError, HttpBody, HttpResponse, error_response, json_response};
use crate::circbuf::jpeg::EOI;
use crate::circbuf::meta::{FrameMetaProvider, FrameSettings};
use crate::circbuf::store::FrameSnapshot;
use crate::circbuf::{CircbufReader, FrameInfo};
use crate::frameno::FrameNo;
use crate::hw::cmprs::{FLAG_FLIP_H, FLAG_FLIP_V, HIST_COLOR_NAMES, HIST_COLORS};
use crate::images::{ImageService, LocateError, Located, NewestFrame, locate};

/// Multipart boundary of MJPEG streams (a macro, so the pieces below are built from it).
macro_rules! boundary {
    () => {
        "camdframe"
    };
}
const MJPEG_CONTENT_TYPE: &str = concat!("multipart/x-mixed-replace; boundary=", boundary!());
/// The stream's first boundary (each part's own closing delimiter opens the next one).
const FIRST_BOUNDARY: &[u8] = concat!("--", boundary!(), "\r\n").as_bytes();
/// What follows each part's data: the delimiter that ends it. A client that ends parts at the
/// delimiter (Firefox) shows a part only once it has seen it, so it goes out with the part,
/// not with the next frame.
const PART_END: &[u8] = concat!("\r\n--", boundary!(), "\r\n").as_bytes();
/// Pieces a ring-streamed body is sent in.
const RING_PIECE: usize = 64 * 1024;

/// Query parameters of image routes.
#[derive(Debug, Default)]
pub struct ImageQuery {
    pub frame: Option<u32>,
    pub every: Option<u32>,
    pub exif: Option<bool>,
}

pub fn parse_query(query: Option<&str>) -> Result<ImageQuery, String> {
    let mut q = ImageQuery::default();
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        let number = |what: &str| -> Result<u32, String> {
            value
                .parse::<u32>()
                .map_err(|_| format!("{what} must be a non-negative integer, got '{value}'"))
        };
        match key {
            "frame" => q.frame = Some(number("frame")?),
            "every" => {
                let n = number("every")?;
                if !(1..=1000).contains(&n) {
                    return Err(format!("every must be 1..=1000, got {n}"));
                }
                q.every = Some(n);
            }
            "exif" => {
                q.exif = Some(match value {
                    "1" | "true" | "" => true,
                    "0" | "false" => false,
                    _ => return Err(format!("exif must be 0 or 1, got '{value}'")),
                })
            }
            _ => return Err(format!("unknown parameter '{key}'")),
        }
    }
    Ok(q)
}

/// A body made of `N` ready buffers (empty ones are skipped). A fixed array: responses are
/// built per request, and this keeps the body's pieces out of the allocator.
struct Parts<const N: usize> {
    parts: [Bytes; N],
    next: usize,
    remaining: u64,
}

impl<const N: usize> Parts<N> {
    fn new(parts: [Bytes; N]) -> Self {
        let remaining = parts.iter().map(|p| p.len() as u64).sum();
        Parts {
            parts,
            next: 0,
            remaining,
        }
    }

    fn next_part(&mut self) -> Option<Bytes> {
        while self.next < N {
            let part = std::mem::take(&mut self.parts[self.next]);
            self.next += 1;
            if !part.is_empty() {
                self.remaining -= part.len() as u64;
                return Some(part);
            }
        }
        None
    }
}

impl<const N: usize> Body for Parts<N> {
    type Data = Bytes;
    type Error = BoxError;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        _cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        Poll::Ready(self.next_part().map(|part| Ok(Frame::data(part))))
    }
    fn is_end_stream(&self) -> bool {
        self.remaining == 0
    }
    fn size_hint(&self) -> SizeHint {
        SizeHint::with_exact(self.remaining)
    }
}

pub fn parts_body<const N: usize>(parts: [Bytes; N]) -> HttpBody {
    HttpBody::new(Parts::new(parts))
}

/// A frame streamed from the ring: header pieces, data in pieces, and a validation before the
/// last piece. If the record was overwritten meanwhile, the body fails and hyper aborts the
/// connection.
struct RingBody {
    reader: CircbufReader,
    info: FrameInfo,
    head: Parts<3>,
    sent: usize,
    /// Bytes of the frame data and EOI still to send.
    remaining: u64,
}

impl RingBody {
    fn new(reader: CircbufReader, info: FrameInfo, head: [Bytes; 3]) -> Self {
        RingBody {
            reader,
            info,
            head: Parts::new(head),
            sent: 0,
            remaining: (info.length() + EOI.len()) as u64,
        }
    }

    fn len(&self) -> u64 {
        self.head.remaining + self.remaining
    }
}

impl Body for RingBody {
    type Data = Bytes;
    type Error = BoxError;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        _cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        let this = &mut *self;
        if let Some(part) = this.head.next_part() {
            return Poll::Ready(Some(Ok(Frame::data(part))));
        }
        let length = this.info.length();
        if this.sent >= length {
            if this.remaining == 0 {
                return Poll::Ready(None);
            }
            // The data went out; only EOI is left. Before completing, check the record.
            if let Err(e) = this.reader.validate(&this.info) {
                tracing::info!(frame = this.info.frame(), error = %e, "frame overwritten while sent; aborting");
                return Poll::Ready(Some(Err(Box::new(e))));
            }
            this.remaining = 0;
            return Poll::Ready(Some(Ok(Frame::data(Bytes::from_static(&EOI)))));
        }
        let n = (length - this.sent).min(RING_PIECE);
        let mut piece = vec![0u8; n];
        if let Err(e) = this
            .reader
            .copy_data_range(&this.info, this.sent, &mut piece)
        {
            return Poll::Ready(Some(Err(Box::new(e))));
        }
        // Check as we go too, so an overtaken frame stops early.
        if let Err(e) = this.reader.validate(&this.info) {
            return Poll::Ready(Some(Err(Box::new(e))));
        }
        this.sent += n;
        this.remaining -= n as u64;
        Poll::Ready(Some(Ok(Frame::data(Bytes::from(piece)))))
    }
    fn is_end_stream(&self) -> bool {
        self.len() == 0
    }
    fn size_hint(&self) -> SizeHint {
        SizeHint::with_exact(self.len())
    }
}

/// A body fed by a task through a bounded queue (MJPEG).
pub struct ChannelBody(pub mpsc::Receiver<Bytes>);

impl Body for ChannelBody {
    type Data = Bytes;
    type Error = BoxError;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        self.0.poll_recv(cx).map(|b| b.map(|b| Ok(Frame::data(b))))
    }
}

fn image_headers(response: &mut HttpResponse, info: &FrameInfo, len: usize) {
    let h = response.headers_mut();
    // All seven at once: the map would otherwise grow (and rehash) twice per response.
    h.reserve(7);
    h.insert(CONTENT_TYPE, HeaderValue::from_static("image/jpeg"));
    h.insert(CONTENT_LENGTH, HeaderValue::from(len));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    h.insert(super::X_FRAME_NUMBER, HeaderValue::from(info.frame()));
    let mut text = [0u8; 32];
    let n = write_timestamp(info.timestamp_us, &mut text);
    h.insert(
        super::X_TIMESTAMP,
        HeaderValue::from_bytes(&text[..n]).unwrap_or(HeaderValue::from_static("0")),
    );
    h.insert(
        super::X_COMPRESSED_US,
        HeaderValue::from(info.header.done_us()),
    );
}

/// A camera timestamp (µs) shown as `seconds.microseconds`, as Elphel prints timestamps.
pub struct Timestamp(pub u64);

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:06}", self.0 / 1_000_000, self.0 % 1_000_000)
    }
}

pub fn timestamp_text(us: u64) -> String {
    Timestamp(us).to_string()
}

/// [`Timestamp`] into `out` without allocating; returns the length (at most 27 bytes).
fn write_timestamp(us: u64, out: &mut [u8; 32]) -> usize {
    use std::io::Write;
    let mut cursor = std::io::Cursor::new(&mut out[..]);
    // u64::MAX µs is 20 + 1 + 6 characters: always fits.
    let _ = write!(cursor, "{}", Timestamp(us));
    cursor.position() as usize
}

/// A snapshot as a complete response.
pub fn snapshot_response(snap: &FrameSnapshot, exif: bool) -> HttpResponse {
    let parts = snap.parts(exif);
    let len = parts.iter().map(Bytes::len).sum();
    let mut response = Response::new(parts_body(parts));
    image_headers(&mut response, &snap.info, len);
    response
}

/// The HTTP form of a frame look-up failure: its status and stable code.
pub fn locate_error(e: &LocateError) -> HttpResponse {
    let (status, code) = match e {
        LocateError::NoSuchPort { .. } => (StatusCode::NOT_FOUND, "no_such_port"),
        LocateError::NoFrameYet { .. } => (StatusCode::SERVICE_UNAVAILABLE, "no_frame"),
        LocateError::TooFarAhead { .. } => (StatusCode::NOT_FOUND, "too_far_ahead"),
        LocateError::Timeout { .. } => (StatusCode::GATEWAY_TIMEOUT, "timeout"),
        LocateError::NotCompressed { .. } | LocateError::Skipped { .. } => {
            (StatusCode::NOT_FOUND, "not_compressed")
        }
        LocateError::Overwritten { .. } => (StatusCode::NOT_FOUND, "overwritten"),
        LocateError::NoFrame { .. } => (StatusCode::NOT_FOUND, "not_found"),
    };
    error_response(status, code, e.to_string())
}

/// The response for a located frame.
pub fn frame_response(
    service: &ImageService,
    port: usize,
    located: Located,
    exif: bool,
) -> HttpResponse {
    match located {
        Located::Snapshot(snap) => snapshot_response(&snap, exif),
        Located::Ring(info) => {
            let Some(store) = service.store(port) else {
                return locate_error(&LocateError::Overwritten {
                    frame: crate::frameno::FrameNo(info.frame()),
                    port,
                });
            };
            let header = store.record_header(&info, &*service.meta.get());
            let head = header.parts(exif);
            let body = RingBody::new(store.reader().clone(), info, head);
            let len = body.len() as usize;
            let mut response = Response::new(HttpBody::new(body));
            image_headers(&mut response, &info, len);
            response
        }
    }
}

pub async fn img(service: &ImageService, port: usize, query: &ImageQuery) -> HttpResponse {
    match locate(service, port, query.frame).await {
        Ok(located) => frame_response(service, port, located, query.exif.unwrap_or(true)),
        Err(e) => locate_error(&e),
    }
}

/// One MJPEG part's header (the boundary before it is sent with the part before).
pub fn part_header(snap: &FrameSnapshot, len: usize) -> Bytes {
    Bytes::from(format!(
        "Content-Type: image/jpeg\r\nContent-Length: {len}\r\nX-Frame-Number: {}\r\nX-Timestamp: {}\r\nX-Compressed-Us: {}\r\n\r\n",
        snap.frame(),
        Timestamp(snap.info.timestamp_us),
        snap.info.header.done_us()
    ))
}

/// A multipart/x-mixed-replace stream of every `every`-th frame of `port`.
pub fn mjpeg_stream(service: &ImageService, port: usize, every: u32, exif: bool) -> HttpResponse {
    let Some(mut rx) = service.hub.subscribe(port) else {
        return error_response(
            StatusCode::NOT_FOUND,
            "no_such_port",
            format!("port {port} has no image buffer"),
        );
    };
    // The newest frame at once, then each new one.
    rx.mark_changed();
    let mut pending = VecDeque::with_capacity(3);
    pending.push_back(Bytes::from_static(FIRST_BOUNDARY));
    let body = MjpegBody {
        waiting: None,
        rx: Some(rx),
        pending,
        next_due: None,
        every,
        exif,
    };
    let mut response = Response::new(HttpBody::new(body));
    let h = response.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static(MJPEG_CONTENT_TYPE));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    response
}

type Changed = Pin<Box<dyn Future<Output = (NewestFrame, bool)> + Send>>;

/// An MJPEG stream's body. Hyper polls it on the connection's thread when the socket can take
/// more, so a new frame goes from the image thread's `watch` to the socket with one wake-up and
/// its pieces in one write; a client that is still sending an older part simply sees the
/// newest frame when it next looks.
struct MjpegBody {
    /// Waiting for the next frame: owns the receiver meanwhile (`rx` is `None`).
    waiting: Option<Changed>,
    rx: Option<NewestFrame>,
    /// The part being sent: headers and the file's head; its data; the delimiter that ends
    /// it.
    pending: VecDeque<Bytes>,
    next_due: Option<FrameNo>,
    every: u32,
    exif: bool,
}

impl MjpegBody {
    /// The next frame from the watch; `Ready(None)` once the hub is gone.
    fn poll_frame_snapshot(
        &mut self,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Option<Arc<FrameSnapshot>>>> {
        if let Some(mut rx) = self.rx.take() {
            self.waiting = Some(Box::pin(async move {
                let alive = rx.changed().await.is_ok();
                (rx, alive)
            }));
        }
        let Some(waiting) = self.waiting.as_mut() else {
            return Poll::Ready(None);
        };
        let (mut rx, alive) = std::task::ready!(waiting.as_mut().poll(cx));
        self.waiting = None;
        if !alive {
            return Poll::Ready(None);
        }
        let snap = rx.borrow_and_update().clone();
        self.rx = Some(rx);
        Poll::Ready(Some(snap))
    }
}

impl Body for MjpegBody {
    type Data = Bytes;
    type Error = BoxError;
    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        let this = self.get_mut();
        loop {
            if let Some(piece) = this.pending.pop_front() {
                return Poll::Ready(Some(Ok(Frame::data(piece))));
            }
            let Some(snap) = std::task::ready!(this.poll_frame_snapshot(cx)) else {
                return Poll::Ready(None);
            };
            let Some(snap) = snap else { continue };
            if this
                .next_due
                .is_some_and(|due| FrameNo(snap.frame()).is_before(due))
            {
                continue;
            }
            this.next_due = Some(FrameNo(snap.frame()) + this.every);
            // The small pieces (part headers, SOI, Exif, tables: ≈ 1 KB) go as one copy: three
            // body chunks per frame fit one vectored write with chunked encoding's framing.
            let [soi, exif, tables, data] = snap.parts(this.exif);
            let len = soi.len() + exif.len() + tables.len() + data.len();
            let header = part_header(&snap, len);
            let mut head = BytesMut::with_capacity(header.len() + len - data.len());
            for piece in [header, soi, exif, tables] {
                head.extend_from_slice(&piece);
            }
            this.pending.push_back(head.freeze());
            this.pending.push_back(data);
            this.pending.push_back(Bytes::from_static(PART_END));
        }
    }
}

#[derive(Serialize)]
struct MetaReply {
    port: usize,
    frame: u32,
    timestamp_us: u64,
    timestamp: String,
    compressed_us: u64,
    color: &'static str,
    quality: u8,
    width: u16,
    height: u16,
    bayer_shift: u8,
    flip_h: bool,
    flip_v: bool,
    /// Entropy-coded bytes in the ring.
    data_bytes: usize,
    /// Bytes of the JPEG file (with Exif).
    file_bytes: usize,
    ring_offset: usize,
    settings: Option<FrameSettings>,
    histogram: Option<Vec<crate::circbuf::histogram::ColorSummary>>,
}

pub async fn meta(service: &ImageService, port: usize, query: &ImageQuery) -> HttpResponse {
    let located = match locate(service, port, query.frame).await {
        Ok(l) => l,
        Err(e) => return locate_error(&e),
    };
    let (info, snap) = match &located {
        Located::Snapshot(s) => (s.info, Some(s.clone())),
        Located::Ring(i) => (*i, None),
    };
    let settings = snap
        .as_ref()
        .and_then(|s| s.settings)
        .or_else(|| service.meta.frame_settings(port, info.frame()));
    let file_bytes = snap
        .as_ref()
        .map(|s| s.file_len(true))
        .unwrap_or(info.length() + 700);
    let reply = MetaReply {
        port,
        frame: info.frame(),
        timestamp_us: info.timestamp_us,
        timestamp: timestamp_text(info.timestamp_us),
        compressed_us: info.header.done_us(),
        color: info
            .header
            .color_mode()
            .map(|c| c.as_str())
            .unwrap_or("unknown"),
        quality: info.header.quality,
        width: info.header.width,
        height: info.header.height,
        bayer_shift: info.header.bayer_shift(),
        flip_h: info.header.flags & FLAG_FLIP_H != 0,
        flip_v: info.header.flags & FLAG_FLIP_V != 0,
        data_bytes: info.length(),
        file_bytes,
        ring_offset: info.offset,
        settings,
        histogram: snap
            .as_ref()
            .and_then(|s| s.histogram.as_ref())
            .map(|h| h.summary()),
    };
    json_response(StatusCode::OK, &reply)
}

#[derive(Serialize)]
struct ColorHistogram {
    color: &'static str,
    bins: Vec<u32>,
    cumulative: Vec<u64>,
    percentiles: Vec<f64>,
}

#[derive(Serialize)]
struct HistogramReply {
    port: usize,
    frame: u32,
    colors: Vec<ColorHistogram>,
    summary: Vec<crate::circbuf::histogram::ColorSummary>,
}

pub async fn histogram(service: &ImageService, port: usize, query: &ImageQuery) -> HttpResponse {
    let located = match locate(service, port, query.frame).await {
        Ok(l) => l,
        Err(e) => return locate_error(&e),
    };
    let Located::Snapshot(snap) = located else {
        return error_response(
            StatusCode::NOT_FOUND,
            "no_histogram",
            "histograms are kept for recent frames only",
        );
    };
    let Some(hist) = snap.histogram.as_ref() else {
        return error_response(
            StatusCode::NOT_FOUND,
            "no_histogram",
            format!("frame {} has no histogram", snap.frame()),
        );
    };
    let reply = HistogramReply {
        port,
        frame: snap.frame(),
        colors: (0..HIST_COLORS)
            .map(|c| ColorHistogram {
                color: HIST_COLOR_NAMES[c],
                bins: hist.bins[c].to_vec(),
                cumulative: hist.cumulative(c).to_vec(),
                percentiles: hist.percentiles(c),
            })
            .collect(),
        summary: hist.summary(),
    };
    json_response(StatusCode::OK, &reply)
}

/// Routes `/ports/{p}/{what}`; `None` if the path is not an image route.
pub async fn route(
    service: &ImageService,
    path: &str,
    query: Option<&str>,
) -> Option<HttpResponse> {
    let rest = path.strip_prefix("/ports/")?;
    let (port_text, what) = rest.split_once('/')?;
    if !matches!(what, "img" | "mjpeg" | "meta" | "histogram") {
        return None;
    }
    let Ok(port) = port_text.parse::<usize>() else {
        return Some(error_response(
            StatusCode::BAD_REQUEST,
            "bad_port",
            format!("port must be a number, got '{port_text}'"),
        ));
    };
    let query = match parse_query(query) {
        Ok(q) => q,
        Err(message) => {
            return Some(error_response(
                StatusCode::BAD_REQUEST,
                "bad_query",
                message,
            ));
        }
    };
    if service.store(port).is_none() {
        return Some(error_response(
            StatusCode::NOT_FOUND,
            "no_such_port",
            format!("port {port} has no image buffer"),
        ));
    }
    Some(match what {
        "img" => img(service, port, &query).await,
        "mjpeg" => mjpeg_stream(
            service,
            port,
            query.every.unwrap_or(1),
            query.exif.unwrap_or(false),
        ),
        "meta" => meta(service, port, &query).await,
        _ => histogram(service, port, &query).await,
    })
}
