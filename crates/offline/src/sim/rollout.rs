//! A run of a simulated agent: an environment driven by its fixed controller, optionally
//! switching to a drifted environment at a given step, as the paper's production runs do.

use envdrift_core::data::{Transition, TransitionRef};

use super::controllers::{Controller, Policy};
use super::env::{Env, SimError, SimRng, rng_from_seed};
use super::kinds::{EnvParams, SimEnv};

const MAX_OBS: usize = 3;

/// One step of a [`Rollout`], borrowed from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimStep<'a> {
    /// The step index within the run (0-based), the `t` of the transition file.
    pub t: u64,
    /// Whether this step ran in the drifted environment.
    pub drifted: bool,
    pub transition: TransitionRef<'a>,
    /// The episode's total reward, when this step ended it.
    pub episode_return: Option<f64>,
}

impl SimStep<'_> {
    /// Copies this step into `out`, reusing its buffers.
    pub fn fill(&self, out: &mut Transition) {
        let tr = &self.transition;
        out.obs.clear();
        out.obs.extend_from_slice(tr.obs);
        out.action.clear();
        out.action.extend_from_slice(tr.action);
        out.next_obs.clear();
        out.next_obs.extend_from_slice(tr.next_obs);
        out.reward = tr.reward;
        out.terminated = tr.terminated;
        out.truncated = tr.truncated;
        out.t = Some(self.t);
    }

    pub fn to_transition(&self) -> Transition {
        let mut out = Transition {
            obs: Vec::new(),
            action: Vec::new(),
            reward: 0.0,
            next_obs: Vec::new(),
            terminated: false,
            truncated: false,
            agent: None,
            t: None,
            episode_start: false,
        };
        self.fill(&mut out);
        out
    }
}

/// An agent acting in a simulated environment with the controller designed for the training
/// environment, resetting on `terminated`/`truncated`.
///
/// With a drift at step K, steps `0..K` run in the training environment and step K starts
/// from a reset of the drifted one; the step before it is marked `truncated` (that episode
/// was cut), so no transition ever spans the switch. Everything random comes from one
/// generator seeded with `seed`: the same arguments give the same run, and the steps before
/// the drift equal those of an undrifted run with the same seed.
///
/// [`Rollout::step`] allocates nothing; loadgen runs many of these side by side.
///
/// ```
/// use envdrift_offline::sim::{EnvKind, EnvParams, Rollout};
///
/// let kind = EnvKind::Pendulum;
/// // a production run: the training env, then gravity 10.5 from step 3000
/// let mut run = Rollout::new(&EnvParams::defaults(kind), 7)?
///     .with_drift(3000, &EnvParams::paper_drift(kind))?;
/// for _ in 0..6000 {
///     let step = run.step()?;
///     assert_eq!(step.drifted, step.t >= 3000);
///     assert_eq!(step.transition.obs.len(), 3);
/// }
/// # Ok::<(), envdrift_offline::sim::SimError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Rollout {
    env: SimEnv,
    drift: Option<(u64, SimEnv)>,
    policy: Policy,
    rng: SimRng,
    t: u64,
    drifted: bool,
    needs_reset: bool,
    dim: usize,
    obs: [f64; MAX_OBS],
    next_obs: [f64; MAX_OBS],
    action: [f64; 1],
    episode_return: f64,
}

impl Rollout {
    /// A run of the training environment `train`.
    pub fn new(train: &EnvParams, seed: u64) -> Result<Self, SimError> {
        let env = train.build()?;
        let dim = train.kind().obs_dim().min(MAX_OBS);
        Ok(Self {
            env,
            drift: None,
            policy: Policy::for_params(train)?,
            rng: rng_from_seed(seed),
            t: 0,
            drifted: false,
            needs_reset: true,
            dim,
            obs: [0.0; MAX_OBS],
            next_obs: [0.0; MAX_OBS],
            action: [0.0],
            episode_return: 0.0,
        })
    }

    /// Switches to the environment `drifted` at step `at` (a reset into it).
    pub fn with_drift(mut self, at: u64, drifted: &EnvParams) -> Result<Self, SimError> {
        if drifted.kind() != self.env.kind() {
            return Err(SimError::KindMismatch {
                train: self.env.kind().name(),
                drifted: drifted.kind().name(),
            });
        }
        self.drift = Some((at, drifted.build()?));
        Ok(self)
    }

