//! `envdrift train` end to end: synthetic dynamics with known noise, snapshot round trip,
//! determinism, agreement with the run-time monitors, and the command line.

use std::process::Command;
use std::sync::Arc;

use envdrift::data::{Transition, TransitionWriter};
use envdrift::model::{ModelSnapshot, MonitorKind};
use envdrift::monitor::{LoadedModel, score_all};
use envdrift::train::dataset::{gp_data, train_rows};
use envdrift::train::{FitOptions, LbfgsOptions, ReferenceSource, TrainConfig, train};
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;

const NOISE_SD: f64 = 0.02;

/// A damped, driven pendulum-like system `(x, v)` under a fixed controller with a known
/// exploration signal, and Gaussian process noise of sd [`NOISE_SD`] on both state changes.
fn simulate(n: usize, seed: u64) -> Vec<Transition> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    let (mut x, mut v) = (0.0f64, 0.0f64);
    for t in 0..n {
        if t % 60 == 0 {
            x = rng.random_range(-2.0..2.0);
            v = rng.random_range(-1.0..1.0);
        }
        let a = -1.5 * x - 0.8 * v + 0.7 * (0.37 * t as f64).sin();
        let e1: f64 = rng.sample(StandardNormal);
        let e2: f64 = rng.sample(StandardNormal);
        let nv = v + 0.3 * (a - 2.0 * x.sin()) + NOISE_SD * e1;
        let nx = x + 0.3 * nv + NOISE_SD * e2;
        let end = t % 60 == 59;
        out.push(Transition {
            obs: vec![x, v],
            action: vec![a],
            reward: -(x * x),
            next_obs: vec![nx, nv],
            terminated: false,
            truncated: end,
            agent: None,
            t: Some(t as u64),
            episode_start: false,
        });
        (x, v) = (nx, nv);
    }
    out
}

fn config(kind: MonitorKind) -> TrainConfig {
    TrainConfig {
        kind,
        fit: FitOptions {
            inducing: 15,
            seed: 7,
            lbfgs: LbfgsOptions {
                max_iters: 150,
                ..Default::default()
            },
            threads: 2,
            validation: None,
            learn_inducing: true,
        },
        label_transform: None,
        scoring: envdrift::train::Scoring::PAPER,
    }
}

/// `envdrift replay` of a trained model on a transition file exits 0.
fn replay_succeeds(model: &std::path::Path, data: &std::path::Path, detector: &str) {
    let replay = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(["replay", "--detector", detector, "--model"])
        .arg(model)
        .arg("--data")
        .arg(data)
        .output()
        .unwrap();
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}

fn variance(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64
}

#[test]
fn gp_state_recovers_the_noise_and_beats_a_constant_predictor() {
    let data = simulate(300, 1);
    let out = train(&data, "x", None, &config(MonitorKind::GpState), &()).unwrap();
    let r = &out.report;
    assert_eq!((r.rows, r.train_rows, r.heldout_rows), (300, 240, 60));
    let all = gp_data(MonitorKind::GpState, &data, None, None).unwrap();
    let held = all.slice(train_rows(300)..300);
    // The state change's noise: x' = x + 0.3 v' + e2 carries 0.3 e1 from v' as well.
    let true_var = [NOISE_SD * NOISE_SD * (1.0 + 0.09), NOISE_SD * NOISE_SD];
    for (j, &true_var) in true_var.iter().enumerate() {
        let noise_sd = r.outputs[j].noise.sqrt();
        let true_sd = true_var.sqrt();
        assert!(
            (noise_sd - true_sd).abs() < 0.3 * true_sd,
            "output {j}: learned noise sd {noise_sd}, true {true_sd}"
        );
        assert!(
            r.heldout_mse[j] < 1.6 * true_var,
            "output {j}: held-out MSE {} vs noise variance {true_var}",
            r.heldout_mse[j]
        );
        // A constant predictor's held-out MSE is at least the held-out target variance.
        let constant = variance(&held.target_column(j));
        assert!(
            r.heldout_mse[j] < 0.2 * constant,
            "output {j}: MSE {} vs constant {constant}",
            r.heldout_mse[j]
        );
        assert!(r.heldout_nlpd[j].is_finite());
    }
    assert_eq!(out.snapshot.meta.heldout_mse, r.heldout_mse);
    assert_eq!(r.reference_source, ReferenceSource::Heldout);
    assert_eq!(out.snapshot.reference.n, 60);
}

