//! The bounded queue between the frame thread and everyone else, on which **neither side ever
//! waits for the other**.
//!
//! It is D. Vyukov's bounded MPMC array queue: every slot has a sequence number that says
//! whose turn it is (a producer's for lap *n*, then a consumer's). A producer claims a slot by
//! moving the tail, writes the value, then hands the slot over by bumping its sequence; a
//! consumer takes it the same way round. When a slot has been claimed but its value not yet
//! written — its producer was preempted between the two steps — the consumer sees the slot as
//! not ready and `pop` returns `None` at once, as for an empty queue. (crossbeam's `ArrayQueue`
//! instead spins and yields until that producer finishes: a SCHED_FIFO consumer then waits for a
//! SCHED_OTHER producer it keeps off the CPU — a priority inversion without a lock.) A producer
//! likewise gets its value back at once when the slot's previous value is still being read.
//!
//! Producers contend with producers (and consumers with consumers) only through a
//! compare-and-swap on the tail (head): lock-free among themselves, wait-free across the two
//! sides. Values are in FIFO order of their claims; a value whose producer stalls holds up the
//! values claimed after it (their `pop` returns `None` until it is written), never the
//! consumer. Whoever waits for the queue (the frame thread sleeping on its doorbell) needs a
//! producer to ring after `push`: see [`RtQueue::push`] for the fence that makes the ring
//! reliable.

use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicUsize, Ordering};

use crossbeam::utils::CachePadded;

struct Slot<T> {
    /// `position` when the slot is free for the producer of that position, `position + 1`
    /// once it holds that position's value.
    sequence: AtomicUsize,
    value: UnsafeCell<MaybeUninit<T>>,
}

pub struct RtQueue<T> {
    slots: Box<[Slot<T>]>,
    mask: usize,
    /// Next position to read.
    head: CachePadded<AtomicUsize>,
    /// Next position to claim for writing.
    tail: CachePadded<AtomicUsize>,
}

// SAFETY: a value is written by exactly one producer (the one whose compare-and-swap claimed
// its position) and read by exactly one consumer (likewise), and the slot's sequence number
// (release on hand-over, acquire before access) orders the two; values move between threads,
// so `T: Send` is all that is needed.
unsafe impl<T: Send> Sync for RtQueue<T> {}
unsafe impl<T: Send> Send for RtQueue<T> {}

/// A claimed slot that has not been written yet (the first half of a push).
struct Claim {
    position: usize,
}

