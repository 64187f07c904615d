//! Frame parameters: per port, the parameters of this frame and the 15 ahead, changed by
//! atomic transactions aimed at a chosen frame, and turned into command- and I²C-sequencer
//! writes by onchange functions so that each change takes effect on exactly that frame.
//!
//! - [`params`]: the parameter table, onchange functions and their latencies;
//! - [`port`]: one port's parameters ([`PortParams`]): transactions in, frame syncs, reads;
//! - [`ring`]: the 16 pages with `mod`/`modsince` bitfields;
//! - [`pending`]: transactions for frames beyond the ring, in frame order;
//! - [`programmer`]: when the pending onchange functions run and how their sequencer writes
//!   go out;
//! - [`functions`]: what each onchange function programs (generic part) and
//!   [`sensor`]: the sensor-specific part (MT9P006);
//! - [`past`]: what was in effect for the last 2048 frames, readable from any thread;
//! - [`waiters`]: waiting for a frame from async or blocking code.
//!
//! Semantics follow Elphel's `framepars` driver, with its known weaknesses fixed: every error
//! has its own type (too late — with the earliest frame still possible —, too early, unknown,
//! read-only, out of range); a late write is refused, never silently moved to "now"; and
//! frames beyond the ring's reach wait in a pending queue instead of being refused.
//!
//! Ownership: a [`PortParams`] is plain data with one owner — in the daemon the frame thread,
//! which advances it at each frame sync and applies the transactions servers post to it (see
//! `camera`). Nothing here locks. What other threads may read while the owner works is
//! published lock-free: the past ring ([`past::PastReader`]) and the frame clock
//! ([`waiters::FrameClock`]).

pub mod functions;
pub mod params;
pub mod past;
pub mod pending;
pub mod port;
pub mod programmer;
pub mod recorder;
pub mod ring;
pub mod sensor;
pub mod waiters;

use thiserror::Error;

use crate::frameno::FrameNo;
use crate::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use params::{ParamId, Valid};
use past::PastError;

pub use port::PortParams;

/// Most writes one transaction may carry.
pub const MAX_WRITES: usize = 256;
/// Transactions that may wait in the pending queue, per port.
pub const MAX_PENDING: usize = 4096;
/// Room reserved in the pending queue beyond [`MAX_PENDING`]: entries the functions add
/// themselves (follow-ups, undoing just-this-frame writes) are not refused.
pub const PENDING_SLACK: usize = 256;
/// How far ahead a transaction may be aimed (about 9 hours at 30 fps).
pub const MAX_FUTURE_FRAMES: u32 = 1_000_000;

/// What the functions need from the sequencers (the real drivers, or a recorder in benches).
pub trait Sequencers: Send {
    fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError>;
    fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError>;
    /// Reads the hardware's current frame, known to be about `expected` (from interrupt
    /// counts or the ring), and the timestamp the FPGA latched at its sync.
    fn read_sync(&mut self, expected: FrameNo) -> Result<(FrameNo, u64), SeqError>;
    /// The hardware frame as last read (no register access).
    fn known_frame(&self) -> FrameNo;
    /// The farthest frame whose I²C page can be written without aliasing (the I²C sequencer
    /// may lag the port's frame).
    fn i2c_reach(&mut self) -> Result<FrameNo, SeqError>;
    fn port(&self) -> usize;
}

impl Sequencers for PortSequencers {
    fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        PortSequencers::command(self, target, register, data)
    }
    fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError> {
        PortSequencers::i2c(self, target, index, payload)
    }
    fn read_sync(&mut self, expected: FrameNo) -> Result<(FrameNo, u64), SeqError> {
        let frame = self.read_frame_near(expected)?;
        Ok((frame, self.sync_timestamp_us()?))
    }
    fn known_frame(&self) -> FrameNo {
        self.frame()
    }
    fn i2c_reach(&mut self) -> Result<FrameNo, SeqError> {
        PortSequencers::i2c_reach(self)
    }
    fn port(&self) -> usize {
        PortSequencers::port(self)
    }
}

/// A bit-field inside a parameter: `width` bits starting at bit `start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitField {
    pub start: u8,
    pub width: u8,
}

/// One parameter write of a transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamWrite {
    pub id: ParamId,
    pub value: u32,
    /// Update only these bits (the value is shifted into place).
    pub field: Option<BitField>,
    /// Treat as a change even if the value is unchanged (re-runs the functions).
    pub force_new: bool,
    /// Only this frame: later frames keep what they had.
    pub just_this: bool,
    /// Written by camd's auto-exposure/white-balance loop (`autoexp`), which owns EXPOS and
    /// the gains of the frames it is on for; everybody else's writes of them are refused
    /// there. Servers never set it: requests cannot say they come from the loop.
    pub from_loop: bool,
}

