//! One control connection: lines in, responses and events out.
//!
//! Each connection has a reader (this task: reads lines and answers them in order), a writer
//! task draining one bounded queue into the socket, the `wait`s it has started (each a task
//! sending its answer when its frame comes) and its subscription's event tasks. When the
//! client disconnects, the reader sees the end of the stream and drops all of them: pending
//! waits are cancelled (their `FrameWait`s deregister), subscriptions stop.
//!
//! `set` and `get` are pipelined: while further complete request lines are already buffered,
//! the reader posts each to the frame thread and reads on (up to [`PIPELINE_DEPTH`]), then
//! collects the answers in request order — so a client that sends many requests without
//! waiting has them served in one wake-up of the frame thread, not one each. Any other op, and
//! a pause in the input, first sends every answer still owed.
//!
//! Nothing here can hold up the frame thread or another client: framepars calls are short
//! (see [`crate::api::ops`]); answers wait for queue space — a client that does not read its
//! answers only stops its own requests being read —, events never wait: when the queue is
//! full they are counted and the client later gets one `lagged` event with the count.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncWrite, AsyncWriteExt, BufReader};
use tokio::sync::mpsc::{self, error::TrySendError};
use tokio::task::JoinSet;

use super::Shared;
use crate::api::ops::{self, OpError, PostedOp};
use crate::api::protocol::{
    MAX_LINE_BYTES, Op, RequestId, SubscribeRequest, WaitRequest, code, parse_request,
    token_matches,
};
use crate::api::tally::Outcome;
use crate::camera::Camera;
use crate::frameno::FrameNo;
use crate::framepars::params::ParamDef;

/// `set`/`get` requests of one connection posted to the frame thread before their answers
/// are collected.
pub const PIPELINE_DEPTH: usize = 32;
/// Waits one connection may have pending.
pub const MAX_WAITS: usize = 256;
/// A request line that has started must be complete within this time.
pub const LINE_TIMEOUT: Duration = Duration::from_secs(10);
/// Frames (or images) reported at once after a subscriber's task fell behind; older ones are
/// counted as skipped.
const MAX_CATCH_UP: u32 = 64;
/// Bytes gathered into one socket write.
const WRITE_BATCH: usize = 64 * 1024;
/// After a framing error the client is told why and its further input read and dropped — at
/// most this long and this much — so that it sees the error and a clean end of stream rather
/// than a reset (a Unix socket closed with unread input resets its peer).
const DRAIN_TIME: Duration = Duration::from_secs(1);
const DRAIN_BYTES: u64 = 16 << 20;

/// How the client is connected: TCP clients must send the token with every request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Unix,
    Tcp,
}

/// A response or an event, serialized, newline-terminated.
type Message = Vec<u8>;

fn message(value: &Value) -> Message {
    let mut bytes = serde_json::to_vec(value).unwrap_or_else(|_| b"{}".to_vec());
    bytes.push(b'\n');
    bytes
}

/// A failed response (see [`ops::response`]) to no request (a refused connection).
pub fn error_message(id: &RequestId, error: &OpError) -> Message {
    message(&ops::response(id, Err(error.clone())))
}

/// The op label of requests that did not parse (their code says why).
const INVALID_OP: &str = "invalid";

/// The answer to a request for `op`, counted in the server's tally as it is made: every
/// answer to a request is made here, so each is counted exactly once.
fn answer(
    shared: &Shared,
    op: &'static str,
    id: &RequestId,
    result: Result<Value, OpError>,
) -> Message {
    let outcome = match &result {
        Ok(_) => Outcome::Code("ok"),
        Err(error) => Outcome::Code(error.code),
    };
    shared.requests.count(op, outcome);
    message(&ops::response(id, result))
}

enum LineRead {
    Line,
    Eof,
    TooLong,
    Stalled,
}

/// Reads one line into `line` (newline and a trailing CR removed), never buffering more than
/// [`MAX_LINE_BYTES`].
async fn read_line<R: AsyncRead + Unpin>(
    reader: &mut BufReader<R>,
    line: &mut Vec<u8>,
) -> std::io::Result<LineRead> {
    line.clear();
    loop {
        let filled = if line.is_empty() {
            reader.fill_buf().await
        } else {
            match tokio::time::timeout(LINE_TIMEOUT, reader.fill_buf()).await {
                Ok(filled) => filled,
                Err(_) => return Ok(LineRead::Stalled),
            }
        };
        let available = filled?;
        if available.is_empty() {
            // End of stream; a partial line is dropped unanswered (nobody is left to read it).
            return Ok(LineRead::Eof);
        }
        let newline = available.iter().position(|&b| b == b'\n');
        let take = newline.unwrap_or(available.len());
        if line.len() + take > MAX_LINE_BYTES {
            return Ok(LineRead::TooLong);
        }
        line.extend_from_slice(&available[..take]);
        reader.consume(take + usize::from(newline.is_some()));
        if newline.is_some() {
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            return Ok(LineRead::Line);
        }
    }
}

