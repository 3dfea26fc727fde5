use serde::{Deserialize, Serialize};

use super::{Detector, DetectorContext, DetectorError};

/// A detector and its parameters, by river's names and with river's defaults.
///
/// In TOML: `detector = { kind = "adwin", delta = 0.002 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum DetectorSpec {
    PageHinkley(PageHinkleyParams),
    Adwin(AdwinParams),
    Kswin(KswinParams),
    ProbCusum(ProbCusumParams),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PageHinkleyMode {
    Up,
    Down,
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Alternative {
    Greater,
    Less,
    TwoSided,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PageHinkleyParams {
    pub min_instances: u64,
    pub delta: f64,
    pub threshold: f64,
    pub alpha: f64,
    /// `None`: follow the monitor's drift direction, or river's `both` when there is none.
    pub mode: Option<PageHinkleyMode>,
}

impl Default for PageHinkleyParams {
    fn default() -> Self {
        Self {
            min_instances: 30,
            delta: 0.005,
            threshold: 50.0,
            alpha: 1.0 - 1e-4,
            mode: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdwinParams {
    pub delta: f64,
    pub clock: u64,
    pub max_buckets: usize,
    pub min_window_length: u64,
    pub grace_period: u64,
}

impl Default for AdwinParams {
    fn default() -> Self {
        Self {
            delta: 0.002,
            clock: 32,
            max_buckets: 5,
            min_window_length: 5,
            grace_period: 10,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KswinParams {
    pub alpha: f64,
    pub window_size: usize,
    pub stat_size: usize,
    /// `None`: the context's seed.
    pub seed: Option<u64>,
}

impl Default for KswinParams {
    fn default() -> Self {
        Self {
            alpha: 0.005,
            window_size: 100,
            stat_size: 30,
            seed: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProbCusumParams {
    pub p_limit: f64,
    /// Reference mean of the values fed in (0 for normalised scores).
    pub mu: f64,
    /// Reference standard deviation of the values fed in (1 for normalised scores).
    pub sigma: f64,
    /// How many reference values seed the running sum, drawn without replacement, at start
    /// and after every alarm (the authors used 200).
    pub seed_size: usize,
    /// `None`: follow the monitor's drift direction, or `greater` when there is none.
    pub alternative: Option<Alternative>,
    /// `None`: the context's seed.
    pub seed: Option<u64>,
}

impl Default for ProbCusumParams {
    fn default() -> Self {
        Self {
            p_limit: 0.05,
            mu: 0.0,
            sigma: 1.0,
            seed_size: 200,
            alternative: None,
            seed: None,
        }
    }
}

impl DetectorSpec {
    /// The CLI name: `page-hinkley`, `adwin`, `kswin`, `prob-cusum`.
    pub fn name(&self) -> &'static str {
        match self {
            DetectorSpec::PageHinkley(_) => "page-hinkley",
            DetectorSpec::Adwin(_) => "adwin",
            DetectorSpec::Kswin(_) => "kswin",
            DetectorSpec::ProbCusum(_) => "prob-cusum",
        }
    }

    /// A detector by CLI name with river's defaults.
    pub fn default_for(name: &str) -> Result<Self, DetectorError> {
        Ok(match name {
            "page-hinkley" | "page_hinkley" | "ph" => DetectorSpec::PageHinkley(Default::default()),
            "adwin" => DetectorSpec::Adwin(Default::default()),
            "kswin" => DetectorSpec::Kswin(Default::default()),
            "prob-cusum" | "prob_cusum" => DetectorSpec::ProbCusum(Default::default()),
            other => return Err(DetectorError::UnknownDetector(other.to_string())),
        })
    }

    /// A detector by CLI name with `NAME=VALUE` overrides, for example `delta=0.05`.
    pub fn parse(name: &str, params: &[(String, String)]) -> Result<Self, DetectorError> {
        let mut spec = Self::default_for(name)?;
        for (key, value) in params {
            spec.set(key, value)?;
        }
        Ok(spec)
    }

    /// Sets one parameter from its text form.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), DetectorError> {
        todo_build::set(self, key, value)
    }

    /// Checks the parameters and makes the running detector.
    pub fn build(&self, ctx: &DetectorContext) -> Result<Box<dyn Detector>, DetectorError> {
        todo_build::build(self, ctx)
    }
}

/// Placeholder until the detector implementations land (issue 2); replaced, not shipped.
mod todo_build {
    use super::*;

    pub fn set(spec: &mut DetectorSpec, key: &str, _value: &str) -> Result<(), DetectorError> {
        Err(DetectorError::UnknownParam {
            detector: spec.name(),
            name: key.to_string(),
            known: String::new(),
        })
    }

    pub fn build(
        spec: &DetectorSpec,
        _ctx: &DetectorContext,
    ) -> Result<Box<dyn Detector>, DetectorError> {
        Err(DetectorError::UnknownDetector(spec.name().to_string()))
    }
}
