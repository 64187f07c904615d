//! A small blocking client of the control protocol, used by `camctl`, the integration tests
//! and the benchmark; also the table of `camctl` exit codes per error class.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

use serde_json::{Map, Value};
use thiserror::Error;

use crate::api::protocol::{MAX_LINE_BYTES, code};

/// Exit codes of `camctl`, one per error class (docs/control-protocol.md lists them).
pub mod exit {
    pub const OK: u8 = 0;
    /// Anything not classified below (an internal error of the daemon, a malformed reply).
    pub const FAILURE: u8 = 1;
    /// The command line is wrong (clap's own code).
    pub const USAGE: u8 = 2;
    /// The daemon cannot be reached, or the connection broke.
    pub const CONNECTION: u8 = 3;
    /// The daemon refused the request's form: bad_request, invalid_json, line_too_long,
    /// unknown_op.
    pub const BAD_REQUEST: u8 = 4;
    pub const UNKNOWN_PARAMETER: u8 = 5;
    /// out_of_range or read_only: the value cannot be written.
    pub const INVALID_VALUE: u8 = 6;
    pub const TOO_LATE: u8 = 7;
    pub const TOO_EARLY: u8 = 8;
    /// The port, or the frame's record, does not exist: no_such_port, not_kept,
    /// no_longer_available.
    pub const NOT_AVAILABLE: u8 = 9;
    /// A limit was hit: queue_full, too_many_waits, too_many_clients.
    pub const BUSY: u8 = 10;
    pub const TIMEOUT: u8 = 11;
    pub const UNAUTHORIZED: u8 = 12;
    /// hardware, partial, shutting_down: the camera could not do it.
    pub const CAMERA: u8 = 13;
}

/// The exit code for an error code of the protocol.
pub fn exit_code_for(error: &str) -> u8 {
    match error {
        code::BAD_REQUEST | code::INVALID_JSON | code::LINE_TOO_LONG | code::UNKNOWN_OP => {
            exit::BAD_REQUEST
        }
        code::UNKNOWN_PARAMETER => exit::UNKNOWN_PARAMETER,
        code::OUT_OF_RANGE | code::READ_ONLY => exit::INVALID_VALUE,
        code::AE_ACTIVE | code::WB_ACTIVE => exit::INVALID_VALUE,
        code::TOO_LATE => exit::TOO_LATE,
        code::TOO_EARLY => exit::TOO_EARLY,
        code::NO_SUCH_PORT | code::NOT_KEPT | code::NO_LONGER_AVAILABLE => exit::NOT_AVAILABLE,
        code::QUEUE_FULL | code::TOO_MANY_WAITS | code::TOO_MANY_CLIENTS => exit::BUSY,
        code::TIMEOUT => exit::TIMEOUT,
        code::UNAUTHORIZED => exit::UNAUTHORIZED,
        code::HARDWARE | code::PARTIAL | code::SHUTTING_DOWN => exit::CAMERA,
        _ => exit::FAILURE,
    }
}

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("connection: {0}")]
    Io(#[from] std::io::Error),
    #[error("the daemon closed the connection")]
    Closed,
    #[error("unexpected reply: {0}")]
    BadReply(String),
    /// The daemon answered with an error.
    #[error("{code}: {message}")]
    Daemon {
        code: String,
        message: String,
        /// The whole error response.
        body: Value,
    },
}

impl ClientError {
    pub fn exit_code(&self) -> u8 {
        match self {
            ClientError::Io(_) | ClientError::Closed => exit::CONNECTION,
            ClientError::BadReply(_) => exit::FAILURE,
            ClientError::Daemon { code, .. } => exit_code_for(code),
        }
    }

    /// The protocol's error code, for a daemon error.
    pub fn code(&self) -> Option<&str> {
        match self {
            ClientError::Daemon { code, .. } => Some(code),
            _ => None,
        }
    }
}

enum Stream {
    Unix(UnixStream),
    Tcp(TcpStream),
}

impl Stream {
    fn try_clone(&self) -> std::io::Result<Stream> {
        Ok(match self {
            Stream::Unix(s) => Stream::Unix(s.try_clone()?),
            Stream::Tcp(s) => Stream::Tcp(s.try_clone()?),
        })
    }
    fn set_read_timeout(&self, timeout: Option<Duration>) -> std::io::Result<()> {
        match self {
            Stream::Unix(s) => s.set_read_timeout(timeout),
            Stream::Tcp(s) => s.set_read_timeout(timeout),
        }
    }
}

impl Read for Stream {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Stream::Unix(s) => s.read(buf),
            Stream::Tcp(s) => s.read(buf),
        }
    }
}

impl Write for Stream {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Stream::Unix(s) => s.write(buf),
            Stream::Tcp(s) => s.write(buf),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Stream::Unix(s) => s.flush(),
            Stream::Tcp(s) => s.flush(),
        }
    }
}

/// One connection to the daemon.
pub struct Client {
    reader: BufReader<Stream>,
    writer: Stream,
    token: Option<String>,
    next_id: u64,
    /// Events read while waiting for a response, in order.
    events: VecDeque<Value>,
}

impl Client {
    pub fn connect_unix(path: &Path) -> std::io::Result<Self> {
        Self::new(Stream::Unix(UnixStream::connect(path)?), None)
    }

    /// TCP: every request carries `token`.
    pub fn connect_tcp(addr: SocketAddr, token: Option<String>) -> std::io::Result<Self> {
        let stream = TcpStream::connect(addr)?;
        stream.set_nodelay(true)?;
        Self::new(Stream::Tcp(stream), token)
    }

