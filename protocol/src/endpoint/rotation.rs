//! Key rotation on an endpoint: a next key accepted beside the current one, then used for
//! sending (promoted), then the current one retired (`docs/security.md`, "Key rotation").
//! The counters, boot epoch and replay windows are the same under either key: a key
//! change never resets them, so a datagram is accepted at most once whichever key sealed
//! it.

use super::Endpoint;
use crate::auth::{KeyError, KeyId, KeyPhase, KeyState};
use crate::SwarmKey;

/// What [`Endpoint::reload_keys`] changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyChange {
    /// Nothing: the keys are those held.
    Unchanged,
    /// A next key is accepted on receipt (new, or replacing another not yet promoted).
    NextSet(KeyId),
    /// The next key (not yet promoted) was removed: the rotation is abandoned.
    NextRemoved(KeyId),
    /// The current key (this one) was retired; the next one is current.
    Retired(KeyId),
}

impl Endpoint {
    /// The keys held, by id; `None` when insecure.
    pub fn keys(&self) -> Option<KeyState> {
        self.sealer.state()
    }

    /// Sets, replaces or removes (`None`) the next key: accepted on receipt from now on,
    /// not yet used for sending. Refused when insecure, when it is the current key, and
    /// once sending uses the next key.
    pub fn set_next_key(&mut self, key: Option<&SwarmKey>) -> Result<(), KeyError> {
        self.sealer.set_next(key)
    }

    /// Seals with the next key from now on (already doing so: no change); returns its id.
    /// Every teammate must hold it as its next key by then, or it drops this endpoint's
    /// datagrams as `auth_failed`.
    pub fn promote_next_key(&mut self) -> Result<KeyId, KeyError> {
        self.sealer.promote()
    }

    /// Retires the current key: the next one becomes current, and datagrams sealed with the
    /// retired key are dropped as `auth_failed` from now on. Returns the retired key's id.
    /// Refused unless sending uses the next key, and, unless `force`, while any live peer's
    /// latest datagram was sealed with the current key (that peer would be locked out).
    pub fn retire_current_key(&mut self, force: bool) -> Result<KeyId, KeyError> {
        let held = self.keys().ok_or(KeyError::Insecure)?;
        let peers = self.live_peers_on(held.current);
        if !force && held.phase == KeyPhase::SendingNext && !peers.is_empty() {
            return Err(KeyError::PeersOnCurrent {
                current: held.current,
                peers,
            });
        }
        self.sealer.retire()
    }

    /// The node ids of the live peers whose latest datagram was sealed with `key`.
    pub fn live_peers_on(&self, key: KeyId) -> Vec<u32> {
        self.peers
            .iter()
            .filter(|(_, p)| !p.lost && p.key == Some(key))
            .map(|(node, _)| node.0)
            .collect()
    }

    /// Applies a configuration's keys on reload: `current` from `key_file`, `next` from
    /// `next_key_file`. With the current key unchanged, the next key is set, replaced or
    /// removed ([`Endpoint::set_next_key`]); with the next key now in `key_file`, the
    /// current one is retired ([`Endpoint::retire_current_key`], not forced) and `next`, if
    /// any, becomes the next key. Any other `current` is refused: a key that the team does
    /// not hold yet would cut this robot off.
    pub fn reload_keys(
        &mut self,
        current: &SwarmKey,
        next: Option<&SwarmKey>,
    ) -> Result<KeyChange, KeyError> {
        let held = self.keys().ok_or(KeyError::Insecure)?;
        if next == Some(current) {
            return Err(KeyError::NextIsCurrent(current.id()));
        }
        match self.sealer.is_current(current) {
            Some(true) => {
                self.set_next_key(next)?;
                Ok(match (held.next, next.map(SwarmKey::id)) {
                    (before, after) if before == after => KeyChange::Unchanged,
                    (_, Some(after)) => KeyChange::NextSet(after),
                    (before, None) => before.map_or(KeyChange::Unchanged, KeyChange::NextRemoved),
                })
            }
            Some(false) => {
                let retired = self.retire_current_key(false)?;
                self.set_next_key(next)?;
                Ok(KeyChange::Retired(retired))
            }
            None => Err(KeyError::Unrelated {
                given: current.id(),
                held,
            }),
        }
    }
}
