//! Real-time plumbing for the node processes, the gateway and the benchmarks (the supervisor
//! uses it to leave a real-time policy and to read the clock): a periodic timer on absolute CLOCK_MONOTONIC
//! deadlines, the optional real-time settings (SCHED_FIFO priority, locked memory, CPU
//! affinity) each reported when the system refuses it, and an allocation-free histogram of
//! wake-up latencies.
//!
//! Deadlines are absolute (`clock_nanosleep(TIMER_ABSTIME)`): the k-th wake-up is due at
//! `t0 + k·period` whatever happened before, so lateness never accumulates. A wake-up later than
//! one whole period is an overrun; the timer then moves past the missed deadlines and reports
//! them in `Wakeup::missed`, and the caller runs their steps back to back
//! (`node_process::periodic`), so simulated time never skips.

use nix::sys::time::TimeSpec;
use nix::time::{clock_gettime, clock_nanosleep, ClockId, ClockNanosleepFlags};
use std::time::Duration;

/// Real-time settings a process asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1–99) for the calling thread.
    pub fifo_priority: Option<u8>,
    /// Lock all current and future memory (no page faults in the loop).
    pub lock_memory: bool,
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
}

/// This process's request for a 0 µs CPU wake-up latency (PM QoS): the kernel honours it while
/// the file stays open, so it is kept open for the life of the process.
static CPU_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

/// Asks the kernel to keep every CPU out of idle states it takes longer than 0 µs to leave, by
/// writing 0 to `/dev/cpu_dma_latency` and holding the file open (cyclictest does the same
/// while it measures). Waking from a deep idle state is a large part of a wake-up's latency.
fn hold_cpu_latency_zero() -> Result<(), String> {
    use std::io::Write;
    if CPU_LATENCY.get().is_some() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| e.to_string())?;
    f.write_all(&0i32.to_ne_bytes())
        .map_err(|e| e.to_string())?;
    let _ = CPU_LATENCY.set(f);
    Ok(())
}

/// Applies `s` to the calling thread; returns one line per setting, saying whether it took.
/// With a real-time priority the process also holds the CPUs' wake-up latency at 0 µs
/// (`/dev/cpu_dma_latency`) for as long as it runs.
pub fn apply(s: &RtSettings) -> Vec<String> {
    let mut out = Vec::new();
    if s.lock_memory {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => out.push("mlockall: memory locked".into()),
            Err(e) => out.push(format!(
                "mlockall refused ({e}); running with pageable memory"
            )),
        }
    }
    if let Some(cpu) = s.cpu {
        use nix::sched::{sched_setaffinity, CpuSet};
        let mut set = CpuSet::new();
        let r = set
            .set(cpu)
            .and_then(|_| sched_setaffinity(nix::unistd::Pid::from_raw(0), &set));
        match r {
            Ok(()) => out.push(format!("affinity: pinned to CPU {cpu}")),
            Err(e) => out.push(format!(
                "affinity to CPU {cpu} refused ({e}); running unpinned"
            )),
        }
    }
    if let Some(p) = s.fifo_priority {
        use thread_priority::{
            set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
            ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        };
        let r = ThreadPriorityValue::try_from(p)
            .map_err(|e| format!("{e:?}"))
            .and_then(|v| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(v),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        match r {
            Ok(()) => out.push(format!("SCHED_FIFO priority {p}")),
            Err(e) => out.push(format!(
                "SCHED_FIFO priority {p} refused ({e}); running SCHED_OTHER"
            )),
        }
        match hold_cpu_latency_zero() {
            Ok(()) => out.push("cpu_dma_latency: 0 µs, held while the process runs".into()),
            Err(e) => out.push(format!(
                "cpu_dma_latency refused ({e}); the CPUs may enter deep idle states between periods"
            )),
        }
    }
    for line in &out {
        if line.contains("refused") {
            tracing::warn!(target: "ifoc_rig::rt", "{line}");
        } else {
            tracing::info!(target: "ifoc_rig::rt", "{line}");
        }
    }
    out
}

/// The calling thread's scheduling policy: `SCHED_OTHER`, `SCHED_FIFO 80`, `SCHED_RR 10`, …
pub fn thread_policy() -> String {
    use thread_priority::{
        thread_native_id, thread_schedule_policy_param, NormalThreadSchedulePolicy,
        RealtimeThreadSchedulePolicy as Rt, ThreadSchedulePolicy as P,
    };
    match thread_schedule_policy_param(thread_native_id()) {
        Ok((P::Realtime(p), param)) => {
            let name = match p {
                Rt::Fifo => "SCHED_FIFO",
                Rt::RoundRobin => "SCHED_RR",
                Rt::Deadline => "SCHED_DEADLINE",
            };
            format!("{name} {}", param.sched_priority)
        }
        Ok((P::Normal(NormalThreadSchedulePolicy::Other), _)) => "SCHED_OTHER".into(),
        Ok((P::Normal(NormalThreadSchedulePolicy::Batch), _)) => "SCHED_BATCH".into(),
        Ok((P::Normal(NormalThreadSchedulePolicy::Idle), _)) => "SCHED_IDLE".into(),
        Err(e) => format!("unknown ({e:?})"),
    }
}

