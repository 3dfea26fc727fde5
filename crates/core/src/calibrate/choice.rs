//! Which parameters a monitor's detector runs with: the one rule `replay`, `eval` and `serve`
//! share. A parameter given explicitly (configuration, `--param`) wins; otherwise the model's
//! calibration sets the detector's sensitivity; otherwise envdrift's defaults hold. Every case
//! where the calibration is not used although the model has one is said in a note.

use serde::Deserialize;

use super::calibration_rules;
use crate::detect::{DetectorError, DetectorSpec};
use crate::model::Calibration;
use crate::monitor::PipelineOptions;

/// A detector as asked for: its kind, and the parameters given explicitly.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DetectorRequest {
    /// The CLI name (`page-hinkley`, `adwin`, `kswin`, `prob-cusum`).
    pub kind: String,
    /// Parameters named explicitly, by river's names, as the configuration's table holds
    /// them (`null` for `auto`).
    pub explicit: Vec<(String, serde_json::Value)>,
    /// river's defaults under the explicit parameters (the paper's detectors) instead of
    /// envdrift's; a calibration is then not used.
    pub river: bool,
}

impl DetectorRequest {
    /// A request from the command line's `--detector NAME --param K=V ...`.
    pub fn from_params(kind: &str, params: &[(String, String)]) -> Self {
        Self {
            kind: kind.to_string(),
            explicit: params
                .iter()
                .map(|(k, v)| (k.clone(), crate::detect::param_value(v)))
                .collect(),
            river: false,
        }
    }

    /// The detector with no calibration: the defaults under the explicit parameters.
    pub fn uncalibrated(&self) -> Result<DetectorSpec, DetectorError> {
        let base = if self.river {
            DetectorSpec::river_for(&self.kind)?
        } else {
            DetectorSpec::default_for(&self.kind)?
        };
        base.with_values(&self.explicit)
    }

    /// Whether the detector's sensitivity parameter is among the explicit ones.
    fn names_sensitivity(&self, spec: &DetectorSpec) -> Option<f64> {
        let name = spec.sensitivity().name;
        self.explicit
            .iter()
            .any(|(k, _)| k == name)
            .then(|| spec.sensitivity().value)
    }
}

/// `detector = { kind = "kswin", alpha = 0.001 }`: the kind and the keys written.
impl<'de> Deserialize<'de> for DetectorRequest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut table = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
        let kind = match table.remove("kind") {
            Some(serde_json::Value::String(k)) => k,
            Some(other) => {
                return Err(serde::de::Error::custom(format!(
                    "detector `kind` must be a name (page-hinkley, adwin, kswin or prob-cusum), got {other}"
                )));
            }
            None => {
                return Err(serde::de::Error::custom(
                    "detector needs a `kind` (page-hinkley, adwin, kswin or prob-cusum)",
                ));
            }
        };
        let request = Self {
            kind,
            explicit: table.into_iter().collect(),
            river: false,
        };
        request
            .uncalibrated()
            .map_err(|e| serde::de::Error::custom(e.to_string()))?;
        Ok(request)
    }
}

/// Where the detector's sensitivity parameter came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamOrigin {
    /// The model's calibration, to this budget (steps between false alarms).
    Calibrated { budget: f64 },
    /// Given explicitly.
    Explicit,
    /// The detector's defaults (envdrift's, or river's for the paper's rules).
    Default,
}

impl ParamOrigin {
    pub fn name(&self) -> &'static str {
        match self {
            ParamOrigin::Calibrated { .. } => "calibrated",
            ParamOrigin::Explicit => "explicit",
            ParamOrigin::Default => "default",
        }
    }
}

/// The detector a monitor runs, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorChoice {
    pub spec: DetectorSpec,
    pub origin: ParamOrigin,
    /// What a user should know about the choice: an explicit value overriding the
    /// calibration, a calibration that does not apply, ...
    pub notes: Vec<String>,
}

impl DetectorChoice {
    /// One line for logs and command output: `kswin alpha = 1.2e-5 (calibrated: one false
    /// alarm per 100000 undrifted steps)`.
    pub fn describe(&self) -> String {
        let s = self.spec.sensitivity();
        let why = match self.origin {
            ParamOrigin::Calibrated { budget } => {
                format!("calibrated: one false alarm per {budget} undrifted steps")
            }
            ParamOrigin::Explicit => "given explicitly".into(),
            ParamOrigin::Default => "default, not calibrated".into(),
        };
        format!("{} {} = {:e} ({why})", self.spec.name(), s.name, s.value)
    }
}

