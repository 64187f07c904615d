//! The control socket against the real binary (simulation): an exposure bracket lands on
//! exactly its frames (frame metadata and the simulated sensor's own record agree), 10,000
//! pipelined transactions on one connection (and a mixed batch answered in order), 100 concurrent clients, waits (and their
//! cancellation by disconnect), subscriptions (and `lagged` instead of unbounded buffering),
//! multi-port transactions, TCP and HTTP with the token, the socket file's life cycle.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::sync::{Arc, Barrier};

use serde_json::{Value, json};

use camd::control::client::Client;
use common::control::{ControlRig, call, call_err, captured, frame_now, poll_per_frame};
use common::{PATIENCE, http};

const TOKEN: &str = "test-token-0123456789";

fn u(value: &Value) -> u64 {
    value
        .as_u64()
        .unwrap_or_else(|| panic!("not an integer: {value}"))
}

/// Frame metadata, waiting (a bounded number of times, more under emulation) while the frame
/// is still being compressed; `None` if the simulated compressor skipped the frame (an
/// overloaded machine).
fn meta(rig: &ControlRig, port: usize, frame: u32) -> Option<Value> {
    for _ in 0..20 * common::SLOWDOWN {
        let reply = rig.http_get(&format!("/ports/{port}/meta?frame={frame}"));
        let body = reply.json();
        match (reply.status, body["error"].as_str()) {
            (200, _) => return Some(body),
            (_, Some("timeout")) => continue,
            (_, Some("not_compressed")) => return None,
            _ => panic!("meta of frame {frame}: {} {body}", reply.status),
        }
    }
    panic!("frame {frame} never arrived")
}

#[test]
fn an_exposure_bracket_lands_on_exactly_the_requested_frames() {
    let fps = common::sim_fps(10.0).to_string();
    let rig = ControlRig::start(&["--ports", "1", "--fps", &fps], None);
    let mut client = rig.client();
    let exposures = [1000u32, 2000, 4000, 8000, 16000];
    let base =
        u(&call(&mut client, "get", json!({"port": 0, "names": ["EXPOS"]}))["values"]["EXPOS"]);
    // The simulated compressor may skip frames on an overloaded machine (its software encoder
    // falls behind): the bracket is repeated until each of its exposures has been seen in a
    // compressed frame's metadata, every repetition checked just as strictly.
    const ROUNDS: usize = 10;
    let mut seen_in_metadata = [false; 5];
    for round in 0..ROUNDS {
        let first = frame_now(&mut client, 0) + 8;
        let ids: Vec<u64> = exposures
            .iter()
            .enumerate()
            .map(|(i, &exposure)| {
                client
                    .send(
                        "set",
                        json!({
                            "port": 0,
                            "frame": first + i as u32,
                            "params": {"EXPOS": exposure},
                            "options": {"just_this_frame": true},
                        }),
                    )
                    .expect("send")
            })
            .collect();
        for (i, id) in ids.into_iter().enumerate() {
            let result = client.response(id).expect("set answered");
            assert_eq!(u(&result["frame"]), (first + i as u32) as u64, "{result}");
        }
        let last = first + exposures.len() as u32 - 1;
        call(&mut client, "wait", json!({"port": 0, "frame": last + 1}));
        // The sensor's own record: each bracket frame exposed as asked, its neighbours not.
        for frame in first - 1..=last + 1 {
            let expected = match frame.checked_sub(first) {
                Some(i) if (i as usize) < exposures.len() => exposures[i as usize],
                _ => base as u32,
            };
            let sensor = captured(&rig, 0, frame);
            let row_us = sensor["row_time_ns"].as_f64().unwrap() / 1000.0;
            let exposed = sensor["exposure_us"].as_f64().unwrap();
            assert!(
                (exposed - expected as f64).abs() <= row_us / 2.0 + 0.01,
                "frame {frame}: sensor exposed {exposed} µs, asked {expected} µs"
            );
        }
        // Frame metadata: exactly those frames, with what the sensor did.
        for (i, &asked) in exposures.iter().enumerate() {
            let frame = first + i as u32;
            let Some(meta) = meta(&rig, 0, frame) else {
                continue;
            };
            assert_eq!(u(&meta["frame"]), frame as u64);
            let reported = meta["settings"]["exposure_us"].as_f64().unwrap();
            let exposed = captured(&rig, 0, frame)["exposure_us"].as_f64().unwrap();
            assert!(
                (reported - exposed).abs() <= 1.0,
                "frame {frame}: metadata {reported} µs, sensor {exposed} µs"
            );
            assert!(
                (reported - asked as f64).abs() <= asked as f64 * 0.02 + 1.0,
                "frame {frame}: metadata {reported} µs for {asked} µs asked"
            );
            let past = call(
                &mut client,
                "get",
                json!({"port": 0, "frame": frame, "names": ["EXPOS", "ACTUAL_EXPOS"]}),
            );
            assert_eq!(u(&past["values"]["EXPOS"]), asked as u64);
            assert_eq!(past["values"]["ACTUAL_EXPOS"].as_f64(), Some(reported));
            seen_in_metadata[i] = true;
        }
        if seen_in_metadata.iter().all(|&seen| seen) {
            return;
        }
        eprintln!("round {round}: the compressor skipped bracket frames; repeating");
    }
    panic!(
        "{ROUNDS} brackets, and the compressor skipped some exposure each time: {seen_in_metadata:?}"
    );
}

