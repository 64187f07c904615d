//! Linux UIO: device maps and interrupts.
//!
//! A UIO device `/dev/uioN` exposes its memory regions as maps: map `k` is mmapped at file
//! offset `k × page size`, with its size (and its start inside the first page) in
//! `/sys/class/uio/uioN/maps/mapK/{size,offset,addr,name}`. Interrupts: a blocking 4-byte read
//! returns the interrupt count; writing a 32-bit 1 re-enables the interrupt.

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use mio::unix::SourceFd;
use mio::{Events, Interest, Poll, Token};
use thiserror::Error;

use super::irq::{
    CountTracker, Doorbell, InterruptController, InterruptSource, IrqError, IrqEvent, IrqKind,
};
use super::mmio::{MapError, Mapping, page_size};

#[derive(Debug, Error)]
pub enum UioError {
    #[error("UIO device {0} does not exist")]
    Missing(PathBuf),
    #[error("UIO device {dev}: cannot read {attr}: {source}")]
    Sysfs {
        dev: PathBuf,
        attr: PathBuf,
        source: io::Error,
    },
    #[error("UIO device {dev}: attribute {attr} has unparsable value '{value}'")]
    BadAttribute {
        dev: PathBuf,
        attr: PathBuf,
        value: String,
    },
    #[error(transparent)]
    Map(#[from] MapError),
}

/// Geometry of one UIO map, as sysfs describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UioMapInfo {
    pub index: usize,
    pub name: String,
    pub addr: u64,
    pub size: usize,
    /// Start of the region inside its first page.
    pub offset: usize,
}

#[derive(Debug, Clone)]
pub struct UioDevice {
    dev: PathBuf,
    sysfs: PathBuf,
}

fn parse_number(text: &str) -> Option<u64> {
    let text = text.trim();
    match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(hex) => u64::from_str_radix(hex, 16).ok(),
        None => text.parse().ok(),
    }
}

impl UioDevice {
    /// `/dev/uioN` with its attributes under `/sys/class/uio/uioN`.
    pub fn open(dev: &Path) -> Result<Self, UioError> {
        let name = dev
            .file_name()
            .ok_or_else(|| UioError::Missing(dev.to_path_buf()))?;
        Self::with_sysfs(dev, &Path::new("/sys/class/uio").join(name))
    }

