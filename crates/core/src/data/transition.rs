use serde::{Deserialize, Serialize};

/// One step of an agent, named as gymnasium names it: in state `obs` the agent took `action`,
/// received `reward` and the environment moved to `next_obs`.
///
/// `terminated`/`truncated` mark the last transition of an episode; the next transition starts
/// from a state after `reset()`, so no transition is ever formed across that boundary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transition {
    pub obs: Vec<f64>,
    pub action: Vec<f64>,
    pub reward: f64,
    pub next_obs: Vec<f64>,
    #[serde(default)]
    pub terminated: bool,
    #[serde(default)]
    pub truncated: bool,
    /// Which agent produced it, when a file mixes agents.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<String>,
    /// The step index of `obs` within the agent's run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<u64>,
    /// This step begins an episode (`obs` is a state just after `reset()`). On the wire it is
    /// what lets a restarted publisher count `t` from 0 again; in a file it is optional.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub episode_start: bool,
}

/// A borrowed view of a transition: the hot path scores these without copying or allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionRef<'a> {
    pub obs: &'a [f64],
    pub action: &'a [f64],
    pub reward: f64,
    pub next_obs: &'a [f64],
    pub terminated: bool,
    pub truncated: bool,
}

impl Transition {
    pub fn as_ref(&self) -> TransitionRef<'_> {
        TransitionRef {
            obs: &self.obs,
            action: &self.action,
            reward: self.reward,
            next_obs: &self.next_obs,
            terminated: self.terminated,
            truncated: self.truncated,
        }
    }

    /// Whether this transition ends an episode (the next one starts after a reset).
    pub fn episode_end(&self) -> bool {
        self.terminated || self.truncated
    }
}

impl TransitionRef<'_> {
    /// The first non-finite value, by field name and index, if any.
    pub fn first_non_finite(&self) -> Option<(&'static str, usize)> {
        if !self.reward.is_finite() {
            return Some(("reward", 0));
        }
        for (name, v) in [
            ("obs", self.obs),
            ("action", self.action),
            ("next_obs", self.next_obs),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Some((name, i));
            }
        }
        None
    }
}
