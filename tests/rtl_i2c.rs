//! camd's I²C-sequencer programming run through Elphel's own RTL of the block (`sensor_i2c`,
//! with `tests/rtl/i2c_tb.v`'s I²C slave model decoding the bus) and through camd's simulator,
//! compared transaction by transaction: the same bytes to the same slave, in the same order,
//! completed in the same frames; the same 4-bit frame number after each sync. The writes come
//! from camd's driver (`sequencer::PortSequencers`: reset, run, table programming,
//! transactions) through the recording bus tap, plus raw writes for what the driver never does.
//! Frames are short (the bit engine runs at real SCL timing, ≈ 28,000 mclk cycles a second in
//! Icarus), and so are the SCL periods of the random scripts.

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use camd::frameno::FrameNo;
use camd::hw::Region;
use camd::hw::mt9p006;
use camd::hw::regmap::{SEQ_SLOTS, i2c, sensor};
use camd::hw::tap::BusTap;
use camd::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use camd::sim::Simulator;
use common::rtl::{self, SavedTrace, Trace, XorShift};

/// The testbench, compiled once per test binary.
fn testbench() -> Option<&'static (PathBuf, tempfile::TempDir)> {
    rtl::testbench(
        "rtl_i2c",
        "i2c_tb.v",
        &[
            "sensor/sensor_i2c.v",
            "sensor/sensor_i2c_prot.v",
            "sensor/sensor_i2c_scl_sda.v",
            "util_modules/cmd_deser.v",
            "util_modules/fifo_same_clock.v",
            "util_modules/status_generate.v",
        ],
    )
}

/// One transaction as it completed on the bus: frame of the trace, address byte (slave
/// address and R/W), the bytes after it.
#[derive(Debug, Clone, PartialEq, Eq)]
struct OnBus {
    frame: u32,
    address: u8,
    bytes: Vec<u8>,
}

#[derive(Debug, Default)]
struct Record {
    sent: Vec<OnBus>,
    /// The block's 4-bit frame number after each sync.
    frame_numbers: Vec<u32>,
}

/// camd's driver and simulator with the bus recorded as a trace.
struct CoSim {
    sim: Simulator,
    tap: Arc<BusTap>,
    regs: Region,
    seq: PortSequencers,
    trace: Trace,
    start: FrameNo,
    period_ns: u64,
    sim_record: Record,
    /// What the driver said it scheduled, with the bytes it was given: the RTL must put
    /// exactly these on the bus when the script has no raw writes.
    promised: Vec<OnBus>,
    driver_only: bool,
}

impl CoSim {
    /// The driver's `init` and table entry 0 for the sensor at `scl_hz`, frames of
    /// `period_ns`, at a frame ≡ 0 (mod 16).
    fn new(period_ns: u64, scl_hz: u32) -> CoSim {
        let sim = rtl::stepped_sim_at_page_zero();
        let tap = Arc::new(BusTap::new(sim.hardware().regs.backend()));
        let regs = Region::new("regs", tap.clone());
        // The frame period, as the driver's callers program it (camsync's period register).
        regs.write_word(
            camd::hw::regmap::global::TRIG_PERIOD,
            (period_ns / 10) as u32,
        )
        .unwrap();
        let mut seq = PortSequencers::new(regs.clone(), 0);
        let start = sim.frame(0);
        seq.init().unwrap();
        seq.set_i2c_entry(
            0,
            i2c::TableEntry::for_speed(mt9p006::I2C_ADDRESS, 3, scl_hz),
        )
        .unwrap();
        let mut trace = Trace::default();
        trace.replay(&tap.take());
        CoSim {
            sim,
            tap,
            regs,
            seq,
            trace,
            start,
            period_ns,
            sim_record: Record::default(),
            promised: Vec::new(),
            driver_only: true,
        }
    }

    fn frame(&self) -> u32 {
        (self.sim.frame(0) - self.start) as u32
    }