#[test]
fn ten_thousand_pipelined_transactions_on_one_connection() {
    const N: u64 = 10_000;
    let rig = ControlRig::start(&["--ports", "1", "--fps", "30"], None);
    let stream = UnixStream::connect(&rig.socket).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut writer = stream.try_clone().unwrap();
    // The writer runs ahead of the reader: all requests may be on the wire before the first
    // answer is read (the daemon reads on as its answers are taken).
    let sender = std::thread::spawn(move || {
        for id in 1..=N {
            let line = if id % 2 == 1 {
                json!({"id": id, "op": "set", "port": 0, "frame": "+6",
                       "params": {"EXPOS": 1000 + (id % 50) * 100}})
            } else {
                json!({"id": id, "op": "get", "port": 0, "frame": "+6", "names": ["EXPOS"]})
            };
            writer
                .write_all(format!("{line}\n").as_bytes())
                .expect("write");
        }
    });
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    for id in 1..=N {
        line.clear();
        reader.read_line(&mut line).expect("answer");
        let answer: Value = serde_json::from_str(&line).expect("JSON answer");
        assert_eq!(
            u(&answer["id"]),
            id,
            "answers come in request order: {answer}"
        );
        assert_eq!(answer["ok"], true, "{answer}");
    }
    sender.join().unwrap();
    let mut client = rig.client();
    let status = call(&mut client, "status", Value::Null);
    assert!(u(&status["control"]["requests"]) >= N);
}

/// Requests sent in one write are served in order even though set and get are pipelined: a
/// get sees the set before it, refusals and other ops keep their place, and a client that
/// half-closes right after its last request still gets every answer.
#[test]
fn one_write_of_mixed_requests_is_answered_in_order() {
    let rig = ControlRig::start(&["--ports", "1", "--fps", "30"], None);
    let mut client = rig.client();
    // Far enough ahead that the frame is still to come when the batch is served.
    let frame = frame_now(&mut client, 0) + 12;
    let batch = [
        json!({"id": 1, "op": "set", "port": 0, "frame": frame, "params": {"EXPOS": 2345}}),
        json!({"id": 2, "op": "get", "port": 0, "frame": frame, "names": ["EXPOS"]}),
        json!({"id": 3, "op": "get", "port": 0, "frame": frame, "names": ["NO_SUCH_PARAM"]}),
        json!({"id": 4, "op": "status"}),
        json!({"id": 5, "op": "set", "port": 7, "frame": frame, "params": {"EXPOS": 1}}),
        json!({"id": 6, "op": "set", "port": 0, "frame": frame, "params": {"EXPOS": 3456}}),
        json!({"id": 7, "op": "get", "port": 0, "frame": frame, "names": ["EXPOS"]}),
    ];
    let mut text = String::new();
    for (n, request) in batch.iter().enumerate() {
        text.push_str(&format!("{request}\n"));
        if n == 2 {
            text.push_str("{not json\n");
        }
    }
    let mut stream = UnixStream::connect(&rig.socket).expect("connect");
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    stream.write_all(text.as_bytes()).expect("write the batch");
    stream
        .shutdown(std::net::Shutdown::Write)
        .expect("half-close");
    let answers: Vec<Value> = BufReader::new(stream)
        .lines()
        .map(|line| serde_json::from_str(&line.expect("an answer line")).expect("JSON"))
        .collect();
    let summary: Vec<(Value, Value)> = answers
        .iter()
        .map(|a| (a["id"].clone(), a["ok"].clone()))
        .collect();
    let expected: Vec<(Value, Value)> = [
        (json!(1), true),
        (json!(2), true),
        (json!(3), false),
        (Value::Null, false),
        (json!(4), true),
        (json!(5), false),
        (json!(6), true),
        (json!(7), true),
    ]
    .into_iter()
    .map(|(id, ok)| (id, json!(ok)))
    .collect();
    assert_eq!(summary, expected, "{answers:#?}");
    assert_eq!(
        answers[1]["result"]["values"]["EXPOS"], 2345,
        "{}",
        answers[1]
    );
    assert_eq!(answers[2]["error"], "unknown_parameter", "{}", answers[2]);
    assert_eq!(answers[5]["error"], "no_such_port", "{}", answers[5]);
    assert_eq!(
        answers[7]["result"]["values"]["EXPOS"], 3456,
        "{}",
        answers[7]
    );
    assert_eq!(u(&answers[0]["result"]["frame"]), u64::from(frame));
}

