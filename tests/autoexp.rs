//! Auto-exposure and white balance on the stepped (deterministic) simulation: the sim's light
//! steps at exact frames, the loop's step runs on every frame's histograms as the image path
//! delivers them, its corrections go into the port's parameters as transactions, and the
//! frames the simulated sensor then produced are measured independently of camd's meter
//! (the raw 12-bit counts of each frame's source). Then the same loop in the running daemon:
//! its corrections, and a script refused while the loop owns the exposure.

mod common;

use std::sync::Arc;

use camd::autoexp::{Controller, Correction, FrameSettings, SETTINGS};
use camd::camera::start_port;
use camd::circbuf::CircbufReader;
use camd::circbuf::meta::NoMeta;
use camd::circbuf::store::PortStore;
use camd::frameno::FrameNo;
use camd::framepars::params::{GAIN_ONE, ParamId, p};
use camd::framepars::{LoopKind, ParamWrite, PortParams, TargetFrame, TxnError};
use camd::hw::cmprs::{GAMMA_POWER, bayer_color};
use camd::hw::mt9p006::{gain_from_code, gain_to_code};
use camd::sim::imaging::{MAX_DN, RadianceSource};
use camd::sim::light::Light;
use camd::sim::scene::{RgbImage, Window};
use camd::sim::{ClockMode, SimConfig, Simulator};
use serde_json::json;

/// Radiance of the chart's grey card.
const GREY: f32 = 0.2;
const TARGET: f64 = 100.0;

/// A test chart: a grey card in the middle (the metered window), coloured patches around it,
/// and small specular highlights (0.4 % of the frame) far brighter than anything else.
struct Chart;

impl RadianceSource for Chart {
    fn render(&self, _camera: usize, window: Window) -> RgbImage {
        let d = window.decimation.max(1);
        let (w, h) = (window.width / d, window.height / d);
        let palette = [
            [1.1, 0.35, 0.25],
            [0.3, 0.8, 0.35],
            [0.25, 0.35, 1.0],
            [0.9, 0.8, 0.3],
            [0.6, 0.3, 0.8],
            [0.4, 0.4, 0.4],
        ];
        let mut data = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
                let rgb = if (0.35..0.65).contains(&u) && (0.35..0.65).contains(&v) {
                    [1.0; 3]
                } else if u > 0.94 && v > 0.94 {
                    [8.0; 3]
                } else {
                    palette[((u * 6.0) as usize + 2 * (v * 4.0) as usize) % palette.len()]
                };
                data.push(rgb.map(|c| c * GREY));
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    fn describe(&self) -> String {
        "grey-card chart".into()
    }
}

/// A 1280×960 window at 1/4 decimation: 320×240 frames; the metered window is the grey card.
const WIDTH: u32 = 320;
const HEIGHT: u32 = 240;
const HIST: [u32; 4] = [128, 96, 64, 48];

fn defaults() -> Vec<(ParamId, u32)> {
    let mut defaults = common::SMALL_WINDOW.to_vec();
    defaults.extend([
        (p::EXPOS, 10_000),
        (p::FP1000SLIM, 30_000),
        (p::HISTWND_LEFT, HIST[0]),
        (p::HISTWND_TOP, HIST[1]),
        (p::HISTWND_WIDTH, HIST[2]),
        (p::HISTWND_HEIGHT, HIST[3]),
    ]);
    defaults
}

/// What the sensor produced for one frame, measured from its raw counts.
#[derive(Debug, Clone, Copy)]
struct Measured {
    frame: u32,
    /// Mean green signal over the metered window, as a histogram level.
    level: f64,
    /// Mean red / green and blue / green over the window (linear).
    r_g: f64,
    b_g: f64,
    /// Share of the whole frame's pixels at full scale.
    saturated: f64,
}

struct Rig {
    sim: Simulator,
    port: PortParams,
    store: PortStore,
    controller: Controller,
    /// Every correction the loop landed, in order.
    landed: Vec<Correction>,
    measured: Vec<Measured>,
}

impl Rig {
    fn new() -> Rig {
        let sim = Simulator::new(SimConfig {
            ports: 1,
            clock: ClockMode::Stepped,
            circbuf_bytes: 8 << 20,
            initial_period_ns: 33_333_333,
        })
        .expect("simulator");
        assert!(sim.set_radiance_source(Arc::new(Chart)));
        sim.keep_source_frames(4);
        let hw = sim.hardware();
        let writes: Vec<ParamWrite> = defaults()
            .into_iter()
            .map(|(id, v)| ParamWrite::new(id, v))
            .collect();
        let port = start_port(&hw, 0, &writes).expect("frame parameters");
        let store = PortStore::new(CircbufReader::new(&hw, 0).expect("ring"));
        Rig {
            sim,
            port,
            store,
            controller: Controller::default(),
            landed: Vec::new(),
            measured: Vec::new(),
        }
    }

