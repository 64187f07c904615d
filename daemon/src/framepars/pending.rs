//! The pending queue: transactions aimed at frames beyond the ring's 16 pages, kept in frame
//! order (and, for one frame, in arrival order) until their frame comes within reach.
//!
//! Keys are 64-bit frame counts, so the order survives the 32-bit frame number's wrap. The
//! queue is a sorted deque with its room reserved up front: inserting and taking never
//! allocate, and a transaction's write list is the buffer its sender filled (moved, not
//! copied); one-write entries that the functions schedule themselves (a follow-up, the undo of
//! a just-this-frame write) need no buffer at all.

use std::collections::VecDeque;

use super::params::ParamId;
use super::{ParamWrite, merge};
use crate::frameno::FrameCount;

/// The writes of one queued transaction.
#[derive(Debug)]
pub enum PendingWrites {
    One(ParamWrite),
    Many(Vec<ParamWrite>),
}

impl PendingWrites {
    pub fn as_slice(&self) -> &[ParamWrite] {
        match self {
            PendingWrites::One(write) => std::slice::from_ref(write),
            PendingWrites::Many(writes) => writes,
        }
    }
}

/// One queued transaction.
#[derive(Debug)]
pub struct Pending {
    pub at: FrameCount,
    pub writes: PendingWrites,
}

#[derive(Debug)]
pub struct PendingQueue {
    entries: VecDeque<Pending>,
}

impl PendingQueue {
    /// A queue with room for `capacity` transactions reserved.
    pub fn with_capacity(capacity: usize) -> Self {
        PendingQueue {
            entries: VecDeque::with_capacity(capacity),
        }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Queues `writes` for frame `at`, after everything already queued for that frame.
    pub fn insert(&mut self, at: FrameCount, writes: PendingWrites) {
        let position = self.entries.partition_point(|p| p.at <= at);
        self.entries.insert(position, Pending { at, writes });
    }

    /// The first transaction for a frame at or before `up_to`, removed from the queue.
    pub fn pop_due(&mut self, up_to: FrameCount) -> Option<Pending> {
        if self.entries.front()?.at <= up_to {
            self.entries.pop_front()
        } else {
            None
        }
    }

    /// Applies the queued writes that will be in effect at frame `at` to `values` (the values
    /// of `ids` at the ring's farthest frame): writes for frames up to `at`, in order, except
    /// just-this-frame writes of other frames (undone on the frame after their own).
    pub fn overlay(&self, at: FrameCount, ids: &[ParamId], values: &mut [u32]) {
        for pending in self.entries.iter().take_while(|p| p.at <= at) {
            for write in pending.writes.as_slice() {
                if write.id.is_global() || (write.just_this && pending.at != at) {
                    continue;
                }
                for (slot, id) in values.iter_mut().zip(ids) {
                    if *id == write.id {
                        *slot = merge(*slot, write);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::framepars::params::p;

    #[test]
    fn transactions_leave_in_frame_then_arrival_order() {
        let mut queue = PendingQueue::with_capacity(4);
        let w = |v| PendingWrites::One(ParamWrite::new(p::EXPOS, v));
        queue.insert(FrameCount(30), w(3));
        queue.insert(FrameCount(20), w(1));
        queue.insert(FrameCount(20), w(2));
        assert_eq!(queue.len(), 3);
        let mut values = [0];
        queue.overlay(FrameCount(25), &[p::EXPOS], &mut values);
        assert_eq!(values, [2], "the later write for frame 20 wins");
        assert!(queue.pop_due(FrameCount(19)).is_none());
        let order: Vec<u32> = std::iter::from_fn(|| queue.pop_due(FrameCount(30)))
            .map(|p| p.writes.as_slice()[0].value)
            .collect();
        assert_eq!(order, [1, 2, 3]);
        assert!(queue.is_empty());
    }
}
