//! The FPGA tile-processor backend on the simulated device against the software backend, on
//! the stepped simulation: the four ports' raw frames of one frame number, the same task lists
//! and plans through both backends (the device rounds tile centres to 1/128 px like the x393
//! datapath, so results agree to that tolerance); device faults (hang → timeout, error,
//! missing frame, no capability) as typed errors.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use camd::camera::{SIM_INITIAL, start_port};
use camd::framepars::ParamWrite;
use camd::framepars::params::p;
use camd::hw::Hardware;
use camd::hw::framemem;
use camd::hw::regmap::{global, tileproc as tp};
use camd::sim::tileproc::{TileFault, TileProcessorConfig};
use camd::sim::{ClockMode, SimConfig, Simulator};
use camd::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use camd::tileproc::correlation::CorrelationConfig;
use camd::tileproc::dsi::Dsi;
use camd::tileproc::fpga::{self, FpgaBackend, FpgaError};
use camd::tileproc::geometry::Rig;
use camd::tileproc::planner::{self, PlanConfig, SoftwarePasses};
use camd::tileproc::rawframe::{ReadoutWindow, frame_from_raw, rig_for_window};
use camd::tileproc::tasks::{TaskList, ops};

struct Bench {
    sim: Arc<Simulator>,
    hw: Hardware,
    frame: u32,
    rig: Rig,
}

/// Four ports at the daemon's default window (640×480), a few frames captured, then the sync
/// generators stopped so the raw frames stay in memory.
fn bench() -> Bench {
    let b = bench_with(&SIM_INITIAL);
    assert_eq!((b.rig.reference.width, b.rig.reference.height), (640, 480));
    b
}

fn bench_with(initial: &[(camd::framepars::params::ParamId, u32)]) -> Bench {
    let sim = Arc::new(
        Simulator::new(SimConfig {
            ports: 4,
            clock: ClockMode::Stepped,
            ..SimConfig::default()
        })
        .expect("simulator"),
    );
    let hw = sim.hardware();
    let mut writes: Vec<ParamWrite> = initial
        .iter()
        .map(|&(id, v)| ParamWrite::new(id, v))
        .collect();
    writes.push(ParamWrite::new(p::FP1000SLIM, 30_000));
    let _ports: Vec<_> = (0..4)
        .map(|port| start_port(&hw, port, &writes).expect("port"))
        .collect();
    for port in 0..4 {
        assert!(sim.run_until_compressed(port, 2, 40) >= 1, "port {port}");
    }
    hw.regs.write_word(global::TRIG_PERIOD, 0).unwrap();
    let tile_mem = hw.tile_mem.clone().expect("tile memory");
    let frame = (0..4)
        .map(|p| framemem::newest_frame(&tile_mem, p).expect("raw frame"))
        .min()
        .unwrap();
    let header = framemem::slot_header(&tile_mem, 0, frame).unwrap();
    let window = ReadoutWindow::of(&header);
    let rig = rig_for_window(&Rig::default_quad(), &window);
    Bench {
        sim,
        hw,
        frame,
        rig,
    }
}

/// Moves simulated time on while `f` waits for the device (the driver blocks on the interrupt).
fn with_clock<T>(sim: &Simulator, f: impl FnOnce() -> T) -> T {
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            while !done.load(Ordering::Acquire) {
                sim.advance_ns(200_000);
                std::thread::yield_now();
            }
        });
        let out = f();
        done.store(true, Ordering::Release);
        out
    })
}

fn software(b: &Bench) -> (SoftwareBackend, Vec<camd::tileproc::image::Frame>) {
    let mem = b.hw.tile_mem.as_ref().unwrap();
    let frames = (0..4)
        .map(|port| {
            let (h, s) = framemem::read_raw_frame(mem, port, b.frame).expect("frame");
            frame_from_raw(&h, &s).expect("bayer")
        })
        .collect();
    (
        SoftwareBackend::new(b.rig.clone(), ProcessorConfig::default()),
        frames,
    )
}

fn open(b: &Bench, timeout_ms: u64) -> FpgaBackend {
    let mut fpga = FpgaBackend::open(
        &b.hw,
        Duration::from_millis(timeout_ms),
        CorrelationConfig::default(),
    )
    .expect("FPGA backend");
    fpga.set_geometry(&b.rig).expect("geometry");
    fpga.frame = b.frame;
    fpga
}

