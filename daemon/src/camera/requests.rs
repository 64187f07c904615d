//! How other threads hand work to the frame thread and get their answers, without the frame
//! thread ever waiting for them.
//!
//! A requester *posts* a [`Request`] (a transaction, a read, an inspection) on the bounded,
//! lock-free request queue and rings the frame thread's doorbell if it sleeps; a full queue
//! is [`CameraBusy`], never a wait. The frame thread takes requests between frame syncs, fills
//! in each request's answer in place (the request carries its own buffers, so answering
//! allocates nothing) and completes its [`Reply`]:
//!
//! - a blocking requester ([`Notify::Thread`]) is unparked (a futex wake);
//! - an async requester ([`Notify::Pump`]) that is already waiting is handed to the
//!   [`ReplyPump`]: a lock-free queue plus an eventfd that the async runtime polls; the pump's
//!   task (outside the frame thread) wakes the requester's task.
//!
//! The frame thread never frees a reply either: its reference goes to the pump or to the
//! camera's event thread, which drop it.

use std::cell::UnsafeCell;
use std::os::fd::{AsFd, BorrowedFd, FromRawFd, OwnedFd};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicUsize, Ordering, fence};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::thread::Thread;
use std::time::{Duration, Instant};

use crate::rtqueue::RtQueue;
use thiserror::Error;

use crate::frameno::FrameNo;
use crate::framepars::params::ParamId;
use crate::framepars::{Applied, GetError, ParamWrite, Stats, TargetFrame, TxnError};
use crate::hw::irq::Doorbell;
use crate::sequencer::SeqStats;

/// Requests that may be posted and not yet answered and dropped, over all requesters.
pub const MAX_IN_FLIGHT: usize = 1024;

/// The frame thread's request queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("the frame thread has {max} requests in hand; try again")]
pub struct CameraBusy {
    pub max: usize,
}

/// One port's writes of a transaction, and where they went.
#[derive(Debug, Clone)]
pub struct PortWrites {
    pub port: usize,
    /// The port's own copy of the writes (the pending queue may keep it).
    pub writes: Vec<ParamWrite>,
    pub applied: Option<Applied>,
}

/// A transaction on one or more ports: applied to every port on its frame, or to none.
#[derive(Debug)]
pub struct SetTxn {
    pub target: TargetFrame,
    /// Distinct ports.
    pub ports: Vec<PortWrites>,
    /// Filled in by the frame thread.
    pub result: Result<(), SetError>,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SetError {
    #[error("port {0} does not exist")]
    NoSuchPort(usize),
    #[error("port {port}: {error}")]
    Txn { port: usize, error: TxnError },
}

/// Which frame a read is about, relative to the port's current frame when it is served.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameAt {
    Absolute(FrameNo),
    Ahead(u32),
    Behind(u32),
    Now,
}

/// Values of parameters at a frame.
#[derive(Debug)]
pub struct GetQuery {
    pub port: usize,
    pub at: FrameAt,
    pub ids: Vec<ParamId>,
    /// Filled in by the frame thread (give it room for `ids.len()` values).
    pub values: Vec<u32>,
    pub result: Result<GotFrame, GetFailure>,
}

/// Which frame a read was served for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GotFrame {
    pub frame: FrameNo,
    /// The port's current frame when it was served.
    pub current: FrameNo,
    /// The frame's sync timestamp, for frames that have started.
    pub timestamp_us: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GetFailure {
    #[error("port {0} does not exist")]
    NoSuchPort(usize),
    #[error("frame {frame} is more than {max_ahead} frames after the current frame {current}")]
    TooFar {
        frame: FrameNo,
        current: FrameNo,
        max_ahead: u32,
    },
    #[error(transparent)]
    Get(#[from] GetError),
}

/// A port's counters and state, for status pages, tests and benchmarks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortInspection {
    pub this: FrameNo,
    pub stats: Stats,
    pub sequencers: SeqStats,
    pub pending: usize,
    /// The FPGA's sequencer error registers (command errors, I²C errors, I²C late count).
    pub hardware_errors: Option<(u32, u32, u32)>,
}

#[derive(Debug)]
pub struct Inspect {
    pub port: usize,
    pub result: Option<PortInspection>,
}

/// What the frame thread is asked to do; it answers by filling in the same value.
#[derive(Debug)]
pub enum Request {
    Set(SetTxn),
    Get(GetQuery),
    Inspect(Inspect),
}

/// How a requester learns its reply is ready.
#[derive(Clone)]
pub enum Notify {
    /// A blocked thread, unparked.
    Thread(Thread),
    /// An async task, woken through the pump.
    Pump(Arc<ReplyPump>),
}

const PENDING: u8 = 0;
const READY: u8 = 1;
const TAKEN: u8 = 2;

