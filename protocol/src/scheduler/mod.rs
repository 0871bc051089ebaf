//! When datagrams may leave: the interface between the endpoint and its schedulers, and the
//! registry of schedulers by name.
//!
//! The endpoint owns the message (what to send); a scheduler owns the timing (when), the
//! network time, and the scheduling fields each datagram carries. Schedulers see time only
//! as passed in and draw randomness only from the seed they are built with, so runs are
//! reproducible.
//!
//! Every scheduler is one file here (with its `mod` line) and one line in the `registry!`
//! call below, which gives it its [`SchedulerKind`] variant and its name. The name is the scheduler's only
//! spelling in configuration files, on command lines, in status and in reports; everything
//! that lists or parses schedulers goes through [`SchedulerKind::ALL`] and
//! [`SchedulerKind::from_str`](core::str::FromStr), so a new scheduler needs no other edit.
//! `docs/scheduling.md` shows the steps.

mod limeric;
mod naive;
mod tdma;

use core::fmt;
use core::str::FromStr;
use core::time::Duration;

use crate::airtime::Phy;
use crate::wire::{Header, ScheduleBlock};
use crate::{Instant, NodeId};

pub use tdma::TdmaConfig;

/// Declares the registered schedulers: `Variant = "name" => Type,` each, with its doc
/// comment. `Type` implements `Register`. Generates `SchedulerKind`, its names, and the two
/// dispatches the endpoint needs (`build` and `schedule_budget`).
macro_rules! registry {
    ($($(#[$attr:meta])* $variant:ident = $name:literal => $scheduler:ty,)+) => {
        /// Which scheduler an endpoint runs: one variant per registered scheduler.
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
        #[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
        pub enum SchedulerKind {
            $($(#[$attr])* $variant,)+
        }

        impl SchedulerKind {
            /// Every registered scheduler, in registration order.
            pub const ALL: &'static [SchedulerKind] = &[$(SchedulerKind::$variant),+];

            /// The scheduler's name: its one spelling in configuration files, on command
            /// lines, in status and in reports (stable: configuration files and tools hold it).
            pub const fn as_str(self) -> &'static str {
                match self {
                    $(SchedulerKind::$variant => $name,)+
                }
            }
        }

        /// Builds the scheduler for `kind`.
        pub(crate) fn build(kind: SchedulerKind, setup: Setup) -> Box<dyn Scheduler> {
            match kind {
                $(SchedulerKind::$variant => Box::new(<$scheduler as Register>::new(setup)),)+
            }
        }

        /// Bytes of the schedule block the scheduler of `kind` puts in the first datagram
        /// of each message (0: none).
        pub(crate) const fn schedule_budget(kind: SchedulerKind) -> usize {
            match kind {
                $(SchedulerKind::$variant => <$scheduler as Register>::SCHEDULE_BUDGET,)+
            }
        }
    };
}

registry! {
    /// Send every fragment of each published embedding at once and leave contention to the
    /// 802.11 MAC: what plain UDP broadcast or best-effort DDS does.
    Naive = "naive" => naive::Naive,
    /// Decentralised shared-slot TDMA with in-band time sync and adaptive backoff.
    #[default]
    Tdma = "tdma" => tdma::Tdma,
    /// CSMA with LIMERIC linear rate control towards a target channel busy ratio.
    Limeric = "limeric" => limeric::Limeric,
}

impl SchedulerKind {
    /// The registered names, in registration order, joined by `separator` (for help texts
    /// and error messages).
    pub fn names(separator: &str) -> String {
        let names: Vec<&str> = SchedulerKind::ALL.iter().map(|k| k.as_str()).collect();
        names.join(separator)
    }
}

impl fmt::Display for SchedulerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A scheduler name that is not registered.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownScheduler(pub String);

impl fmt::Display for UnknownScheduler {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown scheduler {:?}; expected one of {}",
            self.0,
            SchedulerKind::names(", ")
        )
    }
}

impl std::error::Error for UnknownScheduler {}

impl FromStr for SchedulerKind {
    type Err = UnknownScheduler;
    fn from_str(s: &str) -> Result<Self, UnknownScheduler> {
        SchedulerKind::ALL
            .iter()
            .copied()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownScheduler(s.to_owned()))
    }
}

/// What a scheduler is doing, for status reports. Its string form ([`SchedulerState::as_str`])
/// is what status JSON and docs show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum SchedulerState {
    /// TDMA: listening to the channel before picking a first slot; sends no embeddings.
    Listening,
    /// TDMA: holding a slot and sending in it.
    Active,
    /// LIMERIC: sending at the rate its controller sets.
    RateControlled,
    /// Naive: sending everything at once, no schedule.
    Unscheduled,
}

