//! Live tile processing through the running binary on the simulator: sim scene → raw frame
//! memory → tile processor (the simulated FPGA device, or software) → `/api/v1/dsi/...`,
//! compared with `/api/v1/sim/truth` for the same frame; the DSI stream (read with curl)
//! carries increasing frame numbers; the PLY parses with Python's `plyfile` and its points lie
//! on the scene's surfaces; a hanging device is timed out, counted and replaced by software
//! while acquisition goes on.

mod common;

use std::io::BufReader;
use std::net::SocketAddr;
use std::process::{Child, ChildStdout, Command, Stdio};

use common::{PATIENCE, get};

/// A parsed `application/x-camd-dsi` body.
struct Layers {
    header: serde_json::Value,
    layers: Vec<Vec<f32>>,
}

fn parse_bin(body: &[u8]) -> Layers {
    assert_eq!(&body[..8], b"CAMDDSI1", "magic");
    let n = u32::from_le_bytes(body[8..12].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&body[12..12 + n]).expect("header");
    let mut pos = (12 + n).div_ceil(4) * 4;
    let tiles =
        header["tiles_x"].as_u64().unwrap() as usize * header["tiles_y"].as_u64().unwrap() as usize;
    let mut layers = Vec::new();
    for _ in header["layers"].as_array().unwrap() {
        let l: Vec<f32> = body[pos..pos + 4 * tiles]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        pos += 4 * tiles;
        layers.push(l);
    }
    assert_eq!(pos, body.len(), "no trailing bytes");
    Layers { header, layers }
}

/// `curl -sN` on the multipart DSI stream; parts are read as they come.
struct Stream {
    child: Child,
    out: BufReader<ChildStdout>,
}

impl Stream {
    fn open(addr: SocketAddr, format: &str) -> Stream {
        let mut child = Command::new("curl")
            .args(["-sN", "--max-time", "600"])
            .arg(format!("http://{addr}/api/v1/dsi/stream?format={format}"))
            .stdout(Stdio::piped())
            .spawn()
            .expect("curl");
        let out = BufReader::new(child.stdout.take().unwrap());
        Stream { child, out }
    }

    /// Next part: (frame number, body).
    fn next(&mut self) -> (u32, Vec<u8>) {
        let part = common::mjpeg::read_part(&mut self.out).expect("a complete part");
        (
            part.header("x-frame-number").expect("X-Frame-Number"),
            part.body,
        )
    }
}

