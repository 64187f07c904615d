//! Model of one port's x393 command sequencer: 16 pages × 64 commands, absolute (frame mod 16)
//! and relative (+0 = ASAP .. +14) addressing, commands written as an address write followed
//! by a data write to the same location, pages executed at their frame's sync.

use crate::frameno::FrameNo;
use crate::hw::regmap::{SEQ_PAGES, SEQ_SLOTS, SeqErrors, WORD_ADDR_MASK, cmdseq};

/// What a write to the sequencer block asks the FPGA to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CmdSeqAction {
    Nothing,
    /// Execute now (ASAP, or a write to the page of the frame that just started).
    ExecuteNow {
        target: u32,
        data: u32,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command {
    pub target: u32,
    pub data: u32,
}

pub struct CmdSeq {
    pages: Vec<Vec<Command>>,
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
            pages: (0..SEQ_PAGES)
                .map(|_| Vec::with_capacity(SEQ_SLOTS))
                .collect(),
            pending_address: None,
            running: false,
            irq_enabled: false,
            irq_pending: false,
            errors: SeqErrors::default(),
        }
    }

    /// A CPU write to location `loc` (0..=0x1f) of this port's block, while the port's
    /// current frame (whose page has already been executed) is `frame`.
    pub fn write(&mut self, loc: u32, value: u32, frame: FrameNo) -> CmdSeqAction {
        if loc == cmdseq::CTRL {
            self.control(value);
            return CmdSeqAction::Nothing;
        }
        let (target, data) = match self.pending_address.take() {
            None => {
                self.pending_address = Some((loc, value & WORD_ADDR_MASK));
                return CmdSeqAction::Nothing;
            }
            Some((first_loc, target)) if first_loc == loc => (target, value),
            Some((first_loc, _)) => {
                // Address and data went to different locations: a driver bug. Drop the
                // command visibly and take this write as the address of the next one.
                self.errors
                    .record(self.page_of(first_loc, frame).unwrap_or(0));
                self.pending_address = Some((loc, value & WORD_ADDR_MASK));
                return CmdSeqAction::Nothing;
            }
        };
        match self.page_of(loc, frame) {
            None => CmdSeqAction::ExecuteNow { target, data },
            Some(page) => {
                let page_cmds = &mut self.pages[page as usize];
                if page_cmds.len() >= SEQ_SLOTS {
                    self.errors.record(page);
                } else {
                    page_cmds.push(Command { target, data });
                }
                CmdSeqAction::Nothing
            }
        }
    }

    /// The page a location addresses, or `None` for "execute now".
    fn page_of(&self, loc: u32, frame: FrameNo) -> Option<u32> {
        let current = frame.slot(SEQ_PAGES) as u32;
        if loc < cmdseq::REL {
            // The page of the frame that has just started was executed at its sync: a write
            // to it is late and goes to ASAP (x393 "just missed" rule).
            (loc != current).then_some(loc)
        } else {
            let ahead = loc - cmdseq::REL;
            (ahead != 0).then_some((current + ahead) % SEQ_PAGES)
        }
    }

    fn control(&mut self, value: u32) {
        self.pending_address = None;
        if value & cmdseq::CTRL_RESET != 0 {
            self.pages.iter_mut().for_each(Vec::clear);
            self.running = false;
        }
        match value & (3 << 12) {
            cmdseq::CTRL_RUN => self.running = true,
            cmdseq::CTRL_STOP => self.running = false,
            _ => {}
        }
        match value & 3 {
            cmdseq::CTRL_IRQ_CLEAR => self.irq_pending = false,
            cmdseq::CTRL_IRQ_DISABLE => self.irq_enabled = false,
            cmdseq::CTRL_IRQ_ENABLE => self.irq_enabled = true,
            _ => {}
        }
    }

    /// Frame sync of `frame`: hands out the page's commands in order (none if stopped) by
    /// swapping the page with `out` (cleared first), so the page keeps a buffer with room and
    /// a write into it does not allocate.
    pub fn take_page(&mut self, frame: FrameNo, out: &mut Vec<Command>) {
        out.clear();
        if self.running {
            std::mem::swap(&mut self.pages[frame.slot(SEQ_PAGES)], out);
        }
    }

    pub fn page_len(&self, page: u32) -> usize {
        self.pages[(page % SEQ_PAGES) as usize].len()
    }
}
