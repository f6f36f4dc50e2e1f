//! vcan interfaces over rtnetlink: what `rig vcan up|down` does, as `ip link add dev IFACE type
//! vcan`, `ip link set up dev IFACE` and `ip link delete dev IFACE` do, with no `ip` to run and
//! no English stderr to read. Every failure keeps the kernel's errno, which names the cause.

use neli::consts::nl::NlmF;
use neli::consts::rtnl::{Ifla, IflaInfo, RtAddrFamily, Rtm};
use neli::consts::socket::NlFamily;
use neli::err::RouterError;
use neli::nl::NlPayload;
use neli::router::synchronous::NlRouter;
use neli::rtnl::{Ifinfomsg, IfinfomsgBuilder, RtattrBuilder};
use neli::types::{Buffer, RtBuffer};
use neli::utils::Groups;
use nix::errno::Errno;

/// A request the kernel refused or that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum NetlinkError {
    /// The kernel answered with this errno.
    #[error("the kernel refused it: {0}")]
    Refused(Errno),
    /// No route netlink socket, or the request could not be written or read.
    #[error("netlink: {0}")]
    Failed(String),
}

impl NetlinkError {
    /// The kernel's errno, if it answered with one.
    pub fn errno(&self) -> Option<Errno> {
        match self {
            NetlinkError::Refused(e) => Some(*e),
            NetlinkError::Failed(_) => None,
        }
    }
}

impl<T: std::fmt::Debug, P: std::fmt::Debug> From<RouterError<T, P>> for NetlinkError {
    fn from(e: RouterError<T, P>) -> Self {
        match e {
            // Netlink sends the errno negated.
            RouterError::Nlmsgerr(m) => NetlinkError::Refused(Errno::from_raw(-*m.error())),
            RouterError::Io(kind) => NetlinkError::Failed(format!("I/O error: {kind}")),
            RouterError::Socket(s) => NetlinkError::Failed(format!("socket: {s}")),
            RouterError::NoAck => NetlinkError::Failed("no acknowledgement from the kernel".into()),
            other => NetlinkError::Failed(other.to_string()),
        }
    }
}

fn build_err(e: impl std::fmt::Display) -> NetlinkError {
    NetlinkError::Failed(format!("cannot build the request: {e}"))
}

/// Sends one `RTM_*LINK` request for the interface named `iface` and waits for the kernel's
/// acknowledgement, or its errno.
fn request(
    rtm: Rtm,
    flags: NlmF,
    iface: &str,
    up: bool,
    kind: Option<&str>,
) -> Result<(), NetlinkError> {
    let mut attrs = RtBuffer::<Ifla, Buffer>::new();
    attrs.push(
        RtattrBuilder::default()
            .rta_type(Ifla::Ifname)
            .rta_payload(format!("{iface}\0"))
            .build()
            .map_err(build_err)?,
    );
    if let Some(kind) = kind {
        let mut info = RtBuffer::<IflaInfo, Buffer>::new();
        info.push(
            RtattrBuilder::default()
                .rta_type(IflaInfo::Kind)
                .rta_payload(format!("{kind}\0"))
                .build()
                .map_err(build_err)?,
        );
        attrs.push(
            RtattrBuilder::default()
                .rta_type(Ifla::Linkinfo)
                .rta_payload(info)
                .build()
                .map_err(build_err)?,
        );
    }
    let mut msg = IfinfomsgBuilder::default().ifi_family(RtAddrFamily::Unspecified);
    if up {
        msg = msg.up();
    }
    let msg: Ifinfomsg = msg.rtattrs(attrs).build().map_err(build_err)?;
    let (rtnl, _) = NlRouter::connect(NlFamily::Route, None, Groups::empty())
        .map_err(|e| NetlinkError::Failed(format!("cannot open a route netlink socket: {e}")))?;
    let replies =
        rtnl.send::<_, _, Rtm, Ifinfomsg>(rtm, flags | NlmF::ACK, NlPayload::Payload(msg))?;
    for reply in replies {
        // An error packet comes out as `Err`, with its errno.
        reply?;
    }
    Ok(())
}

