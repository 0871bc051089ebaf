//! `covis-swarm --plot FILE.svg`: the tracking figure of a swarm run, after the one in the
//! CoViS-Net paper, as a self-contained SVG document (no external resources, no scripts).
//!
//! The figure has two panels, and a third with `--bev`:
//!
//! 1. **Top-down trajectories.** For each robot its true path (solid line, a hollow circle
//!    at its start); for each follower also its desired path (thin dashed line, the leader's
//!    true pose composed with the formation offset) and where it believed the leader was,
//!    mapped into the world (small semi-transparent dots). The view is from above (+Y) in the
//!    project's world frame (Habitat's: Y up, metres, see `docs/models.md`): world x points
//!    right and world z points **down the page**, which is exactly what an observer above the
//!    plane sees in that right-handed frame. The panel has an equal aspect ratio: one metre
//!    is the same number of pixels along x and z.
//! 2. **Tracking error over time**, one line per follower, in metres. Optional event markers
//!    (dashed vertical lines with a label, e.g. "robot 3 killed") and, per follower, a light
//!    band in its colour wherever it went more than [`NO_ESTIMATE_GAP_S`] without a usable
//!    estimate of the leader (an `estimated_leader` sample with a non-finite x or z counts as
//!    none, so a producer marks unreliable spells by writing NaN or by leaving samples out).
//! 3. **BEV grids** (`--bev`, [`crate::bev_plot`]): some robots' latest grids beside the truth
//!    and their own view; the obstacles are then drawn in the trajectory panel (grey).
//!
//! Invariants:
//!
//! - The output depends only on the [`PlotData`] given (never on wall-clock time), so the
//!   same run gives the same file byte for byte.
//! - The document is always well-formed, whatever the input: non-finite values (NaN, ±inf)
//!   are skipped, text is escaped for XML, empty inputs give a valid document with a note.
//! - Size is bounded independently of the run's length: each polyline keeps at most
//!   [`MAX_LINE_POINTS`] points (consecutive points closer than half a pixel are merged first,
//!   the tracking error is then decimated min/max so that spikes survive, paths by stride)
//!   and each robot at most [`MAX_ESTIMATE_DOTS`] estimate dots; coordinates are written with
//!   one decimal (tenths of a pixel). A 60 s run at 50 samples/s for 16 robots stays well
//!   under 1 MB.
//! - Colours: the leader is black; followers take [`PALETTE`] in their order of appearance
//!   (leaders skipped), cycling after ten. Style conventions (white background, sans-serif
//!   11 px, 13 px panel titles, `#ddd` grid, `5,4` dashes) follow `covis-sim sweep`'s plot.
//! - Bounds are automatic with a margin, from the true and desired paths; estimates widen
//!   them by at most half the span of those (so that one wild estimate cannot shrink the
//!   figure to a dot), and estimate dots outside the panel are left out and counted in a note.

use std::fmt::Write as _;

/// One robot's traces, in world metres and seconds since the start of the run.
///
/// Convention: positions are on the ground plane of the world frame (Y up), `x` and `z` as in
/// [`covis_inference::oracle::PlanarPose`]; the plot shows x to the right and z down the page
/// (a view from above). Samples are expected in time order; non-finite values are skipped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotTrace {
    /// Label shown in the legend, e.g. "leader", "robot 2" (escaped; long names shortened).
    pub name: String,
    /// Whether this robot is the (a) leader: drawn in black, and not given a palette colour.
    pub is_leader: bool,
    /// True position over time: (t seconds, x metres, z metres).
    pub truth: Vec<(f64, f64, f64)>,
    /// Desired position (formation slot) over time: (t, x, z); empty for the leader.
    pub desired: Vec<(f64, f64, f64)>,
    /// Where this robot believed the leader was, mapped into the world: (t, x, z); empty for
    /// the leader. A sample with non-finite x or z counts as "no usable estimate" at t.
    pub estimated_leader: Vec<(f64, f64, f64)>,
    /// Position tracking error over time: (t seconds, metres); empty for the leader.
    pub tracking_error: Vec<(f64, f64)>,
}

/// An event to mark on the time axis of the error panel, e.g. "robot 3 killed".
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Marker {
    /// When it happened, seconds since the start of the run.
    pub t: f64,
    /// Short label drawn next to the marker line (escaped).
    pub label: String,
}

/// Everything one figure shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlotData {
    /// Title at the top of the figure (escaped), e.g. "figure-8, 4 robots, seed 1".
    pub title: String,
    /// The robots, in legend order (the first 16 are listed in the legend).
    pub robots: Vec<RobotTrace>,
    /// Events to mark on the error panel's time axis.
    pub markers: Vec<Marker>,
    /// Obstacles (`--bev`): world rectangles `[x0, z0, x1, z1]`, metres.
    pub obstacles: Vec<[f64; 4]>,
    /// BEV grids (`--bev`), drawn in a third panel.
    pub bev: Vec<crate::bev_plot::BevPanel>,
}

/// Follower colours, in order (the `covis-sim sweep` palette extended to ten).
pub const PALETTE: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
    "#bcbd22", "#7f7f7f",
];
/// The leader's colour.
pub const LEADER_COLOUR: &str = "#000000";
/// The most points one polyline keeps after decimation.
pub const MAX_LINE_POINTS: usize = 1200;
/// The most estimate dots drawn for one robot.
pub const MAX_ESTIMATE_DOTS: usize = 600;
/// The most robots listed in the legend; the rest are summed up as "+ k more".
pub const MAX_LEGEND: usize = 16;
/// A follower without a usable leader estimate for longer than this (seconds) gets a band.
pub const NO_ESTIMATE_GAP_S: f64 = 1.0;

/// Longest legend name, in characters, before it is shortened with an ellipsis.
const MAX_NAME_CHARS: usize = 28;
/// Document width, px.
const WIDTH: f64 = 880.0;
/// Left edge of both panels' plot areas (room for the tick labels), px.
const LEFT: f64 = 60.0;
/// Trajectory plot area: width, and the bounds of its height, px.
const TRAJ_W: f64 = 560.0;
const TRAJ_H_MIN: f64 = 200.0;
const TRAJ_H_MAX: f64 = 560.0;
/// Top of the trajectory plot area, px.
const TRAJ_TOP: f64 = 52.0;
/// Error plot area, px.
const ERR_W: f64 = WIDTH - LEFT - 25.0;
const ERR_H: f64 = 180.0;
/// Legend: left edge and row height, px.
const LEGEND_X: f64 = LEFT + TRAJ_W + 30.0;
const LEGEND_ROW: f64 = 14.0;
/// Rows of the style key under the robots in the legend.
const KEY_ROWS: usize = 5;
/// Smallest span of the trajectory view, metres (a static swarm still gets a sensible view).
const MIN_SPAN_M: f64 = 1.0;
/// Margin around the trajectory data, as a share of its larger span.
const MARGIN: f64 = 0.06;
/// Points closer than this (px, along both axes) to the last kept one are merged into it.
const MERGE_PX: f64 = 0.5;

