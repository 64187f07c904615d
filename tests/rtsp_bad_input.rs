//! Hostile RTSP input against the real camd: every case gets its RTSP status (and its CSeq
//! back when it sent a valid one) or, for what cannot be resynchronised, 400 and a close; a
//! thousand SETUPs stop at the session limit with 503; a mono port is refused with 415; and
//! all the while another client's interleaved stream keeps playing and the daemon keeps
//! answering.

mod common;

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use common::PATIENCE;

/// One answer read off a connection.
#[derive(Debug)]
struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
}

impl Answer {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn session(&self) -> String {
        let value = self.header("Session").expect("a Session header");
        value.split(';').next().unwrap().to_string()
    }
}

fn connect(addr: SocketAddr) -> TcpStream {
    let stream = TcpStream::connect(addr).expect("connect to the RTSP server");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    stream
}

/// Reads one answer (skipping interleaved data); `None` once the server closed.
fn read_answer(stream: &mut TcpStream) -> Option<Answer> {
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    loop {
        match stream.read(&mut byte) {
            Ok(0) => return None,
            Ok(_) => {}
            Err(e) if common::closed_by_peer(&e) => return None,
            Err(e) => panic!("read: {e}"),
        }
        if head.is_empty() && byte[0] == b'$' {
            let mut frame = [0u8; 3];
            stream.read_exact(&mut frame).ok()?;
            let len = u16::from_be_bytes([frame[1], frame[2]]) as usize;
            let mut skip = vec![0u8; len];
            stream.read_exact(&mut skip).ok()?;
            continue;
        }
        head.push(byte[0]);
        if head.ends_with(b"\r\n\r\n") {
            break;
        }
    }
    let text = String::from_utf8_lossy(&head).into_owned();
    let mut lines = text.split("\r\n");
    let status_line = lines.next().unwrap_or("");
    assert!(
        status_line.starts_with("RTSP/1.0 "),
        "status line: {status_line:?}"
    );
    let status = status_line[9..12].parse().expect("status code");
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let length: usize = headers
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("Content-Length"))
        .map_or(0, |(_, v)| v.parse().unwrap());
    let mut body = vec![0u8; length];
    stream.read_exact(&mut body).ok()?;
    Some(Answer { status, headers })
}

/// Sends `request` and reads its answer; `None` if the server closed without answering.
fn exchange(stream: &mut TcpStream, request: &[u8]) -> Option<Answer> {
    if !common::write_unless_closed(stream, request).expect("write") {
        return read_answer(stream);
    }
    read_answer(stream)
}

fn request(method: &str, url: &str, cseq: u32, headers: &[&str]) -> Vec<u8> {
    let mut text = format!("{method} {url} RTSP/1.0\r\nCSeq: {cseq}\r\n");
    for h in headers {
        text.push_str(h);
        text.push_str("\r\n");
    }
    text.push_str("\r\n");
    text.into_bytes()
}

/// What a case must get.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// This status with the request's CSeq; the connection stays open.
    Status(u16),
    /// This status without a CSeq (none was valid), connection open.
    StatusNoCseq(u16),
    /// 400, then the server closes.
    BadThenClose,
}

/// Plays port 0 over an interleaved connection, counting the frames it receives (RTP packets
/// with the marker bit) until told to stop.
fn background_player(addr: SocketAddr, frames: Arc<AtomicU64>, stop: Arc<AtomicBool>) {
    let url = format!("rtsp://{addr}/ports/0");
    let mut stream = connect(addr);
    let describe = exchange(&mut stream, &request("DESCRIBE", &url, 1, &[])).unwrap();
    assert_eq!(describe.status, 200);
    let setup = exchange(
        &mut stream,
        &request(
            "SETUP",
            &format!("{url}/stream=0"),
            2,
            &["Transport: RTP/AVP/TCP;unicast;interleaved=0-1"],
        ),
    )
    .unwrap();
    assert_eq!(setup.status, 200);
    let session = setup.session();
    let play = exchange(
        &mut stream,
        &request("PLAY", &url, 3, &[&format!("Session: {session}")]),
    )
    .unwrap();
    assert_eq!(play.status, 200);
    while !stop.load(Ordering::Acquire) {
        let mut head = [0u8; 4];
        stream.read_exact(&mut head).expect("the stream goes on");
        assert_eq!(head[0], b'$', "only media after PLAY");
        let len = u16::from_be_bytes([head[2], head[3]]) as usize;
        let mut packet = vec![0u8; len];
        stream.read_exact(&mut packet).expect("a whole packet");
        if head[1] == 0 && packet[1] & 0x80 != 0 {
            frames.fetch_add(1, Ordering::Release);
        }
    }
}