/// Creates a vcan interface named `iface`: `Ok(false)` if one of that name existed already.
pub fn create_vcan(iface: &str) -> Result<bool, NetlinkError> {
    match request(
        Rtm::Newlink,
        NlmF::CREATE | NlmF::EXCL,
        iface,
        false,
        Some("vcan"),
    ) {
        Ok(()) => Ok(true),
        Err(e) if e.errno() == Some(Errno::EEXIST) => Ok(false),
        Err(e) => Err(e),
    }
}

/// Brings the interface `iface` up.
pub fn set_up(iface: &str) -> Result<(), NetlinkError> {
    request(Rtm::Newlink, NlmF::empty(), iface, true, None)
}

/// Deletes the interface `iface`.
pub fn delete(iface: &str) -> Result<(), NetlinkError> {
    request(Rtm::Dellink, NlmF::empty(), iface, false, None)
}

/// Creates (`up`) or deletes (`down`) a vcan interface, explaining failures by the kernel's
/// errno. `up` of an interface that exists only brings it up.
pub fn vcan(iface: &str, up: bool) -> anyhow::Result<String> {
    use anyhow::bail;
    let action = if up { "up" } else { "down" };
    let denied = |what: &str, e: &NetlinkError| {
        anyhow::anyhow!("cannot {what} {iface}: permission denied ({e}). Changing a network interface needs root or CAP_NET_ADMIN: run `sudo rig vcan {action} {iface}`")
    };
    let is_denied = |e: &NetlinkError| matches!(e.errno(), Some(Errno::EPERM | Errno::EACCES));
    if iface.is_empty() || iface.len() >= 16 || iface.contains(['/', ' ', '\0']) {
        bail!("{iface:?} is no interface name: 1 to 15 characters, no '/', space or NUL");
    }
    if up {
        let created = match create_vcan(iface) {
            Ok(created) => created,
            Err(e) if is_denied(&e) => return Err(denied("create", &e)),
            // The kernel knows no link kind "vcan": the module is missing or CONFIG_CAN is off.
            Err(e) if e.errno() == Some(Errno::EOPNOTSUPP) => bail!("cannot create {iface}: the kernel has no vcan support ({e}). Load it with `modprobe vcan` (package linux-modules of your kernel); on a kernel built without CONFIG_CAN, run the SocketCAN tests through scripts/vm/run.sh"),
            Err(e) => bail!("cannot create {iface}: {e}"),
        };
        if let Err(e) = set_up(iface) {
            if is_denied(&e) {
                return Err(denied("bring up", &e));
            }
            bail!("cannot bring {iface} up: {e}");
        }
        Ok(format!(
            "{iface} is up{}",
            if created { "" } else { " (it existed)" }
        ))
    } else {
        match delete(iface) {
            Ok(()) => Ok(format!("{iface} deleted")),
            Err(e) if e.errno() == Some(Errno::ENODEV) => {
                bail!("there is no interface {iface} to delete")
            }
            Err(e) if is_denied(&e) => Err(denied("delete", &e)),
            Err(e) => bail!("cannot delete {iface}: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the kernel answers does not depend on CAN support for these two: deleting a name
    /// no interface has is ENODEV, and bringing it up is ENODEV too, both read back from the
    /// kernel's error packet (not guessed from a missing acknowledgement).
    #[test]
    fn the_kernels_errno_comes_back_from_a_refused_request() {
        let name = "ifocnone0";
        let del = delete(name).unwrap_err();
        assert_eq!(del.errno(), Some(Errno::ENODEV), "{del}");
        let up = set_up(name).unwrap_err();
        assert_eq!(up.errno(), Some(Errno::ENODEV), "{up}");
        let msg = vcan(name, false).unwrap_err().to_string();
        assert_eq!(msg, format!("there is no interface {name} to delete"));
    }

    #[test]
    fn a_name_no_interface_can_have_is_refused_before_any_request() {
        for bad in ["", "sixteen_chars_xx", "a/b", "a b"] {
            let msg = vcan(bad, true).unwrap_err().to_string();
            assert!(msg.contains("is no interface name"), "{bad:?}: {msg}");
        }
    }
}
