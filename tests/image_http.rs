//! The image server with real clients: `curl` for `/ports/{p}/img` and imgsrv URLs, `ffmpeg`
//! reading 100 frames from `/mjpeg`, and a deliberately slow MJPEG reader of a ring that is
//! overwritten faster than it reads. Served JPEGs are decoded (jpeg-decoder) and compared with
//! the frame the simulation encoded.

mod common;

use common::mjpeg::Dechunk;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use camd::camera::{CameraSetup, FrameParamsMeta, FrameThread, NoHooks};
use camd::circbuf::store::MetaSlot;
use camd::http::HttpState;
use camd::hw::cmprs::ColorMode;
use camd::images::ImageService;
use camd::sim::{ClockMode, SimConfig, Simulator};

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.len().max(1) as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

fn tool(name: &str) -> &str {
    let found = Command::new("sh")
        .args(["-c", &format!("command -v {name}")])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        found,
        "{name} is not installed (scripts/install-test-deps.sh installs it)"
    );
    name
}

/// An in-process camera (free-running sim, one port) with its HTTP server.
struct Camera {
    sim: Simulator,
    addr: SocketAddr,
    _runtime: tokio::runtime::Runtime,
    _frame_thread: FrameThread,
    images: Option<camd::images::ImagePathHandle>,
}

impl Drop for Camera {
    fn drop(&mut self) {
        if let Some(images) = self.images.take() {
            images.stop();
        }
    }
}

fn camera(ring_bytes: usize, fps: f64) -> Camera {
    let fps = common::sim_fps(fps);
    let sim = Simulator::new(SimConfig {
        ports: 1,
        clock: ClockMode::FreeRunning,
        circbuf_bytes: ring_bytes,
        ..Default::default()
    })
    .expect("simulator");
    sim.keep_source_frames(200);
    let hw = sim.hardware();
    let setup = CameraSetup {
        ports: 1,
        fps,
        initial: common::SMALL_WINDOW.to_vec(),
    };
    let (frame_thread, camera) =
        FrameThread::start_with(hw.clone(), &setup, Box::new(NoHooks)).expect("frame thread");
    let meta = FrameParamsMeta(camera.clone());
    let images = ImageService::start(
        &hw,
        1,
        Arc::new(MetaSlot::new(Arc::new(meta))),
        Duration::from_secs_f64(1.0 / fps),
    )
    .expect("image thread");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let link = {
        let _entered = runtime.enter();
        camd::api::CameraLink::start(camera).expect("camera link")
    };
    let state = Arc::new(HttpState {
        camera: link,
        images: Some(images.service.clone()),
        params_api: None,
        dsi: None,
        rtsp_port: None,
        status_sections: Vec::new(),
        metrics: None,
    });
    let listener = runtime
        .block_on(camd::http::bind("127.0.0.1:0".parse().unwrap()))
        .expect("bind");
    let addr = listener.local_addr().unwrap();
    runtime.spawn(camd::http::serve(
        vec![camd::http::Endpoint::api(listener, state)],
        std::future::pending(),
    ));
    // Wait for the first compressed frame (the scene render comes first: seconds under qemu).
    let mut first = images.service.hub.subscribe(0).expect("port 0");
    runtime
        .block_on(async {
            tokio::time::timeout(
                common::patience(Duration::from_secs(30)),
                first.wait_for(|frame| frame.is_some()),
            )
            .await
            .map(|answer| answer.map(|_| ()))
        })
        .expect("a first frame in time")
        .expect("image hub open");
    Camera {
        sim,
        addr,
        _runtime: runtime,
        _frame_thread: frame_thread,
        images: Some(images),
    }
}

/// Decodes `file` and compares it with the source the sim kept for `frame`.
fn check(sim: &Simulator, frame: u32, file: &[u8]) -> f64 {
    let source = sim
        .source_frame(0, frame)
        .unwrap_or_else(|| panic!("source of frame {frame} kept"));
    let mut decoder = jpeg_decoder::Decoder::new(file);
    let pixels = decoder
        .decode()
        .unwrap_or_else(|e| panic!("frame {frame} does not decode: {e}"));
    let info = decoder.info().unwrap();
    assert_eq!(
        (info.width as usize, info.height as usize),
        (source.encoded_width, source.encoded_height)
    );
    assert_eq!(source.color, ColorMode::Jpeg);
    psnr(&pixels, &source.encoder_input)
}

