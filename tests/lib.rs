//! Helpers for the end-to-end tests: the real `rig` binary, built once per test run.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Path to the `rig` binary of this workspace, built with the same profile as the tests.
///
/// `IFOC_RIG_BIN` if set; otherwise, since Cargo does not build a dependency's binaries for
/// another package's tests, the first call runs `cargo build --bin rig` (a no-op when it is up
/// to date).
pub fn rig_bin() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        // A prebuilt binary (the vcan suite runs inside a VM, where cargo must not build).
        if let Some(p) = std::env::var_os("IFOC_RIG_BIN") {
            let p = PathBuf::from(p);
            assert!(p.exists(), "IFOC_RIG_BIN={} does not exist", p.display());
            return p;
        }
        let exe = std::env::current_exe().expect("test executable path");
        // target/<profile>/deps/integration-… → target/<profile>
        let profile_dir = exe
            .parent()
            .and_then(|p| p.parent())
            .expect("target dir")
            .to_path_buf();
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--quiet", "-p", "ifoc-rig", "--bin", "rig"]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build for the rig binary");
        assert!(status.success(), "building the rig binary failed");
        let bin = profile_dir.join("rig");
        assert!(bin.exists(), "no rig binary at {}", bin.display());
        bin
    })
    .clone()
}

/// Runs `rig` with `args` and returns its output.
pub fn rig(args: &[&str]) -> Output {
    Command::new(rig_bin())
        .args(args)
        .output()
        .expect("run rig")
}

/// A fresh, empty folder under the system temp dir for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ifoc-tests-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// The workspace root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// The Python interpreter with scipy and cantools: `IFOC_PYTHON`, or the venv that
/// `scripts/pyenv.sh` makes. A missing interpreter fails the test: the cross-checks are not
/// optional.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("IFOC_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = repo_root().join(".ci-cache/venv/bin/python");
    assert!(
        venv.exists(),
        "no Python with scipy: run `bash scripts/pyenv.sh` (scripts/test.sh does) or set IFOC_PYTHON"
    );
    venv
}

/// Checks a JUnit XML file with `xmllint` against every JUnit XSD that
/// `scripts/crosscheck/junit_xsd_setup.sh` unpacked (Jenkins' xUnit plugin's `junit-10.xsd`, two
/// revisions), panicking with xmllint's messages when one rejects it. A missing xmllint or
/// schema fails the test: the check is not optional (`scripts/test.sh` runs the set-up first).
pub fn assert_junit_valid(xml: &std::path::Path) {
    let dir = std::env::var_os("IFOC_JUNIT_XSD_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".ci-cache/junit-xsd"));
    let mut schemas: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "no JUnit schemas in {} ({e}): run `bash scripts/crosscheck/junit_xsd_setup.sh`",
                dir.display()
            )
        })
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "xsd"))
        .collect();
    schemas.sort();
    assert!(!schemas.is_empty(), "no .xsd in {}", dir.display());
    for xsd in &schemas {
        let out = Command::new("xmllint")
            .arg("--noout")
            .arg("--schema")
            .arg(xsd)
            .arg(xml)
            .output()
            .unwrap_or_else(|e| {
                panic!("cannot run xmllint ({e}): run `bash scripts/crosscheck/junit_xsd_setup.sh`")
            });
        assert!(
            out.status.success(),
            "{} does not validate against {}:\n{}",
            xml.display(),
            xsd.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