    fn collect(&mut self) {
        self.trace.replay(&self.tap.take());
        for delivery in self.sim.drain_i2c_log() {
            self.sim_record.sent.push(OnBus {
                frame: (delivery.port_frame - self.start) as u32,
                address: delivery.slave << 1,
                bytes: delivery.payload,
            });
        }
    }

    /// The rest of the frame on both sides (its transactions), then the next sync. The
    /// testbench's frame is as long as the simulator's: its writes and reads count.
    fn sync(&mut self) {
        self.collect();
        self.trace
            .idle_until(self.period_ns * i2c::MCLK_HZ / 1_000_000_000);
        self.sim.step();
        self.trace.sync();
        self.collect();
        self.sim_record
            .frame_numbers
            .push(self.seq.i2c_status().unwrap().frame());
        self.seq.read_frame().unwrap();
        self.collect();
    }

    fn syncs(&mut self, n: u32) {
        (0..n).for_each(|_| self.sync());
    }

    /// One sensor-register write through the driver (entry 0: register, 16-bit value).
    fn write(&mut self, target: FrameTarget, reg: u8, value: u16) -> Result<(), SeqError> {
        self.transaction(target, 0, &i2c::reg8_data16(reg, value))
    }

    /// A transaction through the driver, with the frame it says the transaction goes out in.
    fn transaction(
        &mut self,
        target: FrameTarget,
        index: u8,
        payload: &[u8],
    ) -> Result<(), SeqError> {
        let scheduled = self.seq.i2c(target, index, payload)?;
        let frame = match scheduled {
            Scheduled::OnFrame(frame) => (frame - self.start) as u32,
            Scheduled::Asap | Scheduled::Late { .. } => self.frame(),
        };
        let entry = self.seq.i2c_entry(index).expect("programmed entry");
        self.promised.push(OnBus {
            frame,
            address: entry.slave << 1,
            bytes: payload.to_vec(),
        });
        Ok(())
    }

    /// A raw register write (what the driver never does itself).
    fn raw(&mut self, word: u32, value: u32) {
        self.driver_only = false;
        self.regs.write_word(word, value).unwrap();
    }

    /// A raw data word to an I²C page location (absolute 0..15 or relative 0..15).
    fn raw_word(&mut self, relative: bool, page: u32, word: u32) {
        let base = if relative {
            sensor::I2C_REL
        } else {
            sensor::I2C_ABS
        };
        self.raw(sensor::base(0) + base + page, word);
    }

    /// Ends the script: the trace, the simulator's record and (for a script of driver
    /// transactions only) what the driver promised, in the order it must go out.
    fn finish(mut self) -> (Trace, Record, Option<Vec<OnBus>>) {
        self.collect();
        let mut promised = self.promised;
        promised.sort_by_key(|sent| sent.frame);
        let promised = self.driver_only.then_some(promised);
        (self.trace, self.sim_record, promised)
    }
}

fn run_rtl(trace: &Trace) -> Option<Record> {
    let (vvp, dir) = testbench()?;
    let run_dir = tempfile::tempdir_in(dir.path()).unwrap();
    let lines = rtl::run(vvp, trace, run_dir.path(), &[]);
    let mut record = Record::default();
    for line in &lines {
        let fields: Vec<&str> = line.split_whitespace().collect();
        let bad = || panic!("the RTL's record has {line:?}");
        match fields.first().copied() {
            Some("x") => {
                let frame = fields[1].parse().unwrap_or_else(|_| bad());
                // Unacknowledged bytes (`n`) and repeated STARTs (`r`) are not camd's
                // writes: they make the comparison fail as different bytes.
                let bytes: Vec<u8> = fields[3..]
                    .iter()
                    .map(|b| u8::from_str_radix(b, 16).unwrap_or(0xee))
                    .collect();
                record.sent.push(OnBus {
                    frame,
                    address: bytes.first().copied().unwrap_or(0),
                    bytes: bytes.get(1..).unwrap_or(&[]).to_vec(),
                });
            }
            Some("n") if fields[1] != "0" => {
                record
                    .frame_numbers
                    .push(u32::from_str_radix(fields[2], 16).unwrap_or_else(|_| bad()));
            }
            _ => {}
        }
    }
    Some(record)
}