/// Writes queued messages, batching what is already queued into one write.
async fn write_loop<W: AsyncWrite + Unpin>(mut writer: W, mut queue: mpsc::Receiver<Message>) {
    let mut batch = Vec::with_capacity(WRITE_BATCH);
    while let Some(first) = queue.recv().await {
        batch.extend_from_slice(&first);
        while batch.len() < WRITE_BATCH {
            match queue.try_recv() {
                Ok(more) => batch.extend_from_slice(&more),
                Err(_) => break,
            }
        }
        if writer.write_all(&batch).await.is_err() {
            return;
        }
        batch.clear();
    }
    let _ = writer.shutdown().await;
}

/// Serves one connection until the client goes away (or breaks the protocol's framing).
pub async fn serve_connection<S>(stream: S, shared: Arc<Shared>, transport: Transport)
where
    S: AsyncRead + AsyncWrite + Send + 'static,
{
    let (read_half, write_half) = tokio::io::split(stream);
    let (out, queue) = mpsc::channel(shared.settings.event_queue);
    let writer = tokio::spawn(write_loop(write_half, queue));
    let mut session = Session {
        shared,
        transport,
        out,
        owed: VecDeque::with_capacity(PIPELINE_DEPTH),
        waits: JoinSet::new(),
        subscription: None,
    };
    let mut reader = BufReader::with_capacity(16 * 1024, read_half);
    let mut line = Vec::with_capacity(1024);
    // Set when the input is no longer a sequence of lines: said once, then the end.
    let framing_error = loop {
        let more_buffered = reader.buffer().contains(&b'\n');
        if !more_buffered || session.owed.len() >= PIPELINE_DEPTH {
            // The client may be waiting for these before it sends more.
            if !session.pay_owed().await {
                break None;
            }
        }
        match read_line(&mut reader, &mut line).await {
            Ok(LineRead::Line) => {
                if line.iter().all(u8::is_ascii_whitespace) {
                    continue;
                }
                if !session.handle_line(&line).await {
                    break None;
                }
            }
            Ok(LineRead::TooLong) => {
                break Some(OpError::new(
                    code::LINE_TOO_LONG,
                    format!(
                        "request lines end with a newline within {MAX_LINE_BYTES} bytes; closing"
                    ),
                ));
            }
            Ok(LineRead::Stalled) => {
                break Some(OpError::new(
                    code::TIMEOUT,
                    format!(
                        "a request line was not completed within {} s; closing",
                        LINE_TIMEOUT.as_secs()
                    ),
                ));
            }
            Ok(LineRead::Eof) | Err(_) => break None,
        }
    };
    // A client that half-closes after its last request still reads the answers.
    if session.pay_owed().await {
        if let Some(error) = framing_error.clone() {
            let message = answer(&session.shared, INVALID_OP, &RequestId::none(), Err(error));
            session.send(message).await;
        }
    }
    // Cancels the waits and the subscription; the writer ends once their queue handles are
    // gone and what is queued is written, and shuts the sending side.
    drop(session);
    let _ = writer.await;
    if framing_error.is_some() {
        let mut rest = tokio::io::AsyncReadExt::take(reader, DRAIN_BYTES);
        let mut sink = tokio::io::sink();
        let drain = tokio::io::copy(&mut rest, &mut sink);
        let _ = tokio::time::timeout(DRAIN_TIME, drain).await;
    }
}

/// An answer the connection owes, in request order.
enum Owed {
    /// Posted to the frame thread (by op `.1`), not yet answered.
    Posted(RequestId, &'static str, PostedOp),
    /// Known already, but behind a posted one.
    Ready(Message),
}

struct Session {
    shared: Arc<Shared>,
    transport: Transport,
    out: mpsc::Sender<Message>,
    /// Answers owed, oldest first (at most [`PIPELINE_DEPTH`] posted).
    owed: VecDeque<Owed>,
    waits: JoinSet<()>,
    /// Event tasks of the current subscription (dropping the set stops them).
    subscription: Option<JoinSet<()>>,
}

impl Session {
    /// Queues a message; false once the writer is gone.
    async fn send(&self, message: Message) -> bool {
        self.out.send(message).await.is_ok()
    }

