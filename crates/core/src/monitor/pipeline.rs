mod checkpoint;

use std::sync::Arc;

pub use checkpoint::{PipelineState, RestoreError};

use super::{Attribution, LoadedModel, Monitor, MonitorError, ScoreScratch};
use crate::data::TransitionRef;
use crate::detect::{Detector, DetectorContext, DetectorError, DetectorSpec, DriftDirection};
use crate::gp::BATCH_INPUTS;
use crate::model::MonitorKind;

/// What the sign filter looks at when a detector fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignRule {
    /// The current normalised score (the paper). With heavy-tailed scores (a near-perfect fit
    /// with rare large errors) the current value is usually below the reference mean even
    /// when the stream has moved up, so most true detections are dropped.
    #[default]
    Current,
    /// The mean of the last `sign_window` normalised scores, which shows where the stream
    /// sits rather than where one value fell.
    WindowMean,
}

impl SignRule {
    pub fn name(&self) -> &'static str {
        match self {
            SignRule::Current => "current",
            SignRule::WindowMean => "window-mean",
        }
    }
}

impl std::str::FromStr for SignRule {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "current" => Ok(SignRule::Current),
            "window-mean" => Ok(SignRule::WindowMean),
            _ => Err(format!(
                "unknown sign rule `{s}` (expected current or window-mean)"
            )),
        }
    }
}

/// The longest `sign_window` accepted; the window is allocated once per pipeline.
pub const MAX_SIGN_WINDOW: usize = 100_000;

/// The longest `alarm_holdoff` accepted: beyond about a day of steps at 10 Hz, a holdoff
/// would silence a monitor rather than merge its bursts.
pub const MAX_ALARM_HOLDOFF: u64 = 1_000_000;

/// How a pipeline turns detections into alarms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineOptions {
    /// The paper's sign filter: a detection becomes an alarm only when the normalised score
    /// (as `sign_rule` reads it) lies on the drift's side of the reference mean (> 0 for
    /// errors, < 0 for rewards). Detections it drops are counted as suppressed. On by default,
    /// as in the paper.
    pub sign_filter: bool,
    /// What the sign filter reads: the current value (the paper) or a recent mean.
    pub sign_rule: SignRule,
    /// Scores in the mean that `sign_rule = "window-mean"` reads.
    pub sign_window: usize,
    /// Whether a suppressed detection resets the detector as an alarm does (the paper, and
    /// river, whose detectors reset at the next update after any detection). Off keeps the
    /// detector's evidence, so a drift whose first detection fell on the wrong side is
    /// detected again at once rather than after a full refill of the detector's window.
    pub reset_on_suppressed: bool,
    /// Steps after an alarm during which further detections are held back rather than raised
    /// (0: every detection is an alarm, as in the paper). Prob CUSUM re-seeds after each
    /// alarm and fires again within a few steps while the stream stays high, so one unusual
    /// stretch became a burst of alarms (LunarLander tune runs: 6.47 false alarms per 3,000
    /// undrifted steps, 1.30 with a 100-step holdoff). An operator wants one alarm per
    /// incident. Held detections reset the detector as alarms do and are counted.
    pub alarm_holdoff: u64,
    /// Seed for randomised detectors (KSWIN, Prob CUSUM's reference draws).
    pub seed: u64,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl PipelineOptions {
    /// The paper's detection rules: current-value sign filter, every detection resets.
    pub const PAPER: PipelineOptions = PipelineOptions {
        sign_filter: true,
        sign_rule: SignRule::Current,
        sign_window: 30,
        reset_on_suppressed: true,
        alarm_holdoff: 0,
        seed: 0,
    };

    /// envdrift's default: the paper's rules with 100 steps between alarms. The holdoff cut
    /// Prob CUSUM's false alarms on LunarLander from 6.47 to 1.30 per 3,000 undrifted steps
    /// (tune recordings) at the same delay. The window-mean sign rule and keeping the
    /// detector's state after a suppressed detection shorten delays (KSWIN on the simulator:
    /// 3477 to 1 step) but add false alarms on every environment measured (KSWIN: 0 to 4.7 per
    /// run), so they are options; `docs/evaluation.md`, "Choosing the defaults".
    pub const DEFAULT: PipelineOptions = PipelineOptions {
        alarm_holdoff: 100,
        ..PipelineOptions::PAPER
    };

    pub fn validate(&self) -> Result<(), OptionsError> {
        if self.alarm_holdoff > MAX_ALARM_HOLDOFF {
            return Err(OptionsError::AlarmHoldoff(self.alarm_holdoff));
        }
        if self.sign_window == 0 || self.sign_window > MAX_SIGN_WINDOW {
            return Err(OptionsError::SignWindow(self.sign_window));
        }
        Ok(())
    }

    pub fn describe(&self) -> String {
        if !self.sign_filter {
            return "no sign filter".into();
        }
        let rule = match self.sign_rule {
            SignRule::Current => "sign of the current score".to_string(),
            SignRule::WindowMean => format!("sign of the mean of the last {}", self.sign_window),
        };
        let reset = if self.reset_on_suppressed {
            "suppressed detections reset"
        } else {
            "suppressed detections keep the detector's state"
        };
        if self.alarm_holdoff > 0 {
            format!(
                "{rule}, {reset}, {} steps between alarms",
                self.alarm_holdoff
            )
        } else {
            format!("{rule}, {reset}")
        }
    }
}