impl SchedulerState {
    /// The state's stable name: `listening`, `active`, `rate-controlled` or `unscheduled`.
    pub const fn as_str(self) -> &'static str {
        match self {
            SchedulerState::Listening => "listening",
            SchedulerState::Active => "active",
            SchedulerState::RateControlled => "rate-controlled",
            SchedulerState::Unscheduled => "unscheduled",
        }
    }

    /// Whether a node in this state sends on a schedule it has settled (TDMA: active and
    /// holding a slot; every other scheduler: at once).
    pub const fn is_sending(self, slot: Option<u16>) -> bool {
        match self {
            SchedulerState::Listening => false,
            SchedulerState::Active => slot.is_some(),
            SchedulerState::RateControlled | SchedulerState::Unscheduled => true,
        }
    }
}

impl fmt::Display for SchedulerState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a scheduler reports about itself, from [`crate::Endpoint::scheduler_status`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SchedulerStatus {
    /// Which scheduler.
    pub kind: SchedulerKind,
    /// What it is doing.
    pub state: SchedulerState,
    /// The slot this node transmits in, if any.
    pub slot: Option<u16>,
    /// Slots per cycle.
    pub cycle_slots: u16,
    /// Slot length in microseconds (0 when unscheduled).
    pub slot_us: u64,
    /// The rate at which this node may send embeddings, in hertz (0 when unlimited).
    pub rate_hz: f64,
    /// Network time minus local time, in microseconds.
    pub network_offset_us: i64,
    /// Slot conflicts detected.
    pub conflicts: u64,
    /// Times a new slot was picked (first pick, conflicts, cycle changes).
    pub slot_picks: u64,
    /// Network time has run away from local time for two drift windows in a row (TDMA:
    /// its offset grew faster than 500 ppm, far beyond honest clocks): a peer pushes the
    /// team's time, or a mixed `radio_link` setting makes every node see the others ahead.
    pub network_time_drifting: bool,
    /// Slot holders this node knows of only from its peers' reception reports (TDMA: nodes
    /// two hops away; 0 for the other schedulers).
    #[cfg_attr(feature = "serde", serde(default))]
    pub two_hop_nodes: u16,
    /// The cycle is laid out across hops (TDMA: every slot minimal on the common grid,
    /// power-of-two cycles; docs/scheduling.md, "Across hops").
    #[cfg_attr(feature = "serde", serde(default))]
    pub multi_hop: bool,
    /// Parity fragments of this node's latest message (before the first: of the next).
    #[cfg_attr(feature = "serde", serde(default))]
    pub parity: u8,
    /// The parity count slots are sized for (TDMA: the largest of this node's and its live
    /// slot holders' latest messages; across hops the configured maximum; 0 for the other
    /// schedulers).
    #[cfg_attr(feature = "serde", serde(default))]
    pub slot_parity: u8,
}

impl SchedulerStatus {
    /// The status of a scheduler without slots or network time of its own: `rate_hz` 0
    /// (unlimited) and every slot field empty, to be overridden where it has them.
    pub(crate) fn unslotted(kind: SchedulerKind, state: SchedulerState) -> SchedulerStatus {
        SchedulerStatus {
            kind,
            state,
            slot: None,
            cycle_slots: 0,
            slot_us: 0,
            rate_hz: 0.0,
            network_offset_us: 0,
            conflicts: 0,
            slot_picks: 0,
            network_time_drifting: false,
            two_hop_nodes: 0,
            multi_hop: false,
            parity: 0,
            slot_parity: 0,
        }
    }
}

/// What every scheduler is built from.
pub(crate) struct Setup {
    pub(crate) node_id: NodeId,
    pub(crate) phy: Phy,
    /// The camera rate in hertz: the embedding rate each robot wants.
    pub(crate) camera_rate_hz: u32,
    pub(crate) tdma: TdmaConfig,
    /// Bytes of each data datagram of a nominal message, in send order (the first carries
    /// the schedule block).
    pub(crate) data_datagrams: Vec<usize>,
    /// Bytes of each parity datagram of a nominal message.
    pub(crate) parity_datagram: usize,
    /// Bytes of a beacon at its longest (a full schedule block).
    pub(crate) beacon_datagram: usize,
    /// [`crate::EndpointConfig::parity_fragments`]: the fixed parity count, or the most the
    /// adaptive choice may use.
    pub(crate) max_parity: u8,
    /// [`crate::EndpointConfig::adaptive_parity`].
    pub(crate) adaptive_parity: bool,
    pub(crate) seed: u64,
    pub(crate) now: Instant,
}

impl Setup {
    /// Bytes of each datagram of a nominal message with `parity` parity fragments, in send
    /// order.
    pub(crate) fn message_datagrams(&self, parity: u8) -> impl Iterator<Item = usize> + '_ {
        let parity = core::iter::repeat_n(self.parity_datagram, usize::from(parity));
        self.data_datagrams.iter().copied().chain(parity)
    }
}

