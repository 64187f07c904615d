//! End to end on the stepped simulator: random parameter changes with random leads, through
//! framepars, the sequencer drivers and the simulated FPGA's sequencers, to the simulated
//! sensor — whose captured-settings record must show every value on exactly its target frame.
//! Also: rejected transactions leave every page unchanged.

use std::collections::BTreeMap;

use camd::frameno::FrameNo;
use camd::framepars::params::{self, GAIN_ONE, ParamId, TRIG_GRR, TRIG_SNAPSHOT, p};
use camd::framepars::sensor::{Mt9p006, Sensor};
use camd::framepars::{ParamWrite, PortParams, TargetFrame, TxnError};
use camd::hw::mt9p006::{self, TriggerMode};
use camd::hw::regmap::ext;
use camd::sequencer::PortSequencers;
use camd::sim::{CapturedSettings, ClockMode, SimConfig, Simulator};

/// A small deterministic generator (the test must be reproducible).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// The port's parameters, owned by the test as the frame thread owns them in the daemon.
struct Port(std::sync::Mutex<PortParams<PortSequencers>>);

impl Port {
    fn lock(&self) -> std::sync::MutexGuard<'_, PortParams<PortSequencers>> {
        self.0.lock().unwrap()
    }
}

struct Bench {
    sim: Simulator,
    port: Port,
}

fn bench(initial: &[(ParamId, u32)]) -> Bench {
    let sim = Simulator::new(SimConfig {
        ports: 1,
        clock: ClockMode::Stepped,
        initial_period_ns: 10_000_000,
        circbuf_bytes: 1 << 16,
    })
    .unwrap();
    let hw = sim.hardware();
    let mut seq = PortSequencers::new(hw.regs.clone(), 0);
    let frame = seq.init().unwrap();
    seq.set_i2c_entry(0, Mt9p006.i2c_entry()).unwrap();
    let mut params = PortParams::new(seq, frame);
    params.program_all();
    let writes: Vec<ParamWrite> = initial
        .iter()
        .map(|&(id, v)| ParamWrite::new(id, v))
        .collect();
    // Start-up settings go in like any transaction, as early as they can.
    params.apply(TargetFrame::Relative(3), &writes).unwrap();
    Bench {
        sim,
        port: Port(std::sync::Mutex::new(params)),
    }
}

impl Bench {
    /// Applies one transaction for an absolute frame; it must be accepted.
    fn apply_at(&self, frame: FrameNo, writes: &[ParamWrite]) {
        self.port
            .lock()
            .apply(TargetFrame::Absolute(frame), writes)
            .expect("transaction accepted");
    }

    /// One frame, as the frame thread does it: the sync, then the frame-sync work.
    fn step(&self) -> FrameNo {
        self.sim.step();
        let mut params = self.port.lock();
        let (frame, timestamp) = {
            let regs = self.sim.hardware().regs;
            let frame = params.sequencers().read_frame().unwrap();
            let sec = regs.read_word(ext::port_base(0) + ext::SYNC_SEC).unwrap() as u64;
            let usec = regs.read_word(ext::port_base(0) + ext::SYNC_USEC).unwrap() as u64;
            (frame, sec * 1_000_000 + usec)
        };
        params.on_frame_sync(frame, timestamp).frame
    }
}

/// What the test expects at each frame: per parameter, writes by frame (last one wins).
#[derive(Default)]
struct Expected {
    writes: BTreeMap<(u16, u32), u32>,
    defaults: BTreeMap<u16, u32>,
}

impl Expected {
    fn new(initial: &[(ParamId, u32)]) -> Self {
        let mut defaults: BTreeMap<u16, u32> = params::ParamTable::get()
            .defs()
            .iter()
            .map(|d| (d.id.0, d.default))
            .collect();
        for &(id, v) in initial {
            defaults.insert(id.0, v);
        }
        Expected {
            writes: BTreeMap::new(),
            defaults,
        }
    }
    fn set(&mut self, id: ParamId, frame: FrameNo, value: u32) {
        self.writes.insert((id.0, frame.get()), value);
    }
    fn at(&self, id: ParamId, frame: FrameNo) -> u32 {
        self.writes
            .range((id.0, 0)..=(id.0, frame.get()))
            .next_back()
            .map(|(_, &v)| v)
            .unwrap_or(self.defaults[&id.0])
    }
}

