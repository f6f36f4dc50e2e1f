//! Frames for a device and from it, through its profile: the rig's current commands encoded in
//! the device's own message with its alive counter and checksum, every frame checked against
//! the profile's hard limits before it exists; the enable sequence, the zero-current command and
//! the disable that a trip sends; and the device's frames validated and read back as the
//! rig's quantities.
//!
//! Pure and allocation-free per frame: the node that owns the device's bus calls it from its
//! control loop, so the device's watchdog is fed by that loop and by nothing else.

#[cfg(test)]
use super::profile::ChecksumKind;
use super::profile::{DeviceMessage, DeviceProfile, DeviceRole, Direction};
use ifoc_protocol::dbc::DbcMessage;

/// A frame for the device's bus, or from it.
pub use ifoc_protocol::dbc::DbcFrame as DeviceFrame;

/// A command the profile's limits refuse: nothing was encoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitBreach {
    /// `slip`, `i_d`, `i_q`, `i_d_rate`, `i_q_rate` or `speed`.
    pub quantity: &'static str,
    /// The value asked for (rad/s, A, A/s).
    pub value: f64,
    /// The limit.
    pub limit: f64,
}

impl std::fmt::Display for LimitBreach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {} is beyond the profile's limit {}",
            self.quantity, self.value, self.limit
        )
    }
}

/// The rig's side of the command message: builds every frame the rig sends the device.
#[derive(Debug, Clone)]
pub struct CommandEncoder<'p> {
    profile: &'p DeviceProfile,
    message: &'p DeviceMessage,
    dbc: &'p DbcMessage,
    counter: u64,
    /// The last command sent: time (s), i_d, i_q.
    last: Option<(f64, f64, f64)>,
    /// The enable signal's value in the commands (raw).
    enable: i64,
}

impl<'p> CommandEncoder<'p> {
    /// The encoder of a profile whose device plays the plant (it receives the commands).
    pub fn new(profile: &'p DeviceProfile) -> Result<Self, String> {
        if profile.role != DeviceRole::Plant {
            return Err(format!(
                "profile {} is of a device that sends commands, not one that receives them",
                profile.name
            ));
        }
        let message = profile
            .message_of(profile.i_q.at.message)
            .expect("a resolved profile lists the message of its quantities");
        debug_assert_eq!(message.direction, Direction::ToDevice);
        Ok(CommandEncoder {
            profile,
            message,
            dbc: profile.dbc_message(message),
            counter: 0,
            last: None,
            enable: profile.enable.off,
        })
    }

    /// The frame with these references (device units are the profile's business) and the
    /// enable signal at `enable`; next counter and checksum.
    fn frame(&mut self, slip: f64, i_d: f64, i_q: f64, enable: i64) -> DeviceFrame {
        let p = self.profile;
        let mut data = [0u8; 8];
        for (q, v) in [(&p.slip, slip), (&p.i_d, i_d), (&p.i_q, i_q)] {
            // Within the limits, which the profile checked the signals carry.
            let s = &self.dbc.signals[q.at.signal];
            s.encode(v / q.to_rig, &mut data)
                .expect("a value within the limits is carried");
        }
        if p.enable.command.message == self.message.message {
            let s = &self.dbc.signals[p.enable.command.signal];
            s.put_raw(enable as u64, &mut data);
        }
        if let Some(c) = self.message.counter {
            let s = &self.dbc.signals[c];
            s.put_raw(self.counter, &mut data);
            self.counter = (self.counter + 1) & ((1u64 << s.size) - 1);
        }
        let mut frame = DeviceFrame {
            id: self.dbc.id,
            extended: self.dbc.extended,
            len: self.dbc.len,
            data,
        };
        if let Some(c) = &self.message.checksum {
            frame.stamp_checksum(c.kind.algorithm(), &c.data_id, c.byte);
        }
        frame
    }

