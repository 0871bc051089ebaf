//! Robots whose daemons run on other hosts (`--remote ROBOTS=DEST`, with covis-air on
//! `--hub-listen ADDR`): one emulated channel shared by daemons on several machines, for
//! teams whose daemons do not fit in this machine's cores.
//!
//! For each destination, over ssh: a private folder made with `mktemp -d` (mode 0700), into
//! which the swarm key, the model files and the host's robots' configuration files are copied
//! (`umask 077; cat > FILE`). Each of those robots' daemon is then `ssh -L LOCAL:REMOTE DEST
//! sh -c SCRIPT`: ssh forwards the daemon's local API socket to the path in this run's folder
//! where a local robot's socket would be, so the rest of the run cannot tell a remote daemon
//! from a local one. The remote side needs only `sh`, `mktemp`, `cat`, covisd
//! (`--remote-covisd`) and ONNX Runtime (`--remote-runtime`, default the same path as here).
//!
//! Invariants: a remote daemon ends with its ssh session. The script holds the session's
//! standard input and sends the daemon SIGTERM when it closes, which happens when covis-swarm
//! stops or kills that ssh (and, through `PR_SET_PDEATHSIG`, when covis-swarm dies). The
//! remote folder is removed when the `RemoteHost` is dropped, unless the run keeps its
//! folder. Every remote command runs with `BatchMode=yes`: ssh never waits for a password.

use std::net::SocketAddrV4;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::str::FromStr;

/// `--remote ROBOTS=DEST`: robots (one number or a range `A-B`) whose daemons run on the
/// ssh destination `DEST` (`host` or `user@host`).
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteSpec {
    /// The robots, 1 = the leader.
    pub robots: RangeInclusive<usize>,
    /// The ssh destination.
    pub dest: String,
}

impl FromStr for RemoteSpec {
    type Err = String;

    fn from_str(text: &str) -> Result<RemoteSpec, String> {
        let bad = || format!("{text}: want ROBOTS=DEST (ROBOTS: N or A-B; DEST: [user@]host)");
        let (robots, dest) = text.split_once('=').ok_or_else(bad)?;
        let (a, b) = robots.split_once('-').unwrap_or((robots, robots));
        let (a, b): (usize, usize) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
        // A destination starting with '-' would be taken by ssh for an option.
        if a == 0
            || a > b
            || dest.is_empty()
            || dest.starts_with('-')
            || dest.contains(char::is_whitespace)
        {
            return Err(bad());
        }
        Ok(RemoteSpec {
            robots: a..=b,
            dest: dest.to_string(),
        })
    }
}

/// How remote daemons are reached and started (`--ssh`, `--ssh-option`, `--remote-covisd`,
/// `--remote-runtime`).
#[derive(Clone, Debug, PartialEq)]
pub struct SshSetup {
    /// The ssh client.
    pub program: PathBuf,
    /// `-o` options, each `Name=value`.
    pub options: Vec<String>,
    /// covisd on the remote hosts.
    pub covisd: String,
    /// ONNX Runtime on the remote hosts (None: the same path as here).
    pub runtime: Option<PathBuf>,
}

impl Default for SshSetup {
    fn default() -> SshSetup {
        SshSetup {
            program: PathBuf::from("ssh"),
            options: Vec::new(),
            covisd: "covisd".into(),
            runtime: None,
        }
    }
}

/// Checks `--remote` against the team and `--hub-listen`: each robot on at most one host,
/// robots in 1..=`robots`, and a hub address the other hosts can reach.
pub fn check(specs: &[RemoteSpec], robots: usize, hub: SocketAddrV4) -> Result<(), String> {
    for (i, s) in specs.iter().enumerate() {
        if *s.robots.end() > robots {
            return Err(format!(
                "--remote {}-{}={}: the team has robots 1..={robots}",
                s.robots.start(),
                s.robots.end(),
                s.dest
            ));
        }
        if let Some(o) = specs[..i]
            .iter()
            .find(|o| o.robots.start() <= s.robots.end() && s.robots.start() <= o.robots.end())
        {
            return Err(format!(
                "--remote: {} and {} both place some robots",
                o.dest, s.dest
            ));
        }
    }
    if !specs.is_empty() && hub.ip().is_loopback() {
        return Err(format!(
            "--remote needs --hub-listen on an address the other hosts reach (not {})",
            hub.ip()
        ));
    }
    Ok(())
}