/// Windows that need no rounding: (left, top, width, height, decimation).
const WINDOWS: [(u32, u32, u32, u32, u32); 5] = [
    (0, 0, 1024, 768, 4),
    (256, 128, 512, 384, 2),
    (640, 480, 256, 192, 1),
    (32, 64, 1536, 1024, 4),
    (1000, 600, 384, 256, 2),
];
/// The image path is not under test here: the compressor stays off.
const INITIAL: [(ParamId, u32); 6] = [
    (p::COMPRESSOR_RUN, 0),
    (p::WOI_LEFT, 0),
    (p::WOI_TOP, 0),
    (p::WOI_WIDTH, 1024),
    (p::WOI_HEIGHT, 768),
    (p::DCM_HOR, 4),
];

fn check_frame(
    captured: &CapturedSettings,
    expected: &Expected,
    check_exposure: bool,
) -> Result<(), String> {
    let frame = captured.frame;
    let at = |id| expected.at(id, frame);
    let window = (
        captured.window.left - 16,
        captured.window.top - 54,
        captured.window.width,
        captured.window.height,
    );
    let want_window = (
        at(p::WOI_LEFT),
        at(p::WOI_TOP),
        at(p::WOI_WIDTH),
        at(p::WOI_HEIGHT),
    );
    if window != want_window
        || captured.col_skip + 1 != at(p::DCM_HOR)
        || captured.row_skip + 1 != at(p::DCM_VERT)
    {
        return Err(format!(
            "frame {frame}: window {window:?}/skip {} want {want_window:?}/dcm {}",
            captured.col_skip,
            at(p::DCM_HOR)
        ));
    }
    let gains = [p::GAINR, p::GAING, p::GAINB, p::GAINGB]
        .map(|id| mt9p006::gain_to_code(at(id) as f64 / GAIN_ONE as f64));
    if captured.gain_codes != gains {
        return Err(format!(
            "frame {frame}: gain codes {:?} want {gains:?}",
            captured.gain_codes
        ));
    }
    let mode = params::trigger_mode(at(p::TRIG));
    if captured.trigger != mode {
        return Err(format!(
            "frame {frame}: trigger {:?} want {mode:?}",
            captured.trigger
        ));
    }
    if check_exposure {
        let want = at(p::EXPOS) as f64;
        let tolerance = captured.row_time_ns as f64 / 2000.0 + 0.01;
        if (captured.exposure_us - want).abs() > tolerance {
            return Err(format!(
                "frame {frame}: exposure {:.1} µs want {want} (±{tolerance:.1})",
                captured.exposure_us
            ));
        }
    }
    Ok(())
}