    /// The command of references `slip` (rad/s), `i_d`, `i_q` (A) at time `t` (s), or the limit
    /// it breaches (then nothing is encoded and the counter does not move).
    pub fn command(
        &mut self,
        t: f64,
        slip: f64,
        i_d: f64,
        i_q: f64,
    ) -> Result<DeviceFrame, LimitBreach> {
        let l = &self.profile.limits;
        for (quantity, value, limit) in [
            ("slip", slip, l.slip),
            ("i_d", i_d, l.i_d),
            ("i_q", i_q, l.i_q),
        ] {
            // NaN is beyond every limit.
            if value.is_nan() || value.abs() > limit {
                return Err(LimitBreach {
                    quantity,
                    value,
                    limit,
                });
            }
        }
        if let Some((t0, d0, q0)) = self.last {
            let dt = t - t0;
            if dt > 0.0 {
                for (quantity, now, before, limit) in [
                    ("i_q_rate", i_q, q0, Some(l.i_q_rate)),
                    ("i_d_rate", i_d, d0, l.i_d_rate),
                ] {
                    let Some(limit) = limit else { continue };
                    let rate = (now - before).abs() / dt;
                    if rate > limit {
                        return Err(LimitBreach {
                            quantity,
                            value: rate,
                            limit,
                        });
                    }
                }
            }
        }
        self.last = Some((t, i_d, i_q));
        Ok(self.frame(slip, i_d, i_q, self.enable))
    }

    /// The enable sequence's frames, in order, each with the time it is held (s): zero
    /// references, the enable signal stepping through the profile's sequence. Afterwards the
    /// commands carry the `on` value.
    pub fn enable_sequence(&mut self) -> Vec<(DeviceFrame, f64)> {
        let profile = self.profile;
        self.enable = profile.enable.on;
        self.last = None;
        profile
            .enable
            .sequence
            .iter()
            .map(|s| (self.frame(0.0, 0.0, 0.0, s.raw), s.hold))
            .collect()
    }

    /// What a trip sends, in order: the zero-current command (the enable signal still on, so a
    /// device that coasts on "off" is first told to hold no current), then the disable. After
    /// it the commands carry the `off` value.
    pub fn trip(&mut self) -> [DeviceFrame; 2] {
        let zero = self.frame(0.0, 0.0, 0.0, self.enable);
        self.enable = self.profile.enable.off;
        self.last = None;
        [zero, self.frame(0.0, 0.0, 0.0, self.profile.enable.off)]
    }

    /// Commands from now on carry the enable signal at `raw` (a watchdog taking over a device
    /// the rig had enabled: its zero-current frame keeps the enable on, as the rig's would).
    pub fn set_enable(&mut self, raw: i64) {
        self.enable = raw;
    }

    /// The counter value the next frame carries.
    pub fn next_counter(&self) -> u64 {
        self.counter
    }

    /// Carries on from a counter value seen on the bus (a watchdog taking over from the rig:
    /// its frames continue the sequence the device has accepted).
    pub fn continue_after(&mut self, counter: u64) {
        if let Some(c) = self.message.counter {
            let size = self.dbc.signals[c].size;
            self.counter = (counter + 1) & ((1u64 << size) - 1);
        }
    }
}

/// The references a controller device sent, in the rig's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceCommand {
    /// Slip frequency (rad/s).
    pub slip: f64,
    /// Flux current (A).
    pub i_d: f64,
    /// Torque current (A).
    pub i_q: f64,
    /// Whether its enable signal asks the inverter to run (the profile's `on`).
    pub run: bool,
}

/// The rig's side of a controller device's speed message: builds every speed frame the rig
/// sends it, with its counter and checksum, the speed checked against the profile's limit.
#[derive(Debug, Clone)]
pub struct SpeedEncoder<'p> {
    profile: &'p DeviceProfile,
    message: &'p DeviceMessage,
    dbc: &'p DbcMessage,
    counter: u64,
}

