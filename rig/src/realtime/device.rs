//! The bus a real device is on: a raw CAN socket that reads every classic frame, standard and
//! extended ids alike (device files use both), and `rig bench check`, which listens to a
//! device and judges its traffic against its profile ([`crate::experiment::device::check`]).
//!
//! Listening transmits nothing: the socket here has no send method at all.

use crate::experiment::bus::TransportError;
use crate::experiment::device::check::{TrafficCheck, Verdict};
use crate::experiment::device::DeviceProfile;
use nix::errno::Errno;
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Id, Socket};
use std::time::{Duration, Instant};

pub use crate::experiment::device::command::DeviceFrame;

/// A socket that only listens.
pub struct ListenSocket {
    iface: String,
    socket: CanSocket,
}

impl ListenSocket {
    /// Opens `iface`, telling a kernel without CAN from a missing interface.
    pub fn open(iface: &str) -> Result<Self, TransportError> {
        if let Err(e) = CanSocket::open_iface(0) {
            if e.raw_os_error() == Some(Errno::EAFNOSUPPORT as i32) {
                return Err(TransportError::NoCanSupport(e));
            }
        }
        let socket = CanSocket::open(iface).map_err(|e| {
            if e.raw_os_error() == Some(Errno::ENODEV as i32)
                || e.kind() == std::io::ErrorKind::NotFound
            {
                TransportError::NoSuchInterface {
                    iface: iface.into(),
                }
            } else {
                TransportError::Io {
                    iface: iface.into(),
                    source: e,
                }
            }
        })?;
        Ok(ListenSocket {
            iface: iface.into(),
            socket,
        })
    }

    /// The socket, for waiting on it together with another.
    pub fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        std::os::fd::AsFd::as_fd(&self.socket)
    }

    /// The next data frame within `timeout` (none: the time passed); remote and error frames
    /// are skipped.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<DeviceFrame>, TransportError> {
        let io = |source| TransportError::Io {
            iface: self.iface.clone(),
            source,
        };
        self.socket
            .set_read_timeout(timeout.max(Duration::from_micros(1)))
            .map_err(io)?;
        match self.socket.read_frame() {
            Ok(CanFrame::Data(f)) => {
                let (id, extended) = match f.id() {
                    Id::Standard(s) => (u32::from(s.as_raw()), false),
                    Id::Extended(e) => (e.as_raw(), true),
                };
                // A classic frame holds at most 8 bytes.
                Ok(DeviceFrame::from_payload(id, extended, f.data()))
            }
            Ok(_) => Ok(None),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(io(e)),
        }
    }
}

/// Records every classic frame on `iface` into `path` as a candump log (`(s.µs) iface
/// ID#DATA`, wall-clock time stamps as `bus.log` has) until `stop`; returns the frames logged.
/// The socket is open when this returns: nothing sent after it is missed.
pub fn log_bus(
    iface: &str,
    path: &std::path::Path,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<u64>>> {
    use anyhow::Context;
    use std::io::Write;
    let mut socket = ListenSocket::open(iface)?;
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let iface = iface.to_string();
    let path = path.to_path_buf();
    Ok(std::thread::Builder::new()
        .name("device-bus-log".into())
        .spawn(move || -> anyhow::Result<u64> {
            let mut out = std::io::BufWriter::new(file);
            let mut n = 0u64;
            let write_err = |e| anyhow::anyhow!("cannot write {}: {e}", path.display());
            loop {
                let stopping = stop.load(std::sync::atomic::Ordering::Acquire);
                match socket.recv(if stopping {
                    Duration::ZERO
                } else {
                    Duration::from_millis(20)
                })? {
                    Some(f) => {
                        let ts = std::time::SystemTime::now()
                            .duration_since(std::time::UNIX_EPOCH)
                            .unwrap_or_default();
                        writeln!(
                            out,
                            "({}.{:06}) {}",
                            ts.as_secs(),
                            ts.subsec_micros(),
                            candump_line(&iface, &f)
                        )
                        .map_err(write_err)?;
                        n += 1;
                    }
                    None if stopping => break,
                    None => {}
                }
            }
            out.flush().map_err(write_err)?;
            Ok(n)
        })?)
}

/// What `rig bench check` found.
#[derive(Debug, Clone, serde::Serialize, schemars::JsonSchema)]
pub struct CheckReport {
    /// The profile's name.
    pub profile: String,
    /// The interface listened on.
    pub bus: String,
    /// Seconds listened.
    pub listened_s: f64,
    /// Frames of ids the profile does not name.
    pub other_frames: u64,
    /// Frames the rig transmitted: always 0 (listening has no way to send).
    pub transmitted: u64,
    /// Whether every verdict passed.
    pub passed: bool,
    /// Each check.
    pub verdicts: Vec<Verdict>,
}

/// Listens on `bus` for `duration` and judges the traffic against `profile`.
pub fn check_live(
    profile: &DeviceProfile,
    bus: &str,
    duration: Duration,
) -> Result<CheckReport, TransportError> {
    let mut socket = ListenSocket::open(bus)?;
    let mut check = TrafficCheck::new(profile);
    let start = Instant::now();
    check.started(0.0);
    loop {
        let elapsed = start.elapsed();
        if elapsed >= duration {
            break;
        }
        if let Some(f) = socket.recv((duration - elapsed).min(Duration::from_millis(50)))? {
            check.frame(start.elapsed().as_secs_f64(), f.id, f.extended, f.payload());
        }
    }
    let listened_s = start.elapsed().as_secs_f64();
    check.ended(listened_s);
    let verdicts = check.verdicts();
    Ok(CheckReport {
        profile: profile.name.clone(),
        bus: bus.into(),
        listened_s,
        other_frames: check.other_frames,
        transmitted: 0,
        passed: verdicts.iter().all(|v| v.passed),
        verdicts,
    })
}

impl CheckReport {
    /// The verdicts as a table a person reads.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} on {}, {:.3} s listened, nothing transmitted\n",
            self.profile, self.bus, self.listened_s
        );
        for v in &self.verdicts {
            s.push_str(&format!(
                "  {:<4} {:<12} {:<9} {}\n",
                if v.passed { "ok" } else { "FAIL" },
                v.message,
                v.check,
                v.detail
            ));
        }
        if self.other_frames > 0 {
            s.push_str(&format!(
                "  {} frames of ids the profile does not name\n",
                self.other_frames
            ));
        }
        s.push_str(if self.passed {
            "PASS: the device's traffic keeps its profile\n"
        } else {
            "FAIL: the device's traffic does not keep its profile\n"
        });
        s
    }
}

