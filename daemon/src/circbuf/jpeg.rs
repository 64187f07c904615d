//! JPEG/JP4 headers and Exif for ring records: the ring holds entropy-coded data only, so a
//! reader prepends SOI, optional Exif (APP1), the quantisation tables for the frame's quality,
//! the frame header (size, components, sampling), the Huffman tables and the scan header, and
//! appends EOI. The tables are the ones the compressor encoded with (`hw::cmprs`), so the file
//! decodes to exactly the image it compressed. JP4 is a one-component (monochrome) JPEG whose
//! 16×16 macroblocks hold the four Bayer colours in separate 8×8 blocks.

use crate::hw::cmprs::{ColorMode, FrameHeader, HUFFMAN_TABLES, ZIGZAG, quant_table};

pub const SOI: [u8; 2] = [0xff, 0xd8];
pub const EOI: [u8; 2] = [0xff, 0xd9];

/// What a header depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct HeaderKey {
    pub color: ColorMode,
    pub quality: u8,
    pub width: u16,
    pub height: u16,
}

impl HeaderKey {
    /// The key of a ring record's format (colour JPEG if the record names none it knows).
    pub fn of(header: &FrameHeader) -> HeaderKey {
        HeaderKey {
            color: header.color_mode().unwrap_or(ColorMode::Jpeg),
            quality: header.quality,
            width: header.width,
            height: header.height,
        }
    }
}

fn segment(out: &mut Vec<u8>, marker: u8, body: &[u8]) {
    out.extend_from_slice(&[0xff, marker]);
    out.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(body);
}

/// The luminance then the chrominance quantisation table the compressor used at `quality`,
/// 64 bytes each in zig-zag order (the order of a DQT segment and of RFC 2435's in-band tables).
pub fn quant_tables_zigzag(quality: u8) -> [u8; 128] {
    let mut out = [0u8; 128];
    for (half, chroma) in out.chunks_mut(64).zip([false, true]) {
        let table = quant_table(quality, chroma);
        for (dst, &n) in half.iter_mut().zip(ZIGZAG.iter()) {
            *dst = table[n as usize];
        }
    }
    out
}

/// Everything between SOI (and Exif, if any) and the entropy-coded data: DQT, SOF0, DHT, SOS.
pub fn tables(key: HeaderKey) -> Vec<u8> {
    let colour = key.color == ColorMode::Jpeg;
    let mut out = Vec::with_capacity(700);
    // DQT: 8-bit tables, zig-zag order.
    let zigzag = quant_tables_zigzag(key.quality);
    let mut dqt = Vec::with_capacity(130);
    for (id, table) in zigzag
        .chunks(64)
        .enumerate()
        .take(if colour { 2 } else { 1 })
    {
        dqt.push(id as u8);
        dqt.extend_from_slice(table);
    }
    segment(&mut out, 0xdb, &dqt);
    // SOF0: baseline, 8-bit precision.
    let mut sof = vec![8];
    sof.extend_from_slice(&key.height.to_be_bytes());
    sof.extend_from_slice(&key.width.to_be_bytes());
    if colour {
        sof.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
    } else {
        sof.extend_from_slice(&[1, 1, 0x11, 0]);
    }
    segment(&mut out, 0xc0, &sof);
    // DHT: luminance DC/AC, and chrominance DC/AC for colour.
    let mut dht = Vec::with_capacity(420);
    for spec in HUFFMAN_TABLES.iter().take(if colour { 4 } else { 2 }) {
        dht.push(spec.class_id);
        dht.extend_from_slice(&spec.bits);
        dht.extend_from_slice(spec.values);
    }
    segment(&mut out, 0xc4, &dht);
    // SOS: all components in one interleaved scan, full spectral range.
    let sos: &[u8] = if colour {
        &[3, 1, 0x00, 2, 0x11, 3, 0x11, 0, 63, 0]
    } else {
        &[1, 1, 0x00, 0, 63, 0]
    };
    segment(&mut out, 0xda, sos);
    out
}

/// Values for the Exif block of one frame.
#[derive(Debug, Clone, Default)]
pub struct ExifFields {
    pub port: usize,
    pub frame: u32,
    /// Frame-sync timestamp, µs since the Unix epoch.
    pub timestamp_us: u64,
    pub exposure_us: Option<f64>,
    /// Gains r, g, gb, b.
    pub gains: Option<[f64; 4]>,
}

/// A little-endian TIFF/Exif builder: entries are written as (tag, type, count, value-or-
/// offset); values longer than 4 bytes go to a data area after the IFDs.
struct Ifd {
    entries: Vec<(u16, u16, u32, Vec<u8>)>,
}

const ASCII: u16 = 2;
const SHORT: u16 = 3;
const LONG: u16 = 4;
const RATIONAL: u16 = 5;

