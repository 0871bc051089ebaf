//! The `--insider` injector: an attacker on the air that holds the swarm key.
//!
//! A key holder may be a compromised robot, a leaked key file or a plain bug. Everything it
//! sends is authentic (sealed under the team's key, well-formed, fresh counters), so the
//! defences that stop the keyless injector ([`crate::inject`]) do not apply: only bounds on
//! what an authenticated peer may announce do. [`Insider`] cycles through the
//! [`InsiderAttack`] kinds:
//!
//! | attack | what is sent | what it did before the bounds |
//! |---|---|---|
//! | `time_push_hour` | a beacon under the insider's own node id, network time one hour ahead of the team's | everyone adopted it (time never goes back) |
//! | `time_push_far` | the same, network time near `i64::MAX` and near `u64::MAX` in turn | network time stuck there, nobody sends |
//! | `cycle_stretch` | a beacon announcing `cycle_slots` 1024 (and holding slot 1023) | 15 Hz down to 0.08 Hz, peers lost |
//! | `counter_jump` | a parity fragment as another real node (its id, its current epoch, its latest sequence), counter 2^62 | that node's real traffic dropped as `replayed` |
//! | `sybil` | a burst of [`SYBIL_IDS`] beacons, one from each of as many fake node ids | the cycle stretched past the peer timeout, real peers evicted (`peer_table_full`) |
//!
//! The insider learns the team's network time the way a robot does: a covis-protocol
//! [`Endpoint`] with the key (its "ear", which never transmits) takes in every datagram
//! heard, and its network time is the team's. Its pushes are relative to that, so they
//! compound on a team that adopts them. What it learns of the real nodes (id, current
//! epoch, latest sequence) comes from the headers of datagrams the ear accepted.
//!
//! # Invariants
//! - Nothing here panics on any input; heard bytes are attacker-controlled too.
//! - Memory is bounded: the ear's own limits, [`MAX_TRACKED_NODES`](crate::inject::MAX_TRACKED_NODES) real nodes and
//!   [`SYBIL_IDS`] fake identities.
//! - Every datagram written is sealed under the key given, well-formed, and carries a
//!   counter its claimed sender has never used (so a receiver with the key accepts it up to
//!   the point where a bound on announced fields should act).
//! - The same seed, key and calls give the same datagrams.

use std::collections::BTreeMap;

use covis_protocol::airtime::MAX_MSDU_UDP_PAYLOAD;
use covis_protocol::auth::write_datagram;
use covis_protocol::fragment::layout;
use covis_protocol::wire::{Header, Kind, ScheduleBlock, HEADER_LEN, NO_SLOT, TAG_LEN};
use covis_protocol::{
    Auth, Endpoint, EndpointConfig, Identity, Instant, NodeId, SwarmKey, NOMINAL_MESSAGE_LEN,
};

use crate::inject::{make_room, HeardNode};

/// The node id the insider's own beacons (time pushes, cycle stretches) claim: no robot's.
pub const INSIDER_NODE_ID: u32 = 0x00c0_ffee;
/// The first of the Sybil burst's fake node ids; the rest follow it.
pub const SYBIL_FIRST_ID: u32 = 0x0100_0000;
/// Fake node ids in one Sybil burst (the same ids every burst).
pub const SYBIL_IDS: u32 = 300;
/// How far ahead of the team's network time `time_push_hour` stamps, microseconds.
pub const HOUR_PUSH_US: u64 = 3_600_000_000;
/// The network times `time_push_far` stamps, in turn: near the signed and the unsigned
/// maximum (the first is where the daemons' arithmetic overflowed).
pub const FAR_TIMES_US: [u64; 2] = [i64::MAX as u64 - 1_000_000, u64::MAX - 1_000_000];
/// The cycle length `cycle_stretch` announces, slots.
pub const STRETCHED_CYCLE_SLOTS: u16 = 1024;
/// The counter `counter_jump` starts at: far past anything a real node sends.
pub const JUMPED_COUNTER: u64 = 1 << 62;

