//! `rig bench rt`: the real-time figures of the SocketCAN path, each beside a baseline measured
//! on the same machine in the same invocation.
//!
//! 1. **Wake-up jitter.** `cyclictest -m -p P -i I` (rt-tests) gives the machine's own wake-up
//!    latency for a periodic SCHED_FIFO thread; the controller's control loop, in a real
//!    `rig run` over the bus, reports its own in the same units (the time from each absolute
//!    deadline to the wake-up).
//! 2. **Command-to-feedback round trip.** A raw-socket echo is the floor: a CAN_RAW socket that
//!    writes a frame and blocks in `read` until a second process, which does nothing but `read`
//!    and `write` the frame back, answers. The rig's figure is the controller's, in a `rig run
//!    --lockstep`: from sending its command (encoded, E2E-stamped) to receiving and accepting
//!    the plant process's feedback that echoes it (the plant decodes, checks, applies the
//!    command, integrates one control period, encodes and stamps the answer).
//!
//! Both loops run at the same period and priority, with memory locked. Each baseline runs in two
//! halves, one before and one after the rig's run, pooled. The rig's run itself leaves the
//! real-time policy for its own threads (bus monitor, recorder, supervision), so only the two
//! node processes run at the benchmark's priority, as the baselines' processes do. The ratios
//! are what matter: inside an emulated VM every figure is about ten times a real machine's.

use crate::realtime::rt::{apply, now_ns, LatencyHistogram, PeriodicTimer, RtSettings};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;
use socketcan::{CanFilter, CanSocket, Socket, SocketOptions};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Identifier of the raw echo's request frame (the `CurrentCommand` id, so the frame is the
/// same size and priority as the rig's).
pub const RAW_REQUEST_ID: u32 = 0x100;
/// Identifier of the raw echo's answer (the `SpeedFeedback` id).
pub const RAW_REPLY_ID: u32 = 0x101;

/// p50, p99 and maximum of a latency distribution (µs).
#[derive(Debug, Clone, Copy, Serialize, PartialEq, schemars::JsonSchema)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median (µs, bucket upper edge).
    pub p50: f64,
    /// 99th percentile (µs, bucket upper edge).
    pub p99: f64,
    /// Largest (µs).
    pub max: f64,
}

impl Percentiles {
    /// From a histogram; `None` when it is empty.
    pub fn of(h: &LatencyHistogram) -> Option<Self> {
        Some(Self {
            count: h.count(),
            p50: h.quantile_us(0.5)?,
            p99: h.quantile_us(0.99)?,
            max: h.max_ns() as f64 / 1000.0,
        })
    }

    /// From the `{count, p50, p99, max}` object a node summary carries.
    pub fn from_json(v: &Value) -> Option<Self> {
        Some(Self {
            count: v.get("count")?.as_u64()?,
            p50: v.get("p50")?.as_f64()?,
            p99: v.get("p99")?.as_f64()?,
            max: v.get("max")?.as_f64()?,
        })
    }
}

/// Reads cyclictest's histogram output (`-h N -q`): lines of `bucket count` (µs, one column
/// per thread; the first is taken), plus its `# Histogram Overflows` line. Overflows are
/// counted at the histogram's end and in the maximum (`# Max Latencies`).
pub fn parse_cyclictest_histogram(text: &str) -> Result<LatencyHistogram> {
    let mut h = LatencyHistogram::default();
    let mut max_us: Option<i64> = None;
    let mut overflows = 0u64;
    let mut rows = 0usize;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim();
            let first_number = |s: &str| -> Option<i64> {
                s.split(':').nth(1)?.split_whitespace().next()?.parse().ok()
            };
            if rest.starts_with("Max Latenc") {
                max_us = first_number(rest);
            } else if rest.starts_with("Histogram Overflows") {
                overflows = first_number(rest).unwrap_or(0).max(0) as u64;
            }
            continue;
        }
        let mut cols = line.split_whitespace();
        let (Some(b), Some(n)) = (cols.next(), cols.next()) else {
            continue;
        };
        let (Ok(b), Ok(n)) = (b.parse::<i64>(), n.parse::<u64>()) else {
            continue;
        };
        rows += 1;
        h.record_many(b * 1000, n);
    }
    if rows == 0 {
        bail!("no histogram in cyclictest's output (was it run with -h?)");
    }
    let max_ns = max_us.map_or(0, |m| m * 1000);
    h.record_many(max_ns.max(20_000_000), overflows);
    // Without overflows the maximum is inside the histogram already, to the µs.
    h.raise_max(max_ns);
    Ok(h)
}

