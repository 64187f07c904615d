//! A register backend that passes every access on to another backend and keeps a record of
//! it, in order: the bus analyser's view of what camd's drivers do. The co-simulation against
//! Elphel's RTL replays such a record on the RTL's command bus; on the camera it can show what
//! a driver wrote without changing what reaches the FPGA.

use std::sync::{Arc, Mutex};

use super::bus::RegisterBackend;

/// One access as the bus saw it (word addresses, as x393's register maps are written).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    Write { word: u32, value: u32 },
    Read { word: u32, value: u32 },
}

/// Records the accesses that go through it to `inner`.
pub struct BusTap {
    inner: Arc<dyn RegisterBackend>,
    log: Mutex<Vec<Access>>,
}

impl BusTap {
    pub fn new(inner: Arc<dyn RegisterBackend>) -> Self {
        BusTap {
            inner,
            log: Mutex::new(Vec::new()),
        }
    }

    fn log(&self) -> std::sync::MutexGuard<'_, Vec<Access>> {
        // The record is a list of whole entries: consistent after any panic.
        self.log.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The accesses since the last call, oldest first.
    pub fn take(&self) -> Vec<Access> {
        std::mem::take(&mut *self.log())
    }
}

impl RegisterBackend for BusTap {
    fn len(&self) -> usize {
        self.inner.len()
    }

    fn read32(&self, offset: usize) -> u32 {
        let value = self.inner.read32(offset);
        let word = (offset / 4) as u32;
        self.log().push(Access::Read { word, value });
        value
    }

    fn write32(&self, offset: usize, value: u32) {
        self.inner.write32(offset, value);
        let word = (offset / 4) as u32;
        self.log().push(Access::Write { word, value });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::bus::Region;

    struct Ram(Mutex<Vec<u32>>);
    impl RegisterBackend for Ram {
        fn len(&self) -> usize {
            16
        }
        fn read32(&self, offset: usize) -> u32 {
            self.0.lock().unwrap()[offset / 4]
        }
        fn write32(&self, offset: usize, value: u32) {
            self.0.lock().unwrap()[offset / 4] = value;
        }
    }

    #[test]
    fn records_accesses_in_order_and_passes_them_on() {
        let ram = Arc::new(Ram(Mutex::new(vec![0; 4])));
        let tap = Arc::new(BusTap::new(ram.clone()));
        let region = Region::new("tapped", tap.clone());
        region.write_word(2, 7).unwrap();
        assert_eq!(region.read_word(2).unwrap(), 7);
        assert_eq!(ram.0.lock().unwrap()[2], 7);
        assert_eq!(
            tap.take(),
            [
                Access::Write { word: 2, value: 7 },
                Access::Read { word: 2, value: 7 }
            ]
        );
        assert!(tap.take().is_empty());
    }
}
