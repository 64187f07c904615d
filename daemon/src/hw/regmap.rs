//! The FPGA register map that camd's drivers and the simulated FPGA share.
//!
//! Addresses are 32-bit *word* addresses in the MAXI0 window (physical 0x4000_0000 on the
//! Zynq); byte offset = word × 4. The layout follows Elphel's x393 bitstream wherever the
//! public x393 sources give it (block bases, command-sequencer and I²C-sequencer addressing,
//! the command = address-then-data protocol, control-word bits); where the sim needs something
//! the public facts do not pin down, or where camd departs on purpose, the constant is in the
//! `ext` block and docs/registers.md says why. Encodings that both sides must agree on (I²C
//! table entries, I²C data words, status words) live here as pure functions.

/// Sensor ports of the x393.
pub const PORTS: usize = 4;
/// Physical base of the register window on the Zynq (MAXI0).
pub const REGS_PHYS_BASE: u64 = 0x4000_0000;
/// Size of the register window in bytes (14-bit word addresses).
pub const REGS_BYTES: usize = 0x4000 * 4;
/// Register (word) addresses are 14 bits wide: what a sequencer command can target.
pub const WORD_ADDR_BITS: u32 = 14;
pub const WORD_ADDR_MASK: u32 = (1 << WORD_ADDR_BITS) - 1;

/// Pages of both sequencers: absolute frame modulo 16.
pub const SEQ_PAGES: u32 = 16;
/// The RAM words of a sequencer page: x393's write pointer per page is 6 bits.
pub const SEQ_PAGE_WORDS: usize = 64;
/// Commands (I²C: words) a page holds: one less than its RAM, because the 6-bit write pointer
/// wraps at 64 and a page with 64 entries looks empty to the reader (x393 RTL).
pub const SEQ_SLOTS: usize = SEQ_PAGE_WORDS - 1;
/// Farthest relative page (+14): +15 would alias the page of the frame just passed.
pub const SEQ_MAX_AHEAD: u32 = 14;

/// Sensor channel block (x393 `SENSOR_GROUP_ADDR` 0x400 + 0x40 per port).
pub mod sensor {
    pub const fn base(port: usize) -> u32 {
        0x400 + 0x40 * port as u32
    }
    /// Sensor channel mode (acquisition to memory): bit 0 enable, bit 1 histograms on.
    pub const MODE: u32 = 0x00;
    pub const MODE_ENABLE: u32 = 1 << 0;
    pub const MODE_HIST: u32 = 1 << 1;
    /// I²C sequencer control and table writes (x393 `x393_sensi2c_ctrl`), see [`super::i2c`].
    pub const I2C_CTRL: u32 = 0x02;
    /// I²C status control (x393 `SENSI2C_STATUS`, the word after `I2C_CTRL`): `[7:6]` mode;
    /// x393 sends no status updates until it is written.
    pub const I2C_STATUS_CTRL: u32 = 0x03;
    /// I²C absolute pages 0..15 (x393 `SENSI2C_ABS_RADDR` = 0x10).
    pub const I2C_ABS: u32 = 0x10;
    /// I²C relative pages: +0 = ASAP .. +14 (x393 `SENSI2C_REL_RADDR` = 0x20).
    pub const I2C_REL: u32 = 0x20;
    /// Histogram window 0: left/top (x393 0x10c0 byte), then width-1/height-1.
    pub const HIST_LT0: u32 = 0x30;
    pub const HIST_WH0: u32 = 0x31;
    /// Gamma module control (x393 0x10e0 byte).
    pub const GAMMA_CTRL: u32 = 0x38;
}

/// Compressor channel block (x393 0x600 + 0x10 per channel). Write-only, like x393's; what the
/// compressor did is read back in the status block ([`super::status::cmprs`] and neighbours).
/// The compressor acts on the values in effect at each frame's sync (so a command-sequencer
/// write for frame F, executed at F's sync, governs frame F). docs/registers.md, "Compressor
/// and circular buffer", has the table.
pub mod cmprs {
    pub use crate::hw::cmprs::ColorMode;