/// Runs `cyclictest -m -p prio -i interval_us -l cycles -h 20000 -q` and reads its histogram.
pub fn cyclictest(cycles: u64, interval_us: u64, prio: u8) -> Result<(LatencyHistogram, String)> {
    let args = [
        "-m".to_string(),
        format!("-p{prio}"),
        format!("-i{interval_us}"),
        format!("-l{cycles}"),
        "-h20000".to_string(),
        "-q".to_string(),
    ];
    let out = Command::new("cyclictest")
        .args(&args)
        .stderr(Stdio::inherit())
        .output()
        .context("cannot run cyclictest (Debian package rt-tests)")?;
    if !out.status.success() {
        bail!("cyclictest {} failed: {}", args.join(" "), out.status);
    }
    let h = parse_cyclictest_histogram(&String::from_utf8_lossy(&out.stdout))?;
    Ok((h, format!("cyclictest {}", args.join(" "))))
}

fn raw_socket(bus: &str, id: u32) -> Result<CanSocket> {
    let s = CanSocket::open(bus).with_context(|| format!("cannot open CAN_RAW on {bus}"))?;
    s.set_filters(&[CanFilter::new(id, 0x7FF)])
        .context("cannot set the raw socket's filter")?;
    Ok(s)
}

/// A classic `struct can_frame`: id (native endian), length, three pad bytes, 8 data bytes.
fn raw_frame(id: u32, counter: u32) -> [u8; 16] {
    let mut b = [0u8; 16];
    b[..4].copy_from_slice(&id.to_ne_bytes());
    b[4] = 8;
    b[8..12].copy_from_slice(&counter.to_ne_bytes());
    b
}

/// The raw echo's answering side: blocks in `read`, writes each request back as the answer.
/// Runs until killed.
pub fn raw_echo_server(bus: &str, rt: &RtSettings) -> Result<()> {
    let s = raw_socket(bus, RAW_REQUEST_ID)?;
    for line in apply(rt) {
        eprintln!("raw echo server: {line}");
    }
    let mut b = [0u8; 16];
    loop {
        let n = nix::unistd::read(s.as_fd(), &mut b).context("raw read")?;
        if n != 16 {
            continue;
        }
        b[..4].copy_from_slice(&RAW_REPLY_ID.to_ne_bytes());
        nix::unistd::write(s.as_fd(), &b).context("raw write")?;
    }
}

/// What the raw echo's asking side measured.
#[derive(Debug, Clone)]
pub struct RawEcho {
    /// Write-to-answer times.
    pub round_trip: LatencyHistogram,
    /// The loop's own wake-up latency.
    pub wakeup: LatencyHistogram,
    /// Periods whose answer had not come by the next deadline.
    pub late: u64,
}

