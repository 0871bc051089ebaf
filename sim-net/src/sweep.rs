//! `covis-sim sweep`: runs every (scheduler, N, seed), and renders the reports as a table, as
//! JSON and as an SVG plot of efficiency and mean age against N.
//!
//! Invariant: the JSON and the SVG depend only on the reports' simulated figures (never on
//! wall-clock time), so the same sweep gives the same files byte for byte.

use std::fmt::Write as _;
use std::io;

use covis_protocol::DropReason;
use serde::{Serialize, Serializer};

use crate::background::BackgroundReport;
use crate::swarm::Report;

/// One run as a JSON object: the fields in this order, non-finite numbers as `null`.
#[derive(Serialize)]
struct Record<'a> {
    scheduler: &'a str,
    n: usize,
    seed: u64,
    phy_rate_mbps: u32,
    datagrams_per_embedding: usize,
    t_emb_ms: f64,
    capacity_per_s: f64,
    bound_per_s: f64,
    goodput_per_s: f64,
    efficiency: f64,
    access: &'a str,
    interference_floor_dbm: f64,
    dtype: &'static str,
    capacity_phys_per_s: f64,
    bound_phys_per_s: f64,
    efficiency_phys: f64,
    aoi_mean_ms: f64,
    aoi_p99_ms: f64,
    aoi_reference_ms: f64,
    jain: f64,
    collisions_per_s: f64,
    queue_drops_per_s: f64,
    transmissions_per_s: f64,
    convergence_s: Option<f64>,
    complete_ratio: f64,
    join_scheduled_s: Option<f64>,
    leave_reclaimed_s: Option<f64>,
    drops: Drops<'a>,
    layout: &'a str,
    mobility: &'a str,
    oracle_slots: f64,
    oracle_goodput_per_s: f64,
    local_goodput_per_s: f64,
    local_efficiency: f64,
    oracle_aoi_mean_ms: f64,
    local_aoi_mean_ms: f64,
    oracle_played_goodput_per_s: Option<f64>,
    oracle_played_aoi_mean_ms: Option<f64>,
    oracle_played_collisions_per_s: Option<f64>,
    oracle_played_pairs_without_embedding: Option<usize>,
    local_efficiency_played: Option<f64>,
    two_hop_slot_conflicts: u64,
    merges: u64,
    merge_to_no_conflict_s: Option<f64>,
    merge_to_one_time_s: Option<f64>,
    merges_unresolved: u64,
    parity_mean: f64,
    parity_max: u8,
    node_collisions_per_s: &'a [f64],
    #[serde(flatten)]
    background: &'a BackgroundReport,
}

impl<'a> Record<'a> {
    fn new(r: &'a Report) -> Self {
        Record {
            scheduler: &r.scheduler,
            n: r.n,
            seed: r.seed,
            phy_rate_mbps: r.phy_rate_mbps,
            datagrams_per_embedding: r.datagrams_per_embedding,
            t_emb_ms: r.t_emb_s * 1e3,
            capacity_per_s: r.capacity_per_s,
            bound_per_s: r.bound_per_s,
            goodput_per_s: r.goodput_per_s,
            efficiency: r.efficiency,
            access: &r.access,
            interference_floor_dbm: r.interference_floor_dbm,
            dtype: r.dtype.name(),
            capacity_phys_per_s: r.capacity_phys_per_s,
            bound_phys_per_s: r.bound_phys_per_s,
            efficiency_phys: r.efficiency_phys,
            aoi_mean_ms: r.aoi_mean_ms,
            aoi_p99_ms: r.aoi_p99_ms,
            aoi_reference_ms: r.aoi_reference_ms,
            jain: r.jain,
            collisions_per_s: r.collisions_per_s,
            queue_drops_per_s: r.queue_drops_per_s,
            transmissions_per_s: r.transmissions_per_s,
            convergence_s: r.convergence_s,
            complete_ratio: r.complete_ratio,
            join_scheduled_s: r.join_scheduled_s,
            leave_reclaimed_s: r.leave_reclaimed_s,
            drops: Drops(&r.drops),
            layout: &r.layout,
            mobility: &r.mobility,
            oracle_slots: r.oracle_slots,
            oracle_goodput_per_s: r.oracle_goodput_per_s,
            local_goodput_per_s: r.local_goodput_per_s,
            local_efficiency: r.local_efficiency,
            oracle_aoi_mean_ms: r.oracle_aoi_mean_ms,
            local_aoi_mean_ms: r.local_aoi_mean_ms,
            oracle_played_goodput_per_s: r.oracle_played.map(|p| p.goodput_per_s),
            oracle_played_aoi_mean_ms: r.oracle_played.map(|p| p.aoi_mean_ms),
            oracle_played_collisions_per_s: r.oracle_played.map(|p| p.collisions_per_s),
            oracle_played_pairs_without_embedding: r
                .oracle_played
                .map(|p| p.pairs_without_embedding),
            local_efficiency_played: r
                .oracle_played
                .filter(|p| p.goodput_per_s > 0.0)
                .map(|p| r.local_goodput_per_s / p.goodput_per_s),
            two_hop_slot_conflicts: r.two_hop_slot_conflicts,
            merges: r.merges,
            merge_to_no_conflict_s: r.merge_to_no_conflict_s,
            merge_to_one_time_s: r.merge_to_one_time_s,
            merges_unresolved: r.merges_unresolved,
            parity_mean: r.parity_mean,
            parity_max: r.parity_max,
            node_collisions_per_s: &r.node_collisions_per_s,
            background: &r.background,
        }
    }
}

