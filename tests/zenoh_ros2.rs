//! camd on Zenoh against the ecosystem's own clients: Python's `eclipse-zenoh` subscribes to
//! the exact rmw_zenoh keys and rosbags decodes every message (tests/ros2/zenoh_check.py), in
//! both topologies — camd a client of a router, and camd a peer with explicit endpoints;
//! control over Zenoh lands an exposure bracket frame-exactly (tests/ros2/zenoh_control.py,
//! checked in the simulated sensor's record); a subscriber that stops reading holds up
//! neither the frames, nor HTTP, nor RTSP.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};

use common::control::{ControlRig, call, captured, frame_now};
use common::mjpeg::{Dechunk, read_part};
use common::{PATIENCE, get};
use serde_json::{Value, json};

const TOKEN: &str = "zenoh-test-token-0123456789";

fn script(name: &str) -> String {
    format!("{}/../tests/ros2/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// camd's frame rate in these tests: low enough that the frames a subscriber received are
/// still in the ring when it asks HTTP for them.
fn fps() -> String {
    common::sim_fps(10.0).to_string()
}

/// camd with `[zenoh]` as given (and the control token).
fn camd_with(zenoh: &str, args: &[&str]) -> ControlRig {
    let config = format!(
        "{}\n[control]\ntoken = \"{TOKEN}\"\n[zenoh]\n{zenoh}\n",
        common::LIVE_TILEPROC_CONFIG
    );
    let fps = fps();
    let mut all = vec!["--fps", fps.as_str()];
    all.extend_from_slice(args);
    ControlRig::start(&all, Some(&config))
}

/// A peer's Zenoh id: its session is open once camd listens.
fn session_opened(rig: &ControlRig) -> String {
    let status = get(rig.camd.addr, "/api/v1/status").json();
    assert_eq!(status["zenoh"]["state"], "open", "{status}");
    status["zenoh"]["zid"].as_str().expect("zid").to_string()
}

/// Runs zenoh_check.py with `where_args`; the report it wrote.
fn check_topics(rig: &ControlRig, where_args: &[&str], zid: Option<&str>) -> Value {
    let out = tempfile::tempdir().unwrap();
    let patience = PATIENCE.as_secs().to_string();
    let http = rig.camd.addr.to_string();
    let mut args: Vec<String> = vec![script("zenoh_check.py")];
    args.extend(where_args.iter().map(|a| a.to_string()));
    args.extend(
        [
            "--http",
            &http,
            "--out",
            &out.path().display().to_string(),
            "--patience",
            &patience,
        ]
        .map(String::from),
    );
    if let Some(zid) = zid {
        args.extend(["--zid".to_string(), zid.to_string()]);
    }
    let (ok, stdout, stderr) = common::run_bounded("python3", &args, None);
    assert!(ok, "zenoh_check.py failed:\n{stdout}\n{stderr}");
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.path().join("report.json")).unwrap()).unwrap();
    // The JPEGs received over Zenoh (already byte for byte HTTP's) decode, independently.
    let images = report["images"].as_array().expect("images");
    assert!(images.len() >= 6, "{report}");
    for image in images {
        let bytes = std::fs::read(out.path().join(image["file"].as_str().unwrap())).unwrap();
        let mut decoder = jpeg_decoder::Decoder::new(&bytes[..]);
        let pixels = decoder.decode().expect("the JPEG decodes");
        let info = decoder.info().unwrap();
        assert_eq!(
            pixels.len(),
            info.width as usize * info.height as usize * 3,
            "{image}"
        );
    }
    assert!(report["dsis"].as_array().unwrap().len() >= 2, "{report}");
    for dsi in report["dsis"].as_array().unwrap() {
        assert!(dsi["points"].as_u64().unwrap() > 0, "an empty cloud: {dsi}");
    }
    report
}

#[test]
fn a_ros2_subscriber_receives_every_topic_from_camd_as_a_peer() {
    let port = common::free_port();
    let rig = camd_with(
        &format!("enabled = true\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:{port}\"]"),
        &[],
    );
    let zid = session_opened(&rig);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let report = check_topics(&rig, &["--peer", &endpoint], Some(&zid));
    assert_eq!(
        report["camd_links"]["peers"].as_array().map(Vec::len),
        Some(1),
        "{report}"
    );
    // Node token plus one per publisher: four ports × (image, camera_info), disparity, points.
    assert_eq!(
        report["tokens"].as_array().unwrap().len(),
        1 + 4 * 2 + 2,
        "{report}"
    );
    let status = get(rig.camd.addr, "/api/v1/status").json();
    let zenoh = &status["zenoh"];
    assert_eq!(zenoh["state"], "open", "{zenoh}");
    assert_eq!(zenoh["mode"], "peer");
    assert_eq!(zenoh["zid"], zid.as_str());
    let topics = zenoh["topics"].as_array().unwrap();
    assert_eq!(topics.len(), 10, "{zenoh}");
    let image = topics
        .iter()
        .find(|t| t["topic"] == "/camd/port0/image/compressed")
        .expect("port 0's image topic");
    assert!(image["published"].as_u64().unwrap() >= 6, "{image}");
}

