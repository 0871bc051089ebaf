//! Adaptive parity over the ideal broadcast channel of `common::team`: none on a loss-free
//! link, more when a receiver loses datagrams, back to none after the quiet intervals, never
//! above the configured maximum whatever an insider reports, its lone wait swayed by none of
//! an insider's listeners, held by an insider's forged conflicts only while they come every
//! five cycles, and the TDMA slot sized for the largest
//! parity in use, the same at every node.

mod common;

use std::cell::Cell;

use common::team::{beacon, tdma, Team};
use covis_protocol::wire::{ReceptionReport, ScheduleBlock, NO_SLOT, REPORT_FLAG_MISSED};
use covis_protocol::{EndpointConfig, ParitySetting, SchedulerStatus};

/// Eight nodes: more than fit one camera period at 6 Mbit/s, so every slot is minimal and
/// its length follows the parity.
const N: usize = 8;

fn adaptive(max: u8) -> EndpointConfig {
    let mut c = tdma();
    ParitySetting::Adaptive.apply(&mut c, max);
    c
}

fn statuses(team: &Team, members: impl Iterator<Item = usize>) -> Vec<SchedulerStatus> {
    members
        .map(|i| {
            let n = &team.nodes[i];
            n.ep.scheduler_status(n.local(team.t))
        })
        .collect()
}

/// Whether a lossy link loses what is sent at `t`: one tick in three, whole messages (a
/// burst), in a fixed pseudo-random pattern.
fn lost_tick(t: u64) -> bool {
    (t / 100).wrapping_mul(2_654_435_761).is_multiple_of(3)
}

/// Node 0's datagrams to node 1 are lost ([`lost_tick`]) while `lossy(t)`.
fn lossy_link(lossy: impl Fn(u64) -> bool) -> impl Fn(u64, usize, usize) -> bool {
    move |t, i, j| !(i == 0 && j == 1 && lossy(t) && lost_tick(t))
}

#[test]
fn parity_is_none_on_a_clean_link_rises_with_loss_and_falls_after_the_quiet_intervals() {
    let mut team = Team::new(N, 5, |_| adaptive(2));
    // Long enough for a lone rise: node 0 hears its own peers perfectly, so it waits four
    // raise intervals (4.8 s here).
    let window = 6_000_000..13_000_000;
    let linked = lossy_link(|t| window.contains(&t));
    let mut slot_us = Vec::new();
    let mut check = |team: &mut Team| {
        let s = statuses(team, 0..N);
        // Every node sizes the same slot from the same fragments, but for the moment a change
        // reaches them: within one message's airtime on a clean link; on the lossy one node 1
        // learns node 0's new parity only from the next message of node 0 it receives.
        if team.t.is_multiple_of(100_000) && team.t > 2_000_000 {
            let lens: Vec<u64> = s.iter().map(|s| s.slot_us).collect();
            let learning = (10_500_000..13_500_000).contains(&team.t);
            assert!(
                learning || lens.iter().all(|&l| l == lens[0]),
                "t {}: {lens:?}",
                team.t
            );
            slot_us.push((team.t, lens[0], s[0].parity, s[0].slot_parity));
        }
    };
    // It starts at none, and stays at most one (after the odd datagram the cold start lost).
    team.run(6_000_000, |_, _| true, &linked, &mut check);
    let clean = statuses(&team, 0..N);
    assert!(clean.iter().map(|s| s.parity).sum::<u8>() <= 1, "{clean:?}");
    assert!(clean.iter().all(|s| s.slot_parity == clean[0].slot_parity));
    // Node 1 loses a third of node 0's messages: node 0 raises its parity once the schedule
    // has been quiet and the reports show it, and every node's slot grows with it.
    team.run(12_900_000, |_, _| true, &linked, &mut check);
    let raised = statuses(&team, 0..N);
    assert_eq!(raised[0].parity, 2, "{:?}", raised[0]);
    assert!(raised[1..].iter().all(|s| s.parity == 0), "{raised:?}");
    assert!(raised.iter().all(|s| s.slot_parity == 2), "{raised:?}");
    assert!(raised[0].slot_us > clean[0].slot_us);
    // The loss ends at 13 s; the parity stays up for a quiet interval and then falls one
    // step per interval.
    team.run(14_000_000, |_, _| true, &linked, &mut check);
    assert_eq!(statuses(&team, 0..1)[0].parity, 2);
    team.run(21_000_000, |_, _| true, &linked, &mut check);
    let after = statuses(&team, 0..N);
    assert_eq!(after[0].parity, 0, "{after:?}");
    assert!(after[0].slot_us < raised[0].slot_us);
    let seen: Vec<u8> = slot_us.iter().map(|&(_, _, m, _)| m).collect();
    assert!(seen.windows(2).any(|w| w == [2, 1]) && seen.windows(2).any(|w| w == [1, 0]));
    // The slot is longer for every parity datagram more.
    let by_parity = |m: u8| slot_us.iter().find(|s| s.3 == m).map(|s| s.1);
    let (l0, l1, l2) = (by_parity(0), by_parity(1), by_parity(2));
    assert!(l0 < l1 && l1 < l2, "{l0:?} {l1:?} {l2:?}");
}

