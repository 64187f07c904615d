//! camd's command-sequencer programming run through Elphel's own RTL of the block
//! (`cmd_frame_sequencer`, in Icarus Verilog) and through camd's simulator, compared command
//! by command: the same commands, in the same order, leaving in the same frames; the same
//! 4-bit frame numbers and interrupt bits after each sync. The writes come from camd's real
//! driver (`sequencer::PortSequencers`) through a recording tap on the register bus, plus raw
//! writes for what the driver never does (relative pages, the page just passed, overfull
//! pages, control words). tests/rtl/README.md has the trace format; docs/registers.md
//! ("Verified against the x393 RTL") what is verified and what is not.

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use camd::frameno::FrameNo;
use camd::hw::Region;
use camd::hw::regmap::{CmdSeqMuxStatus, cmdseq, status};
use camd::hw::tap::BusTap;
use camd::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use camd::sim::{Simulator, WriteVia};
use common::rtl::{self, SavedTrace, Trace, XorShift};

/// Plain registers (no side effects in the simulator) that the commands write.
const TARGETS: std::ops::Range<u32> = 0x100..0x200;

/// The testbench, compiled once per test binary.
fn testbench() -> Option<&'static (PathBuf, tempfile::TempDir)> {
    rtl::testbench(
        "rtl_cmdseq",
        "cmdseq_tb.v",
        &[
            "util_modules/cmd_frame_sequencer.v",
            "util_modules/cmd_deser.v",
        ],
    )
}

/// A command as it left a sequencer: in which frame of the trace, to which register, what.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sent {
    frame: u32,
    target: u32,
    data: u32,
}

/// What one side did after a frame sync: its 4-bit frame number, interrupt status and mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct AfterSync {
    frame: u32,
    frame_no: u32,
    irq_status: bool,
    irq_mask: bool,
}

/// Both sides' records.
#[derive(Debug, Default)]
struct Record {
    sent: Vec<Sent>,
    syncs: Vec<AfterSync>,
}

/// camd's driver and simulator with the bus recorded as a trace.
struct CoSim {
    sim: Simulator,
    tap: Arc<BusTap>,
    /// The register bus as the driver sees it (through the tap).
    regs: Region,
    seq: PortSequencers,
    trace: Trace,
    /// The simulator's frame at the trace's frame 0.
    start: FrameNo,
    sim_record: Record,
    /// What the driver said it scheduled (`Scheduled`): the RTL must send exactly these when
    /// the script has no raw writes.
    promised: Vec<Sent>,
    driver_only: bool,
}

impl CoSim {
    /// The driver's `init` (reset, run, interrupt on) at a frame ≡ 0 (mod 16): where the RTL's
    /// own frame number restarts on reset (see `a_reset_restarts_the_rtl_frame_number`).
    fn new() -> CoSim {
        Self::at_current_frame(rtl::stepped_sim_at_page_zero())
    }

    fn at_current_frame(sim: Simulator) -> CoSim {
        let hw = sim.hardware();
        let tap = Arc::new(BusTap::new(hw.regs.backend()));
        let regs = Region::new("regs", tap.clone());
        let seq = PortSequencers::new(regs.clone(), 0);
        let start = sim.frame(0);
        sim.drain_register_history();
        let mut cosim = CoSim {
            sim,
            tap,
            regs,
            seq,
            trace: Trace::default(),
            start,
            sim_record: Record::default(),
            promised: Vec::new(),
            driver_only: true,
        };
        cosim.seq.init().unwrap();
        cosim.collect();
        cosim
    }

    /// The trace frame the simulator is in.
    fn frame(&self) -> u32 {
        (self.sim.frame(0) - self.start) as u32
    }

    /// Moves what the bus saw into the trace and what the simulator sent into its record.
    fn collect(&mut self) {
        self.trace.replay(&self.tap.take());
        let now = self.frame();
        for write in self.sim.drain_register_history() {
            let frame = match write.via {
                WriteVia::Cpu => continue,
                WriteVia::Asap { .. } => now,
                WriteVia::Page { frame, .. } => (frame - self.start) as u32,
            };
            self.sim_record.sent.push(Sent {
                frame,
                target: write.target,
                data: write.data,
            });
        }
    }