/// `text` escaped for XML character data and attribute values; characters that XML 1.0 does
/// not allow at all (most C0 controls, U+FFFE, U+FFFF) become U+FFFD.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(' '),
            c if (c as u32) < 0x20 || c == '\u{fffe}' || c == '\u{ffff}' => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
    out
}

/// `name` shortened to [`MAX_NAME_CHARS`] characters (with an ellipsis), then escaped.
fn legend_name(name: &str) -> String {
    if name.chars().count() <= MAX_NAME_CHARS {
        escape(name)
    } else {
        let short: String = name.chars().take(MAX_NAME_CHARS - 1).collect();
        escape(&short) + "\u{2026}"
    }
}

/// One colour per robot: black for leaders, the palette cycling over followers.
fn colours(robots: &[RobotTrace]) -> Vec<&'static str> {
    let mut k = 0;
    robots
        .iter()
        .map(|r| {
            if r.is_leader {
                LEADER_COLOUR
            } else {
                k += 1;
                PALETTE[(k - 1) % PALETTE.len()]
            }
        })
        .collect()
}

/// The (x, z) of the samples whose x and z are finite.
fn finite_xz(v: &[(f64, f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    v.iter()
        .filter(|p| p.1.is_finite() && p.2.is_finite())
        .map(|p| (p.1, p.2))
}

/// The (t, e) of the samples where both are finite.
fn finite_te(v: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    v.iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .copied()
}

/// A step of 1, 2 or 5 times a power of ten, at least `raw`.
fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(raw.log10().floor());
    let f = raw / p;
    let m = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * p
}

/// Multiples of `step` within [lo, hi] (at most 200 of them).
fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step - 1e-9).ceil();
    (0..200)
        .map(|k| (first + f64::from(k)) * step)
        .take_while(|v| *v <= hi + step * 1e-9)
        .collect()
}

/// A tick label for `v` on an axis with this `step`: as many decimals as the step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = (-(step.log10() + 1e-9).floor()).clamp(0.0, 6.0) as usize;
    let s = format!("{v:.decimals$}");
    // No "-0" or "-0.00".
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Drops points within [`MERGE_PX`] of the last kept one, keeping the very last point.
fn merge_close(px: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(px.len().min(4 * MAX_LINE_POINTS));
    for &p in px {
        if let Some(&q) = out.last() {
            if (p.0 - q.0).abs() < MERGE_PX && (p.1 - q.1).abs() < MERGE_PX {
                continue;
            }
        }
        out.push(p);
    }
    if let (Some(&last), Some(&kept)) = (px.last(), out.last()) {
        if last != kept {
            out.push(last);
        }
    }
    out
}

/// At most `cap` (at least 2) of `v`, evenly spaced, first and last included.
fn stride<T: Copy>(v: &[T], cap: usize) -> Vec<T> {
    let cap = cap.max(2);
    let n = v.len();
    if n <= cap {
        return v.to_vec();
    }
    (0..cap).map(|i| v[i * (n - 1) / (cap - 1)]).collect()
}

/// At most `cap` points of a time series: the first, the last, and per bucket of consecutive
/// samples its lowest and highest value (in time order), so that spikes survive.
fn min_max(v: &[(f64, f64)], cap: usize) -> Vec<(f64, f64)> {
    let n = v.len();
    if n <= cap.max(4) {
        return v.to_vec();
    }
    let buckets = (cap.max(4) - 2) / 2;
    let mut out = Vec::with_capacity(cap);
    out.push(v[0]);
    for b in 0..buckets {
        let (a, z) = (1 + b * (n - 2) / buckets, 1 + (b + 1) * (n - 2) / buckets);
        if a >= z {
            continue;
        }
        let (mut lo, mut hi) = (a, a);
        for i in a..z {
            if v[i].1 < v[lo].1 {
                lo = i;
            }
            if v[i].1 > v[hi].1 {
                hi = i;
            }
        }
        out.push(v[lo.min(hi)]);
        if lo != hi {
            out.push(v[lo.max(hi)]);
        }
    }
    out.push(v[n - 1]);
    out
}

/// A vertical grid line from `top` to `bottom` at `x`, labelled below.
fn vertical_grid_line(s: &mut String, x: f64, top: f64, bottom: f64, label: &str) {
    let _ = writeln!(
        s,
        "<line x1=\"{x:.1}\" y1=\"{top:.1}\" x2=\"{x:.1}\" y2=\"{bottom:.1}\" stroke=\"#ddd\"/>\n\
         <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{label}</text>",
        bottom + 15.0,
    );
}

/// A horizontal grid line from the panels' left edge to `right` at `y`, labelled left.
fn horizontal_grid_line(s: &mut String, y: f64, right: f64, label: &str) {
    let _ = writeln!(
        s,
        "<line x1=\"{LEFT}\" y1=\"{y:.1}\" x2=\"{right:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>",
        LEFT - 5.0,
        y + 4.0,
    );
}

/// Writes `pts` as an SVG `points` list, one decimal.
fn push_points(s: &mut String, pts: &[(f64, f64)]) {
    for (i, (x, y)) in pts.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{x:.1},{y:.1}");
    }
}

/// A bounding box in world metres; empty until a point is added.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    x0: f64,
    x1: f64,
    z0: f64,
    z1: f64,
}

impl Bounds {
    fn empty() -> Self {
        Bounds {
            x0: f64::INFINITY,
            x1: f64::NEG_INFINITY,
            z0: f64::INFINITY,
            z1: f64::NEG_INFINITY,
        }
    }

    fn is_empty(&self) -> bool {
        self.x0 > self.x1 || self.z0 > self.z1
    }

    fn add(&mut self, (x, z): (f64, f64)) {
        self.x0 = self.x0.min(x);
        self.x1 = self.x1.max(x);
        self.z0 = self.z0.min(z);
        self.z1 = self.z1.max(z);
    }
}

