//! Frame numbers: the one type every layer counts frames in.
//!
//! The FPGA counts frames per sensor port in a 32-bit register that wraps (camd's bitstream
//! extension; the stock x393 gives only its low 4 bits, which the sequencer driver extends).
//! [`FrameNo`] is that count. Its order is *wrap-aware*: `a` is after `b` when the signed
//! distance `a − b` (mod 2³²) is positive, so the order is right for any two frames less than
//! 2³¹ frames apart (24 days at 1,000 fps) — the only pairs a daemon ever compares. Frames
//! exactly 2³¹ apart are unordered ([`PartialOrd`] says `None`).
//!
//! [`FrameCount`] is the 64-bit extended count, for the few places whose order must survive
//! the 32-bit wrap (the pending queue keys transactions by it).
//!
//! Nothing outside this module does arithmetic on raw frame numbers.

use std::cmp::Ordering;
use std::fmt;
use std::ops::{Add, AddAssign, Sub, SubAssign};

use serde::{Deserialize, Serialize};

/// A port's 32-bit hardware frame number, with wrap-aware order and arithmetic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FrameNo(pub u32);

impl FrameNo {
    pub const fn new(frame: u32) -> Self {
        FrameNo(frame)
    }

    /// The raw 32-bit count (for registers, atomics and the wire).
    pub const fn get(self) -> u32 {
        self.0
    }

    /// Frames from `earlier` to `self`: positive when `self` is later, negative when it is
    /// earlier (wrap-aware).
    pub const fn since(self, earlier: FrameNo) -> i32 {
        self.0.wrapping_sub(earlier.0) as i32
    }

    /// `self` comes after `other`.
    pub const fn is_after(self, other: FrameNo) -> bool {
        self.since(other) > 0
    }

    /// `self` is `other` or comes after it: "frame `other` has been reached at `self`".
    pub const fn reached(self, other: FrameNo) -> bool {
        self.since(other) >= 0
    }

    /// `self` comes before `other`.
    pub const fn is_before(self, other: FrameNo) -> bool {
        self.since(other) < 0
    }

    /// The later of two frames.
    pub fn latest(self, other: FrameNo) -> FrameNo {
        if other.is_after(self) { other } else { self }
    }

    /// The index of this frame in a ring of `len` slots indexed by frame number (`len` a
    /// power of two, so the index is continuous across the 32-bit wrap).
    pub const fn slot(self, len: u32) -> usize {
        debug_assert!(len.is_power_of_two());
        (self.0 & (len - 1)) as usize
    }

    /// The frame `self + n` where `n` may be negative.
    pub const fn offset(self, n: i32) -> FrameNo {
        FrameNo(self.0.wrapping_add_signed(n))
    }

    /// The frame congruent to `low` modulo `modulus` (a power of two, e.g. the hardware's 16
    /// frame pages) that is nearest to `expected` — how a 4-bit hardware frame number is
    /// extended when the full frame is known to be about `expected`.
    pub fn nearest_with_low_bits(low: u32, modulus: u32, expected: FrameNo) -> FrameNo {
        debug_assert!(modulus.is_power_of_two());
        let half = (modulus / 2) as i32;
        let mut offset = (low.wrapping_sub(expected.0) & (modulus - 1)) as i32;
        if offset >= half {
            offset -= modulus as i32;
        }
        expected.offset(offset)
    }
}

impl FrameNo {
    /// The first frame at or after `self` whose number is ≡ `low` (mod `modulus`, a power of
    /// two): where a 4-bit hardware count that moved forward by under 16 frames now is.
    pub fn next_with_low_bits(self, low: u32, modulus: u32) -> FrameNo {
        debug_assert!(modulus.is_power_of_two());
        self + (low.wrapping_sub(self.0) & (modulus - 1))
    }

    /// The last frame at or before `self` whose number is ≡ `low` (mod `modulus`).
    pub fn last_with_low_bits(self, low: u32, modulus: u32) -> FrameNo {
        debug_assert!(modulus.is_power_of_two());
        self - (self.0.wrapping_sub(low) & (modulus - 1))
    }
}

impl PartialOrd for FrameNo {
    fn partial_cmp(&self, other: &FrameNo) -> Option<Ordering> {
        match self.since(*other) {
            0 => Some(Ordering::Equal),
            i32::MIN => None,
            d if d > 0 => Some(Ordering::Greater),
            _ => Some(Ordering::Less),
        }
    }
}

impl Add<u32> for FrameNo {
    type Output = FrameNo;
    fn add(self, frames: u32) -> FrameNo {
        FrameNo(self.0.wrapping_add(frames))
    }
}

impl AddAssign<u32> for FrameNo {
    fn add_assign(&mut self, frames: u32) {
        *self = *self + frames;
    }
}

impl Sub<u32> for FrameNo {
    type Output = FrameNo;
    fn sub(self, frames: u32) -> FrameNo {
        FrameNo(self.0.wrapping_sub(frames))
    }
}

