//! The `--bev` panel of `covis-swarm --plot`: for some robots, their latest scored grid as
//! three 60 x 60 pictures side by side (the true occupancy, the own view alone, the daemon's
//! grid with the neighbours' views), each in the robot's frame: row 0 (forward) at the top,
//! column 0 (left) at the left, the robot a small triangle at the centre pointing forward.
//!
//! Invariants: bounded size (each row of a grid is drawn as runs of occupied cells, at most
//! 30 rects per row, [`MAX_PANELS`] robots); any grid that is not 60 x 60 is drawn empty.

use std::fmt::Write as _;

/// Robots drawn at most.
pub const MAX_PANELS: usize = 4;
/// Cells per side.
const CELLS: usize = 60;
/// Pixels per cell.
const CELL_PX: f64 = 2.0;
/// Height of one robot's row of pictures, label included, px.
const ROW_H: f64 = CELLS as f64 * CELL_PX + 34.0;

/// One robot's latest scored grid.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BevPanel {
    /// Label, e.g. "robot 2".
    pub name: String,
    /// When it was scored, run seconds.
    pub t: f64,
    /// The contributing peers.
    pub peers: Vec<u32>,
    /// The robot's pooled IoU, own view and with neighbours.
    pub iou_own: f64,
    /// With neighbours.
    pub iou_team: f64,
    /// 60 x 60 cells, row-major: the truth, the own view, the daemon's grid.
    pub truth: Vec<bool>,
    /// Own view only.
    pub own: Vec<bool>,
    /// With neighbours.
    pub team: Vec<bool>,
}

/// The panel's height for `panels` (0 when there is nothing to draw), px.
pub fn height(panels: &[BevPanel]) -> f64 {
    match panels.len().min(MAX_PANELS) {
        0 => 0.0,
        n => 30.0 + n as f64 * ROW_H,
    }
}

/// Draws the panel with its top edge at `top`, `left` px from the left; `escape` escapes text.
pub fn draw(s: &mut String, panels: &[BevPanel], top: f64, left: f64, escape: fn(&str) -> String) {
    if panels.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "<text x=\"{left}\" y=\"{:.1}\" font-size=\"13\">BEV grids in each robot's frame (forward up, 6 m x 6 m; oracle BEV pair: checks pipeline, frames and timing, not a learned model)</text>",
        top + 14.0
    );
    let side = CELLS as f64 * CELL_PX;
    for (k, p) in panels.iter().take(MAX_PANELS).enumerate() {
        let y = top + 30.0 + k as f64 * ROW_H;
        let peers: Vec<String> = p.peers.iter().map(u32::to_string).collect();
        let _ = writeln!(
            s,
            "<text x=\"{left}\" y=\"{:.1}\">{} at {:.1} s: IoU own view {:.3}, with neighbours {:.3} (peers {})</text>",
            y + 10.0,
            escape(&p.name),
            p.t,
            p.iou_own,
            p.iou_team,
            if peers.is_empty() { "none".to_owned() } else { peers.join(", ") }
        );
        let pictures = [
            ("true occupancy", &p.truth, "#555"),
            ("own view", &p.own, "#1f77b4"),
            ("with neighbours", &p.team, "#d62728"),
        ];
        for (j, (label, cells, colour)) in pictures.into_iter().enumerate() {
            let x = left + j as f64 * (side + 40.0);
            let y0 = y + 18.0;
            let _ = writeln!(
                s,
                "<rect x=\"{x:.1}\" y=\"{y0:.1}\" width=\"{side}\" height=\"{side}\" fill=\"#f6f6f6\" stroke=\"#999\"/>\n\
                 <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#555\">{label}</text>",
                x + side + 4.0,
                y0 + 10.0
            );
            if cells.len() == CELLS * CELLS {
                cell_runs(s, cells, x, y0, colour);
            }
            // The robot, pointing forward (up).
            let (cx, cy) = (x + side / 2.0, y0 + side / 2.0);
            let _ = writeln!(
                s,
                "<path d=\"M{:.1},{:.1} L{:.1},{:.1} L{:.1},{:.1} Z\" fill=\"black\"/>",
                cx,
                cy - 4.0,
                cx - 3.0,
                cy + 3.0,
                cx + 3.0,
                cy + 3.0
            );
        }
    }
}

/// The occupied cells of each row as rects, one per run.
fn cell_runs(s: &mut String, cells: &[bool], x: f64, y: f64, colour: &str) {
    for (r, row) in cells.chunks_exact(CELLS).enumerate() {
        let mut c = 0;
        while c < CELLS {
            if !row[c] {
                c += 1;
                continue;
            }
            let start = c;
            while c < CELLS && row[c] {
                c += 1;
            }
            let _ = writeln!(
                s,
                "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{CELL_PX}\" fill=\"{colour}\"/>",
                x + start as f64 * CELL_PX,
                y + r as f64 * CELL_PX,
                (c - start) as f64 * CELL_PX
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_drawn_as_runs_and_odd_grids_as_empty() {
        let mut cells = vec![false; CELLS * CELLS];
        cells[0..3].iter_mut().for_each(|c| *c = true);
        cells[CELLS + 10] = true;
        let panel = BevPanel {
            name: "robot <2>".into(),
            truth: cells.clone(),
            own: vec![true; 7],
            team: cells,
            ..BevPanel::default()
        };
        let mut s = String::new();
        draw(&mut s, &[panel], 0.0, 60.0, |t| {
            t.replace('<', "&lt;").replace('>', "&gt;")
        });
        // Two runs in each of truth and team, the odd own grid drawn empty.
        let occupied = s.matches("height=\"2\"").count();
        assert_eq!(occupied, 4, "{s}");
        assert!(s.contains("width=\"6.0\""), "a run of 3 cells");
        assert!(s.contains("robot &lt;2&gt;"));
        assert_eq!(height(&[]), 0.0);
        let mut none = String::new();
        draw(&mut none, &[], 0.0, 60.0, |t| t.to_owned());
        assert!(none.is_empty());
    }
}