    /// A device whose sysfs directory is elsewhere (tests use a temporary tree).
    pub fn with_sysfs(dev: &Path, sysfs: &Path) -> Result<Self, UioError> {
        if !dev.exists() {
            return Err(UioError::Missing(dev.to_path_buf()));
        }
        Ok(UioDevice {
            dev: dev.to_path_buf(),
            sysfs: sysfs.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.dev
    }

    fn attr(&self, rel: &Path) -> Result<String, UioError> {
        let attr = self.sysfs.join(rel);
        fs::read_to_string(&attr)
            .map(|s| s.trim().to_string())
            .map_err(|source| UioError::Sysfs {
                dev: self.dev.clone(),
                attr,
                source,
            })
    }

    fn number_attr(&self, rel: &Path) -> Result<u64, UioError> {
        let value = self.attr(rel)?;
        parse_number(&value).ok_or_else(|| UioError::BadAttribute {
            dev: self.dev.clone(),
            attr: self.sysfs.join(rel),
            value,
        })
    }

    /// The driver name the device tree gave the device (`/sys/class/uio/uioN/name`).
    pub fn name(&self) -> Result<String, UioError> {
        self.attr(Path::new("name"))
    }

    pub fn map_info(&self, index: usize) -> Result<UioMapInfo, UioError> {
        let dir = PathBuf::from(format!("maps/map{index}"));
        let size = self.number_attr(&dir.join("size"))? as usize;
        // Older kernels have no offset attribute: the map then starts on its page.
        let offset = match self.number_attr(&dir.join("offset")) {
            Ok(offset) => offset as usize,
            Err(UioError::Sysfs { .. }) => 0,
            Err(e) => return Err(e),
        };
        let addr = self.number_attr(&dir.join("addr")).unwrap_or(0);
        let name = self.attr(&dir.join("name")).unwrap_or_default();
        Ok(UioMapInfo {
            index,
            name,
            addr,
            size,
            offset,
        })
    }

    /// Maps UIO map `index` (file offset `index × page size`, size from sysfs).
    pub fn map(&self, index: usize) -> Result<Mapping, UioError> {
        let info = self.map_info(index)?;
        let file_offset = (index * page_size() + info.offset) as u64;
        Ok(Mapping::open(&self.dev, file_offset, info.size, false)?)
    }
}

/// Interrupts from one UIO device per line, waited on together with one `poll` (with an
/// eventfd for the doorbell).
pub struct UioInterrupts {
    kinds: Vec<IrqKind>,
    files: Vec<File>,
    paths: Vec<String>,
    tracker: CountTracker,
    poll: Poll,
    events: Events,
    doorbell: Arc<UioDoorbell>,
}

/// The poll token of the doorbell (no line has it).
const DOORBELL: Token = Token(usize::MAX);

/// An eventfd in the interrupt poll set: ringing is one `write(2)`.
struct UioDoorbell(mio::Waker);

impl Doorbell for UioDoorbell {
    fn ring(&self) {
        // Fails only if the eventfd's counter would overflow: then it is ringing already.
        let _ = self.0.wake();
    }
}

impl UioInterrupts {
    /// Opens the device files (read + write: writing 1 re-enables the interrupt).
    pub fn open(lines: &[(IrqKind, PathBuf)]) -> Result<Self, IrqError> {
        let mut files = Vec::with_capacity(lines.len());
        for (_, path) in lines {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .open(path)
                .map_err(|source| IrqError::Io {
                    path: path.display().to_string(),
                    source,
                })?;
            files.push(file);
        }
        let paths = lines.iter().map(|(_, p)| p.display().to_string()).collect();
        Self::from_files(lines.iter().map(|(k, _)| *k).collect(), files, paths)
    }

    /// Builds a source over already-open files (anything that behaves like a UIO fd).
    pub fn from_files(
        kinds: Vec<IrqKind>,
        files: Vec<File>,
        paths: Vec<String>,
    ) -> Result<Self, IrqError> {
        let io_err = |path: &str, source| IrqError::Io {
            path: path.to_string(),
            source,
        };
        let poll = Poll::new().map_err(|e| io_err("poll", e))?;
        for (line, file) in files.iter().enumerate() {
            let fd = file.as_raw_fd();
            // Non-blocking reads: a spurious poll wake-up must not block the frame thread.
            let flags = nix::fcntl::fcntl(file, nix::fcntl::FcntlArg::F_GETFL)
                .map_err(|e| io_err(&paths[line], e.into()))?;
            let flags =
                nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
            nix::fcntl::fcntl(file, nix::fcntl::FcntlArg::F_SETFL(flags))
                .map_err(|e| io_err(&paths[line], e.into()))?;
            poll.registry()
                .register(&mut SourceFd(&fd), Token(line), Interest::READABLE)
                .map_err(|e| io_err(&paths[line], e))?;
        }
        let doorbell = mio::Waker::new(poll.registry(), DOORBELL)
            .map_err(|e| io_err("doorbell eventfd", e))?;
        let mut source = UioInterrupts {
            tracker: CountTracker::new(kinds.len()),
            kinds,
            files,
            paths,
            poll,
            events: Events::with_capacity(16),
            doorbell: Arc::new(UioDoorbell(doorbell)),
        };
        for line in 0..source.files.len() {
            source.enable(line)?;
        }
        Ok(source)
    }

    fn enable(&mut self, line: usize) -> Result<(), IrqError> {
        self.files[line]
            .write_all(&1u32.to_ne_bytes())
            .map_err(|source| IrqError::Io {
                path: self.paths[line].clone(),
                source,
            })
    }

    /// Reads the count of a readable line; `None` if nothing was there after all.
    fn read_count(&mut self, line: usize) -> Result<Option<u32>, IrqError> {
        let mut bytes = [0u8; 4];
        match self.files[line].read(&mut bytes) {
            Ok(4) => Ok(Some(u32::from_ne_bytes(bytes))),
            Ok(0) => Err(IrqError::Closed),
            Ok(n) => Err(IrqError::Io {
                path: self.paths[line].clone(),
                source: io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("short read of {n} bytes"),
                ),
            }),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(None),
            Err(source) => Err(IrqError::Io {
                path: self.paths[line].clone(),
                source,
            }),
        }
    }
}

impl InterruptSource for UioInterrupts {
    fn lines(&self) -> &[IrqKind] {
        &self.kinds
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<IrqEvent>) -> Result<usize, IrqError> {
        match self.poll.poll(&mut self.events, Some(timeout)) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => return Ok(0),
            Err(source) => {
                return Err(IrqError::Io {
                    path: "poll".into(),
                    source,
                });
            }
        }
        // Which lines are ready, without allocating: a bit per line (at most 64 lines).
        let ready = self
            .events
            .iter()
            .filter(|e| e.token() != DOORBELL && e.token().0 < 64)
            .fold(0u64, |bits, e| bits | 1 << e.token().0);
        let before = out.len();
        let lines = (0..self.files.len()).filter(|line| ready & (1 << line) != 0);
        for line in lines {
            if let Some(count) = self.read_count(line)? {
                self.enable(line)?;
                if let Some(missed) = self.tracker.observe(line, count) {
                    out.push(IrqEvent {
                        line,
                        kind: self.kinds[line],
                        count,
                        missed,
                    });
                }
            }
        }
        Ok(out.len() - before)
    }

    fn doorbell(&self) -> Arc<dyn Doorbell> {
        self.doorbell.clone()
    }
}

/// Interrupt lines of the camera: which `/dev/uioN` signals which event (from the config).
#[derive(Debug, Clone, Default)]
pub struct UioInterruptController {
    pub devices: HashMap<IrqKind, PathBuf>,
}

