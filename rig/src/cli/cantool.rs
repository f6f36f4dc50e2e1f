//! `rig can …`: the message set on a live bus or in a log (candump, ASC, BLF), for people and for
//! third-party witnesses (candump, cansend, cantools).

use crate::experiment::bus::{BusEvent, Transport};
use crate::realtime::candump::{read_log_tolerant, LoggedFrame};
use crate::realtime::socketcan::SocketCanBus;
use anyhow::{anyhow, bail, Context, Result};
use ifoc_protocol::bundled_codec as codec;
use ifoc_protocol::{
    CurrentCommand, E2eReceiver, E2eStatus, Message, MessageKind, RigCommand, RigControl,
    SpeedFeedback,
};
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

/// Signal values of a decoded message, by DBC signal name, in SI units.
pub fn message_values(m: &Message) -> Map<String, Value> {
    let mut v = Map::new();
    match m {
        Message::CurrentCommand(c) => {
            v.insert("Slip".into(), json!(c.slip));
            v.insert("Id".into(), json!(c.i_d));
            v.insert("Iq".into(), json!(c.i_q));
        }
        Message::SpeedFeedback(f) => {
            v.insert("Speed".into(), json!(f.speed));
            v.insert("PlantTime".into(), json!(f.plant_time));
            v.insert("CmdEcho".into(), json!(f.cmd_echo));
        }
        Message::Status { status, .. } => {
            v.insert("State".into(), json!(format!("{:?}", status.state)));
            v.insert("FaultCode".into(), json!(format!("{:?}", status.fault)));
            v.insert("CrcErrors".into(), json!(status.crc_errors));
            v.insert("LostFrames".into(), json!(status.lost_frames));
            v.insert("Timeouts".into(), json!(status.timeouts));
            v.insert("Overruns".into(), json!(status.overruns));
        }
        Message::RigControl(r) => {
            v.insert("Command".into(), json!(format!("{:?}", r.command)));
            v.insert("RunId".into(), json!(r.run_id));
            v.insert("TimeScale".into(), json!(r.time_scale));
        }
    }
    v
}

/// The bundled DBC through the generic codec: the value names of its enumerated signals.
fn bundled_dbc() -> &'static ifoc_protocol::dbc::DbcDatabase {
    static DB: std::sync::OnceLock<ifoc_protocol::dbc::DbcDatabase> = std::sync::OnceLock::new();
    DB.get_or_init(|| {
        ifoc_protocol::dbc::DbcDatabase::from_dbc(ifoc_protocol::BUNDLED_DBC)
            .expect("the bundled DBC reads")
    })
}

/// Classifies and decodes frames of every message with one E2E receiver per message.
pub struct Inspector {
    receivers: HashMap<u32, E2eReceiver>,
    /// Frames with an id of no message.
    pub unknown: u64,
}

impl Default for Inspector {
    fn default() -> Self {
        Self::new()
    }
}

impl Inspector {
    /// One receiver per message, with a timeout of ten periods (or 1 s), for the tools'
    /// unbound run identity 0.
    pub fn new() -> Self {
        Self::for_run(0)
    }

    /// The same for the frames of run `run` (the identity `rig run` reports as
    /// `extra.run_id`): its frames are `Ok`, another run's `WrongRun`.
    pub fn for_run(run: u32) -> Self {
        Self::for_run_at(run, 1.0)
    }

    /// The same for a run at `time_scale` simulated seconds per wall second (a log's times
    /// are wall times): each message's timeout, ten of its periods, is `1 / time_scale` as long
    /// in the log.
    pub fn for_run_at(run: u32, time_scale: f64) -> Self {
        let c = codec();
        let receivers = MessageKind::ALL
            .iter()
            .map(|&k| {
                let timeout = c.layout(k).period_s().map_or(1.0, |p| 10.0 * p) / time_scale;
                (c.id(k), c.receiver(k, timeout).for_run(run))
            })
            .collect();
        Self {
            receivers,
            unknown: 0,
        }
    }