/// Puts the calling thread on the time-sharing policy (SCHED_OTHER) if it runs under a
/// real-time one. Threads and processes it starts afterwards inherit the policy, so a
/// supervisor started from a real-time thread (`chrt -f 80 rig run`, or a benchmark's
/// real-time loop) does not hand that priority to its own housekeeping threads, which would
/// then compete with the real-time loops it supervises. Returns the policy it left, if any.
pub fn drop_realtime() -> Result<Option<String>, String> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, thread_schedule_policy,
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
    };
    if !matches!(
        thread_schedule_policy(),
        Ok(ThreadSchedulePolicy::Realtime(_))
    ) {
        return Ok(None);
    }
    let before = thread_policy();
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(0u8.try_into().map_err(|e| format!("{e:?}"))?),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| format!("cannot leave {before}: {e:?}"))?;
    Ok(Some(before))
}

/// Wall-clock time now (CLOCK_REALTIME, ns since the epoch): the clock of the kernel's frame
/// receive timestamps.
pub fn realtime_ns() -> i64 {
    let t = clock_gettime(ClockId::CLOCK_REALTIME).unwrap_or(TimeSpec::new(0, 0));
    t.tv_sec() * 1_000_000_000 + t.tv_nsec()
}

/// Monotonic time now (ns).
pub fn now_ns() -> i64 {
    let t = clock_gettime(ClockId::CLOCK_MONOTONIC).unwrap_or(TimeSpec::new(0, 0));
    t.tv_sec() * 1_000_000_000 + t.tv_nsec()
}

/// One wake-up of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wakeup {
    /// Index of the deadline this wake-up serves (0, 1, 2, …; jumps after an overrun).
    pub tick: u64,
    /// How late the wake-up was after its deadline (ns, ≥ 0).
    pub latency_ns: i64,
    /// Deadlines already past at this wake-up (the previous step overran, or the wake-up came
    /// late).
    pub missed: u64,
}

/// A periodic timer on absolute CLOCK_MONOTONIC deadlines.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: i64,
    start_ns: i64,
    tick: u64,
}

impl PeriodicTimer {
    /// A timer whose tick 0 is due at `start_ns` (monotonic ns).
    pub fn new(period: Duration, start_ns: i64) -> Self {
        Self {
            period_ns: period.as_nanos().max(1) as i64,
            start_ns,
            tick: 0,
        }
    }

    /// The period (ns).
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// The deadline of tick `k` (monotonic ns).
    pub fn due_ns(&self, k: u64) -> i64 {
        self.start_ns + k as i64 * self.period_ns
    }

    /// The next deadline [`Self::wait`] will sleep to (monotonic ns).
    pub fn next_due_ns(&self) -> i64 {
        self.due_ns(self.tick)
    }

    /// Sleeps until the next deadline and reports how late the wake-up was.
    pub fn wait(&mut self) -> Wakeup {
        let due = self.start_ns + self.tick as i64 * self.period_ns;
        let ts = TimeSpec::new(due / 1_000_000_000, due % 1_000_000_000);
        // Restart after a signal; an absolute deadline makes that exact.
        while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &ts,
        ) {}
        let now = now_ns();
        let latency_ns = (now - due).max(0);
        let this = self.tick;
        // If we woke past the next deadline too, skip to the first deadline still ahead.
        let behind = (now - due) / self.period_ns;
        let missed = behind.max(0) as u64;
        self.tick += 1 + missed;
        Wakeup {
            tick: this,
            latency_ns,
            missed,
        }
    }
}

/// The largest latency with a bucket of its own (µs); anything longer falls in the overflow bucket.
const OVERFLOW_US: u64 = 20_000;

/// Significant figures of the HDR histogram: with 4, every value below 2¹⁵ = 32 768 has a bucket
/// of its own, so 1 µs units up to [`OVERFLOW_US`] are counted exactly, not approximately.
const SIGNIFICANT_FIGURES: u8 = 4;