impl Drop for Stream {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// camd with [`common::LIVE_TILEPROC_CONFIG`]; `extra` is appended to the config file.
fn start_live(extra: &str, args: &[&str]) -> common::Camd {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("camd.toml");
    std::fs::write(&config, format!("{extra}{}", common::LIVE_TILEPROC_CONFIG)).unwrap();
    let mut all = vec!["--config", config.to_str().unwrap()];
    all.extend_from_slice(args);
    common::start(&all)
}

fn frame_header(reply: &common::HttpReply) -> u32 {
    reply
        .header("x-frame-number")
        .expect("X-Frame-Number")
        .parse()
        .unwrap()
}

#[test]
fn live_dsi_matches_ground_truth_and_serves_every_format() {
    // Default settings, except the device timeout: the simulated device computes on the CPU,
    // so on a loaded test machine a run can take longer than a real FPGA's timeout allows.
    let camd = start_live("[tileproc]\ntimeout_ms = 120000\n", &[]);
    let addr = camd.addr;
    let mut stream = Stream::open(addr, "bin");
    // The first DSI is a full sweep; later ones follow it. Frame numbers increase.
    let mut frames = Vec::new();
    for _ in 0..3 {
        let (frame, body) = stream.next();
        let parsed = parse_bin(&body);
        assert_eq!(parsed.header["frame"].as_u64(), Some(frame as u64));
        frames.push(frame);
    }
    assert!(frames.windows(2).all(|w| w[0] < w[1]), "{frames:?}");
    let frame = *frames.last().unwrap();

    let status = get(addr, "/api/v1/status").json();
    let tp = &status["tileproc"];
    assert_eq!(tp["backend"], "fpga", "{tp}");
    assert!(
        tp["reason"].as_str().unwrap().contains("tile processor"),
        "{tp}"
    );

    let dsi = get(addr, &format!("/api/v1/dsi/latest?frame={frame}"));
    assert_eq!(dsi.status, 200, "{}", String::from_utf8_lossy(&dsi.body));
    assert_eq!(frame_header(&dsi), frame);
    let dsi = parse_bin(&dsi.body);
    assert_eq!(dsi.header["backend"], "fpga");
    let truth = get(addr, &format!("/api/v1/sim/truth?frame={frame}"));
    assert_eq!(frame_header(&truth), frame);
    let truth = parse_bin(&truth.body);
    assert_eq!(truth.header["tiles_x"], dsi.header["tiles_x"]);
    let (disparity, strength) = (&dsi.layers[0], &dsi.layers[1]);
    let min_strength = dsi.header["min_strength"].as_f64().unwrap() as f32;
    let (mut errors, mut textured) = (Vec::new(), 0);
    for i in 0..disparity.len() {
        if truth.layers[2][i] != 1.0 || !truth.layers[0][i].is_finite() {
            continue;
        }
        textured += 1;
        if disparity[i].is_finite() && strength[i] >= min_strength {
            errors.push((disparity[i] - truth.layers[0][i]) as f64);
        }
    }
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    println!(
        "frame {frame}: {} of {textured} textured tiles measured, RMS error {rms:.4} px",
        errors.len()
    );
    assert!(
        errors.len() * 10 >= textured * 9,
        "{} of {textured}",
        errors.len()
    );
    assert!(rms <= 0.1, "RMS {rms}");

    // One layer as PFM and TIFF; bad parameters are typed errors.
    let pfm = get(
        addr,
        &format!("/api/v1/dsi/latest?frame={frame}&format=pfm&layer=strength"),
    );
    assert_eq!(pfm.status, 200);
    assert!(pfm.body.starts_with(b"Pf\n"));
    let tiff = get(addr, "/api/v1/dsi/latest?format=tiff");
    assert!(tiff.body.starts_with(b"II*\0"));
    assert!(tiff.header("x-frame-number").is_some());
    for bad in [
        "/api/v1/dsi/latest?format=jpeg",
        "/api/v1/dsi/latest?format=pfm&layer=nonsense",
        "/api/v1/dsi/latest?frame=abc",
        "/api/v1/dsi/latest?what=1",
        "/api/v1/dsi/latest/points.ply?min_strength=2",
    ] {
        let r = get(addr, bad);
        assert_eq!(r.status, 400, "{bad}");
        assert!(r.json()["error"].is_string());
    }
    assert_eq!(get(addr, "/api/v1/dsi/latest?frame=1").status, 404);

    // PNGs decode.
    for path in ["/api/v1/dsi/latest.png", "/api/v1/textures/latest.png"] {
        let r = get(addr, path);
        assert_eq!(r.status, 200, "{path}");
        assert!(r.header("x-frame-number").is_some());
        let decoder = png::Decoder::new(std::io::Cursor::new(r.body));
        let reader = decoder.read_info().expect("PNG");
        assert_eq!(reader.info().color_type, png::ColorType::Rgba, "{path}");
    }

    // The point cloud parses with plyfile; each point's depth agrees with the scene's depth at
    // its tile to the depth error of the disparity error (σz = z²/(B·f)·σd).
    let ply = get(
        addr,
        &format!("/api/v1/dsi/latest/points.ply?frame={frame}"),
    );
    assert_eq!(frame_header(&ply), frame);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("points.ply");
    std::fs::write(&path, &ply.body).unwrap();
    let script = r#"
import sys
from plyfile import PlyData
v = PlyData.read(sys.argv[1])['vertex']
for p in v:
    print(p['x'], p['y'], p['z'], p['tile_x'], p['tile_y'], p['red'])
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(&path)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tiles_x = dsi.header["tiles_x"].as_u64().unwrap() as usize;
    let bf = dsi.header["rig"]["baseline_m"].as_f64().unwrap()
        * dsi.header["rig"]["focal_px"].as_f64().unwrap();
    let (mut points, mut near) = (0, 0);
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        let i = v[4] as usize * tiles_x + v[3] as usize;
        let z_true = truth.layers[1][i] as f64;
        if truth.layers[2][i] != 1.0 || !z_true.is_finite() {
            continue;
        }
        points += 1;
        // Expected depth error for 0.3 px of disparity error.
        let sigma_z = z_true * z_true / bf * 0.3;
        if (v[2] - z_true).abs() <= sigma_z {
            near += 1;
        }
    }
    println!("PLY: {near} of {points} points on textured surfaces within the depth error");
    assert!(points > 100, "{points} points");
    assert!(near * 100 >= points * 95, "{near} of {points}");
    drop(stream);
    camd.terminate();
}