/// The trajectory panel's mapping from world metres to px, with one scale on both axes.
#[derive(Debug, Clone, Copy)]
struct Frame {
    /// World x and z at the plot area's top-left corner.
    x0: f64,
    z0: f64,
    /// Pixels per metre, the same along x and z.
    scale: f64,
    /// Plot area height, px (its width is [`TRAJ_W`]).
    h: f64,
}

impl Frame {
    /// The view of `b` (non-empty) with a margin, at least [`MIN_SPAN_M`] wide and tall, in a
    /// plot area [`TRAJ_W`] wide and between `min_h` and [`TRAJ_H_MAX`] high: the height
    /// follows the data's aspect within those bounds, and the shorter side's range is widened
    /// so that the scale is the same on both axes.
    fn fit(b: Bounds, min_h: f64) -> Self {
        let (sx, sz) = (b.x1 - b.x0, b.z1 - b.z0);
        let m = MARGIN * sx.max(sz);
        let sx = (sx + 2.0 * m).max(MIN_SPAN_M);
        let sz = (sz + 2.0 * m).max(MIN_SPAN_M);
        let h = (TRAJ_W * sz / sx).clamp(min_h.min(TRAJ_H_MAX), TRAJ_H_MAX);
        let scale = (TRAJ_W / sx).min(h / sz);
        let (cx, cz) = ((b.x0 + b.x1) / 2.0, (b.z0 + b.z1) / 2.0);
        Frame {
            x0: cx - TRAJ_W / scale / 2.0,
            z0: cz - h / scale / 2.0,
            scale,
            h,
        }
    }

    /// World (x, z) to px: x to the right, z down the page.
    fn map(&self, (x, z): (f64, f64)) -> (f64, f64) {
        (
            LEFT + (x - self.x0) * self.scale,
            TRAJ_TOP + (z - self.z0) * self.scale,
        )
    }

    /// Whether px point `p` is inside the plot area.
    fn contains(&self, p: (f64, f64)) -> bool {
        (LEFT..=LEFT + TRAJ_W).contains(&p.0) && (TRAJ_TOP..=TRAJ_TOP + self.h).contains(&p.1)
    }
}

/// The trajectory bounds: true and desired paths, widened by the estimates by at most half
/// their span (or [`MIN_SPAN_M`]) on each side. Falls back to the estimates alone.
fn trajectory_bounds(robots: &[RobotTrace]) -> Bounds {
    let mut core = Bounds::empty();
    for r in robots {
        finite_xz(&r.truth)
            .chain(finite_xz(&r.desired))
            .for_each(|p| core.add(p));
    }
    let mut all = core;
    if core.is_empty() {
        for r in robots {
            finite_xz(&r.estimated_leader).for_each(|p| all.add(p));
        }
        return all;
    }
    let gx = (0.5 * (core.x1 - core.x0)).max(MIN_SPAN_M);
    let gz = (0.5 * (core.z1 - core.z0)).max(MIN_SPAN_M);
    for r in robots {
        for (x, z) in finite_xz(&r.estimated_leader) {
            all.add((
                x.clamp(core.x0 - gx, core.x1 + gx),
                z.clamp(core.z0 - gz, core.z1 + gz),
            ));
        }
    }
    all
}

/// Time spans (seconds) in which follower `r` had no usable leader estimate for longer than
/// [`NO_ESTIMATE_GAP_S`], within the span of its tracking error and estimate samples; spans
/// closer than `merge_s` are merged (which bounds their number).
fn no_estimate_spans(r: &RobotTrace, merge_s: f64) -> Vec<(f64, f64)> {
    let times = r
        .tracking_error
        .iter()
        .map(|p| p.0)
        .chain(r.estimated_leader.iter().map(|p| p.0))
        .filter(|t| t.is_finite());
    let (start, end) = times.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
        (a.min(t), b.max(t))
    });
    if start > end {
        return Vec::new();
    }
    let mut est: Vec<f64> = r
        .estimated_leader
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .map(|p| p.0)
        .collect();
    est.sort_by(f64::total_cmp);
    let mut spans: Vec<(f64, f64)> = Vec::new();
    let mut prev = start;
    for t in est.into_iter().chain([end]) {
        if t - prev > NO_ESTIMATE_GAP_S {
            match spans.last_mut() {
                Some(last) if prev - last.1 < merge_s => last.1 = t,
                _ => spans.push((prev, t)),
            }
        }
        prev = prev.max(t);
    }
    spans
}

/// Renders a self-contained SVG document (no external resources, no scripts): the
/// top-down trajectories above, the tracking error over time below (see the module
/// documentation for what is drawn and the invariants). Never panics on odd input: no
/// robots, robots without points, or non-finite values all give a valid document, with a
/// note where there is nothing to draw.
pub fn render(data: &PlotData) -> String {
    let title = escape(&data.title);
    if data.robots.is_empty() {
        return empty_document(&title);
    }
    let robots = &data.robots;
    let colours = colours(robots);
    let mut bounds = trajectory_bounds(robots);
    for o in data
        .obstacles
        .iter()
        .filter(|o| o.iter().all(|v| v.is_finite()))
    {
        bounds.add((o[0], o[1]));
        bounds.add((o[2], o[3]));
    }
    let frame = Frame::fit(
        if bounds.is_empty() {
            Bounds {
                x0: 0.0,
                x1: 0.0,
                z0: 0.0,
                z1: 0.0,
            }
        } else {
            bounds
        },
        TRAJ_H_MIN.max(legend_rows(robots.len()) as f64 * LEGEND_ROW + 8.0),
    );
    let axes = ErrorAxes::fit(data, TRAJ_TOP + frame.h + 72.0);
    let bev_top = axes.bottom + 62.0;
    let mut doc = Document::new(&title, bev_top + crate::bev_plot::height(&data.bev));
    doc.trajectory_grid(&frame, bounds.is_empty());
    doc.obstacles(&data.obstacles, &frame);
    doc.estimate_dots(robots, &colours, &frame);
    doc.paths(robots, &colours, &frame);
    doc.legend(robots, &colours);
    doc.error_grid(robots, &colours, &axes);
    doc.error_lines(robots, &colours, &axes);
    doc.markers(&data.markers, &axes);
    crate::bev_plot::draw(&mut doc.s, &data.bev, bev_top, LEFT, escape);
    doc.finish(&axes)
}

