//! The in-process bus: a broadcast medium between endpoints of one process, on a clock the
//! caller sets (simulated time). Faults of the scenario — dropped, delayed, corrupted or repeated
//! frames, the bus going silent — are applied as frames are sent, by the one fault model of
//! every mode ([`crate::faults::FaultModel`]).
//!
//! Like CAN, a frame one endpoint sends reaches every other endpoint, not the sender itself.

use super::{BusEvent, Transport, TransportError};
use crate::faults::{FaultModel, Verdict};
use crate::scenario::Fault;
use ifoc_protocol::Frame;
use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

pub use crate::faults::BusCounters;

struct Core {
    now: f64,
    faults: FaultModel,
    queues: Vec<VecDeque<(f64, Frame)>>,
    /// Frames waiting in each queue, readable without borrowing the core (polled every step).
    pending: Vec<Rc<Cell<usize>>>,
}

/// The bus itself: set its clock, make endpoints, read its counters.
#[derive(Clone)]
pub struct InProcessBus {
    core: Rc<RefCell<Core>>,
}

/// One node's connection to an [`InProcessBus`].
pub struct Endpoint {
    core: Rc<RefCell<Core>>,
    index: usize,
    pending: Rc<Cell<usize>>,
}

impl InProcessBus {
    /// A bus that applies `faults` (only their bus-level kinds; `kill_process` is not a bus
    /// fault), through the one [`FaultModel`] every mode uses.
    pub fn new(faults: &[Fault]) -> Self {
        Self {
            core: Rc::new(RefCell::new(Core {
                now: 0.0,
                faults: FaultModel::new(faults),
                queues: Vec::new(),
                pending: Vec::new(),
            })),
        }
    }

    /// A new endpoint.
    pub fn endpoint(&self) -> Endpoint {
        let mut c = self.core.borrow_mut();
        c.queues.push(VecDeque::with_capacity(64));
        let pending = Rc::new(Cell::new(0));
        c.pending.push(Rc::clone(&pending));
        Endpoint {
            core: Rc::clone(&self.core),
            index: c.queues.len() - 1,
            pending,
        }
    }

    /// Sets the bus clock (s): frames are sent at this time and delivered once due.
    pub fn set_time(&self, t: f64) {
        self.core.borrow_mut().now = t;
    }

    /// The counters so far.
    pub fn counters(&self) -> BusCounters {
        self.core.borrow().faults.counters()
    }
}

impl Core {
    fn send_from(&mut self, from: usize, frame: &Frame) {
        let (release, out) = match self.faults.apply(self.now, frame) {
            Verdict::Drop => return,
            Verdict::Deliver { at, frame } => (at, frame),
        };
        for (i, q) in self.queues.iter_mut().enumerate() {
            if i == from {
                continue;
            }
            // Ordered by release time, stable for equal times (almost always: at the back).
            if q.back().is_none_or(|(t, _)| *t <= release) {
                q.push_back((release, out));
            } else {
                let pos = q
                    .iter()
                    .rposition(|(t, _)| *t <= release)
                    .map_or(0, |p| p + 1);
                q.insert(pos, (release, out));
            }
            self.pending[i].set(q.len());
        }
    }
}

impl Endpoint {
    /// Takes the next frame already due at the bus clock, if any.
    pub fn poll(&mut self) -> Option<Frame> {
        if self.pending.get() == 0 {
            return None;
        }
        let mut c = self.core.borrow_mut();
        let now = c.now;
        let q = &mut c.queues[self.index];
        let f = match q.front() {
            Some((t, _)) if *t <= now + 1e-12 => q.pop_front().map(|(_, f)| f),
            _ => None,
        };
        self.pending.set(q.len());
        f
    }
}

impl Transport for Endpoint {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        if frame.len > 8 {
            return Err(TransportError::BadFrame {
                id: frame.id,
                len: frame.len,
            });
        }
        self.core.borrow_mut().send_from(self.index, frame);
        Ok(())
    }

    /// Simulated time does not pass while waiting: only frames already due are returned.
    fn recv(&mut self, _timeout: Duration) -> Result<Option<BusEvent>, TransportError> {
        Ok(self.poll().map(BusEvent::Frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::FaultKind;

    fn frame(id: u32, b: u8) -> Frame {
        Frame::new(id, [b; 8])
    }

    #[test]
    fn frames_reach_every_other_endpoint_in_order() {
        let bus = InProcessBus::new(&[]);
        let (mut a, mut b, mut c) = (bus.endpoint(), bus.endpoint(), bus.endpoint());
        a.send(&frame(0x100, 1)).unwrap();
        a.send(&frame(0x100, 2)).unwrap();
        assert_eq!(a.poll(), None, "no loopback to the sender");
        assert_eq!(b.poll().unwrap().data[0], 1);
        assert_eq!(b.poll().unwrap().data[0], 2);
        assert_eq!(
            c.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(frame(0x100, 1)))
        );
        assert_eq!(bus.counters().sent, 2);
    }

    #[test]
    fn faults_apply_within_their_window() {
        let faults = vec![
            Fault {
                kind: FaultKind::DropFrames,
                target: Some("command".into()),
                at: 1.0,
                duration: Some(0.5),
                delay: None,
            },
            Fault {
                kind: FaultKind::DelayFrames,
                target: Some("feedback".into()),
                at: 2.0,
                duration: Some(1.0),
                delay: Some(0.25),
            },
        ];
        let bus = InProcessBus::new(&faults);
        let (mut a, mut b) = (bus.endpoint(), bus.endpoint());
        bus.set_time(1.2);
        a.send(&frame(0x100, 1)).unwrap();
        a.send(&frame(0x101, 2)).unwrap();
        assert_eq!(
            b.poll().unwrap().id,
            0x101,
            "the command was dropped, feedback passed"
        );
        bus.set_time(2.0);
        a.send(&frame(0x101, 3)).unwrap();
        assert_eq!(b.poll(), None, "delayed");
        bus.set_time(2.25);
        assert_eq!(b.poll().unwrap().data[0], 3);
        bus.set_time(1.6);
        a.send(&frame(0x100, 4)).unwrap();
        assert_eq!(
            b.poll().unwrap().data[0],
            4,
            "after the window commands pass again"
        );
        assert_eq!(
            bus.counters(),
            BusCounters {
                sent: 4,
                dropped: 1,
                corrupted: 0,
                delayed: 1
            }
        );
    }
}
