//! CDR as ROS 2 puts a message on the wire: OMG XCDR1, little-endian, behind the 4-byte
//! encapsulation header `00 01 00 00`.
//!
//! Rules the writer keeps (the ROS 2 type definitions decide the order of the fields, the
//! message types in [`super::msgs`] write them in that order):
//! - a primitive is aligned to its own size (1, 4 or 8 bytes), counted from the first byte
//!   after the encapsulation header, with zero padding;
//! - a string is a `u32` length that counts its terminating NUL, its bytes, then the NUL;
//! - a sequence (`T[]`) is a `u32` element count, then the elements; a fixed array (`T[9]`)
//!   is the elements alone;
//! - nothing follows the last field (no padding at the end).

/// The encapsulation header: CDR, little-endian (`CDR_LE`), no options.
pub const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes one message into a caller's buffer, which it clears first; the buffer's capacity
/// is kept, so a publisher that reuses its buffer does not allocate per message.
pub struct CdrWriter<'a> {
    out: &'a mut Vec<u8>,
}

impl<'a> CdrWriter<'a> {
    /// Starts a message in `out` with the encapsulation header.
    pub fn new(out: &'a mut Vec<u8>) -> Self {
        out.clear();
        out.extend_from_slice(&ENCAPSULATION);
        CdrWriter { out }
    }

    fn align(&mut self, size: usize) {
        let at = self.out.len() - ENCAPSULATION.len();
        let pad = (size - at % size) % size;
        self.out.resize(self.out.len() + pad, 0);
    }

    /// A primitive of `N` bytes, aligned to `N`.
    fn primitive<const N: usize>(&mut self, le_bytes: [u8; N]) {
        self.align(N);
        self.out.extend_from_slice(&le_bytes);
    }

    pub fn u8(&mut self, value: u8) {
        self.out.push(value);
    }

    pub fn bool(&mut self, value: bool) {
        self.out.push(u8::from(value));
    }

    pub fn u32(&mut self, value: u32) {
        self.primitive(value.to_le_bytes());
    }

    pub fn i32(&mut self, value: i32) {
        self.primitive(value.to_le_bytes());
    }

    pub fn f32(&mut self, value: f32) {
        self.primitive(value.to_le_bytes());
    }

    pub fn f64(&mut self, value: f64) {
        self.primitive(value.to_le_bytes());
    }

    /// A sequence's element count. Counts above `u32::MAX` cannot be written in CDR; camd's
    /// largest sequence (a full-sensor image) is far below it.
    pub fn count(&mut self, count: usize) {
        self.u32(u32::try_from(count).unwrap_or(u32::MAX));
    }

    pub fn string(&mut self, value: &str) {
        self.count(value.len() + 1);
        self.out.extend_from_slice(value.as_bytes());
        self.out.push(0);
    }

    /// A `uint8[]` (image data, point data).
    pub fn bytes(&mut self, value: &[u8]) {
        self.count(value.len());
        self.out.extend_from_slice(value);
    }

    /// A `uint8[]` given in pieces (their concatenation).
    pub fn byte_pieces(&mut self, pieces: &[&[u8]]) {
        self.count(pieces.iter().map(|p| p.len()).sum());
        for piece in pieces {
            self.out.extend_from_slice(piece);
        }
    }

    /// A `float64[]`.
    pub fn f64_sequence(&mut self, values: &[f64]) {
        self.count(values.len());
        self.f64_array(values);
    }

    /// A fixed `float64[N]`.
    pub fn f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut out = Vec::new();
        let mut w = CdrWriter::new(&mut out);
        w.u8(7);
        w.u32(0x0102_0304);
        w.u8(9);
        w.f64(1.0);
        assert_eq!(
            out,
            [
                &ENCAPSULATION[..],
                &[7, 0, 0, 0],
                &[4, 3, 2, 1],
                &[9, 0, 0, 0, 0, 0, 0, 0],
                &1.0f64.to_le_bytes()
            ]
            .concat()
        );
    }

    #[test]
    fn strings_count_their_nul_and_sequences_their_elements() {
        let mut out = Vec::new();
        let mut w = CdrWriter::new(&mut out);
        w.string("ab");
        w.bytes(&[1, 2, 3]);
        w.string("");
        assert_eq!(
            out,
            [
                &ENCAPSULATION[..],
                &[3, 0, 0, 0, b'a', b'b', 0],
                &[0],
                &[3, 0, 0, 0, 1, 2, 3],
                &[0],
                &[1, 0, 0, 0, 0]
            ]
            .concat()
        );
    }

    #[test]
    fn a_reused_buffer_starts_over() {
        let mut out = vec![0xff; 64];
        CdrWriter::new(&mut out).u32(5);
        assert_eq!(out, [0, 1, 0, 0, 5, 0, 0, 0]);
    }
}
