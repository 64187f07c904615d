//! Waiting for frames: a per-port clock the frame thread advances, and waits on it — as
//! futures for async code (no runtime dependency: plain `std::task` wakers) or blocking.
//!
//! The frame thread only takes the clock's lock briefly to publish the new frame and wake the
//! waiters that are due; it never waits for anyone.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Condvar, Mutex};
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};

/// A frame that has started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTick {
    pub frame: u32,
    pub timestamp_us: u64,
}

struct Waiter {
    id: u64,
    target: u32,
    daemon_bit: Option<u8>,
    waker: Waker,
}

struct ClockState {
    tick: FrameTick,
    daemon_en: u32,
    waiters: Vec<Waiter>,
    next_id: u64,
    closed: bool,
}

pub struct FrameClock {
    state: Mutex<ClockState>,
    ticked: Condvar,
}

impl Default for FrameClock {
    fn default() -> Self {
        Self::new()
    }
}

fn reached(frame: u32, target: u32) -> bool {
    frame.wrapping_sub(target) as i32 >= 0
}

impl FrameClock {
    pub fn new() -> Self {
        FrameClock {
            state: Mutex::new(ClockState {
                tick: FrameTick {
                    frame: 0,
                    timestamp_us: 0,
                },
                daemon_en: 0,
                waiters: Vec::new(),
                next_id: 0,
                closed: false,
            }),
            ticked: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ClockState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn now(&self) -> FrameTick {
        self.lock().tick
    }

    /// Frame thread: frame `tick.frame` has started, with `daemon_en` in effect.
    pub fn advance(&self, tick: FrameTick, daemon_en: u32) {
        let mut state = self.lock();
        state.tick = tick;
        state.daemon_en = daemon_en;
        state.waiters.retain(|w| {
            let due = reached(tick.frame, w.target)
                && w.daemon_bit.is_none_or(|bit| daemon_en & (1 << bit) != 0);
            if due {
                w.waker.wake_by_ref();
            }
            !due
        });
        drop(state);
        self.ticked.notify_all();
    }

    /// Wakes everyone for good (shutdown): pending waits complete with the last frame.
    pub fn close(&self) {
        let mut state = self.lock();
        state.closed = true;
        for waiter in state.waiters.drain(..) {
            waiter.waker.wake();
        }
        drop(state);
        self.ticked.notify_all();
    }

    /// A future that completes when frame `target` has started (at once if it has).
    pub fn wait_for(self: &Arc<Self>, target: u32) -> FrameWait {
        FrameWait {
            clock: self.clone(),
            target,
            daemon_bit: None,
            id: None,
        }
    }

    /// A future that completes at the first frame at or after `target` whose DAEMON_EN has
    /// bit `bit` set.
    pub fn wait_for_daemon_bit(self: &Arc<Self>, target: u32, bit: u8) -> FrameWait {
        FrameWait {
            clock: self.clone(),
            target,
            daemon_bit: Some(bit.min(31)),
            id: None,
        }
    }

    /// Blocking wait with a timeout; `None` on timeout.
    pub fn wait_blocking(&self, target: u32, timeout: Duration) -> Option<FrameTick> {
        let deadline = Instant::now() + timeout;
        let mut state = self.lock();
        loop {
            if reached(state.tick.frame, target) || state.closed {
                return Some(state.tick);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            state = self
                .ticked
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Waiters currently registered (for tests and status).
    pub fn waiting(&self) -> usize {
        self.lock().waiters.len()
    }
}

pub struct FrameWait {
    clock: Arc<FrameClock>,
    target: u32,
    daemon_bit: Option<u8>,
    id: Option<u64>,
}

impl Future for FrameWait {
    type Output = FrameTick;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<FrameTick> {
        let this = &mut *self;
        let mut state = this.clock.lock();
        let satisfied = reached(state.tick.frame, this.target)
            && this
                .daemon_bit
                .is_none_or(|bit| state.daemon_en & (1 << bit) != 0);
        if satisfied || state.closed {
            if let Some(id) = this.id.take() {
                state.waiters.retain(|w| w.id != id);
            }
            return Poll::Ready(state.tick);
        }
        match this.id {
            Some(id) => {
                if let Some(w) = state.waiters.iter_mut().find(|w| w.id == id) {
                    w.waker.clone_from(cx.waker());
                } else {
                    // Woken but not satisfied (daemon bit not set): register again.
                    let waker = cx.waker().clone();
                    let (target, daemon_bit) = (this.target, this.daemon_bit);
                    state.waiters.push(Waiter {
                        id,
                        target,
                        daemon_bit,
                        waker,
                    });
                }
            }
            None => {
                let id = state.next_id;
                state.next_id += 1;
                state.waiters.push(Waiter {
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
            self.clock.lock().waiters.retain(|w| w.id != id);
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
            frame,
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
        let mut wait = Box::pin(clock.wait_for(12));
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(11), 0);
        assert_eq!(counter.0.load(Ordering::SeqCst), 0);
        clock.advance(tick(12), 0);
        assert_eq!(counter.0.load(Ordering::SeqCst), 1);
        assert_eq!(wait.as_mut().poll(&mut cx), Poll::Ready(tick(12)));
        let mut cancelled = Box::pin(clock.wait_for(100));
        assert!(cancelled.as_mut().poll(&mut cx).is_pending());
        assert_eq!(clock.waiting(), 1);
        drop(cancelled);
        assert_eq!(clock.waiting(), 0);
        let mut past = Box::pin(clock.wait_for(5));
        assert!(past.as_mut().poll(&mut cx).is_ready());
    }

    #[test]
    fn daemon_bit_waits_for_a_frame_with_the_bit() {
        let clock = Arc::new(FrameClock::new());
        let waker = Waker::from(Arc::new(CountingWaker(AtomicUsize::new(0))));
        let mut cx = Context::from_waker(&waker);
        let mut wait = Box::pin(clock.wait_for_daemon_bit(1, 3));
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(2), 0b0001);
        assert!(wait.as_mut().poll(&mut cx).is_pending());
        clock.advance(tick(3), 0b1000);
        assert_eq!(wait.as_mut().poll(&mut cx), Poll::Ready(tick(3)));
    }

    #[test]
    fn blocking_wait_times_out_or_returns() {
        let clock = Arc::new(FrameClock::new());
        assert_eq!(clock.wait_blocking(1, Duration::from_millis(1)), None);
        let other = clock.clone();
        let thread = std::thread::spawn(move || other.wait_blocking(3, Duration::from_secs(30)));
        for frame in 1..=3 {
            clock.advance(tick(frame), 0);
        }
        assert_eq!(thread.join().unwrap(), Some(tick(3)));
    }
}
