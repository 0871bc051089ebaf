//! The TDMA scheduler across hops (issue 12): a line of robots where each hears only its
//! nearest neighbours, on the ideal channel of `common::team` (no collisions: what is
//! checked is the schedule itself). Slots must be unique within two hops, the cycle must
//! follow the two-hop neighbourhood rather than the team, network time must be one along
//! the line, and two lines that meet end to end must merge into one schedule.

mod common;

use common::opened;
use common::team::{beacon, tdma, Team, TEAM_KEY};
use covis_protocol::wire::{
    ReceptionReport, ScheduleBlock, NO_SLOT, REPORT_FLAG_CONFLICT, REPORT_FLAG_RELAYED,
};
use covis_protocol::{SchedulerState, SchedulerStatus};

/// One second of true time.
const S: u64 = 1_000_000;

/// Whether two claims (slot, cycle) ever use the same slot of the common grid: their slots
/// agree modulo the gcd of their cycles (docs/scheduling.md, "Across hops").
fn overlap(a: (u16, u16), b: (u16, u16)) -> bool {
    let (mut x, mut y) = (a.1, b.1);
    while y != 0 {
        (x, y) = (y, x % y);
    }
    a.0 % x == b.0 % x
}

/// The slot a node holds and the cycle it uses, as a claim.
fn claim_of(status: &SchedulerStatus) -> (u16, u16) {
    (
        status.slot.expect("the node holds a slot"),
        status.cycle_slots,
    )
}

/// Each node's status at the team's current time.
fn statuses(team: &Team) -> Vec<SchedulerStatus> {
    team.nodes
        .iter()
        .map(|n| n.ep.scheduler_status(n.local(team.t)))
        .collect()
}

/// Pairs of nodes within two hops (hop `radius` nodes along the line) whose slots overlap.
fn two_hop_conflicts(status: &[SchedulerStatus], radius: usize) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    for i in 0..status.len() {
        for j in i + 1..(i + 2 * radius + 1).min(status.len()) {
            let (Some(a), Some(b)) = (status[i].slot, status[j].slot) else {
                continue;
            };
            if overlap((a, status[i].cycle_slots), (b, status[j].cycle_slots)) {
                pairs.push((i, j));
            }
        }
    }
    pairs
}

/// The largest disagreement of network times at the team's current time: over the whole
/// line, and between nodes within two hops (`radius` nodes either side per hop).
fn time_spread(team: &Team, radius: usize) -> (u64, u64) {
    let times: Vec<u64> = team.nodes.iter().map(|n| n.network_time(team.t)).collect();
    let spread = |w: &[u64]| w.iter().max().unwrap() - w.iter().min().unwrap();
    let local = times.windows(2 * radius + 1).map(spread).max().unwrap_or(0);
    (spread(&times), local)
}

/// Six nodes on a line, each hearing `radius` on either side, settled for 6 s (seed 7):
/// where the tests of forged reports start.
fn settled_line_of_six(radius: usize) -> Team {
    line(6, radius, 6, 7, |_, _, _| true).0
}

/// Runs `n` nodes on a line where node i hears node j while `|i - j| <= radius` and
/// `linked(t, i, j)`, until `secs`; returns the team and the worst time spreads (the
/// line's, within two hops) over the last second.
fn line(
    n: usize,
    radius: usize,
    secs: u64,
    seed: u64,
    linked: impl Fn(u64, usize, usize) -> bool,
) -> (Team, (u64, u64)) {
    let mut team = Team::new(n, seed, |_| tdma());
    let mut spread = (0, 0);
    let end = secs * S;
    team.run(
        end,
        |_, _| true,
        |t, i, j| i.abs_diff(j) <= radius && linked(t, i, j),
        |team| {
            if team.t + S >= end && team.t.is_multiple_of(10_000) {
                let (all, local) = time_spread(team, radius);
                spread = (spread.0.max(all), spread.1.max(local));
            }
        },
    );
    (team, spread)
}

