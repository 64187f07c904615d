//! Property test: random command schedules on several ports, interleaved with frame syncs,
//! produce exactly the register-write history that a small, obviously-correct model predicts
//! (a map from (port, frame) to the commands for it, plus ASAP writes in call order).

use std::collections::HashMap;

use proptest::prelude::*;

use camd::frameno::FrameNo;
use camd::hw::regmap::{self, SEQ_MAX_AHEAD, SEQ_SLOTS};
use camd::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use camd::sim::{ClockMode, SimConfig, Simulator, WriteVia};

const PORTS: usize = 3;

#[derive(Debug, Clone)]
enum Op {
    Schedule {
        port: usize,
        target: Target,
        register: u32,
        data: u32,
    },
    /// Many commands for one frame, to reach the page limit.
    Burst {
        port: usize,
        ahead: u32,
        count: usize,
    },
    Step(u32),
}

#[derive(Debug, Clone, Copy)]
enum Target {
    Asap,
    /// Relative to the current frame, possibly in the past or too far.
    Absolute(i32),
    Relative(u32),
}

/// Plain FPGA registers (histogram windows of the four ports): storage the sim records.
fn register_strategy() -> impl Strategy<Value = u32> {
    (0..regmap::PORTS as u32, 0..8u32)
        .prop_map(|(p, r)| regmap::sensor::base(p as usize) + regmap::sensor::HIST_LT0 + r)
}

fn op_strategy() -> impl Strategy<Value = Op> {
    let target = prop_oneof![
        Just(Target::Asap),
        (-3i32..18).prop_map(Target::Absolute),
        (0u32..17).prop_map(Target::Relative),
    ];
    prop_oneof![
        6 => (0..PORTS, target, register_strategy(), any::<u32>()).prop_map(|(port, target, register, data)| Op::Schedule { port, target, register, data }),
        1 => (0..PORTS, 1u32..15, 1usize..70).prop_map(|(port, ahead, count)| Op::Burst { port, ahead, count }),
        3 => (1u32..4).prop_map(Op::Step),
    ]
}

#[derive(Default)]
struct Model {
    frame: [u32; PORTS],
    pages: HashMap<(usize, u32), Vec<(u32, u32)>>,
    history: Vec<(u32, u32, WriteVia)>,
}

impl Model {
    fn schedule(
        &mut self,
        port: usize,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        let current = self.frame[port];
        let frame = match target {
            FrameTarget::Asap => {
                self.history.push((register, data, WriteVia::Asap { port }));
                return Ok(Scheduled::Asap);
            }
            FrameTarget::Relative(n) if n == 0 || n > SEQ_MAX_AHEAD => {
                return Err(SeqError::RelativeOutOfRange(n));
            }
            FrameTarget::Relative(n) => current + n,
            FrameTarget::Absolute(f) => f.get(),
        };
        let (frame_no, current_no) = (FrameNo(frame), FrameNo(current));
        if frame <= current {
            return Err(SeqError::TooLate {
                frame: frame_no,
                current: current_no,
            });
        }
        if frame - current > SEQ_MAX_AHEAD {
            return Err(SeqError::TooFar {
                frame: frame_no,
                current: current_no,
                max_ahead: SEQ_MAX_AHEAD,
            });
        }
        let page = self.pages.entry((port, frame)).or_default();
        if page.len() == SEQ_SLOTS {
            return Err(SeqError::PageFull {
                frame: frame_no,
                slots: SEQ_SLOTS,
            });
        }
        page.push((register, data));
        Ok(Scheduled::OnFrame(frame_no))
    }

    fn step(&mut self) {
        for port in 0..PORTS {
            self.frame[port] += 1;
            let frame = self.frame[port];
            for (register, data) in self.pages.remove(&(port, frame)).unwrap_or_default() {
                self.history.push((
                    register,
                    data,
                    WriteVia::Page {
                        port,
                        frame: FrameNo(frame),
                    },
                ));
            }
        }
    }
}

fn resolve(target: Target, current: u32) -> FrameTarget {
    match target {
        Target::Asap => FrameTarget::Asap,
        Target::Absolute(delta) => FrameTarget::Absolute(FrameNo(current).offset(delta)),
        Target::Relative(n) => FrameTarget::Relative(n),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn sequencer_history_matches_reference_model(ops in proptest::collection::vec(op_strategy(), 1..120)) {
        let sim = Simulator::new(SimConfig {
            ports: PORTS,
            clock: ClockMode::Stepped,
            initial_period_ns: 1_000_000,
            circbuf_bytes: 1 << 16,
        }).unwrap();
        let hw = sim.hardware();
        let mut drivers: Vec<PortSequencers> = (0..PORTS).map(|p| {
            let mut seq = PortSequencers::new(hw.regs.clone(), p);
            seq.init().unwrap();
            seq
        }).collect();
        let mut model = Model::default();
        // Start with frames well above zero so "past" absolute frames exist.
        // (The drivers see 4-bit frame numbers, so they look at every frame.)
        for _ in 0..20 {
            sim.step();
            model.step();
            for seq in &mut drivers {
                seq.read_frame().unwrap();
            }
        }
        for op in ops {
            match op {
                Op::Schedule { port, target, register, data } => {
                    let target = resolve(target, model.frame[port]);
                    let got = drivers[port].command(target, register, data);
                    let want = model.schedule(port, target, register, data);
                    prop_assert_eq!(got, want);
                }
                Op::Burst { port, ahead, count } => {
                    let frame = FrameNo(model.frame[port] + ahead);
                    for i in 0..count {
                        let got = drivers[port].command(FrameTarget::Absolute(frame), regmap::sensor::base(port) + regmap::sensor::HIST_LT0, i as u32);
                        let want = model.schedule(port, FrameTarget::Absolute(frame), regmap::sensor::base(port) + regmap::sensor::HIST_LT0, i as u32);
                        prop_assert_eq!(got, want);
                    }
                }
                Op::Step(n) => {
                    for _ in 0..n {
                        sim.step();
                        model.step();
                        for seq in &mut drivers {
                            seq.read_frame().unwrap();
                        }
                    }
                }
            }
            let history: Vec<(u32, u32, WriteVia)> = sim
                .register_history()
                .into_iter()
                .filter(|w| w.via != WriteVia::Cpu)
                .map(|w| (w.target, w.data, w.via))
                .collect();
            prop_assert_eq!(&history, &model.history);
        }
    }
}