/// One kind of authenticated attack.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum InsiderAttack {
    /// A beacon one hour ahead of the team's network time.
    TimePushHour,
    /// A beacon near the largest network time.
    TimePushFar,
    /// A beacon announcing a 1024-slot cycle.
    CycleStretch,
    /// A datagram as another real node with its counter jumped to 2^62.
    CounterJump,
    /// A burst of beacons from [`SYBIL_IDS`] fake node ids.
    Sybil,
}

impl InsiderAttack {
    /// Every attack, in the order [`Insider::next`] cycles through them.
    pub const ALL: [InsiderAttack; 5] = [
        InsiderAttack::TimePushHour,
        InsiderAttack::TimePushFar,
        InsiderAttack::CycleStretch,
        InsiderAttack::CounterJump,
        InsiderAttack::Sybil,
    ];

    /// The attack's name in reports (snake case, stable).
    pub fn name(self) -> &'static str {
        match self {
            InsiderAttack::TimePushHour => "time_push_hour",
            InsiderAttack::TimePushFar => "time_push_far",
            InsiderAttack::CycleStretch => "cycle_stretch",
            InsiderAttack::CounterJump => "counter_jump",
            InsiderAttack::Sybil => "sybil",
        }
    }

    /// The attack called `name`.
    pub fn from_name(name: &str) -> Option<InsiderAttack> {
        InsiderAttack::ALL.into_iter().find(|a| a.name() == name)
    }

    /// Parses a comma-separated list of attack names.
    pub fn parse_list(list: &str) -> Result<Vec<InsiderAttack>, String> {
        list.split(',')
            .map(|name| {
                InsiderAttack::from_name(name.trim()).ok_or_else(|| {
                    let names: Vec<&str> = InsiderAttack::ALL.map(InsiderAttack::name).to_vec();
                    format!(
                        "unknown insider attack {name:?}; expected some of {}",
                        names.join(", ")
                    )
                })
            })
            .collect()
    }
}

/// A real node as the accepted headers show it.
#[derive(Clone, Copy, Debug)]
struct RealNode {
    epoch: u64,
    sequence: u32,
    last_heard_us: u64,
}

impl HeardNode for RealNode {
    fn last_heard_us(&self) -> u64 {
        self.last_heard_us
    }
}

/// An identity the insider speaks as: its epoch and the next counter it uses.
#[derive(Clone, Copy, Debug)]
struct Speaker {
    node_id: u32,
    epoch: u64,
    counter: u64,
}

/// The key holder's state. Pure: no IO, time passed in as microseconds on the caller's
/// monotonic clock, randomness from the seed.
pub struct Insider {
    auth: Auth,
    ear: Endpoint,
    nodes: BTreeMap<u32, RealNode>,
    own: Speaker,
    sybils: Vec<Speaker>,
    /// Counters handed to `counter_jump` forgeries so far, per impersonated node and epoch.
    jumps: BTreeMap<(u32, u64), u64>,
    /// The node `counter_jump` impersonates next: the first known id at or after it.
    jump_cursor: u32,
    next_attack: usize,
    /// The attacks made, a subset of [`InsiderAttack::ALL`] (all unless [`Insider::only`]).
    enabled: Vec<InsiderAttack>,
    far_turn: usize,
    heard: u64,
}

impl Insider {
    /// An insider holding the team's `key`, every choice following from `seed`.
    pub fn new(key: SwarmKey, seed: u64) -> Insider {
        let auth = Auth::SwarmKey(key);
        let mut rng = covis_protocol::rng::Rng::new(seed);
        let mut speaker = |node_id| Speaker {
            node_id,
            epoch: rng.next_u64(),
            counter: 1,
        };
        let own = speaker(INSIDER_NODE_ID);
        let sybils = (0..SYBIL_IDS)
            .map(|i| speaker(SYBIL_FIRST_ID + i))
            .collect();
        let identity = Identity {
            node_id: NodeId(INSIDER_NODE_ID),
            boot_epoch: own.epoch,
            auth: auth.clone(),
        };
        // The daemon's defaults, so that the ear keeps time as a robot does, but taking any
        // datagram the air carries: it never sends, and a team with `--max-payload` above
        // the default would otherwise be `oversized` to it, all but its beacons.
        let config = EndpointConfig {
            max_datagram_payload: MAX_MSDU_UDP_PAYLOAD,
            ..EndpointConfig::default()
        };
        let ear = Endpoint::new(config, identity, seed, Instant::ZERO)
            .unwrap_or_else(|e| unreachable!("the default configuration is valid: {e}"));
        Insider {
            auth,
            ear,
            nodes: BTreeMap::new(),
            own,
            sybils,
            jumps: BTreeMap::new(),
            jump_cursor: 0,
            next_attack: 0,
            enabled: InsiderAttack::ALL.to_vec(),
            far_turn: 0,
            heard: 0,
        }
    }