impl<'p> SpeedEncoder<'p> {
    /// The encoder of a profile whose device plays the controller (it receives the speed).
    pub fn new(profile: &'p DeviceProfile) -> Result<Self, String> {
        if profile.role != DeviceRole::Controller {
            return Err(format!(
                "profile {} is of a device that sends the speed, not one that receives it",
                profile.name
            ));
        }
        let message = profile
            .message_of(profile.speed.at.message)
            .expect("a resolved profile lists the message of its quantities");
        debug_assert_eq!(message.direction, Direction::ToDevice);
        Ok(SpeedEncoder {
            profile,
            message,
            dbc: profile.dbc_message(message),
            counter: 0,
        })
    }

    /// The frame carrying speed `w` (rad/s), or the limit it breaches (nothing encoded, the
    /// counter unmoved).
    pub fn speed(&mut self, w: f64) -> Result<DeviceFrame, LimitBreach> {
        let p = self.profile;
        if w.is_nan() || w.abs() > p.limits.speed {
            return Err(LimitBreach {
                quantity: "speed",
                value: w,
                limit: p.limits.speed,
            });
        }
        let mut data = [0u8; 8];
        self.dbc.signals[p.speed.at.signal]
            .encode(w / p.speed.to_rig, &mut data)
            .expect("a speed within the limit is carried");
        if let Some(c) = self.message.counter {
            let s = &self.dbc.signals[c];
            s.put_raw(self.counter, &mut data);
            self.counter = (self.counter + 1) & ((1u64 << s.size) - 1);
        }
        let mut frame = DeviceFrame {
            id: self.dbc.id,
            extended: self.dbc.extended,
            len: self.dbc.len,
            data,
        };
        if let Some(c) = &self.message.checksum {
            frame.stamp_checksum(c.kind.algorithm(), &c.data_id, c.byte);
        }
        Ok(frame)
    }
}

/// What a frame from the device was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FromDevice {
    /// A valid frame: the speed (rad/s) and the device's state (raw), when the frame carries
    /// them; a controller device's references, when it carries those.
    Valid {
        /// The speed, rad/s.
        speed: Option<f64>,
        /// The state signal's raw value.
        state: Option<i64>,
        /// A controller device's references (not yet checked against the limits: that needs
        /// the time between commands, which the receiver knows).
        command: Option<DeviceCommand>,
    },
    /// Not a message of the profile from the device.
    Other,
    /// Not the DBC's length.
    WrongLength,
    /// A checksum that does not match.
    BadChecksum,
    /// The alive counter did not move: the same frame again.
    Repeated,
    /// A speed beyond the profile's limit: a trip.
    Beyond(LimitBreach),
}

/// The rig's side of the device's messages: validates and reads them.
#[derive(Debug, Clone)]
pub struct FeedbackDecoder<'p> {
    profile: &'p DeviceProfile,
    /// The last counter of each profile message (by position).
    counters: Vec<Option<u64>>,
    /// Frames lost by counter jumps, all messages.
    pub lost: u64,
}

impl<'p> FeedbackDecoder<'p> {
    /// The decoder of `profile`'s messages from the device.
    pub fn new(profile: &'p DeviceProfile) -> Self {
        FeedbackDecoder {
            profile,
            counters: vec![None; profile.messages.len()],
            lost: 0,
        }
    }

