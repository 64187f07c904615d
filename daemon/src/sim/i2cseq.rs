//! Model of one port's x393 I²C sequencer: a 256-entry transaction table in x393's layout,
//! 16 pages × 63 data words with the command sequencer's paging (the current page and the page
//! just passed go out at once, behind what the current page still holds), and a bus that takes
//! x393's time per transaction. The sequencer sends one page per frame. A page still being sent
//! when the next frame starts makes camd's model wait with the frame advance and count it;
//! x393 does not wait (its frame number follows the command sequencer's, and a page not sent
//! two frames on is cut off): docs/registers.md lists this departure.

use crate::frameno::FrameNo;
use std::collections::VecDeque;

use crate::hw::regmap::i2c::{self, TableEntry};
use crate::hw::regmap::{SEQ_PAGES, SEQ_SLOTS, SeqErrors};

/// A transaction decoded from the page words, ready to go on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transaction {
    pub slave: u8,
    pub payload: Payload,
    pub duration_ns: u64,
}

/// Most bytes one transaction carries (the table entry's count is 4 bits).
pub const MAX_PAYLOAD: usize = 15;

/// The bytes of one transaction, held inline: decoding may run inside camd's frame thread's
/// register write (a write that missed its page goes out at once), where the model must not
/// allocate any more than the FPGA does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Payload {
    bytes: [u8; MAX_PAYLOAD],
    len: u8,
}

impl Payload {
    fn push(&mut self, byte: u8) {
        if let Some(slot) = self.bytes.get_mut(self.len as usize) {
            *slot = byte;
            self.len += 1;
        }
    }

    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
}

pub struct I2cSeq {
    table: Vec<u32>,
    table_addr: u8,
    pages: Vec<Vec<u32>>,
    /// Words of the page being sent, with the ASAP words written since it was loaded.
    sending: VecDeque<u32>,
    /// Words the current page has taken (loaded and ASAP): x393's page holds 63.
    current_words: usize,
    /// The sequencer's own frame counter (full width; the status shows 4 bits).
    pub frame: FrameNo,
    pub running: bool,
    /// Transaction on the bus and the time it completes.
    pub in_flight: Option<(u64, Transaction)>,
    /// True while a frame sync has passed that the sequencer could not yet follow.
    pub waiting: bool,
    pub errors: SeqErrors,
    pub late_advances: u32,
    pub bad_words: u32,
}

impl Default for I2cSeq {
    fn default() -> Self {
        Self::new()
    }
}

impl I2cSeq {
    pub fn new() -> Self {
        I2cSeq {
            table: vec![0; i2c::TABLE_ENTRIES],
            table_addr: 0,
            pages: (0..SEQ_PAGES)
                .map(|_| Vec::with_capacity(SEQ_SLOTS))
                .collect(),
            // The FPGA's queues are fixed memories: sized once, so that a write that just
            // missed its page (queued at once, on camd's frame thread) allocates nothing.
            sending: VecDeque::with_capacity(SEQ_PAGES as usize * SEQ_SLOTS),
            current_words: 0,
            frame: FrameNo(0),
            running: false,
            in_flight: None,
            waiting: false,
            errors: SeqErrors::default(),
            late_advances: 0,
            bad_words: 0,
        }
    }

    /// Write to the I2C_CTRL register.
    pub fn control(&mut self, value: u32) {
        match value >> i2c::MODE_SHIFT {
            i2c::MODE_TABLE_ADDR => self.table_addr = value as u8,
            i2c::MODE_TABLE_DATA => {
                self.table[self.table_addr as usize] = value;
                self.table_addr = self.table_addr.wrapping_add(1);
            }
            i2c::MODE_CONTROL => {
                if value & i2c::CTRL_RESET != 0 {
                    self.pages.iter_mut().for_each(Vec::clear);
                    self.sending.clear();
                    self.current_words = 0;
                    self.running = false;
                }
                match value & (3 << 12) {
                    i2c::CTRL_RUN => self.running = true,
                    i2c::CTRL_STOP => self.running = false,
                    _ => {}
                }
            }
            _ => {}
        }
    }

