//! False alarms at the rate the operator chooses: each detector's threshold set so that, on
//! undrifted data like the reference, the monitor raises one alarm per `budget` steps (the
//! average run length to a false alarm, ARL0, in change-detection terms).
//!
//! # Method: an episode bootstrap through the real pipeline
//!
//! The reference's undrifted runs are scored by the model once and cut into episodes. A
//! resampled stream draws whole episodes uniformly with replacement and plays them end to end
//! through a fresh [`Pipeline`](crate::monitor::Pipeline) with the monitor's own detection
//! rules (normalisation, sign filter, holdoff, the detector's reset after an alarm), so what is
//! counted is exactly what the daemon would raise. For each detector one parameter sets the
//! rate ([`crate::detect::Sensitivity`]); a two-stage search ([`search`](SearchSettings))
//! finds the value at which the stream's steps per alarm equal the budget, and an independent
//! stream checks it.
//!
//! Why this and not a formula: the score stream is neither independent nor Gaussian (errors
//! come in runs within an episode, the tails are heavy), and the detectors' own rules
//! (ADWIN's clock, KSWIN's sampling, the holdoff) change their run length in ways no closed
//! form follows. Alibi Detect calibrates its online detectors the same way, by simulating the
//! detector on resampled reference data.
//!
//! # What it assumes, and its limits
//!
//! Production's undrifted episodes are independent draws from the distribution the
//! reference's episodes came from (same policy, same environment, same model). Resampling
//! makes streams as long as the budget needs, but it can only recombine episodes it has: an
//! episode kind rarer than about one in `episodes` is likely missing from the reference, and
//! if such episodes cause false alarms the realized rate is higher than calibrated. So a
//! budget longer than the reference ([`CalibrationWarning::LongerThanReference`]) is warned
//! of, with the numbers, and one beyond [`MAX_EXTRAPOLATION`] times it is refused.

mod budget;
mod choice;
mod episodes;
mod search;

pub use budget::{Budget, BudgetError, DEFAULT_BUDGET, MAX_BUDGET, MIN_BUDGET};
pub use choice::{DetectorChoice, DetectorRequest, ParamOrigin, choose_detector};
pub use episodes::{EpisodesError, ReferenceEpisodes};
pub use search::{SearchError, SearchOutcome, SearchProgress, SearchSettings};

use std::sync::{Arc, Mutex};

use crate::detect::DetectorSpec;
use crate::model::{
    BootstrapCount, CALIBRATION_METHOD, CalibratedDetector, Calibration, CalibrationReference,
};
use crate::monitor::{LoadedModel, PipelineOptions};

/// Fewer reference episodes than this cannot be resampled meaningfully: refused.
pub const MIN_EPISODES: usize = 5;
/// Fewer than this are warned of: the bootstrap then recombines few distinct pieces.
pub const FEW_EPISODES: usize = 30;
/// A budget more than this many times the reference's length is refused: the calibration
/// would rest on recombinations alone.
pub const MAX_EXTRAPOLATION: f64 = 1000.0;

/// What a calibration is asked to do.
pub struct CalibrationRequest<'a> {
    pub budget: Budget,
    /// The detectors to calibrate, each with every parameter but its sensitivity as it will
    /// run (default: the four at envdrift's defaults, [`all_detectors`]).
    pub detectors: Vec<DetectorSpec>,
    /// The detection rules the monitor will run with: alarms under these rules are counted.
    pub rules: PipelineOptions,
    pub settings: SearchSettings,
    /// Detectors calibrated at once (each search runs on one thread).
    pub threads: usize,
    /// Each reference file's name and SHA-256, for the record.
    pub sources: Vec<(String, String)>,
    /// Seconds since the Unix epoch, for the record (the core reads no clock).
    pub created_unix: u64,
    pub progress: &'a dyn SearchProgress,
}

/// The four detectors at envdrift's defaults.
pub fn all_detectors() -> Vec<DetectorSpec> {
    ["page-hinkley", "adwin", "kswin", "prob-cusum"]
        .iter()
        .filter_map(|n| DetectorSpec::default_for(n).ok())
        .collect()
}

