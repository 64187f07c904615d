//! Deliberate fault injection for the simulator, so tests can prove the watchdog works.
//!
//! `CAMD_SIM_FAULT=stall-frame-thread-after-ms:500` makes the frame thread stop doing work
//! (and stop bumping its heartbeat) 500 ms after it starts, as a thread stuck in a driver
//! would, while still honouring a stop request so the daemon can be shut down cleanly.
//!
//! Never active on hardware: `main` reads the variable only for the simulation backend, and
//! [`crate::camera::FrameThread`] drops any fault when its hardware is not the simulator.

use std::time::Duration;

use thiserror::Error;

/// The environment variable that selects a fault.
pub const SIM_FAULT_ENV: &str = "CAMD_SIM_FAULT";

const STALL_FRAME_THREAD_AFTER_MS: &str = "stall-frame-thread-after-ms:";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimFault {
    /// The frame thread stalls this long after it starts.
    StallFrameThreadAfter(Duration),
}

#[derive(Debug, Error, PartialEq, Eq)]
#[error(
    "{SIM_FAULT_ENV}='{0}' is not a known fault (supported: {STALL_FRAME_THREAD_AFTER_MS}<milliseconds>)"
)]
pub struct UnknownFault(pub String);

impl std::str::FromStr for SimFault {
    type Err = UnknownFault;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        text.strip_prefix(STALL_FRAME_THREAD_AFTER_MS)
            .and_then(|ms| ms.parse::<u64>().ok())
            .map(|ms| SimFault::StallFrameThreadAfter(Duration::from_millis(ms)))
            .ok_or_else(|| UnknownFault(text.to_string()))
    }
}

impl SimFault {
    /// The fault `$CAMD_SIM_FAULT` selects, if any.
    pub fn from_env() -> Result<Option<Self>, UnknownFault> {
        match std::env::var(SIM_FAULT_ENV) {
            Ok(text) if !text.is_empty() => text.parse().map(Some),
            Ok(_) | Err(std::env::VarError::NotPresent) => Ok(None),
            Err(std::env::VarError::NotUnicode(text)) => {
                Err(UnknownFault(text.to_string_lossy().into_owned()))
            }
        }
    }
}

/// The fault to inject for a daemon running on `backend`: `$CAMD_SIM_FAULT` for the
/// simulator; on hardware always none (a set variable is reported and ignored).
pub fn for_backend(backend: crate::hw::BackendKind) -> Result<Option<SimFault>, UnknownFault> {
    match backend {
        crate::hw::BackendKind::Sim => SimFault::from_env(),
        crate::hw::BackendKind::Hw => {
            if std::env::var_os(SIM_FAULT_ENV).is_some() {
                tracing::warn!("{SIM_FAULT_ENV} is ignored on camera hardware");
            }
            Ok(None)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_stall_fault_and_rejects_others() {
        assert_eq!(
            "stall-frame-thread-after-ms:500".parse(),
            Ok(SimFault::StallFrameThreadAfter(Duration::from_millis(500)))
        );
        for bad in [
            "stall-frame-thread-after-ms:",
            "stall-frame-thread-after-ms:-1",
            "crash",
        ] {
            let err = bad.parse::<SimFault>().unwrap_err();
            assert!(err.to_string().contains(SIM_FAULT_ENV), "{err}");
        }
    }
}
