//! Property test: for random transaction sequences (ring, pending queue, bit fields,
//! force-new, just-this-frame, errors) interleaved with frame advances, the 16-frame ring and
//! a simple reference model — a map frame → writes, from which any frame's full parameter set
//! follows — agree on every user parameter of every frame in reach, and on the past ring.

use std::collections::BTreeMap;

use proptest::prelude::*;

use camd::frameno::FrameNo;
use camd::framepars::params::{self, ParamId, ParamTable, p};
use camd::framepars::past::PAST_PARAMS;
use camd::framepars::recorder::Recorder;
use camd::framepars::{BitField, MAX_FUTURE_FRAMES, ParamWrite, PortParams, TargetFrame, TxnError};

/// User-writable parameters the test varies (no "single" run modes: their follow-ups are
/// the functions' business, checked elsewhere).
const PARAMS: [ParamId; 10] = [
    p::EXPOS,
    p::GAINR,
    p::GAINB,
    p::WOI_WIDTH,
    p::DCM_HOR,
    p::QUALITY,
    p::TRIG,
    p::DAEMON_EN,
    p::FP1000SLIM,
    p::HISTWND_LEFT,
];

#[derive(Debug, Clone)]
struct Write {
    param: usize,
    value: u32,
    field: Option<(u8, u8)>,
    force_new: bool,
    just_this: bool,
}

#[derive(Debug, Clone)]
enum Op {
    Txn {
        ahead: i32,
        absolute: bool,
        writes: Vec<Write>,
    },
    Bad {
        ahead: i32,
        kind: u8,
    },
    Advance(u32),
}

fn write_strategy() -> impl Strategy<Value = Write> {
    (
        0..PARAMS.len(),
        any::<u32>(),
        prop::option::weighted(0.2, (0u8..24, 1u8..8)),
        prop::bool::weighted(0.1),
        prop::bool::weighted(0.1),
    )
        .prop_map(|(param, raw, field, force_new, just_this)| {
            let def = ParamTable::get().def(PARAMS[param]).unwrap();
            // Mostly valid values: pick inside the range (or from the list).
            let value = match def.valid {
                params::Valid::Range(min, max) => min + raw % (max - min).saturating_add(1).max(1),
                params::Valid::OneOf(list) => list[raw as usize % list.len()],
            };
            // Bit fields only on the bit-mask parameter.
            let field = if PARAMS[param] == p::DAEMON_EN {
                field
            } else {
                None
            };
            let value = match field {
                Some((_, width)) => raw & ((1 << width) - 1),
                None => value,
            };
            Write {
                param,
                value,
                field,
                force_new,
                just_this,
            }
        })
}

fn op_strategy() -> impl Strategy<Value = Op> {
    prop_oneof![
        6 => (-2i32..40, any::<bool>(), prop::collection::vec(write_strategy(), 1..5)).prop_map(|(ahead, absolute, writes)| Op::Txn { ahead, absolute, writes }),
        1 => (1i32..30, 0u8..4).prop_map(|(ahead, kind)| Op::Bad { ahead, kind }),
        3 => (1u32..4).prop_map(Op::Advance),
    ]
}

/// The reference: per parameter, the writes at each frame in application order; a frame's
/// value is the last write at the greatest frame ≤ it. Transactions beyond the ring wait, as
/// in the real thing, and are applied when their frame comes within 16 frames.
struct Model {
    this: u32,
    writes: BTreeMap<(u16, u32), u32>,
    defaults: BTreeMap<u16, u32>,
    pending: BTreeMap<u32, Vec<Vec<ParamWrite>>>,
}

impl Model {
    fn value(&self, id: ParamId, frame: u32) -> u32 {
        self.writes
            .range((id.0, 0)..=(id.0, frame))
            .next_back()
            .map(|(_, &v)| v)
            .unwrap_or(self.defaults[&id.0])
    }

    /// What a frame will have, as far as known now: for frames beyond the ring the queued
    /// transactions up to it (a just-this-frame write counts only for its own frame).
    fn expected(&self, id: ParamId, frame: u32) -> u32 {
        let farthest = self.this + 15;
        if frame <= farthest {
            return self.value(id, frame);
        }
        let mut value = self.value(id, farthest);
        for (&f, txns) in self.pending.range(..=frame) {
            for w in txns.iter().flatten().filter(|w| w.id == id) {
                if !w.just_this || f == frame {
                    value = Self::merge(value, w);
                }
            }
        }
        value
    }

    fn has_own_write(&self, id: ParamId, frame: u32) -> bool {
        self.writes.contains_key(&(id.0, frame))
    }

    fn merge(old: u32, w: &ParamWrite) -> u32 {
        match w.field {
            None => w.value,
            Some(BitField { start, width }) => {
                let mask = ((1u32 << width) - 1) << start;
                (old & !mask) | ((w.value << start) & mask)
            }
        }
    }

    fn write_in_ring(&mut self, frame: u32, writes: &[ParamWrite]) {
        for w in writes {
            let old = self.value(w.id, frame);
            let new = Self::merge(old, w);
            if w.just_this {
                let next = frame + 1;
                let restore = (!self.has_own_write(w.id, next)).then(|| self.value(w.id, next));
                self.writes.insert((w.id.0, frame), new);
                if let Some(value) = restore {
                    if next <= self.this + 15 {
                        self.writes.insert((w.id.0, next), value);
                    } else {
                        let mut r = ParamWrite::new(w.id, value);
                        r.force_new = true;
                        self.pending.entry(next).or_default().push(vec![r]);
                    }
                }
            } else {
                self.writes.insert((w.id.0, frame), new);
            }
        }
    }

