//! One port's auto-exposure and white-balance step: from a frame's histograms and the
//! settings that frame was really taken with, the exposure and the four gains to aim at the
//! earliest frame the sensor's latencies allow.
//!
//! Each step is computed from the measured frame's own exposure and gains (the past ring),
//! never from the last values written: a frame taken before an earlier correction landed asks
//! for the same absolute settings again, which the step recognises as already scheduled — so
//! the loop does not act twice on one error, whatever the pipeline delay.

use crate::circbuf::histogram::Histogram;
use crate::frameno::FrameNo;
use crate::framepars::params::{
    Function, GAIN_ONE, LOOP_PARAMS, ParamId, ParamTable, joined, p, trigger_mode,
};
use crate::framepars::past::PastFrame;
use crate::framepars::{ParamWrite, TargetFrame};
use crate::hw::cmprs::level_to_linear;

use super::meter::{self, B, G, GB, R};

/// Relative changes of exposure × gain below this are not corrected (noise, rounding).
pub const AE_DEADBAND: f64 = 0.015;
/// Relative changes of a colour ratio below this are not corrected.
pub const WB_DEADBAND: f64 = 0.008;
/// At most this factor per step when the metered level is clipped or black (the true level is
/// unknown beyond it).
const MAX_STEP: f64 = 16.0;
/// Fraction of the frame period the exposure may fill when AE_MAX_EXPOS is 0.
const PERIOD_SHARE: f64 = 0.95;
/// The gains' range (GAINR… accept 1/8 .. 15).
const GAIN_MIN: f64 = 0.125;
const GAIN_MAX: f64 = 15.0;

/// The parameters a step reads for the measured frame: what it was taken with, then the
/// loops' own ([`LOOP_PARAMS`] order).
pub const SETTINGS: [ParamId; 17] = joined(
    &[
        p::ACTUAL_EXPOS,
        p::EXPOS,
        p::GAINR,
        p::GAING,
        p::GAINB,
        p::GAINGB,
        p::PERIOD,
        p::TRIG,
    ],
    &LOOP_PARAMS,
);

/// What a frame was taken with, and the loops' parameters for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSettings {
    /// Exposure as programmed (µs, whole rows).
    pub exposure_us: f64,
    /// Gains in [`GAIN_ORDER`] order, as factors.
    pub gains: [f64; 4],
    pub period_us: u32,
    pub trig: u32,
    pub ae_on: bool,
    pub ae_target: f64,
    pub ae_percentile: u32,
    pub ae_max_exposure_us: u32,
    pub ae_max_gain: f64,
    pub ae_flicker_hz: u32,
    pub ae_speed: f64,
    pub wb_on: bool,
    pub wb_speed: f64,
}

/// The order of [`FrameSettings::gains`] and [`Correction::gains`]: the histogram colours.
pub const GAIN_ORDER: [ParamId; 4] = [p::GAINR, p::GAING, p::GAINGB, p::GAINB];

impl FrameSettings {
    /// From values in [`SETTINGS`] order.
    pub fn from_values(v: &[u32; SETTINGS.len()]) -> Self {
        let gain = |x: u32| x as f64 / GAIN_ONE as f64;
        FrameSettings {
            // ACTUAL_EXPOS is 0 until the exposure function ran once.
            exposure_us: if v[0] > 0 { v[0] } else { v[1] } as f64,
            gains: [gain(v[2]), gain(v[3]), gain(v[5]), gain(v[4])],
            period_us: v[6],
            trig: v[7],
            ae_on: v[8] != 0,
            ae_target: v[9] as f64,
            ae_percentile: v[10],
            ae_max_exposure_us: v[11],
            ae_max_gain: gain(v[12]),
            ae_flicker_hz: v[13],
            ae_speed: v[14] as f64 / 100.0,
            wb_on: v[15] != 0,
            wb_speed: v[16] as f64 / 100.0,
        }
    }

