//! The fuzz corpus (`fuzz/corpus/<target>/`) replayed through the fuzz targets' own entry
//! functions, so a regression on any input the fuzzer once found interesting fails here without
//! running the fuzzer (scripts/bench/fuzz.sh runs it).

#[allow(dead_code)]
#[path = "../../fuzz/src/targets.rs"]
mod targets;

use std::path::{Path, PathBuf};

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target)
}

/// Replays every file of one target's corpus; fails if the corpus is missing or empty.
fn replay(target: &str) {
    let dir = corpus_dir(target);
    let entries =
        std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("no corpus at {}: {e}", dir.display()));
    let mut n = 0;
    for entry in entries {
        let path = entry.expect("corpus entry").path();
        let data = std::fs::read(&path).expect("read corpus file");
        let ok = std::panic::catch_unwind(|| targets::run(target, &data));
        match ok {
            Ok(true) => n += 1,
            Ok(false) => panic!("no fuzz target named {target}"),
            Err(_) => panic!("target {target} panics on {}", path.display()),
        }
    }
    assert!(n > 0, "the corpus {} is empty", dir.display());
}

#[test]
fn every_target_has_a_corpus_and_the_list_is_complete() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
    let mut found: Vec<String> = std::fs::read_dir(&dir)
        .expect("fuzz/corpus")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    found.sort();
    let mut listed: Vec<String> = targets::TARGETS.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(found, listed);
}

#[test]
fn corpus_frame() {
    replay("frame");
}

#[test]
fn corpus_scenario() {
    replay("scenario");
}

#[test]
fn corpus_scenario_toml() {
    replay("scenario_toml");
}

#[test]
fn corpus_campaign() {
    replay("campaign");
}

#[test]
fn corpus_candump() {
    replay("candump");
}

#[test]
fn corpus_asc() {
    replay("asc");
}

#[test]
fn corpus_blf() {
    replay("blf");
}

#[test]
fn corpus_trace_csv() {
    replay("trace_csv");
}
