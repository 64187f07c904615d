//! Reads back what camd writes into a JPEG's Exif block (`circbuf::jpeg::exif_segment`): the
//! frame number (ImageUniqueID), the port and gains (ImageDescription) and the exposure
//! (ExposureTime). Every malformed input is an `Err` with what was wrong, never a panic.

/// What a frame's Exif block says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameExif {
    pub port: usize,
    pub frame: u32,
    pub exposure_us: Option<f64>,
    /// Red, green (red rows), green (blue rows), blue; 1.0 is unity.
    pub gains: Option<[f64; 4]>,
}

/// The Exif fields of the JPEG `file`.
pub fn read(file: &[u8]) -> Result<FrameExif, String> {
    let tiff = tiff_block(file)?;
    if tiff.get(..4) != Some(b"II*\0") {
        return Err("not a little-endian TIFF block".into());
    }
    let ifd0 = entries(tiff, u32_at(tiff, 4)? as usize)?;
    let description = ascii(tiff, find(&ifd0, 0x010e)?)?;
    let exif_at = find(&ifd0, 0x8769)?.value as usize;
    let exif = entries(tiff, exif_at)?;
    let unique = ascii(tiff, find(&exif, 0xa420)?)?;
    let frame =
        u32::from_str_radix(&unique, 16).map_err(|e| format!("ImageUniqueID {unique:?}: {e}"))?;
    let exposure_us = match find(&exif, 0x829a) {
        Ok(entry) => {
            let at = entry.value as usize;
            let (num, den) = (u32_at(tiff, at)?, u32_at(tiff, at + 4)?);
            (den != 0).then(|| num as f64 * 1e6 / den as f64)
        }
        Err(_) => None,
    };
    let (port, described_frame, gains) = parse_description(&description)?;
    if described_frame != frame {
        return Err(format!(
            "ImageDescription says frame {described_frame}, ImageUniqueID {frame}"
        ));
    }
    Ok(FrameExif {
        port,
        frame,
        exposure_us,
        gains,
    })
}

/// The TIFF block of the first APP1 "Exif" segment.
fn tiff_block(file: &[u8]) -> Result<&[u8], String> {
    if file.get(..2) != Some(&[0xFF, 0xD8]) {
        return Err("no SOI".into());
    }
    let mut at = 2;
    loop {
        let marker = file
            .get(at..at + 4)
            .ok_or("no Exif segment before the end")?;
        if marker[0] != 0xFF || marker[1] == 0xDA {
            return Err("no Exif segment before the scan".into());
        }
        let length = u16::from_be_bytes([marker[2], marker[3]]) as usize;
        let body = file
            .get(at + 4..at + 2 + length)
            .ok_or("a segment runs past the end")?;
        if marker[1] == 0xE1 && body.starts_with(b"Exif\0\0") {
            return Ok(&body[6..]);
        }
        at += 2 + length;
    }
}

struct Entry {
    tag: u16,
    count: u32,
    /// The value itself if it fits in 4 bytes, else its offset in the TIFF block.
    value: u32,
}

fn u16_at(tiff: &[u8], at: usize) -> Result<u16, String> {
    tiff.get(at..at + 2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .ok_or_else(|| format!("offset {at} past the TIFF block"))
}

fn u32_at(tiff: &[u8], at: usize) -> Result<u32, String> {
    tiff.get(at..at + 4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .ok_or_else(|| format!("offset {at} past the TIFF block"))
}

fn entries(tiff: &[u8], at: usize) -> Result<Vec<Entry>, String> {
    let count = u16_at(tiff, at)? as usize;
    (0..count)
        .map(|i| {
            let e = at + 2 + 12 * i;
            Ok(Entry {
                tag: u16_at(tiff, e)?,
                count: u32_at(tiff, e + 4)?,
                value: u32_at(tiff, e + 8)?,
            })
        })
        .collect()
}

fn find(entries: &[Entry], tag: u16) -> Result<&Entry, String> {
    entries
        .iter()
        .find(|e| e.tag == tag)
        .ok_or_else(|| format!("no tag {tag:#06x}"))
}

/// An ASCII value without its NUL.
fn ascii(tiff: &[u8], entry: &Entry) -> Result<String, String> {
    let count = entry.count as usize;
    let bytes = if count <= 4 {
        entry.value.to_le_bytes()[..count].to_vec()
    } else {
        let at = entry.value as usize;
        tiff.get(at..at + count)
            .ok_or("an ASCII value past the TIFF block")?
            .to_vec()
    };
    let text = bytes.split(|&b| b == 0).next().unwrap_or_default();
    String::from_utf8(text.to_vec()).map_err(|e| format!("tag {:#06x}: {e}", entry.tag))
}

/// "port P frame F[ gains r=R g=G gb=GB b=B]".
fn parse_description(text: &str) -> Result<(usize, u32, Option<[f64; 4]>), String> {
    let bad = || format!("ImageDescription {text:?}");
    let words: Vec<&str> = text.split_whitespace().collect();
    let (port, frame) = match words.as_slice() {
        ["port", port, "frame", frame, ..] => (
            port.parse().map_err(|_| bad())?,
            frame.parse().map_err(|_| bad())?,
        ),
        _ => return Err(bad()),
    };
    let gains = match words.get(4..) {
        Some(["gains", rest @ ..]) if rest.len() == 4 => {
            let mut gains = [0.0; 4];
            for (gain, (word, name)) in gains.iter_mut().zip(rest.iter().zip(["r", "g", "gb", "b"]))
            {
                let value = word
                    .strip_prefix(name)
                    .and_then(|w| w.strip_prefix('='))
                    .ok_or_else(bad)?;
                *gain = value.parse().map_err(|_| bad())?;
            }
            Some(gains)
        }
        Some([]) | None => None,
        Some(_) => return Err(bad()),
    };
    Ok((port, frame, gains))
}