/// How the registry builds a scheduler; every registered type implements it.
pub(crate) trait Register: Scheduler + Sized + 'static {
    /// Bytes of the schedule block in the first datagram of each message (0: none).
    const SCHEDULE_BUDGET: usize;

    /// The scheduler for `setup`.
    fn new(setup: Setup) -> Self;
}

/// The timing policy behind an endpoint.
pub(crate) trait Scheduler: Send {
    /// The application published a new embedding at `now`.
    fn on_publish(&mut self, now: Instant);

    /// Whether a datagram of the message in hand may be written at `now`. The endpoint asks
    /// before every datagram, and only when it has one to send.
    fn transmit_permitted(&mut self, now: Instant) -> bool;

    /// Whether a beacon (a schedule block alone) should be written at `now`; asked between
    /// messages, with `has_message` when an embedding is waiting to be sent.
    fn beacon_due(&mut self, now: Instant, has_message: bool) -> bool;

    /// A datagram of `len` bytes was written at `now`; `end` when it ended its message (or
    /// was a beacon).
    fn on_transmit(&mut self, now: Instant, len: usize, end: bool);

    /// Fills the schedule block of the datagram about to be written at `now` (`first` for
    /// the first datagram of a message or a beacon); returns false to send none.
    fn fill_schedule(&mut self, now: Instant, first: bool, block: &mut ScheduleBlock) -> bool;

    /// An authenticated, fresh datagram of `len` bytes from `peer` arrived at `now`.
    fn on_datagram(
        &mut self,
        now: Instant,
        peer: NodeId,
        header: &Header,
        len: usize,
        schedule: Option<&ScheduleBlock>,
    );

    /// The parity count of the message about to be loaded at `now`; `configured` is
    /// [`crate::EndpointConfig::parity_fragments`]. Schedulers without reception reports
    /// (`naive`, `limeric`) send the configured count, adaptive or not: they have nothing
    /// to adapt it from.
    fn message_parity(&mut self, _now: Instant, configured: u8) -> u8 {
        configured
    }

    /// The network time at local time `now`, in microseconds.
    fn network_time(&self, now: Instant) -> u64;

    /// When the scheduler next needs [`Scheduler::handle_timeout`].
    fn poll_timeout(&self) -> Option<Instant>;

    /// Called at or after [`Scheduler::poll_timeout`].
    fn handle_timeout(&mut self, now: Instant);

    /// The scheduler's state for status reports.
    fn status(&self, now: Instant) -> SchedulerStatus;

    /// The least silence after which a peer may be reported lost (TDMA: its reservation
    /// timeout, four cycles), so that a long but legitimate cycle never loses a live peer.
    fn max_peer_silence(&self) -> Duration {
        Duration::ZERO
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_name_parses_back_and_no_other_does() {
        // Registration order, and the names never change (configs and reports hold them).
        let names = SchedulerKind::names(", ");
        assert!(names.starts_with("naive, tdma, limeric"), "{names}");
        for &kind in SchedulerKind::ALL {
            assert_eq!(kind.as_str().parse::<SchedulerKind>(), Ok(kind));
            assert_eq!(kind.to_string(), kind.as_str());
        }
        assert_eq!(SchedulerKind::default(), SchedulerKind::Tdma);
        let e = "csma".parse::<SchedulerKind>().unwrap_err();
        assert_eq!(e, UnknownScheduler("csma".into()));
        assert_eq!(
            e.to_string(),
            format!("unknown scheduler \"csma\"; expected one of {names}")
        );
        assert!("TDMA".parse::<SchedulerKind>().is_err());
    }

    #[test]
    fn budgets_match_the_schedule_blocks_sent() {
        assert_eq!(schedule_budget(SchedulerKind::Tdma), tdma::SCHEDULE_BUDGET);
        assert_eq!(schedule_budget(SchedulerKind::Naive), 0);
        assert_eq!(schedule_budget(SchedulerKind::Limeric), 0);
    }

    #[test]
    fn state_names_are_the_documented_ones() {
        let names = [
            SchedulerState::Listening,
            SchedulerState::Active,
            SchedulerState::RateControlled,
            SchedulerState::Unscheduled,
        ]
        .map(SchedulerState::as_str);
        assert_eq!(
            names,
            ["listening", "active", "rate-controlled", "unscheduled"]
        );
    }
}
