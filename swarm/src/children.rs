//! The swarm's child processes (`covis-air`, the daemons, the injector).
//!
//! Invariants: no child outlives covis-swarm. Each child is in its own process group (a
//! terminal's Ctrl-C reaches only covis-swarm, which then stops the children in order, after
//! reading their final counters) and has `PR_SET_PDEATHSIG` = SIGKILL, so even a covis-swarm
//! killed with SIGKILL takes its children with it. [`Child`]'s drop kills and reaps. Every
//! child's stdout and stderr go to a log file whose tail is shown when it dies unexpectedly;
//! its stdin is a pipe that stays open as long as covis-swarm holds the [`Child`].

use std::fs::File;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A running child process.
#[derive(Debug)]
pub struct Child {
    /// Its name in messages (`covis-air`, `robot 3's covisd`).
    pub name: String,
    /// Its log file (stdout and stderr).
    pub log: PathBuf,
    process: std::process::Child,
    /// Its standard input, a pipe held open while the child is ours: a daemon on another
    /// host (docs/swarm.md, `--remote`) stops when it closes.
    _stdin: Option<std::process::ChildStdin>,
}

/// Describes how a process ended, e.g. "exit status 1" or "killed by signal 9".
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => status.to_string(),
    }
}

/// The last `lines` lines of a file (or a note that it cannot be read).
pub fn tail(path: &Path, lines: usize) -> String {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let all: Vec<&str> = text.lines().collect();
            all[all.len().saturating_sub(lines)..].join("\n")
        }
        Err(e) => format!("({}: {e})", path.display()),
    }
}

impl Child {
    /// Starts `program args...` with its output appended to `log`.
    pub fn spawn(name: &str, program: &Path, args: &[String], log: &Path) -> Result<Child, String> {
        // Appended: a restarted child keeps its earlier lives' logs.
        let out = File::options()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let err = out
            .try_clone()
            .map_err(|e| format!("{}: {e}", log.display()))?;
        let mut cmd = Command::new(program);
        cmd.args(args)
            .stdin(Stdio::piped())
            .stdout(out)
            .stderr(err)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("LISTEN_FDS")
            // Logs go to the run's files even when covis-swarm runs under systemd.
            .env_remove("JOURNAL_STREAM");
        // SAFETY: between fork and exec only async-signal-safe calls (setpgid, prctl, getppid).
        unsafe {
            cmd.pre_exec(|| {
                if libc::setpgid(0, 0) != 0
                    || libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL, 0, 0, 0) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before prctl took effect.
                if libc::getppid() == 1 {
                    return Err(std::io::Error::other("parent exited"));
                }
                Ok(())
            });
        }
        let mut process = cmd
            .spawn()
            .map_err(|e| format!("cannot start {name} ({}): {e}", program.display()))?;
        Ok(Child {
            name: name.to_string(),
            log: log.to_path_buf(),
            _stdin: process.stdin.take(),
            process,
        })
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.process.id()
    }

    /// `Some(message)` if it has exited, with its status and log tail.
    pub fn exited(&mut self) -> Option<String> {
        match self.process.try_wait() {
            Ok(Some(status)) => Some(format!(
                "{} ({}) ended unexpectedly: {}; last lines of {}:\n{}",
                self.name,
                self.pid(),
                describe(status),
                self.log.display(),
                tail(&self.log, 12)
            )),
            Ok(None) => None,
            Err(e) => Some(format!("{}: wait: {e}", self.name)),
        }
    }

    /// Sends `signal`.
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own, not yet reaped child.
        unsafe { libc::kill(self.process.id() as i32, signal) };
    }

    /// SIGTERM, then SIGKILL after `grace`; returns how it ended.
    pub fn stop(mut self, grace: Duration) -> Result<ExitStatus, String> {
        if let Ok(Some(status)) = self.process.try_wait() {
            return Ok(status);
        }
        self.signal(libc::SIGTERM);
        let deadline = Instant::now() + grace;
        loop {
            match self.process.try_wait() {
                Ok(Some(status)) => return Ok(status),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                Ok(None) => {
                    let _ = self.process.kill();
                    return self
                        .process
                        .wait()
                        .map_err(|e| format!("{}: wait: {e}", self.name));
                }
                Err(e) => return Err(format!("{}: wait: {e}", self.name)),
            }
        }
    }

    /// SIGKILL, and reaps it.
    pub fn kill(mut self) -> ExitStatus {
        let _ = self.process.kill();
        self.process
            .wait()
            .unwrap_or_else(|_| ExitStatus::from_raw(libc::SIGKILL))
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if let Ok(None) = self.process.try_wait() {
            let _ = self.process.kill();
            let _ = self.process.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exits_are_reported_with_status_and_log_tail() {
        let dir = std::env::temp_dir().join(format!("covis-swarm-child-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("c.log");
        let mut c = Child::spawn(
            "sh",
            Path::new("/bin/sh"),
            &["-c".into(), "echo one; echo two >&2; exit 3".into()],
            &log,
        )
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        let msg = loop {
            if let Some(m) = c.exited() {
                break m;
            }
            assert!(Instant::now() < deadline);
            std::thread::sleep(Duration::from_millis(10));
        };
        assert!(
            msg.contains("exit status 3") && msg.contains("one\ntwo"),
            "{msg}"
        );
        let sleeper = Child::spawn(
            "sleep",
            Path::new("/bin/sleep"),
            &["30".into()],
            &dir.join("s.log"),
        )
        .unwrap();
        let status = sleeper.stop(Duration::from_secs(5)).unwrap();
        assert_eq!(describe(status), "killed by signal 15");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
