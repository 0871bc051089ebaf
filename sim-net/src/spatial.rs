//! What the swarm driver tracks for spatial reuse (`docs/simulator.md`, "The oracle"): the
//! link graph of the medium's current positions, which ordered pairs are in range, the
//! oracle's figures averaged over the measured window, and the time from each merge of two
//! components to the end of every two-hop slot conflict in the merged component.

use covis_protocol::EndpointConfig;

use crate::medium::{Medium, StationId};
use crate::oracle::{complete_probability, oracle, Topology};
use crate::phy::{FrameErrors, Phy, NOISE_FLOOR_DBM, UDP_OVERHEAD_BYTES};

/// How links and embeddings are judged, fixed for a run.
#[derive(Clone, Debug)]
pub struct LinkModel {
    /// The run's PHY.
    pub phy: Phy,
    /// MAC bytes of a full-size datagram (the endpoint's largest): links are judged on it.
    pub full_mac_bytes: usize,
    /// MAC bytes of each datagram of one embedding.
    pub embedding_mac_bytes: Vec<usize>,
    /// Datagrams of those that must arrive for the embedding to be complete.
    pub needed: usize,
    /// T_emb, seconds: the minimal slot.
    pub t_emb_s: f64,
    /// Camera rate, hertz.
    pub camera_hz: f64,
}

impl LinkModel {
    /// The model of a run of endpoints configured as `config` (its PHY the medium's),
    /// whose embeddings go out as datagrams of `sizes` (UDP payloads, parity included),
    /// `t_emb_s` of airtime with their channel access.
    pub fn new(config: &EndpointConfig, sizes: &[usize], t_emb_s: f64) -> LinkModel {
        LinkModel {
            phy: config.phy,
            full_mac_bytes: mac_bytes(config.max_datagram_payload),
            embedding_mac_bytes: sizes.iter().copied().map(mac_bytes).collect(),
            needed: sizes
                .len()
                .saturating_sub(usize::from(config.parity_fragments)),
            t_emb_s,
            camera_hz: f64::from(config.camera_rate_hz),
        }
    }

    /// Error rate of a frame of `mac_bytes` from `i` to `j` without interference.
    fn per(&self, medium: &Medium, i: usize, j: usize, mac_bytes: usize) -> f64 {
        medium
            .link_dbm(StationId(i as u32), StationId(j as u32))
            .map_or(1.0, |dbm| self.phy.per(dbm - NOISE_FLOOR_DBM, mac_bytes))
    }

    /// The link graph at the medium's current positions.
    pub fn topology(&self, medium: &Medium) -> Topology {
        Topology::from_per(medium.station_count(), |i, j| {
            self.per(medium, i, j, self.full_mac_bytes)
        })
    }

    /// Probability that one embedding of `i` reaches `j` complete, noise only.
    fn success(&self, medium: &Medium, i: usize, j: usize) -> f64 {
        let pers: Vec<f64> = self
            .embedding_mac_bytes
            .iter()
            .map(|&b| self.per(medium, i, j, b))
            .collect();
        complete_probability(&pers, self.needed)
    }
}

/// How close the network times of a merged component's slot holders must be for them to
/// share one time: far above time sync's precision (tens to a few hundred microseconds
/// across hops, docs/scheduling.md), far below the gap between two teams' own times.
pub const ONE_TIME_US: u64 = 1_000;

/// A merge of components whose two-hop conflicts have not ended yet.
#[derive(Clone, Copy, Debug)]
struct Merge {
    at: u64,
    /// A node of the merged component.
    anchor: usize,
    /// Whether its slot holders have shared one time yet (for the figure: the merge ends
    /// only while they do).
    one_time: bool,
}

/// The merges of a run: how many, how long until they ended, how many did not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeFigures {
    /// Merges of two or more components.
    pub merges: u64,
    /// The longest time from a merge to its end, s (None if none ended).
    pub to_no_conflict_s: Option<f64>,
    /// The longest time from a merge until its slot holders shared one time, s (None if
    /// none did).
    pub to_one_time_s: Option<f64>,
    /// Merges not ended at the end of the run.
    pub unresolved: u64,
}

