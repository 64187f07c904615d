//! One playing stream: sends each frame of its port as RTP/JPEG — while the compressor writes
//! it (the follower's landed data, `images::early`), finished from the validated snapshot —
//! or whole once complete; hands the packets to its connection (interleaved) or sends them
//! from its UDP sockets; an RTCP sender report every [`REPORT_EVERY`], and BYE when the
//! stream ends.
//!
//! A frame starts only if the connection's queue has room: a client that reads slowly skips
//! whole frames, and the sequence numbers it sees have no gaps. A frame started early whose
//! snapshot differs from what was sent (or never comes) ends without its marker packet: the
//! receiver drops it, nothing wrong is ever shown. Only colour JPEG travels (RFC 2435 has no
//! mono or JP4): a port switched to another mode ends its streams with BYE.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};

use super::Shared;
use super::rtp::{Framing, JpegHead, Packets, RtpSender, rtp_time};
use crate::circbuf::jpeg::{EOI, quant_tables_zigzag};
use crate::circbuf::store::FrameSnapshot;
use crate::frameno::FrameNo;
use crate::hw::cmprs::ColorMode;
use crate::images::NewestFrame;
use crate::images::early::{EarlyFrame, LandingFrames};

/// How often a stream sends an RTCP sender report (RFC 3550's 5 s minimum interval).
pub const REPORT_EVERY: Duration = Duration::from_secs(5);
/// Bytes a UDP session's sockets may queue in the kernel: a frame of a few hundred packets.
const UDP_SEND_BUFFER: usize = 4 << 20;
/// A UDP stream's pace: 400 Mbit/s, in bursts of 64 KiB (see [`send_paced`]).
const UDP_RATE: u64 = 50_000_000;
const UDP_BURST: usize = 64 << 10;

/// A UDP session's RTP and RTCP sockets (consecutive ports, RTP's even).
#[derive(Debug)]
pub struct UdpPair {
    pub rtp: UdpSocket,
    pub rtcp: UdpSocket,
}

impl UdpPair {
    /// Binds an even/odd port pair on `ip`, trying a few ephemeral ports.
    pub async fn bind(ip: std::net::IpAddr) -> std::io::Result<UdpPair> {
        let mut last = std::io::Error::other("no free UDP port pair");
        for _ in 0..32 {
            let rtp = UdpSocket::bind(SocketAddr::new(ip, 0)).await?;
            let port = rtp.local_addr()?.port();
            if port % 2 != 0 || port == u16::MAX {
                continue;
            }
            match UdpSocket::bind(SocketAddr::new(ip, port + 1)).await {
                Ok(rtcp) => {
                    let _ = set_send_buffer(&rtp, UDP_SEND_BUFFER);
                    return Ok(UdpPair { rtp, rtcp });
                }
                Err(e) => last = e,
            }
        }
        Err(last)
    }

    pub fn ports(&self) -> (u16, u16) {
        let port = |s: &UdpSocket| s.local_addr().map(|a| a.port()).unwrap_or(0);
        (port(&self.rtp), port(&self.rtcp))
    }
}

fn set_send_buffer(socket: &UdpSocket, bytes: usize) -> nix::Result<()> {
    use std::os::fd::AsFd;
    nix::sys::socket::setsockopt(&socket.as_fd(), nix::sys::socket::sockopt::SndBuf, &bytes)
}

/// Where a stream's packets go.
pub enum Sink {
    /// The connection's media queue: whole frames (and reports) as interleaved byte runs.
    Interleaved {
        queue: mpsc::Sender<Vec<u8>>,
        rtp: u8,
    },
    Udp {
        sockets: Arc<UdpPair>,
        client: (SocketAddr, SocketAddr),
    },
}

impl Sink {
    fn framing(&self, rtcp: bool) -> Framing {
        match self {
            Sink::Interleaved { rtp, .. } => Framing::Interleaved(rtp + rtcp as u8),
            Sink::Udp { .. } => Framing::Datagram,
        }
    }
}

/// A stream about to play.
pub struct Stream {
    pub shared: Arc<Shared>,
    pub session: String,
    pub port: usize,
    pub frames: NewestFrame,
    /// The port's frames while they land, if this stream sends while compressing.
    pub landing: Option<LandingFrames>,
    pub sender: RtpSender,
    pub sink: Sink,
    pub cname: String,
    pub stop: oneshot::Receiver<()>,
}

/// Why a stream ended (logged).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    Stopped,
    ClientGone,
    NotColour(ColorMode),
    NoMoreFrames,
}

/// A frame's entropy-coded data without its EOI: what RTP/JPEG carries.
fn scan_of(snap: &FrameSnapshot) -> &[u8] {
    let data = &snap.data[..];
    data.strip_suffix(&EOI).unwrap_or(data)
}

/// A frame being sent while it lands.
struct Sending {
    /// The newest view of it.
    early: Arc<EarlyFrame>,
    qtables: [u8; 128],
    /// Scan bytes already in packets.
    sent: usize,
}