    pub const fn base(port: usize) -> u32 {
        0x600 + 0x10 * port as u32
    }
    /// Run mode in bits [1:0], see [`RunMode`].
    pub const CONTROL: u32 = 0x00;
    pub const STATUS_CTRL: u32 = 0x01;
    /// Frame format, see [`Format`] (camd layout).
    pub const FORMAT: u32 = 0x02;
    pub const COLOR_SAT: u32 = 0x03;
    pub const CORING: u32 = 0x04;
    /// Interrupt control: 1 clear, 2 disable, 3 enable (x393).
    pub const INTERRUPTS: u32 = 0x05;
    /// Table memory (quantisation, Huffman) in x393. camd's compressor derives its tables from
    /// the quality in [`FORMAT`] (the same function the reader uses), so these are ignored.
    pub const TABLES_DATA: u32 = 0x06;
    pub const TABLES_ADDR: u32 = 0x07;

    pub const IRQ_CLEAR: u32 = 1;
    pub const IRQ_DISABLE: u32 = 2;
    pub const IRQ_ENABLE: u32 = 3;

    /// Compressor run mode (CONTROL bits 1:0), as Elphel's COMPRESSOR_RUN parameter.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum RunMode {
        /// Compress nothing (a frame in progress is finished).
        Stop,
        /// Compress the next frame, then stop (re-armed by each write of `Single`).
        Single,
        /// Compress every frame.
        Run,
        /// Stop and reset the write pointer and the frame counter to 0.
        Reset,
    }

    impl RunMode {
        pub const fn encode(self) -> u32 {
            match self {
                RunMode::Stop => 0,
                RunMode::Single => 1,
                RunMode::Run => 2,
                RunMode::Reset => 3,
            }
        }
        pub const fn decode(word: u32) -> Self {
            match word & 3 {
                0 => RunMode::Stop,
                1 => RunMode::Single,
                2 => RunMode::Run,
                _ => RunMode::Reset,
            }
        }
    }

    /// Lowest and highest JPEG quality.
    pub const QUALITY_MIN: u8 = 1;
    pub const QUALITY_MAX: u8 = 100;

    /// FORMAT: [3:0] colour mode ([`ColorMode::code`]), [5:4] Bayer shift, [14:8] quality
    /// (clamped to 1..=100), bits above reserved (0).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Format {
        pub color: ColorMode,
        pub bayer_shift: u8,
        pub quality: u8,
    }

    impl Format {
        pub const fn encode(self) -> u32 {
            self.color.code() as u32
                | ((self.bayer_shift as u32 & 3) << 4)
                | ((self.quality as u32 & 0x7f) << 8)
        }

        /// What the compressor makes of a FORMAT word: `None` for an unknown colour mode (the
        /// compressor then skips the frame and counts it), quality clamped to 1..=100.
        pub const fn decode(word: u32) -> Option<Self> {
            let Some(color) = ColorMode::from_code((word & 0xf) as u8) else {
                return None;
            };
            let q = ((word >> 8) & 0x7f) as u8;
            let quality = if q < QUALITY_MIN {
                QUALITY_MIN
            } else if q > QUALITY_MAX {
                QUALITY_MAX
            } else {
                q
            };
            Some(Format {
                color,
                bayer_shift: ((word >> 4) & 3) as u8,
                quality,
            })
        }
    }

    /// Compressor status word (read at [`super::status::cmprs`]): [0] running (run mode or a
    /// single frame armed), [1] busy (a frame is being compressed), [2] IRQ pending, [3] IRQ
    /// enabled, [7:4] 4-bit frame number of the last compressed frame, [31:16] frames skipped
    /// (compressor busy, bad format or frame too large for the ring; saturating).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Status(pub u32);

    impl Status {
        pub fn encode(
            running: bool,
            busy: bool,
            irq_pending: bool,
            irq_enabled: bool,
            last_frame: u32,
            skipped: u32,
        ) -> Self {
            Status(
                running as u32
                    | (busy as u32) << 1
                    | (irq_pending as u32) << 2
                    | (irq_enabled as u32) << 3
                    | (last_frame & 0xf) << 4
                    | skipped.min(0xffff) << 16,
            )
        }
        pub fn running(self) -> bool {
            self.0 & 1 != 0
        }
        pub fn busy(self) -> bool {
            self.0 & 2 != 0
        }
        pub fn irq_pending(self) -> bool {
            self.0 & 4 != 0
        }
        pub fn irq_enabled(self) -> bool {
            self.0 & 8 != 0
        }
        pub fn last_frame4(self) -> u32 {
            (self.0 >> 4) & 0xf
        }
        pub fn skipped(self) -> u32 {
            self.0 >> 16
        }
    }
}