/// The raw echo's asking side: every `period`, writes a request and blocks in `read` for the
/// answer with the same counter, at most until the next deadline.
pub fn raw_echo_client(
    bus: &str,
    cycles: u64,
    period: Duration,
    rt: &RtSettings,
) -> Result<RawEcho> {
    let s = raw_socket(bus, RAW_REPLY_ID)?;
    s.set_read_timeout(period).context("raw socket timeout")?;
    for line in apply(rt) {
        eprintln!("raw echo client: {line}");
    }
    let mut out = RawEcho {
        round_trip: LatencyHistogram::default(),
        wakeup: LatencyHistogram::default(),
        late: 0,
    };
    // Let the server reach its read first.
    std::thread::sleep(Duration::from_millis(200));
    let mut timer = PeriodicTimer::new(period, now_ns());
    let mut b = [0u8; 16];
    for k in 0..cycles {
        let w = timer.wait();
        out.wakeup.record(w.latency_ns);
        let counter = k as u32;
        let req = raw_frame(RAW_REQUEST_ID, counter);
        let t0 = now_ns();
        nix::unistd::write(s.as_fd(), &req).context("raw write")?;
        let mut answered = false;
        while now_ns() < timer.next_due_ns() {
            match nix::unistd::read(s.as_fd(), &mut b) {
                Ok(16) if b[8..12] == counter.to_ne_bytes() => {
                    out.round_trip.record(now_ns() - t0);
                    answered = true;
                    break;
                }
                Ok(_) => {}
                Err(nix::errno::Errno::EAGAIN | nix::errno::Errno::EINTR) => break,
                Err(e) => return Err(e).context("raw read"),
            }
        }
        if !answered {
            out.late += 1;
        }
    }
    Ok(out)
}

/// Runs the raw echo: the answering side as a child process (`exe` with `server_args`), the
/// asking side here.
pub fn raw_echo(
    exe: &Path,
    server_args: &[String],
    bus: &str,
    cycles: u64,
    period: Duration,
    rt: &RtSettings,
) -> Result<RawEcho> {
    let mut child = Command::new(exe)
        .args(server_args)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    // In a thread of its own: its real-time policy must not pass to the processes this one
    // starts afterwards (the rig's run would otherwise inherit SCHED_FIFO for its own threads).
    let r = std::thread::scope(|s| {
        s.spawn(|| raw_echo_client(bus, cycles, period, rt))
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the raw echo client panicked")))
    });
    let _ = child.kill();
    let _ = child.wait();
    r
}

/// The rig's own figures, from the report of a `rig run --lockstep`.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct RigFigures {
    /// The controller loop's wake-up latency.
    pub wakeup: Percentiles,
    /// The controller's command-to-feedback round trip.
    pub round_trip: Percentiles,
    /// Control periods whose answer came after the next deadline.
    pub round_trip_late: u64,
    /// The controller loop's wall period (µs).
    pub period_us: f64,
    /// Telemetry samples lost (plant + controller).
    pub telemetry_lost: u64,
    /// Scheduling policies in the run: controller, plant, and the rig's own threads.
    pub policies: [String; 3],
    /// The run's folder.
    pub run_dir: PathBuf,
}

/// Reads the figures out of a `rig run --lockstep` report.
pub fn rig_figures(report: &Value, run_dir: &Path) -> Result<RigFigures> {
    let c = &report["extra"]["controller"];
    let pick = |v: &Value, what: &str| {
        Percentiles::from_json(v).with_context(|| format!("the run's report has no {what}"))
    };
    let t = &report["extra"]["telemetry"];
    let policy = |v: &Value| v.as_str().unwrap_or("unknown").to_string();
    Ok(RigFigures {
        policies: [
            policy(&c["policy"]),
            policy(&report["extra"]["plant"]["policy"]),
            policy(&report["extra"]["rig_policy"]),
        ],
        wakeup: pick(&c["wakeup_latency_us"], "controller wake-up latency")?,
        round_trip: pick(
            &c["round_trip_us"],
            "controller round trip (was it run --lockstep?)",
        )?,
        round_trip_late: c["round_trip_late"].as_u64().unwrap_or(0),
        period_us: c["period_wall_us"].as_f64().unwrap_or(f64::NAN),
        telemetry_lost: t["plant_lost"].as_u64().unwrap_or(0)
            + t["controller_lost"].as_u64().unwrap_or(0),
        run_dir: run_dir.to_path_buf(),
    })
}

/// One line of the comparison.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct Comparison {
    /// What is compared.
    pub what: String,
    /// The baseline's figures.
    pub baseline: Percentiles,
    /// The rig's.
    pub rig: Percentiles,
    /// rig p99 / baseline p99.
    pub p99_ratio: f64,
    /// rig p50 / baseline p50.
    pub p50_ratio: f64,
    /// The largest p99 ratio accepted.
    pub floor: f64,
    /// Whether the p99 ratio is within the floor.
    pub within: bool,
}

