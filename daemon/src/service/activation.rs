//! Socket activation (`camd.socket`): listening sockets passed in by the service manager.
//!
//! With activation the HTTP port is open before camd starts and stays open across restarts,
//! so a client connecting during a watchdog restart waits in the backlog instead of being
//! refused. The protocol is `sd_listen_fds(3)`: `$LISTEN_PID` names this process,
//! `$LISTEN_FDS` counts descriptors from 3 up, `$LISTEN_FDNAMES` names them
//! (`FileDescriptorName=` in the socket unit).

use std::net::TcpListener;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicBool, Ordering};

use nix::sys::socket::{SockType, getsockopt, sockopt};
use thiserror::Error;

/// The first passed descriptor (`SD_LISTEN_FDS_START`).
pub const LISTEN_FDS_START: RawFd = 3;
/// The `FileDescriptorName=` camd looks for its HTTP socket under.
pub const HTTP_FD_NAME: &str = "http";

#[derive(Debug, Error, PartialEq, Eq)]
pub enum ActivationError {
    #[error("LISTEN_FDS '{0}' is not a descriptor count")]
    BadCount(String),
    #[error("LISTEN_PID '{0}' is not a process id")]
    BadPid(String),
    #[error("passed descriptors were already taken")]
    AlreadyTaken,
    #[error("passed descriptor {fd} ('{name}') is not a listening TCP socket")]
    NotAListener { fd: RawFd, name: String },
}

/// The descriptors the environment describes as passed to `own_pid`, with their names
/// (`"unknown"` where none is given, as systemd does).
pub fn describe(
    pid: Option<&str>,
    count: Option<&str>,
    names: Option<&str>,
    own_pid: u32,
) -> Result<Vec<(RawFd, String)>, ActivationError> {
    let (Some(pid), Some(count)) = (pid, count) else {
        return Ok(Vec::new());
    };
    let target: u32 = pid
        .trim()
        .parse()
        .map_err(|_| ActivationError::BadPid(pid.to_string()))?;
    if target != own_pid {
        return Ok(Vec::new());
    }
    let n: RawFd = count
        .trim()
        .parse()
        .ok()
        .filter(|n| (0..=1024).contains(n))
        .ok_or_else(|| ActivationError::BadCount(count.to_string()))?;
    let mut names = names.unwrap_or("").split(':');
    Ok((0..n)
        .map(|i| {
            let name = names.next().filter(|s| !s.is_empty()).unwrap_or("unknown");
            (LISTEN_FDS_START + i, name.to_string())
        })
        .collect())
}

static TAKEN: AtomicBool = AtomicBool::new(false);

/// Takes ownership of the passed descriptors (once per process; later calls fail).
pub fn take_listen_fds() -> Result<Vec<(OwnedFd, String)>, ActivationError> {
    let described = describe(
        std::env::var("LISTEN_PID").ok().as_deref(),
        std::env::var("LISTEN_FDS").ok().as_deref(),
        std::env::var("LISTEN_FDNAMES").ok().as_deref(),
        std::process::id(),
    )?;
    if described.is_empty() {
        return Ok(Vec::new());
    }
    if TAKEN.swap(true, Ordering::AcqRel) {
        return Err(ActivationError::AlreadyTaken);
    }
    Ok(described
        .into_iter()
        .map(|(fd, name)| {
            // SAFETY: the service manager passed these descriptors to this process (LISTEN_PID
            // matched) and nothing else in camd owns them; TAKEN makes this happen once.
            let owned = unsafe { OwnedFd::from_raw_fd(fd) };
            // Keep them out of any child process, as sd_listen_fds() does.
            let _ = nix::fcntl::fcntl(
                &owned,
                nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
            );
            (owned, name)
        })
        .collect())
}

/// The passed HTTP listener: the descriptor named [`HTTP_FD_NAME`], or the only one passed.
/// Other passed descriptors are closed.
pub fn take_http_listener() -> Result<Option<TcpListener>, ActivationError> {
    let mut fds = take_listen_fds()?;
    let index = match fds.iter().position(|(_, name)| name == HTTP_FD_NAME) {
        Some(i) => i,
        None if fds.len() == 1 => 0,
        None => return Ok(None),
    };
    let (fd, name) = fds.swap_remove(index);
    let listening = getsockopt(&fd, sockopt::AcceptConn).unwrap_or(false);
    let stream = getsockopt(&fd, sockopt::SockType).ok() == Some(SockType::Stream);
    if !(listening && stream) {
        return Err(ActivationError::NotAListener {
            fd: fd.as_raw_fd(),
            name,
        });
    }
    Ok(Some(TcpListener::from(fd)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn describes_fds_for_this_process_only() {
        assert_eq!(describe(None, None, None, 7), Ok(vec![]));
        assert_eq!(describe(Some("8"), Some("1"), None, 7), Ok(vec![]));
        assert_eq!(
            describe(Some("7"), Some("2"), Some("http:"), 7),
            Ok(vec![(3, "http".into()), (4, "unknown".into())])
        );
        assert!(matches!(
            describe(Some("7"), Some("many"), None, 7),
            Err(ActivationError::BadCount(_))
        ));
        assert!(matches!(
            describe(Some("x"), Some("1"), None, 7),
            Err(ActivationError::BadPid(_))
        ));
    }
}
