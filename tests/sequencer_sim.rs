//! The sequencer drivers against the simulated x393 on a stepped clock: paging, ASAP, the
//! just-missed rule, wrap-around, slot limits, I²C ordering and bus time, and the sensor's
//! latencies as its captured-settings record shows them.

use camd::hw::Hardware;
use camd::hw::mt9p006::{self, reg};
use camd::hw::regmap::{self, cmdseq, i2c};
use camd::sequencer::{FrameTarget, PortSequencers, Scheduled, SeqError};
use camd::sim::{ClockMode, RegWrite, SimConfig, Simulator, WriteVia};

/// A plain FPGA register (histogram window 0 of port 0) that sequencer commands can target.
const TARGET: u32 = regmap::sensor::HIST_LT0;
const SENSOR_ENTRY: u8 = 0;

fn stepped(period_ns: u64) -> (Simulator, Hardware) {
    let sim = Simulator::new(SimConfig {
        ports: 4,
        clock: ClockMode::Stepped,
        initial_period_ns: period_ns,
        circbuf_bytes: 1 << 16,
    })
    .unwrap();
    let hw = sim.hardware();
    (sim, hw)
}

fn port0(hw: &Hardware) -> PortSequencers {
    let mut seq = PortSequencers::new(hw.regs.clone(), 0);
    seq.init().unwrap();
    seq.set_i2c_entry(
        SENSOR_ENTRY,
        i2c::TableEntry::for_speed(mt9p006::I2C_ADDRESS, 3, 400_000),
    )
    .unwrap();
    seq
}

fn sequenced(sim: &Simulator) -> Vec<RegWrite> {
    sim.register_history()
        .into_iter()
        .filter(|w| w.via != WriteVia::Cpu)
        .collect()
}

fn step(sim: &Simulator, seq: &mut PortSequencers, n: u32) {
    for _ in 0..n {
        sim.step();
    }
    seq.read_frame().unwrap();
}

#[test]
fn absolute_and_relative_pages_execute_at_their_frame_sync() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    step(&sim, &mut seq, 3);
    let now = seq.frame();
    assert_eq!(now, 3);
    assert_eq!(
        seq.command(FrameTarget::Absolute(now + 4), TARGET, 0xaaaa)
            .unwrap(),
        Scheduled::OnFrame(now + 4)
    );
    assert_eq!(
        seq.command(FrameTarget::Relative(2), TARGET, 0xbbbb)
            .unwrap(),
        Scheduled::OnFrame(now + 2)
    );
    step(&sim, &mut seq, 1);
    assert!(sequenced(&sim).is_empty(), "nothing runs before its frame");
    step(&sim, &mut seq, 1);
    let history = sequenced(&sim);
    assert_eq!(history.len(), 1);
    assert_eq!(
        (history[0].target, history[0].data, history[0].via),
        (
            TARGET,
            0xbbbb,
            WriteVia::Page {
                port: 0,
                frame: now + 2
            }
        )
    );
    step(&sim, &mut seq, 2);
    let history = sequenced(&sim);
    assert_eq!(history.len(), 2);
    assert_eq!(
        history[1].via,
        WriteVia::Page {
            port: 0,
            frame: now + 4
        }
    );
    assert_eq!(hw.regs.read_word(TARGET).unwrap(), 0xaaaa);
}

#[test]
fn asap_executes_at_once_without_a_frame_sync() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    assert_eq!(
        seq.command(FrameTarget::Asap, TARGET, 7).unwrap(),
        Scheduled::Asap
    );
    let history = sequenced(&sim);
    assert_eq!(history.len(), 1);
    assert_eq!(history[0].via, WriteVia::Asap { port: 0 });
    assert_eq!(hw.regs.read_word(TARGET).unwrap(), 7);
}