/// `curl -D -` of a URL: (status, headers lower-cased, body).
fn curl(url: &str) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let dir = tempfile::tempdir().unwrap();
    let (head, body) = (dir.path().join("h"), dir.path().join("b"));
    let max_time = common::patience(Duration::from_secs(10))
        .as_secs()
        .to_string();
    let out = Command::new(tool("curl"))
        .args(["-s", "--max-time", &max_time, "-D"])
        .arg(&head)
        .arg("-o")
        .arg(&body)
        .arg(url)
        .status()
        .expect("curl runs");
    assert!(out.success(), "curl {url}: {out}");
    let head = std::fs::read_to_string(head).unwrap();
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    (status, headers, std::fs::read(body).unwrap())
}

fn header<'a>(headers: &'a [(String, String)], name: &str) -> Option<&'a str> {
    headers
        .iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| v.as_str())
}

#[test]
fn curl_gets_frames_that_match_the_source() {
    // A 256 KiB ring: old frames are overwritten within a second.
    let cam = camera(256 << 10, 30.0);
    let base = format!("http://{}", cam.addr);
    let (_, first_headers, _) = curl(&format!("{base}/ports/0/img"));
    let first_frame: u32 = header(&first_headers, "x-frame-number")
        .expect("x-frame-number")
        .parse()
        .unwrap();
    // Let the small ring fill (each request waits on the server for its frame to arrive).
    for later in [8, 16] {
        curl(&format!("{base}/ports/0/img?frame={}", first_frame + later));
    }
    let (status, headers, body) = curl(&format!("{base}/ports/0/img"));
    assert_eq!(status, 200);
    assert_eq!(header(&headers, "content-type"), Some("image/jpeg"));
    assert_eq!(header(&headers, "cache-control"), Some("no-store"));
    assert_eq!(
        header(&headers, "content-length"),
        Some(body.len().to_string().as_str())
    );
    assert!(header(&headers, "x-timestamp").is_some_and(|t| t.contains('.')));
    let frame: u32 = header(&headers, "x-frame-number").unwrap().parse().unwrap();

    // A frame a few ahead: the request waits for it. Every frame is fetched before any is
    // decoded and compared: decoding is slow under emulation, and the ring laps within a second.
    // (A frame the simulated compressor skipped on an overloaded machine answers
    // "not_compressed"; then the next one is asked for.)
    let mut ahead = frame + 3;
    let (ahead_status, ahead_headers, ahead_body) = loop {
        let reply = curl(&format!("{base}/ports/0/img?frame={ahead}"));
        let skipped = reply.0 == 404
            && serde_json::from_slice::<serde_json::Value>(&reply.2)
                .is_ok_and(|e| e["error"] == "not_compressed");
        if !skipped || ahead >= frame + 8 {
            break reply;
        }
        ahead += 1;
    };
    // Older frames: from snapshots, or streamed from the ring; all match.
    let older: Vec<_> = (1..=12)
        .map(|back| {
            let (status, _, body) =
                curl(&format!("{base}/ports/0/img?frame={}&exif=0", ahead - back));
            (ahead - back, status, body)
        })
        .collect();

    let q = check(&cam.sim, frame, &body);
    assert!(q >= 35.0, "PSNR {q:.1}");
    assert_eq!(
        ahead_status,
        200,
        "{}",
        String::from_utf8_lossy(&ahead_body)
    );
    assert_eq!(
        header(&ahead_headers, "x-frame-number"),
        Some(ahead.to_string().as_str())
    );
    assert!(check(&cam.sim, ahead, &ahead_body) >= 35.0);
    let mut served = 0;
    for (older_frame, status, body) in &older {
        if *status == 200 {
            assert!(check(&cam.sim, *older_frame, body) >= 35.0);
            served += 1;
        } else {
            assert_eq!(*status, 404);
        }
    }
    // How many are still in the ring depends on timing; the newest of them always is.
    assert!(served >= 1, "served {served} of 12 recent frames");

    // Long gone: JSON 404 "overwritten". How many frames the 256 KiB ring (and the snapshots,
    // half of it) hold depends on the JPEG sizes, so wait, frame by frame on the server, until
    // the first frame served has been lapped — bounded by 25 rings' worth of small frames.
    let mut later = ahead;
    let (status, headers, body) = loop {
        let reply = curl(&format!("{base}/ports/0/img?frame={first_frame}"));
        if reply.0 != 200 || later > ahead + 400 {
            break reply;
        }
        later += 8;
        curl(&format!("{base}/ports/0/img?frame={later}"));
    };
    assert_eq!(status, 404);
    assert_eq!(header(&headers, "content-type"), Some("application/json"));
    let error: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(error["error"], "overwritten");
    // Bad input: JSON 400 / 404.
    assert_eq!(curl(&format!("{base}/ports/0/img?frame=abc")).0, 400);
    assert_eq!(curl(&format!("{base}/ports/7/img")).0, 404);
    assert_eq!(
        curl(&format!("{base}/ports/0/img?frame={}", later + 1000)).0,
        404
    );

    // Metadata and histograms.
    let (status, _, body) = curl(&format!("{base}/ports/0/meta"));
    assert_eq!(status, 200);
    let meta: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(meta["frame"].as_u64().unwrap() > ahead as u64);
    assert_eq!(meta["width"], 320);
    assert_eq!(meta["quality"], 90);
    assert_eq!(meta["histogram"].as_array().map(Vec::len), Some(4));
    let (status, _, body) = curl(&format!("{base}/ports/0/histogram"));
    assert_eq!(status, 200);
    let hist: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let bins = hist["colors"][0]["bins"].as_array().unwrap();
    assert_eq!(bins.len(), 256);
    let total: u64 = bins.iter().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, 320 * 240 / 4);
}

