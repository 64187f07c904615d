//! One playing stream: follows its port's newest frame, packetizes each as RTP/JPEG, and hands
//! the packets to its connection (interleaved) or sends them from its UDP sockets; an RTCP
//! sender report every [`REPORT_EVERY`], and BYE when the stream ends.
//!
//! A frame is handed to an interleaved connection only if its queue has room for it
//! (`try_reserve` before packetizing): a client that reads slowly skips whole frames and the
//! sequence numbers it sees have no gaps. Only colour JPEG travels (RFC 2435 has no mono or
//! JP4): a port switched to another mode ends its streams with BYE.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};

use super::Shared;
use super::rtp::{Framing, JpegFrame, Packets, RtpSender, rtp_time};
use crate::circbuf::jpeg::{EOI, quant_tables_zigzag};
use crate::circbuf::store::FrameSnapshot;
use crate::hw::cmprs::ColorMode;
use crate::images::NewestFrame;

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

/// The RTP/JPEG view of a snapshot: its scan (entropy-coded data without EOI) and size.
fn jpeg_frame<'a>(snap: &'a FrameSnapshot, qtables: &'a [u8; 128]) -> JpegFrame<'a> {
    let data = &snap.data[..];
    let scan = data.strip_suffix(&EOI).unwrap_or(data);
    JpegFrame {
        width: snap.key.width,
        height: snap.key.height,
        qtables,
        scan,
        rtp_time: rtp_time(snap.info.timestamp_us),
    }
}

/// Plays until stopped, the client goes, or the port leaves colour JPEG.
pub async fn run(mut stream: Stream) {
    // The newest frame at once, then each new one.
    stream.frames.mark_changed();
    let mut next_report = Instant::now();
    let mut last_frame: Option<(u64, u32)> = None;
    let mut skipped = 0u64;
    let mut rtcp_in = [0u8; 1500];
    let end = loop {
        let rtcp_socket = match &stream.sink {
            Sink::Udp { sockets, .. } => Some(&sockets.rtcp),
            Sink::Interleaved { .. } => None,
        };
        let snap = tokio::select! {
            biased;
            _ = &mut stream.stop => break End::Stopped,
            changed = stream.frames.changed() => {
                if changed.is_err() {
                    break End::NoMoreFrames;
                }
                stream.frames.borrow_and_update().clone()
            }
            // Receiver reports keep a UDP session alive; their content is not used.
            Ok(_) = async { rtcp_socket.unwrap().recv(&mut rtcp_in).await }, if rtcp_socket.is_some() => {
                if let Some(entry) = stream.shared.sessions().get_mut(&stream.session) {
                    entry.last_seen = Instant::now();
                }
                continue;
            }
        };
        let Some(snap) = snap else { continue };
        if snap.key.color != ColorMode::Jpeg {
            break End::NotColour(snap.key.color);
        }
        let qtables = quant_tables_zigzag(snap.key.quality);
        let frame = jpeg_frame(&snap, &qtables);
        let framing = stream.sink.framing(false);
        let sent = match &stream.sink {
            Sink::Interleaved { queue, .. } => {
                let permit = match queue.try_reserve() {
                    Ok(permit) => permit,
                    Err(mpsc::error::TrySendError::Full(())) => {
                        skipped += 1;
                        continue;
                    }
                    Err(mpsc::error::TrySendError::Closed(())) => break End::ClientGone,
                };
                let mut packets = Packets::default();
                let packetized = stream.sender.packetize(&frame, framing, &mut packets);
                if packetized.is_ok() {
                    permit.send(packets.into_stream());
                }
                packetized.is_ok()
            }
            Sink::Udp { sockets, client } => {
                let mut packets = Packets::default();
                let packetized = stream.sender.packetize(&frame, framing, &mut packets);
                if packetized.is_ok() {
                    send_paced(&sockets.rtp, client.0, &packets).await;
                }
                packetized.is_ok()
            }
        };
        if !sent {
            tracing::warn!(
                port = stream.port,
                frame = snap.frame(),
                "frame too large for RTP/JPEG"
            );
            continue;
        }
        last_frame = Some((snap.info.timestamp_us, frame.rtp_time));
        // A PLAY after PAUSE goes on from the next sequence number.
        if let Some(entry) = stream.shared.sessions().get_mut(&stream.session) {
            entry.next_seq = stream.sender.next_seq();
        }
        if Instant::now() >= next_report {
            next_report = Instant::now() + REPORT_EVERY;
            if let Some((time_us, rtp)) = last_frame {
                send_report(&stream, time_us, rtp, false).await;
            }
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
        skipped_frames = skipped,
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
