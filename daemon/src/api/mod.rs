//! What every server shares below it, so the control socket, HTTP and the coming subsystems
//! (RTSP, Zenoh, recording) are siblings over one set of operations:
//!
//! - [`protocol`]: the request types and their pure parser, the stable error codes;
//! - [`ops`]: what each operation does (names to parameters, frame specs to frames, typed
//!   errors to codes), returning JSON the servers send as they are;
//! - [`link`]: the async link to the frame thread the operations post to;
//! - [`tally`]: the servers' answered requests by op or method and outcome.

pub mod link;
pub mod ops;
pub mod protocol;
pub mod tally;

pub use link::CameraLink;

/// A subsystem's section of `/api/v1/status` (e.g. `zenoh`), so the HTTP server can show it
/// without depending on the subsystem.
pub trait StatusSource: Send + Sync {
    fn status(&self) -> serde_json::Value;
}

/// A server's connection and request counts for `/metrics` (implemented by the control and
/// RTSP servers), so the HTTP server can export them without depending on either.
pub trait ServerCounts: Send + Sync {
    /// Connections open now.
    fn connections(&self) -> usize;
    /// Sessions (RTSP), if the server has them.
    fn sessions(&self) -> Option<usize> {
        None
    }
    /// Requests answered since start by what was asked and how it was answered, if the
    /// server counts them.
    fn requests(&self) -> Option<&tally::RequestTally> {
        None
    }
}

/// The recorder as the servers see it (implemented by `record`), so that the control socket,
/// HTTP and Zenoh offer recording without depending on it. Every method returns at once: the
/// writing happens on the recorder's own threads.
pub trait RecordControl: Send + Sync {
    /// Checks a `record_start` and starts it; the answer names the recording and its files.
    fn start(
        &self,
        request: &protocol::RecordStartRequest,
    ) -> Result<serde_json::Value, ops::OpError>;
    /// Ends recordings after the newest frame compressed by now; the answer gives each port's
    /// last frame.
    fn stop(&self, recording: Option<&str>) -> Result<serde_json::Value, ops::OpError>;
    /// One recording's state, or every recording's.
    fn status(&self, recording: Option<&str>) -> Result<serde_json::Value, ops::OpError>;
    /// Becomes true once the named recording (every stopping one if `None`) has closed its
    /// files.
    fn closed(&self, recording: Option<&str>) -> tokio::sync::watch::Receiver<bool>;
    /// Recording events as they happen (started, rolled, dropped, finished, failed).
    fn events(&self) -> tokio::sync::broadcast::Receiver<serde_json::Value>;
}