    async fn reply(
        &self,
        op: &'static str,
        id: &RequestId,
        result: Result<Value, OpError>,
    ) -> bool {
        self.send(answer(&self.shared, op, id, result)).await
    }

    /// Sends `message` now, or behind the answers still owed; false once the writer is gone.
    async fn answer_in_order(&mut self, message: Message) -> bool {
        if self.owed.is_empty() {
            self.send(message).await
        } else {
            self.owed.push_back(Owed::Ready(message));
            true
        }
    }

    /// Sends every answer owed, in order, awaiting those the frame thread has not given yet;
    /// false once the writer is gone. They go to the writer as one message: one hand-over
    /// (and one wake-up of the writer) per batch, not one per answer.
    async fn pay_owed(&mut self) -> bool {
        let mut batch: Option<Message> = None;
        while let Some(owed) = self.owed.pop_front() {
            let message = match owed {
                Owed::Posted(id, name, op) => answer(&self.shared, name, &id, op.answer().await),
                Owed::Ready(message) => message,
            };
            match &mut batch {
                None => batch = Some(message),
                Some(batch) => batch.extend_from_slice(&message),
            }
        }
        match batch {
            Some(batch) => self.send(batch).await,
            None => true,
        }
    }

    /// A posted `set`/`get` joins the answers owed; one refused before posting is answered in
    /// its turn.
    async fn owe(
        &mut self,
        name: &'static str,
        id: RequestId,
        posted: Result<PostedOp, OpError>,
    ) -> bool {
        match posted {
            Ok(op) => {
                self.owed.push_back(Owed::Posted(id, name, op));
                true
            }
            Err(error) => {
                let message = answer(&self.shared, name, &id, Err(error));
                self.answer_in_order(message).await
            }
        }
    }

    fn authorize(&self, token: Option<&str>) -> Result<(), OpError> {
        let expected = self.shared.settings.token.as_deref();
        match (self.transport, expected, token) {
            (_, Some(expected), Some(given)) if token_matches(expected, given) => Ok(()),
            (Transport::Unix, _, None) | (Transport::Unix, None, Some(_)) => Ok(()),
            (Transport::Tcp, _, None) => Err(OpError::new(
                code::UNAUTHORIZED,
                "TCP control requests must carry the configured \"token\"",
            )),
            _ => Err(OpError::new(code::UNAUTHORIZED, "wrong token")),
        }
    }

    /// Answers one line; false when the connection should end.
    async fn handle_line(&mut self, line: &[u8]) -> bool {
        let request = match parse_request(line) {
            Ok(request) => request,
            Err(e) => {
                let id = e.id.clone();
                let message = answer(&self.shared, INVALID_OP, &id, Err(OpError::from(e)));
                return self.answer_in_order(message).await;
            }
        };
        let id = request.id;
        let name = request.op.name();
        if let Err(e) = self.authorize(request.token.as_deref()) {
            let message = answer(&self.shared, name, &id, Err(e));
            return self.answer_in_order(message).await;
        }
        // Ops other than set/get see (and answer after) everything before them.
        if !matches!(request.op, Op::Set(_) | Op::Get(_)) && !self.pay_owed().await {
            return false;
        }
        match request.op {
            Op::Set(set) => {
                let posted = ops::post_set(&self.shared.link, &set);
                self.owe(name, id, posted).await
            }
            Op::Get(get) => {
                let posted = ops::post_get(&self.shared.link, &get);
                self.owe(name, id, posted).await
            }
            Op::Params { all } => self.reply(name, &id, Ok(ops::param_table(all))).await,
            Op::Status {} => self.reply(name, &id, Ok(self.status())).await,
            Op::Wait(wait) => match self.start_wait(&id, &wait) {
                Ok(()) => true,
                Err(e) => self.reply(name, &id, Err(e)).await,
            },
            Op::Subscribe(sub) => self.subscribe(id, &sub).await,
            Op::Unsubscribe {} => {
                let was = self.subscription.take().is_some();
                self.reply(name, &id, Ok(json!({ "unsubscribed": was })))
                    .await
            }
            op @ (Op::RecordStart(_) | Op::RecordStop(_) | Op::RecordStatus { .. }) => {
                let result = ops::record(self.shared.record.as_deref(), &op).await;
                self.reply(name, &id, result).await
            }
        }
    }

    fn status(&self) -> Value {
        let shared = &self.shared;
        let camera = shared.link.camera();
        let ports = ops::port_clocks(camera);
        json!({
            "camera": camera.status().report(),
            "ports": ports,
            "control": {
                "clients": shared.clients_connected(),
                "max_clients": shared.settings.max_clients,
                "requests": shared.requests.total(),
                "events_skipped": shared.events_skipped.load(Ordering::Relaxed),
                "tcp": shared.settings.tcp.map(|a| a.to_string()),
            },
        })
    }

