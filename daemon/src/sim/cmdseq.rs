//! Model of one port's x393 command sequencer, as Elphel's RTL (`cmd_frame_sequencer`)
//! behaves: 16 pages of 64 RAM words with a 6-bit write pointer each, absolute (frame mod 16)
//! and relative (+0 = ASAP .. +14) addressing, commands written as an address write followed
//! by a data write to the same location. A page is sent when its frame starts (while
//! running) and cleared when that frame ends, sent or not. tests/rtl_cmdseq.rs compares this
//! model with the RTL.

use crate::frameno::FrameNo;
use crate::hw::regmap::{SEQ_PAGE_WORDS, SEQ_PAGES, SeqErrors, WORD_ADDR_MASK, cmdseq};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command {
    pub target: u32,
    pub data: u32,
}

/// One page: its RAM and how many commands were written since it was cleared. The reader
/// sends entries up to the 6-bit write pointer, so 64 writes leave none to send and a 65th
/// leaves one (the 65th, in entry 0).
#[derive(Debug, Clone)]
struct Page {
    ram: Vec<Command>,
    written: usize,
}

impl Page {
    fn new() -> Self {
        Page {
            ram: Vec::with_capacity(SEQ_PAGE_WORDS),
            written: 0,
        }
    }

    fn push(&mut self, command: Command) {
        let entry = self.written % SEQ_PAGE_WORDS;
        if entry < self.ram.len() {
            self.ram[entry] = command;
        } else {
            self.ram.push(command);
        }
        self.written += 1;
    }

    /// The commands the reader sends: entries up to the write pointer.
    fn pending(&self) -> usize {
        self.written % SEQ_PAGE_WORDS
    }

    fn clear(&mut self) {
        self.ram.clear();
        self.written = 0;
    }
}

pub struct CmdSeq {
    pages: Vec<Page>,
    /// Address half of a command waiting for its data write: (location, target).
    pending_address: Option<(u32, u32)>,
    pub running: bool,
    pub irq_enabled: bool,
    pub irq_pending: bool,
    pub errors: SeqErrors,
}

impl Default for CmdSeq {
    fn default() -> Self {
        Self::new()
    }
}

impl CmdSeq {
    pub fn new() -> Self {
        CmdSeq {
            pages: (0..SEQ_PAGES).map(|_| Page::new()).collect(),
            pending_address: None,
            running: false,
            irq_enabled: false,
            irq_pending: false,
            errors: SeqErrors::default(),
        }
    }

    /// A CPU write to location `loc` (0..=0x1f) of this port's block, while the port's
    /// current frame (whose page has already been sent) is `frame`. Commands to send at once
    /// go to `now`.
    pub fn write(&mut self, loc: u32, value: u32, frame: FrameNo, now: &mut Vec<Command>) {
        if loc == cmdseq::CTRL {
            self.control(value, frame, now);
            return;
        }
        let (target, data) = match self.pending_address.take() {
            None => {
                self.pending_address = Some((loc, value & WORD_ADDR_MASK));
                return;
            }
            Some((first_loc, target)) if first_loc == loc => (target, value),
            Some((first_loc, _)) => {
                // Address and data went to different locations: a driver bug. Drop the
                // command visibly and take this write as the address of the next one.
                self.errors.record(self.page_of(first_loc, frame));
                self.pending_address = Some((loc, value & WORD_ADDR_MASK));
                return;
            }
        };
        let page = self.page_of(loc, frame);
        let command = Command { target, data };
        if page == frame.slot(SEQ_PAGES) as u32 && self.running {
            // The page the reader is on: it sends the command at once (ASAP).
            now.push(command);
            return;
        }
        let entries = &mut self.pages[page as usize];
        entries.push(command);
        // camd's addition: x393 does not report a page it wrapped (docs/registers.md).
        if entries.written >= SEQ_PAGE_WORDS {
            self.errors.record(page);
        }
    }

    /// The page a location addresses: absolute pages but the one just passed, which the RTL
    /// redirects to the current (ASAP) page; relative pages from the current one.
    fn page_of(&self, loc: u32, frame: FrameNo) -> u32 {
        let current = frame.slot(SEQ_PAGES) as u32;
        if loc < cmdseq::REL {
            let just_passed = (current + SEQ_PAGES - 1) % SEQ_PAGES;
            if loc == just_passed { current } else { loc }
        } else {
            (current + loc - cmdseq::REL) % SEQ_PAGES
        }
    }

    fn control(&mut self, value: u32, frame: FrameNo, now: &mut Vec<Command>) {
        self.pending_address = None;
        if value & cmdseq::CTRL_RESET != 0 {
            // The RTL also restarts its 4-bit frame number here; camd's keeps counting
            // (docs/registers.md, "Verified against the x393 RTL").
            self.pages.iter_mut().for_each(Page::clear);
            self.running = false;
        } else {
            match value & (3 << 12) {
                cmdseq::CTRL_RUN => {
                    self.running = true;
                    // The reader waits on the current page while stopped (pages it left are
                    // cleared): what the page holds goes out now.
                    let page = &mut self.pages[frame.slot(SEQ_PAGES)];
                    now.extend_from_slice(&page.ram[..page.pending()]);
                    page.clear();
                }
                cmdseq::CTRL_STOP => self.running = false,
                _ => {}
            }
        }
        match value & 3 {
            cmdseq::CTRL_IRQ_CLEAR => self.irq_pending = false,
            cmdseq::CTRL_IRQ_DISABLE => self.irq_enabled = false,
            cmdseq::CTRL_IRQ_ENABLE => self.irq_enabled = true,
            _ => {}
        }
    }

    /// Frame sync of `frame`: the page of the frame that ended is cleared (sent or not), and
    /// the new frame's page is handed out in order by swapping it with `out` (cleared first),
    /// so the page keeps a buffer with room and a write into it does not allocate. Stopped,
    /// nothing is handed out and the page waits for a run word until its frame ends.
    pub fn take_page(&mut self, frame: FrameNo, out: &mut Vec<Command>) {
        out.clear();
        let ended = (frame - 1).slot(SEQ_PAGES);
        self.pages[ended].clear();
        // The status bit is set at every sync; the mask only gates the interrupt line.
        self.irq_pending = true;
        let page = &mut self.pages[frame.slot(SEQ_PAGES)];
        if !self.running {
            return;
        }
        let pending = page.pending();
        page.ram.truncate(pending);
        std::mem::swap(&mut page.ram, out);
        page.clear();
    }

    pub fn page_len(&self, page: u32) -> usize {
        self.pages[(page % SEQ_PAGES) as usize].pending()
    }
}