#[test]
fn a_line_holds_slots_unique_within_two_hops_and_reuses_them_beyond() {
    // Several seeds: with cycles of different lengths side by side, two nodes whose longest
    // cycles differ must still agree on a conflict (seeds 1 and 3 once kept one for good).
    for seed in [42, 1, 3] {
        a_line_of_28(seed);
    }
}

/// Each node hears the two nearest on either side: it can tell a corroborated time from
/// one peer's (docs/scheduling.md: a chain where each node hears one node each side never
/// corroborates, and only slews). Clocks start up to 1000 s apart; the line agrees within
/// 150-290 us, and two hops within 85-105 us, from 6 s on.
fn a_line_of_28(seed: u64) {
    let (radius, n) = (2, 28);
    let (team, (spread, local)) = line(n, radius, 8, seed, |_, _, _| true);
    let status = statuses(&team);
    eprintln!(
        "seed {seed}, radius {radius}: spread {spread} us, {local} us within two hops, slots {:?}, cycles {:?}",
        status.iter().map(|s| s.slot).collect::<Vec<_>>(),
        status.iter().map(|s| s.cycle_slots).collect::<Vec<_>>()
    );
    assert!(
        local < 300,
        "radius {radius}: two hops apart differ by {local} us"
    );
    assert!(
        spread < 1000,
        "radius {radius}: network times differ by {spread} us"
    );
    assert!(status.iter().all(|s| s.state == SchedulerState::Active));
    assert_eq!(two_hop_conflicts(&status, radius), [], "radius {radius}");
    // A node hears at most 2 r others and has at most 4 r within two hops (fewer at the
    // ends). Its cycle is never longer than the power of two above that neighbourhood
    // (with room for listeners), never the team's 28; and it is shorter wherever the
    // node's slot number recurs nowhere within two hops in the shorter cycle (slots are
    // reused within a two-hop neighbourhood by nodes four hops apart): here, at most half
    // the nodes with a full two-hop neighbourhood need the longer cycle.
    let (mut full, mut shorter) = (0, 0);
    for (i, s) in status.iter().enumerate() {
        let two_hop = ((i + 2 * radius).min(n - 1) + 1 - i.saturating_sub(2 * radius)) as u16;
        assert!(
            s.cycle_slots <= 2 * two_hop.next_power_of_two(),
            "radius {radius}, node {i}: {s:?}"
        );
        assert!(s.cycle_slots < n as u16, "radius {radius}, node {i}: {s:?}");
        assert!(s.cycle_slots.is_power_of_two(), "{s:?}");
        if usize::from(two_hop) == 4 * radius + 1 {
            full += 1;
            shorter += usize::from(s.cycle_slots < two_hop.next_power_of_two());
        }
    }
    assert!(
        2 * shorter >= full,
        "radius {radius}: {shorter} of {full} in shorter cycles"
    );
    // Every node sends: at least one embedding per cycle in the last seconds.
    for (i, node) in team.nodes.iter().enumerate() {
        let sent = node.ep.stats().embeddings_sent;
        assert!(sent >= 20, "radius {radius}, node {i} sent {sent}");
    }
}

#[test]
fn a_short_line_runs_the_shortest_cycle_across_hops() {
    // Three nodes in a row: the ends are two hops apart, so the geometry is the one across
    // hops, and three slots are needed. The shortest cycle across hops is the largest power
    // of two <= S (4 at 6 Mbit/s, S = 5): every node sends in a cycle of 4, no slower.
    let (team, _) = line(3, 1, 4, 7, |_, _, _| true);
    let status = statuses(&team);
    assert_eq!(two_hop_conflicts(&status, 1), []);
    for (i, s) in status.iter().enumerate() {
        assert!(s.multi_hop, "node {i}: {s:?}");
        assert_eq!(s.cycle_slots, 4, "node {i}: {s:?}");
    }
}

