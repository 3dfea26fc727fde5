//! `envdrift eval --data DIR --report OUT` end to end on a small recorded set, the CI smoke
//! test of the evaluation: the set is written in the recording format (`manifest.json` and
//! transition files, as `bench/agents/record.py` writes them) from the built-in simulator,
//! then evaluated through the same code path as gymnasium recordings, and the report's
//! contents are checked.

use std::path::Path;
use std::process::{Command, Output};

fn envdrift(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn sim(out: &Path, steps: u32, seed: u64, drift_at: Option<u32>) {
    let (steps, seed) = (steps.to_string(), seed.to_string());
    let mut args = vec![
        "sim", "--env", "pendulum", "--steps", &steps, "--seed", &seed, "--out",
    ];
    let out = out.to_str().unwrap();
    args.push(out);
    let d;
    if let Some(at) = drift_at {
        d = at.to_string();
        args.extend(["--drift-at", &d, "--param", "g=10.5"]);
    }
    ok(&envdrift(&args));
}

/// A recorded set of `models` models with `runs` production runs each, drifting at 250.
fn write_set(dir: &Path, models: u64, runs: u64) {
    let mut entries = Vec::new();
    for m in 0..models {
        let sub = dir.join(format!("model-{m}"));
        std::fs::create_dir_all(&sub).unwrap();
        let base = 100 * m;
        sim(&sub.join("train.jsonl"), 200, base, None);
        sim(&sub.join("reference.jsonl"), 300, base + 1, None);
        let mut prod = Vec::new();
        for r in 0..runs {
            let name = format!("model-{m}/production-{r}.jsonl");
            sim(&dir.join(&name), 500, base + 10 + r, Some(250));
            prod.push(serde_json::json!(name));
        }
        entries.push(serde_json::json!({
            "seed": base,
            "train": format!("model-{m}/train.jsonl"),
            "reference": format!("model-{m}/reference.jsonl"),
            "production": prod,
        }));
    }
    let manifest = serde_json::json!({
        "format": "envdrift-recording/1",
        "env": "pendulum",
        "gym_id": "Pendulum-v1",
        "policy": "fixed controller (envdrift sim)",
        "policy_file": "",
        "drift": "gravity g 10.0 -> 10.5",
        "drift_at": 250,
        "seed_base": 0,
        "label_transform": null,
        "models": entries,
        "returns": {},
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_vec_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

const SMALL: [&str; 8] = [
    "--inducing",
    "5",
    "--max-iters",
    "15",
    "--detectors",
    "page-hinkley,adwin",
    "--jobs",
    "2",
];

#[test]
fn a_recorded_set_gives_the_tables_and_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("pendulum");
    write_set(&set, 2, 2);
    // As a single-dimension drift's set names it (gravity acts through Pendulum's one action
    // dimension, so every attribution must name it).
    let path = set.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    manifest["drift_name"] = serde_json::json!("gravity");
    manifest["drifted_action"] = serde_json::json!(0);
    std::fs::write(&path, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    let report = dir.path().join("report");
    let mut args = vec!["eval", "--data", set.to_str().unwrap()];
    args.extend(SMALL);
    args.extend([
        "--variant",
        "paper",
        "--variant",
        "envdrift",
        "--variant",
        "robust:score=ssr,floor=0.1,skip=3,sign=window-mean,reset=false",
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    let out = ok(&envdrift(&args));
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    let r = &json[0];
    assert_eq!(r["env"], "pendulum");
    assert_eq!(r["runs"], 4);
    assert_eq!(r["drift_at"], 250);
    assert!(r["source"].as_str().unwrap().contains("recorded pendulum"));
    let variants = r["variants"].as_array().unwrap();
    let names: Vec<&str> = variants
        .iter()
        .map(|v| v["variant"]["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["paper", "envdrift", "robust"]);
    for v in variants {
        let blocks = v["blocks"].as_array().unwrap();
        assert_eq!(blocks.len(), 2);
        for b in blocks {
            for (mi, m) in b["methods"].as_array().unwrap().iter().enumerate() {
                assert_eq!(m["outcomes"].as_array().unwrap().len(), 4);
                // GPAction's detected runs all name the one action; AveStepRew has none.
                let a = &m["attribution"];
                match mi {
                    0 => {
                        assert_eq!(a["runs"], m["detected_runs"], "{m}");
                        assert_eq!(a["drifted_output"], "action[0]", "{a}");
                        assert_eq!(a["top_is_drifted"], a["runs"], "{a}");
                        // A trained model has held-out errors: the rise is reported too,
                        // for mse scores (the robust variant scores ssr: none).
                        if v["variant"]["name"] == "robust" {
                            assert_eq!(a["top_rises"], serde_json::json!([]), "{a}");
                        } else {
                            assert_eq!(a["rise_is_drifted"], a["runs"], "{a}");
                        }
                    }
                    1 => assert!(a["top_is_drifted"].is_null(), "{a}"),
                    _ => assert!(a.is_null(), "{m}"),
                }
            }
        }
        let auc = v["auc"][0][1].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&auc), "{auc}");
    }

    // The report: the tables beside the paper's values, the figures, one index.
    let read = |name: &str| {
        std::fs::read_to_string(report.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let index = read("index.html");
    for name in [
        "table3.md",
        "table3.csv",
        "table2.md",
        "table2.csv",
        "ranks.md",
    ] {
        assert!(!read(name).is_empty(), "{name} is empty");
    }
    let table3 = read("table3.md");
    for det in ["page-hinkley", "adwin"] {
        assert!(table3.contains(det), "table3.md lacks {det}:\n{table3}");
    }
    // The paper's Pendulum Page-Hinkley GPAction false alarms (4.53) stand beside ours.
    assert!(table3.contains("4.53"), "{table3}");
    let attribution = read("attribution.md");
    assert!(
        attribution.contains("| pendulum | paper | page-hinkley | GPAction |"),
        "{attribution}"
    );
    assert!(index.contains("id=\"attribution\""));
    let table2 = read("table2.md");
    assert!(table2.contains("0.994"), "{table2}");
    let svgs: Vec<String> = std::fs::read_dir(&report)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .collect();
    assert!(
        svgs.iter().any(|n| n.starts_with("cd-")),
        "no CD diagram: {svgs:?}"
    );
    assert!(
        svgs.iter().any(|n| n.starts_with("scores-pendulum")),
        "no score figure: {svgs:?}"
    );
    for n in &svgs {
        let svg = read(n);
        assert!(svg.contains("<svg"), "{n} is not SVG");
        assert!(index.contains(n.as_str()), "index.html does not show {n}");
    }
    let cd = svgs.iter().find(|n| n.starts_with("cd-")).unwrap();
    assert!(
        read(cd).contains("GPAction"),
        "{cd} does not name the methods"
    );
}

#[test]
fn a_broken_set_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("set");
    write_set(&set, 1, 1);
    let run = |extra: &[&str]| {
        let mut args = vec!["eval", "--data", set.to_str().unwrap()];
        args.extend(SMALL);
        args.extend(extra);
        envdrift(&args)
    };
    // A production file named in the manifest is missing.
    std::fs::remove_file(set.join("model-0/production-0.jsonl")).unwrap();
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("production-0.jsonl"), "{err}");
    // A production run that ends before the drift.
    sim(&set.join("model-0/production-0.jsonl"), 200, 10, None);
    let err = String::from_utf8_lossy(&run(&[]).stderr).into_owned();
    assert!(err.contains("the drift is at step 250"), "{err}");
    // Not a recording.
    std::fs::write(set.join("manifest.json"), br#"{"format": "other/1"}"#).unwrap();
    let err = String::from_utf8_lossy(&run(&[]).stderr).into_owned();
    assert!(err.contains("manifest.json"), "{err}");
    // A bad variant names itself.
    let err = String::from_utf8_lossy(&run(&["--variant", "x:score=rmse"]).stderr).into_owned();
    assert!(err.contains("variant `x`"), "{err}");
}
