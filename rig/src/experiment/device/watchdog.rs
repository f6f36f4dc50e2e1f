//! The watchdog of a device the rig commands: a separate process that listens to the rig's own
//! command frames on the device's bus and, when the rig dies or its commands stop while the
//! device is enabled, sends what a trip sends — the zero-current command, then the disable —
//! continuing the rig's alive counter so the device accepts them.
//!
//! This module is its pure part: frames and times in, a verdict out. What it watches is the
//! command message of the profile; a frame of it with a wrong checksum or length was not the
//! rig's and is not counted (it feeds nothing).

use super::command::{CommandEncoder, DeviceFrame};
use super::profile::{DeviceMessage, DeviceProfile};
use ifoc_protocol::dbc::DbcMessage;

/// Why the watchdog acts, or stands down.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The rig ended and its last command had the device disabled (or it never enabled it):
    /// nothing to do.
    StandDown,
    /// The rig ended while its last command had the device enabled: trip.
    RigGone,
    /// The rig is there but its commands stopped for longer than the silence allowed: trip.
    Silent,
}

/// What the watchdog has seen of the rig's commands.
#[derive(Debug, Clone)]
pub struct WatchdogState<'p> {
    profile: &'p DeviceProfile,
    message: &'p DeviceMessage,
    dbc: &'p DbcMessage,
    silence: f64,
    /// Time (s) of the last valid command, its counter and its enable signal (raw).
    last: Option<(f64, Option<u64>, i64)>,
    /// Valid commands seen.
    pub seen: u64,
    /// Frames of the command message that were not valid (checksum, length).
    pub invalid: u64,
}

impl<'p> WatchdogState<'p> {
    /// The watchdog of `profile`'s command message, tripping after `silence` seconds without a
    /// valid command while the device is enabled.
    pub fn new(profile: &'p DeviceProfile, silence: f64) -> Result<Self, String> {
        // The same check as the encoder's: the device must be one that takes commands.
        CommandEncoder::new(profile)?;
        let message = profile
            .message_of(profile.i_q.at.message)
            .expect("a resolved profile lists the message of its quantities");
        if !(silence.is_finite() && silence > 0.0) {
            return Err(format!(
                "the watchdog's silence must be a positive number of seconds, not {silence}"
            ));
        }
        Ok(WatchdogState {
            profile,
            message,
            dbc: profile.dbc_message(message),
            silence,
            last: None,
            seen: 0,
            invalid: 0,
        })
    }

    /// A frame heard on the device's bus at `t` (s).
    pub fn heard(&mut self, t: f64, f: &DeviceFrame) {
        if f.id != self.dbc.id || f.extended != self.dbc.extended {
            return;
        }
        if f.len != self.dbc.len {
            self.invalid += 1;
            return;
        }
        if let Some(c) = &self.message.checksum {
            if !f.checksum_ok(c.kind.algorithm(), &c.data_id, c.byte) {
                self.invalid += 1;
                return;
            }
        }
        let counter = self
            .message
            .counter
            .map(|c| self.dbc.signals[c].raw_bits(&f.data));
        let e = &self.profile.enable.command;
        let enable = if e.message == self.message.message {
            self.dbc.signals[e.signal].raw(&f.data) as i64
        } else {
            // An enable carried elsewhere: a command is taken as enabled.
            self.profile.enable.on
        };
        self.last = Some((t, counter, enable));
        self.seen += 1;
    }

    /// Whether the last command had the device enabled (anything but the profile's `off`).
    pub fn enabled(&self) -> bool {
        self.last
            .is_some_and(|(_, _, e)| e != self.profile.enable.off)
    }

    /// What to do at `t` (s) with the rig alive or not; `None` while all is well.
    pub fn verdict(&self, t: f64, rig_alive: bool) -> Option<Verdict> {
        if !rig_alive {
            return Some(if self.enabled() {
                Verdict::RigGone
            } else {
                Verdict::StandDown
            });
        }
        match self.last {
            Some((at, _, _)) if self.enabled() && t - at > self.silence => Some(Verdict::Silent),
            _ => None,
        }
    }

    /// Seconds since the last valid command at `t`, if any was seen.
    pub fn since_last(&self, t: f64) -> Option<f64> {
        self.last.map(|(at, _, _)| t - at)
    }

