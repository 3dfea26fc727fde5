//! The search for one detector's sensitivity parameter: the value at which the real pipeline,
//! fed bootstrapped undrifted episodes, raises alarms once per budget of steps.
//!
//! Each evaluation plays one resampled stream (the same seed every time: common random
//! numbers, so the count is a deterministic function of the parameter and the search cannot be
//! fooled by two streams' luck) through a fresh pipeline with the monitor's detection rules
//! (sign filter, holdoff, reset), and counts the alarms. The estimate is steps per alarm over
//! the stream. Two stages: a coarse one on a stream ten budgets long finds the neighbourhood,
//! a fine one on a stream forty budgets long (about 40 alarms at the answer, so a relative
//! standard error near 16%) settles it by safeguarded interpolation on the logarithm of the
//! run length. An independent stream, never used by the search, then checks the answer.

use std::sync::Arc;

use super::Budget;
use super::episodes::ReferenceEpisodes;
use crate::detect::{DetectorError, DetectorSpec, Quieter};
use crate::model::BootstrapCount;
use crate::monitor::{LoadedModel, Pipeline, PipelineError, PipelineOptions};

/// How long and how precisely the search runs. The defaults are what docs/detectors.md
/// measures; tests use shorter runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchSettings {
    /// Alarms the fine stage's stream holds at the answer (its length is this many budgets).
    pub expected_alarms: f64,
    /// The same for the coarse stage.
    pub coarse_alarms: f64,
    /// The shortest stream any stage plays.
    pub min_steps: u64,
    /// The answer's estimated steps per alarm may differ from the budget by this fraction.
    pub tolerance: f64,
    /// Runs of the detector the search may take, both stages together.
    pub max_evaluations: u32,
    /// Seed of the bootstrap's draws (and, mixed, of the randomised detectors).
    pub seed: u64,
}

impl Default for SearchSettings {
    fn default() -> Self {
        Self {
            expected_alarms: 40.0,
            coarse_alarms: 10.0,
            min_steps: 20_000,
            tolerance: 0.15,
            max_evaluations: 60,
            seed: 0,
        }
    }
}

/// What the search found for one detector.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchOutcome {
    /// The detector at the calibrated value.
    pub spec: DetectorSpec,
    pub param: &'static str,
    pub value: f64,
    /// Alarms over steps at the chosen value, on the search's stream.
    pub search: BootstrapCount,
    /// The same on an independent stream.
    pub check: BootstrapCount,
    pub evaluations: u32,
    /// Even at its most sensitive value the detector raised fewer alarms than the budget
    /// allows: it is set there (the shortest delay it has, within the budget) and the
    /// calibration warns, naming the count.
    pub at_most_sensitive: bool,
}

/// Why a detector could not be calibrated to the budget. Each names the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SearchError {
    #[error(
        "{detector}: even at its least sensitive ({param} = {value:e}) it raised {alarms} alarms in {steps} resampled undrifted steps (one per {per:.0}), more often than the budget of one per {budget} steps; this detector cannot meet the budget on this reference (is the reference from the environment the model was trained on?)",
        per = *steps as f64 / (*alarms).max(1) as f64
    )]
    BudgetTooLarge {
        detector: &'static str,
        param: &'static str,
        value: f64,
        alarms: u64,
        steps: u64,
        budget: f64,
    },
    #[error(transparent)]
    Detector(#[from] DetectorError),
    #[error("{0}")]
    Pipeline(String),
}

impl From<PipelineError> for SearchError {
    fn from(e: PipelineError) -> Self {
        SearchError::Pipeline(e.to_string())
    }
}

/// Reports each evaluation: the value tried and what it counted. Called from the thread that
/// runs the search.
pub trait SearchProgress: Sync {
    fn evaluated(&self, detector: &'static str, value: f64, count: BootstrapCount);
}

impl SearchProgress for () {
    fn evaluated(&self, _: &'static str, _: f64, _: BootstrapCount) {}
}

/// One detector's search over one reference.
pub(crate) struct Search<'a> {
    pub model: &'a Arc<LoadedModel>,
    pub episodes: &'a ReferenceEpisodes,
    pub rules: PipelineOptions,
    pub budget: Budget,
    pub settings: SearchSettings,
    pub progress: &'a dyn SearchProgress,
}

/// One evaluation's result: `f = ln(steps per alarm / budget)` (`+inf` with no alarm).
#[derive(Debug, Clone, Copy)]
struct Point {
    position: f64,
    f: f64,
    count: BootstrapCount,
}

impl Search<'_> {
    /// Alarms of `spec` over one stream of at most `max_steps`, stopping early past
    /// `stop_after` alarms (the estimate is then already precise, and too loud).
    fn count(
        &self,
        spec: &DetectorSpec,
        seed: u64,
        max_steps: u64,
        stop_after: u64,
    ) -> Result<BootstrapCount, SearchError> {
        let mut rules = self.rules;
        rules.seed = seed ^ 0x9e37_79b9_7f4a_7c15;
        let mut pipeline = Pipeline::new(Arc::clone(self.model), spec, rules)?;
        let mut stream = self.episodes.bootstrap(self.model, seed);
        let (mut alarms, mut steps, mut dropped) = (0u64, 0u64, 0u64);
        while steps < max_steps && alarms < stop_after {
            let (raw, end) = stream.next_step();
            let out = pipeline.step_scored(raw, end)?;
            alarms += u64::from(out.alarm);
            dropped += u64::from(out.suppressed || out.held);
            steps += 1;
        }
        Ok(BootstrapCount {
            alarms,
            steps,
            dropped,
        })
    }