#[test]
fn two_lines_that_meet_merge_their_time_and_resolve_their_conflicts() {
    // Nodes 0-9 and 10-19 are two lines of five-node reach that settle apart (their own
    // network times, their own slots); from 3 s on nodes 9 and 10 hear each other, as do 8
    // and 10, 9 and 11 (radius 2), so slots collide within two hops where they meet until
    // the conflicts are resolved.
    let apart = |t: u64, i: usize, j: usize| (i < 10) == (j < 10) || t >= 3 * S;
    let (team, (spread, local)) = line(20, 2, 7, 43, apart);
    let status = statuses(&team);
    eprintln!(
        "merged: spread {spread} us, {local} us within two hops, slots {:?}, conflicts {:?}",
        status.iter().map(|s| s.slot).collect::<Vec<_>>(),
        status.iter().map(|s| s.conflicts).collect::<Vec<_>>()
    );
    assert!(local < 300, "merged lines, two hops apart: {local} us");
    assert!(spread < 1000, "merged lines differ by {spread} us");
    assert_eq!(two_hop_conflicts(&status, 2), []);
    assert!(status.iter().all(|s| s.state == SchedulerState::Active));
}

#[test]
fn a_line_that_closes_into_one_room_moves_every_slot_into_the_shorter_cycle() {
    // Five nodes, each hearing only its neighbours, lay out power-of-two cycles of minimal
    // slots; from 3 s on all hear each other and the cycle becomes one camera period of at
    // least S slots. Every node must then hold a slot inside it and send: a slot number
    // beyond it must move although nothing lapses (traffic keeps arriving: a wake-up at
    // its old slot would be put off forever), and slot numbers are no longer taken modulo
    // the cycle.
    let closed = |t: u64, i: usize, j: usize| i.abs_diff(j) <= 1 || t >= 3 * S;
    let mut team = Team::new(5, 44, |_| tdma());
    let mut before = Vec::new();
    let mut sent_at_5s = [0; 5];
    team.run(
        8 * S,
        |_, _| true,
        closed,
        |team| {
            if team.t == 3 * S - 10_000 {
                before = statuses(team);
            }
            if team.t == 5 * S {
                for (k, n) in team.nodes.iter().enumerate() {
                    sent_at_5s[k] = n.ep.stats().embeddings_sent;
                }
            }
        },
    );
    assert!(
        before.iter().all(|s| s.multi_hop),
        "the line should lay out its cycles across hops first: {before:?}"
    );
    let status = statuses(&team);
    for (k, s) in status.iter().enumerate() {
        assert!(!s.multi_hop, "node {k}: {s:?}");
        let slot = s.slot.expect("holding a slot");
        assert!(slot < s.cycle_slots, "node {k}: {s:?}");
        let sent = team.nodes[k].ep.stats().embeddings_sent - sent_at_5s[k];
        assert!(sent >= 30, "node {k} sent {sent} in the last 3 s: {s:?}");
    }
}

#[test]
fn an_overlap_that_the_shorter_cycle_never_ends_is_taken_for_a_conflict() {
    // Node 97, two hops from node 0, holds a slot that overlaps node 0's in a shorter cycle
    // and never grows: it does not know of node 0 (while the two overlap it transmits in
    // every instance of node 0's slot, and the node between may decode only the stronger
    // of them; seen in the simulator's 16-robot grid). A neighbour (node 98, forged) reports
    // it to node 0 alone from 6 s on. Node 0 moves to a slot that overlaps it no more.
    let radius = 1;
    let (mut team, before, claim) = line_and_overlapping_claim(0);
    let slot = before.slot.expect("node 0 holds a slot");
    let mut report = forged_report(0, 97, |_| claim);
    // Within a second: the overlap lasts four cycles and a report rotation (five cycles of
    // 48 ms here), then node 0, the lower id, sees the conflict unanswered for four more.
    team.run(
        7 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        &mut report,
    );
    let after = statuses(&team).remove(0);
    let moved = after.slot.expect("node 0 holds a slot");
    assert_ne!(moved, slot, "{after:?}");
    assert!(!overlap((moved, after.cycle_slots), claim), "{after:?}");
    assert!(after.conflicts > before.conflicts);
    assert!(after.slot_picks > before.slot_picks, "{after:?}");
    assert!(two_hop_conflicts(&statuses(&team), radius).is_empty());
}