/// The document for a figure without robots: the title and a note.
fn empty_document(title: &str) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"480\" height=\"90\" viewBox=\"0 0 480 90\" font-family=\"sans-serif\" font-size=\"11\">\n\
         <title>{title}</title>\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"20\" y=\"24\" font-size=\"14\" font-weight=\"bold\">{title}</text>\n\
         <text x=\"20\" y=\"56\" fill=\"#555\">no robots to plot</text>\n\
         </svg>\n"
    )
}

/// Rows the legend takes for `robots` robots: the listed ones, the "+ k more" line, a blank
/// row and the style key.
fn legend_rows(robots: usize) -> usize {
    robots.min(MAX_LEGEND) + usize::from(robots > MAX_LEGEND) + 1 + KEY_ROWS
}

/// The error panel's mapping from (seconds, metres) to px.
#[derive(Debug, Clone, Copy)]
struct ErrorAxes {
    /// Time range, seconds (starts at 0 or earlier).
    t0: f64,
    t1: f64,
    /// Error range, metres (with 8 % headroom above the largest error).
    e_lo: f64,
    e_hi: f64,
    /// The panel's top and bottom edges, px.
    top: f64,
    bottom: f64,
    /// Whether any follower has a finite tracking error sample.
    has_errors: bool,
}

impl ErrorAxes {
    /// The axes for `data`, the panel's top edge at `top`: time range from the errors and
    /// markers (else the true paths, else 0 to 1 s).
    fn fit(data: &PlotData, top: f64) -> Self {
        let robots = &data.robots;
        let (mut t0, mut t1) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut e_lo, mut e_hi) = (0.0f64, f64::NEG_INFINITY);
        for r in robots {
            for (t, e) in finite_te(&r.tracking_error) {
                (t0, t1) = (t0.min(t), t1.max(t));
                (e_lo, e_hi) = (e_lo.min(e), e_hi.max(e));
            }
        }
        let has_errors = e_hi.is_finite();
        for m in data.markers.iter().filter(|m| m.t.is_finite()) {
            (t0, t1) = (t0.min(m.t), t1.max(m.t));
        }
        if t0 > t1 {
            for r in robots {
                for t in r.truth.iter().map(|p| p.0).filter(|t| t.is_finite()) {
                    (t0, t1) = (t0.min(t), t1.max(t));
                }
            }
        }
        if t0 > t1 {
            (t0, t1) = (0.0, 1.0);
        }
        t0 = t0.min(0.0);
        if t1 - t0 < 1e-9 {
            t1 = t0 + 1.0;
        }
        if !has_errors || e_hi - e_lo < 1e-9 {
            e_hi = e_lo + if has_errors { e_lo.abs().max(0.1) } else { 1.0 };
        }
        e_hi = e_lo + (e_hi - e_lo) * 1.08;
        ErrorAxes {
            t0,
            t1,
            e_lo,
            e_hi,
            top,
            bottom: top + ERR_H,
            has_errors,
        }
    }

    /// Seconds to px.
    fn x(&self, t: f64) -> f64 {
        LEFT + (t - self.t0) / (self.t1 - self.t0) * ERR_W
    }

    /// Metres to px.
    fn y(&self, e: f64) -> f64 {
        self.bottom - (e - self.e_lo) / (self.e_hi - self.e_lo) * ERR_H
    }
}

/// Keeps at most so many of a line's px points ([`stride`] or [`min_max`]).
type Decimate = fn(&[(f64, f64)], usize) -> Vec<(f64, f64)>;

/// The SVG being written, top to bottom, and what its closing notes must say.
struct Document {
    s: String,
    /// Leader estimates that fell outside the trajectory view.
    outside: usize,
    /// Whether some line or dot set lost points to the size caps.
    decimated: bool,
}

