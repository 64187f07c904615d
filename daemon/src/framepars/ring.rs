//! The 16-page parameter ring of one port, with Elphel's modified-bitfields.
//!
//! Page `f mod 16` holds the parameters of frame `f` for `f` in `this ..= this + 15`. Each page
//! has the values, `mod` bits (parameters written *into this frame*), `modsince` bits
//! (parameters written into some *later* frame) — both with a summary word of one bit per
//! 32-bit word — and the mask of onchange functions still pending for the frame.
//!
//! A write to frame F sets F's value, `mod` bit and functions, propagates the value to later
//! pages up to the first one holding its own write of that parameter, and sets `modsince` on
//! the pages before F. When the ring advances, the page of the finished frame is recycled as
//! the new farthest frame: only the parameters in its `modsince` bits differ from the previous
//! farthest page, so only those are copied. A frame in which nothing changed costs no
//! per-parameter work at all.

use super::params::{FRAME_PARAMS, MOD_WORDS, p};
use crate::frameno::FrameNo;

pub const PAGES: u32 = 16;

/// A set of parameter indices as 32 words of bits plus a summary word.
#[derive(Clone)]
pub struct BitSet {
    words: [u32; MOD_WORDS],
    summary: u32,
}

impl Default for BitSet {
    fn default() -> Self {
        BitSet {
            words: [0; MOD_WORDS],
            summary: 0,
        }
    }
}

impl BitSet {
    pub fn set(&mut self, index: usize) {
        self.words[index / 32] |= 1 << (index % 32);
        self.summary |= 1 << (index / 32);
    }

    pub fn contains(&self, index: usize) -> bool {
        self.words[index / 32] & (1 << (index % 32)) != 0
    }

    pub fn is_empty(&self) -> bool {
        self.summary == 0
    }

    /// Clears the set, touching only the words that have bits.
    pub fn clear(&mut self) {
        let mut summary = self.summary;
        while summary != 0 {
            let word = summary.trailing_zeros() as usize;
            self.words[word] = 0;
            summary &= summary - 1;
        }
        self.summary = 0;
    }

    /// Calls `f` for every index in the set, in increasing order.
    pub fn for_each(&self, mut f: impl FnMut(usize)) {
        let mut summary = self.summary;
        while summary != 0 {
            let word = summary.trailing_zeros() as usize;
            let mut bits = self.words[word];
            while bits != 0 {
                f(word * 32 + bits.trailing_zeros() as usize);
                bits &= bits - 1;
            }
            summary &= summary - 1;
        }
    }

    pub fn intersects(&self, other: &BitSet) -> bool {
        let mut summary = self.summary & other.summary;
        while summary != 0 {
            let word = summary.trailing_zeros() as usize;
            if self.words[word] & other.words[word] != 0 {
                return true;
            }
            summary &= summary - 1;
        }
        false
    }
}

#[derive(Clone)]
pub struct Page {
    pub values: [u32; FRAME_PARAMS],
    /// Parameters written into this frame.
    pub modified: BitSet,
    /// Parameters written into a later frame.
    pub modified_since: BitSet,
    /// Onchange functions still to run for this frame.
    pub functions: u32,
    /// Onchange functions already run (programmed) for this frame.
    pub done: u32,
}

impl Page {
    fn new(values: [u32; FRAME_PARAMS]) -> Self {
        Page {
            values,
            modified: BitSet::default(),
            modified_since: BitSet::default(),
            functions: 0,
            done: 0,
        }
    }
}

pub struct Ring {
    pages: Box<[Page]>,
    this: FrameNo,
    /// Pages with pending functions, by page index (a 16-bit summary of `functions != 0`).
    pending_pages: u16,
}

pub fn page_index(frame: FrameNo) -> usize {
    frame.slot(PAGES)
}

impl Ring {
    /// A ring whose frames `this ..= this + 15` all hold `defaults`.
    pub fn new(this: FrameNo, defaults: [u32; FRAME_PARAMS]) -> Self {
        let mut pages: Vec<Page> = (0..PAGES).map(|_| Page::new(defaults)).collect();
        for ahead in 0..PAGES {
            let frame = this + ahead;
            pages[page_index(frame)].values[p::FRAME.index()] = frame.get();
        }
        Ring {
            pages: pages.into_boxed_slice(),
            this,
            pending_pages: 0,
        }
    }

