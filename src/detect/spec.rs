use serde::{Deserialize, Serialize};

use super::{
    Adwin, Detector, DetectorContext, DetectorError, DriftDirection, Kswin, PageHinkley, ProbCusum,
};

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

    /// Sets one parameter from its text form, by river's name (`delta=0.05`, `mode=up`).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), DetectorError> {
        let detector = self.name();
        let known = |names: &[&str]| DetectorError::UnknownParam {
            detector,
            name: key.to_string(),
            known: names.join(", "),
        };
        match self {
            DetectorSpec::PageHinkley(p) => match key {
                "min_instances" => p.min_instances = parse(detector, key, value)?,
                "delta" => p.delta = parse(detector, key, value)?,
                "threshold" => p.threshold = parse(detector, key, value)?,
                "alpha" => p.alpha = parse(detector, key, value)?,
                "mode" => {
                    p.mode = match value {
                        "up" => Some(PageHinkleyMode::Up),
                        "down" => Some(PageHinkleyMode::Down),
                        "both" => Some(PageHinkleyMode::Both),
                        "auto" | "" => None,
                        _ => {
                            return Err(bad(
                                detector,
                                key,
                                value,
                                "expected up, down, both or auto",
                            ));
                        }
                    }
                }
                _ => return Err(known(PAGE_HINKLEY_PARAMS)),
            },
            DetectorSpec::Adwin(p) => match key {
                "delta" => p.delta = parse(detector, key, value)?,
                "clock" => p.clock = parse(detector, key, value)?,
                "max_buckets" => p.max_buckets = parse(detector, key, value)?,
                "min_window_length" => p.min_window_length = parse(detector, key, value)?,
                "grace_period" => p.grace_period = parse(detector, key, value)?,
                _ => return Err(known(ADWIN_PARAMS)),
            },
            DetectorSpec::Kswin(p) => match key {
                "alpha" => p.alpha = parse(detector, key, value)?,
                "window_size" => p.window_size = parse(detector, key, value)?,
                "stat_size" => p.stat_size = parse(detector, key, value)?,
                "seed" => p.seed = Some(parse(detector, key, value)?),
                _ => return Err(known(KSWIN_PARAMS)),
            },
            DetectorSpec::ProbCusum(p) => match key {
                "p_limit" => p.p_limit = parse(detector, key, value)?,
                "mu" => p.mu = parse(detector, key, value)?,
                "sigma" => p.sigma = parse(detector, key, value)?,
                "seed_size" => p.seed_size = parse(detector, key, value)?,
                "alternative" => {
                    p.alternative = match value {
                        "greater" => Some(Alternative::Greater),
                        "less" => Some(Alternative::Less),
                        "two-sided" | "two_sided" => Some(Alternative::TwoSided),
                        "auto" | "" => None,
                        _ => {
                            return Err(bad(
                                detector,
                                key,
                                value,
                                "expected greater, less, two-sided or auto",
                            ));
                        }
                    }
                }
                "seed" => p.seed = Some(parse(detector, key, value)?),
                _ => return Err(known(PROB_CUSUM_PARAMS)),
            },
        }
        Ok(())
    }

    /// Checks the parameters and makes the running detector. Directions left unset follow
    /// `ctx.direction`; randomised detectors without their own `seed` use `ctx.seed`.
    pub fn build(&self, ctx: &DetectorContext) -> Result<Box<dyn Detector>, DetectorError> {
        Ok(match self {
            DetectorSpec::PageHinkley(p) => {
                let mode = p.mode.unwrap_or(match ctx.direction {
                    Some(DriftDirection::Up) => PageHinkleyMode::Up,
                    Some(DriftDirection::Down) => PageHinkleyMode::Down,
                    None => PageHinkleyMode::Both,
                });
                Box::new(PageHinkley::new(p, mode)?)
            }
            DetectorSpec::Adwin(p) => Box::new(Adwin::new(p)?),
            DetectorSpec::Kswin(p) => Box::new(Kswin::new(p, p.seed.unwrap_or(ctx.seed))?),
            DetectorSpec::ProbCusum(p) => {
                let alternative = p.alternative.unwrap_or(match ctx.direction {
                    Some(DriftDirection::Down) => Alternative::Less,
                    Some(DriftDirection::Up) | None => Alternative::Greater,
                });
                Box::new(ProbCusum::new(
                    p,
                    alternative,
                    ctx.reference.clone(),
                    p.seed.unwrap_or(ctx.seed),
                )?)
            }
        })
    }

    /// The parameter names this detector takes, river's spelling.
    pub fn param_names(&self) -> &'static [&'static str] {
        match self {
            DetectorSpec::PageHinkley(_) => PAGE_HINKLEY_PARAMS,
            DetectorSpec::Adwin(_) => ADWIN_PARAMS,
            DetectorSpec::Kswin(_) => KSWIN_PARAMS,
            DetectorSpec::ProbCusum(_) => PROB_CUSUM_PARAMS,
        }
    }
}

