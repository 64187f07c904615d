//! Helpers for tests of the control socket: camd started with its socket in a temporary
//! directory (and an optional config file), clients connected to it, and event-driven polling
//! (each poll waits for a frame, never for a fixed time).

use std::path::PathBuf;
use std::time::Instant;

use serde_json::{Value, json};

use super::{Camd, PATIENCE};
use camd::control::client::{Client, ClientError};

pub struct ControlRig {
    pub camd: Camd,
    pub socket: PathBuf,
    pub dir: tempfile::TempDir,
}

impl ControlRig {
    /// camd in simulation with `args`, its control socket in a fresh directory and, if given,
    /// `config` as its configuration file.
    pub fn start(args: &[&str], config: Option<&str>) -> ControlRig {
        let dir = tempfile::tempdir().expect("temporary directory");
        let socket = dir.path().join("control.sock");
        let config_path = dir.path().join("camd.toml");
        let mut all: Vec<String> = vec![
            "--sim".into(),
            "--control".into(),
            socket.display().to_string(),
        ];
        if let Some(text) = config {
            std::fs::write(&config_path, text).expect("write config");
            all.push("--config".into());
            all.push(config_path.display().to_string());
        }
        all.extend(args.iter().map(|a| a.to_string()));
        let refs: Vec<&str> = all.iter().map(String::as_str).collect();
        let camd = super::start(&refs);
        ControlRig { camd, socket, dir }
    }

    /// A connected client whose reads give up after [`PATIENCE`].
    pub fn client(&self) -> Client {
        let client = Client::connect_unix(&self.socket).expect("connect to the control socket");
        client
            .set_read_timeout(Some(PATIENCE))
            .expect("read timeout");
        client
    }

    pub fn http_get(&self, path: &str) -> super::HttpReply {
        super::get(self.camd.addr, path)
    }
}

impl Drop for ControlRig {
    /// A failing test shows what camd logged.
    fn drop(&mut self) {
        if std::thread::panicking() {
            while let Ok(line) = self.camd.log.try_recv() {
                eprintln!("camd: {line}");
            }
            if let Ok(Some(status)) = self.camd.child.try_wait() {
                eprintln!("camd exited: {status}");
            }
        }
    }
}

/// The simulated sensor's record of a frame of `port` (`/api/v1/sim/captured`).
pub fn captured(rig: &ControlRig, port: usize, frame: u32) -> Value {
    let reply = rig.http_get(&format!("/api/v1/sim/captured?port={port}&frame={frame}"));
    assert_eq!(
        reply.status,
        200,
        "{}",
        String::from_utf8_lossy(&reply.body)
    );
    reply.json()
}

/// A request that must succeed.
pub fn call(client: &mut Client, op: &str, fields: Value) -> Value {
    match client.call(op, fields.clone()) {
        Ok(result) => result,
        Err(e) => panic!("{op} {fields}: {e}"),
    }
}

/// A request that must fail with `code`; returns the error body.
pub fn call_err(client: &mut Client, op: &str, fields: Value, code: &str) -> Value {
    match client.call(op, fields.clone()) {
        Ok(result) => panic!("{op} {fields}: expected {code}, got {result}"),
        Err(ClientError::Daemon {
            code: got, body, ..
        }) => {
            assert_eq!(got, code, "{op} {fields}: {body}");
            body
        }
        Err(e) => panic!("{op} {fields}: expected {code}, got {e}"),
    }
}

/// The current frame of `port`.
pub fn frame_now(client: &mut Client, port: usize) -> u32 {
    call(client, "get", json!({"port": port, "names": ["EXPOS"]}))["frame"]
        .as_u64()
        .expect("frame") as u32
}

/// Polls `probe` once per frame (a `wait +1` between polls) until it returns `Some`, within
/// [`PATIENCE`].
pub fn poll_per_frame<T>(
    client: &mut Client,
    what: &str,
    mut probe: impl FnMut(&mut Client) -> Option<T>,
) -> T {
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Some(found) = probe(client) {
            return found;
        }
        assert!(Instant::now() < deadline, "gave up waiting for {what}");
        call(client, "wait", json!({"port": 0, "frame": "+1"}));
    }
}
