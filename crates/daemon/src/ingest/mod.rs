//! Ingest, the first stage: what comes in over Zenoh until it is a step of an agent this
//! daemon owns. The session and its subscribers (`bus`), the bounded queue between Zenoh's
//! threads and the processing thread (`queue`), which agents a daemon watches (`shard`) and,
//! in a fleet, owns (`fleet`, `membership`), and the join of state, action and next state
//! into a transition (`join`), which the engine runs per agent.

pub mod bus;
pub mod fleet;
pub mod join;
pub mod membership;
pub mod queue;
pub mod shard;
