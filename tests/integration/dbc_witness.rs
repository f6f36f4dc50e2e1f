//! The generic DBC codec (`ifoc_protocol::dbc`) against cantools, on device files laid out
//! unlike the rig's own: Motorola signals, extended identifiers, a multiplexed message, a float
//! signal, value tables, other scalings.

use ifoc_protocol::dbc::{DbcDatabase, DbcMessage, Presence, SignalKind};
use ifoc_tests::{python, repo_root};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

/// A DBC with what device files use and the example inverter does not: Intel signals beside
/// Motorola ones, a 64-bit float, a standard identifier, a signed Motorola field across three
/// bytes, a short frame.
const MIXED: &str = r#"VERSION ""

BS_:

BU_: A B

BO_ 2566848766 Mixed: 8 A
 SG_ Sel M : 0|2@1+ (1,0) [0|3] "" B
 SG_ Alpha m0 : 2|13@1- (0.25,-10) [-1034|1013.75] "deg" B
 SG_ Beta m0 : 23|20@0- (0.001,5) [-519.288|529.287] "m" B
 SG_ Gamma m1 : 8|32@1+ (2,0) [0|8589934590] "" B
 SG_ Delta m2 : 15|24@0+ (1,0) [0|16777215] "" B
 SG_ Tail : 56|8@1+ (1,0) [0|255] "" B

BO_ 1280 Wide: 8 B
 SG_ Value : 0|64@1- (1,0) [-1e300|1e300] "" A

BO_ 1792 Short: 3 B
 SG_ Mode : 0|3@1+ (1,0) [0|7] "" A
 SG_ Level : 15|16@0+ (0.5,0) [0|32767.5] "%" A

VAL_ 2566848766 Sel 0 "Angles" 1 "Count" 2 "Code" ;
VAL_ 1792 Mode 0 "Idle" 3 "Run" 7 "Stop" ;
SIG_VALTYPE_ 1280 Value : 2;
"#;

/// xorshift64*: reproducible values with no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// A frame of `m` with a random value in every signal present, written by the rig's codec,
/// and those values.
fn random_frame(m: &DbcMessage, rng: &mut Rng) -> ([u8; 8], serde_json::Map<String, Value>) {
    let mut data = [0u8; 8];
    let mut values = serde_json::Map::new();
    // The switch first: it decides which multiplexed signals are present. Only values that
    // select signals of the file (cantools refuses others).
    let pages: Vec<u64> = m
        .signals
        .iter()
        .filter_map(|s| match s.presence {
            Presence::When(v) => Some(v),
            _ => None,
        })
        .collect();
    let page = (!pages.is_empty()).then(|| pages[rng.below(pages.len() as u64) as usize]);
    for s in &m.signals {
        let value = match (s.presence, s.kind) {
            (Presence::Switch, _) => page.unwrap() as f64 * s.factor + s.offset,
            (Presence::When(v), _) if Some(v) != page => continue,
            (_, SignalKind::Float32) => f64::from((rng.below(2_000_001) as f32 - 1e6) / 64.0),
            (_, SignalKind::Float64) => (rng.below(1 << 53) as f64 - 2f64.powi(52)) * 1e-3,
            (_, SignalKind::Unsigned) => {
                rng.next().checked_shr(64 - s.size).unwrap_or(0) as f64 * s.factor + s.offset
            }
            (_, SignalKind::Signed) => {
                let raw = (rng.next() as i64) >> (64 - s.size);
                raw as f64 * s.factor + s.offset
            }
        };
        s.encode(value, &mut data)
            .unwrap_or_else(|e| panic!("{}.{} = {value}: {e}", m.name, s.name));
        values.insert(s.name.clone(), json!(value));
    }
    (data, values)
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

/// 300 random frames of every message of `dbc`: each decoded by the rig and by cantools to the
/// same values and labels, and the same values encoded by cantools to the same bytes.
fn agree_with_cantools(dbc_path: &std::path::Path) {
    let text = std::fs::read_to_string(dbc_path).unwrap();
    let db = DbcDatabase::from_dbc(&text).unwrap();
    let mut child = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/dbc_witness.py"))
        .arg(dbc_path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python with cantools");
    let mut stdin = child.stdin.take().unwrap();
    let mut answers = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut ask = |req: Value| -> Value {
        writeln!(stdin, "{req}").unwrap();
        let line = answers.next().expect("an answer from the witness").unwrap();
        serde_json::from_str(&line).unwrap()
    };
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut labelled = 0;
    for m in &db.messages {
        for _ in 0..300 {
            let (data, values) = random_frame(m, &mut rng);
            let frame = &data[..usize::from(m.len)];
            let hex: String = frame.iter().map(|b| format!("{b:02x}")).collect();
            let theirs = ask(json!({"decode": {"id": m.id, "extended": m.extended, "data": hex}}));
            assert_eq!(theirs["name"], m.name.as_str());
            let ours: Vec<_> = m.decode(&data).collect();
            let their_signals = theirs["signals"].as_object().unwrap();
            assert_eq!(
                ours.len(),
                their_signals.len(),
                "{} {hex}: the same signals present: {theirs}",
                m.name
            );
            for (s, v) in &ours {
                let t = their_signals[&s.name].as_f64().unwrap();
                assert!(
                    close(*v, t),
                    "{}.{} in {hex}: rig {v}, cantools {t}",
                    m.name,
                    s.name
                );
                assert!(
                    close(*v, values[&s.name].as_f64().unwrap()),
                    "encoded value read back"
                );
                let label = theirs["labels"].get(&s.name).and_then(Value::as_str);
                assert_eq!(
                    s.label(&data),
                    label,
                    "{}.{} label in {hex}",
                    m.name,
                    s.name
                );
                labelled += usize::from(label.is_some());
            }
            let enc = ask(json!({"encode": {"name": m.name, "signals": values}}));
            assert_eq!(
                enc["data"].as_str().unwrap(),
                hex,
                "{}: cantools encodes {values:?} to the same bytes",
                m.name
            );
        }
    }
    assert!(labelled > 0, "some frames carried a labelled value");
    drop(stdin);
    assert!(child.wait().unwrap().success());
}

#[test]
fn the_example_inverters_dbc_decodes_and_encodes_as_cantools_does() {
    agree_with_cantools(&repo_root().join("profiles/example_inverter.dbc"));
}

#[test]
fn intel_and_motorola_floats_multiplexing_and_short_frames_agree_with_cantools() {
    let dir = ifoc_tests::temp_dir("dbc_witness_mixed");
    let path = dir.join("mixed.dbc");
    std::fs::write(&path, MIXED).unwrap();
    agree_with_cantools(&path);
}
