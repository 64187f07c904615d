//! camd's register map against Elphel's own x393 parameter file.
//!
//! `daemon/src/hw/regmap.rs` says, constant by constant, which values follow the x393
//! bitstream. These tests read the x393 RTL that `common::rtl` finds: the Verilog parameters
//! of `includes/x393_parameters.vh` and the parameter defaults of the two sequencer modules
//! (`util_modules/cmd_frame_sequencer.v`, `sensor/sensor_i2c.v`). For every constant that
//! claims x393 origin, a row of the table below names the x393 expression that gives it; the
//! test evaluates it and compares. The parameters are 32-bit *word* addresses (as camd's
//! constants are), bit numbers and counts, so each row says how it converts: offsets within a
//! block, `1 << bit` masks, codes in a field, and bytes = words × 4 for the byte addresses that
//! regmap.rs quotes in its doc comments. camd's own blocks (`ext`, `tileproc`) must stay clear
//! of every address window the parameter file defines. `-- --nocapture` prints the tables.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use camd::hw::regmap::{self, cmdseq, cmprs, ext, global, i2c, sensor, status, tileproc};

const TEST: &str = "x393_address_map";
const VH: &str = "includes/x393_parameters.vh";
const CMDSEQ_V: &str = "util_modules/cmd_frame_sequencer.v";
const I2C_V: &str = "sensor/sensor_i2c.v";
/// x393 word addresses are `AXI_WR_ADDR_BITS` = 14 bits wide; the control-space modules decode
/// the low 11 (their masks are `'h7xx`).
const WORD_BITS_MASK: i64 = 0x3fff;
const CONTROL_BITS_MASK: i64 = 0x7ff;

// ---------------------------------------------------------------------------------------------
// A small reader of Verilog `parameter NAME = value` lines.

struct Def {
    expr: String,
    line: usize,
}

/// The `parameter NAME = value` lines of one Verilog file (comments removed), by name. A name
/// defined in several `ifdef` branches keeps all its definitions; using it is an error when
/// they differ. Values are kept as text and evaluated when asked for.
struct Params {
    file: &'static str,
    defs: BTreeMap<String, Vec<Def>>,
}

impl Params {
    fn parse(file: &'static str, text: &str) -> Params {
        let mut defs: BTreeMap<String, Vec<Def>> = BTreeMap::new();
        let mut in_block_comment = false;
        for (index, raw) in text.lines().enumerate() {
            let code = strip_comments(raw, &mut in_block_comment);
            let Some(rest) = code.trim_start().strip_prefix("parameter") else {
                continue;
            };
            if !rest.starts_with(char::is_whitespace) {
                continue;
            }
            let Some((lhs, rhs)) = rest.split_once('=') else {
                continue;
            };
            // `parameter [1:0] NAME`, `parameter integer NAME`: the name is the last word.
            let Some(name) = lhs.split_whitespace().last().filter(|n| is_ident(n)) else {
                continue;
            };
            let expr = rhs.trim().trim_end_matches(',').trim();
            defs.entry(name.to_string()).or_default().push(Def {
                expr: expr.to_string(),
                line: index + 1,
            });
        }
        Params { file, defs }
    }
}

fn is_ident(word: &str) -> bool {
    let mut chars = word.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// `line` without `//` and `/* … */` comments; `in_block` carries an open `/*` across lines.
fn strip_comments(line: &str, in_block: &mut bool) -> String {
    let mut out = String::new();
    let mut rest = line;
    loop {
        if *in_block {
            let Some(end) = rest.find("*/") else {
                return out;
            };
            rest = &rest[end + 2..];
            *in_block = false;
        }
        let line_start = rest.find("//");
        match rest.find("/*") {
            Some(block_start) if line_start.is_none_or(|l| block_start < l) => {
                out.push_str(&rest[..block_start]);
                out.push(' ');
                rest = &rest[block_start + 2..];
                *in_block = true;
            }
            _ => {
                out.push_str(&rest[..line_start.unwrap_or(rest.len())]);
                return out;
            }
        }
    }
}

/// Where names are looked up: a module's own defaults first, then the parameter file.
struct Scope<'a> {
    layers: Vec<&'a Params>,
}