/// Global block at word 0x700 (x393 byte 0x1c00): RTC and camsync.
pub mod global {
    pub const RTC_USEC: u32 = 0x704;
    pub const RTC_SEC_SET: u32 = 0x705;
    /// Camsync trigger period in 10 ns units for all ports: 0 stop, 1 single trigger,
    /// 2..255 reserved (pulse width), >= 256 repetitive (x393 semantics).
    pub const TRIG_PERIOD: u32 = 0x70b;
    /// Per-port trigger delay in 10 ns units (x393 0x1c30 + 4·port).
    pub const fn trig_delay(port: usize) -> u32 {
        0x70c + port as u32
    }
}

/// Command sequencer block (x393 `CMDFRAMESEQ` 0x780 + 0x20 per port).
pub mod cmdseq {
    pub const fn base(port: usize) -> u32 {
        0x780 + 0x20 * port as u32
    }
    /// 0x00..0x0f: absolute frame page (frame mod 16).
    pub const ABS: u32 = 0x00;
    /// 0x10: ASAP; 0x11..0x1e: relative +1..+14.
    pub const REL: u32 = 0x10;
    /// 0x1f: control; also resets the address/data write phase.
    pub const CTRL: u32 = 0x1f;
    pub const CTRL_RESET: u32 = 1 << 14;
    pub const CTRL_RUN: u32 = 3 << 12;
    pub const CTRL_STOP: u32 = 2 << 12;
    pub const CTRL_IRQ_CLEAR: u32 = 1;
    pub const CTRL_IRQ_DISABLE: u32 = 2;
    pub const CTRL_IRQ_ENABLE: u32 = 3;
}

/// Read-only status block at word 0x800 (x393 byte 0x2000).
pub mod status {
    /// Compressor status per channel (x393 0x2040 + 4·chn), see [`super::cmprs::Status`].
    pub const fn cmprs(port: usize) -> u32 {
        0x810 + port as u32
    }
    /// Circular-buffer write pointer per channel in 32-byte units (x393 `CMPRS_AFIMUX` 0x2060):
    /// where the record after the last *complete* frame starts.
    pub const fn cmprs_pointer(port: usize) -> u32 {
        0x818 + port as u32
    }
    /// Compressed-frame counter per channel (camd; x393 has the second AFIMUX here): frames
    /// completed since the last reset, 32 bits, wrapping.
    pub const fn cmprs_frames(port: usize) -> u32 {
        0x81c + port as u32
    }
    /// I²C sequencer status per port (x393 0x2080 + 8·port), see [`super::i2c::Status`].
    pub const fn i2c(port: usize) -> u32 {
        0x820 + 2 * port as u32
    }
    /// Command-sequencer multiplexer: the four ports' 4-bit frame numbers, IRQ status and mask
    /// (x393 0x20e0), see [`super::CmdSeqMuxStatus`].
    pub const CMDSEQMUX: u32 = 0x838;
}

/// camd extensions (not in the public x393 map; docs/registers.md explains each).
pub mod ext {
    /// Identification: [`ID_MAGIC`] in bits 31:16, version in 15:0.
    pub const ID: u32 = 0xe00;
    pub const ID_MAGIC: u32 = 0xca3d;
    /// Capabilities of the bitstream: see the `CAP_*` bits.
    pub const CAPS: u32 = 0xe01;
    pub const CAP_TILE_PROCESSOR: u32 = 1 << 0;
    pub const CAP_SIMULATED: u32 = 1 << 31;

