//! `GET /metrics` of the running daemon: checked by Prometheus's own `promtool check metrics`,
//! read family by family by the Prometheus project's Python parser, counters that only rise
//! across a run with traffic in between, request counts by route and code (HTTP), op and code
//! (control socket), method and status (RTSP), and the switch that turns the route off.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;

use serde_json::{Value, json};

/// Every family camd serves (with a tile processor, as `--sim` starts one), but for the tile
/// processor's pass time, which appears with the first DSI.
const FAMILIES: [&str; 29] = [
    "camd_http_requests",
    "camd_port_frame",
    "camd_port_fps",
    "camd_port_missed_irqs",
    "camd_port_late_commands",
    "camd_port_frames_compressed",
    "camd_port_compressed_bytes",
    "camd_port_frames_overrun",
    "camd_port_frames_missed",
    "camd_frame_work_seconds",
    "camd_frame_sync_delay_seconds",
    "camd_ae_measured",
    "camd_ae_corrections",
    "camd_ae_refused",
    "camd_ae_level",
    "camd_ae_error_ratio",
    "camd_ae_exposure_seconds",
    "camd_ae_gain",
    "camd_tileproc_dsi",
    "camd_tileproc_skipped",
    "camd_tileproc_errors",
    "camd_server_connections",
    "camd_server_sessions",
    "camd_server_requests",
    "process_resident_memory_bytes",
    "process_cpu_seconds",
    "process_open_fds",
    "process_threads",
    "process_start_time_seconds",
];

/// The families as `prometheus_client.parser` reads them: name → (type, samples).
fn parse_with_python(text: &str) -> BTreeMap<String, Value> {
    let script = r#"
import json, sys
from prometheus_client.parser import text_string_to_metric_families
out = {}
for family in text_string_to_metric_families(sys.stdin.read()):
    out[family.name] = {"type": family.type,
                        "samples": [[s.name, s.labels, s.value] for s in family.samples]}
print(json.dumps(out))
"#;
    let (ok, stdout, stderr) = common::run_bounded(
        "python3",
        &["-c".into(), script.into()],
        Some(text.as_bytes()),
    );
    assert!(ok, "the Python parser rejected /metrics: {stderr}");
    serde_json::from_str(&stdout).expect("parser output")
}

/// `name{labels}` → value of every counter-like sample (counters, histogram buckets and
/// counts), as the parser read them.
fn rising_samples(families: &BTreeMap<String, Value>) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    for family in families.values() {
        let kind = family["type"].as_str().unwrap_or("");
        if kind != "counter" && kind != "histogram" {
            continue;
        }
        for sample in family["samples"].as_array().unwrap() {
            let name = sample[0].as_str().unwrap();
            if kind == "histogram" && name.ends_with("_sum") {
                continue;
            }
            out.insert(format!("{name}{}", sample[1]), sample[2].as_f64().unwrap());
        }
    }
    out
}

/// Prometheus's own checker accepts the exposition.
fn promtool_check(text: &str) {
    let (ok, stdout, stderr) = common::run_bounded(
        "promtool",
        &["check".into(), "metrics".into()],
        Some(text.as_bytes()),
    );
    assert!(ok, "promtool check metrics: {stdout}{stderr}");
}

fn scrape(addr: std::net::SocketAddr) -> String {
    let reply = common::get(addr, "/metrics");
    assert_eq!(reply.status, 200);
    assert_eq!(
        reply.header("content-type"),
        Some("text/plain; version=0.0.4; charset=utf-8")
    );
    String::from_utf8(reply.body).expect("utf-8")
}

fn requests(families: &BTreeMap<String, Value>, route: &str, code: &str) -> f64 {
    families["camd_http_requests"]["samples"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s[1]["route"] == route && s[1]["code"] == code)
        .map_or(0.0, |s| s[2].as_f64().unwrap())
}

