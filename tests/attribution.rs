//! Which dimension drifted, end to end: a GPAction agent whose second action dimension drifts
//! publishes over Zenoh (loopback, multicast scouting off) to a daemon started in process, and
//! the alarms and the incident it raises name `action[1]` as the dimension whose errors carry
//! the score, on Zenoh, over HTTP and in the alarm log. And the attribution window costs the
//! per-step path no allocation.

#![cfg(feature = "daemon")]

mod common;

use std::sync::Arc;

use common::{WAIT, client, free_port, get_json, metric, parse, wait_until};
use envdrift::daemon::{self, Daemon};
use envdrift::data::Transition;
use envdrift::detect::DetectorSpec;
use envdrift::model::{ModelSnapshot, MonitorKind, ReferenceStats, synthetic_snapshot};
use envdrift::monitor::{LoadedModel, Pipeline, PipelineOptions, StepScratch, score_all};
use envdrift::publisher::{AgentPublisher, PublishMode};
use serde_json::Value;

/// Counts allocations per thread, so a test can check that stepping allocates nothing while
/// other tests run beside it.
struct Counting;

thread_local! {
    static ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

// SAFETY: defers to the system allocator; only adds bookkeeping in a const thread-local.
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.dealloc(p, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|n| n.get())
}

/// The step the second action dimension drifts at.
const DRIFT_AT: u64 = 400;

/// A GPAction model of 2 observations and 2 actions (a synthetic GP) whose reference
/// statistics are those of [`transitions`]' undrifted steps, so the undrifted stream scores
/// like the reference and the drift stands out.
fn model() -> ModelSnapshot {
    let mut s = synthetic_snapshot(MonitorKind::GpAction, 2, 2, 8, 5).unwrap();
    let healthy = transitions(&s, 2000, u64::MAX);
    let loaded = LoadedModel::new(s.clone()).unwrap();
    let scores = score_all(&loaded, healthy.iter().map(|t| t.as_ref())).unwrap();
    s.reference = ReferenceStats::from_scores(&scores).unwrap();
    s
}

/// `n` steps of an agent whose actions are what the model predicts from `(S_t, S_{t+1} -
/// S_t)`, with noise of 0.01, until `drift_at`; from there its second action is 0.5 higher
/// than the dynamics imply (a changed actuator, say), the first unchanged. Rewards drop by
/// 3 at the drift too, for the AveStepRew monitor beside.
fn transitions(s: &ModelSnapshot, n: u64, drift_at: u64) -> Vec<Transition> {
    let gp = s.gp.as_ref().unwrap();
    let mut state = 11u64;
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (mut scratch, mut predicted) = ([0.0; 4], [0.0; 2]);
    (0..n)
        .map(|t| {
            let obs = vec![2.0 * uniform(), 2.0 * uniform()];
            let delta = [uniform(), uniform()];
            let next_obs: Vec<f64> = obs.iter().zip(&delta).map(|(o, d)| o + d).collect();
            gp.predict_mean_into(
                &[obs[0], obs[1], delta[0], delta[1]],
                &mut scratch,
                &mut predicted,
            );
            let drifted = t >= drift_at;
            let mut action: Vec<f64> = predicted.iter().map(|p| p + 0.02 * uniform()).collect();
            if drifted {
                action[1] += 0.5;
            }
            let reward = 3.4 * uniform() - if drifted { 3.0 } else { 0.0 };
            Transition {
                obs,
                action,
                reward,
                next_obs,
                terminated: false,
                truncated: false,
                agent: None,
                t: Some(t),
                episode_start: t == 0,
            }
        })
        .collect()
}

