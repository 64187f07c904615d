//! The simulated scene's illumination: a level (× the scene's radiance), a colour temperature
//! and mains flicker, changed at exact frames. The sensor model exposes every frame under the
//! light in effect from that frame on; flicker is integrated over each row's own exposure
//! interval (rolling shutter), so an exposure of whole flicker periods sees none of it.

use serde::{Deserialize, Serialize};

use crate::frameno::FrameNo;

/// The colour temperature at which the light adds no cast (the scene's colours as rendered).
pub const NEUTRAL_KELVIN: f64 = 6500.0;

/// Representative wavelengths (µm) of the sensor's red, green and blue filters.
const WAVELENGTHS_UM: [f64; 3] = [0.610, 0.540, 0.465];
/// Planck's second radiation constant, µm·K.
const C2_UM_K: f64 = 14_388.0;

/// One illumination state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// Multiplies the scene's radiance (1 = as rendered).
    pub level: f64,
    /// Black-body colour temperature (K); 6500 K leaves the colours as rendered.
    pub kelvin: f64,
    /// Intensity modulation frequency (Hz): 100 for lamps on 50 Hz mains, 120 on 60 Hz; 0 none.
    pub flicker_hz: f64,
    /// Modulation depth, 0..1: the light is `level · (1 − depth · cos 2πft)`.
    pub flicker_depth: f64,
}

impl Default for Light {
    fn default() -> Self {
        Light {
            level: 1.0,
            kelvin: NEUTRAL_KELVIN,
            flicker_hz: 0.0,
            flicker_depth: 0.0,
        }
    }
}

/// A light the model cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LightError {
    #[error("level must be within 0..=1000, got {0}")]
    Level(f64),
    #[error("kelvin must be within 1000..=25000, got {0}")]
    Kelvin(f64),
    #[error("flicker_hz must be within 0..=1000, got {0}")]
    FlickerHz(f64),
    #[error("flicker_depth must be within 0..=1, got {0}")]
    FlickerDepth(f64),
}

impl Light {
    pub fn check(&self) -> Result<(), LightError> {
        let within = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        if !within(self.level, 0.0, 1000.0) {
            return Err(LightError::Level(self.level));
        }
        if !within(self.kelvin, 1000.0, 25_000.0) {
            return Err(LightError::Kelvin(self.kelvin));
        }
        if !within(self.flicker_hz, 0.0, 1000.0) {
            return Err(LightError::FlickerHz(self.flicker_hz));
        }
        if !within(self.flicker_depth, 0.0, 1.0) {
            return Err(LightError::FlickerDepth(self.flicker_depth));
        }
        Ok(())
    }

    /// Per-channel (r, g, b) multipliers: the level times the black body's spectral radiance
    /// at the filter wavelengths, relative to [`NEUTRAL_KELVIN`] and to green.
    pub fn channel_gains(&self) -> [f32; 3] {
        let planck = |um: f64, kelvin: f64| um.powi(-5) / ((C2_UM_K / (um * kelvin)).exp() - 1.0);
        let relative = |c: usize| {
            let at = |k| planck(WAVELENGTHS_UM[c], k) / planck(WAVELENGTHS_UM[1], k);
            at(self.kelvin) / at(NEUTRAL_KELVIN)
        };
        [0, 1, 2].map(|c| (self.level * relative(c)) as f32)
    }

    /// The mean of the flicker factor `1 − depth · cos 2πft` over `[start, start + length]`
    /// (ns of simulated time): what a row exposed over that interval collects.
    pub fn flicker_mean(&self, start_ns: u64, length_ns: u64) -> f32 {
        if self.flicker_hz <= 0.0 || self.flicker_depth <= 0.0 {
            return 1.0;
        }
        let omega = std::f64::consts::TAU * self.flicker_hz;
        let t0 = start_ns as f64 * 1e-9;
        if length_ns == 0 {
            return (1.0 - self.flicker_depth * (omega * t0).cos()) as f32;
        }
        let t = length_ns as f64 * 1e-9;
        let integral_cos = ((omega * (t0 + t)).sin() - (omega * t0).sin()) / (omega * t);
        (1.0 - self.flicker_depth * integral_cos) as f32
    }
}

/// The light over time: the initial light and changes, each from an exact frame on.
#[derive(Debug, Clone, Default)]
pub struct LightSchedule {
    initial: Light,
    /// `(first frame, light)`, in the order they were set; the latest change at or before a
    /// frame wins. Bounded: a new change drops those it makes irrelevant.
    changes: Vec<(FrameNo, Light)>,
}

/// Changes kept at most (older ones are folded into the initial light).
const MAX_CHANGES: usize = 64;

impl LightSchedule {
    /// Light from `from` on (every frame whose number is not before it, wrap-aware); `None`:
    /// from now on, for all frames, replacing everything scheduled.
    pub fn set(&mut self, from: Option<FrameNo>, light: Light) {
        match from {
            None => {
                self.initial = light;
                self.changes.clear();
            }
            Some(frame) => {
                // A change from `frame` on overrides later-starting ones.
                self.changes.retain(|(f, _)| f.is_before(frame));
                self.changes.push((frame, light));
                if self.changes.len() > MAX_CHANGES {
                    let (_, oldest) = self.changes.remove(0);
                    self.initial = oldest;
                }
            }
        }
    }

    /// The light frame `frame` is exposed under.
    pub fn at(&self, frame: FrameNo) -> Light {
        self.changes
            .iter()
            .rev()
            .find(|(from, _)| !frame.is_before(*from))
            .map_or(self.initial, |(_, light)| *light)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neutral_light_has_no_cast_and_warm_light_is_red() {
        let neutral = Light::default().channel_gains();
        for g in neutral {
            assert!((g - 1.0).abs() < 1e-6);
        }
        let warm = Light {
            kelvin: 3000.0,
            ..Light::default()
        }
        .channel_gains();
        assert!((warm[1] - 1.0).abs() < 1e-6);
        assert!(warm[0] > 1.5 && warm[2] < 0.6, "{warm:?}");
    }

    #[test]
    fn whole_flicker_periods_integrate_to_the_mean() {
        let light = Light {
            flicker_hz: 100.0,
            flicker_depth: 0.8,
            ..Light::default()
        };
        for start in [0, 1_234_567, 3_333_333] {
            assert!((light.flicker_mean(start, 10_000_000) - 1.0).abs() < 1e-5);
            assert!((light.flicker_mean(start, 30_000_000) - 1.0).abs() < 1e-5);
        }
        // The darker half period (around t = 0, 10 ms, …) collects less than the mean.
        assert!(light.flicker_mean(7_500_000, 5_000_000) < 0.99);
    }

    #[test]
    fn changes_apply_from_their_frame_on() {
        let mut schedule = LightSchedule::default();
        let bright = Light {
            level: 4.0,
            ..Light::default()
        };
        schedule.set(Some(FrameNo(10)), bright);
        assert_eq!(schedule.at(FrameNo(9)).level, 1.0);
        assert_eq!(schedule.at(FrameNo(10)).level, 4.0);
        assert_eq!(schedule.at(FrameNo(1000)).level, 4.0);
        schedule.set(Some(FrameNo(5)), Light::default());
        assert_eq!(
            schedule.at(FrameNo(10)).level,
            1.0,
            "a change overrides later ones"
        );
        assert!(
            Light {
                level: f64::NAN,
                ..Light::default()
            }
            .check()
            .is_err()
        );
    }
}
