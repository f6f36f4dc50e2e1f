//! Fuzz target `scenario_toml`: the scenario parser ([`ifoc_fuzz::scenario`]) fed by a
//! structure-aware mutator. An input that is a TOML document is mutated as a document (a value
//! replaced by an edge case, a number nudged, a key removed, an array element or a subtree
//! copied) and written back as TOML, so most inputs get past the TOML syntax to the scenario's
//! validation; one mutation in eight, and every input that is not TOML, goes to libFuzzer's
//! byte-level mutator. Seeded with `scenarios/*.toml`.
#![no_main]

use libfuzzer_sys::{fuzz_mutator, fuzz_target, fuzzer_mutate};
use toml::{Table, Value};

fuzz_target!(|data: &[u8]| ifoc_fuzz::scenario(data));

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    let mut rng = Rng(u64::from(seed) | 1 << 32);
    if rng.below(8) == 0 {
        return fuzzer_mutate(data, size, max_size);
    }
    let Some(mut doc) = std::str::from_utf8(&data[..size])
        .ok()
        .and_then(|s| s.parse::<Table>().ok())
    else {
        return fuzzer_mutate(data, size, max_size);
    };
    for _ in 0..=rng.below(3) {
        mutate(&mut doc, &mut rng);
    }
    match toml::to_string(&doc) {
        Ok(text) if text.len() <= max_size => {
            data[..text.len()].copy_from_slice(text.as_bytes());
            text.len()
        }
        _ => fuzzer_mutate(data, size, max_size),
    }
});

/// xorshift64: the mutator must be a function of libFuzzer's seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Values at the edges of what a scenario may hold.
fn edge_value(rng: &mut Rng) -> Value {
    const FLOATS: [f64; 14] = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        1e-12,
        5e-324,
        1e300,
        -1e300,
        f64::MAX,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        0.5,
        1e9,
    ];
    const INTS: [i64; 7] = [0, 1, -1, i64::MAX, i64::MIN, 1 << 53, 4_294_967_296];
    const STRINGS: [&str; 12] = [
        "",
        "hold",
        "ramp",
        "step",
        "jump_up",
        "jump_down",
        "drop",
        "plant",
        "controller",
        "é",
        "\u{1F600}",
        "x\ny",
    ];
    match rng.below(6) {
        0 | 1 => Value::Float(FLOATS[rng.below(FLOATS.len())]),
        2 => Value::Integer(INTS[rng.below(INTS.len())]),
        3 => Value::String(STRINGS[rng.below(STRINGS.len())].into()),
        4 => Value::Boolean(rng.below(2) == 0),
        _ => match rng.below(2) {
            0 => Value::Array(Vec::new()),
            _ => Value::Table(Table::new()),
        },
    }
}

/// The number of values in a tree (a table or array counts itself).
fn count(v: &Value) -> usize {
    1 + match v {
        Value::Table(t) => t.values().map(count).sum(),
        Value::Array(a) => a.iter().map(count).sum(),
        _ => 0,
    }
}

/// The `n`-th value of a tree in pre-order.
fn nth(v: &mut Value, n: usize) -> Option<&mut Value> {
    if n == 0 {
        return Some(v);
    }
    let mut n = n - 1;
    let children: Vec<&mut Value> = match v {
        Value::Table(t) => t.iter_mut().map(|(_, v)| v).collect(),
        Value::Array(a) => a.iter_mut().collect(),
        _ => return None,
    };
    for c in children {
        let k = count(c);
        if n < k {
            return nth(c, n);
        }
        n -= k;
    }
    None
}

fn mutate(doc: &mut Table, rng: &mut Rng) {
    let mut root = Value::Table(std::mem::take(doc));
    let total = count(&root);
    let pick = rng.below(total);
    let donor = nth(&mut root, rng.below(total)).map(|v| v.clone());
    if let Some(v) = nth(&mut root, pick) {
        match rng.below(6) {
            0 | 1 => *v = edge_value(rng),
            2 => match v {
                Value::Float(x) => {
                    *x *= [0.5, 2.0, -1.0, 1.0 + 1e-9, 10.0, 0.1][rng.below(6)];
                }
                Value::Integer(i) => *i = i.wrapping_add([1, -1, 1000][rng.below(3)]),
                _ => *v = edge_value(rng),
            },
            3 => match v {
                Value::Table(t) if !t.is_empty() => {
                    let key = t.keys().nth(rng.below(t.len())).cloned();
                    if let Some(key) = key {
                        t.remove(&key);
                    }
                }
                Value::Array(a) if !a.is_empty() => {
                    let i = rng.below(a.len());
                    if rng.below(2) == 0 {
                        a.remove(i);
                    } else {
                        let e = a[i].clone();
                        a.insert(i, e);
                    }
                }
                _ => *v = edge_value(rng),
            },
            4 => {
                if let Some(d) = donor {
                    *v = d;
                }
            }
            _ => {
                if let (Value::Table(t), Some(d)) = (v, donor) {
                    const KEYS: [&str; 10] = [
                        "to",
                        "kind",
                        "from",
                        "until",
                        "tolerance",
                        "load",
                        "max",
                        "after",
                        "iq_limit",
                        "duration",
                    ];
                    t.insert(KEYS[rng.below(KEYS.len())].into(), d);
                }
            }
        }
    }
    if let Value::Table(t) = root {
        *doc = t;
    }
}
