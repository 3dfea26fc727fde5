use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, bail};
use envdrift::calibrate::{Budget, DetectorRequest, ParamOrigin};
use envdrift::data::{Transition, TransitionReader};
use envdrift::gp::BATCH_INPUTS;
use envdrift::monitor::{
    Attribution, IncidentChange, IncidentPolicy, IncidentTracker, LoadedModel, ModelSource,
    Pipeline, PipelineOptions, RewardReference, StepScratch,
};
use envdrift::spec::{MonitorSpec, Note, RecalibrateError};
use serde::Serialize;

use super::choices::ModelFreeMonitor;
use super::rules::RulesArgs;

/// Run a monitor and a detector over a transition file, as the daemon would, and report the
/// alarms and the incidents they make. Agents in a file with an `agent` field each get their
/// own pipeline.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A model snapshot from `envdrift train` (GPAction or GPState).
    #[arg(long, required_unless_present = "monitor", conflicts_with = "monitor")]
    pub model: Option<PathBuf>,
    /// A monitor that needs no model: `avg-reward` (AveStepRew).
    #[arg(long, value_enum)]
    pub monitor: Option<ModelFreeMonitor>,
    /// AveStepRew window, in steps.
    #[arg(long, default_value_t = 100)]
    pub window: usize,
    /// AveStepRew reference: a transition file of the training environment.
    #[arg(long, conflicts_with_all = ["mu", "sigma"])]
    pub reference: Option<PathBuf>,
    /// AveStepRew reference mean of the windowed reward (with --sigma).
    #[arg(long, requires = "sigma", allow_negative_numbers = true)]
    pub mu: Option<f64>,
    /// AveStepRew reference standard deviation of the windowed reward (with --mu).
    #[arg(long, requires = "mu")]
    pub sigma: Option<f64>,
    /// The transitions to replay (JSON Lines).
    #[arg(long)]
    pub data: PathBuf,
    /// page-hinkley, adwin, kswin or prob-cusum.
    #[arg(long)]
    pub detector: String,
    /// A detector parameter by river's name, for example `--param delta=0.05`.
    #[arg(long = "param", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
    /// Seed for randomised detectors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Undrifted steps between false alarms (ARL0), e.g. 100000 or 1e5: recalibrate the
    /// model's detector to this budget first, from the reference its calibration holds (or,
    /// for avg-reward, the --reference run), as the daemon does for a monitor's
    /// `false_alarm_every`. Without it the model's stored calibration applies as it is.
    #[arg(long, allow_negative_numbers = true)]
    pub false_alarm_every: Option<Budget>,
    #[command(flatten)]
    pub rules: RulesArgs,
    /// The paper's detection rules exactly (current-value sign filter, every detection
    /// resets, no holdoff) and its detectors (river's defaults under the given `--param`s);
    /// the flags above then refine them.
    #[arg(long)]
    pub paper_rules: bool,
    /// Scored steps without a detection, averaging within --resolve-band of the reference
    /// mean, after which an incident resolves (the daemon's `incidents.resolve_after`).
    #[arg(long)]
    pub resolve_after: Option<u64>,
    /// How far from the reference mean (in reference standard deviations) such a span's mean
    /// may lie (the daemon's `incidents.resolve_band`).
    #[arg(long)]
    pub resolve_band: Option<f64>,
    /// Write every step's scores as CSV (agent, step, raw, score, alarm) to this file.
    #[arg(long)]
    pub scores: Option<PathBuf>,
    /// Print a JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// The step the data is known to drift at (each agent's, counted from its first row):
    /// also report, per agent, the false alarms before it and the delay of the first alarm at
    /// or after it, as `eval` counts them.
    #[arg(long)]
    pub drift_at: Option<u64>,
}

#[derive(Serialize)]
struct Report {
    model_id: String,
    monitor: String,
    detector: String,
    /// The detector's parameters as run.
    detector_spec: envdrift::detect::DetectorSpec,
    /// Where its sensitivity parameter came from: `calibrated`, `explicit` or `default`.
    detector_origin: &'static str,
    /// The budget the model's calibration set it to, when it did.
    false_alarm_every: Option<f64>,
    steps: u64,
    alarms: Vec<AlarmRow>,
    suppressed: u64,
    held: u64,
    /// The alarms grouped as the daemon groups them: one incident per drift.
    incidents: Vec<IncidentRow>,
    /// With `--drift-at`: false alarms and delay per agent.
    #[serde(skip_serializing_if = "Option::is_none")]
    drift: Option<DriftReport>,
}