/// What a calibration warns of: it went ahead, and the warning is stored with it.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationWarning {
    /// The budget is longer than the reference: the calibration extrapolates.
    LongerThanReference {
        budget: f64,
        steps: usize,
        episodes: usize,
        mean_len: f64,
    },
    /// Few episodes to resample.
    FewEpisodes { episodes: usize },
    /// KSWIN at a budget within [`KSWIN_REFERENCE_FACTOR`] of the reference's length: its
    /// `alpha` is then so small that only rare whole-episode events make it fire, and a
    /// reference that short shows too few of them to calibrate on.
    KswinShortReference { budget: f64, steps: usize },
    /// A detector could not be calibrated to the budget; it keeps its parameters.
    NotCalibrated { detector: String, reason: String },
    /// A detector raised fewer alarms than the budget allows even at its most sensitive
    /// value, and is set there.
    AtMostSensitive {
        detector: String,
        param: String,
        value: f64,
        count: BootstrapCount,
        budget: f64,
    },
    /// The independent check stream's steps per alarm differ from the search's by more than
    /// a factor of two: the detector's run lengths vary widely on this reference.
    Unstable {
        detector: String,
        search: BootstrapCount,
        check: BootstrapCount,
    },
}

impl std::fmt::Display for CalibrationWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibrationWarning::LongerThanReference {
                budget,
                steps,
                episodes,
                mean_len,
            } => write!(
                f,
                "a budget of {budget} steps between false alarms is {:.1}x the reference ({steps} undrifted steps in {episodes} episodes): the calibration resamples its episodes and cannot show an episode kind rarer than about 1 in {episodes}; to verify the budget, record at least {budget} undrifted steps (about {:.0} episodes) and pass them to `envdrift calibrate --reference`",
                budget / *steps as f64,
                budget / mean_len.max(1.0)
            ),
            CalibrationWarning::KswinShortReference { budget, steps } => write!(
                f,
                "kswin at a budget of {budget} steps from {steps} reference steps: this close to the reference's length its alpha is tiny and only rare, whole-episode events make it fire, which a reference this short under-represents (measured on Pendulum at 10^5: 2.10x the budget in fresh undrifted steps when calibrated on 100,000 steps, 1.10x on 400,000; docs/evaluation.md); calibrate kswin on at least {:.0} undrifted steps",
                budget * KSWIN_REFERENCE_FACTOR
            ),
            CalibrationWarning::FewEpisodes { episodes } => write!(
                f,
                "the reference holds {episodes} episodes (fewer than {FEW_EPISODES}): the bootstrap recombines few distinct pieces, so the realized false-alarm rate may differ from the budget by more than its usual 0.5-2x"
            ),
            CalibrationWarning::NotCalibrated { detector, reason } => {
                write!(f, "{detector} not calibrated: {reason}")
            }
            CalibrationWarning::AtMostSensitive {
                detector,
                param,
                value,
                count,
                budget,
            } => write!(
                f,
                "{detector}: even at its most sensitive ({param} = {value:e}) it raised fewer alarms than one per {budget} steps ({}): it is set there, the fastest it can be within the budget, and will raise fewer false alarms than the budget allows; the detection rules (the sign filter, the holdoff) bound how often it can alarm",
                describe_count(count)
            ),
            CalibrationWarning::Unstable {
                detector,
                search,
                check,
            } => write!(
                f,
                "{detector}: an independent resampled stream gave {} against the search's {}: its run lengths vary widely on this reference, so the realized false-alarm rate may be off the budget by more than 2x (a longer reference, or another detector, is steadier)",
                describe_count(check),
                describe_count(search)
            ),
        }
    }
}

/// Why nothing could be calibrated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Episodes(#[from] EpisodesError),
    #[error(
        "the reference holds {episodes} episodes; calibration resamples whole episodes and needs at least {MIN_EPISODES}"
    )]
    TooFewEpisodes { episodes: usize },
    #[error(
        "a budget of {budget} steps between false alarms is {factor:.0}x the reference ({steps} undrifted steps); more than {MAX_EXTRAPOLATION}x cannot be calibrated from it: record at least {min:.0} undrifted steps, or ask for a budget of at most {max:.0}",
        factor = budget / *steps as f64,
        min = budget / MAX_EXTRAPOLATION,
        max = *steps as f64 * MAX_EXTRAPOLATION
    )]
    BeyondReference { budget: f64, steps: usize },
    #[error(
        "a budget of {budget} steps between false alarms cannot be met with an alarm holdoff of {holdoff} steps (at most one alarm per {} steps); ask for a budget of at least {}",
        holdoff + 1,
        2 * (holdoff + 1)
    )]
    HoldoffTooLong { budget: f64, holdoff: u64 },
    #[error("no detector could be calibrated: {}", .0.join("; "))]
    NoneCalibrated(Vec<String>),
}