impl Scope<'_> {
    fn def(&self, name: &str) -> Result<(&Params, &Def), String> {
        for params in &self.layers {
            let Some(defs) = params.defs.get(name) else {
                continue;
            };
            if defs.iter().any(|d| d.expr != defs[0].expr) {
                let lines: Vec<String> = defs.iter().map(|d| d.line.to_string()).collect();
                return Err(format!(
                    "{name} has different definitions in {} (lines {})",
                    params.file,
                    lines.join(", ")
                ));
            }
            return Ok((params, &defs[0]));
        }
        let files: Vec<&str> = self.layers.iter().map(|p| p.file).collect();
        Err(format!("{name} is not defined in {}", files.join(" or ")))
    }

    fn value(&self, name: &str) -> Result<i64, String> {
        self.value_at(name, 0)
    }

    fn value_at(&self, name: &str, depth: usize) -> Result<i64, String> {
        if depth > 16 {
            return Err(format!("{name}: definitions nest too deep"));
        }
        let (_, def) = self.def(name)?;
        eval(&def.expr, &|n| self.value_at(n, depth + 1))
            .map_err(|e| format!("{name} = {}: {e}", def.expr))
    }

    fn eval(&self, expr: &str) -> Result<i64, String> {
        eval(expr, &|n| self.value_at(n, 1))
    }

    /// `NAME = text (file:line)`, for messages.
    fn cite(&self, name: &str) -> String {
        match self.def(name) {
            Ok((params, def)) => format!("{name} = {} ({}:{})", def.expr, params.file, def.line),
            Err(e) => e,
        }
    }

    /// Every parameter an expression names, cited.
    fn cite_all(&self, expr: &str) -> String {
        let mut seen = BTreeSet::new();
        let cites: Vec<String> = tokenize(expr)
            .unwrap_or_default()
            .into_iter()
            .filter_map(|t| match t {
                Tok::Ident(name) if seen.insert(name.clone()) => Some(self.cite(&name)),
                _ => None,
            })
            .collect();
        cites.join("; ")
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(i64),
    Ident(String),
    Op(&'static str),
}

/// Verilog literals (`14`, `'h400`, `32'h0c00`, `6'b110100`, `4'd2`), names, `+ - * / << >> & |
/// ~ ( )`. Anything else (strings, macros, reals) is an error for the line that uses it.
fn tokenize(expr: &str) -> Result<Vec<Tok>, String> {
    let b = expr.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c.is_ascii_whitespace() {
            i += 1;
        } else if c.is_ascii_alphabetic() || c == b'_' {
            let start = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                i += 1;
            }
            out.push(Tok::Ident(expr[start..i].to_string()));
        } else if c.is_ascii_digit() || c == b'\'' {
            let start = i;
            while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'_') {
                i += 1;
            }
            let (digits, radix) = if b.get(i) == Some(&b'\'') {
                i += 1;
                if matches!(b.get(i), Some(b's' | b'S')) {
                    i += 1;
                }
                let radix = match b.get(i).map(u8::to_ascii_lowercase) {
                    Some(b'h') => 16,
                    Some(b'd') => 10,
                    Some(b'b') => 2,
                    Some(b'o') => 8,
                    _ => return Err(format!("cannot read the literal in `{expr}`")),
                };
                i += 1;
                let digits_start = i;
                while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                    i += 1;
                }
                (&expr[digits_start..i], radix)
            } else {
                (&expr[start..i], 10)
            };
            let digits: String = digits.chars().filter(|&c| c != '_').collect();
            let value = i64::from_str_radix(&digits, radix)
                .map_err(|_| format!("cannot read the literal `{}`", &expr[start..i]))?;
            out.push(Tok::Num(value));
        } else {
            let op = match (c, b.get(i + 1)) {
                (b'<', Some(b'<')) => "<<",
                (b'>', Some(b'>')) => ">>",
                (b'+', _) => "+",
                (b'-', _) => "-",
                (b'*', _) => "*",
                (b'/', _) => "/",
                (b'&', _) => "&",
                (b'|', _) => "|",
                (b'~', _) => "~",
                (b'(', _) => "(",
                (b')', _) => ")",
                _ => return Err(format!("cannot read `{}` in `{expr}`", c as char)),
            };
            i += op.len();
            out.push(Tok::Op(op));
        }
    }
    Ok(out)
}

type Lookup<'a> = &'a dyn Fn(&str) -> Result<i64, String>;

fn eval(expr: &str, lookup: Lookup) -> Result<i64, String> {
    let mut parser = ExprParser {
        tokens: tokenize(expr)?,
        pos: 0,
        lookup,
    };
    let value = parser.binary(0)?;
    match parser.tokens.get(parser.pos) {
        None => Ok(value),
        Some(t) => Err(format!("unexpected {t:?} in `{expr}`")),
    }
}

struct ExprParser<'a> {
    tokens: Vec<Tok>,
    pos: usize,
    lookup: Lookup<'a>,
}

