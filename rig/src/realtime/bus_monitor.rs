//! The bus monitor of a bus run: a thread per interface that reads the nodes' traffic in
//! batches with the kernel's receive stamps, writes it as a candump log, counts frames by message
//! and wire bits, follows the nodes' reported states and pairs each command with the feedback
//! that echoes it. It wakes in the middle of a control period ([`QuietPhase`]), away from the
//! instants at which the nodes send.

use crate::experiment::bus::BusEvent;
use crate::realtime::candump::write_frame;
use crate::realtime::socketcan::SocketCanBus;
use anyhow::{Context, Result};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{Message, MessageKind, NodeState};
use serde::Serialize;

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the bus monitor saw.
#[derive(Debug, Default, Clone)]
pub struct BusLog {
    /// Frames seen, by message.
    pub frames: std::collections::BTreeMap<String, u64>,
    /// Last state the plant reported.
    pub plant_state: Option<NodeState>,
    /// Last state the controller reported.
    pub controller_state: Option<NodeState>,
    /// Data frames in total and wire bits (standard id, no stuffing: 47 + 8n).
    pub bits: u64,
    /// Frames the kernel dropped from the monitor's queue (a full queue): the candump log and
    /// the counts miss exactly these. Known once a later frame gets through (the nodes' last
    /// status frames come after everything else).
    pub dropped: u64,
}

/// Pairs each `SpeedFeedback` with the `CurrentCommand` it answers (its `CmdEcho` is that
/// command's alive counter) and measures the time between the two as the monitor saw them.
#[derive(Debug, Default, Clone)]
pub struct RoundTripMonitor {
    /// When each alive counter value was last seen on a command (the kernel's receive time,
    /// ns, 0: never).
    sent_ns: [i64; 16],
    last_echo: Option<u8>,
    /// Command-to-feedback times (ns).
    pub hist: crate::realtime::rt::LatencyHistogram,
}

impl RoundTripMonitor {
    /// Takes a frame the kernel received at `now_ns`.
    pub fn on_frame(&mut self, f: &ifoc_protocol::Frame, now_ns: i64) {
        let c = codec();
        if f.id == c.id(MessageKind::CurrentCommand) {
            let k = codec().alive_counter(MessageKind::CurrentCommand, f);
            self.sent_ns[usize::from(k & 0x0F)] = now_ns;
        } else if f.id == c.id(MessageKind::SpeedFeedback) {
            if let Ok(Message::SpeedFeedback(fb)) = c.decode(f) {
                // The first feedback that carries a new echo answers that command.
                if self.last_echo != Some(fb.cmd_echo) {
                    let sent = self.sent_ns[usize::from(fb.cmd_echo & 0x0F)];
                    if sent > 0 && now_ns >= sent {
                        self.hist.record(now_ns - sent);
                    }
                    self.last_echo = Some(fb.cmd_echo);
                }
            }
        }
    }
}

/// Wakes the rig's own threads in the middle of the control period, away from its start, where
/// the controller sends its command and the plant answers: on a machine with few CPUs even the
/// timer interrupt that wakes a housekeeping thread would otherwise land in the middle of the
/// command-to-feedback exchange now and then. The period's phase comes from the commands on the
/// bus (their kernel receive times, as the bus monitor reads them); until the first one, and
/// for a controller that has stopped sending, it is plain sleeping.
#[derive(Debug)]
pub struct QuietPhase {
    /// Kernel receive time of the latest command seen (CLOCK_REALTIME ns; 0: none yet).
    last_command_ns: std::sync::atomic::AtomicI64,
    /// The control period in wall time (ns).
    period_ns: i64,
}

impl QuietPhase {
    /// For a control loop of `period` (wall time).
    pub fn new(period: Duration) -> Self {
        Self {
            last_command_ns: std::sync::atomic::AtomicI64::new(0),
            period_ns: (period.as_nanos() as i64).max(1),
        }
    }

    /// A command was on the bus at `t_ns` (CLOCK_REALTIME ns).
    pub fn command_at(&self, t_ns: i64) {
        self.last_command_ns.store(t_ns, Ordering::Relaxed);
    }

    /// The first mid-period instant at least `at_least` after `now_ns`, given a command at
    /// `last_ns`; `None` without a recent command (none, or none for the last second).
    pub fn next_quiet(&self, last_ns: i64, now_ns: i64, at_least: Duration) -> Option<i64> {
        let p = self.period_ns;
        if last_ns == 0 || now_ns - last_ns > 1_000_000_000 {
            return None;
        }
        let earliest = now_ns + at_least.as_nanos() as i64;
        let k = (earliest - last_ns - p / 2 + p - 1).div_euclid(p).max(0);
        Some(last_ns + p / 2 + k * p)
    }

