//! RTP/JPEG packets (RFC 2435) from camd's frames, and the RTCP packets (RFC 3550) a sender
//! owes its receivers: sender reports with an SDES CNAME, and BYE.
//!
//! A frame goes as one run of packets of at most [`MAX_PAYLOAD`] payload bytes: each starts
//! with the 8-byte JPEG header (fragment offset, type 1 = 4:2:0, Q = 255, size in 8-pixel
//! units), the first also with the frame's two quantisation tables, the last with the marker
//! bit. The receiver rebuilds the JPEG file from the standard Huffman tables (which camd's
//! compressor uses), the tables sent and the size, so the file it decodes is the file
//! `/ports/N/img` serves. camd writes no restart markers, so types 64..127 are never used.

use std::ops::Range;

/// RTP payload type of JPEG (RFC 3551, static).
pub const PAYLOAD_TYPE: u8 = 26;
/// RTP clock of video: 90 kHz.
pub const CLOCK_RATE: u64 = 90_000;
/// Payload bytes of one RTP packet (JPEG header, tables, data): with the IP, UDP and RTP
/// headers it fits a 1500-byte Ethernet frame, and so does it with TCP's and interleaving's.
pub const MAX_PAYLOAD: usize = 1400;
/// Largest width or height the JPEG header's size bytes can say (255 × 8); larger frames carry
/// 0 there and receivers take the size from the SDP's `a=x-dimensions`.
pub const MAX_HEADER_DIMENSION: u16 = 2040;
/// RFC 2435 type 1: YCbCr 4:2:0 (camd's colour JPEG: Y sampled 2×2, Cb and Cr 1×1).
pub const JPEG_TYPE_420: u8 = 1;

const RTP_HEADER: usize = 12;
const JPEG_HEADER: usize = 8;
const QTABLE_HEADER: usize = 4;
/// Q of 128..=255 carries the tables in-band; 255 says they may differ in every frame.
const Q_IN_BAND: u8 = 255;
/// Fragment offsets are 24 bits.
const MAX_SCAN_BYTES: usize = 1 << 24;
/// Seconds from the NTP epoch (1900) to the Unix epoch (1970).
const NTP_UNIX_OFFSET: u64 = 2_208_988_800;

/// What every packet of a frame says about it (RFC 2435's main JPEG header and tables).
#[derive(Debug, Clone, Copy)]
pub struct JpegHead<'a> {
    pub width: u16,
    pub height: u16,
    /// Luminance then chrominance quantisation table, 64 bytes each, zig-zag order.
    pub qtables: &'a [u8; 128],
    pub rtp_time: u32,
}

/// Why a frame cannot go out as RTP/JPEG.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PacketizeError {
    #[error("a {0}-byte scan does not fit RTP/JPEG's 24-bit fragment offset")]
    TooLarge(usize),
}

/// How packets travel: as datagrams (UDP), or on a TCP connection interleaved with RTSP, each
/// after `$`, its channel and its length (RFC 2326 §10.12).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    Datagram,
    Interleaved(u8),
}

/// The packets of one frame (or one RTCP compound packet), back to back in one buffer.
#[derive(Debug, Default)]
pub struct Packets {
    bytes: Vec<u8>,
    /// Each packet's bytes in `bytes`, framing included.
    packets: Vec<Range<usize>>,
}

impl Packets {
    /// All packets as one byte stream (what an interleaved connection writes).
    pub fn as_stream(&self) -> &[u8] {
        &self.bytes
    }
    pub fn into_stream(self) -> Vec<u8> {
        self.bytes
    }
    /// Each packet (what a datagram socket sends, one `send` each).
    pub fn iter(&self) -> impl Iterator<Item = &[u8]> {
        self.packets.iter().map(|r| &self.bytes[r.clone()])
    }
    pub fn len(&self) -> usize {
        self.packets.len()
    }
    pub fn is_empty(&self) -> bool {
        self.packets.is_empty()
    }

    /// Starts a packet of `len` bytes (framing excluded) and returns where its bytes start.
    fn begin(&mut self, framing: Framing, len: usize) -> usize {
        let start = self.bytes.len();
        if let Framing::Interleaved(channel) = framing {
            self.bytes.push(b'$');
            self.bytes.push(channel);
            self.bytes.extend_from_slice(&(len as u16).to_be_bytes());
        }
        self.packets.push(start..start);
        self.bytes.len()
    }

    fn end(&mut self) {
        let end = self.bytes.len();
        if let Some(last) = self.packets.last_mut() {
            last.end = end;
        }
    }
}

/// An RTP sender: its SSRC, the next sequence number, and the counts its sender reports give.
#[derive(Debug, Clone)]
pub struct RtpSender {
    pub ssrc: u32,
    seq: u16,
    pub packets_sent: u32,
    pub octets_sent: u32,
}