    fn this(&self) -> FrameNo {
        self.port.this_frame()
    }

    /// A script's transaction at the earliest frame it can reach.
    fn set(&mut self, writes: &[(ParamId, u32)]) -> Result<FrameNo, TxnError> {
        self.port.sync_to_hardware(None).expect("frame sync");
        let writes: Vec<ParamWrite> = writes
            .iter()
            .map(|&(id, v)| ParamWrite::new(id, v))
            .collect();
        self.port
            .apply(TargetFrame::Asap, &writes)
            .map(|applied| applied.frame())
    }

    /// One frame: the sensor exposes and the compressor compresses it, the frame thread's
    /// sync, the image path indexes it, the loop steps on its histograms.
    fn frame(&mut self) {
        assert_eq!(
            self.sim.run_until_compressed(0, 1, 4),
            1,
            "a frame compressed"
        );
        self.port.sync_to_hardware(None).expect("frame sync");
        let fresh = self.store.update(&NoMeta).expect("image path");
        for snapshot in fresh {
            let frame = FrameNo(snapshot.frame());
            self.measure(frame.get());
            let Some(hist) = &snapshot.histogram else {
                continue;
            };
            let values = self
                .port
                .get(frame, &SETTINGS)
                .expect("settings of the frame");
            let settings = FrameSettings::from_values(&values.try_into().expect("all settings"));
            let this = self.this();
            let step = self.controller.step(frame, hist, &settings, this);
            if let Some(mut correction) = step.correction {
                let applied = self
                    .port
                    .apply(correction.target(), &correction.writes())
                    .expect("the loop's correction is accepted where it aimed");
                assert_eq!(applied.frame(), correction.frame);
                correction.frame = applied.frame();
                self.controller.landed(correction.clone());
                self.landed.push(correction);
            }
        }
    }

    fn frames(&mut self, n: u32) {
        for _ in 0..n {
            self.frame();
        }
    }

    /// The frame's raw counts, independent of camd's meter.
    fn measure(&mut self, frame: u32) {
        let source = self
            .sim
            .source_frame(0, frame)
            .unwrap_or_else(|| panic!("source of frame {frame}"));
        assert_eq!(
            (source.width, source.height),
            (WIDTH as usize, HEIGHT as usize)
        );
        let mut sums = [0f64; 4];
        let mut counts = [0u64; 4];
        for y in HIST[1] as usize..(HIST[1] + HIST[3]) as usize {
            for x in HIST[0] as usize..(HIST[0] + HIST[2]) as usize {
                let c = bayer_color(x, y, source.bayer_shift);
                sums[c] += source.raw[y * source.width + x] as f64;
                counts[c] += 1;
            }
        }
        let mean = |c: usize| sums[c] / counts[c] as f64;
        let green = (mean(1) + mean(2)) / 2.0;
        let saturated = source.raw.iter().filter(|&&v| v >= MAX_DN).count();
        self.measured.push(Measured {
            frame,
            level: 255.0 * (green / MAX_DN as f64).powf(GAMMA_POWER),
            r_g: mean(0) / green,
            b_g: mean(3) / green,
            saturated: saturated as f64 / source.raw.len() as f64,
        });
    }

    fn after(&self, frame: FrameNo) -> Vec<Measured> {
        self.measured
            .iter()
            .filter(|m| !FrameNo(m.frame).is_before(frame))
            .copied()
            .collect()
    }

