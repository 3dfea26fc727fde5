//! A pipeline's state as data: what it has learnt about one agent (detector windows and sums,
//! the monitor's reward window, the sign rule's recent scores, the holdoff's last alarm, the
//! counts), so a restarted daemon carries on where it stopped instead of being blind until
//! every window refills.
//!
//! A state is taken up only by a pipeline it fits: the same model (by content id), monitor
//! kind, options and detector with the same parameters; and only when its numbers are ones a
//! pipeline could hold (finite, windows within their sizes, counts that add up). A state that
//! does not fit is refused whole with the reason, and the pipeline is left as it was.

use serde::{Deserialize, Serialize};

use super::{Pipeline, PipelineOptions};
use crate::detect::{DetectorState, StateError};
use crate::model::MonitorKind;
use crate::monitor::MonitorState;

/// Everything the next outcome of a [`Pipeline`] depends on, beyond the shared model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineState {
    /// The content id of the model the state was learnt on.
    pub model_id: String,
    pub kind: MonitorKind,
    /// As the pipeline ran them (the seed already mixed with the agent's name).
    pub options: PipelineOptions,
    pub detector: DetectorState,
    pub monitor: MonitorState,
    /// The window-mean sign rule's recent scores as laid out in memory (only the filled
    /// part), where the next one goes, and their running sum.
    pub recent: Vec<f64>,
    pub recent_head: usize,
    pub recent_sum: f64,
    pub steps: u64,
    pub episodes: u64,
    pub alarms: u64,
    pub suppressed: u64,
    pub held: u64,
    pub last_alarm: Option<u64>,
    pub last_raw: Option<f64>,
    pub last_score: Option<f64>,
}