const PAGE_HINKLEY_PARAMS: &[&str] = &["min_instances", "delta", "threshold", "alpha", "mode"];
const ADWIN_PARAMS: &[&str] = &[
    "delta",
    "clock",
    "max_buckets",
    "min_window_length",
    "grace_period",
];
const KSWIN_PARAMS: &[&str] = &["alpha", "window_size", "stat_size", "seed"];
const PROB_CUSUM_PARAMS: &[&str] = &["p_limit", "mu", "sigma", "seed_size", "alternative", "seed"];

/// river's spelling of a Page-Hinkley mode.
pub(super) fn mode_name(mode: PageHinkleyMode) -> &'static str {
    match mode {
        PageHinkleyMode::Up => "up",
        PageHinkleyMode::Down => "down",
        PageHinkleyMode::Both => "both",
    }
}

/// The CLI spelling of a Prob CUSUM alternative.
pub(super) fn alternative_name(alt: Alternative) -> &'static str {
    match alt {
        Alternative::Greater => "greater",
        Alternative::Less => "less",
        Alternative::TwoSided => "two-sided",
    }
}

fn bad(detector: &'static str, name: &str, value: &str, reason: &str) -> DetectorError {
    DetectorError::BadValue {
        detector,
        name: name.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn parse<T>(detector: &'static str, name: &str, value: &str) -> Result<T, DetectorError>
where
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
{
    value
        .trim()
        .parse::<T>()
        .map_err(|e| bad(detector, name, value, &e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kv(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn parses_river_names_and_values() {
        let s =
            DetectorSpec::parse("page-hinkley", &kv(&[("delta", "0.05"), ("mode", "up")])).unwrap();
        assert_eq!(
            s,
            DetectorSpec::PageHinkley(PageHinkleyParams {
                delta: 0.05,
                mode: Some(PageHinkleyMode::Up),
                ..Default::default()
            })
        );
        let s = DetectorSpec::parse("kswin", &kv(&[("seed", "7"), ("stat_size", "20")])).unwrap();
        assert_eq!(
            s,
            DetectorSpec::Kswin(KswinParams {
                seed: Some(7),
                stat_size: 20,
                ..Default::default()
            })
        );
    }

    #[test]
    fn unknown_parameter_lists_the_known_ones() {
        let err = DetectorSpec::parse("adwin", &kv(&[("dleta", "0.1")])).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("dleta"), "{msg}");
        assert!(msg.contains("grace_period"), "{msg}");
    }

    #[test]
    fn bad_value_names_parameter_and_value() {
        let err = DetectorSpec::parse("adwin", &kv(&[("clock", "often")])).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("clock") && msg.contains("often"), "{msg}");
        let err = DetectorSpec::parse("page-hinkley", &kv(&[("mode", "sideways")])).unwrap_err();
        assert!(err.to_string().contains("sideways"));
    }

    #[test]
    fn unset_directions_follow_the_context() {
        let ph = DetectorSpec::default_for("page-hinkley").unwrap();
        let ctx = |direction| DetectorContext {
            direction,
            ..Default::default()
        };
        let mode_of = |d: &dyn Detector| {
            d.params()
                .into_iter()
                .find(|(k, _)| *k == "mode")
                .map(|(_, v)| v)
                .unwrap()
        };
        assert_eq!(
            mode_of(&*ph.build(&ctx(Some(DriftDirection::Up))).unwrap()),
            "up"
        );
        assert_eq!(
            mode_of(&*ph.build(&ctx(Some(DriftDirection::Down))).unwrap()),
            "down"
        );
        assert_eq!(mode_of(&*ph.build(&ctx(None)).unwrap()), "both");
        let pc = DetectorSpec::parse("prob-cusum", &kv(&[("seed_size", "0")])).unwrap();
        let alt_of = |d: &dyn Detector| {
            d.params()
                .into_iter()
                .find(|(k, _)| *k == "alternative")
                .map(|(_, v)| v)
                .unwrap()
        };
        assert_eq!(
            alt_of(&*pc.build(&ctx(Some(DriftDirection::Down))).unwrap()),
            "less"
        );
        assert_eq!(alt_of(&*pc.build(&ctx(None)).unwrap()), "greater");
    }

    #[test]
    fn every_detector_builds_with_defaults() {
        let ctx = DetectorContext {
            direction: Some(DriftDirection::Up),
            reference: Some((0..500).map(|i| (i as f64 * 0.37).sin()).collect()),
            seed: 1,
        };
        for name in ["page-hinkley", "adwin", "kswin", "prob-cusum"] {
            let d = DetectorSpec::default_for(name)
                .unwrap()
                .build(&ctx)
                .unwrap();
            assert_eq!(d.name(), name);
        }
    }

    #[test]
    fn toml_style_serde_round_trip() {
        let s = DetectorSpec::parse("adwin", &kv(&[("delta", "0.01")])).unwrap();
        let json = serde_json::to_string(&s).unwrap();
        assert!(json.contains("\"kind\":\"adwin\""), "{json}");
        let back: DetectorSpec = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
    }

    proptest::proptest! {
        /// Any valid parameter set on any finite stream, including huge values that overflow
        /// internal sums: no panic, and a non-finite value is rejected without effect.
        #[test]
        fn no_panic_on_any_valid_parameters_and_stream(
            kind in 0usize..4,
            small in 0u64..4,
            window in 2usize..40,
            frac in 0.01f64..0.99,
            xs in proptest::collection::vec(
                proptest::prop_oneof![-10.0f64..10.0, -1e300f64..1e300, proptest::strategy::Just(0.0)],
                0..400,
            ),
        ) {
            let kv = |pairs: &[(&str, String)]| -> Vec<(String, String)> {
                pairs.iter().map(|(k, v)| (k.to_string(), v.clone())).collect()
            };
            let (name, params) = match kind {
                0 => ("page-hinkley", kv(&[
                    ("min_instances", small.to_string()),
                    ("delta", frac.to_string()),
                    ("threshold", (frac * 10.0).to_string()),
                    ("alpha", frac.to_string()),
                ])),
                1 => ("adwin", kv(&[
                    ("delta", frac.to_string()),
                    ("clock", (small + 1).to_string()),
                    ("max_buckets", (small + 2).to_string()),
                    ("min_window_length", small.to_string()),
                    ("grace_period", small.to_string()),
                ])),
                2 => ("kswin", kv(&[
                    ("alpha", frac.to_string()),
                    ("window_size", window.to_string()),
                    ("stat_size", (window / 2).max(1).to_string()),
                ])),
                _ => ("prob-cusum", kv(&[
                    ("p_limit", frac.to_string()),
                    ("seed_size", small.to_string()),
                    ("alternative", ["greater", "less", "two-sided", "auto"][small as usize].to_string()),
                ])),
            };
            let ctx = DetectorContext {
                direction: None,
                reference: Some(vec![0.5, -1.0, 2.0, 0.0].into()),
                seed: small,
            };
            let mut d = DetectorSpec::parse(name, &params).unwrap().build(&ctx).unwrap();
            for &x in &xs {
                d.update(x).unwrap();
            }
            proptest::prop_assert!(d.update(f64::NAN).is_err());
            d.reset();
            for &x in &xs {
                d.update(x).unwrap();
            }
        }
    }
}
