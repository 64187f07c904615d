//! Hostile and malformed input on the control socket, against the real binary: every request
//! gets a clear, typed error (or, for floods that are not lines at all, a clean close), the
//! daemon stays up, a client working alongside is never held up, and no parameter has changed
//! afterwards.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde_json::{Map, Value, json};

use camd::control::client::Client;
use common::PATIENCE;
use common::control::{ControlRig, call, frame_now};

/// Every writable parameter (frame and global) at the current frame and 20 frames ahead.
fn snapshot(client: &mut Client) -> Value {
    let table = call(client, "params", Value::Null);
    let names: Vec<String> = table["params"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|row| row["read_only"] == false)
        .map(|row| row["name"].as_str().unwrap().to_string())
        .collect();
    assert!(names.len() > 20, "{names:?}");
    let mut out = Map::new();
    for frame in ["now", "+20"] {
        let values = call(
            client,
            "get",
            json!({"port": 0, "frame": frame, "names": names}),
        );
        out.insert(frame.into(), values["values"].clone());
    }
    Value::Object(out)
}

/// Sends raw `bytes` on a fresh connection and returns everything the daemon sends back
/// until it closes the connection.
fn exchange_until_close(rig: &ControlRig, bytes: Vec<u8>) -> String {
    let mut stream = UnixStream::connect(&rig.socket).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut writer = stream.try_clone().unwrap();
    // The daemon may close before everything is written (EPIPE for the writer, and a reset
    // after its last line for the reader): write from a thread.
    let sender = std::thread::spawn(move || common::write_unless_closed(&mut writer, &bytes));
    let received =
        common::read_until_closed(&mut stream).expect("the daemon closes the connection");
    sender
        .join()
        .expect("the sender thread")
        .expect("writes fail only by the daemon's close");
    String::from_utf8_lossy(&received).into_owned()
}

/// How the daemon took a new control connection that sent one `status` request.
enum Admission {
    /// Answered: the connection is served (kept open by the caller).
    Served(UnixStream),
    /// Closed: the refusal line if it was read before the close (the daemon may close before
    /// the request is written or read, so the client may see EPIPE, ECONNRESET or a bare end of
    /// stream instead).
    Refused(Option<Value>),
}

fn connect_and_ask_status(socket: &std::path::Path) -> Admission {
    let mut stream = UnixStream::connect(socket).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    // A failed write is the refusal's close; the refusal line may still be there to read.
    common::write_unless_closed(&mut stream, b"{\"id\":1,\"op\":\"status\"}\n")
        .expect("write the request");
    let mut line = String::new();
    match BufReader::new(&stream).read_line(&mut line) {
        Ok(0) => return Admission::Refused(None),
        Ok(_) => {}
        Err(e) if common::closed_by_peer(&e) => return Admission::Refused(None),
        Err(e) => panic!("reading the answer to status: {e}"),
    }
    let answer: Value = serde_json::from_str(&line).expect("a JSON answer");
    if answer["ok"] == true {
        Admission::Served(stream)
    } else {
        Admission::Refused(Some(answer))
    }
}

/// Raises its flag when dropped, so that background clients stop when the test ends, by a
/// panic too.
struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

fn first_error(text: &str) -> Value {
    let line = text
        .lines()
        .next()
        .unwrap_or_else(|| panic!("no answer before close"));
    let answer: Value = serde_json::from_str(line).expect("JSON answer");
    assert_eq!(answer["ok"], false, "{answer}");
    answer
}

/// Deterministic bytes that are never valid JSON (each line starts with 0xFF).
fn garbage_lines(lines: usize, seed: u64) -> Vec<u8> {
    let mut state = seed;
    let mut out = Vec::new();
    for _ in 0..lines {
        out.push(0xFF);
        for _ in 0..120 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let byte = (state >> 24) as u8;
            out.push(if byte == b'\n' { 0 } else { byte });
        }
        out.push(b'\n');
    }
    out
}

