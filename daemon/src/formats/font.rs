//! A 3×5 bitmap font (digits, '.', '-', 'p', 'x': enough for "1.5px") drawn into RGBA8 images.

/// Glyph columns plus one column of space.
const ADVANCE: usize = 4;

/// Rows of a glyph, top first; bit 2 is the left column. Other characters are blank.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'p' => [0, 7, 5, 7, 4],
        'x' => [0, 5, 2, 5, 0],
        _ => [0; 5],
    }
}

/// Width in pixels of `text` drawn at `scale`.
pub fn text_width(text: &str, scale: usize) -> usize {
    text.chars().count() * ADVANCE * scale
}

/// Draws `text` in opaque white with its top-left corner at (x0, y0), each font pixel a
/// `scale`×`scale` square, into an RGBA8 image `width` pixels wide; what falls outside is
/// clipped.
pub fn draw_text(rgba: &mut [u8], width: usize, x0: usize, y0: usize, text: &str, scale: usize) {
    for (i, c) in text.chars().enumerate() {
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..3 {
                if (bits >> (2 - col)) & 1 == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let x = x0 + (i * ADVANCE + col) * scale + dx;
                        let y = y0 + row * scale + dy;
                        let o = 4 * (y * width + x);
                        if x < width && o + 3 < rgba.len() {
                            rgba[o..o + 4].copy_from_slice(&[255, 255, 255, 255]);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_inside_and_clips_outside() {
        let (w, h) = (6, 5);
        let mut img = vec![0u8; w * h * 4];
        draw_text(&mut img, w, 0, 0, "1-", 1);
        // '1' top row is column 1 only.
        assert_eq!(&img[0..4], &[0, 0, 0, 0]);
        assert_eq!(&img[4..8], &[255; 4]);
        // '-' starts at x = 4; its third column (x = 6) is clipped.
        let row2 = 4 * (2 * w);
        assert_eq!(&img[row2 + 16..row2 + 24], &[255; 8]);
        assert_eq!(text_width("1.5px", 2), 40);
    }
}
