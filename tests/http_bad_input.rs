//! Bad input on the image server, the real binary: malformed queries, ports, methods and
//! routes get typed JSON errors; a request that is not HTTP, headers over the limit and a
//! client that never finishes its headers are refused without stalling anyone else; imgsrv
//! chains that point nowhere answer as imgsrv does and leave the saved read pointer alone. After
//! all of it the daemon still serves images that decode, and nothing panicked.

mod common;

use std::io::Write;
use std::net::{SocketAddr, TcpStream};

use common::{PATIENCE, get, http};

/// Writes `request` as is and reads the reply until the server closes (a server that refuses
/// the request may close before reading all of it: a failed write or a reset is that close).
fn raw(addr: SocketAddr, request: &[u8]) -> Vec<u8> {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    common::write_unless_closed(&mut stream, request).expect("send");
    common::read_until_closed(&mut stream).expect("read until closed")
}

fn status_line(reply: &[u8]) -> String {
    let end = reply
        .windows(2)
        .position(|w| w == b"\r\n")
        .unwrap_or(reply.len());
    String::from_utf8_lossy(&reply[..end]).into_owned()
}

fn assert_decodes(jpeg: &[u8]) {
    let mut decoder = jpeg_decoder::Decoder::new(jpeg);
    decoder.decode().expect("the image decodes");
}

#[test]
fn bad_requests_get_typed_errors_and_the_daemon_serves_on() {
    let (camd, imgsrv_port) = common::start_with_imgsrv(&[], 1);
    let addr = camd.addr;
    let imgsrv: SocketAddr = ([127, 0, 0, 1], imgsrv_port).into();
    let meta = common::first_frame_meta(addr, 0);
    assert!(meta["frame"].is_u64(), "{meta}");

    // A client that sends half a request head and then nothing: the header read timeout ends it
    // (checked last), while everyone else is served meanwhile.
    let mut stalled = TcpStream::connect(addr).expect("connect");
    stalled.set_read_timeout(Some(PATIENCE)).unwrap();
    stalled
        .write_all(b"GET /ports/0/img HTTP/1.1\r\nHost: x\r\n")
        .unwrap();

    let cases: &[(&str, &str, u16, &str)] = &[
        ("GET", "/ports/0/img?frame=abc", 400, "bad_query"),
        ("GET", "/ports/0/img?frame=-1", 400, "bad_query"),
        ("GET", "/ports/0/img?frame=99999999999", 400, "bad_query"),
        ("GET", "/ports/0/img?exif=maybe", 400, "bad_query"),
        ("GET", "/ports/0/img?bogus=1", 400, "bad_query"),
        ("GET", "/ports/0/mjpeg?every=0", 400, "bad_query"),
        ("GET", "/ports/0/mjpeg?every=1001", 400, "bad_query"),
        ("GET", "/ports/0/meta?frame=1.5", 400, "bad_query"),
        ("GET", "/ports/0/histogram?frame=", 400, "bad_query"),
        ("GET", "/ports/x/img", 400, "bad_port"),
        ("GET", "/ports/-1/meta", 400, "bad_port"),
        ("GET", "/ports/9/img", 404, "no_such_port"),
        ("GET", "/ports/9/mjpeg", 404, "no_such_port"),
        ("GET", "/ports/0/nothing", 404, "not_found"),
        ("GET", "/nowhere", 404, "not_found"),
        ("POST", "/ports/0/img", 405, "method_not_allowed"),
        ("DELETE", "/ports/0/mjpeg", 405, "method_not_allowed"),
        ("PUT", "/api/v1/status", 405, "method_not_allowed"),
        ("POST", "/", 405, "method_not_allowed"),
        ("GET", "/index.htm", 404, "not_found"),
    ];
    for &(method, path, status, code) in cases {
        let reply = http(addr, method, path, None);
        assert_eq!(reply.status, status, "{method} {path}");
        assert_eq!(
            reply.header("content-type"),
            Some("application/json"),
            "{method} {path}"
        );
        let error = reply.json();
        assert_eq!(error["error"], code, "{method} {path}: {error}");
        assert!(
            error["message"].as_str().is_some_and(|m| !m.is_empty()),
            "{method} {path}: {error}"
        );
    }

    // Not HTTP at all, and a head over the 16 KiB limit: refused with a status, then closed.
    let garbage = raw(addr, b"\x16\x03\x01 hello, not HTTP\r\n\r\n");
    assert!(
        status_line(&garbage).starts_with("HTTP/1.1 400"),
        "{:?}",
        status_line(&garbage)
    );
    let big = format!(
        "GET /ports/0/img HTTP/1.1\r\nHost: x\r\nX-Padding: {}\r\n\r\n",
        "a".repeat(20 * 1024)
    );
    let too_big = raw(addr, big.as_bytes());
    assert!(
        status_line(&too_big).starts_with("HTTP/1.1 431"),
        "{:?}",
        status_line(&too_big)
    );

    // imgsrv: a chain that points at no frame answers no_frame; unknown commands are ignored
    // (imgsrv's 1×1 GIF); neither moves the saved read pointer.
    let saved = String::from_utf8(get(imgsrv, "/last/save/frame").body).unwrap();
    let saved: u64 = saved.trim().parse().expect("a frame number");
    let nowhere = get(imgsrv, "/123457/img");
    assert_eq!(nowhere.status, 404);
    assert_eq!(nowhere.json()["error"], "no_frame");
    let ignored = get(imgsrv, "/123457/save/no/such/commands");
    assert_eq!(ignored.status, 200);
    assert_eq!(ignored.header("content-type"), Some("image/gif"));
    let read_pointer = String::from_utf8(get(imgsrv, "/torp/frame").body).unwrap();
    assert_eq!(read_pointer.trim().parse::<u64>().ok(), Some(saved));
    let garbage = raw(imgsrv, b"\x00\x01\x02\r\n\r\n");
    assert!(
        status_line(&garbage).starts_with("HTTP/1.1 400"),
        "{:?}",
        status_line(&garbage)
    );

    // Still serving, on both listeners.
    let image = get(addr, "/ports/0/img");
    assert_eq!(image.status, 200);
    assert_eq!(image.header("content-type"), Some("image/jpeg"));
    assert_decodes(&image.body);
    let image = get(imgsrv, "/img");
    assert_eq!(image.status, 200);
    assert_decodes(&image.body);
    assert_eq!(get(addr, "/api/v1/status").status, 200);

    // The stalled client: closed by the server (hyper answers 408 first, or just closes).
    let rest = common::read_until_closed(&mut stalled)
        .expect("the server ends a connection whose head never completes");
    assert!(
        rest.is_empty() || status_line(&rest).starts_with("HTTP/1.1 408"),
        "{:?}",
        status_line(&rest)
    );

    let log: Vec<String> = camd.log.try_iter().collect();
    assert!(!log.iter().any(|line| line.contains("panicked")), "{log:?}");
    assert!(camd.terminate().success());
}
