//! Finding Elphel's x393 RTL and Icarus Verilog for the co-simulation tests: `X393_RTL=DIR`,
//! else `../shared/reference/x393-rtl` beside the project (or `/work/shared/...`). Without the
//! RTL (or without `iverilog`) a test prints one line saying it was skipped and why, except
//! under CI (`CI=true`), where that fails the run. On the armv7 build (run under qemu) the
//! co-simulation is skipped: it runs in the x86 suite.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Where the RTL and the simulator are.
pub struct Rtl {
    pub dir: PathBuf,
}

/// The RTL directory, or `None` (after saying why) when the co-simulation cannot run here.
pub fn find(test: &str) -> Option<Rtl> {
    if cfg!(target_arch = "arm") {
        eprintln!("{test}: skipped: the RTL co-simulation runs in the x86 suite, not under qemu");
        return None;
    }
    let under_ci = std::env::var("CI").is_ok_and(|v| v == "true");
    let missing = |why: String| {
        assert!(
            !under_ci,
            "{test}: {why} (CI=true: the co-simulation must run)"
        );
        eprintln!("{test}: skipped: {why}");
        None
    };
    // `X393_RTL`, else the reference set beside the project (its checkout, or the
    // workplace's shared directory when the project is cloned elsewhere).
    let candidates: Vec<PathBuf> = match std::env::var_os("X393_RTL") {
        Some(dir) => vec![PathBuf::from(dir)],
        None => vec![
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference/x393-rtl"),
            PathBuf::from("/work/shared/reference/x393-rtl"),
        ],
    };
    let Some(dir) = candidates
        .iter()
        .find(|dir| dir.join("util_modules/cmd_frame_sequencer.v").is_file())
        .cloned()
    else {
        return missing(format!(
            "no x393 RTL at {} (set X393_RTL=DIR)",
            candidates[0].display()
        ));
    };
    let found = Command::new("iverilog").arg("-V").output();
    if !found.is_ok_and(|o| o.status.success() || !o.stdout.is_empty()) {
        return missing(
            "iverilog is not installed (scripts/install-test-deps.sh installs it)".into(),
        );
    }
    Some(Rtl { dir })
}

/// camd's simulator of one port on a stepped clock, at a frame ≡ 0 (mod 16): where the RTL's
/// own frame number is after its reset, so that both sides number pages alike.
pub fn stepped_sim_at_page_zero() -> camd::sim::Simulator {
    use camd::sim::{ClockMode, SimConfig, Simulator};
    let sim = Simulator::new(SimConfig {
        ports: 1,
        clock: ClockMode::Stepped,
        initial_period_ns: 1_000_000,
        circbuf_bytes: 1 << 16,
    })
    .expect("simulator");
    sim.step_frames(0, 16 - sim.frame(0).slot(16) as u32);
    sim
}

/// Bus cycles (200 MHz `mclk`) a CPU register read stands for in a trace: an AXI read of a
/// PL register is not posted, and takes longer than this (≈ 100 ns) on the Zynq-7000. Writes
/// are posted: the testbench spaces them by its own few idle cycles.
pub const READ_CYCLES: u32 = 20;

/// A testbench input (tests/rtl/README.md): register writes, idle cycles, frame syncs.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    pub text: String,
    /// Frame syncs so far: the frame count the testbench is in.
    pub syncs: u32,
    /// mclk cycles the testbench takes for the trace since its last sync (writes, idles).
    pub cycles_since_sync: u64,
}

/// Cycles the trace player takes for one bus write (6 bytes, its end and `WRITE_GAP`) and for a
/// frame sync up to its record lines (`trace_player.vh`, the testbenches' `SYNC_SETTLE`).
const WRITE_CYCLES: u64 = 7 + 2;
const SYNC_CYCLES: u64 = 2 + 8;

impl Trace {
    pub fn write(&mut self, word: u32, value: u32) {
        self.text.push_str(&format!("w {word:04x} {value:08x}\n"));
        self.cycles_since_sync += WRITE_CYCLES;
    }

    pub fn idle(&mut self, cycles: u32) {
        self.text.push_str(&format!("i {cycles}\n"));
        self.cycles_since_sync += cycles as u64;
    }

    /// Idles until `cycles` have passed since the last sync (the frame period, in mclk).
    pub fn idle_until(&mut self, cycles: u64) {
        if cycles > self.cycles_since_sync {
            self.idle((cycles - self.cycles_since_sync) as u32);
        }
    }

    /// Waits until the block has sent what it can (tests/rtl/README.md).
    pub fn drain(&mut self) {
        self.text.push_str("d\n");
    }

    pub fn sync(&mut self) {
        self.text.push_str("s\n");
        self.syncs += 1;
        self.cycles_since_sync = SYNC_CYCLES;
    }

    /// What a driver did on the bus: writes as they were, reads as the time they take.
    pub fn replay(&mut self, accesses: &[camd::hw::tap::Access]) {
        use camd::hw::tap::Access;
        for access in accesses {
            match *access {
                Access::Write { word, value } => self.write(word, value),
                Access::Read { .. } => self.idle(READ_CYCLES),
            }
        }
    }
}