/// A calibration made, with the warnings it raised (also stored in it).
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub calibration: Calibration,
    pub warnings: Vec<CalibrationWarning>,
    pub outcomes: Vec<SearchOutcome>,
}

/// KSWIN wants a reference at least this many times its budget (docs/evaluation.md: 2.10x the
/// budget realized from a reference as long as the budget, 1.10x from four times as long).
pub const KSWIN_REFERENCE_FACTOR: f64 = 4.0;

/// The warning for KSWIN among `detectors` at `budget` on a reference of `steps` steps,
/// when the reference is shorter than [`KSWIN_REFERENCE_FACTOR`] budgets.
pub fn kswin_reference_warning(
    budget: Budget,
    steps: usize,
    detectors: &[DetectorSpec],
) -> Option<CalibrationWarning> {
    let b = budget.steps();
    (detectors.iter().any(|d| d.name() == "kswin") && (steps as f64) < KSWIN_REFERENCE_FACTOR * b)
        .then_some(CalibrationWarning::KswinShortReference { budget: b, steps })
}

/// The checks on a budget against a reference that need no detector run: the warnings it
/// raises, or why it is refused.
pub fn check_reference(
    budget: Budget,
    episodes: &ReferenceEpisodes,
    rules: &PipelineOptions,
) -> Result<Vec<CalibrationWarning>, CalibrateError> {
    let (n, steps) = (episodes.episodes(), episodes.steps());
    if n < MIN_EPISODES {
        return Err(CalibrateError::TooFewEpisodes { episodes: n });
    }
    let b = budget.steps();
    if b > MAX_EXTRAPOLATION * steps as f64 {
        return Err(CalibrateError::BeyondReference { budget: b, steps });
    }
    if b < 2.0 * (rules.alarm_holdoff as f64 + 1.0) {
        return Err(CalibrateError::HoldoffTooLong {
            budget: b,
            holdoff: rules.alarm_holdoff,
        });
    }
    let mut warnings = Vec::new();
    if b > steps as f64 {
        warnings.push(CalibrationWarning::LongerThanReference {
            budget: b,
            steps,
            episodes: n,
            mean_len: episodes.mean_episode_len(),
        });
    }
    if n < FEW_EPISODES {
        warnings.push(CalibrationWarning::FewEpisodes { episodes: n });
    }
    Ok(warnings)
}

