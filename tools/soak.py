#!/usr/bin/env python3
"""The soak's sampler, summary and plot (Python standard library only; tools/soak.sh runs it).

  soak.py sample  --pid PID --every S --csv FILE --covisd BIN
      Every S seconds until process PID (covis-swarm) is gone: for it and every process under
      it (covis-air, each covisd, the injectors) one CSV row with its resident memory (VmRSS)
      and CPU time (utime + stime); for each covisd also its network-time offset and receive
      rate from `covisd status --json`.
  soak.py summary --csv FILE [--logs DIR ...]
      Per process: RSS and CPU rate at minute 1 and at the end, the largest relative RSS change
      after minute 1 and the CPU rate's level change and spread; the range of the offsets;
      panics in the logs; robots that received nothing. Exits 1 if a check fails (an RSS or
      CPU level change over 10 %, a panic, a robot isolated).
  soak.py plot    --csv FILE --svg FILE
      RSS, CPU and offsets against time, one line per process.

Definitions. "Minute 1" is the first sample at 60 s or later. A process's RSS change is
|RSS - RSS at minute 1| / RSS at minute 1 over every later sample; its CPU rate is CPU seconds
per second over a 60 s window (--window), windows lying wholly after minute 1; its level
change is |mean of the last third of a pid's windows - mean of its first third| / the latter
(what a leak or an ever-growing table moves), and its spread the largest change of a single
window from the first (reported, not judged: on a shared machine other processes' load moves
single windows by 20-30 %). At about 3 % of a core, a 60 s window holds about 180 clock
ticks, so single windows resolve a few per cent, not less. covis-swarm
itself is reported but not judged: it is the harness, and it keeps every tick's traces for its
report and plot, so its memory grows with the run by design. A restarted
daemon (a new pid) is judged from 60 s after its start, against its own values then: its first
minute (model loading, finding its peers) is start-up, not drift. Isolated: a
daemon older than 10 s that reported receiving nothing in the last second.
"""

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import time
from collections import defaultdict

FIELDS = ["t_s", "process", "pid", "age_s", "rss_kib", "cpu_s", "network_offset_us", "receive_rate_hz"]
WARM_UP_S = 60.0
# CPU-rate window, seconds (--window): 60 for the hour; a short try passes less.
WINDOW_S = 60.0
# The harness: it keeps every tick's traces for its report and plot, so its memory grows with
# the run by design (reported, not judged).
HARNESS = "covis-swarm"
FLAT_WITHIN = 0.10
ISOLATION_GRACE_S = 10.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


def read(path):
    try:
        with open(path, "rb") as f:
            return f.read().decode(errors="replace")
    except OSError:
        return None


def proc_stat(pid):
    """(ppid, cpu seconds, start seconds after boot) of pid, or None if it is gone."""
    text = read(f"/proc/{pid}/stat")
    if text is None:
        return None
    rest = text[text.rfind(")") + 2:].split()
    # Fields 4 (ppid), 14 (utime), 15 (stime), 22 (starttime) of proc(5); rest[0] is field 3.
    return int(rest[1]), (int(rest[11]) + int(rest[12])) / CLK_TCK, int(rest[19]) / CLK_TCK


def rss_kib(pid):
    m = re.search(r"^VmRSS:\s+(\d+) kB", read(f"/proc/{pid}/status") or "", re.M)
    return int(m.group(1)) if m else None


def label(pid):
    """The process's name in the CSV, and for a covisd its socket."""
    args = (read(f"/proc/{pid}/cmdline") or "").split("\0")
    exe = os.path.basename(args[0]) if args else "?"
    if exe == "covisd" and "--config" in args:
        config = args[args.index("--config") + 1]
        robot = os.path.splitext(os.path.basename(config))[0]
        return robot, os.path.join(os.path.dirname(config), robot + ".sock")
    if exe == "covis-swarm" and "inject" in args:
        return ("insider" if "--insider" in args else "hostile"), None
    return exe, None


def descendants(root):
    children = defaultdict(list)
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = proc_stat(int(entry))
            if st:
                children[st[0]].append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, []))
    return out


def daemon_status(covisd, socket):
    try:
        r = subprocess.run([covisd, "status", "--json", "--socket", socket],
                           capture_output=True, text=True, timeout=3)
        s = json.loads(r.stdout)
        return s["scheduler"]["network_offset_us"], s["receive_rate_hz"]
    except (OSError, subprocess.SubprocessError, ValueError, KeyError, TypeError):
        return "", ""


