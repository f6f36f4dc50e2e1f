//! The plant's side of a run whose plant is a real device (`rig run --external plant`): what
//! `rig bridge` decides, frame by frame, between the rig's bus (the rig's message set, where it
//! plays the plant node) and the device's bus (the device's own DBC, through its profile).
//!
//! On the rig's side it is the plant node itself ([`PlantNode`]): the same E2E check, command
//! guard and command timeout, the same status and feedback frames, under the run's identity.
//! Only its motor is the device: each command the node accepts becomes the device's command
//! (checked against the profile's limits before it exists), and each speed the device reports
//! becomes the run's speed feedback. Nothing here sends commands of its own: the device is fed
//! by the controller's loop, frame for frame (every `every`-th command when the device runs
//! slower), so when that loop stops, so do the device's commands.
//!
//! A trip — the device's feedback silent beyond its timeout, the device reporting a tripped
//! state, a command or speed beyond the limits, the rig's command timeout, a Stop, the run's
//! end — sends the zero-current command and the disable, once, and latches the plant's safe
//! state. Pure: frames and times in, frames out through a callback; the sockets are the bridge
//! process's.

use super::command::{
    CommandEncoder, DeviceCommand, DeviceFrame, FeedbackDecoder, FromDevice, LimitBreach,
    SpeedEncoder,
};
use super::profile::DeviceProfile;
use crate::experiment::nodes::{ControllerNode, ControllerSetup, PlantNode, PlantSetup};
use ifoc_plant::MotorInputs;
use ifoc_protocol::{FaultCode, Frame};

/// A frame the link wants sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Out {
    /// On the device's bus.
    Device(DeviceFrame),
    /// On the rig's bus (speed feedback, status).
    Rig(Frame),
}

/// Why the device was put in its safe state.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum TripCause {
    /// The run reached its end.
    End,
    /// The rig's Stop, or a signal to the bridge.
    Stopped,
    /// No valid frame from the device within its message's timeout.
    DeviceSilent,
    /// The device reported a state its profile calls tripped.
    DeviceTripped,
    /// A command, its rate of change or the device's speed beyond the profile's limits.
    Limit,
    /// The rig's own frames stopped: the plant's command timeout or guard (its own safe
    /// state), or the controller's feedback timeout (its own safe stop).
    CommandLost,
}

impl TripCause {
    /// Whether this ends a run early, as a fault (not its end or the rig's Stop).
    pub fn is_fault(self) -> bool {
        !matches!(self, TripCause::End | TripCause::Stopped)
    }
}

/// A trip: why, when (s, wall time since the link started) and what exactly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Trip {
    /// The cause.
    pub cause: TripCause,
    /// Wall seconds since the run's start.
    pub at_s: f64,
    /// What it was, in words.
    pub detail: String,
}

/// Where the device is in its life in the run.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Before the rig's Start: the device is only listened to.
    Waiting,
    /// Stepping through the enable sequence: step `i`, held until `until`, re-sent at `next`.
    Enabling { i: usize, until: f64, next: f64 },
    /// Commands pass.
    Running,
    /// Tripped: nothing but what was sent at the trip.
    Tripped,
}

/// Counts of what crossed the link.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct LinkCounts {
    /// Frames built for the device (commands, enable steps, trip frames).
    pub device_frames: u64,
    /// Of those, commands that carried a controller's command.
    pub commands_forwarded: u64,
    /// Commands accepted on the rig's side that were not forwarded (enable sequence running,
    /// the `every` decimation, a trip).
    pub commands_held_back: u64,
    /// Valid frames from the device.
    pub feedback_valid: u64,
    /// Device frames with a wrong checksum, a repeated counter or the wrong length.
    pub feedback_invalid: u64,
    /// Device frames lost by their counters.
    pub feedback_lost: u64,
    /// Speed feedback frames sent on the rig's bus.
    pub speed_relayed: u64,
}

/// The plant side of a run against a device.
#[derive(Debug, Clone)]
pub struct PlantLink<'p> {
    node: PlantNode,
    enc: CommandEncoder<'p>,
    dec: FeedbackDecoder<'p>,
    sequence: Vec<(DeviceFrame, f64)>,
    period: f64,
    timeout: f64,
    every: u64,
    accepted: u64,
    time_scale: f64,
    phase: Phase,
    last_valid: Option<f64>,
    speed: Option<f64>,
    sent: MotorInputs,
    trip: Option<Trip>,
    counts: LinkCounts,
}