impl Comparison {
    /// Compares `rig` with `baseline` against a p99 ratio `floor`.
    pub fn new(what: &str, baseline: Percentiles, rig: Percentiles, floor: f64) -> Self {
        let p99_ratio = rig.p99 / baseline.p99;
        Self {
            what: what.to_string(),
            baseline,
            rig,
            p99_ratio,
            p50_ratio: rig.p50 / baseline.p50,
            floor,
            within: p99_ratio <= floor,
        }
    }
}

/// What `rig bench rt` runs.
#[derive(Debug, Clone)]
pub struct RtBenchOptions {
    /// CAN interface (the same for the raw echo and the rig).
    pub bus: String,
    /// Cycles of cyclictest and of the raw echo (`None`: as many as the scenario has control
    /// periods, so all three measure alike).
    pub cycles: Option<u64>,
    /// SCHED_FIFO priority of every measured loop.
    pub priority: u8,
    /// The scenario of the rig's run; its control rate and `time_scale` set the loop period.
    pub scenario: PathBuf,
    /// Simulated seconds per wall second of the rig's run.
    pub time_scale: f64,
    /// Output folder.
    pub out: PathBuf,
    /// Largest accepted p99 ratio, for the jitter and for the round trip.
    pub floor: f64,
}

/// Everything `rig bench rt` measured.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct RtBenchReport {
    /// The loop period of all three (µs).
    pub period_us: f64,
    /// SCHED_FIFO priority used.
    pub priority: u8,
    /// The cyclictest command line (run twice, before and after the rig's run).
    pub cyclictest: String,
    /// cyclictest's wake-up latency.
    pub cyclictest_latency: Percentiles,
    /// The raw echo loop's own wake-up latency (a plain loop on the rig's timer).
    pub raw_loop_latency: Percentiles,
    /// The raw echo's round trip.
    pub raw_round_trip: Percentiles,
    /// Raw echo periods without an answer by the next deadline.
    pub raw_late: u64,
    /// The rig's figures.
    pub rig: RigFigures,
    /// Controller wake-up latency against cyclictest's.
    pub jitter: Comparison,
    /// The controller's round trip against the raw echo's.
    pub round_trip: Comparison,
    /// `uname -r` and the CPU model, for the record.
    pub machine: String,
}

fn machine() -> String {
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .unwrap_or("")
        .trim()
        .to_string();
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("Linux {}, {cpus} CPU(s), {cpu}", kernel.trim())
}