    /// Reads a frame from the device's bus.
    pub fn read(&mut self, id: u32, extended: bool, payload: &[u8]) -> FromDevice {
        let p = self.profile;
        let Some((k, dm)) = p.messages.iter().enumerate().find(|(_, m)| {
            let d = p.dbc_message(m);
            m.direction == Direction::FromDevice && d.id == id && d.extended == extended
        }) else {
            return FromDevice::Other;
        };
        let msg = p.dbc_message(dm);
        let frame = match DeviceFrame::from_payload(id, extended, payload) {
            Some(f) if f.len == msg.len => f,
            _ => return FromDevice::WrongLength,
        };
        let data = frame.data;
        if let Some(c) = &dm.checksum {
            if !frame.checksum_ok(c.kind.algorithm(), &c.data_id, c.byte) {
                return FromDevice::BadChecksum;
            }
        }
        if let Some(ci) = dm.counter {
            let s = &msg.signals[ci];
            let v = s.raw_bits(&data);
            let slot = &mut self.counters[k];
            if let Some(prev) = *slot {
                if v == prev {
                    return FromDevice::Repeated;
                }
                let modulo = 1u64 << s.size;
                self.lost += (v + modulo - prev - 1) % modulo;
            }
            *slot = Some(v);
        }
        let read = |at: super::profile::SignalAt| {
            (at.message == dm.message)
                .then(|| &msg.signals[at.signal])
                .filter(|s| msg.is_present(s, &data))
        };
        let speed = read(p.speed.at).map(|s| s.decode(&data) * p.speed.to_rig);
        if let Some(v) = speed {
            if v.is_nan() || v.abs() > p.limits.speed {
                return FromDevice::Beyond(LimitBreach {
                    quantity: "speed",
                    value: v,
                    limit: p.limits.speed,
                });
            }
        }
        let state = p
            .enable
            .status
            .as_ref()
            .and_then(|(at, _, _)| read(*at))
            .map(|s| s.raw(&data) as i64);
        let command = match (read(p.slip.at), read(p.i_d.at), read(p.i_q.at)) {
            (Some(a), Some(b), Some(c)) => Some(DeviceCommand {
                slip: a.decode(&data) * p.slip.to_rig,
                i_d: b.decode(&data) * p.i_d.to_rig,
                i_q: c.decode(&data) * p.i_q.to_rig,
                run: read(p.enable.command).is_none_or(|s| s.raw(&data) as i64 == p.enable.on),
            }),
            _ => None,
        };
        FromDevice::Valid {
            speed,
            state,
            command,
        }
    }

