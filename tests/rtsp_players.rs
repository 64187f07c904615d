//! camd's RTSP streams played by real players: GStreamer's `rtspsrc` over TCP and UDP at the
//! sensor's full 2592×1936 (above RTP/JPEG's 2040-pixel header limit: the size comes from the
//! SDP), and ffmpeg over TCP at 1920×1088 set through the control socket, whose decoded frames
//! are exactly the decodes of the same frames' `/img` (the same JPEG bytes travel both ways).
//! Under emulation (armv7 in qemu) the frames are smaller and fewer: what is checked is the
//! same.

mod common;

use std::collections::HashMap;

use common::control::{ControlRig, call, poll_per_frame};
use serde_json::json;

const EMULATED: bool = cfg!(target_arch = "arm");
/// Frames fetched over HTTP and decoded per ffmpeg run.
const BATCH: u32 = 60;

/// GStreamer plays `frames` frames of `url` over `protocol` and decodes them; the decoder's
/// output caps.
fn gstreamer_plays(url: &str, protocol: &str, frames: u32) -> String {
    let pipeline = format!(
        "rtspsrc location={url} protocols={protocol} ! rtpjpegdepay ! jpegdec ! identity eos-after={frames} ! fakesink"
    );
    let mut args = vec!["-v".to_string()];
    args.extend(pipeline.split(' ').map(str::to_string));
    let (ok, stdout, stderr) = common::run_bounded("gst-launch-1.0", &args, None);
    assert!(ok, "gst-launch over {protocol} failed:\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("Got EOS"),
        "GStreamer did not receive {frames} frames over {protocol}:\n{stdout}"
    );
    stdout
        .lines()
        .find(|l| l.contains("GstJpegDec") && l.contains(".GstPad:src: caps"))
        .unwrap_or_else(|| panic!("no decoder caps over {protocol}:\n{stdout}"))
        .to_string()
}

#[test]
fn gstreamer_plays_the_full_sensor_over_tcp_and_udp() {
    let (width, height, decimation) = if EMULATED {
        (640, 480, 4)
    } else {
        (2592, 1936, 1)
    };
    let config = format!(
        "[params]\nWOI_LEFT = 0\nWOI_TOP = 0\nWOI_WIDTH = 2592\nWOI_HEIGHT = 1936\nDCM_HOR = {decimation}\nDCM_VERT = {decimation}\n"
    );
    let fps = common::sim_fps(30.0).to_string();
    let rig = ControlRig::start(&["--ports", "1", "--fps", &fps], Some(&config));
    let meta = common::first_frame_meta(rig.camd.addr, 0);
    assert_eq!(
        (meta["width"].as_u64(), meta["height"].as_u64()),
        (Some(width), Some(height))
    );
    let rtsp = rig.camd.rtsp.expect("camd reported its RTSP address");
    let url = format!("rtsp://{rtsp}/ports/0");
    let frames = if EMULATED { 5 } else { 30 };
    for protocol in ["tcp", "udp"] {
        let caps = gstreamer_plays(&url, protocol, frames);
        assert!(
            caps.contains(&format!("width=(int){width}, height=(int){height}")),
            "{protocol}: {caps}"
        );
    }
}

/// The frames ffmpeg decodes from `input` (its arguments before the output), as MD5s of the
/// decoded pictures in order.
fn ffmpeg_frame_md5s(input: &[String], stdin: Option<&[u8]>) -> Vec<String> {
    let mut args: Vec<String> = ["-hide_banner", "-loglevel", "error"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend_from_slice(input);
    args.extend(["-f", "framemd5", "-"].iter().map(|s| s.to_string()));
    let (ok, stdout, stderr) = common::run_bounded("ffmpeg", &args, stdin);
    assert!(ok, "ffmpeg failed: {stderr}");
    stdout
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.rsplit(',').next().map(|h| h.trim().to_string()))
        .filter(|h| h.len() == 32)
        .collect()
}

#[test]
fn ffmpeg_decodes_the_frames_http_serves_at_a_window_set_over_the_control_socket() {
    let (width, height) = if EMULATED { (640, 480) } else { (1920, 1088) };
    let early = ffmpeg_decodes_what_http_serves(width, height, 30.0);
    assert_eq!(early["mismatched"], 0, "{early}");
}