#[test]
fn just_missed_page_is_redirected_to_asap() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    step(&sim, &mut seq, 5);
    let current = seq.frame();
    // The driver refuses a frame that has started...
    assert_eq!(
        seq.command(FrameTarget::Absolute(current), TARGET, 1),
        Err(SeqError::TooLate {
            frame: current,
            current
        })
    );
    // ...and the hardware, written directly, executes such a command at once.
    let location = cmdseq::base(0) + cmdseq::ABS + current.slot(16) as u32;
    hw.regs.write_word(location, TARGET).unwrap();
    hw.regs.write_word(location, 0x55).unwrap();
    let history = sequenced(&sim);
    assert_eq!(history.len(), 1);
    assert_eq!(history[0].via, WriteVia::Asap { port: 0 });
    // The page one behind (the page just passed) is redirected to ASAP too (x393 RTL).
    let behind = cmdseq::base(0) + cmdseq::ABS + (current + 15).slot(16) as u32;
    hw.regs.write_word(behind, TARGET).unwrap();
    hw.regs.write_word(behind, 0x66).unwrap();
    let history = sequenced(&sim);
    assert_eq!(history.len(), 2);
    assert_eq!(
        (history[1].data, history[1].via),
        (0x66, WriteVia::Asap { port: 0 })
    );
    step(&sim, &mut seq, 16);
    assert_eq!(sequenced(&sim).len(), 2, "and not again 15 frames on");
}

#[test]
fn a_sync_between_reading_the_frame_and_writing_is_reported_late() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    step(&sim, &mut seq, 2);
    let believed = seq.frame();
    sim.step(); // the driver has not seen this sync yet
    assert_eq!(
        seq.command(FrameTarget::Absolute(believed + 1), TARGET, 9)
            .unwrap(),
        Scheduled::Late {
            frame: believed + 1
        }
    );
    assert_eq!(seq.stats().late, 1);
    let history = sequenced(&sim);
    assert_eq!(
        history[0].via,
        WriteVia::Asap { port: 0 },
        "executed, not lost"
    );
}

#[test]
fn pages_wrap_modulo_16_over_many_frames() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    step(&sim, &mut seq, 13);
    // Schedule every frame from now+1 to now+14 and keep doing so for 40 frames, each
    // command tagged with its frame: pages are reused across wraps of the 4-bit counter.
    let mut expected = Vec::new();
    let mut scheduled_up_to = seq.frame();
    for _ in 0..40 {
        while scheduled_up_to < seq.frame() + 14 {
            scheduled_up_to += 1;
            seq.command(
                FrameTarget::Absolute(scheduled_up_to),
                TARGET,
                scheduled_up_to.get(),
            )
            .unwrap();
            expected.push(scheduled_up_to);
        }
        step(&sim, &mut seq, 1);
    }
    let executed: Vec<(u32, WriteVia)> = sequenced(&sim).iter().map(|w| (w.data, w.via)).collect();
    let last = seq.frame();
    let want: Vec<(u32, WriteVia)> = expected
        .iter()
        .filter(|&&f| f <= last)
        .map(|&f| (f.get(), WriteVia::Page { port: 0, frame: f }))
        .collect();
    assert_eq!(executed, want);
    assert!(
        last.get() >= 50,
        "crossed several wraps of the 4-bit counter"
    );
}

#[test]
fn sixty_three_commands_per_page_and_a_64th_wraps_it() {
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    let frame = seq.frame() + 3;
    for i in 0..63 {
        seq.command(FrameTarget::Absolute(frame), TARGET, i)
            .unwrap();
    }
    assert_eq!(seq.free_command_slots(frame), 0);
    assert_eq!(
        seq.command(FrameTarget::Absolute(frame), TARGET, 63),
        Err(SeqError::PageFull { frame, slots: 63 })
    );
    step(&sim, &mut seq, 3);
    let data: Vec<u32> = sequenced(&sim).iter().map(|w| w.data).collect();
    assert_eq!(data, (0..63).collect::<Vec<_>>());
    // Bypassing the driver: a 64th command wraps the page's 6-bit write pointer, so the page
    // looks empty and nothing of it is sent (x393 RTL); the simulator flags it.
    let frame = seq.frame() + 3;
    let location = cmdseq::base(0) + cmdseq::ABS + frame.slot(16) as u32;
    for i in 0..64 {
        hw.regs.write_word(location, TARGET).unwrap();
        hw.regs.write_word(location, i).unwrap();
    }
    let (errors, _, _) = seq.hardware_errors().unwrap();
    assert_eq!(errors.rejected(), 1);
    assert_eq!(errors.pages(), 1 << frame.slot(16));
    step(&sim, &mut seq, 3);
    assert!(sequenced(&sim).iter().all(|w| w.data < 63));
    // The next frame mapping to the same page has all 63 slots again.
    assert_eq!(seq.free_command_slots(frame + 16), 63);
}