impl Ifd {
    fn new() -> Self {
        Ifd {
            entries: Vec::new(),
        }
    }
    fn ascii(&mut self, tag: u16, text: &str) {
        let mut bytes = text.as_bytes().to_vec();
        bytes.push(0);
        self.entries.push((tag, ASCII, bytes.len() as u32, bytes));
    }
    fn short(&mut self, tag: u16, v: u16) {
        self.entries.push((tag, SHORT, 1, v.to_le_bytes().to_vec()));
    }
    fn long(&mut self, tag: u16, v: u32) {
        self.entries.push((tag, LONG, 1, v.to_le_bytes().to_vec()));
    }
    fn rational(&mut self, tag: u16, num: u32, den: u32) {
        let mut bytes = num.to_le_bytes().to_vec();
        bytes.extend_from_slice(&den.to_le_bytes());
        self.entries.push((tag, RATIONAL, 1, bytes));
    }
    fn size(&self) -> usize {
        2 + 12 * self.entries.len() + 4
    }
    fn data_size(&self) -> usize {
        self.entries
            .iter()
            .map(|e| {
                if e.3.len() > 4 {
                    e.3.len().div_ceil(2) * 2
                } else {
                    0
                }
            })
            .sum()
    }
    /// Writes the IFD at TIFF offset `at` (= `tiff.len()`), its data right after it.
    fn write(&mut self, tiff: &mut Vec<u8>, next: u32) {
        self.entries.sort_by_key(|e| e.0);
        let mut data_at = tiff.len() + self.size();
        let mut data = Vec::new();
        tiff.extend_from_slice(&(self.entries.len() as u16).to_le_bytes());
        for (tag, kind, count, value) in &self.entries {
            tiff.extend_from_slice(&tag.to_le_bytes());
            tiff.extend_from_slice(&kind.to_le_bytes());
            tiff.extend_from_slice(&count.to_le_bytes());
            if value.len() <= 4 {
                let mut inline = [0u8; 4];
                inline[..value.len()].copy_from_slice(value);
                tiff.extend_from_slice(&inline);
            } else {
                tiff.extend_from_slice(&(data_at as u32).to_le_bytes());
                data.extend_from_slice(value);
                if value.len() % 2 == 1 {
                    data.push(0);
                }
                data_at += value.len().div_ceil(2) * 2;
            }
        }
        tiff.extend_from_slice(&next.to_le_bytes());
        tiff.extend_from_slice(&data);
    }
}

/// Year, month, day, hour, minute, second (UTC) of a Unix time in seconds.
pub fn utc_fields(secs: u64) -> [i64; 6] {
    let days = (secs / 86_400) as i64;
    let rem = (secs % 86_400) as i64;
    // Civil-from-days (proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    [y, m, d, rem / 3600, rem / 60 % 60, rem % 60]
}

/// `YYYY:MM:DD HH:MM:SS` (UTC) of a Unix time in seconds.
fn exif_datetime(secs: u64) -> String {
    let [y, m, d, hh, mm, ss] = utc_fields(secs);
    format!("{y:04}:{m:02}:{d:02} {hh:02}:{mm:02}:{ss:02}")
}

/// The APP1 Exif segment (marker included) for a frame.
pub fn exif_segment(fields: &ExifFields) -> Vec<u8> {
    let secs = fields.timestamp_us / 1_000_000;
    let datetime = exif_datetime(secs);
    let mut ifd0 = Ifd::new();
    ifd0.ascii(0x010f, "camd");
    ifd0.ascii(0x0110, &format!("camd sensor port {}", fields.port));
    let mut description = format!("port {} frame {}", fields.port, fields.frame);
    if let Some(g) = fields.gains {
        description.push_str(&format!(
            " gains r={:.3} g={:.3} gb={:.3} b={:.3}",
            g[0], g[1], g[2], g[3]
        ));
    }
    ifd0.ascii(0x010e, &description);
    ifd0.ascii(0x0132, &datetime);
    let mut exif = Ifd::new();
    exif.ascii(0x9003, &datetime);
    exif.ascii(0x9291, &format!("{:06}", fields.timestamp_us % 1_000_000));
    exif.ascii(0xa420, &format!("{:032x}", fields.frame));
    if let Some(us) = fields.exposure_us {
        exif.rational(
            0x829a,
            us.round().clamp(0.0, u32::MAX as f64) as u32,
            1_000_000,
        );
    }
    if let Some(g) = fields.gains {
        // ISO 100 at unity green gain.
        exif.short(0x8827, (g[1] * 100.0).round().clamp(1.0, 65535.0) as u16);
    }
    // Exif IFD pointer: placeholder value, fixed after layout.
    ifd0.long(0x8769, 0);
    let ifd0_at = 8usize;
    let exif_at = ifd0_at + ifd0.size() + ifd0.data_size();
    if let Some(entry) = ifd0.entries.iter_mut().find(|e| e.0 == 0x8769) {
        entry.3 = (exif_at as u32).to_le_bytes().to_vec();
    }
    let mut tiff = b"II*\0".to_vec();
    tiff.extend_from_slice(&(ifd0_at as u32).to_le_bytes());
    ifd0.write(&mut tiff, 0);
    debug_assert_eq!(tiff.len(), exif_at);
    exif.write(&mut tiff, 0);
    let mut body = b"Exif\0\0".to_vec();
    body.extend_from_slice(&tiff);
    let mut out = Vec::with_capacity(body.len() + 4);
    segment(&mut out, 0xe1, &body);
    out
}