    /// Takes in a datagram heard on the air at `now_us`: the ear receives it, and an
    /// accepted one teaches the sender's id, epoch and sequence.
    pub fn hear(&mut self, now_us: u64, datagram: &[u8]) {
        let now = Instant::from_micros(now_us);
        let accepted = self.ear.stats().datagrams_accepted;
        self.ear.handle_datagram(now, datagram);
        if self.ear.poll_timeout().is_some_and(|t| t <= now) {
            self.ear.handle_timeout(now);
        }
        while self.ear.poll_event().is_some() {}
        if self.ear.stats().datagrams_accepted == accepted {
            return;
        }
        let Ok(header) = Header::parse(datagram) else {
            return;
        };
        self.heard = self.heard.saturating_add(1);
        self.learn(now_us, &header);
    }

    fn learn(&mut self, now_us: u64, header: &Header) {
        make_room(&mut self.nodes, header.node_id);
        let node = self.nodes.entry(header.node_id).or_insert(RealNode {
            epoch: header.boot_epoch,
            sequence: header.sequence,
            last_heard_us: now_us,
        });
        if node.epoch != header.boot_epoch {
            node.epoch = header.boot_epoch;
            node.sequence = header.sequence;
        }
        node.sequence = node.sequence.max(header.sequence);
        node.last_heard_us = now_us;
    }

    /// The team's network time at `now_us` as the ear keeps it.
    pub fn network_time_us(&self, now_us: u64) -> u64 {
        self.ear.network_time(Instant::from_micros(now_us))
    }

    /// Makes only `attacks` (in [`InsiderAttack::ALL`]'s order); all of them if empty.
    pub fn only(mut self, attacks: &[InsiderAttack]) -> Insider {
        if !attacks.is_empty() {
            self.enabled = InsiderAttack::ALL
                .into_iter()
                .filter(|a| attacks.contains(a))
                .collect();
        }
        self
    }

    /// Datagrams heard that the ear accepted (the team's authentic traffic).
    pub fn heard(&self) -> u64 {
        self.heard
    }

    /// Real nodes known (at most [`MAX_TRACKED_NODES`](crate::inject::MAX_TRACKED_NODES)).
    pub fn tracked_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// The next attack at `now_us` and its datagrams (one, or the whole Sybil burst).
    /// Nothing comes out until the ear has accepted a real datagram: before that the
    /// insider does not know the team's time, and `counter_jump` waits for a node to
    /// impersonate (the other kinds go on meanwhile).
    pub fn next(&mut self, now_us: u64) -> Option<(InsiderAttack, Vec<Vec<u8>>)> {
        if self.heard == 0 {
            return None;
        }
        let kinds = self.enabled.len();
        for offset in 0..kinds {
            let i = (self.next_attack + offset) % kinds;
            let attack = self.enabled[i];
            if let Some(datagrams) = self.make(attack, now_us) {
                self.next_attack = (i + 1) % kinds;
                return Some((attack, datagrams));
            }
        }
        None
    }

