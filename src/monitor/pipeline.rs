use std::sync::Arc;

use super::{LoadedModel, Monitor, MonitorError};
use crate::data::TransitionRef;
use crate::detect::{Detector, DetectorContext, DetectorError, DetectorSpec, DriftDirection};
use crate::model::MonitorKind;

/// How a pipeline turns detections into alarms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineOptions {
    /// The paper's sign filter: a detection becomes an alarm only when the current normalised
    /// score lies on the drift's side of the reference mean (> 0 for errors, < 0 for rewards).
    /// Detections it drops are counted as suppressed. On by default, as in the paper.
    pub sign_filter: bool,
    /// Seed for randomised detectors (KSWIN, Prob CUSUM's reference draws).
    pub seed: u64,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            sign_filter: true,
            seed: 0,
        }
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// 0-based index of this transition among those the pipeline accepted.
    pub step: u64,
    /// The monitor's raw score (`None` while warming up).
    pub raw: Option<f64>,
    /// The normalised score the detector saw.
    pub score: Option<f64>,
    /// The detector fired and the sign filter let it through.
    pub alarm: bool,
    /// The detector fired but the sign filter dropped it.
    pub suppressed: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Monitor(#[from] MonitorError),
    #[error(transparent)]
    Detector(#[from] DetectorError),
}

impl PipelineError {
    /// A short stable reason, for metrics labels and counters.
    pub fn reason(&self) -> &'static str {
        match self {
            PipelineError::Monitor(e) => e.reason(),
            PipelineError::Detector(_) => "detector",
        }
    }
}

/// One agent watched by one monitor: monitor, normaliser and detector, with the counts an
/// operator wants to see. The daemon, `replay` and evaluation all drive this same type.
#[derive(Debug)]
pub struct Pipeline {
    model: Arc<LoadedModel>,
    monitor: Box<dyn Monitor>,
    detector: Box<dyn Detector>,
    direction: DriftDirection,
    options: PipelineOptions,
    steps: u64,
    episodes: u64,
    alarms: u64,
    suppressed: u64,
    last_raw: Option<f64>,
    last_score: Option<f64>,
}

impl Pipeline {
    /// A pipeline on a loaded model with a detector built from `spec`. Detectors whose
    /// direction is not set follow the monitor's; Prob CUSUM is seeded from the model's
    /// normalised reference sample.
    pub fn new(
        model: Arc<LoadedModel>,
        spec: &DetectorSpec,
        options: PipelineOptions,
    ) -> Result<Self, DetectorError> {
        let monitor = model.monitor();
        let direction = monitor.direction();
        let ctx = DetectorContext {
            direction: Some(direction),
            reference: Some(model.normalised_reference()),
            seed: options.seed,
        };
        let detector = spec.build(&ctx)?;
        Ok(Self::from_parts(model, monitor, detector, options))
    }

    /// A pipeline from parts, for detectors built elsewhere.
    pub fn from_parts(
        model: Arc<LoadedModel>,
        monitor: Box<dyn Monitor>,
        detector: Box<dyn Detector>,
        options: PipelineOptions,
    ) -> Self {
        let direction = monitor.direction();
        Self {
            model,
            monitor,
            detector,
            direction,
            options,
            steps: 0,
            episodes: 0,
            alarms: 0,
            suppressed: 0,
            last_raw: None,
            last_score: None,
        }
    }

    /// Scores one transition and updates the detector. A rejected transition (wrong
    /// dimensions, non-finite values) changes nothing and is not counted as a step.
    pub fn step(&mut self, tr: &TransitionRef<'_>) -> Result<StepOutcome, PipelineError> {
        let raw = self.monitor.score(tr)?;
        let r = &self.model.snapshot.reference;
        let score = raw.map(|s| r.normalise(s));
        let mut alarm = false;
        let mut suppressed = false;
        if let Some(z) = score {
            if self.detector.update(z)? {
                let right_side = match self.direction {
                    DriftDirection::Up => z > 0.0,
                    DriftDirection::Down => z < 0.0,
                };
                if right_side || !self.options.sign_filter {
                    alarm = true;
                    self.alarms += 1;
                } else {
                    suppressed = true;
                    self.suppressed += 1;
                }
            }
            self.last_score = Some(z);
            self.last_raw = raw;
        }
        let step = self.steps;
        self.steps += 1;
        if tr.terminated || tr.truncated {
            self.episodes += 1;
        }
        Ok(StepOutcome {
            step,
            raw,
            score,
            alarm,
            suppressed,
        })
    }

