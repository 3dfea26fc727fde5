//! The `replay` and `inspect` subcommands, end to end through the binary.

use std::path::Path;
use std::process::{Command, Output};

use envdrift::data::{Transition, TransitionWriter};
use envdrift::model::{MonitorKind, synthetic_snapshot};

fn envdrift(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(args)
        .output()
        .expect("run envdrift")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Rewards around -1 (a deterministic wobble) that fall to around -3 from step `drift_at`.
fn reward_file(path: &Path, steps: usize, drift_at: usize) {
    let mut w = TransitionWriter::new(std::fs::File::create(path).unwrap());
    for i in 0..steps {
        let wobble = ((i * 37) % 11) as f64 / 10.0 - 0.5;
        let reward = if i < drift_at { -1.0 } else { -3.0 } + wobble;
        w.write(&Transition {
            obs: vec![0.0],
            action: vec![0.0],
            reward,
            next_obs: vec![0.0],
            terminated: false,
            truncated: i % 200 == 199,
            agent: None,
            t: Some(i as u64),
            episode_start: false,
        })
        .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn replay_avg_reward_detects_a_reward_drop_after_the_drift() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, production) = (dir.path().join("ref.jsonl"), dir.path().join("prod.jsonl"));
    reward_file(&reference, 1000, usize::MAX);
    reward_file(&production, 2000, 1000);
    let scores = dir.path().join("scores.csv");
    // The one replay of this test, with more flags each time.
    let replay = |more: &[&str]| {
        let mut args = vec![
            "replay",
            "--monitor",
            "avg-reward",
            "--window",
            "20",
            "--reference",
            reference.to_str().unwrap(),
            "--data",
            production.to_str().unwrap(),
            "--detector",
            "page-hinkley",
        ];
        args.extend_from_slice(more);
        envdrift(&args)
    };
    let out = replay(&["--json", "--scores", scores.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(report["steps"], 2000);
    assert_eq!(report["monitor"], "avg-reward-20");
    let alarms = report["alarms"].as_array().unwrap();
    assert!(!alarms.is_empty(), "no alarm: {report}");
    let first = alarms[0]["step"].as_u64().unwrap();
    assert!((1000..1200).contains(&first), "first alarm at {first}");
    assert!(alarms.iter().all(|a| a["score"].as_f64().unwrap() < 0.0));
    // The alarms grouped as the daemon groups them: the drift lasts to the end, so its
    // incident is still open, and every alarm is in one incident.
    let incidents = report["incidents"].as_array().unwrap();
    let last = incidents.last().unwrap();
    assert!(last["resolved_step"].is_null(), "{report}");
    let counted: u64 = incidents
        .iter()
        .map(|i| i["alarms"].as_u64().unwrap())
        .sum();
    assert_eq!(counted as usize, alarms.len());
    let csv = std::fs::read_to_string(&scores).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "agent,step,raw,score,alarm");
    assert_eq!(lines.len(), 2001);
    // Warm-up: no score until the window is full.
    assert_eq!(lines[1], ",0,,,0");
    assert!(lines[20].starts_with(",19,"));
    assert!(!lines[20].ends_with(",,0"));

    // With the drift step known: false alarms and delay, as eval counts them.
    let drift = |at: &str, json: bool| {
        if json {
            replay(&["--drift-at", at, "--json"])
        } else {
            replay(&["--drift-at", at])
        }
    };
    let out = drift("1000", true);
    assert!(out.status.success(), "{}", stderr(&out));
    let r: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let d = &r["drift"];
    assert_eq!(d["drift_at"], 1000);
    let row = &d["agents"][0];
    let before = alarms
        .iter()
        .filter(|a| a["step"].as_u64().unwrap() < 1000)
        .count();
    assert_eq!(row["false_alarms"], before as u64, "{d}");
    assert_eq!(row["delay"], first - 1000, "{d}");
    assert_eq!(row["penalised_delay"], row["delay"]);
    let text = stdout(&drift("1000", false));
    assert!(
        text.contains(&format!(
            "drift at step 1000: {before} false alarms before it, delay {} steps",
            first - 1000
        )),
        "{text}"
    );
    // A drift step beyond the data is an error naming both numbers.
    let out = drift("5000", false);
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(
        e.contains("--drift-at 5000") && e.contains("2000 steps"),
        "{e}"
    );
}

/// A drift in the second of two action dimensions: every alarm `replay` reports names it
/// (`attribution`), in its JSON and in its text.
#[test]
fn replay_names_the_drifted_action_dimension() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.envdrift");
    synthetic_snapshot(MonitorKind::GpAction, 2, 2, 20, 5)
        .unwrap()
        .save(&model)
        .unwrap();
    let data = dir.path().join("d.jsonl");
    let mut w = TransitionWriter::new(std::fs::File::create(&data).unwrap());
    for i in 0..400 {
        let x = (i as f64 * 0.1).sin();
        w.write(&Transition {
            obs: vec![x, 0.5 * x],
            action: vec![0.0, if i < 200 { 0.0 } else { 5.0 }],
            reward: 0.0,
            next_obs: vec![x + 0.1, 0.5 * x],
            terminated: false,
            truncated: false,
            agent: None,
            t: None,
            episode_start: false,
        })
        .unwrap();
    }
    w.finish().unwrap();
    let args = [
        "replay",
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--detector",
        "page-hinkley",
    ];
    let out = envdrift(&[&args[..], &["--json"]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let alarms = report["alarms"].as_array().unwrap();
    let drifted: Vec<_> = alarms
        .iter()
        .filter(|a| a["step"].as_u64().unwrap() >= 200)
        .collect();
    assert!(!drifted.is_empty(), "{report}");
    for a in drifted {
        assert_eq!(a["attribution"]["top_output"], "action[1]", "{a}");
    }
    let out = envdrift(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out)
            .lines()
            .any(|l| l.starts_with("alarm step ") && l.contains(": action[1] (")),
        "{}",
        stdout(&out)
    );
}

#[test]
fn replay_gp_action_model_and_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.envdrift");
    synthetic_snapshot(MonitorKind::GpAction, 3, 1, 20, 5)
        .unwrap()
        .save(&model)
        .unwrap();
    let data = dir.path().join("d.jsonl");
    let mut w = TransitionWriter::new(std::fs::File::create(&data).unwrap());
    for i in 0..300 {
        let x = (i as f64 * 0.1).sin();
        w.write(&Transition {
            obs: vec![x, 0.5 * x, 1.0],
            action: vec![if i < 150 { 0.0 } else { 3.0 }],
            reward: 0.0,
            next_obs: vec![x + 0.1, 0.5 * x, 1.0],
            terminated: false,
            truncated: false,
            agent: Some(if i % 2 == 0 { "a".into() } else { "b".into() }),
            t: None,
            episode_start: false,
        })
        .unwrap();
    }
    w.finish().unwrap();
    let out = envdrift(&[
        "replay",
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--detector",
        "adwin",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // Two agents of 150 steps each; both see the action jump at their step 75.
    assert!(stderr(&out).starts_with("300 steps"), "{}", stderr(&out));
    for agent in ["a", "b"] {
        let first = stdout(&out)
            .lines()
            .find(|l| l.starts_with(&format!("alarm agent {agent} ")))
            .map(|l| l.split_whitespace().nth(4).unwrap().parse::<u64>().unwrap());
        assert!(
            matches!(first, Some(s) if s >= 75),
            "agent {agent}: {}",
            stdout(&out)
        );
    }

    let out = envdrift(&["inspect", model.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["monitor"], "gp-action");
    assert_eq!(v["gp_input_dim"], 6);
    assert_eq!(v["gp_outputs"].as_array().unwrap().len(), 1);
    assert_eq!(v["gp_outputs"][0]["inducing"], 20);
    assert_eq!(v["reference"]["sample"], 400);
    let text = envdrift(&["inspect", model.to_str().unwrap()]);
    assert!(stdout(&text).contains("gp-action"), "{}", stdout(&text));
}

#[test]
fn bad_input_names_the_problem_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.envdrift");
    synthetic_snapshot(MonitorKind::GpAction, 3, 1, 5, 5)
        .unwrap()
        .save(&model)
        .unwrap();
    let data = dir.path().join("d.jsonl");
    std::fs::write(
        &data,
        "{\"obs\":[0,0,0],\"action\":[0],\"reward\":0,\"next_obs\":[0,0,0]}\n{\"obs\":[0,0],\"action\":[0],\"reward\":0,\"next_obs\":[0,0]}\n",
    )
    .unwrap();
    let m = model.to_str().unwrap();
    let d = data.to_str().unwrap();
    let out = envdrift(&["replay", "--model", m, "--data", d, "--detector", "adwin"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("line 2") && stderr(&out).contains("obs"),
        "{}",
        stderr(&out)
    );

    let out = envdrift(&["replay", "--model", m, "--data", d, "--detector", "cusum"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("unknown detector `cusum`"),
        "{}",
        stderr(&out)
    );

    let out = envdrift(&[
        "replay",
        "--model",
        m,
        "--data",
        d,
        "--detector",
        "adwin",
        "--param",
        "deltaa=1",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("deltaa"), "{}", stderr(&out));

    let mut bytes = std::fs::read(&model).unwrap();
    bytes.truncate(bytes.len() - 10);
    std::fs::write(&model, bytes).unwrap();
    let out = envdrift(&["inspect", m]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("truncated"), "{}", stderr(&out));

    let out = envdrift(&[
        "replay",
        "--monitor",
        "avg-reward",
        "--data",
        d,
        "--detector",
        "adwin",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--reference"), "{}", stderr(&out));
}

/// One AveStepRew configuration, two paths: `replay`'s flags and the daemon's `avg_reward`
/// table (through `serve --check`, which loads monitors as `serve` does). Alarms and metrics
/// carry the model id, so both must name the same model; and the id is the same from a
/// reference file as from the statistics it gives.
#[test]
fn replay_and_serve_give_avg_reward_the_same_model_id() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, data) = (dir.path().join("ref.jsonl"), dir.path().join("data.jsonl"));
    reward_file(&reference, 400, usize::MAX);
    reward_file(&data, 100, usize::MAX);
    let replay_id = |source: &[&str]| {
        let mut args = vec!["replay", "--monitor", "avg-reward", "--window", "10"];
        args.extend_from_slice(source);
        args.extend_from_slice(&[
            "--data",
            data.to_str().unwrap(),
            "--detector",
            "adwin",
            "--json",
        ]);
        let out = envdrift(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
        v["model_id"].as_str().unwrap().to_string()
    };
    let serve_id = |avg_reward: &str| {
        let config = dir.path().join("envdrift.toml");
        std::fs::write(
            &config,
            format!(
                "[alarms]\nlog = \"{}\"\n[[monitor]]\nname = \"reward\"\navg_reward = {avg_reward}\ndetector = {{ kind = \"adwin\" }}\n",
                dir.path().join("alarms.jsonl").display()
            ),
        )
        .unwrap();
        let out = envdrift(&["serve", "--check", "--config", config.to_str().unwrap()]);
        assert!(out.status.success(), "{}", stderr(&out));
        // Logs to a pipe are plain text: no colour codes for a file or journald to keep.
        let log = stderr(&out);
        assert!(log.contains(" INFO "), "{log}");
        assert!(!log.contains('\u{1b}'), "colour codes in {log:?}");
        // "monitor reward: avg-reward-10 model <id> from ..."
        let text = stdout(&out);
        let id = text
            .split(" model ")
            .nth(1)
            .and_then(|r| r.split(' ').next());
        id.unwrap_or_else(|| panic!("no model id in {text}"))
            .to_string()
    };
    let given = replay_id(&["--mu", "-1.0", "--sigma", "0.25"]);
    assert_eq!(given.len(), 12);
    assert_eq!(serve_id("{ window = 10, mu = -1.0, sigma = 0.25 }"), given);
    let measured = replay_id(&["--reference", reference.to_str().unwrap()]);
    assert_ne!(measured, given);
    assert_eq!(
        serve_id(&format!(
            "{{ window = 10, reference = \"{}\" }}",
            reference.display()
        )),
        measured
    );
}

/// `replay` sends consecutive rows of one agent through its pipeline together (batched GP
/// prediction): a file with each agent's rows in one block gives the alarms of the same rows
/// interleaved (one row at a time), agent by agent, and the same raw scores to rounding.
#[test]
fn replay_in_blocks_and_interleaved_agree() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.envdrift");
    // Ten observations: twenty GP features, wide enough for the batched prediction
    // (`BATCH_MIN_FEATURES`).
    synthetic_snapshot(MonitorKind::GpAction, 10, 1, 30, 9)
        .unwrap()
        .save(&model)
        .unwrap();
    let row = |agent: &str, i: usize| {
        let x = (i as f64 * 0.13).sin();
        let obs = |shift: f64| {
            (0..10)
                .map(|k| (x + shift + 0.1 * k as f64).sin())
                .collect()
        };
        Transition {
            obs: obs(0.0),
            action: vec![if i < 200 { 0.1 * x } else { 2.0 + x }],
            reward: 0.0,
            next_obs: obs(0.1),
            terminated: i % 50 == 49,
            truncated: false,
            agent: Some(agent.into()),
            t: None,
            episode_start: false,
        }
    };
    let write = |name: &str, rows: Vec<Transition>| {
        let path = dir.path().join(name);
        let mut w = TransitionWriter::new(std::fs::File::create(&path).unwrap());
        for r in rows {
            w.write(&r).unwrap();
        }
        w.finish().unwrap();
        path
    };
    let n = 333;
    let blocks = write(
        "blocks.jsonl",
        (0..n)
            .map(|i| row("a", i))
            .chain((0..n).map(|i| row("b", i)))
            .collect(),
    );
    let mixed = write(
        "mixed.jsonl",
        (0..n).flat_map(|i| [row("a", i), row("b", i)]).collect(),
    );
    let run = |data: &Path, scores: &Path| {
        let out = envdrift(&[
            "replay",
            "--model",
            model.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--detector",
            "page-hinkley",
            "--scores",
            scores.to_str().unwrap(),
            "--json",
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
        let mut alarms: Vec<(String, u64)> = v["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| {
                (
                    a["agent"].as_str().unwrap().to_string(),
                    a["step"].as_u64().unwrap(),
                )
            })
            .collect();
        alarms.sort();
        let mut raw: Vec<(String, u64, String)> = std::fs::read_to_string(scores)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[0].to_string(), f[1].parse().unwrap(), f[2].to_string())
            })
            .collect();
        raw.sort_by(|x, y| (&x.0, x.1).cmp(&(&y.0, y.1)));
        (alarms, raw)
    };
    let (a1, r1) = run(&blocks, &dir.path().join("s1.csv"));
    let (a2, r2) = run(&mixed, &dir.path().join("s2.csv"));
    assert!(a1.iter().any(|(a, _)| a == "a") && a1.iter().any(|(a, _)| a == "b"));
    assert_eq!(a1, a2);
    assert_eq!(r1.len(), 2 * n);
    for ((ag1, s1, v1), (ag2, s2, v2)) in r1.iter().zip(&r2) {
        assert_eq!((ag1, s1), (ag2, s2));
        let (x, y): (f64, f64) = (v1.parse().unwrap(), v2.parse().unwrap());
        // One output: the root of the raw score is the error; predictions agree to rounding.
        assert!(
            (x.sqrt() - y.sqrt()).abs() <= 1e-10,
            "{ag1} {s1}: {x} vs {y}"
        );
    }
}

/// `serve --check` finds what a start would trip on beyond the file: here a port in use and an
/// alarm log in a directory that does not exist, each named once with its key; with
/// `--no-host-checks` (a configuration checked beside the daemon that holds the port) it passes.
#[test]
fn serve_check_names_a_busy_port_and_an_unwritable_log_once() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let config = dir.path().join("envdrift.toml");
    std::fs::write(
        &config,
        format!(
            "[http]\nlisten = \"127.0.0.1:{port}\"\n[zenoh]\nlisten = []\nconnect = []\n[alarms]\nlog = \"{}\"\n[checkpoint]\nenabled = false\n[[monitor]]\nname = \"reward\"\navg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"adwin\" }}\n",
            dir.path().join("missing/alarms.jsonl").display()
        ),
    )
    .unwrap();
    let out = envdrift(&["serve", "--check", "--config", config.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.matches("http.listen").count(), 1, "{err}");
    assert!(
        err.contains(&format!("cannot listen on 127.0.0.1:{port}")),
        "{err}"
    );
    assert_eq!(err.matches("alarms.log").count(), 1, "{err}");
    assert!(err.contains("does not exist"), "{err}");
    assert!(err.contains("2 problem(s)"), "{err}");
    let out = envdrift(&[
        "serve",
        "--check",
        "--no-host-checks",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    drop(taken);
}
