//! Benchmark: the recording writer alone, fed from frames in memory as fast as it takes them,
//! beside `dd` writing the same volume with the same block size onto the same filesystem.
//!
//! The frames are 32 distinct buffers of `--frame-kib` KiB (JPEG-sized, random bytes: the
//! writer never looks inside), written through [`MkvFile`] as the writer threads write them:
//! one `writev` per frame (block header + frame), a cluster per second of 30 fps timestamps,
//! the file closed (Cues, sizes) and fsynced at the end. Printed as one JSON line: bytes, wall
//! seconds, MB/s, CPU seconds (user + system) and CPU seconds per GB; `scripts/bench-record.sh`
//! runs it beside `dd if=/dev/zero bs=<frame size> count=<frames> conv=fsync`.
//!
//! Run: `cargo bench -p camd --bench record_writer -- --dir DIR [--frames N] [--frame-kib K]
//! [--fsync-clusters N]` (every N clusters as well, like `[record] fsync_clusters`).

use std::time::Instant;

use camd::record::mkv::{Codec, MkvFile, TrackSpec, UNIT_US};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

/// A numeric argument, its default, or a one-line error and exit code 2.
fn number(name: &str, default: usize) -> usize {
    match arg(name) {
        None => default,
        Some(text) => text.parse().unwrap_or_else(|_| {
            eprintln!("record_writer: {name} takes a whole number, got '{text}'");
            std::process::exit(2)
        }),
    }
}

/// Ends the benchmark with a one-line error.
fn fail(what: &str, e: impl std::fmt::Display) -> ! {
    eprintln!("record_writer: {what}: {e}");
    std::process::exit(1)
}

fn cpu_seconds() -> f64 {
    let usage = nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF)
        .unwrap_or_else(|e| fail("getrusage", e));
    let secs = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 / 1e6;
    secs(usage.user_time()) + secs(usage.system_time())
}

fn main() {
    let Some(dir) = arg("--dir") else {
        // `cargo bench` without arguments (CI's bench build): nothing to measure.
        println!("record_writer: pass --dir DIR (see scripts/bench-record.sh)");
        return;
    };
    let frames = number("--frames", 2000);
    let frame_bytes = number("--frame-kib", 300) * 1024;
    let fsync_clusters = number("--fsync-clusters", 0);
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    let buffers: Vec<Vec<u8>> = (0..32)
        .map(|_| {
            (0..frame_bytes)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    seed as u8
                })
                .collect()
        })
        .collect();
    let path = std::path::Path::new(&dir).join("record-writer-bench.mkv");
    let _ = std::fs::remove_file(&path);
    let file = std::fs::File::create(&path).unwrap_or_else(|e| fail("creating the file", e));
    let spec = TrackSpec {
        codec: Codec::Mjpeg,
        width: 1920,
        height: 1088,
        name: "bench".into(),
        frame_period_ns: Some(33_333_333),
        epoch_us: 0,
        tags: Vec::new(),
    };
    let cpu0 = cpu_seconds();
    let t0 = Instant::now();
    let mut mkv = MkvFile::create(file, &spec).unwrap_or_else(|e| fail("writing", e));
    let mut clusters = 0;
    for i in 0..frames {
        let time = (i as u64 * 33_333) / UNIT_US;
        mkv.write_frame(time, &[&buffers[i % buffers.len()]])
            .unwrap_or_else(|e| fail("writing", e));
        if fsync_clusters > 0 && mkv.clusters() >= clusters + fsync_clusters {
            clusters = mkv.clusters();
            mkv.file().sync_data().unwrap_or_else(|e| fail("fsync", e));
        }
    }
    let len = mkv.len();
    mkv.finish(true).unwrap_or_else(|e| fail("closing", e));
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let _ = std::fs::remove_file(&path);
    println!(
        "{{\"tool\":\"camd writer\",\"frames\":{frames},\"frame_bytes\":{frame_bytes},\"bytes\":{len},\"wall_s\":{wall:.3},\"mb_per_s\":{:.1},\"cpu_s\":{cpu:.3},\"cpu_s_per_gb\":{:.3}}}",
        len as f64 / wall / 1e6,
        cpu / (len as f64 / 1e9)
    );
}