/// Calibrates each requested detector of `model` to the budget on `episodes`. Detectors that
/// cannot meet it are left out, with a warning saying why; if none can, an error.
pub fn calibrate(
    model: &Arc<LoadedModel>,
    episodes: &ReferenceEpisodes,
    request: &CalibrationRequest<'_>,
) -> Result<Calibrated, CalibrateError> {
    let mut warnings = check_reference(request.budget, episodes, &request.rules)?;
    warnings.extend(kswin_reference_warning(
        request.budget,
        episodes.steps(),
        &request.detectors,
    ));
    let search = search::Search {
        model,
        episodes,
        rules: request.rules,
        budget: request.budget,
        settings: request.settings,
        progress: request.progress,
    };
    let queue = Mutex::new((0..request.detectors.len()).collect::<Vec<_>>());
    let results: Mutex<Vec<(usize, Result<SearchOutcome, SearchError>)>> = Mutex::new(Vec::new());
    let threads = request.threads.clamp(1, request.detectors.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let next = match queue.lock() {
                        Ok(mut q) => q.pop(),
                        Err(_) => None,
                    };
                    let Some(i) = next else { break };
                    let r = search.run(&request.detectors[i]);
                    if let Ok(mut out) = results.lock() {
                        out.push((i, r));
                    }
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(i, _)| *i);
    let mut outcomes = Vec::new();
    let mut failures = Vec::new();
    for (i, r) in results {
        match r {
            Ok(o) => {
                if o.at_most_sensitive {
                    warnings.push(CalibrationWarning::AtMostSensitive {
                        detector: o.spec.name().to_string(),
                        param: o.param.to_string(),
                        value: o.value,
                        count: o.search,
                        budget: request.budget.steps(),
                    });
                } else if !agree_within(&o.search, &o.check, 2.0) {
                    warnings.push(CalibrationWarning::Unstable {
                        detector: o.spec.name().to_string(),
                        search: o.search,
                        check: o.check,
                    });
                }
                outcomes.push(o)
            }
            Err(e) => {
                failures.push(e.to_string());
                warnings.push(CalibrationWarning::NotCalibrated {
                    detector: request.detectors[i].name().to_string(),
                    reason: e.to_string(),
                });
            }
        }
    }
    if outcomes.is_empty() {
        return Err(CalibrateError::NoneCalibrated(failures));
    }
    let detectors = outcomes
        .iter()
        .map(|o| CalibratedDetector {
            detector: o.spec.name().to_string(),
            spec: serde_json::to_string(&o.spec).unwrap_or_default(),
            param: o.param.to_string(),
            value: o.value,
            search: o.search,
            check: o.check,
            evaluations: o.evaluations,
        })
        .collect();
    let calibration = Calibration {
        budget: request.budget.steps(),
        method: CALIBRATION_METHOD.to_string(),
        seed: request.settings.seed,
        rules: serde_json::to_string(&request.rules).unwrap_or_default(),
        reference: CalibrationReference {
            sources: request.sources.clone(),
            episodes: episodes.episodes() as u64,
            steps: episodes.steps() as u64,
            scored: episodes.scored(),
            values: episodes.values().clone(),
        },
        detectors,
        warnings: warnings.iter().map(|w| w.to_string()).collect(),
        created_unix: request.created_unix,
    };
    Ok(Calibrated {
        calibration,
        warnings,
        outcomes,
    })
}

/// The detection rules a calibration counted alarms under, if they can be read.
pub fn calibration_rules(c: &Calibration) -> Option<PipelineOptions> {
    serde_json::from_str(&c.rules).ok()
}

/// Whether two counts' steps per alarm agree within `factor` (a count with no alarm stands
/// for at least its length).
fn agree_within(a: &BootstrapCount, b: &BootstrapCount, factor: f64) -> bool {
    let per = |c: &BootstrapCount| c.steps as f64 / c.alarms.max(1) as f64;
    let (x, y) = (per(a), per(b));
    x <= factor * y && y <= factor * x
}