#[test]
fn out_of_range_targets_are_typed_errors() {
    let (_sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    let now = seq.frame();
    assert!(matches!(
        seq.command(FrameTarget::Absolute(now + 15), TARGET, 0),
        Err(SeqError::TooFar { max_ahead: 14, .. })
    ));
    assert_eq!(
        seq.command(FrameTarget::Relative(15), TARGET, 0),
        Err(SeqError::RelativeOutOfRange(15))
    );
    assert_eq!(
        seq.command(FrameTarget::Relative(0), TARGET, 0),
        Err(SeqError::RelativeOutOfRange(0))
    );
    assert_eq!(
        seq.command(FrameTarget::Asap, 1 << 14, 0),
        Err(SeqError::RegisterOutOfRange(1 << 14))
    );
    assert_eq!(
        seq.i2c(FrameTarget::Asap, 9, &[1, 2, 3]),
        Err(SeqError::NoTableEntry(9))
    );
    assert!(matches!(
        seq.i2c(FrameTarget::Asap, SENSOR_ENTRY, &[1, 2]),
        Err(SeqError::PayloadLength { expected: 3, .. })
    ));
}

fn sensor_write(seq: &mut PortSequencers, target: FrameTarget, register: u8, value: u16) {
    seq.i2c(target, SENSOR_ENTRY, &i2c::reg8_data16(register, value))
        .unwrap();
}

#[test]
fn i2c_transactions_arrive_in_order_during_their_frame() {
    let (sim, hw) = stepped(10_000_000);
    let mut seq = port0(&hw);
    let frame = seq.frame() + 2;
    for value in [100u16, 200, 300] {
        sensor_write(
            &mut seq,
            FrameTarget::Absolute(frame),
            reg::SHUTTER_WIDTH_LOWER,
            value,
        );
    }
    sensor_write(&mut seq, FrameTarget::Absolute(frame), reg::RED_GAIN, 20);
    step(&sim, &mut seq, 1);
    assert_eq!(
        sim.sensor_register(0, reg::RED_GAIN),
        8,
        "not sent before its frame"
    );
    step(&sim, &mut seq, 1);
    // Four transactions of 93.75 µs at 400 kHz: 0.38 ms after the sync all have arrived.
    sim.advance_ns(400_000);
    assert_eq!(
        sim.sensor_register(0, reg::SHUTTER_WIDTH_LOWER),
        300,
        "last write wins"
    );
    assert_eq!(sim.sensor_register(0, reg::RED_GAIN), 20);
}

#[test]
fn i2c_page_longer_than_a_frame_delays_the_next_page() {
    // 1 ms frames; 30 writes of ~94 µs each need 2.8 ms of bus time.
    let (sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    let frame = seq.frame() + 2;
    for i in 0..30u16 {
        sensor_write(
            &mut seq,
            FrameTarget::Absolute(frame),
            reg::BLUE_GAIN,
            9 + i % 2,
        );
    }
    assert!(seq.i2c_bus_ns(frame) > 2_000_000);
    // The next frame's page changes the red gain: meant for frame + 1 + latency 1.
    sensor_write(
        &mut seq,
        FrameTarget::Absolute(frame + 1),
        reg::RED_GAIN,
        30,
    );
    step(&sim, &mut seq, 3); // syncs of frame - 1, frame (the long page starts), frame + 1
    // camd's model waits with the frame advance (x393 does not: docs/registers.md).
    let lagging = seq.i2c_frame().unwrap();
    assert_eq!(lagging, frame, "frame advance waits for the long page");
    assert_eq!(
        sim.i2c_frame(0),
        frame,
        "I2C sequencer still on the long page"
    );
    let (_, _, late) = seq.hardware_errors().unwrap();
    assert_eq!(late, 1, "the advance to frame + 1 had to wait");
    step(&sim, &mut seq, 3);
    // Without the overrun the red gain would show on frame + 2; the record shows how late.
    let on_time = sim.captured(0, frame + 2).unwrap();
    assert_eq!(on_time.gain_codes[0], 8, "red gain could not land on time");
    let landed = (2..=5)
        .map(|ahead| frame + ahead)
        .find(|&f| sim.captured(0, f).unwrap().gain_codes[0] == 30)
        .expect("the delayed page is still delivered");
    assert!(landed >= frame + 3);
    assert_eq!(
        seq.i2c_frame().unwrap(),
        seq.frame(),
        "caught up afterwards"
    );
}

#[test]
fn sensor_latencies_show_in_the_captured_settings() {
    let (sim, hw) = stepped(10_000_000);
    let mut seq = port0(&hw);
    step(&sim, &mut seq, 2);
    let target = seq.frame() + 4;
    // Exposure needs two frames in ERS continuous mode, gains one: program them accordingly.
    sensor_write(
        &mut seq,
        FrameTarget::Absolute(target - 2),
        reg::SHUTTER_WIDTH_LOWER,
        321,
    );
    sensor_write(
        &mut seq,
        FrameTarget::Absolute(target - 1),
        reg::GREEN1_GAIN,
        24,
    );
    step(&sim, &mut seq, 5);
    let before = sim.captured(0, target - 1).unwrap();
    let at = sim.captured(0, target).unwrap();
    assert_ne!(before.shutter_rows, 321);
    assert_ne!(before.gain_codes[1], 24);
    assert_eq!(at.shutter_rows, 321);
    assert_eq!(at.gain_codes[1], 24);
    assert!((at.exposure_us - 321.0 * at.row_time_ns as f64 / 1000.0).abs() < 1e-6);

    // Snapshot mode: exposure latency drops to one frame.
    let mode = 0x4006 | mt9p006::READ_MODE_1_SNAPSHOT;
    let switch = seq.frame() + 2;
    sensor_write(
        &mut seq,
        FrameTarget::Absolute(switch - 1),
        reg::READ_MODE_1,
        mode,
    );
    sensor_write(
        &mut seq,
        FrameTarget::Absolute(switch + 1),
        reg::SHUTTER_WIDTH_LOWER,
        99,
    );
    step(&sim, &mut seq, 4);
    assert_eq!(
        sim.captured(0, switch).unwrap().trigger,
        mt9p006::TriggerMode::Snapshot
    );
    assert_ne!(sim.captured(0, switch + 1).unwrap().shutter_rows, 99);
    assert_eq!(sim.captured(0, switch + 2).unwrap().shutter_rows, 99);
}

#[test]
fn hardware_error_registers_clear() {
    let (_sim, hw) = stepped(1_000_000);
    let mut seq = port0(&hw);
    // Overflow an I2C page (63 words; the 64th empties it, as on x393) through raw writes,
    // then clear.
    let page = (seq.frame() + 3).slot(16) as u32;
    let location = regmap::sensor::base(0) + regmap::sensor::I2C_ABS + page;
    for _ in 0..65 {
        hw.regs.write_word(location, 0).unwrap();
    }
    let (_, i2c_errors, _) = seq.hardware_errors().unwrap();
    assert_eq!((i2c_errors.rejected(), i2c_errors.pages()), (1, 1 << page));
    seq.clear_errors().unwrap();
    let (cmd, i2c_errors, late) = seq.hardware_errors().unwrap();
    assert_eq!((cmd.0, i2c_errors.0, late), (0, 0, 0));
}
