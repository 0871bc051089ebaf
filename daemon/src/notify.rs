//! systemd's notification protocol (sd_notify(3)), hand-written: one datagram of
//! `KEY=value` lines to the socket named by `$NOTIFY_SOCKET` (a path, or `@name` for the
//! abstract namespace). Without `$NOTIFY_SOCKET` every call does nothing.

use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// Where notifications go, read once from the environment.
#[derive(Debug)]
pub struct Notifier {
    target: Option<SocketAddr>,
    socket: Option<UnixDatagram>,
}

impl Notifier {
    /// Reads `$NOTIFY_SOCKET`. An unusable value is an error naming it.
    pub fn from_env() -> io::Result<Notifier> {
        let Some(value) = std::env::var_os("NOTIFY_SOCKET").filter(|v| !v.is_empty()) else {
            return Ok(Notifier {
                target: None,
                socket: None,
            });
        };
        let bytes = value.as_encoded_bytes();
        let target = match bytes.strip_prefix(b"@") {
            Some(name) => SocketAddr::from_abstract_name(name)?,
            None => SocketAddr::from_pathname(std::path::Path::new(&value))?,
        };
        Ok(Notifier {
            target: Some(target),
            socket: Some(UnixDatagram::unbound()?),
        })
    }

    /// Whether a service manager listens.
    pub fn enabled(&self) -> bool {
        self.target.is_some()
    }

    /// Sends `state` (e.g. `READY=1\nSTATUS=...`).
    pub fn notify(&self, state: &str) -> io::Result<()> {
        match (&self.socket, &self.target) {
            (Some(s), Some(t)) => s.send_to_addr(state.as_bytes(), t).map(drop),
            _ => Ok(()),
        }
    }
}

/// The watchdog interval systemd asks for (`$WATCHDOG_USEC`, for this process per
/// `$WATCHDOG_PID`), if any.
pub fn watchdog_interval() -> Option<Duration> {
    if let Some(pid) = std::env::var("WATCHDOG_PID").ok().filter(|p| !p.is_empty()) {
        if pid.parse::<u32>().ok() != Some(std::process::id()) {
            return None;
        }
    }
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sends_to_a_path_socket() {
        let dir = std::env::temp_dir().join(format!("covisd-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify");
        let listener = UnixDatagram::bind(&path).unwrap();
        listener
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let n = Notifier {
            target: Some(SocketAddr::from_pathname(&path).unwrap()),
            socket: Some(UnixDatagram::unbound().unwrap()),
        };
        assert!(n.enabled());
        n.notify("READY=1\nSTATUS=ok").unwrap();
        let mut buf = [0u8; 64];
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\nSTATUS=ok");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
