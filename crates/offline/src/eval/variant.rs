//! A variant of the experiment: a way of scoring and of turning detections into alarms
//! (the paper's, envdrift's defaults, one at a calibrated budget, or one named in a spec),
//! evaluated on the same fits.

use serde::Serialize;

use crate::train::Scoring;
use envdrift_core::detect::DetectorSpec;
use envdrift_core::monitor::PipelineOptions;

/// A way of scoring and of turning detections into alarms, evaluated on the same fits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Variant {
    pub name: String,
    #[serde(skip)]
    pub scoring: Scoring,
    /// The pipeline options (their seed is replaced by each run's).
    pub options: PipelineOptions,
    /// The detectors start from river's defaults (the paper's) rather than the parameters
    /// the evaluation runs them with (envdrift's defaults).
    pub river_detectors: bool,
    /// Detector parameters this variant sets, as `(detector, parameter, value)` in the
    /// detector's canonical name and river's spelling (`kswin.alpha=1e-4` in a spec), over
    /// those it starts from.
    pub detector_params: Vec<(String, String, String)>,
    /// A false-alarm budget (undrifted steps between false alarms): each model's detectors
    /// are calibrated to it (`envdrift_core::calibrate`) on the source's calibration run, or its
    /// reference run, under this variant's scoring and rules, as `envdrift calibrate` would.
    pub budget: Option<f64>,
}