    /// Write of a data word to absolute page `page` (`relative == false`) or relative
    /// offset `page` (0 = ASAP).
    pub fn write(&mut self, page: u32, relative: bool, word: u32) {
        let current = self.frame.slot(SEQ_PAGES) as u32;
        let just_passed = (current + SEQ_PAGES - 1) % SEQ_PAGES;
        let target = if relative {
            match page {
                0 => None,
                // x393 writes relative +15 into the page just passed, which is cleared at the
                // next sync: the word is lost (counted here, silent on the FPGA).
                15 => {
                    self.errors.record(just_passed);
                    return;
                }
                _ => Some((current + page) % SEQ_PAGES),
            }
        } else if page == current || page == just_passed {
            // The current page is being sent, and x393 redirects the page just passed to it:
            // both go out at once, behind what the current page still holds.
            None
        } else {
            Some(page)
        };
        match target {
            None => {
                if self.current_words >= SEQ_SLOTS {
                    self.errors.record(current);
                } else {
                    self.current_words += 1;
                    self.sending.push_back(word);
                }
            }
            Some(page) => {
                let words = &mut self.pages[page as usize];
                if words.len() >= SEQ_SLOTS {
                    // A 64th word wraps x393's 6-bit write pointer: the page looks empty and
                    // all 64 are lost (a 65th is then the page's only word). Counted here.
                    self.errors.record(page);
                    words.clear();
                } else {
                    words.push(word);
                }
            }
        }
    }

    /// Takes the next transaction from `queue`, decoding the table entry its first word
    /// names; malformed words (empty table entries) are counted and skipped.
    fn decode(table: &[u32], queue: &mut VecDeque<u32>, bad: &mut u32) -> Option<Transaction> {
        while let Some(first) = queue.pop_front() {
            let word = table[(first >> 24) as usize];
            let entry = TableEntry::decode(word);
            if word >> i2c::MODE_SHIFT != i2c::MODE_TABLE_DATA
                || !TableEntry::is_write(word)
                || !entry.valid()
            {
                *bad += 1;
                continue;
            }
            let n = entry.payload_bytes as usize;
            let mut payload = Payload::default();
            // With 4 bytes or more, the first comes from the table (x393 `RAH`).
            let from_table = usize::from(n > i2c::FIRST_WORD_BYTES as usize);
            if from_table == 1 {
                payload.push(entry.rah);
            }
            let in_first = (n - from_table).min(i2c::FIRST_WORD_BYTES as usize);
            for k in (0..in_first).rev() {
                payload.push((first >> (8 * k)) as u8);
            }
            let mut remaining = n - from_table - in_first;
            while remaining > 0 {
                let word = queue.pop_front().unwrap_or(0);
                let here = remaining.min(4);
                for k in (0..here).rev() {
                    payload.push((word >> (8 * k)) as u8);
                }
                remaining -= here;
            }
            return Some(Transaction {
                slave: entry.slave,
                payload,
                duration_ns: entry.transaction_ns(),
            });
        }
        None
    }

    /// Starts the next transaction at `now` if the bus is free, advancing through frame
    /// pages up to `port_frame` (the command sequencer's frame) as pages finish.
    pub fn try_start(&mut self, now: u64, port_frame: FrameNo) {
        if self.in_flight.is_some() {
            return;
        }
        if !self.running {
            // A stopped sequencer follows the frame counter without sending anything.
            while self.frame != port_frame {
                self.frame += 1;
                self.pages[self.frame.slot(SEQ_PAGES)].clear();
            }
            self.waiting = false;
            return;
        }
        loop {
            if let Some(tx) = Self::decode(&self.table, &mut self.sending, &mut self.bad_words) {
                self.in_flight = Some((now + tx.duration_ns, tx));
                return;
            }
            if self.frame == port_frame {
                self.waiting = false;
                return;
            }
            // Page done: follow the command sequencer's frame, one page at a time.
            self.frame += 1;
            let page = self.frame.slot(SEQ_PAGES);
            self.current_words = self.pages[page].len();
            self.sending.extend(self.pages[page].drain(..));
        }
    }

    /// The port's frame sync: note whether the sequencer can follow at once.
    pub fn on_frame_sync(&mut self, now: u64, port_frame: FrameNo) {
        self.try_start(now, port_frame);
        if self.frame != port_frame {
            self.waiting = true;
            self.late_advances += 1;
        }
    }

    /// Completes the transaction on the bus (the caller delivers it to the slave).
    pub fn complete(&mut self) -> Option<Transaction> {
        self.in_flight.take().map(|(_, tx)| tx)
    }

    pub fn next_event(&self) -> Option<u64> {
        self.in_flight.as_ref().map(|(t, _)| *t)
    }

    pub fn busy(&self) -> bool {
        self.in_flight.is_some() || !self.sending.is_empty()
    }
}
