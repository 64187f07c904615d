//! Task lists: what the tile processor does for each tile — the binary format, a builder and
//! validation.
//!
//! ## Binary format (little-endian), version 1
//! Header, 24 bytes:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | `[u8; 8]` | magic `b"CAMDTASK"` |
//! | 8 | u16 | version = 1 |
//! | 10 | u16 | record size in bytes (`12`, or `12 + 8·cameras` with overrides) |
//! | 12 | u16 | cameras |
//! | 14 | u16 | flags: bit 0 = records carry per-camera centre overrides |
//! | 16 | u16 | tiles across of the reference grid |
//! | 18 | u16 | tiles down |
//! | 20 | u32 | number of records |
//!
//! Record: `u32` op bits ([`ops`]), `u16` tile x, `u16` tile y, `f32` target disparity (px);
//! then, with overrides, per camera `f32 x, f32 y` — the camera's tile centre in its own pixels,
//! NaN = computed from the rig geometry (Elphel's "NaN → regular grid").

use super::geometry::{tile_centre, tile_grid};

/// Operation bits of a task.
pub mod ops {
    /// Correlate the rig's pairs and produce a DSI entry.
    pub const CORRELATE: u32 = 1 << 0;
    /// Produce the combined RGBA texture tile.
    pub const TEXTURE: u32 = 1 << 1;
    /// Also locate each pair's own maximum (one more inverse transform per pair).
    pub const PER_PAIR: u32 = 1 << 2;
    /// Keep the combined 15×15 correlation tile in the result.
    pub const KEEP_CORRELATION: u32 = 1 << 3;
    /// All defined bits.
    pub const ALL: u32 = CORRELATE | TEXTURE | PER_PAIR | KEEP_CORRELATION;
}

const MAGIC: &[u8; 8] = b"CAMDTASK";
const VERSION: u16 = 1;
const HEADER_BYTES: usize = 24;
const BASE_RECORD_BYTES: usize = 12;

/// One tile task.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    pub ops: u32,
    pub tile_x: u16,
    pub tile_y: u16,
    pub disparity: f32,
    /// Per-camera centre overrides (camera pixels; NaN = from geometry); empty = none.
    pub centres: Vec<[f32; 2]>,
}

impl Task {
    /// Centre of the task's tile in the reference view.
    pub fn reference_centre(&self) -> [f64; 2] {
        tile_centre(self.tile_x as usize, self.tile_y as usize)
    }
}

/// A validated list of tasks over a reference grid.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskList {
    pub cameras: u16,
    pub tiles_x: u16,
    pub tiles_y: u16,
    pub tasks: Vec<Task>,
}

/// Why a task list was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TaskError {
    #[error("task list is {got} bytes, shorter than its {needed}-byte header")]
    TruncatedHeader { got: usize, needed: usize },
    #[error("not a task list (bad magic)")]
    BadMagic,
    #[error("unsupported task list version {0} (this build reads version 1)")]
    UnsupportedVersion(u16),
    #[error(
        "record size {got} does not match {expected} for {cameras} cameras with flags {flags:#x}"
    )]
    RecordSize {
        got: u16,
        expected: usize,
        cameras: u16,
        flags: u16,
    },
    #[error("unknown flag bits {0:#x}")]
    UnknownFlags(u16),
    #[error("task list declares {declared} records but holds {present} ({bytes} bytes of records)")]
    CountMismatch {
        declared: u32,
        present: usize,
        bytes: usize,
    },
    #[error("task {index}: unknown op bits {bits:#x}")]
    UnknownOps { index: usize, bits: u32 },
    #[error("task {index}: no operation requested")]
    NoOps { index: usize },
    #[error("task {index}: tile ({x}, {y}) outside the {tiles_x}×{tiles_y} grid")]
    TileOutOfBounds {
        index: usize,
        x: u16,
        y: u16,
        tiles_x: u16,
        tiles_y: u16,
    },
    #[error("task {index}: target disparity {value} is not finite")]
    BadDisparity { index: usize, value: f32 },
    #[error("task {index}: {got} centre overrides for {cameras} cameras")]
    OverrideCount {
        index: usize,
        got: usize,
        cameras: u16,
    },
    #[error("task list is for {list} cameras, the rig has {rig}")]
    CameraCount { list: u16, rig: usize },
    #[error(
        "task list grid {list_x}×{list_y} does not match the {rig_x}×{rig_y} grid of the images"
    )]
    GridMismatch {
        list_x: u16,
        list_y: u16,
        rig_x: usize,
        rig_y: usize,
    },
    #[error("too many tasks or tiles for the format ({0})")]
    TooLarge(String),
}