    pub const fn port_base(port: usize) -> u32 {
        0xe10 + 0x10 * port as u32
    }
    /// Words of the extension block (identification and the four ports' registers).
    pub const END: u32 = 0xe4f;
    /// Whether `word` is in the extension block.
    pub const fn contains(word: u32) -> bool {
        word >= ID && word <= END
    }
    /// Per-port frame-sync period in 10 ns units (the camsync period sets all four).
    pub const FRAME_PERIOD: u32 = 0x0;
    /// Full 32-bit frame counter of the port (x393 shows 4 bits): lets a restarted camd
    /// number frames as the compressor's records do. Read-only.
    pub const FRAME_COUNT: u32 = 0x1;
    /// Timestamp latched at the last frame sync: seconds, microseconds.
    pub const SYNC_SEC: u32 = 0x2;
    pub const SYNC_USEC: u32 = 0x3;
    /// Command sequencer errors: bits 15:0 pages that overflowed (sticky), bits 31:16 count of
    /// rejected commands (saturating). Writing any value clears it.
    pub const CMDSEQ_ERRORS: u32 = 0x4;
    /// I²C sequencer errors, same layout as `CMDSEQ_ERRORS` (words rejected for a full page).
    pub const I2C_ERRORS: u32 = 0x5;
    /// Count of frame syncs at which the I²C sequencer could not advance because the previous
    /// page was still being sent (bus time overrun). Writing clears it.
    pub const I2C_LATE: u32 = 0x6;
    /// Chunk pointer, 32-byte units: how far the compressor's DMA has written the frame it is
    /// compressing (x393 shows this in its AFIMUX status word in the "current pointer" report
    /// mode, instead of the end-of-frame pointer; camd has both at once). Equal to the
    /// end-of-frame pointer (status `cmprs_pointer`) while the compressor is idle. Read-only.
    pub const CHUNK_POINTER: u32 = 0x7;
    /// Full 32-bit number of the frame the compressor started last: the frame it is writing
    /// while the compressor status says busy. Read-only.
    pub const CMPRS_FRAME: u32 = 0x8;
}

/// The tile processor (camd extension at word 0xe80; x393 has none publicly): registers, the
/// layout of its memory region (`Hardware::tile_mem`) and the raw frame memory inside it.
/// docs/registers.md, "Tile processor", has the tables.
pub mod tileproc {
    /// Control (write): [`CTRL_START`], [`CTRL_RESET`], [`CTRL_LOAD_GEOMETRY`]; bits 9:8
    /// interrupt control (1 clear, 2 disable, 3 enable).
    pub const CTRL: u32 = 0xe80;
    pub const CTRL_START: u32 = 1 << 0;
    /// Abort a run, clear the error, back to idle.
    pub const CTRL_RESET: u32 = 1 << 1;
    /// Read the geometry block ([`mem::GEOMETRY`], [`GEOMETRY_BYTES`] long).
    pub const CTRL_LOAD_GEOMETRY: u32 = 1 << 2;
    /// Latch the four ports' raw frames of [`FRAME`] into the device's own frame buffer
    /// (completes like a run: done or `ERR_FRAME`, interrupt); runs for that frame then read
    /// the latched copy, so the frame memory may move on during a multi-pass plan.
    pub const CTRL_LATCH_FRAMES: u32 = 1 << 3;
    pub const CTRL_IRQ_SHIFT: u32 = 8;
    pub const IRQ_CLEAR: u32 = 1;
    pub const IRQ_DISABLE: u32 = 2;
    pub const IRQ_ENABLE: u32 = 3;
    /// Status (read), see [`Status`].
    pub const STATUS: u32 = 0xe81;
    /// Bytes of the task list at [`mem::TASKS`].
    pub const TASK_BYTES: u32 = 0xe82;
    /// Frame number whose four ports' raw frames the run reads from the frame memory.
    pub const FRAME: u32 = 0xe83;
    /// Correlation fat zero and low-pass σ (px) of the run, as f32 bit patterns.
    pub const FAT_ZERO: u32 = 0xe84;
    pub const LPF_SIGMA: u32 = 0xe85;
    /// Bytes of the geometry block at [`mem::GEOMETRY`].
    pub const GEOMETRY_BYTES: u32 = 0xe86;
    /// Result records written by the last run (read).
    pub const RESULTS: u32 = 0xe87;
    /// Texture image of the last run: width in 15:0, height in 31:16; 0 if none (read).
    pub const TEXTURE_SIZE: u32 = 0xe88;
    /// The device's processing time per task, ns (read): its throughput.
    pub const NS_PER_TASK: u32 = 0xe89;
    /// Device time of the last run, µs (read).
    pub const RUN_US: u32 = 0xe8a;

