//! Key rotation: three endpoints move from one swarm key to the next while sending, losing
//! nothing; a robot that never got the next key is locked out at retirement; replays
//! across the switch are dropped; every refused step has its reason.

mod common;

use common::*;
use covis_protocol::{Auth, DropReason, Endpoint, KeyChange, KeyError, KeyId, KeyPhase, SwarmKey};

fn swarm_key(byte: u8) -> SwarmKey {
    SwarmKey::from_bytes([byte; 32])
}

fn id(byte: u8) -> KeyId {
    swarm_key(byte).id()
}

/// One round at `ms`: every endpoint publishes, and each of its datagrams reaches every
/// other endpoint. Returns the embeddings each endpoint received.
fn round(team: &mut [Endpoint], ms: u64) -> Vec<usize> {
    let sent: Vec<Vec<Vec<u8>>> = team
        .iter_mut()
        .map(|ep| datagrams_of(ep, at(ms), covis_embedding_at(ms, ms * 1000)))
        .collect();
    (0..team.len())
        .map(|rx| {
            for (tx, datagrams) in sent.iter().enumerate() {
                if tx != rx {
                    deliver(&mut team[rx], at(ms), datagrams);
                }
            }
            received(&mut team[rx]).len()
        })
        .collect()
}

fn auth_failed(ep: &Endpoint) -> u64 {
    ep.stats().drops.get(DropReason::AuthFailed)
}

#[test]
fn three_endpoints_rotate_while_sending_and_lose_nothing() {
    let mut team: Vec<Endpoint> = (1..=3)
        .map(|n| endpoint_with(n, u64::from(n), key(1), naive()))
        .collect();
    let mut ms = 0;
    let mut step = |team: &mut Vec<Endpoint>| {
        ms += 66;
        assert_eq!(round(team, ms), vec![2, 2, 2], "at {ms} ms");
    };
    step(&mut team);
    for i in 0..3 {
        team[i].set_next_key(Some(&swarm_key(2))).unwrap();
        assert_eq!(team[i].keys().unwrap().phase, KeyPhase::ReceivingNext);
        step(&mut team);
    }
    for i in 0..3 {
        assert_eq!(team[i].promote_next_key(), Ok(id(2)));
        if i == 0 {
            // Its peers still seal with the current key: retiring it would lock them out.
            assert_eq!(
                team[0].retire_current_key(false),
                Err(KeyError::PeersOnCurrent {
                    current: id(1),
                    peers: vec![2, 3]
                })
            );
        }
        step(&mut team);
        assert_eq!(team[i].keys().unwrap().sending(), id(2));
    }
    for i in 0..3 {
        assert_eq!(team[i].retire_current_key(false), Ok(id(1)));
        let keys = team[i].keys().unwrap();
        assert_eq!(
            (keys.current, keys.next, keys.phase),
            (id(2), None, KeyPhase::Single)
        );
        step(&mut team);
    }
    for ep in &team {
        assert_eq!(ep.stats().drops.total(), 0, "{:?}", ep.stats().drops);
        assert!(ep.peers(at(ms)).iter().all(|p| p.key == Some(id(2))));
    }
}

#[test]
fn a_robot_without_the_next_key_is_locked_out_at_retirement_and_counted() {
    let mut team: Vec<Endpoint> = (1..=3)
        .map(|n| endpoint_with(n, u64::from(n), key(1), naive()))
        .collect();
    // Robots 1 and 2 rotate; robot 3 never gets the next key.
    for ep in &mut team[..2] {
        ep.set_next_key(Some(&swarm_key(2))).unwrap();
    }
    assert_eq!(round(&mut team, 66), vec![2, 2, 2]);
    for ep in &mut team[..2] {
        ep.promote_next_key().unwrap();
    }
    // Robot 3 can no longer open 1's and 2's datagrams; they still take its own.
    assert_eq!(round(&mut team, 132), vec![2, 2, 0]);
    assert_eq!(auth_failed(&team[2]), 10);
    assert!(matches!(
        team[0].retire_current_key(false),
        Err(KeyError::PeersOnCurrent { ref peers, .. }) if peers == &[3]
    ));
    for ep in &mut team[..2] {
        assert_eq!(ep.retire_current_key(true), Ok(id(1)));
    }
    assert_eq!(round(&mut team, 198), vec![1, 1, 0]);
    // Robot 3's five datagrams, at each of 1 and 2.
    assert_eq!((auth_failed(&team[0]), auth_failed(&team[1])), (5, 5));
}