/// Reads one multipart part: (frame, body).
fn read_part(reader: &mut impl BufRead) -> Option<(u32, Vec<u8>)> {
    let part = common::mjpeg::read_part(reader)?;
    Some((part.header("x-frame-number")?, part.body))
}

fn mjpeg_connect(addr: SocketAddr, query: &str) -> BufReader<TcpStream> {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(common::patience(Duration::from_secs(10))))
        .unwrap();
    write!(
        stream,
        "GET /ports/0/mjpeg{query} HTTP/1.1\r\nHost: x\r\n\r\n"
    )
    .unwrap();
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    assert!(line.starts_with("HTTP/1.1 200"), "{line}");
    loop {
        line.clear();
        reader.read_line(&mut line).unwrap();
        if line.trim().is_empty() {
            break;
        }
        if line.to_ascii_lowercase().starts_with("content-type") {
            assert!(line.contains("multipart/x-mixed-replace"), "{line}");
        }
    }
    reader
}

const SLOW_PARTS: u32 = 20;

#[test]
fn slow_mjpeg_client_skips_to_the_newest_and_never_gets_a_bad_frame() {
    // A 128 KiB ring at 60 fps is overwritten several times a second.
    let cam = camera(128 << 10, 60.0);
    let fast = std::thread::spawn({
        let addr = cam.addr;
        move || {
            let reader = mjpeg_connect(addr, "");
            let mut parts = BufReader::new(Dechunk::new(reader));
            let mut frames = Vec::new();
            let deadline = Instant::now() + common::patience(Duration::from_secs(20));
            while frames.len() < 60 && Instant::now() < deadline {
                let Some((frame, body)) = read_part(&mut parts) else {
                    break;
                };
                frames.push((frame, body));
            }
            frames
        }
    });
    // The slow client reads 2 KiB every 5 ms (≈ 400 KB/s, below the stream's rate).
    let reader = mjpeg_connect(cam.addr, "?every=1");
    let mut slow = BufReader::with_capacity(2048, Dechunk::new(reader));
    let (mut received, mut skipped) = (0u32, 0u32);
    let mut last: Option<u32> = None;
    let deadline = Instant::now() + common::patience(Duration::from_secs(30));
    let mut checked = Vec::new();
    // 20 parts: the first ≈ 100 KB (the receive window and the send buffer, ≈ 10 parts) are
    // in the kernel before any skipping can start.
    while received < SLOW_PARTS && Instant::now() < deadline {
        let Some((frame, body)) = read_part(&mut SlowRead(&mut slow)) else {
            break;
        };
        if let Some(l) = last {
            assert!(frame > l, "frames in order");
            skipped += frame - l - 1;
        }
        last = Some(frame);
        received += 1;
        checked.push((frame, body));
    }
    for (frame, body) in &checked {
        let q = check(&cam.sim, *frame, body);
        assert!(q >= 35.0, "slow client frame {frame}: {q:.1} dB");
    }
    let fast_frames = fast.join().unwrap();
    for (frame, body) in fast_frames.iter().step_by(10) {
        assert!(check(&cam.sim, *frame, body) >= 35.0);
    }
    eprintln!(
        "slow MJPEG client: {received} frames, {skipped} skipped; fast client: {} frames",
        fast_frames.len()
    );
    assert_eq!(received, SLOW_PARTS);
    assert!(skipped > 0, "the slow client should have skipped frames");
    assert!(
        fast_frames.len() >= 60,
        "the fast client was held up: {}",
        fast_frames.len()
    );
}

