//! Waiting for frames: a per-port clock the frame thread advances, and waits on it — as
//! futures for async code (no runtime dependency: plain `std::task` wakers) or blocking.
//!
//! The frame thread only *publishes* the newest frame ([`FrameClock::publish`]: a few atomic
//! stores under a sequence lock), so it never waits for a waiter. Waking the waiters that are
//! due — which takes the waiter list's lock — is done by a non-real-time thread
//! ([`FrameClock::wake_due`], the camera's event thread) right after each publish.

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};

use crate::frameno::FrameNo;
use crate::seqlock::SeqLock;

/// A frame that has started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTick {
    pub frame: FrameNo,
    pub timestamp_us: u64,
}

struct Waiter {
    id: u64,
    target: FrameNo,
    daemon_bit: Option<u8>,
    waker: Waker,
}

struct Waiters {
    list: Vec<Waiter>,
    next_id: u64,
}

/// The newest frame as the frame thread published it.
#[derive(Default)]
struct Published {
    lock: SeqLock,
    frame: AtomicU32,
    timestamp_us: AtomicU64,
    daemon_en: AtomicU32,
}

pub struct FrameClock {
    published: Published,
    closed: AtomicBool,
    waiters: Mutex<Waiters>,
    ticked: Condvar,
}

impl Default for FrameClock {
    fn default() -> Self {
        Self::new()
    }
}

/// Whether a wait for `target` (and DAEMON_EN bit `bit`) is satisfied at `tick`.
fn satisfied(tick: FrameTick, daemon_en: u32, target: FrameNo, bit: Option<u8>) -> bool {
    tick.frame.reached(target) && bit.is_none_or(|bit| daemon_en & (1 << bit) != 0)
}