    /// One frame sync on both sides.
    fn sync(&mut self) {
        self.collect();
        self.sim.step();
        self.trace.sync();
        self.collect();
        let hw = self.sim.hardware();
        let mux = hw.regs.read_word(status::CMDSEQMUX).unwrap();
        self.sim_record.syncs.push(AfterSync {
            frame: self.frame(),
            frame_no: CmdSeqMuxStatus(mux).frame(0),
            irq_status: mux >> 16 & 1 == 1,
            irq_mask: mux >> 20 & 1 == 1,
        });
        self.seq.read_frame().unwrap();
        self.tap.take();
    }

    fn syncs(&mut self, n: u32) {
        (0..n).for_each(|_| self.sync());
    }

    /// A raw register write (what the driver never does itself).
    fn raw(&mut self, word: u32, value: u32) {
        self.driver_only = false;
        self.regs.write_word(word, value).unwrap();
        if word == cmdseq::base(0) + cmdseq::CTRL {
            // A run word releases up to a page at once in the simulator; the RTL sends it
            // command by command, and a stop word within that time would cut it short.
            self.collect();
            self.trace.drain();
        }
    }

    /// A raw command: address then data to one location of port 0's block.
    fn raw_command(&mut self, location: u32, target: u32, data: u32) {
        let word = cmdseq::base(0) + location;
        self.raw(word, target);
        self.raw(word, data);
    }

    /// A command through the driver, with the frame it says the command will leave in.
    fn driver(
        &mut self,
        target: FrameTarget,
        register: u32,
        data: u32,
    ) -> Result<Scheduled, SeqError> {
        let scheduled = self.seq.command(target, register, data)?;
        let frame = match scheduled {
            Scheduled::OnFrame(frame) => (frame - self.start) as u32,
            Scheduled::Asap | Scheduled::Late { .. } => self.frame(),
        };
        self.promised.push(Sent {
            frame,
            target: register,
            data,
        });
        Ok(scheduled)
    }

    fn command(&mut self, target: FrameTarget, register: u32, data: u32) {
        self.driver(target, register, data).unwrap();
    }

    /// Ends the script: the trace, the simulator's record, and (for a script of driver
    /// commands only) what the driver promised, in the order it must leave.
    fn finish(mut self) -> (Trace, Record, Option<Vec<Sent>>) {
        self.collect();
        let mut promised = self.promised;
        promised.sort_by_key(|sent| sent.frame);
        let promised = self.driver_only.then_some(promised);
        (self.trace, self.sim_record, promised)
    }
}

/// The RTL's record of a trace.
fn run_rtl(trace: &Trace) -> Option<Record> {
    let (vvp, dir) = testbench()?;
    let run_dir = tempfile::tempdir_in(dir.path()).unwrap();
    let lines = rtl::run(vvp, trace, run_dir.path(), &[]);
    let mut record = Record::default();
    let mut last_status = None;
    for line in &lines {
        let fields: Vec<&str> = line.split_whitespace().collect();
        // An `x` or `z` in a field (an unknown bit on the RTL's outputs) is a failure too.
        let hex = |i: usize| {
            u32::from_str_radix(fields[i], 16)
                .unwrap_or_else(|_| panic!("the RTL's record has {line:?}"))
        };
        let dec = |i: usize| {
            fields[i]
                .parse::<u32>()
                .unwrap_or_else(|_| panic!("the RTL's record has {line:?}"))
        };
        match fields.first().copied() {
            Some("c") => record.sent.push(Sent {
                frame: dec(1),
                target: hex(2),
                data: hex(3),
            }),
            Some("n") if dec(1) > 0 => last_status = Some((dec(1), hex(2))),
            Some("q") => {
                let (frame, frame_no) = last_status.take().expect("n before q");
                record.syncs.push(AfterSync {
                    frame,
                    frame_no,
                    irq_status: dec(2) == 1,
                    irq_mask: dec(3) == 1,
                });
            }
            _ => {}
        }
    }
    Some(record)
}

/// Where the two records first differ, with the neighbourhood of the difference.
fn compare(rtl: &Record, camd: &Record) -> Result<(), String> {
    rtl::first_difference("command", &rtl.sent, &camd.sent)?;
    if let Some(i) =
        (0..rtl.syncs.len().max(camd.syncs.len())).find(|&i| rtl.syncs.get(i) != camd.syncs.get(i))
    {
        return Err(format!(
            "after sync {i}: RTL {:?}, camd {:?}",
            rtl.syncs.get(i),
            camd.syncs.get(i)
        ));
    }
    Ok(())
}

