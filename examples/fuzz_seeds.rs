//! Writes the fuzz targets' seed corpora (fuzz/corpus/, docs/fuzzing.md) with the real
//! encoders, so every seed is a valid input the fuzzer mutates from:
//!
//! ```text
//! cargo run --example fuzz_seeds -- fuzz/corpus
//! ```
//!
//! Wire messages from simulated Pendulum and MountainCar steps (the publisher's message types
//! and the binary encoder), model files from `synthetic_snapshot` (small, so the corpus stays
//! small; the model target's payload mode gets them without their header), and the daemon
//! configuration from config/envdrift.toml and variants of it.

use std::path::Path;

use anyhow::Context;
use envdrift::data::Transition;
use envdrift::model::{
    FORMAT_VERSION, ModelSnapshot, MonitorKind, ReferenceStats, synthetic_snapshot,
};
use envdrift::sim::{EnvKind, EnvParams, Rollout};
use envdrift::wire::{ActionMsg, StateMsg, StepMsg, encode_binary_steps, encode_json};

fn steps(kind: EnvKind, n: usize, seed: u64) -> anyhow::Result<Vec<Transition>> {
    let mut r = Rollout::new(&EnvParams::defaults(kind), seed)?;
    (0..n).map(|_| Ok(r.step()?.to_transition())).collect()
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join(name), bytes).with_context(|| format!("{}", dir.display()))
}

/// A model file as the model target reads it: a mode byte (even: the file as it is), or the
/// mode byte 1, a version selector (v stands for format version v % FORMAT_VERSION + 1: the
/// current one here) and the payload alone.
fn model_seeds(dir: &Path, name: &str, s: &ModelSnapshot) -> anyhow::Result<()> {
    let file = s.to_bytes()?;
    write(dir, &format!("{name}-file"), &[&[0u8][..], &file].concat())?;
    write(
        dir,
        &format!("{name}-payload"),
        &[&[1u8, u8::try_from(FORMAT_VERSION - 1)?][..], &file[52..]].concat(),
    )
}

/// A checkpoint of one Pendulum agent watched through the four detectors, after 120 steps,
/// on the model the checkpoint target restores into (its id must match for the state's own
/// checks to run).
fn checkpoint_seeds(dir: &Path) -> anyhow::Result<()> {
    use envdrift::daemon::engine::checkpoint::{
        self, AgentCheckpoint, Checkpoint, SlotCheckpoint, detector_text,
    };
    use envdrift::detect::DetectorSpec;
    use envdrift::monitor::{LoadedModel, Pipeline, PipelineOptions};
    let model = LoadedModel::new(synthetic_snapshot(MonitorKind::GpAction, 3, 1, 3, 1)?)?;
    let run = steps(EnvKind::Pendulum, 120, 4)?;
    let mut slots = Vec::new();
    for det in ["adwin", "kswin", "page-hinkley", "prob-cusum"] {
        let spec = DetectorSpec::default_for(det)?;
        let options = PipelineOptions::default();
        let mut p = Pipeline::new(model.clone(), &spec, options)?;
        for s in &run {
            let _ = p.step(&s.as_ref());
        }
        slots.push(SlotCheckpoint {
            monitor: det.into(),
            model_id: model.id.clone(),
            detector: detector_text(&spec),
            options,
            state: p.checkpoint(),
        });
    }
    let c = Checkpoint {
        taken_unix_ms: 1,
        written_by: "fuzz_seeds".into(),
        agents: vec![AgentCheckpoint {
            name: "pendulum-0".into(),
            slots,
        }],
    };
    let file = checkpoint::encode(&c)?;
    write(dir, "four-detectors-file", &[&[0u8][..], &file].concat())?;
    write(
        dir,
        "four-detectors-payload",
        &[&[1u8][..], &file[52..]].concat(),
    )
}