impl<'p> PlantLink<'p> {
    /// The link of `profile`'s device for the plant `setup`, at `time_scale` simulated seconds
    /// per wall second; `every`: forward every this many accepted commands (the device's
    /// period over the controller's, in wall time; 1 for one command per period).
    pub fn new(
        profile: &'p DeviceProfile,
        setup: &PlantSetup,
        time_scale: f64,
        every: u64,
    ) -> Result<Self, String> {
        let enc = CommandEncoder::new(profile)?;
        let period = profile
            .message_of(profile.i_q.at.message)
            .map(|m| m.period)
            .unwrap_or(0.0);
        let timeout = profile.shortest_timeout();
        Ok(PlantLink {
            node: PlantNode::new(setup.config.clone(), 0.0),
            enc,
            dec: FeedbackDecoder::new(profile),
            sequence: Vec::new(),
            period,
            timeout,
            every: every.max(1),
            accepted: 0,
            time_scale,
            phase: Phase::Waiting,
            last_valid: None,
            speed: None,
            sent: MotorInputs::ZERO,
            trip: None,
            counts: LinkCounts::default(),
        })
    }

    /// The plant node of the rig's side (status, receive counters, events).
    pub fn node(&self) -> &PlantNode {
        &self.node
    }

    /// The plant node, for its status frames and detections.
    pub fn node_mut(&mut self) -> &mut PlantNode {
        &mut self.node
    }

    /// The trip, once there was one.
    pub fn trip(&self) -> Option<&Trip> {
        self.trip.as_ref()
    }

    /// What crossed the link.
    pub fn counts(&self) -> LinkCounts {
        LinkCounts {
            feedback_lost: self.dec.lost,
            ..self.counts
        }
    }

    /// The references last sent to the device (zero before it runs and after a trip).
    pub fn sent(&self) -> MotorInputs {
        self.sent
    }

    /// The device's last speed (rad/s), if it reported one.
    pub fn speed(&self) -> Option<f64> {
        self.speed
    }

    /// Whether the device answered with a valid frame yet.
    pub fn answered(&self) -> bool {
        self.last_valid.is_some()
    }

    /// Whether commands pass to the device.
    pub fn running(&self) -> bool {
        self.phase == Phase::Running
    }

    fn device(&mut self, f: DeviceFrame, out: &mut impl FnMut(Out)) {
        self.counts.device_frames += 1;
        out(Out::Device(f));
    }

    /// The rig's Start at wall time `now` (s since the link started): the enable sequence
    /// begins with its first step.
    pub fn start(&mut self, now: f64, out: &mut impl FnMut(Out)) {
        if self.phase != Phase::Waiting {
            return;
        }
        self.sequence = self.enc.enable_sequence();
        self.enable_step(0, now, out);
    }

    fn enable_step(&mut self, i: usize, now: f64, out: &mut impl FnMut(Out)) {
        let Some(&(f, hold)) = self.sequence.get(i) else {
            self.phase = Phase::Running;
            return;
        };
        self.device(f, out);
        self.phase = Phase::Enabling {
            i,
            until: now + hold,
            next: now + self.period,
        };
        if hold <= 0.0 {
            // The last step (the `on` value) is held by the commands themselves.
            self.phase = Phase::Running;
        }
    }

    /// A frame from the rig's bus at wall time `now`: a command the node accepts is the
    /// device's next command (every `every`-th of them).
    pub fn on_rig_frame(&mut self, f: &Frame, now: f64, out: &mut impl FnMut(Out)) {
        if self.phase == Phase::Waiting {
            return;
        }
        let t = now * self.time_scale;
        if !self.node.on_frame(f, t) {
            return;
        }
        if self.phase != Phase::Running {
            self.counts.commands_held_back += 1;
            return;
        }
        self.accepted += 1;
        if !(self.accepted - 1).is_multiple_of(self.every) {
            self.counts.commands_held_back += 1;
            return;
        }
        let u = *self.node.applied();
        // A plant in its safe state holds zero: its next supervision trips the device.
        if self.node.status().0 != ifoc_protocol::NodeState::Running {
            return;
        }
        match self.enc.command(now, u.u1, u.u2, u.u3) {
            Ok(frame) => {
                self.counts.commands_forwarded += 1;
                self.sent = u;
                self.device(frame, out);
            }
            Err(b) => self.trip_now(TripCause::Limit, b.to_string(), now, out),
        }
    }

