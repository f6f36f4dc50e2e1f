//! Invariants of the layout that a test can check by reading the source: the rig's layers
//! depend one way, down (`cli` → `realtime` → `experiment`), and frame bytes are the protocol
//! crate's business. Everything else reads and writes signals, counters and CRCs
//! through `ifoc_protocol` (layouts, `restamp_crc`, `corrupt_crc`, `Frame::truncate`; a device's
//! frames, signals and checksums through `ifoc_protocol::dbc`), so a
//! change of the DBC's layout cannot leave a hard-coded byte position behind.

use ifoc_tests::repo_root;
use std::path::{Path, PathBuf};

/// Ways of touching a frame's bytes directly.
const BYTE_ACCESS: [&str; 5] = [
    ".data[",
    ".data =",
    ".data.copy",
    ".data.fill",
    "from_le_bytes(",
];

/// The places outside `protocol` allowed to read raw bytes, and why.
const ALLOWED: [(&str, &str, &str); 2] = [
    (
        "rig/src/experiment/wire.rs",
        ".data[",
        "the wire model serialises a frame bit by bit, as a CAN controller does",
    ),
    (
        "rig/src/realtime/canlog/blf.rs",
        "from_le_bytes(",
        "the BLF file's own little-endian header and object fields (sizes, types, time stamps, ids); a frame's data is copied whole, never read as signals",
    ),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a file before its unit tests (`#[cfg(test)] mod tests`), which build frames by
/// hand on purpose.
fn non_test_code(text: &str) -> &str {
    let mut end = text.len();
    for marker in [
        "#[cfg(test)]\nmod tests",
        "#[cfg(test)]\npub mod tests",
        "#[cfg(test)]\nmod ",
    ] {
        if let Some(i) = text.find(marker) {
            end = end.min(i);
        }
    }
    &text[..end]
}

/// Byte accesses in `code`, by line, less those `allowed` (for `file`).
fn byte_accesses(file: &str, code: &str) -> Vec<String> {
    let mut found = Vec::new();
    for (n, line) in code.lines().enumerate() {
        let line = line.trim_start();
        if line.starts_with("//") {
            continue;
        }
        for pat in BYTE_ACCESS {
            let allowed = ALLOWED.iter().any(|(f, p, _)| *f == file && *p == pat);
            if line.contains(pat) && !allowed {
                found.push(format!("{file}:{}: {line}", n + 1));
            }
        }
    }
    found
}

#[test]
fn nothing_outside_protocol_touches_frame_bytes() {
    let root = repo_root();
    let mut files = Vec::new();
    for crate_dir in ["rig/src", "theory/src", "plant/src", "controller/src"] {
        rust_files(&root.join(crate_dir), &mut files);
    }
    assert!(
        files.len() > 20,
        "the source was not found under {}",
        root.display()
    );
    let mut found = Vec::new();
    for f in &files {
        let rel = f
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let text = std::fs::read_to_string(f).unwrap();
        found.extend(byte_accesses(&rel, non_test_code(&text)));
    }
    assert!(
        found.is_empty(),
        "frame bytes touched outside protocol:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_check_sees_a_byte_access_and_skips_unit_tests_and_comments() {
    let code = "fn f(frame: &mut Frame) {\n    frame.data[7] ^= 1;\n}\n// frame.data[0]\n#[cfg(test)]\nmod tests {\n    fn g(f: &mut Frame) { f.data[0] = 1; }\n}\n";
    let found = byte_accesses("rig/src/x.rs", non_test_code(code));
    assert_eq!(
        found,
        vec!["rig/src/x.rs:2: frame.data[7] ^= 1;".to_string()]
    );
    // The allowance is for its file only.
    assert!(byte_accesses("rig/src/experiment/wire.rs", "let b = frame.data[0];").is_empty());
    assert_eq!(
        byte_accesses("rig/src/realtime/gateway.rs", "let b = frame.data[0];").len(),
        1
    );
}

/// What each layer of the rig must not use, and why: a layer below never reaches up, and the
/// experiment core has no I/O of the real-time side.
const LAYERS: [(&str, &[&str], &str); 2] = [
    (
        "rig/src/experiment/",
        &[
            "crate::cli",
            "crate::realtime",
            "outln!",
            "socketcan::",
            "iceoryx2",
            "std::process::Command",
            "std::net",
        ],
        "the experiment core uses neither layer above it, nor sockets, processes, shared memory or the terminal",
    ),
    (
        "rig/src/realtime/",
        &["crate::cli", "outln!"],
        "the real-time side does not use the command line",
    ),
];

/// Uses in `code` (of `file`, a path under rig/src) that its layer forbids, by line.
fn layer_violations(file: &str, code: &str) -> Vec<String> {
    let mut found = Vec::new();
    for (prefix, forbidden, why) in LAYERS {
        if !file.starts_with(prefix) {
            continue;
        }
        for (n, line) in code.lines().enumerate() {
            let line = line.trim_start();
            if line.starts_with("//") {
                continue;
            }
            for pat in forbidden {
                if line.contains(pat) {
                    found.push(format!("{file}:{}: {line}  ({why})", n + 1));
                }
            }
        }
    }
    found
}

#[test]
fn the_rig_layers_depend_one_way_down() {
    let root = repo_root();
    let mut files = Vec::new();
    rust_files(&root.join("rig/src"), &mut files);
    let mut checked = [0usize; 2];
    let mut found = Vec::new();
    for f in &files {
        let rel = f
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        for (i, (prefix, _, _)) in LAYERS.iter().enumerate() {
            checked[i] += usize::from(rel.starts_with(prefix));
        }
        let text = std::fs::read_to_string(f).unwrap();
        found.extend(layer_violations(&rel, non_test_code(&text)));
    }
    // Each layer has its files where the check looks for them.
    assert!(
        checked[0] >= 10 && checked[1] >= 5,
        "layer folders not found: {checked:?}"
    );
    assert!(
        found.is_empty(),
        "a layer reaches up:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_layer_check_sees_an_upward_use_and_skips_comments() {
    let code = "use crate::realtime::rt;\n//! see [`crate::cli`]\nfn f() { crate::cli::stdout::write(x); }\n";
    let found = layer_violations("rig/src/experiment/sim.rs", code);
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found[0].starts_with("rig/src/experiment/sim.rs:1: use crate::realtime::rt;"));
    assert!(found[1].starts_with("rig/src/experiment/sim.rs:3:"));
    // Downward uses are fine, and the command line may use everything.
    assert!(layer_violations(
        "rig/src/realtime/gateway.rs",
        "use crate::experiment::faults;"
    )
    .is_empty());
    assert!(layer_violations("rig/src/cli/plot.rs", "use crate::realtime::rt;").is_empty());
    assert_eq!(
        layer_violations("rig/src/realtime/gateway.rs", "use crate::cli::args;").len(),
        1
    );
}