impl Variant {
    /// The paper's method exactly: MSE of every step, no floor, current-value sign filter,
    /// every detection resets, river's detectors.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            scoring: Scoring::PAPER,
            options: PipelineOptions::PAPER,
            river_detectors: true,
            detector_params: Vec::new(),
            budget: None,
        }
    }

    /// envdrift's defaults: what `envdrift train` and the daemon use unless told otherwise.
    pub fn envdrift() -> Self {
        Self {
            name: "envdrift".into(),
            scoring: Scoring::DEFAULT,
            options: PipelineOptions::DEFAULT,
            river_detectors: false,
            detector_params: Vec::new(),
            budget: None,
        }
    }

    #[cfg(test)]
    pub(super) fn description_mentions_budget(&self) -> bool {
        self.describe()
            .contains("calibrated to one false alarm per")
    }

    pub fn describe(&self) -> String {
        let mut d = format!(
            "score {}; {}",
            self.scoring.describe(),
            self.options.describe()
        );
        d.push_str(if self.river_detectors {
            "; river's detectors"
        } else {
            "; envdrift's detectors"
        });
        for (det, k, v) in &self.detector_params {
            d.push_str(&format!("; {det} {k} = {v}"));
        }
        if let Some(b) = self.budget {
            d.push_str(&format!(
                "; detectors calibrated to one false alarm per {b} undrifted steps"
            ));
        }
        d
    }

    /// `spec` with the parameters this variant sets for its detector.
    pub fn detector(&self, spec: &DetectorSpec) -> Result<DetectorSpec, String> {
        let pairs: Vec<(String, String)> = self
            .detector_params
            .iter()
            .filter(|(d, ..)| d == spec.name())
            .map(|(_, k, v)| (k.clone(), v.clone()))
            .collect();
        let base = if self.river_detectors {
            DetectorSpec::river_for(spec.name())
        } else {
            Ok(spec.clone())
        };
        base.and_then(|b| b.with_params(&pairs))
            .map_err(|e| format!("variant `{}`: {e}", self.name))
    }

    /// A variant from `paper`, `envdrift`, or `NAME:key=value,...` over the paper's settings
    /// (`NAME:base=envdrift,...` starts from envdrift's). Keys: `score` (mse, ssr, nlpd),
    /// `floor` (fraction of the score's scale), `skip` (steps after a reset), `sign`
    /// (current, window-mean, off), `window` (the window mean's length), `reset` (true, false:
    /// whether a suppressed detection resets the detector), `compress` (the score's
    /// compression, a fraction of its scale; 0 for none), `hold` (the alarm holdoff, steps),
    /// `detectors` (river, envdrift: whose defaults the detectors start from), `budget` (a
    /// false-alarm budget the detectors are calibrated to, in undrifted steps per false
    /// alarm) and `DETECTOR.PARAMETER` (one detector parameter, e.g. `kswin.alpha`).
    pub fn parse(spec: &str) -> Result<Self, String> {
        match spec {
            "paper" => return Ok(Self::paper()),
            "envdrift" => return Ok(Self::envdrift()),
            _ => {}
        }
        let (name, rest) = spec.split_once(':').ok_or_else(|| {
            format!("variant `{spec}`: expected paper, envdrift or NAME:key=value,...")
        })?;
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(format!(
                "variant `{spec}`: the name must be letters, digits, '-', '_' or '.'"
            ));
        }
        let mut v = Self::paper();
        v.name = name.to_string();
        for kv in rest.split(',').filter(|s| !s.is_empty()) {
            let (k, val) = kv
                .split_once('=')
                .ok_or_else(|| format!("variant `{name}`: `{kv}` is not key=value"))?;
            let bad = |e: String| format!("variant `{name}`: {k}: {e}");
            match k {
                "base" => match val {
                    "paper" => {
                        v.scoring = Scoring::PAPER;
                        v.options = PipelineOptions::PAPER;
                        v.river_detectors = true;
                    }
                    "envdrift" => {
                        v.scoring = Scoring::DEFAULT;
                        v.options = PipelineOptions::DEFAULT;
                        v.river_detectors = false;
                    }
                    _ => return Err(bad(format!("`{val}` is not paper or envdrift"))),
                },
                "detectors" => match val {
                    "river" => v.river_detectors = true,
                    "envdrift" => v.river_detectors = false,
                    _ => return Err(bad(format!("`{val}` is not river or envdrift"))),
                },
                "score" => {
                    v.scoring.settings = v.scoring.settings.with_kind(val.parse().map_err(bad)?)
                }
                "floor" => {
                    v.scoring.floor = val
                        .parse::<f64>()
                        .ok()
                        .filter(|f| f.is_finite() && *f >= 0.0)
                        .ok_or_else(|| bad(format!("`{val}` is not a number >= 0")))?
                }
                "compress" => {
                    v.scoring.settings.compress = val
                        .parse::<f64>()
                        .ok()
                        .filter(|f| f.is_finite() && *f >= 0.0)
                        .ok_or_else(|| bad(format!("`{val}` is not a number >= 0")))?
                }
                "hold" => {
                    v.options.alarm_holdoff = val
                        .parse()
                        .map_err(|_| bad(format!("`{val}` is not a step count")))?
                }
                "skip" => {
                    v.scoring.settings.skip_after_reset = val
                        .parse()
                        .map_err(|_| bad(format!("`{val}` is not a step count")))?
                }
                "sign" => match val {
                    "off" => v.options.sign_filter = false,
                    rule => {
                        v.options.sign_filter = true;
                        v.options.sign_rule = rule.parse().map_err(bad)?;
                    }
                },
                "window" => {
                    v.options.sign_window = val
                        .parse()
                        .map_err(|_| bad(format!("`{val}` is not a step count")))?
                }
                "budget" => {
                    v.budget = Some(
                        val.parse::<envdrift_core::calibrate::Budget>()
                            .map_err(|e| bad(e.to_string()))?
                            .steps(),
                    )
                }
                "reset" => {
                    v.options.reset_on_suppressed = val
                        .parse()
                        .map_err(|_| bad(format!("`{val}` is not true or false")))?
                }
                _ => match k.split_once('.') {
                    // A detector's parameter, checked here so that a typo fails at once.
                    Some((det, param)) => {
                        let spec =
                            DetectorSpec::parse(det, &[(param.to_string(), val.to_string())])
                                .map_err(|e| format!("variant `{name}`: {k}: {e}"))?;
                        let det = spec.name().to_string();
                        v.detector_params
                            .retain(|(d, p, _)| !(*d == det && p == param));
                        v.detector_params
                            .push((det, param.to_string(), val.to_string()));
                    }
                    None => {
                        return Err(format!(
                            "variant `{name}`: unknown key `{k}` (known: base, detectors, budget, score, floor, compress, skip, sign, window, reset, hold, or DETECTOR.PARAMETER)"
                        ));
                    }
                },
            }
        }
        v.options
            .validate()
            .map_err(|e| e.to_string())
            .and_then(|()| v.scoring.settings.validate())
            .map_err(|e| format!("variant `{name}`: {e}"))?;
        Ok(v)
    }
}
