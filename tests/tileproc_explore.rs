use camd::sim::scene::{Scene, Window};
use camd::tileproc::backend::{ProcessorConfig, SoftwareBackend};
use camd::tileproc::geometry::{tile_centre, Rig};
use camd::tileproc::image::Frame;
use camd::tileproc::planner::{self, PlanConfig};
use camd::tileproc::BayerPattern;

struct Rng(u64);
impl Rng {
    fn gauss(&mut self) -> f32 {
        let mut u = || { self.0 ^= self.0 << 13; self.0 ^= self.0 >> 7; self.0 ^= self.0 << 17; ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64 };
        let (a, b) = (u(), u());
        ((-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()) as f32
    }
}

#[test]
fn explore() {
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let crops = [("far", 200u32, 200u32), ("mid", 1600, 200), ("slant", 150, 1200), ("near", 1800, 1260), ("post", 1270, 1000), ("flat", 1900, 900)];
    let margin = 32u32;
    let (cw, ch) = (256u32, 192u32);
    let mut cfg = ProcessorConfig::default();
    if let Ok(v) = std::env::var("NF") { cfg.correlation.noise_floor = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("FZ") { cfg.correlation.fat_zero = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("LPF") { cfg.correlation.lowpass_sigma = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("GW") { let g: f32 = v.parse().unwrap(); cfg.correlation.colour_weights = [(1.0 - g) / 2.0, g, (1.0 - g) / 2.0]; }
    if let Ok(v) = std::env::var("COM") { if v == "1" { cfg.correlation.peak_fit = camd::tileproc::kernels::corr::PeakFit::CentreOfMass; } }
    let noise: f32 = std::env::var("NOISE").map(|v| v.parse().unwrap()).unwrap_or(1.0);
    let refine: usize = std::env::var("REFINE").map(|v| v.parse().unwrap()).unwrap_or(3);
    let backend = SoftwareBackend::new(rig.clone(), cfg);
    let mut all = Vec::new();
    let mut rng = Rng(12345);
    for (name, x0, y0) in crops {
        let frames: Vec<Frame> = (0..4).map(|c| {
            let win = Window { left: x0 - margin, top: y0 - margin, width: cw + 2 * margin, height: ch + 2 * margin, decimation: 1 };
            let img = scene.render(&rig, c, win);
            let mono = std::env::var("MONO").is_ok();
            let mut bayer = if mono { img.to_gray() } else { img.to_bayer(BayerPattern::Rggb) };
            for v in bayer.iter_mut() { let s = (*v / 8000.0 + 1e-6).sqrt() * noise; *v += s * rng.gauss(); }
            let f = if mono { Frame::mono(img.width, img.height, bayer).unwrap() } else { Frame::bayer(img.width, img.height, BayerPattern::Rggb, &bayer).unwrap() };
            f.with_origin((x0 - margin) as i64, (y0 - margin) as i64)
        }).collect();
        let (tx0, ty0) = ((x0 / 8) as u16 + 1, (y0 / 8) as u16 + 1);
        let (tx1, ty1) = (((x0 + cw) / 8) as u16 - 1, ((y0 + ch) / 8) as u16 - 1);
        let plan = PlanConfig { tiles: Some((tx0..tx1, ty0..ty1)), refine_passes: refine, min_strength: std::env::var("MINS").map(|v| v.parse().unwrap()).unwrap_or(0.2), ..PlanConfig::default() };
        let t = std::time::Instant::now();
        let (dsi, _rep) = planner::sweep_and_refine(&backend, &frames, &plan).unwrap();
        let el = t.elapsed();
        let mut errs = Vec::new();
        let mut weak = Vec::new();
        for ty in ty0..ty1 { for tx in tx0..tx1 {
            let [cx, cy] = tile_centre(tx as usize, ty as usize);
            let s0 = scene.surface_center(&rig, cx, cy);
            let same = [(-7.5,-7.5),(7.5,-7.5),(-7.5,7.5),(7.5,7.5),(0.0,-7.5),(0.0,7.5),(-7.5,0.0),(7.5,0.0)].iter().all(|(dx,dy)| scene.surface_center(&rig, cx+dx, cy+dy) == s0);
            let e = dsi.at(tx as usize, ty as usize);
            if s0 == Some("untextured patch") { if same { weak.push(e.strength); } continue; }
            if !same { continue; }
            let gt = scene.disparity_center(&rig, cx, cy).unwrap();
            if (e.disparity as f64 - gt).abs() > 1.0 { eprintln!("outlier {tx},{ty} gt {gt:.2} {e:?}"); }
            errs.push((e.disparity as f64 - gt, e.strength, gt));
        }}
        let n = errs.len() as f64;
        let rms = (errs.iter().map(|e| e.0 * e.0).sum::<f64>() / n).sqrt();
        let within = errs.iter().filter(|e| e.0.abs() <= 0.1).count() as f64 / n;
        let bias = errs.iter().map(|e| e.0).sum::<f64>() / n;
        let minstr = errs.iter().map(|e| e.1).fold(1.0f32, f32::min);
        let worst = errs.iter().map(|e| e.0.abs()).fold(0.0, f64::max);
        let weak_max = weak.iter().cloned().fold(0.0f32, f32::max);
        let _ = weak_max;
        eprintln!("{name}: n={n} rms={rms:.4} within0.1={within:.3} bias={bias:.4} worst={worst:.3} minstr={minstr:.3} weak={:?} t={el:?}", weak.iter().cloned().fold(0.0f32, f32::max));
        all.extend(errs);
    }
    let n = all.len() as f64;
    let rms = (all.iter().map(|e| e.0 * e.0).sum::<f64>() / n).sqrt();
    let within = all.iter().filter(|e| e.0.abs() <= 0.1).count() as f64 / n;
    eprintln!("ALL n={n} rms={rms:.4} within={within:.3}");
}

#[test]
fn simple() {
    use camd::tileproc::tasks::{ops, TaskList};
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let backend = SoftwareBackend::new(rig.clone(), ProcessorConfig::default());
    let x0: u32 = std::env::var("X0").map(|v| v.parse().unwrap()).unwrap_or(200);
    let y0: u32 = std::env::var("Y0").map(|v| v.parse().unwrap()).unwrap_or(200);
    let (margin, cw, ch) = (32u32, 256u32, 192u32);
    let bayer_mode = std::env::var("MONO").is_err();
    let frames: Vec<Frame> = (0..4).map(|c| {
        let win = Window { left: x0 - margin, top: y0 - margin, width: cw + 2 * margin, height: ch + 2 * margin, decimation: 1 };
        let img = scene.render(&rig, c, win);
        let f = if bayer_mode { Frame::bayer(img.width, img.height, BayerPattern::Rggb, &img.to_bayer(BayerPattern::Rggb)).unwrap() } else { Frame::mono(img.width, img.height, img.to_gray()).unwrap() };
        f.with_origin((x0 - margin) as i64, (y0 - margin) as i64)
    }).collect();
    let mut list = backend.task_list().unwrap();
    let (bx, by) = ((x0 / 8) as u16 + 4, (y0 / 8) as u16 + 4);
    let sel: Vec<(u16,u16)> = if let Ok(v) = std::env::var("TILE") { let p: Vec<u16> = v.split(',').map(|x| x.parse().unwrap()).collect(); vec![(p[0], p[1])] } else { vec![(bx, by), (bx + 5, by + 2), (bx + 9, by + 7)] };
    for (tx, ty) in sel {
        let [cx, cy] = tile_centre(tx as usize, ty as usize);
        let gt = scene.disparity_center(&rig, cx, cy).unwrap() as f32;
        let dds: Vec<f32> = if std::env::var("TILE").is_ok() { (0..9).map(|i| i as f32 * 4.0 - gt).collect() } else { vec![-1.3f32, 0.0, 1.7, -8.4] };
        for dd in dds {
            list.push(camd::tileproc::tasks::Task { ops: ops::CORRELATE | ops::PER_PAIR, tile_x: tx, tile_y: ty, disparity: gt + dd, centres: vec![] }).unwrap();
        }
    }
    let res = backend.run(&list, &frames).unwrap();
    for (t, r) in list.tasks.iter().zip(&res.tiles) {
        let [cx, cy] = tile_centre(t.tile_x as usize, t.tile_y as usize);
        let gt = scene.disparity_center(&rig, cx, cy).unwrap() as f32;
        eprintln!("tile {},{} gt {gt:.3} target {:.3} -> d {:.3} s {:.3} h {:.3}/{:.3} v {:.3}/{:.3} pairs {:?}", t.tile_x, t.tile_y, t.disparity, r.dsi.disparity, r.dsi.strength, r.dsi.disparity_h, r.dsi.strength_h, r.dsi.disparity_v, r.dsi.strength_v, r.pairs.iter().map(|p| (p.x, p.y, p.strength)).collect::<Vec<_>>());
    }
    let _ = TaskList::new(4, 1, 1);
}

#[test]
fn gain() {
    use camd::tileproc::kernels::{corr, mclt};
    let mut rng = Rng(99);
    let waves: Vec<(f64, f64, f64, f64)> = (0..60).map(|_| { let f = 0.3 + 2.2 * (rng.gauss().abs() as f64).min(1.0); let a = rng.gauss() as f64 * 3.0; (f * a.cos(), f * a.sin(), rng.gauss() as f64 * 3.0, 1.0 / (1.0 + f)) }).collect();
    let tex = |x: f64, y: f64| waves.iter().map(|(kx, ky, ph, am)| am * (kx * x + ky * y + ph).cos()).sum::<f64>();
    for (fz, lpf) in [(0.05f32, 0.7f32), (0.05, 0.0), (0.5, 0.7), (2.0, 0.7), (0.05, 1.5)] {
        let mut line = format!("fz {fz} lpf {lpf}:");
        for r in [0.25f64, 0.5, 1.0, 2.0] {
            let (mut a, mut b) = ([[0.0f32; 16]; 16], [[0.0f32; 16]; 16]);
            for y in 0..16 { for x in 0..16 {
                a[y][x] = tex(x as f64 - r / 2.0 + 40.0, y as f64) as f32;
                b[y][x] = tex(x as f64 + r / 2.0 + 40.0, y as f64) as f32;
            }}
            let (ca, cb) = (mclt::mclt_mono(&a, [0.0, 0.0]), mclt::mclt_mono(&b, [0.0, 0.0]));
            let mut s = corr::Spectrum::default();
            corr::accumulate_pair(&mut s, &ca, &cb, 1.0);
            let f = fz * corr::mean_amplitude(&s);
            corr::normalise(&mut s, f, &corr::lowpass(lpf));
            let t = corr::correlation_tile(&s);
            let p = corr::find_peak(&t, 4, 2, corr::PeakFit::Quadratic);
            line += &format!(" {r}->{:.3}", p.x);
        }
        eprintln!("{line}");
    }
}
