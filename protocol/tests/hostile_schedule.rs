//! A key holder announcing hostile schedule fields (issue 11): extreme network times, time
//! pushes, stretched cycles, node ids that never hold a slot, and a mixed `radio_link`
//! setting. Each test reproduces the attack on a team of TDMA endpoints in virtual time
//! and asserts that the team keeps sending, its time moves at most at the slew limit, and
//! its cycle stays as long as the slot holders justify.

mod common;

use core::time::Duration;
use std::collections::BTreeSet;

use common::team::{beacon, tdma, Team};
use covis_protocol::wire::{ReceptionReport, ScheduleBlock, NO_SLOT};
use covis_protocol::{DropReason, EndpointConfig, SchedulerState, TdmaConfig};

/// The attacker's node id; it announces a slot beyond every cycle (it holds one, so its
/// fields are taken in, and it collides with no one).
const ATTACKER: u32 = 99;
const ATTACKER_SLOT: u16 = 1000;

/// One second of true time.
const S: u64 = 1_000_000;

/// Every 50 ms from `from`, the attacker broadcasts a beacon with the block `block(team)`.
fn attack(team: &mut Team, from: u64, counter: &mut u64, block: impl Fn(&Team) -> ScheduleBlock) {
    if team.t >= from && team.t.is_multiple_of(50_000) {
        *counter += 1;
        let d = beacon(ATTACKER, *counter, &block(team));
        team.broadcast(team.t + 100, &d);
    }
}

fn block(network_time_us: u64, slot: u16, cycle_slots: u16) -> ScheduleBlock {
    ScheduleBlock {
        network_time_us,
        slot,
        cycle_in_use: cycle_slots,
        cycle_slots,
        rate_centihertz: 1500,
        flags: 0,
        reports: Vec::new(),
    }
}

/// Network time minus local time of node `i` at the team's current time.
fn offset(team: &Team, i: usize) -> i64 {
    let t = team.t;
    team.nodes[i].network_time(t) as i64 - team.nodes[i].local(t).as_micros() as i64
}

/// Embeddings each node has sent so far.
fn sent(team: &Team) -> Vec<u64> {
    team.nodes
        .iter()
        .map(|n| n.ep.stats().embeddings_sent)
        .collect()
}

fn all(_: u64, _: usize) -> bool {
    true
}

fn linked(_: u64, _: usize, _: usize) -> bool {
    true
}

/// Runs `team` to `until` under `attack_block` from 1 s on; returns each node's offset at
/// 1 s and the embeddings each sent in the last two seconds.
fn run_attacked(
    team: &mut Team,
    until: u64,
    attack_block: impl Fn(&Team) -> ScheduleBlock,
) -> (Vec<i64>, Vec<u64>) {
    let mut counter = 0;
    let mut offsets = Vec::new();
    let mut sent_before = Vec::new();
    team.run(until, all, linked, |team| {
        if team.t == S {
            offsets = (0..team.nodes.len()).map(|i| offset(team, i)).collect();
        }
        if team.t == until - 2 * S {
            sent_before = sent(team);
        }
        attack(team, S, &mut counter, &attack_block);
    });
    let recent = sent(team)
        .iter()
        .zip(&sent_before)
        .map(|(a, b)| a - b)
        .collect();
    (offsets, recent)
}

/// The most an honest node's offset may have moved after `secs` of an uncorroborated
/// push: the 1 ms/s slew, plus the honest clocks' own drift and sync noise.
fn slew_bound_us(secs: u64) -> i64 {
    secs as i64 * 1000 + 2000
}

