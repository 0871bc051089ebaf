//! The spatial-reuse oracle (`docs/simulator.md`, "The oracle"): the link graph of a
//! simulated topology, a centralised greedy distance-2 colouring of it, and the goodput and
//! mean age a schedule with full knowledge would reach; plus the graph questions the sweep
//! asks of a scheme's schedule (two-hop slot conflicts, connected components).
//!
//! Everything here is computed analytically from the colouring and the link error rates
//! (nothing is simulated), and is deterministic: ties are broken by node index.

/// Links whose packet error rate is at or above this are not links.
pub const LINK_PER_LIMIT: f64 = 0.1;

/// An undirected graph on nodes `0..n`, with adjacency lists and bit sets.
#[derive(Clone, Debug, PartialEq)]
pub struct Topology {
    neighbours: Vec<Vec<usize>>,
    bits: Vec<Vec<u64>>,
}

impl Topology {
    /// The graph on `n` nodes in which i and j (i != j) are linked when `per(i, j)` and
    /// `per(j, i)` are both below [`LINK_PER_LIMIT`].
    pub fn from_per(n: usize, per: impl Fn(usize, usize) -> f64) -> Topology {
        let words = n.div_ceil(64);
        let mut t = Topology {
            neighbours: vec![Vec::new(); n],
            bits: vec![vec![0; words]; n],
        };
        for i in 0..n {
            for j in i + 1..n {
                if per(i, j) < LINK_PER_LIMIT && per(j, i) < LINK_PER_LIMIT {
                    t.link(i, j);
                }
            }
        }
        t
    }

    fn link(&mut self, i: usize, j: usize) {
        self.neighbours[i].push(j);
        self.neighbours[j].push(i);
        self.bits[i][j / 64] |= 1 << (j % 64);
        self.bits[j][i / 64] |= 1 << (i % 64);
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.neighbours.len()
    }

    /// Whether there are no nodes.
    pub fn is_empty(&self) -> bool {
        self.neighbours.is_empty()
    }

    /// The neighbours of `i`, in increasing order.
    pub fn neighbours(&self, i: usize) -> &[usize] {
        &self.neighbours[i]
    }

    /// Whether i and j are linked.
    pub fn linked(&self, i: usize, j: usize) -> bool {
        self.bits[i][j / 64] >> (j % 64) & 1 == 1
    }

    /// Whether i != j are at most two hops apart (linked, or with a common neighbour).
    pub fn within_two_hops(&self, i: usize, j: usize) -> bool {
        i != j
            && (self.linked(i, j)
                || self.bits[i]
                    .iter()
                    .zip(&self.bits[j])
                    .any(|(a, b)| a & b != 0))
    }

    /// The connected component of each node, labelled by its smallest member.
    pub fn components(&self) -> Vec<usize> {
        let mut label = vec![usize::MAX; self.len()];
        for root in 0..self.len() {
            if label[root] != usize::MAX {
                continue;
            }
            label[root] = root;
            let mut stack = vec![root];
            while let Some(v) = stack.pop() {
                for &w in &self.neighbours[v] {
                    if label[w] == usize::MAX {
                        label[w] = root;
                        stack.push(w);
                    }
                }
            }
        }
        label
    }

    /// Unordered pairs of nodes within two hops of each other whose slots overlap, among the
    /// nodes for which `counted` is true (nodes without a slot never conflict). A slot is
    /// `(slot, cycle_slots)` on the team's common slot grid: slot s of a cycle of c recurs at
    /// s + k c, so two overlap when their slots agree modulo the greatest common divisor of
    /// their cycles (the shorter cycle, for the power-of-two cycles TDMA uses across hops;
    /// plain equality when the cycles are equal).
    pub fn two_hop_conflicts(
        &self,
        slots: &[Option<(u16, u16)>],
        counted: impl Fn(usize) -> bool,
    ) -> u64 {
        let held: Vec<(usize, u16, u16)> = slots
            .iter()
            .enumerate()
            .filter(|&(i, _)| counted(i))
            .filter_map(|(i, s)| s.map(|(slot, cycle)| (i, slot, cycle.max(1))))
            .collect();
        let mut conflicts = 0;
        for (k, &(i, si, ci)) in held.iter().enumerate() {
            for &(j, sj, cj) in &held[k + 1..] {
                let g = gcd(ci, cj);
                if si % g == sj % g && self.within_two_hops(i, j) {
                    conflicts += 1;
                }
            }
        }
        conflicts
    }