impl ParamWrite {
    pub fn new(id: ParamId, value: u32) -> Self {
        ParamWrite {
            id,
            value,
            field: None,
            force_new: false,
            just_this: false,
            from_loop: false,
        }
    }

    /// A write of the auto-exposure/white-balance loop.
    pub fn by_loop(id: ParamId, value: u32) -> Self {
        ParamWrite {
            from_loop: true,
            ..ParamWrite::new(id, value)
        }
    }
}

/// Which frame a transaction is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetFrame {
    Absolute(FrameNo),
    /// Frames after the current one.
    Relative(u32),
    /// The earliest frame all the writes can still reach.
    Asap,
}

/// Which values a write may carry, for [`TxnError::OutOfRange`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Validity {
    /// The parameter's own range or set.
    Param(Valid),
    /// A bit field of `width` bits: `0..=max`.
    Field { max: u32, width: u8 },
}

impl std::fmt::Display for Validity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Validity::Param(valid) => valid.fmt(f),
            Validity::Field { max, width } => write!(f, "0..{max} for a {width}-bit field"),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TxnError {
    #[error(
        "frame {frame} is too late: the earliest frame these parameters can still reach is {earliest}"
    )]
    TooLate { frame: FrameNo, earliest: FrameNo },
    #[error(
        "frame {frame} is too far ahead (at most {max_ahead} frames after the current frame {current})"
    )]
    TooEarly {
        frame: FrameNo,
        current: FrameNo,
        max_ahead: u32,
    },
    #[error("unknown parameter {:#x}", .0.0)]
    UnknownParameter(ParamId),
    #[error("parameter {name} is read-only")]
    ReadOnly { name: &'static str },
    #[error("value {value} is out of range for {name} (valid: {valid})")]
    OutOfRange {
        name: &'static str,
        value: u32,
        valid: Validity,
    },
    #[error("bit field {start}+{width} does not fit in 32 bits")]
    BadBitField { start: u8, width: u8 },
    #[error("a transaction carries at most {max} writes, got {got}")]
    TooManyWrites { got: usize, max: usize },
    #[error("the pending queue of port {port} is full ({max} transactions)")]
    QueueFull { port: usize, max: usize },
    #[error(
        "{name} of frame {frame} belongs to the {owner} loop; turn it off in the same transaction to take over"
    )]
    LoopActive {
        name: &'static str,
        frame: FrameNo,
        owner: LoopKind,
    },
    #[error("the {owner} loop is off for frame {frame}: it does not write {name} there")]
    LoopOff {
        name: &'static str,
        frame: FrameNo,
        owner: LoopKind,
    },
    #[error("hardware: {0}")]
    Hardware(SeqError),
}

/// camd's closed loops that own parameters of the frames they are on for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopKind {
    /// `AE_ON`: EXPOS and the four gains.
    AutoExposure,
    /// `WB_ON`: the four gains.
    WhiteBalance,
}

impl std::fmt::Display for LoopKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LoopKind::AutoExposure => "auto-exposure",
            LoopKind::WhiteBalance => "white-balance",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GetError {
    #[error("unknown parameter {:#x}", .0.0)]
    UnknownParameter(ParamId),
    #[error(transparent)]
    Past(#[from] PastError),
    #[error("parameter {name} is not kept for past frames")]
    NotKept { name: &'static str },
}

/// Where a transaction went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// Into the ring, for this frame.
    InRing { frame: FrameNo },
    /// Into the pending queue; it enters the ring when its frame comes within reach.
    Queued { frame: FrameNo },
}

impl Applied {
    pub fn frame(self) -> FrameNo {
        match self {
            Applied::InRing { frame } | Applied::Queued { frame } => frame,
        }
    }
}

/// Counters of one port.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub transactions: u64,
    pub missed_syncs: u64,
    /// Sequencer writes that reached the FPGA after their frame had started.
    pub late: u64,
    /// Sequencer writes refused by the driver (page full and the like).
    pub sequencer_errors: u64,
    /// Frames whose exposure had to share a latched shutter width with a neighbour.
    pub exposure_conflicts: u64,
    pub functions_run: u64,
}

/// A write's value merged into the old value (whole, or into its bit field).
pub(crate) fn merge(old: u32, write: &ParamWrite) -> u32 {
    match write.field {
        None => write.value,
        Some(BitField { start, width }) => {
            let mask = if width >= 32 {
                u32::MAX
            } else {
                ((1u32 << width) - 1) << start
            };
            (old & !mask) | ((write.value << start) & mask)
        }
    }
}

/// A sequencer write a function asks for.
#[derive(Debug, Clone, Copy)]
pub(crate) enum SeqOp {
    Command { register: u32, data: u32 },
    I2c { register: u8, value: u16 },
}