#[test]
fn a_time_at_the_end_of_the_clock_stops_no_one() {
    // Before: a beacon near i64::MAX left every node's network time stuck there three
    // seconds later, and none sent again.
    for time in [u64::MAX, i64::MAX as u64, 1 << 62, (1 << 62) + 1] {
        let mut team = Team::new(4, 21, |_| tdma());
        let (offsets, recent) = run_attacked(&mut team, 5 * S, |_| block(time, ATTACKER_SLOT, 5));
        for (i, &before) in offsets.iter().enumerate() {
            let moved = offset(&team, i) - before;
            assert!(
                (0..=slew_bound_us(4)).contains(&moved),
                "time {time}: node {i} moved {moved} us"
            );
        }
        // 15 Hz: 30 embeddings in two seconds.
        assert!(recent.iter().all(|&n| n >= 28), "time {time}: {recent:?}");
    }
}

#[test]
fn a_lone_node_beside_one_peer_at_the_end_of_the_clock_keeps_sending() {
    // With one peer there is nothing to corroborate: a node follows it forward, but never
    // past 2^62 us, so network time never saturates.
    for (time, adopted) in [(u64::MAX, false), (i64::MAX as u64, false), (1 << 62, true)] {
        let mut team = Team::new(1, 22, |_| tdma());
        let (_, recent) = run_attacked(&mut team, 4 * S, |_| block(time, ATTACKER_SLOT, 5));
        let net = team.nodes[0].network_time(team.t);
        assert_eq!(net >= 1 << 62, adopted, "time {time}: network time {net}");
        assert!(net < 1 << 63, "{net}");
        assert!(recent[0] >= 28, "time {time}: {recent:?}");
    }
}

#[test]
fn a_one_hour_push_moves_the_team_at_most_the_slew_rate_and_is_reported() {
    // Before: a +1 h push was adopted by everyone at once (and time never goes back).
    let mut team = Team::new(4, 23, |_| tdma());
    let (offsets, recent) = run_attacked(&mut team, 13 * S, |team| {
        let ahead = team.nodes[0].network_time(team.t) + 3_600 * S;
        block(ahead, ATTACKER_SLOT, 5)
    });
    let t = team.t;
    let times: Vec<u64> = team.nodes.iter().map(|n| n.network_time(t)).collect();
    let spread = times.iter().max().unwrap() - times.iter().min().unwrap();
    assert!(spread < 300, "the team stays in sync: {spread} us");
    for (i, &before) in offsets.iter().enumerate() {
        let moved = offset(&team, i) - before;
        eprintln!("node {i}: pushed {moved} us in 12 s");
        assert!(
            (0..=slew_bound_us(12)).contains(&moved),
            "node {i} moved {moved} us"
        );
        let status = team.nodes[i].ep.scheduler_status(team.nodes[i].local(t));
        assert!(status.network_time_drifting, "node {i}: {status:?}");
    }
    assert!(recent.iter().all(|&n| n >= 28), "{recent:?}");
}

#[test]
fn a_joining_node_adopts_the_team_time_at_once() {
    // The joiner's clock is far ahead of the team's, or far behind: it must take the
    // team's time within its listening (the second most advanced estimate is the team's)
    // and the team's time must not move (it is the joiner's that is odd).
    for ahead in [true, false] {
        let mut team = Team::new(5, 24, |_| tdma());
        let joiner = 4;
        team.nodes[joiner].origin_us = if ahead { 2e9 } else { 0.0 };
        let joined = |t: u64, i: usize| i != joiner || t >= 2 * S;
        let mut team_offset_at_join = 0;
        let mut adopted_at = None;
        team.run(4 * S, joined, linked, |team| {
            let t = team.t;
            if t == 2 * S {
                team_offset_at_join = offset(team, 0);
            }
            let apart = team.nodes[joiner]
                .network_time(t)
                .abs_diff(team.nodes[0].network_time(t));
            if t >= 2 * S && apart < 300 {
                adopted_at.get_or_insert(t - 2 * S);
            } else if apart >= 300 {
                adopted_at = None;
            }
        });
        let adopted_at = adopted_at.expect("the joiner adopts the team's time");
        eprintln!("joiner ahead: {ahead}: adopted the team's time {adopted_at} us after starting");
        assert!(adopted_at < 400_000, "{adopted_at} us");
        let moved = offset(&team, 0) - team_offset_at_join;
        assert!(moved.abs() < 2_000, "the team's time moved {moved} us");
    }
}

