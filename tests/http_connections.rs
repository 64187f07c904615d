//! The HTTP server's connection handling (`camd::http::serve` and its connection threads), on
//! an endpoint that answers each request with the name of the thread that ran it: connections
//! are spread over the threads, and an endpoint's connection limit holds across all of them —
//! a client beyond it waits in the listen backlog until a connection ends.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use camd::http::{Endpoint, full_body, serve, serve_http1};
use hyper::Response;

/// A server of one endpoint (at most `limit` connections) on loopback.
fn start(limit: usize) -> (tokio::runtime::Runtime, SocketAddr) {
    // A worker to run `serve` (which starts its own connection threads).
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("runtime");
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .expect("bind");
    let addr = listener.local_addr().expect("address");
    let endpoint = Endpoint::new(
        listener,
        limit,
        Arc::new(|stream, peer| {
            Box::pin(serve_http1(stream, peer, "test", |_request| async {
                let name = std::thread::current().name().unwrap_or("").to_owned();
                Response::new(full_body(name))
            }))
        }),
    );
    runtime.spawn(serve(vec![endpoint], std::future::pending()));
    (runtime, addr)
}

/// A keep-alive client connection.
struct Client {
    stream: TcpStream,
    reader: BufReader<TcpStream>,
}

impl Client {
    fn connect(addr: SocketAddr) -> Client {
        let stream = TcpStream::connect(addr).expect("connect");
        let reader = BufReader::new(stream.try_clone().expect("clone"));
        Client { stream, reader }
    }

    fn send(&mut self) {
        self.stream
            .write_all(b"GET / HTTP/1.1\r\nHost: test\r\n\r\n")
            .expect("request");
    }

    /// The body of the response to the request sent last.
    fn answer(&mut self) -> std::io::Result<String> {
        let mut length = 0;
        loop {
            let mut line = String::new();
            if self.reader.read_line(&mut line)? == 0 {
                return Err(std::io::ErrorKind::UnexpectedEof.into());
            }
            if line == "\r\n" {
                break;
            }
            if let Some((name, value)) = line.split_once(':') {
                if name.eq_ignore_ascii_case("content-length") {
                    length = value.trim().parse().expect("content-length");
                }
            }
        }
        let mut body = vec![0; length];
        self.reader.read_exact(&mut body)?;
        Ok(String::from_utf8(body).expect("thread name"))
    }

    fn get(&mut self) -> String {
        self.send();
        self.answer().expect("response")
    }
}

fn thread_count() -> usize {
    // As `serve` chooses: one per core, at most four.
    std::thread::available_parallelism().map_or(2, |n| n.get().min(4))
}

#[test]
fn connections_spread_over_the_threads_and_each_stays_on_its_own() {
    let (_runtime, addr) = start(64);
    let threads = thread_count();
    let mut clients: Vec<Client> = (0..8).map(|_| Client::connect(addr)).collect();
    let names: Vec<String> = clients.iter_mut().map(Client::get).collect();
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for name in &names {
        assert!(name.starts_with("camd-http-"), "served on {name}");
        *counts.entry(name.as_str()).or_default() += 1;
    }
    // A thread keeps what it accepts until it runs two more than the least loaded one.
    assert_eq!(counts.len(), threads, "threads used: {counts:?}");
    let (least, most) = (counts.values().min(), counts.values().max());
    assert!(
        most.zip(least).is_some_and(|(m, l)| m - l <= 2),
        "{counts:?}"
    );
    // A keep-alive connection never moves.
    for (client, name) in clients.iter_mut().zip(&names) {
        assert_eq!(&client.get(), name);
    }
}

#[test]
fn a_connection_beyond_the_limit_waits_in_the_backlog_until_one_ends() {
    let (_runtime, addr) = start(2);
    let mut first = Client::connect(addr);
    let mut second = Client::connect(addr);
    first.get();
    second.get();
    // The third connect completes in the kernel's backlog, but nobody accepts it yet.
    let mut third = Client::connect(addr);
    third.send();
    third
        .stream
        .set_read_timeout(Some(Duration::from_millis(300)))
        .expect("timeout");
    let early = third.answer();
    assert!(
        early.as_ref().is_err_and(|e| matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        )),
        "served beyond the limit: {early:?}"
    );
    drop(first);
    third
        .stream
        .set_read_timeout(Some(common::PATIENCE))
        .expect("timeout");
    assert!(
        third
            .answer()
            .expect("served once a connection ended")
            .starts_with("camd-http-")
    );
    // The limit still holds for the rest.
    assert!(second.get().starts_with("camd-http-"));
}
