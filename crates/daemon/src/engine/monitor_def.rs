//! Monitors as configured: the model each serves (a snapshot file, or AveStepRew built from the
//! config), the detector and the agents it watches. Loaded at start and again on reload.

use std::sync::Arc;

use crate::config::{MonitorConfig, pattern_matches, source_key};
use envdrift_core::calibrate::{Budget, DetectorChoice};
use envdrift_core::detect::{DetectorError, DetectorSpec};
use envdrift_core::monitor::{LoadedModel, OptionsError, Pipeline, PipelineOptions, SourceError};
use envdrift_core::spec::{Note, RecalibrateError};

/// A monitor ready to make pipelines for new agents. Shared (`Arc`) by every agent's slot.
#[derive(Debug)]
pub struct MonitorDef {
    pub name: String,
    pub patterns: Vec<String>,
    pub model: Arc<LoadedModel>,
    pub detector: DetectorSpec,
    /// Why the detector runs with these parameters (calibrated, explicit or default), and
    /// what was noted in choosing them.
    pub choice: DetectorChoice,
    pub options: PipelineOptions,
    /// Where the model came from, for `/agents` and logs.
    pub source: String,
    /// The configuration it was built from, to tell on reload whether anything changed.
    pub config: MonitorConfig,
    /// Which calibration the model file held (`calibration_key`), so a reload that finds the
    /// same file and configuration reuses this monitor's recalibrated model instead of
    /// recalibrating again.
    pub file_calibration: Option<String>,
}