/// An HTTP request (method, path, body) and the status and error code it must get.
type HttpCase = (
    &'static str,
    &'static str,
    Option<&'static [u8]>,
    u16,
    &'static str,
);

/// The daemon's client limit in this test.
const MAX_CLIENTS: u64 = 24;

#[test]
fn hostile_input_gets_clear_errors_and_changes_nothing() {
    let rig = ControlRig::start(
        &["--ports", "1", "--fps", "20"],
        Some(&format!("[control]\nmax_clients = {MAX_CLIENTS}\n")),
    );
    let mut checker = rig.client();
    // Past the start-up sequence (the compressor starts 3 frames after the daemon programmed
    // the sensor, at a frame that depends on how fast it started: later under qemu), and a few
    // frames into the past ring, so that "-1" is a kept frame.
    call(&mut checker, "wait", json!({"port": 0, "frame": "+4"}));
    let before = snapshot(&mut checker);

    // A well-behaved client works throughout; any error or stall of it fails the test. It
    // reports instead of panicking: if the test fails elsewhere first, the daemon goes away under
    // it, and that must not add a second, misleading failure.
    let stop = Arc::new(AtomicBool::new(false));
    let _stop_observer = StopOnDrop(stop.clone());
    let observer = {
        let mut client = rig.client();
        let stop = stop.clone();
        std::thread::spawn(move || -> Result<u64, String> {
            let mut rounds = 0u64;
            let mut last = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let tick = client
                    .call("wait", json!({"port": 0, "frame": "+1"}))
                    .map_err(|e| format!("wait: {e}"))?;
                let frame = tick["frame"]
                    .as_u64()
                    .ok_or(format!("wait answered {tick}"))?;
                if frame <= last {
                    return Err(format!("frame {frame} after frame {last}"));
                }
                last = frame;
                client
                    .call("get", json!({"port": 0, "names": ["EXPOS"]}))
                    .map_err(|e| format!("get: {e}"))?;
                rounds += 1;
            }
            Ok(rounds)
        })
    };
    // A half line that never completes is cut off after the line timeout (10 s).
    let stalled = {
        let socket = rig.socket.clone();
        std::thread::spawn(move || -> std::io::Result<String> {
            let mut stream = UnixStream::connect(&socket)?;
            stream.set_read_timeout(Some(PATIENCE))?;
            stream.write_all(br#"{"id":1,"op":"set","port":0,"par"#)?;
            let mut text = String::new();
            stream.read_to_string(&mut text)?;
            Ok(text)
        })
    };

    let now = frame_now(&mut checker, 0);
    let long_id = "x".repeat(200);
    let too_many: Map<String, Value> = (0..257)
        .map(|i| (format!("SENSOR_REG_{i:02X}x"), Value::from(1)))
        .collect();
    let nested = format!(
        r#"{{"id":1,"op":"status","x":{}{}}}"#,
        "[".repeat(300),
        "]".repeat(300)
    );
    let set = |extra: &str| format!(r#"{{"id":1,"op":"set","port":0{extra}}}"#);
    // (request line, expected error code, whether the answer must carry id 1)
    fn case(line: impl AsRef<[u8]>, code: &str, with_id: bool) -> (Vec<u8>, &str, bool) {
        (line.as_ref().to_vec(), code, with_id)
    }
    // Whether the error answer must carry the request's id.
    const ID: bool = true;
    const NO_ID: bool = false;
    #[rustfmt::skip] // a table: one case per line
    let cases: Vec<(Vec<u8>, &str, bool)> = vec![
        case("not json at all", "invalid_json", NO_ID),
        case("{", "invalid_json", NO_ID),
        case(r#"{"id":1,"op":"get","port":0,}"#, "invalid_json", NO_ID),
        case(r#"{"id":1,"op":"status"} {"id":2,"op":"status"}"#, "invalid_json", NO_ID),
        case("{\"id\":1,\"op\":\"status\"}\0", "invalid_json", NO_ID),
        case("[]", "bad_request", NO_ID),
        case(r#""status""#, "bad_request", NO_ID),
        case("42", "bad_request", NO_ID),
        case("null", "bad_request", NO_ID),
        case("{}", "bad_request", NO_ID),
        case(r#"{"id":1}"#, "bad_request", ID),
        case(r#"{"id":{"a":1},"op":"status"}"#, "bad_request", NO_ID),
        case(r#"{"id":1.5,"op":"status"}"#, "bad_request", NO_ID),
        case(format!(r#"{{"id":"{long_id}","op":"status"}}"#), "bad_request", NO_ID),
        case(r#"{"id":1,"id":2,"op":"status"}"#, "bad_request", NO_ID),
        case(r#"{"id":1,"op":"frobnicate"}"#, "unknown_op", ID),
        case(r#"{"id":1,"op":"SET","port":0,"params":{"EXPOS":1}}"#, "unknown_op", ID),
        case(r#"{"id":1,"op":7}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"status","extra":true}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"status","token":5}"#, "bad_request", ID),
        case(nested, "invalid_json", NO_ID),
        case(set(r#","params":{"EXPOS":"2000"}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":true}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":-1}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":4294967296}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":2000.5}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":NaN}"#), "invalid_json", NO_ID),
        case(set(r#","params":{"EXPOS":Infinity}"#), "invalid_json", NO_ID),
        case(set(r#","params":{"EXPOS":-Infinity}"#), "invalid_json", NO_ID),
        case(set(r#","params":{"EXPOS":1e999}"#), "invalid_json", NO_ID),
        case(set(r#","params":{"EXPOS":1000,"EXPOS":3000}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":{"value":1,"value":2}}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":1000,"expos":3000}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":1000,"141":3000}"#), "bad_request", ID),
        case(set(r#","params":{"NOPE":1}"#), "unknown_parameter", ID),
        case(set(r#","params":{"EXPOS":1000,"NOPE":1}"#), "unknown_parameter", ID),
        case(set(r#","params":{"SENSOR":1}"#), "read_only", ID),
        case(set(r#","params":{"EXPOS":1000,"ACTUAL_WIDTH":5}"#), "read_only", ID),
        case(set(r#","params":{"EXPOS":0}"#), "out_of_range", ID),
        case(set(r#","params":{"EXPOS":1000,"WOI_WIDTH":99999}"#), "out_of_range", ID),
        case(set(r#","params":{"EXPOS":{"value":1,"start":40,"width":1}}"#), "bad_request", ID),
        case(set(r#","params":{"TRIG":{"value":9,"start":0,"width":2}}"#), "out_of_range", ID),
        case(set(r#","params":{}"#), "bad_request", ID),
        case(set(r#","params":[1,2]"#), "bad_request", ID),
        case(set(""), "bad_request", ID),
        case(
            format!(
                r#"{{"id":1,"op":"set","port":0,"params":{}}}"#,
                Value::Object(too_many)
            ),
            "bad_request",
            ID,
        ),
        case(set(r#","frame":-5,"params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":4294967296,"params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":"+99999999999","params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":"+4294967296","params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":"tomorrow","params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":"now","params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":"+2000000","params":{"EXPOS":1000}"#), "too_early", ID),
        case(
            set(&format!(
                r#","frame":{},"params":{{"EXPOS":1000}}"#,
                now + 3_000_000
            )),
            "too_early",
            ID,
        ),
        case(set(r#","frame":"+0","params":{"EXPOS":1000}"#), "too_late", ID),
        case(
            set(&format!(
                r#","frame":{},"params":{{"EXPOS":1000}}"#,
                now.saturating_sub(10)
            )),
            "too_late",
            ID,
        ),
        case(r#"{"id":1,"op":"set","port":9,"params":{"EXPOS":1000}}"#, "no_such_port", ID),
        case(r#"{"id":1,"op":"set","port":-1,"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"set","port":"0","params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"set","ports":[0,0],"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"set","port":0,"ports":[0],"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(set(r#","params":{"EXPOS":1000},"options":{"force_new":"yes"}"#), "bad_request", ID),
        case(set(r#","params":{"EXPOS":1000},"options":{"later":true}"#), "bad_request", ID),
        case(r#"{"id":1,"op":"get","port":0,"frame":"-100000","names":["EXPOS"]}"#, "no_longer_available", ID),
        case(r#"{"id":1,"op":"get","port":0,"names":["NOPE"]}"#, "unknown_parameter", ID),
        case(r#"{"id":1,"op":"get","port":0,"frame":"-1","names":["TRIG_DELAY"]}"#, "not_kept", ID),
        case(r#"{"id":1,"op":"get","port":0,"frame":"+2000000"}"#, "too_early", ID),
        case(r#"{"id":1,"op":"get","port":0,"names":"EXPOS"}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"+2000000"}"#, "too_early", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"soon"}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"+1","timeout_ms":-1}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"subscribe","events":["frame","bogus"]}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"params","all":"yes"}"#, "bad_request", ID),
        // Frames, ports, ids and timeouts past their integer ranges.
        case(r#"{"id":1,"op":"get","port":0,"frame":4294967296}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"get","port":0,"frame":"-4294967296"}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":-1}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"+4294967296"}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"now"}"#, "bad_request", ID),
        case(set(r#","frame":"+-1","params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":1.0,"params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":true,"params":{"EXPOS":1000}"#), "bad_request", ID),
        case(set(r#","frame":-Infinity,"params":{"EXPOS":1000}"#), "invalid_json", NO_ID),
        case(r#"{"id":1,"op":"set","port":4294967296,"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"set","port":256,"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"set","ports":[],"params":{"EXPOS":1000}}"#, "bad_request", ID),
        case(r#"{"id":18446744073709551616,"op":"status"}"#, "bad_request", NO_ID),
        case(r#"{"id":1,"op":"wait","port":0,"frame":"+1","timeout_ms":86400001}"#, "bad_request", ID),
        // Bit fields that do not fit, or are half given.
        case(set(r#","params":{"TRIG":{"value":1,"start":4,"width":0}}"#), "bad_request", ID),
        case(set(r#","params":{"TRIG":{"value":1,"start":30,"width":8}}"#), "bad_request", ID),
        case(set(r#","params":{"TRIG":{"value":1,"start":2}}"#), "bad_request", ID),
        case(set(r#","params":{"TRIG":{"value":1,"mask":3}}"#), "bad_request", ID),
        // Names: too many, too long, empty, twice.
        case(
            format!(
                r#"{{"id":1,"op":"get","port":0,"names":{}}}"#,
                json!(vec!["EXPOS"; 257])
            ),
            "bad_request",
            ID,
        ),
        case(set(&format!(r#","params":{{"{}":1}}"#, "E".repeat(65))), "bad_request", ID),
        case(set(r#","params":{"":1}"#), "bad_request", ID),
        case(r#"{"id":1,"op":"get","port":0,"names":["EXPOS","expos"]}"#, "bad_request", ID),
        case(format!(r#"{{"id":1,"op":"status","token":"{}"}}"#, "t".repeat(600)), "bad_request", ID),
        // Subscriptions to what cannot be reported.
        case(r#"{"id":1,"op":"subscribe","names":["TRIG_DELAY"]}"#, "not_kept", ID),
        case(r#"{"id":1,"op":"subscribe","ports":[9]}"#, "no_such_port", ID),
        case(r#"{"id":1,"op":"subscribe","events":[]}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"subscribe","events":["frame","frame"]}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"get","port":0,"frame":"asap"}"#, "bad_request", ID),
        case(r#"{"id":1,"op":"unsubscribe","all":true}"#, "bad_request", ID),
        // An op with a NUL appended, and a byte-order mark before the object.
        case(r#"{"id":1,"op":"set\u0000","port":0,"params":{"EXPOS":1000}}"#, "unknown_op", ID),
        (
            b"\xEF\xBB\xBF{\"id\":1,\"op\":\"status\"}".to_vec(),
            "invalid_json",
            NO_ID,
        ),
        // Invalid UTF-8 inside a string.
        (
            b"{\"id\":1,\"op\":\"\xff\xfe\"}".to_vec(),
            "invalid_json",
            NO_ID,
        ),
    ];
    let mut hostile = rig.client();
    for (line, expected, has_id) in &cases {
        hostile.send_raw(line).unwrap();
        hostile.send_raw(b"\n").unwrap();
        let answer = hostile.next_message().expect("an answer");
        let shown: String = String::from_utf8_lossy(line).chars().take(120).collect();
        assert_eq!(answer["ok"], false, "{shown}: {answer}");
        assert_eq!(answer["error"], *expected, "{shown}: {answer}");
        assert!(
            answer["message"].as_str().is_some_and(|m| !m.is_empty()),
            "{shown}: {answer}"
        );
        if *has_id {
            assert_eq!(answer["id"], 1, "{shown}: {answer}");
        }
    }
    let mut count = cases.len();

    // Binary garbage, several lines of it: each an error, and the connection goes on.
    hostile
        .send_raw(&garbage_lines(20, 0x9E37_79B9_7F4A_7C15))
        .unwrap();
    for _ in 0..20 {
        let answer = hostile.next_message().expect("an answer");
        assert_eq!(answer["error"], "invalid_json", "{answer}");
    }
    call(&mut hostile, "status", Value::Null);
    count += 1;

    // The HTTP routes: the same parser and the same codes, as HTTP statuses.
    let http_cases: [HttpCase; 10] = [
        (
            "POST",
            "/api/v1/ports/0/params",
            Some(b"{\"params\":"),
            400,
            "invalid_json",
        ),
        (
            "POST",
            "/api/v1/ports/0/params",
            Some(br#"{"id":1,"params":{"EXPOS":1000}}"#),
            400,
            "bad_request",
        ),
        (
            "POST",
            "/api/v1/ports/0/params",
            Some(br#"{"params":{"EXPOS":1000,"EXPOS":2000}}"#),
            400,
            "bad_request",
        ),
        (
            "POST",
            "/api/v1/ports/0/params",
            Some(br#"{"params":{"EXPOS":NaN}}"#),
            400,
            "invalid_json",
        ),
        (
            "POST",
            "/api/v1/ports/9/params",
            Some(br#"{"params":{"EXPOS":1000}}"#),
            404,
            "no_such_port",
        ),
        (
            "POST",
            "/api/v1/ports/0/params",
            Some(br#"{"frame":"+0","params":{"EXPOS":1000}}"#),
            409,
            "too_late",
        ),
        (
            "GET",
            "/api/v1/ports/0/params?frame=%2B4294967296",
            None,
            400,
            "bad_request",
        ),
        (
            "GET",
            "/api/v1/ports/0/params?frame=1&frame=2",
            None,
            400,
            "bad_request",
        ),
        (
            "GET",
            "/api/v1/ports/0/params?names=EXPOS&token=x",
            None,
            400,
            "bad_request",
        ),
        ("GET", "/api/v1/ports/-1/params", None, 400, "bad_request"),
    ];
    for (method, path, body, status, expected) in http_cases {
        let reply = common::http(rig.camd.addr, method, path, body);
        let answer = reply.json();
        assert_eq!(
            (reply.status, answer["error"].as_str()),
            (status, Some(expected)),
            "{method} {path}: {answer}"
        );
    }
    count += http_cases.len();

    // An over-long line: an error, then the connection is closed.
    let mut long = br#"{"id":1,"op":"status","pad":""#.to_vec();
    long.extend(std::iter::repeat_n(b'a', 70 * 1024));
    long.extend(b"\"}\n");
    let text = exchange_until_close(&rig, long);
    assert_eq!(first_error(&text)["error"], "line_too_long");
    count += 1;

    // A flood without newlines: the same, after at most 64 KiB read.
    let text = exchange_until_close(&rig, vec![b'{'; 4 << 20]);
    assert_eq!(first_error(&text)["error"], "line_too_long");
    count += 1;
    let mut binary = garbage_lines(1024, 7);
    binary.retain(|&b| b != b'\n');
    let text = exchange_until_close(&rig, binary);
    assert_eq!(first_error(&text)["error"], "line_too_long");
    count += 1;

    // Half a transaction, then gone: nothing happens.
    {
        let mut stream = UnixStream::connect(&rig.socket).unwrap();
        stream
            .write_all(br#"{"id":1,"op":"set","port":0,"frame":"+5","params":{"EXPOS":12"#)
            .unwrap();
    }
    count += 1;

    // A client that sends and never reads its answers stalls only itself.
    {
        let stream = UnixStream::connect(&rig.socket).unwrap();
        let mut writer = stream.try_clone().unwrap();
        let flooder = std::thread::spawn(move || {
            let line = b"{\"id\":1,\"op\":\"params\",\"all\":true}\n";
            for _ in 0..100_000 {
                if writer.write_all(line).is_err() {
                    break;
                }
            }
        });
        // Several frames go by for everyone else while it is stuck.
        let start = frame_now(&mut checker, 0);
        call(&mut checker, "wait", json!({"port": 0, "frame": start + 5}));
        call(&mut checker, "status", Value::Null);
        stream.shutdown(std::net::Shutdown::Both).unwrap();
        flooder.join().unwrap();
    }
    count += 1;

    let cut = stalled
        .join()
        .expect("the stalled client's thread")
        .expect("the stalled client reads until the daemon closes");
    assert_eq!(first_error(&cut)["error"], "timeout", "{cut}");
    count += 1;

    // Past the client limit: a clear refusal, and room again once clients leave.
    {
        // Once the daemon has seen the closed connections go, only the checker, the observer
        // and the hostile client are left: the limit leaves room for exactly this many more.
        const OWN_CLIENTS: u64 = 3;
        common::control::poll_per_frame(&mut checker, "closed clients to be gone", |c| {
            let control = &call(c, "status", Value::Null)["control"];
            (control["clients"] == OWN_CLIENTS).then_some(())
        });
        let room = (MAX_CLIENTS - OWN_CLIENTS) as usize;
        let mut held = Vec::new();
        let refusal = loop {
            assert!(
                held.len() <= room,
                "the client limit was never reached: {} more clients served",
                held.len()
            );
            match connect_and_ask_status(&rig.socket) {
                Admission::Served(stream) => held.push(stream),
                Admission::Refused(refusal) => break refusal,
            }
        };
        assert_eq!(held.len(), room, "refused before the limit: {refusal:?}");
        if let Some(refusal) = refusal {
            assert_eq!(refusal["error"], "too_many_clients", "{refusal}");
        }
        drop(held);
        common::control::poll_per_frame(&mut checker, "a client slot to free up", |_| {
            let mut client = Client::connect_unix(&rig.socket).ok()?;
            client.set_read_timeout(Some(PATIENCE)).ok()?;
            client.call("status", Value::Null).ok()
        });
    }
    count += 1;

    stop.store(true, Ordering::Relaxed);
    let rounds = observer
        .join()
        .expect("the observer thread")
        .unwrap_or_else(|e| panic!("the observer failed: {e}"));
    assert!(rounds > 0);
    assert!(count >= 40, "only {count} hostile inputs");

    let after = snapshot(&mut checker);
    assert_eq!(before, after, "no parameter changed");
    let status = call(&mut checker, "status", Value::Null);
    assert_eq!(status["camera"]["backend"], "sim");
    assert!(rig.camd.child.id() > 0);
}
