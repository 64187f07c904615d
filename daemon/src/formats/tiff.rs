//! Baseline little-endian TIFF of one 32-bit IEEE float sample per pixel, in one strip (what GIS
//! and image tools read as a float raster).

use super::FloatImage;

const SHORT: u16 = 3;
const LONG: u16 = 4;
/// Header (byte order, magic, first IFD offset) before the pixel data.
const HEADER_BYTES: usize = 8;

/// The image as a TIFF file: header, pixels (top row first), then the one IFD.
pub fn encode(image: &FloatImage) -> Vec<u8> {
    let (w, h) = (image.width() as u32, image.height() as u32);
    let data_len = 4 * image.values().len();
    let entries: [(u16, u16, u32); 10] = [
        (256, LONG, w),                   // ImageWidth
        (257, LONG, h),                   // ImageLength
        (258, SHORT, 32),                 // BitsPerSample
        (259, SHORT, 1),                  // Compression: none
        (262, SHORT, 1),                  // Photometric: black is zero
        (273, LONG, HEADER_BYTES as u32), // StripOffsets: right after the header
        (277, SHORT, 1),                  // SamplesPerPixel
        (278, LONG, h),                   // RowsPerStrip
        (279, LONG, data_len as u32),     // StripByteCounts
        (339, SHORT, 3),                  // SampleFormat: IEEE float
    ];
    let mut out = Vec::with_capacity(HEADER_BYTES + data_len + 2 + 12 * entries.len() + 4);
    out.extend_from_slice(b"II*\0");
    let ifd = (HEADER_BYTES + data_len) as u32;
    out.extend_from_slice(&ifd.to_le_bytes());
    for v in image.values() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, value) in entries {
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(&kind.to_le_bytes());
        // Count: one value each.
        out.extend_from_slice(&1u32.to_le_bytes());
        if kind == SHORT {
            // A SHORT sits in the first two bytes of the value field.
            out.extend_from_slice(&(value as u16).to_le_bytes());
            out.extend_from_slice(&[0, 0]);
        } else {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
    // No next IFD.
    out.extend_from_slice(&0u32.to_le_bytes());
    out
}