/// Why a pipeline refused a saved state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RestoreError {
    #[error("the state was learnt on model {saved}, this pipeline runs model {running}")]
    Model { saved: String, running: String },
    #[error("the state is of a {saved} monitor, this pipeline runs {running}")]
    Kind { saved: String, running: String },
    #[error("the state was saved with options {saved}, this pipeline runs {running}")]
    Options { saved: String, running: String },
    #[error("detector state: {0}")]
    Detector(#[source] StateError),
    #[error("monitor state: {0}")]
    Monitor(#[source] StateError),
    #[error("pipeline state: {field} {reason}")]
    Invalid { field: &'static str, reason: String },
}

fn invalid(field: &'static str, reason: String) -> RestoreError {
    RestoreError::Invalid { field, reason }
}

impl Pipeline {
    /// The pipeline's state, to be restored later by [`Pipeline::restore`] on a pipeline of
    /// the same model, detector and options.
    pub fn checkpoint(&self) -> PipelineState {
        let r = &self.recent;
        PipelineState {
            model_id: self.model.id.clone(),
            kind: self.model.kind(),
            options: self.options,
            detector: self.detector.state(),
            monitor: self.monitor.state(),
            recent: r.values.iter().take(r.len).copied().collect(),
            recent_head: r.head,
            recent_sum: r.sum,
            steps: self.steps,
            episodes: self.episodes,
            alarms: self.alarms,
            suppressed: self.suppressed,
            held: self.held,
            last_alarm: self.last_alarm,
            last_raw: self.last_raw,
            last_score: self.last_score,
        }
    }

    /// Carries on from `state`, as the pipeline that saved it would have, when the state fits
    /// this pipeline; otherwise says why and changes nothing.
    pub fn restore(&mut self, state: PipelineState) -> Result<(), RestoreError> {
        if state.model_id != self.model.id {
            return Err(RestoreError::Model {
                saved: state.model_id,
                running: self.model.id.clone(),
            });
        }
        if state.kind != self.model.kind() {
            return Err(RestoreError::Kind {
                saved: state.kind.name(),
                running: self.model.kind().name(),
            });
        }
        if state.options != self.options {
            return Err(RestoreError::Options {
                saved: format!("{:?}", state.options),
                running: format!("{:?}", self.options),
            });
        }
        self.check_recent(&state)?;
        check_counts(&state)?;
        let monitor = self
            .monitor
            .with_state(state.monitor)
            .map_err(RestoreError::Monitor)?;
        let detector = self
            .detector
            .with_state(state.detector)
            .map_err(RestoreError::Detector)?;
        // Everything checked: nothing below can fail.
        self.monitor = monitor;
        self.detector = detector;
        self.recent.clear();
        for (slot, v) in self.recent.values.iter_mut().zip(&state.recent) {
            *slot = *v;
        }
        self.recent.len = state.recent.len();
        self.recent.head = state.recent_head;
        self.recent.sum = state.recent_sum;
        self.steps = state.steps;
        self.episodes = state.episodes;
        self.alarms = state.alarms;
        self.suppressed = state.suppressed;
        self.held = state.held;
        self.last_alarm = state.last_alarm;
        self.last_raw = state.last_raw;
        self.last_score = state.last_score;
        Ok(())
    }

    /// The recent scores must fit the window this pipeline allocated for them (the same
    /// options give the same size) and be laid out as a window fills: until it is full, the
    /// next score goes right after the last.
    fn check_recent(&self, s: &PipelineState) -> Result<(), RestoreError> {
        let cap = self.recent.values.len();
        let len = s.recent.len();
        if len > cap {
            return Err(invalid(
                "recent",
                format!("holds {len} scores, the window {cap}"),
            ));
        }
        if s.recent_head >= cap || (len < cap && s.recent_head != len) {
            return Err(invalid(
                "recent_head",
                format!(
                    "{} does not fit {len} of {cap} recent scores",
                    s.recent_head
                ),
            ));
        }
        if let Some(v) = s
            .recent
            .iter()
            .chain([&s.recent_sum])
            .find(|v| !v.is_finite())
        {
            return Err(invalid("recent", format!("holds a non-finite value ({v})")));
        }
        Ok(())
    }
}

/// Counts a pipeline could have reached: at most one outcome per step, the last alarm before
/// the next step, finite last scores.
fn check_counts(s: &PipelineState) -> Result<(), RestoreError> {
    let outcomes = s
        .alarms
        .checked_add(s.suppressed)
        .and_then(|n| n.checked_add(s.held));
    if outcomes.is_none_or(|n| n > s.steps) || s.episodes > s.steps {
        return Err(invalid(
            "counts",
            format!(
                "alarms {} + suppressed {} + held {} and episodes {} must each be at most the \
                 steps {}",
                s.alarms, s.suppressed, s.held, s.episodes, s.steps
            ),
        ));
    }
    if s.last_alarm.is_some_and(|a| a >= s.steps) {
        return Err(invalid(
            "last_alarm",
            format!("{:?} is not before step {}", s.last_alarm, s.steps),
        ));
    }
    if let Some(v) = [s.last_raw, s.last_score]
        .into_iter()
        .flatten()
        .find(|v| !v.is_finite())
    {
        return Err(invalid(
            "last_raw, last_score",
            format!("{v} is not finite"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::data::TransitionRef;
    use crate::detect::{
        AdwinParams, DetectorSpec, KswinParams, PageHinkleyParams, ProbCusumParams,
    };
    use crate::model::{ModelSnapshot, ReferenceStats, TrainingMeta};
    use crate::monitor::{LoadedModel, SignRule, StepOutcome};

    /// Detectors sensitive enough to fire, re-seed and fill their windows within a few hundred
    /// steps, so a checkpoint falls at every kind of moment (warming up, full, a detection
    /// pending, within a holdoff).
    fn spec(kind: usize) -> DetectorSpec {
        match kind {
            0 => DetectorSpec::PageHinkley(PageHinkleyParams {
                threshold: 3.0,
                min_instances: 5,
                ..Default::default()
            }),
            1 => DetectorSpec::Adwin(AdwinParams {
                delta: 0.2,
                clock: 1,
                max_buckets: 2,
                ..Default::default()
            }),
            2 => DetectorSpec::Kswin(KswinParams {
                alpha: 0.1,
                window_size: 24,
                stat_size: 8,
                seed: None,
            }),
            _ => DetectorSpec::ProbCusum(ProbCusumParams {
                p_limit: 0.2,
                seed_size: 10,
                ..Default::default()
            }),
        }
    }

    fn reward_model(window: usize) -> Arc<LoadedModel> {
        let sample: Vec<f64> = (0..50)
            .map(|i| ((i * 37) % 11) as f64 / 5.0 - 1.0)
            .collect();
        LoadedModel::new(ModelSnapshot {
            calibration: None,
            kind: MonitorKind::AvgReward { window },
            obs_dim: 1,
            action_dim: 1,
            gp: None,
            label_transform: None,
            score: crate::model::ScoreSettings::PAPER,
            reference: ReferenceStats::from_scores(&sample).unwrap(),
            meta: TrainingMeta::default(),
        })
        .unwrap()
    }

    fn gp_model(skip_after_reset: u32) -> Arc<LoadedModel> {
        let mut s = crate::model::synthetic_snapshot(MonitorKind::GpAction, 2, 1, 6, 3).unwrap();
        s.score.skip_after_reset = skip_after_reset;
        LoadedModel::new(s).unwrap()
    }

    /// Step `i` of a stream that drifts and comes back every 75 steps: rewards fall, actions
    /// stray from what the GP predicts; every 37th step ends an episode.
    fn feed(p: &mut Pipeline, i: u64) -> StepOutcome {
        let x = ((i.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 2.0;
        let shift = if (i / 75) % 2 == 1 { 1.5 } else { 0.0 };
        let obs = [x * 0.3, -x * 0.2];
        let next = [x * 0.25, x * 0.1];
        let action = [x + shift];
        let tr = TransitionRef {
            obs: &obs,
            action: &action,
            reward: x - shift,
            next_obs: &next,
            terminated: false,
            truncated: i % 37 == 36,
        };
        p.step(&tr).unwrap()
    }

    fn options(rule: bool, reset: bool, holdoff: u64, seed: u64) -> PipelineOptions {
        PipelineOptions {
            sign_rule: if rule {
                SignRule::WindowMean
            } else {
                SignRule::Current
            },
            sign_window: 7,
            reset_on_suppressed: reset,
            alarm_holdoff: holdoff,
            seed,
            ..PipelineOptions::PAPER
        }
    }

    /// Through the bytes a checkpoint file holds.
    fn round_trip(s: &PipelineState) -> PipelineState {
        let cfg = bincode::config::standard();
        let bytes = bincode::serde::encode_to_vec(s, cfg).unwrap();
        let (back, used): (PipelineState, usize) =
            bincode::serde::decode_from_slice(&bytes, cfg).unwrap();
        assert_eq!(used, bytes.len());
        back
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(96))]
        /// Fed N steps, saved, restored into a fresh pipeline: both then give the same outcome
        /// at every further step, and end in the same state, for every detector and monitor.
        #[test]
        fn a_restored_pipeline_carries_on_exactly(
            kind in 0usize..4,
            gp in proptest::bool::ANY,
            window in 1usize..12,
            rule in proptest::bool::ANY,
            reset in proptest::bool::ANY,
            holdoff in 0u64..40,
            seed in 0u64..1000,
            n in 0u64..400,
            m in 1u64..250,
        ) {
            let model = if gp { gp_model((window % 3) as u32) } else { reward_model(window) };
            let opts = options(rule, reset, holdoff, seed);
            let mut first = Pipeline::new(Arc::clone(&model), &spec(kind), opts).unwrap();
            for i in 0..n {
                feed(&mut first, i);
            }
            let saved = round_trip(&first.checkpoint());
            let mut second = Pipeline::new(Arc::clone(&model), &spec(kind), opts).unwrap();
            second.restore(saved).unwrap();
            for i in n..n + m {
                let (a, b) = (feed(&mut first, i), feed(&mut second, i));
                proptest::prop_assert_eq!(a, b, "step {}", i);
            }
            proptest::prop_assert_eq!(first.checkpoint(), second.checkpoint());
            proptest::prop_assert_eq!(
                (first.alarms(), first.suppressed(), first.held(), first.steps()),
                (second.alarms(), second.suppressed(), second.held(), second.steps())
            );
        }
    }

    /// The property above is only worth something if the streams make detectors fire after the
    /// checkpoint: each kind does, on both monitors.
    #[test]
    fn the_streams_make_every_detector_fire_after_the_checkpoint() {
        for kind in 0..4 {
            for model in [reward_model(5), gp_model(0)] {
                let opts = options(false, true, 0, 1);
                let mut p = Pipeline::new(model, &spec(kind), opts).unwrap();
                let fired = (0..400)
                    .map(|i| feed(&mut p, i))
                    .filter(|o| o.step >= 200 && (o.alarm || o.suppressed))
                    .count();
                assert!(fired > 0, "{kind}");
            }
        }
    }

    /// A restored detector is the saved one, not a fresh one: a fresh pipeline given the same
    /// further steps behaves otherwise (the observable the daemon's tests rely on too).
    #[test]
    fn a_fresh_pipeline_differs_from_a_restored_one() {
        for kind in 0..4 {
            let model = reward_model(5);
            let opts = options(false, true, 0, 1);
            let mut first = Pipeline::new(Arc::clone(&model), &spec(kind), opts).unwrap();
            for i in 0..300 {
                feed(&mut first, i);
            }
            let mut restored = Pipeline::new(Arc::clone(&model), &spec(kind), opts).unwrap();
            restored.restore(first.checkpoint()).unwrap();
            let fresh = Pipeline::new(Arc::clone(&model), &spec(kind), opts).unwrap();
            assert_eq!(restored.steps(), 300);
            assert_eq!(fresh.steps(), 0);
            assert_ne!(restored.checkpoint().detector, fresh.checkpoint().detector);
        }
    }

    fn fed(model: &Arc<LoadedModel>, kind: usize, opts: PipelineOptions) -> Pipeline {
        let mut p = Pipeline::new(Arc::clone(model), &spec(kind), opts).unwrap();
        for i in 0..200 {
            feed(&mut p, i);
        }
        p
    }

    fn refused(p: &mut Pipeline, s: PipelineState) -> RestoreError {
        let before = p.checkpoint();
        let e = p.restore(s).unwrap_err();
        assert_eq!(
            p.checkpoint(),
            before,
            "a refused state changed the pipeline"
        );
        e
    }

    #[test]
    fn a_state_of_another_detector_model_or_options_is_refused() {
        let model = reward_model(5);
        let opts = options(false, true, 10, 1);
        for kind in 0..4 {
            let saved = fed(&model, kind, opts).checkpoint();
            let other = (kind + 1) % 4;
            let mut p = Pipeline::new(Arc::clone(&model), &spec(other), opts).unwrap();
            let e = refused(&mut p, saved.clone());
            assert!(
                matches!(e, RestoreError::Detector(StateError::Kind { .. })),
                "{e}"
            );
            // The same kind under another seed (another agent's, for the randomised ones) or
            // another parameter.
            let mut other_opts = opts;
            other_opts.seed += 1;
            let mut p = Pipeline::new(Arc::clone(&model), &spec(kind), other_opts).unwrap();
            assert!(matches!(
                refused(&mut p, saved.clone()),
                RestoreError::Options { .. }
            ));
        }
        let saved = fed(&model, 0, opts).checkpoint();
        let tighter = DetectorSpec::PageHinkley(PageHinkleyParams {
            threshold: 4.0,
            min_instances: 5,
            ..Default::default()
        });
        let mut p = Pipeline::new(Arc::clone(&model), &tighter, opts).unwrap();
        let e = refused(&mut p, saved.clone());
        assert!(
            matches!(e, RestoreError::Detector(StateError::Params { .. })),
            "{e}"
        );
        assert!(e.to_string().contains("threshold: 4.0"), "{e}");
        // Another model: another window, another GP.
        for m in [reward_model(6), gp_model(0)] {
            let mut p = Pipeline::new(m, &spec(0), opts).unwrap();
            assert!(matches!(
                refused(&mut p, saved.clone()),
                RestoreError::Model { .. }
            ));
        }
    }

    #[test]
    fn a_state_no_pipeline_could_hold_is_refused() {
        let model = reward_model(5);
        let opts = options(true, true, 10, 1);
        let good = |kind| fed(&model, kind, opts).checkpoint();
        let mut p = Pipeline::new(Arc::clone(&model), &spec(2), opts).unwrap();
        let mut cases: Vec<PipelineState> = Vec::new();
        let mut s = good(2);
        s.last_alarm = Some(s.steps);
        cases.push(s);
        let mut s = good(2);
        s.alarms = s.steps + 1;
        cases.push(s);
        let mut s = good(2);
        s.recent.push(0.0);
        cases.push(s);
        let mut s = good(2);
        s.recent[0] = f64::NAN;
        cases.push(s);
        let mut s = good(2);
        s.last_score = Some(f64::INFINITY);
        cases.push(s);
        let mut s = good(2);
        if let MonitorState::AvgReward { window, .. } = &mut s.monitor {
            window.push(1.0);
        }
        cases.push(s);
        let mut s = good(2);
        if let DetectorState::Kswin(k) = &mut s.detector {
            k.perm[0] = k.perm[1];
        }
        cases.push(s);
        let mut s = good(2);
        if let DetectorState::Kswin(k) = &mut s.detector {
            k.window = vec![0.0; 25];
        }
        cases.push(s);
        for (i, s) in cases.into_iter().enumerate() {
            let e = refused(&mut p, s);
            assert!(
                matches!(
                    e,
                    RestoreError::Invalid { .. }
                        | RestoreError::Monitor(StateError::Invalid { .. })
                        | RestoreError::Detector(StateError::Invalid { .. })
                ),
                "case {i}: {e}"
            );
        }
        // The other detectors' own rules.
        let mut s = good(1);
        if let DetectorState::Adwin(a) = &mut s.detector {
            a.width += 1.0;
        }
        let mut p = Pipeline::new(Arc::clone(&model), &spec(1), opts).unwrap();
        assert!(refused(&mut p, s).to_string().contains("width"));
        let mut s = good(0);
        if let DetectorState::PageHinkley(h) = &mut s.detector {
            h.count = -1.0;
        }
        let mut p = Pipeline::new(Arc::clone(&model), &spec(0), opts).unwrap();
        assert!(refused(&mut p, s).to_string().contains("count"));
        let mut s = good(3);
        if let DetectorState::ProbCusum(c) = &mut s.detector {
            c.p_value = 2.0;
        }
        let mut p = Pipeline::new(Arc::clone(&model), &spec(3), opts).unwrap();
        assert!(refused(&mut p, s).to_string().contains("p_value"));
    }
}
