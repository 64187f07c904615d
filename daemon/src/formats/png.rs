//! 8-bit RGB and RGBA PNG, and 16-bit greyscale (raw Bayer mosaics), through the `png` crate,
//! into any writer or a buffer.

use std::io::Write;

/// How the pixel bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pixels {
    /// Three bytes per pixel.
    Rgb8,
    /// Four bytes per pixel, alpha last.
    Rgba8,
}

/// The encoder refused the image (the bytes do not match the size) or the writer failed.
#[derive(Debug, thiserror::Error)]
#[error("PNG: {0}")]
pub struct PngError(#[from] ::png::EncodingError);

/// Writes a whole PNG of `width × height` pixels, rows top to bottom.
pub fn write<W: Write>(
    out: W,
    width: u32,
    height: u32,
    pixels: Pixels,
    data: &[u8],
) -> Result<(), PngError> {
    let mut encoder = ::png::Encoder::new(out, width, height);
    encoder.set_color(match pixels {
        Pixels::Rgb8 => ::png::ColorType::Rgb,
        Pixels::Rgba8 => ::png::ColorType::Rgba,
    });
    encoder.set_depth(::png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(data)?;
    Ok(writer.finish()?)
}

/// [`write`] into a buffer.
pub fn encode(width: u32, height: u32, pixels: Pixels, data: &[u8]) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::new();
    write(&mut out, width, height, pixels, data)?;
    Ok(out)
}

/// A 16-bit greyscale PNG of `width × height` samples, rows top to bottom.
pub fn encode_gray16(width: u32, height: u32, samples: &[u16]) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::new();
    let mut encoder = ::png::Encoder::new(&mut out, width, height);
    encoder.set_color(::png::ColorType::Grayscale);
    encoder.set_depth(::png::BitDepth::Sixteen);
    let mut writer = encoder.write_header()?;
    // PNG samples are big-endian.
    let bytes: Vec<u8> = samples.iter().flat_map(|v| v.to_be_bytes()).collect();
    writer.write_image_data(&bytes)?;
    writer.finish()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_short_data() {
        let rgba: Vec<u8> = (0..2 * 3 * 4).map(|i| i as u8 * 9).collect();
        let file = encode(2, 3, Pixels::Rgba8, &rgba).expect("encode");
        let mut reader = ::png::Decoder::new(std::io::Cursor::new(file))
            .read_info()
            .expect("header");
        let mut back = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut back).expect("frame");
        assert_eq!((info.width, info.height), (2, 3));
        assert_eq!(info.color_type, ::png::ColorType::Rgba);
        assert_eq!(back, rgba);
        assert!(encode(2, 3, Pixels::Rgb8, &rgba[..5]).is_err());
    }
}
