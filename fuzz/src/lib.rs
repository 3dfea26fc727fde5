//! What the fuzz targets share: a sink that keeps what a step decoder emits, and the checks
//! every emitted step must pass whichever encoding carried it.

use envdrift::data::{Transition, TransitionRef};
use envdrift::wire::{Reason, Sink, StepMeta, StepMsg, check_step, decode_json_steps, encode_json};

/// The steps and rejections of one decode, in order.
#[derive(Debug, Default, PartialEq)]
pub struct Collect {
    pub steps: Vec<Transition>,
    pub rejected: Vec<Reason>,
}

impl Sink for Collect {
    fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) {
        self.steps.push(Transition {
            obs: tr.obs.to_vec(),
            action: tr.action.to_vec(),
            reward: tr.reward,
            next_obs: tr.next_obs.to_vec(),
            terminated: tr.terminated,
            truncated: tr.truncated,
            agent: None,
            t: meta.t,
            episode_start: meta.episode_start,
        });
    }
    fn reject(&mut self, reason: Reason, _detail: &dyn std::fmt::Display) {
        self.rejected.push(reason);
    }
}

/// The wire's promise for an emitted step (`check_step`): no empty vector, `next_obs` as
/// long as `obs`, every value finite.
pub fn assert_valid_step(s: &Transition) {
    assert!(
        check_step(&s.as_ref()).is_ok(),
        "emitted a step the wire check refuses: {s:?}"
    );
    assert!(!s.obs.is_empty() && !s.action.is_empty());
    assert_eq!(s.obs.len(), s.next_obs.len());
    assert!(
        s.obs
            .iter()
            .chain(&s.action)
            .chain(&s.next_obs)
            .chain(std::iter::once(&s.reward))
            .all(|x| x.is_finite())
    );
}

/// Bit-exact equality (PartialEq on f64 equates 0.0 and -0.0).
pub fn same_bits(a: &[Transition], b: &[Transition]) -> bool {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            bits(&x.obs) == bits(&y.obs)
                && bits(&x.action) == bits(&y.action)
                && bits(&x.next_obs) == bits(&y.next_obs)
                && x.reward.to_bits() == y.reward.to_bits()
                && (x.terminated, x.truncated, x.t, x.episode_start)
                    == (y.terminated, y.truncated, y.t, y.episode_start)
        })
}

/// Steps as one JSON `step` array, decoded again: the same steps, nothing rejected.
pub fn assert_json_round_trip(steps: &[Transition]) {
    let msgs: Vec<StepMsg> = steps
        .iter()
        .map(|s| StepMsg::new(s.t, &s.as_ref()).starting(s.episode_start))
        .collect();
    let bytes = encode_json(&msgs);
    let mut back = Collect::default();
    decode_json_steps(&bytes, &mut back);
    assert!(
        back.rejected.is_empty(),
        "re-encoded steps rejected: {:?}",
        back.rejected
    );
    assert!(
        same_bits(&back.steps, steps),
        "JSON round trip changed the steps"
    );
}