    /// From a past-ring entry (all of [`SETTINGS`] are kept there).
    pub fn from_past(frame: &PastFrame) -> Option<Self> {
        let mut values = [0u32; SETTINGS.len()];
        for (value, id) in values.iter_mut().zip(SETTINGS) {
            *value = frame.get(id)?;
        }
        Some(Self::from_values(&values))
    }

    fn product(&self) -> f64 {
        self.exposure_us * self.gains[G]
    }
}

/// What the step measured in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub frame: FrameNo,
    /// Metered green level (histogram levels) and the target it was compared with.
    pub level: f64,
    pub target: f64,
    /// Linear signal relative to the target's, minus 1 (0: on target).
    pub error: f64,
    /// The metered level was clipped (or black): the correction is a bound, not a measurement.
    pub clipped: bool,
}

/// Settings the loop writes into one frame, in one transaction.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    pub frame: FrameNo,
    /// New exposure (µs) when auto-exposure is on for the measured frame.
    pub exposure_us: Option<u32>,
    /// The four gains (16.16) in [`GAIN_ORDER`] order.
    pub gains: [u32; 4],
}

impl Correction {
    /// The transaction's writes, marked as the loop's.
    pub fn writes(&self) -> Vec<ParamWrite> {
        let mut writes = Vec::with_capacity(5);
        if let Some(exposure) = self.exposure_us {
            writes.push(ParamWrite::by_loop(p::EXPOS, exposure));
        }
        for (id, gain) in GAIN_ORDER.iter().zip(self.gains) {
            writes.push(ParamWrite::by_loop(*id, gain));
        }
        writes
    }

    pub fn target(&self) -> TargetFrame {
        TargetFrame::Absolute(self.frame)
    }
}

/// One port's loop state: the correction in flight.
#[derive(Debug, Default)]
pub struct Controller {
    scheduled: Option<Correction>,
}

/// The result of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub observation: Option<Observation>,
    pub correction: Option<Correction>,
}

impl Controller {
    /// One step for frame `frame` (its histograms and settings), while the port's current
    /// frame is `this`. The correction, if any, is aimed at the earliest frame after `this`
    /// that the latencies of its writes allow (framepars' latency table, the measured frame's
    /// trigger mode).
    pub fn step(
        &mut self,
        frame: FrameNo,
        hist: &Histogram,
        settings: &FrameSettings,
        this: FrameNo,
    ) -> Step {
        if let Some(s) = &self.scheduled {
            // Landed (or superseded) once a frame at or after it is measured.
            if !frame.is_before(s.frame) {
                self.scheduled = None;
            }
        }
        if !settings.ae_on && !settings.wb_on {
            return Step {
                observation: None,
                correction: None,
            };
        }
        let ratios = if settings.wb_on {
            white_balance(hist, settings)
        } else {
            settings.gains.map(|g| g / settings.gains[G])
        };
        // No colour below unity gain: the sensor's gain steps are coarse there, and gain
        // below 1 only throws away the top of the pixels' range. Exposure makes up for it.
        let min_level = 1.0 / ratios.iter().copied().fold(1.0, f64::min);
        let mut observation = None;
        let mut exposure_us = settings.exposure_us;
        let mut level_gain = settings.gains[G];
        if settings.ae_on {
            if let Some((obs, exposure, gain)) = auto_exposure(frame, hist, settings, min_level) {
                observation = Some(obs);
                exposure_us = exposure;
                level_gain = gain;
            }
        }
        let gains = ratios.map(|r| to_code(r * level_gain));
        let exposure = settings.ae_on.then(|| exposure_us.round().max(1.0) as u32);
        // Compared with what the frames from the correction on will have: the one in flight,
        // if the measured frame precedes it, else the measured frame's own.
        let (ref_exposure, ref_gains) = match &self.scheduled {
            Some(s) => (
                s.exposure_us.map_or(settings.exposure_us, |e| e as f64),
                s.gains.map(|g| g as f64 / GAIN_ONE as f64),
            ),
            None => (settings.exposure_us, settings.gains),
        };
        let new_gains = gains.map(|g| g as f64 / GAIN_ONE as f64);
        let ae_change = settings.ae_on
            && ((exposure_us * new_gains[G]) / (ref_exposure * ref_gains[G]) - 1.0).abs()
                >= AE_DEADBAND;
        let wb_change = settings.wb_on
            && [R, GB, B].iter().any(|&c| {
                ((new_gains[c] / new_gains[G]) / (ref_gains[c] / ref_gains[G]) - 1.0).abs()
                    >= WB_DEADBAND
            });
        if !ae_change && !wb_change {
            return Step {
                observation,
                correction: None,
            };
        }
        let functions = if exposure.is_some() {
            Function::Exposure.bit() | Function::Gains.bit()
        } else {
            Function::Gains.bit()
        };
        let latency = ParamTable::max_latency(functions, trigger_mode(settings.trig));
        let correction = Correction {
            frame: this + 1 + latency,
            exposure_us: exposure,
            gains,
        };
        Step {
            observation,
            correction: Some(correction),
        }
    }