/// A socket that may transmit: made only when the rig is armed.
pub struct ArmedSocket {
    listen: ListenSocket,
}

impl ArmedSocket {
    /// Opens `iface` for sending and receiving.
    pub fn open(iface: &str) -> Result<Self, TransportError> {
        Ok(ArmedSocket {
            listen: ListenSocket::open(iface)?,
        })
    }

    /// Sends one frame.
    pub fn send(&self, f: &DeviceFrame) -> Result<(), TransportError> {
        use socketcan::{ExtendedId, StandardId};
        let id: Id = if f.extended {
            ExtendedId::new(f.id).expect("29-bit id").into()
        } else {
            StandardId::new(f.id as u16).expect("11-bit id").into()
        };
        let frame = CanFrame::new(id, f.payload()).expect("at most 8 bytes");
        self.listen
            .socket
            .write_frame(&frame)
            .map_err(|source| TransportError::Io {
                iface: self.listen.iface.clone(),
                source,
            })
    }
}

/// What `rig bench hold` asks of the device.
#[derive(Debug, Clone)]
pub struct HoldOptions {
    /// The device's interface.
    pub bus: String,
    /// Slip frequency (rad/s).
    pub slip: f64,
    /// Flux current (A).
    pub i_d: f64,
    /// Torque current (A).
    pub i_q: f64,
    /// How long to hold it (s), after the enable sequence.
    pub seconds: f64,
    /// Transmit (otherwise every frame is shown, none sent).
    pub arm: bool,
}

/// Why a hold ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TripCause {
    /// It ran its time.
    End,
    /// Ctrl-C or SIGTERM.
    Interrupted,
    /// No valid frame from the device within its message's timeout.
    Timeout,
    /// A command or the speed beyond the profile's limits.
    Limit,
    /// The device reported a tripped state.
    DeviceTripped,
}

/// What `rig bench hold` did.
#[derive(Debug, Clone, serde::Serialize, schemars::JsonSchema)]
pub struct HoldReport {
    /// The profile's name.
    pub profile: String,
    /// The interface.
    pub bus: String,
    /// Whether frames were transmitted.
    pub armed: bool,
    /// Frames transmitted (0 unless armed).
    pub transmitted: u64,
    /// Frames built: transmitted when armed, shown otherwise.
    pub built: u64,
    /// The first frames built, as candump would log them.
    pub first_frames: Vec<String>,
    /// Valid frames from the device.
    pub feedback_valid: u64,
    /// Device frames with a wrong checksum, a repeated counter or the wrong length.
    pub feedback_invalid: u64,
    /// Device frames lost by its counter.
    pub feedback_lost: u64,
    /// The last speed the device reported (rad/s).
    pub last_speed: Option<f64>,
    /// The device's last state (its raw value).
    pub last_state: Option<i64>,
    /// Why it ended.
    pub cause: TripCause,
    /// What the cause was, in words.
    pub detail: String,
    /// Seconds from the run's start to the trip.
    pub trip_at_s: f64,
    /// Microseconds from detecting the trip to the zero-current frame leaving.
    pub trip_to_zero_current_us: f64,
    /// The watchdog process that outlives this one (armed only).
    pub watchdog: Option<WatchdogInfo>,
}

