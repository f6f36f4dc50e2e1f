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