/// Drop counts as an object keyed by reason name, in the report's order.
struct Drops<'a>(&'a [(DropReason, u64)]);

impl Serialize for Drops<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_map(
            self.0
                .iter()
                .map(|(reason, count)| (reason.as_str(), count)),
        )
    }
}

/// serde_json's layout for the sweep file: the array one run per line, `": "` and `", "`
/// inside a run (arrays inside a run on its line too), and numbers as Rust prints them (`1`,
/// not `1.0`), so that the files in `sim-net/bench/` read, and diff, line by line.
#[derive(Default)]
struct RunPerLine {
    /// Arrays open: 1 inside the outer one.
    depth: usize,
}

impl serde_json::ser::Formatter for RunPerLine {
    fn begin_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.depth += 1;
        w.write_all(b"[")
    }

    fn begin_array_value<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        w.write_all(match (self.depth, first) {
            (1, true) => b"\n  ",
            (1, false) => b",\n  ",
            (_, true) => b"",
            (_, false) => b", ",
        })
    }

    fn end_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.depth -= 1;
        w.write_all(if self.depth == 0 { b"\n]" } else { b"]" })
    }

    fn begin_object_key<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        w.write_all(b": ")
    }

    fn write_f64<W: ?Sized + io::Write>(&mut self, w: &mut W, value: f64) -> io::Result<()> {
        write!(w, "{value}")
    }
}

/// The reports as a JSON array of objects, one per run (one per line).
pub fn json(reports: &[Report]) -> Result<String, serde_json::Error> {
    let records: Vec<Record<'_>> = reports.iter().map(Record::new).collect();
    let mut out = Vec::new();
    records.serialize(&mut serde_json::Serializer::with_formatter(
        &mut out,
        RunPerLine::default(),
    ))?;
    out.push(b'\n');
    // serde_json writes only UTF-8.
    Ok(String::from_utf8_lossy(&out).into_owned())
}

/// One row per run, aligned for a terminal (and valid Markdown).
pub fn table(reports: &[Report]) -> String {
    let mut out = String::from(
        "| scheduler | N | seed | B(N)/s | G/s | E | B_phys/s | E_phys | complete | AoI mean ms | AoI p99 ms | AoI ref ms | Jain | coll/s | qdrop/s | conv s | oracle/s | played/s | local/s | E_local | oracle AoI ms | local AoI ms | 2-hop conflicts | parity |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in reports {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.1} | {:.1} | {:.3} | {:.1} | {:.3} | {:.3} | {:.1} | {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {} | {:.1} | {} | {:.1} | {:.3} | {:.1} | {:.1} | {} | {:.2} |",
            r.scheduler,
            r.n,
            r.seed,
            r.bound_per_s,
            r.goodput_per_s,
            r.efficiency,
            r.bound_phys_per_s,
            r.efficiency_phys,
            r.complete_ratio,
            r.aoi_mean_ms,
            r.aoi_p99_ms,
            r.aoi_reference_ms,
            r.jain,
            r.collisions_per_s,
            r.queue_drops_per_s,
            r.convergence_s.map_or("-".into(), |c| format!("{c:.1}")),
            r.oracle_goodput_per_s,
            r.oracle_played
                .map_or("-".into(), |p| format!("{:.1}", p.goodput_per_s)),
            r.local_goodput_per_s,
            r.local_efficiency,
            r.oracle_aoi_mean_ms,
            r.local_aoi_mean_ms,
            r.two_hop_slot_conflicts,
            r.parity_mean,
        );
    }
    out
}