fn compare(rtl: &Record, camd: &Record) -> Result<(), String> {
    rtl::first_difference("transaction", &rtl.sent, &camd.sent)?;
    if rtl.frame_numbers != camd.frame_numbers {
        return Err(format!(
            "frame numbers differ: RTL {:?}, camd {:?}",
            rtl.frame_numbers, camd.frame_numbers
        ));
    }
    Ok(())
}

fn cosimulate(cosim: CoSim) -> Option<(Trace, Record)> {
    let (trace, camd, promised) = cosim.finish();
    let saved = SavedTrace::new(&trace);
    let rtl = run_rtl(&trace)?;
    let mut comparisons = vec![("camd's simulator", compare(&rtl, &camd))];
    // The driver's own account: each transaction with its bytes, in the frame it said.
    if let Some(promised) = promised {
        let kept = Record {
            sent: promised,
            frame_numbers: rtl.frame_numbers.clone(),
        };
        comparisons.push(("the driver's schedule", compare(&rtl, &kept)));
    }
    saved.judge(comparisons);
    Some((trace, rtl))
}

/// 250 µs frames at 400 kHz: the sensor's own programming (one write 93.75 µs).
const SENSOR_FRAME_NS: u64 = 250_000;
/// SCL at 10 MHz (DLY 2, the fastest x393 runs: 3.75 µs a write) and 20 µs frames: many frames
/// in little simulation time.
const FAST_SCL: u32 = 10_000_000;
const FAST_FRAME_NS: u64 = 20_000;

#[test]
fn the_drivers_sensor_writes_go_out_in_their_frames() {
    // At the sensor's 400 kHz: ASAP, two in one page, one in the next.
    let mut c = CoSim::new(SENSOR_FRAME_NS, 400_000);
    c.sync();
    let now = c.seq.frame();
    c.write(FrameTarget::Absolute(now + 2), 0x09, 0x0123)
        .unwrap();
    c.write(FrameTarget::Absolute(now + 2), 0x2b, 0x0042)
        .unwrap();
    c.write(FrameTarget::Absolute(now + 3), 0x2c, 0x0043)
        .unwrap();
    c.write(FrameTarget::Asap, 0x0a, 0x0007).unwrap();
    c.syncs(4);
    if let Some((_, rtl)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 4);
        assert_eq!(rtl.sent[1].address, mt9p006::I2C_ADDRESS << 1);
        assert_eq!(rtl.sent[1].bytes, [0x09, 0x01, 0x23]);
    }
    // Absolute pages 1..14 ahead, one write each, and a relative one, at fast SCL.
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    let now = c.seq.frame();
    for ahead in 1..=14u32 {
        let value = 0x100 + ahead as u16;
        c.write(FrameTarget::Absolute(now + ahead), 0x09, value)
            .unwrap();
    }
    c.write(FrameTarget::Relative(5), 0x2b, 0x0042).unwrap();
    c.syncs(16);
    if let Some((_, rtl)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 15);
    }
}

#[test]
fn relative_pages_the_current_page_and_the_page_just_passed() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.syncs(2);
    // Relative +0 (ASAP) .. +14; +15 is the page just passed, lost on both sides.
    for ahead in 0..=15u32 {
        c.raw_word(true, ahead, 0x0009_0000 | ahead);
    }
    c.sync();
    let page = c.seq.frame().slot(16) as u32;
    c.raw_word(false, page, 0x0009_1000);
    c.raw_word(false, (page + 15) % 16, 0x0009_1001);
    c.raw_word(false, (page + 14) % 16, 0x0009_1002);
    c.syncs(17);
    if let Some((_, rtl)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 15 + 3);
    }
}