/// The line of six of `an_overlap_that_the_shorter_cycle_never_ends_is_taken_for_a_conflict`, settled, with the node at index `at`'s status and a
/// claim that overlaps its slot in a cycle half as long (the same number modulo that
/// cycle, not modulo its own).
fn line_and_overlapping_claim(at: usize) -> (Team, SchedulerStatus, (u16, u16)) {
    let team = settled_line_of_six(1);
    let status = statuses(&team).remove(at);
    assert!(status.multi_hop, "{status:?}");
    let (slot, cycle) = (
        status.slot.expect("the node holds a slot"),
        status.cycle_slots,
    );
    let half = (cycle / 2).max(1);
    let claim = (slot ^ half, half);
    assert!(overlap((slot, cycle), claim) && claim.0 % cycle != slot % cycle);
    (team, status, claim)
}

#[test]
fn the_higher_id_of_a_lasting_overlap_moves_at_its_first_conflict() {
    // The overlap above seen by the line's last node (id 6) and held by id 3, which it
    // hears of from no one else (three hops away). The higher id of the two moves as soon
    // as the overlap is taken for a conflict; the lower id (node 0 above) keeps seeing the
    // conflict for four more of its cycles, one conflict a cycle, before it moves.
    let last = 5;
    let (mut team, before, claim) = line_and_overlapping_claim(last);
    team.run(
        7 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= 1,
        forged_report(last, 3, |_| claim),
    );
    let after = statuses(&team).remove(last);
    let moved = after.slot.expect("the node holds a slot");
    assert!(!overlap((moved, after.cycle_slots), claim), "{after:?}");
    assert_eq!(after.slot_picks, before.slot_picks + 1, "{after:?}");
    assert_eq!(after.conflicts, before.conflicts + 1, "{after:?}");
}

#[test]
fn a_holder_that_grows_out_of_an_overlap_in_time_raises_no_conflict() {
    // The overlap that makes node 0 move in the test above ends after two of node 0's
    // cycles: the holder grows to node 0's cycle, as one told of node 0 by a report does.
    // That is before the overlap has lasted four cycles and a report rotation, so node 0
    // takes no conflict and keeps its slot.
    let (mut team, before, claim) = line_and_overlapping_claim(0);
    let cycle_us = before.slot_us * u64::from(before.cycle_slots);
    let grows_at = 6 * S + 2 * cycle_us;
    let grown = (claim.0, before.cycle_slots);
    assert!(!overlap((before.slot.unwrap(), before.cycle_slots), grown));
    team.run(
        8 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= 1,
        forged_report(0, 97, move |t| if t < grows_at { claim } else { grown }),
    );
    let after = statuses(&team).remove(0);
    assert_eq!(after.slot, before.slot, "{after:?}");
    assert_eq!(after.slot_picks, before.slot_picks, "{after:?}");
    assert_eq!(after.conflicts, before.conflicts, "{after:?}");
}

/// Every 50 ms, a beacon from node 98 (forged, listening) to the node at index `to` alone,
/// reporting node `holder` holding `claim(t)` at true time t.
fn forged_report(
    to: usize,
    holder: u32,
    claim: impl Fn(u64) -> (u16, u16),
) -> impl FnMut(&mut Team) {
    forged_report_with(FORGED, to, holder, claim)
}

/// How a forged reporter sends: its node id, once every `every_us` of true time at
/// `phase_us` into each such period, its report with `flags`, its block announcing a count
/// of `count` slots (a report holds for four of the rotations that count implies, at least
/// one: docs/scheduling.md).
#[derive(Clone, Copy)]
struct Forging {
    reporter: u32,
    every_us: u64,
    phase_us: u64,
    flags: u8,
    count: u16,
}

/// [`forged_report`]'s reporter.
const FORGED: Forging = Forging {
    reporter: 98,
    every_us: 50_000,
    phase_us: 0,
    flags: 0,
    count: 0,
};

/// A listening node's schedule block (no slot) carrying `reports`, stamped with the network
/// time of the node at index `to` now.
fn listening_block(team: &Team, to: usize, reports: Vec<ReceptionReport>) -> ScheduleBlock {
    ScheduleBlock {
        network_time_us: team.nodes[to].network_time(team.t),
        slot: NO_SLOT,
        cycle_in_use: 0,
        cycle_slots: 0,
        rate_centihertz: 0,
        flags: 0,
        reports,
    }
}

