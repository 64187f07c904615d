//! A Rust RTSP client, `retina` (Moonfire NVR's), plays all four ports at once over TCP:
//! every frame it depacketizes carries the RTP timestamp of the camera's own timestamp of that
//! frame (its frame sync at 90 kHz, as `/ports/N/meta` reports it), the four ports share one
//! timeline (their RTP times on one grid of frame periods), and the RTCP sender reports map capture time (NTP) to that timeline.

mod common;

use std::collections::HashSet;

use futures::StreamExt;
use retina::client::{PlayOptions, Session, SessionOptions, SetupOptions};
use retina::codec::CodecItem;

const PORTS: usize = 4;
const FRAMES: usize = if cfg!(target_arch = "arm") { 5 } else { 20 };
const NTP_UNIX_OFFSET: u64 = 2_208_988_800;

/// What one session received: the RTP timestamps of its frames, and its sender reports
/// (NTP time, RTP time).
#[derive(Debug, Default)]
struct Received {
    frames: Vec<u32>,
    reports: Vec<(u64, u32)>,
}

fn rtp_time(time_us: u64) -> u32 {
    (time_us as u128 * 90_000 / 1_000_000) as u32
}

/// An NTP timestamp as µs since the Unix epoch.
fn ntp_to_unix_us(ntp: u64) -> u64 {
    let secs = (ntp >> 32) - NTP_UNIX_OFFSET;
    let frac_us = ((ntp & 0xffff_ffff) * 1_000_000) >> 32;
    secs * 1_000_000 + frac_us
}

async fn play(url: url::Url) -> Result<Received, String> {
    let text = |e: retina::Error| e.to_string();
    let mut session = Session::describe(url, SessionOptions::default())
        .await
        .map_err(text)?;
    let video = session
        .streams()
        .iter()
        .position(|s| s.media() == "video" && s.encoding_name() == "jpeg")
        .ok_or("no JPEG video stream in the SDP")?;
    // The default transport is TCP (interleaved).
    session
        .setup(video, SetupOptions::default())
        .await
        .map_err(text)?;
    let mut demuxed = session
        .play(PlayOptions::default())
        .await
        .map_err(text)?
        .demuxed()
        .map_err(text)?;
    let mut received = Received::default();
    // Until the frames are in and at least one sender report (sent after the first frame).
    while received.frames.len() < FRAMES || received.reports.is_empty() {
        let item = tokio::time::timeout(common::PATIENCE, demuxed.next())
            .await
            .map_err(|_| "nothing received within the patience")?
            .ok_or("the stream ended")?
            .map_err(text)?;
        match item {
            CodecItem::VideoFrame(frame) => {
                if !frame.data().starts_with(&[0xff, 0xd8]) {
                    return Err("a frame that is no JPEG file".into());
                }
                // The low 32 bits of retina's extended timestamp are the RTP header's.
                received.frames.push(frame.timestamp().timestamp() as u32);
            }
            CodecItem::Rtcp(rtcp) => {
                for packet in rtcp.pkts() {
                    if let Ok(Some(report)) = packet.as_sender_report() {
                        received
                            .reports
                            .push((report.ntp_timestamp().0, report.rtp_timestamp()));
                    }
                }
            }
            _ => {}
        }
    }
    Ok(received)
}

#[test]
fn retina_plays_four_ports_whose_rtp_timestamps_are_the_frames_timestamps() {
    let fps = common::sim_fps(30.0).to_string();
    let camd = common::start(&["--sim", "--ports", "4", "--fps", &fps]);
    for port in 0..PORTS {
        common::first_frame_meta(camd.addr, port);
    }
    let rtsp = camd.rtsp.expect("camd reported its RTSP address");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let results = runtime.block_on(futures::future::join_all((0..PORTS).map(|port| {
        let url = url::Url::parse(&format!("rtsp://{rtsp}/ports/{port}")).unwrap();
        play(url)
    })));
    let received: Vec<Received> = results
        .into_iter()
        .enumerate()
        .map(|(port, r)| r.unwrap_or_else(|e| panic!("port {port}: {e}")))
        .collect();
    drop(runtime);

    for (port, got) in received.iter().enumerate() {
        // The RTP time of every frame still in the ring, from the camera's timestamps.
        let newest = common::get(camd.addr, &format!("/ports/{port}/meta")).json()["frame"]
            .as_u64()
            .expect("newest frame") as u32;
        let mut camera_times = HashSet::new();
        for n in newest.saturating_sub(FRAMES as u32 * 4 + 200)..=newest {
            let meta = common::get(camd.addr, &format!("/ports/{port}/meta?frame={n}")).json();
            if let Some(us) = meta["timestamp_us"].as_u64() {
                camera_times.insert(rtp_time(us));
            }
        }
        for (i, rtp) in got.frames.iter().enumerate() {
            assert!(
                camera_times.contains(rtp),
                "port {port} frame {i}: RTP time {rtp} is no frame's timestamp"
            );
        }
        assert!(
            got.frames
                .windows(2)
                .all(|w| w[1].wrapping_sub(w[0]) as i32 > 0),
            "port {port}: RTP times rise: {:?}",
            got.frames
        );
        // A sender report says at which capture time its RTP time was (within the NTP
        // fraction's rounding: a 90 kHz tick is 11 µs).
        for &(ntp, rtp) in &got.reports {
            let at = rtp_time(ntp_to_unix_us(ntp));
            assert!(
                at.wrapping_sub(rtp).wrapping_add(1) <= 2,
                "port {port}: report maps NTP {ntp:#x} to {rtp}, the clock says {at}"
            );
        }
    }
    // One timeline: the ports sync together, so every port's RTP times lie on port 0's grid of
    // frame periods (within the µs rounding of the timestamps), wherever each session started.
    let period = (90_000.0 / common::sim_fps(30.0)).round() as i64;
    let firsts: Vec<u32> = received.iter().map(|r| r.frames[0]).collect();
    for (port, first) in firsts.iter().enumerate() {
        let apart = first.wrapping_sub(firsts[0]) as i32 as i64;
        let off_grid = apart.rem_euclid(period);
        assert!(
            off_grid <= 2 || off_grid >= period - 2,
            "port {port} is {apart} ticks from port 0, not a whole number of {period}-tick periods: {firsts:?}"
        );
    }
    assert!(camd.terminate().success());
}