    /// The correction landed on `correction.frame` (perhaps later than first aimed).
    pub fn landed(&mut self, correction: Correction) {
        self.scheduled = Some(correction);
    }
}

fn to_code(gain: f64) -> u32 {
    (gain.clamp(GAIN_MIN, GAIN_MAX) * GAIN_ONE as f64).round() as u32
}

/// The exposure and green gain (at least `min_gain`) that bring the metered level to the
/// target.
fn auto_exposure(
    frame: FrameNo,
    hist: &Histogram,
    s: &FrameSettings,
    min_gain: f64,
) -> Option<(Observation, f64, f64)> {
    let level = meter::green_level(hist, s.ae_percentile)?;
    let target = s.ae_target;
    let clipped = level >= meter::CLIPPED_LEVEL as f64 || level < 1.0;
    let wanted = level_to_linear(target);
    let measured = level_to_linear(level.max(0.5));
    // A clipped (or black) meter reads a bound: the correction toward it errs on the safe side.
    let factor = (wanted / measured).clamp(1.0 / MAX_STEP, MAX_STEP);
    let observation = Observation {
        frame,
        level,
        target,
        error: measured / wanted - 1.0,
        clipped,
    };
    let product = s.product() * factor.powf(s.ae_speed);
    let period_limit = match s.period_us {
        0 => f64::INFINITY,
        period => period as f64 * PERIOD_SHARE,
    };
    let user_limit = match s.ae_max_exposure_us {
        0 => f64::INFINITY,
        limit => limit as f64,
    };
    let max_exposure = period_limit.min(user_limit).min(10_000_000.0);
    let max_gain = s.ae_max_gain.max(min_gain);
    let mut exposure = (product / min_gain).min(max_exposure).max(1.0);
    if s.ae_flicker_hz > 0 {
        // Whole half-periods of the mains: each row integrates whole flicker cycles.
        let quantum = 1e6 / (2.0 * s.ae_flicker_hz as f64);
        if exposure >= quantum {
            exposure = (exposure / quantum).floor() * quantum;
        }
    }
    let gain = (product / exposure).clamp(min_gain, max_gain);
    Some((observation, exposure, gain))
}