    /// Status states (bits 1:0).
    pub const STATE_IDLE: u32 = 0;
    pub const STATE_BUSY: u32 = 1;
    pub const STATE_DONE: u32 = 2;
    pub const STATE_ERROR: u32 = 3;

    /// Error codes (status bits 15:8).
    pub const ERR_TASKS: u32 = 1;
    pub const ERR_GEOMETRY: u32 = 2;
    pub const ERR_FRAME: u32 = 3;
    pub const ERR_GRID: u32 = 4;
    pub const ERR_INTERNAL: u32 = 5;
    pub const ERR_BUSY: u32 = 6;

    /// Status word: [1:0] state, [2] IRQ pending, [3] IRQ enabled, [15:8] error code,
    /// [31:16] runs completed (wrapping).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Status(pub u32);

    impl Status {
        pub fn encode(
            state: u32,
            irq_pending: bool,
            irq_enabled: bool,
            error: u32,
            runs: u32,
        ) -> Self {
            Status(
                (state & 3)
                    | (irq_pending as u32) << 2
                    | (irq_enabled as u32) << 3
                    | (error & 0xff) << 8
                    | (runs & 0xffff) << 16,
            )
        }
        pub fn state(self) -> u32 {
            self.0 & 3
        }
        pub fn irq_pending(self) -> bool {
            self.0 & 4 != 0
        }
        pub fn error(self) -> u32 {
            (self.0 >> 8) & 0xff
        }
        pub fn runs(self) -> u32 {
            self.0 >> 16
        }
    }

    /// Byte offsets in the tile-processor memory region.
    pub mod mem {
        /// Geometry block: the rig (cameras, pairs, reference view) as JSON.
        pub const GEOMETRY: usize = 0;
        pub const GEOMETRY_MAX: usize = 1 << 20;
        /// Task list in the `tileproc::tasks` binary format.
        pub const TASKS: usize = 0x0010_0000;
        pub const TASKS_MAX: usize = 4 << 20;
        /// Result records ([`RESULT_BYTES`] each, task order).
        pub const RESULTS: usize = 0x0050_0000;
        pub const RESULTS_MAX: usize = 4 << 20;
        /// Result record: u16 tile x, u16 tile y, then f32 disparity, strength, disparity_h,
        /// strength_h, disparity_v, strength_v, target.
        pub const RESULT_BYTES: usize = 32;
        /// Texture image: RGBA, u16 per channel (linear, 65535 = 1.0), row-major.
        pub const TEXTURE: usize = 0x0090_0000;
        pub const TEXTURE_MAX: usize = 40 << 20;
        /// Raw frame memory: per port [`FRAME_SLOTS`] slots of [`FRAME_SLOT_BYTES`], slot
        /// `frame mod FRAME_SLOTS`, written by the sensor channel.
        pub const FRAMES: usize = 0x0310_0000;
        pub const FRAME_SLOTS: usize = 4;
        pub const FRAME_SLOT_BYTES: usize = 10 << 20;
        /// Whole region.
        pub const BYTES: usize = FRAMES + super::super::PORTS * FRAME_SLOTS * FRAME_SLOT_BYTES;

        pub const fn frame_slot(port: usize, frame: u32) -> usize {
            FRAMES + (port * FRAME_SLOTS + frame as usize % FRAME_SLOTS) * FRAME_SLOT_BYTES
        }

