//! The pass planner: software decisions at tile level.
//!
//! - **Sweep**: probe every tile at disparities `min, min+step, …, max` with `step` small enough
//!   that every disparity lies within ±step/2 of a probe — well inside the ±4 px correlation
//!   window of one pass — and keep the strongest result per tile.
//! - **Refine**: probe each tile again at its measured disparity. The integer part of the new
//!   offset moves the source windows, the fraction goes to the phase rotator, and the residual
//!   left for the peak fit shrinks to a fraction of a pixel — which removes the peak fit's
//!   bias toward integer positions and the windowing bias toward zero.
//! - **Follow**: start from a previous DSI instead of sweeping (video): tiles that were strong
//!   are refined at their previous disparity, the others are swept.
//!
//! The planner runs on any [`PassBackend`]: the software backend over in-memory frames
//! ([`SoftwarePasses`]) or the FPGA tile processor (`tileproc::fpga`).

use std::ops::Range;

use serde::Serialize;

use super::backend::{BackendError, RunResults, SoftwareBackend};
use super::correlation::CorrelationConfig;
use super::dsi::{Dsi, DsiEntry};
use super::image::Frame;
use super::tasks::{Task, TaskError, TaskList, ops};

/// Something that runs one pass (a task list) of a plan.
pub trait PassBackend {
    type Error: From<TaskError>;
    /// Tiles across and down of the reference grid.
    fn grid(&self) -> (usize, usize);
    fn cameras(&self) -> usize;
    /// Runs a task list; `correlation` overrides the backend's correlation settings.
    fn run_pass(
        &mut self,
        tasks: &TaskList,
        correlation: Option<CorrelationConfig>,
    ) -> Result<RunResults, Self::Error>;
}

/// The software backend over one frame per camera, as a [`PassBackend`].
pub struct SoftwarePasses<'a> {
    pub backend: &'a SoftwareBackend,
    pub frames: &'a [Frame],
}

impl PassBackend for SoftwarePasses<'_> {
    type Error = BackendError;
    fn grid(&self) -> (usize, usize) {
        self.backend.grid()
    }
    fn cameras(&self) -> usize {
        self.backend.rig().cameras.len()
    }
    fn run_pass(
        &mut self,
        tasks: &TaskList,
        correlation: Option<CorrelationConfig>,
    ) -> Result<RunResults, BackendError> {
        match correlation {
            Some(c) if c != self.backend.config().correlation => {
                self.backend.with_correlation(c).run(tasks, self.frames)
            }
            _ => self.backend.run(tasks, self.frames),
        }
    }
}

/// Planner settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanConfig {
    /// Disparity range to sweep (px).
    pub disparity_range: [f32; 2],
    /// Sweep step (px); ≤ 4 keeps every disparity within ±2 px of a probe.
    pub sweep_step: f32,
    /// Refine passes after the sweep (or after following).
    pub refine_passes: usize,
    /// Tiles weaker than this are not refined (and are swept again in follow mode).
    pub min_strength: f32,
    /// Restrict to a rectangle of tiles (default: the whole grid).
    pub tiles: Option<(Range<u16>, Range<u16>)>,
    /// Correlation settings of the sweep passes (default: [`CorrelationConfig::discriminative`]);
    /// `None` = the backend's own. Refine passes always use the backend's settings.
    pub sweep_correlation: Option<CorrelationConfig>,
}

impl Default for PlanConfig {
    fn default() -> Self {
        PlanConfig {
            disparity_range: [0.0, 32.0],
            sweep_step: 4.0,
            refine_passes: 3,
            min_strength: 0.2,
            tiles: None,
            sweep_correlation: Some(CorrelationConfig::discriminative()),
        }
    }
}

/// One pass of a plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PassReport {
    /// "sweep", "refine" or "follow".
    pub kind: &'static str,
    /// The probed disparity of a sweep pass.
    pub disparity: Option<f32>,
    pub tasks: usize,
    pub seconds: f64,
}

/// What a plan did.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct PlanReport {
    pub passes: Vec<PassReport>,
    pub seconds: f64,
}

fn region<B: PassBackend>(backend: &B, plan: &PlanConfig) -> (Range<u16>, Range<u16>) {
    let (tx, ty) = backend.grid();
    let full = (
        0..tx.min(u16::MAX as usize) as u16,
        0..ty.min(u16::MAX as usize) as u16,
    );
    match &plan.tiles {
        Some((x, y)) => (
            x.start.min(full.0.end)..x.end.min(full.0.end),
            y.start.min(full.1.end)..y.end.min(full.1.end),
        ),
        None => full,
    }
}

