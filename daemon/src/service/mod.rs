//! Running as a system service on the camera: what systemd and the real-time kernel expect.
//!
//! - [`notify`]: the sd_notify client (`READY=1`, `STOPPING=1`, `STATUS=`, `WATCHDOG=1`);
//! - [`watchdog`]: `WatchdogSec=` pings, sent only while the frame thread's heartbeat moves;
//! - [`realtime`]: `mlockall`, SCHED_FIFO and CPU affinity for the frame thread;
//! - [`activation`]: listening sockets passed by `camd.socket`;
//! - [`fault`]: simulator-only fault injection that lets tests stall the frame thread.
//!
//! [`FrameThreadSetup`] is what the frame thread applies to itself as it starts (the camera's
//! frame-thread hooks); [`raise_descriptor_limit`] makes room for the descriptors camd's
//! connection and buffer limits can use.

pub mod activation;
pub mod fault;
pub mod notify;
pub mod realtime;
pub mod watchdog;

use std::time::{Duration, Instant};

pub use fault::SimFault;
pub use notify::Notifier;
pub use realtime::{RealtimeSettings, ThreadPolicy};

/// What the frame thread sets up for itself: its real-time policy and, in the simulator
/// only, an injected fault.
#[derive(Debug, Clone, Copy, Default)]
pub struct FrameThreadSetup {
    pub policy: ThreadPolicy,
    pub fault: Option<SimFault>,
}

impl FrameThreadSetup {
    /// The setup for a backend: fault injection is for tests of the simulator; real hardware
    /// never gets it.
    pub fn for_backend(
        backend: crate::hw::BackendKind,
        policy: ThreadPolicy,
        fault: Option<SimFault>,
    ) -> Self {
        FrameThreadSetup {
            policy,
            fault: match backend {
                crate::hw::BackendKind::Sim => fault,
                crate::hw::BackendKind::Hw => None,
            },
        }
    }

    /// Called first thing on the frame thread: applies the real-time policy to this thread
    /// only (one warning line when the system does not permit it; the thread then runs with
    /// normal scheduling) and arms the injected fault, if any.
    pub fn enter_frame_thread(&self) -> FrameThreadFault {
        if !self.policy.is_default() {
            let (applied, result) = realtime::apply_to_current_thread(&self.policy);
            match result {
                Ok(()) => tracing::info!(
                    fifo_priority = applied.fifo_priority,
                    cpu = applied.cpu,
                    "frame thread real-time scheduling applied"
                ),
                Err(e) if e.is_permission() => tracing::warn!(
                    "real-time scheduling not permitted ({e}); the frame thread runs with normal scheduling"
                ),
                Err(e) => tracing::warn!(
                    "real-time settings not applied ({e}); the frame thread runs with normal scheduling"
                ),
            }
        }
        FrameThreadFault {
            stall_at: self.fault.map(|SimFault::StallFrameThreadAfter(after)| {
                tracing::warn!(
                    after_ms = after.as_millis() as u64,
                    "fault injection ({}): the frame thread will stall",
                    fault::SIM_FAULT_ENV
                );
                Instant::now() + after
            }),
        }
    }
}

/// The frame thread's hooks (see [`crate::camera::FrameThreadHooks`]): the setup applied as
/// it starts, then the injected stall, if any, checked on every loop.
pub struct SetupHooks {
    setup: FrameThreadSetup,
    fault: Option<FrameThreadFault>,
}

impl FrameThreadSetup {
    pub fn into_hooks(self) -> Box<dyn crate::camera::FrameThreadHooks> {
        Box::new(SetupHooks {
            setup: self,
            fault: None,
        })
    }
}

impl crate::camera::FrameThreadHooks for SetupHooks {
    fn enter(&mut self) {
        self.fault = Some(self.setup.enter_frame_thread());
    }

    fn stalled(&mut self) -> bool {
        self.fault
            .as_ref()
            .is_some_and(FrameThreadFault::hold_if_stalled)
    }
}

/// The frame thread's view of an injected fault.
#[derive(Debug)]
pub struct FrameThreadFault {
    stall_at: Option<Instant>,
}

impl FrameThreadFault {
    /// How long a stalled frame thread sleeps before it looks at its stop flag again.
    pub const STALL_POLL: Duration = Duration::from_millis(10);

    /// Whether the thread is (now) stalled by the injected fault; if so, it has just slept
    /// [`Self::STALL_POLL`] and must skip its work, heartbeat included.
    pub fn hold_if_stalled(&self) -> bool {
        match self.stall_at {
            Some(at) if Instant::now() >= at => {
                std::thread::sleep(Self::STALL_POLL);
                true
            }
            _ => false,
        }
    }
}

/// The service manager as seen from the daemon: notifications and the watchdog, each present
/// only when the environment asks for it. Every failure here is logged and otherwise ignored:
/// a daemon started by hand or in a test has no service manager, and a broken notification
/// socket must not take the camera down.
#[derive(Debug, Default)]
pub struct ServiceManager {
    notifier: Option<std::sync::Arc<Notifier>>,
    watchdog: Option<watchdog::WatchdogRequest>,
}