#[derive(Serialize)]
struct DriftReport {
    drift_at: u64,
    agents: Vec<DriftRow>,
}

/// One agent's outcome against a known drift step, as `eval` counts it.
#[derive(Serialize)]
struct DriftRow {
    #[serde(skip_serializing_if = "Option::is_none")]
    agent: Option<String>,
    steps: u64,
    /// Alarms before the drift.
    false_alarms: u64,
    /// The first alarm at or after the drift minus the drift step; null when none came.
    delay: Option<u64>,
    /// The delay as the paper's protocol charges it: `MISSED_DELAY` (4000) when none came.
    penalised_delay: u64,
}

/// Each agent's false alarms and delay against a drift at `drift_at`.
fn drift_report(
    drift_at: u64,
    alarms: &[AlarmRow],
    steps: impl Iterator<Item = (Option<String>, u64)>,
) -> DriftReport {
    let agents = steps
        .map(|(agent, steps)| {
            let at: Vec<u64> = alarms
                .iter()
                .filter(|a| a.agent == agent)
                .map(|a| a.step)
                .collect();
            let o = envdrift::eval::run_outcome(&at, drift_at, envdrift::eval::MISSED_DELAY);
            DriftRow {
                agent,
                steps,
                false_alarms: o.false_alarms,
                delay: o.detected.then_some(o.delay),
                penalised_delay: o.delay,
            }
        })
        .collect();
    DriftReport { drift_at, agents }
}

#[derive(Serialize)]
struct IncidentRow {
    #[serde(skip_serializing_if = "Option::is_none")]
    agent: Option<String>,
    first_step: u64,
    last_step: u64,
    alarms: u64,
    /// The step whose span resolved it; null when it was still open at the end.
    resolved_step: Option<u64>,
}

#[derive(Serialize)]
struct AlarmRow {
    #[serde(skip_serializing_if = "Option::is_none")]
    agent: Option<String>,
    step: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    t: Option<u64>,
    score: f64,
    /// Which dimension drifted, as the daemon's alarm says (GP monitors only).
    #[serde(skip_serializing_if = "Option::is_none")]
    attribution: Option<Attribution>,
}

/// The model's source as the flags give it: the one description the daemon's configuration
/// also becomes, so the same AveStepRew monitor has the same model id in both.
fn model_source(args: &Args) -> anyhow::Result<ModelSource> {
    if let Some(path) = &args.model {
        return Ok(ModelSource::File(path.clone()));
    }
    let reference = match (&args.reference, args.mu, args.sigma) {
        (Some(path), _, _) => RewardReference::Run(path.clone()),
        (None, Some(mu), Some(sigma)) => RewardReference::Given { mu, sigma },
        _ => bail!(
            "--monitor avg-reward needs reference statistics: --reference FILE, or --mu and --sigma"
        ),
    };
    Ok(ModelSource::AvgReward {
        window: args.window,
        reference,
    })
}

/// The monitor the flags describe, as a `[[monitor]]` table would (`envdrift::spec`): the
/// daemon builds its monitors through the same specification.
fn monitor_spec(args: &Args, options: PipelineOptions) -> anyhow::Result<MonitorSpec> {
    // The paper's rules include its detectors: river's defaults under the given parameters.
    // Otherwise the model's calibration sets the detector's sensitivity unless a --param
    // names it (`envdrift::calibrate::choose_detector`, the rule serve and eval apply too).
    let detector = DetectorRequest {
        river: args.paper_rules,
        ..DetectorRequest::from_params(&args.detector, &args.params)
    };
    Ok(MonitorSpec {
        source: model_source(args)?,
        detector,
        options,
        false_alarm_every: args.false_alarm_every,
    })
}

