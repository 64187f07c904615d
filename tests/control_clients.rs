//! The control socket's clients against the real binary: `camctl` (each command, `--json`,
//! an exit code per error class) and the Python example that brackets five exposures and
//! downloads exactly those frames (run as CI runs it).

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};

use serde_json::{Value, json};

use camd::control::client::exit;
use common::control::{ControlRig, call, frame_now};

const CAMCTL: &str = env!("CARGO_BIN_EXE_camctl");

fn camctl(socket: &Path, args: &[&str]) -> Output {
    Command::new(CAMCTL)
        .arg("--socket")
        .arg(socket)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run camctl")
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn code(output: &Output) -> u8 {
    output.status.code().expect("exit code") as u8
}

/// `camctl --json ...`: the JSON line it prints.
fn camctl_json(socket: &Path, args: &[&str]) -> (u8, Value) {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    let output = camctl(socket, &all);
    let text = stdout(&output);
    let value = serde_json::from_str(text.lines().next().unwrap_or("null")).unwrap_or_else(|e| {
        panic!(
            "camctl {args:?}: {e}: {text} / {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    (code(&output), value)
}

#[test]
fn camctl_commands_and_exit_codes() {
    let rig = ControlRig::start(&["--ports", "1", "--fps", "20"], None);
    let socket = rig.socket.as_path();

    let set = camctl(
        socket,
        &["set", "-p", "0", "-f", "+3", "EXPOS=2000", "WOI_WIDTH=1296"],
    );
    assert_eq!(code(&set), exit::OK, "{set:?}");
    let line = stdout(&set);
    let frame: u32 = line
        .trim()
        .strip_prefix("port 0: frame ")
        .and_then(|f| f.split_whitespace().next())
        .and_then(|f| f.parse().ok())
        .unwrap_or_else(|| panic!("set printed {line}"));
    let (status, got) = camctl_json(
        socket,
        &[
            "get",
            "-p",
            "0",
            "-f",
            &frame.to_string(),
            "EXPOS",
            "WOI_WIDTH",
        ],
    );
    assert_eq!(status, exit::OK);
    assert_eq!(got["values"], json!({"EXPOS": 2000, "WOI_WIDTH": 1296}));
    let text = stdout(&camctl(socket, &["get", "-p", "0", "EXPOS"]));
    assert!(text.lines().any(|l| l.starts_with("EXPOS=")), "{text}");

    let (status, waited) = camctl_json(socket, &["wait", "-p", "0", &format!("{}", frame + 2)]);
    assert_eq!(status, exit::OK);
    assert!(waited["frame"].as_u64().unwrap() >= (frame + 2) as u64);
    let text = stdout(&camctl(socket, &["wait", "-p", "0", "+2"]));
    assert!(text.starts_with("frame "), "{text}");

    // Past values from the past ring: the frame was exposed as set.
    let (_, past) = camctl_json(socket, &["get", "-f", &frame.to_string(), "EXPOS"]);
    assert_eq!(past["values"]["EXPOS"], 2000);
    assert!(past["timestamp_us"].as_u64().is_some());

    // watch: consecutive frame events.
    let watch = camctl(socket, &["--json", "watch", "--count", "3", "EXPOS"]);
    assert_eq!(code(&watch), exit::OK);
    let frames: Vec<u64> = stdout(&watch)
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|e| e["event"] == "frame")
        .map(|e| e["frame"].as_u64().unwrap())
        .collect();
    assert_eq!(frames.len(), 3);
    assert!(frames.windows(2).all(|w| w[1] == w[0] + 1), "{frames:?}");

    let params = stdout(&camctl(socket, &["params"]));
    assert!(params.lines().any(|l| l.starts_with("EXPOS")), "{params}");
    let (_, status_json) = camctl_json(socket, &["status"]);
    assert_eq!(status_json["camera"]["backend"], "sim");

    // One exit code per error class, the error on stderr (and as JSON with --json).
    let now = frame_now(&mut rig.client(), 0).to_string();
    let cases: [(&[&str], u8); 9] = [
        (&["set", "NOPE=1"], exit::UNKNOWN_PARAMETER),
        (&["set", "EXPOS=0"], exit::INVALID_VALUE),
        (&["set", "SENSOR=1"], exit::INVALID_VALUE),
        (&["set", "-f", &now, "EXPOS=1000"], exit::TOO_LATE),
        (&["set", "-f", "+5000000", "EXPOS=1000"], exit::TOO_EARLY),
        (&["set", "-p", "3", "EXPOS=1000"], exit::NOT_AVAILABLE),
        (&["set", "EXPOS=lots"], exit::BAD_REQUEST),
        (&["get", "-f", "soon", "EXPOS"], exit::BAD_REQUEST),
        (&["wait", "+100000", "--timeout-ms", "1"], exit::TIMEOUT),
    ];
    for (args, expected) in cases {
        let output = camctl(socket, args);
        assert_eq!(code(&output), expected, "camctl {args:?}: {output:?}");
        assert!(
            String::from_utf8_lossy(&output.stderr).contains("camctl: error:"),
            "{output:?}"
        );
    }
    let (status, body) = camctl_json(socket, &["set", "-f", &now, "EXPOS=1000"]);
    assert_eq!(status, exit::TOO_LATE);
    assert_eq!(body["error"], "too_late");
    assert!(body["earliest"].as_u64().is_some());
    let missing = camctl(&rig.dir.path().join("nobody.sock"), &["status"]);
    assert_eq!(code(&missing), exit::CONNECTION);
    let usage = camctl(socket, &["set"]);
    assert_eq!(code(&usage), exit::USAGE);
}

#[test]
fn the_python_bracket_example_downloads_exactly_its_frames() {
    let fps = common::sim_fps(10.0).to_string();
    let rig = ControlRig::start(&["--ports", "1", "--fps", &fps], None);
    let example =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../clients/python/examples/bracket.py");
    let out = rig.dir.path().join("bracket");
    let output = Command::new("python3")
        .arg(&example)
        .arg("--socket")
        .arg(&rig.socket)
        .arg("--http")
        .arg(format!("http://{}", rig.camd.addr))
        .arg("--out")
        .arg(&out)
        .arg("--json")
        // Each bracket needs all five frames compressed; on an overloaded machine the simulated
        // compressor skips some, so allow more attempts than the example's default.
        .args(["--rounds", "10"])
        .stdin(Stdio::null())
        .output()
        .expect("python3 runs (scripts/install-test-deps.sh)");
    let text = stdout(&output);
    assert!(
        output.status.success(),
        "bracket.py: {text} / {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let result: Value = serde_json::from_str(text.trim()).expect("JSON result");
    let frames = result["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 5);
    let asked = [1000u64, 2000, 4000, 8000, 16000];
    let first = frames[0]["frame"].as_u64().unwrap();
    let mut client = rig.client();
    for (i, entry) in frames.iter().enumerate() {
        let frame = entry["frame"].as_u64().unwrap();
        assert_eq!(frame, first + i as u64, "consecutive frames");
        assert_eq!(entry["asked_us"].as_u64(), Some(asked[i]));
        let file = entry["file"].as_str().unwrap();
        let jpeg = std::fs::read(file).expect("the downloaded frame");
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        // The simulated sensor agrees with the metadata the script checked.
        let sensor = rig
            .http_get(&format!("/api/v1/sim/captured?port=0&frame={frame}"))
            .json();
        let row_us = sensor["row_time_ns"].as_f64().unwrap() / 1000.0;
        let exposed = sensor["exposure_us"].as_f64().unwrap();
        assert!(
            (exposed - asked[i] as f64).abs() <= row_us / 2.0 + 0.01,
            "frame {frame}: sensor {exposed} µs for {} µs",
            asked[i]
        );
    }
    // "Just this frame": the frame after the bracket is back to the exposure before it.
    let after = call(
        &mut client,
        "get",
        json!({"port": 0, "frame": first + 5, "names": ["EXPOS"]}),
    );
    let before = call(
        &mut client,
        "get",
        json!({"port": 0, "frame": first - 1, "names": ["EXPOS"]}),
    );
    assert_eq!(after["values"], before["values"]);
}
