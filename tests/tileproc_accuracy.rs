//! Disparity accuracy of the whole tile processor (sweep + refine) on rendered scenes with ground
//! truth: crops of the default scene (fronto-parallel planes at 0.75…29.3 px, a slanted plane,
//! an untextured patch) through the default quad rig (distortion, residual tables and
//! misalignment) with sensor noise on Bayer mosaics; binocular mode on a horizontal pair; every
//! kernel table against the detected one.
//! The figures are printed (`--nocapture`) and recorded in docs/benchmarks.md.

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

use camd::sim::scene::{Scene, Window};
use camd::tileproc::BayerPattern;
use camd::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use camd::tileproc::dsi::Dsi;
use camd::tileproc::geometry::{Rig, tile_centre};
use camd::tileproc::image::Frame;
use camd::tileproc::kernels::table::{KernelSet, Kernels};
use camd::tileproc::planner::{self, PlanConfig};

/// Deterministic Gaussian noise.
struct Noise(u64);
impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f32 {
        let (a, b) = (self.uniform(), self.uniform());
        ((-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()) as f32
    }
}

/// Shot noise of an 8000 e⁻ full well plus 1/1000 read noise (12-bit sensor class).
fn add_sensor_noise(samples: &mut [f32], noise: &mut Noise) {
    for v in samples.iter_mut() {
        let sigma = (v.max(0.0) / 8000.0 + 1e-6).sqrt();
        *v += sigma * noise.gauss();
    }
}

const MARGIN: u32 = 24;

/// Bayer frames of a crop `[x0, x0+w) × [y0, y0+h)` of the reference view, each camera rendered
/// with a margin for the disparity shifts.
fn frames(
    scene: &Scene,
    rig: &Rig,
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
    noise: &mut Noise,
) -> Vec<Frame> {
    (0..rig.cameras.len())
        .map(|c| {
            let win = Window {
                left: x0 - MARGIN,
                top: y0 - MARGIN,
                width: w + 2 * MARGIN,
                height: h + 2 * MARGIN,
                decimation: 1,
            };
            let img = scene.render(rig, c, win);
            let mut mosaic = img.to_bayer(BayerPattern::Rggb);
            add_sensor_noise(&mut mosaic, noise);
            Frame::bayer(img.width, img.height, BayerPattern::Rggb, &mosaic)
                .expect("frame")
                .with_origin((x0 - MARGIN) as i64, (y0 - MARGIN) as i64)
        })
        .collect()
}

/// Errors over the tiles of a crop whose 16×16 window sees one surface.
#[derive(Default)]
struct Stats {
    errors: Vec<f64>,
    weak_textured: usize,
    untextured_strengths: Vec<f32>,
    textured_strengths: Vec<f32>,
}

impl Stats {
    fn rms(&self) -> f64 {
        (self.errors.iter().map(|e| e * e).sum::<f64>() / self.errors.len() as f64).sqrt()
    }
    fn within(&self, limit: f64) -> f64 {
        self.errors.iter().filter(|e| e.abs() <= limit).count() as f64 / self.errors.len() as f64
    }
}

fn collect(
    scene: &Scene,
    rig: &Rig,
    dsi: &Dsi,
    tiles: &(std::ops::Range<u16>, std::ops::Range<u16>),
    min_strength: f32,
    stats: &mut Stats,
) {
    for ty in tiles.1.clone() {
        for tx in tiles.0.clone() {
            let [cx, cy] = tile_centre(tx as usize, ty as usize);
            let surface = scene.surface_center(rig, cx, cy);
            let one_surface = [
                (-7.5, -7.5),
                (7.5, -7.5),
                (-7.5, 7.5),
                (7.5, 7.5),
                (0.0, -7.5),
                (0.0, 7.5),
                (-7.5, 0.0),
                (7.5, 0.0),
            ]
            .iter()
            .all(|(dx, dy)| scene.surface_center(rig, cx + dx, cy + dy) == surface);
            if !one_surface {
                continue;
            }
            let e = dsi.at(tx as usize, ty as usize);
            if surface == Some("untextured patch") {
                stats.untextured_strengths.push(e.strength);
                continue;
            }
            stats.textured_strengths.push(e.strength);
            if !(e.disparity.is_finite() && e.strength >= min_strength) {
                stats.weak_textured += 1;
                continue;
            }
            let truth = scene.disparity_center(rig, cx, cy).expect("ground truth");
            stats.errors.push(e.disparity as f64 - truth);
        }
    }
}