/// Differences on tiles both backends call strong: (count, RMS, 99th percentile of |Δ|).
fn compare(a: &Dsi, b: &Dsi) -> (usize, f64, f64) {
    let mut diffs: Vec<f64> = a
        .entries
        .iter()
        .zip(&b.entries)
        .filter(|(x, y)| x.strength > 0.3 && y.strength > 0.3)
        .map(|(x, y)| (x.disparity - y.disparity) as f64)
        .collect();
    let rms = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len().max(1) as f64).sqrt();
    diffs.sort_by(|x, y| x.abs().total_cmp(&y.abs()));
    let p99 = diffs.get(diffs.len() * 99 / 100).map_or(0.0, |d| d.abs());
    (diffs.len(), rms, p99)
}

#[test]
fn fpga_backend_matches_software_within_fixed_point_tolerance() {
    let b = bench();
    fpga::probe(&b.hw).expect("capability bit set");
    let (sw, frames) = software(&b);
    // A timeout only for a run that never ends: the simulated device completes when its
    // software model has computed the list, slow on a loaded machine or under qemu.
    let mut fpga = open(&b, 60_000);
    with_clock(&b.sim, || fpga.latch(b.frame)).expect("frames latched");
    let (tx, ty) = sw.grid();
    // One pass over every tile at 2 px, correlation and texture.
    let list = TaskList::full(4, tx, ty, ops::CORRELATE | ops::TEXTURE, 2.0).unwrap();
    let soft = sw.run(&list, &frames).expect("software run");
    let hard =
        with_clock(&b.sim, || fpga.run(&list, CorrelationConfig::default())).expect("FPGA run");
    assert_eq!(hard.tiles.len(), tx * ty);
    let (n, rms, max) = compare(&soft.dsi(tx, ty), &hard.dsi(tx, ty));
    println!("one pass: {n} strong tiles, RMS difference {rms:.5} px, p99 {max:.5} px");
    assert!(n > tx * ty / 2, "{n} strong tiles");
    assert!(rms < 0.005 && max < 0.01, "rms {rms} p99 {max}");
    let texture = fpga.take_texture().expect("texture image");
    assert_eq!((texture.width, texture.height), (8 * tx, 8 * ty));
    assert!(texture.data.iter().any(|p| p[3] > 1000), "alpha somewhere");

    // A whole plan (sweep + refine) on both backends.
    let plan = PlanConfig {
        disparity_range: [0.0, 8.0],
        ..PlanConfig::default()
    };
    let (soft_dsi, _) = planner::sweep_and_refine_on(
        &mut SoftwarePasses {
            backend: &sw,
            frames: &frames,
        },
        &plan,
    )
    .unwrap();
    let (hard_dsi, report) =
        with_clock(&b.sim, || planner::sweep_and_refine_on(&mut fpga, &plan)).expect("plan");
    let (n, rms, max) = compare(&soft_dsi, &hard_dsi);
    println!(
        "plan ({} passes): {n} strong tiles, RMS difference {rms:.5} px, p99 {max:.5} px",
        report.passes.len()
    );
    assert!(n > tx * ty / 2);
    assert!(rms < 0.01 && max < 0.02, "rms {rms} p99 {max}");
}

