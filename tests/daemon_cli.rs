//! The real `camd` binary: status over HTTP, frame rate, clean shutdown on signals, and
//! one-line errors for bad command lines, bad configs, a busy port and missing hardware.

mod common;

use std::io::Write;
use std::net::TcpListener;
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;

fn frames(status: &serde_json::Value) -> Vec<u64> {
    status["port_status"]
        .as_array()
        .expect("port_status")
        .iter()
        .map(|p| p["frame"].as_u64().expect("frame"))
        .collect()
}

#[test]
fn status_shows_frames_advancing_at_the_configured_rate_and_sigterm_exits_zero() {
    let camd = common::start(&["--sim", "--fps", "30"]);
    let first = common::get(camd.addr, "/api/v1/status");
    let t0 = Instant::now();
    assert_eq!(first.status, 200);
    assert_eq!(first.header("content-type"), Some("application/json"));
    let status = first.json();
    assert_eq!(status["backend"], "sim");
    assert_eq!(status["ports"], 4);
    assert!(status["uptime_s"].as_f64().unwrap() >= 0.0);
    assert!(status["missed_irqs"].as_u64().is_some());
    let before = frames(&status);
    assert_eq!(before.len(), 4);

    // A rate needs an interval: measure frames over two seconds of wall time.
    std::thread::sleep(Duration::from_secs(2));
    let after_status = common::get(camd.addr, "/api/v1/status").json();
    let elapsed = t0.elapsed().as_secs_f64();
    let after = frames(&after_status);
    for port in 0..4 {
        let rate = (after[port] - before[port]) as f64 / elapsed;
        assert!(
            (22.5..=37.5).contains(&rate),
            "port {port}: {rate:.1} fps, configured 30"
        );
        let measured = after_status["port_status"][port]["fps"].as_f64().unwrap();
        assert!((22.5..=37.5).contains(&measured), "reported fps {measured}");
    }
    let started = Instant::now();
    let exit = camd.terminate();
    assert_eq!(exit.code(), Some(0), "clean exit on SIGTERM");
    eprintln!("shutdown took {:?}", started.elapsed());
}

#[test]
fn sigint_exits_zero_and_unknown_paths_get_json_404() {
    let mut camd = common::start(&["--ports", "2", "--fps", "50"]);
    let status = common::get(camd.addr, "/api/v1/status").json();
    assert_eq!(status["ports"], 2);
    let missing = common::get(camd.addr, "/api/v1/nothing-here");
    assert_eq!(missing.status, 404);
    assert_eq!(missing.json()["error"], "not_found");
    let wrong_method = common::http(camd.addr, "DELETE", "/api/v1/status", None);
    assert_eq!(wrong_method.status, 405);
    camd.signal(Signal::SIGINT);
    assert_eq!(camd.wait_exit(common::PATIENCE).code(), Some(0));
}

/// A start-up failure: non-zero exit, exactly one line on stderr, no panic or backtrace.
fn assert_one_line_failure(args: &[&str], expect: &str) {
    let (code, stderr) = common::run_to_exit(args);
    assert!(matches!(code, Some(c) if c != 0), "{args:?}: exit {code:?}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: stderr was {stderr:?}");
    assert!(lines[0].starts_with("camd: "), "{stderr}");
    assert!(
        lines[0].contains(expect),
        "{args:?}: {stderr:?} lacks {expect:?}"
    );
    assert!(!stderr.contains("panicked") && !stderr.contains("backtrace"));
}

fn config_file(text: &str) -> tempfile::NamedTempFile {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(text.as_bytes()).unwrap();
    file
}

#[test]
fn bad_command_lines_fail_with_one_line() {
    assert_one_line_failure(&["--frobnicate"], "--frobnicate");
    assert_one_line_failure(&["--ports", "7"], "7");
    assert_one_line_failure(&["--fps", "fast"], "fast");
    assert_one_line_failure(&["--fps", "0"], "fps");
    assert_one_line_failure(&["--sim", "--hw"], "--hw");
    assert_one_line_failure(&["--http", "nowhere"], "nowhere");
    assert_one_line_failure(&["--log-level", "[[["], "log level");
    assert_one_line_failure(
        &["--config", "/nonexistent/camd.toml"],
        "/nonexistent/camd.toml",
    );
}