fn grid_of(x0: u32, y0: u32, w: u32, h: u32) -> (std::ops::Range<u16>, std::ops::Range<u16>) {
    // Tiles whose windows (±4 px around the 8-px core) stay inside the crop.
    (
        (x0 / 8 + 1) as u16..((x0 + w) / 8 - 1) as u16,
        (y0 / 8 + 1) as u16..((y0 + h) / 8 - 1) as u16,
    )
}

#[test]
fn quad_rig_meets_subpixel_accuracy_on_rendered_scene_with_noise() {
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let backend = SoftwareBackend::new(rig.clone(), ProcessorConfig::default());
    let mut noise = Noise(0x5eed);
    // Crops on the far wall (4.37 px), mid wall (11.63), slanted wall (~13-21), near box (29.3),
    // post (20.55) and around the untextured patch (7.4) on the background (0.75).
    let crops = [
        (200u32, 200u32),
        (1600, 200),
        (150, 1200),
        (1800, 1260),
        (1270, 1000),
        (1900, 900),
    ];
    let (w, h) = (192u32, 128u32);
    let mut stats = Stats::default();
    for (x0, y0) in crops {
        let f = frames(&scene, &rig, x0, y0, w, h, &mut noise);
        let tiles = grid_of(x0, y0, w, h);
        let plan = PlanConfig {
            tiles: Some(tiles.clone()),
            ..PlanConfig::default()
        };
        let (dsi, _) = planner::sweep_and_refine(&backend, &f, &plan).expect("plan");
        collect(&scene, &rig, &dsi, &tiles, plan.min_strength, &mut stats);
    }
    let (rms, within) = (stats.rms(), stats.within(0.1));
    let textured = stats.textured_strengths.len();
    let untextured_max = stats
        .untextured_strengths
        .iter()
        .copied()
        .fold(0.0f32, f32::max);
    let mut sorted = stats.textured_strengths.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let textured_p5 = sorted[sorted.len() / 20];
    eprintln!(
        "quad: {} textured tiles measured ({} weak of {textured}), RMS {rms:.4} px, {:.1} % within 0.1 px; \
         strength: textured 5th percentile {textured_p5:.3}, untextured max {untextured_max:.3} ({} tiles)",
        stats.errors.len(),
        stats.weak_textured,
        100.0 * within,
        stats.untextured_strengths.len()
    );
    assert!(stats.errors.len() > 1000, "too few textured tiles measured");
    assert!(
        stats.weak_textured * 100 <= textured,
        "more than 1 % of textured tiles reported weak"
    );
    // Acceptance: RMS ≤ 0.05 px and ≥ 95 % within 0.1 px.
    assert!(rms <= 0.05, "RMS disparity error {rms:.4} px");
    assert!(
        within >= 0.95,
        "only {:.1} % of textured tiles within 0.1 px",
        100.0 * within
    );
    // Untextured tiles: low strength, not confident nonsense.
    assert!(!stats.untextured_strengths.is_empty());
    assert!(
        untextured_max < 0.5 * textured_p5,
        "untextured strength {untextured_max} vs textured {textured_p5}"
    );
}