    /// Back to a fresh detector and monitor; counts are kept (they describe the agent).
    pub fn reset_detector(&mut self) {
        self.detector.reset();
        self.monitor.reset();
    }

    pub fn model(&self) -> &Arc<LoadedModel> {
        &self.model
    }

    pub fn kind(&self) -> MonitorKind {
        self.model.kind()
    }

    pub fn detector(&self) -> &dyn Detector {
        self.detector.as_ref()
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    pub fn alarms(&self) -> u64 {
        self.alarms
    }

    pub fn suppressed(&self) -> u64 {
        self.suppressed
    }

    pub fn last_score(&self) -> Option<f64> {
        self.last_score
    }

    pub fn last_raw(&self) -> Option<f64> {
        self.last_raw
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelSnapshot, ReferenceStats, TrainingMeta};

    /// Fires whenever the value exceeds a threshold; enough to test the pipeline's wiring.
    #[derive(Debug)]
    struct Threshold(f64);

    impl Detector for Threshold {
        fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
            Ok(x.abs() > self.0)
        }
        fn reset(&mut self) {}
        fn name(&self) -> &'static str {
            "threshold"
        }
        fn params(&self) -> Vec<(&'static str, String)> {
            vec![("threshold", self.0.to_string())]
        }
    }

    fn reward_model(window: usize) -> Arc<LoadedModel> {
        LoadedModel::new(ModelSnapshot {
            kind: MonitorKind::AvgReward { window },
            obs_dim: 1,
            action_dim: 1,
            gp: None,
            label_transform: None,
            reference: ReferenceStats::from_scores(&[-1.0, 0.0, 1.0]).unwrap(),
            meta: TrainingMeta::default(),
        })
        .unwrap()
    }

    fn tr(reward: f64, obs: &[f64]) -> TransitionRef<'_> {
        TransitionRef {
            obs,
            action: &[0.0],
            reward,
            next_obs: obs,
            terminated: false,
            truncated: false,
        }
    }

    #[test]
    fn normalises_detects_and_filters_by_sign() {
        let model = reward_model(1);
        let monitor = model.monitor();
        let mut p = Pipeline::from_parts(
            model,
            monitor,
            Box::new(Threshold(2.0)),
            PipelineOptions::default(),
        );
        // Reference mu 0, sigma 1: scores pass through unchanged.
        let o = p.step(&tr(-3.0, &[0.0])).unwrap();
        assert_eq!(
            (o.step, o.score, o.alarm, o.suppressed),
            (0, Some(-3.0), true, false)
        );
        // A jump up in rewards is the wrong side for a reward monitor: suppressed.
        let o = p.step(&tr(5.0, &[0.0])).unwrap();
        assert_eq!((o.step, o.alarm, o.suppressed), (1, false, true));
        let o = p.step(&tr(0.5, &[0.0])).unwrap();
        assert!(!o.alarm && !o.suppressed);
        assert_eq!(
            (p.steps(), p.alarms(), p.suppressed(), p.last_score()),
            (3, 1, 1, Some(0.5))
        );
    }

    #[test]
    fn rejected_transitions_change_nothing() {
        let model = reward_model(2);
        let monitor = model.monitor();
        let mut p = Pipeline::from_parts(
            model,
            monitor,
            Box::new(Threshold(2.0)),
            PipelineOptions::default(),
        );
        let err = p.step(&tr(f64::NAN, &[0.0])).unwrap_err();
        assert_eq!(err.reason(), "non_finite");
        assert_eq!(p.steps(), 0);
        // Warm-up: the first step of a 2-window gives no score.
        let o = p.step(&tr(1.0, &[0.0])).unwrap();
        assert_eq!((o.raw, o.score), (None, None));
    }
}