/// Random changes on `frames` frames; `modes` are the trigger modes the script may switch
/// between. Returns (frames checked, exposure checks skipped as physically shared).
fn random_run(seed: u64, frames: u32, modes: &[u32]) -> (u32, u32) {
    let mut rng = Rng(seed);
    let mut initial = INITIAL.to_vec();
    initial.push((p::TRIG, modes[0]));
    let bench = bench(&initial);
    let mut expected = Expected::new(&initial);
    let first = bench.port.lock().this_frame() + 4;
    let mut last = first;
    for _ in 0..frames {
        let this = bench.port.lock().this_frame();
        if rng.below(2) == 0 {
            // Leads from the earliest possible (latency + 1) to beyond the ring (pending queue).
            let lead = 3 + rng.below(26) as u32;
            let frame = this + lead;
            let mut writes = Vec::new();
            match rng.below(5) {
                0 => writes.push(ParamWrite::new(p::EXPOS, 1000 + 500 * rng.below(60) as u32)),
                1 => {
                    let gain = [0.5, 1.0, 1.5, 2.0, 3.0, 6.0][rng.below(6) as usize];
                    let id = [p::GAINR, p::GAING, p::GAINB, p::GAINGB][rng.below(4) as usize];
                    writes.push(ParamWrite::new(id, (gain * GAIN_ONE as f64) as u32));
                }
                2 => {
                    let (l, t, w, h, d) = WINDOWS[rng.below(WINDOWS.len() as u64) as usize];
                    for (id, v) in [
                        (p::WOI_LEFT, l),
                        (p::WOI_TOP, t),
                        (p::WOI_WIDTH, w),
                        (p::WOI_HEIGHT, h),
                        (p::DCM_HOR, d),
                        (p::DCM_VERT, d),
                    ] {
                        writes.push(ParamWrite::new(id, v));
                    }
                }
                3 if modes.len() > 1 => writes.push(ParamWrite::new(
                    p::TRIG,
                    modes[rng.below(modes.len() as u64) as usize],
                )),
                _ => {
                    writes.push(ParamWrite::new(p::EXPOS, 1000 + 500 * rng.below(60) as u32));
                    writes.push(ParamWrite::new(
                        p::GAINR,
                        GAIN_ONE * (1 + rng.below(3) as u32),
                    ));
                }
            }
            match bench
                .port
                .lock()
                .apply(TargetFrame::Absolute(frame), &writes)
            {
                Ok(applied) => assert_eq!(applied.frame(), frame),
                Err(e) => panic!("lead {lead} refused: {e}"),
            }
            for w in &writes {
                expected.set(w.id, frame, w.value);
            }
        }
        last = bench.step();
    }
    let stats = bench.port.lock().stats();
    assert_eq!(
        stats.late, 0,
        "no sequencer write may be late on a stepped clock"
    );
    assert_eq!(stats.sequencer_errors, 0);
    let mut checked = 0;
    let mut shared = 0;
    for frame in (first.get()..=last.get()).map(FrameNo) {
        let captured = bench.sim.captured(0, frame).expect("captured settings");
        // A snapshot frame followed by a continuous one share one latched shutter width.
        let this_mode = params::trigger_mode(expected.at(p::TRIG, frame));
        let next_mode = params::trigger_mode(expected.at(p::TRIG, frame + 1));
        let rows = |f: FrameNo| {
            let row_ns = mt9p006::row_time_ns(
                expected.at(p::WOI_WIDTH, f),
                expected.at(p::DCM_HOR, f) - 1,
                0,
                0,
            );
            (expected.at(p::EXPOS, f) as u64 * 1000 + row_ns / 2) / row_ns
        };
        let tied = this_mode != TriggerMode::Continuous
            && next_mode == TriggerMode::Continuous
            && rows(frame) != rows(frame + 1);
        shared += tied as u32;
        if let Err(e) = check_frame(&captured, &expected, !tied) {
            panic!("{e}");
        }
        checked += 1;
    }
    if shared > 0 {
        assert!(stats.exposure_conflicts > 0, "shared latches are counted");
    }
    (checked, shared)
}

#[test]
fn ten_thousand_frames_of_random_changes_land_exactly_in_continuous_mode() {
    let (checked, _) = random_run(0x5eed_0001, 10_000, &[0]);
    assert!(checked >= 9_990);
}

#[test]
fn ten_thousand_frames_of_random_changes_land_exactly_in_snapshot_mode() {
    let (checked, _) = random_run(0x5eed_0002, 10_000, &[TRIG_SNAPSHOT]);
    assert!(checked >= 9_990);
}

#[test]
fn trigger_mode_switches_land_exactly_with_everything_else() {
    let (checked, shared) = random_run(
        0x5eed_0003,
        10_000,
        &[0, TRIG_SNAPSHOT, TRIG_SNAPSHOT | TRIG_GRR],
    );
    assert!(checked >= 9_990);
    eprintln!("exposure shared across snapshot→continuous switches on {shared} frames");
}

fn all_pages(bench: &Bench) -> Vec<(Box<[u32]>, u32)> {
    let params = bench.port.lock();
    let this = params.this_frame();
    (0..16)
        .map(|ahead| params.page_snapshot(this + ahead).unwrap())
        .collect()
}