    pub fn this(&self) -> FrameNo {
        self.this
    }

    /// The farthest frame the ring holds.
    pub fn farthest(&self) -> FrameNo {
        self.this + (PAGES - 1)
    }

    /// Frames ahead of `this` that `frame` is (negative: past).
    pub fn ahead(&self, frame: FrameNo) -> i32 {
        frame - self.this
    }

    pub fn in_ring(&self, frame: FrameNo) -> bool {
        (0..PAGES as i32).contains(&self.ahead(frame))
    }

    /// The page of `frame`; the caller guarantees `in_ring(frame)`.
    pub fn page(&self, frame: FrameNo) -> &Page {
        debug_assert!(self.in_ring(frame));
        &self.pages[page_index(frame)]
    }

    pub fn value(&self, frame: FrameNo, index: usize) -> u32 {
        self.page(frame).values[index]
    }

    /// Writes `value` to parameter `index` of `frame` (which must be in the ring), adding
    /// `functions` to the frame's pending set. With `propagate`, later frames without their
    /// own write of the parameter take the value too; the first frame with its own write gets
    /// `functions` as well if its value differs.
    pub fn write(
        &mut self,
        frame: FrameNo,
        index: usize,
        value: u32,
        functions: u32,
        propagate: bool,
    ) {
        let this = self.this;
        let ahead = self.ahead(frame) as u32;
        debug_assert!(ahead < PAGES);
        {
            let page = &mut self.pages[page_index(frame)];
            page.values[index] = value;
            page.modified.set(index);
            if functions != 0 {
                page.functions |= functions;
                self.pending_pages |= 1 << page_index(frame);
            }
        }
        if propagate {
            for later in ahead + 1..PAGES {
                let frame = this + later;
                let page = &mut self.pages[page_index(frame)];
                if page.modified.contains(index) {
                    // That frame keeps its own value; but the frame before it now differs, so
                    // its functions must (re)program the transition.
                    if page.values[index] != value && functions != 0 {
                        page.functions |= functions;
                        self.pending_pages |= 1 << page_index(frame);
                    }
                    break;
                }
                page.values[index] = value;
                // Functions already programmed for that frame from the old value (say, an
                // exposure computed with the old window's row time) must run again.
                let redo = page.done & functions;
                if redo != 0 {
                    page.functions |= redo;
                    self.pending_pages |= 1 << page_index(frame);
                }
            }
        }
        for earlier in 0..ahead {
            self.pages[page_index(this + earlier)]
                .modified_since
                .set(index);
        }
    }

    /// Adds `functions` to every frame after `frame` that shares its value of parameter
    /// `index` (up to the next frame with its own write).
    pub fn add_functions_after(&mut self, frame: FrameNo, index: usize, functions: u32) {
        let this = self.this;
        let ahead = self.ahead(frame) as u32;
        for later in ahead + 1..PAGES {
            let frame = this + later;
            let page = &mut self.pages[page_index(frame)];
            if page.modified.contains(index) {
                break;
            }
            page.functions |= functions;
            self.pending_pages |= 1 << page_index(frame);
        }
    }

    /// Sets a value only in `frame`'s page (no bits, no propagation): for per-page facts.
    pub fn set_page_value(&mut self, frame: FrameNo, index: usize, value: u32) {
        self.pages[page_index(frame)].values[index] = value;
    }

    /// Moves to the next frame: the page of the finished frame `this` becomes frame
    /// `this + 16`, a copy of frame `this + 15` made by copying only what changed. Returns
    /// functions that were still pending for the finished frame (they can no longer be
    /// programmed on time; the caller decides what to do with them).
    pub fn advance(&mut self) -> u32 {
        let finished = self.this;
        let newest = finished + (PAGES - 1);
        let recycled_index = page_index(finished);
        let source_index = page_index(newest);
        let leftover = self.pages[recycled_index].functions;
        // Split borrows of the two pages.
        let (recycled, source) = if recycled_index < source_index {
            let (a, b) = self.pages.split_at_mut(source_index);
            (&mut a[recycled_index], &b[0])
        } else {
            let (a, b) = self.pages.split_at_mut(recycled_index);
            (&mut b[0], &a[source_index])
        };
        let values = &mut recycled.values;
        recycled
            .modified_since
            .for_each(|index| values[index] = source.values[index]);
        recycled.modified_since.clear();
        recycled.modified.clear();
        recycled.functions = 0;
        recycled.done = 0;
        recycled.values[p::FRAME.index()] = (finished + PAGES).get();
        self.pending_pages &= !(1 << recycled_index);
        self.this = finished + 1;
        leftover
    }

