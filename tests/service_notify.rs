//! The sd_notify client against real datagram sockets: path and abstract addresses, the
//! message formats systemd parses, and never blocking on a full socket.

use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

use camd::service::notify::{Delivery, Notifier, NotifyError};

const PATIENCE: Duration = Duration::from_secs(60);

fn receive(socket: &UnixDatagram) -> String {
    let mut buf = [0u8; 4096];
    let n = socket.recv(&mut buf).expect("a notification");
    String::from_utf8(buf[..n].to_vec()).unwrap()
}

#[test]
fn path_socket_receives_each_state_as_one_datagram() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify");
    let manager = UnixDatagram::bind(&path).unwrap();
    manager.set_read_timeout(Some(PATIENCE)).unwrap();
    let notifier = Notifier::connect(path.as_os_str()).unwrap();
    assert_eq!(notifier.address(), path.to_str().unwrap());

    assert_eq!(
        notifier.ready("sim backend\nsecond line").unwrap(),
        Delivery::Sent
    );
    assert_eq!(receive(&manager), "READY=1\nSTATUS=sim backend second line");
    notifier.watchdog().unwrap();
    assert_eq!(receive(&manager), "WATCHDOG=1");
    notifier.status("busy").unwrap();
    assert_eq!(receive(&manager), "STATUS=busy");
    notifier.stopping().unwrap();
    assert_eq!(receive(&manager), "STOPPING=1\nSTATUS=shutting down");
}

#[test]
fn abstract_socket_is_addressed_with_at_sign() {
    let name = format!("camd-test-notify-{}", std::process::id());
    let manager =
        UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap()).unwrap();
    manager.set_read_timeout(Some(PATIENCE)).unwrap();
    let notifier = Notifier::connect(format!("@{name}").as_ref()).unwrap();
    notifier.ready("up").unwrap();
    assert_eq!(receive(&manager), "READY=1\nSTATUS=up");
}

#[test]
fn a_full_socket_drops_instead_of_blocking_and_a_missing_one_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("never-read");
    let _manager = UnixDatagram::bind(&path).unwrap();
    let notifier = Notifier::connect(path.as_os_str()).unwrap();
    // The receiver never reads; its queue fills within a few hundred datagrams.
    let dropped = (0..100_000).find_map(|_| match notifier.watchdog() {
        Ok(Delivery::Dropped) => Some(()),
        Ok(Delivery::Sent) => None,
        Err(e) => panic!("unexpected error on a full socket: {e}"),
    });
    assert!(dropped.is_some(), "the socket never reported full");

    let gone = Notifier::connect(dir.path().join("no-such-socket").as_os_str()).unwrap();
    match gone.watchdog() {
        Err(NotifyError::Send { state, .. }) => assert_eq!(state, "WATCHDOG=1"),
        other => panic!("expected a send error, got {other:?}"),
    }
}