    /// Runs the two stages and the check.
    pub(crate) fn run(&self, spec: &DetectorSpec) -> Result<SearchOutcome, SearchError> {
        let s = spec.sensitivity();
        let (loudest, quietest) = s.positions();
        let target = self.budget.steps();
        let evaluations = std::cell::Cell::new(0u32);
        let mut position = s.position_of(s.value).clamp(loudest, quietest);
        let mut step = match s.quieter {
            Quieter::Higher => std::f64::consts::LN_2,
            Quieter::Lower => std::f64::consts::LN_10,
        };
        let stages = [
            (self.settings.coarse_alarms, 1.5f64.ln(), 0.2),
            (
                self.settings.expected_alarms,
                (1.0 + self.settings.tolerance).ln(),
                0.005,
            ),
        ];
        let mut best: Option<Point> = None;
        for (alarms_at_answer, tol, width) in stages {
            let steps = ((alarms_at_answer * target).ceil() as u64).max(self.settings.min_steps);
            let stop_after = (4.0 * alarms_at_answer).ceil() as u64;
            let eval = |position: f64| -> Result<Point, SearchError> {
                let value = s.value_at(position);
                let count = self.count(
                    &spec.with_sensitivity(value)?,
                    self.settings.seed,
                    steps,
                    stop_after,
                )?;
                evaluations.set(evaluations.get() + 1);
                self.progress.evaluated(spec.name(), value, count);
                let f = match count.steps_per_alarm() {
                    Some(per) => (per / target).ln(),
                    None => f64::INFINITY,
                };
                Ok(Point { position, f, count })
            };
            let first = eval(position)?;
            let mut stage_best = first;
            if first.f.abs() > tol {
                // Bracket the budget: walk towards it, doubling the step.
                let (mut lo, mut hi) = if first.f < 0.0 {
                    let mut lo = first;
                    loop {
                        let p = eval((lo.position + step).min(quietest))?;
                        if p.f >= 0.0 {
                            break (lo, p);
                        }
                        if p.position >= quietest {
                            return Err(SearchError::BudgetTooLarge {
                                detector: spec.name(),
                                param: s.name,
                                value: s.value_at(quietest),
                                alarms: p.count.alarms,
                                steps: p.count.steps,
                                budget: target,
                            });
                        }
                        lo = p;
                        step *= 2.0;
                    }
                } else {
                    let mut hi = first;
                    loop {
                        let p = eval((hi.position - step).max(loudest))?;
                        if p.f < 0.0 {
                            break (p, hi);
                        }
                        if p.position <= loudest {
                            // Quieter than the budget even at its loudest: set it there.
                            return self.finish(spec, p, evaluations.get(), true);
                        }
                        hi = p;
                        step *= 2.0;
                    }
                };
                for p in [lo, hi] {
                    if p.f.abs() < stage_best.f.abs() {
                        stage_best = p;
                    }
                }
                // Narrow it: interpolate ln(run length) linearly where both ends have one,
                // kept off the ends so the bracket always shrinks; halve otherwise.
                while stage_best.f.abs() > tol
                    && hi.position - lo.position > width
                    && evaluations.get() < self.settings.max_evaluations
                {
                    let span = hi.position - lo.position;
                    let mid = if lo.f.is_finite() && hi.f.is_finite() && hi.f > lo.f {
                        let t = (-lo.f / (hi.f - lo.f)).clamp(0.15, 0.85);
                        lo.position + t * span
                    } else {
                        lo.position + 0.5 * span
                    };
                    let p = eval(mid)?;
                    if p.f.abs() < stage_best.f.abs()
                        || (p.f.abs() == stage_best.f.abs() && p.position > stage_best.position)
                    {
                        stage_best = p;
                    }
                    if p.f < 0.0 {
                        lo = p;
                    } else {
                        hi = p;
                    }
                }
                step = (hi.position - lo.position).max(0.05);
            } else {
                step = step.min(0.3);
            }
            position = stage_best.position;
            best = Some(stage_best);
        }
        let Some(best) = best else {
            return Err(SearchError::Pipeline("no stage ran".into()));
        };
        self.finish(spec, best, evaluations.get(), false)
    }

    /// The outcome at `best`, with the independent check run.
    fn finish(
        &self,
        spec: &DetectorSpec,
        best: Point,
        evaluations: u32,
        at_most_sensitive: bool,
    ) -> Result<SearchOutcome, SearchError> {
        let s = spec.sensitivity();
        let target = self.budget.steps();
        let value = s.value_at(best.position);
        let calibrated = spec.with_sensitivity(value)?;
        let check_steps =
            ((self.settings.expected_alarms * target).ceil() as u64).max(self.settings.min_steps);
        let check = self.count(
            &calibrated,
            self.settings.seed ^ 0x5eed_c4ec_0000_0001,
            check_steps,
            u64::MAX,
        )?;
        Ok(SearchOutcome {
            spec: calibrated,
            param: s.name,
            value,
            search: best.count,
            check,
            evaluations,
            at_most_sensitive,
        })
    }
}