impl ExprParser<'_> {
    /// Binary operators by Verilog precedence, loosest first.
    const LEVELS: [&'static [&'static str]; 5] =
        [&["|"], &["&"], &["<<", ">>"], &["+", "-"], &["*", "/"]];

    fn op(&self) -> Option<&'static str> {
        match self.tokens.get(self.pos) {
            Some(Tok::Op(op)) => Some(op),
            _ => None,
        }
    }

    fn binary(&mut self, level: usize) -> Result<i64, String> {
        if level == Self::LEVELS.len() {
            return self.unary();
        }
        let mut left = self.binary(level + 1)?;
        while let Some(op) = self.op().filter(|op| Self::LEVELS[level].contains(op)) {
            self.pos += 1;
            let right = self.binary(level + 1)?;
            let shift = || u32::try_from(right).ok().filter(|&s| s < 63);
            left = match op {
                "|" => left | right,
                "&" => left & right,
                "<<" => shift().map(|s| left << s).ok_or("shift out of range")?,
                ">>" => shift().map(|s| left >> s).ok_or("shift out of range")?,
                "+" => left + right,
                "-" => left - right,
                "*" => left * right,
                _ => left.checked_div(right).ok_or("division by zero")?,
            };
        }
        Ok(left)
    }

    fn unary(&mut self) -> Result<i64, String> {
        let token = self.tokens.get(self.pos).cloned();
        self.pos += 1;
        match token {
            Some(Tok::Op("~")) => Ok(!self.unary()?),
            Some(Tok::Op("-")) => Ok(-self.unary()?),
            Some(Tok::Op("(")) => {
                let value = self.binary(0)?;
                if self.op() != Some(")") {
                    return Err("missing `)`".into());
                }
                self.pos += 1;
                Ok(value)
            }
            Some(Tok::Num(value)) => Ok(value),
            Some(Tok::Ident(name)) => (self.lookup)(&name),
            other => Err(format!("expected a value, found {other:?}")),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The x393 sources and the table of camd constants that claim to follow them.

struct Sources {
    vh: Params,
    cmdseq: Params,
    i2c: Params,
}

impl Sources {
    fn parse(vh: &str, cmdseq: &str, i2c: &str) -> Sources {
        Sources {
            vh: Params::parse(VH, vh),
            cmdseq: Params::parse(CMDSEQ_V, cmdseq),
            i2c: Params::parse(I2C_V, i2c),
        }
    }

    fn read(dir: &Path) -> Sources {
        let read = |file: &str| {
            std::fs::read_to_string(dir.join(file))
                .unwrap_or_else(|e| panic!("{TEST}: read {}: {e}", dir.join(file).display()))
        };
        Sources::parse(&read(VH), &read(CMDSEQ_V), &read(I2C_V))
    }

    /// Names of a module's rows resolve to its own defaults, then to the parameter file.
    fn scope(&self, source: &str) -> Scope<'_> {
        let layers = match source {
            CMDSEQ_V => vec![&self.cmdseq, &self.vh],
            I2C_V => vec![&self.i2c, &self.vh],
            _ => vec![&self.vh],
        };
        Scope { layers }
    }
}

/// One comparison: camd's value and the x393 expression it must equal.
struct Check {
    camd: String,
    value: i64,
    x393: String,
    source: &'static str,
    how: &'static str,
}

impl Check {
    fn key(&self) -> String {
        format!("{} = {} [{}]", self.camd, self.x393, self.source)
    }
}

#[derive(Default)]
struct Table(Vec<Check>);

impl Table {
    fn row(
        &mut self,
        source: &'static str,
        camd: impl Into<String>,
        value: i64,
        x393: impl Into<String>,
        how: &'static str,
    ) {
        self.0.push(Check {
            camd: camd.into(),
            value,
            x393: x393.into(),
            source,
            how,
        });
    }
}

const WORD: &str = "word address";
const OFFSET: &str = "word offset in the block";
const BIT: &str = "mask 1 << bit";
const DOC_BYTE: &str = "byte address in a regmap.rs doc = word × 4";

/// The command-sequencer rows: from the parameter file and again from the module's defaults.
#[rustfmt::skip]
fn cmdseq_rows(t: &mut Table, source: &'static str) {
    t.row(source, "regmap::WORD_ADDR_BITS", regmap::WORD_ADDR_BITS as i64, "AXI_WR_ADDR_BITS", "bits of a word address");
    t.row(source, "regmap::SEQ_PAGE_WORDS", regmap::SEQ_PAGE_WORDS as i64, "CMDFRAMESEQ_DEPTH", "RAM words per page");
    t.row(source, "regmap::SEQ_SLOTS", regmap::SEQ_SLOTS as i64, "CMDFRAMESEQ_DEPTH - 1", "a full page's pointer wraps to empty");
    t.row(source, "regmap::SEQ_MAX_AHEAD", regmap::SEQ_MAX_AHEAD as i64, "CMDFRAMESEQ_CTRL - CMDFRAMESEQ_REL - 1", "relative pages after ASAP");
    t.row(source, "cmdseq::ABS", cmdseq::ABS as i64, "CMDFRAMESEQ_ABS", OFFSET);
    t.row(source, "cmdseq::REL", cmdseq::REL as i64, "CMDFRAMESEQ_REL", OFFSET);
    t.row(source, "cmdseq::CTRL", cmdseq::CTRL as i64, "CMDFRAMESEQ_CTRL", OFFSET);
    t.row(source, "cmdseq::CTRL + 1 (block size)", cmdseq::CTRL as i64 + 1, "(~CMDFRAMESEQ_MASK & 'h7ff) + 1", "words decoded by the mask");
    t.row(source, "cmdseq::CTRL_RESET", cmdseq::CTRL_RESET as i64, "1 << CMDFRAMESEQ_RST_BIT", BIT);
    t.row(source, "cmdseq::CTRL_RUN", cmdseq::CTRL_RUN as i64, "(1 << CMDFRAMESEQ_RUN_BIT) | (1 << (CMDFRAMESEQ_RUN_BIT - 1))", "set bit RUN_BIT, run = 1 in RUN_BIT-1");
    t.row(source, "cmdseq::CTRL_STOP", cmdseq::CTRL_STOP as i64, "1 << CMDFRAMESEQ_RUN_BIT", "set bit RUN_BIT, run = 0");
    t.row(source, "cmdseq::CTRL_IRQ_CLEAR", cmdseq::CTRL_IRQ_CLEAR as i64, "1 << CMDFRAMESEQ_IRQ_BIT", "code 1 in [IRQ_BIT+1:IRQ_BIT]");
    t.row(source, "cmdseq::CTRL_IRQ_DISABLE", cmdseq::CTRL_IRQ_DISABLE as i64, "2 << CMDFRAMESEQ_IRQ_BIT", "code 2 in [IRQ_BIT+1:IRQ_BIT]");
    t.row(source, "cmdseq::CTRL_IRQ_ENABLE", cmdseq::CTRL_IRQ_ENABLE as i64, "3 << CMDFRAMESEQ_IRQ_BIT", "code 3 in [IRQ_BIT+1:IRQ_BIT]");
}

/// The I²C-sequencer control rows: from the parameter file and again from the module's defaults.
#[rustfmt::skip]
fn i2c_rows(t: &mut Table, source: &'static str) {
    t.row(source, "regmap::SEQ_PAGES", regmap::SEQ_PAGES as i64, "1 << NUM_FRAME_BITS", "pages = frame numbers");
    t.row(source, "i2c::MODE_SHIFT", i2c::MODE_SHIFT as i64, "SENSI2C_CMD_TAND", "low bit of the mode field [TABLE:TAND]");
    t.row(source, "i2c::MODE_TABLE_DATA", i2c::MODE_TABLE_DATA as i64, "1 << (SENSI2C_CMD_TABLE - SENSI2C_CMD_TAND)", "mode code: TABLE = 1, TAND = 0");
    t.row(source, "i2c::MODE_TABLE_ADDR", i2c::MODE_TABLE_ADDR as i64, "(1 << (SENSI2C_CMD_TABLE - SENSI2C_CMD_TAND)) | 1", "mode code: TABLE = 1, TAND = 1");
    t.row(source, "i2c::CTRL_RESET", i2c::CTRL_RESET as i64, "1 << SENSI2C_CMD_RESET", BIT);
    t.row(source, "i2c::CTRL_RUN", i2c::CTRL_RUN as i64, "(1 << SENSI2C_CMD_RUN) | (1 << (SENSI2C_CMD_RUN - SENSI2C_CMD_RUN_PBITS))", "set bit RUN, run = 1 below it");
    t.row(source, "i2c::CTRL_STOP", i2c::CTRL_STOP as i64, "1 << SENSI2C_CMD_RUN", "set bit RUN, run = 0");
}

/// Every regmap.rs constant that says it follows x393, with the x393 expression it must equal.
#[rustfmt::skip]
fn checks() -> Vec<Check> {
    let mut t = Table::default();
    let ports = regmap::PORTS;

    // Word addresses and sequencer geometry.
    t.row(VH, "regmap::WORD_ADDR_MASK", regmap::WORD_ADDR_MASK as i64, "(1 << AXI_WR_ADDR_BITS) - 1", "mask");
    t.row(VH, "regmap::REGS_BYTES", regmap::REGS_BYTES as i64, "(1 << AXI_WR_ADDR_BITS) * 4", "bytes = words × 4");
    t.row(VH, "regmap::SEQ_PAGES (absolute page words)", regmap::SEQ_PAGES as i64, "CMDFRAMESEQ_REL - CMDFRAMESEQ_ABS", "words 0x00..0x0f");
    cmdseq_rows(&mut t, VH);
    i2c_rows(&mut t, VH);

    // Sensor channel block.
    for p in 0..ports {
        t.row(VH, format!("sensor::base({p})"), sensor::base(p) as i64, format!("SENSOR_GROUP_ADDR + {p} * SENSOR_BASE_INC"), WORD);
    }
    t.row(VH, "sensor::MODE", sensor::MODE as i64, "SENSOR_CTRL_RADDR", OFFSET);
    t.row(VH, "sensor::I2C_CTRL", sensor::I2C_CTRL as i64, "SENSI2C_CTRL_RADDR + SENSI2C_CTRL", OFFSET);
    t.row(VH, "sensor::I2C_ABS", sensor::I2C_ABS as i64, "SENSI2C_ABS_RADDR", OFFSET);
    t.row(VH, "sensor::I2C_REL", sensor::I2C_REL as i64, "SENSI2C_REL_RADDR", OFFSET);
    t.row(VH, "sensor::I2C_REL - sensor::I2C_ABS", (sensor::I2C_REL - sensor::I2C_ABS) as i64, "(~SENSI2C_ADDR_MASK & 'h7ff) + 1", "words decoded by the mask");
    t.row(VH, "sensor::HIST_LT0", sensor::HIST_LT0 as i64, "HISTOGRAM_RADDR0 + HISTOGRAM_LEFT_TOP", OFFSET);
    t.row(VH, "sensor::HIST_WH0", sensor::HIST_WH0 as i64, "HISTOGRAM_RADDR0 + HISTOGRAM_WIDTH_HEIGHT", OFFSET);
    t.row(VH, "sensor::GAMMA_CTRL", sensor::GAMMA_CTRL as i64, "SENS_GAMMA_RADDR + SENS_GAMMA_CTRL", OFFSET);
    t.row(VH, "doc of sensor::HIST_LT0: 0x10c0 byte", 0x10c0, "(SENSOR_GROUP_ADDR + HISTOGRAM_RADDR0 + HISTOGRAM_LEFT_TOP) * 4", DOC_BYTE);
    t.row(VH, "doc of sensor::GAMMA_CTRL: 0x10e0 byte", 0x10e0, "(SENSOR_GROUP_ADDR + SENS_GAMMA_RADDR + SENS_GAMMA_CTRL) * 4", DOC_BYTE);

    // Compressor channel block.
    for p in 0..ports {
        t.row(VH, format!("cmprs::base({p})"), cmprs::base(p) as i64, format!("CMPRS_GROUP_ADDR + {p} * CMPRS_BASE_INC"), WORD);
    }
    t.row(VH, "cmprs::CONTROL", cmprs::CONTROL as i64, "CMPRS_CONTROL_REG", OFFSET);
    t.row(VH, "cmprs::STATUS_CTRL", cmprs::STATUS_CTRL as i64, "CMPRS_STATUS_CNTRL", OFFSET);
    t.row(VH, "cmprs::FORMAT", cmprs::FORMAT as i64, "CMPRS_FORMAT", OFFSET);
    t.row(VH, "cmprs::COLOR_SAT", cmprs::COLOR_SAT as i64, "CMPRS_COLOR_SATURATION", OFFSET);
    t.row(VH, "cmprs::CORING", cmprs::CORING as i64, "CMPRS_CORING_MODE", OFFSET);
    t.row(VH, "cmprs::INTERRUPTS", cmprs::INTERRUPTS as i64, "CMPRS_INTERRUPTS", OFFSET);
    t.row(VH, "cmprs::TABLES_DATA", cmprs::TABLES_DATA as i64, "CMPRS_TABLES", "offset; py393 writes data here");
    t.row(VH, "cmprs::TABLES_ADDR", cmprs::TABLES_ADDR as i64, "CMPRS_TABLES + 1", "offset; py393 writes the address here");
    t.row(VH, "cmprs::TABLES_ADDR + 1 (registers)", cmprs::TABLES_ADDR as i64 + 1, "(~CMPRS_MASK & 'h7ff) + 1", "words decoded by the mask");

    // Global block: RTC and camsync.
    t.row(VH, "global::RTC_USEC", global::RTC_USEC as i64, "RTC_ADDR + RTC_SET_USEC", WORD);
    t.row(VH, "global::RTC_SEC_SET", global::RTC_SEC_SET as i64, "RTC_ADDR + RTC_SET_SEC", WORD);
    t.row(VH, "global::TRIG_PERIOD", global::TRIG_PERIOD as i64, "CAMSYNC_ADDR + CAMSYNC_TRIG_PERIOD", WORD);
    for p in 0..ports {
        t.row(VH, format!("global::trig_delay({p})"), global::trig_delay(p) as i64, format!("CAMSYNC_ADDR + CAMSYNC_TRIG_DELAY{p}"), WORD);
    }
    t.row(VH, "doc of global::trig_delay: 0x1c30 byte", 0x1c30, "(CAMSYNC_ADDR + CAMSYNC_TRIG_DELAY0) * 4", DOC_BYTE);

    // Command sequencer bases.
    for p in 0..ports {
        t.row(VH, format!("cmdseq::base({p})"), cmdseq::base(p) as i64, format!("CMDFRAMESEQ_ADDR_BASE + {p} * CMDFRAMESEQ_ADDR_INC"), WORD);
    }

    // Status block.
    for p in 0..ports {
        t.row(VH, format!("status::cmprs({p})"), status::cmprs(p) as i64, format!("STATUS_ADDR + CMPRS_STATUS_REG_BASE + {p} * CMPRS_STATUS_REG_INC"), WORD);
    }
    for p in 0..ports {
        t.row(VH, format!("status::cmprs_pointer({p})"), status::cmprs_pointer(p) as i64, format!("STATUS_ADDR + CMPRS_AFIMUX_REG_ADDR0 + {p}"), "word; one per channel (\"uses 4 locations\")");
    }
    for p in 0..ports {
        t.row(VH, format!("status::i2c({p})"), status::i2c(p) as i64, format!("STATUS_ADDR + SENSI2C_STATUS_REG_BASE + {p} * SENSI2C_STATUS_REG_INC + SENSI2C_STATUS_REG_REL"), WORD);
    }
    t.row(VH, "status::CMDSEQMUX", status::CMDSEQMUX as i64, "STATUS_ADDR + CMDSEQMUX_STATUS", WORD);
    t.row(VH, "doc of status: 0x2000 byte", 0x2000, "STATUS_ADDR * 4", DOC_BYTE);
    t.row(VH, "doc of status::cmprs: 0x2040 byte", 0x2040, "(STATUS_ADDR + CMPRS_STATUS_REG_BASE) * 4", DOC_BYTE);
    t.row(VH, "doc of status::cmprs_pointer: 0x2060 byte", 0x2060, "(STATUS_ADDR + CMPRS_AFIMUX_REG_ADDR0) * 4", DOC_BYTE);
    t.row(VH, "doc of status::i2c: 0x2080 byte", 0x2080, "(STATUS_ADDR + SENSI2C_STATUS_REG_BASE) * 4", DOC_BYTE);
    t.row(VH, "doc of status::i2c: 8 bytes per port", 8, "SENSI2C_STATUS_REG_INC * 4", DOC_BYTE);
    t.row(VH, "doc of status::CMDSEQMUX: 0x20e0 byte", 0x20e0, "(STATUS_ADDR + CMDSEQMUX_STATUS) * 4", DOC_BYTE);

    // The module defaults, which the parameter file overrides when the bitstream is built: the
    // same values must come out of them.
    t.row(CMDSEQ_V, "cmdseq::base(0)", cmdseq::base(0) as i64, "CMDFRAMESEQ_ADDR", WORD);
    cmdseq_rows(&mut t, CMDSEQ_V);
    t.row(I2C_V, "sensor::base(0) + sensor::I2C_CTRL", (sensor::base(0) + sensor::I2C_CTRL) as i64, "SENSI2C_CTRL_ADDR + SENSI2C_CTRL", WORD);
    t.row(I2C_V, "sensor::base(0) + sensor::I2C_ABS", (sensor::base(0) + sensor::I2C_ABS) as i64, "SENSI2C_ABS_ADDR", WORD);
    t.row(I2C_V, "sensor::base(0) + sensor::I2C_REL", (sensor::base(0) + sensor::I2C_REL) as i64, "SENSI2C_REL_ADDR", WORD);
    t.row(I2C_V, "status::i2c(0)", status::i2c(0) as i64, "STATUS_ADDR + SENSI2C_STATUS_REG", "word (STATUS_ADDR from the .vh)");
    i2c_rows(&mut t, I2C_V);
    t.0
}

/// regmap.rs constants that say they follow x393 where the parameter file has no parameter to
/// compare with: (camd constant, its claim, what x393_parameters.vh has instead).
const NOT_IN_VH: [(&str, &str, &str); 6] = [
    (
        "regmap::PORTS = 4",
        "\"Sensor ports of the x393\"",
        "no parameter counts sensor ports; the per-port status parameters say \"4 locations\"",
    ),
    (
        "cmprs::IRQ_CLEAR/IRQ_DISABLE/IRQ_ENABLE = 1/2/3",
        "\"(x393)\"",
        "the compressor's interrupt codes are not parameters (its RTL is not in this tree); cmd_frame_sequencer.v uses the same 1/2/3",
    ),
    (
        "cmprs::RunMode 0 stop, 1 single, 2 run, 3 reset",
        "\"as Elphel's COMPRESSOR_RUN parameter\"",
        "a driver (framepars) parameter, not RTL; see CMPRS_CBIT_RUN below",
    ),
    (
        "global::TRIG_PERIOD values 0 / 1 / 2..255 / >= 256",
        "\"x393 semantics\"",
        "meanings of the period value; only the address is a parameter (checked)",
    ),
    (
        "i2c::MODE_TABLE_ADDR address in [7:0], TABLE_ENTRIES = 256",
        "x393 table address",
        "only in the comment of SENSI2C_CMD_TAND (\"write table address (8 bits)\")",
    ),
    (
        "global block at word 0x700 (byte 0x1c00)",
        "doc comment of regmap::global",
        "no parameter names that block; its words are GPIO_ADDR, CMDSEQMUX_ADDR, RTC_ADDR, CAMSYNC_ADDR",
    ),
];

/// Fields whose layout regmap.rs or docs/registers.md declare camd's own, with the x393
/// parameters that lay the same register out differently (for the reader; not compared).
const CAMD_LAYOUTS: [(&str, &[&str]); 4] = [
    (
        "sensor::MODE bits (MODE_ENABLE 1 << 0, MODE_HIST 1 << 1)",
        &["SENSOR_HIST_EN_BITS", "SENSOR_CHN_EN_BIT"],
    ),
    (
        "cmprs::CONTROL run mode in [1:0] (cmprs::RunMode)",
        &[
            "CMPRS_CBIT_RUN",
            "CMPRS_CBIT_RUN_BITS",
            "CMPRS_CBIT_RUN_RST",
            "CMPRS_CBIT_RUN_STANDALONE",
            "CMPRS_CBIT_RUN_ENABLE",
        ],
    ),
    (
        "cmprs::Format (colour, Bayer shift, quality)",
        &["CMPRS_FRMT_MBCM1", "CMPRS_FRMT_MBRM1", "CMPRS_FRMT_LMARG"],
    ),
    (
        "i2c::TableEntry ([6:0] slave, [11:8] bytes, [19:12] SCL divider; doc: \"x393 `dly`\")",
        &[
            "SENSI2C_TBL_SA",
            "SENSI2C_TBL_NBWR",
            "SENSI2C_TBL_DLY",
            "SENSI2C_TBL_DLY_BITS",
        ],
    ),
];

// ---------------------------------------------------------------------------------------------
// Comparing.

struct Outcome<'a> {
    check: &'a Check,
    x393: Result<i64, String>,
    cites: String,
}