    /// A frame from the device's bus at wall time `now`: a valid speed becomes the run's speed
    /// feedback; a tripped state or a speed beyond the limits trips.
    pub fn on_device_frame(
        &mut self,
        id: u32,
        extended: bool,
        payload: &[u8],
        now: f64,
        out: &mut impl FnMut(Out),
    ) {
        match self.dec.read(id, extended, payload) {
            FromDevice::Valid { speed, state, .. } => {
                self.counts.feedback_valid += 1;
                self.last_valid = Some(now);
                if let Some(s) = state {
                    if self.dec.is_tripped(s) && self.phase != Phase::Waiting {
                        self.trip_now(
                            TripCause::DeviceTripped,
                            format!("the device reports state {s}, one its profile calls tripped"),
                            now,
                            out,
                        );
                    }
                }
                if let Some(w) = speed {
                    self.speed = Some(w);
                    if self.phase != Phase::Waiting {
                        let f = self.node.feedback_of(w, now * self.time_scale);
                        self.counts.speed_relayed += 1;
                        out(Out::Rig(f));
                    }
                }
            }
            FromDevice::Other => {}
            FromDevice::Beyond(b) => {
                if self.phase != Phase::Waiting {
                    self.trip_now(
                        TripCause::Limit,
                        format!("the device reports {b}"),
                        now,
                        out,
                    );
                }
            }
            FromDevice::WrongLength | FromDevice::BadChecksum | FromDevice::Repeated => {
                self.counts.feedback_invalid += 1
            }
        }
    }

    /// The time moved on to `now`: the enable sequence's next step or re-send, the device's
    /// silence and the rig's command timeout. Returns a safe-state event of the plant node.
    pub fn tick(
        &mut self,
        now: f64,
        out: &mut impl FnMut(Out),
    ) -> Option<crate::experiment::nodes::NodeEvent> {
        if self.phase == Phase::Waiting {
            return None;
        }
        if let Phase::Enabling { i, until, next } = self.phase {
            if now >= until {
                self.enable_step(i + 1, now, out);
            } else if now >= next {
                let f = self.sequence[i].0;
                self.device(f, out);
                self.phase = Phase::Enabling {
                    i,
                    until,
                    next: next + self.period,
                };
            }
        }
        let silent = self.last_valid.map_or(f64::INFINITY, |t| now - t);
        if silent > self.timeout && self.phase != Phase::Tripped {
            let detail = match self.last_valid {
                Some(_) => format!(
                    "no valid frame from the device for {:.1} ms (timeout {:.1} ms)",
                    silent * 1e3,
                    self.timeout * 1e3
                ),
                None => "the device never sent a valid frame".into(),
            };
            self.trip_now(TripCause::DeviceSilent, detail, now, out);
        }
        // The plant's own supervision (command timeout, babbling) on the run's clock.
        let event = self.node.supervise(now * self.time_scale);
        if event.is_some() && self.phase != Phase::Tripped {
            self.trip_now(
                TripCause::CommandLost,
                "the plant's command timeout or guard put it in its safe state".into(),
                now,
                out,
            );
        }
        event
    }

    /// Ends the run at `now` (its end, the rig's Stop, a signal): the zero-current command and
    /// the disable, unless a trip sent them already.
    pub fn stop(&mut self, cause: TripCause, now: f64, out: &mut impl FnMut(Out)) {
        let detail = match cause {
            TripCause::End => "the run reached its end",
            _ => "stopped",
        };
        self.trip_now(cause, detail.into(), now, out);
    }

    fn trip_now(&mut self, cause: TripCause, detail: String, now: f64, out: &mut impl FnMut(Out)) {
        if self.phase == Phase::Tripped {
            return;
        }
        let was = self.phase;
        self.phase = Phase::Tripped;
        self.sent = MotorInputs::ZERO;
        if was != Phase::Waiting {
            for f in self.enc.trip() {
                self.device(f, out);
            }
        }
        if cause.is_fault() {
            self.node.trip(FaultCode::DeviceTrip);
        }
        if self.trip.is_none() {
            self.trip = Some(Trip {
                cause,
                at_s: now,
                detail,
            });
        }
    }
}

/// The controller's side of a run whose controller is a real device (`rig run --external
/// controller`): on the rig's bus the controller node ([`ControllerNode`]: the E2E check of
/// the feedback, its timeout, status and command frames under the run's identity), with the
/// control law the device's. Each speed feedback the node accepts goes to the device (every
/// `every`-th when the device runs slower); each command of the device, checked against the
/// profile's limits (values and rates), becomes the run's current command, zero while the
/// device does not ask to run. A trip (the device silent or beyond the limits, the node's
/// feedback timeout, a Stop, the run's end) sends the plant one zero-current command and stops
/// relaying: the plant's own command timeout then holds it in its safe state.
#[derive(Debug, Clone)]
pub struct ControllerLink<'p> {
    node: ControllerNode,
    profile: &'p DeviceProfile,
    enc: SpeedEncoder<'p>,
    dec: FeedbackDecoder<'p>,
    timeout: f64,
    every: u64,
    accepted: u64,
    time_scale: f64,
    phase: Phase,
    last_valid: Option<f64>,
    last_command: Option<(f64, DeviceCommand)>,
    sent: ifoc_protocol::CurrentCommand,
    trip: Option<Trip>,
    counts: LinkCounts,
}