/// [`forged_report`] as `how` says.
fn forged_report_with(
    how: Forging,
    to: usize,
    holder: u32,
    claim: impl Fn(u64) -> (u16, u16),
) -> impl FnMut(&mut Team) {
    let mut counter = 0;
    move |team: &mut Team| {
        if team.t % how.every_us != how.phase_us {
            return;
        }
        let (slot, cycle_slots) = claim(team.t);
        let report = ReceptionReport {
            node_id: holder,
            heard: 255,
            flags: how.flags,
            slot,
            cycle_slots,
        };
        let mut block = listening_block(team, to, vec![report]);
        block.cycle_slots = how.count;
        counter += 1;
        let t = team.t;
        team.send(t + 100, to, &beacon(how.reporter, counter, &block));
    }
}

#[test]
fn a_claim_in_a_cycle_of_one_is_never_a_lasting_overlap() {
    // A claim in a cycle of 1 meets every slot number: no pick ends the overlap, so taking
    // it for a conflict would make node 0 re-pick again and again for as long as a key
    // holder reports it (docs/security.md, "Two-hop reports").
    let radius = 1;
    let mut team = settled_line_of_six(radius);
    let before = statuses(&team).remove(0);
    let slot = before.slot.expect("node 0 holds a slot");
    let claim = (slot + 1, 1);
    team.run(
        10 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        forged_report(0, 97, |_| claim),
    );
    let after = statuses(&team).remove(0);
    assert_eq!(after.slot_picks, before.slot_picks, "{before:?} {after:?}");
    assert_eq!(after.conflicts, before.conflicts, "{after:?}");
}

#[test]
fn a_conflict_the_lower_id_hears_of_seldom_still_moves_it() {
    // Node 97, two hops from node 0, holds node 0's own slot number and does not know of
    // node 0. A neighbour (node 98, forged) reports it to node 0 alone, once every 300 ms:
    // six of node 0's cycles of 48 ms, more than the four a conflict may go unanswered
    // between two sightings before the lower id counts it afresh. The reporter counts 18
    // slots (a rotation of two messages), so the claim is kept between its reports, and
    // node 0, the lower id, keeps seeing the conflict and moves.
    let radius = 1;
    let mut team = settled_line_of_six(radius);
    let before = statuses(&team).remove(0);
    let claim = claim_of(&before);
    team.run(
        9 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        forged_report_with(
            Forging {
                every_us: 300_000,
                count: 18,
                ..FORGED
            },
            0,
            97,
            move |_| claim,
        ),
    );
    let after = statuses(&team).remove(0);
    let moved = after.slot.expect("node 0 holds a slot");
    assert!(!overlap((moved, after.cycle_slots), claim), "{after:?}");
    assert!(after.slot_picks > before.slot_picks, "{after:?}");
    assert!(two_hop_conflicts(&statuses(&team), radius).is_empty());
}

#[test]
fn a_middle_node_reports_a_lost_neighbour_that_shares_a_neighbours_slot() {
    // Node 90 and node 5 (index 4) hold one slot on either side of node 6 (the line's end),
    // so node 6 decodes neither in it: it heard node 90 once (listening, at 6 s) and then
    // lost it, and knows its claim only from a report (node 98's, forged, first hand). Node
    // 5 hears nothing of node 90. Node 6 reports node 90 with that claim, flagged as a
    // conflict, and node 5, the lower id, moves out of it.
    let (before, after, claim) = lost_neighbour_reported(0);
    let moved = after.slot.expect("node 5 holds a slot");
    assert!(!overlap((moved, after.cycle_slots), claim), "{after:?}");
    assert!(after.slot_picks > before.slot_picks, "{after:?}");
}

#[test]
fn a_relayed_claim_is_not_relayed_again() {
    // The same, but node 98 does not hear node 90 itself either: its report is flagged
    // RELAYED. Node 6 keeps the claim but does not relay it: claims relayed in turn keep
    // each other alive after their holder has gone (two robots that lost the same peer would
    // report it to each other for the minute each remembers it). Node 5 keeps its slot.
    let (before, after, _) = lost_neighbour_reported(REPORT_FLAG_RELAYED);
    assert_eq!(after.slot, before.slot, "{after:?}");
    assert_eq!(after.slot_picks, before.slot_picks, "{after:?}");
}

