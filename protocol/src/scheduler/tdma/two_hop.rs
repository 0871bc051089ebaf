//! What a TDMA node knows of the slots held two hops away: the nodes its peers report
//! hearing (with the slot and cycle they hear each one announce) that it does not hear
//! itself, and when two slot claims overlap on the common slot grid.
//!
//! Invariant: the map holds at most [`MAX_TWO_HOP`] nodes, only slot holders, never this
//! node and never a node heard directly while it is live (the caller removes one when it
//! is heard, and inserts only reports on holders it does not hear).

use std::collections::BTreeMap;

use crate::wire::{ReceptionReport, NO_SLOT, REPORT_FLAG_RELAYED};
use crate::{Instant, NodeId};

/// The most two-hop-only nodes remembered: a key holder reporting made-up node ids fills
/// the map, never memory.
pub(crate) const MAX_TWO_HOP: usize = 256;

/// A slot claim: (slot, the cycle in slots it recurs in; 0 when unknown).
pub(crate) type Claim = (u16, u16);

/// One node heard only through a peer's reports.
#[derive(Clone, Debug)]
pub(crate) struct Relayed {
    /// The slot and cycle the reporting peer hears it announce.
    pub(crate) claim: Claim,
    /// The peer that reported it last.
    pub(crate) via: NodeId,
    /// That peer hears it itself (its report was not [`REPORT_FLAG_RELAYED`]): only such a
    /// claim is relayed on.
    pub(crate) first_hand: bool,
    /// Until when the report holds (the reporting peer's reports rotate: it names each
    /// node it hears every few messages, so this spans several of its rotations).
    pub(crate) until: Instant,
}

/// The two-hop-only nodes this node has been told of.
#[derive(Clone, Debug, Default)]
pub(crate) struct TwoHop {
    nodes: BTreeMap<NodeId, Relayed>,
}

impl TwoHop {
    /// Takes in a peer's report on `report.node_id` at `now`, held until `until`, and
    /// returns whether the caller is to act on its claim (test it for a conflict). The
    /// caller has checked that the node is neither this one nor a live peer. A relayed
    /// report does not replace a first-hand one that still holds (the first-hand claim is
    /// the newer knowledge of the two), and is not acted on. A report that finds the map
    /// full is acted on but not kept: made-up ids filling the map hide no real conflict.
    #[must_use]
    pub(crate) fn insert(
        &mut self,
        report: &ReceptionReport,
        via: NodeId,
        now: Instant,
        until: Instant,
    ) -> bool {
        let node = NodeId(report.node_id);
        let first_hand = report.flags & REPORT_FLAG_RELAYED == 0;
        match self.nodes.get(&node) {
            Some(known) if !first_hand && known.first_hand && known.until > now => return false,
            None if self.nodes.len() >= MAX_TWO_HOP => return true,
            _ => {}
        }
        self.nodes.insert(
            node,
            Relayed {
                claim: (report.slot, report.cycle_slots),
                via,
                first_hand,
                until,
            },
        );
        true
    }

    /// Forgets `node` (it is heard directly now).
    pub(crate) fn remove(&mut self, node: NodeId) -> bool {
        self.nodes.remove(&node).is_some()
    }

    /// Forgets every report that no longer holds at `now`, and those `via` peers for which
    /// `gone` is true (forgotten by the scheduler).
    pub(crate) fn prune(&mut self, now: Instant, gone: impl Fn(NodeId) -> bool) {
        self.nodes.retain(|_, r| r.until > now && !gone(r.via));
    }

    /// The reports that hold at `now`, with their node ids.
    pub(crate) fn current(&self, now: Instant) -> impl Iterator<Item = (NodeId, &Relayed)> {
        self.nodes
            .iter()
            .filter(move |(_, r)| r.until > now)
            .map(|(&id, r)| (id, r))
    }
}

/// The greatest common divisor of `a` and `b` (`a` when `b` is 0).
pub(crate) fn gcd(mut a: u16, mut b: u16) -> u16 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// Whether two slot claims ever use the same slot of the grid. In one collision domain
/// (`multi_hop` false) every node uses the team's one cycle, and claims overlap when their
/// slots are equal. Across hops every node's slot lasts one minimal slot of the common grid
/// on network time (grid slot g = network time / minimal slot) and slot s of a cycle of F
/// slots is every grid slot g with g = s (mod F): two claims meet iff their slots agree
/// modulo gcd(F1, F2), which for the power-of-two cycles used across hops is the shorter
/// cycle. A claim whose cycle is unknown (0) is taken at its slot alone.
pub(crate) fn overlaps(multi_hop: bool, a: Claim, b: Claim) -> bool {
    if a.0 == NO_SLOT || b.0 == NO_SLOT {
        return false;
    }
    if !multi_hop || a.1 == 0 || b.1 == 0 {
        return a.0 == b.0;
    }
    let m = gcd(a.1, b.1);
    a.0 % m == b.0 % m
}