/// Mean over seeds of `f`, per scheduler and N, in order of first appearance.
fn series(reports: &[Report], f: impl Fn(&Report) -> f64) -> Vec<(String, Vec<(usize, f64)>)> {
    /// Per scheduler: (N, sum, count) points.
    type Sums = Vec<(String, Vec<(usize, f64, usize)>)>;
    let mut out: Sums = Vec::new();
    for r in reports {
        let idx = match out.iter().position(|(s, _)| *s == r.scheduler) {
            Some(i) => i,
            None => {
                out.push((r.scheduler.clone(), Vec::new()));
                out.len() - 1
            }
        };
        let points = &mut out[idx].1;
        match points.iter_mut().find(|p| p.0 == r.n) {
            Some(p) => {
                p.1 += f(r);
                p.2 += 1;
            }
            None => points.push((r.n, f(r), 1)),
        }
    }
    out.into_iter()
        .map(|(s, mut pts)| {
            pts.sort_by_key(|p| p.0);
            (
                s,
                pts.into_iter()
                    .map(|(n, sum, k)| (n, sum / k as f64))
                    .collect(),
            )
        })
        .collect()
}

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// Width of one panel, px.
const PANEL_W: f64 = 440.0;
/// Height of the figure, px.
const PANEL_H: f64 = 300.0;
/// Padding around each plot area, px.
const PAD: f64 = 55.0;

/// The plot's scales: N on both panels, E linear from 0 to 1.1, age in ms on a log scale
/// from 10^lo to 10^hi (whole decades covering every finite age, at least 1 ms to 10 ms).
struct Scales {
    max_n: f64,
    lo: f64,
    hi: f64,
}

impl Scales {
    fn new(reports: &[Report]) -> Scales {
        let max_n = reports.iter().map(|r| r.n).max().unwrap_or(2).max(2) as f64;
        let ages: Vec<f64> = reports
            .iter()
            .flat_map(|r| [r.aoi_mean_ms, r.aoi_reference_ms])
            .filter(|a| a.is_finite() && *a > 0.0)
            .collect();
        let (lo, hi) = (
            ages.iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
                .max(1.0)
                .log10()
                .floor(),
            ages.iter()
                .copied()
                .fold(1.0, f64::max)
                .log10()
                .ceil()
                .max(1.0),
        );
        let hi = if hi <= lo { lo + 1.0 } else { hi };
        Scales { max_n, lo, hi }
    }

    /// N to px in the panel whose left edge is `x0`.
    fn x(&self, n: f64, x0: f64) -> f64 {
        x0 + PAD + (n / self.max_n) * (PANEL_W - 1.5 * PAD)
    }

    /// Efficiency to px.
    fn y_eff(&self, e: f64) -> f64 {
        PANEL_H - PAD - (e.clamp(0.0, 1.1) / 1.1) * (PANEL_H - 1.7 * PAD)
    }

    /// Age (ms) to px.
    fn y_age(&self, a: f64) -> f64 {
        PANEL_H
            - PAD
            - ((a.max(1e-9).log10() - self.lo) / (self.hi - self.lo)).clamp(0.0, 1.0)
                * (PANEL_H - 1.7 * PAD)
    }
}

/// An SVG with two panels against N: efficiency E (linear, 0 to 1.1) and mean age of
/// information (log scale, ms) with each scheduler's round-robin reference dashed. Points are
/// means over seeds.
pub fn svg(reports: &[Report]) -> String {
    let scales = Scales::new(reports);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{PANEL_H}\" font-family=\"sans-serif\" font-size=\"11\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
        2.0 * PANEL_W
    );
    panels(&mut s, &scales);
    let lines = [
        (series(reports, |r| r.efficiency), 0.0, false),
        (series(reports, |r| r.aoi_mean_ms), PANEL_W, false),
        (series(reports, |r| r.aoi_reference_ms), PANEL_W, true),
    ];
    for (data, panel, dashed) in lines {
        for (k, (scheduler, pts)) in data.iter().enumerate() {
            line(&mut s, &scales, (k, scheduler), pts, panel, dashed);
        }
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" fill=\"#555\" text-anchor=\"end\">dashed: round-robin reference</text>\n</svg>",
        2.0 * PANEL_W - PAD / 2.0,
        0.9 * PAD
    );
    s
}