/// The spatial figures of one run in progress. Times are true microseconds.
#[derive(Debug)]
pub struct Spatial {
    model: LinkModel,
    window: (u64, u64),
    topology: Topology,
    /// Per ordered pair (i * n + j): in range now.
    in_range: Vec<bool>,
    components: Vec<usize>,
    /// Oracle sums over the window: goodput x seconds, age x pair-seconds, pair-seconds,
    /// slots x seconds, seconds.
    goodput_s: f64,
    age_pair_s: f64,
    pair_s: f64,
    slots_s: f64,
    seconds: f64,
    pending: Vec<Merge>,
    merges: u64,
    resolved_s: Vec<f64>,
    one_time_s: Vec<f64>,
}

impl Spatial {
    /// The figures of a run measured over `window`, starting from the medium's positions.
    pub fn new(model: LinkModel, medium: &Medium, window: (u64, u64)) -> Spatial {
        let topology = model.topology(medium);
        let n = topology.len();
        let in_range = (0..n * n).map(|k| topology.linked(k / n, k % n)).collect();
        Spatial {
            model,
            window,
            components: topology.components(),
            topology,
            in_range,
            goodput_s: 0.0,
            age_pair_s: 0.0,
            pair_s: 0.0,
            slots_s: 0.0,
            seconds: 0.0,
            pending: Vec::new(),
            merges: 0,
            resolved_s: Vec::new(),
            one_time_s: Vec::new(),
        }
    }

    /// The link graph now.
    pub fn topology(&self) -> &Topology {
        &self.topology
    }

    /// Whether ordered pair `k` (sender i, receiver j at i * n + j) is in range now.
    pub fn in_range(&self, k: usize) -> bool {
        self.in_range[k]
    }

    /// Recomputes the link graph after the medium's positions changed at `t`; returns the
    /// ordered pairs whose in-range state flipped (their state before is the negation of
    /// [`Spatial::in_range`]). A component that now holds nodes of two or more earlier
    /// components is a merge at `t`.
    pub fn relink(&mut self, medium: &Medium, t: u64) -> Vec<usize> {
        self.topology = self.model.topology(medium);
        let n = self.topology.len();
        let mut flipped = Vec::new();
        for (k, flag) in self.in_range.iter_mut().enumerate() {
            let now = self.topology.linked(k / n, k % n);
            if now != *flag {
                *flag = now;
                flipped.push(k);
            }
        }
        let components = self.topology.components();
        // New component label -> the first earlier label seen in it.
        let mut first_old: Vec<Option<usize>> = vec![None; n];
        let mut merged = vec![false; n];
        for (v, &c) in components.iter().enumerate() {
            match first_old[c] {
                None => first_old[c] = Some(self.components[v]),
                Some(old) if old != self.components[v] => merged[c] = true,
                Some(_) => {}
            }
        }
        for (c, _) in merged.iter().enumerate().filter(|(_, m)| **m) {
            self.merges += 1;
            self.pending.push(Merge {
                at: t,
                anchor: c,
                one_time: false,
            });
        }
        self.components = components;
        flipped
    }

    /// Adds the oracle on the current graph for the span `[from, to)` of the window.
    pub fn oracle_span(&mut self, medium: &Medium, from: u64, to: u64) {
        let secs = (to
            .min(self.window.1)
            .saturating_sub(from.max(self.window.0))) as f64
            / 1e6;
        if secs <= 0.0 {
            return;
        }
        let m = &self.model;
        let f = oracle(&self.topology, m.t_emb_s, m.camera_hz, |i, j| {
            m.success(medium, i, j)
        });
        self.goodput_s += f.goodput_per_s * secs;
        self.age_pair_s += f.aoi_mean_ms * f.pairs as f64 * secs;
        self.pair_s += f.pairs as f64 * secs;
        self.slots_s += f.slots as f64 * secs;
        self.seconds += secs;
    }

    /// Whether a merge is pending: only then does [`Spatial::check_merges`] need the nodes'
    /// slots and times.
    pub fn merging(&self) -> bool {
        !self.pending.is_empty()
    }