/// The detector `request` runs with on a model calibrated as `calibration` (if at all), under
/// `rules`.
pub fn choose_detector(
    request: &DetectorRequest,
    calibration: Option<&Calibration>,
    rules: &PipelineOptions,
) -> Result<DetectorChoice, DetectorError> {
    let configured = request.uncalibrated()?;
    let mut notes = Vec::new();
    // Where the sensitivity comes from when the calibration is not used.
    let uncalibrated = match request.names_sensitivity(&configured) {
        Some(_) => ParamOrigin::Explicit,
        None => ParamOrigin::Default,
    };
    let Some(c) = calibration else {
        return Ok(DetectorChoice {
            spec: configured,
            origin: uncalibrated,
            notes,
        });
    };
    let s = configured.sensitivity();
    if request.river {
        notes.push(format!(
            "the paper's rules run river's detectors: the model's calibration (one false alarm per {} steps) is not used",
            c.budget
        ));
        return Ok(DetectorChoice {
            origin: uncalibrated,
            spec: configured,
            notes,
        });
    }
    let Some((calibrated, entry)) = c.detector(configured.name()) else {
        notes.push(format!(
            "the model's calibration (one false alarm per {} steps) has no {}: it runs at {} = {:e}, not calibrated",
            c.budget,
            configured.name(),
            s.name,
            s.value
        ));
        return Ok(DetectorChoice {
            origin: uncalibrated,
            spec: configured,
            notes,
        });
    };
    if let Some(v) = request.names_sensitivity(&configured) {
        notes.push(format!(
            "{} {} = {v:e} given explicitly overrides the calibrated {:e} (one false alarm per {} steps)",
            configured.name(),
            s.name,
            entry.value,
            c.budget
        ));
        return Ok(DetectorChoice {
            spec: configured,
            origin: ParamOrigin::Explicit,
            notes,
        });
    }
    if !calibrated.same_but_sensitivity(&configured) {
        notes.push(format!(
            "the model's {} was calibrated with other parameters ({}) than configured ({}): the calibration does not apply, it runs at {} = {:e}; recalibrate with these parameters (`envdrift calibrate --param ...`)",
            configured.name(),
            params_text(&calibrated),
            params_text(&configured),
            s.name,
            s.value
        ));
        return Ok(DetectorChoice {
            spec: configured,
            origin: ParamOrigin::Default,
            notes,
        });
    }
    if let Some(assumed) = calibration_rules(c) {
        let (mut a, mut r) = (assumed, *rules);
        a.seed = 0;
        r.seed = 0;
        if a != r {
            notes.push(format!(
                "calibrated under the detection rules \"{}\", runs under \"{}\": the realized false-alarm rate may differ from one per {} steps; recalibrate under these rules",
                assumed.describe(),
                rules.describe(),
                c.budget
            ));
        }
    }
    Ok(DetectorChoice {
        spec: calibrated,
        origin: ParamOrigin::Calibrated { budget: c.budget },
        notes,
    })
}