/// Wake-up latency histogram: 1 µs buckets up to 20 ms, then one overflow bucket. The counts
/// live in an [`hdrhistogram::Histogram`] of whole microseconds whose bounds (0–20 000 µs, exact
/// at every value) are allocated at construction and never resized, so recording allocates
/// nothing.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    /// Counts by whole microsecond, the overflow bucket at [`OVERFLOW_US`].
    hist: hdrhistogram::Histogram<u64>,
    max_ns: i64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        let hist = hdrhistogram::Histogram::new_with_bounds(1, OVERFLOW_US, SIGNIFICANT_FIGURES)
            .expect("valid histogram bounds");
        Self { hist, max_ns: 0 }
    }
}

impl LatencyHistogram {
    /// The bucket of a latency (ns): its whole microseconds, at most [`OVERFLOW_US`].
    fn bucket(ns: i64) -> u64 {
        (ns.max(0) as u64 / 1000).min(OVERFLOW_US)
    }

    /// Records one latency (ns).
    pub fn record(&mut self, ns: i64) {
        self.record_many(ns, 1);
    }

    /// Records `n` latencies of `ns` each (nothing when `n` is 0).
    pub fn record_many(&mut self, ns: i64, n: u64) {
        if n == 0 {
            return;
        }
        // The bucket is within the bounds, so this neither fails nor resizes.
        self.hist.saturating_record_n(Self::bucket(ns), n);
        self.max_ns = self.max_ns.max(ns);
    }

