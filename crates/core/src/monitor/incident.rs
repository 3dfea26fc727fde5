//! Drift incidents: one per drift rather than one per detection. A detector that keeps firing
//! while a drift lasts (Prob CUSUM re-seeds after every alarm; the demo's single drift gave 152
//! alarms) is one thing for an operator to act on, as Prometheus Alertmanager, PagerDuty and
//! MLRun group alerts: it opens, it is still firing, it resolves.
//!
//! [`IncidentTracker`] is that state machine for one agent and monitor, fed the
//! [`StepOutcome`] of every step. It is pure (no clock, no I/O): the daemon stamps times, ids
//! and names on what it reports, and `replay` can run it over a recording.
//!
//! The rule, exactly:
//! - the first alarm while none is open opens an incident (its step and score are the
//!   incident's first);
//! - every further alarm while it is open is counted into it (count, last step and score, peak
//!   score); it is not a new incident;
//! - it resolves at the end of a *span*: `resolve_after` consecutive scored steps with no
//!   detection on the drift's side (an alarm, or one held back by the alarm holdoff) and whose
//!   normalised scores average within `resolve_band` of the reference mean (|mean| <= band, the
//!   scores being in reference standard deviations). A detection ends the span and a new one
//!   starts at the next step; a span that completes with its mean outside the band is followed
//!   by a new one. Steps without a score (a monitor warming up) neither count nor break it.
//!   So the incident resolves between `resolve_after` and `2 * resolve_after - 1` scored steps
//!   after the scores are back to the reference's level for good;
//! - or it is resolved from outside ([`IncidentTracker::resolve`]: an operator, or the agent
//!   gone), whatever its span.
//!
//! A span's mean rather than each step's score, because GPAction's errors are heavy-tailed: on
//! the reference run itself single steps lie far outside any narrow band now and then, while
//! the mean of a few hundred sits near 0 (`docs/operations.md`, "Incidents", has the measured
//! figures behind the defaults).

use serde::{Deserialize, Serialize};

use super::StepOutcome;

/// The longest `resolve_after` accepted: about a day of steps at 10 Hz.
pub const MAX_RESOLVE_AFTER: u64 = 1_000_000;

/// The widest `resolve_band` accepted, in reference standard deviations: wider is no test.
pub const MAX_RESOLVE_BAND: f64 = 100.0;

/// When an open incident resolves by itself (see the module's rule).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IncidentPolicy {
    /// Scored steps in a span.
    pub resolve_after: u64,
    /// How far from the reference mean a span's mean normalised score may lie, in reference
    /// standard deviations.
    pub resolve_band: f64,
}

impl Default for IncidentPolicy {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why a policy cannot run.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("resolve_after must be between 1 and {MAX_RESOLVE_AFTER} steps, got {0}")]
    ResolveAfter(u64),
    #[error("resolve_band must be a number above 0 and at most {MAX_RESOLVE_BAND}, got {0}")]
    ResolveBand(f64),
}

impl IncidentPolicy {
    /// 500 steps within half a reference standard deviation. With the demo's Pendulum
    /// GPAction model, 500-step means of undrifted runs lay between -0.016 and +0.31 and those
    /// of the drifted run between 0.61 and 3.6; 250-step means of the drifted run fell as low
    /// as 0.03, inside any useful band (`bench/incident_spans/incident_spans.sh`; `docs/operations.md`,
    /// "Incidents").
    pub const DEFAULT: IncidentPolicy = IncidentPolicy {
        resolve_after: 500,
        resolve_band: 0.5,
    };

    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.resolve_after == 0 || self.resolve_after > MAX_RESOLVE_AFTER {
            return Err(PolicyError::ResolveAfter(self.resolve_after));
        }
        if !(self.resolve_band > 0.0 && self.resolve_band <= MAX_RESOLVE_BAND) {
            return Err(PolicyError::ResolveBand(self.resolve_band));
        }
        Ok(())
    }
}