/// The watchdog of an armed hold.
#[derive(Debug, Clone, serde::Serialize, schemars::JsonSchema)]
pub struct WatchdogInfo {
    /// Its process id.
    pub pid: u32,
    /// Milliseconds of silence, the device enabled, after which it trips the device.
    pub silence_ms: f64,
}

/// How long the watchdog lets the rig's commands pause, the device enabled, before it trips
/// the device: the shortest receive timeout of the device's messages (the rig's own trip
/// comes first), and never under three command periods.
pub fn watchdog_silence(profile: &DeviceProfile) -> f64 {
    let period = profile
        .message_of(profile.i_q.at.message)
        .map(|m| m.period)
        .unwrap_or(0.0);
    let timeout = shortest_feedback_timeout(profile);
    let t = if timeout.is_finite() { timeout } else { 0.0 };
    t.max(3.0 * period)
}

/// The shortest receive timeout of the device's messages (s); infinite when none has one.
pub fn shortest_feedback_timeout(profile: &DeviceProfile) -> f64 {
    profile.shortest_timeout()
}

/// A frame as candump logs it (`iface ID#DATA`).
pub fn candump_line(iface: &str, f: &DeviceFrame) -> String {
    let id = if f.extended {
        format!("{:08X}", f.id)
    } else {
        format!("{:03X}", f.id)
    };
    let data: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    format!("{iface} {id}#{data}")
}