    /// Every frame the sensor produced had exactly the settings of the last correction that
    /// landed at or before it: each change took effect on the frame the loop aimed it at.
    fn check_landed_where_aimed(&self, first: u32, initial_exposure_us: f64) {
        for m in &self.measured {
            if m.frame < first {
                continue;
            }
            let captured = self.sim.captured(0, FrameNo(m.frame)).expect("captured");
            let expected = self
                .landed
                .iter()
                .rev()
                .find(|c| !FrameNo(m.frame).is_before(c.frame));
            let exposure = expected
                .and_then(|c| c.exposure_us)
                .map_or(initial_exposure_us, f64::from);
            let row_us = captured.row_time_ns as f64 / 1000.0;
            assert!(
                (captured.exposure_us - exposure).abs() <= row_us,
                "frame {}: exposure {} µs, the loop aimed {exposure} µs",
                m.frame,
                captured.exposure_us
            );
            let gains = expected.map_or([GAIN_ONE; 4], |c| c.gains);
            // Captured gains are red, green1, blue, green2; the loop's r, g, gb, b.
            for (captured_index, loop_index) in [(0, 0), (1, 1), (2, 3), (3, 2)] {
                let aimed = gains[loop_index] as f64 / GAIN_ONE as f64;
                // What the driver's nearest gain code gives for it.
                let want = gain_from_code(gain_to_code(aimed));
                let got = captured.gains[captured_index];
                assert!(
                    (got - want).abs() < 1e-9 && (got / aimed - 1.0).abs() < 0.008,
                    "frame {}: gain {captured_index} {got}, the loop aimed {aimed}",
                    m.frame
                );
            }
        }
    }
}

/// Frames from `step` on until the level is within ±5 % of the target and stays within ±3 %
/// for the next 30 frames; with the largest excursion past the target on the way.
fn settle(measured: &[Measured], step: FrameNo) -> (u32, f64, f64) {
    let error = |m: &Measured| m.level / TARGET - 1.0;
    let first = measured
        .iter()
        .position(|m| error(m).abs() <= 0.05)
        .unwrap_or_else(|| panic!("never within 5 %: {measured:#?}"));
    let after = &measured[first + 1..];
    assert!(after.len() >= 30, "30 frames after settling");
    for m in &after[..30] {
        assert!(
            error(m).abs() <= 0.03,
            "frame {} at {:+.1} % after settling: {measured:#?}",
            m.frame,
            100.0 * error(m)
        );
    }
    let max = measured.iter().map(error).fold(f64::MIN, f64::max);
    let min = measured.iter().map(error).fold(f64::MAX, f64::min);
    (FrameNo(measured[first].frame).since(step) as u32, max, min)
}

/// The illumination steps ×0.25 and ×4 with the loop on: back on target within the
/// latency-bound number of frames, without overshoot or oscillation, and (after the darkening)
/// without saturating the frame; every change on the frame it was aimed at.
fn light_steps(flicker: bool) {
    let mut rig = Rig::new();
    let mut light = Light::default();
    if flicker {
        // Lamps on 50 Hz mains.
        light.flicker_hz = 100.0;
        light.flicker_depth = 0.5;
    }
    rig.sim.set_light(None, light).unwrap();
    rig.frames(3);
    let mut on = vec![(p::AE_ON, 1), (p::AE_TARGET, TARGET as u32)];
    if flicker {
        on.push((p::AE_FLICKER, 50));
    }
    let first = rig.set(&on).expect("AE on").get();
    rig.frames(20);
    let converged = rig.measured.last().unwrap().level;
    assert!(
        (converged / TARGET - 1.0).abs() <= 0.03,
        "converged at {converged}"
    );

    // ×0.25 at an exact frame.
    let dark_step = rig.this() + 2;
    rig.sim
        .set_light(
            Some(dark_step),
            Light {
                level: 0.25,
                ..light
            },
        )
        .unwrap();
    rig.frames(45);
    let dark = rig.after(dark_step);
    assert!(
        dark[0].level < 0.6 * TARGET,
        "the light did step: {:?}",
        dark[0]
    );
    let (frames, max, _) = settle(&dark, dark_step);
    let worst_saturation = dark.iter().map(|m| m.saturated).fold(0.0, f64::max);
    eprintln!(
        "flicker {flicker}: ×0.25 back within 5 % after {frames} frames, overshoot {:+.2} %, \
         at most {:.2} % saturated",
        100.0 * max,
        100.0 * worst_saturation
    );
    assert!(frames <= 6, "back within 5 % after {frames} frames");
    assert!(max <= 0.10, "overshoot {:+.1} %", 100.0 * max);
    for m in &dark {
        assert!(
            m.saturated <= 0.01,
            "frame {}: {:.2} % saturated",
            m.frame,
            100.0 * m.saturated
        );
    }

    // ×4 back to the first light: the highlights clip, the metered card does not.
    let bright_step = rig.this() + 2;
    rig.sim.set_light(Some(bright_step), light).unwrap();
    rig.frames(45);
    let bright = rig.after(bright_step);
    assert!(
        bright[0].level > 1.5 * TARGET,
        "the light did step: {:?}",
        bright[0]
    );
    let (frames, _, min) = settle(&bright, bright_step);
    eprintln!(
        "flicker {flicker}: ×4 back within 5 % after {frames} frames, overshoot {:+.2} %",
        100.0 * min
    );
    assert!(frames <= 9, "back within 5 % after {frames} frames");
    assert!(min >= -0.10, "overshoot {:+.1} %", 100.0 * min);

    rig.frames(60);
    rig.check_landed_where_aimed(first, 10_000.0);
    if flicker {
        // Whole mains half-periods only, once the loop took over.
        for c in &rig.landed {
            let e = c.exposure_us.unwrap();
            assert_eq!(e % 10_000, 0, "exposure {e} µs at frame {}", c.frame);
        }
        // The last 60 frames: the flicker does not reach the metered level.
        let tail = &rig.measured[rig.measured.len() - 60..];
        let largest = tail
            .windows(2)
            .map(|w| (w[1].level / w[0].level - 1.0).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "flicker: largest frame-to-frame change over 60 frames {:.3} %",
            100.0 * largest
        );
        for pair in tail.windows(2) {
            let change = pair[1].level / pair[0].level - 1.0;
            assert!(
                change.abs() <= 0.01,
                "frame {}: {:+.2} %",
                pair[1].frame,
                100.0 * change
            );
        }
    }
}

#[test]
fn exposure_follows_light_steps_within_the_sensor_latency() {
    light_steps(false);
}

#[test]
fn exposure_follows_light_steps_under_flickering_light_with_the_50_hz_option() {
    light_steps(true);
}

#[test]
fn without_the_mains_option_flicker_reaches_the_frames() {
    // The flicker model itself: a fixed 13.3 ms exposure (not whole half-periods) under 100 Hz
    // light, loop off — the metered level changes from frame to frame.
    let mut rig = Rig::new();
    let light = Light {
        flicker_hz: 100.0,
        flicker_depth: 0.5,
        ..Light::default()
    };
    rig.sim.set_light(None, light).unwrap();
    rig.set(&[(p::EXPOS, 13_300)]).unwrap();
    rig.frames(20);
    let tail = &rig.measured[10..];
    let largest = tail
        .windows(2)
        .map(|w| (w[1].level / w[0].level - 1.0).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "no mains option: largest frame-to-frame change {:.2} %",
        100.0 * largest
    );
    assert!(largest > 0.02, "largest frame-to-frame change {largest}");
}

#[test]
fn white_balance_neutralises_a_colour_temperature_step() {
    let mut rig = Rig::new();
    rig.frames(3);
    rig.set(&[(p::AE_ON, 1), (p::AE_TARGET, TARGET as u32), (p::WB_ON, 1)])
        .unwrap();
    rig.frames(15);
    let step = rig.this() + 2;
    rig.sim
        .set_light(
            Some(step),
            Light {
                kelvin: 3000.0,
                ..Light::default()
            },
        )
        .unwrap();
    rig.frames(30);
    let warm = rig.after(step);
    assert!(
        warm[0].r_g > 1.4 && warm[0].b_g < 0.6,
        "the light did change: {:?}",
        warm[0]
    );
    let neutral = |m: &Measured| (m.r_g - 1.0).abs() <= 0.03 && (m.b_g - 1.0).abs() <= 0.03;
    let first = warm.iter().position(neutral).expect("neutral again");
    eprintln!(
        "6500 K → 3000 K: R/G {:.3} B/G {:.3} at the step, within 3 % after {first} frames",
        warm[0].r_g, warm[0].b_g
    );
    assert!(first <= 8, "neutral after {first} frames: {warm:#?}");
    for m in &warm[first..] {
        assert!(neutral(m), "frame {} drifted: {m:?}", m.frame);
        assert!((m.level / TARGET - 1.0).abs() <= 0.05, "level {m:?}");
    }
    rig.check_landed_where_aimed(0, 10_000.0);
}

#[test]
fn a_loop_owns_its_parameters_until_a_script_turns_it_off() {
    let mut rig = Rig::new();
    rig.frames(2);
    rig.set(&[(p::AE_ON, 1)]).unwrap();
    let refused = rig.set(&[(p::EXPOS, 5000)]);
    assert!(
        matches!(
            refused,
            Err(TxnError::LoopActive {
                name: "EXPOS",
                owner: LoopKind::AutoExposure,
                ..
            })
        ),
        "{refused:?}"
    );
    assert!(matches!(
        rig.set(&[(p::GAINR, GAIN_ONE * 2)]),
        Err(TxnError::LoopActive { .. })
    ));
    // Taking over: the same transaction turns the loop off.
    rig.set(&[(p::AE_ON, 0), (p::EXPOS, 5000)])
        .expect("take over");
    // White balance alone owns the gains, not the exposure.
    rig.set(&[(p::WB_ON, 1), (p::EXPOS, 6000)])
        .expect("exposure is free");
    // (Beyond the frame the switch lands on: its EXPOS needed two frames more than a gain.)
    rig.port.sync_to_hardware(None).unwrap();
    let frame = rig.this() + 6;
    let gain = [ParamWrite::new(p::GAINB, GAIN_ONE * 2)];
    assert!(matches!(
        rig.port.apply(TargetFrame::Absolute(frame), &gain),
        Err(TxnError::LoopActive {
            owner: LoopKind::WhiteBalance,
            ..
        })
    ));
    // The loop never writes where it is off.
    let by_loop = [ParamWrite::by_loop(p::EXPOS, 7000)];
    assert!(matches!(
        rig.port.apply(TargetFrame::Absolute(frame), &by_loop),
        Err(TxnError::LoopOff { .. })
    ));
}

#[test]
fn the_daemon_runs_the_loop_and_refuses_scripts_with_ae_active() {
    use common::control::{ControlRig, call, call_err, poll_per_frame};
    let rig = ControlRig::start(&[], None);
    let mut client = rig.client();
    call(
        &mut client,
        "set",
        json!({"port": 0, "frame": "asap", "params": {"AE_ON": 1, "AE_TARGET": 160}}),
    );
    // Loop parameters are checked like any other: out of range, nothing changes.
    call_err(
        &mut client,
        "set",
        json!({"port": 0, "frame": "asap", "params": {"AE_TARGET": 300}}),
        "out_of_range",
    );
    call_err(
        &mut client,
        "set",
        json!({"port": 0, "frame": "asap", "params": {"AE_FLICKER": 55}}),
        "out_of_range",
    );
    // (Read ahead: the asap write lands on a frame after the current one.)
    let target = call(
        &mut client,
        "get",
        json!({"port": 0, "frame": "+15", "names": ["AE_TARGET"]}),
    );
    assert_eq!(target["values"]["AE_TARGET"], 160);
    let error = call_err(
        &mut client,
        "set",
        json!({"port": 0, "frame": "asap", "params": {"EXPOS": 5000}}),
        "ae_active",
    );
    assert_eq!(error["name"], "EXPOS", "{error}");
    // The loop raises the exposure toward the brighter target, through ordinary transactions.
    let exposure = poll_per_frame(&mut client, "the loop's first correction", |client| {
        let got = call(client, "get", json!({"port": 0, "names": ["EXPOS"]}));
        let e = got["values"]["EXPOS"].as_u64()?;
        (e != 10_000).then_some(e)
    });
    assert!(exposure > 10_000, "exposure {exposure}");
    // The simulated light, changed over HTTP from an exact frame on.
    let post = |body: &str| {
        common::http(
            rig.camd.addr,
            "POST",
            "/api/v1/sim/light",
            Some(body.as_bytes()),
        )
    };
    let reply = post(r#"{"frame": "+3", "level": 0.5, "kelvin": 4000}"#);
    assert_eq!(
        reply.status,
        200,
        "{}",
        String::from_utf8_lossy(&reply.body)
    );
    let changed = reply.json();
    assert_eq!(changed["light"]["level"], 0.5);
    let now = rig.http_get("/api/v1/sim/light").json();
    assert!(now["frame"].as_u64().unwrap() <= changed["frame"].as_u64().unwrap() + 1000);
    for (body, status, code) in [
        (r#"{"level": -1}"#, 400, "out_of_range"),
        (r#"{"kelvin": 1e9}"#, 400, "out_of_range"),
        (r#"{"frame": 0}"#, 409, "too_late"),
        (r#"{"frame": true}"#, 400, "bad_request"),
        (r#"{"lumens": 3}"#, 400, "bad_request"),
        ("not json", 400, "bad_request"),
    ] {
        let reply = post(body);
        assert_eq!(
            reply.status,
            status,
            "{body}: {}",
            String::from_utf8_lossy(&reply.body)
        );
        assert_eq!(reply.json()["error"], code, "{body}");
    }
    // Taking over in one transaction.
    call(
        &mut client,
        "set",
        json!({"port": 0, "frame": "asap", "params": {"AE_ON": 0, "EXPOS": 5000}}),
    );
}