/// Steps per alarm of a count, for display: `>N` when it had none.
pub fn describe_count(c: &BootstrapCount) -> String {
    match c.steps_per_alarm() {
        Some(per) => format!(
            "{} alarms in {} steps (one per {:.0})",
            c.alarms, c.steps, per
        ),
        None => format!("no alarm in {} steps", c.steps),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{CalibrationValues, MonitorKind, synthetic_snapshot};
    use crate::monitor::Pipeline;

    #[test]
    fn kswin_warns_of_a_reference_shorter_than_four_budgets() {
        let kswin = [DetectorSpec::default_for("kswin").unwrap()];
        let ph = [DetectorSpec::default_for("page-hinkley").unwrap()];
        let b = Budget::new(1e5).unwrap();
        let w = kswin_reference_warning(b, 100_000, &kswin).expect("a warning");
        let text = w.to_string();
        assert!(text.contains("at least 400000 undrifted steps"), "{text}");
        assert_eq!(kswin_reference_warning(b, 400_000, &kswin), None);
        assert_eq!(kswin_reference_warning(b, 100_000, &ph), None, "kswin only");
    }
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64;

    /// A model whose reference statistics are mu = 1, sigma = 0.5 (the scores below are fed
    /// to the detection half directly, so its GP does not matter).
    fn model() -> Arc<LoadedModel> {
        LoadedModel::new(synthetic_snapshot(MonitorKind::GpAction, 1, 1, 4, 0).unwrap()).unwrap()
    }

    /// Raw scores as a GP monitor gives them: errors that come in runs within an episode
    /// (AR(1), coefficient 0.8) with an occasional large one, episodes of `len` steps.
    fn episodes_of(seed: u64, episodes: usize, len: usize) -> Vec<Vec<f64>> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let normal = |rng: &mut Pcg64| {
            // Box-Muller: no distribution crate needed in a test.
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        (0..episodes)
            .map(|_| {
                let mut x = normal(&mut rng);
                (0..len)
                    .map(|_| {
                        x = 0.8 * x + 0.6 * normal(&mut rng);
                        let spike = if rng.random_range(0.0..1.0) < 0.01 {
                            3.0
                        } else {
                            0.0
                        };
                        1.0 + 0.5 * (x + spike)
                    })
                    .collect()
            })
            .collect()
    }

    fn reference(eps: &[Vec<f64>]) -> ReferenceEpisodes {
        ReferenceEpisodes::from_values(
            CalibrationValues::Scores {
                lengths: eps.iter().map(|e| e.len() as u32).collect(),
                values: eps.iter().flatten().copied().collect(),
            },
            None,
        )
        .unwrap()
    }

    fn request(budget: f64, detectors: Vec<DetectorSpec>) -> CalibrationRequest<'static> {
        CalibrationRequest {
            budget: Budget::new(budget).unwrap(),
            detectors,
            rules: PipelineOptions::DEFAULT,
            settings: SearchSettings {
                expected_alarms: 30.0,
                coarse_alarms: 8.0,
                min_steps: 5_000,
                seed: 11,
                ..Default::default()
            },
            threads: 2,
            sources: vec![("synthetic".into(), "00".into())],
            created_unix: 1,
            progress: &(),
        }
    }

    /// Short-windowed detectors, so the debug-build test stays quick.
    fn quick_detectors() -> Vec<DetectorSpec> {
        let kv = |k: &str, v: &str| (k.to_string(), v.to_string());
        vec![
            DetectorSpec::default_for("page-hinkley").unwrap(),
            DetectorSpec::default_for("adwin").unwrap(),
            DetectorSpec::parse("kswin", &[kv("window_size", "100"), kv("stat_size", "30")])
                .unwrap(),
            DetectorSpec::default_for("prob-cusum").unwrap(),
        ]
    }

    /// Alarms over fresh undrifted episodes (a new seed: data the calibration never saw).
    fn realized(model: &Arc<LoadedModel>, spec: &DetectorSpec, eps: &[Vec<f64>]) -> (u64, u64) {
        let mut p = Pipeline::new(Arc::clone(model), spec, PipelineOptions::DEFAULT).unwrap();
        let (mut alarms, mut steps) = (0, 0);
        for e in eps {
            for (i, &raw) in e.iter().enumerate() {
                alarms += u64::from(p.step_scored(Some(raw), i + 1 == e.len()).unwrap().alarm);
                steps += 1;
            }
        }
        (alarms, steps)
    }

    #[test]
    fn calibrated_detectors_meet_the_budget_on_data_they_never_saw() {
        let model = model();
        let eps = reference(&episodes_of(1, 400, 50));
        let budget = 1_000.0;
        let out = calibrate(&model, &eps, &request(budget, quick_detectors())).unwrap();
        assert_eq!(out.calibration.detectors.len(), 4, "{:?}", out.warnings);
        // Prob CUSUM's sum never forgets, so its run lengths are heavy-tailed (the
        // standardised sum is an Ornstein-Uhlenbeck process in log time): on this reference
        // its check stream disagrees with the search's, and the calibration says so.
        for w in &out.warnings {
            assert!(matches!(w, CalibrationWarning::Unstable { .. }), "{w}");
        }
        let fresh = episodes_of(99, 3_000, 50);
        for o in &out.outcomes {
            let (alarms, steps) = realized(&model, &o.spec, &fresh);
            let per = steps as f64 / alarms.max(1) as f64;
            assert!(
                (0.5 * budget..=2.0 * budget).contains(&per),
                "{}: {} = {:e}: {alarms} alarms in {steps} fresh steps (one per {per:.0})",
                o.spec.name(),
                o.param,
                o.value
            );
            // The independent check agrees within 2x, or the calibration says it did not.
            let check = o.check.steps_per_alarm().unwrap_or(f64::INFINITY);
            let unstable = out.warnings.iter().any(|w| {
                matches!(w, CalibrationWarning::Unstable { detector, .. } if detector == o.spec.name())
            });
            assert!(
                unstable || (0.5 * budget..=2.0 * budget).contains(&check),
                "{}: {check}",
                o.spec.name()
            );
        }
        // A stricter budget gives each detector a quieter parameter.
        let strict = calibrate(&model, &eps, &request(2_500.0, quick_detectors())).unwrap();
        for (a, b) in out.outcomes.iter().zip(&strict.outcomes) {
            let s = a.spec.sensitivity();
            assert!(
                s.position_of(b.value) > s.position_of(a.value),
                "{}: {} then {}",
                a.spec.name(),
                a.value,
                b.value
            );
        }
        // The record says what was done.
        let c = &out.calibration;
        assert_eq!(
            (c.budget, c.reference.episodes, c.reference.steps),
            (budget, 400, 20_000)
        );
        assert_eq!(c.method, crate::model::CALIBRATION_METHOD);
        c.validate().unwrap();
        assert_eq!(calibration_rules(c), Some(PipelineOptions::DEFAULT));
    }

    #[test]
    fn the_same_request_gives_the_same_calibration() {
        let model = model();
        let eps = reference(&episodes_of(2, 100, 40));
        let one = vec![DetectorSpec::default_for("page-hinkley").unwrap()];
        let a = calibrate(&model, &eps, &request(800.0, one.clone())).unwrap();
        let b = calibrate(&model, &eps, &request(800.0, one)).unwrap();
        assert_eq!(a.calibration, b.calibration);
    }

    #[test]
    fn refuses_what_the_reference_cannot_support_naming_the_numbers() {
        let model = model();
        let few = reference(&episodes_of(3, 4, 50));
        let err = calibrate(&model, &few, &request(1_000.0, quick_detectors())).unwrap_err();
        assert_eq!(err, CalibrateError::TooFewEpisodes { episodes: 4 });
        assert!(err.to_string().contains("at least 5"), "{err}");

        let short = reference(&episodes_of(3, 40, 50));
        let err = calibrate(&model, &short, &request(3e6, quick_detectors())).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, CalibrateError::BeyondReference { .. }),
            "{msg}"
        );
        assert!(
            msg.contains("2000 undrifted steps") && msg.contains("1500x"),
            "{msg}"
        );

        // The default holdoff (100 steps) allows at most one alarm per 101 steps.
        let err = calibrate(&model, &short, &request(150.0, quick_detectors())).unwrap_err();
        assert!(
            matches!(err, CalibrateError::HoldoffTooLong { holdoff: 100, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("at least 202"), "{err}");
    }

    #[test]
    fn warns_when_the_budget_is_longer_than_the_reference() {
        let eps = reference(&episodes_of(4, 20, 50));
        let w = check_reference(
            Budget::new(5_000.0).unwrap(),
            &eps,
            &PipelineOptions::DEFAULT,
        )
        .unwrap();
        assert_eq!(w.len(), 2, "{w:?}");
        let text = w[0].to_string();
        assert!(
            text.contains("5.0x the reference (1000 undrifted steps in 20 episodes)"),
            "{text}"
        );
        assert!(text.contains("about 100 episodes"), "{text}");
        assert!(w[1].to_string().contains("20 episodes"), "{}", w[1]);
        let w = check_reference(Budget::new(900.0).unwrap(), &eps, &PipelineOptions::DEFAULT);
        assert_eq!(w.unwrap().len(), 1, "only the few-episodes warning");
    }

    #[test]
    fn a_budget_below_what_the_detector_can_fire_at_sets_it_most_sensitive_and_warns() {
        let model = model();
        let eps = reference(&episodes_of(5, 200, 50));
        let mut req = request(
            20.0,
            vec![
                DetectorSpec::parse(
                    "kswin",
                    &[
                        ("window_size".into(), "100".into()),
                        ("stat_size".into(), "30".into()),
                    ],
                )
                .unwrap(),
            ],
        );
        req.rules.alarm_holdoff = 0;
        // KSWIN fills its window of 100 before it can fire, and again after each alarm.
        let out = calibrate(&model, &eps, &req).unwrap();
        assert!(out.outcomes[0].at_most_sensitive);
        assert_eq!(out.outcomes[0].value, 0.5);
        let w = out.warnings[0].to_string();
        assert!(w.contains("most sensitive (alpha = 5e-1)"), "{w}");
        assert!(w.contains("fewer alarms than one per 20 steps"), "{w}");
        assert_eq!(out.calibration.warnings, vec![w]);
    }
}
