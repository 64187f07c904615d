//! What every server shares below it, so the control socket, HTTP and the coming subsystems
//! (RTSP, Zenoh, recording) are siblings over one set of operations:
//!
//! - [`protocol`]: the request types and their pure parser, the stable error codes;
//! - [`ops`]: what each operation does (names to parameters, frame specs to frames, typed
//!   errors to codes), returning JSON the servers send as they are;
//! - [`link`]: the async link to the frame thread the operations post to.

pub mod link;
pub mod ops;
pub mod protocol;

pub use link::CameraLink;

/// A subsystem's section of `/api/v1/status` (e.g. `zenoh`), so the HTTP server can show it
/// without depending on the subsystem.
pub trait StatusSource: Send + Sync {
    fn status(&self) -> serde_json::Value;
}