    /// Ends every pending merge whose component, among its nodes present now, has its
    /// slot holders on one time and no two-hop conflict at `t`, given each node's slot
    /// and cycle and its network time (us). Slot numbers held on two times say nothing
    /// about whether their slots meet: two teams keep their own times until time sync
    /// merges them, so a merge is not over before that, whatever their numbers.
    pub fn check_merges(
        &mut self,
        t: u64,
        slots: &[Option<(u16, u16)>],
        times: &[u64],
        present: &[bool],
    ) {
        let (topology, components) = (&self.topology, &self.components);
        let (resolved, one_time_s) = (&mut self.resolved_s, &mut self.one_time_s);
        self.pending.retain_mut(|m| {
            let c = components[m.anchor];
            let member = |i: usize| present[i] && components[i] == c;
            // Now, not once: a third team joining the component brings a time of its own.
            let one = on_one_time(slots, times, member);
            if one && !m.one_time {
                m.one_time = true;
                one_time_s.push((t - m.at) as f64 / 1e6);
            }
            let clear = one && topology.two_hop_conflicts(slots, member) == 0;
            if clear {
                resolved.push((t - m.at) as f64 / 1e6);
            }
            !clear
        });
    }

    /// The oracle's mean goodput over the window, embeddings per second.
    pub fn oracle_goodput_per_s(&self) -> f64 {
        ratio(self.goodput_s, self.seconds)
    }

    /// The oracle's mean age over in-range pairs and the window, ms.
    pub fn oracle_aoi_mean_ms(&self) -> f64 {
        ratio(self.age_pair_s, self.pair_s)
    }

    /// The oracle's mean number of slots per cycle over the window.
    pub fn oracle_slots(&self) -> f64 {
        ratio(self.slots_s, self.seconds)
    }

    /// The merges so far.
    pub fn merges(&self) -> MergeFigures {
        let longest = |v: &[f64]| v.iter().copied().reduce(f64::max);
        MergeFigures {
            merges: self.merges,
            to_no_conflict_s: longest(&self.resolved_s),
            to_one_time_s: longest(&self.one_time_s),
            unresolved: self.pending.len() as u64,
        }
    }
}

/// Whether the slot holders among the `member` nodes share one network time: their times
/// (us) within [`ONE_TIME_US`] of each other (true with fewer than two holders).
fn on_one_time(
    slots: &[Option<(u16, u16)>],
    times: &[u64],
    member: impl Fn(usize) -> bool,
) -> bool {
    let (low, high) = (0..slots.len())
        .filter(|&i| member(i) && slots[i].is_some())
        .map(|i| times[i])
        .fold((u64::MAX, 0), |(l, h), x| (l.min(x), h.max(x)));
    high.saturating_sub(low) <= ONE_TIME_US
}

/// `a / b`, 0 when `b` is 0.
fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        0.0
    }
}

