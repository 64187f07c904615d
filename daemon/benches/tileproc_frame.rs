//! Whole-frame benchmark: one full pass (every tile, correlate) over four 2592×1936 Bayer
//! images of the default scene through the default quad rig, on 2 worker threads. Prints the
//! best and median of several runs. `cargo bench --bench tileproc_frame`.

use camd::sim::scene::{Scene, Window};
use camd::tileproc::BayerPattern;
use camd::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use camd::tileproc::geometry::Rig;
use camd::tileproc::image::Frame;
use camd::tileproc::planner;
use camd::tileproc::tasks::ops;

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
    let t = std::time::Instant::now();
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
        rig,
        ProcessorConfig {
            threads,
            ..ProcessorConfig::default()
        },
    );
    let tasks = planner::full_pass(&backend, 10.0, ops::CORRELATE).expect("tasks");
    let mut times = Vec::new();
    for _ in 0..runs {
        let r = backend.run(&tasks, &frames).expect("run");
        times.push(r.seconds);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let n = tasks.tasks.len();
    println!(
        "full pass: {n} tiles × 4 cameras, {} pairs, {threads} threads: best {:.4} s, median {:.4} s ({:.2} µs per tile per thread); Elphel GPU mark 0.087 s, goal 0.2 s",
        backend.rig().pairs.len(),
        times[0],
        times[times.len() / 2],
        times[0] * threads as f64 / n as f64 * 1e6
    );
}
