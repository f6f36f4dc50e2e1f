//! Linux SocketCAN: a raw CAN socket on a vcan or real interface (`vcan0`, `can0`), through the
//! `socketcan` crate. Classic frames only on the wire (the message set fits 8 bytes); error
//! frames are enabled and reported as [`BusEvent::ErrorFrame`]. Blocking receive with a timeout
//! suits a real-time thread: it never spins; a zero timeout polls (`ppoll(2)`), any other blocks
//! in `read` under `SO_RCVTIMEO`, at microsecond resolution (`poll(2)`'s milliseconds would turn
//! a wait for the rest of a 1 ms control period into no wait at all); `wait_either` sleeps in
//! `ppoll` over two sockets.

use crate::experiment::bus::{BusEvent, Transport, TransportError};
use ifoc_protocol::Frame;
use nix::errno::Errno;
use socketcan::{
    CanAnyFrame, CanFdSocket, CanFilter, CanFrame, CanSocket, EmbeddedFrame, Id, Socket,
    SocketOptions, StandardId,
};
use std::time::Duration;

/// A raw CAN socket bound to one interface: classic, or CAN FD (which also carries classic
/// frames; the rig sends classic frames on both).
pub struct SocketCanBus {
    iface: String,
    socket: Sock,
    /// The socket's receive timeout (`SO_RCVTIMEO`) as last set.
    rcv_timeout: Option<Duration>,
    /// Room for a received frame's control messages (receive time, drop count), made by
    /// [`SocketCanBus::enable_logging`] and [`SocketCanBus::enable_arrival_times`].
    cmsg: Vec<u8>,
    /// Arrival pacing, once [`SocketCanBus::enable_arrival_times`] has turned it on.
    arrivals: Option<Arrivals>,
}

/// What [`SocketCanBus::deliver_arrived_by`] needs: the cut-off and the one frame read ahead of
/// it.
#[derive(Debug, Default)]
struct Arrivals {
    /// Only frames the kernel received by this time are delivered (CLOCK_REALTIME ns, the
    /// kernel's receive stamps); `None`: everything queued.
    cutoff_ns: Option<i64>,
    /// A frame read past the cut-off, with its receive time: the next one delivered.
    held: Option<(BusEvent, i64)>,
}

enum Sock {
    Classic(CanSocket),
    Fd(CanFdSocket),
}

fn is_errno(e: &std::io::Error, errno: Errno) -> bool {
    e.raw_os_error() == Some(errno as i32)
}

impl SocketCanBus {
    /// Sets the receive timeout a blocking [`Transport::recv`] of `timeout` uses, ahead of time:
    /// a loop that sends and then waits for the answer calls this before sending, so nothing but
    /// the `read` itself lies between the two. A no-op when it is already set.
    pub fn set_recv_timeout(&mut self, timeout: Duration) -> Result<(), TransportError> {
        if self.rcv_timeout == Some(timeout) || timeout < Duration::from_micros(1) {
            return Ok(());
        }
        match &self.socket {
            Sock::Classic(s) => s.set_read_timeout(timeout),
            Sock::Fd(s) => s.set_read_timeout(timeout),
        }
        .map_err(|source| TransportError::Io {
            iface: self.iface.clone(),
            source,
        })?;
        self.rcv_timeout = Some(timeout);
        Ok(())
    }

    /// Waits until a frame can be read on `a` or on `b`, at most `timeout` (ns resolution):
    /// which of the two are readable (both false on timeout). For a loop between two buses,
    /// such as `rig gateway`.
    pub fn wait_either(
        a: &SocketCanBus,
        b: &SocketCanBus,
        timeout: Duration,
    ) -> Result<(bool, bool), TransportError> {
        use nix::poll::{ppoll, PollFd, PollFlags};
        let mut fds = [
            PollFd::new(a.fd(), PollFlags::POLLIN),
            PollFd::new(b.fd(), PollFlags::POLLIN),
        ];
        let ts = nix::sys::time::TimeSpec::from_duration(timeout);
        match ppoll(&mut fds, Some(ts), None) {
            Ok(0) | Err(Errno::EINTR) => Ok((false, false)),
            Ok(_) => {
                let ready = |f: &PollFd| f.revents().is_some_and(|r| !r.is_empty());
                Ok((ready(&fds[0]), ready(&fds[1])))
            }
            Err(e) => Err(io_err(&a.iface)(e)),
        }
    }

