//! The live table printed every `--table-every` seconds: per robot, its formation error now
//! (from the true poses), its controller's mode, the median age of its recent pose events
//! and what its daemon's latest status says (receive rate, loss over its live peers' loss
//! windows, slot).

use covis_contract::api::Status;

use crate::stats::fixed;

/// One robot's line of the table.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Row {
    /// Robot number.
    pub(crate) number: usize,
    /// True for the leader (marked `L`).
    pub(crate) leader: bool,
    /// Distance to its place now, metres (NaN for the leader).
    pub(crate) error_m: f64,
    /// Heading difference from the leader's now, degrees (NaN for the leader).
    pub(crate) heading_deg: f64,
    /// The controller's mode (`leader` for the leader).
    pub(crate) mode: &'static str,
    /// Median age of its recent pose events, ms (NaN: none).
    pub(crate) age_ms: f64,
    /// Its daemon's latest status; None while it is down.
    pub(crate) status: Option<Status>,
}

impl Row {
    /// The receive rate, loss in percent and `slot/cycle` cells (`-` for no slot; `down`
    /// without a status).
    fn daemon_cells(&self) -> (f64, f64, String) {
        match &self.status {
            Some(s) => (
                s.receive_rate_hz,
                s.loss_rate * 100.0,
                format!(
                    "{}/{}",
                    s.scheduler.slot.map_or("-".into(), |x| x.to_string()),
                    s.scheduler.cycle_slots
                ),
            ),
            None => (f64::NAN, f64::NAN, "down".into()),
        }
    }
}

/// The table at run time `t`, one line per row under a header (no final newline).
pub(crate) fn render(t: f64, rows: &[Row]) -> String {
    let mut out = format!(
        "t {t:5.1} s   {:<6} {:>9} {:>8} {:>9} {:>8} {:>7} {:>6} {:>9}\n",
        "robot", "error m", "head deg", "mode", "age ms", "rx/s", "loss %", "slot"
    );
    for r in rows {
        let (rx, loss, slot) = r.daemon_cells();
        let role = if r.leader { "L" } else { " " };
        out.push_str(&format!(
            "             {:<6} {:>9} {:>8} {:>9} {:>8} {:>7} {:>6} {:>9}\n",
            format!("{}{}", r.number, role),
            fixed(r.error_m, 2),
            fixed(r.heading_deg, 1),
            r.mode,
            fixed(r.age_ms, 0),
            fixed(rx, 1),
            fixed(loss, 1),
            slot
        ));
    }
    out.pop();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::status;

    #[test]
    fn the_table_shows_each_robot_and_its_daemons_state() {
        let mut unslotted = status();
        unslotted.scheduler.slot = None;
        unslotted.receive_rate_hz = 3.26;
        unslotted.loss_rate = 0.064;
        let rows = [
            Row {
                number: 1,
                leader: true,
                error_m: f64::NAN,
                heading_deg: f64::NAN,
                mode: "leader",
                age_ms: 48.4,
                status: Some(status()),
            },
            Row {
                number: 2,
                leader: false,
                error_m: 0.123,
                heading_deg: 4.56,
                mode: "tracking",
                age_ms: f64::NAN,
                status: Some(unslotted),
            },
            Row {
                number: 10,
                leader: false,
                error_m: 1.0,
                heading_deg: 180.0,
                mode: "holding",
                age_ms: 0.0,
                status: None,
            },
        ];
        let want = [
            "t  12.5 s   robot    error m head deg      mode   age ms    rx/s loss %      slot",
            "             1L             -        -    leader       48    14.5    0.0       2/4",
            "             2           0.12      4.6  tracking        -     3.3    6.4       -/4",
            "             10          1.00    180.0   holding        0       -      -      down",
        ]
        .join("\n");
        assert_eq!(render(12.5, &rows), want);
    }
}