/// The line of six, radius 2, settled; node 6 (index 5) hears node 90 listening at 6 s and
/// never again, and from then on node 98's reports (with `flags`) of node 90 holding node
/// 5's claim. Node 5's status before and at 10 s, and the claim.
fn lost_neighbour_reported(flags: u8) -> (SchedulerStatus, SchedulerStatus, (u16, u16)) {
    let radius = 2;
    let mut team = settled_line_of_six(radius);
    let (middle, side) = (5, 4);
    let before = statuses(&team).remove(side);
    let claim = claim_of(&before);
    let listening = listening_block(&team, middle, Vec::new());
    let t = team.t;
    team.send(t + 100, middle, &beacon(90, 1, &listening));
    team.run(
        10 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        forged_report_with(Forging { flags, ..FORGED }, middle, 90, move |_| claim),
    );
    assert!(two_hop_conflicts(&statuses(&team), radius).is_empty());
    (before, statuses(&team).remove(side), claim)
}

#[test]
fn a_peer_heard_holding_its_slot_for_longer_is_not_relayed() {
    // As in lost_neighbour_reported, but node 6 hears node 90 hold a free slot for half a
    // second (beyond its reservation timeout) before losing it: a robot that drove off. Its
    // claim, reported first hand afterwards in node 5's slot by its new neighbours, is not
    // node 6's to relay: node 5 keeps its slot.
    let (before, after) = held_then_lost(false);
    assert_eq!(after.slot, before.slot, "{after:?}");
    assert_eq!(after.slot_picks, before.slot_picks, "{after:?}");
}

#[test]
fn a_peer_back_from_a_lapse_counts_its_holding_afresh() {
    // The same, but node 90 is heard once more after a lapse of 0.6 s, then lost again: to
    // node 6 it was lost right after it was heard holding its slot again, so its claim is
    // relayed, and node 5 moves out of it.
    let (before, after) = held_then_lost(true);
    let moved = after.slot.expect("node 5 holds a slot");
    assert!(
        !overlap((moved, after.cycle_slots), claim_of(&before)),
        "{after:?}"
    );
    assert!(after.slot_picks > before.slot_picks, "{after:?}");
}

/// The settled line of six, radius 2: node 6 (index 5) hears node 90 hold a slot free in
/// its neighbourhood for half a second, then (if `back`) once more after a lapse of 0.6 s;
/// from 1.2 s on node 98 reports node 90 first hand in node 5's slot. Node 5's status before
/// and at 10 s.
fn held_then_lost(back: bool) -> (SchedulerStatus, SchedulerStatus) {
    let radius = 2;
    let mut team = settled_line_of_six(radius);
    let (middle, side) = (5, 4);
    let status = statuses(&team);
    let before = status[side].clone();
    let cycle = before.cycle_slots;
    let claim = claim_of(&before);
    let heard: Vec<(u16, u16)> = status[3..].iter().map(claim_of).collect();
    let free = (0..cycle)
        .find(|&s| heard.iter().all(|&c| !overlap((s, cycle), c)))
        .expect("a number node 6's neighbourhood leaves free");
    let start = team.t;
    let mut counter = 0;
    let mut report = forged_report(middle, 90, move |_| claim);
    team.run(
        10 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        move |team: &mut Team| {
            let t = team.t;
            let holding = t < start + 500_000 && t.is_multiple_of(20_000);
            if holding || (back && t == start + 1_100_000) {
                let mut block = listening_block(team, middle, Vec::new());
                (block.slot, block.cycle_in_use, block.cycle_slots) = (free, cycle, cycle);
                counter += 1;
                team.send(t + 100, middle, &beacon(90, counter, &block));
            } else if t >= start + 1_200_000 {
                report(team);
            }
        },
    );
    (before, statuses(&team).remove(side))
}