/// The last `n` scores and their sum, for the window-mean sign rule: one allocation at
/// construction, O(1) per step.
#[derive(Debug, Clone)]
struct RecentMean {
    values: Vec<f64>,
    head: usize,
    len: usize,
    sum: f64,
}

impl RecentMean {
    fn new(n: usize) -> Self {
        Self {
            values: vec![0.0; n.max(1)],
            head: 0,
            len: 0,
            sum: 0.0,
        }
    }

    fn push(&mut self, x: f64) {
        let cap = self.values.len();
        if self.len == cap {
            self.sum -= self.values[self.head];
        } else {
            self.len += 1;
        }
        self.values[self.head] = x;
        self.sum += x;
        self.head = (self.head + 1) % cap;
        // Re-add from scratch once per lap, so rounding in the running sum cannot build up.
        if self.head == 0 {
            self.sum = self.values[..self.len].iter().sum();
        }
    }

    fn mean(&self) -> f64 {
        if self.len == 0 {
            0.0
        } else {
            self.sum / self.len as f64
        }
    }

    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.sum = 0.0;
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
    /// The detector fired on the drift's side, within the alarm holdoff of the last alarm.
    pub held: bool,
}

/// Pipeline options that cannot run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OptionsError {
    #[error("sign_window must be between 1 and {MAX_SIGN_WINDOW}, got {0}")]
    SignWindow(usize),
    #[error("alarm_holdoff must be at most {MAX_ALARM_HOLDOFF} steps, got {0}")]
    AlarmHoldoff(u64),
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
    pub fn reason(&self) -> crate::wire::Reason {
        match self {
            PipelineError::Monitor(e) => e.reason(),
            PipelineError::Detector(_) => crate::wire::Reason::Detector,
        }
    }
}

/// One agent watched by one monitor: monitor, normaliser and detector, with the counts an
/// operator wants to see. The daemon, `replay` and evaluation all drive this same type.
/// The caller's scratch for [`Pipeline::step_many`]: the raw scores of one call and the
/// monitors' batch buffers ([`ScoreScratch`]). One per thread serves all its pipelines.
#[derive(Debug, Default)]
pub struct StepScratch {
    raw: Vec<Result<Option<f64>, MonitorError>>,
    score: ScoreScratch,
}

impl StepScratch {
    pub fn new() -> Self {
        Self::default()
    }
}

