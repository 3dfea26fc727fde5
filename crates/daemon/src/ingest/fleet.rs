//! A fleet: daemons that divide one key space's agents among themselves, built only from
//! Zenoh's own primitives. Each member declares a liveliness token
//! `<prefix>/fleet/<name>/<member>`; every member follows the tokens (with history, so it
//! starts from the current set) and owns the agents that rendezvous hashing over the live set
//! gives it ([`crate::ingest::shard::owner`]). A member that dies loses its token when its session
//! ends (at once for a killed process, whose TCP link closes; after Zenoh's lease for a lost
//! machine), and its agents fall to the others; when it returns they move back. No consensus
//! of our own: every member computes the same owner from the same set, and while the views
//! differ (the time a liveliness event takes to propagate) an agent may briefly be scored by
//! two members or by none. See docs/operations.md, "A fleet".
//!
//! Each member still receives the whole key space from the router and drops what another
//! member owns in the subscriber callback, before it is queued: processing splits, traffic
//! does not. Static sharding (`bus.subscribe` or the monitors' patterns) splits traffic too.

use std::sync::RwLock;
use std::sync::atomic::{AtomicU64, Ordering};

use prometheus_client::metrics::gauge::Gauge;

use crate::ingest::shard;

/// The live members as this daemon sees them.
#[derive(Debug)]
pub struct Fleet {
    name: String,
    me: String,
    members: RwLock<Vec<String>>,
    /// Bumped on every change of `members`, so readers notice a change with one atomic load.
    epoch: AtomicU64,
    gauge: Gauge,
}

impl Fleet {
    /// A fleet of which only `me` is known yet.
    pub fn new(name: &str, me: &str, gauge: Gauge) -> Self {
        gauge.set(1);
        Self {
            name: name.to_string(),
            me: me.to_string(),
            members: RwLock::new(vec![me.to_string()]),
            epoch: AtomicU64::new(0),
            gauge,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn me(&self) -> &str {
        &self.me
    }

    /// Whether this daemon owns `agent` now.
    pub fn owns(&self, agent: &str) -> bool {
        let members = self.members.read().unwrap_or_else(|p| p.into_inner());
        shard::owner(agent, &members) == Some(self.me.as_str())
    }

    /// The member that owns `agent` now.
    pub fn owner(&self, agent: &str) -> Option<String> {
        let members = self.members.read().unwrap_or_else(|p| p.into_inner());
        shard::owner(agent, &members).map(str::to_string)
    }

    pub fn members(&self) -> Vec<String> {
        self.members
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    pub fn epoch(&self) -> u64 {
        self.epoch.load(Ordering::Acquire)
    }

    /// A member's token appeared (`live`) or went away. This daemon never leaves its own view.
    pub fn update(&self, member: &str, live: bool) {
        if member == self.me {
            return;
        }
        let mut members = self.members.write().unwrap_or_else(|p| p.into_inner());
        let at = members.binary_search_by(|m| m.as_str().cmp(member));
        let changed = match (at, live) {
            (Err(i), true) => {
                members.insert(i, member.to_string());
                true
            }
            (Ok(i), false) => {
                members.remove(i);
                true
            }
            _ => false,
        };
        if changed {
            self.gauge.set(members.len() as i64);
            self.epoch.fetch_add(1, Ordering::AcqRel);
            tracing::info!(fleet = %self.name, member, live, members = ?*members, "fleet membership changed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn membership_changes_move_ownership_and_bump_the_epoch() {
        let f = Fleet::new("f", "b", Gauge::default());
        assert!((0..50).all(|i| f.owns(&format!("agent-{i}"))));
        f.update("a", true);
        f.update("c", true);
        f.update("c", true);
        assert_eq!(f.members(), ["a", "b", "c"]);
        assert_eq!(f.epoch(), 2);
        let mine = (0..300).filter(|i| f.owns(&format!("agent-{i}"))).count();
        assert!((60..140).contains(&mine), "{mine}");
        // Leaving: only the leaver's agents move.
        let before: Vec<Option<String>> =
            (0..300).map(|i| f.owner(&format!("agent-{i}"))).collect();
        f.update("c", false);
        for (i, b) in before.iter().enumerate() {
            let now = f.owner(&format!("agent-{i}"));
            if b.as_deref() != Some("c") {
                assert_eq!(&now, b);
            }
        }
        // Its own token going (a glitch) never removes this daemon from its view.
        f.update("b", false);
        assert_eq!(f.members(), ["a", "b"]);
        assert_eq!(f.epoch(), 3);
    }
}