#[test]
fn losses_that_end_at_once_change_neither_the_parity_nor_the_slot() {
    // A collision while a schedule settles loses a message and is over: once the team has
    // settled, node 1 loses five datagrams of node 0 in a row (a message) at 6 s, and node 2
    // five more at 9 s. (Node 0 hears its peers perfectly, so a rise of its would be lone,
    // four raise intervals; the one interval of a node that hears loss itself is bounded
    // below by `a_lone_loss_raises_after_four_raise_intervals_one_heard_around_after_one`.)
    let mut team = Team::new(N, 11, |_| adaptive(2));
    let dropped = [Cell::new(0u32), Cell::new(0u32)];
    // From 14 s on, node 1 loses a third of node 0's datagrams: a loss that goes on.
    let lasting = lossy_link(|t| t >= 14_000_000);
    let linked = |t: u64, i: usize, j: usize| {
        let (k, from) = match j {
            1 => (0, 6_000_000),
            2 => (1, 9_000_000),
            _ => return true,
        };
        let drop = i == 0 && t >= from && dropped[k].get() < 5;
        dropped[k].set(dropped[k].get() + u32::from(drop));
        !drop && lasting(t, i, j)
    };
    team.run(6_000_000, |_, _| true, linked, |_| {});
    let settled = statuses(&team, 0..N);
    assert!(settled.iter().all(|s| s.parity == 0), "{settled:?}");
    let schedule = |s: &SchedulerStatus| (s.slot, s.slot_picks, s.conflicts, s.slot_us);
    let mut seen = Vec::new();
    team.run(
        14_000_000,
        |_, _| true,
        linked,
        |team: &mut Team| {
            let s = statuses(team, 0..1)[0].clone();
            seen.push((s.parity, s.slot_us));
        },
    );
    assert_eq!((dropped[0].get(), dropped[1].get()), (5, 5));
    // Node 0's schedule did not change (no pick, conflict or slot length), so it took the
    // reports throughout: a rise would have come from them alone.
    let after = statuses(&team, 0..1)[0].clone();
    assert_eq!(schedule(&after), schedule(&settled[0]), "{after:?}");
    // Each receiver's reports on node 0 said it missed datagrams for about a second, and then
    // no longer: the parity stayed at none, and so did every slot's length.
    assert!(
        seen.iter().all(|&(m, l)| m == 0 && l == settled[0].slot_us),
        "{seen:?}"
    );
    // The reports were taken all along: the loss that goes on raises the parity (a lone
    // rise: four raise intervals).
    team.run(22_000_000, |_, _| true, linked, |_| {});
    assert_eq!(statuses(&team, 0..1)[0].parity, 2);
}

