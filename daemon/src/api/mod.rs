//! What every server shares below it: the operations of the camera's API in transport-free
//! form — the async link to the frame thread ([`link`]) — so the control socket, HTTP and the
//! coming subsystems (RTSP, Zenoh, recording) are siblings over one set of operations.

pub mod link;

pub use link::CameraLink;
