//! What the compressor writes and what its readers must agree on — the formats on both sides
//! of the DMA, as pure data and pure functions (the register side is in [`super::regmap::cmprs`]):
//!
//! - the frame layout in a port's circular buffer (x393 style): a 32-byte header carrying the
//!   0xFFFF signature, the JPEG entropy-coded data only, zero padding, and a 12-byte trailer
//!   (timestamp, `0xFF000000 | length`) that ends on a 32-byte boundary;
//! - the histogram DMA layout (16 frames × 4 colours × 256 bins);
//! - the JPEG tables the compressor encodes with (quantisation for a quality, the standard
//!   Huffman tables), which the reader repeats in the header it generates;
//! - the JP4 block order (each 16×16 Bayer macroblock as four single-colour 8×8 blocks).
//!
//! docs/images.md has the pictures; docs/registers.md the registers.

/// Every frame record starts and ends on this boundary (the compressor writes 32-byte units).
pub const ALIGN: usize = 32;
pub const HEADER_BYTES: usize = 32;
pub const TRAILER_BYTES: usize = 12;
/// Bytes 26–27 of a complete frame's header. JPEG entropy-coded data never contains FF FF
/// (every FF is followed by a stuffed 00), so a reader that finds anything else there knows the
/// record was overwritten.
pub const SIGNATURE: u16 = 0xffff;
/// The trailer's length field is 24 bits wide.
pub const MAX_DATA_BYTES: usize = 0x00ff_ffff;
/// Marker of the trailer's last word (`0xFF000000 | length`).
pub const TRAILER_MARK: u32 = 0xff00_0000;

/// How a frame was encoded (FORMAT register bits 3:0, header byte 18).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorMode {
    /// Colour JPEG, YCbCr 4:2:0, from a 3×3 demosaic of the Bayer data.
    Jpeg,
    /// Monochrome JPEG of the demosaiced luminance.
    Mono,
    /// Raw Bayer, each 16×16 macroblock rearranged into four single-colour 8×8 blocks and
    /// encoded as monochrome (Elphel JP4).
    Jp4,
}

impl ColorMode {
    pub const fn code(self) -> u8 {
        match self {
            ColorMode::Jpeg => 0,
            ColorMode::Mono => 1,
            ColorMode::Jp4 => 2,
        }
    }

    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(ColorMode::Jpeg),
            1 => Some(ColorMode::Mono),
            2 => Some(ColorMode::Jp4),
            _ => None,
        }
    }

    pub const fn components(self) -> usize {
        match self {
            ColorMode::Jpeg => 3,
            ColorMode::Mono | ColorMode::Jp4 => 1,
        }
    }

    pub const fn as_str(self) -> &'static str {
        match self {
            ColorMode::Jpeg => "jpeg",
            ColorMode::Mono => "mono",
            ColorMode::Jp4 => "jp4",
        }
    }
}

/// The 32-byte record header (little-endian fields).
///
/// | bytes | field |
/// |---|---|
/// | 0–3 | sensor frame number (full 32 bits) |
/// | 4–7, 8–11 | compression-done time: seconds, microseconds |
/// | 12–15 | reserved (0) |
/// | 16 | quality (1..=100) |
/// | 17 | reserved (0) |
/// | 18 | colour mode ([`ColorMode::code`]) |
/// | 19 | bits 1:0 Bayer shift, bit 2 horizontal flip, bit 3 vertical flip |
/// | 20–21, 22–23 | width, height of the encoded image (pixels) |
/// | 24–25 | frame number mod 2048 (metadata page index) |
/// | 26–27 | signature 0xFFFF (written last, when the frame is complete) |
/// | 28–31 | length of the entropy-coded data (bytes) |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameHeader {
    pub frame: u32,
    pub done_sec: u32,
    pub done_usec: u32,
    pub quality: u8,
    pub color: u8,
    pub flags: u8,
    pub width: u16,
    pub height: u16,
    pub meta_index: u16,
    pub signature: u16,
    pub length: u32,
}

pub const FLAG_FLIP_H: u8 = 1 << 2;
pub const FLAG_FLIP_V: u8 = 1 << 3;
/// Frames whose metadata the header's page index distinguishes.
pub const META_PAGES: u32 = 2048;

impl FrameHeader {
    pub fn encode(&self) -> [u8; HEADER_BYTES] {
        let mut b = [0u8; HEADER_BYTES];
        b[0..4].copy_from_slice(&self.frame.to_le_bytes());
        b[4..8].copy_from_slice(&self.done_sec.to_le_bytes());
        b[8..12].copy_from_slice(&self.done_usec.to_le_bytes());
        b[16] = self.quality;
        b[18] = self.color;
        b[19] = self.flags;
        b[20..22].copy_from_slice(&self.width.to_le_bytes());
        b[22..24].copy_from_slice(&self.height.to_le_bytes());
        b[24..26].copy_from_slice(&self.meta_index.to_le_bytes());
        b[26..28].copy_from_slice(&self.signature.to_le_bytes());
        b[28..32].copy_from_slice(&self.length.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8; HEADER_BYTES]) -> Self {
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        FrameHeader {
            frame: u32_at(0),
            done_sec: u32_at(4),
            done_usec: u32_at(8),
            quality: b[16],
            color: b[18],
            flags: b[19],
            width: u16_at(20),
            height: u16_at(22),
            meta_index: u16_at(24),
            signature: u16_at(26),
            length: u32_at(28),
        }
    }