    /// As [`SocketCanBus::wait_either`], with any socket as the second (a device's bus).
    pub fn wait_either_fd(
        a: &SocketCanBus,
        b: std::os::fd::BorrowedFd<'_>,
        timeout: Duration,
    ) -> Result<(bool, bool), TransportError> {
        use nix::poll::{ppoll, PollFd, PollFlags};
        let mut fds = [
            PollFd::new(a.fd(), PollFlags::POLLIN),
            PollFd::new(b, PollFlags::POLLIN),
        ];
        let ts = nix::sys::time::TimeSpec::from_duration(timeout);
        match ppoll(&mut fds, Some(ts), None) {
            Ok(0) | Err(Errno::EINTR) => Ok((false, false)),
            Ok(_) => {
                let ready = |f: &PollFd| f.revents().is_some_and(|r| !r.is_empty());
                Ok((ready(&fds[0]), ready(&fds[1])))
            }
            Err(e) => Err(io_err(&a.iface)(e)),
        }
    }

    /// Waits until a frame can be read, at most `timeout` (ns resolution); false on timeout.
    fn wait_readable(&self, timeout: Duration) -> Result<bool, Errno> {
        use nix::poll::{ppoll, PollFd, PollFlags};
        let mut fds = [PollFd::new(self.fd(), PollFlags::POLLIN)];
        let ts = nix::sys::time::TimeSpec::from_duration(timeout);
        Ok(ppoll(&mut fds, Some(ts), None)? > 0)
    }

    /// Opens `iface` with error frames enabled. Distinguishes a kernel without CAN from a missing
    /// interface, and says what to do about each.
    pub fn open(iface: &str) -> Result<Self, TransportError> {
        Self::open_with(iface, false)
    }

    /// Opens `iface` with a CAN FD socket (the interface must have MTU 72, as vcan does); it
    /// receives classic and FD frames. FD frames are not part of the message set and are skipped.
    pub fn open_fd(iface: &str) -> Result<Self, TransportError> {
        Self::open_with(iface, true)
    }

    fn open_with(iface: &str, fd: bool) -> Result<Self, TransportError> {
        // Probe AF_CAN first: on a kernel without CAN the interface lookup would fail first and
        // hide the real cause.
        if let Err(e) = CanSocket::open_iface(0) {
            if is_errno(&e, Errno::EAFNOSUPPORT) {
                return Err(TransportError::NoCanSupport(e));
            }
        }
        let map = |e: std::io::Error| {
            if is_errno(&e, Errno::ENODEV) || e.kind() == std::io::ErrorKind::NotFound {
                TransportError::NoSuchInterface {
                    iface: iface.into(),
                }
            } else if is_errno(&e, Errno::EAFNOSUPPORT) {
                TransportError::NoCanSupport(e)
            } else {
                TransportError::Io {
                    iface: iface.into(),
                    source: e,
                }
            }
        };
        let io = |source| TransportError::Io {
            iface: iface.into(),
            source,
        };
        let socket = if fd {
            let s = CanFdSocket::open(iface).map_err(map)?;
            s.set_error_filter_accept_all().map_err(io)?;
            Sock::Fd(s)
        } else {
            let s = CanSocket::open(iface).map_err(map)?;
            s.set_error_filter_accept_all().map_err(io)?;
            Sock::Classic(s)
        };
        Ok(Self {
            iface: iface.into(),
            socket,
            rcv_timeout: None,
            cmsg: Vec::new(),
            arrivals: None,
        })
    }

