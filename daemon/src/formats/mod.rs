//! File formats camd writes (and the PFM it reads back), with no transport and no camera in
//! them: the bottom layer, importing nothing of camd. Callers turn their data into the plain
//! values these take (rows of floats, RGB(A) bytes, coloured points) and decide what to do with
//! the bytes (an HTTP reply, a file).
//!
//! - [`pfm`]: one-channel float images in Middlebury's conventions, and their reader;
//! - [`tiff`]: one-channel 32-bit float baseline TIFF;
//! - [`png`]: 8-bit RGB/RGBA PNG (through the `png` crate);
//! - [`ply`]: ASCII PLY point clouds with colour and per-point measurements;
//! - [`layers`]: camd's own container of named float layers (`CAMDDSI1`, docs/dsi.md);
//! - [`colour`]: the blue → red ramp of the previews;
//! - [`font`]: a 3×5 bitmap font for legends drawn into RGBA images.

pub mod colour;
pub mod font;
pub mod layers;
pub mod pfm;
pub mod ply;
pub mod png;
pub mod tiff;

/// A one-channel float image, row-major with the top row first, whose size is checked once so
/// the encoders need not.
#[derive(Debug, Clone, Copy)]
pub struct FloatImage<'a> {
    width: usize,
    height: usize,
    values: &'a [f32],
}

/// The values do not fill the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{width}×{height} image needs {} values, got {got}", width * height)]
pub struct SizeMismatch {
    pub width: usize,
    pub height: usize,
    pub got: usize,
}

impl<'a> FloatImage<'a> {
    pub fn new(width: usize, height: usize, values: &'a [f32]) -> Result<Self, SizeMismatch> {
        if width.checked_mul(height) == Some(values.len()) {
            Ok(FloatImage {
                width,
                height,
                values,
            })
        } else {
            Err(SizeMismatch {
                width,
                height,
                got: values.len(),
            })
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// All values, top row first.
    pub fn values(&self) -> &'a [f32] {
        self.values
    }

    /// Rows, top to bottom (none for an empty image).
    pub fn rows(&self) -> impl DoubleEndedIterator<Item = &'a [f32]> + use<'a> {
        self.values.chunks_exact(self.width.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_and_tiff_layouts() {
        let v = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let image = FloatImage::new(3, 2, &v).expect("size");
        let p = pfm::encode(&image);
        assert!(p.starts_with(b"Pf\n3 2\n-1\n"));
        // Bottom row first.
        let body = &p[p.len() - 24..];
        assert_eq!(f32::from_le_bytes(body[0..4].try_into().unwrap()), 4.0);
        assert_eq!(pfm::decode(&p), Ok((3, 2, v.to_vec())));
        let t = tiff::encode(&image);
        assert_eq!(&t[..4], b"II*\0");
        let ifd = u32::from_le_bytes(t[4..8].try_into().unwrap()) as usize;
        assert_eq!(ifd, 8 + 24);
        assert_eq!(f32::from_le_bytes(t[8..12].try_into().unwrap()), 1.0);
        let entries = u16::from_le_bytes([t[ifd], t[ifd + 1]]) as usize;
        assert_eq!(t.len(), ifd + 2 + 12 * entries + 4);
    }

    #[test]
    fn images_check_their_size() {
        assert!(FloatImage::new(3, 2, &[0.0; 5]).is_err());
        assert!(FloatImage::new(usize::MAX, 2, &[]).is_err());
        let empty = FloatImage::new(0, 4, &[]).expect("empty");
        assert_eq!(empty.rows().count(), 0);
    }
}
