//! Removing a run's iceoryx2 state: one run's files and segments ([`cleanup`]), and those of
//! every run whose rig process died without cleaning up ([`cleanup_stale_runs`]).

use super::service::{iceoryx_root, prefix_of};
use std::io;
use std::path::{Path as StdPath, PathBuf};

/// What [`cleanup`] removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CleanupReport {
    /// Files removed under `<run_dir>/iceoryx2`.
    pub files: usize,
    /// Shared-memory segments removed from `/dev/shm`.
    pub shm_segments: usize,
}

/// Removes everything iceoryx2 left for the run in `run_dir`: the folder `<run_dir>/iceoryx2` (node
/// and service management files) and the segments `/dev/shm/<prefix>*` (sample memory, connections,
/// service state; see [`TelemetryConfig::prefix`](super::TelemetryConfig::prefix)). A run whose
/// ports and nodes were all dropped leaves the empty folders `services/` and `nodes/` and one
/// 16-byte segment (`…_node.<iceoryx2 version>.global_mgmt`, `0_9_3` as pinned); a killed process
/// also leaves its node and service files and the segments of its ports. Call it once no publisher
/// or recorder of the run is open. A missing `run_dir` is nothing to do.
pub fn cleanup(run_dir: &StdPath) -> io::Result<CleanupReport> {
    let mut report = CleanupReport::default();
    if !run_dir.exists() {
        return Ok(report);
    }
    let prefix = prefix_of(run_dir)?;
    match std::fs::read_dir("/dev/shm") {
        Ok(entries) => {
            for e in entries {
                let e = e?;
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    std::fs::remove_file(e.path())?;
                    report.shm_segments += 1;
                }
            }
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let root = iceoryx_root(run_dir);
    if root.exists() {
        report.files = count_files(&root)?;
        std::fs::remove_dir_all(&root)?;
    }
    Ok(report)
}

/// Where `rig run` keeps the iceoryx2 state of its runs: `/dev/shm/ifoc-rig-<uid>/`, one
/// folder per run named after the rig's process ([`RunOwner::folder_name`]). On `/dev/shm`, not
/// `/tmp`: the folders belong to the machine whose shared memory holds the segments (a VM that
/// shares the host's `/tmp` has a `/dev/shm` of its own), and vanish with it at a reboot.
pub fn runs_root() -> PathBuf {
    PathBuf::from(format!("/dev/shm/ifoc-rig-{}", nix::unistd::getuid()))
}

/// The process that owns a run's folder: its pid and its start time, which tells it from a
/// later process that got the same pid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOwner {
    /// Process id.
    pub pid: u32,
    /// Start time in clock ticks after boot (field 22 of `/proc/<pid>/stat`).
    pub start_ticks: u64,
}

/// A process as `/proc/<pid>/stat` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcStat {
    /// The state letter (`R`, `S`, `Z`, …).
    pub state: char,
    /// Start time in clock ticks after boot.
    pub start_ticks: u64,
}

/// Parses the state and the start time out of a `/proc/<pid>/stat` line. The command name (in
/// parentheses) may hold spaces and parentheses itself: the fields are counted after the last
/// `)`.
pub fn parse_proc_stat(stat: &str) -> Option<ProcStat> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // Field 3 is the state; the start time is field 22.
    let state = fields.next()?.chars().next()?;
    let start_ticks = fields.nth(18)?.parse().ok()?;
    Some(ProcStat { state, start_ticks })
}

