//! The systemd watchdog (`WatchdogSec=`), fed by the frame thread's heartbeat.
//!
//! The service manager restarts camd when no `WATCHDOG=1` arrives within `WatchdogSec`. A
//! ping proves nothing if it only shows the async runtime is alive, so each ping is sent only
//! when the frame thread's heartbeat (a counter it bumps on every loop iteration, at least
//! every 50 ms) has moved since the previous check. A stuck frame thread — blocked in a
//! driver, spinning, or deadlocked — therefore stops the pings, and systemd restarts the
//! service even when the rest of the daemon could not shut down by itself.

use std::time::Duration;

use thiserror::Error;

use super::notify::{Delivery, Notifier};

/// How often the frame thread is guaranteed to bump its heartbeat.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(50);

#[derive(Debug, Error, PartialEq, Eq)]
pub enum WatchdogEnvError {
    #[error("WATCHDOG_USEC '{0}' is not a positive number of microseconds")]
    BadUsec(String),
    #[error("WATCHDOG_PID '{0}' is not a process id")]
    BadPid(String),
}

/// The watchdog the service manager asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogRequest {
    /// `WatchdogSec=`: the longest the manager waits between two pings.
    pub timeout: Duration,
}

impl WatchdogRequest {
    /// What `$WATCHDOG_USEC` / `$WATCHDOG_PID` ask of this process (`sd_watchdog_enabled`):
    /// `None` when no watchdog is set, or it is meant for another process.
    pub fn from_env() -> Result<Option<Self>, WatchdogEnvError> {
        Self::from_values(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        )
    }

    /// [`from_env`](Self::from_env) on given values (testable without touching the
    /// environment).
    pub fn from_values(
        usec: Option<&str>,
        pid: Option<&str>,
        own_pid: u32,
    ) -> Result<Option<Self>, WatchdogEnvError> {
        let Some(usec) = usec.filter(|u| !u.is_empty()) else {
            return Ok(None);
        };
        let micros: u64 = usec
            .trim()
            .parse()
            .ok()
            .filter(|&m| m > 0)
            .ok_or_else(|| WatchdogEnvError::BadUsec(usec.to_string()))?;
        if let Some(pid) = pid.filter(|p| !p.is_empty()) {
            let target: u32 = pid
                .trim()
                .parse()
                .map_err(|_| WatchdogEnvError::BadPid(pid.to_string()))?;
            if target != own_pid {
                return Ok(None);
            }
        }
        Ok(Some(WatchdogRequest {
            timeout: Duration::from_micros(micros),
        }))
    }

    /// How often to check the heartbeat and ping: half the timeout, as sd_watchdog_enabled(3)
    /// recommends, so one late check does not yet trip the watchdog.
    pub fn ping_period(&self) -> Duration {
        self.timeout / 2
    }

    /// Whether the timeout is too short to tell a healthy frame thread from a stalled one: the
    /// heartbeat must be able to move at least twice within a ping period.
    pub fn too_short(&self) -> bool {
        self.ping_period() < 2 * HEARTBEAT_PERIOD
    }
}

/// How the frame thread looked at one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// The heartbeat moved since the previous check.
    Healthy,
    /// It moved again after a stall.
    Recovered,
    /// It did not move; `first` for the first check of this stall.
    Stalled { first: bool },
}

/// Compares successive heartbeat readings.
#[derive(Debug, Clone)]
pub struct HeartbeatMonitor {
    last: u64,
    stalled: bool,
}

impl HeartbeatMonitor {
    /// Starts from the heartbeat's current value.
    pub fn new(initial: u64) -> Self {
        HeartbeatMonitor {
            last: initial,
            stalled: false,
        }
    }

    pub fn check(&mut self, beat: u64) -> Health {
        let moved = beat != self.last;
        self.last = beat;
        match (moved, self.stalled) {
            (true, false) => Health::Healthy,
            (true, true) => {
                self.stalled = false;
                Health::Recovered
            }
            (false, was_stalled) => {
                self.stalled = true;
                Health::Stalled {
                    first: !was_stalled,
                }
            }
        }
    }
}

/// The status text sent while pings are withheld.
pub const STALLED_STATUS: &str = "frame thread stalled: watchdog pings withheld";
/// The status text sent when the heartbeat moves again.
pub const RECOVERED_STATUS: &str = "frame thread running again";

/// Checks `heartbeat` every [`WatchdogRequest::ping_period`] and pings while it moves; runs
/// until the task is dropped or aborted.
pub async fn run(
    notifier: std::sync::Arc<Notifier>,
    period: Duration,
    heartbeat: impl Fn() -> u64,
) {
    let mut monitor = HeartbeatMonitor::new(heartbeat());
    // The first check comes one period after start: the heartbeat needs time to move.
    let mut ticks = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    // After a long pause (suspend, overload) check once and go on; a burst of catch-up pings
    // would hide the pause from the manager.
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        ticks.tick().await;
        let health = monitor.check(heartbeat());
        let sent = match health {
            Health::Healthy => Some(notifier.watchdog()),
            Health::Recovered => {
                tracing::warn!("frame thread heartbeat moves again; watchdog pings resumed");
                Some(
                    notifier
                        .status(RECOVERED_STATUS)
                        .and_then(|_| notifier.watchdog()),
                )
            }
            Health::Stalled { first: true } => {
                tracing::error!(
                    period_ms = period.as_millis() as u64,
                    "frame thread heartbeat stalled; withholding watchdog pings so the service manager restarts camd"
                );
                Some(notifier.status(STALLED_STATUS))
            }
            // Still stalled: nothing to say, and above all no ping.
            Health::Stalled { first: false } => None,
        };
        match sent {
            None | Some(Ok(Delivery::Sent)) => {}
            Some(Ok(Delivery::Dropped)) => {
                tracing::debug!("notification socket full; message dropped")
            }
            Some(Err(e)) => tracing::warn!("watchdog: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_values_follow_sd_watchdog_enabled() {
        let ok = |u, p| WatchdogRequest::from_values(u, p, 42);
        assert_eq!(ok(None, None), Ok(None));
        assert_eq!(ok(Some(""), None), Ok(None));
        let req = ok(Some("3000000"), None).unwrap().unwrap();
        assert_eq!(req.timeout, Duration::from_secs(3));
        assert_eq!(req.ping_period(), Duration::from_millis(1500));
        assert!(!req.too_short());
        assert_eq!(ok(Some("3000000"), Some("42")).unwrap(), Some(req));
        assert_eq!(ok(Some("3000000"), Some("43")), Ok(None));
        assert!(matches!(
            ok(Some("0"), None),
            Err(WatchdogEnvError::BadUsec(_))
        ));
        assert!(matches!(
            ok(Some("-5"), None),
            Err(WatchdogEnvError::BadUsec(_))
        ));
        assert!(matches!(
            ok(Some("100"), Some("me")),
            Err(WatchdogEnvError::BadPid(_))
        ));
        assert!(ok(Some("150000"), None).unwrap().unwrap().too_short());
    }

    #[test]
    fn monitor_reports_stall_once_and_recovery() {
        let mut m = HeartbeatMonitor::new(7);
        assert_eq!(m.check(9), Health::Healthy);
        assert_eq!(m.check(9), Health::Stalled { first: true });
        assert_eq!(m.check(9), Health::Stalled { first: false });
        assert_eq!(m.check(10), Health::Recovered);
        assert_eq!(m.check(11), Health::Healthy);
        // A wrapped counter still counts as movement.
        let mut w = HeartbeatMonitor::new(u64::MAX);
        assert_eq!(w.check(0), Health::Healthy);
    }
}