#[test]
fn hanging_tile_processor_falls_back_to_software_and_acquisition_goes_on() {
    let camd = start_live(
        "[sim]\ntileproc_fault = \"hang\"\ntileproc_fault_after = 6\n\
         [tileproc]\ntimeout_ms = 30000\nrefine_passes = 2\n",
        &[],
    );
    let addr = camd.addr;
    let mut stream = Stream::open(addr, "bin");
    // Six device runs succeed (the first DSI's passes), then the device hangs.
    let (first, body) = stream.next();
    assert_eq!(parse_bin(&body).header["backend"], "fpga");
    let before = get(addr, "/api/v1/status").json();
    let mut backends = Vec::new();
    let mut last = first;
    while backends.len() < 2 {
        let (frame, body) = stream.next();
        assert!(frame > last);
        last = frame;
        backends.push(
            parse_bin(&body).header["backend"]
                .as_str()
                .unwrap()
                .to_string(),
        );
    }
    assert!(backends.iter().all(|b| b == "software"), "{backends:?}");
    let after = get(addr, "/api/v1/status").json();
    let tp = &after["tileproc"];
    assert_eq!(tp["backend"], "software", "{tp}");
    assert!(tp["faults"].as_u64().unwrap() >= 1, "{tp}");
    assert!(tp["reason"].as_str().unwrap().contains("fallback"), "{tp}");
    assert!(
        tp["last_fault"]
            .as_str()
            .unwrap()
            .contains("did not complete"),
        "{tp}"
    );
    // Acquisition was not affected: frames went on, images are served.
    let port_frame = |s: &serde_json::Value| s["port_status"][0]["frame"].as_u64().unwrap();
    assert!(port_frame(&after) > port_frame(&before));
    assert_eq!(get(addr, "/ports/0/img").status, 200);
    // The fallback was logged.
    let deadline = std::time::Instant::now() + PATIENCE;
    let mut logged = false;
    while !logged {
        let line = camd
            .log
            .recv_timeout(deadline.saturating_duration_since(std::time::Instant::now()))
            .expect("fallback log line");
        logged = line.contains("falling back to software");
    }
    drop(stream);
    camd.terminate();
}

#[test]
fn software_backend_on_request() {
    let camd = start_live("", &["--tileproc", "software"]);
    let mut stream = Stream::open(camd.addr, "png");
    let (a, png_a) = stream.next();
    assert!(png_a.starts_with(b"\x89PNG"));
    let (b, _) = stream.next();
    assert!(b > a);
    let tp = &get(camd.addr, "/api/v1/status").json()["tileproc"];
    assert_eq!(tp["backend"], "software");
    assert_eq!(tp["reason"], "--tileproc software");
    drop(stream);
    camd.terminate();
}

