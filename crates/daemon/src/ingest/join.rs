//! Joins one agent's state and action messages into transitions: state `t`, action `t` and
//! state `t + 1` make the transition `t`. Action and next state may arrive in either order;
//! buffering is bounded (the current state and its action, one state waiting for that action,
//! one action that came before its state). What breaks the rules is reported by reason and
//! never panics. Buffers are reused, so joining allocates nothing per step.

use envdrift_core::data::TransitionRef;
use envdrift_core::wire::{ActionMsg, Reason, Sink, StateMsg, StepMeta};

#[derive(Debug, Clone, Copy)]
struct Current {
    t: u64,
    /// The transition into this state ended the episode: no action is expected for it.
    ended: bool,
    /// This state began the episode (its transition is the episode's first).
    first: bool,
}

/// State `current.t + 1`, waiting for action `current.t`; its observation is in `next_obs`.
#[derive(Debug, Clone, Copy)]
struct Pending {
    reward: f64,
    terminated: bool,
    truncated: bool,
}

#[derive(Debug, Default)]
pub struct Joiner {
    current: Option<Current>,
    obs: Vec<f64>,
    action: Vec<f64>,
    has_action: bool,
    pending: Option<Pending>,
    next_obs: Vec<f64>,
    /// An action for a state that has not arrived yet, and its `t`.
    early: Option<u64>,
    early_action: Vec<f64>,
}

impl Joiner {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets everything buffered (a reset of the agent).
    pub fn clear(&mut self) {
        self.current = None;
        self.has_action = false;
        self.pending = None;
        self.early = None;
    }

    pub fn on_state(&mut self, msg: &StateMsg, sink: &mut impl Sink) {
        let Some(cur) = self.current else {
            return self.start(msg, sink);
        };
        if msg.episode_start || (cur.ended && self.pending.is_none()) {
            // A new episode (after a terminal state even when the publisher did not say so).
            return self.start(msg, sink);
        }
        if msg.obs.len() != self.obs.len() {
            return sink.reject(
                Reason::WrongDimension,
                &format_args!(
                    "state t={} has {} obs values, the previous state {}",
                    msg.t,
                    msg.obs.len(),
                    self.obs.len()
                ),
            );
        }
        if let Some(p) = self.pending {
            let waiting = cur.t.saturating_add(1);
            if msg.t <= waiting {
                return sink.reject(
                    if msg.t == waiting || msg.t == cur.t {
                        Reason::DuplicateT
                    } else {
                        Reason::OutOfOrderT
                    },
                    &format_args!("state t={} while holding t={waiting}", msg.t),
                );
            }
            // The pending state never got its action: skip that step and move on.
            sink.reject(
                Reason::MissingAction,
                &format_args!("no action for t={} before state t={}", cur.t, msg.t),
            );
            self.advance(waiting, p, sink);
            return self.on_state(msg, sink);
        }
        if msg.t <= cur.t {
            return sink.reject(
                if msg.t == cur.t {
                    Reason::DuplicateT
                } else {
                    Reason::OutOfOrderT
                },
                &format_args!("state t={} while holding t={}", msg.t, cur.t),
            );
        }
        if msg.t != cur.t.saturating_add(1) {
            sink.reject(
                Reason::Gap,
                &format_args!("state t={} after t={}", msg.t, cur.t),
            );
            return self.start(msg, sink);
        }
        let p = Pending {
            reward: msg.reward.unwrap_or(0.0),
            terminated: msg.terminated,
            truncated: msg.truncated,
        };
        self.next_obs.clear();
        self.next_obs.extend_from_slice(&msg.obs);
        if self.has_action {
            self.emit(cur.t, p, sink);
            self.advance(msg.t, p, sink);
        } else {
            self.pending = Some(p);
        }
    }

    pub fn on_action(&mut self, msg: &ActionMsg, sink: &mut impl Sink) {
        let Some(cur) = self.current else {
            return self.store_early(msg, sink);
        };
        if msg.t < cur.t {
            return sink.reject(
                Reason::OutOfOrderT,
                &format_args!("action t={} while holding state t={}", msg.t, cur.t),
            );
        }
        if msg.t > cur.t {
            return self.store_early(msg, sink);
        }
        if cur.ended {
            return sink.reject(
                Reason::OrphanAction,
                &format_args!("action t={} for a state that ended the episode", msg.t),
            );
        }
        if self.has_action {
            return sink.reject(Reason::DuplicateT, &format_args!("action t={}", msg.t));
        }
        self.action.clear();
        self.action.extend_from_slice(&msg.action);
        self.has_action = true;
        if let Some(p) = self.pending {
            self.emit(cur.t, p, sink);
            self.advance(cur.t.saturating_add(1), p, sink);
        }
    }

    /// Starts joining afresh from this state (no transition into it).
    fn start(&mut self, msg: &StateMsg, sink: &mut impl Sink) {
        if self.pending.take().is_some() {
            sink.reject(
                Reason::MissingAction,
                &format_args!("a state waited for its action when t={} arrived", msg.t),
            );
        }
        self.current = Some(Current {
            t: msg.t,
            ended: false,
            first: true,
        });
        self.obs.clear();
        self.obs.extend_from_slice(&msg.obs);
        self.has_action = false;
        self.take_early(msg.t, sink);
    }

