//! camd's container of float layers (`CAMDDSI1`, docs/dsi.md): the magic, the header length
//! (u32 LE), a header the caller wrote (JSON naming the layers and their grid), zero padding to
//! a multiple of 4, then each layer's f32 LE values in turn.

pub const MAGIC: &[u8; 8] = b"CAMDDSI1";

/// The container of `layers` behind `header`.
pub fn encode(header: &[u8], layers: &[Vec<f32>]) -> Vec<u8> {
    let values: usize = layers.iter().map(Vec::len).sum();
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + header.len() + 3 + 4 * values);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    // Layers start 4-aligned, so a reader can view them as f32 in place.
    out.resize(out.len().next_multiple_of(4), 0);
    for v in layers.iter().flatten() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_start_aligned_after_the_header() {
        let out = encode(b"{}x", &[vec![1.0], vec![2.0, 3.0]]);
        assert_eq!(&out[..8], MAGIC);
        assert_eq!(u32::from_le_bytes(out[8..12].try_into().unwrap()), 3);
        assert_eq!(&out[12..16], b"{}x\0");
        assert_eq!(f32::from_le_bytes(out[16..20].try_into().unwrap()), 1.0);
        assert_eq!(out.len(), 16 + 12);
        assert_eq!(encode(b"", &[]).len(), 12);
    }
}
