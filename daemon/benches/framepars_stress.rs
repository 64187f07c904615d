//! Stress benchmark: the free-running simulator at 5,000 frames per second with a
//! parameter change on every frame for 60,000 frames, through the real frame thread. Counts
//! changes that landed on a wrong frame (from the simulated sensor's captured settings and the
//! FPGA's register history) and late sequencer commands; missed frame syncs (a loaded machine
//! causes them) are caught up and counted, not fatal. Prints the frame thread's maximum and
//! 99th-percentile processing time per frame sync.
//!
//! Run: `cargo bench -p camd --bench framepars_stress` (`-- --frames N --fps F` to vary).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use camd::camera::{CameraSetup, FrameThread, NoHooks};
use camd::frameno::FrameNo;
use camd::framepars::params::{GAIN_ONE, p};
use camd::framepars::{ParamWrite, TargetFrame};
use camd::hw::mt9p006;
use camd::hw::regmap::{cmdseq, cmprs};
use camd::sim::{ClockMode, I2cDelivery, RegWrite, SimConfig, Simulator, WriteVia};

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// What the simulator recorded: the sensor's captured gains, I²C deliveries, register writes.
#[derive(Default)]
struct Records {
    captured: BTreeMap<u32, [u16; 4]>,
    i2c_log: Vec<I2cDelivery>,
    history: Vec<RegWrite>,
}

impl Records {
    fn collect(&mut self, sim: &Simulator) {
        self.captured.extend(
            sim.drain_captured(0)
                .into_iter()
                .map(|c| (c.frame.get(), c.gain_codes)),
        );
        self.i2c_log.extend(sim.drain_i2c_log());
        self.history.extend(sim.drain_register_history());
    }
}