/// Small frames at a low rate: the simulated compressor's pixel work keeps up even in the
/// test build, so its chunks land during readout and the stream sends them as they do.
#[test]
fn frames_sent_while_the_compressor_writes_them_are_the_frames_http_serves() {
    let early = ffmpeg_decodes_what_http_serves(640, 480, 10.0);
    assert_eq!(early["mismatched"], 0, "{early}");
    // Under emulation the pixel work is slower than any frame period: frames land whole.
    if !EMULATED {
        assert!(early["completed"].as_u64() > Some(0), "{early}");
    }
}

/// Sets port 0's window over the control socket, plays it with ffmpeg over RTSP and checks
/// each decoded frame against the decode of `/img` of some frame in the ring, in order;
/// returns the status's count of frames sent while compressing.
fn ffmpeg_decodes_what_http_serves(width: u64, height: u64, fps: f64) -> serde_json::Value {
    let fps = common::sim_fps(fps).to_string();
    // A deep ring (≈ 25 s of these frames) keeps every frame the player saw for the look-up.
    let rig = ControlRig::start(
        &["--ports", "1", "--fps", &fps],
        Some("[sim]\ncircbuf_bytes = 268435456\n"),
    );
    let mut client = rig.client();
    let set = call(
        &mut client,
        "set",
        json!({"ports": [0], "params": {
            "WOI_LEFT": 0, "WOI_TOP": 0, "WOI_WIDTH": width, "WOI_HEIGHT": height,
            "DCM_HOR": 1, "DCM_VERT": 1
        }}),
    );
    assert!(set["frame"].is_u64(), "{set}");
    // Until the newest compressed frame has the new window.
    let addr = rig.camd.addr;
    poll_per_frame(&mut client, "a frame of the new window", |_| {
        let meta = common::get(addr, "/ports/0/meta").json();
        (meta["width"].as_u64() == Some(width) && meta["height"].as_u64() == Some(height))
            .then_some(())
    });
    let rtsp = rig.camd.rtsp.expect("camd reported its RTSP address");
    let frames = if EMULATED { 5 } else { 30 };
    let streamed = ffmpeg_frame_md5s(
        &[
            "-rtsp_transport".into(),
            "tcp".into(),
            "-i".into(),
            format!("rtsp://{rtsp}/ports/0"),
            "-frames:v".into(),
            frames.to_string(),
        ],
        None,
    );
    assert_eq!(streamed.len(), frames, "frames decoded from the stream");
    // Frames that went out while the compressor wrote them were each finished only after
    // their snapshot proved what was sent early right.
    let early = common::get(rig.camd.addr, "/api/v1/status").json()["early_frames"].clone();
    eprintln!("{width}×{height}: frames sent while compressing: {early}");

    // The same decoder on the frames in the ring, fetched by number over HTTP, newest first
    // in batches until every streamed frame is found (a slow player skips frames, so what it
    // decoded may reach back further than its frame count).
    let newest = common::get(rig.camd.addr, "/ports/0/meta").json()["frame"]
        .as_u64()
        .expect("newest frame") as u32;
    let mut by_md5: HashMap<String, u32> = HashMap::new();
    let mut next = newest;
    let mut gone = false;
    while !gone && !streamed.iter().all(|m| by_md5.contains_key(m)) {
        let (mut jpegs, mut numbers) = (Vec::new(), Vec::new());
        for n in (next.saturating_sub(BATCH - 1)..=next).rev() {
            let reply = common::get(rig.camd.addr, &format!("/ports/0/img?frame={n}"));
            if reply.status == 200 && reply.header("Content-Type") == Some("image/jpeg") {
                numbers.push(n);
                jpegs.extend_from_slice(&reply.body);
            } else if reply.json()["error"] == "overwritten" {
                gone = true;
                break;
            }
        }
        match next.checked_sub(BATCH) {
            Some(earlier) => next = earlier,
            None => gone = true,
        }
        if numbers.is_empty() {
            continue;
        }
        let served = ffmpeg_frame_md5s(
            &["-f".into(), "jpeg_pipe".into(), "-i".into(), "-".into()],
            Some(&jpegs),
        );
        assert_eq!(served.len(), numbers.len(), "one decode per /img");
        by_md5.extend(served.into_iter().zip(numbers));
    }
    let mut previous = None;
    for (i, md5) in streamed.iter().enumerate() {
        let n = by_md5.get(md5).unwrap_or_else(|| {
            panic!(
                "streamed frame {i} decodes to no /img of the {} frames up to {newest} still in the ring",
                by_md5.len()
            )
        });
        assert!(
            previous.is_none_or(|p| p < *n),
            "frames in order: {previous:?} then {n}"
        );
        previous = Some(*n);
    }
    early
}