/// The worlds rich in depth edges (`--world`): the truth shows their structure on the DSI's tile
/// grid, and the first DSI of each is scored against it as docs/tileproc.md reports (tiles at
/// or above `min_strength`: how many are more than 1 px off, on single-surface tiles and at
/// depth edges); over all three, the error falls as the strength rises.
#[test]
fn worlds_rich_in_depth_edges_are_measured_against_their_truth() {
    if cfg!(target_arch = "arm") {
        // Three full first DSIs under qemu cost minutes; the worlds' code is the same there.
        eprintln!("skipped on armv7: the worlds are measured by the x86 suite");
        return;
    }
    // (strength, |error| px) of the tiles at or above min_strength, over the three worlds.
    let mut confident_errors: Vec<(f32, f32)> = Vec::new();
    for (world, near) in [("poles", 24.0), ("boards", 31.5), ("low-texture", 20.0)] {
        let camd = start_live("[tileproc]\ntimeout_ms = 120000\n", &["--world", world]);
        let addr = camd.addr;
        let mut stream = Stream::open(addr, "bin");
        let (frame, body) = stream.next();
        let dsi = parse_bin(&body);
        let truth = get(addr, &format!("/api/v1/sim/truth?frame={frame}"));
        assert_eq!(truth.status, 200, "{world}");
        let truth = parse_bin(&truth.body);
        let decimation = dsi.header["window"]["decimation"].as_f64().unwrap_or(1.0) as f32;
        let (want, disparity, strength) = (&truth.layers[0], &dsi.layers[0], &dsi.layers[1]);
        let min_strength = dsi.header["min_strength"].as_f64().unwrap() as f32;
        // The world is what the cameras see: its nearest surface (full-sensor pixels; board 4
        // is slanted, 30 px at its centre) is on the tile grid, and a good share of the tiles
        // see more than one surface (or none with texture).
        let tiles = want.len();
        let nearest = want
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .fold(0.0f32, f32::max);
        assert!(
            (nearest * decimation - near).abs() < 1.5,
            "{world}: nearest surface at {nearest} px"
        );
        let mixed = (0..tiles).filter(|&i| truth.layers[2][i] != 1.0).count();
        assert!(
            mixed * 20 >= tiles,
            "{world}: {mixed} of {tiles} tiles not single-surface"
        );
        // Rows: single-surface, confident, confident at a depth edge, confident single-surface;
        // each (tiles, > 1 px off).
        let mut rows = [(0usize, 0usize); 4];
        for i in 0..tiles {
            if !want[i].is_finite() {
                continue;
            }
            let single = truth.layers[2][i] == 1.0;
            let confident = disparity[i].is_finite() && strength[i] >= min_strength;
            let off = confident && (disparity[i] - want[i]).abs() > 1.0;
            if confident {
                confident_errors.push((strength[i], (disparity[i] - want[i]).abs()));
            }
            let members = [single, confident, confident && !single, confident && single];
            for (row, member) in rows.iter_mut().zip(members) {
                if member {
                    row.0 += 1;
                    row.1 += off as usize;
                }
            }
        }
        println!(
            "{world}, frame {frame}: single-surface textured {} tiles ({} at or above \
             min_strength, {} > 1 px off); at or above min_strength {} tiles ({} > 1 px off, \
             {:.1} %); of those at depth edges {} ({} > 1 px off)",
            rows[0].0,
            rows[3].0,
            rows[0].1,
            rows[1].0,
            rows[1].1,
            100.0 * rows[1].1 as f64 / rows[1].0.max(1) as f64,
            rows[2].0,
            rows[2].1,
        );
        assert!(rows[1].0 > 0, "{world}: no tile at or above min_strength");
    }
    // Strength predicts error: over the three worlds' confident tiles in four bins of equal
    // count, the median error and the share more than 1 px off fall as the strength rises.
    confident_errors.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!("strength bin: tiles, median |error| px, p90 |error| px, share > 1 px off");
    let mut last: Option<(f32, f64)> = None;
    for chunk in confident_errors.chunks(confident_errors.len().div_ceil(4)) {
        let mut errors: Vec<f32> = chunk.iter().map(|c| c.1).collect();
        errors.sort_by(|a, b| a.total_cmp(b));
        let median = errors[errors.len() / 2];
        let off = errors.iter().filter(|e| **e > 1.0).count() as f64 / errors.len() as f64;
        println!(
            "{:.3}..{:.3}: {}, {median:.3}, {:.3}, {:.2} %",
            chunk[0].0,
            chunk[chunk.len() - 1].0,
            errors.len(),
            errors[errors.len() * 9 / 10],
            100.0 * off
        );
        if let Some((last_median, last_off)) = last {
            // Margins: a bin holds ~2,000 tiles, so 0.5 % is 10 tiles.
            assert!(
                median <= last_median + 0.005,
                "median error rose to {median}"
            );
            assert!(off <= last_off + 0.005, "share off rose to {off}");
        }
        last = Some((median, off));
    }
}