    fn start_wait(&mut self, id: &RequestId, wait: &WaitRequest) -> Result<(), OpError> {
        while self.waits.try_join_next().is_some() {}
        if self.waits.len() >= MAX_WAITS {
            return Err(OpError::new(
                code::TOO_MANY_WAITS,
                format!("a connection may have at most {MAX_WAITS} waits pending"),
            )
            .with("max", MAX_WAITS));
        }
        // Refused at once (bad frame, too far ahead) rather than from the task.
        let (clock, target) = ops::wait_target(self.shared.link.camera(), wait)?;
        let timeout_ms = wait.timeout_ms;
        let out = self.out.clone();
        let shared = self.shared.clone();
        let id = id.clone();
        self.waits.spawn(async move {
            let result = ops::wait_on(clock, target, timeout_ms).await;
            let _ = out.send(answer(&shared, "wait", &id, result)).await;
        });
        Ok(())
    }

    async fn subscribe(&mut self, id: RequestId, sub: &SubscribeRequest) -> bool {
        let camera = self.shared.link.camera().clone();
        let ports: Vec<usize> = if sub.ports.is_empty() {
            (0..camera.ports()).collect()
        } else {
            sub.ports.clone()
        };
        for &port in &ports {
            if let Err(e) = ops::check_port(&camera, port) {
                return self.reply("subscribe", &id, Err(e)).await;
            }
        }
        let defs = match ops::event_names(&sub.names) {
            Ok(defs) => defs,
            Err(e) => return self.reply("subscribe", &id, Err(e)).await,
        };
        let images = self.shared.images.clone().filter(|_| sub.images);
        let record = self.shared.record.clone().filter(|_| sub.record);
        if sub.record && record.is_none() && !sub.frames && !sub.images {
            let e = OpError::new(
                code::RECORDING_OFF,
                "recording is off: no [record] roots are configured",
            );
            return self.reply("subscribe", &id, Err(e)).await;
        }
        // A new subscription replaces the old one; its answer precedes its first event.
        self.subscription = None;
        let reply = json!({
            "subscription": id,
            "ports": ports,
            "frames": sub.frames,
            "images": images.is_some(),
            "record": record.is_some(),
            "names": defs.iter().map(|d| d.name.clone()).collect::<Vec<_>>(),
        });
        if !self.reply("subscribe", &id, Ok(reply)).await {
            return false;
        }
        let sink = Arc::new(EventSink {
            subscription: id,
            out: self.out.clone(),
            skipped: AtomicU64::new(0),
            shared: self.shared.clone(),
        });
        let defs: Arc<[&'static ParamDef]> = defs.into();
        let mut tasks = JoinSet::new();
        for port in ports {
            if sub.frames {
                tasks.spawn(frame_events(
                    sink.clone(),
                    camera.clone(),
                    port,
                    defs.clone(),
                ));
            }
            if let Some(images) = &images {
                tasks.spawn(image_events(sink.clone(), images.clone(), port));
            }
        }
        if let Some(record) = record {
            tasks.spawn(record_events(sink.clone(), record.events()));
        }
        self.subscription = Some(tasks);
        true
    }
}

/// Where one subscription's events go, with its count of events skipped for lack of room.
struct EventSink {
    subscription: RequestId,
    out: mpsc::Sender<Message>,
    skipped: AtomicU64,
    shared: Arc<Shared>,
}

impl EventSink {
    fn skip(&self, n: u64) {
        self.skipped.fetch_add(n, Ordering::Relaxed);
        self.shared.events_skipped.fetch_add(n, Ordering::Relaxed);
    }

    /// Queues an event built only if there is room (first a `lagged` event if some were
    /// skipped); false once the connection is gone.
    fn emit(&self, build: impl FnOnce() -> Value) -> bool {
        if self.out.is_closed() {
            return false;
        }
        let pending = self.skipped.load(Ordering::Relaxed);
        if pending > 0 {
            let lagged = json!({
                "event": "lagged",
                "subscription": self.subscription,
                "skipped": pending,
            });
            match self.out.try_send(message(&lagged)) {
                Ok(()) => {
                    self.skipped.fetch_sub(pending, Ordering::Relaxed);
                }
                Err(TrySendError::Full(_)) => {
                    self.skip(1);
                    return true;
                }
                Err(TrySendError::Closed(_)) => return false,
            }
        }
        if self.out.capacity() == 0 {
            self.skip(1);
            return true;
        }
        match self.out.try_send(message(&build())) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.skip(1);
                true
            }
            Err(TrySendError::Closed(_)) => false,
        }
    }
}