/// Why a configured monitor could not be loaded; shown as `monitor[i] (name).key: why`.
#[derive(Debug, thiserror::Error)]
#[error("monitor[{index}] ({name}).{key}: {cause}")]
pub struct LoadError {
    pub index: usize,
    pub name: String,
    /// The key at fault: `model`, `avg_reward.<key>`, `options` or `detector`.
    pub key: String,
    /// Boxed: the snapshot error inside can be large, and loading returns this often.
    #[source]
    pub cause: Box<LoadCause>,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadCause {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Options(#[from] OptionsError),
    #[error(transparent)]
    Detector(#[from] DetectorError),
    /// `false_alarm_every` (or a daily budget) could not be met, or has nothing to calibrate
    /// from (`MonitorSpec::recalibrate`).
    #[error(transparent)]
    Recalibrate(#[from] RecalibrateError),
    /// On reload: the new model's sizes are not those of the agents the running one serves.
    #[error(
        "the new model takes observations of {} and actions of {}, the agents this monitor serves send {} and {}; the running model is kept (a restart, or a monitor under a new name, changes the dimensions)",
        new.0, new.1, running.0, running.1
    )]
    Dimensions {
        running: (usize, usize),
        new: (usize, usize),
    },
}

impl MonitorDef {
    pub fn matches(&self, agent: &str) -> bool {
        self.patterns.iter().any(|p| pattern_matches(p, agent))
    }

    pub fn kind_name(&self) -> String {
        self.model.kind().name()
    }

    /// The observation and action sizes its model takes; `None` for a monitor that reads only
    /// rewards (AveStepRew), which has no sizes to check.
    pub fn dims(&self) -> Option<(usize, usize)> {
        let s = &self.model.snapshot;
        s.gp.is_some().then_some((s.obs_dim, s.action_dim))
    }

    /// A fresh pipeline for one agent. Randomised detectors (KSWIN's sampling, Prob CUSUM's
    /// seed draws) get the configured seed mixed with the agent's name, so agents do not all
    /// draw the same positions, yet a restart draws them again exactly.
    pub fn pipeline(&self, agent: &str) -> Result<Pipeline, DetectorError> {
        let mut options = self.options;
        options.seed ^= fnv1a(agent.as_bytes());
        Pipeline::new(Arc::clone(&self.model), &self.detector, options)
    }
}

/// Loads one monitor; the error says which key of `monitor[index]` and why.
pub fn load(index: usize, cfg: &MonitorConfig) -> Result<MonitorDef, LoadError> {
    load_reusing(index, cfg, None)
}

/// What identifies a model file's calibration: its budget, method, seed, rules, time and
/// sources (the values follow from the sources).
fn calibration_key(c: &envdrift_core::model::Calibration) -> String {
    format!(
        "{}|{}|{}|{}|{}|{:?}",
        c.budget, c.method, c.seed, c.rules, c.created_unix, c.reference.sources
    )
}

/// [`load`], on reload: when `previous` was built from the same configuration and the same
/// model file (id and stored calibration), its recalibrated model is reused rather than
/// recalibrated again.
pub fn load_reusing(
    index: usize,
    cfg: &MonitorConfig,
    previous: Option<&MonitorDef>,
) -> Result<MonitorDef, LoadError> {
    let err = |key: &str, cause| LoadError {
        index,
        name: cfg.name.clone(),
        key: key.to_string(),
        cause: Box::new(cause),
    };
    let model = cfg
        .source
        .load()
        .map_err(|e| err(&source_key(&cfg.source, &e), LoadCause::Source(e)))?;
    cfg.options
        .validate()
        .map_err(|e| err("options", LoadCause::Options(e)))?;
    let file_calibration = model.snapshot.calibration.as_ref().map(calibration_key);
    let same_file = |p: &MonitorDef| {
        p.config == *cfg && p.model.id == model.id && p.file_calibration == file_calibration
    };
    let model = match (cfg.false_alarm_every, previous) {
        (Some(_), Some(p)) if same_file(p) => Arc::clone(&p.model),
        (Some(budget), _) => {
            recalibrated(cfg, model, budget).map_err(|e| err("false_alarm_every", e))?
        }
        // A daily budget's model was recalibrated to the step rates measured since start: a
        // reload that changes neither the configuration nor the file keeps it.
        (None, Some(p)) if cfg.daily_budget.is_some() && same_file(p) => Arc::clone(&p.model),
        (None, _) => model,
    };
    if let Some(d) = cfg.daily_budget
        && model.snapshot.calibration.is_none()
        && !cfg.source.has_reference_run()
    {
        let key = if d.shared {
            "false_alarms_per_day (from [alarms])"
        } else {
            "false_alarms_per_day"
        };
        return Err(err(
            key,
            LoadCause::Recalibrate(RecalibrateError::NoCalibrationReference(
                envdrift_core::calibrate::DEFAULT_BUDGET,
            )),
        ));
    }
    finish(cfg, model, file_calibration).map_err(|(key, cause)| err(key, cause))
}

/// The monitor's detector chosen against `model`'s calibration, and one pipeline built so a
/// bad parameter fails now rather than at the first step.
fn finish(
    cfg: &MonitorConfig,
    model: Arc<LoadedModel>,
    file_calibration: Option<String>,
) -> Result<MonitorDef, (&'static str, LoadCause)> {
    let choice = cfg
        .spec()
        .choose(&model)
        .map_err(|e| ("detector", LoadCause::Detector(e)))?;
    for note in &choice.notes {
        tracing::warn!(monitor = %cfg.name, "{note}");
    }
    tracing::info!(monitor = %cfg.name, "detector {}", choice.describe());
    let def = MonitorDef {
        name: cfg.name.clone(),
        patterns: cfg.agents.clone(),
        model,
        detector: choice.spec.clone(),
        choice,
        options: cfg.options,
        source: cfg.source.describe(),
        config: cfg.clone(),
        file_calibration,
    };
    def.pipeline("")
        .map_err(|e| ("detector", LoadCause::Detector(e)))?;
    Ok(def)
}

/// `def` with its model recalibrated to `budget` (a daily budget's derived ARL0), everything
/// else as it was. Blocking: it runs the calibration's search, on the calling thread.
pub fn rebudgeted(def: &MonitorDef, budget: Budget) -> Result<MonitorDef, LoadCause> {
    let model = recalibrated(&def.config, Arc::clone(&def.model), budget)?;
    finish(&def.config, model, def.file_calibration.clone()).map_err(|(_, cause)| cause)
}

/// The model calibrated to `budget` under the monitor's rules (`MonitorSpec::recalibrate`,
/// which `envdrift replay --false-alarm-every` runs too), its notes logged under the monitor's
/// name. Blocking: it runs the calibration's search, on the calling thread.
fn recalibrated(
    cfg: &MonitorConfig,
    model: Arc<LoadedModel>,
    budget: Budget,
) -> Result<Arc<LoadedModel>, LoadCause> {
    let monitor = cfg.name.as_str();
    let mut log = |n: Note<'_>| match n {
        Note::Info(m) => tracing::info!(monitor, "{m}"),
        Note::Warning(m) => tracing::warn!(monitor, "{m}"),
    };
    cfg.spec()
        .recalibrate(model, budget, &mut log)
        .map_err(LoadCause::from)
}

/// Loads every configured monitor; stops at the first error.
pub fn load_all(cfgs: &[MonitorConfig]) -> Result<Vec<Arc<MonitorDef>>, LoadError> {
    cfgs.iter()
        .enumerate()
        .map(|(i, c)| load(i, c).map(Arc::new))
        .collect()
}

/// FNV-1a, 64 bit: a hash that is the same on every platform and Rust version, unlike std's.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod seed_tests {
    use super::fnv1a;

