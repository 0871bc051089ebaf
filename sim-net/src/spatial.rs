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

/// A merge of components whose two-hop conflicts have not ended yet.
#[derive(Clone, Copy, Debug)]
struct Merge {
    at: u64,
    /// A node of the merged component.
    anchor: usize,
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
            self.pending.push(Merge { at: t, anchor: c });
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

    /// Ends every pending merge whose component has no two-hop conflict at `t` among its
    /// nodes present now, given each node's slot and cycle.
    pub fn check_merges(&mut self, t: u64, slots: &[Option<(u16, u16)>], present: &[bool]) {
        let (topology, components) = (&self.topology, &self.components);
        let resolved = &mut self.resolved_s;
        self.pending.retain(|m| {
            let c = components[m.anchor];
            let clear =
                topology.two_hop_conflicts(slots, |i| present[i] && components[i] == c) == 0;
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

    /// Merges seen, the longest time from a merge to no conflict among those that ended
    /// (None if none did), and merges still in conflict.
    pub fn merges(&self) -> (u64, Option<f64>, u64) {
        let longest = self.resolved_s.iter().copied().reduce(f64::max);
        (self.merges, longest, self.pending.len() as u64)
    }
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