impl<T> RtQueue<T> {
    /// A queue of at least `capacity` values (rounded up to a power of two, at least 2).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(2).next_power_of_two();
        let slots = (0..capacity)
            .map(|position| Slot {
                sequence: AtomicUsize::new(position),
                value: UnsafeCell::new(MaybeUninit::uninit()),
            })
            .collect();
        RtQueue {
            slots,
            mask: capacity - 1,
            head: CachePadded::new(AtomicUsize::new(0)),
            tail: CachePadded::new(AtomicUsize::new(0)),
        }
    }

    pub fn capacity(&self) -> usize {
        self.mask + 1
    }

    fn slot(&self, position: usize) -> &Slot<T> {
        &self.slots[position & self.mask]
    }

    /// Appends `value`; gives it back when there is no free slot (the queue is full, or the
    /// slot's previous value is still being read). Never waits.
    ///
    /// A consumer that sleeps when the queue looks empty must be woken by a producer that
    /// looks at the sleep flag after `push`: both sides need a `SeqCst` fence between their
    /// store (this slot's sequence; the flag) and their load (the flag; the slot).
    pub fn push(&self, value: T) -> Result<(), T> {
        match self.claim() {
            Some(claim) => {
                self.fill(claim, value);
                Ok(())
            }
            None => Err(value),
        }
    }

    fn claim(&self) -> Option<Claim> {
        let mut position = self.tail.load(Ordering::Relaxed);
        loop {
            let sequence = self.slot(position).sequence.load(Ordering::Acquire);
            // Wrapping difference read as signed: how far the slot is from this position's turn.
            match (sequence.wrapping_sub(position) as isize).signum() {
                0 => match self.tail.compare_exchange_weak(
                    position,
                    position.wrapping_add(1),
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                ) {
                    Ok(_) => return Some(Claim { position }),
                    Err(now) => position = now,
                },
                // The slot still holds the previous lap's value.
                -1 => return None,
                // Another producer claimed this position first.
                _ => position = self.tail.load(Ordering::Relaxed),
            }
        }
    }

    fn fill(&self, claim: Claim, value: T) {
        let slot = self.slot(claim.position);
        // SAFETY: the claim gives this producer the slot alone until the sequence moves on.
        unsafe { (*slot.value.get()).write(value) };
        slot.sequence
            .store(claim.position.wrapping_add(1), Ordering::Release);
    }

    /// Takes the oldest value; `None` when the queue is empty or the oldest value's producer
    /// has not finished writing it. Never waits.
    pub fn pop(&self) -> Option<T> {
        let mut position = self.head.load(Ordering::Relaxed);
        loop {
            let slot = self.slot(position);
            let sequence = slot.sequence.load(Ordering::Acquire);
            match (sequence.wrapping_sub(position.wrapping_add(1)) as isize).signum() {
                0 => match self.head.compare_exchange_weak(
                    position,
                    position.wrapping_add(1),
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                ) {
                    Ok(_) => {
                        // SAFETY: the sequence said the value is written; the compare-and-swap
                        // gave this consumer the slot alone.
                        let value = unsafe { (*slot.value.get()).assume_init_read() };
                        slot.sequence.store(
                            position.wrapping_add(self.mask).wrapping_add(1),
                            Ordering::Release,
                        );
                        return Some(value);
                    }
                    Err(now) => position = now,
                },
                // Empty here, or claimed and still being written.
                -1 => return None,
                // Another consumer took this position first.
                _ => position = self.head.load(Ordering::Relaxed),
            }
        }
    }

    /// Whether the oldest value is ready to be taken (what `pop` would find).
    pub fn has_ready(&self) -> bool {
        let position = self.head.load(Ordering::Relaxed);
        self.slot(position).sequence.load(Ordering::Acquire) == position.wrapping_add(1)
    }

    /// Values claimed and not yet taken (a snapshot; may include one being written).
    pub fn len(&self) -> usize {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Relaxed);
        tail.wrapping_sub(head).min(self.capacity())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl<T> Drop for RtQueue<T> {
    fn drop(&mut self) {
        while self.pop().is_some() {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn values_come_out_in_order_and_a_full_queue_gives_the_value_back() {
        let queue = RtQueue::new(3);
        assert_eq!(queue.capacity(), 4);
        for n in 0..4 {
            queue.push(n).unwrap();
        }
        assert_eq!(queue.push(9), Err(9));
        assert_eq!(queue.len(), 4);
        for n in 0..4 {
            assert_eq!(queue.pop(), Some(n));
        }
        assert_eq!(queue.pop(), None);
        // Round and round the slots.
        for n in 0..100 {
            queue.push(n).unwrap();
            assert_eq!(queue.pop(), Some(n));
        }
        assert!(queue.is_empty());
    }

    #[test]
    fn a_slot_claimed_and_not_written_reads_as_not_ready_without_waiting() {
        let queue = RtQueue::new(4);
        // A producer preempted between claiming and writing...
        let stalled = queue.claim().unwrap();
        // ...and one that finished after it.
        queue.push("second").unwrap();
        assert!(!queue.has_ready());
        assert_eq!(
            queue.pop(),
            None,
            "the consumer must not wait for the stalled producer"
        );
        assert_eq!(queue.len(), 2);
        queue.fill(stalled, "first");
        assert!(queue.has_ready());
        assert_eq!(queue.pop(), Some("first"));
        assert_eq!(queue.pop(), Some("second"));
        assert_eq!(queue.pop(), None);
    }

    #[test]
    fn values_left_in_the_queue_are_dropped_with_it() {
        let value = Arc::new(());
        let queue = RtQueue::new(8);
        for _ in 0..5 {
            queue.push(value.clone()).unwrap();
        }
        drop(queue);
        assert_eq!(Arc::strong_count(&value), 1);
    }

    #[test]
    fn many_producers_one_consumer_lose_nothing_and_keep_each_producers_order() {
        const PRODUCERS: usize = 4;
        const EACH: usize = 50_000;
        let queue = Arc::new(RtQueue::new(64));
        let producers: Vec<_> = (0..PRODUCERS)
            .map(|producer| {
                let queue = queue.clone();
                std::thread::spawn(move || {
                    for n in 0..EACH {
                        let mut value = (producer, n);
                        while let Err(back) = queue.push(value) {
                            value = back;
                            std::thread::yield_now();
                        }
                    }
                })
            })
            .collect();
        let mut next = [0usize; PRODUCERS];
        let mut received = 0;
        while received < PRODUCERS * EACH {
            match queue.pop() {
                Some((producer, n)) => {
                    assert_eq!(n, next[producer], "producer {producer} out of order");
                    next[producer] += 1;
                    received += 1;
                }
                None => std::thread::yield_now(),
            }
        }
        for producer in producers {
            producer.join().unwrap();
        }
        assert_eq!(queue.pop(), None);
    }
}