/// A remote host's private folder for this run.
#[derive(Debug)]
pub(crate) struct RemoteHost {
    /// The ssh destination.
    pub dest: String,
    /// The folder there (from `mktemp -d`).
    pub dir: String,
    ssh: SshSetup,
    keep: bool,
}

impl RemoteHost {
    /// Makes the folder on `dest`.
    pub(crate) fn open(dest: &str, ssh: &SshSetup, keep: bool) -> Result<RemoteHost, String> {
        let out = run(
            ssh,
            dest,
            "mktemp -d /tmp/covis-swarm-remote-XXXXXXXX",
            None,
        )?;
        let dir = out.trim().to_string();
        // mktemp's name is [A-Za-z0-9], but the folder goes into shell commands unquoted.
        if !dir.starts_with("/tmp/covis-swarm-remote-")
            || !dir
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"/-_".contains(&b))
        {
            return Err(format!("{dest}: mktemp said {dir:?}"));
        }
        Ok(RemoteHost {
            dest: dest.to_string(),
            dir,
            ssh: ssh.clone(),
            keep,
        })
    }

    /// The path of file `name` in the remote folder.
    pub(crate) fn file(&self, name: &str) -> PathBuf {
        Path::new(&self.dir).join(name)
    }

    /// Copies `local` into the remote folder as `name` (mode 0600); returns its remote path.
    pub(crate) fn copy(&self, local: &Path, name: &str) -> Result<PathBuf, String> {
        let remote = self.file(name);
        let file = std::fs::File::open(local).map_err(|e| format!("{}: {e}", local.display()))?;
        let command = format!(
            "umask 077 && cat > {}",
            quote(&remote.display().to_string())
        );
        run(&self.ssh, &self.dest, &command, Some(file))?;
        Ok(remote)
    }

    /// The program and arguments that run the daemon configured by the remote `config`,
    /// forwarding its API socket `remote_socket` to `local_socket`.
    pub(crate) fn daemon_command(
        &self,
        config: &Path,
        remote_socket: &Path,
        local_socket: &Path,
    ) -> (PathBuf, Vec<String>) {
        let script = format!(
            "exec 3<&0; {} run --config {} </dev/null & pid=$!; \
             (read _ <&3; kill -TERM $pid) & watch=$!; \
             wait $pid; status=$?; kill $watch 2>/dev/null; exit $status",
            quote(&self.ssh.covisd),
            quote(&config.display().to_string()),
        );
        let mut args = ssh_args(
            &self.ssh,
            &["ExitOnForwardFailure=yes", "StreamLocalBindUnlink=yes"],
        );
        args.extend([
            "-L".into(),
            format!("{}:{}", local_socket.display(), remote_socket.display()),
            self.dest.clone(),
            script,
        ]);
        (self.ssh.program.clone(), args)
    }
}

impl Drop for RemoteHost {
    fn drop(&mut self) {
        if self.keep {
            eprintln!("covis-swarm: kept {}:{}", self.dest, self.dir);
        } else if let Err(e) = run(&self.ssh, &self.dest, &format!("rm -rf {}", self.dir), None) {
            eprintln!(
                "covis-swarm: could not remove {}:{}: {e}",
                self.dest, self.dir
            );
        }
    }
}

/// ssh's options: batch mode, no terminal, then the user's, then `extra`.
fn ssh_args(ssh: &SshSetup, extra: &[&str]) -> Vec<String> {
    let mut args = vec!["-T".to_string(), "-o".into(), "BatchMode=yes".into()];
    for o in ssh
        .options
        .iter()
        .map(String::as_str)
        .chain(extra.iter().copied())
    {
        args.extend(["-o".into(), o.to_string()]);
    }
    args
}

