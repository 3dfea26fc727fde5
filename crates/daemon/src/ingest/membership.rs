//! This daemon's membership of its fleet on the bus: the Zenoh liveliness token that says it
//! is alive and the subscriber that follows the others' tokens into [`Fleet`]. The fleet's
//! state and the ownership rule are `crate::ingest::fleet`, which knows nothing of Zenoh.

use std::sync::Arc;

use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;

use crate::ingest::bus::BusError;
use crate::ingest::fleet::Fleet;

/// The liveliness key of one member.
pub fn token_key(prefix: &str, fleet: &str, member: &str) -> String {
    format!("{prefix}/fleet/{fleet}/{member}")
}

/// What keeps a daemon in its fleet: its token and its view of the others. Dropping it (or
/// closing the session) leaves the fleet.
pub struct Membership {
    pub fleet: Arc<Fleet>,
    token: LivelinessToken,
    subscriber: Subscriber<()>,
}

impl Membership {
    /// Leaves the fleet now: the others take this daemon's agents over.
    pub async fn leave(self) {
        if let Err(e) = self.token.undeclare().await {
            tracing::warn!(error = %e, "undeclaring the fleet token failed");
        }
        if let Err(e) = self.subscriber.undeclare().await {
            tracing::warn!(error = %e, "undeclaring the fleet subscriber failed");
        }
        tracing::info!(fleet = %self.fleet.name(), member = %self.fleet.me(), "left the fleet");
    }
}

/// Joins `fleet.name` as `fleet.me`: follows the others' tokens (history first), then declares
/// this daemon's own.
pub async fn join(
    session: &zenoh::Session,
    prefix: &str,
    fleet: Arc<Fleet>,
) -> Result<Membership, BusError> {
    let all = token_key(prefix, fleet.name(), "*");
    let f = Arc::clone(&fleet);
    let own_prefix = token_key(prefix, fleet.name(), "");
    let subscriber = session
        .liveliness()
        .declare_subscriber(&all)
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            if let Some(member) = key.strip_prefix(&own_prefix) {
                f.update(member, sample.kind() == SampleKind::Put);
            }
        })
        .await
        .map_err(|e| BusError::Subscribe {
            key: all.clone(),
            message: e.to_string(),
        })?;
    let mine = token_key(prefix, fleet.name(), fleet.me());
    let token = session
        .liveliness()
        .declare_token(&mine)
        .await
        .map_err(|e| BusError::Subscribe {
            key: mine.clone(),
            message: e.to_string(),
        })?;
    tracing::info!(fleet = %fleet.name(), member = %fleet.me(), members = ?fleet.members(), "joined the fleet");
    Ok(Membership {
        fleet,
        token,
        subscriber,
    })
}