/// The answer slot of one posted request.
pub struct Reply {
    state: AtomicU8,
    value: UnsafeCell<Option<Request>>,
    /// The requester waits (its waker is registered): completion must wake it.
    waiting: AtomicBool,
    waker: Mutex<Option<Waker>>,
    notify: Notify,
}

// SAFETY: `value` is written once by the frame thread before `state` becomes READY (release)
// and read once by the requester after it sees READY (acquire) and moves the state to TAKEN;
// no two threads ever access it at the same time.
unsafe impl Sync for Reply {}

impl Reply {
    fn is_ready(&self) -> bool {
        self.state.load(Ordering::Acquire) == READY
    }

    fn take(&self) -> Option<Request> {
        self.state
            .compare_exchange(READY, TAKEN, Ordering::Acquire, Ordering::Relaxed)
            .ok()?;
        // SAFETY: see the `Sync` impl; the exchange above makes this the only reader.
        unsafe { (*self.value.get()).take() }
    }

    /// Wakes the requester's task (not on the frame thread: this takes the waker's lock).
    fn wake(&self) {
        let waker = self.waker.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(waker) = waker {
            waker.wake();
        }
    }
}

/// Where the frame thread hands what it must not drop itself (drained by the event thread).
pub(super) type Deferred = RtQueue<Arc<Reply>>;

/// Event thread: lets go of an answered reply handed off by the frame thread. A reply that
/// found the pump's queue full is woken here (taking the waker's lock is fine off the frame
/// thread); for every other one there is no waker left to take.
pub(super) fn release(reply: Arc<Reply>) {
    reply.wake();
}
/// Room in the hand-off queue; past a quarter of it the frame thread wakes the event thread.
pub(super) const DEFERRED_CAPACITY: usize = 4 * MAX_IN_FLIGHT;

/// The frame thread's side of a posted request.
pub struct Posted {
    pub request: Request,
    reply: Arc<Reply>,
}

impl Posted {
    /// Answers the request (frame thread). `deferred` takes the frame thread's reference
    /// unless the pump does; it never blocks. True when the hand-off queue wants draining.
    pub(super) fn complete(self, deferred: &Deferred) -> bool {
        let Posted { request, reply } = self;
        // SAFETY: see the `Sync` impl of `Reply`: the state is still PENDING, so the
        // requester does not read the value yet.
        unsafe { *reply.value.get() = Some(request) };
        reply.state.store(READY, Ordering::SeqCst);
        let leftover = match &reply.notify {
            Notify::Thread(thread) => {
                thread.unpark();
                Some(reply)
            }
            Notify::Pump(pump) if reply.waiting.load(Ordering::SeqCst) => {
                let pump = pump.clone();
                pump.hand_over(reply)
            }
            Notify::Pump(_) => Some(reply),
        };
        if let Some(reply) = leftover {
            // Full only if the event thread is far behind; dropping here is the fallback.
            let _ = deferred.push(reply);
        }
        deferred.len() > DEFERRED_CAPACITY / 4
    }
}