impl RtpSender {
    pub fn new(ssrc: u32, first_seq: u16) -> Self {
        RtpSender {
            ssrc,
            seq: first_seq,
            packets_sent: 0,
            octets_sent: 0,
        }
    }

    /// The sequence number the next packet gets (PLAY's RTP-Info says it).
    pub fn next_seq(&self) -> u16 {
        self.seq
    }

    /// Appends the packets of a whole frame: `scan` is its entropy-coded data (no marker
    /// before it, no EOI after it).
    pub fn packetize(
        &mut self,
        head: &JpegHead<'_>,
        scan: &[u8],
        framing: Framing,
        out: &mut Packets,
    ) -> Result<(), PacketizeError> {
        self.packetize_part(head, 0, scan, true, framing, out)
            .map(|_| ())
    }

    /// Appends packets for `data`, the frame's scan bytes from fragment offset `offset` on
    /// (a frame sent while it is compressed goes in several calls, in order). With `last`, all
    /// of `data` goes and the final packet has the marker bit; otherwise only full packets, and
    /// the rest (less than one packet) waits for the next call. Returns the bytes sent.
    pub fn packetize_part(
        &mut self,
        head: &JpegHead<'_>,
        offset: usize,
        data: &[u8],
        last: bool,
        framing: Framing,
        out: &mut Packets,
    ) -> Result<usize, PacketizeError> {
        let end = offset + data.len();
        if end >= MAX_SCAN_BYTES {
            return Err(PacketizeError::TooLarge(end));
        }
        let size_byte = |d: u16| {
            if d > MAX_HEADER_DIMENSION {
                0
            } else {
                d.div_ceil(8) as u8
            }
        };
        let (width, height) = (size_byte(head.width), size_byte(head.height));
        let mut at = offset;
        loop {
            let tables = if at == 0 {
                QTABLE_HEADER + head.qtables.len()
            } else {
                0
            };
            let room = MAX_PAYLOAD - JPEG_HEADER - tables;
            let take = room.min(end - at);
            let marker = last && at + take == end;
            // Without `last`, a packet goes only if it is full; with it, an empty scan still
            // makes one (marked) packet, so the receiver sees the frame end.
            if !last && take < room {
                return Ok(at - offset);
            }
            let payload = JPEG_HEADER + tables + take;
            out.begin(framing, RTP_HEADER + payload);
            // RTP: V=2, no padding, extension or CSRC; marker on the frame's last packet.
            out.bytes.push(0x80);
            out.bytes.push(PAYLOAD_TYPE | if marker { 0x80 } else { 0 });
            out.bytes.extend_from_slice(&self.seq.to_be_bytes());
            out.bytes.extend_from_slice(&head.rtp_time.to_be_bytes());
            out.bytes.extend_from_slice(&self.ssrc.to_be_bytes());
            // JPEG header: type-specific 0, 24-bit fragment offset, type, Q, width, height.
            out.bytes.push(0);
            out.bytes.extend_from_slice(&(at as u32).to_be_bytes()[1..]);
            out.bytes
                .extend_from_slice(&[JPEG_TYPE_420, Q_IN_BAND, width, height]);
            if tables > 0 {
                // Quantisation table header: MBZ, precision 0 (8-bit tables), length.
                out.bytes.extend_from_slice(&[0, 0]);
                out.bytes
                    .extend_from_slice(&(head.qtables.len() as u16).to_be_bytes());
                out.bytes.extend_from_slice(head.qtables);
            }
            out.bytes
                .extend_from_slice(&data[at - offset..at - offset + take]);
            out.end();
            self.seq = self.seq.wrapping_add(1);
            self.packets_sent = self.packets_sent.wrapping_add(1);
            self.octets_sent = self.octets_sent.wrapping_add(payload as u32);
            at += take;
            if marker || (!last && at == end) {
                return Ok(at - offset);
            }
        }
    }