    #[test]
    fn fnv1a_matches_the_reference_vectors() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }
}

#[cfg(test)]
mod calibration_tests {
    use super::*;
    use crate::config::Config;
    use envdrift_core::calibrate::{
        Budget, CalibrationRequest, DetectorRequest, ParamOrigin, SearchSettings,
    };
    use envdrift_core::calibrate::{ReferenceEpisodes, calibrate};
    use envdrift_core::model::{ModelSnapshot, MonitorKind, synthetic_snapshot};

    /// A synthetic model calibrated (Page-Hinkley only) to 2,000 steps on 200 episodes of
    /// varied scores, written to `dir`.
    fn calibrated_model(dir: &std::path::Path) -> std::path::PathBuf {
        calibrated_model_for(dir, &["page-hinkley"])
    }

    /// The same, calibrated for `detectors`.
    fn calibrated_model_for(dir: &std::path::Path, detectors: &[&str]) -> std::path::PathBuf {
        let mut snapshot = synthetic_snapshot(MonitorKind::GpAction, 1, 1, 4, 0).unwrap();
        let episodes = ReferenceEpisodes::synthetic().unwrap();
        let model = LoadedModel::new(snapshot.clone()).unwrap();
        let out = calibrate(
            &model,
            &episodes,
            &CalibrationRequest {
                budget: Budget::new(2_000.0).unwrap(),
                detectors: detectors
                    .iter()
                    .map(|d| DetectorSpec::default_for(d).unwrap())
                    .collect(),
                rules: PipelineOptions::DEFAULT,
                settings: SearchSettings {
                    expected_alarms: 20.0,
                    coarse_alarms: 5.0,
                    min_steps: 5_000,
                    ..Default::default()
                },
                threads: 1,
                sources: vec![],
                created_unix: 0,
                progress: &(),
            },
        )
        .unwrap();
        snapshot.calibration = Some(out.calibration);
        let path = dir.join("m.envdrift");
        snapshot.save(&path).unwrap();
        path
    }

    fn config(model: &std::path::Path, extra: &str) -> MonitorConfig {
        let text = format!(
            "[[monitor]]\nname = \"m\"\nmodel = \"{}\"\ndetector = {{ kind = \"page-hinkley\" }}\n{extra}\n",
            model.display()
        );
        Config::from_toml(&text, None, Vec::new())
            .unwrap()
            .monitors
            .remove(0)
    }

    #[test]
    fn a_monitor_runs_the_calibrated_detector_and_recalibrates_to_its_own_budget() {
        let dir = tempfile::tempdir().unwrap();
        let path = calibrated_model(dir.path());
        let stored = ModelSnapshot::load(&path).unwrap();
        let calibrated = stored.calibration.as_ref().unwrap().detectors[0].value;

        let def = load(0, &config(&path, "")).unwrap();
        assert_eq!(
            def.choice.origin,
            ParamOrigin::Calibrated { budget: 2_000.0 }
        );
        assert_eq!(def.detector.sensitivity().value, calibrated);

        // Its own budget: recalibrated at load from the stored reference, same model id, a
        // quieter threshold.
        let def4 = load(0, &config(&path, "false_alarm_every = 8000")).unwrap();
        assert_eq!(
            def4.choice.origin,
            ParamOrigin::Calibrated { budget: 8_000.0 }
        );
        assert_eq!(def4.model.id, def.model.id);
        assert!(def4.detector.sensitivity().value > calibrated);
        // The same budget as stored: nothing to redo.
        let same = load(0, &config(&path, "false_alarm_every = 2000")).unwrap();
        assert_eq!(same.detector, def.detector);

        // An explicit threshold wins.
        let mut explicit = config(&path, "");
        explicit.detector_request =
            DetectorRequest::from_params("page-hinkley", &[("threshold".into(), "7".into())]);
        let d = load(0, &explicit).unwrap();
        assert_eq!(d.choice.origin, ParamOrigin::Explicit);
        assert_eq!(d.detector.sensitivity().value, 7.0);
    }

    #[test]
    fn a_budget_on_a_model_without_a_calibration_says_what_to_run() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plain.envdrift");
        synthetic_snapshot(MonitorKind::GpAction, 1, 1, 4, 0)
            .unwrap()
            .save(&path)
            .unwrap();
        let e = load(0, &config(&path, "false_alarm_every = 5000")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("monitor[0] (m).false_alarm_every:"),
            "{msg}"
        );
        assert!(msg.contains("envdrift calibrate --model"), "{msg}");
        let e = Config::from_toml(
            &format!(
                "[[monitor]]\nname = \"m\"\nmodel = \"{}\"\ndetector = {{ kind = \"adwin\" }}\nfalse_alarm_every = 0\n",
                path.display()
            ),
            None,
            Vec::new(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("false-alarm budget"), "{e}");
    }