impl ServiceManager {
    /// Reads `$NOTIFY_SOCKET`, `$WATCHDOG_USEC` and `$WATCHDOG_PID`.
    pub fn from_env() -> Self {
        let notifier = match Notifier::from_env() {
            Ok(n) => n.map(std::sync::Arc::new),
            Err(e) => {
                tracing::warn!("service notifications disabled: {e}");
                None
            }
        };
        let watchdog = match watchdog::WatchdogRequest::from_env() {
            Ok(w) => w,
            Err(e) => {
                tracing::warn!("watchdog disabled: {e}");
                None
            }
        };
        if let Some(request) = &watchdog {
            if notifier.is_none() {
                tracing::warn!("WATCHDOG_USEC is set but NOTIFY_SOCKET is not: no watchdog pings");
            } else if request.too_short() {
                tracing::warn!(
                    timeout_ms = request.timeout.as_millis() as u64,
                    "WatchdogSec is too short to tell a healthy frame thread from a stalled one; use 1 s or more"
                );
            }
        }
        ServiceManager { notifier, watchdog }
    }

    fn send(
        &self,
        what: &str,
        send: impl FnOnce(&Notifier) -> Result<notify::Delivery, notify::NotifyError>,
    ) {
        if let Some(notifier) = &self.notifier {
            match send(notifier) {
                Ok(_) => tracing::debug!(notification = what, "sent to the service manager"),
                Err(e) => tracing::warn!("{e}"),
            }
        }
    }

    /// `READY=1`: hardware (or simulation) initialised and servers listening.
    pub fn ready(&self, status: &str) {
        self.send("READY", |n| n.ready(status));
    }

    /// `STOPPING=1`: the orderly shutdown has begun.
    pub fn stopping(&self) {
        self.send("STOPPING", Notifier::stopping);
    }

    /// Starts the watchdog task on the current tokio runtime if the manager asked for one;
    /// `heartbeat` reads the frame thread's heartbeat counter.
    pub fn spawn_watchdog(
        &self,
        heartbeat: impl Fn() -> u64 + Send + 'static,
    ) -> Option<tokio::task::JoinHandle<()>> {
        let (notifier, request) = (self.notifier.clone()?, self.watchdog?);
        tracing::info!(
            timeout_ms = request.timeout.as_millis() as u64,
            ping_ms = request.ping_period().as_millis() as u64,
            "systemd watchdog enabled; pinging while the frame thread is healthy"
        );
        Some(tokio::spawn(watchdog::run(
            notifier,
            request.ping_period(),
            heartbeat,
        )))
    }
}

/// Allocator arenas the heap is spread over (glibc: 8 per core by default).
pub const MALLOC_ARENAS: i32 = 2;
/// Allocations from this size get a mapping of their own, returned to the system when freed.
pub const MALLOC_MMAP_THRESHOLD: i32 = 256 << 10;

/// Bounds the heap of a daemon that runs for months. With glibc's defaults each of camd's
/// threads may get an arena of its own that keeps its high-water mark, and the mmap threshold
/// rises to the largest block freed so far, moving large buffers into those arenas: resident
/// memory creeps up for hours after start-up. Two arenas (one per core of the camera) and a
/// fixed threshold keep it flat. Call before any thread starts; other C libraries: nothing.
pub fn bound_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before other threads exist.
    unsafe {
        nix::libc::mallopt(nix::libc::M_ARENA_MAX, MALLOC_ARENAS);
        nix::libc::mallopt(nix::libc::M_MMAP_THRESHOLD, MALLOC_MMAP_THRESHOLD);
    }
}

/// Locks the process's memory if the settings ask for it; one warning line when not permitted.
pub fn lock_memory_if_requested(settings: &RealtimeSettings) {
    if !settings.mlockall {
        return;
    }
    match realtime::lock_all_memory() {
        Ok(()) => tracing::info!("all memory locked (mlockall)"),
        Err(e) => tracing::warn!(
            "memory locking not permitted ({e}); running with pageable memory (LimitMEMLOCK=infinity or CAP_IPC_LOCK allows it)"
        ),
    }
}

/// Raises the soft limit on open descriptors towards `needed` (up to the hard limit; the usual
/// soft default, 1024, is below what camd's limits can use). Short of it, camd still runs:
/// frame buffers fall back to heap copies and accepts back off; one warning line.
pub fn raise_descriptor_limit(needed_descriptors: usize) {
    use nix::sys::resource::{Resource, getrlimit, setrlimit};
    let Ok((soft, hard)) = getrlimit(Resource::RLIMIT_NOFILE) else {
        return;
    };
    // rlim_t is 32 bits on armv7; the need fits either way.
    let needed = needed_descriptors as nix::libc::rlim_t;
    let wanted = needed.min(hard);
    if soft < wanted {
        if let Err(e) = setrlimit(Resource::RLIMIT_NOFILE, wanted, hard) {
            tracing::warn!(limit = soft, error = %e, "descriptor limit not raised");
            return;
        }
        tracing::debug!(from = soft, to = wanted, "descriptor limit raised");
    }
    if wanted < needed {
        tracing::warn!(
            limit = wanted,
            needed = needed_descriptors,
            "descriptor limit below what camd's connection limits can use (LimitNOFILE= raises it)"
        );
    }
}
