//! Benchmark: the frame thread's per-sync work with clients holding the API as hard as they
//! can, beside the same camera without them, in the same run.
//!
//! Both runs are the in-process camera of `tests/common/load.rs`: the stepped simulator at
//! 1,000 fps (four ports) stepped by a real-time hardware-clock thread, the frame thread at
//! real-time priority, the control and HTTP servers. "Quiet": eight scripts each change a gain
//! once per frame (the camera's own scripted work). "Loaded": the same eight scripts post back
//! to back, and sixteen HTTP clients read and write parameters and the status. The frames'
//! functions are the same in both (one gain change per script per frame takes effect); what the
//! loaded run adds is the clients. Printed: per-sync work p99 and max of each (median of the
//! rounds), their ratios, and the wrong frames and late commands of every run.
//!
//! Run: `cargo bench -p camd --bench frame_thread` (`-- --quick` for a short smoke run). Needs
//! root or CAP_SYS_NICE for the real-time priorities.

#[path = "../../tests/common/mod.rs"]
mod common;

use common::load::{self, LoadReport, LoadSetup, Pace};

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn main() {
    let quick =
        std::env::args().any(|a| a == "--quick") || std::env::var_os("CAMD_BENCH_QUICK").is_some();
    let (rounds, frames) = if quick { (1, 2000) } else { (5, 10_000) };
    let setup = |pace, http_clients| LoadSetup {
        fps: 1000.0,
        ports: 4,
        frames,
        scripts: 8,
        pace,
        http_clients,
    };
    println!(
        "frame thread: 1,000 fps, 4 ports, {rounds} rounds of {frames} frames each, quiet (8 scripts, one change per frame) and loaded (8 scripts back to back + 16 HTTP clients)"
    );
    let mut quiet: Vec<LoadReport> = Vec::new();
    let mut loaded: Vec<LoadReport> = Vec::new();
    for round in 1..=rounds {
        for (name, pace, http, into) in [
            ("quiet", Pace::PerFrame, 0, &mut quiet),
            ("loaded", Pace::FlatOut, 16, &mut loaded),
        ] {
            match load::run(&setup(pace, http)) {
                Ok(report) => {
                    println!(
                        "  round {round} {name:6}: work p99 {:6.1} µs max {:7.1} µs; {} transactions, {} HTTP replies; {} frames checked, {} wrong, {} late, {} syncs seen two at a time",
                        report.work_p99_us,
                        report.work_max_us,
                        report.transactions,
                        report.http_replies,
                        report.checked,
                        report.wrong.len(),
                        report.late_commands,
                        report.missed_syncs
                    );
                    into.push(report);
                }
                Err(reason) => {
                    println!("skipped: {reason}");
                    return;
                }
            }
        }
    }
    let figure =
        |reports: &[LoadReport], f: fn(&LoadReport) -> f64| median(reports.iter().map(f).collect());
    let (qp, qm) = (
        figure(&quiet, |r| r.work_p99_us),
        figure(&quiet, |r| r.work_max_us),
    );
    let (lp, lm) = (
        figure(&loaded, |r| r.work_p99_us),
        figure(&loaded, |r| r.work_max_us),
    );
    println!(
        "median work per sync: quiet p99 {qp:.1} µs max {qm:.1} µs; loaded p99 {lp:.1} µs max {lm:.1} µs"
    );
    println!("ratio loaded/quiet: p99 {:.2}, max {:.2}", lp / qp, lm / qm);
    let wrong: usize = quiet.iter().chain(&loaded).map(|r| r.wrong.len()).sum();
    let late: u64 = quiet.iter().chain(&loaded).map(|r| r.late_commands).sum();
    println!("wrong frames {wrong}, late commands {late} over all runs");
}
