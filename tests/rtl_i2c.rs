//! camd's I²C-sequencer programming on Elphel's RTL of the block (`sensor_i2c`, with
//! `tests/rtl/i2c_tb.v`'s I²C slave model), beside camd's simulator. camd's encoding of the
//! translation table and its simulator do not follow the RTL yet (docs/registers.md,
//! "Verified against the x393 RTL"): this test shows that departure on a minimal trace — the
//! driver's one sensor-register write reaches the simulated sensor and not the RTL's bus as
//! sent — so that it is checked rather than asserted, and it fails once the two agree (then it
//! becomes their comparison).

mod common;

use std::sync::Arc;

use camd::hw::Region;
use camd::hw::mt9p006;
use camd::hw::regmap::i2c;
use camd::hw::tap::BusTap;
use camd::sequencer::{FrameTarget, PortSequencers};
use common::rtl::{self, Trace};

/// mclk cycles the testbench runs per frame: room for a few transactions at 400 kHz (one
/// 3-byte write is ≈ 19,000 cycles on the RTL).
const FRAME_CYCLES: u32 = 40_000;

#[test]
fn the_drivers_table_entry_is_not_yet_the_rtls_layout() {
    let Some(found) = rtl::find("rtl_i2c") else {
        return;
    };
    // At a frame ≡ 0 (mod 16): the testbench's frame counter starts there too.
    let sim = rtl::stepped_sim_at_page_zero();
    let tap = Arc::new(BusTap::new(sim.hardware().regs.backend()));
    let mut seq = PortSequencers::new(Region::new("regs", tap.clone()), 0);
    seq.init().unwrap();
    let entry = i2c::TableEntry::for_speed(mt9p006::I2C_ADDRESS, 3, 400_000);
    seq.set_i2c_entry(0, entry).unwrap();
    let start = seq.frame();
    seq.i2c(FrameTarget::Absolute(start + 2), 0, &[0x09, 0x01, 0x23])
        .unwrap();
    let mut trace = Trace::default();
    trace.replay(&tap.take());
    for _ in 0..4 {
        sim.step();
        sim.advance_ns(500_000);
        trace.sync();
        trace.idle(FRAME_CYCLES);
    }
    // camd's simulator: the sensor got register 0x09 = 0x0123 in frame 2.
    let sent: Vec<(u32, u8, Vec<u8>)> = sim
        .drain_i2c_log()
        .into_iter()
        .map(|d| ((d.port_frame - start) as u32, d.slave, d.payload))
        .collect();
    assert_eq!(sent, [(2, mt9p006::I2C_ADDRESS, vec![0x09, 0x01, 0x23])]);

    let dir = tempfile::tempdir().unwrap();
    let vvp = found.compile(
        "i2c_tb.v",
        &[
            "sensor/sensor_i2c.v",
            "sensor/sensor_i2c_prot.v",
            "sensor/sensor_i2c_scl_sda.v",
            "util_modules/cmd_deser.v",
            "util_modules/fifo_same_clock.v",
            "util_modules/status_generate.v",
        ],
        dir.path(),
    );
    let lines = rtl::run(&vvp, &trace, dir.path(), &[]);
    // The write as x393 would put it on the bus: address byte 0x90, then 09 01 23.
    let expected = "90 09 01 23";
    let on_bus: Vec<&String> = lines.iter().filter(|l| l.starts_with("x ")).collect();
    eprintln!("the RTL's bus: {on_bus:?}");
    assert!(
        !on_bus.iter().any(|l| l.ends_with(expected)),
        "the RTL now sends the driver's write as camd's simulator does ({on_bus:?}): \
         turn this test into the I²C comparison"
    );
}