/// What node 0 hears around it while node 1 loses a third of its messages.
#[derive(Clone, Copy, PartialEq)]
enum Around {
    /// Every peer's datagrams.
    Clean,
    /// From 6 s on it loses what every peer sends in one in sixteen of the 100 us ticks
    /// (whole messages): the channel around it is lossy.
    Lossy,
    /// Every peer's datagrams, but node 7 is heard by node 6 alone, and hears it alone: the
    /// team spans two hops, and every slot is sized for the maximum parity.
    TwoHops,
}

/// A key holder sending beacons with no slot every 20 ms from 6 s on (docs/security.md,
/// "Adaptive parity": it sways whether a rise is lone).
#[derive(Clone, Copy, PartialEq)]
enum Insider {
    /// None.
    Absent,
    /// As node 99, reporting that it hears nothing of node 0 (MISSED); its datagram counters
    /// step by `stride`, so node 0 hears it at about 1 / `stride`.
    Lying { stride: u64 },
    /// As 24 made-up node ids reporting nothing, heard cleanly by every node, or, with
    /// `at_receiver_only`, by node 1 alone (the lossy receiver).
    MadeUpIds { at_receiver_only: bool },
}

impl Insider {
    /// Sends what it sends at the team's time, once every 20 ms from 6 s on.
    fn act(self, team: &mut Team, sent: &mut u64) {
        if team.t < 6_000_000 || !team.t.is_multiple_of(20_000) {
            return;
        }
        *sent += 1;
        let (ids, report) = match self {
            Insider::Absent => return,
            Insider::Lying { .. } => (99..100, Some(0)),
            Insider::MadeUpIds { .. } => (100..124, None),
        };
        let counter = match self {
            Insider::Lying { stride } => *sent * stride,
            _ => *sent,
        };
        let block = ScheduleBlock {
            slot: NO_SLOT,
            reports: report
                .map(|heard| ReceptionReport {
                    node_id: 1,
                    heard,
                    flags: REPORT_FLAG_MISSED,
                    slot: NO_SLOT,
                    cycle_slots: 0,
                })
                .into_iter()
                .collect(),
            ..ScheduleBlock::default()
        };
        let t = team.t;
        for id in ids {
            let datagram = beacon(id, counter, &block);
            match self {
                Insider::MadeUpIds {
                    at_receiver_only: true,
                } => team.send(t, 1, &datagram),
                _ => team.broadcast(t, &datagram),
            }
        }
    }
}

/// What [`first_rise`] saw of node 0.
struct FirstRise {
    /// When node 0 first sent parity, microseconds of true time after 6 s.
    after_us: Option<u64>,
    /// Its raise interval at 6 s: 13 cycles and two report rotations of its cycle then.
    interval_us: u64,
    /// Whether its cycle at the rise (or at the end) was its cycle at 6 s.
    same_cycle: bool,
}

/// When node 0 first sends parity once, from 6 s on, node 1 loses a third of its messages
/// ([`lossy_link`]) unless `lossy` is false, hearing `around` it, with `insider`
/// acting.
fn first_rise(around: Around, lossy: bool, insider: Insider) -> FirstRise {
    let mut team = Team::new(N, 19, |_| adaptive(2));
    let lasting = lossy_link(|t| lossy && t >= 6_000_000);
    let linked = |t: u64, i: usize, j: usize| {
        let lost = match around {
            Around::Clean => false,
            Around::Lossy => {
                j == 0 && t >= 6_000_000 && (t / 100).wrapping_mul(2_654_435_761) % 16 == 5
            }
            Around::TwoHops => (i == 7 && j < 6) || (j == 7 && i < 6),
        };
        !lost && lasting(t, i, j)
    };
    team.run(6_000_000, |_, _| true, linked, |_| {});
    let s = statuses(&team, 0..1).remove(0);
    assert_eq!(s.parity, 0);
    assert_eq!(s.multi_hop, around == Around::TwoHops, "{s:?}");
    let cycle = s.cycle_slots;
    let cycle_us = u64::from(cycle) * s.slot_us;
    let interval_us = (13 + 2 * u64::from(cycle).div_ceil(9)) * cycle_us;
    let (mut after_us, mut same_cycle, mut sent) = (None, true, 0);
    team.run(
        14_000_000,
        |_, _| true,
        linked,
        |team| {
            insider.act(team, &mut sent);
            let s = statuses(team, 0..1).remove(0);
            if after_us.is_none() {
                same_cycle = s.cycle_slots == cycle;
                if s.parity > 0 {
                    after_us = Some(team.t - 6_000_000);
                }
            }
        },
    );
    FirstRise {
        after_us,
        interval_us,
        same_cycle,
    }
}