impl Document {
    /// The opening tag `height` px high, the background, the title and the first panel's.
    fn new(title: &str, height: f64) -> Self {
        let mut s = String::with_capacity(64 * 1024);
        let _ = writeln!(
            s,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH}\" height=\"{height:.0}\" viewBox=\"0 0 {WIDTH} {height:.0}\" font-family=\"sans-serif\" font-size=\"11\">\n\
             <title>{title}</title>\n\
             <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
             <text x=\"{LEFT}\" y=\"20\" font-size=\"14\" font-weight=\"bold\">{title}</text>\n\
             <text x=\"{LEFT}\" y=\"{:.0}\" font-size=\"13\">top-down trajectories (view from above: x right, z down the page), metres</text>",
            TRAJ_TOP - 10.0
        );
        Document {
            s,
            outside: 0,
            decimated: false,
        }
    }

    /// The trajectory panel's grid, ticks (one step for both axes: the scale is the same),
    /// frame and axis labels; a note when there is no position at all.
    fn trajectory_grid(&mut self, frame: &Frame, no_data: bool) {
        let s = &mut self.s;
        let bottom = TRAJ_TOP + frame.h;
        let step = nice_step(50.0 / frame.scale);
        let (x_lo, x_hi) = (frame.x0, frame.x0 + TRAJ_W / frame.scale);
        let (z_lo, z_hi) = (frame.z0, frame.z0 + frame.h / frame.scale);
        for x in ticks(x_lo, x_hi, step) {
            let px = frame.map((x, z_lo)).0;
            vertical_grid_line(s, px, TRAJ_TOP, bottom, &tick_label(x, step));
        }
        for z in ticks(z_lo, z_hi, step) {
            let py = frame.map((x_lo, z)).1;
            horizontal_grid_line(s, py, LEFT + TRAJ_W, &tick_label(z, step));
        }
        let _ = writeln!(
            s,
            "<rect x=\"{LEFT}\" y=\"{TRAJ_TOP}\" width=\"{TRAJ_W}\" height=\"{:.1}\" fill=\"none\" stroke=\"black\"/>\n\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">world x, m</text>\n\
             <text x=\"16\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 16 {:.1})\">world z, m</text>",
            frame.h,
            LEFT + TRAJ_W / 2.0,
            bottom + 32.0,
            TRAJ_TOP + frame.h / 2.0,
            TRAJ_TOP + frame.h / 2.0,
        );
        if no_data {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#555\">no position data</text>",
                LEFT + TRAJ_W / 2.0,
                TRAJ_TOP + frame.h / 2.0
            );
        }
    }

    /// The obstacles, grey, under everything else.
    fn obstacles(&mut self, obstacles: &[[f64; 4]], frame: &Frame) {
        for o in obstacles.iter().filter(|o| o.iter().all(|v| v.is_finite())) {
            let (a, b) = (frame.map((o[0], o[1])), frame.map((o[2], o[3])));
            let _ = writeln!(
                self.s,
                "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#ccc\"/>",
                a.0.min(b.0),
                a.1.min(b.1),
                (b.0 - a.0).abs(),
                (b.1 - a.1).abs()
            );
        }
    }

    /// The leader estimates inside the view, as zero-length round-capped subpaths (a dot
    /// each), drawn first so that they lie underneath; those outside are counted.
    fn estimate_dots(&mut self, robots: &[RobotTrace], colours: &[&str], frame: &Frame) {
        for (r, colour) in robots.iter().zip(colours) {
            let mut dots: Vec<(f64, f64)> = Vec::new();
            for p in finite_xz(&r.estimated_leader).map(|p| frame.map(p)) {
                if frame.contains(p) {
                    dots.push(p);
                } else {
                    self.outside += 1;
                }
            }
            if dots.is_empty() {
                continue;
            }
            self.decimated |= dots.len() > MAX_ESTIMATE_DOTS;
            let _ = write!(
                self.s,
                "<path fill=\"none\" stroke=\"{colour}\" stroke-width=\"3\" stroke-linecap=\"round\" opacity=\"0.3\" d=\""
            );
            for (x, y) in stride(&dots, MAX_ESTIMATE_DOTS) {
                let _ = write!(self.s, "M{x:.1} {y:.1}h0");
            }
            self.s.push_str("\"/>\n");
        }
    }

    /// A polyline through `px` with `attrs`: close points merged, then at most
    /// [`MAX_LINE_POINTS`] kept by `decimate`. Nothing for no points.
    fn polyline(&mut self, px: &[(f64, f64)], attrs: &str, decimate: Decimate) {
        if px.is_empty() {
            return;
        }
        let merged = merge_close(px);
        self.decimated |= merged.len() > MAX_LINE_POINTS;
        let pts = decimate(&merged, MAX_LINE_POINTS);
        let _ = write!(
            self.s,
            "<polyline fill=\"none\" stroke-linejoin=\"round\" {attrs} points=\""
        );
        push_points(&mut self.s, &pts);
        self.s.push_str("\"/>\n");
    }

    /// Desired paths (thin, dashed), then true paths (followers first, leaders on top), then
    /// a hollow circle at each true path's start.
    fn paths(&mut self, robots: &[RobotTrace], colours: &[&'static str], frame: &Frame) {
        let px = |v: &[(f64, f64, f64)]| -> Vec<(f64, f64)> {
            finite_xz(v).map(|p| frame.map(p)).collect()
        };
        for (r, colour) in robots.iter().zip(colours) {
            let attrs = format!("stroke=\"{colour}\" stroke-width=\"1\" stroke-dasharray=\"5,4\"");
            self.polyline(&px(&r.desired), &attrs, stride);
        }
        let mut starts = Vec::new();
        for leaders in [false, true] {
            for (r, colour) in robots.iter().zip(colours) {
                if r.is_leader != leaders {
                    continue;
                }
                let width = if r.is_leader { 2.0 } else { 1.5 };
                let attrs = format!("stroke=\"{colour}\" stroke-width=\"{width}\"");
                let truth = px(&r.truth);
                self.polyline(&truth, &attrs, stride);
                if let Some(&p) = truth.first() {
                    starts.push((p, *colour));
                }
            }
        }
        for ((x, y), colour) in starts {
            let _ = writeln!(
                self.s,
                "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"3\" fill=\"white\" stroke=\"{colour}\" stroke-width=\"1.5\"/>"
            );
        }
    }

    /// The legend right of the trajectories: the first [`MAX_LEGEND`] robots (marked when
    /// they have no data), how many more there are, then the style key.
    fn legend(&mut self, robots: &[RobotTrace], colours: &[&str]) {
        let s = &mut self.s;
        let mut row_y = TRAJ_TOP + 10.0;
        let (lx, tx) = (LEGEND_X, LEGEND_X + 28.0);
        for (r, colour) in robots.iter().zip(colours).take(MAX_LEGEND) {
            let has_data = finite_xz(&r.truth).next().is_some()
                || finite_xz(&r.desired).next().is_some()
                || finite_xz(&r.estimated_leader).next().is_some()
                || finite_te(&r.tracking_error).next().is_some();
            let _ = writeln!(
                s,
                "<line x1=\"{lx}\" y1=\"{row_y:.1}\" x2=\"{:.1}\" y2=\"{row_y:.1}\" stroke=\"{colour}\" stroke-width=\"2\"/>\n\
                 <text x=\"{tx}\" y=\"{:.1}\">{}{}</text>",
                lx + 22.0,
                row_y + 4.0,
                legend_name(&r.name),
                if has_data { "" } else { " (no data)" }
            );
            row_y += LEGEND_ROW;
        }
        if robots.len() > MAX_LEGEND {
            let _ = writeln!(
                s,
                "<text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">+ {} more (not listed)</text>",
                row_y + 4.0,
                robots.len() - MAX_LEGEND
            );
            row_y += LEGEND_ROW;
        }
        style_key(s, row_y + LEGEND_ROW);
    }

    /// The error panel's title, the no-estimate bands (underneath everything else), grid,
    /// ticks, frame and axis labels; a note when there is no tracking error at all.
    fn error_grid(&mut self, robots: &[RobotTrace], colours: &[&str], axes: &ErrorAxes) {
        let s = &mut self.s;
        let (top, bottom) = (axes.top, axes.bottom);
        let _ = writeln!(
            s,
            "<text x=\"{LEFT}\" y=\"{:.1}\" font-size=\"13\">position tracking error per follower, metres</text>",
            top - 10.0
        );
        let merge_s = (axes.t1 - axes.t0) / 400.0;
        for (r, colour) in robots.iter().zip(colours) {
            if r.is_leader {
                continue;
            }
            for (a, b) in no_estimate_spans(r, merge_s) {
                let (xa, xb) = (axes.x(a), axes.x(b));
                let _ = writeln!(
                    s,
                    "<rect x=\"{xa:.1}\" y=\"{top:.1}\" width=\"{:.1}\" height=\"{ERR_H}\" fill=\"{colour}\" opacity=\"0.12\"/>",
                    (xb - xa).max(0.5)
                );
            }
        }
        let t_step = nice_step((axes.t1 - axes.t0) / (ERR_W / 70.0));
        for t in ticks(axes.t0, axes.t1, t_step) {
            vertical_grid_line(s, axes.x(t), top, bottom, &tick_label(t, t_step));
        }
        let e_step = nice_step((axes.e_hi - axes.e_lo) / (ERR_H / 40.0));
        for e in ticks(axes.e_lo, axes.e_hi, e_step) {
            horizontal_grid_line(s, axes.y(e), LEFT + ERR_W, &tick_label(e, e_step));
        }
        let _ = writeln!(
            s,
            "<rect x=\"{LEFT}\" y=\"{top:.1}\" width=\"{ERR_W}\" height=\"{ERR_H}\" fill=\"none\" stroke=\"black\"/>\n\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">time since start, s</text>\n\
             <text x=\"16\" y=\"{:.1}\" text-anchor=\"middle\" transform=\"rotate(-90 16 {:.1})\">error, m</text>",
            LEFT + ERR_W / 2.0,
            bottom + 32.0,
            top + ERR_H / 2.0,
            top + ERR_H / 2.0,
        );
        if !axes.has_errors {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#555\">no tracking error data</text>",
                LEFT + ERR_W / 2.0,
                top + ERR_H / 2.0
            );
        }
    }

    /// One tracking-error line per robot that has one, decimated min/max so spikes survive.
    fn error_lines(&mut self, robots: &[RobotTrace], colours: &[&str], axes: &ErrorAxes) {
        for (r, colour) in robots.iter().zip(colours) {
            let px: Vec<(f64, f64)> = finite_te(&r.tracking_error)
                .map(|(t, e)| (axes.x(t), axes.y(e)))
                .collect();
            let attrs = format!("stroke=\"{colour}\" stroke-width=\"1.2\"");
            self.polyline(&px, &attrs, min_max);
        }
    }

    /// Event markers in time order, labels staggered over three rows so that close events
    /// stay legible.
    fn markers(&mut self, markers: &[Marker], axes: &ErrorAxes) {
        let mut markers: Vec<&Marker> = markers.iter().filter(|m| m.t.is_finite()).collect();
        markers.sort_by(|a, b| a.t.total_cmp(&b.t));
        for (k, m) in markers.into_iter().enumerate() {
            let x = axes.x(m.t);
            let (lx, anchor) = if x > LEFT + 0.8 * ERR_W {
                (x - 3.0, "end")
            } else {
                (x + 3.0, "start")
            };
            let _ = writeln!(
                self.s,
                "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#555\" stroke-dasharray=\"3,3\"/>\n\
                 <text x=\"{lx:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#333\" text-anchor=\"{anchor}\">{}</text>",
                axes.top,
                axes.bottom,
                axes.top + 11.0 + 11.0 * (k % 3) as f64,
                escape(&m.label)
            );
        }
    }

    /// The notes below the error panel (estimates left out, decimation) and the closing tag.
    fn finish(mut self, axes: &ErrorAxes) -> String {
        let mut notes: Vec<String> = Vec::new();
        if self.outside > 0 {
            notes.push(format!(
                "{} leader estimate(s) outside the trajectory view not drawn",
                self.outside
            ));
        }
        if self.decimated {
            notes.push(format!(
                "decimated for size: at most {MAX_LINE_POINTS} points per line, {MAX_ESTIMATE_DOTS} estimate dots per robot"
            ));
        }
        for (k, note) in notes.iter().enumerate() {
            let _ = writeln!(
                self.s,
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#555\" text-anchor=\"end\">{}</text>",
                LEFT + ERR_W,
                axes.bottom + 46.0 + 11.0 * k as f64,
                escape(note)
            );
        }
        self.s.push_str("</svg>\n");
        self.s
    }
}

