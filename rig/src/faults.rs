//! The fault model: what the scenario's bus faults do to each frame, as a pure function of the
//! run's time and the frame. The in-process bus ([`crate::bus::inproc`]) and `rig gateway`
//! ([`crate::gateway`]) both put every frame through one [`FaultModel`], so the same fault gives
//! the same frames in every mode.
//!
//! A fault acts on frames sent in `[at, at + duration)`; its `target` is a message
//! (`command`, `feedback`, `status`) or, for `bus_off`, everything. `kill_process` is not a bus
//! fault: the rig carries it out.

use crate::scenario::{Fault, FaultKind};
use ifoc_protocol::{Codec, Frame, MessageKind};
use serde::{Deserialize, Serialize};

/// What the faults did to the traffic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct BusCounters {
    /// Frames offered to the bus.
    pub sent: u64,
    /// Frames dropped by a fault.
    pub dropped: u64,
    /// Frames altered by a fault (CRC corrupted, or replaced by the previous frame).
    pub corrupted: u64,
    /// Frames delayed by a fault.
    pub delayed: u64,
}

/// What becomes of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Not delivered.
    Drop,
    /// Delivered at `at` (s, run time; the send time unless delayed), as `frame`.
    Deliver {
        /// When.
        at: f64,
        /// What (the frame sent, or what a fault made of it).
        frame: Frame,
    },
}

/// Whether a scenario fault acts on the bus (everything but `kill_process`).
pub fn is_bus_fault(f: &Fault) -> bool {
    f.kind != FaultKind::KillProcess
}

/// The scenario's bus faults, applied frame by frame.
#[derive(Debug, Clone)]
pub struct FaultModel {
    faults: Vec<Fault>,
    codec: Codec,
    /// The frame of each of command and feedback sent last outside a `repeat_counter` window.
    last: [Option<Frame>; 2],
    counters: BusCounters,
}

impl FaultModel {
    /// The model of `faults` (their bus kinds; a `kill_process` is ignored here).
    pub fn new(faults: &[Fault]) -> Self {
        FaultModel {
            faults: faults.iter().filter(|f| is_bus_fault(f)).cloned().collect(),
            codec: crate::nodes::codec().clone(),
            last: [None; 2],
            counters: BusCounters::default(),
        }
    }

    /// Whether any bus fault is configured.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// What happens to `frame`, sent at run time `now` (s).
    pub fn apply(&mut self, now: f64, frame: &Frame) -> Verdict {
        self.counters.sent += 1;
        let (slot, target) = match self.codec.kind_of(frame.id) {
            Some(MessageKind::CurrentCommand) => (Some(0), "command"),
            Some(MessageKind::SpeedFeedback) => (Some(1), "feedback"),
            _ => (None, "status"),
        };
        let mut out = *frame;
        let mut at = now;
        let mut repeating = false;
        for f in &self.faults {
            if !(now >= f.at && now < f.at + f.duration.unwrap_or(0.0)) {
                continue;
            }
            let hits = f.target.as_deref().is_none_or(|t| t == target);
            match f.kind {
                FaultKind::BusOff => {
                    self.counters.dropped += 1;
                    return Verdict::Drop;
                }
                FaultKind::DropFrames if hits => {
                    self.counters.dropped += 1;
                    return Verdict::Drop;
                }
                FaultKind::CorruptCrc if hits => {
                    out.data[7] ^= 0x5A;
                    self.counters.corrupted += 1;
                }
                FaultKind::RepeatCounter if hits => {
                    // The frame from before the window again: valid CRC, the same alive counter.
                    if let Some(prev) = slot.and_then(|s| self.last[s]) {
                        out = prev;
                        repeating = true;
                        self.counters.corrupted += 1;
                    }
                }
                FaultKind::DelayFrames if hits => {
                    at = now + f.delay.unwrap_or(0.0);
                    self.counters.delayed += 1;
                }
                _ => {}
            }
        }
        if let (Some(s), false) = (slot, repeating) {
            self.last[s] = Some(*frame);
        }
        Verdict::Deliver { at, frame: out }
    }

    /// The counters so far.
    pub fn counters(&self) -> BusCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fault(kind: FaultKind, target: Option<&str>, at: f64, duration: f64) -> Fault {
        Fault {
            kind,
            target: target.map(String::from),
            at,
            duration: Some(duration),
            delay: (kind == FaultKind::DelayFrames).then_some(0.25),
        }
    }

    #[test]
    fn each_kind_acts_on_its_target_inside_its_window_only() {
        let c = crate::nodes::codec();
        let cmd = Frame::new(c.id(MessageKind::CurrentCommand), [1; 8]);
        let fb = Frame::new(c.id(MessageKind::SpeedFeedback), [2; 8]);
        let mut m = FaultModel::new(&[
            fault(FaultKind::DropFrames, Some("command"), 1.0, 0.5),
            fault(FaultKind::CorruptCrc, Some("feedback"), 2.0, 0.5),
            fault(FaultKind::DelayFrames, Some("command"), 3.0, 0.5),
            fault(FaultKind::RepeatCounter, Some("feedback"), 4.0, 0.5),
            fault(FaultKind::BusOff, None, 5.0, 0.5),
            Fault {
                kind: FaultKind::KillProcess,
                target: Some("plant".into()),
                at: 0.0,
                duration: None,
                delay: None,
            },
        ]);
        let deliver = |at: f64, frame: Frame| Verdict::Deliver { at, frame };
        assert_eq!(
            m.apply(0.5, &cmd),
            deliver(0.5, cmd),
            "a kill is no bus fault"
        );
        assert_eq!(m.apply(1.0, &cmd), Verdict::Drop);
        assert_eq!(m.apply(1.2, &fb), deliver(1.2, fb), "not its target");
        assert_eq!(
            m.apply(1.5, &cmd),
            deliver(1.5, cmd),
            "the window is half-open"
        );
        let mut bad = fb;
        bad.data[7] ^= 0x5A;
        assert_eq!(m.apply(2.1, &fb), deliver(2.1, bad));
        assert_eq!(m.apply(3.0, &cmd), deliver(3.25, cmd));
        let fb_new = Frame::new(fb.id, [3; 8]);
        assert_eq!(m.apply(3.9, &fb), deliver(3.9, fb));
        assert_eq!(
            m.apply(4.1, &fb_new),
            deliver(4.1, fb),
            "the frame from before the window"
        );
        assert_eq!(m.apply(4.6, &fb_new), deliver(4.6, fb_new));
        assert_eq!(m.apply(5.2, &fb), Verdict::Drop);
        assert_eq!(m.apply(5.2, &cmd), Verdict::Drop);
        assert_eq!(
            m.counters(),
            BusCounters {
                sent: 11,
                dropped: 3,
                corrupted: 2,
                delayed: 1
            }
        );
    }
}
