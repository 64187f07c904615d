//! The watchdog loop on its own: it pings while the heartbeat moves, withholds pings while it
//! stands still (announcing the stall once), and resumes when it moves again.
//!
//! The heartbeat here is a closure the test controls, and each call of it is reported on a
//! channel, so the test waits on the watchdog's own checks instead of on the clock.

use std::os::unix::net::UnixDatagram;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use camd::service::notify::Notifier;
use camd::service::watchdog::{self, RECOVERED_STATUS, STALLED_STATUS};

/// Safety net for waits that normally end on an event (slow under qemu on a loaded machine).
const PATIENCE: Duration = Duration::from_secs(60);

fn receive(socket: &UnixDatagram) -> String {
    let mut buf = [0u8; 4096];
    let n = socket
        .recv(&mut buf)
        .expect("a notification within the safety timeout");
    String::from_utf8(buf[..n].to_vec()).expect("UTF-8 notification")
}

#[test]
fn pings_only_while_the_heartbeat_moves() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let manager = UnixDatagram::bind(&path).unwrap();
    manager.set_read_timeout(Some(PATIENCE)).unwrap();
    let notifier = Arc::new(Notifier::connect(path.as_os_str()).unwrap());

    let healthy = Arc::new(AtomicBool::new(true));
    let beats = Arc::new(AtomicU64::new(0));
    let (checked, checks) = mpsc::channel::<()>();
    let heartbeat = {
        let (healthy, beats) = (healthy.clone(), beats.clone());
        move || {
            let _ = checked.send(());
            if healthy.load(Ordering::SeqCst) {
                beats.fetch_add(1, Ordering::SeqCst) + 1
            } else {
                beats.load(Ordering::SeqCst)
            }
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_time()
        .build()
        .unwrap();
    runtime.spawn(watchdog::run(
        notifier,
        Duration::from_millis(20),
        heartbeat,
    ));

    // Healthy: every check is a ping.
    for _ in 0..3 {
        assert_eq!(receive(&manager), "WATCHDOG=1");
    }

    // Stalled: at most the pings already decided, then the stall notice.
    healthy.store(false, Ordering::SeqCst);
    let mut late_pings = 0;
    loop {
        match receive(&manager).as_str() {
            "WATCHDOG=1" => late_pings += 1,
            text => {
                assert_eq!(text, format!("STATUS={STALLED_STATUS}"));
                break;
            }
        }
    }
    assert!(late_pings <= 1, "{late_pings} pings after the stall began");

    // Let the watchdog check the standing heartbeat several more times.
    while checks.try_recv().is_ok() {}
    for _ in 0..3 {
        checks
            .recv_timeout(PATIENCE)
            .expect("watchdog keeps checking");
    }

    // Moving again: the very next notification is the recovery notice, so no ping was sent
    // during the stalled checks; then pings resume.
    healthy.store(true, Ordering::SeqCst);
    assert_eq!(receive(&manager), format!("STATUS={RECOVERED_STATUS}"));
    assert_eq!(receive(&manager), "WATCHDOG=1");
    runtime.shutdown_background();
}