/// The MAC bytes of a datagram with `payload` UDP payload bytes.
fn mac_bytes(payload: usize) -> usize {
    payload + UDP_OVERHEAD_BYTES
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::{Position, Propagation};
    use crate::medium::MediumConfig;

    /// Far beyond any link.
    const AWAY_M: f64 = 2_000.0;

    /// Three pairs of stations 2 km apart, each pair 10 m wide: three components.
    fn three_pairs() -> (Medium, Spatial) {
        let config = MediumConfig {
            propagation: Propagation::indoor_5ghz(),
            ..MediumConfig::default()
        };
        let mut medium = Medium::new(config, 1);
        for pair in 0..3 {
            for side in 0..2 {
                medium.add_station(Position::new(
                    AWAY_M * f64::from(pair),
                    10.0 * f64::from(side),
                ));
            }
        }
        let config = EndpointConfig::default();
        let model = LinkModel::new(&config, &[1282; 5], 0.010);
        let spatial = Spatial::new(model, &medium, (0, 100_000_000));
        (medium, spatial)
    }

    /// Moves the pairs `pairs` next to one another (in range) and relinks at `t`.
    fn bring(medium: &mut Medium, spatial: &mut Spatial, pairs: &[usize], t: u64) {
        let positions: Vec<Position> = (0..6)
            .map(|i| {
                let (pair, side) = (i / 2, i % 2);
                let x = if pairs.contains(&pair) {
                    20.0 * pair as f64
                } else {
                    AWAY_M * pair as f64
                };
                Position::new(x, 10.0 * side as f64)
            })
            .collect();
        medium.set_positions(&positions);
        spatial.relink(medium, t);
    }

    #[test]
    fn a_merge_ends_only_while_its_holders_share_one_time() {
        let (mut medium, mut spatial) = three_pairs();
        let present = [true; 6];
        // No two numbers alike: no conflict anywhere.
        let distinct: Vec<Option<(u16, u16)>> = (0..6).map(|i| Some((i, 8))).collect();
        let mut clashing = distinct.clone();
        clashing[2] = clashing[0];
        let team = |times: [u64; 3]| -> Vec<u64> { (0..6).map(|i| times[i / 2]).collect() };
        assert_eq!(spatial.topology().components(), [0, 0, 2, 2, 4, 4]);
        bring(&mut medium, &mut spatial, &[0, 1], 1_000_000);
        assert_eq!(spatial.merges().merges, 1);
        // Pairs 0 and 1 on their own times, 330.9 s apart: not over, whatever the numbers.
        let apart = team([5_000_000, 335_900_000, 9_000_000]);
        spatial.check_merges(1_100_000, &distinct, &apart, &present);
        assert_eq!(spatial.merges().unresolved, 1);
        assert_eq!(spatial.merges().to_one_time_s, None);
        // On one time but in conflict: not over; one time reached 0.5 s in.
        let two_on_one = team([7_000_000, 7_000_400, 9_000_000]);
        spatial.check_merges(1_500_000, &clashing, &two_on_one, &present);
        let m = spatial.merges();
        assert_eq!((m.unresolved, m.to_one_time_s), (1, Some(0.5)));
        // Pair 2 arrives on a time of its own, and the numbers clash no more: neither
        // merge is over while pair 2's time is apart.
        bring(&mut medium, &mut spatial, &[0, 1, 2], 2_000_000);
        spatial.check_merges(2_000_000, &distinct, &two_on_one, &present);
        let m = spatial.merges();
        assert_eq!((m.merges, m.unresolved, m.to_no_conflict_s), (2, 2, None));
        // All on one time: both end, the first 1.5 s after it began.
        let one = team([8_000_000, 8_000_300, 8_000_900]);
        spatial.check_merges(2_500_000, &distinct, &one, &present);
        let m = spatial.merges();
        assert_eq!((m.unresolved, m.to_no_conflict_s), (0, Some(1.5)));
        assert_eq!(m.to_one_time_s, Some(0.5));
    }

    #[test]
    fn slot_holders_on_two_times_are_not_on_one() {
        let all = |_: usize| true;
        let held = [Some((0, 8)), Some((1, 8)), None];
        // Two teams' own times, 330.9 s apart: whatever their numbers, not one time.
        assert!(!on_one_time(&held, &[5_000_000, 335_900_000, 0], all));
        // Within the bound, on either side of it.
        assert!(on_one_time(
            &held,
            &[5_000_000, 5_000_000 + ONE_TIME_US, 0],
            all
        ));
        assert!(!on_one_time(
            &held,
            &[5_000_000, 5_000_001 + ONE_TIME_US, 0],
            all
        ));
        // A node without a slot, or outside the component, does not count.
        assert!(on_one_time(
            &held,
            &[5_000_000, 5_000_100, 9_999_999_999],
            all
        ));
        assert!(on_one_time(&held, &[5_000_000, 335_900_000, 0], |i| i != 1));
        // No holder, or one: one time.
        assert!(on_one_time(&[None, None, None], &[0, 1 << 40, 7], all));
        assert!(on_one_time(&held, &[5_000_000, 335_900_000, 0], |i| i == 0));
    }
}