/// Runs cyclictest, the raw echo and a `rig run --lockstep` one after the other with the same
/// period and priority, and compares. `exe` is the `rig` executable (it runs the raw echo's
/// answering side and the rig's run as child processes).
pub fn run(exe: &Path, opts: &RtBenchOptions) -> Result<RtBenchReport> {
    let s = crate::experiment::scenario::Scenario::from_file(&opts.scenario)?;
    let period = Duration::from_secs_f64(1.0 / s.rates.control_hz / opts.time_scale);
    let period_us = period.as_secs_f64() * 1e6;
    if period_us.fract().abs() > 1e-6 || period_us < 1.0 {
        bail!("the control period at this time scale is {period_us} µs; cyclictest needs whole µs");
    }
    let cycles = opts
        .cycles
        .unwrap_or_else(|| (s.duration * s.rates.control_hz).round() as u64);
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create {}", opts.out.display()))?;
    let rt = RtSettings {
        fifo_priority: Some(opts.priority),
        lock_memory: true,
        cpu: None,
    };
    // Each baseline runs in two halves, before and after the rig's run, so that a machine whose
    // speed drifts during the benchmark (a VM on a shared host does) weighs on both sides alike.
    if cycles < 2 {
        bail!(
            "--cycles {cycles}: the benchmark needs at least 2 (each baseline runs in two halves)"
        );
    }
    let halves = [cycles / 2, cycles - cycles / 2];
    eprintln!(
        "[bench rt] 1/5 cyclictest, {} cycles of {period_us} µs",
        halves[0]
    );
    let (mut cyc, cyc_cmd) = cyclictest(halves[0], period_us as u64, opts.priority)?;
    eprintln!("[bench rt] 2/5 raw-socket echo over {}", opts.bus);
    let prio = opts.priority.to_string();
    let server_args: Vec<String> = [
        "bench",
        "raw-echo-server",
        "--bus",
        &opts.bus,
        "--rt-priority",
        &prio,
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let mut raw = raw_echo(exe, &server_args, &opts.bus, halves[0], period, &rt)?;
    eprintln!(
        "[bench rt] 3/5 rig run --lockstep {}",
        opts.scenario.display()
    );
    let run_dir = opts.out.join("run");
    let st = Command::new(exe)
        .arg("run")
        .arg(&opts.scenario)
        .args(["--bus", &opts.bus, "--lockstep", "--lock-memory"])
        .args(["--rt-priority", &prio])
        .args(["--time-scale", &opts.time_scale.to_string()])
        .arg("--out")
        .arg(&run_dir)
        .stdout(Stdio::null())
        .status()
        .context("cannot start rig run")?;
    if st.code() == Some(2) || st.code().is_none() {
        bail!("rig run failed ({st}); see its messages above");
    }
    eprintln!("[bench rt] 4/5 raw-socket echo, second half");
    let raw2 = raw_echo(exe, &server_args, &opts.bus, halves[1], period, &rt)?;
    raw.round_trip.merge(&raw2.round_trip);
    raw.wakeup.merge(&raw2.wakeup);
    raw.late += raw2.late;
    eprintln!("[bench rt] 5/5 cyclictest, second half");
    let (cyc2, _) = cyclictest(halves[1], period_us as u64, opts.priority)?;
    cyc.merge(&cyc2);
    let report_path = run_dir.join("report.json");
    let report: Value = serde_json::from_str(
        &std::fs::read_to_string(&report_path)
            .with_context(|| format!("cannot read {}", report_path.display()))?,
    )
    .with_context(|| format!("{} is not JSON", report_path.display()))?;
    let rig = rig_figures(&report, &run_dir)?;
    // Like against like: both nodes at the baselines' priority, nothing of the rig's beside them.
    let want = format!("SCHED_FIFO {}", opts.priority);
    if rig.policies[..2] != [want.clone(), want.clone()] || rig.policies[2] != "SCHED_OTHER" {
        bail!(
            "the rig's run did not have the benchmark's scheduling: controller {}, plant {} (want {want}), the rig's own threads {} (want SCHED_OTHER)",
            rig.policies[0],
            rig.policies[1],
            rig.policies[2]
        );
    }
    let none = |what: &str| anyhow::anyhow!("no {what} samples");
    let cyclictest_latency = Percentiles::of(&cyc).ok_or_else(|| none("cyclictest"))?;
    let raw_round_trip = Percentiles::of(&raw.round_trip).ok_or_else(|| none("raw echo"))?;
    Ok(RtBenchReport {
        period_us,
        priority: opts.priority,
        cyclictest: format!("{cyc_cmd}, twice"),
        cyclictest_latency,
        raw_loop_latency: Percentiles::of(&raw.wakeup).ok_or_else(|| none("raw loop"))?,
        raw_round_trip,
        raw_late: raw.late,
        jitter: Comparison::new(
            "control-loop wake-up latency vs cyclictest",
            cyclictest_latency,
            rig.wakeup,
            opts.floor,
        ),
        round_trip: Comparison::new(
            "command-to-feedback round trip vs raw-socket echo",
            raw_round_trip,
            rig.round_trip,
            opts.floor,
        ),
        rig,
        machine: machine(),
    })
}

/// The report as a Markdown table.
pub fn markdown(r: &RtBenchReport) -> String {
    let row = |name: &str, p: &Percentiles| {
        format!(
            "| {name} | {} | {:.0} | {:.0} | {:.0} |\n",
            p.count, p.p50, p.p99, p.max
        )
    };
    let mut s = format!(
        "Machine: {}\nPeriod {} µs, SCHED_FIFO {}, memory locked.\n\n\
         | what | samples | p50 (µs) | p99 (µs) | max (µs) |\n|---|---|---|---|---|\n",
        r.machine, r.period_us, r.priority
    );
    s += &row(
        &format!("wake-up: `{}`", r.cyclictest),
        &r.cyclictest_latency,
    );
    s += &row("wake-up: raw echo loop (rig timer)", &r.raw_loop_latency);
    s += &row(
        "wake-up: controller process, rig run --lockstep",
        &r.rig.wakeup,
    );
    s += &row("round trip: raw-socket echo", &r.raw_round_trip);
    s += &row(
        "round trip: controller → plant → controller",
        &r.rig.round_trip,
    );
    s += "\n| comparison | p50 ratio | p99 ratio | floor | |\n|---|---|---|---|---|\n";
    for c in [&r.jitter, &r.round_trip] {
        s += &format!(
            "| {} | {:.2} | {:.2} | {:.2} | {} |\n",
            c.what,
            c.p50_ratio,
            c.p99_ratio,
            c.floor,
            if c.within { "within" } else { "**above**" }
        );
    }
    s += &format!(
        "\nLate answers: raw {}, rig {}; telemetry samples lost in the rig's run: {}.\n\
         Scheduling in the rig's run: controller {}, plant {}, the rig's own threads (bus monitor, \
         recorder, supervision) {}.\n",
        r.raw_late,
        r.rig.round_trip_late,
        r.rig.telemetry_lost,
        r.rig.policies[0],
        r.rig.policies[1],
        r.rig.policies[2]
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histogram_is_read_with_overflows_and_maximum() {
        let text = "# /dev/cpu_dma_latency set to 0us\n\
                    000000 000000\n000001 000010\n000002 000080\n000003 000009\n\
                    000004 000000\n# Total: 000000100\n# Min Latencies: 00001\n\
                    # Avg Latencies: 00002\n# Max Latencies: 25000\n\
                    # Histogram Overflows: 00001\n";
        let h = parse_cyclictest_histogram(text).unwrap();
        assert_eq!(h.count(), 100);
        // 10 at 1 µs, 80 at 2 µs: the median is in the 2 µs bucket (upper edge 3 µs).
        assert_eq!(h.quantile_us(0.5), Some(3.0));
        assert_eq!(h.quantile_us(0.99), Some(4.0));
        assert_eq!(h.quantile_us(1.0), Some(25_000.0));
        assert_eq!(h.max_ns(), 25_000_000);
    }

    #[test]
    fn output_without_a_histogram_is_an_error() {
        let e = parse_cyclictest_histogram(
            "T: 0 ( 123) P:80 I:1000 C: 10 Min: 1 Act: 2 Avg: 2 Max: 9\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("no histogram"), "{e}");
    }

    #[test]
    fn a_comparison_is_within_its_floor_only_up_to_it() {
        let p = |p50, p99| Percentiles {
            count: 10,
            p50,
            p99,
            max: p99,
        };
        assert!(Comparison::new("x", p(10.0, 100.0), p(12.0, 150.0), 1.5).within);
        assert!(!Comparison::new("x", p(10.0, 100.0), p(12.0, 151.0), 1.5).within);
        assert_eq!(
            Comparison::new("x", p(10.0, 100.0), p(20.0, 50.0), 1.5).p50_ratio,
            2.0
        );
    }

    #[test]
    fn rig_figures_need_the_lockstep_round_trip() {
        let r = serde_json::json!({"extra": {"controller": {
            "wakeup_latency_us": {"count": 5, "p50": 3.0, "p99": 9.0, "max": 12.0},
            "period_wall_us": 1000.0}, "telemetry": {}}});
        let e = rig_figures(&r, Path::new("x")).unwrap_err();
        assert!(e.to_string().contains("--lockstep"), "{e}");
    }
}
