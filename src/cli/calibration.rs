//! What `train --false-alarm-every` and `calibrate` share: running a calibration with a
//! progress line, and printing what it found.

use std::io::IsTerminal;
use std::sync::Arc;

use envdrift::calibrate::ReferenceEpisodes;
use envdrift::calibrate::{
    Budget, Calibrated, CalibrationRequest, SearchProgress, SearchSettings, all_detectors,
    calibrate, describe_count,
};
use envdrift::data::Transition;
use envdrift::detect::DetectorSpec;
use envdrift::model::BootstrapCount;
use envdrift::monitor::{LoadedModel, PipelineOptions};
use indicatif::{ProgressBar, ProgressStyle};

/// A spinner that shows the last value each detector's search tried.
struct Spinner(ProgressBar);

impl SearchProgress for Spinner {
    fn evaluated(&self, detector: &'static str, value: f64, count: BootstrapCount) {
        self.0.inc(1);
        self.0.set_message(format!(
            "{detector} at {value:e}: {}",
            describe_count(&count)
        ));
    }
}

/// The detectors to calibrate: the named ones (all four when none is named), each with the
/// `DETECTOR.NAME=VALUE` parameters meant for it.
pub fn detectors(
    names: &[String],
    params: &[(String, String)],
) -> anyhow::Result<Vec<DetectorSpec>> {
    let mut specs = if names.is_empty() {
        all_detectors()
    } else {
        names
            .iter()
            .map(|n| DetectorSpec::default_for(n))
            .collect::<Result<Vec<_>, _>>()?
    };
    for (key, value) in params {
        let Some((detector, name)) = key.split_once('.') else {
            anyhow::bail!(
                "--param {key}={value}: name the detector, as DETECTOR.NAME=VALUE (e.g. kswin.window_size=200)"
            );
        };
        let wanted = DetectorSpec::default_for(detector)?.name();
        let Some(spec) = specs.iter_mut().find(|s| s.name() == wanted) else {
            anyhow::bail!("--param {key}={value}: {wanted} is not among the detectors calibrated");
        };
        *spec = spec.with_params(&[(name.to_string(), value.clone())])?;
    }
    Ok(specs)
}

/// Scores the reference runs with the model, checks them against the budget and calibrates.
#[allow(clippy::too_many_arguments)]
pub fn run(
    model: &Arc<LoadedModel>,
    runs: &[&[Transition]],
    sources: Vec<(String, String)>,
    budget: Budget,
    detectors: Vec<DetectorSpec>,
    rules: PipelineOptions,
    seed: u64,
    threads: usize,
    quiet: bool,
) -> anyhow::Result<Calibrated> {
    let episodes = ReferenceEpisodes::from_runs(model, runs)?;
    let bar = if !quiet && std::io::stderr().is_terminal() {
        let b = ProgressBar::new_spinner();
        if let Ok(style) = ProgressStyle::with_template("{elapsed_precise} calibrating: {msg}") {
            b.set_style(style);
        }
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    } else {
        ProgressBar::hidden()
    };
    let spinner = Spinner(bar);
    let created_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let request = CalibrationRequest {
        budget,
        detectors,
        rules,
        settings: SearchSettings {
            seed,
            ..Default::default()
        },
        threads,
        sources,
        created_unix,
        progress: &spinner,
    };
    let out = calibrate(model, &episodes, &request);
    spinner.0.finish_and_clear();
    Ok(out?)
}

/// The calibration as lines of text: the budget, the reference, each detector's value and
/// what the search and the check counted, then every warning.
pub fn print(c: &Calibrated) {
    let cal = &c.calibration;
    let r = &cal.reference;
    println!(
        "calibrated to one false alarm per {} undrifted steps ({}; reference {} steps in {} episodes, {} scored)",
        cal.budget, cal.method, r.steps, r.episodes, r.scored
    );
    for o in &c.outcomes {
        println!(
            "  {:<13}{} = {:<12e} search: {}; check: {} ({} runs)",
            o.spec.name(),
            o.param,
            o.value,
            describe_count(&o.search),
            describe_count(&o.check),
            o.evaluations
        );
    }
    for w in &c.warnings {
        eprintln!("warning: {w}");
    }
}