/// Every seed is accepted whole by its decoder (a seed the decoder refuses would only teach
/// the fuzzer the first error path).
fn check(out: &Path) -> anyhow::Result<()> {
    use envdrift::wire::{Reason, Sink, decode_action, decode_binary_steps, decode_json_steps};
    struct Count(usize, Vec<Reason>);
    impl Sink for Count {
        fn transition(
            &mut self,
            _: &envdrift::data::TransitionRef<'_>,
            _: envdrift::wire::StepMeta,
        ) {
            self.0 += 1;
        }
        fn reject(&mut self, reason: Reason, _: &dyn std::fmt::Display) {
            self.1.push(reason);
        }
    }
    for entry in std::fs::read_dir(out)? {
        let dir = entry?.path();
        for file in std::fs::read_dir(&dir)? {
            let path = file?.path();
            let b = std::fs::read(&path)?;
            let mut c = Count(0, Vec::new());
            let ok = match dir.file_name().and_then(|n| n.to_str()) {
                Some("json_state") => envdrift::wire::decode_state(&b).is_ok(),
                Some("json_action") => decode_action(&b).is_ok(),
                Some("json_steps") => {
                    decode_json_steps(&b, &mut c);
                    c.0 > 0 && c.1.is_empty()
                }
                Some("binary_steps") => {
                    decode_binary_steps(&b, &mut Vec::new(), &mut c);
                    c.0 > 0 && c.1.is_empty()
                }
                Some("model") if b[0] == 0 => ModelSnapshot::from_bytes(&b[1..]).is_ok(),
                Some("model") => true,
                Some("checkpoint") if b[0] == 0 => {
                    envdrift::daemon::engine::checkpoint::decode(&b[1..]).is_ok()
                }
                Some("config") => {
                    let text = std::str::from_utf8(&b)?;
                    envdrift::daemon::Config::from_toml(text, None, [])
                        .map(|_| ())
                        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                    true
                }
                _ => true,
            };
            anyhow::ensure!(
                ok,
                "{}: not accepted by its decoder {:?}",
                path.display(),
                c.1
            );
        }
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .context("usage: fuzz_seeds OUT_DIR")?;
    let out = Path::new(&out);
    let pendulum = steps(EnvKind::Pendulum, 4, 1)?;
    let car = steps(EnvKind::MountainCar, 3, 2)?;

    let d = out.join("json_state");
    let first = &pendulum[0];
    write(&d, "start", &encode_json(&StateMsg::start(0, &first.obs)))?;
    write(
        &d,
        "next",
        &encode_json(&StateMsg::next(1, &first.as_ref())),
    )?;
    let mut end = car[2].clone();
    end.terminated = true;
    write(
        &d,
        "terminated",
        &encode_json(&StateMsg::next(3, &end.as_ref())),
    )?;

    let d = out.join("json_action");
    write(
        &d,
        "pendulum",
        &encode_json(&ActionMsg::new(0, &first.action)),
    )?;
    write(
        &d,
        "mountain-car",
        &encode_json(&ActionMsg::new(7, &car[0].action)),
    )?;

    let d = out.join("json_steps");
    write(
        &d,
        "one",
        &encode_json(&StepMsg::new(first.t, &first.as_ref())),
    )?;
    let batch: Vec<StepMsg> = pendulum
        .iter()
        .map(|s| StepMsg::new(s.t, &s.as_ref()))
        .collect();
    write(&d, "batch", &encode_json(&batch))?;
    let mixed: Vec<StepMsg> = [&pendulum[1], &car[1]]
        .iter()
        .map(|s| StepMsg::new(None, &s.as_ref()))
        .collect();
    write(&d, "mixed-no-t", &encode_json(&mixed))?;

    let d = out.join("binary_steps");
    write(&d, "pendulum", &encode_binary_steps(&pendulum)?)?;
    write(&d, "mountain-car", &encode_binary_steps(&car[..1])?)?;
    let mut flags = car.clone();
    flags[1].truncated = true;
    flags[2].t = None;
    flags[0].episode_start = true;
    write(&d, "flags", &encode_binary_steps(&flags)?)?;

    let d = out.join("model");
    model_seeds(
        &d,
        "gp-action",
        &synthetic_snapshot(MonitorKind::GpAction, 3, 1, 3, 1)?,
    )?;
    model_seeds(
        &d,
        "gp-state",
        &synthetic_snapshot(MonitorKind::GpState, 2, 1, 2, 2)?,
    )?;
    let mut avg = synthetic_snapshot(MonitorKind::GpAction, 1, 1, 1, 3)?;
    avg.kind = MonitorKind::AvgReward { window: 10 };
    (avg.obs_dim, avg.action_dim, avg.gp) = (0, 0, None);
    avg.reference =
        ReferenceStats::from_scores(&[-1.0, -0.5, -0.75]).map_err(anyhow::Error::msg)?;
    model_seeds(&d, "avg-reward", &avg)?;

    let d = out.join("checkpoint");
    checkpoint_seeds(&d)?;

    let d = out.join("config");
    let example = include_str!("../config/envdrift.toml");
    write(&d, "envdrift.toml", example.as_bytes())?;
    write(
        &d,
        "avg-reward.toml",
        br#"[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:7447"]
[http]
token = "0123456789"
[limits]
max_agents = 10
[[monitor]]
name = "r"
agents = ["a-*", "b"]
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 5.0, mode = "up" }
options = { alarm_holdoff = 3 }
[[monitor]]
name = "k"
avg_reward = { window = 5, reference = "ref.jsonl" }
detector = { kind = "kswin", alpha = 0.005, window_size = 100, stat_size = 30 }
"#,
    )?;
    check(out)?;
    println!("wrote seeds under {}", out.display());
    Ok(())
}
