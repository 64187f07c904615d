//! The colour ramp of the previews.

/// Blue → cyan → green → yellow → red over `t` in 0..1 (clamped), as 0..1 intensities.
pub fn ramp(t: f32) -> [f32; 3] {
    let s = 4.0 * t.clamp(0.0, 1.0);
    match s as u32 {
        0 => [0.0, s, 1.0],
        1 => [0.0, 1.0, 2.0 - s],
        2 => [s - 2.0, 1.0, 0.0],
        _ => [1.0, (4.0 - s).max(0.0), 0.0],
    }
}

/// [`ramp`] as 8-bit RGB.
pub fn ramp_rgb8(t: f32) -> [u8; 3] {
    ramp(t).map(|c| (c * 255.0) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_are_blue_and_red() {
        assert_eq!(ramp_rgb8(-1.0), [0, 0, 255]);
        assert_eq!(ramp_rgb8(0.5), [0, 255, 0]);
        assert_eq!(ramp_rgb8(2.0), [255, 0, 0]);
    }
}
