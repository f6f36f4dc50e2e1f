//! `rig can convert` and `rig can decode` on Vector ASC and BLF logs, with python-can
//! (`scripts/crosscheck/canlog_witness.py`) as the independent reader and writer, in both
//! directions:
//!
//! 1. a candump log with standard and extended ids, remote, CAN FD (BRS, ESI), error frames and
//!    directions on two interfaces, converted by the rig to ASC and BLF, is read by python-can's
//!    `ASCReader`/`BLFReader` into the frames its `CanutilsLogReader` reads from the original;
//! 2. ASC and BLF written by python-can's `ASCWriter`/`BLFWriter` from the same frames are
//!    converted by the rig back to candump into the same frames, and `rig can decode` prints
//!    the same frames for them as for the original.
//!
//! Time stamps are compared within each format's resolution: 1 µs for the rig's ASC and BLF and
//! python-can's BLF; 1 ms for python-can's ASC, whose trigger block starts at the first frame's
//! time truncated to the millisecond while its times count from the untruncated one. Everything
//! runs under TZ=Europe/Berlin, so ASC's local-time dates are exercised off UTC.

use ifoc_tests::{python, repo_root, rig, rig_bin, temp_dir};
use std::path::Path;
use std::process::{Command, Output};

const TZ: &str = "Europe/Berlin";

fn witness(args: &[&str]) -> Output {
    let out = Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/canlog_witness.py"))
        .args(args)
        .env("TZ", TZ)
        .output()
        .expect("run canlog_witness.py");
    assert!(
        out.status.success(),
        "canlog_witness.py {args:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn rig_tz(args: &[&str]) -> Output {
    Command::new(rig_bin())
        .args(args)
        .env("TZ", TZ)
        .output()
        .expect("run rig")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn convert(a: &Path, b: &Path) {
    let out = rig_tz(&["can", "convert", s(a), s(b)]);
    assert!(
        out.status.success(),
        "rig can convert {} {}: {}",
        a.display(),
        b.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    assert!(line.contains("0 lost"), "{line}");
}

fn compare(a: &Path, b: &Path, tol_s: f64) {
    let out = witness(&["compare", s(a), s(b), "--tol-s", &tol_s.to_string()]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], true, "{v}");
    // The log holds every kind the conversion must keep.
    for k in ["extended", "remote", "fd", "brs", "esi", "error", "tx"] {
        assert!(v["kinds"][k].as_u64().unwrap() > 0, "no {k} frames: {v}");
    }
    println!("{} vs {}: {v}", a.display(), b.display());
}

/// `rig can decode --json` lines without the time stamp, and the time stamps apart.
fn decoded(log: &Path) -> (Vec<serde_json::Value>, Vec<f64>) {
    let out = rig_tz(&["can", "decode", "--json", s(log)]);
    assert!(
        out.status.code() == Some(0) || out.status.code() == Some(1),
        "rig can decode {}: {}",
        log.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut lines = Vec::new();
    let mut times = Vec::new();
    for l in String::from_utf8_lossy(&out.stdout).lines() {
        let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
        if let Some(t) = v.get("t").and_then(|t| t.as_f64()) {
            times.push(t);
            v.as_object_mut().unwrap().remove("t");
        }
        lines.push(v);
    }
    (lines, times)
}

#[test]
fn python_can_reads_the_rigs_asc_and_blf_and_the_rig_reads_python_cans() {
    let dir = temp_dir("canlog");
    let orig = dir.join("orig.log");
    witness(&["gen", s(&orig), "--frames", "3000", "--seed", "7"]);

    // (1) The rig writes, python-can reads.
    for ext in ["asc", "blf"] {
        let out = dir.join(format!("rig.{ext}"));
        convert(&orig, &out);
        compare(&orig, &out, 1.5e-6);
    }

    // (2) python-can writes, the rig reads.
    let (want, want_t) = decoded(&orig);
    assert_eq!(
        want.len(),
        3000 - 1800 + 1,
        "rig frames and the other-frames line"
    );
    for (ext, tol) in [("asc", 1e-3 + 1e-6), ("blf", 1.5e-6)] {
        let py = dir.join(format!("py.{ext}"));
        witness(&["write", s(&orig), s(&py)]);
        let back = dir.join(format!("back_{ext}.log"));
        convert(&py, &back);
        compare(&orig, &back, tol);
        let (got, got_t) = decoded(&py);
        assert_eq!(got.len(), want.len(), "{ext}");
        for (a, b) in want.iter().zip(&got) {
            // Interfaces are named after ASC's and BLF's channel numbers (can0 for 1).
            let strip = |v: &serde_json::Value| {
                let mut v = v.clone();
                if let Some(o) = v.as_object_mut() {
                    o.remove("iface");
                }
                v
            };
            assert_eq!(strip(a), strip(b), "{ext}");
        }
        // Times from the first frame: within the format's resolution.
        for (a, b) in want_t.iter().zip(&got_t) {
            assert!((a - b).abs() <= tol, "{ext}: {a} vs {b}");
        }
    }
}

#[test]
fn a_malformed_log_is_named_with_its_line_or_offset_and_nothing_is_written() {
    let dir = temp_dir("canlog-bad");
    let asc = dir.join("bad.asc");
    std::fs::write(
        &asc,
        "date Tue Dec 22 05:00:44.000 2026\nbase hex  timestamps absolute\n\
         Begin Triggerblock Tue Dec 22 05:00:44.000 2026\n   0.001000 1  123 Rx d 1 01\n\
         \x20  0.002000 1  124 Rx d 2 01\n",
    )
    .unwrap();
    let out_path = dir.join("out.blf");
    let out = rig(&["can", "convert", s(&asc), s(&out_path)]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.asc") && err.contains("line 5"), "{err}");
    assert!(!out_path.exists());
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "no temporary file left"
    );
    // decode prints the frame before the bad line, then names the line.
    let out = rig(&["can", "decode", "--json", s(&asc)]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 5"));
    // A BLF cut in its container: the offset.
    let log = dir.join("a.log");
    std::fs::write(&log, "(1.000000) can0 123#01\n(1.001000) can0 124#0203\n").unwrap();
    let blf = dir.join("a.blf");
    convert(&log, &blf);
    let bytes = std::fs::read(&blf).unwrap();
    let cut = dir.join("cut.blf");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let out = rig(&["can", "convert", s(&cut), s(&dir.join("cut.log"))]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("byte offset 144"));
    // The input is never the output.
    let out = rig(&["can", "convert", s(&log), s(&log), "--to", "asc"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing"));
    // A cut last line is a frame lost: written without it, exit code 1.
    let cutlog = dir.join("cut.log");
    std::fs::write(&cutlog, "(1.000000) can0 123#01\n(1.001000) can0 124#02").unwrap();
    let out = rig(&["can", "convert", s(&cutlog), s(&dir.join("c.asc"))]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 frames read, 1 written, 1 lost"));
}