/// The legend's style key from row `y` down: true path, desired path, estimates, start and
/// the no-estimate band.
fn style_key(s: &mut String, y: f64) {
    let (lx, tx, x2) = (LEGEND_X, LEGEND_X + 28.0, LEGEND_X + 22.0);
    let _ = writeln!(
        s,
        "<line x1=\"{lx}\" y1=\"{y:.1}\" x2=\"{x2:.1}\" y2=\"{y:.1}\" stroke=\"#555\" stroke-width=\"1.5\"/>\n\
         <text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">true path</text>",
        y + 4.0
    );
    let y = y + LEGEND_ROW;
    let _ = writeln!(
        s,
        "<line x1=\"{lx}\" y1=\"{y:.1}\" x2=\"{x2:.1}\" y2=\"{y:.1}\" stroke=\"#555\" stroke-width=\"1\" stroke-dasharray=\"5,4\"/>\n\
         <text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">desired path (formation slot)</text>",
        y + 4.0
    );
    let y = y + LEGEND_ROW;
    let _ = writeln!(
        s,
        "<path fill=\"none\" stroke=\"#555\" stroke-width=\"3\" stroke-linecap=\"round\" opacity=\"0.5\" d=\"M{:.1} {y:.1}h0M{:.1} {y:.1}h0M{:.1} {y:.1}h0\"/>\n\
         <text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">leader as the follower estimated it</text>",
        lx + 3.0,
        lx + 11.0,
        lx + 19.0,
        y + 4.0
    );
    let y = y + LEGEND_ROW;
    let _ = writeln!(
        s,
        "<circle cx=\"{:.1}\" cy=\"{y:.1}\" r=\"3\" fill=\"white\" stroke=\"#555\" stroke-width=\"1.5\"/>\n\
         <text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">start</text>",
        lx + 11.0,
        y + 4.0
    );
    let y = y + LEGEND_ROW;
    let _ = writeln!(
        s,
        "<rect x=\"{lx}\" y=\"{:.1}\" width=\"22\" height=\"10\" fill=\"#555\" opacity=\"0.15\"/>\n\
         <text x=\"{tx}\" y=\"{:.1}\" fill=\"#555\">below: no estimate for &gt; {NO_ESTIMATE_GAP_S} s</text>",
        y - 5.0,
        y + 4.0
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic pseudo-random source (xorshift), values in [-1, 1).
    struct Noise(u64);

    impl Noise {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    /// A figure-8 run: a leader and `followers` followers in a line behind it, `samples`
    /// samples at 50 per second; robot 3 loses its estimates between 20 s and 30 s.
    fn figure8(followers: usize, samples: usize) -> PlotData {
        let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
        let dt = 0.02;
        let leader = |t: f64| {
            let w = std::f64::consts::TAU / 30.0;
            (3.0 * (w * t).sin(), 1.5 * (2.0 * w * t).sin())
        };
        let mut robots = vec![RobotTrace {
            name: "leader".into(),
            is_leader: true,
            truth: (0..samples)
                .map(|i| {
                    let t = i as f64 * dt;
                    let (x, z) = leader(t);
                    (t, x, z)
                })
                .collect(),
            ..RobotTrace::default()
        }];
        for k in 1..=followers {
            let (ox, oz) = (
                -0.6 * k.div_ceil(2) as f64,
                0.5 * if k % 2 == 0 { 1.0 } else { -1.0 },
            );
            let mut r = RobotTrace {
                name: format!("robot {k}"),
                ..RobotTrace::default()
            };
            let mut lag = (0.0, 0.0);
            for i in 0..samples {
                let t = i as f64 * dt;
                let (lx, lz) = leader(t);
                let (dx, dz) = (lx + ox, lz + oz);
                lag = (
                    0.95 * lag.0 + 0.01 * noise.next(),
                    0.95 * lag.1 + 0.01 * noise.next(),
                );
                let (x, z) = (dx + lag.0 + 0.05, dz + lag.1);
                r.truth.push((t, x, z));
                r.desired.push((t, dx, dz));
                r.tracking_error
                    .push((t, ((x - dx).powi(2) + (z - dz).powi(2)).sqrt()));
                let lost = k == 3 && (20.0..30.0).contains(&t);
                if i % 3 == 0 && !lost {
                    r.estimated_leader.push((
                        t,
                        lx + 0.08 * noise.next(),
                        lz + 0.08 * noise.next(),
                    ));
                }
            }
            robots.push(r);
        }
        PlotData {
            title: format!("figure-8, {} robots", followers + 1),
            robots,
            markers: vec![
                Marker {
                    t: 20.0,
                    label: "robot 3 killed".into(),
                },
                Marker {
                    t: 30.0,
                    label: "robot 3 restarted".into(),
                },
            ],
            ..PlotData::default()
        }
    }

    /// Checks that every element is closed in order and nothing is left open; returns the
    /// number of elements.
    fn balanced(doc: &str) -> usize {
        let mut stack: Vec<&str> = Vec::new();
        let mut count = 0;
        let mut rest = doc;
        while let Some(open) = rest.find('<') {
            let close = rest[open..].find('>').expect("unterminated tag") + open;
            let tag = &rest[open + 1..close];
            assert!(!tag.contains('<'), "'<' inside a tag: {tag}");
            // Text between tags must not hold a raw '>' either (we escape it).
            assert!(!rest[..open].contains('>'), "raw '>' in text");
            if let Some(name) = tag.strip_prefix('/') {
                assert_eq!(stack.pop(), Some(name.trim()), "mismatched </{name}>");
            } else if !tag.starts_with('?') && !tag.starts_with('!') {
                count += 1;
                if !tag.ends_with('/') {
                    stack.push(tag.split_whitespace().next().unwrap_or(""));
                }
            }
            rest = &rest[close + 1..];
        }
        assert!(stack.is_empty(), "unclosed: {stack:?}");
        // Every '&' starts one of the entities we write.
        for (i, _) in doc.match_indices('&') {
            let ent = &doc[i..];
            assert!(
                ["&amp;", "&lt;", "&gt;", "&quot;", "&apos;"]
                    .iter()
                    .any(|e| ent.starts_with(e)),
                "bare '&' at {i}"
            );
        }
        count
    }

    fn well_formed(doc: &str) {
        assert!(doc.starts_with("<svg"), "{}", &doc[..doc.len().min(80)]);
        assert!(doc.trim_end().ends_with("</svg>"));
        balanced(doc);
        assert!(!doc.contains("NaN") && !doc.contains("inf"));
        assert!(!doc.contains("<script") && !doc.contains("href"));
    }

    fn polylines(doc: &str) -> Vec<usize> {
        doc.split("<polyline")
            .skip(1)
            .map(|p| {
                let pts = p.split("points=\"").nth(1).unwrap();
                pts[..pts.find('"').unwrap()].split(' ').count()
            })
            .collect()
    }

    #[test]
    fn renders_a_well_formed_document_with_one_polyline_per_trace() {
        let mut data = figure8(3, 1500);
        data.robots.push(RobotTrace {
            name: "robot 9".into(),
            ..RobotTrace::default()
        });
        let doc = render(&data);
        well_formed(&doc);
        // Leader truth; 3 followers x (truth, desired, error); the empty robot adds none.
        assert_eq!(polylines(&doc).len(), 1 + 3 * 3);
        assert!(doc.contains("robot 9 (no data)"));
        assert!(doc.contains("robot 3 killed") && doc.contains("robot 3 restarted"));
        // Robot 3's lost spell is shaded, in its colour (the third follower's).
        let band = format!("fill=\"{}\" opacity=\"0.12\"", PALETTE[2]);
        assert_eq!(doc.matches(&band).count(), 1);
        assert!(doc.contains("world x, m") && doc.contains("time since start, s"));
        assert_eq!(render(&data), doc, "deterministic");
    }

    #[test]
    fn colours_leader_black_and_cycle_the_palette() {
        let mut robots = vec![RobotTrace::default(); 13];
        robots[1].is_leader = true;
        let c = colours(&robots);
        assert_eq!(c[1], LEADER_COLOUR);
        assert_eq!(c[0], PALETTE[0]);
        assert_eq!(c[2], PALETTE[1]);
        assert_eq!(c[11], PALETTE[0]);
        assert_eq!(c[12], PALETTE[1]);
    }

    #[test]
    fn escapes_text() {
        let nasty = "a<b & \"c\" 'd'>\u{1}";
        let mut data = figure8(1, 100);
        data.title = nasty.into();
        data.robots[1].name = nasty.into();
        data.markers.push(Marker {
            t: 1.0,
            label: nasty.into(),
        });
        let doc = render(&data);
        well_formed(&doc);
        assert!(!doc.contains("a<b") && !doc.contains("'d'"));
        let escaped = "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;\u{fffd}";
        assert_eq!(
            doc.matches(escaped).count(),
            4,
            "title, <title>, legend, marker"
        );
        assert_eq!(escape("<&>\"'\t"), "&lt;&amp;&gt;&quot;&apos; ".to_string());
        let long = "x".repeat(100);
        assert_eq!(legend_name(&long).chars().count(), MAX_NAME_CHARS);
    }

    #[test]
    fn skips_non_finite_values() {
        let mut data = figure8(2, 200);
        for r in &mut data.robots {
            r.truth[5] = (0.1, f64::NAN, 0.0);
            r.truth[6] = (0.12, 0.0, f64::INFINITY);
            r.truth.push((9.0, f64::NEG_INFINITY, f64::NAN));
            r.desired.push((9.0, f64::NAN, 1.0));
            r.estimated_leader.push((f64::NAN, f64::NAN, f64::NAN));
            r.tracking_error.push((f64::NAN, 1.0));
            r.tracking_error.push((3.0, f64::INFINITY));
        }
        data.markers.push(Marker {
            t: f64::NAN,
            label: "never".into(),
        });
        // A robot whose every value is non-finite counts as having no data.
        data.robots.push(RobotTrace {
            name: "ghost".into(),
            truth: vec![(0.0, f64::NAN, f64::NAN)],
            tracking_error: vec![(f64::INFINITY, 1.0)],
            ..RobotTrace::default()
        });
        let doc = render(&data);
        well_formed(&doc);
        assert_eq!(polylines(&doc).len(), 1 + 2 * 3);
        assert!(!doc.contains("never"));
        assert!(doc.contains("ghost (no data)"));
    }

    #[test]
    fn empty_inputs_give_a_valid_document_with_a_note() {
        let doc = render(&PlotData::default());
        well_formed(&doc);
        assert!(doc.contains("no robots to plot"));

        let data = PlotData {
            title: "nothing yet".into(),
            robots: vec![RobotTrace {
                name: "leader".into(),
                is_leader: true,
                ..RobotTrace::default()
            }],
            markers: vec![Marker {
                t: 3.0,
                label: "start".into(),
            }],
            ..PlotData::default()
        };
        let doc = render(&data);
        well_formed(&doc);
        assert!(doc.contains("no position data") && doc.contains("no tracking error data"));
        assert!(doc.contains("leader (no data)"));
        assert!(polylines(&doc).is_empty());

        // One point each, and a static robot: a sensible view, no division by zero.
        let data = PlotData {
            title: String::new(),
            robots: vec![RobotTrace {
                name: "r".into(),
                truth: vec![(0.0, 1.0, 1.0)],
                desired: vec![(0.0, 1.0, 1.0)],
                tracking_error: vec![(0.0, 0.0)],
                ..RobotTrace::default()
            }],
            ..PlotData::default()
        };
        let doc = render(&data);
        well_formed(&doc);
        assert_eq!(polylines(&doc), vec![1, 1, 1]);
    }

    #[test]
    fn size_is_bounded_for_16_robots_and_3000_samples() {
        let data = figure8(15, 3000);
        let doc = render(&data);
        well_formed(&doc);
        assert!(doc.len() < 1_000_000, "{} bytes", doc.len());
        let lines = polylines(&doc);
        assert_eq!(lines.len(), 1 + 15 * 3);
        assert!(lines.iter().all(|&n| n <= MAX_LINE_POINTS));
        for dots in doc.split("stroke-linecap=\"round\"").skip(1) {
            let d = dots.split("d=\"").nth(1).unwrap();
            assert!(d[..d.find('"').unwrap()].matches('M').count() <= MAX_ESTIMATE_DOTS);
        }
        // Worst case for the merging of close points: noise everywhere, nothing merges.
        let mut noise = Noise(7);
        let mut data = figure8(15, 3000);
        for r in &mut data.robots {
            for v in [&mut r.truth, &mut r.desired, &mut r.estimated_leader] {
                for p in v.iter_mut() {
                    (p.1, p.2) = (5.0 * noise.next(), 5.0 * noise.next());
                }
            }
            for p in &mut r.tracking_error {
                p.1 = 2.0 * noise.next().abs();
            }
        }
        let doc = render(&data);
        well_formed(&doc);
        assert!(doc.len() < 1_000_000, "{} bytes", doc.len());
        assert!(doc.contains("decimated for size"));
        assert!(!render(&figure8(2, 200)).contains("decimated for size"));
        if let Ok(path) = std::env::var("COVIS_SWARM_PLOT_EXAMPLE") {
            std::fs::write(&path, render(&figure8(5, 3000))).unwrap();
            std::fs::write(format!("{path}.16.svg"), render(&figure8(15, 3000))).unwrap();
        }
    }

    #[test]
    fn trajectory_panel_has_equal_aspect_and_holds_the_data() {
        for (w, h) in [(6.0, 3.0), (0.5, 20.0), (0.0, 0.0), (100.0, 1.0)] {
            let b = Bounds {
                x0: -1.0,
                x1: -1.0 + w,
                z0: 2.0,
                z1: 2.0 + h,
            };
            let f = Frame::fit(b, TRAJ_H_MIN);
            assert!((TRAJ_H_MIN..=TRAJ_H_MAX).contains(&f.h));
            // One metre along x and along z: the same number of pixels.
            let o = f.map((0.0, 0.0));
            let dx = f.map((1.0, 0.0)).0 - o.0;
            let dz = f.map((0.0, 1.0)).1 - o.1;
            assert!((dx - dz).abs() < 1e-9 && dx > 0.0);
            for corner in [(b.x0, b.z0), (b.x1, b.z1)] {
                assert!(f.contains(f.map(corner)), "{corner:?} in {f:?}");
            }
        }
        // One wild estimate cannot blow up the view.
        let mut data = figure8(1, 500);
        data.robots[1].estimated_leader.push((1.0, 1e6, -1e6));
        let b = trajectory_bounds(&data.robots);
        assert!(b.x1 < 10.0 && b.z0 > -10.0);
        let doc = render(&data);
        assert!(doc.contains("1 leader estimate(s) outside the trajectory view not drawn"));
    }

    #[test]
    fn decimation_keeps_ends_and_spikes() {
        let v: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64, 0.0)).collect();
        let mut spiky = v.clone();
        spiky[4321].1 = 50.0;
        let m = min_max(&spiky, 100);
        assert!(m.len() <= 100);
        assert_eq!((m[0], m[m.len() - 1]), (v[0], v[9999]));
        assert!(m.contains(&(4321.0, 50.0)));
        let s = stride(&v, 100);
        assert_eq!((s.len(), s[0], s[99]), (100, v[0], v[9999]));
        assert_eq!(merge_close(&[(0.0, 0.0), (0.1, 0.1), (0.2, 0.2)]).len(), 2);
        assert_eq!(ticks(-0.3, 1.0, 0.5), vec![0.0, 0.5, 1.0]);
        assert_eq!(tick_label(-0.0001, 0.5), "0.0");
        assert_eq!(nice_step(0.3), 0.5);
    }
}