#[test]
fn metrics_pass_promtool_parse_in_python_and_counters_only_rise() {
    // The defaults natively; under qemu the small window the emulated camera keeps up with.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("camd.toml");
    std::fs::write(&config, common::LIVE_TILEPROC_CONFIG).unwrap();
    let camd = common::start(&["--sim", "--config", config.to_str().unwrap()]);
    // A frame compressed (waited for), so that the image path's counters have moved.
    common::first_frame_meta(camd.addr, 0);
    let first = scrape(camd.addr);
    promtool_check(&first);
    let before = parse_with_python(&first);
    for name in FAMILIES {
        assert!(
            before.contains_key(name),
            "family {name} missing: {:?}",
            before.keys()
        );
    }
    if let Some(pass) = before.get("camd_tileproc_pass_seconds") {
        assert_eq!(pass["type"], "gauge");
    }
    assert_eq!(before["camd_frame_work_seconds"]["type"], "histogram");
    assert_eq!(before["camd_port_missed_irqs"]["type"], "counter");

    // Traffic: images, a refused write, unknown paths.
    for _ in 0..20 {
        assert_eq!(common::get(camd.addr, "/ports/0/img").status, 200);
    }
    for _ in 0..3 {
        assert_eq!(common::get(camd.addr, "/no/such/thing").status, 404);
    }
    // Port 0 compresses at least one more frame: a later frame is served once it is indexed
    // (the compressor may skip one on a loaded machine: then the one after).
    let newest = common::get(camd.addr, "/ports/0/meta").json()["frame"]
        .as_u64()
        .expect("a newest frame");
    assert!(
        (newest + 1..newest + 8).any(|f| common::get(
            camd.addr,
            &format!("/ports/0/img?frame={f}")
        )
        .status
            == 200),
        "no frame after {newest} was served"
    );
    let second = scrape(camd.addr);
    promtool_check(&second);
    let after = parse_with_python(&second);
    let (then, now) = (rising_samples(&before), rising_samples(&after));
    for (sample, value) in &then {
        let later = now
            .get(sample)
            .unwrap_or_else(|| panic!("{sample} disappeared"));
        assert!(later >= value, "{sample} fell from {value} to {later}");
    }
    // Every server's connections are there: HTTP's own, the control socket's, RTSP's.
    let mut servers: Vec<&str> = after["camd_server_connections"]["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[1]["server"].as_str().unwrap())
        .collect();
    servers.sort();
    assert_eq!(servers, ["control", "http", "rtsp"]);
    let images =
        requests(&after, "/ports/{p}/img", "200") - requests(&before, "/ports/{p}/img", "200");
    assert!(images >= 20.0, "{images} image requests counted");
    assert!(requests(&after, "other", "404") >= 3.0);
    // Frames went on: the compressed-frame counters rose.
    let frames = |f: &BTreeMap<String, f64>| f["camd_port_frames_compressed_total{\"port\":\"0\"}"];
    assert!(
        frames(&now) > frames(&then),
        "{} → {}",
        frames(&then),
        frames(&now)
    );
    let _ = camd.terminate();
}

/// The count of `family`'s sample whose labels are `labels` (0 if there is none yet).
fn sample(families: &BTreeMap<String, Value>, family: &str, labels: &[(&str, &str)]) -> f64 {
    let Some(found) = families.get(family) else {
        return 0.0;
    };
    found["samples"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| labels.iter().all(|(name, value)| s[1][*name] == *value))
        .map_or(0.0, |s| s[2].as_f64().unwrap())
}

/// Sends one RTSP request and reads its answer's status line (the headers follow; no body).
fn rtsp_status(addr: std::net::SocketAddr, request: &str) -> u16 {
    let mut stream = TcpStream::connect(addr).expect("connect to RTSP");
    stream.set_read_timeout(Some(common::PATIENCE)).unwrap();
    stream.write_all(request.as_bytes()).expect("send");
    let mut line = String::new();
    BufReader::new(stream)
        .read_line(&mut line)
        .expect("status line");
    line.split(' ')
        .nth(1)
        .and_then(|code| code.parse().ok())
        .unwrap_or_else(|| panic!("no status in {line:?}"))
}

#[test]
fn control_and_rtsp_requests_are_counted_by_op_and_code_and_by_method_and_status() {
    let rig = common::control::ControlRig::start(&[], Some(common::LIVE_TILEPROC_CONFIG));
    let rtsp = rig.camd.rtsp.expect("the RTSP server runs");
    let before = parse_with_python(&scrape(rig.camd.addr));

    // Control: two good requests, a refused set, a line that is not a request.
    let mut client = rig.client();
    common::control::call(&mut client, "status", json!({}));
    common::control::call(&mut client, "params", json!({}));
    common::control::call_err(
        &mut client,
        "set",
        json!({"port": 0, "frame": "+2", "params": {"NO_SUCH_PARAM": 1}}),
        "unknown_parameter",
    );
    client.send_raw(b"not json\n").unwrap();
    let refused = client.next_message().unwrap();
    assert_eq!(refused["error"], "invalid_json", "{refused}");
    // RTSP: OPTIONS, a DESCRIBE of a port that does not exist, a method camd does not know.
    let url = format!("rtsp://{rtsp}/ports/0");
    assert_eq!(
        rtsp_status(rtsp, &format!("OPTIONS {url} RTSP/1.0\r\nCSeq: 1\r\n\r\n")),
        200
    );
    let missing = format!("rtsp://{rtsp}/ports/9");
    assert_eq!(
        rtsp_status(
            rtsp,
            &format!("DESCRIBE {missing} RTSP/1.0\r\nCSeq: 2\r\n\r\n")
        ),
        404
    );
    assert_eq!(
        rtsp_status(rtsp, &format!("FROB {url} RTSP/1.0\r\nCSeq: 3\r\n\r\n")),
        501
    );

    let second = scrape(rig.camd.addr);
    promtool_check(&second);
    let after = parse_with_python(&second);
    let rose = |family: &str, labels: &[(&str, &str)]| {
        sample(&after, family, labels) - sample(&before, family, labels)
    };
    let control = "camd_control_requests";
    assert_eq!(rose(control, &[("op", "status"), ("code", "ok")]), 1.0);
    assert_eq!(rose(control, &[("op", "params"), ("code", "ok")]), 1.0);
    assert_eq!(
        rose(control, &[("op", "set"), ("code", "unknown_parameter")]),
        1.0
    );
    assert_eq!(
        rose(control, &[("op", "invalid"), ("code", "invalid_json")]),
        1.0
    );
    let rtsp_family = "camd_rtsp_requests";
    assert_eq!(
        rose(rtsp_family, &[("method", "OPTIONS"), ("status", "200")]),
        1.0
    );
    assert_eq!(
        rose(rtsp_family, &[("method", "DESCRIBE"), ("status", "404")]),
        1.0
    );
    assert_eq!(
        rose(rtsp_family, &[("method", "other"), ("status", "501")]),
        1.0
    );
    // The per-server totals are the sums of the breakdowns.
    for (server, family) in [("control", control), ("rtsp", rtsp_family)] {
        let total = sample(&after, "camd_server_requests", &[("server", server)]);
        let parts: f64 = after[family]["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s[2].as_f64().unwrap())
            .sum();
        assert_eq!(total, parts, "{server}");
    }
}

#[test]
fn metrics_can_be_turned_off() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("camd.toml");
    std::fs::write(&config, "[http]\nmetrics = false\n").unwrap();
    let camd = common::start(&["--sim", "--config", config.to_str().unwrap()]);
    let reply = common::get(camd.addr, "/metrics");
    assert_eq!(reply.status, 404);
    let _ = camd.terminate();
}