    /// Sleeps at least `at_least`, until the middle of a control period when the phase is
    /// known.
    pub fn sleep(&self, at_least: Duration) {
        use nix::time::{clock_nanosleep, ClockId, ClockNanosleepFlags};
        let last = self.last_command_ns.load(Ordering::Relaxed);
        match self.next_quiet(last, crate::realtime::rt::realtime_ns(), at_least) {
            Some(t) => {
                let ts = nix::sys::time::TimeSpec::new(t / 1_000_000_000, t % 1_000_000_000);
                // An interrupted sleep only wakes early; the callers loop anyway.
                let _ = clock_nanosleep(
                    ClockId::CLOCK_REALTIME,
                    ClockNanosleepFlags::TIMER_ABSTIME,
                    &ts,
                );
            }
            None => std::thread::sleep(at_least),
        }
    }
}

/// How often the bus monitor drains its socket. It sleeps in between instead of waking for
/// every frame (each frame carries the kernel's receive time, so nothing is lost by waiting): a
/// thread woken twice per control period would compete with the nodes for the CPU.
const MONITOR_POLL: Duration = Duration::from_millis(5);
/// The monitor's receive queue (bytes asked of the kernel): over a thousand frames, about
/// 0.5 s of the full-rate 1 kHz loop. Frames the kernel still drops are counted and reported.
const MONITOR_QUEUE_BYTES: usize = 1 << 20;

/// The bus log is written in whole lines, this many bytes at a time at least ...
const LOG_WRITE_BYTES: usize = 8 * 1024;
/// ... or at least this often.
const LOG_WRITE_EVERY: Duration = Duration::from_secs(1);

/// Starts the monitor of `bus`: its thread writes the candump log to `log_path`, keeps `seen`
/// up to date, sleeps as `quiet` says and ends once `stop` is set, returning the round trips it
/// paired.
pub fn monitor(
    bus: &str,
    log_path: &Path,
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<BusLog>>,
    quiet: Arc<QuietPhase>,
) -> Result<std::thread::JoinHandle<Result<RoundTripMonitor>>> {
    let mut port = SocketCanBus::open(bus)?;
    port.enable_logging(MONITOR_QUEUE_BYTES)?;
    let file = std::fs::File::create(log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let bus = bus.to_string();
    let command_id = codec().id(MessageKind::CurrentCommand);
    Ok(std::thread::spawn(move || {
        // Whole lines only reach the file: lines are gathered here and written with one
        // `write_all` of complete lines once 8 KiB or a second's worth have gathered (a write
        // per batch would cost a system call every few milliseconds, which a slow file system
        // such as a VM's 9p share turns into CPU time the nodes miss), so a rig killed at any
        // instant leaves a log that ends at a line end (a kill during a write that spans pages
        // can still cut it, which the log's readers report: `candump::read_log_tolerant`).
        let mut file = file;
        let mut w: Vec<u8> = Vec::with_capacity(2 * LOG_WRITE_BYTES);
        let mut last_write = Instant::now();
        let mut rtt = RoundTripMonitor::default();
        loop {
            // Read after the flag: what was on the bus before the stop is drained once more.
            let stopping = stop.load(Ordering::Acquire);
            let mut s = seen.lock().expect("bus log");
            while let Some(st) = port.try_recv_stamped()? {
                if let Some(d) = st.dropped {
                    s.dropped = d;
                }
                let BusEvent::Frame(f) = st.event else {
                    continue;
                };
                write_frame(&mut w, (st.t_ns / 1000) as u64, &bus, &f)?;
                rtt.on_frame(&f, st.t_ns);
                if f.id == command_id {
                    quiet.command_at(st.t_ns);
                }
                let kind = codec().kind_of(f.id);
                let name = kind.map_or("unknown", |k| k.name());
                match s.frames.get_mut(name) {
                    Some(n) => *n += 1,
                    None => {
                        s.frames.insert(name.to_string(), 1);
                    }
                }
                s.bits += 47 + 8 * u64::from(f.len);
                let is_status = matches!(
                    kind,
                    Some(MessageKind::PlantStatus | MessageKind::ControllerStatus)
                );
                if is_status {
                    if let Ok(Message::Status { node, status }) = codec().decode(&f) {
                        match node {
                            ifoc_protocol::Node::Plant => s.plant_state = Some(status.state),
                            ifoc_protocol::Node::Controller => {
                                s.controller_state = Some(status.state)
                            }
                        }
                    }
                }
            }
            drop(s);
            if w.len() >= LOG_WRITE_BYTES
                || (stopping || last_write.elapsed() >= LOG_WRITE_EVERY) && !w.is_empty()
            {
                file.write_all(&w)?;
                w.clear();
                last_write = Instant::now();
            }
            if stopping {
                break;
            }
            quiet.sleep(MONITOR_POLL);
        }
        file.flush()?;
        Ok(rtt)
    }))
}

/// Bus load figures of a run: frames per simulated second and the share of a 500 kbit/s and a
/// 1 Mbit/s bus at full rate (time scale 1), without and with worst-case bit stuffing.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct BusLoad {
    /// Data frames the monitor saw.
    pub frames: u64,
    /// Per simulated second.
    pub frames_per_sim_s: f64,
    /// By message.
    pub by_message: std::collections::BTreeMap<String, u64>,
    /// Of a 500 kbit/s bus, frames without stuffing.
    pub load_500k_typical: f64,
    /// Of a 500 kbit/s bus, every frame at its worst-case stuffed length (135 bits).
    pub load_500k_worst: f64,
    /// Of a 1 Mbit/s bus, without stuffing.
    pub load_1m_typical: f64,
    /// Of a 1 Mbit/s bus, worst case.
    pub load_1m_worst: f64,
}