impl SubAssign<u32> for FrameNo {
    fn sub_assign(&mut self, frames: u32) {
        *self = *self - frames;
    }
}

/// The distance between two frames, as [`FrameNo::since`].
impl Sub<FrameNo> for FrameNo {
    type Output = i32;
    fn sub(self, earlier: FrameNo) -> i32 {
        self.since(earlier)
    }
}

/// A frame number compared with a raw count (tests and registers read naturally).
impl PartialEq<u32> for FrameNo {
    fn eq(&self, other: &u32) -> bool {
        self.0 == *other
    }
}

impl From<u32> for FrameNo {
    fn from(frame: u32) -> Self {
        FrameNo(frame)
    }
}

impl From<FrameNo> for u32 {
    fn from(frame: FrameNo) -> u32 {
        frame.0
    }
}

impl fmt::Display for FrameNo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(&self.0, f)
    }
}

/// A frame counted from the port's start without wrapping (64 bits): the order of keys that
/// must not break when the 32-bit count wraps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct FrameCount(pub u64);

impl FrameCount {
    /// The 32-bit frame number of this count.
    pub const fn frame(self) -> FrameNo {
        FrameNo(self.0 as u32)
    }

    /// The count of `frame`, taken as the one nearest to `self` (within ±2³¹ frames).
    pub const fn extend(self, frame: FrameNo) -> FrameCount {
        let delta = frame.since(self.frame()) as i64;
        FrameCount(self.0.saturating_add_signed(delta))
    }
}

impl Add<u64> for FrameCount {
    type Output = FrameCount;
    fn add(self, frames: u64) -> FrameCount {
        FrameCount(self.0 + frames)
    }
}

impl fmt::Display for FrameCount {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(&self.0, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_and_distance_are_wrap_aware() {
        let last = FrameNo(u32::MAX);
        let first = last + 1;
        assert_eq!(first, FrameNo(0));
        assert!(first.is_after(last) && last.is_before(first));
        assert!(first > last, "0 comes after 2^32-1");
        assert_eq!(first - last, 1);
        assert_eq!(last - first, -1);
        assert_eq!(first - 3u32, FrameNo(u32::MAX - 2));
        assert!(first.reached(first) && !last.reached(first));
        assert_eq!(FrameNo(5).latest(FrameNo(3)), FrameNo(5));
        assert_eq!(FrameNo(1).latest(last), FrameNo(1));
        assert_eq!(FrameNo(0).partial_cmp(&FrameNo(1 << 31)), None);
        assert_eq!(FrameNo(7).offset(-9), FrameNo(u32::MAX - 1));
        assert_eq!(FrameNo(u32::MAX).slot(16), 15);
        assert_eq!(FrameNo(0).slot(16), 0);
        assert_eq!(format!("{}", FrameNo(42)), "42");
    }

    #[test]
    fn low_bits_extend_to_the_nearest_frame() {
        // 60 ≡ 12 (mod 16) is the nearest to 58; 79 ≡ 15 the nearest to 81.
        assert_eq!(
            FrameNo::nearest_with_low_bits(12, 16, FrameNo(58)),
            FrameNo(60)
        );
        assert_eq!(
            FrameNo::nearest_with_low_bits(15, 16, FrameNo(81)),
            FrameNo(79)
        );
        assert_eq!(
            FrameNo::nearest_with_low_bits(0, 16, FrameNo(1)),
            FrameNo(0)
        );
        assert_eq!(
            FrameNo::nearest_with_low_bits(15, 16, FrameNo(1)),
            FrameNo(u32::MAX)
        );
    }

    #[test]
    fn low_bits_move_forward_or_back() {
        assert_eq!(FrameNo(14).next_with_low_bits(2, 16), FrameNo(18));
        assert_eq!(FrameNo(18).next_with_low_bits(2, 16), FrameNo(18));
        assert_eq!(FrameNo(u32::MAX).next_with_low_bits(1, 16), FrameNo(1));
        assert_eq!(FrameNo(18).last_with_low_bits(15, 16), FrameNo(15));
        assert_eq!(FrameNo(1).last_with_low_bits(15, 16), FrameNo(u32::MAX));
    }

    #[test]
    fn counts_extend_across_the_wrap() {
        let count = FrameCount(u32::MAX as u64);
        assert_eq!(count.extend(FrameNo(2)), FrameCount(u32::MAX as u64 + 3));
        assert_eq!(
            count.extend(FrameNo(u32::MAX - 4)),
            FrameCount(u32::MAX as u64 - 4)
        );
        assert_eq!((count + 1).frame(), FrameNo(0));
        // Before the first frame there is nothing to count: it saturates at 0.
        assert_eq!(FrameCount(3).extend(FrameNo(u32::MAX)), FrameCount(0));
    }
}