fn main() {
    // Refused sequencer writes are logged as warnings: show them.
    tracing_subscriber::fmt()
        .with_max_level(tracing::Level::WARN)
        .with_writer(std::io::stderr)
        .init();
    let quick = std::env::var_os("CAMD_BENCH_QUICK").is_some();
    let frames = arg("--frames", if quick { 5_000.0 } else { 60_000.0 }) as u32;
    let fps = arg("--fps", 5_000.0);
    // One change per frame: a gain (one I²C write, 94 µs of the 200 µs frame) and the JPEG
    // quality (a command-sequencer write), so each page carries one of each. Submitted 4 frames
    // (0.8 ms) ahead: a stall of the script longer than that between its check and its writes
    // makes them late (counted, and shown apart below).
    let lead = arg("--lead", 4.0) as u32;
    let sim = Simulator::new(SimConfig {
        ports: 1,
        clock: ClockMode::FreeRunning,
        initial_period_ns: (1e9 / fps) as u64,
        circbuf_bytes: 1 << 20,
    })
    .expect("simulator");
    let hw = sim.hardware();
    let setup = CameraSetup {
        ports: 1,
        fps,
        initial: vec![
            (p::COMPRESSOR_RUN, 0),
            (p::WOI_WIDTH, 256),
            (p::WOI_HEIGHT, 192),
            (p::EXPOS, 100),
            (p::GAINR, GAIN_ONE),
        ],
    };
    let (frame_thread, camera) =
        FrameThread::start_with(hw.clone(), &setup, Box::new(NoHooks)).expect("frame thread");
    let port = camera.port(0).expect("port 0");
    let gains = [1.0, 2.0, 3.0, 1.5, 0.5];
    let mut expected_gain: BTreeMap<u32, u16> = BTreeMap::new();
    let mut expected_quality: BTreeMap<u32, u32> = BTreeMap::new();
    let mut how = BTreeMap::new();
    // Let the start-up programming (a burst of I²C writes: 2 ms of bus time, 10 frames at
    // 5,000 fps) go out before the script starts.
    let settle = port.clock.now().frame + 100;
    port.clock
        .wait_blocking(settle, Duration::from_secs(10))
        .expect("frames advance");
    let first = port.clock.now().frame + lead + 1;
    let started = Instant::now();
    let deadline = started + Duration::from_secs(120 + frames as u64 / 1000);
    let mut submitted = 0u32;
    let mut refused = 0u32;
    let mut next = first;
    let mut records = Records::default();
    while submitted < frames && Instant::now() < deadline {
        // Wait for the frame clock: one transaction per frame, `lead` frames ahead.
        let tick = port
            .clock
            .wait_blocking(next - lead, Duration::from_secs(5))
            .expect("frames advance");
        let target = tick.frame + lead;
        if target.is_before(next) {
            continue;
        }
        let gain = gains[(target.get() % gains.len() as u32) as usize];
        let quality = 50 + target.get() % 50;
        let writes = [
            ParamWrite::new(p::GAINR, (gain * GAIN_ONE as f64) as u32),
            ParamWrite::new(p::QUALITY, quality),
        ];
        let result = camera
            .set_blocking(0, TargetFrame::Absolute(target), &writes)
            .expect("the frame thread answers");
        // Where the port was when the answer came: a target already started means the
        // transaction was applied too late for it.
        let answered_at = port.clock.now().frame;
        how.insert(
            target.get(),
            (
                result
                    .clone()
                    .map(|a| matches!(a, camd::framepars::Applied::Queued { .. })),
                answered_at,
            ),
        );
        match result {
            Ok(_) => {
                expected_gain.insert(target.get(), mt9p006::gain_to_code(gain));
                expected_quality.insert(target.get(), quality);
                submitted += 1;
            }
            // The script itself may fall behind on a loaded machine: that is its problem,
            // not a wrong frame; count it.
            Err(_) => refused += 1,
        }
        next = target + 1;
        // The simulator's records are bounded (65,536 frames of sensor settings): collect
        // them as the run goes so that every frame is checked.
        if target.get() % 8192 == 0 {
            records.collect(&sim);
        }
    }
    let elapsed = started.elapsed();
    // Let the last changes land.
    let last_target = next - 1;
    port.clock
        .wait_blocking(last_target + 3, Duration::from_secs(10));
    let report = camera.status().report();
    let inspection = camera
        .inspect_blocking(0)
        .expect("the frame thread answers")
        .expect("port 0");
    let (stats, seq_late) = (inspection.stats, inspection.sequencers.late);
    let (cmd_errors, i2c_errors, i2c_late) = inspection.hardware_errors.expect("errors");
    let (cmd_errors, i2c_errors) = (
        camd::hw::regmap::SeqErrors(cmd_errors),
        camd::hw::regmap::SeqErrors(i2c_errors),
    );
    frame_thread.stop().expect("frame thread");

    // Wrong frames: the sensor's record and the FPGA's register history against the script.
    records.collect(&sim);
    let Records {
        i2c_log,
        captured,
        history,
    } = records;
    let format_register = cmprs::base(0) + cmprs::FORMAT;
    let mut quality_at: BTreeMap<u32, u32> = BTreeMap::new();
    let format_writes: Vec<_> = history
        .iter()
        .filter(|w| w.target == format_register)
        .cloned()
        .collect();
    for write in &history {
        if let (WriteVia::Page { frame, .. }, true) = (write.via, write.target == format_register) {
            quality_at.insert(
                frame.get(),
                cmprs::Format::decode(write.data).map_or(0, |f| f.quality as u32),
            );
        }
    }
    if std::env::var_os("CAMD_STRESS_DEBUG").is_some() {
        let first_wrong = expected_gain
            .iter()
            .find(|(f, c)| captured.get(f).is_some_and(|g| g[0] != **c))
            .map(|(f, _)| *f);
        if let Some(fw) = first_wrong {
            let delivered: BTreeMap<u32, u8> = i2c_log
                .iter()
                .filter(|d| d.payload.first() == Some(&0x2d))
                .map(|d| (d.port_frame.get(), d.payload[2]))
                .collect();
            for f in fw.saturating_sub(40)..fw + 60 {
                eprintln!(
                    "DBG {f}: captured {:?} want {:?} delivered-at {:?} how {:?}",
                    captured.get(&f).map(|c| c[0]),
                    expected_gain.get(&f),
                    delivered.get(&f),
                    how.get(&f)
                );
            }
        }
    }
    let mut wrong_gain = 0;
    let mut wrong_quality = 0;
    // Wrong frames whose transaction ended with the hardware already at (or past) the target:
    // the script was stalled between its check and its writes, and the writes went late.
    let written_late = |frame: u32| {
        how.get(&frame)
            .is_some_and(|(_, answered_at)| answered_at.reached(FrameNo(frame)))
    };
    let mut wrong_frames = std::collections::BTreeSet::new();
    let mut checked = 0;
    for (&frame, &code) in &expected_gain {
        if let Some(codes) = captured.get(&frame) {
            checked += 1;
            if codes[0] != code {
                if wrong_gain < 5 {
                    let around: Vec<(u32, u16, Option<u16>)> = (frame - 2..=frame + 2)
                        .map(|f| {
                            (
                                f,
                                captured.get(&f).map_or(0, |c| c[0]),
                                expected_gain.get(&f).copied(),
                            )
                        })
                        .collect();
                    eprintln!(
                        "  wrong gain at frame {frame}: (frame, got, want) {around:?}; applied (queued?, port frame when answered) {:?}",
                        how.get(&frame)
                    );
                    for d in i2c_log
                        .iter()
                        .filter(|d| (frame - 20..=frame + 20).contains(&d.port_frame.get()))
                    {
                        eprintln!(
                            "     i2c t={} port frame {} i2c frame {} payload {:02x?}",
                            d.time_ns / 1000,
                            d.port_frame,
                            d.i2c_frame,
                            d.payload
                        );
                    }
                }
                wrong_gain += 1;
                wrong_frames.insert(frame);
            }
        }
        if quality_at.get(&frame) != expected_quality.get(&frame) {
            if wrong_quality < 5 {
                let around: Vec<(u32, Option<u32>, Option<u32>)> = (frame - 2..=frame + 2)
                    .map(|f| {
                        (
                            f,
                            quality_at.get(&f).copied(),
                            expected_quality.get(&f).copied(),
                        )
                    })
                    .collect();
                eprintln!(
                    "  wrong quality at frame {frame}: (frame, got, want) {around:?}; applied (queued?, port frame when answered) {:?}",
                    how.get(&frame)
                );
                let want = expected_quality.get(&frame).copied();
                let near = |via: &WriteVia| match via {
                    WriteVia::Page { frame: f, .. } => (*f - FrameNo(frame)).abs() <= 40,
                    _ => true,
                };
                // The bus writes that built commands with that quality, with their neighbours.
                let seq_block = cmdseq::base(0)..cmdseq::base(0) + 0x20;
                for (i, _) in history.iter().enumerate().filter(|(i, w)| {
                    w.via == WriteVia::Cpu
                        && seq_block.contains(&w.target)
                        && *i > 0
                        && history[i - 1].data == format_register
                        && cmprs::Format::decode(w.data).map(|f| f.quality as u32) == want
                }) {
                    for w in &history[i.saturating_sub(3)..(i + 3).min(history.len())] {
                        eprintln!("     bus {w:?}");
                    }
                }
                for w in format_writes.iter().filter(|w| {
                    cmprs::Format::decode(w.data).map(|f| f.quality as u32) == want && near(&w.via)
                }) {
                    eprintln!("     FORMAT write with that quality: {:?}", w.via);
                }
            }
            wrong_quality += 1;
            wrong_frames.insert(frame);
        }
    }
    println!(
        "framepars stress: {fps} fps, {submitted} changes submitted ({refused} refused as too late for the script) over {:.1} s",
        elapsed.as_secs_f64()
    );
    println!(
        "  frames checked: {checked}; wrong-frame gains: {wrong_gain}; wrong-frame quality writes: {wrong_quality}"
    );
    let explained = wrong_frames.iter().filter(|&&f| written_late(f)).count();
    println!(
        "  wrong frames: {}, of which written after the target frame had started: {explained}",
        wrong_frames.len()
    );
    println!(
        "  late sequencer commands: {} (framepars {} / driver {seq_late}); missed frame syncs caught up: {} (interrupts missed: {})",
        stats.late.max(seq_late),
        stats.late,
        stats.missed_syncs,
        report.missed_irqs
    );
    println!(
        "  sequencer writes refused by the driver: {}",
        stats.sequencer_errors
    );
    println!(
        "  FPGA: command page overflows {}, I2C page overflows {}, I2C frame advances that waited for the bus {i2c_late}",
        cmd_errors.rejected(),
        i2c_errors.rejected()
    );
    println!(
        "  frame thread per sync: max {:.1} µs, p99 {:.1} µs",
        report.frame_work_max_us, report.frame_work_p99_us
    );
    if wrong_gain + wrong_quality > 0 || stats.late.max(seq_late) > 0 || stats.sequencer_errors > 0
    {
        println!("  RESULT: FAIL");
        std::process::exit(1);
    }
    println!("  RESULT: ok");
}