    #[test]
    fn a_reload_reuses_a_recalibration_and_sees_a_file_recalibrated_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let path = calibrated_model(dir.path());
        let text = |extra: &str| {
            format!(
                "[[monitor]]\nname = \"m\"\nmodel = \"{}\"\ndetector = {{ kind = \"page-hinkley\" }}\n{extra}\n",
                path.display()
            )
        };
        let cfg = |extra: &str| Config::from_toml(&text(extra), None, Vec::new()).unwrap();
        let running = cfg("false_alarm_every = 8000");
        let old = load_all(&running.monitors).unwrap();
        let same = crate::control::reload::plan(&running, &old, cfg("false_alarm_every = 8000"));
        assert_eq!(same.report.monitors[0].result, "unchanged");
        assert!(Arc::ptr_eq(&same.monitors[0].model, &old[0].model));

        // The file recalibrated in place (same model id, another threshold): reloaded.
        let plain = cfg("");
        let before = load_all(&plain.monitors).unwrap();
        let mut s = ModelSnapshot::load(&path).unwrap();
        let c = s.calibration.as_mut().unwrap();
        let d = &mut c.detectors[0];
        let spec: DetectorSpec = serde_json::from_str(&d.spec).unwrap();
        d.value *= 2.0;
        d.spec = serde_json::to_string(&spec.with_sensitivity(d.value).unwrap()).unwrap();
        c.created_unix += 1;
        s.save(&path).unwrap();
        let after = crate::control::reload::plan(&plain, &before, cfg(""));
        assert_eq!(after.report.monitors[0].result, "reloaded");
        assert_eq!(after.monitors[0].model.id, before[0].model.id);
        assert_eq!(
            after.monitors[0].detector.sensitivity().value,
            2.0 * before[0].detector.sensitivity().value
        );
    }

    #[test]
    fn a_daily_budget_recalibrates_in_place_and_a_reload_keeps_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = calibrated_model_for(dir.path(), &["page-hinkley", "adwin"]);
        let text = format!(
            "[[monitor]]\nname = \"m\"\nmodel = \"{}\"\ndetector = {{ kind = \"page-hinkley\" }}\nfalse_alarms_per_day = 24\n",
            path.display()
        );
        let running = Config::from_toml(&text, None, Vec::new()).unwrap();
        let old = load_all(&running.monitors).unwrap();
        // At load: the file's calibration (nothing is measured yet).
        assert_eq!(
            old[0].choice.origin,
            ParamOrigin::Calibrated { budget: 2_000.0 }
        );

        // The keeper's recalibration: another budget, the same model id and configuration.
        let re = rebudgeted(&old[0], Budget::new(8_000.0).unwrap()).unwrap();
        assert_eq!(
            re.choice.origin,
            ParamOrigin::Calibrated { budget: 8_000.0 }
        );
        assert_eq!(re.model.id, old[0].model.id);
        assert_eq!(re.config, old[0].config);
        assert!(re.detector.sensitivity().value > old[0].detector.sensitivity().value);
        // Only the monitor's own detector was recalibrated: the file's calibration holds two.
        let names = |d: &MonitorDef| -> Vec<String> {
            let c = d.model.snapshot.calibration.as_ref().unwrap();
            c.detectors.iter().map(|d| d.detector.clone()).collect()
        };
        assert_eq!(names(&old[0]), ["page-hinkley", "adwin"]);
        assert_eq!(names(&re), ["page-hinkley"]);

        // A reload that changes neither the configuration nor the file keeps it.
        let live = vec![Arc::new(re)];
        let again = Config::from_toml(&text, None, Vec::new()).unwrap();
        let plan = crate::control::reload::plan(&running, &live, again);
        assert_eq!(plan.report.monitors[0].result, "unchanged");
        assert!(Arc::ptr_eq(&plan.monitors[0].model, &live[0].model));
        assert_eq!(
            plan.monitors[0].choice.origin,
            ParamOrigin::Calibrated { budget: 8_000.0 }
        );
        // One that changes the budget starts again from the file's calibration.
        let other = Config::from_toml(&text.replace("= 24", "= 48"), None, Vec::new()).unwrap();
        let plan = crate::control::reload::plan(&running, &live, other);
        assert_eq!(
            plan.monitors[0].choice.origin,
            ParamOrigin::Calibrated { budget: 2_000.0 }
        );
    }
}