/// `/proc/<pid>/stat` of a running process, `None` if there is none.
pub fn proc_stat(pid: u32) -> Option<ProcStat> {
    parse_proc_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

impl RunOwner {
    /// This process.
    pub fn current() -> io::Result<Self> {
        let pid = std::process::id();
        let st = proc_stat(pid).ok_or_else(|| {
            io::Error::new(io::ErrorKind::NotFound, "cannot read /proc/self/stat")
        })?;
        Ok(RunOwner {
            pid,
            start_ticks: st.start_ticks,
        })
    }

    /// The name of the owner's run folder in [`runs_root`]: `run-<pid>-<start ticks>`.
    pub fn folder_name(&self) -> String {
        format!("run-{}-{}", self.pid, self.start_ticks)
    }

    /// The owner a run folder's name stands for; `None` for a name [`Self::folder_name`] did
    /// not make (that folder is not a run's, and is left alone).
    pub fn parse(name: &str) -> Option<Self> {
        let (pid, start) = name.strip_prefix("run-")?.split_once('-')?;
        let owner = RunOwner {
            pid: pid.parse().ok()?,
            start_ticks: start.parse().ok()?,
        };
        (owner.folder_name() == name).then_some(owner)
    }

    /// Whether the owner is gone, given what `/proc/<pid>/stat` shows now: no such process, a
    /// process that started at another time (the pid was reused), or a zombie (dead, not yet
    /// reaped).
    pub fn is_dead(&self, now: Option<ProcStat>) -> bool {
        match now {
            None => true,
            Some(st) => st.start_ticks != self.start_ticks || matches!(st.state, 'Z' | 'X' | 'x'),
        }
    }
}

/// A dead run whose state [`cleanup_stale_runs`] removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StaleRun {
    /// The run's folder.
    pub dir: PathBuf,
    /// The rig process that owned it.
    pub owner: RunOwner,
    /// What was removed.
    pub removed: CleanupReport,
}

/// Removes the state of every run in `root` (see [`runs_root`]) whose rig process is dead: its
/// shared-memory segments, its iceoryx2 files and its folder. Folders of live runs, and
/// anything not named like a run's folder, are left alone. A missing `root` is nothing to do.
pub fn cleanup_stale_runs(root: &StdPath) -> io::Result<Vec<StaleRun>> {
    let entries = match std::fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut removed = Vec::new();
    for e in entries {
        let e = e?;
        let Some(owner) = e.file_name().to_str().and_then(RunOwner::parse) else {
            continue;
        };
        if !owner.is_dead(proc_stat(owner.pid)) {
            continue;
        }
        let dir = e.path();
        let report = cleanup(&dir)?;
        std::fs::remove_dir_all(&dir)?;
        removed.push(StaleRun {
            dir,
            owner,
            removed: report,
        });
    }
    Ok(removed)
}