    /// Receives only these identifiers (standard ids, exact match; none for an empty list);
    /// error frames still pass.
    pub fn set_filters(&self, ids: &[u32]) -> Result<(), TransportError> {
        let filters: Vec<CanFilter> = ids.iter().map(|&id| CanFilter::new(id, 0x7FF)).collect();
        match &self.socket {
            Sock::Classic(s) => s.set_filters(&filters),
            Sock::Fd(s) => s.set_filters(&filters),
        }
        .map_err(|source| TransportError::Io {
            iface: self.iface.clone(),
            source,
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        use std::os::fd::AsFd;
        match &self.socket {
            Sock::Classic(s) => s.as_fd(),
            Sock::Fd(s) => s.as_fd(),
        }
    }

    /// Sets the socket up for a bus logger that reads in batches: the kernel stamps every frame
    /// as it arrives (`SO_TIMESTAMPNS`) and counts the frames it drops because the receive queue
    /// is full (`SO_RXQ_OVFL`); the queue is asked to hold `queue_bytes` (the kernel may grant
    /// less, up to `net.core.rmem_max`, unless the process has CAP_NET_ADMIN).
    pub fn enable_logging(&mut self, queue_bytes: usize) -> Result<(), TransportError> {
        use nix::sys::socket::{setsockopt, sockopt};
        let fd = self.fd();
        if setsockopt(&fd, sockopt::RcvBufForce, &queue_bytes).is_err() {
            setsockopt(&fd, sockopt::RcvBuf, &queue_bytes).map_err(io_err(&self.iface))?;
        }
        setsockopt(&fd, sockopt::ReceiveTimestampns, &true).map_err(io_err(&self.iface))?;
        setsockopt(&fd, sockopt::RxqOvfl, &1).map_err(io_err(&self.iface))?;
        self.cmsg = nix::cmsg_space!(nix::sys::time::TimeSpec, u32);
        Ok(())
    }

    /// Has the kernel stamp every frame as it arrives (`SO_TIMESTAMPNS`), so that
    /// [`SocketCanBus::deliver_arrived_by`] can hold back what arrived after a moment.
    pub fn enable_arrival_times(&mut self) -> Result<(), TransportError> {
        use nix::sys::socket::{setsockopt, sockopt};
        setsockopt(&self.fd(), sockopt::ReceiveTimestampns, &true).map_err(io_err(&self.iface))?;
        if self.cmsg.is_empty() {
            self.cmsg = nix::cmsg_space!(nix::sys::time::TimeSpec, u32);
        }
        self.arrivals.get_or_insert_with(Arrivals::default);
        Ok(())
    }

    /// From now on, [`Transport::recv`] delivers only frames the kernel had received by
    /// `monotonic_ns` (CLOCK_MONOTONIC, the clock of the real-time loops), without waiting, and
    /// keeps the rest queued, in order; `None` delivers everything again (and waits as asked).
    ///
    /// A node loop that wakes up late runs the steps it missed back to back; with this, each of
    /// them sees the frames that had arrived by its own deadline, as it would have on time,
    /// instead of the first taking everything that queued up meanwhile and the others nothing
    /// (which would look like a receive timeout that never happened on the bus). Needs
    /// [`SocketCanBus::enable_arrival_times`]; a no-op without it.
    pub fn deliver_arrived_by(&mut self, monotonic_ns: Option<i64>) {
        let Some(a) = self.arrivals.as_mut() else {
            return;
        };
        // The kernel stamps with CLOCK_REALTIME: the cut-off is moved onto it, the two clocks'
        // difference read now (so a step of the wall clock meanwhile does no harm).
        a.cutoff_ns = monotonic_ns
            .map(|t| t + (crate::realtime::rt::realtime_ns() - crate::realtime::rt::now_ns()));
    }

    /// [`Transport::recv`] under arrival pacing: `None` to go on as usual.
    fn recv_paced(&mut self) -> Result<Option<Option<BusEvent>>, TransportError> {
        let Some(a) = self.arrivals.as_mut() else {
            return Ok(None);
        };
        let cutoff = a.cutoff_ns;
        if let Some((ev, t)) = a.held {
            if cutoff.is_none_or(|c| t <= c) {
                a.held = None;
                return Ok(Some(Some(ev)));
            }
            return Ok(Some(None));
        }
        let Some(c) = cutoff else {
            return Ok(None);
        };
        match self.try_recv_stamped()? {
            Some(s) if s.t_ns <= c => Ok(Some(Some(s.event))),
            Some(s) => {
                if let Some(a) = self.arrivals.as_mut() {
                    a.held = Some((s.event, s.t_ns));
                }
                Ok(Some(None))
            }
            None => Ok(Some(None)),
        }
    }

    /// The next frame already queued, with the time the kernel received it, without waiting
    /// (`None` when the queue is empty). Needs [`SocketCanBus::enable_logging`]. Remote,
    /// extended and FD frames are skipped, as [`Transport::recv`] does.
    pub fn try_recv_stamped(&mut self) -> Result<Option<Stamped>, TransportError> {
        use nix::sys::socket::{recvmsg, ControlMessageOwned, MsgFlags};
        use std::io::IoSliceMut;
        use std::os::fd::AsRawFd;
        let mut raw = [0u8; 72];
        let fd = self.fd().as_raw_fd();
        loop {
            let (n, t_ns, dropped) = {
                let mut iov = [IoSliceMut::new(&mut raw)];
                let cmsg = (!self.cmsg.is_empty()).then_some(self.cmsg.as_mut_slice());
                let msg = match recvmsg::<()>(fd, &mut iov, cmsg, MsgFlags::MSG_DONTWAIT) {
                    Ok(m) => m,
                    Err(Errno::EAGAIN) => return Ok(None),
                    Err(Errno::EINTR) => continue,
                    Err(e) => return Err(io_err(&self.iface)(e)),
                };
                let mut t_ns = None;
                let mut dropped = None;
                let cmsgs = msg.cmsgs().map_err(io_err(&self.iface))?;
                for c in cmsgs {
                    match c {
                        ControlMessageOwned::ScmTimestampns(ts) => {
                            t_ns = Some(ts.tv_sec() * 1_000_000_000 + ts.tv_nsec())
                        }
                        ControlMessageOwned::RxqOvfl(d) => dropped = Some(d),
                        _ => {}
                    }
                }
                (msg.bytes, t_ns, dropped)
            };
            if let Some(ev) = parse_raw_frame(&raw[..n]) {
                return Ok(Some(Stamped {
                    event: ev,
                    t_ns: t_ns.unwrap_or_else(crate::realtime::rt::realtime_ns),
                    dropped: dropped.map(u64::from),
                }));
            }
        }
    }
}

/// A received frame with the kernel's receive time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamped {
    /// What was received.
    pub event: BusEvent,
    /// When the kernel received it (CLOCK_REALTIME, ns since the epoch).
    pub t_ns: i64,
    /// Frames the kernel dropped on this socket so far because its queue was full. The kernel
    /// puts the count on each frame it queues after a drop (`None` before the first drop), so
    /// drops show on the next frame that gets through.
    pub dropped: Option<u64>,
}

/// Maps a system call's error on `iface` to a [`TransportError`].
fn io_err(iface: &str) -> impl Fn(Errno) -> TransportError + '_ {
    move |e| TransportError::Io {
        iface: iface.to_string(),
        source: e.into(),
    }
}

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// Reads a `struct can_frame` (16 bytes: id in host order, length, three bytes, 8 data bytes) as
/// the rig's frame; `None` for remote and extended frames and for anything that is not a
/// classic frame (an FD frame is 72 bytes).
pub fn parse_raw_frame(raw: &[u8]) -> Option<BusEvent> {
    if raw.len() != 16 {
        return None;
    }
    let id = u32::from_ne_bytes(raw[..4].try_into().ok()?);
    if id & CAN_ERR_FLAG != 0 {
        return Some(BusEvent::ErrorFrame(id & CAN_ERR_MASK));
    }
    if id & (CAN_EFF_FLAG | CAN_RTR_FLAG) != 0 {
        return None;
    }
    let len = usize::from(raw[4]).min(8);
    Frame::from_payload(id & 0x7FF, &raw[8..8 + len]).map(BusEvent::Frame)
}