#[test]
fn a_lone_loss_raises_after_four_raise_intervals_one_heard_around_after_one() {
    // The raise interval at N = 8, 6 Mbit/s: 13 cycles and two report rotations of one
    // cycle each, 15 cycles of 8 minimal slots (10.07 ms): 1.21 s. Node 0 hears its peers
    // perfectly: the loss is its datagrams' alone (in one collision domain every slot would
    // grow with its parity), and it waits four intervals. Hearing loss around it, one.
    let lone = first_rise(Around::Clean, true, Insider::Absent);
    let interval_us = lone.interval_us;
    assert_eq!(interval_us, 15 * 8 * 10_072);
    let lone = lone
        .after_us
        .expect("a lone loss that goes on raises the parity");
    let around = first_rise(Around::Lossy, true, Insider::Absent)
        .after_us
        .expect("a loss heard around raises it");
    assert!(
        around > interval_us && around < 2 * interval_us,
        "around: {around} us"
    );
    assert!(lone > 3 * interval_us, "lone: {lone} us");
    assert!(lone < 6 * interval_us, "lone: {lone} us");
    // Across hops every slot is already sized for the maximum: a rise costs no other node
    // anything, and waits one interval, however well node 0 hears its peers.
    let two_hops = first_rise(Around::TwoHops, true, Insider::Absent);
    let (interval_us, two_hops) = (two_hops.interval_us, two_hops.after_us);
    let two_hops = two_hops.expect("a loss across hops raises the parity");
    assert!(
        two_hops < 2 * interval_us,
        "two hops: {two_hops} us, interval {interval_us}"
    );
}

#[test]
fn an_insiders_listeners_sway_neither_the_lone_rise_nor_the_reports_freshness() {
    // docs/security.md, "Adaptive parity". A key holder's lying reports (node 0 heard at
    // nothing) on a clean channel raise node 0's parity, after four raise intervals (node 0
    // hears its peers perfectly: the rise is lone), whether the liar's counters run on or
    // skip every other datagram: heard at half, a peer without a slot does not count in the
    // judgement (counted, it pulled the mean of eight below the mark: one interval).
    let lying = |stride| first_rise(Around::Clean, false, Insider::Lying { stride });
    let (clean, uneven) = (lying(1), lying(2));
    let interval_us = clean.interval_us;
    for (rise, what) in [(clean, "heard cleanly"), (uneven, "heard at half")] {
        let after = rise.after_us.expect("lying reports raise the parity");
        assert!(
            after > 3 * interval_us && after < 6 * interval_us,
            "liar {what}: {after} us"
        );
    }
    // On a channel lossy around node 0, 24 made-up node ids heard cleanly do not make the
    // rise lone: it comes within three intervals, not four. Every reporter names them too,
    // so its rotation takes three or four cycles instead of one. Heard by node 0 too, they
    // lengthen its raise interval as much (13 cycles and two rotations through the 31 peers
    // it has heard: 21 cycles instead of 15), so the rise comes at least 6 cycles after the
    // one without them (counted from the cycle alone, 5 cycles after). Counted in the
    // judgement they made it wait four intervals; with a report's freshness counted from
    // the cycle alone node 1's report on node 0 lapsed between two of its own and broke the
    // raise interval every time: no rise at all, and the same from the peers node 0 hears
    // when only node 1 hears the ids (a report stands two of the rotations its gaps show).
    let cycle_us = interval_us / 15;
    let plain = first_rise(Around::Lossy, true, Insider::Absent).after_us;
    let plain = plain.expect("a loss heard around raises the parity");
    for at_receiver_only in [false, true] {
        let swayed = first_rise(Around::Lossy, true, Insider::MadeUpIds { at_receiver_only });
        assert!(swayed.same_cycle, "made-up listeners left the cycle alone");
        let after = swayed.after_us.expect("made-up ids do not hold the rise");
        let longer_interval = at_receiver_only || after >= plain + 6 * cycle_us;
        assert!(
            longer_interval && after > plain && after < 3 * interval_us,
            "made-up ids, at the receiver only: {at_receiver_only}: {after} us, {plain} without"
        );
    }
}