#[test]
fn a_hundred_clients_at_once() {
    const CLIENTS: usize = 100;
    const EACH: u64 = 20;
    let rig = ControlRig::start(&["--ports", "1", "--fps", "30"], None);
    let barrier = Arc::new(Barrier::new(CLIENTS));
    let threads: Vec<_> = (0..CLIENTS)
        .map(|n| {
            let socket = rig.socket.clone();
            let barrier = barrier.clone();
            std::thread::spawn(move || {
                let mut client = Client::connect_unix(&socket).expect("connect");
                client.set_read_timeout(Some(PATIENCE)).unwrap();
                // All connected at the same time before anyone starts.
                barrier.wait();
                let connected = call(&mut client, "status", Value::Null)["control"]["clients"]
                    .as_u64()
                    .unwrap();
                // Nobody leaves before every status is answered: the daemon may accept the
                // last connection only after others have done all their work, and the status
                // of that last one must still see all of them.
                barrier.wait();
                let value = 1000 + n as u64;
                let mut frames = Vec::new();
                for _ in 0..EACH {
                    let set = call(
                        &mut client,
                        "set",
                        json!({"port": 0, "frame": "+5", "params": {"EXPOS": value}}),
                    );
                    frames.push(u(&set["frame"]));
                    call(&mut client, "get", json!({"port": 0, "names": ["EXPOS"]}));
                }
                call(&mut client, "wait", json!({"port": 0, "frame": "+1"}));
                (connected, frames)
            })
        })
        .collect();
    let mut most = 0;
    for thread in threads {
        let (connected, frames) = thread.join().expect("client thread");
        most = most.max(connected);
        assert_eq!(frames.len(), EACH as usize);
    }
    assert!(
        most >= CLIENTS as u64,
        "status saw at most {most} clients connected"
    );
}

#[test]
fn waits_complete_on_their_frame_and_are_cancelled_by_disconnect() {
    let rig = ControlRig::start(&["--ports", "1", "--fps", "30"], None);
    let mut client = rig.client();
    let now = frame_now(&mut client, 0);
    let reached = call(&mut client, "wait", json!({"port": 0, "frame": "+3"}));
    assert!(u(&reached["target"]) >= (now + 3) as u64);
    assert!(u(&reached["frame"]) >= u(&reached["target"]));
    // Each answer carries its frame's sync time: 0 only for a sync the frame thread missed (a
    // loaded machine, qemu), so of a few waits one has it.
    u(&reached["timestamp_us"]);
    poll_per_frame(
        &mut client,
        "a wait answer with its frame's sync time",
        |c| {
            let reached = call(c, "wait", json!({"port": 0, "frame": "+1"}));
            (u(&reached["timestamp_us"]) > 0).then_some(())
        },
    );
    let target = u(&reached["frame"]) as u32 + 2;
    let absolute = call(&mut client, "wait", json!({"port": 0, "frame": target}));
    assert!(u(&absolute["frame"]) >= target as u64);
    call_err(
        &mut client,
        "wait",
        json!({"port": 0, "frame": "+100000", "timeout_ms": 1}),
        "timeout",
    );
    // Pending waits answer as their frames come, not in request order.
    let far = client
        .send("wait", json!({"port": 0, "frame": "+20"}))
        .unwrap();
    let near = client
        .send("wait", json!({"port": 0, "frame": "+1"}))
        .unwrap();
    let first = client.response(near).expect("near wait");
    let second = client.response(far).expect("far wait");
    assert!(u(&first["frame"]) < u(&second["frame"]));

    // A wait whose client goes away leaves nothing behind.
    let waiters = |c: &mut Client| u(&call(c, "status", Value::Null)["ports"][0]["waiters"]);
    let mut leaving = rig.client();
    leaving
        .send("wait", json!({"port": 0, "frame": "+500000"}))
        .unwrap();
    poll_per_frame(&mut client, "the far wait to register", |c| {
        (waiters(c) >= 1).then_some(())
    });
    drop(leaving);
    poll_per_frame(&mut client, "the far wait to be cancelled", |c| {
        (waiters(c) == 0).then_some(())
    });
}