    /// Appends an RTCP compound packet to `out`: a sender report mapping the capture time
    /// `time_us` (camera clock, µs since the Unix epoch) to `rtp_time`, the SDES CNAME, and
    /// BYE if the stream ends.
    pub fn report(
        &self,
        time_us: u64,
        rtp_time: u32,
        cname: &str,
        bye: bool,
        framing: Framing,
        out: &mut Packets,
    ) {
        let cname = &cname.as_bytes()[..cname.len().min(255)];
        // SDES chunk: SSRC, CNAME item (type, length, text), a zero item ending the list,
        // padded with zeros to a 32-bit boundary.
        let chunk = (4 + 2 + cname.len() + 1).div_ceil(4) * 4;
        let len = 28 + 4 + chunk + if bye { 8 } else { 0 };
        out.begin(framing, len);
        let b = &mut out.bytes;
        // SR: V=2, no reception reports, PT 200, length 6 (in 32-bit words less one).
        b.extend_from_slice(&[0x80, 200, 0, 6]);
        b.extend_from_slice(&self.ssrc.to_be_bytes());
        b.extend_from_slice(&ntp_timestamp(time_us).to_be_bytes());
        b.extend_from_slice(&rtp_time.to_be_bytes());
        b.extend_from_slice(&self.packets_sent.to_be_bytes());
        b.extend_from_slice(&self.octets_sent.to_be_bytes());
        // SDES: one chunk.
        b.extend_from_slice(&[0x81, 202]);
        b.extend_from_slice(&((chunk / 4) as u16).to_be_bytes());
        let chunk_start = b.len();
        b.extend_from_slice(&self.ssrc.to_be_bytes());
        b.extend_from_slice(&[1, cname.len() as u8]);
        b.extend_from_slice(cname);
        b.resize(chunk_start + chunk, 0);
        if bye {
            b.extend_from_slice(&[0x81, 203, 0, 1]);
            b.extend_from_slice(&self.ssrc.to_be_bytes());
        }
        out.end();
    }
}

/// The RTP timestamp of a frame captured at `time_us` (camera clock): the camera clock itself
/// at 90 kHz, so the streams of all ports (and all sessions) share one timeline.
pub fn rtp_time(time_us: u64) -> u32 {
    (time_us as u128 * CLOCK_RATE as u128 / 1_000_000) as u32
}

