//! `covis-sim sweep`: runs every (scheduler, N, seed), and renders the reports as a table, as
//! JSON and as an SVG plot of efficiency and mean age against N.
//!
//! Invariant: the JSON and the SVG depend only on the reports' simulated figures (never on
//! wall-clock time), so the same sweep gives the same files byte for byte.

use std::fmt::Write as _;

use crate::swarm::Report;

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "null".into()
    }
}

/// The reports as a JSON array of objects, one per run.
pub fn json(reports: &[Report]) -> String {
    let mut out = String::from("[\n");
    for (k, r) in reports.iter().enumerate() {
        let drops: Vec<String> = r
            .drops
            .iter()
            .map(|(reason, c)| format!("\"{}\": {c}", reason.as_str()))
            .collect();
        let _ = writeln!(
            out,
            "  {{\"scheduler\": \"{}\", \"n\": {}, \"seed\": {}, \"phy_rate_mbps\": {}, \
             \"datagrams_per_embedding\": {}, \"t_emb_ms\": {}, \"capacity_per_s\": {}, \
             \"bound_per_s\": {}, \"goodput_per_s\": {}, \"efficiency\": {}, \"aoi_mean_ms\": {}, \
             \"aoi_p99_ms\": {}, \"aoi_reference_ms\": {}, \"jain\": {}, \"collisions_per_s\": {}, \
             \"queue_drops_per_s\": {}, \"transmissions_per_s\": {}, \"convergence_s\": {}, \
             \"complete_ratio\": {}, \"join_scheduled_s\": {}, \"leave_reclaimed_s\": {}, \
             \"drops\": {{{}}}}}{}",
            r.scheduler,
            r.n,
            r.seed,
            r.phy_rate_mbps,
            r.datagrams_per_embedding,
            num(r.t_emb_s * 1e3),
            num(r.capacity_per_s),
            num(r.bound_per_s),
            num(r.goodput_per_s),
            num(r.efficiency),
            num(r.aoi_mean_ms),
            num(r.aoi_p99_ms),
            num(r.aoi_reference_ms),
            num(r.jain),
            num(r.collisions_per_s),
            num(r.queue_drops_per_s),
            num(r.transmissions_per_s),
            r.convergence_s.map_or("null".into(), num),
            num(r.complete_ratio),
            r.join_scheduled_s.map_or("null".into(), num),
            r.leave_reclaimed_s.map_or("null".into(), num),
            drops.join(", "),
            if k + 1 < reports.len() { "," } else { "" },
        );
    }
    out.push_str("]\n");
    out
}

/// One row per run, aligned for a terminal (and valid Markdown).
pub fn table(reports: &[Report]) -> String {
    let mut out = String::from(
        "| scheduler | N | seed | B(N)/s | G/s | E | AoI mean ms | AoI p99 ms | AoI ref ms | Jain | coll/s | qdrop/s | conv s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in reports {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {} |",
            r.scheduler,
            r.n,
            r.seed,
            r.bound_per_s,
            r.goodput_per_s,
            r.efficiency,
            r.aoi_mean_ms,
            r.aoi_p99_ms,
            r.aoi_reference_ms,
            r.jain,
            r.collisions_per_s,
            r.queue_drops_per_s,
            r.convergence_s.map_or("-".into(), |c| format!("{c:.1}")),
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

/// An SVG with two panels against N: efficiency E (linear, 0 to 1.1) and mean age of
/// information (log scale, ms) with each scheduler's round-robin reference dashed. Points are
/// means over seeds.
pub fn svg(reports: &[Report]) -> String {
    let (w, h, pad) = (440.0, 300.0, 55.0);
    let max_n = reports.iter().map(|r| r.n).max().unwrap_or(2).max(2) as f64;
    let x = |n: f64, x0: f64| x0 + pad + (n / max_n) * (w - 1.5 * pad);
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
    let y_eff = |e: f64| h - pad - (e.clamp(0.0, 1.1) / 1.1) * (h - 1.7 * pad);
    let y_age = |a: f64| {
        h - pad - ((a.max(1e-9).log10() - lo) / (hi - lo)).clamp(0.0, 1.0) * (h - 1.7 * pad)
    };
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
        2.0 * w
    );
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
            .map(|k| (max_n * f64::from(k) / 4.0).round())
            .collect();
        for n in ticks {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{n}</text>",
                x(n, panel),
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
            y_eff(e) + 4.0,
            pad,
            w - pad / 2.0,
            y = y_eff(e),
        );
    }
    for p in (lo as i32)..=(hi as i32) {
        let a = 10f64.powi(p);
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{a}</text>\n\
             <line x1=\"{}\" y1=\"{y:.1}\" x2=\"{}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>",
            w + pad - 5.0,
            y_age(a) + 4.0,
            w + pad,
            2.0 * w - pad / 2.0,
            y = y_age(a),
        );
    }
    let lines = [
        (series(reports, |r| r.efficiency), 0.0, false),
        (series(reports, |r| r.aoi_mean_ms), w, false),
        (series(reports, |r| r.aoi_reference_ms), w, true),
    ];
    for (data, panel, dashed) in lines {
        for (k, (scheduler, pts)) in data.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let y = |v: f64| if panel == 0.0 { y_eff(v) } else { y_age(v) };
            let path: Vec<String> = pts
                .iter()
                .filter(|p| p.1.is_finite())
                .map(|&(n, v)| format!("{:.1},{:.1}", x(n as f64, panel), y(v)))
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
            if !dashed {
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
                        w - 1.6 * pad,
                        0.9 * pad + 14.0 * k as f64
                    );
                }
            }
        }
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" fill=\"#555\" text-anchor=\"end\">dashed: round-robin reference</text>\n</svg>",
        2.0 * w - pad / 2.0,
        0.9 * pad
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use covis_protocol::DropReason;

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
            wall_s: 0.5,
        }
    }

    #[test]
    fn renders_json_table_and_svg() {
        let rs = [
            report("naive", 2, 0.75),
            report("naive", 2, 0.25),
            report("naive", 8, 0.5),
        ];
        let j = json(&rs);
        assert!(j.starts_with("[\n  {\"scheduler\": \"naive\", \"n\": 2,"));
        assert!(j.contains("\"aoi_reference_ms\": null") && j.contains("\"convergence_s\": null"));
        assert!(j.contains("\"drops\": {\"replayed\": 2}}"));
        assert_eq!(j.matches("\"scheduler\"").count(), 3);
        assert_eq!(table(&rs).lines().count(), 5);
        let s = svg(&rs);
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        let means = series(&rs, |r| r.efficiency);
        assert_eq!(means, vec![("naive".to_string(), vec![(2, 0.5), (8, 0.5)])]);
        assert!(svg(&[]).contains("</svg>"));
    }
}