#[test]
fn binocular_rig_on_a_horizontal_pair() {
    // Same scene and sensor, two cameras 150 mm apart, tile grid on the left view.
    let rig = Rig::binocular(0.150, 4.5 / 0.0022, 2592, 1936);
    let scene = Scene::default_scene();
    let backend = SoftwareBackend::new(rig.clone(), ProcessorConfig::default());
    let mut noise = Noise(0xb1);
    let crops = [(1600u32, 200u32), (1800, 1260), (1270, 1000)];
    let (w, h) = (192u32, 128u32);
    let mut stats = Stats::default();
    for (x0, y0) in crops {
        let f = frames(&scene, &rig, x0, y0, w, h, &mut noise);
        let tiles = grid_of(x0, y0, w, h);
        let plan = PlanConfig {
            tiles: Some(tiles.clone()),
            ..PlanConfig::default()
        };
        let (dsi, _) = planner::sweep_and_refine(&backend, &f, &plan).expect("plan");
        collect(&scene, &rig, &dsi, &tiles, plan.min_strength, &mut stats);
    }
    let (rms, within) = (stats.rms(), stats.within(0.1));
    eprintln!(
        "binocular: {} tiles measured ({} weak), RMS {rms:.4} px, {:.1} % within 0.1 px",
        stats.errors.len(),
        stats.weak_textured,
        100.0 * within
    );
    assert!(stats.errors.len() > 400);
    // One pair instead of four: about twice the noise of the quad.
    assert!(rms <= 0.12, "binocular RMS {rms:.4} px");
    assert!(
        within >= 0.65,
        "binocular: {:.1} % within 0.1 px",
        100.0 * within
    );
}

#[test]
fn every_kernel_table_measures_what_the_detected_one_measures() {
    // The backend's per-task body runs on the table's lanes; the fixed-point table is the armv7
    // path, checked here natively as well.
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let mut noise = Noise(0x7ab1e);
    // The slanted wall: disparities vary within the crop, so the refine steps are exercised.
    let (x0, y0, w, h) = (150u32, 1200u32, 192u32, 128u32);
    let f = frames(&scene, &rig, x0, y0, w, h, &mut noise);
    let tiles = grid_of(x0, y0, w, h);
    let plan = PlanConfig {
        tiles: Some(tiles.clone()),
        ..PlanConfig::default()
    };
    let dsi_on = |kernels: &'static Kernels| {
        let backend = SoftwareBackend::new(rig.clone(), ProcessorConfig::default())
            .with_kernel_table(kernels);
        planner::sweep_and_refine(&backend, &f, &plan)
            .expect("plan")
            .0
    };
    let detected = Kernels::detect();
    let reference = dsi_on(detected);
    for kernels in Kernels::available().skip(1) {
        let dsi = dsi_on(kernels);
        // f32 tables differ by rounding only (FMA or not); fixed point by ≈ 1e-3 of each
        // block's peak in every transform.
        let limit = if [kernels, detected]
            .iter()
            .any(|k| k.set() == KernelSet::FixedPoint)
        {
            0.03
        } else {
            1e-3
        };
        let (mut confident, mut agree, mut worst) = (0usize, 0usize, 0.0f32);
        for ty in tiles.1.clone() {
            for tx in tiles.0.clone() {
                let (a, b) = (
                    reference.at(tx as usize, ty as usize),
                    dsi.at(tx as usize, ty as usize),
                );
                if a.strength < plan.min_strength || b.strength < plan.min_strength {
                    continue;
                }
                confident += 1;
                let d = (a.disparity - b.disparity).abs();
                worst = worst.max(d);
                if d <= limit {
                    agree += 1;
                }
            }
        }
        eprintln!(
            "{kernels:?} vs {detected:?}: {agree} of {confident} confident tiles within {limit} px \
             (worst {worst:.4} px)"
        );
        assert!(confident > 200, "{kernels:?}: {confident} confident tiles");
        assert!(
            agree * 100 >= confident * 99,
            "{kernels:?}: only {agree} of {confident} confident tiles within {limit} px of \
             {detected:?}"
        );
    }
}