#[test]
fn a_stretched_cycle_is_capped_by_the_slot_holders_heard() {
    // Before: a beacon announcing 1024 slots stretched everyone's cycle to 12 s (0.08 Hz)
    // and peers were reported lost.
    let mut clean = Team::new(4, 25, |_| tdma());
    let (_, clean_sent) = run_attacked(&mut clean, 4 * S, |team| {
        block(team.nodes[0].network_time(team.t), NO_SLOT, 0)
    });
    let clean_cycle = clean.nodes[0]
        .ep
        .scheduler_status(clean.nodes[0].local(clean.t));
    for slot in [ATTACKER_SLOT, NO_SLOT] {
        let mut team = Team::new(4, 25, |_| tdma());
        let (_, recent) = run_attacked(&mut team, 4 * S, |team| {
            block(team.nodes[0].network_time(team.t), slot, 1024)
        });
        let t = team.t;
        for (i, n) in team.nodes.iter().enumerate() {
            let status = n.ep.scheduler_status(n.local(t));
            // Four honest holders need fewer slots than S (5): a count announced without a
            // slot changes nothing, and a slot holder's count alone is not corroborated (it
            // adds itself, which the fifth slot holds).
            let most = clean_cycle.cycle_slots;
            assert!(status.cycle_slots <= most, "node {i}: {status:?}");
            assert_eq!(n.peers_lost, 0, "node {i}");
            // At least S / most of the clean rate.
            let share = recent[i] as f64 / clean_sent[i] as f64;
            let least = f64::from(clean_cycle.cycle_slots) / f64::from(most) - 0.05;
            assert!(
                share >= least,
                "node {i}: {share}, {recent:?} {clean_sent:?}"
            );
        }
    }
}

#[test]
fn a_count_is_taken_when_two_slot_holders_announce_it() {
    // Two key holders holding slots beyond the cycle announce 1024 slots from 1 s on, or
    // one of them does. The team (4 honest nodes, S = 5) needs 6 slots with both of them:
    // one holder's count alone changes nothing, two corroborate each other, and then the
    // count is taken up to the margin, one slot beyond the six.
    for announcers in [1u32, 2] {
        let mut team = Team::new(4, 27, |_| tdma());
        let mut counter = 0;
        team.run(4 * S, all, linked, |team| {
            if team.t >= S && team.t.is_multiple_of(50_000) {
                counter += 1;
                let now = team.nodes[0].network_time(team.t);
                for a in 0..2u32 {
                    let cycle = if a < announcers { 1024 } else { 0 };
                    let slot = ATTACKER_SLOT + a as u16;
                    let d = beacon(ATTACKER + a, counter, &block(now, slot, cycle));
                    team.broadcast(team.t + 100, &d);
                }
            }
        });
        let t = team.t;
        for (i, n) in team.nodes.iter().enumerate() {
            let cycle = n.ep.scheduler_status(n.local(t)).cycle_slots;
            let expected = if announcers == 1 { 6 } else { 7 };
            assert_eq!(cycle, expected, "node {i}, {announcers} announcing");
        }
    }
}

/// Runs an `n`-node team for 9 s; from 2 s to 6 s, if `sybil`, 300 node ids announce presence
/// (no slot) every 100 ms. Returns the longest cycle node 0 used, each node's embeddings sent
/// from 2.5 s to 6 s (after the admission burst), and the team.
fn sybil_run(n: usize, sybil: bool) -> (u16, Vec<u64>, Team) {
    let mut team = Team::new(n, 26, |_| tdma());
    let mut counters = 0;
    let mut longest = 0;
    let mut sent_at = Vec::new();
    team.run(9 * S, all, linked, |team| {
        let t = team.t;
        if sybil && (2 * S..6 * S).contains(&t) && t.is_multiple_of(100_000) {
            counters += 1;
            let now = team.nodes[0].network_time(t);
            for id in 1000..1300 {
                team.broadcast(t + 100, &beacon(id, counters, &block(now, NO_SLOT, 5)));
            }
        }
        if t == 5 * S / 2 {
            sent_at = sent(team);
        }
        if t == 6 * S {
            sent_at = sent(team)
                .iter()
                .zip(&sent_at)
                .map(|(a, b)| a - b)
                .collect();
        }
        let n = &team.nodes[0];
        longest = longest.max(n.ep.scheduler_status(n.local(t)).cycle_slots);
    });
    (longest, sent_at, team)
}