/// Converts a socketcan frame to the codec's frame (`None` for remote and extended frames).
pub fn from_socketcan(f: &CanFrame) -> Option<BusEvent> {
    match f {
        CanFrame::Data(d) => match d.id() {
            Id::Standard(id) => {
                Frame::from_payload(u32::from(id.as_raw()), d.data()).map(BusEvent::Frame)
            }
            Id::Extended(_) => None,
        },
        CanFrame::Error(e) => Some(BusEvent::ErrorFrame(e.error_bits())),
        CanFrame::Remote(_) => None,
    }
}

/// Converts the codec's frame to a socketcan frame.
pub fn to_socketcan(f: &Frame) -> Option<CanFrame> {
    let id = StandardId::new(u16::try_from(f.id).ok()?)?;
    if f.len > 8 {
        return None;
    }
    CanFrame::new(id, f.payload())
}

impl SocketCanBus {
    /// Writes an error frame of class `class` (`CAN_ERR_*`) with a bit-stuffing protocol error
    /// (`CAN_ERR_PROT_STUFF` in byte 2), as can-utils' `canerrsim` does. A virtual CAN carries
    /// it to every socket that accepts error frames; a real interface's driver transmits no
    /// such thing, so the rig refuses error-frame faults there (see `rig gateway`).
    pub fn send_error_frame(&mut self, class: u32) -> Result<(), TransportError> {
        let mut data = [0u8; 8];
        data[2] = 0x04;
        let e = socketcan::CanErrorFrame::new_error(class & CAN_ERR_MASK, &data).map_err(|e| {
            TransportError::Io {
                iface: self.iface.clone(),
                source: std::io::Error::other(format!("error frame: {e}")),
            }
        })?;
        let f = CanFrame::Error(e);
        self.write(f)
    }

    /// Writes one classic frame (data or error) on either kind of socket.
    fn write(&self, f: CanFrame) -> Result<(), TransportError> {
        match &self.socket {
            Sock::Classic(s) => s.write_frame(&f),
            Sock::Fd(s) => s.write_frame(&CanAnyFrame::from(f)),
        }
        .map_err(|source| TransportError::Io {
            iface: self.iface.clone(),
            source,
        })
    }