#[test]
fn bad_configs_fail_with_one_line() {
    let malformed = config_file("[daemon\nports = 4\n");
    assert_one_line_failure(&["--config", malformed.path().to_str().unwrap()], "line 1");
    let unknown = config_file("[daemon]\nports = 4\nturbo = true\n");
    assert_one_line_failure(&["--config", unknown.path().to_str().unwrap()], "turbo");
    let wrong_type = config_file("[daemon]\nfps = \"thirty\"\n");
    assert_one_line_failure(&["--config", wrong_type.path().to_str().unwrap()], "line 2");
    let unknown_section = config_file("[camera]\nports = 4\n");
    assert_one_line_failure(
        &["--config", unknown_section.path().to_str().unwrap()],
        "camera",
    );
}

/// `[params]` sets every port's start-up window: the first JPEGs already have it; a bad name
/// refuses to start.
#[test]
fn start_up_parameters_from_the_config_file() {
    let config = config_file(
        "[params]\nWOI_LEFT = 656\nWOI_TOP = 488\nWOI_WIDTH = 1280\nWOI_HEIGHT = 960\n",
    );
    let camd = common::start(&["--ports", "2", "--config", config.path().to_str().unwrap()]);
    for port in 0..2 {
        let meta = common::first_frame_meta(camd.addr, port);
        assert_eq!(
            (meta["width"].as_u64(), meta["height"].as_u64()),
            (Some(320), Some(240)),
            "{meta}"
        );
    }
    camd.terminate();
    let bad = config_file("[params]\nWOI_WIDE = 1280\n");
    assert_one_line_failure(&["--config", bad.path().to_str().unwrap()], "WOI_WIDE");
}

#[test]
fn busy_http_port_fails_with_one_line() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    assert_one_line_failure(&["--sim", "--http", &addr], "cannot listen on");
}

#[test]
fn missing_uio_device_fails_with_one_line() {
    let config = config_file(
        "[hw]\nregs = { uio = \"/dev/uio-camd-test-missing\", map = 0 }\nframe_irq = [\"/dev/uio-camd-test-missing\"]\n",
    );
    assert_one_line_failure(
        &["--config", config.path().to_str().unwrap()],
        "/dev/uio-camd-test-missing does not exist",
    );
    // --hw without any [hw] section says what is missing.
    assert_one_line_failure(&["--hw"], "[hw]");
}

#[test]
fn help_and_version_exit_zero() {
    let (code, _) = common::run_to_exit(&["--help"]);
    assert_eq!(code, Some(0));
    let output = std::process::Command::new(common::CAMD)
        .arg("--help")
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&output.stdout);
    for flag in [
        "--sim",
        "--hw",
        "--config",
        "--http",
        "--control",
        "--ports",
        "--fps",
        "--log-format",
    ] {
        assert!(help.contains(flag), "--help lacks {flag}");
    }
    let (code, _) = common::run_to_exit(&["--version"]);
    assert_eq!(code, Some(0));
}

/// docs/framepars.md shows the parameter table exactly as `camd params --markdown` prints it.
#[test]
fn parameter_table_in_docs_matches_the_binary() {
    let output = std::process::Command::new(common::CAMD)
        .args(["params", "--markdown"])
        .output()
        .expect("run camd params");
    assert!(output.status.success());
    let table = String::from_utf8(output.stdout).expect("utf-8");
    let docs =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/framepars.md"))
            .expect("read docs/framepars.md");
    assert!(
        docs.contains(table.trim_end()),
        "docs/framepars.md is out of date: paste `camd params --markdown` under \"The parameter table\""
    );
}