    /// The frames of a trip taking over from the rig: the zero-current command with the enable
    /// still on, then the disable, their counters continuing the rig's.
    pub fn trip_frames(&self) -> [DeviceFrame; 2] {
        let mut enc = CommandEncoder::new(self.profile).expect("checked in new");
        if let Some((_, Some(c), enable)) = self.last {
            enc.continue_after(c);
            enc.set_enable(enable);
        } else if let Some((_, None, enable)) = self.last {
            enc.set_enable(enable);
        }
        enc.trip()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn example_profile() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_inverter.toml"),
        )
        .unwrap()
    }

    fn frames(p: &DeviceProfile) -> (Vec<DeviceFrame>, DeviceFrame) {
        let mut enc = CommandEncoder::new(p).unwrap();
        let mut v: Vec<DeviceFrame> = enc.enable_sequence().into_iter().map(|x| x.0).collect();
        for k in 0..5 {
            v.push(enc.command(k as f64 * 1e-3, 1.0, 4.0, 0.5).unwrap());
        }
        let [_, off] = enc.trip();
        (v, off)
    }

    #[test]
    fn it_stands_down_when_the_rig_ends_with_the_device_disabled() {
        let p = example_profile();
        let (cmds, off) = frames(&p);
        let mut w = WatchdogState::new(&p, 0.02).unwrap();
        assert_eq!(
            w.verdict(0.0, false),
            Some(Verdict::StandDown),
            "never enabled"
        );
        for (k, f) in cmds.iter().enumerate() {
            w.heard(k as f64 * 1e-3, f);
        }
        assert!(w.enabled());
        assert_eq!(w.verdict(0.01, true), None);
        assert_eq!(w.verdict(0.01, false), Some(Verdict::RigGone));
        w.heard(0.011, &off);
        assert!(!w.enabled());
        assert_eq!(w.verdict(0.012, false), Some(Verdict::StandDown));
        // Silence with the device off is no reason to act.
        assert_eq!(w.verdict(10.0, true), None);
        assert_eq!(w.seen, cmds.len() as u64 + 1);
    }

    #[test]
    fn silence_while_enabled_trips_and_the_trip_continues_the_rigs_counter() {
        let p = example_profile();
        let (cmds, _) = frames(&p);
        let mut w = WatchdogState::new(&p, 0.02).unwrap();
        for (k, f) in cmds.iter().enumerate() {
            w.heard(k as f64 * 1e-3, f);
        }
        let last_t = (cmds.len() - 1) as f64 * 1e-3;
        assert_eq!(w.verdict(last_t + 0.019, true), None);
        assert_eq!(w.verdict(last_t + 0.021, true), Some(Verdict::Silent));
        let m = p.message_of(p.i_q.at.message).unwrap();
        let d = p.dbc_message(m);
        let counter = |f: &DeviceFrame| d.signals[m.counter.unwrap()].raw_bits(&f.data);
        let modulo = 1u64 << d.signals[m.counter.unwrap()].size;
        let [zero, off] = w.trip_frames();
        assert_eq!(counter(&zero), (counter(cmds.last().unwrap()) + 1) % modulo);
        assert_eq!(counter(&off), (counter(&zero) + 1) % modulo);
        // Zero current with the enable still on, then the disable; both valid frames.
        let e = &d.signals[p.enable.command.signal];
        assert_eq!(e.raw(&zero.data) as i64, p.enable.on);
        assert_eq!(e.raw(&off.data) as i64, p.enable.off);
        for q in [&p.slip, &p.i_d, &p.i_q] {
            assert_eq!(d.signals[q.at.signal].decode(&zero.data), 0.0);
        }
        let c = m.checksum.as_ref().unwrap();
        assert!(zero.checksum_ok(c.kind.algorithm(), &c.data_id, c.byte));
        // The watchdog's own trip frames, heard back, leave the device off.
        w.heard(1.0, &zero);
        w.heard(1.0, &off);
        assert_eq!(w.verdict(1.0, false), Some(Verdict::StandDown));
    }

    #[test]
    fn a_frame_that_is_not_the_rigs_feeds_nothing() {
        let p = example_profile();
        let (cmds, _) = frames(&p);
        let mut w = WatchdogState::new(&p, 0.02).unwrap();
        let mut bad = *cmds.last().unwrap();
        bad.data[0] ^= 0x40;
        w.heard(0.0, &bad);
        let mut short = *cmds.last().unwrap();
        short.len -= 1;
        w.heard(0.0, &short);
        assert_eq!((w.seen, w.invalid), (0, 2));
        assert!(!w.enabled());
        assert!(WatchdogState::new(&p, 0.0).is_err());
        assert!(WatchdogState::new(&p, f64::NAN).is_err());
    }
}