    fn new(stream: Stream, token: Option<String>) -> std::io::Result<Self> {
        Ok(Client {
            reader: BufReader::new(stream.try_clone()?),
            writer: stream,
            token,
            next_id: 1,
            events: VecDeque::new(),
        })
    }

    /// Sends the token with requests over a Unix socket too.
    pub fn with_token(mut self, token: Option<String>) -> Self {
        self.token = token;
        self
    }

    /// Longest wait for a message (`None`: forever).
    pub fn set_read_timeout(&self, timeout: Option<Duration>) -> std::io::Result<()> {
        self.reader.get_ref().set_read_timeout(timeout)
    }

    /// Sends a request `op` with `fields` (an object) and returns its id.
    pub fn send(&mut self, op: &str, fields: Value) -> Result<u64, ClientError> {
        let id = self.next_id;
        self.next_id += 1;
        let mut line = request(id, op, fields, self.token.as_deref())?;
        line.push(b'\n');
        self.writer.write_all(&line)?;
        Ok(id)
    }

    /// Sends raw bytes as they are (for tests of hostile input).
    pub fn send_raw(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.writer.write_all(bytes)
    }

    /// Reads the next message off the socket (a response or an event).
    fn read_line(&mut self) -> Result<Value, ClientError> {
        let mut line = Vec::new();
        let limit = (MAX_LINE_BYTES * 16) as u64;
        let n = (&mut self.reader)
            .take(limit)
            .read_until(b'\n', &mut line)?;
        if n == 0 {
            return Err(ClientError::Closed);
        }
        serde_json::from_slice(&line)
            .map_err(|e| ClientError::BadReply(format!("{e}: {}", String::from_utf8_lossy(&line))))
    }

    /// The next message: events read earlier first, then the socket.
    pub fn next_message(&mut self) -> Result<Value, ClientError> {
        match self.events.pop_front() {
            Some(event) => Ok(event),
            None => self.read_line(),
        }
    }

    /// Waits for the response to request `id` (events arriving meanwhile are kept for
    /// [`Self::next_message`]; responses to other ids are dropped).
    pub fn response(&mut self, id: u64) -> Result<Value, ClientError> {
        loop {
            let message = self.read_line()?;
            if message.get("event").is_some() {
                self.events.push_back(message);
                continue;
            }
            if message.get("id").and_then(Value::as_u64) == Some(id) {
                return into_result(message);
            }
            if message.get("id") == Some(&Value::Null) {
                // The daemon is closing the connection on us (line too long, too many clients).
                return into_result(message);
            }
        }
    }

    /// A request and its result.
    pub fn call(&mut self, op: &str, fields: Value) -> Result<Value, ClientError> {
        let id = self.send(op, fields)?;
        self.response(id)
    }
}

/// Request `id`: `op` with `fields` (an object, or null for none) and the token, as JSON
/// (without the newline the socket needs).
pub fn request(
    id: u64,
    op: &str,
    fields: Value,
    token: Option<&str>,
) -> Result<Vec<u8>, ClientError> {
    let mut request = match fields {
        Value::Object(map) => map,
        Value::Null => Map::new(),
        other => {
            return Err(ClientError::BadReply(format!(
                "request fields must be an object, not {other}"
            )));
        }
    };
    request.insert("id".into(), Value::from(id));
    request.insert("op".into(), Value::from(op));
    if let Some(token) = token {
        request.insert("token".into(), Value::from(token));
    }
    serde_json::to_vec(&Value::Object(request)).map_err(|e| ClientError::BadReply(e.to_string()))
}

/// A response to its `result`, or the daemon's error.
pub fn into_result(mut message: Value) -> Result<Value, ClientError> {
    match message.get("ok").and_then(Value::as_bool) {
        Some(true) => Ok(message
            .get_mut("result")
            .map(Value::take)
            .unwrap_or(Value::Null)),
        Some(false) => Err(ClientError::Daemon {
            code: message
                .get("error")
                .and_then(Value::as_str)
                .unwrap_or("unknown")
                .to_string(),
            message: message
                .get("message")
                .and_then(Value::as_str)
                .unwrap_or("")
                .to_string(),
            body: message,
        }),
        None => Err(ClientError::BadReply(message.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_error_code_has_a_class() {
        let classified = [
            code::INVALID_JSON,
            code::LINE_TOO_LONG,
            code::BAD_REQUEST,
            code::UNKNOWN_OP,
            code::UNAUTHORIZED,
            code::UNKNOWN_PARAMETER,
            code::READ_ONLY,
            code::OUT_OF_RANGE,
            code::TOO_LATE,
            code::TOO_EARLY,
            code::NO_SUCH_PORT,
            code::NOT_KEPT,
            code::NO_LONGER_AVAILABLE,
            code::QUEUE_FULL,
            code::PARTIAL,
            code::TOO_MANY_WAITS,
            code::TOO_MANY_CLIENTS,
            code::TIMEOUT,
            code::SHUTTING_DOWN,
            code::HARDWARE,
            code::AE_ACTIVE,
            code::WB_ACTIVE,
        ];
        for c in classified {
            assert_ne!(exit_code_for(c), exit::FAILURE, "{c}");
        }
        assert_eq!(exit_code_for(code::INTERNAL), exit::FAILURE);
        assert_ne!(
            exit_code_for(code::TOO_LATE),
            exit_code_for(code::TOO_EARLY)
        );
    }

    #[test]
    fn responses_become_results() {
        let ok = serde_json::json!({"id": 1, "ok": true, "result": {"frame": 5}});
        assert_eq!(into_result(ok).unwrap()["frame"], 5);
        let err = serde_json::json!({"id": 1, "ok": false, "error": "too_late", "message": "m"});
        assert_eq!(into_result(err).unwrap_err().exit_code(), exit::TOO_LATE);
    }
}