#[test]
fn a_ros2_subscriber_receives_every_topic_from_camd_as_a_client_of_its_router() {
    let port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // camd starts first: a client waits for its router, the camera runs meanwhile.
    let rig = camd_with("", &["--zenoh", &endpoint]);
    let status = get(rig.camd.addr, "/api/v1/status").json();
    assert_eq!(status["zenoh"]["mode"], "client", "{status}");
    let report = check_topics(&rig, &["--router", &endpoint], None);
    // camd saw the script's router while it ran.
    assert_eq!(
        report["camd_links"]["routers"].as_array().map(Vec::len),
        Some(1),
        "{report}"
    );
    let status = get(rig.camd.addr, "/api/v1/status").json();
    assert_eq!(status["zenoh"]["state"], "open", "{status}");
}

#[test]
fn an_exposure_bracket_sent_over_zenoh_lands_on_exactly_its_frames() {
    let port = common::free_port();
    let rig = camd_with(
        &format!(
            "enabled = true\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\ntopics = []"
        ),
        &["--ports", "1"],
    );
    session_opened(&rig);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let args = [
        script("zenoh_control.py"),
        "--peer".into(),
        endpoint,
        "--key".into(),
        "0/camd/control".into(),
        "--token".into(),
        TOKEN.into(),
    ];
    let (ok, stdout, stderr) = common::run_bounded("python3", &args, None);
    assert!(ok, "zenoh_control.py failed:\n{stdout}\n{stderr}");
    let bracket: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let first = bracket["first"].as_u64().unwrap();
    let exposures: Vec<f64> = bracket["exposures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_f64().unwrap())
        .collect();
    let base = bracket["base"].as_f64().unwrap();
    let last = first + exposures.len() as u64 - 1;
    // The sensor's own record: each bracket frame exposed as asked, its neighbours not.
    for frame in first - 1..=last + 1 {
        let expected = match frame.checked_sub(first) {
            Some(i) if (i as usize) < exposures.len() => exposures[i as usize],
            _ => base,
        };
        let sensor = captured(&rig, 0, frame as u32);
        let row_us = sensor["row_time_ns"].as_f64().unwrap() / 1000.0;
        let exposed = sensor["exposure_us"].as_f64().unwrap();
        assert!(
            (exposed - expected).abs() <= row_us / 2.0 + 0.01,
            "frame {frame}: sensor exposed {exposed} µs, asked {expected} µs"
        );
    }
    let status = get(rig.camd.addr, "/api/v1/status").json();
    let control = &status["zenoh"]["control"];
    assert_eq!(control["key"], "0/camd/control");
    // The three refusals, the bad JSON and the empty query.
    assert_eq!(control["refused"], 5, "{control}");

    // camctl over Zenoh: a write with the token lands; without it, camctl exits 12.
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let camctl = |extra: &[&str]| {
        let mut args: Vec<String> = ["--zenoh", &endpoint, "--json"].map(String::from).to_vec();
        args.extend(extra.iter().map(|a| a.to_string()));
        let out = Command::new(env!("CARGO_BIN_EXE_camctl"))
            .args(&args)
            .output()
            .expect("camctl runs");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    let (code, stdout) = camctl(&["--token", TOKEN, "set", "-f", "+4", "EXPOS=7000"]);
    assert_eq!(code, Some(0), "{stdout}");
    let applied: Value = serde_json::from_str(stdout.trim()).unwrap();
    let frame = applied["ports"][0]["frame"]
        .as_u64()
        .expect("the frame it lands on");
    let (code, stdout) = camctl(&["wait", &(frame + 1).to_string()]);
    assert_eq!(code, Some(0), "{stdout}");
    let exposed = captured(&rig, 0, frame as u32)["exposure_us"]
        .as_f64()
        .unwrap();
    assert!(
        (exposed - 7000.0).abs() < 50.0,
        "frame {frame}: {exposed} µs"
    );
    let (code, stdout) = camctl(&["set", "EXPOS=9000"]);
    assert_eq!(code, Some(12), "{stdout}");
}

/// Frame numbers of `count` consecutive MJPEG parts of port 0.
fn mjpeg_frames(addr: std::net::SocketAddr, count: usize) -> Vec<u32> {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    write!(stream, "GET /ports/0/mjpeg HTTP/1.1\r\nHost: camd\r\n\r\n").unwrap();
    let mut reader = BufReader::new(stream);
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        if line.trim().is_empty() {
            break;
        }
    }
    let mut parts = BufReader::new(Dechunk::new(reader));
    (0..count)
        .map(|_| {
            read_part(&mut parts)
                .expect("an MJPEG part")
                .header::<u32>("x-frame-number")
                .expect("X-Frame-Number")
        })
        .collect()
}

#[test]
fn a_subscriber_that_stops_reading_holds_up_neither_frames_nor_http_nor_rtsp() {
    let port = common::free_port();
    let rig = camd_with(
        &format!("enabled = true\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:{port}\"]"),
        &["--ports", "1"],
    );
    session_opened(&rig);
    let mut stuck = Command::new("timeout")
        .arg(PATIENCE.as_secs().to_string())
        .args([
            "python3",
            &script("zenoh_stuck.py"),
            "--peer",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let mut said = String::new();
    BufReader::new(stuck.stdout.take().unwrap())
        .read_line(&mut said)
        .unwrap();
    assert_eq!(said.trim(), "stuck");
    let published = |status: &Value| {
        status["zenoh"]["topics"][0]["published"]
            .as_u64()
            .expect("published")
    };
    let before = published(&get(rig.camd.addr, "/api/v1/status").json());
    let mut client = rig.client();
    // Past camd's first frames (the simulated compressor starts on a frame boundary).
    call(&mut client, "wait", json!({"port": 0, "frame": 10}));
    let first_frame = frame_now(&mut client, 0);

    // RTSP plays while HTTP streams: both get their frames with the subscriber stuck.
    let rtsp = rig.camd.rtsp.expect("RTSP address");
    let player = std::thread::spawn(move || {
        let pipeline = format!(
            "rtspsrc location=rtsp://{rtsp}/ports/0 protocols=tcp ! rtpjpegdepay ! jpegdec ! identity eos-after=30 ! fakesink"
        );
        let mut args = vec!["-q".to_string()];
        args.extend(pipeline.split(' ').map(str::to_string));
        common::run_bounded("gst-launch-1.0", &args, None)
    });
    const FRAMES: usize = 40;
    let frames = mjpeg_frames(rig.camd.addr, FRAMES + 1);
    // Every frame after the first (the newest when the stream started): HTTP skipped none
    // that was compressed. (On a loaded machine the simulated compressor itself may skip a
    // frame; the ring then says so.)
    for pair in frames[1..].windows(2) {
        for missing in pair[0] + 1..pair[1] {
            let meta = get(rig.camd.addr, &format!("/ports/0/meta?frame={missing}"));
            assert_eq!(
                meta.json()["error"],
                "not_compressed",
                "MJPEG skipped frame {missing}, which the compressor did compress: {frames:?}"
            );
        }
    }
    let (played, stdout, stderr) = player.join().unwrap();
    assert!(
        played,
        "GStreamer did not play 30 frames:\n{stdout}\n{stderr}"
    );
    // The frame clock went on at its rate meanwhile (the last MJPEG frame is behind it).
    let now = frame_now(&mut client, 0);
    assert!(
        now >= first_frame + FRAMES as u32 - 1,
        "{first_frame} → {now}"
    );
    let wait = call(&mut client, "wait", json!({"port": 0, "frame": "+2"}));
    assert!(wait["frame"].as_u64().is_some());
    // The publisher went on putting samples meanwhile (Zenoh dropped what could not go): a
    // put that waited for the stuck subscriber would have stopped it at the first.
    let after = published(&get(rig.camd.addr, "/api/v1/status").json());
    assert!(
        after >= before + FRAMES as u64 / 2,
        "published {before} → {after} over {FRAMES} frames"
    );
    drop(stuck.stdin.take());
    let _ = stuck.wait();
}

#[test]
fn bad_zenoh_settings_and_unreachable_endpoints_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("control.sock").display().to_string();
    let base = [
        "--http",
        "127.0.0.1:0",
        "--rtsp",
        "off",
        "--control",
        &socket,
    ];
    // A flag that is not an endpoint: refused before anything starts.
    let mut args = base.to_vec();
    args.extend(["--zenoh", "robot:7447"]);
    let (code, stderr) = common::run_to_exit(&args);
    assert_ne!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("robot:7447") && stderr.contains("tcp/"),
        "{stderr}"
    );
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    // A peer that cannot listen where it is told: camd stops and says why.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let config = dir.path().join("camd.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nenabled = true\nmode = \"peer\"\nlisten = [\"tcp/{}\"]\n",
            taken.local_addr().unwrap()
        ),
    )
    .unwrap();
    let mut args = base.to_vec();
    let config = config.display().to_string();
    args.extend(["--log-level", "off", "--config", &config]);
    let (code, stderr) = common::run_to_exit(&args);
    assert_ne!(code, Some(0), "{stderr}");
    assert!(stderr.contains("Zenoh session"), "{stderr}");
    // camctl with nobody at the endpoint: a connection error (exit 3), not a hang.
    let nobody = format!("tcp/127.0.0.1:{}", common::free_port());
    let out = Command::new(env!("CARGO_BIN_EXE_camctl"))
        .args(["--zenoh", &nobody, "status"])
        .output()
        .expect("camctl runs");
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