#[test]
fn table_entries_of_other_lengths_and_speeds() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    // Entry 3: 1 byte at 5 MHz; entry 4: 6 bytes, the first from the table (RAH 0x30).
    c.seq
        .set_i2c_entry(3, i2c::TableEntry::for_speed(0x10, 1, 5_000_000))
        .unwrap();
    let long = i2c::TableEntry {
        rah: 0x30,
        ..i2c::TableEntry::for_speed(0x10, 6, FAST_SCL)
    };
    c.seq.set_i2c_entry(4, long).unwrap();
    c.sync();
    let now = c.seq.frame();
    c.transaction(FrameTarget::Absolute(now + 2), 3, &[0x5a])
        .unwrap();
    c.transaction(
        FrameTarget::Absolute(now + 3),
        4,
        &[0x30, 0xa1, 0xa2, 0xa3, 0xb1, 0xb2],
    )
    .unwrap();
    // A payload whose first byte is not the table's is refused before anything is written.
    assert!(matches!(
        c.transaction(FrameTarget::Absolute(now + 4), 4, &[0x31, 0, 0, 0, 0, 0]),
        Err(SeqError::TableByte { table: 0x30, .. })
    ));
    c.syncs(5);
    if let Some((_, rtl)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 2);
        assert_eq!(rtl.sent[1].bytes, [0x30, 0xa1, 0xa2, 0xa3, 0xb1, 0xb2]);
    }
}

#[test]
fn a_page_holds_63_words() {
    // Fast SCL (3.75 µs a write) so that 63 writes fit one 300 µs frame.
    let mut c = CoSim::new(300_000, FAST_SCL);
    c.sync();
    let now = c.seq.frame();
    for k in 0..SEQ_SLOTS as u16 {
        c.write(FrameTarget::Absolute(now + 2), 0x09, k).unwrap();
    }
    assert!(matches!(
        c.write(FrameTarget::Absolute(now + 2), 0x09, 63),
        Err(SeqError::PageFull { slots: 63, .. })
    ));
    // Raw writes past that: 64 words in a page leave none, 65 leave only the last.
    for (ahead, count) in [(4u32, 64u32), (6, 65)] {
        let page = (now + ahead).slot(16) as u32;
        for k in 0..count {
            c.raw_word(false, page, 0x0009_0000 | ahead << 8 | k);
        }
    }
    c.syncs(8);
    if let Some((_, rtl)) = cosimulate(c) {
        assert_eq!(rtl.sent.len(), 63 + 1);
        assert_eq!(rtl.sent[63].bytes, [0x09, 6, 64]);
    }
}

/// Frames of 10 µs at fast SCL (3.75 µs a write, 2,000 mclk cycles a frame): at most two
/// writes due in any frame, so no page outlasts its frame (x393 and camd's model part ways
/// there: see `a_page_longer_than_its_frame_is_cut_off_on_the_rtl`).
fn random_script(seed: u64, frames: u32) -> CoSim {
    let mut rng = XorShift(seed);
    let mut c = CoSim::new(10_000, FAST_SCL);
    let mut due = std::collections::HashMap::<u32, u32>::new();
    while c.frame() < frames {
        for _ in 0..rng.below(3) {
            let now = c.seq.frame();
            let (target, frame) = match rng.below(8) {
                0 => (FrameTarget::Asap, now),
                1..=2 => {
                    let ahead = 1 + rng.below(14);
                    (FrameTarget::Relative(ahead), now + ahead)
                }
                _ => {
                    let ahead = 1 + rng.below(14);
                    (FrameTarget::Absolute(now + ahead), now + ahead)
                }
            };
            let slot = due.entry(frame.get()).or_insert(0);
            if *slot >= 2 {
                continue;
            }
            *slot += 1;
            c.write(target, rng.below(0x100) as u8, rng.next() as u16)
                .unwrap();
        }
        c.sync();
    }
    c.syncs(16);
    c
}