/// A client that ends multipart parts at their delimiter (Firefox) shows a part only once the
/// delimiter after it has arrived: each part's closing delimiter goes out with the part, not
/// with the next frame (else such a client would always show the frame before the newest).
#[test]
fn each_mjpeg_part_is_closed_by_its_delimiter_when_it_is_sent() {
    let cam = camera(256 << 10, common::sim_fps(10.0));
    // Every 1000th frame: the part after the first is 100 s away.
    let reader = mjpeg_connect(cam.addr, "?every=1000");
    let mut parts = BufReader::new(Dechunk::new(reader));
    let (frame, body) = read_part(&mut parts).expect("the first part");
    assert!(check(&cam.sim, frame, &body) >= 35.0);
    let mut after = [0u8; 15];
    parts
        .read_exact(&mut after)
        .expect("the part's closing delimiter, before the next part is due");
    assert_eq!(&after, b"\r\n--camdframe\r\n");
}

/// Reads through with a pause per read (a slow network).
struct SlowRead<'a, R>(&'a mut R);

impl<R: BufRead> Read for SlowRead<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        std::thread::sleep(Duration::from_millis(5));
        let n = buf.len().min(2048);
        self.0.read(&mut buf[..n])
    }
}

impl<R: BufRead> BufRead for SlowRead<'_, R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.0.fill_buf()
    }
    fn consume(&mut self, amt: usize) {
        if amt > 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        self.0.consume(amt)
    }
}

#[test]
fn ffmpeg_reads_100_mjpeg_frames_and_imgsrv_urls_work() {
    let (camd, imgsrv_base) = common::start_with_imgsrv(&[], 2);
    let url = format!("http://{}/ports/0/mjpeg", camd.addr);
    let rw_timeout_us = common::patience(Duration::from_secs(10))
        .as_micros()
        .to_string();
    let out = Command::new(tool("ffmpeg"))
        .args([
            "-nostdin",
            "-loglevel",
            "error",
            "-rw_timeout",
            &rw_timeout_us,
            "-i",
            &url,
        ])
        .args(["-frames:v", "100", "-f", "null", "-"])
        .output()
        .expect("ffmpeg runs");
    assert!(
        out.status.success() && out.stderr.is_empty(),
        "ffmpeg: {} {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );

    let imgsrv = format!("http://127.0.0.1:{imgsrv_base}");
    let (status, headers, body) = curl(&format!("{imgsrv}/towp/wait/img"));
    assert_eq!(status, 200);
    assert_eq!(header(&headers, "access-control-allow-origin"), Some("*"));
    let mut decoder = jpeg_decoder::Decoder::new(&body[..]);
    decoder.decode().expect("imgsrv img decodes");
    assert_eq!(decoder.info().unwrap().width, 640);
    let (_, _, body) = curl(&format!("{imgsrv}/pointers"));
    let xml = String::from_utf8(body).unwrap();
    assert!(
        xml.contains("<write_pointer>") && xml.contains("<frame>"),
        "{xml}"
    );
    let (_, _, body) = curl(&format!("{imgsrv}/prev/meta"));
    let xml = String::from_utf8(body).unwrap();
    assert!(
        xml.contains("<valid>1</valid>") && xml.contains("<quality>90</quality>"),
        "{xml}"
    );
    let (_, headers, body) = curl(&format!("{imgsrv}/towp/save"));
    assert_eq!(header(&headers, "content-type"), Some("image/gif"));
    assert_eq!(&body[..6], b"GIF89a");
    let (status, headers, _) = curl(&format!("{imgsrv}/last/simg"));
    assert_eq!(status, 200);
    assert!(header(&headers, "content-disposition").is_some_and(|v| v.contains("elphelimg_")));
    let (_, _, body) = curl(&format!("{imgsrv}/towp/wframe"));
    let frame: i64 = String::from_utf8(body).unwrap().trim().parse().unwrap();
    assert!(frame > 0);
    // Port 1's listener serves port 1.
    let (status, _, _) = curl(&format!("http://127.0.0.1:{}/img", imgsrv_base + 1));
    assert_eq!(status, 200);
    // The main server too, through curl.
    let (status, _, body) = curl(&format!("http://{}/ports/1/img", camd.addr));
    assert_eq!(status, 200);
    jpeg_decoder::Decoder::new(&body[..])
        .decode()
        .expect("decodes");
}