fn shares_sum_to_one(list: &Value) {
    let total: f64 = list
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["share"].as_f64().unwrap())
        .sum();
    assert!((total - 1.0).abs() < 1e-9, "{list}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drift_in_one_action_dimension_is_attributed_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let snapshot = model();
    snapshot.save(&dir.path().join("arm.envdrift")).unwrap();
    let zport = free_port();
    let monitors = format!(
        r#"
[[monitor]]
name = "gp"
agents = ["arm-*"]
model = "{}"
detector = {{ kind = "page-hinkley" }}

[[monitor]]
name = "reward"
agents = ["arm-*"]
avg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley" }}
"#,
        dir.path().join("arm.envdrift").display()
    );
    let config = parse(
        &common::config_text(zport, dir.path(), 4, None, &monitors),
        None,
    );
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    let alarms = session
        .declare_subscriber("envdrift/*/alarm")
        .await
        .unwrap();
    let incidents = session
        .declare_subscriber("envdrift/*/incident")
        .await
        .unwrap();
    // Binary batches of 50: the daemon scores each run before its detector sees it, so the
    // window must end at the alarm's step, not at the batch's.
    let mut agent = AgentPublisher::new(
        &session,
        "envdrift",
        "arm-1",
        PublishMode::Binary { batch: 50 },
    )
    .await
    .unwrap();
    agent.wait_matched(WAIT).await.unwrap();
    let steps = transitions(&snapshot, 700, DRIFT_AT);
    for tr in &steps {
        agent.send(tr).await.unwrap();
    }
    agent.flush().await.unwrap();

    // The first GP alarm, as published on Zenoh.
    let first = loop {
        let sample = tokio::time::timeout(WAIT, alarms.recv_async())
            .await
            .expect("no alarm on Zenoh")
            .unwrap();
        let alarm: Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        if alarm["monitor"] == "gp" {
            break alarm;
        }
    };
    assert!(first["step"].as_u64().unwrap() >= DRIFT_AT, "{first}");
    let a = &first["attribution"];
    assert_eq!(a["top_output"], "action[1]", "{first}");
    assert_eq!(a["outputs"][0]["name"], "action[1]", "{a}");
    assert_eq!(a["outputs"].as_array().unwrap().len(), 2, "{a}");
    assert_eq!(a["window_steps"], 100, "{a}");
    shares_sum_to_one(&a["outputs"]);
    shares_sum_to_one(&a["inputs"]);
    let mut inputs: Vec<&str> = a["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(a["top_input"], inputs[0], "{a}");
    inputs.sort();
    assert_eq!(
        inputs,
        ["delta_obs[0]", "delta_obs[1]", "obs[0]", "obs[1]"],
        "{a}"
    );

    // The incident it opened takes its attribution.
    let firing = loop {
        let sample = tokio::time::timeout(WAIT, incidents.recv_async())
            .await
            .expect("no incident on Zenoh")
            .unwrap();
        let incident: Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        if incident["monitor"] == "gp" {
            break incident;
        }
    };
    assert_eq!(firing["state"], "firing");
    assert_eq!(firing["attribution"], first["attribution"], "{firing}");
    assert_eq!(firing["last_attribution"], first["attribution"], "{firing}");

    // Every step scored and every alarm served: each GP alarm names action[1]; the reward
    // monitor's carry null.
    let scored = r#"envdrift_steps_total{agent="arm-1",monitor="gp"}"#;
    wait_until("all steps scored", || metric(addr, scored) == Some(700.0));
    let raised = |monitor: &str| {
        metric(
            addr,
            &format!(
                r#"envdrift_alarms_total{{agent="arm-1",monitor="{monitor}",detector="page-hinkley"}}"#
            ),
        )
        .unwrap_or(0.0) as usize
    };
    let total = raised("gp") + raised("reward");
    wait_until("the alarms served", || {
        get_json(addr, "/alarms?limit=1000")["alarms"]
            .as_array()
            .is_some_and(|a| a.len() == total)
    });
    let served = get_json(addr, "/alarms?limit=1000");
    let served = served["alarms"].as_array().unwrap();
    let gp: Vec<&Value> = served.iter().filter(|a| a["monitor"] == "gp").collect();
    assert!(!gp.is_empty());
    assert_eq!(gp[0], &first);
    for alarm in &gp {
        assert_eq!(alarm["attribution"]["top_output"], "action[1]", "{alarm}");
    }
    let reward: Vec<&Value> = served.iter().filter(|a| a["monitor"] == "reward").collect();
    assert!(!reward.is_empty(), "the rewards' drift raised no alarm");
    assert!(
        reward.iter().all(|a| a["attribution"].is_null()),
        "{reward:?}"
    );

    // The incident as `/incidents` serves it: the first alarm's attribution and the latest's.
    let id = first["incident"].as_u64().unwrap();
    let incident = get_json(addr, &format!("/incidents/{id}"));
    assert_eq!(incident["attribution"], first["attribution"], "{incident}");
    let last = gp.last().unwrap();
    assert_eq!(
        incident["last_attribution"], last["attribution"],
        "{incident}"
    );

    // The log keeps it.
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
    let logged = daemon::outlet::alarms::read_log(&dir.path().join("alarms.jsonl")).unwrap();
    let logged_first = logged.iter().find(|a| a.monitor == "gp").unwrap();
    let attribution = logged_first.attribution.as_ref().unwrap();
    assert_eq!(attribution.top_output, "action[1]");
    assert_eq!(
        serde_json::to_value(attribution).unwrap(),
        first["attribution"]
    );
    assert!(
        logged
            .iter()
            .filter(|a| a.monitor == "reward")
            .all(|a| a.attribution.is_none())
    );
}

/// The window is written in place: once warm, scoring undrifted steps one at a time or in
/// runs allocates nothing on this thread.
#[test]
fn steps_without_alarms_allocate_nothing() {
    let snapshot = model();
    let steps = transitions(&snapshot, 3000, u64::MAX);
    let model = LoadedModel::new(snapshot).unwrap();
    let spec = DetectorSpec::parse("page-hinkley", &[]).unwrap();
    let mut pipeline =
        Pipeline::new(Arc::clone(&model), &spec, PipelineOptions::default()).unwrap();
    let trs: Vec<_> = steps.iter().map(|t| t.as_ref()).collect();
    let (mut scratch, mut out) = (StepScratch::new(), Vec::with_capacity(64));
    let (warm, measured) = trs.split_at(1000);
    for run in warm.chunks(64) {
        pipeline.step_many(run, &mut scratch, &mut out);
    }
    let before = allocs();
    let mut alarms = 0;
    for run in measured[..1000].chunks(64) {
        pipeline.step_many(run, &mut scratch, &mut out);
        alarms += out.iter().flatten().filter(|o| o.alarm).count();
    }
    for tr in &measured[1000..] {
        alarms += usize::from(pipeline.step(tr).unwrap().alarm);
    }
    let spent = allocs() - before;
    assert_eq!(alarms, 0, "the undrifted stream raised alarms");
    assert_eq!(spent, 0, "{spent} allocations in 2000 steps");
    assert_eq!(pipeline.steps(), 3000);
}