    pub fn color_mode(&self) -> Option<ColorMode> {
        ColorMode::from_code(self.color)
    }

    pub fn bayer_shift(&self) -> u8 {
        self.flags & 3
    }

    pub fn done_us(&self) -> u64 {
        self.done_sec as u64 * 1_000_000 + self.done_usec as u64
    }
}

/// The 12-byte trailer: frame timestamp (seconds, microseconds) and `0xFF000000 | length`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTrailer {
    pub sec: u32,
    pub usec: u32,
    pub length: u32,
}

impl FrameTrailer {
    pub fn encode(&self) -> [u8; TRAILER_BYTES] {
        let mut b = [0u8; TRAILER_BYTES];
        b[0..4].copy_from_slice(&self.sec.to_le_bytes());
        b[4..8].copy_from_slice(&self.usec.to_le_bytes());
        b[8..12].copy_from_slice(&(TRAILER_MARK | (self.length & 0x00ff_ffff)).to_le_bytes());
        b
    }

    /// `None` if the marker byte is missing (not a trailer).
    pub fn decode(b: &[u8; TRAILER_BYTES]) -> Option<Self> {
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let last = u32_at(8);
        (last & TRAILER_MARK == TRAILER_MARK).then_some(FrameTrailer {
            sec: u32_at(0),
            usec: u32_at(4),
            length: last & 0x00ff_ffff,
        })
    }

    pub fn timestamp_us(&self) -> u64 {
        self.sec as u64 * 1_000_000 + self.usec as u64
    }
}

/// Bytes a frame record occupies in the ring: header, data, padding, trailer, rounded up to
/// [`ALIGN`].
pub const fn record_bytes(length: usize) -> usize {
    (HEADER_BYTES + length + TRAILER_BYTES).div_ceil(ALIGN) * ALIGN
}

// ---- histograms -------------------------------------------------------------------------

/// Histograms kept in the DMA area (slot = frame mod 16, as the FPGA keeps 16 frames).
pub const HIST_FRAMES: usize = 16;
pub const HIST_BINS: usize = 256;
/// Colour order of the four histograms: red, green (red rows), green (blue rows), blue.
pub const HIST_COLORS: usize = 4;
pub const HIST_COLOR_NAMES: [&str; HIST_COLORS] = ["r", "g", "gb", "b"];
/// One frame's histograms: 4 × 256 little-endian u32.
pub const HIST_FRAME_BYTES: usize = HIST_COLORS * HIST_BINS * 4;
pub const HIST_BUFFER_BYTES: usize = HIST_FRAMES * HIST_FRAME_BYTES;

/// The sensor channel's gamma curve, applied to the 12-bit counts before the histograms and
/// the compressor see them: `level = 255 · (counts / 4095)^GAMMA_POWER` (Elphel's default
/// curve; camd loads no other table).
pub const GAMMA_POWER: f64 = 0.57;

/// The linear signal (fraction of the sensor's full scale) behind a histogram level
/// (0..=255, fractional levels interpolate): the inverse of the gamma curve.
pub fn level_to_linear(level: f64) -> f64 {
    (level / 255.0).clamp(0.0, 1.0).powf(1.0 / GAMMA_POWER)
}

pub const fn hist_offset(frame: u32) -> usize {
    (frame as usize % HIST_FRAMES) * HIST_FRAME_BYTES
}

/// Which histogram (0 r, 1 g, 2 gb, 3 b) a Bayer pixel belongs to, for the MT9P006 pattern
/// (row 0: G R, row 1: B G) moved by `bayer_shift` (bit 0 swaps columns, bit 1 rows).
pub const fn bayer_color(x: usize, y: usize, bayer_shift: u8) -> usize {
    let col = (x ^ (bayer_shift as usize & 1)) & 1;
    let row = (y ^ ((bayer_shift as usize >> 1) & 1)) & 1;
    match (row, col) {
        (0, 0) => 1, // green on a red row
        (0, _) => 0, // red
        (_, 0) => 3, // blue
        _ => 2,      // green on a blue row
    }
}

// ---- JPEG tables --------------------------------------------------------------------------

/// Zig-zag scan position → natural (row-major) index.
pub const ZIGZAG: [u8; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

/// ITU T.81 Annex K.1 luminance table, natural order.
const BASE_LUMA: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113,
    92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];

/// Annex K.1 chrominance table, natural order.
const BASE_CHROMA: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// Quantisation table for a quality 1..=100 (the usual scaling of the Annex K tables: 50 is
/// the table itself, 100 all ones), natural order, 8-bit entries.
pub fn quant_table(quality: u8, chroma: bool) -> [u8; 64] {
    let q = quality.clamp(1, 100) as u32;
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    let base = if chroma { &BASE_CHROMA } else { &BASE_LUMA };
    base.map(|v| ((v as u32 * scale + 50) / 100).clamp(1, 255) as u8)
}