/// The requester's side of a posted request: wait for it blocking, or `.await` it. It counts
/// as in flight until it is dropped.
pub struct Ticket {
    reply: Arc<Reply>,
    in_flight: Arc<AtomicUsize>,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        self.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Ticket {
    /// The reply, if it is ready now.
    pub fn try_take(&self) -> Option<Request> {
        self.reply.take()
    }

    /// Spins (politely) up to `limit` for the reply: the frame thread usually answers in
    /// microseconds, far sooner than a sleeping task could be woken.
    pub fn spin(&self, limit: Duration) -> bool {
        let start = Instant::now();
        let mut spins = 0u32;
        while !self.reply.is_ready() {
            spins += 1;
            if spins % 32 == 0 && start.elapsed() >= limit {
                return false;
            }
            std::hint::spin_loop();
        }
        true
    }

    /// Waits, blocking, up to `timeout` (for [`Notify::Thread`] tickets of this thread).
    pub fn wait_blocking(self, timeout: Duration) -> Result<Request, Ticket> {
        let deadline = Instant::now() + timeout;
        self.reply.waiting.store(true, Ordering::SeqCst);
        loop {
            if let Some(request) = self.reply.take() {
                return Ok(request);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(self);
            }
            std::thread::park_timeout(deadline - now);
        }
    }
}

impl std::future::Future for Ticket {
    type Output = Request;

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Request> {
        let reply = &self.reply;
        if let Some(request) = reply.take() {
            return Poll::Ready(request);
        }
        *reply.waker.lock().unwrap_or_else(|e| e.into_inner()) = Some(cx.waker().clone());
        // Registered first, then flagged, then checked again: either the frame thread sees
        // the flag and hands the reply to the pump, or this sees it ready.
        reply.waiting.store(true, Ordering::SeqCst);
        match reply.take() {
            Some(request) => Poll::Ready(request),
            None => Poll::Pending,
        }
    }
}

/// Replies of async requesters, on their way to the task that wakes them.
pub struct ReplyPump {
    ready: RtQueue<Arc<Reply>>,
    eventfd: OwnedFd,
    signalled: AtomicBool,
}

impl ReplyPump {
    pub fn new() -> std::io::Result<Arc<Self>> {
        // SAFETY: eventfd(2) returns a new descriptor that nothing else owns.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(Arc::new(ReplyPump {
            ready: RtQueue::new(2 * MAX_IN_FLIGHT),
            // SAFETY: `fd` is a fresh descriptor owned by nobody else.
            eventfd: unsafe { OwnedFd::from_raw_fd(fd) },
            signalled: AtomicBool::new(false),
        }))
    }

    /// The descriptor that becomes readable when replies are waiting to be woken.
    pub fn fd(&self) -> BorrowedFd<'_> {
        self.eventfd.as_fd()
    }

    /// Frame thread: queues a reply to be woken; returns it if the queue is full.
    fn hand_over(&self, reply: Arc<Reply>) -> Option<Arc<Reply>> {
        if let Err(reply) = self.ready.push(reply) {
            return Some(reply);
        }
        if !self.signalled.swap(true, Ordering::SeqCst) {
            let one = 1u64.to_ne_bytes();
            // SAFETY: writes 8 bytes from a live buffer to an eventfd this pump owns.
            unsafe { libc::write(self.eventfd_raw(), one.as_ptr().cast(), one.len()) };
        }
        None
    }

    fn eventfd_raw(&self) -> std::os::fd::RawFd {
        use std::os::fd::AsRawFd;
        self.eventfd.as_raw_fd()
    }

    /// The pump's task, after the descriptor became readable: wakes every reply handed over.
    pub fn drain(&self) {
        let mut count = [0u8; 8];
        // SAFETY: reads 8 bytes into a live buffer from an eventfd this pump owns (it is
        // non-blocking: nothing to read is EAGAIN).
        unsafe { libc::read(self.eventfd_raw(), count.as_mut_ptr().cast(), count.len()) };
        self.signalled.store(false, Ordering::SeqCst);
        while let Some(reply) = self.ready.pop() {
            reply.wake();
        }
    }
}

/// The bounded queue of posted requests, and the doorbell of the thread serving it.
pub struct RequestQueue {
    queue: RtQueue<Posted>,
    doorbell: Arc<dyn Doorbell>,
    /// The frame thread is about to sleep or sleeps: posting must ring the doorbell.
    sleeping: AtomicBool,
    in_flight: Arc<AtomicUsize>,
}

impl RequestQueue {
    pub fn new(doorbell: Arc<dyn Doorbell>) -> Self {
        RequestQueue {
            // Twice the in-flight bound: a slot is always long free when its turn comes again.
            queue: RtQueue::new(2 * MAX_IN_FLIGHT),
            doorbell,
            sleeping: AtomicBool::new(false),
            in_flight: Arc::new(AtomicUsize::new(0)),
        }
    }

    /// Posts a request: the ticket waits for its answer.
    pub fn post(&self, request: Request, notify: Notify) -> Result<Ticket, CameraBusy> {
        let busy = CameraBusy { max: MAX_IN_FLIGHT };
        if self.in_flight.fetch_add(1, Ordering::Relaxed) >= MAX_IN_FLIGHT {
            self.in_flight.fetch_sub(1, Ordering::Relaxed);
            return Err(busy);
        }
        let reply = Arc::new(Reply {
            state: AtomicU8::new(PENDING),
            value: UnsafeCell::new(None),
            waiting: AtomicBool::new(false),
            waker: Mutex::new(None),
            notify,
        });
        let posted = Posted {
            request,
            reply: reply.clone(),
        };
        let ticket = Ticket {
            reply,
            in_flight: self.in_flight.clone(),
        };
        if self.queue.push(posted).is_err() {
            // Cannot happen while the in-flight bound holds; refuse rather than block.
            return Err(busy);
        }
        // Pairs with the fence in `going_to_sleep`: either the frame thread sees this request
        // before it sleeps, or this sees it sleeping and rings.
        fence(Ordering::SeqCst);
        if self.sleeping.load(Ordering::SeqCst) {
            self.doorbell.ring();
        }
        Ok(ticket)
    }

    /// Frame thread: the next request, if any.
    pub(super) fn take(&self) -> Option<Posted> {
        self.queue.pop()
    }

    /// Frame thread: about to sleep; false (and still awake) if a request is ready. A request
    /// whose poster is still writing it does not keep the frame thread awake: the poster rings
    /// once it is written.
    pub(super) fn going_to_sleep(&self) -> bool {
        self.sleeping.store(true, Ordering::SeqCst);
        fence(Ordering::SeqCst);
        if !self.queue.has_ready() {
            true
        } else {
            self.sleeping.store(false, Ordering::SeqCst);
            false
        }
    }

    pub(super) fn woke_up(&self) {
        self.sleeping.store(false, Ordering::SeqCst);
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}