/// A camera-clock time (µs since the Unix epoch) as a 64-bit NTP timestamp.
pub fn ntp_timestamp(time_us: u64) -> u64 {
    let secs = time_us / 1_000_000 + NTP_UNIX_OFFSET;
    let frac = ((time_us % 1_000_000) << 32) / 1_000_000;
    (secs << 32) | frac
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(width: u16, height: u16) -> (JpegHead<'static>, &'static [u8; 128]) {
        static TABLES: [u8; 128] = {
            let mut t = [0u8; 128];
            let mut i = 0;
            while i < 128 {
                t[i] = i as u8 + 1;
                i += 1;
            }
            t
        };
        (
            JpegHead {
                width,
                height,
                qtables: &TABLES,
                rtp_time: 0x1234_5678,
            },
            &TABLES,
        )
    }

    /// Reassembles what a depayloader would: (offsets, marker flags, tables, scan).
    fn depayload(packets: &Packets) -> (Vec<u32>, Vec<bool>, Vec<u8>, Vec<u8>) {
        let (mut offsets, mut markers, mut tables, mut scan) = (vec![], vec![], vec![], vec![]);
        for p in packets.iter() {
            assert!(p.len() - RTP_HEADER <= MAX_PAYLOAD);
            assert_eq!(p[0], 0x80);
            assert_eq!(p[1] & 0x7f, PAYLOAD_TYPE);
            markers.push(p[1] & 0x80 != 0);
            let j = &p[RTP_HEADER..];
            let offset = u32::from_be_bytes([0, j[1], j[2], j[3]]);
            assert_eq!((j[4], j[5]), (JPEG_TYPE_420, 255));
            let mut data = &j[JPEG_HEADER..];
            if offset == 0 {
                assert_eq!(&data[..4], &[0, 0, 0, 128]);
                tables.extend_from_slice(&data[4..132]);
                data = &data[132..];
            }
            assert_eq!(offset as usize, scan.len(), "fragments in order, no gaps");
            offsets.push(offset);
            scan.extend_from_slice(data);
        }
        (offsets, markers, tables, scan)
    }

    #[test]
    fn a_frame_is_split_into_mtu_sized_fragments_with_tables_first_and_marker_last() {
        let scan: Vec<u8> = (0..10_000u32).map(|i| (i * 7) as u8).collect();
        let (f, tables) = frame(1920, 1088);
        let mut sender = RtpSender::new(0xdead_beef, 65_530);
        let mut out = Packets::default();
        sender
            .packetize(&f, &scan, Framing::Datagram, &mut out)
            .unwrap();
        let (offsets, markers, got_tables, got_scan) = depayload(&out);
        assert_eq!(got_scan, scan);
        assert_eq!(&got_tables[..], &tables[..]);
        assert_eq!(markers.iter().filter(|&&m| m).count(), 1);
        assert!(markers.last().copied().unwrap());
        assert!(offsets.len() >= 8);
        let first = out.iter().next().unwrap();
        assert_eq!(&first[RTP_HEADER + 6..RTP_HEADER + 8], &[240, 136]);
        // Sequence numbers run on across the wrap.
        let seqs: Vec<u16> = out
            .iter()
            .map(|p| u16::from_be_bytes([p[2], p[3]]))
            .collect();
        assert_eq!(seqs[0], 65_530);
        assert_eq!(seqs[6], 0);
        assert_eq!(sender.next_seq(), seqs.last().unwrap().wrapping_add(1));
        assert_eq!(sender.packets_sent as usize, out.len());
    }

    #[test]
    fn sizes_above_2040_pixels_say_zero_and_interleaving_frames_each_packet() {
        let scan = vec![0x55u8; 3000];
        let (f, _) = frame(2592, 1936);
        let mut out = Packets::default();
        RtpSender::new(1, 0)
            .packetize(&f, &scan, Framing::Interleaved(4), &mut out)
            .unwrap();
        let stream = out.as_stream();
        let mut at = 0;
        let mut n = 0;
        while at < stream.len() {
            assert_eq!((stream[at], stream[at + 1]), (b'$', 4));
            let len = u16::from_be_bytes([stream[at + 2], stream[at + 3]]) as usize;
            let packet = &stream[at + 4..at + 4 + len];
            assert_eq!(&packet[RTP_HEADER + 6..RTP_HEADER + 8], &[0, 242]);
            at += 4 + len;
            n += 1;
        }
        assert_eq!(at, stream.len());
        assert_eq!(n, out.len());
    }

    #[test]
    fn an_empty_scan_is_one_marked_packet_and_an_oversized_one_is_refused() {
        let (f, _) = frame(64, 64);
        let mut out = Packets::default();
        RtpSender::new(1, 0)
            .packetize(&f, &[], Framing::Datagram, &mut out)
            .unwrap();
        assert_eq!(out.len(), 1);
        assert!(out.iter().next().unwrap()[1] & 0x80 != 0);
        let big = vec![0u8; MAX_SCAN_BYTES];
        assert_eq!(
            RtpSender::new(1, 0).packetize(&f, &big, Framing::Datagram, &mut Packets::default()),
            Err(PacketizeError::TooLarge(MAX_SCAN_BYTES))
        );
    }

    #[test]
    fn a_frame_sent_in_parts_is_the_frame_sent_whole() {
        let scan: Vec<u8> = (0..50_000u32).map(|i| (i * 13 + 5) as u8).collect();
        let (f, _) = frame(1920, 1088);
        let mut whole = Packets::default();
        RtpSender::new(7, 100)
            .packetize(&f, &scan, Framing::Datagram, &mut whole)
            .unwrap();
        // Pieces as the compressor's chunks land: ragged sizes, the unsent rest carried on.
        let mut sender = RtpSender::new(7, 100);
        let mut parts = Packets::default();
        let (mut sent, mut landed) = (0usize, 0usize);
        for piece in [1, 900, 1267, 6000, 13, 20_000, 9_000] {
            landed += piece;
            sent += sender
                .packetize_part(
                    &f,
                    sent,
                    &scan[sent..landed],
                    false,
                    Framing::Datagram,
                    &mut parts,
                )
                .unwrap();
            assert!(landed - sent < MAX_PAYLOAD, "at most a packet's room waits");
        }
        sender
            .packetize_part(&f, sent, &scan[sent..], true, Framing::Datagram, &mut parts)
            .unwrap();
        let whole: Vec<&[u8]> = whole.iter().collect();
        let parts: Vec<&[u8]> = parts.iter().collect();
        assert_eq!(parts, whole);
    }

    #[test]
    fn sender_reports_map_capture_time_to_rtp_time() {
        let mut sender = RtpSender::new(0x0102_0304, 0);
        sender.packets_sent = 10;
        sender.octets_sent = 12_345;
        let mut out = Packets::default();
        let t = 1_767_225_600_250_000; // 2026-01-01T00:00:00.25Z
        sender.report(
            t,
            rtp_time(t),
            "port0@camd",
            true,
            Framing::Datagram,
            &mut out,
        );
        let p = out.iter().next().unwrap();
        assert_eq!(p.len() % 4, 0);
        assert_eq!(&p[..2], &[0x80, 200]);
        let ntp = u64::from_be_bytes(p[8..16].try_into().unwrap());
        assert_eq!(ntp >> 32, 1_767_225_600 + NTP_UNIX_OFFSET);
        assert_eq!(ntp & 0xffff_ffff, 1 << 30);
        assert_eq!(
            u32::from_be_bytes(p[16..20].try_into().unwrap()),
            rtp_time(t)
        );
        assert_eq!(u32::from_be_bytes(p[20..24].try_into().unwrap()), 10);
        assert_eq!(&p[28..30], &[0x81, 202]);
        let sdes_words = u16::from_be_bytes([p[30], p[31]]) as usize;
        assert_eq!(&p[38..48], b"port0@camd");
        let bye = 28 + 4 + sdes_words * 4;
        assert_eq!(&p[bye..bye + 2], &[0x81, 203]);
        assert_eq!(bye + 8, p.len());
        // 90 kHz: a frame period of 1/30 s is 3000 ticks.
        assert_eq!(rtp_time(t + 33_333).wrapping_sub(rtp_time(t)), 2999);
    }
}