    /// Whether the interface is virtual (vcan, vxcan: no device behind it in sysfs).
    pub fn is_virtual(&self) -> bool {
        is_virtual(&self.iface)
    }
}

/// Whether `iface` is a virtual CAN interface: sysfs shows no device behind it (a vcan or
/// vxcan; a real controller, USB or PCI or SPI, has one).
pub fn is_virtual(iface: &str) -> bool {
    let net = std::path::Path::new("/sys/class/net").join(iface);
    net.exists() && !net.join("device").exists()
}

impl Transport for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let f = to_socketcan(frame).ok_or(TransportError::BadFrame {
            id: frame.id,
            len: frame.len,
        })?;
        self.write(f)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, TransportError> {
        if let Some(paced) = self.recv_paced()? {
            return Ok(paced);
        }
        // A zero timeout polls; any other blocks in `read` under SO_RCVTIMEO (µs resolution),
        // one system call per frame, as a plain blocking socket would.
        // Below 1 µs SO_RCVTIMEO would round to 0, which means no timeout at all: poll instead.
        let poll = timeout < Duration::from_micros(1);
        if !poll {
            self.set_recv_timeout(timeout)?;
        }
        loop {
            if poll {
                match self.wait_readable(timeout) {
                    Ok(true) => {}
                    Ok(false) => return Ok(None),
                    Err(Errno::EINTR) => continue,
                    Err(e) => {
                        return Err(TransportError::Io {
                            iface: self.iface.clone(),
                            source: e.into(),
                        })
                    }
                }
            }
            // `None`: an FD frame, not part of the message set.
            let got: std::io::Result<Option<CanFrame>> = match &self.socket {
                Sock::Classic(s) => s.read_frame().map(Some),
                Sock::Fd(s) => s.read_frame().map(|f| match f {
                    CanAnyFrame::Normal(d) => Some(CanFrame::Data(d)),
                    CanAnyFrame::Error(e) => Some(CanFrame::Error(e)),
                    CanAnyFrame::Remote(r) => Some(CanFrame::Remote(r)),
                    CanAnyFrame::Fd(_) => None,
                }),
            };
            match got {
                // Remote, extended and FD frames are not part of the message set: skip them.
                Ok(Some(f)) => match from_socketcan(&f) {
                    Some(ev) => return Ok(Some(ev)),
                    None => continue,
                },
                Ok(None) => continue,
                Err(e)
                    if e.kind() == std::io::ErrorKind::TimedOut
                        || e.kind() == std::io::ErrorKind::WouldBlock =>
                {
                    return Ok(None)
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(source) => {
                    return Err(TransportError::Io {
                        iface: self.iface.clone(),
                        source,
                    })
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(id: u32, data: &[u8]) -> [u8; 16] {
        let mut b = [0u8; 16];
        b[..4].copy_from_slice(&id.to_ne_bytes());
        b[4] = data.len() as u8;
        b[8..8 + data.len()].copy_from_slice(data);
        b
    }

    #[test]
    fn a_raw_classic_frame_reads_as_the_socketcan_crate_reads_it() {
        for (id, data) in [
            (0x100u32, &[1u8, 2, 3, 4, 5, 6, 7, 8][..]),
            (0x7FF, &[0xAA][..]),
            (0x000, &[][..]),
        ] {
            let ours = parse_raw_frame(&raw(id, data));
            let f = CanFrame::new(StandardId::new(id as u16).unwrap(), data).unwrap();
            assert_eq!(ours, from_socketcan(&f), "id {id:#x}");
            let Some(BusEvent::Frame(fr)) = ours else {
                panic!("not a frame")
            };
            assert_eq!((fr.id, fr.payload()), (id, data));
        }
    }

    #[test]
    fn error_remote_extended_and_fd_frames_are_told_apart() {
        let err = 0x2000_0000u32 | 0x04;
        assert_eq!(
            parse_raw_frame(&raw(err, &[0; 8])),
            Some(BusEvent::ErrorFrame(0x04))
        );
        assert_eq!(parse_raw_frame(&raw(0x4000_0100, &[])), None, "remote");
        assert_eq!(parse_raw_frame(&raw(0x8000_0100, &[1])), None, "extended");
        assert_eq!(parse_raw_frame(&[0u8; 72]), None, "FD");
        // A length beyond 8 is the kernel's to prevent; it is clamped, never read past.
        let mut b = raw(0x101, &[9; 8]);
        b[4] = 15;
        let Some(BusEvent::Frame(f)) = parse_raw_frame(&b) else {
            panic!("not a frame")
        };
        assert_eq!(f.payload(), &[9; 8]);
    }
}
