//! The software backend: runs a task list over in-memory frames on all cores.
//!
//! Per task: tile centres from the rig geometry (or the task's overrides) → for each camera the
//! integer window and the fractional remainder → Bayer (or mono/RGB) MCLT with the shifted
//! window and phase rotator → optional aberration kernels → pair correlation → DSI entry, and
//! optionally the texture tile. Tasks are split into chunks that a crossbeam worker pool takes
//! from a channel; each worker owns its scratch (no per-tile allocation). Each camera is
//! transformed once per tile, straight into the quadrant form the pair products use, with the
//! colour weights folded in as gains; only the correlation-tile rows the peak search reads are
//! evaluated unless the task keeps the tile. The per-task body is written over the lane type
//! ([`Simd8`]) and run through the backend's kernel table ([`Kernels`], chosen once:
//! AVX2+FMA when detected on x86_64, the fixed-point NEON transforms on armv7, portable f32
//! otherwise), one dispatch per chunk of tasks.

use std::time::Instant;

use super::aberration::AberrationKernels;
use super::correlation::{self, CorrelationConfig, Prepared};
use super::dsi::{Dsi, DsiEntry};
use super::geometry::{Mat3, Rig, TileCentre, tile_grid};
use super::image::{Frame, FrameKind};
use super::kernels::corr::{Corr15, Peak};
use super::kernels::mclt;
use super::kernels::simd8::Simd8;
use super::kernels::table::{Kernels, LaneProgram};
use super::kernels::types::{Clt, Spectrum};
use super::tasks::{Task, TaskError, TaskList, ops};
use super::texture::{self, RgbaImage, TextureConfig, TextureTile};

/// Backend settings.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProcessorConfig {
    pub correlation: CorrelationConfig,
    pub texture: TextureConfig,
    /// Worker threads (0 = all cores).
    pub threads: usize,
}

/// Why a run was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BackendError {
    #[error("{got} images for a rig of {cameras} cameras")]
    ImageCount { got: usize, cameras: usize },
    #[error("image {index} is {kind:?}, image 0 is {first:?}: all images must be of one kind")]
    MixedKinds {
        index: usize,
        kind: FrameKind,
        first: FrameKind,
    },
    #[error("more than {max} cameras are not supported (rig has {got})")]
    TooManyCameras { got: usize, max: usize },
    #[error("kernel set is for {got} cameras, the rig has {cameras}")]
    KernelCameras { got: usize, cameras: usize },
    #[error(transparent)]
    Tasks(#[from] TaskError),
}

/// Most cameras a rig may have.
pub const MAX_CAMERAS: usize = 16;

/// What one task produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TileResult {
    pub tile_x: u16,
    pub tile_y: u16,
    /// Filled when the task had [`ops::CORRELATE`].
    pub dsi: DsiEntry,
    /// Per pair (rig order), with [`ops::PER_PAIR`]: x = residual disparity of the pair.
    pub pairs: Vec<Peak>,
    /// With [`ops::KEEP_CORRELATION`].
    pub correlation: Option<Box<Corr15>>,
    /// With [`ops::TEXTURE`].
    pub texture: Option<Box<TextureTile>>,
}

impl Default for TileResult {
    fn default() -> Self {
        TileResult {
            tile_x: 0,
            tile_y: 0,
            dsi: DsiEntry::EMPTY,
            pairs: Vec::new(),
            correlation: None,
            texture: None,
        }
    }
}

/// Results of a run, in task order, with the wall time.
#[derive(Debug, Clone)]
pub struct RunResults {
    pub tiles: Vec<TileResult>,
    pub seconds: f64,
}

impl RunResults {
    /// The DSI of the run's correlate tasks (later tasks of the same tile win).
    pub fn dsi(&self, tiles_x: usize, tiles_y: usize) -> Dsi {
        let mut dsi = Dsi::new(tiles_x, tiles_y);
        for t in &self.tiles {
            if t.dsi.target.is_finite()
                && (t.tile_x as usize) < tiles_x
                && (t.tile_y as usize) < tiles_y
            {
                *dsi.at_mut(t.tile_x as usize, t.tile_y as usize) = t.dsi;
            }
        }
        dsi
    }