#[derive(Debug)]
pub struct Pipeline {
    model: Arc<LoadedModel>,
    monitor: Box<dyn Monitor>,
    detector: Box<dyn Detector>,
    direction: DriftDirection,
    options: PipelineOptions,
    recent: RecentMean,
    steps: u64,
    episodes: u64,
    alarms: u64,
    suppressed: u64,
    held: u64,
    /// The step of the last alarm, for the holdoff.
    last_alarm: Option<u64>,
    last_raw: Option<f64>,
    last_score: Option<f64>,
    /// The attributions of the alarms raised by the last [`Pipeline::step`] or
    /// [`Pipeline::step_many`], by step, for the caller to take
    /// ([`Pipeline::take_attribution`]). Empty between alarms, so a step allocates nothing.
    attributions: Vec<(u64, Attribution)>,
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
        options.validate().map_err(|e| DetectorError::Invalid {
            detector: "pipeline",
            name: "sign_window",
            reason: e.to_string(),
        })?;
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
            recent: RecentMean::new(options.sign_window.clamp(1, MAX_SIGN_WINDOW)),
            steps: 0,
            episodes: 0,
            alarms: 0,
            suppressed: 0,
            held: 0,
            last_alarm: None,
            last_raw: None,
            last_score: None,
            attributions: Vec::new(),
        }
    }

    /// Scores one transition and updates the detector. A rejected transition (wrong
    /// dimensions, non-finite values) changes nothing and is not counted as a step.
    pub fn step(&mut self, tr: &TransitionRef<'_>) -> Result<StepOutcome, PipelineError> {
        self.attributions.clear();
        let raw = self.monitor.score(tr)?;
        let o = self.step_scored(raw, tr.terminated || tr.truncated)?;
        self.attribute(&o, tr, 0);
        Ok(o)
    }

    /// At an alarm, its attribution, kept for [`Pipeline::take_attribution`]: computed here
    /// and only here, so the per-step path never pays for the gradient.
    fn attribute(&mut self, o: &StepOutcome, tr: &TransitionRef<'_>, ahead: usize) {
        if o.alarm
            && let Some(a) = self.monitor.attribution(tr, ahead)
        {
            self.attributions.push((o.step, a));
        }
    }

    /// Which dimension drifted, for the alarm at `step` raised by the last
    /// [`Pipeline::step`] or [`Pipeline::step_many`] (`monitor::attribution`): `None` for
    /// another step, an AveStepRew monitor, or a second call for the same alarm.
    pub fn take_attribution(&mut self, step: u64) -> Option<Attribution> {
        let at = self.attributions.iter().position(|(s, _)| *s == step)?;
        Some(self.attributions.swap_remove(at).1)
    }

    /// [`Pipeline::step`] over consecutive transitions of one agent, appending one outcome
    /// per transition to `out` (cleared first): the monitor scores them together
    /// ([`Monitor::score_many`], batched GP prediction where that is faster), then the
    /// detector takes the scores in order. `scratch` is the caller's, kept between calls and
    /// shared by all its pipelines, so that scoring allocates nothing once warm.
    pub fn step_many(
        &mut self,
        trs: &[TransitionRef<'_>],
        scratch: &mut StepScratch,
        out: &mut Vec<Result<StepOutcome, PipelineError>>,
    ) {
        let StepScratch { raw, score } = scratch;
        out.clear();
        self.attributions.clear();
        // In the batches the monitor predicts in anyway, so that at an alarm it has scored at
        // most a batch beyond the alarm's step (its attribution window's margin).
        for chunk in trs.chunks(BATCH_INPUTS) {
            self.monitor.score_many(chunk, raw, score);
            // Steps of the chunk the monitor scored after the one at hand.
            let mut ahead = raw.iter().filter(|r| matches!(r, Ok(Some(_)))).count();
            for (tr, r) in chunk.iter().zip(raw.drain(..)) {
                if matches!(r, Ok(Some(_))) {
                    ahead = ahead.saturating_sub(1);
                }
                let o = match r {
                    Ok(r) => self.step_scored(r, tr.terminated || tr.truncated),
                    Err(e) => Err(PipelineError::Monitor(e)),
                };
                if let Ok(o) = &o {
                    self.attribute(o, tr, ahead);
                }
                out.push(o);
            }
        }
    }

    /// The detection half of [`Pipeline::step`], for a raw score computed elsewhere by this
    /// pipeline's monitor kind (evaluation scores a run once and feeds the scores to every
    /// detector). `episode_end` says the transition was terminated or truncated. A non-finite
    /// raw score is rejected and changes nothing.
    pub fn step_scored(
        &mut self,
        raw: Option<f64>,
        episode_end: bool,
    ) -> Result<StepOutcome, PipelineError> {
        if raw.is_some_and(|r| !r.is_finite()) {
            return Err(PipelineError::Monitor(MonitorError::NonFiniteScore));
        }
        let r = &self.model.snapshot.reference;
        let score = raw.map(|s| r.normalise(s));
        let mut alarm = false;
        let mut suppressed = false;
        let mut held = false;
        let step = self.steps;
        if let Some(z) = score {
            let fired = self.detector.update(z)?;
            self.recent.push(z);
            if fired {
                let seen = match self.options.sign_rule {
                    SignRule::Current => z,
                    SignRule::WindowMean => self.recent.mean(),
                };
                let right_side = match self.direction {
                    DriftDirection::Up => seen > 0.0,
                    DriftDirection::Down => seen < 0.0,
                };
                let holding = self
                    .last_alarm
                    .is_some_and(|last| step - last <= self.options.alarm_holdoff);
                if self.options.sign_filter && !right_side {
                    suppressed = true;
                    self.suppressed += 1;
                    if !self.options.reset_on_suppressed {
                        self.detector.cancel_reset();
                    }
                } else if holding {
                    held = true;
                    self.held += 1;
                } else {
                    alarm = true;
                    self.alarms += 1;
                    self.last_alarm = Some(step);
                }
            }
            self.last_score = Some(z);
            self.last_raw = raw;
        }
        self.steps += 1;
        if episode_end {
            self.episodes += 1;
        }
        Ok(StepOutcome {
            step,
            raw,
            score,
            alarm,
            suppressed,
            held,
        })
    }

    /// Back to a fresh detector and monitor; counts are kept (they describe the agent).
    pub fn reset_detector(&mut self) {
        self.detector.reset();
        self.monitor.reset();
        self.recent.clear();
        self.last_alarm = None;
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

    /// Detections held back by the alarm holdoff.
    pub fn held(&self) -> u64 {
        self.held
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
        fn cancel_reset(&mut self) {}
        fn name(&self) -> &'static str {
            "threshold"
        }
        fn params(&self) -> Vec<(&'static str, String)> {
            vec![("threshold", self.0.to_string())]
        }
        fn state(&self) -> crate::detect::DetectorState {
            unreachable!("these tests take no checkpoints")
        }
        fn with_state(
            &self,
            _: crate::detect::DetectorState,
        ) -> Result<Box<dyn Detector>, crate::detect::StateError> {
            unreachable!("these tests take no checkpoints")
        }
    }

    fn reward_model(window: usize) -> Arc<LoadedModel> {
        LoadedModel::new(ModelSnapshot {
            calibration: None,
            kind: MonitorKind::AvgReward { window },
            obs_dim: 1,
            action_dim: 1,
            gp: None,
            label_transform: None,
            score: crate::model::ScoreSettings::PAPER,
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
    fn a_reward_monitors_alarm_has_no_attribution() {
        let model = reward_model(1);
        let monitor = model.monitor();
        let mut p = Pipeline::from_parts(
            model,
            monitor,
            Box::new(Threshold(2.0)),
            PipelineOptions::default(),
        );
        let o = p.step(&tr(-3.0, &[0.0])).unwrap();
        assert!(o.alarm);
        assert!(p.take_attribution(o.step).is_none());
    }

    #[test]
    fn the_window_mean_rule_reads_where_the_stream_sits() {
        // Scores 3, 3, 3, then -3: with the current-value rule the detection at -3 is
        // suppressed; the mean of the last 4 (1.5) lets it through.
        let run = |rule| {
            let model = reward_model(1);
            let monitor = model.monitor();
            let options = PipelineOptions {
                sign_rule: rule,
                sign_window: 4,
                ..PipelineOptions::PAPER
            };
            let mut p = Pipeline::from_parts(model, monitor, Box::new(Threshold(100.0)), options);
            for _ in 0..3 {
                p.step(&tr(3.0, &[0.0])).unwrap();
            }
            // Threshold never fires below 100, so use a fresh one that fires on |x| > 2.
            p.detector = Box::new(Threshold(2.0));
            let o = p.step(&tr(-3.0, &[0.0])).unwrap();
            (o.alarm, o.suppressed)
        };
        // A reward monitor drifts down: at -3 the current value is on the drift's side...
        assert_eq!(run(SignRule::Current), (true, false));
        // ...but the recent mean (3+3+3-3)/4 = 1.5 is not.
        assert_eq!(run(SignRule::WindowMean), (false, true));
        assert!(
            PipelineOptions {
                sign_window: 0,
                ..PipelineOptions::PAPER
            }
            .validate()
            .is_err()
        );
        assert_eq!("window-mean".parse::<SignRule>(), Ok(SignRule::WindowMean));
        assert!("mean".parse::<SignRule>().is_err());
    }

    /// Fires on |x| > 2 and, like river's detectors, resets at the update after a detection
    /// unless that reset is cancelled; counts the resets it made.
    #[derive(Debug, Default)]
    struct Pending {
        pending: bool,
        resets: usize,
    }

    impl Detector for Pending {
        fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
            if self.pending {
                self.resets += 1;
            }
            self.pending = x.abs() > 2.0;
            Ok(self.pending)
        }
        fn reset(&mut self) {}
        fn cancel_reset(&mut self) {
            self.pending = false;
        }
        fn name(&self) -> &'static str {
            "pending"
        }
        fn params(&self) -> Vec<(&'static str, String)> {
            Vec::new()
        }
        fn state(&self) -> crate::detect::DetectorState {
            unreachable!("these tests take no checkpoints")
        }
        fn with_state(
            &self,
            _: crate::detect::DetectorState,
        ) -> Result<Box<dyn Detector>, crate::detect::StateError> {
            unreachable!("these tests take no checkpoints")
        }
    }

    #[test]
    fn a_suppressed_detection_can_keep_the_detectors_state() {
        // A reward monitor: +3 fires on the wrong side (suppressed), -3 on the right side.
        let resets = |reset_on_suppressed| {
            let model = reward_model(1);
            let monitor = model.monitor();
            let options = PipelineOptions {
                reset_on_suppressed,
                ..PipelineOptions::PAPER
            };
            let mut p = Pipeline::from_parts(model, monitor, Box::new(Pending::default()), options);
            let outcomes: Vec<_> = [3.0, 0.0, -3.0, 0.0]
                .iter()
                .map(|&r| {
                    let o = p.step(&tr(r, &[0.0])).unwrap();
                    (o.alarm, o.suppressed)
                })
                .collect();
            assert_eq!(
                outcomes,
                [(false, true), (false, false), (true, false), (false, false)]
            );
            format!("{:?}", p.detector())
        };
        // The alarm's reset always happens; the suppressed detection's only when asked.
        assert!(resets(true).contains("resets: 2"), "{}", resets(true));
        assert!(resets(false).contains("resets: 1"), "{}", resets(false));
    }

    #[test]
    fn the_holdoff_merges_a_burst_into_one_alarm() {
        // Threshold 2 on a reward monitor (drift down): every -3 is a detection on the
        // drift's side. With a holdoff of 3 steps, an alarm at step 0 holds back the
        // detections at steps 1-3; step 4 alarms again; +3 (wrong side) is still suppressed.
        let run = |alarm_holdoff| {
            let model = reward_model(1);
            let monitor = model.monitor();
            let options = PipelineOptions {
                alarm_holdoff,
                ..PipelineOptions::PAPER
            };
            let mut p = Pipeline::from_parts(model, monitor, Box::new(Threshold(2.0)), options);
            let marks: String = [-3.0, -3.0, 3.0, -3.0, -3.0, 0.0, -3.0]
                .iter()
                .map(|&r| {
                    let o = p.step(&tr(r, &[0.0])).unwrap();
                    match (o.alarm, o.suppressed, o.held) {
                        (true, false, false) => 'A',
                        (false, true, false) => 's',
                        (false, false, true) => 'h',
                        (false, false, false) => '.',
                        _ => '?',
                    }
                })
                .collect();
            (marks, p.alarms(), p.held(), p.suppressed())
        };
        assert_eq!(run(0), ("AAsAA.A".to_string(), 5, 0, 1));
        assert_eq!(run(3), ("AhshA.h".to_string(), 2, 3, 1));
        // A fresh detector forgets the last alarm.
        let model = reward_model(1);
        let monitor = model.monitor();
        let options = PipelineOptions {
            alarm_holdoff: 100,
            ..PipelineOptions::PAPER
        };
        let mut p = Pipeline::from_parts(model, monitor, Box::new(Threshold(2.0)), options);
        assert!(p.step(&tr(-3.0, &[0.0])).unwrap().alarm);
        assert!(p.step(&tr(-3.0, &[0.0])).unwrap().held);
        p.reset_detector();
        assert!(p.step(&tr(-3.0, &[0.0])).unwrap().alarm);
        let too_long = PipelineOptions {
            alarm_holdoff: MAX_ALARM_HOLDOFF + 1,
            ..PipelineOptions::PAPER
        };
        assert!(
            too_long
                .validate()
                .unwrap_err()
                .to_string()
                .contains("alarm_holdoff")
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
        assert_eq!(err.reason().as_str(), "non_finite");
        assert_eq!(p.steps(), 0);
        // Warm-up: the first step of a 2-window gives no score.
        let o = p.step(&tr(1.0, &[0.0])).unwrap();
        assert_eq!((o.raw, o.score), (None, None));
    }
}
