//! sd_notify client: state messages to the service manager over `$NOTIFY_SOCKET`.
//!
//! Hand-written on [`UnixDatagram`] rather than taken from a crate: the protocol is one
//! datagram of `KEY=VALUE` lines to a path or abstract (`@name`) socket, and owning the ~80
//! lines keeps the armv7 build, `Cargo.lock` and the Yocto crate list unchanged, and lets the
//! watchdog send without ever blocking (a full socket drops a message instead of stalling the
//! daemon; the next ping follows one period later).

use std::ffi::OsStr;
use std::io::ErrorKind;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};

use thiserror::Error;

/// The variable the service manager sets for `Type=notify` services.
pub const NOTIFY_SOCKET_ENV: &str = "NOTIFY_SOCKET";

#[derive(Debug, Error)]
pub enum NotifyError {
    #[error("NOTIFY_SOCKET '{0}' is neither an absolute path nor an abstract '@name' socket")]
    UnsupportedAddress(String),
    #[error("NOTIFY_SOCKET '{address}': {source}")]
    Address {
        address: String,
        source: std::io::Error,
    },
    #[error("cannot create the notification socket: {0}")]
    Socket(std::io::Error),
    #[error("notification '{state}' to {address}: {source}")]
    Send {
        state: String,
        address: String,
        source: std::io::Error,
    },
}

/// A connection-less sender of notifications to one service-manager socket.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    address: SocketAddr,
    display: String,
}

/// What one [`Notifier::notify`] call achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    Sent,
    /// The receiver's queue was full; the message was dropped rather than block the caller.
    Dropped,
}

impl Notifier {
    /// The notifier for `$NOTIFY_SOCKET`, or `None` when the daemon was not started by a
    /// service manager that wants notifications.
    pub fn from_env() -> Result<Option<Self>, NotifyError> {
        match std::env::var_os(NOTIFY_SOCKET_ENV) {
            Some(address) if !address.is_empty() => Self::connect(&address).map(Some),
            _ => Ok(None),
        }
    }

    /// A notifier for `address` in `$NOTIFY_SOCKET` syntax: `/path` or `@abstract-name`.
    pub fn connect(address: &OsStr) -> Result<Self, NotifyError> {
        let display = address.to_string_lossy().into_owned();
        let bytes = address.as_bytes();
        let address = match bytes.first() {
            Some(b'/') => SocketAddr::from_pathname(address),
            Some(b'@') => abstract_address(&bytes[1..]),
            _ => return Err(NotifyError::UnsupportedAddress(display)),
        }
        .map_err(|source| NotifyError::Address {
            address: display.clone(),
            source,
        })?;
        let socket = UnixDatagram::unbound().map_err(NotifyError::Socket)?;
        socket.set_nonblocking(true).map_err(NotifyError::Socket)?;
        Ok(Notifier {
            socket,
            address,
            display,
        })
    }

    /// Sends one state message (newline-separated `KEY=VALUE` assignments).
    pub fn notify(&self, state: &str) -> Result<Delivery, NotifyError> {
        match self.socket.send_to_addr(state.as_bytes(), &self.address) {
            Ok(_) => Ok(Delivery::Sent),
            Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(Delivery::Dropped),
            Err(source) => Err(NotifyError::Send {
                state: state.replace('\n', "\\n"),
                address: self.display.clone(),
                source,
            }),
        }
    }

    /// `READY=1` with a status line: start-up is complete.
    pub fn ready(&self, status: &str) -> Result<Delivery, NotifyError> {
        self.notify(&format!("READY=1\nSTATUS={}", one_line(status)))
    }

    /// `STOPPING=1`: the daemon has begun its orderly shutdown.
    pub fn stopping(&self) -> Result<Delivery, NotifyError> {
        self.notify("STOPPING=1\nSTATUS=shutting down")
    }

    /// `WATCHDOG=1`: the keep-alive ping of `WatchdogSec=`.
    pub fn watchdog(&self) -> Result<Delivery, NotifyError> {
        self.notify("WATCHDOG=1")
    }

    /// `STATUS=...`: free-form text shown by `systemctl status`.
    pub fn status(&self, status: &str) -> Result<Delivery, NotifyError> {
        self.notify(&format!("STATUS={}", one_line(status)))
    }

    /// The address as given in `$NOTIFY_SOCKET`.
    pub fn address(&self) -> &str {
        &self.display
    }
}

/// An abstract socket address (Linux): `@name` in `$NOTIFY_SOCKET`, a leading NUL on the wire.
fn abstract_address(name: &[u8]) -> std::io::Result<SocketAddr> {
    use std::os::linux::net::SocketAddrExt;
    SocketAddr::from_abstract_name(name)
}

/// A status value must not contain a newline: it would start a new assignment.
fn one_line(text: &str) -> String {
    text.replace(['\n', '\r'], " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_relative_and_unknown_addresses() {
        for address in ["relative/path", "vsock:2:1234", "x"] {
            let err = Notifier::connect(OsStr::new(address)).unwrap_err();
            assert!(
                matches!(err, NotifyError::UnsupportedAddress(_)),
                "{address}: {err}"
            );
        }
    }

    #[test]
    fn status_text_stays_one_assignment() {
        assert_eq!(one_line("a\nb\rc"), "a b c");
    }
}
