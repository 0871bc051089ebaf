//! `covisd`, the daemon on each robot (issue 6; in progress).

fn main() {
    eprintln!("covisd: not built yet (issue 6)");
    std::process::exit(2);
}