impl<'p> ControllerLink<'p> {
    /// The link of `profile`'s device for the controller `setup`, at `time_scale`; `every`:
    /// relay every this many accepted feedback frames.
    pub fn new(
        profile: &'p DeviceProfile,
        setup: &ControllerSetup,
        time_scale: f64,
        every: u64,
    ) -> Result<Self, String> {
        let enc = SpeedEncoder::new(profile)?;
        let timeout = profile.shortest_timeout();
        Ok(ControllerLink {
            node: ControllerNode::new(setup.config.clone(), 0.0),
            profile,
            enc,
            dec: FeedbackDecoder::new(profile),
            timeout,
            every: every.max(1),
            accepted: 0,
            time_scale,
            phase: Phase::Waiting,
            last_valid: None,
            last_command: None,
            sent: ZERO_COMMAND,
            trip: None,
            counts: LinkCounts::default(),
        })
    }

    /// The controller node of the rig's side.
    pub fn node(&self) -> &ControllerNode {
        &self.node
    }

    /// The controller node, for its detections.
    pub fn node_mut(&mut self) -> &mut ControllerNode {
        &mut self.node
    }

    /// The trip, once there was one.
    pub fn trip(&self) -> Option<&Trip> {
        self.trip.as_ref()
    }

    /// What crossed the link (`commands_forwarded`: the device's commands sent on as the run's;
    /// `speed_relayed`: speed frames sent to the device).
    pub fn counts(&self) -> LinkCounts {
        LinkCounts {
            feedback_lost: self.dec.lost,
            ..self.counts
        }
    }

    /// The last command sent on to the plant.
    pub fn sent(&self) -> ifoc_protocol::CurrentCommand {
        self.sent
    }

    /// Whether the device answered with a valid frame yet.
    pub fn answered(&self) -> bool {
        self.last_valid.is_some()
    }

    /// The rig's Start: the node's clock starts, and frames pass both ways.
    pub fn start(&mut self) {
        // The node has seen nothing yet (frames before Start are not given to it): its clock
        // starts at 0 as it is.
        if self.phase == Phase::Waiting {
            self.phase = Phase::Running;
        }
    }

    /// A frame from the rig's bus at wall time `now`: accepted feedback goes to the device.
    pub fn on_rig_frame(&mut self, f: &Frame, now: f64, out: &mut impl FnMut(Out)) {
        if self.phase == Phase::Waiting {
            return;
        }
        if !self.node.on_frame(f, now * self.time_scale) || self.phase != Phase::Running {
            return;
        }
        self.accepted += 1;
        if !(self.accepted - 1).is_multiple_of(self.every) {
            return;
        }
        match self.enc.speed(self.node.speed()) {
            Ok(frame) => {
                self.counts.speed_relayed += 1;
                self.counts.device_frames += 1;
                out(Out::Device(frame));
            }
            Err(b) => self.trip_now(TripCause::Limit, b.to_string(), now, out),
        }
    }

    /// A frame from the device's bus at wall time `now`: a valid command within the limits is
    /// the run's next command.
    pub fn on_device_frame(
        &mut self,
        id: u32,
        extended: bool,
        payload: &[u8],
        now: f64,
        out: &mut impl FnMut(Out),
    ) {
        match self.dec.read(id, extended, payload) {
            FromDevice::Valid { command, .. } => {
                self.counts.feedback_valid += 1;
                self.last_valid = Some(now);
                let Some(c) = command else { return };
                if self.phase != Phase::Running {
                    if self.phase == Phase::Waiting {
                        self.counts.commands_held_back += 1;
                    }
                    return;
                }
                if let Some(b) = self.beyond(&c, now) {
                    self.trip_now(TripCause::Limit, format!("the device asks {b}"), now, out);
                    return;
                }
                self.last_command = Some((now, c));
                let cmd = if c.run {
                    ifoc_protocol::CurrentCommand {
                        slip: c.slip,
                        i_d: c.i_d,
                        i_q: c.i_q,
                    }
                } else {
                    ZERO_COMMAND
                };
                let frame = self.node.command_frame(cmd);
                self.sent = *self.node.last_command();
                self.counts.commands_forwarded += 1;
                out(Out::Rig(frame));
            }
            FromDevice::Other => {}
            FromDevice::Beyond(b) => {
                if self.phase == Phase::Running {
                    self.trip_now(
                        TripCause::Limit,
                        format!("the device reports {b}"),
                        now,
                        out,
                    );
                }
            }
            FromDevice::WrongLength | FromDevice::BadChecksum | FromDevice::Repeated => {
                self.counts.feedback_invalid += 1
            }
        }
    }

