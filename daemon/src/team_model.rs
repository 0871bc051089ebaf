//! One model per team: embeddings of different models cannot be paired (their features mean
//! different things, so f_pose would return confident nonsense). This robot's model is the
//! model id of its own latest embedding; a peer whose latest embedding names another model is
//! reported (`inference.model_mismatch` in `status`) and never handed to the pose worker.
//!
//! Invariant: the worker never holds an embedding of a peer whose latest model differs from
//! this robot's: a peer turning to another model, and this robot turning to another model,
//! both tell the caller which peers' held embeddings to forget, before anything else is
//! submitted.

use std::collections::BTreeMap;

use covis_contract::api::ModelMismatch;
use covis_protocol::ModelId;

/// The model ids of this robot and of each peer heard from.
#[derive(Debug, Default)]
pub struct TeamModel {
    own: Option<ModelId>,
    peers: BTreeMap<u32, ModelId>,
    other_model_embeddings: u64,
}

/// What to do with a peer's embedding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum PeerVerdict {
    /// Same model as this robot's (or this robot has published nothing yet): pair it.
    Pair,
    /// Another model: drop it; `forget` when the worker may still hold an earlier embedding
    /// of this peer (the peer just turned to another model).
    Refuse {
        /// Forget the peer's held embedding.
        forget: bool,
    },
}

impl TeamModel {
    /// This robot's own embedding is of `model`: the peers whose held embeddings are now of
    /// another model (to forget before the own embedding is submitted).
    #[must_use]
    pub fn own(&mut self, model: ModelId) -> Vec<u32> {
        if self.own == Some(model) {
            return Vec::new();
        }
        self.own = Some(model);
        self.peers
            .iter()
            .filter(|(_, m)| **m != model)
            .map(|(p, _)| *p)
            .collect()
    }

    /// A peer's embedding of `model`.
    pub fn peer(&mut self, peer: u32, model: ModelId) -> PeerVerdict {
        let previous = self.peers.insert(peer, model);
        match self.own {
            Some(own) if own != model => {
                self.other_model_embeddings += 1;
                PeerVerdict::Refuse {
                    forget: previous != Some(model),
                }
            }
            _ => PeerVerdict::Pair,
        }
    }

    /// A peer is gone.
    pub fn remove(&mut self, peer: u32) {
        self.peers.remove(&peer);
    }

    /// This robot's model id.
    pub fn own_model(&self) -> Option<ModelId> {
        self.own
    }

    /// Peer embeddings refused for naming another model.
    pub fn other_model_embeddings(&self) -> u64 {
        self.other_model_embeddings
    }

    /// The peers whose latest embedding is of another model.
    pub fn mismatches(&self) -> Vec<ModelMismatch> {
        let Some(own) = self.own else {
            return Vec::new();
        };
        self.peers
            .iter()
            .filter(|(_, m)| **m != own)
            .map(|(p, m)| ModelMismatch {
                peer: *p,
                model_id: m.as_str().to_owned(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> ModelId {
        ModelId::new(s).unwrap()
    }

    #[test]
    fn peers_of_another_model_are_refused_counted_and_reported() {
        let mut t = TeamModel::default();
        assert!(t.own(id("a")).is_empty());
        assert_eq!(t.peer(2, id("a")), PeerVerdict::Pair);
        assert_eq!(t.peer(3, id("b")), PeerVerdict::Refuse { forget: true });
        assert_eq!(t.peer(3, id("b")), PeerVerdict::Refuse { forget: false });
        assert_eq!(t.other_model_embeddings(), 2);
        let m = t.mismatches();
        assert_eq!(m.len(), 1);
        assert_eq!((m[0].peer, m[0].model_id.as_str()), (3, "b"));
        // Peer 2 turns to another model: its held embedding is forgotten.
        assert_eq!(t.peer(2, id("c")), PeerVerdict::Refuse { forget: true });
        // And back: paired again.
        assert_eq!(t.peer(2, id("a")), PeerVerdict::Pair);
        t.remove(3);
        assert!(t.mismatches().is_empty());
    }

    #[test]
    fn a_change_of_own_model_forgets_the_peers_of_the_old_one() {
        let mut t = TeamModel::default();
        // Before any own embedding, nothing can be judged: peers are held.
        assert_eq!(t.peer(2, id("a")), PeerVerdict::Pair);
        assert_eq!(t.peer(3, id("b")), PeerVerdict::Pair);
        assert!(t.mismatches().is_empty());
        assert_eq!(t.own(id("b")), vec![2]);
        assert_eq!(t.own(id("b")), Vec::<u32>::new());
        assert_eq!(t.own_model(), Some(id("b")));
        assert_eq!(t.mismatches()[0].peer, 2);
        assert_eq!(t.own(id("a")), vec![3]);
    }
}