    fn advance(&mut self) {
        self.this += 1;
        if let Some(txns) = self.pending.remove(&(self.this + 15)) {
            for txn in txns {
                self.write_in_ring(self.this + 15, &txn);
            }
        }
    }
}

/// (too late?, earliest possible frame) by the latency rule: a frame is reachable when it is
/// at least 1 + latency (of the triggered functions, in that frame's trigger mode) ahead.
fn lateness(this: u32, writes: &[ParamWrite], model: &Model, frame: u32) -> (bool, u32) {
    let table = ParamTable::get();
    let functions = writes.iter().fold(0, |m, w| m | table.functions(w.id));
    let new_trig = writes
        .iter()
        .rev()
        .find(|w| w.id == p::TRIG)
        .map(|w| w.value);
    let latency = |f: u32| {
        let trig = new_trig.unwrap_or_else(|| model.value(p::TRIG, f.clamp(this, this + 15)));
        ParamTable::max_latency(functions, params::trigger_mode(trig))
    };
    let late = (frame as i64) < this as i64 + 1 + latency(frame) as i64;
    let earliest = (this + 1..).find(|&f| f >= this + 1 + latency(f)).unwrap();
    (late, earliest)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn ring_matches_reference_model(ops in prop::collection::vec(op_strategy(), 1..80)) {
        let start = 1000;
        let mut pp = PortParams::new(Recorder::new(0, FrameNo(start), false), FrameNo(start));
        let mut model = Model {
            this: start,
            writes: BTreeMap::new(),
            defaults: ParamTable::get().defs().iter().map(|d| (d.id.0, d.default)).collect(),
            pending: BTreeMap::new(),
        };
        for op in ops {
            match op {
                Op::Txn { ahead, absolute, writes } => {
                    let frame = model.this.wrapping_add_signed(ahead);
                    let writes: Vec<ParamWrite> = writes.iter().map(|w| ParamWrite {
                        id: PARAMS[w.param],
                        value: w.value,
                        field: w.field.map(|(start, width)| BitField { start, width }),
                        force_new: w.force_new,
                        just_this: w.just_this,
                        from_loop: false,
                    }).collect();
                    let target = if absolute || ahead < 0 { TargetFrame::Absolute(FrameNo(frame)) } else { TargetFrame::Relative(ahead as u32) };
                    let got = pp.apply(target, &writes);
                    let (late, earliest) = lateness(model.this, &writes, &model, frame);
                    if late {
                        prop_assert_eq!(got, Err(TxnError::TooLate { frame: FrameNo(frame), earliest: FrameNo(earliest) }));
                    } else {
                        prop_assert!(got.is_ok(), "{:?}", got);
                        if frame <= model.this + 15 {
                            model.write_in_ring(frame, &writes);
                        } else {
                            model.pending.entry(frame).or_default().push(writes);
                        }
                    }
                }
                Op::Bad { ahead, kind } => {
                    let frame = model.this + ahead as u32 + 3;
                    let (writes, check): (Vec<ParamWrite>, fn(&TxnError) -> bool) = match kind {
                        0 => (vec![ParamWrite::new(p::EXPOS, 5), ParamWrite::new(ParamId(999), 1)], |e| matches!(e, TxnError::UnknownParameter(_))),
                        1 => (vec![ParamWrite::new(p::GAINR, params::GAIN_ONE), ParamWrite::new(p::ACTUAL_WIDTH, 1)], |e| matches!(e, TxnError::ReadOnly { .. })),
                        2 => (vec![ParamWrite::new(p::QUALITY, 50), ParamWrite::new(p::QUALITY, 101)], |e| matches!(e, TxnError::OutOfRange { .. })),
                        _ => (vec![ParamWrite::new(p::QUALITY, 50)], |e| matches!(e, TxnError::TooEarly { .. })),
                    };
                    let frame = if kind == 3 { model.this + MAX_FUTURE_FRAMES + 1 } else { frame };
                    let got = pp.apply(TargetFrame::Absolute(FrameNo(frame)), &writes);
                    prop_assert!(matches!(&got, Err(e) if check(e)), "{:?}", got);
                }
                Op::Advance(n) => {
                    for _ in 0..n {
                        model.advance();
                        pp.sequencers().frame = FrameNo(model.this);
                        pp.on_frame_sync(FrameNo(model.this), model.this as u64 * 1000);
                    }
                }
            }
            // Every user parameter of every frame in reach, and beyond the ring via `get`.
            for ahead in 0..40u32 {
                let frame = model.this + ahead;
                let got = pp.get(FrameNo(frame), &PARAMS).unwrap();
                let want: Vec<u32> = PARAMS.iter().map(|&id| model.expected(id, frame)).collect();
                prop_assert_eq!(&got, &want, "frame {} (this {})", frame, model.this);
            }
            // Frames already past, from the past ring (the parameters it keeps).
            let kept: Vec<ParamId> = PARAMS.iter().copied().filter(|id| PAST_PARAMS.contains(id)).collect();
            for back in 1..=5u32.min(model.this - start) {
                let frame = model.this - back;
                let got = pp.get(FrameNo(frame), &kept).unwrap();
                let want: Vec<u32> = kept.iter().map(|&id| model.value(id, frame)).collect();
                prop_assert_eq!(&got, &want, "past frame {}", frame);
            }
        }
    }
}