    /// One JSON object describing `ev` received at `t` (s).
    pub fn inspect(&mut self, ev: &BusEvent, t: f64) -> Value {
        match ev {
            BusEvent::ErrorFrame(bits) => {
                for r in self.receivers.values_mut() {
                    r.report_error_frame();
                }
                json!({ "t": t, "error_frame": bits })
            }
            BusEvent::Frame(f) => {
                let Some(rx) = self.receivers.get_mut(&f.id) else {
                    self.unknown += 1;
                    return json!({ "t": t, "id": f.id, "e2e": "UnknownId", "data": hex(f.payload()) });
                };
                let kind = rx.kind();
                let status = rx.check(f, t);
                let mut o = json!({
                    "t": t,
                    "id": f.id,
                    "message": kind.name(),
                    "e2e": e2e_name(status),
                    "counter": codec().alive_counter(kind, f),
                    "data": hex(f.payload()),
                });
                if let Ok(m) = codec().decode(f) {
                    let mut values = message_values(&m);
                    // Enumerated signals by the DBC's value names (`ready`, not `Ready`).
                    if let Some(dm) = bundled_dbc().by_id(f.id, false) {
                        let mut data = [0u8; 8];
                        data[..f.payload().len()].copy_from_slice(f.payload());
                        for sig in dm.signals.iter().filter(|s| !s.labels.is_empty()) {
                            if let (Some(l), true) =
                                (sig.label(&data), values.contains_key(&sig.name))
                            {
                                values.insert(sig.name.clone(), json!(l));
                            }
                        }
                    }
                    o["values"] = Value::Object(values);
                }
                o
            }
        }
    }

    /// Counts of every receiver, by message name.
    pub fn stats(&self) -> Value {
        let c = codec();
        let mut m = Map::new();
        for k in MessageKind::ALL {
            let s = self.receivers[&c.id(k)].stats();
            m.insert(
                k.name().into(),
                json!({
                    "ok": s.ok, "wrong_crc": s.wrong_crc, "repeated_counter": s.repeated_counter,
                    "lost": s.lost, "missed": s.missed, "wrong_length": s.wrong_length,
                    "error_frames": s.error_frames, "timeouts": s.timeouts,
                    "wrong_run": s.wrong_run,
                }),
            );
        }
        m.insert("unknown_id".into(), json!(self.unknown));
        Value::Object(m)
    }
}

fn e2e_name(s: E2eStatus) -> String {
    match s {
        E2eStatus::Lost { missed } => format!("Lost({missed})"),
        other => format!("{other:?}"),
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02X}")).collect()
}

fn print_line(o: &Value, json: bool) -> std::io::Result<()> {
    crate::outln!("{}", format_line(o, json))
}

/// One frame's line: its JSON object, or a fixed-width text line.
fn format_line(o: &Value, json: bool) -> String {
    if json {
        return o.to_string();
    }
    let t = o["t"].as_f64().unwrap_or(0.0);
    if let Some(bits) = o.get("error_frame") {
        return format!("{t:>14.6}  ERROR FRAME  class bits {bits}");
    }
    let values = o
        .get("values")
        .and_then(Value::as_object)
        .map(|m| {
            m.iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .unwrap_or_default();
    format!(
        "{t:>14.6}  {:03X}  {:<17} {:<16} ctr={:<2} {}",
        o["id"].as_u64().unwrap_or(0),
        o["message"].as_str().unwrap_or("?"),
        o["e2e"].as_str().unwrap_or("?"),
        o["counter"].as_u64().map_or("-".into(), |c| c.to_string()),
        values
    )
}

/// Listens on `bus`, printing every frame until `count` frames or `timeout` s of silence; with
/// `log`, also records the raw data frames as a candump log (wall-clock time stamps) that
/// `canplayer` can replay.
pub fn listen(
    bus: &str,
    count: Option<u64>,
    timeout: f64,
    json: bool,
    log: Option<&Path>,
    run: u32,
) -> Result<()> {
    use std::io::Write;
    let timeout =
        crate::experiment::domain::duration_s("--timeout", timeout).map_err(anyhow::Error::msg)?;
    let mut port = SocketCanBus::open(bus)?;
    let mut log = match log {
        Some(p) => Some((
            std::io::BufWriter::new(
                std::fs::File::create(p)
                    .with_context(|| format!("cannot create {}", p.display()))?,
            ),
            p,
        )),
        None => None,
    };
    let mut insp = Inspector::for_run(run);
    let start = Instant::now();
    let mut n = 0;
    while count.is_none_or(|c| n < c) {
        match port.recv(timeout)? {
            Some(ev) => {
                if let (Some((w, p)), BusEvent::Frame(f)) = (log.as_mut(), &ev) {
                    let t_us = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_micros() as u64);
                    crate::realtime::candump::write_frame(w, t_us, bus, f)
                        .and_then(|_| w.flush())
                        .with_context(|| format!("cannot write {}", p.display()))?;
                }
                print_line(&insp.inspect(&ev, start.elapsed().as_secs_f64()), json)?;
                n += 1;
            }
            None => break,
        }
    }
    if !json {
        eprintln!("{n} frames; {}", insp.stats());
    }
    Ok(())
}

fn parse_values(values: &[String]) -> Result<HashMap<String, String>> {
    values
        .iter()
        .map(|kv| {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| anyhow!("`{kv}`: expected SIGNAL=VALUE"))?;
            Ok((k.to_string(), v.to_string()))
        })
        .collect()
}