impl InterruptController for UioInterruptController {
    fn open(&self, kinds: &[IrqKind]) -> Result<Box<dyn InterruptSource>, IrqError> {
        let lines = kinds
            .iter()
            .map(|kind| {
                self.devices
                    .get(kind)
                    .map(|path| (*kind, path.clone()))
                    .ok_or(IrqError::NotConfigured(*kind))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Box::new(UioInterrupts::open(&lines)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixStream;

    /// A fake UIO device: a temporary file for the memory, a sysfs tree with two maps.
    fn fake_uio() -> (tempfile::TempDir, PathBuf, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let dev = dir.path().join("uio3");
        let page = page_size();
        let mut contents = vec![0u8; 3 * page];
        for (i, byte) in contents.iter_mut().enumerate() {
            *byte = (i / 4) as u8;
        }
        fs::write(&dev, &contents).unwrap();
        let sysfs = dir.path().join("sys/uio3");
        for (index, size, offset, name) in [(0, 0x100, 0, "regs"), (1, 0x80, 0x40, "circbuf")] {
            let map = sysfs.join(format!("maps/map{index}"));
            fs::create_dir_all(&map).unwrap();
            fs::write(map.join("size"), format!("{size:#x}\n")).unwrap();
            fs::write(map.join("offset"), format!("{offset:#x}\n")).unwrap();
            fs::write(map.join("addr"), "0x40000000\n").unwrap();
            fs::write(map.join("name"), format!("{name}\n")).unwrap();
        }
        fs::write(sysfs.join("name"), "x393\n").unwrap();
        (dir, dev, sysfs)
    }

    #[test]
    fn maps_by_index_with_sysfs_geometry() {
        let (_dir, dev, sysfs) = fake_uio();
        let uio = UioDevice::with_sysfs(&dev, &sysfs).unwrap();
        assert_eq!(uio.name().unwrap(), "x393");
        let info = uio.map_info(1).unwrap();
        assert_eq!(
            (info.size, info.offset, info.name.as_str()),
            (0x80, 0x40, "circbuf")
        );
        let regs = uio.map(0).unwrap();
        assert_eq!(regs.len(), 0x100);
        // Word k of map 0 holds bytes (k, k, k, k) by construction of the fake device.
        assert_eq!(regs.load32(8), u32::from_ne_bytes([2; 4]));
        // Map 1 lives one page further and starts 0x40 into it.
        let buf = uio.map(1).unwrap();
        let expected = ((page_size() + 0x40) / 4) as u8;
        assert_eq!(buf.load32(0), u32::from_ne_bytes([expected; 4]));
    }

    #[test]
    fn missing_map_and_device_are_typed_errors() {
        let (_dir, dev, sysfs) = fake_uio();
        let uio = UioDevice::with_sysfs(&dev, &sysfs).unwrap();
        assert!(matches!(uio.map(5), Err(UioError::Sysfs { .. })));
        fs::write(sysfs.join("maps/map0/size"), "lots\n").unwrap();
        assert!(matches!(uio.map(0), Err(UioError::BadAttribute { .. })));
        assert!(matches!(
            UioDevice::open(Path::new("/dev/uio-does-not-exist")),
            Err(UioError::Missing(_))
        ));
    }

    #[test]
    fn interrupt_counts_enable_and_missed() {
        // A socket pair behaves like a UIO fd: readable 4-byte counts, writable re-enables.
        let (device_side, camd_side) = UnixStream::pair().unwrap();
        let file = File::from(std::os::fd::OwnedFd::from(camd_side));
        let mut source =
            UioInterrupts::from_files(vec![IrqKind::FrameSync(2)], vec![file], vec!["fake".into()])
                .unwrap();
        let mut device = device_side;
        let mut enable = [0u8; 4];
        device.read_exact(&mut enable).unwrap();
        assert_eq!(u32::from_ne_bytes(enable), 1, "enabled on open");

        let mut events = Vec::new();
        assert_eq!(
            source.wait(Duration::from_millis(10), &mut events).unwrap(),
            0
        );

        device.write_all(&5u32.to_ne_bytes()).unwrap();
        assert_eq!(source.wait(Duration::from_secs(5), &mut events).unwrap(), 1);
        assert_eq!(events[0].kind, IrqKind::FrameSync(2));
        assert_eq!((events[0].count, events[0].missed), (5, 0));
        device.read_exact(&mut enable).unwrap();
        assert_eq!(
            u32::from_ne_bytes(enable),
            1,
            "re-enabled after each interrupt"
        );

        device.write_all(&9u32.to_ne_bytes()).unwrap();
        events.clear();
        source.wait(Duration::from_secs(5), &mut events).unwrap();
        assert_eq!((events[0].count, events[0].missed), (9, 3));
    }

    #[test]
    fn controller_reports_unconfigured_lines() {
        let controller = UioInterruptController::default();
        assert!(matches!(
            controller.open(&[IrqKind::TileProcessor]),
            Err(IrqError::NotConfigured(IrqKind::TileProcessor))
        ));
    }
}