impl Sending {
    fn new(early: Arc<EarlyFrame>) -> Self {
        Sending {
            qtables: quant_tables_zigzag(early.format.quality),
            early,
            sent: 0,
        }
    }
    fn head(&self) -> JpegHead<'_> {
        JpegHead {
            width: self.early.format.width,
            height: self.early.format.height,
            qtables: &self.qtables,
            rtp_time: rtp_time(self.early.format.timestamp_us),
        }
    }
}

/// What woke a stream.
enum Event {
    /// More of a frame landed.
    Landed(Arc<EarlyFrame>),
    /// A frame is complete (validated snapshot).
    Complete(Arc<FrameSnapshot>),
}

/// How each frame went, for the log.
#[derive(Debug, Default)]
struct Counts {
    /// Sent while compressing, finished from the snapshot.
    early: u64,
    /// Sent whole once complete.
    whole: u64,
    /// Started early, not finished (its snapshot differed or never came): the receiver drops it.
    unfinished: u64,
    /// Not sent: the client had not taken the frames before.
    skipped: u64,
}

/// The next frame landing, or never if the stream does not send while compressing.
async fn landed(landing: &mut Option<LandingFrames>) -> Option<Arc<EarlyFrame>> {
    match landing {
        Some(rx) => {
            if rx.changed().await.is_err() {
                // The follower is gone: wait for complete frames only.
                *landing = None;
                return None;
            }
            rx.borrow_and_update().clone()
        }
        None => std::future::pending().await,
    }
}

impl Sink {
    /// Whether a new frame may start: nothing of the frames before waits in the queue.
    fn has_room(&self) -> bool {
        match self {
            Sink::Interleaved { queue, .. } => queue.capacity() > 0,
            Sink::Udp { .. } => true,
        }
    }

    /// Hands packets on; false if the client is gone.
    async fn deliver(&self, packets: Packets) -> bool {
        match self {
            // The frame was admitted when the queue had room: its parts wait for the
            // connection's writer (which gives up on a client that takes nothing for 10 s).
            Sink::Interleaved { queue, .. } => queue.send(packets.into_stream()).await.is_ok(),
            Sink::Udp { sockets, client } => {
                send_paced(&sockets.rtp, client.0, &packets).await;
                true
            }
        }
    }
}