/// Both panels' titles, axes and N ticks, the efficiency grid and the age decades.
fn panels(s: &mut String, scales: &Scales) {
    let (w, h, pad) = (PANEL_W, PANEL_H, PAD);
    for (panel, title) in [
        (0.0, "efficiency E = G / B(N)"),
        (w, "mean age of information, ms (log)"),
    ] {
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"18\" font-size=\"13\">{title}</text>\n\
             <line x1=\"{x0}\" y1=\"{yb}\" x2=\"{x1}\" y2=\"{yb}\" stroke=\"black\"/>\n\
             <line x1=\"{x0}\" y1=\"{yb}\" x2=\"{x0}\" y2=\"{yt}\" stroke=\"black\"/>\n\
             <text x=\"{}\" y=\"{}\">robots N</text>",
            panel + pad,
            panel + w / 2.0,
            h - 12.0,
            x0 = panel + pad,
            x1 = panel + w - pad / 2.0,
            yb = h - pad,
            yt = 0.7 * pad,
        );
        let ticks: Vec<f64> = (0..=4)
            .map(|k| (scales.max_n * f64::from(k) / 4.0).round())
            .collect();
        for n in ticks {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{n}</text>",
                scales.x(n, panel),
                h - pad + 15.0
            );
        }
    }
    for e in [0.0, 0.25, 0.5, 0.75, 1.0] {
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{e}</text>\n\
             <line x1=\"{}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>",
            pad - 5.0,
            scales.y_eff(e) + 4.0,
            pad,
            w - pad / 2.0,
            y = scales.y_eff(e),
        );
    }
    for p in (scales.lo as i32)..=(scales.hi as i32) {
        let a = 10f64.powi(p);
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{a}</text>\n\
             <line x1=\"{}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>",
            w + pad - 5.0,
            scales.y_age(a) + 4.0,
            w + pad,
            2.0 * w - pad / 2.0,
            y = scales.y_age(a),
        );
    }
}