/// Builds a message from DBC signal names and values.
pub fn build_message(name: &str, values: &[String]) -> Result<Message> {
    let mut v = parse_values(values)?;
    let mut num = |k: &str, default: Option<f64>| -> Result<f64> {
        match v.remove(k) {
            Some(s) => s
                .parse()
                .map_err(|_| anyhow!("{name}.{k}: `{s}` is not a number")),
            None => default.ok_or_else(|| anyhow!("{name}.{k} is required")),
        }
    };
    let m = match name {
        "CurrentCommand" => Message::CurrentCommand(CurrentCommand {
            slip: num("Slip", None)?,
            i_d: num("Id", None)?,
            i_q: num("Iq", None)?,
        }),
        "SpeedFeedback" => Message::SpeedFeedback(SpeedFeedback {
            speed: num("Speed", None)?,
            plant_time: num("PlantTime", Some(0.0))?,
            cmd_echo: {
                let e = num("CmdEcho", Some(0.0))?;
                if !(0.0..=15.0).contains(&e) || e.fract() != 0.0 {
                    bail!("{name}.CmdEcho: `{e}` is not an integer in 0..=15");
                }
                e as u8
            },
        }),
        "RigControl" => {
            let run_id = num("RunId", Some(0.0))?;
            let time_scale = num("TimeScale", Some(1.0))?;
            let command = match v.remove("Command").as_deref() {
                None | Some("none") => RigCommand::None,
                Some("prepare") => RigCommand::Prepare,
                Some("start") => RigCommand::Start,
                Some("stop") => RigCommand::Stop,
                Some(o) => {
                    bail!("RigControl.Command: `{o}` is not one of none, prepare, start, stop")
                }
            };
            Message::RigControl(RigControl {
                command,
                run_id: run_id as u16,
                time_scale,
            })
        }
        other => {
            bail!("unknown message `{other}`; expected CurrentCommand, SpeedFeedback or RigControl")
        }
    };
    if let Some(k) = v.keys().next() {
        bail!("{name} has no signal `{k}`");
    }
    Ok(m)
}

/// Sends `count` frames of one message on `bus`, `period` seconds apart.
pub fn send(
    bus: &str,
    name: &str,
    values: &[String],
    count: u64,
    period: f64,
    run: u32,
) -> Result<()> {
    let period =
        crate::experiment::domain::duration_s("--period", period).map_err(anyhow::Error::msg)?;
    let m = build_message(name, values)?;
    let c = codec();
    let encoded = c.encode(&m);
    if encoded.saturated.any() {
        eprintln!(
            "warning: a value was clipped to its signal's range ({:?})",
            encoded.saturated
        );
    }
    let mut sender = c.sender(m.kind()).for_run(run);
    let mut port = SocketCanBus::open(bus)?;
    for i in 0..count {
        let mut f = encoded.frame;
        sender
            .stamp(&mut f)
            .map_err(|e| anyhow!("cannot protect the frame: {e:?}"))?;
        port.send(&f)?;
        if i + 1 < count {
            std::thread::sleep(period);
        }
    }
    Ok(())
}

