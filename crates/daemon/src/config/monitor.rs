//! One `[[monitor]]` table: the model's source (a file, or AveStepRew's window and
//! reference), the detector, the pipeline's options, the agents it watches and its false-alarm
//! budget, checked as one when it is read.

use std::path::PathBuf;

use serde::Deserialize;

use envdrift_core::calibrate::{Budget, DetectorRequest};
use envdrift_core::detect::DetectorSpec;
use envdrift_core::monitor::{IncidentPolicy, ModelSource, PipelineOptions, RewardReference};
use envdrift_core::spec::MonitorSpec;

/// One `[[monitor]]`: its model's source, detector, options and the agents it watches.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "RawMonitorConfig")]
pub struct MonitorConfig {
    pub name: String,
    pub agents: Vec<String>,
    pub source: ModelSource,
    /// The detector at its defaults under the parameters written, before any calibration:
    /// what the configuration alone says.
    pub detector: DetectorSpec,
    /// The detector as written (its kind and the parameters named), from which the monitor's
    /// detector is chosen against the model's calibration at load
    /// (`envdrift_core::calibrate::choose_detector`: explicit, else calibrated, else default).
    pub detector_request: DetectorRequest,
    /// The monitor's own false-alarm budget: when the model is calibrated to another (or
    /// under other detection rules), the daemon recalibrates it at load from the reference
    /// the snapshot holds.
    pub false_alarm_every: Option<Budget>,
    /// False alarms a day for all the agents it watches (the whole fleet's, in a fleet): its
    /// own, or `[alarms]`'s when it states no budget of its own (`Config::from_toml` fills that
    /// in). The daemon turns it into an ARL0 from the measured step rates and recalibrates.
    pub daily_budget: Option<DailyBudget>,
    pub options: PipelineOptions,
    /// When its incidents resolve by themselves (`envdrift_core::monitor::incident`).
    pub incidents: IncidentPolicy,
}

impl MonitorConfig {
    /// The monitor as the core specifies one: what `envdrift replay` builds from its flags
    /// too, so the two load the same model and choose the same detector.
    pub fn spec(&self) -> MonitorSpec {
        MonitorSpec {
            source: self.source.clone(),
            detector: self.detector_request.clone(),
            options: self.options,
            false_alarm_every: self.false_alarm_every,
        }
    }
}

/// A monitor's daily false-alarm budget and whose it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DailyBudget {
    pub per_day: f64,
    /// `[alarms]`'s, shared with the other monitors that state none; else the monitor's own.
    pub shared: bool,
}

/// A `[[monitor]]` table as written: `model = "file"` or an `avg_reward` table.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMonitorConfig {
    name: String,
    #[serde(default = "all_agents")]
    agents: Vec<String>,
    model: Option<PathBuf>,
    avg_reward: Option<AvgRewardConfig>,
    detector: DetectorRequest,
    false_alarm_every: Option<Budget>,
    false_alarms_per_day: Option<f64>,
    #[serde(default)]
    options: PipelineOptions,
    #[serde(default)]
    incidents: IncidentPolicy,
}

impl TryFrom<RawMonitorConfig> for MonitorConfig {
    type Error = String;

    fn try_from(r: RawMonitorConfig) -> Result<Self, String> {
        let name = &r.name;
        let source = match (r.model, r.avg_reward) {
            (Some(_), Some(_)) => {
                return Err(format!(
                    "monitor `{name}`: set either `model` or `avg_reward`, not both"
                ));
            }
            (None, None) => {
                return Err(format!(
                    "monitor `{name}`: needs `model` (a model file) or `avg_reward`"
                ));
            }
            (Some(path), None) => ModelSource::File(path),
            (None, Some(a)) => ModelSource::AvgReward {
                window: a.window,
                reference: match (a.mu, a.sigma, a.reference) {
                    (Some(mu), Some(sigma), None) => RewardReference::Given { mu, sigma },
                    (None, None, Some(path)) => RewardReference::Run(path),
                    _ => {
                        return Err(format!(
                            "monitor `{name}`: avg_reward: give `mu` and `sigma`, or `reference` (a transition file), not both"
                        ));
                    }
                },
            },
        };
        let detector = r
            .detector
            .uncalibrated()
            .map_err(|e| format!("monitor `{name}`: detector: {e}"))?;
        if r.false_alarm_every.is_some() && r.false_alarms_per_day.is_some() {
            return Err(format!(
                "monitor `{name}`: set either `false_alarm_every` (steps between false alarms) or `false_alarms_per_day` (for all its agents, from their step rates), not both"
            ));
        }
        if let Some(f) = r.false_alarms_per_day {
            check_per_day(f).map_err(|e| format!("monitor `{name}`: false_alarms_per_day {e}"))?;
        }
        Ok(Self {
            name: r.name,
            agents: r.agents,
            source,
            detector,
            detector_request: r.detector,
            false_alarm_every: r.false_alarm_every,
            daily_budget: r.false_alarms_per_day.map(|per_day| DailyBudget {
                per_day,
                shared: false,
            }),
            options: r.options,
            incidents: r.incidents,
        })
    }
}

/// A daily budget must be a positive, finite number of alarms.
pub(super) fn check_per_day(f: f64) -> Result<(), String> {
    if f.is_finite() && f > 0.0 {
        Ok(())
    } else {
        Err(format!(
            "must be a positive, finite number of false alarms a day (e.g. 24, or 0.5 for one every two days), got {f}"
        ))
    }
}

pub(super) fn all_agents() -> Vec<String> {
    vec!["*".into()]
}

/// AveStepRew-W configured in place of a model file: the reference statistics are given, or
/// computed from a transition file of the training environment.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct AvgRewardConfig {
    window: usize,
    mu: Option<f64>,
    sigma: Option<f64>,
    reference: Option<PathBuf>,
}
