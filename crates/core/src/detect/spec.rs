use serde::{Deserialize, Serialize};

use super::{
    Adwin, AdwinParams, Alternative, Detector, DetectorContext, DetectorError, DriftDirection,
    Kswin, KswinParams, PageHinkley, PageHinkleyMode, PageHinkleyParams, ProbCusum,
    ProbCusumParams,
};

/// A detector and its parameters, by river's names. The defaults are envdrift's (river's,
/// with the changes each parameter struct names and docs/evaluation.md measures);
/// [`DetectorSpec::river_for`] gives river's own, which the paper ran with.
///
/// In TOML: `detector = { kind = "adwin", delta = 0.002 }`; on the command line:
/// `--detector adwin --param delta=0.002`. Both go through serde into the detector's own
/// parameter struct (beside the detector, with its defaults, `deny_unknown_fields`), so adding
/// a detector is a variant here, an arm in [`DetectorSpec::name`], [`DetectorSpec::default_for`]
/// and [`DetectorSpec::build`], and its own file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum DetectorSpec {
    PageHinkley(PageHinkleyParams),
    Adwin(AdwinParams),
    Kswin(KswinParams),
    ProbCusum(ProbCusumParams),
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

    /// A detector by CLI name with river's defaults (the authors' for Prob CUSUM): the
    /// paper's detectors, for `--paper-rules` and the evaluation's `paper` variant.
    pub fn river_for(name: &str) -> Result<Self, DetectorError> {
        Ok(match Self::default_for(name)? {
            DetectorSpec::PageHinkley(_) => DetectorSpec::PageHinkley(PageHinkleyParams::RIVER),
            DetectorSpec::Adwin(_) => DetectorSpec::Adwin(AdwinParams::RIVER),
            DetectorSpec::Kswin(_) => DetectorSpec::Kswin(KswinParams::RIVER),
            DetectorSpec::ProbCusum(_) => DetectorSpec::ProbCusum(ProbCusumParams::PAPER),
        })
    }

    /// A detector by CLI name with envdrift's defaults.
    pub fn default_for(name: &str) -> Result<Self, DetectorError> {
        Ok(match name {
            "page-hinkley" | "page_hinkley" | "ph" => DetectorSpec::PageHinkley(Default::default()),
            "adwin" => DetectorSpec::Adwin(Default::default()),
            "kswin" => DetectorSpec::Kswin(Default::default()),
            "prob-cusum" | "prob_cusum" => DetectorSpec::ProbCusum(Default::default()),
            other => return Err(DetectorError::UnknownDetector(other.to_string())),
        })
    }

    /// A detector by CLI name with `NAME=VALUE` overrides, for example `delta=0.05`. The
    /// pairs become the same table the configuration file gives (`auto` or an empty value:
    /// unset, so the detector follows the monitor) and are read by the same serde path.
    pub fn parse(name: &str, params: &[(String, String)]) -> Result<Self, DetectorError> {
        Self::default_for(name)?.with_params(params)
    }

    /// This detector with `NAME=VALUE` overrides over its parameters (as [`DetectorSpec::parse`]
    /// reads them); the parameters not named keep their values.
    pub fn with_params(&self, params: &[(String, String)]) -> Result<Self, DetectorError> {
        let values: Vec<(String, serde_json::Value)> = params
            .iter()
            .map(|(k, v)| (k.clone(), text_value(v)))
            .collect();
        self.with_values(&values)
    }

    /// This detector with parameters set to values as a configuration table holds them
    /// (`null`: unset, so the detector follows the monitor); the parameters not named keep
    /// their values. An error names the parameter at fault and, for an unknown one, the
    /// known ones.
    pub fn with_values(
        &self,
        params: &[(String, serde_json::Value)],
    ) -> Result<Self, DetectorError> {
        let detector = self.name();
        let mut table = match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => serde_json::Map::new(),
        };
        table.insert("kind".into(), detector.into());
        // One pair at a time, so an error names the pair at fault.
        for (key, value) in params {
            let mut one = table.clone();
            one.insert(key.clone(), value.clone());
            if let Err(e) = serde_json::from_value::<Self>(one.clone().into()) {
                let known = param_names(self);
                return Err(if known.iter().any(|k| k == key) {
                    DetectorError::BadValue {
                        detector,
                        name: key.clone(),
                        value: match value {
                            serde_json::Value::String(s) => s.clone(),
                            other => other.to_string(),
                        },
                        reason: e.to_string(),
                    }
                } else {
                    DetectorError::UnknownParam {
                        detector,
                        name: key.clone(),
                        known: known.join(", "),
                    }
                });
            }
            table = one;
        }
        serde_json::from_value(table.into()).map_err(|e| DetectorError::BadValue {
            detector,
            name: String::new(),
            value: String::new(),
            reason: e.to_string(),
        })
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
}