fn count_files(dir: &StdPath) -> io::Result<usize> {
    let mut n = 0;
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_type()?.is_dir() {
            n += count_files(&e.path())?;
        } else {
            n += 1;
        }
    }
    Ok(n)
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;
    use crate::realtime::telemetry::{PlantPublisher, Recorder, RecorderOptions, TelemetryConfig};

    #[test]
    fn telemetry_cleanup_removes_the_runs_files() {
        // Twice: after ports and nodes were dropped, and as if the process had been killed
        // (nothing released).
        for killed in [false, true] {
            let dir = run_dir(&format!("cleanup-{killed}"));
            let _dir_left = Leftovers(dir.clone());
            let cfg = TelemetryConfig::new(&dir, "cleanup");
            let prefix = cfg.prefix().unwrap();
            let rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
            let mut p = PlantPublisher::open(&cfg).unwrap();
            p.publish(&plant(0, 1e-4)).unwrap();
            assert!(shm_segments(&prefix) > 0, "segments live in /dev/shm");
            assert!(count_files(&cfg.iceoryx_root()).unwrap() > 0);
            if killed {
                std::mem::forget(p);
                std::mem::forget(rec);
            } else {
                drop((p, rec));
            }
            let removed = cleanup(&dir).unwrap();
            if killed {
                assert!(removed.shm_segments > 0 && removed.files > 0, "{removed:?}");
            }
            assert_eq!(shm_segments(&prefix), 0, "killed: {killed}");
            assert!(!cfg.iceoryx_root().exists());
            // Nothing else was touched, and a second cleanup finds nothing.
            assert!(dir.exists());
            assert_eq!(cleanup(&dir).unwrap(), CleanupReport::default());
            std::fs::remove_dir_all(&dir).unwrap();
            assert_eq!(
                cleanup(&dir).unwrap(),
                CleanupReport::default(),
                "a missing folder is nothing to do"
            );
        }
    }

    #[test]
    fn proc_stat_fields_are_counted_after_the_command_name() {
        let line =
            "4242 (a (b) c) S 1 4242 4242 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 1 0 987654 1000 100";
        assert_eq!(
            parse_proc_stat(line),
            Some(ProcStat {
                state: 'S',
                start_ticks: 987_654
            })
        );
        assert_eq!(parse_proc_stat("4242 (short) S 1 2"), None);
        assert_eq!(parse_proc_stat("no parenthesis"), None);
        // This process, read for real.
        let me = RunOwner::current().unwrap();
        assert_eq!(me.pid, std::process::id());
        assert!(!me.is_dead(proc_stat(me.pid)));
    }

    #[test]
    fn run_folder_names_stand_for_their_owner_and_nothing_else() {
        let o = RunOwner {
            pid: 31337,
            start_ticks: 12_345_678,
        };
        assert_eq!(o.folder_name(), "run-31337-12345678");
        assert_eq!(RunOwner::parse(&o.folder_name()), Some(o));
        for other in [
            "run-31337",
            "run-x-1",
            "run-1-2-3",
            "run-01-2",
            "iceoryx2",
            "run--1",
            "ifoc_0123456789abcdef_x",
        ] {
            assert_eq!(RunOwner::parse(other), None, "{other}");
        }
        let alive = |state| {
            Some(ProcStat {
                state,
                start_ticks: 12_345_678,
            })
        };
        assert!(!o.is_dead(alive('S')));
        assert!(!o.is_dead(alive('R')));
        assert!(o.is_dead(alive('Z')), "a zombie is dead");
        assert!(o.is_dead(None), "no such process");
        assert!(
            o.is_dead(Some(ProcStat {
                state: 'S',
                start_ticks: 99
            })),
            "the pid was reused by a later process"
        );
    }

    #[test]
    fn stale_runs_are_removed_and_live_ones_left_alone() {
        let root = run_dir("stale-root");
        let _root_left = Leftovers(root.clone());
        let me = RunOwner::current().unwrap();
        // A dead run: this pid at another start time, its ports never released (as if killed).
        let dead = RunOwner {
            pid: me.pid,
            start_ticks: me.start_ticks + 1,
        };
        let dead_dir = root.join(dead.folder_name());
        let cfg = TelemetryConfig::new(&dead_dir, "stale");
        let prefix = cfg.prefix().unwrap();
        let rec = Recorder::open(&cfg, &RecorderOptions::default()).unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        p.publish(&plant(0, 1e-4)).unwrap();
        std::mem::forget(p);
        std::mem::forget(rec);
        assert!(shm_segments(&prefix) > 0);
        // A live run (this process) and a folder that is no run's.
        let live_dir = root.join(me.folder_name());
        std::fs::create_dir_all(live_dir.join("iceoryx2")).unwrap();
        std::fs::create_dir_all(root.join("not-a-run")).unwrap();
        let removed = cleanup_stale_runs(&root).unwrap();
        assert_eq!(removed.len(), 1, "{removed:?}");
        assert_eq!(removed[0].owner, dead);
        assert!(removed[0].removed.shm_segments > 0, "{removed:?}");
        assert!(removed[0].removed.files > 0, "{removed:?}");
        assert_eq!(shm_segments(&prefix), 0);
        assert!(!dead_dir.exists());
        assert!(live_dir.join("iceoryx2").exists());
        assert!(root.join("not-a-run").exists());
        assert!(cleanup_stale_runs(&root).unwrap().is_empty());
        assert!(cleanup_stale_runs(&root.join("missing"))
            .unwrap()
            .is_empty());
    }
}
