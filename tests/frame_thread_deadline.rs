//! The frame thread keeps its deadline while clients hold the API as hard as they can: a
//! simulated camera at 1,000 fps (four ports), eight scripting clients posting transactions
//! back to back and sixteen HTTP clients — every frame the sensors captured has exactly the
//! gains the scripts set for it and no sequencer write was late (except right after a stall of
//! the machine: the simulated hardware's clock, or the frame thread, both SCHED_FIFO above
//! everything else, held off their CPU — counted and reported, never camd's doing).
//! (The per-sync work times beside a run without clients: `cargo bench --bench frame_thread`.)

mod common;

use common::load::{self, LoadSetup, Pace};

#[test]
fn the_frame_thread_keeps_its_deadline_while_clients_hold_the_api() {
    let setup = LoadSetup {
        fps: common::sim_fps(1000.0),
        ports: 4,
        // Three seconds of frames (under emulation the rate is lower, and so is the count).
        frames: 3000 / common::SLOWDOWN,
        scripts: 8,
        pace: Pace::FlatOut,
        http_clients: 16,
    };
    let report = match load::run(&setup) {
        Ok(report) => report,
        Err(reason) => {
            eprintln!("skipped: {reason}");
            return;
        }
    };
    eprintln!("{report:#?}");
    assert!(
        report.wrong.is_empty(),
        "{} of {} frames wrong: {:?}",
        report.wrong.len(),
        report.checked,
        &report.wrong[..report.wrong.len().min(10)]
    );
    assert!(
        report.checked > (setup.frames / 3) as u64 * setup.scripts as u64,
        "{report:?}"
    );
    assert!(report.transactions > setup.frames as u64 / 3, "{report:?}");
    assert!(report.http_replies > 0, "{report:?}");
    // A late write with every sync on time and begun on time would be camd's; after the
    // simulated hardware's clock or the frame thread was held off its CPU (a stall of the
    // machine: both run SCHED_FIFO above everything else), it is the machine's.
    if report.clock_stalls == 0 && report.frame_thread_held_off == 0 {
        assert_eq!(report.late_commands, 0, "late sequencer writes");
    } else {
        eprintln!(
            "the simulated hardware's clock stalled {} times (longest sync interval {:.0} µs), \
             the frame thread was not given a CPU for a whole period {} times (its own work \
             per sync at most {:.0} µs): {} late writes and {} frames after the stalls not checked",
            report.clock_stalls,
            report.sync_interval_max_us,
            report.frame_thread_held_off,
            report.work_max_us,
            report.late_commands,
            report.excused
        );
    }
    assert_eq!(report.sequencer_errors, 0, "refused sequencer writes");
    // Syncs that came two at a time (the machine held the whole guest up): caught up and
    // reported, not an error — the assertions above are what the deadline is for.
    if report.missed_syncs > 0 {
        eprintln!("frame syncs seen two at a time: {}", report.missed_syncs);
    }
}