    /// A greedy distance-2 colouring: nodes in order of decreasing degree (ties: lower index
    /// first), each given the smallest colour that no node within two hops already has. No
    /// two nodes within two hops share a colour.
    pub fn distance2_colouring(&self) -> Vec<u16> {
        let n = self.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| (std::cmp::Reverse(self.neighbours[i].len()), i));
        let mut colour: Vec<Option<u16>> = vec![None; n];
        let mut taken = Vec::new();
        for &v in &order {
            taken.clear();
            for &w in &self.neighbours[v] {
                taken.extend(colour[w]);
                taken.extend(self.neighbours[w].iter().filter_map(|&x| colour[x]));
            }
            taken.sort_unstable();
            taken.dedup();
            let free = taken
                .iter()
                .enumerate()
                .find(|&(k, &c)| usize::from(c) != k)
                .map_or(taken.len(), |(k, _)| k);
            colour[v] = Some(u16::try_from(free).unwrap_or(u16::MAX));
        }
        colour.into_iter().map(Option::unwrap_or_default).collect()
    }
}

/// Probability that at least `needed` of the datagrams arrive, each lost independently with
/// its error rate in `pers` (an embedding of k data and m parity datagrams needs any k).
pub fn complete_probability(pers: &[f64], needed: usize) -> f64 {
    // dist[a]: probability that exactly a of the datagrams so far arrived.
    let mut dist = vec![0.0; pers.len() + 1];
    dist[0] = 1.0;
    for (seen, &per) in pers.iter().enumerate() {
        for a in (0..=seen + 1).rev() {
            let arrived = if a > 0 {
                dist[a - 1] * (1.0 - per)
            } else {
                0.0
            };
            dist[a] = dist[a] * per + arrived;
        }
    }
    dist.iter().skip(needed).sum()
}

/// What the oracle reaches on one topology.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OracleFigures {
    /// Colours of the distance-2 colouring: minimal slots per cycle.
    pub slots: usize,
    /// Embeddings each node sends per second: min(camera rate, 1 / (slots x T_emb)).
    pub rate_per_s: f64,
    /// Embeddings delivered per second, summed over ordered in-range pairs (i, j).
    pub goodput_per_s: f64,
    /// Mean age of information over the ordered in-range pairs, ms (0 with none).
    pub aoi_mean_ms: f64,
    /// Ordered in-range pairs.
    pub pairs: usize,
}

/// The oracle on `topo`: every node sends once per cycle of as many minimal slots (each
/// `t_emb_s` long) as the distance-2 colouring has colours, at most at `camera_hz`.
/// `success(i, j)` is the probability that an embedding of i reaches j complete. For a pair
/// with success p and send interval T = 1 / rate, the mean age is
/// T_emb + 1 / (2 camera rate) + T (2 - p) / (2 p): the slot's airtime, the mean wait from a
/// capture to the slot, and the mean of a sawtooth whose periods are geometric multiples of T.
pub fn oracle(
    topo: &Topology,
    t_emb_s: f64,
    camera_hz: f64,
    success: impl Fn(usize, usize) -> f64,
) -> OracleFigures {
    let colours = topo.distance2_colouring();
    let slots = colours
        .iter()
        .map(|&c| usize::from(c) + 1)
        .max()
        .unwrap_or(0);
    let rate = if slots > 0 {
        camera_hz.min(1.0 / (slots as f64 * t_emb_s))
    } else {
        0.0
    };
    let (mut goodput, mut age_sum, mut pairs) = (0.0, 0.0, 0);
    for i in 0..topo.len() {
        for &j in topo.neighbours(i) {
            let p = success(i, j);
            goodput += rate * p;
            pairs += 1;
            age_sum += if p > 0.0 {
                t_emb_s + 0.5 / camera_hz + (2.0 - p) / (2.0 * p * rate)
            } else {
                f64::INFINITY
            };
        }
    }
    OracleFigures {
        slots,
        rate_per_s: rate,
        goodput_per_s: goodput,
        aoi_mean_ms: if pairs > 0 {
            age_sum / pairs as f64 * 1e3
        } else {
            0.0
        },
        pairs,
    }
}