/// Runs the script's trace through the RTL and compares; `None` when the RTL cannot run here.
fn cosimulate(cosim: CoSim) -> Option<(Trace, Record, Record)> {
    let (trace, camd, promised) = cosim.finish();
    let saved = SavedTrace::new(&trace);
    let rtl = run_rtl(&trace)?;
    let mut comparisons = vec![("camd's simulator", compare(&rtl, &camd))];
    // The driver's own account: each command leaves in the frame it said.
    if let Some(promised) = promised {
        let kept = Record {
            sent: promised,
            syncs: rtl.syncs.clone(),
        };
        comparisons.push(("the driver's schedule", compare(&rtl, &kept)));
    }
    saved.judge(comparisons);
    Some((trace, rtl, camd))
}

#[test]
fn absolute_pages_from_the_driver_run_in_their_frames() {
    let mut c = CoSim::new();
    c.sync();
    for round in 0..3u32 {
        let now = c.seq.frame();
        for ahead in 1..=14u32 {
            for k in 0..3 {
                let data = round << 16 | ahead << 8 | k;
                c.command(
                    FrameTarget::Absolute(now + ahead),
                    TARGETS.start + ahead,
                    data,
                );
            }
        }
        c.command(FrameTarget::Relative(5), TARGETS.start + 20, round);
        c.command(FrameTarget::Asap, TARGETS.start + 21, round);
        c.syncs(5);
    }
    c.syncs(16);
    let (_, rtl, _) = match cosimulate(c) {
        Some(records) => records,
        None => return,
    };
    assert_eq!(rtl.sent.len(), 3 * (14 * 3 + 2));
}

#[test]
fn relative_pages_asap_to_plus_14_run_from_the_frame_the_write_lands_in() {
    let mut c = CoSim::new();
    for start in [1u32, 7, 16] {
        while c.frame() < start {
            c.sync();
        }
        for ahead in 0..=14u32 {
            c.raw_command(
                cmdseq::REL + ahead,
                TARGETS.start + ahead,
                start << 8 | ahead,
            );
        }
    }
    c.syncs(18);
    if let Some((_, rtl, _)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 3 * 15);
    }
}

#[test]
fn the_page_just_passed_and_the_current_page_run_at_once() {
    let mut c = CoSim::new();
    c.syncs(3);
    for k in 0..4u32 {
        let page = c.seq.frame().slot(16) as u32;
        c.raw_command(cmdseq::ABS + page, TARGETS.start, 0x100 + k);
        c.raw_command(cmdseq::ABS + (page + 15) % 16, TARGETS.start + 1, 0x200 + k);
        c.raw_command(cmdseq::ABS + (page + 14) % 16, TARGETS.start + 2, 0x300 + k);
        c.sync();
    }
    c.syncs(16);
    if let Some((_, rtl, _)) = cosimulate(c) {
        // The current page and the one just passed at once (8), the one two back 14 frames on.
        assert_eq!(rtl.sent.len(), 12);
        let at_once = rtl.sent.iter().filter(|s| s.data < 0x300).count();
        assert!(rtl.sent[..at_once].iter().all(|s| s.frame <= 7));
    }
}

#[test]
fn a_page_holds_63_commands_and_the_64th_wraps_it() {
    let mut c = CoSim::new();
    c.sync();
    let now = c.seq.frame();
    // The driver fills a page to its 63 commands and refuses the next before writing it.
    for k in 0..63u32 {
        c.command(FrameTarget::Absolute(now + 2), TARGETS.start, k);
    }
    assert!(matches!(
        c.seq
            .command(FrameTarget::Absolute(now + 2), TARGETS.start, 63),
        Err(SeqError::PageFull { slots: 63, .. })
    ));
    // Raw writes past that: 64 commands in a page leave none, 65 leave only the last.
    for (page_ahead, count) in [(4u32, 64u32), (6, 65)] {
        let page = (now + page_ahead).slot(16) as u32;
        for k in 0..count {
            c.raw_command(cmdseq::ABS + page, TARGETS.start + 1, page_ahead << 8 | k);
        }
    }
    c.syncs(8);
    if let Some((_, rtl, _)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 63 + 1);
        assert_eq!(rtl.sent[63].data, 6 << 8 | 64);
    }
}

