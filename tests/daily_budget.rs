//! A daily false-alarm budget through the real daemon (Zenoh and HTTP on loopback): a monitor
//! with `false_alarms_per_day` measures its agents' step rate, derives the ARL0 that spends
//! the budget, recalibrates its detectors to it and shows the arithmetic in `/agents`.
#![cfg(feature = "daemon")]

mod common;

use std::sync::Arc;
use std::time::Duration;

use common::{WAIT, client, free_port, get_json, parse};
use envdrift::calibrate::{
    Budget, CalibrationRequest, ReferenceEpisodes, SearchSettings, calibrate,
};
use envdrift::daemon::Daemon;
use envdrift::data::Transition;
use envdrift::detect::DetectorSpec;
use envdrift::model::{ModelSnapshot, MonitorKind, synthetic_snapshot};
use envdrift::monitor::{LoadedModel, PipelineOptions};
use envdrift::publisher::{AgentPublisher, PublishMode};
use serde_json::Value;

/// A synthetic GPAction model (observations of 1, actions of 1) calibrated, Page-Hinkley
/// only, to 2,000 steps on 200 episodes of varied scores.
fn calibrated_model() -> ModelSnapshot {
    let mut snapshot = synthetic_snapshot(MonitorKind::GpAction, 1, 1, 4, 0).unwrap();
    let episodes = ReferenceEpisodes::synthetic().unwrap();
    let model = Arc::new(LoadedModel::new(snapshot.clone()).unwrap());
    let out = calibrate(
        &model,
        &episodes,
        &CalibrationRequest {
            budget: Budget::new(2_000.0).unwrap(),
            detectors: vec![DetectorSpec::default_for("page-hinkley").unwrap()],
            rules: PipelineOptions::default(),
            settings: SearchSettings::default(),
            threads: 1,
            sources: vec![("synthetic".into(), String::new())],
            created_unix: 0,
            progress: &(),
        },
    )
    .unwrap();
    snapshot.calibration = Some(out.calibration);
    snapshot
}

fn step(t: u64) -> Transition {
    let x = ((t * 7919) % 101) as f64 / 101.0;
    Transition {
        obs: vec![x],
        action: vec![0.1 * x],
        reward: 0.0,
        next_obs: vec![x + 0.01],
        terminated: false,
        truncated: false,
        agent: None,
        t: Some(t),
        episode_start: t == 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_daily_budget_becomes_an_arl0_from_the_measured_step_rate() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.envdrift");
    calibrated_model().save(&path).unwrap();
    let zport = free_port();
    // About 100 steps/s: 8.6 M steps a day; 1440 false alarms a day are one per ~6,000 steps,
    // three times the model's 2,000, so the monitor must recalibrate.
    let per_day = 1440.0;
    let text = common::config_text(
        zport,
        dir.path(),
        16,
        None,
        &format!(
            "[[monitor]]\nname = \"m\"\nmodel = \"{}\"\ndetector = {{ kind = \"page-hinkley\" }}\nfalse_alarms_per_day = {per_day}\n",
            path.display()
        ),
    )
    .replace(
        "[alarms]\n",
        "[alarms]\nstep_rate_window = \"3s\"\nmax_false_alarm_every = 1e6\n",
    );
    let daemon = Daemon::start(parse(&text, None)).await.unwrap();
    let addr = daemon.http_addr();

    // Before any step: the file's calibration, and the budget measuring (the keeper's first
    // pass runs as the daemon starts; wait for it rather than race it).
    let deadline = tokio::time::Instant::now() + WAIT;
    let view = loop {
        let view = get_json(addr, "/agents");
        if view["budgets"][0].is_object() || tokio::time::Instant::now() > deadline {
            break view;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(view["budgets"][0]["monitor"], "m", "{view}");
    assert_eq!(view["budgets"][0]["state"], "measuring", "{view}");
    assert_eq!(view["budgets"][0]["calibrated_every"], 2000.0, "{view}");
    assert_eq!(view["budgets"][0]["shared_with"], Value::Null, "{view}");

    let session = client(zport).await;
    let mut agent = AgentPublisher::new(&session, "envdrift", "arm-1", PublishMode::StepJson)
        .await
        .unwrap();
    agent.wait_matched(WAIT).await.unwrap();
    let deadline = tokio::time::Instant::now() + WAIT * 2;
    let mut t = 0;
    let status = loop {
        for _ in 0..10 {
            agent.send(&step(t)).await.unwrap();
            t += 1;
        }
        agent.flush().await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        if t % 100 == 0 {
            let view = get_json(addr, "/agents");
            let b = view["budgets"][0].clone();
            let slot = &view["agents"][0]["monitors"][0];
            if b["state"] == "calibrated"
                && b["calibrated_every"].as_f64() != Some(2000.0)
                && slot["false_alarm_every"] == b["calibrated_every"]
            {
                break view;
            }
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no recalibration: {}",
            get_json(addr, "/agents")
        );
    };
    let b = &status["budgets"][0];
    let d = &b["derivation"];
    let f = |v: &Value| v.as_f64().unwrap();
    // The arithmetic, as shown: steps a day from the measured rate; one member takes the whole
    // budget; the ARL0 spends it; no limit applies here.
    assert!(f(&d["steps_per_second"]) > 0.0, "{b}");
    assert!(
        (f(&d["steps_per_day"]) - 86_400.0 * f(&d["steps_per_second"])).abs() < 1e-6,
        "{b}"
    );
    assert_eq!(d["fleet_members"], 1, "{b}");
    assert_eq!(f(&d["share_per_day"]), per_day, "{b}");
    assert!(
        (f(&d["derived_every"]) - f(&d["steps_per_day"]) / per_day).abs() < 1e-6,
        "{b}"
    );
    assert_eq!(d["limited_by"], Value::Null, "{b}");
    assert_eq!(d["target_every"], d["derived_every"], "{b}");
    assert!(b["arithmetic"].as_str().unwrap().contains("ARL0 ="), "{b}");
    // The detectors run at a budget within the hysteresis of the target, and the agent's
    // monitor says it is calibrated to it.
    let (target, running) = (f(&d["target_every"]), f(&b["calibrated_every"]));
    assert!(
        (1.0 / 1.5..=1.5).contains(&(target / running)),
        "{target} vs {running}: {b}"
    );
    let slot = &status["agents"][0]["monitors"][0];
    assert_eq!(slot["detector_origin"], "calibrated", "{slot}");
    assert_eq!(b["agents"], 1, "{b}");

    daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_daily_budget_needs_a_model_that_can_be_calibrated() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    // AveStepRew with given statistics has no reference to calibrate from: refused at start,
    // naming the key, whether the budget is the monitor's or [alarms]'s.
    for (extra, alarms, key) in [
        ("false_alarms_per_day = 24\n", "", "false_alarms_per_day:"),
        (
            "",
            "false_alarms_per_day = 24\n",
            "false_alarms_per_day (from [alarms]):",
        ),
    ] {
        let text = common::config_text(
            zport,
            dir.path(),
            16,
            None,
            &format!(
                "[[monitor]]\nname = \"r\"\navg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"adwin\" }}\n{extra}"
            ),
        )
        .replace("[alarms]\n", &format!("[alarms]\n{alarms}"));
        let err = match Daemon::start(parse(&text, None)).await {
            Ok(_) => panic!("started without a calibration reference"),
            Err(e) => e.to_string(),
        };
        assert!(err.starts_with(&format!("monitor[0] (r).{key}")), "{err}");
        assert!(err.contains("no calibration reference"), "{err}");
    }
}