    /// Frames with pending functions, in increasing frame order.
    pub fn frames_with_functions(&self) -> impl Iterator<Item = FrameNo> + '_ {
        let pending = self.pending_pages;
        let this = self.this;
        (0..PAGES)
            .map(move |ahead| this + ahead)
            .filter(move |&frame| pending & (1 << page_index(frame)) != 0)
    }

    pub fn has_pending_functions(&self) -> bool {
        self.pending_pages != 0
    }

    /// Takes the functions of `frame` that `due` selects (to run them now), leaving the rest
    /// pending; they count as done for the frame.
    pub fn take_functions(&mut self, frame: FrameNo, due: u32) -> u32 {
        let index = page_index(frame);
        let page = &mut self.pages[index];
        let taken = page.functions & due;
        page.functions &= !due;
        page.done |= taken;
        if page.functions == 0 {
            self.pending_pages &= !(1 << index);
        }
        taken
    }

    pub fn functions(&self, frame: FrameNo) -> u32 {
        self.page(frame).functions
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const fn f(n: u32) -> FrameNo {
        FrameNo(n)
    }

    fn ring() -> Ring {
        Ring::new(f(100), [0; FRAME_PARAMS])
    }

    #[test]
    fn write_propagates_until_the_next_own_write() {
        let mut ring = ring();
        ring.write(f(105), 7, 50, 0, true);
        ring.write(f(103), 7, 30, 0, true);
        assert_eq!(ring.value(f(102), 7), 0);
        assert_eq!(ring.value(f(103), 7), 30);
        assert_eq!(ring.value(f(104), 7), 30);
        assert_eq!(ring.value(f(105), 7), 50, "own write stops propagation");
        ring.write(f(104), 8, 1, 0, true);
        ring.write(f(102), 8, 2, 0b1, true);
        assert_eq!(
            ring.functions(f(104)),
            0b1,
            "the stop frame reprograms the transition"
        );
        assert_eq!(ring.value(f(115), 7), 50);
        assert!(ring.page(f(100)).modified_since.contains(7));
        assert!(ring.page(f(104)).modified_since.contains(7));
        assert!(!ring.page(f(105)).modified_since.contains(7));
    }

    #[test]
    fn advance_recycles_with_changes_only() {
        let mut ring = ring();
        ring.write(f(110), 9, 5, 0b10, true);
        assert_eq!(ring.frames_with_functions().collect::<Vec<_>>(), [f(110)]);
        for _ in 0..16 {
            ring.advance();
        }
        assert_eq!(ring.this(), f(116));
        for frame in 116..132 {
            assert_eq!(ring.value(f(frame), 9), 5, "frame {frame}");
            assert_eq!(ring.value(f(frame), p::FRAME.index()), frame);
        }
        // The functions of frame 110 were never taken: advance reported them as leftover.
        let mut ring = Ring::new(f(0), [0; FRAME_PARAMS]);
        ring.write(f(1), 3, 1, 0b100, true);
        assert_eq!(ring.advance(), 0);
        assert_eq!(ring.advance(), 0b100);
        assert!(!ring.has_pending_functions());
    }

    #[test]
    fn bitset_iterates_and_clears_sparse() {
        let mut set = BitSet::default();
        for i in [3, 64, 1023, 100] {
            set.set(i);
        }
        let mut seen = Vec::new();
        set.for_each(|i| seen.push(i));
        assert_eq!(seen, [3, 64, 100, 1023]);
        set.clear();
        assert!(set.is_empty());
        assert!(!set.contains(64));
    }
}