/// Decodes a log (candump, ASC or BLF, by its extension or else its content), printing every
/// frame; returns how many frames were not `Ok`. A last line cut off before its line end (the
/// log of a writer that was killed) is not decoded: it is reported on stderr (and as a
/// `{"cut_line": …}` object with `json`) and counts as not `Ok`. A malformed log is an error
/// naming the file and the line (or byte offset), after the frames before it are printed.
pub fn decode_log(path: &Path, json: bool, run: u32, time_scale: f64) -> Result<u64> {
    use crate::realtime::canlog::Format;
    let head = {
        use std::io::Read;
        let mut h = Vec::new();
        std::fs::File::open(path)
            .with_context(|| format!("cannot open {}", path.display()))?
            .take(4096)
            .read_to_end(&mut h)
            .with_context(|| format!("cannot read {}", path.display()))?;
        h
    };
    let format = Format::of_file(path, &head).unwrap_or(Format::Candump);
    let (frames, other, cut, skipped, failed) = if format == Format::Candump {
        let f =
            std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        match read_log_tolerant(std::io::BufReader::new(f)) {
            Ok(log) => (log.frames, log.other, log.cut, None, None),
            Err(e) => {
                // The frames before the bad line, decoded before the error is reported.
                let (_, partial) = super::canconvert::read_log(path, Some(Format::Candump))?;
                let (frames, other) = super::canconvert::rig_frames(&partial);
                let e = anyhow!(e).context(path.display().to_string());
                (frames, other, None, None, Some(e))
            }
        }
    } else {
        let (_, log) = super::canconvert::read_log(path, Some(format))?;
        let (frames, other) = super::canconvert::rig_frames(&log);
        let failed = log.error.as_ref().map(|e| {
            anyhow!(
                "{}: {e} (read as {}; the {} frames before it are decoded above)",
                path.display(),
                format.name(),
                frames.len()
            )
        });
        (frames, other, None, Some(log), failed)
    };
    let mut written = Ok(());
    let mut insp = Inspector::for_run_at(run, time_scale);
    let (mut bad, stats) = decode_with(&mut insp, &frames, json, |line| {
        if written.is_ok() {
            written = crate::outln!("{line}");
        }
    });
    written?;
    if let Some(log) = &skipped {
        super::canconvert::report_skipped(path, log);
    }
    // Frames of other nodes on a shared bus: not the rig's, skipped and counted, not errors.
    let o = other;
    if o.total() > 0 {
        eprintln!(
            "{}: {} frames of other nodes skipped ({} with 29-bit ids, {} remote, {} CAN FD)",
            path.display(),
            o.total(),
            o.extended,
            o.remote,
            o.fd
        );
        if json {
            crate::outln!("{}", serde_json::json!({ "other_frames": o }))?;
        }
    }
    if let Some(e) = failed {
        return Err(e);
    }
    if let Some(c) = &cut {
        bad += 1;
        eprintln!(
            "{}:{}: the last line is cut off before its line end ({:?}); not decoded",
            path.display(),
            c.line,
            c.text
        );
        if json {
            crate::outln!(
                "{}",
                serde_json::json!({"cut_line": c.line, "text": c.text})
            )?;
        }
    }
    if let Some(log) = &skipped {
        // A BLF object cut off at the end: frames lost, as a cut line is.
        bad += log.frames_skipped();
    }
    if !json {
        eprintln!("{} frames, {bad} not ok; {stats}", frames.len());
    }
    Ok(bad)
}

/// Classifies and decodes the frames of a log as `rig can decode` prints them, handing each
/// frame's line to `line`; returns how many frames were not `Ok` and the final counts.
pub fn decode_frames(frames: &[LoggedFrame], json: bool, line: impl FnMut(String)) -> (u64, Value) {
    decode_frames_of_run(frames, json, 0, line)
}

/// As [`decode_frames`], for the frames of run `run`.
pub fn decode_frames_of_run(
    frames: &[LoggedFrame],
    json: bool,
    run: u32,
    line: impl FnMut(String),
) -> (u64, Value) {
    decode_with(&mut Inspector::for_run(run), frames, json, line)
}