/// Runs one pass over `(tile_x, tile_y, disparity)` targets.
fn pass<B: PassBackend>(
    backend: &mut B,
    correlation: Option<CorrelationConfig>,
    targets: &[(u16, u16, f32)],
) -> Result<(Vec<DsiEntry>, f64), B::Error> {
    let (tx, ty) = backend.grid();
    let mut list = TaskList::new(backend.cameras(), tx, ty)?;
    list.tasks.reserve(targets.len());
    for &(x, y, d) in targets {
        list.push(Task {
            ops: ops::CORRELATE,
            tile_x: x,
            tile_y: y,
            disparity: d,
            centres: Vec::new(),
        })?;
    }
    let results = backend.run_pass(&list, correlation)?;
    Ok((
        results.tiles.iter().map(|t| t.dsi).collect(),
        results.seconds,
    ))
}

fn tiles_of(x: &Range<u16>, y: &Range<u16>) -> Vec<(u16, u16)> {
    y.clone()
        .flat_map(|ty| x.clone().map(move |tx| (tx, ty)))
        .collect()
}

/// Sweeps the disparity range over the given tiles into `dsi` (strongest result wins).
fn sweep_into<B: PassBackend>(
    backend: &mut B,
    plan: &PlanConfig,
    tiles: &[(u16, u16)],
    dsi: &mut Dsi,
    report: &mut PlanReport,
) -> Result<(), B::Error> {
    if tiles.is_empty() {
        // Nothing to probe: no passes.
        return Ok(());
    }
    let step = plan.sweep_step.clamp(0.25, 8.0);
    let [lo, hi] = plan.disparity_range;
    let mut d = lo.min(hi);
    // Plausible results: the residual must stay inside the part of the window this probe owns.
    let reach = 0.5 * step + 1.0;
    while d <= hi.max(lo) + 1e-3 {
        let targets: Vec<_> = tiles.iter().map(|&(x, y)| (x, y, d)).collect();
        let (entries, seconds) = pass(backend, plan.sweep_correlation, &targets)?;
        for (&(x, y), e) in tiles.iter().zip(entries) {
            let cur = dsi.at_mut(x as usize, y as usize);
            let plausible = (e.disparity - d).abs() <= reach;
            if e.disparity.is_finite()
                && plausible
                && (!cur.disparity.is_finite() || e.strength > cur.strength)
            {
                *cur = e;
            }
        }
        report.passes.push(PassReport {
            kind: "sweep",
            disparity: Some(d),
            tasks: targets.len(),
            seconds,
        });
        d += step;
    }
    Ok(())
}

/// Refine passes. One pass measures `m = g·(d_true − t)` with a gain g a little below 1 (the
/// windowed correlation pulls the maximum toward the probe); each pass after the first
/// estimates g from the last two passes (a secant step) and probes at `t + m/g`, which
/// converges in two or three passes where plain re-centring needs many.
fn refine_into<B: PassBackend>(
    backend: &mut B,
    plan: &PlanConfig,
    tiles: &[(u16, u16)],
    dsi: &mut Dsi,
    report: &mut PlanReport,
    kind: &'static str,
) -> Result<(), B::Error> {
    let tiles_x = dsi.tiles_x;
    // Per tile: the previous (target, residual) and the current gain estimate.
    let mut history: Vec<Option<(f32, f32)>> = vec![None; dsi.entries.len()];
    // Prior: the gain measured on textured tiles with the default settings (≈ 0.75).
    let mut gain = vec![0.75f32; dsi.entries.len()];
    for _ in 0..plan.refine_passes {
        let targets: Vec<_> = tiles
            .iter()
            .filter_map(|&(x, y)| {
                let i = y as usize * tiles_x + x as usize;
                let e = dsi.at(x as usize, y as usize);
                if !(e.disparity.is_finite() && e.strength >= plan.min_strength) {
                    return None;
                }
                let (t, m) = (e.target, e.disparity - e.target);
                if let Some((t0, m0)) = history[i] {
                    let (dt, dm) = (t - t0, m0 - m);
                    // Steps shorter than ~⅓ px give a slope dominated by noise.
                    if dt.abs() > 0.3 {
                        gain[i] = (dm / dt).clamp(0.6, 1.1);
                    }
                }
                history[i] = Some((t, m));
                Some((x, y, t + m / gain[i]))
            })
            .collect();
        if targets.is_empty() {
            break;
        }
        let (entries, seconds) = pass(backend, None, &targets)?;
        for (&(x, y, d), e) in targets.iter().zip(entries) {
            // A refine keeps a measurement that stays near its target (a jump means the tile
            // lost its match at the new offset). Raw measurements are kept for the next step.
            if e.disparity.is_finite() && (e.disparity - d).abs() <= 2.0 {
                *dsi.at_mut(x as usize, y as usize) = e;
            }
        }
        report.passes.push(PassReport {
            kind,
            disparity: None,
            tasks: targets.len(),
            seconds,
        });
    }
    // Report the gain-corrected estimate.
    for &(x, y) in tiles {
        let i = y as usize * tiles_x + x as usize;
        let e = dsi.at_mut(x as usize, y as usize);
        if e.disparity.is_finite() && history[i].is_some() {
            let g = gain[i];
            e.disparity = e.target + (e.disparity - e.target) / g;
            e.disparity_h = e.target + (e.disparity_h - e.target) / g;
            e.disparity_v = e.target + (e.disparity_v - e.target) / g;
        }
    }
    Ok(())
}