    /// Adds every latency `other` recorded.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        self.hist
            .add(&other.hist)
            .expect("histograms of the same bounds add");
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    /// Raises the recorded maximum to `ns` (for a source that reports its maximum apart).
    pub fn raise_max(&mut self, ns: i64) {
        self.max_ns = self.max_ns.max(ns);
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Largest latency (ns).
    pub fn max_ns(&self) -> i64 {
        self.max_ns
    }

    /// Count, p50, p99 (µs, see [`Self::quantile_us`]) and maximum (µs) as JSON.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "count": self.count(),
            "p50": self.quantile_us(0.5),
            "p99": self.quantile_us(0.99),
            "max": self.max_ns() as f64 / 1000.0,
        })
    }

    /// The `q`-quantile (0–1) in µs, to the bucket's upper edge; `None` when empty. The overflow
    /// bucket's upper edge is the maximum.
    pub fn quantile_us(&self, q: f64) -> Option<f64> {
        if self.hist.is_empty() {
            return None;
        }
        // The smallest bucket whose cumulative count reaches ⌈q·count⌉ (at least 1).
        let us = self.hist.value_at_quantile(q.clamp(0.0, 1.0));
        Some(if us >= OVERFLOW_US {
            self.max_ns as f64 / 1000.0
        } else {
            (us + 1) as f64
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_leaves_a_real_time_policy_and_what_it_starts_inherits_that() {
        // In a thread of its own: the policy is per thread.
        std::thread::spawn(|| {
            let took = apply(&RtSettings {
                fifo_priority: Some(10),
                ..Default::default()
            });
            if !nix::unistd::geteuid().is_root() && thread_policy() == "SCHED_OTHER" {
                // Without the right to real-time scheduling there is nothing to leave.
                assert_eq!(drop_realtime(), Ok(None), "{took:?}");
                return;
            }
            assert_eq!(thread_policy(), "SCHED_FIFO 10", "{took:?}");
            // A thread started now inherits SCHED_FIFO 10 ...
            let inherited = std::thread::spawn(thread_policy).join().unwrap();
            assert_eq!(inherited, "SCHED_FIFO 10");
            assert_eq!(drop_realtime(), Ok(Some("SCHED_FIFO 10".into())));
            assert_eq!(thread_policy(), "SCHED_OTHER");
            // ... and one started after the drop does not.
            let after = std::thread::spawn(thread_policy).join().unwrap();
            assert_eq!(after, "SCHED_OTHER");
            assert_eq!(drop_realtime(), Ok(None), "nothing left to drop");
        })
        .join()
        .unwrap();
    }

    #[test]
    fn quantiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::default();
        for i in 0..1000 {
            h.record(i * 1000 + 500); // 0.5 µs … 999.5 µs
        }
        assert_eq!(h.quantile_us(0.5), Some(500.0));
        assert_eq!(h.quantile_us(0.99), Some(990.0));
        assert_eq!(h.quantile_us(1.0), Some(1000.0));
        h.record(50_000_000);
        assert_eq!(h.max_ns(), 50_000_000);
        assert_eq!(h.quantile_us(1.0), Some(50_000.0));
    }

    /// The histogram as it was before it was kept in an HDR histogram: an array of 1 µs buckets
    /// and an overflow bucket, walked to ⌈q·count⌉.
    struct Buckets {
        counts: Vec<u64>,
        count: u64,
        max_ns: i64,
    }

    impl Buckets {
        fn new() -> Self {
            Self {
                counts: vec![0; 20_001],
                count: 0,
                max_ns: 0,
            }
        }

        fn record_many(&mut self, ns: i64, n: u64) {
            if n == 0 {
                return;
            }
            let us = (ns.max(0) / 1000) as usize;
            self.counts[us.min(20_000)] += n;
            self.count += n;
            self.max_ns = self.max_ns.max(ns);
        }

        fn quantile_us(&self, q: f64) -> Option<f64> {
            if self.count == 0 {
                return None;
            }
            let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
            let mut seen = 0;
            for (i, n) in self.counts.iter().enumerate() {
                seen += n;
                if seen >= target {
                    return Some(if i == 20_000 {
                        self.max_ns as f64 / 1000.0
                    } else {
                        (i + 1) as f64
                    });
                }
            }
            Some(self.max_ns as f64 / 1000.0)
        }
    }

    /// Over random latencies across 0–25 ms (some in the overflow bucket, some negative), with
    /// repeated records and a merge, every quantile equals the plain bucket array's.
    #[test]
    fn quantiles_equal_those_of_plain_1_us_buckets() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            // xorshift64*
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            state.wrapping_mul(0x2545_F491_4F6C_DD1D)
        };
        for round in 0..20 {
            let (mut a, mut b) = (LatencyHistogram::default(), LatencyHistogram::default());
            let mut want = Buckets::new();
            let samples = 1 + next() % 5_000;
            for i in 0..samples {
                // Mostly short, as wake-ups are, with a long tail.
                let r = next();
                let ns = match r % 10 {
                    0 => (r >> 8) as i64 % 25_000_000,
                    1 => -((r >> 8) as i64 % 2_000),
                    _ => (r >> 8) as i64 % 200_000,
                };
                let n = if i % 7 == 0 { next() % 4 } else { 1 };
                let h = if i % 2 == 0 { &mut a } else { &mut b };
                if n == 1 {
                    h.record(ns);
                } else {
                    h.record_many(ns, n);
                }
                want.record_many(ns, n);
            }
            a.merge(&b);
            assert_eq!(a.count(), want.count, "round {round}");
            assert_eq!(a.max_ns(), want.max_ns, "round {round}");
            for k in 0..=1000 {
                let q = k as f64 / 1000.0;
                assert_eq!(
                    a.quantile_us(q),
                    want.quantile_us(q),
                    "round {round}, q {q}"
                );
            }
            for q in [0.5, 0.9, 0.99, 0.999, 0.9999, -1.0, 2.0] {
                assert_eq!(
                    a.quantile_us(q),
                    want.quantile_us(q),
                    "round {round}, q {q}"
                );
            }
            assert_eq!(
                a.to_json()["p99"],
                serde_json::json!(want.quantile_us(0.99))
            );
        }
        let empty = LatencyHistogram::default();
        assert_eq!(empty.quantile_us(0.5), None);
        assert_eq!(
            empty.to_json(),
            serde_json::json!({"count": 0, "p50": null, "p99": null, "max": 0.0})
        );
    }

    /// The JSON keeps its shape: count, p50, p99 (bucket upper edges, µs) and max (µs).
    #[test]
    fn the_json_has_count_p50_p99_and_max() {
        let mut h = LatencyHistogram::default();
        h.record_many(12_345, 98);
        h.record(30_000_000);
        h.record(7_900);
        assert_eq!(
            h.to_json(),
            serde_json::json!({"count": 100, "p50": 13.0, "p99": 13.0, "max": 30_000.0})
        );
        h.raise_max(31_000_000);
        assert_eq!(h.quantile_us(1.0), Some(31_000.0));
    }

    /// Deadlines are absolute: the k-th wake-up never comes before t0 + k·period, and the run's
    /// total length is k·period plus one wake-up latency, not k times anything.
    #[test]
    fn the_timer_keeps_absolute_deadlines() {
        let period = Duration::from_millis(2);
        let t0 = now_ns() + 1_000_000;
        let mut t = PeriodicTimer::new(period, t0);
        let mut last = 0;
        for _ in 0..50 {
            let w = t.wait();
            let now = now_ns();
            let due = t0 + w.tick as i64 * 2_000_000;
            assert!(now >= due, "woke before the deadline");
            assert!(w.tick >= last);
            last = w.tick + 1;
        }
        assert!(last >= 50);
    }

    #[test]
    fn an_overrun_skips_the_missed_deadlines() {
        let mut t = PeriodicTimer::new(Duration::from_millis(1), now_ns());
        let _ = t.wait();
        std::thread::sleep(Duration::from_millis(5));
        let w = t.wait();
        assert!(w.missed >= 3, "{w:?}");
        let w2 = t.wait();
        assert_eq!(w2.tick, w.tick + 1 + w.missed);
    }
}