/// Holds a constant current command on a device whose profile makes it the plant: the enable
/// sequence, then the command at the profile's period, then the zero-current command and the
/// disable, the last two also on every trip (Ctrl-C via `stop`, a feedback timeout, a limit,
/// the device tripping). Listen-only unless `opts.arm`: then every frame is built and shown,
/// none sent. The command is checked against the limits before anything is sent.
pub fn hold(
    profile: &DeviceProfile,
    opts: &HoldOptions,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<HoldReport> {
    use crate::experiment::device::command::{CommandEncoder, FeedbackDecoder, FromDevice};
    use std::sync::atomic::Ordering;
    let mut enc = CommandEncoder::new(profile).map_err(anyhow::Error::msg)?;
    // The command itself within the limits, before anything goes out.
    enc.clone()
        .command(0.0, opts.slip, opts.i_d, opts.i_q)
        .map_err(|e| anyhow::anyhow!("the command asked for: {e}"))?;
    let mut dec = FeedbackDecoder::new(profile);
    let mut socket = ListenSocket::open(&opts.bus)?;
    let cmd_msg = profile
        .message_of(profile.i_q.at.message)
        .expect("the command message");
    let period = Duration::from_secs_f64(cmd_msg.period);
    let timeout = shortest_feedback_timeout(profile);
    // Armed, the device gets a watchdog first: a process of its own that trips it if this one
    // dies. It is listening before the first frame goes out.
    let (armed, watchdog) = if opts.arm {
        let silence = watchdog_silence(profile);
        let w = spawn_watchdog(profile, &opts.bus, silence)?;
        (Some(ArmedSocket::open(&opts.bus)?), Some((w.id(), silence)))
    } else {
        (None, None)
    };
    let mut report = HoldReport {
        profile: profile.name.clone(),
        bus: opts.bus.clone(),
        armed: opts.arm,
        transmitted: 0,
        built: 0,
        first_frames: Vec::new(),
        feedback_valid: 0,
        feedback_invalid: 0,
        feedback_lost: 0,
        last_speed: None,
        last_state: None,
        cause: TripCause::End,
        detail: String::new(),
        trip_at_s: 0.0,
        trip_to_zero_current_us: 0.0,
        watchdog: watchdog.map(|(pid, silence)| WatchdogInfo {
            pid,
            silence_ms: silence * 1e3,
        }),
    };
    let start = Instant::now();
    let send = |f: &DeviceFrame, report: &mut HoldReport| -> anyhow::Result<()> {
        report.built += 1;
        if report.first_frames.len() < 8 {
            report.first_frames.push(candump_line(&opts.bus, f));
        }
        if let Some(s) = &armed {
            s.send(f)?;
            report.transmitted += 1;
        }
        Ok(())
    };
    let mut last_valid = start;
    let mut trip: Option<(TripCause, String, Instant)> = None;
    // Reads the device until `until`, noting a trip.
    let mut read_until = |until: Instant,
                          report: &mut HoldReport,
                          dec: &mut FeedbackDecoder,
                          last_valid: &mut Instant|
     -> anyhow::Result<Option<(TripCause, String)>> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(Some((TripCause::Interrupted, "interrupted".into())));
            }
            let now = Instant::now();
            if now.duration_since(*last_valid).as_secs_f64() > timeout {
                return Ok(Some((
                    TripCause::Timeout,
                    format!(
                        "no valid frame from the device for {:.1} ms (timeout {:.1} ms)",
                        now.duration_since(*last_valid).as_secs_f64() * 1e3,
                        timeout * 1e3
                    ),
                )));
            }
            if now >= until {
                return Ok(None);
            }
            let wait = (until - now).min(Duration::from_millis(5));
            let Some(f) = socket.recv(wait)? else {
                continue;
            };
            match dec.read(f.id, f.extended, f.payload()) {
                FromDevice::Valid { speed, state, .. } => {
                    report.feedback_valid += 1;
                    *last_valid = Instant::now();
                    if speed.is_some() {
                        report.last_speed = speed;
                    }
                    if let Some(s) = state {
                        report.last_state = Some(s);
                        if dec.is_tripped(s) {
                            return Ok(Some((
                                TripCause::DeviceTripped,
                                format!(
                                    "the device reports state {s}, one its profile calls tripped"
                                ),
                            )));
                        }
                    }
                }
                FromDevice::Other => {}
                FromDevice::Beyond(b) => {
                    return Ok(Some((TripCause::Limit, format!("the device reports {b}"))))
                }
                FromDevice::WrongLength | FromDevice::BadChecksum | FromDevice::Repeated => {
                    report.feedback_invalid += 1
                }
            }
        }
    };
    // The enable sequence: each step held its time.
    'run: {
        for (f, hold) in enc.enable_sequence() {
            send(&f, &mut report)?;
            let until = Instant::now() + Duration::from_secs_f64(hold);
            // Keep the device fed at its period while a step is held.
            let mut next = Instant::now() + period;
            while Instant::now() < until {
                if let Some((c, d)) =
                    read_until(next.min(until), &mut report, &mut dec, &mut last_valid)?
                {
                    trip = Some((c, d, Instant::now()));
                    break 'run;
                }
                if Instant::now() >= next && Instant::now() < until {
                    send(&f, &mut report)?;
                    next += period;
                }
            }
        }
        let end = Instant::now() + Duration::from_secs_f64(opts.seconds);
        let mut next = Instant::now();
        loop {
            if let Some((c, d)) = read_until(next, &mut report, &mut dec, &mut last_valid)? {
                trip = Some((c, d, Instant::now()));
                break 'run;
            }
            if Instant::now() >= end {
                break 'run;
            }
            let t = start.elapsed().as_secs_f64();
            match enc.command(t, opts.slip, opts.i_d, opts.i_q) {
                Ok(f) => send(&f, &mut report)?,
                Err(b) => {
                    trip = Some((TripCause::Limit, b.to_string(), Instant::now()));
                    break 'run;
                }
            }
            next += period;
        }
    }
    let (cause, detail, at) =
        trip.unwrap_or((TripCause::End, "held its time".into(), Instant::now()));
    let [zero, off] = enc.trip();
    send(&zero, &mut report)?;
    report.trip_to_zero_current_us = at.elapsed().as_secs_f64() * 1e6;
    send(&off, &mut report)?;
    match cause {
        TripCause::End => {
            tracing::info!(profile = %profile.name, "held its time; zero current and disable sent")
        }
        c => {
            tracing::warn!(profile = %profile.name, cause = ?c, %detail, "trip: zero current and disable sent")
        }
    }
    report.cause = cause;
    report.detail = detail;
    report.trip_at_s = at.duration_since(start).as_secs_f64();
    report.feedback_lost = dec.lost;
    Ok(report)
}

/// What `rig bench watchdog` watches.
#[derive(Debug, Clone)]
pub struct WatchdogOptions {
    /// The device's interface.
    pub bus: String,
    /// The process whose commands it watches (its parent): when the watchdog's parent is no
    /// longer this process, the rig is gone.
    pub parent_pid: u32,
    /// Seconds without a valid command, the device enabled, before it trips.
    pub silence: f64,
}