def sample(a):
    start = time.monotonic()
    with open(a.csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        while proc_stat(a.pid):
            t = time.monotonic() - start
            uptime = float(read("/proc/uptime").split()[0])
            for pid in descendants(a.pid):
                st, rss = proc_stat(pid), rss_kib(pid)
                if st is None or rss is None:
                    continue
                name, socket = label(pid)
                offset, rx = daemon_status(a.covisd, socket) if socket else ("", "")
                w.writerow([f"{t:.1f}", name, pid, f"{uptime - st[2]:.1f}", rss, f"{st[1]:.2f}", offset, rx])
            f.flush()
            time.sleep(max(0.0, a.every - (time.monotonic() - start - t)))


def load(path):
    rows = defaultdict(list)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            r["t_s"], r["age_s"], r["cpu_s"] = float(r["t_s"]), float(r["age_s"]), float(r["cpu_s"])
            r["rss_kib"] = int(r["rss_kib"])
            rows[r["process"]].append(r)
    return rows


def cpu_rates(samples):
    """(t, CPU seconds per second over the WINDOW_S before t) for every sample with a window
    inside one pid's life."""
    out = []
    for i, r in enumerate(samples):
        earlier = [q for q in samples[:i] if q["pid"] == r["pid"] and r["t_s"] - q["t_s"] >= WINDOW_S]
        if earlier:
            q = earlier[-1]
            out.append((r, (r["cpu_s"] - q["cpu_s"]) / (r["t_s"] - q["t_s"])))
    return out


def judged(samples):
    """Samples that count: from minute 1 on, and for each pid from 60 s after its start."""
    return [r for r in samples if r["t_s"] >= WARM_UP_S and r["age_s"] >= WARM_UP_S]


def max_change(values):
    """Largest relative change of each value from the first of its pid."""
    first, worst = {}, 0.0
    for pid, v in values:
        base = first.setdefault(pid, v)
        if base > 0:
            worst = max(worst, abs(v - base) / base)
    return worst


def level_change(values):
    """Largest relative change, over the pids, of the mean of the last third of a pid's values
    from the mean of its first third: a level that moves (a leak, a table that keeps growing),
    not the spread of single windows, which a shared machine's load dominates."""
    by_pid = defaultdict(list)
    for pid, v in values:
        by_pid[pid].append(v)
    worst = 0.0
    for vs in by_pid.values():
        third = len(vs) // 3
        if third == 0:
            continue
        first, last = sum(vs[:third]) / third, sum(vs[-third:]) / third
        if first > 0:
            worst = max(worst, abs(last - first) / first)
    return worst


def summary(a):
    rows = load(a.csv)
    failed = []
    print(f"{'process':<12} {'RSS min 1':>10} {'RSS end':>10} {'RSS change':>10} "
          f"{'CPU min 1':>10} {'CPU end':>10} {'CPU level':>10} {'CPU spread':>10}")
    for name in sorted(rows):
        samples = rows[name]
        kept = judged(samples)
        rates = cpu_rates(kept)
        if not kept:
            print(f"{name:<12} (no sample after minute 1)")
            continue
        rss_change = max_change([(r["pid"], r["rss_kib"]) for r in kept])
        # CPU rates under 1 % of a core are noise in a 60 s window of 10 ms ticks.
        busy = [(r["pid"], c) for r, c in rates if c >= 0.01]
        cpu_level, cpu_spread = level_change(busy), max_change(busy)
        fmt = lambda c: f"{c * 100:.1f} %"
        print(f"{name:<12} {kept[0]['rss_kib'] / 1024:>7.1f} MiB {samples[-1]['rss_kib'] / 1024:>6.1f} MiB "
              f"{fmt(rss_change):>10} {fmt(rates[0][1]) if rates else '-':>10} "
              f"{fmt(rates[-1][1]) if rates else '-':>10} {fmt(cpu_level):>10} {fmt(cpu_spread):>10}")
        if name != HARNESS and (rss_change > FLAT_WITHIN or cpu_level > FLAT_WITHIN):
            failed.append(f"{name} not flat within {FLAT_WITHIN * 100:.0f} %")
    daemons = [r for name in rows for r in rows[name] if r["network_offset_us"] not in ("", None)]
    offsets = [int(r["network_offset_us"]) for r in daemons]
    if offsets:
        print(f"network offsets: {min(offsets) / 1e3:.1f} .. {max(offsets) / 1e3:.1f} ms "
              f"over {len(offsets)} samples")
    isolated = sorted({(r["process"], r["t_s"]) for r in daemons
                       if r["receive_rate_hz"] != "" and float(r["receive_rate_hz"]) == 0.0
                       and r["age_s"] >= ISOLATION_GRACE_S and r["t_s"] >= ISOLATION_GRACE_S})
    print("robots isolated: " + (", ".join(f"{p} at {t:.0f} s" for p, t in isolated) or "none"))
    if isolated:
        failed.append("a robot received nothing")
    panics = []
    for d in a.logs or []:
        for root, _, files in os.walk(d):
            for fn in files:
                path = os.path.join(root, fn)
                text = read(path) or ""
                panics += [f"{path}: {line.strip()}" for line in text.splitlines() if "panicked" in line]
    print("panics: " + ("\n  ".join([""] + panics) if panics else "none"))
    if panics:
        failed.append("a panic")
    print("soak: " + ("FAILED: " + "; ".join(failed) if failed else "passed"))
    return 1 if failed else 0


def plot(a):
    rows = load(a.csv)
    width, panel_h, left, top = 900, 220, 70, 30
    panels = [
        ("resident memory, MiB", lambda r, c: r["rss_kib"] / 1024, False),
        (f"CPU, % of a core ({WINDOW_S:.0f} s windows)", None, False),
        ("network offset, ms", lambda r, c: float(r["network_offset_us"]) / 1e3
         if r["network_offset_us"] != "" else None, True),
    ]
    t_max = max((r["t_s"] for s in rows.values() for r in s), default=1.0) or 1.0
    colours = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
               "#7f7f7f", "#bcbd22", "#17becf", "#000000", "#aec7e8", "#ffbb78"]
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width + 160}" '
           f'height="{top + len(panels) * (panel_h + 50)}" font-family="sans-serif" font-size="11">',
           '<rect width="100%" height="100%" fill="white"/>']
    for p, (title, value, daemons_only) in enumerate(panels):
        y0 = top + p * (panel_h + 50)
        series = {}
        for name, samples in sorted(rows.items()):
            if value is None:
                pts = [(r["t_s"], c * 100) for r, c in cpu_rates(samples)]
            else:
                pts = [(r["t_s"], value(r, None)) for r in samples]
                pts = [(t, v) for t, v in pts if v is not None]
            if pts and (not daemons_only or name.startswith("robot")):
                series[name] = pts
        values = [v for pts in series.values() for _, v in pts] or [0.0]
        lo, hi = min(0.0, min(values)), max(values)
        hi = hi if hi > lo else lo + 1.0
        sx = lambda t: left + t / t_max * width
        sy = lambda v: y0 + panel_h - (v - lo) / (hi - lo) * panel_h
        out.append(f'<text x="{left}" y="{y0 - 8}" font-size="13">{title}</text>')
        out.append(f'<rect x="{left}" y="{y0}" width="{width}" height="{panel_h}" fill="none" stroke="#888"/>')
        for v in (lo, (lo + hi) / 2, hi):
            out.append(f'<text x="{left - 6}" y="{sy(v) + 4:.1f}" text-anchor="end">{v:.1f}</text>')
        for frac in (0, 0.25, 0.5, 0.75, 1):
            out.append(f'<text x="{sx(frac * t_max):.1f}" y="{y0 + panel_h + 14}" '
                       f'text-anchor="middle">{frac * t_max:.0f} s</text>')
        for i, (name, pts) in enumerate(series.items()):
            colour = colours[i % len(colours)]
            path = " ".join(f"{'M' if j == 0 else 'L'}{sx(t):.1f},{sy(v):.1f}" for j, (t, v) in enumerate(pts))
            out.append(f'<path d="{path}" fill="none" stroke="{colour}" stroke-width="1.2"/>')
            out.append(f'<text x="{left + width + 8}" y="{y0 + 12 + i * 13}" fill="{colour}">{name}</text>')
    out.append("</svg>")
    with open(a.svg, "w") as f:
        f.write("\n".join(out) + "\n")


def main():
    global WINDOW_S
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sample")
    s.add_argument("--pid", type=int, required=True)
    s.add_argument("--every", type=float, default=10.0)
    s.add_argument("--csv", required=True)
    s.add_argument("--covisd", required=True)
    s = sub.add_parser("summary")
    s.add_argument("--csv", required=True)
    s.add_argument("--window", type=float, default=WINDOW_S)
    s.add_argument("--logs", nargs="*")
    s = sub.add_parser("plot")
    s.add_argument("--csv", required=True)
    s.add_argument("--window", type=float, default=WINDOW_S)
    s.add_argument("--svg", required=True)
    a = p.parse_args()
    WINDOW_S = getattr(a, "window", WINDOW_S)
    sys.exit({"sample": sample, "summary": summary, "plot": plot}[a.cmd](a) or 0)


if __name__ == "__main__":
    main()
