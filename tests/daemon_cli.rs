//! The real `camd` binary: status over HTTP, frame rate, clean shutdown on signals, and
//! one-line errors for bad command lines, bad configs, a busy port and missing hardware; scene
//! files replayed per camera (`--scene`), and one-line errors for files that cannot be.

mod common;

use std::io::Write;
use std::net::TcpListener;
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;

/// Per port, the current frame and the time of its frame sync (µs).
fn syncs(status: &serde_json::Value) -> Vec<(u64, u64)> {
    status["port_status"]
        .as_array()
        .expect("port_status")
        .iter()
        .map(|p| {
            let field = |name: &str| p[name].as_u64().unwrap_or_else(|| panic!("{name}: {p}"));
            (field("frame"), field("last_sync_us"))
        })
        .collect()
}

/// The status once `done` holds for every port's (frame, sync time), polled within PATIENCE.
fn status_when(
    addr: std::net::SocketAddr,
    what: &str,
    done: impl Fn(usize, (u64, u64)) -> bool,
) -> serde_json::Value {
    let deadline = Instant::now() + common::PATIENCE;
    loop {
        let status = common::get(addr, "/api/v1/status").json();
        if syncs(&status)
            .into_iter()
            .enumerate()
            .all(|(p, s)| done(p, s))
        {
            return status;
        }
        assert!(Instant::now() < deadline, "waiting for {what}: {status}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn status_shows_frames_advancing_at_the_configured_rate_and_sigterm_exits_zero() {
    let camd = common::start(&["--sim", "--fps", "30"]);
    let first = common::get(camd.addr, "/api/v1/status");
    assert_eq!(first.status, 200);
    assert_eq!(first.header("content-type"), Some("application/json"));
    let status = first.json();
    assert_eq!(status["backend"], "sim");
    assert_eq!(status["ports"], 4);
    assert!(status["uptime_s"].as_f64().unwrap() >= 0.0);
    assert!(status["missed_irqs"].as_u64().is_some());
    assert_eq!(syncs(&status).len(), 4);

    // The rate over two seconds' worth of frames, on the camera's own clock (each frame's sync
    // time): how long the test took to ask, on a loaded machine, does not enter it.
    const FRAMES: u64 = 60;
    // From each port's first sync on (until then its sync time is 0).
    let before = syncs(&status_when(
        camd.addr,
        "a first frame sync",
        |_, (_, sync)| sync > 0,
    ));
    let after_status = status_when(camd.addr, "frames advancing", |port, (frame, _)| {
        frame >= before[port].0 + FRAMES
    });
    let after = syncs(&after_status);
    for port in 0..4 {
        let ((frame0, sync0), (frame1, sync1)) = (before[port], after[port]);
        let rate = (frame1 - frame0) as f64 / ((sync1 - sync0) as f64 * 1e-6);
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

/// Writes an 8-bit grey PNG whose pixel (x, y) is `grey(x, y)`.
fn write_grey_png(path: &std::path::Path, width: u32, height: u32, grey: impl Fn(u32, u32) -> u8) {
    let file = std::fs::File::create(path).unwrap();
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    let pixels: Vec<u8> = (0..height)
        .flat_map(|y| (0..width).map(move |x| (x, y)))
        .map(|(x, y)| grey(x, y))
        .collect();
    writer.write_image_data(&pixels).unwrap();
}

/// Mean brightness of the left and the right third of a decoded JPEG of port `port`.
fn left_and_right_brightness(camd: &common::Camd, port: usize) -> (f64, f64) {
    common::first_frame_meta(camd.addr, port);
    let reply = common::get(camd.addr, &format!("/ports/{port}/img"));
    assert_eq!(reply.status, 200, "port {port}");
    let mut decoder = jpeg_decoder::Decoder::new(&reply.body[..]);
    let rgb = decoder.decode().expect("the JPEG decodes");
    let info = decoder.info().unwrap();
    let (w, h) = (info.width as usize, info.height as usize);
    assert_eq!(rgb.len(), w * h * 3);
    let mean = |x0: usize, x1: usize| {
        let sum: u64 = (0..h)
            .flat_map(|y| (x0..x1).map(move |x| (y * w + x) * 3))
            .map(|i| rgb[i..i + 3].iter().map(|&v| v as u64).sum::<u64>())
            .sum();
        sum as f64 / (3 * h * (x1 - x0)) as f64
    };
    (mean(0, w / 3), mean(w - w / 3, w))
}

/// `--scene` with `{camera}` replays one PNG per camera: port 0 sees its file (dark left, bright
/// right), port 1 its own (the mirror image), stretched over the sensor.
#[test]
fn scene_files_are_replayed_per_camera() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (648, 486);
    write_grey_png(&dir.path().join("cam0.png"), w, h, |x, _| {
        if x < w / 2 { 0 } else { 255 }
    });
    write_grey_png(&dir.path().join("cam1.png"), w, h, |x, _| {
        if x < w / 2 { 255 } else { 0 }
    });
    let pattern = dir.path().join("cam{camera}.png");
    let camd = common::start(&["--ports", "2", "--scene", pattern.to_str().unwrap()]);
    let (left, right) = left_and_right_brightness(&camd, 0);
    assert!(
        right > left + 80.0,
        "port 0: left {left:.0}, right {right:.0}"
    );
    let (left, right) = left_and_right_brightness(&camd, 1);
    assert!(
        left > right + 80.0,
        "port 1: left {left:.0}, right {right:.0}"
    );
    assert!(camd.terminate().success());
}

/// Scene files that cannot be replayed stop the start with one line that names the file.
#[test]
fn bad_scene_files_fail_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.png");
    assert_one_line_failure(&["--scene", missing.to_str().unwrap()], "missing.png");
    let not_png = dir.path().join("notes.png");
    std::fs::write(&not_png, "not an image\n").unwrap();
    assert_one_line_failure(&["--scene", not_png.to_str().unwrap()], "notes.png");
    // A whole header and the start of the data, then nothing.
    let good = dir.path().join("good.png");
    write_grey_png(&good, 300, 200, |x, y| ((x * 7 + y * 13) % 256) as u8);
    let bytes = std::fs::read(&good).unwrap();
    let truncated = dir.path().join("truncated.png");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    assert_one_line_failure(&["--scene", truncated.to_str().unwrap()], "truncated.png");
    // Far more pixels than the sensor has: refused before the image is decoded into memory.
    let huge = dir.path().join("huge.png");
    write_grey_png(&huge, 8000, 3000, |_, _| 0);
    assert_one_line_failure(&["--scene", huge.to_str().unwrap()], "8000×3000 pixels");
    // One file per camera, and camera 1's is missing.
    let pattern = dir.path().join("good{camera}.png");
    std::fs::copy(&good, dir.path().join("good0.png")).unwrap();
    assert_one_line_failure(
        &["--ports", "2", "--scene", pattern.to_str().unwrap()],
        "good1.png",
    );
    // An empty path, from the command line.
    assert_one_line_failure(&["--scene", ""], "--scene");
}

/// A world that does not exist, or a world beside a scene image, stops the start with one line.
#[test]
fn bad_worlds_fail_with_one_line() {
    assert_one_line_failure(
        &["--world", "moon"],
        "one of: default, poles, boards, low-texture",
    );
    let unknown = config_file("[sim]\nworld = \"moon\"\n");
    assert_one_line_failure(&["--config", unknown.path().to_str().unwrap()], "moon");
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("scene.png");
    write_grey_png(&png, 300, 200, |x, _| x as u8);
    assert_one_line_failure(
        &["--world", "poles", "--scene", png.to_str().unwrap()],
        "set one",
    );
}