#[test]
fn an_insiders_reports_and_headers_cannot_push_parity_past_the_maximum() {
    // Node 8 is a key holder with a fixed parity of 8 (its fragment headers say n - k = 8);
    // node 99 sends beacons reporting that it hears nothing of node 1, MISSED.
    let mut team = Team::new(N, 9, |i| {
        if i == N - 1 {
            let mut c = tdma();
            ParitySetting::Fixed(8).apply(&mut c, 0);
            c
        } else {
            adaptive(2)
        }
    });
    let mut counter = 0;
    let mut lie = |team: &mut Team| {
        if team.t.is_multiple_of(20_000) {
            let block = ScheduleBlock {
                slot: NO_SLOT,
                reports: vec![ReceptionReport {
                    node_id: 1,
                    heard: 0,
                    flags: REPORT_FLAG_MISSED,
                    slot: NO_SLOT,
                    cycle_slots: 0,
                }],
                ..ScheduleBlock::default()
            };
            counter += 1;
            let t = team.t;
            team.broadcast(t, &beacon(99, counter, &block));
        }
    };
    team.run(6_000_000, |_, _| true, |_, _, _| true, &mut lie);
    let s = statuses(&team, 0..N - 1);
    assert_eq!(s[0].parity, 2, "node 1 protects itself, up to its maximum");
    assert!(s[1..].iter().all(|s| s.parity == 0), "{s:?}");
    assert!(s.iter().all(|s| s.slot_parity == 2), "{s:?}");
    assert_eq!(statuses(&team, N - 1..N)[0].parity, 8);
}

#[test]
fn a_rise_that_moves_every_slot_suspends_the_others_raise_interval() {
    // Node 0's datagrams to node 1 are lost from 6 s on, node 2's to node 3 from 6.1 s on:
    // both losses go on. The first of them to rise lengthens every node's slot; the other's
    // raise interval, nearly over, is suspended for the quiet window after it, not restarted.
    let mut team = Team::new(N, 13, |_| adaptive(2));
    let linked = |t: u64, i: usize, j: usize| match (i, j) {
        (0, 1) => !(t >= 6_000_000 && lost_tick(t)),
        (2, 3) => !(t >= 6_100_000 && lost_tick(t)),
        _ => true,
    };
    team.run(6_000_000, |_, _| true, linked, |_| {});
    let settled = statuses(&team, 0..N);
    assert!(settled.iter().all(|s| s.parity == 0), "{settled:?}");
    // When node 0 and node 2 first sent parity, and the cycle once the first of them did
    // (either may be first: the reports reach them a rotation apart).
    // Both hear their peers perfectly: each rise is lone, four raise intervals.
    let (mut rose, mut cycle_us) = ([None; 2], 0);
    team.run(
        14_000_000,
        |_, _| true,
        linked,
        |team| {
            let s = statuses(team, [0, 2].into_iter());
            for (k, s) in s.iter().enumerate() {
                if s.parity > 0 && rose[k].is_none() {
                    rose[k] = Some(team.t);
                    cycle_us = cycle_us.max(u64::from(s.cycle_slots) * s.slot_us);
                }
            }
        },
    );
    let (Some(a), Some(b)) = (rose[0], rose[1]) else {
        panic!("both lasting losses raise the parity: {rose:?}");
    };
    // Restarted, the second would rise at least 20 of the new cycles after the first.
    // Suspended, the five cycles of the window and what is left of its interval, in cycles:
    // about 6 here.
    assert!(
        a.abs_diff(b) < 10 * cycle_us,
        "{rose:?}, cycle {cycle_us} us"
    );
    let s = statuses(&team, 0..N);
    let parity: Vec<u8> = s.iter().map(|s| s.parity).collect();
    assert_eq!(
        parity,
        [2, 0, 2, 0, 0, 0, 0, 0],
        "only the lossy senders rise: {s:?}"
    );
}