/// A detector's parameters as `name=value` pairs, for notes.
fn params_text(spec: &DetectorSpec) -> String {
    match serde_json::to_value(spec) {
        Ok(serde_json::Value::Object(m)) => m
            .iter()
            .filter(|(k, _)| *k != "kind")
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(", "),
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{
        BootstrapCount, CALIBRATION_METHOD, CalibratedDetector, CalibrationReference,
        CalibrationValues,
    };

    fn calibration(specs: &[DetectorSpec]) -> Calibration {
        let count = BootstrapCount {
            alarms: 40,
            steps: 400_000,
            dropped: 3,
        };
        Calibration {
            budget: 10_000.0,
            method: CALIBRATION_METHOD.into(),
            seed: 0,
            rules: serde_json::to_string(&PipelineOptions::DEFAULT).unwrap(),
            reference: CalibrationReference {
                sources: vec![],
                episodes: 1,
                steps: 1,
                scored: 1,
                values: CalibrationValues::Scores {
                    lengths: vec![1],
                    values: vec![0.5],
                },
            },
            detectors: specs
                .iter()
                .map(|s| CalibratedDetector {
                    detector: s.name().into(),
                    spec: serde_json::to_string(s).unwrap(),
                    param: s.sensitivity().name.into(),
                    value: s.sensitivity().value,
                    search: count,
                    check: count,
                    evaluations: 9,
                })
                .collect(),
            warnings: vec![],
            created_unix: 0,
        }
    }

    fn kswin_at(alpha: f64) -> DetectorSpec {
        DetectorSpec::default_for("kswin")
            .unwrap()
            .with_sensitivity(alpha)
            .unwrap()
    }

    #[test]
    fn the_calibration_sets_the_sensitivity_unless_it_is_given() {
        let c = calibration(&[kswin_at(3e-6)]);
        let rules = PipelineOptions::DEFAULT;
        let plain = DetectorRequest::from_params("kswin", &[]);
        let got = choose_detector(&plain, Some(&c), &rules).unwrap();
        assert_eq!(got.spec, kswin_at(3e-6));
        assert_eq!(got.origin, ParamOrigin::Calibrated { budget: 10_000.0 });
        assert!(got.notes.is_empty(), "{:?}", got.notes);
        assert!(
            got.describe().contains("alpha = 3e-6"),
            "{}",
            got.describe()
        );

        // An explicit value wins, and says so.
        let given = DetectorRequest::from_params("kswin", &[("alpha".into(), "0.01".into())]);
        let got = choose_detector(&given, Some(&c), &rules).unwrap();
        assert_eq!(got.spec, kswin_at(0.01));
        assert_eq!(got.origin, ParamOrigin::Explicit);
        assert!(
            got.notes[0].contains("overrides the calibrated 3e-6"),
            "{:?}",
            got.notes
        );

        // Without a calibration: the defaults, or what was given.
        let got = choose_detector(&plain, None, &rules).unwrap();
        assert_eq!(
            (got.spec, got.origin),
            (kswin_at(0.005), ParamOrigin::Default)
        );
        let got = choose_detector(&given, None, &rules).unwrap();
        assert_eq!(got.origin, ParamOrigin::Explicit);
    }

    #[test]
    fn a_calibration_that_does_not_apply_is_not_used_and_says_why() {
        let c = calibration(&[kswin_at(3e-6)]);
        let rules = PipelineOptions::DEFAULT;
        // Another window: the calibrated alpha was for 500.
        let other = DetectorRequest::from_params("kswin", &[("window_size".into(), "200".into())]);
        let got = choose_detector(&other, Some(&c), &rules).unwrap();
        assert_eq!(got.origin, ParamOrigin::Default);
        assert_eq!(got.spec.sensitivity().value, 0.005);
        assert!(got.notes[0].contains("window_size=500"), "{:?}", got.notes);
        assert!(got.notes[0].contains("window_size=200"), "{:?}", got.notes);
        // A detector the calibration lacks.
        let ph = DetectorRequest::from_params("page-hinkley", &[]);
        let got = choose_detector(&ph, Some(&c), &rules).unwrap();
        assert_eq!(got.origin, ParamOrigin::Default);
        assert!(
            got.notes[0].contains("has no page-hinkley"),
            "{:?}",
            got.notes
        );
        // The paper's rules run river's detectors.
        let river = DetectorRequest {
            river: true,
            ..DetectorRequest::from_params("kswin", &[])
        };
        let got = choose_detector(&river, Some(&c), &rules).unwrap();
        assert_eq!(got.spec, DetectorSpec::river_for("kswin").unwrap());
        assert!(got.notes[0].contains("not used"), "{:?}", got.notes);
        // Other detection rules than calibrated under: used, with a note.
        let got = choose_detector(
            &DetectorRequest::from_params("kswin", &[]),
            Some(&c),
            &PipelineOptions::PAPER,
        )
        .unwrap();
        assert_eq!(got.origin, ParamOrigin::Calibrated { budget: 10_000.0 });
        assert!(got.notes[0].contains("may differ"), "{:?}", got.notes);
    }

    #[test]
    fn reads_a_configuration_table() {
        let r: DetectorRequest =
            serde_json::from_str(r#"{"kind": "adwin", "delta": 0.001}"#).unwrap();
        assert_eq!(r.kind, "adwin");
        assert_eq!(r.explicit, vec![("delta".into(), serde_json::json!(0.001))]);
        for (bad, says) in [
            (r#"{"delta": 0.001}"#, "needs a `kind`"),
            (r#"{"kind": 3}"#, "must be a name"),
            (
                r#"{"kind": "adwin", "dleta": 1}"#,
                "unknown parameter `dleta`",
            ),
            (r#"{"kind": "adwin", "delta": "x"}"#, "delta"),
        ] {
            let err = serde_json::from_str::<DetectorRequest>(bad).unwrap_err();
            assert!(err.to_string().contains(says), "{bad}: {err}");
        }
    }
}