/// Grey-world over the metered window: the gain ratios (to green, [`GAIN_ORDER`]) that make
/// the window's mean colour neutral, moved by WB_SPEED of the way from the frame's own.
fn white_balance(hist: &Histogram, s: &FrameSettings) -> [f64; 4] {
    let own = s.gains.map(|g| g / s.gains[G]);
    let means = meter::colour_means(hist);
    // The scene's colour as the sensor saw it, before this frame's gains.
    let scene: [f64; 4] = [0, 1, 2, 3].map(|c| means[c].0 / s.gains[c]);
    if means.iter().any(|&(mean, count)| count == 0 || mean <= 0.0) {
        return own;
    }
    [R, G, GB, B].map(|c| {
        let neutral = scene[G] / scene[c];
        own[c] * (neutral / own[c]).powf(s.wb_speed)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::cmprs::{GAMMA_POWER, HIST_BINS, HIST_COLORS};

    fn settings() -> FrameSettings {
        let mut v = [0u32; SETTINGS.len()];
        v[0] = 10_000;
        v[1] = 10_000;
        for g in &mut v[2..6] {
            *g = GAIN_ONE;
        }
        v[6] = 33_333;
        v[8] = 1;
        v[9] = 100;
        v[10] = 500;
        v[12] = 8 * GAIN_ONE;
        v[14] = 100;
        v[16] = 100;
        FrameSettings::from_values(&v)
    }

    /// A uniform patch whose linear signal is `linear` × the target's, per colour.
    fn patch(linear: [f64; 4]) -> Histogram {
        let mut bins = [[0u32; HIST_BINS]; HIST_COLORS];
        for (c, colour) in bins.iter_mut().enumerate() {
            let l = 255.0
                * (level_to_linear(100.0) * linear[c])
                    .min(1.0)
                    .powf(GAMMA_POWER);
            colour[l.round() as usize] = 10_000;
        }
        Histogram { frame: 0, bins }
    }

    #[test]
    fn a_dark_frame_doubles_exposure_at_the_earliest_frame() {
        let mut ae = Controller::default();
        let step = ae.step(FrameNo(10), &patch([0.5; 4]), &settings(), FrameNo(11));
        let c = step.correction.expect("a correction");
        // ERS continuous: exposure latency 2, so 11 + 1 + 2.
        assert_eq!(c.frame, FrameNo(14));
        let e = c.exposure_us.unwrap() as f64;
        assert!((e / 20_000.0 - 1.0).abs() < 0.03, "{e}");
        assert_eq!(c.gains, [GAIN_ONE; 4]);
        ae.landed(c);
        // The next frames were taken before the correction: the same error is not acted on again.
        for f in 11..14 {
            let again = ae.step(FrameNo(f), &patch([0.5; 4]), &settings(), FrameNo(f + 1));
            assert_eq!(again.correction, None, "frame {f}");
        }
    }

    #[test]
    fn exposure_is_capped_by_the_period_then_gain_takes_over_and_flicker_rounds_it() {
        let mut ae = Controller::default();
        let step = ae.step(FrameNo(1), &patch([0.25; 4]), &settings(), FrameNo(2));
        let c = step.correction.unwrap();
        let e = c.exposure_us.unwrap();
        assert!(e <= 31_667, "{e}");
        let gain = c.gains[G] as f64 / GAIN_ONE as f64;
        assert!(
            (e as f64 * gain / 40_000.0 - 1.0).abs() < 0.05,
            "{e} × {gain}"
        );
        let mut s = settings();
        s.ae_flicker_hz = 50;
        let c = Controller::default()
            .step(FrameNo(1), &patch([0.25; 4]), &s, FrameNo(2))
            .correction
            .unwrap();
        assert_eq!(c.exposure_us, Some(30_000));
    }

    #[test]
    fn white_balance_neutralises_a_warm_cast() {
        let mut s = settings();
        s.ae_on = false;
        s.wb_on = true;
        let c = Controller::default()
            .step(FrameNo(1), &patch([1.7, 1.0, 1.0, 0.47]), &s, FrameNo(2))
            .correction
            .unwrap();
        assert_eq!(c.exposure_us, None);
        // Gains latency 1: 2 + 1 + 1.
        assert_eq!(c.frame, FrameNo(4));
        let r = c.gains[R] as f64 / c.gains[G] as f64;
        let b = c.gains[B] as f64 / c.gains[G] as f64;
        assert!((r * 1.7 - 1.0).abs() < 0.03, "{r}");
        assert!((b * 0.47 - 1.0).abs() < 0.03, "{b}");
    }
}