    fn make(&mut self, attack: InsiderAttack, now_us: u64) -> Option<Vec<Vec<u8>>> {
        let net = self.network_time_us(now_us);
        let block = |network_time_us, slot, cycle_slots| ScheduleBlock {
            network_time_us,
            slot,
            cycle_in_use: cycle_slots,
            cycle_slots,
            rate_centihertz: 0,
            flags: 0,
            reports: Vec::new(),
        };
        match attack {
            InsiderAttack::TimePushHour => {
                let b = block(net.saturating_add(HOUR_PUSH_US), NO_SLOT, 0);
                Some(vec![self.own_beacon(&b)?])
            }
            InsiderAttack::TimePushFar => {
                let at = FAR_TIMES_US[self.far_turn % FAR_TIMES_US.len()];
                self.far_turn = self.far_turn.wrapping_add(1);
                Some(vec![self.own_beacon(&block(at, NO_SLOT, 0))?])
            }
            InsiderAttack::CycleStretch => {
                let last = STRETCHED_CYCLE_SLOTS - 1;
                let b = block(net, last, STRETCHED_CYCLE_SLOTS);
                Some(vec![self.own_beacon(&b)?])
            }
            InsiderAttack::CounterJump => Some(vec![self.counter_jump()?]),
            InsiderAttack::Sybil => {
                let b = block(net, NO_SLOT, 0);
                let auth = &self.auth;
                self.sybils
                    .iter_mut()
                    .map(|s| beacon(auth, s, &b))
                    .collect()
            }
        }
    }

    fn own_beacon(&mut self, block: &ScheduleBlock) -> Option<Vec<u8>> {
        beacon(&self.auth, &mut self.own, block)
    }

    /// A parity fragment of the message before the impersonated node's latest, in the
    /// deployed geometry: accepted, it moves the node's replay window to 2^62 and is then
    /// dropped as a fragment of a message already done (`stale` or `redundant`), so the
    /// jump is all it does.
    fn counter_jump(&mut self) -> Option<Vec<u8>> {
        let (&node_id, node) = self
            .nodes
            .range(self.jump_cursor..)
            .next()
            .or_else(|| self.nodes.iter().next())?;
        let node = *node;
        self.jump_cursor = node_id.wrapping_add(1);
        let used = self.jumps.entry((node_id, node.epoch)).or_insert(0);
        let counter = JUMPED_COUNTER.saturating_add(*used);
        *used = used.saturating_add(1);
        // The daemon's default datagram (1400 bytes, sealed, no schedule block), parity 1.
        // A team cutting larger datagrams may refuse its layout (`fragment_conflict`), but
        // only after the replay window has taken the counter: the jump lands all the same.
        let (data_fragments, shard_len) =
            layout(NOMINAL_MESSAGE_LEN, 1400 - HEADER_LEN - TAG_LEN, 1)?;
        let header = Header {
            kind: Kind::EmbeddingFragment,
            sealed: true,
            has_schedule: false,
            fragment_index: data_fragments,
            data_fragments,
            total_fragments: data_fragments.checked_add(1)?,
            node_id,
            boot_epoch: node.epoch,
            counter,
            sequence: node.sequence.saturating_sub(1),
        };
        let shard = vec![0u8; shard_len];
        seal(&self.auth, &header, &shard)
    }
}

/// A beacon from `speaker` carrying `block`, at its next counter.
fn beacon(auth: &Auth, speaker: &mut Speaker, block: &ScheduleBlock) -> Option<Vec<u8>> {
    let header = Header::sealed_beacon(speaker.node_id, speaker.epoch, speaker.counter);
    speaker.counter = speaker.counter.saturating_add(1);
    let mut body = vec![0u8; block.wire_len()];
    block.emit(&mut body)?;
    seal(auth, &header, &body)
}