/// A Huffman table as JPEG's DHT segment carries it: code counts per length 1..16, values.
#[derive(Debug, Clone, Copy)]
pub struct HuffmanSpec {
    pub class_id: u8,
    pub bits: [u8; 16],
    pub values: &'static [u8],
}

/// The standard (Annex K.3) tables: luminance DC, luminance AC, chrominance DC, chrominance AC.
pub const HUFFMAN_TABLES: [HuffmanSpec; 4] = [
    HuffmanSpec {
        class_id: 0x00,
        bits: [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
        values: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    },
    HuffmanSpec {
        class_id: 0x10,
        bits: [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d],
        values: &LUMA_AC_VALUES,
    },
    HuffmanSpec {
        class_id: 0x01,
        bits: [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
        values: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    },
    HuffmanSpec {
        class_id: 0x11,
        bits: [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77],
        values: &CHROMA_AC_VALUES,
    },
];

const LUMA_AC_VALUES: [u8; 162] = [
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
    0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5,
    0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2,
    0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];

const CHROMA_AC_VALUES: [u8; 162] = [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0,
    0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26,
    0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5,
    0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
    0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda,
    0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];

// ---- JP4 ----------------------------------------------------------------------------------

/// JP4 images cover whole 16×16 macroblocks.
pub const JP4_MACROBLOCK: usize = 16;

/// Source pixel (in the Bayer image) of pixel `(x, y)` of the JP4 (monochrome) image: within
/// each 16×16 macroblock, quadrant (qx, qy) holds the 8×8 pixels of Bayer phase (qx, qy).
pub const fn jp4_source(x: usize, y: usize) -> (usize, usize) {
    let (mx, my) = (x / 16 * 16, y / 16 * 16);
    let (qx, qy) = ((x % 16) / 8, (y % 16) / 8);
    let (i, j) = (x % 8, y % 8);
    (mx + 2 * i + qx, my + 2 * j + qy)
}

/// Bayer → JP4 order (`width`, `height` multiples of 16).
pub fn jp4_shuffle(bayer: &[u8], width: usize, height: usize, out: &mut Vec<u8>) {
    out.clear();
    out.resize(width * height, 0);
    for y in 0..height {
        for x in 0..width {
            let (sx, sy) = jp4_source(x, y);
            out[y * width + x] = bayer[sy * width + sx];
        }
    }
}

/// JP4 order → Bayer (the inverse of [`jp4_shuffle`]).
pub fn jp4_unshuffle(jp4: &[u8], width: usize, height: usize, out: &mut Vec<u8>) {
    out.clear();
    out.resize(width * height, 0);
    for y in 0..height {
        for x in 0..width {
            let (sx, sy) = jp4_source(x, y);
            out[sy * width + sx] = jp4[y * width + x];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_trailer_round_trip() {
        let header = FrameHeader {
            frame: 0x1234_5678,
            done_sec: 7,
            done_usec: 999_999,
            quality: 90,
            color: ColorMode::Jp4.code(),
            flags: 1 | FLAG_FLIP_V,
            width: 640,
            height: 480,
            meta_index: 17,
            signature: SIGNATURE,
            length: 100_001,
        };
        let bytes = header.encode();
        assert_eq!(&bytes[26..28], &[0xff, 0xff]);
        assert_eq!(FrameHeader::decode(&bytes), header);
        let trailer = FrameTrailer {
            sec: 1,
            usec: 2,
            length: 100_001,
        };
        assert_eq!(FrameTrailer::decode(&trailer.encode()), Some(trailer));
        assert_eq!(FrameTrailer::decode(&[0; 12]), None);
        assert_eq!(record_bytes(0), 64);
        assert_eq!(record_bytes(20), 64);
        assert_eq!(record_bytes(21), 96);
    }

    #[test]
    fn jp4_order_is_a_permutation() {
        let (w, h) = (32, 16);
        let bayer: Vec<u8> = (0..w * h).map(|i| (i * 7 % 251) as u8).collect();
        let (mut jp4, mut back) = (Vec::new(), Vec::new());
        jp4_shuffle(&bayer, w, h, &mut jp4);
        jp4_unshuffle(&jp4, w, h, &mut back);
        assert_eq!(back, bayer);
        // The top-left 8×8 block holds only Bayer phase (0, 0).
        for y in 0..8 {
            for x in 0..8 {
                assert_eq!(jp4_source(x, y), (2 * x, 2 * y));
            }
        }
        assert_eq!(bayer_color(0, 0, 0), 1);
        assert_eq!(bayer_color(1, 0, 0), 0);
        assert_eq!(bayer_color(0, 1, 0), 3);
        assert_eq!(bayer_color(1, 1, 0), 2);
    }

    #[test]
    fn quality_scaling() {
        assert_eq!(quant_table(50, false)[0], 16);
        assert!(quant_table(100, true).iter().all(|&v| v == 1));
        assert_eq!(quant_table(90, false)[0], 3);
        assert_eq!(quant_table(1, false)[63], 255);
    }
}