impl Outcome<'_> {
    fn ok(&self) -> bool {
        self.x393 == Ok(self.check.value)
    }

    /// camd − x393, for a mismatch between two values.
    fn departs_by(&self) -> Option<i64> {
        self.x393.as_ref().ok().map(|x| self.check.value - x)
    }

    fn message(&self) -> String {
        let c = self.check;
        match &self.x393 {
            Ok(x) => format!(
                "{} = {} in camd, but x393 {} = {} [{}]; camd departs by {}. {}",
                c.camd,
                hex(c.value),
                c.x393,
                hex(*x),
                c.how,
                signed_hex(c.value - x),
                self.cites
            ),
            Err(e) => format!(
                "{}: the x393 side `{}` cannot be evaluated: {e}",
                c.camd, c.x393
            ),
        }
    }
}

fn compare<'a>(checks: &'a [Check], sources: &Sources) -> Vec<Outcome<'a>> {
    checks
        .iter()
        .map(|check| {
            let scope = sources.scope(check.source);
            Outcome {
                check,
                x393: scope.eval(&check.x393),
                cites: scope.cite_all(&check.x393),
            }
        })
        .collect()
}

fn hex(v: i64) -> String {
    if v < 0 {
        format!("-{:#x}", -v)
    } else {
        format!("{v:#x}")
    }
}