/// An open incident, as the tracker counts it. Steps are the pipeline's (`StepOutcome::step`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenIncident {
    pub first_step: u64,
    pub first_score: f64,
    /// Alarms counted into it, the first included.
    pub count: u64,
    pub last_step: u64,
    pub last_score: f64,
    /// The alarm score farthest from the reference mean.
    pub peak_score: f64,
    /// Steps observed since it opened, the first alarm's included: its duration in steps.
    pub steps: u64,
}

impl OpenIncident {
    fn opened(step: u64, score: f64) -> Self {
        Self {
            first_step: step,
            first_score: score,
            count: 1,
            last_step: step,
            last_score: score,
            peak_score: score,
            steps: 1,
        }
    }

    fn count(&mut self, step: u64, score: f64) {
        self.count += 1;
        self.last_step = step;
        self.last_score = score;
        if score.abs() > self.peak_score.abs() {
            self.peak_score = score;
        }
    }
}

/// What one step did to the incident.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IncidentChange {
    /// This step's alarm opened an incident.
    Opened(OpenIncident),
    /// This step's alarm was counted into the open incident.
    Counted(OpenIncident),
    /// This step completed a span: the incident is over (as it stood at the end).
    Resolved(OpenIncident),
}

/// The running span: scored steps since the last detection (or the last span) and their sum.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Span {
    steps: u64,
    sum: f64,
}

/// The incident state of one agent and monitor.
#[derive(Debug, Clone, PartialEq)]
pub struct IncidentTracker {
    policy: IncidentPolicy,
    open: Option<OpenIncident>,
    span: Span,
}

impl IncidentTracker {
    pub fn new(policy: IncidentPolicy) -> Self {
        Self {
            policy,
            open: None,
            span: Span::default(),
        }
    }

    pub fn policy(&self) -> IncidentPolicy {
        self.policy
    }

    /// The open incident, if any.
    pub fn open(&self) -> Option<&OpenIncident> {
        self.open.as_ref()
    }

    pub fn is_open(&self) -> bool {
        self.open.is_some()
    }

    /// Takes one step's outcome. Allocates nothing; with no incident open and no alarm it is
    /// one branch.
    pub fn observe(&mut self, o: &StepOutcome) -> Option<IncidentChange> {
        let Some(open) = self.open.as_mut() else {
            if o.alarm {
                let inc = OpenIncident::opened(o.step, o.score.unwrap_or(f64::NAN));
                self.open = Some(inc);
                self.span = Span::default();
                return Some(IncidentChange::Opened(inc));
            }
            return None;
        };
        open.steps += 1;
        if o.alarm {
            open.count(o.step, o.score.unwrap_or(f64::NAN));
            self.span = Span::default();
            return Some(IncidentChange::Counted(*open));
        }
        if o.held {
            self.span = Span::default();
            return None;
        }
        let z = o.score?;
        self.span.steps += 1;
        self.span.sum += z;
        if self.span.steps < self.policy.resolve_after {
            return None;
        }
        let mean = self.span.sum / self.span.steps as f64;
        self.span = Span::default();
        if mean.abs() <= self.policy.resolve_band {
            return self.open.take().map(IncidentChange::Resolved);
        }
        None
    }

    /// Ends the open incident from outside (an operator, the agent gone); `None` if none is.
    pub fn resolve(&mut self) -> Option<OpenIncident> {
        self.span = Span::default();
        self.open.take()
    }