/// The frames of `first..=last` to report, at most [`MAX_CATCH_UP`] (the newest); the others
/// are counted as skipped.
fn catch_up(sink: &EventSink, first: FrameNo, last: FrameNo) -> FrameNo {
    let count = (last - first) as i64 + 1;
    if count > MAX_CATCH_UP as i64 {
        sink.skip((count - MAX_CATCH_UP as i64) as u64);
        last - (MAX_CATCH_UP - 1)
    } else {
        first
    }
}

/// Frame events of one port: every frame start, with the settings in effect for it (from the
/// past ring, so a task woken late still reports each frame it missed).
async fn frame_events(
    sink: Arc<EventSink>,
    camera: Camera,
    port: usize,
    defs: Arc<[&'static ParamDef]>,
) {
    let Some(view) = camera.port(port) else {
        return;
    };
    let clock = view.clock.clone();
    let mut next = clock.now().frame + 1;
    loop {
        let tick = clock.wait_for(next).await;
        if tick.frame.is_before(next) {
            return; // the clock was closed: the camera is stopping
        }
        let mut frame = catch_up(&sink, next, tick.frame);
        loop {
            let alive = sink.emit(|| {
                let (timestamp_us, settings) =
                    ops::frame_settings(view, frame, &defs).unwrap_or_default();
                json!({
                    "event": "frame",
                    "subscription": sink.subscription,
                    "port": port,
                    "frame": frame.get(),
                    "timestamp_us": timestamp_us,
                    "settings": settings,
                })
            });
            if !alive {
                return;
            }
            if frame == tick.frame {
                break;
            }
            frame += 1;
        }
        next = tick.frame + 1;
    }
}

/// Recording events, as the recorder sends them (a subscriber that falls behind the
/// recorder's queue is told how many it missed).
async fn record_events(sink: Arc<EventSink>, mut events: tokio::sync::broadcast::Receiver<Value>) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        match events.recv().await {
            Ok(mut event) => {
                event["subscription"] = sink.subscription.0.clone();
                if !sink.emit(|| event) {
                    return;
                }
            }
            Err(RecvError::Lagged(n)) => sink.skip(n),
            Err(RecvError::Closed) => return,
        }
    }
}

/// Image-ready events of one port: each frame the image thread has stored.
async fn image_events(sink: Arc<EventSink>, images: Arc<crate::images::ImageService>, port: usize) {
    let (Some(mut newest), Some(store)) = (images.hub.subscribe(port), images.store(port).cloned())
    else {
        return;
    };
    let mut last = newest
        .borrow_and_update()
        .as_ref()
        .map(|s| FrameNo(s.frame()));
    while newest.changed().await.is_ok() {
        let Some(frame) = newest
            .borrow_and_update()
            .as_ref()
            .map(|s| FrameNo(s.frame()))
        else {
            continue;
        };
        let first = match last {
            Some(l) if frame.is_after(l) => l + 1,
            Some(_) => continue,
            None => frame,
        };
        last = Some(frame);
        let mut at = catch_up(&sink, first, frame);
        loop {
            // Frames the compressor skipped are not in the store: nothing to report for them.
            if let Some(info) = store.info(at.get()) {
                let alive = sink.emit(|| {
                    json!({
                        "event": "image",
                        "subscription": sink.subscription,
                        "port": port,
                        "frame": at.get(),
                        "timestamp_us": info.timestamp_us,
                        "bytes": info.length(),
                    })
                });
                if !alive {
                    return;
                }
            }
            if at == frame {
                break;
            }
            at += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn lines_are_bounded_and_split() {
        let data: &[u8] = b"{\"a\":1}\r\n\n{\"b\":2}\npartial";
        let mut reader = BufReader::new(data);
        let mut line = Vec::new();
        assert!(matches!(
            read_line(&mut reader, &mut line).await,
            Ok(LineRead::Line)
        ));
        assert_eq!(line, b"{\"a\":1}");
        assert!(matches!(
            read_line(&mut reader, &mut line).await,
            Ok(LineRead::Line)
        ));
        assert!(line.is_empty());
        assert!(matches!(
            read_line(&mut reader, &mut line).await,
            Ok(LineRead::Line)
        ));
        assert!(matches!(
            read_line(&mut reader, &mut line).await,
            Ok(LineRead::Eof)
        ));
        let flood = vec![b'x'; MAX_LINE_BYTES + 10];
        let mut reader = BufReader::new(flood.as_slice());
        assert!(matches!(
            read_line(&mut reader, &mut line).await,
            Ok(LineRead::TooLong)
        ));
    }
}