fn signed_hex(v: i64) -> String {
    if v < 0 { hex(v) } else { format!("+{v:#x}") }
}

fn print_table(outcomes: &[Outcome]) {
    eprintln!(
        "{:<44} {:>9} {:>9}  {:<4} {:<21} {:<58} conversion",
        "camd constant", "camd", "x393", "", "source", "x393 expression"
    );
    for o in outcomes {
        let c = o.check;
        let x393 = o
            .x393
            .as_ref()
            .map_or_else(|_| "?".to_string(), |x| hex(*x));
        let verdict = if o.ok() { "ok" } else { "DIFF" };
        let source = c.source.rsplit('/').next().unwrap_or(c.source);
        eprintln!(
            "{:<44} {:>9} {:>9}  {:<4} {:<21} {:<58} {}",
            c.camd,
            hex(c.value),
            x393,
            verdict,
            source,
            c.x393,
            c.how
        );
    }
}

// ---------------------------------------------------------------------------------------------
// x393 address windows, for the camd-only blocks.

struct Window {
    name: String,
    lo: i64,
    hi: i64,
    from: String,
}

/// Every address window the parameter file lets one derive, as inclusive word ranges:
/// 1. the top-level AXI windows: each mask with bits above the 11-bit control space (`CONTROL`,
///    `STATUS`, the memory controller's buffers) paired with its base(s);
/// 2. control-space modules: each `X_ADDR` / `X_ADDR_BASE` with an `X_ADDR_MASK` / `X_MASK`
///    (times the ports when an `X_ADDR_INC` exists), inside `CONTROL_ADDR`;
/// 3. the per-port groups that have no mask of their own, and the status registers.
fn x393_windows(vh: &Scope) -> Vec<Window> {
    let params = vh.layers[0];
    let names: Vec<&str> = params.defs.keys().map(String::as_str).collect();
    let value = |name: &str| vh.value(name).ok();
    let mut out = Vec::new();

    let mut top_level = BTreeSet::new();
    for &mask_name in names.iter().filter(|n| n.ends_with("_MASK")) {
        let Some(mask) = value(mask_name).filter(|&m| m > CONTROL_BITS_MASK) else {
            continue;
        };
        let stem = mask_name.strip_suffix("_MASK").unwrap_or(mask_name);
        // `CONTROL_ADDR_MASK` masks `CONTROL_ADDR`; `MCONTR_WR_MASK` masks every
        // `MCONTR_*_WR_ADDR` (the command-sequence memory and the buffers).
        let bases: Vec<&str> = if params.defs.contains_key(stem) {
            vec![stem]
        } else {
            let (first, rest) = stem.split_once('_').unwrap_or((stem, ""));
            let (prefix, suffix) = (format!("{first}_"), format!("_{rest}_ADDR"));
            names
                .iter()
                .copied()
                .filter(|n| n.starts_with(&prefix) && n.ends_with(&suffix))
                .collect()
        };
        assert!(
            !bases.is_empty(),
            "{TEST}: {} masks no address this test can pair it with",
            vh.cite(mask_name)
        );
        for base_name in bases {
            let base = vh
                .value(base_name)
                .unwrap_or_else(|e| panic!("{TEST}: {e}"));
            let lo = base & mask;
            out.push(Window {
                name: base_name.to_string(),
                lo,
                hi: lo | (!mask & WORD_BITS_MASK),
                from: format!("{}; {}", vh.cite(base_name), vh.cite(mask_name)),
            });
            top_level.insert(base_name);
        }
    }

    let control = vh
        .value("CONTROL_ADDR")
        .unwrap_or_else(|e| panic!("{TEST}: {e}"));
    for &name in &names {
        if top_level.contains(name) {
            continue;
        }
        let Some(stem) = name
            .strip_suffix("_ADDR_BASE")
            .or_else(|| name.strip_suffix("_ADDR"))
        else {
            continue;
        };
        let Some(mask_name) = [format!("{name}_MASK"), format!("{stem}_MASK")]
            .into_iter()
            .find(|m| params.defs.contains_key(m))
        else {
            continue;
        };
        let (Some(base), Some(mask)) = (value(name), value(&mask_name)) else {
            continue;
        };
        if mask > CONTROL_BITS_MASK {
            continue;
        }
        let lo = control + (base & mask & CONTROL_BITS_MASK);
        let mut hi = lo + (!mask & CONTROL_BITS_MASK);
        let mut from = format!("{}; {}", vh.cite(name), vh.cite(&mask_name));
        let inc_name = format!("{stem}_ADDR_INC");
        if let Some(inc) = value(&inc_name) {
            hi += inc * (regmap::PORTS as i64 - 1);
            from = format!("{from}; {} × {} ports", vh.cite(&inc_name), regmap::PORTS);
        }
        out.push(Window {
            name: name.to_string(),
            lo,
            hi,
            from,
        });
    }

    let ports = regmap::PORTS;
    let groups = [
        (
            "SENSOR_GROUP_ADDR",
            "SENSOR_GROUP_ADDR".to_string(),
            format!("SENSOR_GROUP_ADDR + {ports} * SENSOR_BASE_INC - 1"),
        ),
        (
            "CMPRS_GROUP_ADDR",
            "CMPRS_GROUP_ADDR".to_string(),
            "CMPRS_GROUP_ADDR + CMPRS_AFIMUX_RADDR1 + (~CMPRS_AFIMUX_MASK & 'h7ff)".to_string(),
        ),
        (
            "status registers",
            "STATUS_ADDR".to_string(),
            "STATUS_ADDR + (1 << STATUS_DEPTH) - 1".to_string(),
        ),
    ];
    for (name, lo, hi) in groups {
        let eval = |e: &str| {
            vh.eval(e)
                .unwrap_or_else(|err| panic!("{TEST}: {name}: {err}"))
        };
        out.push(Window {
            name: name.to_string(),
            lo: eval(&lo),
            hi: eval(&hi),
            from: format!("{lo} ..= {hi}: {}", vh.cite_all(&hi)),
        });
    }
    out
}