#[test]
fn node_ids_that_never_hold_a_slot_do_not_stretch_the_cycle() {
    // 300 node ids announcing presence (no slot) every 100 ms from 2 s to 6 s, when the
    // team has held its slots for over a second. Admission (docs/protocol.md, "Admission")
    // lets them fill the peer table (256) and refuses the rest; newcomers to a running team
    // are not counted in the cycle until they hold a slot, which these never do. So the
    // cycle stays the team's and the ids cost under 10 % of the clean rate.
    // Four nodes leave a free slot in the camera period (S = 5); eight stretch the cycle
    // past it, where any slot of room would cost every robot an eighth of its rate.
    for (n, cycle) in [(4, 5), (8, 8)] {
        let (longest, during, team) = sybil_run(n, true);
        let (_, clean, _) = sybil_run(n, false);
        let node = &team.nodes[0];
        assert_eq!(longest, cycle, "{n} nodes: newcomers add no room");
        let drops = &node.ep.stats().drops;
        assert!(
            drops.get(DropReason::PeerTableFull) + drops.get(DropReason::AdmissionLimited) > 0,
            "the burst was limited"
        );
        for (i, (d, c)) in during.iter().zip(&clean).enumerate() {
            let share = *d as f64 / *c as f64;
            assert!(
                share >= 0.9,
                "{n} nodes, node {i}: {during:?} against {clean:?}"
            );
        }
        assert!(team.nodes.iter().all(|n| n.peers_lost == 0));
    }
}

#[test]
fn a_long_cycle_loses_no_live_peer() {
    // Eight robots share a cycle of nine minimal slots (about 100 ms), longer than this
    // team's 80 ms peer timeout: a peer is lost only after four of its cycles of silence.
    let config = EndpointConfig {
        peer_timeout: Duration::from_millis(80),
        ..tdma()
    };
    let mut team = Team::new(8, 27, |_| config.clone());
    team.run(3 * S, all, linked, |_| {});
    let t = team.t;
    let status = team.nodes[0].ep.scheduler_status(team.nodes[0].local(t));
    let cycle_ms = status.slot_us * u64::from(status.cycle_slots) / 1000;
    assert!(cycle_ms > 80, "{status:?}");
    for (i, n) in team.nodes.iter().enumerate() {
        assert_eq!(n.peers_lost, 0, "node {i}");
    }
}

/// A wired team (no airtime between stamping and reception) with `radio_link` set on the
/// nodes `radio(i)` says; returns how far node 0's offset moved from 2 s to 12 s and
/// whether every node reports drifting.
fn wired_team(seed: u64, radio: impl Fn(usize) -> bool) -> (i64, bool) {
    let mut team = Team::new(4, seed, |i| EndpointConfig {
        tdma: TdmaConfig {
            radio_link: radio(i),
            ..TdmaConfig::default()
        },
        ..tdma()
    });
    team.wired = true;
    let mut at_2s = 0;
    team.run(12 * S, all, linked, |team| {
        if team.t == 2 * S {
            at_2s = offset(team, 0);
        }
    });
    let t = team.t;
    let drifting = team
        .nodes
        .iter()
        .all(|n| n.ep.scheduler_status(n.local(t)).network_time_drifting);
    (offset(&team, 0) - at_2s, drifting)
}

