//! A [`Sequencers`] that records what the functions ask for instead of driving hardware:
//! for benchmarks of the parameter logic alone and for tests that check what was scheduled.

use super::Sequencers;
use crate::frameno::FrameNo;
use crate::sequencer::{FrameTarget, Scheduled, SeqError};

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Recorded {
    Command {
        target: FrameTarget,
        register: u32,
        data: u32,
    },
    I2c {
        target: FrameTarget,
        index: u8,
        payload: Vec<u8>,
    },
}

#[derive(Debug, Default)]
pub struct Recorder {
    pub port: usize,
    /// The frame the "hardware" is in (what `read_sync` reports).
    pub frame: FrameNo,
    /// Keep the recorded writes (off: count only, for benchmarks).
    pub keep: bool,
    pub recorded: Vec<Recorded>,
    pub count: u64,
}

impl Recorder {
    pub fn new(port: usize, frame: FrameNo, keep: bool) -> Self {
        Recorder {
            port,
            frame,
            keep,
            recorded: Vec::new(),
            count: 0,
        }
    }

    fn scheduled(&self, target: FrameTarget) -> Scheduled {
        match target {
            FrameTarget::Asap => Scheduled::Asap,
            FrameTarget::Absolute(frame) => Scheduled::OnFrame(frame),
            FrameTarget::Relative(n) => Scheduled::OnFrame(self.frame + n),
        }
    }
}

impl Sequencers for Recorder {
    fn command(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        self.count += 1;
        if self.keep {
            self.recorded.push(Recorded::Command {
                target,
                register,
                data,
            });
        }
        Ok(self.scheduled(target))
    }

    fn i2c(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<Scheduled, SeqError> {
        self.count += 1;
        if self.keep {
            self.recorded.push(Recorded::I2c {
                target,
                index,
                payload: payload.to_vec(),
            });
        }
        Ok(self.scheduled(target))
    }

    fn read_sync(&mut self, _expected: FrameNo) -> Result<(FrameNo, u64), SeqError> {
        Ok((self.frame, 0))
    }

    fn known_frame(&self) -> FrameNo {
        self.frame
    }

    fn i2c_reach(&mut self) -> Result<FrameNo, SeqError> {
        Ok(self.frame + crate::hw::regmap::SEQ_MAX_AHEAD)
    }

    fn port(&self) -> usize {
        self.port
    }
}