/// Runs `command` on `dest` (standard input from `input`); its standard output, or one line
/// naming the destination and what went wrong.
fn run(
    ssh: &SshSetup,
    dest: &str,
    command: &str,
    input: Option<std::fs::File>,
) -> Result<String, String> {
    let mut c = Command::new(&ssh.program);
    c.args(ssh_args(ssh, &[])).arg(dest).arg(command);
    c.stdin(input.map_or_else(Stdio::null, Stdio::from));
    let out = c
        .output()
        .map_err(|e| format!("cannot start {} for {dest}: {e}", ssh.program.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        return Err(format!(
            "{dest}: `{command}` failed ({}): {last}",
            out.status
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// `text` as one word for a POSIX shell.
fn quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        let s: RemoteSpec = "5-8=robot@hostb".parse().unwrap();
        assert_eq!((s.robots, s.dest.as_str()), (5..=8, "robot@hostb"));
        assert_eq!("3=h".parse::<RemoteSpec>().unwrap().robots, 3..=3);
        for bad in [
            "5-8",
            "0=h",
            "8-5=h",
            "x=h",
            "2=",
            "2=-oProxyCommand=x",
            "2=a b",
        ] {
            let e = bad.parse::<RemoteSpec>().unwrap_err();
            assert!(e.contains("want ROBOTS=DEST"), "{bad}: {e}");
        }
    }

    #[test]
    fn placements_are_checked_against_the_team_and_the_hub() {
        let spec = |s: &str| s.parse::<RemoteSpec>().unwrap();
        let hub: SocketAddrV4 = "10.0.0.1:7400".parse().unwrap();
        assert!(check(&[spec("3-4=b"), spec("5=c")], 5, hub).is_ok());
        let e = check(&[spec("3-6=b")], 5, hub).unwrap_err();
        assert!(e.contains("robots 1..=5"), "{e}");
        let e = check(&[spec("3-4=b"), spec("4=c")], 5, hub).unwrap_err();
        assert!(e.contains("b and c both place"), "{e}");
        let e = check(&[spec("3=b")], 5, "127.0.0.1:0".parse().unwrap()).unwrap_err();
        assert!(e.contains("--hub-listen"), "{e}");
        assert!(check(&[], 5, "127.0.0.1:0".parse().unwrap()).is_ok());
    }

    #[test]
    fn the_daemon_script_is_quoted_and_forwards_the_socket() {
        let host = RemoteHost {
            dest: "b".into(),
            dir: "/tmp/covis-swarm-remote-x".into(),
            ssh: SshSetup {
                covisd: "/opt/it's/covisd".into(),
                options: vec!["Port=2222".into()],
                ..SshSetup::default()
            },
            keep: true,
        };
        let (program, args) = host.daemon_command(
            &host.file("robot3.toml"),
            &host.file("robot3.sock"),
            Path::new("/tmp/here/robot3.sock"),
        );
        assert_eq!(program, PathBuf::from("ssh"));
        let joined = args.join(" ");
        assert!(
            joined.starts_with("-T -o BatchMode=yes -o Port=2222 -o ExitOnForwardFailure=yes"),
            "{joined}"
        );
        assert!(
            joined.contains("-L /tmp/here/robot3.sock:/tmp/covis-swarm-remote-x/robot3.sock b "),
            "{joined}"
        );
        let script = args.last().unwrap();
        assert!(
            script.contains(
                r"'/opt/it'\''s/covisd' run --config '/tmp/covis-swarm-remote-x/robot3.toml'"
            ),
            "{script}"
        );
        // The script's shell syntax is valid.
        let ok = Command::new("sh")
            .args(["-n", "-c", script])
            .status()
            .unwrap();
        assert!(ok.success());
    }
}