#[test]
fn a_mixed_radio_link_setting_is_reported_and_bounded() {
    // Before: one node at radio_link = true among false ones pushed the team clock 257 ms
    // ahead in 10 s, with no warning.
    let (moved, drifting) = wired_team(28, |i| i == 3);
    eprintln!("mixed radio_link: the team's time ran {moved} us ahead in 10 s");
    assert!(drifting, "every node reports the drift");
    assert!(moved <= slew_bound_us(10), "{moved} us");
    let (moved, drifting) = wired_team(28, |_| false);
    assert!(!drifting, "a clean team reports no drift");
    assert!(moved.abs() < 1_000, "{moved} us");
}

#[test]
fn reports_on_slot_numbers_past_the_largest_cycle_are_not_taken_in() {
    // A key holder's report on a made-up node two hops away: a slot number below the
    // largest cycle (1024) is a claim like any other (the control), one past it a faulty
    // peer's value, ignored as a directly announced one is.
    for (slot, two_hop) in [(500u16, 1u16), (5000, 0)] {
        let mut team = Team::new(4, 26, |_| tdma());
        let (_, recent) = run_attacked(&mut team, 4 * S, |team| {
            let mut b = block(team.nodes[0].network_time(team.t), ATTACKER_SLOT, 8);
            b.reports.push(ReceptionReport {
                node_id: 77,
                heard: 255,
                flags: 0,
                slot,
                cycle_slots: 8,
            });
            b
        });
        let t = team.t;
        for (i, n) in team.nodes.iter().enumerate() {
            let status = n.ep.scheduler_status(n.local(t));
            assert_eq!(
                status.two_hop_nodes, two_hop,
                "slot {slot}, node {i}: {status:?}"
            );
            assert!(recent[i] > 0, "slot {slot}, node {i} stopped: {recent:?}");
        }
    }
}

/// Made-up listening ids a key holder announces: `FAKE_LISTENERS` of them, a presence beacon
/// (no slot) from each every 100 ms.
const FAKE_LISTENERS: u32 = 100;

/// Broadcasts the made-up listeners' presence beacons when it is their time.
fn fake_presence(team: &mut Team, counter: &mut u64) {
    if team.t.is_multiple_of(100_000) {
        *counter += 1;
        let now = team.nodes[0].network_time(team.t);
        for id in 1000..1000 + FAKE_LISTENERS {
            team.broadcast(team.t + 100, &beacon(id, *counter, &block(now, NO_SLOT, 5)));
        }
    }
}

/// What a team of `n` did under made-up listeners: each node's cycle once a millisecond
/// (true time in us, cycle slots), and when it first held a slot.
struct ListenerTrace {
    cycles: Vec<Vec<(u64, u16)>>,
    first_pick: Vec<Option<u64>>,
    /// The minimal slot, microseconds (the slot length of a cycle longer than S).
    min_slot_us: u64,
}

fn trace_listeners(team: &mut Team, until: u64, each_ms: impl Fn(&mut Team)) -> ListenerTrace {
    let n = team.nodes.len();
    let mut trace = ListenerTrace {
        cycles: vec![Vec::new(); n],
        first_pick: vec![None; n],
        min_slot_us: 0,
    };
    let mut counter = 0;
    team.run(until, all, linked, |team| {
        fake_presence(team, &mut counter);
        each_ms(team);
        for (i, node) in team.nodes.iter().enumerate() {
            let st = node.ep.scheduler_status(node.local(team.t));
            if st.state == SchedulerState::Active {
                trace.first_pick[i].get_or_insert(team.t);
                trace.cycles[i].push((team.t, st.cycle_slots));
                if st.cycle_slots > 5 {
                    trace.min_slot_us = st.slot_us;
                }
            }
        }
    });
    trace
}

/// Asserts that every member of `team` holds a slot of its own.
fn assert_own_slots(team: &Team) {
    let t = team.t;
    let slots: BTreeSet<_> = team
        .nodes
        .iter()
        .map(|node| node.ep.scheduler_status(node.local(t)).slot)
        .collect();
    assert_eq!(slots.len(), team.nodes.len(), "{slots:?}");
}