#[test]
fn snapshot_round_trips_predicts_the_same_and_is_deterministic() {
    let data = simulate(240, 2);
    let cfg = config(MonitorKind::GpAction);
    let a = train(&data, "abc", None, &cfg, &()).unwrap().snapshot;
    let b = train(&data, "abc", None, &cfg, &()).unwrap().snapshot;
    assert_eq!(
        a.to_bytes().unwrap(),
        b.to_bytes().unwrap(),
        "same data and seed, same bytes"
    );
    let other_seed = TrainConfig {
        fit: FitOptions {
            seed: 8,
            ..cfg.fit.clone()
        },
        ..cfg.clone()
    };
    let c = train(&data, "abc", None, &other_seed, &())
        .unwrap()
        .snapshot;
    assert_ne!(a.to_bytes().unwrap(), c.to_bytes().unwrap());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.envdrift");
    a.save(&path).unwrap();
    let back = ModelSnapshot::load(&path).unwrap();
    assert_eq!(back, a);
    let (m1, m2) = (
        LoadedModel::new(a).unwrap(),
        LoadedModel::new(back).unwrap(),
    );
    let s1 = score_all(&m1, data.iter().map(|t| t.as_ref())).unwrap();
    let s2 = score_all(&m2, data.iter().map(|t| t.as_ref())).unwrap();
    assert_eq!(
        s1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        s2.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}

/// The trainer's GP data and the run-time monitor must see the same inputs and targets: the
/// monitor's score is the MSE of the model's prediction on the trainer's row.
#[test]
fn training_rows_agree_with_the_run_time_monitors() {
    let data = simulate(200, 3);
    for kind in [MonitorKind::GpAction, MonitorKind::GpState] {
        let mut cfg = config(kind);
        cfg.fit.lbfgs.max_iters = 20;
        let snap = train(&data, "x", None, &cfg, &()).unwrap().snapshot;
        let gp = snap.gp.clone().unwrap();
        let rows = gp_data(kind, &data, None, None).unwrap();
        let model: Arc<LoadedModel> = LoadedModel::new(snap).unwrap();
        let scores = score_all(&model, data.iter().map(|t| t.as_ref())).unwrap();
        let (d, p) = (rows.input_dim, rows.output_dim);
        let mut scratch = vec![0.0; d];
        let mut pred = vec![0.0; p];
        for (i, (x, y)) in rows
            .inputs
            .chunks_exact(d)
            .zip(rows.targets.chunks_exact(p))
            .enumerate()
        {
            gp.predict_mean_into(x, &mut scratch, &mut pred);
            let mse = y
                .iter()
                .zip(&pred)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                / p as f64;
            assert_eq!(mse.to_bits(), scores[i].to_bits(), "{kind:?} row {i}");
        }
    }
}

#[test]
fn reference_file_sets_the_statistics_and_bad_data_is_named() {
    let data = simulate(200, 4);
    let reference = simulate(90, 5);
    let out = train(
        &data,
        "x",
        Some(&reference),
        &config(MonitorKind::GpAction),
        &(),
    )
    .unwrap();
    assert_eq!(out.report.reference_source, ReferenceSource::File);
    assert_eq!(out.snapshot.reference.n, 90);
    let mut bad = reference.clone();
    bad[3].obs.push(1.0);
    let err = train(&data, "x", Some(&bad), &config(MonitorKind::GpAction), &()).unwrap_err();
    assert!(err.to_string().contains("row 3"), "{err}");
    let err = train(&data[..12], "x", None, &config(MonitorKind::GpAction), &()).unwrap_err();
    assert!(err.to_string().contains("too few rows"), "{err}");
    let err = train(
        &data,
        "x",
        None,
        &config(MonitorKind::AvgReward { window: 10 }),
        &(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("not a GP monitor"), "{err}");
}

fn write_jsonl(path: &std::path::Path, rows: &[Transition]) {
    let f = std::fs::File::create(path).unwrap();
    let mut w = TransitionWriter::new(std::io::BufWriter::new(f));
    for r in rows {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn cli_trains_a_model_that_replay_serves_and_names_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("train.jsonl");
    let model = dir.path().join("m.envdrift");
    write_jsonl(&data, &simulate(240, 6));
    let out = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args([
            "train",
            "--monitor",
            "action",
            "--inducing",
            "12",
            "--max-iters",
            "60",
        ])
        .args(["--seed", "3", "--json", "--quiet", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(&model)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["monitor"], "gp-action");
    assert_eq!(summary["train_rows"], 192);
    assert_eq!(summary["outputs"].as_array().unwrap().len(), 1);
    assert!(summary["outputs"][0]["heldout_mse"].as_f64().unwrap() >= 0.0);
    let snap = ModelSnapshot::load(&model).unwrap();
    assert_eq!(snap.meta.seed, 3);
    assert_eq!(snap.meta.data_sha256.len(), 64);
    assert!(snap.meta.created_unix > 0);
    assert_eq!(summary["model_id"], snap.id().unwrap());
    // envdrift's default score: compressed above the targets' variance.
    assert_eq!(summary["score_compress"], 1.0);
    assert_eq!(snap.score.compress, 1.0);

    replay_succeeds(&model, &data, "page-hinkley");

    // A compression the score cannot take is refused before any fitting, naming the flag.
    let bad = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(["train", "--monitor", "action", "--score", "nlpd"])
        .args(["--score-compress", "0.5", "--quiet", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(dir.path().join("never.envdrift"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2), "{bad:?}");
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("--score-compress") && stderr.contains("nlpd"),
        "{stderr}"
    );
    assert!(!dir.path().join("never.envdrift").exists());

    // A constant observation column (Reacher's target never moves within an episode) does not
    // stop the fit: it is left out with a warning that names it, and the model records it.
    let mut rows = simulate(240, 7);
    for r in &mut rows {
        r.obs[1] = 0.5;
    }
    write_jsonl(&data, &rows);
    let dropped = dir.path().join("dropped.envdrift");
    let out = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(["train", "--monitor", "state", "--quiet", "--json", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(&dropped)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: GP input column 1 (obs[1]) is constant"),
        "{err}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["dropped_inputs"][0]["column"], 1);
    assert_eq!(summary["dropped_inputs"][0]["name"], "obs[1]");
    let snap = ModelSnapshot::load(&dropped).unwrap();
    let gp = snap.gp.as_ref().unwrap();
    assert_eq!(gp.standardizer.dropped(), vec![1]);
    assert_eq!((gp.input_dim(), gp.feature_dim()), (3, 2));
    assert!(
        snap.meta
            .notes
            .iter()
            .any(|(k, v)| k == "dropped_inputs" && v == "1 (obs[1])"),
        "{:?}",
        snap.meta.notes
    );
    let inspect = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .arg("inspect")
        .arg(&dropped)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(text.contains("input columns 1 left out"), "{text}");
    replay_succeeds(&dropped, &data, "adwin");

    // Only a data set whose every input is constant is refused, naming a column.
    for r in &mut rows {
        r.obs = vec![0.5, 0.5];
        r.action = vec![1.0];
    }
    write_jsonl(&data, &rows);
    let out = Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(["train", "--monitor", "state", "--quiet", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(dir.path().join("bad.envdrift"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("obs[0]") && err.contains("constant"), "{err}");
    assert!(!dir.path().join("bad.envdrift").exists());
}

#[test]
fn cli_early_stopping_and_fixed_inducing_inputs_are_reported_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("train.jsonl");
    let model = dir.path().join("m.envdrift");
    write_jsonl(&data, &simulate(240, 6));
    let train = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_envdrift"))
            .args(["train", "--monitor", "state", "--inducing", "12"])
            .args(["--max-iters", "60", "--json", "--quiet", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&model)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = train(&[
        "--validation",
        "0.25",
        "--validate-every",
        "5",
        "--patience",
        "2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for o in summary["outputs"].as_array().unwrap() {
        let v = &o["validation"];
        // 25% of the 192 fitted rows.
        assert_eq!(v["rows"], 48, "{o}");
        let best = v["best_iteration"].as_u64().unwrap();
        let iterations = o["iterations"].as_u64().unwrap();
        assert!(
            best <= iterations && best % 5 == 0 || best == iterations,
            "{o}"
        );
        assert!(v["best_mse"].as_f64().unwrap() >= 0.0);
        if o["stop"] == "early-stop" {
            assert_eq!(iterations, best + 10, "{o}");
        }
    }
    let notes = ModelSnapshot::load(&model).unwrap().meta.notes;
    assert!(
        notes
            .iter()
            .any(|(k, v)| k == "validation" && v == "fraction=0.25 every=5 patience=2"),
        "{notes:?}"
    );

    let out = train(&["--fixed-inducing"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(summary["outputs"][0]["validation"].is_null());
    let notes = ModelSnapshot::load(&model).unwrap().meta.notes;
    assert!(
        notes
            .iter()
            .any(|(k, v)| k == "inducing_inputs" && v == "fixed-kmeans"),
        "{notes:?}"
    );

    let out = train(&["--validation", "0.7"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("validation fraction") && err.contains("0.7"),
        "{err}"
    );
}

#[test]
fn cli_says_why_each_output_stopped_and_refuses_bad_convergence_options() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("train.jsonl");
    write_jsonl(&data, &simulate(240, 6));
    let train = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_envdrift"))
            .args(["train", "--monitor", "state", "--inducing", "12", "--json"])
            .args(["--quiet", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(dir.path().join("m.envdrift"))
            .args(extra)
            .output()
            .unwrap()
    };
    // Default options: every output ends on the convergence rule, long before the cap.
    let out = train(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &summary["convergence"];
    let defaults = LbfgsOptions::default();
    assert_eq!(c["max_iters"], defaults.max_iters);
    assert_eq!(c["ftol"], defaults.ftol);
    assert_eq!(c["gtol"], defaults.gtol);
    assert_eq!(c["window"], defaults.window);
    let outputs = summary["outputs"].as_array().unwrap();
    assert_eq!(outputs.len(), 2);
    for o in outputs {
        let stop = o["stop"].as_str().unwrap();
        assert!(stop == "ftol" || stop == "gtol", "{o}");
        assert!(o["iterations"].as_u64().unwrap() < 500, "{o}");
        assert!(o["objective"].as_f64().unwrap().is_finite(), "{o}");
        let g = o["grad_norm"].as_f64().unwrap();
        let change = o["objective_change"].as_f64().unwrap();
        assert!(
            (stop == "ftol" && change <= defaults.ftol) || (stop == "gtol" && g <= defaults.gtol),
            "{o}"
        );
    }
    // A cap below that: the cap is the reason given.
    let out = train(&["--max-iters", "3"]);
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for o in summary["outputs"].as_array().unwrap() {
        assert_eq!(
            (o["stop"].as_str(), o["iterations"].as_u64()),
            (Some("max-iters"), Some(3))
        );
    }
    // Options no fit can run with: refused before any fitting, naming the flags.
    for bad in [
        &["--tol-window", "0"][..],
        &["--tol=-1"],
        &["--gtol", "NaN"],
        &["--max-iters", "0"],
    ] {
        let out = train(bad);
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--tol-window or --gtol"), "{bad:?}: {err}");
    }
}
