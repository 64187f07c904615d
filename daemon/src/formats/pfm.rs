//! Portable float maps in Middlebury's conventions: `Pf` (one channel), scale −1 (little-endian),
//! rows from bottom to top; +∞ marks an unknown value.

use super::FloatImage;

/// Why bytes are not a one-channel PFM.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PfmError {
    #[error("expected a 'Pf' header")]
    NotPf,
    #[error("bad width")]
    BadWidth,
    #[error("bad height")]
    BadHeight,
    #[error("bad scale")]
    BadScale,
    #[error("no data")]
    NoData,
    #[error("truncated data")]
    Truncated,
}

/// A one-channel PFM, little-endian.
pub fn encode(image: &FloatImage) -> Vec<u8> {
    let (width, height) = (image.width(), image.height());
    let mut out = format!("Pf\n{width} {height}\n-1\n").into_bytes();
    out.reserve(4 * image.values().len());
    for row in image.rows().rev() {
        for v in row {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads a one-channel PFM (little- or big-endian): width, height and the values with the top
/// row first.
pub fn decode(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>), PfmError> {
    // Four whitespace-separated header tokens: Pf, width, height, scale.
    let mut tokens = Vec::new();
    let mut pos = 0;
    while tokens.len() < 4 && pos < bytes.len() {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).to_string());
    }
    // One whitespace byte ends the header.
    pos += 1;
    if tokens.len() < 4 || tokens[0] != "Pf" {
        return Err(PfmError::NotPf);
    }
    let w: usize = tokens[1].parse().map_err(|_| PfmError::BadWidth)?;
    let h: usize = tokens[2].parse().map_err(|_| PfmError::BadHeight)?;
    let scale: f32 = tokens[3].parse().map_err(|_| PfmError::BadScale)?;
    let data = bytes.get(pos..).ok_or(PfmError::NoData)?;
    let count = w.checked_mul(h).ok_or(PfmError::Truncated)?;
    if data.len() / 4 < count {
        return Err(PfmError::Truncated);
    }
    let value = |b: [u8; 4]| {
        if scale < 0.0 {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        }
    };
    let mut values = Vec::with_capacity(count);
    for y in 0..h {
        let row = &data[4 * (h - 1 - y) * w..4 * (h - y) * w];
        values.extend(row.chunks_exact(4).map(|b| value([b[0], b[1], b[2], b[3]])));
    }
    Ok((w, h, values))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_files_are_refused() {
        assert_eq!(decode(b"P6\n1 1\n255\n"), Err(PfmError::NotPf));
        assert_eq!(decode(b"Pf\nx 1\n-1\n"), Err(PfmError::BadWidth));
        assert_eq!(decode(b"Pf\n2 2\n-1\n\0\0\0\0"), Err(PfmError::Truncated));
        assert_eq!(decode(b"Pf\n65536 65536\n-1\n"), Err(PfmError::Truncated));
        assert_eq!(decode(b""), Err(PfmError::NotPf));
    }
}