/// Waits (on the player's progress, never a fixed time) until it counted `more` frames more.
fn wait_for_frames(frames: &AtomicU64, more: u64) {
    let target = frames.load(Ordering::Acquire) + more;
    let deadline = std::time::Instant::now() + PATIENCE;
    while frames.load(Ordering::Acquire) < target {
        assert!(
            std::time::Instant::now() < deadline,
            "the other client's stream stalled"
        );
        std::thread::yield_now();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[test]
fn hostile_rtsp_input_gets_its_status_and_other_sessions_keep_streaming() {
    let config = "[rtsp]\nmax_sessions = 16\n";
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("camd.toml");
    std::fs::write(&config_path, config).unwrap();
    let fps = common::sim_fps(30.0).to_string();
    let camd = common::start(&[
        "--sim",
        "--ports",
        "2",
        "--fps",
        &fps,
        "--config",
        config_path.to_str().unwrap(),
    ]);
    common::first_frame_meta(camd.addr, 0);
    let addr = camd.rtsp.expect("camd reported its RTSP address");
    let frames = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let player = {
        let (frames, stop) = (frames.clone(), stop.clone());
        std::thread::spawn(move || background_player(addr, frames, stop))
    };
    wait_for_frames(&frames, 3);

    let url = format!("rtsp://{addr}/ports/0");
    let stream0 = format!("{url}/stream=0");
    let big_header = format!("X-Filler: {}", "a".repeat(20_000));
    let cases: Vec<(&str, Vec<u8>, Expect)> = vec![
        (
            "no CSeq",
            b"OPTIONS * RTSP/1.0\r\n\r\n".to_vec(),
            Expect::StatusNoCseq(400),
        ),
        (
            "CSeq not a number",
            b"OPTIONS * RTSP/1.0\r\nCSeq: abc\r\n\r\n".to_vec(),
            Expect::StatusNoCseq(400),
        ),
        (
            "CSeq far too long",
            b"OPTIONS * RTSP/1.0\r\nCSeq: 123456789012345\r\n\r\n".to_vec(),
            Expect::StatusNoCseq(400),
        ),
        (
            "unknown method",
            request("FROBNICATE", &url, 7, &[]),
            Expect::Status(501),
        ),
        (
            "ANNOUNCE",
            request("ANNOUNCE", &url, 7, &[]),
            Expect::Status(405),
        ),
        (
            "RECORD",
            request("RECORD", &url, 7, &[]),
            Expect::Status(405),
        ),
        (
            "REDIRECT",
            request("REDIRECT", &url, 7, &[]),
            Expect::Status(405),
        ),
        (
            "RTSP/2.0",
            b"OPTIONS * RTSP/2.0\r\nCSeq: 7\r\n\r\n".to_vec(),
            Expect::Status(505),
        ),
        (
            "HTTP request",
            b"GET / HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
            Expect::BadThenClose,
        ),
        (
            "binary junk",
            b"\x00\x01\x02\x03\xff\xfe\r\n\r\n".to_vec(),
            Expect::BadThenClose,
        ),
        (
            "request line without URL",
            b"OPTIONS RTSP/1.0\r\nCSeq: 7\r\n\r\n".to_vec(),
            Expect::BadThenClose,
        ),
        (
            "huge header",
            request("OPTIONS", "*", 7, &[&big_header]),
            Expect::BadThenClose,
        ),
        (
            "huge body",
            {
                let mut r =
                    b"SET_PARAMETER * RTSP/1.0\r\nCSeq: 7\r\nContent-Length: 100000\r\n\r\n"
                        .to_vec();
                r.extend(std::iter::repeat_n(b'x', 20_000));
                r
            },
            Expect::BadThenClose,
        ),
        (
            "DESCRIBE of a port camd does not have",
            request("DESCRIBE", &format!("rtsp://{addr}/ports/9"), 7, &[]),
            Expect::Status(404),
        ),
        (
            "DESCRIBE of a port that is no number",
            request("DESCRIBE", &format!("rtsp://{addr}/ports/x"), 7, &[]),
            Expect::Status(404),
        ),
        (
            "DESCRIBE of another path",
            request("DESCRIBE", &format!("rtsp://{addr}/img"), 7, &[]),
            Expect::Status(404),
        ),
        (
            "DESCRIBE of a stream that does not exist",
            request("DESCRIBE", &format!("{url}/stream=1"), 7, &[]),
            Expect::Status(404),
        ),
        (
            "DESCRIBE of *",
            request("DESCRIBE", "*", 7, &[]),
            Expect::Status(404),
        ),
        (
            "SETUP without Transport",
            request("SETUP", &stream0, 7, &[]),
            Expect::Status(461),
        ),
        (
            "SETUP with a garbage Transport",
            request("SETUP", &stream0, 7, &["Transport: ;;;==,,"]),
            Expect::Status(461),
        ),
        (
            "SETUP multicast only",
            request(
                "SETUP",
                &stream0,
                7,
                &["Transport: RTP/AVP;multicast;port=5000-5001"],
            ),
            Expect::Status(461),
        ),
        (
            "SETUP of SRTP",
            request(
                "SETUP",
                &stream0,
                7,
                &["Transport: RTP/SAVP;unicast;client_port=5000-5001"],
            ),
            Expect::Status(461),
        ),
        (
            "SETUP of UDP without client_port",
            request("SETUP", &stream0, 7, &["Transport: RTP/AVP;unicast"]),
            Expect::Status(461),
        ),
        (
            "SETUP of UDP to port 0",
            request(
                "SETUP",
                &stream0,
                7,
                &["Transport: RTP/AVP;unicast;client_port=0-1"],
            ),
            Expect::Status(461),
        ),
        (
            "SETUP of interleaved channel 255",
            request(
                "SETUP",
                &stream0,
                7,
                &["Transport: RTP/AVP/TCP;interleaved=255"],
            ),
            Expect::Status(461),
        ),
        (
            "SETUP of an unknown stream",
            request(
                "SETUP",
                &format!("rtsp://{addr}/ports/7/stream=0"),
                7,
                &["Transport: RTP/AVP/TCP;interleaved=0-1"],
            ),
            Expect::Status(404),
        ),
        (
            "SETUP into an unknown session",
            request(
                "SETUP",
                &stream0,
                7,
                &[
                    "Transport: RTP/AVP/TCP;interleaved=0-1",
                    "Session: 0123456789abcdef",
                ],
            ),
            Expect::Status(454),
        ),
        (
            "PLAY without SETUP",
            request("PLAY", &url, 7, &[]),
            Expect::Status(454),
        ),
        (
            "PLAY of an unknown session",
            request("PLAY", &url, 7, &["Session: nosuchsession"]),
            Expect::Status(454),
        ),
        (
            "PAUSE of an unknown session",
            request("PAUSE", &url, 7, &["Session: nosuchsession"]),
            Expect::Status(454),
        ),
        (
            "TEARDOWN without a session",
            request("TEARDOWN", &url, 7, &[]),
            Expect::Status(454),
        ),
        (
            "GET_PARAMETER of an unknown session",
            request("GET_PARAMETER", &url, 7, &["Session: nosuchsession"]),
            Expect::Status(454),
        ),
        (
            "SET_PARAMETER of a parameter",
            {
                b"SET_PARAMETER * RTSP/1.0\r\nCSeq: 7\r\nContent-Type: text/parameters\r\nContent-Length: 10\r\n\r\nfoo: bar\r\n".to_vec()
            },
            Expect::Status(451),
        ),
    ];
    assert!(cases.len() >= 30);
    for (name, bytes, expect) in &cases {
        let mut stream = connect(addr);
        let answer = exchange(&mut stream, bytes);
        match expect {
            Expect::Status(status) | Expect::StatusNoCseq(status) => {
                let answer = answer.unwrap_or_else(|| panic!("{name}: closed without an answer"));
                assert_eq!(answer.status, *status, "{name}: {answer:?}");
                let cseq = answer.header("CSeq");
                match expect {
                    Expect::Status(_) => assert_eq!(cseq, Some("7"), "{name}"),
                    _ => assert_eq!(cseq, None, "{name}"),
                }
                // The connection is still good for a proper request.
                let next = exchange(&mut stream, &request("OPTIONS", "*", 8, &[]))
                    .unwrap_or_else(|| panic!("{name}: closed after the answer"));
                assert_eq!(next.status, 200, "{name}");
            }
            Expect::BadThenClose => {
                if let Some(answer) = answer {
                    assert_eq!(answer.status, 400, "{name}: {answer:?}");
                    assert!(read_answer(&mut stream).is_none(), "{name}: not closed");
                }
            }
        }
    }
    // Interleaved data from a client (its RTCP) is read and dropped; the requests after it
    // are answered.
    let mut stream = connect(addr);
    let mut bytes = b"$\x01\x00\x04abcd".to_vec();
    bytes.extend(request("OPTIONS", "*", 9, &[]));
    let answer = exchange(&mut stream, &bytes).expect("an answer after interleaved data");
    assert_eq!((answer.status, answer.header("CSeq")), (200, Some("9")));

    // A session plays one port, and a playing session cannot be set up again.
    let mut stream = connect(addr);
    let setup = exchange(
        &mut stream,
        &request(
            "SETUP",
            &stream0,
            1,
            &["Transport: RTP/AVP/TCP;interleaved=0-1"],
        ),
    )
    .unwrap();
    assert_eq!(setup.status, 200, "{setup:?}");
    let session = setup.session();
    let other_port = exchange(
        &mut stream,
        &request(
            "SETUP",
            &format!("rtsp://{addr}/ports/1/stream=0"),
            2,
            &[
                "Transport: RTP/AVP/TCP;interleaved=2-3",
                &format!("Session: {session}"),
            ],
        ),
    )
    .unwrap();
    assert_eq!(other_port.status, 459);
    // Its media are interleaved on this connection: PLAY from another is refused.
    let mut elsewhere = connect(addr);
    let play_elsewhere = exchange(
        &mut elsewhere,
        &request("PLAY", &url, 1, &[&format!("Session: {session}")]),
    )
    .unwrap();
    assert_eq!(play_elsewhere.status, 455);
    let play = exchange(
        &mut stream,
        &request("PLAY", &url, 3, &[&format!("Session: {session}")]),
    )
    .unwrap();
    assert_eq!(play.status, 200);
    assert!(play.header("RTP-Info").is_some_and(|i| i.contains("seq=")));
    let again = exchange(
        &mut stream,
        &request(
            "SETUP",
            &stream0,
            4,
            &[
                "Transport: RTP/AVP/TCP;interleaved=0-1",
                &format!("Session: {session}"),
            ],
        ),
    )
    .unwrap();
    assert_eq!(again.status, 455);
    let teardown = exchange(
        &mut stream,
        &request("TEARDOWN", &url, 5, &[&format!("Session: {session}")]),
    )
    .unwrap();
    assert_eq!(teardown.status, 200);
    drop(stream);

    // A thousand SETUPs: the limit's worth succeed (one is the background player's), the rest
    // are refused with 503 and change nothing.
    let mut stream = connect(addr);
    let (mut accepted, mut refused) = (0, 0);
    for n in 0..1000u32 {
        let channel = (n % 100) * 2;
        let answer = exchange(
            &mut stream,
            &request(
                "SETUP",
                &stream0,
                n + 1,
                &[&format!(
                    "Transport: RTP/AVP/TCP;interleaved={channel}-{}",
                    channel + 1
                )],
            ),
        )
        .expect("an answer to every SETUP");
        match answer.status {
            200 => accepted += 1,
            503 => refused += 1,
            other => panic!("SETUP {n}: {other}"),
        }
    }
    assert_eq!(
        (accepted, refused),
        (15, 985),
        "16 sessions at most, one of them playing"
    );
    // Closing the connection ends its interleaved sessions: places free again.
    drop(stream);
    let mut stream = connect(addr);
    let deadline = std::time::Instant::now() + PATIENCE;
    loop {
        let answer = exchange(
            &mut stream,
            &request(
                "SETUP",
                &stream0,
                1,
                &["Transport: RTP/AVP/TCP;interleaved=0-1"],
            ),
        )
        .unwrap();
        if answer.status == 200 {
            break;
        }
        assert_eq!(answer.status, 503);
        assert!(
            std::time::Instant::now() < deadline,
            "sessions of a closed connection stay"
        );
        // The server ends them when it sees the close: wait on its progress, politely.
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    drop(stream);

    // The other client's stream played on through all of it.
    wait_for_frames(&frames, 3);
    stop.store(true, Ordering::Release);
    player.join().expect("the background player");
    assert!(
        camd.terminate().success(),
        "camd exits cleanly after it all"
    );
}

#[test]
fn a_port_in_mono_or_jp4_is_refused_with_415() {
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("camd.toml");
    std::fs::write(&config_path, "[params]\nCOLOR = 0\n").unwrap();
    let fps = common::sim_fps(30.0).to_string();
    let camd = common::start(&[
        "--sim",
        "--ports",
        "1",
        "--fps",
        &fps,
        "--config",
        config_path.to_str().unwrap(),
    ]);
    let meta = common::first_frame_meta(camd.addr, 0);
    assert_eq!(meta["color"], "mono", "{meta}");
    let addr = camd.rtsp.expect("camd reported its RTSP address");
    let mut stream = connect(addr);
    let answer = exchange(
        &mut stream,
        &request("DESCRIBE", &format!("rtsp://{addr}/ports/0"), 1, &[]),
    )
    .unwrap();
    assert_eq!(answer.status, 415, "{answer:?}");
    assert!(camd.terminate().success());
}