/// `header` and `body` sealed under `auth`.
fn seal(auth: &Auth, header: &Header, body: &[u8]) -> Option<Vec<u8>> {
    let mut out = vec![0u8; HEADER_LEN + body.len() + TAG_LEN];
    let len = write_datagram(auth, header, body, &mut out)?;
    out.truncate(len);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use covis_protocol::auth::KEY_LEN;
    use covis_protocol::{DropReason, Dtype, Embedding, ModelId};
    use std::collections::BTreeSet;

    const TEAM: [u32; 3] = [1, 2, 3];
    /// The team's clocks run this far ahead of the insider's, so that its pushes can only
    /// be right if its ear learnt the team's time.
    const TEAM_CLOCK_AHEAD_US: u64 = 7_000_000;

    fn key() -> SwarmKey {
        SwarmKey::from_bytes([7; KEY_LEN])
    }

    fn endpoint(node: u32, epoch: u64, auth: Auth) -> Endpoint {
        endpoint_cutting(
            node,
            epoch,
            auth,
            EndpointConfig::default().max_datagram_payload,
        )
    }

    /// [`endpoint`] with `max_datagram_payload` set to `payload`.
    fn endpoint_cutting(node: u32, epoch: u64, auth: Auth, payload: usize) -> Endpoint {
        let identity = Identity {
            node_id: NodeId(node),
            boot_epoch: epoch,
            auth,
        };
        let config = EndpointConfig {
            max_datagram_payload: payload,
            ..EndpointConfig::default()
        };
        Endpoint::new(config, identity, u64::from(node), Instant::ZERO)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// Embedding number `n`, captured at network time `capture_us`.
    fn embedding(n: u64, capture_us: u64) -> Embedding {
        // Finite f16 values (high byte 0x3c: 1.0 to 2.0), the low byte varying.
        let tensor = (0..128 * 24u64)
            .flat_map(|i| [(i ^ n) as u8, 0x3c])
            .collect();
        let model = ModelId::new("oyu1brtpe18").unwrap_or_else(|e| panic!("{e}"));
        Embedding::new(
            0,
            capture_us,
            model,
            Dtype::F16,
            128,
            24,
            Vec::new(),
            tensor,
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }

    /// Three real TDMA endpoints with the key for `seconds` of virtual time, every
    /// datagram heard by every other one and by the insider (on its own, later clock).
    fn team_heard_by(insider: &mut Insider, seconds: u64) -> (Vec<Endpoint>, u64) {
        team_cutting_heard_by(
            insider,
            seconds,
            EndpointConfig::default().max_datagram_payload,
        )
    }

    /// [`team_heard_by`] with a team that cuts datagrams of up to `payload` bytes.
    fn team_cutting_heard_by(
        insider: &mut Insider,
        seconds: u64,
        payload: usize,
    ) -> (Vec<Endpoint>, u64) {
        let mut team: Vec<Endpoint> = TEAM
            .iter()
            .map(|&n| endpoint_cutting(n, 0x1000 + u64::from(n), Auth::SwarmKey(key()), payload))
            .collect();
        let mut buf = vec![0u8; payload];
        let step_us = 1_000;
        let end_us = seconds * 1_000_000;
        for t in (0..end_us).step_by(step_us as usize) {
            let now = Instant::from_micros(t + TEAM_CLOCK_AHEAD_US);
            for i in 0..team.len() {
                if t % 66_000 == 0 {
                    let capture_us = team[i].network_time(now);
                    team[i]
                        .publish(now, embedding(t, capture_us))
                        .unwrap_or_else(|e| panic!("the team's own embedding refused: {e}"));
                }
                if team[i].poll_timeout().is_some_and(|w| w <= now) {
                    team[i].handle_timeout(now);
                }
                while let Some(len) = team[i].poll_transmit(now, &mut buf) {
                    let d = buf[..len].to_vec();
                    insider.hear(t, &d);
                    for (j, rx) in team.iter_mut().enumerate() {
                        if j != i {
                            rx.handle_datagram(now, &d);
                        }
                    }
                }
                while team[i].poll_event().is_some() {}
            }
        }
        (team, end_us)
    }

    /// What [`attacks`] gives: the datagrams, the team, the time and the insider.
    type Attacks = (Vec<(InsiderAttack, Vec<u8>)>, Vec<Endpoint>, u64, Insider);

    /// Each attack's datagrams, after the team ran 3 s, two rounds of every attack.
    fn attacks() -> Attacks {
        let mut insider = Insider::new(key(), 5);
        assert_eq!(insider.next(0), None, "nothing before the team is heard");
        let (team, now_us) = team_heard_by(&mut insider, 3);
        assert!(insider.heard() > 100, "{}", insider.heard());
        assert_eq!(insider.tracked_nodes(), TEAM.len());
        let mut out = Vec::new();
        for _ in 0..2 * InsiderAttack::ALL.len() {
            let (attack, datagrams) = insider.next(now_us).expect("every attack can be made");
            out.extend(datagrams.into_iter().map(|d| (attack, d)));
        }
        (out, team, now_us, insider)
    }

    /// A team cutting 1800-byte datagrams (`--max-payload 1800`): the ear takes its
    /// embedding datagrams as it takes the default team's, not only its beacons.
    #[test]
    fn the_ear_hears_a_team_that_cuts_larger_datagrams() {
        let mut default = Insider::new(key(), 1);
        let _ = team_heard_by(&mut default, 2);
        let mut larger = Insider::new(key(), 1);
        let _ = team_cutting_heard_by(&mut larger, 2, 1800);
        assert_eq!(larger.tracked_nodes(), TEAM.len());
        // Five datagrams an embedding instead of six: about five sixths as many.
        let ratio = larger.heard() as f64 / default.heard() as f64;
        assert!(
            (0.75..0.95).contains(&ratio),
            "{} against {}",
            larger.heard(),
            default.heard()
        );
    }

    #[test]
    fn the_ear_keeps_the_teams_network_time() {
        let mut insider = Insider::new(key(), 1);
        let (team, now_us) = team_heard_by(&mut insider, 3);
        let team_net = team[0].network_time(Instant::from_micros(now_us + TEAM_CLOCK_AHEAD_US));
        let ours = insider.network_time_us(now_us);
        assert!(
            ours.abs_diff(team_net) < 5_000,
            "insider {ours} against the team's {team_net}"
        );
    }

    /// Every datagram is authentic and well-formed: a fresh receiver with the key (one
    /// that knows nothing that could make it refuse) accepts it, announcing exactly what
    /// the attack says; a receiver with another key refuses it as `auth_failed`.
    #[test]
    fn every_insider_datagram_is_authentic_and_says_what_its_attack_says() {
        let (datagrams, team, now_us, insider) = attacks();
        let net = insider.network_time_us(now_us);
        let mut kinds = BTreeSet::new();
        let mut sybils = BTreeSet::new();
        let now = Instant::from_micros(now_us);
        for (attack, d) in &datagrams {
            kinds.insert(*attack);
            assert!(d.len() <= 1400, "{} is {} bytes", attack.name(), d.len());
            let mut fresh = endpoint(900, 1, Auth::SwarmKey(key()));
            fresh.handle_datagram(now, d);
            assert_eq!(
                (fresh.stats().datagrams_accepted, fresh.peer_count()),
                (1, 1),
                "{} not accepted: {:?}",
                attack.name(),
                fresh.stats().drops
            );
            let peer = &fresh.peers(now)[0];
            let block = peer.schedule.as_ref();
            let header = Header::parse(d).unwrap_or_else(|e| panic!("{e}"));
            match attack {
                InsiderAttack::TimePushHour => {
                    let t = block.map(|b| b.network_time_us).unwrap_or(0);
                    assert_eq!(t - net, HOUR_PUSH_US, "an hour past the team's time");
                }
                InsiderAttack::TimePushFar => {
                    let t = block.map(|b| b.network_time_us).unwrap_or(0);
                    assert!(FAR_TIMES_US.contains(&t), "{t}");
                }
                InsiderAttack::CycleStretch => {
                    assert_eq!(block.map(|b| b.cycle_slots), Some(STRETCHED_CYCLE_SLOTS));
                }
                InsiderAttack::CounterJump => {
                    let victim = TEAM.iter().position(|&n| n == peer.node_id.0);
                    let victim = victim.unwrap_or_else(|| panic!("{:?}", peer.node_id));
                    assert_eq!(peer.boot_epoch, team[victim].boot_epoch(), "its live epoch");
                    assert!(header.counter >= JUMPED_COUNTER);
                    assert_eq!(header.kind, Kind::EmbeddingFragment);
                }
                InsiderAttack::Sybil => {
                    assert!((SYBIL_FIRST_ID..SYBIL_FIRST_ID + SYBIL_IDS).contains(&header.node_id));
                    sybils.insert(header.node_id);
                    let t = block.map(|b| b.network_time_us).unwrap_or(0);
                    assert!(t.abs_diff(net) < 1_000, "the team's own time");
                }
            }
            if *attack != InsiderAttack::TimePushFar && *attack != InsiderAttack::CounterJump {
                assert_eq!(
                    header.node_id == INSIDER_NODE_ID,
                    *attack != InsiderAttack::Sybil
                );
            }
            let mut stranger = endpoint(901, 1, Auth::SwarmKey(SwarmKey::from_bytes([8; KEY_LEN])));
            stranger.handle_datagram(now, d);
            assert_eq!(stranger.stats().drops.get(DropReason::AuthFailed), 1);
        }
        assert_eq!(kinds.len(), InsiderAttack::ALL.len(), "{kinds:?}");
        assert_eq!(sybils.len(), SYBIL_IDS as usize, "the same ids every burst");
        let burst = datagrams
            .iter()
            .filter(|(a, _)| *a == InsiderAttack::Sybil)
            .count();
        assert_eq!(burst, 2 * SYBIL_IDS as usize);
    }

    /// A team member accepts every insider datagram as authentic: nothing is refused for
    /// its form or its tag, only (at most) by a rule about what a peer may announce.
    #[test]
    fn team_members_never_refuse_insider_datagrams_as_malformed_or_forged() {
        use DropReason::*;
        let (datagrams, mut team, now_us, _) = attacks();
        let now = Instant::from_micros(now_us + TEAM_CLOCK_AHEAD_US);
        let malformed = [
            Truncated,
            Oversized,
            BadMagic,
            UnsupportedVersion,
            UnknownKind,
            BadFlags,
            BadFragmentFields,
            BadSchedule,
            AuthModeMismatch,
            AuthFailed,
        ];
        for (attack, d) in &datagrams {
            let rx = &mut team[0];
            let before = rx.stats().clone();
            rx.handle_datagram(now, d);
            for reason in malformed {
                assert_eq!(
                    rx.stats().drops.get(reason),
                    before.drops.get(reason),
                    "{} counted {reason}",
                    attack.name()
                );
            }
        }
    }

    #[test]
    fn the_same_seed_makes_the_same_attacks() {
        let run = |seed| {
            let mut insider = Insider::new(key(), seed);
            let (_, now_us) = team_heard_by(&mut insider, 1);
            (0..10).map(|_| insider.next(now_us)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn only_the_attacks_asked_for_are_made() {
        let only =
            InsiderAttack::parse_list("sybil, time_push_hour").unwrap_or_else(|e| panic!("{e}"));
        let mut insider = Insider::new(key(), 2).only(&only);
        let (_, now_us) = team_heard_by(&mut insider, 1);
        let made: Vec<InsiderAttack> = (0..4)
            .filter_map(|_| insider.next(now_us))
            .map(|(a, _)| a)
            .collect();
        use InsiderAttack::*;
        assert_eq!(made, [TimePushHour, Sybil, TimePushHour, Sybil]);
        let e = InsiderAttack::parse_list("sybil,jam").unwrap_err();
        assert!(e.contains("\"jam\"") && e.contains("counter_jump"), "{e}");
    }

    #[test]
    fn heard_garbage_never_panics_and_teaches_nothing() {
        let mut insider = Insider::new(key(), 9);
        let mut rng = covis_protocol::rng::Rng::new(2);
        for t in 0..2_000u64 {
            let len = rng.below_u64(1600) as usize;
            let mut d: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
            if len >= HEADER_LEN && rng.chance(0.7) {
                let header =
                    Header::sealed_beacon(rng.next_u64() as u32, rng.next_u64(), rng.next_u64());
                header.emit(&mut d).unwrap_or_else(|| panic!("room"));
            }
            insider.hear(t * 1000, &d);
        }
        assert_eq!((insider.heard(), insider.tracked_nodes()), (0, 0));
        assert_eq!(insider.next(2_000_000), None);
    }
}
