//! MJPEG latency probe (used by scripts/bench-http.sh): opens N clients on a camd MJPEG URL
//! and, for each part, measures the time from the compressor-done interrupt (the part's
//! `X-Compressed-Us`, camera clock = this machine's clock in the simulation) to the arrival of
//! the part's last byte. Prints p50/p99/max over all clients, then the same per frame for its
//! first and its last client: a late first client means the image path (interrupt to publish to
//! first send) was late; a late last client with an early first one means the fan-out was.
//! Bounded by frame count and time.
//!
//! usage: mjpeg_latency HOST:PORT PATH CLIENTS FRAMES

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

#[path = "../../tests/common/mjpeg.rs"]
mod mjpeg;

/// One delivery: the part's frame number and its latency (µs).
type Sample = (u64, u64);

fn client(addr: String, path: String, frames: usize) -> Result<Vec<Sample>, String> {
    let mut stream = TcpStream::connect(&addr).map_err(|e| format!("connect {addr}: {e}"))?;
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| e.to_string())?;
    write!(stream, "GET {path} HTTP/1.1\r\nHost: bench\r\n\r\n").map_err(|e| e.to_string())?;
    let mut head = BufReader::new(stream);
    let mut line = String::new();
    loop {
        line.clear();
        head.read_line(&mut line).map_err(|e| e.to_string())?;
        if line.trim().is_empty() {
            break;
        }
    }
    let mut body = BufReader::with_capacity(256 * 1024, mjpeg::Dechunk::new(head));
    let mut out = Vec::with_capacity(frames);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut skip_first = true;
    while out.len() < frames && Instant::now() < deadline {
        let Some(part) = mjpeg::read_part(&mut body) else {
            return Ok(out);
        };
        let arrived = now_us();
        // The first part is the frame that was newest at connect time: not a live delivery.
        if std::mem::take(&mut skip_first) {
            continue;
        }
        if let (Some(frame), Some(done)) = (
            part.header::<u64>("x-frame-number"),
            part.header::<u64>("x-compressed-us"),
        ) {
            out.push((frame, arrived.saturating_sub(done)));
        }
    }
    Ok(out)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: mjpeg_latency HOST:PORT PATH CLIENTS FRAMES");
        std::process::exit(2);
    }
    let (clients, frames) = match (args[3].parse::<usize>(), args[4].parse::<usize>()) {
        (Ok(c), Ok(f)) if (1..=256).contains(&c) && (1..=100_000).contains(&f) => (c, f),
        _ => {
            eprintln!("CLIENTS must be 1..=256 and FRAMES 1..=100000");
            std::process::exit(2);
        }
    };
    let handles: Vec<_> = (0..clients)
        .map(|_| {
            let (addr, path) = (args[1].clone(), args[2].clone());
            std::thread::spawn(move || client(addr, path, frames))
        })
        .collect();
    let mut all = Vec::new();
    for h in handles {
        match h.join() {
            Ok(Ok(v)) => all.extend(v),
            Ok(Err(e)) => eprintln!("client error: {e}"),
            Err(_) => eprintln!("client panicked"),
        }
    }
    if all.is_empty() {
        eprintln!("no samples");
        std::process::exit(1);
    }
    // Per frame: its first and its last client's latency.
    let mut per_frame = std::collections::BTreeMap::<u64, (u64, u64)>::new();
    for &(frame, latency) in &all {
        let span = per_frame.entry(frame).or_insert((latency, latency));
        *span = (span.0.min(latency), span.1.max(latency));
    }
    let mut latencies: Vec<u64> = all.iter().map(|&(_, latency)| latency).collect();
    println!(
        "mjpeg latency (compressor-done -> last byte), {clients} clients, {} samples: {}",
        latencies.len(),
        percentiles(&mut latencies)
    );
    let mut firsts: Vec<u64> = per_frame.values().map(|span| span.0).collect();
    let mut lasts: Vec<u64> = per_frame.values().map(|span| span.1).collect();
    println!(
        "  per frame ({}): first client {}; last client {}",
        per_frame.len(),
        percentiles(&mut firsts),
        percentiles(&mut lasts)
    );
}

/// "p50 … ms, p99 … ms, max … ms" of `values` (µs; not empty).
fn percentiles(values: &mut [u64]) -> String {
    values.sort_unstable();
    let pct = |p: f64| values[((values.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
    format!(
        "p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        pct(0.5),
        pct(0.99),
        pct(1.0)
    )
}