#[test]
fn stop_run_and_reset_act_on_the_pages_as_the_rtl_does() {
    let mut c = CoSim::new();
    c.sync();
    let now = c.seq.frame();
    let ctrl = cmdseq::base(0) + cmdseq::CTRL;
    for ahead in 1..=6u32 {
        c.command(
            FrameTarget::Absolute(now + ahead),
            TARGETS.start + ahead,
            ahead,
        );
    }
    c.sync();
    // Stopped for two frames: what comes due meanwhile.
    c.raw(ctrl, cmdseq::CTRL_STOP);
    c.syncs(2);
    c.raw(ctrl, cmdseq::CTRL_RUN);
    c.syncs(2);
    // A reset drops every page (and stops); a later run starts from empty pages. (At a frame
    // ≡ 0 mod 16, where the RTL's restarted frame number agrees with camd's.)
    c.command(FrameTarget::Relative(3), TARGETS.start, 0x77);
    while c.frame() % 16 != 0 {
        c.sync();
    }
    c.command(FrameTarget::Relative(2), TARGETS.start, 0x78);
    c.raw(ctrl, cmdseq::CTRL_RESET);
    c.syncs(1);
    c.raw(ctrl, cmdseq::CTRL_RUN | cmdseq::CTRL_IRQ_DISABLE);
    c.syncs(4);
    c.raw(ctrl, cmdseq::CTRL_IRQ_ENABLE);
    c.syncs(1);
    c.raw(ctrl, cmdseq::CTRL_IRQ_CLEAR);
    c.syncs(16);
    cosimulate(c);
}

/// A departure: a reset restarts the RTL's 4-bit frame number at 0; camd's keeps counting
/// (its full `ext FRAME_COUNT`, of which the 4-bit number is the low bits, numbers frames as
/// the compressor's records do). The driver reads the frame number after its reset either way.
#[test]
fn a_reset_restarts_the_rtl_frame_number_and_not_camds() {
    let mut c = CoSim::new();
    c.syncs(5);
    c.raw(cmdseq::base(0) + cmdseq::CTRL, cmdseq::CTRL_RESET);
    c.raw(cmdseq::base(0) + cmdseq::CTRL, cmdseq::CTRL_RUN);
    c.syncs(3);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    let numbers = |r: &Record| r.syncs.iter().map(|s| s.frame_no).collect::<Vec<_>>();
    assert_eq!(numbers(&rtl), [1, 2, 3, 4, 5, 1, 2, 3]);
    assert_eq!(numbers(&camd), [1, 2, 3, 4, 5, 6, 7, 8]);
}

/// A departure: stopped, writes to the current page (ASAP, the page just passed) stay in it;
/// when its frame ends the RTL clears the page's write pointer but not its reader's, which
/// then, on the next run, sends the rest of the page's RAM — entries never written in this
/// frame (stale commands of older frames on the camera, unknown bits here). camd's simulator
/// drops them with the page. camd's driver stops the sequencer only by resetting it.
#[test]
fn writes_to_the_current_page_while_stopped_replay_stale_entries_on_the_rtl() {
    let mut c = CoSim::new();
    c.sync();
    let ctrl = cmdseq::base(0) + cmdseq::CTRL;
    // One command sent while running: the page's reader is at entry 1.
    c.raw_command(cmdseq::REL, TARGETS.start, 1);
    c.raw(ctrl, cmdseq::CTRL_STOP);
    c.raw_command(cmdseq::REL, TARGETS.start, 2);
    c.raw_command(cmdseq::REL, TARGETS.start, 3);
    c.sync();
    c.raw(ctrl, cmdseq::CTRL_RUN);
    c.syncs(2);
    let (trace, camd, _) = c.finish();
    let data: Vec<u32> = camd.sent.iter().map(|s| s.data).collect();
    assert_eq!(data, [1]);
    let Some((vvp, dir)) = testbench() else {
        return;
    };
    let run_dir = tempfile::tempdir_in(dir.path()).unwrap();
    let lines = rtl::run(vvp, &trace, run_dir.path(), &[]);
    let sent: Vec<&String> = lines.iter().filter(|l| l.starts_with("c ")).collect();
    // The first, then after the run the two written while stopped (a frame late) and the
    // 61 entries after them that were never written.
    assert_eq!(sent.len(), 1 + 63, "{sent:?}");
    assert!(sent[1].ends_with(" 00000002") && sent[2].ends_with(" 00000003"));
    assert!(sent[3..].iter().all(|l| l.contains("xxxx")), "{sent:?}");
}