/// One scheduler's line (the `k`-th scheduler, in its colour) in the panel at `panel`: dashed for
/// the reference; solid lines get a dot per point and, on the efficiency panel, the legend
/// entry. Scheme names come from the scheduler registry (no characters to escape).
fn line(
    s: &mut String,
    scales: &Scales,
    (k, scheduler): (usize, &str),
    pts: &[(usize, f64)],
    panel: f64,
    dashed: bool,
) {
    let colour = COLOURS[k % COLOURS.len()];
    let y = |v: f64| {
        if panel == 0.0 {
            scales.y_eff(v)
        } else {
            scales.y_age(v)
        }
    };
    let path: Vec<String> = pts
        .iter()
        .filter(|p| p.1.is_finite())
        .map(|&(n, v)| format!("{:.1},{:.1}", scales.x(n as f64, panel), y(v)))
        .collect();
    let dash = if dashed {
        " stroke-dasharray=\"5,4\""
    } else {
        ""
    };
    let _ = writeln!(
        s,
        "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"{dash} points=\"{}\"/>",
        path.join(" ")
    );
    if dashed {
        return;
    }
    for p in &path {
        let (cx, cy) = p.split_once(',').unwrap_or(("0", "0"));
        let _ = writeln!(
            s,
            "<circle cx=\"{cx}\" cy=\"{cy}\" r=\"3\" fill=\"{colour}\"/>"
        );
    }
    if panel == 0.0 {
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" fill=\"{colour}\">{scheduler}</text>",
            PANEL_W - 1.6 * PAD,
            0.9 * PAD + 14.0 * k as f64
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(scheduler: &str, n: usize, e: f64) -> Report {
        Report {
            scheduler: scheduler.into(),
            n,
            seed: 1,
            phy_rate_mbps: 6,
            datagrams_per_embedding: 5,
            t_emb_s: 0.0094,
            capacity_per_s: 106.0,
            bound_per_s: 30.0,
            goodput_per_s: 30.0 * e,
            efficiency: e,
            access: "dcf".into(),
            interference_floor_dbm: f64::NEG_INFINITY,
            dtype: covis_protocol::Dtype::F16,
            capacity_phys_per_s: 120.0,
            bound_phys_per_s: 30.0,
            efficiency_phys: e,
            aoi_mean_ms: 80.0,
            aoi_p99_ms: 150.0,
            aoi_reference_ms: f64::INFINITY,
            jain: 1.0,
            collisions_per_s: 0.0,
            queue_drops_per_s: 0.0,
            convergence_s: None,
            complete_ratio: 1.0,
            join_scheduled_s: None,
            leave_reclaimed_s: None,
            drops: vec![(DropReason::Replayed, 2)],
            transmissions_per_s: 150.0,
            layout: "clique".into(),
            mobility: "static".into(),
            oracle_slots: 2.0,
            oracle_goodput_per_s: 60.0,
            local_goodput_per_s: 60.0 * e,
            local_efficiency: e,
            oracle_aoi_mean_ms: 70.0,
            local_aoi_mean_ms: 80.0,
            oracle_played: None,
            two_hop_slot_conflicts: 0,
            node_collisions_per_s: vec![0.5; n],
            merges: 0,
            merge_to_no_conflict_s: None,
            merge_to_one_time_s: None,
            merges_unresolved: 0,
            parity_mean: 1.0,
            parity_max: 1,
            wall_s: 0.5,
            background: BackgroundReport::default(),
        }
    }

    #[test]
    fn renders_json_table_and_svg() {
        let rs = [
            report("naive", 2, 0.75),
            report("naive", 2, 0.25),
            report("naive", 8, 0.5),
        ];
        let j = json(&rs).unwrap_or_else(|e| panic!("{e}"));
        assert!(j.starts_with("[\n  {\"scheduler\": \"naive\", \"n\": 2,"));
        assert!(j.contains("\"aoi_reference_ms\": null") && j.contains("\"convergence_s\": null"));
        assert!(j.contains("\"drops\": {\"replayed\": 2}, \"layout\": \"clique\""));
        assert!(j.contains(
            "\"node_collisions_per_s\": [0.5, 0.5], \"background\": null, \"bg_offered_per_s\": 0,"
        ));
        assert!(j.contains(
            "\"bg_delay_p99_ms\": null, \"bg_queue_drops_per_s\": 0, \"bg_collisions_per_s\": 0}"
        ));
        assert_eq!(j.matches("\"scheduler\"").count(), 3);
        assert_eq!(j.lines().count(), 5, "one run per line");
        assert_eq!(json(&[]).ok().as_deref(), Some("[\n]\n"));
        let mut odd = report("a\"b\\", 2, 1.0);
        odd.convergence_s = Some(f64::NAN);
        let parsed: serde_json::Value = serde_json::from_str(&json(&[odd]).unwrap_or_default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(parsed[0]["scheduler"], "a\"b\\");
        assert_eq!(parsed[0]["efficiency"], 1.0);
        assert_eq!(parsed[0]["efficiency_phys"], 1.0);
        assert_eq!(parsed[0]["access"], "dcf");
        assert_eq!(parsed[0]["dtype"], "f16");
        assert!(parsed[0]["convergence_s"].is_null());
        assert_eq!(table(&rs).lines().count(), 5);
        let s = svg(&rs);
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        let means = series(&rs, |r| r.efficiency);
        assert_eq!(means, vec![("naive".to_string(), vec![(2, 0.5), (8, 0.5)])]);
        assert!(svg(&[]).contains("</svg>"));
    }

    #[test]
    fn the_played_oracle_in_json_and_table() {
        let mut played = report("tdma", 4, 0.5);
        played.oracle_played = Some(crate::played::PlayedOracle {
            goodput_per_s: 40.0,
            aoi_mean_ms: 95.0,
            collisions_per_s: 2.5,
            pairs_without_embedding: 1,
        });
        let mut silent = played.clone();
        silent.oracle_played = silent.oracle_played.map(|p| crate::played::PlayedOracle {
            goodput_per_s: 0.0,
            ..p
        });
        let rs = [report("tdma", 4, 0.5), played, silent];
        let parsed: serde_json::Value =
            serde_json::from_str(&json(&rs).unwrap_or_default()).unwrap_or_else(|e| panic!("{e}"));
        assert!(parsed[0]["oracle_played_goodput_per_s"].is_null());
        assert!(parsed[0]["local_efficiency_played"].is_null());
        let p = &parsed[1];
        assert_eq!(p["oracle_played_goodput_per_s"], 40.0);
        assert_eq!(p["oracle_played_aoi_mean_ms"], 95.0);
        assert_eq!(p["oracle_played_collisions_per_s"], 2.5);
        assert_eq!(p["oracle_played_pairs_without_embedding"], 1);
        // Local goodput 60 x 0.5 = 30 against 40 played.
        assert_eq!(p["local_efficiency_played"], 0.75);
        // Nothing played through: no ratio.
        assert!(parsed[2]["local_efficiency_played"].is_null());
        let t = table(&rs);
        let column = |line: &str| line.split(" | ").nth(17).map(str::to_owned);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(column(lines[0]).as_deref(), Some("played/s"));
        assert_eq!(column(lines[2]).as_deref(), Some("-"));
        assert_eq!(column(lines[3]).as_deref(), Some("40.0"));
    }
}