/// With `random_scripts_agree_b`, 1,000 random frames.
#[test]
fn random_scripts_agree_a() {
    if let Some((trace, rtl)) = cosimulate(random_script(0x12c_0001, 500)) {
        assert!(trace.syncs >= 500);
        assert!(rtl.sent.len() > 300, "{} transactions", rtl.sent.len());
    }
}

#[test]
fn random_scripts_agree_b() {
    if let Some((trace, rtl)) = cosimulate(random_script(0x12c_0002, 500)) {
        assert!(trace.syncs >= 500);
        assert!(rtl.sent.len() > 300, "{} transactions", rtl.sent.len());
    }
}

#[test]
fn a_mutated_trace_fails_the_comparison() {
    // The register-address byte count of the table entry off by one: 4 bytes, not 3.
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    let now = c.seq.frame();
    c.write(FrameTarget::Absolute(now + 2), 0x09, 0x0123)
        .unwrap();
    c.syncs(4);
    let (trace, camd, _) = c.finish();
    let Some(good) = run_rtl(&trace) else {
        return;
    };
    compare(&good, &camd).expect("the unmutated trace agrees");
    let entry = i2c::TableEntry::for_speed(mt9p006::I2C_ADDRESS, 3, FAST_SCL).encode();
    let from = format!(" {entry:08x}\n");
    let to = format!(" {:08x}\n", entry + (1 << 16));
    let mutated = Trace {
        text: trace.text.replace(&from, &to),
        ..trace.clone()
    };
    assert_ne!(mutated.text, trace.text);
    let bad = run_rtl(&mutated).unwrap();
    let difference = compare(&bad, &camd).expect_err("a wrong byte count must not compare equal");
    assert!(difference.contains("transaction 0 differs"), "{difference}");
}

/// A departure: a page whose bus time outlasts its frame. camd's model waits with the frame
/// advance and sends every word late; x393's frame number does not wait, and a page still
/// being sent at the sync that starts the frame after next is cut off (docs/registers.md).
/// camd's driver keeps each page's bus time within a frame (`i2c_bus_ns`), so this is only
/// reached by a caller that ignores it.
#[test]
fn a_page_longer_than_its_frame_is_cut_off_on_the_rtl() {
    // 20 µs frames at fast SCL: 16 writes (60 µs) in one page.
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    let now = c.seq.frame();
    for k in 0..16u16 {
        c.write(FrameTarget::Absolute(now + 2), 0x09, 0x2000 + k)
            .unwrap();
    }
    c.syncs(10);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    let writes = |r: &Record| {
        r.sent
            .iter()
            .filter(|s| s.bytes.len() == 3 && s.bytes[1] == 0x20)
            .count()
    };
    assert_eq!(writes(&camd), 16, "camd's model sends the whole page, late");
    assert!(
        writes(&rtl) < 16,
        "the RTL cuts the page off: {:?}",
        rtl.sent
    );
    assert_ne!(rtl.frame_numbers, camd.frame_numbers);
}

/// A departure: stopped, camd's model drops the pages it passes; x393 keeps each page until two
/// frames after its frame and sends what survives after the run word, late. camd's driver never
/// stops the I²C sequencer (it resets it).
#[test]
fn a_stopped_sequencer_keeps_its_next_pages_on_the_rtl() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    let now = c.seq.frame();
    c.write(FrameTarget::Absolute(now + 1), 0x09, 0x00b1)
        .unwrap();
    c.write(FrameTarget::Absolute(now + 3), 0x09, 0x00b3)
        .unwrap();
    let ctrl = sensor::base(0) + sensor::I2C_CTRL;
    c.raw(ctrl, i2c::CTRL_STOP);
    c.syncs(2);
    c.raw(ctrl, i2c::CTRL_RUN);
    c.syncs(3);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    let data = |r: &Record| r.sent.iter().map(|s| s.bytes[2]).collect::<Vec<_>>();
    assert_eq!(
        data(&camd),
        [0xb3],
        "camd's model dropped the page it passed"
    );
    assert_eq!(
        data(&rtl),
        [0xb1, 0xb3],
        "the RTL sends the surviving page late"
    );
}