impl FrameClock {
    pub fn new() -> Self {
        FrameClock {
            published: Published::default(),
            closed: AtomicBool::new(false),
            waiters: Mutex::new(Waiters {
                list: Vec::new(),
                next_id: 0,
            }),
            ticked: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Waiters> {
        self.waiters.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn state(&self) -> (FrameTick, u32) {
        let p = &self.published;
        p.lock.read(|| {
            (
                FrameTick {
                    frame: FrameNo(p.frame.load(Ordering::Relaxed)),
                    timestamp_us: p.timestamp_us.load(Ordering::Relaxed),
                },
                p.daemon_en.load(Ordering::Relaxed),
            )
        })
    }

    pub fn now(&self) -> FrameTick {
        self.state().0
    }

    /// Frame thread: frame `tick.frame` has started, with `daemon_en` in effect. Lock-free;
    /// the waiters are woken by [`Self::wake_due`].
    pub fn publish(&self, tick: FrameTick, daemon_en: u32) {
        let p = &self.published;
        p.lock.write(|| {
            p.frame.store(tick.frame.get(), Ordering::Relaxed);
            p.timestamp_us.store(tick.timestamp_us, Ordering::Relaxed);
            p.daemon_en.store(daemon_en, Ordering::Relaxed);
        });
    }

    /// Wakes the waiters the published frame satisfies (not on the frame thread: this takes
    /// the waiter list's lock).
    pub fn wake_due(&self) {
        let mut waiters = self.lock();
        let (tick, daemon_en) = self.state();
        waiters.list.retain(|w| {
            let due = satisfied(tick, daemon_en, w.target, w.daemon_bit);
            if due {
                w.waker.wake_by_ref();
            }
            !due
        });
        drop(waiters);
        self.ticked.notify_all();
    }

    /// Publishes and wakes at once: for single-threaded drivers (tests on a stepped
    /// simulator) that have no event thread.
    pub fn advance(&self, tick: FrameTick, daemon_en: u32) {
        self.publish(tick, daemon_en);
        self.wake_due();
    }

    /// Wakes everyone for good (shutdown): pending waits complete with the last frame.
    pub fn close(&self) {
        let mut waiters = self.lock();
        self.closed.store(true, Ordering::SeqCst);
        for waiter in waiters.list.drain(..) {
            waiter.waker.wake();
        }
        drop(waiters);
        self.ticked.notify_all();
    }

    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::SeqCst)
    }

    /// A future that completes when frame `target` has started (at once if it has).
    pub fn wait_for(self: &Arc<Self>, target: FrameNo) -> FrameWait {
        FrameWait {
            clock: self.clone(),
            target,
            daemon_bit: None,
            id: None,
        }
    }

    /// A future that completes at the first frame at or after `target` whose DAEMON_EN has
    /// bit `bit` set.
    pub fn wait_for_daemon_bit(self: &Arc<Self>, target: FrameNo, bit: u8) -> FrameWait {
        FrameWait {
            clock: self.clone(),
            target,
            daemon_bit: Some(bit.min(31)),
            id: None,
        }
    }

    /// Blocking wait with a timeout; `None` on timeout.
    pub fn wait_blocking(&self, target: FrameNo, timeout: Duration) -> Option<FrameTick> {
        let deadline = Instant::now() + timeout;
        let mut waiters = self.lock();
        loop {
            let tick = self.now();
            if tick.frame.reached(target) || self.is_closed() {
                return Some(tick);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            waiters = self
                .ticked
                .wait_timeout(waiters, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Waiters currently registered (for tests and status).
    pub fn waiting(&self) -> usize {
        self.lock().list.len()
    }
}

pub struct FrameWait {
    clock: Arc<FrameClock>,
    target: FrameNo,
    daemon_bit: Option<u8>,
    id: Option<u64>,
}

impl Future for FrameWait {
    type Output = FrameTick;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<FrameTick> {
        let this = &mut *self;
        // Checked under the waiter lock: a frame published after this check is followed by a
        // `wake_due`, which takes the lock after us and finds the waiter registered.
        let mut waiters = this.clock.lock();
        let (tick, daemon_en) = this.clock.state();
        if satisfied(tick, daemon_en, this.target, this.daemon_bit) || this.clock.is_closed() {
            if let Some(id) = this.id.take() {
                waiters.list.retain(|w| w.id != id);
            }
            return Poll::Ready(tick);
        }
        match this.id {
            Some(id) => {
                if let Some(w) = waiters.list.iter_mut().find(|w| w.id == id) {
                    w.waker.clone_from(cx.waker());
                } else {
                    // Woken but not satisfied (daemon bit not set): register again.
                    let waker = cx.waker().clone();
                    let (target, daemon_bit) = (this.target, this.daemon_bit);
                    waiters.list.push(Waiter {
                        id,
                        target,
                        daemon_bit,
                        waker,
                    });
                }
            }
            None => {
                let id = waiters.next_id;
                waiters.next_id += 1;
                waiters.list.push(Waiter {
                    id,
                    target: this.target,
                    daemon_bit: this.daemon_bit,
                    waker: cx.waker().clone(),
                });
                this.id = Some(id);
            }
        }
        Poll::Pending
    }
}

impl Drop for FrameWait {
    /// A cancelled wait (e.g. its client disconnected) leaves nothing behind.
    fn drop(&mut self) {
        if let Some(id) = self.id {
            self.clock.lock().list.retain(|w| w.id != id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::task::Wake;

    struct CountingWaker(AtomicUsize);
    impl Wake for CountingWaker {
        fn wake(self: Arc<Self>) {
            self.0.fetch_add(1, Ordering::SeqCst);
        }
    }

    fn tick(frame: u32) -> FrameTick {
        FrameTick {
            frame: FrameNo(frame),
            timestamp_us: frame as u64 * 1000,
        }
    }

    #[test]
    fn futures_complete_when_their_frame_starts_and_cancel_cleanly() {
        let clock = Arc::new(FrameClock::new());
        clock.advance(tick(10), 0);
        let counter = Arc::new(CountingWaker(AtomicUsize::new(0)));
        let waker = Waker::from(counter.clone());
        let mut cx = Context::from_waker(&waker);
        let mut wait = Box::pin(clock.wait_for(FrameNo(12)));
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(11), 0);
        assert_eq!(counter.0.load(Ordering::SeqCst), 0);
        clock.advance(tick(12), 0);
        assert_eq!(counter.0.load(Ordering::SeqCst), 1);
        assert_eq!(wait.as_mut().poll(&mut cx), Poll::Ready(tick(12)));
        let mut cancelled = Box::pin(clock.wait_for(FrameNo(100)));
        assert!(cancelled.as_mut().poll(&mut cx).is_pending());
        assert_eq!(clock.waiting(), 1);
        drop(cancelled);
        assert_eq!(clock.waiting(), 0);
        let mut past = Box::pin(clock.wait_for(FrameNo(5)));
        assert!(past.as_mut().poll(&mut cx).is_ready());
    }

    #[test]
    fn daemon_bit_waits_for_a_frame_with_the_bit() {
        let clock = Arc::new(FrameClock::new());
        let waker = Waker::from(Arc::new(CountingWaker(AtomicUsize::new(0))));
        let mut cx = Context::from_waker(&waker);
        let mut wait = Box::pin(clock.wait_for_daemon_bit(FrameNo(1), 3));
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(2), 0b0001);
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(3), 0b1000);
        assert_eq!(wait.as_mut().poll(&mut cx), Poll::Ready(tick(3)));
    }

    #[test]
    fn blocking_wait_times_out_or_returns() {
        let clock = Arc::new(FrameClock::new());
        assert_eq!(
            clock.wait_blocking(FrameNo(1), Duration::from_millis(1)),
            None
        );
        let other = clock.clone();
        let thread =
            std::thread::spawn(move || other.wait_blocking(FrameNo(3), Duration::from_secs(30)));
        for frame in 1..=3 {
            clock.advance(tick(frame), 0);
        }
        assert_eq!(thread.join().unwrap(), Some(tick(3)));
    }
}