    fn emit(&self, t: u64, p: Pending, sink: &mut impl Sink) {
        let first = self.current.is_some_and(|c| c.first);
        sink.transition(
            &TransitionRef {
                obs: &self.obs,
                action: &self.action,
                reward: p.reward,
                next_obs: &self.next_obs,
                terminated: p.terminated,
                truncated: p.truncated,
            },
            StepMeta {
                t: Some(t),
                episode_start: first,
            },
        );
    }

    /// The state in `next_obs` (step `t`) becomes the current one.
    fn advance(&mut self, t: u64, p: Pending, sink: &mut impl Sink) {
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        self.current = Some(Current {
            t,
            ended: p.terminated || p.truncated,
            first: false,
        });
        self.pending = None;
        self.has_action = false;
        self.take_early(t, sink);
    }

    /// Uses the early action if it belongs to state `t`; drops it if it is older.
    fn take_early(&mut self, t: u64, sink: &mut impl Sink) {
        match self.early {
            Some(e) if e == t => {
                std::mem::swap(&mut self.action, &mut self.early_action);
                self.has_action = true;
                self.early = None;
            }
            Some(e) if e < t => {
                sink.reject(
                    Reason::OrphanAction,
                    &format_args!("action t={e}: its state never came (now at t={t})"),
                );
                self.early = None;
            }
            _ => {}
        }
    }

    fn store_early(&mut self, msg: &ActionMsg, sink: &mut impl Sink) {
        match self.early {
            Some(e) if e == msg.t => {
                return sink.reject(Reason::DuplicateT, &format_args!("action t={e}"));
            }
            Some(e) => sink.reject(
                Reason::OrphanAction,
                &format_args!("action t={e}: replaced by action t={}", msg.t),
            ),
            None => {}
        }
        self.early = Some(msg.t);
        self.early_action.clear();
        self.early_action.extend_from_slice(&msg.action);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// (t, obs, action[0], reward, next_obs, terminated)
    type Joined = (u64, Vec<f64>, f64, f64, Vec<f64>, bool);

    #[derive(Default)]
    struct Rec {
        out: Vec<Joined>,
        rejects: Vec<Reason>,
    }

    impl Sink for Rec {
        fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) {
            self.out.push((
                meta.t.unwrap(),
                tr.obs.to_vec(),
                tr.action[0],
                tr.reward,
                tr.next_obs.to_vec(),
                tr.terminated,
            ));
        }
        fn reject(&mut self, reason: Reason, _detail: &dyn std::fmt::Display) {
            self.rejects.push(reason);
        }
    }