/// Node 0's parity at the end of a lasting loss on its link to node 1 (from 6 s to 16 s),
/// while an insider (node 99) claims node 0's slot in a beacon every `every` of node 0's
/// cycles from 6 s on (never, for `None`), and the conflicts node 0 saw from 6 s on.
fn parity_under_forged_conflicts(every: Option<u64>) -> (u8, u64) {
    let mut team = Team::new(N, 17, |_| adaptive(2));
    let linked = lossy_link(|t| t >= 6_000_000);
    team.run(6_000_000, |_, _| true, |_, _, _| true, |_| {});
    let before = statuses(&team, 0..1)[0].conflicts;
    let (mut counter, mut next) = (0, 6_000_000);
    let mut forge = |team: &mut Team| {
        let Some(every) = every else { return };
        if team.t < next {
            return;
        }
        let s = statuses(team, 0..1).remove(0);
        let Some(slot) = s.slot else { return };
        next = team.t + every * u64::from(s.cycle_slots) * s.slot_us;
        let block = ScheduleBlock {
            network_time_us: team.nodes[0].network_time(team.t),
            slot,
            cycle_in_use: s.cycle_slots,
            cycle_slots: s.cycle_slots,
            rate_centihertz: 1500,
            flags: 0,
            reports: Vec::new(),
        };
        counter += 1;
        let t = team.t;
        team.broadcast(t + 100, &beacon(99, counter, &block));
    };
    team.run(16_000_000, |_, _| true, linked, &mut forge);
    let s = statuses(&team, 0..1).remove(0);
    (s.parity, s.conflicts - before)
}

#[test]
fn conflicts_forged_every_few_cycles_hold_parity_and_rarer_ones_only_delay_it() {
    // docs/security.md, "Adaptive parity": no report is taken for five cycles after a
    // conflict, so a key holder that forges one at least that often keeps a robot's parity
    // from rising; rarer ones suspend the raise interval, which then completes (with the
    // interval restarted instead, one every eight cycles would hold it too: the 3 quiet
    // cycles between are fewer than the interval's 15 or more).
    let (clean, conflicts) = parity_under_forged_conflicts(None);
    assert_eq!(
        (clean, conflicts),
        (2, 0),
        "the lasting loss alone raises the parity"
    );
    let (held, conflicts) = parity_under_forged_conflicts(Some(5));
    assert_eq!(
        held, 0,
        "a conflict every five cycles holds it ({conflicts} conflicts)"
    );
    assert!(conflicts >= 20, "{conflicts}");
    let (delayed, conflicts) = parity_under_forged_conflicts(Some(8));
    assert_eq!(
        delayed, 2,
        "one every eight cycles only delays the rise ({conflicts})"
    );
    assert!(conflicts >= 10, "{conflicts}");
}