#[test]
fn replays_across_the_switch_are_dropped() {
    let mut tx = endpoint_with(1, 1, key(1), naive());
    let mut rx = endpoint_with(2, 2, key(1), naive());
    for ep in [&mut tx, &mut rx] {
        ep.set_next_key(Some(&swarm_key(2))).unwrap();
    }
    let old = datagrams_of(&mut tx, at(0), covis_embedding(1));
    deliver(&mut rx, at(0), &old);
    // Sealed with the current key, never delivered: for replay after retirement.
    let unseen_old = datagrams_of(&mut tx, at(66), covis_embedding(2));
    tx.promote_next_key().unwrap();
    let new = datagrams_of(&mut tx, at(132), covis_embedding(3));
    deliver(&mut rx, at(132), &new);
    assert_eq!(received(&mut rx).len(), 2);
    // Both keys are accepted now, and still each datagram only once.
    deliver(&mut rx, at(140), &old);
    deliver(&mut rx, at(140), &new);
    assert_eq!(rx.stats().drops.get(DropReason::Replayed), 10);
    rx.promote_next_key().unwrap();
    assert_eq!(rx.retire_current_key(false), Ok(id(1)));
    // After retirement a datagram sealed with the old key does not open, and one seen
    // before is still a replay.
    deliver(&mut rx, at(150), &unseen_old);
    assert_eq!(auth_failed(&rx), 5);
    deliver(&mut rx, at(150), &new);
    assert_eq!(rx.stats().drops.get(DropReason::Replayed), 15);
    assert!(received(&mut rx).is_empty());
    assert_eq!(rx.stats().drops.total(), 20);
}

#[test]
fn reloading_the_configured_keys_sets_removes_and_retires() {
    let mut ep = endpoint_with(1, 1, key(1), naive());
    let (k1, k2, k3) = (swarm_key(1), swarm_key(2), swarm_key(3));
    assert_eq!(ep.reload_keys(&k1, None), Ok(KeyChange::Unchanged));
    assert_eq!(
        ep.reload_keys(&k1, Some(&k2)),
        Ok(KeyChange::NextSet(id(2)))
    );
    assert_eq!(ep.reload_keys(&k1, Some(&k2)), Ok(KeyChange::Unchanged));
    assert_eq!(ep.reload_keys(&k1, None), Ok(KeyChange::NextRemoved(id(2))));
    assert_eq!(
        ep.reload_keys(&k1, Some(&k3)),
        Ok(KeyChange::NextSet(id(3)))
    );
    assert_eq!(
        ep.reload_keys(&k1, Some(&k2)),
        Ok(KeyChange::NextSet(id(2)))
    );
    // The next key in key_file before promotion: refused, nothing changes.
    assert_eq!(
        ep.reload_keys(&k2, None),
        Err(KeyError::NotPromoted { current: id(1) })
    );
    ep.promote_next_key().unwrap();
    assert_eq!(
        ep.reload_keys(&k1, None),
        Err(KeyError::Promoted { next: id(2) })
    );
    assert_eq!(ep.keys().unwrap().phase, KeyPhase::SendingNext);
    // The next key moved into key_file, and a new next one named at once.
    assert_eq!(
        ep.reload_keys(&k2, Some(&k3)),
        Ok(KeyChange::Retired(id(1)))
    );
    let keys = ep.keys().unwrap();
    assert_eq!((keys.current, keys.next), (id(2), Some(id(3))));
    let held = ep.keys().unwrap();
    assert_eq!(
        ep.reload_keys(&k1, None),
        Err(KeyError::Unrelated { given: id(1), held })
    );
    assert_eq!(
        ep.reload_keys(&k3, Some(&k3)),
        Err(KeyError::NextIsCurrent(id(3)))
    );
}

#[test]
fn every_refused_step_has_its_reason_in_one_line() {
    let mut ep = endpoint_with(1, 1, key(1), naive());
    let refused = [
        ep.promote_next_key().unwrap_err(),
        ep.retire_current_key(true).unwrap_err(),
        ep.set_next_key(Some(&swarm_key(1))).unwrap_err(),
    ];
    assert_eq!(
        refused,
        [
            KeyError::NoNextKey,
            KeyError::NoNextKey,
            KeyError::NextIsCurrent(id(1))
        ]
    );
    ep.set_next_key(Some(&swarm_key(2))).unwrap();
    assert_eq!(
        ep.retire_current_key(true),
        Err(KeyError::NotPromoted { current: id(1) })
    );
    ep.promote_next_key().unwrap();
    assert_eq!(
        ep.promote_next_key(),
        Ok(id(2)),
        "promoting again changes nothing"
    );
    assert_eq!(
        ep.set_next_key(Some(&swarm_key(3))),
        Err(KeyError::Promoted { next: id(2) })
    );
    let mut insecure = endpoint_with(2, 2, Auth::Insecure, naive());
    assert_eq!(insecure.keys(), None);
    assert_eq!(insecure.promote_next_key(), Err(KeyError::Insecure));
    assert_eq!(
        insecure.set_next_key(Some(&swarm_key(2))),
        Err(KeyError::Insecure)
    );
    let texts = [
        KeyError::Insecure.to_string(),
        KeyError::NoNextKey.to_string(),
        KeyError::NotPromoted { current: id(1) }.to_string(),
        KeyError::PeersOnCurrent {
            current: id(1),
            peers: vec![3, 4],
        }
        .to_string(),
    ];
    assert!(texts.iter().all(|t| !t.contains('\n')), "{texts:?}");
    assert!(texts[2].contains(&id(1).to_string()), "{}", texts[2]);
    assert!(texts[3].contains("3, 4"), "{}", texts[3]);
}