fn load_model(spec: &MonitorSpec) -> anyhow::Result<Arc<LoadedModel>> {
    let source = &spec.source;
    let mut note = |n: Note<'_>| match n {
        Note::Info(m) => eprintln!("note: {m}"),
        Note::Warning(m) => eprintln!("warning: {m}"),
    };
    spec.load_calibrated(&mut note)
        .map_err(|e| match (source, e) {
            (ModelSource::File(path), RecalibrateError::Source(e)) => {
                anyhow::Error::new(e).context(format!("loading model {}", path.display()))
            }
            (ModelSource::AvgReward { .. }, RecalibrateError::Source(e)) => {
                anyhow::anyhow!("--{}: {e}", e.field())
            }
            (_, e) => anyhow::Error::new(e).context("--false-alarm-every"),
        })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let options = args.rules.options(args.paper_rules, args.seed)?;
    let monitor = monitor_spec(&args, options)?;
    let model = load_model(&monitor)?;
    let choice = monitor.choose(&model)?;
    for note in &choice.notes {
        eprintln!("note: {note}");
    }
    let spec = choice.spec.clone();
    let mut policy = IncidentPolicy::DEFAULT;
    if let Some(n) = args.resolve_after {
        policy.resolve_after = n;
    }
    if let Some(b) = args.resolve_band {
        policy.resolve_band = b;
    }
    policy.validate()?;
    // Fail on a bad detector before reading any data.
    Pipeline::new(Arc::clone(&model), &spec, options)?;

    let file =
        File::open(&args.data).with_context(|| format!("opening {}", args.data.display()))?;
    let mut reader = TransitionReader::new(BufReader::new(file));
    let s = &model.snapshot;
    if s.obs_dim > 0 {
        reader = reader.with_dims(s.obs_dim, s.action_dim);
    }
    let mut scores = match &args.scores {
        Some(path) => {
            let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
            let mut w = BufWriter::new(f);
            writeln!(w, "agent,step,raw,score,alarm")?;
            Some(w)
        }
        None => None,
    };
    let mut pipelines: BTreeMap<Option<String>, (Pipeline, IncidentTracker)> = BTreeMap::new();
    let mut alarms = Vec::new();
    let mut incidents = Vec::new();
    // Consecutive rows of one agent go through its pipeline together, so the GP predicts
    // them in one batch (`Pipeline::step_many`); the outcomes are those of one row at a time.
    let mut pending: Vec<(usize, Transition)> = Vec::with_capacity(BATCH_INPUTS);
    let (mut scratch, mut outcomes) = (StepScratch::new(), Vec::new());
    let mut reader = reader.peekable();
    loop {
        let row = reader.next();
        let end = row.is_none();
        if let Some(row) = row {
            pending.push(row.with_context(|| args.data.display().to_string())?);
        }
        let same_agent_next = match (pending.last(), reader.peek()) {
            (Some((_, last)), Some(Ok((_, next)))) => next.agent == last.agent,
            _ => false,
        };
        if pending.is_empty() || (!end && same_agent_next && pending.len() < BATCH_INPUTS) {
            if end {
                break;
            }
            continue;
        }
        let agent = pending[0].1.agent.clone();
        let (pipeline, tracker) = match pipelines.get_mut(&agent) {
            Some(p) => p,
            None => {
                let p = Pipeline::new(Arc::clone(&model), &spec, options)?;
                pipelines
                    .entry(agent.clone())
                    .or_insert((p, IncidentTracker::new(policy)))
            }
        };
        let trs: Vec<_> = pending.iter().map(|(_, tr)| tr.as_ref()).collect();
        pipeline.step_many(&trs, &mut scratch, &mut outcomes);
        drop(trs);
        for ((line, tr), out) in pending.drain(..).zip(outcomes.drain(..)) {
            let out = out.with_context(|| format!("{}: line {line}", args.data.display()))?;
            if let Some(IncidentChange::Resolved(i)) = tracker.observe(&out) {
                incidents.push(IncidentRow {
                    agent: tr.agent.clone(),
                    first_step: i.first_step,
                    last_step: i.last_step,
                    alarms: i.count,
                    resolved_step: Some(out.step),
                });
            }
            if let Some(w) = scores.as_mut() {
                let fmt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
                writeln!(
                    w,
                    "{},{},{},{},{}",
                    tr.agent.as_deref().unwrap_or(""),
                    out.step,
                    fmt(out.raw),
                    fmt(out.score),
                    u8::from(out.alarm)
                )?;
            }
            if out.alarm {
                alarms.push(AlarmRow {
                    agent: tr.agent.clone(),
                    step: out.step,
                    t: tr.t,
                    score: out.score.unwrap_or(f64::NAN),
                    attribution: pipeline.take_attribution(out.step),
                });
            }
        }
        if end {
            break;
        }
    }
    if let Some(mut w) = scores {
        w.flush()?;
    }
    if pipelines.is_empty() {
        bail!("{}: the file holds no transitions", args.data.display());
    }
    for (agent, (_, tracker)) in &pipelines {
        if let Some(i) = tracker.open() {
            incidents.push(IncidentRow {
                agent: agent.clone(),
                first_step: i.first_step,
                last_step: i.last_step,
                alarms: i.count,
                resolved_step: None,
            });
        }
    }
    if let Some(d) = args.drift_at
        && pipelines.values().all(|(p, _)| p.steps() <= d)
    {
        bail!(
            "--drift-at {d}: no agent's run in {} is longer than that ({} steps at most)",
            args.data.display(),
            pipelines
                .values()
                .map(|(p, _)| p.steps())
                .max()
                .unwrap_or(0)
        );
    }
    let drift = args.drift_at.map(|d| {
        drift_report(
            d,
            &alarms,
            pipelines.iter().map(|(a, (p, _))| (a.clone(), p.steps())),
        )
    });
    let report = Report {
        model_id: model.id.clone(),
        monitor: model.kind().name(),
        detector: spec.name().to_string(),
        detector_spec: spec.clone(),
        detector_origin: choice.origin.name(),
        false_alarm_every: match choice.origin {
            ParamOrigin::Calibrated { budget } => Some(budget),
            _ => None,
        },
        steps: pipelines.values().map(|(p, _)| p.steps()).sum(),
        suppressed: pipelines.values().map(|(p, _)| p.suppressed()).sum(),
        held: pipelines.values().map(|(p, _)| p.held()).sum(),
        alarms,
        incidents,
        drift,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for a in &report.alarms {
            let why = a
                .attribution
                .as_ref()
                .map_or(String::new(), |a| format!(": {}", a.summary()));
            match &a.agent {
                Some(agent) => println!(
                    "alarm agent {agent} step {} score {:.4}{why}",
                    a.step, a.score
                ),
                None => println!("alarm step {} score {:.4}{why}", a.step, a.score),
            }
        }
        for i in &report.incidents {
            let who = i
                .agent
                .as_deref()
                .map_or(String::new(), |a| format!("agent {a} "));
            match i.resolved_step {
                Some(r) => println!(
                    "incident {who}steps {}..={} ({} alarms), resolved at step {r}",
                    i.first_step, i.last_step, i.alarms
                ),
                None => println!(
                    "incident {who}steps {}..={} ({} alarms), open at the end",
                    i.first_step, i.last_step, i.alarms
                ),
            }
        }
        if let Some(d) = &report.drift {
            for r in &d.agents {
                let who = r
                    .agent
                    .as_deref()
                    .map_or(String::new(), |a| format!("agent {a}: "));
                let after = match r.delay {
                    _ if r.steps <= d.drift_at => {
                        format!("its {} steps end before the drift", r.steps)
                    }
                    Some(delay) => format!("delay {delay} steps"),
                    None => format!(
                        "no alarm after it (the paper's protocol charges {})",
                        r.penalised_delay
                    ),
                };
                println!(
                    "{who}drift at step {}: {} false alarms before it, {after}",
                    d.drift_at, r.false_alarms
                );
            }
        }
        eprintln!(
            "{} steps, {} alarms ({} detections suppressed by the sign filter, {} held back by the alarm holdoff) in {} incidents; monitor {}, detector {}, model {}",
            report.steps,
            report.alarms.len(),
            report.suppressed,
            report.held,
            report.incidents.len(),
            report.monitor,
            choice.describe(),
            report.model_id
        );
    }
    Ok(ExitCode::SUCCESS)
}