impl Rtl {
    /// Compiles testbench `tb` (a file of tests/rtl/) with the RTL files `sources` (paths
    /// inside the RTL directory) and camd's block-RAM models, into `dir`.
    pub fn compile(&self, tb: &str, sources: &[&str], dir: &Path) -> PathBuf {
        let ours = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/rtl");
        let out = dir.join(tb.replace(".v", ".vvp"));
        let mut command = Command::new("iverilog");
        command
            .arg("-g2012")
            .arg("-I")
            .arg(&self.dir)
            .arg("-I")
            .arg(self.dir.join("includes"))
            .arg("-I")
            .arg(&ours)
            .arg("-o")
            .arg(&out)
            .arg(ours.join(tb))
            .arg(ours.join("camd_bram.v"))
            .arg(ours.join("ram18_var_w_var_r.v"))
            .arg(ours.join("ram_var_w_var_r.v"));
        for source in sources {
            command.arg(self.dir.join(source));
        }
        let result = command.output().expect("iverilog runs");
        assert!(
            result.status.success(),
            "iverilog {tb}: {}",
            String::from_utf8_lossy(&result.stderr)
        );
        out
    }
}

/// Runs a compiled testbench on `trace` (written into `dir`); its record, line by line.
pub fn run(vvp: &Path, trace: &Trace, dir: &Path, plusargs: &[String]) -> Vec<String> {
    let file = dir.join("trace.txt");
    std::fs::write(&file, &trace.text).expect("write the trace");
    let mut args = vec![
        "-n".to_string(),
        vvp.display().to_string(),
        format!("+trace={}", file.display()),
    ];
    args.extend(plusargs.iter().cloned());
    // A bound for a hung simulation only: the longest trace takes about a minute.
    let limit = std::time::Duration::from_secs(900);
    let (ok, stdout, stderr) = super::run_bounded_for(limit, "vvp", &args, None);
    assert!(ok, "vvp: {stderr}{stdout}");
    let lines: Vec<String> = stdout.lines().map(str::to_string).collect();
    assert_eq!(
        lines.last().map(String::as_str),
        Some("end"),
        "the testbench did not finish the trace: {stderr}"
    );
    lines
}

/// A trace saved under the running test's name before the RTL runs it, so that a failure (or a
/// crash of the simulation) can be replayed by hand.
pub struct SavedTrace(PathBuf);

impl SavedTrace {
    pub fn new(trace: &Trace) -> SavedTrace {
        let test = std::thread::current()
            .name()
            .unwrap_or("rtl")
            .replace("::", "-");
        let path = std::env::temp_dir().join(format!("{test}.trace"));
        let _ = std::fs::write(&path, &trace.text);
        SavedTrace(path)
    }

    /// Fails with the first difference (`what` says what was compared) and the trace's path;
    /// once every comparison holds, removes the trace.
    pub fn judge(self, comparisons: Vec<(&str, Result<(), String>)>) {
        for (what, result) in comparisons {
            if let Err(difference) = result {
                panic!(
                    "{what}: {difference}\n(trace saved in {})",
                    self.0.display()
                );
            }
        }
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Testbench `tb` compiled with `sources`, once per test binary (each binary has one).
pub fn testbench(
    test: &str,
    tb: &str,
    sources: &[&str],
) -> Option<&'static (PathBuf, tempfile::TempDir)> {
    static BENCH: std::sync::OnceLock<Option<(PathBuf, tempfile::TempDir)>> =
        std::sync::OnceLock::new();
    BENCH
        .get_or_init(|| {
            let rtl = find(test)?;
            let dir = tempfile::tempdir().expect("temporary directory");
            let vvp = rtl.compile(tb, sources, dir.path());
            Some((vvp, dir))
        })
        .as_ref()
}

/// A small deterministic generator for the random scripts (seeded, so a failure repeats).
pub struct XorShift(pub u64);

impl XorShift {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    pub fn below(&mut self, n: u64) -> u32 {
        (self.next() % n) as u32
    }
}

/// Where two lists of what left a block first differ (`what` names an item: "command",
/// "transaction"), with the neighbourhood of the difference.
pub fn first_difference<T: PartialEq + std::fmt::Debug>(
    what: &str,
    rtl: &[T],
    other: &[T],
) -> Result<(), String> {
    let Some(i) = (0..rtl.len().max(other.len())).find(|&i| rtl.get(i) != other.get(i)) else {
        return Ok(());
    };
    let around = |list: &[T]| {
        format!(
            "{:?}",
            &list[i.saturating_sub(2).min(list.len())..(i + 3).min(list.len())]
        )
    };
    Err(format!(
        "{what} {i} differs ({} from the RTL, {} from the other side)\n  RTL:   {}\n  other: {}",
        rtl.len(),
        other.len(),
        around(rtl),
        around(other)
    ))
}
