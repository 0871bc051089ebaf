//! Test inputs shared by the unit tests: a daemon's status as the local API types it.

use covis_contract::api::{
    EndpointCounters, ReceivePath, SchedulerKind, SchedulerState, SchedulerStatus, SlotTiming,
    Status, TransportErrors,
};
use covis_protocol::{DropCounts, DropReason};

/// Drop counts of the given reasons.
pub(crate) fn drops(counts: &[(DropReason, u64)]) -> DropCounts {
    let mut drops = DropCounts::default();
    for &(reason, n) in counts {
        (0..n).for_each(|_| drops.add(reason));
    }
    drops
}

/// A TDMA daemon's status, active in slot 2 of 4, nothing counted yet.
pub(crate) fn status() -> Status {
    Status {
        node_id: 2,
        boot_epoch: "00000000000000ab".into(),
        insecure: false,
        warnings: vec![],
        uptime_s: 1.0,
        transport: "air".into(),
        interface: None,
        interface_state: "no IPv4 address".into(),
        local_addr: "127.0.0.1:5000".into(),
        destination: "127.0.0.1:7000".into(),
        network_time_us: 0,
        scheduler: SchedulerStatus {
            kind: SchedulerKind::Tdma,
            state: SchedulerState::Active,
            slot: Some(2),
            cycle_slots: 4,
            slot_us: 4000,
            rate_hz: 15.0,
            network_offset_us: 0,
            conflicts: 0,
            slot_picks: 1,
            network_time_drifting: false,
            two_hop_nodes: 0,
            multi_hop: false,
            parity: 1,
            slot_parity: 1,
        },
        peers_live: 1,
        peers_known: 1,
        send_rate_hz: 15.0,
        receive_rate_hz: 14.5,
        loss_rate: 0.0,
        stats: EndpointCounters::default(),
        transport_errors: TransportErrors::default(),
        publish_refused: 0,
        slot_timing: SlotTiming::default(),
        receive_path: ReceivePath::default(),
        inference: None,
        keys: None,
        api: None,
    }
}