/// What the watchdog did.
#[derive(Debug, Clone, serde::Serialize, schemars::JsonSchema)]
pub struct WatchdogReport {
    /// The profile's name.
    pub profile: String,
    /// The interface.
    pub bus: String,
    /// Why it ended.
    pub verdict: crate::experiment::device::watchdog::Verdict,
    /// Valid commands of the rig it heard.
    pub commands_seen: u64,
    /// Frames of the command message that were not valid.
    pub commands_invalid: u64,
    /// Milliseconds from the last valid command to the verdict.
    pub since_last_command_ms: Option<f64>,
    /// Frames it sent: 2 on a trip (zero current, disable), else 0.
    pub sent: u64,
    /// Microseconds from the verdict to its zero-current frame leaving (on a trip).
    pub verdict_to_zero_current_us: Option<f64>,
}

/// The watchdog of a device the rig commands: opens the device's bus, calls `ready`, then
/// listens to the rig's commands until the rig (its parent, `opts.parent_pid`) is gone or its
/// commands stop for `opts.silence` with the device enabled; then, unless the rig's last command
/// had the device disabled, sends the zero-current command and the disable, continuing the
/// rig's alive counter.
pub fn watchdog(
    profile: &DeviceProfile,
    opts: &WatchdogOptions,
    ready: impl FnOnce(),
) -> anyhow::Result<WatchdogReport> {
    use crate::experiment::device::watchdog::{Verdict, WatchdogState};
    let mut state = WatchdogState::new(profile, opts.silence).map_err(anyhow::Error::msg)?;
    let mut socket = ListenSocket::open(&opts.bus)?;
    let armed = ArmedSocket::open(&opts.bus)?;
    ready();
    let start = Instant::now();
    let rig_alive = || nix::unistd::getppid().as_raw() as u32 == opts.parent_pid;
    // Short waits: the rig's death is seen within one of them.
    let wait = Duration::from_secs_f64((opts.silence / 4.0).min(5e-4));
    let verdict = loop {
        let alive = rig_alive();
        if !alive {
            // What the rig sent before it went is read first: its last word counts.
            while let Some(f) = socket.recv(Duration::ZERO)? {
                state.heard(start.elapsed().as_secs_f64(), &f);
            }
        }
        if let Some(v) = state.verdict(start.elapsed().as_secs_f64(), alive) {
            break v;
        }
        if let Some(f) = socket.recv(wait)? {
            state.heard(start.elapsed().as_secs_f64(), &f);
        }
    };
    let at = Instant::now();
    let mut report = WatchdogReport {
        profile: profile.name.clone(),
        bus: opts.bus.clone(),
        verdict,
        commands_seen: state.seen,
        commands_invalid: state.invalid,
        since_last_command_ms: state
            .since_last(at.duration_since(start).as_secs_f64())
            .map(|s| s * 1e3),
        sent: 0,
        verdict_to_zero_current_us: None,
    };
    if verdict != Verdict::StandDown {
        tracing::warn!(profile = %profile.name, bus = %opts.bus, ?verdict, "watchdog trips the device");
        let [zero, off] = state.trip_frames();
        armed.send(&zero)?;
        report.verdict_to_zero_current_us = Some(at.elapsed().as_secs_f64() * 1e6);
        armed.send(&off)?;
        report.sent = 2;
    }
    Ok(report)
}

/// A watchdog process (`rig bench watchdog`) for `profile` on `bus`, the calling process its
/// rig: started in a process group of its own (a Ctrl-C at the terminal is the rig's to
/// handle), returned once it listens. It outlives this process: when this process ends with the
/// device enabled, it trips the device.
pub fn spawn_watchdog(
    profile: &DeviceProfile,
    bus: &str,
    silence: f64,
) -> anyhow::Result<std::process::Child> {
    use anyhow::Context;
    use std::io::Read;
    let exe = std::env::current_exe().context("cannot find the rig executable")?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["bench", "watchdog"])
        .arg(&profile.file)
        .args(["--bus", bus])
        .args(["--parent-pid", &std::process::id().to_string()])
        .args(["--silence", &silence.to_string()])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit());
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    let mut child = cmd.spawn().context("cannot start rig bench watchdog")?;
    let mut line = Vec::new();
    if let Some(out) = child.stdout.as_mut() {
        let mut b = [0u8; 1];
        while out.read(&mut b).unwrap_or(0) == 1 && b[0] != b'\n' {
            line.push(b[0]);
        }
    }
    if line != b"ready" {
        let st = child.wait()?;
        anyhow::bail!("the device's watchdog did not start ({st}); nothing was sent");
    }
    // Its standard output is not read again: it writes nothing more there.
    drop(child.stdout.take());
    Ok(child)
}
