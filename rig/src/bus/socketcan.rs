//! Linux SocketCAN: a raw CAN socket on a vcan or real interface (`vcan0`, `can0`), through the
//! `socketcan` crate. Classic frames only on the wire (the message set fits 8 bytes); error
//! frames are enabled and reported as [`BusEvent::ErrorFrame`]. Blocking receive with a timeout
//! suits a real-time thread: it sleeps in `ppoll(2)`, never spins, and its timeout has the
//! kernel timer's resolution (`poll(2)`'s milliseconds would turn a wait for the rest of a
//! 1 ms control period into no wait at all).

use super::{BusEvent, Transport, TransportError};
use ifoc_protocol::Frame;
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
}

enum Sock {
    Classic(CanSocket),
    Fd(CanFdSocket),
}

fn is_errno(e: &std::io::Error, errno: i32) -> bool {
    e.raw_os_error() == Some(errno)
}

const EAFNOSUPPORT: i32 = 97;
const ENODEV: i32 = 19;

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

    /// Waits until a frame can be read, at most `timeout` (ns resolution); false on timeout.
    fn wait_readable(&self, timeout: Duration) -> Result<bool, nix::errno::Errno> {
        use nix::poll::{ppoll, PollFd, PollFlags};
        use std::os::fd::AsFd;
        let fd = match &self.socket {
            Sock::Classic(s) => s.as_fd(),
            Sock::Fd(s) => s.as_fd(),
        };
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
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
            if is_errno(&e, EAFNOSUPPORT) {
                return Err(TransportError::NoCanSupport(e));
            }
        }
        let map = |e: std::io::Error| {
            if is_errno(&e, ENODEV) || e.kind() == std::io::ErrorKind::NotFound {
                TransportError::NoSuchInterface {
                    iface: iface.into(),
                }
            } else if is_errno(&e, EAFNOSUPPORT) {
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

impl Transport for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let f = to_socketcan(frame).ok_or(TransportError::BadFrame {
            id: frame.id,
            len: frame.len,
        })?;
        match &self.socket {
            Sock::Classic(s) => s.write_frame(&f),
            Sock::Fd(s) => s.write_frame(&CanAnyFrame::from(f)),
        }
        .map_err(|source| TransportError::Io {
            iface: self.iface.clone(),
            source,
        })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, TransportError> {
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
                    Err(nix::errno::Errno::EINTR) => continue,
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

/// Creates (`up`) or deletes (`down`) a vcan interface with `ip link`, explaining failures.
pub fn vcan(iface: &str, up: bool) -> anyhow::Result<String> {
    use anyhow::bail;
    let run = |args: &[&str]| std::process::Command::new("ip").args(args).output();
    if up {
        let exists = run(&["link", "show", "dev", iface])
            .map(|o| o.status.success())
            .unwrap_or(false);
        if !exists {
            let out = run(&["link", "add", "dev", iface, "type", "vcan"])
                .map_err(|e| anyhow::anyhow!("cannot run `ip` (package iproute2): {e}"))?;
            if !out.status.success() {
                let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
                if err.contains("Unknown device type") || err.contains("not supported") {
                    bail!("cannot create {iface}: the kernel has no vcan support ({err}). Load it with `modprobe vcan` (package linux-modules of your kernel); on a kernel built without CONFIG_CAN, run the SocketCAN tests through scripts/vm/run.sh");
                }
                if err.contains("Operation not permitted") {
                    bail!("cannot create {iface}: permission denied ({err}). Creating a network interface needs root or CAP_NET_ADMIN: run `sudo rig vcan up {iface}`");
                }
                bail!("cannot create {iface}: ip link add failed: {err}");
            }
        }
        let out = run(&["link", "set", "up", "dev", iface])?;
        if !out.status.success() {
            bail!(
                "cannot bring {iface} up: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(format!(
            "{iface} is up{}",
            if exists { " (it existed)" } else { "" }
        ))
    } else {
        let out = run(&["link", "delete", "dev", iface, "type", "vcan"])
            .map_err(|e| anyhow::anyhow!("cannot run `ip` (package iproute2): {e}"))?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
            if err.contains("Cannot find device") {
                bail!("there is no interface {iface} to delete");
            }
            if err.contains("Operation not permitted") {
                bail!("cannot delete {iface}: permission denied; run `sudo rig vcan down {iface}`");
            }
            bail!("cannot delete {iface}: {err}");
        }
        Ok(format!("{iface} deleted"))
    }
}