        /// Raw frame slot header (64 bytes, little-endian): [0..4] frame number (written
        /// last; [`FRAME_WRITING`] while the slot is rewritten), [4..8] [`FRAME_MAGIC`],
        /// [8..10] width, [10..12] height, [12..14] left, [14..16] top (active-area pixels of
        /// the readout window), [16] decimation, [17] Bayer shift (`hw::cmprs::bayer_color`),
        /// [18] flags (bit 0 mirror x, bit 1 mirror y), [19] bits per sample; then width ×
        /// height u16 samples, row-major.
        pub const FRAME_HEADER_BYTES: usize = 64;
        /// `b"RAWF"` read as a little-endian u32.
        pub const FRAME_MAGIC: u32 = 0x4657_4152;
        pub const FRAME_WRITING: u32 = u32::MAX;
    }
}

/// Command-sequencer multiplexer status word (read at [`status::CMDSEQMUX`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CmdSeqMuxStatus(pub u32);

impl CmdSeqMuxStatus {
    pub fn encode(frames: [u32; PORTS], irq_status: u32, irq_mask: u32, seq: u32) -> Self {
        let mut word = 0;
        for (port, frame) in frames.iter().enumerate() {
            word |= (frame & 0xf) << (4 * port);
        }
        word |= (irq_status & 0xf) << 16;
        word |= (irq_mask & 0xf) << 20;
        word |= (seq & 0x3f) << 26;
        CmdSeqMuxStatus(word)
    }
    /// The 4-bit hardware frame number of a port.
    pub fn frame(self, port: usize) -> u32 {
        (self.0 >> (4 * port)) & 0xf
    }
    pub fn irq_pending(self, port: usize) -> bool {
        self.0 >> (16 + port) & 1 != 0
    }
    pub fn irq_enabled(self, port: usize) -> bool {
        self.0 >> (20 + port) & 1 != 0
    }
}

/// The I²C sequencer: table entries, data words, control and status.
pub mod i2c {
    /// `I2C_CTRL` writes select a mode in bits 29:28 (x393 `SENSI2C_CMD_TABLE` = 29, a table
    /// write, and `SENSI2C_CMD_TAND` = 28, its address rather than its data).
    pub const MODE_SHIFT: u32 = 28;
    /// Control (run/stop/reset in the same bits as the command sequencer's control).
    pub const MODE_CONTROL: u32 = 0;
    /// Write table entry at the current table address (auto-increment).
    pub const MODE_TABLE_DATA: u32 = 2;
    /// Set the table address (bits 7:0).
    pub const MODE_TABLE_ADDR: u32 = 3;
    pub const CTRL_RESET: u32 = 1 << 14;
    pub const CTRL_RUN: u32 = 3 << 12;
    pub const CTRL_STOP: u32 = 2 << 12;
    /// Status control: report every change (x393 status mode 3, "auto").
    pub const STATUS_AUTO: u32 = 3 << 6;

    pub const TABLE_ENTRIES: usize = 256;
    /// Payload bytes a write entry can carry (register address bytes + data bytes). The field
    /// is 4 bits, but x393's protocol engine takes the first byte of a continuation word from
    /// the wrong place with 9 or 10 bytes (RTL co-simulation), so 8 is the most that works.
    pub const MAX_PAYLOAD: u8 = 8;
    /// Payload bytes carried by the first data word (its top byte is the table index).
    pub const FIRST_WORD_BYTES: u8 = 3;
    /// x393's `mclk` (200 MHz): the SCL timing counts its cycles.
    pub const MCLK_HZ: u64 = 200_000_000;
    /// Smallest usable SCL delay: 1 hangs x393's bit engine, 0 counts as 256.
    pub const MIN_SCL_DELAY: u8 = 2;