    /// The limit a command breaches: its values, or its change since the last one.
    fn beyond(&self, c: &DeviceCommand, now: f64) -> Option<LimitBreach> {
        let l = &self.profile.limits;
        for (quantity, value, limit) in [
            ("slip", c.slip, l.slip),
            ("i_d", c.i_d, l.i_d),
            ("i_q", c.i_q, l.i_q),
        ] {
            if value.is_nan() || value.abs() > limit {
                return Some(LimitBreach {
                    quantity,
                    value,
                    limit,
                });
            }
        }
        let (t0, c0) = self.last_command?;
        let dt = now - t0;
        if dt <= 0.0 {
            return None;
        }
        for (quantity, a, b, limit) in [
            ("i_q_rate", c.i_q, c0.i_q, Some(l.i_q_rate)),
            ("i_d_rate", c.i_d, c0.i_d, l.i_d_rate),
        ] {
            let Some(limit) = limit else { continue };
            let rate = (a - b).abs() / dt;
            if rate > limit {
                return Some(LimitBreach {
                    quantity,
                    value: rate,
                    limit,
                });
            }
        }
        None
    }

    /// The time moved on to `now`: the device's silence and the node's feedback timeout.
    /// Returns the node's safe-stop event.
    pub fn tick(
        &mut self,
        now: f64,
        out: &mut impl FnMut(Out),
    ) -> Option<crate::experiment::nodes::NodeEvent> {
        if self.phase == Phase::Waiting {
            return None;
        }
        let silent = self.last_valid.map_or(f64::INFINITY, |t| now - t);
        if silent > self.timeout && self.phase == Phase::Running {
            let detail = format!(
                "no valid frame from the device for {:.1} ms (timeout {:.1} ms)",
                silent * 1e3,
                self.timeout * 1e3
            );
            self.trip_now(TripCause::DeviceSilent, detail, now, out);
        }
        let event = self.node.supervise(now * self.time_scale);
        if event.is_some() && self.phase == Phase::Running {
            self.trip_now(
                TripCause::CommandLost,
                "the controller's feedback timeout put it in safe stop".into(),
                now,
                out,
            );
        }
        event
    }

    /// Ends the run at `now`: the plant is sent zero current, unless a trip did so.
    pub fn stop(&mut self, cause: TripCause, now: f64, out: &mut impl FnMut(Out)) {
        let detail = match cause {
            TripCause::End => "the run reached its end",
            _ => "stopped",
        };
        self.trip_now(cause, detail.into(), now, out);
    }

    fn trip_now(&mut self, cause: TripCause, detail: String, now: f64, out: &mut impl FnMut(Out)) {
        if self.phase == Phase::Tripped {
            return;
        }
        let was = self.phase;
        self.phase = Phase::Tripped;
        if cause.is_fault() {
            self.node.trip(FaultCode::DeviceTrip);
        }
        if was == Phase::Running {
            // Zero current: the frame of a stopped controller.
            let frame = self.node.command_frame(ZERO_COMMAND);
            self.sent = ZERO_COMMAND;
            out(Out::Rig(frame));
        }
        if self.trip.is_none() {
            self.trip = Some(Trip {
                cause,
                at_s: now,
                detail,
            });
        }
    }
}

const ZERO_COMMAND: ifoc_protocol::CurrentCommand = ifoc_protocol::CurrentCommand {
    slip: 0.0,
    i_d: 0.0,
    i_q: 0.0,
};

/// A device that never sent a valid frame of its profile before the start: the environment
/// lacks it (exit 3), and nothing was sent.
#[derive(Debug)]
pub struct DeviceSilent {
    /// The device's bus.
    pub bus: String,
    /// The profile.
    pub profile: String,
    /// How long it was listened to (s).
    pub within: f64,
}

impl std::fmt::Display for DeviceSilent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the device of profile {} on {} never answered: no valid frame of its profile within {:.1} s; nothing was sent (is it powered, on this bus, at this bitrate?)",
            self.profile, self.bus, self.within
        )
    }
}