/// camd's own blocks (docs/registers.md): name, first and last word.
fn camd_blocks() -> [(&'static str, i64, i64); 2] {
    [
        (
            "ext",
            ext::ID as i64,
            ext::port_base(regmap::PORTS - 1) as i64 + 0xf,
        ),
        (
            "tileproc",
            tileproc::CTRL as i64,
            tileproc::CTRL as i64 + 0xf,
        ),
    ]
}

// ---------------------------------------------------------------------------------------------
// The tests.

#[test]
fn regmap_constants_match_x393_parameters() {
    let Some(rtl) = common::rtl::find(TEST) else {
        return;
    };
    let sources = Sources::read(&rtl.dir);
    let checks = checks();
    let outcomes = compare(&checks, &sources);
    eprintln!("{TEST}: regmap.rs against {}", rtl.dir.display());
    print_table(&outcomes);

    let vh = sources.scope(VH);
    eprintln!("\nClaimed x393 origin, but not in {VH} (not compared):");
    for (camd, claim, why) in NOT_IN_VH {
        eprintln!("  {camd} — {claim}: {why}");
    }
    eprintln!("\ncamd's own field layouts (documented as camd's, not compared), and x393's:");
    for (camd, names) in CAMD_LAYOUTS {
        let cites: Vec<String> = names.iter().map(|n| vh.cite(n)).collect();
        eprintln!("  {camd}\n      x393: {}", cites.join("; "));
    }

    let failures: Vec<String> = outcomes
        .iter()
        .filter(|o| !o.ok())
        .map(Outcome::message)
        .collect();
    let constants: BTreeSet<&str> = checks
        .iter()
        .filter(|c| !c.camd.starts_with("doc of"))
        .map(|c| c.camd.split(['(', ' ']).next().unwrap_or(&c.camd))
        .collect();
    eprintln!(
        "\n{TEST}: {} rows, {} camd constants, {} departures",
        outcomes.len(),
        constants.len(),
        failures.len()
    );
    assert!(
        failures.is_empty(),
        "{} regmap.rs constants claiming x393 origin depart from the x393 RTL:\n  {}",
        failures.len(),
        failures.join("\n  ")
    );
}

#[test]
fn camd_blocks_stay_clear_of_x393_windows() {
    let Some(rtl) = common::rtl::find(TEST) else {
        return;
    };
    let sources = Sources::read(&rtl.dir);
    let vh = sources.scope(VH);
    let windows = x393_windows(&vh);
    eprintln!("x393 address windows derived from {VH} (words, inclusive):");
    for w in &windows {
        eprintln!("  {:#07x}..={:#07x}  {:<26} {}", w.lo, w.hi, w.name, w.from);
    }

    // The blocks hold the registers regmap.rs puts in them.
    const { assert!(ext::port_base(regmap::PORTS - 1) + ext::CMPRS_FRAME <= 0xe4f) };
    const { assert!(tileproc::RUN_US <= tileproc::CTRL + 0xf) };

    let mut problems = Vec::new();
    eprintln!("\nAllowed departures:");
    for (block, lo, hi) in camd_blocks() {
        eprintln!(
            "  camd `{block}` block, words {lo:#x}..={hi:#x}: camd-only (docs/registers.md); must not overlap any window above"
        );
        for w in windows.iter().filter(|w| lo <= w.hi && w.lo <= hi) {
            // The one overlap allowed: x393's memory-controller command memory is a write-only
            // window (no read window there). camd's bitstream decodes its blocks there
            // instead; on a stock x393 the driver never writes them (it reads `ext::ID`
            // first and refuses `ext` commands without it: docs/registers.md).
            if w.name == "MCONTR_CMD_WR_ADDR" {
                eprintln!(
                    "    inside x393's write-only window {} = words {:#x}..={:#x}: allowed, written only when ext::ID reads {:#x}",
                    w.name,
                    w.lo,
                    w.hi,
                    ext::ID_MAGIC
                );
                continue;
            }
            problems.push(format!(
                "camd `{block}` words {lo:#x}..={hi:#x} overlap x393 window {} = words {:#x}..={:#x} ({})",
                w.name, w.lo, w.hi, w.from
            ));
        }
    }
    // status::cmprs_frames takes the four status words of x393's second AFI multiplexer, which
    // exists only with CMPRS_NUM_AFI_CHN = 2.
    let afi_channels = vh
        .value("CMPRS_NUM_AFI_CHN")
        .unwrap_or_else(|e| panic!("{TEST}: {e}"));
    eprintln!(
        "  status::cmprs_frames(p) = {:#x} + p: x393's second AFIMUX status ({}), unused with {}",
        status::cmprs_frames(0),
        vh.cite("CMPRS_AFIMUX_REG_ADDR1"),
        vh.cite("CMPRS_NUM_AFI_CHN")
    );
    if afi_channels != 1 {
        problems.push(format!(
            "status::cmprs_frames reuses the second AFIMUX status words, but {} builds that multiplexer",
            vh.cite("CMPRS_NUM_AFI_CHN")
        ));
    }
    for p in 0..regmap::PORTS {
        let x393 = vh.eval(&format!("STATUS_ADDR + CMPRS_AFIMUX_REG_ADDR1 + {p}"));
        if x393 != Ok(status::cmprs_frames(p) as i64) {
            problems.push(format!(
                "status::cmprs_frames({p}) = {:#x} is not where docs/registers.md says (x393's second AFIMUX status: {x393:?})",
                status::cmprs_frames(p)
            ));
        }
    }
    eprintln!(
        "  cmprs::TABLES_DATA/TABLES_ADDR: x393's addresses (compared), contents ignored by camd's compressor"
    );

    assert!(
        problems.is_empty(),
        "camd's departures from the x393 map are not where they are allowed:\n  {}",
        problems.join("\n  ")
    );
}

/// The comparison does catch a departure: the parameter file with the command-sequencer base
/// moved by one block (0x780 -> 0x7a0) makes exactly `cmdseq::base(p)` fail, by 0x20.
#[test]
fn a_mutated_parameter_is_reported() {
    let Some(rtl) = common::rtl::find(TEST) else {
        return;
    };
    let read = |file: &str| std::fs::read_to_string(rtl.dir.join(file)).expect("read the RTL");
    let (vh, cmdseq_v, i2c_v) = (read(VH), read(CMDSEQ_V), read(I2C_V));

    let mut mutated_line = None;
    let mutated: Vec<String> = vh
        .lines()
        .enumerate()
        .map(|(i, line)| {
            if line
                .trim_start()
                .starts_with("parameter CMDFRAMESEQ_ADDR_BASE")
            {
                assert!(
                    line.contains("'h780"),
                    "{TEST}: unexpected line {}: {line}",
                    i + 1
                );
                mutated_line = Some(i + 1);
                line.replacen("'h780", "'h7a0", 1)
            } else {
                line.to_string()
            }
        })
        .collect();
    let mutated_line = mutated_line.expect("CMDFRAMESEQ_ADDR_BASE in the parameter file");

    let checks = checks();
    let failing = |sources: &Sources| -> BTreeMap<String, (String, Option<i64>, String)> {
        compare(&checks, sources)
            .iter()
            .filter(|o| !o.ok())
            .map(|o| {
                (
                    o.check.key(),
                    (o.check.camd.clone(), o.departs_by(), o.message()),
                )
            })
            .collect()
    };
    let before = failing(&Sources::parse(&vh, &cmdseq_v, &i2c_v));
    let after = failing(&Sources::parse(&mutated.join("\n"), &cmdseq_v, &i2c_v));

    let kept: Vec<&String> = before.keys().filter(|k| !after.contains_key(*k)).collect();
    assert!(kept.is_empty(), "the mutation hid departures: {kept:?}");
    let new: Vec<_> = after
        .iter()
        .filter(|(k, _)| !before.contains_key(*k))
        .map(|(_, v)| v)
        .collect();
    let names: BTreeSet<&str> = new.iter().map(|(camd, _, _)| camd.as_str()).collect();
    let expected: BTreeSet<String> = (0..regmap::PORTS)
        .map(|p| format!("cmdseq::base({p})"))
        .collect();
    assert_eq!(
        names,
        expected.iter().map(String::as_str).collect(),
        "the moved CMDFRAMESEQ_ADDR_BASE must make exactly cmdseq::base(p) fail"
    );
    let cite = format!("CMDFRAMESEQ_ADDR_BASE = 'h7a0 ({VH}:{mutated_line})");
    for (camd, by, message) in &new {
        assert_eq!(*by, Some(-0x20), "{camd}: {message}");
        assert!(
            message.contains(&cite),
            "{camd}: the message names the parameter: {message}"
        );
        eprintln!("reported as expected: {message}");
    }
}

/// The reader handles the forms the parameter file uses (no RTL needed).
#[test]
fn parser_reads_the_forms_the_file_uses() {
    let text = "/* parameter HIDDEN = 1,\n   parameter HIDDEN2 = 2, */\n\
        \x20   parameter A =          'h400, // base 'h999\n\
        \x20   parameter [1:0] B =  2'b01,\n\
        \x20     parameter integer C = 12,\n\
        \x20   parameter D =        A+ 'h40 * 3, //'h4c0\n\
        //    parameter E = 5,\n\
        \x20   parameter F = \"TEXT\",\n\
        \x20   parameter G = `MACRO ,\n\
        \x20   parameter H = 32'hdead_beef\n\
        \x20   parameter J = (~'h7e0 & 'h7ff) + 1 << 1,\n\
        `ifdef X\n    parameter K = 1,\n`else\n    parameter K = 2,\n`endif\n";
    let params = Params::parse("test.vh", text);
    let scope = Scope {
        layers: vec![&params],
    };
    assert_eq!(scope.value("A"), Ok(0x400));
    assert_eq!(scope.value("B"), Ok(1));
    assert_eq!(scope.value("C"), Ok(12));
    assert_eq!(scope.value("D"), Ok(0x4c0));
    assert_eq!(scope.value("H"), Ok(0xdead_beef));
    assert_eq!(scope.value("J"), Ok(0x40));
    for name in ["HIDDEN", "HIDDEN2", "E"] {
        assert!(!params.defs.contains_key(name), "{name} is commented out");
    }
    assert!(scope.value("F").is_err() && scope.value("G").is_err());
    assert!(
        scope
            .value("K")
            .unwrap_err()
            .contains("different definitions")
    );
    assert_eq!(scope.cite("D"), "D = A+ 'h40 * 3 (test.vh:6)");
}