    /// The overlap-add of the run's texture tiles on a tiles_x × tiles_y grid (8 px a tile).
    pub fn texture(&self, tiles_x: usize, tiles_y: usize) -> RgbaImage {
        let tiles: Vec<_> = self
            .tiles
            .iter()
            .filter_map(|t| {
                t.texture
                    .as_deref()
                    .map(|tex| (t.tile_x as usize, t.tile_y as usize, tex))
            })
            .collect();
        texture::overlap_add(8 * tiles_x, 8 * tiles_y, &tiles)
    }
}

/// The software tile processor.
#[derive(Debug, Clone)]
pub struct SoftwareBackend {
    rig: Rig,
    rotations: Vec<Mat3>,
    config: ProcessorConfig,
    prepared: Prepared,
    kernels: Option<AberrationKernels>,
    /// The implementation of the pixel kernels.
    kernel_table: &'static Kernels,
}

/// Per-worker scratch, reused for every tile (no per-tile allocation).
struct Scratch {
    /// Every camera's colours of the current tile in quadrant form, scaled by the correlation
    /// gains ([`Prepared::gains`]).
    spectra: Vec<[Spectrum; 3]>,
    /// Window-weighted mean of each camera's colour, removed before the transform.
    means: Vec<[f32; 3]>,
    /// The cameras' tile centres.
    centres: Vec<TileCentre>,
    /// Unscaled colour components, only for textures.
    clts: Vec<[Clt; 3]>,
}

impl SoftwareBackend {
    pub fn new(rig: Rig, config: ProcessorConfig) -> SoftwareBackend {
        SoftwareBackend {
            rotations: rig.rotations(),
            prepared: Prepared::new(config.correlation),
            rig,
            config,
            kernels: None,
            kernel_table: Kernels::detect(),
        }
    }

    /// The same backend on another implementation of the pixel kernels (the default is
    /// [`Kernels::detect`]).
    pub fn with_kernel_table(mut self, kernel_table: &'static Kernels) -> SoftwareBackend {
        self.kernel_table = kernel_table;
        self
    }