#[test]
fn subscriptions_stream_frame_and_image_events() {
    let rig = ControlRig::start(&["--ports", "1", "--fps", "20"], None);
    let mut writer = rig.client();
    let mut subscriber = rig.client();
    let sub = call(
        &mut subscriber,
        "subscribe",
        json!({"ports": [0], "names": ["EXPOS", "WOI_WIDTH"]}),
    );
    assert_eq!(sub["images"], true);
    assert_eq!(sub["names"], json!(["EXPOS", "WOI_WIDTH"]));
    let changed = u(&call(
        &mut writer,
        "set",
        json!({"port": 0, "frame": "+4", "params": {"EXPOS": 3210}}),
    )["frame"]);
    let mut last_frame: Option<u64> = None;
    let mut last_timestamp = 0;
    let (mut saw_change, mut saw_image) = (false, false);
    let deadline = std::time::Instant::now() + PATIENCE;
    while !(saw_change && saw_image && last_timestamp > 0) {
        assert!(
            std::time::Instant::now() < deadline,
            "change {saw_change}, image {saw_image}, a frame event with its sync time {}",
            last_timestamp > 0
        );
        let event = subscriber.next_message().expect("event");
        match event["event"].as_str() {
            Some("frame") => {
                let frame = u(&event["frame"]);
                if let Some(last) = last_frame {
                    assert_eq!(frame, last + 1, "frame events are consecutive");
                }
                last_frame = Some(frame);
                let settings = event["settings"].as_object().unwrap();
                assert_eq!(settings.len(), 2, "{event}");
                if frame >= changed {
                    assert_eq!(u(&event["settings"]["EXPOS"]), 3210, "{event}");
                    saw_change = true;
                } else {
                    assert_ne!(u(&event["settings"]["EXPOS"]), 3210, "{event}");
                }
                // 0 only for a sync the frame thread missed (slow machines, qemu); the
                // frames it did see have their start times, increasing.
                let timestamp = u(&event["timestamp_us"]);
                if timestamp > 0 {
                    assert!(timestamp > last_timestamp, "{event}");
                    last_timestamp = timestamp;
                }
            }
            Some("image") => {
                assert!(u(&event["bytes"]) > 0);
                saw_image = true;
            }
            other => panic!("unexpected event {other:?}: {event}"),
        }
    }
    // After the unsubscribe answer, nothing more is sent.
    let id = subscriber.send("unsubscribe", Value::Null).unwrap();
    let answer = loop {
        let message = subscriber.next_message().expect("message");
        if message.get("event").is_none() {
            break message;
        }
    };
    assert_eq!(u(&answer["id"]), id);
    assert_eq!(answer["result"]["unsubscribed"], true);
    let id = subscriber
        .send("wait", json!({"port": 0, "frame": "+3"}))
        .unwrap();
    let next = subscriber.next_message().expect("wait answer");
    assert_eq!(u(&next["id"]), id, "no events after unsubscribing: {next}");
    call_err(
        &mut subscriber,
        "subscribe",
        json!({"names": ["TRIG_DELAY"]}),
        "not_kept",
    );
    call_err(
        &mut subscriber,
        "subscribe",
        json!({"ports": [3]}),
        "no_such_port",
    );
}