    fn st(t: u64, x: f64) -> StateMsg<'static> {
        StateMsg {
            t,
            obs: vec![x].into(),
            reward: Some(-x),
            terminated: false,
            truncated: false,
            episode_start: false,
        }
    }

    fn start(t: u64, x: f64) -> StateMsg<'static> {
        StateMsg {
            episode_start: true,
            reward: None,
            ..st(t, x)
        }
    }

    fn act(t: u64, a: f64) -> ActionMsg<'static> {
        ActionMsg {
            t,
            action: vec![a].into(),
        }
    }

    enum M {
        S(StateMsg<'static>),
        A(ActionMsg<'static>),
    }

    fn run(msgs: Vec<M>) -> Rec {
        let mut j = Joiner::new();
        let mut r = Rec::default();
        for m in msgs {
            match m {
                M::S(s) => j.on_state(&s, &mut r),
                M::A(a) => j.on_action(&a, &mut r),
            }
        }
        r
    }

    #[test]
    fn joins_in_order() {
        let r = run(vec![
            M::S(start(0, 0.0)),
            M::A(act(0, 10.0)),
            M::S(st(1, 1.0)),
            M::A(act(1, 11.0)),
            M::S(st(2, 2.0)),
        ]);
        assert!(r.rejects.is_empty(), "{:?}", r.rejects);
        assert_eq!(r.out.len(), 2);
        assert_eq!(r.out[0], (0, vec![0.0], 10.0, -1.0, vec![1.0], false));
        assert_eq!(r.out[1], (1, vec![1.0], 11.0, -2.0, vec![2.0], false));
    }

    #[test]
    fn joins_when_the_next_state_beats_the_action() {
        let r = run(vec![
            M::S(start(0, 0.0)),
            M::S(st(1, 1.0)),
            M::A(act(1, 11.0)),
            M::A(act(0, 10.0)),
            M::S(st(2, 2.0)),
        ]);
        assert!(r.rejects.is_empty(), "{:?}", r.rejects);
        assert_eq!(r.out.len(), 2);
        assert_eq!(r.out[0], (0, vec![0.0], 10.0, -1.0, vec![1.0], false));
        assert_eq!(r.out[1], (1, vec![1.0], 11.0, -2.0, vec![2.0], false));
    }

    #[test]
    fn action_before_its_state() {
        let r = run(vec![
            M::A(act(0, 10.0)),
            M::S(start(0, 0.0)),
            M::A(act(1, 11.0)),
            M::S(st(1, 1.0)),
            M::S(st(2, 2.0)),
        ]);
        assert!(r.rejects.is_empty(), "{:?}", r.rejects);
        assert_eq!(r.out.len(), 2);
    }

    #[test]
    fn episode_boundaries() {
        let mut end = st(1, 1.0);
        end.terminated = true;
        let r = run(vec![
            M::S(start(0, 0.0)),
            M::A(act(0, 10.0)),
            M::S(end),
            M::A(act(1, 99.0)), // no action is taken in a terminal state
            M::S(start(0, 5.0)),
            M::A(act(0, 20.0)),
            M::S(st(1, 6.0)),
        ]);
        assert_eq!(r.rejects, vec![Reason::OrphanAction]);
        assert_eq!(r.out.len(), 2);
        assert!(r.out[0].5);
        assert_eq!(r.out[1], (0, vec![5.0], 20.0, -6.0, vec![6.0], false));
    }

    #[test]
    fn duplicates_out_of_order_gaps_and_missing_actions() {
        let r = run(vec![
            M::S(start(0, 0.0)),
            M::S(start(0, 0.0)), // a repeated start is just a new start
            M::A(act(0, 10.0)),
            M::A(act(0, 10.0)),
            M::S(st(1, 1.0)),
            M::S(st(1, 1.0)),
            M::S(st(0, 1.0)),
            M::A(act(0, 1.0)),
            M::S(st(5, 5.0)), // gap: restart at 5
            M::S(st(6, 6.0)), // waits for action 5
            M::S(st(7, 7.0)), // action 5 never came
            M::A(act(7, 17.0)),
            M::S(st(8, 8.0)),
        ]);
        assert_eq!(
            r.rejects,
            vec![
                Reason::DuplicateT,
                Reason::DuplicateT,
                Reason::OutOfOrderT,
                Reason::OutOfOrderT,
                Reason::Gap,
                Reason::MissingAction,
                Reason::MissingAction,
            ]
        );
        // 0 -> 1; 5 -> 6 and 6 -> 7 have no action; 7 -> 8 has.
        let ts: Vec<u64> = r.out.iter().map(|o| o.0).collect();
        assert_eq!(ts, vec![0, 7]);
    }

    #[test]
    fn wrong_dimension_changes_nothing() {
        let mut wide = st(1, 1.0);
        wide.obs.to_mut().push(2.0);
        let r = run(vec![
            M::S(start(0, 0.0)),
            M::A(act(0, 10.0)),
            M::S(wide),
            M::S(st(1, 1.0)),
        ]);
        assert_eq!(r.rejects, vec![Reason::WrongDimension]);
        assert_eq!(r.out.len(), 1);
    }

    #[test]
    fn an_early_action_replaced_or_overtaken_is_an_orphan() {
        let r = run(vec![
            M::A(act(3, 1.0)),
            M::A(act(4, 1.0)),
            M::S(start(7, 0.0)),
        ]);
        assert_eq!(r.rejects, vec![Reason::OrphanAction, Reason::OrphanAction]);
    }

    proptest! {
        /// Any interleaving of a clean stream where each action may swap places with the state
        /// that follows it gives every transition exactly once, in order.
        #[test]
        fn either_order_gives_every_transition(swaps in proptest::collection::vec(any::<bool>(), 1..60)) {
            let n = swaps.len() as u64;
            let mut msgs = vec![M::S(start(0, 0.0))];
            for (t, swap) in swaps.iter().enumerate() {
                let t = t as u64;
                let (a, s) = (M::A(act(t, t as f64)), M::S(st(t + 1, (t + 1) as f64)));
                if *swap { msgs.push(s); msgs.push(a); } else { msgs.push(a); msgs.push(s); }
            }
            let r = run(msgs);
            prop_assert!(r.rejects.is_empty(), "{:?}", r.rejects);
            let ts: Vec<u64> = r.out.iter().map(|o| o.0).collect();
            prop_assert_eq!(ts, (0..n).collect::<Vec<_>>());
            for o in &r.out {
                prop_assert_eq!(o.2, o.0 as f64);
                prop_assert_eq!(&o.4, &vec![(o.0 + 1) as f64]);
            }
        }

        /// Arbitrary garbage never panics and never yields more transitions than states.
        #[test]
        fn arbitrary_messages_never_panic(ops in proptest::collection::vec((any::<bool>(), 0u64..12, any::<bool>(), 1usize..3), 0..80)) {
            let mut j = Joiner::new();
            let mut r = Rec::default();
            let mut states = 0;
            for (is_state, t, flag, dim) in ops {
                if is_state {
                    states += 1;
                    let mut s = st(t, t as f64);
                    s.obs = vec![0.0; dim].into();
                    s.episode_start = flag && t % 3 == 0;
                    s.terminated = flag && t % 3 == 1;
                    j.on_state(&s, &mut r);
                } else {
                    j.on_action(&act(t, 0.0), &mut r);
                }
            }
            prop_assert!(r.out.len() <= states);
        }
    }
}