    /// The implementation of the pixel kernels this backend runs.
    pub fn kernel_table(&self) -> &'static Kernels {
        self.kernel_table
    }

    /// Adds per-tile aberration kernels (identity when none).
    pub fn with_kernels(
        mut self,
        kernels: AberrationKernels,
    ) -> Result<SoftwareBackend, BackendError> {
        if kernels.cameras != self.rig.cameras.len() {
            return Err(BackendError::KernelCameras {
                got: kernels.cameras,
                cameras: self.rig.cameras.len(),
            });
        }
        self.kernels = Some(kernels);
        Ok(self)
    }

    /// The same backend with other correlation settings.
    pub fn with_correlation(&self, correlation: CorrelationConfig) -> SoftwareBackend {
        let mut b = self.clone();
        b.config.correlation = correlation;
        b.prepared = Prepared::new(correlation);
        b
    }

    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    pub fn config(&self) -> &ProcessorConfig {
        &self.config
    }

    /// Tiles across and down of the reference grid.
    pub fn grid(&self) -> (usize, usize) {
        tile_grid(self.rig.reference.width, self.rig.reference.height)
    }

    /// An empty task list for this backend's rig and grid.
    pub fn task_list(&self) -> Result<TaskList, TaskError> {
        let (tx, ty) = self.grid();
        TaskList::new(self.rig.cameras.len(), tx, ty)
    }

    fn check(&self, tasks: &TaskList, frames: &[Frame]) -> Result<(), BackendError> {
        let cameras = self.rig.cameras.len();
        if cameras > MAX_CAMERAS {
            return Err(BackendError::TooManyCameras {
                got: cameras,
                max: MAX_CAMERAS,
            });
        }
        if frames.len() != cameras {
            return Err(BackendError::ImageCount {
                got: frames.len(),
                cameras,
            });
        }
        let first = frames[0].kind;
        for (index, f) in frames.iter().enumerate() {
            if std::mem::discriminant(&f.kind) != std::mem::discriminant(&first) {
                return Err(BackendError::MixedKinds {
                    index,
                    kind: f.kind,
                    first,
                });
            }
        }
        let (tx, ty) = self.grid();
        tasks.check_against(cameras, tx, ty)?;
        Ok(())
    }

    /// Runs a task list over one frame per camera.
    pub fn run(&self, tasks: &TaskList, frames: &[Frame]) -> Result<RunResults, BackendError> {
        self.check(tasks, frames)?;
        let start = Instant::now();
        let mut results = vec![TileResult::default(); tasks.tasks.len()];
        let threads = match self.config.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        const CHUNK: usize = 64;
        if threads <= 1 || tasks.tasks.len() <= CHUNK {
            let mut scratch = self.scratch();
            self.kernel_table.run(TaskRun {
                backend: self,
                tasks: &tasks.tasks,
                frames,
                scratch: &mut scratch,
                out: &mut results,
            });
        } else {
            let (tx, rx) = crossbeam::channel::unbounded();
            for item in tasks.tasks.chunks(CHUNK).zip(results.chunks_mut(CHUNK)) {
                // The receiver lives until the scope ends, so sending cannot fail.
                let _ = tx.send(item);
            }
            drop(tx);
            crossbeam::scope(|scope| {
                for _ in 0..threads {
                    let rx = rx.clone();
                    scope.spawn(move |_| {
                        let mut scratch = self.scratch();
                        while let Ok((chunk, out)) = rx.recv() {
                            self.kernel_table.run(TaskRun {
                                backend: self,
                                tasks: chunk,
                                frames,
                                scratch: &mut scratch,
                                out,
                            });
                        }
                    });
                }
            })
            .unwrap_or_else(|_| unreachable_worker_panic());
        }
        Ok(RunResults {
            tiles: results,
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    fn scratch(&self) -> Scratch {
        let n = self.rig.cameras.len();
        Scratch {
            spectra: vec![[Spectrum::default(); 3]; n],
            means: vec![[0.0; 3]; n],
            centres: vec![TileCentre::default(); n],
            clts: vec![[Clt::default(); 3]; n],
        }
    }

    /// One task on lanes `V`.
    #[inline(always)]
    fn process_body<V: Simd8>(
        &self,
        task: &Task,
        frames: &[Frame],
        scratch: &mut Scratch,
    ) -> TileResult {
        let mut result = TileResult {
            tile_x: task.tile_x,
            tile_y: task.tile_y,
            ..TileResult::default()
        };
        let [cx, cy] = task.reference_centre();
        let centres = &mut scratch.centres;
        if !self
            .rig
            .tile_centres_into(&self.rotations, cx, cy, task.disparity as f64, centres)
        {
            return result; // behind a camera: nothing to measure
        }
        for (c, o) in centres.iter_mut().zip(&task.centres) {
            if o[0].is_finite() && o[1].is_finite() {
                c.centre = [o[0] as f64, o[1] as f64];
            }
        }
        let colours = self.transform_cameras::<V>(task, frames, scratch);
        let cameras = self.rig.cameras.len();
        if task.ops & ops::CORRELATE != 0 {
            let mut views: [&[Spectrum]; MAX_CAMERAS] = [&[]; MAX_CAMERAS];
            for (v, c) in views.iter_mut().zip(scratch.spectra.iter()) {
                *v = &c[..colours];
            }
            let mut scales = [1.0f32; 64];
            for (s, pair) in scales.iter_mut().zip(&self.rig.pairs) {
                *s = correlation::pair_scale(pair, &scratch.centres);
            }
            let corr = correlation::correlate_spectra::<V>(
                &self.prepared,
                &self.rig.pairs,
                &views[..cameras],
                &scales[..self.rig.pairs.len().min(64)],
                task.ops & ops::PER_PAIR != 0,
                task.ops & ops::KEEP_CORRELATION != 0,
            );
            result.dsi = DsiEntry {
                disparity: task.disparity + corr.residual,
                strength: corr.strength,
                disparity_h: task.disparity + corr.residual_h,
                strength_h: corr.strength_h,
                disparity_v: task.disparity + corr.residual_v,
                strength_v: corr.strength_v,
                target: task.disparity,
            };
            result.pairs = corr.pairs;
            for p in result.pairs.iter_mut() {
                p.x += task.disparity;
            }
            result.correlation = corr.tile;
        }
        if task.ops & ops::TEXTURE != 0 {
            // The texture works on the plain components: undo the quadrant form and the gains.
            let gains = self.prepared.gains(colours);
            for (clts, spectra) in scratch.clts.iter_mut().zip(&scratch.spectra) {
                for c in 0..colours {
                    clts[c] = mclt::components_of::<V>(&spectra[c], 0.5 / gains[c]);
                }
            }
            let mut views: [&[Clt]; MAX_CAMERAS] = [&[]; MAX_CAMERAS];
            for (v, c) in views.iter_mut().zip(scratch.clts.iter()) {
                *v = &c[..colours];
            }
            result.texture = Some(Box::new(texture::texture_tile(
                self.kernel_table,
                &self.config.texture,
                frames[0].kind,
                &views[..cameras],
                &scratch.means,
            )));
        }
        result
    }

    /// Transforms every camera's tile (centres in `scratch.centres`) into `scratch.spectra`;
    /// returns the number of colours.
    #[inline(always)]
    fn transform_cameras<V: Simd8>(
        &self,
        task: &Task,
        frames: &[Frame],
        scratch: &mut Scratch,
    ) -> usize {
        let mut colours = 1;
        let cams = frames
            .iter()
            .zip(&scratch.centres)
            .zip(scratch.spectra.iter_mut().zip(scratch.means.iter_mut()));
        for (cam, ((frame, tc), (out, means))) in cams.enumerate() {
            // Window of 16 pixels whose centre (x0 + 7.5) is nearest the tile centre.
            let fx = tc.centre[0] - 7.5;
            let fy = tc.centre[1] - 7.5;
            let (ix, iy) = (fx.round(), fy.round());
            let frac = [(fx - ix) as f32, (fy - iy) as f32];
            let (x0, y0) = (ix as i64 - frame.origin[0], iy as i64 - frame.origin[1]);
            colours = match frame.kind {
                FrameKind::Bayer(pattern) => {
                    let lat = frame.lattices(x0, y0);
                    let gains = self.prepared.gains(3);
                    *means =
                        mclt::bayer_spectra::<V>(&lat, pattern, [x0, y0], frac, gains, true, out);
                    3
                }
                FrameKind::Mono => {
                    let (wx, wy) = (mclt::sine_window(frac[0]), mclt::sine_window(frac[1]));
                    let mut t = frame.tile(0, x0, y0);
                    means[0] = remove_tile_mean(&mut t, &wx, &wy);
                    let clt = mclt::mclt_mono_lanes::<V>(&t, frac);
                    out[0] = mclt::quadrants_of::<V>(&clt, 1.0);
                    1
                }
                FrameKind::Rgb => {
                    let (wx, wy) = (mclt::sine_window(frac[0]), mclt::sine_window(frac[1]));
                    let gains = self.prepared.gains(3);
                    for (c, o) in out.iter_mut().enumerate() {
                        let mut t = frame.tile(c, x0, y0);
                        means[c] = remove_tile_mean(&mut t, &wx, &wy);
                        let clt = mclt::mclt_mono_lanes::<V>(&t, frac);
                        *o = mclt::quadrants_of::<V>(&clt, gains[c]);
                    }
                    3
                }
            };
            if let Some(k) = &self.kernels {
                for (c, o) in out.iter_mut().take(colours).enumerate() {
                    mclt::apply_kernel_quadrants::<V>(
                        o,
                        k.get(cam, task.tile_x as usize, task.tile_y as usize, c),
                    );
                }
            }
        }
        colours
    }
}

/// Tasks with their result slots and a worker's scratch: what one dispatch on the kernel
/// table's lanes processes (a chunk, or the whole list on one thread).
struct TaskRun<'a> {
    backend: &'a SoftwareBackend,
    tasks: &'a [Task],
    frames: &'a [Frame],
    scratch: &'a mut Scratch,
    out: &'a mut [TileResult],
}

impl LaneProgram for TaskRun<'_> {
    type Output = ();

    #[inline(always)]
    fn run<V: Simd8>(self) {
        for (task, slot) in self.tasks.iter().zip(self.out.iter_mut()) {
            *slot = self
                .backend
                .process_body::<V>(task, self.frames, self.scratch);
        }
    }
}

/// Removes the window-weighted mean of a tile and returns it. A tile's mean carries no
/// disparity but its windowed transform is the same in every camera: left in, it would "match"
/// at zero residual — a pull toward the probe, and confident strength on untextured tiles
/// (Bayer tiles do the same per lattice inside [`mclt::bayer_spectra`]).
#[inline(always)]
fn remove_tile_mean(t: &mut mclt::Tile16, wx: &[f32; 16], wy: &[f32; 16]) -> f32 {
    let (mut sw, mut sv) = (0.0f32, 0.0f32);
    for y in 0..16 {
        for x in 0..16 {
            let w = wy[y] * wx[x];
            sw += w;
            sv += w * t[y][x];
        }
    }
    let m = sv / sw;
    for v in t.iter_mut().flatten() {
        *v -= m;
    }
    m
}

#[cold]
fn unreachable_worker_panic() {
    // A worker can only panic on a bug (all inputs were validated); re-raise it.
    panic!("tile processor worker panicked");
}