#[test]
fn a_subscriber_that_does_not_read_gets_lagged_not_unbounded_buffering() {
    let rig = ControlRig::start(
        &["--ports", "1", "--fps", "100"],
        Some("[control]\nevent_queue = 16\n"),
    );
    let mut observer = rig.client();
    // No images: the frame events alone fill the queue, and the machine stays quiet.
    call(
        &mut observer,
        "set",
        json!({"port": 0, "params": {"COMPRESSOR_RUN": 0}}),
    );
    let mut slow = rig.client();
    call(&mut slow, "subscribe", json!({"events": ["frame"]}));
    // The slow client reads nothing while the frames go on; the daemon counts what it skips.
    let skipped = poll_per_frame(&mut observer, "events to be skipped", |c| {
        let skipped = u(&call(c, "status", Value::Null)["control"]["events_skipped"]);
        (skipped > 0).then_some(skipped)
    });
    // The frame thread and other clients are unaffected meanwhile.
    let before = frame_now(&mut observer, 0);
    call(&mut observer, "wait", json!({"port": 0, "frame": "+5"}));
    assert!(frame_now(&mut observer, 0) >= before + 5);
    // Reading now: the buffered events, then a lagged event with the count, then frames again.
    let lagged = loop {
        let event = slow.next_message().expect("event");
        if event["event"] == "lagged" {
            break event;
        }
        assert_eq!(event["event"], "frame", "{event}");
    };
    assert!(u(&lagged["skipped"]) >= 1, "{lagged}");
    assert!(skipped >= 1);
    let after = slow.next_message().expect("event after lagged");
    assert!(
        matches!(after["event"].as_str(), Some("frame") | Some("lagged")),
        "{after}"
    );
}

#[test]
fn multi_port_transactions_are_all_or_nothing() {
    let rig = ControlRig::start(&["--ports", "2", "--fps", "20"], None);
    let mut client = rig.client();
    let set = call(
        &mut client,
        "set",
        json!({"ports": [0, 1], "frame": "+5", "params": {"EXPOS": 2345, "GAINR": 0x20000}}),
    );
    let ports = set["ports"].as_array().unwrap();
    assert_eq!(ports.len(), 2);
    for applied in ports {
        let port = u(&applied["port"]);
        let frame = u(&applied["frame"]);
        let values = call(
            &mut client,
            "get",
            json!({"port": port, "frame": frame, "names": ["EXPOS", "GAINR"]}),
        );
        assert_eq!(values["values"], json!({"EXPOS": 2345, "GAINR": 0x20000}));
    }
    // An invalid value for one parameter: neither port changes.
    call_err(
        &mut client,
        "set",
        json!({"ports": [0, 1], "frame": "+5", "params": {"EXPOS": 7777, "WOI_WIDTH": 999999}}),
        "out_of_range",
    );
    for port in 0..2 {
        let values = call(
            &mut client,
            "get",
            json!({"port": port, "frame": "+5", "names": ["EXPOS"]}),
        );
        assert_eq!(u(&values["values"]["EXPOS"]), 2345);
    }
    call_err(
        &mut client,
        "set",
        json!({"ports": [0, 2], "params": {"EXPOS": 7777}}),
        "no_such_port",
    );
    // "asap" lands on the earliest frame possible and says which.
    let asap = call(
        &mut client,
        "set",
        json!({"port": 1, "params": {"EXPOS": 4444}}),
    );
    let frame = u(&asap["frame"]) as u32;
    let current = frame_now(&mut client, 1);
    call_err(
        &mut client,
        "set",
        json!({"port": 1, "frame": current, "params": {"EXPOS": 1}}),
        "too_late",
    );
    let values = call(
        &mut client,
        "get",
        json!({"port": 1, "frame": frame, "names": ["EXPOS"]}),
    );
    assert_eq!(u(&values["values"]["EXPOS"]), 4444);
}