    /// Carries an open incident over (after a restart, or into a monitor's new pipelines);
    /// its span starts afresh.
    pub fn restore(&mut self, open: OpenIncident) {
        self.open = Some(open);
        self.span = Span::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn outcome(step: u64, score: Option<f64>, alarm: bool, held: bool) -> StepOutcome {
        StepOutcome {
            step,
            raw: score,
            score,
            alarm,
            suppressed: false,
            held,
        }
    }

    fn policy(n: u64, band: f64) -> IncidentPolicy {
        IncidentPolicy {
            resolve_after: n,
            resolve_band: band,
        }
    }

    #[test]
    fn one_drift_is_one_incident_with_its_alarms_counted() {
        let mut t = IncidentTracker::new(policy(10, 0.5));
        assert_eq!(t.observe(&outcome(0, Some(0.1), false, false)), None);
        let Some(IncidentChange::Opened(o)) = t.observe(&outcome(1, Some(3.0), true, false)) else {
            panic!("not opened");
        };
        assert_eq!((o.first_step, o.count, o.steps), (1, 1, 1));
        for s in 2..40 {
            let alarm = s % 5 == 0;
            let change = t.observe(&outcome(
                s,
                Some(if alarm { -4.0 } else { 2.0 }),
                alarm,
                false,
            ));
            assert_eq!(
                matches!(change, Some(IncidentChange::Counted(_))),
                alarm,
                "{s}"
            );
        }
        let o = *t.open().unwrap();
        assert_eq!((o.count, o.last_step, o.last_score), (8, 35, -4.0));
        assert_eq!((o.peak_score, o.first_score, o.steps), (-4.0, 3.0, 39));
        // Back to the reference: the span after the last alarm (steps 36..=39 are at 2.0, out
        // of band) does not end it, ten steps near 0 after it do.
        let mut resolved = None;
        for s in 40..70 {
            if let Some(c) = t.observe(&outcome(s, Some(0.2), false, false)) {
                resolved = Some((s, c));
                break;
            }
        }
        let (at, IncidentChange::Resolved(o)) = resolved.unwrap() else {
            panic!("not resolved");
        };
        // Span 36..=45 has mean (4 * 2.0 + 6 * 0.2) / 10 = 0.92: out of band; 46..=55 in band.
        assert_eq!(at, 55);
        assert_eq!((o.count, o.steps), (8, 55));
        assert!(!t.is_open());
        // The next alarm is a new incident.
        assert!(matches!(
            t.observe(&outcome(70, Some(5.0), true, false)),
            Some(IncidentChange::Opened(_))
        ));
    }

    #[test]
    fn held_detections_and_unscored_steps() {
        let mut t = IncidentTracker::new(policy(3, 0.5));
        t.observe(&outcome(0, Some(3.0), true, false));
        t.observe(&outcome(1, Some(0.0), false, false));
        t.observe(&outcome(2, Some(0.0), false, false));
        // A held detection restarts the span; it is not counted as an alarm.
        assert_eq!(t.observe(&outcome(3, Some(3.0), false, true)), None);
        assert_eq!(t.observe(&outcome(4, Some(0.0), false, false)), None);
        // Warm-up steps count as steps of the incident, not of the span.
        assert_eq!(t.observe(&outcome(5, None, false, false)), None);
        assert_eq!(t.observe(&outcome(6, Some(0.0), false, false)), None);
        let Some(IncidentChange::Resolved(o)) = t.observe(&outcome(7, Some(0.0), false, false))
        else {
            panic!("not resolved");
        };
        assert_eq!((o.count, o.steps), (1, 8));
    }

    #[test]
    fn resolving_from_outside_and_restoring() {
        let mut t = IncidentTracker::new(policy(2, 0.5));
        assert_eq!(t.resolve(), None);
        t.observe(&outcome(0, Some(3.0), true, false));
        t.observe(&outcome(1, Some(0.0), false, false));
        let o = t.resolve().unwrap();
        assert_eq!(o.count, 1);
        assert_eq!(t.resolve(), None);
        // Restored, its span starts afresh: one calm step is not enough.
        t.restore(o);
        assert_eq!(t.observe(&outcome(2, Some(0.0), false, false)), None);
        assert!(matches!(
            t.observe(&outcome(3, Some(0.0), false, false)),
            Some(IncidentChange::Resolved(_))
        ));
    }

    #[test]
    fn policies_are_checked() {
        assert!(IncidentPolicy::DEFAULT.validate().is_ok());
        assert!(policy(0, 0.5).validate().is_err());
        assert!(policy(MAX_RESOLVE_AFTER + 1, 0.5).validate().is_err());
        for band in [0.0, -1.0, f64::NAN, f64::INFINITY, 101.0] {
            assert!(policy(10, band).validate().is_err(), "{band}");
        }
        let p: IncidentPolicy = serde_json::from_str(r#"{"resolve_after": 7}"#).unwrap();
        assert_eq!(p, policy(7, 0.5));
        assert!(serde_json::from_str::<IncidentPolicy>(r#"{"resolve": 7}"#).is_err());
    }

    /// One step of a random stream, or an operator's resolve between steps.
    #[derive(Debug, Clone)]
    enum Input {
        Step {
            score: Option<f64>,
            alarm: bool,
            held: bool,
        },
        Resolve,
    }

    fn input() -> impl Strategy<Value = Input> {
        prop_oneof![
            8 => (proptest::option::weighted(0.9, -3.0..3.0f64), 0..10u8).prop_map(|(score, d)| {
                Input::Step { score, alarm: score.is_some() && d == 0, held: score.is_some() && d == 1 }
            }),
            1 => Just(Input::Resolve),
        ]
    }

    proptest! {
        /// Every incident opens once and ends at most once; the alarms add up to the counts;
        /// steps add up to the durations.
        #[test]
        fn every_firing_is_followed_by_at_most_one_resolved(
            inputs in proptest::collection::vec(input(), 0..600),
            n in 1..20u64,
            band in 0.1..2.0f64,
        ) {
            let mut t = IncidentTracker::new(policy(n, band));
            let (mut opened, mut ended, mut alarms, mut counted) = (0u64, 0u64, 0u64, 0u64);
            let mut step = 0u64;
            let mut since_open = 0u64;
            let mut last_count = 0u64;
            for i in &inputs {
                match i {
                    Input::Step { score, alarm, held } => {
                        alarms += u64::from(*alarm);
                        if t.is_open() {
                            since_open += 1;
                        }
                        match t.observe(&outcome(step, *score, *alarm, *held)) {
                            Some(IncidentChange::Opened(o)) => {
                                prop_assert!(*alarm);
                                prop_assert_eq!(opened, ended, "opened while one was open");
                                opened += 1;
                                since_open = 1;
                                prop_assert_eq!((o.count, o.steps, o.first_step), (1, 1, step));
                                last_count = 1;
                            }
                            Some(IncidentChange::Counted(o)) => {
                                prop_assert!(*alarm);
                                prop_assert_eq!(o.count, last_count + 1);
                                prop_assert_eq!(o.steps, since_open);
                                last_count = o.count;
                            }
                            Some(IncidentChange::Resolved(o)) => {
                                prop_assert!(!*alarm && !*held && score.is_some());
                                prop_assert_eq!(opened, ended + 1, "resolved twice");
                                ended += 1;
                                counted += o.count;
                                prop_assert_eq!(o.count, last_count);
                                prop_assert_eq!(o.steps, since_open);
                            }
                            None => prop_assert!(!*alarm, "an alarm changed nothing"),
                        }
                        step += 1;
                    }
                    Input::Resolve => {
                        match t.resolve() {
                            Some(o) => {
                                prop_assert_eq!(opened, ended + 1);
                                ended += 1;
                                counted += o.count;
                                prop_assert_eq!(o.count, last_count);
                            }
                            None => prop_assert_eq!(opened, ended),
                        }
                    }
                }
                prop_assert_eq!(t.is_open(), opened == ended + 1);
            }
            counted += t.open().map_or(0, |o| o.count);
            prop_assert_eq!(counted, alarms, "every alarm is in exactly one incident");
        }
    }
}