    /// One entry of the per-port transaction table (x393 layout): who to talk to and how.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct TableEntry {
        /// 7-bit slave address.
        pub slave: u8,
        /// Payload bytes after the slave address: register address bytes, then data.
        pub payload_bytes: u8,
        /// SCL timing (x393 `DLY`): each quarter of an SCL bit is `2·DLY + 1` mclk cycles, so
        /// 62 is 400 kHz and 250 is 100 kHz.
        pub scl_div: u8,
        /// The first payload byte of transactions of 4 or more bytes, which x393 sends from
        /// the table (`RAH`, a register-address high byte) rather than from the data words.
        pub rah: u8,
    }

    impl TableEntry {
        pub fn for_speed(slave: u8, payload_bytes: u8, scl_hz: u32) -> Self {
            // quarter = 2·DLY + 1 cycles of MCLK_HZ: DLY = (MCLK_HZ / (4·f) − 1) / 2, rounded.
            let quarter = MCLK_HZ as f64 / 4.0 / scl_hz.max(1) as f64;
            let dly = ((quarter - 1.0) / 2.0).round();
            TableEntry {
                slave,
                payload_bytes,
                scl_div: dly.clamp(MIN_SCL_DELAY as f64, 255.0) as u8,
                rah: 0,
            }
        }

        /// Table-data control word (mode 2): `[27:20]` DLY, `[19:16]` payload bytes, `[15:9]`
        /// slave address, `[8]` read (0: camd writes only), `[7:0]` RAH (x393
        /// `SENSI2C_TBL_*`).
        pub fn encode(self) -> u32 {
            (MODE_TABLE_DATA << MODE_SHIFT)
                | ((self.scl_div as u32) << 20)
                | ((self.payload_bytes as u32 & 0xf) << 16)
                | ((self.slave as u32 & 0x7f) << 9)
                | self.rah as u32
        }

        pub fn decode(word: u32) -> Self {
            TableEntry {
                slave: ((word >> 9) & 0x7f) as u8,
                payload_bytes: ((word >> 16) & 0xf) as u8,
                scl_div: ((word >> 20) & 0xff) as u8,
                rah: word as u8,
            }
        }

        /// Whether x393 would read a table word as this write entry (the read flag clear).
        pub fn is_write(word: u32) -> bool {
            word & (1 << 8) == 0
        }

        pub fn valid(self) -> bool {
            (1..=MAX_PAYLOAD).contains(&self.payload_bytes) && self.scl_div >= MIN_SCL_DELAY
        }

        /// mclk cycles of a quarter SCL bit.
        fn quarter_cycles(self) -> u64 {
            2 * self.scl_div as u64 + 1
        }

        /// SCL period in nanoseconds.
        pub fn bit_ns(self) -> u64 {
            4 * self.quarter_cycles() * 1_000_000_000 / MCLK_HZ
        }

        /// Bus time of one write transaction, START to the end of STOP, as x393 takes it: 36
        /// quarter bits per byte (address and payload, with ACK) and 6 for START and STOP;
        /// the next transaction follows without a gap.
        pub fn transaction_ns(self) -> u64 {
            let quarters = 6 + 36 * (1 + self.payload_bytes as u64);
            quarters * self.quarter_cycles() * 1_000_000_000 / MCLK_HZ
        }

        /// 32-bit words one transaction occupies in a sequencer page: one for up to 4 bytes
        /// (3 from the word, the first from the table when there are 4), then 4 per word.
        pub fn words(self) -> usize {
            (self.payload_bytes as usize).div_ceil(4).max(1)
        }
    }

    /// Packs a transaction into sequencer data words: the first word is `[31:24] table index,
    /// [23:0] up to 3 payload bytes, most significant first, low-aligned`. With 4 or more
    /// bytes the first byte is the table's RAH (the caller checks it), the first word has the
    /// next three, and the rest follow in whole words, low-aligned in the last one.
    pub fn pack(index: u8, entry: TableEntry, payload: &[u8], out: &mut Vec<u32>) {
        let n = payload.len().min(entry.payload_bytes as usize);
        let payload = &payload[..n];
        let from_table = usize::from(n > FIRST_WORD_BYTES as usize);
        let first = (n - from_table).min(FIRST_WORD_BYTES as usize);
        let mut word = (index as u32) << 24;
        for &byte in &payload[from_table..from_table + first] {
            word = (word & 0xff00_0000) | ((word << 8) & 0x00ff_ffff) | byte as u32;
        }
        out.push(word);
        for chunk in payload[from_table + first..].chunks(4) {
            let mut word = 0u32;
            for &byte in chunk {
                word = (word << 8) | byte as u32;
            }
            out.push(word);
        }
    }

    /// Register-address + 16-bit data payload for a sensor with 8-bit register addresses.
    pub fn reg8_data16(reg: u8, value: u16) -> [u8; 3] {
        let [hi, lo] = value.to_be_bytes();
        [reg, hi, lo]
    }

    /// I²C status word (read at `status::i2c(port)`), x393's layout: `[15:12]` the
    /// sequencer's 4-bit frame number, `[10]` busy, `[23]` reset in progress.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Status(pub u32);

    impl Status {
        pub fn encode(frame: u32, busy: bool, resetting: bool) -> Self {
            Status((frame & 0xf) << 12 | (busy as u32) << 10 | (resetting as u32) << 23)
        }
        /// The I²C sequencer's own 4-bit frame number.
        pub fn frame(self) -> u32 {
            (self.0 >> 12) & 0xf
        }
        pub fn busy(self) -> bool {
            self.0 & (1 << 10) != 0
        }
        pub fn resetting(self) -> bool {
            self.0 & (1 << 23) != 0
        }
    }
}

