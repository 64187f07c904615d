//! A sequence lock: one writer that never waits, any number of readers that retry.
//!
//! The frame thread publishes what servers read (the newest frame tick, the past ring) through
//! it: the writer only bumps a counter around its stores, so a reader preempted in the middle
//! of a read can never hold it up; a reader that overlapped a write sees the counter change
//! and reads again. The protected data must itself be atomics accessed with `Relaxed` (the
//! counter's fences order them), so a torn read is retried, never undefined behaviour.

use std::sync::atomic::{AtomicU32, Ordering, fence};

#[derive(Debug, Default)]
pub struct SeqLock {
    sequence: AtomicU32,
}

impl SeqLock {
    pub const fn new() -> Self {
        SeqLock {
            sequence: AtomicU32::new(0),
        }
    }

    /// Runs `store` as one write. Only one thread may ever write (the owner of the data);
    /// this is not checked.
    pub fn write<R>(&self, store: impl FnOnce() -> R) -> R {
        let start = self.sequence.load(Ordering::Relaxed);
        self.sequence
            .store(start.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        let result = store();
        self.sequence
            .store(start.wrapping_add(2), Ordering::Release);
        result
    }

    /// Runs `load` until it ran without a write overlapping it, and returns what it read.
    pub fn read<R>(&self, mut load: impl FnMut() -> R) -> R {
        let mut attempts = 0u32;
        loop {
            let before = self.sequence.load(Ordering::Acquire);
            if before & 1 == 0 {
                let value = load();
                fence(Ordering::Acquire);
                if self.sequence.load(Ordering::Relaxed) == before {
                    return value;
                }
            }
            attempts += 1;
            // A write takes well under a microsecond; a writer preempted mid-write (it runs
            // at real-time priority on the camera, so only in tests) gets the CPU back.
            if attempts % 64 == 0 {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn readers_never_see_a_torn_pair() {
        struct Pair {
            lock: SeqLock,
            a: AtomicU64,
            b: AtomicU64,
        }
        let pair = Arc::new(Pair {
            lock: SeqLock::new(),
            a: AtomicU64::new(0),
            b: AtomicU64::new(0),
        });
        let reader = {
            let pair = pair.clone();
            std::thread::spawn(move || {
                for _ in 0..200_000 {
                    let (a, b) = pair.lock.read(|| {
                        (
                            pair.a.load(Ordering::Relaxed),
                            pair.b.load(Ordering::Relaxed),
                        )
                    });
                    assert_eq!(b, a * 2, "a torn read");
                }
            })
        };
        for n in 0..200_000u64 {
            pair.lock.write(|| {
                pair.a.store(n, Ordering::Relaxed);
                pair.b.store(n * 2, Ordering::Relaxed);
            });
        }
        reader.join().unwrap();
    }
}