/// Disagreement between the horizontal and the vertical pairs' refined disparities (px) that
/// costs e^{-½} of a tile's strength. Refined on one textured surface the two agree to ≈ 0.1 px
/// (p99 0.34 px at full resolution); a tile that sees two depths, whose directions lock onto
/// different mixtures of them, parts by more.
const REFINED_AGREEMENT_PX: f32 = 0.25;

/// Lowers the strength of a refined tile whose two directions disagree (a mixed tile, never a
/// blend reported with confidence). The sweep keeps the looser check of each correlation:
/// away from the surface the two directions part anyway, and a strict check there would hide
/// the surface from the sweep.
fn weaken_if_directions_disagree(e: &mut DsiEntry) {
    if e.disparity_h.is_finite()
        && e.disparity_v.is_finite()
        && e.strength_h > 0.0
        && e.strength_v > 0.0
    {
        let d = (e.disparity_h - e.disparity_v) / REFINED_AGREEMENT_PX;
        e.strength *= (-0.5 * d * d).exp();
    }
}

/// Full sweep then refine passes.
pub fn sweep_and_refine(
    backend: &SoftwareBackend,
    frames: &[Frame],
    plan: &PlanConfig,
) -> Result<(Dsi, PlanReport), BackendError> {
    sweep_and_refine_on(&mut SoftwarePasses { backend, frames }, plan)
}

/// [`sweep_and_refine`] on any backend.
pub fn sweep_and_refine_on<B: PassBackend>(
    backend: &mut B,
    plan: &PlanConfig,
) -> Result<(Dsi, PlanReport), B::Error> {
    plan_on(backend, None, plan)
}

/// Follows a previous DSI: strong tiles are refined from their previous disparity, the rest
/// are swept and refined.
pub fn follow(
    backend: &SoftwareBackend,
    frames: &[Frame],
    previous: &Dsi,
    plan: &PlanConfig,
) -> Result<(Dsi, PlanReport), BackendError> {
    follow_on(&mut SoftwarePasses { backend, frames }, previous, plan)
}

/// [`follow`] on any backend.
pub fn follow_on<B: PassBackend>(
    backend: &mut B,
    previous: &Dsi,
    plan: &PlanConfig,
) -> Result<(Dsi, PlanReport), B::Error> {
    plan_on(backend, Some(previous), plan)
}

/// Sweeps the tiles of the plan's region that `previous` does not know strongly, then refines
/// them all (a refine of a followed DSI is reported as "follow").
fn plan_on<B: PassBackend>(
    backend: &mut B,
    previous: Option<&Dsi>,
    plan: &PlanConfig,
) -> Result<(Dsi, PlanReport), B::Error> {
    let start = std::time::Instant::now();
    let (tx, ty) = backend.grid();
    let mut dsi = Dsi::new(tx, ty);
    let mut report = PlanReport::default();
    let (xr, yr) = region(backend, plan);
    let mut known = Vec::new();
    let mut unknown = Vec::new();
    for (x, y) in tiles_of(&xr, &yr) {
        let (xu, yu) = (x as usize, y as usize);
        let prev = previous
            .filter(|p| xu < p.tiles_x && yu < p.tiles_y)
            .map(|p| *p.at(xu, yu))
            .filter(|e| e.disparity.is_finite() && e.strength >= plan.min_strength);
        match prev {
            Some(e) => {
                *dsi.at_mut(xu, yu) = e;
                known.push((x, y));
            }
            None => unknown.push((x, y)),
        }
    }
    sweep_into(backend, plan, &unknown, &mut dsi, &mut report)?;
    let mut all = known;
    all.extend(unknown);
    let kind = if previous.is_some() {
        "follow"
    } else {
        "refine"
    };
    refine_into(backend, plan, &all, &mut dsi, &mut report, kind)?;
    for (i, e) in dsi.entries.iter_mut().enumerate() {
        // A followed entry that refine left as it was has been checked already.
        let carried =
            previous.is_some_and(|p| p.tiles_x == dsi.tiles_x && p.entries.get(i) == Some(&*e));
        if !carried {
            weaken_if_directions_disagree(e);
        }
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok((dsi, report))
}

/// A task list probing every tile of the grid at one disparity (one full pass).
pub fn full_pass(
    backend: &SoftwareBackend,
    disparity: f32,
    op_bits: u32,
) -> Result<TaskList, BackendError> {
    let (tx, ty) = backend.grid();
    Ok(TaskList::full(
        backend.rig().cameras.len(),
        tx,
        ty,
        op_bits,
        disparity,
    )?)
}
