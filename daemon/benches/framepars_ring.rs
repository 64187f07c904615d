//! Benchmark: a frame of the parameter ring — the frame advance plus the look-ahead processing
//! of the onchange functions — with 0, 1, 10 and 100 parameters changed per frame, beside a
//! naive ring that copies every parameter each frame and scans every parameter for changes,
//! in the same run. Prints ns per frame and the ratio naive / camd.
//!
//! Run: `cargo bench -p camd --bench framepars_ring`. The sequencers are a recorder, so the
//! figures are the parameter logic itself (the FPGA's register writes are not included).

use std::hint::black_box;
use std::time::Instant;

use camd::frameno::FrameNo;
use camd::framepars::params::{FRAME_PARAMS, ParamId, p};
use camd::framepars::recorder::Recorder;
use camd::framepars::{ParamWrite, PortParams, Sequencers, TargetFrame};
use camd::sequencer::FrameTarget;

const PAGES: usize = 16;
/// Frames ahead that the changes are aimed at (beyond the look-ahead, so that the frame
/// thread, not the transaction, runs their functions).
const LEAD: u32 = 10;
const LOOKAHEAD: usize = 3;

/// The obvious implementation: full pages, a modified flag per parameter, full copies. Its
/// "functions" do the same amount of sequencer work as camd's (one recorded write per changed
/// sensor register), so the comparison is of the bookkeeping.
struct NaiveRing {
    values: Vec<[u32; FRAME_PARAMS]>,
    modified: Vec<[bool; FRAME_PARAMS]>,
    this: u32,
    functions_run: u64,
    seq: Recorder,
}

impl NaiveRing {
    fn new() -> Self {
        NaiveRing {
            values: vec![[0; FRAME_PARAMS]; PAGES],
            modified: vec![[false; FRAME_PARAMS]; PAGES],
            this: 0,
            functions_run: 0,
            seq: Recorder::new(0, FrameNo(0), false),
        }
    }

    fn page(frame: u32) -> usize {
        frame as usize % PAGES
    }

    fn apply(&mut self, frame: u32, writes: &[ParamWrite]) {
        for w in writes {
            let i = w.id.index();
            self.values[Self::page(frame)][i] = w.value;
            self.modified[Self::page(frame)][i] = true;
            for later in frame + 1..self.this + PAGES as u32 {
                self.values[Self::page(later)][i] = w.value;
            }
        }
    }

    fn advance(&mut self) {
        let newest = Self::page(self.this + PAGES as u32 - 1);
        let recycled = Self::page(self.this);
        self.values[recycled] = self.values[newest];
        self.modified[recycled] = [false; FRAME_PARAMS];
        self.this += 1;
        for ahead in 1..=LOOKAHEAD as u32 {
            let page = Self::page(self.this + ahead);
            for i in 0..FRAME_PARAMS {
                if self.modified[page][i] {
                    self.modified[page][i] = false;
                    self.functions_run += 1;
                    let value = self.values[page][i] as u16;
                    let payload = [i as u8, (value >> 8) as u8, value as u8];
                    let _ = self.seq.i2c(
                        FrameTarget::Absolute(FrameNo(self.this + ahead)),
                        0,
                        &payload,
                    );
                }
            }
        }
    }
}

fn ids(changes: usize) -> Vec<ParamId> {
    (0..changes).map(|i| p::sensor_reg(i as u8)).collect()
}

/// ns per frame of camd's ring with `changes` parameters changed every frame.
fn camd_frame(changes: usize, frames: u32) -> f64 {
    let mut pp = PortParams::new(Recorder::new(0, FrameNo(0), false), FrameNo(0));
    let mut writes: Vec<ParamWrite> = ids(changes)
        .into_iter()
        .map(|id| ParamWrite::new(id, 0))
        .collect();
    let mut run = |frames: u32, pp: &mut PortParams<Recorder>| {
        for _ in 0..frames {
            let this = pp.this_frame();
            if !writes.is_empty() {
                for w in &mut writes {
                    w.value = (this.get() & 0xffff) ^ 1;
                }
                pp.apply(TargetFrame::Absolute(this + LEAD), &writes)
                    .expect("apply");
            }
            pp.sequencers().frame = this + 1;
            black_box(pp.on_frame_sync(this + 1, this.get() as u64 * 200));
        }
    };
    run(2000, &mut pp);
    let started = Instant::now();
    run(frames, &mut pp);
    started.elapsed().as_nanos() as f64 / frames as f64
}

fn naive_frame(changes: usize, frames: u32) -> f64 {
    let mut ring = NaiveRing::new();
    let mut writes: Vec<ParamWrite> = ids(changes)
        .into_iter()
        .map(|id| ParamWrite::new(id, 0))
        .collect();
    let mut run = |frames: u32, ring: &mut NaiveRing| {
        for _ in 0..frames {
            let this = ring.this;
            if !writes.is_empty() {
                for w in &mut writes {
                    w.value = (this & 0xffff) ^ 1;
                }
                ring.apply(this + LEAD, &writes);
            }
            ring.advance();
        }
        black_box(ring.functions_run);
    };
    run(2000, &mut ring);
    let started = Instant::now();
    run(frames, &mut ring);
    started.elapsed().as_nanos() as f64 / frames as f64
}

fn median(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

fn main() {
    // `cargo bench` passes --bench; a quick mode for CI smoke runs.
    let quick =
        std::env::args().any(|a| a == "--quick") || std::env::var_os("CAMD_BENCH_QUICK").is_some();
    let (samples, frames) = if quick { (3, 2_000) } else { (15, 20_000) };
    println!(
        "framepars ring: ns per frame (advance + look-ahead processing), median of {samples} runs of {frames} frames"
    );
    println!(
        "{:>8} {:>12} {:>12} {:>10}",
        "changes", "camd ns", "naive ns", "naive/camd"
    );
    let mut results = Vec::new();
    for changes in [0usize, 1, 10, 100] {
        let ours = median((0..samples).map(|_| camd_frame(changes, frames)).collect());
        let naive = median((0..samples).map(|_| naive_frame(changes, frames)).collect());
        println!(
            "{changes:>8} {ours:>12.1} {naive:>12.1} {:>10.1}",
            naive / ours
        );
        results.push((changes, ours, naive));
    }
    let (_, base, _) = results[0];
    let per_change: Vec<String> = results[1..]
        .iter()
        .map(|&(n, t, _)| format!("{:.1} ns/change at {n}", (t - base) / n as f64))
        .collect();
    println!("camd cost per changed parameter: {}", per_change.join(", "));
    let unchanged_ratio = results[0].2 / results[0].1;
    println!(
        "unchanged frame: camd {:.1} ns, naive {:.1} ns, ratio {unchanged_ratio:.0}x (goal >= 100x)",
        results[0].1, results[0].2
    );
}