impl ListenerTrace {
    /// The longest cycle node `i` used at or after `from`.
    fn longest_from(&self, i: usize, from: u64) -> u16 {
        let cycles = self.cycles[i].iter().filter(|&&(t, _)| t >= from);
        cycles.map(|&(_, c)| c).max().unwrap_or(0)
    }

    /// The shortest cycle node `i` used at or after `from`.
    fn shortest_from(&self, i: usize, from: u64) -> u16 {
        let cycles = self.cycles[i].iter().filter(|&&(t, _)| t >= from);
        cycles.map(|&(_, c)| c).min().unwrap_or(u16::MAX)
    }
}

#[test]
fn made_up_listeners_at_a_cold_start_stretch_it_for_a_bounded_time() {
    // Eight robots start together beside 100 made-up listening ids (presence beacons, never
    // a slot) from a key holder. A cold start counts the listeners that started with it, so
    // the fakes lengthen the robots' cycles and first picks, but only within the bounds of
    // docs/scheduling.md: a first pick within the least listening time, a cycle of the
    // holders and a stagger over one minimal slot per peer heard (108 slots in all); a cycle
    // of at most the holders plus the fakes; and listeners that never pick stop counting
    // once LISTENING_COUNTS_FOR and two such spreads are over, however long they beacon on.
    let n = 8;
    let mut team = Team::new(n, 31, |_| tdma());
    team.boot_together(|_| tdma());
    let trace = trace_listeners(&mut team, 8 * S, |_| {});
    let peers = u64::from(FAKE_LISTENERS) + n as u64;
    let spread = peers * trace.min_slot_us;
    eprintln!(
        "cold start beside {FAKE_LISTENERS} made-up listeners: first picks {:?} us, spread {spread} us",
        trace.first_pick
    );
    for i in 0..n {
        let first = trace.first_pick[i].expect("every robot picks");
        assert!(
            first <= 100_000 + 2 * spread + 100_000,
            "node {i}: {first} us"
        );
        let longest = trace.longest_from(i, 0);
        assert!(u64::from(longest) <= peers + 2, "node {i}: cycle {longest}");
        // The fakes were first heard within 0.1 s; they beacon on to the end.
        let settled = S + 2 * spread + 300_000;
        assert_eq!(
            trace.longest_from(i, settled),
            n as u16,
            "node {i} from {settled} us"
        );
        assert_eq!(
            trace.shortest_from(i, settled),
            n as u16,
            "node {i} from {settled} us"
        );
    }
    assert_own_slots(&team);
}

#[test]
fn made_up_listeners_stretch_a_restarting_robots_cycle_by_its_room_at_most() {
    // A team of eight has held its slots for seconds when 100 made-up listening ids start
    // beaconing (at 2 s: newcomers, which the team does not count) and one robot restarts (at
    // 3 s). The restarting robot hears slot holders at once: it joined a running team, so it
    // counts at most listening_room (8) listeners, for a second and two camera periods, not
    // every made-up id that it heard before its first pick (which stretched its cycle to
    // 248 slots for about 7 s beside the team's 8 in a review's probe of a change, since
    // reverted, that counted them all).
    let n = 8;
    let mut team = Team::new(n, 32, |_| tdma());
    team.run(2 * S, all, linked, |_| {});
    let trace = trace_listeners(&mut team, 7 * S, |team| {
        if team.t == 3 * S {
            team.restart(n - 1, tdma());
        }
    });
    for i in 0..n - 1 {
        assert_eq!(
            trace.longest_from(i, 0),
            n as u16,
            "node {i}: newcomers add no room"
        );
    }
    let restarted = n - 1;
    let longest = trace.longest_from(restarted, 3 * S);
    eprintln!("restarting beside {FAKE_LISTENERS} made-up listeners: cycle up to {longest}");
    assert!(longest <= 2 * n as u16 + 1, "cycle {longest}");
    let settled = 3 * S + S + 2 * 66_667 + 500_000;
    assert_eq!(trace.longest_from(restarted, settled), n as u16);
    assert_own_slots(&team);
}