#[test]
fn rejected_transactions_leave_every_page_unchanged() {
    let bench = bench(&INITIAL);
    for _ in 0..5 {
        bench.step();
    }
    let this = bench.port.lock().this_frame();
    let before = all_pages(&bench);
    let pending_before = bench.port.lock().pending_transactions();
    let good = ParamWrite::new(p::EXPOS, 12_345);
    /// A transaction and the check its error must pass.
    type BadCase = (TargetFrame, Vec<ParamWrite>, fn(&TxnError) -> bool);
    let cases: Vec<BadCase> = vec![
        // Exposure needs two frames in continuous mode: frame this + 2 is too late.
        (
            TargetFrame::Absolute(this + 2),
            vec![good],
            |e| matches!(e, TxnError::TooLate { earliest, .. } if earliest.get() > 0),
        ),
        (TargetFrame::Absolute(this - 3), vec![good], |e| {
            matches!(e, TxnError::TooLate { .. })
        }),
        (TargetFrame::Relative(2_000_000), vec![good], |e| {
            matches!(e, TxnError::TooEarly { .. })
        }),
        (
            TargetFrame::Relative(5),
            vec![good, ParamWrite::new(ParamId(1000), 1)],
            |e| matches!(e, TxnError::UnknownParameter(_)),
        ),
        (
            TargetFrame::Relative(5),
            vec![good, ParamWrite::new(p::ACTUAL_WIDTH, 64)],
            |e| matches!(e, TxnError::ReadOnly { .. }),
        ),
        (
            TargetFrame::Relative(5),
            vec![good, ParamWrite::new(p::QUALITY, 0)],
            |e| matches!(e, TxnError::OutOfRange { .. }),
        ),
        (
            TargetFrame::Relative(5),
            vec![good, ParamWrite::new(p::TRIG, 3)],
            |e| matches!(e, TxnError::OutOfRange { .. }),
        ),
        (
            TargetFrame::Relative(40),
            vec![good, ParamWrite::new(p::GAINR, 1)],
            |e| matches!(e, TxnError::OutOfRange { .. }),
        ),
        (TargetFrame::Relative(5), vec![good; 257], |e| {
            matches!(e, TxnError::TooManyWrites { .. })
        }),
    ];
    for (target, writes, check) in cases {
        let result = bench.port.lock().apply(target, &writes);
        assert!(
            matches!(&result, Err(e) if check(e)),
            "{target:?}: {result:?}"
        );
    }
    assert_eq!(all_pages(&bench), before, "no page changed");
    assert_eq!(bench.port.lock().pending_transactions(), pending_before);
    // The too-late error names a frame that works.
    let Err(TxnError::TooLate { earliest, .. }) = bench
        .port
        .lock()
        .apply(TargetFrame::Absolute(this + 1), &[good])
    else {
        panic!("expected too late");
    };
    assert!(
        bench
            .port
            .lock()
            .apply(TargetFrame::Absolute(earliest), &[good])
            .is_ok()
    );
}

#[test]
fn past_ring_answers_what_was_in_effect_and_forgets_after_2048_frames() {
    let bench = bench(&INITIAL);
    let this = bench.port.lock().this_frame();
    bench.apply_at(this + 5, &[ParamWrite::new(p::EXPOS, 4321)]);
    for _ in 0..10 {
        bench.step();
    }
    let params = bench.port.lock();
    assert_eq!(params.get(this + 4, &[p::EXPOS]).unwrap(), [10_000]);
    assert_eq!(params.get(this + 5, &[p::EXPOS]).unwrap(), [4321]);
    let past = params.past(this + 5).unwrap();
    assert!(past.timestamp_us > 0);
    assert!(matches!(
        params.get(this + 5, &[p::sensor_reg(1)]),
        Err(camd::framepars::GetError::NotKept { .. })
    ));
    drop(params);
    for _ in 0..2048 {
        bench.step();
    }
    let err = bench.port.lock().past(this + 5).unwrap_err();
    assert!(err.to_string().contains("no longer available"), "{err}");
}

#[test]
fn single_frame_compressor_run_returns_to_stop() {
    let bench = bench(&INITIAL);
    let this = bench.port.lock().this_frame();
    bench.apply_at(this + 3, &[ParamWrite::new(p::COMPRESSOR_RUN, 1)]);
    for _ in 0..6 {
        bench.step();
    }
    let params = bench.port.lock();
    assert_eq!(params.get(this + 3, &[p::COMPRESSOR_RUN]).unwrap(), [1]);
    assert_eq!(params.get(this + 4, &[p::COMPRESSOR_RUN]).unwrap(), [0]);
    assert_eq!(params.get(this + 6, &[p::COMPRESSOR_RUN]).unwrap(), [0]);
}