/// `frames` frames of random driver commands (absolute, relative and ASAP, up to full pages)
/// and raw writes (relative pages, the page just passed, stop/run, interrupt control).
fn random_script(seed: u64, frames: u32, raw: bool) -> CoSim {
    let mut rng = XorShift(seed);
    let mut c = CoSim::new();
    let ctrl = cmdseq::base(0) + cmdseq::CTRL;
    let mut running = true;
    while c.frame() < frames {
        let burst = match rng.below(10) {
            0..=4 => rng.below(3),
            5..=8 => rng.below(12),
            _ => rng.below(80),
        };
        for _ in 0..burst {
            let target = TARGETS.start + rng.below((TARGETS.end - TARGETS.start) as u64);
            let data = rng.next() as u32;
            let op = rng.below(if raw { 20 } else { 15 });
            match op {
                0..=11 => {
                    let ahead = 1 + rng.below(14);
                    let frame = c.seq.frame() + ahead;
                    // A full page is refused before anything is written.
                    let _ = c.driver(FrameTarget::Absolute(frame), target, data);
                }
                12..=13 => {
                    let _ = c.driver(FrameTarget::Relative(1 + rng.below(14)), target, data);
                }
                // Stopped, the current page is not written: see
                // `writes_to_the_current_page_while_stopped_replay_stale_entries_on_the_rtl`.
                14 | 17 if !running => {}
                14 => c.command(FrameTarget::Asap, target, data),
                15..=16 => {
                    let ahead = rng.below(15);
                    if running || ahead > 0 {
                        c.raw_command(cmdseq::REL + ahead, target, data);
                    }
                }
                17 => {
                    let page = (c.seq.frame().slot(16) as u32 + 15) % 16;
                    c.raw_command(cmdseq::ABS + page, target, data);
                }
                18 => {
                    running = !running || rng.below(4) != 0;
                    let run = if running {
                        cmdseq::CTRL_RUN
                    } else {
                        cmdseq::CTRL_STOP
                    };
                    c.raw(ctrl, run);
                }
                _ => c.raw(ctrl, cmdseq::CTRL_IRQ_CLEAR + rng.below(3)),
            }
        }
        c.sync();
    }
    if raw {
        c.raw(ctrl, cmdseq::CTRL_RUN);
    }
    c.syncs(16);
    c
}

/// Two random scripts of `frames` frames each (two tests, so the harness runs them side by
/// side): commands leave as the driver said, and as camd's simulator sends them.
fn random_scripts(seeds: [u64; 2], frames: u32, raw: bool) {
    for seed in seeds {
        let Some((trace, rtl, _)) = cosimulate(random_script(seed, frames, raw)) else {
            return;
        };
        assert!(trace.syncs >= frames);
        assert!(
            rtl.sent.len() > 1000,
            "seed {seed:#x}: {} commands",
            rtl.sent.len()
        );
    }
}

/// With `random_raw_writes_agree_over_5000_frames`, 10,000 random frames.
#[test]
fn random_driver_scripts_leave_as_scheduled_over_5000_frames() {
    random_scripts([0x5eed_0001, 0x5eed_0002], 2_500, false);
}

#[test]
fn random_raw_writes_agree_over_5000_frames() {
    random_scripts([0x5eed_0003, 0x5eed_0004], 2_500, true);
}

#[test]
fn a_mutated_trace_fails_the_comparison() {
    // The driver's relative page off by one: every write to relative +3 goes to +4.
    let mut c = CoSim::new();
    c.sync();
    for k in 0..5u32 {
        c.raw_command(cmdseq::REL + 3, TARGETS.start, k);
        c.sync();
    }
    c.syncs(8);
    let (trace, camd, _) = c.finish();
    let good = match run_rtl(&trace) {
        Some(record) => record,
        None => return,
    };
    compare(&good, &camd).expect("the unmutated trace agrees");
    let from = format!("w {:04x} ", cmdseq::base(0) + cmdseq::REL + 3);
    let to = format!("w {:04x} ", cmdseq::base(0) + cmdseq::REL + 4);
    let mutated = Trace {
        text: trace.text.replace(&from, &to),
        ..trace.clone()
    };
    assert_ne!(mutated.text, trace.text);
    let bad = run_rtl(&mutated).unwrap();
    let difference = compare(&bad, &camd).expect_err("a page off by one must not compare equal");
    assert!(difference.contains("command 0 differs"), "{difference}");
}