    /// The index of the next step.
    pub fn t(&self) -> u64 {
        self.t
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Takes one step.
    pub fn step(&mut self) -> Result<SimStep<'_>, SimError> {
        if let Some((at, _)) = &self.drift
            && self.t == *at
            && let Some((_, drifted)) = self.drift.take()
        {
            self.env = drifted;
            self.drifted = true;
            self.needs_reset = true;
        }
        let d = self.dim;
        if self.needs_reset {
            self.env.reset(&mut self.rng);
            self.episode_return = 0.0;
            self.needs_reset = false;
            copy_obs(&mut self.obs[..d], self.env.obs());
        } else {
            self.obs = self.next_obs;
        }
        self.action[0] = self.policy.act(&self.obs[..d]);
        let step = self.env.step(&self.action, &mut self.rng)?;
        copy_obs(&mut self.next_obs[..d], self.env.obs());
        let cut = self.drift.as_ref().is_some_and(|(at, _)| self.t + 1 == *at);
        let truncated = step.truncated || cut;
        self.needs_reset = step.terminated || truncated;
        self.episode_return += step.reward;
        let t = self.t;
        self.t += 1;
        Ok(SimStep {
            t,
            drifted: self.drifted,
            transition: TransitionRef {
                obs: &self.obs[..d],
                action: &self.action,
                reward: step.reward,
                next_obs: &self.next_obs[..d],
                terminated: step.terminated,
                truncated,
            },
            episode_return: self.needs_reset.then_some(self.episode_return),
        })
    }
}

fn copy_obs(dst: &mut [f64], src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s;
    }
}

impl Iterator for Rollout {
    type Item = Result<Transition, SimError>;

    /// Owned transitions, for callers that collect them; endless.
    fn next(&mut self) -> Option<Self::Item> {
        Some(self.step().map(|s| s.to_transition()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::kinds::EnvKind;

    fn run(kind: EnvKind, seed: u64, drift: Option<u64>, n: usize) -> Vec<Transition> {
        let mut r = Rollout::new(&EnvParams::defaults(kind), seed).unwrap();
        if let Some(at) = drift {
            r = r.with_drift(at, &EnvParams::paper_drift(kind)).unwrap();
        }
        r.take(n).collect::<Result<_, _>>().unwrap()
    }

    #[test]
    fn seeded_runs_repeat_and_differ_by_seed() {
        for kind in [EnvKind::Pendulum, EnvKind::MountainCar] {
            let a = run(kind, 11, Some(300), 600);
            assert_eq!(a, run(kind, 11, Some(300), 600));
            assert_ne!(a, run(kind, 12, Some(300), 600));
            assert!(a.iter().enumerate().all(|(i, t)| t.t == Some(i as u64)));
        }
    }

    #[test]
    fn drift_switch_resets_into_the_drifted_env() {
        let kind = EnvKind::Pendulum;
        let base = run(kind, 4, None, 500);
        let prod = run(kind, 4, Some(250), 500);
        // before the switch: the training env, step for step (the last step is cut)
        assert_eq!(base[..249], prod[..249]);
        assert!(prod[249].truncated && !base[249].truncated);
        assert_eq!(base[249].next_obs, prod[249].next_obs);
        // from the switch: a fresh episode, in a different env
        assert_ne!(prod[250].obs, prod[249].next_obs);
        assert_ne!(base[250..], prod[250..]);
        // episodes: resets on truncation at 200 steps before the drift, and 200 steps after it
        assert!(prod[199].truncated && !prod[200].truncated);
        assert!(prod[449].truncated && !prod[448].truncated);
        for w in prod.windows(2) {
            if !w[0].episode_end() {
                assert_eq!(w[0].next_obs, w[1].obs);
            }
        }
    }

    #[test]
    fn drift_changes_the_dynamics_not_the_policy() {
        let mut r = Rollout::new(&EnvParams::defaults(EnvKind::MountainCar), 0)
            .unwrap()
            .with_drift(0, &EnvParams::paper_drift(EnvKind::MountainCar))
            .unwrap();
        let s = r.step().unwrap();
        assert!(s.drifted);
        assert_eq!(
            r.policy(),
            &Policy::for_params(&EnvParams::defaults(EnvKind::MountainCar)).unwrap()
        );
        assert!(
            Rollout::new(&EnvParams::defaults(EnvKind::Pendulum), 0)
                .unwrap()
                .with_drift(5, &EnvParams::defaults(EnvKind::MountainCar))
                .is_err()
        );
    }
}