#[test]
fn a_relayed_claim_never_overrides_a_first_hand_one_that_holds() {
    // Node 98 reports node 97 first hand at a slot clear of node 0's; node 99 reports it
    // RELAYED in node 0's own slot, 10 ms after each of node 98's. Node 0 keeps the
    // first-hand claim, takes no conflict from the relayed one, and keeps its slot.
    let radius = 1;
    let mut team = settled_line_of_six(radius);
    let before = statuses(&team).remove(0);
    let mine = claim_of(&before);
    let clear = ((mine.0 + mine.1 / 2) % mine.1, mine.1);
    assert!(!overlap(mine, clear));
    let mut first_hand = forged_report(0, 97, move |_| clear);
    let relayed = Forging {
        reporter: 99,
        phase_us: 10_000,
        flags: REPORT_FLAG_RELAYED | REPORT_FLAG_CONFLICT,
        ..FORGED
    };
    let mut relayed = forged_report_with(relayed, 0, 97, move |_| mine);
    team.run(
        9 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        move |team: &mut Team| {
            first_hand(team);
            relayed(team);
        },
    );
    let after = statuses(&team).remove(0);
    assert_eq!(after.slot, before.slot, "{after:?}");
    assert_eq!(after.slot_picks, before.slot_picks, "{after:?}");
    assert_eq!(after.conflicts, before.conflicts, "{after:?}");
}

#[test]
fn made_up_lost_peers_never_fill_a_middle_nodes_reports() {
    // A key holder shows node 6 twelve made-up ids (100-111) once each, listening, and then
    // reports them all in one slot from twelve more (200-211), as peers that hear them
    // would: to node 6 they are peers lost at their picks, in conflict with each other.
    // Node 6 reports at most four of them a block (with RELAYED), each in turn, and keeps
    // naming its real peers, nodes 4 and 5, in the rest of its blocks.
    let radius = 2;
    let mut team = settled_line_of_six(radius);
    let middle = 5;
    let claim = (1, 8);
    let t = team.t;
    for (k, id) in (100..112).enumerate() {
        let listening = listening_block(&team, middle, Vec::new());
        team.send(
            t + 100 + 1000 * k as u64,
            middle,
            &beacon(id, 1, &listening),
        );
    }
    let mut reporters: Vec<_> = (0..12)
        .map(|k| {
            let how = Forging {
                reporter: 200 + k as u32,
                phase_us: 1000 * k,
                ..FORGED
            };
            forged_report_with(how, middle, 100 + k as u32, move |_| claim)
        })
        .collect();
    team.tap = Some(middle);
    team.run(
        t + 3 * S,
        |_, _| true,
        |_, i, j| i.abs_diff(j) <= radius,
        |team: &mut Team| reporters.iter_mut().for_each(|r| r(team)),
    );
    let (mut relayed_most, mut blocks, mut named) = (0, 0, [false; 2]);
    let mut relayed_ids = std::collections::BTreeSet::new();
    for (_, d) in team.tapped.iter().filter(|(at, _)| *at > t + S) {
        let (header, body) = opened(d, TEAM_KEY);
        if !header.has_schedule {
            continue;
        }
        let mut block = ScheduleBlock::default();
        ScheduleBlock::parse_into(&body, &mut block).expect("its block");
        blocks += 1;
        let relayed: Vec<u32> = block
            .reports
            .iter()
            .filter(|r| r.flags & REPORT_FLAG_RELAYED != 0)
            .map(|r| r.node_id)
            .collect();
        relayed_most = relayed_most.max(relayed.len());
        relayed_ids.extend(relayed);
        for r in &block.reports {
            if let Some(seen) = named.get_mut((r.node_id as usize).wrapping_sub(4)) {
                *seen = true;
            }
        }
    }
    assert!(blocks >= 10, "{blocks} blocks in 2 s");
    assert_eq!(relayed_most, 4, "the most lost peers one block relayed");
    // In turn: the lowest ids do not hide the others.
    assert_eq!(relayed_ids.len(), 12, "{relayed_ids:?}");
    assert_eq!(named, [true; 2], "nodes 4 and 5 named in node 6's reports");
}
