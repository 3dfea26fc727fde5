//! A model's false-alarm calibration, as stored in its snapshot: the budget the operator chose,
//! how it was met, on what reference, and each detector's calibrated parameters. Made by
//! `crate::calibrate`; read by `inspect`, `replay`, `eval` and `serve`, which run each detector
//! at its calibrated parameters unless a parameter is given explicitly.
//!
//! Detector specifications and detection rules are stored as JSON text rather than as bincode
//! structures: bincode is not self-describing, so a parameter added to a detector in a later
//! release would make every older file undecodable; JSON with serde's defaults reads them.

use serde::{Deserialize, Serialize};

/// The calibration method this build writes; stored so a later method can tell its own
/// calibrations from this one's.
pub const CALIBRATION_METHOD: &str = "episode-bootstrap/1";

/// How a model's detectors were set to meet a false-alarm budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The budget: undrifted steps between false alarms (the ARL0 asked for).
    pub budget: f64,
    /// [`CALIBRATION_METHOD`] when written by this build.
    pub method: String,
    /// Seed of the bootstrap's draws and of the randomised detectors during the search.
    pub seed: u64,
    /// The detection rules the alarms were counted under (JSON of the pipeline options:
    /// sign filter, holdoff, ...): alarms, not raw detections, are what the budget limits.
    pub rules: String,
    /// The undrifted data the calibration resampled.
    pub reference: CalibrationReference,
    /// One entry per calibrated detector.
    pub detectors: Vec<CalibratedDetector>,
    /// What the calibration warned of (a reference too short for the budget, ...), kept so
    /// `inspect` can show it later.
    pub warnings: Vec<String>,
    /// Seconds since the Unix epoch when it was made.
    pub created_unix: u64,
}

/// The reference a calibration resampled: where it came from, its size, and its raw values,
/// kept so the daemon can recalibrate for another budget without the files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReference {
    /// Each source file's name (as given) and the SHA-256 of its bytes.
    pub sources: Vec<(String, String)>,
    pub episodes: u64,
    pub steps: u64,
    /// Steps that gave a score (the rest are warm-up or the steps skipped after a reset).
    pub scored: u64,
    pub values: CalibrationValues,
}

/// The reference's per-step values, episode by episode: what the bootstrap resamples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum CalibrationValues {
    /// Raw scores of a GP monitor (a function of one transition and its place in the
    /// episode); `NaN` marks a step that gives no score.
    Scores { lengths: Vec<u32>, values: Vec<f64> },
    /// Step rewards, for AveStepRew, whose score is a moving mean across episodes and so is
    /// recomputed over every resampled stream.
    Rewards { lengths: Vec<u32>, values: Vec<f64> },
}

impl CalibrationValues {
    /// Episode lengths and the values, whichever kind.
    pub fn parts(&self) -> (&[u32], &[f64]) {
        match self {
            CalibrationValues::Scores { lengths, values }
            | CalibrationValues::Rewards { lengths, values } => (lengths, values),
        }
    }

    /// The lengths add up to the values held, no episode is empty, and every value is finite
    /// (a score may be `NaN`, meaning none, but never infinite).
    pub fn validate(&self) -> Result<(), String> {
        let (lengths, values) = self.parts();
        let total: u64 = lengths.iter().map(|&l| u64::from(l)).sum();
        if total != values.len() as u64 {
            return Err(format!(
                "calibration reference: episode lengths add up to {total}, {} values held",
                values.len()
            ));
        }
        if lengths.contains(&0) {
            return Err("calibration reference: an episode of length 0".into());
        }
        let scores = matches!(self, CalibrationValues::Scores { .. });
        if let Some(i) = values
            .iter()
            .position(|v| v.is_infinite() || (!scores && v.is_nan()))
        {
            return Err(format!("calibration reference: value {i} is not finite"));
        }
        Ok(())
    }
}

/// One detector's calibrated parameters and what the search measured with them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedDetector {
    /// The detector's CLI name (`kswin`, ...).
    pub detector: String,
    /// The whole detector specification, calibrated parameter included (JSON).
    pub spec: String,
    /// The parameter the calibration set (river's name) and its value.
    pub param: String,
    pub value: f64,
    /// Alarms over bootstrapped steps at the chosen value, on the stream the search used.
    pub search: BootstrapCount,
    /// The same on an independent bootstrap stream the search never saw.
    pub check: BootstrapCount,
    /// Runs of the detector the search took.
    pub evaluations: u32,
}

/// Alarms counted over so many bootstrapped undrifted steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BootstrapCount {
    pub alarms: u64,
    pub steps: u64,
    /// Detections the detection rules did not raise as alarms (the sign filter's, the
    /// holdoff's): why a detector that fires may still not reach a small budget.
    pub dropped: u64,
}

impl BootstrapCount {
    /// Steps per alarm (the estimated ARL0); `None` with no alarm (it is then above `steps`).
    pub fn steps_per_alarm(&self) -> Option<f64> {
        (self.alarms > 0).then(|| self.steps as f64 / self.alarms as f64)
    }
}

impl Calibration {
    /// Checks what a snapshot's validation can: a positive finite budget, consistent
    /// reference values, and detector entries whose specifications parse.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.budget.is_finite() && self.budget >= 1.0) {
            return Err(format!(
                "calibration budget must be finite and at least 1 step, got {}",
                self.budget
            ));
        }
        self.reference.values.validate()?;
        for d in &self.detectors {
            let spec: crate::detect::DetectorSpec = serde_json::from_str(&d.spec)
                .map_err(|e| format!("calibrated detector {}: {e}", d.detector))?;
            if spec.name() != d.detector {
                return Err(format!(
                    "calibrated detector {} holds the specification of {}",
                    d.detector,
                    spec.name()
                ));
            }
        }
        Ok(())
    }

    /// The calibrated specification of detector `name`, if this calibration has one.
    pub fn detector(
        &self,
        name: &str,
    ) -> Option<(crate::detect::DetectorSpec, &CalibratedDetector)> {
        let d = self.detectors.iter().find(|d| d.detector == name)?;
        serde_json::from_str(&d.spec).ok().map(|s| (s, d))
    }
}