/// Across hops: the shortest cycle, a power of two from `floor` up to `cap`, in which a
/// node holding slot number `slot` (its slot is `slot` mod the cycle) overlaps none of
/// `claims`; `None` when it overlaps one even in a cycle of `cap` slots.
///
/// Why this is safe when neighbours shorten their cycles at the same moment: two claims
/// overlap iff their slots agree modulo the shorter cycle, and each node checks its
/// shorter cycle against the other's claim as it last heard it, whose cycle is at least
/// the other's new one or is itself checked by the other; slots that differ modulo a
/// cycle differ modulo every multiple of it.
pub(crate) fn shortest_cycle(
    slot: u16,
    claims: impl Iterator<Item = Claim> + Clone,
    floor: u16,
    cap: u16,
) -> Option<u16> {
    let mut cycle = floor.clamp(1, cap.max(1));
    loop {
        let mine = (slot % cycle, cycle);
        if !claims.clone().any(|c| overlaps(true, mine, c)) {
            return Some(cycle);
        }
        if cycle >= cap {
            return None;
        }
        cycle = (cycle * 2).min(cap);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_relayed_report_never_replaces_a_first_hand_one_that_holds() {
        let at = |ms: u64| Instant::ZERO + Duration::from_millis(ms);
        let report = |slot: u16, flags: u8| ReceptionReport {
            node_id: 9,
            heard: 255,
            flags,
            slot,
            cycle_slots: 16,
        };
        let claim = |map: &TwoHop, ms: u64| {
            map.current(at(ms))
                .map(|(_, r)| (r.claim.0, r.via.0, r.first_hand))
                .collect::<Vec<_>>()
        };
        let mut map = TwoHop::default();
        assert!(map.insert(&report(3, 0), NodeId(1), at(0), at(100)));
        let relayed = report(5, REPORT_FLAG_RELAYED);
        assert!(!map.insert(&relayed, NodeId(2), at(10), at(200)));
        assert_eq!(claim(&map, 50), [(3, 1, true)]);
        // Once the first-hand report has lapsed, the relayed one is what is known.
        assert!(map.insert(&relayed, NodeId(2), at(150), at(300)));
        assert_eq!(claim(&map, 160), [(5, 2, false)]);
        // A first-hand report replaces a relayed one at once.
        assert!(map.insert(&report(7, 0), NodeId(3), at(170), at(400)));
        assert_eq!(claim(&map, 180), [(7, 3, true)]);
    }

    #[test]
    fn a_slot_number_takes_the_shortest_cycle_in_which_it_overlaps_no_claim() {
        assert_eq!(shortest_cycle(3, [].into_iter(), 4, 32), Some(4));
        // 11 is slot 3 in cycles of 4 and 8, both of which meet (3, 16); in 16 it is 11.
        assert_eq!(shortest_cycle(11, [(3, 16)].into_iter(), 4, 32), Some(16));
        // (3, 8) holds every grid slot 11 could have in any cycle of 8 or more.
        assert_eq!(shortest_cycle(11, [(3, 8)].into_iter(), 4, 32), None);
        // (5, 8) meets slot 1 of a cycle of 4; (3, 16) meets neither 1 of 4 nor 1 of 8.
        assert_eq!(
            shortest_cycle(1, [(3, 16), (5, 8)].into_iter(), 4, 32),
            Some(8)
        );
        // A claim without a known cycle is compared slot for slot, in each cycle tried.
        assert_eq!(shortest_cycle(6, [(2, 0)].into_iter(), 4, 32), Some(8));
        assert_eq!(shortest_cycle(2, [(2, 0)].into_iter(), 4, 32), None);
        // The longest cycle bounds the search, even below the floor.
        assert_eq!(shortest_cycle(5, [].into_iter(), 8, 4), Some(4));
        assert_eq!(shortest_cycle(1, [(1, 4)].into_iter(), 4, 4), None);
    }

    #[test]
    fn claims_overlap_on_the_grid_modulo_the_shorter_cycle() {
        assert!(overlaps(true, (3, 8), (11, 16)));
        assert!(overlaps(true, (3, 8), (3, 8)));
        assert!(!overlaps(true, (3, 8), (12, 16)));
        assert!(!overlaps(true, (3, 16), (11, 16)));
        // Cycles that are not nested meet wherever the slots agree modulo their gcd.
        assert!(overlaps(true, (0, 12), (4, 16)));
        assert!(!overlaps(true, (1, 12), (4, 16)));
        // One collision domain: one cycle, equal slots.
        assert!(!overlaps(false, (3, 8), (11, 16)));
        assert!(overlaps(false, (5, 9), (5, 9)));
        assert!(!overlaps(true, (NO_SLOT, 8), (NO_SLOT, 8)));
        assert!(overlaps(true, (2, 0), (2, 8)));
    }

    #[test]
    fn the_map_is_bounded_and_forgets_lapsed_reports() {
        let mut map = TwoHop::default();
        let report = |id: u32| ReceptionReport {
            node_id: id,
            heard: 255,
            flags: 0,
            slot: 1,
            cycle_slots: 8,
        };
        let until = Instant::from_micros(1000);
        for id in 0..(MAX_TWO_HOP as u32 + 10) {
            assert!(map.insert(&report(id), NodeId(5000), Instant::ZERO, until));
        }
        assert_eq!(map.current(Instant::ZERO).count(), MAX_TWO_HOP);
        map.remove(NodeId(0));
        assert_eq!(map.current(Instant::ZERO).count(), MAX_TWO_HOP - 1);
        assert_eq!(map.current(until).count(), 0);
        map.prune(Instant::ZERO, |via| via == NodeId(5000));
        assert_eq!(map.current(Instant::ZERO).count(), 0);
    }
}
