//! Hardware access — the only code in camd that touches the camera's FPGA.
//!
//! It owns the register-bus abstraction ([`bus`]), the real backend over memory-mapped device
//! files ([`mmio`], [`uio`]), interrupt sources ([`irq`]), raw shared buffers ([`buffer`]) and the
//! facts both sides of the bus agree on ([`regmap`], [`mt9p006`]), and a recording tap on the
//! bus ([`tap`]). It knows nothing of camd's drivers and nothing of the simulator: `main`
//! decides whether a [`Hardware`] comes from [`open`] (the camera) or from `sim::Simulator`
//! (everywhere else); drivers cannot tell.

pub mod buffer;
pub mod bus;
pub mod cmprs;
pub mod framemem;
pub mod irq;
pub mod mmio;
pub mod mt9p006;
pub mod regmap;
pub mod tap;
pub mod uio;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use buffer::SharedBuffer;
pub use bus::{BusError, Region, RegisterBackend};
pub use irq::{InterruptController, InterruptSource, IrqError, IrqEvent, IrqKind};

/// Which backend a [`Hardware`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Sim,
    Hw,
}

impl BackendKind {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Sim => "sim",
            BackendKind::Hw => "hw",
        }
    }
}

/// Everything camd's drivers get to work with.
#[derive(Clone)]
pub struct Hardware {
    pub kind: BackendKind,
    /// The FPGA register window (MAXI0).
    pub regs: Region,
    /// Per-port circular image buffers (64 MiB each on the camera).
    pub circbuf: Vec<SharedBuffer>,
    /// Per-port histogram DMA areas (16 frames × 4 KiB, layout in [`cmprs`]); empty if none.
    pub histograms: Vec<SharedBuffer>,
    /// Tile-processor memory, if the bitstream has one.
    pub tile_mem: Option<SharedBuffer>,
    pub interrupts: Arc<dyn InterruptController>,
}

/// Where a region of device memory comes from on the camera.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MapSource {
    /// Map `map` of a UIO device (`/dev/uioN`), geometry from sysfs.
    Uio { device: PathBuf, map: usize },
    /// A physical range through `/dev/mem` (opened `O_SYNC`).
    DevMem {
        path: PathBuf,
        phys: u64,
        len: usize,
    },
}

/// How to find the camera's hardware (from the `[hw]` config section).
#[derive(Debug, Clone, Default)]
pub struct HwDescription {
    pub regs: Option<MapSource>,
    pub circbuf: Vec<MapSource>,
    pub histograms: Vec<MapSource>,
    pub tile_mem: Option<MapSource>,
    pub interrupts: HashMap<IrqKind, PathBuf>,
}

#[derive(Debug, Error)]
pub enum HwError {
    #[error("no FPGA register window is configured ([hw] regs)")]
    NoRegisters,
    #[error("region '{region}': {source}")]
    Uio {
        region: String,
        source: uio::UioError,
    },
    #[error("region '{region}': {source}")]
    Map {
        region: String,
        source: mmio::MapError,
    },
    #[error("interrupt device {0} does not exist")]
    MissingIrq(PathBuf),
}

fn open_mapping(region: &str, source: &MapSource) -> Result<mmio::Mapping, HwError> {
    match source {
        MapSource::Uio { device, map } => uio::UioDevice::open(device)
            .and_then(|dev| dev.map(*map))
            .map_err(|source| HwError::Uio {
                region: region.to_string(),
                source,
            }),
        MapSource::DevMem { path, phys, len } => {
            mmio::map_devmem(path, *phys, *len).map_err(|source| HwError::Map {
                region: region.to_string(),
                source,
            })
        }
    }
}

/// Opens the camera's hardware as described.
pub fn open(desc: &HwDescription) -> Result<Hardware, HwError> {
    let regs_source = desc.regs.as_ref().ok_or(HwError::NoRegisters)?;
    let regs = open_mapping("regs", regs_source)?;
    let regs = Region::new("regs", Arc::new(mmio::MmioRegisters::new(regs)));
    let circbuf = desc
        .circbuf
        .iter()
        .enumerate()
        .map(|(port, source)| {
            let name = format!("circbuf{port}");
            open_mapping(&name, source).map(|m| SharedBuffer::new(&name, m))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let histograms = desc
        .histograms
        .iter()
        .enumerate()
        .map(|(port, source)| {
            let name = format!("histograms{port}");
            open_mapping(&name, source).map(|m| SharedBuffer::new(&name, m))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let tile_mem = desc
        .tile_mem
        .as_ref()
        .map(|source| open_mapping("tile_mem", source).map(|m| SharedBuffer::new("tile_mem", m)))
        .transpose()?;
    // Interrupt devices are opened by whoever waits on them; check they exist now so that a
    // wrong config fails at start-up, not at the first frame.
    if let Some(missing) = desc.interrupts.values().find(|p| !p.exists()) {
        return Err(HwError::MissingIrq(missing.clone()));
    }
    Ok(Hardware {
        kind: BackendKind::Hw,
        regs,
        circbuf,
        histograms,
        tile_mem,
        interrupts: Arc::new(uio::UioInterruptController {
            devices: desc.interrupts.clone(),
        }),
    })
}