/// The parameter names a detector takes (river's spelling): its parameter struct's fields,
/// read off its serialisation, so there is no second list to keep in step.
fn param_names(spec: &DetectorSpec) -> Vec<String> {
    match serde_json::to_value(spec) {
        Ok(serde_json::Value::Object(m)) => m.keys().filter(|k| *k != "kind").cloned().collect(),
        _ => Vec::new(),
    }
}

/// A `--param` value as the JSON a configuration table would hold: a number when it reads as
/// one, null for `auto` or nothing (unset), text otherwise.
pub fn param_value(text: &str) -> serde_json::Value {
    text_value(text)
}

fn text_value(text: &str) -> serde_json::Value {
    let t = text.trim();
    if t.is_empty() || t == "auto" {
        return serde_json::Value::Null;
    }
    if let Ok(u) = t.parse::<u64>() {
        return u.into();
    }
    if let Ok(i) = t.parse::<i64>() {
        return i.into();
    }
    if let Some(n) = t.parse::<f64>().ok().and_then(serde_json::Number::from_f64) {
        return n.into();
    }
    t.into()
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
            for spec in [
                DetectorSpec::default_for(name),
                DetectorSpec::river_for(name),
            ] {
                let d = spec.unwrap().build(&ctx).unwrap();
                assert_eq!(d.name(), name);
            }
        }
    }

    #[test]
    fn river_defaults_are_rivers_and_envdrifts_differ_where_documented() {
        let river = |n| DetectorSpec::river_for(n).unwrap();
        let ours = |n| DetectorSpec::default_for(n).unwrap();
        // river 0.27's signatures (the authors' code for Prob CUSUM).
        assert_eq!(
            serde_json::to_value(river("kswin")).unwrap(),
            serde_json::json!({"kind": "kswin", "alpha": 0.005, "window_size": 100, "stat_size": 30, "seed": null})
        );
        assert_eq!(
            serde_json::to_value(river("adwin")).unwrap(),
            serde_json::json!({"kind": "adwin", "delta": 0.002, "clock": 32, "max_buckets": 5, "min_window_length": 5, "grace_period": 10})
        );
        assert_eq!(
            serde_json::to_value(river("page-hinkley")).unwrap(),
            serde_json::json!({"kind": "page-hinkley", "min_instances": 30, "delta": 0.005, "threshold": 50.0, "alpha": 1.0 - 1e-4, "mode": null})
        );
        assert_eq!(
            serde_json::to_value(river("prob-cusum")).unwrap(),
            serde_json::json!({"kind": "prob-cusum", "p_limit": 0.05, "mu": 0.0, "sigma": 1.0, "seed_size": 200, "alternative": null, "seed": null})
        );
        let differ = |n| {
            let (a, b) = (
                serde_json::to_value(ours(n)).unwrap(),
                serde_json::to_value(river(n)).unwrap(),
            );
            let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
                return Vec::new();
            };
            let mut keys: Vec<String> = a
                .iter()
                .filter(|(k, v)| b.get(*k) != Some(*v))
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            keys.sort();
            keys
        };
        assert_eq!(differ("kswin"), ["stat_size=100", "window_size=500"]);
        assert_eq!(differ("adwin"), ["delta=0.00002"]);
        assert_eq!(differ("page-hinkley"), ["threshold=100.0"]);
        assert_eq!(differ("prob-cusum"), ["p_limit=0.001"]);
        // A configuration table without a parameter takes envdrift's default.
        let t: DetectorSpec = serde_json::from_value(serde_json::json!({"kind": "kswin"})).unwrap();
        assert_eq!(t, ours("kswin"));
    }

    #[test]
    fn params_and_the_config_table_read_the_same() {
        let from_params = DetectorSpec::parse(
            "prob_cusum",
            &kv(&[
                ("p_limit", "0.01"),
                ("seed_size", "50"),
                ("alternative", "two_sided"),
                ("seed", " 9 "),
            ]),
        )
        .unwrap();
        let from_table: DetectorSpec = serde_json::from_str(
            r#"{"kind":"prob-cusum","p_limit":0.01,"seed_size":50,"alternative":"two-sided","seed":9}"#,
        )
        .unwrap();
        assert_eq!(from_params, from_table);
        let auto = DetectorSpec::parse("ph", &kv(&[("mode", "auto"), ("threshold", "7")])).unwrap();
        assert_eq!(
            auto,
            DetectorSpec::PageHinkley(PageHinkleyParams {
                threshold: 7.0,
                ..Default::default()
            })
        );
        // A field of the struct is a known name; a misspelling lists them all.
        let err = DetectorSpec::parse("kswin", &kv(&[("windowsize", "5")])).unwrap_err();
        assert_eq!(
            err.to_string(),
            "kswin: unknown parameter `windowsize` (known: alpha, seed, stat_size, window_size)"
        );
        let err = DetectorSpec::parse("kswin", &kv(&[("window_size", "-5")])).unwrap_err();
        assert!(matches!(err, DetectorError::BadValue { ref name, .. } if name == "window_size"));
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