/// The greatest common divisor (of two cycle lengths, both at least 1).
fn gcd(a: u16, b: u16) -> u16 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn graph(n: usize, edges: &[(usize, usize)]) -> Topology {
        Topology::from_per(n, |i, j| {
            let e = (i.min(j), i.max(j));
            if edges.contains(&e) {
                0.0
            } else {
                1.0
            }
        })
    }

    #[test]
    fn colouring_is_a_distance_2_colouring_of_random_graphs() {
        let mut rng = Rng::new(42);
        for round in 0..200 {
            let n = 1 + rng.below_u64(60) as usize;
            let density = rng.f64() * 0.3;
            let mut edges = Vec::new();
            for i in 0..n {
                for j in i + 1..n {
                    if rng.chance(density) {
                        edges.push((i, j));
                    }
                }
            }
            let t = graph(n, &edges);
            let c = t.distance2_colouring();
            let cycle = c.iter().max().map_or(1, |&m| m + 1);
            let slots: Vec<Option<(u16, u16)>> = c.iter().map(|&x| Some((x, cycle))).collect();
            assert_eq!(t.two_hop_conflicts(&slots, |_| true), 0, "round {round}");
            for i in 0..n {
                for j in 0..n {
                    if t.within_two_hops(i, j) {
                        assert_ne!(c[i], c[j], "round {round}: {i} and {j}");
                    }
                }
                // Greedy: never more colours than the two-hop neighbourhood needs.
                let reach = (0..n).filter(|&j| t.within_two_hops(i, j)).count();
                assert!(usize::from(c[i]) <= reach, "round {round}");
            }
        }
    }

    #[test]
    fn three_node_line_by_hand() {
        // 0 - 1 - 2: all within two hops, three colours; the middle (degree 2) first.
        let t = graph(3, &[(0, 1), (1, 2)]);
        assert_eq!(t.distance2_colouring(), vec![1, 0, 2]);
        assert!(t.within_two_hops(0, 2) && !t.linked(0, 2));
        // T_emb 10 ms: a cycle of 3 slots is 30 ms, 33.3/s, capped at the camera's 15/s.
        // Four ordered in-range pairs (0->1, 1->0, 1->2, 2->1), each delivering 15/s at p = 1.
        let f = oracle(&t, 0.010, 15.0, |_, _| 1.0);
        assert_eq!((f.slots, f.pairs), (3, 4));
        assert!((f.rate_per_s - 15.0).abs() < 1e-12);
        assert!((f.goodput_per_s - 60.0).abs() < 1e-9);
        // Age: 10 ms + 1 / 30 s + (1 / 15 s) / 2 = 10 + 33.33 + 33.33 ms.
        assert!(
            (f.aoi_mean_ms - (10.0 + 2000.0 / 30.0)).abs() < 1e-9,
            "{f:?}"
        );
        // At T_emb 40 ms the cycle (120 ms) is slower than the camera: 8.33/s; with p = 0.5
        // on every pair, 4 x 8.33 x 0.5 = 16.7/s and age 40 + 33.3 + 120 x 1.5 ms.
        let slow = oracle(&t, 0.040, 15.0, |_, _| 0.5);
        assert!((slow.goodput_per_s - 4.0 / 0.12 * 0.5).abs() < 1e-9);
        assert!((slow.aoi_mean_ms - (40.0 + 1000.0 / 30.0 + 180.0)).abs() < 1e-9);
        // Same slot at both ends of the line: one conflict; at the ends of 0 - 1 - 2 - 3, none.
        let slots = [Some((4, 8)), Some((1, 8)), Some((4, 8))];
        assert_eq!(t.two_hop_conflicts(&slots, |_| true), 1);
        assert_eq!(t.two_hop_conflicts(&slots, |i| i != 2), 0);
        // Cycles of 4 and 8 on one grid: slot 1 of 4 recurs at 5 of 8, not at 3 of 8.
        let mixed = [Some((1, 4)), None, Some((5, 8))];
        assert_eq!(t.two_hop_conflicts(&mixed, |_| true), 1);
        assert_eq!(
            t.two_hop_conflicts(&[Some((1, 4)), None, Some((3, 8))], |_| true),
            0
        );
        let longer = graph(4, &[(0, 1), (1, 2), (2, 3)]);
        assert_eq!(
            longer.two_hop_conflicts(&[Some((0, 8)), None, None, Some((0, 8))], |_| true),
            0
        );
        assert_eq!(longer.components(), vec![0, 0, 0, 0]);
        assert_eq!(graph(4, &[(1, 3)]).components(), vec![0, 1, 2, 1]);
    }

    #[test]
    fn complete_probability_counts_any_k_of_n() {
        assert_eq!(complete_probability(&[0.0; 5], 5), 1.0);
        assert!((complete_probability(&[0.1; 5], 5) - 0.9f64.powi(5)).abs() < 1e-12);
        // Any 5 of 6: all 6, or exactly one lost.
        let p = 0.9f64.powi(6) + 6.0 * 0.1 * 0.9f64.powi(5);
        assert!((complete_probability(&[0.1; 6], 5) - p).abs() < 1e-12);
        assert_eq!(complete_probability(&[1.0, 1.0], 1), 0.0);
        assert_eq!(complete_probability(&[], 0), 1.0);
    }
}
