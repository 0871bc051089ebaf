//! Every program's command line behaves alike (covis-cli): `--help` and `--version` exit 0,
//! an unknown option is one line and exit status 2, `completions SHELL` and `man` print what
//! the shells and man read; and the program-specific cases: a sweep without its schedulers or
//! sizes, rates the medium models, loss options, a closed standard output.

use std::process::{Command, Output, Stdio};

use covis_tests::{bin, TempDir};

/// Each program, and subcommands its completions and man page must name.
const PROGRAMS: [(&str, &[&str]); 5] = [
    (
        "covisd",
        &[
            "run",
            "check-config",
            "keygen",
            "status",
            "peers",
            "watch",
            "key",
        ],
    ),
    ("covis-swarm", &["inject", "completions", "man"]),
    ("covis-air", &["load", "completions", "man"]),
    ("covis-sim", &["validate", "sweep"]),
    (
        "covis-infer",
        &["check", "pose", "bench", "bev-bench", "quantisation-error"],
    ),
];

fn run(program: &str, args: &[&str]) -> Output {
    Command::new(bin(program))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Exit status 2 and one line on stderr, starting with the program's name, containing each
/// of `needles`.
fn usage_error(program: &str, args: &[&str], needles: &[&str]) {
    let out = run(program, args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{program} {args:?}: {out:?}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with(&format!("{program}: ")), "{err}");
    assert!(!err.contains("For more information"), "{err}");
    for n in needles {
        assert!(
            err.contains(n),
            "{program} {args:?}: {n:?} missing in {err}"
        );
    }
}

#[test]
fn help_version_and_unknown_options_alike_everywhere() {
    for (program, _) in PROGRAMS {
        let help = run(program, &["--help"]);
        assert_eq!(help.status.code(), Some(0), "{program}: {help:?}");
        assert!(
            stdout(&help).contains(&format!("Usage: {program}")),
            "{program}"
        );
        let version = run(program, &["--version"]);
        assert_eq!(version.status.code(), Some(0), "{program}: {version:?}");
        assert_eq!(
            stdout(&version),
            format!("{program} {}\n", env!("CARGO_PKG_VERSION"))
        );
        usage_error(
            program,
            &["--frobnicate"],
            &["'--frobnicate'", &format!("try '{program} --help'")],
        );
    }
    // Subcommands' help too (these once wanted a value, or were refused).
    for (program, args) in [
        ("covis-sim", &["sweep", "--help"][..]),
        ("covis-air", &["load", "--help"]),
        ("covis-swarm", &["inject", "--help"]),
        ("covis-infer", &["bench", "--help"]),
    ] {
        let out = run(program, args);
        assert_eq!(out.status.code(), Some(0), "{program} {args:?}: {out:?}");
        assert!(stdout(&out).contains("Usage:"), "{program} {args:?}");
    }
}

#[test]
fn completions_parse_and_man_pages_name_the_subcommands() {
    let dir = TempDir::new("completions");
    for (program, subcommands) in PROGRAMS {
        let bash = run(program, &["completions", "bash"]);
        assert!(bash.status.success(), "{program}: {bash:?}");
        let file = dir.path(&format!("{program}.bash"));
        std::fs::write(&file, &bash.stdout).unwrap();
        let syntax = Command::new("bash").arg("-n").arg(&file).output().unwrap();
        assert!(syntax.status.success(), "{program}: {syntax:?}");
        for shell in ["zsh", "fish"] {
            let out = run(program, &["completions", shell]);
            assert!(out.status.success(), "{program} {shell}: {out:?}");
            let text = stdout(&out);
            for s in subcommands {
                assert!(text.contains(s), "{program} {shell}: no {s}");
            }
        }
        let man = run(program, &["man"]);
        assert!(man.status.success(), "{program}: {man:?}");
        // roff writes a hyphen as `\-`.
        let text = stdout(&man).replace("\\-", "-");
        let header = format!(".TH {program}");
        assert!(text.contains(&header), "{program}: {text}");
        for s in subcommands {
            assert!(text.contains(s), "{program} man: no {s}");
        }
        usage_error(program, &["completions", "tcsh"], &["invalid value 'tcsh'"]);
    }
}

#[test]
fn a_sweep_names_what_it_is_missing_and_rates_are_the_modelled_ones() {
    usage_error(
        "covis-sim",
        &["sweep"],
        &[
            "required arguments were not provided",
            "--schedulers",
            "--nodes",
        ],
    );
    usage_error(
        "covis-sim",
        &["sweep", "--schedulers", "tdma"],
        &["--nodes <LIST>"],
    );
    usage_error(
        "covis-sim",
        &["sweep", "--schedulers", "csma", "--nodes", "2"],
        &["invalid value 'csma' for '--schedulers <LIST>'"],
    );
    for (args, want) in [
        (
            ["--background", "load:0.1,ac:ac_vo"],
            "'--background <SPEC>': ac `ac_vo`: want dcf, vo, vi, be or bk",
        ),
        (
            ["--background", "2"],
            "'--background <SPEC>': load `2`: want a fraction of airtime, 0 to 1",
        ),
        (
            ["--guard-us", "20000"],
            "'--guard-us <US>': 20000 is not in 0..=10000",
        ),
        (
            ["--max-payload", "2269"],
            "'--max-payload <BYTES>': 2269 is not in 1024..=2268",
        ),
    ] {
        let sweep = ["sweep", "--schedulers", "tdma", "--nodes", "2"];
        usage_error("covis-sim", &[&sweep[..], &args[..]].concat(), &[want]);
    }
    for program in ["covis-sim", "covis-air", "covis-swarm"] {
        let mut args = vec!["--rate-mbps", "11"];
        if program == "covis-sim" {
            args.splice(0..0, ["sweep", "--schedulers", "tdma", "--nodes", "2"]);
        }
        usage_error(
            program,
            &args,
            &[
                "'--rate-mbps <MBPS>': 802.11b's 11 Mbit/s is not modelled",
                "the modelled rates are 1 (802.11b DSSS, 2.4 GHz only) and 6, 9",
            ],
        );
    }
    // The swarm's daemons are at 5 GHz; its error says so (not "not a rate").
    usage_error(
        "covis-swarm",
        &["--rate-mbps", "1"],
        &["--rate-mbps 1: the swarm's daemons run at 5 GHz"],
    );
    // A short run scales its settling time; one given that does not fit names --settle.
    usage_error(
        "covis-swarm",
        &["--duration", "3", "--settle", "5"],
        &["--settle 5: want 0 <= settle < duration (3)"],
    );
    usage_error(
        "covis-swarm",
        &["--burst-loss", "0.5"],
        &["'--burst-loss <P:BURST>': want P:BURST"],
    );
    // Times and rates that no `Duration` holds, and an empty load, are usage errors, not
    // panics.
    usage_error(
        "covis-air",
        &["--duration", "1e20"],
        &["want seconds from 0"],
    );
    usage_error(
        "covis-air",
        &["--duration", "NaN"],
        &["want seconds from 0"],
    );
    usage_error(
        "covis-air",
        &["load", "--hub", "127.0.0.1:9", "--hz", "1e-12"],
        &["want a rate in Hz"],
    );
    usage_error(
        "covis-air",
        &["load", "--hub", "127.0.0.1:9", "--nodes", "0"],
        &["'--nodes <N>'"],
    );
    usage_error(
        "covis-air",
        &["load", "--hub", "no port here"],
        &["--hub no port here: want HOST:PORT"],
    );
    usage_error(
        "covis-swarm",
        &["--remote", "2=hostb"],
        &["--remote needs --hub-listen"],
    );
    usage_error(
        "covis-infer",
        &["bev-bench", "--camera-hz", "0"],
        &["want a rate in Hz"],
    );
}

/// `covis-swarm --remote` to a host ssh cannot reach: one line naming the host and the
/// command, exit status 1, before covis-air or any daemon started.
#[test]
fn an_unreachable_remote_host_is_one_line() {
    for (ssh, want) in [
        (
            "/bin/false",
            "nowhere: `mktemp -d /tmp/covis-swarm-remote-XXXXXXXX` failed",
        ),
        (
            "/nonexistent/ssh",
            "cannot start /nonexistent/ssh for nowhere",
        ),
    ] {
        let out = run(
            "covis-swarm",
            &[
                "--robots",
                "2",
                "--remote",
                "2=nowhere",
                "--hub-listen",
                "10.255.255.1:0",
                "--ssh",
                ssh,
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
        assert!(
            err.starts_with("covis-swarm: ") && err.contains(want),
            "{err}"
        );
    }
}

#[test]
fn a_tiny_sweep_at_a_dsss_rate_and_a_lossy_hub_run() {
    let out = run(
        "covis-sim",
        &[
            "sweep",
            "--schedulers",
            "naive",
            "--nodes",
            "2",
            "--duration",
            "1",
            "--warmup",
            "0.5",
            "--seeds",
            "1",
            "--rate-mbps",
            "1",
            "--loss",
            "0.1",
        ],
    );
    assert!(out.status.success(), "{out:?}");
    assert!(stdout(&out).contains("1 runs"), "{}", stdout(&out));
    // covis-air with the loss options covis-swarm passes on.
    let out = run(
        "covis-air",
        &[
            "--listen",
            "127.0.0.1:0",
            "--duration",
            "0.2",
            "--loss",
            "0.05",
            "--burst-loss",
            "0.1:4",
        ],
    );
    assert!(out.status.success(), "{out:?}");
    assert!(stdout(&out).starts_with("listening on 127.0.0.1:"));
}

#[test]
fn a_closed_standard_output_ends_quietly() {
    for (program, args) in [
        (
            "covis-sim",
            &[
                "sweep",
                "--schedulers",
                "naive",
                "--nodes",
                "2",
                "--duration",
                "0.5",
                "--warmup",
                "0.1",
                "--seeds",
                "1",
            ][..],
        ),
        (
            "covis-air",
            &["--listen", "127.0.0.1:0", "--duration", "0.1"],
        ),
        ("covisd", &["completions", "bash"]),
        ("covis-swarm", &["--help"]),
    ] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = Command::new(bin(program))
            .args(args)
            .stdout(writer)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(0), "{program} {args:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("Broken pipe") && !err.contains("panicked"),
            "{err}"
        );
    }
}