/// A whole file in one buffer (tests and buffered replies).
pub fn assemble(key: HeaderKey, exif: Option<&ExifFields>, data: &[u8]) -> Vec<u8> {
    let tables = tables(key);
    let exif = exif.map(exif_segment).unwrap_or_default();
    let mut out = Vec::with_capacity(4 + exif.len() + tables.len() + data.len());
    out.extend_from_slice(&SOI);
    out.extend_from_slice(&exif);
    out.extend_from_slice(&tables);
    out.extend_from_slice(data);
    out.extend_from_slice(&EOI);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::compressor::encode;

    /// Marker segments of a JFIF stream up to SOS (marker, body).
    fn segments(jpeg: &[u8]) -> Vec<(u8, Vec<u8>)> {
        let mut out = Vec::new();
        let mut i = 2;
        while i + 4 <= jpeg.len() {
            let marker = jpeg[i + 1];
            let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
            out.push((marker, jpeg[i + 4..i + 2 + len].to_vec()));
            if marker == 0xda {
                break;
            }
            i += 2 + len;
        }
        out
    }

    #[test]
    fn generated_header_decodes_encoder_data() {
        for (color, w, h) in [
            (ColorMode::Jpeg, 72usize, 40usize),
            (ColorMode::Jp4, 32, 32),
        ] {
            let n = w * h * color.components();
            // Smooth content: what 4:2:0 chroma and quality 90 keep well.
            let c = color.components();
            let image: Vec<u8> = (0..n)
                .map(|i| {
                    let (p, k) = (i / c, i % c);
                    let (x, y) = (p % w, p / w);
                    (20 + x * 2 + y + k * 30).min(250) as u8
                })
                .collect();
            let data = encode(&image, w, h, color, 90).unwrap();
            let key = HeaderKey {
                color,
                quality: 90,
                width: w as u16,
                height: h as u16,
            };
            let fields = ExifFields {
                port: 1,
                frame: 42,
                timestamp_us: 1_767_225_600_123_456,
                exposure_us: Some(5000.0),
                gains: Some([1.0, 1.0, 1.0, 1.5]),
            };
            let file = assemble(key, Some(&fields), &data);
            let mut decoder = jpeg_decoder::Decoder::new(&file[..]);
            let pixels = decoder.decode().unwrap();
            let info = decoder.info().unwrap();
            assert_eq!((info.width as usize, info.height as usize), (w, h));
            assert_eq!(pixels.len(), n);
            let mse = pixels
                .iter()
                .zip(&image)
                .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
                .sum::<f64>()
                / n as f64;
            assert!(mse < 4.0, "{color:?} mse {mse}");
        }
    }

    #[test]
    fn tables_equal_the_encoders_own() {
        use jpeg_encoder::{ColorType, Encoder, QuantizationTableType, SamplingFactor};
        let image = vec![100u8; 48 * 32 * 3];
        let mut full = Vec::new();
        let mut encoder = Encoder::new(&mut full, 85);
        let t = |c| QuantizationTableType::Custom(Box::new(quant_table(85, c).map(u16::from)));
        encoder.set_quantization_tables(t(false), t(true));
        encoder.set_sampling_factor(SamplingFactor::F_2_2);
        encoder.encode(&image, 48, 32, ColorType::Rgb).unwrap();
        let theirs: Vec<_> = segments(&full)
            .into_iter()
            .filter(|(m, _)| matches!(m, 0xdb | 0xc4))
            .collect();
        let mut mine_file = SOI.to_vec();
        mine_file.extend(tables(HeaderKey {
            color: ColorMode::Jpeg,
            quality: 85,
            width: 48,
            height: 32,
        }));
        let mine: Vec<_> = segments(&mine_file)
            .into_iter()
            .filter(|(m, _)| matches!(m, 0xdb | 0xc4))
            .collect();
        // The encoder may split tables over several segments: compare concatenations.
        let join = |v: &[(u8, Vec<u8>)], m: u8| -> Vec<u8> {
            v.iter()
                .filter(|s| s.0 == m)
                .flat_map(|s| s.1.clone())
                .collect()
        };
        assert_eq!(join(&mine, 0xdb), join(&theirs, 0xdb));
        assert_eq!(join(&mine, 0xc4), join(&theirs, 0xc4));
        assert!(exif_datetime(1_767_225_600).starts_with("2026:01:01 00:00:00"));
    }
}