#[test]
fn device_faults_are_typed_errors_and_the_device_recovers() {
    let b = bench();
    let mut fpga = open(&b, 200);
    let list = TaskList::full(4, 80, 60, ops::CORRELATE, 1.0).unwrap();
    let cfg = CorrelationConfig::default();

    b.sim.configure_tile_processor(TileProcessorConfig {
        fault: TileFault::Hang,
        ..TileProcessorConfig::default()
    });
    let err = with_clock(&b.sim, || fpga.run(&list, cfg)).unwrap_err();
    assert!(matches!(err, FpgaError::Timeout { .. }), "{err}");

    b.sim.configure_tile_processor(TileProcessorConfig {
        fault: TileFault::Error,
        ..TileProcessorConfig::default()
    });
    // The error comes at the end of the run's simulated time: on a loaded machine the clock
    // thread may take longer than the hang's short timeout to get there.
    let mut fpga = open(&b, 60_000);
    let err = with_clock(&b.sim, || fpga.run(&list, cfg)).unwrap_err();
    assert!(
        matches!(err, FpgaError::Device { code } if code == tp::ERR_INTERNAL),
        "{err}"
    );

    b.sim
        .configure_tile_processor(TileProcessorConfig::default());
    fpga.frame = b.frame + 1000;
    let err = with_clock(&b.sim, || fpga.run(&list, cfg)).unwrap_err();
    assert!(
        matches!(err, FpgaError::Device { code } if code == tp::ERR_FRAME),
        "{err}"
    );
    fpga.frame = b.frame;
    let ok = with_clock(&b.sim, || fpga.run(&list, cfg)).expect("recovered");
    assert_eq!(ok.tiles.len(), list.tasks.len());

    // A task list for another grid is refused by the device, not by a panic.
    let wrong = TaskList::full(4, 10, 10, ops::CORRELATE, 1.0).unwrap();
    let err = with_clock(&b.sim, || fpga.run(&wrong, cfg)).unwrap_err();
    assert!(
        matches!(err, FpgaError::Device { code } if code == tp::ERR_GRID),
        "{err}"
    );

    b.sim.configure_tile_processor(TileProcessorConfig {
        present: false,
        ..TileProcessorConfig::default()
    });
    let why = fpga::probe(&b.hw).unwrap_err();
    assert!(why.contains("no tile processor"), "{why}");
}

/// DSI frames per second as the live processor computes them (follow plan + texture pass,
/// after a first sweep), on both backends, at the default window and at the full sensor.
/// FPGA: the device's modelled time (throughput register) and the simulation's wall time.
/// `cargo test --release --test tileproc_fpga -- --ignored --nocapture dsi_rates`
#[test]
#[ignore = "measurement; figures go to docs/benchmarks.md"]
fn dsi_rates() {
    let full = [
        (p::WOI_LEFT, 0),
        (p::WOI_TOP, 0),
        (p::WOI_WIDTH, 2592),
        (p::WOI_HEIGHT, 1936),
        (p::DCM_HOR, 1),
        (p::DCM_VERT, 1),
    ];
    for (name, initial) in [
        ("default 640x480", &SIM_INITIAL[..]),
        ("full 2592x1936", &full[..]),
    ] {
        let b = bench_with(initial);
        let d = ReadoutWindow::of(
            &framemem::slot_header(b.hw.tile_mem.as_ref().unwrap(), 0, b.frame).unwrap(),
        )
        .decimation as f32;
        let plan = PlanConfig {
            disparity_range: [0.0, 32.0 / d],
            ..PlanConfig::default()
        };
        let (sw, frames) = software(&b);
        let mut passes = SoftwarePasses {
            backend: &sw,
            frames: &frames,
        };
        let first = camd::tileproc::live::run_plan(&mut passes, &plan, None, true).unwrap();
        let t = std::time::Instant::now();
        let n = 3;
        let mut tasks = 0;
        for _ in 0..n {
            let o =
                camd::tileproc::live::run_plan(&mut passes, &plan, Some(&first.dsi), true).unwrap();
            tasks = o.report.passes.iter().map(|p| p.tasks).sum::<usize>() + o.texture_tasks;
        }
        let sw_s = t.elapsed().as_secs_f64() / n as f64;
        let mut fpga = open(&b, 600_000);
        let t = std::time::Instant::now();
        with_clock(&b.sim, || {
            for _ in 0..n {
                camd::tileproc::live::run_plan(&mut fpga, &plan, Some(&first.dsi), true)
                    .expect("FPGA plan");
            }
        });
        let sim_s = t.elapsed().as_secs_f64() / n as f64;
        let ns_per_task = b.hw.regs.read_word(tp::NS_PER_TASK).unwrap() as f64;
        let device_s = tasks as f64 * ns_per_task * 1e-9;
        println!(
            "{name}: {} tiles, {tasks} tasks per DSI | software {:.2} DSI/s ({sw_s:.3} s) | \
             FPGA model {:.2} DSI/s ({device_s:.3} s device time) | FPGA sim wall {:.2} DSI/s | \
             ratio FPGA model / software {:.1}",
            sw.grid().0 * sw.grid().1,
            1.0 / sw_s,
            1.0 / device_s,
            1.0 / sim_s,
            sw_s / device_s
        );
    }
}
