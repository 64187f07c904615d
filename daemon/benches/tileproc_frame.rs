//! Whole-frame benchmark: one full pass (every tile, correlate) over four 2592×1936 Bayer
//! images of the default scene through the default quad rig, on 2 worker threads, beside the
//! same pass through the rustdct-based peer stages (`tileproc_peer.rs`: rustdct transforms,
//! scalar elsewhere) on the same 2 threads, in the same run. Runs alternate (ours, peer, …);
//! prints the medians of wall time and of process CPU time per pass, and the median of the
//! per-round ratios. `cargo bench --bench tileproc_frame`; `TILEPROC_RUNS` (default 5) rounds,
//! `TILEPROC_THREADS` (default 2); `TILEPROC_PEER=0` skips the peer (for profiling camd alone).

mod tileproc_peer;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use camd::sim::scene::{Scene, Window};
use camd::tileproc::BayerPattern;
use camd::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use camd::tileproc::correlation::Prepared;
use camd::tileproc::geometry::Rig;
use camd::tileproc::image::Frame;
use camd::tileproc::planner;
use camd::tileproc::tasks::{TaskList, ops};
use tileproc_peer::Peer;

/// CPU seconds (user + system) of the whole process so far, all threads.
fn cpu_seconds() -> f64 {
    let mut u = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage fills the struct it is given.
    let u = unsafe {
        libc::getrusage(libc::RUSAGE_SELF, u.as_mut_ptr());
        u.assume_init()
    };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

/// The pass through the peer stages on `threads` threads (chunks of 64 tasks, like the
/// backend's pool); results per task.
fn peer_pass(
    rig: &Rig,
    prepared: &Prepared,
    frames: &[Frame],
    tasks: &TaskList,
    threads: usize,
) -> Vec<Option<[f32; 4]>> {
    const CHUNK: usize = 64;
    let rotations = rig.rotations();
    let mut results = vec![None; tasks.tasks.len()];
    let chunks: Vec<_> = tasks
        .tasks
        .chunks(CHUNK)
        .zip(results.chunks_mut(CHUNK))
        .map(std::sync::Mutex::new)
        .collect();
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                let mut peer = Peer::new();
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(chunk) = chunks.get(i) else { break };
                    let mut chunk = chunk.lock().expect("chunk");
                    let (tasks, out) = &mut *chunk;
                    for (task, slot) in tasks.iter().zip(out.iter_mut()) {
                        *slot = peer.process(rig, &rotations, prepared, frames, task);
                    }
                }
            });
        }
    });
    results
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let threads: usize = std::env::var("TILEPROC_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let runs: usize = std::env::var("TILEPROC_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let t = Instant::now();
    let frames: Vec<Frame> = (0..4)
        .map(|c| {
            let img = scene.render(&rig, c, Window::full(&rig.cameras[c]));
            Frame::bayer(
                img.width,
                img.height,
                BayerPattern::Rggb,
                &img.to_bayer(BayerPattern::Rggb),
            )
            .expect("frame")
        })
        .collect();
    println!(
        "rendered 4 × 2592×1936 in {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let backend = SoftwareBackend::new(
        rig.clone(),
        ProcessorConfig {
            threads,
            ..ProcessorConfig::default()
        },
    );
    let prepared = Prepared::new(backend.config().correlation);
    let tasks = planner::full_pass(&backend, 10.0, ops::CORRELATE).expect("tasks");
    let n = tasks.tasks.len();
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let (mut peer_wall, mut peer_cpu, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    let mut last = None;
    let with_peer = std::env::var("TILEPROC_PEER").map_or(true, |v| v != "0");
    for _ in 0..runs {
        let (t, c) = (Instant::now(), cpu_seconds());
        let ours = backend.run(&tasks, &frames).expect("run");
        let (w, cu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
        if !with_peer {
            println!("camd pass {w:.4} s wall, {cu:.3} CPU-s");
            continue;
        }
        let (t, c) = (Instant::now(), cpu_seconds());
        let theirs = peer_pass(&rig, &prepared, &frames, &tasks, threads);
        let (pw, pc) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
        wall.push(w);
        cpu.push(cu);
        peer_wall.push(pw);
        peer_cpu.push(pc);
        ratio.push(pw / w);
        last = Some((ours, theirs));
    }
    // The peer computes the same DSI (up to f32 rounding in a different order).
    let Some((ours, theirs)) = last else { return };
    let (mut compared, mut agree) = (0usize, 0usize);
    for (o, t) in ours.tiles.iter().zip(&theirs) {
        if let Some([residual, strength, ..]) = t
            && o.dsi.strength > 0.3
            && *strength > 0.3
        {
            compared += 1;
            if (o.dsi.disparity - 10.0 - residual).abs() < 1e-3 {
                agree += 1;
            }
        }
    }
    println!(
        "peer agreement: {agree} of {compared} confident tiles within 0.001 px ({:.2} %)",
        100.0 * agree as f64 / compared.max(1) as f64
    );
    let (w, c) = (median(wall), median(cpu));
    let (pw, pc) = (median(peer_wall), median(peer_cpu));
    println!(
        "full pass: {n} tiles × 4 cameras, {} pairs, {threads} threads, {runs} rounds (medians): \
         camd {w:.4} s wall, {c:.3} CPU-s ({:.2} µs CPU per tile); rustdct peer {pw:.4} s wall, \
         {pc:.3} CPU-s; ratio {:.1}× (wall, per round), {:.1}× (CPU); Elphel GPU mark 0.087 s, \
         goal 0.2 s",
        backend.rig().pairs.len(),
        c / n as f64 * 1e6,
        median(ratio),
        pc / c,
    );
}