impl TaskList {
    /// An empty list for a grid.
    pub fn new(cameras: usize, tiles_x: usize, tiles_y: usize) -> Result<TaskList, TaskError> {
        let narrow = |v: usize, what: &str| {
            u16::try_from(v).map_err(|_| TaskError::TooLarge(format!("{what} = {v}")))
        };
        Ok(TaskList {
            cameras: narrow(cameras, "cameras")?,
            tiles_x: narrow(tiles_x, "tiles across")?,
            tiles_y: narrow(tiles_y, "tiles down")?,
            tasks: Vec::new(),
        })
    }

    /// An empty list for the reference grid of an image size.
    pub fn for_image(cameras: usize, width: u32, height: u32) -> Result<TaskList, TaskError> {
        let (tx, ty) = tile_grid(width, height);
        TaskList::new(cameras, tx, ty)
    }

    /// Appends a task (validated).
    pub fn push(&mut self, task: Task) -> Result<(), TaskError> {
        self.check_task(self.tasks.len(), &task)?;
        self.tasks.push(task);
        Ok(())
    }

    /// Appends one task per tile of the rectangle `[x0, x1) × [y0, y1)` at one disparity.
    pub fn push_rect(
        &mut self,
        ops: u32,
        x: std::ops::Range<u16>,
        y: std::ops::Range<u16>,
        disparity: f32,
    ) -> Result<(), TaskError> {
        for ty in y {
            for tx in x.clone() {
                self.push(Task {
                    ops,
                    tile_x: tx,
                    tile_y: ty,
                    disparity,
                    centres: Vec::new(),
                })?;
            }
        }
        Ok(())
    }

    /// Every tile of the grid at one disparity.
    pub fn full(
        cameras: usize,
        tiles_x: usize,
        tiles_y: usize,
        ops: u32,
        disparity: f32,
    ) -> Result<TaskList, TaskError> {
        let mut list = TaskList::new(cameras, tiles_x, tiles_y)?;
        list.tasks.reserve(tiles_x * tiles_y);
        let (x, y) = (list.tiles_x, list.tiles_y);
        list.push_rect(ops, 0..x, 0..y, disparity)?;
        Ok(list)
    }

    fn check_task(&self, index: usize, t: &Task) -> Result<(), TaskError> {
        if t.ops & !ops::ALL != 0 {
            return Err(TaskError::UnknownOps {
                index,
                bits: t.ops & !ops::ALL,
            });
        }
        if t.ops == 0 {
            return Err(TaskError::NoOps { index });
        }
        if t.tile_x >= self.tiles_x || t.tile_y >= self.tiles_y {
            return Err(TaskError::TileOutOfBounds {
                index,
                x: t.tile_x,
                y: t.tile_y,
                tiles_x: self.tiles_x,
                tiles_y: self.tiles_y,
            });
        }
        if !t.disparity.is_finite() {
            return Err(TaskError::BadDisparity {
                index,
                value: t.disparity,
            });
        }
        if !t.centres.is_empty() && t.centres.len() != self.cameras as usize {
            return Err(TaskError::OverrideCount {
                index,
                got: t.centres.len(),
                cameras: self.cameras,
            });
        }
        Ok(())
    }

    /// Checks the list against a rig and the images' grid.
    pub fn check_against(
        &self,
        cameras: usize,
        tiles_x: usize,
        tiles_y: usize,
    ) -> Result<(), TaskError> {
        if self.cameras as usize != cameras {
            return Err(TaskError::CameraCount {
                list: self.cameras,
                rig: cameras,
            });
        }
        if self.tiles_x as usize != tiles_x || self.tiles_y as usize != tiles_y {
            return Err(TaskError::GridMismatch {
                list_x: self.tiles_x,
                list_y: self.tiles_y,
                rig_x: tiles_x,
                rig_y: tiles_y,
            });
        }
        Ok(())
    }