/// A departure: x393 can advance its pages at the end of a frame instead of its start (control
/// `[9:8]` = 3); camd's model has no end-of-frame signal and ignores the setting, so a page goes
/// out one frame later than on the RTL in that mode. camd's driver keeps the default.
#[test]
fn the_end_of_frame_mode_is_not_modelled() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    let ctrl = sensor::base(0) + sensor::I2C_CTRL;
    c.raw(ctrl, 3 << 8);
    let now = c.seq.frame();
    c.write(FrameTarget::Absolute(now + 2), 0x09, 0x00e0)
        .unwrap();
    c.syncs(4);
    let (trace, camd, _) = c.finish();
    let Some((vvp, dir)) = testbench() else {
        return;
    };
    let run_dir = tempfile::tempdir_in(dir.path()).unwrap();
    // The end of each frame: half a frame after its sync.
    let eof = format!("+eof_after={}", FAST_FRAME_NS / 5 / 2);
    let lines = rtl::run(vvp, &trace, run_dir.path(), &[eof]);
    let on_bus: Vec<&String> = lines.iter().filter(|l| l.starts_with("x ")).collect();
    assert_eq!(camd.sent.len(), 1);
    assert_eq!(camd.sent[0].frame, 3);
    assert_eq!(on_bus.len(), 1, "{on_bus:?}");
    assert!(on_bus[0].starts_with("x 2 "), "a frame earlier: {on_bus:?}");
}

/// A departure: register reads (a table entry with the read flag, the read FIFO) are not
/// modelled. camd's model skips such a word and counts it; x393 writes the register address,
/// then reads with a repeated START. camd's driver programs write entries only.
#[test]
fn read_entries_are_not_modelled() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    let ctrl = sensor::base(0) + sensor::I2C_CTRL;
    // Entry 5: read, 1-byte register address, 2 bytes, DLY 2.
    let read_entry = (i2c::MODE_TABLE_DATA << i2c::MODE_SHIFT) | 2 << 20 | 2 << 16 | 1 << 8;
    c.raw(ctrl, (i2c::MODE_TABLE_ADDR << i2c::MODE_SHIFT) | 5);
    c.raw(ctrl, read_entry);
    c.sync();
    // Index 5, slave address byte 0x90, register 0x09.
    c.raw_word(true, 1, 0x0590_0009);
    c.syncs(3);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    assert!(camd.sent.is_empty(), "{:?}", camd.sent);
    assert_eq!(rtl.sent.len(), 1, "{:?}", rtl.sent);
    assert_eq!(rtl.sent[0].address, 0x90);
}

/// A departure: camd's model skips a word whose table entry is empty (and counts it); x393
/// checks nothing and sends it through the zero entry: a general call (address 0x00) at the
/// slowest SCL, left without a STOP, so the next transaction follows as a repeated START. The
/// driver only writes words of entries it programmed.
#[test]
fn a_word_of_an_empty_table_entry_goes_out_as_a_general_call_on_the_rtl() {
    let mut c = CoSim::new(SENSOR_FRAME_NS, 400_000);
    c.sync();
    // Index 9 was never programmed; a sensor write follows in the same page.
    c.raw_word(true, 1, 0x0900_0000);
    c.raw_word(true, 1, 0x0009_0123);
    c.syncs(3);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    assert_eq!(camd.sent.len(), 1, "{:?}", camd.sent);
    assert_eq!(rtl.sent.len(), 1, "{:?}", rtl.sent);
    assert_eq!(rtl.sent[0].address, 0x00, "a general call: {:?}", rtl.sent);
}

