//! The in-process bus: a broadcast medium between endpoints of one process, on a clock the
//! caller sets (simulated time). The scenario's bus faults are applied as frames are sent, and
//! what they inject (a babbling node, error frames) goes on the bus as its time comes, by the
//! one fault model of every mode ([`crate::experiment::faults::FaultModel`]); with a bitrate, every frame
//! then crosses the wire model of every mode ([`crate::experiment::wire::Wire`]: stuffed length,
//! arbitration, queueing).
//!
//! Like CAN, a frame one endpoint sends reaches every other endpoint, not the sender itself.

use super::{BusEvent, Transport, TransportError};
use crate::experiment::faults::{FaultModel, Injection, Verdict, ERROR_FRAME_CLASS};
use crate::experiment::scenario::Fault;
use crate::experiment::wire::{Wire, WireItem};

use ifoc_protocol::Frame;
use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

pub use crate::experiment::faults::BusCounters;

/// The sender index of what the faults put on the bus (a babbling node, error frames): it
/// reaches every endpoint.
const NOBODY: usize = usize::MAX;

struct Core {
    now: f64,
    faults: FaultModel,
    /// The wire model, with a bitrate.
    wire: Option<Wire>,
    /// Frames a fault delays, until they reach the wire: (time, sender, what), in time order.
    late: VecDeque<(f64, usize, BusEvent)>,
    queues: Vec<VecDeque<(f64, BusEvent)>>,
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
    /// fault) through the one [`FaultModel`] every mode uses, under run identity `run`, on a
    /// wire of `bitrate` bit/s ([`Wire`]; none: frames pass at once).
    pub fn new(faults: &[Fault], run: u32, bitrate: Option<u32>) -> Self {
        Self {
            core: Rc::new(RefCell::new(Core {
                now: 0.0,
                faults: FaultModel::new(faults, run),
                wire: bitrate.map(|b| crate::experiment::wire::node_wire(b, NOBODY)),
                late: VecDeque::with_capacity(64),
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

    /// Sets the bus clock (s): frames are sent at this time and delivered once due; what the
    /// faults inject until then goes on the bus.
    #[inline]
    pub fn set_time(&self, t: f64) {
        let mut c = self.core.borrow_mut();
        c.now = t;
        c.advance(t);
    }

    /// The counters so far.
    pub fn counters(&self) -> BusCounters {
        self.core.borrow().faults.counters()
    }

    /// The wire model's figures (delays, load), with a bitrate.
    pub fn wire_stats(&self) -> Option<crate::experiment::wire::WireStats> {
        self.core.borrow().wire.as_ref().map(|w| w.stats())
    }
}

impl Core {
    fn send_from(&mut self, from: usize, frame: &Frame) {
        let now = self.now;
        // What the faults inject before this frame goes first.
        self.advance(now);
        match self.faults.apply(now, frame) {
            Verdict::Drop => {}
            Verdict::Deliver { at, frame } if at <= now => {
                self.put_on_wire(at, from, BusEvent::Frame(frame));
                self.advance(now);
            }
            Verdict::Deliver { at, frame } => {
                let pos = self
                    .late
                    .iter()
                    .rposition(|(t, _, _)| *t <= at)
                    .map_or(0, |p| p + 1);
                self.late.insert(pos, (at, from, BusEvent::Frame(frame)));
            }
        }
    }

    /// Puts on the wire (or, without one, into the receivers' queues) everything due by `now`:
    /// the faults' injections and the delayed frames, in time order, the wire advanced to each
    /// one's time before it is offered (so a babbler's next frame meets the bus as it is then);
    /// then moves what the wire delivers by `now` into the queues.
    #[inline]
    fn advance(&mut self, now: f64) {
        // Called at every plant step and around every frame: without a wire, a delayed frame
        // or an injecting fault there is nothing to do.
        if self.wire.is_none() && self.late.is_empty() && self.faults.next_injection().is_none() {
            return;
        }
        self.advance_busy(now);
    }

    /// [`Core::advance`] when something may be due.
    fn advance_busy(&mut self, now: f64) {
        loop {
            let inj = self.faults.next_injection().filter(|&t| t <= now);
            let late = self.late.front().map(|(t, _, _)| *t).filter(|&t| t <= now);
            let (t, from, ev) = match (inj, late) {
                (Some(ti), l) if l.is_none_or(|l| ti <= l) => {
                    let Some((t, what)) = self.faults.take_injection(now) else {
                        break;
                    };
                    let ev = match what {
                        Injection::Frame(f) => BusEvent::Frame(f),
                        Injection::ErrorFrame => BusEvent::ErrorFrame(ERROR_FRAME_CLASS),
                    };
                    (t, NOBODY, ev)
                }
                (_, Some(_)) => self.late.pop_front().expect("a late frame"),
                _ => break,
            };
            self.wire_until(t);
            self.put_on_wire(t, from, ev);
        }
        self.wire_until(now);
    }

    /// Advances the wire to `t`, moving what it delivers by then into the queues.
    fn wire_until(&mut self, t: f64) {
        if let Some(w) = self.wire.as_mut() {
            while let Some(d) = w.pop_due(t) {
                let ev = match d.what {
                    WireItem::Frame(f) => BusEvent::Frame(f),
                    WireItem::ErrorFrame => BusEvent::ErrorFrame(ERROR_FRAME_CLASS),
                };
                Self::deliver(&mut self.queues, &self.pending, d.at, d.from, ev);
            }
        }
    }

    /// One frame or error frame offered to the medium at `t` by `from`.
    fn put_on_wire(&mut self, t: f64, from: usize, ev: BusEvent) {
        match (self.wire.as_mut(), ev) {
            (Some(w), BusEvent::Frame(f)) => w.offer(t, from, f),
            (Some(w), BusEvent::ErrorFrame(_)) => w.offer_error_frame(t),
            (None, ev) => Self::deliver(&mut self.queues, &self.pending, t, from, ev),
        }
    }

    fn deliver(
        queues: &mut [VecDeque<(f64, BusEvent)>],
        pending: &[Rc<Cell<usize>>],
        release: f64,
        from: usize,
        ev: BusEvent,
    ) {
        for (i, q) in queues.iter_mut().enumerate() {
            if i == from {
                continue;
            }
            // Ordered by release time, stable for equal times (almost always: at the back).
            if q.back().is_none_or(|(t, _)| *t <= release) {
                q.push_back((release, ev));
            } else {
                let pos = q
                    .iter()
                    .rposition(|(t, _)| *t <= release)
                    .map_or(0, |p| p + 1);
                q.insert(pos, (release, ev));
            }
            pending[i].set(q.len());
        }
    }
}

impl Endpoint {
    /// Takes the next frame or error frame already due at the bus clock, if any.
    #[inline]
    pub fn poll(&mut self) -> Option<BusEvent> {
        self.poll_timed().map(|(_, ev)| ev)
    }

    /// The same, with the time it reached this endpoint (s): what a monitor on a real bus reads
    /// as the kernel's receive stamp.
    #[inline]
    pub fn poll_timed(&mut self) -> Option<(f64, BusEvent)> {
        if self.pending.get() == 0 {
            return None;
        }
        self.pop_due()
    }

    fn pop_due(&mut self) -> Option<(f64, BusEvent)> {
        let mut c = self.core.borrow_mut();
        let now = c.now;
        let q = &mut c.queues[self.index];
        let f = match q.front() {
            Some((t, _)) if *t <= now + 1e-12 => q.pop_front(),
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
    #[inline]
    fn recv(&mut self, _timeout: Duration) -> Result<Option<BusEvent>, TransportError> {
        Ok(self.poll())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::scenario::FaultKind;

    fn frame(id: u32, b: u8) -> Frame {
        Frame::new(id, [b; 8])
    }

    fn frame_of(ev: Option<BusEvent>) -> Frame {
        match ev {
            Some(BusEvent::Frame(f)) => f,
            e => panic!("not a frame: {e:?}"),
        }
    }

    #[test]
    fn with_a_bitrate_frames_arrive_when_the_wire_delivers_them_and_injections_reach_everyone() {
        let faults = [
            Fault {
                id: Some(0),
                rate: Some(100_000.0),
                ..Fault::new(FaultKind::Babbling, None, 1.0, Some(0.01))
            },
            Fault {
                rate: Some(1000.0),
                ..Fault::new(FaultKind::ErrorFrames, None, 2.0, Some(0.001))
            },
        ];
        let bus = InProcessBus::new(&faults, 0, Some(500_000));
        let (mut a, mut b) = (bus.endpoint(), bus.endpoint());
        let f = frame(0x101, 7);
        let due = crate::experiment::wire::frame_bits(&f) - crate::experiment::wire::IFS_BITS;
        let due = f64::from(due) / 500e3;
        bus.set_time(0.5);
        a.send(&f).unwrap();
        bus.set_time(0.5 + due * 0.99);
        assert_eq!(b.poll(), None, "still on the wire");
        bus.set_time(0.5 + due);
        assert_eq!(frame_of(b.poll()), f);
        // During the flood at id 0 (faster than the bus), a frame at 0x101 waits until it ends.
        bus.set_time(1.001);
        a.send(&f).unwrap();
        let mut flood = 0;
        let mut got_at = None;
        let mut t = 1.001;
        while t < 1.1 && got_at.is_none() {
            t += 1e-5;
            bus.set_time(t);
            while let Some(ev) = b.poll() {
                match ev {
                    BusEvent::Frame(g) if g.id == 0 => flood += 1,
                    BusEvent::Frame(_) => got_at = Some(t),
                    e => panic!("{e:?}"),
                }
            }
            while a.poll().is_some() {}
        }
        let got_at = got_at.expect("the frame came after the flood");
        assert!(got_at >= 1.01, "it waited for the flood's end: {got_at}");
        assert!(got_at < 1.011 + 1e-3, "and went out right after: {got_at}");
        assert!(flood > 30, "the flood filled the bus: {flood}");
        // An error frame reaches both endpoints.
        bus.set_time(2.01);
        let is_err = |e: Option<BusEvent>| matches!(e, Some(BusEvent::ErrorFrame(_)));
        assert!(is_err(a.poll()) && is_err(b.poll()));
        let w = bus.wire_stats().unwrap();
        assert!(w.load(1.0) > 0.009, "{}", w.load(1.0));
    }

    #[test]
    fn frames_reach_every_other_endpoint_in_order() {
        let bus = InProcessBus::new(&[], 0, None);
        let (mut a, mut b, mut c) = (bus.endpoint(), bus.endpoint(), bus.endpoint());
        a.send(&frame(0x100, 1)).unwrap();
        a.send(&frame(0x100, 2)).unwrap();
        assert_eq!(a.poll(), None, "no loopback to the sender");
        assert_eq!(frame_of(b.poll()).data[0], 1);
        assert_eq!(frame_of(b.poll()).data[0], 2);
        assert_eq!(
            c.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(frame(0x100, 1)))
        );
        assert_eq!(bus.counters().sent, 2);
    }

    #[test]
    fn faults_apply_within_their_window() {
        let faults = vec![
            Fault::new(FaultKind::DropFrames, Some("command"), 1.0, Some(0.5)),
            Fault {
                delay: Some(0.25),
                ..Fault::new(FaultKind::DelayFrames, Some("feedback"), 2.0, Some(1.0))
            },
        ];
        let bus = InProcessBus::new(&faults, 0, None);
        let (mut a, mut b) = (bus.endpoint(), bus.endpoint());
        bus.set_time(1.2);
        a.send(&frame(0x100, 1)).unwrap();
        a.send(&frame(0x101, 2)).unwrap();
        assert_eq!(
            frame_of(b.poll()).id,
            0x101,
            "the command was dropped, feedback passed"
        );
        bus.set_time(2.0);
        a.send(&frame(0x101, 3)).unwrap();
        assert_eq!(b.poll(), None, "delayed");
        bus.set_time(2.25);
        assert_eq!(frame_of(b.poll()).data[0], 3);
        bus.set_time(1.6);
        a.send(&frame(0x100, 4)).unwrap();
        assert_eq!(
            frame_of(b.poll()).data[0],
            4,
            "after the window commands pass again"
        );
        assert_eq!(
            bus.counters(),
            BusCounters {
                sent: 4,
                dropped: 1,
                delayed: 1,
                ..BusCounters::default()
            }
        );
    }
}