    fn has_overrides(&self) -> bool {
        self.tasks.iter().any(|t| !t.centres.is_empty())
    }

    /// Serialises to the binary format.
    pub fn to_bytes(&self) -> Result<Vec<u8>, TaskError> {
        let overrides = self.has_overrides();
        let record = BASE_RECORD_BYTES
            + if overrides {
                8 * self.cameras as usize
            } else {
                0
            };
        let count = u32::try_from(self.tasks.len())
            .map_err(|_| TaskError::TooLarge(format!("{} tasks", self.tasks.len())))?;
        let record_u16 = u16::try_from(record)
            .map_err(|_| TaskError::TooLarge(format!("record of {record} bytes")))?;
        let mut out = Vec::with_capacity(HEADER_BYTES + record * self.tasks.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&record_u16.to_le_bytes());
        out.extend_from_slice(&self.cameras.to_le_bytes());
        out.extend_from_slice(&(overrides as u16).to_le_bytes());
        out.extend_from_slice(&self.tiles_x.to_le_bytes());
        out.extend_from_slice(&self.tiles_y.to_le_bytes());
        out.extend_from_slice(&count.to_le_bytes());
        for t in &self.tasks {
            out.extend_from_slice(&t.ops.to_le_bytes());
            out.extend_from_slice(&t.tile_x.to_le_bytes());
            out.extend_from_slice(&t.tile_y.to_le_bytes());
            out.extend_from_slice(&t.disparity.to_le_bytes());
            if overrides {
                for c in 0..self.cameras as usize {
                    let xy = t.centres.get(c).copied().unwrap_or([f32::NAN; 2]);
                    out.extend_from_slice(&xy[0].to_le_bytes());
                    out.extend_from_slice(&xy[1].to_le_bytes());
                }
            }
        }
        Ok(out)
    }

    /// Parses and validates the binary format.
    pub fn from_bytes(bytes: &[u8]) -> Result<TaskList, TaskError> {
        if bytes.len() < HEADER_BYTES {
            return Err(TaskError::TruncatedHeader {
                got: bytes.len(),
                needed: HEADER_BYTES,
            });
        }
        if &bytes[0..8] != MAGIC {
            return Err(TaskError::BadMagic);
        }
        let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]);
        let u32_at =
            |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let version = u16_at(8);
        if version != VERSION {
            return Err(TaskError::UnsupportedVersion(version));
        }
        let (record, cameras, flags) = (u16_at(10), u16_at(12), u16_at(14));
        if flags & !1 != 0 {
            return Err(TaskError::UnknownFlags(flags & !1));
        }
        let overrides = flags & 1 != 0;
        let expected = BASE_RECORD_BYTES + if overrides { 8 * cameras as usize } else { 0 };
        if record as usize != expected {
            return Err(TaskError::RecordSize {
                got: record,
                expected,
                cameras,
                flags,
            });
        }
        let (tiles_x, tiles_y, declared) = (u16_at(16), u16_at(18), u32_at(20));
        let body = &bytes[HEADER_BYTES..];
        if body.len() % expected != 0 || body.len() / expected != declared as usize {
            return Err(TaskError::CountMismatch {
                declared,
                present: body.len() / expected,
                bytes: body.len(),
            });
        }
        let mut list = TaskList {
            cameras,
            tiles_x,
            tiles_y,
            tasks: Vec::with_capacity(declared as usize),
        };
        for rec in body.chunks_exact(expected) {
            let f32_at =
                |o: usize| f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
            let centres = if overrides {
                (0..cameras as usize)
                    .map(|c| [f32_at(12 + 8 * c), f32_at(16 + 8 * c)])
                    .collect()
            } else {
                Vec::new()
            };
            list.push(Task {
                ops: u32::from_le_bytes([rec[0], rec[1], rec[2], rec[3]]),
                tile_x: u16::from_le_bytes([rec[4], rec[5]]),
                tile_y: u16::from_le_bytes([rec[6], rec[7]]),
                disparity: f32_at(8),
                centres,
            })?;
        }
        Ok(list)
    }
}