impl std::error::Error for DeviceSilent {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::scenario::Scenario;
    use std::path::Path;

    fn profile() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_inverter.toml"),
        )
        .unwrap()
    }

    fn setup() -> PlantSetup {
        let s = Scenario::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml"),
        )
        .unwrap();
        crate::experiment::nodes::resolve(&s).plant
    }

    fn command(run: u32, sender: &mut ifoc_protocol::E2eSender, iq: f64) -> Frame {
        let c = ifoc_protocol::CurrentCommand {
            slip: 1.0,
            i_d: 4.0,
            i_q: iq,
        };
        let mut f = ifoc_protocol::bundled_codec()
            .encode(&ifoc_protocol::Message::CurrentCommand(c))
            .frame;
        let _ = run;
        sender.stamp(&mut f).unwrap();
        f
    }

    fn values(p: &DeviceProfile, f: &DeviceFrame) -> std::collections::HashMap<String, f64> {
        let m = p.dbc.by_id(f.id, f.extended).unwrap();
        m.decode(&f.data)
            .map(|(s, v)| (s.name.clone(), v))
            .collect()
    }

    #[test]
    fn commands_pass_only_after_the_enable_sequence_and_a_stop_sends_zero_then_disable() {
        let p = profile();
        let s = setup();
        let run = s.config.run;
        let mut link = PlantLink::new(&p, &s, 1.0, 1).unwrap();
        let mut sent = Vec::new();
        let mut tx = ifoc_protocol::bundled_codec()
            .sender(ifoc_protocol::MessageKind::CurrentCommand)
            .for_run(run);
        // Before Start nothing goes to the device, whatever the rig's bus carries.
        link.on_rig_frame(&command(run, &mut tx, 2.0), 0.0, &mut |o| sent.push(o));
        link.tick(0.001, &mut |o| sent.push(o));
        assert!(sent.is_empty(), "{sent:?}");
        link.on_device_frame(0, true, &[], 0.0, &mut |_| {});
        link.last_valid = Some(0.0);
        link.start(0.0, &mut |o| sent.push(o));
        // The first enable step, re-sent at the period while held, then the next steps.
        let mut t = 0.0;
        while !link.running() {
            t += 0.0005;
            assert!(t < 1.0);
            // The device answers while it is being enabled, and the controller's commands come
            // (held back: not one reaches the device before the sequence ends).
            link.last_valid = Some(t);
            if ((t * 1e4).round() as u64).is_multiple_of(10) {
                link.on_rig_frame(&command(run, &mut tx, 3.0), t, &mut |o| sent.push(o));
            }
            link.tick(t, &mut |o| sent.push(o));
        }
        let states: Vec<f64> = sent
            .iter()
            .map(|o| values(&p, &o.device())["INV_EnableCmd"])
            .collect();
        assert_eq!(states.first(), Some(&2.0), "Reset first: {states:?}");
        assert!(
            states.contains(&0.0) && states.last() == Some(&1.0),
            "{states:?}"
        );
        // The plant's guard holds the first command of a stream (the device is sent what the
        // plant holds); the next one passes.
        link.on_rig_frame(&command(run, &mut tx, 3.0), t, &mut |o| sent.push(o));
        t += 0.001;
        let before = sent.len();
        link.on_rig_frame(&command(run, &mut tx, 3.0), t, &mut |o| sent.push(o));
        assert_eq!(sent.len(), before + 1);
        let v = values(&p, &sent[before].device());
        assert!((v["INV_IqRef"] - 3.0).abs() < 0.05, "{v:?}");
        assert_eq!(v["INV_EnableCmd"], 1.0);
        link.stop(TripCause::Stopped, t, &mut |o| sent.push(o));
        let zero = values(&p, &sent[before + 1].device());
        let off = values(&p, &sent[before + 2].device());
        assert_eq!((zero["INV_IqRef"], zero["INV_EnableCmd"]), (0.0, 1.0));
        assert_eq!((off["INV_IqRef"], off["INV_EnableCmd"]), (0.0, 0.0));
        // Latched: nothing more.
        link.on_rig_frame(&command(run, &mut tx, 3.0), t, &mut |o| sent.push(o));
        link.stop(TripCause::End, t, &mut |o| sent.push(o));
        assert_eq!(sent.len(), before + 3);
        assert_eq!(link.trip().unwrap().cause, TripCause::Stopped);
    }

    #[test]
    fn a_silent_device_and_a_command_beyond_the_limits_trip_once() {
        let p = profile();
        let s = setup();
        let run = s.config.run;
        for beyond in [false, true] {
            let mut link = PlantLink::new(&p, &s, 1.0, 1).unwrap();
            let mut tx = ifoc_protocol::bundled_codec()
                .sender(ifoc_protocol::MessageKind::CurrentCommand)
                .for_run(run);
            let mut sent = Vec::new();
            link.last_valid = Some(0.0);
            link.start(0.0, &mut |o| sent.push(o));
            link.phase = Phase::Running;
            link.on_rig_frame(&command(run, &mut tx, 1.0), 0.0005, &mut |o| sent.push(o));
            if beyond {
                link.on_rig_frame(&command(run, &mut tx, 1e3), 0.0015, &mut |o| sent.push(o));
                assert_eq!(link.trip().unwrap().cause, TripCause::Limit);
            } else {
                link.on_rig_frame(&command(run, &mut tx, 1.0), 0.001, &mut |o| sent.push(o));
                assert!(link.trip().is_none());
                link.tick(0.0199, &mut |o| sent.push(o));
                assert!(link.trip().is_none(), "within the 20 ms timeout");
                link.tick(0.0201, &mut |o| sent.push(o));
                assert_eq!(link.trip().unwrap().cause, TripCause::DeviceSilent);
            }
            let n = sent.len();
            let last2: Vec<_> = sent[n - 2..]
                .iter()
                .map(|o| values(&p, &o.device())["INV_EnableCmd"])
                .collect();
            assert_eq!(last2, vec![1.0, 0.0]);
            assert_eq!(link.node().status().1, FaultCode::DeviceTrip);
            link.tick(1.0, &mut |o| sent.push(o));
            assert_eq!(sent.len(), n, "a trip is sent once");
        }
    }

    #[test]
    fn every_second_command_passes_when_the_device_runs_at_half_the_rate() {
        let p = profile();
        let s = setup();
        let run = s.config.run;
        let mut link = PlantLink::new(&p, &s, 1.0, 2).unwrap();
        let mut tx = ifoc_protocol::bundled_codec()
            .sender(ifoc_protocol::MessageKind::CurrentCommand)
            .for_run(run);
        let mut sent = Vec::new();
        link.last_valid = Some(0.0);
        link.start(0.0, &mut |_| {});
        link.phase = Phase::Running;
        for k in 0..10 {
            let t = 0.001 * k as f64;
            link.last_valid = Some(t);
            link.on_rig_frame(&command(run, &mut tx, 1.0), t, &mut |o| sent.push(o));
        }
        assert_eq!(sent.len(), 5);
        assert_eq!(link.counts().commands_forwarded, 5);
        assert_eq!(link.counts().commands_held_back, 5);
    }

    fn ecu() -> DeviceProfile {
        DeviceProfile::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/example_ecu.toml"),
        )
        .unwrap()
    }

    /// The ECU's command frame with these references and counter.
    fn ecu_command(p: &DeviceProfile, iq: f64, run: u64, counter: u64) -> DeviceFrame {
        let m = p.dbc.message("ECU_CurrentRef").unwrap();
        let mut data = [0u8; 8];
        m.signal("ECU_Slip")
            .unwrap()
            .encode(10.0, &mut data)
            .unwrap();
        m.signal("ECU_IdRef")
            .unwrap()
            .encode(4.0, &mut data)
            .unwrap();
        m.signal("ECU_IqRef")
            .unwrap()
            .encode(iq, &mut data)
            .unwrap();
        m.signal("ECU_Run").unwrap().put_raw(run, &mut data);
        m.signal("ECU_RefCounter")
            .unwrap()
            .put_raw(counter, &mut data);
        let mut f = DeviceFrame {
            id: m.id,
            extended: true,
            len: 8,
            data,
        };
        f.stamp_checksum(
            crate::experiment::device::profile::ChecksumKind::Crc8J1850.algorithm(),
            &[0x3C],
            7,
        );
        f
    }

    fn feedback(run: u32, tx: &mut ifoc_protocol::E2eSender, w: f64) -> Frame {
        let fb = ifoc_protocol::SpeedFeedback {
            speed: w,
            plant_time: 0.0,
            cmd_echo: 0,
        };
        let mut f = ifoc_protocol::bundled_codec()
            .encode(&ifoc_protocol::Message::SpeedFeedback(fb))
            .frame;
        let _ = run;
        tx.stamp(&mut f).unwrap();
        f
    }

    fn rig_command(f: &Frame) -> ifoc_protocol::CurrentCommand {
        match ifoc_protocol::bundled_codec().decode(f) {
            Ok(ifoc_protocol::Message::CurrentCommand(c)) => c,
            other => panic!("{other:?}"),
        }
    }

    /// A controller device: the plant's feedback goes to it as its speed message, its commands
    /// come back as the run's (zero while it does not ask to run), a command beyond the limits
    /// or its silence trips with one zero-current command to the plant.
    #[test]
    fn a_controller_devices_commands_become_the_runs_and_its_faults_trip_to_zero_current() {
        let p = ecu();
        let s = Scenario::from_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fig4_kappa4_ramp.toml"),
        )
        .unwrap();
        let setup = crate::experiment::nodes::resolve(&s).controller;
        let run = setup.config.run;
        for case in ["limit", "rate", "silent"] {
            let mut link = ControllerLink::new(&p, &setup, 1.0, 1).unwrap();
            let mut tx = ifoc_protocol::bundled_codec()
                .sender(ifoc_protocol::MessageKind::SpeedFeedback)
                .for_run(run);
            let mut out = Vec::new();
            // Before Start: nothing passes either way.
            link.on_rig_frame(&feedback(run, &mut tx, 99.0), 0.0, &mut |o| out.push(o));
            let f = ecu_command(&p, 2.0, 1, 0);
            link.on_device_frame(f.id, true, f.payload(), 0.0, &mut |o| out.push(o));
            assert!(out.is_empty() && link.answered());
            link.start();
            link.on_rig_frame(&feedback(run, &mut tx, 99.0), 0.001, &mut |o| out.push(o));
            let Out::Device(sp) = out[0] else { panic!() };
            let m = p.dbc.message("ECU_Feedback").unwrap();
            let rpm = m.signal("ECU_SpeedRpm").unwrap().decode(&sp.data);
            assert!((rpm - 99.0 * 30.0 / std::f64::consts::PI).abs() < 0.006);
            let f = ecu_command(&p, 2.0, 1, 1);
            link.on_device_frame(f.id, true, f.payload(), 0.002, &mut |o| out.push(o));
            let Out::Rig(c) = out[1] else { panic!() };
            let c = rig_command(&c);
            assert!(
                (c.i_q - 2.0).abs() < 0.01 && (c.i_d - 4.0).abs() < 0.01,
                "{c:?}"
            );
            let f = ecu_command(&p, 2.0, 0, 2);
            link.on_device_frame(f.id, true, f.payload(), 0.003, &mut |o| out.push(o));
            let Out::Rig(c) = out[2] else { panic!() };
            assert_eq!(rig_command(&c).i_q, 0.0, "not running: zero");
            match case {
                "limit" => {
                    let f = ecu_command(&p, 45.0, 1, 3);
                    link.on_device_frame(f.id, true, f.payload(), 0.004, &mut |o| out.push(o));
                    assert_eq!(link.trip().unwrap().cause, TripCause::Limit);
                }
                "rate" => {
                    // 2 A → 30 A in 1 ms: 28 000 A/s, beyond 20 000.
                    let f = ecu_command(&p, 30.0, 1, 3);
                    link.on_device_frame(f.id, true, f.payload(), 0.004, &mut |o| out.push(o));
                    let t = link.trip().unwrap();
                    assert!(t.detail.contains("i_q_rate"), "{t:?}");
                }
                _ => {
                    // The plant's feedback keeps coming (the node's own timeout is 20 ms too).
                    for t in [0.01, 0.02] {
                        link.on_rig_frame(&feedback(run, &mut tx, 99.0), t, &mut |o| out.push(o));
                    }
                    link.tick(0.003 + 0.0199, &mut |o| out.push(o));
                    assert!(link.trip().is_none());
                    link.tick(0.003 + 0.0201, &mut |o| out.push(o));
                    assert_eq!(link.trip().unwrap().cause, TripCause::DeviceSilent);
                }
            }
            let Some(Out::Rig(z)) = out.last() else {
                panic!("{out:?}")
            };
            assert_eq!(rig_command(z).i_q, 0.0);
            assert_eq!(link.node().status().1, FaultCode::DeviceTrip);
            let n = out.len();
            let f = ecu_command(&p, 2.0, 1, 4);
            link.on_device_frame(f.id, true, f.payload(), 0.03, &mut |o| out.push(o));
            link.on_rig_frame(&feedback(run, &mut tx, 99.0), 0.03, &mut |o| out.push(o));
            assert_eq!(out.len(), n, "latched: nothing passes after a trip");
        }
    }

    impl Out {
        fn device(&self) -> DeviceFrame {
            match self {
                Out::Device(f) => *f,
                Out::Rig(_) => panic!("a rig frame"),
            }
        }
    }
}