/// The [`BusLoad`] of what the monitor saw over `sim_s` simulated seconds.
pub fn bus_load(log: &BusLog, sim_s: f64) -> BusLoad {
    let frames: u64 = log.frames.values().sum();
    let per_s = frames as f64 / sim_s.max(1e-9);
    let typical_bits = log.bits as f64 / sim_s.max(1e-9);
    let worst_bits = per_s * 135.0;
    BusLoad {
        frames,
        frames_per_sim_s: per_s,
        by_message: log.frames.clone(),
        load_500k_typical: typical_bits / 500e3,
        load_500k_worst: worst_bits / 500e3,
        load_1m_typical: typical_bits / 1e6,
        load_1m_worst: worst_bits / 1e6,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ifoc_protocol::{CurrentCommand, SpeedFeedback};

    fn command(sender: &mut ifoc_protocol::E2eSender) -> ifoc_protocol::Frame {
        let mut f = codec()
            .encode(&Message::CurrentCommand(CurrentCommand {
                slip: 1.0,
                i_d: 4.0,
                i_q: 1.0,
            }))
            .frame;
        sender.stamp(&mut f).unwrap();
        f
    }

    fn feedback(echo: u8) -> ifoc_protocol::Frame {
        codec()
            .encode(&Message::SpeedFeedback(SpeedFeedback {
                speed: 100.0,
                plant_time: 0.0,
                cmd_echo: echo,
            }))
            .frame
    }

    #[test]
    fn housekeeping_wakes_in_the_middle_of_a_control_period() {
        let ms = 1_000_000i64;
        let q = QuietPhase::new(Duration::from_millis(10));
        let last = 1_000_000 * ms;
        let at = |now_after: i64, at_least_ms: u64| {
            q.next_quiet(last, last + now_after, Duration::from_millis(at_least_ms))
        };
        // The next mid-period instant that is far enough away.
        assert_eq!(at(ms / 10, 1), Some(last + 5 * ms));
        assert_eq!(at(2 * ms, 5), Some(last + 15 * ms));
        assert_eq!(at(0, 5), Some(last + 5 * ms));
        assert_eq!(at(0, 20), Some(last + 25 * ms));
        assert_eq!(at(33 * ms, 5), Some(last + 45 * ms));
        for now_after in (0..500).map(|i| i * 337_000) {
            for at_least in [1, 5, 20] {
                let t = at(now_after, at_least).unwrap();
                assert!(t >= last + now_after + at_least as i64 * ms);
                assert!(t < last + now_after + at_least as i64 * ms + 10 * ms);
                assert_eq!((t - last).rem_euclid(10 * ms), 5 * ms);
            }
        }
        // No command yet, or none for a second: plain sleeping.
        assert_eq!(q.next_quiet(0, last, Duration::from_millis(5)), None);
        assert_eq!(at(1_001 * ms, 5), None);
    }

    #[test]
    fn the_monitor_pairs_each_command_with_the_first_feedback_that_echoes_it() {
        let mut m = RoundTripMonitor::default();
        let mut tx = codec().sender(MessageKind::CurrentCommand);
        // 40 commands (the counter wraps twice), each answered 250 µs later, then a repeat of
        // the same echo 10 ms later that answers nothing new.
        for k in 0..40i64 {
            let c = command(&mut tx);
            let echo = codec().alive_counter(MessageKind::CurrentCommand, &c);
            let t = 1_000_000 + k * 20_000_000;
            m.on_frame(&c, t);
            m.on_frame(&feedback(echo), t + 250_000);
            m.on_frame(&feedback(echo), t + 10_250_000);
        }
        assert_eq!(m.hist.count(), 40);
        assert_eq!(m.hist.quantile_us(0.5), Some(251.0));
        assert_eq!(m.hist.max_ns(), 250_000);
    }

    #[test]
    fn a_feedback_before_any_command_measures_nothing() {
        let mut m = RoundTripMonitor::default();
        m.on_frame(&feedback(3), 5_000);
        assert_eq!(m.hist.count(), 0);
    }
}