/// A departure: more ASAP words than the current page holds, faster than the bus sends them.
/// camd's model sends the first 63 and refuses the rest (counted); x393 wraps the page's write
/// pointer past its reader, loses the words in between and then sends never-written (zero)
/// words. The driver schedules its writes on pages it accounts for.
#[test]
fn asap_words_past_a_full_page_are_lost_differently() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.sync();
    for k in 0..80u32 {
        c.raw_word(true, 0, 0x0009_0000 | k);
    }
    c.syncs(16);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    let last = |r: &Record| r.sent.iter().map(|s| s.bytes[2]).collect::<Vec<_>>();
    eprintln!("RTL: {:?}\ncamd: {:?}", last(&rtl), last(&camd));
    assert_ne!(last(&rtl), last(&camd));
    assert!(last(&camd).starts_with(&[0, 1, 2]), "{:?}", last(&camd));
}

/// Control bits camd's model ignores: soft SCL/SDA (x393 drives the lines by hand while
/// stopped: a START and a STOP with nothing between show on the bus) and the active-SDA options
/// (how SDA is driven, not what is sent: the transactions agree).
#[test]
fn soft_lines_and_active_sda_are_not_modelled() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    let ctrl = sensor::base(0) + sensor::I2C_CTRL;
    c.sync();
    c.raw(ctrl, i2c::CTRL_STOP);
    c.raw(ctrl, 1 << 6); // SDA low while SCL is high: a START
    c.raw(ctrl, 3 << 6); // SDA released: a STOP
    c.raw(ctrl, i2c::CTRL_RUN | 0x7); // run, with early release and active SDA
    let now = c.seq.frame();
    c.write(FrameTarget::Absolute(now + 2), 0x09, 0x0123)
        .unwrap();
    c.syncs(4);
    let (trace, camd, _) = c.finish();
    let Some(rtl) = run_rtl(&trace) else {
        return;
    };
    assert_eq!(camd.sent.len(), 1, "{:?}", camd.sent);
    assert_eq!(rtl.sent.len(), 2, "{:?}", rtl.sent);
    assert!(
        rtl.sent[0].bytes.is_empty(),
        "START and STOP alone: {:?}",
        rtl.sent
    );
    assert_eq!(
        rtl.sent[1], camd.sent[0],
        "the write agrees with active SDA on"
    );
}

/// A departure: of x393's status word camd's model fills the frame number (`[15:12]`), busy
/// (`[10]`) and reset (`[23]`) only; the sequence number, the SCL/SDA levels and the FIFO fill
/// read as 0. camd's driver reads only the frame number.
#[test]
fn the_status_words_other_fields_are_not_modelled() {
    let mut c = CoSim::new(FAST_FRAME_NS, FAST_SCL);
    c.syncs(2);
    let status = c.seq.i2c_status().unwrap().0;
    let (trace, _, _) = c.finish();
    let Some((vvp, dir)) = testbench() else {
        return;
    };
    let run_dir = tempfile::tempdir_in(dir.path()).unwrap();
    let lines = rtl::run(vvp, &trace, run_dir.path(), &[]);
    let words: Vec<u32> = lines
        .iter()
        .filter_map(|l| l.strip_prefix("# status "))
        .filter_map(|l| u32::from_str_radix(l.split_whitespace().nth(1)?, 16).ok())
        .collect();
    let last = *words.last().expect("the RTL reports its status");
    let modelled = 0xf << 12 | 1 << 10 | 1 << 23;
    assert_eq!(status & !modelled, 0, "camd: {status:#010x}");
    assert_eq!(last & 0xf000, status & 0xf000, "the frame numbers agree");
    assert_ne!(last & !modelled, 0, "x393's other fields: {last:#010x}");
}
