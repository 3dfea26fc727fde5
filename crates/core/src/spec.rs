//! One monitor as configured: where its model comes from, which detector it runs and with what
//! parameters, the pipeline's rules, and the false-alarm budget it is held to. `envdrift serve`
//! (a `[[monitor]]` table) and `envdrift replay` (its flags) both become a [`MonitorSpec`] and
//! build their monitor through it: the same model id, the same recalibration to
//! `false_alarm_every`, the same rule for the detector's parameters. A recording replayed with
//! the daemon's settings raises the alarms the daemon would.

use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use crate::calibrate::{
    Budget, CalibrateError, CalibrationRequest, DetectorChoice, DetectorRequest, EpisodesError,
    ReferenceEpisodes, SearchSettings, all_detectors, calibrate, calibration_rules,
    choose_detector,
};
use crate::detect::{DetectorError, DetectorSpec};
use crate::monitor::{LoadedModel, ModelSource, PipelineOptions, SourceError};

/// What a monitor is configured to be.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorSpec {
    pub source: ModelSource,
    /// The detector and the parameters given for it; the rest come from the model's
    /// calibration or the defaults ([`choose_detector`]).
    pub detector: DetectorRequest,
    pub options: PipelineOptions,
    /// One false alarm per this many undrifted steps: the model is recalibrated to it when its
    /// stored calibration is for another budget or other rules.
    pub false_alarm_every: Option<Budget>,
}

/// Why a monitor's model could not be recalibrated to its budget.
#[derive(Debug, thiserror::Error)]
pub enum RecalibrateError {
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The budget could not be met.
    #[error(transparent)]
    Calibrate(#[from] CalibrateError),
    #[error(
        "the model holds no calibration reference to calibrate from: calibrate the model file once with `envdrift calibrate --model FILE --reference UNDRIFTED.jsonl --false-alarm-every {0}` (or train it with --false-alarm-every); an avg_reward monitor needs `reference = FILE` rather than given mu and sigma"
    )]
    NoCalibrationReference(f64),
    #[error("the calibration reference: {0}")]
    Episodes(#[from] EpisodesError),
}

/// What a recalibration says as it goes, for the caller to log or print: what it is about to
/// do (it can take a minute), the calibration's warnings, and how long it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Note<'a> {
    Info(&'a str),
    Warning(&'a str),
}

impl MonitorSpec {
    /// The model as its source gives it, before any recalibration.
    pub fn load(&self) -> Result<Arc<LoadedModel>, SourceError> {
        self.source.load()
    }

    /// The model with the budget applied: as loaded without `false_alarm_every`, else
    /// [`recalibrate`](Self::recalibrate)d to it.
    pub fn load_calibrated(
        &self,
        note: &mut dyn FnMut(Note<'_>),
    ) -> Result<Arc<LoadedModel>, RecalibrateError> {
        let model = self.load()?;
        match self.false_alarm_every {
            Some(budget) => self.recalibrate(model, budget, note),
            None => Ok(model),
        }
    }

    /// The detector's parameters against `model`'s calibration: explicit, else calibrated,
    /// else default.
    pub fn choose(&self, model: &LoadedModel) -> Result<DetectorChoice, DetectorError> {
        choose_detector(
            &self.detector,
            model.snapshot.calibration.as_ref(),
            &self.options,
        )
    }

    /// `model` calibrated to `budget` under this monitor's rules: as it is when its
    /// calibration already is (same budget, same rules), else recalibrated from the reference
    /// values its snapshot holds (or, for AveStepRew from a reference run, that run's
    /// episodes), on one thread so a daemon's other work keeps its cores. Only the detector
    /// this monitor runs is calibrated, with its stored parameters: the others' thresholds
    /// would never be used, and each costs as much as this one (at 10^6 steps, seconds to
    /// minutes of the one thread). Blocking.
    pub fn recalibrate(
        &self,
        model: Arc<LoadedModel>,
        budget: Budget,
        note: &mut dyn FnMut(Note<'_>),
    ) -> Result<Arc<LoadedModel>, RecalibrateError> {
        let rules = &self.options;
        let (episodes, detectors, seed, sources) = match model.snapshot.calibration.as_ref() {
            Some(c) => {
                let same_rules = calibration_rules(c).is_some_and(|mut r| {
                    let mut want = *rules;
                    r.seed = 0;
                    want.seed = 0;
                    r == want
                });
                if c.budget == budget.steps() && same_rules {
                    return Ok(model);
                }
                note(Note::Info(&format!(
                    "recalibrating the model to one false alarm per {} steps (it is calibrated to {}{}); each detector runs over resampled reference episodes, which can take a minute",
                    budget.steps(),
                    c.budget,
                    if same_rules {
                        ""
                    } else {
                        " under other detection rules"
                    }
                )));
                let episodes = ReferenceEpisodes::from_values(
                    c.reference.values.clone(),
                    Some(c.reference.scored),
                )?;
                let detectors: Vec<DetectorSpec> = c
                    .detectors
                    .iter()
                    .filter_map(|d| c.detector(&d.detector).map(|(s, _)| s))
                    .collect();
                (episodes, detectors, c.seed, c.reference.sources.clone())
            }
            // AveStepRew from a reference run: its episodes, read again.
            None => match self.source.reference_run()? {
                Some(rows) => {
                    note(Note::Info(&format!(
                        "calibrating to one false alarm per {} steps on the reference run's episodes",
                        budget.steps()
                    )));
                    let episodes = ReferenceEpisodes::from_runs(&model, &[&rows])?;
                    (
                        episodes,
                        all_detectors(),
                        0,
                        vec![(self.source.describe(), String::new())],
                    )
                }
                None => return Err(RecalibrateError::NoCalibrationReference(budget.steps())),
            },
        };
        let detectors = if detectors.is_empty() {
            all_detectors()
        } else {
            detectors
        };
        let kind = self.detector.kind.as_str();
        let detectors = if detectors.iter().any(|d| d.name() == kind) {
            detectors.into_iter().filter(|d| d.name() == kind).collect()
        } else {
            detectors
        };
        let started = Instant::now();
        let request = CalibrationRequest {
            budget,
            detectors,
            rules: *rules,
            settings: SearchSettings {
                seed,
                ..Default::default()
            },
            threads: 1,
            sources,
            created_unix: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            progress: &(),
        };
        let out = calibrate(&model, &episodes, &request)?;
        for w in &out.warnings {
            note(Note::Warning(&format!("calibration: {w}")));
        }
        note(Note::Info(&format!(
            "recalibrated to one false alarm per {} steps in {:.1} s",
            budget.steps(),
            started.elapsed().as_secs_f64()
        )));
        let mut snapshot = model.snapshot.clone();
        snapshot.calibration = Some(out.calibration);
        Ok(LoadedModel::new(snapshot).map_err(SourceError::from)?)
    }
}