/// Error-counter register layout shared by `ext::CMDSEQ_ERRORS` and `ext::I2C_ERRORS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SeqErrors(pub u32);

impl SeqErrors {
    pub fn pages(self) -> u16 {
        self.0 as u16
    }
    pub fn rejected(self) -> u32 {
        self.0 >> 16
    }
    pub fn record(&mut self, page: u32) {
        let count = (self.rejected() + 1).min(0xffff);
        self.0 = (count << 16) | self.pages() as u32 | (1 << (page & 0xf));
    }
}

#[cfg(test)]
mod tests {
    use super::i2c::*;
    use super::*;

    #[test]
    fn i2c_packing_follows_table() {
        let entry = TableEntry::for_speed(0x48, 3, 400_000);
        assert_eq!(TableEntry::decode(entry.encode()), entry);
        assert!(entry.valid());
        // The MT9P006 entry as x393 takes it: DLY 62, 3 bytes, slave 0x48 (RTL co-simulation).
        assert_eq!(entry.encode(), 0x23e3_9000);
        let mut words = Vec::new();
        pack(7, entry, &reg8_data16(0x09, 0xbeef), &mut words);
        assert_eq!(words, vec![0x0709_beef]);
        assert_eq!(entry.words(), 1);
        // 400 kHz exactly; 150 quarter bits of 125 mclk cycles.
        assert_eq!(entry.bit_ns(), 2500);
        assert_eq!(entry.transaction_ns(), 93_750);

        // 8 bytes: the first from the table (RAH), three in the first word, four after.
        let long = TableEntry {
            rah: 1,
            ..TableEntry::for_speed(0x10, 8, 100_000)
        };
        assert_eq!(long.scl_div, 250);
        words.clear();
        pack(1, long, &[1, 2, 3, 4, 5, 6, 7, 8], &mut words);
        assert_eq!(words, vec![0x0102_0304, 0x0506_0708]);
        assert_eq!(long.words(), 2);
        assert!(!TableEntry::for_speed(0x10, 9, 100_000).valid());

        let short = TableEntry::for_speed(0x10, 2, 100_000);
        words.clear();
        pack(2, short, &[0xab, 0xcd], &mut words);
        assert_eq!(words, vec![0x0200_abcd]);
    }

    #[test]
    fn mux_status_round_trip() {
        let status = CmdSeqMuxStatus::encode([1, 15, 16, 33], 0b0101, 0b1111, 5);
        assert_eq!(
            (0..4).map(|p| status.frame(p)).collect::<Vec<_>>(),
            [1, 15, 0, 1]
        );
        assert!(status.irq_pending(0) && !status.irq_pending(1));
        assert!(status.irq_enabled(3));
    }

    #[test]
    fn seq_errors_record_pages_and_count() {
        let mut errors = SeqErrors::default();
        errors.record(3);
        errors.record(3);
        errors.record(17);
        assert_eq!(errors.rejected(), 3);
        assert_eq!(errors.pages(), 0b1010);
    }
}