fn decode_with(
    insp: &mut Inspector,
    frames: &[LoggedFrame],
    json: bool,
    mut line: impl FnMut(String),
) -> (u64, Value) {
    let t0 = frames.first().map_or(0, |f| f.t_us);
    let mut bad = 0;
    for lf in frames {
        let o = insp.inspect(&lf.event, (lf.t_us - t0.min(lf.t_us)) as f64 * 1e-6);
        if o["e2e"] != "Ok" {
            bad += 1;
        }
        line(format_line(&o, json));
    }
    (bad, insp.stats())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_built_from_dbc_signal_names() {
        let m = build_message(
            "CurrentCommand",
            &["Slip=1.5".into(), "Id=4".into(), "Iq=-0.7".into()],
        )
        .unwrap();
        assert_eq!(
            m,
            Message::CurrentCommand(CurrentCommand {
                slip: 1.5,
                i_d: 4.0,
                i_q: -0.7
            })
        );
        assert!(build_message("CurrentCommand", &["Slip=1".into()])
            .unwrap_err()
            .to_string()
            .contains("Id is required"));
        assert!(
            build_message("SpeedFeedback", &["Speed=1".into(), "Torque=2".into()])
                .unwrap_err()
                .to_string()
                .contains("no signal `Torque`")
        );
        assert!(build_message("Nope", &[]).is_err());
    }

    #[test]
    fn the_inspector_classifies_and_decodes() {
        let c = codec();
        let m = Message::SpeedFeedback(SpeedFeedback {
            speed: 99.5,
            plant_time: 1.25,
            cmd_echo: 7,
        });
        let mut s = c.sender(MessageKind::SpeedFeedback);
        let mut insp = Inspector::new();
        let mut f = c.encode(&m).frame;
        s.stamp(&mut f).unwrap();
        let o = insp.inspect(&BusEvent::Frame(f), 0.0);
        assert_eq!(o["e2e"], "Ok");
        assert_eq!(o["values"]["Speed"], 99.5);
        let o = insp.inspect(&BusEvent::Frame(f), 0.001);
        assert_eq!(o["e2e"], "RepeatedCounter");
        assert_eq!(o["counter"], 0);
        f.data[7] ^= 1;
        assert_eq!(insp.inspect(&BusEvent::Frame(f), 0.002)["e2e"], "WrongCrc");
        assert_eq!(
            insp.inspect(
                &BusEvent::Frame(ifoc_protocol::Frame::new(0x555, [0; 8])),
                0.003
            )["e2e"],
            "UnknownId"
        );
    }

    #[test]
    fn decoded_states_carry_the_dbcs_value_names() {
        let c = codec();
        let m = Message::Status {
            node: ifoc_protocol::Node::Plant,
            status: ifoc_protocol::NodeStatus {
                state: ifoc_protocol::NodeState::SafeStop,
                fault: ifoc_protocol::FaultCode::CommandTimeout,
                ..Default::default()
            },
        };
        let mut f = c.encode(&m).frame;
        c.sender(MessageKind::PlantStatus).stamp(&mut f).unwrap();
        let o = Inspector::new().inspect(&BusEvent::Frame(f), 0.0);
        assert_eq!(o["values"]["State"], "safe_stop", "{o}");
        assert_eq!(o["values"]["FaultCode"], "command_timeout", "{o}");
        assert_eq!(o["values"]["Timeouts"], 0, "{o}");
    }

    #[test]
    fn the_time_scale_keeps_a_slowed_runs_log_free_of_false_timeouts() {
        let c = codec();
        let m = Message::CurrentCommand(CurrentCommand {
            slip: 1.0,
            i_d: 4.0,
            i_q: 0.5,
        });
        // A run at a twentieth of real time: a 1 ms command period is 20 ms of the log's time.
        let mut tx = c.sender(MessageKind::CurrentCommand);
        let frames: Vec<LoggedFrame> = (0..200u64)
            .map(|k| {
                let mut f = c.encode(&m).frame;
                tx.stamp(&mut f).unwrap();
                LoggedFrame {
                    t_us: 1_000_000 + k * 20_000,
                    iface: "vcan0".into(),
                    event: BusEvent::Frame(f),
                }
            })
            .collect();
        let timeouts = |insp: &mut Inspector| {
            let (_, stats) = decode_with(insp, &frames, true, |_| {});
            stats["CurrentCommand"]["timeouts"].as_u64().unwrap()
        };
        assert_eq!(timeouts(&mut Inspector::for_run_at(0, 0.05)), 0);
        assert!(
            timeouts(&mut Inspector::for_run(0)) > 0,
            "judged on wall time, every gap times out"
        );
    }
}