#[test]
fn tcp_and_http_need_the_token_and_the_socket_is_private() {
    // Port 0: the daemon picks a free port and its status tells which.
    let config = format!("[control]\ntcp = \"127.0.0.1:0\"\ntoken = \"{TOKEN}\"\n");
    let rig = ControlRig::start(&["--ports", "1", "--fps", "20"], Some(&config));
    let mode = std::fs::metadata(&rig.socket).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o660, "socket mode {mode:o}");
    let status = call(&mut rig.client(), "status", Value::Null);
    let tcp: std::net::SocketAddr = status["control"]["tcp"]
        .as_str()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("the bound TCP address in {status}"));
    assert_eq!(tcp.ip().to_string(), "127.0.0.1");
    assert_ne!(tcp.port(), 0, "{status}");

    let mut anonymous = Client::connect_tcp(tcp, None).unwrap();
    anonymous.set_read_timeout(Some(PATIENCE)).unwrap();
    call_err(&mut anonymous, "status", Value::Null, "unauthorized");
    let mut wrong = Client::connect_tcp(tcp, Some("test-token-0123456780".into())).unwrap();
    wrong.set_read_timeout(Some(PATIENCE)).unwrap();
    call_err(&mut wrong, "status", Value::Null, "unauthorized");
    let mut tcp_client = Client::connect_tcp(tcp, Some(TOKEN.into())).unwrap();
    tcp_client.set_read_timeout(Some(PATIENCE)).unwrap();
    call(
        &mut tcp_client,
        "set",
        json!({"port": 0, "frame": "+5", "params": {"EXPOS": 1500}}),
    );
    // The Unix socket needs no token (its mode is the access control), but a wrong one fails.
    let mut local = rig.client();
    call(&mut local, "status", Value::Null);
    // A few frames into the past ring for the reads of past frames below.
    call(&mut local, "wait", json!({"port": 0, "frame": 3}));
    let mut local_wrong = rig.client().with_token(Some("nope".into()));
    call_err(&mut local_wrong, "status", Value::Null, "unauthorized");

    // HTTP: reads are open, writes need the bearer token.
    let addr = rig.camd.addr;
    let body = br#"{"frame":"+5","params":{"EXPOS":1700}}"#;
    let denied = http(addr, "POST", "/api/v1/ports/0/params", Some(body));
    assert_eq!(denied.status, 401);
    assert_eq!(denied.json()["error"], "unauthorized");
    let allowed = bearer_post(addr, "/api/v1/ports/0/params", TOKEN, body);
    assert_eq!(
        allowed.status,
        200,
        "{}",
        String::from_utf8_lossy(&allowed.body)
    );
    let frame = u(&allowed.json()["frame"]);
    let wrong = bearer_post(addr, "/api/v1/ports/0/params", "x", body);
    assert_eq!(wrong.status, 401);
    let read = rig.http_get(&format!(
        "/api/v1/ports/0/params?names=EXPOS,ACTUAL_EXPOS&frame={frame}"
    ));
    assert_eq!(read.status, 200);
    assert_eq!(read.json()["values"]["EXPOS"], 1700);
    // Same errors as the socket, as HTTP statuses.
    let late = bearer_post(
        addr,
        "/api/v1/ports/0/params",
        TOKEN,
        br#"{"frame":"+0","params":{"EXPOS":1700}}"#,
    );
    assert_eq!(late.status, 409);
    assert_eq!(late.json()["error"], "too_late");
    assert!(late.json()["earliest"].as_u64().is_some());
    let unknown = bearer_post(
        addr,
        "/api/v1/ports/0/params",
        TOKEN,
        br#"{"params":{"NOPE":1}}"#,
    );
    assert_eq!(
        (unknown.status, unknown.json()["error"].as_str()),
        (400, Some("unknown_parameter"))
    );
    let past = rig.http_get("/api/v1/ports/0/params?names=EXPOS&frame=-2");
    assert_eq!(past.status, 200);
    assert!(past.json()["timestamp_us"].as_u64().is_some());
    let missing = rig.http_get("/api/v1/ports/7/params?names=EXPOS");
    assert_eq!(missing.status, 404);
    let table = rig.http_get("/api/v1/params");
    assert!(table.json()["count"].as_u64().unwrap() > 20);
}

fn bearer_post(
    addr: std::net::SocketAddr,
    path: &str,
    token: &str,
    body: &[u8],
) -> common::HttpReply {
    let authorization = format!("Bearer {token}");
    common::http_with_headers(
        addr,
        "POST",
        path,
        &[("Authorization", &authorization)],
        Some(body),
    )
}

#[test]
fn the_socket_file_is_replaced_when_stale_kept_when_live_and_removed_at_exit() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("ctl.sock");
    // A crashed daemon's socket: the file is there, nobody listens.
    drop(std::os::unix::net::UnixListener::bind(&socket).unwrap());
    assert!(socket.exists());
    let path = socket.display().to_string();
    let first = common::start(&["--sim", "--ports", "1", "--control", &path]);
    let mut client = Client::connect_unix(&socket).expect("connect to the replaced socket");
    client.set_read_timeout(Some(PATIENCE)).unwrap();
    call(&mut client, "status", Value::Null);
    // A second daemon on the same socket refuses to start.
    let (code, stderr) = common::run_to_exit(&[
        "--sim",
        "--ports",
        "1",
        "--http",
        "127.0.0.1:0",
        "--control",
        &path,
    ]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("already running"), "{stderr}");
    call(&mut client, "status", Value::Null);
    drop(client);
    assert!(first.terminate().success());
    assert!(!socket.exists(), "the socket file is removed at exit");
}