/// Plays until stopped, the client goes, or the port leaves colour JPEG.
pub async fn run(mut stream: Stream) {
    // The newest frame at once, then each new one.
    stream.frames.mark_changed();
    let mut next_report = Instant::now();
    let mut last_frame: Option<(u64, u32)> = None;
    let mut counts = Counts::default();
    let mut sending: Option<Sending> = None;
    // The newest complete frame seen, and a frame refused when it began landing (its
    // completion is refused too: the client sees whole frames or none).
    let mut completed: Option<FrameNo> = None;
    let mut refused: Option<u32> = None;
    let mut rtcp_in = [0u8; 1500];
    let framing = stream.sink.framing(false);
    let end = loop {
        let rtcp_socket = match &stream.sink {
            Sink::Udp { sockets, .. } => Some(&sockets.rtcp),
            Sink::Interleaved { .. } => None,
        };
        let event = tokio::select! {
            biased;
            _ = &mut stream.stop => break End::Stopped,
            changed = stream.frames.changed() => {
                if changed.is_err() {
                    break End::NoMoreFrames;
                }
                match stream.frames.borrow_and_update().clone() {
                    Some(snap) => Event::Complete(snap),
                    None => continue,
                }
            }
            Some(early) = landed(&mut stream.landing) => Event::Landed(early),
            // Receiver reports keep a UDP session alive; their content is not used.
            Ok(_) = async { rtcp_socket.unwrap().recv(&mut rtcp_in).await }, if rtcp_socket.is_some() => {
                if let Some(entry) = stream.shared.sessions().get_mut(&stream.session) {
                    entry.last_seen = Instant::now();
                }
                continue;
            }
        };
        let (head_frame, packets, finished) = match event {
            Event::Landed(early) => {
                if completed.is_some_and(|c| c.reached(FrameNo(early.frame))) {
                    continue; // a view of a frame already complete
                }
                match &mut sending {
                    Some(s) if s.early.frame == early.frame => s.early = early,
                    _ => {
                        if sending.take().is_some() {
                            counts.unfinished += 1;
                        }
                        if refused == Some(early.frame) {
                            continue;
                        }
                        if !stream.sink.has_room() {
                            counts.skipped += 1;
                            refused = Some(early.frame);
                            continue;
                        }
                        sending = Some(Sending::new(early));
                    }
                }
                let Some(s) = sending.as_mut() else { continue };
                let mut data = Vec::new();
                s.early.copy_from(s.sent, &mut data);
                let mut packets = Packets::default();
                match stream.sender.packetize_part(
                    &s.head(),
                    s.sent,
                    &data,
                    false,
                    framing,
                    &mut packets,
                ) {
                    Ok(n) => s.sent += n,
                    Err(_) => {
                        // Too large for RTP/JPEG: refused once complete, too.
                        sending = None;
                        continue;
                    }
                }
                (s.early.frame, packets, None)
            }
            Event::Complete(snap) => {
                if snap.key.color != ColorMode::Jpeg {
                    break End::NotColour(snap.key.color);
                }
                completed = Some(FrameNo(snap.frame()));
                // Where this frame's packets start: after what went out early, or at 0.
                let from = match sending.take() {
                    Some(s) if s.early.frame == snap.frame() => {
                        if !s.early.completed_by(&snap) {
                            counts.unfinished += 1;
                            continue;
                        }
                        Some(s.sent)
                    }
                    Some(s) if FrameNo(snap.frame()).is_before(FrameNo(s.early.frame)) => {
                        // A later frame is already on its way; this one cannot go between.
                        sending = Some(s);
                        counts.skipped += 1;
                        continue;
                    }
                    Some(_) => {
                        counts.unfinished += 1;
                        None
                    }
                    None => None,
                };
                let from = match from {
                    Some(from) => from,
                    None if refused == Some(snap.frame()) => continue,
                    None if !stream.sink.has_room() => {
                        counts.skipped += 1;
                        continue;
                    }
                    None => 0,
                };
                let qtables = quant_tables_zigzag(snap.key.quality);
                let head = JpegHead {
                    width: snap.key.width,
                    height: snap.key.height,
                    qtables: &qtables,
                    rtp_time: rtp_time(snap.info.timestamp_us),
                };
                let scan = scan_of(&snap);
                let mut packets = Packets::default();
                if let Err(e) = stream.sender.packetize_part(
                    &head,
                    from,
                    &scan[from.min(scan.len())..],
                    true,
                    framing,
                    &mut packets,
                ) {
                    tracing::warn!(port = stream.port, frame = snap.frame(), error = %e, "frame not sent");
                    continue;
                }
                if from > 0 {
                    counts.early += 1;
                } else {
                    counts.whole += 1;
                }
                let time = (snap.info.timestamp_us, head.rtp_time);
                (snap.frame(), packets, Some(time))
            }
        };
        if !packets.is_empty() && !stream.sink.deliver(packets).await {
            break End::ClientGone;
        }
        let Some(time) = finished else { continue };
        tracing::trace!(port = stream.port, frame = head_frame, "frame sent");
        last_frame = Some(time);
        // A PLAY after PAUSE goes on from the next sequence number.
        if let Some(entry) = stream.shared.sessions().get_mut(&stream.session) {
            entry.next_seq = stream.sender.next_seq();
        }
        if Instant::now() >= next_report {
            next_report = Instant::now() + REPORT_EVERY;
            send_report(&stream, time.0, time.1, false).await;
        }
    };
    if end != End::ClientGone {
        // Nothing sent yet: the report that carries BYE is for the present.
        let (time_us, rtp) = last_frame.unwrap_or_else(|| {
            let now_us = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_micros() as u64);
            (now_us, rtp_time(now_us))
        });
        send_report(&stream, time_us, rtp, true).await;
    }
    tracing::info!(
        port = stream.port,
        session = %stream.session,
        reason = ?end,
        frames_early = counts.early,
        frames_whole = counts.whole,
        frames_unfinished = counts.unfinished,
        skipped_frames = counts.skipped,
        packets = stream.sender.packets_sent,
        "RTSP stream ended"
    );
    let mut sessions = stream.shared.sessions();
    if matches!(end, End::NotColour(_) | End::NoMoreFrames) {
        // The session cannot play any more: end it so the table frees its place.
        sessions.remove(&stream.session);
    }
}

/// Sends a frame's datagrams at no more than [`UDP_RATE`] bytes per second, in bursts of
/// [`UDP_BURST`]: a frame of a few hundred packets sent back to back overruns a receiver's
/// socket buffer (GStreamer's default is 512 KiB, a full-sensor frame ≈ 750 KiB) and loses
/// whole frames; on the camera's GbE link the wire paces them anyway.
async fn send_paced(socket: &UdpSocket, to: SocketAddr, packets: &Packets) {
    let start = tokio::time::Instant::now();
    let (mut sent, mut burst) = (0u64, 0usize);
    for packet in packets.iter() {
        // A client that went away shows as refused sends: its session times out; nothing
        // else to do here.
        let _ = socket.send_to(packet, to).await;
        sent += packet.len() as u64;
        burst += packet.len();
        if burst >= UDP_BURST {
            burst = 0;
            let due = start + Duration::from_nanos(sent * 1_000_000_000 / UDP_RATE);
            tokio::time::sleep_until(due).await;
        }
    }
}

async fn send_report(stream: &Stream, time_us: u64, rtp: u32, bye: bool) {
    let mut packets = Packets::default();
    stream.sender.report(
        time_us,
        rtp,
        &stream.cname,
        bye,
        stream.sink.framing(true),
        &mut packets,
    );
    match &stream.sink {
        Sink::Interleaved { queue, .. } => {
            // A full queue skips the report: the next one follows in a few seconds.
            let _ = queue.try_send(packets.into_stream());
        }
        Sink::Udp { sockets, client } => {
            for packet in packets.iter() {
                let _ = sockets.rtcp.send_to(packet, client.1).await;
            }
        }
    }
}
