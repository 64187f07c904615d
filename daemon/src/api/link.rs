//! The async servers' link to the frame thread: posting requests and awaiting their answers
//! on the tokio runtime.
//!
//! A request's answer usually comes within microseconds, so the caller first spins briefly
//! for it (no wake-up to pay for), then awaits it. Awaited answers are woken through the
//! camera's reply pump: the frame thread writes the pump's eventfd, which this runtime's
//! reactor polls, and the pump task here wakes the waiting tasks — the frame thread itself
//! never touches the runtime's locks.

use std::os::fd::{AsRawFd, RawFd};
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::io::unix::AsyncFd;
use tokio::task::JoinHandle;

use crate::camera::{Camera, CameraBusy, Notify, ReplyPump, Request, Ticket};

/// How long a caller spins for an answer before it sleeps until woken.
pub const SPIN: Duration = Duration::from_micros(30);
/// How long a caller waits for the frame thread at most (it answers in microseconds; only a
/// stalled or stopped frame thread takes this long).
pub const CALL_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum LinkError {
    #[error(transparent)]
    Busy(#[from] CameraBusy),
    #[error("the camera's frame thread did not answer within {} s", CALL_TIMEOUT.as_secs())]
    NoAnswer,
}

/// The camera, as async code calls it.
pub struct CameraLink {
    camera: Camera,
    pump: Arc<ReplyPump>,
    task: JoinHandle<()>,
}

struct PumpFd(Arc<ReplyPump>);

impl AsRawFd for PumpFd {
    fn as_raw_fd(&self) -> RawFd {
        self.0.fd().as_raw_fd()
    }
}

impl CameraLink {
    /// Starts the reply pump on the current tokio runtime.
    pub fn start(camera: Camera) -> std::io::Result<Arc<Self>> {
        let pump = ReplyPump::new()?;
        // SAFETY: the descriptor belongs to the pump, which `PumpFd` keeps alive for as long as
        // the registration lasts; nothing else closes or replaces it.
        let readable = unsafe {
            AsyncFd::register_with_interest(PumpFd(pump.clone()), tokio::io::Interest::READABLE)?
        };
        let task = tokio::spawn(async move {
            loop {
                let Ok(mut guard) = readable.readable().await else {
                    return;
                };
                guard.clear_ready();
                readable.get_ref().0.drain();
            }
        });
        Ok(Arc::new(CameraLink { camera, pump, task }))
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Posts `request` to the frame thread and returns its answer.
    pub async fn call(&self, request: Request) -> Result<Request, LinkError> {
        answer(self.post(request)?).await
    }

    /// Posts `request` to the frame thread; [`answer`] awaits what it answers. Posting several
    /// before awaiting the first lets the frame thread serve them in one wake-up.
    pub fn post(&self, request: Request) -> Result<Ticket, LinkError> {
        Ok(self.camera.post(request, Notify::Pump(self.pump.clone()))?)
    }
}

/// The frame thread's answer to a posted request: spun for briefly, then awaited.
pub async fn answer(ticket: Ticket) -> Result<Request, LinkError> {
    if ticket.spin(SPIN) {
        if let Some(answer) = ticket.try_take() {
            return Ok(answer);
        }
    }
    tokio::time::timeout(CALL_TIMEOUT, ticket)
        .await
        .map_err(|_| LinkError::NoAnswer)
}

impl Drop for CameraLink {
    fn drop(&mut self) {
        self.task.abort();
    }
}