    /// Whether the raw state `state` is one the profile calls tripped.
    pub fn is_tripped(&self, state: i64) -> bool {
        self.profile
            .enable
            .status
            .as_ref()
            .is_some_and(|(_, _, tripped)| tripped.contains(&state))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn profile() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_inverter.toml"),
        )
        .unwrap()
    }

    fn ecu() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_ecu.toml"),
        )
        .unwrap()
    }

    /// A controller device: its references read in the rig's units with its run request, its
    /// frames' CRC and counter checked; the speed sent to it with counter and checksum, beyond
    /// the limit refused.
    #[test]
    fn a_controller_devices_references_are_read_and_its_speed_is_encoded() {
        let p = ecu();
        let db = &p.dbc;
        let m = db.message("ECU_CurrentRef").unwrap();
        let mut data = [0u8; 8];
        m.signal("ECU_Slip")
            .unwrap()
            .encode(-12.5, &mut data)
            .unwrap();
        m.signal("ECU_IdRef")
            .unwrap()
            .encode(4.0, &mut data)
            .unwrap();
        m.signal("ECU_IqRef")
            .unwrap()
            .encode(2.5, &mut data)
            .unwrap();
        m.signal("ECU_Run").unwrap().put_raw(1, &mut data);
        m.signal("ECU_RefCounter").unwrap().put_raw(3, &mut data);
        let mut f = DeviceFrame {
            id: m.id,
            extended: true,
            len: 8,
            data,
        };
        f.stamp_checksum(ChecksumKind::Crc8J1850.algorithm(), &[0x3C], 7);
        let mut dec = FeedbackDecoder::new(&p);
        let FromDevice::Valid {
            command: Some(c),
            speed: None,
            ..
        } = dec.read(m.id, true, f.payload())
        else {
            panic!("{:?}", dec.read(m.id, true, f.payload()))
        };
        assert_eq!((c.slip, c.i_d, c.i_q, c.run), (-12.5, 4.0, 2.5, true));
        assert_eq!(dec.read(m.id, true, f.payload()), FromDevice::Repeated);
        let mut bad = f;
        bad.data[0] ^= 1;
        assert_eq!(dec.read(m.id, true, bad.payload()), FromDevice::BadChecksum);
        // Stop: the request not to run.
        m.signal("ECU_Run").unwrap().put_raw(0, &mut f.data);
        m.signal("ECU_RefCounter").unwrap().put_raw(4, &mut f.data);
        f.stamp_checksum(ChecksumKind::Crc8J1850.algorithm(), &[0x3C], 7);
        let FromDevice::Valid {
            command: Some(c), ..
        } = dec.read(m.id, true, f.payload())
        else {
            panic!()
        };
        assert!(!c.run);
        let mut enc = SpeedEncoder::new(&p).unwrap();
        let s = enc.speed(100.0).unwrap();
        let fb = db.message("ECU_Feedback").unwrap();
        let rpm = fb.signal("ECU_SpeedRpm").unwrap().decode(&s.data);
        assert!((rpm - 954.93).abs() < 0.006, "{rpm}");
        assert!(s.checksum_ok(ChecksumKind::Xor8.algorithm(), &[], 7));
        let s2 = enc.speed(100.0).unwrap();
        assert_eq!(fb.signal("ECU_FbCounter").unwrap().raw(&s2.data), 1);
        assert!(enc.speed(401.0).is_err() && enc.speed(f64::NAN).is_err());
        assert!(SpeedEncoder::new(&profile()).is_err() && CommandEncoder::new(&p).is_err());
    }

    fn values(p: &DeviceProfile, f: &DeviceFrame) -> Vec<(String, f64)> {
        let m = p.dbc.by_id(f.id, f.extended).unwrap();
        m.decode(&f.data)
            .map(|(s, v)| (s.name.clone(), v))
            .collect()
    }

    #[test]
    fn a_command_is_the_device_message_with_counter_and_checksum() {
        let p = profile();
        let mut enc = CommandEncoder::new(&p).unwrap();
        let frames = enc.enable_sequence();
        let enables: Vec<f64> = frames.iter().map(|(f, _)| values(&p, f)[3].1).collect();
        assert_eq!(enables, [2.0, 0.0, 1.0], "Reset, Disable, Enable");
        assert_eq!(frames[0].1, 0.01);
        let f = enc.command(0.001, 16.04, 4.0, 1.17).unwrap();
        let v = values(&p, &f);
        let names: Vec<&str> = v.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "INV_SlipFreq",
                "INV_IdRef",
                "INV_IqRef",
                "INV_EnableCmd",
                "INV_CmdCounter",
                "INV_CmdChecksum"
            ]
        );
        assert!((v[0].1 - 16.04).abs() <= 0.0025 && (v[1].1 - 4.0).abs() <= 0.001);
        assert!((v[2].1 - 1.17).abs() <= 0.0025);
        assert_eq!(
            (v[3].1, v[4].1),
            (1.0, 3.0),
            "enabled; the fourth frame sent"
        );
        // The checksum: CRC-8 SAE J1850 over the data id 0x0A and bytes 0..=6.
        let mut over = vec![0x0A];
        over.extend_from_slice(&f.data[..7]);
        assert_eq!(f.data[7], ifoc_protocol::crc8_j1850(&over));
        assert_eq!((f.id, f.extended, f.len), (0x0CF2_0A01, true, 8));
    }

    #[test]
    fn limits_refuse_a_command_before_it_exists() {
        let p = profile();
        let mut enc = CommandEncoder::new(&p).unwrap();
        let _ = enc.enable_sequence();
        let before = enc.next_counter();
        let e = enc.command(0.0, 10.0, 4.0, 41.0).unwrap_err();
        assert_eq!((e.quantity, e.value, e.limit), ("i_q", 41.0, 40.0));
        assert_eq!(
            enc.command(0.0, f64::NAN, 4.0, 1.0).unwrap_err().quantity,
            "slip"
        );
        assert_eq!(enc.next_counter(), before, "nothing encoded");
        enc.command(0.000, 10.0, 4.0, 1.0).unwrap();
        // 1 A → 25 A in 1 ms is 24 000 A/s, beyond 20 000.
        let e = enc.command(0.001, 10.0, 4.0, 25.0).unwrap_err();
        assert_eq!(e.quantity, "i_q_rate");
        assert!((e.value - 24_000.0).abs() < 1e-6);
        enc.command(0.001, 10.0, 4.0, 15.0).unwrap();
    }

    #[test]
    fn a_trip_sends_zero_current_then_the_disable() {
        let p = profile();
        let mut enc = CommandEncoder::new(&p).unwrap();
        let _ = enc.enable_sequence();
        enc.command(0.0, 16.0, 4.0, 3.0).unwrap();
        let [zero, off] = enc.trip();
        let z = values(&p, &zero);
        assert_eq!((z[0].1, z[1].1, z[2].1, z[3].1), (0.0, 0.0, 0.0, 1.0));
        let o = values(&p, &off);
        assert_eq!((o[2].1, o[3].1), (0.0, 0.0), "no current, Disable");
        assert_eq!(o[4].1, z[4].1 + 1.0, "the counter runs on");
        // A watchdog that saw counter 9 on the bus continues at 10.
        enc.continue_after(9);
        assert_eq!(enc.next_counter(), 10);
        enc.continue_after(15);
        assert_eq!(enc.next_counter(), 0);
    }

    #[test]
    fn device_frames_are_validated_and_read_in_the_rigs_units() {
        let p = profile();
        let m = p.dbc.message("INV_Status").unwrap();
        let frame = |n: u64, rpm: f64, state: u64| {
            let mut d = [0u8; 8];
            m.signal("INV_StatusCounter")
                .unwrap()
                .put_raw(n % 16, &mut d);
            m.signal("INV_SpeedRpm")
                .unwrap()
                .encode(rpm, &mut d)
                .unwrap();
            m.signal("INV_State").unwrap().put_raw(state, &mut d);
            d[7] = d[..7].iter().fold(0u8, |a, b| a.wrapping_add(*b));
            d
        };
        let mut dec = FeedbackDecoder::new(&p);
        let FromDevice::Valid { speed, state, .. } = dec.read(m.id, true, &frame(0, 955.0, 2))
        else {
            panic!()
        };
        assert!((speed.unwrap() - 955.0 * std::f64::consts::PI / 30.0).abs() < 1e-9);
        assert_eq!(state, Some(2));
        assert_eq!(
            dec.read(m.id, true, &frame(0, 955.0, 2)),
            FromDevice::Repeated
        );
        let mut bad = frame(1, 955.0, 2);
        bad[7] ^= 0x80;
        assert_eq!(dec.read(m.id, true, &bad), FromDevice::BadChecksum);
        assert!(matches!(
            dec.read(m.id, true, &frame(4, 955.0, 3)),
            FromDevice::Valid { .. }
        ));
        assert_eq!(dec.lost, 3, "counter 0 → 4");
        assert!(dec.is_tripped(3) && !dec.is_tripped(2));
        assert!(matches!(
            dec.read(m.id, true, &frame(5, 5000.0, 2)),
            FromDevice::Beyond(LimitBreach {
                quantity: "speed",
                ..
            })
        ));
        assert_eq!(
            dec.read(m.id, false, &frame(6, 0.0, 2)),
            FromDevice::Other,
            "standard id"
        );
        assert_eq!(
            dec.read(m.id, true, &frame(6, 0.0, 2)[..6]),
            FromDevice::WrongLength
        );
        // The page without the speed: valid, carries none.
        let mut p1 = [0u8; 8];
        m.signal("INV_Page").unwrap().put_raw(1, &mut p1);
        m.signal("INV_StatusCounter").unwrap().put_raw(7, &mut p1);
        p1[7] = p1[..7].iter().fold(0u8, |a, b| a.wrapping_add(*b));
        assert_eq!(
            dec.read(m.id, true, &p1),
            FromDevice::Valid {
                speed: None,
                state: None,
                command: None
            }
        );
    }
}
